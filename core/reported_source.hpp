#pragma once
// A source with no device state of its own (the simulator's, a recorded run's)
// reported like a device, so that the status API, the page and summary.json show
// every input the same way: opening until its first value, running while values
// come, closed when its stream ends, stopped by stop(). It counts its values.
#include <atomic>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>

#include "core/device_status.hpp"
#include "core/source.hpp"

namespace carmd {

template <class T>
class ReportedSource final : public Source<T> {
 public:
  ReportedSource(std::unique_ptr<Source<T>> inner, const std::string& device)
      : inner_(std::move(inner)), cell_(device) {
    cell_.opened();
  }

  std::string name() const override { return inner_->name(); }
  std::optional<T> next() override {
    std::optional<T> v = inner_->next();
    if (v) {
      values_.fetch_add(1, std::memory_order_relaxed);
      if (!running_.exchange(true)) cell_.set(DeviceState::Running);
    } else {
      cell_.set(DeviceState::Closed, "end of the stream");  // after stop(): stays Stopped
    }
    return v;
  }
  void stop() override {
    cell_.set(DeviceState::Stopped);
    inner_->stop();
  }

  DeviceStatus status() const { return cell_.snapshot(); }
  std::uint64_t values() const { return values_.load(std::memory_order_relaxed); }

 private:
  std::unique_ptr<Source<T>> inner_;
  DeviceStatusCell cell_;
  std::atomic<bool> running_{false};
  std::atomic<std::uint64_t> values_{0};
};

}  // namespace carmd
