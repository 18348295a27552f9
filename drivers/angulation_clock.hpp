#pragma once
// The C-arm's clock onto the host's (docs/angulation-protocol.md, "Clock mapping"):
// every timestamped message the angulation link receives feeds the estimate, and
// Timed<Angulation>::t_ns is the C-arm time mapped onto the host monotonic clock.
#include <cstdint>
#include <optional>

#include "core/time.hpp"

namespace carmd::drivers {

struct ClockMappingConfig {
  // How fast the two clocks may drift apart: the offset estimate rises by this much
  // per host second, so a C-arm clock running slow is followed too.
  double max_drift_ppm = 200.0;
  // An observed offset this far from the estimate is a clock jump (C-arm clock set,
  // C-arm rebooted) or a long reader stall: the estimate is re-seeded.
  TimeNs jump_threshold_ns = 250 * kNsPerMs;
};

// Maps the C-arm's timestamps onto the host monotonic clock: the offset is the
// running minimum of (host receive time - C-arm time), i.e. the least-delayed
// message defines it. Mapped times never lie after their receive time and never
// decrease (two frames read together may map to the same time when the offset
// moves down between them). Not thread-safe (the reader thread owns it).
class CarmClockMapper {
 public:
  explicit CarmClockMapper(ClockMappingConfig config = {});
  // Host monotonic time at which the C-arm time `carm_time_us` was; `host_receive_ns`
  // is when the message carrying it arrived.
  TimeNs map(std::uint64_t carm_time_us, TimeNs host_receive_ns);
  // Forget the estimate (a new connection: the C-arm may have restarted).
  void reset();
  std::uint64_t jumps() const { return jumps_; }  // re-seeds caused by a clock jump
  // Current estimate of host - C-arm time, ns (empty before the first message).
  std::optional<TimeNs> offsetNs() const;

 private:
  ClockMappingConfig config_;
  bool seeded_ = false;
  std::uint64_t offset_ = 0;  // host_ns - carm_ns, modulo 2^64 (the C-arm epoch is arbitrary)
  std::uint64_t last_carm_ns_ = 0;
  TimeNs last_receive_ns_ = 0;
  std::uint64_t jumps_ = 0;
};

}  // namespace carmd::drivers
