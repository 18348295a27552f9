#include "core/mirror.hpp"

#include <Eigen/Geometry>
#include <cmath>

namespace carmd {
namespace {
constexpr double kParallelEps = 1e-9;
}

Eigen::Matrix4d reflectionMatrix(const Eigen::Vector3d& p, const Eigen::Vector3d& n_in) {
  const Eigen::Vector3d n = n_in.normalized();
  const double k = p.dot(n);
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.topLeftCorner<3, 3>() -= 2.0 * n * n.transpose();
  m.topRightCorner<3, 1>() = 2.0 * k * n;
  return m;
}

Eigen::Vector3d transformPoint(const Eigen::Matrix4d& m, const Eigen::Vector3d& x) {
  const Eigen::Vector4d h = m * x.homogeneous();
  return h.head<3>() / h.w();
}

bool facesSource(const Eigen::Vector3d& c, const Eigen::Vector3d& n, const Eigen::Vector3d& source) {
  return n.dot(source - c) > 0.0;
}

std::optional<Eigen::Vector3d> alignedNormal(const Eigen::Vector3d& c, const Eigen::Vector3d& soi,
                                             const Eigen::Vector3d& source) {
  const Eigen::Vector3d to_soi = soi - c;
  const Eigen::Vector3d incoming = c - source;
  if (to_soi.norm() < kParallelEps || incoming.norm() < kParallelEps) return std::nullopt;
  const Eigen::Vector3d v1 = to_soi.normalized();
  const Eigen::Vector3d v2 = incoming.normalized();

  Eigen::Vector3d normal;
  const Eigen::Vector3d axis = v1.cross(v2);
  if (axis.norm() < kParallelEps) {
    // V1 == V2: S lies behind c on the incoming ray; a mirror would have to be
    // transparent. V1 == -V2: S sits between source and mirror; the mirror
    // faces the source straight on and reflects S into itself.
    if (v1.dot(v2) > 0) return std::nullopt;
    normal = -v2;
  } else {
    const Eigen::Vector3d v3 = (v1 + v2).normalized();  // in the mirror plane
    normal = axis.normalized().cross(v3).normalized();
  }
  if (!facesSource(c, normal, source)) normal = -normal;
  return normal;
}

Eigen::Matrix4d MirrorPose::localToWorld() const {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.topLeftCorner<3, 3>() = axes;
  m.topRightCorner<3, 1>() = center;
  return m;
}

MirrorPose MirrorPose::fromLocalToWorld(const Eigen::Matrix4d& local_to_world, const Eigen::Vector2d& half_size_mm) {
  // p_mirror = (0,0,0) and n_mirror = (1,0,0) in the local frame (§2.6).
  MirrorPose pose;
  pose.center = transformPoint(local_to_world, Eigen::Vector3d::Zero());
  const Eigen::Vector3d n = (local_to_world.topLeftCorner<3, 3>() * Eigen::Vector3d::UnitX()).normalized();
  const Eigen::Vector3d y_hint = local_to_world.topLeftCorner<3, 3>() * Eigen::Vector3d::UnitY();
  return facing(pose.center, n, y_hint, half_size_mm);
}

MirrorPose MirrorPose::facing(const Eigen::Vector3d& c, const Eigen::Vector3d& n_in, const Eigen::Vector3d& up,
                              const Eigen::Vector2d& half_size_mm) {
  MirrorPose pose;
  pose.center = c;
  pose.half_size_mm = half_size_mm;
  const Eigen::Vector3d n = n_in.normalized();
  Eigen::Vector3d y = up - up.dot(n) * n;
  if (y.norm() < 1e-6) {  // up parallel to the normal: pick any face axis
    y = n.unitOrthogonal();
  }
  y.normalize();
  pose.axes.col(0) = n;
  pose.axes.col(1) = y;
  pose.axes.col(2) = n.cross(y);
  return pose;
}

MirrorPose rigidlyMoved(const MirrorPose& pose, const Eigen::Matrix4d& rigid) {
  MirrorPose moved = pose;
  moved.center = transformPoint(rigid, pose.center);
  moved.axes = rigid.topLeftCorner<3, 3>() * pose.axes;
  return moved;
}

}  // namespace carmd
