#pragma once
// The virtual mirror's math: paper §2.1 (Eq 1-4), §2.2 (alignment), §2.6 (pose
// from a local frame). Conventions are derived in docs/geometry.md.
#include <Eigen/Core>
#include <optional>

namespace carmd {

// Eq 4: the 4x4 reflection about the plane through p with unit normal n
// (p_m = p1 - 2 n (p1.n) + 2 n k, k = p.n; Eq 3). M*M = I, det M = -1.
Eigen::Matrix4d reflectionMatrix(const Eigen::Vector3d& p, const Eigen::Vector3d& n);

// Apply a homogeneous 4x4 to a point.
Eigen::Vector3d transformPoint(const Eigen::Matrix4d& m, const Eigen::Vector3d& x);

// §2.2 facing test: the mirror at c with normal n shows its face to the source.
bool facesSource(const Eigen::Vector3d& c, const Eigen::Vector3d& n, const Eigen::Vector3d& source);

// §2.2 alignment: the unit normal at mirror centre c that reflects the spot of
// interest S onto the ray from the source X through c, so the mirrored S projects
// onto c's pixel. The paper's steps with V1 = S - c (mirror to spot) and
// V2 = c - X (source to mirror, the incoming ray):
//   V3 = norm(V1 + V2), VR = norm(V1 x V2), N' = norm(VR x V3), flip to face X.
// Empty when no plane through c can do it (S on the ray behind c, or S == c, or
// X == c).
std::optional<Eigen::Vector3d> alignedNormal(const Eigen::Vector3d& c, const Eigen::Vector3d& soi,
                                             const Eigen::Vector3d& source);

// A rectangular (or circular) mirror placed by its local frame (§2.6): origin at
// the mirror centre, local x-axis = normal, local y/z span the face.
struct MirrorPose {
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  Eigen::Matrix3d axes = Eigen::Matrix3d::Identity();  // columns: normal, face y, face z
  Eigen::Vector2d half_size_mm{20.0, 20.0};             // along face y and face z

  Eigen::Vector3d normal() const { return axes.col(0); }
  Eigen::Matrix4d localToWorld() const;
  Eigen::Matrix4d reflection() const { return reflectionMatrix(center, normal()); }

  // §2.6: the pose from a local-to-world transform (rotation part may carry scale;
  // the axes are re-orthonormalised from its x and y columns).
  static MirrorPose fromLocalToWorld(const Eigen::Matrix4d& local_to_world, const Eigen::Vector2d& half_size_mm);
  // A pose at c with normal n whose face y-axis is as close to `up` as possible.
  static MirrorPose facing(const Eigen::Vector3d& c, const Eigen::Vector3d& n, const Eigen::Vector3d& up,
                           const Eigen::Vector2d& half_size_mm);
};

// The pose carried by a rigid transform (e.g. patient -> model frame).
MirrorPose rigidlyMoved(const MirrorPose& pose, const Eigen::Matrix4d& rigid);

}  // namespace carmd
