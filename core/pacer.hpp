#pragma once
// When a simulated source produces its next value. RealTimePacer follows the
// monotonic wall clock; StepClock is a virtual clock advanced by the pipeline, so
// a run is as fast as the machine allows and the same on every run (tests).
#include <condition_variable>
#include <cstdint>
#include <set>
#include <mutex>

#include "core/time.hpp"

namespace carmd {

class Pacer {
 public:
  virtual ~Pacer() = default;
  // Time zero of the run (a monotonic timestamp, so stamps look like a driver's).
  virtual TimeNs origin() const = 0;
  // The pacer's present time (monotonic, or virtual for a StepClock).
  virtual TimeNs now() const = 0;
  // Blocks until time t has come; false if the pacer was stopped.
  virtual bool waitUntil(TimeNs t) = 0;
  virtual void stop() = 0;
  // Sources register so a StepClock knows whom to wait for.
  virtual int join() { return 0; }
  virtual void leave(int /*id*/) {}
};

class RealTimePacer final : public Pacer {
 public:
  RealTimePacer();
  TimeNs origin() const override { return origin_; }
  TimeNs now() const override { return monotonicNowNs(); }
  bool waitUntil(TimeNs t) override;
  void stop() override;

 private:
  TimeNs origin_;
  std::mutex mutex_;
  std::condition_variable cv_;
  bool stopped_ = false;
};

class StepClock final : public Pacer {
 public:
  StepClock();
  // Time zero given: a replay of a recording runs on the recording's own times.
  explicit StepClock(TimeNs origin);
  TimeNs origin() const override { return origin_; }
  bool waitUntil(TimeNs t) override;
  void stop() override;
  int join() override;
  void leave(int id) override;

  TimeNs now() const override;
  // Moves virtual time to t and returns once every joined source has produced
  // everything stamped at or before t and waits for a later time.
  void advanceTo(TimeNs t);

 private:
  bool quiescentLocked() const;

  TimeNs origin_;
  TimeNs now_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  bool stopped_ = false;
  int joined_ = 0;
  std::multiset<TimeNs> waiting_;  // the times blocked sources wait for
};

// Registers with the pacer for its lifetime so a StepClock waits for it.
class PacedSource {
 protected:
  explicit PacedSource(Pacer& pacer) : pacer_(pacer), member_(pacer.join()) {}
  ~PacedSource() { finish(); }
  // Wait for the k-th tick of a `period_ns` stream; false once stopped.
  bool waitForTick(std::uint64_t k, TimeNs period_ns) { return pacer_.waitUntil(tickTime(k, period_ns)); }
  TimeNs tickTime(std::uint64_t k, TimeNs period_ns) const {
    return pacer_.origin() + static_cast<TimeNs>(k) * period_ns;
  }
  // The stream ended: stop counting this source as a StepClock member.
  void finish() {
    if (!left_) pacer_.leave(member_);
    left_ = true;
  }
  Pacer& pacer_;

 private:
  int member_;
  bool left_ = false;
};

}  // namespace carmd
