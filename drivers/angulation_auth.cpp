#include "drivers/angulation_auth.hpp"

#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/hmac.h>
#include <openssl/sha.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <stdexcept>

#include "core/secret_file.hpp"
#include "drivers/angulation_protocol.hpp"

namespace carmd::drivers {

using namespace angulation_wire;

AngulationKey angulationKeyFromHex(const std::string& hex, const std::string& what) {
  std::string digits;
  for (char c : hex)
    if (!std::isspace(static_cast<unsigned char>(c))) digits += c;
  const auto nibble = [&](char c) -> int {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    throw std::invalid_argument(what + ": the key is not hex digits");
  };
  if (digits.size() % 2 != 0) throw std::invalid_argument(what + ": an odd number of hex digits");
  AngulationKey key;
  for (std::size_t i = 0; i < digits.size(); i += 2)
    key.bytes.push_back(static_cast<std::uint8_t>(nibble(digits[i]) * 16 + nibble(digits[i + 1])));
  if (key.bytes.size() < kMinKeyBytes)
    throw std::invalid_argument(what + ": the key has " + std::to_string(key.bytes.size()) + " bytes, at least " +
                                std::to_string(kMinKeyBytes) + " are needed (openssl rand -hex 32)");
  unsigned char digest[SHA256_DIGEST_LENGTH];
  SHA256(key.bytes.data(), key.bytes.size(), digest);
  key.id = static_cast<std::uint32_t>(digest[0]) | static_cast<std::uint32_t>(digest[1]) << 8 |
           static_cast<std::uint32_t>(digest[2]) << 16 | static_cast<std::uint32_t>(digest[3]) << 24;
  OPENSSL_cleanse(digits.data(), digits.size());
  return key;
}

AngulationKey loadAngulationKey(const std::string& path, const std::string& what) {
  std::string text = readPrivateFile(path, what + " " + path);
  try {
    AngulationKey key = angulationKeyFromHex(text, what + " " + path);
    OPENSSL_cleanse(text.data(), text.size());
    return key;
  } catch (const std::invalid_argument& e) {
    OPENSSL_cleanse(text.data(), text.size());
    throw std::runtime_error(e.what());
  }
}

std::array<std::uint8_t, 32> hmacSha256(std::span<const std::uint8_t> key, std::span<const std::uint8_t> data) {
  std::array<std::uint8_t, 32> tag{};
  unsigned int length = 0;
  if (!HMAC(EVP_sha256(), key.data(), static_cast<int>(key.size()), data.data(), data.size(), tag.data(), &length) ||
      length != tag.size())
    throw std::runtime_error("HMAC-SHA256 failed (OpenSSL)");
  return tag;
}

std::vector<std::uint8_t> encodeAuthenticatedFrame(const AngulationKey& key, std::uint64_t auth_sequence,
                                                   std::span<const std::uint8_t> inner_frame) {
  // The frame with a zero tag, then the tag over everything before it (header,
  // key id, sequence, inner frame) written in, then the CRC over all of it again.
  std::vector<std::uint8_t> payload;
  for (int i = 0; i < 4; ++i) payload.push_back(static_cast<std::uint8_t>(key.id >> (8 * i)));
  for (int i = 0; i < 8; ++i) payload.push_back(static_cast<std::uint8_t>(auth_sequence >> (8 * i)));
  payload.insert(payload.end(), inner_frame.begin(), inner_frame.end());
  payload.resize(payload.size() + kAuthTagBytes, 0);
  std::vector<std::uint8_t> frame = encodeFrame(kTypeAuthenticated, payload, kVersionMajor, kAuthVersionMinor);
  const std::size_t tag_at = frame.size() - kCrcBytes - kAuthTagBytes;
  const std::array<std::uint8_t, 32> tag = hmacSha256(key.bytes, std::span(frame).first(tag_at));
  std::copy(tag.begin(), tag.end(), frame.begin() + static_cast<std::ptrdiff_t>(tag_at));
  const std::uint32_t crc = crc32IsoHdlc(std::span(frame).first(frame.size() - kCrcBytes));
  for (int i = 0; i < 4; ++i) frame[frame.size() - kCrcBytes + i] = static_cast<std::uint8_t>(crc >> (8 * i));
  return frame;
}

std::uint64_t AuthSequenceClock::next() {
  const auto now = std::chrono::duration_cast<std::chrono::microseconds>(
                       std::chrono::system_clock::now().time_since_epoch())
                       .count();
  last_ = std::max<std::uint64_t>(last_ + 1, now > 0 ? static_cast<std::uint64_t>(now) : 0);
  return last_;
}

ReplayWindow::Verdict ReplayWindow::check(std::uint64_t sequence) const {
  if (!any_ || sequence > highest_) return Verdict::New;
  const std::uint64_t behind = highest_ - sequence;
  if (behind >= kWindow) return Verdict::TooOld;
  return (seen_ >> behind) & 1u ? Verdict::Replayed : Verdict::New;
}

void ReplayWindow::accept(std::uint64_t sequence) {
  if (!any_) {
    any_ = true;
    highest_ = sequence;
    seen_ = 1;
    return;
  }
  if (sequence > highest_) {
    const std::uint64_t shift = sequence - highest_;
    seen_ = shift >= kWindow ? 1 : (seen_ << shift) | 1u;
    highest_ = sequence;
  } else {
    seen_ |= std::uint64_t{1} << (highest_ - sequence);
  }
}

}  // namespace carmd::drivers
