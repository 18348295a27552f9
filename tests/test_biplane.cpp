// Biplane end to end: the simulator's two planes and a recorded pair of GE runs,
// both through `carmd run` / `carmd replay` in step mode. What must hold: each
// plane's frames are drawn with that plane's own geometry and outputs, the two
// planes' frames are paired in time and registered jointly, and the second view
// observes the depth one view cannot (against the simulator's ground truth, and
// against the pose the four GE views agree on).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <map>
#include <numbers>

#include "cli_support.hpp"
#include "core/geometry.hpp"

using namespace carmd;
using namespace carmd::test;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// Mean distance a pose moves a cloud of targets around `centre` from where
// `reference` puts them (mTRE; reference identity: the simulator's truth).
double mtre(const Eigen::Matrix4d& pose, const Eigen::Matrix4d& reference, const Eigen::Vector3d& centre) {
  double sum = 0;
  int n = 0;
  for (int dx = -1; dx <= 1; ++dx)
    for (int dy = -1; dy <= 1; ++dy)
      for (int dz = -1; dz <= 1; ++dz, ++n) {
        const Eigen::Vector4d x = (centre + 15.0 * Eigen::Vector3d(dx, dy, dz)).homogeneous();
        sum += ((pose * x).head<3>() - (reference * x).head<3>()).norm();
      }
  return sum / n;
}

double rotationDeg(const Eigen::Matrix4d& a, const Eigen::Matrix4d& b) {
  const Eigen::Matrix3d d = a.topLeftCorner<3, 3>().transpose() * b.topLeftCorner<3, 3>();
  return std::acos(std::clamp((d.trace() - 1.0) / 2.0, -1.0, 1.0)) * 180.0 / std::numbers::pi;
}

bool inImage(const json& px, const json& detector) {
  return !px.is_null() && px[0].get<double>() >= 0 && px[0].get<double>() < detector["width"].get<double>() &&
         px[1].get<double>() >= 0 && px[1].get<double>() < detector["height"].get<double>();
}

}  // namespace

// The stored pose is off by 3 deg and (2, -3, 6) mm, much of it along plane A's
// beam. Plane A alone holds the depth to the stored pose (it sees depth only as
// magnification), so its error stays; with plane B the first joint frame removes it.
TEST(Biplane, SimulatedPlanesAreRegisteredJointlyAndObserveTheDepth) {
  const fs::path dir = freshDir("biplane-sim");
  const std::string displaced = "--set registration.sim_error_deg=3 --set 'registration.sim_error_mm=[2,-3,6]' ";
  const auto r = runCarmd("run --sim --pacing step --frames 10 --set biplane.enabled=true " + displaced + "--record " +
                          (dir / "biplane").string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto single = runCarmd("run --sim --pacing step --frames 10 --set overlay.renderer='\"cpu\"' " + displaced +
                               "--record " + (dir / "single").string());
  ASSERT_EQ(single.exit_code, 0) << single.output;

  std::map<std::string, std::map<std::uint64_t, json>> by_plane;
  for (const json& rec : readJsonl(dir / "biplane" / "frames.jsonl")) by_plane[rec["plane"]][rec["seq"]] = rec;
  ASSERT_EQ(by_plane["A"].size(), 10u);
  // Plane B pulses between plane A's frames: its frame k goes with A's frame k + 1.
  ASSERT_GE(by_plane["B"].size(), 8u);
  const Eigen::Vector3d soi = vec3(by_plane["A"].begin()->second["soi_model_mm"]);

  for (const auto& [seq, b] : by_plane["B"]) {
    ASSERT_FALSE(b["paired_seq"].is_null()) << b;
    const json& a = by_plane["A"].at(b["paired_seq"].get<std::uint64_t>());
    EXPECT_EQ(a["paired_seq"].get<std::uint64_t>(), seq);
    EXPECT_LE(std::abs(b["t_capture_ns"].get<std::int64_t>() - a["t_capture_ns"].get<std::int64_t>()), 50'000'000);
    EXPECT_NE(b["t_capture_ns"], a["t_capture_ns"]);  // the tubes pulse in turn
    // Each plane drawn with its own geometry: B's angulation is [biplane.carm]'s,
    // its P is the one that angulation gives, its beam about 90 deg from A's.
    EXPECT_DOUBLE_EQ(b["angulation"]["primary_deg"].get<double>(), -60.0);
    const CarmView vb = viewOf(b), va = viewOf(a);
    EXPECT_LT((matrix<3, 4>(b["P"]) - vb.P).norm(), 1e-9 * vb.P.norm());
    EXPECT_NEAR(std::acos(vb.beam.dot(va.beam)) * 180.0 / std::numbers::pi, 90.0, 1.0);
    // One pose for both planes at this instant, refined on both.
    EXPECT_EQ(b["registration"]["pose"], a["registration"]["pose"]);
    EXPECT_EQ(b["registration"]["status"], "ok") << b["registration"];
    EXPECT_EQ(b["registration"]["attempt"]["views"], 2);
    // Each plane's own 3D layer of its own scene, its mirror and pointers in its image.
    EXPECT_EQ(b["layer"]["renderer"], "gl") << b["layer"];
    EXPECT_TRUE(b["layer"]["current"].get<bool>());
    EXPECT_FALSE(b["mirror"].is_null());
    EXPECT_TRUE(inImage(b["annotations"]["soi_px"], b["detector"])) << b["annotations"];
    EXPECT_TRUE(inImage(b["annotations"]["mirrored_soi_px"], b["detector"])) << b["annotations"];
    EXPECT_NE(b["mirror"]["center_mm"], a["mirror"]["center_mm"]);  // placed for each view
  }

  const Eigen::Matrix4d truth = Eigen::Matrix4d::Identity();
  const double biplane_error = mtre(matrix<4, 4>(by_plane["A"].rbegin()->second["registration"]["pose"]), truth, soi);
  const double single_error =
      mtre(matrix<4, 4>(readJsonl(dir / "single" / "frames.jsonl").back()["registration"]["pose"]), truth, soi);
  // Measured: 0.02 mm with both planes, 4.7 mm with plane A alone.
  EXPECT_LT(biplane_error, 0.3);
  EXPECT_GT(single_error, 2.0);

  const json s = readJson(dir / "biplane" / "summary.json");
  EXPECT_EQ(s["biplane"]["paired"].get<std::size_t>(), by_plane["B"].size());
  EXPECT_EQ(s["biplane"]["planes"]["B"]["frames_out"].get<std::size_t>(), by_plane["B"].size());
  EXPECT_EQ(s["biplane"]["planes"]["B"]["dropped"], 0);
  EXPECT_EQ(s["biplane"]["planes"]["B"]["layer"]["failures"], 0);
  EXPECT_EQ(s["registration"]["last_views"], 2);
  fs::remove_all(dir);
}

// Two GE runs of the static phantom as a biplane pair (they were acquired 128 s
// apart: the replay says so and pairs them from their first frames). Without a
// pose the pair is registered jointly first; every frame is then refined on both
// planes, and the pose stays where the four views together put it.
TEST(Biplane, ARecordedPairReplaysWithBothPlanesRegisteredJointly) {
  const std::string d = std::string(CARMD_SHARED_DATA) + "/xa-phantom/";
  const std::string model = d + "centerlines.vtk";
  const auto four = registerFourGeViews(d);
  ASSERT_EQ(four.exit_code, 0) << four.output;
  const Eigen::Matrix4d four_view = matrix<4, 4>(json::parse(four.output)["pose"]);

  const fs::path dir = freshDir("biplane-replay");
  const auto r = runCarmd("replay " + d + "IM1.dcm " + d + "IM5.dcm --model " + model + " --pacing step --record " +
                          dir.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("registered on the run (search, ok)"), std::string::npos) << r.output;
  const json s = readJson(dir / "summary.json");
  EXPECT_EQ(s["files"].size(), 2u);
  EXPECT_EQ(s["image_planes"], json::array({"SINGLE PLANE", "SINGLE PLANE"}));
  EXPECT_NE(s["pairing"].get<std::string>().find("acquired 128.0 s apart"), std::string::npos) << s["pairing"];
  EXPECT_EQ(s["biplane"]["paired"], 14);  // IM1's 14 frames, each with one of IM5's

  std::map<std::string, std::vector<json>> by_plane;
  for (const json& rec : readJsonl(dir / "frames.jsonl")) by_plane[rec["plane"]].push_back(rec);
  ASSERT_EQ(by_plane["A"].size(), 14u);
  ASSERT_EQ(by_plane["B"].size(), 14u);
  int joint_ok = 0;
  for (size_t k = 0; k < 14; ++k) {
    const json& a = by_plane["A"][k];
    const json& b = by_plane["B"][k];
    // Each plane with its own run's geometry: IM5's angulation and spacing for B.
    EXPECT_NEAR(b["angulation"]["primary_deg"].get<double>(), -26.5, 0.05);
    EXPECT_NEAR(b["angulation"]["secondary_deg"].get<double>(), -32.7, 0.05);
    EXPECT_NEAR(a["angulation"]["primary_deg"].get<double>(), 31.3, 0.05);
    EXPECT_DOUBLE_EQ(b["detector"]["pixel_spacing_mm"][0].get<double>(), 0.390625);
    EXPECT_LT((matrix<3, 4>(b["P"]) - viewOf(b).P).norm(), 1e-9 * viewOf(b).P.norm());
    EXPECT_EQ(a["paired_seq"], b["seq"]);
    EXPECT_EQ(a["registration"]["pose"], b["registration"]["pose"]);
    const Eigen::Vector3d centre = vec3(a["soi_model_mm"]);
    const Eigen::Matrix4d pose = matrix<4, 4>(a["registration"]["pose"]);
    // Measured on both planes: 0.42-0.57 deg and 0.29-0.41 mm from the four-view
    // pose; on IM5's frame alone (the first instant) 1.3 mm: one view, depth held.
    const bool joint = a["registration"]["attempt"]["views"] == 2;
    EXPECT_LT(rotationDeg(pose, four_view), 1.0) << k;
    EXPECT_LT(mtre(pose, four_view, centre), joint ? 1.0 : 2.0) << k;
    if (a["registration"]["status"] == "ok" && joint) ++joint_ok;
  }
  // IM1's first frame is mostly noise and cannot confirm a pose: that instant is
  // registered on IM5's frame alone; every other instant on both.
  EXPECT_EQ(by_plane["A"][0]["registration"]["status"], "ok") << by_plane["A"][0]["registration"];
  EXPECT_EQ(by_plane["A"][0]["registration"]["attempt"]["views"], 1);
  EXPECT_EQ(joint_ok, 13);
  fs::remove_all(dir);
}

TEST(Biplane, ReplayRefusesMoreThanTwoRuns) {
  const std::string d = std::string(CARMD_SHARED_DATA) + "/xa-phantom/";
  const auto r = runCarmd("replay " + d + "IM1.dcm " + d + "IM2.dcm " + d + "IM5.dcm --model " + d +
                          "centerlines.vtk --pacing step");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("files"), std::string::npos) << r.output;
}

// Real time, whatever the machine's load: each plane's frames are output, overwritten
// in its mailbox, or still there at the end; every record of a plane is counted by
// that plane; a pairing names a frame of the other plane that was output.
TEST(Biplane, RealTimeEachPlaneBalancesItsFrames) {
  const fs::path dir = freshDir("biplane-realtime");
  const auto r = runCarmd("run --sim --frames 30 --set biplane.enabled=true --set overlay.renderer='\"cpu\"' --record " +
                          dir.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const json s = readJson(dir / "summary.json");
  std::map<std::string, std::map<std::uint64_t, json>> by_plane;
  for (const json& rec : readJsonl(dir / "frames.jsonl")) by_plane[rec["plane"]][rec["seq"]] = rec;
  ASSERT_EQ(by_plane["A"].size(), 30u);
  std::size_t paired = 0;
  for (const std::string plane : {"A", "B"}) {
    const json& p = s["biplane"]["planes"][plane];
    const auto in = p["frames_in"].get<std::uint64_t>(), out = p["frames_out"].get<std::uint64_t>();
    const auto overwritten = p["dropped_mailbox"].get<std::uint64_t>();
    EXPECT_EQ(out, by_plane[plane].size()) << plane;
    ASSERT_GE(in, out + overwritten) << plane;
    EXPECT_LE(in - out - overwritten, 1u) << plane << p;
    const std::string other = plane == "A" ? "B" : "A";
    for (const auto& [seq, rec] : by_plane[plane]) {
      if (rec["paired_seq"].is_null()) continue;
      ++paired;
      ASSERT_TRUE(by_plane[other].count(rec["paired_seq"].get<std::uint64_t>())) << rec["paired_seq"];
      EXPECT_EQ(by_plane[other][rec["paired_seq"].get<std::uint64_t>()]["paired_seq"], seq);
    }
  }
  EXPECT_EQ(paired, 2 * s["biplane"]["paired"].get<std::size_t>());
  EXPECT_EQ(s["pacing"], "realtime");
  fs::remove_all(dir);
}
