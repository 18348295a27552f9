#pragma once
// The frame grabber through V4L2: a Source<Frame> on a capture node
// (MMAP streaming, poll + VIDIOC_DQBUF, copy out, re-queue at once).
// Faults are states (DeviceStatus), not exceptions: a silent device is NoSignal, a
// vanished one is Lost and is reopened with backoff until it is back.
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "core/error.hpp"
#include "core/device_status.hpp"
#include "core/image.hpp"
#include "core/options.hpp"
#include "core/source.hpp"
#include "core/time.hpp"

namespace carmd::drivers {

// The device or its format cannot be had; the message names the device.
class V4l2Error : public RuntimeFailure {
 public:
  using RuntimeFailure::RuntimeFailure;
};

// The pixel formats carmd takes from a grabber. Y10/Y12/Y16 are V4L2's
// little-endian 16-bit containers; YUYV gives its luma; MJPEG is decoded to grey.
enum class CapturePixelFormat { Grey, Y10, Y12, Y16, Yuyv, Mjpeg };

std::uint32_t fourccOf(CapturePixelFormat format);
std::optional<CapturePixelFormat> capturePixelFormatFromFourcc(std::uint32_t fourcc);
// "GREY", "Y10", "Y12", "Y16", "YUYV", "MJPG" (config spelling, case-insensitive on parse).
std::string_view toString(CapturePixelFormat format);
std::optional<CapturePixelFormat> parseCapturePixelFormat(std::string_view text);
// Significant bits of the grey values each format yields (MJPEG decodes to 8).
int significantBits(CapturePixelFormat format);
// A fourcc as its four characters, e.g. "Y16 " (for messages).
std::string fourccText(std::uint32_t fourcc);

// One buffer's bytes as carmd's grey image. `bytes_per_line` is the driver's
// stride (0: tightly packed). Returns nothing when `bytes` is too short for the
// geometry (for MJPEG: when it does not decode to width x height).
std::optional<GreyImage> convertToGrey(CapturePixelFormat format, const std::uint8_t* data, std::size_t bytes,
                                       int width, int height, std::uint32_t bytes_per_line);
// The bytes one frame of `format` needs (MJPEG: 0, its size varies).
std::size_t expectedFrameBytes(CapturePixelFormat format, int width, int height, std::uint32_t bytes_per_line);

// Turns the driver's 32-bit buffer sequence into carmd's stream sequence:
// 0 for the first frame ever, then +1 per frame plus every number the driver
// skipped (its drops). It keeps counting across restarts and reopens so a
// consumer's gap arithmetic never sees the stream go backwards.
class SequenceTracker {
 public:
  struct Step {
    std::uint64_t sequence = 0;  // carmd's stream sequence for this frame
    std::uint64_t dropped = 0;   // frames the driver skipped just before it
  };
  Step observe(std::uint32_t driver_sequence);
  // Streaming restarted (driver sequence starts again): no gap is counted across it.
  void restart() { have_last_ = false; }

 private:
  bool have_last_ = false;
  bool have_any_ = false;
  std::uint32_t last_driver_ = 0;
  std::uint64_t last_stream_ = 0;
};

struct V4l2CaptureOptions {
  // "/dev/videoN", or the card name or bus_info VIDIOC_QUERYCAP reports
  // (e.g. "vivid", "platform:vivid-000"): the first capture node that matches.
  std::string device;
  int width = 1024;
  int height = 1024;
  double fps = 15.0;
  // Tried in this order; the first the device offers (VIDIOC_ENUM_FMT) is set.
  std::vector<CapturePixelFormat> formats = {CapturePixelFormat::Y16,  CapturePixelFormat::Y12,
                                             CapturePixelFormat::Y10,  CapturePixelFormat::Grey,
                                             CapturePixelFormat::Yuyv, CapturePixelFormat::Mjpeg};
  int buffers = 4;  // MMAP buffers requested (at least 4)
  // Watchdog: no frame for this many frame intervals -> "no signal".
  double no_signal_after_intervals = 5.0;
  BackoffOptions reopen_backoff;  // between reopen attempts after a loss

  // The configured grabber ([input.v4l2]); the size is the detector's.
  template <class V>
  void visitFields(V& v) {
    v.field("device", device, "a path, or the card / bus name VIDIOC_QUERYCAP reports");
    v.field("formats", formats, "tried in this order",
            {{"Y16", CapturePixelFormat::Y16}, {"Y12", CapturePixelFormat::Y12}, {"Y10", CapturePixelFormat::Y10},
             {"GREY", CapturePixelFormat::Grey}, {"YUYV", CapturePixelFormat::Yuyv},
             {"MJPG", CapturePixelFormat::Mjpeg}, {"MJPEG", CapturePixelFormat::Mjpeg}});
    v.field("buffers", buffers, "MMAP buffers (at least 4 for a grabber that must never stall)", Range{2, 32});
    v.field("fps", fps, "frame rate asked for", Range{0.5, 240});
    v.field("no_signal_after_frames", no_signal_after_intervals, "no frame for this many intervals: \"no signal\"",
            Range{1, 1000});
  }
};

// What the device actually gave after VIDIOC_S_FMT / VIDIOC_S_PARM.
struct V4l2CaptureFormat {
  std::string path;  // the node in use
  std::string card;
  std::string driver;
  std::string bus_info;
  CapturePixelFormat format = CapturePixelFormat::Grey;
  int width = 0;
  int height = 0;
  std::uint32_t bytes_per_line = 0;
  std::uint32_t size_image = 0;
  double fps = 0.0;        // 0 when the driver does not report a frame interval
  int buffers = 0;         // MMAP buffers granted
  bool kernel_timestamps = false;  // V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC seen on buffers
};

// The device's state (status()): Opening (streaming, no frame yet), Running (frames
// arriving), NoSignal (no frame for the watchdog's interval), Lost (ENODEV, EIO or
// similar: closed, reopening with backoff), Reopening (back, no frame yet), Stopped.
// Reopens and no-signal episodes are counted there; these are the frames'.
struct CaptureCounters {
  std::uint64_t frames = 0;      // frames returned by next(), corrupt ones included
  std::uint64_t drops = 0;       // driver sequence numbers never seen
  std::uint64_t corrupt = 0;     // frames returned with Frame::corrupt (wrong size included)
  std::uint64_t wrong_size = 0;  // bytesused did not match the negotiated format
  std::uint64_t dequeue_stamped = 0;  // frames stamped at dequeue (no kernel monotonic timestamp)
};

class V4l2CaptureSource final : public Source<Frame> {
 public:
  // Opens, negotiates and starts streaming now. Throws V4l2Error naming the
  // device when it cannot be opened, is no capture node, or offers none of the
  // formats: a misconfigured grabber fails at start-up, not in the frame path.
  explicit V4l2CaptureSource(V4l2CaptureOptions options);
  ~V4l2CaptureSource() override;
  V4l2CaptureSource(const V4l2CaptureSource&) = delete;
  V4l2CaptureSource& operator=(const V4l2CaptureSource&) = delete;

  std::string name() const override;
  // Blocks until a frame (corrupt frames are returned flagged); rides out no
  // signal and device loss; empty only after stop().
  std::optional<Frame> next() override;
  void stop() override;

  DeviceStatus status() const { return status_.snapshot(); }
  CaptureCounters counters() const;
  V4l2CaptureFormat format() const;

 private:
  struct Device;  // an open, streaming node: fd and mapped buffers
  bool reopenUntilBack();
  void lose(std::string message);  // the stream is unusable: close, reopen later
  // Blocks until stop() or `timeout_ns`; true when stopped.
  bool waitStopped(TimeNs timeout_ns) const;

  const V4l2CaptureOptions options_;
  const int stop_fd_;  // eventfd: stop() wakes poll()
  std::unique_ptr<Device> device_;  // touched only by the thread in next()
  SequenceTracker sequence_;
  Backoff backoff_;  // touched only by the thread in next()
  DeviceStatusCell status_;
  std::atomic<bool> stopped_{false};

  struct AtomicCounters {
    std::atomic<std::uint64_t> frames{0}, drops{0}, corrupt{0}, wrong_size{0}, dequeue_stamped{0};
  } counters_;
  mutable std::mutex info_mutex_;
  V4l2CaptureFormat format_;
};

// Capture nodes the kernel offers: path, card, bus_info (for "which name do I
// configure?") and the pixel formats each lists, as fourcc text.
struct V4l2CaptureNode {
  std::string path;
  std::string card;
  std::string bus_info;
  std::vector<std::string> formats;
};
std::vector<V4l2CaptureNode> listV4l2CaptureNodes();

// Plumbing the capture and output drivers share (not for other callers).
namespace v4l2_detail {
// ioctl, retried on EINTR.
int xioctl(int fd, unsigned long request, void* arg);
std::string errnoText(int err);
// A NUL-padded fixed-size field of a V4L2 struct as a string.
std::string fixedString(const unsigned char* field, std::size_t size);
// /dev/video* in numeric order (video2 before video10).
std::vector<std::string> videoNodePaths();
// The node to open: `device` itself when it is a path, else the first node
// whose card or bus_info is `device` and whose device caps hold all of
// `required_caps`. Throws V4l2Error listing the `role` ("capture", "output")
// nodes there are.
std::string resolveNode(const std::string& device, std::uint32_t required_caps, const std::string& role);

// A driver's pixel-format table, each format once: its fourcc, its name (and an alias
// config files may also use), and `size`: significant bits (capture) or bytes per
// pixel (output). Out-of-range enum values get `unknown` (fourcc 0, "?").
template <class Format>
struct PixelFormatRow {
  Format format;
  std::uint32_t fourcc;
  std::string_view name;
  std::string_view alias;  // "" for none
  int size;
};
std::string upperCase(std::string_view text);
template <class Format, std::size_t N>
struct PixelFormatTable {
  PixelFormatRow<Format> rows[N];
  PixelFormatRow<Format> unknown;

  constexpr const PixelFormatRow<Format>& of(Format format) const {
    for (const auto& row : rows)
      if (row.format == format) return row;
    return unknown;
  }
  std::optional<Format> withFourcc(std::uint32_t fourcc) const {
    for (const auto& row : rows)
      if (row.fourcc == fourcc) return row.format;
    return std::nullopt;
  }
  // By name or alias, any case.
  std::optional<Format> named(std::string_view text) const {
    const std::string upper = upperCase(text);
    for (const auto& row : rows)
      if (row.name == upper || (!row.alias.empty() && row.alias == upper)) return row.format;
    return std::nullopt;
  }
};
}  // namespace v4l2_detail

}  // namespace carmd::drivers
