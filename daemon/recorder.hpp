#pragma once
// Writes a run to disk: DIR/frames/NNNNNN.png, DIR/frames.jsonl and, at the end,
// DIR/summary.json. A writer thread does the encoding so the frame path never
// waits on the disk; its queue is bounded, and when full the frame path waits
// rather than lose a recorded frame.
#include <filesystem>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>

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

class Recorder {
 public:
  // Throws RecorderRefused for a directory that already holds a recording (unless
  // `overwrite`) or cannot be created. Touches nothing: call it before any work.
  static void checkTarget(const std::filesystem::path& dir, bool overwrite);
  // Checks the target again, then creates it (replacing an old run if `overwrite`).
  Recorder(std::filesystem::path dir, bool overwrite);
  ~Recorder();
  Recorder(const Recorder&) = delete;
  Recorder& operator=(const Recorder&) = delete;

  // Names the frame's PNG in its record, then queues both.
  void write(cv::Mat bgr, FrameRecord record);
  // Waits for every queued frame, then writes summary.json (atomically).
  void finish(const nlohmann::json& summary);
  std::uint64_t written() const;
  const std::filesystem::path& dir() const { return dir_; }

 private:
  struct Item {
    cv::Mat bgr;
    FrameRecord record;
  };
  void encode(Item& item, std::uint64_t index);
  std::string error() const;

  std::filesystem::path dir_;
  std::ofstream jsonl_;  // the worker thread's
  mutable std::mutex mutex_;
  std::uint64_t written_ = 0;
  std::string error_;
  Worker<Item> worker_;  // last: stopped (its queue finished) before the rest goes
};

}  // namespace carmd
