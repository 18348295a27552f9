// A DICOM series of CT/MR slices, or one multi-frame (enhanced) CT/MR file, read with DCMTK.
#include <dcmtk/config/osconfig.h>  // must come before every other DCMTK header
#include <dcmtk/dcmdata/dctk.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "drivers/dicom_pixels.hpp"
#include "drivers/volume_common.hpp"

namespace carmd::volume_detail {
namespace {

namespace fs = std::filesystem;

constexpr double kSliceSpacingTolerance = 0.01;  // relative, from the brief of "uniform"

// ---------------------------------------------------------------------------------
// DICOM through DCMTK: every image frame (a single-frame slice, or one frame of a multi-frame
// file) becomes a DicomFrame; the frames are checked against each other, sorted along the
// slice normal and stacked.

struct DicomFrame {
  std::string file;
  Uint32 frame = 0;  // within the file, from 0
  Sint32 frames_in_file = 1;
  std::string series_uid;
  int rows = 0, columns = 0;
  Vector3d position;          // ImagePositionPatient: centre of the first pixel, LPS mm
  Vector3d row_axis;          // ImageOrientationPatient[0..2]: along a row, i.e. +i
  Vector3d column_axis;       // ImageOrientationPatient[3..5]: down a column, i.e. +j
  double row_spacing = 0;     // PixelSpacing[0]: between rows (j)
  double column_spacing = 0;  // PixelSpacing[1]: between columns (i)
  double slope = 1.0, intercept = 0.0;

  // For a multi-frame file, which frame (numbered from 1, as DICOM does), for messages.
  std::string frameNote() const { return frames_in_file > 1 ? " (frame " + std::to_string(frame + 1) + ")" : ""; }
  std::string label() const { return file + frameNote(); }
};

// An attribute of one frame: in its per-frame functional group, else the shared one (both
// inside `macro`), else at the top level of the dataset (single-frame and legacy files).
struct FrameItems {
  DcmItem* top = nullptr;
  DcmItem* per_frame = nullptr;
  DcmItem* shared = nullptr;
};

std::optional<std::vector<double>> findDoubles(const FrameItems& items, const DcmTagKey& macro, const DcmTagKey& tag,
                                               unsigned long count) {
  const auto from = [&](DcmItem* item) -> std::optional<std::vector<double>> {
    if (!item) return std::nullopt;
    std::vector<double> values(count);
    for (unsigned long n = 0; n < count; ++n) {
      if (item->findAndGetFloat64(tag, values[n], n).bad()) return std::nullopt;
    }
    return values;
  };
  for (DcmItem* group : {items.per_frame, items.shared}) {
    DcmItem* macro_item = nullptr;
    if (group && group->findAndGetSequenceItem(macro, macro_item, 0).good()) {
      if (auto v = from(macro_item)) return v;
    }
  }
  return from(items.top);
}

std::vector<double> requireDoubles(const FrameItems& items, const DicomFrame& f, const DcmTagKey& macro,
                                   const DcmTagKey& tag, const char* name, unsigned long count) {
  auto values = findDoubles(items, macro, tag, count);
  if (!values)
    fail(f.file, name,
         "missing or not " + std::to_string(count) + " numbers" + f.frameNote() + " (is this a CT/MR image?)");
  for (double v : *values) {
    if (!std::isfinite(v)) fail(f.file, name, "must be finite" + f.frameNote());
  }
  return *values;
}

void readFrameGeometry(const FrameItems& items, DicomFrame& f) {
  const auto pos =
      requireDoubles(items, f, DCM_PlanePositionSequence, DCM_ImagePositionPatient, "ImagePositionPatient", 3);
  const auto ori =
      requireDoubles(items, f, DCM_PlaneOrientationSequence, DCM_ImageOrientationPatient, "ImageOrientationPatient", 6);
  const auto spacing = requireDoubles(items, f, DCM_PixelMeasuresSequence, DCM_PixelSpacing, "PixelSpacing", 2);
  f.position = {pos[0], pos[1], pos[2]};
  f.row_axis = Vector3d(ori[0], ori[1], ori[2]);
  f.column_axis = Vector3d(ori[3], ori[4], ori[5]);
  if (f.row_axis.norm() < 0.5 || f.column_axis.norm() < 0.5)
    fail(f.file, "ImageOrientationPatient", "row and column directions must be unit vectors" + f.frameNote());
  f.row_axis.normalize();
  f.column_axis.normalize();
  if (std::abs(f.row_axis.dot(f.column_axis)) > 1e-3)
    fail(f.file, "ImageOrientationPatient", "row and column directions must be orthogonal" + f.frameNote());
  f.row_spacing = spacing[0];
  f.column_spacing = spacing[1];
  if (!(f.row_spacing > 0.0) || !(f.column_spacing > 0.0)) fail(f.file, "PixelSpacing", "must be > 0" + f.frameNote());
  if (auto s = findDoubles(items, DCM_PixelValueTransformationSequence, DCM_RescaleSlope, 1)) f.slope = (*s)[0];
  if (auto i = findDoubles(items, DCM_PixelValueTransformationSequence, DCM_RescaleIntercept, 1)) f.intercept = (*i)[0];
  if (!std::isfinite(f.slope) || !std::isfinite(f.intercept))
    fail(f.file, "RescaleSlope/RescaleIntercept", "must be finite" + f.frameNote());
}

// The frames of one file (empty if it holds no image, e.g. a DICOMDIR or a report).
std::vector<DicomFrame> dicomFramesOf(const std::string& file, DcmDataset& ds) {
  if (!ds.tagExists(DCM_PixelData)) return {};
  DicomFrame base;
  base.file = file;
  OFString uid;
  if (ds.findAndGetOFString(DCM_SeriesInstanceUID, uid).good()) base.series_uid = uid.c_str();
  Uint16 rows = 0, columns = 0;
  ds.findAndGetUint16(DCM_Rows, rows);
  ds.findAndGetUint16(DCM_Columns, columns);
  base.rows = rows;
  base.columns = columns;
  if (ds.findAndGetSint32(DCM_NumberOfFrames, base.frames_in_file).bad()) base.frames_in_file = 1;
  if (base.frames_in_file < 1 || base.frames_in_file > kMaxVolumeDim)
    fail(file, "NumberOfFrames",
         std::to_string(base.frames_in_file) + " is outside [1, " + std::to_string(kMaxVolumeDim) + "]");

  FrameItems items{&ds, nullptr, nullptr};
  ds.findAndGetSequenceItem(DCM_SharedFunctionalGroupsSequence, items.shared, 0);
  std::vector<DicomFrame> frames;
  for (Sint32 n = 0; n < base.frames_in_file; ++n) {
    DicomFrame f = base;
    f.frame = static_cast<Uint32>(n);
    items.per_frame = nullptr;
    ds.findAndGetSequenceItem(DCM_PerFrameFunctionalGroupsSequence, items.per_frame, n);
    readFrameGeometry(items, f);
    frames.push_back(f);
  }
  return frames;
}

std::unique_ptr<DcmFileFormat> loadDicom(const std::string& file) {
  auto ff = std::make_unique<DcmFileFormat>();
  const OFCondition status = ff->loadFile(file.c_str());  // large values stay on disk until read
  if (status.bad()) fail(file, "file", std::string("not readable as DICOM: ") + status.text());
  return ff;
}

// The DICM preamble, or a bare dataset (old ACR-NEMA style) starting with group 0002 or 0008.
// Cheap, so a folder's notes and thumbnails are skipped without DCMTK parsing (and logging).
bool looksLikeDicom(const std::string& file) {
  if (hasDicomPreamble(file)) return true;
  std::ifstream in(file, std::ios::binary);
  unsigned char tag[2] = {};
  if (!in.read(reinterpret_cast<char*>(tag), 2)) return false;
  const unsigned group_le = tag[0] | (tag[1] << 8u), group_be = (tag[0] << 8u) | tag[1];
  return group_le == 0x0002 || group_le == 0x0008 || group_be == 0x0002 || group_be == 0x0008;
}

// Every frame of every image file in `files`; in a folder, files that are not DICOM at all
// are skipped, DICOM files DCMTK cannot parse are refused.
std::vector<DicomFrame> collectDicomFrames(const std::vector<std::string>& files, bool skip_non_dicom) {
  std::vector<DicomFrame> frames;
  for (const std::string& file : files) {
    if (skip_non_dicom && !looksLikeDicom(file)) continue;
    const auto ff = loadDicom(file);
    for (DicomFrame& f : dicomFramesOf(file, *ff->getDataset())) frames.push_back(std::move(f));
  }
  return frames;
}

// Same series, size, orientation and pixel spacing as the first frame.
void checkSameGrid(const std::string& where, const std::vector<DicomFrame>& frames) {
  const DicomFrame& a = frames.front();
  for (const DicomFrame& b : frames) {
    const std::string pair = a.label() + " and " + b.label();
    if (b.series_uid != a.series_uid)
      fail(where, "SeriesInstanceUID", "more than one series (" + a.series_uid + ", " + b.series_uid + ")");
    if (b.rows != a.rows || b.columns != a.columns)
      fail(where, "Rows/Columns",
           "slice sizes differ: " + std::to_string(a.columns) + "x" + std::to_string(a.rows) + " vs " +
               std::to_string(b.columns) + "x" + std::to_string(b.rows) + " (" + pair + ")");
    if ((b.row_axis - a.row_axis).norm() > 1e-4 || (b.column_axis - a.column_axis).norm() > 1e-4)
      fail(where, "ImageOrientationPatient", "slice orientations differ (" + pair + ")");
    if (std::abs(b.row_spacing - a.row_spacing) > 1e-4 * a.row_spacing ||
        std::abs(b.column_spacing - a.column_spacing) > 1e-4 * a.column_spacing)
      fail(where, "PixelSpacing", "pixel spacings differ (" + pair + ")");
  }
}

// Sorts the frames along the slice normal and returns the slice spacing, after checking the
// positions are distinct, uniformly spaced (within 1%) and stacked along the normal: a
// gantry-tilted (sheared) stack is refused once its drift reaches a quarter pixel.
double sortAndCheckSlices(const std::string& where, std::vector<DicomFrame>& frames) {
  const Vector3d normal = frames.front().row_axis.cross(frames.front().column_axis);
  const double pixel = std::min(frames.front().row_spacing, frames.front().column_spacing);
  const auto along = [&](const DicomFrame& f) { return f.position.dot(normal); };
  std::stable_sort(frames.begin(), frames.end(),
                   [&](const DicomFrame& a, const DicomFrame& b) { return along(a) < along(b); });
  if (frames.size() < 2) return 1.0;  // checkDims refuses a single slice
  const double spacing = (along(frames.back()) - along(frames.front())) / static_cast<double>(frames.size() - 1);
  for (size_t n = 1; n < frames.size(); ++n) {
    const DicomFrame& a = frames[n - 1];
    const DicomFrame& b = frames[n];
    const double gap = along(b) - along(a);
    if (gap < 1e-3)
      fail(where, "ImagePositionPatient", "duplicate slice position (" + a.label() + " and " + b.label() + ")");
    if (std::abs(gap - spacing) > kSliceSpacingTolerance * spacing) {
      std::ostringstream os;
      os << "slice spacing not uniform: " << gap << " mm between " << a.label() << " and " << b.label() << ", mean "
         << spacing << " mm";
      fail(where, "ImagePositionPatient", os.str());
    }
  }
  const Vector3d span = frames.back().position - frames.front().position;
  const double drift = (span - span.dot(normal) * normal).norm();
  if (drift > 0.25 * pixel)
    fail(where, "ImagePositionPatient", "slices are not stacked along their normal (gantry tilt is not supported)");
  return spacing;
}

// The pixel attributes carmd reads, checked before anything is decoded.
void checkPixelFormat(const std::string& file, DcmDataset& ds) {
  Uint16 samples = 1, allocated = 0, stored = 0, high = 0;
  ds.findAndGetUint16(DCM_SamplesPerPixel, samples);
  if (samples != 1) fail(file, "SamplesPerPixel", std::to_string(samples) + " not supported (must be 1: greyscale)");
  if (ds.findAndGetUint16(DCM_BitsAllocated, allocated).bad()) fail(file, "BitsAllocated", "missing");
  if (allocated != 8 && allocated != 16 && allocated != 32)
    fail(file, "BitsAllocated", std::to_string(allocated) + " not supported (8, 16, 32)");
  if (ds.findAndGetUint16(DCM_BitsStored, stored).bad()) stored = allocated;
  if (ds.findAndGetUint16(DCM_HighBit, high).bad()) high = static_cast<Uint16>(stored - 1);
  if (stored < 1 || stored > allocated || high < stored - 1 || high >= allocated)
    fail(file, "BitsStored/HighBit", "inconsistent with BitsAllocated " + std::to_string(allocated));
}

// Decodes one frame (drivers/dicom_pixels: any transfer syntax) into slab, rescaled.
void decodeDicomFrame(DcmDataset& ds, const DicomFrame& f, float* slab) {
  if (!ds.tagExists(DCM_PixelData)) fail(f.file, "PixelData", "missing");
  checkPixelFormat(f.file, ds);
  try {
    drivers::DicomPixels(ds).modality(f.frame, f.slope, f.intercept, slab);
  } catch (const drivers::DicomPixelError& e) {
    fail(f.file, "PixelData", std::string("cannot decode") + f.frameNote() + ": " + e.what());
  }
}

Volume readDicom(const std::string& where, const std::vector<std::string>& files, bool is_directory,
                  const InputLimits& limits) {
  std::vector<DicomFrame> frames = collectDicomFrames(files, is_directory);
  if (frames.empty()) fail(where, "PixelData", "no DICOM image found");
  checkSameGrid(where, frames);
  const double slice_spacing = sortAndCheckSlices(where, frames);
  const DicomFrame& first = frames.front();
  Matrix3d axes;
  axes << first.row_axis, first.column_axis, first.row_axis.cross(first.column_axis);
  Volume volume = makeVolume(where,
                             {"Columns/Rows/slice count", "PixelSpacing/ImagePositionPatient", "ImagePositionPatient",
                              "ImageOrientationPatient"},
                             Vector3i(first.columns, first.rows, static_cast<int>(frames.size())),
                             Vector3d(first.column_spacing, first.row_spacing, slice_spacing), first.position, axes,
                             limits);

  // Decode file by file (a multi-frame file is loaded once), each frame into its slab.
  std::map<std::string, std::vector<size_t>> slices_of_file;
  for (size_t k = 0; k < frames.size(); ++k) slices_of_file[frames[k].file].push_back(k);
  const size_t slab = static_cast<size_t>(first.rows) * first.columns;
  for (const auto& [file, slices] : slices_of_file) {
    const auto ff = loadDicom(file);
    for (size_t k : slices) decodeDicomFrame(*ff->getDataset(), frames[k], volume.data.data() + k * slab);
  }
  return volume;
}

std::vector<std::string> filesIn(const std::string& dir) {
  std::vector<std::string> files;
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(dir, ec)) {
    if (entry.is_regular_file()) files.push_back(entry.path().string());
  }
  if (ec) fail(dir, "directory", "cannot list: " + ec.message());
  std::sort(files.begin(), files.end());
  return files;
}

}  // namespace

bool hasDicomPreamble(const std::string& file) {
  std::ifstream in(file, std::ios::binary);
  char magic[132] = {};
  return in.read(magic, sizeof magic) && std::memcmp(magic + 128, "DICM", 4) == 0;
}

Volume readDicomDirectory(const std::string& dir, const InputLimits& limits) {
  return readDicom(dir, filesIn(dir), true, limits);
}

Volume readDicomFile(const std::string& file, const InputLimits& limits) {
  return readDicom(file, {file}, false, limits);
}

}  // namespace carmd::volume_detail
