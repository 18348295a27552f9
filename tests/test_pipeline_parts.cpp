// The hand-off between sources and the compositor: mailboxes never block the
// producer and count drops; the step clock makes runs deterministic.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <optional>
#include <thread>

#include "core/mailbox.hpp"
#include "core/pacer.hpp"
#include "core/source.hpp"

using namespace carmd;

TEST(Mailbox, KeepsTheNewestAndCountsOverwrites) {
  Mailbox<int> box;
  for (int i = 0; i < 10; ++i) box.publish(i);
  EXPECT_EQ(box.take().value(), 9);
  EXPECT_FALSE(box.take().has_value());
  const auto c = box.counters();
  EXPECT_EQ(c.published, 10u);
  EXPECT_EQ(c.taken, 1u);
  EXPECT_EQ(c.dropped, 9u);
}

TEST(Mailbox, ProducerNeverWaitsForASlowConsumer) {
  // Nobody takes while the producer runs (it would hang here if publish waited
  // for a consumer); the one value left is the newest, and the counts balance.
  Mailbox<std::vector<int>> box;
  std::thread producer([&] {
    for (int i = 0; i < 100000; ++i) box.publish(std::vector<int>(16, i));
  });
  producer.join();
  const MailboxCounters before = box.counters();
  EXPECT_EQ(before.published, 100000u);
  EXPECT_EQ(before.taken, 0u);
  EXPECT_EQ(before.dropped, 99999u);
  const auto last = box.take();
  ASSERT_TRUE(last.has_value());
  EXPECT_EQ(*last, std::vector<int>(16, 99999));
  EXPECT_FALSE(box.take().has_value());
}

TEST(Mailbox, CloseWakesAWaitingConsumerEmptyHanded) {
  Mailbox<int> box;
  std::optional<int> got = 7;
  std::thread consumer([&] { got = box.waitTake(std::chrono::hours(1)); });
  box.close();
  consumer.join();  // would hang for an hour if close() did not wake it
  EXPECT_FALSE(got.has_value());
  EXPECT_TRUE(box.closed());
}

TEST(EventQueue, KeepsOrderAndDropsOldestWhenFull) {
  struct E {
    TimeNs t_ns;
  };
  EventQueue<E> q(4);
  for (int i = 0; i < 6; ++i) q.publish({i * 10});
  const auto early = q.drainUntil(35);
  ASSERT_EQ(early.size(), 2u);  // 0 and 10 were evicted; 20, 30 remain <= 35
  EXPECT_EQ(early[0].t_ns, 20);
  EXPECT_EQ(early[1].t_ns, 30);
  EXPECT_EQ(q.drainUntil(1000).size(), 2u);
  EXPECT_EQ(q.counters().dropped, 2u);
}

TEST(TimedHistory, ReturnsTheSampleValidAtATime) {
  TimedHistory<int> h(8);
  for (int i = 1; i <= 5; ++i) h.publish({i * 100, i});
  EXPECT_FALSE(h.validAt(99).has_value());
  EXPECT_EQ(h.validAt(100)->value, 1);
  EXPECT_EQ(h.validAt(250)->value, 2);
  EXPECT_EQ(h.validAt(10'000)->value, 5);
}

namespace {
// A counter source paced by a clock: value k is due at origin + k * period.
class TickSource : public Source<Timed<int>> {
 public:
  TickSource(Pacer& p, TimeNs period) : pacer_(p), period_(period) { pacer_.join(); }
  std::string name() const override { return "tick"; }
  std::optional<Timed<int>> next() override {
    const TimeNs t = pacer_.origin() + k_ * period_;
    if (!pacer_.waitUntil(t)) return std::nullopt;
    return Timed<int>{t, static_cast<int>(k_++)};
  }
  void stop() override { pacer_.stop(); }

 private:
  Pacer& pacer_;
  TimeNs period_;
  TimeNs k_ = 0;
};
}  // namespace

TEST(StepClock, AdvancingDeliversExactlyWhatIsDueAndIsRepeatable) {
  for (int run = 0; run < 5; ++run) {
    StepClock clock;
    TimedHistory<int> fast(1024);
    Mailbox<Timed<int>> slow;
    TickSource a(clock, 3), b(clock, 10);
    SourceThread<Timed<int>> ta(a, [&](Timed<int> v) { fast.publish(v); });
    SourceThread<Timed<int>> tb(b, [&](Timed<int> v) { slow.publish(v); });
    for (int k = 0; k < 50; ++k) {
      const TimeNs t = clock.origin() + k * 10;
      clock.advanceTo(t);
      const auto s = slow.take();
      ASSERT_TRUE(s.has_value());
      ASSERT_EQ(s->value, k);  // no frame skipped, none early
      ASSERT_EQ(fast.validAt(t)->value, (k * 10) / 3);
      ASSERT_EQ(slow.counters().dropped, 0u);
    }
    clock.stop();
  }
}

TEST(RealTimePacer, StopWakesAWaitingSource) {
  RealTimePacer pacer;
  EXPECT_TRUE(pacer.waitUntil(pacer.origin()));  // a time already come: true at once
  std::optional<bool> result;
  std::thread t([&] { result = pacer.waitUntil(pacer.origin() + 3600 * kNsPerS); });
  pacer.stop();
  t.join();  // would hang for an hour if stop() did not wake it
  ASSERT_TRUE(result.has_value());
  EXPECT_FALSE(*result) << "a wait ended by stop() must say so, not that its time came";
  EXPECT_FALSE(pacer.waitUntil(pacer.origin())) << "a stopped pacer lets no source wait on";
}
