#include "bench/bench_frame_path.hpp"

#include <chrono>
#include <iostream>
#include <nlohmann/json.hpp>

#include "daemon/live.hpp"
#include <optional>
#include <string>
#include <vector>

#include "bench/timing.hpp"
#include "core/mirror_controller.hpp"
#include "core/time.hpp"
#include "daemon/compositor.hpp"
#include "daemon/config.hpp"
#include "daemon/pipeline.hpp"
#include "render/cpu_overlay.hpp"
#include "render/egl_context.hpp"
#include "render/layer_renderer.hpp"
#include "sim/scenario.hpp"

namespace carmd {

using nlohmann::json;

int benchFramePath(const BenchFramePathFlags& flags) {
  Config config = loadConfig(std::nullopt);
  // Same field of view at any size: scale the pixel pitch.
  const double spacing = 0.3 * 512.0 / flags.size;
  config.detector = Detector::centered(flags.size, flags.size, spacing);
  const sim::Scenario world = sim::buildScenario(config.sim, Eigen::Vector3d::Zero());
  const Eigen::Vector3d soi = world.model.spots_of_interest.front();

  Frame frame;
  frame.image = world.fluoro->expose(makeCarmView(config.angulation, config.detector), 0);
  const std::optional<Timed<Angulation>> angulation = Timed<Angulation>{0, config.angulation};

  std::vector<double> publish_ms;  // what the status and the preview add per frame (mirror on, no layer)
  auto timeCompose = [&](bool mirror_on, LayerRenderer* renderer, Live* live = nullptr) {
    Config c = config;
    c.overlay_style.mirror_enabled = mirror_on;
    MirrorController mirror(c.mirror);
    Compositor compositor(c, c.detector, world.model, soi, world.model.spot_radii_mm.front(), mirror, renderer, false);
    TrackedRegistration machine;  // the pose as stored: no tracker in this benchmark
    machine.shown = machine.last_attempt = machineRegistration(Eigen::Matrix4d::Identity(), 0);
    auto compose = [&] {
      return compositor.compose(frame, angulation, compositor.judgeGeometry(frame, angulation, frame.t_capture_ns),
                                machine);
    };
    if (renderer) {  // a first layer exists before timing, as in a running daemon
      compose();
      renderer->waitFor(renderer->stats().requests, std::chrono::seconds(60));
    }
    std::vector<double> ms;
    for (int i = 0; i < flags.iterations + 10; ++i) {
      frame.sequence = static_cast<std::uint64_t>(i);
      const TimeNs t0 = monotonicNowNs();
      mirror.apply({0, MirrorAction::Orbit, 1.0, 0.0});
      OutputFrame out = compose();
      const TimeNs t1 = monotonicNowNs();
      if (i >= 10) ms.push_back(static_cast<double>(t1 - t0) / kNsPerMs);  // 10 warm-up frames
      if (live) {
        // As the frame loop does when a frame leaves, with a viewer on the page.
        live->preview.waitNewer(~std::uint64_t{0}, std::chrono::milliseconds(0));  // someone watches
        const TimeNs p0 = monotonicNowNs();
        if (live->preview.wanted(p0)) live->preview.offer(out.bgr, out.record.seq, out.record.t_capture_ns, p0);
        live->status.frameOut(0, out.record, PlaneCounters{});
        if (i >= 10) publish_ms.push_back(static_cast<double>(monotonicNowNs() - p0) / kNsPerMs);
      }
    }
    return timingStats(ms);
  };
  // Baseline in the same process: the bare window/level conversion every frame needs.
  std::vector<double> base_ms;
  for (int i = 0; i < flags.iterations + 10; ++i) {
    cv::Mat bgr;
    const TimeNs t0 = monotonicNowNs();
    greyToBgr(frame.image, 0, 0, bgr);
    const TimeNs t1 = monotonicNowNs();
    if (i >= 10) base_ms.push_back(static_cast<double>(t1 - t0) / kNsPerMs);
  }
  const TimingStats base = timingStats(base_ms);
  // The surfaces' share: a 60 fps preview (the most http.preview_fps allows) and the status.
  Config live_config = config;
  live_config.http.preview_fps = 60.0;
  Live live(live_config);
  live.status.runStarted({"A"}, nullptr, false);
  const TimingStats with_mirror = timeCompose(true, nullptr, &live);
  const TimingStats publish = timingStats(publish_ms);
  const TimingStats without_mirror = timeCompose(false, nullptr);
  // With the 3D layer: composite of the newest GL layer while the render thread
  // keeps re-rendering the orbiting mirror on the same cores.
  std::optional<TimingStats> with_layer;
  std::string layer_error;
  try {
    LayerRenderer renderer(world.volume, 0.0, 1.0, config.egl_device);
    with_layer = timeCompose(true, &renderer);
  } catch (const RenderError& e) {
    layer_error = e.what();
  }
  json out = {{"benchmark", "frame-path"},
              {"size", flags.size},
              {"iterations", flags.iterations},
              {"compose_mirror_on", timingJson(with_mirror)},
              {"compose_mirror_off", timingJson(without_mirror)},
              {"baseline_window_level", timingJson(base)},
              {"compose_gl_layer_mirror_on", with_layer ? timingJson(*with_layer) : json(layer_error)},
              {"ratio_median_mirror_on_vs_baseline", with_mirror.median / base.median},
              // LiveStatus::frameOut every frame and PreviewEncoder::offer (a copy) at <= 60 fps, after
              // each compose_mirror_on frame; the encoding itself runs on the preview's own thread.
              {"live_publish", timingJson(publish)},
              {"preview_frames", {{"offered", live.preview.counters().offered},
                                  {"encoded", live.preview.counters().encoded},
                                  {"superseded", live.preview.counters().superseded}}},
              {"ratio_median_publish_vs_compose", publish.median / with_mirror.median}};
  std::cout << out.dump(2) << "\n";
  return 0;
}

}  // namespace carmd
