#pragma once
// carmd's overlay out as a V4L2 camera: a sink that writes frames to a V4L2
// output node (v4l2loopback, a hardware output). The caller never waits for
// the device: submit() converts and hands the frame to the sink's own writer
// thread (core/worker.hpp, newest frame wins); the writer drops (and counts)
// what the device is not ready for and reopens the node if it goes away.
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "core/device_status.hpp"
#include "core/image.hpp"
#include "core/options.hpp"
#include "core/time.hpp"
#include "core/worker.hpp"

namespace cv {
class Mat;
}

namespace carmd::drivers {

// What the output node receives.
enum class OutputPixelFormat { Grey, Yuyv, Rgb24, Bgr24 };
std::uint32_t fourccOf(OutputPixelFormat format);
std::string_view toString(OutputPixelFormat format);  // "GREY", "YUYV", "RGB3", "BGR3"
std::optional<OutputPixelFormat> parseOutputPixelFormat(std::string_view text);  // also "RGB24", "BGR24"
int bytesPerPixel(OutputPixelFormat format);

// 8-bit pixels in, one tightly packed frame of `format` out. `channels` is 1
// (grey) or 3 (BGR, OpenCV's order); `stride` is the input's bytes per row.
// Colour to grey/YUYV uses BT.601 luma; YUYV is full range (JPEG-style), like
// the grey the overlay starts from. Empty when the input does not fit.
std::vector<std::uint8_t> convertForOutput(OutputPixelFormat format, const std::uint8_t* pixels, int channels,
                                           int width, int height, std::size_t stride);

struct V4l2OutputOptions {
  std::string device;  // "/dev/videoN", or the card name or bus_info of an output node
  int width = 1024;
  int height = 1024;
  OutputPixelFormat format = OutputPixelFormat::Yuyv;
  double fps = 15.0;  // announced with VIDIOC_S_PARM where the node takes it
  BackoffOptions reopen_backoff;  // between reopen attempts after a loss

  // The configured output ([output.v4l2]); size and rate are the input's.
  template <class V>
  void visitFields(V& v) {
    v.field("device", device, "composited frames into a V4L2 output (e.g. v4l2loopback); \"\": none");
    v.field("format", format, "GREY, YUYV, RGB24 or BGR24",
            {{"YUYV", OutputPixelFormat::Yuyv}, {"GREY", OutputPixelFormat::Grey}, {"RGB24", OutputPixelFormat::Rgb24},
             {"BGR24", OutputPixelFormat::Bgr24}});
  }
};

struct V4l2OutputFormat {
  std::string path;
  std::string card;
  std::string driver;
  OutputPixelFormat format = OutputPixelFormat::Yuyv;
  int width = 0;
  int height = 0;
  std::uint32_t bytes_per_line = 0;
  std::uint32_t size_image = 0;
};

struct OutputCounters {
  std::uint64_t submitted = 0;   // submit() calls with a frame of the right shape
  std::uint64_t written = 0;     // frames the device took whole
  std::uint64_t superseded = 0;  // replaced by a newer frame before the writer got to them
  std::uint64_t not_ready = 0;   // the device was not ready (EAGAIN) or gone: dropped
  std::uint64_t rejected = 0;    // submit() with the wrong size or type
  std::uint64_t errors = 0;      // write errors (short writes, device errors)
  std::uint64_t reopens = 0;     // successful reopens after a loss
};

class V4l2OutputSink {
 public:
  // Opens and sets the format now; throws V4l2Error naming the device when it
  // cannot be opened, is no output node or refuses the format.
  explicit V4l2OutputSink(V4l2OutputOptions options);
  ~V4l2OutputSink();
  V4l2OutputSink(const V4l2OutputSink&) = delete;
  V4l2OutputSink& operator=(const V4l2OutputSink&) = delete;

  // CV_8UC1 grey or CV_8UC3 BGR of exactly width x height. Converts on the
  // caller's thread (a copy), never touches the device. False when rejected.
  bool submit(const cv::Mat& image);
  // carmd's grey image (any bits): scaled to 8 bits.
  bool submit(const GreyImage& image);

  OutputCounters counters() const;
  // Running while the node takes frames, Lost while it is gone (reopened with
  // backoff), Stopped once destroyed.
  DeviceStatus status() const { return status_.snapshot(); }
  V4l2OutputFormat format() const;
  std::string lastError() const;

 private:
  struct Device;
  void write(std::vector<std::uint8_t>& frame);
  void retryOpen();
  bool submitPacked(std::vector<std::uint8_t> frame);
  void setError(std::string message);

  const V4l2OutputOptions options_;
  // The writer thread's own after construction.
  std::unique_ptr<Device> device_;
  Backoff backoff_;
  TimeNs next_reopen_ns_ = 0;

  DeviceStatusCell status_;
  struct AtomicCounters {
    std::atomic<std::uint64_t> written{0}, not_ready{0}, rejected{0}, errors{0};
  } counters_;
  mutable std::mutex info_mutex_;
  V4l2OutputFormat format_;
  std::string last_error_;
  Worker<std::vector<std::uint8_t>> writer_;  // last: starts once everything above exists
};

}  // namespace carmd::drivers
