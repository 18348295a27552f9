#include "soak/analysis.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <fstream>
#include <limits>
#include <stdexcept>

namespace carmd::soak {
namespace {

Eigen::MatrixXd rowMajor(const nlohmann::json& rows, int r, int c, const char* field) {
  if (!rows.is_array() || static_cast<int>(rows.size()) != r)
    throw std::runtime_error(std::string(field) + ": not a " + std::to_string(r) + "x" + std::to_string(c) + " matrix");
  Eigen::MatrixXd m(r, c);
  for (int i = 0; i < r; ++i) {
    if (!rows[i].is_array() || static_cast<int>(rows[i].size()) != c)
      throw std::runtime_error(std::string(field) + ": row " + std::to_string(i) + " is not " + std::to_string(c) +
                               " numbers");
    for (int k = 0; k < c; ++k) m(i, k) = rows[i][k].get<double>();
  }
  return m;
}

constexpr std::size_t kSteadyFrames = 10;

bool isClientFault(const std::string& kind) { return kind.starts_with("http_") || kind.starts_with("igtl_"); }

double percentileOf(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))];
}

}  // namespace

SoakRecord parseRecord(const nlohmann::json& line) {
  SoakRecord r;
  for (const char* field : {"t_capture_ns", "t_output_ns", "overlay_state", "inputs_applied", "registration"})
    if (!line.contains(field)) throw std::runtime_error(std::string("record without ") + field);
  r.seq = line.value("seq", std::uint64_t{0});
  r.t_capture_ns = line["t_capture_ns"].get<TimeNs>();
  r.t_output_ns = line["t_output_ns"].get<TimeNs>();
  r.live = line["overlay_state"].get<std::string>() == "live";
  r.inputs_applied = line["inputs_applied"].get<std::size_t>();
  if (line.contains("angulation") && line["angulation"].is_object())
    r.angulation_t_ns = line["angulation"].at("t_ns").get<TimeNs>();
  if (line.contains("P") && !line["P"].is_null()) r.P = rowMajor(line["P"], 3, 4, "P");
  r.pose = rowMajor(line["registration"].at("pose"), 4, 4, "registration.pose");
  return r;
}

std::vector<SoakRecord> readRecords(const std::filesystem::path& jsonl) {
  std::ifstream in(jsonl);
  if (!in) throw std::runtime_error(jsonl.string() + ": cannot be read");
  std::vector<SoakRecord> records;
  std::string line;
  for (std::size_t n = 1; std::getline(in, line); ++n) {
    if (line.empty()) continue;
    try {
      records.push_back(parseRecord(nlohmann::json::parse(line)));
    } catch (const std::exception& e) {
      throw std::runtime_error(jsonl.string() + ":" + std::to_string(n) + ": " + e.what());
    }
  }
  return records;
}

double overlayErrorPx(const Truth& truth, const Eigen::Matrix<double, 3, 4>& P, const Eigen::Matrix4d& pose) {
  if (truth.model_points.empty()) return 0.0;
  double sum = 0.0;
  for (const Eigen::Vector3d& x : truth.model_points) {
    const Eigen::Vector4d drawn = pose * x.homogeneous();
    const Eigen::Vector3d a = P * drawn;
    const Eigen::Vector3d b = truth.P * x.homogeneous();
    sum += (a.hnormalized() - b.hnormalized()).norm();
  }
  return sum / static_cast<double>(truth.model_points.size());
}

Judgement judge(const std::vector<SoakRecord>& records, const std::vector<sim::FaultWindow>& schedule,
                const Truth& truth, TimeNs stale_after_ns, const std::map<TimeNs, double>& probes) {
  Judgement j;
  std::vector<double> errors;
  // The fault nearest to t (the one it falls in, else the last one before it).
  auto nearest = [&schedule](TimeNs t) -> const sim::FaultWindow* {
    const sim::FaultWindow* best = nullptr;
    for (const sim::FaultWindow& w : schedule)
      if (w.start_ns <= t) best = &w;
    return best;
  };
  auto example = [&](const SoakRecord& r, const char* what, double error_px) {
    if (j.examples.size() >= 20) return;
    nlohmann::json e = {{"seq", r.seq}, {"t_capture_ns", r.t_capture_ns}, {"what", what}, {"error_px", error_px}};
    if (const sim::FaultWindow* w = nearest(r.t_capture_ns))
      e["fault"] = {{"kind", w->kind},
                    {"ms_after_start", static_cast<double>(r.t_capture_ns - w->start_ns) / kNsPerMs},
                    {"ms_after_end", static_cast<double>(r.t_capture_ns - w->end_ns) / kNsPerMs}};
    j.examples.push_back(e);
  };
  for (const SoakRecord& r : records) {
    ++j.frames;
    if (!r.live) continue;
    ++j.live;
    const double e = r.P ? overlayErrorPx(truth, *r.P, r.pose) : 0.0;
    if (!r.angulation_t_ns || r.t_capture_ns - *r.angulation_t_ns > stale_after_ns) {
      ++j.live_stale;
      example(r, "stale", e);
    }
    for (const sim::FaultWindow& w : schedule)
      if (w.kind == "corrupt_frames" && r.t_capture_ns >= w.start_ns && r.t_capture_ns < w.end_ns) {
        ++j.live_corrupt;
        example(r, "corrupt", e);
      }
    if (r.P) {
      errors.push_back(e);
      if (e > truth.wrong_px) {
        ++j.live_wrong;
        example(r, "wrong", e);
      }
    }
  }
  j.live_error_px_p50 = percentileOf(errors, 0.5);
  j.live_error_px_p99 = percentileOf(errors, 0.99);
  j.live_error_px_max = errors.empty() ? 0.0 : *std::max_element(errors.begin(), errors.end());

  const auto by_output = [](const SoakRecord& r, TimeNs t) { return r.t_capture_ns < t; };
  for (std::size_t i = 0; i < schedule.size(); ++i) {
    const sim::FaultWindow& w = schedule[i];
    const TimeNs next = i + 1 < schedule.size() ? schedule[i + 1].start_ns : std::numeric_limits<TimeNs>::max();
    FaultOutcome o{w, std::nullopt, std::nullopt, 0.0};
    // The longest pause in output during the fault (the disk's: frames are missing from
    // the recording then, not from the output).
    auto it = std::lower_bound(records.begin(), records.end(), w.start_ns, by_output);
    if (w.kind != "disk_full") {
      TimeNs last = it != records.begin() ? std::prev(it)->t_output_ns : w.start_ns;
      for (auto k = it; k != records.end() && k->t_capture_ns < w.end_ns; ++k) {
        o.max_output_gap_ms = std::max(o.max_output_gap_ms, static_cast<double>(k->t_output_ns - last) / kNsPerMs);
        last = k->t_output_ns;
      }
    }
    if (isClientFault(w.kind)) {
      if (auto p = probes.find(w.start_ns); p != probes.end()) o.probe_ms = o.recovery_ms = p->second;
    } else {
      // Back: for the overlay, the first of kSteadyFrames live frames in a row (a
      // fault's after-effect, e.g. the angulation jumping back at the end of a
      // divergence, may come a few frames after its end).
      const auto first = std::lower_bound(records.begin(), records.end(), w.end_ns, by_output);
      for (auto k = first; k != records.end() && k->t_capture_ns < next; ++k) {
        bool back = w.kind == "hid_gone" ? k->inputs_applied > 0 : w.kind == "disk_full" ? true : k->live;
        if (back && w.kind != "hid_gone" && w.kind != "disk_full") {
          auto run = k;
          for (std::size_t n = 0; back && n < kSteadyFrames && run != records.end(); ++n, ++run) back = run->live;
        }
        if (back) {
          o.recovery_ms = std::max(0.0, static_cast<double>(k->t_output_ns - w.end_ns) / kNsPerMs);
          break;
        }
      }
    }
    j.faults.push_back(o);
  }
  return j;
}

nlohmann::json toJson(const Judgement& j, double max_recovery_ms) {
  std::map<std::string, std::vector<const FaultOutcome*>> kinds;
  for (const FaultOutcome& o : j.faults) kinds[o.window.kind].push_back(&o);
  nlohmann::json per_kind = nlohmann::json::object();
  nlohmann::json late = nlohmann::json::array();
  double worst = 0.0;
  std::uint64_t unrecovered = 0;
  for (const auto& [kind, outcomes] : kinds) {
    std::vector<double> rec;
    double gap = 0.0;
    std::uint64_t none = 0;
    for (const FaultOutcome* o : outcomes) {
      gap = std::max(gap, o->max_output_gap_ms);
      if (o->recovery_ms) rec.push_back(*o->recovery_ms);
      else ++none;
      if (!o->recovery_ms || *o->recovery_ms > max_recovery_ms)
        late.push_back({{"kind", kind},
                        {"start_ns", o->window.start_ns},
                        {"end_ns", o->window.end_ns},
                        {"recovery_ms", o->recovery_ms ? nlohmann::json(*o->recovery_ms) : nlohmann::json(nullptr)}});
    }
    const double max = rec.empty() ? 0.0 : *std::max_element(rec.begin(), rec.end());
    worst = std::max(worst, max);
    unrecovered += none;
    per_kind[kind] = {{"count", outcomes.size()},
                      {"recovery_ms_median", percentileOf(rec, 0.5)},
                      {"recovery_ms_max", max},
                      {"not_recovered", none},
                      {"max_output_gap_ms", gap}};
  }
  return {{"faults", j.faults.size()},
          {"per_kind", per_kind},
          {"recovery_ms_max", worst},
          {"not_recovered", unrecovered},
          {"late_or_unrecovered", late},
          {"frames_recorded", j.frames},
          {"frames_live", j.live},
          {"live_while_stale", j.live_stale},
          {"live_while_corrupt", j.live_corrupt},
          {"live_while_wrong", j.live_wrong},
          {"live_examples", j.examples},
          {"live_error_px", {{"p50", j.live_error_px_p50}, {"p99", j.live_error_px_p99}, {"max", j.live_error_px_max}}}};
}

}  // namespace carmd::soak
