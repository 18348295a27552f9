#include "drivers/xa_run.hpp"

// DCMTK does the DICOM work: parsing (dcmdata) here, pixel decoding (every transfer
// syntax, one frame at a time) in drivers/dicom_pixels.
#include <dcmtk/config/osconfig.h>  // must come before every other DCMTK header
#include <dcmtk/dcmdata/dctk.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <limits>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "drivers/dicom_pixels.hpp"

namespace carmd::drivers {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr long kMaxFrames = 100000;
constexpr double kMaxPixelsPerRun = 4.0e9;  // 8 GB of 16-bit frames: a corrupt header, not a run

// GE private groups (creator strings as written by GE Innova / DL systems).
constexpr Uint16 kGeGroup = 0x0019;
constexpr const char* kGeSeriesCreator = "DLX_SERIE_01";

[[noreturn]] void fail(const std::string& path, const std::string& what) { throw XaError(path + ": " + what); }

std::string num(double v) {
  std::ostringstream os;
  os.precision(10);
  os << v;
  return os.str();
}

// "PositionerPrimaryAngle (0018,1510)": every message names the attribute as DICOM does.
std::string label(const DcmTagKey& key) {
  DcmTag tag(key);
  const char* name = tag.getTagName();
  const std::string tag_text = key.toString().c_str();
  if (!name || std::strcmp(name, DcmTag_ERROR_TagName) == 0 || key.isPrivate()) return tag_text;
  return std::string(name) + " " + tag_text;
}

// Typed, path-aware access to one dataset's attributes. Text VRs (DS, IS, CS) and binary
// ones (US, FL) are read through their string form, so one helper serves all.
class Attributes {
 public:
  Attributes(std::string path, DcmItem& ds) : path_(std::move(path)), ds_(ds) {}

  const std::string& path() const { return path_; }
  DcmItem& dataset() const { return ds_; }

  // All values, or nullopt where the attribute is absent or empty (type 2 attributes
  // may be present with no value). A value that is not a finite number is an error.
  std::optional<std::vector<double>> numbers(const DcmTagKey& key) const {
    DcmElement* elem = element(key);
    if (!elem) return std::nullopt;
    // Bytes that hold no whole value of the VR (2 bytes of an FL): not absent, malformed.
    if (elem->getVM() == 0)
      fail(path_, label(key) + ": " + std::to_string(elem->getLength()) + " bytes hold no whole " +
                      DcmVR(elem->getVR()).getVRName() + " value");
    std::vector<double> values;
    for (unsigned long n = 0; n < elem->getVM(); ++n) {
      OFString text;
      if (elem->getOFString(text, n).bad())
        fail(path_, label(key) + ": value " + std::to_string(n + 1) + " unreadable");
      values.push_back(parseNumber(key, text.c_str()));
    }
    return values;
  }

  std::optional<double> number(const DcmTagKey& key) const {
    auto values = numbers(key);
    if (!values) return std::nullopt;
    return values->front();
  }

  // All values of a string attribute (e.g. ShutterShape RECTANGULAR\CIRCULAR), trimmed.
  std::vector<std::string> strings(const DcmTagKey& key) const {
    std::vector<std::string> values;
    if (DcmElement* elem = element(key)) {
      for (unsigned long n = 0; n < elem->getVM(); ++n) {
        OFString text;
        if (elem->getOFString(text, n).good()) values.push_back(trim(text.c_str()));
      }
    }
    return values;
  }

  std::string string(const DcmTagKey& key) const {
    auto values = strings(key);
    return values.empty() ? std::string() : values.front();
  }

  bool has(const DcmTagKey& key) const { return element(key) != nullptr; }

 private:
  DcmElement* element(const DcmTagKey& key) const {
    DcmElement* elem = nullptr;
    if (ds_.findAndGetElement(key, elem).bad() || !elem || elem->getLength() == 0) return nullptr;
    return elem;
  }

  static std::string trim(std::string s) {
    const auto first = s.find_first_not_of(" \t\r\n");
    if (first == std::string::npos) return {};
    return s.substr(first, s.find_last_not_of(" \t\r\n") - first + 1);
  }

  double parseNumber(const DcmTagKey& key, const std::string& raw) const {
    const std::string text = trim(raw);
    char* end = nullptr;
    const double v = std::strtod(text.c_str(), &end);
    if (text.empty() || end != text.c_str() + text.size() || !std::isfinite(v))
      fail(path_, label(key) + ": '" + text + "' is not a finite number");
    return v;
  }

  std::string path_;
  DcmItem& ds_;
};

std::unique_ptr<DcmFileFormat> loadFile(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) fail(path, "no such file");
  if (!std::filesystem::is_regular_file(path, ec)) fail(path, "not a regular file");
  auto ff = std::make_unique<DcmFileFormat>();
  const OFCondition status = ff->loadFile(path.c_str());  // large values stay on disk until read
  if (status.bad()) fail(path, std::string("not readable as DICOM: ") + status.text());
  // DCMTK also accepts a bare dataset without the DICM preamble; junk then parses to
  // (almost) nothing, so an image is what tells a DICOM image file apart.
  if (!ff->getDataset()->tagExists(DCM_PixelData)) fail(path, "not a DICOM image: no " + label(DCM_PixelData));
  return ff;
}

// ---------------------------------------------------------------------------------
// Pixels

struct PixelFormat {
  int rows = 0, columns = 0;
  long frames = 1;
  int bits_allocated = 0, bits_stored = 0, high_bit = 0;
  bool monochrome1 = false;
};

PixelFormat pixelFormatOf(const Attributes& a, std::vector<std::string>& notes) {
  const std::string& path = a.path();
  PixelFormat pf;
  const auto rows = a.number(DCM_Rows), columns = a.number(DCM_Columns);
  if (!rows || !columns || *rows < 1 || *columns < 1)
    fail(path, label(DCM_Rows) + "/" + label(DCM_Columns) + " missing or 0");
  pf.rows = static_cast<int>(*rows);
  pf.columns = static_cast<int>(*columns);
  pf.frames = static_cast<long>(a.number(DCM_NumberOfFrames).value_or(1.0));
  if (pf.frames < 1 || pf.frames > kMaxFrames)
    fail(path, label(DCM_NumberOfFrames) + " " + std::to_string(pf.frames) + " outside [1, " +
                   std::to_string(kMaxFrames) + "]");
  if (static_cast<double>(pf.rows) * pf.columns * static_cast<double>(pf.frames) > kMaxPixelsPerRun)
    fail(path, "Rows x Columns x NumberOfFrames too large for one run");

  if (a.number(DCM_SamplesPerPixel).value_or(1.0) != 1.0)
    fail(path, label(DCM_SamplesPerPixel) + " must be 1: X-ray frames are greyscale");
  const std::string photometric = a.string(DCM_PhotometricInterpretation);
  if (photometric != "MONOCHROME1" && photometric != "MONOCHROME2")
    fail(path, label(DCM_PhotometricInterpretation) + " '" + photometric + "' is not MONOCHROME1/MONOCHROME2");
  pf.monochrome1 = photometric == "MONOCHROME1";
  if (a.number(DCM_PixelRepresentation).value_or(0.0) != 0.0)
    fail(path, label(DCM_PixelRepresentation) + " 1 (signed) is not supported: X-ray frames are unsigned");

  pf.bits_allocated = static_cast<int>(a.number(DCM_BitsAllocated).value_or(0.0));
  if (pf.bits_allocated != 8 && pf.bits_allocated != 16)
    fail(path, label(DCM_BitsAllocated) + " " + std::to_string(pf.bits_allocated) + " not supported (8 or 16)");
  pf.bits_stored = static_cast<int>(a.number(DCM_BitsStored).value_or(pf.bits_allocated));
  pf.high_bit = static_cast<int>(a.number(DCM_HighBit).value_or(pf.bits_stored - 1));
  if (pf.bits_stored < 1 || pf.bits_stored > pf.bits_allocated || pf.high_bit < pf.bits_stored - 1 ||
      pf.high_bit >= pf.bits_allocated)
    fail(path, label(DCM_BitsStored) + "/" + label(DCM_HighBit) + " inconsistent with BitsAllocated " +
                   std::to_string(pf.bits_allocated));
  if (pf.bits_stored < 8) notes.push_back("BitsStored " + std::to_string(pf.bits_stored) + ": kept in an 8-bit range");
  if (pf.monochrome1) notes.push_back("MONOCHROME1: values inverted to MONOCHROME2 (bright = more transmission)");
  return pf;
}

// Frame by frame through drivers/dicom_pixels: the stored values (BitsStored bits),
// MONOCHROME1 inverted to MONOCHROME2; no modality or VOI LUT.
// The decoded frames' memory (GreyImage: 16 bits a pixel) against the limit, from
// Rows, Columns and NumberOfFrames before any frame is decoded.
void checkRunSize(const Attributes& a, const PixelFormat& pf, const InputLimits& limits) {
  const double bytes = static_cast<double>(pf.rows) * pf.columns * static_cast<double>(pf.frames) * sizeof(std::uint16_t);
  if (bytes > static_cast<double>(limits.runBytes()))
    fail(a.path(), std::to_string(pf.frames) + " frames of " + std::to_string(pf.columns) + " x " + std::to_string(pf.rows) +
                       " (NumberOfFrames, Columns, Rows) take " + std::to_string(std::llround(bytes / (1024.0 * 1024.0))) +
                       " MiB decoded, more than limits.max_run_mib = " + std::to_string(static_cast<long long>(limits.max_run_mib)));
}

std::vector<GreyImage> decodeFrames(const Attributes& a, const PixelFormat& pf) {
  if (!a.dataset().tagExists(DCM_PixelData)) fail(a.path(), label(DCM_PixelData) + " missing");
  const DicomPixels pixels(static_cast<DcmDataset&>(a.dataset()));
  const size_t count = static_cast<size_t>(pf.rows) * static_cast<size_t>(pf.columns);
  const int bits = std::max(8, pf.bits_stored);

  std::vector<GreyImage> frames;
  frames.reserve(static_cast<size_t>(pf.frames));
  for (long k = 0; k < pf.frames; ++k) {
    std::vector<std::int32_t> values;
    try {
      values = pixels.stored(static_cast<unsigned long>(k), true);
    } catch (const DicomPixelError& e) {
      fail(a.path(),
           "cannot decode frame " + std::to_string(k + 1) + " of " + std::to_string(pf.frames) + ": " + e.what());
    }
    if (values.size() != count) fail(a.path(), "frame " + std::to_string(k + 1) + ": not Rows x Columns pixels");
    GreyImage image(pf.columns, pf.rows, bits);
    for (size_t n = 0; n < count; ++n) image.pixels[n] = static_cast<std::uint16_t>(values[n]);
    frames.push_back(std::move(image));
  }
  return frames;
}

// ---------------------------------------------------------------------------------
// Timing (Cine module)

TimeNs msToNs(double ms) { return static_cast<TimeNs>(std::llround(ms * static_cast<double>(kNsPerMs))); }

std::vector<TimeNs> offsetsFromVector(const Attributes& a, const std::vector<double>& v, long frames,
                                      std::vector<std::string>& notes) {
  // FrameTimeVector holds the increment before each frame; the first frame's is 0.
  if (static_cast<long>(v.size()) != frames)
    fail(a.path(), label(DCM_FrameTimeVector) + " has " + std::to_string(v.size()) + " values for " +
                       std::to_string(frames) + " frames");
  if (v.front() != 0.0)
    notes.push_back("FrameTimeVector's first value " + num(v.front()) + " ms ignored (should be 0)");
  std::vector<TimeNs> offsets{0};
  double t_ms = 0.0;
  for (size_t k = 1; k < v.size(); ++k) {
    if (v[k] <= 0.0)
      fail(a.path(), label(DCM_FrameTimeVector) + " value " + std::to_string(k + 1) + " is " + num(v[k]) +
                         " ms: frame times must increase");
    t_ms += v[k];
    offsets.push_back(msToNs(t_ms));
  }
  notes.push_back("frame times from FrameTimeVector (0018,1065)");
  return offsets;
}

std::vector<TimeNs> offsetsFromPeriod(double period_ms, long frames) {
  std::vector<TimeNs> offsets;
  for (long k = 0; k < frames; ++k) offsets.push_back(msToNs(period_ms * static_cast<double>(k)));
  return offsets;
}

std::vector<TimeNs> frameOffsets(const Attributes& a, long frames, std::vector<std::string>& notes) {
  if (frames == 1) return {0};
  if (auto v = a.numbers(DCM_FrameTimeVector)) return offsetsFromVector(a, *v, frames, notes);
  if (auto ft = a.number(DCM_FrameTime)) {
    if (*ft <= 0.0) fail(a.path(), label(DCM_FrameTime) + " " + num(*ft) + " ms must be > 0");
    notes.push_back("frame times from FrameTime (0018,1063) " + num(*ft) + " ms");
    return offsetsFromPeriod(*ft, frames);
  }
  // Only a nominal rate: good enough to replay, said so.
  for (const DcmTagKey& key : {DCM_CineRate, DCM_RecommendedDisplayFrameRate}) {
    if (auto rate = a.number(key); rate && *rate > 0.0) {
      notes.push_back("no FrameTime/FrameTimeVector: frame times from the nominal " + label(key) + " " + num(*rate) +
                      " Hz");
      return offsetsFromPeriod(1000.0 / *rate, frames);
    }
  }
  fail(a.path(), std::to_string(frames) + " frames without timing: no " + label(DCM_FrameTime) + ", " +
                     label(DCM_FrameTimeVector) + " or " + label(DCM_CineRate));
}

// ---------------------------------------------------------------------------------
// Display Shutter module

// Fills one shape; returns why it could not be read, or empty.
std::string readShutterShape(const Attributes& a, const std::string& shape, XaShutter& s) {
  if (shape == "RECTANGULAR") {
    const auto l = a.number(DCM_ShutterLeftVerticalEdge), r = a.number(DCM_ShutterRightVerticalEdge);
    const auto t = a.number(DCM_ShutterUpperHorizontalEdge), b = a.number(DCM_ShutterLowerHorizontalEdge);
    if (!l || !r || !t || !b) return "RECTANGULAR without its four edges (0018,1602..1608)";
    if (*l > *r || *t > *b) return "RECTANGULAR with left > right or upper > lower";
    s.left = static_cast<int>(*l) - 1;
    s.right = static_cast<int>(*r) - 1;
    s.top = static_cast<int>(*t) - 1;
    s.bottom = static_cast<int>(*b) - 1;
    s.kind |= XaShutter::Rectangular;
  } else if (shape == "CIRCULAR") {
    const auto c = a.numbers(DCM_CenterOfCircularShutter);
    const auto r = a.number(DCM_RadiusOfCircularShutter);
    if (!c || c->size() != 2 || !r || *r <= 0.0) return "CIRCULAR without its centre (row\\column) and radius";
    s.center_row = (*c)[0] - 1.0;
    s.center_col = (*c)[1] - 1.0;
    s.radius = *r;
    s.kind |= XaShutter::Circular;
  } else if (shape == "POLYGONAL") {
    const auto v = a.numbers(DCM_VerticesOfThePolygonalShutter);
    if (!v || v->size() < 6 || v->size() % 2 != 0) return "POLYGONAL without at least 3 (row\\column) vertices";
    for (size_t n = 0; n < v->size(); n += 2) s.vertices.emplace_back((*v)[n + 1] - 1.0, (*v)[n] - 1.0);
    s.kind |= XaShutter::Polygonal;
  } else {
    return "unknown shape '" + shape + "'";
  }
  return {};
}

// A malformed shutter is dropped with a note rather than refusing the run: the whole
// image is then the field, which is safe for every user of it.
XaShutter readShutter(const Attributes& a, std::vector<std::string>& notes) {
  XaShutter s;
  for (const std::string& shape : a.strings(DCM_ShutterShape)) {
    const std::string problem = readShutterShape(a, shape, s);
    if (!problem.empty()) {
      notes.push_back("shutter ignored: ShutterShape (0018,1600) " + problem);
      return XaShutter{};
    }
  }
  if (auto pv = a.number(DCM_ShutterPresentationValue)) s.presentation_value = static_cast<int>(*pv);
  return s;
}

// ---------------------------------------------------------------------------------
// GE private attributes

// The element of a private block: its creator (gggg,00bb) names the block bb, the
// element is (gggg,bbxx). Found by creator string, never by a fixed block number.
std::optional<DcmTagKey> gePrivateKey(const Attributes& a, const char* creator, Uint16 element) {
  for (Uint16 block = 0x10; block <= 0xFF; ++block) {
    if (a.string(DcmTagKey(kGeGroup, block)) == creator)
      return DcmTagKey(kGeGroup, static_cast<Uint16>((block << 8) | element));
  }
  return std::nullopt;
}

// Private data is a hint, never a reason to refuse a run: unreadable counts as absent.
std::optional<double> gePrivateNumber(const Attributes& a, const char* creator, Uint16 element) {
  const auto key = gePrivateKey(a, creator, element);
  if (!key) return std::nullopt;
  try {
    return a.number(*key);
  } catch (const XaError&) {
    return std::nullopt;
  }
}

// GE's zoom (DLX_SERIE_01 xx18), which would make the matrix cover less than the field.
std::optional<double> geZoomFactor(const Attributes& a) { return gePrivateNumber(a, kGeSeriesCreator, 0x18); }

// DLX_SERIE_01 xx21/xx22/xx23: Table Vertical/Longitudinal/Lateral Position (GDCM's
// dictionary). GEMS_DL_IMG_01 xxec/xxed repeat the first two as floats in these files.
GeTablePosition readGeTable(const Attributes& a) {
  const auto vertical = gePrivateNumber(a, kGeSeriesCreator, 0x21);
  const auto longitudinal = gePrivateNumber(a, kGeSeriesCreator, 0x22);
  const auto lateral = gePrivateNumber(a, kGeSeriesCreator, 0x23);
  if (!vertical || !longitudinal || !lateral) return {};
  return {true, *vertical, *longitudinal, *lateral};
}

// ---------------------------------------------------------------------------------
// Pixel spacing at the detector

struct Spacing {
  double row_mm = kNaN;  // between rows
  double col_mm = kNaN;  // between columns
  std::string source;
};

std::optional<Spacing> imagerPixelSpacing(const Attributes& a) {
  const auto v = a.numbers(DCM_ImagerPixelSpacing);
  if (!v) return std::nullopt;
  if (v->size() != 2 || (*v)[0] <= 0.0 || (*v)[1] <= 0.0)
    fail(a.path(), label(DCM_ImagerPixelSpacing) + " must be two positive numbers (row\\column spacing)");
  return Spacing{(*v)[0], (*v)[1], "ImagerPixelSpacing (0018,1164)"};
}

// FieldOfViewDimensions (0018,1149) / Rows, Columns: the image matrix spans the field of
// view (reproduces ImagerPixelSpacing exactly on the GE Innova files that have both).
// DICOM orders RECTANGLE dimensions "row dimension followed by column dimension", as for
// FieldOfViewOrigin: the first is the extent down the columns (over Rows). On failure,
// `why_not` says what is missing.
std::optional<Spacing> spacingFromFieldOfView(const Attributes& a, const PixelFormat& pf, std::string& why_not) {
  const auto fov = a.numbers(DCM_FieldOfViewDimensions);
  if (!fov) {
    why_not = "no " + label(DCM_FieldOfViewDimensions);
    return std::nullopt;
  }
  const std::string shape = a.string(DCM_FieldOfViewShape);
  if (fov->size() != 2 || (!shape.empty() && shape != "RECTANGLE")) {
    why_not = label(DCM_FieldOfViewDimensions) + " of a " + (shape.empty() ? "non-rectangular" : shape) +
              " field: how it sits in the matrix is not known";
    return std::nullopt;
  }
  if (auto zoom = geZoomFactor(a); zoom && *zoom != 1.0) {
    why_not = "GE ZoomFactor (0019,xx18) " + num(*zoom) + ": the matrix may show only part of the field of view";
    return std::nullopt;
  }
  if ((*fov)[0] <= 0.0 || (*fov)[1] <= 0.0) {
    why_not = label(DCM_FieldOfViewDimensions) + " not positive";
    return std::nullopt;
  }
  Spacing s{(*fov)[0] / pf.rows, (*fov)[1] / pf.columns, ""};
  s.source = "FieldOfViewDimensions (0018,1149) " + num((*fov)[0]) + "\\" + num((*fov)[1]) + " mm / Rows, Columns " +
             std::to_string(pf.rows) + ", " + std::to_string(pf.columns);
  return s;
}

bool sameSpacing(const Spacing& x, const Spacing& y) {
  const auto close = [](double p, double q) { return std::abs(p - q) <= 1e-9 * std::max(p, q); };
  return close(x.row_mm, y.row_mm) && close(x.col_mm, y.col_mm);
}

// What the other size attributes say, for the record; none of them is used.
void noteOtherSizeAttributes(const Attributes& a, const PixelFormat& pf, const Spacing& used,
                             std::vector<std::string>& notes) {
  if (auto size = a.number(DCM_IntensifierSize))
    notes.push_back("IntensifierSize (0018,1162) " + num(*size) + " mm / Columns = " + num(*size / pf.columns) +
                    " mm: the whole detector, not the field of view; not used");
  if (auto ps = a.numbers(DCM_PixelSpacing); ps && ps->size() == 2) {
    std::string text = "PixelSpacing (0028,0030) " + num((*ps)[0]) + "\\" + num((*ps)[1]) + " mm not used";
    if (auto mag = a.number(DCM_EstimatedRadiographicMagnificationFactor))
      text += " (x EstimatedRadiographicMagnificationFactor = " + num((*ps)[0] * *mag) + " mm vs " + num(used.row_mm) +
              " mm)";
    notes.push_back(text);
  }
  if (auto origin = a.numbers(DCM_FieldOfViewOrigin); origin && origin->size() == 2)
    notes.push_back("FieldOfViewOrigin (0018,7030) " + num((*origin)[0]) + "\\" + num((*origin)[1]) +
                    " detector pixels: without DetectorElementSpacing (0018,7022) the field's offset on the detector "
                    "is unknown; not used for the principal point");
}

// The detector pixel pitch: stored, else derived; nullopt (with the reason) if neither.
std::optional<Spacing> detectorSpacing(const Attributes& a, const PixelFormat& pf, std::vector<std::string>& notes,
                                       std::string& why_not) {
  std::string fov_why_not;
  const auto stored = imagerPixelSpacing(a);
  const auto derived = spacingFromFieldOfView(a, pf, fov_why_not);
  std::optional<Spacing> used = stored ? stored : derived;
  if (!used) {
    why_not = "pixel spacing unknown: no " + label(DCM_ImagerPixelSpacing) + " and " + fov_why_not;
    return std::nullopt;
  }
  if (stored && derived)
    notes.push_back(sameSpacing(*stored, *derived) ? "ImagerPixelSpacing agrees with " + derived->source
                                                   : "ImagerPixelSpacing used; " + derived->source + " gives " +
                                                         num(derived->row_mm) + "\\" + num(derived->col_mm) + " mm");
  if (!stored) notes.push_back("pixel spacing derived: " + derived->source + " (no ImagerPixelSpacing)");
  noteOtherSizeAttributes(a, pf, *used, notes);
  return used;
}

// ---------------------------------------------------------------------------------
// Positioner (XA Positioner module) and geometry

void requireXaModality(const Attributes& a) {
  const std::string modality = a.string(DCM_Modality);
  if (modality != "XA" && modality != "RF")
    fail(a.path(), label(DCM_Modality) + " '" + modality + "' is not XA or RF: no C-arm geometry");
}

// Refuses, naming every missing attribute at once, before anything is derived from them.
void requirePositioner(const Attributes& a) {
  std::string missing;
  for (const DcmTagKey& key : {DCM_PositionerPrimaryAngle, DCM_PositionerSecondaryAngle, DCM_DistanceSourceToDetector,
                               DCM_DistanceSourceToPatient}) {
    if (!a.number(key)) missing += (missing.empty() ? "" : ", ") + label(key);
  }
  if (!missing.empty())
    fail(a.path(), "C-arm geometry unknown: missing " + missing + " (readXaFramesOnly decodes the frames alone)");
}

// Per-frame angles of a rotational run (PS3.3 C.8.7.5.1.3): one increment is the mean
// change per frame; one per frame is each frame's offset from the (initial) angle.
std::vector<double> perFrameAngles(const Attributes& a, const DcmTagKey& angle_key, const DcmTagKey& increment_key,
                                   long frames) {
  const double angle = *a.number(angle_key);
  std::vector<double> angles(static_cast<size_t>(frames), angle);
  const auto inc = a.numbers(increment_key);
  if (!inc) return angles;
  if (inc->size() == 1) {
    for (long k = 0; k < frames; ++k) angles[static_cast<size_t>(k)] = angle + (*inc)[0] * static_cast<double>(k);
  } else if (static_cast<long>(inc->size()) == frames) {
    for (long k = 0; k < frames; ++k) angles[static_cast<size_t>(k)] = angle + (*inc)[static_cast<size_t>(k)];
  } else {
    fail(a.path(), label(increment_key) + " has " + std::to_string(inc->size()) +
                       " values: must be 1 or one per frame (" + std::to_string(frames) + ")");
  }
  return angles;
}

std::vector<Angulation> readAngulation(const Attributes& a, long frames, std::vector<std::string>& notes) {
  const auto primary = perFrameAngles(a, DCM_PositionerPrimaryAngle, DCM_PositionerPrimaryAngleIncrement, frames);
  const auto secondary = perFrameAngles(a, DCM_PositionerSecondaryAngle, DCM_PositionerSecondaryAngleIncrement, frames);
  const bool has_increments =
      a.has(DCM_PositionerPrimaryAngleIncrement) || a.has(DCM_PositionerSecondaryAngleIncrement);
  if (has_increments)
    notes.push_back("per-frame angles from PositionerPrimary/SecondaryAngleIncrement (0018,1520/1521)");

  // Motion with no per-frame data: the stated angles or table position hold for no frame.
  bool moving = false;
  if (a.string(DCM_PositionerMotion) == "DYNAMIC" && !has_increments) {
    moving = true;
    notes.push_back("PositionerMotion DYNAMIC without angle increments: frames marked moving");
  }
  if (a.string(DCM_TableMotion) == "DYNAMIC") {
    moving = true;
    notes.push_back("TableMotion DYNAMIC: table increments are not applied, frames marked moving");
  }

  std::vector<Angulation> out(static_cast<size_t>(frames));
  for (size_t k = 0; k < out.size(); ++k) {
    out[k].primary_deg = primary[k];
    out[k].secondary_deg = secondary[k];
    out[k].sid_mm = *a.number(DCM_DistanceSourceToDetector);
    out[k].sod_mm = *a.number(DCM_DistanceSourceToPatient);
    out[k].table_mm = Eigen::Vector3d::Zero();
    out[k].moving = moving;
  }
  return out;
}

void noteMagnification(const Attributes& a, const Angulation& first, std::vector<std::string>& notes) {
  const auto mag = a.number(DCM_EstimatedRadiographicMagnificationFactor);
  if (!mag) return;
  const double expected = first.sid_mm / first.sod_mm;
  if (std::abs(*mag - expected) > 1e-3 * expected)
    notes.push_back("EstimatedRadiographicMagnificationFactor " + num(*mag) + " differs from SID/SOD " + num(expected));
}

void noteTable(const GeTablePosition& t, std::vector<std::string>& notes) {
  if (!t.present) {
    notes.push_back("table position unknown (no GE DLX_SERIE_01 table attributes): table_mm = 0");
    return;
  }
  notes.push_back("GE table vertical/longitudinal/lateral " + num(t.vertical_mm) + "/" + num(t.longitudinal_mm) + "/" +
                  num(t.lateral_mm) +
                  " mm (DLX_SERIE_01 0019,xx21..23) kept in ge_table; their zero is not documented, so "
                  "table_mm = 0 here and geTableDisplacementLps gives the moves between runs");
}

// The field a GeometryError starts with ("sid_mm = 700: ...") -> the DICOM attribute it came from.
std::string dicomSourceOf(const std::string& message) {
  static const std::pair<const char*, const char*> kSources[] = {
      {"primary_deg", "PositionerPrimaryAngle (0018,1510)"},
      {"secondary_deg", "PositionerSecondaryAngle (0018,1511)"},
      {"sid_mm", "DistanceSourceToDetector (0018,1110)"},
      {"sod_mm", "DistanceSourceToPatient (0018,1111)"},
      {"pixel_spacing_mm", "the pixel spacing"},
  };
  for (const auto& [field, source] : kSources) {
    if (message.rfind(field, 0) == 0) return std::string(" (from ") + source + ")";
  }
  return {};
}

void validateGeometry(const XaRun& run) {
  for (size_t k = 0; k < run.angulation.size(); ++k) {
    try {
      (void)makeCarmView(run.angulation[k], run.detector);
    } catch (const GeometryError& e) {
      fail(run.path, "frame " + std::to_string(k + 1) + " of " + std::to_string(run.angulation.size()) + ": " +
                         e.what() + dicomSourceOf(e.what()));
    }
  }
}

// ---------------------------------------------------------------------------------

// An opened file whose frames are not decoded yet: geometry is checked first, so a file
// that cannot be used is refused before the expensive part.
struct Opened {
  std::unique_ptr<DcmFileFormat> file;
  Attributes attributes;
  PixelFormat pf;
  XaRun run;
};

Opened open(const std::string& path) {
  auto file = loadFile(path);
  Attributes a(path, *file->getDataset());
  Opened o{std::move(file), a, {}, {}};
  o.run.path = path;
  return o;
}

// DA "YYYYMMDD" and TM "HHMMSS.frac" (or the old "HH:MM:SS.frac") as seconds since
// 1970 on the scanner's clock; nullopt where either does not parse.
std::optional<double> dicomSeconds(std::string date, std::string time) {
  std::erase(date, '.');
  std::erase(time, ':');
  if (date.size() != 8 || time.size() < 2) return std::nullopt;
  auto digits = [](const std::string& s, std::size_t at, std::size_t n) -> std::optional<int> {
    if (at + n > s.size()) return n == 2 ? std::optional<int>(0) : std::nullopt;
    int v = 0;
    for (std::size_t i = at; i < at + n; ++i) {
      if (s[i] < '0' || s[i] > '9') return std::nullopt;
      v = v * 10 + (s[i] - '0');
    }
    return v;
  };
  const auto y = digits(date, 0, 4), mo = digits(date, 4, 2), d = digits(date, 6, 2);
  const auto h = digits(time, 0, 2), mi = digits(time, 2, 2), sec = digits(time, 4, 2);
  if (!y || !mo || !d || !h || !mi || !sec || *mo < 1 || *mo > 12 || *d < 1 || *d > 31 || *h > 23 || *mi > 59 ||
      *sec > 60)
    return std::nullopt;
  double fraction = 0.0;
  if (time.size() > 7 && time[6] == '.') fraction = std::strtod(time.c_str() + 6, nullptr);
  std::tm tm{};
  tm.tm_year = *y - 1900;
  tm.tm_mon = *mo - 1;
  tm.tm_mday = *d;
  tm.tm_hour = *h;
  tm.tm_min = *mi;
  tm.tm_sec = *sec;
  return static_cast<double>(timegm(&tm)) + fraction;
}

std::optional<double> acquisitionStart(const Attributes& a) {
  const std::string dt = a.string(DCM_AcquisitionDateTime);  // YYYYMMDDHHMMSS.frac&zone
  if (dt.size() >= 10) {
    const std::string local = dt.substr(0, dt.find_first_of("+-", 8));
    if (auto s = dicomSeconds(local.substr(0, 8), local.substr(8))) return s;
  }
  return dicomSeconds(a.string(DCM_AcquisitionDate), a.string(DCM_AcquisitionTime));
}

// What both readers fill: pixel format, timing, shutter, patient position, GE table.
void readCommon(Opened& o) {
  const Attributes& a = o.attributes;
  XaRun& run = o.run;
  o.pf = pixelFormatOf(a, run.notes);
  run.frame_offsets_ns = frameOffsets(a, o.pf.frames, run.notes);
  run.shutter = readShutter(a, run.notes);
  run.patient_position = a.string(DCM_PatientPosition);
  run.ge_table = readGeTable(a);
  run.acquisition_start_s = acquisitionStart(a);
  if (const auto type = a.strings(DCM_ImageType); type.size() >= 3) run.image_plane = type[2];
  run.detector = Detector::centered(o.pf.columns, o.pf.rows, kNaN);
}

void setSpacing(XaRun& run, const Spacing& s) {
  run.detector.spacing_row_mm = s.row_mm;
  run.detector.spacing_col_mm = s.col_mm;
  run.spacing_source = s.source;
  run.notes.push_back("principal point: image centre ((w-1)/2, (h-1)/2); XA has no attribute for it");
}

}  // namespace

Eigen::Vector3d geTableDisplacementLps(const GeTablePosition& run, const GeTablePosition& reference) {
  if (!run.present || !reference.present) return Eigen::Vector3d::Zero();
  return {run.lateral_mm - reference.lateral_mm, run.vertical_mm - reference.vertical_mm,
          run.longitudinal_mm - reference.longitudinal_mm};
}

bool XaShutter::contains(double col, double row) const {
  if (has(Rectangular) && (col < left - 0.5 || col > right + 0.5 || row < top - 0.5 || row > bottom + 0.5))
    return false;
  if (has(Circular) && std::hypot(col - center_col, row - center_row) > radius) return false;
  if (has(Polygonal)) {
    bool inside = false;  // even-odd rule
    for (size_t i = 0, j = vertices.size() - 1; i < vertices.size(); j = i++) {
      const Eigen::Vector2d& p = vertices[i];
      const Eigen::Vector2d& q = vertices[j];
      if ((p.y() > row) != (q.y() > row) && col < (q.x() - p.x()) * (row - p.y()) / (q.y() - p.y()) + p.x())
        inside = !inside;
    }
    if (!inside) return false;
  }
  return true;
}

XaRun readXaFramesOnly(const std::string& path, const InputLimits& limits) {
  Opened o = open(path);
  readCommon(o);
  std::string why_not;
  if (auto s = detectorSpacing(o.attributes, o.pf, o.run.notes, why_not)) {
    setSpacing(o.run, *s);
  } else {
    o.run.spacing_source = "unknown";
    o.run.notes.push_back(why_not + ": detector spacing NaN");
  }
  checkRunSize(o.attributes, o.pf, limits);
  o.run.frames = decodeFrames(o.attributes, o.pf);
  return std::move(o.run);
}

XaRun readXaRun(const std::string& path, const InputLimits& limits) {
  Opened o = open(path);
  const Attributes& a = o.attributes;
  XaRun& run = o.run;
  requireXaModality(a);
  requirePositioner(a);
  readCommon(o);
  std::string why_not;
  const auto spacing = detectorSpacing(a, o.pf, run.notes, why_not);
  if (!spacing) fail(path, "C-arm geometry unknown: " + why_not);
  setSpacing(run, *spacing);
  run.angulation = readAngulation(a, o.pf.frames, run.notes);
  noteMagnification(a, run.angulation.front(), run.notes);
  noteTable(run.ge_table, run.notes);
  if (run.patient_position.empty())
    run.notes.push_back("PatientPosition (0018,5100) absent: HFS assumed by the geometry");
  validateGeometry(run);
  checkRunSize(a, o.pf, limits);
  run.frames = decodeFrames(a, o.pf);
  return std::move(o.run);
}

}  // namespace carmd::drivers
