#include "drivers/xa_replay.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace carmd::drivers {

RunPairing pairRuns(const XaRun& a, const XaRun& b) {
  auto length_s = [](const XaRun& r) {
    return r.frame_offsets_ns.empty() ? 0.0 : static_cast<double>(r.frame_offsets_ns.back()) / kNsPerS;
  };
  if (!a.acquisition_start_s || !b.acquisition_start_s)
    return {0, "first frames together: " + std::string(!a.acquisition_start_s ? a.path : b.path) +
                   " has no acquisition time"};
  const double dt = *b.acquisition_start_s - *a.acquisition_start_s;
  constexpr double kSlackS = 1.0;  // DICOM times are often whole seconds
  if (dt > length_s(a) + kSlackS || -dt > length_s(b) + kSlackS) {
    char text[160];
    std::snprintf(text, sizeof text, "first frames together: the runs were acquired %.1f s apart, not at once", dt);
    return {0, text};
  }
  char text[120];
  std::snprintf(text, sizeof text, "acquisition times: plane B starts %.3f s after plane A", dt);
  return {static_cast<TimeNs>(std::llround(dt * kNsPerS)), text};
}

XaReplayFrameSource::XaReplayFrameSource(std::shared_ptr<const XaRun> run, Pacer& pacer, std::uint64_t frames,
                                         TimeNs offset_ns)
    : PacedSource(pacer), run_(std::move(run)), total_(frames == 0 ? run_->frames.size() : frames),
      offset_ns_(offset_ns) {}

std::optional<Frame> XaReplayFrameSource::next() {
  const TimeNs t = pacer_.origin() + offset_ns_ + replayTime(*run_, k_);
  if (k_ >= total_ || run_->frames.empty() || !pacer_.waitUntil(t)) {
    finish();
    return std::nullopt;
  }
  Frame f;
  f.image = run_->frames[k_ % run_->frames.size()];
  f.t_capture_ns = t;
  f.sequence = k_++;
  return f;
}

XaReplayAngulationSource::XaReplayAngulationSource(std::shared_ptr<const XaRun> run, Pacer& pacer,
                                                   std::uint64_t frames, TimeNs offset_ns)
    : PacedSource(pacer), run_(std::move(run)), total_(frames == 0 ? run_->frames.size() : frames),
      offset_ns_(offset_ns) {}

std::optional<Timed<Angulation>> XaReplayAngulationSource::next() {
  if (k_ >= total_ || run_->angulation.empty()) {
    finish();
    return std::nullopt;
  }
  const TimeNs t = pacer_.origin() + std::max<TimeNs>(0, offset_ns_ + replayTime(*run_, k_) - kAngulationLeadNs);
  if (!pacer_.waitUntil(t)) {
    finish();
    return std::nullopt;
  }
  Timed<Angulation> s{t, run_->angulation[k_ % run_->angulation.size()]};
  ++k_;
  return s;
}

}  // namespace carmd::drivers
