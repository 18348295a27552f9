#pragma once
// The per-iteration timings `carmd bench frame-path` and `carmd bench render` report:
// median, p95 and p99 of the samples in ms.
#include <nlohmann/json_fwd.hpp>
#include <vector>

namespace carmd {

struct TimingStats {
  double median, p95, p99;
};

// Floor rank (core/stats.hpp): every figure is one of the measured samples.
TimingStats timingStats(const std::vector<double>& ms);

// {"median_ms", "p95_ms", "p99_ms"}.
nlohmann::json timingJson(const TimingStats& s);

}  // namespace carmd
