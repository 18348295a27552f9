#pragma once
// The C-arm angulation wire protocol (docs/angulation-protocol.md): frames, their
// CRC-32, encoding, and a streaming deframer that survives a byte stream cut
// anywhere, garbage on the line and newer protocol versions.
//
// Hand-written on purpose: the protocol is carmd's own (the C-arm interface box
// speaks it), so no library knows it, and an 84-byte little-endian frame needs
// nothing more than this file.
#include <cstddef>
#include <cstdint>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <variant>
#include <vector>

#include "core/geometry.hpp"
#include "drivers/angulation_auth.hpp"

namespace carmd::drivers {

// Byte-level constants of the frame (docs/angulation-protocol.md, "Frame").
namespace angulation_wire {
inline constexpr std::uint8_t kSync0 = 0xA5;
inline constexpr std::uint8_t kSync1 = 0x5A;
inline constexpr std::uint8_t kVersionMajor = 1;
inline constexpr std::uint8_t kVersionMinor = 0;
inline constexpr std::size_t kHeaderBytes = 8;  // sync(2) major minor type reserved length(2)
inline constexpr std::size_t kCrcBytes = 4;
// A longer length field is a corrupt header or a false sync, never a frame: the cap
// keeps the deframer from waiting for kilobytes that will never form a frame.
inline constexpr std::size_t kMaxPayloadBytes = 1024;
inline constexpr std::size_t kSamplePayloadBytes = 72;     // v1.0 angulation sample
inline constexpr std::size_t kHeartbeatPayloadBytes = 16;  // v1.0 heartbeat
inline constexpr std::size_t kSampleFrameBytes = kHeaderBytes + kSamplePayloadBytes + kCrcBytes;  // 84

enum class MessageType : std::uint8_t { Sample = 0x01, Heartbeat = 0x02, Authenticated = 0x03 };

// Sample flags (payload offset 68).
inline constexpr std::uint16_t kFlagMoving = 1u << 0;  // the positioner is moving
inline constexpr std::uint16_t kFlagValid = 1u << 1;   // the C-arm vouches for the values
// Heartbeat status bits (payload offset 12).
inline constexpr std::uint16_t kStatusGeometryAvailable = 1u << 0;
}  // namespace angulation_wire

// CRC-32/ISO-HDLC (the zlib/Ethernet CRC-32): poly 0x04C11DB7 reflected (0xEDB88320),
// init 0xFFFFFFFF, reflected in and out, xorout 0xFFFFFFFF; check("123456789") = 0xCBF43926.
std::uint32_t crc32IsoHdlc(std::span<const std::uint8_t> bytes);

// One angulation message as it travels: the geometry plus what the C-arm says about it.
struct AngulationSample {
  std::uint32_t sequence = 0;      // per sender, +1 for every frame of any type, wraps
  std::uint64_t carm_time_us = 0;  // the C-arm's own clock: when the values were valid
  Angulation angulation;           // moving travels as a flag
  bool valid = true;               // false: the C-arm itself says "do not use"
};

// "I am alive" with no geometry (positioner not referenced, service mode...).
struct CarmHeartbeat {
  std::uint32_t sequence = 0;
  std::uint64_t carm_time_us = 0;
  std::uint16_t status = 0;  // angulation_wire::kStatus* bits
};

// Encoders for protocol version 1.0. Values are written as given: a sender may put
// out-of-range values on the wire (the receiver rejects them), never NaN-checked here.
std::vector<std::uint8_t> encodeSampleFrame(const AngulationSample& sample);
std::vector<std::uint8_t> encodeHeartbeatFrame(const CarmHeartbeat& heartbeat);
// The v1.0 sample payload alone (72 bytes), to build frames of other versions in tests.
std::vector<std::uint8_t> encodeSamplePayload(const AngulationSample& sample);
// Any frame: header, payload, CRC. Throws std::length_error above kMaxPayloadBytes.
std::vector<std::uint8_t> encodeFrame(std::uint8_t message_type, std::span<const std::uint8_t> payload,
                                      std::uint8_t version_major = angulation_wire::kVersionMajor,
                                      std::uint8_t version_minor = angulation_wire::kVersionMinor);

// What the receiver accepts as geometry (docs/angulation-protocol.md, "Valid ranges").
// Within makeCarmView's limits, and tighter where a wrong unit (cm for mm) would
// otherwise still pass.
struct AngulationLimits {
  double max_abs_primary_deg = 180.0;
  double max_abs_secondary_deg = 90.0;
  double min_sid_mm = 500.0;
  double max_sid_mm = 2000.0;
  double min_sod_mm = 200.0;  // and sod_mm < sid_mm
  double max_abs_table_mm = 2000.0;
};

// Empty when `a` is usable under `limits`, else "field = value: why" for the first
// offending field.
std::optional<std::string> angulationRangeProblem(const Angulation& a, const AngulationLimits& limits);

// A CRC-valid sample that must not become geometry.
struct RejectedSample {
  AngulationSample sample;
  std::string reason;            // "secondary_deg = 95: outside [-90, 90]" or "flagged not valid by the C-arm"
  bool flagged_invalid = false;  // true: the C-arm's valid flag was clear; false: out of range
};

using DeframedMessage = std::variant<AngulationSample, RejectedSample, CarmHeartbeat>;

struct DeframerCounters {
  std::uint64_t frames = 0;            // CRC-valid frames of any version and type (with a key: authentic ones)
  std::uint64_t samples = 0;           // usable samples
  std::uint64_t heartbeats = 0;
  std::uint64_t out_of_range = 0;      // samples outside AngulationLimits
  std::uint64_t flagged_invalid = 0;   // samples the C-arm flagged not valid
  std::uint64_t garbage_bytes = 0;     // bytes that were not part of a CRC-valid frame
  std::uint64_t crc_failures = 0;      // candidate frames whose CRC did not match
  std::uint64_t bad_headers = 0;       // sync followed by a length above kMaxPayloadBytes
  std::uint64_t unknown_versions = 0;  // CRC-valid frames of another major version, skipped
  std::uint64_t unknown_types = 0;     // CRC-valid v1 frames of a type we do not know, skipped
  std::uint64_t malformed = 0;         // CRC-valid v1 frames too short for their type
  std::uint64_t missed_frames = 0;     // sequence numbers skipped between frames (lost on the way)
  // With a key (AngulationAuthPolicy): CRC-valid frames dropped before they count
  // as frames at all.
  std::uint64_t unauthenticated = 0;   // not an authenticated envelope
  std::uint64_t auth_failures = 0;     // bad tag, another key, no key here, malformed envelope
  std::uint64_t replayed = 0;          // sequence seen before or behind the window
  std::uint64_t auth_stale = 0;        // sequence (the sender's clock) too far from ours
};

// Whether, and how, frames must be authenticated (docs/angulation-protocol.md,
// "Authenticated frames").
struct AngulationAuthPolicy {
  std::optional<AngulationKey> key;  // set: only authenticated frames are used
  // The auth sequence is the sender's wall clock (µs); farther from ours than this,
  // a frame is refused (a replay recorded earlier). 0: no freshness check.
  std::uint64_t max_skew_us = 2'000'000;
  std::function<std::uint64_t()> wall_clock_us;  // empty: the system clock (tests set it)
};

// Fed arbitrary chunks of a byte stream (split anywhere); returns whole messages.
// Single-threaded: the reader thread owns it.
class AngulationDeframer {
 public:
  explicit AngulationDeframer(AngulationLimits limits = {}, AngulationAuthPolicy auth = {});

  // Appends `bytes` and appends every message they complete to `out`, in order.
  void feed(std::span<const std::uint8_t> bytes, std::vector<DeframedMessage>& out);
  std::vector<DeframedMessage> feed(std::span<const std::uint8_t> bytes);

  // The end of a datagram: a frame cannot continue in the next one, so bytes held
  // for an unfinished frame are garbage (and are rescanned for a frame first).
  void endOfDatagram(std::vector<DeframedMessage>& out);
  // A new connection (device reopened): drop held bytes and forget the sequence
  // (the anti-replay window stays: a reconnect must not reopen old frames).
  void resetStream();

  const DeframerCounters& counters() const { return counters_; }
  // Bytes held back waiting for the rest of a frame (or the second sync byte).
  std::size_t bufferedBytes() const { return buffer_.size() - start_; }

 private:
  void parse(std::vector<DeframedMessage>& out, bool flush);
  void decodeFrame(std::span<const std::uint8_t> frame, std::vector<DeframedMessage>& out);
  void noteSequence(std::uint32_t sequence);
  // The inner frame of a good, fresh, new authenticated envelope; empty (counted) otherwise.
  std::optional<std::span<const std::uint8_t>> authenticate(std::span<const std::uint8_t> frame);

  AngulationLimits limits_;
  AngulationAuthPolicy auth_;
  ReplayWindow replay_window_;
  std::vector<std::uint8_t> buffer_;
  std::size_t start_ = 0;  // first byte not yet consumed
  DeframerCounters counters_;
  std::optional<std::uint32_t> last_sequence_;
};

}  // namespace carmd::drivers
