// The black-box recording (carmd run --record-raw DIR) and its replay (carmd replay
// DIR), end to end with the real binary: a step run replays to the very records and
// pictures it made; the room's requests come back at the frames they were applied
// before; a killed run leaves a recording that plays to its last frame; the disk limit
// stops the recording, not the run; a damaged or changed recording is refused by name.
// Eigen first: httplib brings <resolv.h>, whose _res macro breaks Eigen's headers.
#include "tests/cli_support.hpp"
#include "tests/daemon_process.hpp"

#include <gtest/gtest.h>
#include <httplib.h>

#include <fstream>
#include <map>
#include <thread>

namespace carmd::test {
namespace {
namespace fs = std::filesystem;
using nlohmann::json;

std::string bytesOf(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// A record without what the wall clock decides: when it left, how long the layer and
// the registration attempt took.
json withoutWallClock(json j) {
  if (j.is_object()) {
    for (const char* key : {"t_output_ns", "render_ms", "ms"}) j.erase(key);
    for (auto& [key, value] : j.items()) value = withoutWallClock(value);
  } else if (j.is_array()) {
    for (auto& value : j) value = withoutWallClock(value);
  }
  return j;
}

std::size_t linesOf(const fs::path& p) {
  std::ifstream in(p);
  std::size_t n = 0;
  std::string line;
  while (std::getline(in, line)) n += !line.empty();
  return n;
}

TEST(RawReplay, AStepRunReplaysToTheSameRecordsAndPictures) {
  const fs::path dir = freshDir("raw-step");
  const fs::path original = dir / "original", raw = dir / "raw", replayed = dir / "replayed";
  // Tracking from a displaced pose, the 3D layer, the scripted mirror: all of it recorded.
  const auto run = runCarmd("--log-level warn run --sim --pacing step --frames 16 --set registration.sim_error_deg=2 "
                            "--record " + original.string() + " --record-raw " + raw.string());
  ASSERT_EQ(run.exit_code, 0) << run.output;
  const json manifest = readJson(raw / "manifest.json");
  EXPECT_EQ(manifest["format"], "carmd-raw-recording");
  EXPECT_EQ(manifest["model"]["source"], "simulator");
  const json end = readJson(raw / "end.json");
  EXPECT_EQ(end["planes"]["A"]["frames"], 16) << end;
  EXPECT_EQ(end["planes"]["A"]["frames_lost"], 0);
  EXPECT_GT(end["planes"]["A"]["samples"].get<int>(), 16);
  EXPECT_GT(end["inputs"].get<int>(), 0);
  EXPECT_TRUE(end["complete"].get<bool>());

  const auto replay = runCarmd("--log-level warn replay " + raw.string() + " --record " + replayed.string());
  ASSERT_EQ(replay.exit_code, 0) << replay.output;
  const auto a = readJsonl(original / "frames.jsonl"), b = readJsonl(replayed / "frames.jsonl");
  ASSERT_EQ(a.size(), 16u);
  ASSERT_EQ(b.size(), a.size());
  int live = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(withoutWallClock(a[i]), withoutWallClock(b[i])) << "frame " << i;
    live += a[i]["overlay_state"] == "live";
    ASSERT_FALSE(a[i]["png"].get<std::string>().empty());
    ASSERT_EQ(bytesOf(original / a[i]["png"].get<std::string>()), bytesOf(replayed / b[i]["png"].get<std::string>()))
        << "frame " << i;
  }
  EXPECT_GT(live, 8);  // the comparison is of frames that show an overlay
  const json summary = readJson(replayed / "summary.json");
  EXPECT_EQ(summary["source"], "replay");
  EXPECT_EQ(summary["raw"]["complete"], true);
  EXPECT_EQ(summary["mirror_inputs"], readJson(original / "summary.json")["mirror_inputs"]);

  // In real time the frames come at their recorded times (from a new time zero).
  const auto realtime = runCarmd("--log-level warn replay " + raw.string() + " --pacing realtime --record " +
                                 (dir / "realtime").string());
  ASSERT_EQ(realtime.exit_code, 0) << realtime.output;
  // (A loop slower than the frames on a loaded machine drops some: each frame that came
  // out is matched to its recorded twin by its sequence number.)
  const auto c = readJsonl(dir / "realtime" / "frames.jsonl");
  ASSERT_FALSE(c.empty());
  std::map<std::uint64_t, std::int64_t> recorded;
  for (const json& r : a) recorded[r["seq"].get<std::uint64_t>()] = r["t_capture_ns"].get<std::int64_t>();
  const std::int64_t first = recorded.at(c[0]["seq"].get<std::uint64_t>());
  for (const json& r : c)
    EXPECT_EQ(r["t_capture_ns"].get<std::int64_t>() - c[0]["t_capture_ns"].get<std::int64_t>(),
              recorded.at(r["seq"].get<std::uint64_t>()) - first)
        << "frame " << r["seq"];
  const json realtime_summary = readJson(dir / "realtime" / "summary.json");
  EXPECT_EQ(realtime_summary["frames_in"], 16);  // every recorded frame was played
  EXPECT_EQ(realtime_summary["frames_out"].get<std::size_t>() + realtime_summary["dropped"].get<std::size_t>(), 16u);
  fs::remove_all(dir);
}

TEST(RawReplay, TheRoomsRequestsComeBackAtTheFramesTheyWereAppliedBefore) {
  const fs::path dir = freshDir("raw-control");
  fs::create_directories(dir);
  const fs::path token_file = dir / "token", raw = dir / "raw";
  // The scripted swing moves the mirror by input events meanwhile: in real time an
  // event can reach the loop a frame after its time (its thread was slow), and the
  // replay applies each where the run did.
  DaemonProcess daemon({"run", "--sim", "--set", "run.pacing=\"realtime\"", "--set", "http.port=0", "--set",
                        "http.token_file=\"" + token_file.string() + "\"", "--record", (dir / "rec").string(),
                        "--record-raw", raw.string()},
                       dir / "log.txt");
  const auto m = daemon.waitForLog(R"(web page and API on http://127\.0\.0\.1:(\d+)/)");
  ASSERT_TRUE(m) << daemon.log();
  httplib::Client client("127.0.0.1", std::stoi((*m)[1]));
  client.set_read_timeout(30, 0);
  std::string token;
  std::ifstream(token_file) >> token;
  const httplib::Headers auth = {{"Authorization", "Bearer " + token}};
  const auto status = [&] {
    auto r = client.Get("/api/status");
    return r && r->status == 200 ? json::parse(r->body) : json();
  };
  const auto statusWhen = [&](auto pred) {
    for (int i = 0; i < 6000 && !daemon.exited(); ++i) {
      const json s = status();
      if (!s.is_null() && pred(s)) return s;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return json();
  };
  const auto frames_out = [](const json& s) {
    return s.contains("planes") && !s["planes"].empty() ? s["planes"][0]["frames_out"].get<int>() : 0;
  };
  ASSERT_FALSE(statusWhen([&](const json& s) { return frames_out(s) >= 5; }).is_null()) << daemon.log();
  ASSERT_EQ(client.Post("/api/settings", auth, R"({"overlay.encoding": "GRAY", "overlay.roi_radius_mm": 20})",
                        "application/json")->status, 200);
  // Applied before the tilt is sent: two requests, at two frames.
  ASSERT_FALSE(statusWhen([&](const json& s) { return s["encoding"] == "GRAY"; }).is_null()) << daemon.log();
  ASSERT_EQ(client.Post("/api/mirror", auth, R"({"action": "tilt", "yaw_deg": 5})", "application/json")->status, 202);
  ASSERT_FALSE(statusWhen([&](const json& s) { return s["mirror_commands"] == 1; }).is_null()) << daemon.log();
  const int at = frames_out(status());
  ASSERT_FALSE(statusWhen([&](const json& s) { return frames_out(s) >= at + 5; }).is_null()) << daemon.log();
  ASSERT_EQ(daemon.terminate(), 0) << daemon.log();

  // One line per frame before which anything was applied: the settings' frame, the
  // tilt's, and those of the input events, whose count covers inputs.jsonl.
  const auto control = readJsonl(raw / "control.jsonl");
  int with_settings = 0, with_tilt = 0;
  std::size_t events = 0;
  for (const json& c : control) {
    if (c.contains("settings")) {
      EXPECT_EQ(c["settings"].size(), 2u) << c;
      ++with_settings;
    }
    if (c.contains("mirror")) {
      EXPECT_EQ(c["mirror"][0]["action"], "tilt") << c;
      ++with_tilt;
    }
    events += c.value("inputs", std::size_t{0});
  }
  EXPECT_EQ(with_settings, 1) << bytesOf(raw / "control.jsonl");
  EXPECT_EQ(with_tilt, 1) << bytesOf(raw / "control.jsonl");
  EXPECT_GT(events, 0u) << bytesOf(raw / "control.jsonl");
  EXPECT_LE(events, linesOf(raw / "inputs.jsonl"));  // (the last ones may have come after the last frame)

  const fs::path replayed = dir / "replayed";
  const auto replay = runCarmd("--log-level warn replay " + raw.string() + " --pacing step --set http.enabled=false "
                               "--record " + replayed.string());
  ASSERT_EQ(replay.exit_code, 0) << replay.output;
  std::map<std::uint64_t, json> again;
  for (const json& r : readJsonl(replayed / "frames.jsonl")) again[r["seq"].get<std::uint64_t>()] = r;
  // Every frame the room saw has its twin: the same settings and the same mirror.
  int gray = 0, compared = 0;
  for (const json& r : readJsonl(dir / "rec" / "frames.jsonl")) {
    const auto it = again.find(r["seq"].get<std::uint64_t>());
    ASSERT_NE(it, again.end()) << "frame " << r["seq"];
    const json& t = it->second;
    EXPECT_EQ(t["encoding"], r["encoding"]) << "frame " << r["seq"];
    EXPECT_EQ(t["roi_radius_mm"], r["roi_radius_mm"]) << "frame " << r["seq"];
    gray += r["encoding"] == "GRAY";
    if (r["mirror"].is_object() && t["mirror"].is_object()) {
      EXPECT_EQ(t["mirror"]["orbit"], r["mirror"]["orbit"]) << "frame " << r["seq"];
      EXPECT_EQ(t["mirror"]["aligned"], r["mirror"]["aligned"]) << "frame " << r["seq"];
      ++compared;
    }
  }
  EXPECT_GE(gray, 5);
  EXPECT_GE(compared, 5);
  EXPECT_EQ(readJson(replayed / "summary.json")["mirror_commands"], 1);
  fs::remove_all(dir);
}

TEST(RawReplay, AKilledRunLeavesARecordingThatPlaysToItsLastFrame) {
  const fs::path dir = freshDir("raw-kill");
  fs::create_directories(dir);
  const fs::path raw = dir / "raw";
  {
    DaemonProcess daemon({"run", "--sim", "--set", "run.pacing=\"realtime\"", "--frames", "0", "--record-raw",
                          raw.string()},
                         dir / "log.txt");
    for (int i = 0; i < 6000 && linesOf(raw / "plane-A.jsonl") < 12 && !daemon.exited(); ++i)
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    ASSERT_GE(linesOf(raw / "plane-A.jsonl"), 12u) << daemon.log();
  }  // SIGKILL: no end.json, the video without its trailer
  EXPECT_FALSE(fs::exists(raw / "end.json"));
  const std::size_t indexed = linesOf(raw / "plane-A.jsonl");
  const auto replay = runCarmd("replay " + raw.string() + " --pacing step --record " + (dir / "replayed").string());
  ASSERT_EQ(replay.exit_code, 0) << replay.output;
  EXPECT_NE(replay.output.find("did not end cleanly"), std::string::npos) << replay.output;
  const json summary = readJson(dir / "replayed" / "summary.json");
  // Every indexed frame plays (a line cut short by the kill is not indexed).
  EXPECT_GE(summary["frames_out"].get<std::size_t>() + 1, indexed) << summary;
  EXPECT_LE(summary["frames_out"].get<std::size_t>(), indexed) << summary;
  EXPECT_EQ(summary["raw"]["complete"], false);
  fs::remove_all(dir);
}

TEST(RawReplay, TheDiskLimitStopsTheRecordingAndNotTheRun) {
  const fs::path dir = freshDir("raw-limit");
  const fs::path raw = dir / "raw";
  const auto run = runCarmd("--log-level warn run --sim --pacing step --frames 30 --set record.raw_max_mb=1 "
                            "--record " + (dir / "rec").string() + " --record-raw " + raw.string());
  ASSERT_EQ(run.exit_code, 0) << run.output;
  EXPECT_NE(run.output.find("raw_max_mb"), std::string::npos) << run.output;
  const json summary = readJson(dir / "rec" / "summary.json");
  EXPECT_EQ(summary["frames_out"], 30);
  const json& r = summary["raw_recording"];
  const int kept = r["planes"]["A"]["frames"];
  EXPECT_GT(kept, 0) << r;
  EXPECT_LT(kept, 30) << r;
  EXPECT_EQ(kept + r["planes"]["A"]["frames_lost"].get<int>(), 30) << r;  // nothing uncounted
  EXPECT_LE(r["bytes"].get<double>(), 1024.0 * 1024.0) << r;
  EXPECT_NE(r["last_error"].get<std::string>().find("record.raw_max_mb"), std::string::npos) << r;
  EXPECT_EQ(summary["devices"]["raw_recording"]["state"], "lost") << summary["devices"];
  EXPECT_EQ(readJson(raw / "end.json")["complete"], false);
  // What it kept plays.
  const auto replay = runCarmd("--log-level warn replay " + raw.string() + " --record " + (dir / "replayed").string());
  ASSERT_EQ(replay.exit_code, 0) << replay.output;
  EXPECT_EQ(readJson(dir / "replayed" / "summary.json")["frames_out"], kept);
  fs::remove_all(dir);
}

TEST(RawReplay, ADamagedOrChangedRecordingIsRefusedByName) {
  const fs::path dir = freshDir("raw-bad");
  const fs::path raw = dir / "raw", model = dir / "model.json";
  fs::create_directories(dir);
  ASSERT_EQ(runCarmd("--log-level warn sim export --dir " + (dir / "export").string()).exit_code, 0);
  const fs::path exported = dir / "export" / "centerlines.json";
  ASSERT_TRUE(fs::exists(exported));
  fs::copy_file(exported, model);
  ASSERT_EQ(runCarmd("--log-level warn run --sim --pacing step --frames 4 --model " + model.string() +
                     " --record-raw " + raw.string()).exit_code, 0);
  // A recording is never overwritten by accident.
  const auto again = runCarmd("run --sim --pacing step --frames 4 --record-raw " + raw.string());
  EXPECT_NE(again.exit_code, 0);
  EXPECT_NE(again.output.find("already holds a raw recording"), std::string::npos) << again.output;

  // The model changed since: refused, naming the file and both checksums.
  std::ofstream(model, std::ios::app) << " ";
  const auto changed = runCarmd("replay " + raw.string());
  EXPECT_NE(changed.exit_code, 0);
  EXPECT_NE(changed.output.find(model.string()), std::string::npos) << changed.output;
  EXPECT_NE(changed.output.find("SHA-256"), std::string::npos) << changed.output;
  // Given in its place, the file as recorded is taken.
  fs::copy_file(exported, dir / "moved.json");
  EXPECT_EQ(runCarmd("--log-level warn replay " + raw.string() + " --model " + (dir / "moved.json").string()).exit_code, 0);

  // A line that is not JSON before the last: its file and line.
  const std::string index = bytesOf(raw / "plane-A.jsonl");
  std::ofstream(raw / "plane-A.jsonl", std::ios::trunc) << index.substr(0, index.find('\n') + 1) << "{not json\n"
                                                         << index.substr(index.find('\n') + 1);
  const auto bad_line = runCarmd("replay " + raw.string() + " --model " + (dir / "moved.json").string());
  EXPECT_NE(bad_line.exit_code, 0);
  EXPECT_NE(bad_line.output.find("plane-A.jsonl:2"), std::string::npos) << bad_line.output;
  std::ofstream(raw / "plane-A.jsonl", std::ios::trunc) << index;

  // A manifest of another version.
  json manifest = readJson(raw / "manifest.json");
  manifest["version"] = 99;
  std::ofstream(raw / "manifest.json", std::ios::trunc) << manifest.dump();
  const auto version = runCarmd("replay " + raw.string());
  EXPECT_NE(version.exit_code, 0);
  EXPECT_NE(version.output.find("manifest.json: version 99"), std::string::npos) << version.output;
  fs::remove_all(dir);
}

}  // namespace
}  // namespace carmd::test
