#pragma once
// Reads OpenIGTLink messages from a byte stream, framing each by its header's
// body size whatever its header version or type, so no message can break the
// stream: 3D Slicer 5 opens with a header-version-2 STATUS carrying metadata,
// which the 1.11 library cannot parse (its example servers lose framing there).
// Version 2 bodies are cut to their content (the extended header and metadata
// dropped) and then unpacked by the reference library as version 1 bodies. The
// CRC-64 covers the whole body in both versions and is checked on every message.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "core/error.hpp"

namespace carmd::igtl {

constexpr std::size_t kHeaderSize = 58;

struct Header {
  std::uint16_t version = 0;
  std::string type;    // "TRANSFORM", "GET_IMAGE", "STT_IMAGE"...
  std::string device;  // the message's name
  std::uint64_t timestamp = 0;
  std::uint64_t body_size = 0;
  std::uint64_t crc = 0;
};

struct Message {
  Header header;
  std::string body;     // as received
  bool crc_ok = false;
  std::string content;  // the body less a version-2 extended header and metadata
  bool malformed = false;  // a version-2 body whose sizes do not add up (content empty)
};

// The stream cannot go on: a body larger than the limit (the client is dropped).
class FramingError : public RuntimeFailure {
 public:
  explicit FramingError(const std::string& what) : RuntimeFailure(what, "igtl") {}
};

Header parseHeader(std::string_view bytes58);
// The 58 header bytes for `h` (big endian, as on the wire).
std::string headerBytes(const Header& h);
std::uint64_t crc64(std::string_view bytes);

class Reader {
 public:
  explicit Reader(std::size_t max_body) : max_body_(max_body) {}
  void feed(const char* data, std::size_t n) { buffer_.append(data, n); }
  // The next complete message, if any. Throws FramingError for an oversize body.
  std::optional<Message> next();
  std::size_t buffered() const { return buffer_.size() - start_; }  // received, not yet framed

 private:
  std::size_t max_body_;
  std::string buffer_;
  std::size_t start_ = 0;  // first unread byte of buffer_
};

// Bodies carmd reads, unpacked by the library (nullopt: not that type, or malformed).
// TRANSFORM: the map in LPS (converted from the wire's RAS).
std::optional<Eigen::Matrix4d> unpackTransform(const Message& m);
// POINT: the first point's position, LPS.
std::optional<Eigen::Vector3d> unpackPoint(const Message& m);

}  // namespace carmd::igtl
