// The C-arm angulation protocol (drivers/angulation_protocol) and its links
// (drivers/angulation_link): golden frames from docs/angulation-protocol.md, the
// deframer against arbitrary splits, noise and corruption, the clock mapping, and
// real pseudo-terminal and loopback UDP links. Times appear only as generous safety
// limits; nothing asserts speed.
#include <gtest/gtest.h>
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <pty.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <termios.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <functional>
#include <limits>
#include <mutex>
#include <memory>
#include <random>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "core/geometry.hpp"
#include "core/time.hpp"
#include "drivers/angulation_auth.hpp"
#include "drivers/angulation_link.hpp"
#include "drivers/angulation_sender.hpp"
#include "drivers/angulation_protocol.hpp"

namespace carmd::drivers {
namespace {

using namespace std::chrono_literals;
using Bytes = std::vector<std::uint8_t>;
namespace wire = angulation_wire;

// ---- Shared helpers ----------------------------------------------------------

// docs/angulation-protocol.md, "Worked example": sequence 7, C-arm time 5 s,
// LAO 30 / CAUD 15.5, SID 1100, SOD 750, table (10, -250, 1200.5), valid, not moving.
const Bytes kWorkedExampleFrame = {
    0xa5, 0x5a, 0x01, 0x00, 0x01, 0x00, 0x48, 0x00, 0x07, 0x00, 0x00, 0x00, 0x40, 0x4b, 0x4c, 0x00,  //
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x3e, 0x40, 0x00, 0x00, 0x00, 0x00,  //
    0x00, 0x00, 0x2f, 0xc0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x30, 0x91, 0x40, 0x00, 0x00, 0x00, 0x00,  //
    0x00, 0x70, 0x87, 0x40, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x24, 0x40, 0x00, 0x00, 0x00, 0x00,  //
    0x00, 0x40, 0x6f, 0xc0, 0x00, 0x00, 0x00, 0x00, 0x00, 0xc2, 0x92, 0x40, 0x02, 0x00, 0x00, 0x00,  //
    0xa0, 0x98, 0x04, 0x23};

AngulationSample workedExampleSample() {
  AngulationSample s;
  s.sequence = 7;
  s.carm_time_us = 5'000'000;
  s.angulation.primary_deg = 30.0;
  s.angulation.secondary_deg = -15.5;
  s.angulation.sid_mm = 1100.0;
  s.angulation.sod_mm = 750.0;
  s.angulation.table_mm = Eigen::Vector3d(10.0, -250.0, 1200.5);
  s.angulation.moving = false;
  s.valid = true;
  return s;
}

Angulation plausibleAngulation(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> primary(-180.0, 180.0), secondary(-90.0, 90.0), sid(900.0, 1300.0),
      sod(600.0, 850.0), table(-500.0, 500.0);
  Angulation a;
  a.primary_deg = primary(rng);
  a.secondary_deg = secondary(rng);
  a.sid_mm = sid(rng);
  a.sod_mm = sod(rng);
  a.table_mm = Eigen::Vector3d(table(rng), table(rng), table(rng));
  a.moving = std::bernoulli_distribution(0.3)(rng);
  return a;
}

AngulationSample plausibleSample(std::mt19937_64& rng, std::uint32_t sequence) {
  return {sequence, rng(), plausibleAngulation(rng), true};
}

::testing::AssertionResult sameAngulation(const Angulation& a, const Angulation& b) {
  // Exact: f64 travels bit for bit.
  if (a.primary_deg == b.primary_deg && a.secondary_deg == b.secondary_deg && a.sid_mm == b.sid_mm &&
      a.sod_mm == b.sod_mm && a.table_mm == b.table_mm && a.moving == b.moving)
    return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << "primary " << a.primary_deg << " vs " << b.primary_deg << ", secondary "
                                       << a.secondary_deg << " vs " << b.secondary_deg << ", sid " << a.sid_mm
                                       << " vs " << b.sid_mm << ", sod " << a.sod_mm << " vs " << b.sod_mm
                                       << ", table " << a.table_mm.transpose() << " vs " << b.table_mm.transpose()
                                       << ", moving " << a.moving << " vs " << b.moving;
}

::testing::AssertionResult sameSample(const AngulationSample& a, const AngulationSample& b) {
  if (a.sequence != b.sequence || a.carm_time_us != b.carm_time_us || a.valid != b.valid)
    return ::testing::AssertionFailure() << "sequence " << a.sequence << " vs " << b.sequence << ", carm time "
                                         << a.carm_time_us << " vs " << b.carm_time_us << ", valid " << a.valid
                                         << " vs " << b.valid;
  return sameAngulation(a.angulation, b.angulation);
}

// Compares two decoded message lists message by message.
::testing::AssertionResult sameMessages(const std::vector<DeframedMessage>& a, const std::vector<DeframedMessage>& b) {
  if (a.size() != b.size()) return ::testing::AssertionFailure() << a.size() << " vs " << b.size() << " messages";
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (a[i].index() != b[i].index()) return ::testing::AssertionFailure() << "message " << i << " differs in kind";
    if (auto* s = std::get_if<AngulationSample>(&a[i])) {
      if (auto r = sameSample(*s, std::get<AngulationSample>(b[i])); !r) return r << " (message " << i << ")";
    } else if (auto* h = std::get_if<CarmHeartbeat>(&a[i])) {
      const auto& g = std::get<CarmHeartbeat>(b[i]);
      if (h->sequence != g.sequence || h->carm_time_us != g.carm_time_us || h->status != g.status)
        return ::testing::AssertionFailure() << "heartbeat " << i << " differs";
    } else {
      const auto& r1 = std::get<RejectedSample>(a[i]);
      const auto& r2 = std::get<RejectedSample>(b[i]);
      if (r1.reason != r2.reason || r1.flagged_invalid != r2.flagged_invalid)
        return ::testing::AssertionFailure() << "rejection " << i << " differs";
      if (auto r = sameSample(r1.sample, r2.sample); !r) return r << " (message " << i << ")";
    }
  }
  return ::testing::AssertionSuccess();
}

std::vector<AngulationSample> samplesIn(const std::vector<DeframedMessage>& messages) {
  std::vector<AngulationSample> out;
  for (const auto& m : messages)
    if (auto* s = std::get_if<AngulationSample>(&m)) out.push_back(*s);
  return out;
}

void append(Bytes& to, const Bytes& bytes) { to.insert(to.end(), bytes.begin(), bytes.end()); }

// Random bytes that never contain the first sync byte: they cannot start a frame.
Bytes noiseWithoutSync(std::mt19937_64& rng, std::size_t n) {
  Bytes out;
  while (out.size() < n) {
    const auto b = static_cast<std::uint8_t>(rng());
    if (b != wire::kSync0) out.push_back(b);
  }
  return out;
}

// A mixed stream: samples and heartbeats, sequence numbered, with what it should decode to.
struct Stream {
  Bytes bytes;
  std::vector<DeframedMessage> messages;
};

Stream mixedStream(std::mt19937_64& rng, int frames) {
  Stream s;
  for (int i = 0; i < frames; ++i) {
    const auto sequence = static_cast<std::uint32_t>(i);
    if (i % 5 == 3) {
      CarmHeartbeat h{sequence, rng(), static_cast<std::uint16_t>(rng())};
      append(s.bytes, encodeHeartbeatFrame(h));
      s.messages.emplace_back(h);
    } else {
      AngulationSample sample = plausibleSample(rng, sequence);
      append(s.bytes, encodeSampleFrame(sample));
      s.messages.emplace_back(sample);
    }
  }
  return s;
}

// Polls `condition` until true or the safety limit passes.
bool eventually(const std::function<bool()>& condition, std::chrono::milliseconds limit = 10s) {
  const auto until = std::chrono::steady_clock::now() + limit;
  while (!condition()) {
    if (std::chrono::steady_clock::now() > until) return false;
    std::this_thread::sleep_for(2ms);
  }
  return true;
}

// Runs a source's next() on its own thread, as SourceThread does, keeping what it yields.
class Collector {
 public:
  explicit Collector(Source<Timed<Angulation>>& source)
      : source_(source), thread_([this] {
          while (auto sample = source_.next()) {
            std::lock_guard lock(mutex_);
            samples_.push_back(*sample);
          }
          std::lock_guard lock(mutex_);
          ended_ = true;
          cv_.notify_all();
        }) {}
  ~Collector() { stopAndJoin(); }

  std::size_t count() const {
    std::lock_guard lock(mutex_);
    return samples_.size();
  }
  std::vector<Timed<Angulation>> samples() const {
    std::lock_guard lock(mutex_);
    return samples_;
  }
  bool ended() const {
    std::lock_guard lock(mutex_);
    return ended_;
  }
  bool waitForCount(std::size_t n) {
    if (eventually([&] { return count() >= n; })) return true;
    ADD_FAILURE() << source_.name() << ": " << count() << " of " << n << " samples arrived";
    return false;
  }
  pthread_t nativeHandle() { return thread_.native_handle(); }

  // stop() must make the blocked next() return; if it does not within a generous
  // limit the test fails, and the process ends rather than hang in join().
  bool stopAndJoin() {
    if (!thread_.joinable()) return true;
    source_.stop();
    std::unique_lock lock(mutex_);
    if (!cv_.wait_for(lock, 10s, [&] { return ended_; })) {
      ADD_FAILURE() << source_.name() << ": next() did not return within 10 s of stop()";
      std::fflush(nullptr);
      std::_Exit(1);
    }
    lock.unlock();
    thread_.join();
    return true;
  }

 private:
  Source<Timed<Angulation>>& source_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::vector<Timed<Angulation>> samples_;
  bool ended_ = false;
  std::thread thread_;
};

// A pseudo-terminal pair: we write the C-arm's side (master), the source opens the
// slave's path like a USB-serial tty.
class Pty {
 public:
  Pty() {
    termios raw{};
    cfmakeraw(&raw);
    if (openpty(&master_, &slave_, nullptr, &raw, nullptr) != 0) throw std::runtime_error("openpty failed");
    char name[128];
    if (ttyname_r(slave_, name, sizeof name) != 0) throw std::runtime_error("ttyname_r failed");
    path_ = name;
  }
  ~Pty() {
    closeSlave();
    closeMaster();
  }
  Pty(const Pty&) = delete;
  Pty& operator=(const Pty&) = delete;

  const std::string& path() const { return path_; }
  int master() const { return master_; }
  // Our copy of the slave: once the source has its own, closing ours mimics a device
  // only the source has open.
  void closeSlave() {
    if (slave_ >= 0) ::close(slave_);
    slave_ = -1;
  }
  // The far end goes away: the source's slave sees a hang-up.
  void closeMaster() {
    if (master_ >= 0) ::close(master_);
    master_ = -1;
  }

 private:
  int master_ = -1;
  int slave_ = -1;
  std::string path_;
};

class TempDir {
 public:
  TempDir() {
    std::string pattern = (std::filesystem::temp_directory_path() / "carmd-angulation-XXXXXX").string();
    if (!mkdtemp(pattern.data())) throw std::runtime_error("mkdtemp failed");
    path_ = pattern;
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

// Points `link` at `target` atomically, as udev moves a /dev/serial/by-id link.
void pointSymlink(const std::filesystem::path& link, const std::string& target) {
  const auto tmp = link.string() + ".new";
  std::filesystem::remove(tmp);
  std::filesystem::create_symlink(target, tmp);
  std::filesystem::rename(tmp, link);
}

std::vector<Angulation> distinctAngulations(int n, double primary_start) {
  std::vector<Angulation> out;
  for (int i = 0; i < n; ++i) {
    Angulation a;
    a.primary_deg = primary_start + i * 0.5;
    a.secondary_deg = -10.0 + i * 0.25;
    a.sid_mm = 1000.0 + i;
    a.sod_mm = 750.0;
    a.table_mm = Eigen::Vector3d(i, -i, 2.0 * i);
    a.moving = i % 2 == 1;
    out.push_back(a);
  }
  return out;
}

SerialAngulationConfig ptyConfig(const std::string& path) {
  SerialAngulationConfig c;
  c.device_path = path;
  c.baud = 115200;
  c.reopen_backoff = {10ms, 100ms};
  c.link.stale_after_ns = 30 * kNsPerS;  // tests of staleness set their own
  return c;
}

// ---- CRC ---------------------------------------------------------------------------

std::uint32_t crc32Bitwise(const Bytes& bytes) {  // textbook form, to check the table
  std::uint32_t crc = 0xFFFFFFFFu;
  for (std::uint8_t b : bytes) {
    crc ^= b;
    for (int k = 0; k < 8; ++k) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  return ~crc;
}

TEST(AngulationCrc, PublishedCheckValue) {
  const std::string check = "123456789";
  EXPECT_EQ(crc32IsoHdlc({reinterpret_cast<const std::uint8_t*>(check.data()), check.size()}), 0xCBF43926u);
  EXPECT_EQ(crc32IsoHdlc({}), 0x00000000u);
}

TEST(AngulationCrc, TableMatchesBitwiseDefinition) {
  std::mt19937_64 rng(1);
  for (int n = 0; n < 300; ++n) {
    Bytes bytes(static_cast<std::size_t>(n));
    for (auto& b : bytes) b = static_cast<std::uint8_t>(rng());
    ASSERT_EQ(crc32IsoHdlc(bytes), crc32Bitwise(bytes)) << "length " << n;
  }
}

// ---- Encoding and golden bytes ---------------------------------------------------------

TEST(AngulationProtocol, WorkedExampleEncodesByteForByte) {
  const Bytes encoded = encodeSampleFrame(workedExampleSample());
  ASSERT_EQ(encoded.size(), wire::kSampleFrameBytes);
  EXPECT_EQ(encoded, kWorkedExampleFrame);
  // The CRC as the doc states it, little-endian at the end.
  EXPECT_EQ(crc32IsoHdlc(std::span(encoded).first(80)), 0x230498A0u);
}

TEST(AngulationProtocol, WorkedExampleDecodesToItsValues) {
  AngulationDeframer deframer;
  const auto messages = deframer.feed(kWorkedExampleFrame);
  ASSERT_EQ(messages.size(), 1u);
  ASSERT_TRUE(std::holds_alternative<AngulationSample>(messages[0]));
  EXPECT_TRUE(sameSample(std::get<AngulationSample>(messages[0]), workedExampleSample()));
  const DeframerCounters& c = deframer.counters();
  EXPECT_EQ(c.frames, 1u);
  EXPECT_EQ(c.samples, 1u);
  EXPECT_EQ(c.garbage_bytes, 0u);
  EXPECT_EQ(c.crc_failures, 0u);
  EXPECT_EQ(deframer.bufferedBytes(), 0u);
}

TEST(AngulationProtocol, FlagsTravelInTheirBits) {
  AngulationSample s = workedExampleSample();
  s.angulation.moving = true;
  EXPECT_EQ(encodeSampleFrame(s)[8 + 68], wire::kFlagMoving | wire::kFlagValid);
  s.valid = false;
  EXPECT_EQ(encodeSampleFrame(s)[8 + 68], wire::kFlagMoving);
}

TEST(AngulationProtocol, HeartbeatRoundTrip) {
  const CarmHeartbeat h{0xDEADBEEFu, 0x0123456789ABCDEFull, wire::kStatusGeometryAvailable};
  const Bytes frame = encodeHeartbeatFrame(h);
  EXPECT_EQ(frame.size(), wire::kHeaderBytes + wire::kHeartbeatPayloadBytes + wire::kCrcBytes);
  EXPECT_EQ(frame[4], static_cast<std::uint8_t>(wire::MessageType::Heartbeat));
  AngulationDeframer deframer;
  const auto messages = deframer.feed(frame);
  ASSERT_EQ(messages.size(), 1u);
  const auto& got = std::get<CarmHeartbeat>(messages[0]);
  EXPECT_EQ(got.sequence, h.sequence);
  EXPECT_EQ(got.carm_time_us, h.carm_time_us);
  EXPECT_EQ(got.status, h.status);
  EXPECT_EQ(deframer.counters().heartbeats, 1u);
}

TEST(AngulationProtocol, RandomSamplesRoundTripExactly) {
  std::mt19937_64 rng(2);
  AngulationDeframer deframer;
  for (int i = 0; i < 2000; ++i) {
    const AngulationSample sample = plausibleSample(rng, static_cast<std::uint32_t>(i));
    const auto messages = deframer.feed(encodeSampleFrame(sample));
    ASSERT_EQ(messages.size(), 1u);
    ASSERT_TRUE(std::holds_alternative<AngulationSample>(messages[0]));
    ASSERT_TRUE(sameSample(std::get<AngulationSample>(messages[0]), sample)) << "sample " << i;
  }
  EXPECT_EQ(deframer.counters().samples, 2000u);
  EXPECT_EQ(deframer.counters().missed_frames, 0u);
}

TEST(AngulationProtocol, OversizePayloadIsRefused) {
  EXPECT_THROW(encodeFrame(1, Bytes(wire::kMaxPayloadBytes + 1)), std::length_error);
  EXPECT_NO_THROW(encodeFrame(1, Bytes(wire::kMaxPayloadBytes)));
}

// ---- Deframer: splits, noise, corruption -----------------------------------------------

TEST(AngulationDeframer, SplitAtEveryPositionGivesTheSameMessages) {
  std::mt19937_64 rng(3);
  const Stream stream = mixedStream(rng, 6);
  for (std::size_t cut = 0; cut <= stream.bytes.size(); ++cut) {
    AngulationDeframer deframer;
    std::vector<DeframedMessage> got;
    deframer.feed(std::span(stream.bytes).first(cut), got);
    deframer.feed(std::span(stream.bytes).subspan(cut), got);
    ASSERT_TRUE(sameMessages(got, stream.messages)) << "cut at " << cut;
    ASSERT_EQ(deframer.counters().garbage_bytes, 0u) << "cut at " << cut;
    ASSERT_EQ(deframer.bufferedBytes(), 0u);
  }
}

TEST(AngulationDeframer, ByteAtATimeAndRandomChunks) {
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    std::mt19937_64 rng(100 + seed);
    const Stream stream = mixedStream(rng, 150);
    AngulationDeframer deframer;
    std::vector<DeframedMessage> got;
    std::size_t at = 0;
    while (at < stream.bytes.size()) {
      // Seed 0: one byte at a time; others: chunks of 1..300 bytes.
      const std::size_t n =
          std::min(stream.bytes.size() - at, seed == 0 ? 1 : std::uniform_int_distribution<std::size_t>(1, 300)(rng));
      deframer.feed(std::span(stream.bytes).subspan(at, n), got);
      at += n;
    }
    ASSERT_TRUE(sameMessages(got, stream.messages)) << "seed " << seed;
    EXPECT_EQ(deframer.counters().garbage_bytes, 0u);
    EXPECT_EQ(deframer.counters().frames, 150u);
  }
}

TEST(AngulationDeframer, NoiseBetweenFramesIsCountedExactly) {
  std::mt19937_64 rng(4);
  Bytes bytes;
  std::vector<AngulationSample> sent;
  std::uint64_t noise_bytes = 0;
  for (int i = 0; i < 200; ++i) {
    const Bytes noise = noiseWithoutSync(rng, std::uniform_int_distribution<std::size_t>(0, 40)(rng));
    noise_bytes += noise.size();
    append(bytes, noise);
    sent.push_back(plausibleSample(rng, static_cast<std::uint32_t>(i)));
    append(bytes, encodeSampleFrame(sent.back()));
  }
  AngulationDeframer deframer;
  const auto got = samplesIn(deframer.feed(bytes));
  ASSERT_EQ(got.size(), sent.size());
  for (std::size_t i = 0; i < sent.size(); ++i) ASSERT_TRUE(sameSample(got[i], sent[i]));
  EXPECT_EQ(deframer.counters().garbage_bytes, noise_bytes);
  EXPECT_GT(noise_bytes, 0u);
  EXPECT_EQ(deframer.counters().crc_failures, 0u);
}

TEST(AngulationDeframer, NoiseFullOfSyncBytesStillResynchronises) {
  // Noise that looks like frames: sync pairs, plausible headers, random bytes.
  std::mt19937_64 rng(5);
  Bytes bytes;
  std::vector<AngulationSample> sent;
  std::uint64_t noise_bytes = 0;
  for (int i = 0; i < 200; ++i) {
    Bytes noise;
    const int pieces = std::uniform_int_distribution<int>(0, 4)(rng);
    for (int p = 0; p < pieces; ++p) {
      switch (rng() % 3) {
        case 0: noise.insert(noise.end(), {wire::kSync0, wire::kSync1}); break;
        case 1: {  // a whole plausible header claiming a sample payload
          Bytes header = {wire::kSync0, wire::kSync1, 1, 0, 1, 0, 72, 0};
          append(noise, header);
          break;
        }
        default: append(noise, noiseWithoutSync(rng, rng() % 20)); noise.push_back(wire::kSync0);
      }
    }
    noise_bytes += noise.size();
    append(bytes, noise);
    sent.push_back(plausibleSample(rng, static_cast<std::uint32_t>(i)));
    append(bytes, encodeSampleFrame(sent.back()));
  }
  AngulationDeframer deframer;
  std::vector<DeframedMessage> messages;
  deframer.feed(bytes, messages);
  deframer.endOfDatagram(messages);  // settle false candidates still waiting at the end
  const auto got = samplesIn(messages);
  ASSERT_EQ(got.size(), sent.size());
  for (std::size_t i = 0; i < sent.size(); ++i) ASSERT_TRUE(sameSample(got[i], sent[i])) << i;
  EXPECT_EQ(deframer.counters().garbage_bytes, noise_bytes);
  EXPECT_GT(deframer.counters().crc_failures, 0u);  // the false headers
  EXPECT_EQ(deframer.bufferedBytes(), 0u);
}

TEST(AngulationDeframer, FalseHeaderOverlappingARealFrameLosesNothing) {
  Bytes bytes = {wire::kSync0, wire::kSync1, 1, 0, 1, 0, 72, 0};  // claims the next 76 bytes
  append(bytes, kWorkedExampleFrame);
  AngulationDeframer deframer;
  const auto got = samplesIn(deframer.feed(bytes));
  ASSERT_EQ(got.size(), 1u);
  EXPECT_TRUE(sameSample(got[0], workedExampleSample()));
  EXPECT_EQ(deframer.counters().crc_failures, 1u);
  EXPECT_EQ(deframer.counters().garbage_bytes, 8u);
}

TEST(AngulationDeframer, OversizeLengthIsABadHeaderNotAWait) {
  Bytes bytes = {wire::kSync0, wire::kSync1, 1, 0, 1, 0, 0xFF, 0xFF};
  append(bytes, kWorkedExampleFrame);
  AngulationDeframer deframer;
  const auto got = samplesIn(deframer.feed(bytes));
  ASSERT_EQ(got.size(), 1u);  // found at once, not after 64 KiB more
  EXPECT_EQ(deframer.counters().bad_headers, 1u);
  EXPECT_EQ(deframer.counters().garbage_bytes, 8u);
}

TEST(AngulationDeframer, FlippedPayloadBitIsACrcFailure) {
  Bytes bytes = kWorkedExampleFrame;
  bytes[30] ^= 0x10;  // inside secondary_deg
  AngulationSample next = workedExampleSample();
  next.sequence = 8;
  append(bytes, encodeSampleFrame(next));
  AngulationDeframer deframer;
  const auto got = samplesIn(deframer.feed(bytes));
  ASSERT_EQ(got.size(), 1u);
  EXPECT_TRUE(sameSample(got[0], next));
  EXPECT_EQ(deframer.counters().crc_failures, 1u);
  EXPECT_EQ(deframer.counters().garbage_bytes, kWorkedExampleFrame.size());
}

TEST(AngulationDeframer, NoSingleBitFlipAnywhereBecomesASample) {
  std::mt19937_64 rng(6);
  std::vector<AngulationSample> good;
  Bytes tail;
  for (int i = 0; i < 10; ++i) {  // enough bytes to complete any candidate a flipped length asks for
    good.push_back(plausibleSample(rng, static_cast<std::uint32_t>(100 + i)));
    append(tail, encodeSampleFrame(good.back()));
  }
  for (std::size_t bit = 0; bit < kWorkedExampleFrame.size() * 8; ++bit) {
    Bytes bytes = kWorkedExampleFrame;
    bytes[bit / 8] ^= static_cast<std::uint8_t>(1u << (bit % 8));
    append(bytes, tail);
    AngulationDeframer deframer;
    std::vector<DeframedMessage> messages;
    deframer.feed(bytes, messages);
    deframer.endOfDatagram(messages);
    ASSERT_EQ(messages.size(), good.size()) << "bit " << bit;
    const auto got = samplesIn(messages);
    ASSERT_EQ(got.size(), good.size()) << "bit " << bit;
    for (std::size_t i = 0; i < good.size(); ++i) ASSERT_TRUE(sameSample(got[i], good[i])) << "bit " << bit;
    EXPECT_EQ(deframer.counters().garbage_bytes, kWorkedExampleFrame.size()) << "bit " << bit;
    if (bit >= 16) {  // past the sync pair, the corrupted frame is seen and refused
      EXPECT_GE(deframer.counters().crc_failures + deframer.counters().bad_headers, 1u) << "bit " << bit;
    }
  }
}

TEST(AngulationDeframer, UnknownMajorVersionIsCountedAndSkippedByLength) {
  // A v2 payload that itself contains a perfectly good v1 frame: skipping by length
  // (not rescanning) must not find it.
  Bytes payload(20, 0x11);
  append(payload, kWorkedExampleFrame);
  Bytes bytes = encodeFrame(0x01, payload, 2, 0);
  AngulationSample next = workedExampleSample();
  next.sequence = 8;
  append(bytes, encodeSampleFrame(next));
  AngulationDeframer deframer;
  const auto messages = deframer.feed(bytes);
  ASSERT_EQ(messages.size(), 1u);
  EXPECT_TRUE(sameSample(std::get<AngulationSample>(messages[0]), next));
  EXPECT_EQ(deframer.counters().unknown_versions, 1u);
  EXPECT_EQ(deframer.counters().frames, 2u);
  EXPECT_EQ(deframer.counters().garbage_bytes, 0u);
  EXPECT_EQ(deframer.counters().crc_failures, 0u);
}

TEST(AngulationDeframer, NewerMinorVersionFieldsAreIgnoredByLength) {
  Bytes payload = encodeSamplePayload(workedExampleSample());
  for (int i = 0; i < 24; ++i) payload.push_back(static_cast<std::uint8_t>(0xA5 ^ i));  // v1.3 additions
  const Bytes frame = encodeFrame(0x01, payload, 1, 3);
  AngulationDeframer deframer;
  const auto messages = deframer.feed(frame);
  ASSERT_EQ(messages.size(), 1u);
  EXPECT_TRUE(sameSample(std::get<AngulationSample>(messages[0]), workedExampleSample()));
  EXPECT_EQ(deframer.counters().garbage_bytes, 0u);
  EXPECT_EQ(deframer.counters().unknown_versions, 0u);
}

TEST(AngulationDeframer, UnknownTypeAndShortPayloadAreCounted) {
  Bytes bytes = encodeFrame(0x7E, Bytes(10, 0));
  append(bytes, encodeFrame(0x01, Bytes(40, 0)));  // a "sample" too short for v1.0
  append(bytes, encodeFrame(0x02, Bytes(8, 0)));   // a "heartbeat" too short
  append(bytes, kWorkedExampleFrame);
  AngulationDeframer deframer;
  const auto messages = deframer.feed(bytes);
  ASSERT_EQ(messages.size(), 1u);
  EXPECT_TRUE(std::holds_alternative<AngulationSample>(messages[0]));
  EXPECT_EQ(deframer.counters().unknown_types, 1u);
  EXPECT_EQ(deframer.counters().malformed, 2u);
  EXPECT_EQ(deframer.counters().frames, 4u);
  EXPECT_EQ(deframer.counters().garbage_bytes, 0u);
}

TEST(AngulationDeframer, OutOfRangeSamplesAreRejectedNamingTheField) {
  struct Case {
    std::function<void(Angulation&)> change;
    std::string field;
  };
  const std::vector<Case> cases = {
      {[](Angulation& a) { a.primary_deg = 180.5; }, "primary_deg"},
      {[](Angulation& a) { a.primary_deg = -270.0; }, "primary_deg"},
      {[](Angulation& a) { a.primary_deg = std::nan(""); }, "primary_deg"},
      {[](Angulation& a) { a.secondary_deg = 95.0; }, "secondary_deg"},
      {[](Angulation& a) { a.secondary_deg = -std::numeric_limits<double>::infinity(); }, "secondary_deg"},
      {[](Angulation& a) { a.sid_mm = 110.0; }, "sid_mm"},  // centimetres on the wire
      {[](Angulation& a) { a.sid_mm = 5000.0; }, "sid_mm"},
      {[](Angulation& a) { a.sid_mm = std::nan(""); }, "sid_mm"},
      {[](Angulation& a) { a.sod_mm = 0.0; }, "sod_mm"},
      {[](Angulation& a) { a.sod_mm = 1100.0; }, "sod_mm"},  // = SID
      {[](Angulation& a) { a.table_mm.y() = 1e4; }, "table_mm[1]"},
      {[](Angulation& a) { a.table_mm.z() = std::nan(""); }, "table_mm[2]"},
  };
  AngulationDeframer deframer;
  std::uint32_t sequence = 0;
  for (const Case& c : cases) {
    AngulationSample s = workedExampleSample();
    s.sequence = sequence++;
    c.change(s.angulation);
    const auto messages = deframer.feed(encodeSampleFrame(s));
    ASSERT_EQ(messages.size(), 1u) << c.field;
    ASSERT_TRUE(std::holds_alternative<RejectedSample>(messages[0])) << c.field;
    const auto& rejected = std::get<RejectedSample>(messages[0]);
    EXPECT_FALSE(rejected.flagged_invalid);
    EXPECT_EQ(rejected.reason.rfind(c.field + " = ", 0), 0u) << rejected.reason;
  }
  EXPECT_EQ(deframer.counters().out_of_range, cases.size());
  EXPECT_EQ(deframer.counters().samples, 0u);

  // The limits themselves are inside.
  AngulationSample edge = workedExampleSample();
  edge.angulation.primary_deg = -180.0;
  edge.angulation.secondary_deg = 90.0;
  edge.angulation.sid_mm = 2000.0;
  EXPECT_EQ(samplesIn(deframer.feed(encodeSampleFrame(edge))).size(), 1u);
}

TEST(AngulationDeframer, FlaggedNotValidIsRejected) {
  AngulationSample s = workedExampleSample();
  s.valid = false;
  AngulationDeframer deframer;
  const auto messages = deframer.feed(encodeSampleFrame(s));
  ASSERT_EQ(messages.size(), 1u);
  const auto& rejected = std::get<RejectedSample>(messages[0]);
  EXPECT_TRUE(rejected.flagged_invalid);
  EXPECT_TRUE(sameSample(rejected.sample, s));
  EXPECT_EQ(deframer.counters().flagged_invalid, 1u);
  EXPECT_EQ(deframer.counters().out_of_range, 0u);
}

TEST(AngulationDeframer, EverySampleItAcceptsMakesAView) {
  // Wild values: whatever the deframer lets through must be geometry makeCarmView takes.
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> wide(-3000.0, 3000.0);
  AngulationDeframer deframer;
  int accepted = 0;
  for (int i = 0; i < 20000; ++i) {
    AngulationSample s;
    s.sequence = static_cast<std::uint32_t>(i);
    s.angulation.primary_deg = wide(rng) / 8.0;
    s.angulation.secondary_deg = wide(rng) / 16.0;
    s.angulation.sid_mm = wide(rng);
    s.angulation.sod_mm = wide(rng);
    s.angulation.table_mm = Eigen::Vector3d(wide(rng), wide(rng), wide(rng));
    for (const AngulationSample& got : samplesIn(deframer.feed(encodeSampleFrame(s)))) {
      ++accepted;
      EXPECT_NO_THROW(makeCarmView(got.angulation, Detector::centered(64, 64, 1.0))) << "sample " << i;
    }
  }
  EXPECT_GT(accepted, 0);
  EXPECT_GT(deframer.counters().out_of_range, 0u);
}

TEST(AngulationDeframer, SequenceGapsCountMissedFrames) {
  AngulationDeframer deframer;
  for (std::uint32_t sequence : {10u, 11u, 12u, 15u, 16u}) {
    AngulationSample s = workedExampleSample();
    s.sequence = sequence;
    deframer.feed(encodeSampleFrame(s));
  }
  EXPECT_EQ(deframer.counters().missed_frames, 2u);
  for (std::uint32_t sequence : {0xFFFFFFFEu, 0xFFFFFFFFu, 0u, 1u}) {  // sender restart (counts nothing), wrap
    deframer.feed(encodeHeartbeatFrame({sequence, 0, 0}));
  }
  EXPECT_EQ(deframer.counters().missed_frames, 2u);
  deframer.resetStream();  // a new connection: no gap to the old numbering
  deframer.feed(encodeHeartbeatFrame({500u, 0, 0}));
  EXPECT_EQ(deframer.counters().missed_frames, 2u);
}

TEST(AngulationDeframer, EndOfDatagramTurnsAPartialFrameIntoGarbage) {
  AngulationDeframer deframer;
  std::vector<DeframedMessage> messages;
  deframer.feed(std::span(kWorkedExampleFrame).first(50), messages);
  EXPECT_EQ(deframer.bufferedBytes(), 50u);
  deframer.endOfDatagram(messages);
  EXPECT_TRUE(messages.empty());
  EXPECT_EQ(deframer.counters().garbage_bytes, 50u);
  EXPECT_EQ(deframer.bufferedBytes(), 0u);
  // The rest of that frame arriving next must not combine with it.
  deframer.feed(std::span(kWorkedExampleFrame).subspan(50), messages);
  deframer.endOfDatagram(messages);
  EXPECT_TRUE(messages.empty());
  deframer.feed(kWorkedExampleFrame, messages);
  EXPECT_EQ(samplesIn(messages).size(), 1u);
  EXPECT_EQ(deframer.counters().garbage_bytes, kWorkedExampleFrame.size());
}

// ---- Clock mapping -------------------------------------------------------------------------

TEST(CarmClockMapper, LeastDelayedMessageDefinesTheOffset) {
  CarmClockMapper mapper({.max_drift_ppm = 0.0, .jump_threshold_ns = 250 * kNsPerMs});
  std::mt19937_64 rng(8);
  const TimeNs true_offset = 123'456'789'000;  // host = carm + offset
  const TimeNs min_delay = 300'000;            // 0.3 ms transmission
  std::uniform_int_distribution<TimeNs> jitter(0, 5 * kNsPerMs);
  TimeNs previous = std::numeric_limits<TimeNs>::min();
  bool seen_fastest = false;
  for (int k = 0; k < 1000; ++k) {
    const std::uint64_t carm_us = 42'000'000 + static_cast<std::uint64_t>(k) * 16'667;
    const bool fastest = k % 97 == 50;
    const TimeNs receive = static_cast<TimeNs>(carm_us) * 1000 + true_offset + min_delay + (fastest ? 0 : jitter(rng));
    const TimeNs mapped = mapper.map(carm_us, receive);
    EXPECT_LE(mapped, receive);  // never valid after it arrived
    EXPECT_GT(mapped, previous);
    previous = mapped;
    seen_fastest |= fastest;
    if (seen_fastest) {
      EXPECT_EQ(mapped, static_cast<TimeNs>(carm_us) * 1000 + true_offset + min_delay);
    }
  }
  EXPECT_EQ(mapper.jumps(), 0u);
  EXPECT_EQ(*mapper.offsetNs(), true_offset + min_delay);
}

TEST(CarmClockMapper, BackwardJumpReseeds) {
  CarmClockMapper mapper;
  TimeNs host = 10 * kNsPerS;
  std::uint64_t carm_us = 7'000'000;
  for (int k = 0; k < 10; ++k, host += 10 * kNsPerMs, carm_us += 10'000) mapper.map(carm_us, host);
  EXPECT_EQ(mapper.jumps(), 0u);
  carm_us -= 5'000'000;  // someone set the C-arm clock back 5 s
  EXPECT_EQ(mapper.map(carm_us, host), host);
  EXPECT_EQ(mapper.jumps(), 1u);
  host += 10 * kNsPerMs;
  carm_us += 10'000;
  EXPECT_EQ(mapper.map(carm_us, host), host);  // the new offset holds
}

TEST(CarmClockMapper, ForwardJumpIsFollowedAndCounted) {
  CarmClockMapper mapper;
  mapper.map(1'000'000, kNsPerS);
  mapper.map(1'010'000, kNsPerS + 10 * kNsPerMs);
  EXPECT_EQ(mapper.map(61'020'000, kNsPerS + 20 * kNsPerMs), kNsPerS + 20 * kNsPerMs);
  EXPECT_EQ(mapper.jumps(), 1u);
}

TEST(CarmClockMapper, DriftAllowanceFollowsASlowCarmClock) {
  // The C-arm clock runs 100 ppm slow: host - carm grows 100 us per second. A minimum
  // without the allowance would fall behind by that; with it the error stays small.
  const auto worstLag = [](double allowance_ppm) {
    CarmClockMapper mapper({.max_drift_ppm = allowance_ppm, .jump_threshold_ns = 250 * kNsPerMs});
    TimeNs worst = 0;
    for (int k = 0; k < 60 * 60; ++k) {  // ten minutes at 6 Hz
      const TimeNs host = 5 * kNsPerS + static_cast<TimeNs>(k) * 166'666'667;
      const auto carm_us = static_cast<std::uint64_t>(static_cast<double>(host) * (1.0 - 100e-6) / 1000.0);
      const TimeNs receive = host + 200'000;  // constant 0.2 ms delay
      worst = std::max(worst, receive - mapper.map(carm_us, receive) - 200'000);
    }
    return worst;
  };
  EXPECT_GT(worstLag(0.0), 50 * kNsPerMs);  // 100 ppm of 600 s = 60 ms
  EXPECT_LT(worstLag(200.0), 1 * kNsPerMs);
}

TEST(CarmClockMapper, AnyEpochWorks) {
  CarmClockMapper mapper;
  const std::uint64_t near_top = std::numeric_limits<std::uint64_t>::max() / 1000 - 5;  // us
  const TimeNs t0 = mapper.map(near_top, 100 * kNsPerS);
  const TimeNs t1 = mapper.map(near_top + 3, 100 * kNsPerS + 3000);
  EXPECT_EQ(t0, 100 * kNsPerS);
  EXPECT_EQ(t1 - t0, 3000);
  EXPECT_EQ(mapper.jumps(), 0u);
}

// ---- Health rule --------------------------------------------------------------------------

TEST(LinkHealthRule, Classification) {
  const TimeNs stale = 200 * kNsPerMs, now = 10 * kNsPerS;
  EXPECT_EQ(classifyLinkHealth(false, now, std::nullopt, now, stale), LinkHealth::Lost);
  EXPECT_EQ(classifyLinkHealth(true, std::nullopt, std::nullopt, now, stale), LinkHealth::Stale);
  EXPECT_EQ(classifyLinkHealth(true, now - stale, std::nullopt, now, stale), LinkHealth::Receiving);
  EXPECT_EQ(classifyLinkHealth(true, now - stale - 1, std::nullopt, now, stale), LinkHealth::Stale);
  EXPECT_EQ(classifyLinkHealth(true, now - 50, now - 10, now, stale), LinkHealth::OutOfRange);
  EXPECT_EQ(classifyLinkHealth(true, now - 10, now - 50, now, stale), LinkHealth::Receiving);
  EXPECT_EQ(classifyLinkHealth(true, std::nullopt, now - 10, now, stale), LinkHealth::OutOfRange);
  EXPECT_EQ(classifyLinkHealth(true, std::nullopt, now - stale - 1, now, stale), LinkHealth::Stale);
  EXPECT_STREQ(toString(LinkHealth::OutOfRange), "out-of-range");
  EXPECT_STREQ(toString(LinkHealth::Stale), "stale");
}

// ---- Serial link over a real pseudo-terminal ----------------------------------------------

TEST(SerialAngulationLink, PtyCarriesFramesAndCountsNoise) {
  Pty pty;
  SerialAngulationSource source(ptyConfig(pty.path()));
  pty.closeSlave();
  EXPECT_EQ(source.status().opens, 1u);
  EXPECT_EQ(source.status().state, DeviceState::Opening);  // open, nothing yet
  EXPECT_EQ(source.status().device, pty.path());
  EXPECT_EQ(source.health(), LinkHealth::Stale);
  EXPECT_EQ(source.name(), "carm-serial:" + pty.path());

  Collector collector(source);
  const TimeNs before = monotonicNowNs();
  FdAngulationSender sender(pty.master(), FdOwnership::Borrowed);
  const auto first = distinctAngulations(25, -40.0);
  const auto second = distinctAngulations(25, 10.0);
  TrajectoryStreamOptions options{.rate_hz = 200.0, .carm_clock_start_us = 777'000'000};
  EXPECT_EQ(streamTrajectory(sender, first, options), 25u);
  std::mt19937_64 rng(9);
  const Bytes noise = noiseWithoutSync(rng, 37);
  sender.sendBytes(noise);
  EXPECT_EQ(streamTrajectory(sender, second, options), 25u);

  ASSERT_TRUE(collector.waitForCount(50)) << source.status().reason;
  const TimeNs after = monotonicNowNs();
  const auto samples = collector.samples();
  ASSERT_EQ(samples.size(), 50u);
  for (std::size_t i = 0; i < 50; ++i) {
    EXPECT_TRUE(sameAngulation(samples[i].value, i < 25 ? first[i] : second[i - 25])) << i;
    EXPECT_GE(samples[i].t_ns, before);
    EXPECT_LE(samples[i].t_ns, after);
    if (i > 0) {
      // Never decreasing: frames read together can map to the same time when the
      // clock offset moves down between them (CarmClockMapper).
      EXPECT_GE(samples[i].t_ns, samples[i - 1].t_ns);
    }
  }
  EXPECT_EQ(source.status().state, DeviceState::Running);
  const LinkStatus status = source.linkStatus();
  EXPECT_EQ(status.counters.frames.garbage_bytes, noise.size());
  EXPECT_EQ(status.counters.frames.crc_failures, 0u);
  EXPECT_EQ(status.counters.frames.missed_frames, 0u);
  EXPECT_EQ(status.counters.samples_delivered, 50u);
  EXPECT_EQ(status.counters.bytes_received, 50 * wire::kSampleFrameBytes + noise.size());
  EXPECT_EQ(source.status().losses, 0u);
  ASSERT_TRUE(status.clock_offset_ns.has_value());
  ASSERT_TRUE(status.last_usable_receive_ns.has_value());
  EXPECT_GE(*status.last_usable_receive_ns, samples.back().t_ns);
}

TEST(SerialAngulationLink, StaleOnceSamplesStopComing) {
  Pty pty;
  SerialAngulationConfig config = ptyConfig(pty.path());
  config.link.stale_after_ns = 150 * kNsPerMs;
  config.link.no_signal_after_ns = 400 * kNsPerMs;
  SerialAngulationSource source(config);
  Collector collector(source);
  FdAngulationSender sender(pty.master(), FdOwnership::Borrowed);

  std::jthread streamer([&](std::stop_token stop) {
    streamTrajectory(sender, [](TimeNs) { return Angulation{}; }, {.rate_hz = 100.0}, stop);
  });
  ASSERT_TRUE(eventually([&] { return source.health() == LinkHealth::Receiving; }));
  EXPECT_TRUE(source.isLive());
  EXPECT_EQ(source.status().state, DeviceState::Running);
  streamer.request_stop();
  streamer.join();

  ASSERT_TRUE(eventually([&] { return source.health() == LinkHealth::Stale; }));
  const LinkStatus status = source.linkStatus();
  const TimeNs seen_stale_by = monotonicNowNs();
  ASSERT_TRUE(status.last_usable_receive_ns.has_value());
  EXPECT_EQ(status.health, LinkHealth::Stale);
  EXPECT_GT(seen_stale_by - *status.last_usable_receive_ns, config.link.stale_after_ns);
  EXPECT_FALSE(source.isLive());
  EXPECT_GT(collector.count(), 0u);
  // Nothing at all for no_signal_after_ns: the device has no signal (the geometry
  // went stale long before).
  ASSERT_TRUE(eventually([&] { return source.status().state == DeviceState::NoSignal; }));
  const DeviceStatus device = source.status();
  EXPECT_NE(device.reason.find("no valid frame"), std::string::npos) << device.reason;
  EXPECT_EQ(device.no_signals, 1u);
  EXPECT_EQ(device.losses, 0u);  // stale, not lost: the pty stayed open
  EXPECT_EQ(device.opens, 1u);
}

TEST(SerialAngulationLink, WriterClosingIsLostThenTheReturningDeviceIsReopened) {
  TempDir dir;
  const auto link = dir.path() / "carm-by-id";  // like /dev/serial/by-id/usb-...
  auto pty = std::make_unique<Pty>();
  pointSymlink(link, pty->path());
  SerialAngulationSource source(ptyConfig(link.string()));
  pty->closeSlave();
  Collector collector(source);
  {
    FdAngulationSender sender(pty->master(), FdOwnership::Borrowed);
    streamTrajectory(sender, distinctAngulations(5, -60.0), {.rate_hz = 200.0});
  }
  ASSERT_TRUE(collector.waitForCount(5));

  // Unplugged: the adapter's end goes away and its device node with it.
  pty->closeMaster();
  ASSERT_TRUE(eventually([&] { return source.health() == LinkHealth::Lost; }));
  pty.reset();
  std::filesystem::remove(link);
  ASSERT_TRUE(eventually([&] { return source.status().errors >= 1; }));  // a failed reopen
  EXPECT_EQ(source.linkStatus().health, LinkHealth::Lost);
  const DeviceStatus lost = source.status();
  EXPECT_EQ(lost.state, DeviceState::Lost);
  EXPECT_EQ(lost.losses, 1u);
  EXPECT_NE(lost.reason.find("carm-by-id"), std::string::npos) << lost.reason;
  EXPECT_NE(lost.last_error.find("carm-by-id"), std::string::npos) << lost.last_error;

  // Plugged back in: a new tty behind the same stable name.
  Pty replugged;
  pointSymlink(link, replugged.path());
  ASSERT_TRUE(eventually([&] { return source.status().opens >= 2; }));
  replugged.closeSlave();
  EXPECT_NE(source.health(), LinkHealth::Lost);
  const auto after = distinctAngulations(5, 20.0);
  {
    FdAngulationSender sender(replugged.master(), FdOwnership::Borrowed);
    streamTrajectory(sender, after, {.rate_hz = 200.0, .carm_clock_start_us = 3'000'000'000});
  }
  ASSERT_TRUE(collector.waitForCount(10));
  const auto samples = collector.samples();
  ASSERT_EQ(samples.size(), 10u);
  for (std::size_t i = 0; i < 5; ++i) EXPECT_TRUE(sameAngulation(samples[5 + i].value, after[i]));
  // The new connection starts fresh: new clock origin, no "missed" frames.
  EXPECT_GT(samples[5].t_ns, samples[4].t_ns);
  EXPECT_EQ(source.linkStatus().counters.frames.missed_frames, 0u);
  const DeviceStatus back = source.status();
  EXPECT_EQ(back.state, DeviceState::Running);
  EXPECT_EQ(back.opens, 2u);
  EXPECT_EQ(back.reopens, 1u);
  EXPECT_EQ(back.losses, 1u);
}

TEST(SerialAngulationLink, BytesQueuedBeforeOpeningAreDropped) {
  // They cannot be timed (sent when?), so opening flushes them.
  Pty pty;
  AngulationSample early = workedExampleSample();
  early.angulation.primary_deg = -99.0;
  const Bytes early_frame = encodeSampleFrame(early);
  ASSERT_EQ(::write(pty.master(), early_frame.data(), early_frame.size()), static_cast<ssize_t>(early_frame.size()));
  // Wait until the tty holds them (readable on our slave copy), so the flush has
  // something to drop rather than racing the pty's delivery.
  pollfd readable{-1, POLLIN, 0};
  readable.fd = ::open(pty.path().c_str(), O_RDONLY | O_NOCTTY | O_NONBLOCK);
  ASSERT_GE(readable.fd, 0);
  ASSERT_EQ(::poll(&readable, 1, 10'000), 1);
  ::close(readable.fd);

  SerialAngulationSource source(ptyConfig(pty.path()));
  Collector collector(source);
  FdAngulationSender sender(pty.master(), FdOwnership::Borrowed);
  sender.sendSample(workedExampleSample().angulation, 1'000);
  ASSERT_TRUE(collector.waitForCount(1));
  ASSERT_TRUE(eventually([&] { return source.linkStatus().counters.bytes_received >= wire::kSampleFrameBytes; }));
  EXPECT_TRUE(sameAngulation(collector.samples()[0].value, workedExampleSample().angulation));
  EXPECT_EQ(source.linkStatus().counters.bytes_received, wire::kSampleFrameBytes);
}

TEST(SerialAngulationLink, AbsentDeviceIsLostNotAnError) {
  SerialAngulationConfig config = ptyConfig("/dev/carmd-no-such-tty");
  std::unique_ptr<SerialAngulationSource> source;
  ASSERT_NO_THROW(source = std::make_unique<SerialAngulationSource>(config));
  EXPECT_EQ(source->health(), LinkHealth::Lost);
  EXPECT_EQ(source->status().state, DeviceState::Opening);  // never opened yet
  EXPECT_EQ(source->status().errors, 1u);
  EXPECT_EQ(source->status().opens, 0u);
  EXPECT_NE(source->status().reason.find("No such file"), std::string::npos);
  Collector collector(*source);
  ASSERT_TRUE(eventually([&] { return source->status().errors >= 3; }));  // it keeps trying
  collector.stopAndJoin();
  EXPECT_EQ(collector.count(), 0u);
}

TEST(SerialAngulationLink, UnsupportedBaudIsRefused) {
  SerialAngulationConfig config = ptyConfig("/dev/null");
  config.baud = 12345;
  EXPECT_THROW(SerialAngulationSource{config}, std::invalid_argument);
}

TEST(SerialAngulationLink, StopReturnsFromABlockedNext) {
  Pty pty;
  SerialAngulationSource source(ptyConfig(pty.path()));
  Collector collector(source);
  std::this_thread::sleep_for(50ms);  // let it block in poll (not required for the test to be valid)
  EXPECT_FALSE(collector.ended());
  collector.stopAndJoin();  // fails the test if next() does not return
  EXPECT_TRUE(collector.ended());
  EXPECT_FALSE(source.next().has_value());  // stopped for good
}

extern "C" void ignoreSignal(int) {}

TEST(SerialAngulationLink, InterruptedSystemCallsAreRetried) {
  // A handler without SA_RESTART makes poll/read fail with EINTR on every signal.
  struct sigaction action {};
  struct sigaction previous {};
  action.sa_handler = ignoreSignal;
  sigemptyset(&action.sa_mask);
  action.sa_flags = 0;
  ASSERT_EQ(sigaction(SIGUSR1, &action, &previous), 0);

  Pty pty;
  SerialAngulationSource source(ptyConfig(pty.path()));
  Collector collector(source);
  std::atomic<bool> done{false};
  std::thread interrupter([&] {
    while (!done) {
      pthread_kill(collector.nativeHandle(), SIGUSR1);
      std::this_thread::sleep_for(1ms);
    }
  });
  FdAngulationSender sender(pty.master(), FdOwnership::Borrowed);
  const auto sent = distinctAngulations(30, 0.0);
  streamTrajectory(sender, sent, {.rate_hz = 300.0});
  const bool all = collector.waitForCount(30);
  done = true;
  interrupter.join();
  sigaction(SIGUSR1, &previous, nullptr);
  ASSERT_TRUE(all);
  EXPECT_FALSE(collector.ended());  // signals did not end the stream
  const auto samples = collector.samples();
  for (std::size_t i = 0; i < sent.size(); ++i) EXPECT_TRUE(sameAngulation(samples[i].value, sent[i]));
  EXPECT_EQ(source.status().losses, 0u);
}

// ---- UDP over loopback ----------------------------------------------------------------------

UdpAngulationConfig loopbackConfig() {
  UdpAngulationConfig c;
  c.bind_address = "127.0.0.1";
  c.port = 0;
  c.link.stale_after_ns = 30 * kNsPerS;
  return c;
}

TEST(UdpAngulationLink, LoopbackCarriesSamplesAndHeartbeats) {
  UdpAngulationSource source(loopbackConfig());
  ASSERT_NE(source.boundPort(), 0);
  EXPECT_EQ(source.name(), "carm-udp:127.0.0.1:" + std::to_string(source.boundPort()));
  EXPECT_EQ(source.health(), LinkHealth::Stale);
  Collector collector(source);
  UdpAngulationSender sender("127.0.0.1", source.boundPort());
  const auto sent = distinctAngulations(40, -30.0);
  const TimeNs before = monotonicNowNs();
  EXPECT_EQ(streamTrajectory(sender, sent, {.rate_hz = 200.0, .heartbeat_interval_ns = 20 * kNsPerMs}), 40u);
  ASSERT_TRUE(collector.waitForCount(40));
  const auto samples = collector.samples();
  for (std::size_t i = 0; i < sent.size(); ++i) {
    EXPECT_TRUE(sameAngulation(samples[i].value, sent[i])) << i;
    EXPECT_GE(samples[i].t_ns, before);
  }
  const LinkStatus status = source.linkStatus();
  EXPECT_EQ(status.health, LinkHealth::Receiving);  // stale_after is 30 s here
  EXPECT_EQ(source.status().state, DeviceState::Running);
  EXPECT_EQ(source.status().device, "udp 127.0.0.1:" + std::to_string(source.boundPort()));
  const AngulationLinkSource& link = source;  // what the daemon holds, whatever the transport
  EXPECT_TRUE(link.isLive());
  EXPECT_GE(status.counters.frames.heartbeats, 1u);
  ASSERT_TRUE(status.last_heartbeat.has_value());
  EXPECT_EQ(status.last_heartbeat->status, wire::kStatusGeometryAvailable);
  EXPECT_EQ(status.counters.datagrams, 40u + status.counters.frames.heartbeats);
  EXPECT_EQ(status.counters.frames.missed_frames, 0u);  // samples and heartbeats share the numbering
  EXPECT_EQ(status.counters.frames.garbage_bytes, 0u);
}

TEST(UdpAngulationLink, NoiseAndTruncatedDatagramsAreGarbageAndRejectionsShow) {
  UdpAngulationSource source(loopbackConfig());
  Collector collector(source);
  UdpAngulationSender sender("127.0.0.1", source.boundPort());
  std::mt19937_64 rng(10);
  const Bytes noise = noiseWithoutSync(rng, 33);
  sender.sendBytes(noise);
  sender.sendBytes(Bytes(kWorkedExampleFrame.begin(), kWorkedExampleFrame.begin() + 60));  // truncated
  sender.sendBytes(Bytes(kWorkedExampleFrame.begin() + 60, kWorkedExampleFrame.end()));    // its rest
  Angulation bad = workedExampleSample().angulation;
  bad.secondary_deg = 120.0;
  sender.sendSample(bad, 1'000);
  ASSERT_TRUE(eventually([&] { return source.linkStatus().counters.frames.out_of_range == 1; }));
  EXPECT_EQ(source.health(), LinkHealth::OutOfRange);  // within stale_after (30 s)
  EXPECT_NE(source.linkStatus().last_rejection.find("secondary_deg"), std::string::npos);
  EXPECT_EQ(source.status().errors, 0u) << "a rejected sample is data quality, not a device error";
  EXPECT_EQ(collector.count(), 0u);  // rejected samples never become geometry

  sender.sendSample(workedExampleSample().angulation, 2'000);
  ASSERT_TRUE(collector.waitForCount(1));
  EXPECT_TRUE(sameAngulation(collector.samples()[0].value, workedExampleSample().angulation));
  EXPECT_EQ(source.health(), LinkHealth::Receiving);
  EXPECT_EQ(source.linkStatus().counters.frames.garbage_bytes, noise.size() + kWorkedExampleFrame.size());
  EXPECT_EQ(source.linkStatus().counters.frames.samples, 1u);
}

TEST(UdpAngulationLink, StopReturnsFromABlockedNext) {
  UdpAngulationSource source(loopbackConfig());
  Collector collector(source);
  std::this_thread::sleep_for(50ms);
  EXPECT_FALSE(collector.ended());
  collector.stopAndJoin();
  EXPECT_TRUE(collector.ended());
  EXPECT_FALSE(source.next().has_value());
}

TEST(UdpAngulationLink, BadAddressOrBusyPortThrows) {
  UdpAngulationConfig config = loopbackConfig();
  config.bind_address = "not-an-address";
  EXPECT_THROW(UdpAngulationSource{config}, std::invalid_argument);
  UdpAngulationSource first(loopbackConfig());
  config = loopbackConfig();
  config.port = first.boundPort();
  EXPECT_THROW(UdpAngulationSource{config}, std::system_error);
}

TEST(AngulationStreaming, CallableTrajectoryStopsOnRequestAndStampsTheCarmClock) {
  UdpAngulationSource source(loopbackConfig());
  Collector collector(source);
  UdpAngulationSender sender("127.0.0.1", source.boundPort());
  std::atomic<std::uint64_t> sent{0};
  std::jthread streamer([&](std::stop_token stop) {
    sent = streamTrajectory(
        sender, [](TimeNs t) { Angulation a; a.primary_deg = static_cast<double>(t) * 1e-9; return a; },
        {.rate_hz = 100.0}, stop);
  });
  ASSERT_TRUE(collector.waitForCount(10));
  streamer.request_stop();
  streamer.join();  // returns although the trajectory never ends
  ASSERT_TRUE(eventually([&] { return collector.count() == sent.load(); }));
  const auto samples = collector.samples();
  // Sample k was evaluated at k / 100 s.
  for (std::size_t k = 0; k < samples.size(); ++k) EXPECT_NEAR(samples[k].value.primary_deg, k * 0.01, 1e-9);
}

// ---- Authenticated frames (protocol 1.1) -------------------------------------------------

// docs/angulation-protocol.md, "Authenticated frames: worked example": the worked
// example frame in an envelope, key 00 01 .. 1f, auth sequence 2026-12-18T00:00:00Z in
// µs. Written from the document's tables with Python's hmac/hashlib/zlib, apart from
// carmd's code.
const std::string kExampleKeyHex = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";
constexpr std::uint64_t kExampleAuthSequence = 1'797'552'000'000'000;
const Bytes kAuthenticatedExampleFrame = {
    0xa5, 0x5a, 0x01, 0x01, 0x03, 0x00, 0x80, 0x00, 0x63, 0x0d, 0xcd, 0x29, 0x00, 0xe0, 0x6c, 0x30,  //
    0xdd, 0x62, 0x06, 0x00, 0xa5, 0x5a, 0x01, 0x00, 0x01, 0x00, 0x48, 0x00, 0x07, 0x00, 0x00, 0x00,  //
    0x40, 0x4b, 0x4c, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x3e, 0x40,  //
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x2f, 0xc0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x30, 0x91, 0x40,  //
    0x00, 0x00, 0x00, 0x00, 0x00, 0x70, 0x87, 0x40, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x24, 0x40,  //
    0x00, 0x00, 0x00, 0x00, 0x00, 0x40, 0x6f, 0xc0, 0x00, 0x00, 0x00, 0x00, 0x00, 0xc2, 0x92, 0x40,  //
    0x02, 0x00, 0x00, 0x00, 0xa0, 0x98, 0x04, 0x23, 0xde, 0x32, 0x48, 0xa9, 0x6d, 0xc3, 0xc7, 0xdd,  //
    0xd5, 0x45, 0x16, 0x74, 0x15, 0xc0, 0xc0, 0x33, 0x79, 0x16, 0x8c, 0xa2, 0x4f, 0xff, 0x38, 0xf0,  //
    0x75, 0x76, 0x11, 0xec, 0x5d, 0x19, 0x3b, 0x6f, 0xf4, 0x43, 0xd3, 0xe4};

AngulationKey exampleKey() { return angulationKeyFromHex(kExampleKeyHex, "test key"); }

// A policy with that key whose clock reads `now_us` (the test moves it).
AngulationAuthPolicy examplePolicy(const std::shared_ptr<std::uint64_t>& now_us) {
  AngulationAuthPolicy policy;
  policy.key = exampleKey();
  policy.wall_clock_us = [now_us] { return *now_us; };
  return policy;
}

void fixCrc(Bytes& frame) {
  const std::uint32_t crc = crc32IsoHdlc(std::span(frame).first(frame.size() - 4));
  for (int i = 0; i < 4; ++i) frame[frame.size() - 4 + i] = static_cast<std::uint8_t>(crc >> (8 * i));
}

TEST(AngulationAuth, WorkedExampleMatchesTheDocumentByteForByte) {
  const AngulationKey key = exampleKey();
  EXPECT_EQ(key.id, 0x29cd0d63u);  // SHA-256(key) begins 63 0d cd 29
  EXPECT_EQ(encodeAuthenticatedFrame(key, kExampleAuthSequence, encodeSampleFrame(workedExampleSample())),
            kAuthenticatedExampleFrame);
  auto now = std::make_shared<std::uint64_t>(kExampleAuthSequence + 500'000);
  AngulationDeframer deframer({}, examplePolicy(now));
  const auto messages = deframer.feed(kAuthenticatedExampleFrame);
  ASSERT_EQ(messages.size(), 1u);
  const auto* sample = std::get_if<AngulationSample>(&messages[0]);
  ASSERT_NE(sample, nullptr);
  EXPECT_EQ(sample->sequence, 7u);
  EXPECT_EQ(sample->carm_time_us, 5'000'000u);
  EXPECT_TRUE(sameAngulation(sample->angulation, workedExampleSample().angulation));
  EXPECT_EQ(deframer.counters().frames, 1u);
  EXPECT_EQ(deframer.counters().garbage_bytes, 0u);
}

TEST(AngulationAuth, KeysAreHexOfAtLeast32Bytes) {
  EXPECT_THROW(angulationKeyFromHex("00112233", "k"), std::invalid_argument);
  EXPECT_THROW(angulationKeyFromHex(kExampleKeyHex + "0", "k"), std::invalid_argument);
  EXPECT_THROW(angulationKeyFromHex(std::string(64, 'g'), "k"), std::invalid_argument);
  EXPECT_EQ(angulationKeyFromHex("  " + kExampleKeyHex + "\n", "k").bytes, exampleKey().bytes);
  try {
    angulationKeyFromHex("0011", "input.udp.key_file /etc/k");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("input.udp.key_file /etc/k"), std::string::npos) << e.what();
  }
}

TEST(AngulationAuth, WithAKeyOnlyAuthenticFreshNewFramesCount) {
  auto now = std::make_shared<std::uint64_t>(kExampleAuthSequence);
  AngulationDeframer deframer({}, examplePolicy(now));
  // A plain frame, even a perfect one, is not used.
  EXPECT_TRUE(deframer.feed(kWorkedExampleFrame).empty());
  EXPECT_EQ(deframer.counters().unauthenticated, 1u);
  EXPECT_EQ(deframer.counters().frames, 0u);
  // The authentic frame once; the same bytes again are a replay.
  EXPECT_EQ(deframer.feed(kAuthenticatedExampleFrame).size(), 1u);
  EXPECT_TRUE(deframer.feed(kAuthenticatedExampleFrame).empty());
  EXPECT_EQ(deframer.counters().replayed, 1u);
  // Any byte changed under the tag (CRC made good again) fails the tag; the
  // sequence it carries is not burnt by the forgery.
  const Bytes next = encodeAuthenticatedFrame(exampleKey(), kExampleAuthSequence + 1, kWorkedExampleFrame);
  for (std::size_t i = 8; i < next.size() - 4; ++i) {
    Bytes forged = next;
    forged[i] ^= 0x01;
    fixCrc(forged);
    EXPECT_TRUE(deframer.feed(forged).empty()) << "byte " << i;
  }
  EXPECT_EQ(deframer.counters().auth_failures, next.size() - 12);
  EXPECT_EQ(deframer.feed(next).size(), 1u);
  // Another key: refused.
  AngulationKey other = angulationKeyFromHex(std::string(64, 'a'), "k");
  EXPECT_TRUE(deframer.feed(encodeAuthenticatedFrame(other, kExampleAuthSequence + 2, kWorkedExampleFrame)).empty());
  EXPECT_EQ(deframer.counters().auth_failures, next.size() - 12 + 1);
  // A frame recorded long ago, or stamped far ahead: stale by the clock.
  *now = kExampleAuthSequence + 10'000'000;
  EXPECT_TRUE(deframer.feed(encodeAuthenticatedFrame(exampleKey(), kExampleAuthSequence + 3, kWorkedExampleFrame)).empty());
  EXPECT_TRUE(deframer.feed(encodeAuthenticatedFrame(exampleKey(), *now + 2'500'000, kWorkedExampleFrame)).empty());
  EXPECT_EQ(deframer.counters().auth_stale, 2u);
  EXPECT_EQ(deframer.counters().frames, 2u);
  EXPECT_EQ(deframer.counters().samples, 2u);
  EXPECT_EQ(deframer.counters().garbage_bytes, 0u);
}

TEST(AngulationAuth, WithoutAKeyPlainFramesWorkAndEnvelopesAreRefused) {
  AngulationDeframer deframer;
  EXPECT_EQ(deframer.feed(kWorkedExampleFrame).size(), 1u);
  EXPECT_TRUE(deframer.feed(kAuthenticatedExampleFrame).empty());
  EXPECT_EQ(deframer.counters().auth_failures, 1u);
  EXPECT_EQ(deframer.counters().frames, 1u);
}

TEST(AngulationAuth, AnAuthenticEnvelopeAroundABrokenFrameIsMalformed) {
  auto now = std::make_shared<std::uint64_t>(kExampleAuthSequence);
  AngulationDeframer deframer({}, examplePolicy(now));
  Bytes broken_crc = kWorkedExampleFrame;
  broken_crc[20] ^= 0xff;
  const Bytes nested = encodeAuthenticatedFrame(exampleKey(), kExampleAuthSequence, kWorkedExampleFrame);
  const std::vector<Bytes> insides = {broken_crc, Bytes(kWorkedExampleFrame.begin(), kWorkedExampleFrame.end() - 1),
                                      nested, Bytes(12, 0xa5)};
  std::uint64_t sequence = kExampleAuthSequence + 1;
  for (const Bytes& inside : insides)
    EXPECT_TRUE(deframer.feed(encodeAuthenticatedFrame(exampleKey(), sequence++, inside)).empty());
  EXPECT_EQ(deframer.counters().malformed, insides.size());
  EXPECT_EQ(deframer.counters().samples, 0u);
}

// The window against a model: a set of accepted numbers. Random arrivals mixing new,
// late, duplicated and ancient sequence numbers.
TEST(AngulationAuth, ReplayWindowAcceptsEachNumberOnceAndNoneTooOld) {
  std::mt19937_64 rng(1313);
  for (int trial = 0; trial < 50; ++trial) {
    ReplayWindow window;
    std::set<std::uint64_t> accepted;
    std::uint64_t highest = 0;
    std::uint64_t top = 1'000'000;
    for (int i = 0; i < 2000; ++i) {
      std::uint64_t s = 0;
      switch (rng() % 4) {
        case 0: s = top += 1 + rng() % 3; break;                 // new
        case 1: s = top - rng() % 70; break;                     // late, in or just out of the window
        case 2: s = accepted.empty() ? top : *accepted.rbegin() - rng() % 5; break;  // duplicate-ish
        default: s = top - 60 - rng() % 200; break;              // old
      }
      const bool expect_new = !accepted.count(s) && (accepted.empty() || s + ReplayWindow::kWindow > highest);
      const ReplayWindow::Verdict v = window.check(s);
      ASSERT_EQ(v == ReplayWindow::Verdict::New, expect_new) << "trial " << trial << " step " << i << " s " << s;
      if (v == ReplayWindow::Verdict::New) {
        window.accept(s);
        accepted.insert(s);
        highest = std::max(highest, s);
      }
    }
  }
}

// The key file: only carmd's user may read it.
TEST(AngulationAuth, TheKeyFileMustBePrivate) {
  const std::filesystem::path dir = std::filesystem::temp_directory_path() / ("carmd-key-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::string path = (dir / "carm.key").string();
  {
    std::FILE* f = std::fopen(path.c_str(), "w");
    std::fputs((kExampleKeyHex + "\n").c_str(), f);
    std::fclose(f);
  }
  ::chmod(path.c_str(), 0644);
  try {
    loadAngulationKey(path, "input.udp.key_file");
    FAIL() << "a key others may read was accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("input.udp.key_file " + path), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("chmod 600"), std::string::npos) << e.what();
  }
  ::chmod(path.c_str(), 0600);
  EXPECT_EQ(loadAngulationKey(path, "input.udp.key_file").id, exampleKey().id);
  EXPECT_THROW(loadAngulationKey((dir / "missing.key").string(), "k"), std::runtime_error);
  std::filesystem::create_symlink(path, dir / "link.key");
  EXPECT_THROW(loadAngulationKey((dir / "link.key").string(), "k"), std::runtime_error);
  std::filesystem::remove_all(dir);
}

// ---- The UDP link's bind policy, allow list and authentication ---------------------------

std::string writePrivateKeyFile(const std::string& name) {
  const std::string path =
      (std::filesystem::temp_directory_path() / ("carmd-" + name + "-" + std::to_string(::getpid()) + ".key")).string();
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
  const std::string text = kExampleKeyHex + "\n";
  EXPECT_EQ(::write(fd, text.data(), text.size()), static_cast<ssize_t>(text.size()));
  ::close(fd);
  return path;
}

// A datagram from a chosen loopback source address (127/8 is all local on Linux).
void sendFrom(const std::string& source_address, std::uint16_t port, const Bytes& bytes) {
  const int fd = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  ASSERT_GE(fd, 0);
  sockaddr_in from{};
  from.sin_family = AF_INET;
  inet_pton(AF_INET, source_address.c_str(), &from.sin_addr);
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&from), sizeof from), 0) << std::strerror(errno);
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_port = htons(port);
  inet_pton(AF_INET, "127.0.0.1", &to.sin_addr);
  ASSERT_EQ(::sendto(fd, bytes.data(), bytes.size(), 0, reinterpret_cast<sockaddr*>(&to), sizeof to),
            static_cast<ssize_t>(bytes.size()));
  ::close(fd);
}

TEST(UdpAngulationLink, LoopbackIsTheDefaultAndBeyondItNeedsAllowAndKey) {
  EXPECT_EQ(UdpAngulationConfig{}.bind_address, "127.0.0.1");
  for (const char* allow : {"", "10.0.0.5"}) {
    UdpAngulationConfig config = loopbackConfig();
    config.bind_address = "0.0.0.0";
    config.allow = allow;
    try {
      UdpAngulationSource source(config);
      FAIL() << "bound beyond loopback without authentication";
    } catch (const std::invalid_argument& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find("allow"), std::string::npos) << what;
      EXPECT_NE(what.find("key_file"), std::string::npos) << what;
    }
  }
  UdpAngulationConfig config = loopbackConfig();
  config.allow = "127.0.0.1, 10.1.4.0/33";
  EXPECT_THROW(UdpAngulationSource{config}, std::invalid_argument);
  config.allow = "c-arm.local";
  EXPECT_THROW(UdpAngulationSource{config}, std::invalid_argument);
}

TEST(UdpAngulationLink, OnlyAllowedSendersAreRead) {
  UdpAngulationConfig config = loopbackConfig();
  config.allow = "127.0.0.2, 127.0.1.0/24";
  UdpAngulationSource source(config);
  Collector collector(source);
  const Bytes frame = encodeSampleFrame(workedExampleSample());
  sendFrom("127.0.0.1", source.boundPort(), frame);  // not on the list
  sendFrom("127.0.0.3", source.boundPort(), frame);  // not on the list
  sendFrom("127.0.1.9", source.boundPort(), frame);  // in the network
  sendFrom("127.0.0.2", source.boundPort(), frame);  // named
  ASSERT_TRUE(collector.waitForCount(2));
  const LinkStatus status = source.linkStatus();
  EXPECT_EQ(status.counters.unknown_senders, 2u);
  EXPECT_EQ(status.counters.frames.frames, 2u);
  EXPECT_EQ(status.counters.bytes_received, 2 * frame.size()) << "refused datagrams are dropped unread";
}

TEST(UdpAngulationLink, WithAKeyOnlyTheAuthenticSenderSteersAndReplaysAreDropped) {
  const std::string key_file = writePrivateKeyFile("udp");
  UdpAngulationConfig config = loopbackConfig();
  config.key_file = key_file;
  UdpAngulationSource source(config);
  Collector collector(source);
  UdpAngulationSender plain("127.0.0.1", source.boundPort());
  plain.sendSample(workedExampleSample().angulation, 1'000);  // no tag: not used
  UdpAngulationSender carm("127.0.0.1", source.boundPort());
  carm.authenticate(loadAngulationKey(key_file, "test"));
  const auto sent = distinctAngulations(10, -20.0);
  EXPECT_EQ(streamTrajectory(carm, sent, {.rate_hz = 200.0}), 10u);
  ASSERT_TRUE(collector.waitForCount(10));
  for (std::size_t i = 0; i < sent.size(); ++i) EXPECT_TRUE(sameAngulation(collector.samples()[i].value, sent[i])) << i;
  EXPECT_EQ(source.linkStatus().counters.frames.unauthenticated, 1u);
  EXPECT_TRUE(source.isLive());
  // An attacker on the wire replays what it recorded: refused, counted, nothing delivered.
  const Bytes recorded = encodeAuthenticatedFrame(loadAngulationKey(key_file, "test"), 42, kWorkedExampleFrame);
  plain.sendBytes(recorded);  // far from our clock
  ASSERT_TRUE(eventually([&] { return source.linkStatus().counters.frames.auth_stale == 1; }));
  AuthSequenceClock clock;
  const Bytes fresh = encodeAuthenticatedFrame(loadAngulationKey(key_file, "test"), clock.next(), kWorkedExampleFrame);
  plain.sendBytes(fresh);
  plain.sendBytes(fresh);
  ASSERT_TRUE(eventually([&] { return source.linkStatus().counters.frames.replayed == 1; }));
  EXPECT_EQ(collector.count(), 11u);
  std::filesystem::remove(key_file);
}

TEST(UdpAngulationLink, BeyondLoopbackWithAllowAndKeyBinds) {
  const std::string key_file = writePrivateKeyFile("any");
  UdpAngulationConfig config = loopbackConfig();
  config.bind_address = "0.0.0.0";
  config.allow = "127.0.0.1";
  config.key_file = key_file;
  UdpAngulationSource source(config);
  Collector collector(source);
  UdpAngulationSender carm("127.0.0.1", source.boundPort());
  carm.authenticate(loadAngulationKey(key_file, "test"));
  carm.sendSample(workedExampleSample().angulation, 1'000);
  ASSERT_TRUE(collector.waitForCount(1));
  std::filesystem::remove(key_file);
}

}  // namespace
}  // namespace carmd::drivers
