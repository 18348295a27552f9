#pragma once
// Logs to journald when systemd started carmd with its stderr on the journal
// (JOURNAL_STREAM names stderr's device and inode): one entry per line with
// PRIORITY from the spdlog level and, for device state changes, the structured
// fields CARMD_DEVICE, CARMD_ROLE, CARMD_STATE and CARMD_ERROR
// (`journalctl -u carmd CARMD_STATE=lost`). Otherwise the log stays on stderr.
#include <spdlog/sinks/sink.h>

#include <memory>
#include <string>

#include "core/device_status.hpp"

namespace carmd {

// Whether stderr is the journal stream systemd connected (sd_journal_stream_fd's contract).
bool stderrIsJournal();

// The sink main() installs when stderrIsJournal().
std::shared_ptr<spdlog::sinks::sink> makeJournalSink();

// One line for a device's new state ("device capture /dev/video0: lost (ENODEV ...)"):
// info while opening, running or stopped, warn otherwise; on the journal with the
// structured fields above.
void logDeviceState(const std::string& role, const DeviceStatus& status);

}  // namespace carmd
