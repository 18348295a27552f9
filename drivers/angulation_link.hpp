#pragma once
// The C-arm angulation link (docs/angulation-protocol.md): readers that turn the
// wire protocol arriving on a serial line or UDP into carmd's Source of timed
// angulation, with the device's state (DeviceStatus: open, lost, no signal...) and
// the geometry's health the overlay shows (stale -> not live). The sending side is
// drivers/angulation_sender.hpp, the clock mapping drivers/angulation_clock.hpp.
//
// Timed<Angulation>::t_ns is the host monotonic time at which the C-arm says the
// values were valid: its own timestamp mapped onto the host clock by a
// CarmClockMapper. Samples that are out of range or flagged not valid never come
// out of next(); they only show in the counters and the health.
#include <cstdint>
#include <memory>
#include <optional>
#include <string>

#include "core/device_status.hpp"
#include "core/geometry.hpp"
#include "core/mailbox.hpp"
#include "core/options.hpp"
#include "core/source.hpp"
#include "core/time.hpp"
#include "drivers/angulation_clock.hpp"
#include "drivers/angulation_protocol.hpp"

namespace carmd::drivers {

// ---- Health and counters ---------------------------------------------------

// The geometry's health, for the overlay. Lost follows the device (not open); the
// rest is data quality: whether usable samples arrive. The device's own state
// (DeviceStatus) says Running while any valid frame arrives, heartbeats included,
// and NoSignal after no_signal_after_ns without one.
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

// Opens, losses and failed opens are the device's (DeviceStatus).
struct LinkCounters {
  DeframerCounters frames;            // protocol level: garbage, CRC failures, versions...
  std::uint64_t bytes_received = 0;
  std::uint64_t samples_delivered = 0;  // returned by next()
  std::uint64_t clock_jumps = 0;
  std::uint64_t datagrams = 0;          // UDP only
  std::uint64_t truncated_datagrams = 0;  // UDP only: larger than the receive buffer
  std::uint64_t unknown_senders = 0;      // UDP only: datagrams from an address not allowed, dropped unread
};

struct LinkStatus {
  LinkHealth health = LinkHealth::Lost;
  LinkCounters counters;
  std::optional<TimeNs> last_usable_receive_ns;  // host receive time of the newest usable sample
  std::optional<TimeNs> last_heartbeat_receive_ns;
  std::optional<CarmHeartbeat> last_heartbeat;
  std::optional<TimeNs> clock_offset_ns;  // host - C-arm, the mapper's estimate
  std::string last_rejection;  // why the newest rejected sample was refused (open/read errors: DeviceStatus)
};

// Settings both links share.
struct AngulationLinkOptions {
  TimeNs stale_after_ns = 200 * kNsPerMs;  // no usable sample for this long: not live
  // No valid frame at all (sample, rejected sample or heartbeat) for this long: the
  // device is NoSignal. Longer than a heartbeat interval (about 1 s).
  TimeNs no_signal_after_ns = 2 * kNsPerS;
  // The longest a poll waits; stop() wakes it at once regardless (an eventfd).
  TimeNs poll_interval_ns = 100 * kNsPerMs;
  AngulationLimits limits;
  ClockMappingConfig clock;
  AngulationAuthPolicy auth;  // a key: only authenticated frames are used
};

// ---- Readers ---------------------------------------------------------------

// What the daemon holds whatever the transport: samples, the device's state and
// the link's health. status() and the state in it are kept by the thread in next().
// The reader loop is one (Impl); the transports below differ only in how they open,
// read and fail. next() runs on one thread; stop(), status(), health() and
// linkStatus() may be called from any thread. Destroy only once next() has returned.
class AngulationLinkSource : public Source<Timed<Angulation>> {
 public:
  ~AngulationLinkSource() override;
  AngulationLinkSource(const AngulationLinkSource&) = delete;
  AngulationLinkSource& operator=(const AngulationLinkSource&) = delete;

  std::string name() const override;  // "carm-serial:<path>", "carm-udp:<address>:<port>"
  std::optional<Timed<Angulation>> next() override;
  void stop() override;

  DeviceStatus status() const;
  LinkHealth health() const;
  LinkStatus linkStatus() const;
  bool isLive() const { return health() == LinkHealth::Receiving; }  // geometry may be shown as live

  struct Impl;  // the reader loop over a transport (angulation_link.cpp)

 protected:
  explicit AngulationLinkSource(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

struct SerialAngulationConfig {
  std::string device_path;  // /dev/ttyUSB0, or better a stable /dev/serial/by-id/... link
  int baud = 115200;        // 8N1, raw, no flow control
  BackoffOptions reopen_backoff;  // after a loss or failed open; reset once frames flow again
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
// baud rate termios does not know.
class SerialAngulationSource final : public AngulationLinkSource {
 public:
  explicit SerialAngulationSource(SerialAngulationConfig config);
};

struct UdpAngulationConfig {
  std::string bind_address = "127.0.0.1";  // IPv4 dotted quad
  std::uint16_t port = 0;                  // 0: an ephemeral port (see boundPort())
  // Senders allowed: IPv4 addresses or networks ("10.1.2.3, 10.1.4.0/24"); "": any
  // (only with a loopback bind).
  std::string allow;
  std::string key_file;  // the HMAC-SHA256 key (hex, a 0600 file); "": frames are not authenticated
  double max_skew_ms = 2000.0;  // authenticated frames: the sender's clock this close to ours; 0: unchecked
  AngulationLinkOptions link;  // link.auth is set from key_file and max_skew_ms

  // The configured socket ([input.udp]).
  template <class V>
  void visitFields(V& v) {
    v.field("bind", bind_address, "IPv4 address; beyond loopback only with allow and key_file");
    v.field("port", port, "", Range{1, 65535});
    v.field("allow", allow, "senders allowed: IPv4 addresses or a.b.c.d/n, comma-separated; \"\": any (loopback only)");
    v.field("key_file", key_file, "HMAC-SHA256 key, hex in a 0600 file: only authenticated frames are used; \"\": none");
    v.field("max_skew_ms", max_skew_ms, "authenticated frames older or newer than this by our clock are refused; 0: unchecked",
            Range{0, 3'600'000});
  }
};

// Reads the protocol from UDP datagrams (one or more whole frames per datagram; a
// frame never spans datagrams). Binds on construction and throws std::system_error
// if it cannot; std::invalid_argument (a bad address or allow list, a bind beyond
// loopback without allow and key_file) or std::runtime_error (the key file) for a
// configuration it must not run with. UDP has no connection: silence shows as Stale
// (and NoSignal); Lost only if the socket itself fails.
class UdpAngulationSource final : public AngulationLinkSource {
 public:
  explicit UdpAngulationSource(UdpAngulationConfig config);
  std::uint16_t boundPort() const;
};

}  // namespace carmd::drivers
