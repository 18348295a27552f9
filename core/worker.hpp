#pragma once
// One worker thread that takes requests from other threads, the shape every
// background service of carmd has (the 3D layer renderer, the registration
// tracker, the display's present thread, the V4L2 output's writer, the
// recorder's encoder):
//  - NewestWins: one waiting slot; a newer request replaces a waiting one
//    (counted as superseded), so a slow worker never stalls the frame path;
//  - BoundedFifo: every request is handled, in order; submit() waits while
//    `capacity` are queued (the recorder must not lose a frame).
// Each request gets a version (1, 2, ...). The worker publishes the newest
// result with the version it answers; a caller may wait for a version or a
// newer one (step mode: deterministic), bounded by a timeout and ended by
// stop(). An idle tick lets a device poll or retry while no request comes.
// One mutex and one condition variable guard everything, every state change
// is made under the mutex and followed by notify_all: no wake-up is lost.
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <exception>
#include <functional>
#include <mutex>
#include <optional>
#include <thread>
#include <utility>
#include <variant>

namespace carmd {

enum class WorkerQueue { NewestWins, BoundedFifo };

struct WorkerOptions {
  WorkerQueue queue = WorkerQueue::NewestWins;
  std::size_t capacity = 1;                  // BoundedFifo: queued requests before submit() waits
  std::chrono::nanoseconds idle_tick{0};     // > 0: tick() also runs after this long without a request
  std::chrono::nanoseconds min_interval{0};  // > 0: the next request is taken this long after the last
                                             // finished; newer ones replace it meanwhile (NewestWins)
};

struct WorkerCounters {
  std::uint64_t submitted = 0;   // requests accepted (each got a version)
  std::uint64_t superseded = 0;  // replaced (NewestWins) or discarded before the worker took them
  std::uint64_t answered = 0;    // requests the worker finished
  std::uint64_t version = 0;           // the newest version handed out
  std::uint64_t answered_version = 0;  // the newest version answered
  std::uint64_t waiting_submits = 0;   // BoundedFifo: submit() calls waiting for room now
};

template <class Request, class Result = std::monostate>
class Worker {
 public:
  struct Hooks {
    std::function<void()> begin{};  // on the thread, first; may throw: start() rethrows it
    // Handles one request; a result replaces the published one, nullopt keeps it
    // (a failure). Either way the version counts as answered. Must not throw.
    std::function<std::optional<Result>(Request&, std::uint64_t version)> handle{};
    // On each wake-up: before each request (true) and on each idle tick (false).
    std::function<void(bool request_follows)> tick{};
    std::function<void()> end{};   // on the thread, last (not after a begin that threw)
  };

  explicit Worker(WorkerOptions options = {}, std::optional<Result> initial = std::nullopt)
      : options_(options), latest_(std::move(initial)) {}
  ~Worker() { stop(); }
  Worker(const Worker&) = delete;
  Worker& operator=(const Worker&) = delete;

  // Starts the thread and waits until `begin` ran; rethrows what it threw (the
  // thread is joined by then, the worker stopped).
  void start(Hooks hooks) {
    hooks_ = std::move(hooks);
    thread_ = std::thread([this] { run(); });
    std::unique_lock lock(mutex_);
    cv_.wait(lock, [&] { return started_; });
    if (begin_error_) {
      lock.unlock();
      thread_.join();
      std::rethrow_exception(begin_error_);
    }
  }

  // Returns the request's version, or 0 when stopped (nothing was queued).
  std::uint64_t submit(Request request) {
    return submitWith([&](Request& slot) { slot = std::move(request); });
  }
  // BoundedFifo: queues the request only if there is room now; 0 when full or
  // stopped (nothing queued, nothing waited for: a source that must never block).
  std::uint64_t trySubmit(Request request) {
    std::unique_lock lock(mutex_);
    if (stopping_ || (options_.queue == WorkerQueue::BoundedFifo && fifo_.size() >= options_.capacity)) return 0;
    return enqueueLocked([&](Request& slot) { slot = std::move(request); });
  }
  // As submit, filling the waiting slot in place: `fill(Request&)` may reuse the
  // buffers of the request it replaces (NewestWins).
  template <class Fill>
  std::uint64_t submitWith(Fill&& fill) {
    std::unique_lock lock(mutex_);
    if (options_.queue == WorkerQueue::BoundedFifo && fifo_.size() >= options_.capacity && !stopping_) {
      ++counters_.waiting_submits;
      cv_.notify_all();  // for whoever watches waiting_submits
      cv_.wait(lock, [&] { return fifo_.size() < options_.capacity || stopping_; });
      --counters_.waiting_submits;
    }
    if (stopping_) return 0;
    return enqueueLocked(fill);
  }

 private:
  template <class Fill>
  std::uint64_t enqueueLocked(Fill&& fill) {
    const std::uint64_t version = ++counters_.version;
    ++counters_.submitted;
    if (options_.queue == WorkerQueue::BoundedFifo) {
      fifo_.emplace_back();  // built in place: nothing half-initialised is moved
      fifo_.back().second = version;
      fill(fifo_.back().first);
    } else {
      if (slot_version_) ++counters_.superseded;
      fill(slot_);
      slot_version_ = version;
    }
    cv_.notify_all();
    return version;
  }

 public:
  // Drops the requests still waiting (counted as superseded); how many.
  std::size_t discardPending() {
    std::lock_guard lock(mutex_);
    std::size_t n = fifo_.size() + (slot_version_ ? 1 : 0);
    fifo_.clear();
    slot_version_ = 0;
    counters_.superseded += n;
    cv_.notify_all();
    return n;
  }

  std::optional<Result> latest() const {
    std::lock_guard lock(mutex_);
    return latest_;
  }

  // True once `version` or a newer one was answered; false on timeout or stop.
  bool waitFor(std::uint64_t version, std::chrono::nanoseconds timeout) const {
    std::unique_lock lock(mutex_);
    cv_.wait_for(lock, timeout, [&] { return counters_.answered_version >= version || stopping_; });
    return counters_.answered_version >= version;
  }
  // Waits until `pred(published result)` holds; returns it, or nullopt on timeout or stop.
  template <class Pred>
  std::optional<Result> waitUntil(Pred&& pred, std::chrono::nanoseconds timeout) const {
    std::unique_lock lock(mutex_);
    const bool ok = cv_.wait_for(lock, timeout, [&] { return pred(latest_) || stopping_; });
    if (!ok || !pred(latest_)) return std::nullopt;
    return latest_;
  }
  // Until nothing waits and the worker is idle; false on timeout or stop.
  bool waitIdle(std::chrono::nanoseconds timeout) const {
    std::unique_lock lock(mutex_);
    auto idle = [&] { return fifo_.empty() && !slot_version_ && !busy_; };
    cv_.wait_for(lock, timeout, [&] { return idle() || stopping_; });
    return idle();
  }

  // Ends the thread: the request in hand is finished; waiting ones are dropped,
  // or handled first with `finish_queued`. Waiters and blocked submits return.
  void stop(bool finish_queued = false) {
    {
      std::lock_guard lock(mutex_);
      stopping_ = true;
      finish_queued_ = finish_queued;
    }
    cv_.notify_all();
    if (thread_.joinable() && thread_.get_id() != std::this_thread::get_id()) thread_.join();
  }
  bool stopping() const {
    std::lock_guard lock(mutex_);
    return stopping_;
  }
  WorkerCounters counters() const {
    std::lock_guard lock(mutex_);
    return counters_;
  }

 private:
  using Clock = std::chrono::steady_clock;
  bool hasRequest() const { return options_.queue == WorkerQueue::BoundedFifo ? !fifo_.empty() : slot_version_ != 0; }

  void run() {
    try {
      if (hooks_.begin) hooks_.begin();
    } catch (...) {
      std::lock_guard lock(mutex_);
      begin_error_ = std::current_exception();
      started_ = true;
      stopping_ = true;
      cv_.notify_all();
      return;
    }
    {
      std::lock_guard lock(mutex_);
      started_ = true;
    }
    cv_.notify_all();
    Request current{};  // swapped with the waiting slot: its buffers are reused
    Clock::time_point next_take = Clock::now();
    for (;;) {
      std::uint64_t version = 0;
      {
        std::unique_lock lock(mutex_);
        auto ready = [&] { return stopping_ || hasRequest(); };
        if (options_.idle_tick.count() > 0)
          cv_.wait_for(lock, options_.idle_tick, ready);
        else
          cv_.wait(lock, ready);
        if (stopping_ && (!finish_queued_ || !hasRequest())) break;
        if (hasRequest() && options_.min_interval.count() > 0 && !stopping_)
          cv_.wait_until(lock, next_take, [&] { return stopping_; });  // newer requests replace it meanwhile
        if (stopping_ && !finish_queued_) break;
        if (hasRequest()) {
          if (options_.queue == WorkerQueue::BoundedFifo) {
            current = std::move(fifo_.front().first);
            version = fifo_.front().second;
            fifo_.pop_front();
          } else {
            std::swap(current, slot_);
            version = std::exchange(slot_version_, 0);
          }
          busy_ = true;
          cv_.notify_all();  // room in the queue
        }
      }
      if (hooks_.tick) hooks_.tick(version != 0);
      if (!version) continue;
      std::optional<Result> result;
      try {
        result = hooks_.handle(current, version);
      } catch (...) {
        result.reset();  // a broken handler must not leave waiters hanging
      }
      {
        std::lock_guard lock(mutex_);
        if (result) latest_ = std::move(*result);
        counters_.answered_version = version;
        ++counters_.answered;
        busy_ = false;
      }
      cv_.notify_all();
      if (options_.min_interval.count() > 0)
        next_take = Clock::now() + std::chrono::duration_cast<Clock::duration>(options_.min_interval);
    }
    if (hooks_.end) hooks_.end();
    std::lock_guard lock(mutex_);
    busy_ = false;
  }

  const WorkerOptions options_;
  Hooks hooks_;
  mutable std::mutex mutex_;
  mutable std::condition_variable cv_;
  bool started_ = false, stopping_ = false, finish_queued_ = false, busy_ = false;
  std::exception_ptr begin_error_;
  Request slot_{};                  // NewestWins: the waiting request
  std::uint64_t slot_version_ = 0;  // its version; 0 = none waiting
  std::deque<std::pair<Request, std::uint64_t>> fifo_;  // BoundedFifo
  std::optional<Result> latest_;
  WorkerCounters counters_;
  std::thread thread_;
};

}  // namespace carmd
