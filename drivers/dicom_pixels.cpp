#include "drivers/dicom_pixels.hpp"

#include <dcmtk/config/osconfig.h>  // must come before every other DCMTK header
#include <dcmtk/dcmdata/dcrledrg.h>
#include <dcmtk/dcmdata/dctk.h>
#include <dcmtk/dcmimgle/dcmimage.h>
#include <dcmtk/dcmimgle/dipixel.h>
#include <dcmtk/dcmjpeg/djdecode.h>
#include <dcmtk/dcmjpls/djdecode.h>
#include <dcmtk/oflog/oflog.h>

#include <mutex>

namespace carmd::drivers {
namespace {

// Stored values as DicomImage keeps them: no modality transformation (callers want the
// stored values, or apply the rescale themselves), one frame at a time, and embedded
// overlays (bits above HighBit) never read.
constexpr unsigned long kFlags =
    CIF_IgnoreModalityTransformation | CIF_UsePartialAccessToPixelData | CIF_NeverAccessEmbeddedOverlays;

template <class T>
void widen(const void* data, size_t count, std::vector<std::int32_t>& out) {
  const T* p = static_cast<const T*>(data);
  out.assign(p, p + count);
}

}  // namespace

void registerDicomDecoders() {
  static std::once_flag once;
  std::call_once(once, [] {
    DJDecoderRegistration::registerCodecs();    // JPEG baseline, extended, lossless (process 14)
    DJLSDecoderRegistration::registerCodecs();  // JPEG-LS
    DcmRLEDecoderRegistration::registerCodecs();
    // DicomImage notes at INFO level, for every frame, that it skips the modality
    // transformation this file asks it to skip; its warnings and errors still show.
    OFLog::getLogger("dcmtk.dcmimgle").setLogLevel(OFLogger::WARN_LOG_LEVEL);
  });
}

DicomPixels::DicomPixels(DcmDataset& dataset) : dataset_(dataset) { registerDicomDecoders(); }

std::vector<std::int32_t> DicomPixels::stored(unsigned long k, bool as_monochrome2) const {
  DicomImage image(&dataset_, dataset_.getOriginalXfer(), kFlags, k, 1);
  if (image.getStatus() != EIS_Normal) throw DicomPixelError(DicomImage::getString(image.getStatus()));
  const DiPixel* inter = image.getInterData();
  if (!inter || !inter->getData()) throw DicomPixelError("no pixel data for this frame");
  const size_t count = static_cast<size_t>(image.getWidth()) * image.getHeight();
  if (inter->getCount() < count) throw DicomPixelError("fewer pixels than Rows x Columns");
  std::vector<std::int32_t> values;
  switch (inter->getRepresentation()) {
    case EPR_Uint8: widen<Uint8>(inter->getData(), count, values); break;
    case EPR_Sint8: widen<Sint8>(inter->getData(), count, values); break;
    case EPR_Uint16: widen<Uint16>(inter->getData(), count, values); break;
    case EPR_Sint16: widen<Sint16>(inter->getData(), count, values); break;
    case EPR_Uint32: widen<Uint32>(inter->getData(), count, values); break;
    case EPR_Sint32: widen<Sint32>(inter->getData(), count, values); break;
  }
  if (as_monochrome2 && image.getPhotometricInterpretation() == EPI_Monochrome1) {
    Uint16 bits = 0;  // BitsStored, else BitsAllocated (its default)
    if (dataset_.findAndGetUint16(DCM_BitsStored, bits).bad()) dataset_.findAndGetUint16(DCM_BitsAllocated, bits);
    if (bits < 1 || bits > 16) throw DicomPixelError("MONOCHROME1 with BitsStored outside [1, 16]");
    const std::int32_t top = static_cast<std::int32_t>((1u << bits) - 1u);
    for (std::int32_t& v : values) v = top - v;
  }
  return values;
}

void DicomPixels::modality(unsigned long k, double slope, double intercept, float* out) const {
  const std::vector<std::int32_t> values = stored(k, false);
  for (size_t n = 0; n < values.size(); ++n)
    out[n] = static_cast<float>(static_cast<double>(values[n]) * slope + intercept);
}

}  // namespace carmd::drivers
