// The command line as a user meets it: help, exit codes, and bad input named by
// file, line and key, with nothing half-written.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <thread>

#include "cli_support.hpp"

using namespace carmd::test;
namespace fs = std::filesystem;

TEST(Cli, HelpDocumentsEverySubcommand) {
  const auto r = runCarmd("--help");
  EXPECT_EQ(r.exit_code, 0);
  for (const char* cmd : {"run", "config", "bench", "devices", "geometry", "sim"})
    EXPECT_NE(r.output.find(cmd), std::string::npos) << cmd;
  const auto run = runCarmd("run --help");
  EXPECT_EQ(run.exit_code, 0);
  for (const char* opt : {"--sim", "--config", "--frames", "--record", "--pacing", "--set", "--overwrite"})
    EXPECT_NE(run.output.find(opt), std::string::npos) << opt;
}

TEST(Cli, BadUsageExitsWithTwo) {
  EXPECT_EQ(runCarmd("").exit_code, 2);
  EXPECT_EQ(runCarmd("frobnicate").exit_code, 2);
  EXPECT_EQ(runCarmd("run --sim --frames abc").exit_code, 2);
  EXPECT_EQ(runCarmd("run --sim --config /nonexistent/carmd.toml").exit_code, 2);
  const auto no_source = runCarmd("run --frames 1");
  EXPECT_EQ(no_source.exit_code, 2);
  EXPECT_NE(no_source.output.find("--sim"), std::string::npos);
}

// [limits] binds to the readers: a volume above limits.max_volume_mib is refused
// before loading, exit 2, naming the file, the size field and the key.
TEST(Cli, AVolumeAboveTheConfiguredMemoryLimitIsRefused) {
  const std::string volume = std::string(CARMD_SHARED_DATA) + "/mra-aorta/aorta.mha";
  if (!fs::exists(volume)) GTEST_SKIP() << volume << " not present";
  const fs::path dir = freshDir("cli-limits");
  fs::create_directories(dir);
  const auto r = runCarmd("render --volume " + volume + " --out " + (dir / "x.png").string() +
                          " --set limits.max_volume_mib=2");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find(volume + ": DimSize: "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("limits.max_volume_mib = 2"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir / "x.png"));
  fs::remove_all(dir);
}

TEST(Cli, DefaultConfigPrintsAndValidates) {
  const auto printed = runCarmd("config");
  ASSERT_EQ(printed.exit_code, 0);
  const fs::path dir = freshDir("config");
  fs::create_directories(dir);
  writeFile(dir / "default.toml", printed.output);
  const auto check = runCarmd("config --check " + (dir / "default.toml").string());
  EXPECT_EQ(check.exit_code, 0) << check.output;
  fs::remove_all(dir);
}

TEST(Cli, ConfigErrorsNameFileLineAndKey) {
  const fs::path dir = freshDir("badconfig");
  fs::create_directories(dir);
  struct Case {
    std::string text;
    std::string line;
    std::string key;
    std::string what;
  };
  const std::vector<Case> cases = {
      {"[sim]\nseed = 3\nfpss = 10\n", ":3", "sim.fpss", "unknown key"},
      {"[detector]\nbits = 20\n", ":2", "detector.bits", "out of range"},
      {"[overlay]\n\nencoding = \"CMYK\"\n", ":3", "overlay.encoding", "not one of"},
      {"[carm]\nprimary_deg = \"thirty\"\n", ":2", "carm.primary_deg", "must be a number"},
      {"[mirorr]\nsize = 2\n", ":1", "mirorr", "unknown section"},
      {"[carm\nsid_mm = 3\n", ":1", "", ""},  // TOML syntax error
      {"[carm]\nsid_mm = 700.0\nsod_mm = 750.0\n", "", "sid_mm", "greater than sod_mm"},
  };
  for (const auto& c : cases) {
    const fs::path file = dir / "bad.toml";
    writeFile(file, c.text);
    const fs::path rec = dir / "rec";
    const auto r = runCarmd("run --sim --pacing step --frames 3 --config " + file.string() + " --record " + rec.string());
    EXPECT_EQ(r.exit_code, 2) << c.text << r.output;
    if (!c.line.empty()) {
      EXPECT_NE(r.output.find(file.string() + c.line), std::string::npos) << r.output;
    }
    EXPECT_NE(r.output.find(c.key), std::string::npos) << r.output;
    EXPECT_NE(r.output.find(c.what), std::string::npos) << r.output;
    EXPECT_FALSE(fs::exists(rec)) << "a refused run must not leave a recording: " << c.text;
  }
  fs::remove_all(dir);
}

TEST(Cli, FlagsOverrideTheFileAndAreCheckedTheSameWay) {
  const auto bad = runCarmd("run --sim --set sim.fps=0");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_NE(bad.output.find("command line"), std::string::npos) << bad.output;
  EXPECT_NE(bad.output.find("sim.fps"), std::string::npos) << bad.output;
  const auto nan = runCarmd("geometry --primary nan");
  EXPECT_EQ(nan.exit_code, 2) << nan.output;
  EXPECT_NE(nan.output.find("primary_deg"), std::string::npos) << nan.output;

  const fs::path dir = freshDir("override");
  fs::create_directories(dir);
  writeFile(dir / "c.toml", "[carm]\nprimary_deg = 10.0\n");
  const auto geo = runCarmd("geometry --config " + (dir / "c.toml").string() + " --secondary 20");
  ASSERT_EQ(geo.exit_code, 0) << geo.output;
  const auto j = nlohmann::json::parse(geo.output);
  EXPECT_DOUBLE_EQ(j["primary_deg"].get<double>(), 10.0);
  EXPECT_DOUBLE_EQ(j["secondary_deg"].get<double>(), 20.0);
  fs::remove_all(dir);
}

TEST(Cli, AnExistingRecordingIsNeverOverwrittenSilently) {
  const fs::path dir = freshDir("existing");
  ASSERT_EQ(runCarmd("run --sim --pacing step --frames 2 --record " + dir.string()).exit_code, 0);
  const auto before = fs::file_size(dir / "frames.jsonl");
  const auto again = runCarmd("run --sim --pacing step --frames 5 --record " + dir.string());
  EXPECT_EQ(again.exit_code, 2);
  EXPECT_NE(again.output.find("--overwrite"), std::string::npos) << again.output;
  EXPECT_EQ(fs::file_size(dir / "frames.jsonl"), before);
  EXPECT_EQ(runCarmd("run --sim --pacing step --frames 5 --overwrite --record " + dir.string()).exit_code, 0);
  EXPECT_EQ(readJsonl(dir / "frames.jsonl").size(), 5u);
  fs::remove_all(dir);
}

class Signals : public ::testing::TestWithParam<int> {};

TEST_P(Signals, StopARealTimeRunAndKeepEverythingRecorded) {
  const int signal_number = GetParam();
  const fs::path dir = freshDir("signal" + std::to_string(signal_number));
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    const std::string out = dir.string();
    freopen("/dev/null", "w", stderr);
    // The demo's own invocation: the embedded default, real time, until stopped.
    execl(CARMD_BIN, CARMD_BIN, "run", "--sim", "--record", out.c_str(), nullptr);
    _exit(127);
  }
  // Wait until frames are being written, then ask it to stop.
  for (int i = 0; i < 600 && !(fs::exists(dir / "frames.jsonl") && fs::file_size(dir / "frames.jsonl") > 0); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));
  kill(pid, signal_number);
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0);
  const auto summary = readJson(dir / "summary.json");
  const auto records = readJsonl(dir / "frames.jsonl");
  EXPECT_TRUE(summary["stopped_by_signal"].get<bool>());
  EXPECT_GT(records.size(), 5u);
  EXPECT_EQ(summary["frames_out"].get<size_t>(), records.size());
  size_t pngs = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(dir / "frames")) ++pngs;
  EXPECT_EQ(pngs, records.size());
  fs::remove_all(dir);
}

INSTANTIATE_TEST_SUITE_P(SigintAndSigterm, Signals, ::testing::Values(SIGINT, SIGTERM));

TEST(Cli, DevicesReportsThisKernelWithoutFailing) {
  const auto r = runCarmd("devices --json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto j = nlohmann::json::parse(r.output);
  EXPECT_TRUE(j.contains("v4l2") && j.contains("hid") && j.contains("usb") && j.contains("problems"));
}

TEST(Cli, BadModelsAreRefusedByFileAndField) {
  const fs::path dir = freshDir("model");
  fs::create_directories(dir);
  const fs::path rec = dir / "rec";
  struct Case {
    std::string text;
    std::string field;
  };
  const std::vector<Case> cases = {
      {"{\"points\": [[0,0,0]], \"radii_mm\": [1.0], \"segments\": [[0, 4]]}", "segments[0]"},
      {"{\"points\": [[0,0,0],[1,2,3]], \"radii_mm\": [1.0, -2.0], \"segments\": []}", "radii_mm[1]"},
      {"{\"points\": [], \"radii_mm\": [], \"segments\": []}", "empty"},
      {"{\"points\": [[0,0,\"x\"]], \"radii_mm\": [1.0], \"segments\": []}", "points[0]"},
      {"{\"points\": [[0,0,0]], \"segments\": []}", "radii_mm"},
      {"{\"points\": [[0,0,0]", "not valid JSON"},
  };
  for (const auto& c : cases) {
    writeFile(dir / "m.json", c.text);
    const auto r = runCarmd("run --sim --pacing step --frames 2 --model " + (dir / "m.json").string() +
                            " --record " + rec.string());
    EXPECT_EQ(r.exit_code, 2) << c.text << "\n" << r.output;
    EXPECT_NE(r.output.find((dir / "m.json").string()), std::string::npos) << r.output;
    EXPECT_NE(r.output.find(c.field), std::string::npos) << r.output;
    EXPECT_FALSE(fs::exists(rec));
  }
  const auto missing = runCarmd("run --sim --frames 2 --model " + (dir / "absent.json").string());
  EXPECT_EQ(missing.exit_code, 2);
  EXPECT_NE(missing.output.find("absent.json"), std::string::npos) << missing.output;
  fs::remove_all(dir);
}

TEST(Cli, AnExportedModelOverlaysLikeThePhantom) {
  const fs::path dir = freshDir("export");
  ASSERT_EQ(runCarmd("sim export --dir " + (dir / "x").string()).exit_code, 0);
  const auto cl = readJson(dir / "x" / "centerlines.json");
  EXPECT_EQ(cl["points"].size(), cl["radii_mm"].size());
  EXPECT_FALSE(cl["spots_of_interest"].empty());
  EXPECT_TRUE(fs::file_size(dir / "x" / "phantom.mha") > 256u * 256u * 256u * 4u);
  const auto a = runCarmd("run --sim --pacing step --frames 3 --record " + (dir / "a").string());
  const auto b = runCarmd("run --sim --pacing step --frames 3 --model " + (dir / "x" / "centerlines.json").string() +
                          " --record " + (dir / "b").string());
  ASSERT_EQ(a.exit_code, 0) << a.output;
  ASSERT_EQ(b.exit_code, 0) << b.output;
  // The same model from file draws the same pixels as the in-memory phantom.
  for (const char* png : {"frames/000000.png", "frames/000002.png"}) {
    std::ifstream fa(dir / "a" / png, std::ios::binary), fb(dir / "b" / png, std::ios::binary);
    const std::string sa((std::istreambuf_iterator<char>(fa)), {}), sb((std::istreambuf_iterator<char>(fb)), {});
    EXPECT_FALSE(sa.empty());
    EXPECT_EQ(sa, sb) << png;
  }
  fs::remove_all(dir);
}

TEST(Cli, NoUsableEglDeviceIsAClearRuntimeError) {
  const fs::path dir = freshDir("egl");
  const auto r = runCarmd("run --sim --pacing step --frames 2 --set render.egl_device=7 --record " + dir.string());
  EXPECT_EQ(r.exit_code, 1) << r.output;
  EXPECT_NE(r.output.find("render:"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("device 7"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir / "frames.jsonl")) << "a failed start must leave no recording";
  // The CPU overlay needs no GL at all.
  EXPECT_EQ(runCarmd("run --sim --pacing step --frames 2 --set overlay.renderer=\\\"cpu\\\" --set render.egl_device=7")
                .exit_code,
            0);
  fs::remove_all(dir);
}

TEST(Cli, RenderBenchmarkPrintsItsFigures) {
  const auto r = runCarmd("--log-level off bench render --quick --iterations 1 --json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto j = nlohmann::json::parse(r.output);
  ASSERT_EQ(j["cases"].size(), 2u);  // 256^3 at 512^2, mirror off and on
  for (const auto& c : j["cases"]) {
    EXPECT_GT(c["layer"]["median_ms"].get<double>(), 0.0);
    EXPECT_GT(c["brute_force"]["median_ms"].get<double>(), 0.0);
    EXPECT_EQ(c["image"].get<int>(), 512);
  }
  EXPECT_FALSE(j["gl_renderer"].get<std::string>().empty());
}

TEST(Cli, RenderDrawsARealVolumeAndRefusesBadOnes) {
  const std::string mra = std::string(CARMD_SHARED_DATA) + "/mra-aorta/aorta.mha";
  if (!fs::exists(mra)) GTEST_SKIP() << mra << " not present";
  const fs::path dir = freshDir("render");
  fs::create_directories(dir);
  const auto ok = runCarmd("--log-level off render --volume " + mra + " --out " + (dir / "mra.png").string() +
                           " --size 128 --primary 0 --secondary 0");
  ASSERT_EQ(ok.exit_code, 0) << ok.output;
  const auto report = nlohmann::json::parse(ok.output);
  EXPECT_EQ(report["dims"], nlohmann::json::array({157, 393, 34}));
  EXPECT_GT(report["value_window"][1].get<double>(), report["value_window"][0].get<double>());
  EXPECT_TRUE(fs::file_size(dir / "mra.png") > 1000u);

  writeFile(dir / "zero.mha",
            "ObjectType = Image\nNDims = 3\nDimSize = 4 4 4\nElementSpacing = 1 0 1\nElementType = MET_UCHAR\n"
            "ElementDataFile = LOCAL\n" + std::string(64, '\0'));
  struct Case {
    std::string path, says;
  };
  for (const Case& c : {Case{(dir / "absent.nii").string(), "absent.nii"},
                        Case{(dir / "zero.mha").string(), "ElementSpacing"},
                        Case{(dir / "mra.png").string(), "mra.png"}}) {
    const auto r = runCarmd("render --volume " + c.path + " --out " + (dir / "x.png").string());
    EXPECT_EQ(r.exit_code, 2) << r.output;
    EXPECT_NE(r.output.find(c.says), std::string::npos) << r.output;
    EXPECT_FALSE(fs::exists(dir / "x.png"));
  }
  const auto run = runCarmd("run --sim --frames 1 --volume " + (dir / "zero.mha").string());
  EXPECT_EQ(run.exit_code, 2) << run.output;
  EXPECT_NE(run.output.find("ElementSpacing"), std::string::npos) << run.output;
  fs::remove_all(dir);
}

TEST(Cli, XaInfoReportsARealRunAndRefusesUnknownGeometry) {
  const std::string data = std::string(CARMD_SHARED_DATA);
  if (!fs::exists(data + "/xa-phantom/IM8.dcm")) GTEST_SKIP() << "shared XA data not present";
  const auto ok = runCarmd("--log-level off xa info " + data + "/xa-phantom/IM8.dcm 2>/dev/null");
  ASSERT_EQ(ok.exit_code, 0) << ok.output;
  const auto j = nlohmann::json::parse(ok.output);
  EXPECT_EQ(j["frames"].get<int>(), 8);
  EXPECT_DOUBLE_EQ(j["pixel_spacing_mm"][0].get<double>(), 0.390625);
  EXPECT_NEAR(j["per_frame"][0]["angulation"]["primary_deg"].get<double>(), 30.7, 1e-9);
  const auto refused = runCarmd("xa info " + data + "/dicom-decode/XA1_JPLL.dcm");
  EXPECT_EQ(refused.exit_code, 2);
  EXPECT_NE(refused.output.find("PositionerPrimaryAngle"), std::string::npos) << refused.output;
  const auto frames = runCarmd("--log-level off xa info --frames-only " + data + "/dicom-decode/XA1_JPLL.dcm");
  ASSERT_EQ(frames.exit_code, 0) << frames.output;
  EXPECT_EQ(nlohmann::json::parse(frames.output)["width"].get<int>(), 1024);
}

// A bench tester adds a device from its descriptor: the real shared descriptors
// list their controls; a file that is not a descriptor is refused naming it.
TEST(Cli, HidDescribeListsTheControlsOfTheSharedDescriptors) {
  const std::string hid = std::string(CARMD_SHARED_DATA) + "/hid/";
  const auto mouse = runCarmd("hid describe --json " + hid + "ms_3button_mouse_intellieye_045e_0040.rdesc.bin");
  ASSERT_EQ(mouse.exit_code, 0) << mouse.output;
  const nlohmann::json m = nlohmann::json::parse(mouse.output);
  EXPECT_EQ(m["class"], "mouse");
  const std::string text = m.dump();
  for (const char* usage : {"Button 1", "\"X\"", "\"Y\"", "Wheel"}) EXPECT_NE(text.find(usage), std::string::npos) << usage;

  const auto receiver = runCarmd("hid describe " + hid + "ms_nano_transceiver_v2_wireless_045e_0745_if1.rdesc.bin");
  ASSERT_EQ(receiver.exit_code, 0) << receiver.output;
  EXPECT_NE(receiver.output.find("Consumer"), std::string::npos) << receiver.output;
  EXPECT_NE(receiver.output.find("0x1A"), std::string::npos) << receiver.output;  // a report ID

  const auto recording = runCarmd("hid describe --json " + hid + "contour_rollermouse_red_0b33_1004.hid");
  ASSERT_EQ(recording.exit_code, 0) << recording.output;

  const auto bad = runCarmd("hid describe /etc/hostname");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_NE(bad.output.find("/etc/hostname"), std::string::npos) << bad.output;
}

// The real GE phantom: the four views registered jointly (the centerlines are in
// the dataset's own frame, so the start is the global search), the pose written
// out, applied with --pose to one view, and a recorded run replayed end to end
// from that pose with tracking on every frame.
TEST(Cli, RegisterTheGePhantomJointlyThenReplayARunFromThatPose) {
  const std::string d = std::string(CARMD_SHARED_DATA) + "/xa-phantom/";
  const std::string model = d + "centerlines.vtk";
  const auto joint = registerFourGeViews(d);
  ASSERT_EQ(joint.exit_code, 0) << joint.output;
  const nlohmann::json r = nlohmann::json::parse(joint.output);
  EXPECT_EQ(r["start"], "search");
  EXPECT_NE(r["status"], "failed") << r["reason"];
  ASSERT_EQ(r["views"].size(), 4u);
  // The joint refinement lowers the views' residual together; one view may give a
  // little (the search's start can come from one view searched alone, e.g. IM1 at
  // 0.40 mm while the others are at 0.9-1.1 mm; jointly 0.53 and 0.66-0.84).
  double initial_sum = 0.0, final_sum = 0.0;
  for (const auto& v : r["views"]) {
    // Measured 0.44-0.65 mm (mean over in-field model points, at the isocentre).
    EXPECT_LT(v["final"]["mean_mm_isocentre"].get<double>(), 0.8) << v;
    initial_sum += v["initial"]["mean_mm_detector"].get<double>();
    final_sum += v["final"]["mean_mm_detector"].get<double>();
  }
  EXPECT_LT(final_sum, initial_sum) << r["views"];
  const fs::path dir = freshDir("cli-register");
  fs::create_directories(dir);
  const fs::path pose = dir / "pose.json";
  std::ofstream(pose) << joint.output;

  const auto applied = runCarmd("register --json --model " + model + " --dicom " + d + "IM8.dcm --pose " + pose.string());
  ASSERT_EQ(applied.exit_code, 0) << applied.output;
  const nlohmann::json a = nlohmann::json::parse(applied.output);
  EXPECT_EQ(a["status"], "applied");
  EXPECT_NEAR(a["views"][0]["final"]["mean_px"].get<double>(), r["views"][3]["final"]["mean_px"].get<double>(), 1e-6);

  const auto replay = runCarmd("replay " + d + "IM1.dcm --model " + model + " --pose " + pose.string() +
                               " --pacing step --record " + (dir / "replay").string());
  ASSERT_EQ(replay.exit_code, 0) << replay.output;
  const auto recs = readJsonl(dir / "replay" / "frames.jsonl");
  ASSERT_EQ(recs.size(), 14u);  // IM1 has 14 frames
  for (const auto& rec : recs) {
    EXPECT_EQ(rec["overlay_state"], "live") << rec["overlay_reason"];
    if (&rec == &recs.front()) {
      // IM1's first frame is mostly noise: it cannot confirm any pose, and says so
      // (the pose drawn stays the given one, the banner and the record say why).
      EXPECT_EQ(rec["registration"]["status"], "failed") << rec["registration"];
      EXPECT_NE(rec["registration"]["reason"].get<std::string>().find("cannot confirm"), std::string::npos)
          << rec["registration"];
      continue;
    }
    EXPECT_EQ(rec["registration"]["status"], "ok") << rec["registration"];
    EXPECT_LT(rec["registration"]["residual_px"].get<double>(), 1.0);
    EXPECT_EQ(rec["registration"]["t_frame_ns"], rec["t_capture_ns"]);
    EXPECT_NEAR(rec["angulation"]["primary_deg"].get<double>(), 31.3, 1e-9);
  }
  const nlohmann::json s = readJson(dir / "replay" / "summary.json");
  EXPECT_EQ(s["source"], "replay");
  EXPECT_EQ(s["dropped"].get<int>(), 0);
  fs::remove_all(dir);
}

// One recorded run alone, no pose: replay registers the model on the run itself
// (single-view search) and tracks every frame from there.
TEST(Cli, ReplayOfOneGeRunWithoutAPoseRegistersOnTheRunItself) {
  const std::string d = std::string(CARMD_SHARED_DATA) + "/xa-phantom/";
  const fs::path dir = freshDir("cli-replay-nopose");
  const auto replay = runCarmd("replay " + d + "IM5.dcm --model " + d + "centerlines.vtk --pacing step --record " +
                               (dir / "replay").string());
  ASSERT_EQ(replay.exit_code, 0) << replay.output;
  EXPECT_NE(replay.output.find("registered on the run (search, ok)"), std::string::npos) << replay.output;
  const auto recs = readJsonl(dir / "replay" / "frames.jsonl");
  ASSERT_EQ(recs.size(), 16u);  // IM5 has 16 frames
  for (const auto& rec : recs) {
    EXPECT_EQ(rec["overlay_state"], "live") << rec["overlay_reason"];
    EXPECT_EQ(rec["registration"]["status"], "ok") << rec["registration"];
  }
  fs::remove_all(dir);
}

// A bench tester's video: a GE run made a lossless video with its angulation track
// (`carmd xa to-video`), replayed as a video from the same pose, gives the DICOM
// replay's every frame: the same geometry, registration and picture (the scripted
// mirror held still: its swing follows the clock, and Matroska keeps milliseconds).
// Without the track the overlay is never live and says why.
TEST(Cli, AGeRunReplayedAsAVideoWithItsTrackGivesTheDicomReplaysFrames) {
  const std::string d = std::string(CARMD_SHARED_DATA) + "/xa-phantom/";
  const std::string model = d + "centerlines.vtk";
  const fs::path dir = freshDir("cli-video");
  fs::create_directories(dir);
  const std::string video = (dir / "IM5.mkv").string(), track = (dir / "IM5-track.jsonl").string();
  const auto made = runCarmd("--log-level warn xa to-video " + d + "IM5.dcm " + video + " --track " + track);
  ASSERT_EQ(made.exit_code, 0) << made.output;
  const nlohmann::json info = nlohmann::json::parse(made.output);
  EXPECT_EQ(info["frames"], 16);
  const auto reg = runCarmd("--log-level warn register --json --model " + model + " --dicom " + d + "IM5.dcm");
  ASSERT_EQ(reg.exit_code, 0) << reg.output;
  const fs::path pose = dir / "pose.json";
  std::ofstream(pose) << reg.output;
  const std::string common = " --model " + model + " --pose " + pose.string() +
                             " --pacing step --set mirror.azimuth_amplitude_deg=0 --set mirror.elevation_amplitude_deg=0";
  const std::string spacing = info["pixel_spacing_mm"][0].dump() + " " + info["pixel_spacing_mm"][1].dump();
  const auto dicom = runCarmd("replay " + d + "IM5.dcm" + common + " --record " + (dir / "dicom").string());
  ASSERT_EQ(dicom.exit_code, 0) << dicom.output;
  const auto replayed = runCarmd("replay " + video + " --angulation " + track + " --pixel-spacing " + spacing + common +
                                 " --record " + (dir / "video").string());
  ASSERT_EQ(replayed.exit_code, 0) << replayed.output;
  const auto a = readJsonl(dir / "dicom" / "frames.jsonl");
  const auto b = readJsonl(dir / "video" / "frames.jsonl");
  ASSERT_EQ(a.size(), 16u);
  ASSERT_EQ(b.size(), a.size());
  auto bytes = [](const fs::path& p) {
    std::ifstream in(p, std::ios::binary);
    return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  };
  for (std::size_t k = 0; k < a.size(); ++k) {
    SCOPED_TRACE("frame " + std::to_string(k));
    EXPECT_EQ(b[k]["overlay_state"], "live") << b[k]["overlay_reason"];
    EXPECT_EQ(b[k]["overlay_state"], a[k]["overlay_state"]);
    EXPECT_EQ(b[k]["P"], a[k]["P"]);
    EXPECT_EQ(b[k]["detector"], a[k]["detector"]);
    EXPECT_EQ(b[k]["registration"]["status"], a[k]["registration"]["status"]);
    EXPECT_EQ(b[k]["registration"]["pose"], a[k]["registration"]["pose"]);
    for (const char* key : {"primary_deg", "secondary_deg", "sid_mm", "sod_mm", "table_mm", "moving"})
      EXPECT_EQ(b[k]["angulation"][key], a[k]["angulation"][key]) << key;
    EXPECT_EQ(bytes(dir / "video" / b[k]["png"].get<std::string>()), bytes(dir / "dicom" / a[k]["png"].get<std::string>()));
  }
  const nlohmann::json s = readJson(dir / "video" / "summary.json");
  EXPECT_EQ(s["video"]["codec"], "ffv1");
  // The summary counts the mirror inputs the frames applied, as their records do.
  std::uint64_t applied = 0;
  for (const auto& rec : b) applied += rec["inputs_applied"].get<std::uint64_t>();
  EXPECT_EQ(s["mirror_inputs"].get<std::uint64_t>(), applied);
  EXPECT_GE(s["mirror_inputs_received"].get<std::uint64_t>(), applied);
  EXPECT_EQ(s["video"]["bits"], info["bits"]);

  const auto untracked = runCarmd("replay " + video + common + " --record " + (dir / "untracked").string());
  ASSERT_EQ(untracked.exit_code, 0) << untracked.output;
  const auto u = readJsonl(dir / "untracked" / "frames.jsonl");
  ASSERT_EQ(u.size(), 16u);
  for (const auto& rec : u) {
    EXPECT_NE(rec["overlay_state"], "live");
    EXPECT_EQ(rec["overlay_reason"], "no angulation");
  }
  EXPECT_NE(readJson(dir / "untracked" / "summary.json")["angulation"].get<std::string>().find("no --angulation track"),
            std::string::npos);

  // Looped past its end (--frames), the track loops with the video: every frame still live.
  const auto looped = runCarmd("replay " + video + " --angulation " + track + " --pixel-spacing " + spacing + common +
                               " --frames 40 --set registration.tracking=false --record " + (dir / "looped").string());
  ASSERT_EQ(looped.exit_code, 0) << looped.output;
  const auto l = readJsonl(dir / "looped" / "frames.jsonl");
  ASSERT_EQ(l.size(), 40u);
  for (const auto& rec : l) EXPECT_EQ(rec["overlay_state"], "live") << rec["seq"] << " " << rec["overlay_reason"];

  const auto nopose = runCarmd("replay " + video + " --model " + model);
  EXPECT_EQ(nopose.exit_code, 2) << nopose.output;
  EXPECT_NE(nopose.output.find("--pose"), std::string::npos) << nopose.output;
  fs::remove_all(dir);
}

// The bench display: a run shows its frames in an X11 window (under an Xvfb this
// test starts); without an X server the run refuses to start, naming why.
TEST(Cli, RunShowsFramesInAWindowAndRefusesWithoutADisplay) {
  unsetenv("DISPLAY");
  const auto refused = runCarmd("run --sim --pacing step --frames 2 --set 'output.display.kind=\"window\"'");
  EXPECT_EQ(refused.exit_code, 1) << refused.output;
  EXPECT_NE(refused.output.find("DISPLAY"), std::string::npos) << refused.output;

  if (system("command -v Xvfb >/dev/null 2>&1") != 0) GTEST_SKIP() << "Xvfb is not installed";
  // -displayfd: Xvfb picks a free display and writes its number once it accepts
  // clients; reading it is the wait (no sleep, no fixed display to collide on).
  int fds[2];
  ASSERT_EQ(pipe(fds), 0);
  const pid_t xvfb = fork();
  if (xvfb == 0) {
    close(fds[0]);
    const std::string fd = std::to_string(fds[1]);
    execlp("Xvfb", "Xvfb", "-displayfd", fd.c_str(), "-screen", "0", "800x600x24", "-nolisten", "tcp",
           static_cast<char*>(nullptr));
    _exit(127);
  }
  close(fds[1]);
  std::string number;
  for (char c; read(fds[0], &c, 1) == 1 && c != '\n';) number += c;  // EOF: Xvfb died
  close(fds[0]);
  ASSERT_FALSE(number.empty()) << "Xvfb did not start";
  setenv("DISPLAY", (":" + number).c_str(), 1);
  const fs::path dir = freshDir("cli-window");
  const auto shown = runCarmd("run --sim --pacing step --frames 10 --set 'overlay.renderer=\"cpu\"' "
                              "--set 'output.display.kind=\"window\"' --record " + dir.string());
  unsetenv("DISPLAY");
  kill(xvfb, SIGTERM);
  waitpid(xvfb, nullptr, 0);
  ASSERT_EQ(shown.exit_code, 0) << shown.output;
  const nlohmann::json s = readJson(dir / "summary.json");
  EXPECT_EQ(s["devices"]["display"]["state"], "running") << s["devices"]["display"];
  // Its state changes are logged (on the journal with CARMD_* fields), the last at the run's end.
  EXPECT_NE(shown.output.find("device display " + s["devices"]["display"]["device"].get<std::string>() + ": running"),
            std::string::npos)
      << shown.output;
  EXPECT_EQ(s["devices"]["display"]["accepted"].get<int>(), 10) << s["devices"]["display"];
  EXPECT_GE(s["devices"]["display"]["presented"].get<int>(), 1) << s["devices"]["display"];
  // The run drains the display before its summary: every frame was presented or
  // superseded by a newer one, the newest one included.
  const int settled = s["devices"]["display"]["presented"].get<int>() + s["devices"]["display"]["superseded"].get<int>();
  EXPECT_EQ(settled, 10) << s["devices"]["display"];
  fs::remove_all(dir);
}

namespace carmd::test {
// The global pose search says what it does: on a pipe, JSON lines on stderr, each
// further along, through its four phases, the last one done; stdout stays the report.
TEST(Cli, TheGlobalSearchReportsItsProgressAsJsonLines) {
  const std::string d = std::string(CARMD_SHARED_DATA) + "/xa-phantom/";
  if (!std::filesystem::exists(d + "IM1.dcm")) GTEST_SKIP() << "shared XA data not present";
  const auto dir = freshDir("progress");
  std::filesystem::create_directories(dir);
  const std::string cmd = std::string(CARMD_BIN) + " register --json --model " + d + "centerlines.vtk --dicom " + d +
                          "IM1.dcm >" + (dir / "out.json").string() + " 2>" + (dir / "err.txt").string();
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  EXPECT_NE(readJson(dir / "out.json")["status"], "failed");
  std::ifstream err(dir / "err.txt");
  std::string line;
  std::vector<nlohmann::json> lines;
  while (std::getline(err, line))
    if (line.rfind("{\"detail\"", 0) == 0) lines.push_back(nlohmann::json::parse(line));
  ASSERT_GE(lines.size(), 4u);
  std::vector<std::string> phases;
  for (size_t i = 0; i < lines.size(); ++i) {
    EXPECT_EQ(lines[i]["progress"], "global pose search (one view)");
    if (i > 0) {
      EXPECT_GE(lines[i]["percent"].get<double>(), lines[i - 1]["percent"].get<double>()) << lines[i];
    }
    const std::string detail = lines[i]["detail"];
    if (!detail.empty() && (phases.empty() || phases.back() != detail)) phases.push_back(detail);
  }
  EXPECT_EQ(phases, (std::vector<std::string>{"scoring orientations", "shifting the best orientations",
                                              "refining candidates", "polishing the best pose"}));
  EXPECT_TRUE(lines.back()["done"].get<bool>());
  EXPECT_EQ(lines.back()["percent"], 100.0);
  std::filesystem::remove_all(dir);
}
}  // namespace carmd::test
