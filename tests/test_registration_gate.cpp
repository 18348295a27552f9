// The registration quality gate on real frames: a pose known to be wrong must be
// refused on every frame of every shared GE run, whichever frame is used, and the
// pose the four views agree on must be accepted wherever the frame can confirm it.
//
// The wrong poses include the two that `carmd register --dicom IM1.dcm|IM2.dcm
// --frame 0` reported as `ok` before the image side of the gate existed (about
// 110 deg from the truth, fitted to the noise ridges of each run's first frame).
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <numbers>
#include <string>
#include <vector>

#include "daemon/commands.hpp"
#include "daemon/register.hpp"
#include "drivers/xa_run.hpp"
#include "registration/refine.hpp"
#include "registration/vtk_centerlines.hpp"

namespace carmd {
namespace {

const std::string kDir = std::string(CARMD_SHARED_DATA) + "/xa-phantom/";
const std::vector<std::string> kRuns = {"IM1", "IM2", "IM5", "IM8"};

bool havePhantom() { return std::filesystem::exists(kDir + "IM8.dcm") && std::filesystem::exists(kDir + "centerlines.vtk"); }

Eigen::Matrix4d rows(std::initializer_list<std::initializer_list<double>> r) {
  Eigen::Matrix4d T;
  int i = 0;
  for (const auto& row : r) {
    int j = 0;
    for (double x : row) T(i, j++) = x;
    ++i;
  }
  return T;
}

// What the old gate called ok on IM1 / IM2 frame 0 (model -> patient at IM1's table).
const Eigen::Matrix4d kReportedOkIm1 = rows({{0.8146396444517615, -0.4836881063998548, 0.32001260196253306, 125.21710275790754},
                                              {0.573373227111774, 0.5887080674686564, -0.5697946592666079, -417.984837797901},
                                              {0.0872088993104369, 0.6476639769391553, 0.7569187412506176, 346.68975046616055},
                                              {0, 0, 0, 1}});
const Eigen::Matrix4d kReportedOkIm2 = rows({{0.4854329289020706, 0.8662900686618837, -0.11788294395435822, -186.9829626639069},
                                              {-0.7823810791819953, 0.3702686767944564, -0.5007803449846041, -215.45434544228314},
                                              {-0.39017267776661907, 0.3353246545106272, 0.8575095670613563, 477.8563990969073},
                                              {0, 0, 0, 1}});

double rotationDeg(const Eigen::Matrix4d& a, const Eigen::Matrix4d& b) {
  const Eigen::Matrix3d R = a.topLeftCorner<3, 3>().transpose() * b.topLeftCorner<3, 3>();
  return Eigen::AngleAxisd(R).angle() * 180.0 / std::numbers::pi;
}

// The truth: the four views registered jointly, as `carmd register` runs it.
struct Truth {
  VesselModel model;
  Eigen::Matrix4d pose;
  drivers::GeTablePosition table;  // the table position the pose refers to (IM1's)
};

const Truth& truth() {
  static const Truth t = [] {
    RegisterOptions ro;
    ro.model_path = kDir + "centerlines.vtk";
    for (const std::string& r : kRuns) ro.dicom_paths.push_back(kDir + r + ".dcm");
    const nlohmann::json report = registerXa(ro);
    EXPECT_EQ(report["status"], "ok") << report["reason"];
    Truth out{loadVesselModel(ro.model_path), Eigen::Matrix4d::Identity(), drivers::readXaRun(ro.dicom_paths[0]).ge_table};
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) out.pose(r, c) = report["pose"][r][c].get<double>();
    return out;
  }();
  return t;
}

// The truth turned by `deg` about an axis through the model's centroid.
Eigen::Matrix4d turned(const Eigen::Matrix4d& pose, const VesselModel& model, const Eigen::Vector3d& axis, double deg) {
  const Eigen::Vector3d c = pose.topLeftCorner<3, 3>() * model.centroid() + pose.topRightCorner<3, 1>();
  Eigen::Matrix4d R = Eigen::Matrix4d::Identity();
  R.topLeftCorner<3, 3>() = Eigen::AngleAxisd(deg * std::numbers::pi / 180.0, axis.normalized()).toRotationMatrix();
  R.topRightCorner<3, 1>() = c - R.topLeftCorner<3, 3>() * c;
  return R * pose;
}

int frameCount(const std::string& run) { return static_cast<int>(drivers::readXaRun(kDir + run + ".dcm").frames.size()); }

TEST(RegistrationGate, WrongPosesAreRefusedOnEveryFrameOfEveryRun) {
  if (!havePhantom()) GTEST_SKIP() << "shared XA phantom not present";
  const Truth& t = truth();
  std::vector<std::pair<std::string, Eigen::Matrix4d>> wrong = {{"reported ok on IM1 frame 0", kReportedOkIm1},
                                                                 {"reported ok on IM2 frame 0", kReportedOkIm2}};
  for (const Eigen::Vector3d& axis : {Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(0, 1, 0), Eigen::Vector3d(0, 0, 1)})
    for (double deg : {20.0, 110.0}) wrong.emplace_back("truth turned " + std::to_string(int(deg)) + " deg", turned(t.pose, t.model, axis, deg));
  for (const auto& [name, pose] : wrong) ASSERT_GT(rotationDeg(pose, t.pose), 19.0) << name;

  int frames = 0, truth_accepted = 0, unconfirmable = 0;
  for (const std::string& run : kRuns) {
    const int n = frameCount(run);
    for (int k = 0; k < n; ++k) {
      const std::vector<XaRegistrationView> xa = loadXaViews({kDir + run + ".dcm"}, k, {}, t.table);
      const std::span<const RegistrationView> view(&xa[0].view, 1);
      ++frames;
      for (const auto& [name, pose] : wrong) {
        const RefineResult r = assessPose(t.model, view, pose);
        EXPECT_EQ(r.record.status, RegistrationStatus::Failed) << run << " frame " << k << ": " << name << " accepted";
      }
      const RefineResult right = assessPose(t.model, view, t.pose);
      if (right.record.status != RegistrationStatus::Failed) {
        ++truth_accepted;
      } else {
        // Only a frame that cannot confirm any pose may refuse the truth, and it must say so.
        EXPECT_NE(right.record.reason.find("cannot confirm"), std::string::npos)
            << run << " frame " << k << ": the truth refused: " << right.record.reason;
        ++unconfirmable;
      }
    }
  }
  std::cout << "[ gate ] " << frames << " frames: truth accepted on " << truth_accepted << ", " << unconfirmable
            << " cannot confirm any pose\n";
  // Measured when written: 50 frames, the truth accepted on 48 (IM1 and IM2 frame 0 are noise).
  EXPECT_GE(truth_accepted, frames - 4);
}

// A refinement started from a wrong pose may only come back accepted where it found
// the truth: on every frame, from the poses above and from small errors.
TEST(RegistrationGate, RefinementFromAWrongStartIsNeverAcceptedAwayFromTheTruth) {
  if (!havePhantom()) GTEST_SKIP() << "shared XA phantom not present";
  const Truth& t = truth();
  std::vector<Eigen::Matrix4d> starts = {kReportedOkIm1, kReportedOkIm2};
  for (const Eigen::Vector3d& axis : {Eigen::Vector3d(1, 1, 0), Eigen::Vector3d(0, 1, 1)})
    for (double deg : {8.0, 25.0, 110.0}) starts.push_back(turned(t.pose, t.model, axis, deg));
  int accepted = 0, attempts = 0;
  for (const std::string& run : kRuns) {
    const int n = frameCount(run);
    for (int k = 0; k < n; k += 3) {
      const std::vector<XaRegistrationView> xa = loadXaViews({kDir + run + ".dcm"}, k, {}, t.table);
      for (const Eigen::Matrix4d& start : starts) {
        const RefineResult r = refineViews(t.model, std::span(&xa[0].view, 1), start);
        ++attempts;
        if (r.record.status == RegistrationStatus::Failed) continue;
        ++accepted;
        EXPECT_LT(rotationDeg(r.record.pose, t.pose), 5.0) << run << " frame " << k << ": accepted a wrong pose";
      }
    }
  }
  std::cout << "[ gate ] " << accepted << " of " << attempts << " refinements accepted\n";
}

// `carmd register` on one run's first frame, the defect's own command: refused, with
// no pose in the report that --pose could pick up.
TEST(RegistrationGate, RegisterOnTheFirstFrameRefusesAndHoldsNoPose) {
  if (!havePhantom()) GTEST_SKIP() << "shared XA phantom not present";
  for (const char* run : {"IM1", "IM2"}) {
    RegisterOptions ro;
    ro.model_path = kDir + "centerlines.vtk";
    ro.dicom_paths = {kDir + run + ".dcm"};
    ro.frame = 0;
    const nlohmann::json report = registerXa(ro);
    EXPECT_EQ(report["status"], "failed") << run;
    EXPECT_TRUE(report["pose"].is_null()) << run;
    EXPECT_TRUE(report["refused_pose"].is_array()) << run;
    const auto tmp = std::filesystem::temp_directory_path() / ("carmd-refused-" + std::string(run) + ".json");
    std::ofstream(tmp) << report.dump();
    EXPECT_THROW(readPoseFile(tmp.string()), UsageError) << run;
    std::filesystem::remove(tmp);
  }
}

// One run alone, no pose given: the single-view search (orientations each at their
// best in-plane shift, depth loosely held at the isocentre's) must find the pose the
// four views agree on, and the gate must accept it. Measured when written: 0.8-0.9
// deg from the four-view pose, 0.28-0.44 mm mean reprojection at the isocentre.
class SingleView : public ::testing::TestWithParam<std::string> {};

TEST_P(SingleView, EachGeRunAloneRegistersToTheFourViewPose) {
  if (!havePhantom()) GTEST_SKIP() << "shared XA phantom not present";
  const Truth& t = truth();
  RegisterOptions ro;
  ro.model_path = kDir + "centerlines.vtk";
  ro.dicom_paths = {kDir + GetParam() + ".dcm"};
  const nlohmann::json report = registerXa(ro);
  ASSERT_EQ(report["status"], "ok") << report["reason"];
  EXPECT_EQ(report["start"], "search");
  Eigen::Matrix4d pose;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) pose(r, c) = report["pose"][r][c].get<double>();
  EXPECT_LT(rotationDeg(pose, t.pose), 3.0);
  const nlohmann::json& fit = report["views"][0]["final"];
  EXPECT_LT(fit["mean_mm_isocentre"].get<double>(), 0.6) << fit;
  // The same pose through the gate on the run's own frames, at the run's table
  // (the report's pose refers to it): accepted wherever the frame can confirm.
  const drivers::GeTablePosition own = drivers::readXaRun(ro.dicom_paths[0]).ge_table;
  int accepted = 0, n = frameCount(GetParam());
  for (int k = 0; k < n; ++k) {
    const std::vector<XaRegistrationView> xa = loadXaViews(ro.dicom_paths, k, {}, own);
    accepted += assessPose(t.model, std::span(&xa[0].view, 1), pose).record.status != RegistrationStatus::Failed;
  }
  EXPECT_GE(accepted, n - 1) << GetParam();
}

INSTANTIATE_TEST_SUITE_P(GePhantom, SingleView, ::testing::ValuesIn(kRuns));

}  // namespace
}  // namespace carmd
