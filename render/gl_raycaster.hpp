#pragma once
// The EGL ray caster: the volume as a 3D texture (RGBA8: gradient + value) with a brick distance map
// for empty-space skipping, the mirror's stencil mask drawn through the C-arm's
// clip matrix, and the fragment shader of shaders/raycast.frag. Needs the
// EglContext current on the calling thread; owns only GL objects.
#include <Eigen/Core>
#include <cstdint>

#include "core/volume.hpp"
#include "render/egl_context.hpp"
#include "render/raycast_scene.hpp"

namespace carmd {

class GlRaycaster {
 public:
  explicit GlRaycaster(EglContext& context);  // compiles the shaders (RenderError with the log)
  ~GlRaycaster();
  GlRaycaster(const GlRaycaster&) = delete;
  GlRaycaster& operator=(const GlRaycaster&) = delete;

  // Uploads the volume normalised to [value_min, value_max]. Throws RenderError for
  // a volume the GPU cannot hold; the previous volume then stays.
  void setVolume(const Volume& volume, double value_min, double value_max);
  bool hasVolume() const { return volume_texture_ != 0; }

  Layer render(const Scene& scene);

 private:
  void ensureFramebuffer(int width, int height);
  void ensureBricks(const RenderSettings& settings);
  void drawMirrorStencil(const Scene& scene, const Eigen::Matrix4f& clip);
  void drawCoverageStencil(const Eigen::Matrix4f& clip, const Eigen::Matrix4f& model, int bit);
  void setRayUniforms(const Scene& scene, bool mirror_pass, bool mirror_empty);

  EglContext& context_;
  unsigned raycast_program_ = 0;
  unsigned mirror_program_ = 0;
  unsigned vao_ = 0;
  unsigned mirror_vbo_ = 0;
  unsigned coverage_vbo_ = 0;  // triangles of the occupied bricks' boxes, patient space
  int coverage_vertices_ = 0;
  unsigned fbo_ = 0, colour_rb_ = 0, depth_stencil_rb_ = 0;
  int fb_width_ = 0, fb_height_ = 0;

  Volume geometry_;  // dims, spacing, origin, direction of the uploaded volume
  std::vector<std::uint8_t> values_;  // normalised, for the brick map
  unsigned volume_texture_ = 0;
  unsigned brick_texture_ = 0;
  int brick_threshold_byte_ = -2;  // -2: no brick map built yet
  float occupied_min_[3] = {0, 0, 0};
  float occupied_max_[3] = {0, 0, 0};
};

}  // namespace carmd
