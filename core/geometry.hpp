#pragma once
// C-arm projection geometry in DICOM patient coordinates (LPS, mm).
// Derivation, conventions and the image flip: docs/geometry.md.
#include <Eigen/Core>
#include <stdexcept>
#include <string>

#include "core/error.hpp"
#include "core/options.hpp"
#include "core/time.hpp"

namespace carmd {

// Thrown for geometry that cannot exist (SID <= SOD, NaN angle, zero spacing...);
// the message names the offending field and value.
class GeometryError : public InputError {
 public:
  explicit GeometryError(const std::string& what) : InputError(what, "geometry") {}
};

// What the C-arm interface reports (DICOM PS3.3 C.8.7.5.1.2 angle conventions).
struct Angulation {
  double primary_deg = 0.0;    // LAO +, RAO -; rotation about the patient's head-foot axis
  double secondary_deg = 0.0;  // CRAN +, CAUD -; tilt of the detector towards the head
  double sid_mm = 1000.0;      // source to image (detector) distance
  double sod_mm = 750.0;       // source to isocentre distance
  // Displacement of the table (with the patient on it) from its reference, in
  // patient LPS axes. The isocentre then sits at -table_mm in patient coordinates.
  Eigen::Vector3d table_mm = Eigen::Vector3d::Zero();
  bool moving = false;  // the C-arm reports motion: geometry not trustworthy

  template <class V>
  void visitFields(V& v) {
    v.field("primary_deg", primary_deg, "LAO +, RAO - (DICOM PS3.3 C.8.7.5.1.2)", Range{-180, 180});
    v.field("secondary_deg", secondary_deg, "CRAN +, CAUD -", Range{-90, 90});
    v.field("sid_mm", sid_mm, "source to image (detector) distance", Range{100, 3000});
    v.field("sod_mm", sod_mm, "source to isocentre distance", Range{50, 2900});
    v.field("table_mm", std::array{&table_mm[0], &table_mm[1], &table_mm[2]}, "table displacement in patient LPS axes",
            Range{-3000, 3000});
  }
};

struct Detector {
  int width = 512;
  int height = 512;
  double spacing_col_mm = 0.3;  // pixel pitch along a row (between columns)
  double spacing_row_mm = 0.3;  // pixel pitch along a column (between rows)
  double cx = 255.5;            // principal point, pixels; pixel centres are integers
  double cy = 255.5;

  static Detector centered(int w, int h, double spacing_mm) {
    return {w, h, spacing_mm, spacing_mm, (w - 1) / 2.0, (h - 1) / 2.0};
  }

  // The principal point is not a field: its configuration means "negative: the
  // centre", which depends on the size (daemon/config.cpp resolves it).
  template <class V>
  void visitFields(V& v) {
    v.field("width", width, "image columns", Range{16, 8192});
    v.field("height", height, "image rows", Range{16, 8192});
    v.field("pixel_spacing_mm", std::array{&spacing_col_mm, &spacing_row_mm},
            "[between columns, between rows] at the detector", Range{1e-3, 10});
  }
};

using Matrix34d = Eigen::Matrix<double, 3, 4>;

// Rotation of the positioner from its 0/0 (AP) pose: Rz(primary) * Rx(-secondary).
Eigen::Matrix3d positionerRotation(double primary_deg, double secondary_deg);

struct CarmView {
  Angulation angulation;
  Detector detector;

  Eigen::Vector3d isocenter;        // LPS mm
  Eigen::Vector3d source;           // X-ray focal spot, LPS mm
  Eigen::Vector3d detector_center;  // where the central ray meets the detector
  Eigen::Vector3d beam;             // unit, source -> detector
  Eigen::Vector3d u;                // unit, direction of increasing column on the detector
  Eigen::Vector3d v;                // unit, direction of increasing row on the detector

  // P = K [R | t]: LPS mm (homogeneous) -> pixel (column, row, 1) * depth.
  Eigen::Matrix3d K;  // K(0,0) < 0: the column axis is flipped (inverse perspective)
  Eigen::Matrix3d R;  // proper rotation, rows (-u, v, beam)
  Eigen::Vector3d t;  // -R * source
  Matrix34d P;

  // Pixel (column, row) of an LPS point; the point must be in front of the source.
  Eigen::Vector2d project(const Eigen::Vector3d& x) const;
  // Distance of x from the source along the central ray (the camera's z).
  double depth(const Eigen::Vector3d& x) const { return beam.dot(x - source); }
  // LPS position of a (sub)pixel on the detector plane.
  Eigen::Vector3d detectorPoint(double col, double row) const;
  // SID / SOD: magnification of an object at the isocentre.
  double magnification() const { return angulation.sid_mm / angulation.sod_mm; }

  // The same projection as an OpenGL clip-space matrix for the renderer: it maps a
  // point to the framebuffer pixel whose centre is (column + 0.5, height - row - 0.5),
  // so a bottom-up glReadPixels row r' holds image row height-1-r'. Depth [near, far]
  // along the beam maps to NDC z [-1, 1]. The framebuffer shows a mirror image of the
  // source's view (see docs/geometry.md): the renderer flips the front-face winding.
  Eigen::Matrix4d glClipFromPatient(double near_mm, double far_mm) const;
};

// Builds the view; throws GeometryError naming the field for impossible input.
CarmView makeCarmView(const Angulation& angulation, const Detector& detector);

// The same X-ray camera expressed in a model's own frame, for a model placed in
// patient space by `model_to_patient` (rigid): projecting a model point x with the
// result equals projecting model_to_patient * x with `view`. Lets a renderer draw a
// registered model or volume without moving its data.
CarmView viewInModelFrame(const CarmView& view, const Eigen::Matrix4d& model_to_patient);

// Inverse of makeCarmView's P: K, R, t under carmd's conventions (K(0,0) < 0,
// K(1,1) > 0, K(2,2) = 1, det R = +1), the source, and the angles read off R.
struct ProjectionDecomposition {
  Eigen::Matrix3d K;
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  Eigen::Vector3d source;
  double primary_deg = 0.0;
  double secondary_deg = 0.0;
};
ProjectionDecomposition decomposeProjection(const Matrix34d& P);

}  // namespace carmd
