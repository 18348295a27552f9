#pragma once
// The systemd service-manager protocol (sd_notify, libsystemd) as the frame loop
// speaks it: READY=1 once the first frame is out, STATUS= a one-line state when it
// changes (at most once a second), WATCHDOG=1 from the loop itself, so a hung
// frame loop stops the pings and systemd restarts the service (WatchdogSec=), and
// STOPPING=1 on the way out. Outside systemd (no NOTIFY_SOCKET) every call is a
// no-op costing one branch, and the frame loop never formats a status.
#include <cstdint>
#include <string>

#include "core/time.hpp"

namespace carmd {

class ServiceNotifier {
 public:
  // Reads NOTIFY_SOCKET and WATCHDOG_USEC / WATCHDOG_PID from the environment.
  ServiceNotifier();

  bool active() const { return active_; }

  // One turn of the frame loop, with or without a frame (no signal is a handled
  // state): pings the watchdog at least every half interval.
  void loopAlive(TimeNs now_ns);
  // Whether a frame out now would send a status (READY=1 with the first; then at
  // most once a second): the caller formats `status` for frameOut only then.
  bool statusDue(TimeNs now_ns) const { return active_ && (!ready_ || now_ns - last_status_ns_ >= kNsPerS); }
  // A frame went out (call when statusDue): the first sends READY=1 with `status`,
  // later ones STATUS= when it changed.
  void frameOut(TimeNs now_ns, const std::string& status);
  void stopping(const std::string& status);

 private:
  void send(const std::string& message);

  bool active_ = false;
  std::uint64_t watchdog_usec_ = 0;
  bool ready_ = false;
  TimeNs last_ping_ns_ = 0;
  TimeNs last_status_ns_ = 0;
  std::string last_status_;
};

}  // namespace carmd
