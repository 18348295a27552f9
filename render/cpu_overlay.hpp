#pragma once
// The CPU overlay: the vessel model's centerlines projected with the frame's P,
// coloured by depth (Eq 8-11) with the ROI sphere (§2.5), and the mirror's
// outline with the reflected centerlines inside its face. It stands until the EGL
// ray caster lands, and stays as the fallback that needs no GL at all.
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/mirror_controller.hpp"
#include "core/options.hpp"
#include "core/vessel_model.hpp"
#include "render/raycast_scene.hpp"

namespace carmd {

// What the output frame may claim about its geometry.
enum class OverlayState {
  Live,    // angulation current, not moving: overlay drawn as registered
  Stale,   // angulation too old or the C-arm moving: overlay drawn greyed and flagged
  Hidden,  // no usable geometry (none, invalid, corrupt frame): no overlay
};
const char* toString(OverlayState s);

struct OverlayStyle {
  DepthEncoding encoding = DepthEncoding::RGB;
  bool roi_enabled = true;
  // The ray caster's ROI, so that both layers draw the same sphere.
  double roi_radius_mm = RenderSettings{}.roi_radius_mm;
  double roi_outside_factor = RenderSettings{}.roi_outside_factor;  // colour and opacity kept outside the ROI
  int line_px = 2;
  bool mirror_enabled = true;
  bool mirror_circle = false;  // circular mirror (half_size_mm.x() is its radius)
  // true: this overlay is the whole picture (centerlines, mirror reflection).
  // false: a 3D layer was composited first; draw only the annotations on top
  // (mirror outline, corner arrows, pointers, banner).
  bool cpu_layer = true;

  // The configured part ([overlay]); the rest follows the mirror and the ray caster's settings.
  template <class V>
  void visitFields(V& v) {
    v.field("mirror", mirror_enabled, "draw the virtual mirror");
    v.field("line_px", line_px, "centerline width inside the ROI", Range{1, 16});
  }
};

struct OverlayInput {
  const CarmView* view = nullptr;  // null when hidden
  const VesselModel* model = nullptr;
  Eigen::Matrix4d model_to_patient = Eigen::Matrix4d::Identity();
  Eigen::Vector3d soi = Eigen::Vector3d::Zero();
  double soi_radius_mm = 0.0;  // > 0: the spot is drawn as a sphere outline (e.g. the aneurysm)
  const MirrorFrame* mirror = nullptr;
  // The live instrument's tip on the model (patient LPS mm): a ring in its depth
  // colour, and its reflection in the mirror.
  std::optional<Eigen::Vector3d> instrument_tip;
  OverlayState state = OverlayState::Hidden;
  std::string status_text;  // shown in the banner
};

// Grey frame -> BGR8 with window/level (window <= 0: the full range of `bits`).
void greyToBgr(const GreyImage& grey, double window, double level, cv::Mat& bgr);

// Where the annotations landed, in image pixels (column, row): what a frame
// record reports, so that a test or a tester can check the picture's claims.
struct OverlayAnnotations {
  std::optional<Eigen::Vector2d> soi_px;           // the red pointer's target: P·soi
  std::optional<Eigen::Vector2d> mirrored_soi_px;  // the pointer in the mirror: P·M·soi
  std::optional<Eigen::Vector2d> instrument_px;           // the tip's ring: P·tip
  std::optional<Eigen::Vector2d> mirrored_instrument_px;  // its reflection: P·M·tip
  std::vector<Eigen::Vector2d> mirror_outline_px;  // the mirror's drawn outline (empty: not drawn)
};

OverlayAnnotations drawOverlay(cv::Mat& bgr, const OverlayInput& in, const OverlayStyle& style);

// Composites a premultiplied RGBA layer (top-down rows, frame-sized) over the
// frame; `grey` drops its colour so a stale layer never looks live.
void compositeLayer(cv::Mat& bgr, const std::uint8_t* rgba, bool grey);

}  // namespace carmd
