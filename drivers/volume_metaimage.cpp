// MetaImage (.mha, .mhd), ITK's format: a "Key = Value" text header, then raw or zlib voxels.
#include <fstream>
#include <initializer_list>
#include <map>
#include <memory>
#include <optional>
#include <string>

#include "drivers/volume_common.hpp"

namespace carmd::volume_detail {
namespace {

bool parseBool(const std::string& file, const std::string& field, std::string_view text) {
  const std::string v = lowercase(std::string(trim(text)));
  if (v == "true" || v == "1") return true;
  if (v == "false" || v == "0") return false;
  fail(file, field, "'" + std::string(text) + "' is not True or False");
}


// ---------------------------------------------------------------------------------
// MetaImage (.mha, .mhd). Keys as ITK's MetaIO writes them; ElementDataFile is the last
// header line and, when LOCAL, the voxels follow it.

struct MetaHeader {
  HeaderFields keys;
  std::streamoff data_offset = 0;  // where LOCAL data starts
};

MetaHeader readMetaHeader(std::istream& in, const std::string& file) {
  MetaHeader h;
  size_t bytes = 0;
  while (auto line = readHeaderLine(in, file)) {
    bytes += line->size() + 1;
    if (bytes > kMaxHeaderBytes) break;
    const auto eq = line->find('=');
    if (trim(*line).empty()) continue;
    if (eq == std::string::npos) fail(file, "header", "line " + excerpt(*line) + " is not 'Key = Value'");
    const std::string key(trim(std::string_view(*line).substr(0, eq)));
    h.keys[key] = std::string(trim(std::string_view(*line).substr(eq + 1)));
    if (key == "ElementDataFile") {
      h.data_offset = in.tellg();
      return h;
    }
  }
  fail(file, "ElementDataFile", "missing (it must end the header)");
}

Scalar metaElementType(const std::string& file, const std::string& type) {
  static const std::map<std::string, Scalar> kTypes = {
      {"MET_UCHAR", Scalar::U8}, {"MET_CHAR", Scalar::I8}, {"MET_USHORT", Scalar::U16}, {"MET_SHORT", Scalar::I16},
      {"MET_UINT", Scalar::U32}, {"MET_INT", Scalar::I32}, {"MET_FLOAT", Scalar::F32},  {"MET_DOUBLE", Scalar::F64}};
  const auto it = kTypes.find(type);
  if (it == kTypes.end())
    fail(file, "ElementType",
         "'" + type +
             "' not supported (MET_UCHAR, MET_CHAR, MET_USHORT, MET_SHORT, MET_UINT, MET_INT, MET_FLOAT, "
             "MET_DOUBLE)");
  return it->second;
}

// MetaIO's TransformMatrix lists the direction of axis 0, then axis 1, then axis 2 (ITK's
// MetaImageIO sets axis i's direction from transformMatrix[3 i .. 3 i + 2], and writes it back
// the same way): consecutive triples are the direction matrix's columns.
Matrix3d metaDirection(const MetaHeader& h, const std::string& file) {
  const std::string* text = findField(h.keys, {"TransformMatrix", "Rotation", "Orientation"});
  if (!text) return Matrix3d::Identity();
  const std::vector<double> m = parseNumbers(file, "TransformMatrix", *text, 9);
  Matrix3d d;
  for (int c = 0; c < 3; ++c)
    for (int r = 0; r < 3; ++r) d(r, c) = m[3 * c + r];
  return d;
}

Volume metaGeometry(const MetaHeader& h, const std::string& file, const InputLimits& limits) {
  const std::string& ndims = requireField(h.keys, file, "NDims");
  if (parseInteger(file, "NDims", std::string(trim(ndims))) != 3)
    fail(file, "NDims", ndims + " not supported (must be 3)");
  const Vector3i dims = parseDims(file, "DimSize", requireField(h.keys, file, "DimSize"));
  const std::string* spacing = findField(h.keys, {"ElementSpacing", "ElementSize"});
  const std::string* offset = findField(h.keys, {"Offset", "Origin", "Position"});
  return makeVolume(file, {"DimSize", "ElementSpacing", "Offset", "TransformMatrix"}, dims,
                    spacing ? parseVector3(file, "ElementSpacing", *spacing) : Vector3d::Ones(),
                    offset ? parseVector3(file, "Offset", *offset) : Vector3d::Zero(), metaDirection(h, file), limits);
}

void checkMetaLayout(const MetaHeader& h, const std::string& file) {
  if (const std::string* t = findField(h.keys, {"ObjectType"}); t && *t != "Image")
    fail(file, "ObjectType", "'" + *t + "' is not Image");
  if (const std::string* b = findField(h.keys, {"BinaryData"}); b && !parseBool(file, "BinaryData", *b))
    fail(file, "BinaryData", "ASCII voxel data not supported");
  if (const std::string* c = findField(h.keys, {"ElementNumberOfChannels"}); c && trim(*c) != "1")
    fail(file, "ElementNumberOfChannels", *c + " not supported (must be 1)");
}

// How the voxels are stored.
struct MetaEncoding {
  Scalar type = Scalar::F32;
  bool big_endian = false;
  bool compressed = false;
  std::optional<size_t> compressed_size;  // CompressedDataSize; else up to the end of the file
};

MetaEncoding metaEncoding(const MetaHeader& h, const std::string& file) {
  MetaEncoding e;
  e.type = metaElementType(file, requireField(h.keys, file, "ElementType"));
  if (const std::string* msb = findField(h.keys, {"BinaryDataByteOrderMSB", "ElementByteOrderMSB"}))
    e.big_endian = parseBool(file, "BinaryDataByteOrderMSB", *msb);
  if (const std::string* compressed = findField(h.keys, {"CompressedData"}))
    e.compressed = parseBool(file, "CompressedData", *compressed);
  if (const std::string* size = findField(h.keys, {"CompressedDataSize"})) {
    const long long n = parseInteger(file, "CompressedDataSize", std::string(trim(*size)));
    if (n < 0) fail(file, "CompressedDataSize", "must be >= 0");
    e.compressed_size = static_cast<size_t>(n);
  }
  return e;
}

// Opens ElementDataFile beside the header (into `detached`) and skips its HeaderSize.
void openMetaDataFile(const MetaHeader& h, const std::string& file, const MetaEncoding& e, size_t voxel_bytes,
                      std::ifstream& detached) {
  const std::string& name = h.keys.at("ElementDataFile");
  if (name.find('%') != std::string::npos || name.rfind("LIST", 0) == 0)
    fail(file, "ElementDataFile", "'" + name + "': multi-file data not supported");
  const std::string data_path = besideHeader(file, name);
  detached.open(data_path, std::ios::binary);
  if (!detached) fail(file, "ElementDataFile", "cannot open '" + data_path + "'");
  const std::string* skip = findField(h.keys, {"HeaderSize"});
  const long long n = skip ? parseInteger(file, "HeaderSize", std::string(trim(*skip))) : 0;
  if (n >= 0) {
    detached.seekg(n);
  } else if (n == -1 && !e.compressed) {  // MetaIO: the voxels are the file's last bytes
    detached.seekg(0, std::ios::end);
    const auto bytes = static_cast<std::streamoff>(voxel_bytes);
    if (detached.tellg() < bytes) fail(file, "data", "truncated: " + data_path + " is shorter than the voxels");
    detached.seekg(-bytes, std::ios::end);
  } else {
    fail(file, "HeaderSize", "must be >= 0, or -1 for uncompressed data");
  }
}

}  // namespace

Volume readMetaImage(const std::string& file, const InputLimits& limits) {
  std::ifstream header_in = openBinary(file);
  const MetaHeader h = readMetaHeader(header_in, file);
  checkMetaLayout(h, file);
  const MetaEncoding e = metaEncoding(h, file);
  Volume volume = metaGeometry(h, file, limits);

  std::ifstream detached;
  std::istream* in = &header_in;
  if (h.keys.at("ElementDataFile") == "LOCAL") {
    header_in.seekg(h.data_offset);
  } else {
    openMetaDataFile(h, file, e, volume.data.size() * scalarSize(e.type), detached);
    in = &detached;
  }
  std::unique_ptr<ByteSource> src;
  if (e.compressed)
    src = inflateSource(*in, file, "CompressedData", e.compressed_size);
  else
    src = streamSource(*in);
  readSamples(*src, file, e.type, e.big_endian, volume.data);
  return volume;
}


}  // namespace carmd::volume_detail
