#include "drivers/angulation_protocol.hpp"

#include <openssl/crypto.h>

#include <bit>
#include <chrono>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include <zlib.h>

namespace carmd::drivers {
namespace {

using namespace angulation_wire;

// Little-endian field access, independent of the host's byte order.
class Writer {
 public:
  explicit Writer(std::vector<std::uint8_t>& out) : out_(out) {}
  void u8(std::uint8_t v) { out_.push_back(v); }
  void u16(std::uint16_t v) { le(v, 2); }
  void u32(std::uint32_t v) { le(v, 4); }
  void u64(std::uint64_t v) { le(v, 8); }
  void f64(double v) { le(std::bit_cast<std::uint64_t>(v), 8); }

 private:
  void le(std::uint64_t v, int n) {
    for (int i = 0; i < n; ++i) out_.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
  }
  std::vector<std::uint8_t>& out_;
};

std::uint64_t readLe(std::span<const std::uint8_t> bytes, std::size_t offset, int n) {
  std::uint64_t v = 0;
  for (int i = 0; i < n; ++i) v |= static_cast<std::uint64_t>(bytes[offset + i]) << (8 * i);
  return v;
}
std::uint16_t u16At(std::span<const std::uint8_t> b, std::size_t o) { return static_cast<std::uint16_t>(readLe(b, o, 2)); }
std::uint32_t u32At(std::span<const std::uint8_t> b, std::size_t o) { return static_cast<std::uint32_t>(readLe(b, o, 4)); }
std::uint64_t u64At(std::span<const std::uint8_t> b, std::size_t o) { return readLe(b, o, 8); }
double f64At(std::span<const std::uint8_t> b, std::size_t o) { return std::bit_cast<double>(readLe(b, o, 8)); }

std::string problem(const std::string& field, double value, const std::string& why) {
  std::ostringstream os;
  os << field << " = " << value << ": " << why;
  return os.str();
}

std::string range(double lo, double hi) {
  std::ostringstream os;
  os << "outside [" << lo << ", " << hi << "]";
  return os.str();
}

}  // namespace

// zlib's crc32 is CRC-32/ISO-HDLC (reflected 0x04C11DB7, init and xorout 0xFFFFFFFF).
std::uint32_t crc32IsoHdlc(std::span<const std::uint8_t> bytes) {
  return static_cast<std::uint32_t>(crc32_z(0L, bytes.data(), bytes.size()));
}

std::vector<std::uint8_t> encodeFrame(std::uint8_t message_type, std::span<const std::uint8_t> payload,
                                      std::uint8_t version_major, std::uint8_t version_minor) {
  if (payload.size() > kMaxPayloadBytes)
    throw std::length_error("angulation frame payload of " + std::to_string(payload.size()) +
                            " bytes exceeds the protocol's " + std::to_string(kMaxPayloadBytes));
  std::vector<std::uint8_t> frame;
  frame.reserve(kHeaderBytes + payload.size() + kCrcBytes);
  Writer w(frame);
  w.u8(kSync0);
  w.u8(kSync1);
  w.u8(version_major);
  w.u8(version_minor);
  w.u8(message_type);
  w.u8(0);  // reserved
  w.u16(static_cast<std::uint16_t>(payload.size()));
  frame.insert(frame.end(), payload.begin(), payload.end());
  w.u32(crc32IsoHdlc(frame));
  return frame;
}

std::vector<std::uint8_t> encodeSamplePayload(const AngulationSample& sample) {
  std::vector<std::uint8_t> payload;
  payload.reserve(kSamplePayloadBytes);
  Writer w(payload);
  const Angulation& a = sample.angulation;
  w.u32(sample.sequence);
  w.u64(sample.carm_time_us);
  w.f64(a.primary_deg);
  w.f64(a.secondary_deg);
  w.f64(a.sid_mm);
  w.f64(a.sod_mm);
  w.f64(a.table_mm.x());
  w.f64(a.table_mm.y());
  w.f64(a.table_mm.z());
  w.u16(static_cast<std::uint16_t>((a.moving ? kFlagMoving : 0u) | (sample.valid ? kFlagValid : 0u)));
  w.u16(0);  // reserved
  return payload;
}

std::vector<std::uint8_t> encodeSampleFrame(const AngulationSample& sample) {
  return encodeFrame(static_cast<std::uint8_t>(MessageType::Sample), encodeSamplePayload(sample));
}

std::vector<std::uint8_t> encodeHeartbeatFrame(const CarmHeartbeat& heartbeat) {
  std::vector<std::uint8_t> payload;
  payload.reserve(kHeartbeatPayloadBytes);
  Writer w(payload);
  w.u32(heartbeat.sequence);
  w.u64(heartbeat.carm_time_us);
  w.u16(heartbeat.status);
  w.u16(0);  // reserved
  return encodeFrame(static_cast<std::uint8_t>(MessageType::Heartbeat), payload);
}

std::optional<std::string> angulationRangeProblem(const Angulation& a, const AngulationLimits& limits) {
  // !(x <= hi) style comparisons so that NaN fails every check.
  if (!(std::abs(a.primary_deg) <= limits.max_abs_primary_deg))
    return problem("primary_deg", a.primary_deg, range(-limits.max_abs_primary_deg, limits.max_abs_primary_deg));
  if (!(std::abs(a.secondary_deg) <= limits.max_abs_secondary_deg))
    return problem("secondary_deg", a.secondary_deg,
                   range(-limits.max_abs_secondary_deg, limits.max_abs_secondary_deg));
  if (!(a.sid_mm >= limits.min_sid_mm && a.sid_mm <= limits.max_sid_mm))
    return problem("sid_mm", a.sid_mm, range(limits.min_sid_mm, limits.max_sid_mm));
  if (!(a.sod_mm >= limits.min_sod_mm))
    return problem("sod_mm", a.sod_mm, "below " + std::to_string(limits.min_sod_mm));
  if (!(a.sod_mm < a.sid_mm))
    return problem("sod_mm", a.sod_mm, "not less than sid_mm (the detector lies beyond the isocentre)");
  for (int i = 0; i < 3; ++i)
    if (!(std::abs(a.table_mm[i]) <= limits.max_abs_table_mm))
      return problem("table_mm[" + std::to_string(i) + "]", a.table_mm[i],
                     range(-limits.max_abs_table_mm, limits.max_abs_table_mm));
  return std::nullopt;
}

AngulationDeframer::AngulationDeframer(AngulationLimits limits, AngulationAuthPolicy auth)
    : limits_(limits), auth_(std::move(auth)) {}

std::vector<DeframedMessage> AngulationDeframer::feed(std::span<const std::uint8_t> bytes) {
  std::vector<DeframedMessage> out;
  feed(bytes, out);
  return out;
}

void AngulationDeframer::feed(std::span<const std::uint8_t> bytes, std::vector<DeframedMessage>& out) {
  buffer_.insert(buffer_.end(), bytes.begin(), bytes.end());
  parse(out, false);
}

void AngulationDeframer::endOfDatagram(std::vector<DeframedMessage>& out) { parse(out, true); }

void AngulationDeframer::resetStream() {
  counters_.garbage_bytes += bufferedBytes();
  buffer_.clear();
  start_ = 0;
  last_sequence_.reset();
}

// Resynchronisation: a candidate that fails (bad length, bad CRC) gives up only its
// first byte, and the scan for the sync pair resumes right after it, so a real frame
// that began inside a false candidate is still found.
void AngulationDeframer::parse(std::vector<DeframedMessage>& out, bool flush) {
  auto skipAsGarbage = [&](std::size_t n) {
    counters_.garbage_bytes += n;
    start_ += n;
  };
  while (start_ < buffer_.size()) {
    const std::span<const std::uint8_t> held(buffer_.data() + start_, buffer_.size() - start_);
    // Hunt for the sync pair.
    std::size_t skip = 0;
    while (skip < held.size() && !(held[skip] == kSync0 && (skip + 1 == held.size() || held[skip + 1] == kSync1)))
      ++skip;
    if (skip > 0) {
      skipAsGarbage(skip);
      continue;
    }
    if (held.size() < kHeaderBytes) {
      if (flush) skipAsGarbage(1);
      else break;
      continue;
    }
    const std::size_t payload_bytes = u16At(held, 6);
    if (payload_bytes > kMaxPayloadBytes) {
      ++counters_.bad_headers;
      skipAsGarbage(1);
      continue;
    }
    const std::size_t frame_bytes = kHeaderBytes + payload_bytes + kCrcBytes;
    if (held.size() < frame_bytes) {
      if (flush) skipAsGarbage(1);
      else break;
      continue;
    }
    const std::span<const std::uint8_t> frame = held.first(frame_bytes);
    if (crc32IsoHdlc(frame.first(frame_bytes - kCrcBytes)) != u32At(frame, frame_bytes - kCrcBytes)) {
      ++counters_.crc_failures;
      skipAsGarbage(1);
      continue;
    }
    decodeFrame(frame, out);
    start_ += frame_bytes;
  }
  // Compact once the consumed prefix dominates, so the buffer stays small and the
  // copy is amortised.
  if (start_ == buffer_.size()) {
    buffer_.clear();
    start_ = 0;
  } else if (start_ > 4096 && start_ * 2 > buffer_.size()) {
    buffer_.erase(buffer_.begin(), buffer_.begin() + static_cast<std::ptrdiff_t>(start_));
    start_ = 0;
  }
}

void AngulationDeframer::noteSequence(std::uint32_t sequence) {
  if (last_sequence_) {
    // Modulo 2^32; a step "backwards" (more than half the range) is a sender restart.
    const std::uint32_t step = sequence - *last_sequence_;
    if (step != 0 && step < 0x80000000u) counters_.missed_frames += step - 1;
  }
  last_sequence_ = sequence;
}

// Order matters: the tag first (nobody without the key moves the window or learns
// anything from it), then freshness and the window, then the inner frame's own shape.
std::optional<std::span<const std::uint8_t>> AngulationDeframer::authenticate(std::span<const std::uint8_t> frame) {
  const std::span<const std::uint8_t> payload = frame.subspan(kHeaderBytes, frame.size() - kHeaderBytes - kCrcBytes);
  constexpr std::size_t kInnerMin = kHeaderBytes + kCrcBytes;
  if (!auth_.key || payload.size() < kAuthPrefixBytes + kInnerMin + kAuthTagBytes || u32At(payload, 0) != auth_.key->id) {
    ++counters_.auth_failures;
    return std::nullopt;
  }
  const std::size_t signed_bytes = frame.size() - kCrcBytes - kAuthTagBytes;
  const std::array<std::uint8_t, 32> tag = hmacSha256(auth_.key->bytes, frame.first(signed_bytes));
  if (CRYPTO_memcmp(tag.data(), frame.data() + signed_bytes, tag.size()) != 0) {
    ++counters_.auth_failures;
    return std::nullopt;
  }
  const std::uint64_t sequence = u64At(payload, 4);
  if (auth_.max_skew_us > 0) {
    const std::uint64_t now =
        auth_.wall_clock_us ? auth_.wall_clock_us()
                            : static_cast<std::uint64_t>(std::chrono::duration_cast<std::chrono::microseconds>(
                                                             std::chrono::system_clock::now().time_since_epoch())
                                                             .count());
    if ((sequence > now ? sequence - now : now - sequence) > auth_.max_skew_us) {
      ++counters_.auth_stale;
      return std::nullopt;
    }
  }
  if (replay_window_.check(sequence) != ReplayWindow::Verdict::New) {
    ++counters_.replayed;
    return std::nullopt;
  }
  replay_window_.accept(sequence);
  // Authentic: a frame from now on, even if its inside turns out malformed.
  ++counters_.frames;
  const std::span<const std::uint8_t> inner = payload.subspan(kAuthPrefixBytes, payload.size() - kAuthPrefixBytes - kAuthTagBytes);
  const bool whole = inner[0] == kSync0 && inner[1] == kSync1 && kHeaderBytes + u16At(inner, 6) + kCrcBytes == inner.size() &&
                     crc32IsoHdlc(inner.first(inner.size() - kCrcBytes)) == u32At(inner, inner.size() - kCrcBytes);
  if (!whole || (inner[2] == kVersionMajor && inner[4] == kTypeAuthenticated)) {
    ++counters_.malformed;
    return std::nullopt;
  }
  return inner;
}

void AngulationDeframer::decodeFrame(std::span<const std::uint8_t> frame, std::vector<DeframedMessage>& out) {
  const bool envelope = frame[2] == kVersionMajor && frame[4] == kTypeAuthenticated;
  if (auth_.key || envelope) {
    if (!envelope) {
      ++counters_.unauthenticated;
      return;
    }
    const auto inner = authenticate(frame);
    if (!inner) return;
    frame = *inner;
  } else {
    ++counters_.frames;
  }
  if (frame[2] != kVersionMajor) {
    ++counters_.unknown_versions;
    return;
  }
  const std::uint8_t type = frame[4];
  // A newer minor version may append fields: read ours, ignore the rest.
  const std::span<const std::uint8_t> payload = frame.subspan(kHeaderBytes, frame.size() - kHeaderBytes - kCrcBytes);
  // Every message payload starts with its sequence number and the C-arm's time.
  const auto truncated = [&](std::size_t payload_bytes) {
    if (payload.size() >= payload_bytes) return false;
    ++counters_.malformed;
    return true;
  };
  const auto stamped = [&](auto message) {
    message.sequence = u32At(payload, 0);
    message.carm_time_us = u64At(payload, 4);
    noteSequence(message.sequence);
    return message;
  };
  if (type == static_cast<std::uint8_t>(MessageType::Sample)) {
    if (truncated(kSamplePayloadBytes)) return;
    AngulationSample s = stamped(AngulationSample{});
    Angulation& a = s.angulation;
    a.primary_deg = f64At(payload, 12);
    a.secondary_deg = f64At(payload, 20);
    a.sid_mm = f64At(payload, 28);
    a.sod_mm = f64At(payload, 36);
    a.table_mm = Eigen::Vector3d(f64At(payload, 44), f64At(payload, 52), f64At(payload, 60));
    const std::uint16_t flags = u16At(payload, 68);
    a.moving = (flags & kFlagMoving) != 0;
    s.valid = (flags & kFlagValid) != 0;
    if (!s.valid) {
      ++counters_.flagged_invalid;
      out.emplace_back(RejectedSample{s, "flagged not valid by the C-arm", true});
    } else if (auto why = angulationRangeProblem(a, limits_)) {
      ++counters_.out_of_range;
      out.emplace_back(RejectedSample{s, std::move(*why), false});
    } else {
      ++counters_.samples;
      out.emplace_back(s);
    }
  } else if (type == static_cast<std::uint8_t>(MessageType::Heartbeat)) {
    if (truncated(kHeartbeatPayloadBytes)) return;
    CarmHeartbeat h = stamped(CarmHeartbeat{});
    h.status = u16At(payload, 12);
    ++counters_.heartbeats;
    out.emplace_back(h);
  } else {
    ++counters_.unknown_types;
  }
}

}  // namespace carmd::drivers
