#include "daemon/journal.hpp"

#include <spdlog/sinks/base_sink.h>
#include <spdlog/spdlog.h>
#include <sys/stat.h>
#include <syslog.h>
#include <unistd.h>
#include <systemd/sd-journal.h>

#include <cstdio>
#include <cstdlib>
#include <mutex>

namespace carmd {
namespace {

// The fields of the line being logged on this thread (spdlog's logger is
// synchronous: the sink runs inside the logging call).
struct DeviceFields {
  const std::string* role = nullptr;
  const DeviceStatus* status = nullptr;
};
thread_local DeviceFields t_fields;

int priorityOf(spdlog::level::level_enum level) {
  switch (level) {
    case spdlog::level::trace:
    case spdlog::level::debug: return LOG_DEBUG;
    case spdlog::level::info: return LOG_INFO;
    case spdlog::level::warn: return LOG_WARNING;
    case spdlog::level::err: return LOG_ERR;
    case spdlog::level::critical: return LOG_CRIT;
    default: return LOG_INFO;
  }
}

class JournalSink final : public spdlog::sinks::base_sink<std::mutex> {
 protected:
  void sink_it_(const spdlog::details::log_msg& msg) override {
    const std::string text(msg.payload.data(), msg.payload.size());
    const int priority = priorityOf(msg.level);
    if (t_fields.status) {
      const DeviceStatus& s = *t_fields.status;
      sd_journal_send("MESSAGE=%s", text.c_str(), "PRIORITY=%d", priority, "SYSLOG_IDENTIFIER=carmd",
                      "CARMD_ROLE=%s", t_fields.role->c_str(), "CARMD_DEVICE=%s", s.device.c_str(),
                      "CARMD_STATE=%s", std::string(toString(s.state)).c_str(), "CARMD_ERROR=%s",
                      s.reason.c_str(), nullptr);
    } else {
      sd_journal_send("MESSAGE=%s", text.c_str(), "PRIORITY=%d", priority, "SYSLOG_IDENTIFIER=carmd", nullptr);
    }
  }
  void flush_() override {}
};

}  // namespace

bool stderrIsJournal() {
  const char* stream = std::getenv("JOURNAL_STREAM");
  if (!stream) return false;
  unsigned long long dev = 0, ino = 0;
  if (std::sscanf(stream, "%llu:%llu", &dev, &ino) != 2) return false;
  struct stat st {};
  if (fstat(STDERR_FILENO, &st) != 0) return false;
  return static_cast<unsigned long long>(st.st_dev) == dev && static_cast<unsigned long long>(st.st_ino) == ino;
}

std::shared_ptr<spdlog::sinks::sink> makeJournalSink() { return std::make_shared<JournalSink>(); }

void logDeviceState(const std::string& role, const DeviceStatus& status) {
  t_fields = {&role, &status};
  const bool fine = status.state == DeviceState::Running || status.state == DeviceState::Stopped ||
                    status.state == DeviceState::Opening;
  const std::string why = status.reason.empty() ? std::string() : " (" + status.reason + ")";
  if (fine) {
    spdlog::info("device {} {}: {}{}", role, status.device, toString(status.state), why);
  } else {
    spdlog::warn("device {} {}: {}{}", role, status.device, toString(status.state), why);
  }
  t_fields = {};
}

}  // namespace carmd
