#pragma once
// Hand-off between a source thread and its consumer. Producers never block on a
// slow consumer: a latest-value Mailbox overwrites (counted as a drop), an
// EventQueue drops its oldest event when full (counted), a TimedHistory keeps a
// short ring so a consumer can ask for the value valid at a given time.
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <mutex>
#include <optional>
#include <vector>

#include "core/time.hpp"

namespace carmd {

struct MailboxCounters {
  std::uint64_t published = 0;
  std::uint64_t taken = 0;
  std::uint64_t dropped = 0;  // overwritten or evicted before anyone took them
};

template <class T>
class Mailbox {
 public:
  void publish(T value) {
    {
      std::lock_guard lock(mutex_);
      ++counters_.published;
      if (value_) ++counters_.dropped;
      value_ = std::move(value);
    }
    cv_.notify_all();
  }

  std::optional<T> take() {
    std::lock_guard lock(mutex_);
    return takeLocked();
  }

  // Waits up to `timeout` for a value; also returns (empty) once closed.
  std::optional<T> waitTake(std::chrono::nanoseconds timeout) {
    std::unique_lock lock(mutex_);
    cv_.wait_for(lock, timeout, [&] { return value_.has_value() || closed_; });
    return takeLocked();
  }

  void close() {
    {
      std::lock_guard lock(mutex_);
      closed_ = true;
    }
    cv_.notify_all();
  }
  bool closed() const {
    std::lock_guard lock(mutex_);
    return closed_;
  }

  MailboxCounters counters() const {
    std::lock_guard lock(mutex_);
    return counters_;
  }

 private:
  std::optional<T> takeLocked() {
    std::optional<T> out;
    if (value_) {
      ++counters_.taken;
      out.swap(value_);
    }
    return out;
  }

  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::optional<T> value_;
  bool closed_ = false;
  MailboxCounters counters_;
};

namespace detail {

// What EventQueue and TimedHistory share: a bounded deque under a mutex that evicts
// its oldest entry when full, and its counters.
template <class T>
class BoundedRing {
 public:
  MailboxCounters counters() const {
    std::lock_guard lock(mutex_);
    return counters_;
  }

 protected:
  explicit BoundedRing(size_t capacity) : capacity_(capacity) {}

  // Appends (counted as published); whether the oldest entry was evicted for it.
  // The caller holds mutex_.
  bool pushLocked(T value) {
    ++counters_.published;
    const bool evicted = items_.size() >= capacity_;
    if (evicted) items_.pop_front();
    items_.push_back(std::move(value));
    return evicted;
  }

  size_t capacity_;
  mutable std::mutex mutex_;
  std::deque<T> items_;
  MailboxCounters counters_;
};

}  // namespace detail

// Input events must not be coalesced (a mouse delta lost is a mirror that lags),
// so they queue; a bounded queue keeps a stuck consumer from growing memory.
template <class T>
class EventQueue : public detail::BoundedRing<T> {
 public:
  explicit EventQueue(size_t capacity = 1024) : detail::BoundedRing<T>(capacity) {}

  void publish(T value) {
    std::lock_guard lock(this->mutex_);
    if (this->pushLocked(std::move(value))) ++this->counters_.dropped;
  }

  // All events stamped at or before t, oldest first (T needs a t_ns member).
  std::vector<T> drainUntil(TimeNs t) {
    std::lock_guard lock(this->mutex_);
    std::vector<T> out;
    while (!this->items_.empty() && this->items_.front().t_ns <= t) {
      out.push_back(std::move(this->items_.front()));
      this->items_.pop_front();
    }
    this->counters_.taken += out.size();
    return out;
  }

  // The oldest `n` events (fewer if fewer have come), whatever their stamps: a replay
  // applying exactly what the recorded loop applied.
  std::vector<T> drainFirst(std::size_t n) {
    std::lock_guard lock(this->mutex_);
    std::vector<T> out;
    while (!this->items_.empty() && out.size() < n) {
      out.push_back(std::move(this->items_.front()));
      this->items_.pop_front();
    }
    this->counters_.taken += out.size();
    return out;
  }
};

template <class T>
struct Timed {
  TimeNs t_ns = 0;
  T value{};
};

// A history's evictions are not drops: old samples are meant to age out.
template <class T>
class TimedHistory : public detail::BoundedRing<Timed<T>> {
 public:
  explicit TimedHistory(size_t capacity = 256) : detail::BoundedRing<Timed<T>>(capacity) {}

  void publish(Timed<T> sample) {
    std::lock_guard lock(this->mutex_);
    this->pushLocked(std::move(sample));
  }

  // The newest sample stamped at or before t: the value valid at t.
  std::optional<Timed<T>> validAt(TimeNs t) const {
    std::lock_guard lock(this->mutex_);
    for (auto it = this->items_.rbegin(); it != this->items_.rend(); ++it)
      if (it->t_ns <= t) return *it;
    return std::nullopt;
  }
};

}  // namespace carmd
