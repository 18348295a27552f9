#pragma once
// Per-frame registration on a worker thread: each new frame (its view from the
// angulation valid at capture) is refined from the last accepted pose; on a biplane
// system the two planes' frames paired in time are refined jointly (one pose
// explains both, and the second view observes the depth the first cannot); the frame
// path only hands frames over and reads the newest result, so it never waits
// (step mode may wait for a frame's own result to stay deterministic). Frames
// without enough vessel signal are skipped. A failed refinement never replaces
// the pose: the last accepted one (or the machine pose) stays, and the result
// says so.
#include <Eigen/Core>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/options.hpp"
#include "core/vessel_model.hpp"
#include "core/worker.hpp"
#include "registration/refine.hpp"
#include "registration/registration.hpp"
#include "registration/vessel_features.hpp"

namespace carmd {

struct TrackerParams {
  // Depth held to the machine pose's within ~2 mm: a single view sees depth only as
  // a 0.13 %/mm change of magnification, so per-frame noise would otherwise move it.
  RefineParams refine = [] {
    RefineParams p;
    p.depth_sigma_mm = 2.0;
    return p;
  }();
  FeatureParams features;
  // Frames whose centreline pixels are fewer than this fraction of the field are
  // not contrast-filled enough to refine on (skipped, counted).
  double min_vessel_fraction = 2e-3;
  // An accepted pose further than this from the machine pose is a drift, not a
  // registration: treated as failed.
  double max_from_machine_deg = 15.0;
  double max_from_machine_mm = 30.0;
  // Between two refined poses a frame or two apart the patient moves little: a step
  // further than this from the last accepted pose is a fit to something else (noise
  // ridges, a C-arm angulation that is wrong), not motion: treated as failed.
  double max_step_deg = 2.0;
  double max_step_mm = 5.0;
  // After this many failed attempts in a row, the last accepted pose is given up and
  // tracking starts again from the machine pose (which the step limit does not bind).
  int fall_back_after_failures = 2;
  // A refinement the gate refuses is retried by a local search around the last pose
  // (recoverNear: a few hundred orientations at their best in-plane shift, ~0.1-0.3 s
  // on the worker; the frame path never waits).
  bool recover = true;

  // The configured part ([registration]).
  template <class V>
  void visitFields(V& v) {
    v.field("min_vessel_fraction", min_vessel_fraction,
            "frames with fewer centreline pixels (fraction of the field) are skipped", Range{0, 1});
    v.field("max_from_machine_deg", max_from_machine_deg,
            "an accepted pose further from the machine pose than this is a drift: rejected", Range{0, 90});
    v.field("max_from_machine_mm", max_from_machine_mm, "", Range{0, 500});
    v.field("max_step_deg", max_step_deg,
            "a refined pose this far from the last accepted one (a frame or two before) is not motion: rejected",
            Range{0, 90});
    v.field("max_step_mm", max_step_mm, "", Range{0, 500});
    v.field("fall_back_after_failures", fall_back_after_failures,
            "failed attempts in a row after which tracking restarts from the machine pose", Range{1, 1000});
    v.field("recover", recover, "a refused refinement is retried by a local search around the last pose");
  }
};

struct TrackerStats {
  std::uint64_t submitted = 0;
  std::uint64_t superseded = 0;  // replaced by a newer frame before the worker took it
  std::uint64_t skipped = 0;     // not enough vessel signal
  std::uint64_t refined = 0;     // refinements run
  std::uint64_t accepted = 0;    // Ok or Weak
  std::uint64_t failed = 0;
  std::uint64_t fall_backs = 0;  // restarts from the machine pose after failures in a row
  std::uint64_t restarts = 0;    // restarts from the machine pose the frame path asked for
};

// What the overlay of a frame uses.
struct TrackedRegistration {
  RegistrationRecord shown;        // the pose drawn: newest accepted result, else the machine pose
  RegistrationRecord last_attempt;  // the newest refinement (Machine when none yet), its reason if it failed
  // The pose drawn was accepted within the step limit of the refined pose before it:
  // two fits agree. False for the machine pose and for a first fit from it.
  bool confirmed = false;
  double refine_ms = 0.0;          // of the last attempt, features included
  TimeNs t_done_ns = 0;            // when the last attempt finished
  int views = 0;                   // planes the last attempt was refined on (0: none yet)
  std::uint64_t processed = 0;     // frames the worker has finished (refined or skipped)
  TimeNs t_last_processed_ns = 0;  // capture time of the newest frame the worker finished
};

class RegistrationTracker {
 public:
  // `model` must outlive the tracker. `machine_pose`: model -> patient from the
  // stored registration, the start and the fallback.
  RegistrationTracker(const VesselModel& model, const Eigen::Matrix4d& machine_pose, TrackerParams params = {});
  ~RegistrationTracker();
  RegistrationTracker(const RegistrationTracker&) = delete;
  RegistrationTracker& operator=(const RegistrationTracker&) = delete;

  // One plane's frame and its view, for a joint refinement.
  struct Shot {
    const Frame& frame;
    const CarmView& view;
  };
  // Never blocks on the worker: a job still waiting is replaced (counted). Several
  // shots (the planes of a biplane system, paired in time) are refined jointly; the
  // first one's capture time names the job (waitFor). Planes without enough vessel
  // signal are left out; a job with none left is skipped.
  void submit(std::span<const Shot> shots);
  void submit(const Frame& frame, const CarmView& view);
  // The geometry changed in a way no motion explains (an angulation that jumped): the
  // pose fitted before it is no evidence for the frames captured from t_capture_ns on,
  // so their refinement starts from the machine pose, as after failures in a row but
  // without spending them. Call before submitting that frame. Never blocks.
  void restartFromMachine(TimeNs t_capture_ns, std::string reason);
  TrackedRegistration latest() const;
  // Waits until the frame captured at t_frame_ns (or a later one) has been processed.
  std::optional<TrackedRegistration> waitFor(TimeNs t_frame_ns, std::chrono::milliseconds timeout) const;
  TrackerStats stats() const;

 private:
  struct Job {
    struct Plane {
      GreyImage image;
      CarmView view;
    };
    std::vector<Plane> planes;
    TimeNs t_capture_ns = 0;
  };
  TrackedRegistration work(const Job& job);
  RegistrationRecord process(const Job& job, const Eigen::Matrix4d& start, double& refine_ms, int& views);
  // Gives the pose drawn up for the machine pose (the worker thread's).
  void restartShown(std::string reason);

  const VesselModel& model_;
  const Eigen::Matrix4d machine_pose_;
  TrackerParams params_;

  TrackedRegistration last_;  // the worker thread's own copy of what it published
  int failures_in_a_row_ = 0;  // the worker thread's
  TimeNs restarted_for_ns_ = -1;  // the worker thread's: the restart request it has done
  std::mutex restart_mutex_;
  TimeNs restart_from_ns_ = -1;  // the newest request: frames captured from then on
  std::string restart_reason_;
  std::atomic<std::uint64_t> skipped_{0}, refined_{0}, accepted_{0}, failed_{0}, fall_backs_{0}, restarts_{0};
  Worker<Job, TrackedRegistration> worker_;  // last: starts once everything above exists
};

}  // namespace carmd
