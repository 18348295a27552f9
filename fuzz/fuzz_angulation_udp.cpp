// The angulation protocol's deframer on UDP datagrams (drivers/angulation_protocol.hpp):
// the input is a sequence of datagrams, each one length byte (0..255) and that many
// bytes (the last one takes what is left); endOfDatagram after each. No frame may
// span datagrams, so nothing stays buffered after one.
#include <cstdlib>
#include <span>
#include <vector>

#include "drivers/angulation_protocol.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd::drivers;

CARMD_FUZZ_TARGET(angulation_udp) {
  carmd::fuzz::quiet();
  AngulationDeframer deframer;
  std::vector<DeframedMessage> out;
  std::size_t at = 0;
  while (at < size) {
    const std::size_t n = std::min<std::size_t>(data[at], size - at - 1);
    ++at;
    deframer.feed(std::span<const std::uint8_t>(data + at, n), out);
    deframer.endOfDatagram(out);
    if (deframer.bufferedBytes() != 0) std::abort();  // a frame held across datagrams
    at += n;
  }
  return 0;
}
