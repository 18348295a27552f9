#pragma once
// What the volume readers (drivers/volume_*.cpp) share; internal to them, nobody else
// includes it. One error shape (fail), the geometry checks every format goes through
// (makeVolume: sizes, spacing, origin, an orthonormal direction), the text-header helpers
// of MetaImage and NRRD, and the sample decoder of the raw formats (MetaImage, NRRD, NIfTI).
#include <Eigen/Core>
#include <cstddef>
#include <fstream>
#include <initializer_list>
#include <istream>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "core/volume.hpp"
#include "drivers/volume_io.hpp"

namespace carmd::volume_detail {

using Eigen::Matrix3d;
using Eigen::Vector3d;
using Eigen::Vector3i;

// Throws VolumeError(file, field, why).
[[noreturn]] void fail(const std::string& file, const std::string& field, const std::string& why);

std::string lowercase(std::string s);
std::string_view trim(std::string_view s);
bool endsWith(std::string_view s, std::string_view suffix);

// ---------------------------------------------------------------------------------
// Geometry checks shared by every format, run before any voxel is allocated.

// Which header field each part of the geometry came from, for the error messages.
struct GeometryFields {
  std::string dims, spacing, origin, direction;
};

// A Volume with validated geometry and room for its voxels: each size in [2, kMaxVolumeDim]
// and at most kMaxVolumeVoxels in all, spacing finite and > 0, origin finite, direction
// columns normalized and orthogonal (Volume::patientToVoxel inverts it by transposing).
// Also refuses, naming the size field, a volume larger than limits.max_volume_mib.
Volume makeVolume(const std::string& file, const GeometryFields& fields, const Vector3i& dims, const Vector3d& spacing,
                  const Vector3d& origin, const Matrix3d& direction, const InputLimits& limits);

// An axis-scaled direction matrix (NRRD space directions, NIfTI sform) split into spacing
// (column lengths) and a direction (makeVolume normalizes the columns).
Vector3d columnNorms(const Matrix3d& m);

// ---------------------------------------------------------------------------------
// Text headers (MetaImage "key = value", NRRD "field: value"). Numbers go through
// from_chars: locale-independent, and "nan"/"inf" parse, so they reach the range checks
// and get a precise message instead of "not a number".

inline constexpr size_t kMaxHeaderBytes = 1024 * 1024;

double parseDouble(const std::string& file, const std::string& field, std::string_view token);
std::vector<double> parseNumbers(const std::string& file, const std::string& field, std::string_view text,
                                 size_t count);
Vector3d parseVector3(const std::string& file, const std::string& field, std::string_view text);
long long parseInteger(const std::string& file, const std::string& field, std::string_view token);
Vector3i parseDims(const std::string& file, const std::string& field, std::string_view text);

// A parsed text header: field name -> value (MetaImage keys, NRRD fields).
using HeaderFields = std::map<std::string, std::string>;
// The value of the first of `names` the header has (aliases), or nullptr.
const std::string* findField(const HeaderFields& fields, std::initializer_list<const char*> names);
// The value of `name`, else "<file>: <name>: missing".
const std::string& requireField(const HeaderFields& fields, const std::string& file, const char* name);

std::ifstream openBinary(const std::string& file);
// One '\n'-terminated line without its "\r\n"; nullopt at end of file.
std::optional<std::string> readHeaderLine(std::istream& in, const std::string& file);
// A header line for an error message: binary junk cut short.
std::string excerpt(std::string_view line);
// A detached data file, relative to the header's folder.
std::string besideHeader(const std::string& header, std::string_view name);

// ---------------------------------------------------------------------------------
// Voxel payloads: a byte source (raw stream, zlib stream, gzFile) decoded into floats.

enum class Scalar { U8, I8, U16, I16, U32, I32, F32, F64 };
size_t scalarSize(Scalar s);

class ByteSource {
 public:
  virtual ~ByteSource() = default;
  // Fills up to n bytes; fewer only at the end of the data.
  virtual size_t read(unsigned char* dst, size_t n) = 0;
};

std::unique_ptr<ByteSource> streamSource(std::istream& in);
// zlib or gzip (auto-detected) data read from `in`, at most `compressed_size` bytes of it;
// corrupt data is a VolumeError naming `field`.
std::unique_ptr<ByteSource> inflateSource(std::istream& in, const std::string& file, const std::string& field,
                                          std::optional<size_t> compressed_size);

// Reads out.size() samples of `type`, chunk by chunk so no second full-size buffer is
// needed; fewer bytes than that is "data: truncated: expected N bytes of voxels, got M".
void readSamples(ByteSource& src, const std::string& file, Scalar type, bool big_endian, std::vector<float>& out);

// ---------------------------------------------------------------------------------
// The formats (volume_metaimage.cpp, volume_nrrd.cpp, volume_nifti.cpp,
// volume_dicom_series.cpp); readVolume picks one by the path.

Volume readMetaImage(const std::string& file, const InputLimits& limits);
Volume readNrrd(const std::string& file, const InputLimits& limits);
Volume readNifti(const std::string& file, const InputLimits& limits);
// A folder of DICOM slices (files that are not DICOM are skipped), or one DICOM file.
Volume readDicomDirectory(const std::string& dir, const InputLimits& limits);
Volume readDicomFile(const std::string& file, const InputLimits& limits);
bool hasDicomPreamble(const std::string& file);

}  // namespace carmd::volume_detail
