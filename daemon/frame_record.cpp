#include "daemon/frame_record.hpp"

#include <nlohmann/json.hpp>

#include "daemon/json_eigen.hpp"

namespace carmd {

using nlohmann::json;

namespace {

json pixelJson(const std::optional<Eigen::Vector2d>& p) {
  return p ? json::array({p->x(), p->y()}) : json(nullptr);
}

json angulationJson(const std::optional<Timed<Angulation>>& sample) {
  if (!sample) return nullptr;
  const Angulation& a = sample->value;
  return {{"primary_deg", a.primary_deg}, {"secondary_deg", a.secondary_deg}, {"sid_mm", a.sid_mm},
          {"sod_mm", a.sod_mm},           {"table_mm", toJson(a.table_mm)},     {"moving", a.moving},
          {"t_ns", sample->t_ns}};
}

json mirrorJson(const std::optional<MirrorFrame>& mirror, const MirrorState& orbit) {
  if (!mirror) return nullptr;
  return {{"center_mm", toJson(mirror->pose.center)},
          {"normal", toJson(mirror->pose.normal())},
          {"half_size_mm", {mirror->pose.half_size_mm.x(), mirror->pose.half_size_mm.y()}},
          {"aligned", mirror->aligned},
          {"faces_source", mirror->valid},
          {"M", rowMajor(mirror->M())},
          {"orbit", {{"azimuth_deg", orbit.azimuth_deg},
                     {"elevation_deg", orbit.elevation_deg},
                     {"distance_mm", orbit.distance_mm}}}};
}

json layerJson(const LayerRecord& layer) {
  if (!layer.gl) {
    json cpu = {{"renderer", "cpu"}};
    if (!layer.reason.empty()) cpu["reason"] = layer.reason;
    return cpu;
  }
  return {{"renderer", "gl"},
          {"version", layer.version},
          {"current", layer.current},
          {"render_ms", layer.render_ms},
          {"mirror_center_mm", layer.mirror_center_mm ? toJson(*layer.mirror_center_mm) : json(nullptr)}};
}

// status: of the pose drawn, "failed" when the newest attempt failed (the pose is
// then the last accepted one); t_frame_ns: the frame that pose was computed on.
json registrationJson(const FrameRecord& r) {
  const RegistrationRecord& shown = r.registration.shown;
  const RegistrationRecord& attempt = r.registration.last_attempt;
  const bool failed = registrationAttemptFailed(r);
  return {{"status", failed ? "failed" : toString(shown.status)},
          {"pose", rowMajor(shown.pose)},
          {"pose_status", toString(shown.status)},
          {"residual_px", shown.residual_px ? json(*shown.residual_px) : json(nullptr)},
          {"t_frame_ns", shown.t_frame_ns},
          {"age_ms", shown.t_frame_ns > 0 ? json(static_cast<double>(r.t_capture_ns - shown.t_frame_ns) / kNsPerMs)
                                          : json(nullptr)},
          {"reason", failed ? attempt.reason : shown.reason},
          {"attempt", {{"status", toString(attempt.status)},
                       {"t_frame_ns", attempt.t_frame_ns},
                       {"ms", r.registration.refine_ms},
                       {"views", r.registration.views},
                       {"reason", attempt.reason}}},
          {"tracking", r.tracking}};
}

json instrumentJson(const std::optional<InstrumentRecord>& i) {
  if (!i) return nullptr;
  return {{"status", i->tracked ? "tracked" : "lost"},
          {"reason", i->reason},
          {"tip_px", pixelJson(i->tip_px)},
          {"tip_mm", i->tip_mm ? toJson(*i->tip_mm) : json(nullptr)}};
}

json annotationsJson(const OverlayAnnotations& a) {
  json outline = json::array();
  for (const Eigen::Vector2d& p : a.mirror_outline_px) outline.push_back({p.x(), p.y()});
  return {{"soi_px", pixelJson(a.soi_px)},
          {"mirrored_soi_px", pixelJson(a.mirrored_soi_px)},
          {"instrument_px", pixelJson(a.instrument_px)},
          {"mirrored_instrument_px", pixelJson(a.mirrored_instrument_px)},
          {"mirror_outline_px", outline}};
}

}  // namespace

bool registrationAttemptFailed(const FrameRecord& record) {
  return record.registration.last_attempt.status == RegistrationStatus::Failed;
}

json toJson(const FrameRecord& r) {
  const Detector& d = r.detector;
  const DrawSettings& s = r.settings;
  json j = {
      {"seq", r.seq},
      {"t_capture_ns", r.t_capture_ns},
      {"t_output_ns", r.t_output_ns},
      {"angulation", angulationJson(r.angulation)},
      {"detector", {{"width", d.width},
                    {"height", d.height},
                    {"pixel_spacing_mm", {d.spacing_col_mm, d.spacing_row_mm}},
                    {"principal_point", {d.cx, d.cy}},
                    {"bits", r.bits}}},
      {"P", r.view ? rowMajor(r.view->P) : json(nullptr)},
      {"source_mm", r.view ? toJson(r.view->source) : json(nullptr)},
      {"mirror", mirrorJson(r.mirror, r.mirror_state)},
      {"soi_mm", toJson(r.soi_mm)},
      {"soi_model_mm", toJson(r.soi_model_mm)},
      {"layer", layerJson(r.layer)},
      {"settings", {{"encoding", toString(s.encoding)},
                    {"compositing", s.occlusive ? "occlusive" : "front-to-back"},
                    {"occlusion_w", s.occlusion_w},
                    {"roi_radius_mm", s.roi_radius_mm},
                    {"roi_enabled", s.roi_enabled},
                    {"mirror_shape", s.mirror_circle ? "circle" : "rectangle"},
                    {"mirror_half_size_mm", s.mirror_half_size_mm},
                    {"mirror_rim_mm", s.mirror_rim_mm}}},
      {"roi_radius_mm", s.roi_radius_mm},
      {"roi_enabled", s.roi_enabled},
      {"encoding", toString(s.encoding)},
      {"overlay_state", toString(r.state)},
      {"overlay_reason", r.reason},
      {"registration", registrationJson(r)},
      {"inputs_applied", r.inputs_applied},
      {"instrument", instrumentJson(r.instrument)},
      {"annotations", annotationsJson(r.annotations)},
  };
  if (!r.png.empty()) j["png"] = r.png;
  if (!r.plane.empty()) {
    j["plane"] = r.plane;
    j["paired_seq"] = r.paired_seq ? json(*r.paired_seq) : json(nullptr);
  }
  return j;
}

}  // namespace carmd
