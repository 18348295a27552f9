#include "core/geometry.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <sstream>

namespace carmd {
namespace {

double radians(double deg) { return deg * std::numbers::pi / 180.0; }
double degrees(double rad) { return rad * 180.0 / std::numbers::pi; }

void require(bool ok, const std::string& field, double value, const char* why) {
  if (ok) return;
  std::ostringstream os;
  os << field << " = " << value << ": " << why;
  throw GeometryError(os.str());
}

void validate(const Angulation& a, const Detector& d) {
  require(std::isfinite(a.primary_deg) && std::abs(a.primary_deg) <= 180.0, "primary_deg",
          a.primary_deg, "must be finite and within [-180, 180]");
  require(std::isfinite(a.secondary_deg) && std::abs(a.secondary_deg) <= 90.0, "secondary_deg",
          a.secondary_deg, "must be finite and within [-90, 90]");
  require(std::isfinite(a.sod_mm) && a.sod_mm > 0.0, "sod_mm", a.sod_mm, "must be finite and > 0");
  require(std::isfinite(a.sid_mm) && a.sid_mm > a.sod_mm, "sid_mm", a.sid_mm,
          "must be finite and greater than sod_mm (the detector lies beyond the isocentre)");
  for (int i = 0; i < 3; ++i)
    require(std::isfinite(a.table_mm[i]), "table_mm[" + std::to_string(i) + "]", a.table_mm[i], "must be finite");
  require(d.width > 0 && d.width <= 16384, "detector.width", d.width, "must be within [1, 16384]");
  require(d.height > 0 && d.height <= 16384, "detector.height", d.height, "must be within [1, 16384]");
  require(std::isfinite(d.spacing_col_mm) && d.spacing_col_mm > 0.0, "pixel_spacing_mm[col]", d.spacing_col_mm,
          "must be finite and > 0");
  require(std::isfinite(d.spacing_row_mm) && d.spacing_row_mm > 0.0, "pixel_spacing_mm[row]", d.spacing_row_mm,
          "must be finite and > 0");
  require(std::isfinite(d.cx), "principal_point[col]", d.cx, "must be finite");
  require(std::isfinite(d.cy), "principal_point[row]", d.cy, "must be finite");
}

}  // namespace

Eigen::Matrix3d positionerRotation(double primary_deg, double secondary_deg) {
  const double a = radians(primary_deg);
  const double b = radians(-secondary_deg);
  Eigen::Matrix3d rz;
  rz << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
  Eigen::Matrix3d rx;
  rx << 1, 0, 0, 0, std::cos(b), -std::sin(b), 0, std::sin(b), std::cos(b);
  return rz * rx;
}

CarmView makeCarmView(const Angulation& angulation, const Detector& detector) {
  validate(angulation, detector);
  CarmView view;
  view.angulation = angulation;
  view.detector = detector;

  // At 0/0 (AP, patient supine head first): beam posterior -> anterior, the image
  // shown as seen from the detector (patient's left to the right, head up).
  const Eigen::Matrix3d rot = positionerRotation(angulation.primary_deg, angulation.secondary_deg);
  view.beam = rot * Eigen::Vector3d(0, -1, 0);
  view.u = rot * Eigen::Vector3d(1, 0, 0);
  view.v = rot * Eigen::Vector3d(0, 0, -1);

  view.isocenter = -angulation.table_mm;
  view.source = view.isocenter - angulation.sod_mm * view.beam;
  view.detector_center = view.source + angulation.sid_mm * view.beam;

  // u x v = -beam: the displayed image is a mirror image of what a camera at the
  // source would see. Keep R proper and put the flip into K's column focal length.
  view.R.row(0) = -view.u.transpose();
  view.R.row(1) = view.v.transpose();
  view.R.row(2) = view.beam.transpose();
  view.t = -view.R * view.source;
  view.K << -angulation.sid_mm / detector.spacing_col_mm, 0, detector.cx,  //
      0, angulation.sid_mm / detector.spacing_row_mm, detector.cy,         //
      0, 0, 1;
  view.P.leftCols<3>() = view.K * view.R;
  view.P.col(3) = view.K * view.t;
  return view;
}

CarmView viewInModelFrame(const CarmView& view, const Eigen::Matrix4d& model_to_patient) {
  const Eigen::Matrix3d Rm = model_to_patient.topLeftCorner<3, 3>();
  const Eigen::Vector3d tm = model_to_patient.topRightCorner<3, 1>();
  const auto toModel = [&](const Eigen::Vector3d& p) -> Eigen::Vector3d { return Rm.transpose() * (p - tm); };
  CarmView m = view;
  m.isocenter = toModel(view.isocenter);
  m.source = toModel(view.source);
  m.detector_center = toModel(view.detector_center);
  m.beam = Rm.transpose() * view.beam;
  m.u = Rm.transpose() * view.u;
  m.v = Rm.transpose() * view.v;
  m.R = view.R * Rm;
  m.t = -m.R * m.source;
  m.P.leftCols<3>() = m.K * m.R;
  m.P.col(3) = m.K * m.t;
  return m;
}

Eigen::Vector2d CarmView::project(const Eigen::Vector3d& x) const {
  const Eigen::Vector3d h = P.leftCols<3>() * x + P.col(3);
  return h.head<2>() / h.z();
}

Eigen::Vector3d CarmView::detectorPoint(double col, double row) const {
  return detector_center + (col - detector.cx) * detector.spacing_col_mm * u +
         (row - detector.cy) * detector.spacing_row_mm * v;
}

Eigen::Matrix4d CarmView::glClipFromPatient(double near_mm, double far_mm) const {
  const double w = detector.width;
  const double h = detector.height;
  const Eigen::Matrix<double, 1, 4> p0 = P.row(0), p1 = P.row(1), p2 = P.row(2);
  Eigen::Matrix4d clip;
  clip.row(0) = (2.0 / w) * p0 + (1.0 / w - 1.0) * p2;
  clip.row(1) = -(2.0 / h) * p1 + (1.0 - 1.0 / h) * p2;
  clip.row(2) = ((far_mm + near_mm) / (far_mm - near_mm)) * p2;
  clip(2, 3) -= 2.0 * far_mm * near_mm / (far_mm - near_mm);
  clip.row(3) = p2;
  return clip;
}

ProjectionDecomposition decomposeProjection(const Matrix34d& P_in) {
  // P is defined up to scale. Under carmd's convention det(K) < 0 and det(R) = +1,
  // so det(M) < 0 fixes the sign of the scale.
  Matrix34d P = P_in;
  if (P.leftCols<3>().determinant() > 0) P = -P;

  // RQ decomposition of M = K R via QR of the row-reversed transpose.
  const Eigen::Matrix3d M = P.leftCols<3>();
  Eigen::Matrix3d flip;
  flip << 0, 0, 1, 0, 1, 0, 1, 0, 0;
  Eigen::HouseholderQR<Eigen::Matrix3d> qr((flip * M).transpose());
  const Eigen::Matrix3d q = qr.householderQ();
  const Eigen::Matrix3d r = qr.matrixQR().triangularView<Eigen::Upper>();
  Eigen::Matrix3d K = flip * r.transpose() * flip;
  Eigen::Matrix3d R = flip * q.transpose();

  // Signs of the diagonal: K(0,0) < 0 (flipped column axis), K(1,1) > 0, K(2,2) > 0.
  const double want[3] = {-1.0, 1.0, 1.0};
  for (int i = 0; i < 3; ++i) {
    if (K(i, i) * want[i] < 0) {
      K.col(i) *= -1.0;
      R.row(i) *= -1.0;
    }
  }
  ProjectionDecomposition d;
  d.K = K / K(2, 2);
  d.R = R;
  d.t = K.inverse() * P.col(3);
  d.source = -R.transpose() * d.t;
  const Eigen::Vector3d beam = R.row(2).transpose();
  d.secondary_deg = degrees(std::asin(std::clamp(beam.z(), -1.0, 1.0)));
  // u = Rz(primary) * (1, 0, 0) whatever the secondary angle (R's first row is -u),
  // so the primary angle survives even at secondary = +-90 where beam_xy vanishes.
  d.primary_deg = degrees(std::atan2(-R(0, 1), -R(0, 0)));
  return d;
}

}  // namespace carmd
