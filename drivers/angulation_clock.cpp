#include "drivers/angulation_clock.hpp"

#include <algorithm>

namespace carmd::drivers {

CarmClockMapper::CarmClockMapper(ClockMappingConfig config) : config_(config) {}

void CarmClockMapper::reset() { seeded_ = false; }

std::optional<TimeNs> CarmClockMapper::offsetNs() const {
  if (!seeded_) return std::nullopt;
  return static_cast<TimeNs>(offset_);
}

TimeNs CarmClockMapper::map(std::uint64_t carm_time_us, TimeNs host_receive_ns) {
  // Unsigned, modulo 2^64: the C-arm's epoch is arbitrary, and differences of nearby
  // times come out right as signed values whatever the epoch.
  const std::uint64_t carm_ns = carm_time_us * 1000u;
  const std::uint64_t observed = static_cast<std::uint64_t>(host_receive_ns) - carm_ns;
  if (seeded_) {
    const auto carm_step = static_cast<std::int64_t>(carm_ns - last_carm_ns_);
    const TimeNs host_step = std::max<TimeNs>(0, host_receive_ns - last_receive_ns_);
    // Let the estimate rise at the allowed drift, so a slower C-arm clock is followed.
    const auto leak = static_cast<std::uint64_t>(static_cast<double>(host_step) * config_.max_drift_ppm * 1e-6);
    const std::uint64_t leaked = offset_ + leak;
    const auto surprise = static_cast<std::int64_t>(observed - leaked);
    if (carm_step < 0 || surprise > config_.jump_threshold_ns || surprise < -config_.jump_threshold_ns) {
      // Backwards, or far off: a clock jump. (A big step down would be followed by
      // the minimum anyway; it is counted all the same.)
      ++jumps_;
      offset_ = observed;
    } else {
      offset_ = surprise < 0 ? observed : leaked;
    }
  } else {
    offset_ = observed;
    seeded_ = true;
  }
  last_carm_ns_ = carm_ns;
  last_receive_ns_ = host_receive_ns;
  return static_cast<TimeNs>(carm_ns + offset_);
}

}  // namespace carmd::drivers
