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
  Opening,    // first open: not there yet, or open and no data yet
  Running,    // open and delivering (or accepting) data
  NoSignal,   // open, but nothing arrives (grabber without video, link without frames)
  Lost,       // gone or failed; reopening with backoff
  Reopening,  // reopened after a loss, no data yet
  Closed,     // ended on purpose or by the other side (window closed); not reopened
  Stopped,    // stop() was called; final
};
std::string_view toString(DeviceState state);  // "opening", "running", "no-signal", ...

// What every device reports. Device-specific counters (drops, corrupt frames,
// CRC errors...) stay in the device's own counters struct; these are the ones
// every device has.
struct DeviceStatus {
  std::string device;          // what it is: "/dev/video0", "udp 127.0.0.1:5005", "window :0"
  DeviceState state = DeviceState::Opening;
  std::string reason;          // why it is not Running ("" while it is)
  std::string last_error;      // the newest error or loss reason; kept after the device recovers
  std::uint64_t transitions = 0;  // state changes
  std::uint64_t opens = 0;        // successful opens, the first included
  std::uint64_t reopens = 0;      // successful opens after a loss
  std::uint64_t losses = 0;       // times it went Lost
  std::uint64_t no_signals = 0;   // times it went NoSignal
  std::uint64_t errors = 0;       // failed opens and other errors that do not change the state
  TimeNs t_changed_ns = 0;        // monotonic time of the last state change
};

// The holder: the device's thread sets states, any thread reads a snapshot.
// Once Stopped it stays Stopped (a late set() from the device thread is ignored).
class DeviceStatusCell {
 public:
  explicit DeviceStatusCell(std::string device = {});

  // Changes state with its reason (pass none for Running). Going Lost counts a
  // loss and makes `reason` the last error; going NoSignal counts a no-signal.
  // Setting the same state only updates the reason.
  void set(DeviceState state, std::string reason = {});
  // The device opened: counts an open (a reopen when it was Lost) and goes
  // Opening, or Reopening after a loss, until the device calls set(Running).
  void opened();
  // Counts an error without changing state; it becomes the last error, and the
  // reason unless the device is Running.
  void error(std::string what);
  void setDevice(std::string device);

  DeviceStatus snapshot() const;
  DeviceState state() const;

 private:
  void change(DeviceState state);  // with mutex_ held

  mutable std::mutex mutex_;
  DeviceStatus status_;
};

// Reconnect backoff: the first retry after `initial`, doubling up to `max`;
// reset() after a success. `initial` is at least 1 ms (a retry loop never
// spins) and `max` at least `initial`.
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
