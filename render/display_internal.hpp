#pragma once
// Shared by the display sinks (display_sink.cpp, display_x11.cpp, display_kms.cpp),
// never included elsewhere: the present thread and its mailbox, the EGL window
// surface + context, and the GL pass that draws a BGR frame letterboxed. The sinks
// live in display_detail too, so these names need no qualification there.
#include <EGL/egl.h>
#include <EGL/eglext.h>  // the EXT entry points' types (looked up with eglGetProcAddress)

#include <chrono>
#include <functional>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <string>

#include "core/worker.hpp"
#include "render/display_sink.hpp"
#include "render/egl_context.hpp"  // eglErrorText

namespace carmd::display_detail {

// The sinks behind openDisplay(): display_x11.cpp ("window") and display_kms.cpp ("kms").
std::unique_ptr<DisplaySink> openX11Display(const DisplayOptions& options);
std::unique_ptr<DisplaySink> openKmsDisplay(const DisplayOptions& options);

// An initialized EGLDisplay with one OpenGL 3.3 core context and one window surface;
// every handle is released in the destructor (surface, context, then eglTerminate).
// The native display the EGLDisplay was made from must outlive this object.
class EglWindow {
 public:
  // Takes ownership of `display` (from eglGetPlatformDisplayEXT); `what` prefixes errors.
  EglWindow(EGLDisplay display, std::string what);
  ~EglWindow();
  EglWindow(const EglWindow&) = delete;
  EglWindow& operator=(const EglWindow&) = delete;

  // The first RGB888 OpenGL window config that `accept` takes (all of them if empty).
  EGLConfig chooseConfig(const std::function<bool(EGLDisplay, EGLConfig)>& accept = {});
  // Context and surface for `native_window` (Window* on X11, gbm_surface* on GBM).
  void create(EGLConfig config, void* native_window);
  void makeCurrent();  // throws DisplayError
  void release();      // no context current on this thread
  bool swap();
  void surfaceSize(int& w, int& h) const;
  EGLDisplay display() const { return display_; }
  const std::string& what() const { return what_; }

 private:
  EGLDisplay display_ = EGL_NO_DISPLAY;
  EGLContext context_ = EGL_NO_CONTEXT;
  EGLSurface surface_ = EGL_NO_SURFACE;
  std::string what_;
};

// The GL objects that draw one BGR8 frame centred with its aspect kept, black around it.
// Lives in one context (made current where it is used); freed with that context.
class FrameDrawer {
 public:
  void init();  // compiles the program; throws DisplayError with the driver's log
  void draw(const cv::Mat& bgr, int surface_w, int surface_h);
  std::string renderer() const;

 private:
  unsigned program_ = 0, vao_ = 0, texture_ = 0;
  int tex_w_ = 0, tex_h_ = 0;
};

// The present thread (core/worker.hpp, newest frame wins) and the sink's state,
// shared by both sinks. A subclass finishes its setup in its constructor, then
// calls start(); its destructor calls stop() before any of its handles go.
class ThreadedSink : public DisplaySink {
 public:
  bool show(const cv::Mat& bgr) override;
  DisplayCounters counters() const override;
  DeviceStatus status() const override;
  std::string description() const override;
  bool drain(std::chrono::milliseconds timeout) override;

 protected:
  explicit ThreadedSink(double max_fps);
  void start();
  void stop();

  // All on the present thread.
  virtual void threadBegin() = 0;                 // make the context current
  virtual void threadEnd() = 0;                   // release it
  virtual void present(const cv::Mat& bgr) = 0;   // draw + swap/flip; fail() on failure
  virtual void poll() = 0;                        // window events; at least every 50 ms
  // Any thread: stop accepting frames, with the reason (the first failure sticks).
  // `s` is DeviceState::Closed (closed on purpose) or DeviceState::Lost.
  void fail(DeviceState s, const std::string& why);
  bool running() const;
  void setSurfaceSize(int w, int h);
  void requestRedraw();  // present the last frame again (exposed window)
  void countModeset();

  std::string description_;  // set by the subclass before start()

 private:
  std::optional<std::monostate> presentFrame(cv::Mat& frame, std::uint64_t seq);
  void tick(bool frame_follows);

  DeviceStatusCell status_;
  mutable std::mutex mutex_;  // the counters below
  DisplayCounters counters_;  // accepted and superseded come from the worker
  std::uint64_t not_shown_ = 0;  // taken by the present thread after a failure
  // The present thread's own.
  cv::Mat current_;      // the frame shown last (redrawn on expose)
  bool redraw_ = false;
  Worker<cv::Mat> worker_;  // last: stopped before the rest goes
};

}  // namespace carmd::display_detail
