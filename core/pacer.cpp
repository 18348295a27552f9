#include "core/pacer.hpp"

#include <chrono>
#include <iterator>

namespace carmd {

RealTimePacer::RealTimePacer() : origin_(monotonicNowNs()) {}

bool RealTimePacer::waitUntil(TimeNs t) {
  std::unique_lock lock(mutex_);
  // std::chrono::steady_clock is CLOCK_MONOTONIC on Linux, the clock of TimeNs.
  const auto deadline = std::chrono::steady_clock::time_point(std::chrono::nanoseconds(t));
  cv_.wait_until(lock, deadline, [&] { return stopped_; });
  return !stopped_;
}

void RealTimePacer::stop() {
  {
    std::lock_guard lock(mutex_);
    stopped_ = true;
  }
  cv_.notify_all();
}

StepClock::StepClock() : StepClock(monotonicNowNs()) {}
StepClock::StepClock(TimeNs origin) : origin_(origin), now_(origin) {}

TimeNs StepClock::now() const {
  std::lock_guard lock(mutex_);
  return now_;
}

int StepClock::join() {
  std::lock_guard lock(mutex_);
  return joined_++;
}

void StepClock::leave(int /*id*/) {
  {
    std::lock_guard lock(mutex_);
    --joined_;
  }
  cv_.notify_all();
}

bool StepClock::waitUntil(TimeNs t) {
  std::unique_lock lock(mutex_);
  if (stopped_) return false;
  if (t <= now_) return true;
  const auto entry = waiting_.insert(t);
  cv_.notify_all();
  cv_.wait(lock, [&] { return stopped_ || t <= now_; });
  waiting_.erase(entry);
  return !stopped_;
}

bool StepClock::quiescentLocked() const {
  // Quiet when every joined source is blocked on a time after now_.
  const auto later = std::distance(waiting_.upper_bound(now_), waiting_.end());
  return later >= joined_;
}

void StepClock::advanceTo(TimeNs t) {
  std::unique_lock lock(mutex_);
  if (t > now_) now_ = t;
  cv_.notify_all();
  cv_.wait(lock, [&] { return stopped_ || quiescentLocked(); });
}

void StepClock::stop() {
  {
    std::lock_guard lock(mutex_);
    stopped_ = true;
  }
  cv_.notify_all();
}

}  // namespace carmd
