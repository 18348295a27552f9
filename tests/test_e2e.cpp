// End to end: `carmd run --sim` in step mode, checked against the simulator's
// ground truth and the geometry and mirror properties frame by frame.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <opencv2/imgcodecs.hpp>

#include "cli_support.hpp"
#include "core/geometry.hpp"
#include "core/mirror.hpp"
#include "sim/fluoro.hpp"
#include "sim/phantom.hpp"

using namespace carmd;
using namespace carmd::test;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// Where the simulator draws the aneurysm: centroid of its line integrals, traced
// by the simulator's own rays (source to detector pixel), not through P.
Eigen::Vector2d drawnCentroid(const CarmView& view, const Eigen::Vector3d& center, double radius) {
  sim::VesselPhantom only;
  only.aneurysms.push_back({center, radius, -1});
  const Volume vol = sim::voxelize(only, 0.25, center, 64);
  sim::FluoroSimulator fluoro(vol, {});
  const std::vector<float>& L = fluoro.lineIntegrals(view);
  double sum = 0, sx = 0, sy = 0;
  for (int r = 0; r < view.detector.height; ++r)
    for (int c = 0; c < view.detector.width; ++c) {
      const double w = L[static_cast<size_t>(r) * view.detector.width + c];
      sum += w;
      sx += w * c;
      sy += w * r;
    }
  return {sx / sum, sy / sum};
}

class SimulatedRun : public ::testing::Test {
 protected:
  // The run every test reads. A failure here must fail each test: an assertion in
  // SetUpTestSuite makes googletest report the suite's tests as skipped, which ctest
  // counts as not failed.
  static void SetUpTestSuite() {
    dir_ = new fs::path(freshDir("e2e"));
    const auto r = runCarmd("run --sim --pacing step --frames 120 --record " + dir_->string());
    if (r.exit_code != 0) {
      setup_error_ = "the run exited with " + std::to_string(r.exit_code) + ":\n" + r.output;
      return;
    }
    const auto t = runCarmd("sim export --dir " + (*dir_ / "truth").string());
    if (t.exit_code != 0) setup_error_ = "sim export exited with " + std::to_string(t.exit_code) + ":\n" + t.output;
  }
  static void TearDownTestSuite() {
    fs::remove_all(*dir_);
    delete dir_;
  }
  void SetUp() override { ASSERT_TRUE(setup_error_.empty()) << setup_error_; }
  static fs::path* dir_;
  static inline std::string setup_error_;
};
fs::path* SimulatedRun::dir_ = nullptr;

}  // namespace

TEST_F(SimulatedRun, SummaryCountsEveryFrame) {
  const json s = readJson(*dir_ / "summary.json");
  EXPECT_EQ(s["frames_out"].get<int>(), 120);
  EXPECT_GE(s["frames_in"].get<int>(), 120);
  EXPECT_EQ(s["dropped"].get<int>(), 0);  // step mode: the consumer sets the pace
  EXPECT_EQ(s["overlay_states"]["live"].get<int>(), 120);
  const json& lat = s["latency_ms"];
  EXPECT_LE(lat["p50"].get<double>(), lat["p95"].get<double>());
  EXPECT_LE(lat["p95"].get<double>(), lat["p99"].get<double>());
  EXPECT_GT(lat["p50"].get<double>(), 0.0);
}

TEST_F(SimulatedRun, FramesAreStampedLikeADriver) {
  const auto recs = readJsonl(*dir_ / "frames.jsonl");
  ASSERT_EQ(recs.size(), 120u);
  const std::int64_t period = 66'666'667;  // 15 fps
  for (size_t i = 0; i < recs.size(); ++i) {
    ASSERT_EQ(recs[i]["seq"].get<std::uint64_t>(), i);
    ASSERT_GE(recs[i]["t_output_ns"].get<std::int64_t>(), recs[i]["t_capture_ns"].get<std::int64_t>());
    if (i > 0) {
      const auto dt = recs[i]["t_capture_ns"].get<std::int64_t>() - recs[i - 1]["t_capture_ns"].get<std::int64_t>();
      ASSERT_NEAR(static_cast<double>(dt), static_cast<double>(period), 1.0);
    }
    // The angulation used is the one valid at capture: not newer, and fresh.
    const auto age = recs[i]["t_capture_ns"].get<std::int64_t>() - recs[i]["angulation"]["t_ns"].get<std::int64_t>();
    ASSERT_GE(age, 0);
    ASSERT_LT(age, 20'000'001);  // 50 Hz C-arm interface
    ASSERT_TRUE(fs::exists(*dir_ / recs[i]["png"].get<std::string>()));
  }
  const cv::Mat first = cv::imread((*dir_ / "frames/000000.png").string());
  EXPECT_EQ(first.cols, 512);
  EXPECT_EQ(first.rows, 512);
}

TEST_F(SimulatedRun, RecordedGeometryIsConsistentAndHitsTheGroundTruth) {
  const auto recs = readJsonl(*dir_ / "frames.jsonl");
  const json truth = readJson(*dir_ / "truth" / "truth.json");
  ASSERT_FALSE(truth["aneurysms"].empty());
  const Eigen::Vector3d aneurysm = vec3(truth["aneurysms"][0]["center_mm"]);
  const double radius = truth["aneurysms"][0]["radius_mm"];
  for (const auto& rec : recs) {
    const CarmView view = viewOf(rec);
    const Matrix34d P = matrix<3, 4>(rec["P"]);
    ASSERT_LT((P - view.P).norm() / view.P.norm(), 1e-12);
    ASSERT_LT((vec3(rec["source_mm"]) - view.source).norm(), 1e-9);
    // The spot of interest is the model's aneurysm, placed by the registered pose;
    // the simulator's machine pose is the truth, so tracking stays within 0.5 mm.
    ASSERT_LT((vec3(rec["soi_model_mm"]) - aneurysm).norm(), 1e-9);
    const Eigen::Matrix4d pose = matrix<4, 4>(rec["registration"]["pose"]);
    ASSERT_LT((vec3(rec["soi_mm"]) - (pose * aneurysm.homogeneous()).head<3>()).norm(), 1e-9);
    ASSERT_LT((vec3(rec["soi_mm"]) - aneurysm).norm(), 0.5) << rec["registration"];
    // Step mode: every frame shows the EGL layer of its own scene.
    ASSERT_EQ(rec["layer"]["renderer"], "gl") << rec["layer"];
    ASSERT_TRUE(rec["layer"]["current"].get<bool>());
  }
  // Where the recorded P puts the aneurysm vs where the simulator drew it.
  const CarmView view = viewOf(recs.front());
  const Matrix34d P = matrix<3, 4>(recs.front()["P"]);
  const Eigen::Vector3d h = P * aneurysm.homogeneous();
  const Eigen::Vector2d projected = h.head<2>() / h.z();
  const Eigen::Vector2d drawn = drawnCentroid(view, aneurysm, radius);
  EXPECT_LT((projected - drawn).norm(), 0.5) << "P " << projected.transpose() << " drawn " << drawn.transpose();
}

TEST_F(SimulatedRun, MirrorStaysAlignedToTheAneurysmWhileItOrbits) {
  const auto recs = readJsonl(*dir_ / "frames.jsonl");
  Eigen::Vector3d first_center = Eigen::Vector3d::Zero();
  double max_travel = 0;
  for (size_t i = 0; i < recs.size(); ++i) {
    const json& m = recs[i]["mirror"];
    const Eigen::Vector3d c = vec3(m["center_mm"]), n = vec3(m["normal"]), S = vec3(recs[i]["soi_mm"]);
    const Eigen::Matrix4d M = matrix<4, 4>(m["M"]);
    const Matrix34d P = matrix<3, 4>(recs[i]["P"]);
    const Eigen::Vector3d X = vec3(recs[i]["source_mm"]);
    ASSERT_LT((M - reflectionMatrix(c, n)).norm(), 1e-9);
    ASSERT_LT((M * M - Eigen::Matrix4d::Identity()).norm(), 1e-9);
    ASSERT_NEAR(M.determinant(), -1.0, 1e-9);
    ASSERT_TRUE(m["aligned"].get<bool>());
    ASSERT_GT(n.dot(X - c), 0.0) << "mirror must face the source";
    ASSERT_NEAR((c - S).norm(), m["orbit"]["distance_mm"].get<double>(), 1e-6);
    const Eigen::Vector3d hs = P * transformPoint(M, S).homogeneous();
    const Eigen::Vector3d hc = P * c.homogeneous();
    ASSERT_LT((hs.head<2>() / hs.z() - hc.head<2>() / hc.z()).norm(), 1e-3) << "frame " << i;
    if (i == 0) first_center = c;
    max_travel = std::max(max_travel, (c - first_center).norm());
  }
  EXPECT_GT(max_travel, 20.0) << "the scripted input should orbit the mirror";
}

TEST(SimulatedRuns, StepModeIsDeterministic) {
  const fs::path a = freshDir("det-a"), b = freshDir("det-b");
  ASSERT_EQ(runCarmd("run --sim --pacing step --frames 12 --record " + a.string()).exit_code, 0);
  ASSERT_EQ(runCarmd("run --sim --pacing step --frames 12 --record " + b.string()).exit_code, 0);
  const auto ra = readJsonl(a / "frames.jsonl"), rb = readJsonl(b / "frames.jsonl");
  ASSERT_EQ(ra.size(), rb.size());
  for (size_t i = 0; i < ra.size(); ++i) {
    for (const char* key : {"P", "mirror", "angulation", "overlay_state", "seq"}) {
      json x = ra[i][key], y = rb[i][key];
      if (x.is_object()) {
        x.erase("t_ns");
        y.erase("t_ns");
      }
      ASSERT_EQ(x, y) << key << " frame " << i;
    }
    const cv::Mat ia = cv::imread((a / ra[i]["png"].get<std::string>()).string());
    const cv::Mat ib = cv::imread((b / rb[i]["png"].get<std::string>()).string());
    ASSERT_EQ(cv::norm(ia, ib, cv::NORM_INF), 0.0) << "frame " << i;
  }
  fs::remove_all(a);
  fs::remove_all(b);
}

namespace {
// Pixels in strong colour below the banner: the depth-coded overlay, the blue
// mirror frame, the red pointers. A stale frame must have none of them.
int colouredPixels(const cv::Mat& bgr) {
  int n = 0;
  for (int r = 40; r < bgr.rows; ++r)
    for (int c = 0; c < bgr.cols; ++c) {
      const cv::Vec3b p = bgr.at<cv::Vec3b>(r, c);
      const int hi = std::max({p[0], p[1], p[2]}), lo = std::min({p[0], p[1], p[2]});
      n += hi - lo > 90;
    }
  return n;
}
}  // namespace

TEST(SimulatedRuns, StaleAngulationIsNeverShownAsLive) {
  const fs::path dir = freshDir("stale");
  // A 3 Hz C-arm interface against 15 fps: many frames see angulation > 200 ms old.
  ASSERT_EQ(runCarmd("run --sim --pacing step --frames 40 --set carm.update_hz=3 --record " + dir.string()).exit_code, 0);
  int stale = 0, live = 0;
  for (const auto& rec : readJsonl(dir / "frames.jsonl")) {
    const double age_ms =
        static_cast<double>(rec["t_capture_ns"].get<std::int64_t>() - rec["angulation"]["t_ns"].get<std::int64_t>()) / 1e6;
    const std::string state = rec["overlay_state"];
    ASSERT_EQ(state, age_ms > 200.0 ? "stale" : "live") << "age " << age_ms;
    (state == "stale" ? stale : live)++;
    const int coloured = colouredPixels(cv::imread((dir / rec["png"].get<std::string>()).string()));
    if (state == "stale") {
      ASSERT_EQ(coloured, 0) << rec["png"] << ": a stale overlay must not look live";
    } else {
      ASSERT_GT(coloured, 200) << rec["png"];
    }
  }
  EXPECT_GT(stale, 5);
  EXPECT_GT(live, 5);
  fs::remove_all(dir);
}

TEST(SimulatedRuns, RealTimeDropsBalance) {
  // Whatever this machine's load: every frame produced is output, overwritten in
  // the mailbox, or still there at the end; every missing sequence number is a drop.
  const fs::path dir = freshDir("realtime");
  ASSERT_EQ(runCarmd("run --sim --frames 45 --set sim.fps=60.0 --record " + dir.string()).exit_code, 0);
  const json s = readJson(dir / "summary.json");
  const auto recs = readJsonl(dir / "frames.jsonl");
  ASSERT_EQ(recs.size(), 45u);
  std::uint64_t gaps = recs.front()["seq"].get<std::uint64_t>();
  for (size_t i = 1; i < recs.size(); ++i)
    gaps += recs[i]["seq"].get<std::uint64_t>() - recs[i - 1]["seq"].get<std::uint64_t>() - 1;
  EXPECT_EQ(s["dropped"].get<std::uint64_t>(), gaps);
  // Counted independently of the summary: every output frame has its record, and
  // what came in but was neither output nor overwritten is at most the one frame
  // a one-slot mailbox can hold at the end (nothing lost between take and output).
  const auto in = s["frames_in"].get<std::uint64_t>(), out = s["frames_out"].get<std::uint64_t>();
  const auto overwritten = s["dropped_mailbox"].get<std::uint64_t>();
  EXPECT_EQ(out, recs.size());
  ASSERT_GE(in, out + overwritten);
  EXPECT_LE(in - out - overwritten, 1u) << s;
  EXPECT_LE(s["left_in_mailbox"].get<std::uint64_t>(), 1u) << s;
  EXPECT_LE(overwritten, gaps) << "an overwritten frame is a missing sequence number";
  EXPECT_EQ(s["pacing"], "realtime");
  fs::remove_all(dir);
}

TEST(SimulatedRuns, AMovingCarmIsStaleAndTheGeometryFollowsIt) {
  const fs::path dir = freshDir("move");
  ASSERT_EQ(runCarmd("run --sim --pacing step --frames 60 --set carm.move.enabled=true --set carm.move.start_s=1.0 "
                     "--set carm.move.duration_s=1.5 --set carm.move.primary_deg=-10.0 --record " + dir.string())
                .exit_code,
            0);
  const auto recs = readJsonl(dir / "frames.jsonl");
  for (const auto& rec : recs) {
    const bool moving = rec["angulation"]["moving"];
    ASSERT_EQ(rec["overlay_state"].get<std::string>(), moving ? "stale" : "live");
    ASSERT_LT((matrix<3, 4>(rec["P"]) - viewOf(rec).P).norm() / viewOf(rec).P.norm(), 1e-12);
  }
  EXPECT_DOUBLE_EQ(recs.front()["angulation"]["primary_deg"].get<double>(), 30.0);
  EXPECT_DOUBLE_EQ(recs.back()["angulation"]["primary_deg"].get<double>(), -10.0);
  fs::remove_all(dir);
}

// Tracking removes a known error of the stored model pose: the simulator's truth
// is identity, the machine pose is 2 deg / 5 mm off, the shift across the default
// view's beam (depth is held to the machine pose's: one view cannot see it). Step
// mode waits for each frame's own refinement, so every record's pose was computed
// on that frame.
TEST(SimulatedTracking, RemovesAKnownPoseErrorFrameByFrame) {
  const fs::path dir = freshDir("e2e-tracking");
  const auto r = runCarmd("run --sim --pacing step --frames 12 --set overlay.renderer='\"cpu\"' "
                          "--set registration.sim_error_deg=2 --set 'registration.sim_error_mm=[3.46,2.89,2.87]' "
                          "--record " + dir.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto recs = readJsonl(dir / "frames.jsonl");
  ASSERT_EQ(recs.size(), 12u);
  const Eigen::Vector3d soi = vec3(recs.front()["soi_model_mm"]);
  // mTRE over a cloud of targets around the spot of interest (the volume of interest).
  const auto mtre = [&](const Eigen::Matrix4d& pose) {
    double sum = 0;
    int n = 0;
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz, ++n) {
          const Eigen::Vector3d x = soi + 15.0 * Eigen::Vector3d(dx, dy, dz);
          sum += ((pose * x.homogeneous()).head<3>() - x).norm();
        }
    return sum / n;
  };
  double first = -1;
  for (const auto& rec : recs) {
    const json& reg = rec["registration"];
    ASSERT_TRUE(reg["tracking"].get<bool>());
    ASSERT_EQ(reg["status"], "ok") << reg;
    ASSERT_EQ(reg["t_frame_ns"].get<std::int64_t>(), rec["t_capture_ns"].get<std::int64_t>()) << reg;
    const double e = mtre(matrix<4, 4>(reg["pose"]));
    if (first < 0) first = e;
  }
  const double last = mtre(matrix<4, 4>(recs.back()["registration"]["pose"]));
  EXPECT_LT(first, 2.5);  // the first frame already removes most of the error
  EXPECT_LT(last, 1.0) << recs.back()["registration"];
  const json s = readJson(dir / "summary.json");
  EXPECT_EQ(s["registration"]["refined"].get<int>(), 12);
  EXPECT_EQ(s["registration"]["accepted"].get<int>(), 12);
  EXPECT_EQ(s["registration"]["superseded"].get<int>(), 0);  // step mode: one frame at a time
  fs::remove_all(dir);
}

namespace {
Eigen::Vector2d pixelOf(const json& p) { return {p[0].get<double>(), p[1].get<double>()}; }

Eigen::Vector2d projectWith(const Matrix34d& P, const Eigen::Vector3d& x) {
  const Eigen::Vector3d h = P * x.homogeneous();
  return h.head<2>() / h.z();
}

// Even-odd rule over a closed polygon.
bool insidePolygon(const Eigen::Vector2d& p, const json& polygon) {
  bool inside = false;
  const size_t n = polygon.size();
  for (size_t i = 0, j = n - 1; i < n; j = i++) {
    const Eigen::Vector2d a = pixelOf(polygon[i]), b = pixelOf(polygon[j]);
    if ((a.y() > p.y()) != (b.y() > p.y()) && p.x() < (b.x() - a.x()) * (p.y() - a.y()) / (b.y() - a.y()) + a.x())
      inside = !inside;
  }
  return inside;
}

// The red pointer (BGR 40, 40, 255) ends 5 px up-left of its target, along the
// diagonal: some pixel on that stretch must be strongly red.
bool redPointerAt(const cv::Mat& bgr, const Eigen::Vector2d& target) {
  for (int d = 7; d <= 20; ++d) {
    const int c = static_cast<int>(std::lround(target.x())) - d, r = static_cast<int>(std::lround(target.y())) - d;
    if (c < 0 || r < 0 || c >= bgr.cols || r >= bgr.rows) continue;
    const cv::Vec3b p = bgr.at<cv::Vec3b>(r, c);
    if (p[2] > 200 && p[1] < 110 && p[0] < 110) return true;
  }
  return false;
}
}  // namespace

// The mirror's pointer marks the mirrored aneurysm, P·M·soi, inside the mirror,
// whatever the registered pose (the GL layer is drawn in the model's frame, the
// annotations in the patient's: a frame mix-up puts the pointer beside the mirror).
TEST(SimulatedRuns, PointersMarkTheSpotAndItsMirrorImageUnderAnyPose) {
  struct Case {
    const char* sets;
    bool identity;
  };
  const Case cases[] = {
      {"--set registration.sim_error_deg=10.0 --set 'registration.sim_error_mm=[15.0,0.0,0.0]'", false},
      {"--set registration.sim_error_deg=6.0 --set 'registration.sim_error_mm=[-4.0,9.0,3.0]' "
       "--set mirror.shape='\"circle\"' --set carm.primary_deg=-25.0",
       false},
      {"", true},
  };
  for (const Case& c : cases) {
    const fs::path dir = freshDir("pointer");
    const auto r = runCarmd(std::string("run --sim --pacing step --frames 3 --set registration.tracking=false ") +
                            c.sets + " --record " + dir.string());
    ASSERT_EQ(r.exit_code, 0) << r.output;
    const auto recs = readJsonl(dir / "frames.jsonl");
    ASSERT_EQ(recs.size(), 3u);
    for (const auto& rec : recs) {
      ASSERT_EQ(rec["layer"]["renderer"], "gl") << rec["layer"];
      const Eigen::Matrix4d pose = matrix<4, 4>(rec["registration"]["pose"]);
      ASSERT_EQ((pose - Eigen::Matrix4d::Identity()).norm() < 1e-12, c.identity) << c.sets;
      const Matrix34d P = matrix<3, 4>(rec["P"]);
      const Eigen::Matrix4d M = matrix<4, 4>(rec["mirror"]["M"]);
      const Eigen::Vector3d soi = vec3(rec["soi_mm"]);
      const json& a = rec["annotations"];
      ASSERT_FALSE(a["soi_px"].is_null()) << a;
      ASSERT_FALSE(a["mirrored_soi_px"].is_null()) << a;
      EXPECT_LT((pixelOf(a["soi_px"]) - projectWith(P, soi)).norm(), 1e-6);
      const Eigen::Vector2d mirrored = pixelOf(a["mirrored_soi_px"]);
      EXPECT_LT((mirrored - projectWith(P, transformPoint(M, soi))).norm(), 1e-6) << c.sets;
      ASSERT_GE(a["mirror_outline_px"].size(), 4u);
      EXPECT_TRUE(insidePolygon(mirrored, a["mirror_outline_px"]))
          << c.sets << ": the mirrored spot " << mirrored.transpose() << " is outside the mirror";
      // The aligned mirror shows the spot at its centre's pixel (§2.2).
      EXPECT_LT((mirrored - projectWith(P, vec3(rec["mirror"]["center_mm"]))).norm(), 1e-3);
      // And that is where the pointers are drawn in the picture.
      const cv::Mat png = cv::imread((dir / rec["png"].get<std::string>()).string());
      EXPECT_TRUE(redPointerAt(png, mirrored)) << rec["png"];
      EXPECT_TRUE(redPointerAt(png, pixelOf(a["soi_px"]))) << rec["png"];
    }
    fs::remove_all(dir);
  }
}

// Where a pointer is not drawn its annotation is null: a stale frame claims none.
TEST(SimulatedRuns, AStaleFrameAnnotatesNoPointers) {
  const fs::path dir = freshDir("pointer-stale");
  ASSERT_EQ(runCarmd("run --sim --pacing step --frames 12 --set carm.update_hz=3 --record " + dir.string()).exit_code, 0);
  int stale = 0;
  for (const auto& rec : readJsonl(dir / "frames.jsonl")) {
    if (rec["overlay_state"] != "stale") continue;
    ++stale;
    EXPECT_TRUE(rec["annotations"]["soi_px"].is_null()) << rec["annotations"];
    EXPECT_TRUE(rec["annotations"]["mirrored_soi_px"].is_null()) << rec["annotations"];
  }
  EXPECT_GT(stale, 0);
  fs::remove_all(dir);
}

// The live instrument: a simulated catheter steered under diluted contrast to the
// aneurysm. Every tip shown lies on the catheter's true way within 1 mm, is drawn
// where it projects, in the mirror too, and a frame not shown live shows no tip.
TEST(SimulatedRuns, TheCathetersTipIsShownOnItsTrueWayInTheOverlayAndTheMirror) {
  const fs::path dir = freshDir("instrument");
  const std::string world = " --set instrument.enabled=true --set sim.catheter=true --set sim.catheter_speed_mm_s=15"
                            " --set sim.contrast_mu_per_mm=0.09";
  const auto run = runCarmd("--log-level warn run --sim --pacing step --frames 90" + world + " --record " + dir.string());
  ASSERT_EQ(run.exit_code, 0) << run.output;
  ASSERT_EQ(runCarmd("sim export --dir " + (dir / "truth").string()).exit_code, 0);
  std::vector<Eigen::Vector3d> way;
  const json truth = readJson(dir / "truth" / "truth.json");
  for (const json& p : truth["catheter_path_mm"]) way.push_back(vec3(p));
  ASSERT_GE(way.size(), 3u);
  const auto distanceToWay = [&](const Eigen::Vector3d& x) {
    double best = 1e9;
    for (size_t i = 0; i + 1 < way.size(); ++i) {
      const Eigen::Vector3d ab = way[i + 1] - way[i];
      const double w = std::clamp((x - way[i]).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
      best = std::min(best, (way[i] + w * ab - x).norm());
    }
    return best;
  };
  int tracked = 0, live = 0, mirrored = 0;
  for (const json& rec : readJsonl(dir / "frames.jsonl")) {
    const json& in = rec["instrument"];
    ASSERT_TRUE(in.is_object()) << rec;
    live += rec["overlay_state"] == "live";
    if (in["status"] != "tracked") {
      EXPECT_FALSE(in["reason"].get<std::string>().empty()) << in;
      EXPECT_TRUE(rec["annotations"]["instrument_px"].is_null()) << rec["annotations"];
      continue;
    }
    ++tracked;
    ASSERT_EQ(rec["overlay_state"], "live") << "a tip placed on a frame not shown live: " << rec;
    const Eigen::Vector3d tip = vec3(in["tip_mm"]);
    EXPECT_LT(distanceToWay(tip), 1.0) << "frame " << rec["seq"] << " tip " << tip.transpose();
    // Drawn where the tip on the model projects, near where it was found.
    const Matrix34d P = matrix<3, 4>(rec["P"]);
    const Eigen::Vector2d projected = (P * tip.homogeneous()).hnormalized();
    const Eigen::Vector2d drawn(rec["annotations"]["instrument_px"][0], rec["annotations"]["instrument_px"][1]);
    const Eigen::Vector2d found(in["tip_px"][0], in["tip_px"][1]);
    EXPECT_LT((drawn - projected).norm(), 1e-6);
    EXPECT_LT((found - projected).norm(), 4.0) << "frame " << rec["seq"];
    mirrored += rec["annotations"]["mirrored_instrument_px"].is_array();
  }
  EXPECT_GE(tracked, 30) << "of " << live << " live frames";
  EXPECT_GT(mirrored, 0);
  fs::remove_all(dir);
}
