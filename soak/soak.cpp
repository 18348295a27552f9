#include "soak/soak.hpp"

#include <fcntl.h>
#include <signal.h>
#include <sys/mount.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <random>
#include <set>
#include <stdexcept>
#include <string_view>
#include <thread>

#include <spdlog/spdlog.h>

#include "core/geometry.hpp"
#include "core/time.hpp"
#include "daemon/config.hpp"
#include "drivers/angulation_protocol.hpp"
#include "drivers/angulation_sender.hpp"
#include "sim/faults.hpp"
#include "sim/scenario.hpp"
#include "soak/analysis.hpp"
#include "soak/clients.hpp"
#include "soak/schedule.hpp"

namespace carmd::soak {
namespace fs = std::filesystem;
namespace {

constexpr double kFps = 30.0;
constexpr double kCarmHz = 50.0;
constexpr std::size_t kMaxCrashes = 10;  // more: a run that cannot live, not a soak

void sleepUntil(TimeNs t) {
  const TimeNs left = t - monotonicNowNs();
  if (left > 0) std::this_thread::sleep_for(std::chrono::nanoseconds(left));
}

// The run's resident memory (kB) and open descriptors, from /proc.
struct Usage {
  double rss_mb = 0.0;
  std::size_t fds = 0;
};
std::optional<Usage> usageOf(pid_t pid) {
  std::ifstream status("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  Usage u;
  bool rss = false;
  while (std::getline(status, line))
    if (line.starts_with("VmRSS:")) {
      u.rss_mb = std::stod(line.substr(6)) / 1024.0;
      rss = true;
    }
  if (!rss) return std::nullopt;
  std::error_code ec;
  for (auto it = fs::directory_iterator("/proc/" + std::to_string(pid) + "/fd", ec); !ec && it != fs::directory_iterator();
       it.increment(ec))
    ++u.fds;
  return u;
}

// One `carmd run` process, its output in `log`.
struct Child {
  pid_t pid = -1;
  fs::path record_dir;
  fs::path log;
  TimeNs started_ns = 0;
};

Child spawn(const std::string& carmd, const fs::path& config, const std::vector<std::string>& sets,
            const fs::path& record_dir, const fs::path& log) {
  std::vector<std::string> args = {carmd, "--log-level", "warn", "run", "--sim", "--config", config.string(),
                                   "--record", record_dir.string(), "--overwrite"};
  for (const std::string& s : sets) args.insert(args.end(), {"--set", s});
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const int out = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (out < 0) throw std::runtime_error(log.string() + ": " + std::strerror(errno));
  const pid_t pid = ::fork();
  if (pid < 0) throw std::runtime_error(std::string("fork: ") + std::strerror(errno));
  if (pid == 0) {
    ::dup2(out, STDOUT_FILENO);
    ::dup2(out, STDERR_FILENO);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  ::close(out);
  return {pid, record_dir, log, monotonicNowNs()};
}

// How a run ended: its exit code, or the signal that ended it (negative).
int waitFor(pid_t pid, std::chrono::seconds limit) {
  const TimeNs deadline = monotonicNowNs() + std::chrono::duration_cast<std::chrono::nanoseconds>(limit).count();
  int status = 0;
  while (monotonicNowNs() < deadline) {
    const pid_t r = ::waitpid(pid, &status, WNOHANG);
    if (r == pid) return WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ::kill(pid, SIGKILL);
  ::waitpid(pid, &status, 0);
  return -SIGKILL;
}

// The C-arm: the start angulation at 50 Hz over UDP, as the schedule's link and
// registration faults bend it.
void sendAngulation(std::uint16_t port, const Angulation& truth, const std::vector<sim::FaultWindow>& schedule,
                    TimeNs end_ns, std::uint64_t seed, const std::atomic<bool>& stop) {
  drivers::UdpAngulationSender sender("127.0.0.1", port);
  const sim::FaultSchedule faults(schedule);
  std::mt19937_64 rng(seed * 31 + 7);
  const TimeNs period = periodFromRateNs(kCarmHz);
  std::vector<std::vector<std::uint8_t>> sent;  // the last second's frames, to send again out of order
  for (TimeNs t = monotonicNowNs(); !stop && t < end_ns; t += period) {
    sleepUntil(t);
    const auto us = static_cast<std::uint64_t>(t / 1000);
    try {
      if (faults.active("angulation_silence", t)) continue;
      if (faults.active("angulation_garbage", t)) {
        std::vector<std::uint8_t> noise(1 + rng() % 200);
        for (auto& b : noise) b = static_cast<std::uint8_t>(rng());
        if (noise.size() > 2 && rng() % 2) noise[0] = 0xA5, noise[1] = 0x5A;  // looks like a frame's start
        sender.sendBytes(noise);
        continue;
      }
      if (faults.active("angulation_out_of_order", t)) {
        if (!sent.empty()) sender.sendBytes(sent[rng() % sent.size()]);
        continue;
      }
      Angulation a = truth;
      if (faults.active("angulation_out_of_range", t)) a.secondary_deg = 100.0 + static_cast<double>(rng() % 60);
      if (faults.active("registration_divergence", t)) a.primary_deg += 8.0;
      drivers::AngulationSample s{sender.nextSequence(), us, a, true};
      const std::vector<std::uint8_t> frame = drivers::encodeSampleFrame(s);
      sender.sendBytes(frame);
      if (!faults.active("angulation_out_of_range", t) && !faults.active("registration_divergence", t)) {
        sent.push_back(frame);
        if (sent.size() > static_cast<std::size_t>(kCarmHz)) sent.erase(sent.begin());
      }
    } catch (const std::exception& e) {
      spdlog::warn("soak: angulation send: {}", e.what());
    }
  }
}

// The soak's faults on the servers and the disk, each from its start to its end, then
// the probe that says when the server answers again.
struct ClientFaults {
  std::uint16_t http_port = 0, igtl_port = 0;
  fs::path disk;  // the recording's filesystem ("": no disk faults)
  std::mutex mutex;
  std::map<TimeNs, double> probes;  // by the fault's start
  std::uint64_t made = 0;

  void run(const std::vector<sim::FaultWindow>& schedule, const std::atomic<bool>& stop) {
    for (const sim::FaultWindow& w : schedule) {
      const bool client = w.kind.starts_with("http_") || w.kind.starts_with("igtl_");
      if (!client && w.kind != "disk_full") continue;
      sleepUntil(w.start_ns);
      if (stop) return;
      const std::optional<double> probe = make(w);
      std::lock_guard lock(mutex);
      ++made;
      if (probe) probes[w.start_ns] = *probe;
    }
  }

  std::optional<double> make(const sim::FaultWindow& w) {
    std::vector<Connection> held;
    auto hold = [&](std::uint16_t port, int n, const std::string& first_bytes) {
      for (int i = 0; i < n; ++i) {
        Connection c(port);
        if (!first_bytes.empty()) c.send(first_bytes);
        held.push_back(std::move(c));
      }
    };
    if (w.kind == "http_slow_clients") {
      // Slow readers of the MJPEG stream (never read), and requests that come a byte at a time.
      hold(http_port, 2, "GET /api/stream.mjpg HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
      hold(http_port, 4, "");
      const std::string request = "GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\n";
      for (std::size_t k = 0; monotonicNowNs() < w.end_ns; ++k) {
        for (std::size_t c = 2; c < held.size(); ++c) held[c].send(std::string(1, request[k % request.size()]));
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
      }
    } else if (w.kind == "http_dead_clients") {
      hold(http_port, 16, "");
    } else if (w.kind == "igtl_slow_clients") {
      hold(igtl_port, 3, "");  // streamed to on connect, never read: the server's queues fill
    } else if (w.kind == "igtl_dead_clients") {
      hold(igtl_port, 3, std::string(20, '\0'));  // a third of a header, then nothing
    } else if (w.kind == "disk_full") {
      return fillDisk(w);
    }
    sleepUntil(w.end_ns);
    held.clear();  // the fault ends: its connections close
    const auto limit = std::chrono::milliseconds(5000);
    return w.kind.starts_with("http_") ? probeHttpMs(http_port, limit) : probeIgtlMs(igtl_port, limit);
  }

  // Fills the recording's filesystem to the last byte until the fault's end, then frees it.
  std::optional<double> fillDisk(const sim::FaultWindow& w) {
    if (disk.empty()) return std::nullopt;
    const fs::path filler = disk / "filler";
    {
      std::ofstream out(filler, std::ios::binary | std::ios::trunc);
      const std::string block(1 << 20, '\0');
      while (out.write(block.data(), static_cast<std::streamsize>(block.size()))) {
      }
    }
    // What the recorder's writes left free is taken as it frees (a PNG removed...).
    while (monotonicNowNs() < w.end_ns) {
      std::ofstream out(filler, std::ios::binary | std::ios::app);
      const std::string block(64 << 10, '\0');
      while (out.write(block.data(), static_cast<std::streamsize>(block.size()))) {
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    std::error_code ec;
    fs::remove(filler, ec);
    return std::nullopt;  // the recording's recovery is judged from the records
  }
};

// The recording's own filesystem: a tmpfs of `mib` where the soak may mount one (root).
fs::path mountDisk(const fs::path& dir, std::uint64_t mib, std::string& why_not) {
  fs::create_directories(dir);
  if (::geteuid() != 0) {
    why_not = "not root: no tmpfs of its own to fill (the recording is in the work directory)";
    return {};
  }
  const std::string data = "size=" + std::to_string(mib) + "m,mode=0755";
  if (::mount("tmpfs", dir.c_str(), "tmpfs", MS_NOSUID | MS_NODEV, data.c_str()) != 0) {
    why_not = std::string("mount tmpfs: ") + std::strerror(errno);
    return {};
  }
  return dir;
}

std::string configText(std::uint64_t seed, std::uint16_t udp, std::uint16_t http, std::uint16_t igtl,
                       const fs::path& schedule, double png_every) {
  return fmt::format(R"([run]
pacing = "realtime"
[detector]
width = 512
height = 512
pixel_spacing_mm = [0.6, 0.6]
[sim]
seed = {}
fps = {}
volume_dim = 128
voxel_mm = 1.0
[sim.devices]
faults = "{}"
carm_link = true
[carm]
update_hz = {}
[input]
angulation = "udp"
[input.udp]
port = {}
[http]
enabled = true
port = {}
[igtl]
enabled = true
port = {}
client_timeout_s = 2.0
[record]
png_every = {}
)",
                     seed, kFps, schedule.string(), kCarmHz, udp, http, igtl, png_every);
}

}  // namespace

nlohmann::json runSoak(const SoakOptions& options) {
  if (options.minutes <= 0) throw std::runtime_error("soak: --minutes must be positive");
  const TimeNs t_begin = monotonicNowNs();
  fs::path work = options.work_dir;
  bool remove_work = false;
  if (work.empty()) {
    std::string tmpl = (fs::temp_directory_path() / "carmd-soak-XXXXXX").string();
    if (!::mkdtemp(tmpl.data())) throw std::runtime_error(std::string("soak: mkdtemp: ") + std::strerror(errno));
    work = tmpl;
    remove_work = !options.keep;
  }
  fs::create_directories(work);
  const double seconds = options.minutes * 60.0;
  // About 4 KB per frame's record, a PNG (~0.3 MB) every 10 s, with room to spare.
  const auto disk_mib = static_cast<std::uint64_t>(64 + seconds * kFps * 4.0 / 1024.0 * 1.5 + seconds / 10 * 0.5);
  std::string no_disk;
  const fs::path disk = mountDisk(work / "disk", disk_mib, no_disk);
  struct Unmount {
    fs::path dir;
    void now() {
      if (!dir.empty()) ::umount2(dir.c_str(), MNT_DETACH);
      dir.clear();
    }
    ~Unmount() { now(); }
  } unmount{disk};
  const fs::path rec_root = disk.empty() ? work / "disk" : disk;

  const std::uint16_t udp = freePort(true), http = freePort(false), igtl = freePort(false);
  const fs::path schedule_path = work / "faults.json";
  const fs::path config_path = work / "soak.toml";
  {
    std::ofstream out(config_path);
    out << configText(options.seed, udp, http, igtl, schedule_path, 10 * kFps);
  }
  std::vector<std::pair<std::string, std::string>> overrides;
  for (const std::string& set : options.sets) {
    const auto eq = set.find('=');
    if (eq == std::string::npos || eq == 0) throw std::runtime_error("soak: --set " + set + ": expected section.key=value");
    overrides.emplace_back(set.substr(0, eq), set.substr(eq + 1));
  }
  const Config config = loadConfig(config_path.string(), overrides);

  // Ground truth: the simulator's view and model (its pose is the identity).
  const sim::Scenario scenario = sim::buildScenario(config.sim, -config.angulation.table_mm);
  Truth truth;
  truth.P = makeCarmView(config.angulation, config.detector).P;
  const std::size_t stride = std::max<std::size_t>(1, scenario.model.points.size() / 400);
  for (std::size_t i = 0; i < scenario.model.points.size(); i += stride) truth.model_points.push_back(scenario.model.points[i]);

  // The schedule: faults from the end of the warm-up to 5 s before the end.
  const TimeNs t0 = monotonicNowNs() + static_cast<TimeNs>(options.warmup_s * kNsPerS);
  const TimeNs t_end = monotonicNowNs() + static_cast<TimeNs>(seconds * kNsPerS);
  ScheduleParams sp;
  sp.seed = options.seed;
  sp.start_ns = t0;
  sp.end_ns = t_end - 5 * kNsPerS;
  sp.disk_full = !disk.empty();
  const std::vector<sim::FaultWindow> schedule = makeSchedule(sp);
  sim::FaultSchedule(schedule).save(schedule_path);
  // Memory and files are compared from the end of the first round of faults (every
  // kind once), so what each fault's first occurrence allocates for good (a thread's
  // arena, a client queue's high-water mark) is in the baseline, and growth after it
  // is what repeats.
  TimeNs t_baseline = t0;
  {
    std::set<std::string> seen;
    for (const sim::FaultWindow& w : schedule) {
      seen.insert(w.kind);
      if (seen.size() == (sp.disk_full ? kFaultKinds.size() : kFaultKinds.size() - 1)) {
        t_baseline = w.end_ns + 2 * kNsPerS;
        break;
      }
    }
  }
  spdlog::info("soak: {} faults over {:.0f} s after a {:.0f} s warm-up; run config {}", schedule.size(),
               seconds - options.warmup_s, options.warmup_s, config_path.string());

  // The run, restarted whenever it dies before the end (each death is a crash).
  std::vector<Child> children;
  std::vector<nlohmann::json> crashes;
  children.push_back(spawn(options.carmd, config_path, options.sets, rec_root / "rec-0", work / "run-0.log"));
  std::atomic<bool> stop{false};
  // The soak's own threads: an error in one ends it (logged), never the process; both
  // are stopped and joined however this function is left.
  const auto guarded = [](const char* what, auto body) {
    return [what, body] {
      try {
        body();
      } catch (const std::exception& e) {
        spdlog::error("soak: {}: {}", what, e.what());
      }
    };
  };
  ClientFaults clients;
  clients.http_port = http;
  clients.igtl_port = igtl;
  clients.disk = disk;
  struct Threads {
    std::atomic<bool>& stop;
    std::vector<std::thread> threads;
    void join() {
      stop = true;
      for (std::thread& t : threads)
        if (t.joinable()) t.join();
    }
    ~Threads() { join(); }
  } threads{stop, {}};
  threads.threads.emplace_back(guarded("the C-arm", [&] {
    sendAngulation(udp, config.angulation, schedule, t_end, options.seed, stop);
  }));
  threads.threads.emplace_back(guarded("the clients", [&] { clients.run(schedule, stop); }));

  std::optional<double> up_ms;
  std::optional<Usage> base, last;
  double rss_max = 0.0;
  nlohmann::json rss_series = nlohmann::json::array();  // [s, MB, files] every 10 s
  TimeNs next_sample = t_begin;
  while (monotonicNowNs() < t_end) {
    std::this_thread::sleep_for(std::chrono::milliseconds(250));
    Child& c = children.back();
    int status = 0;
    if (::waitpid(c.pid, &status, WNOHANG) == c.pid) {
      const int code = WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
      crashes.push_back({{"at_s", static_cast<double>(monotonicNowNs() - t_begin) / kNsPerS},
                         {"exit", code},
                         {"log", c.log.string()}});
      if (crashes.size() > kMaxCrashes) {
        spdlog::error("soak: the run died {} times; the soak stops ({})", crashes.size(), c.log.string());
        break;
      }
      spdlog::error("soak: the run died ({}); restarting it", code);
      const std::string n = std::to_string(children.size());
      children.push_back(spawn(options.carmd, config_path, options.sets, rec_root / ("rec-" + n), work / ("run-" + n + ".log")));
      base.reset();  // another process: a new baseline
      continue;
    }
    if (!up_ms && probeHttpMs(http, std::chrono::milliseconds(200)))
      up_ms = static_cast<double>(monotonicNowNs() - c.started_ns) / kNsPerMs;
    if (auto u = usageOf(c.pid)) {
      rss_max = std::max(rss_max, u->rss_mb);
      if (!base && monotonicNowNs() >= t_baseline) base = u;
      last = u;
      if (monotonicNowNs() >= next_sample) {
        rss_series.push_back({std::round(static_cast<double>(monotonicNowNs() - t_begin) / kNsPerS), u->rss_mb, u->fds});
        next_sample += 10 * kNsPerS;
      }
    }
  }
  threads.join();
  // The end: measured after the last fault's quiet time, before the stop.
  // The end (unless the soak gave up on a run that kept dying: it is gone already).
  int exit_code = crashes.size() > kMaxCrashes ? crashes.back()["exit"].get<int>() : 0;
  if (crashes.size() <= kMaxCrashes) {
    if (auto u = usageOf(children.back().pid)) last = u;
    ::kill(children.back().pid, SIGTERM);
    exit_code = waitFor(children.back().pid, std::chrono::seconds(120));
  }

  // The recordings, in order: records judged together, frames counted per run.
  std::vector<SoakRecord> records;
  std::uint64_t produced = 0, recorded = 0, unrecorded = 0;
  nlohmann::json runs = nlohmann::json::array();
  for (const Child& c : children) {
    nlohmann::json run = {{"record_dir", c.record_dir.string()}, {"log", c.log.string()}};
    std::vector<SoakRecord> r;
    if (fs::exists(c.record_dir / "frames.jsonl")) r = readRecords(c.record_dir / "frames.jsonl");
    run["records"] = r.size();
    records.insert(records.end(), r.begin(), r.end());
    std::ifstream in(c.record_dir / "summary.json");
    if (in) {
      const nlohmann::json s = nlohmann::json::parse(in);
      const std::uint64_t out = s.value("frames_out", 0ull);
      const nlohmann::json rec = s.value("recording", nlohmann::json::object());
      produced += out;
      recorded += rec.value("recorded", 0ull);
      unrecorded += rec.value("unrecorded", 0ull);
      run["frames_out"] = out;
      run["recording"] = rec;
      run["frames_dropped"] = s.value("dropped", 0ull);
      run["overlay_states"] = s.value("overlay_states", nlohmann::json::object());
      run["devices"] = s.value("devices", nlohmann::json::object());
    } else {
      run["summary"] = "none (the run did not end by itself)";
    }
    runs.push_back(run);
  }
  std::sort(records.begin(), records.end(),
            [](const SoakRecord& a, const SoakRecord& b) { return a.t_capture_ns < b.t_capture_ns; });
  std::map<TimeNs, double> probes;
  {
    std::lock_guard lock(clients.mutex);
    probes = clients.probes;
  }
  const Judgement j = judge(records, schedule, truth, config.carm.staleAfterNs(), probes);
  nlohmann::json faults = toJson(j, options.max_recovery_ms);

  const double rss_growth = base && last ? last->rss_mb - base->rss_mb : 0.0;
  const long fd_growth = base && last ? static_cast<long>(last->fds) - static_cast<long>(base->fds) : 0;
  const bool accounted = produced == recorded + unrecorded && recorded == records.size();
  nlohmann::json report = {
      {"minutes", options.minutes},
      {"seed", options.seed},
      {"fps", kFps},
      {"work_dir", work.string()},
      {"run_up_ms", up_ms ? nlohmann::json(*up_ms) : nlohmann::json(nullptr)},
      {"crashes", crashes.size()},
      {"crash_list", crashes},
      {"exit_code", exit_code},
      {"faults", faults},
      {"disk_full", disk.empty() ? nlohmann::json(no_disk) : nlohmann::json(fmt::format("tmpfs of {} MiB", disk_mib))},
      {"baseline_s", static_cast<double>(t_baseline - t_begin) / kNsPerS},
      {"rss_mb", {{"baseline", base ? base->rss_mb : 0.0}, {"end", last ? last->rss_mb : 0.0},
                  {"growth", rss_growth}, {"max", rss_max}, {"every_10_s", rss_series}}},
      {"open_files", {{"baseline", base ? base->fds : 0}, {"end", last ? last->fds : 0}, {"growth", fd_growth}}},
      {"frames", {{"produced", produced}, {"recorded", recorded}, {"unrecorded", unrecorded},
                  {"records_read", records.size()}, {"accounted", accounted}}},
      {"runs", runs},
  };
  std::vector<std::string> failed;
  if (!crashes.empty()) failed.push_back("crashes");
  if (exit_code != 0) failed.push_back("the run's exit at the end: " + std::to_string(exit_code));
  if (faults["recovery_ms_max"].get<double>() > options.max_recovery_ms || faults["not_recovered"].get<std::uint64_t>() > 0)
    failed.push_back("recovery");
  if (j.live_stale + j.live_corrupt + j.live_wrong > 0) failed.push_back("live on stale, corrupt or wrong geometry");
  // Under AddressSanitizer RSS is not the daemon's memory: its allocator keeps freed
  // blocks in quarantine (up to 256 MB) to catch use after free, so RSS climbs for a
  // while without a leak. Leaks are LeakSanitizer's to report there; growth is shown,
  // not judged.
#if defined(CARMD_SANITIZE_BUILD)
  constexpr bool kJudgeRss = std::string_view(CARMD_SANITIZE_BUILD).find("address") == std::string_view::npos;
#else
  constexpr bool kJudgeRss = true;
#endif
  report["rss_mb"]["judged"] = kJudgeRss;
  if (!base || (kJudgeRss && rss_growth > options.max_rss_growth_mb)) failed.push_back("memory growth");
  if (fd_growth > 0) failed.push_back("open files growth");
  if (!accounted) failed.push_back("frames not accounted for");
  if (schedule.empty()) failed.push_back("no faults (too short a soak)");
  report["failed"] = failed;
  report["pass"] = failed.empty();
  report["wall_s"] = static_cast<double>(monotonicNowNs() - t_begin) / kNsPerS;
  if (!remove_work && !disk.empty()) {
    // Kept: the recordings move off the soak's tmpfs before it goes.
    for (const Child& c : children) {
      std::error_code ec;
      fs::copy(c.record_dir, work / c.record_dir.filename(), fs::copy_options::recursive, ec);
      if (ec) spdlog::warn("soak: keeping {}: {}", c.record_dir.string(), ec.message());
    }
    for (auto& run : report["runs"]) run["record_dir"] = (work / fs::path(run["record_dir"].get<std::string>()).filename()).string();
  }
  if (remove_work) {
    unmount.now();
    std::error_code ec;
    fs::remove_all(work, ec);
    report["work_dir"] = "removed (--keep keeps it)";
  }
  return report;
}

}  // namespace carmd::soak
