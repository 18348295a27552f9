#pragma once
// What a soak's recording says: each fault's recovery time, and the frames the room
// must never have seen (an overlay shown live on stale, corrupt or wrong geometry),
// judged from the run's own records (frames.jsonl) against the schedule and the
// simulator's ground truth.
#include <Eigen/Core>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/time.hpp"
#include "sim/faults.hpp"

namespace carmd::soak {

// The part of one frames.jsonl line the soak judges.
struct SoakRecord {
  std::uint64_t seq = 0;
  TimeNs t_capture_ns = 0;
  TimeNs t_output_ns = 0;
  bool live = false;
  std::optional<TimeNs> angulation_t_ns;  // the sample drawn with, if any
  std::optional<Eigen::Matrix<double, 3, 4>> P;
  Eigen::Matrix4d pose = Eigen::Matrix4d::Identity();  // model -> patient, as drawn
  std::size_t inputs_applied = 0;
};
// Throws std::runtime_error naming the field that is missing.
SoakRecord parseRecord(const nlohmann::json& line);
// Every line of a recording's frames.jsonl; throws naming the file and line.
std::vector<SoakRecord> readRecords(const std::filesystem::path& jsonl);

// Where the overlay truly belongs: the simulator's view and model (identity pose).
struct Truth {
  Eigen::Matrix<double, 3, 4> P;
  std::vector<Eigen::Vector3d> model_points;  // a sample of the centerline points
  double wrong_px = 3.0;  // a live overlay this far (mean, px) from the truth is wrong
};

// Mean image distance between the model drawn with (P, pose) and the truth, px.
double overlayErrorPx(const Truth& truth, const Eigen::Matrix<double, 3, 4>& P, const Eigen::Matrix4d& pose);

// One fault's outcome. The recovery is measured from the fault's end: for device,
// link and registration faults to the first of ten live frames in a row captured
// after it, for the
// mirror control to the first frame that moved the mirror, for the disk to the first
// frame recorded after it; for client faults the soak measures it (probe_ms).
struct FaultOutcome {
  sim::FaultWindow window;
  std::optional<double> recovery_ms;  // none: not recovered before the next fault (or the end)
  std::optional<double> probe_ms;     // client faults: the soak's own probe
  double max_output_gap_ms = 0.0;     // the longest pause between output frames during it
};

struct Judgement {
  std::vector<FaultOutcome> faults;
  std::uint64_t frames = 0;
  std::uint64_t live = 0;
  std::uint64_t live_stale = 0;    // live with no angulation, or one older than stale_after
  std::uint64_t live_corrupt = 0;  // live, captured while the grabber delivered corrupt frames
  std::uint64_t live_wrong = 0;    // live, drawn farther than truth.wrong_px from the truth
  double live_error_px_p50 = 0.0, live_error_px_p99 = 0.0, live_error_px_max = 0.0;
  // The first frames the room should not have seen live, with the nearest fault.
  nlohmann::json examples = nlohmann::json::array();
};

// `records` in capture order; `probes` the soak's own recovery times of client faults,
// by the fault's start.
Judgement judge(const std::vector<SoakRecord>& records, const std::vector<sim::FaultWindow>& schedule,
                const Truth& truth, TimeNs stale_after_ns, const std::map<TimeNs, double>& probes);

nlohmann::json toJson(const Judgement& j, double max_recovery_ms);

}  // namespace carmd::soak
