// The pieces both display sinks share: the factory, aspect fitting, the present
// thread (newest frame wins), the EGL window/context and the GL frame pass.
#include "render/display_sink.hpp"

#include "render/display_internal.hpp"
#include "render/gl_shader.hpp"
#define GL_GLEXT_PROTOTYPES
#include <GL/glcorearb.h>

#include <algorithm>
#include <cstdint>
#include <sstream>
#include <utility>
#include <vector>

namespace carmd {

std::unique_ptr<DisplaySink> openDisplay(const DisplayOptions& options) {
  if (options.kind == "window") return display_detail::openX11Display(options);
  if (options.kind == "kms") return display_detail::openKmsDisplay(options);
  throw DisplayError("display kind \"" + options.kind + "\" unknown (\"window\" or \"kms\")");
}

FitRect fitPreservingAspect(int src_w, int src_h, int dst_w, int dst_h) {
  if (src_w <= 0 || src_h <= 0 || dst_w <= 0 || dst_h <= 0) return {};
  FitRect r;
  // Compare the aspect ratios exactly in integers; round the other side to nearest.
  if (std::int64_t(src_w) * dst_h >= std::int64_t(src_h) * dst_w) {
    r.width = dst_w;
    r.height = int((std::int64_t(src_h) * dst_w * 2 + src_w) / (2 * std::int64_t(src_w)));
  } else {
    r.height = dst_h;
    r.width = int((std::int64_t(src_w) * dst_h * 2 + src_h) / (2 * std::int64_t(src_h)));
  }
  r.width = std::clamp(r.width, 1, dst_w);
  r.height = std::clamp(r.height, 1, dst_h);
  r.x = (dst_w - r.width) / 2;
  r.y = (dst_h - r.height) / 2;
  return r;
}

namespace display_detail {


// ---- EglWindow ------------------------------------------------------------------

EglWindow::EglWindow(EGLDisplay display, std::string what) : what_(std::move(what)) {
  if (display == EGL_NO_DISPLAY) throw DisplayError(what_ + ": no EGL display: " + eglErrorText());
  EGLint major = 0, minor = 0;
  if (!eglInitialize(display, &major, &minor))
    throw DisplayError(what_ + ": eglInitialize: " + eglErrorText());
  display_ = display;  // owned from here: terminated in the destructor
  if (!eglBindAPI(EGL_OPENGL_API)) throw DisplayError(what_ + ": eglBindAPI(OpenGL): " + eglErrorText());
}

EglWindow::~EglWindow() {
  if (display_ == EGL_NO_DISPLAY) return;
  eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
  if (surface_ != EGL_NO_SURFACE) eglDestroySurface(display_, surface_);
  if (context_ != EGL_NO_CONTEXT) eglDestroyContext(display_, context_);
  eglTerminate(display_);
  eglReleaseThread();
}

EGLConfig EglWindow::chooseConfig(const std::function<bool(EGLDisplay, EGLConfig)>& accept) {
  const EGLint attribs[] = {EGL_SURFACE_TYPE, EGL_WINDOW_BIT, EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT,
                            EGL_RED_SIZE, 8, EGL_GREEN_SIZE, 8, EGL_BLUE_SIZE, 8, EGL_NONE};
  EGLint n = 0;
  if (!eglChooseConfig(display_, attribs, nullptr, 0, &n) || n < 1)
    throw DisplayError(what_ + ": no EGL config for an OpenGL RGB888 window: " + eglErrorText());
  std::vector<EGLConfig> configs(static_cast<std::size_t>(n));
  eglChooseConfig(display_, attribs, configs.data(), n, &n);
  for (EGLint i = 0; i < n; ++i) {
    // eglChooseConfig puts deeper configs first: take an exact 8-bit-per-channel one.
    EGLint r = 0;
    eglGetConfigAttrib(display_, configs[std::size_t(i)], EGL_RED_SIZE, &r);
    if (r != 8) continue;
    if (!accept || accept(display_, configs[std::size_t(i)])) return configs[std::size_t(i)];
  }
  throw DisplayError(what_ + ": none of the " + std::to_string(n) +
                     " EGL OpenGL window configs matches the native window's format");
}

void EglWindow::create(EGLConfig config, void* native_window) {
  const EGLint ctx_attribs[] = {EGL_CONTEXT_MAJOR_VERSION, 3, EGL_CONTEXT_MINOR_VERSION, 3,
                                EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT, EGL_NONE};
  context_ = eglCreateContext(display_, config, EGL_NO_CONTEXT, ctx_attribs);
  if (context_ == EGL_NO_CONTEXT)
    throw DisplayError(what_ + ": eglCreateContext(OpenGL 3.3 core): " + eglErrorText());
  auto create_surface = reinterpret_cast<PFNEGLCREATEPLATFORMWINDOWSURFACEEXTPROC>(
      eglGetProcAddress("eglCreatePlatformWindowSurfaceEXT"));
  if (!create_surface) throw DisplayError(what_ + ": eglCreatePlatformWindowSurfaceEXT missing");
  surface_ = create_surface(display_, config, native_window, nullptr);
  if (surface_ == EGL_NO_SURFACE) throw DisplayError(what_ + ": eglCreatePlatformWindowSurfaceEXT: " + eglErrorText());
}

void EglWindow::makeCurrent() {
  if (!eglMakeCurrent(display_, surface_, surface_, context_))
    throw DisplayError(what_ + ": eglMakeCurrent: " + eglErrorText());
}

void EglWindow::release() { eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT); }

bool EglWindow::swap() { return eglSwapBuffers(display_, surface_) == EGL_TRUE; }

void EglWindow::surfaceSize(int& w, int& h) const {
  EGLint ew = 0, eh = 0;
  eglQuerySurface(display_, surface_, EGL_WIDTH, &ew);
  eglQuerySurface(display_, surface_, EGL_HEIGHT, &eh);
  w = ew;
  h = eh;
}

// ---- FrameDrawer ----------------------------------------------------------------

namespace {

// One triangle covering the viewport; v flipped so that image row 0 is at the top.
constexpr const char* kVert = R"(#version 330 core
out vec2 uv;
void main() {
  vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  uv = vec2(p.x, 1.0 - p.y);
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
)";
constexpr const char* kFrag = R"(#version 330 core
in vec2 uv;
uniform sampler2D frame;
out vec4 color;
void main() { color = vec4(texture(frame, uv).rgb, 1.0); }
)";

}  // namespace

void FrameDrawer::init() {
  program_ = linkGlProgram<DisplayError>(kVert, kFrag, "display");
  glGenVertexArrays(1, &vao_);  // core profile draws need one, even without attributes
  glGenTextures(1, &texture_);
  glBindTexture(GL_TEXTURE_2D, texture_);
  // No mipmaps: the default minification filter would leave the texture incomplete.
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
  glUseProgram(program_);
  glUniform1i(glGetUniformLocation(program_, "frame"), 0);
}

void FrameDrawer::draw(const cv::Mat& bgr, int surface_w, int surface_h) {
  glViewport(0, 0, surface_w, surface_h);
  glClearColor(0.f, 0.f, 0.f, 1.f);
  glClear(GL_COLOR_BUFFER_BIT);
  if (bgr.empty()) return;
  glActiveTexture(GL_TEXTURE0);
  glBindTexture(GL_TEXTURE_2D, texture_);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glPixelStorei(GL_UNPACK_ROW_LENGTH, int(bgr.step[0] / bgr.elemSize()));
  // GL_BGR: OpenCV's byte order uploads as is, the texture holds RGB.
  if (bgr.cols != tex_w_ || bgr.rows != tex_h_) {
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGB8, bgr.cols, bgr.rows, 0, GL_BGR, GL_UNSIGNED_BYTE, bgr.data);
    tex_w_ = bgr.cols;
    tex_h_ = bgr.rows;
  } else {
    glTexSubImage2D(GL_TEXTURE_2D, 0, 0, 0, bgr.cols, bgr.rows, GL_BGR, GL_UNSIGNED_BYTE, bgr.data);
  }
  glPixelStorei(GL_UNPACK_ROW_LENGTH, 0);
  const FitRect r = fitPreservingAspect(bgr.cols, bgr.rows, surface_w, surface_h);
  glViewport(r.x, surface_h - r.y - r.height, r.width, r.height);  // GL's origin is bottom-left
  glUseProgram(program_);
  glBindVertexArray(vao_);
  glDrawArrays(GL_TRIANGLES, 0, 3);
}

std::string FrameDrawer::renderer() const {
  const auto* s = reinterpret_cast<const char*>(glGetString(GL_RENDERER));
  return s ? s : "";
}

// ---- ThreadedSink ---------------------------------------------------------------

namespace {
WorkerOptions presentOptions(double max_fps) {
  WorkerOptions o;
  o.idle_tick = std::chrono::milliseconds(50);  // window events are polled even without frames
  if (max_fps > 0) o.min_interval = std::chrono::nanoseconds(static_cast<std::int64_t>(1e9 / max_fps));
  return o;
}
}  // namespace

ThreadedSink::ThreadedSink(double max_fps) : worker_(presentOptions(max_fps)) {}

void ThreadedSink::start() {
  status_.setDevice(description_);
  status_.set(DeviceState::Running);
  Worker<cv::Mat>::Hooks hooks;
  hooks.begin = [this] { threadBegin(); };
  hooks.handle = [this](cv::Mat& frame, std::uint64_t seq) { return presentFrame(frame, seq); };
  hooks.tick = [this](bool frame_follows) { tick(frame_follows); };
  hooks.end = [this] { threadEnd(); };
  try {
    worker_.start(std::move(hooks));
  } catch (const std::exception& e) {
    fail(DeviceState::Lost, e.what());  // the thread is gone: frames are refused
  }
}

void ThreadedSink::stop() { worker_.stop(); }

bool ThreadedSink::show(const cv::Mat& bgr) {
  if (!running() || bgr.empty() || bgr.type() != CV_8UC3) {
    std::lock_guard lock(mutex_);
    ++counters_.rejected;
    return false;
  }
  // The only work done on the caller's thread: one copy into the waiting slot,
  // whose buffer is reused while the size stays.
  if (worker_.submitWith([&](cv::Mat& slot) { bgr.copyTo(slot); }) == 0) {
    std::lock_guard lock(mutex_);
    ++counters_.rejected;  // stopping
    return false;
  }
  return true;
}

DisplayCounters ThreadedSink::counters() const {
  const WorkerCounters w = worker_.counters();
  std::lock_guard lock(mutex_);
  DisplayCounters c = counters_;
  c.accepted = w.submitted;
  c.superseded = w.superseded + not_shown_;
  return c;
}

DeviceStatus ThreadedSink::status() const { return status_.snapshot(); }

std::string ThreadedSink::description() const { return description_; }

bool ThreadedSink::drain(std::chrono::milliseconds timeout) { return worker_.waitIdle(timeout); }

void ThreadedSink::fail(DeviceState s, const std::string& why) {
  {
    std::lock_guard lock(mutex_);  // one failure at a time: the first sticks
    if (status_.state() != DeviceState::Running) return;
    status_.set(s, why);
  }
  worker_.discardPending();  // a frame waiting now will never be shown
}

bool ThreadedSink::running() const { return status_.state() == DeviceState::Running; }

void ThreadedSink::setSurfaceSize(int w, int h) {
  std::lock_guard lock(mutex_);
  counters_.surface_width = w;
  counters_.surface_height = h;
}

void ThreadedSink::countModeset() {
  std::lock_guard lock(mutex_);
  ++counters_.modesets;
}

void ThreadedSink::requestRedraw() { redraw_ = true; }

void ThreadedSink::tick(bool frame_follows) {
  poll();
  if (!running()) return;  // keep answering stop(); nothing more is shown
  // A frame about to be presented covers the redraw.
  if (redraw_ && !frame_follows && !current_.empty()) present(current_);
  redraw_ = false;
}

std::optional<std::monostate> ThreadedSink::presentFrame(cv::Mat& frame, std::uint64_t seq) {
  if (!running()) {
    std::lock_guard lock(mutex_);
    ++not_shown_;  // taken just as the sink failed
    return std::nullopt;
  }
  present(frame);
  std::swap(frame, current_);  // kept for redraws; the old buffer goes back to the slot
  if (running()) {
    std::lock_guard lock(mutex_);
    ++counters_.presented;
    counters_.last_presented = seq;
  }
  return std::monostate{};
}

}  // namespace display_detail
}  // namespace carmd
