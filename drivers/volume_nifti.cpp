// NIfTI-1 and NIfTI-2 (.nii, .nii.gz) through libnifti2 (Debian libnifti2-dev): it reads
// the header in either byte order and layout, and turns the qform (quaternion, qfac,
// offsets) and sform into ijk -> RAS+ matrices. What stays here is what carmd refuses and
// how it says so (each check names the header field), RAS+ -> LPS, and the voxels: read
// through the same sample decoder as MetaImage and NRRD, so a short file gets the same
// "truncated: expected N bytes, got M" message and no second full-size buffer is needed.
#include <nifti2_io.h>
#include <zlib.h>

#include <Eigen/Core>
#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/volume_common.hpp"

namespace carmd::volume_detail {
namespace {

// gzip or plain file through zlib's gzFile (gzread passes uncompressed files through).
class GzFileSource final : public ByteSource {
 public:
  GzFileSource(const std::string& file, const std::string& field) : file_(file), field_(field) {
    gz_ = gzopen(file.c_str(), "rb");
    if (!gz_) fail(file, "file", "cannot open");
  }
  ~GzFileSource() override { gzclose(gz_); }
  GzFileSource(const GzFileSource&) = delete;
  GzFileSource& operator=(const GzFileSource&) = delete;

  size_t read(unsigned char* dst, size_t n) override {
    size_t produced = 0;
    while (produced < n) {
      const unsigned chunk = static_cast<unsigned>(std::min<size_t>(n - produced, 1u << 30));
      const int got = gzread(gz_, dst + produced, chunk);
      if (got < 0) {
        int err = 0;
        fail(file_, field_, std::string("corrupt compressed data (") + gzerror(gz_, &err) + ")");
      }
      if (got == 0) break;
      produced += static_cast<size_t>(got);
    }
    return produced;
  }
  // Skips to an absolute offset in the uncompressed data; false past the end.
  bool skipTo(size_t offset) {
    std::vector<unsigned char> scratch(4096);
    size_t at = static_cast<size_t>(gztell(gz_));
    while (at < offset) {
      const size_t got = read(scratch.data(), std::min(scratch.size(), offset - at));
      if (got == 0) return false;
      at += got;
    }
    return true;
  }

 private:
  gzFile gz_ = nullptr;
  std::string file_, field_;
};


struct NimDeleter {
  void operator()(nifti_image* nim) const { nifti_image_free(nim); }
};
using NimPtr = std::unique_ptr<nifti_image, NimDeleter>;
struct FreeDeleter {
  void operator()(void* p) const { std::free(p); }
};

// libnifti reports its failures on stderr; carmd's own checks below say what is wrong
// instead, in a VolumeError naming the field.
void quietLibnifti() {
  static std::once_flag once;
  std::call_once(once, [] { nifti_set_debug_level(0); });
}

// Why libnifti found no NIfTI-1 or NIfTI-2 header: sizeof_hdr (the first word, in either
// byte order) says which one the file claims to be.
[[noreturn]] void failUnreadableHeader(const std::string& file) {
  GzFileSource src(file, "header");
  unsigned char bytes[sizeof(nifti_2_header)] = {};
  const size_t got = src.read(bytes, sizeof bytes);
  std::int32_t size = 0;
  std::memcpy(&size, bytes, sizeof size);
  const std::int32_t swapped = static_cast<std::int32_t>(__builtin_bswap32(static_cast<std::uint32_t>(size)));
  if (got < 4) fail(file, "header", "truncated: shorter than 348 bytes");
  if (size == 348 || swapped == 348) {
    if (got < 348) fail(file, "header", "truncated: shorter than 348 bytes");
    fail(file, "header", "not a readable NIfTI-1 header");
  }
  if (size == 540 || swapped == 540) {
    if (got < 540) fail(file, "sizeof_hdr", "540 (NIfTI-2), but the file is shorter than a NIfTI-2 header");
    fail(file, "sizeof_hdr", "540 (NIfTI-2), but not a valid NIfTI-2 header (magic 'n+2')");
  }
  fail(file, "sizeof_hdr", "neither 348 nor 540: not a NIfTI-1 file (nor NIfTI-2)");
}

Scalar niftiScalar(const std::string& file, int datatype, int bitpix) {
  static const std::map<int, Scalar> kTypes = {{DT_UINT8, Scalar::U8},   {DT_INT16, Scalar::I16},
                                               {DT_INT32, Scalar::I32},  {DT_FLOAT32, Scalar::F32},
                                               {DT_FLOAT64, Scalar::F64}, {DT_INT8, Scalar::I8},
                                               {DT_UINT16, Scalar::U16}, {DT_UINT32, Scalar::U32}};
  const auto it = kTypes.find(datatype);
  if (it == kTypes.end())
    fail(file, "datatype",
         std::to_string(datatype) + " not supported (uint8, int8, int16, uint16, int32, uint32, float32, float64)");
  if (static_cast<size_t>(bitpix) != 8 * scalarSize(it->second))
    fail(file, "bitpix", std::to_string(bitpix) + " does not match datatype " + std::to_string(datatype));
  return it->second;
}

template <class Dims>
Vector3i niftiDims(const std::string& file, const Dims& dim) {
  const long long ndim = dim[0];
  if (ndim < 3 || ndim > 7) fail(file, "dim[0]", std::to_string(ndim) + " dimensions not supported (must be 3)");
  for (long long n = 4; n <= ndim; ++n) {
    if (dim[n] != 1)
      fail(file, "dim[0]",
           std::to_string(ndim) + " dimensions with dim[" + std::to_string(n) + "] = " + std::to_string(dim[n]) +
               " not supported (must be 3)");
  }
  Vector3i dims;  // clamped into int range here; makeVolume gives the real message
  for (int a = 0; a < 3; ++a) dims[a] = static_cast<int>(std::clamp<long long>(dim[a + 1], INT32_MIN, INT32_MAX));
  return dims;
}

nifti_image* toImage(const nifti_1_header& h, const std::string& file) {
  return nifti_convert_n1hdr2nim(h, file.c_str());
}
nifti_image* toImage(const nifti_2_header& h, const std::string& file) {
  return nifti_convert_n2hdr2nim(h, file.c_str());
}

// Rows 0..2 of a libnifti 4x4 (ijk -> RAS+ mm).
Eigen::Matrix<double, 3, 4> affineOf(const nifti_dmat44& m) {
  Eigen::Matrix<double, 3, 4> a;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) a(r, c) = m.m[r][c];
  return a;
}

// One header (NIfTI-1 or NIfTI-2, in host byte order; `swapped`: the file's is the other)
// -> the volume. The transform: sform if sform_code > 0, else qform if qform_code > 0, else
// pixdim alone (nifti1.h's methods 3, 2 and 1), then RAS+ -> LPS.
template <class Header>
Volume readNiftiWith(const std::string& file, const Header& h, bool swapped, const InputLimits& limits) {
  constexpr size_t kHeaderSize = sizeof(Header);  // 348 or 540
  const std::string_view magic(h.magic, 3);
  if (magic == "ni1" || magic == "ni2") fail(file, "magic", "two-file NIfTI (.hdr + .img) not supported");
  if (magic != "n+1" && magic != "n+2") fail(file, "magic", "not 'n+1' or 'n+2'");
  const Scalar type = niftiScalar(file, h.datatype, h.bitpix);
  const Vector3i dims = niftiDims(file, h.dim);
  if (h.qform_code > 0 && !(std::isfinite(h.quatern_b) && std::isfinite(h.quatern_c) && std::isfinite(h.quatern_d)))
    fail(file, "quatern_b/c/d (qform)", "must be finite");

  const NimPtr nim(toImage(h, file));
  if (!nim) fail(file, "header", "refused by libnifti");
  const Eigen::DiagonalMatrix<double, 3> ras_to_lps(-1.0, -1.0, 1.0);
  const bool sform = h.sform_code > 0;
  const Eigen::Matrix<double, 3, 4> affine = affineOf(sform ? nim->sto_xyz : nim->qto_xyz);
  const Matrix3d axes = ras_to_lps * affine.leftCols<3>();
  const Vector3d origin = ras_to_lps * affine.col(3);
  // The spacing is pixdim as written for the qform and no transform (libnifti takes its
  // absolute value; carmd refuses a negative one), the sform's column lengths otherwise.
  const Vector3d pixdim(h.pixdim[1], h.pixdim[2], h.pixdim[3]);
  const GeometryFields fields =
      sform ? GeometryFields{"dim", "srow_x/srow_y/srow_z (sform)", "srow_x/srow_y/srow_z (sform)",
                             "srow_x/srow_y/srow_z (sform)"}
      : h.qform_code > 0 ? GeometryFields{"dim", "pixdim", "qoffset_x/y/z (qform)", "quatern_b/c/d (qform)"}
                         : GeometryFields{"dim", "pixdim", "qoffset", "qform"};
  Volume volume = makeVolume(file, fields, dims, sform ? columnNorms(axes) : pixdim, origin, axes, limits);

  const double vox_offset = static_cast<double>(h.vox_offset);
  if (!std::isfinite(vox_offset) || vox_offset < static_cast<double>(kHeaderSize) || vox_offset > 1e12)
    fail(file, "vox_offset",
         std::to_string(h.vox_offset) + " must be >= " + std::to_string(kHeaderSize) + " (and plausible)");
  GzFileSource src(file, "data");
  if (!src.skipTo(static_cast<size_t>(vox_offset)))
    fail(file, "data", "truncated: the file ends before vox_offset " + std::to_string(h.vox_offset));
  readSamples(src, file, type, (std::endian::native == std::endian::big) != swapped, volume.data);

  // scl_slope == 0 means "no scaling" (nifti1.h).
  const double slope = h.scl_slope, inter = h.scl_inter;
  if (slope == 0.0 || !std::isfinite(slope)) return volume;
  if (!std::isfinite(inter)) fail(file, "scl_inter", "must be finite");
  if (slope == 1.0 && inter == 0.0) return volume;
  for (float& v : volume.data) v = static_cast<float>(v * slope + inter);
  return volume;
}

}  // namespace

Volume readNifti(const std::string& file, const InputLimits& limits) {
  quietLibnifti();
  int version = 0;
  // Only the version from this first read: nifti_read_header leaves the header in the
  // file's byte order; nifti_read_n1_hdr / n2_hdr swap it and say whether they did.
  const std::unique_ptr<void, FreeDeleter> probe(nifti_read_header(file.c_str(), &version, 0));
  int swapped = 0;
  if (probe && version == 1) {
    const std::unique_ptr<nifti_1_header, FreeDeleter> h(nifti_read_n1_hdr(file.c_str(), &swapped, 0));
    if (h) return readNiftiWith(file, *h, swapped != 0, limits);
  } else if (probe && version == 2) {
    const std::unique_ptr<nifti_2_header, FreeDeleter> h(nifti_read_n2_hdr(file.c_str(), &swapped, 0));
    if (h) return readNiftiWith(file, *h, swapped != 0, limits);
  }
  failUnreadableHeader(file);
}

}  // namespace carmd::volume_detail
