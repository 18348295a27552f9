// core/worker.hpp: the one worker kit. Every test synchronises on events (a
// gate the handler waits at, the worker's own counters), never on elapsed time;
// the long timeouts only turn a lost wake-up into a failure instead of a hang.
#include "core/worker.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <condition_variable>
#include <mutex>
#include <random>
#include <stdexcept>
#include <thread>
#include <vector>

namespace carmd {
namespace {

using namespace std::chrono_literals;
constexpr auto kHang = 60s;  // "never": only a broken kit reaches it

// Lets the handler run one request at a time when the test says so, and tells
// the test which request the handler is holding.
class Gate {
 public:
  void enter(int v) {
    std::unique_lock lock(m_);
    holding_ = v;
    ++entered_;
    cv_.notify_all();
    cv_.wait(lock, [&] { return permits_ > 0 || open_; });
    if (!open_) --permits_;
    holding_ = 0;
  }
  void release(int n = 1) {
    std::lock_guard lock(m_);
    permits_ += n;
    cv_.notify_all();
  }
  void open() {
    std::lock_guard lock(m_);
    open_ = true;
    cv_.notify_all();
  }
  // Waits until the handler holds request `v`.
  void awaitHolding(int v) {
    std::unique_lock lock(m_);
    cv_.wait(lock, [&] { return holding_ == v; });
  }

 private:
  std::mutex m_;
  std::condition_variable cv_;
  int holding_ = 0, entered_ = 0, permits_ = 0;
  bool open_ = false;
};

struct Seen {
  std::mutex m;
  std::vector<int> requests;
  std::vector<std::uint64_t> versions;
  void add(int r, std::uint64_t v) {
    std::lock_guard lock(m);
    requests.push_back(r);
    versions.push_back(v);
  }
  std::vector<int> get() {
    std::lock_guard lock(m);
    return requests;
  }
};

using IntWorker = Worker<int, int>;

IntWorker::Hooks gated(Gate& gate, Seen& seen) {
  IntWorker::Hooks h;
  h.handle = [&](int& r, std::uint64_t v) -> std::optional<int> {
    gate.enter(r);
    seen.add(r, v);
    return r * 10;
  };
  return h;
}

TEST(Worker, ANewerRequestSupersedesTheWaitingOneAndTheNewestIsAnswered) {
  Gate gate;
  Seen seen;
  IntWorker w;
  w.start(gated(gate, seen));
  EXPECT_EQ(w.submit(1), 1u);
  gate.awaitHolding(1);  // the worker is busy with 1
  EXPECT_EQ(w.submit(2), 2u);
  EXPECT_EQ(w.submit(3), 3u);
  EXPECT_EQ(w.submit(4), 4u);
  EXPECT_EQ(w.counters().superseded, 2u) << "2 and 3 were replaced while waiting";
  gate.open();
  ASSERT_TRUE(w.waitFor(4, kHang));
  EXPECT_EQ(seen.get(), (std::vector<int>{1, 4}));
  EXPECT_EQ(w.latest(), 40);
  const WorkerCounters c = w.counters();
  EXPECT_EQ(c.submitted, 4u);
  EXPECT_EQ(c.answered, 2u);
  EXPECT_EQ(c.answered_version, 4u);
  EXPECT_EQ(c.submitted, c.answered + c.superseded) << "every request answered or superseded";
}

TEST(Worker, WaitForReturnsOnTheVersionOrANewerOne) {
  Gate gate;
  Seen seen;
  IntWorker w;
  w.start(gated(gate, seen));
  const auto v1 = w.submit(1);
  gate.awaitHolding(1);
  const auto v2 = w.submit(2);
  const auto v3 = w.submit(3);  // supersedes 2: version 2 is never handled itself
  gate.open();
  EXPECT_TRUE(w.waitFor(v1, kHang));
  EXPECT_TRUE(w.waitFor(v2, kHang)) << "answered by the newer version 3";
  EXPECT_TRUE(w.waitFor(v3, kHang));
  EXPECT_EQ(seen.get(), (std::vector<int>{1, 3}));
  EXPECT_EQ(w.latest(), 30);
}

TEST(Worker, WaitForReturnsFalseOnTimeoutWhenNothingAnswersIt) {
  IntWorker w;
  w.start({.handle = [](int& r, std::uint64_t) -> std::optional<int> { return r; }});
  // Version 5 is never submitted: only the timeout can end the wait.
  EXPECT_FALSE(w.waitFor(5, 1ms));
  EXPECT_FALSE(w.waitUntil([](const std::optional<int>& r) { return r.has_value(); }, 1ms).has_value());
  EXPECT_TRUE(w.waitFor(0, 0ms)) << "version 0 is answered from the start";
}

TEST(Worker, StopWhileBusyFinishesTheRequestInHandAndReleasesWaiters) {
  Gate gate;
  Seen seen;
  IntWorker w;
  w.start(gated(gate, seen));
  w.submit(1);
  gate.awaitHolding(1);
  w.submit(2);  // waiting: dropped by stop
  std::atomic<bool> waiter_done{false}, waiter_result{true};
  std::thread waiter([&] {
    waiter_result = w.waitFor(99, kHang);  // never answered: ends on stop
    waiter_done = true;
  });
  std::thread stopper([&] { w.stop(); });
  // The waiter returns on stop although the handler still holds 1.
  waiter.join();
  EXPECT_TRUE(waiter_done);
  EXPECT_FALSE(waiter_result);
  EXPECT_TRUE(w.stopping());
  gate.open();
  stopper.join();
  EXPECT_EQ(seen.get(), (std::vector<int>{1})) << "the request in hand finished, the waiting one did not run";
  EXPECT_EQ(w.submit(3), 0u) << "a stopped worker takes nothing";
  EXPECT_EQ(w.counters().answered, 1u);
}

TEST(Worker, StopWhileIdleEndsTheThreadWithItsEndHook) {
  std::atomic<int> begun{0}, ended{0};
  IntWorker w;
  w.start({.begin = [&] { ++begun; },
           .handle = [](int& r, std::uint64_t) -> std::optional<int> { return r; },
           .end = [&] { ++ended; }});
  EXPECT_EQ(begun, 1) << "start() returns after begin ran";
  w.stop();
  EXPECT_EQ(ended, 1);
  w.stop();  // twice is harmless
  EXPECT_EQ(ended, 1);
}

TEST(Worker, ABeginThatThrowsIsRethrownByStart) {
  IntWorker w;
  EXPECT_THROW(w.start({.begin = [] { throw std::runtime_error("no context"); },
                        .handle = [](int& r, std::uint64_t) -> std::optional<int> { return r; }}),
               std::runtime_error);
  EXPECT_EQ(w.submit(1), 0u);
}

TEST(Worker, AFailedRequestKeepsTheLastResultButIsAnswered) {
  IntWorker w({}, 7);
  w.start({.handle = [](int& r, std::uint64_t) -> std::optional<int> {
    if (r < 0) return std::nullopt;
    return r;
  }});
  EXPECT_EQ(w.latest(), 7) << "the initial result";
  ASSERT_TRUE(w.waitFor(w.submit(-1), kHang));
  EXPECT_EQ(w.latest(), 7);
  ASSERT_TRUE(w.waitFor(w.submit(5), kHang));
  EXPECT_EQ(w.latest(), 5);
}

TEST(Worker, IdleTickRunsWithoutRequests) {
  std::mutex m;
  std::condition_variable cv;
  int ticks = 0;
  IntWorker w({.idle_tick = 1ms});
  w.start({.handle = [](int& r, std::uint64_t) -> std::optional<int> { return r; },
           .tick = [&](bool request_follows) {
             std::lock_guard lock(m);
             if (!request_follows) ++ticks;
             cv.notify_all();
           }});
  std::unique_lock lock(m);
  EXPECT_TRUE(cv.wait_for(lock, kHang, [&] { return ticks >= 3; })) << "no request came, the tick still ran";
}

// Many threads, random interleavings: every submit/wait pair must return with its
// version answered. A lost wake-up (a notify before the wait, a state change
// outside the lock) leaves a waiter asleep until kHang.
void hammer(WorkerOptions options) {
  std::atomic<std::uint64_t> handled{0};
  Worker<int, std::uint64_t> w(options);
  w.start({.handle = [&](int& r, std::uint64_t v) -> std::optional<std::uint64_t> {
    if (r % 7 == 0) std::this_thread::yield();
    ++handled;
    return v;
  }});
  constexpr int kThreads = 4, kPairs = 2500;
  std::atomic<int> failures{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t)
    threads.emplace_back([&, t] {
      std::mt19937 rng(1234u + unsigned(t));
      for (int i = 0; i < kPairs; ++i) {
        const std::uint64_t v = w.submit(int(rng() % 100));
        if (rng() % 3 == 0) std::this_thread::yield();
        if (v == 0 || !w.waitFor(v, kHang)) {
          ++failures;
          return;  // one lost wake-up fails the test; no need to sit out the rest
        }
        const auto last = w.latest();
        if (!last || *last < v) ++failures;  // the published result answers v or a newer one
      }
    });
  for (auto& t : threads) t.join();
  EXPECT_EQ(failures, 0);
  const WorkerCounters c = w.counters();
  EXPECT_EQ(c.submitted, std::uint64_t(kThreads * kPairs));
  EXPECT_TRUE(w.waitIdle(kHang));
  EXPECT_EQ(w.counters().answered, handled.load());
  EXPECT_EQ(w.counters().submitted, w.counters().answered + w.counters().superseded);
}

TEST(Worker, NoLostWakeUpNewestWins) { hammer({}); }
TEST(Worker, NoLostWakeUpBoundedFifo) { hammer({.queue = WorkerQueue::BoundedFifo, .capacity = 3}); }

TEST(Worker, BoundedFifoHandlesEveryRequestInOrderAndMakesTheProducerWait) {
  Gate gate;
  Seen seen;
  IntWorker w({.queue = WorkerQueue::BoundedFifo, .capacity = 2});
  w.start(gated(gate, seen));
  w.submit(1);
  gate.awaitHolding(1);  // 1 in hand, the queue empty
  w.submit(2);
  w.submit(3);  // the queue is full
  std::atomic<std::uint64_t> answered_when_returned{~0ull};
  std::atomic<bool> returned{false};
  std::thread producer([&] {
    w.submit(4);  // must wait for room
    answered_when_returned = w.counters().answered;
    returned = true;
  });
  // The producer is waiting inside submit() (the kit counts it) ...
  while (w.counters().waiting_submits == 0 && !returned) std::this_thread::yield();
  EXPECT_FALSE(returned) << "submit() returned while the queue was full";
  EXPECT_EQ(w.counters().submitted, 3u) << "4 is not queued while the queue is full";
  // ... and returns only once the worker took 2, which it does after answering 1.
  gate.release(1);
  producer.join();
  EXPECT_GE(answered_when_returned.load(), 1u);
  gate.open();
  ASSERT_TRUE(w.waitFor(4, kHang));
  EXPECT_EQ(seen.get(), (std::vector<int>{1, 2, 3, 4}));
  EXPECT_EQ(w.counters().superseded, 0u);
}

TEST(Worker, BoundedFifoStopCanFinishTheQueueOrDropIt) {
  for (const bool finish : {true, false}) {
    Gate gate;
    Seen seen;
    IntWorker w({.queue = WorkerQueue::BoundedFifo, .capacity = 8});
    w.start(gated(gate, seen));
    for (int i = 1; i <= 5; ++i) w.submit(i);
    gate.awaitHolding(1);
    std::thread stopper([&] { w.stop(finish); });
    while (!w.stopping()) std::this_thread::yield();
    gate.open();
    stopper.join();
    EXPECT_EQ(seen.get().size(), finish ? 5u : 1u) << "finish_queued " << finish;
  }
}

TEST(Worker, DiscardPendingCountsTheDroppedAsSuperseded) {
  Gate gate;
  Seen seen;
  IntWorker w;
  w.start(gated(gate, seen));
  w.submit(1);
  gate.awaitHolding(1);
  w.submit(2);
  EXPECT_EQ(w.discardPending(), 1u);
  EXPECT_EQ(w.discardPending(), 0u);
  gate.open();
  ASSERT_TRUE(w.waitFor(1, kHang));
  EXPECT_TRUE(w.waitIdle(kHang));
  EXPECT_EQ(seen.get(), (std::vector<int>{1}));
  EXPECT_EQ(w.counters().superseded, 1u);
}

}  // namespace
}  // namespace carmd
