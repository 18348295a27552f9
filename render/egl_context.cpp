#include "render/egl_context.hpp"

#define EGL_EGLEXT_PROTOTYPES
#include <EGL/egl.h>
#include <EGL/eglext.h>
#define GL_GLEXT_PROTOTYPES
#include <GL/glcorearb.h>

#include <cstdlib>
#include <sstream>
#include <vector>

namespace carmd {

std::string eglErrorText() {
  std::ostringstream os;
  os << "EGL error 0x" << std::hex << eglGetError();
  return os.str();
}

namespace {

template <class F>
F eglProc(const char* name) {
  return reinterpret_cast<F>(eglGetProcAddress(name));
}

// A GL 4.5 core context on `display`, current without a surface.
EGLContext makeContext(EGLDisplay display, std::string& why) {
  EGLint major = 0, minor = 0;
  if (!eglInitialize(display, &major, &minor)) {
    why = "eglInitialize: " + eglErrorText();
    return EGL_NO_CONTEXT;
  }
  const char* ext = eglQueryString(display, EGL_EXTENSIONS);
  if (!ext || std::string(ext).find("EGL_KHR_surfaceless_context") == std::string::npos) {
    why = "display lacks EGL_KHR_surfaceless_context";
    eglTerminate(display);
    return EGL_NO_CONTEXT;
  }
  if (!eglBindAPI(EGL_OPENGL_API)) {
    why = "eglBindAPI(EGL_OPENGL_API): " + eglErrorText();
    eglTerminate(display);
    return EGL_NO_CONTEXT;
  }
  // The default EGL_SURFACE_TYPE is EGL_WINDOW_BIT, which headless displays lack.
  const EGLint config_attribs[] = {EGL_SURFACE_TYPE, EGL_PBUFFER_BIT, EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_NONE};
  EGLConfig config = nullptr;
  EGLint n = 0;
  if (!eglChooseConfig(display, config_attribs, &config, 1, &n) || n < 1) {
    why = "no EGL config with OpenGL: " + eglErrorText();
    eglTerminate(display);
    return EGL_NO_CONTEXT;
  }
  const EGLint context_attribs[] = {EGL_CONTEXT_MAJOR_VERSION, 4, EGL_CONTEXT_MINOR_VERSION, 5,
                                    EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT, EGL_NONE};
  EGLContext context = eglCreateContext(display, config, EGL_NO_CONTEXT, context_attribs);
  if (context == EGL_NO_CONTEXT) {
    why = "eglCreateContext(OpenGL 4.5 core): " + eglErrorText();
    eglTerminate(display);
    return EGL_NO_CONTEXT;
  }
  if (!eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, context)) {
    why = "eglMakeCurrent: " + eglErrorText();
    eglDestroyContext(display, context);
    eglTerminate(display);
    return EGL_NO_CONTEXT;
  }
  return context;
}

std::string glString(GLenum name) {
  const auto* s = reinterpret_cast<const char*>(glGetString(name));
  return s ? s : "";
}

}  // namespace

std::unique_ptr<EglContext> EglContext::create(int device_index) {
  if (device_index < 0) {
    if (const char* env = std::getenv("CARMD_EGL_DEVICE")) device_index = std::atoi(env);
  }
  std::unique_ptr<EglContext> ctx(new EglContext());
  std::vector<std::string> tried;

  const char* client_ext = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  const std::string client = client_ext ? client_ext : "";
  auto get_platform_display = eglProc<PFNEGLGETPLATFORMDISPLAYEXTPROC>("eglGetPlatformDisplayEXT");
  // Opens a context on the platform display; on success the EglContext owns it.
  auto tryDisplay = [&](EGLenum platform, void* native, const char* name, std::string& why) {
    EGLDisplay display = get_platform_display(platform, native, nullptr);
    EGLContext context = display != EGL_NO_DISPLAY ? makeContext(display, why) : EGL_NO_CONTEXT;
    if (context == EGL_NO_CONTEXT) {
      if (why.empty()) why = eglErrorText();
      return false;
    }
    ctx->display_ = display;
    ctx->context_ = context;
    ctx->info_.platform = name;
    return true;
  };

  if (client.find("EGL_EXT_platform_device") != std::string::npos && get_platform_display) {
    auto query_devices = eglProc<PFNEGLQUERYDEVICESEXTPROC>("eglQueryDevicesEXT");
    auto query_device_string = eglProc<PFNEGLQUERYDEVICESTRINGEXTPROC>("eglQueryDeviceStringEXT");
    EGLDeviceEXT devices[16];
    EGLint count = 0;
    if (query_devices && query_devices(16, devices, &count) && count > 0) {
      ctx->info_.device_count = count;
      for (int i = 0; i < count; ++i) {
        if (device_index >= 0 && i != device_index) continue;
        std::string why;
        if (tryDisplay(EGL_PLATFORM_DEVICE_EXT, devices[i], "device", why)) {
          ctx->info_.device_index = i;
          const char* dext = query_device_string ? query_device_string(devices[i], EGL_EXTENSIONS) : nullptr;
          ctx->info_.device_extensions = dext ? dext : "";
          break;
        }
        tried.push_back("EGL device " + std::to_string(i) + ": " + why);
      }
      if (device_index >= count) tried.push_back("EGL device " + std::to_string(device_index) + ": only " +
                                                 std::to_string(count) + " device(s)");
    } else {
      tried.push_back("eglQueryDevicesEXT found no device");
    }
  } else {
    tried.push_back("EGL_EXT_platform_device not offered");
  }

  if (!ctx->context_ && device_index < 0 && get_platform_display &&
      client.find("EGL_MESA_platform_surfaceless") != std::string::npos) {
    std::string why;
    if (!tryDisplay(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, "surfaceless", why))
      tried.push_back("EGL_PLATFORM_SURFACELESS_MESA: " + why);
  }
  if (!ctx->context_) {
    std::string msg = "no usable EGL OpenGL 4.5 context";
    for (const auto& t : tried) msg += "; " + t;
    throw RenderError(msg);
  }
  ctx->info_.gl_vendor = glString(GL_VENDOR);
  ctx->info_.gl_renderer = glString(GL_RENDERER);
  ctx->info_.gl_version = glString(GL_VERSION);
  return ctx;
}

EglContext::~EglContext() {
  if (display_) {
    eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
    if (context_) eglDestroyContext(display_, context_);
    eglTerminate(display_);
  }
}

void EglContext::makeCurrent() {
  if (!eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, context_))
    throw RenderError("eglMakeCurrent: " + eglErrorText());
}

}  // namespace carmd
