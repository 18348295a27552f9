#pragma once
// The preview the web page and /api/frame.jpg show: composited frames encoded
// as JPEG on their own worker thread, newest wins (a frame waiting for the
// encoder is replaced by a newer one, counted), at most preview_fps, and only
// while someone looks (a reader within the last two seconds): with nobody
// watching, the frame loop pays one branch per frame.
#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>

#include "core/time.hpp"
#include "core/worker.hpp"

namespace carmd {

struct PreviewJpeg {
  std::shared_ptr<const std::string> bytes;
  std::uint64_t number = 0;  // 1, 2, ... in encoding order
  std::uint64_t seq = 0;     // the frame's sequence number
  TimeNs t_capture_ns = 0;
  TimeNs t_encoded_ns = 0;
};

struct PreviewCounters {
  std::uint64_t offered = 0;     // frames handed to the encoder
  std::uint64_t encoded = 0;
  std::uint64_t superseded = 0;  // replaced by a newer frame before encoding
};

class PreviewEncoder {
 public:
  PreviewEncoder(double max_fps, int quality);
  ~PreviewEncoder();

  // The frame loop: whether to offer this frame (someone watches and the rate allows).
  bool wanted(TimeNs now_ns) const;
  // Copies `bgr` into the encoder's slot (reusing its buffer).
  void offer(const cv::Mat& bgr, std::uint64_t seq, TimeNs t_capture_ns, TimeNs now_ns);

  // Readers (each call counts as someone watching). The newest JPEG newer than
  // number `after`, waiting up to `timeout`; nullopt on timeout or stop. With
  // `after` 0 (a new viewer) only one encoded within the last second will do: the
  // encoder sleeps while nobody looks, and its last picture may be old.
  std::optional<PreviewJpeg> waitNewer(std::uint64_t after, std::chrono::milliseconds timeout);
  PreviewCounters counters() const;
  void stop();

 private:
  struct Request {
    cv::Mat bgr;
    std::uint64_t seq = 0;
    TimeNs t_capture_ns = 0;
  };
  void watched();

  TimeNs period_ns_;
  int quality_;
  std::atomic<TimeNs> last_watch_ns_{0};
  std::atomic<TimeNs> last_offer_ns_{0};
  std::atomic<std::uint64_t> encoded_{0};
  Worker<Request, PreviewJpeg> worker_;
};

}  // namespace carmd
