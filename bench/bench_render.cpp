#include "bench/bench_render.hpp"

#include <spdlog/spdlog.h>

#include <iostream>
#include <nlohmann/json.hpp>
#include <optional>
#include <vector>

#include "bench/timing.hpp"
#include "core/mirror_controller.hpp"
#include "core/time.hpp"
#include "daemon/config.hpp"
#include "daemon/pipeline.hpp"
#include "render/egl_context.hpp"
#include "render/gl_raycaster.hpp"
#include "sim/phantom.hpp"
#include "sim/scenario.hpp"

namespace carmd {

using nlohmann::json;

int benchRender(const BenchRenderFlags& flags) {
  const Config config = loadConfig(std::nullopt);
  auto context = EglContext::create(config.egl_device);
  GlRaycaster caster(*context);
  json cases = json::array();
  for (const int dim : flags.quick ? std::vector<int>{256} : std::vector<int>{256, 512}) {
    // The same phantom in a 128 mm cube: 0.5 mm voxels at 256^3, 0.25 mm at 512^3.
    sim::ScenarioParams params = config.sim;
    const sim::VesselPhantom phantom = sim::generatePhantom(params.phantom, Eigen::Vector3d::Zero());
    const Volume volume = sim::voxelize(phantom, 128.0 / dim, Eigen::Vector3d::Zero(), dim);
    size_t occupied = 0;
    for (float v : volume.data) occupied += v > 0.0f;
    caster.setVolume(volume, 0.0, 1.0);
    const Eigen::Vector3d soi = phantom.aneurysms.front().center;
    for (const int size : flags.quick ? std::vector<int>{512} : std::vector<int>{512, 1024}) {
      const CarmView view =
          makeCarmView(config.angulation, Detector::centered(size, size, 0.3 * 512.0 / size));
      MirrorState ms;
      ms.distance_mm = config.mirror.distance_mm;
      ms.half_size_mm = config.mirror.half_size_mm;
      ms.azimuth_deg = 60;
      const MirrorFrame mirror = MirrorController(ms).frame(view, soi);
      for (const bool mirror_on : {false, true}) {
        auto timeCase = [&](bool fast) {
          Scene scene{view, {}, {}};
          scene.settings.roi_center = soi;
          scene.settings.empty_space_skipping = fast;
          scene.settings.early_termination = fast;
          scene.mirror.enabled = mirror_on;
          scene.mirror.pose = mirror.pose;
          caster.render(scene);  // warm-up: shader variants, brick map
          std::vector<double> ms_list;
          for (int i = 0; i < flags.iterations; ++i) {
            const TimeNs t0 = monotonicNowNs();
            caster.render(scene);
            ms_list.push_back(static_cast<double>(monotonicNowNs() - t0) / kNsPerMs);
          }
          return timingStats(ms_list);
        };
        const TimingStats fast = timeCase(true);
        const std::optional<TimingStats> brute = flags.no_brute_force ? std::nullopt : std::optional(timeCase(false));
        cases.push_back({{"volume", dim},
                         {"occupied_fraction", static_cast<double>(occupied) / static_cast<double>(volume.data.size())},
                         {"image", size},
                         {"mirror", mirror_on},
                         {"layer", timingJson(fast)},
                         {"brute_force", brute ? timingJson(*brute) : json(nullptr)},
                         {"speedup_median", brute ? json(brute->median / fast.median) : json(nullptr)}});
        spdlog::info("{}^3 at {}^2, mirror {}: {:.1f} ms (brute force {:.1f} ms)", dim, size, mirror_on ? "on" : "off",
                     fast.median, brute ? brute->median : 0.0);
      }
    }
  }
  const json out = {{"benchmark", "render"},
                    {"gl_renderer", context->info().gl_renderer},
                    {"gl_version", context->info().gl_version},
                    {"egl_platform", context->info().platform},
                    {"iterations", flags.iterations},
                    {"cases", cases}};
  std::cout << out.dump(2) << "\n";
  return 0;
}

}  // namespace carmd
