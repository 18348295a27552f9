#include "daemon/service_notifier.hpp"

#include <spdlog/spdlog.h>
#include <systemd/sd-daemon.h>

#include <cstdlib>

namespace carmd {

ServiceNotifier::ServiceNotifier() {
  const char* socket = std::getenv("NOTIFY_SOCKET");
  active_ = socket != nullptr && *socket != '\0';
  std::uint64_t usec = 0;
  // > 0: enabled for this process (WATCHDOG_PID, when set, names it).
  if (active_ && sd_watchdog_enabled(0, &usec) > 0) watchdog_usec_ = usec;
}

void ServiceNotifier::send(const std::string& message) {
  if (const int r = sd_notify(0, message.c_str()); r < 0) spdlog::warn("sd_notify failed: error {}", -r);
}

void ServiceNotifier::loopAlive(TimeNs now_ns) {
  if (watchdog_usec_ == 0) return;
  if (now_ns - last_ping_ns_ < static_cast<TimeNs>(watchdog_usec_) * 1000 / 2) return;
  last_ping_ns_ = now_ns;
  send("WATCHDOG=1");
}

void ServiceNotifier::frameOut(TimeNs now_ns, const std::string& status) {
  if (!statusDue(now_ns) || (ready_ && status == last_status_)) return;
  const bool first = !ready_;
  ready_ = true;
  last_status_ = status;
  last_status_ns_ = now_ns;
  send((first ? "READY=1\nSTATUS=" : "STATUS=") + status);
}

void ServiceNotifier::stopping(const std::string& status) {
  if (active_) send("STOPPING=1\nSTATUS=" + status);
}

}  // namespace carmd
