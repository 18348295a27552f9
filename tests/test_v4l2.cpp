// The V4L2 capture and output drivers.
// Built twice (tests/v4l2.cmake):
//  - CARMD_V4L2_UNIT_TESTS: carmd_v4l2_tests, everything that needs no device
//    (pixel formats, sequence accounting, error messages); runs on any host.
//  - CARMD_V4L2_HIL_TESTS: carmd_hil_tests, real kernel devices (vivid,
//    v4l2loopback) inside the qemu HIL VM (tests/vm/); elsewhere every test
//    skips saying so.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <iostream>
#include <string>
#include <thread>
#include <vector>

#include "drivers/v4l2_capture.hpp"
#include "drivers/v4l2_output.hpp"

using namespace carmd;
using namespace carmd::drivers;

#ifdef CARMD_V4L2_UNIT_TESTS
#include <linux/videodev2.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

namespace {

void putLe16(std::vector<std::uint8_t>& bytes, std::size_t at, std::uint16_t v) {
  bytes[at] = static_cast<std::uint8_t>(v & 0xff);
  bytes[at + 1] = static_cast<std::uint8_t>(v >> 8);
}

}  // namespace

TEST(V4l2PixelFormat, FourccsAndNamesRoundTrip) {
  for (auto f : {CapturePixelFormat::Grey, CapturePixelFormat::Y10, CapturePixelFormat::Y12, CapturePixelFormat::Y16,
                 CapturePixelFormat::Yuyv, CapturePixelFormat::Mjpeg}) {
    EXPECT_EQ(capturePixelFormatFromFourcc(fourccOf(f)), f);
    EXPECT_EQ(parseCapturePixelFormat(toString(f)), f);
  }
  EXPECT_EQ(fourccOf(CapturePixelFormat::Y16), V4L2_PIX_FMT_Y16);
  EXPECT_EQ(fourccText(V4L2_PIX_FMT_Y16), "Y16 ");
  EXPECT_EQ(parseCapturePixelFormat("mjpeg"), CapturePixelFormat::Mjpeg);
  EXPECT_EQ(parseCapturePixelFormat("y12"), CapturePixelFormat::Y12);
  EXPECT_FALSE(parseCapturePixelFormat("NV12"));
  EXPECT_FALSE(capturePixelFormatFromFourcc(V4L2_PIX_FMT_NV12));
  EXPECT_EQ(parseOutputPixelFormat("rgb24"), OutputPixelFormat::Rgb24);
  EXPECT_EQ(parseOutputPixelFormat("BGR3"), OutputPixelFormat::Bgr24);
  EXPECT_EQ(parseOutputPixelFormat("yuyv"), OutputPixelFormat::Yuyv);
  EXPECT_FALSE(parseOutputPixelFormat("Y16"));
}

TEST(V4l2PixelFormat, Y10Y12Y16AreLittleEndianWordsWithTheirBitDepth) {
  const int w = 3, h = 2;
  const std::uint32_t stride = 8;  // 6 bytes of pixels + 2 bytes of driver padding per row
  const std::uint16_t values[2][3] = {{0x0000, 0x0123, 0x03ff}, {0x0201, 0x0100, 0x0001}};
  for (auto [format, bits] : {std::pair{CapturePixelFormat::Y10, 10}, std::pair{CapturePixelFormat::Y12, 12},
                              std::pair{CapturePixelFormat::Y16, 16}}) {
    std::vector<std::uint8_t> bytes(stride * h, 0xee);  // padding must never leak into pixels
    for (int r = 0; r < h; ++r)
      for (int c = 0; c < w; ++c) putLe16(bytes, r * stride + 2 * c, values[r][c]);
    const auto image = convertToGrey(format, bytes.data(), bytes.size(), w, h, stride);
    ASSERT_TRUE(image) << toString(format);
    EXPECT_EQ(image->bits, bits);
    EXPECT_EQ(image->width, w);
    EXPECT_EQ(image->height, h);
    for (int r = 0; r < h; ++r)
      for (int c = 0; c < w; ++c) EXPECT_EQ(image->at(c, r), values[r][c]) << toString(format) << " " << c << "," << r;
  }
  // The top bits of a 16-bit word a Y12 device leaves set are not signal.
  std::vector<std::uint8_t> noisy(2);
  putLe16(noisy, 0, 0xf123);
  EXPECT_EQ(convertToGrey(CapturePixelFormat::Y12, noisy.data(), 2, 1, 1, 0)->at(0, 0), 0x0123);
  EXPECT_EQ(convertToGrey(CapturePixelFormat::Y16, noisy.data(), 2, 1, 1, 0)->at(0, 0), 0xf123);
}

TEST(V4l2PixelFormat, GreyAndYuyvLuma) {
  const std::vector<std::uint8_t> grey = {10, 20, 30, 0, 40, 50, 60, 0};  // stride 4
  const auto g = convertToGrey(CapturePixelFormat::Grey, grey.data(), grey.size(), 3, 2, 4);
  ASSERT_TRUE(g);
  EXPECT_EQ(g->bits, 8);
  EXPECT_EQ(g->pixels, (std::vector<std::uint16_t>{10, 20, 30, 40, 50, 60}));

  // Y0 U Y1 V: only the Ys are the image.
  const std::vector<std::uint8_t> yuyv = {11, 128, 22, 200, 33, 0, 44, 255};
  const auto y = convertToGrey(CapturePixelFormat::Yuyv, yuyv.data(), yuyv.size(), 2, 2, 0);
  ASSERT_TRUE(y);
  EXPECT_EQ(y->pixels, (std::vector<std::uint16_t>{11, 22, 33, 44}));
}

TEST(V4l2PixelFormat, ABufferTooShortForItsFormatIsRefused) {
  EXPECT_EQ(expectedFrameBytes(CapturePixelFormat::Y16, 4, 3, 0), 24u);
  EXPECT_EQ(expectedFrameBytes(CapturePixelFormat::Y16, 4, 3, 10), 28u);  // last row without its padding
  EXPECT_EQ(expectedFrameBytes(CapturePixelFormat::Mjpeg, 4, 3, 0), 0u);
  const std::vector<std::uint8_t> bytes(23);
  EXPECT_FALSE(convertToGrey(CapturePixelFormat::Y16, bytes.data(), bytes.size(), 4, 3, 0));
  EXPECT_TRUE(convertToGrey(CapturePixelFormat::Grey, bytes.data(), bytes.size(), 4, 3, 0));
}

TEST(V4l2PixelFormat, MjpegDecodesToGreyOfTheNegotiatedSize) {
  cv::Mat original(48, 64, CV_8UC1);
  for (int r = 0; r < original.rows; ++r)
    for (int c = 0; c < original.cols; ++c) original.at<std::uint8_t>(r, c) = static_cast<std::uint8_t>(c * 3 + r);
  std::vector<std::uint8_t> jpeg;
  ASSERT_TRUE(cv::imencode(".jpg", original, jpeg, {cv::IMWRITE_JPEG_QUALITY, 95}));

  const auto image = convertToGrey(CapturePixelFormat::Mjpeg, jpeg.data(), jpeg.size(), 64, 48, 0);
  ASSERT_TRUE(image);
  EXPECT_EQ(image->bits, 8);
  int worst = 0;
  for (int r = 0; r < 48; ++r)
    for (int c = 0; c < 64; ++c)
      worst = std::max(worst, std::abs(int(image->at(c, r)) - int(original.at<std::uint8_t>(r, c))));
  EXPECT_LE(worst, 6) << "JPEG at quality 95 of a smooth ramp";

  // A colour MJPEG stream is read as its luma.
  cv::Mat colour(48, 64, CV_8UC3, cv::Scalar(40, 120, 200));
  ASSERT_TRUE(cv::imencode(".jpg", colour, jpeg));
  const auto luma = convertToGrey(CapturePixelFormat::Mjpeg, jpeg.data(), jpeg.size(), 64, 48, 0);
  ASSERT_TRUE(luma);
  EXPECT_NEAR(luma->at(32, 24), 0.114 * 40 + 0.587 * 120 + 0.299 * 200, 4.0);

  // Other size than negotiated, truncated, or not JPEG at all: refused.
  EXPECT_FALSE(convertToGrey(CapturePixelFormat::Mjpeg, jpeg.data(), jpeg.size(), 32, 48, 0));
  EXPECT_FALSE(convertToGrey(CapturePixelFormat::Mjpeg, jpeg.data(), jpeg.size() / 3, 64, 48, 0));
  const std::vector<std::uint8_t> junk(500, 0x5a);
  EXPECT_FALSE(convertToGrey(CapturePixelFormat::Mjpeg, junk.data(), junk.size(), 64, 48, 0));
}

TEST(V4l2Sequence, GapsAreDropsAndTheStreamSequenceStartsAtZero) {
  SequenceTracker t;
  auto s = t.observe(1000);  // a driver that has been running for a while
  EXPECT_EQ(s.sequence, 0u);
  EXPECT_EQ(s.dropped, 0u);
  s = t.observe(1001);
  EXPECT_EQ(s.sequence, 1u);
  EXPECT_EQ(s.dropped, 0u);
  s = t.observe(1004);  // 1002, 1003 never arrived
  EXPECT_EQ(s.sequence, 4u);
  EXPECT_EQ(s.dropped, 2u);
}

TEST(V4l2Sequence, The32BitDriverCounterWrapsWithoutFalseDrops) {
  SequenceTracker t;
  t.observe(0xfffffffeu);
  auto s = t.observe(0xffffffffu);
  EXPECT_EQ(s.dropped, 0u);
  s = t.observe(0u);
  EXPECT_EQ(s.dropped, 0u);
  EXPECT_EQ(s.sequence, 2u);
  s = t.observe(2u);
  EXPECT_EQ(s.dropped, 1u);
  EXPECT_EQ(s.sequence, 4u);
}

TEST(V4l2Sequence, ARestartedDriverCountNeverMakesTheStreamGoBackwards) {
  SequenceTracker t;
  t.observe(50);
  t.observe(51);
  // The driver went back to 0 without telling (no restart()): not 4 billion drops.
  auto s = t.observe(0);
  EXPECT_EQ(s.dropped, 0u);
  EXPECT_EQ(s.sequence, 2u);
  // A reopen: the driver starts at 0 again, the stream goes on.
  t.restart();
  s = t.observe(0);
  EXPECT_EQ(s.sequence, 3u);
  EXPECT_EQ(s.dropped, 0u);
  s = t.observe(3);
  EXPECT_EQ(s.sequence, 6u);
  EXPECT_EQ(s.dropped, 2u);
}

TEST(V4l2Capture, AMissingPathIsAClearErrorNamingThePath) {
  V4l2CaptureOptions options;
  options.device = "/dev/video-carmd-does-not-exist";
  try {
    V4l2CaptureSource source(options);
    FAIL() << "opened a device that does not exist";
  } catch (const V4l2Error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("/dev/video-carmd-does-not-exist"), std::string::npos) << what;
    EXPECT_NE(what.find("No such file or directory"), std::string::npos) << what;
  }
}

TEST(V4l2Capture, ANonV4l2FileIsRefusedNamingIt) {
  V4l2CaptureOptions options;
  options.device = "/dev/null";
  try {
    V4l2CaptureSource source(options);
    FAIL() << "took /dev/null for a grabber";
  } catch (const V4l2Error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("/dev/null"), std::string::npos) << what;
    EXPECT_NE(what.find("VIDIOC_QUERYCAP"), std::string::npos) << what;
  }
}

TEST(V4l2Capture, AnUnknownCardNameIsAClearErrorNamingIt) {
  V4l2CaptureOptions options;
  options.device = "no-such-grabber";
  try {
    V4l2CaptureSource source(options);
    FAIL();
  } catch (const V4l2Error& e) {
    EXPECT_NE(std::string(e.what()).find("\"no-such-grabber\""), std::string::npos) << e.what();
  }
}

TEST(V4l2Output, AMissingPathIsAClearErrorNamingThePath) {
  V4l2OutputOptions options;
  options.device = "/dev/video-carmd-out-missing";
  try {
    V4l2OutputSink sink(options);
    FAIL();
  } catch (const V4l2Error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("/dev/video-carmd-out-missing"), std::string::npos) << what;
    EXPECT_NE(what.find("No such file or directory"), std::string::npos) << what;
  }
}

TEST(V4l2Output, GreyInGoesOutInEveryFormat) {
  const std::vector<std::uint8_t> grey = {0, 100, 200, 255, 9, 9};  // 2x2, stride 3
  EXPECT_EQ(convertForOutput(OutputPixelFormat::Grey, grey.data(), 1, 2, 2, 3),
            (std::vector<std::uint8_t>{0, 100, 255, 9}));
  EXPECT_EQ(convertForOutput(OutputPixelFormat::Yuyv, grey.data(), 1, 2, 2, 3),
            (std::vector<std::uint8_t>{0, 128, 100, 128, 255, 128, 9, 128}));
  const auto rgb = convertForOutput(OutputPixelFormat::Rgb24, grey.data(), 1, 2, 2, 3);
  ASSERT_EQ(rgb.size(), 12u);
  EXPECT_EQ(rgb[3], 100);
  EXPECT_EQ(rgb[4], 100);
  EXPECT_EQ(rgb[5], 100);
}

TEST(V4l2Output, BgrInIsSwappedOrReducedToLuma) {
  const std::vector<std::uint8_t> bgr = {10, 20, 30, 200, 200, 200};  // one row, 2 pixels
  EXPECT_EQ(convertForOutput(OutputPixelFormat::Rgb24, bgr.data(), 3, 2, 1, 6),
            (std::vector<std::uint8_t>{30, 20, 10, 200, 200, 200}));
  EXPECT_EQ(convertForOutput(OutputPixelFormat::Bgr24, bgr.data(), 3, 2, 1, 6), bgr);
  const auto grey = convertForOutput(OutputPixelFormat::Grey, bgr.data(), 3, 2, 1, 6);
  ASSERT_EQ(grey.size(), 2u);
  EXPECT_NEAR(grey[0], 0.114 * 10 + 0.587 * 20 + 0.299 * 30, 1.0);
  EXPECT_EQ(grey[1], 200);
  // A grey pair in YUYV: its luma, neutral chroma.
  const std::vector<std::uint8_t> neutral = {90, 90, 90, 90, 90, 90};
  EXPECT_EQ(convertForOutput(OutputPixelFormat::Yuyv, neutral.data(), 3, 2, 1, 6),
            (std::vector<std::uint8_t>{90, 128, 90, 128}));
  // Pure blue pushes U up, pure red pushes V up.
  const std::vector<std::uint8_t> blue = {255, 0, 0, 255, 0, 0};
  const auto ub = convertForOutput(OutputPixelFormat::Yuyv, blue.data(), 3, 2, 1, 6);
  EXPECT_GT(ub[1], 200);
  const std::vector<std::uint8_t> red = {0, 0, 255, 0, 0, 255};
  const auto vr = convertForOutput(OutputPixelFormat::Yuyv, red.data(), 3, 2, 1, 6);
  EXPECT_GT(vr[3], 200);
}

TEST(V4l2Output, InputThatCannotFitIsRefused) {
  const std::vector<std::uint8_t> bgr(9, 0);
  EXPECT_TRUE(convertForOutput(OutputPixelFormat::Yuyv, bgr.data(), 3, 3, 1, 9).empty()) << "YUYV needs even width";
  EXPECT_TRUE(convertForOutput(OutputPixelFormat::Grey, bgr.data(), 2, 1, 1, 9).empty()) << "2 channels";
  EXPECT_TRUE(convertForOutput(OutputPixelFormat::Grey, bgr.data(), 3, 3, 1, 8).empty()) << "stride < row";
}
#endif  // CARMD_V4L2_UNIT_TESTS

#ifdef CARMD_V4L2_HIL_TESTS
#include <dirent.h>
#include <fcntl.h>
#include <linux/videodev2.h>
#include <sys/ioctl.h>
#include <unistd.h>

#include <atomic>
#include <fstream>
#include <mutex>
#include <opencv2/core.hpp>

#include "core/source.hpp"

namespace {

using Clock = std::chrono::steady_clock;

// The HIL VM's /init sets this; anywhere else these tests have no devices.
class Hil : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!std::getenv("CARMD_HIL_GUEST"))
      GTEST_SKIP() << "not inside the carmd HIL VM (CARMD_HIL_GUEST unset): `ctest -L '^hil$'` boots it "
                      "(tests/vm/run-hil.sh) and runs these there";
  }
};

template <class Pred>
bool waitFor(Pred pred, std::chrono::milliseconds timeout) {
  const auto end = Clock::now() + timeout;
  while (!pred()) {
    if (Clock::now() > end) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return true;
}

std::string describeNodes() {
  std::string out;
  for (const auto& n : listV4l2CaptureNodes()) {
    out += "\n  " + n.path + " \"" + n.card + "\" " + n.bus_info + ":";
    for (const auto& f : n.formats) out += " " + f;
  }
  return out.empty() ? " none" : out;
}

std::optional<V4l2CaptureNode> nodeWithCard(const std::string& card) {
  for (auto& n : listV4l2CaptureNodes())
    if (n.card == card) return n;
  return std::nullopt;
}

// Collects a running source's frames on its own thread (as the daemon does).
struct Collector {
  explicit Collector(Source<Frame>& source)
      : thread(source, [this](Frame f) {
          std::lock_guard lock(mutex);
          frames.push_back(std::move(f));
        }) {}
  std::size_t count() {
    std::lock_guard lock(mutex);
    return frames.size();
  }
  std::vector<Frame> take() {
    std::lock_guard lock(mutex);
    return std::move(frames);
  }
  // What `f` says of the newest frame (an int, for waits on content), or -1 before any.
  template <class F>
  int newest(F f) {
    std::lock_guard lock(mutex);
    return frames.empty() ? -1 : f(frames.back());
  }
  std::mutex mutex;
  std::vector<Frame> frames;
  SourceThread<Frame> thread;  // last: stops (joins) before the frames go
};

// A V4L2 control by its name (vivid's test controls have no fixed ids).
class Controls {
 public:
  explicit Controls(const std::string& path) : fd_(::open(path.c_str(), O_RDWR | O_NONBLOCK)) {}
  ~Controls() {
    if (fd_ >= 0) ::close(fd_);
  }
  std::optional<std::uint32_t> find(const std::string& name) const {
    v4l2_query_ext_ctrl q{};
    q.id = V4L2_CTRL_FLAG_NEXT_CTRL | V4L2_CTRL_FLAG_NEXT_COMPOUND;
    while (::ioctl(fd_, VIDIOC_QUERY_EXT_CTRL, &q) == 0) {
      if (name == q.name) return q.id;
      q.id |= V4L2_CTRL_FLAG_NEXT_CTRL | V4L2_CTRL_FLAG_NEXT_COMPOUND;
    }
    return std::nullopt;
  }
  bool set(const std::string& name, int value) const {
    const auto id = find(name);
    if (!id) return false;
    v4l2_control c{*id, value};
    return ::ioctl(fd_, VIDIOC_S_CTRL, &c) == 0;
  }

 private:
  int fd_;
};

V4l2CaptureOptions vividOptions(std::vector<CapturePixelFormat> formats) {
  V4l2CaptureOptions o;
  o.device = "vivid";  // by card name, as a suite's config names its grabber
  o.width = 320;
  o.height = 240;
  o.fps = 30;
  o.formats = std::move(formats);
  o.no_signal_after_intervals = 90;  // 3 s: emulation is slow, only the watchdog test wants it short
  return o;
}

// Frames of the loopback test: pixel (x, y) of frame k is (x + 3y + 7k) mod 256,
// so every pixel checks the content and pixel (0, 0) names k (7 * 183 = 1 mod 256).
cv::Mat patternFrame(int k, int width, int height) {
  cv::Mat m(height, width, CV_8UC1);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) m.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>(x + 3 * y + 7 * k);
  return m;
}

// The k a captured frame shows, or -1 when any pixel is off the pattern.
int patternIndex(const GreyImage& image) {
  const int k = (image.at(0, 0) * 183) % 256;
  for (int y = 0; y < image.height; ++y)
    for (int x = 0; x < image.width; ++x)
      if (image.at(x, y) != static_cast<std::uint8_t>(x + 3 * y + 7 * k)) return -1;
  return k;
}

// The vivid platform device, for unbind/bind (a hot-unplug the kernel really does).
std::string vividPlatformDevice() {
  const std::string dir = "/sys/bus/platform/drivers/vivid";
  DIR* d = ::opendir(dir.c_str());
  if (!d) return {};
  std::string found;
  while (dirent* e = ::readdir(d))
    if (std::string(e->d_name).rfind("vivid", 0) == 0) found = e->d_name;
  ::closedir(d);
  return found;
}

bool writeSysfs(const std::string& path, const std::string& value) {
  std::ofstream f(path);
  f << value;
  f.flush();
  return static_cast<bool>(f);
}

}  // namespace

TEST_F(Hil, VividGreyCaptureHasKernelTimestampsAndSequence) {
  ASSERT_TRUE(nodeWithCard("vivid")) << "no vivid capture node; nodes:" << describeNodes();
  V4l2CaptureSource source(vividOptions({CapturePixelFormat::Grey}));
  const auto f = source.format();
  std::cout << "vivid: " << f.path << " " << toString(f.format) << " " << f.width << "x" << f.height << " @ " << f.fps
            << " fps, " << f.buffers << " buffers (asked 320x240 @ 30)\n";
  EXPECT_EQ(f.format, CapturePixelFormat::Grey);
  EXPECT_GT(f.width, 0);
  EXPECT_GT(f.height, 0);
  EXPECT_GE(f.buffers, 4);
  EXPECT_GT(f.fps, 0.0);

  const int n = 15;
  std::vector<Frame> frames;
  std::vector<TimeNs> dequeued_ns;
  const auto t0 = Clock::now();
  for (int i = 0; i < n; ++i) {
    auto frame = source.next();
    ASSERT_TRUE(frame);
    dequeued_ns.push_back(monotonicNowNs());
    frames.push_back(std::move(*frame));
  }
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  std::cout << "vivid: " << n << " frames in " << seconds << " s (" << n / seconds << " fps)\n";

  const auto c = source.counters();
  EXPECT_EQ(c.frames, static_cast<std::uint64_t>(n));
  EXPECT_EQ(c.corrupt, 0u);
  EXPECT_EQ(c.wrong_size, 0u);
  EXPECT_EQ(c.dequeue_stamped, 0u) << "vivid stamps buffers with CLOCK_MONOTONIC";
  EXPECT_TRUE(source.format().kernel_timestamps);
  EXPECT_EQ(source.status().state, DeviceState::Running);
  std::uint64_t gaps = 0;
  for (int i = 0; i < n; ++i) {
    const Frame& fr = frames[i];
    EXPECT_EQ(fr.image.width, f.width);
    EXPECT_EQ(fr.image.height, f.height);
    EXPECT_EQ(fr.image.bits, 8);
    EXPECT_FALSE(fr.corrupt);
    // CLOCK_MONOTONIC from the kernel, close to when we dequeued it. vivid
    // stamps the frame's scheduled end (stream start + (sequence + 1) periods),
    // which its thread may reach up to a period before that time has come.
    const TimeNs period = periodFromRateNs(f.fps);
    EXPECT_LE(fr.t_capture_ns, dequeued_ns[i] + 2 * period) << i;
    EXPECT_GT(fr.t_capture_ns, dequeued_ns[i] - 2 * kNsPerS) << i;
    if (i > 0) {
      EXPECT_GT(fr.t_capture_ns, frames[i - 1].t_capture_ns) << i;
      EXPECT_GT(fr.sequence, frames[i - 1].sequence) << i;
      gaps += fr.sequence - frames[i - 1].sequence - 1;
    }
  }
  EXPECT_EQ(frames[0].sequence, 0u);
  EXPECT_EQ(gaps, c.drops) << "every sequence gap is a counted drop";
  // The test pattern is not black.
  std::uint16_t brightest = 0;
  for (auto v : frames.back().image.pixels) brightest = std::max(brightest, v);
  EXPECT_GT(brightest, 100);
}

TEST_F(Hil, VividEveryFormatCarmdTakesThatItOffers) {
  const auto node = nodeWithCard("vivid");
  ASSERT_TRUE(node) << "nodes:" << describeNodes();
  int tried = 0;
  std::string covered;
  for (auto format : {CapturePixelFormat::Grey, CapturePixelFormat::Y10, CapturePixelFormat::Y12,
                      CapturePixelFormat::Y16, CapturePixelFormat::Yuyv, CapturePixelFormat::Mjpeg}) {
    if (std::find(node->formats.begin(), node->formats.end(), fourccText(fourccOf(format))) == node->formats.end())
      continue;
    SCOPED_TRACE(std::string(toString(format)));
    ++tried;
    covered += " " + std::string(toString(format));
    V4l2CaptureSource source(vividOptions({format}));
    const auto f = source.format();
    EXPECT_EQ(f.format, format);
    for (int i = 0; i < 3; ++i) {
      const auto frame = source.next();
      ASSERT_TRUE(frame);
      EXPECT_FALSE(frame->corrupt);
      EXPECT_EQ(frame->image.bits, significantBits(format));
      EXPECT_EQ(frame->image.width, f.width);
      std::uint16_t brightest = 0;
      for (auto v : frame->image.pixels) {
        ASSERT_LE(v, frame->image.maxValue());
        brightest = std::max(brightest, v);
      }
      // Colour bars: the brightest luma is near the top of the format's range.
      EXPECT_GT(brightest, frame->image.maxValue() / 2);
    }
    EXPECT_EQ(source.counters().wrong_size, 0u);
  }
  std::cout << "vivid formats exercised:" << covered << " (vivid offers:";
  for (const auto& s : node->formats) std::cout << " " << s;
  std::cout << ")\n";
  EXPECT_GE(tried, 2) << "vivid offers GREY and YUYV at least";
}

TEST_F(Hil, VividDroppedAndErrorBuffersAreCounted) {
  V4l2CaptureSource source(vividOptions({CapturePixelFormat::Grey}));
  Controls controls(source.format().path);
  ASSERT_TRUE(controls.find("Percentage of Dropped Buffers")) << "vivid without its error-injection controls";
  ASSERT_TRUE(source.next());
  ASSERT_TRUE(controls.set("Percentage of Dropped Buffers", 50));
  std::vector<Frame> frames;
  for (int i = 0; i < 12; ++i) frames.push_back(*source.next());
  ASSERT_TRUE(controls.set("Percentage of Dropped Buffers", 0));
  std::uint64_t gaps = 0;
  for (std::size_t i = 1; i < frames.size(); ++i) gaps += frames[i].sequence - frames[i - 1].sequence - 1;
  const auto c = source.counters();
  std::cout << "vivid 50% dropped: " << c.drops << " drops over " << c.frames << " frames\n";
  EXPECT_GT(c.drops, 0u);
  EXPECT_GE(c.drops, gaps);

  ASSERT_TRUE(controls.set("Inject V4L2_BUF_FLAG_ERROR", 1));
  bool saw_corrupt = false;
  for (int i = 0; i < 10 && !saw_corrupt; ++i) saw_corrupt = source.next()->corrupt;
  EXPECT_TRUE(saw_corrupt) << "V4L2_BUF_FLAG_ERROR must reach Frame::corrupt";
  EXPECT_EQ(source.counters().corrupt, 1u);
  EXPECT_FALSE(source.next()->corrupt) << "only the injected buffer";
}

TEST_F(Hil, VividFatalStreamingErrorIsRecoveredByReopening) {
  auto options = vividOptions({CapturePixelFormat::Grey});
  options.reopen_backoff.initial = std::chrono::milliseconds(50);
  V4l2CaptureSource source(options);
  Controls controls(source.format().path);
  ASSERT_TRUE(source.next());
  // vb2_queue_error(): every further DQBUF fails (EIO) until the queue is torn down.
  ASSERT_TRUE(controls.set("Inject Fatal Streaming Error", 1));
  for (int i = 0; i < 5 && source.status().reopens == 0; ++i) ASSERT_TRUE(source.next());
  EXPECT_EQ(source.status().reopens, 1u) << source.status().last_error;
  EXPECT_NE(source.status().last_error.find("VIDIOC_DQBUF"), std::string::npos) << source.status().last_error;
  const auto frame = source.next();
  ASSERT_TRUE(frame);
  EXPECT_EQ(source.status().state, DeviceState::Running);
}

TEST_F(Hil, VividSilenceIsNoSignalAndFramesEndIt) {
  auto options = vividOptions({CapturePixelFormat::Grey});
  options.no_signal_after_intervals = 15;  // 0.5 s at 30 fps
  V4l2CaptureSource source(options);
  Controls controls(source.format().path);
  Collector collector(source);
  ASSERT_TRUE(waitFor([&] { return collector.count() >= 2; }, std::chrono::seconds(20)));
  ASSERT_TRUE(controls.set("Percentage of Dropped Buffers", 100));  // the device goes silent
  EXPECT_TRUE(waitFor([&] { return source.status().state == DeviceState::NoSignal; }, std::chrono::seconds(10)))
      << "state " << toString(source.status().state);
  EXPECT_GE(source.status().no_signals, 1u);
  const auto before = collector.count();
  ASSERT_TRUE(controls.set("Percentage of Dropped Buffers", 0));
  EXPECT_TRUE(waitFor([&] { return collector.count() > before && source.status().state == DeviceState::Running; },
                      std::chrono::seconds(10)))
      << "state " << toString(source.status().state);
  collector.thread.stop();
  EXPECT_EQ(source.status().state, DeviceState::Stopped);
}

TEST_F(Hil, StopFromAnotherThreadEndsNextPromptly) {
  V4l2CaptureSource source(vividOptions({CapturePixelFormat::Grey}));
  Controls controls(source.format().path);
  ASSERT_TRUE(controls.set("Percentage of Dropped Buffers", 100));  // next() would block for good
  // Frames already done before the control took effect still come; then next() blocks.
  std::atomic<bool> ended{false};
  std::thread reader([&] {
    while (source.next()) {
    }
    ended = true;
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_FALSE(ended) << "next() returned empty without stop()";
  const auto t0 = Clock::now();
  source.stop();
  reader.join();
  const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  controls.set("Percentage of Dropped Buffers", 0);
  EXPECT_TRUE(ended);
  EXPECT_LT(ms, 1500.0) << "stop() must wake a blocked next(), not leave it to a frame or the watchdog";
  EXPECT_EQ(source.status().state, DeviceState::Stopped);
}

TEST_F(Hil, VividUnplugIsDeviceLostAndReplugIsReopened) {
  const std::string pdev = vividPlatformDevice();
  ASSERT_FALSE(pdev.empty()) << "no vivid platform device under /sys/bus/platform/drivers/vivid";
  auto options = vividOptions({CapturePixelFormat::Grey});
  options.reopen_backoff.initial = std::chrono::milliseconds(50);
  options.reopen_backoff.max = std::chrono::milliseconds(400);
  V4l2CaptureSource source(options);
  Collector collector(source);
  ASSERT_TRUE(waitFor([&] { return collector.count() >= 3; }, std::chrono::seconds(20)));

  const auto t_unplug = Clock::now();
  ASSERT_TRUE(writeSysfs("/sys/bus/platform/drivers/vivid/unbind", pdev)) << "unbind " << pdev;
  EXPECT_TRUE(waitFor([&] { return source.status().state == DeviceState::Lost; }, std::chrono::seconds(10)))
      << "state " << toString(source.status().state);
  std::cout << "vivid unbound: lost after "
            << std::chrono::duration<double, std::milli>(Clock::now() - t_unplug).count() << " ms ("
            << source.status().last_error << ")\n";
  std::this_thread::sleep_for(std::chrono::milliseconds(500));  // reopen attempts fail meanwhile
  EXPECT_EQ(source.status().state, DeviceState::Lost);
  EXPECT_EQ(source.status().reopens, 0u);
  const auto lost_at = collector.count();

  const auto t_replug = Clock::now();
  ASSERT_TRUE(writeSysfs("/sys/bus/platform/drivers/vivid/bind", pdev)) << "bind " << pdev;
  EXPECT_TRUE(waitFor([&] { return collector.count() >= lost_at + 3; }, std::chrono::seconds(30)))
      << "state " << toString(source.status().state) << ", last error: " << source.status().last_error;
  std::cout << "vivid rebound: frames again after "
            << std::chrono::duration<double, std::milli>(Clock::now() - t_replug).count() << " ms on "
            << source.format().path << "\n";
  EXPECT_EQ(source.status().reopens, 1u);
  EXPECT_EQ(source.status().state, DeviceState::Running);
  collector.thread.stop();
  const auto frames = collector.take();
  for (std::size_t i = 1; i < frames.size(); ++i)
    EXPECT_GT(frames[i].sequence, frames[i - 1].sequence) << "the stream sequence goes on across the reopen";
}

TEST_F(Hil, LoopbackCarriesOutputFramesBackToCapture) {
  const int w = 320, h = 240, n = 40;
  V4l2OutputOptions out_options;
  out_options.device = "carmd-loopback";  // the card_label the VM loads v4l2loopback with
  out_options.width = w;
  out_options.height = h;
  out_options.format = OutputPixelFormat::Grey;
  out_options.fps = 20;
  V4l2OutputSink sink(out_options);
  EXPECT_EQ(sink.format().format, OutputPixelFormat::Grey);
  // The loopback's capture side has a format only once the writer wrote one.
  ASSERT_TRUE(sink.submit(patternFrame(0, w, h)));
  ASSERT_TRUE(waitFor([&] { return sink.counters().written >= 1; }, std::chrono::seconds(5))) << sink.lastError();

  V4l2CaptureOptions in_options;
  in_options.device = "carmd-loopback";
  in_options.width = w;
  in_options.height = h;
  in_options.fps = 20;
  in_options.formats = {CapturePixelFormat::Grey};
  in_options.no_signal_after_intervals = 60;
  V4l2CaptureSource source(in_options);
  EXPECT_EQ(source.format().width, w);
  EXPECT_EQ(source.format().height, h);
  Collector collector(source);

  // The pattern index of the newest captured frame (-1: none yet or off the pattern).
  const auto newest_k = [&] { return collector.newest([](const Frame& f) { return patternIndex(f.image); }); };
  const auto t0 = Clock::now();
  for (int k = 1; k <= n; ++k) {
    EXPECT_TRUE(sink.submit(patternFrame(k, w, h)));
    std::this_thread::sleep_for(std::chrono::milliseconds(50));  // 20 fps at most
    // ... and never more than a few frames ahead of the reader: under emulation on a
    // loaded host the capture thread can stall for longer than the loopback's 8 buffers
    // last at 20 fps, and what it then skips is the host's speed, not the driver's.
    waitFor([&] { return newest_k() >= k - 3; }, std::chrono::seconds(10));
  }
  // The last frame written arrives (waited for, not given a fixed time).
  waitFor([&] { return newest_k() >= n; }, std::chrono::seconds(20));
  collector.thread.stop();
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  const auto frames = collector.take();
  const auto in = source.counters();
  const auto out = sink.counters();
  std::cout << "loopback: wrote " << out.written << " (superseded " << out.superseded << ", not ready "
            << out.not_ready << "), captured " << frames.size() << " in " << seconds << " s, drops " << in.drops
            << "\n";
  EXPECT_EQ(out.errors, 0u) << sink.lastError();
  EXPECT_EQ(in.corrupt, 0u);
  EXPECT_GE(frames.size(), static_cast<std::size_t>(n / 2));
  EXPECT_FALSE(source.format().kernel_timestamps) << "v4l2loopback sets no TIMESTAMP_MONOTONIC flag";
  EXPECT_EQ(in.dequeue_stamped, in.frames) << "so the source stamps at dequeue and says so";

  const bool lossless_writer = out.superseded == 0 && out.not_ready == 0;
  int last_k = -1;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const int k = patternIndex(frames[i].image);
    ASSERT_GE(k, 0) << "frame " << i << " is not any frame that was written";
    if (i > 0) {
      EXPECT_GT(k, last_k) << "frames arrive in order, each once";
      const auto dseq = frames[i].sequence - frames[i - 1].sequence;
      // Each write is one loopback sequence number: sequence and content agree.
      if (lossless_writer) {
        EXPECT_EQ(dseq, static_cast<std::uint64_t>(k - last_k)) << "frame " << i;
      }
      EXPECT_GT(frames[i].t_capture_ns, frames[i - 1].t_capture_ns);
    }
    last_k = k;
  }
  EXPECT_EQ(last_k, n) << "the last frame written arrived";
}

TEST_F(Hil, LoopbackShortFrameIsCountedWrongSizeAndCorrupt) {
  const int w = 320, h = 240;
  V4l2OutputOptions out_options;
  out_options.device = "carmd-loopback";
  out_options.width = w;
  out_options.height = h;
  out_options.format = OutputPixelFormat::Grey;
  V4l2OutputSink sink(out_options);
  ASSERT_TRUE(sink.submit(patternFrame(0, w, h)));
  ASSERT_TRUE(waitFor([&] { return sink.counters().written >= 1; }, std::chrono::seconds(5))) << sink.lastError();

  V4l2CaptureOptions in_options;
  in_options.device = "carmd-loopback";
  in_options.width = w;
  in_options.height = h;
  in_options.formats = {CapturePixelFormat::Grey};
  V4l2CaptureSource source(in_options);
  Collector collector(source);
  ASSERT_TRUE(waitFor([&] { return collector.count() >= 1; }, std::chrono::seconds(5)));

  // A second writer puts half a frame in: bytesused is half the format's size.
  const int raw = ::open(sink.format().path.c_str(), O_RDWR);
  ASSERT_GE(raw, 0);
  const std::vector<std::uint8_t> half(static_cast<std::size_t>(w) * h / 2, 0x40);
  EXPECT_EQ(::write(raw, half.data(), half.size()), static_cast<ssize_t>(half.size()));
  ::close(raw);
  ASSERT_TRUE(waitFor([&] { return collector.count() >= 2; }, std::chrono::seconds(5)));
  ASSERT_TRUE(sink.submit(patternFrame(1, w, h)));
  ASSERT_TRUE(waitFor([&] { return collector.count() >= 3; }, std::chrono::seconds(5)));
  collector.thread.stop();

  const auto frames = collector.take();
  ASSERT_EQ(frames.size(), 3u);
  EXPECT_FALSE(frames[0].corrupt);
  EXPECT_TRUE(frames[1].corrupt) << "a frame of the wrong size is never shown as live";
  EXPECT_EQ(frames[1].image.width, w) << "it keeps the negotiated geometry";
  EXPECT_EQ(frames[1].image.height, h);
  EXPECT_FALSE(frames[2].corrupt);
  EXPECT_EQ(patternIndex(frames[2].image), 1) << "and the stream goes on";
  const auto c = source.counters();
  EXPECT_EQ(c.wrong_size, 1u);
  EXPECT_EQ(c.corrupt, 1u);
  EXPECT_EQ(c.drops, 0u);
}

TEST_F(Hil, LoopbackColourOverlayArrivesAsYuyvLuma) {
  const int w = 160, h = 120;
  V4l2OutputOptions out_options;
  out_options.device = "carmd-loopback";
  out_options.width = w;
  out_options.height = h;
  out_options.format = OutputPixelFormat::Yuyv;
  V4l2OutputSink sink(out_options);
  cv::Mat bgr(h, w, CV_8UC3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) bgr.at<cv::Vec3b>(y, x) = cv::Vec3b(uchar(x), uchar(2 * y), uchar(255 - x));
  ASSERT_TRUE(sink.submit(bgr));
  ASSERT_TRUE(waitFor([&] { return sink.counters().written >= 1; }, std::chrono::seconds(5))) << sink.lastError();

  V4l2CaptureOptions in_options;
  in_options.device = "carmd-loopback";
  in_options.width = w;
  in_options.height = h;
  in_options.formats = {CapturePixelFormat::Grey, CapturePixelFormat::Yuyv};  // it offers YUYV only now
  V4l2CaptureSource source(in_options);
  EXPECT_EQ(source.format().format, CapturePixelFormat::Yuyv);
  std::thread writer([&] {
    for (int i = 0; i < 5; ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      sink.submit(bgr);
    }
  });
  const auto frame = source.next();
  writer.join();
  ASSERT_TRUE(frame);
  ASSERT_FALSE(frame->corrupt);
  int worst = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const auto p = bgr.at<cv::Vec3b>(y, x);
      const double luma = 0.114 * p[0] + 0.587 * p[1] + 0.299 * p[2];
      worst = std::max(worst, static_cast<int>(std::abs(frame->image.at(x, y) - luma) + 0.5));
    }
  EXPECT_LE(worst, 1);
}
#endif  // CARMD_V4L2_HIL_TESTS
