#include "drivers/volume_common.hpp"

#include <zlib.h>

#include <Eigen/Dense>
#include <algorithm>
#include <bit>
#include <charconv>
#include <cctype>
#include <climits>
#include <cmath>
#include <cstdint>
#include <type_traits>
#include <cstring>
#include <filesystem>
#include <sstream>

namespace carmd::volume_detail {
namespace {

namespace fs = std::filesystem;

constexpr size_t kMaxHeaderLine = 64 * 1024;  // a longer "line" is binary data, not a header
constexpr double kOrthogonalityTolerance = 1e-3;

std::vector<std::string_view> splitWords(std::string_view text) {
  std::vector<std::string_view> words;
  size_t pos = 0;
  while (true) {
    pos = text.find_first_not_of(" \t\r\n", pos);
    if (pos == std::string_view::npos) return words;
    const size_t end = std::min(text.find_first_of(" \t\r\n", pos), text.size());
    words.push_back(text.substr(pos, end - pos));
    pos = end;
  }
}

void checkDims(const std::string& file, const std::string& field, const Vector3i& dims) {
  for (int a = 0; a < 3; ++a) {
    if (dims[a] < 2 || dims[a] > kMaxVolumeDim)
      fail(file, field,
           "size " + std::to_string(dims[a]) + " along axis " + std::to_string(a) + " is outside [2, " +
               std::to_string(kMaxVolumeDim) + "]");
  }
  const double voxels = static_cast<double>(dims[0]) * dims[1] * dims[2];
  if (voxels > kMaxVolumeVoxels)
    fail(file, field, std::to_string(static_cast<long long>(voxels)) + " voxels is more than the 1.1e9 allowed");
}

// Normalizes the direction columns; refuses NaN, zero-length and non-orthogonal axes
// (Volume::patientToVoxel inverts the direction by transposing it).
Matrix3d checkedDirection(const std::string& file, const std::string& field, const Matrix3d& direction) {
  if (!direction.allFinite()) fail(file, field, "must be finite");
  Matrix3d unit;
  for (int c = 0; c < 3; ++c) {
    const double norm = direction.col(c).norm();
    if (norm < 1e-12) fail(file, field, "axis " + std::to_string(c) + " has zero length");
    unit.col(c) = direction.col(c) / norm;
  }
  if (!(unit.transpose() * unit).isIdentity(kOrthogonalityTolerance))
    fail(file, field, "axes are not orthogonal (sheared volumes are not supported)");
  return unit;
}

class StreamSource final : public ByteSource {
 public:
  explicit StreamSource(std::istream& in) : in_(in) {}
  size_t read(unsigned char* dst, size_t n) override {
    in_.read(reinterpret_cast<char*>(dst), static_cast<std::streamsize>(n));
    return static_cast<size_t>(in_.gcount());
  }

 private:
  std::istream& in_;
};

// zlib or gzip (auto-detected) data read from a stream, at most `compressed_size` bytes of it.
class InflateSource final : public ByteSource {
 public:
  InflateSource(std::istream& in, std::string file, std::string field, std::optional<size_t> compressed_size)
      : in_(in), file_(std::move(file)), field_(std::move(field)), left_(compressed_size), buffer_(1 << 20) {
    if (inflateInit2(&zs_, 15 + 32) != Z_OK) fail(file_, field_, "cannot initialise zlib");
  }
  ~InflateSource() override { inflateEnd(&zs_); }
  InflateSource(const InflateSource&) = delete;
  InflateSource& operator=(const InflateSource&) = delete;

  size_t read(unsigned char* dst, size_t n) override {
    size_t produced = 0;
    while (produced < n && !finished_) {
      if (zs_.avail_in == 0 && !refill()) break;  // input ran out mid-stream: truncated
      const size_t want = std::min<size_t>(n - produced, UINT_MAX);
      zs_.next_out = dst + produced;
      zs_.avail_out = static_cast<uInt>(want);
      const int rc = inflate(&zs_, Z_NO_FLUSH);
      produced += want - zs_.avail_out;
      if (rc == Z_STREAM_END) {
        // Concatenated gzip members (pigz, appended chunks) continue the same data.
        if (zs_.avail_in == 0 && !refill())
          finished_ = true;
        else
          inflateReset(&zs_);
      } else if (rc != Z_OK && rc != Z_BUF_ERROR) {
        fail(file_, field_, std::string("corrupt compressed data (") + (zs_.msg ? zs_.msg : "zlib error") + ")");
      }
    }
    return produced;
  }

 private:
  bool refill() {
    size_t want = buffer_.size();
    if (left_) want = std::min(want, *left_);
    if (want == 0) return false;
    in_.read(reinterpret_cast<char*>(buffer_.data()), static_cast<std::streamsize>(want));
    const auto got = static_cast<size_t>(in_.gcount());
    if (left_) *left_ -= got;
    zs_.next_in = buffer_.data();
    zs_.avail_in = static_cast<uInt>(got);
    return got > 0;
  }

  std::istream& in_;
  std::string file_, field_;
  std::optional<size_t> left_;
  std::vector<unsigned char> buffer_;
  z_stream zs_{};
  bool finished_ = false;
};

template <class T>
void convertSamples(const unsigned char* src, size_t count, bool swap, float* dst) {
  unsigned char bytes[sizeof(T)];
  for (size_t n = 0; n < count; ++n) {
    std::memcpy(bytes, src + n * sizeof(T), sizeof(T));
    if (swap) std::reverse(bytes, bytes + sizeof(T));
    T value;
    std::memcpy(&value, bytes, sizeof(T));
    dst[n] = static_cast<float>(value);
  }
}

// The C++ type of each Scalar, written once: calls f(std::type_identity<T>{}).
template <class F>
decltype(auto) visitScalar(Scalar s, F&& f) {
  switch (s) {
    case Scalar::U8: return f(std::type_identity<std::uint8_t>{});
    case Scalar::I8: return f(std::type_identity<std::int8_t>{});
    case Scalar::U16: return f(std::type_identity<std::uint16_t>{});
    case Scalar::I16: return f(std::type_identity<std::int16_t>{});
    case Scalar::U32: return f(std::type_identity<std::uint32_t>{});
    case Scalar::I32: return f(std::type_identity<std::int32_t>{});
    case Scalar::F32: return f(std::type_identity<float>{});
    case Scalar::F64: return f(std::type_identity<double>{});
  }
  return f(std::type_identity<std::uint8_t>{});  // not a Scalar: as bytes
}

void convertSamples(Scalar type, const unsigned char* src, size_t count, bool swap, float* dst) {
  visitScalar(type, [&](auto t) { convertSamples<typename decltype(t)::type>(src, count, swap, dst); });
}

}  // namespace

void fail(const std::string& file, const std::string& field, const std::string& why) {
  throw VolumeError(file, field, why);
}

std::string lowercase(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

std::string_view trim(std::string_view s) {
  const auto first = s.find_first_not_of(" \t\r\n");
  if (first == std::string_view::npos) return {};
  const auto last = s.find_last_not_of(" \t\r\n");
  return s.substr(first, last - first + 1);
}

// A header line for an error message: binary junk cut short.
std::string excerpt(std::string_view line) {
  constexpr size_t kMax = 60;
  return "'" + std::string(line.substr(0, kMax)) + (line.size() > kMax ? "...'" : "'");
}

bool endsWith(std::string_view s, std::string_view suffix) {
  return s.size() >= suffix.size() && s.substr(s.size() - suffix.size()) == suffix;
}


// ---------------------------------------------------------------------------------
// Numbers in text headers. from_chars: locale-independent, and it accepts "nan"/"inf" so
// those reach the range checks and get a precise message instead of "not a number".

double parseDouble(const std::string& file, const std::string& field, std::string_view token) {
  if (!token.empty() && token.front() == '+') token.remove_prefix(1);
  double value = 0.0;
  const auto [end, ec] = std::from_chars(token.data(), token.data() + token.size(), value);
  if (ec != std::errc() || end != token.data() + token.size())
    fail(file, field, "'" + std::string(token) + "' is not a number");
  return value;
}

std::vector<double> parseNumbers(const std::string& file, const std::string& field, std::string_view text,
                                 size_t count) {
  const std::vector<std::string_view> words = splitWords(text);
  if (words.size() != count)
    fail(file, field,
         "expected " + std::to_string(count) + " values, got " + std::to_string(words.size()) + " ('" +
             std::string(text) + "')");
  std::vector<double> values;
  for (std::string_view w : words) values.push_back(parseDouble(file, field, w));
  return values;
}

Vector3d parseVector3(const std::string& file, const std::string& field, std::string_view text) {
  const std::vector<double> v = parseNumbers(file, field, text, 3);
  return {v[0], v[1], v[2]};
}

long long parseInteger(const std::string& file, const std::string& field, std::string_view token) {
  if (!token.empty() && token.front() == '+') token.remove_prefix(1);
  long long value = 0;
  const auto [end, ec] = std::from_chars(token.data(), token.data() + token.size(), value);
  if (ec != std::errc() || end != token.data() + token.size())
    fail(file, field, "'" + std::string(token) + "' is not an integer");
  return value;
}

Vector3i parseDims(const std::string& file, const std::string& field, std::string_view text) {
  const std::vector<std::string_view> words = splitWords(text);
  if (words.size() != 3)
    fail(file, field, "expected 3 sizes, got " + std::to_string(words.size()) + " ('" + std::string(text) + "')");
  Vector3i dims;
  for (int a = 0; a < 3; ++a) {
    const long long n = parseInteger(file, field, words[a]);
    // Clamped into int range here; checkDims gives the real message.
    dims[a] = static_cast<int>(std::clamp<long long>(n, INT_MIN, INT_MAX));
  }
  return dims;
}

// ---------------------------------------------------------------------------------
// Geometry checks shared by every format, run before any voxel is allocated.

// A Volume with validated geometry and room for its voxels.
Volume makeVolume(const std::string& file, const GeometryFields& fields, const Vector3i& dims, const Vector3d& spacing,
                  const Vector3d& origin, const Matrix3d& direction, const InputLimits& limits) {
  checkDims(file, fields.dims, dims);
  const double bytes = static_cast<double>(dims[0]) * dims[1] * dims[2] * sizeof(float);
  if (bytes > static_cast<double>(limits.volumeBytes())) {
    std::ostringstream os;
    os << dims[0] << " x " << dims[1] << " x " << dims[2] << " voxels take " << std::lround(bytes / (1024.0 * 1024.0))
       << " MiB, more than limits.max_volume_mib = " << limits.max_volume_mib;
    fail(file, fields.dims, os.str());
  }
  for (int a = 0; a < 3; ++a) {
    if (!std::isfinite(spacing[a]) || spacing[a] <= 0.0) {
      std::ostringstream os;
      os << "must be finite and > 0 (axis " << a << ": " << spacing[a] << ")";
      fail(file, fields.spacing, os.str());
    }
  }
  if (!origin.allFinite()) fail(file, fields.origin, "must be finite");
  Volume v;
  v.dims = dims;
  v.spacing = spacing;
  v.origin = origin;
  v.direction = checkedDirection(file, fields.direction, direction);
  v.data.resize(static_cast<size_t>(dims[0]) * static_cast<size_t>(dims[1]) * static_cast<size_t>(dims[2]));
  return v;
}

// An axis-scaled direction matrix (NRRD space directions, NIfTI sform) split into spacing
// (column lengths) and a direction (checkedDirection normalizes the columns later).
Vector3d columnNorms(const Matrix3d& m) { return {m.col(0).norm(), m.col(1).norm(), m.col(2).norm()}; }

// ---------------------------------------------------------------------------------
// Voxel payloads: a byte source (raw file, zlib stream, gzFile) decoded into floats.


size_t scalarSize(Scalar s) {
  return visitScalar(s, [](auto t) { return sizeof(typename decltype(t)::type); });
}

std::unique_ptr<ByteSource> streamSource(std::istream& in) { return std::make_unique<StreamSource>(in); }

std::unique_ptr<ByteSource> inflateSource(std::istream& in, const std::string& file, const std::string& field,
                                          std::optional<size_t> compressed_size) {
  return std::make_unique<InflateSource>(in, file, field, compressed_size);
}

// Reads out.size() samples, chunk by chunk so no second full-size buffer is needed.
void readSamples(ByteSource& src, const std::string& file, Scalar type, bool big_endian, std::vector<float>& out) {
  const size_t size = scalarSize(type);
  const bool swap = big_endian != (std::endian::native == std::endian::big);
  constexpr size_t kChunkSamples = 1 << 20;
  std::vector<unsigned char> chunk(std::min(kChunkSamples, out.size()) * size);
  for (size_t done = 0; done < out.size();) {
    const size_t samples = std::min(kChunkSamples, out.size() - done);
    const size_t got = src.read(chunk.data(), samples * size);
    if (got < samples * size) {
      const size_t have = done * size + got;
      fail(
          file, "data",
          "truncated: expected " + std::to_string(out.size() * size) + " bytes of voxels, got " + std::to_string(have));
    }
    convertSamples(type, chunk.data(), samples, swap, out.data() + done);
    done += samples;
  }
}


// ---------------------------------------------------------------------------------
// Text headers: "key = value" (MetaImage) and "field: value" (NRRD), line by line.

const std::string* findField(const HeaderFields& fields, std::initializer_list<const char*> names) {
  for (const char* n : names) {
    if (auto it = fields.find(n); it != fields.end()) return &it->second;
  }
  return nullptr;
}

const std::string& requireField(const HeaderFields& fields, const std::string& file, const char* name) {
  const std::string* v = findField(fields, {name});
  if (!v) fail(file, name, "missing");
  return *v;
}

std::ifstream openBinary(const std::string& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) fail(file, "file", "cannot open");
  return in;
}

// One '\n'-terminated line without its "\r\n"; nullopt at end of file.
std::optional<std::string> readHeaderLine(std::istream& in, const std::string& file) {
  std::string line;
  int c = 0;
  while ((c = in.get()) != std::char_traits<char>::eof() && c != '\n') {
    line.push_back(static_cast<char>(c));
    if (line.size() > kMaxHeaderLine) fail(file, "header", "line longer than 64 KiB: not a text header");
  }
  if (c == std::char_traits<char>::eof() && line.empty()) return std::nullopt;
  if (!line.empty() && line.back() == '\r') line.pop_back();
  return line;
}

// A detached data file, relative to the header's folder.
std::string besideHeader(const std::string& header, std::string_view name) {
  const fs::path p(std::string{name});
  return p.is_absolute() ? p.string() : (fs::path(header).parent_path() / p).string();
}


}  // namespace carmd::volume_detail
