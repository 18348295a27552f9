#pragma once
// Writes the black-box recording (the format: daemon/raw_format.hpp) while a run goes
// on. The sources hand over what came in on their own threads (frame(), angulation(),
// input()); the loop hands over the room's requests it applied (control()). One worker
// thread writes everything, in arrival order, so no source waits for the disk: in real
// time a frame that finds raw_queue_frames frames still queued is dropped and counted
// (step mode waits instead: virtual time does not run away). Disk use is bounded by
// raw_max_mb: past it, or when a write fails (the disk full), the recording stops with
// its error as the device state and the run goes on; what it could not keep is counted.
#include <Eigen/Core>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "core/device_status.hpp"
#include "core/image.hpp"
#include "core/worker.hpp"
#include "daemon/config.hpp"
#include "daemon/line_file.hpp"
#include "daemon/raw_format.hpp"

namespace carmd {
namespace drivers {
class VideoWriter;
}

// What the manifest says of the run.
struct RawRecordingStart {
  Config config;                // as the pipeline runs it (the mode's own detector, bits...)
  std::vector<std::pair<std::string, Detector>> planes;  // "A" (and "B") with their detectors
  TimeNs origin_ns = 0;         // the pacer's time zero
  bool step = false;
  Eigen::Matrix4d machine_pose = Eigen::Matrix4d::Identity();  // the world's stored pose
  nlohmann::json source;        // the mode ("simulator", "devices", "replay") and what it read
  std::optional<std::string> model_path, volume_path;  // absent: the simulator's phantom
};

struct RawRecordCounters {
  std::vector<std::uint64_t> frames;          // per plane: frames on disk (and indexed)
  std::vector<std::uint64_t> frames_dropped;  // per plane: the queue was full (real time)
  std::vector<std::uint64_t> frames_lost;     // per plane: not written (the disk limit, a write error)
  std::vector<std::uint64_t> samples;         // per plane: angulation samples written
  std::uint64_t inputs = 0, controls = 0;     // lines written
  std::uint64_t lines_lost = 0;               // lines not written (queue full, disk)
  std::uint64_t bytes = 0;                    // on disk
};

namespace detail {
// What the recorder's worker writes: a frame into its plane's video, or a line.
struct RawFrameItem {
  std::size_t plane = 0;
  Frame frame;
};
struct RawLineItem {
  int file = 0;  // which of the JSON-lines files
  std::string line;
};
}  // namespace detail

class RawRecorder {
 public:
  // Throws RecorderRefused for a DIR holding a raw recording (unless `overwrite`) or
  // one that cannot be created. Touches nothing.
  static void checkTarget(const std::filesystem::path& dir, bool overwrite);
  // Creates DIR (refused like --record's: an existing recording without --overwrite)
  // and writes manifest.json and config.toml. Throws RecorderRefused / RecorderError.
  RawRecorder(std::filesystem::path dir, bool overwrite, const RawRecordingStart& start, const RecordOptions& options);
  ~RawRecorder();
  RawRecorder(const RawRecorder&) = delete;
  RawRecorder& operator=(const RawRecorder&) = delete;

  void frame(std::size_t plane, const Frame& frame);
  void angulation(std::size_t plane, const Timed<Angulation>& sample);
  void input(const MirrorInput& event);
  void control(const RecordedControl& applied);
  // Step mode: the loop's turn at virtual time t (the replay steps the same way).
  void step(TimeNs t_ns);
  // Writes what is queued, closes the videos, then end.json.
  void finish();

  RawRecordCounters counters() const;
  nlohmann::json countersJson() const;
  DeviceStatus status() const { return cell_.snapshot(); }
  const std::filesystem::path& dir() const { return dir_; }

 private:
  using FrameItem = detail::RawFrameItem;
  using LineItem = detail::RawLineItem;
  using Item = std::variant<FrameItem, LineItem>;
  struct Plane;
  void write(Item& item);
  void writeFrame(FrameItem& item);
  void frameDone();  // a queued frame was written or given up
  bool appendLine(int file, const std::string& line);
  bool withinLimit(std::uint64_t more);
  void lose(const std::string& why);
  void submitLine(int file, std::string line);

  std::filesystem::path dir_;
  RecordOptions options_;
  bool step_ = false;
  TimeNs origin_ns_ = 0;
  std::vector<std::unique_ptr<Plane>> planes_;
  std::vector<LineFile> lines_;  // planes' indexes and angulation, inputs, control, steps
  int inputs_file_ = 0, control_file_ = 0, steps_file_ = -1;
  std::mutex queue_mutex_;  // step mode waits on it for room for a frame
  std::condition_variable queue_cv_;
  std::size_t frames_queued_ = 0;  // under queue_mutex_
  std::atomic<bool> stopped_writing_{false};  // the limit or an error: nothing more is written
  DeviceStatusCell cell_;
  mutable std::mutex mutex_;
  RawRecordCounters counters_;
  Worker<Item> worker_;  // last: stopped before the rest goes
};

}  // namespace carmd
