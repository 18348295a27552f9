#include "daemon/preview.hpp"

#include <opencv2/imgcodecs.hpp>
#include <vector>

namespace carmd {
namespace {
constexpr TimeNs kWatchedForNs = 2 * kNsPerS;
}

PreviewEncoder::PreviewEncoder(double max_fps, int quality)
    : period_ns_(periodFromRateNs(max_fps)), quality_(quality) {
  worker_.start({.handle = [this](Request& r, std::uint64_t) -> std::optional<PreviewJpeg> {
    std::vector<uchar> jpeg;
    if (!cv::imencode(".jpg", r.bgr, jpeg, {cv::IMWRITE_JPEG_QUALITY, quality_})) return std::nullopt;
    return PreviewJpeg{std::make_shared<const std::string>(jpeg.begin(), jpeg.end()), ++encoded_, r.seq,
                       r.t_capture_ns, monotonicNowNs()};
  }});
}

PreviewEncoder::~PreviewEncoder() { stop(); }

void PreviewEncoder::stop() { worker_.stop(); }

bool PreviewEncoder::wanted(TimeNs now_ns) const {
  const TimeNs watched = last_watch_ns_.load(std::memory_order_relaxed);
  return watched != 0 && now_ns - watched < kWatchedForNs &&
         now_ns - last_offer_ns_.load(std::memory_order_relaxed) >= period_ns_;
}

void PreviewEncoder::offer(const cv::Mat& bgr, std::uint64_t seq, TimeNs t_capture_ns, TimeNs now_ns) {
  last_offer_ns_.store(now_ns, std::memory_order_relaxed);
  worker_.submitWith([&](Request& slot) {
    bgr.copyTo(slot.bgr);  // reuses the slot's buffer when the size is the same
    slot.seq = seq;
    slot.t_capture_ns = t_capture_ns;
  });
}

void PreviewEncoder::watched() { last_watch_ns_.store(monotonicNowNs(), std::memory_order_relaxed); }

std::optional<PreviewJpeg> PreviewEncoder::waitNewer(std::uint64_t after, std::chrono::milliseconds timeout) {
  watched();
  const TimeNs fresh_from = after == 0 ? monotonicNowNs() - kNsPerS : 0;
  const auto usable = [after, fresh_from](const std::optional<PreviewJpeg>& j) {
    return j && j->number > after && j->t_encoded_ns >= fresh_from;
  };
  // Waits in slices, so that a reader waiting long still counts as watching.
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    const auto left = deadline - std::chrono::steady_clock::now();
    const auto slice = std::min<std::chrono::nanoseconds>(left, std::chrono::milliseconds(500));
    if (slice <= std::chrono::nanoseconds::zero()) return std::nullopt;
    if (auto jpeg = worker_.waitUntil(usable, slice)) return jpeg;
    if (worker_.stopping()) return std::nullopt;
    watched();
  }
}

PreviewCounters PreviewEncoder::counters() const {
  const WorkerCounters c = worker_.counters();
  return {c.submitted, encoded_.load(), c.superseded};
}

}  // namespace carmd
