// The report's fields:
//   simulated.conditions[]: per frame condition (clean, noise, missing, distractor,
//     washin): bins[] (initial mTRE 0-2 ... 18-20 mm: cases, success_rate,
//     median_final_mtre_mm), capture_range_mm (the largest bin edge up to which every
//     bin succeeds >= 95 %), groups (success for starts within 10 mm / 5 deg and
//     20 mm / 10 deg: translation of the targets' centroid and rotation angle),
//     successes (mean / median final mTRE), status counts, warm_refine_ms (the
//     refinement alone on prebuilt 512^2 maps), cold_ms (that frame's feature maps +
//     the refinement), features_ms (per frame).
//   simulated.joint_two_view: the same for refineViews on two views of a noisy frame.
//   real_phantom: joint, single_view[], leave_one_out[] (mm at the isocentre), or
//     skipped + reason.
//   targets[]: the targets with the measured value and pass.
//   peer: null until the ITK intensity-based peer (bench/itk_peer.hpp) is wired.
#include "bench/bench_register.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iomanip>
#include <numbers>
#include <optional>
#include <sstream>
#include <vector>

#ifdef CARMD_HAVE_ITK
#include "bench/itk_peer.hpp"
#endif
#include "core/error.hpp"
#include "core/progress.hpp"
#include "core/stats.hpp"
#include "daemon/register.hpp"
#include "drivers/xa_run.hpp"
#include "registration/global_search.hpp"
#include "registration/refine.hpp"
#include "registration/tracker.hpp"
#include "registration/vessel_features.hpp"
#include "registration/vtk_centerlines.hpp"
#include "sim/registration_cases.hpp"
#include "sim/rng.hpp"
#include "sim/scenario.hpp"

namespace carmd {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

double msSince(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

constexpr double kSuccessMm = 2.0;      // van de Kraats: a registration within 2 mm mTRE succeeded
// An accepted pose this far off is a wrong overlay shown as good (a single view
// leaves ~1-2 mm of depth and out-of-plane error that its own image cannot see).
constexpr double kWrongMm = 5.0;
constexpr double kBinMm = 2.0;
constexpr int kBins = 10;               // initial mTRE 0-20 mm
constexpr double kCaptureSuccess = 0.95;
constexpr double kTargetRadiusMm = 30.0;
constexpr int kDefaultCases = 1000;  // 100 per 2 mm bin; ~1 min on two cores
constexpr int kQuickCases = 30;

struct NamedAngulation {
  const char* name;
  double primary_deg, secondary_deg;
};
// Frontal, two obliques with cranial tilt and one caudal: the usual neuro/coronary set.
constexpr std::array<NamedAngulation, 4> kViews = {{{"AP", 0, 0},
                                                    {"LAO30/CRAN15", 30, 15},
                                                    {"RAO35/CRAN25", -35, 25},
                                                    {"LAO55/CAUD20", 55, -20}}};
constexpr std::array<size_t, 2> kJointViews = {0, 1};  // 33 deg apart: no depth prior needed

struct Group {
  const char* name;
  double max_translation_mm, max_rotation_deg, target_success;
};
constexpr std::array<Group, 2> kGroups = {
    {{"within_10mm_5deg", 10.0, 5.0, 0.95}, {"within_20mm_10deg", 20.0, 10.0, 0.90}}};

constexpr double kWarmTargetMs = 5.0;
constexpr double kColdTargetMs = 50.0;
constexpr double kAccuracyTargetMm = 0.5;
constexpr double kRealTargetMm = 0.5;

struct Quantiles {
  double median = 0.0, p90 = 0.0;
};

// Nearest rank: every figure is one of the measured samples.
Quantiles quantiles(const std::vector<double>& v) {
  return {percentile(v, 0.5, PercentileRank::Nearest), percentile(v, 0.9, PercentileRank::Nearest)};
}

json quantilesJson(const std::vector<double>& v) {
  const Quantiles q = quantiles(v);
  return {{"median", q.median}, {"p90", q.p90}, {"samples", v.size()}};
}

double median(std::vector<double> v) { return percentile(std::move(v), 0.5, PercentileRank::Nearest); }

// ---------------------------------------------------------------------------------
// Simulated cases.

struct SimFrame {
  RegistrationView view;
  GreyImage image;  // the frame itself, for the intensity-based peer
  size_t view_index = 0;
  double features_ms = 0.0;
};

struct CaseResult {
  double initial_mtre = 0.0, final_mtre = 0.0;
  double rotation_deg = 0.0, translation_mm = 0.0;
  double refine_ms = 0.0, features_ms = 0.0;
  RegistrationStatus status = RegistrationStatus::Failed;
  std::string reason;
  std::vector<ViewFit> fits;
  std::optional<double> reached_mtre;  // of the pose the solver reached, before the gate's verdict
  bool searched = false;               // the refinement was refused and the local search ran
  double search_ms = 0.0;              // ... its time (not in refine_ms)
};

struct SimWorld {
  sim::Scenario scenario;
  std::vector<CarmView> views;
  std::vector<Eigen::Vector3d> targets;
};

SimWorld buildWorld() {
  SimWorld w;
  w.scenario = sim::buildScenario(sim::ScenarioParams{}, Eigen::Vector3d::Zero());
  for (const NamedAngulation& a : kViews)
    w.views.push_back(makeCarmView(Angulation{a.primary_deg, a.secondary_deg, 1000, 750},
                                   Detector::centered(512, 512, 0.3)));
  w.targets = sim::targetPoints(w.scenario.model, kTargetRadiusMm);
  return w;
}

SimFrame exposeFrame(const sim::ConditionFrames& source, const SimWorld& w, size_t view_index, std::uint64_t index) {
  SimFrame f;
  f.view_index = view_index;
  f.view.view = w.views[view_index];
  f.image = source.expose(f.view.view, index);
  const auto t0 = Clock::now();
  f.view.maps = computeFeatureMaps(f.image);
  f.features_ms = msSince(t0);
  return f;
}

// Case i: initial-mTRE bin i % kBins (uniform inside it), frame set (i / kBins) % sets.
// A set of one frame is the tracking path (one view, translation in the detector
// plane); a larger set is refined jointly (3D translation).
std::vector<CaseResult> runCases(const SimWorld& w, const std::vector<std::vector<SimFrame>>& frame_sets, int cases,
                                 std::uint64_t seed, const std::string& condition) {
  sim::Rng rng(seed);
  std::vector<CaseResult> out;
  Progress progress("bench register: " + condition, cases);
  for (int i = 0; i < cases; ++i) {
    progress.set(i, "case " + std::to_string(i + 1) + " of " + std::to_string(cases));
    const std::vector<SimFrame>& frames = frame_sets[static_cast<size_t>(i / kBins) % frame_sets.size()];
    const double requested = (i % kBins + rng.uniform()) * kBinMm;
    std::optional<std::array<Eigen::Vector3d, 2>> plane;
    if (frames.size() == 1) plane = std::array{frames[0].view.view.u, frames[0].view.view.v};
    const sim::Perturbation start = sim::perturbationWithTargetError(rng, w.targets, requested, {}, plane);
    CaseResult c;
    c.initial_mtre = start.mtre_mm;
    c.rotation_deg = start.rotation_deg;
    c.translation_mm = start.translation_mm;
    for (const SimFrame& f : frames) c.features_ms += f.features_ms;
    std::vector<RegistrationView> views;
    for (const SimFrame& f : frames) views.push_back(f.view);
    const auto t0 = Clock::now();  // the copies above are not the refinement
    // What the tracker does (recoverNear), in its two steps, timed apart: refine, and
    // where the gate refuses, search nearby.
    RefineResult r = refineViews(w.scenario.model, views, start.pose);
    c.refine_ms = msSince(t0);
    if (searchable(r)) {
      c.searched = true;
      const auto t1 = Clock::now();
      RefineResult found = searchNear(w.scenario.model, views, start.pose);
      c.search_ms = msSince(t1);
      if (found.record.status != RegistrationStatus::Failed) r = std::move(found);
    }
    const Eigen::Matrix4d& pose = r.record.pose;
    c.status = r.record.status;
    c.reason = r.record.reason;
    c.fits = r.views;
    if (r.reached_pose) c.reached_mtre = sim::meanTargetError(w.targets, *r.reached_pose);
    c.final_mtre = sim::meanTargetError(w.targets, pose);
    out.push_back(c);
  }
  return out;
}

bool succeeded(const CaseResult& c) { return c.final_mtre < kSuccessMm; }

json caseStatsJson(const std::vector<CaseResult>& cases, const std::vector<double>& features_ms) {
  json bins = json::array();
  double capture = 0.0;
  bool capturing = true;
  for (int b = 0; b < kBins; ++b) {
    const double from = b * kBinMm, to = (b + 1) * kBinMm;
    int n = 0, ok = 0;
    std::vector<double> finals;
    for (const CaseResult& c : cases) {
      if (c.initial_mtre < from || c.initial_mtre >= to) continue;
      ++n;
      ok += succeeded(c);
      finals.push_back(c.final_mtre);
    }
    const double rate = n > 0 ? static_cast<double>(ok) / n : 0.0;
    capturing = capturing && n > 0 && rate >= kCaptureSuccess;
    if (capturing) capture = to;
    bins.push_back({{"from_mm", from},
                    {"to_mm", to},
                    {"cases", n},
                    {"success_rate", n > 0 ? json(rate) : json(nullptr)},
                    {"median_final_mtre_mm", n > 0 ? json(median(finals)) : json(nullptr)}});
  }
  json groups = json::object();
  for (const Group& g : kGroups) {
    int n = 0, ok = 0;
    for (const CaseResult& c : cases) {
      if (c.translation_mm > g.max_translation_mm || c.rotation_deg > g.max_rotation_deg) continue;
      ++n;
      ok += succeeded(c);
    }
    groups[g.name] = {{"max_translation_mm", g.max_translation_mm},
                      {"max_rotation_deg", g.max_rotation_deg},
                      {"cases", n},
                      {"success_rate", n > 0 ? json(static_cast<double>(ok) / n) : json(nullptr)}};
  }
  std::vector<double> success_mtre, warm, cold;
  int ok = 0, weak = 0, failed = 0, accepted_off = 0, accepted_wrong = 0, searched = 0, recovered = 0;
  std::vector<double> search_ms;
  for (const CaseResult& c : cases) {
    searched += c.searched;
    if (c.searched) search_ms.push_back(c.search_ms);
    recovered += c.searched && c.status != RegistrationStatus::Failed;
    if (succeeded(c)) success_mtre.push_back(c.final_mtre);
    if (c.status != RegistrationStatus::Failed) {
      accepted_off += c.final_mtre >= kSuccessMm;
      accepted_wrong += c.final_mtre >= kWrongMm;
    }
    warm.push_back(c.refine_ms);
    cold.push_back(c.features_ms + c.refine_ms);
    ok += c.status == RegistrationStatus::Ok;
    weak += c.status == RegistrationStatus::Weak;
    failed += c.status == RegistrationStatus::Failed;
  }
  double mean_success = 0.0;
  for (double m : success_mtre) mean_success += m;
  return {{"cases", cases.size()},
          {"bins", bins},
          {"capture_range_mm", capture},
          {"groups", groups},
          {"successes",
           {{"count", success_mtre.size()},
            {"rate", cases.empty() ? 0.0 : static_cast<double>(success_mtre.size()) / static_cast<double>(cases.size())},
            {"mean_final_mtre_mm", success_mtre.empty() ? json(nullptr) : json(mean_success / static_cast<double>(success_mtre.size()))},
            {"median_final_mtre_mm", success_mtre.empty() ? json(nullptr) : json(median(success_mtre))}}},
          {"status", {{"ok", ok}, {"weak", weak}, {"failed", failed}}},
          // Refused refinements searched nearby (recoverNear), and those then accepted.
          // (warm_refine_ms is the refinement alone, the search's time is here).
          {"local_search", {{"searched", searched}, {"accepted", recovered}, {"ms", quantilesJson(search_ms)}}},
          // Poses called good that are not: over the success threshold, and clearly wrong.
          {"accepted_over_success_mm", accepted_off},
          {"accepted_wrong", accepted_wrong},
          {"warm_refine_ms", quantilesJson(warm)},
          {"cold_ms", quantilesJson(cold)},
          {"features_ms", quantilesJson(features_ms)}};
}

// The ITK intensity-based peer (normalized correlation of a ray-cast DRR) and
// carmd's feature-based refinement on the same frames and start poses, starts
// 0-10 mm initial mTRE (a subset: the peer takes seconds per case).
json peerCases(const SimWorld& w, const std::vector<std::vector<SimFrame>>& single, int cases, std::uint64_t seed) {
#ifdef CARMD_HAVE_ITK
  sim::Rng rng(seed);
  std::vector<double> carmd_ms, itk_ms, carmd_mtre, itk_mtre, initial;
  int carmd_ok = 0, itk_ok = 0;
  for (int i = 0; i < cases; ++i) {
    const SimFrame& f = single[static_cast<size_t>(i) % single.size()].front();
    const double requested = (i % 5 + rng.uniform()) * kBinMm;
    const sim::Perturbation start = sim::perturbationWithTargetError(
        rng, w.targets, requested, {}, std::array{f.view.view.u, f.view.view.v});
    initial.push_back(start.mtre_mm);
    auto t0 = Clock::now();
    const RegistrationRecord rec = refineSingleView(w.scenario.model, f.view.view, f.view.maps, start.pose);
    carmd_ms.push_back(msSince(t0) + f.features_ms);  // cold: the peer has no prebuilt maps either
    carmd_mtre.push_back(sim::meanTargetError(w.targets, rec.pose));
    carmd_ok += carmd_mtre.back() < kSuccessMm;
    const ItkPeerResult peer = itkIntensityRegister(w.scenario.volume, f.view.view, f.image, start.pose);
    itk_ms.push_back(peer.seconds * 1e3);
    itk_mtre.push_back(sim::meanTargetError(w.targets, peer.pose));
    itk_ok += itk_mtre.back() < kSuccessMm;
  }
  const double carmd_time = median(carmd_ms), itk_time = median(itk_ms);
  return {{"method", "ITK: RayCastInterpolateImageFunction DRR, NormalizedCorrelation metric, Powell, 3 levels, "
                     "5 DoF (depth frozen), itkIntensityRegister"},
          {"cases", cases},
          {"initial_mtre_mm", quantilesJson(initial)},
          {"carmd", {{"ms", quantilesJson(carmd_ms)}, {"final_mtre_mm", quantilesJson(carmd_mtre)}, {"successes", carmd_ok}}},
          {"itk", {{"ms", quantilesJson(itk_ms)}, {"final_mtre_mm", quantilesJson(itk_mtre)}, {"successes", itk_ok}}},
          {"time_ratio_itk_over_carmd", carmd_time > 0 ? itk_time / carmd_time : 0.0},
          {"median_mtre_ratio_itk_over_carmd",
           median(carmd_mtre) > 0 ? median(itk_mtre) / median(carmd_mtre) : 0.0}};
#else
  (void)w;
  (void)single;
  (void)cases;
  (void)seed;
  return nullptr;
#endif
}

// Frames through RegistrationTracker, one at a time, as the daemon tracks them
// (features, the skip rule, refinement from the last accepted pose, the drift
// check). Per frame: "skipped" or the attempt's status, its reason, the pose shown.
struct TrackedFrame {
  std::string status, reason;
  Eigen::Matrix4d shown;
  std::optional<double> residual_px;  // of an accepted attempt: mean inlier distance
};

std::vector<TrackedFrame> trackFrames(const VesselModel& model, const Eigen::Matrix4d& machine_pose,
                                      const std::vector<std::pair<GreyImage, CarmView>>& frames) {
  RegistrationTracker tracker(model, machine_pose);
  std::vector<TrackedFrame> out;
  for (size_t k = 0; k < frames.size(); ++k) {
    const TimeNs t = static_cast<TimeNs>(k + 1);  // the machine record carries 0
    tracker.submit(Frame{frames[k].first, t, k, false}, frames[k].second);
    // A frame takes tens of ms; the limit only keeps a hung worker from hanging the bench.
    const std::optional<TrackedRegistration> r = tracker.waitFor(t, std::chrono::minutes(2));
    if (!r) throw RuntimeFailure("bench register: the tracker did not answer frame " + std::to_string(k));
    const bool refined = r->last_attempt.t_frame_ns == t;
    out.push_back({refined ? toString(r->last_attempt.status) : "skipped", refined ? r->last_attempt.reason : "",
                   r->shown.pose, refined ? r->last_attempt.residual_px : std::nullopt});
  }
  return out;
}

// A wash-in run: one C-arm view, contrast arriving over the frames (the front rising
// from 15 % of the longest path to past the tips), tracked as the daemon tracks: the
// machine pose (the truth off by a few mm in the detector plane) first, frames with
// too little vessel signal skipped, each other frame refined from the last accepted
// pose with the depth held to the machine pose. Lost: after the first accepted
// frame, the pose shown is more than the success threshold from the truth.
json washinSequencePart(const BenchRegisterOptions& o, const SimWorld& w) {
  const int sequences = o.quick ? 1 : 4, frames = o.quick ? 6 : 12;
  constexpr double kFirstFront = 0.15, kLastFront = 1.2, kMachineErrorMm = 3.0;
  sim::Rng rng(sim::mixSeed(o.seed, 0x3A5Dull));
  json runs = json::array();
  int lost_total = 0, wrong_total = 0, accepted_total = 0, refined_total = 0;
  std::vector<sim::ConditionFrames> fronts;
  std::vector<double> front_values;
  for (int k = 0; k < frames; ++k) {
    const double front = kFirstFront + (kLastFront - kFirstFront) * k / std::max(1, frames - 1);
    front_values.push_back(front);
    fronts.push_back(sim::washinFrames(w.scenario, front));
  }
  for (int seq = 0; seq < sequences; ++seq) {
    const size_t view_index = static_cast<size_t>(seq) % w.views.size();
    const CarmView& view = w.views[view_index];
    const sim::Perturbation machine =
        sim::perturbationWithTargetError(rng, w.targets, kMachineErrorMm, {}, std::array{view.u, view.v});
    std::vector<std::pair<GreyImage, CarmView>> run_frames;
    for (int k = 0; k < frames; ++k)
      run_frames.emplace_back(fronts[static_cast<size_t>(k)].expose(view, sim::mixSeed(o.seed, 1000 * seq + k)), view);
    const std::vector<TrackedFrame> tracked = trackFrames(w.scenario.model, machine.pose, run_frames);
    bool any_accepted = false;
    int lost = 0, wrong = 0;
    json per_frame = json::array();
    for (size_t k = 0; k < tracked.size(); ++k) {
      const TrackedFrame& f = tracked[k];
      const double shown_mtre = sim::meanTargetError(w.targets, f.shown);
      if (f.status != "skipped") ++refined_total;
      if (f.status == "ok" || f.status == "weak") {
        any_accepted = true;
        ++accepted_total;
        wrong += shown_mtre >= kWrongMm;
      }
      lost += any_accepted && shown_mtre >= kSuccessMm;
      per_frame.push_back(
          {{"front", front_values[k]}, {"status", f.status}, {"reason", f.reason}, {"shown_mtre_mm", shown_mtre}});
    }
    lost_total += lost;
    wrong_total += wrong;
    runs.push_back({{"view", kViews[view_index].name},
                    {"machine_mtre_mm", machine.mtre_mm},
                    {"frames", per_frame},
                    {"lost_frames", lost},
                    {"accepted_wrong", wrong},
                    {"final_mtre_mm", sim::meanTargetError(w.targets, tracked.back().shown)}});
  }
  return {{"sequences", runs},
          {"frames_per_sequence", frames},
          {"machine_error_mm", kMachineErrorMm},
          {"refined", refined_total},
          {"accepted", accepted_total},
          {"lost_frames", lost_total},
          {"accepted_wrong", wrong_total}};
}

json simulatedPart(const BenchRegisterOptions& o, int cases, std::vector<double>& all_warm, std::vector<double>& all_cold,
                   std::ostream* cases_out) {
  const SimWorld w = buildWorld();
  {  // Warm-up, untimed: first calls pay for allocations and library set-up.
    const sim::ConditionFrames clean = sim::makeConditionFrames(w.scenario, sim::FrameCondition::Clean, o.seed);
    const SimFrame f = exposeFrame(clean, w, 0, 0);
    refineSingleView(w.scenario.model, f.view.view, f.view.maps, Eigen::Matrix4d::Identity());
  }
  const int volume_variants = o.quick ? 2 : 4;
  json conditions = json::array();
  json joint = nullptr;
  for (const sim::FrameCondition condition : sim::kFrameConditions) {
    const auto t_condition = Clock::now();
    const bool structural = condition != sim::FrameCondition::Clean && condition != sim::FrameCondition::Noise;
    // Noise: one volume, several noise realizations; structural conditions: several volumes.
    const int volumes = structural ? volume_variants : 1;
    const int realizations = condition == sim::FrameCondition::Noise ? volume_variants : 1;
    std::vector<std::vector<SimFrame>> single;  // one frame per set
    std::vector<double> features_ms, unfilled, faded;
    std::vector<SimFrame> joint_frames;
    for (int v = 0; v < volumes; ++v) {
      const std::uint64_t variant_seed = sim::mixSeed(o.seed, 16 * static_cast<std::uint64_t>(condition) + v);
      const sim::ConditionFrames source = sim::makeConditionFrames(w.scenario, condition, variant_seed);
      unfilled.push_back(source.unfilledSegmentFraction(w.scenario.model));
      faded.push_back(static_cast<double>(std::count_if(source.point_contrast.begin(), source.point_contrast.end(),
                                                        [](double c) { return c < 1.0; })) /
                      static_cast<double>(source.point_contrast.size()));
      for (size_t view = 0; view < w.views.size(); ++view) {
        for (int r = 0; r < realizations; ++r) {
          const std::uint64_t frame_index = sim::mixSeed(variant_seed, view * 64 + static_cast<std::uint64_t>(r));
          SimFrame f = exposeFrame(source, w, view, frame_index);
          features_ms.push_back(f.features_ms);
          if (condition == sim::FrameCondition::Noise && r == 0 &&
              std::find(kJointViews.begin(), kJointViews.end(), view) != kJointViews.end())
            joint_frames.push_back(f);
          single.push_back({std::move(f)});
        }
      }
    }
    const double frames_ms = msSince(t_condition);
    const std::vector<CaseResult> results =
        runCases(w, single, cases, sim::mixSeed(o.seed, 0xCA5E0000ull + static_cast<std::uint64_t>(condition)),
                 sim::toString(condition));
    if (cases_out) {
      std::ostream& out = *cases_out;
      for (const CaseResult& c : results) {
        json fits = json::array();
        for (const ViewFit& v : c.fits)
          fits.push_back({{"inlier_fraction", v.inlier_fraction}, {"chance_inlier_fraction", v.chance_inlier_fraction},
                          {"local_coverage", v.local_coverage}, {"chance_local_coverage", v.chance_local_coverage},
                          {"coverage", v.coverage}, {"mean_inlier_px", v.mean_inlier_px},
                          {"points_in_field", v.points_in_field}});
        out << json{{"condition", sim::toString(condition)}, {"initial_mtre_mm", c.initial_mtre},
                    {"final_mtre_mm", c.final_mtre},
                    {"reached_mtre_mm", c.reached_mtre ? json(*c.reached_mtre) : json(nullptr)},
                    {"rotation_deg", c.rotation_deg},
                    {"translation_mm", c.translation_mm}, {"status", toString(c.status)}, {"reason", c.reason},
                    {"fits", fits}}.dump()
            << "\n";
      }
    }
    for (const CaseResult& c : results) {
      all_warm.push_back(c.refine_ms);
      all_cold.push_back(c.features_ms + c.refine_ms);
    }
    json j = caseStatsJson(results, features_ms);
    j["name"] = sim::toString(condition);
    j["description"] = sim::describe(condition);
    j["noisy"] = condition != sim::FrameCondition::Clean;
    j["volume_variants"] = volumes;
    j["frames"] = single.size();
    j["unfilled_segment_fraction"] = unfilled;
    j["faded_point_fraction"] = faded;
    j["building_frames_ms"] = frames_ms;
    if (condition == sim::FrameCondition::Clean || condition == sim::FrameCondition::Noise)
      j["peer"] = peerCases(w, single, o.quick ? 2 : 8, sim::mixSeed(o.seed, 0x9EE4ull + static_cast<std::uint64_t>(condition)));
    conditions.push_back(j);

    if (!joint_frames.empty()) {
      const std::vector<CaseResult> joint_results =
          runCases(w, {joint_frames}, std::max(kBins, cases / 2), sim::mixSeed(o.seed, 0x101E7ull),
                   std::string(sim::toString(condition)) + ", joint");
      std::vector<double> joint_features;
      for (const SimFrame& f : joint_frames) joint_features.push_back(f.features_ms);
      joint = caseStatsJson(joint_results, joint_features);
      joint["condition"] = sim::toString(condition);
      joint["views"] = json::array();
      for (size_t v : kJointViews) joint["views"].push_back(kViews[v].name);
      joint["translation"] = "3D, any direction (two views observe depth)";
    }
  }
  json views = json::array();
  for (const NamedAngulation& a : kViews)
    views.push_back({{"name", a.name}, {"primary_deg", a.primary_deg}, {"secondary_deg", a.secondary_deg}});
  return {{"detector_px", {512, 512}},
          {"pixel_mm", 0.3},
          {"sid_mm", 1000},
          {"sod_mm", 750},
          {"views", views},
          {"targets", {{"count", w.targets.size()}, {"radius_mm", kTargetRadiusMm}, {"around", "the aneurysm centre"}}},
          {"success_final_mtre_mm", kSuccessMm},
          {"cases_per_condition", cases},
          {"timing",
           "warm: refineSingleView alone on the frame's prebuilt feature maps; cold: that frame's computeFeatureMaps "
           "time (measured once per frame) + the refinement; one process, steady_clock"},
          {"perturbation",
           "rotation about a random axis through the targets' centroid (<= 15 deg) + translation (<= 25 mm), scaled "
           "to an initial mTRE drawn evenly per 2 mm bin; single view: translation in the detector plane (depth is held "
           "by refineSingleView's prior, not observed)"},
          {"conditions", conditions},
          {"joint_two_view", joint},
          {"washin_sequence", washinSequencePart(o, w)}};
}

// ---------------------------------------------------------------------------------
// The real GE phantom.

json fitMm(const ViewFit& f) {
  return {{"mean_mm_isocentre", f.mean_mm_isocentre},
          {"median_mm_isocentre", f.median_mm_isocentre},
          {"inlier_fraction", f.inlier_fraction},
          {"points_in_field", f.points_in_field}};
}

Eigen::Matrix4d poseFromRows(const json& rows) {
  Eigen::Matrix4d T;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) T(r, c) = rows[r][c].get<double>();
  return T;
}

std::vector<Eigen::Vector3d> posedPoints(const VesselModel& model, const Eigen::Matrix4d& pose) {
  std::vector<Eigen::Vector3d> out;
  for (const Eigen::Vector3d& p : model.points) out.push_back(pose.topLeftCorner<3, 3>() * p + pose.topRightCorner<3, 1>());
  return out;
}

json realPhantomPart(const BenchRegisterOptions& o) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::path(o.shared_data_dir) / "xa-phantom";
  const std::vector<std::string> names = {"IM1", "IM2", "IM5", "IM8"};
  std::vector<std::string> paths;
  for (const std::string& n : names) paths.push_back((dir / (n + ".dcm")).string());
  const std::string model_path = (dir / "centerlines.vtk").string();
  if (o.shared_data_dir.empty()) return {{"skipped", true}, {"reason", "no shared data directory given"}};
  for (const std::string& p : paths)
    if (!fs::exists(p)) return {{"skipped", true}, {"reason", p + " not found"}};
  if (!fs::exists(model_path)) return {{"skipped", true}, {"reason", model_path + " not found"}};

  const auto t_total = Clock::now();
  // (a) Joint registration exactly as `carmd register` runs it (machine start, else search).
  RegisterOptions ro;
  ro.model_path = model_path;
  ro.dicom_paths = paths;
  const json report = registerXa(ro);
  if (report["pose"].is_null())
    return {{"joint", {{"status", report["status"]}, {"reason", report["reason"]}}}, {"skipped", true},
            {"reason", "the joint four-view registration failed: " + report["reason"].get<std::string>()}};
  const Eigen::Matrix4d joint_pose = poseFromRows(report["pose"]);
  json joint_views = json::array();
  for (const json& v : report["views"]) {
    joint_views.push_back({{"file", fs::path(v["file"].get<std::string>()).filename().string()},
                           {"before", {{"mean_mm_isocentre", v["initial"]["mean_mm_isocentre"]},
                                       {"median_mm_isocentre", v["initial"]["median_mm_isocentre"]}}},
                           {"after", {{"mean_mm_isocentre", v["final"]["mean_mm_isocentre"]},
                                      {"median_mm_isocentre", v["final"]["median_mm_isocentre"]},
                                      {"inlier_fraction", v["final"]["inlier_fraction"]}}}});
  }
  const json joint = {{"start", report["start"]},
                      {"status", report["status"]},
                      {"reason", report["reason"]},
                      {"ms", report["time_ms"]["total"]},
                      {"views", joint_views}};

  const VesselModel model = loadVesselModel(model_path);
  const std::vector<XaRegistrationView> xa = loadXaViews(paths, std::nullopt);
  std::vector<RegistrationView> views;
  for (const XaRegistrationView& v : xa) views.push_back(v.view);
  const std::vector<Eigen::Vector3d> joint_points = posedPoints(model, joint_pose);

  // (b) Single-view refinement of each view: from the joint pose, and from it
  // perturbed by ~3 mm mTRE (<= 3 deg, <= 5 mm in the detector plane).
  const int draws = o.quick ? 3 : 8;
  const double start_mtre_mm = 3.0;
  sim::Rng rng(sim::mixSeed(o.seed, 0x5EA1ull));
  json single = json::array();
  for (size_t i = 0; i < views.size(); ++i) {
    const CarmView& view = views[i].view;
    const auto t0 = Clock::now();
    const RegistrationRecord from_joint = refineSingleView(model, view, views[i].maps, joint_pose);
    const double from_joint_ms = msSince(t0);
    std::vector<double> before, after, drift, ms;
    int failed = 0;
    for (int d = 0; d < draws; ++d) {
      const sim::Perturbation p = sim::perturbationWithTargetError(
          rng, joint_points, start_mtre_mm, {3.0, 5.0}, std::array{view.u, view.v});
      const Eigen::Matrix4d start = p.pose * joint_pose;
      const auto t1 = Clock::now();
      const RegistrationRecord rec = refineSingleView(model, view, views[i].maps, start);
      ms.push_back(msSince(t1));
      failed += rec.status == RegistrationStatus::Failed;
      before.push_back(evaluateFit(model, views[i], start).mean_mm_isocentre);
      after.push_back(evaluateFit(model, views[i], rec.pose).mean_mm_isocentre);
      drift.push_back(sim::meanTargetError(model.points, rec.pose, joint_pose));
    }
    single.push_back(
        {{"file", fs::path(xa[i].path).filename().string()},
         {"from_joint",
          {{"status", toString(from_joint.status)},
           {"before", fitMm(evaluateFit(model, views[i], joint_pose))},
           {"after", fitMm(evaluateFit(model, views[i], from_joint.pose))},
           {"drift_from_joint_mm", sim::meanTargetError(model.points, from_joint.pose, joint_pose)},
           {"ms", from_joint_ms}}},
         {"from_perturbed",
          {{"draws", draws},
           {"start_mtre_mm", start_mtre_mm},
           {"failed", failed},
           {"before_mean_mm_isocentre_median", median(before)},
           {"after_mean_mm_isocentre_median", median(after)},
           {"after_mean_mm_isocentre_worst", *std::max_element(after.begin(), after.end())},
           {"drift_from_joint_mm_median", median(drift)},
           {"ms", quantilesJson(ms)}}}});
  }

  // (c) Leave one view out: the pose fitted on three views, judged in the fourth by
  // the machine geometry alone.
  json loo = json::array();
  for (size_t k = 0; k < views.size(); ++k) {
    std::vector<RegistrationView> others;
    for (size_t i = 0; i < views.size(); ++i)
      if (i != k) others.push_back(views[i]);
    const RefineResult r = refineViews(model, others, joint_pose);
    double fitted = 0.0;
    for (const RegistrationView& v : others) fitted += evaluateFit(model, v, r.record.pose).mean_mm_isocentre;
    loo.push_back({{"held_out", fs::path(xa[k].path).filename().string()},
                   {"status", toString(r.record.status)},
                   {"reason", r.record.reason},
                   {"fitted_views_mean_mm_isocentre", fitted / static_cast<double>(others.size())},
                   {"held_out_fit", fitMm(evaluateFit(model, views[k], r.record.pose))}});
  }
  // (d) Every frame of every run through the daemon's tracker, from the joint pose
  // (each frame refined from the last accepted one, depth held to the joint pose's);
  // the frames that fail, and why.
  const drivers::GeTablePosition reference = drivers::readXaRun(paths.front()).ge_table;
  json tracking = json::array();
  for (const std::string& path : paths) {
    drivers::XaRun run = drivers::readXaRun(path);
    const Eigen::Vector3d table = drivers::geTableDisplacementLps(run.ge_table, reference);
    std::vector<std::pair<GreyImage, CarmView>> run_frames;
    for (size_t k = 0; k < run.frames.size(); ++k) {
      Angulation a = run.angulation[k];
      a.table_mm = table;
      run_frames.emplace_back(std::move(run.frames[k]), makeCarmView(a, run.detector));
    }
    const std::vector<TrackedFrame> tracked = trackFrames(model, joint_pose, run_frames);
    json failures = json::array();
    int accepted = 0;
    std::vector<double> mm;
    for (size_t k = 0; k < tracked.size(); ++k) {
      if (tracked[k].status != "ok" && tracked[k].status != "weak") {
        failures.push_back({{"frame", k}, {"status", tracked[k].status}, {"reason", tracked[k].reason}});
        continue;
      }
      ++accepted;
      const CarmView& v = run_frames[k].second;
      mm.push_back(tracked[k].residual_px.value_or(0.0) * v.detector.spacing_col_mm / v.magnification());
    }
    tracking.push_back({{"file", fs::path(path).filename().string()},
                        {"frames", tracked.size()},
                        {"accepted", accepted},
                        {"failed_frames", failures},
                        {"accepted_mean_inlier_mm_isocentre_median", mm.empty() ? json(nullptr) : json(median(mm))}});
  }

  // (e) Each run alone, no pose given, as `carmd register --dicom ONE.dcm` runs it.
  json alone = json::array();
  for (const std::string& path : paths) {
    RegisterOptions one;
    one.model_path = model_path;
    one.dicom_paths = {path};
    const auto t1 = Clock::now();
    const json r = registerXa(one);
    const double ms = msSince(t1);
    const json& pose_rows = r["pose"].is_null() ? r["refused_pose"] : r["pose"];
    const Eigen::Matrix3d R = poseFromRows(pose_rows).topLeftCorner<3, 3>();
    const double deg = Eigen::AngleAxisd(joint_pose.topLeftCorner<3, 3>().transpose() * R).angle() * 180.0 / std::numbers::pi;
    alone.push_back({{"file", fs::path(path).filename().string()},
                     {"status", r["status"]},
                     {"reason", r["reason"]},
                     {"rotation_from_joint_deg", deg},
                     {"final",
                      {{"mean_mm_isocentre", r["views"][0]["final"]["mean_mm_isocentre"]},
                       {"median_mm_isocentre", r["views"][0]["final"]["median_mm_isocentre"]},
                       {"inlier_fraction", r["views"][0]["final"]["inlier_fraction"]}}},
                     {"ms", ms}});
  }
  return {{"skipped", false},
          {"model", model_path},
          {"model_points", model.points.size()},
          {"joint", joint},
          {"single_view", single},
          {"leave_one_out", loo},
          {"tracking_every_frame", tracking},
          {"single_view_alone", alone},
          {"ms", msSince(t_total)}};
}

// ---------------------------------------------------------------------------------
// Targets.

json target(const std::string& name, const json& measured, const std::string& op, double limit,
            const std::string& unit) {
  json pass = nullptr;
  if (measured.is_number()) {
    const double m = measured.get<double>();
    pass = op == "<=" ? m <= limit : m >= limit;
  }
  std::ostringstream text;
  text << op << " " << limit << " " << unit;
  return {{"name", name}, {"measured", measured}, {"target", text.str()}, {"limit", limit}, {"pass", pass}};
}

json worstOver(const json& items, const std::function<json(const json&)>& value) {
  double worst = 0.0;
  for (const json& it : items) worst = std::max(worst, value(it).get<double>());
  return worst;
}

json targetsJson(const json& simulated, const json& real, const std::vector<double>& warm,
                 const std::vector<double>& cold) {
  json t = json::array();
  t.push_back(target("warm tracking refinement, median over every single-view case (512^2)", quantiles(warm).median,
                     "<=", kWarmTargetMs, "ms"));
  t.push_back(target("cold: feature maps + refinement, median", quantiles(cold).median, "<=", kColdTargetMs, "ms"));
  for (const json& c : simulated["conditions"]) {
    for (const Group& g : kGroups)
      t.push_back(target(c["name"].get<std::string>() + ": success " + g.name, c["groups"][g.name]["success_rate"],
                         ">=", g.target_success, "(fraction)"));
  }
  for (const json& c : simulated["conditions"]) {
    const std::string name = c["name"].get<std::string>();
    t.push_back(target(name + ": mean final mTRE of successes", c["successes"]["mean_final_mtre_mm"], "<=",
                       kAccuracyTargetMm, "mm"));
    t.push_back(target(name + ": accepted poses over 5 mm mTRE (wrong poses called good)", c["accepted_wrong"], "<=", 0,
                       "cases"));
  }
  if (simulated.contains("washin_sequence")) {
    t.push_back(target("wash-in runs: frames where tracking lost the pose", simulated["washin_sequence"]["lost_frames"],
                       "<=", 0, "frames"));
    t.push_back(target("wash-in runs: wrong poses accepted", simulated["washin_sequence"]["accepted_wrong"], "<=", 0,
                       "frames"));
  }
  const bool have_real = !real.value("skipped", true);
  const auto realFigure = [&](const std::function<json()>& f) { return have_real ? f() : json(nullptr); };
  t.push_back(target("real phantom: joint 4-view, worst view's mean reprojection at the isocentre", realFigure([&] {
                       return worstOver(real["joint"]["views"], [](const json& v) { return v["after"]["mean_mm_isocentre"]; });
                     }),
                     "<=", kRealTargetMm, "mm"));
  t.push_back(target("real phantom: single-view refinement from the joint pose, worst view", realFigure([&] {
                       return worstOver(real["single_view"],
                                        [](const json& v) { return v["from_joint"]["after"]["mean_mm_isocentre"]; });
                     }),
                     "<=", kRealTargetMm, "mm"));
  t.push_back(target("real phantom: leave-one-view-out, worst held-out view", realFigure([&] {
                       return worstOver(real["leave_one_out"],
                                        [](const json& v) { return v["held_out_fit"]["mean_mm_isocentre"]; });
                     }),
                     "<=", kRealTargetMm, "mm"));
  return t;
}

std::string pct(const json& rate) {
  if (!rate.is_number()) return "-";
  std::ostringstream os;
  os << std::fixed << std::setprecision(0) << 100.0 * rate.get<double>() << "%";
  return os.str();
}

std::string num(const json& x, int precision = 2) {
  if (!x.is_number()) return "-";
  std::ostringstream os;
  os << std::fixed << std::setprecision(precision) << x.get<double>();
  return os.str();
}

void caseRow(std::ostringstream& os, const std::string& name, const json& c) {
  os << std::left << std::setw(12) << name << std::right << std::setw(6) << c["cases"].get<int>() << std::setw(8)
     << num(c["capture_range_mm"], 0) << std::setw(9) << pct(c["groups"]["within_10mm_5deg"]["success_rate"])
     << std::setw(9) << pct(c["groups"]["within_20mm_10deg"]["success_rate"]) << std::setw(7)
     << pct(c["successes"]["rate"]) << std::setw(13)
     << (num(c["successes"]["mean_final_mtre_mm"]) + "/" + num(c["successes"]["median_final_mtre_mm"]))
     << std::setw(13) << (num(c["warm_refine_ms"]["median"], 1) + "/" + num(c["warm_refine_ms"]["p90"], 1))
     << std::setw(13) << (num(c["cold_ms"]["median"], 1) + "/" + num(c["cold_ms"]["p90"], 1)) << std::setw(14)
     << (std::to_string(c["status"]["ok"].get<int>()) + "/" + std::to_string(c["status"]["weak"].get<int>()) + "/" +
         std::to_string(c["status"]["failed"].get<int>()))
     << std::setw(10) << (std::to_string(c["accepted_over_success_mm"].get<int>()) + "/" +
                          std::to_string(c["accepted_wrong"].get<int>()))
     << "\n";
}

// The 1-minute load average: timings on a shared machine are only read next to it.
json loadAverage() {
  double load[1] = {0.0};
  return getloadavg(load, 1) == 1 ? json(load[0]) : json(nullptr);
}

}  // namespace

// The peer's figures over the conditions it ran on, or null without ITK.
json peerSummary(const json& simulated) {
  json out = json::object();
  for (const json& c : simulated["conditions"])
    if (c.contains("peer") && !c["peer"].is_null())
      out[c["name"].get<std::string>()] = {{"time_ratio_itk_over_carmd", c["peer"]["time_ratio_itk_over_carmd"]},
                                           {"median_mtre_ratio_itk_over_carmd", c["peer"]["median_mtre_ratio_itk_over_carmd"]},
                                           {"carmd_successes", c["peer"]["carmd"]["successes"]},
                                           {"itk_successes", c["peer"]["itk"]["successes"]},
                                           {"cases", c["peer"]["cases"]}};
  return out.empty() ? json(nullptr) : out;
}

json benchRegister(const BenchRegisterOptions& options) {
  const auto t0 = Clock::now();
  const json load_before = loadAverage();
  const int cases =
      options.cases_per_condition > 0 ? options.cases_per_condition : (options.quick ? kQuickCases : kDefaultCases);
  std::vector<double> warm, cold;
  std::ofstream cases_file;
  if (!options.cases_out.empty()) {
    cases_file.open(options.cases_out);
    if (!cases_file) throw InputError("--cases-out " + options.cases_out + ": cannot write");
  }
  const json simulated = simulatedPart(options, cases, warm, cold, cases_file.is_open() ? &cases_file : nullptr);
  const json real = realPhantomPart(options);
  return {{"benchmark", "register"},
          {"reference", "van de Kraats et al., IEEE TMI 24(9):1177-1189, 2005 (standardized 2D/3D evaluation)"},
          {"quick", options.quick},
          {"seed", options.seed},
          {"simulated", simulated},
          {"real_phantom", real},
          {"targets", targetsJson(simulated, real, warm, cold)},
          {"peer", peerSummary(simulated)},
          {"peer_note",
#ifdef CARMD_HAVE_ITK
           "ITK intensity-based 2D/3D registration on a subset of the clean and noise cases (same frames and starts); "
           "carmd's time is cold (features + refinement)"},
#else
           "built without ITK: install it (scripts/setup-itk.sh) and rebuild to run the intensity-based peer"},
#endif
          {"load_average_1min", {{"start", load_before}, {"end", loadAverage()}}},
          {"total_ms", msSince(t0)}};
}

std::string benchRegisterTable(const json& r) {
  std::ostringstream os;
  const json& s = r["simulated"];
  os << "carmd bench register" << (r["quick"].get<bool>() ? " (quick)" : "") << ", seed " << r["seed"]
     << ": simulated phantom, " << s["views"].size() << " views at 512^2, " << s["targets"]["count"]
     << " target points within " << num(s["targets"]["radius_mm"], 0) << " mm of the aneurysm, "
     << s["cases_per_condition"] << " cases per condition\n"
     << "success = final mTRE < " << num(s["success_final_mtre_mm"], 0)
     << " mm; start mTRE evenly 0-20 mm; capture = success >= 95 % in every bin up to it\n\n";
  os << std::left << std::setw(12) << "condition" << std::right << std::setw(6) << "cases" << std::setw(8) << "capture"
     << std::setw(9) << "<=10/5" << std::setw(9) << "<=20/10" << std::setw(7) << "all" << std::setw(13)
     << "mTRE mn/md" << std::setw(13) << "warm md/p90" << std::setw(13) << "cold md/p90" << std::setw(14)
     << "ok/weak/fail" << std::setw(10) << "acc>2/>5" << "\n";
  os << std::left << std::setw(12) << "" << std::right << std::setw(6) << "" << std::setw(8) << "mm" << std::setw(9)
     << "mm/deg" << std::setw(9) << "mm/deg" << std::setw(7) << "" << std::setw(13) << "mm" << std::setw(13) << "ms"
     << std::setw(13) << "ms" << std::setw(14) << "" << std::setw(10) << "mm" << "\n";
  for (const json& c : s["conditions"]) caseRow(os, c["name"].get<std::string>(), c);
  if (!s["joint_two_view"].is_null()) caseRow(os, "joint 2-view", s["joint_two_view"]);
  os << "(joint 2-view: " << (s["joint_two_view"].is_null() ? std::string("-") : s["joint_two_view"]["condition"].get<std::string>())
     << " frames, refineViews on two views, 3D start translation)\n";
  if (s.contains("washin_sequence")) {
    const json& ws = s["washin_sequence"];
    os << "wash-in runs (contrast arriving over " << ws["frames_per_sequence"] << " frames, tracked from a machine pose "
       << num(ws["machine_error_mm"], 0) << " mm off): " << ws["accepted"] << " of " << ws["refined"]
       << " refinements accepted, " << ws["lost_frames"] << " frames lost, " << ws["accepted_wrong"]
       << " wrong poses accepted\n";
    for (const json& run : ws["sequences"]) {
      os << "  " << std::left << std::setw(14) << run["view"].get<std::string>() << std::right;
      for (const json& f : run["frames"]) {
        const std::string st = f["status"].get<std::string>();
        os << " " << (st == "skipped" ? "-" : st == "failed" ? "x" : st == "weak" ? "w" : "o");
      }
      os << "   final mTRE " << num(run["final_mtre_mm"]) << " mm\n";
    }
    os << "  (per frame: - skipped, too little vessel signal; x failed; w weak; o ok)\n";
  }
  os << "\n";

  os << "success / median final mTRE (mm) per initial-mTRE bin:\n" << std::left << std::setw(12) << "bin (mm)";
  for (const json& b : s["conditions"][0]["bins"])
    os << std::right << std::setw(11) << (num(b["from_mm"], 0) + "-" + num(b["to_mm"], 0));
  os << "\n";
  const auto binRow = [&](const std::string& name, const json& c) {
    os << std::left << std::setw(12) << name;
    for (const json& b : c["bins"])
      os << std::right << std::setw(11) << (pct(b["success_rate"]) + " " + num(b["median_final_mtre_mm"], 1));
    os << "\n";
  };
  for (const json& c : s["conditions"]) binRow(c["name"].get<std::string>(), c);
  if (!s["joint_two_view"].is_null()) binRow("joint 2-view", s["joint_two_view"]);

  const json& real = r["real_phantom"];
  os << "\nreal GE phantom (4 XA views), mean (median) reprojection at the isocentre, mm:\n";
  if (real["skipped"].get<bool>()) {
    os << "  skipped: " << real["reason"].get<std::string>() << "\n";
  } else {
    const json& j = real["joint"];
    double mean_after = 0.0;
    for (const json& v : j["views"]) mean_after += v["after"]["mean_mm_isocentre"].get<double>();
    os << "  joint 4-view registration: start " << j["start"].get<std::string>() << ", "
       << j["status"].get<std::string>() << ", " << num(j["ms"], 0) << " ms; mean over the views after "
       << num(json(mean_after / static_cast<double>(j["views"].size()))) << " mm\n";
    os << std::left << std::setw(10) << "  view" << std::right << std::setw(20) << "joint before" << std::setw(16)
       << "joint after" << std::setw(18) << "1-view from jnt" << std::setw(22) << "1-view perturbed md"
       << std::setw(20) << "leave-one-out" << "\n";
    for (size_t i = 0; i < j["views"].size(); ++i) {
      const json& v = j["views"][i];
      const json& sv = real["single_view"][i];
      const json& lo = real["leave_one_out"][i];
      const auto pair = [](const json& fit) {
        return num(fit["mean_mm_isocentre"]) + " (" + num(fit["median_mm_isocentre"]) + ")";
      };
      os << std::left << std::setw(10) << ("  " + v["file"].get<std::string>()) << std::right << std::setw(20)
         << pair(v["before"]) << std::setw(16) << pair(v["after"]) << std::setw(18)
         << pair(sv["from_joint"]["after"]) << std::setw(22)
         << (num(sv["from_perturbed"]["before_mean_mm_isocentre_median"]) + " -> " +
             num(sv["from_perturbed"]["after_mean_mm_isocentre_median"]))
         << std::setw(20) << pair(lo["held_out_fit"]) << "\n";
    }
    os << "  (1-view perturbed: median over " << real["single_view"][0]["from_perturbed"]["draws"]
       << " starts at " << num(real["single_view"][0]["from_perturbed"]["start_mtre_mm"], 0)
       << " mm mTRE. Model-point distance of the 1-view poses from the joint pose, mm, from joint / from perturbed:";
    for (const json& sv : real["single_view"])
      os << " " << num(sv["from_joint"]["drift_from_joint_mm"]) << "/"
         << num(sv["from_perturbed"]["drift_from_joint_mm_median"]);
    os << ")\n";
    os << "  each run alone, no pose (single-view search):\n";
    for (const json& a : real["single_view_alone"])
      os << "    " << std::left << std::setw(9) << a["file"].get<std::string>() << std::right << a["status"].get<std::string>()
         << ", " << num(a["rotation_from_joint_deg"], 1) << " deg from the joint pose, "
         << num(a["final"]["mean_mm_isocentre"]) << " (" << num(a["final"]["median_mm_isocentre"]) << ") mm, "
         << num(a["ms"], 0) << " ms" << (a["reason"].get<std::string>().empty() ? "" : " - " + a["reason"].get<std::string>())
         << "\n";
    os << "  every frame through the daemon's tracker (from the joint pose), mm at the isocentre:\n";
    for (const json& t : real["tracking_every_frame"]) {
      os << "    " << std::left << std::setw(9) << t["file"].get<std::string>() << std::right << t["accepted"] << "/"
         << t["frames"] << " accepted, median mean inlier distance "
         << num(t["accepted_mean_inlier_mm_isocentre_median"]) << " mm";
      for (const json& f : t["failed_frames"])
        os << "; frame " << f["frame"] << " failed: " << f["reason"].get<std::string>();
      os << "\n";
    }
  }

  os << "\ntargets (van de Kraats-style evaluation, the issue's figures):\n";
  for (const json& t : r["targets"]) {
    const std::string verdict = t["pass"].is_null() ? "n/a " : (t["pass"].get<bool>() ? "PASS" : "FAIL");
    os << "  [" << verdict << "] " << t["name"].get<std::string>() << ": " << num(t["measured"], 3) << " (target "
       << t["target"].get<std::string>() << ")\n";
  }
  os << "\npeer: " << (r["peer"].is_null() ? "none" : r["peer"].dump()) << " -- " << r["peer_note"].get<std::string>()
     << "\n";
  os << "total " << num(r["total_ms"].get<double>() / 1000.0, 1) << " s; load average (1 min) "
     << num(r["load_average_1min"]["start"]) << " at the start, " << num(r["load_average_1min"]["end"])
     << " at the end (timings are medians in this one process)\n";
  return os.str();
}

}  // namespace carmd
