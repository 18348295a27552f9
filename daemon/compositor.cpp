#include "daemon/compositor.hpp"

#include <Eigen/LU>
#include <nlohmann/json.hpp>

#include "daemon/json_eigen.hpp"

namespace carmd {

using nlohmann::json;

Scene sceneFrom(const Config& c, const CarmView& view, const MirrorState& ms, const MirrorFrame& mirror,
                const Eigen::Vector3d& soi) {
  Scene scene{view, c.render, c.mirror_look};
  RenderSettings& s = scene.settings;
  s.encoding = ms.encoding;
  s.roi_enabled = ms.roi_enabled;
  s.roi_center = soi;  // the mirror's ROI defines the overlay's (§2.5)
  scene.mirror.enabled = c.overlay_style.mirror_enabled && mirror.valid;
  scene.mirror.pose = mirror.pose;
  return scene;
}

Compositor::Compositor(const Config& config, const VesselModel& model, Eigen::Vector3d soi, double soi_radius_mm,
                       LayerRenderer* renderer, bool wait_for_layer, RegistrationTracker* tracker,
                       const Eigen::Matrix4d& machine_pose)
    : config_(config),
      model_(model),
      soi_(std::move(soi)),
      soi_radius_mm_(soi_radius_mm),
      mirror_(config.mirror),
      renderer_(renderer),
      wait_for_layer_(wait_for_layer),
      tracker_(tracker),
      machine_pose_(machine_pose) {}

Compositor::Geometry Compositor::judgeGeometry(const Frame& frame, const std::optional<Timed<Angulation>>& angulation,
                                               TimeNs t_now_ns) const {
  Geometry g;
  if (frame.corrupt) {
    g.reason = "corrupt frame";
    return g;
  }
  if (!angulation) {
    g.reason = "no angulation";
    return g;
  }
  try {
    g.view = makeCarmView(angulation->value, config_.detector);
  } catch (const GeometryError& e) {
    g.reason = std::string("invalid angulation: ") + e.what();
    return g;
  }
  const double age_ms = static_cast<double>(frame.t_capture_ns - angulation->t_ns) / kNsPerMs;
  const double late_ms = static_cast<double>(t_now_ns - frame.t_capture_ns) / kNsPerMs;
  if (angulation->value.moving) {
    g.state = OverlayState::Stale;
    g.reason = "C-arm moving";
  } else if (age_ms > config_.carm.stale_after_ms) {
    g.state = OverlayState::Stale;
    g.reason = "angulation " + std::to_string(static_cast<long>(age_ms)) + " ms old";
  } else if (late_ms > config_.carm.stale_after_ms) {
    g.state = OverlayState::Stale;
    g.reason = "frame " + std::to_string(static_cast<long>(late_ms)) + " ms late";
  } else {
    g.state = OverlayState::Live;
  }
  return g;
}

// Only frames whose geometry is live are registered on (a moving or stale C-arm
// would teach the tracker a wrong pose). Step mode waits for this frame's result.
TrackedRegistration Compositor::registrationFor(const Frame& frame, const Geometry& geometry) {
  if (!tracker_) {
    TrackedRegistration machine;
    machine.shown = machine.last_attempt = machineRegistration(machine_pose_, 0);
    return machine;
  }
  if (geometry.view && geometry.state == OverlayState::Live) {
    tracker_->submit(frame, *geometry.view);
    if (wait_for_layer_)
      if (auto done = tracker_->waitFor(frame.t_capture_ns, std::chrono::seconds(30))) return *done;
  }
  return tracker_->latest();
}

OutputFrame Compositor::compose(const Frame& frame, const std::optional<Timed<Angulation>>& angulation,
                                const std::vector<MirrorInput>& inputs, TimeNs t_now_ns) {
  for (const auto& input : inputs) mirror_.apply(input);
  const Geometry geometry = judgeGeometry(frame, angulation, t_now_ns);
  const MirrorState& ms = mirror_.state();

  const TrackedRegistration tracked = registrationFor(frame, geometry);
  const RegistrationRecord& registration = tracked.shown;
  const Eigen::Matrix4d& pose = registration.pose;
  const Eigen::Matrix4d patient_to_model = pose.inverse();
  const Eigen::Vector3d soi_patient = transformPoint(pose, soi_);
  const bool attempt_failed = tracked.last_attempt.status == RegistrationStatus::Failed;

  std::optional<MirrorFrame> mirror;
  if (geometry.view) mirror = mirror_.frame(*geometry.view, soi_patient);

  OutputFrame out;
  out.seq = frame.sequence;
  out.t_capture_ns = frame.t_capture_ns;
  out.state = geometry.state;
  greyToBgr(frame.image, config_.overlay.window, config_.overlay.level, out.bgr);

  // The 3D layer of this frame's scene: the newest one in real time (never
  // waiting), exactly this scene's in step mode. A layer of another view is not used.
  json layer_record = {{"renderer", "cpu"}};
  bool layer_drawn = false;
  std::optional<MirrorFrame> shown_mirror = mirror;  // the mirror the picture shows
  if (renderer_ && geometry.view && mirror && geometry.state != OverlayState::Hidden) {
    // The layer is drawn in the model's frame (the volume stays where it was
    // scanned); the registered pose moves the camera and the mirror instead.
    MirrorFrame mirror_in_model = *mirror;
    mirror_in_model.pose = rigidlyMoved(mirror->pose, patient_to_model);
    mirror_in_model.M = mirror_in_model.pose.reflection();
    const Scene scene = sceneFrom(config_, viewInModelFrame(*geometry.view, pose), ms, mirror_in_model, soi_);
    const std::uint64_t version = renderer_->request(scene);
    const auto layer = wait_for_layer_ ? renderer_->waitFor(version, std::chrono::seconds(30)) : renderer_->latest();
    // Step mode shows exactly this frame's scene or none (a failed or late render
    // must not make a deterministic run depend on timing).
    const bool usable = layer && layer->scene.view.P == scene.view.P && layer->layer->width == out.bgr.cols &&
                        layer->layer->height == out.bgr.rows && (!wait_for_layer_ || layer->version == version);
    if (usable) {
      compositeLayer(out.bgr, layer->layer->rgba.data(), geometry.state != OverlayState::Live);
      layer_drawn = true;
      // In real time the newest layer may show the mirror a frame or two back:
      // draw its outline where the layer has it, and record that pose.
      if (layer->scene.mirror.enabled) {
        shown_mirror->pose = rigidlyMoved(layer->scene.mirror.pose, pose);
        shown_mirror->M = layer->scene.mirror.pose.reflection();
      } else {
        shown_mirror.reset();
      }
      layer_record = {{"renderer", "gl"},
                      {"version", layer->version},
                      {"current", layer->version == version},
                      {"render_ms", layer->render_ms},
                      {"mirror_center_mm", toJson(shown_mirror->pose.center)}};
    } else {
      const std::string error = renderer_->lastError();
      layer_record = {{"renderer", "cpu"},
                      {"reason", error.empty() ? "3D layer for this view not rendered yet" : "3D layer failed: " + error}};
    }
  }

  OverlayStyle style = config_.overlay_style;
  style.cpu_layer = !layer_drawn;
  style.encoding = ms.encoding;
  style.roi_enabled = ms.roi_enabled;
  // The ray caster's ROI and mirror shape, so both layers draw the same.
  style.roi_radius_mm = config_.render.roi_radius_mm;
  style.roi_outside_factor = config_.render.roi_outside_factor;
  style.mirror_circle = config_.mirror_look.shape == MirrorShape::Circle;
  OverlayInput overlay;
  overlay.view = geometry.view ? &*geometry.view : nullptr;
  overlay.model = &model_;
  overlay.model_to_patient = registration.pose;
  overlay.soi = soi_patient;
  overlay.soi_radius_mm = soi_radius_mm_;
  overlay.mirror = shown_mirror ? &*shown_mirror : nullptr;
  overlay.state = geometry.state;
  overlay.status_text = geometry.reason.empty() ? std::string(toString(ms.encoding)) : geometry.reason;
  // A failed registration is never shown as a good one: the banner says the pose
  // drawn is the last accepted (or the machine) pose.
  if (attempt_failed)
    overlay.status_text += std::string(" | REG FAILED: ") + tracked.last_attempt.reason + " (showing " +
                           (registration.status == RegistrationStatus::Machine ? "machine pose" : "last good pose") +
                           ")";
  drawOverlay(out.bgr, overlay, style);

  json r;
  r["seq"] = frame.sequence;
  r["t_capture_ns"] = frame.t_capture_ns;
  if (angulation) {
    const Angulation& a = angulation->value;
    r["angulation"] = {{"primary_deg", a.primary_deg},
                       {"secondary_deg", a.secondary_deg},
                       {"sid_mm", a.sid_mm},
                       {"sod_mm", a.sod_mm},
                       {"table_mm", toJson(a.table_mm)},
                       {"moving", a.moving},
                       {"t_ns", angulation->t_ns}};
  } else {
    r["angulation"] = nullptr;
  }
  const Detector& d = config_.detector;
  r["detector"] = {{"width", d.width},
                   {"height", d.height},
                   {"pixel_spacing_mm", {d.spacing_col_mm, d.spacing_row_mm}},
                   {"principal_point", {d.cx, d.cy}},
                   {"bits", frame.image.bits}};
  if (geometry.view) {
    r["P"] = rowMajor(geometry.view->P);
    r["source_mm"] = toJson(geometry.view->source);
  } else {
    r["P"] = nullptr;
    r["source_mm"] = nullptr;
  }
  if (mirror) {
    r["mirror"] = {{"center_mm", toJson(mirror->pose.center)},
                   {"normal", toJson(mirror->pose.normal())},
                   {"half_size_mm", {mirror->pose.half_size_mm.x(), mirror->pose.half_size_mm.y()}},
                   {"aligned", mirror->aligned},
                   {"faces_source", mirror->valid},
                   {"M", rowMajor(mirror->M)},
                   {"orbit", {{"azimuth_deg", ms.azimuth_deg},
                              {"elevation_deg", ms.elevation_deg},
                              {"distance_mm", ms.distance_mm}}}};
  } else {
    r["mirror"] = nullptr;
  }
  r["soi_mm"] = toJson(soi_patient);
  r["soi_model_mm"] = toJson(soi_);
  r["layer"] = layer_record;
  r["settings"] = {{"encoding", toString(ms.encoding)},
                   {"compositing", config_.render.compositing == Compositing::Occlusive ? "occlusive" : "front-to-back"},
                   {"occlusion_w", config_.render.occlusion_w},
                   {"roi_radius_mm", config_.render.roi_radius_mm},
                   {"roi_enabled", ms.roi_enabled},
                   {"mirror_shape", config_.mirror_look.shape == MirrorShape::Circle ? "circle" : "rectangle"},
                   {"mirror_half_size_mm", ms.half_size_mm},
                   {"mirror_rim_mm", config_.mirror_look.rim_mm}};
  r["roi_radius_mm"] = config_.render.roi_radius_mm;
  r["roi_enabled"] = ms.roi_enabled;
  r["encoding"] = toString(ms.encoding);
  r["overlay_state"] = toString(geometry.state);
  r["overlay_reason"] = geometry.reason;
  // status: of the pose drawn, "failed" when the newest attempt failed (the pose
  // is then the last accepted one); t_frame_ns: the frame that pose was computed on.
  const RegistrationRecord& attempt = tracked.last_attempt;
  r["registration"] = {
      {"status", attempt_failed ? "failed" : toString(registration.status)},
      {"pose", rowMajor(pose)},
      {"pose_status", toString(registration.status)},
      {"residual_px", registration.residual_px ? json(*registration.residual_px) : json(nullptr)},
      {"t_frame_ns", registration.t_frame_ns},
      {"age_ms", registration.t_frame_ns > 0 ? json(static_cast<double>(frame.t_capture_ns - registration.t_frame_ns) /
                                                    kNsPerMs)
                                              : json(nullptr)},
      {"reason", attempt_failed ? attempt.reason : registration.reason},
      {"attempt", {{"status", toString(attempt.status)},
                   {"t_frame_ns", attempt.t_frame_ns},
                   {"ms", tracked.refine_ms},
                   {"reason", attempt.reason}}},
      {"tracking", tracker_ != nullptr}};
  r["inputs_applied"] = inputs.size();
  out.record = std::move(r);  // t_output_ns is added when the frame leaves the pipeline
  return out;
}

}  // namespace carmd
