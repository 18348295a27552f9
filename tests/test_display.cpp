// The display sinks (render/display_sink.hpp).
// Host (label unit): a real X server (Xvfb, started here) gets the window; what it shows
// is read back with XGetImage from a second connection and compared pixel by pixel.
// Guest (label hil-guest, -DCARMD_DISPLAY_HIL_TESTS): the KMS sink on the VM's virtio-gpu,
// its scanout buffer read back through the DRM device.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <iostream>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <thread>

#include "render/display_sink.hpp"

#ifdef CARMD_DISPLAY_HIL_TESTS
#include <xf86drm.h>
#include <xf86drmMode.h>
#else
#include <X11/Xlib.h>
#include <X11/Xutil.h>
#endif

namespace carmd {
namespace {

using namespace std::chrono_literals;

bool waitFor(const std::function<bool()>& pred, std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (pred()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return pred();
}

// Four quadrants (red, green, blue, white) with odd marker pixels in the corners, so a
// flip, a swapped channel or an offset shows.
cv::Mat quadrants(int w, int h) {
  cv::Mat m(h, w, CV_8UC3);
  m(cv::Rect(0, 0, w / 2, h / 2)).setTo(cv::Scalar(0, 0, 255));
  m(cv::Rect(w / 2, 0, w - w / 2, h / 2)).setTo(cv::Scalar(0, 255, 0));
  m(cv::Rect(0, h / 2, w / 2, h - h / 2)).setTo(cv::Scalar(255, 0, 0));
  m(cv::Rect(w / 2, h / 2, w - w / 2, h - h / 2)).setTo(cv::Scalar(255, 255, 255));
  m.at<cv::Vec3b>(0, 0) = {10, 20, 30};
  m.at<cv::Vec3b>(0, w - 1) = {40, 50, 60};
  m.at<cv::Vec3b>(h - 1, 0) = {70, 80, 90};
  m.at<cv::Vec3b>(h - 1, w - 1) = {100, 110, 120};
  return m;
}

void saveScreenshot(const cv::Mat& img, const std::string& name) {
  // For a person to look at: CARMD_DISPLAY_SCREENSHOTS=dir.
  if (const char* dir = std::getenv("CARMD_DISPLAY_SCREENSHOTS")) cv::imwrite(std::string(dir) + "/" + name + ".png", img);
}

#ifndef CARMD_DISPLAY_HIL_TESTS

TEST(DisplayFit, LetterboxPillarboxAndExact) {
  FitRect r = fitPreservingAspect(200, 50, 400, 300);  // wider: bars top and bottom
  EXPECT_EQ(r.x, 0);
  EXPECT_EQ(r.y, 100);
  EXPECT_EQ(r.width, 400);
  EXPECT_EQ(r.height, 100);
  r = fitPreservingAspect(100, 300, 400, 300);  // taller: bars left and right
  EXPECT_EQ(r.x, 150);
  EXPECT_EQ(r.y, 0);
  EXPECT_EQ(r.width, 100);
  EXPECT_EQ(r.height, 300);
  r = fitPreservingAspect(320, 240, 640, 480);
  EXPECT_EQ(r.x, 0);
  EXPECT_EQ(r.y, 0);
  EXPECT_EQ(r.width, 640);
  EXPECT_EQ(r.height, 480);
  r = fitPreservingAspect(1024, 1024, 1920, 1080);  // the fluoro square on a 16:9 monitor
  EXPECT_EQ(r.x, 420);
  EXPECT_EQ(r.width, 1080);
  r = fitPreservingAspect(320, 240, 1280, 800);  // rounds to nearest: 1066.67 -> 1067
  EXPECT_EQ(r.width, 1067);
  EXPECT_EQ(r.x, 106);
  r = fitPreservingAspect(0, 10, 100, 100);
  EXPECT_EQ(r.width, 0);
}

TEST(DisplayErrors, NameWhatIsMissing) {
  DisplayOptions o;
  o.kind = "hologram";
  try {
    openDisplay(o);
    FAIL() << "an unknown kind opened";
  } catch (const DisplayError& e) {
    EXPECT_NE(std::string(e.what()).find("hologram"), std::string::npos) << e.what();
  }
  o.kind = "kms";
  o.drm_device = "/nonexistent/dri/card7";
  try {
    openDisplay(o);
    FAIL() << "a missing DRM device opened";
  } catch (const DisplayError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("/nonexistent/dri/card7"), std::string::npos) << m;
    EXPECT_NE(m.find("No such file"), std::string::npos) << m;
  }
  o.drm_device = "/dev/null";  // opens, but is no KMS device
  try {
    openDisplay(o);
    FAIL() << "/dev/null opened as a KMS device";
  } catch (const DisplayError& e) {
    EXPECT_NE(std::string(e.what()).find("not a DRM/KMS device"), std::string::npos) << e.what();
  }
}

TEST(DisplayErrors, WindowWithoutDisplayOrServer) {
  DisplayOptions o;
  o.kind = "window";
  const char* saved = std::getenv("DISPLAY");
  const std::string keep = saved ? saved : "";
  unsetenv("DISPLAY");
  try {
    openDisplay(o);
    FAIL() << "a window opened without DISPLAY";
  } catch (const DisplayError& e) {
    EXPECT_NE(std::string(e.what()).find("DISPLAY is not set"), std::string::npos) << e.what();
  }
  if (saved) setenv("DISPLAY", keep.c_str(), 1);
  o.x_display = ":987";  // no server there
  try {
    openDisplay(o);
    FAIL() << "a window opened on a display without a server";
  } catch (const DisplayError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("cannot open X display \":987\""), std::string::npos) << m;
  }
}

// An Xvfb of our own: -displayfd makes it pick a free display and tell us which.
class Xvfb {
 public:
  static std::string binary() {
    const char* path = std::getenv("PATH");
    std::string p = path ? path : "/usr/bin:/bin";
    for (std::size_t start = 0; start <= p.size();) {
      const std::size_t end = p.find(':', start);
      const std::string dir = p.substr(start, end == std::string::npos ? std::string::npos : end - start);
      const std::string cand = dir + "/Xvfb";
      if (!dir.empty() && access(cand.c_str(), X_OK) == 0) return cand;
      if (end == std::string::npos) break;
      start = end + 1;
    }
    return "";
  }

  explicit Xvfb(const std::string& screen = "800x600x24") {
    const std::string bin = binary();
    if (bin.empty()) return;
    int fds[2];
    if (pipe(fds) != 0) return;
    pid_ = fork();
    if (pid_ == 0) {
      close(fds[0]);
      int null = open("/dev/null", O_WRONLY);
      dup2(null, 1);
      dup2(null, 2);
      const std::string fd = std::to_string(fds[1]);
      execl(bin.c_str(), "Xvfb", "-displayfd", fd.c_str(), "-screen", "0", screen.c_str(), "-nolisten", "tcp",
            "-noreset", static_cast<char*>(nullptr));
      _exit(127);
    }
    close(fds[1]);
    std::string num;
    pollfd p{fds[0], POLLIN, 0};
    const auto end = std::chrono::steady_clock::now() + 20s;
    while (std::chrono::steady_clock::now() < end && poll(&p, 1, 200) >= 0) {
      if (!(p.revents & (POLLIN | POLLHUP))) continue;
      char c;
      if (read(fds[0], &c, 1) != 1 || c == '\n') break;
      num += c;
    }
    close(fds[0]);
    if (!num.empty()) display_ = ":" + num;
  }
  ~Xvfb() { kill(SIGTERM); }
  Xvfb(const Xvfb&) = delete;
  Xvfb& operator=(const Xvfb&) = delete;

  void kill(int sig) {
    if (pid_ <= 0) return;
    ::kill(pid_, sig);
    waitpid(pid_, nullptr, 0);
    pid_ = -1;
  }
  const std::string& display() const { return display_; }

 private:
  pid_t pid_ = -1;
  std::string display_;
};

// The second connection that looks at what the sink's window shows, as a person would.
class Viewer {
 public:
  explicit Viewer(const std::string& name) : d_(XOpenDisplay(name.c_str())) {}
  ~Viewer() {
    if (d_) XCloseDisplay(d_);
  }
  Viewer(const Viewer&) = delete;
  Viewer& operator=(const Viewer&) = delete;
  Display* get() const { return d_; }

  Window find(const std::string& title) const {
    Window root_ret, parent;
    Window* kids = nullptr;
    unsigned n = 0;
    Window found = 0;
    if (!XQueryTree(d_, DefaultRootWindow(d_), &root_ret, &parent, &kids, &n)) return 0;
    for (unsigned i = 0; i < n && !found; ++i) {
      char* name = nullptr;
      if (XFetchName(d_, kids[i], &name) && name) {
        if (title == name) found = kids[i];
        XFree(name);
      }
    }
    if (kids) XFree(kids);
    return found;
  }

  cv::Size size(Window w) const {
    XWindowAttributes a{};
    XGetWindowAttributes(d_, w, &a);
    return {a.width, a.height};
  }

  cv::Mat grab(Window w) const {
    const cv::Size s = size(w);
    XImage* img = XGetImage(d_, w, 0, 0, unsigned(s.width), unsigned(s.height), AllPlanes, ZPixmap);
    if (!img) return {};
    cv::Mat out(s, CV_8UC3);
    for (int y = 0; y < s.height; ++y)
      for (int x = 0; x < s.width; ++x) {
        const unsigned long p = XGetPixel(img, x, y);  // TrueColor 24: 0x00RRGGBB
        out.at<cv::Vec3b>(y, x) = {uchar(p & 0xff), uchar((p >> 8) & 0xff), uchar((p >> 16) & 0xff)};
      }
    XDestroyImage(img);
    return out;
  }

 private:
  Display* d_;
};

class DisplayWindow : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (Xvfb::binary().empty()) return;
    xvfb_ = new Xvfb();
  }
  static void TearDownTestSuite() {
    delete xvfb_;
    xvfb_ = nullptr;
  }
  void SetUp() override {
    if (Xvfb::binary().empty()) GTEST_SKIP() << "Xvfb not installed (Debian: xvfb; scripts/setup.sh installs it)";
    ASSERT_FALSE(xvfb_->display().empty()) << "Xvfb did not start";
    viewer_ = std::make_unique<Viewer>(xvfb_->display());
    ASSERT_TRUE(viewer_->get()) << "cannot connect to Xvfb " << xvfb_->display();
  }
  DisplayOptions options(const std::string& title, int w, int h) const {
    DisplayOptions o;
    o.kind = "window";
    o.x_display = xvfb_->display();
    o.title = title;
    o.width = w;
    o.height = h;
    return o;
  }
  // Waits for `want` to be on screen; returns the last grab either way.
  cv::Mat grabWhen(Window w, const std::function<bool(const cv::Mat&)>& want) const {
    cv::Mat img;
    waitFor([&] {
      img = viewer_->grab(w);
      return !img.empty() && want(img);
    }, 5s);
    return img;
  }
  static bool allPresented(const DisplaySink& s) {
    const auto c = s.counters();
    return c.accepted > 0 && c.last_presented == c.accepted;
  }

  static Xvfb* xvfb_;
  std::unique_ptr<Viewer> viewer_;
};
Xvfb* DisplayWindow::xvfb_ = nullptr;

TEST_F(DisplayWindow, ShowsTheFramePixelExactAtOneToOne) {
  auto sink = openDisplay(options("carmd-test-exact", 320, 240));
  ASSERT_EQ(sink->status().state, DeviceState::Running);
  EXPECT_TRUE(sink->status().reason.empty()) << sink->status().reason;
  EXPECT_NE(sink->description().find("window " + xvfb_->display() + " 320x240"), std::string::npos) << sink->description();
  const cv::Mat frame = quadrants(320, 240);
  ASSERT_TRUE(sink->show(frame));
  ASSERT_TRUE(waitFor([&] { return allPresented(*sink); }, 10s)) << "never presented";
  const Window w = viewer_->find("carmd-test-exact");
  ASSERT_NE(w, 0u) << "no window titled carmd-test-exact on " << xvfb_->display();
  EXPECT_EQ(viewer_->size(w), cv::Size(320, 240));
  const cv::Mat shown = grabWhen(w, [&](const cv::Mat& img) { return cv::norm(img, frame, cv::NORM_INF) == 0; });
  saveScreenshot(shown, "exact");
  ASSERT_EQ(shown.size(), frame.size());
  EXPECT_EQ(cv::norm(shown, frame, cv::NORM_INF), 0) << "window content differs from the frame";
  EXPECT_EQ(shown.at<cv::Vec3b>(0, 0), cv::Vec3b(10, 20, 30));
  EXPECT_EQ(shown.at<cv::Vec3b>(239, 319), cv::Vec3b(100, 110, 120));
  EXPECT_EQ(sink->counters().presented, 1u);
}

TEST_F(DisplayWindow, LetterboxesAndPillarboxesKeepingAspect) {
  auto sink = openDisplay(options("carmd-test-aspect", 400, 300));
  const Window w = viewer_->find("carmd-test-aspect");
  ASSERT_NE(w, 0u);
  const cv::Vec3b black(0, 0, 0), red(0, 0, 255), green(0, 255, 0);
  // 4:1 into 4:3: 400x100 at y = 100, black above and below.
  cv::Mat wide(50, 200, CV_8UC3, cv::Scalar(0, 0, 255));
  wide(cv::Rect(100, 0, 100, 50)).setTo(cv::Scalar(0, 255, 0));
  ASSERT_TRUE(sink->show(wide));
  auto letterboxed = [&](const cv::Mat& img) {
    return img.at<cv::Vec3b>(98, 200) == black && img.at<cv::Vec3b>(102, 5) == red && img.at<cv::Vec3b>(197, 394) == green &&
           img.at<cv::Vec3b>(201, 200) == black && img.at<cv::Vec3b>(0, 0) == black && img.at<cv::Vec3b>(299, 399) == black;
  };
  cv::Mat shown = grabWhen(w, letterboxed);
  saveScreenshot(shown, "letterbox");
  EXPECT_TRUE(letterboxed(shown)) << "top bar " << shown.at<cv::Vec3b>(98, 200) << " image " << shown.at<cv::Vec3b>(102, 5)
                                  << " " << shown.at<cv::Vec3b>(197, 394) << " bottom bar " << shown.at<cv::Vec3b>(201, 200);
  // The bar edges exactly: rows 0-99 and 200-299 black everywhere.
  EXPECT_EQ(cv::countNonZero(shown(cv::Rect(0, 0, 400, 100)).reshape(1)), 0);
  EXPECT_EQ(cv::countNonZero(shown(cv::Rect(0, 200, 400, 100)).reshape(1)), 0);

  // 1:3 into 4:3: 100x300 at x = 150.
  cv::Mat tall(300, 100, CV_8UC3, cv::Scalar(0, 255, 0));
  ASSERT_TRUE(sink->show(tall));
  auto pillarboxed = [&](const cv::Mat& img) {
    return img.at<cv::Vec3b>(150, 148) == black && img.at<cv::Vec3b>(150, 152) == green && img.at<cv::Vec3b>(0, 150) == green &&
           img.at<cv::Vec3b>(299, 249) == green && img.at<cv::Vec3b>(150, 251) == black;
  };
  shown = grabWhen(w, pillarboxed);
  saveScreenshot(shown, "pillarbox");
  EXPECT_TRUE(pillarboxed(shown));
  EXPECT_EQ(cv::countNonZero(shown(cv::Rect(0, 0, 150, 300)).reshape(1)), 0);
  EXPECT_EQ(cv::countNonZero(shown(cv::Rect(250, 0, 150, 300)).reshape(1)), 0);
}

TEST_F(DisplayWindow, ShowNeverWaitsForASlowPresentAndTheNewestFrameWins) {
  DisplayOptions o = options("carmd-test-slow", 640, 480);
  o.max_fps = 4;  // every present takes 250 ms
  auto sink = openDisplay(o);
  const int n = 40;
  std::vector<cv::Mat> frames;
  for (int i = 0; i < n; ++i) frames.emplace_back(480, 640, CV_8UC3, cv::Scalar(i * 6, 255 - i * 6, (i * 37) % 256));
  std::chrono::duration<double, std::milli> worst{0};
  const auto t0 = std::chrono::steady_clock::now();
  for (const auto& f : frames) {
    const auto t = std::chrono::steady_clock::now();
    ASSERT_TRUE(sink->show(f));
    worst = std::max(worst, std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t));
  }
  const double total_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  // Blocking on the present would take >= 250 ms per frame (10 s for all).
  EXPECT_LT(worst.count(), 100.0) << "one show() took " << worst.count() << " ms";
  EXPECT_LT(total_ms, 1000.0);
  ASSERT_TRUE(sink->drain(10s)) << "the present thread never settled";
  ASSERT_TRUE(allPresented(*sink)) << "drained, so the newest frame is on screen";
  const auto c = sink->counters();
  EXPECT_EQ(c.accepted, unsigned(n));
  EXPECT_EQ(c.last_presented, unsigned(n)) << "the newest frame is the one shown last";
  EXPECT_EQ(c.presented + c.superseded, c.accepted) << "every frame is presented or superseded";
  EXPECT_GE(c.superseded, unsigned(n - 4)) << "presented " << c.presented;
  EXPECT_LE(c.presented, 4u);
  const Window w = viewer_->find("carmd-test-slow");
  ASSERT_NE(w, 0u);
  const cv::Vec3b last(uchar((n - 1) * 6), uchar(255 - (n - 1) * 6), uchar(((n - 1) * 37) % 256));
  const cv::Mat shown = grabWhen(w, [&](const cv::Mat& img) { return img.at<cv::Vec3b>(240, 320) == last; });
  EXPECT_EQ(shown.at<cv::Vec3b>(240, 320), last);
  EXPECT_EQ(shown.at<cv::Vec3b>(0, 0), last);
}

TEST_F(DisplayWindow, RejectsFramesThatAreNotBgr8) {
  auto sink = openDisplay(options("carmd-test-reject", 64, 48));
  EXPECT_FALSE(sink->show(cv::Mat()));
  EXPECT_FALSE(sink->show(cv::Mat(48, 64, CV_8UC1, cv::Scalar(7))));
  EXPECT_FALSE(sink->show(cv::Mat(48, 64, CV_8UC4, cv::Scalar(7, 7, 7, 7))));
  EXPECT_TRUE(sink->show(cv::Mat(48, 64, CV_8UC3, cv::Scalar(7, 7, 7))));
  const auto c = sink->counters();
  EXPECT_EQ(c.rejected, 3u);
  EXPECT_EQ(c.accepted, 1u);
}

TEST_F(DisplayWindow, FullscreenCoversTheScreen) {
  DisplayOptions o = options("carmd-test-full", 100, 100);
  o.fullscreen = true;
  auto sink = openDisplay(o);
  const Window w = viewer_->find("carmd-test-full");
  ASSERT_NE(w, 0u);
  EXPECT_EQ(viewer_->size(w), cv::Size(800, 600));
  const cv::Mat frame(1024, 1024, CV_8UC3, cv::Scalar(255, 255, 255));  // square: pillarboxed 600x600 at x = 100
  ASSERT_TRUE(sink->show(frame));
  const cv::Mat shown = grabWhen(w, [](const cv::Mat& img) {
    return img.at<cv::Vec3b>(300, 102) == cv::Vec3b(255, 255, 255) && img.at<cv::Vec3b>(300, 97) == cv::Vec3b(0, 0, 0);
  });
  saveScreenshot(shown, "fullscreen");
  EXPECT_EQ(shown.at<cv::Vec3b>(300, 102), cv::Vec3b(255, 255, 255));
  EXPECT_EQ(shown.at<cv::Vec3b>(300, 97), cv::Vec3b(0, 0, 0));
  EXPECT_EQ(shown.at<cv::Vec3b>(300, 702), cv::Vec3b(0, 0, 0));
  EXPECT_EQ(sink->counters().surface_width, 800);
}

TEST_F(DisplayWindow, ClosingTheWindowIsAStateNotACrash) {
  auto sink = openDisplay(options("carmd-test-close", 160, 120));
  ASSERT_TRUE(sink->show(quadrants(160, 120)));
  const Window w = viewer_->find("carmd-test-close");
  ASSERT_NE(w, 0u);
  // What a window manager sends when the user clicks the close button.
  XEvent ev{};
  ev.xclient.type = ClientMessage;
  ev.xclient.window = w;
  ev.xclient.message_type = XInternAtom(viewer_->get(), "WM_PROTOCOLS", False);
  ev.xclient.format = 32;
  ev.xclient.data.l[0] = long(XInternAtom(viewer_->get(), "WM_DELETE_WINDOW", False));
  ev.xclient.data.l[1] = CurrentTime;
  XSendEvent(viewer_->get(), w, False, NoEventMask, &ev);
  XFlush(viewer_->get());
  ASSERT_TRUE(waitFor([&] { return sink->status().state != DeviceState::Running; }, 5s));
  EXPECT_EQ(sink->status().state, DeviceState::Closed);
  EXPECT_NE(sink->status().reason.find("WM_DELETE_WINDOW"), std::string::npos) << sink->status().reason;
  EXPECT_EQ(sink->status().losses, 0u) << "closed on purpose is no loss";
  EXPECT_FALSE(sink->show(quadrants(160, 120)));
  EXPECT_EQ(sink->counters().rejected, 1u);
}

TEST_F(DisplayWindow, WindowDestroyedByAnotherClientIsAState) {
  auto sink = openDisplay(options("carmd-test-destroy", 160, 120));
  const Window w = viewer_->find("carmd-test-destroy");
  ASSERT_NE(w, 0u);
  XDestroyWindow(viewer_->get(), w);
  XSync(viewer_->get(), False);
  // Keep feeding meanwhile: swaps on the dead window must not bring the process down.
  ASSERT_TRUE(waitFor([&] {
    sink->show(quadrants(160, 120));
    return sink->status().state != DeviceState::Running;
  }, 5s));
  EXPECT_NE(sink->status().state, DeviceState::Running);
  EXPECT_FALSE(sink->status().reason.empty());
  EXPECT_FALSE(sink->show(quadrants(160, 120)));
}

TEST_F(DisplayWindow, LosingTheXServerIsAStateNotAnExit) {
  Xvfb own("320x240x24");  // this one is killed
  ASSERT_FALSE(own.display().empty());
  DisplayOptions o = options("carmd-test-lost", 160, 120);
  o.x_display = own.display();
  auto sink = openDisplay(o);
  ASSERT_TRUE(sink->show(quadrants(160, 120)));
  ASSERT_TRUE(waitFor([&] { return allPresented(*sink); }, 10s));
  own.kill(SIGKILL);
  ASSERT_TRUE(waitFor([&] {
    sink->show(quadrants(160, 120));
    return sink->status().state != DeviceState::Running;
  }, 5s)) << "still running after the X server died";
  EXPECT_EQ(sink->status().state, DeviceState::Lost);
  EXPECT_NE(sink->status().reason.find(own.display()), std::string::npos) << sink->status().reason;
  EXPECT_EQ(sink->status().losses, 1u);
  EXPECT_NE(sink->status().device.find("window " + own.display()), std::string::npos) << sink->status().device;
  EXPECT_FALSE(sink->show(quadrants(160, 120)));
  sink.reset();  // closing over a dead connection returns too
}

#else  // CARMD_DISPLAY_HIL_TESTS: the KMS sink on the HIL VM's virtio-gpu

constexpr const char* kCard = "/dev/dri/card0";

// A macro: GTEST_SKIP returns from the function it is written in.
#define CARMD_REQUIRE_GUEST() \
  if (!std::getenv("CARMD_HIL_GUEST")) GTEST_SKIP() << "not inside the carmd HIL VM (ctest -L '^hil$' boots it)"


// What the first active CRTC scans out now, read through a second DRM file (root may map
// another client's framebuffer): the pixels on the "monitor", and its framebuffer id.
struct Scanout {
  cv::Mat bgr;
  uint32_t fb_id = 0;
  std::string error;
};
Scanout readScanout() {
  Scanout out;
  const int fd = open(kCard, O_RDWR | O_CLOEXEC);
  if (fd < 0) return {{}, 0, std::string("open ") + kCard + ": " + std::strerror(errno)};
  drmModeRes* res = drmModeGetResources(fd);
  for (int i = 0; res && i < res->count_crtcs && out.bgr.empty() && out.error.empty(); ++i) {
    drmModeCrtc* crtc = drmModeGetCrtc(fd, res->crtcs[i]);
    if (crtc && crtc->buffer_id && crtc->mode_valid) {
      out.fb_id = crtc->buffer_id;
      drmModeFB* fb = drmModeGetFB(fd, crtc->buffer_id);
      if (!fb || !fb->handle) {
        out.error = "drmModeGetFB gave no handle (not root?)";
      } else if (fb->bpp != 32) {
        out.error = "framebuffer of " + std::to_string(fb->bpp) + " bpp";
      } else {
        drm_mode_map_dumb map{};
        map.handle = fb->handle;
        const std::size_t len = std::size_t(fb->pitch) * fb->height;
        void* p = drmIoctl(fd, DRM_IOCTL_MODE_MAP_DUMB, &map) == 0
                      ? mmap(nullptr, len, PROT_READ, MAP_SHARED, fd, off_t(map.offset))
                      : MAP_FAILED;
        if (p == MAP_FAILED) {
          out.error = std::string("cannot map the scanout buffer: ") + std::strerror(errno);
        } else {
          // XRGB8888 little-endian is B, G, R, X in memory.
          cv::Mat xrgb(int(fb->height), int(fb->width), CV_8UC4, p, fb->pitch);
          cv::Mat bgr(xrgb.size(), CV_8UC3);
          for (int y = 0; y < xrgb.rows; ++y)
            for (int x = 0; x < xrgb.cols; ++x) {
              const cv::Vec4b v = xrgb.at<cv::Vec4b>(y, x);
              bgr.at<cv::Vec3b>(y, x) = {v[0], v[1], v[2]};
            }
          out.bgr = bgr;
          munmap(p, len);
        }
        drm_gem_close close_req{};
        close_req.handle = fb->handle;
        drmIoctl(fd, DRM_IOCTL_GEM_CLOSE, &close_req);
      }
      if (fb) drmModeFreeFB(fb);
    }
    if (crtc) drmModeFreeCrtc(crtc);
  }
  if (res) drmModeFreeResources(res);
  close(fd);
  if (out.bgr.empty() && out.error.empty()) out.error = "no active CRTC";
  return out;
}

TEST(DisplayKmsGuest, ScansOutTheFrameLetterboxedAndRestoresTheConsole) {
  CARMD_REQUIRE_GUEST();
  ASSERT_EQ(access(kCard, F_OK), 0) << "no " << kCard << " in the guest (run-hil.sh adds -device virtio-gpu-pci, "
                                    << "tests/vm/guest-modules.txt loads virtio_gpu)";
  const Scanout before = readScanout();  // the kernel's fbdev console
  DisplayOptions o;
  o.kind = "kms";
  o.drm_device = kCard;
  std::unique_ptr<DisplaySink> sink;
  try {
    sink = openDisplay(o);
  } catch (const DisplayError& e) {
    FAIL() << e.what();
  }
  std::cout << "kms sink: " << sink->description() << "\n";
  const int W = sink->counters().surface_width, H = sink->counters().surface_height;
  ASSERT_GT(W, 0);
  ASSERT_GT(H, 0);
  const FitRect r = fitPreservingAspect(320, 240, W, H);
  // Two frames: the first is set with drmModeSetCrtc at open, these go by page flip.
  for (int round = 0; round < 2; ++round) {
    cv::Mat frame = quadrants(320, 240);
    if (round == 1) cv::flip(frame, frame, -1);  // rotated: white top-left, red bottom-right
    ASSERT_TRUE(sink->show(frame));
    ASSERT_TRUE(waitFor([&] { return sink->counters().last_presented == unsigned(round + 1); }, 20s))
        << "not presented: " << toString(sink->status().state) << " " << sink->status().reason;
    const Scanout s = readScanout();
    ASSERT_TRUE(s.error.empty()) << s.error;
    ASSERT_EQ(s.bgr.size(), cv::Size(W, H));
    saveScreenshot(s.bgr, "kms-" + std::to_string(round));
    const cv::Vec3b red(0, 0, 255), green(0, 255, 0), blue(255, 0, 0), white(255, 255, 255), black(0, 0, 0);
    const cv::Vec3b tl = round ? white : red, tr = round ? blue : green, bl = round ? green : blue, br = round ? red : white;
    auto at = [&](double fx, double fy) { return s.bgr.at<cv::Vec3b>(r.y + int(fy * r.height), r.x + int(fx * r.width)); };
    EXPECT_EQ(at(0.25, 0.25), tl);
    EXPECT_EQ(at(0.75, 0.25), tr);
    EXPECT_EQ(at(0.25, 0.75), bl);
    EXPECT_EQ(at(0.75, 0.75), br);
    if (r.x > 2) {  // pillarbox bars
      EXPECT_EQ(s.bgr.at<cv::Vec3b>(H / 2, r.x - 2), black);
      EXPECT_EQ(s.bgr.at<cv::Vec3b>(H / 2, r.x + r.width + 1), black);
      EXPECT_EQ(cv::countNonZero(s.bgr(cv::Rect(0, 0, r.x - 1, H)).reshape(1)), 0);
    }
    if (r.y > 2) {  // letterbox bars
      EXPECT_EQ(s.bgr.at<cv::Vec3b>(r.y - 2, W / 2), black);
      EXPECT_EQ(cv::countNonZero(s.bgr(cv::Rect(0, 0, W, r.y - 1)).reshape(1)), 0);
    }
  }
  EXPECT_EQ(sink->status().state, DeviceState::Running) << sink->status().reason;
  EXPECT_EQ(sink->counters().modesets, 1u) << "frames after the first went by drmModeSetCrtc, not page flips";
  EXPECT_EQ(sink->counters().presented, 2u);
  sink.reset();
  const Scanout after = readScanout();
  std::cout << "console framebuffer before " << before.fb_id << " (" << before.error << "), after " << after.fb_id << "\n";
  if (before.fb_id) {
    EXPECT_EQ(after.fb_id, before.fb_id) << "the console's framebuffer is not back";
  }
}

TEST(DisplayKmsGuest, ErrorsNameTheConnectors) {
  CARMD_REQUIRE_GUEST();
  ASSERT_EQ(access(kCard, F_OK), 0);
  DisplayOptions o;
  o.kind = "kms";
  o.connector = "HDMI-A-9";
  try {
    openDisplay(o);
    FAIL() << "a connector that does not exist opened";
  } catch (const DisplayError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("no connector HDMI-A-9"), std::string::npos) << m;
    EXPECT_NE(m.find("Virtual-1 connected"), std::string::npos) << m;  // what there is
  }
}

#endif  // CARMD_DISPLAY_HIL_TESTS

}  // namespace
}  // namespace carmd
