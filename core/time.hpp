#pragma once
// Monotonic time in nanoseconds: the clock V4L2 drivers stamp buffers with
// (V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC), carried end to end through carmd.
#include <cstdint>

namespace carmd {

using TimeNs = std::int64_t;

TimeNs monotonicNowNs();
// The wall-clock (CLOCK_REALTIME, ns since the Unix epoch) instant of a monotonic
// one, by the two clocks' offset now: for peers that stamp in wall time (OpenIGTLink).
TimeNs wallClockFromMonotonicNs(TimeNs monotonic_ns);

// The period of a stream at `rate_hz`, rounded to the nanosecond: every user of a
// rate (sources and the step-mode pipeline) must agree on it.
TimeNs periodFromRateNs(double rate_hz);

constexpr TimeNs kNsPerMs = 1'000'000;
constexpr TimeNs kNsPerS = 1'000'000'000;

}  // namespace carmd
