#pragma once
// The C-arm angulation link (docs/angulation-protocol.md): readers that turn the
// wire protocol arriving on a serial line or UDP into carmd's Source of timed
// angulation, with the health the overlay shows (stale -> not live), and the
// sending side for tests, the simulator and the VM rig.
//
// Timed<Angulation>::t_ns is the host monotonic time at which the C-arm says the
// values were valid: its own timestamp mapped onto the host clock by a
// CarmClockMapper. Samples that are out of range or flagged not valid never come
// out of next(); they only show in the counters and the health.
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <stop_token>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/mailbox.hpp"
#include "core/options.hpp"
#include "core/source.hpp"
#include "core/time.hpp"
#include "drivers/angulation_protocol.hpp"

namespace carmd::drivers {

// ---- Clock mapping ---------------------------------------------------------

struct ClockMappingConfig {
  // How fast the two clocks may drift apart: the offset estimate rises by this much
  // per host second, so a C-arm clock running slow is followed too.
  double max_drift_ppm = 200.0;
  // An observed offset this far from the estimate is a clock jump (C-arm clock set,
  // C-arm rebooted) or a long reader stall: the estimate is re-seeded.
  TimeNs jump_threshold_ns = 250 * kNsPerMs;
};

// Maps the C-arm's timestamps onto the host monotonic clock: the offset is the
// running minimum of (host receive time - C-arm time), i.e. the least-delayed
// message defines it. Mapped times never lie after their receive time and never
// decrease (two frames read together may map to the same time when the offset
// moves down between them). Not thread-safe (the reader thread owns it).
class CarmClockMapper {
 public:
  explicit CarmClockMapper(ClockMappingConfig config = {});
  // Host monotonic time at which the C-arm time `carm_time_us` was; `host_receive_ns`
  // is when the message carrying it arrived.
  TimeNs map(std::uint64_t carm_time_us, TimeNs host_receive_ns);
  // Forget the estimate (a new connection: the C-arm may have restarted).
  void reset();
  std::uint64_t jumps() const { return jumps_; }  // re-seeds caused by a clock jump
  // Current estimate of host - C-arm time, ns (empty before the first message).
  std::optional<TimeNs> offsetNs() const;

 private:
  ClockMappingConfig config_;
  bool seeded_ = false;
  std::uint64_t offset_ = 0;  // host_ns - carm_ns, modulo 2^64 (the C-arm epoch is arbitrary)
  std::uint64_t last_carm_ns_ = 0;
  TimeNs last_receive_ns_ = 0;
  std::uint64_t jumps_ = 0;
};

// ---- Health and counters ---------------------------------------------------

enum class LinkHealth {
  Lost,        // the device is not open (absent, unplugged, failed); reopening with backoff
  Stale,       // open, but no usable sample within stale_after_ns: geometry is not live
  Receiving,   // a usable sample arrived within stale_after_ns: geometry is live
  OutOfRange,  // the newest sample (within stale_after_ns) was rejected: out of range or flagged not valid
};
const char* toString(LinkHealth health);  // "lost", "stale", "receiving", "out-of-range"

// The health rule itself (docs/angulation-protocol.md, "Health"), separate so that it
// can be checked without a clock. Times are host receive times.
LinkHealth classifyLinkHealth(bool device_open, std::optional<TimeNs> last_usable_ns,
                              std::optional<TimeNs> last_rejected_ns, TimeNs now_ns, TimeNs stale_after_ns);

struct LinkCounters {
  DeframerCounters frames;            // protocol level: garbage, CRC failures, versions...
  std::uint64_t bytes_received = 0;
  std::uint64_t samples_delivered = 0;  // returned by next()
  std::uint64_t opens = 0;              // successful opens (first and re-opens)
  std::uint64_t open_failures = 0;
  std::uint64_t losses = 0;             // times an open device went away
  std::uint64_t clock_jumps = 0;
  std::uint64_t datagrams = 0;          // UDP only
  std::uint64_t truncated_datagrams = 0;  // UDP only: larger than the receive buffer
};

struct LinkStatus {
  LinkHealth health = LinkHealth::Lost;
  LinkCounters counters;
  std::optional<TimeNs> last_usable_receive_ns;  // host receive time of the newest usable sample
  std::optional<TimeNs> last_heartbeat_receive_ns;
  std::optional<CarmHeartbeat> last_heartbeat;
  std::optional<TimeNs> clock_offset_ns;  // host - C-arm, the mapper's estimate
  std::string last_problem;  // newest open/read error or rejection reason, for the operator
};

// Settings both links share.
struct AngulationLinkOptions {
  TimeNs stale_after_ns = 200 * kNsPerMs;  // no usable sample for this long: not live
  // The longest a poll waits; stop() wakes it at once regardless (an eventfd).
  TimeNs poll_interval_ns = 100 * kNsPerMs;
  AngulationLimits limits;
  ClockMappingConfig clock;
};

// ---- Readers ---------------------------------------------------------------

// What the daemon holds whatever the transport: samples plus the link's health.
class AngulationLinkSource : public Source<Timed<Angulation>> {
 public:
  virtual LinkHealth health() const = 0;
  virtual LinkStatus status() const = 0;
  bool isLive() const { return health() == LinkHealth::Receiving; }  // geometry may be shown as live
};

struct SerialAngulationConfig {
  std::string device_path;  // /dev/ttyUSB0, or better a stable /dev/serial/by-id/... link
  int baud = 115200;        // 8N1, raw, no flow control
  TimeNs reopen_initial_ns = 100 * kNsPerMs;  // backoff after a loss or failed open, doubling...
  TimeNs reopen_max_ns = 2 * kNsPerS;         // ...up to this
  AngulationLinkOptions link;

  // The configured port ([input.serial]).
  template <class V>
  void visitFields(V& v) {
    v.field("device", device_path, "better a stable /dev/serial/by-id/... link");
    v.field("baud", baud, "8N1 raw", Range{1200, 4000000});
  }
};

// Reads the protocol from a serial device (USB-serial adapter, pty). Opens on
// construction if it can; an absent or vanished device is the Lost state, not an
// error: it is reopened with backoff from next(). Throws std::invalid_argument for a
// baud rate termios does not know. next() runs on one thread; stop(), health() and
// status() may be called from any thread. Destroy only once next() has returned.
class SerialAngulationSource final : public AngulationLinkSource {
 public:
  explicit SerialAngulationSource(SerialAngulationConfig config);
  ~SerialAngulationSource() override;
  SerialAngulationSource(const SerialAngulationSource&) = delete;
  SerialAngulationSource& operator=(const SerialAngulationSource&) = delete;

  std::string name() const override;  // "carm-serial:<path>"
  std::optional<Timed<Angulation>> next() override;
  void stop() override;

  LinkHealth health() const override;
  LinkStatus status() const override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

struct UdpAngulationConfig {
  std::string bind_address = "0.0.0.0";  // IPv4 dotted quad
  std::uint16_t port = 0;                // 0: an ephemeral port (see boundPort())
  AngulationLinkOptions link;

  // The configured socket ([input.udp]).
  template <class V>
  void visitFields(V& v) {
    v.field("bind", bind_address, "");
    v.field("port", port, "", Range{1, 65535});
  }
};

// Reads the protocol from UDP datagrams (one or more whole frames per datagram; a
// frame never spans datagrams). Binds on construction and throws std::system_error
// if it cannot. UDP has no connection: silence shows as Stale; Lost only if the
// socket itself fails. Threading as SerialAngulationSource.
class UdpAngulationSource final : public AngulationLinkSource {
 public:
  explicit UdpAngulationSource(UdpAngulationConfig config);
  ~UdpAngulationSource() override;
  UdpAngulationSource(const UdpAngulationSource&) = delete;
  UdpAngulationSource& operator=(const UdpAngulationSource&) = delete;

  std::string name() const override;  // "carm-udp:<address>:<port>"
  std::optional<Timed<Angulation>> next() override;
  void stop() override;

  std::uint16_t boundPort() const;
  LinkHealth health() const override;
  LinkStatus status() const override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// ---- Senders ---------------------------------------------------------------

// The C-arm side: frames samples and heartbeats, numbering every frame 0, 1, 2...
// Not thread-safe. Send failures throw std::system_error.
class AngulationSender {
 public:
  virtual ~AngulationSender() = default;
  AngulationSender(const AngulationSender&) = delete;
  AngulationSender& operator=(const AngulationSender&) = delete;

  void sendSample(const Angulation& angulation, std::uint64_t carm_time_us, bool valid = true);
  void sendHeartbeat(std::uint64_t carm_time_us, std::uint16_t status = angulation_wire::kStatusGeometryAvailable);
  // Bytes exactly as given: an encoded frame, or noise for fault tests. One UDP datagram.
  virtual void sendBytes(std::span<const std::uint8_t> bytes) = 0;
  std::uint32_t nextSequence() const { return sequence_; }

 protected:
  AngulationSender() = default;

 private:
  std::uint32_t sequence_ = 0;
};

enum class FdOwnership { Borrowed, Owned };

// Writes frames to a file descriptor: a serial tty, the master side of a pty.
class FdAngulationSender final : public AngulationSender {
 public:
  // Borrowed: the caller keeps `fd` open for the sender's lifetime and closes it.
  FdAngulationSender(int fd, FdOwnership ownership);
  // Opens a serial device raw, 8N1 at `baud`, and owns it; throws std::system_error.
  static std::unique_ptr<FdAngulationSender> openSerial(const std::string& device_path, int baud);
  ~FdAngulationSender() override;

  void sendBytes(std::span<const std::uint8_t> bytes) override;  // whole, or throws

 private:
  int fd_;
  FdOwnership ownership_;
};

// Sends each frame as one UDP datagram to host:port (IPv4 dotted quad). A receiver
// that is not listening yet is not an error (the datagram is lost, as UDP is).
class UdpAngulationSender final : public AngulationSender {
 public:
  UdpAngulationSender(const std::string& host, std::uint16_t port);
  ~UdpAngulationSender() override;

  void sendBytes(std::span<const std::uint8_t> bytes) override;

 private:
  int socket_;
};

// ---- Streaming a trajectory at a rate --------------------------------------

struct TrajectoryStreamOptions {
  double rate_hz = 60.0;
  std::uint64_t max_samples = 0;  // 0: until stopped (callable) or the vector's end
  // What the sender's "C-arm clock" reads at sample 0; sample k is stamped
  // carm_clock_start_us + k * period. Any epoch: the receiver maps it.
  std::uint64_t carm_clock_start_us = 1'000'000;
  TimeNs heartbeat_interval_ns = 0;  // > 0: a heartbeat between samples this often
};

// The trajectory as a function of time since the stream started (ns), e.g.
// [&](TimeNs t) { return simTrajectory.at(t * 1e-9); }.
using AngulationTrajectoryFn = std::function<Angulation(TimeNs since_start_ns)>;

// Sends sample k at start + k * period (monotonic clock, no catch-up skipping) until
// max_samples, or `stop` is requested (returns promptly). Returns the samples sent.
// Send errors propagate (std::system_error).
std::uint64_t streamTrajectory(AngulationSender& sender, const AngulationTrajectoryFn& trajectory,
                               const TrajectoryStreamOptions& options, std::stop_token stop = {});
// The samples in order at the rate, then returns.
std::uint64_t streamTrajectory(AngulationSender& sender, const std::vector<Angulation>& samples,
                               const TrajectoryStreamOptions& options, std::stop_token stop = {});

}  // namespace carmd::drivers
