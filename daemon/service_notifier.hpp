#pragma once
// The systemd service-manager protocol (sd_notify, libsystemd) as the frame loop
// speaks it: READY=1 once the first frame is out, STATUS= a one-line state when it
// changes (at most once a second), WATCHDOG=1 from the loop itself, so a hung
// frame loop stops the pings and systemd restarts the service (WatchdogSec=), and
// STOPPING=1 on the way out. Outside systemd (no NOTIFY_SOCKET) every call is a
// no-op costing one branch.
#include <cstdint>
#include <string>

#include "core/time.hpp"

namespace carmd {

class ServiceNotifier {
 public:
  // Reads NOTIFY_SOCKET and WATCHDOG_USEC / WATCHDOG_PID from the environment.
  ServiceNotifier();

  bool active() const { return active_; }
  // The watchdog interval systemd asked for (0: none).
  std::uint64_t watchdogUsec() const { return watchdog_usec_; }

  // One turn of the frame loop, with or without a frame (no signal is a handled
  // state): pings the watchdog at least every half interval.
  void loopAlive(TimeNs now_ns);
  // A frame went out: the first sends READY=1 with `status`.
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
