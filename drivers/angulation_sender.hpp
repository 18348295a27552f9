#pragma once
// The C-arm side of the angulation link (docs/angulation-protocol.md): frames
// samples and heartbeats onto a serial line or UDP, and streams a trajectory at a
// rate. What tests, the simulator (`carmd sim angulation`) and the VM rig use to
// stand in for a C-arm.
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <stop_token>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/time.hpp"
#include "drivers/angulation_auth.hpp"
#include "drivers/angulation_protocol.hpp"

namespace carmd::drivers {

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
  // From now on samples and heartbeats go out authenticated (an envelope with an
  // HMAC-SHA256 tag, docs/angulation-protocol.md), numbered by the wall clock.
  void authenticate(AngulationKey key) { key_ = std::move(key); }

 protected:
  AngulationSender() = default;

 private:
  void sendFrame(const std::vector<std::uint8_t>& frame);

  std::uint32_t sequence_ = 0;
  std::optional<AngulationKey> key_;
  AuthSequenceClock auth_clock_;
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
