#include "daemon/compositor.hpp"

#include <Eigen/LU>
#include <cmath>

#include <fmt/format.h>

namespace carmd {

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

Compositor::Compositor(const Config& config, const Detector& detector, const VesselModel& model, Eigen::Vector3d soi,
                       double soi_radius_mm, const MirrorController& mirror, LayerRenderer* renderer,
                       bool wait_for_layer, std::string plane)
    : config_(config),
      detector_(detector),
      model_(model),
      soi_(std::move(soi)),
      soi_radius_mm_(soi_radius_mm),
      mirror_(mirror),
      renderer_(renderer),
      wait_for_layer_(wait_for_layer),
      plane_(std::move(plane)) {}

Compositor::Geometry Compositor::judgeGeometry(const Frame& frame, const std::optional<Timed<Angulation>>& angulation,
                                               TimeNs t_now_ns) {
  Geometry g;
  g.jump = watchForJump(angulation);
  if (frame.corrupt) {
    g.reason = "corrupt frame";
    return g;
  }
  if (!angulation) {
    g.reason = "no angulation";
    return g;
  }
  try {
    g.view = makeCarmView(angulation->value, detector_);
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

// The 3D layer of this frame's scene: the newest one in real time (never
// waiting), exactly this scene's in step mode. A layer of another view is not used.
Compositor::LayerOutcome Compositor::drawLayer(cv::Mat& bgr, const Geometry& geometry, const Eigen::Matrix4d& pose,
                                               const std::optional<MirrorFrame>& mirror) {
  LayerOutcome outcome;
  outcome.shown_mirror = mirror;
  if (!renderer_ || !geometry.view || !mirror || geometry.state == OverlayState::Hidden) return outcome;
  // The layer is drawn in the model's frame (the volume stays where it was
  // scanned); the registered pose moves the camera and the mirror instead.
  const Scene scene =
      sceneFrom(config_, viewInModelFrame(*geometry.view, pose), mirror_.state(), mirror->movedBy(pose.inverse()), soi_);
  const std::uint64_t version = renderer_->request(scene);
  const auto layer = wait_for_layer_ ? renderer_->waitFor(version, std::chrono::seconds(30)) : renderer_->latest();
  // Step mode shows exactly this frame's scene or none (a failed or late render
  // must not make a deterministic run depend on timing).
  const bool usable = layer && layer->scene.view.P == scene.view.P && layer->layer->width == bgr.cols &&
                      layer->layer->height == bgr.rows && (!wait_for_layer_ || layer->version == version);
  if (!usable) {
    const std::string error = renderer_->lastError();
    outcome.record.reason = error.empty() ? "3D layer for this view not rendered yet" : "3D layer failed: " + error;
    return outcome;
  }
  compositeLayer(bgr, layer->layer->rgba.data(), geometry.state != OverlayState::Live);
  outcome.drawn = true;
  // In real time the newest layer may show the mirror a frame or two back: the
  // annotations follow the mirror the layer has, moved back to the patient frame.
  if (layer->scene.mirror.enabled) {
    MirrorFrame in_model = *mirror;
    in_model.pose = layer->scene.mirror.pose;
    outcome.shown_mirror = in_model.movedBy(pose);
  } else {
    outcome.shown_mirror.reset();
  }
  outcome.record.gl = true;
  outcome.record.version = layer->version;
  outcome.record.current = layer->version == version;
  outcome.record.render_ms = layer->render_ms;
  if (outcome.shown_mirror) outcome.record.mirror_center_mm = outcome.shown_mirror->pose.center;
  return outcome;
}

// The CPU centerlines where no layer was drawn, and on top of everything the
// mirror outline, corner arrows, pointers and the banner.
OverlayAnnotations Compositor::drawAnnotations(cv::Mat& bgr, const FrameRecord& record,
                                               const LayerOutcome& layer) const {
  const MirrorState& ms = mirror_.state();
  OverlayStyle style = config_.overlay_style;
  style.cpu_layer = !layer.drawn;
  style.encoding = ms.encoding;
  style.roi_enabled = ms.roi_enabled;
  // The ray caster's ROI and mirror shape, so both layers draw the same.
  style.roi_radius_mm = config_.render.roi_radius_mm;
  style.roi_outside_factor = config_.render.roi_outside_factor;
  style.mirror_circle = config_.mirror_look.shape == MirrorShape::Circle;
  OverlayInput overlay;
  overlay.view = record.view ? &*record.view : nullptr;
  overlay.model = &model_;
  overlay.model_to_patient = record.registration.shown.pose;
  overlay.soi = record.soi_mm;
  overlay.soi_radius_mm = soi_radius_mm_;
  overlay.mirror = layer.shown_mirror ? &*layer.shown_mirror : nullptr;
  if (record.instrument && record.instrument->tracked) overlay.instrument_tip = record.instrument->tip_mm;
  overlay.state = record.state;
  overlay.status_text = record.reason.empty() ? std::string(toString(ms.encoding)) : record.reason;
  if (!plane_.empty()) overlay.status_text = "plane " + plane_ + " | " + overlay.status_text;
  // A failed registration is never shown as a good one: the banner says the pose
  // drawn is the last accepted (or the machine) pose.
  if (registrationAttemptFailed(record))
    overlay.status_text += std::string(" | REG FAILED: ") + record.registration.last_attempt.reason + " (showing " +
                           (record.registration.shown.status == RegistrationStatus::Machine ? "machine pose"
                                                                                            : "last good pose") +
                           ")";
  return drawOverlay(bgr, overlay, style);
}

DrawSettings Compositor::drawSettings() const {
  const MirrorState& ms = mirror_.state();
  DrawSettings s;
  s.encoding = ms.encoding;
  s.occlusive = config_.render.compositing == Compositing::Occlusive;
  s.occlusion_w = config_.render.occlusion_w;
  s.roi_enabled = ms.roi_enabled;
  s.roi_radius_mm = config_.render.roi_radius_mm;
  s.mirror_circle = config_.mirror_look.shape == MirrorShape::Circle;
  s.mirror_half_size_mm = ms.half_size_mm;
  s.mirror_rim_mm = config_.mirror_look.rim_mm;
  return s;
}

std::string Compositor::watchForJump(const std::optional<Timed<Angulation>>& angulation) {
  // The C-arm's angles cannot change faster than it moves; a change that does, with
  // no motion reported, is a glitch of the link or the C-arm's sensors.
  std::string jump;
  if (angulation && last_sample_ && angulation->t_ns != last_sample_->t_ns && !angulation->value.moving &&
      !last_sample_->value.moving) {
    const double dt_s = std::max(1e-3, static_cast<double>(angulation->t_ns - last_sample_->t_ns) / kNsPerS);
    const double d = std::max(std::abs(angulation->value.primary_deg - last_sample_->value.primary_deg),
                              std::abs(angulation->value.secondary_deg - last_sample_->value.secondary_deg));
    if (d > 0.5 && d / dt_s > config_.carm.max_speed_deg_s)
      jump = fmt::format("angulation jumped {:.1f} deg in {:.0f} ms without motion", d, dt_s * 1e3);
  }
  if (angulation) last_sample_ = angulation;
  return jump;
}

std::string Compositor::registrationDoubt(const Frame& frame, const Geometry& geometry,
                                          const TrackedRegistration& registration) {
  const bool tracking = config_.registration.tracking;
  const RegistrationRecord& shown = registration.shown;
  if (!geometry.jump.empty()) {
    lost_t_ns_ = frame.t_capture_ns;
    lost_ = geometry.jump;
  }
  // Tracking gave its pose up (the image kept disagreeing): the machine pose it fell
  // back to is no more trusted than the geometry that made the fits fail.
  if (tracking && lost_t_ns_ < 0 && shown.status == RegistrationStatus::Machine && !shown.reason.empty()) {
    lost_t_ns_ = frame.t_capture_ns;
    lost_ = shown.reason;
  }
  if (lost_t_ns_ >= 0) {
    // Trusted again once two agreeing fits on frames after it confirm the geometry
    // (without tracking: after a second, the time a C-arm's reading takes to settle).
    const bool regained = tracking ? shown.status != RegistrationStatus::Machine && shown.t_frame_ns >= lost_t_ns_ &&
                                         registration.confirmed
                                   : frame.t_capture_ns - lost_t_ns_ > kNsPerS;
    if (!regained) return lost_ + (tracking ? ": not live until registration confirms" : ": not live for 1 s");
    lost_t_ns_ = -1;
  }
  // A refined pose the image no longer supports: the newest attempts failed and the
  // pose drawn has not been confirmed for a while.
  if (registration.last_attempt.status == RegistrationStatus::Failed && shown.status != RegistrationStatus::Machine) {
    const double unconfirmed_ms = static_cast<double>(frame.t_capture_ns - shown.t_frame_ns) / kNsPerMs;
    if (unconfirmed_ms > config_.registration.unconfirmed_after_ms)
      return fmt::format("registration unconfirmed for {:.0f} ms ({})", unconfirmed_ms,
                         registration.last_attempt.reason);
  }
  return {};
}

OutputFrame Compositor::compose(const Frame& frame, const std::optional<Timed<Angulation>>& angulation,
                                const Geometry& geometry, const TrackedRegistration& registration) {
  OutputFrame out;
  FrameRecord& r = out.record;
  r.plane = plane_;
  r.seq = frame.sequence;
  r.t_capture_ns = frame.t_capture_ns;
  r.angulation = angulation;
  r.detector = detector_;
  r.bits = frame.image.bits;
  r.view = geometry.view;
  r.state = geometry.state;
  r.reason = geometry.reason;
  // Switched off by the room: the frame alone (registration goes on, so the
  // overlay comes back with a current pose).
  if (!config_.overlay.enabled) {
    r.state = OverlayState::Hidden;
    r.reason = "overlay switched off";
  }
  r.registration = registration;
  // A frame fresh in its geometry may still be in doubt for its registration.
  if (std::string doubt = registrationDoubt(frame, geometry, registration);
      !doubt.empty() && r.state == OverlayState::Live) {
    r.state = OverlayState::Stale;
    r.reason = std::move(doubt);
  }
  r.soi_model_mm = soi_;
  r.soi_mm = transformPoint(r.registration.shown.pose, soi_);
  if (geometry.view) r.mirror = mirror_.frame(*geometry.view, r.soi_mm);
  r.mirror_state = mirror_.state();
  r.settings = drawSettings();
  // The instrument's tip, placed on the model only under a pose that is shown live.
  if (config_.instrument.enabled && r.view) {
    instrument_.setParams(config_.instrument);
    r.instrument = instrument_.update(frame.image, *r.view, model_, r.registration.shown.pose,
                                      r.state == OverlayState::Live && !frame.corrupt);
  }

  greyToBgr(frame.image, config_.overlay.window, config_.overlay.level, out.bgr);
  Geometry drawn = geometry;
  drawn.state = r.state;
  const LayerOutcome layer = drawLayer(out.bgr, drawn, r.registration.shown.pose, r.mirror);
  r.layer = layer.record;
  r.annotations = drawAnnotations(out.bgr, r, layer);
  return out;
}

}  // namespace carmd
