#include "soak/schedule.hpp"

#include <algorithm>
#include <random>

namespace carmd::soak {

std::vector<sim::FaultWindow> makeSchedule(const ScheduleParams& params) {
  std::mt19937_64 rng(params.seed);
  auto uniform = [&rng](double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(rng); };
  std::vector<const FaultKind*> kinds;
  for (const FaultKind& k : kFaultKinds)
    if (params.disk_full || k.name != "disk_full") kinds.push_back(&k);

  std::vector<sim::FaultWindow> windows;
  std::vector<const FaultKind*> bag;
  TimeNs t = params.start_ns;
  for (;;) {
    if (bag.empty()) {
      bag = kinds;
      std::shuffle(bag.begin(), bag.end(), rng);
    }
    const FaultKind& kind = *bag.back();
    const auto length = static_cast<TimeNs>(uniform(kind.min_s, kind.max_s) * kNsPerS);
    const auto gap = static_cast<TimeNs>(uniform(params.min_gap_s, params.max_gap_s) * kNsPerS);
    if (t + length + gap > params.end_ns) break;
    bag.pop_back();
    windows.push_back({std::string(kind.name), t, t + length});
    t += length + gap;
  }
  return windows;
}

}  // namespace carmd::soak
