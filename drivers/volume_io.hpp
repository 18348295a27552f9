#pragma once
// Reads a 3D scalar volume (a CT/MR angiography, a segmentation, a phantom) from disk into
// carmd::Volume, placed in DICOM LPS mm whatever frame the file uses.
//
// Formats, picked by the path:
//   - a directory, or a file with the DICOM preamble (or .dcm): a DICOM series of single-frame
//     slices, or one multi-frame (enhanced) CT/MR file, read with DCMTK. JPEG, JPEG-LS and RLE
//     transfer syntaxes decode. Slices are ordered along the slice normal; inconsistent series
//     (mixed series, orientation, size or pixel spacing, duplicate positions, spacing varying by
//     more than 1%, gantry tilt) are refused.
//   - .mha / .mhd: MetaImage (ITK's format; already LPS). TransformMatrix is authoritative and
//     AnatomicalOrientation is ignored, as ITK does (the shared aorta.mha says LPI while its
//     matrix, diag(-1, -1, 1), is RAI).
//   - .nrrd / .nhdr: NRRD (LPS or RAS space, converted to LPS).
//   - .nii / .nii.gz: NIfTI-1 or NIfTI-2, read with libnifti2 (RAS+, converted to LPS; sform,
//     else qform, else pixdim).
//
// One file per format: drivers/volume_metaimage.cpp, volume_nrrd.cpp, volume_nifti.cpp,
// volume_dicom_series.cpp, over what they share (drivers/volume_common.hpp). Why small
// hand-written MetaImage and NRRD readers rather than ITK: each is a text header followed by
// raw or zlib data, a page of code over zlib; ITK is not a dependency of this project and
// would dwarf the rest of it. NIfTI goes through Debian's libnifti2 and DICOM through DCMTK
// (transfer syntaxes, codecs, sequences; pixels decoded by drivers/dicom_pixels).
//
// Values become float: integer types as is, NIfTI scl_slope/scl_inter and DICOM
// RescaleSlope/RescaleIntercept applied. Direction columns are normalized to unit length and
// must be orthogonal (Volume::patientToVoxel transposes the direction). A DICOM directory is
// not searched recursively; files in it that are not DICOM are skipped.
#include <stdexcept>
#include <string>

#include "core/error.hpp"
#include "core/input_limits.hpp"
#include "core/volume.hpp"

namespace carmd {

// Every failure of readVolume: unreadable, malformed, inconsistent or unsupported input.
// what() is "<file>: <field>: <why>", e.g. "x.mha: ElementSpacing: must be finite and > 0".
class VolumeError : public InputError {
 public:
  VolumeError(const std::string& file, const std::string& field, const std::string& why);
  const std::string& file() const { return file_; }
  const std::string& field() const { return field_; }

 private:
  std::string file_;
  std::string field_;
};

// Limits on what readVolume accepts: each dimension in [2, 4096], at most 1.1e9 voxels.
inline constexpr int kMaxVolumeDim = 4096;
inline constexpr double kMaxVolumeVoxels = 1.1e9;

// Reads the volume at path (see the formats above). Throws VolumeError naming the file and
// the offending header field or DICOM attribute, also when the volume would take more
// than limits.max_volume_mib (checked from the header, before allocating).
Volume readVolume(const std::string& path, const InputLimits& limits = {});

}  // namespace carmd
