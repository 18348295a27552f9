#pragma once
// The 3D layer service the daemon asks: a thread that owns the EGL context and
// the ray caster, re-renders only when the scene changes, and keeps the newest
// finished layer. Asking never blocks the frame path; a step-mode (deterministic)
// caller may wait for the layer of a given scene.
#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "core/volume.hpp"
#include "core/worker.hpp"
#include "render/egl_context.hpp"
#include "render/raycast_scene.hpp"

namespace carmd {

class GlRaycaster;

struct RenderedLayer {
  std::shared_ptr<const Layer> layer;
  Scene scene;                 // what it shows
  std::uint64_t version = 0;   // the request it answers
  double render_ms = 0.0;
};

struct LayerRendererStats {
  std::uint64_t requests = 0;
  std::uint64_t renders = 0;
  std::uint64_t superseded = 0;  // requests replaced by a newer scene before rendering
  std::uint64_t failures = 0;
};

class LayerRenderer {
 public:
  // Starts the thread, creates the context and uploads the volume there; throws
  // RenderError (no EGL, shader log, volume refused) before returning.
  LayerRenderer(const Volume& volume, double value_min, double value_max, int egl_device = -1);
  ~LayerRenderer();
  LayerRenderer(const LayerRenderer&) = delete;
  LayerRenderer& operator=(const LayerRenderer&) = delete;

  // Asks for the layer of `scene`; returns its version. An unchanged scene keeps
  // the version it had and renders nothing.
  std::uint64_t request(const Scene& scene);
  // The newest finished layer, whatever scene it shows.
  std::optional<RenderedLayer> latest() const;
  // Waits until the request `version` (or a newer one) was rendered or failed;
  // returns the newest good layer.
  std::optional<RenderedLayer> waitFor(std::uint64_t version, std::chrono::milliseconds timeout);

  const EglInfo& eglInfo() const { return egl_info_; }
  LayerRendererStats stats() const;
  std::string lastError() const;

 private:
  std::optional<RenderedLayer> render(Scene& scene, std::uint64_t version);

  // Touched only by the worker thread (created, used and freed there).
  std::unique_ptr<EglContext> context_;
  std::unique_ptr<GlRaycaster> caster_;
  EglInfo egl_info_;  // written before start() returns

  mutable std::mutex mutex_;  // the request side and the counters
  std::optional<Scene> last_requested_;
  std::uint64_t last_version_ = 0;
  std::uint64_t requests_ = 0, renders_ = 0, failures_ = 0;
  std::string last_error_;
  Worker<Scene, RenderedLayer> worker_;  // last: stopped before the rest goes
};

// Same scene: nothing that changes the picture differs.
bool sameScene(const Scene& a, const Scene& b);

}  // namespace carmd
