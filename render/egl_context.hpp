#pragma once
// A headless OpenGL 4.5 core context through EGL, rendering into an FBO (RGBA8 +
// DEPTH24_STENCIL8). Prefers EGL_EXT_platform_device (NVIDIA's headless path and
// Mesa's software device), falls back to EGL_PLATFORM_SURFACELESS_MESA. The device
// is chosen by index: argument, else CARMD_EGL_DEVICE, else the first that works.
#include <memory>
#include <stdexcept>
#include <string>

#include "core/error.hpp"

namespace carmd {

// No EGL device, no usable context, a shader that does not compile: the message
// says which, with the driver's log.
class RenderError : public RuntimeFailure {
 public:
  explicit RenderError(const std::string& what) : RuntimeFailure(what, "render") {}
};

// The calling thread's last EGL error, as text for an error message.
std::string eglErrorText();

struct EglInfo {
  std::string platform;  // "device" or "surfaceless"
  int device_index = -1;
  int device_count = 0;
  std::string device_extensions;
  std::string gl_vendor, gl_renderer, gl_version;
};

class EglContext {
 public:
  static std::unique_ptr<EglContext> create(int device_index = -1);
  ~EglContext();
  EglContext(const EglContext&) = delete;
  EglContext& operator=(const EglContext&) = delete;

  void makeCurrent();
  const EglInfo& info() const { return info_; }

 private:
  EglContext() = default;
  void* display_ = nullptr;  // EGLDisplay
  void* context_ = nullptr;  // EGLContext
  EglInfo info_;
};

}  // namespace carmd
