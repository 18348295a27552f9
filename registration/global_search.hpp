#pragma once
// A start for refineViews when the model's frame is unknown (e.g. centerlines
// reconstructed in some other system's coordinates): the model's centroid is put
// where the views' vessel centroids triangulate, then its orientation is searched
// over all of SO(3) on the coarsest distance maps, and the best few candidates are
// refined jointly. See docs/registration.md.
#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <span>

#include "core/vessel_model.hpp"
#include "registration/refine.hpp"

namespace carmd {

struct GlobalSearchParams {
  int rotation_samples = 6000;  // uniform over SO(3): ~13 deg between neighbours
  int shifted_candidates = 200;  // best orientations whose shift is then solved (coarsest level)
  int candidates = 16;           // best of those refined with refineViews
  double truncate_px = 12.0;    // full-res px: a point's score saturates beyond this
  int max_points = 150;         // model points used for scoring
  double polish_deg = 4.0;      // the winner is turned this much about each axis and refined again
  int polish_rounds = 3;
  // The candidates' Cauchy scale (full-res px) on every level: they start far from
  // the answer, so a wide kernel is kept throughout. Unset: the refinement's own
  // coarse-level scale (the local search, whose candidates start near).
  std::optional<double> candidate_loss_scale_px = 3.0;
  double free_depth_sigma_mm = 30.0;  // depth prior when refine.depth_anchor_pose does not hold the depth
  std::uint32_t seed = 1;       // the sample set is deterministic
  // A local search (recovery near a pose, recoverNear): the orientations of a grid
  // of around_step_deg about each axis within around_deg of around_pose's, the model
  // centroid where around_pose puts it (its depth held there), instead of all of SO(3).
  std::optional<Eigen::Matrix4d> around_pose;
  double around_deg = 9.0;
  double around_step_deg = 3.0;
};

// The local search's defaults: a few hundred orientations, fewer candidates.
GlobalSearchParams localSearchParams(const Eigen::Matrix4d& around);

struct GlobalSearchResult {
  RefineResult best;               // the refined best candidate (its record.pose is the answer)
  Eigen::Matrix4d start_pose;      // the unrefined candidate it came from
  Eigen::Vector3d centroid_lps;    // where the model centroid was placed
  int candidates_refined = 0;
  double seconds = 0.0;
};

// Places the centroid (one view: on the ray through the vessels' image centroid, at
// the depth refine.depth_anchor_pose gives the model's centroid, else at the
// isocentre's), scores every sampled orientation (one view: each at its best shift
// in the detector plane, by chamfer matching), refines the best `candidates`, keeps
// the one that best explains the views both ways (model to vessels, vessels to
// model), polishes it, and refines it with the caller's checks.
GlobalSearchResult globalPoseSearch(const VesselModel& model, std::span<const RegistrationView> views,
                                    const GlobalSearchParams& search = {}, const RefineParams& refine = {});

// Whether a refused refinement is worth a local search: not where the frame cannot
// confirm any pose (its centreline mostly noise).
bool searchable(const RefineResult& refused, const RefineParams& refine = {});
// The local search around `start` (localSearchParams), its answer through the gate.
RefineResult searchNear(const VesselModel& model, std::span<const RegistrationView> views,
                        const Eigen::Matrix4d& start, const RefineParams& refine = {});

// Refinement from `start`; where the gate refuses where it ends (typically a start
// far off on a partly filled frame, the fit caught in a wrong basin), a local search
// around `start` (localSearchParams), whose answer passes the same gate. `searched`
// says whether the search ran.
RefineResult recoverNear(const VesselModel& model, std::span<const RegistrationView> views,
                         const Eigen::Matrix4d& start, const RefineParams& refine = {}, bool* searched = nullptr);

}  // namespace carmd
