#pragma once
// Turns one plane's captured frame into its output frame, in steps that each read
// on their own: the angulation valid at its capture time decides the geometry and
// the safety state; the registration (which the frame loop asks for, jointly for
// the planes of a biplane system) gives the pose; the mirror is the one the loop
// steers; the 3D layer (or the CPU centerlines) and the annotations are drawn; the
// frame's record is filled.
//
// Frames: the mirror, the spot of interest and every annotation are computed in
// the patient frame (LPS). Only the 3D layer is rendered in the model's frame
// (the volume stays where it was scanned): its camera and mirror are the patient
// ones moved by the inverse pose, and the mirror it shows is moved back by the
// pose. MirrorFrame derives its reflection from its pose, so no quantity of one
// frame can be paired with another's.
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/mailbox.hpp"
#include "core/mirror_controller.hpp"
#include "core/vessel_model.hpp"
#include "daemon/config.hpp"
#include "daemon/frame_record.hpp"
#include "registration/registration.hpp"
#include "registration/tracker.hpp"
#include "render/cpu_overlay.hpp"
#include "render/layer_renderer.hpp"

namespace carmd {

// The 3D layer's scene for a view, the mirror's current state and the spot of
// interest (one place for both the live compositor and `carmd render`).
Scene sceneFrom(const Config& config, const CarmView& view, const MirrorState& state, const MirrorFrame& mirror,
                const Eigen::Vector3d& soi);

struct OutputFrame {
  cv::Mat bgr;
  FrameRecord record;  // one line of frames.jsonl, once the pipeline stamps t_output_ns
};

class Compositor {
 public:
  // The geometry of a frame: its view from the angulation valid at capture, and
  // whether the overlay may be live.
  struct Geometry {
    std::optional<CarmView> view;
    OverlayState state = OverlayState::Hidden;
    std::string reason;
    // Set when the angulation changed faster than a C-arm moves, with no motion
    // reported, since the previous frame's (a glitch of the link or the sensors): the
    // pose fitted before it is no evidence for this view. Why, or "".
    std::string jump;
  };

  // One plane's compositor. `detector`: that plane's. `mirror`: the one mirror every
  // plane shows (the frame loop applies its input). `renderer`: this plane's 3D
  // layer service, or null for the CPU centerline overlay. `wait_for_layer`: step
  // mode waits for the layer of each frame's scene, so runs are deterministic; real
  // time never waits and uses the newest layer. `soi` is in the model's frame.
  // `plane`: "A" or "B" on a biplane system (in the banner and the record), else "".
  Compositor(const Config& config, const Detector& detector, const VesselModel& model, Eigen::Vector3d soi,
             double soi_radius_mm, const MirrorController& mirror, LayerRenderer* renderer = nullptr,
             bool wait_for_layer = false, std::string plane = {});

  // `angulation` is the sample valid at the frame's capture time, if any. `t_now_ns`
  // is when the frame is composed: a frame older than the stale limit is not live.
  // Called once per frame, in order: every sample is watched for jumps, live or not.
  Geometry judgeGeometry(const Frame& frame, const std::optional<Timed<Angulation>>& angulation, TimeNs t_now_ns);
  // The output frame, drawn with `registration` (the pose of this instant, from the
  // tracker or the machine) and the mirror as it now stands.
  OutputFrame compose(const Frame& frame, const std::optional<Timed<Angulation>>& angulation,
                      const Geometry& geometry, const TrackedRegistration& registration);

  // Moves the spot of interest (model frame): the mirror orbits it, the ROI is about it.
  void setSpotOfInterest(const Eigen::Vector3d& soi_model_mm) { soi_ = soi_model_mm; }

 private:
  // What the 3D layer step drew.
  struct LayerOutcome {
    bool drawn = false;
    LayerRecord record;
    std::optional<MirrorFrame> shown_mirror;  // the mirror the picture shows (patient frame)
  };

  LayerOutcome drawLayer(cv::Mat& bgr, const Geometry& geometry, const Eigen::Matrix4d& pose,
                         const std::optional<MirrorFrame>& mirror);
  OverlayAnnotations drawAnnotations(cv::Mat& bgr, const FrameRecord& record, const LayerOutcome& layer) const;
  DrawSettings drawSettings() const;
  // Why a frame whose geometry is live must not be shown live for its registration
  // ("": it may): an angulation that jumped (a glitch, not a move), or tracking that
  // gave its pose up, until two agreeing fits after it confirm the geometry; or a
  // refined pose the newest attempts keep failing to confirm.
  std::string registrationDoubt(const Frame& frame, const Geometry& geometry,
                                const TrackedRegistration& registration);
  // The Geometry::jump of a sample against the previous frame's ("" when none).
  std::string watchForJump(const std::optional<Timed<Angulation>>& angulation);

  const Config& config_;
  Detector detector_;
  const VesselModel& model_;
  Eigen::Vector3d soi_;
  double soi_radius_mm_;
  const MirrorController& mirror_;
  LayerRenderer* renderer_;
  bool wait_for_layer_;
  std::string plane_;
  std::optional<Timed<Angulation>> last_sample_;  // the angulation of the previous frame
  TimeNs lost_t_ns_ = -1;  // since when the geometry is not trusted (-1: it is)
  std::string lost_;       // why: an unannounced angulation jump, the tracker giving its pose up
  InstrumentTracker instrument_;  // the tip, frame to frame
};

}  // namespace carmd
