#include "core/time.hpp"

#include <cmath>
#include <ctime>

namespace carmd {

TimeNs monotonicNowNs() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<TimeNs>(ts.tv_sec) * kNsPerS + ts.tv_nsec;
}

TimeNs wallClockFromMonotonicNs(TimeNs monotonic_ns) {
  timespec real{}, mono{};
  clock_gettime(CLOCK_REALTIME, &real);
  clock_gettime(CLOCK_MONOTONIC, &mono);
  const TimeNs offset = (static_cast<TimeNs>(real.tv_sec) - mono.tv_sec) * kNsPerS + (real.tv_nsec - mono.tv_nsec);
  return monotonic_ns + offset;
}

TimeNs periodFromRateNs(double rate_hz) { return static_cast<TimeNs>(std::llround(1e9 / rate_hz)); }

}  // namespace carmd
