// The bench display: an X11 window (Xlib) with an EGL_PLATFORM_X11_KHR surface.
// Window close and a lost X connection become states, never an exit(): Xlib's
// default error handlers terminate the process, so ours record instead.
//
// Only the present thread touches the Display after construction (Xlib and the
// xcb connection EGL shares with it), and it never swaps onto a dead connection:
// Mesa's software swap (swrastPutImage) loops for minutes there, because an xcb
// connection in error reports a maximum request length of 0 (seen with Mesa
// 22.3: the thread spun in xcb_put_image and the sink stayed Running). The
// socket's hang-up is checked with poll(2), which reads nothing and so cannot
// race Xlib or xcb; whichever of them notices the death first, the next check
// sees the hang-up too.
#include "render/display_internal.hpp"

#include <X11/Xatom.h>
#include <X11/Xlib.h>
#include <X11/Xutil.h>

#include <poll.h>
#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <memory>
#include <mutex>

namespace carmd::display_detail {
namespace {

// Protocol errors (a window destroyed under us, BadDrawable on a swap) are asynchronous
// and process-wide in Xlib: count them; the calls that matter report failure themselves.
std::atomic<unsigned> g_x_errors{0};
int onXError(Display*, XErrorEvent*) {
  ++g_x_errors;
  return 0;
}
// The connection broke: the per-display exit handler (libX11 >= 1.7) marks that sink
// lost; returning from both handlers keeps the process alive.
int onXIoError(Display*) { return 0; }
void installXHandlers() {
  static std::once_flag once;
  std::call_once(once, [] {
    XInitThreads();  // the present thread and EGL's xcb use share the connection
    XSetErrorHandler(onXError);
    XSetIOErrorHandler(onXIoError);
  });
}

struct XDisplayCloser {
  void operator()(Display* d) const { XCloseDisplay(d); }
};

// The window and its colormap, destroyed with the connection still open.
class XWindow {
 public:
  XWindow(Display* d, Window w, Colormap c) : dpy_(d), win_(w), cmap_(c) {}
  ~XWindow() {
    if (!dpy_) return;
    if (win_) XDestroyWindow(dpy_, win_);
    if (cmap_) XFreeColormap(dpy_, cmap_);
  }
  XWindow(const XWindow&) = delete;
  XWindow& operator=(const XWindow&) = delete;
  Window id() const { return win_; }
  Window* native() { return &win_; }  // EGL_PLATFORM_X11 takes a pointer to the Window
  void forget() { dpy_ = nullptr; }   // the connection is dead: nothing to destroy through it

 private:
  Display* dpy_;
  Window win_;
  Colormap cmap_;
};

class X11Sink final : public ThreadedSink {
 public:
  explicit X11Sink(const DisplayOptions& o);
  ~X11Sink() override {
    stop();
    if (lost_ || serverGone()) {
      // After an I/O error XCloseDisplay deadlocks on Xlib's own lock (libX11 1.8.4):
      // EGL is gone by now (egl_ goes first), so close the socket and leave the Xlib
      // structure allocated: one small leak per lost server, never a hang.
      window_->forget();
      egl_.reset();
      window_.reset();
      ::close(ConnectionNumber(dpy_.get()));
      (void)dpy_.release();
    }
  }

 private:
  void threadBegin() override { egl_->makeCurrent(); }
  void threadEnd() override { egl_->release(); }
  void present(const cv::Mat& bgr) override;
  void poll() override;
  static void onIoExit(Display*, void* self) { static_cast<X11Sink*>(self)->lost_ = true; }
  // The server closed the connection (died, or killed us): sets lost_.
  bool serverGone();

  std::string name_;
  std::unique_ptr<Display, XDisplayCloser> dpy_;  // declared first: outlives the rest
  std::unique_ptr<XWindow> window_;
  std::unique_ptr<EglWindow> egl_;
  FrameDrawer drawer_;
  Atom wm_delete_ = 0;
  std::atomic<bool> lost_{false};
};

X11Sink::X11Sink(const DisplayOptions& o) : ThreadedSink(o.max_fps) {
  const char* env = std::getenv("DISPLAY");
  name_ = !o.x_display.empty() ? o.x_display : (env ? env : "");
  if (name_.empty())
    throw DisplayError("window display: DISPLAY is not set and no X display was given "
                       "(no X server to open a window on; display kind \"kms\" needs none)");
  installXHandlers();
  dpy_.reset(XOpenDisplay(name_.c_str()));
  if (!dpy_) throw DisplayError("window display: cannot open X display \"" + name_ + "\" (no X server there, or access refused)");
  Display* d = dpy_.get();
  XSetIOErrorExitHandler(d, onIoExit, this);
  const int screen = DefaultScreen(d);

  const char* ext = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  const std::string client = ext ? ext : "";
  auto get_display = reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(eglGetProcAddress("eglGetPlatformDisplayEXT"));
  if (client.find("EGL_KHR_platform_x11") == std::string::npos && client.find("EGL_EXT_platform_x11") == std::string::npos)
    throw DisplayError("window display: EGL offers no X11 platform (EGL_KHR_platform_x11 missing; client extensions: " + client + ")");
  if (!get_display) throw DisplayError("window display: eglGetPlatformDisplayEXT missing");
  const EGLint plat_attribs[] = {EGL_PLATFORM_X11_SCREEN_KHR, screen, EGL_NONE};
  egl_ = std::make_unique<EglWindow>(get_display(EGL_PLATFORM_X11_KHR, d, plat_attribs), "window display " + name_);
  EGLConfig config = egl_->chooseConfig();

  // The window must have the visual of the EGL config.
  EGLint visual_id = 0;
  eglGetConfigAttrib(egl_->display(), config, EGL_NATIVE_VISUAL_ID, &visual_id);
  XVisualInfo tmpl{};
  tmpl.visualid = VisualID(visual_id);
  int nvis = 0;
  std::unique_ptr<XVisualInfo, int (*)(void*)> vis(XGetVisualInfo(d, VisualIDMask, &tmpl, &nvis), XFree);
  Visual* visual = vis ? vis->visual : DefaultVisual(d, screen);
  const int depth = vis ? vis->depth : DefaultDepth(d, screen);

  int w = o.width, h = o.height;
  if (o.fullscreen || w <= 0 || h <= 0) {
    w = DisplayWidth(d, screen);
    h = DisplayHeight(d, screen);
  }
  const Window root = RootWindow(d, screen);
  XSetWindowAttributes attrs{};
  attrs.colormap = XCreateColormap(d, root, visual, AllocNone);
  attrs.background_pixel = BlackPixel(d, screen);
  attrs.border_pixel = 0;
  attrs.event_mask = StructureNotifyMask | ExposureMask;
  Window win = XCreateWindow(d, root, 0, 0, unsigned(w), unsigned(h), 0, depth, InputOutput, visual,
                             CWColormap | CWBackPixel | CWBorderPixel | CWEventMask, &attrs);
  window_ = std::make_unique<XWindow>(d, win, attrs.colormap);
  XStoreName(d, win, o.title.c_str());
  wm_delete_ = XInternAtom(d, "WM_DELETE_WINDOW", False);
  XSetWMProtocols(d, win, &wm_delete_, 1);  // closing asks us instead of killing the connection
  if (o.fullscreen) {
    // EWMH: set before mapping, a window manager maps it fullscreen (without one, the
    // screen-sized window at 0,0 covers the screen anyway).
    Atom state = XInternAtom(d, "_NET_WM_STATE", False), full = XInternAtom(d, "_NET_WM_STATE_FULLSCREEN", False);
    XChangeProperty(d, win, state, XA_ATOM, 32, PropModeReplace, reinterpret_cast<unsigned char*>(&full), 1);
  }
  XMapRaised(d, win);
  XSync(d, False);

  egl_->create(config, window_->native());
  egl_->makeCurrent();
  drawer_.init();
  // Swap at the display's rate where it has one (a real X server; Xvfb has none).
  eglSwapInterval(egl_->display(), 1);
  description_ = "window " + name_ + " " + std::to_string(w) + "x" + std::to_string(h) + " (" + drawer_.renderer() + ")";
  egl_->release();  // current on the present thread from now on
  setSurfaceSize(w, h);
  start();
}

bool X11Sink::serverGone() {
  if (lost_) return true;
  pollfd p{ConnectionNumber(dpy_.get()), POLLRDHUP, 0};
  if (::poll(&p, 1, 0) > 0 && (p.revents & (POLLHUP | POLLRDHUP | POLLERR | POLLNVAL))) lost_ = true;
  return lost_;
}

void X11Sink::poll() {
  if (serverGone()) {
    fail(DeviceState::Lost, "X connection to " + name_ + " lost");
    return;
  }
  Display* d = dpy_.get();
  while (!lost_ && XPending(d) > 0) {
    XEvent ev;
    XNextEvent(d, &ev);
    if (ev.type == ClientMessage && Atom(ev.xclient.data.l[0]) == wm_delete_) {
      fail(DeviceState::Closed, "window closed (WM_DELETE_WINDOW)");
    } else if (ev.type == DestroyNotify && ev.xdestroywindow.window == window_->id()) {
      window_->forget();  // already gone: the destructor must not destroy it again
      fail(DeviceState::Closed, "window destroyed");
    } else if (ev.type == ConfigureNotify) {
      setSurfaceSize(ev.xconfigure.width, ev.xconfigure.height);
      requestRedraw();
    } else if (ev.type == Expose && ev.xexpose.count == 0) {
      requestRedraw();
    }
  }
  if (lost_) fail(DeviceState::Lost, "X connection to " + name_ + " lost");
}

void X11Sink::present(const cv::Mat& bgr) {
  int w = 0, h = 0;
  egl_->surfaceSize(w, h);
  if (w <= 0 || h <= 0) return;
  drawer_.draw(bgr, w, h);
  // Drawing may have talked to the server (drawable validation): look again just
  // before the swap, the one call that must not meet a dead connection.
  if (serverGone()) {
    fail(DeviceState::Lost, "X connection to " + name_ + " lost");
    return;
  }
  if (!egl_->swap()) {
    const std::string why = eglErrorText();
    if (lost_) {
      fail(DeviceState::Lost, "X connection to " + name_ + " lost");
    } else {
      fail(DeviceState::Lost, "eglSwapBuffers on " + name_ + ": " + why);
    }
  }
}

}  // namespace

std::unique_ptr<DisplaySink> openX11Display(const DisplayOptions& options) {
  return std::make_unique<X11Sink>(options);
}

}  // namespace carmd::display_detail
