// The device-state kit every device reports through (core/device_status): the
// counters each transition implies, the reopen backoff, and a cell read while its
// device thread writes it.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <thread>
#include <vector>

#include "core/device_status.hpp"

namespace carmd {
namespace {

using std::chrono::milliseconds;

TEST(DeviceStatusCell, StartsOpeningWithNothingCounted) {
  const DeviceStatusCell cell("/dev/video0");
  const DeviceStatus s = cell.snapshot();
  EXPECT_EQ(s.device, "/dev/video0");
  EXPECT_EQ(s.state, DeviceState::Opening);
  EXPECT_EQ(s.transitions + s.opens + s.reopens + s.losses + s.no_signals + s.errors, 0u);
  EXPECT_TRUE(s.reason.empty());
  EXPECT_GT(s.t_changed_ns, 0);
}

TEST(DeviceStatusCell, ALossAndReopenCountWhatTheyImply) {
  DeviceStatusCell cell("grabber");
  cell.opened();  // first open: still Opening until data flows
  EXPECT_EQ(cell.state(), DeviceState::Opening);
  cell.set(DeviceState::Running);
  cell.set(DeviceState::Lost, "VIDIOC_DQBUF: No such device");
  DeviceStatus s = cell.snapshot();
  EXPECT_EQ(s.state, DeviceState::Lost);
  EXPECT_EQ(s.losses, 1u);
  EXPECT_EQ(s.reason, "VIDIOC_DQBUF: No such device");
  EXPECT_EQ(s.last_error, s.reason);

  // Reopen attempts that fail are errors; they say why, and the state stays Lost.
  cell.error("cannot open: No such file");
  cell.error("cannot open: No such file");
  s = cell.snapshot();
  EXPECT_EQ(s.state, DeviceState::Lost);
  EXPECT_EQ(s.errors, 2u);
  EXPECT_EQ(s.losses, 1u);
  EXPECT_EQ(s.reason, "cannot open: No such file");

  cell.opened();  // back: a reopen, and Reopening until the first data
  s = cell.snapshot();
  EXPECT_EQ(s.state, DeviceState::Reopening);
  EXPECT_EQ(s.opens, 2u);
  EXPECT_EQ(s.reopens, 1u);
  EXPECT_TRUE(s.reason.empty());

  cell.set(DeviceState::Running);
  s = cell.snapshot();
  EXPECT_EQ(s.state, DeviceState::Running);
  EXPECT_TRUE(s.reason.empty()) << "Running has no reason";
  EXPECT_EQ(s.last_error, "cannot open: No such file") << "the last error outlives the recovery";
  // Opening -> Running -> Lost -> Reopening -> Running.
  EXPECT_EQ(s.transitions, 4u);
}

TEST(DeviceStatusCell, TheSameStateTwiceIsNoTransition) {
  DeviceStatusCell cell;
  cell.set(DeviceState::NoSignal, "no frame for 334 ms");
  const TimeNs changed = cell.snapshot().t_changed_ns;
  cell.set(DeviceState::NoSignal, "no frame for 668 ms");
  DeviceStatus s = cell.snapshot();
  EXPECT_EQ(s.transitions, 1u);
  EXPECT_EQ(s.no_signals, 1u);
  EXPECT_EQ(s.t_changed_ns, changed);
  EXPECT_EQ(s.reason, "no frame for 668 ms");

  cell.set(DeviceState::Running);
  cell.set(DeviceState::NoSignal, "again");
  s = cell.snapshot();
  EXPECT_EQ(s.no_signals, 2u);
  EXPECT_EQ(s.losses, 0u) << "no signal is not a loss";
  EXPECT_TRUE(s.last_error.empty()) << "no signal is not an error";

  cell.set(DeviceState::Lost, "hang-up");
  cell.set(DeviceState::Lost, "still gone");
  EXPECT_EQ(cell.snapshot().losses, 1u);
  EXPECT_EQ(cell.snapshot().last_error, "hang-up") << "the loss's reason, not a later restatement";
}

TEST(DeviceStatusCell, AnErrorWhileRunningKeepsTheStateAndItsEmptyReason) {
  DeviceStatusCell cell;
  cell.opened();
  cell.set(DeviceState::Running);
  cell.error("short report");
  const DeviceStatus s = cell.snapshot();
  EXPECT_EQ(s.state, DeviceState::Running);
  EXPECT_EQ(s.errors, 1u);
  EXPECT_TRUE(s.reason.empty());
  EXPECT_EQ(s.last_error, "short report");
}

TEST(DeviceStatusCell, StoppedIsFinal) {
  DeviceStatusCell cell;
  cell.set(DeviceState::Running);
  cell.set(DeviceState::Stopped);
  // A device thread that had not seen stop() yet.
  cell.set(DeviceState::Running);
  cell.set(DeviceState::Lost, "late");
  cell.opened();
  const DeviceStatus s = cell.snapshot();
  EXPECT_EQ(s.state, DeviceState::Stopped);
  EXPECT_EQ(s.losses, 0u);
  EXPECT_EQ(s.opens, 0u);
  EXPECT_EQ(s.transitions, 2u);
}

TEST(DeviceStatusCell, NamesEveryState) {
  EXPECT_EQ(toString(DeviceState::Opening), "opening");
  EXPECT_EQ(toString(DeviceState::Running), "running");
  EXPECT_EQ(toString(DeviceState::NoSignal), "no-signal");
  EXPECT_EQ(toString(DeviceState::Lost), "lost");
  EXPECT_EQ(toString(DeviceState::Reopening), "reopening");
  EXPECT_EQ(toString(DeviceState::Closed), "closed");
  EXPECT_EQ(toString(DeviceState::Stopped), "stopped");
}

// Readers on other threads always see a consistent snapshot: each write below
// changes state and the counters together, so every snapshot must satisfy the
// invariants of the sequence (Running <-> Lost, one open per reopen).
TEST(DeviceStatusCell, ConcurrentReadersSeeConsistentSnapshots) {
  DeviceStatusCell cell("udp 127.0.0.1:5005");
  cell.opened();
  cell.set(DeviceState::Running);
  constexpr int kCycles = 20000;
  std::atomic<bool> done{false};
  std::atomic<int> bad{0};
  std::atomic<std::uint64_t> reads{0};
  std::vector<std::thread> readers;
  for (int r = 0; r < 3; ++r)
    readers.emplace_back([&] {
      std::uint64_t last_transitions = 0;
      while (!done.load()) {
        const DeviceStatus s = cell.snapshot();
        ++reads;
        // Counters only grow, and belong together.
        if (s.transitions < last_transitions) ++bad;
        last_transitions = s.transitions;
        if (s.reopens > s.losses || s.losses > s.reopens + 1) ++bad;
        if (s.opens != s.reopens + 1) ++bad;
        if (s.state == DeviceState::Lost && (s.losses != s.reopens + 1 || s.reason != "gone")) ++bad;
        if (s.state == DeviceState::Running && (s.losses != s.reopens || !s.reason.empty())) ++bad;
      }
    });
  for (int i = 0; i < kCycles; ++i) {
    cell.set(DeviceState::Lost, "gone");
    // opened() then Running: Reopening is seen in between; reopens counts at the open.
    cell.opened();
    cell.set(DeviceState::Running);
  }
  // Let the readers see the final state at least once each.
  const std::uint64_t target = reads.load() + 3;
  while (reads.load() < target) std::this_thread::yield();
  done = true;
  for (auto& t : readers) t.join();
  EXPECT_EQ(bad.load(), 0);
  const DeviceStatus s = cell.snapshot();
  EXPECT_EQ(s.losses, static_cast<std::uint64_t>(kCycles));
  EXPECT_EQ(s.reopens, static_cast<std::uint64_t>(kCycles));
  EXPECT_EQ(s.transitions, 1u + 3u * kCycles);
}

TEST(Backoff, DoublesToItsCapAndResets) {
  Backoff backoff({milliseconds(100), milliseconds(1000)});
  EXPECT_EQ(backoff.next(), milliseconds(100));
  EXPECT_EQ(backoff.next(), milliseconds(200));
  EXPECT_EQ(backoff.next(), milliseconds(400));
  EXPECT_EQ(backoff.next(), milliseconds(800));
  EXPECT_EQ(backoff.next(), milliseconds(1000));
  EXPECT_EQ(backoff.next(), milliseconds(1000));
  backoff.reset();
  EXPECT_EQ(backoff.current(), milliseconds(100));
  EXPECT_EQ(backoff.dueFrom(5 * kNsPerS), 5 * kNsPerS + 100 * kNsPerMs);
  EXPECT_EQ(backoff.dueFrom(5 * kNsPerS), 5 * kNsPerS + 200 * kNsPerMs);
}

TEST(Backoff, NeverZeroAndNeverCappedBelowItsStart) {
  Backoff zero({milliseconds(0), milliseconds(0)});
  EXPECT_EQ(zero.next(), milliseconds(1)) << "a zero delay would make a retry loop spin";
  EXPECT_EQ(zero.next(), milliseconds(1));
  Backoff inverted({milliseconds(500), milliseconds(100)});
  EXPECT_EQ(inverted.next(), milliseconds(500));
  EXPECT_EQ(inverted.next(), milliseconds(500));
}

}  // namespace
}  // namespace carmd
