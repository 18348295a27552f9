// The angulation protocol's deframer on a serial byte stream (drivers/angulation_protocol.hpp):
// the input is the stream. It is fed once whole and once cut into chunks of varying
// sizes (1..97 bytes, from the input's length): the deframer promises the same messages
// however the stream is split, so a difference aborts.
#include <cstdlib>
#include <span>
#include <variant>
#include <vector>

#include "drivers/angulation_protocol.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd::drivers;

namespace {
std::vector<std::uint32_t> sequences(const std::vector<DeframedMessage>& messages) {
  std::vector<std::uint32_t> out;
  for (const DeframedMessage& m : messages)
    std::visit(
        [&](const auto& v) {
          using T = std::decay_t<decltype(v)>;
          if constexpr (std::is_same_v<T, RejectedSample>)
            out.push_back(v.sample.sequence ^ 0x80000000u);
          else
            out.push_back(v.sequence + static_cast<std::uint32_t>(m.index()));
        },
        m);
  return out;
}
}  // namespace

CARMD_FUZZ_TARGET(angulation_serial) {
  carmd::fuzz::quiet();
  const std::span<const std::uint8_t> bytes(data, size);

  AngulationDeframer whole;
  const std::vector<DeframedMessage> a = whole.feed(bytes);

  AngulationDeframer cut;
  std::vector<DeframedMessage> b;
  std::uint32_t state = static_cast<std::uint32_t>(size) * 2654435761u + 1;
  for (std::size_t at = 0; at < size;) {
    state = state * 1664525u + 1013904223u;
    const std::size_t n = std::min<std::size_t>(size - at, 1 + (state >> 16) % 97);
    cut.feed(bytes.subspan(at, n), b);
    at += n;
  }
  if (sequences(a) != sequences(b) || whole.counters().frames != cut.counters().frames ||
      whole.bufferedBytes() != cut.bufferedBytes())
    std::abort();  // the split changed what came out

  // A reopened device: the held bytes go, a new stream starts.
  cut.resetStream();
  if (cut.bufferedBytes() != 0) std::abort();
  cut.feed(bytes, b);
  return 0;
}
