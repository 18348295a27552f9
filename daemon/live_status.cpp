#include "daemon/live_status.hpp"

#include <algorithm>

namespace carmd {

void Histogram::add(double value_ms) {
  const auto at = std::lower_bound(kBoundsMs.begin(), kBoundsMs.end(), value_ms);  // first bound >= value
  ++counts[static_cast<std::size_t>(at - kBoundsMs.begin())];
  sum += value_ms;
  ++count;
}

LiveStatus::LiveStatus() { s_.t_process_start_ns = monotonicNowNs(); }

void LiveStatus::runStarted(std::vector<std::string> plane_names, const std::vector<DeviceReport>* devices,
                            bool tracking) {
  std::lock_guard lock(mutex_);
  s_.phase = "running";
  s_.planes.clear();
  for (std::string& name : plane_names) {
    s_.planes.emplace_back();
    s_.planes.back().name = std::move(name);
  }
  s_.tracking = tracking;
  s_.tracker = {};
  devices_ = devices;
}

void LiveStatus::frameOut(std::size_t plane, const FrameRecord& record, const PlaneCounters& counters) {
  const double latency_ms = static_cast<double>(record.t_output_ns - record.t_capture_ns) / kNsPerMs;
  std::lock_guard lock(mutex_);
  if (plane >= s_.planes.size()) return;
  PlaneSnapshot& p = s_.planes[plane];
  // A mailbox drop is counted before the gap it makes is seen: the source's share
  // (gaps less mailbox drops) may dip for a frame; a counter never goes down.
  const std::uint64_t at_source = std::max(p.counters.dropped_at_source, counters.dropped_at_source);
  p.counters = counters;
  p.counters.dropped_at_source = at_source;
  p.last = record;
  p.latency_ms.add(latency_ms);
  if (record.layer.gl && record.layer.current) p.render_ms.add(record.layer.render_ms);
  p.recent_latency_ms.push_back(latency_ms);
  p.recent_out_ns.push_back(record.t_output_ns);
  if (p.recent_latency_ms.size() > kRecent) p.recent_latency_ms.pop_front();
  if (p.recent_out_ns.size() > kRecent) p.recent_out_ns.pop_front();
}

void LiveStatus::trackerStats(const TrackerStats& stats) {
  std::lock_guard lock(mutex_);
  s_.tracker = stats;
}

void LiveStatus::inputs(std::uint64_t mirror_inputs, std::uint64_t mirror_commands) {
  std::lock_guard lock(mutex_);
  s_.mirror_inputs = mirror_inputs;
  s_.mirror_commands = mirror_commands;
}

void LiveStatus::runEnded() {
  std::lock_guard lock(mutex_);
  s_.phase = "stopped";
  devices_ = nullptr;
}

void LiveStatus::progress(const ProgressUpdate& p) {
  std::lock_guard lock(mutex_);
  s_.progress = p;
}

LiveSnapshot LiveStatus::snapshot() const {
  std::lock_guard lock(mutex_);
  return s_;
}

nlohmann::json LiveStatus::devices() const {
  std::lock_guard lock(mutex_);
  return devices_ ? devicesJson(*devices_) : nlohmann::json::object();
}

std::vector<std::pair<std::string, DeviceStatus>> LiveStatus::deviceStates() const {
  std::lock_guard lock(mutex_);
  std::vector<std::pair<std::string, DeviceStatus>> out;
  if (devices_)
    for (const DeviceReport& d : *devices_) out.emplace_back(d.role, d.status());
  return out;
}

double framesPerSecond(const PlaneSnapshot& plane) {
  const auto& t = plane.recent_out_ns;
  if (t.size() < 2) return 0.0;
  // Over the last two seconds at most: the rate now, not the run's mean.
  const TimeNs newest = t.back();
  auto first = std::lower_bound(t.begin(), t.end(), newest - 2 * kNsPerS);
  if (t.end() - first < 2) first = t.end() - 2;
  const double span_s = static_cast<double>(newest - *first) / kNsPerS;
  return span_s > 0 ? static_cast<double>(t.end() - first - 1) / span_s : 0.0;
}

}  // namespace carmd
