#pragma once
// 2D/3D refinement: a 6-DoF rigid correction of the vessel model that pulls its
// projected centreline points onto the vessel centrelines seen in one or more
// X-ray views of the same static scene (distance-transform residuals, Ceres,
// coarse-to-fine). One view needs a depth prior; several views fix the depth.
#include <Eigen/Core>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/vessel_model.hpp"
#include "registration/registration.hpp"
#include "registration/vessel_features.hpp"

namespace carmd {

// One X-ray view to register against: its geometry and its frame's features.
struct RegistrationView {
  CarmView view;
  FeatureMaps maps;
};

struct RefineParams {
  int max_points = 400;              // model points used (evenly strided subsample)
  int max_iterations_per_level = 50;
  // The full-resolution level's: its narrow kernel converges slowly (on the GE pair
  // IM1+IM5, 2 of 60 full-resolution solves needed more than 50 iterations).
  int finest_max_iterations = 100;
  bool translation_first = true;            // coarsest level: shift alone before the full 6-DoF solve
  bool translation_only = false;            // solve the shift alone at every level (a search's inner step)
  int finest_level = 0;                     // stop after this pyramid level (0 = full resolution)
  double coarse_function_tolerance = 1e-4;  // relative cost change that ends a coarse level (fine: 1e-6)
  // Cauchy scales, full-res px (scaled per level). Narrow, so vessels the frame lacks
  // (unfilled, washed in) pull little at any level: with 3.0 (coarse) and 1.5 (full
  // resolution), refining from the true pose on wash-in frames ended up to 2.9 mm
  // off, and bench success from <= 10 mm / 5 deg was 97 % (missing segments) and 80 %
  // (wash-in); with 1.5 and 1.0, 100 % and 95 %, clean and noisy frames unchanged.
  // (The global search's candidates keep a wide kernel of their own.)
  double loss_scale_px = 1.5;        // coarse levels
  double fine_loss_scale_px = 1.0;   // the full-resolution level
  // Visibility gating (0: off): after the finest level, the points with no
  // centreline within this distance (full-res px) are left out and the finest level
  // is solved again on the rest, so unfilled segments stop pulling. Refining from
  // the true pose on simulated frames, the reached mTRE's median went 0.47 -> 0.29 mm
  // (missing segments) and 0.73 -> 0.48 mm (wash-in); clean frames unchanged.
  double support_px = 5.0;
  double support_resolve_below = 0.9;  // ... only when fewer than this fraction of the points have support
  int support_iterations = 25;         // ... in at most this many iterations (narrow kernels converge slowly)
  // Depth prior, used only when the views' beams are within parallel_views_deg of
  // each other (always for a single view). A single view sees a shift along the
  // central ray only as a ~0.13 % per mm change of magnification, so without a prior
  // depth drifts and trades against rotation. The prior residual is
  // sqrt(N) * dz / depth_sigma_mm (in level px): a depth shift of depth_sigma_mm
  // costs as much as every one of the N points lying 1 px off. dz is the
  // correction's translation along the mean beam.
  double depth_sigma_mm = 10.0;
  // What the depth is held to: the model centroid's depth under this pose (e.g. the
  // machine pose, so frame-to-frame tracking cannot random-walk along the beam);
  // without it, the depth of the start pose.
  std::optional<Eigen::Matrix4d> depth_anchor_pose;
  double parallel_views_deg = 10.0;
  // Quality, on the full-res maps at the final pose (pooled over the views).
  double inlier_px = 2.0;            // a point within this distance of a centreline is an inlier
  // The image side, what tells a fit to the vessels from a fit to noise ridges: the
  // frame's strong centreline pixels within local_px of the projected model must be
  // explained by it (within coverage_px), well beyond what a random pose achieves.
  // On the GE phantom a right pose explains 82-94 %, poses ~110 deg wrong fitted to
  // a noisy frame 14-32 % (chance ~20 %); on simulated frames right >= 86 %, wrong <= 62 %.
  double coverage_px = 3.0;
  double local_px = 25.0;
  double min_local_coverage = 0.7;   // chance-corrected: (c - chance) / (1 - chance)
  // A frame whose centreline is so dense that a random pose has this fraction of
  // inliers cannot confirm any pose (e.g. the first, noisy frame of a run).
  double max_chance_inlier_fraction = 0.3;
  // Partial fill (contrast washing in, segments not yet filled): fewer model points
  // than weak_inlier_fraction on vessels, but the vessels the frame shows near the
  // model explained almost entirely (chance-corrected coverage >= partial_min_coverage
  // in every view): Weak, "partial fill", not Failed. A front a quarter of the way
  // down the tree leaves 22-30 % of the points on vessels (chance ~1 %). On the
  // bench's wash-in and missing-segment frames no pose so accepted was 5 mm off;
  // at 0.95 coverage a few were (5-7 mm, coverage 0.95-0.96).
  double partial_inlier_fraction = 0.2;
  double partial_min_coverage = 0.97;
  double ok_inlier_fraction = 0.6;   // real centerline models are rarely all visible
  double ok_mean_inlier_px = 1.0;
  double weak_inlier_fraction = 0.4;
  double min_vessel_fraction = 1e-3;  // fewer centreline pixels: "no vessels in frame"
  double min_inside_fraction = 0.3;   // fewer model points projecting into the image: "outside"
  double max_rotation_deg = 20.0;     // larger corrections are treated as divergence
  double max_translation_mm = 40.0;
};

// How a posed model projects into one view: distances (full-res px) from the
// projected model points that fall inside the feature field to the nearest
// detected centreline pixel.
struct ViewFit {
  int points_in_field = 0;
  double inlier_fraction = 0.0;
  double mean_inlier_px = 0.0;  // over the inliers (within inlier_px)
  double mean_px = 0.0;         // over every in-field point
  double median_px = 0.0;
  double mean_mm_detector = 0.0;  // mean_px at the detector's pixel pitch
  double mean_mm_isocentre = 0.0;  // ... scaled back to the isocentre plane (x SOD / SID)
  double median_mm_isocentre = 0.0;
  // The other direction: how much of the frame's centreline the projected model explains.
  double chance_inlier_fraction = 0.0;  // field pixels within inlier_px of a centreline: what a random pose gets
  double coverage = 0.0;        // centreline pixels within coverage_px of the projected model
  double chance_coverage = 0.0;  // field pixels within coverage_px of it
  double local_coverage = 0.0;  // ... of those within local_px of it
  double chance_local_coverage = 0.0;
  int centreline_px = 0;
};

// What a random pose gets on this frame: the fraction of the field within
// inlier_px of a centreline (above max_chance_inlier_fraction: it cannot confirm a pose).
double chanceInlierFraction(const FeatureMaps& maps, double inlier_px);

// The image side above chance: the local coverage chance-corrected, 0 at what a
// random pose gets, 1 when the model explains every strong vessel pixel near it.
double coverageGain(const ViewFit& fit);

struct RefineResult {
  RegistrationRecord record;   // pose, status, reason, residual_px (pooled mean_inlier_px)
  std::vector<ViewFit> views;  // at the returned pose, one per view
  int iterations = 0;          // Ceres iterations over all levels
  double cost = 0.0;           // final robust cost of the finest level
  bool depth_prior = false;    // whether the views needed the depth prior
  // Where the solver ended, whatever the verdict (record.pose keeps the start when
  // Failed); for studying the gate, never for drawing.
  std::optional<Eigen::Matrix4d> reached_pose;
};

// Refines initial_pose (model -> patient, LPS) against every view at once: one
// rigid pose explains them all. Ok / Weak carry the refined pose; Failed keeps
// initial_pose and says why in `reason`.
RefineResult refineViews(const VesselModel& model, std::span<const RegistrationView> views,
                         const Eigen::Matrix4d& initial_pose, const RefineParams& params = {});

// The single-view case (tracking): a depth prior holds the depth.
RegistrationRecord refineSingleView(const VesselModel& model, const CarmView& view, const FeatureMaps& maps,
                                    const Eigen::Matrix4d& initial_pose, const RefineParams& params = {});

// The quality gate alone, on `pose` as it stands (no refinement): the status and
// reason refineViews would give a refinement that converged there.
RefineResult assessPose(const VesselModel& model, std::span<const RegistrationView> views, const Eigen::Matrix4d& pose,
                        const RefineParams& params = {});

// How `pose` projects into one view, without refining (e.g. a pose fitted on other views).
ViewFit evaluateFit(const VesselModel& model, const RegistrationView& view, const Eigen::Matrix4d& pose,
                    const RefineParams& params = {});

}  // namespace carmd
