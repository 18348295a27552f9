#pragma once
// `carmd soak`: the simulated pipeline at 30 fps for M minutes under a seeded fault
// schedule (soak/schedule.hpp), run as the suite runs it: `carmd run` in its own
// process with the C-arm link on UDP, the HTTP and OpenIGTLink servers on loopback
// and a recording, supervised from here. The soak makes the faults (the simulated
// devices read theirs from the schedule), restarts a run that dies (a crash), watches
// its memory and open files, and judges the recording (soak/analysis.hpp).
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

namespace carmd::soak {

struct SoakOptions {
  double minutes = 2.0;
  std::uint64_t seed = 1;
  std::string carmd;     // the carmd executable to run (this one)
  std::string work_dir;  // "": a new temporary directory, removed afterwards unless keep
  bool keep = false;
  double warmup_s = 20.0;  // before the first fault: start-up, and the baseline of memory and files
  // Limits the report is judged by (the issue's).
  double max_recovery_ms = 1000.0;
  double max_rss_growth_mb = 5.0;
  // --set section.key=value for the run, over the soak's own configuration.
  std::vector<std::string> sets;
};

// Runs the soak and returns its report; report["pass"] says whether every limit held.
// Throws std::runtime_error when the soak itself cannot run (no port, no carmd).
nlohmann::json runSoak(const SoakOptions& options);

}  // namespace carmd::soak
