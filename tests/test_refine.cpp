// Single-view 2D/3D refinement on simulated frames: recovery of known pose
// perturbations, and the bad inputs that must fail without moving the pose.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <iostream>
#include <limits>
#include <numbers>
#include <random>
#include <string>

#include "registration/refine.hpp"
#include "registration/tracker.hpp"
#include "registration/vessel_features.hpp"
#include "sim/fluoro.hpp"
#include "sim/phantom.hpp"
#include "sim/scenario.hpp"

namespace carmd {
namespace {

struct World {
  sim::VesselPhantom phantom;
  VesselModel model;
  CarmView view;
  GreyImage clean, noisy;
  FeatureMaps clean_maps, noisy_maps;
};

// Built once: voxelizing and ray casting dominate the test's runtime.
const World& world() {
  static const World w = [] {
    World x;
    x.phantom = sim::generatePhantom(sim::PhantomParams{}, Eigen::Vector3d::Zero());
    x.model = sim::toVesselModel(x.phantom);
    sim::FluoroSimulator fluoro(sim::voxelize(x.phantom, 0.5, Eigen::Vector3d::Zero(), 256), sim::FluoroParams{});
    x.view = makeCarmView(Angulation{30, 15, 1000, 750}, Detector::centered(512, 512, 0.3));
    x.clean = fluoro.exposeNoiseFree(x.view);
    x.noisy = fluoro.expose(x.view, 1);
    x.clean_maps = computeFeatureMaps(x.clean);
    x.noisy_maps = computeFeatureMaps(x.noisy);
    return x;
  }();
  return w;
}

Eigen::Vector3d centroid(const VesselModel& m) {
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& p : m.points) c += p;
  return c / static_cast<double>(m.points.size());
}

// A rotation of up to max_deg about a random axis through the model centroid, then
// an in-plane (detector u/v) shift of up to max_mm per axis. The truth is identity.
Eigen::Matrix4d perturbation(std::mt19937& rng, const World& w, double max_deg, double max_mm) {
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  const Eigen::Vector3d axis = Eigen::Vector3d(unit(rng), unit(rng), unit(rng)).normalized();
  const double angle = unit(rng) * max_deg * std::numbers::pi / 180.0;
  const Eigen::Matrix3d R = Eigen::AngleAxisd(angle, axis).toRotationMatrix();
  const Eigen::Vector3d c = centroid(w.model);
  const Eigen::Vector3d shift = max_mm * (unit(rng) * w.view.u + unit(rng) * w.view.v);
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = R;
  T.topRightCorner<3, 1>() = c - R * c + shift;
  return T;
}

Eigen::Vector2d projectPosed(const CarmView& view, const Eigen::Matrix4d& pose, const Eigen::Vector3d& x) {
  return view.project(pose.topLeftCorner<3, 3>() * x + pose.topRightCorner<3, 1>());
}

double meanReprojectionPx(const World& w, const Eigen::Matrix4d& pose) {
  double sum = 0.0;
  for (const Eigen::Vector3d& p : w.model.points) sum += (projectPosed(w.view, pose, p) - w.view.project(p)).norm();
  return sum / static_cast<double>(w.model.points.size());
}

double aneurysmErrorPx(const World& w, const Eigen::Matrix4d& pose) {
  const Eigen::Vector3d a = w.model.spots_of_interest.at(0);
  return (projectPosed(w.view, pose, a) - w.view.project(a)).norm();
}

void expectRecovers(const FeatureMaps& maps, int cases, std::uint32_t seed) {
  const World& w = world();
  std::mt19937 rng(seed);
  double total_ms = 0.0;
  for (int i = 0; i < cases; ++i) {
    const Eigen::Matrix4d initial = perturbation(rng, w, 4.0, 7.0);
    const auto t0 = std::chrono::steady_clock::now();
    const RegistrationRecord rec = refineSingleView(w.model, w.view, maps, initial);
    total_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    SCOPED_TRACE("case " + std::to_string(i) + ": " + rec.reason);
    EXPECT_EQ(rec.status, RegistrationStatus::Ok);
    EXPECT_LT(meanReprojectionPx(w, rec.pose), 0.5) << "before: " << meanReprojectionPx(w, initial) << " px";
    EXPECT_LT(aneurysmErrorPx(w, rec.pose), 1.0) << "before: " << aneurysmErrorPx(w, initial) << " px";
  }
  std::cout << "[ refine ] mean " << total_ms / cases << " ms per refinement (512^2)\n";
}

TEST(VesselFeatures, FindsCentrelinesInsideTheShutter) {
  const World& w = world();
  const FeatureMaps& m = w.clean_maps;
  ASSERT_EQ(m.distance.size(), 3u);
  EXPECT_GT(m.vessel_fraction, 0.005);
  EXPECT_LT(m.vessel_fraction, 0.1);
  EXPECT_DOUBLE_EQ(m.scale[2], 0.25);
  EXPECT_EQ(m.distance[2].cols, 128);
  // Most projected model points lie close to a detected centreline.
  int near = 0;
  for (const Eigen::Vector3d& p : w.model.points) {
    const Eigen::Vector2d px = w.view.project(p);
    const int c = static_cast<int>(std::lround(px.x())), r = static_cast<int>(std::lround(px.y()));
    if (c >= 0 && r >= 0 && c < 512 && r < 512 && m.distance[0].at<double>(r, c) < 2.0) ++near;
  }
  EXPECT_GT(near, 0.7 * static_cast<double>(w.model.points.size()));
}

TEST(VesselFeatures, FlatFrameHasNoVessels) {
  GreyImage flat(512, 512, 8);
  std::fill(flat.pixels.begin(), flat.pixels.end(), std::uint16_t{128});
  EXPECT_EQ(computeFeatureMaps(flat).vessel_fraction, 0.0);
}

TEST(RefineSingleView, RecoversPerturbationsOnCleanFrame) { expectRecovers(world().clean_maps, 8, 42); }

TEST(RefineSingleView, RecoversPerturbationsOnNoisyFrame) { expectRecovers(world().noisy_maps, 4, 7); }

// A start that leaves part of the tree outside the field: the padded distance map
// keeps pulling the points that leave the image, so the shift is still recovered.
TEST(RefineSingleView, RecoversAShiftThatPushesPointsOutOfTheField) {
  const World& w = world();
  Eigen::Matrix4d initial = Eigen::Matrix4d::Identity();
  initial.topRightCorner<3, 1>() = 15.0 * w.view.u - 15.0 * w.view.v;
  const RegistrationRecord rec = refineSingleView(w.model, w.view, w.clean_maps, initial);
  EXPECT_EQ(rec.status, RegistrationStatus::Ok) << rec.reason;
  EXPECT_LT(meanReprojectionPx(w, rec.pose), 0.5) << "before: " << meanReprojectionPx(w, initial) << " px";
}

// The cost itself: the mean distance-map value of the projected model is lowest at
// the true pose and grows along any line away from it (random directions in
// rotation and in-plane shift), on the clean and the noisy frame's maps.
TEST(RegistrationCost, IsLowestAtTheTruthAndGrowsAwayFromIt) {
  const World& w = world();
  std::mt19937 rng(99);
  for (const FeatureMaps* maps : {&w.clean_maps, &w.noisy_maps}) {
    const RegistrationView rv{w.view, *maps};
    const double at_truth = evaluateFit(w.model, rv, Eigen::Matrix4d::Identity()).mean_px;
    EXPECT_LT(at_truth, 1.0);
    for (int trial = 0; trial < 20; ++trial) {
      const Eigen::Matrix4d direction = perturbation(rng, w, 3.0, 4.0);
      // Scale the same perturbation: 1/3, 2/3 and the whole of it.
      const Eigen::AngleAxisd aa(Eigen::Matrix3d(direction.topLeftCorner<3, 3>()));
      double previous = at_truth;
      for (double f : {1.0 / 3.0, 2.0 / 3.0, 1.0}) {
        Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
        const Eigen::Matrix3d R = Eigen::AngleAxisd(f * aa.angle(), aa.axis()).toRotationMatrix();
        const Eigen::Vector3d c = centroid(w.model);
        const Eigen::Vector3d shift = direction.topRightCorner<3, 1>() - (c - direction.topLeftCorner<3, 3>() * c);
        T.topLeftCorner<3, 3>() = R;
        T.topRightCorner<3, 1>() = c - R * c + f * shift;
        const double cost = evaluateFit(w.model, rv, T).mean_px;
        EXPECT_GT(cost, previous) << "trial " << trial << " at " << f;
        previous = cost;
      }
    }
  }
}

TEST(RefineSingleView, FlatFrameFailsAndKeepsThePose) {
  const World& w = world();
  GreyImage flat(512, 512, 8);
  std::fill(flat.pixels.begin(), flat.pixels.end(), std::uint16_t{128});
  std::mt19937 rng(1);
  const Eigen::Matrix4d initial = perturbation(rng, w, 3.0, 5.0);
  const RegistrationRecord rec = refineSingleView(w.model, w.view, computeFeatureMaps(flat), initial);
  EXPECT_EQ(rec.status, RegistrationStatus::Failed);
  EXPECT_NE(rec.reason.find("no vessels"), std::string::npos) << rec.reason;
  EXPECT_EQ(rec.pose, initial);
}

TEST(RefineSingleView, EmptyModelFails) {
  const World& w = world();
  const RegistrationRecord rec = refineSingleView(VesselModel{}, w.view, w.clean_maps, Eigen::Matrix4d::Identity());
  EXPECT_EQ(rec.status, RegistrationStatus::Failed);
  EXPECT_NE(rec.reason.find("empty model"), std::string::npos) << rec.reason;
  EXPECT_EQ(rec.pose, Eigen::Matrix4d::Identity());
}

TEST(RefineSingleView, ModelOutsideTheImageIsNeverOk) {
  const World& w = world();
  for (double shift_mm : {60.0, 300.0}) {
    Eigen::Matrix4d initial = Eigen::Matrix4d::Identity();
    initial.topRightCorner<3, 1>() = shift_mm * w.view.u;
    const RegistrationRecord rec = refineSingleView(w.model, w.view, w.clean_maps, initial);
    EXPECT_NE(rec.status, RegistrationStatus::Ok) << shift_mm << " mm";
    EXPECT_FALSE(rec.reason.empty());
    if (rec.status == RegistrationStatus::Failed) {
      EXPECT_EQ(rec.pose, initial);
    }
  }
}

TEST(RefineSingleView, NaNPoseFails) {
  const World& w = world();
  Eigen::Matrix4d initial = Eigen::Matrix4d::Identity();
  initial(0, 3) = std::numeric_limits<double>::quiet_NaN();
  const RegistrationRecord rec = refineSingleView(w.model, w.view, w.clean_maps, initial);
  EXPECT_EQ(rec.status, RegistrationStatus::Failed);
  EXPECT_NE(rec.reason.find("NaN"), std::string::npos) << rec.reason;
}


Frame frameOf(const GreyImage& image, TimeNs t) {
  Frame f;
  f.image = image;
  f.t_capture_ns = t;
  return f;
}

// Multi-view: two views of the same scene fix the depth, so a shift along one
// view's beam (which that view alone barely sees) is recovered without a prior.
TEST(RefineViews, TwoViewsRecoverADepthShiftOneViewCannotSee) {
  const World& w = world();
  sim::FluoroSimulator fluoro(sim::voxelize(w.phantom, 0.5, Eigen::Vector3d::Zero(), 256), sim::FluoroParams{});
  const CarmView side = makeCarmView(Angulation{-40, 0, 1000, 750}, Detector::centered(512, 512, 0.3));
  const RegistrationView views[2] = {{w.view, w.clean_maps}, {side, computeFeatureMaps(fluoro.exposeNoiseFree(side))}};
  Eigen::Matrix4d initial = Eigen::Matrix4d::Identity();
  initial.topRightCorner<3, 1>() = 8.0 * w.view.beam;
  const RefineResult joint = refineViews(w.model, views, initial);
  ASSERT_NE(joint.record.status, RegistrationStatus::Failed) << joint.record.reason;
  EXPECT_FALSE(joint.depth_prior);
  const Eigen::Vector3d joint_shift = joint.record.pose.topRightCorner<3, 1>();
  EXPECT_LT(joint_shift.norm(), 0.5);
  ASSERT_EQ(joint.views.size(), 2u);
  for (const ViewFit& f : joint.views) EXPECT_LT(f.mean_inlier_px, 1.0);
  // The first view alone keeps (most of) the shift: its prior holds the start depth.
  const RefineResult single = refineViews(w.model, std::span(views, 1), initial);
  EXPECT_TRUE(single.depth_prior);
  const Eigen::Vector3d single_shift = single.record.pose.topRightCorner<3, 1>();
  EXPECT_GT(std::abs(w.view.beam.dot(single_shift)), 4.0);
}

// The tracker: skips frames without vessels, never lets a failed refinement move
// the pose, and refines a perturbed start towards the truth.
TEST(RegistrationTracker, SkipsEmptyFramesKeepsThePoseOnFailureAndRefines) {
  const World& w = world();
  std::mt19937 rng(5);
  const Eigen::Matrix4d machine = perturbation(rng, w, 2.0, 3.0);
  RegistrationTracker tracker(w.model, machine);
  EXPECT_EQ(tracker.latest().shown.status, RegistrationStatus::Machine);

  GreyImage flat(512, 512, 8);
  std::fill(flat.pixels.begin(), flat.pixels.end(), std::uint16_t{128});
  tracker.submit(frameOf(flat, 1000), w.view);
  auto r = tracker.waitFor(1000, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  EXPECT_EQ(tracker.stats().skipped, 1u);
  EXPECT_EQ(r->shown.pose, machine);

  // A view that does not see the model: the refinement fails, the pose stays.
  const CarmView away = makeCarmView(Angulation{30, 15, 1000, 750, Eigen::Vector3d(0, 0, 400)}, w.view.detector);
  tracker.submit(frameOf(w.clean, 2000), away);
  r = tracker.waitFor(2000, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  EXPECT_EQ(r->last_attempt.status, RegistrationStatus::Failed);
  EXPECT_EQ(r->shown.pose, machine);
  EXPECT_EQ(r->shown.status, RegistrationStatus::Machine);

  tracker.submit(frameOf(w.clean, 3000), w.view);
  r = tracker.waitFor(3000, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  EXPECT_EQ(r->last_attempt.status, RegistrationStatus::Ok) << r->last_attempt.reason;
  EXPECT_EQ(r->shown.t_frame_ns, 3000);
  EXPECT_LT(meanReprojectionPx(w, r->shown.pose), 0.5 * meanReprojectionPx(w, machine));
}

// A C-arm angulation that is wrong by a few degrees (the image disagrees with it): the
// refinement would rotate the model to make up for it, a step no patient makes
// between two frames. The tracker refuses the step, and after failures in a row
// starts again from the machine pose.
TEST(RegistrationTracker, APoseThatJumpsIsRefusedAndFailuresInARowFallBackToTheMachinePose) {
  const World& w = world();
  std::mt19937 rng(9);
  const Eigen::Matrix4d machine = perturbation(rng, w, 1.0, 1.0);
  TrackerParams params;
  params.fall_back_after_failures = 2;
  RegistrationTracker tracker(w.model, machine, params);
  tracker.submit(frameOf(w.clean, 1000), w.view);
  auto r = tracker.waitFor(1000, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  ASSERT_EQ(r->shown.status, RegistrationStatus::Ok) << r->shown.reason;
  EXPECT_FALSE(r->confirmed) << "a first fit from the machine pose has no second fit agreeing yet";
  tracker.submit(frameOf(w.clean, 1500), w.view);
  r = tracker.waitFor(1500, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  ASSERT_EQ(r->shown.status, RegistrationStatus::Ok) << r->shown.reason;
  EXPECT_TRUE(r->confirmed);
  const Eigen::Matrix4d good = r->shown.pose;

  // The same image, with a view whose primary angle is 4 degrees off.
  const CarmView wrong = makeCarmView(Angulation{34, 15, 1000, 750}, w.view.detector);
  tracker.submit(frameOf(w.clean, 2000), wrong);
  r = tracker.waitFor(2000, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  EXPECT_EQ(r->last_attempt.status, RegistrationStatus::Failed);
  EXPECT_NE(r->last_attempt.reason.find("jumped"), std::string::npos) << r->last_attempt.reason;
  EXPECT_EQ(r->shown.pose, good) << "a refused step leaves the pose";
  EXPECT_EQ(r->shown.status, RegistrationStatus::Ok);
  EXPECT_EQ(tracker.stats().fall_backs, 0u);

  tracker.submit(frameOf(w.clean, 3000), wrong);
  r = tracker.waitFor(3000, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  EXPECT_EQ(r->last_attempt.status, RegistrationStatus::Failed);
  EXPECT_EQ(r->shown.status, RegistrationStatus::Machine) << "two failures in a row: back to the machine pose";
  EXPECT_EQ(r->shown.pose, machine);
  EXPECT_EQ(r->shown.t_frame_ns, 0) << "the machine pose was confirmed on no frame";
  EXPECT_FALSE(r->confirmed);
  EXPECT_EQ(tracker.stats().fall_backs, 1u);

  // The right view again: tracked from the machine pose, accepted.
  tracker.submit(frameOf(w.clean, 4000), w.view);
  r = tracker.waitFor(4000, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  EXPECT_EQ(r->shown.status, RegistrationStatus::Ok) << r->last_attempt.reason;
  EXPECT_LT(meanReprojectionPx(w, r->shown.pose), 0.5);
}

// The frame path saw the angulation jump: from the frame it names on, tracking starts
// again from the machine pose at once, without spending failed attempts on the pose
// fitted under the old view; a frame captured before it is tracked as before.
TEST(RegistrationTracker, ARestartAskedForAFrameStartsItsRefinementFromTheMachinePose) {
  const World& w = world();
  std::mt19937 rng(9);
  const Eigen::Matrix4d machine = perturbation(rng, w, 1.0, 1.0);
  RegistrationTracker tracker(w.model, machine);
  std::optional<TrackedRegistration> r;
  for (TimeNs t : {1000, 1500}) {  // one at a time: a second would supersede the first
    tracker.submit(frameOf(w.clean, t), w.view);
    r = tracker.waitFor(t, std::chrono::seconds(20));
    ASSERT_TRUE(r);
  }
  ASSERT_TRUE(r->confirmed) << r->last_attempt.reason;

  const CarmView wrong = makeCarmView(Angulation{34, 15, 1000, 750}, w.view.detector);
  tracker.restartFromMachine(2000, "angulation jumped 4.0 deg in 33 ms without motion");
  tracker.submit(frameOf(w.clean, 1900), wrong);  // captured before the jump it was told of
  r = tracker.waitFor(1900, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  EXPECT_NE(r->last_attempt.reason.find("jumped from the last accepted pose"), std::string::npos)
      << r->last_attempt.reason;
  EXPECT_EQ(tracker.stats().restarts, 0u);

  tracker.submit(frameOf(w.clean, 2000), wrong);
  r = tracker.waitFor(2000, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  EXPECT_EQ(tracker.stats().restarts, 1u);
  EXPECT_EQ(tracker.stats().fall_backs, 0u);
  // Refined from the machine pose, which the step limit does not bind: accepted, a
  // first fit that no second one confirms yet.
  EXPECT_EQ(r->shown.status, RegistrationStatus::Ok) << r->last_attempt.reason;
  EXPECT_EQ(r->shown.t_frame_ns, 2000);
  EXPECT_FALSE(r->confirmed);
  tracker.submit(frameOf(w.clean, 2500), wrong);
  r = tracker.waitFor(2500, std::chrono::seconds(20));
  ASSERT_TRUE(r);
  EXPECT_TRUE(r->confirmed) << r->last_attempt.reason;
  EXPECT_EQ(tracker.stats().restarts, 1u) << "a request is done once";
}

// submit() never waits for the worker: a burst is absorbed, older frames superseded.
TEST(RegistrationTracker, ABurstOfFramesIsSupersededNotQueued) {
  const World& w = world();
  RegistrationTracker tracker(w.model, Eigen::Matrix4d::Identity());
  for (int k = 1; k <= 30; ++k) tracker.submit(frameOf(w.clean, k), w.view);
  ASSERT_TRUE(tracker.waitFor(30, std::chrono::seconds(30)));
  const TrackerStats s = tracker.stats();
  EXPECT_EQ(s.submitted, 30u);
  EXPECT_GT(s.superseded, 0u);
  EXPECT_EQ(s.refined + s.skipped + s.superseded, 30u);
}

}  // namespace
}  // namespace carmd
