// NRRD (.nrrd, .nhdr): a "field: value" text header, then raw or gzip voxels.
#include <Eigen/Core>
#include <algorithm>
#include <fstream>
#include <initializer_list>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "drivers/volume_common.hpp"

namespace carmd::volume_detail {
namespace {

void skipBytes(ByteSource& src, const std::string& file, const std::string& field, size_t n) {
  std::vector<unsigned char> scratch(std::min<size_t>(n, 1 << 16));
  size_t skipped = 0;
  while (skipped < n) {
    const size_t got = src.read(scratch.data(), std::min(scratch.size(), n - skipped));
    if (got == 0) fail(file, field, "data ends before the " + std::to_string(n) + " bytes to skip");
    skipped += got;
  }
}

// ---------------------------------------------------------------------------------
// NRRD (.nrrd attached, .nhdr detached). "field: value" lines after the NRRD000N magic,
// a blank line before attached data; "key:=value" pairs and "#" comments are skipped.

struct NrrdHeader {
  HeaderFields fields;
  std::streamoff data_offset = 0;
};

NrrdHeader readNrrdHeader(std::istream& in, const std::string& file) {
  const auto magic = readHeaderLine(in, file);
  if (!magic || magic->rfind("NRRD000", 0) != 0) fail(file, "magic", "not a NRRD file (no NRRD000N first line)");
  NrrdHeader h;
  size_t bytes = magic->size() + 1;
  while (auto line = readHeaderLine(in, file)) {
    bytes += line->size() + 1;
    if (bytes > kMaxHeaderBytes) fail(file, "header", "longer than 1 MiB");
    if (line->empty()) break;  // attached data follows
    if (line->front() == '#' || line->find(":=") != std::string::npos) continue;
    const auto colon = line->find(": ");
    if (colon == std::string::npos) fail(file, "header", "line " + excerpt(*line) + " is not 'field: value'");
    h.fields[lowercase(line->substr(0, colon))] = std::string(trim(std::string_view(*line).substr(colon + 2)));
  }
  h.data_offset = in.tellg();
  return h;
}

Scalar nrrdType(const std::string& file, const std::string& type) {
  static const std::map<std::string, Scalar> kTypes = {{"uchar", Scalar::U8},
                                                       {"unsigned char", Scalar::U8},
                                                       {"uint8", Scalar::U8},
                                                       {"uint8_t", Scalar::U8},
                                                       {"signed char", Scalar::I8},
                                                       {"int8", Scalar::I8},
                                                       {"int8_t", Scalar::I8},
                                                       {"short", Scalar::I16},
                                                       {"short int", Scalar::I16},
                                                       {"signed short", Scalar::I16},
                                                       {"signed short int", Scalar::I16},
                                                       {"int16", Scalar::I16},
                                                       {"int16_t", Scalar::I16},
                                                       {"ushort", Scalar::U16},
                                                       {"unsigned short", Scalar::U16},
                                                       {"unsigned short int", Scalar::U16},
                                                       {"uint16", Scalar::U16},
                                                       {"uint16_t", Scalar::U16},
                                                       {"int", Scalar::I32},
                                                       {"signed int", Scalar::I32},
                                                       {"int32", Scalar::I32},
                                                       {"int32_t", Scalar::I32},
                                                       {"uint", Scalar::U32},
                                                       {"unsigned int", Scalar::U32},
                                                       {"uint32", Scalar::U32},
                                                       {"uint32_t", Scalar::U32},
                                                       {"float", Scalar::F32},
                                                       {"double", Scalar::F64}};
  const auto it = kTypes.find(type);
  if (it == kTypes.end()) fail(file, "type", "'" + type + "' not supported ((u)int8/16/32, float, double)");
  return it->second;
}

// "(x,y,z) (x,y,z) (x,y,z)" -> the three vectors as columns.
Matrix3d parseSpaceDirections(const std::string& file, const std::string& text) {
  Matrix3d m;
  size_t pos = 0;
  for (int c = 0; c < 3; ++c) {
    const size_t open = text.find_first_not_of(" \t", pos);
    if (open != std::string::npos && text.compare(open, 4, "none") == 0)
      fail(file, "space directions", "non-spatial axis ('none') not supported");
    const size_t close = open == std::string::npos ? open : text.find(')', open);
    if (open == std::string::npos || text[open] != '(' || close == std::string::npos)
      fail(file, "space directions", "expected three '(x,y,z)' vectors, got '" + text + "'");
    std::string inner = text.substr(open + 1, close - open - 1);
    std::replace(inner.begin(), inner.end(), ',', ' ');
    m.col(c) = parseVector3(file, "space directions", inner);
    pos = close + 1;
  }
  if (!trim(std::string_view(text).substr(pos)).empty())
    fail(file, "space directions", "more than three vectors in '" + text + "'");
  return m;
}

Vector3d parseSpaceOrigin(const std::string& file, const std::string& text) {
  const std::string_view t = trim(text);
  if (t.size() < 2 || t.front() != '(' || t.back() != ')')
    fail(file, "space origin", "expected '(x,y,z)', got '" + text + "'");
  std::string inner(t.substr(1, t.size() - 2));
  std::replace(inner.begin(), inner.end(), ',', ' ');
  return parseVector3(file, "space origin", inner);
}

// The flips taking a NRRD space's x and y to LPS (z is superior in all three).
Vector3d nrrdSpaceToLps(const std::string& file, const std::string& space) {
  const std::string s = lowercase(space);
  if (s == "left-posterior-superior" || s == "lps") return {1, 1, 1};
  if (s == "right-anterior-superior" || s == "ras") return {-1, -1, 1};
  if (s == "left-anterior-superior" || s == "las") return {1, -1, 1};
  fail(file, "space",
       "'" + space +
           "' not supported (left-posterior-superior, right-anterior-superior, "
           "left-anterior-superior)");
}

Volume nrrdGeometry(const NrrdHeader& h, const std::string& file, const InputLimits& limits) {
  const std::string& dimension = requireField(h.fields, file, "dimension");
  if (parseInteger(file, "dimension", dimension) != 3)
    fail(file, "dimension", dimension + " not supported (must be 3)");
  const Vector3i dims = parseDims(file, "sizes", requireField(h.fields, file, "sizes"));
  const std::string* space = findField(h.fields, {"space"});
  if (!space) {
    // No patient frame: axis-aligned, spacings only, placed at the LPS origin.
    if (findField(h.fields, {"space dimension"}))
      fail(file, "space dimension", "unnamed spaces not supported (use 'space: left-posterior-superior')");
    const std::string* spacings = findField(h.fields, {"spacings"});
    return makeVolume(file, {"sizes", "spacings", "space origin", "space directions"}, dims,
                      spacings ? parseVector3(file, "spacings", *spacings) : Vector3d::Ones(), Vector3d::Zero(),
                      Matrix3d::Identity(), limits);
  }
  const Eigen::DiagonalMatrix<double, 3> to_lps(nrrdSpaceToLps(file, *space));
  const Matrix3d axes = to_lps * parseSpaceDirections(file, requireField(h.fields, file, "space directions"));
  const std::string* origin = findField(h.fields, {"space origin"});
  const Vector3d origin_lps = origin ? Vector3d(to_lps * parseSpaceOrigin(file, *origin)) : Vector3d::Zero();
  return makeVolume(file, {"sizes", "space directions", "space origin", "space directions"}, dims, columnNorms(axes),
                    origin_lps, axes, limits);
}

bool nrrdBigEndian(const NrrdHeader& h, const std::string& file, Scalar type) {
  const std::string* endian = findField(h.fields, {"endian"});
  if (!endian) {
    if (scalarSize(type) > 1) fail(file, "endian", "missing (required for multi-byte types)");
    return false;
  }
  if (*endian == "big") return true;
  if (*endian == "little") return false;
  fail(file, "endian", "'" + *endian + "' is neither little nor big");
}

// "byte skip": bytes before the voxels in the (decoded) data; -1: raw voxels end the file.
long long nrrdByteSkip(const NrrdHeader& h, const std::string& file, bool gzip) {
  if (const std::string* ls = findField(h.fields, {"line skip", "lineskip"}); ls && trim(*ls) != "0")
    fail(file, "line skip", "not supported");
  const std::string* bs = findField(h.fields, {"byte skip", "byteskip"});
  if (!bs) return 0;
  const long long skip = parseInteger(file, "byte skip", *bs);
  if (skip < -1 || (skip == -1 && gzip)) fail(file, "byte skip", *bs + " not supported");
  return skip;
}

// The stream holding the voxels: after the header, or the detached "data file" beside it.
std::istream& nrrdDataStream(const NrrdHeader& h, const std::string& file, std::ifstream& header_in,
                             std::ifstream& detached) {
  const std::string* data_file = findField(h.fields, {"data file", "datafile"});
  if (!data_file) {
    header_in.seekg(h.data_offset);
    return header_in;
  }
  if (data_file->find('%') != std::string::npos || data_file->rfind("LIST", 0) == 0)
    fail(file, "data file", "'" + *data_file + "': multi-file data not supported");
  const std::string data_path = besideHeader(file, *data_file);
  detached.open(data_path, std::ios::binary);
  if (!detached) fail(file, "data file", "cannot open '" + data_path + "'");
  return detached;
}

}  // namespace

Volume readNrrd(const std::string& file, const InputLimits& limits) {
  std::ifstream header_in = openBinary(file);
  const NrrdHeader h = readNrrdHeader(header_in, file);
  const Scalar type = nrrdType(file, requireField(h.fields, file, "type"));
  const std::string& encoding = requireField(h.fields, file, "encoding");
  const bool gzip = encoding == "gzip" || encoding == "gz";
  if (!gzip && encoding != "raw") fail(file, "encoding", "'" + encoding + "' not supported (raw, gzip)");
  const bool big_endian = nrrdBigEndian(h, file, type);
  Volume volume = nrrdGeometry(h, file, limits);
  long long byte_skip = nrrdByteSkip(h, file, gzip);

  std::ifstream detached;
  std::istream& in = nrrdDataStream(h, file, header_in, detached);
  if (byte_skip == -1) {
    const std::streamoff start = in.tellg();
    const auto bytes = static_cast<std::streamoff>(volume.data.size() * scalarSize(type));
    in.seekg(0, std::ios::end);
    if (in.tellg() - start < bytes) fail(file, "data", "truncated: fewer bytes than the voxels need");
    in.seekg(-bytes, std::ios::end);
    byte_skip = 0;
  }
  std::unique_ptr<ByteSource> src;
  if (gzip)
    src = inflateSource(in, file, "encoding", std::nullopt);
  else
    src = streamSource(in);
  skipBytes(*src, file, "byte skip", static_cast<size_t>(byte_skip));
  readSamples(*src, file, type, big_endian, volume.data);
  return volume;
}


}  // namespace carmd::volume_detail
