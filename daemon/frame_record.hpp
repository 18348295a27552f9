#pragma once
// The record of one output frame: one line of frames.jsonl. Filled along the
// frame's way (the compositor, the pipeline when the frame leaves, the recorder
// when it names the PNG) and serialised once, by toJson. Everything a record
// says is in patient coordinates (LPS mm) unless its name says otherwise.
#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/mailbox.hpp"
#include "core/mirror_controller.hpp"
#include "registration/instrument.hpp"
#include "registration/tracker.hpp"
#include "render/cpu_overlay.hpp"

namespace carmd {

// Which 3D layer the picture shows: the GL ray caster's (which version, how old),
// or the CPU centerlines (and why).
struct LayerRecord {
  bool gl = false;
  std::uint64_t version = 0;
  bool current = false;  // the layer of this frame's own scene
  double render_ms = 0.0;
  std::optional<Eigen::Vector3d> mirror_center_mm;  // the mirror the layer shows (patient frame), if any
  std::string reason;  // cpu: why no GL layer ("" when none was asked for)
};

// The settings the picture was drawn with.
struct DrawSettings {
  DepthEncoding encoding = DepthEncoding::RGB;
  bool occlusive = true;
  double occlusion_w = 0.0;
  bool roi_enabled = true;
  double roi_radius_mm = 0.0;
  bool mirror_circle = false;
  double mirror_half_size_mm = 0.0;
  double mirror_rim_mm = 0.0;
};

struct FrameRecord {
  // Biplane runs: the plane ("A", "B") and the other plane's frame this one was
  // paired with in time (registered jointly), if any. Empty for a single plane.
  std::string plane;
  std::optional<std::uint64_t> paired_seq;
  std::uint64_t seq = 0;
  TimeNs t_capture_ns = 0;
  TimeNs t_output_ns = 0;  // set when the frame leaves the pipeline
  std::optional<Timed<Angulation>> angulation;  // the sample valid at capture
  Detector detector;
  int bits = 0;
  std::optional<CarmView> view;      // P and the source; none when hidden
  std::optional<MirrorFrame> mirror;  // this frame's mirror, patient frame
  MirrorState mirror_state;          // its orbit
  Eigen::Vector3d soi_mm = Eigen::Vector3d::Zero();
  Eigen::Vector3d soi_model_mm = Eigen::Vector3d::Zero();
  LayerRecord layer;
  DrawSettings settings;
  OverlayState state = OverlayState::Hidden;
  std::string reason;
  TrackedRegistration registration;  // the pose drawn and the newest attempt
  bool tracking = false;
  std::size_t inputs_applied = 0;
  // The live instrument's tip ([instrument] enabled): where it was found, where it lies
  // on the model (tracked), or why it is lost.
  std::optional<InstrumentRecord> instrument;
  OverlayAnnotations annotations;  // where the pointers and the mirror outline were drawn
  std::string png;                 // the recording's file, relative to its directory
};

// The newest registration attempt failed: the pose drawn is an older one.
bool registrationAttemptFailed(const FrameRecord& record);

nlohmann::json toJson(const FrameRecord& record);

}  // namespace carmd
