// OpenIGTLink framing and the messages carmd reads (daemon/igtl_reader.hpp): the
// input is the byte stream a client sends. Unless the first byte is odd, every
// message's CRC-64 is set to its body's before the stream is fed (the fuzzer cannot
// forge a CRC, and unpackTransform/unpackPoint look only at CRC-valid messages).
// The stream is fed in chunks of varying sizes; every framed message is unpacked as
// TRANSFORM and POINT.
#include <string>

#include "daemon/igtl_reader.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

namespace {
constexpr std::size_t kMaxBody = 1 << 20;

std::string fixCrcs(std::string s) {
  std::size_t at = 0;
  while (s.size() - at >= igtl::kHeaderSize) {
    igtl::Header h = igtl::parseHeader(std::string_view(s).substr(at, igtl::kHeaderSize));
    if (h.body_size > s.size() - at - igtl::kHeaderSize) break;
    h.crc = igtl::crc64(std::string_view(s).substr(at + igtl::kHeaderSize, h.body_size));
    const std::string head = igtl::headerBytes(h);
    // headerBytes pads/cuts type and device: keep the input's own bytes there.
    s.replace(at + 50, 8, head, 50, 8);
    at += igtl::kHeaderSize + h.body_size;
  }
  return s;
}
}  // namespace

CARMD_FUZZ_TARGET(igtl) {
  carmd::fuzz::quiet();
  if (size == 0) return 0;
  const bool keep_crc = (data[0] & 1) != 0;
  std::string stream(reinterpret_cast<const char*>(data + 1), size - 1);
  if (!keep_crc) stream = fixCrcs(std::move(stream));

  igtl::Reader reader(kMaxBody);
  std::uint32_t state = static_cast<std::uint32_t>(size) * 2654435761u + 7;
  try {
    for (std::size_t at = 0; at < stream.size();) {
      state = state * 1664525u + 1013904223u;
      const std::size_t n = std::min<std::size_t>(stream.size() - at, 1 + (state >> 16) % 301);
      reader.feed(stream.data() + at, n);
      at += n;
      while (auto m = reader.next()) {
        (void)igtl::unpackTransform(*m);
        (void)igtl::unpackPoint(*m);
        (void)igtl::headerBytes(m->header);
      }
    }
  } catch (const igtl::FramingError&) {
  }
  return 0;
}
