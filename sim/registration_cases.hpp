#pragma once
// Simulated test cases for 2D/3D registration in the style of van de Kraats et al.
// (IEEE TMI 24(9), 2005): frame variants of the scenario's phantom that differ from
// the vessel model the way clinical frames do, target points, the mean target
// registration error (mTRE) and start poses drawn at a requested initial mTRE.
//
// How the variants are made: every variant is a max-combination of voxelized
// phantoms on the scenario's own grid (voxelize already combines shapes by max), so
// the simulator's ray caster images them unchanged and each variant costs one or a
// few voxelizations plus a FluoroSimulator (~0.5 s with four views' line integrals):
//   missing     whole branches (with everything downstream: contrast flows from the
//               parent) left out of the voxelized phantom until 25-50 % of the model's
//               segments are unfilled; the spot of interest's branch and its
//               ancestors always fill. The model keeps every segment.
//   distractor  a catheter-like tube (1 mm radius, 1.5 x the attenuation of full
//               contrast) on a smooth curve through the tree near the spot of interest,
//               voxelized as a phantom of its own; it is not in the model.
//   washin      nested phantoms cut at the contrast front (a path length from the
//               root): proximal vessels full, then 50 % and 20 % contrast over the
//               next washin_ramp_mm of path, distal vessels absent.
//   clean / noise  the scenario's volume as it is.
// `clean` frames are noise-free (FluoroSimulator::exposeNoiseFree); every other
// condition is exposed with quantum and electronic noise, as a clinical frame is.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <vector>

#include "core/geometry.hpp"
#include "core/image.hpp"
#include "sim/fluoro.hpp"
#include "sim/rng.hpp"
#include "sim/scenario.hpp"

namespace carmd::sim {

enum class FrameCondition { Clean, Noise, Missing, Distractor, Washin };
inline constexpr std::array kFrameConditions = {FrameCondition::Clean, FrameCondition::Noise, FrameCondition::Missing,
                                                FrameCondition::Distractor, FrameCondition::Washin};
const char* toString(FrameCondition condition);
// One sentence on what the condition's frames show.
const char* describe(FrameCondition condition);

struct ConditionParams {
  double missing_min_fraction = 0.25;  // of the model's segments left unfilled
  double missing_max_fraction = 0.50;
  double catheter_radius_mm = 1.0;     // a 6 F catheter
  double catheter_contrast = 1.5;      // volume value: x the attenuation of a fully opacified vessel
  double catheter_miss_mm = 8.0;       // its curve passes at most this far from the spot of interest
  // Contrast front, fraction of the longest root-to-tip path: "partly filled", the
  // tree mostly opacified (an almost empty tree is what `missing` already measures).
  double washin_front_min = 0.45;
  double washin_front_max = 0.80;
  double washin_ramp_mm = 20.0;        // path length beyond the front over which contrast fades out
};

// The frames of one condition variant, and how they differ from the model.
struct ConditionFrames {
  FrameCondition condition = FrameCondition::Clean;
  bool noisy = false;
  // Contrast fraction (0..1) of each model point's vessel in the frame; model segment
  // (p, i) carries point i's value. All 1 except for missing and washin.
  std::vector<double> point_contrast;
  std::vector<Eigen::Vector3d> catheter;  // the distractor's centreline (LPS mm); empty otherwise
  std::unique_ptr<FluoroSimulator> fluoro;  // images this variant's volume

  // Frame `index` of the view (noise-free for clean frames, whatever the index).
  GreyImage expose(const CarmView& view, std::uint64_t index) const;
  // Fraction of the model's segments whose vessel has no contrast in the frame.
  double unfilledSegmentFraction(const VesselModel& model) const;
};

// Wash-in frames with the contrast front at `front_fraction` of the longest
// root-to-tip path (0: nothing filled yet, >= 1 plus the ramp: the whole tree): a
// run's frames as contrast arrives are these at a rising front.
ConditionFrames washinFrames(const Scenario& scenario, double front_fraction, const ConditionParams& params = {});

// A variant of `condition`; `seed` picks the branches, the catheter curve or the front.
ConditionFrames makeConditionFrames(const Scenario& scenario, FrameCondition condition, std::uint64_t seed,
                                    const ConditionParams& params = {});

// The phantom without the nodes where keep_node is false (their cones to the parent
// go with them); keep_node must hold every kept node's parent. Aneurysms on a removed
// node go too.
VesselPhantom keepNodes(const VesselPhantom& phantom, const std::vector<bool>& keep_node);

// Target points of the volume of interest: the model's centreline points within
// radius_mm of its first spot of interest (every point when it has none).
std::vector<Eigen::Vector3d> targetPoints(const VesselModel& model, double radius_mm = 30.0);

// mTRE: mean distance between the targets under the true pose and under `estimate`.
double meanTargetError(std::span<const Eigen::Vector3d> targets, const Eigen::Matrix4d& estimate,
                       const Eigen::Matrix4d& truth = Eigen::Matrix4d::Identity());

struct PerturbationLimits {
  double max_rotation_deg = 15.0;
  double max_translation_mm = 25.0;
};

// A start pose relative to the truth (identity): rotation about a random axis through
// the targets' centroid, then a translation (the centroid's displacement).
struct Perturbation {
  Eigen::Matrix4d pose = Eigen::Matrix4d::Identity();
  double rotation_deg = 0.0;
  double translation_mm = 0.0;
  double mtre_mm = 0.0;  // meanTargetError(targets, pose)
};

// A perturbation whose mTRE over `targets` is mtre_mm (to 1e-6 mm), within the limits:
// a random share between rotation and translation, both scaled together until the mTRE
// is met (it grows monotonically with the scale). `translation_plane` (two unit vectors,
// e.g. a view's detector u and v) keeps the translation in that plane: one view sees a
// shift along its beam only as a ~0.1 %/mm change of scale, and refineSingleView holds
// depth by a prior, so a depth error is not what a single-view case should measure.
// Throws std::invalid_argument for an mtre_mm the limits cannot reach or empty targets.
Perturbation perturbationWithTargetError(Rng& rng, std::span<const Eigen::Vector3d> targets, double mtre_mm,
                                         const PerturbationLimits& limits = {},
                                         const std::optional<std::array<Eigen::Vector3d, 2>>& translation_plane = {});

}  // namespace carmd::sim
