#include "drivers/volume_io.hpp"

#include <dcmtk/config/osconfig.h>  // must come before every other DCMTK header
#include <dcmtk/dcmdata/dcrleerg.h>
#include <dcmtk/dcmdata/dctk.h>
#include <dcmtk/dcmjpeg/djencode.h>
#include <dcmtk/dcmjpls/djencode.h>
#include <gtest/gtest.h>
#include <nifti/nifti2.h>  // the NIfTI-2 header layout, for writing one
#include <unistd.h>
#include <zlib.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <limits>
#include <map>
#include <sstream>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "sim/phantom.hpp"

namespace carmd {
namespace {

namespace fs = std::filesystem;
using Eigen::Matrix3d;
using Eigen::Vector3d;
using Eigen::Vector3i;

// ---------------------------------------------------------------------------------
// Helpers: a scratch folder per test, raw bytes, compression, error checks.

class VolumeIo : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("carmd_volume_io_" + std::to_string(getpid()) + "_" + info->test_suite_name() + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ignored;
    fs::remove_all(dir_, ignored);
  }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }

  fs::path dir_;
};

void writeFile(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  ASSERT_TRUE(out.good()) << path;
}

template <class T>
std::string bytesOf(const std::vector<T>& values, bool big_endian = false) {
  std::string out;
  for (const T& v : values) {
    char b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    if (big_endian != (std::endian::native == std::endian::big)) std::reverse(b, b + sizeof(T));
    out.append(b, sizeof(T));
  }
  return out;
}

// zlib (MetaImage CompressedData) or gzip (NRRD encoding: gzip) stream of bytes.
std::string deflateBytes(const std::string& bytes, bool gzip) {
  z_stream zs{};
  EXPECT_EQ(deflateInit2(&zs, Z_BEST_COMPRESSION, Z_DEFLATED, gzip ? 15 + 16 : 15, 8, Z_DEFAULT_STRATEGY), Z_OK);
  std::string out(deflateBound(&zs, static_cast<uLong>(bytes.size())) + 32, '\0');
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(bytes.data()));
  zs.avail_in = static_cast<uInt>(bytes.size());
  zs.next_out = reinterpret_cast<Bytef*>(out.data());
  zs.avail_out = static_cast<uInt>(out.size());
  EXPECT_EQ(deflate(&zs, Z_FINISH), Z_STREAM_END);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  return out;
}

// readVolume(path) must throw a VolumeError whose message starts "<file>: <field>:" and
// contains `detail`.
void expectVolumeError(const std::string& path, const std::string& field, const std::string& detail = "",
                       const std::string& file_in_message = "") {
  const std::string file = file_in_message.empty() ? path : file_in_message;
  try {
    readVolume(path);
    ADD_FAILURE() << "no VolumeError for " << path << " (expected field " << field << ")";
  } catch (const VolumeError& e) {
    const std::string what = e.what();
    EXPECT_EQ(what.rfind(file + ": " + field + ": ", 0), 0u) << what;
    EXPECT_EQ(e.field(), field) << what;
    EXPECT_NE(what.find(detail), std::string::npos) << what << "\n  lacks: " << detail;
  }
}

void expectNear(const Vector3d& actual, const Vector3d& expected, double tol, const std::string& what) {
  EXPECT_LT((actual - expected).norm(), tol) << what << ": " << actual.transpose() << " vs " << expected.transpose();
}

// i + 10 j + 100 k: every voxel tells where it is.
float ramp(int i, int j, int k) { return static_cast<float>(i + 10 * j + 100 * k); }

void expectRamp(const Volume& v, float scale = 1.0f, float offset = 0.0f) {
  ASSERT_EQ(v.data.size(), static_cast<size_t>(v.dims.prod()));
  for (int k = 0; k < v.dims.z(); ++k)
    for (int j = 0; j < v.dims.y(); ++j)
      for (int i = 0; i < v.dims.x(); ++i)
        ASSERT_FLOAT_EQ(v.at(i, j, k), scale * ramp(i, j, k) + offset) << i << "," << j << "," << k;
}

template <class T>
std::vector<T> rampValues(const Vector3i& dims, T offset = 0) {
  std::vector<T> values;
  for (int k = 0; k < dims.z(); ++k)
    for (int j = 0; j < dims.y(); ++j)
      for (int i = 0; i < dims.x(); ++i) values.push_back(static_cast<T>(ramp(i, j, k) + offset));
  return values;
}

// ---------------------------------------------------------------------------------
// Real data: the contrast-enhanced MR angiography of an abdominal aorta.

TEST(VolumeIoReal, ReadsTheAortaMra) {
  const std::string file = std::string(CARMD_SHARED_DATA) + "/mra-aorta/aorta.mha";
  if (!fs::exists(file)) GTEST_SKIP() << file << " not present";
  const Volume v = readVolume(file);
  EXPECT_EQ(v.dims, Vector3i(157, 393, 34));
  expectNear(v.spacing, Vector3d(0.878906, 0.878906, 1.50009), 1e-9, "spacing");
  expectNear(v.origin, Vector3d(-156.445, -24.6094, 0.0), 1e-9, "origin");
  EXPECT_TRUE(v.direction.isApprox(Vector3d(-1, -1, 1).asDiagonal().toDenseMatrix())) << v.direction;
  // Voxel (1, 2, 3) is one column to the right (-x) and two rows anterior (-y) of the origin.
  expectNear(v.voxelToPatient(Vector3d(1, 2, 3)), Vector3d(-156.445 - 0.878906, -24.6094 - 2 * 0.878906, 4.50027), 1e-4,
             "voxel (1,2,3)");

  ASSERT_EQ(v.data.size(), 157u * 393u * 34u);
  EXPECT_TRUE(std::all_of(v.data.begin(), v.data.end(), [](float x) { return std::isfinite(x); }));
  std::vector<float> sorted = v.data;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const float median = sorted[sorted.size() / 2];
  const float max = *std::max_element(v.data.begin(), v.data.end());
  const float min = *std::min_element(v.data.begin(), v.data.end());
  // Bright contrast-filled lumen against dark background tissue.
  EXPECT_GE(min, 0.0f);
  EXPECT_GT(max, 5.0f * median) << "median " << median << " max " << max;
  EXPECT_GT(max, min);
}

// ---------------------------------------------------------------------------------
// MetaImage.

// A rotation that is not symmetric, so a transposed TransformMatrix would show.
Matrix3d obliqueDirection() {
  return Eigen::AngleAxisd(0.5, Vector3d(1, 2, 3).normalized()).toRotationMatrix() *
         Vector3d(1, -1, -1).asDiagonal();  // det +1: still a rotation
}

TEST_F(VolumeIo, MetaImageRoundTripsThroughTheProjectsWriter) {
  Volume written;
  written.dims = Vector3i(5, 4, 3);
  written.spacing = Vector3d(0.5, 0.75, 1.25);
  written.origin = Vector3d(10.5, -20.25, 30.125);
  written.direction = obliqueDirection();
  written.data = rampValues<float>(written.dims, 0.5f);
  const std::string file = path("phantom.mha");
  sim::writeMetaImage(written, file);

  const Volume read = readVolume(file);
  EXPECT_EQ(read.dims, written.dims);
  EXPECT_EQ(read.spacing, written.spacing);
  EXPECT_EQ(read.origin, written.origin);
  EXPECT_TRUE(read.direction.isApprox(written.direction, 1e-12)) << read.direction << "\nvs\n" << written.direction;
  EXPECT_EQ(read.data, written.data);
  for (const Vector3d& ijk : {Vector3d(0, 0, 0), Vector3d(4, 0, 0), Vector3d(0, 3, 0), Vector3d(4, 3, 2)})
    expectNear(read.voxelToPatient(ijk), written.voxelToPatient(ijk), 1e-9, "voxelToPatient");
}

// TransformMatrix triples are the i, j, k axes (ITK's convention).
TEST_F(VolumeIo, MetaImageDetachedCompressedBigEndianShorts) {
  const Vector3i dims(4, 3, 2);
  const std::string raw = deflateBytes(bytesOf(rampValues<std::int16_t>(dims, -150), /*big_endian=*/true), false);
  writeFile(path("short.zraw"), raw);
  writeFile(path("short.mhd"),
            "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = True\n"
            "CompressedData = True\nCompressedDataSize = " +
                std::to_string(raw.size()) +
                "\nTransformMatrix = 0 1 0 0 0 -1 -1 0 0\nOffset = 1 2 3\nElementSpacing = 0.5 0.6 0.7\n"
                "DimSize = 4 3 2\nElementType = MET_SHORT\nElementDataFile = short.zraw\n");
  const Volume v = readVolume(path("short.mhd"));
  EXPECT_EQ(v.dims, dims);
  expectRamp(v, 1.0f, -150.0f);
  // i runs along +y (posterior), j along -z (inferior), k along -x (right).
  expectNear(v.voxelToPatient(Vector3d(1, 0, 0)), Vector3d(1, 2.5, 3), 1e-12, "i");
  expectNear(v.voxelToPatient(Vector3d(0, 1, 0)), Vector3d(1, 2, 2.4), 1e-12, "j");
  expectNear(v.voxelToPatient(Vector3d(0, 0, 1)), Vector3d(0.3, 2, 3), 1e-12, "k");
}

template <class T>
void checkMetaElementType(const std::string& file, const char* type, bool big_endian) {
  const Vector3i dims(3, 2, 2);
  const auto values = rampValues<T>(dims, std::is_signed_v<T> ? T(-100) : T(0));
  writeFile(file, std::string("NDims = 3\nBinaryDataByteOrderMSB = ") + (big_endian ? "True" : "False") +
                      "\nDimSize = 3 2 2\nElementType = " + type + "\nElementDataFile = LOCAL\n" +
                      bytesOf(values, big_endian));
  const Volume v = readVolume(file);
  ASSERT_EQ(v.dims, dims) << type;
  expectRamp(v, 1.0f, std::is_signed_v<T> ? -100.0f : 0.0f);
  EXPECT_EQ(v.spacing, Vector3d::Ones());
  EXPECT_EQ(v.origin, Vector3d::Zero());
  EXPECT_EQ(v.direction, Matrix3d::Identity());
}

TEST_F(VolumeIo, MetaImageEveryElementType) {
  for (bool msb : {false, true}) {
    SCOPED_TRACE(msb ? "MSB" : "LSB");
    checkMetaElementType<std::uint8_t>(path("u8.mha"), "MET_UCHAR", msb);
    checkMetaElementType<std::int8_t>(path("i8.mha"), "MET_CHAR", msb);
    checkMetaElementType<std::uint16_t>(path("u16.mha"), "MET_USHORT", msb);
    checkMetaElementType<std::int16_t>(path("i16.mha"), "MET_SHORT", msb);
    checkMetaElementType<std::uint32_t>(path("u32.mha"), "MET_UINT", msb);
    checkMetaElementType<std::int32_t>(path("i32.mha"), "MET_INT", msb);
    checkMetaElementType<float>(path("f32.mha"), "MET_FLOAT", msb);
    checkMetaElementType<double>(path("f64.mha"), "MET_DOUBLE", msb);
  }
}

// Header lines of a valid 3x2x2 MET_FLOAT .mha; a test replaces or drops one.
using Lines = std::vector<std::pair<std::string, std::string>>;
const Lines kMetaLines = {{"ObjectType", "Image"},     {"NDims", "3"},
                          {"BinaryData", "True"},      {"BinaryDataByteOrderMSB", "False"},
                          {"CompressedData", "False"}, {"TransformMatrix", "1 0 0 0 1 0 0 0 1"},
                          {"Offset", "0 0 0"},         {"ElementSpacing", "1 1 1"},
                          {"DimSize", "3 2 2"},        {"ElementType", "MET_FLOAT"},
                          {"ElementDataFile", "LOCAL"}};

std::string metaHeader(const std::map<std::string, std::string>& changes) {
  std::string text;
  for (const auto& [key, value] : kMetaLines) {
    const auto it = changes.find(key);
    if (it != changes.end() && it->second.empty()) continue;  // dropped
    text += key + " = " + (it != changes.end() ? it->second : value) + "\n";
  }
  return text;
}

const std::string kTwelveFloats = bytesOf(std::vector<float>(12, 1.0f));

TEST_F(VolumeIo, MetaImageBadInput) {
  struct Case {
    std::map<std::string, std::string> changes;
    std::string payload;
    std::string field, detail;
  };
  const std::string zlib12 = deflateBytes(kTwelveFloats, false);
  const std::vector<Case> cases = {
      {{{"NDims", "2"}, {"DimSize", "3 2"}}, kTwelveFloats, "NDims", "must be 3"},
      {{{"NDims", "4"}}, kTwelveFloats, "NDims", "must be 3"},
      {{{"ElementSpacing", "0 1 1"}}, kTwelveFloats, "ElementSpacing", "must be finite and > 0"},
      {{{"ElementSpacing", "1 -0.5 1"}}, kTwelveFloats, "ElementSpacing", "must be finite and > 0"},
      {{{"ElementSpacing", "1 1 nan"}}, kTwelveFloats, "ElementSpacing", "must be finite and > 0"},
      {{{"ElementSpacing", "1 1"}}, kTwelveFloats, "ElementSpacing", "expected 3 values"},
      {{{"ElementSpacing", "1 one 1"}}, kTwelveFloats, "ElementSpacing", "not a number"},
      {{{"DimSize", "5000 2 2"}}, kTwelveFloats, "DimSize", "outside [2, 4096]"},
      {{{"DimSize", "4096 4096 100"}}, kTwelveFloats, "DimSize", "more than the 1.1e9"},
      // 1.08e9 voxels (within the count) as floats are 4120 MiB, above the default
      // limits.max_volume_mib: refused from the header, before 4 GiB are allocated.
      {{{"DimSize", "1024 1024 1030"}}, kTwelveFloats, "DimSize", "4120 MiB, more than limits.max_volume_mib = 4096"},
      {{{"DimSize", "1 12 1"}}, kTwelveFloats, "DimSize", "outside [2, 4096]"},
      {{{"DimSize", "3 -2 2"}}, kTwelveFloats, "DimSize", "outside [2, 4096]"},
      {{{"DimSize", "3 2 2.5"}}, kTwelveFloats, "DimSize", "not an integer"},
      {{{"ElementType", "MET_LONG"}}, kTwelveFloats, "ElementType", "'MET_LONG' not supported"},
      {{{"ElementType", "MET_FLOAT_ARRAY"}}, kTwelveFloats, "ElementType", "not supported"},
      {{{"ElementType", ""}}, kTwelveFloats, "ElementType", "missing"},
      {{{"DimSize", ""}}, kTwelveFloats, "DimSize", "missing"},
      {{{"ElementDataFile", ""}}, "", "ElementDataFile", "missing"},
      {{{"ElementDataFile", "absent.raw"}}, "", "ElementDataFile", "cannot open"},
      {{}, kTwelveFloats.substr(0, 40), "data", "truncated: expected 48 bytes of voxels, got 40"},
      {{{"CompressedData", "True"}}, zlib12.substr(0, zlib12.size() / 2), "data", "truncated"},
      {{{"CompressedData", "True"}}, std::string(30, 'x'), "CompressedData", "corrupt compressed data"},
      {{{"TransformMatrix", "1 0 0 0.5 1 0 0 0 1"}}, kTwelveFloats, "TransformMatrix", "not orthogonal"},
      {{{"TransformMatrix", "1 0 0 0 0 0 0 0 1"}}, kTwelveFloats, "TransformMatrix", "zero length"},
      {{{"Offset", "0 inf 0"}}, kTwelveFloats, "Offset", "must be finite"},
      {{{"BinaryData", "False"}}, kTwelveFloats, "BinaryData", "ASCII"},
  };
  for (size_t n = 0; n < cases.size(); ++n) {
    const Case& c = cases[n];
    SCOPED_TRACE("case " + std::to_string(n) + ": " + c.field);
    const std::string file = path("bad" + std::to_string(n) + ".mha");
    writeFile(file, metaHeader(c.changes) + c.payload);
    expectVolumeError(file, c.field, c.detail);
  }
}

// The configured limit (limits.max_volume_mib), every format through the same check.
TEST(VolumeIoReal, AVolumeAboveTheMemoryLimitIsRefusedNamingTheLimit) {
  const std::string file = std::string(CARMD_SHARED_DATA) + "/mra-aorta/aorta.mha";
  if (!fs::exists(file)) GTEST_SKIP() << file << " not present";
  InputLimits limits;
  limits.max_volume_mib = 7;  // the aorta is 157 x 393 x 34 floats: 8 MiB
  try {
    readVolume(file, limits);
    FAIL() << "read although above the limit";
  } catch (const VolumeError& e) {
    EXPECT_EQ(e.field(), "DimSize") << e.what();
    EXPECT_NE(std::string(e.what()).find("157 x 393 x 34 voxels take 8 MiB, more than limits.max_volume_mib = 7"),
              std::string::npos)
        << e.what();
  }
  limits.max_volume_mib = 9;
  EXPECT_EQ(readVolume(file, limits).dims, Vector3i(157, 393, 34));
}

TEST_F(VolumeIo, MissingFileAndUnknownExtension) {
  expectVolumeError(path("nope.mha"), "file", "not found");
  expectVolumeError(path("nope"), "file", "not found");
  writeFile(path("volume.xyz"), "hello");
  expectVolumeError(path("volume.xyz"), "extension", "unknown format '.xyz'");
  writeFile(path("volume.nrrd"), "NRRX0004\n");
  expectVolumeError(path("volume.nrrd"), "magic", "not a NRRD file");
}

// ---------------------------------------------------------------------------------
// NRRD.

TEST_F(VolumeIo, NrrdRawLpsBigEndian) {
  const Vector3i dims(4, 3, 2);
  writeFile(path("lps.nrrd"),
            "NRRD0004\n# a comment\ntype: short\ndimension: 3\nspace: left-posterior-superior\nsizes: 4 3 2\n"
            "space directions: (0,0.5,0) (-0.7,0,0) (0,0,2)\nkinds: domain domain domain\nendian: big\n"
            "encoding: raw\nspace origin: (1,2,3)\nmodality:=CT\n\n" +
                bytesOf(rampValues<std::int16_t>(dims, -50), true));
  const Volume v = readVolume(path("lps.nrrd"));
  EXPECT_EQ(v.dims, dims);
  expectRamp(v, 1.0f, -50.0f);
  expectNear(v.spacing, Vector3d(0.5, 0.7, 2.0), 1e-12, "spacing");
  // LPS already: voxel (i, j, k) at (1 - 0.7 j, 2 + 0.5 i, 3 + 2 k).
  for (const Vector3d& ijk : {Vector3d(0, 0, 0), Vector3d(3, 0, 0), Vector3d(0, 2, 0), Vector3d(3, 2, 1)})
    expectNear(v.voxelToPatient(ijk), Vector3d(1 - 0.7 * ijk.y(), 2 + 0.5 * ijk.x(), 3 + 2 * ijk.z()), 1e-12,
               "voxelToPatient");
}

TEST_F(VolumeIo, NrrdGzipRasConvertsToLps) {
  const Vector3i dims(3, 4, 5);
  writeFile(path("ras.nrrd"),
            "NRRD0005\ntype: float\ndimension: 3\nspace: right-anterior-superior\nsizes: 3 4 5\n"
            "space directions: (0.8,0,0) (0,0.9,0) (0,0,1.1)\nendian: little\nencoding: gzip\n"
            "space origin: (10,20,30)\n\n" +
                deflateBytes(bytesOf(rampValues<float>(dims, 0.25f)), true));
  const Volume v = readVolume(path("ras.nrrd"));
  EXPECT_EQ(v.dims, dims);
  expectRamp(v, 1.0f, 0.25f);
  expectNear(v.spacing, Vector3d(0.8, 0.9, 1.1), 1e-12, "spacing");
  expectNear(v.origin, Vector3d(-10, -20, 30), 1e-12, "origin");
  // RAS (10 + 0.8 i, 20 + 0.9 j, 30 + 1.1 k) is LPS (-10 - 0.8 i, -20 - 0.9 j, 30 + 1.1 k).
  expectNear(v.voxelToPatient(Vector3d(2, 1, 3)), Vector3d(-11.6, -20.9, 33.3), 1e-12, "voxel (2,1,3)");
  expectNear(v.voxelToPatient(Vector3d(2, 3, 4)), Vector3d(-11.6, -22.7, 34.4), 1e-12, "voxel (2,3,4)");
}

TEST_F(VolumeIo, NrrdDetachedDataWithSpacingsAndByteSkip) {
  const Vector3i dims(2, 3, 2);
  writeFile(path("data.raw"), "JUNK" + bytesOf(rampValues<std::uint8_t>(dims)));
  writeFile(path("detached.nhdr"),
            "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 3 2\nspacings: 0.5 0.25 3\nencoding: raw\n"
            "byte skip: 4\ndata file: data.raw\n");
  const Volume v = readVolume(path("detached.nhdr"));
  EXPECT_EQ(v.dims, dims);
  expectRamp(v);
  EXPECT_EQ(v.spacing, Vector3d(0.5, 0.25, 3));
  EXPECT_EQ(v.direction, Matrix3d::Identity());
}

using Fields = std::vector<std::pair<std::string, std::string>>;
const Fields kNrrdFields = {{"type", "float"},
                            {"dimension", "3"},
                            {"space", "left-posterior-superior"},
                            {"sizes", "3 2 2"},
                            {"space directions", "(1,0,0) (0,1,0) (0,0,1)"},
                            {"endian", "little"},
                            {"encoding", "raw"},
                            {"space origin", "(0,0,0)"}};

std::string nrrdHeader(const std::map<std::string, std::string>& changes) {
  std::string text = "NRRD0004\n";
  for (const auto& [field, value] : kNrrdFields) {
    const auto it = changes.find(field);
    if (it != changes.end() && it->second.empty()) continue;  // dropped
    text += field + ": " + (it != changes.end() ? it->second : value) + "\n";
  }
  for (const auto& change : changes) {  // added (a pair, not a binding: clang 14 cannot capture bindings)
    if (std::none_of(kNrrdFields.begin(), kNrrdFields.end(), [&](const auto& f) { return f.first == change.first; }))
      text += change.first + ": " + change.second + "\n";
  }
  return text + "\n";
}

TEST_F(VolumeIo, NrrdBadInput) {
  struct Case {
    std::map<std::string, std::string> changes;
    std::string payload;
    std::string field, detail;
  };
  const std::string gz12 = deflateBytes(kTwelveFloats, true);
  const std::vector<Case> cases = {
      {{{"dimension", "2"}, {"sizes", "3 4"}, {"space directions", "(1,0) (0,1)"}},
       kTwelveFloats,
       "dimension",
       "must be 3"},
      {{{"dimension", "4"}}, kTwelveFloats, "dimension", "must be 3"},
      {{{"type", "int64"}}, kTwelveFloats, "type", "'int64' not supported"},
      {{{"type", "block"}}, kTwelveFloats, "type", "not supported"},
      {{{"encoding", "ascii"}}, kTwelveFloats, "encoding", "'ascii' not supported"},
      {{{"space", "scanner-xyz"}}, kTwelveFloats, "space", "'scanner-xyz' not supported"},
      {{{"space directions", "(1,0,0) (0,0,0) (0,0,1)"}}, kTwelveFloats, "space directions", "must be finite and > 0"},
      {{{"space directions", "(1,0,0) (0,nan,0) (0,0,1)"}},
       kTwelveFloats,
       "space directions",
       "must be finite and > 0"},
      {{{"space directions", "(1,0,0) (0,1,0) none"}}, kTwelveFloats, "space directions", "'none'"},
      {{{"space directions", "(1,0,0) (0,1,0)"}}, kTwelveFloats, "space directions", "three '(x,y,z)'"},
      {{{"space directions", "(1,0,0) (1,1,0) (0,0,1)"}}, kTwelveFloats, "space directions", "not orthogonal"},
      {{{"space", ""}, {"space directions", ""}, {"space origin", ""}, {"spacings", "1 -2 1"}},
       kTwelveFloats,
       "spacings",
       "must be finite and > 0"},
      {{{"space", ""}, {"space directions", ""}, {"space origin", ""}, {"spacings", "1 0 1"}},
       kTwelveFloats,
       "spacings",
       "must be finite and > 0"},
      {{{"space origin", "(0,nan,0)"}}, kTwelveFloats, "space origin", "must be finite"},
      {{{"sizes", "3 2 5000"}}, kTwelveFloats, "sizes", "outside [2, 4096]"},
      {{{"sizes", "4096 4096 70"}}, kTwelveFloats, "sizes", "more than the 1.1e9"},
      {{{"sizes", "3 2 1"}}, kTwelveFloats, "sizes", "outside [2, 4096]"},
      {{{"endian", ""}}, kTwelveFloats, "endian", "missing"},
      {{}, kTwelveFloats.substr(0, 47), "data", "truncated: expected 48 bytes of voxels, got 47"},
      {{{"encoding", "gzip"}}, gz12.substr(0, gz12.size() - 12), "data", "truncated"},
      {{{"data file", "absent.raw"}}, "", "data file", "cannot open"},
  };
  for (size_t n = 0; n < cases.size(); ++n) {
    const Case& c = cases[n];
    SCOPED_TRACE("case " + std::to_string(n) + ": " + c.field);
    const std::string file = path("bad" + std::to_string(n) + ".nrrd");
    writeFile(file, nrrdHeader(c.changes) + c.payload);
    expectVolumeError(file, c.field, c.detail);
  }
}

// ---------------------------------------------------------------------------------
// NIfTI-1, written field by field at nifti1.h's offsets.

struct Nifti {
  std::array<std::int16_t, 8> dim = {3, 3, 2, 2, 1, 1, 1, 1};
  std::int16_t datatype = 16;  // float32
  std::int16_t bitpix = 32;
  std::array<float, 8> pixdim = {1, 1, 1, 1, 0, 0, 0, 0};
  float vox_offset = 352;
  float scl_slope = 0, scl_inter = 0;
  std::int16_t qform_code = 0, sform_code = 0;
  std::array<float, 3> quatern = {0, 0, 0}, qoffset = {0, 0, 0};
  std::array<std::array<float, 4>, 3> srow = {};
  std::int32_t sizeof_hdr = 348;
  std::string magic = std::string("n+1\0", 4);
  bool big_endian = false;

  std::string header() const {
    std::string h(352, '\0');  // 348 + the 4-byte extension flag (no extensions)
    put(h, 0, sizeof_hdr);
    for (int n = 0; n < 8; ++n) put(h, 40 + 2 * n, dim[n]);
    put(h, 70, datatype);
    put(h, 72, bitpix);
    for (int n = 0; n < 8; ++n) put(h, 76 + 4 * n, pixdim[n]);
    put(h, 108, vox_offset);
    put(h, 112, scl_slope);
    put(h, 116, scl_inter);
    put(h, 252, qform_code);
    put(h, 254, sform_code);
    for (int n = 0; n < 3; ++n) put(h, 256 + 4 * n, quatern[n]);
    for (int n = 0; n < 3; ++n) put(h, 268 + 4 * n, qoffset[n]);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) put(h, 280 + 16 * r + 4 * c, srow[r][c]);
    h.replace(344, 4, magic);
    return h;
  }

  template <class T>
  void put(std::string& h, size_t offset, T value) const {
    const std::string b = bytesOf(std::vector<T>{value}, big_endian);
    h.replace(offset, b.size(), b);
  }
};

void writeGzip(const std::string& path, const std::string& bytes) {
  gzFile gz = gzopen(path.c_str(), "wb");
  ASSERT_NE(gz, nullptr);
  ASSERT_EQ(gzwrite(gz, bytes.data(), static_cast<unsigned>(bytes.size())), static_cast<int>(bytes.size()));
  ASSERT_EQ(gzclose(gz), Z_OK);
}

TEST_F(VolumeIo, NiftiGzRasSformWithScaling) {
  Nifti n;
  n.dim = {3, 4, 3, 2, 1, 1, 1, 1};
  n.datatype = 4;  // int16
  n.bitpix = 16;
  n.pixdim = {1, 0.8f, 0.9f, 1.5f, 1, 0, 0, 0};
  n.scl_slope = 2.0f;
  n.scl_inter = -100.0f;
  n.sform_code = 1;  // scanner RAS: i along +y (anterior), j along -x (right)
  n.srow = {{{0, -0.9f, 0, 50}, {0.8f, 0, 0, -60}, {0, 0, 1.5f, 70}}};
  n.qform_code = 1;  // a different qform: the sform must win
  n.quatern = {0.3f, 0.1f, 0.2f};
  n.qoffset = {1, 2, 3};
  const Vector3i dims(4, 3, 2);
  writeGzip(path("ras.nii.gz"), n.header() + bytesOf(rampValues<std::int16_t>(dims, -20)));

  const Volume v = readVolume(path("ras.nii.gz"));
  EXPECT_EQ(v.dims, dims);
  expectRamp(v, 2.0f, -140.0f);  // 2 (ramp - 20) - 100
  expectNear(v.spacing, Vector3d(0.8, 0.9, 1.5), 1e-6, "spacing");
  // RAS (50 - 0.9 j, -60 + 0.8 i, 70 + 1.5 k) is LPS (-50 + 0.9 j, 60 - 0.8 i, 70 + 1.5 k).
  for (const Vector3d& ijk : {Vector3d(0, 0, 0), Vector3d(3, 0, 0), Vector3d(0, 2, 0), Vector3d(3, 2, 1)})
    expectNear(v.voxelToPatient(ijk), Vector3d(-50 + 0.9 * ijk.y(), 60 - 0.8 * ijk.x(), 70 + 1.5 * ijk.z()), 1e-5,
               "voxelToPatient");
}

// NIfTI-2 (540-byte header, 64-bit dims, double transforms), written from nifti2.h's struct:
// the same sform, scaling and RAS+ -> LPS as NIfTI-1.
TEST_F(VolumeIo, Nifti2SformWithScaling) {
  nifti_2_header h{};
  h.sizeof_hdr = 540;
  std::memcpy(h.magic, "n+2\0\r\n\032\n", 8);
  h.datatype = 4;  // int16
  h.bitpix = 16;
  const std::int64_t dim[8] = {3, 4, 3, 2, 1, 1, 1, 1};
  std::copy(dim, dim + 8, h.dim);
  const double pixdim[8] = {1, 0.8, 0.9, 1.5, 1, 0, 0, 0};
  std::copy(pixdim, pixdim + 8, h.pixdim);
  h.vox_offset = 544;
  h.scl_slope = 2.0;
  h.scl_inter = -100.0;
  h.sform_code = 1;
  const double srow[3][4] = {{0, -0.9, 0, 50}, {0.8, 0, 0, -60}, {0, 0, 1.5, 70}};
  std::copy(srow[0], srow[0] + 4, h.srow_x);
  std::copy(srow[1], srow[1] + 4, h.srow_y);
  std::copy(srow[2], srow[2] + 4, h.srow_z);
  static_assert(sizeof(h) == 540);
  const Vector3i dims(4, 3, 2);
  std::string bytes(reinterpret_cast<const char*>(&h), sizeof h);
  bytes += std::string(4, '\0');  // no extensions
  writeGzip(path("two.nii.gz"), bytes + bytesOf(rampValues<std::int16_t>(dims, -20)));

  const Volume v = readVolume(path("two.nii.gz"));
  EXPECT_EQ(v.dims, dims);
  expectRamp(v, 2.0f, -140.0f);
  expectNear(v.spacing, Vector3d(0.8, 0.9, 1.5), 1e-12, "spacing");
  for (const Vector3d& ijk : {Vector3d(0, 0, 0), Vector3d(3, 0, 0), Vector3d(0, 2, 0), Vector3d(3, 2, 1)})
    expectNear(v.voxelToPatient(ijk), Vector3d(-50 + 0.9 * ijk.y(), 60 - 0.8 * ijk.x(), 70 + 1.5 * ijk.z()), 1e-9,
               "voxelToPatient");

  h.vox_offset = 348;  // inside the 540-byte header
  bytes.replace(0, sizeof h, reinterpret_cast<const char*>(&h), sizeof h);
  writeFile(path("bad.nii"), bytes + bytesOf(rampValues<std::int16_t>(dims, -20)));
  expectVolumeError(path("bad.nii"), "vox_offset", "must be >= 540");
}

TEST_F(VolumeIo, NiftiQformQuaternionWithNegativeQfac) {
  Nifti n;
  n.dim = {3, 3, 4, 2, 1, 1, 1, 1};
  n.pixdim = {-1, 0.5f, 0.6f, 0.7f, 0, 0, 0, 0};  // qfac = -1 flips k
  n.qform_code = 1;
  n.quatern = {0, 0, static_cast<float>(std::sqrt(0.5))};  // 90 degrees about z
  n.qoffset = {1, 2, 3};
  const Vector3i dims(3, 4, 2);
  writeFile(path("qform.nii"), n.header() + bytesOf(rampValues<float>(dims)));

  const Volume v = readVolume(path("qform.nii"));
  EXPECT_EQ(v.dims, dims);
  expectRamp(v);
  expectNear(v.spacing, Vector3d(0.5, 0.6, 0.7), 1e-6, "spacing");
  // RAS (1 - 0.6 j, 2 + 0.5 i, 3 - 0.7 k) is LPS (-1 + 0.6 j, -2 - 0.5 i, 3 - 0.7 k).
  for (const Vector3d& ijk : {Vector3d(0, 0, 0), Vector3d(2, 0, 0), Vector3d(0, 3, 0), Vector3d(2, 3, 1)})
    expectNear(v.voxelToPatient(ijk), Vector3d(-1 + 0.6 * ijk.y(), -2 - 0.5 * ijk.x(), 3 - 0.7 * ijk.z()), 1e-6,
               "voxelToPatient");
}

TEST_F(VolumeIo, NiftiBigEndianWithoutTransformUsesPixdim) {
  Nifti n;
  n.big_endian = true;
  n.datatype = 512;  // uint16
  n.bitpix = 16;
  n.pixdim = {1, 2, 3, 4, 0, 0, 0, 0};
  const Vector3i dims(3, 2, 2);
  writeFile(path("plain.nii"), n.header() + bytesOf(rampValues<std::uint16_t>(dims), true));
  const Volume v = readVolume(path("plain.nii"));
  expectRamp(v);
  expectNear(v.voxelToPatient(Vector3d(1, 1, 1)), Vector3d(-2, -3, 4), 1e-12, "voxel (1,1,1)");
}

TEST_F(VolumeIo, NiftiDatatypes) {
  const Vector3i dims(3, 2, 2);
  const auto check = [&](std::int16_t datatype, std::int16_t bitpix, const std::string& data) {
    Nifti n;
    n.datatype = datatype;
    n.bitpix = bitpix;
    writeFile(path("t.nii"), n.header() + data);
    SCOPED_TRACE("datatype " + std::to_string(datatype));
    expectRamp(readVolume(path("t.nii")));
  };
  check(2, 8, bytesOf(rampValues<std::uint8_t>(dims)));
  check(4, 16, bytesOf(rampValues<std::int16_t>(dims)));
  check(512, 16, bytesOf(rampValues<std::uint16_t>(dims)));
  check(8, 32, bytesOf(rampValues<std::int32_t>(dims)));
  check(16, 32, bytesOf(rampValues<float>(dims)));
  check(64, 64, bytesOf(rampValues<double>(dims)));
}

TEST_F(VolumeIo, NiftiBadInput) {
  struct Case {
    std::function<void(Nifti&)> change;
    size_t payload_bytes;
    std::string field, detail;
  };
  const std::vector<Case> cases = {
      {[](Nifti& n) { n.dim[0] = 2; }, 48, "dim[0]", "must be 3"},
      {[](Nifti& n) { n.dim = {4, 3, 2, 2, 5, 1, 1, 1}; }, 48, "dim[0]", "must be 3"},
      {[](Nifti& n) { n.datatype = 32; }, 48, "datatype", "32 not supported"},
      {[](Nifti& n) { n.bitpix = 16; }, 48, "bitpix", "does not match"},
      {[](Nifti& n) { n.pixdim[2] = 0; }, 48, "pixdim", "must be finite and > 0"},
      {[](Nifti& n) { n.pixdim[1] = -1; }, 48, "pixdim", "must be finite and > 0"},
      {[](Nifti& n) { n.pixdim[3] = std::numeric_limits<float>::quiet_NaN(); }, 48, "pixdim", "must be finite and > 0"},
      {[](Nifti& n) {
         n.sform_code = 1;
         n.srow = {{{1, 0, 0, 0}, {0, 0, 0, 0}, {0, 0, 1, 0}}};
       },
       48, "srow_x/srow_y/srow_z (sform)", "must be finite and > 0"},
      {[](Nifti& n) { n.dim[3] = 5000; }, 48, "dim", "outside [2, 4096]"},
      {[](Nifti& n) { n.dim[1] = 1; }, 48, "dim", "outside [2, 4096]"},
      {[](Nifti& n) { n.dim = {3, 4096, 4096, 4096, 1, 1, 1, 1}; }, 48, "dim", "more than the 1.1e9"},
      {[](Nifti&) {}, 20, "data", "truncated: expected 48 bytes of voxels, got 20"},
      {[](Nifti& n) { n.vox_offset = 100; }, 48, "vox_offset", "must be >= 348"},
      {[](Nifti& n) { n.sizeof_hdr = 540; }, 48, "sizeof_hdr", "NIfTI-2"},
      {[](Nifti& n) { n.sizeof_hdr = 100; }, 48, "sizeof_hdr", "not a NIfTI-1 file"},
      {[](Nifti& n) { n.magic = std::string("ni1\0", 4); }, 48, "magic", "two-file"},
  };
  for (size_t n = 0; n < cases.size(); ++n) {
    const Case& c = cases[n];
    SCOPED_TRACE("case " + std::to_string(n) + ": " + c.field);
    Nifti nifti;
    c.change(nifti);
    const std::string bytes = nifti.header() + std::string(c.payload_bytes, '\0');
    const std::string file = path("bad" + std::to_string(n) + (n % 2 ? ".nii" : ".nii.gz"));
    if (n % 2)
      writeFile(file, bytes);
    else
      writeGzip(file, bytes);
    expectVolumeError(file, c.field, c.detail);
  }
  // A .nii.gz cut short inside the voxels (noise, so the gzip stream is as long as the data).
  Nifti nifti;
  nifti.dim = {3, 32, 32, 32, 1, 1, 1, 1};
  std::vector<float> noise(32 * 32 * 32);
  std::uint32_t state = 12345;
  for (float& x : noise) x = static_cast<float>(state = state * 1664525u + 1013904223u);
  std::string gz;
  {
    writeGzip(path("whole.nii.gz"), nifti.header() + bytesOf(noise));
    std::ifstream in(path("whole.nii.gz"), std::ios::binary);
    gz.assign(std::istreambuf_iterator<char>(in), {});
  }
  writeFile(path("cut.nii.gz"), gz.substr(0, gz.size() / 2));
  expectVolumeError(path("cut.nii.gz"), "data", "truncated: expected 131072 bytes of voxels");
}

// ---------------------------------------------------------------------------------
// DICOM, written with DCMTK.

std::string decimalString(std::initializer_list<double> values) {
  std::ostringstream os;
  os.precision(10);
  bool first = true;
  for (double v : values) {
    os << (first ? "" : "\\") << v;
    first = false;
  }
  return os.str();
}

std::string newUid() {
  char uid[100];
  dcmGenerateUniqueIdentifier(uid, SITE_INSTANCE_UID_ROOT);
  return uid;
}

struct Slice {
  Vector3d position;
  Vector3d row{0, 1, 0}, column{0, 0, -1};         // sagittal: normal = row x column = -x
  int rows = 50, columns = 60;                     // 6000 bytes: more than DCMTK loads eagerly (4096)
  double row_spacing = 0.6, column_spacing = 0.8;  // PixelSpacing = row spacing \ column spacing
  std::vector<std::int16_t> pixels;
  E_TransferSyntax transfer = EXS_LittleEndianExplicit;
};

void registerEncoders() {
  DcmRLEEncoderRegistration::registerCodecs();
  DJEncoderRegistration::registerCodecs();
  DJLSEncoderRegistration::registerCodecs();
}

void putCommon(DcmItem& ds, const std::string& series_uid, const char* sop_class, int rows, int columns) {
  ds.putAndInsertString(DCM_SOPClassUID, sop_class);
  ds.putAndInsertString(DCM_SOPInstanceUID, newUid().c_str());
  ds.putAndInsertString(DCM_StudyInstanceUID, "1.2.826.0.1.3680043.2.1125.1");
  ds.putAndInsertString(DCM_SeriesInstanceUID, series_uid.c_str());
  ds.putAndInsertString(DCM_Modality, "CT");
  ds.putAndInsertUint16(DCM_SamplesPerPixel, 1);
  ds.putAndInsertString(DCM_PhotometricInterpretation, "MONOCHROME2");
  ds.putAndInsertUint16(DCM_Rows, static_cast<Uint16>(rows));
  ds.putAndInsertUint16(DCM_Columns, static_cast<Uint16>(columns));
}

void writeSlice(const std::string& file, const Slice& s, const std::string& series_uid) {
  DcmFileFormat ff;
  DcmDataset& ds = *ff.getDataset();
  putCommon(ds, series_uid, UID_CTImageStorage, s.rows, s.columns);
  ds.putAndInsertUint16(DCM_BitsAllocated, 16);
  ds.putAndInsertUint16(DCM_BitsStored, 16);
  ds.putAndInsertUint16(DCM_HighBit, 15);
  ds.putAndInsertUint16(DCM_PixelRepresentation, 1);
  ds.putAndInsertString(DCM_PixelSpacing, decimalString({s.row_spacing, s.column_spacing}).c_str());
  ds.putAndInsertString(
      DCM_ImageOrientationPatient,
      decimalString({s.row.x(), s.row.y(), s.row.z(), s.column.x(), s.column.y(), s.column.z()}).c_str());
  ds.putAndInsertString(DCM_ImagePositionPatient,
                        decimalString({s.position.x(), s.position.y(), s.position.z()}).c_str());
  ds.putAndInsertString(DCM_RescaleSlope, "1.5");
  ds.putAndInsertString(DCM_RescaleIntercept, "-1024");
  ASSERT_TRUE(ds.putAndInsertUint16Array(DCM_PixelData, reinterpret_cast<const Uint16*>(s.pixels.data()),
                                         static_cast<unsigned long>(s.pixels.size()))
                  .good());
  if (s.transfer != EXS_LittleEndianExplicit) {
    ASSERT_TRUE(ds.chooseRepresentation(s.transfer, nullptr).good()) << file;
    ASSERT_TRUE(ds.canWriteXfer(s.transfer)) << file;
  }
  const OFCondition status = ff.saveFile(file.c_str(), s.transfer);
  ASSERT_TRUE(status.good()) << file << ": " << status.text();
  DcmFileFormat check;  // the slice really is in the transfer syntax the test asked for
  ASSERT_TRUE(check.loadFile(file.c_str()).good());
  EXPECT_EQ(check.getDataset()->getOriginalXfer(), s.transfer) << file;
}

// Stored value of voxel (i, j) of slice k; some negative.
std::int16_t storedValue(int i, int j, int k) { return static_cast<std::int16_t>(i + 10 * j + 100 * k - 50); }

std::vector<std::int16_t> slicePixels(const Slice& s, int k) {
  std::vector<std::int16_t> pixels;
  for (int j = 0; j < s.rows; ++j)
    for (int i = 0; i < s.columns; ++i) pixels.push_back(storedValue(i, j, k));
  return pixels;
}

// Four sagittal slices 2.5 mm apart along the normal (-x), written out of order under
// names that do not sort by position, each in a different transfer syntax.
std::vector<Slice> sagittalSeries() {
  const E_TransferSyntax transfers[] = {EXS_LittleEndianExplicit, EXS_RLELossless, EXS_JPEGLSLossless,
                                        EXS_JPEGProcess14SV1};
  std::vector<Slice> slices;
  for (int k = 0; k < 4; ++k) {
    Slice s;
    s.position = Vector3d(5.0 - 2.5 * k, -10.0, 20.0);
    s.pixels = slicePixels(s, k);
    s.transfer = transfers[k];
    slices.push_back(s);
  }
  return slices;
}

void writeSeries(const std::string& dir, const std::vector<Slice>& slices) {
  const std::string uid = newUid();
  const char* names[] = {"c.dcm", "IM0003", "a.dcm", "b.dcm", "z.dcm", "y.dcm"};
  for (size_t n = 0; n < slices.size(); ++n) writeSlice(dir + "/" + names[n % 6], slices[n], uid);
}

TEST_F(VolumeIo, DicomSeriesSortedAlongTheNormalAcrossTransferSyntaxes) {
  registerEncoders();
  fs::create_directories(path("series"));
  writeSeries(path("series"), sagittalSeries());
  writeFile(path("series/README.txt"), "not DICOM: skipped\n");

  const Volume v = readVolume(path("series"));
  EXPECT_EQ(v.dims, Vector3i(60, 50, 4));
  expectNear(v.spacing, Vector3d(0.8, 0.6, 2.5), 1e-9, "spacing (column, row, slice)");
  expectNear(v.origin, Vector3d(5, -10, 20), 1e-9, "origin");
  Matrix3d expected_direction;
  expected_direction << Vector3d(0, 1, 0), Vector3d(0, 0, -1), Vector3d(-1, 0, 0);
  EXPECT_TRUE(v.direction.isApprox(expected_direction, 1e-9)) << v.direction;
  for (int k = 0; k < 4; ++k)
    for (int j = 0; j < 50; ++j)
      for (int i = 0; i < 60; ++i)
        ASSERT_FLOAT_EQ(v.at(i, j, k), 1.5f * storedValue(i, j, k) - 1024.0f) << i << "," << j << "," << k;
  // Column i runs posterior (+y) 0.8 mm, row j inferior (-z) 0.6 mm, slice k right (-x) 2.5 mm.
  expectNear(v.voxelToPatient(Vector3d(3, 2, 3)), Vector3d(-2.5, -7.6, 18.8), 1e-9, "voxel (3,2,3)");
  expectNear(v.patientToVoxel(Vector3d(-2.5, -7.6, 18.8)), Vector3d(3, 2, 3), 1e-9, "patientToVoxel");
}

TEST_F(VolumeIo, DicomMultiFrameWithFunctionalGroupsAndTwelveBitSignedPixels) {
  const int rows = 40, columns = 50, frames = 3;  // 12000 bytes of frames: left on disk until read
  DcmFileFormat ff;
  DcmDataset& ds = *ff.getDataset();
  putCommon(ds, newUid(), UID_EnhancedCTImageStorage, rows, columns);
  ds.putAndInsertString(DCM_NumberOfFrames, std::to_string(frames).c_str());
  ds.putAndInsertUint16(DCM_BitsAllocated, 16);
  ds.putAndInsertUint16(DCM_BitsStored, 12);
  ds.putAndInsertUint16(DCM_HighBit, 11);
  ds.putAndInsertUint16(DCM_PixelRepresentation, 1);
  DcmItem* shared = nullptr;
  ASSERT_TRUE(ds.findOrCreateSequenceItem(DCM_SharedFunctionalGroupsSequence, shared, 0).good());
  DcmItem* item = nullptr;
  shared->findOrCreateSequenceItem(DCM_PlaneOrientationSequence, item, 0);
  item->putAndInsertString(DCM_ImageOrientationPatient, "1\\0\\0\\0\\1\\0");  // axial
  shared->findOrCreateSequenceItem(DCM_PixelMeasuresSequence, item, 0);
  item->putAndInsertString(DCM_PixelSpacing, "0.4\\0.3");
  shared->findOrCreateSequenceItem(DCM_PixelValueTransformationSequence, item, 0);
  item->putAndInsertString(DCM_RescaleSlope, "1");
  item->putAndInsertString(DCM_RescaleIntercept, "-1000");
  // Frames stored top-down (z = 10, 8, 6): the reader must reverse them.
  std::vector<Uint16> words;
  for (int f = 0; f < frames; ++f) {
    DcmItem* per_frame = nullptr;
    ASSERT_TRUE(ds.findOrCreateSequenceItem(DCM_PerFrameFunctionalGroupsSequence, per_frame, f).good());
    per_frame->findOrCreateSequenceItem(DCM_PlanePositionSequence, item, 0);
    item->putAndInsertString(DCM_ImagePositionPatient, decimalString({-3.0, 4.0, 10.0 - 2.0 * f}).c_str());
    const int k = frames - 1 - f;
    for (int j = 0; j < rows; ++j)
      for (int i = 0; i < columns; ++i) {
        const int value = i + 10 * j + 100 * k - 150;                     // -150 .. 489
        words.push_back(static_cast<Uint16>((value & 0x0FFF) | 0xA000));  // junk above the high bit
      }
  }
  ds.putAndInsertUint16Array(DCM_PixelData, words.data(), static_cast<unsigned long>(words.size()));
  ASSERT_TRUE(ff.saveFile(path("enhanced.dcm").c_str(), EXS_LittleEndianExplicit).good());

  const Volume v = readVolume(path("enhanced.dcm"));
  EXPECT_EQ(v.dims, Vector3i(50, 40, 3));
  expectNear(v.spacing, Vector3d(0.3, 0.4, 2.0), 1e-9, "spacing");
  expectNear(v.origin, Vector3d(-3, 4, 6), 1e-9, "origin");
  EXPECT_TRUE(v.direction.isApprox(Matrix3d::Identity(), 1e-12)) << v.direction;
  for (int k = 0; k < 3; ++k)
    for (int j = 0; j < rows; ++j)
      for (int i = 0; i < columns; ++i)
        ASSERT_FLOAT_EQ(v.at(i, j, k), static_cast<float>(i + 10 * j + 100 * k - 150 - 1000)) << i << j << k;
}

TEST_F(VolumeIo, DicomInconsistentSeriesAreRefused) {
  registerEncoders();
  const auto refused = [&](const std::string& name, const std::function<void(std::vector<Slice>&)>& change,
                           const std::string& field, const std::string& detail) {
    SCOPED_TRACE(name);
    std::vector<Slice> slices = sagittalSeries();
    for (Slice& s : slices) s.transfer = EXS_LittleEndianExplicit;
    change(slices);
    const std::string dir = path(name);
    fs::create_directories(dir);
    writeSeries(dir, slices);
    expectVolumeError(dir, field, detail);
  };
  refused(
      "orientation", [](auto& s) { s[2].row = Vector3d(0, 0.6, 0.8), s[2].column = Vector3d(0, 0.8, -0.6); },
      "ImageOrientationPatient", "orientations differ");
  refused(
      "size",
      [](auto& s) {
        s[1].rows = 40;
        s[1].pixels.resize(40 * 60);
      },
      "Rows/Columns", "sizes differ");
  refused(
      "pixel_spacing", [](auto& s) { s[3].row_spacing = 0.7; }, "PixelSpacing", "differ");
  refused(
      "duplicate", [](auto& s) { s[3].position = s[1].position; }, "ImagePositionPatient", "duplicate");
  refused(
      "gap", [](auto& s) { s[3].position.x() -= 1.0; }, "ImagePositionPatient", "not uniform");
  refused(
      "tilt",
      [](auto& s) {
        for (size_t k = 0; k < s.size(); ++k) s[k].position.z() += 0.5 * k;
      },
      "ImagePositionPatient", "not stacked along their normal");
  refused(
      "single_slice", [](auto& s) { s.resize(1); }, "Columns/Rows/slice count", "outside [2, 4096]");
  refused(
      "empty", [](auto& s) { s.clear(); }, "PixelData", "no DICOM image");

  // Two series in one folder.
  fs::create_directories(path("two_series"));
  auto slices = sagittalSeries();
  for (Slice& s : slices) s.transfer = EXS_LittleEndianExplicit;
  writeSeries(path("two_series"), {slices[0], slices[1]});
  writeSlice(path("two_series/other.dcm"), slices[2], newUid());
  expectVolumeError(path("two_series"), "SeriesInstanceUID", "more than one series");

  // A file with the DICM preamble that DCMTK cannot parse is an error, not skipped.
  fs::create_directories(path("broken"));
  writeSeries(path("broken"), {slices[0], slices[1]});
  writeFile(path("broken/bad.dcm"), std::string(128, '\0') + "DICM" + std::string(7, '\x7f'));
  expectVolumeError(path("broken"), "file", "not readable as DICOM", path("broken/bad.dcm"));
}

// Real X-ray angiography: a multi-frame projection sequence, not a CT/MR volume.
TEST(VolumeIoReal, RefusesAnXaProjectionSequence) {
  const std::string file = std::string(CARMD_SHARED_DATA) + "/xa-phantom/IM1.dcm";
  if (!fs::exists(file)) GTEST_SKIP() << file << " not present";
  expectVolumeError(file, "ImagePositionPatient", "is this a CT/MR image?");
}

}  // namespace
}  // namespace carmd
