#pragma once
// What a running carmd shows the room: the frame loop publishes a snapshot as
// each frame leaves (the frame's record, the plane's counters, the latency
// histogram), long work publishes its progress, and surfaces (the HTTP API, its
// web page and metrics) read copies. Publishing is a short copy under one mutex;
// a reader never holds the loop up for longer than that copy.
#include <array>
#include <cstdint>
#include <deque>
#include <functional>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/progress.hpp"
#include "core/time.hpp"
#include "daemon/frame_record.hpp"
#include "daemon/pipeline_builder.hpp"
#include "registration/tracker.hpp"

namespace carmd {

// Counts of values in fixed buckets (Prometheus' cumulative form is made when
// printed): capture -> output latency and 3D layer render time, in ms.
struct Histogram {
  static constexpr std::array<double, 12> kBoundsMs{2, 5, 10, 20, 33, 50, 75, 100, 150, 200, 500, 1000};
  std::array<std::uint64_t, kBoundsMs.size() + 1> counts{};  // the last: above every bound
  double sum = 0.0;
  std::uint64_t count = 0;
  void add(double value_ms);
};

// What one plane's loop has counted so far.
struct PlaneCounters {
  std::uint64_t frames_in = 0, frames_out = 0;
  std::uint64_t dropped_mailbox = 0, dropped_at_source = 0;
  std::uint64_t live = 0, stale = 0, hidden = 0;
};

struct PlaneSnapshot {
  std::string name;  // "A", "B"
  PlaneCounters counters;
  std::optional<FrameRecord> last;  // the newest frame out
  Histogram latency_ms, render_ms;
  std::deque<double> recent_latency_ms;  // the newest kRecent frames'
  std::deque<TimeNs> recent_out_ns;      // when they left
};

struct LiveSnapshot {
  TimeNs t_process_start_ns = 0;
  std::string phase = "starting";  // "starting", "running", "stopped"
  std::vector<PlaneSnapshot> planes;
  bool tracking = false;
  TrackerStats tracker;
  std::uint64_t mirror_inputs = 0, mirror_commands = 0;
  std::optional<ProgressUpdate> progress;  // the newest long work's
};

class LiveStatus {
 public:
  static constexpr std::size_t kRecent = 600;

  LiveStatus();

  // The frame loop. `devices` stays readable (under the mutex) until runEnded().
  void runStarted(std::vector<std::string> plane_names, const std::vector<DeviceReport>* devices, bool tracking);
  // A frame left plane `plane`; its latency (ms) is the record's output - capture time.
  void frameOut(std::size_t plane, const FrameRecord& record, const PlaneCounters& counters);
  void trackerStats(const TrackerStats& stats);
  void inputs(std::uint64_t mirror_inputs, std::uint64_t mirror_commands);
  void runEnded();

  // Long work.
  void progress(const ProgressUpdate& p);

  // Readers.
  LiveSnapshot snapshot() const;
  // Every device's state, reason and counters (devicesJson's form); {} when no run.
  nlohmann::json devices() const;
  // Every device's role and state (for metrics).
  std::vector<std::pair<std::string, DeviceStatus>> deviceStates() const;

 private:
  mutable std::mutex mutex_;
  LiveSnapshot s_;
  const std::vector<DeviceReport>* devices_ = nullptr;
};

// Frames per second over the recent output times (0 with fewer than two).
double framesPerSecond(const PlaneSnapshot& plane);

}  // namespace carmd
