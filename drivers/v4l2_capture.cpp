#include "drivers/v4l2_capture.hpp"

#include <fcntl.h>
#include <linux/videodev2.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <opencv2/core/mat.hpp>
#include <opencv2/imgcodecs.hpp>

namespace carmd::drivers {

namespace v4l2_detail {

int xioctl(int fd, unsigned long request, void* arg) {
  int rc;
  do {
    rc = ::ioctl(fd, request, arg);
  } while (rc < 0 && errno == EINTR);
  return rc;
}

std::string upperCase(std::string_view text) {
  std::string upper(text);
  for (auto& c : upper) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  return upper;
}

std::string errnoText(int err) { return std::string(std::strerror(err)) + " (errno " + std::to_string(err) + ")"; }

std::string fixedString(const unsigned char* field, std::size_t size) {
  const char* s = reinterpret_cast<const char*>(field);
  return std::string(s, strnlen(s, size));
}

std::vector<std::string> videoNodePaths() {
  std::vector<std::pair<long, std::string>> numbered;
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator("/dev", ec)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("video", 0) != 0 || name.size() == 5) continue;
    const std::string digits = name.substr(5);
    if (!std::all_of(digits.begin(), digits.end(), [](char c) { return c >= '0' && c <= '9'; })) continue;
    numbered.emplace_back(std::stol(digits), entry.path().string());
  }
  std::sort(numbered.begin(), numbered.end());
  std::vector<std::string> out;
  for (auto& [n, path] : numbered) out.push_back(std::move(path));
  return out;
}

std::string resolveNode(const std::string& device, std::uint32_t required_caps, const std::string& role) {
  if (device.empty()) throw V4l2Error("V4L2 " + role + ": no device configured");
  if (device.front() == '/') return device;
  std::vector<std::string> seen;
  for (const auto& path : videoNodePaths()) {
    const int fd = ::open(path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (fd < 0) continue;
    v4l2_capability cap{};
    const bool ok = xioctl(fd, VIDIOC_QUERYCAP, &cap) == 0;
    ::close(fd);
    const std::uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
    if (!ok || (caps & required_caps) != required_caps) continue;
    const std::string card = fixedString(cap.card, sizeof cap.card);
    const std::string bus = fixedString(cap.bus_info, sizeof cap.bus_info);
    if (card == device || bus == device) return path;
    seen.push_back(path + " \"" + card + "\" (" + bus + ")");
  }
  std::string message = "V4L2 " + role + ": no " + role + " node named \"" + device + "\"";
  if (seen.empty()) {
    message += "; this kernel offers no V4L2 " + role + " node";
  } else {
    message += "; " + role + " nodes:";
    for (const auto& s : seen) message += " " + s;
  }
  throw V4l2Error(message);
}

}  // namespace v4l2_detail

namespace {

using v4l2_detail::errnoText;
using v4l2_detail::fixedString;
using v4l2_detail::xioctl;

// Errors after which the node is gone or unusable until reopened.
bool meansDeviceLost(int err) { return err == ENODEV || err == EIO || err == ENXIO || err == EBADF || err == EPIPE; }

}  // namespace

// ---- pixel formats ------------------------------------------------------------

constexpr v4l2_detail::PixelFormatTable<CapturePixelFormat, 6> kCaptureFormats{
    {{CapturePixelFormat::Grey, V4L2_PIX_FMT_GREY, "GREY", "", 8},
     {CapturePixelFormat::Y10, V4L2_PIX_FMT_Y10, "Y10", "", 10},
     {CapturePixelFormat::Y12, V4L2_PIX_FMT_Y12, "Y12", "", 12},
     {CapturePixelFormat::Y16, V4L2_PIX_FMT_Y16, "Y16", "", 16},
     {CapturePixelFormat::Yuyv, V4L2_PIX_FMT_YUYV, "YUYV", "", 8},
     {CapturePixelFormat::Mjpeg, V4L2_PIX_FMT_MJPEG, "MJPG", "MJPEG", 8}},
    {CapturePixelFormat::Grey, 0, "?", "", 8}};

std::uint32_t fourccOf(CapturePixelFormat format) { return kCaptureFormats.of(format).fourcc; }
std::optional<CapturePixelFormat> capturePixelFormatFromFourcc(std::uint32_t fourcc) {
  return kCaptureFormats.withFourcc(fourcc);
}
std::string_view toString(CapturePixelFormat format) { return kCaptureFormats.of(format).name; }
std::optional<CapturePixelFormat> parseCapturePixelFormat(std::string_view text) { return kCaptureFormats.named(text); }
int significantBits(CapturePixelFormat format) { return kCaptureFormats.of(format).size; }

std::string fourccText(std::uint32_t fourcc) {
  std::string s(4, ' ');
  for (int i = 0; i < 4; ++i) {
    const char c = static_cast<char>((fourcc >> (8 * i)) & 0xff);
    s[i] = (c >= 32 && c < 127) ? c : '?';
  }
  return s;
}

namespace {

int bytesPerPixel(CapturePixelFormat format) {
  switch (format) {
    case CapturePixelFormat::Grey: return 1;
    case CapturePixelFormat::Mjpeg: return 0;
    default: return 2;  // Y10/Y12/Y16 in 16-bit words, YUYV two bytes per pixel
  }
}

}  // namespace

std::size_t expectedFrameBytes(CapturePixelFormat format, int width, int height, std::uint32_t bytes_per_line) {
  const int bpp = bytesPerPixel(format);
  if (bpp == 0 || width <= 0 || height <= 0) return 0;
  const std::size_t row = static_cast<std::size_t>(width) * bpp;
  const std::size_t stride = std::max<std::size_t>(row, bytes_per_line);
  // The last row needs only its pixels, not the stride's padding.
  return stride * static_cast<std::size_t>(height - 1) + row;
}

std::optional<GreyImage> convertToGrey(CapturePixelFormat format, const std::uint8_t* data, std::size_t bytes,
                                       int width, int height, std::uint32_t bytes_per_line) {
  if (width <= 0 || height <= 0 || data == nullptr) return std::nullopt;
  if (format == CapturePixelFormat::Mjpeg) {
    // cv::Mat over the caller's bytes: imdecode only reads them.
    const cv::Mat encoded(1, static_cast<int>(bytes), CV_8UC1, const_cast<std::uint8_t*>(data));
    cv::Mat grey;
    try {
      grey = cv::imdecode(encoded, cv::IMREAD_GRAYSCALE);
    } catch (const cv::Exception&) {
      return std::nullopt;
    }
    if (grey.empty() || grey.cols != width || grey.rows != height || grey.type() != CV_8UC1) return std::nullopt;
    GreyImage out(width, height, 8);
    for (int r = 0; r < height; ++r) {
      const std::uint8_t* src = grey.ptr<std::uint8_t>(r);
      std::copy(src, src + width, out.pixels.begin() + static_cast<std::ptrdiff_t>(r) * width);
    }
    return out;
  }
  if (bytes < expectedFrameBytes(format, width, height, bytes_per_line)) return std::nullopt;
  const std::size_t stride =
      std::max<std::size_t>(static_cast<std::size_t>(width) * bytesPerPixel(format), bytes_per_line);
  GreyImage out(width, height, significantBits(format));
  const std::uint16_t mask = out.maxValue();
  for (int r = 0; r < height; ++r) {
    const std::uint8_t* row = data + stride * static_cast<std::size_t>(r);
    std::uint16_t* dst = out.pixels.data() + static_cast<std::size_t>(r) * width;
    switch (format) {
      case CapturePixelFormat::Grey:
        std::copy(row, row + width, dst);
        break;
      case CapturePixelFormat::Yuyv:  // Y0 U Y1 V: luma on every even byte
        for (int c = 0; c < width; ++c) dst[c] = row[2 * c];
        break;
      default:  // Y10/Y12/Y16: little-endian 16-bit words, unused high bits zero
        for (int c = 0; c < width; ++c)
          dst[c] = static_cast<std::uint16_t>((row[2 * c] | (row[2 * c + 1] << 8)) & mask);
        break;
    }
  }
  return out;
}

// ---- sequence -----------------------------------------------------------------

SequenceTracker::Step SequenceTracker::observe(std::uint32_t driver_sequence) {
  Step step;
  if (!have_any_) {
    step.sequence = 0;
  } else if (!have_last_) {
    step.sequence = last_stream_ + 1;  // after a restart: no gap can be known
  } else {
    // Unsigned difference handles the 32-bit wrap; a step backwards (a driver
    // that restarted its count) is taken as a restart, not as 4 billion drops.
    const std::uint32_t delta = driver_sequence - last_driver_;
    if (delta == 0 || delta > 0x8000'0000u) {
      step.sequence = last_stream_ + 1;
    } else {
      step.dropped = delta - 1u;
      step.sequence = last_stream_ + delta;
    }
  }
  have_any_ = true;
  have_last_ = true;
  last_driver_ = driver_sequence;
  last_stream_ = step.sequence;
  return step;
}

// ---- the device ---------------------------------------------------------------

namespace {

struct Mapping {
  void* address = MAP_FAILED;
  std::size_t length = 0;
};

std::vector<std::uint32_t> captureFourccs(int fd) {
  std::vector<std::uint32_t> out;
  for (std::uint32_t i = 0;; ++i) {
    v4l2_fmtdesc desc{};
    desc.index = i;
    desc.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (xioctl(fd, VIDIOC_ENUM_FMT, &desc) != 0) break;
    out.push_back(desc.pixelformat);
  }
  return out;
}

bool isCaptureNode(const v4l2_capability& cap) {
  const std::uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
  return (caps & V4L2_CAP_VIDEO_CAPTURE) && (caps & V4L2_CAP_STREAMING);
}

}  // namespace

struct V4l2CaptureSource::Device {
  int fd = -1;
  std::vector<Mapping> buffers;
  bool streaming = false;
  V4l2CaptureFormat format;
  std::vector<std::uint8_t> copy;  // one frame's bytes, copied out of the driver's buffer

  Device() = default;
  Device(const Device&) = delete;
  Device& operator=(const Device&) = delete;
  ~Device() {
    if (fd >= 0 && streaming) {
      int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      xioctl(fd, VIDIOC_STREAMOFF, &type);  // fails harmlessly on a vanished node
    }
    for (auto& m : buffers)
      if (m.address != MAP_FAILED) ::munmap(m.address, m.length);
    if (fd >= 0) ::close(fd);
  }

  [[noreturn]] void fail(const std::string& what, int err) const {
    throw V4l2Error("V4L2 capture " + format.path + ": " + what + ": " + errnoText(err));
  }

  static std::unique_ptr<Device> open(const V4l2CaptureOptions& options) {
    auto dev = std::make_unique<Device>();
    V4l2CaptureFormat& f = dev->format;
    f.path = v4l2_detail::resolveNode(options.device, V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING, "capture");
    dev->fd = ::open(f.path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (dev->fd < 0) dev->fail("cannot open", errno);
    const int fd = dev->fd;

    v4l2_capability cap{};
    if (xioctl(fd, VIDIOC_QUERYCAP, &cap) != 0) dev->fail("VIDIOC_QUERYCAP (not a V4L2 device?)", errno);
    f.card = fixedString(cap.card, sizeof cap.card);
    f.driver = fixedString(cap.driver, sizeof cap.driver);
    f.bus_info = fixedString(cap.bus_info, sizeof cap.bus_info);
    if (!isCaptureNode(cap))
      throw V4l2Error("V4L2 capture " + f.path + " (\"" + f.card +
                      "\"): not a single-planar streaming capture node");

    // The first preferred format the device lists.
    const auto offered = captureFourccs(fd);
    std::optional<CapturePixelFormat> chosen;
    for (auto want : options.formats)
      if (std::find(offered.begin(), offered.end(), fourccOf(want)) != offered.end()) {
        chosen = want;
        break;
      }
    if (!chosen) {
      std::string list;
      for (auto fcc : offered) list += (list.empty() ? "" : ", ") + fourccText(fcc);
      std::string wanted;
      for (auto w : options.formats) wanted += (wanted.empty() ? "" : ", ") + std::string(toString(w));
      throw V4l2Error("V4L2 capture " + f.path + " (\"" + f.card + "\"): offers none of " + wanted +
                      " (it offers: " + (list.empty() ? "nothing" : list) + ")");
    }

    v4l2_format fmt{};
    fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    fmt.fmt.pix.width = static_cast<std::uint32_t>(options.width);
    fmt.fmt.pix.height = static_cast<std::uint32_t>(options.height);
    fmt.fmt.pix.pixelformat = fourccOf(*chosen);
    fmt.fmt.pix.field = V4L2_FIELD_NONE;
    if (xioctl(fd, VIDIOC_S_FMT, &fmt) != 0) dev->fail("VIDIOC_S_FMT " + std::string(toString(*chosen)), errno);
    // The driver may have adjusted everything: what it says now is the truth.
    const auto got = capturePixelFormatFromFourcc(fmt.fmt.pix.pixelformat);
    if (!got)
      throw V4l2Error("V4L2 capture " + f.path + ": asked for " + std::string(toString(*chosen)) + ", the driver set " +
                      fourccText(fmt.fmt.pix.pixelformat));
    f.format = *got;
    f.width = static_cast<int>(fmt.fmt.pix.width);
    f.height = static_cast<int>(fmt.fmt.pix.height);
    f.bytes_per_line = fmt.fmt.pix.bytesperline;
    f.size_image = fmt.fmt.pix.sizeimage;
    if (f.width <= 0 || f.height <= 0) throw V4l2Error("V4L2 capture " + f.path + ": driver set an empty frame size");

    // Frame rate: ask, then believe what G_PARM reports.
    v4l2_streamparm parm{};
    parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (xioctl(fd, VIDIOC_G_PARM, &parm) == 0 && (parm.parm.capture.capability & V4L2_CAP_TIMEPERFRAME) &&
        options.fps > 0) {
      parm.parm.capture.timeperframe.numerator = 1000;
      parm.parm.capture.timeperframe.denominator = static_cast<std::uint32_t>(std::lround(options.fps * 1000.0));
      xioctl(fd, VIDIOC_S_PARM, &parm);  // refusal is fine: G_PARM below tells
    }
    parm = {};
    parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (xioctl(fd, VIDIOC_G_PARM, &parm) == 0 && parm.parm.capture.timeperframe.numerator > 0)
      f.fps = static_cast<double>(parm.parm.capture.timeperframe.denominator) /
              parm.parm.capture.timeperframe.numerator;

    v4l2_requestbuffers req{};
    req.count = static_cast<std::uint32_t>(std::max(4, options.buffers));
    req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    req.memory = V4L2_MEMORY_MMAP;
    if (xioctl(fd, VIDIOC_REQBUFS, &req) != 0) dev->fail("VIDIOC_REQBUFS (MMAP)", errno);
    if (req.count < 2)
      throw V4l2Error("V4L2 capture " + f.path + ": driver granted " + std::to_string(req.count) + " MMAP buffers");
    f.buffers = static_cast<int>(req.count);
    dev->buffers.resize(req.count);
    for (std::uint32_t i = 0; i < req.count; ++i) {
      v4l2_buffer buf{};
      buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      buf.memory = V4L2_MEMORY_MMAP;
      buf.index = i;
      if (xioctl(fd, VIDIOC_QUERYBUF, &buf) != 0) dev->fail("VIDIOC_QUERYBUF", errno);
      void* addr = ::mmap(nullptr, buf.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd, buf.m.offset);
      if (addr == MAP_FAILED) dev->fail("mmap of buffer " + std::to_string(i), errno);
      dev->buffers[i] = {addr, buf.length};
      if (xioctl(fd, VIDIOC_QBUF, &buf) != 0) dev->fail("VIDIOC_QBUF", errno);
    }
    int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (xioctl(fd, VIDIOC_STREAMON, &type) != 0) dev->fail("VIDIOC_STREAMON", errno);
    dev->streaming = true;
    return dev;
  }
};

// ---- the source ---------------------------------------------------------------

V4l2CaptureSource::V4l2CaptureSource(V4l2CaptureOptions options)
    : options_(std::move(options)),
      stop_fd_(::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK)),
      backoff_(options_.reopen_backoff),
      status_(options_.device) {
  if (stop_fd_ < 0) throw V4l2Error("V4L2 capture " + options_.device + ": eventfd: " + errnoText(errno));
  try {
    device_ = Device::open(options_);
  } catch (...) {
    ::close(stop_fd_);
    throw;
  }
  format_ = device_->format;
  status_.setDevice(format_.path);
  status_.opened();
}

V4l2CaptureSource::~V4l2CaptureSource() {
  device_.reset();
  ::close(stop_fd_);
}

std::string V4l2CaptureSource::name() const { return "v4l2:" + options_.device; }

void V4l2CaptureSource::stop() {
  stopped_ = true;
  status_.set(DeviceState::Stopped);
  const std::uint64_t one = 1;
  [[maybe_unused]] const auto n = ::write(stop_fd_, &one, sizeof one);
}

CaptureCounters V4l2CaptureSource::counters() const {
  return {counters_.frames.load(), counters_.drops.load(), counters_.corrupt.load(), counters_.wrong_size.load(),
          counters_.dequeue_stamped.load()};
}

V4l2CaptureFormat V4l2CaptureSource::format() const {
  std::lock_guard lock(info_mutex_);
  return format_;
}

void V4l2CaptureSource::lose(std::string message) {
  status_.set(DeviceState::Lost, std::move(message));
  device_.reset();
}

bool V4l2CaptureSource::waitStopped(TimeNs timeout_ns) const {
  if (stopped_) return true;
  pollfd p{stop_fd_, POLLIN, 0};
  const int ms = static_cast<int>(std::max<TimeNs>(1, timeout_ns / kNsPerMs));
  while (::poll(&p, 1, ms) < 0 && errno == EINTR) {
  }
  return stopped_.load();
}

bool V4l2CaptureSource::reopenUntilBack() {
  while (!waitStopped(std::chrono::duration_cast<std::chrono::nanoseconds>(backoff_.next()).count())) {
    try {
      device_ = Device::open(options_);
    } catch (const V4l2Error& e) {
      status_.error(e.what());
      continue;
    }
    {
      std::lock_guard lock(info_mutex_);
      format_ = device_->format;
    }
    backoff_.reset();
    sequence_.restart();
    status_.setDevice(device_->format.path);
    status_.opened();
    return true;
  }
  return false;
}

std::optional<Frame> V4l2CaptureSource::next() {
  while (!stopped_) {
    if (!device_ && !reopenUntilBack()) break;
    Device& dev = *device_;
    const V4l2CaptureFormat& f = dev.format;

    const double fps = f.fps > 0 ? f.fps : (options_.fps > 0 ? options_.fps : 1.0);
    const auto watchdog_ms = static_cast<int>(std::ceil(1000.0 / fps * options_.no_signal_after_intervals));
    pollfd fds[2] = {{dev.fd, POLLIN, 0}, {stop_fd_, POLLIN, 0}};
    const int ready = ::poll(fds, 2, std::max(watchdog_ms, 1));
    if (ready < 0) {
      if (errno == EINTR) continue;
      lose("V4L2 capture " + f.path + ": poll: " + errnoText(errno));
      continue;
    }
    if (fds[1].revents) break;  // stop()
    if (ready == 0) {
      // Watchdog: streaming, but nothing for N frame intervals.
      status_.set(DeviceState::NoSignal, "V4L2 capture " + f.path + ": no frame for " + std::to_string(watchdog_ms) +
                                             " ms");
      continue;
    }

    v4l2_buffer buf{};
    buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    buf.memory = V4L2_MEMORY_MMAP;
    if (xioctl(dev.fd, VIDIOC_DQBUF, &buf) != 0) {
      const int err = errno;
      // Woken without a buffer (e.g. an event) is fine; POLLERR without one is a
      // queue the driver has given up on (vb2's fatal error): it would spin here.
      if (err == EAGAIN && !(fds[0].revents & (POLLERR | POLLHUP | POLLNVAL))) continue;
      // Whatever it was, the stream is unusable: close and reopen.
      lose("V4L2 capture " + f.path + ": VIDIOC_DQBUF: " + errnoText(err) +
           (meansDeviceLost(err) ? " (device lost)" : ""));
      continue;
    }
    const TimeNs dequeued_ns = monotonicNowNs();

    // Copy out and give the buffer straight back: the driver never waits on us.
    const bool in_range = buf.index < dev.buffers.size() && buf.bytesused <= dev.buffers[buf.index].length;
    const std::size_t used = in_range ? buf.bytesused : 0;
    if (in_range) {
      const auto* src = static_cast<const std::uint8_t*>(dev.buffers[buf.index].address);
      dev.copy.assign(src, src + used);
    }
    // QBUF writes the buffer's new (queued) state back into its argument: give
    // it a copy so the dequeued timestamp, sequence and flags stay ours.
    v4l2_buffer requeue = buf;
    if (xioctl(dev.fd, VIDIOC_QBUF, &requeue) != 0) {
      lose("V4L2 capture " + f.path + ": VIDIOC_QBUF: " + errnoText(errno));
      continue;
    }

    Frame frame;
    const bool kernel_stamp = (buf.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
    if (kernel_stamp) {
      frame.t_capture_ns = static_cast<TimeNs>(buf.timestamp.tv_sec) * kNsPerS +
                           static_cast<TimeNs>(buf.timestamp.tv_usec) * 1000;
    } else {
      frame.t_capture_ns = dequeued_ns;  // no kernel monotonic stamp: the dequeue time is the best known
      ++counters_.dequeue_stamped;
    }
    if (kernel_stamp != f.kernel_timestamps) {
      dev.format.kernel_timestamps = kernel_stamp;
      std::lock_guard lock(info_mutex_);
      format_.kernel_timestamps = kernel_stamp;
    }

    const auto step = sequence_.observe(buf.sequence);
    frame.sequence = step.sequence;
    counters_.drops += step.dropped;

    // A size that does not fit the negotiated format is a corrupt frame, of the
    // negotiated geometry (all zero) so consumers never see a surprise shape.
    const bool compressed = f.format == CapturePixelFormat::Mjpeg;
    const std::size_t expected = expectedFrameBytes(f.format, f.width, f.height, f.bytes_per_line);
    const bool size_ok = in_range && used > 0 && (compressed || (used >= expected && used <= std::max<std::size_t>(
                                                                                         expected, f.size_image)));
    std::optional<GreyImage> image;
    if (size_ok) image = convertToGrey(f.format, dev.copy.data(), used, f.width, f.height, f.bytes_per_line);
    if (!size_ok) ++counters_.wrong_size;
    if (image) {
      frame.image = std::move(*image);
    } else {
      frame.image = GreyImage(f.width, f.height, significantBits(f.format));
    }
    frame.corrupt = !image || (buf.flags & V4L2_BUF_FLAG_ERROR) != 0;
    if (frame.corrupt) ++counters_.corrupt;
    ++counters_.frames;
    status_.set(DeviceState::Running);
    return frame;
  }
  status_.set(DeviceState::Stopped);
  return std::nullopt;
}

// ---- inventory ----------------------------------------------------------------

std::vector<V4l2CaptureNode> listV4l2CaptureNodes() {
  std::vector<V4l2CaptureNode> out;
  for (const auto& path : v4l2_detail::videoNodePaths()) {
    const int fd = ::open(path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (fd < 0) continue;
    v4l2_capability cap{};
    if (xioctl(fd, VIDIOC_QUERYCAP, &cap) == 0 && isCaptureNode(cap)) {
      V4l2CaptureNode node{path, fixedString(cap.card, sizeof cap.card),
                           fixedString(cap.bus_info, sizeof cap.bus_info), {}};
      for (auto fcc : captureFourccs(fd)) node.formats.push_back(fourccText(fcc));
      out.push_back(std::move(node));
    }
    ::close(fd);
  }
  return out;
}

}  // namespace carmd::drivers
