// C-arm geometry: DICOM angle conventions, P = K[R|t], its decomposition, OpenCV
// agreement and magnification, over fixed cases and random configurations.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <random>

#include "core/geometry.hpp"

using namespace carmd;

namespace {

Angulation angles(double primary, double secondary, double sid = 1000, double sod = 750) {
  Angulation a;
  a.primary_deg = primary;
  a.secondary_deg = secondary;
  a.sid_mm = sid;
  a.sod_mm = sod;
  return a;
}

struct RandomCase {
  Angulation angulation;
  Detector detector;
};

RandomCase randomCase(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> prim(-180, 180), sec(-89, 89), sod(500, 900), gap(150, 500),
      table(-200, 200), spacing(0.1, 0.8), pp(-40, 40);
  std::uniform_int_distribution<int> size(128, 1536);
  RandomCase c;
  c.angulation = angles(prim(rng), sec(rng));
  c.angulation.sod_mm = sod(rng);
  c.angulation.sid_mm = c.angulation.sod_mm + gap(rng);
  c.angulation.table_mm = {table(rng), table(rng), table(rng)};
  const int w = size(rng), h = size(rng);
  c.detector = {w, h, spacing(rng), spacing(rng), (w - 1) / 2.0 + pp(rng), (h - 1) / 2.0 + pp(rng)};
  return c;
}

}  // namespace

TEST(Geometry, ApSourceIsPosteriorAndImageShowsPatientLeftOnTheRight) {
  const CarmView v = makeCarmView(angles(0, 0), Detector::centered(512, 512, 0.3));
  EXPECT_GT(v.source.y(), 0.0);
  EXPECT_NEAR(v.source.x(), 0.0, 1e-9);
  EXPECT_NEAR(v.source.y(), 750.0, 1e-9);
  // Patient's left (+x) appears to the right of the centre, the head (+z) above.
  const Eigen::Vector2d left = v.project({10, 0, 0});
  const Eigen::Vector2d head = v.project({0, 0, 10});
  EXPECT_GT(left.x(), v.detector.cx);
  EXPECT_NEAR(left.y(), v.detector.cy, 1e-9);
  EXPECT_LT(head.y(), v.detector.cy);
}

TEST(Geometry, Lao90PutsTheSourceOnThePatientsRight) {
  const CarmView v = makeCarmView(angles(90, 0), Detector::centered(512, 512, 0.3));
  EXPECT_NEAR(v.source.x(), -750.0, 1e-9);  // patient's right is -x in LPS
  EXPECT_NEAR(v.source.y(), 0.0, 1e-9);
  const CarmView rao = makeCarmView(angles(-90, 0), Detector::centered(512, 512, 0.3));
  EXPECT_NEAR(rao.source.x(), 750.0, 1e-9);
}

TEST(Geometry, CranialTiltsTheDetectorTowardsTheHead) {
  const CarmView v = makeCarmView(angles(0, 30), Detector::centered(512, 512, 0.3));
  EXPECT_GT(v.detector_center.z(), 0.0);
  EXPECT_LT(v.source.z(), 0.0);
  EXPECT_NEAR(v.beam.z(), std::sin(30 * M_PI / 180), 1e-12);
  const CarmView caud = makeCarmView(angles(0, -30), Detector::centered(512, 512, 0.3));
  EXPECT_LT(caud.detector_center.z(), 0.0);
}

TEST(Geometry, CombinedAnglesApplyPrimaryAboutTheBodyAxisThenSecondaryTilt) {
  // Worked by hand from DICOM's "longitude / latitude" description of the angles:
  // the detector direction is (sin a cos b, -cos a cos b, sin b).
  const Detector d = Detector::centered(512, 512, 0.3);
  const CarmView lao_cran = makeCarmView(angles(90, 30), d);
  EXPECT_LT((lao_cran.beam - Eigen::Vector3d(std::cos(M_PI / 6), 0, 0.5)).norm(), 1e-12);
  EXPECT_LT((lao_cran.u - Eigen::Vector3d(0, 1, 0)).norm(), 1e-12);  // columns run posterior
  const CarmView rao_caud = makeCarmView(angles(-30, -20), d);
  const double a = -M_PI / 6, b = -M_PI / 9;
  EXPECT_LT((rao_caud.beam - Eigen::Vector3d(std::sin(a) * std::cos(b), -std::cos(a) * std::cos(b), std::sin(b))).norm(),
            1e-12);
  // The other order, Rx(-b) * Rz(a), would give LAO 90 / CRAN 30 the beam (1, 0, 0):
  // the tilt lost. And a point's pixel by hand at LAO 45 / CRAN 45: 10 mm headwards.
  const CarmView v = makeCarmView(angles(45, 45), d);
  const Eigen::Vector3d x(0, 0, 10);
  const Eigen::Vector3d beam(0.5, -0.5, std::sqrt(0.5));
  const Eigen::Vector3d u(std::sqrt(0.5), std::sqrt(0.5), 0);
  const Eigen::Vector3d vv = beam.cross(u).normalized() * -1.0;  // u x v = -beam
  const Eigen::Vector3d src = -750.0 * beam;
  const double z = beam.dot(x - src);
  EXPECT_NEAR(v.project(x).x(), d.cx + 1000.0 / 0.3 * u.dot(x - src) / z, 1e-9);
  EXPECT_NEAR(v.project(x).y(), d.cy + 1000.0 / 0.3 * vv.dot(x - src) / z, 1e-9);
  EXPECT_LT(v.project(x).y(), d.cy);  // the head is still up the image
}

TEST(Geometry, RandomViewsProjectTheIsocentreToThePrincipalPoint) {
  std::mt19937_64 rng(1);
  for (int i = 0; i < 500; ++i) {
    const RandomCase c = randomCase(rng);
    const CarmView v = makeCarmView(c.angulation, c.detector);
    const Eigen::Vector2d p = v.project(v.isocenter);
    ASSERT_NEAR(p.x(), c.detector.cx, 1e-6);
    ASSERT_NEAR(p.y(), c.detector.cy, 1e-6);
    // The detector frame is orthonormal, and u x v = -beam (the inverse-perspective flip).
    ASSERT_NEAR(v.u.dot(v.v), 0.0, 1e-12);
    ASSERT_NEAR(v.u.dot(v.beam), 0.0, 1e-12);
    ASSERT_LT((v.u.cross(v.v) + v.beam).norm(), 1e-12);
    ASSERT_NEAR(v.R.determinant(), 1.0, 1e-12);
    ASSERT_NEAR((v.source - v.isocenter).norm(), c.angulation.sod_mm, 1e-9);
    ASSERT_NEAR((v.detector_center - v.source).norm(), c.angulation.sid_mm, 1e-9);
  }
}

TEST(Geometry, ProjectionMatchesTheRayToTheDetectorPlane) {
  // P against the physical construction: a point's pixel is where the ray from the
  // source through it meets the detector.
  std::mt19937_64 rng(2);
  std::uniform_real_distribution<double> off(-80, 80);
  for (int i = 0; i < 300; ++i) {
    const RandomCase c = randomCase(rng);
    const CarmView v = makeCarmView(c.angulation, c.detector);
    const Eigen::Vector3d x = v.isocenter + Eigen::Vector3d(off(rng), off(rng), off(rng));
    const Eigen::Vector2d px = v.project(x);
    const Eigen::Vector3d on_detector = v.detectorPoint(px.x(), px.y());
    const Eigen::Vector3d ray = (x - v.source).normalized();
    const Eigen::Vector3d hit = v.source + ray * (v.angulation.sid_mm / ray.dot(v.beam));
    ASSERT_LT((on_detector - hit).norm(), 1e-7);
  }
}

TEST(Geometry, MagnificationAtTheIsocentreIsSidOverSod) {
  std::mt19937_64 rng(3);
  for (int i = 0; i < 200; ++i) {
    const RandomCase c = randomCase(rng);
    const CarmView v = makeCarmView(c.angulation, c.detector);
    // A 10 mm step along u at the isocentre spans 10 * SID/SOD mm on the detector.
    const Eigen::Vector2d a = v.project(v.isocenter);
    const Eigen::Vector2d b = v.project(v.isocenter + 10.0 * v.u);
    const double mm_on_detector = (b - a).norm() * c.detector.spacing_col_mm;
    ASSERT_NEAR(mm_on_detector / 10.0, v.magnification(), 1e-9);
    ASSERT_NEAR(v.magnification(), c.angulation.sid_mm / c.angulation.sod_mm, 1e-12);
  }
}

TEST(Geometry, ProjectionDecomposesBackIntoTheInputs) {
  std::mt19937_64 rng(4);
  std::uniform_real_distribution<double> scale(-5, 5);
  for (int i = 0; i < 500; ++i) {
    const RandomCase c = randomCase(rng);
    const CarmView v = makeCarmView(c.angulation, c.detector);
    double s = scale(rng);
    if (std::abs(s) < 0.1) s = 0.5;
    const ProjectionDecomposition d = decomposeProjection(s * v.P);  // any scale, either sign
    ASSERT_LT((d.K - v.K).norm() / v.K.norm(), 1e-9);
    ASSERT_LT((d.R - v.R).norm(), 1e-9);
    ASSERT_LT((d.source - v.source).norm(), 1e-6);
    ASSERT_NEAR(-d.K(0, 0) * c.detector.spacing_col_mm, c.angulation.sid_mm, 1e-6);
    ASSERT_NEAR(d.K(1, 1) * c.detector.spacing_row_mm, c.angulation.sid_mm, 1e-6);
    ASSERT_NEAR(d.K(0, 2), c.detector.cx, 1e-6);
    ASSERT_NEAR(d.K(1, 2), c.detector.cy, 1e-6);
    ASSERT_NEAR(d.secondary_deg, c.angulation.secondary_deg, 1e-6);
    ASSERT_NEAR(std::remainder(d.primary_deg - c.angulation.primary_deg, 360.0), 0.0, 1e-6);
    ASSERT_NEAR((d.source - (-c.angulation.table_mm)).norm(), c.angulation.sod_mm, 1e-6);
  }
}

TEST(Geometry, ProjectionAgreesWithOpenCvProjectPoints) {
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> off(-100, 100);
  for (int i = 0; i < 100; ++i) {
    const RandomCase c = randomCase(rng);
    const CarmView v = makeCarmView(c.angulation, c.detector);
    cv::Mat K(3, 3, CV_64F), R(3, 3, CV_64F), rvec, tvec(3, 1, CV_64F);
    for (int r = 0; r < 3; ++r) {
      tvec.at<double>(r) = v.t(r);
      for (int k = 0; k < 3; ++k) {
        K.at<double>(r, k) = v.K(r, k);
        R.at<double>(r, k) = v.R(r, k);
      }
    }
    cv::Rodrigues(R, rvec);
    std::vector<cv::Point3d> pts;
    for (int k = 0; k < 20; ++k)
      pts.emplace_back(v.isocenter.x() + off(rng), v.isocenter.y() + off(rng), v.isocenter.z() + off(rng));
    std::vector<cv::Point2d> cv_px;
    cv::projectPoints(pts, rvec, tvec, K, cv::noArray(), cv_px);
    for (size_t k = 0; k < pts.size(); ++k) {
      const Eigen::Vector2d px = v.project({pts[k].x, pts[k].y, pts[k].z});
      ASSERT_NEAR(px.x(), cv_px[k].x, 1e-6);
      ASSERT_NEAR(px.y(), cv_px[k].y, 1e-6);
    }
  }
}

TEST(Geometry, GlClipMatrixLandsOnTheSamePixelCentres) {
  std::mt19937_64 rng(6);
  std::uniform_real_distribution<double> off(-60, 60);
  for (int i = 0; i < 200; ++i) {
    const RandomCase c = randomCase(rng);
    const CarmView v = makeCarmView(c.angulation, c.detector);
    const double near = c.angulation.sod_mm - 150, far = c.angulation.sod_mm + 150;
    const Eigen::Matrix4d clip = v.glClipFromPatient(near, far);
    const Eigen::Vector3d x = v.isocenter + Eigen::Vector3d(off(rng), off(rng), off(rng));
    const Eigen::Vector4d h = clip * x.homogeneous();
    const Eigen::Vector3d ndc = h.head<3>() / h.w();
    const double fb_x = (ndc.x() + 1) / 2 * c.detector.width;   // framebuffer pixels, origin bottom-left
    const double fb_y = (ndc.y() + 1) / 2 * c.detector.height;
    const Eigen::Vector2d px = v.project(x);
    ASSERT_NEAR(fb_x, px.x() + 0.5, 1e-6);
    ASSERT_NEAR(fb_y, c.detector.height - px.y() - 0.5, 1e-6);
    ASSERT_GT(ndc.z(), -1.0);
    ASSERT_LT(ndc.z(), 1.0);
    // Depth is monotone in distance from the source.
    const Eigen::Vector4d h2 = clip * (x + 5.0 * v.beam).homogeneous();
    ASSERT_GT(h2.z() / h2.w(), ndc.z());
  }
}

TEST(Geometry, DecompositionKeepsThePrimaryAngleAtVerticalSecondary) {
  const Detector d = Detector::centered(512, 512, 0.3);
  for (double primary : {-135.0, -40.0, 0.0, 40.0, 170.0})
    for (double secondary : {-90.0, 90.0}) {
      const ProjectionDecomposition dec = decomposeProjection(makeCarmView(angles(primary, secondary), d).P);
      EXPECT_NEAR(dec.primary_deg, primary, 1e-6) << secondary;
      EXPECT_NEAR(dec.secondary_deg, secondary, 1e-6);
    }
}

TEST(Geometry, FramebufferIsAMirrorImageOfTheSourcesView) {
  // A triangle wound counter-clockwise as seen from the source must come out
  // clockwise in the framebuffer (x right, y up): the renderer flips glFrontFace.
  std::mt19937_64 rng(7);
  for (int i = 0; i < 200; ++i) {
    const RandomCase c = randomCase(rng);
    const CarmView v = makeCarmView(c.angulation, c.detector);
    const Eigen::Matrix4d clip = v.glClipFromPatient(c.angulation.sod_mm - 100, c.angulation.sod_mm + 100);
    const Eigen::Vector3d towards_source = -v.beam;
    const Eigen::Vector3d e1 = v.beam.unitOrthogonal(), e2 = towards_source.cross(e1);
    // (b - a) x (c - a) points at the source: counter-clockwise seen from there.
    const Eigen::Vector3d a = v.isocenter, b = a + 20 * e1, cc = a + 20 * e2;
    ASSERT_GT(((b - a).cross(cc - a)).dot(towards_source), 0);
    auto fb = [&](const Eigen::Vector3d& x) {
      const Eigen::Vector4d h = clip * x.homogeneous();
      return Eigen::Vector2d(h.x() / h.w(), h.y() / h.w());
    };
    const Eigen::Vector2d pa = fb(a), pb = fb(b), pc = fb(cc);
    const double signed_area = (pb - pa).x() * (pc - pa).y() - (pb - pa).y() * (pc - pa).x();
    ASSERT_LT(signed_area, 0) << "expected clockwise in the framebuffer";
  }
}

TEST(Geometry, ImpossibleGeometryIsRefusedByName) {
  const Detector d = Detector::centered(512, 512, 0.3);
  auto message = [&](Angulation a, Detector det) {
    try {
      makeCarmView(a, det);
    } catch (const GeometryError& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_NE(message(angles(0, 0, 700, 750), d).find("sid_mm"), std::string::npos);
  EXPECT_NE(message(angles(0, 0, 750, 750), d).find("sid_mm"), std::string::npos);
  EXPECT_NE(message(angles(NAN, 0), d).find("primary_deg"), std::string::npos);
  EXPECT_NE(message(angles(0, NAN), d).find("secondary_deg"), std::string::npos);
  EXPECT_NE(message(angles(0, 95), d).find("secondary_deg"), std::string::npos);
  EXPECT_NE(message(angles(0, 0, 1000, 0), d).find("sod_mm"), std::string::npos);
  Detector zero = d;
  zero.spacing_col_mm = 0;
  EXPECT_NE(message(angles(0, 0), zero).find("pixel_spacing_mm"), std::string::npos);
  Detector empty = d;
  empty.width = 0;
  EXPECT_NE(message(angles(0, 0), empty).find("width"), std::string::npos);
  EXPECT_EQ(message(angles(0, 0), d), "accepted");
}

namespace carmd {
namespace {

// A registered model is drawn through the view expressed in the model's frame: the
// same pixels and depths as posing the points, over random views and rigid poses.
TEST(Geometry, ViewInModelFrameProjectsLikePosingThePoints) {
  std::mt19937_64 rng(4242);
  std::uniform_real_distribution<double> unit(-1, 1), angle(-3.1, 3.1), shift(-80, 80);
  for (int trial = 0; trial < 200; ++trial) {
    const RandomCase c = randomCase(rng);
    const CarmView view = makeCarmView(c.angulation, c.detector);
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    T.topLeftCorner<3, 3>() =
        Eigen::AngleAxisd(angle(rng), Eigen::Vector3d(unit(rng), unit(rng), unit(rng)).normalized()).toRotationMatrix();
    T.topRightCorner<3, 1>() = Eigen::Vector3d(shift(rng), shift(rng), shift(rng));
    const CarmView in_model = viewInModelFrame(view, T);
    EXPECT_NEAR(in_model.R.determinant(), 1.0, 1e-9);
    for (int k = 0; k < 10; ++k) {
      // A model point that lands between source and detector once posed.
      const Eigen::Vector3d posed = view.isocenter + 60.0 * Eigen::Vector3d(unit(rng), unit(rng), unit(rng));
      const Eigen::Vector3d x = T.topLeftCorner<3, 3>().transpose() * (posed - T.topRightCorner<3, 1>());
      EXPECT_LT((in_model.project(x) - view.project(posed)).norm(), 1e-6);
      EXPECT_NEAR(in_model.depth(x), view.depth(posed), 1e-6);
    }
    const Eigen::Vector3d detector_posed =
        T.topLeftCorner<3, 3>() * in_model.detectorPoint(10, 20) + T.topRightCorner<3, 1>();
    EXPECT_LT((detector_posed - view.detectorPoint(10, 20)).norm(), 1e-6);
  }
}

}  // namespace
}  // namespace carmd
