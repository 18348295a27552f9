#include "sim/catheter.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace carmd::sim {

CatheterPath CatheterPath::toNode(const VesselPhantom& phantom, int target_node, double overshoot_mm,
                                  double lead_in_mm) {
  if (target_node < 0 || target_node >= static_cast<int>(phantom.nodes.size()))
    throw std::invalid_argument("catheter: target node " + std::to_string(target_node) + " is not in the phantom");
  if (overshoot_mm < 0 || lead_in_mm < 0)
    throw std::invalid_argument("catheter: overshoot_mm and lead_in_mm must not be negative");
  CatheterPath path;
  for (int n = target_node; n >= 0; n = phantom.nodes[static_cast<size_t>(n)].parent)
    path.points_.push_back(phantom.nodes[static_cast<size_t>(n)].position);
  std::reverse(path.points_.begin(), path.points_.end());
  if (lead_in_mm > 0 && path.points_.size() >= 2) {
    const Eigen::Vector3d back = (path.points_[0] - path.points_[1]).normalized();
    path.points_.insert(path.points_.begin(), path.points_[0] + lead_in_mm * back);
  }
  path.arc_mm_.push_back(0.0);
  for (size_t i = 1; i < path.points_.size(); ++i)
    path.arc_mm_.push_back(path.arc_mm_.back() + (path.points_[i] - path.points_[i - 1]).norm());
  path.tree_start_mm_ = lead_in_mm > 0 && path.points_.size() >= 2 ? path.arc_mm_[1] : 0.0;
  path.tree_end_mm_ = path.arc_mm_.back();
  if (overshoot_mm > 0 && path.points_.size() >= 2) {
    const Eigen::Vector3d dir = (path.points_.back() - path.points_[path.points_.size() - 2]).normalized();
    path.points_.push_back(path.points_.back() + overshoot_mm * dir);
    path.arc_mm_.push_back(path.arc_mm_.back() + overshoot_mm);
  }
  return path;
}

Eigen::Vector3d CatheterPath::at(double s_mm) const {
  if (points_.size() == 1) return points_[0];
  s_mm = std::clamp(s_mm, 0.0, lengthMm());
  const auto it = std::upper_bound(arc_mm_.begin(), arc_mm_.end(), s_mm);
  const size_t i = std::min<size_t>(static_cast<size_t>(it - arc_mm_.begin()), points_.size() - 1);
  const double len = arc_mm_[i] - arc_mm_[i - 1];
  const double w = len > 0 ? (s_mm - arc_mm_[i - 1]) / len : 0.0;
  return points_[i - 1] + w * (points_[i] - points_[i - 1]);
}

InstrumentShape CatheterPath::shape(double tip_s_mm) const {
  InstrumentShape s;
  tip_s_mm = std::clamp(tip_s_mm, 0.0, lengthMm());
  for (size_t i = 0; i < points_.size() && arc_mm_[i] < tip_s_mm; ++i) s.shaft.push_back(points_[i]);
  s.shaft.push_back(at(tip_s_mm));
  return s;
}

double CatheterPath::tipAt(double t_s, double speed_mm_s) const {
  const double from = std::max(0.0, tree_start_mm_ - 10.0);
  const double span = lengthMm() - from;
  if (span <= 0 || speed_mm_s <= 0) return from;
  const double u = std::fmod(std::max(0.0, t_s) * speed_mm_s, 2.0 * span);
  return from + (u <= span ? u : 2.0 * span - u);
}

int deepestLeaf(const VesselPhantom& phantom) {
  const size_t n = phantom.nodes.size();
  std::vector<double> arc(n, 0.0);
  std::vector<bool> has_child(n, false);
  // Parents come before their children (growth order).
  for (size_t i = 0; i < n; ++i) {
    const int p = phantom.nodes[i].parent;
    if (p < 0) continue;
    has_child[static_cast<size_t>(p)] = true;
    arc[i] = arc[static_cast<size_t>(p)] + (phantom.nodes[i].position - phantom.nodes[static_cast<size_t>(p)].position).norm();
  }
  int best = -1;
  for (size_t i = 0; i < n; ++i)
    if (!has_child[i] && (best < 0 || arc[i] > arc[static_cast<size_t>(best)])) best = static_cast<int>(i);
  return best;
}

}  // namespace carmd::sim
