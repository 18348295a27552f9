#pragma once
// [pacs]: sending finished recordings to the PACS (daemon/pacs_command.hpp, docs/pacs.md).
#include <string>

#include "core/options.hpp"

namespace carmd {

struct PacsOptions {
  bool enabled = false;
  std::string pacs;                 // AET@HOST:PORT
  std::string calling_aet = "CARMD";
  bool send_raw = false;            // also the replayed DICOM run, as it is
  // Empty: $STATE_DIRECTORY/pacs-queue under systemd, else
  // $XDG_STATE_HOME/carmd/pacs-queue (~/.local/state).
  std::string queue_dir;
  double retry_initial_s = 10.0;
  double retry_max_s = 600.0;
  int timeout_s = 30;

  template <class V>
  void visitFields(V& v) {
    v.field("enabled", enabled,
            "queue every finished recording (run/replay --record) and send it to `pacs` in the background");
    v.field("pacs", pacs, "the PACS: \"AET@HOST:PORT\"");
    v.field("calling_aet", calling_aet, "carmd's own AE title towards the PACS");
    v.field("send_raw", send_raw, "also send the replayed DICOM run (recordings of a replay only)");
    v.field("queue_dir", queue_dir,
            "the send queue (one JSON file per job); \"\": $STATE_DIRECTORY/pacs-queue, "
            "else ~/.local/state/carmd/pacs-queue");
    v.field("retry_initial_s", retry_initial_s, "first retry after a failed send; doubles each time",
            Range{0.1, 86400});
    v.field("retry_max_s", retry_max_s, "longest wait between retries", Range{0.1, 86400});
    v.field("timeout_s", timeout_s, "connect, association and DIMSE timeout", Range{1, 3600});
  }
};

}  // namespace carmd
