#pragma once
// The PACS send queue: one JSON file per job in a directory, so it survives a
// restart. A job names a recording and the files to C-STORE (made by
// exportRecording when queued); it is marked sent only after every C-STORE
// succeeded, and nothing of the recording is deleted. A failed attempt is retried
// with exponential backoff (the next attempt's wall-clock time is in the job).
// Several processes may work one queue: each job is locked (flock) while sent.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <filesystem>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "drivers/pacs_net.hpp"

namespace carmd::drivers {

struct PacsJob {
  std::string id;
  std::filesystem::path recording;
  std::vector<std::filesystem::path> files;
  std::string pacs;         // AET@HOST:PORT
  std::string calling_aet;
  std::string state = "pending";  // "pending", "sent", or "failed" (its files are gone: never retried)
  int attempts = 0;
  std::int64_t created_ms = 0, next_attempt_ms = 0, sent_ms = 0;  // Unix time
  std::string last_error;
  std::vector<std::string> sop_instance_uids;  // stored, once sent
};

struct PacsRetry {
  double initial_s = 10.0;
  double max_s = 600.0;
};

class PacsQueue {
 public:
  // Creates the directory when missing (InputError when it cannot be).
  PacsQueue(std::filesystem::path dir, PacsRetry retry, int timeout_s);

  // Queues the recording (converted now: exportRecording) for `peer`; a recording
  // already pending for the same PACS is not queued twice. Returns the job.
  PacsJob enqueue(const std::filesystem::path& recording, bool raw, const PacsPeer& peer,
                  const std::string& calling_aet);
  std::vector<PacsJob> jobs() const;  // oldest first
  std::size_t pending() const;

  // One attempt at every pending job that is due (all of them with `ignore_backoff`);
  // returns the number still pending. Never throws for a failed send: the job keeps
  // the error and its next attempt.
  std::size_t processDue(bool ignore_backoff = false);
  // When the next pending job is due (nullopt: none pending).
  std::optional<std::chrono::system_clock::time_point> nextDue() const;

  const std::filesystem::path& dir() const { return dir_; }

 private:
  void save(const PacsJob& job) const;
  bool attempt(PacsJob& job);

  std::filesystem::path dir_;
  PacsRetry retry_;
  int timeout_s_;
};

// Works the queue on a thread until destroyed: sends what is due, sleeps until the
// next job is due or wake() is called.
class PacsQueueWorker {
 public:
  explicit PacsQueueWorker(PacsQueue& queue);
  ~PacsQueueWorker();
  PacsQueueWorker(const PacsQueueWorker&) = delete;
  PacsQueueWorker& operator=(const PacsQueueWorker&) = delete;
  void wake();

 private:
  void run();
  PacsQueue& queue_;
  std::mutex mutex_;
  std::condition_variable cv_;
  bool stop_ = false, woken_ = false;
  std::thread thread_;  // last: started once the rest is ready
};

}  // namespace carmd::drivers
