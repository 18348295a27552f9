#pragma once
// Turns one captured frame into one output frame: the angulation valid at its
// capture time decides the geometry and the safety state, the mirror follows
// its input, the overlay is drawn, and the frame's JSON record is built.
#include <nlohmann/json.hpp>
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
  std::uint64_t seq = 0;
  TimeNs t_capture_ns = 0;
  TimeNs t_output_ns = 0;
  OverlayState state = OverlayState::Hidden;
  nlohmann::json record;  // one line of frames.jsonl, less t_output_ns
};

class Compositor {
 public:
  // `renderer`: the 3D layer service, or null for the CPU centerline overlay.
  // `wait_for_layer`: step mode waits for the layer of each frame's scene, so runs
  // are deterministic; real time never waits and uses the newest layer.
  // `soi` is in the model's frame. `tracker`: per-frame registration, or null for
  // the machine-based pose alone (`machine_pose`, model -> patient).
  Compositor(const Config& config, const VesselModel& model, Eigen::Vector3d soi, double soi_radius_mm = 0.0,
             LayerRenderer* renderer = nullptr, bool wait_for_layer = false, RegistrationTracker* tracker = nullptr,
             const Eigen::Matrix4d& machine_pose = Eigen::Matrix4d::Identity());

  // `angulation` is the sample valid at the frame's capture time, if any.
  // `inputs` are the mirror events stamped up to that time. `t_now_ns` is when the
  // frame is composed: a frame older than the stale limit is not shown as live.
  OutputFrame compose(const Frame& frame, const std::optional<Timed<Angulation>>& angulation,
                      const std::vector<MirrorInput>& inputs, TimeNs t_now_ns);

  const MirrorController& mirror() const { return mirror_; }

 private:
  struct Geometry {
    std::optional<CarmView> view;
    OverlayState state = OverlayState::Hidden;
    std::string reason;
  };
  Geometry judgeGeometry(const Frame& frame, const std::optional<Timed<Angulation>>& angulation,
                         TimeNs t_now_ns) const;

  const Config& config_;
  const VesselModel& model_;
  Eigen::Vector3d soi_;
  double soi_radius_mm_;
  MirrorController mirror_;
  TrackedRegistration registrationFor(const Frame& frame, const Geometry& geometry);

  LayerRenderer* renderer_;
  bool wait_for_layer_;
  RegistrationTracker* tracker_;
  Eigen::Matrix4d machine_pose_;
};

}  // namespace carmd
