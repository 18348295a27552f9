#pragma once
// A recorded XA run played back as the frame grabber and the C-arm interface it
// came from: frames at their recorded times (FrameTime / FrameTimeVector), each
// frame's angulation just before it, both on a Pacer (real time, or a StepClock
// for deterministic bench runs). The run itself is shared, not copied.
#include <memory>
#include <optional>
#include <string>

#include "core/image.hpp"
#include "core/mailbox.hpp"
#include "core/pacer.hpp"
#include "core/source.hpp"
#include "drivers/replay_time.hpp"
#include "drivers/xa_run.hpp"

namespace carmd::drivers {

// replayTime of the run's frames.
inline TimeNs replayTime(const XaRun& run, std::uint64_t k) { return replayTime(run.frame_offsets_ns, k); }

// How the two runs of a biplane pair line up in time: plane B's first frame plays
// b_after_a_ns after plane A's (negative: before). From the acquisition start times
// when both files have them and the runs overlap in time (one acquisition); else
// the first frames together. `how` says which, and why.
struct RunPairing {
  TimeNs b_after_a_ns = 0;
  std::string how;
};
RunPairing pairRuns(const XaRun& a, const XaRun& b);

class XaReplayFrameSource final : public Source<Frame>, private PacedSource {
 public:
  // `frames`: total frames to play (wraps around the run); 0: the run once. The
  // run starts `offset_ns` after the pacer's origin (a biplane pair's later run).
  XaReplayFrameSource(std::shared_ptr<const XaRun> run, Pacer& pacer, std::uint64_t frames = 0,
                      TimeNs offset_ns = 0);
  std::string name() const override { return "xa-replay:" + run_->path; }
  std::optional<Frame> next() override;
  void stop() override { pacer_.stop(); }

 private:
  std::shared_ptr<const XaRun> run_;
  std::uint64_t total_;
  TimeNs offset_ns_;
  std::uint64_t k_ = 0;
};

class XaReplayAngulationSource final : public Source<Timed<Angulation>>, private PacedSource {
 public:
  // Each frame's angulation is published kAngulationLeadNs before the frame (and
  // stamped then), so a consumer that reads the sample valid at capture time finds it.
  XaReplayAngulationSource(std::shared_ptr<const XaRun> run, Pacer& pacer, std::uint64_t frames = 0,
                           TimeNs offset_ns = 0);
  std::string name() const override { return "xa-replay-angulation:" + run_->path; }
  std::optional<Timed<Angulation>> next() override;
  void stop() override { pacer_.stop(); }

 private:
  std::shared_ptr<const XaRun> run_;
  std::uint64_t total_;
  TimeNs offset_ns_;
  std::uint64_t k_ = 0;
};

}  // namespace carmd::drivers
