#pragma once
// `carmd bench register`: the 2D/3D registration evaluated the way van de Kraats et
// al. (IEEE TMI 24(9), 2005) propose. Simulated cases (sim/registration_cases.hpp):
// the simulator's phantom in four C-arm views, start poses drawn evenly over an
// initial mTRE of 0-20 mm, five frame conditions; success = final mTRE < 2 mm; capture
// range, success per initial-error group, accuracy of the successes, warm (refinement
// alone) and cold (feature maps + refinement) runtimes. Real data: the GE phantom's
// four XA views (joint registration as `carmd register` does it, single-view
// refinement from the joint pose, leave-one-view-out). The targets sit next
// to the measured figures with pass/fail; nothing here asserts on timings.
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>

namespace carmd {

struct BenchRegisterOptions {
  bool quick = false;            // CI: fewer cases and variants, every condition and the real phantom
  int cases_per_condition = 0;   // 0: 1000, 100 per initial-error bin (quick: 30)
  std::uint32_t seed = 1;        // start poses, frame variants and noise
  std::string shared_data_dir;   // ../shared/data; empty or missing: the real-phantom part is skipped
  std::string cases_out;         // non-empty: every simulated case as one JSON line here (for study)
};

// The whole report (JSON; fields described in bench_register.cpp's header comment).
nlohmann::json benchRegister(const BenchRegisterOptions& options);

// The same figures as a table for a person.
std::string benchRegisterTable(const nlohmann::json& report);

}  // namespace carmd
