#include "registration/tracker.hpp"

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
    : model_(model), machine_pose_(machine_pose), params_(std::move(params)) {
  // One view cannot see depth: hold it to the machine pose's, not to the last
  // frame's, or it random-walks along the beam from frame to frame.
  if (!params_.refine.depth_anchor_pose) params_.refine.depth_anchor_pose = machine_pose_;
  latest_.shown = machineRegistration(machine_pose_, 0);
  latest_.last_attempt = latest_.shown;
  worker_ = std::thread([this] { work(); });
}

RegistrationTracker::~RegistrationTracker() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
  }
  changed_.notify_all();
  if (worker_.joinable()) worker_.join();
}

void RegistrationTracker::submit(const Frame& frame, const CarmView& view) {
  {
    std::lock_guard lock(mutex_);
    ++stats_.submitted;
    if (pending_) ++stats_.superseded;
    pending_ = Job{frame.image, frame.t_capture_ns, view};
  }
  changed_.notify_all();
}

TrackedRegistration RegistrationTracker::latest() const {
  std::lock_guard lock(mutex_);
  return latest_;
}

std::optional<TrackedRegistration> RegistrationTracker::waitFor(TimeNs t_frame_ns,
                                                                std::chrono::milliseconds timeout) const {
  std::unique_lock lock(mutex_);
  const bool done = changed_.wait_for(lock, timeout, [&] {
    return (latest_.processed > 0 && latest_.t_last_processed_ns >= t_frame_ns) || stopping_;
  });
  if (!done || latest_.t_last_processed_ns < t_frame_ns) return std::nullopt;
  return latest_;
}

TrackerStats RegistrationTracker::stats() const {
  std::lock_guard lock(mutex_);
  return stats_;
}

void RegistrationTracker::work() {
  for (;;) {
    Job job;
    Eigen::Matrix4d start;
    {
      std::unique_lock lock(mutex_);
      changed_.wait(lock, [&] { return stopping_ || pending_.has_value(); });
      if (stopping_) return;
      job = std::move(*pending_);
      pending_.reset();
      start = latest_.shown.pose;  // warm start from the last accepted pose
    }
    double refine_ms = 0.0;
    bool skipped = false;
    RegistrationRecord attempt = process(job, start, refine_ms, skipped);
    {
      std::lock_guard lock(mutex_);
      ++latest_.processed;
      latest_.t_last_processed_ns = job.t_capture_ns;
      if (skipped) {
        ++stats_.skipped;
      } else {
        ++stats_.refined;
        latest_.last_attempt = attempt;
        latest_.refine_ms = refine_ms;
        latest_.t_done_ns = monotonicNowNs();
        if (attempt.status == RegistrationStatus::Ok || attempt.status == RegistrationStatus::Weak) {
          ++stats_.accepted;
          latest_.shown = attempt;
        } else {
          ++stats_.failed;
        }
      }
    }
    changed_.notify_all();
  }
}

RegistrationRecord RegistrationTracker::process(const Job& job, const Eigen::Matrix4d& start, double& refine_ms,
                                                bool& skipped) {
  const TimeNs t0 = monotonicNowNs();
  const FeatureMaps maps = computeFeatureMaps(job.image, params_.features);
  if (maps.vessel_fraction < params_.min_vessel_fraction) {
    skipped = true;
    return {};
  }
  RegistrationRecord rec = refineSingleView(model_, job.view, maps, start, params_.refine);
  rec.t_frame_ns = job.t_capture_ns;
  refine_ms = msBetween(t0, monotonicNowNs());
  if (rec.status == RegistrationStatus::Ok || rec.status == RegistrationStatus::Weak) {
    const auto [deg, mm] = poseDistance(machine_pose_, rec.pose, model_.centroid());
    if (deg > params_.max_from_machine_deg || mm > params_.max_from_machine_mm) {
      std::ostringstream os;
      os << "drifted from the machine pose by " << deg << " deg, " << mm << " mm";
      rec.status = RegistrationStatus::Failed;
      rec.reason = os.str();
      rec.pose = start;
    }
  }
  return rec;
}

}  // namespace carmd
