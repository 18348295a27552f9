// The fault soak's parts: its schedule, the simulated devices' faults, the recorder
// through a disk that refuses writes, and the judgement of a recording. (The soak
// itself runs as the ctest Soak.TwoMinutes, label e2e.)
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <deque>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>
#include <thread>

#include "core/geometry.hpp"
#include "daemon/recorder.hpp"
#include "sim/faults.hpp"
#include "soak/analysis.hpp"
#include "soak/schedule.hpp"

using namespace carmd;
namespace fs = std::filesystem;

namespace {

fs::path freshDir(const std::string& name) {
  const fs::path d = fs::temp_directory_path() / ("carmd-test-soak-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

// Frames at the given capture times, then the end of the stream.
class ListedFrames final : public Source<Frame> {
 public:
  explicit ListedFrames(std::vector<TimeNs> times) : times_(times.begin(), times.end()) {}
  std::string name() const override { return "listed"; }
  std::optional<Frame> next() override {
    if (times_.empty()) return std::nullopt;
    Frame f;
    f.image = GreyImage(16, 16, 8);
    for (std::size_t i = 0; i < f.image.pixels.size(); ++i) f.image.pixels[i] = static_cast<std::uint16_t>(i % 256);
    f.t_capture_ns = times_.front();
    f.sequence = sequence_++;
    times_.pop_front();
    return f;
  }
  void stop() override {}

 private:
  std::deque<TimeNs> times_;
  std::uint64_t sequence_ = 0;
};

constexpr TimeNs kMs = kNsPerMs;

}  // namespace

TEST(SoakSchedule, FaultsNeverOverlapLeaveAQuietGapAndComeInEveryKind) {
  for (std::uint64_t seed = 1; seed <= 40; ++seed) {
    soak::ScheduleParams p;
    p.seed = seed;
    p.start_ns = 1'000 * kNsPerS;
    p.end_ns = p.start_ns + 300 * kNsPerS;
    p.disk_full = seed % 2 == 0;
    const auto w = soak::makeSchedule(p);
    ASSERT_FALSE(w.empty());
    std::set<std::string> kinds;
    for (std::size_t i = 0; i < w.size(); ++i) {
      kinds.insert(w[i].kind);
      EXPECT_GE(w[i].start_ns, p.start_ns);
      EXPECT_LT(w[i].start_ns, w[i].end_ns);
      const auto it = std::find_if(soak::kFaultKinds.begin(), soak::kFaultKinds.end(),
                                   [&](const soak::FaultKind& k) { return k.name == w[i].kind; });
      ASSERT_NE(it, soak::kFaultKinds.end()) << w[i].kind;
      const double length_s = static_cast<double>(w[i].end_ns - w[i].start_ns) / kNsPerS;
      EXPECT_GE(length_s, it->min_s - 1e-9);
      EXPECT_LE(length_s, it->max_s + 1e-9);
      const TimeNs next = i + 1 < w.size() ? w[i + 1].start_ns : p.end_ns;
      EXPECT_GE(next - w[i].end_ns, static_cast<TimeNs>(p.min_gap_s * kNsPerS) - 1) << "seed " << seed << " fault " << i;
    }
    // 300 s hold every kind at least once (a bag of 13 or 14 takes ~80 s).
    EXPECT_EQ(kinds.size(), p.disk_full ? soak::kFaultKinds.size() : soak::kFaultKinds.size() - 1) << "seed " << seed;
    EXPECT_EQ(kinds.count("disk_full"), p.disk_full ? 1u : 0u);
    // The same seed, the same schedule.
    const auto again = soak::makeSchedule(p);
    ASSERT_EQ(again.size(), w.size());
    for (std::size_t i = 0; i < w.size(); ++i) {
      EXPECT_EQ(again[i].kind, w[i].kind);
      EXPECT_EQ(again[i].start_ns, w[i].start_ns);
      EXPECT_EQ(again[i].end_ns, w[i].end_ns);
    }
  }
}

TEST(FaultSchedule, SavedScheduleLoadsTheSameAndABadOneIsNamed) {
  const fs::path dir = freshDir("schedule");
  const sim::FaultSchedule s({{"hid_gone", 50, 60}, {"grabber_unplug", 10, 20}});
  s.save(dir / "f.json");
  const sim::FaultSchedule back = sim::FaultSchedule::load(dir / "f.json");
  ASSERT_EQ(back.windows().size(), 2u);
  EXPECT_EQ(back.windows()[0].kind, "grabber_unplug");  // by start
  EXPECT_EQ(back.windows()[1].end_ns, 60);
  EXPECT_NE(back.active("grabber_unplug", 10), nullptr);
  EXPECT_EQ(back.active("grabber_unplug", 20), nullptr);  // the end is outside
  EXPECT_EQ(back.active("hid_gone", 15), nullptr);
  EXPECT_NE(back.active("hid_gone", 59), nullptr);

  std::ofstream(dir / "bad.json") << R"({"faults": [{"kind": "hid_gone", "start_ns": 5, "end_ns": 1}]})";
  try {
    sim::FaultSchedule::load(dir / "bad.json");
    FAIL() << "a window that ends before it starts was taken";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("bad.json"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("faults[0]"), std::string::npos) << e.what();
  }
  fs::remove_all(dir);
}

TEST(FaultyFrameSource, AnUnpluggedGrabberIsLostThenReopensAndCorruptFramesAreMarked) {
  // Frames every 10 ms from t = 0 to 290 ms; unplugged [50, 100), stalled [150, 200)
  // (no signal after 20 ms without a frame), corrupt [250, 270).
  std::vector<TimeNs> times;
  for (int k = 0; k < 30; ++k) times.push_back(k * 10 * kMs);
  auto schedule = std::make_shared<const sim::FaultSchedule>(std::vector<sim::FaultWindow>{
      {"grabber_unplug", 50 * kMs, 100 * kMs}, {"grabber_stall", 150 * kMs, 200 * kMs},
      {"corrupt_frames", 250 * kMs, 270 * kMs}});
  sim::FaultyFrameSource source(std::make_unique<ListedFrames>(times), schedule, "grabber", 20 * kMs);
  EXPECT_EQ(source.status().state, DeviceState::Opening);

  std::vector<Frame> got;
  while (auto f = source.next()) {
    const DeviceStatus st = source.status();
    EXPECT_EQ(st.state, DeviceState::Running) << "a delivered frame means a running grabber";
    got.push_back(std::move(*f));
    if (got.back().t_capture_ns == 40 * kMs) {
      EXPECT_EQ(st.losses, 0u);
    }
    if (got.back().t_capture_ns == 100 * kMs) {
      EXPECT_EQ(st.losses, 1u);   // the unplug
      EXPECT_EQ(st.reopens, 1u);  // and its reopen
      EXPECT_EQ(st.last_error, "unplugged (fault schedule)");
    }
    if (got.back().t_capture_ns == 200 * kMs) {
      EXPECT_EQ(st.no_signals, 1u) << "the stall went no-signal";
    }
  }
  // 30 frames, 5 unplugged and 5 stalled never delivered, 2 corrupt.
  ASSERT_EQ(got.size(), 20u);
  for (const Frame& f : got) {
    EXPECT_FALSE(f.t_capture_ns >= 50 * kMs && f.t_capture_ns < 100 * kMs);
    EXPECT_FALSE(f.t_capture_ns >= 150 * kMs && f.t_capture_ns < 200 * kMs);
    EXPECT_EQ(f.corrupt, f.t_capture_ns >= 250 * kMs && f.t_capture_ns < 270 * kMs) << f.t_capture_ns;
  }
  const sim::FaultyFrameCounters c = source.counters();
  EXPECT_EQ(c.frames, 20u);
  EXPECT_EQ(c.lost, 10u);
  EXPECT_EQ(c.corrupt, 2u);
  EXPECT_EQ(source.status().state, DeviceState::Closed);
}

TEST(SoakJudgement, RecoveryIsTheFirstLiveFrameAfterTheFaultAndLiveOnStaleGeometryIsCaught) {
  soak::Truth truth;
  truth.P = makeCarmView(Angulation{}, Detector::centered(512, 512, 0.6)).P;
  truth.model_points = {{0, 0, 0}, {10, 0, 0}, {0, 10, 5}};
  // Frames every 10 ms, output 5 ms later; live except [100, 180) ms; one frame
  // at 300 ms shown live with an angulation 500 ms old, one at 400 ms drawn 10 mm off.
  std::vector<soak::SoakRecord> records;
  for (int k = 0; k < 50; ++k) {
    soak::SoakRecord r;
    r.t_capture_ns = k * 10 * kMs;
    r.t_output_ns = r.t_capture_ns + 5 * kMs;
    r.live = !(r.t_capture_ns >= 100 * kMs && r.t_capture_ns < 180 * kMs);
    r.angulation_t_ns = r.t_capture_ns - (k == 30 ? 500 : 10) * kMs;
    r.P = truth.P;
    if (k == 40) r.pose(0, 3) = 10.0;
    records.push_back(r);
  }
  const std::vector<sim::FaultWindow> schedule = {{"angulation_silence", 90 * kMs, 150 * kMs},
                                                  {"http_dead_clients", 250 * kMs, 260 * kMs}};
  const soak::Judgement j = soak::judge(records, schedule, truth, 200 * kMs, {{250 * kMs, 12.5}});
  ASSERT_EQ(j.faults.size(), 2u);
  // Live again with the frame captured at 180 ms, shown at 185: 35 ms after the end.
  ASSERT_TRUE(j.faults[0].recovery_ms.has_value());
  EXPECT_NEAR(*j.faults[0].recovery_ms, 35.0, 1e-9);
  EXPECT_NEAR(*j.faults[1].recovery_ms, 12.5, 1e-9);  // the client fault: the probe's
  EXPECT_NEAR(j.faults[0].max_output_gap_ms, 10.0, 1e-9);
  EXPECT_EQ(j.live_stale, 1u);
  EXPECT_EQ(j.live_wrong, 1u);
  EXPECT_EQ(j.live_corrupt, 0u);
  EXPECT_EQ(j.frames, 50u);

  // Live for one frame, then not again for one: recovered only from the frame after
  // that (ten live in a row), at 200 ms, shown at 205.
  std::vector<soak::SoakRecord> flicker = records;
  flicker[19].live = false;  // 190 ms
  const soak::Judgement fl = soak::judge(flicker, schedule, truth, 200 * kMs, {});
  ASSERT_TRUE(fl.faults[0].recovery_ms.has_value());
  EXPECT_NEAR(*fl.faults[0].recovery_ms, 55.0, 1e-9);

  // A fault that never recovers before the next one is reported as such.
  std::vector<soak::SoakRecord> dark = records;
  for (auto& r : dark) r.live = r.t_capture_ns < 100 * kMs;
  const soak::Judgement d = soak::judge(dark, schedule, truth, 200 * kMs, {});
  EXPECT_FALSE(d.faults[0].recovery_ms.has_value());
  const nlohmann::json report = soak::toJson(d, 1000.0);
  EXPECT_EQ(report["not_recovered"], 2);  // the silence, and the client fault without a probe
}

// The recorder through a disk that refuses writes (RLIMIT_FSIZE: writes past it fail
// with EFBIG, as they would with ENOSPC): the run goes on, the refused frames are
// counted, no half line is left, and recording resumes once writes fit again. In a
// child process, as the limit is the process's.
TEST(Recorder, AFullDiskIsAStateAndTheRecordingResumesWithEveryFrameAccountedFor) {
  const fs::path dir = freshDir("recorder");
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    int code = 0;
    auto check = [&code](bool ok, int bit) {
      if (!ok) code |= bit;
    };
    ::signal(SIGXFSZ, SIG_IGN);
    {
      Recorder recorder(dir / "rec", false, RecordOptions{.png_every = 1000});
      auto frame = [](std::uint64_t k) {
        FrameRecord r;
        r.seq = k;
        r.t_capture_ns = static_cast<TimeNs>(k) * 33 * kMs;
        return r;
      };
      auto waitWritten = [&](std::uint64_t n) {
        for (int i = 0; i < 2000; ++i) {
          const RecordCounters c = recorder.counters();
          if (c.recorded + c.unrecorded >= n) return;
          std::this_thread::sleep_for(std::chrono::milliseconds(5));
        }
      };
      const cv::Mat bgr(8, 8, CV_8UC3, cv::Scalar(1, 2, 3));
      for (std::uint64_t k = 0; k < 5; ++k) recorder.write(bgr.clone(), frame(k));
      waitWritten(5);
      check(recorder.status().state == DeviceState::Running, 1);
      // The disk is full: no file may grow.
      const auto size = static_cast<rlim_t>(fs::file_size(dir / "rec" / "frames.jsonl"));
      rlimit full{size, RLIM_INFINITY};
      ::setrlimit(RLIMIT_FSIZE, &full);
      for (std::uint64_t k = 5; k < 10; ++k) recorder.write(bgr.clone(), frame(k));
      waitWritten(10);
      const DeviceStatus lost = recorder.status();
      check(lost.state == DeviceState::Lost, 2);
      check(lost.last_error.find("frames.jsonl") != std::string::npos, 4);
      check(recorder.counters().unrecorded == 5, 8);
      // Space again.
      rlimit room{RLIM_INFINITY, RLIM_INFINITY};
      ::setrlimit(RLIMIT_FSIZE, &room);
      for (std::uint64_t k = 10; k < 15; ++k) recorder.write(bgr.clone(), frame(k));
      waitWritten(15);
      check(recorder.status().state == DeviceState::Running, 16);
      recorder.finish({{"frames_out", 15}});
    }
    // Every line whole; the summary counts what is and is not there.
    std::ifstream in(dir / "rec" / "frames.jsonl");
    std::string line;
    std::vector<std::uint64_t> seqs;
    while (std::getline(in, line)) {
      try {
        seqs.push_back(nlohmann::json::parse(line)["seq"].get<std::uint64_t>());
      } catch (...) {
        code |= 32;
      }
    }
    check(seqs == std::vector<std::uint64_t>{0, 1, 2, 3, 4, 10, 11, 12, 13, 14}, 64);
    std::ifstream s(dir / "rec" / "summary.json");
    const nlohmann::json summary = nlohmann::json::parse(s, nullptr, false);
    check(!summary.is_discarded() && summary["recording"]["recorded"] == 10 && summary["recording"]["unrecorded"] == 5 &&
              summary["recording"]["losses"] == 1,
          128);
    ::_exit(code);
  }
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFEXITED(status)) << "the child died of signal " << WTERMSIG(status);
  EXPECT_EQ(WEXITSTATUS(status), 0) << "failed checks (bits): 1 running before, 2 lost when full, 4 the error names "
                                       "frames.jsonl, 8 five unrecorded, 16 running after, 32 a half line, 64 the "
                                       "lines, 128 the summary's counters";
  fs::remove_all(dir);
}
