#include "sim/scenario.hpp"

namespace carmd::sim {

VesselModel toVesselModel(const VesselPhantom& phantom) {
  VesselModel model;
  model.points.reserve(phantom.nodes.size());
  for (size_t i = 0; i < phantom.nodes.size(); ++i) {
    const CenterlineNode& node = phantom.nodes[i];
    model.points.push_back(node.position);
    model.radii_mm.push_back(node.radius_mm);
    if (node.parent >= 0) model.segments.emplace_back(node.parent, static_cast<int>(i));
  }
  for (const Aneurysm& a : phantom.aneurysms) {
    model.spots_of_interest.push_back(a.center);
    model.spot_radii_mm.push_back(a.radius_mm);
  }
  return model;
}

Scenario buildScenario(const ScenarioParams& params, const Eigen::Vector3d& center_lps) {
  Scenario s;
  s.phantom = generatePhantom(params.phantom, center_lps);
  s.volume = voxelize(s.phantom, params.voxel_mm, center_lps, params.volume_dim);
  s.model = toVesselModel(s.phantom);
  s.fluoro = std::make_unique<FluoroSimulator>(s.volume, params.fluoro);
  if (params.catheter && !s.phantom.aneurysms.empty() && s.phantom.aneurysms[0].node >= 0)
    s.catheter = CatheterPath::toNode(s.phantom, s.phantom.aneurysms[0].node);
  return s;
}

}  // namespace carmd::sim
