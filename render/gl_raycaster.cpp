#include "render/gl_raycaster.hpp"

#define GL_GLEXT_PROTOTYPES
#include <GL/glcorearb.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <vector>

#include "render/compositing.hpp"
#include "render/cpu_raycaster.hpp"
#include "render/gl_shader.hpp"
#include "render/shaders.hpp"

namespace carmd {
namespace {

constexpr int kBrick = 4;  // voxels per brick side (raycast.frag: kBrick)
constexpr int kMaxSkip = 255;  // cap of the brick distance map
constexpr int kMaxTextureSide = 2048;
// Stencil bits.
constexpr GLuint kStencilMirror = 1;      // the mirror's face
constexpr GLuint kStencilHits = 2;        // a straight ray can meet an occupied brick
constexpr GLuint kStencilMirrorHits = 4;  // a reflected ray can

GLint loc(unsigned program, const char* name) { return glGetUniformLocation(program, name); }
void set3(unsigned p, const char* n, const Eigen::Vector3d& v) {
  glUniform3f(loc(p, n), static_cast<float>(v.x()), static_cast<float>(v.y()), static_cast<float>(v.z()));
}
void set1f(unsigned p, const char* n, double v) { glUniform1f(loc(p, n), static_cast<float>(v)); }
void set1i(unsigned p, const char* n, int v) { glUniform1i(loc(p, n), v); }

}  // namespace

GlRaycaster::GlRaycaster(EglContext& context) : context_(context) {
  context_.makeCurrent();
  raycast_program_ = linkGlProgram(shaders::kFullscreenVert, shaders::kRaycastFrag, "raycast");
  try {
    mirror_program_ = linkGlProgram(shaders::kMirrorVert, shaders::kMirrorFrag, "mirror");
  } catch (...) {
    glDeleteProgram(raycast_program_);  // no destructor runs for a throwing constructor
    throw;
  }
  glGenVertexArrays(1, &vao_);
  glGenBuffers(1, &mirror_vbo_);
  glGenBuffers(1, &coverage_vbo_);
}

GlRaycaster::~GlRaycaster() {
  context_.makeCurrent();
  glDeleteProgram(raycast_program_);
  glDeleteProgram(mirror_program_);
  glDeleteVertexArrays(1, &vao_);
  glDeleteBuffers(1, &mirror_vbo_);
  glDeleteBuffers(1, &coverage_vbo_);
  if (fbo_) glDeleteFramebuffers(1, &fbo_);
  if (colour_rb_) glDeleteRenderbuffers(1, &colour_rb_);
  if (depth_stencil_rb_) glDeleteRenderbuffers(1, &depth_stencil_rb_);
  if (volume_texture_) glDeleteTextures(1, &volume_texture_);
  if (brick_texture_) glDeleteTextures(1, &brick_texture_);
}

void GlRaycaster::setVolume(const Volume& volume, double value_min, double value_max) {
  const Eigen::Vector3i d = volume.dims;
  if ((d.array() < 2).any() || (d.array() > kMaxTextureSide).any() || static_cast<double>(d.prod()) * 4 > 4.0e9)
    throw RenderError("volume of " + std::to_string(d.x()) + "x" + std::to_string(d.y()) + "x" +
                      std::to_string(d.z()) + " voxels: each side must be within [2, " +
                      std::to_string(kMaxTextureSide) + "] and the RGBA8 texture under 4 GB");
  if (volume.data.size() != static_cast<size_t>(d.x()) * d.y() * d.z())
    throw RenderError("volume data holds " + std::to_string(volume.data.size()) + " values, not dims' product");
  context_.makeCurrent();
  NormalisedVolume n = normaliseVolume(volume, value_min, value_max);
  GLuint tex = 0;
  glGenTextures(1, &tex);
  glBindTexture(GL_TEXTURE_3D, tex);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glTexImage3D(GL_TEXTURE_3D, 0, GL_RGBA8, d.x(), d.y(), d.z(), 0, GL_RGBA, GL_UNSIGNED_BYTE, n.texels.data());
  if (const GLenum err = glGetError(); err != GL_NO_ERROR) {
    glDeleteTextures(1, &tex);
    throw RenderError("the GPU refused a " + std::to_string(n.texels.size() / (1 << 20)) +
                      " MiB volume texture (GL error " + std::to_string(err) + ")");
  }
  for (GLenum p : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
    glTexParameteri(GL_TEXTURE_3D, p, GL_CLAMP_TO_EDGE);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  if (volume_texture_) glDeleteTextures(1, &volume_texture_);
  volume_texture_ = tex;
  geometry_ = n.geometry;
  values_.resize(n.texels.size() / 4);
  for (size_t i = 0; i < values_.size(); ++i) values_[i] = n.value(i);
  brick_threshold_byte_ = -2;
}

void GlRaycaster::ensureBricks(const RenderSettings& settings) {
  // A brick can be visible only if a voxel within one voxel of it has a value
  // whose opacity is not zero: `lo` is the highest byte still fully transparent
  // (-1 when even 0 is opaque: then every brick counts).
  int lo = -1;
  while (lo < 255 && sourceOpacity((lo + 1) / 255.0, settings.threshold, settings.opacity_per_mm, settings.step_mm) <= 0.0)
    ++lo;
  if (lo == brick_threshold_byte_) return;
  const Eigen::Vector3i d = geometry_.dims;
  const Eigen::Vector3i b = (d.array() + kBrick - 1) / kBrick;
  std::vector<std::uint8_t> bricks(static_cast<size_t>(b.x()) * b.y() * b.z(), 0);
  Eigen::Vector3i bmin = b, bmax = Eigen::Vector3i::Constant(-1);
  auto span = [&](int i, int axis, int& first, int& last) {
    first = i / kBrick - (i % kBrick == 0 ? 1 : 0);
    last = i / kBrick + (i % kBrick == kBrick - 1 ? 1 : 0);
    first = std::max(first, 0);
    last = std::min(last, b[axis] - 1);
  };
  for (int k = 0; k < d.z(); ++k)
    for (int j = 0; j < d.y(); ++j)
      for (int i = 0; i < d.x(); ++i) {
        if (static_cast<int>(values_[geometry_.index(i, j, k)]) <= lo) continue;
        int i0, i1, j0, j1, k0, k1;
        span(i, 0, i0, i1);
        span(j, 1, j0, j1);
        span(k, 2, k0, k1);
        for (int bk = k0; bk <= k1; ++bk)
          for (int bj = j0; bj <= j1; ++bj)
            for (int bi = i0; bi <= i1; ++bi) bricks[(static_cast<size_t>(bk) * b.y() + bj) * b.x() + bi] = 1;
        bmin = bmin.cwiseMin(Eigen::Vector3i(i0, j0, k0));
        bmax = bmax.cwiseMax(Eigen::Vector3i(i1, j1, k1));
      }
  for (int a = 0; a < 3; ++a) {
    if (bmax[a] < 0) {  // nothing visible: an empty box
      occupied_min_[a] = 0;
      occupied_max_[a] = -1;
      continue;
    }
    occupied_min_[a] = static_cast<float>(std::max(bmin[a] * kBrick - 0.5, -0.5));
    occupied_max_[a] = static_cast<float>(std::min(bmax[a] * kBrick + kBrick - 0.5, d[a] - 0.5));
  }
  // The rasteriser's part of empty-space skipping: the occupied bricks as boxes
  // (runs along i merged) drawn into the stencil, so rays that can hit nothing
  // are never started.
  std::vector<float> triangles;
  auto pushBox = [&](const Eigen::Vector3d& from, const Eigen::Vector3d& to) {
    Eigen::Vector3d c[8];
    for (int n = 0; n < 8; ++n)
      c[n] = geometry_.voxelToPatient(
          {(n & 1) ? to.x() : from.x(), (n & 2) ? to.y() : from.y(), (n & 4) ? to.z() : from.z()});
    static constexpr int kFaces[6][4] = {{0, 1, 3, 2}, {4, 6, 7, 5}, {0, 4, 5, 1}, {2, 3, 7, 6}, {0, 2, 6, 4}, {1, 5, 7, 3}};
    for (const auto& f : kFaces)
      for (const int v : {f[0], f[1], f[2], f[0], f[2], f[3]})
        for (int k = 0; k < 3; ++k) triangles.push_back(static_cast<float>(c[v][k]));
  };
  const Eigen::Vector3d box_lo = Eigen::Vector3d::Constant(-0.5), box_hi = d.cast<double>().array() - 0.5;
  for (int bk = 0; bk < b.z(); ++bk)
    for (int bj = 0; bj < b.y(); ++bj)
      for (int bi = 0; bi < b.x(); ++bi) {
        if (!bricks[(static_cast<size_t>(bk) * b.y() + bj) * b.x() + bi]) continue;
        int end = bi;
        while (end + 1 < b.x() && bricks[(static_cast<size_t>(bk) * b.y() + bj) * b.x() + end + 1]) ++end;
        const Eigen::Vector3d run_lo(bi * kBrick - 0.5, bj * kBrick - 0.5, bk * kBrick - 0.5);
        const Eigen::Vector3d run_hi((end + 1) * kBrick - 0.5, (bj + 1) * kBrick - 0.5, (bk + 1) * kBrick - 0.5);
        pushBox(run_lo.cwiseMax(box_lo), run_hi.cwiseMin(box_hi));
        bi = end;
      }
  glBindBuffer(GL_ARRAY_BUFFER, coverage_vbo_);
  glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(triangles.size() * sizeof(float)), triangles.data(),
               GL_STATIC_DRAW);
  coverage_vertices_ = static_cast<int>(triangles.size() / 3);

  // Chebyshev distance (in bricks) to the nearest occupied brick: a ray in a brick
  // at distance r may jump the whole empty cube of bricks within r - 1 of it.
  std::vector<std::uint8_t> dist(bricks.size());
  for (size_t i = 0; i < bricks.size(); ++i) dist[i] = bricks[i] ? 0 : kMaxSkip;
  auto at = [&](int x, int y, int z) -> std::uint8_t& { return dist[(static_cast<size_t>(z) * b.y() + y) * b.x() + x]; };
  for (const int dir : {1, -1}) {  // two chamfer passes with the 26-neighbourhood: exact Chebyshev distance
    for (int z0 = 0; z0 < b.z(); ++z0)
      for (int y0 = 0; y0 < b.y(); ++y0)
        for (int x0 = 0; x0 < b.x(); ++x0) {
          const int z = dir > 0 ? z0 : b.z() - 1 - z0, y = dir > 0 ? y0 : b.y() - 1 - y0,
                    x = dir > 0 ? x0 : b.x() - 1 - x0;
          std::uint8_t& here = at(x, y, z);
          for (int dz = -1; dz <= 1; ++dz)
            for (int dy = -1; dy <= 1; ++dy)
              for (int dx = -1; dx <= 1; ++dx) {
                // neighbours already visited in this pass's order
                const int order = dz * 9 + dy * 3 + dx;
                if (order * dir >= 0) continue;
                const int nx = x + dx, ny = y + dy, nz = z + dz;
                if (nx < 0 || ny < 0 || nz < 0 || nx >= b.x() || ny >= b.y() || nz >= b.z()) continue;
                here = static_cast<std::uint8_t>(std::min<int>(here, at(nx, ny, nz) + 1));
              }
        }
  }
  bricks = std::move(dist);
  if (!brick_texture_) glGenTextures(1, &brick_texture_);
  glBindTexture(GL_TEXTURE_3D, brick_texture_);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glTexImage3D(GL_TEXTURE_3D, 0, GL_R8, b.x(), b.y(), b.z(), 0, GL_RED, GL_UNSIGNED_BYTE, bricks.data());
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
  brick_threshold_byte_ = lo;
}

void GlRaycaster::ensureFramebuffer(int width, int height) {
  if (fbo_ && width == fb_width_ && height == fb_height_) return;
  if (!fbo_) {
    glGenFramebuffers(1, &fbo_);
    glGenRenderbuffers(1, &colour_rb_);
    glGenRenderbuffers(1, &depth_stencil_rb_);
  }
  glBindRenderbuffer(GL_RENDERBUFFER, colour_rb_);
  glRenderbufferStorage(GL_RENDERBUFFER, GL_RGBA8, width, height);
  glBindRenderbuffer(GL_RENDERBUFFER, depth_stencil_rb_);
  glRenderbufferStorage(GL_RENDERBUFFER, GL_DEPTH24_STENCIL8, width, height);
  glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
  glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, colour_rb_);
  glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_STENCIL_ATTACHMENT, GL_RENDERBUFFER, depth_stencil_rb_);
  if (glCheckFramebufferStatus(GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
    throw RenderError("framebuffer RGBA8 + DEPTH24_STENCIL8 of " + std::to_string(width) + "x" +
                      std::to_string(height) + " is not complete");
  fb_width_ = width;
  fb_height_ = height;
}

void GlRaycaster::drawCoverageStencil(const Eigen::Matrix4f& clip, const Eigen::Matrix4f& model, int bit) {
  // Both faces of each box: a mirrored box (det M = -1) winds the other way, and
  // the stencil only needs the union of covered pixels.
  glUseProgram(mirror_program_);
  glUniformMatrix4fv(loc(mirror_program_, "u_clip_from_patient"), 1, GL_FALSE, clip.data());
  glUniformMatrix4fv(loc(mirror_program_, "u_model"), 1, GL_FALSE, model.data());
  glBindBuffer(GL_ARRAY_BUFFER, coverage_vbo_);
  glEnableVertexAttribArray(0);
  glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, 0, nullptr);
  glDisable(GL_CULL_FACE);
  glEnable(GL_STENCIL_TEST);
  glStencilMask(static_cast<GLuint>(bit));
  glStencilFunc(GL_ALWAYS, bit, 0xff);
  glStencilOp(GL_KEEP, GL_KEEP, GL_REPLACE);
  glColorMask(GL_FALSE, GL_FALSE, GL_FALSE, GL_FALSE);
  glDrawArrays(GL_TRIANGLES, 0, coverage_vertices_);
  glColorMask(GL_TRUE, GL_TRUE, GL_TRUE, GL_TRUE);
  glDisableVertexAttribArray(0);
  glStencilMask(0xff);
}

void GlRaycaster::drawMirrorStencil(const Scene& scene, const Eigen::Matrix4f& clip) {
  // The face as a fan, wound counter-clockwise seen from its front. The framebuffer
  // is a mirror image of the source's view (docs/geometry.md), so front faces are
  // clockwise there: with back faces culled, a mirror turned away is not drawn.
  const MirrorPose& pose = scene.mirror.pose;
  const Eigen::Vector3d y = pose.axes.col(1), z = pose.axes.col(2);
  std::vector<float> vertices;
  auto push = [&](const Eigen::Vector3d& p) {
    for (int k = 0; k < 3; ++k) vertices.push_back(static_cast<float>(p[k]));
  };
  if (scene.mirror.shape == MirrorShape::Circle) {
    // A polygon that contains the circle, so the analytic edge test decides.
    const int n = 96;
    const double r = pose.half_size_mm.x() / std::cos(std::numbers::pi / n);
    for (int i = 0; i < n; ++i) {
      const double a = 2.0 * std::numbers::pi * i / n;
      push(pose.center + r * (std::cos(a) * y + std::sin(a) * z));
    }
  } else {
    const double hy = pose.half_size_mm.x(), hz = pose.half_size_mm.y();
    push(pose.center + hy * y + hz * z);
    push(pose.center - hy * y + hz * z);
    push(pose.center - hy * y - hz * z);
    push(pose.center + hy * y - hz * z);
  }
  glUseProgram(mirror_program_);
  glUniformMatrix4fv(loc(mirror_program_, "u_clip_from_patient"), 1, GL_FALSE, clip.data());  // column-major
  const Eigen::Matrix4f identity = Eigen::Matrix4f::Identity();
  glUniformMatrix4fv(loc(mirror_program_, "u_model"), 1, GL_FALSE, identity.data());
  glBindBuffer(GL_ARRAY_BUFFER, mirror_vbo_);
  glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(vertices.size() * sizeof(float)), vertices.data(),
               GL_STREAM_DRAW);
  glEnableVertexAttribArray(0);
  glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, 0, nullptr);
  glEnable(GL_CULL_FACE);
  glCullFace(GL_BACK);
  glFrontFace(GL_CW);
  glEnable(GL_STENCIL_TEST);
  glStencilMask(kStencilMirror);
  glStencilFunc(GL_ALWAYS, kStencilMirror, 0xff);
  glStencilOp(GL_KEEP, GL_KEEP, GL_REPLACE);
  glColorMask(GL_FALSE, GL_FALSE, GL_FALSE, GL_FALSE);
  glDrawArrays(GL_TRIANGLE_FAN, 0, static_cast<GLsizei>(vertices.size() / 3));
  glColorMask(GL_TRUE, GL_TRUE, GL_TRUE, GL_TRUE);
  glDisableVertexAttribArray(0);
  glDisable(GL_CULL_FACE);
  glStencilMask(0xff);
}

void GlRaycaster::setRayUniforms(const Scene& scene, bool mirror_pass, bool mirror_empty) {
  const unsigned p = raycast_program_;
  const CarmView& v = scene.view;
  const RenderSettings& s = scene.settings;
  glUniform2f(loc(p, "u_size"), static_cast<float>(v.detector.width), static_cast<float>(v.detector.height));
  set3(p, "u_source", v.source);
  set3(p, "u_detector_center", v.detector_center);
  set3(p, "u_du", v.u * v.detector.spacing_col_mm);
  set3(p, "u_dv", v.v * v.detector.spacing_row_mm);
  glUniform2f(loc(p, "u_principal"), static_cast<float>(v.detector.cx), static_cast<float>(v.detector.cy));
  set3(p, "u_beam", v.beam);

  const Eigen::Matrix3d a = geometry_.direction * geometry_.spacing.asDiagonal();
  const Eigen::Matrix3d a_inv = a.inverse();
  Eigen::Matrix4f voxel_from_patient = Eigen::Matrix4f::Identity();
  voxel_from_patient.topLeftCorner<3, 3>() = a_inv.cast<float>();
  voxel_from_patient.topRightCorner<3, 1>() = (-a_inv * geometry_.origin).cast<float>();
  glUniformMatrix4fv(loc(p, "u_voxel_from_patient"), 1, GL_FALSE, voxel_from_patient.data());
  const Eigen::Matrix3f gradient_to_patient = a_inv.transpose().cast<float>();
  glUniformMatrix3fv(loc(p, "u_gradient_to_patient"), 1, GL_FALSE, gradient_to_patient.data());
  glUniform3f(loc(p, "u_dims"), static_cast<float>(geometry_.dims.x()), static_cast<float>(geometry_.dims.y()),
              static_cast<float>(geometry_.dims.z()));
  glUniform3fv(loc(p, "u_occupied_min"), 1, occupied_min_);
  glUniform3fv(loc(p, "u_occupied_max"), 1, occupied_max_);

  set1i(p, "u_encoding", static_cast<int>(s.encoding));
  set1i(p, "u_occlusive", s.compositing == Compositing::Occlusive);
  set1f(p, "u_w", s.occlusion_w);
  float table[256];
  for (int i = 0; i < 256; ++i)
    table[i] = static_cast<float>(sourceOpacity(i / 255.0, s.threshold, s.opacity_per_mm, s.step_mm));
  glUniform1fv(loc(p, "u_opacity_table[0]"), 256, table);
  set1f(p, "u_gradient_scale", s.gradient_scale);
  set1f(p, "u_contour_exponent", s.contour_exponent);
  set1f(p, "u_step", s.step_mm);
  set1i(p, "u_depth_fade", s.depth_fade);
  set1i(p, "u_roi_enabled", s.roi_enabled);
  glUniform4f(loc(p, "u_roi"), static_cast<float>(s.roi_center.x()), static_cast<float>(s.roi_center.y()),
              static_cast<float>(s.roi_center.z()), static_cast<float>(s.roi_radius_mm));
  set1f(p, "u_roi_factor", s.roi_outside_factor);
  const auto range = depthRange(scene, geometry_);
  glUniform2f(loc(p, "u_depth_range"), static_cast<float>(range.first), static_cast<float>(range.second));
  set1i(p, "u_skip_empty", s.empty_space_skipping);
  set1i(p, "u_early_exit", s.early_termination);

  set1i(p, "u_mirror_pass", mirror_pass);
  set1i(p, "u_mirror_empty", mirror_empty);
  const MirrorPose& m = scene.mirror.pose;
  set3(p, "u_mirror_c", m.center);
  set3(p, "u_mirror_n", m.normal());
  set3(p, "u_mirror_y", m.axes.col(1));
  set3(p, "u_mirror_z", m.axes.col(2));
  glUniform2f(loc(p, "u_mirror_half"), static_cast<float>(m.half_size_mm.x()), static_cast<float>(m.half_size_mm.y()));
  set1i(p, "u_mirror_circle", scene.mirror.shape == MirrorShape::Circle);
  set1f(p, "u_mirror_rim", scene.mirror.rim_mm);
  const auto& bg = scene.mirror.background;
  glUniform4f(loc(p, "u_mirror_background"), static_cast<float>(bg[0]), static_cast<float>(bg[1]),
              static_cast<float>(bg[2]), static_cast<float>(bg[3]));
  glUniform4f(loc(p, "u_mirror_rim_colour"), static_cast<float>(kMirrorRim[0]), static_cast<float>(kMirrorRim[1]),
              static_cast<float>(kMirrorRim[2]), static_cast<float>(kMirrorRim[3]));
  set1i(p, "u_volume", 0);
  set1i(p, "u_bricks", 1);
}

Layer GlRaycaster::render(const Scene& scene) {
  if (!hasVolume()) throw RenderError("no volume to render");
  const RenderSettings& st = scene.settings;
  // A zero step would never end a ray; an absurd framebuffer would exhaust memory;
  // a volume metres away would need more samples than a ray may take.
  if ((scene.view.source - geometry_.voxelToPatient(0.5 * geometry_.dims.cast<double>())).norm() > 5000.0)
    throw RenderError("the volume lies more than 5 m from the X-ray source: check its origin and the table offset");
  if (!(st.step_mm >= 0.01 && st.step_mm <= 10.0))
    throw RenderError("step_mm = " + std::to_string(st.step_mm) + ": must be within [0.01, 10]");
  if (scene.view.detector.width > 8192 || scene.view.detector.height > 8192)
    throw RenderError("a layer of " + std::to_string(scene.view.detector.width) + "x" +
                      std::to_string(scene.view.detector.height) + " pixels: at most 8192 per side");
  context_.makeCurrent();
  const int w = scene.view.detector.width, h = scene.view.detector.height;
  ensureFramebuffer(w, h);
  ensureBricks(scene.settings);

  glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
  glViewport(0, 0, w, h);
  glDisable(GL_DEPTH_TEST);
  glDisable(GL_BLEND);
  glClearColor(0, 0, 0, 0);
  glClearStencil(0);
  glClear(GL_COLOR_BUFFER_BIT | GL_STENCIL_BUFFER_BIT);
  glBindVertexArray(vao_);

  // Stencil: which pixels show the mirror's face, and which rays (straight, or
  // reflected by the mirror) can meet an occupied brick at all.
  const bool mirror = scene.mirror.enabled;
  const bool skip = scene.settings.empty_space_skipping;
  const CarmView& view = scene.view;
  const Eigen::Matrix4f clip = view.glClipFromPatient(1.0, 8.0 * view.angulation.sid_mm).cast<float>();
  if (skip) {
    drawCoverageStencil(clip, Eigen::Matrix4f::Identity(), kStencilHits);
    if (mirror) drawCoverageStencil(clip, scene.mirror.pose.reflection().cast<float>(), kStencilMirrorHits);
  }
  if (mirror) drawMirrorStencil(scene, clip);

  glActiveTexture(GL_TEXTURE0);
  glBindTexture(GL_TEXTURE_3D, volume_texture_);
  glActiveTexture(GL_TEXTURE1);
  glBindTexture(GL_TEXTURE_3D, brick_texture_);
  glUseProgram(raycast_program_);
  glStencilOp(GL_KEEP, GL_KEEP, GL_KEEP);
  glEnable(GL_STENCIL_TEST);
  struct Pass {
    bool mirror_pass, mirror_empty;
    GLint ref;
    GLuint mask;
  };
  std::vector<Pass> passes;
  const GLuint m = mirror ? kStencilMirror : 0;
  if (skip) {
    passes.push_back({false, false, kStencilHits, m | kStencilHits});  // straight rays that can hit
    if (mirror) {
      passes.push_back({true, false, kStencilMirror | kStencilMirrorHits, kStencilMirror | kStencilMirrorHits});
      passes.push_back({true, true, kStencilMirror, kStencilMirror | kStencilMirrorHits});  // face only
    }
  } else {
    passes.push_back({false, false, 0, m});
    if (mirror) passes.push_back({true, false, kStencilMirror, kStencilMirror});
  }
  for (const Pass& pass : passes) {
    glStencilFunc(GL_EQUAL, pass.ref, pass.mask);
    setRayUniforms(scene, pass.mirror_pass, pass.mirror_empty);
    glDrawArrays(GL_TRIANGLES, 0, 3);
  }
  glDisable(GL_STENCIL_TEST);

  Layer layer{w, h, std::vector<std::uint8_t>(static_cast<size_t>(w) * h * 4)};
  std::vector<std::uint8_t> bottom_up(layer.rgba.size());
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  glReadPixels(0, 0, w, h, GL_RGBA, GL_UNSIGNED_BYTE, bottom_up.data());
  if (const GLenum err = glGetError(); err != GL_NO_ERROR)
    throw RenderError("rendering failed with GL error " + std::to_string(err));
  const size_t row_bytes = static_cast<size_t>(w) * 4;
  for (int r = 0; r < h; ++r)
    std::copy_n(&bottom_up[static_cast<size_t>(h - 1 - r) * row_bytes], row_bytes, &layer.rgba[r * row_bytes]);
  return layer;
}

}  // namespace carmd
