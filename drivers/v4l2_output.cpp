#include "drivers/v4l2_output.hpp"

#include <fcntl.h>
#include <linux/videodev2.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <opencv2/core/mat.hpp>
#include <opencv2/imgproc.hpp>

#include "drivers/v4l2_capture.hpp"

namespace carmd::drivers {

using v4l2_detail::errnoText;
using v4l2_detail::fixedString;
using v4l2_detail::xioctl;

constexpr v4l2_detail::PixelFormatTable<OutputPixelFormat, 4> kOutputFormats{
    {{OutputPixelFormat::Grey, V4L2_PIX_FMT_GREY, "GREY", "", 1},
     {OutputPixelFormat::Yuyv, V4L2_PIX_FMT_YUYV, "YUYV", "", 2},
     {OutputPixelFormat::Rgb24, V4L2_PIX_FMT_RGB24, "RGB3", "RGB24", 3},
     {OutputPixelFormat::Bgr24, V4L2_PIX_FMT_BGR24, "BGR3", "BGR24", 3}},
    {OutputPixelFormat::Grey, 0, "?", "", 3}};

std::uint32_t fourccOf(OutputPixelFormat format) { return kOutputFormats.of(format).fourcc; }
std::string_view toString(OutputPixelFormat format) { return kOutputFormats.of(format).name; }
std::optional<OutputPixelFormat> parseOutputPixelFormat(std::string_view text) { return kOutputFormats.named(text); }
int bytesPerPixel(OutputPixelFormat format) { return kOutputFormats.of(format).size; }

namespace {

std::uint8_t clampByte(int v) { return static_cast<std::uint8_t>(std::clamp(v, 0, 255)); }

// YUYV (Y0 U Y1 V per pixel pair) from each pixel's luma and, for colour input, the
// BGR pixels: full-range BT.601 chroma of the pair's mean colour. OpenCV has no
// BGR->YUYV, so only the packing is written here; the luma is cv::cvtColor's.
void packYuyv(const cv::Mat& luma, const cv::Mat* bgr, std::uint8_t* out, std::size_t out_row) {
  for (int r = 0; r < luma.rows; ++r) {
    const std::uint8_t* y = luma.ptr<std::uint8_t>(r);
    std::uint8_t* dst = out + out_row * static_cast<std::size_t>(r);
    for (int c = 0; c < luma.cols; c += 2) {
      int u = 128, v = 128;  // grey input: chroma neutral
      if (bgr) {
        const std::uint8_t* p0 = bgr->ptr<std::uint8_t>(r) + 3 * c;
        const std::uint8_t* p1 = p0 + 3;
        const int b = (p0[0] + p1[0] + 1) / 2, red = (p0[2] + p1[2] + 1) / 2;
        const int mean_y = (y[c] + y[c + 1] + 1) / 2;
        u = 128 + static_cast<int>(std::lround((b - mean_y) * 0.564));
        v = 128 + static_cast<int>(std::lround((red - mean_y) * 0.713));
      }
      dst[2 * c] = y[c];
      dst[2 * c + 1] = clampByte(u);
      dst[2 * c + 2] = y[c + 1];
      dst[2 * c + 3] = clampByte(v);
    }
  }
}

}  // namespace

std::vector<std::uint8_t> convertForOutput(OutputPixelFormat format, const std::uint8_t* pixels, int channels,
                                           int width, int height, std::size_t stride) {
  if (!pixels || (channels != 1 && channels != 3) || width <= 0 || height <= 0 ||
      stride < static_cast<std::size_t>(width) * channels)
    return {};
  if (format == OutputPixelFormat::Yuyv && width % 2 != 0) return {};  // YUYV pairs pixels
  const std::size_t out_row = static_cast<std::size_t>(width) * bytesPerPixel(format);
  std::vector<std::uint8_t> out(out_row * height);
  // Headers over the caller's pixels and over `out`: OpenCV writes the result in place
  // (a destination of the right size and type is never reallocated).
  const cv::Mat in(height, width, channels == 1 ? CV_8UC1 : CV_8UC3, const_cast<std::uint8_t*>(pixels), stride);
  if (format == OutputPixelFormat::Yuyv) {
    cv::Mat luma;
    if (channels == 3)
      cv::cvtColor(in, luma, cv::COLOR_BGR2GRAY);  // BT.601 luma
    else
      luma = in;
    packYuyv(luma, channels == 3 ? &in : nullptr, out.data(), out_row);
    return out;
  }
  cv::Mat dst(height, width, format == OutputPixelFormat::Grey ? CV_8UC1 : CV_8UC3, out.data(), out_row);
  if (channels == 1 && format == OutputPixelFormat::Grey) {
    in.copyTo(dst);
  } else if (channels == 1) {
    cv::cvtColor(in, dst, cv::COLOR_GRAY2BGR);  // the same grey in all three channels: RGB = BGR
  } else if (format == OutputPixelFormat::Grey) {
    cv::cvtColor(in, dst, cv::COLOR_BGR2GRAY);  // BT.601 luma
  } else if (format == OutputPixelFormat::Rgb24) {
    cv::cvtColor(in, dst, cv::COLOR_BGR2RGB);
  } else {
    in.copyTo(dst);
  }
  return out;
}

// ---- the device ---------------------------------------------------------------

namespace {

bool isOutputNode(const v4l2_capability& cap) {
  const std::uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
  return (caps & V4L2_CAP_VIDEO_OUTPUT) != 0;
}

}  // namespace

struct V4l2OutputSink::Device {
  int fd = -1;
  V4l2OutputFormat format;

  Device() = default;
  Device(const Device&) = delete;
  Device& operator=(const Device&) = delete;
  ~Device() {
    if (fd >= 0) ::close(fd);
  }
  std::size_t frameBytes() const { return static_cast<std::size_t>(format.bytes_per_line) * format.height; }

  static std::unique_ptr<Device> open(const V4l2OutputOptions& options) {
    auto dev = std::make_unique<Device>();
    V4l2OutputFormat& f = dev->format;
    f.path = v4l2_detail::resolveNode(options.device, V4L2_CAP_VIDEO_OUTPUT, "output");
    const auto fail = [&](const std::string& what, int err) {
      throw V4l2Error("V4L2 output " + f.path + ": " + what + ": " + errnoText(err));
    };
    // Non-blocking: a device that is not ready answers EAGAIN, it never stalls us.
    dev->fd = ::open(f.path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (dev->fd < 0) fail("cannot open", errno);
    v4l2_capability cap{};
    if (xioctl(dev->fd, VIDIOC_QUERYCAP, &cap) != 0) fail("VIDIOC_QUERYCAP (not a V4L2 device?)", errno);
    f.card = fixedString(cap.card, sizeof cap.card);
    f.driver = fixedString(cap.driver, sizeof cap.driver);
    if (!isOutputNode(cap)) throw V4l2Error("V4L2 output " + f.path + " (\"" + f.card + "\"): not an output node");
    const std::uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
    if (!(caps & V4L2_CAP_READWRITE))
      throw V4l2Error("V4L2 output " + f.path + " (\"" + f.card + "\"): does not take write()");

    const int bpp = bytesPerPixel(options.format);
    v4l2_format fmt{};
    fmt.type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
    fmt.fmt.pix.width = static_cast<std::uint32_t>(options.width);
    fmt.fmt.pix.height = static_cast<std::uint32_t>(options.height);
    fmt.fmt.pix.pixelformat = fourccOf(options.format);
    fmt.fmt.pix.field = V4L2_FIELD_NONE;
    fmt.fmt.pix.bytesperline = static_cast<std::uint32_t>(options.width * bpp);
    fmt.fmt.pix.sizeimage = static_cast<std::uint32_t>(options.width * bpp * options.height);
    fmt.fmt.pix.colorspace = V4L2_COLORSPACE_SRGB;
    if (xioctl(dev->fd, VIDIOC_S_FMT, &fmt) != 0) fail("VIDIOC_S_FMT " + std::string(toString(options.format)), errno);
    // We convert into exactly this layout, so it must be what we asked for.
    if (fmt.fmt.pix.pixelformat != fourccOf(options.format) ||
        static_cast<int>(fmt.fmt.pix.width) != options.width || static_cast<int>(fmt.fmt.pix.height) != options.height)
      throw V4l2Error("V4L2 output " + f.path + ": asked for " + std::string(toString(options.format)) + " " +
                      std::to_string(options.width) + "x" + std::to_string(options.height) + ", the driver set " +
                      fourccText(fmt.fmt.pix.pixelformat) + " " + std::to_string(fmt.fmt.pix.width) + "x" +
                      std::to_string(fmt.fmt.pix.height));
    f.format = options.format;
    f.width = options.width;
    f.height = options.height;
    f.bytes_per_line = std::max<std::uint32_t>(fmt.fmt.pix.bytesperline, static_cast<std::uint32_t>(options.width * bpp));
    f.size_image = fmt.fmt.pix.sizeimage;

    if (options.fps > 0) {
      v4l2_streamparm parm{};
      parm.type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
      parm.parm.output.timeperframe.numerator = 1000;
      parm.parm.output.timeperframe.denominator = static_cast<std::uint32_t>(std::lround(options.fps * 1000.0));
      xioctl(dev->fd, VIDIOC_S_PARM, &parm);  // advisory: a node without it still takes frames
    }
    return dev;
  }
};

namespace {
WorkerOptions writerOptions() {
  WorkerOptions o;
  o.idle_tick = std::chrono::milliseconds(50);  // a lost device is retried even when no frame comes
  return o;
}
}  // namespace

V4l2OutputSink::V4l2OutputSink(V4l2OutputOptions options)
    : options_(std::move(options)), device_(Device::open(options_)), backoff_(options_.reopen_backoff),
      status_(device_->format.path), format_(device_->format), writer_(writerOptions()) {
  status_.set(DeviceState::Running);
  writer_.start({.handle = [this](std::vector<std::uint8_t>& frame, std::uint64_t) -> std::optional<std::monostate> {
                   write(frame);
                   return std::monostate{};
                 },
                 .tick = [this](bool) { retryOpen(); }});
}

V4l2OutputSink::~V4l2OutputSink() {
  writer_.stop();
  status_.set(DeviceState::Stopped);
}

OutputCounters V4l2OutputSink::counters() const {
  const WorkerCounters w = writer_.counters();
  OutputCounters c;
  c.submitted = w.submitted;
  c.written = counters_.written.load();
  c.superseded = w.superseded;
  c.not_ready = counters_.not_ready.load();
  c.rejected = counters_.rejected.load();
  c.errors = counters_.errors.load();
  c.reopens = status_.snapshot().reopens;
  return c;
}

V4l2OutputFormat V4l2OutputSink::format() const {
  std::lock_guard lock(info_mutex_);
  return format_;
}

std::string V4l2OutputSink::lastError() const {
  std::lock_guard lock(info_mutex_);
  return last_error_;
}

void V4l2OutputSink::setError(std::string message) {
  std::lock_guard lock(info_mutex_);
  last_error_ = std::move(message);
}

bool V4l2OutputSink::submitPacked(std::vector<std::uint8_t> frame) {
  if (frame.empty()) {
    ++counters_.rejected;
    return false;
  }
  writer_.submit(std::move(frame));
  return true;
}

bool V4l2OutputSink::submit(const cv::Mat& image) {
  const bool fits = (image.type() == CV_8UC1 || image.type() == CV_8UC3) && image.cols == options_.width &&
                    image.rows == options_.height;
  if (!fits) {
    ++counters_.rejected;
    return false;
  }
  return submitPacked(convertForOutput(options_.format, image.ptr<std::uint8_t>(0), image.channels(), image.cols,
                                       image.rows, image.step[0]));
}

bool V4l2OutputSink::submit(const GreyImage& image) {
  if (image.width != options_.width || image.height != options_.height ||
      image.pixels.size() != static_cast<std::size_t>(image.width) * image.height) {
    ++counters_.rejected;
    return false;
  }
  const int shift = std::max(0, image.bits - 8);
  std::vector<std::uint8_t> grey(image.pixels.size());
  std::transform(image.pixels.begin(), image.pixels.end(), grey.begin(),
                 [shift](std::uint16_t v) { return static_cast<std::uint8_t>(std::min<int>(v >> shift, 255)); });
  return submitPacked(convertForOutput(options_.format, grey.data(), 1, image.width, image.height,
                                       static_cast<std::size_t>(image.width)));
}

void V4l2OutputSink::retryOpen() {
  if (device_ || monotonicNowNs() < next_reopen_ns_) return;
  try {
    device_ = Device::open(options_);
    {
      std::lock_guard lock(info_mutex_);
      format_ = device_->format;
    }
    backoff_.reset();
    status_.set(DeviceState::Running);  // counts the reopen
  } catch (const V4l2Error& e) {
    setError(e.what());
    status_.set(DeviceState::Lost, e.what());  // still lost: only the reason changes
    next_reopen_ns_ = backoff_.dueFrom(monotonicNowNs());
  }
}

void V4l2OutputSink::write(std::vector<std::uint8_t>& frame) {
  if (!device_) {
    ++counters_.not_ready;
    return;
  }
  // The device's row stride may exceed ours: pad rows when it does.
  const std::size_t want = device_->frameBytes();
  if (frame.size() != want) {
    const std::size_t row = static_cast<std::size_t>(device_->format.width) * bytesPerPixel(device_->format.format);
    std::vector<std::uint8_t> padded(want, 0);
    for (int r = 0; r < device_->format.height; ++r)
      std::copy_n(frame.data() + row * r, row, padded.data() + device_->format.bytes_per_line * r);
    frame.swap(padded);
  }
  ssize_t n;
  do {
    n = ::write(device_->fd, frame.data(), frame.size());
  } while (n < 0 && errno == EINTR);
  if (n == static_cast<ssize_t>(frame.size())) {
    ++counters_.written;
    return;
  }
  if (n < 0 && errno == EAGAIN) {
    ++counters_.not_ready;
    return;
  }
  const int err = errno;
  ++counters_.errors;
  if (n >= 0) {
    setError("V4L2 output " + device_->format.path + ": short write " + std::to_string(n) + " of " +
             std::to_string(frame.size()) + " bytes");
    status_.error(lastError());
    return;
  }
  // Gone or broken: close and reopen with backoff.
  setError("V4L2 output " + device_->format.path + ": write: " + errnoText(err));
  status_.error(lastError());
  device_.reset();
  status_.set(DeviceState::Lost, lastError());
  next_reopen_ns_ = monotonicNowNs() + std::chrono::duration_cast<std::chrono::nanoseconds>(backoff_.current()).count();
}

}  // namespace carmd::drivers
