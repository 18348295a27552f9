#include "bench/bench_instrument.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "bench/timing.hpp"
#include "core/stats.hpp"
#include "core/time.hpp"
#include "registration/instrument.hpp"
#include "sim/catheter.hpp"
#include "sim/scenario.hpp"

namespace carmd {

using nlohmann::json;

namespace {

struct Tally {
  int frames = 0;
  int visible_in_vessel = 0;  // the truth: tip in the field and inside a vessel
  int within_1mm = 0;
  int tracked_in_vessel = 0;
  int wrong_in_vessel = 0;    // tracked, more than 2 mm from the truth
  int outside_vessels = 0;    // tip in the field, outside every vessel by > 0.5 mm
  int outside_tracked = 0;    // ... and tracked anyway: a wrong place shown
  std::vector<double> error_mm;
  std::vector<double> ms;
  std::map<std::string, int> lost_in_vessel;  // why, where the tip was visible in a vessel
  json wrong = json::array();                  // every tip shown > 2 mm off or outside the vessels

  json toJson() const {
    json j = {{"frames", frames},
              {"visible_in_vessel", visible_in_vessel},
              {"tracked_in_vessel", tracked_in_vessel},
              {"within_1mm", within_1mm},
              {"within_1mm_fraction", visible_in_vessel ? double(within_1mm) / visible_in_vessel : 0.0},
              {"wrong_in_vessel", wrong_in_vessel},
              {"outside_vessels", outside_vessels},
              {"outside_tracked", outside_tracked}};
    if (!error_mm.empty()) {
      j["error_median_mm"] = percentile(error_mm, 0.5);
      j["error_p95_mm"] = percentile(error_mm, 0.95);
    }
    if (!ms.empty()) j["ms"] = timingJson(timingStats(ms));
    j["lost_in_vessel"] = lost_in_vessel;
    j["wrong"] = wrong;
    return j;
  }
  void add(const Tally& o) {
    frames += o.frames;
    visible_in_vessel += o.visible_in_vessel;
    within_1mm += o.within_1mm;
    tracked_in_vessel += o.tracked_in_vessel;
    wrong_in_vessel += o.wrong_in_vessel;
    outside_vessels += o.outside_vessels;
    outside_tracked += o.outside_tracked;
    error_mm.insert(error_mm.end(), o.error_mm.begin(), o.error_mm.end());
    for (const auto& [why, n] : o.lost_in_vessel) lost_in_vessel[why] += n;
    for (const json& w : o.wrong) wrong.push_back(w);
    ms.insert(ms.end(), o.ms.begin(), o.ms.end());
  }
};

bool inField(const CarmView& view, const Eigen::Vector3d& x, double margin_px) {
  const Eigen::Vector2d p = view.project(x);
  const double r = 0.95 * std::min(view.detector.width, view.detector.height) / 2.0 - margin_px;
  return (p - Eigen::Vector2d(view.detector.cx, view.detector.cy)).norm() < r;
}

}  // namespace

json benchInstrument(const BenchInstrumentOptions& options) {
  sim::ScenarioParams params;
  params.phantom.seed = options.seed;
  params.fluoro.seed = params.noiseSeed();
  const Eigen::Vector3d iso = Eigen::Vector3d::Zero();
  sim::Scenario world = sim::buildScenario(params, iso);
  const Detector detector = Detector::centered(512, 512, 0.3);

  // Two catheter runs: to the aneurysm's vessel, and to the deepest leaf and 12 mm on.
  struct Run {
    std::string name;
    sim::CatheterPath path;
  };
  std::vector<Run> runs;
  if (!world.phantom.aneurysms.empty() && world.phantom.aneurysms[0].node >= 0)
    runs.push_back({"to the aneurysm", sim::CatheterPath::toNode(world.phantom, world.phantom.aneurysms[0].node, 0.0)});
  runs.push_back({"past the deepest leaf", sim::CatheterPath::toNode(world.phantom, sim::deepestLeaf(world.phantom), 12.0)});

  std::vector<Angulation> views;
  for (auto [p, s] : std::vector<std::pair<double, double>>{{0, 0}, {30, 15}, {-40, -10}, {60, 0}}) {
    Angulation a;
    a.primary_deg = p;
    a.secondary_deg = s;
    views.push_back(a);
  }
  if (options.quick) views.resize(2);
  const double step = options.quick ? 2 * options.step_mm : options.step_mm;

  // A registration 0.3 mm / 0.3 deg off, in a seeded direction.
  std::mt19937 rng(options.seed);
  std::normal_distribution<double> n01;
  const Eigen::Vector3d axis = Eigen::Vector3d(n01(rng), n01(rng), n01(rng)).normalized();
  const Eigen::Vector3d shift = 0.3 * Eigen::Vector3d(n01(rng), n01(rng), n01(rng)).normalized();
  Eigen::Matrix4d off = Eigen::Matrix4d::Identity();
  const Eigen::Vector3d c = world.model.centroid();
  const Eigen::Matrix3d R = Eigen::AngleAxisd(0.3 * M_PI / 180.0, axis).toRotationMatrix();
  off.topLeftCorner<3, 3>() = R;
  off.topRightCorner<3, 1>() = c - R * c + shift;
  const std::vector<std::pair<std::string, Eigen::Matrix4d>> poses = {{"true pose", Eigen::Matrix4d::Identity()},
                                                                      {"pose 0.3 mm / 0.3 deg off", off}};

  // The contrast in the frames: none (fluoroscopy while steering), diluted, full (a
  // filled vessel on the saturated display hides the wire: lost is the right answer).
  const std::vector<std::pair<std::string, double>> contrasts = {
      {"no contrast", 0.0}, {"contrast 30 %", 0.3}, {"full contrast", 1.0}};

  json report = {{"benchmark", "instrument"},
                 {"seed", options.seed},
                 {"step_mm", step},
                 {"image", {detector.width, detector.height}},
                 {"views", json::array()},
                 {"cases", json::array()}};
  for (const Angulation& a : views) report["views"].push_back({a.primary_deg, a.secondary_deg});
  json all = json::object();
  std::uint64_t frame_index = 0;
  for (const auto& [contrast_name, contrast] : contrasts) {
    sim::FluoroParams fp = world.fluoro->params();
    fp.mu_contrast_per_mm *= contrast;
    sim::FluoroSimulator fluoro(world.volume, fp);
    std::vector<Tally> totals(poses.size());
    for (const Angulation& a : views) {
      const CarmView view = makeCarmView(a, detector);
      for (const Run& run : runs) {
        // The frames are the same for every pose: exposed once.
        std::vector<GreyImage> frames;
        std::vector<Eigen::Vector3d> truth;
        std::vector<double> along;
        for (double s = std::max(0.0, run.path.treeStartMm() - 10.0); s <= run.path.lengthMm(); s += step) {
          frames.push_back(fluoro.expose(view, ++frame_index, run.path.shape(s)));
          truth.push_back(run.path.at(s));
          along.push_back(s);
        }
        for (size_t k = 0; k < poses.size(); ++k) {
          InstrumentTracker tracker;
          Tally t;
          for (size_t f = 0; f < frames.size(); ++f) {
            const TimeNs t0 = monotonicNowNs();
            const InstrumentRecord rec = tracker.update(frames[f], view, world.model, poses[k].second, true);
            t.ms.push_back(static_cast<double>(monotonicNowNs() - t0) * 1e-6);
            ++t.frames;
            if (!inField(view, truth[f], 10.0)) continue;
            const double outside = sim::vesselDistance(world.phantom, truth[f]);
            if (outside <= 0.0) {
              ++t.visible_in_vessel;
              if (rec.tracked) {
                const double e = (*rec.tip_mm - truth[f]).norm();
                ++t.tracked_in_vessel;
                t.error_mm.push_back(e);
                t.within_1mm += e <= 1.0;
                t.wrong_in_vessel += e > 2.0;
                if (e > 2.0)
                  t.wrong.push_back({{"s_mm", along[f]}, {"error_mm", e}, {"view", {a.primary_deg, a.secondary_deg}},
                                     {"tip_px", {rec.tip_px->x(), rec.tip_px->y()}}});
              } else {
                ++t.lost_in_vessel[rec.reason];
              }
            } else if (outside > 0.5) {
              ++t.outside_vessels;
              t.outside_tracked += rec.tracked;
            }
          }
          json j = t.toJson();
          j["contrast"] = contrast_name;
          j["view"] = {a.primary_deg, a.secondary_deg};
          j["run"] = run.name;
          j["pose"] = poses[k].first;
          report["cases"].push_back(j);
          totals[k].add(t);
        }
      }
    }
    for (size_t k = 0; k < poses.size(); ++k) {
      json j = totals[k].toJson();
      j["target_within_1mm_fraction"] = 0.9;
      j["meets"] = j["within_1mm_fraction"].get<double>() >= 0.9 && totals[k].outside_tracked == 0 &&
                   totals[k].wrong_in_vessel == 0;
      all[contrast_name][poses[k].first] = j;
    }
  }
  report["totals"] = all;
  return report;
}

}  // namespace carmd
