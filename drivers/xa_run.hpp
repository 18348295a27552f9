#pragma once
// Recorded X-ray angiography runs (DICOM XA multi-frame) for replay and registration.
// The decoding is done by DCMTK (dcmdata + dcmjpeg/dcmjpls/RLE codecs): this reader only
// picks attributes, turns them into carmd's geometry (core/geometry.hpp) and refuses
// files whose geometry cannot be known. What was derived, assumed or left out is listed
// in XaRun::notes.
#include <Eigen/Core>
#include <stdexcept>
#include <optional>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "core/geometry.hpp"
#include "core/input_limits.hpp"
#include "core/image.hpp"
#include "core/time.hpp"

namespace carmd::drivers {

// Unreadable file, not an image, or geometry that cannot be known; the message names the
// file and the DICOM attributes (keyword and tag) at fault.
class XaError : public InputError {
 public:
  explicit XaError(const std::string& what) : InputError(what, "xa") {}
};

// Display Shutter module (0018,1600..1622): the part of the image that holds the X-ray
// field. Coordinates are carmd pixel coordinates (0-based, pixel centres at integers): the
// DICOM values, which count from 1, minus 1.
struct XaShutter {
  // Bit values: DICOM allows several shapes at once (e.g. RECTANGULAR\CIRCULAR), the field
  // is then their intersection.
  enum Kind : int { None = 0, Circular = 1, Rectangular = 2, Polygonal = 4 };
  int kind = None;  // bitwise OR of Kind

  double center_col = 0.0, center_row = 0.0, radius = 0.0;  // Circular
  int left = 0, right = 0, top = 0, bottom = 0;             // Rectangular, inclusive edges
  std::vector<Eigen::Vector2d> vertices;                    // Polygonal: (col, row)
  int presentation_value = -1;                              // ShutterPresentationValue (0018,1622), -1 if absent

  bool has(Kind k) const { return (kind & k) != 0; }
  // Whether pixel (col, row) lies in the exposed field (always true with no shutter).
  bool contains(double col, double row) const;
};

// GE's own table position (private group 0019, creator DLX_SERIE_01, elements xx21..xx23;
// names from GDCM's private dictionary). Raw values, in mm as the table reports them: the
// axes' directions and zero are not documented, so readXaRun does not turn them into
// Angulation::table_mm (see the notes); differences between runs are the table's moves.
struct GeTablePosition {
  bool present = false;
  double vertical_mm = 0.0;
  double longitudinal_mm = 0.0;
  double lateral_mm = 0.0;
};

// The table's displacement (patient LPS, mm, carmd's Angulation::table_mm) of a run
// relative to a reference run of the same study, from GE's raw table positions:
// LPS x = lateral, y = vertical, z = longitudinal differences, all with sign +1
// (for a head-first supine patient). GE does not document these axes; the mapping
// was pinned on the shared GE phantom (docs/registration.md): a joint fit of IM1,
// IM2 and IM5 (which differ in the vertical alone) picks +vertical, and IM8 (moved
// on all three axes) fits only with this mapping. Zero when either run lacks them.
Eigen::Vector3d geTableDisplacementLps(const GeTablePosition& run, const GeTablePosition& reference);

struct XaRun {
  std::string path;
  std::vector<GreyImage> frames;         // stored values, bits = BitsStored (8..16)
  std::vector<TimeNs> frame_offsets_ns;  // from the first frame (0), one per frame
  std::vector<Angulation> angulation;    // one per frame; empty from readXaFramesOnly
  Detector detector;                     // spacing NaN where it is not known
  std::string spacing_source;            // "ImagerPixelSpacing (0018,1164)" or the derivation
  XaShutter shutter;
  std::string patient_position;  // PatientPosition (0018,5100), e.g. "HFS"
  GeTablePosition ge_table;
  // When the acquisition started, seconds on the scanner's clock (its local time, no
  // zone): AcquisitionDateTime (0008,002A), else AcquisitionDate (0008,0022) +
  // AcquisitionTime (0008,0032); none where the file has neither. What pairs the two
  // runs of a biplane acquisition in time.
  std::optional<double> acquisition_start_s;
  // ImageType (0008,0008) value 3: "SINGLE PLANE", "BIPLANE A", "BIPLANE B" ("" if absent).
  std::string image_plane;
  std::vector<std::string> notes;  // derivations, assumptions, what was not used

  bool hasGeometry() const { return !angulation.empty(); }
};

// Frames, timing and geometry; every frame's geometry is checked with makeCarmView.
// Throws XaError where the file cannot be read or its geometry cannot be known.
XaRun readXaRun(const std::string& path, const InputLimits& limits = {});

// Frames, timing and shutter only, for files without positioner attributes (angulation
// stays empty; the detector spacing is filled where the file allows it, NaN otherwise).
XaRun readXaFramesOnly(const std::string& path, const InputLimits& limits = {});

}  // namespace carmd::drivers
