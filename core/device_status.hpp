#pragma once
// One device-state and reconnect kit for every device carmd talks to (V4L2
// capture and output, HID mirror control, the C-arm link, the display): the
// state with its reason and counters as one value, a thread-safe holder the
// device's own thread updates and anyone reads, and one reconnect backoff.
// summary.json, the status API and metrics all report DeviceStatus the same way.
#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>
#include <string_view>

#include "core/time.hpp"

namespace carmd {

enum class DeviceState : std::uint8_t {
  Opening,    // not yet open (first open, or enumerating for a device that is not there yet)
  Running,    // open and delivering (or accepting) data
  NoSignal,   // open, but nothing arrives (grabber without video, link without samples)
  Lost,       // gone or failed; reopening with backoff
  Reopening,  // a reopen is being tried now
  Closed,     // ended on purpose or by the other side (window closed); not reopened
  Stopped,    // stop() was called
};
std::string_view toString(DeviceState state);  // "opening", "running", "no-signal", ...

// What every device reports. Device-specific counters (drops, corrupt frames,
// CRC errors...) stay in the device's own counters struct; these are the ones
// every device has.
struct DeviceStatus {
  std::string device;          // what it is: "/dev/video0", "udp 127.0.0.1:5005", "window :0"
  DeviceState state = DeviceState::Opening;
  std::string reason;          // why it is not Running ("" while it is); the last error otherwise
  std::uint64_t transitions = 0;  // state changes
  std::uint64_t losses = 0;       // times it went Lost
  std::uint64_t reopens = 0;      // successful reopens after a loss
  std::uint64_t errors = 0;       // errors counted by the device (each also sets `reason`)
  TimeNs t_changed_ns = 0;        // monotonic time of the last state change
};

// The holder: the device's thread sets states, any thread reads a snapshot.
class DeviceStatusCell {
 public:
  explicit DeviceStatusCell(std::string device = {});

  // Changes state; `reason` is kept (pass "" for Running). Going Lost counts a
  // loss, Lost/Reopening -> Running a reopen. Setting the same state only updates the reason.
  void set(DeviceState state, std::string reason = {});
  // Counts an error without changing state.
  void error(std::string reason);
  void setDevice(std::string device);

  DeviceStatus snapshot() const;
  DeviceState state() const;

 private:
  mutable std::mutex mutex_;
  DeviceStatus status_;
};

// Reconnect backoff: the first retry after `initial`, doubling up to `max`;
// reset() after a success.
struct BackoffOptions {
  std::chrono::milliseconds initial{100};
  std::chrono::milliseconds max{2000};
};

class Backoff {
 public:
  explicit Backoff(BackoffOptions options = {});
  // The delay before the next try, and doubles the one after.
  std::chrono::milliseconds next();
  // When the next try is due from `now_ns` (calls next()).
  TimeNs dueFrom(TimeNs now_ns);
  void reset();
  std::chrono::milliseconds current() const { return current_; }

 private:
  BackoffOptions options_;
  std::chrono::milliseconds current_;
};

}  // namespace carmd
