#pragma once
// The preoperative vessel model as carmd overlays and registers it: centerline
// points with lumen radii, joined by segments; spots of interest (aneurysms).
#include <Eigen/Core>
#include <utility>
#include <vector>

namespace carmd {

struct VesselModel {
  std::vector<Eigen::Vector3d> points;  // LPS mm
  std::vector<double> radii_mm;         // one per point
  std::vector<std::pair<int, int>> segments;
  std::vector<Eigen::Vector3d> spots_of_interest;  // e.g. aneurysm centres
  std::vector<double> spot_radii_mm;               // one per spot, or empty: not drawn as a sphere

  // Mean of the centerline points (zero for an empty model).
  Eigen::Vector3d centroid() const {
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (const Eigen::Vector3d& p : points) c += p;
    return points.empty() ? c : Eigen::Vector3d(c / static_cast<double>(points.size()));
  }
};

}  // namespace carmd
