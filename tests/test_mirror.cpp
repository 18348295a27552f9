// Mirror math: Eq 1-4 reflection, §2.2 alignment (as the paper's steps, tested by
// the property itself), §2.6 pose from a local frame, orbiting while aligned.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <random>

#include "core/geometry.hpp"
#include "core/mirror.hpp"
#include "core/mirror_controller.hpp"

using namespace carmd;

namespace {

Eigen::Vector3d randomUnit(std::mt19937_64& rng) {
  std::normal_distribution<double> n;
  return Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized();
}

Eigen::Vector3d randomPoint(std::mt19937_64& rng, double r) {
  std::uniform_real_distribution<double> u(-r, r);
  return {u(rng), u(rng), u(rng)};
}

double distanceToLine(const Eigen::Vector3d& x, const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return ((x - a).cross(b - a)).norm() / (b - a).norm();
}

}  // namespace

TEST(Reflection, Eq4PropertiesOverRandomPlanes) {
  std::mt19937_64 rng(10);
  for (int i = 0; i < 1000; ++i) {
    const Eigen::Vector3d p = randomPoint(rng, 200), n = randomUnit(rng);
    const Eigen::Matrix4d M = reflectionMatrix(p, n);
    ASSERT_LT((M * M - Eigen::Matrix4d::Identity()).norm(), 1e-9);
    ASSERT_NEAR(M.determinant(), -1.0, 1e-9);
    ASSERT_NEAR((M.topLeftCorner<3, 3>().determinant()), -1.0, 1e-9);
    // Points on the plane stay put.
    const Eigen::Vector3d on = p + randomUnit(rng).cross(n) * 37.0;
    ASSERT_LT((transformPoint(M, on) - on).norm(), 1e-9);
    // A point and its image: equidistant, on opposite sides, joined along n (Eq 1).
    const Eigen::Vector3d x = randomPoint(rng, 300);
    const Eigen::Vector3d xm = transformPoint(M, x);
    ASSERT_NEAR(n.dot(x - p), -n.dot(xm - p), 1e-9);
    ASSERT_LT(((x - xm) - 2.0 * n.dot(x - p) * n).norm(), 1e-9);
    // Eq 2 / Eq 3 written out.
    ASSERT_LT((xm - (x - 2.0 * (x.dot(n) - p.dot(n)) * n)).norm(), 1e-9);
  }
}

TEST(Alignment, MirroredSpotLiesOnTheRayThroughTheMirrorCentre) {
  std::mt19937_64 rng(11);
  int checked = 0;
  for (int i = 0; i < 2000; ++i) {
    const Eigen::Vector3d X = randomPoint(rng, 100) + Eigen::Vector3d(0, 800, 0);
    const Eigen::Vector3d S = randomPoint(rng, 80);
    const Eigen::Vector3d c = S + randomUnit(rng) * std::uniform_real_distribution<double>(10, 150)(rng);
    const auto n = alignedNormal(c, S, X);
    const bool behind = (S - c).normalized().dot((c - X).normalized()) > 1 - 1e-12;
    if (!n) {
      ASSERT_TRUE(behind);
      continue;
    }
    ++checked;
    ASSERT_NEAR(n->norm(), 1.0, 1e-12);
    ASSERT_TRUE(facesSource(c, *n, X));  // the flip of §2.2
    const Eigen::Vector3d Sm = transformPoint(reflectionMatrix(c, *n), S);
    // S' on the line X-c, beyond the mirror as seen from the source.
    ASSERT_LT(distanceToLine(Sm, X, c), 1e-7 * (1 + (Sm - X).norm()));
    ASSERT_GT((Sm - X).dot(c - X), (c - X).squaredNorm() - 1e-6);
    // Law of reflection: equal angles to the normal.
    ASSERT_NEAR(n->dot((S - c).normalized()), n->dot((X - c).normalized()), 1e-9);
  }
  EXPECT_GT(checked, 1900);
}

TEST(Alignment, MirroredSpotProjectsOntoTheMirrorCentresPixel) {
  std::mt19937_64 rng(12);
  std::uniform_real_distribution<double> prim(-120, 120), sec(-45, 45), off(-40, 40);
  for (int i = 0; i < 500; ++i) {
    Angulation a;
    a.primary_deg = prim(rng);
    a.secondary_deg = sec(rng);
    const CarmView view = makeCarmView(a, Detector::centered(512, 512, 0.3));
    const Eigen::Vector3d S(off(rng), off(rng), off(rng));
    const Eigen::Vector3d c = S + randomUnit(rng) * 60.0;
    const auto n = alignedNormal(c, S, view.source);
    if (!n) continue;
    const Eigen::Vector3d Sm = transformPoint(reflectionMatrix(c, *n), S);
    ASSERT_LT((view.project(Sm) - view.project(c)).norm(), 1e-6);
  }
}

TEST(Alignment, DegenerateConfigurations) {
  const Eigen::Vector3d X(0, 800, 0), c(0, 0, 0);
  // S directly behind the mirror on the incoming ray: no mirror can show it.
  EXPECT_FALSE(alignedNormal(c, Eigen::Vector3d(0, -50, 0), X).has_value());
  // S between the source and the mirror: the mirror faces the source straight on.
  const auto n = alignedNormal(c, Eigen::Vector3d(0, 50, 0), X);
  ASSERT_TRUE(n.has_value());
  EXPECT_LT((*n - Eigen::Vector3d(0, 1, 0)).norm(), 1e-12);
  EXPECT_FALSE(alignedNormal(c, c, X).has_value());
  EXPECT_FALSE(alignedNormal(X, c, X).has_value());
}

TEST(MirrorPose, LocalFrameOriginAndXAxisGiveCentreAndNormal) {
  std::mt19937_64 rng(13);
  for (int i = 0; i < 500; ++i) {
    const Eigen::Matrix3d rot = Eigen::Quaterniond::UnitRandom().toRotationMatrix();
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    T.topLeftCorner<3, 3>() = rot * 1.7;  // a dragger's motion matrix may scale
    T.topRightCorner<3, 1>() = randomPoint(rng, 200);
    const MirrorPose pose = MirrorPose::fromLocalToWorld(T, {20, 10});
    ASSERT_LT((pose.center - T.topRightCorner<3, 1>()).norm(), 1e-9);
    ASSERT_LT((pose.normal() - rot.col(0)).norm(), 1e-9);
    ASSERT_LT((pose.axes.transpose() * pose.axes - Eigen::Matrix3d::Identity()).norm(), 1e-9);
    ASSERT_NEAR(pose.axes.determinant(), 1.0, 1e-9);
    // The reflection built from the pose is the reflection about that plane.
    ASSERT_LT((pose.reflection() - reflectionMatrix(T.topRightCorner<3, 1>(), rot.col(0))).norm(), 1e-9);
    // Round trip through localToWorld.
    const MirrorPose again = MirrorPose::fromLocalToWorld(pose.localToWorld(), pose.half_size_mm);
    ASSERT_LT((again.axes - pose.axes).norm(), 1e-9);
  }
}

TEST(MirrorController, OrbitKeepsTheMirrorAlignedAndAtItsDistance) {
  Angulation a;
  a.primary_deg = 25;
  a.secondary_deg = -10;
  const CarmView view = makeCarmView(a, Detector::centered(512, 512, 0.3));
  const Eigen::Vector3d S(12, -7, 30);
  MirrorController mc;
  mc.apply({0, MirrorAction::SnapAlign});
  std::mt19937_64 rng(14);
  std::uniform_real_distribution<double> d(-15, 15);
  const Eigen::Vector3d start = mc.frame(view, S).pose.center;
  double travel = 0;
  for (int i = 0; i < 1000; ++i) {
    mc.apply({0, MirrorAction::Orbit, d(rng), d(rng)});
    const MirrorFrame f = mc.frame(view, S);
    ASSERT_TRUE(f.aligned);
    ASSERT_TRUE(f.valid);
    ASSERT_NEAR((f.pose.center - S).norm(), mc.state().distance_mm, 1e-9);
    ASSERT_LE(std::abs(mc.state().elevation_deg), 75.0);
    const Eigen::Vector3d Sm = transformPoint(f.M(), S);
    ASSERT_LT((view.project(Sm) - view.project(f.pose.center)).norm(), 1e-6);
    travel = std::max(travel, (f.pose.center - start).norm());
  }
  EXPECT_GT(travel, mc.state().distance_mm);  // the orbit really moves the mirror
}

TEST(MirrorController, TiltBreaksAlignmentAndSnapRestoresIt) {
  const CarmView view = makeCarmView(Angulation{}, Detector::centered(512, 512, 0.3));
  const Eigen::Vector3d S(0, 0, 0);
  MirrorController mc;
  mc.apply({0, MirrorAction::Tilt, 10, 0});
  MirrorFrame f = mc.frame(view, S);
  EXPECT_FALSE(f.aligned);
  EXPECT_GT((view.project(transformPoint(f.M(), S)) - view.project(f.pose.center)).norm(), 5.0);
  mc.apply({0, MirrorAction::SnapAlign});
  f = mc.frame(view, S);
  EXPECT_TRUE(f.aligned);
  // Distance and size stay inside their limits, garbage input is ignored.
  mc.apply({0, MirrorAction::Distance, -1e6});
  EXPECT_DOUBLE_EQ(mc.state().distance_mm, MirrorLimits{}.min_distance_mm);
  mc.apply({0, MirrorAction::Resize, NAN});
  EXPECT_DOUBLE_EQ(mc.state().half_size_mm, MirrorState{}.half_size_mm);
  mc.apply({0, MirrorAction::NextEncoding});
  EXPECT_EQ(mc.state().encoding, DepthEncoding::RB);
}
