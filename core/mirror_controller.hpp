#pragma once
// Moves the virtual mirror from controller input (HID device or scripted sim):
// the mirror orbits the spot of interest in the frame of the current X-ray view
// and, unless the user tilted it, stays aligned to it (§2.2, §2.6).
#include <Eigen/Core>
#include <cstdint>
#include <string>

#include "core/geometry.hpp"
#include "core/mirror.hpp"
#include "core/options.hpp"
#include "core/time.hpp"

namespace carmd {

enum class DepthEncoding { RGB, RB, HSI, GRAY };
const char* toString(DepthEncoding e);
bool parseDepthEncoding(const std::string& name, DepthEncoding& out);

enum class MirrorAction : std::uint8_t {
  Orbit,         // a: azimuth delta (deg, about the view axis), b: elevation delta (deg, towards the source)
  Tilt,          // a, b: yaw / pitch of the face away from alignment (deg); clears `aligned`
  Distance,      // a: change of the mirror's distance from the spot of interest (mm)
  Resize,        // a: change of the half size (mm)
  SnapAlign,     // re-align to the spot of interest (drops any tilt)
  NextEncoding,  // cycle RGB -> RB -> HSI -> GRAY
  ToggleRoi,     // ROI sphere on/off
};
const char* toString(MirrorAction a);

// The one input event type every mirror controller produces.
struct MirrorInput {
  TimeNs t_ns = 0;
  MirrorAction action = MirrorAction::Orbit;
  double a = 0.0;
  double b = 0.0;
};

struct MirrorLimits {
  double min_distance_mm = 10.0;
  double max_distance_mm = 300.0;
  double min_half_size_mm = 5.0;
  double max_half_size_mm = 150.0;
  double max_elevation_deg = 75.0;
  double max_tilt_deg = 60.0;
};

struct MirrorState {
  // Orbit about the spot of interest in the view frame: azimuth in the plane through
  // the SOI parallel to the detector, from the image's right towards its up;
  // elevation out of that plane towards the source (along -beam).
  double azimuth_deg = 0.0;
  double elevation_deg = 0.0;
  double distance_mm = 60.0;
  double half_size_mm = 25.0;
  double tilt_yaw_deg = 0.0;
  double tilt_pitch_deg = 0.0;
  DepthEncoding encoding = DepthEncoding::RGB;
  bool roi_enabled = true;

  // Where the mirror starts ([mirror]); the tilt always starts aligned.
  template <class V>
  void visitFields(V& v) {
    v.field("distance_mm", distance_mm, "mirror centre to the spot of interest", Range{10, 300});
    v.field("half_size_mm", half_size_mm, "half the side of the square mirror, or the circle's radius", Range{5, 150});
    v.field("azimuth_deg", azimuth_deg, "start of the orbit about the view axis, from the image's right towards up",
            Range{-360, 360});
    v.field("elevation_deg", elevation_deg, "start elevation towards the source", Range{-75, 75});
  }
  // What the overlay starts with ([overlay]); the user's input toggles both.
  template <class V>
  void visitOverlayFields(V& v) {
    v.field("encoding", encoding, "colour depth encoding: \"RGB\", \"RB\", \"HSI\" or \"GRAY\" (Eq 9-11)",
            {{"RGB", DepthEncoding::RGB}, {"RB", DepthEncoding::RB}, {"HSI", DepthEncoding::HSI},
             {"GRAY", DepthEncoding::GRAY}});
    v.field("roi", roi_enabled, "ROI sphere about the spot of interest (§2.5)");
  }
};

// What the renderer and the recording need for one frame. The reflection is
// derived from the pose, never stored beside it, so that a mirror moved into
// another frame (patient <-> model) cannot carry the other frame's Eq 4 matrix.
struct MirrorFrame {
  MirrorPose pose;
  bool aligned = false;  // §2.2 holds: the mirrored SOI projects onto the mirror centre
  bool valid = false;    // the face is towards the source

  Eigen::Matrix4d M() const { return pose.reflection(); }  // Eq 4 for pose
  // The same mirror in another frame: `rigid` maps this frame's points into it.
  MirrorFrame movedBy(const Eigen::Matrix4d& rigid) const { return {rigidlyMoved(pose, rigid), aligned, valid}; }
};

class MirrorController {
 public:
  explicit MirrorController(MirrorState initial = {}, MirrorLimits limits = {});

  void apply(const MirrorInput& input);
  // The overlay's switches as a surface sets them (HID input toggles them by apply).
  void setEncoding(DepthEncoding encoding) { state_.encoding = encoding; }
  void setRoi(bool enabled) { state_.roi_enabled = enabled; }
  const MirrorState& state() const { return state_; }

  // Mirror centre on its orbit about `soi` for this view.
  Eigen::Vector3d orbitCenter(const CarmView& view, const Eigen::Vector3d& soi) const;
  // The mirror for this view and spot of interest.
  MirrorFrame frame(const CarmView& view, const Eigen::Vector3d& soi) const;

 private:
  MirrorState state_;
  MirrorLimits limits_;
};

}  // namespace carmd
