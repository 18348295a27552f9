#include "registration/tracker.hpp"

#include "registration/global_search.hpp"

#include <Eigen/Geometry>
#include <cmath>
#include <numbers>
#include <sstream>

namespace carmd {
namespace {

double msBetween(TimeNs a, TimeNs b) { return static_cast<double>(b - a) / kNsPerMs; }

// Rotation angle (deg) and translation of the model centroid (mm) between two poses.
std::pair<double, double> poseDistance(const Eigen::Matrix4d& a, const Eigen::Matrix4d& b, const Eigen::Vector3d& c) {
  const Eigen::Matrix3d dR = a.topLeftCorner<3, 3>().transpose() * b.topLeftCorner<3, 3>();
  const double deg = Eigen::AngleAxisd(dR).angle() * 180.0 / std::numbers::pi;
  const Eigen::Vector3d pa = a.topLeftCorner<3, 3>() * c + a.topRightCorner<3, 1>();
  const Eigen::Vector3d pb = b.topLeftCorner<3, 3>() * c + b.topRightCorner<3, 1>();
  return {deg, (pa - pb).norm()};
}

}  // namespace

RegistrationTracker::RegistrationTracker(const VesselModel& model, const Eigen::Matrix4d& machine_pose,
                                         TrackerParams params)
    : model_(model), machine_pose_(machine_pose), params_(std::move(params)),
      worker_({}, [&] {
        TrackedRegistration first;
        first.shown = machineRegistration(machine_pose, 0);
        first.last_attempt = first.shown;
        return first;
      }()) {
  // One view cannot see depth: hold it to the machine pose's, not to the last
  // frame's, or it random-walks along the beam from frame to frame.
  if (!params_.refine.depth_anchor_pose) params_.refine.depth_anchor_pose = machine_pose_;
  last_ = *worker_.latest();
  worker_.start({.handle = [this](Job& job, std::uint64_t) -> std::optional<TrackedRegistration> { return work(job); }});
}

RegistrationTracker::~RegistrationTracker() { worker_.stop(); }

void RegistrationTracker::submit(std::span<const Shot> shots) {
  if (shots.empty()) return;
  Job job;
  job.t_capture_ns = shots.front().frame.t_capture_ns;
  for (const Shot& s : shots) job.planes.push_back({s.frame.image, s.view});
  worker_.submit(std::move(job));
}

void RegistrationTracker::submit(const Frame& frame, const CarmView& view) {
  const Shot shot{frame, view};
  submit(std::span<const Shot>(&shot, 1));
}

void RegistrationTracker::restartFromMachine(TimeNs t_capture_ns, std::string reason) {
  const std::lock_guard lock(restart_mutex_);
  restart_from_ns_ = std::max(restart_from_ns_, t_capture_ns);
  restart_reason_ = std::move(reason);
}

TrackedRegistration RegistrationTracker::latest() const { return *worker_.latest(); }

std::optional<TrackedRegistration> RegistrationTracker::waitFor(TimeNs t_frame_ns,
                                                                std::chrono::milliseconds timeout) const {
  return worker_.waitUntil(
      [t_frame_ns](const std::optional<TrackedRegistration>& r) {
        return r->processed > 0 && r->t_last_processed_ns >= t_frame_ns;
      },
      timeout);
}

TrackerStats RegistrationTracker::stats() const {
  const WorkerCounters c = worker_.counters();
  return {c.submitted,      c.superseded,    skipped_.load(),    refined_.load(),
          accepted_.load(), failed_.load(), fall_backs_.load(), restarts_.load()};
}

void RegistrationTracker::restartShown(std::string reason) {
  RegistrationRecord machine;
  machine.pose = machine_pose_;
  machine.t_frame_ns = 0;  // confirmed on no frame
  machine.reason = std::move(reason);
  last_.shown = std::move(machine);
  last_.confirmed = false;
  failures_in_a_row_ = 0;
}

TrackedRegistration RegistrationTracker::work(const Job& job) {
  // A restart asked for this frame or an earlier one (a request for a later frame
  // waits: this frame was captured before the geometry changed).
  {
    const std::lock_guard lock(restart_mutex_);
    if (restart_from_ns_ > restarted_for_ns_ && job.t_capture_ns >= restart_from_ns_) {
      restarted_for_ns_ = restart_from_ns_;
      if (last_.shown.status != RegistrationStatus::Machine) {
        restartShown("tracking restarted from the machine pose: " + restart_reason_);
        ++restarts_;
      }
    }
  }
  // Warm start from the last accepted pose.
  double refine_ms = 0.0;
  int views = 0;
  RegistrationRecord attempt = process(job, last_.shown.pose, refine_ms, views);
  ++last_.processed;
  last_.t_last_processed_ns = job.t_capture_ns;
  if (views == 0) {
    ++skipped_;
  } else {
    ++refined_;
    last_.last_attempt = attempt;
    last_.views = views;
    last_.refine_ms = refine_ms;
    last_.t_done_ns = monotonicNowNs();
    if (attempt.status == RegistrationStatus::Ok || attempt.status == RegistrationStatus::Weak) {
      ++accepted_;
      // A fit from a refined pose passed the step limit (process): the two agree.
      last_.confirmed = last_.shown.status != RegistrationStatus::Machine;
      last_.shown = attempt;
      failures_in_a_row_ = 0;
    } else {
      ++failed_;
      // The image keeps disagreeing with the pose drawn: give it up for the machine
      // pose, from which the next attempts start (and which the step limit does not bind).
      if (++failures_in_a_row_ >= params_.fall_back_after_failures && last_.shown.status != RegistrationStatus::Machine) {
        restartShown("tracking restarted from the machine pose after " + std::to_string(failures_in_a_row_) +
                     " failed attempts in a row");
        ++fall_backs_;
      }
    }
  }
  return last_;
}

RegistrationRecord RegistrationTracker::process(const Job& job, const Eigen::Matrix4d& start, double& refine_ms,
                                                int& views) {
  const TimeNs t0 = monotonicNowNs();
  std::vector<RegistrationView> filled;
  for (const Job::Plane& plane : job.planes) {
    FeatureMaps maps = computeFeatureMaps(plane.image, params_.features);
    if (maps.vessel_fraction >= params_.min_vessel_fraction) filled.push_back({plane.view, std::move(maps)});
  }
  // Of several planes, one whose frame cannot confirm any pose (its centreline mostly
  // noise) is left out, so the other registers alone; a plane alone stays, to say why.
  if (filled.size() > 1) {
    std::vector<RegistrationView> confirmable;
    for (RegistrationView& rv : filled)
      if (chanceInlierFraction(rv.maps, params_.refine.inlier_px) <= params_.refine.max_chance_inlier_fraction)
        confirmable.push_back(std::move(rv));
    if (!confirmable.empty()) filled = std::move(confirmable);
  }
  views = static_cast<int>(filled.size());
  if (filled.empty()) return {};
  // One plane: the depth prior holds the depth. Two planes at an angle observe it.
  // A refused refinement is retried by a local search around the last pose.
  RegistrationRecord rec = params_.recover ? recoverNear(model_, filled, start, params_.refine).record
                                           : refineViews(model_, filled, start, params_.refine).record;
  rec.t_frame_ns = job.t_capture_ns;
  refine_ms = msBetween(t0, monotonicNowNs());
  // An accepted fit too far from a reference pose is refused, the pose left at `start`.
  const auto refuseIfFar = [&](const Eigen::Matrix4d& from, double max_deg, double max_mm, const char* what) {
    const auto [deg, mm] = poseDistance(from, rec.pose, model_.centroid());
    if (deg <= max_deg && mm <= max_mm) return false;
    std::ostringstream os;
    os << what << " by " << deg << " deg, " << mm << " mm";
    rec.status = RegistrationStatus::Failed;
    rec.reason = os.str();
    rec.pose = start;
    return true;
  };
  if (rec.status == RegistrationStatus::Ok || rec.status == RegistrationStatus::Weak) {
    if (!refuseIfFar(machine_pose_, params_.max_from_machine_deg, params_.max_from_machine_mm,
                     "drifted from the machine pose") &&
        last_.shown.status != RegistrationStatus::Machine)
      refuseIfFar(start, params_.max_step_deg, params_.max_step_mm, "jumped from the last accepted pose");
  }
  return rec;
}

}  // namespace carmd
