#include "drivers/replay_time.hpp"

namespace carmd::drivers {

TimeNs replayTime(const std::vector<TimeNs>& frame_offsets_ns, std::uint64_t k) {
  const std::uint64_t n = frame_offsets_ns.size();
  if (n == 0) return 0;
  const TimeNs last = frame_offsets_ns.back();
  const TimeNs interval = n > 1 ? last / static_cast<TimeNs>(n - 1) : kNsPerS / 15;
  const TimeNs loop_length = last + interval;
  return static_cast<TimeNs>(k / n) * loop_length + frame_offsets_ns[k % n];
}

}  // namespace carmd::drivers
