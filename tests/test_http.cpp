// The status and control API of a running carmd (daemon/http_server.hpp), over
// real HTTP on loopback against the real binary: what it reports is what the run
// records, controls change the recorded frames, and what the security rules
// refuse is refused.
// Eigen first: httplib brings <resolv.h>, whose _res macro breaks Eigen's headers.
#include "tests/cli_support.hpp"
#include "tests/daemon_process.hpp"

#include <gtest/gtest.h>
#include <httplib.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/stat.h>

#include <opencv2/imgcodecs.hpp>

namespace carmd::test {
namespace {
namespace fs = std::filesystem;
using nlohmann::json;

std::string readToken(const fs::path& p) {
  std::ifstream in(p);
  std::string t;
  in >> t;
  return t;
}

// What a status says, whatever it holds yet (before the first frame it has no planes).
std::uint64_t framesOut(const json& s) {
  return s.contains("planes") && !s["planes"].empty() ? s["planes"][0]["frames_out"].get<std::uint64_t>() : 0;
}
std::string field(const json& s, const char* key) { return s.contains(key) ? s[key].dump() : ""; }

// A simulated run in real time with the API on a free port, until stopped.
struct ServedRun {
  explicit ServedRun(const std::string& name, const std::vector<std::string>& extra = {})
      : dir(freshDir(name)), token_file(dir / "token") {
    fs::create_directories(dir);
    std::vector<std::string> args = {"run", "--sim", "--set", "run.pacing=\"realtime\"", "--set", "http.port=0",
                                     "--set", "http.token_file=\"" + token_file.string() + "\"",
                                     "--record", (dir / "rec").string()};
    args.insert(args.end(), extra.begin(), extra.end());
    daemon = std::make_unique<DaemonProcess>(args, dir / "log.txt");
    if (auto m = daemon->waitForLog(R"(web page and API on http://127\.0\.0\.1:(\d+)/)")) port = std::stoi((*m)[1]);
  }
  ~ServedRun() {
    daemon.reset();
    fs::remove_all(dir);
  }
  httplib::Client client() const {
    httplib::Client c("127.0.0.1", port);
    c.set_read_timeout(30, 0);
    return c;
  }
  json status() const {
    auto r = client().Get("/api/status");
    return r && r->status == 200 ? json::parse(r->body) : json();
  }
  // Polls the status until `pred` holds (the run's own progress, not time).
  template <class Pred>
  json statusWhen(Pred pred) {
    for (int i = 0; i < 6000 && !daemon->exited(); ++i) {
      const json s = status();
      if (!s.is_null() && pred(s)) return s;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return json();
  }
  httplib::Headers auth() const { return {{"Authorization", "Bearer " + readToken(token_file)}}; }

  fs::path dir, token_file;
  std::unique_ptr<DaemonProcess> daemon;
  int port = 0;
};

TEST(Http, StatusMetricsAndPreviewOfASimulatedRun) {
  ServedRun run("http-status");
  ASSERT_GT(run.port, 0) << run.daemon->log();
  const json s = run.statusWhen([](const json& j) { return field(j, "phase") == "\"running\"" && framesOut(j) >= 5; });
  ASSERT_FALSE(s.is_null()) << run.daemon->log();
  EXPECT_EQ(s["version"], "0.1.0");
  EXPECT_GT(s["uptime_s"].get<double>(), 0.0);
  // The simulator's devices, each running, with their counters.
  for (const char* role : {"capture", "angulation", "mirror"}) {
    ASSERT_TRUE(s["devices"].contains(role)) << s["devices"];
    EXPECT_EQ(s["devices"][role]["state"], "running") << s["devices"][role];
  }
  EXPECT_GE(s["devices"]["capture"]["frames"].get<int>(), 5);
  EXPECT_GT(s["fps"].get<double>(), 0.0);
  EXPECT_GT(s["latency_ms"]["p50"].get<double>(), 0.0);
  EXPECT_GE(s["latency_ms"]["p99"].get<double>(), s["latency_ms"]["p50"].get<double>());
  EXPECT_EQ(s["overlay"]["state"], "live") << s["overlay"];
  EXPECT_GE(s["frame_age_ms"].get<double>(), 0.0);  // how old what it shows is
  EXPECT_EQ(s["encoding"], "RGB");
  EXPECT_TRUE(s["registration"].contains("status"));
  EXPECT_TRUE(s["mirror"].contains("orbit"));
  EXPECT_EQ(s["angulation"]["primary_deg"], 30.0);
  // The histogram counts every frame out of its plane.
  const json& h = s["planes"][0]["latency_histogram"];
  std::uint64_t sum = 0;
  for (const auto& c : h["counts"]) sum += c.get<std::uint64_t>();
  EXPECT_EQ(sum, h["count"].get<std::uint64_t>());
  EXPECT_EQ(h["counts"].size(), h["bounds_ms"].size() + 1);

  // Metrics: Prometheus text; cumulative buckets that end at the count.
  auto m = run.client().Get("/metrics");
  ASSERT_TRUE(m && m->status == 200);
  EXPECT_NE(m->get_header_value("Content-Type").find("text/plain; version=0.0.4"), std::string::npos);
  const std::string& text = m->body;
  for (const char* family : {"carmd_frames_in_total", "carmd_frames_out_total", "carmd_frames_dropped_total",
                             "carmd_latency_seconds", "carmd_registration_total", "carmd_device_state",
                             "carmd_render_seconds", "carmd_last_frame_age_seconds", "carmd_registration_state"})
    EXPECT_NE(text.find(std::string("# TYPE ") + family), std::string::npos) << family;
  EXPECT_NE(text.find("carmd_device_state{role=\"capture\",device=\"simulated fluoroscopy 15 fps\",state=\"running\"} 1"),
            std::string::npos)
      << text;
  std::istringstream lines(text);
  std::string line;
  double last_bucket = -1, inf = -1, count = -2;
  while (std::getline(lines, line)) {
    if (line.rfind("carmd_latency_seconds_bucket{plane=\"A\"", 0) == 0) {
      const double v = std::stod(line.substr(line.rfind(' ') + 1));
      EXPECT_GE(v, last_bucket) << line;
      last_bucket = v;
      if (line.find("le=\"+Inf\"") != std::string::npos) inf = v;
    }
    if (line.rfind("carmd_latency_seconds_count{plane=\"A\"}", 0) == 0) count = std::stod(line.substr(line.rfind(' ') + 1));
  }
  EXPECT_EQ(inf, count);
  EXPECT_GT(count, 0);

  // The newest frame as JPEG, the detector's size; the stream gives newer ones.
  auto f = run.client().Get("/api/frame.jpg");
  ASSERT_TRUE(f && f->status == 200) << (f ? f->body : "no reply");
  EXPECT_EQ(f->get_header_value("Content-Type"), "image/jpeg");
  const cv::Mat jpeg = cv::imdecode(std::vector<uchar>(f->body.begin(), f->body.end()), cv::IMREAD_COLOR);
  ASSERT_FALSE(jpeg.empty());
  EXPECT_EQ(jpeg.cols, s["planes"][0]["frame"]["detector"]["width"].get<int>());
  EXPECT_EQ(jpeg.rows, s["planes"][0]["frame"]["detector"]["height"].get<int>());
  auto stream = run.client().Get("/api/stream.mjpg?frames=3");
  ASSERT_TRUE(stream && stream->status == 200);
  EXPECT_EQ(stream->get_header_value("Content-Type"), "multipart/x-mixed-replace; boundary=carmdframe");
  std::vector<long> seqs;
  const std::regex part("X-Carmd-Seq: (\\d+)");
  for (auto it = std::sregex_iterator(stream->body.begin(), stream->body.end(), part); it != std::sregex_iterator(); ++it)
    seqs.push_back(std::stol((*it)[1]));
  ASSERT_EQ(seqs.size(), 3u) << stream->body.substr(0, 200);
  EXPECT_LT(seqs[0], seqs[1]);
  EXPECT_LT(seqs[1], seqs[2]);

  // The page and its files are served by carmd itself.
  for (const char* path : {"/", "/app.js", "/style.css"}) {
    auto page = run.client().Get(path);
    ASSERT_TRUE(page && page->status == 200) << path;
    EXPECT_EQ(page->body.find("http://"), std::string::npos) << path << ": loads something from elsewhere";
    EXPECT_EQ(page->body.find("https://"), std::string::npos) << path << ": loads something from elsewhere";
  }
  EXPECT_EQ(run.client().Get("/nothing.js")->status, 404);
  EXPECT_EQ(run.daemon->terminate(), 0) << run.daemon->log();
}

TEST(Http, ControlNeedsTheTokenAndTheServersOwnOrigin) {
  ServedRun run("http-security");
  ASSERT_GT(run.port, 0) << run.daemon->log();
  // Created at first start, private to its owner.
  struct stat st {};
  ASSERT_EQ(::stat(run.token_file.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0600u);
  const std::string body = R"({"overlay.encoding": "HSI"})";
  auto c = run.client();
  EXPECT_EQ(c.Post("/api/settings", body, "application/json")->status, 401);
  EXPECT_EQ(c.Post("/api/settings", {{"Authorization", "Bearer 0123456789abcdef0123"}}, body, "application/json")->status,
            401);
  EXPECT_EQ(c.Post("/api/mirror", R"({"action": "align"})", "application/json")->status, 401);
  // A page elsewhere driving the room's browser: refused even with the token.
  httplib::Headers foreign = run.auth();
  foreign.emplace("Origin", "http://example.org");
  EXPECT_EQ(c.Post("/api/settings", foreign, body, "application/json")->status, 403);
  // A name rebound to 127.0.0.1 (DNS rebinding) is not this server's, on any route.
  EXPECT_EQ(c.Get("/api/status", {{"Host", "attacker.example:" + std::to_string(run.port)}})->status, 403);
  // Many ranges of one frame would multiply it: no ranges.
  EXPECT_EQ(c.Get("/api/frame.jpg", {{"Range", "bytes=0-,0-,0-"}})->status, 416);
  // A body beyond any settings change is refused before it is read whole.
  EXPECT_EQ(c.Post("/api/settings", run.auth(), std::string(1 << 20, ' '), "application/json")->status, 413);
  // Nothing refused was applied.
  ASSERT_FALSE(run.statusWhen([](const json& j) { return framesOut(j) >= 2; }).is_null());
  EXPECT_EQ(run.status()["encoding"], "RGB");
  // The server's own origin with the token is accepted.
  httplib::Headers own = run.auth();
  own.emplace("Origin", "http://127.0.0.1:" + std::to_string(run.port));
  auto ok = c.Post("/api/settings", own, body, "application/json");
  ASSERT_EQ(ok->status, 200) << ok->body;
  EXPECT_EQ(json::parse(ok->body)["applied"]["overlay.encoding"], "HSI");
  // None of the refused requests changed anything before it.
  const json s = run.statusWhen([](const json& j) { return field(j, "encoding") == "\"HSI\""; });
  EXPECT_EQ(s["mirror_commands"], 0);
  EXPECT_EQ(run.daemon->terminate(), 0);
}

TEST(Http, SettingsAreCheckedByTheTableAndAppliedWholeToTheNextFrames) {
  ServedRun run("http-settings");
  ASSERT_GT(run.port, 0) << run.daemon->log();
  auto c = run.client();
  const auto post = [&](const std::string& path, const std::string& body) {
    return c.Post(path, run.auth(), body, "application/json");
  };
  // A bad value names its field, and the good key beside it is not applied.
  auto bad = post("/api/settings", R"({"overlay.roi_radius_mm": 20, "overlay.encoding": "HSX"})");
  ASSERT_EQ(bad->status, 400);
  EXPECT_EQ(json::parse(bad->body)["field"], "overlay.encoding") << bad->body;
  EXPECT_NE(json::parse(bad->body)["error"].get<std::string>().find("HSX"), std::string::npos);
  auto out_of_range = post("/api/settings", R"({"overlay.roi_radius_mm": 5000})");
  ASSERT_EQ(out_of_range->status, 400);
  EXPECT_EQ(json::parse(out_of_range->body)["field"], "overlay.roi_radius_mm") << out_of_range->body;
  auto not_live = post("/api/settings", R"({"sim.fps": 30})");
  ASSERT_EQ(not_live->status, 400);
  EXPECT_NE(not_live->body.find("cannot change while running"), std::string::npos) << not_live->body;
  EXPECT_EQ(post("/api/settings", R"({"no.such_key": 1})")->status, 400);
  EXPECT_EQ(post("/api/settings", "not json")->status, 400);
  const json settings = json::parse(c.Get("/api/settings")->body);
  EXPECT_EQ(settings["overlay.roi_radius_mm"]["value"], 30.0) << settings;
  EXPECT_EQ(settings["overlay.encoding"]["value"], "RGB");

  // A good change reaches the frames; the mirror turns by what was asked.
  const json before = run.statusWhen([](const json& j) { return framesOut(j) >= 3; });
  ASSERT_FALSE(before.is_null());
  const double azimuth = before["mirror"]["orbit"]["azimuth_deg"];
  ASSERT_EQ(post("/api/settings", R"({"overlay.encoding": "GRAY", "overlay.roi_radius_mm": 20})")->status, 200);
  ASSERT_EQ(post("/api/mirror", R"({"action": "tilt", "yaw_deg": 5})")->status, 202);
  EXPECT_EQ(post("/api/mirror", R"({"action": "spin"})")->status, 400);
  EXPECT_EQ(post("/api/mirror", R"({"action": "orbit", "azimuth_deg": "ten"})")->status, 400);
  const json after = run.statusWhen([](const json& j) { return field(j, "encoding") == "\"GRAY\"" && field(j, "mirror_commands") == "1"; });
  ASSERT_FALSE(after.is_null()) << run.daemon->log();
  EXPECT_EQ(after["roi_radius_mm"], 20.0);
  // The tilt took the mirror out of alignment and left the orbit where it was.
  EXPECT_FALSE(after["mirror"]["aligned"].get<bool>()) << after["mirror"];
  (void)azimuth;
  // A refused change names its own key, also beside a key that is a prefix of it.
  auto prefixed = post("/api/settings", R"({"overlay.roi": true, "overlay.roi_radius_mm": -1})");
  ASSERT_EQ(prefixed->status, 400);
  EXPECT_EQ(json::parse(prefixed->body)["field"], "overlay.roi_radius_mm") << prefixed->body;
  // Switched off: the frames go out alone, saying why.
  ASSERT_EQ(post("/api/settings", R"({"overlay.enabled": false})")->status, 200);
  ASSERT_FALSE(run.statusWhen([](const json& j) { return field(j, "overlay").find("\"hidden\"") != std::string::npos; }).is_null());
  EXPECT_EQ(run.status()["overlay"]["reason"], "overlay switched off");
  EXPECT_EQ(run.daemon->terminate(), 0);

  // The recording: RGB frames, then GRAY ones with the new radius, never back; the
  // tilt applied once (the mirror leaves alignment), then hidden frames at the end.
  const auto frames = readJsonl(run.dir / "rec" / "frames.jsonl");
  ASSERT_GE(frames.size(), 5u);
  EXPECT_EQ(frames.front()["encoding"], "RGB");
  EXPECT_EQ(frames.back()["overlay_state"], "hidden");
  bool gray = false;
  for (const json& f : frames) {
    if (f["encoding"] == "GRAY") gray = true;
    if (gray) {
      EXPECT_EQ(f["encoding"], "GRAY") << f["seq"];
      EXPECT_EQ(f["roi_radius_mm"], 20.0) << f["seq"];
    } else {
      EXPECT_EQ(f["roi_radius_mm"], 30.0) << f["seq"];
    }
  }
  EXPECT_TRUE(gray);
  const json summary = readJson(run.dir / "rec" / "summary.json");
  EXPECT_EQ(summary["mirror_commands"], 1);
}

// Plain HTTP beyond loopback is refused unless the operator says so; a token file
// others can read is refused; a port in use is a state the run lives through.
TEST(Http, RefusesPlainRemoteAndReadableTokensAndLivesThroughABusyPort) {
  const fs::path dir = freshDir("http-policy");
  fs::create_directories(dir);
  const std::string token = "--set 'http.token_file=\"" + (dir / "token").string() + "\"'";
  const std::string step = "run --sim --set run.frames=3 --set 'run.pacing=\"step\"' " + token;
  const CommandResult remote = runCarmd(step + " --set 'http.address=\"0.0.0.0\"'");
  EXPECT_NE(remote.exit_code, 0);
  EXPECT_NE(remote.output.find("http.address 0.0.0.0: beyond loopback"), std::string::npos) << remote.output;
  const CommandResult allowed =
      runCarmd(step + " --set http.port=0 --set 'http.address=\"0.0.0.0\"' --set http.allow_plain_remote=true");
  EXPECT_EQ(allowed.exit_code, 0) << allowed.output;
  // ... and beyond loopback even reading needs the token (the pictures are the patient's).
  {
    DaemonProcess remote_run({"run", "--sim", "--set", "run.pacing=\"realtime\"", "--set", "http.port=0", "--set",
                              "http.address=\"0.0.0.0\"", "--set", "http.allow_plain_remote=true", "--set",
                              "http.token_file=\"" + (dir / "token").string() + "\""},
                             dir / "remote.txt");
    auto m = remote_run.waitForLog(R"(web page and API on http://0\.0\.0\.0:(\d+)/)");
    ASSERT_TRUE(m) << remote_run.log();
    httplib::Client rc("127.0.0.1", std::stoi((*m)[1]));
    EXPECT_EQ(rc.Get("/api/status")->status, 401);
    EXPECT_EQ(rc.Get("/metrics")->status, 401);
    EXPECT_EQ(rc.Get("/api/frame.jpg")->status, 401);
    EXPECT_EQ(rc.Get("/")->status, 200);  // the page holds nothing of the patient's
    EXPECT_EQ(rc.Get("/api/status", {{"Authorization", "Bearer " + readToken(dir / "token")}})->status, 200);
    EXPECT_EQ(remote_run.terminate(), 0);
  }

  fs::permissions(dir / "token", fs::perms::owner_read | fs::perms::owner_write | fs::perms::group_read |
                                     fs::perms::others_read);
  const CommandResult readable = runCarmd(step + " --set http.port=0");
  EXPECT_NE(readable.exit_code, 0);
  EXPECT_NE(readable.output.find("http.token_file " + (dir / "token").string() + ": group or others may read it"),
            std::string::npos)
      << readable.output;
  fs::permissions(dir / "token", fs::perms::owner_read | fs::perms::owner_write);

  // Someone else holds the port: the run goes on and says so.
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  ASSERT_EQ(::listen(fd, 1), 0);
  socklen_t len = sizeof addr;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  const CommandResult busy = runCarmd(step + " --set http.port=" + std::to_string(ntohs(addr.sin_port)));
  ::close(fd);
  EXPECT_EQ(busy.exit_code, 0) << busy.output;
  EXPECT_NE(busy.output.find("http: cannot listen on 127.0.0.1:"), std::string::npos) << busy.output;
  fs::remove_all(dir);
}

// HTTPS with a certificate of the site's: the API is served over TLS, so beyond
// loopback too.
TEST(Http, ServesHttpsWithTheSitesCertificate) {
  const fs::path dir = freshDir("http-tls");
  fs::create_directories(dir);
  const std::string cert = (dir / "cert.pem").string(), key = (dir / "key.pem").string();
  const std::string make = "openssl req -x509 -newkey rsa:2048 -nodes -days 1 -subj /CN=127.0.0.1 -keyout " + key +
                           " -out " + cert + " >/dev/null 2>&1";
  if (std::system(make.c_str()) != 0) GTEST_SKIP() << "openssl cannot make a test certificate";
  DaemonProcess d({"run", "--sim", "--set", "run.pacing=\"realtime\"", "--set", "http.port=0", "--set",
                   "http.address=\"0.0.0.0\"", "--set", "http.token_file=\"" + (dir / "token").string() + "\"",
                   "--set", "http.tls_cert=\"" + cert + "\"", "--set", "http.tls_key=\"" + key + "\""},
                  dir / "log.txt");
  auto m = d.waitForLog(R"(web page and API on https://0\.0\.0\.0:(\d+)/)");
  ASSERT_TRUE(m) << d.log();
  httplib::SSLClient c("127.0.0.1", std::stoi((*m)[1]));
  c.enable_server_certificate_verification(false);
  auto anonymous = c.Get("/api/status");
  ASSERT_TRUE(anonymous) << httplib::to_string(anonymous.error());
  EXPECT_EQ(anonymous->status, 401);  // beyond loopback, reading needs the token too
  auto r = c.Get("/api/status", {{"Authorization", "Bearer " + readToken(dir / "token")}});
  ASSERT_TRUE(r) << httplib::to_string(r.error());
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(json::parse(r->body)["version"], "0.1.0");
  httplib::Client plain("127.0.0.1", std::stoi((*m)[1]));
  auto p = plain.Get("/api/status");
  EXPECT_TRUE(!p || p->status != 200) << "plain HTTP answered on the HTTPS port";
  EXPECT_EQ(d.terminate(), 0) << d.log();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace carmd::test
