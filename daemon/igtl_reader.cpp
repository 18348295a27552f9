#include "daemon/igtl_reader.hpp"

#include "daemon/igtl_messages.hpp"

#include <igtlMessageHeader.h>
#include <igtlPointMessage.h>
#include <igtlTransformMessage.h>
#include <igtl_point.h>
#include <igtl_transform.h>
#include <igtl_util.h>

#include <cstring>

namespace carmd::igtl {
namespace {

std::uint64_t be(std::string_view b, std::size_t at, int n) {
  std::uint64_t v = 0;
  for (int i = 0; i < n; ++i) v = (v << 8) | static_cast<std::uint8_t>(b[at + i]);
  return v;
}

void putBe(std::string& out, std::uint64_t v, int n) {
  for (int i = n - 1; i >= 0; --i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

std::string fixed(std::string_view b, std::size_t at, std::size_t n) {
  std::string s(b.substr(at, n));
  s.resize(std::strlen(s.c_str()));  // NUL-padded
  return s;
}

void putFixed(std::string& out, const std::string& s, std::size_t n) {
  std::string f = s.substr(0, n);
  f.resize(n, '\0');
  out += f;
}

// Version 2: extended header (its own size first, then the metadata's index and
// values sizes, the message id), content, metadata index, metadata values.
bool cutContent(Message& m) {
  if (m.header.version < 2) {
    m.content = m.body;
    return true;
  }
  const std::string_view b = m.body;
  if (b.size() < 12) return false;
  const std::uint64_t ext = be(b, 0, 2), meta_index = be(b, 2, 2), meta = be(b, 4, 4);
  if (ext < 12 || ext + meta_index + meta > b.size()) return false;
  m.content = std::string(b.substr(ext, b.size() - ext - meta_index - meta));
  return true;
}

// A message of type T from a body in version 1 form, unpacked with its CRC checked.
template <class T>
typename T::Pointer unpack(const Message& m) {
  if (m.malformed) return nullptr;
  Header h = m.header;
  h.version = 1;
  h.body_size = m.content.size();
  h.crc = crc64(m.content);
  const std::string head = headerBytes(h);
  ::igtl::MessageHeader::Pointer header = ::igtl::MessageHeader::New();
  header->InitPack();
  std::memcpy(header->GetPackPointer(), head.data(), kHeaderSize);
  header->Unpack();
  typename T::Pointer msg = T::New();
  msg->SetMessageHeader(header);
  msg->AllocatePack();
  if (static_cast<std::size_t>(msg->GetPackBodySize()) != m.content.size()) return nullptr;
  std::memcpy(msg->GetPackBodyPointer(), m.content.data(), m.content.size());
  if (!(msg->Unpack(1) & ::igtl::MessageHeader::UNPACK_BODY)) return nullptr;
  return msg;
}

}  // namespace

std::uint64_t crc64(std::string_view bytes) {
  return ::crc64(reinterpret_cast<unsigned char*>(const_cast<char*>(bytes.data())), bytes.size(), 0ULL);
}

Header parseHeader(std::string_view b) {
  Header h;
  h.version = static_cast<std::uint16_t>(be(b, 0, 2));
  h.type = fixed(b, 2, 12);
  h.device = fixed(b, 14, 20);
  h.timestamp = be(b, 34, 8);
  h.body_size = be(b, 42, 8);
  h.crc = be(b, 50, 8);
  return h;
}

std::string headerBytes(const Header& h) {
  std::string out;
  out.reserve(kHeaderSize);
  putBe(out, h.version, 2);
  putFixed(out, h.type, 12);
  putFixed(out, h.device, 20);
  putBe(out, h.timestamp, 8);
  putBe(out, h.body_size, 8);
  putBe(out, h.crc, 8);
  return out;
}

std::optional<Message> Reader::next() {
  const std::string_view b = std::string_view(buffer_).substr(start_);
  if (b.size() < kHeaderSize) return std::nullopt;
  Message m;
  m.header = parseHeader(b.substr(0, kHeaderSize));
  if (m.header.body_size > max_body_)
    throw FramingError("a " + m.header.type + " message of " + std::to_string(m.header.body_size) +
                       " bytes (the limit is " + std::to_string(max_body_) + ")");
  if (b.size() < kHeaderSize + m.header.body_size) return std::nullopt;
  m.body = std::string(b.substr(kHeaderSize, m.header.body_size));
  start_ += kHeaderSize + m.header.body_size;
  if (start_ > buffer_.size() / 2) {  // keep the buffer from growing: drop what was read
    buffer_.erase(0, start_);
    start_ = 0;
  }
  m.crc_ok = crc64(m.body) == m.header.crc;
  m.malformed = !cutContent(m);
  return m;
}

// The library's UnpackBody reads a fixed size whatever the body holds: a body of
// another size is refused here, before it is handed over.
std::optional<Eigen::Matrix4d> unpackTransform(const Message& m) {
  if (m.header.type != "TRANSFORM" || !m.crc_ok || m.content.size() != IGTL_TRANSFORM_SIZE) return std::nullopt;
  auto msg = unpack<::igtl::TransformMessage>(m);
  if (!msg) return std::nullopt;
  ::igtl::Matrix4x4 f;
  msg->GetMatrix(f);
  Eigen::Matrix4d ras;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) ras(r, c) = f[r][c];
  return rasFromLps(ras);  // the same map RAS -> LPS
}

std::optional<Eigen::Vector3d> unpackPoint(const Message& m) {
  if (m.header.type != "POINT" || !m.crc_ok || m.content.empty() || m.content.size() % IGTL_POINT_ELEMENT_SIZE != 0)
    return std::nullopt;
  auto msg = unpack<::igtl::PointMessage>(m);
  if (!msg || msg->GetNumberOfPointElement() < 1) return std::nullopt;
  ::igtl::PointElement::Pointer e;
  msg->GetPointElement(0, e);
  igtlFloat32 p[3];
  e->GetPosition(p);
  return rasFromLps(Eigen::Vector3d(p[0], p[1], p[2]));
}

}  // namespace carmd::igtl
