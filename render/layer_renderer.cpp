#include "render/layer_renderer.hpp"

#include "core/time.hpp"
#include "render/gl_raycaster.hpp"

namespace carmd {

bool sameScene(const Scene& a, const Scene& b) {
  const RenderSettings &s = a.settings, &t = b.settings;
  const bool settings = s.encoding == t.encoding && s.compositing == t.compositing && s.occlusion_w == t.occlusion_w && s.threshold == t.threshold &&
                        s.opacity_per_mm == t.opacity_per_mm && s.gradient_scale == t.gradient_scale &&
                        s.contour_exponent == t.contour_exponent && s.step_mm == t.step_mm &&
                        s.depth_fade == t.depth_fade && s.roi_enabled == t.roi_enabled &&
                        s.roi_center == t.roi_center && s.roi_radius_mm == t.roi_radius_mm &&
                        s.roi_outside_factor == t.roi_outside_factor &&
                        s.empty_space_skipping == t.empty_space_skipping &&
                        s.early_termination == t.early_termination;
  const MirrorSpec &m = a.mirror, &n = b.mirror;
  const bool mirror = m.enabled == n.enabled &&
                      (!m.enabled || (m.shape == n.shape && m.pose.center == n.pose.center &&
                                      m.pose.axes == n.pose.axes && m.pose.half_size_mm == n.pose.half_size_mm &&
                                      m.rim_mm == n.rim_mm && m.background == n.background));
  const Detector &d = a.view.detector, &e = b.view.detector;
  const bool view = a.view.P == b.view.P && d.width == e.width && d.height == e.height;
  return settings && mirror && view;
}

LayerRenderer::LayerRenderer(const Volume& volume, double value_min, double value_max, int egl_device) {
  // The context lives on the worker thread: created there, current there, freed there.
  Worker<Scene, RenderedLayer>::Hooks hooks;
  hooks.begin = [this, &volume, value_min, value_max, egl_device] {
    try {
      context_ = EglContext::create(egl_device);
      caster_ = std::make_unique<GlRaycaster>(*context_);
      caster_->setVolume(volume, value_min, value_max);
      egl_info_ = context_->info();
    } catch (...) {
      caster_.reset();  // on this thread, where the context was made
      context_.reset();
      throw;
    }
  };
  hooks.handle = [this](Scene& scene, std::uint64_t version) { return render(scene, version); };
  hooks.end = [this] {
    caster_.reset();
    context_.reset();
  };
  try {
    worker_.start(std::move(hooks));  // returns once the volume is uploaded, or rethrows
  } catch (const std::exception& e) {
    throw RenderError(e.what());
  }
}

LayerRenderer::~LayerRenderer() { worker_.stop(); }

std::uint64_t LayerRenderer::request(const Scene& scene) {
  std::lock_guard lock(mutex_);
  ++requests_;
  if (last_requested_ && sameScene(*last_requested_, scene)) return last_version_;
  last_requested_ = scene;
  last_version_ = worker_.submit(scene);
  return last_version_;
}

std::optional<RenderedLayer> LayerRenderer::latest() const { return worker_.latest(); }

std::optional<RenderedLayer> LayerRenderer::waitFor(std::uint64_t version, std::chrono::milliseconds timeout) {
  worker_.waitFor(version, timeout);
  return worker_.latest();
}

LayerRendererStats LayerRenderer::stats() const {
  const WorkerCounters c = worker_.counters();
  std::lock_guard lock(mutex_);
  return {requests_, renders_, c.superseded, failures_};
}

std::string LayerRenderer::lastError() const {
  std::lock_guard lock(mutex_);
  return last_error_;
}

std::optional<RenderedLayer> LayerRenderer::render(Scene& scene, std::uint64_t version) {
  const TimeNs t0 = monotonicNowNs();
  try {
    auto layer = std::make_shared<const Layer>(caster_->render(scene));
    const double ms = static_cast<double>(monotonicNowNs() - t0) / kNsPerMs;
    {
      std::lock_guard lock(mutex_);
      ++renders_;
    }
    return RenderedLayer{std::move(layer), std::move(scene), version, ms};
  } catch (const std::exception& e) {
    // The last good layer stays; the failure is counted and reported.
    std::lock_guard lock(mutex_);
    ++failures_;
    last_error_ = e.what();
    return std::nullopt;
  }
}

}  // namespace carmd
