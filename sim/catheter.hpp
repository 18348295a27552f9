#pragma once
// A catheter advancing through the phantom's vessels: the ground truth of the live
// instrument (issue 14, the paper's future work in §5). Its shaft follows the
// centreline from where the root enters the tree towards a target node, and may run
// on past the target's end, out of the vessels (a tip the tracker must call lost).
#include <Eigen/Core>
#include <vector>

#include "sim/fluoro.hpp"
#include "sim/phantom.hpp"

namespace carmd::sim {

class CatheterPath {
 public:
  // From `lead_in_mm` before the root (straight on back along its first segment: the
  // catheter comes from outside the imaged tree, as from the groin) along the tree to
  // `target_node`, then `overshoot_mm` straight on in the last segment's direction.
  // Throws std::invalid_argument for a bad node.
  static CatheterPath toNode(const VesselPhantom& phantom, int target_node, double overshoot_mm = 0.0,
                             double lead_in_mm = 150.0);

  const std::vector<Eigen::Vector3d>& points() const { return points_; }  // entry first
  double lengthMm() const { return arc_mm_.empty() ? 0.0 : arc_mm_.back(); }
  // Where the path enters the tree (the root) and leaves it (the overshoot begins).
  double treeStartMm() const { return tree_start_mm_; }
  double treeEndMm() const { return tree_end_mm_; }
  // The point s mm along the path from its entry (clamped to [0, length]).
  Eigen::Vector3d at(double s_mm) const;
  // The shaft with its tip s mm along the path.
  InstrumentShape shape(double tip_s_mm) const;
  // A run's tip at t_s seconds: from 10 mm before the tree to the path's end at
  // speed_mm_s, then back, and again (an interventionalist probing the target).
  double tipAt(double t_s, double speed_mm_s) const;

 private:
  std::vector<Eigen::Vector3d> points_;
  std::vector<double> arc_mm_;
  double tree_start_mm_ = 0.0;
  double tree_end_mm_ = 0.0;
};

// The leaf node (no children) furthest along the tree from the root: the longest path.
int deepestLeaf(const VesselPhantom& phantom);

}  // namespace carmd::sim
