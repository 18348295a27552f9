#include "sim/registration_cases.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>

namespace carmd::sim {
namespace {

using Eigen::Vector3d;

constexpr std::uint64_t kVariantStream = 0x5245'4742'0000'0001ull;  // "REGB": variant draws
constexpr double kCatheterStepMm = 1.0;
constexpr double kCatheterHalfLengthMm = 80.0;  // reaches out of the 128 mm volume on both sides
constexpr double kCatheterBendMm = 15.0;

Vector3d randomUnit(Rng& rng) {
  for (;;) {
    // One draw per statement: a compiler may evaluate a call's arguments in any order, and
    // the cases must be the same with every compiler (z first is what GCC did with the
    // three as arguments, so the seeds keep their cases).
    const double z = rng.normal();
    const double y = rng.normal();
    const double x = rng.normal();
    const Vector3d v(x, y, z);
    if (v.norm() > 1e-9) return v.normalized();
  }
}

// Parents come before their children in generatePhantom's node order; the
// per-node passes below rely on it.
void requireParentsFirst(const VesselPhantom& phantom) {
  for (size_t i = 0; i < phantom.nodes.size(); ++i)
    if (phantom.nodes[i].parent >= static_cast<int>(i))
      throw std::invalid_argument("phantom node " + std::to_string(i) + " comes before its parent");
}

Vector3d volumeCentre(const Volume& v) {
  return v.voxelToPatient((v.dims.cast<double>() - Vector3d::Ones()) / 2.0);
}

Volume voxelizeLike(const VesselPhantom& phantom, const Volume& grid) {
  return voxelize(phantom, grid.spacing.x(), volumeCentre(grid), grid.dims.x());
}

// into = max(into, weight * other), voxel by voxel (both on the same grid).
void maxCombine(Volume& into, const Volume& other, float weight) {
  for (size_t i = 0; i < into.data.size(); ++i) into.data[i] = std::max(into.data[i], weight * other.data[i]);
}

// Path length from the root along the tree, per node.
std::vector<double> pathLengths(const VesselPhantom& phantom) {
  std::vector<double> s(phantom.nodes.size(), 0.0);
  for (size_t i = 0; i < phantom.nodes.size(); ++i) {
    const CenterlineNode& n = phantom.nodes[i];
    if (n.parent >= 0) s[i] = s[n.parent] + (n.position - phantom.nodes[n.parent].position).norm();
  }
  return s;
}

// Nodes removed when `branches` fail to fill: theirs and every node downstream.
std::vector<bool> removedWith(const VesselPhantom& phantom, const std::vector<bool>& branch_removed) {
  std::vector<bool> removed(phantom.nodes.size(), false);
  for (size_t i = 0; i < phantom.nodes.size(); ++i) {
    const CenterlineNode& n = phantom.nodes[i];
    removed[i] = branch_removed[static_cast<size_t>(n.branch)] || (n.parent >= 0 && removed[n.parent]);
  }
  return removed;
}

ConditionFrames missingVariant(const Scenario& scenario, Rng& rng, const ConditionParams& p) {
  const VesselPhantom& phantom = scenario.phantom;
  int branches = 0;
  for (const CenterlineNode& n : phantom.nodes) branches = std::max(branches, n.branch + 1);
  // The spot of interest's branch and its ancestors always fill: it is what the run images.
  std::vector<bool> is_protected(static_cast<size_t>(branches), false);
  is_protected[0] = true;
  if (!phantom.aneurysms.empty())
    for (int i = phantom.aneurysms.front().node; i >= 0; i = phantom.nodes[i].parent)
      is_protected[static_cast<size_t>(phantom.nodes[i].branch)] = true;
  std::vector<int> candidates;
  for (int b = 0; b < branches; ++b)
    if (!is_protected[static_cast<size_t>(b)]) candidates.push_back(b);
  for (size_t i = candidates.size(); i > 1; --i) std::swap(candidates[i - 1], candidates[rng.index(static_cast<int>(i))]);

  const double segments = static_cast<double>(scenario.model.segments.size());
  const double wanted = rng.uniform(p.missing_min_fraction, p.missing_max_fraction) * segments;
  const auto removedSegments = [&](const std::vector<bool>& removed) {
    double count = 0;
    for (const auto& segment : scenario.model.segments) count += removed[static_cast<size_t>(segment.second)];
    return count;
  };
  std::vector<bool> branch_removed(static_cast<size_t>(branches), false);
  std::vector<bool> removed(phantom.nodes.size(), false);
  // A subtree that would overshoot the drawn fraction by more than a tenth of the
  // model is passed over, so one big branch does not make every variant alike.
  const double ceiling = std::min(p.missing_max_fraction * segments, wanted + 0.1 * segments);
  for (int b : candidates) {
    std::vector<bool> trial = branch_removed;
    trial[static_cast<size_t>(b)] = true;
    const std::vector<bool> trial_removed = removedWith(phantom, trial);
    if (removedSegments(trial_removed) > ceiling) continue;
    branch_removed = std::move(trial);
    removed = trial_removed;
    if (removedSegments(removed) >= wanted) break;
  }

  ConditionFrames f;
  std::vector<bool> keep(removed.size());
  for (size_t i = 0; i < removed.size(); ++i) {
    keep[i] = !removed[i];
    f.point_contrast.push_back(removed[i] ? 0.0 : 1.0);
  }
  f.fluoro = std::make_unique<FluoroSimulator>(voxelizeLike(keepNodes(phantom, keep), scenario.volume),
                                               scenario.fluoro->params());
  return f;
}

ConditionFrames distractorVariant(const Scenario& scenario, Rng& rng, const ConditionParams& p) {
  const VesselPhantom& phantom = scenario.phantom;
  const Vector3d spot = phantom.aneurysms.empty() ? phantom.center() : phantom.aneurysms.front().center;
  const double spot_radius = phantom.aneurysms.empty() ? 0.0 : phantom.aneurysms.front().radius_mm;
  // A quadratic Bezier through `middle` (t = 1/2), which passes the spot of interest
  // just outside its sphere; the ends are bent sideways by kCatheterBendMm.
  const Vector3d along = randomUnit(rng);
  Vector3d side = randomUnit(rng);
  side = (side - side.dot(along) * along).normalized();
  Vector3d miss_dir = randomUnit(rng);
  miss_dir = (miss_dir - miss_dir.dot(along) * along).normalized();
  const double miss = rng.uniform(std::min(spot_radius + p.catheter_radius_mm + 1.0, p.catheter_miss_mm),
                                  p.catheter_miss_mm);
  const Vector3d middle = spot + miss * miss_dir;
  const Vector3d p0 = middle - kCatheterHalfLengthMm * along + kCatheterBendMm * side;
  const Vector3d p2 = middle + kCatheterHalfLengthMm * along + kCatheterBendMm * side;
  const Vector3d p1 = 2.0 * middle - 0.5 * (p0 + p2);

  ConditionFrames f;
  VesselPhantom catheter;
  const int steps = static_cast<int>(std::ceil(2.0 * kCatheterHalfLengthMm / kCatheterStepMm));
  for (int k = 0; k <= steps; ++k) {
    const double t = static_cast<double>(k) / steps;
    const Vector3d x = (1 - t) * (1 - t) * p0 + 2 * (1 - t) * t * p1 + t * t * p2;
    f.catheter.push_back(x);
    catheter.nodes.push_back({x, p.catheter_radius_mm, k - 1, 0});
  }
  Volume volume = scenario.volume;
  maxCombine(volume, voxelizeLike(catheter, scenario.volume), static_cast<float>(p.catheter_contrast));
  f.point_contrast.assign(phantom.nodes.size(), 1.0);
  f.fluoro = std::make_unique<FluoroSimulator>(std::move(volume), scenario.fluoro->params());
  return f;
}

ConditionFrames washinVariant(const Scenario& scenario, Rng& rng, const ConditionParams& p) {
  return washinFrames(scenario, rng.uniform(p.washin_front_min, p.washin_front_max), p);
}

}  // namespace

ConditionFrames washinFrames(const Scenario& scenario, double front_fraction, const ConditionParams& p) {
  const VesselPhantom& phantom = scenario.phantom;
  const std::vector<double> s = pathLengths(phantom);
  const double longest = *std::max_element(s.begin(), s.end());
  const double front = front_fraction * longest;
  // (path length reached, contrast): full up to the front, then fading out.
  const std::array<std::pair<double, double>, 3> bands = {
      {{front, 1.0}, {front + 0.5 * p.washin_ramp_mm, 0.5}, {front + p.washin_ramp_mm, 0.2}}};
  ConditionFrames f;
  f.point_contrast.assign(phantom.nodes.size(), 0.0);
  Volume volume;
  for (const auto& [reach, contrast] : bands) {
    std::vector<bool> keep(phantom.nodes.size());
    for (size_t i = 0; i < keep.size(); ++i) {
      keep[i] = s[i] < reach;
      if (keep[i]) f.point_contrast[i] = std::max(f.point_contrast[i], contrast);
    }
    Volume band = voxelizeLike(keepNodes(phantom, keep), scenario.volume);
    if (volume.data.empty()) {
      volume = std::move(band);  // the first band has contrast 1
    } else {
      maxCombine(volume, band, static_cast<float>(contrast));
    }
  }
  f.condition = FrameCondition::Washin;
  f.noisy = true;
  f.fluoro = std::make_unique<FluoroSimulator>(std::move(volume), scenario.fluoro->params());
  return f;
}

namespace {

Eigen::Matrix4d rigid(const Eigen::Matrix3d& R, const Vector3d& centre, const Vector3d& shift) {
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = R;
  T.topRightCorner<3, 1>() = centre - R * centre + shift;
  return T;
}

}  // namespace

const char* toString(FrameCondition condition) {
  switch (condition) {
    case FrameCondition::Clean: return "clean";
    case FrameCondition::Noise: return "noise";
    case FrameCondition::Missing: return "missing";
    case FrameCondition::Distractor: return "distractor";
    case FrameCondition::Washin: return "washin";
  }
  return "?";
}

const char* describe(FrameCondition condition) {
  switch (condition) {
    case FrameCondition::Clean: return "noise-free frame of the full phantom";
    case FrameCondition::Noise: return "Poisson + electronic noise";
    case FrameCondition::Missing: return "25-50 % of the model's segments (whole branches) unfilled, noisy";
    case FrameCondition::Distractor: return "catheter-like tube crossing the vessels, not in the model, noisy";
    case FrameCondition::Washin: return "contrast front part-way: distal vessels faint or absent, noisy";
  }
  return "?";
}

GreyImage ConditionFrames::expose(const CarmView& view, std::uint64_t index) const {
  return noisy ? fluoro->expose(view, index) : fluoro->exposeNoiseFree(view);
}

double ConditionFrames::unfilledSegmentFraction(const VesselModel& model) const {
  if (model.segments.empty()) return 0.0;
  int unfilled = 0;
  for (const auto& segment : model.segments) unfilled += point_contrast.at(static_cast<size_t>(segment.second)) == 0.0;
  return static_cast<double>(unfilled) / static_cast<double>(model.segments.size());
}

ConditionFrames makeConditionFrames(const Scenario& scenario, FrameCondition condition, std::uint64_t seed,
                                    const ConditionParams& params) {
  requireParentsFirst(scenario.phantom);
  Rng rng(mixSeed(seed, kVariantStream));
  ConditionFrames f;
  switch (condition) {
    case FrameCondition::Clean:
    case FrameCondition::Noise:
      f.point_contrast.assign(scenario.phantom.nodes.size(), 1.0);
      f.fluoro = std::make_unique<FluoroSimulator>(scenario.volume, scenario.fluoro->params());
      break;
    case FrameCondition::Missing: f = missingVariant(scenario, rng, params); break;
    case FrameCondition::Distractor: f = distractorVariant(scenario, rng, params); break;
    case FrameCondition::Washin: f = washinVariant(scenario, rng, params); break;
  }
  f.condition = condition;
  f.noisy = condition != FrameCondition::Clean;
  return f;
}

VesselPhantom keepNodes(const VesselPhantom& phantom, const std::vector<bool>& keep_node) {
  if (keep_node.size() != phantom.nodes.size()) throw std::invalid_argument("keepNodes: one flag per node is needed");
  std::vector<int> new_index(phantom.nodes.size(), -1);
  VesselPhantom out;
  for (size_t i = 0; i < phantom.nodes.size(); ++i) {
    if (!keep_node[i]) continue;
    CenterlineNode n = phantom.nodes[i];
    if (n.parent >= 0) {
      if (new_index[static_cast<size_t>(n.parent)] < 0)
        throw std::invalid_argument("keepNodes: node " + std::to_string(i) + " is kept without its parent");
      n.parent = new_index[static_cast<size_t>(n.parent)];
    }
    new_index[i] = static_cast<int>(out.nodes.size());
    out.nodes.push_back(n);
  }
  for (Aneurysm a : phantom.aneurysms) {
    if (a.node >= 0 && new_index[static_cast<size_t>(a.node)] < 0) continue;
    if (a.node >= 0) a.node = new_index[static_cast<size_t>(a.node)];
    out.aneurysms.push_back(a);
  }
  return out;
}

std::vector<Eigen::Vector3d> targetPoints(const VesselModel& model, double radius_mm) {
  if (model.spots_of_interest.empty()) return model.points;
  std::vector<Eigen::Vector3d> targets;
  for (const Vector3d& p : model.points)
    if ((p - model.spots_of_interest.front()).norm() <= radius_mm) targets.push_back(p);
  return targets;
}

double meanTargetError(std::span<const Eigen::Vector3d> targets, const Eigen::Matrix4d& estimate,
                       const Eigen::Matrix4d& truth) {
  if (targets.empty()) return 0.0;
  double sum = 0.0;
  for (const Vector3d& p : targets) {
    const Vector3d a = estimate.topLeftCorner<3, 3>() * p + estimate.topRightCorner<3, 1>();
    const Vector3d b = truth.topLeftCorner<3, 3>() * p + truth.topRightCorner<3, 1>();
    sum += (a - b).norm();
  }
  return sum / static_cast<double>(targets.size());
}

Perturbation perturbationWithTargetError(Rng& rng, std::span<const Eigen::Vector3d> targets, double mtre_mm,
                                         const PerturbationLimits& limits,
                                         const std::optional<std::array<Eigen::Vector3d, 2>>& translation_plane) {
  if (targets.empty()) throw std::invalid_argument("perturbationWithTargetError: no target points");
  if (!(mtre_mm >= 0.0) || mtre_mm > limits.max_translation_mm)
    throw std::invalid_argument("perturbationWithTargetError: mtre_mm = " + std::to_string(mtre_mm) +
                                " is outside [0, max_translation_mm]");
  Vector3d centroid = Vector3d::Zero();
  for (const Vector3d& p : targets) centroid += p;
  centroid /= static_cast<double>(targets.size());
  const auto translationDirection = [&] {
    if (!translation_plane) return randomUnit(rng);
    const double a = rng.uniform(0.0, 2.0 * std::numbers::pi);
    return Vector3d(std::cos(a) * (*translation_plane)[0] + std::sin(a) * (*translation_plane)[1]).normalized();
  };
  const double max_rotation = limits.max_rotation_deg * std::numbers::pi / 180.0;

  // Rejection: a draw whose full-scale pose stays below the requested mTRE is redrawn;
  // a pure translation (always able to reach it) is the last resort.
  for (int attempt = 0; attempt <= 200; ++attempt) {
    const Vector3d axis = randomUnit(rng);
    const Vector3d direction = translationDirection();
    const double share = attempt < 200 ? rng.uniform(0.0, std::numbers::pi / 2) : std::numbers::pi / 2;
    const double full_angle = std::cos(share) * max_rotation;
    const double full_shift = std::sin(share) * limits.max_translation_mm;
    const auto poseAt = [&](double scale) {
      return rigid(Eigen::AngleAxisd(scale * full_angle, axis).toRotationMatrix(), centroid,
                   scale * full_shift * direction);
    };
    if (meanTargetError(targets, poseAt(1.0)) < mtre_mm) continue;
    double lo = 0.0, hi = 1.0;
    for (int i = 0; i < 200 && hi - lo > 1e-15; ++i) {
      const double mid = 0.5 * (lo + hi);
      (meanTargetError(targets, poseAt(mid)) < mtre_mm ? lo : hi) = mid;
    }
    Perturbation p;
    p.pose = poseAt(hi);
    p.rotation_deg = hi * full_angle * 180.0 / std::numbers::pi;
    p.translation_mm = hi * full_shift;
    p.mtre_mm = meanTargetError(targets, p.pose);
    return p;
  }
  throw std::logic_error("perturbationWithTargetError: unreachable");
}

}  // namespace carmd::sim
