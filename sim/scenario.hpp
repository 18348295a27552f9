#pragma once
// The simulated world of a `carmd run --sim`: a seeded vessel phantom, its
// voxelized contrast volume, the centerline model carmd overlays and the
// fluoroscopy simulator that images it. The aneurysm centres are ground truth.
#include <cstdint>
#include <memory>
#include <optional>

#include "core/vessel_model.hpp"
#include "core/options.hpp"
#include "core/volume.hpp"
#include "sim/catheter.hpp"
#include "sim/fluoro.hpp"
#include "sim/phantom.hpp"

namespace carmd::sim {

struct ScenarioParams {
  PhantomParams phantom;
  int volume_dim = 256;
  double voxel_mm = 0.5;
  FluoroParams fluoro;
  double fps = 15.0;  // frame rate of the simulated fluoroscopy (the frame source's)
  // A catheter advancing to the aneurysm and back (sim/catheter.hpp), in plane A's frames.
  bool catheter = false;
  double catheter_speed_mm_s = 4.0;

  // The configured world ([sim]); fluoro.bits is the detector's, the noise seed follows the seed.
  template <class V>
  void visitFields(V& v) {
    v.field("seed", phantom.seed, "phantom and noise seed: the same seed gives the same run", Range{0, 9.0e15});
    v.field("fps", fps, "frame rate of the simulated fluoroscopy", Range{0.5, 240});
    v.field("generations", phantom.generations, "branching levels of the vessel tree", Range{1, 7});
    v.field("aneurysm_radius_mm", phantom.aneurysm_radius_mm, "saccular aneurysm radius (the spot of interest)",
            Range{0.5, 20});
    v.field("volume_dim", volume_dim, "phantom volume voxels per side", Range{32, 512});
    v.field("voxel_mm", voxel_mm, "phantom voxel size", Range{0.05, 5});
    v.field("photons_per_pixel", fluoro.photons_per_pixel, "unattenuated quanta per pixel (sets quantum noise)",
            Range{1, 1e7});
    v.field("electronic_noise", fluoro.electronic_noise, "detector read noise, quanta (standard deviation)",
            Range{0, 1e4});
    v.field("contrast_mu_per_mm", fluoro.mu_contrast_per_mm,
            "attenuation of the contrast-filled vessels; lower: diluted contrast, as while a catheter is steered",
            Range{0, 10});
    v.field("catheter", catheter, "a catheter advancing through the tree to the aneurysm and back (the live instrument)");
    v.field("catheter_speed_mm_s", catheter_speed_mm_s, "how fast the simulated catheter's tip moves", Range{0.1, 100});
    v.field("shutter_radius", fluoro.shutter_radius_frac,
            "circular shutter radius as a fraction of half the smaller side; 0: none", Range{0, 2});
  }
  // The noise seed of a configured run, derived from the phantom's seed.
  std::uint64_t noiseSeed() const { return phantom.seed * 7919u + 11u; }
};

struct Scenario {
  VesselPhantom phantom;
  Volume volume;
  VesselModel model;
  std::unique_ptr<FluoroSimulator> fluoro;
  std::optional<CatheterPath> catheter;  // with ScenarioParams::catheter: its path (entry to the aneurysm)
};

// The phantom is centred on `center_lps` (the isocentre, so every view sees it).
Scenario buildScenario(const ScenarioParams& params, const Eigen::Vector3d& center_lps);

VesselModel toVesselModel(const VesselPhantom& phantom);

}  // namespace carmd::sim
