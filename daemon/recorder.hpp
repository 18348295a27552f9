#pragma once
// Writes a run to disk: DIR/frames/NNNNNN.png, DIR/frames.jsonl and, at the end,
// DIR/summary.json. A writer thread does the encoding so the frame path never
// waits on the disk; its queue is bounded, and when full the frame path waits
// rather than lose a recorded frame. A write that fails (the disk full) is a state,
// not the end of the run: the recording is Lost, the frame is counted as not
// recorded (its line is never left half-written), and the next frame tries again.
#include <filesystem>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>

#include "core/device_status.hpp"
#include "daemon/line_file.hpp"
#include "daemon/record_options.hpp"
#include "core/worker.hpp"

#include "daemon/frame_record.hpp"
#include "core/error.hpp"

namespace carmd {

// The recording directory was refused (already holds a run, cannot be created): bad input.
class RecorderRefused : public InputError {
 public:
  explicit RecorderRefused(const std::string& what) : InputError(what, "record") {}
};

// Writing the recording failed mid-run (disk full, I/O error): a runtime failure.
class RecorderError : public RuntimeFailure {
 public:
  explicit RecorderError(const std::string& what) : RuntimeFailure(what, "record") {}
};

// What reached the disk. produced = recorded + unrecorded, always.
struct RecordCounters {
  std::uint64_t recorded = 0;    // records (lines of frames.jsonl) written
  std::uint64_t unrecorded = 0;  // frames whose record could not be written
  std::uint64_t pngs = 0;        // PNGs written
  std::uint64_t png_failures = 0;  // PNGs that could not be written (their record says png "")
};

class Recorder {
 public:
  // Throws RecorderRefused for a directory that already holds a recording (unless
  // `overwrite`) or cannot be created. Touches nothing: call it before any work.
  static void checkTarget(const std::filesystem::path& dir, bool overwrite);
  // Checks the target again, then creates it (replacing an old run if `overwrite`).
  Recorder(std::filesystem::path dir, bool overwrite, RecordOptions options = {});
  ~Recorder();
  Recorder(const Recorder&) = delete;
  Recorder& operator=(const Recorder&) = delete;

  // Names the frame's PNG in its record, then queues both.
  void write(cv::Mat bgr, FrameRecord record);
  // Waits for every queued frame, then writes summary.json (atomically) with the
  // recording's counters added as "recording". Throws RecorderError if it cannot.
  void finish(nlohmann::json summary);
  std::uint64_t written() const;  // records written
  RecordCounters counters() const;
  // The counters as the device report and summary.json's "recording" show them.
  nlohmann::json countersJson() const;
  DeviceStatus status() const { return cell_.snapshot(); }
  const std::filesystem::path& dir() const { return dir_; }

 private:
  struct Item {
    cv::Mat bgr;
    FrameRecord record;
  };
  void encode(Item& item, std::uint64_t index);

  std::filesystem::path dir_;
  RecordOptions options_;
  LineFile jsonl_;  // frames.jsonl, the worker thread's
  DeviceStatusCell cell_;
  mutable std::mutex mutex_;
  RecordCounters counters_;
  Worker<Item> worker_;  // last: stopped (its queue finished) before the rest goes
};

}  // namespace carmd
