// The registration benchmark: its frame conditions really differ from the model the
// way they claim, its start poses hit the requested error, its mTRE is right, the
// quick bench reports every field and works, and the real GE phantom still registers.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <iostream>
#include <numbers>
#include <string>
#include <vector>

#include "bench/bench_register.hpp"
#include "daemon/register.hpp"
#include "registration/global_search.hpp"
#include "registration/refine.hpp"
#include "registration/vessel_features.hpp"
#include "registration/vtk_centerlines.hpp"
#include "sim/registration_cases.hpp"
#include "sim/scenario.hpp"

namespace carmd {
namespace {

using sim::FrameCondition;

struct World {
  sim::Scenario scenario;
  CarmView view;
  std::vector<float> full_integrals;  // the full phantom's contrast path per pixel
  GreyImage full_frame;               // its noise-free frame
};

const World& world() {
  static const World w = [] {
    World x;
    x.scenario = sim::buildScenario(sim::ScenarioParams{}, Eigen::Vector3d::Zero());
    x.view = makeCarmView(Angulation{30, 15, 1000, 750}, Detector::centered(512, 512, 0.3));
    x.full_integrals = x.scenario.fluoro->lineIntegrals(x.view);
    x.full_frame = x.scenario.fluoro->exposeNoiseFree(x.view);
    return x;
  }();
  return w;
}

struct Pixel {
  int col, row;
  size_t index() const { return static_cast<size_t>(row) * 512 + col; }
};

// The pixel a point projects to, when it is well inside the circular shutter.
std::optional<Pixel> pixelOf(const CarmView& view, const Eigen::Vector3d& x) {
  const Eigen::Vector2d px = view.project(x);
  if ((px - Eigen::Vector2d(255.5, 255.5)).norm() > 230.0) return std::nullopt;
  return Pixel{static_cast<int>(std::lround(px.x())), static_cast<int>(std::lround(px.y()))};
}

// Whether x projects clear of the vessels of the listed model points: each point's
// segment to its parent (its cone in the phantom), with the larger projected radius
// plus a margin, the aneurysm included.
bool projectsClearOf(const World& w, const Eigen::Vector3d& x, const std::vector<size_t>& points, double margin_px) {
  const VesselModel& m = w.scenario.model;
  const double px_per_mm = w.view.magnification() / w.view.detector.spacing_col_mm;
  const Eigen::Vector2d p = w.view.project(x);
  std::vector<int> parent(m.points.size(), -1);
  for (const auto& [from, to] : m.segments) parent[static_cast<size_t>(to)] = from;
  for (size_t i : points) {
    const size_t j = parent[i] >= 0 ? static_cast<size_t>(parent[i]) : i;
    const Eigen::Vector2d a = w.view.project(m.points[i]), b = w.view.project(m.points[j]);
    const double length2 = (b - a).squaredNorm();
    const double t = length2 > 0.0 ? std::clamp((p - a).dot(b - a) / length2, 0.0, 1.0) : 0.0;
    const double radius_px = std::max(m.radii_mm[i], m.radii_mm[j]) * px_per_mm;
    if ((a + t * (b - a) - p).norm() < radius_px + margin_px) return false;
  }
  for (size_t s = 0; s < m.spots_of_interest.size(); ++s)
    if ((w.view.project(m.spots_of_interest[s]) - p).norm() < m.spot_radii_mm[s] * px_per_mm + margin_px) return false;
  return true;
}

// Inside the simulated volume (a 128 mm cube around the origin), with a margin.
bool insideVolume(const Eigen::Vector3d& x) { return x.cwiseAbs().maxCoeff() < 60.0; }

std::vector<size_t> pointsWhere(const sim::ConditionFrames& f, bool (*keep)(double contrast)) {
  std::vector<size_t> out;
  for (size_t i = 0; i < f.point_contrast.size(); ++i)
    if (keep(f.point_contrast[i])) out.push_back(i);
  return out;
}

double medianOf(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

TEST(RegistrationCases, CleanFramesAreNoiseFreeAndNoiseFramesAreNot) {
  const World& w = world();
  const sim::ConditionFrames clean = sim::makeConditionFrames(w.scenario, FrameCondition::Clean, 1);
  const sim::ConditionFrames noise = sim::makeConditionFrames(w.scenario, FrameCondition::Noise, 1);
  EXPECT_FALSE(clean.noisy);
  EXPECT_TRUE(noise.noisy);
  EXPECT_EQ(clean.expose(w.view, 5).pixels, w.full_frame.pixels);
  const GreyImage a = noise.expose(w.view, 5), b = noise.expose(w.view, 6);
  EXPECT_NE(a.pixels, w.full_frame.pixels);
  EXPECT_NE(a.pixels, b.pixels);
  EXPECT_EQ(clean.unfilledSegmentFraction(w.scenario.model), 0.0);
}

TEST(RegistrationCases, MissingBranchesHaveNoContrastWhereTheModelProjects) {
  const World& w = world();
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    const sim::ConditionFrames f = sim::makeConditionFrames(w.scenario, FrameCondition::Missing, seed);
    ASSERT_EQ(f.point_contrast.size(), w.scenario.model.points.size());
    const double unfilled = f.unfilledSegmentFraction(w.scenario.model);
    EXPECT_GE(unfilled, 0.25);
    EXPECT_LE(unfilled, 0.50);
    const std::vector<float> integrals = f.fluoro->lineIntegrals(w.view);
    const GreyImage frame = f.fluoro->exposeNoiseFree(w.view);
    const std::vector<size_t> kept = pointsWhere(f, [](double c) { return c > 0.0; });
    const std::vector<size_t> removed = pointsWhere(f, [](double c) { return c == 0.0; });
    int checked = 0;
    for (size_t i : removed) {
      const Eigen::Vector3d& x = w.scenario.model.points[i];
      const std::optional<Pixel> px = pixelOf(w.view, x);
      if (!px || !projectsClearOf(w, x, kept, 3.0)) continue;
      ++checked;
      EXPECT_GT(w.full_integrals[px->index()], 0.5) << "point " << i << ": the full phantom fills it";
      EXPECT_LT(integrals[px->index()], 1e-3) << "point " << i << ": still has contrast";
      EXPECT_GT(frame.pixels[px->index()], w.full_frame.pixels[px->index()] + 5) << "point " << i << ": not brighter";
    }
    EXPECT_GE(checked, 10) << "too few removed points project clear of the kept vessels to check";
    // The kept vessels are as opaque as before.
    std::vector<double> ratio;
    for (size_t i : kept) {
      const std::optional<Pixel> px = pixelOf(w.view, w.scenario.model.points[i]);
      if (px && w.full_integrals[px->index()] > 0.5) ratio.push_back(integrals[px->index()] / w.full_integrals[px->index()]);
    }
    EXPECT_GT(medianOf(ratio), 0.95);
  }
}

TEST(RegistrationCases, DistractorAddsAttenuationOffTheModel) {
  const World& w = world();
  const sim::ConditionFrames f = sim::makeConditionFrames(w.scenario, FrameCondition::Distractor, 4);
  ASSERT_GT(f.catheter.size(), 100u);
  const std::vector<float> integrals = f.fluoro->lineIntegrals(w.view);
  const GreyImage frame = f.fluoro->exposeNoiseFree(w.view);
  std::vector<size_t> every(w.scenario.model.points.size());
  for (size_t i = 0; i < every.size(); ++i) every[i] = i;
  int off_model = 0, crossing = 0;
  for (const Eigen::Vector3d& x : f.catheter) {
    const std::optional<Pixel> px = pixelOf(w.view, x);
    if (!px || !insideVolume(x)) continue;
    if (!projectsClearOf(w, x, every, 0.0)) ++crossing;  // over a vessel in the image
    if (!projectsClearOf(w, x, every, 3.0)) continue;
    ++off_model;
    EXPECT_LT(w.full_integrals[px->index()], 1e-3);
    EXPECT_GT(integrals[px->index()], 1.5) << "catheter at pixel " << px->col << "," << px->row;
    EXPECT_LT(frame.pixels[px->index()] + 10, w.full_frame.pixels[px->index()]);
  }
  EXPECT_GE(off_model, 50);
  EXPECT_GE(crossing, 1) << "the catheter never crosses a vessel in the image";
  // The model's vessels are unchanged where the catheter is not.
  std::vector<double> ratio;
  for (const Eigen::Vector3d& x : w.scenario.model.points) {
    const std::optional<Pixel> px = pixelOf(w.view, x);
    if (px && w.full_integrals[px->index()] > 0.5) ratio.push_back(integrals[px->index()] / w.full_integrals[px->index()]);
  }
  EXPECT_NEAR(medianOf(ratio), 1.0, 1e-3);
}

TEST(RegistrationCases, WashinReducesDistalContrast) {
  const World& w = world();
  for (std::uint64_t seed : {1u, 2u}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    const sim::ConditionFrames f = sim::makeConditionFrames(w.scenario, FrameCondition::Washin, seed);
    const std::vector<float> integrals = f.fluoro->lineIntegrals(w.view);
    const std::vector<size_t> proximal = pointsWhere(f, [](double c) { return c == 1.0; });
    const std::vector<size_t> distal = pointsWhere(f, [](double c) { return c < 1.0; });
    const std::vector<size_t> filled = pointsWhere(f, [](double c) { return c > 0.0; });
    ASSERT_GE(proximal.size(), 20u);
    ASSERT_GE(distal.size(), 20u);
    const auto ratios = [&](const std::vector<size_t>& points, bool isolated) {
      std::vector<double> r;
      for (size_t i : points) {
        const Eigen::Vector3d& x = w.scenario.model.points[i];
        const std::optional<Pixel> px = pixelOf(w.view, x);
        if (!px || w.full_integrals[px->index()] < 0.5) continue;
        if (isolated && f.point_contrast[i] == 0.0 && !projectsClearOf(w, x, filled, 3.0)) continue;
        r.push_back(integrals[px->index()] / w.full_integrals[px->index()]);
      }
      return r;
    };
    const std::vector<double> distal_ratio = ratios(distal, true);
    ASSERT_GE(distal_ratio.size(), 10u);
    EXPECT_LT(medianOf(distal_ratio), 0.25) << "distal vessels keep their contrast";
    EXPECT_GT(medianOf(ratios(proximal, false)), 0.95) << "proximal vessels lost contrast";
    // Faint (0 < c < 1) and absent (c = 0) points both exist: a graded front.
    EXPECT_LT(pointsWhere(f, [](double c) { return c > 0.0 && c < 1.0; }).size(), distal.size());
    EXPECT_FALSE(pointsWhere(f, [](double c) { return c > 0.0 && c < 1.0; }).empty());
  }
}

TEST(RegistrationCases, KeepNodesDropsConesAndAneurysmsWithTheirNodes) {
  const sim::VesselPhantom& p = world().scenario.phantom;
  std::vector<bool> keep(p.nodes.size(), true);
  keep[1] = false;  // node 1's children then have no parent
  EXPECT_THROW(sim::keepNodes(p, keep), std::invalid_argument);
  std::vector<bool> only_root(p.nodes.size(), false);
  only_root[0] = true;
  const sim::VesselPhantom root = sim::keepNodes(p, only_root);
  ASSERT_EQ(root.nodes.size(), 1u);
  EXPECT_EQ(root.nodes[0].parent, -1);
  EXPECT_TRUE(root.aneurysms.empty());
}

TEST(RegistrationCases, TargetsLieAroundTheSpotOfInterest) {
  const VesselModel& m = world().scenario.model;
  const std::vector<Eigen::Vector3d> targets = sim::targetPoints(m, 30.0);
  EXPECT_GE(targets.size(), 20u);
  EXPECT_LT(targets.size(), m.points.size());
  for (const Eigen::Vector3d& t : targets) EXPECT_LE((t - m.spots_of_interest[0]).norm(), 30.0);
}

TEST(RegistrationCases, MeanTargetErrorOfIdentityIsZeroAndOfAShiftIsTheShift) {
  const std::vector<Eigen::Vector3d> targets = sim::targetPoints(world().scenario.model);
  EXPECT_EQ(sim::meanTargetError(targets, Eigen::Matrix4d::Identity()), 0.0);
  Eigen::Matrix4d shift = Eigen::Matrix4d::Identity();
  shift.topRightCorner<3, 1>() = Eigen::Vector3d(3.0, -4.0, 12.0);
  EXPECT_NEAR(sim::meanTargetError(targets, shift), 13.0, 1e-12);
  EXPECT_NEAR(sim::meanTargetError(targets, shift, shift), 0.0, 1e-12);
  // A rotation by a about an axis through one point moves a point at r from it by 2 r sin(a/2).
  const std::vector<Eigen::Vector3d> one = {Eigen::Vector3d(10, 0, 0)};
  Eigen::Matrix4d rot = Eigen::Matrix4d::Identity();
  rot.topLeftCorner<3, 3>() = Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  EXPECT_NEAR(sim::meanTargetError(one, rot), 20.0 * std::sin(0.15), 1e-12);
}

TEST(RegistrationCases, PerturbationsHitTheRequestedInitialError) {
  const World& w = world();
  const std::vector<Eigen::Vector3d> targets = sim::targetPoints(w.scenario.model);
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& t : targets) centroid += t;
  centroid /= static_cast<double>(targets.size());
  sim::Rng rng(9);
  double max_rotation = 0.0;
  for (double wanted : {0.0, 0.3, 1.0, 2.5, 5.0, 7.5, 10.0, 14.0, 18.0, 19.99}) {
    for (int k = 0; k < 5; ++k) {
      const bool in_plane = k % 2 == 0;
      const sim::Perturbation p =
          in_plane ? sim::perturbationWithTargetError(rng, targets, wanted, {}, std::array{w.view.u, w.view.v})
                   : sim::perturbationWithTargetError(rng, targets, wanted);
      SCOPED_TRACE("wanted " + std::to_string(wanted));
      EXPECT_NEAR(p.mtre_mm, wanted, 1e-6);
      EXPECT_NEAR(sim::meanTargetError(targets, p.pose), wanted, 1e-6);
      EXPECT_LE(p.rotation_deg, 15.0 + 1e-9);
      EXPECT_LE(p.translation_mm, 25.0 + 1e-9);
      const Eigen::Matrix3d R = p.pose.topLeftCorner<3, 3>();
      EXPECT_LT((R * R.transpose() - Eigen::Matrix3d::Identity()).norm(), 1e-12);
      EXPECT_NEAR(Eigen::AngleAxisd(R).angle() * 180.0 / std::numbers::pi, p.rotation_deg, 1e-9);
      // The centroid moves by exactly the translation; in plane, not along the beam.
      const Eigen::Vector3d moved = R * centroid + p.pose.topRightCorner<3, 1>() - centroid;
      EXPECT_NEAR(moved.norm(), p.translation_mm, 1e-9);
      if (in_plane) {
        EXPECT_NEAR(moved.dot(w.view.beam), 0.0, 1e-9);
      }
      max_rotation = std::max(max_rotation, p.rotation_deg);
    }
  }
  EXPECT_GT(max_rotation, 3.0) << "the draws never rotate";
  EXPECT_THROW(sim::perturbationWithTargetError(rng, targets, 30.0), std::invalid_argument);
}

// ---------------------------------------------------------------------------------
// The quick bench end to end (in process) and the real phantom.

const std::string kShared = CARMD_SHARED_DATA;
bool haveXaPhantom() { return std::filesystem::exists(kShared + "/xa-phantom/IM8.dcm"); }

nlohmann::json quickBench() {
  BenchRegisterOptions o;
  o.quick = true;
  o.shared_data_dir = kShared;
  nlohmann::json r = benchRegister(o);
  std::cout << benchRegisterTable(r);
  return r;
}

// One test, so that the quick bench runs once (ctest runs every test in a process of its
// own: 30 s here, minutes under the sanitizers).
TEST(BenchRegister, QuickRunReportsEveryFieldAndRecoversSmallStartsOnCleanFrames) {
  const nlohmann::json r = quickBench();
  for (const char* key : {"benchmark", "reference", "quick", "seed", "simulated", "real_phantom", "targets", "peer",
                          "peer_note", "total_ms"})
    EXPECT_TRUE(r.contains(key)) << key;
#ifdef CARMD_HAVE_ITK
  // The ITK peer ran on the clean and noise cases: its time and mTRE ratios are there.
  ASSERT_TRUE(r["peer"].is_object()) << r["peer"];
  for (const char* condition : {"clean", "noise"}) {
    EXPECT_GT(r["peer"][condition]["time_ratio_itk_over_carmd"].get<double>(), 1.0) << condition;
    EXPECT_GT(r["peer"][condition]["median_mtre_ratio_itk_over_carmd"].get<double>(), 0.0) << condition;
  }
#else
  EXPECT_TRUE(r["peer"].is_null());  // built without ITK: the note says how to get it
#endif
  const nlohmann::json& s = r["simulated"];
  ASSERT_EQ(s["conditions"].size(), sim::kFrameConditions.size());
  for (size_t i = 0; i < sim::kFrameConditions.size(); ++i) {
    const nlohmann::json& c = s["conditions"][i];
    EXPECT_EQ(c["name"], sim::toString(sim::kFrameConditions[i]));
    for (const char* key : {"cases", "bins", "capture_range_mm", "groups", "successes", "status", "warm_refine_ms",
                            "cold_ms", "features_ms", "noisy", "frames"})
      EXPECT_TRUE(c.contains(key)) << c["name"] << "." << key;
    EXPECT_EQ(c["cases"], 30);
    ASSERT_EQ(c["bins"].size(), 10u);
    for (const nlohmann::json& b : c["bins"]) EXPECT_EQ(b["cases"], 3) << c["name"] << " bin " << b["from_mm"];
    EXPECT_TRUE(c["groups"].contains("within_10mm_5deg"));
    EXPECT_TRUE(c["groups"].contains("within_20mm_10deg"));
    EXPECT_GT(c["warm_refine_ms"]["median"].get<double>(), 0.0);
    EXPECT_GT(c["cold_ms"]["median"].get<double>(), c["warm_refine_ms"]["median"].get<double>());
  }
  EXPECT_TRUE(s["joint_two_view"].is_object());
  EXPECT_GE(r["targets"].size(), 2u + 2u * sim::kFrameConditions.size() + 2u + 3u);
  for (const nlohmann::json& t : r["targets"])
    for (const char* key : {"name", "measured", "target", "pass"}) EXPECT_TRUE(t.contains(key)) << key;
  const std::string table = benchRegisterTable(r);
  for (const sim::FrameCondition c : sim::kFrameConditions) EXPECT_NE(table.find(sim::toString(c)), std::string::npos);
  EXPECT_NE(table.find("peer"), std::string::npos);
  if (haveXaPhantom()) {
    ASSERT_FALSE(r["real_phantom"]["skipped"].get<bool>()) << r["real_phantom"].dump();
    EXPECT_EQ(r["real_phantom"]["joint"]["views"].size(), 4u);
    EXPECT_EQ(r["real_phantom"]["single_view"].size(), 4u);
    EXPECT_EQ(r["real_phantom"]["leave_one_out"].size(), 4u);
  }

  // And what it reports holds.
  const nlohmann::json& clean = r["simulated"]["conditions"][0];
  ASSERT_EQ(clean["name"], "clean");
  // Starts within 4 mm mTRE on noise-free frames: every one must come back within 2 mm.
  for (int b = 0; b < 2; ++b) EXPECT_EQ(clean["bins"][b]["success_rate"].get<double>(), 1.0) << "bin " << b;
  EXPECT_LT(clean["successes"]["median_final_mtre_mm"].get<double>(), 1.0);
}

// Contrast washing in: poses 6 mm off (in the detector plane, what the image does
// see) are refused at every front; the true pose is accepted once the tree is
// mostly filled (as partial fill where much of the model still has no contrast).
// Measured when written: the truth has 15 % inliers at front 0.35 and is refused
// there (the last accepted or the machine pose stays); from 22 % (front 0.5) to
// 37 % (0.6) it is accepted as partial fill; from 0.65 on as weak or ok.
TEST(RegistrationGate, PartialFillIsToldFromAWrongPose) {
  const sim::Scenario scenario = sim::buildScenario(sim::ScenarioParams{}, Eigen::Vector3d::Zero());
  const CarmView view = makeCarmView(Angulation{30, 15, 1000, 750}, Detector::centered(512, 512, 0.3));
  const std::vector<Eigen::Vector3d> targets = sim::targetPoints(scenario.model, 30.0);
  sim::Rng rng(7);
  int partial = 0;
  for (const double front : {0.35, 0.5, 0.55, 0.6, 0.65, 0.8, 0.95}) {
    const sim::ConditionFrames frames = sim::washinFrames(scenario, front);
    const RegistrationView rv{view, computeFeatureMaps(frames.expose(view, 1))};
    const RefineResult truth = assessPose(scenario.model, std::span(&rv, 1), Eigen::Matrix4d::Identity());
    if (front >= 0.55) {
      EXPECT_NE(truth.record.status, RegistrationStatus::Failed) << "front " << front << ": " << truth.record.reason;
    }
    partial += truth.record.reason.starts_with("partial fill");
    std::cout << "[ partial ] front " << front << ": " << toString(truth.record.status) << " " << truth.record.reason << "\n";
    for (int k = 0; k < 6; ++k) {
      const sim::Perturbation off = sim::perturbationWithTargetError(rng, targets, 6.0, {}, std::array{view.u, view.v});
      const RefineResult wrong = assessPose(scenario.model, std::span(&rv, 1), off.pose);
      EXPECT_EQ(wrong.record.status, RegistrationStatus::Failed)
          << "front " << front << ": a pose " << off.mtre_mm << " mm off accepted (" << wrong.record.reason << ")";
    }
  }
  EXPECT_GE(partial, 1) << "no front exercised the partial-fill verdict";
}

// Refining from the true pose on wash-in frames (a quarter to half of the tree
// filled, four views): the unfilled model points must not pull the pose away.
// Measured when written: median 0.47 mm, worst 2.1 mm of the 20 frames; with the
// earlier, wider kernels (Cauchy 3 / 1.5 px) median 0.82 mm, worst 8.7 mm.
TEST(RegistrationCases, UnfilledPointsDoNotPullTheTruePoseAway) {
  const sim::Scenario scenario = sim::buildScenario(sim::ScenarioParams{}, Eigen::Vector3d::Zero());
  const std::vector<Eigen::Vector3d> targets = sim::targetPoints(scenario.model, 30.0);
  std::vector<double> reached;
  for (const double front : {0.55, 0.6, 0.65, 0.7, 0.75}) {
    const sim::ConditionFrames frames = sim::washinFrames(scenario, front);
    for (const auto& [primary, secondary] : {std::pair{0.0, 0.0}, {30.0, 15.0}, {-35.0, 25.0}, {55.0, -20.0}}) {
      const CarmView view = makeCarmView(Angulation{primary, secondary, 1000, 750}, Detector::centered(512, 512, 0.3));
      const RegistrationView rv{view, computeFeatureMaps(frames.expose(view, 1))};
      const RefineResult r = refineViews(scenario.model, std::span(&rv, 1), Eigen::Matrix4d::Identity());
      ASSERT_TRUE(r.reached_pose) << "front " << front << ", view " << primary << "/" << secondary << ": "
                                  << r.record.reason;
      reached.push_back(sim::meanTargetError(targets, *r.reached_pose));
      EXPECT_LT(reached.back(), 3.0) << "front " << front << ", view " << primary << "/" << secondary;
    }
  }
  std::sort(reached.begin(), reached.end());
  EXPECT_LT(reached[reached.size() / 2], 0.6);
}

// Starts 16-23 mm off on clean, missing-segment and distractor frames: where the
// plain refinement is refused (it stopped in a wrong basin), the local search
// around the start finds the pose; whatever it accepts is near the truth.
TEST(LocalSearch, RecoversStartsThePlainRefinementLoses) {
  const sim::Scenario scenario = sim::buildScenario(sim::ScenarioParams{}, Eigen::Vector3d::Zero());
  const CarmView view = makeCarmView(Angulation{30, 15, 1000, 750}, Detector::centered(512, 512, 0.3));
  const std::vector<Eigen::Vector3d> targets = sim::targetPoints(scenario.model, 30.0);
  sim::Rng rng(11);
  int refused = 0, recovered = 0;
  for (const sim::FrameCondition condition :
       {sim::FrameCondition::Clean, sim::FrameCondition::Missing, sim::FrameCondition::Distractor})
    for (std::uint64_t variant = 0; variant < 3; ++variant) {
      const sim::ConditionFrames frames = sim::makeConditionFrames(scenario, condition, 100 + variant);
      const RegistrationView rv{view, computeFeatureMaps(frames.expose(view, 1))};
      for (int k = 0; k < 8; ++k) {
        const sim::Perturbation start =
            sim::perturbationWithTargetError(rng, targets, 16.0 + k, {}, std::array{view.u, view.v});
        const RefineResult plain = refineViews(scenario.model, std::span(&rv, 1), start.pose);
        bool searched = false;
        const RefineResult r = recoverNear(scenario.model, std::span(&rv, 1), start.pose, {}, &searched);
        EXPECT_EQ(searched, plain.record.status == RegistrationStatus::Failed);
        const double error = sim::meanTargetError(targets, r.record.pose);
        if (r.record.status != RegistrationStatus::Failed) {
          EXPECT_LT(error, 5.0) << sim::toString(condition) << ": a pose " << error << " mm off accepted ("
                                << r.record.reason << ")";
        } else {
          EXPECT_EQ(r.record.pose, start.pose);  // refused: the start stays
        }
        if (searched) {
          ++refused;
          recovered += r.record.status != RegistrationStatus::Failed && error < 2.0;
        }
      }
    }
  std::cout << "[ local search ] " << recovered << " of " << refused << " refused starts recovered\n";
  ASSERT_GE(refused, 5) << "too few refused starts to exercise the search";
  EXPECT_GE(recovered, refused * 2 / 3);
}

TEST(BenchRegister, MissingDataDirectoryIsSkippedWithAReason) {
  BenchRegisterOptions o;
  o.quick = true;
  o.cases_per_condition = 10;
  o.shared_data_dir = "/nonexistent/carmd-shared";
  const nlohmann::json r = benchRegister(o);
  EXPECT_TRUE(r["real_phantom"]["skipped"].get<bool>());
  EXPECT_NE(r["real_phantom"]["reason"].get<std::string>().find("not found"), std::string::npos);
  for (const nlohmann::json& t : r["targets"])
    if (t["name"].get<std::string>().starts_with("real phantom")) {
      EXPECT_TRUE(t["pass"].is_null());
    }
}

// Regression on real data. Measured when written (joint 4-view via the global search,
// as `carmd register` runs it): mean reprojection at the isocentre 0.49-0.65 mm per
// view; leave-one-view-out 0.67-0.75 mm. Thresholds leave ~0.15-0.25 mm of margin.
TEST(RealPhantom, JointAndLeaveOneViewOutStayAccurate) {
  if (!haveXaPhantom()) GTEST_SKIP() << "shared XA data not present";
  const std::string dir = kShared + "/xa-phantom/";
  RegisterOptions ro;
  ro.model_path = dir + "centerlines.vtk";
  ro.dicom_paths = {dir + "IM1.dcm", dir + "IM2.dcm", dir + "IM5.dcm", dir + "IM8.dcm"};
  const nlohmann::json report = registerXa(ro);
  ASSERT_NE(report["status"], "failed") << report["reason"];
  Eigen::Matrix4d pose;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) pose(r, c) = report["pose"][r][c].get<double>();
  for (const nlohmann::json& v : report["views"])
    EXPECT_LE(v["final"]["mean_mm_isocentre"].get<double>(), 0.8) << v["file"];

  const VesselModel model = loadVesselModel(ro.model_path);
  const std::vector<XaRegistrationView> xa = loadXaViews(ro.dicom_paths, std::nullopt);
  for (size_t k = 0; k < xa.size(); ++k) {
    std::vector<RegistrationView> others;
    for (size_t i = 0; i < xa.size(); ++i)
      if (i != k) others.push_back(xa[i].view);
    const RefineResult r = refineViews(model, others, pose);
    EXPECT_NE(r.record.status, RegistrationStatus::Failed) << xa[k].path << ": " << r.record.reason;
    const ViewFit held_out = evaluateFit(model, xa[k].view, r.record.pose);
    std::cout << "[ loo ] " << xa[k].path << ": " << held_out.mean_mm_isocentre << " mm\n";
    EXPECT_LE(held_out.mean_mm_isocentre, 1.0) << xa[k].path;
    EXPECT_GT(held_out.points_in_field, 100) << xa[k].path;
  }
}

}  // namespace
}  // namespace carmd
