// Hardware-in-the-loop: the C-arm angulation link over a real (emulated) 16550 UART.
//
// tests/vm/run-hil.sh gives the guest a second serial port (/dev/ttyS1; ttyS0 stays the
// console) whose other end is a Unix socket on the host, served by the feeder built from
// this same file (CARMD_HIL_ANGULATION_FEEDER: carmd_hil_angulation_feeder). The feeder
// is carmd's own C-arm side: FdAngulationSender + streamTrajectory, paced at 100 Hz on the
// host clock, with garbage, a CRC-corrupted frame and an out-of-range sample injected at
// fixed places. The guest test asks for a burst by writing a command line into ttyS1
// (the same port, guest -> host), reads it with SerialAngulationSource exactly as the
// daemon would, and checks order, values, counters against the deframer run over the
// same bytes, and that the link goes stale when the feed stops.
//
// Why a live feeder rather than a pre-recorded file behind a chardev file backend: the
// stale check needs the feed to stop *while the source watches*, and pacing needs the host
// clock; a file backend delivers everything at guest boot, before the test even opens
// the port (and the source drops what came before its open: tcflush). The command
// handshake also means nothing is lost to a port nobody has opened yet.
//
// Outside the VM, or when the rig started no feeder, the guest tests skip saying why.
#include <fcntl.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <limits>
#include <span>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/time.hpp"
#include "drivers/angulation_link.hpp"
#include "drivers/angulation_sender.hpp"
#include "drivers/angulation_protocol.hpp"

using namespace carmd;
using namespace carmd::drivers;
using Bytes = std::vector<std::uint8_t>;

// ---- the feed both sides agree on --------------------------------------------------------
namespace hilfeed {

constexpr double kRateHz = 100.0;  // 84-byte frames: 8.4 kB/s, 73 % of a 115200-baud line
constexpr int kBaud = 115200;      // the 16550's divisor 1 (1.8432 MHz / 16)
// Sample indices k run over both bursts: A is 0..149, B is 150..189.
constexpr std::size_t kBurstACount = 150;
constexpr std::size_t kBurstBCount = 40;
constexpr std::size_t kGarbageBefore = 30;     // noise on the line just before frame 30
constexpr std::size_t kCorruptFrame = 50;      // one payload bit flipped: the CRC fails, sample lost
constexpr std::size_t kOutOfRangeSample = 60;  // secondary 95 deg: CRC-valid, rejected
constexpr std::uint64_t kBurstACarmStartUs = 1'000'000;
constexpr std::uint64_t kBurstBCarmStartUs = 61'000'000;  // the C-arm clock ran on meanwhile
constexpr TimeNs kBurstBHeartbeatNs = 100 * kNsPerMs;    // burst B carries heartbeats too

// Noise (no sync byte), then a sync with an absurd length field (a bad header), then noise.
const Bytes kGarbage = {0x00, 0xFF, 0x13, 0x37, 0x42, 0x10, 0x20, 0x30, 0xA5, 0x5A, 0x01,
                        0x00, 0x01, 0x00, 0xFF, 0xFF, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06};

const char* const kCommandA = "carmd-feed A";  // new sender (sequence 0), burst A
const char* const kCommandB = "carmd-feed B";  // the same sender goes on, burst B

// Exact binary fractions, so that values survive the wire bit for bit.
Angulation sampleAt(std::size_t k) {
  const double kd = static_cast<double>(k);
  Angulation a;
  a.primary_deg = -40.0 + 0.25 * kd;
  a.secondary_deg = k == kOutOfRangeSample ? 95.0 : 10.0 - 0.125 * kd;
  a.sid_mm = 1000.0 + 0.5 * kd;
  a.sod_mm = 750.0 - 0.25 * kd;
  a.table_mm = Eigen::Vector3d(kd, -2.0, 0.5 * kd);
  a.moving = k >= 100 && k < 120;
  return a;
}

// The sample index a delivered value carries, or -1.
long indexOf(const Angulation& a) {
  const double k = (a.primary_deg + 40.0) / 0.25;
  if (!(k >= 0.0) || k != std::floor(k)) return -1;
  return static_cast<long>(k);
}

// carmd's sender with the faults injected at fixed frame numbers (0 = the first frame of
// burst A; burst A carries samples only, so frame k is sample k there).
class FaultySender final : public AngulationSender {
 public:
  explicit FaultySender(std::function<void(std::span<const std::uint8_t>)> sink) : sink_(std::move(sink)) {}
  void sendBytes(std::span<const std::uint8_t> bytes) override {
    const std::size_t frame = frames_++;
    if (frame == kGarbageBefore) sink_(kGarbage);
    if (frame == kCorruptFrame) {
      Bytes bad(bytes.begin(), bytes.end());
      bad[angulation_wire::kHeaderBytes + 20] ^= 0x40;  // a bit of secondary_deg
      sink_(bad);
      return;
    }
    sink_(bytes);
  }

 private:
  std::function<void(std::span<const std::uint8_t>)> sink_;
  std::size_t frames_ = 0;
};

struct Burst {
  std::size_t first;
  std::size_t count;
  std::uint64_t carm_start_us;
  TimeNs heartbeat_ns;
};
constexpr Burst kBurstA{0, kBurstACount, kBurstACarmStartUs, 0};
constexpr Burst kBurstB{kBurstACount, kBurstBCount, kBurstBCarmStartUs, kBurstBHeartbeatNs};

TrajectoryStreamOptions optionsFor(const Burst& b) {
  TrajectoryStreamOptions o;
  o.rate_hz = kRateHz;
  o.carm_clock_start_us = b.carm_start_us;
  o.heartbeat_interval_ns = b.heartbeat_ns;
  return o;
}

std::vector<Angulation> samplesOf(const Burst& b) {
  std::vector<Angulation> out;
  for (std::size_t k = b.first; k < b.first + b.count; ++k) out.push_back(sampleAt(k));
  return out;
}

// The feeder: paced by streamTrajectory on the host clock.
std::uint64_t streamBurst(FaultySender& sender, const Burst& b) {
  return streamTrajectory(sender, samplesOf(b), optionsFor(b));
}

// The same frames without the waiting (streamTrajectory's schedule: sample j at j * period,
// a heartbeat every heartbeat_ns before the sample due after it, C-arm time = start + due).
void emitBurstAtOnce(FaultySender& sender, const Burst& b) {
  const TimeNs period = periodFromRateNs(kRateHz);
  const auto carmUs = [&](TimeNs t) { return b.carm_start_us + static_cast<std::uint64_t>(t / 1000); };
  TimeNs next_heartbeat = b.heartbeat_ns > 0 ? b.heartbeat_ns : std::numeric_limits<TimeNs>::max();
  const auto samples = samplesOf(b);
  for (std::size_t j = 0; j < samples.size(); ++j) {
    const TimeNs due = static_cast<TimeNs>(j) * period;
    for (; next_heartbeat < due; next_heartbeat += b.heartbeat_ns) sender.sendHeartbeat(carmUs(next_heartbeat));
    sender.sendSample(samples[j], carmUs(due));
  }
}

// What the feeder sends for bursts A then B, byte for byte, and what a deframer makes of it.
struct ExpectedFeed {
  Bytes wire_a, wire_b;
  DeframerCounters after_a, after_b;
};
inline ExpectedFeed expectedFeed() {
  ExpectedFeed e;
  Bytes* into = &e.wire_a;
  FaultySender offline([&](std::span<const std::uint8_t> b) { into->insert(into->end(), b.begin(), b.end()); });
  emitBurstAtOnce(offline, kBurstA);
  into = &e.wire_b;
  emitBurstAtOnce(offline, kBurstB);
  AngulationDeframer reference;
  reference.feed(e.wire_a);
  e.after_a = reference.counters();
  reference.feed(e.wire_b);
  e.after_b = reference.counters();
  return e;
}

}  // namespace hilfeed

#ifdef CARMD_HIL_ANGULATION_FEEDER
// ---- the host side: carmd_hil_angulation_feeder ------------------------------------------
//
// usage: carmd_hil_angulation_feeder --socket PATH [--timeout SECONDS]
// Listens on the Unix socket PATH (qemu's `-chardev socket,path=PATH` connects to it),
// then serves command lines from the guest until qemu hangs up or the timeout passes:
//   "carmd-feed A": a new sender (sequence 0), burst A (150 samples, faults injected)
//   "carmd-feed B": the same sender, burst B (40 samples + heartbeats)
// Exit 0 on hang-up, 1 on errors, 2 on usage. Logs one line per event on stderr.
#include <chrono>
#include <memory>
#include <system_error>

namespace {

double secondsSince(TimeNs t0) { return static_cast<double>(monotonicNowNs() - t0) * 1e-9; }

void say(const std::string& line) {
  std::fprintf(stderr, "angulation-feeder: %s\n", line.c_str());
  std::fflush(stderr);
}

int usage() {
  std::fprintf(stderr, "usage: carmd_hil_angulation_feeder --socket PATH [--timeout SECONDS]\n");
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  std::string path;
  double timeout_s = 900.0;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "--socket" && i + 1 < argc) {
      path = argv[++i];
    } else if (arg == "--timeout" && i + 1 < argc) {
      timeout_s = std::atof(argv[++i]);
    } else {
      return usage();
    }
  }
  if (path.empty() || timeout_s <= 0) return usage();
  const TimeNs t0 = monotonicNowNs();
  const TimeNs deadline = t0 + static_cast<TimeNs>(timeout_s * 1e9);
  const auto msLeft = [&] {
    return static_cast<int>(std::clamp<TimeNs>((deadline - monotonicNowNs()) / kNsPerMs, 0, 1000));
  };

  sockaddr_un address{};
  address.sun_family = AF_UNIX;
  if (path.size() >= sizeof address.sun_path) {
    say("socket path too long: " + path);
    return 1;
  }
  std::memcpy(address.sun_path, path.c_str(), path.size() + 1);
  const int listener = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  ::unlink(path.c_str());
  if (listener < 0 || ::bind(listener, reinterpret_cast<const sockaddr*>(&address), sizeof address) != 0 ||
      ::listen(listener, 1) != 0) {
    say("cannot listen on " + path + ": " + std::strerror(errno));
    return 1;
  }
  say("listening on " + path);

  int conn = -1;
  while (conn < 0) {
    if (monotonicNowNs() >= deadline) {
      say("nobody connected within the timeout");
      return 1;
    }
    pollfd p{listener, POLLIN, 0};
    if (::poll(&p, 1, msLeft()) > 0) conn = ::accept4(listener, nullptr, nullptr, SOCK_CLOEXEC | SOCK_NONBLOCK);
  }
  ::close(listener);
  ::unlink(path.c_str());
  say("qemu connected after " + std::to_string(secondsSince(t0)) + " s");

  // Blocking writes would hang on a guest that stopped reading; FdAngulationSender waits
  // up to 1 s for room on a non-blocking fd and then throws.
  const auto sink = [conn](std::span<const std::uint8_t> bytes) {
    FdAngulationSender(conn, FdOwnership::Borrowed).sendBytes(bytes);
  };
  std::unique_ptr<hilfeed::FaultySender> sender;
  std::string line;
  int rc = 0;
  for (;;) {
    if (monotonicNowNs() >= deadline) {
      say("timeout");
      rc = 1;
      break;
    }
    pollfd p{conn, POLLIN, 0};
    if (::poll(&p, 1, msLeft()) <= 0) continue;
    char buffer[256];
    const ssize_t n = ::read(conn, buffer, sizeof buffer);
    if (n == 0) {
      say("qemu hung up after " + std::to_string(secondsSince(t0)) + " s");
      break;
    }
    if (n < 0) {
      if (errno == EINTR || errno == EAGAIN) continue;
      say(std::string("read: ") + std::strerror(errno));
      rc = 1;
      break;
    }
    for (ssize_t i = 0; i < n; ++i) {
      const char c = buffer[i];
      if (c != '\n') {
        if (c != '\r' && line.size() < 200) line.push_back(c);
        continue;
      }
      // Whatever the UART probe or the line left before the command is ignored.
      const bool a = line.find(hilfeed::kCommandA) != std::string::npos;
      const bool b = line.find(hilfeed::kCommandB) != std::string::npos;
      line.clear();
      if (!a && !b) continue;
      if (a || !sender) sender = std::make_unique<hilfeed::FaultySender>(sink);
      const TimeNs t_burst = monotonicNowNs();
      try {
        const std::uint64_t sent = hilfeed::streamBurst(*sender, a ? hilfeed::kBurstA : hilfeed::kBurstB);
        say(std::string("burst ") + (a ? "A" : "B") + ": " + std::to_string(sent) + " samples in " +
            std::to_string(secondsSince(t_burst)) + " s, next sequence " + std::to_string(sender->nextSequence()));
      } catch (const std::exception& e) {
        say(std::string("burst ") + (a ? "A" : "B") + " failed: " + e.what());
        rc = 1;
      }
    }
  }
  ::close(conn);
  return rc;
}

#else  // the guest tests
// ---- the guest side ------------------------------------------------------------------------
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <mutex>
#include <thread>

namespace {

using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

template <class Pred>
bool waitFor(Pred pred, std::chrono::milliseconds timeout) {
  const auto end = Clock::now() + timeout;
  while (!pred()) {
    if (Clock::now() > end) return false;
    std::this_thread::sleep_for(5ms);
  }
  return true;
}

std::string describe(const AngulationLinkSource& source) {
  const LinkStatus s = source.linkStatus();
  const DeviceStatus d = source.status();
  const auto& c = s.counters;
  const auto& f = c.frames;
  return std::string("health ") + toString(s.health) + ", bytes " + std::to_string(c.bytes_received) + ", frames " +
         std::to_string(f.frames) + ", samples " + std::to_string(f.samples) + " (delivered " +
         std::to_string(c.samples_delivered) + "), heartbeats " + std::to_string(f.heartbeats) + ", garbage " +
         std::to_string(f.garbage_bytes) + ", crc " + std::to_string(f.crc_failures) + ", bad headers " +
         std::to_string(f.bad_headers) + ", out of range " + std::to_string(f.out_of_range) + ", missed " +
         std::to_string(f.missed_frames) + ", state " + std::string(toString(d.state)) + ", opens " +
         std::to_string(d.opens) + ", losses " + std::to_string(d.losses) + ", reason '" + d.reason +
         "', last error '" + d.last_error + "', last rejection '" + s.last_rejection + "'";
}

// The rig's /init sets CARMD_HIL_GUEST, and CARMD_HIL_ANGULATION_TTY when run-hil.sh
// connected a feeder to a guest serial port.
class HilAngulation : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!std::getenv("CARMD_HIL_GUEST"))
      GTEST_SKIP() << "not inside the carmd HIL VM (CARMD_HIL_GUEST unset): `ctest -L '^hil$'` boots it "
                      "(tests/vm/run-hil.sh) and runs these there";
    const char* tty = std::getenv("CARMD_HIL_ANGULATION_TTY");
    if (!tty || !*tty)
      GTEST_SKIP() << "the rig connected no angulation feeder to a guest serial port (CARMD_HIL_ANGULATION_TTY "
                      "unset): build carmd_hil_angulation_feeder in the build dir run-hil.sh is given";
    tty_ = tty;
    if (::access(tty_.c_str(), R_OK | W_OK) != 0)
      GTEST_SKIP() << tty_ << ": " << std::strerror(errno) << " (no second 16550 in the guest?)";
  }

  // A second descriptor on the port for the commands to the feeder (guest -> host). Opened
  // before the source, which then makes the port raw and exclusive.
  int openCommandPort() {
    const int fd = ::open(tty_.c_str(), O_WRONLY | O_NOCTTY | O_CLOEXEC);
    if (fd < 0) {
      ADD_FAILURE() << "open " << tty_ << ": " << std::strerror(errno);
      return -1;
    }
    termios tio{};
    if (tcgetattr(fd, &tio) == 0) {
      cfmakeraw(&tio);
      cfsetispeed(&tio, B115200);
      cfsetospeed(&tio, B115200);
      tcsetattr(fd, TCSANOW, &tio);
    }
    return fd;
  }

  static bool command(int fd, const char* text) {
    const std::string line = std::string(text) + "\n";
    return ::write(fd, line.data(), line.size()) == static_cast<ssize_t>(line.size()) && tcdrain(fd) == 0;
  }

  std::string tty_;
};

// Collects a running source's samples on its own thread (as the daemon does), with the
// health the source reported right after each.
struct Collector {
  explicit Collector(SerialAngulationSource& s) : source(s), thread([this] {
    while (auto sample = source.next()) {
      const LinkHealth h = source.health();
      std::lock_guard lock(mutex);
      samples.push_back(*sample);
      healths.push_back(h);
    }
  }) {}
  ~Collector() {
    source.stop();
    thread.join();
  }
  std::size_t count() {
    std::lock_guard lock(mutex);
    return samples.size();
  }

  SerialAngulationSource& source;
  std::mutex mutex;
  std::vector<Timed<Angulation>> samples;
  std::vector<LinkHealth> healths;
  std::thread thread;
};

}  // namespace

// Not a device test: the schedule both sides share injects exactly the faults it means to
// (so the guest test below can compare the source's counters with these). Runs anywhere.
TEST(HilAngulationFeed, ScheduleInjectsTheIntendedFaults) {
  const hilfeed::ExpectedFeed feed = hilfeed::expectedFeed();
  const DeframerCounters& a = feed.after_a;
  EXPECT_EQ(a.samples, hilfeed::kBurstACount - 2) << "one sample corrupted, one out of range";
  EXPECT_EQ(a.frames, hilfeed::kBurstACount - 1);
  EXPECT_EQ(a.crc_failures, 1u);
  EXPECT_EQ(a.bad_headers, 1u);
  EXPECT_EQ(a.out_of_range, 1u);
  EXPECT_EQ(a.missed_frames, 1u) << "the corrupted frame's sequence number";
  EXPECT_GE(a.garbage_bytes, hilfeed::kGarbage.size() + angulation_wire::kSampleFrameBytes);
  EXPECT_EQ(feed.wire_a.size(), hilfeed::kGarbage.size() + hilfeed::kBurstACount * angulation_wire::kSampleFrameBytes);
  const DeframerCounters& b = feed.after_b;
  EXPECT_EQ(b.samples, hilfeed::kBurstACount + hilfeed::kBurstBCount - 2);
  EXPECT_EQ(b.heartbeats, 3u) << "at 100, 200 and 300 ms into burst B";
  EXPECT_EQ(b.missed_frames, 1u) << "burst B continues the sequence";
  EXPECT_EQ(b.crc_failures, 1u);
  EXPECT_EQ(hilfeed::indexOf(hilfeed::sampleAt(123)), 123);
  Angulation foreign;
  foreign.primary_deg = -50.0;
  EXPECT_EQ(hilfeed::indexOf(foreign), -1);
}

// The port the rig added is a 16550 the source can drive: raw 8N1 at the baud rates up
// to the UART's 115200 (divisor 1), no echo, and "stale" (open, nothing received) while
// the feeder has not been asked for anything.
TEST_F(HilAngulation, GuestSerialPortOpensRawAndIsStaleWithoutAFeed) {
  for (const int baud : {9600, 57600, 115200}) {
    SerialAngulationConfig config;
    config.device_path = tty_;
    config.baud = baud;
    SerialAngulationSource source(config);
    const LinkStatus s = source.linkStatus();
    ASSERT_EQ(source.status().opens, 1u) << baud << ": " << describe(source);
    EXPECT_EQ(source.status().errors, 0u);
    EXPECT_EQ(source.status().state, DeviceState::Opening) << describe(source);
    EXPECT_EQ(s.health, LinkHealth::Stale) << describe(source);
    EXPECT_EQ(source.name(), "carm-serial:" + tty_);
    // What the source set, read back from the kernel's tty.
    const int fd = ::open(tty_.c_str(), O_RDONLY | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);  // root: past TIOCEXCL
    ASSERT_GE(fd, 0) << std::strerror(errno);
    termios tio{};
    ASSERT_EQ(tcgetattr(fd, &tio), 0);
    ::close(fd);
    const speed_t want = baud == 9600 ? B9600 : baud == 57600 ? B57600 : B115200;
    EXPECT_EQ(cfgetispeed(&tio), want) << baud;
    EXPECT_EQ(cfgetospeed(&tio), want) << baud;
    EXPECT_EQ(tio.c_cflag & CSIZE, static_cast<tcflag_t>(CS8));
    EXPECT_EQ(tio.c_cflag & (PARENB | CSTOPB | CRTSCTS), 0u);
    EXPECT_EQ(tio.c_lflag & (ICANON | ECHO | ISIG), 0u) << "raw: nothing echoed back to the C-arm";
    EXPECT_EQ(tio.c_iflag & (IXON | IXOFF | ICRNL), 0u);
  }
}

// Burst A (150 samples at 100 Hz with garbage, a bad header, a CRC-corrupted frame and an
// out-of-range sample), silence, burst B (40 samples and heartbeats), silence: every
// usable sample arrives once, in order, bit-exact; the counters equal those of a deframer
// fed the same bytes in one piece; the link is live while fed and stale once the feed stops.
TEST_F(HilAngulation, FeederSamplesArriveInOrderWithFaultsCountedAndGoStale) {
  const hilfeed::ExpectedFeed feed = hilfeed::expectedFeed();
  const Bytes& wire_a = feed.wire_a;
  const Bytes& wire_b = feed.wire_b;
  const DeframerCounters& expected_a = feed.after_a;
  const DeframerCounters& expected = feed.after_b;

  const int cmd = openCommandPort();
  ASSERT_GE(cmd, 0);
  struct Close {
    int fd;
    ~Close() { ::close(fd); }
  } close_cmd{cmd};

  SerialAngulationConfig config;
  config.device_path = tty_;
  config.baud = hilfeed::kBaud;
  SerialAngulationSource source(config);
  ASSERT_EQ(source.status().opens, 1u) << describe(source);
  EXPECT_EQ(source.health(), LinkHealth::Stale);
  const TimeNs stale_after = config.link.stale_after_ns;
  Collector collector(source);

  // ---- burst A
  const auto t_a = Clock::now();
  ASSERT_TRUE(command(cmd, hilfeed::kCommandA)) << std::strerror(errno);
  ASSERT_TRUE(waitFor([&] { return collector.count() >= expected_a.samples; }, 30s))
      << "burst A: " << collector.count() << " of " << expected_a.samples << " samples; " << describe(source);
  const double burst_a_s = std::chrono::duration<double>(Clock::now() - t_a).count();
  // Once the feed stops, no longer live: stale after stale_after_ns without a sample.
  ASSERT_TRUE(waitFor([&] { return source.health() == LinkHealth::Stale; }, 5s)) << describe(source);
  {
    const LinkStatus s = source.linkStatus();
    ASSERT_TRUE(s.last_usable_receive_ns);
    EXPECT_GE(monotonicNowNs() - *s.last_usable_receive_ns, stale_after);
    EXPECT_FALSE(source.isLive());
    EXPECT_EQ(s.counters.frames.samples, expected_a.samples);
    EXPECT_EQ(s.counters.frames.crc_failures, expected_a.crc_failures);
    EXPECT_EQ(s.counters.frames.garbage_bytes, expected_a.garbage_bytes);
    EXPECT_EQ(s.counters.bytes_received, wire_a.size());
    EXPECT_NE(s.last_rejection.find("secondary_deg"), std::string::npos)
        << "the rejected sample says why: " << s.last_rejection;
  }
  std::this_thread::sleep_for(300ms);  // silence stays silence
  EXPECT_EQ(collector.count(), expected_a.samples);
  EXPECT_EQ(source.health(), LinkHealth::Stale);

  // ---- burst B: live again, then stale again
  ASSERT_TRUE(command(cmd, hilfeed::kCommandB)) << std::strerror(errno);
  ASSERT_TRUE(waitFor([&] { return source.health() == LinkHealth::Receiving; }, 10s)) << describe(source);
  ASSERT_TRUE(waitFor([&] { return collector.count() >= expected.samples; }, 30s))
      << "burst B: " << collector.count() << " of " << expected.samples << " samples; " << describe(source);
  ASSERT_TRUE(waitFor([&] { return source.health() == LinkHealth::Stale; }, 5s)) << describe(source);

  // ---- what came out
  const LinkStatus s = source.linkStatus();
  std::vector<Timed<Angulation>> samples;
  std::vector<LinkHealth> healths;
  {
    std::lock_guard lock(collector.mutex);
    samples = collector.samples;
    healths = collector.healths;
  }
  ASSERT_EQ(samples.size(), expected.samples) << describe(source);
  long previous_k = -1;
  std::vector<long> missing;
  std::size_t equal_times = 0;
  for (std::size_t i = 0; i < samples.size(); ++i) {
    const long k = hilfeed::indexOf(samples[i].value);
    ASSERT_GT(k, previous_k) << "sample " << i << " out of order or not one of the feed's";
    for (long gap = previous_k + 1; gap < k; ++gap) missing.push_back(gap);
    previous_k = k;
    const Angulation want = hilfeed::sampleAt(static_cast<std::size_t>(k));
    const Angulation& got = samples[i].value;
    EXPECT_EQ(got.primary_deg, want.primary_deg) << k;
    EXPECT_EQ(got.secondary_deg, want.secondary_deg) << k;
    EXPECT_EQ(got.sid_mm, want.sid_mm) << k;
    EXPECT_EQ(got.sod_mm, want.sod_mm) << k;
    EXPECT_EQ(got.table_mm, want.table_mm) << k;
    EXPECT_EQ(got.moving, want.moving) << k;
    if (i > 0) {
      // Never backwards. Equal happens: frames that arrive in one read, each less delayed
      // than any before (the line catching up after a guest stall), all map to that read's
      // receive time (CarmClockMapper's running minimum).
      EXPECT_GE(samples[i].t_ns, samples[i - 1].t_ns) << "mapped times never go back";
      equal_times += samples[i].t_ns == samples[i - 1].t_ns;
    }
  }
  EXPECT_EQ(previous_k, static_cast<long>(hilfeed::kBurstACount + hilfeed::kBurstBCount - 1));
  EXPECT_EQ(missing, (std::vector<long>{static_cast<long>(hilfeed::kCorruptFrame),
                                        static_cast<long>(hilfeed::kOutOfRangeSample)}));
  // Mapped times keep the C-arm's 10 ms spacing over burst A (the offset estimate only
  // follows the least-delayed frame): 147 periods between its first and last sample,
  // give or take the emulated line's delays.
  {
    const auto last_a = std::find_if(samples.begin(), samples.end(), [](const Timed<Angulation>& t) {
      return hilfeed::indexOf(t.value) == static_cast<long>(hilfeed::kBurstACount - 1);
    });
    ASSERT_NE(last_a, samples.end());
    const double span_s = static_cast<double>(last_a->t_ns - samples.front().t_ns) * 1e-9;
    EXPECT_GT(span_s, 1.2) << "burst A spans 1.49 s of C-arm time";
    EXPECT_LT(span_s, 3.0);
  }
  // Live while fed (the one out-of-range sample may show as out-of-range right after it).
  const auto receiving = std::count(healths.begin(), healths.end(), LinkHealth::Receiving);
  const auto out_of_range = std::count(healths.begin(), healths.end(), LinkHealth::OutOfRange);
  EXPECT_EQ(static_cast<std::size_t>(receiving + out_of_range), healths.size());
  EXPECT_GE(static_cast<double>(receiving), 0.9 * static_cast<double>(healths.size()))
      << "a sample popped more than stale_after_ns after its read shows stale: rare, a stalled guest";

  // Counters: the same as the reference deframer's over the same bytes.
  const DeframerCounters& got = s.counters.frames;
  EXPECT_EQ(got.frames, expected.frames);
  EXPECT_EQ(got.samples, expected.samples);
  EXPECT_EQ(got.heartbeats, expected.heartbeats);
  EXPECT_EQ(got.out_of_range, expected.out_of_range);
  EXPECT_EQ(got.flagged_invalid, 0u);
  EXPECT_EQ(got.garbage_bytes, expected.garbage_bytes);
  EXPECT_EQ(got.crc_failures, expected.crc_failures);
  EXPECT_EQ(got.bad_headers, expected.bad_headers);
  EXPECT_EQ(got.unknown_versions + got.unknown_types + got.malformed, 0u);
  EXPECT_EQ(got.missed_frames, expected.missed_frames);
  EXPECT_EQ(s.counters.bytes_received, wire_a.size() + wire_b.size()) << "the UART lost or added no byte";
  EXPECT_EQ(s.counters.samples_delivered, expected.samples);
  EXPECT_EQ(source.status().opens, 1u);
  EXPECT_EQ(source.status().losses, 0u);
  ASSERT_TRUE(s.last_heartbeat);
  EXPECT_EQ(s.last_heartbeat->status, angulation_wire::kStatusGeometryAvailable);
  std::printf("[ info ] burst A arrived in %.2f s; %zu samples mapped to the time of the one before; %s\n",
              burst_a_s, equal_times, describe(source).c_str());
}

#endif  // CARMD_HIL_ANGULATION_FEEDER
