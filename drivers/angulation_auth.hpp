#pragma once
// Authenticated angulation frames (docs/angulation-protocol.md, "Authenticated
// frames", protocol 1.1): an envelope around a v1 frame carrying a key id, a
// 64-bit sequence and an HMAC-SHA256 tag (OpenSSL's libcrypto computes it), and
// the receiver's anti-replay check: a sliding window over that sequence (as IPsec's,
// RFC 4303 §3.4.3) plus a freshness bound, because the sequence is the sender's
// wall clock in µs.
#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

namespace carmd::drivers {

namespace angulation_wire {
inline constexpr std::uint8_t kAuthVersionMinor = 1;      // the envelope arrived in 1.1
inline constexpr std::uint8_t kTypeAuthenticated = 0x03;  // MessageType::Authenticated
inline constexpr std::size_t kAuthPrefixBytes = 12;       // key_id(4) auth_sequence(8)
inline constexpr std::size_t kAuthTagBytes = 32;          // HMAC-SHA256
inline constexpr std::size_t kMinKeyBytes = 32;
}  // namespace angulation_wire

// A shared secret and its id: the first 4 bytes (little-endian) of SHA-256(key),
// so that a receiver tells "another key" from "tampered".
struct AngulationKey {
  std::vector<std::uint8_t> bytes;
  std::uint32_t id = 0;
};

// From hex digits (whitespace around them ignored), at least kMinKeyBytes bytes.
// Throws std::invalid_argument starting with `what`.
AngulationKey angulationKeyFromHex(const std::string& hex, const std::string& what);
// From a file only carmd's user may read (core/secret_file.hpp) holding the key as
// hex, e.g. made by `umask 077; openssl rand -hex 32 > carm.key`. Throws
// std::runtime_error naming `what` (the config key) and the path.
AngulationKey loadAngulationKey(const std::string& path, const std::string& what);

std::array<std::uint8_t, 32> hmacSha256(std::span<const std::uint8_t> key, std::span<const std::uint8_t> data);

// The envelope (type 0x03, version 1.1) around `inner_frame`, a whole v1 frame.
std::vector<std::uint8_t> encodeAuthenticatedFrame(const AngulationKey& key, std::uint64_t auth_sequence,
                                                   std::span<const std::uint8_t> inner_frame);

// The sender's auth sequence: its wall clock in µs since the UNIX epoch, kept
// strictly increasing (a frame never reuses a number, even if the clock steps back).
class AuthSequenceClock {
 public:
  std::uint64_t next();

 private:
  std::uint64_t last_ = 0;
};

// Anti-replay: accepts each sequence number at most once, and none more than
// kWindow behind the highest accepted.
class ReplayWindow {
 public:
  static constexpr std::uint64_t kWindow = 64;
  enum class Verdict { New, Replayed, TooOld };
  Verdict check(std::uint64_t sequence) const;
  void accept(std::uint64_t sequence);  // only after check() said New and the tag was good

 private:
  bool any_ = false;
  std::uint64_t highest_ = 0;
  std::uint64_t seen_ = 0;  // bit i: highest_ - i was accepted
};

}  // namespace carmd::drivers
