#pragma once
// What GET /api/status and GET /metrics answer, from one snapshot of the run
// (daemon/live_status.hpp): the status as JSON (docs/http-api.md lists its
// fields), the metrics in Prometheus' text exposition format 0.0.4.
#include <nlohmann/json.hpp>
#include <string>

#include "daemon/igtl_feed.hpp"
#include "daemon/live_status.hpp"
#include "daemon/preview.hpp"

namespace carmd {

extern const char* const kCarmdVersion;

struct StatusInputs {
  LiveSnapshot run;
  nlohmann::json devices;  // LiveStatus::devices()
  std::vector<std::pair<std::string, DeviceStatus>> device_states;
  PreviewCounters preview;
  IgtlStats igtl;
  TimeNs now_ns = 0;
};

nlohmann::json statusJson(const StatusInputs& in);
std::string metricsText(const StatusInputs& in);

}  // namespace carmd
