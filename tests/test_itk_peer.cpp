// The ITK intensity-based peer (bench/itk_peer.hpp): its DRR must land where
// CarmView::project says (mirror, pose and volume-direction conventions), agree with the
// simulator's own ray integrals, and recover a known small perturbation.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <iostream>
#include <numbers>
#include <string>
#include <vector>

#include "bench/itk_peer.hpp"
#include "sim/fluoro.hpp"
#include "sim/phantom.hpp"
#include "sim/scenario.hpp"

namespace carmd {
namespace {

constexpr double kPi = std::numbers::pi;

Eigen::Matrix4d rigid(const Eigen::Matrix3d& r, const Eigen::Vector3d& t) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.topLeftCorner<3, 3>() = r;
  m.topRightCorner<3, 1>() = t;
  return m;
}

Eigen::Vector3d apply(const Eigen::Matrix4d& m, const Eigen::Vector3d& x) { return (m * x.homogeneous()).head<3>(); }

// A ball of radius_mm (antialiased edge) at model point `center` in a 1 mm volume
// with the given origin and direction.
Volume ballVolume(const Eigen::Vector3d& center, double radius_mm, const Eigen::Vector3d& origin,
                  const Eigen::Matrix3d& direction) {
  Volume v;
  v.dims = Eigen::Vector3i(80, 72, 64);
  v.spacing = Eigen::Vector3d(1.0, 1.0, 1.0);
  v.origin = origin;
  v.direction = direction;
  v.data.assign(static_cast<size_t>(v.dims.prod()), 0.0f);
  for (int k = 0; k < v.dims.z(); ++k)
    for (int j = 0; j < v.dims.y(); ++j)
      for (int i = 0; i < v.dims.x(); ++i) {
        const double d = (v.voxelToPatient(Eigen::Vector3d(i, j, k)) - center).norm();
        v.data[v.index(i, j, k)] = static_cast<float>(std::clamp(radius_mm + 0.5 - d, 0.0, 1.0));
      }
  return v;
}

// DRR-weighted centroid around the projected ball centre, in detector pixels.
Eigen::Vector2d drrCentroid(const Volume& vol, const CarmView& view, const Eigen::Matrix4d& pose,
                            const Eigen::Vector2d& around, int half) {
  const double c0 = std::round(around.x()) - half, r0 = std::round(around.y()) - half;
  const ItkDrr drr = itkRenderDrr(vol, view, pose, c0, r0, 2 * half + 1, 2 * half + 1, 1);
  double sum = 0, sc = 0, sr = 0;
  for (int j = 0; j < drr.rows; ++j)
    for (int i = 0; i < drr.cols; ++i) {
      const double w = drr.at(i, j);
      sum += w;
      sc += w * (c0 + i);
      sr += w * (r0 + j);
    }
  EXPECT_GT(sum, 0.0) << "the DRR window is empty";
  return {sc / sum, sr / sum};
}

TEST(ItkPeerDrr, BallCentroidLandsOnProjection) {
  const CarmView view = makeCarmView(Angulation{30, 15, 1000, 750}, Detector::centered(512, 512, 0.3));
  // Off every axis of the view, so a flipped column or row axis, a wrong pose
  // direction or a dropped volume direction all move the ball by many pixels.
  const Eigen::Vector3d ball(18.0, -12.0, 25.0);
  const double radius = 5.0;

  struct Case {
    std::string name;
    Eigen::Vector3d ball_voxel;  // where the ball sits in the volume: off its centre
    Eigen::Matrix3d direction;
    Eigen::Matrix4d pose;
  };
  Eigen::Matrix3d permuted_reflection;  // i -> y, j -> x, k -> z: a reflection (det = -1)
  permuted_reflection << 0, 1, 0, 1, 0, 0, 0, 0, 1;
  ASSERT_LT(permuted_reflection.determinant(), 0.0);
  const Eigen::Matrix3d tilt = Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  const Case cases[] = {
      {"identity direction and pose", Eigen::Vector3d(30, 44, 25), Eigen::Matrix3d::Identity(),
       Eigen::Matrix4d::Identity()},
      {"rotated volume, moved pose", Eigen::Vector3d(48, 30, 36), tilt,
       rigid(Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitZ()).toRotationMatrix(), Eigen::Vector3d(7, -4, 9))},
      {"reflected volume direction", Eigen::Vector3d(25, 40, 40), permuted_reflection,
       rigid(Eigen::Matrix3d::Identity(), Eigen::Vector3d(-6, 3, -5))},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    const Volume vol = ballVolume(ball, radius, ball - c.direction * c.ball_voxel, c.direction);
    // The ball must really be inside this volume.
    const Eigen::Vector3d ijk = vol.patientToVoxel(ball);
    for (int a = 0; a < 3; ++a) ASSERT_TRUE(ijk[a] > radius + 2 && ijk[a] < vol.dims[a] - radius - 2) << ijk.transpose();
    const Eigen::Vector2d expected = view.project(apply(c.pose, ball));
    const Eigen::Vector2d got = drrCentroid(vol, view, c.pose, expected, 40);
    std::cout << "[ itk ] " << c.name << ": DRR centroid off the projection by " << (got - expected).norm() << " px\n";
    EXPECT_LT((got - expected).norm(), 0.5) << "DRR centroid " << got.transpose() << " vs project "
                                            << expected.transpose();
    // And the projection is where the ball is expected: off-centre, away from the
    // mirrored position, so the test would see a flip.
    const Eigen::Vector2d mirrored(2 * view.detector.cx - expected.x(), expected.y());
    EXPECT_GT((got - mirrored).norm(), 20.0);
  }
}

struct World {
  sim::VesselPhantom phantom;
  VesselModel model;
  Volume volume;
  CarmView view;
  GreyImage clean, noisy;
  std::vector<float> line_integrals;
};

const World& world() {
  static const World w = [] {
    World x;
    x.phantom = sim::generatePhantom(sim::PhantomParams{}, Eigen::Vector3d::Zero());
    x.model = sim::toVesselModel(x.phantom);
    x.volume = sim::voxelize(x.phantom, 0.5, Eigen::Vector3d::Zero(), 256);
    sim::FluoroSimulator fluoro(x.volume, sim::FluoroParams{});
    x.view = makeCarmView(Angulation{30, 15, 1000, 750}, Detector::centered(512, 512, 0.3));
    x.clean = fluoro.exposeNoiseFree(x.view);
    x.noisy = fluoro.expose(x.view, 1);
    x.line_integrals = fluoro.lineIntegrals(x.view);
    return x;
  }();
  return w;
}

// ITK's ray caster and the simulator integrate the same volume along the same rays.
TEST(ItkPeerDrr, MatchesSimulatorLineIntegrals) {
  const World& w = world();
  const int pitch = 8, n = 64;
  const ItkDrr drr = itkRenderDrr(w.volume, w.view, Eigen::Matrix4d::Identity(), 4, 4, n, n, pitch);
  double sa = 0, sb = 0, saa = 0, sbb = 0, sab = 0, sum_itk = 0, sum_sim = 0;
  int count = 0;
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) {
      const double a = drr.at(i, j);
      const double b = w.line_integrals[static_cast<size_t>(4 + j * pitch) * 512 + 4 + i * pitch];
      sa += a, sb += b, saa += a * a, sbb += b * b, sab += a * b, sum_itk += a, sum_sim += b;
      ++count;
    }
  const double cov = sab - sa * sb / count;
  const double corr = cov / std::sqrt((saa - sa * sa / count) * (sbb - sb * sb / count));
  std::cout << "[ itk ] DRR vs simulator: correlation " << corr << ", sum ratio " << sum_itk / sum_sim << "\n";
  EXPECT_GT(sum_sim, 100.0);  // the rays really cross vessels
  EXPECT_GT(corr, 0.98);
  EXPECT_NEAR(sum_itk / sum_sim, 1.0, 0.05);  // both are contrast mm along the ray
}

Eigen::Vector3d centroid(const VesselModel& m) {
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& p : m.points) c += p;
  return c / static_cast<double>(m.points.size());
}

// Mean 3D target registration error over the centreline points (truth: identity).
double mtreMm(const VesselModel& m, const Eigen::Matrix4d& pose) {
  double sum = 0;
  for (const Eigen::Vector3d& p : m.points) sum += (apply(pose, p) - p).norm();
  return sum / static_cast<double>(m.points.size());
}

// Mean reprojection distance of the centreline points, detector pixels.
double meanProjectionPx(const World& w, const Eigen::Matrix4d& pose) {
  double sum = 0;
  for (const Eigen::Vector3d& p : w.model.points) sum += (w.view.project(apply(pose, p)) - w.view.project(p)).norm();
  return sum / static_cast<double>(w.model.points.size());
}

// 3 degrees about a fixed oblique axis through the tree, then 4 mm across the beam.
Eigen::Matrix4d perturbation(const World& w) {
  const Eigen::Matrix3d r = Eigen::AngleAxisd(3.0 * kPi / 180.0, Eigen::Vector3d(1, 2, -1).normalized()).toRotationMatrix();
  const Eigen::Vector3d c = centroid(w.model);
  return rigid(r, c - r * c + 4.0 * (0.8 * w.view.u - 0.6 * w.view.v));
}

void expectRecovers(const GreyImage& frame, const char* label) {
  const World& w = world();
  const Eigen::Matrix4d initial = perturbation(w);
  const double tre0 = mtreMm(w.model, initial), px0 = meanProjectionPx(w, initial);
  ASSERT_GT(tre0, 3.0);  // the start really is wrong
  const ItkPeerResult r = itkIntensityRegister(w.volume, w.view, frame, initial);
  const double tre = mtreMm(w.model, r.pose), px = meanProjectionPx(w, r.pose);
  std::cout << "[ itk ] " << label << ": mTRE " << tre0 << " -> " << tre << " mm, projection " << px0 << " -> " << px
            << " px, " << r.seconds << " s, " << r.iterations << " iterations, " << r.metric_evaluations
            << " evaluations, NC " << r.metric << ", " << r.rays_finest << " rays; " << r.reason << "\n";
  EXPECT_TRUE(r.converged) << r.reason;
  EXPECT_LT(r.metric, -0.5);
  EXPECT_LT(tre, 0.35 * tre0);
  EXPECT_LT(px, 0.25 * px0);
  // Depth is frozen by default (a single view cannot observe it): the tree's centroid
  // keeps its distance from the source.
  const Eigen::Vector3d c = centroid(w.model);
  EXPECT_NEAR(w.view.depth(apply(r.pose, c)), w.view.depth(apply(initial, c)), 0.5);
}

TEST(ItkPeerRegister, RecoversSmallPerturbationOnCleanFrame) { expectRecovers(world().clean, "clean"); }

TEST(ItkPeerRegister, RecoversSmallPerturbationOnNoisyFrame) { expectRecovers(world().noisy, "noisy"); }

TEST(ItkPeerRegister, EmptyVolumeKeepsThePoseAndSaysWhy) {
  const World& w = world();
  Volume empty = w.volume;
  std::fill(empty.data.begin(), empty.data.end(), 0.0f);
  const Eigen::Matrix4d initial = perturbation(w);
  const ItkPeerResult r = itkIntensityRegister(empty, w.view, w.clean, initial);
  EXPECT_FALSE(r.converged);
  EXPECT_EQ(r.pose, initial);
  EXPECT_NE(r.reason.find("no positive content"), std::string::npos) << r.reason;
}

}  // namespace
}  // namespace carmd
