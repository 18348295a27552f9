#pragma once
// Long work says what it is doing (loading a volume, the global pose search, a
// benchmark): a Progress names its task and reports how much of it is done; the
// process's sinks show it (a bar with percentage and time left on a terminal, one
// JSON line per step otherwise: daemon/progress_printer; the web page through
// the run's status). While work lasts, a Progress reports at least once a second
// even when a single step is long, so nothing is silent for more than that.
// With no sink installed (libraries in tests) reporting costs a branch.
#include <chrono>
#include <condition_variable>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

namespace carmd {

struct ProgressUpdate {
  std::string task;
  double fraction = 0.0;        // 0..1
  std::optional<double> eta_s;  // time left, once some of the work is done
  double elapsed_s = 0.0;
  std::string detail;  // the step now
  bool done = false;
};

using ProgressSink = std::function<void(const ProgressUpdate&)>;

// Adds a sink for every Progress of the process; returns its handle for removal.
// Sinks run on the reporting thread or the heartbeat's and must be quick.
int addProgressSink(ProgressSink sink);
void removeProgressSink(int handle);

class Progress {
 public:
  // `total` steps make the whole task.
  Progress(std::string task, double total);
  ~Progress();  // reports done
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;

  // `done` of the total steps are done; `detail` names the step now ("" keeps it).
  void set(double done, std::string detail = {});
  void advance(double steps = 1.0, std::string detail = {});
  void finish();

 private:
  ProgressUpdate updateLocked() const;
  void emit(bool force);

  std::string task_;
  double total_;
  double done_ = 0.0;
  std::string detail_;
  bool finished_ = false;
  std::chrono::steady_clock::time_point start_, last_emit_;
  mutable std::mutex mutex_;
  std::condition_variable_any cv_;
  std::jthread heartbeat_;
};

}  // namespace carmd
