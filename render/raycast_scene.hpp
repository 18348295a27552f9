#pragma once
// What one 3D layer shows: the view, the visualization settings (paper §2.3-2.5)
// and the virtual mirror. Shared by the EGL ray caster and the CPU reference.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <vector>

#include "core/geometry.hpp"
#include "core/mirror.hpp"
#include "core/mirror_controller.hpp"
#include "core/options.hpp"
#include "core/volume.hpp"

namespace carmd {

enum class Compositing {
  FrontToBack,  // Eq 5-6: standard alpha blending of the contour opacities
  Occlusive,    // Eq 7: occlusive contours, controlled by occlusion_w
};

struct RenderSettings {
  DepthEncoding encoding = DepthEncoding::RGB;
  Compositing compositing = Compositing::Occlusive;
  double occlusion_w = 0.7;       // Eq 7 occlusion factor, [0, 1]
  double threshold = 0.5;         // of the normalised volume value: the vessel wall
  double opacity_per_mm = 0.9;    // source opacity of vessel material per mm
  double gradient_scale = 1.2;    // |gradient| (per mm) giving a full-strength edge
  double contour_exponent = 1.0;  // silhouette sharpness
  double step_mm = 0.5;
  bool depth_fade = false;        // far vessels fade (§2.4)
  bool roi_enabled = true;
  Eigen::Vector3d roi_center = Eigen::Vector3d::Zero();
  double roi_radius_mm = 30.0;
  double roi_outside_factor = 0.25;
  double value_min = 0.0;  // the volume's values mapped to [0, 1]
  double value_max = 1.0;
  // Performance switches; the brute-force reference turns both off.
  bool empty_space_skipping = true;
  bool early_termination = true;

  // The configured look ([overlay]); encoding and roi_enabled follow the mirror
  // controller, the ROI centre the spot of interest, the value window the volume.
  template <class V>
  void visitFields(V& v) {
    v.field("compositing", compositing, "\"occlusive\" (Eq 7) or \"front-to-back\" (Eq 5-6)",
            {{"occlusive", Compositing::Occlusive}, {"front-to-back", Compositing::FrontToBack}});
    v.field("occlusion_w", occlusion_w, "Eq 7 occlusion factor w: 0 contours of all depths, 1 vessels hide what is behind",
            Range{0, 1});
    v.field("contour_exponent", contour_exponent, "silhouette sharpness of the contour modulation", Range{0.25, 8});
    v.field("opacity_per_mm", opacity_per_mm, "opacity of vessel material per mm before contour modulation",
            Range{0, 10});
    v.field("threshold", threshold, "vessel wall as a fraction of the volume's value window", Range{0.05, 0.95});
    v.field("step_mm", step_mm, "ray sampling step", Range{0.05, 5});
    v.field("depth_fade", depth_fade, "far vessels fade (§2.4)");
    v.field("roi_radius_mm", roi_radius_mm, "radius of the ROI sphere", Range{1, 500});
    v.field("roi_outside_factor", roi_outside_factor, "colour and opacity kept outside the ROI, 0..1", Range{0, 1});
  }
};

enum class MirrorShape { Rectangle, Circle };

// Face colour of the mirror behind the reflection (premultiplied RGBA) and of its rim.
inline constexpr std::array<double, 4> kMirrorBackground = {0.05, 0.07, 0.12, 0.85};
inline constexpr std::array<double, 4> kMirrorRim = {0.55, 0.75, 1.0, 1.0};

struct MirrorSpec {
  bool enabled = false;
  MirrorShape shape = MirrorShape::Rectangle;
  MirrorPose pose;      // half_size_mm.x() is the radius of a circular mirror
  double rim_mm = 1.5;  // visible frame / rim thickness on the face
  std::array<double, 4> background = kMirrorBackground;  // the face behind the reflection

  // The configured mirror ([mirror]); whether it shows and its pose follow the controller.
  template <class V>
  void visitFields(V& v) {
    v.field("shape", shape, "\"rectangle\" (the paper's) or \"circle\" (its §5 future work)",
            {{"rectangle", MirrorShape::Rectangle}, {"circle", MirrorShape::Circle}});
    v.field("rim_mm", rim_mm, "visible frame / rim on the mirror's face", Range{0, 20});
  }
};

struct Scene {
  CarmView view;
  RenderSettings settings;
  MirrorSpec mirror;
};

// A rendered 3D layer: premultiplied RGBA8, rows top-down like the X-ray frame.
struct Layer {
  int width = 0;
  int height = 0;
  std::vector<std::uint8_t> rgba;
};

// The volume values that map to the ray caster's [0, 1]: the given window, or for
// min == max == 0 an automatic one from the median (background) to the 99.5th
// percentile (opacified vessels), falling back to the full range.
std::pair<double, double> valueWindow(const Volume& volume, double value_min, double value_max);

// The centre of the volume's box, LPS mm.
Eigen::Vector3d volumeCenter(const Volume& volume);

// Eq 8's D_near / D_far: the ROI sphere's depth span when the ROI is on, else the
// volume's extent along the beam.
std::pair<double, double> depthRange(const Scene& scene, const Volume& volume);

}  // namespace carmd
