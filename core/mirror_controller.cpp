#include "core/mirror_controller.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numbers>

namespace carmd {
namespace {
double radians(double deg) { return deg * std::numbers::pi / 180.0; }
}  // namespace

const char* toString(DepthEncoding e) {
  switch (e) {
    case DepthEncoding::RGB: return "RGB";
    case DepthEncoding::RB: return "RB";
    case DepthEncoding::HSI: return "HSI";
    case DepthEncoding::GRAY: return "GRAY";
  }
  return "?";
}

bool parseDepthEncoding(const std::string& name, DepthEncoding& out) {
  for (auto e : {DepthEncoding::RGB, DepthEncoding::RB, DepthEncoding::HSI, DepthEncoding::GRAY}) {
    if (name == toString(e)) {
      out = e;
      return true;
    }
  }
  return false;
}

const char* toString(MirrorAction a) {
  switch (a) {
    case MirrorAction::Orbit: return "orbit";
    case MirrorAction::Tilt: return "tilt";
    case MirrorAction::Distance: return "distance";
    case MirrorAction::Resize: return "resize";
    case MirrorAction::SnapAlign: return "snap_align";
    case MirrorAction::NextEncoding: return "next_encoding";
    case MirrorAction::ToggleRoi: return "toggle_roi";
  }
  return "?";
}

MirrorController::MirrorController(MirrorState initial, MirrorLimits limits) : state_(initial), limits_(limits) {}

void MirrorController::apply(const MirrorInput& in) {
  if (!std::isfinite(in.a) || !std::isfinite(in.b)) return;  // garbage from a device: ignore
  switch (in.action) {
    case MirrorAction::Orbit:
      state_.azimuth_deg = std::remainder(state_.azimuth_deg + in.a, 360.0);
      state_.elevation_deg =
          std::clamp(state_.elevation_deg + in.b, -limits_.max_elevation_deg, limits_.max_elevation_deg);
      break;
    case MirrorAction::Tilt:
      state_.tilt_yaw_deg = std::clamp(state_.tilt_yaw_deg + in.a, -limits_.max_tilt_deg, limits_.max_tilt_deg);
      state_.tilt_pitch_deg =
          std::clamp(state_.tilt_pitch_deg + in.b, -limits_.max_tilt_deg, limits_.max_tilt_deg);
      break;
    case MirrorAction::Distance:
      state_.distance_mm =
          std::clamp(state_.distance_mm + in.a, limits_.min_distance_mm, limits_.max_distance_mm);
      break;
    case MirrorAction::Resize:
      state_.half_size_mm =
          std::clamp(state_.half_size_mm + in.a, limits_.min_half_size_mm, limits_.max_half_size_mm);
      break;
    case MirrorAction::SnapAlign:
      state_.tilt_yaw_deg = 0.0;
      state_.tilt_pitch_deg = 0.0;
      break;
    case MirrorAction::NextEncoding:
      state_.encoding = static_cast<DepthEncoding>((static_cast<int>(state_.encoding) + 1) % 4);
      break;
    case MirrorAction::ToggleRoi:
      state_.roi_enabled = !state_.roi_enabled;
      break;
  }
}

Eigen::Vector3d MirrorController::orbitCenter(const CarmView& view, const Eigen::Vector3d& soi) const {
  const Eigen::Vector3d right = view.u;
  const Eigen::Vector3d up = -view.v;
  const Eigen::Vector3d towards_source = -view.beam;
  const double az = radians(state_.azimuth_deg);
  const double el = radians(state_.elevation_deg);
  const Eigen::Vector3d dir =
      std::cos(el) * (std::cos(az) * right + std::sin(az) * up) + std::sin(el) * towards_source;
  return soi + state_.distance_mm * dir;
}

MirrorFrame MirrorController::frame(const CarmView& view, const Eigen::Vector3d& soi) const {
  MirrorFrame out;
  const Eigen::Vector3d c = orbitCenter(view, soi);
  const auto n_aligned = alignedNormal(c, soi, view.source);
  // Without a valid alignment, face the source straight on.
  const Eigen::Vector3d n0 = n_aligned ? *n_aligned : (view.source - c).normalized();
  const Eigen::Vector2d half(state_.half_size_mm, state_.half_size_mm);
  MirrorPose pose = MirrorPose::facing(c, n0, -view.v, half);

  const bool tilted = state_.tilt_yaw_deg != 0.0 || state_.tilt_pitch_deg != 0.0;
  if (tilted) {
    const Eigen::Matrix3d tilt =
        (Eigen::AngleAxisd(radians(state_.tilt_yaw_deg), pose.axes.col(1)) *
         Eigen::AngleAxisd(radians(state_.tilt_pitch_deg), pose.axes.col(2)))
            .toRotationMatrix();
    pose.axes = tilt * pose.axes;
  }
  out.pose = pose;
  out.valid = facesSource(c, pose.normal(), view.source);
  out.aligned = n_aligned.has_value() && !tilted && out.valid;
  return out;
}

}  // namespace carmd
