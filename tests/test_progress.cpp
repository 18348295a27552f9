// Long work's progress (core/progress.hpp): what a sink sees of a task.
#include <gtest/gtest.h>

#include <condition_variable>
#include <mutex>
#include <vector>

#include "core/progress.hpp"

namespace carmd {
namespace {

struct Collector {
  Collector() : handle(addProgressSink([this](const ProgressUpdate& u) {
    std::lock_guard lock(mutex);
    updates.push_back(u);
    cv.notify_all();
  })) {}
  ~Collector() { removeProgressSink(handle); }
  std::vector<ProgressUpdate> get() {
    std::lock_guard lock(mutex);
    return updates;
  }
  std::mutex mutex;
  std::condition_variable cv;
  std::vector<ProgressUpdate> updates;
  int handle;
};

TEST(Progress, ReportsEveryNamedStepInOrderAndEndsDone) {
  Collector c;
  {
    Progress p("test task", 4);
    p.set(1, "first");
    p.set(2, "second");
    p.advance(1, "third");
  }  // done when it goes
  const auto u = c.get();
  ASSERT_GE(u.size(), 5u);
  EXPECT_EQ(u.front().fraction, 0.0);
  EXPECT_FALSE(u.front().eta_s);  // nothing done: no time left to tell
  std::vector<std::string> details;
  for (size_t i = 0; i < u.size(); ++i) {
    EXPECT_EQ(u[i].task, "test task");
    if (i > 0) {
      EXPECT_GE(u[i].fraction, u[i - 1].fraction);
    }
    if (details.empty() || details.back() != u[i].detail) details.push_back(u[i].detail);
  }
  EXPECT_EQ(details, (std::vector<std::string>{"", "first", "second", "third"}));
  EXPECT_TRUE(u.back().done);
  EXPECT_EQ(u.back().fraction, 1.0);
  EXPECT_EQ(u.back().eta_s, 0.0);
  EXPECT_EQ(std::count_if(u.begin(), u.end(), [](const ProgressUpdate& x) { return x.done; }), 1);
}

// A step that lasts still reports: the heartbeat, with the same step and share.
TEST(Progress, ALongStepIsNotSilent) {
  Collector c;
  Progress p("slow task", 2);
  p.set(1, "the long step");
  std::unique_lock lock(c.mutex);
  const size_t before = c.updates.size();
  ASSERT_TRUE(c.cv.wait_for(lock, std::chrono::seconds(60), [&] { return c.updates.size() > before; }));
  const ProgressUpdate beat = c.updates.back();
  lock.unlock();
  EXPECT_EQ(beat.detail, "the long step");
  EXPECT_EQ(beat.fraction, 0.5);
  EXPECT_FALSE(beat.done);
  ASSERT_TRUE(beat.eta_s);
  EXPECT_GT(beat.elapsed_s, 0.0);
}

}  // namespace
}  // namespace carmd
