#include "bench/timing.hpp"

#include <nlohmann/json.hpp>

#include "core/stats.hpp"

namespace carmd {

TimingStats timingStats(const std::vector<double>& ms) {
  return {percentile(ms, 0.5, PercentileRank::Floor), percentile(ms, 0.95, PercentileRank::Floor),
          percentile(ms, 0.99, PercentileRank::Floor)};
}

nlohmann::json timingJson(const TimingStats& s) { return {{"median_ms", s.median}, {"p95_ms", s.p95}, {"p99_ms", s.p99}}; }

}  // namespace carmd
