#include "sim/sources.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace carmd::sim {
namespace {

double lerp(double a, double b, double s) { return a + (b - a) * s; }

}  // namespace

Angulation AngulationTrajectory::at(double t_s) const {
  if (!moves || duration_s <= 0.0 || t_s <= start_s) return from;
  if (t_s >= start_s + duration_s) return to;
  const double s = (t_s - start_s) / duration_s;
  Angulation a = from;
  a.primary_deg = lerp(from.primary_deg, to.primary_deg, s);
  a.secondary_deg = lerp(from.secondary_deg, to.secondary_deg, s);
  a.sid_mm = lerp(from.sid_mm, to.sid_mm, s);
  a.sod_mm = lerp(from.sod_mm, to.sod_mm, s);
  a.table_mm = from.table_mm + (to.table_mm - from.table_mm) * s;
  a.moving = true;
  return a;
}

SimFrameSource::SimFrameSource(FluoroSimulator& fluoro, AngulationTrajectory trajectory, Detector detector,
                               double fps, Pacer& pacer, std::uint64_t max_frames, TimeNs offset_ns)
    : PacedSource(pacer),
      fluoro_(fluoro),
      trajectory_(std::move(trajectory)),
      detector_(detector),
      period_ns_(periodFromRateNs(fps)),
      max_frames_(max_frames),
      offset_ns_(offset_ns) {}

std::optional<Frame> SimFrameSource::next() {
  if ((max_frames_ != 0 && sequence_ >= max_frames_) ||
      !pacer_.waitUntil(tickTime(sequence_, period_ns_) + offset_ns_)) {
    finish();
    return std::nullopt;
  }
  // A grabber that cannot keep up loses frames rather than delivering them late:
  // jump to the newest due tick; the skipped sequence numbers show as gaps.
  const auto due = static_cast<std::uint64_t>(std::max<TimeNs>(0, pacer_.now() - pacer_.origin() - offset_ns_) / period_ns_);
  sequence_ = std::max(sequence_, due);
  if (max_frames_ != 0 && sequence_ >= max_frames_) {
    finish();
    return std::nullopt;
  }
  Frame frame;
  frame.t_capture_ns = tickTime(sequence_, period_ns_) + offset_ns_;
  frame.sequence = sequence_;
  const double t_s = static_cast<double>(frame.t_capture_ns - pacer_.origin()) * 1e-9;
  const CarmView view = makeCarmView(trajectory_.at(t_s), detector_);
  frame.image = catheter_ ? fluoro_.expose(view, sequence_, catheter_->shape(catheter_->tipAt(t_s, catheter_speed_mm_s_)))
                          : fluoro_.expose(view, sequence_);
  ++sequence_;
  return frame;
}

SimAngulationSource::SimAngulationSource(AngulationTrajectory trajectory, double rate_hz, Pacer& pacer)
    : PacedSource(pacer), trajectory_(std::move(trajectory)), period_ns_(periodFromRateNs(rate_hz)) {}

std::optional<Timed<Angulation>> SimAngulationSource::next() {
  if (!waitForTick(k_, period_ns_)) {
    finish();
    return std::nullopt;
  }
  Timed<Angulation> sample;
  sample.t_ns = tickTime(k_, period_ns_);
  sample.value = trajectory_.at(static_cast<double>(sample.t_ns - pacer_.origin()) * 1e-9);
  ++k_;
  return sample;
}

SimMirrorInputSource::SimMirrorInputSource(MirrorScript script, Pacer& pacer)
    : PacedSource(pacer), script_(script), period_ns_(periodFromRateNs(script.rate_hz)) {}

std::optional<MirrorInput> SimMirrorInputSource::next() {
  if (pending_.empty()) {
    if (!waitForTick(k_, period_ns_)) {
      finish();
      return std::nullopt;
    }
    const TimeNs t = tickTime(k_, period_ns_);
    if (k_ == 0) {
      pending_.push_back({t, MirrorAction::SnapAlign, 0.0, 0.0});
    } else {
      // Azimuth A sin(w t), elevation B sin(2 w t): emit their increments over this tick.
      const double dt = 1.0 / script_.rate_hz;
      const double w = 2.0 * std::numbers::pi / script_.period_s;
      const double t1 = static_cast<double>(k_) * dt;
      const double t0 = t1 - dt;
      const double d_az = script_.azimuth_amplitude_deg * (std::sin(w * t1) - std::sin(w * t0));
      const double d_el = script_.elevation_amplitude_deg * (std::sin(2 * w * t1) - std::sin(2 * w * t0));
      pending_.push_back({t, MirrorAction::Orbit, d_az, d_el});
    }
    ++k_;
    std::reverse(pending_.begin(), pending_.end());
  }
  MirrorInput event = pending_.back();
  pending_.pop_back();
  return event;
}

}  // namespace carmd::sim
