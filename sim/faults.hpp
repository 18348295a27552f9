#pragma once
// Device faults for the simulator's sources, on a schedule: what `carmd soak` does
// to the devices a simulated run has no kernel for. The frame grabber is unplugged
// (Lost, then reopened), stalls (no frames: no signal) or delivers corrupt frames;
// the HID mirror control goes away and comes back. Each wrapper reports its state
// with the one device-state kit, as the real driver does. Faults the soak can make
// from outside (the C-arm link's bytes, slow clients, a full disk) are not here.
//
// The schedule is a JSON file of windows on the monotonic clock (the one every
// frame's capture time is on, the same in every process), so the soak and the run
// agree on when each fault was without talking to each other:
//   {"faults": [{"kind": "grabber_unplug", "start_ns": 123, "end_ns": 456}, ...]}
// Kinds a run does not act on (the soak's own) are kept and ignored here.
#include <atomic>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "core/device_status.hpp"
#include "core/image.hpp"
#include "core/mirror_controller.hpp"
#include "core/source.hpp"
#include "core/time.hpp"

namespace carmd::sim {

// [sim.devices]: what a simulated run's devices do besides the simulator's defaults.
struct SimDeviceSettings {
  std::string faults;      // a fault schedule file; "": none
  bool carm_link = false;  // angulation from the C-arm link ([input] angulation), not the simulated C-arm

  template <class V>
  void visitFields(V& v) {
    v.field("faults", faults, "a fault schedule (JSON, sim/faults.hpp) the simulated devices follow; \"\": none");
    v.field("carm_link", carm_link,
            "the angulation from the C-arm link ([input] angulation: serial or UDP) instead of the simulated C-arm");
  }
};

struct FaultWindow {
  std::string kind;  // "grabber_unplug", "grabber_stall", "corrupt_frames", "hid_gone", or the soak's own
  TimeNs start_ns = 0;
  TimeNs end_ns = 0;
};

class FaultSchedule {
 public:
  FaultSchedule() = default;
  explicit FaultSchedule(std::vector<FaultWindow> windows);
  // Throws std::runtime_error naming the file and the entry that is wrong.
  static FaultSchedule load(const std::filesystem::path& path);
  void save(const std::filesystem::path& path) const;  // atomically (a rename)

  // The window of `kind` that holds `t_ns`, if any.
  const FaultWindow* active(std::string_view kind, TimeNs t_ns) const;
  const std::vector<FaultWindow>& windows() const { return windows_; }

 private:
  std::vector<FaultWindow> windows_;  // by start
};

// The frame grabber's faults over any frame source. While unplugged it is Lost and
// delivers nothing (the frames due meanwhile are counted as lost), then it is
// reopened (Reopening until its first frame); while stalled it delivers nothing and
// goes NoSignal after `no_signal_after_ns`; corrupt frames carry Frame::corrupt and
// scrambled rows. next() keeps reading the wrapped source, so time goes on.
struct FaultyFrameCounters {
  std::uint64_t frames = 0;   // delivered
  std::uint64_t lost = 0;     // due while unplugged or stalled, not delivered
  std::uint64_t corrupt = 0;  // delivered corrupt
};

class FaultyFrameSource final : public Source<Frame> {
 public:
  FaultyFrameSource(std::unique_ptr<Source<Frame>> inner, std::shared_ptr<const FaultSchedule> schedule,
                    std::string device, TimeNs no_signal_after_ns);
  std::string name() const override { return inner_->name(); }
  std::optional<Frame> next() override;
  void stop() override;

  DeviceStatus status() const { return cell_.snapshot(); }
  FaultyFrameCounters counters() const;

 private:
  std::unique_ptr<Source<Frame>> inner_;
  std::shared_ptr<const FaultSchedule> schedule_;
  TimeNs no_signal_after_ns_;
  DeviceStatusCell cell_;
  mutable std::mutex mutex_;
  FaultyFrameCounters counters_;
  TimeNs last_delivered_ns_ = 0;
  bool unplugged_ = false;
};

// The HID mirror control's going away: Lost while the schedule's "hid_gone" window
// lasts (its events are dropped, as a pulled device's are), then reopened.
class FaultyMirrorInputSource final : public Source<MirrorInput> {
 public:
  FaultyMirrorInputSource(std::unique_ptr<Source<MirrorInput>> inner, std::shared_ptr<const FaultSchedule> schedule,
                          std::string device);
  std::string name() const override { return inner_->name(); }
  std::optional<MirrorInput> next() override;
  void stop() override;

  DeviceStatus status() const { return cell_.snapshot(); }
  std::uint64_t dropped() const { return dropped_.load(std::memory_order_relaxed); }

 private:
  std::unique_ptr<Source<MirrorInput>> inner_;
  std::shared_ptr<const FaultSchedule> schedule_;
  DeviceStatusCell cell_;
  std::atomic<std::uint64_t> dropped_{0};
  bool gone_ = false;
  bool running_ = false;
};

}  // namespace carmd::sim
