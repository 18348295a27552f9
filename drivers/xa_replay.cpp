#include "drivers/xa_replay.hpp"

#include <algorithm>

namespace carmd::drivers {

TimeNs replayTime(const XaRun& run, std::uint64_t k) {
  const std::uint64_t n = run.frames.size();
  if (n == 0) return 0;
  const TimeNs last = run.frame_offsets_ns.empty() ? 0 : run.frame_offsets_ns.back();
  const TimeNs interval = n > 1 ? last / static_cast<TimeNs>(n - 1) : kNsPerS / 15;
  const TimeNs loop_length = last + interval;
  return static_cast<TimeNs>(k / n) * loop_length + run.frame_offsets_ns[k % n];
}

XaReplayFrameSource::XaReplayFrameSource(std::shared_ptr<const XaRun> run, Pacer& pacer, std::uint64_t frames)
    : PacedSource(pacer), run_(std::move(run)), total_(frames == 0 ? run_->frames.size() : frames) {}

std::optional<Frame> XaReplayFrameSource::next() {
  if (k_ >= total_ || run_->frames.empty() || !pacer_.waitUntil(pacer_.origin() + replayTime(*run_, k_))) {
    finish();
    return std::nullopt;
  }
  Frame f;
  f.image = run_->frames[k_ % run_->frames.size()];
  f.t_capture_ns = pacer_.origin() + replayTime(*run_, k_);
  f.sequence = k_++;
  return f;
}

XaReplayAngulationSource::XaReplayAngulationSource(std::shared_ptr<const XaRun> run, Pacer& pacer,
                                                   std::uint64_t frames)
    : PacedSource(pacer), run_(std::move(run)), total_(frames == 0 ? run_->frames.size() : frames) {}

std::optional<Timed<Angulation>> XaReplayAngulationSource::next() {
  if (k_ >= total_ || run_->angulation.empty()) {
    finish();
    return std::nullopt;
  }
  const TimeNs t = pacer_.origin() + std::max<TimeNs>(0, replayTime(*run_, k_) - kLeadNs);
  if (!pacer_.waitUntil(t)) {
    finish();
    return std::nullopt;
  }
  Timed<Angulation> s{t, run_->angulation[k_ % run_->angulation.size()]};
  ++k_;
  return s;
}

}  // namespace carmd::drivers
