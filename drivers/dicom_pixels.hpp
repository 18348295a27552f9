#pragma once
// DICOM greyscale pixel data, decoded in one place for every reader of DICOM images (the
// XA run reader, drivers/xa_run.cpp, and the CT/MR series reader,
// drivers/volume_dicom_series.cpp): DCMTK's DicomImage does the transfer syntaxes (with
// the JPEG, JPEG-LS and RLE decoders registered), the bit unpacking (BitsStored bits at
// HighBit, whatever sits above it dropped, sign-extended when PixelRepresentation is 1),
// and here the stored values become what each caller uses: MONOCHROME2-oriented stored
// values (XA frames) or modality values (CT/MR voxels, RescaleSlope/Intercept applied).
//
// Frames are decoded one at a time (DicomImage's partial access), so a long run or a large
// multi-frame file is never decompressed in one piece.
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

class DcmDataset;

namespace carmd::drivers {

// DicomImage could not decode a frame; what() is the reason only (callers add the file).
class DicomPixelError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Registers DCMTK's JPEG (baseline, extended, lossless process 14), JPEG-LS and RLE
// decoders with dcmdata's global codec list; once per process, from any thread.
void registerDicomDecoders();

// The pixel data of one greyscale dataset. The dataset must outlive this object; its
// pixel attributes are validated by the caller (each names them in its own messages).
class DicomPixels {
 public:
  explicit DicomPixels(DcmDataset& dataset);

  // Stored values of frame k (0-based), rows x columns in row order. With
  // `as_monochrome2`, a MONOCHROME1 frame is inverted (2^BitsStored - 1 - v) so that
  // bright means more transmission, as in MONOCHROME2. Throws DicomPixelError.
  std::vector<std::int32_t> stored(unsigned long k, bool as_monochrome2) const;

  // Modality values of frame k: stored * slope + intercept (in double, then float) into
  // `out` (rows x columns floats). The slope and intercept come from the caller, which
  // knows where they are (per-frame functional groups in enhanced CT/MR): DicomImage reads
  // only the top-level ones and would round a fractional slope to its integer pixel type.
  void modality(unsigned long k, double slope, double intercept, float* out) const;

 private:
  DcmDataset& dataset_;
};

}  // namespace carmd::drivers
