// The EGL ray caster on this machine's GL (llvmpipe in CI): geometry against P,
// the CPU reference, the mirror's properties, and bad input.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <memory>

#include "core/mirror_controller.hpp"
#include "render/cpu_raycaster.hpp"
#include "render/depth_encoding.hpp"
#include "render/gl_raycaster.hpp"
#include "render/gl_shader.hpp"
#include "render/layer_renderer.hpp"
#include "sim/phantom.hpp"

using namespace carmd;

namespace {

EglContext& context() {
  static std::unique_ptr<EglContext> ctx = EglContext::create();
  return *ctx;
}

Volume ballVolume(const Eigen::Vector3d& center, double radius, double voxel = 0.5, int dim = 64) {
  sim::VesselPhantom only;
  only.aneurysms.push_back({center, radius, -1});
  return sim::voxelize(only, voxel, center, dim);
}

Scene sceneFor(double primary, double secondary, int size, double spacing) {
  Angulation a;
  a.primary_deg = primary;
  a.secondary_deg = secondary;
  Scene s{makeCarmView(a, Detector::centered(size, size, spacing)), {}, {}};
  s.settings.roi_enabled = false;
  return s;
}

Eigen::Vector2d alphaCentroid(const Layer& layer) {
  double sum = 0, sx = 0, sy = 0;
  for (int r = 0; r < layer.height; ++r)
    for (int c = 0; c < layer.width; ++c) {
      const double a = layer.rgba[(static_cast<size_t>(r) * layer.width + c) * 4 + 3];
      sum += a;
      sx += a * c;
      sy += a * r;
    }
  return {sx / sum, sy / sum};
}

// Differences over the pixels that either image draws (empty background would
// dilute the figures), in 1/255.
struct Difference {
  double mean = 0;    // mean |a - b| over the channels of drawn pixels
  double over16 = 0;  // fraction of those channel values differing by more than 16
  size_t drawn = 0;   // pixels compared
};
Difference compare(const Layer& a, const Layer& b) {
  Difference d;
  size_t values = 0;
  for (size_t p = 0; p < a.rgba.size(); p += 4) {
    if (a.rgba[p + 3] == 0 && b.rgba[p + 3] == 0) continue;
    ++d.drawn;
    for (size_t k = 0; k < 4; ++k) {
      const int diff = std::abs(int(a.rgba[p + k]) - int(b.rgba[p + k]));
      d.mean += diff;
      d.over16 += diff > 16;
      ++values;
    }
  }
  d.mean /= static_cast<double>(std::max<size_t>(values, 1));
  d.over16 /= static_cast<double>(std::max<size_t>(values, 1));
  return d;
}

}  // namespace

TEST(EglContext, GivesAnOpenGl45CoreContextHeadless) {
  const EglInfo& info = context().info();
  EXPECT_FALSE(info.gl_renderer.empty());
  EXPECT_EQ(info.gl_version.rfind("4.", 0), 0u) << info.gl_version;
  EXPECT_TRUE(info.platform == "device" || info.platform == "surfaceless");
  RecordProperty("gl_renderer", info.gl_renderer);
}

TEST(EglContext, ABadDeviceIndexIsAClearError) {
  try {
    EglContext::create(999);
    FAIL() << "device 999 should not exist";
  } catch (const RenderError& e) {
    EXPECT_NE(std::string(e.what()).find("999"), std::string::npos) << e.what();
  }
  context().makeCurrent();
}

TEST(GlRaycaster, ABrightBallLandsOnItsProjectionAtEveryAngulation) {
  GlRaycaster caster(context());
  const Eigen::Vector3d X(18.0, -11.0, 25.0);  // off-centre: catches either image flip
  caster.setVolume(ballVolume(X, 3.0), 0.0, 1.0);
  for (const auto& [p, s] : std::vector<std::pair<double, double>>{{0, 0}, {30, 15}, {-45, -20}, {90, 0}, {120, 35}}) {
    const Scene scene = sceneFor(p, s, 160, 1.0);
    const Layer layer = caster.render(scene);
    const Eigen::Vector2d centroid = alphaCentroid(layer), expected = scene.view.project(X);
    EXPECT_LT((centroid - expected).norm(), 0.5) << p << "/" << s << " centroid " << centroid.transpose()
                                                 << " P.X " << expected.transpose();
  }
}

class RenderedPhantom : public ::testing::Test {
 protected:
  void SetUp() override {
    sim::PhantomParams params;
    params.generations = 3;
    phantom_ = sim::generatePhantom(params, Eigen::Vector3d::Zero());
    volume_ = sim::voxelize(phantom_, 1.0, Eigen::Vector3d::Zero(), 128);
    soi_ = phantom_.aneurysms.front().center;
  }
  Scene alignedScene(int size, MirrorShape shape) const {
    Scene scene = sceneFor(30, 15, size, 0.3 * 512.0 / size);
    scene.settings.roi_enabled = true;
    scene.settings.roi_center = soi_;
    scene.settings.roi_radius_mm = 30;
    MirrorState st;
    st.distance_mm = 40;
    st.half_size_mm = 18;
    st.azimuth_deg = 60;
    const MirrorFrame f = MirrorController(st).frame(scene.view, soi_);
    scene.mirror.enabled = true;
    scene.mirror.shape = shape;
    scene.mirror.pose = f.pose;
    return scene;
  }
  sim::VesselPhantom phantom_;
  Volume volume_;
  Eigen::Vector3d soi_;
};

TEST_F(RenderedPhantom, GpuMatchesTheCpuReference) {
  // Tolerance, over the drawn pixels: mean < 0.5/255 and under 0.5 % of values
  // off by more than 16/255. The GPU filters the same 8-bit texels with its own
  // weight precision in float; the reference works in double. Edge pixels of the
  // mirror (stencil coverage vs the exact face) account for most large differences.
  GlRaycaster caster(context());
  caster.setVolume(volume_, 0.0, 1.0);
  const NormalisedVolume reference = normaliseVolume(volume_, 0.0, 1.0);
  struct Variant {
    const char* name;
    void (*apply)(Scene&);
  };
  const Variant variants[] = {
      {"RGB occlusive rectangle", [](Scene&) {}},
      {"HSI front-to-back circle",
       [](Scene& s) {
         s.settings.encoding = DepthEncoding::HSI;
         s.settings.compositing = Compositing::FrontToBack;
         s.mirror.shape = MirrorShape::Circle;
       }},
      {"RB w=0 depth fade",
       [](Scene& s) {
         s.settings.encoding = DepthEncoding::RB;
         s.settings.occlusion_w = 0.0;
         s.settings.depth_fade = true;
       }},
      {"GRAY exponent 2, ROI off",
       [](Scene& s) {
         s.settings.encoding = DepthEncoding::GRAY;
         s.settings.contour_exponent = 2.0;
         s.settings.roi_enabled = false;
       }},
      {"low threshold",
       [](Scene& s) { s.settings.threshold = 0.1; }},
  };
  for (const Variant& v : variants) {
    Scene scene = alignedScene(96, MirrorShape::Rectangle);
    v.apply(scene);
    const Difference d = compare(caster.render(scene), renderCpu(reference, scene));
    EXPECT_GT(d.drawn, 500u) << v.name;
    EXPECT_LT(d.mean, 0.5) << v.name;
    EXPECT_LT(d.over16, 0.005) << v.name;
    RecordProperty(v.name, std::to_string(d.mean) + " / " + std::to_string(d.over16));
  }
}

TEST_F(RenderedPhantom, EmptySpaceSkippingAndEarlyExitChangeNothingVisible) {
  GlRaycaster caster(context());
  caster.setVolume(volume_, 0.0, 1.0);
  for (const double threshold : {0.5, 0.1})
    for (const double w : {0.7, 0.2, 0.0}) {
      Scene fast = alignedScene(128, MirrorShape::Rectangle);
      fast.settings.threshold = threshold;
      fast.settings.occlusion_w = w;
      Scene brute = fast;
      brute.settings.empty_space_skipping = false;
      brute.settings.early_termination = false;
      const Difference d = compare(caster.render(fast), caster.render(brute));
      EXPECT_LT(d.mean, 0.2) << "threshold " << threshold << " w " << w;
      EXPECT_LT(d.over16, 0.001) << "threshold " << threshold << " w " << w;
    }
}

TEST_F(RenderedPhantom, VesselsBetweenTheSourceAndTheMirrorStayInFront) {
  // A ball on the ray to the mirror centre, halfway to the source: the mirror's
  // face must show it in front of the reflection, as a real mirror would.
  GlRaycaster caster(context());
  Scene scene = alignedScene(128, MirrorShape::Rectangle);
  const Eigen::Vector3d c = scene.mirror.pose.center;
  const Eigen::Vector3d ball = c + 40.0 * (scene.view.source - c).normalized();
  caster.setVolume(ballVolume(ball, 4.0), 0.0, 1.0);
  scene.settings.roi_enabled = false;
  Scene no_mirror = scene;
  no_mirror.mirror.enabled = false;
  const Layer with = caster.render(scene), without = caster.render(no_mirror);
  const Eigen::Vector2d px = scene.view.project(ball);
  const double r_px = 4.0 * scene.view.angulation.sid_mm / scene.view.depth(ball) / scene.view.detector.spacing_col_mm;
  // Its silhouette ring: drawn with the mirror as without it.
  int ring = 0, kept = 0;
  for (int r = 0; r < with.height; ++r)
    for (int col = 0; col < with.width; ++col) {
      const double dist = (Eigen::Vector2d(col, r) - px).norm();
      if (dist < 0.7 * r_px || dist > r_px + 1) continue;
      const size_t i = (static_cast<size_t>(r) * with.width + col) * 4;
      if (without.rgba[i + 3] < 60) continue;
      ++ring;
      kept += std::abs(int(with.rgba[i]) - int(without.rgba[i])) < 40;
    }
  ASSERT_GT(ring, 20);
  EXPECT_GT(kept, ring * 8 / 10) << kept << " of " << ring;
}

TEST_F(RenderedPhantom, TheAneurysmHasTheSameColourInTheMirrorAsInTheOverlay) {
  // §2.5: the mirrored depth vector and origin give a reflected vessel the depth
  // colour of the vessel itself. Only the aneurysm in the volume, so both discs
  // hold nothing else.
  GlRaycaster caster(context());
  const sim::Aneurysm& a = phantom_.aneurysms.front();
  caster.setVolume(ballVolume(a.center, a.radius_mm, 0.5, 96), 0.0, 1.0);
  Scene scene = alignedScene(256, MirrorShape::Rectangle);
  scene.settings.roi_radius_mm = 10;  // a narrow depth range: colours differ strongly with depth
  scene.mirror.background = {0, 0, 0, 0};  // only the reflection counts
  const Layer layer = caster.render(scene);
  auto meanColour = [&](const Eigen::Vector2d& centre, double radius_px) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    double weight = 0;
    for (int r = 0; r < layer.height; ++r)
      for (int c = 0; c < layer.width; ++c) {
        if ((Eigen::Vector2d(c, r) - centre).norm() > radius_px) continue;
        const std::uint8_t* px = &layer.rgba[(static_cast<size_t>(r) * layer.width + c) * 4];
        sum += Eigen::Vector3d(px[0], px[1], px[2]);  // premultiplied: weight by opacity
        weight += px[3];
      }
    return Eigen::Vector3d(sum / std::max(weight, 1.0));
  };
  const double px_per_mm = scene.view.magnification() / scene.view.detector.spacing_col_mm;
  const Eigen::Vector3d direct = meanColour(scene.view.project(a.center), 1.5 * a.radius_mm * px_per_mm);
  // The reflected aneurysm projects onto the mirror centre (§2.2).
  const Eigen::Vector3d mirrored = meanColour(scene.view.project(scene.mirror.pose.center), 1.5 * a.radius_mm * px_per_mm);
  EXPECT_GT(direct.sum(), 0.3);
  EXPECT_GT(mirrored.sum(), 0.3);
  // The mirror sees the ball from another side, so its contour points differ a
  // little in depth: a tolerance of 0.2. Colouring the reflection by the depth of
  // its virtual image (the unmirrored depth vector) would be far off instead.
  EXPECT_LT((direct - mirrored).norm(), 0.2) << direct.transpose() << " vs " << mirrored.transpose();
  const auto range = depthRange(scene, volume_);
  const Eigen::Vector3d virtual_image = transformPoint(scene.mirror.pose.reflection(), a.center);
  const Rgb wrong = encodeDepth(scene.settings.encoding, depthRatio(scene.view.depth(virtual_image), range.first,
                                                                    range.second));
  EXPECT_GT((mirrored - Eigen::Vector3d(wrong[0], wrong[1], wrong[2])).norm(), 0.5);
}

TEST_F(RenderedPhantom, OnlyAMirrorFacingTheSourceShowsAFace) {
  GlRaycaster caster(context());
  caster.setVolume(volume_, 0.0, 1.0);
  Scene scene = alignedScene(128, MirrorShape::Circle);
  auto rimPixels = [&](const Layer& l) {
    int n = 0;
    for (size_t i = 0; i < l.rgba.size(); i += 4)
      n += l.rgba[i + 3] == 255 && std::abs(l.rgba[i + 2] - 255) <= 1 && std::abs(l.rgba[i] - 140) <= 2;
    return n;
  };
  const int facing = rimPixels(caster.render(scene));
  EXPECT_GT(facing, 50);
  scene.mirror.pose.axes.col(0) *= -1.0;  // turn the face away (keep a proper frame)
  scene.mirror.pose.axes.col(2) *= -1.0;
  EXPECT_EQ(rimPixels(caster.render(scene)), 0);
}

TEST(GlRaycaster, ShaderCompileErrorsReportTheDriverLog) {
  context().makeCurrent();
  try {
    linkGlProgram("#version 450 core\nvoid main() { gl_Position = vec4(0); }\n",
                  "#version 450 core\nout vec4 c;\nvoid main() { c = undefined_thing; }\n", "broken");
    FAIL() << "a broken shader compiled";
  } catch (const RenderError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("broken fragment shader does not compile"), std::string::npos) << what;
    EXPECT_NE(what.find("undefined_thing"), std::string::npos) << what;
  }
}

// The display sinks pass their own RenderError subclass (DisplayError); a link that
// fails (a fragment input no vertex output feeds) reports the link log under that type.
struct CallersError : RenderError {
  using RenderError::RenderError;
};

TEST(GlRaycaster, ProgramLinkErrorsReportTheLogAsTheCallersError) {
  context().makeCurrent();
  try {
    linkGlProgram<CallersError>("#version 450 core\nvoid main() { gl_Position = vec4(0); }\n",
                                "#version 450 core\nin vec3 never_written;\nout vec4 c;\n"
                                "void main() { c = vec4(never_written, 1); }\n",
                                "unlinked");
    FAIL() << "a program with an unfed fragment input linked";
  } catch (const CallersError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("unlinked program does not link"), std::string::npos) << what;
    EXPECT_NE(what.find("never_written"), std::string::npos) << what;
  }
}

TEST(GlRaycaster, ABadVolumeIsRefusedAndTheLastGoodOneStays) {
  GlRaycaster caster(context());
  const Eigen::Vector3d X(0, 0, 0);
  caster.setVolume(ballVolume(X, 3.0), 0.0, 1.0);
  Volume absurd;
  absurd.dims = {4096, 4096, 4096};
  EXPECT_THROW(caster.setVolume(absurd, 0, 1), RenderError);
  Volume inconsistent = ballVolume(X, 3.0);
  inconsistent.data.resize(10);
  EXPECT_THROW(caster.setVolume(inconsistent, 0, 1), RenderError);
  const Layer layer = caster.render(sceneFor(0, 0, 96, 1.0));
  EXPECT_LT((alphaCentroid(layer) - sceneFor(0, 0, 96, 1.0).view.project(X)).norm(), 0.5);
}

TEST(LayerRenderer, RendersOnChangeOnlyAndKeepsTheLastGoodLayerWhenARenderFails) {
  const Eigen::Vector3d X(5, 0, -5);
  LayerRenderer renderer(ballVolume(X, 3.0), 0.0, 1.0);
  const Scene good = sceneFor(20, 10, 96, 1.0);
  const std::uint64_t v1 = renderer.request(good);
  const auto first = renderer.waitFor(v1, std::chrono::seconds(30));
  ASSERT_TRUE(first.has_value());
  EXPECT_EQ(first->version, v1);
  EXPECT_LT((alphaCentroid(*first->layer) - good.view.project(X)).norm(), 0.5);
  EXPECT_EQ(renderer.request(good), v1) << "an unchanged scene is not rendered again";

  Scene bad = good;
  bad.settings.step_mm = 0.0;
  const std::uint64_t v2 = renderer.request(bad);
  EXPECT_GT(v2, v1);
  const auto after = renderer.waitFor(v2, std::chrono::seconds(30));
  ASSERT_TRUE(after.has_value());
  EXPECT_EQ(after->version, v1) << "the last good layer stays";
  EXPECT_EQ(renderer.stats().failures, 1u);
  EXPECT_NE(renderer.lastError().find("step_mm"), std::string::npos) << renderer.lastError();
  EXPECT_EQ(renderer.stats().renders, 1u);
}

TEST(LayerRenderer, NoEglDeviceFailsAtStartWithTheReason) {
  try {
    LayerRenderer renderer(ballVolume(Eigen::Vector3d::Zero(), 3.0), 0.0, 1.0, 42);
    FAIL() << "device 42 should not exist";
  } catch (const RenderError& e) {
    EXPECT_NE(std::string(e.what()).find("42"), std::string::npos) << e.what();
  }
}
