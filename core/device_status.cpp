#include "core/device_status.hpp"

#include <algorithm>

namespace carmd {

std::string_view toString(DeviceState state) {
  switch (state) {
    case DeviceState::Opening: return "opening";
    case DeviceState::Running: return "running";
    case DeviceState::NoSignal: return "no-signal";
    case DeviceState::Lost: return "lost";
    case DeviceState::Reopening: return "reopening";
    case DeviceState::Closed: return "closed";
    case DeviceState::Stopped: return "stopped";
  }
  return "?";
}

DeviceStatusCell::DeviceStatusCell(std::string device) {
  status_.device = std::move(device);
  status_.t_changed_ns = monotonicNowNs();
}

void DeviceStatusCell::change(DeviceState state) {
  if (state == status_.state) return;
  if (state == DeviceState::Lost) ++status_.losses;
  if (state == DeviceState::NoSignal) ++status_.no_signals;
  status_.state = state;
  ++status_.transitions;
  status_.t_changed_ns = monotonicNowNs();
}

void DeviceStatusCell::set(DeviceState state, std::string reason) {
  std::lock_guard lock(mutex_);
  if (status_.state == DeviceState::Stopped) return;
  if (state == DeviceState::Lost && !reason.empty() && state != status_.state) status_.last_error = reason;
  status_.reason = std::move(reason);
  change(state);
}

void DeviceStatusCell::opened() {
  std::lock_guard lock(mutex_);
  if (status_.state == DeviceState::Stopped) return;
  ++status_.opens;
  const bool after_loss = status_.state == DeviceState::Lost;
  if (after_loss) ++status_.reopens;
  status_.reason.clear();
  change(after_loss ? DeviceState::Reopening : DeviceState::Opening);
}

void DeviceStatusCell::error(std::string what) {
  std::lock_guard lock(mutex_);
  ++status_.errors;
  if (status_.state != DeviceState::Running) status_.reason = what;
  status_.last_error = std::move(what);
}

void DeviceStatusCell::setDevice(std::string device) {
  std::lock_guard lock(mutex_);
  status_.device = std::move(device);
}

DeviceStatus DeviceStatusCell::snapshot() const {
  std::lock_guard lock(mutex_);
  return status_;
}

DeviceState DeviceStatusCell::state() const {
  std::lock_guard lock(mutex_);
  return status_.state;
}

Backoff::Backoff(BackoffOptions options) : options_(options) {
  options_.initial = std::max(options_.initial, std::chrono::milliseconds(1));
  options_.max = std::max(options_.max, options_.initial);
  current_ = options_.initial;
}

std::chrono::milliseconds Backoff::next() {
  const auto delay = current_;
  current_ = std::min(current_ * 2, options_.max);
  return delay;
}

TimeNs Backoff::dueFrom(TimeNs now_ns) {
  return now_ns + std::chrono::duration_cast<std::chrono::nanoseconds>(next()).count();
}

void Backoff::reset() { current_ = options_.initial; }

}  // namespace carmd
