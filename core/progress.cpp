#include "core/progress.hpp"

#include <algorithm>
#include <atomic>
#include <map>

namespace carmd {
namespace {

std::mutex g_sinks_mutex;
std::map<int, ProgressSink> g_sinks;
int g_next_handle = 1;
std::atomic<bool> g_any{false};  // whether any sink listens: the one check when none does

// Steps closer together than this are reported together (the last one wins).
constexpr auto kMinInterval = std::chrono::milliseconds(250);
constexpr auto kHeartbeat = std::chrono::seconds(1);

void publish(const ProgressUpdate& u) {
  std::lock_guard lock(g_sinks_mutex);
  for (auto& [handle, sink] : g_sinks) sink(u);
}

}  // namespace

int addProgressSink(ProgressSink sink) {
  std::lock_guard lock(g_sinks_mutex);
  g_sinks.emplace(g_next_handle, std::move(sink));
  g_any = true;
  return g_next_handle++;
}

void removeProgressSink(int handle) {
  std::lock_guard lock(g_sinks_mutex);
  g_sinks.erase(handle);
  g_any = !g_sinks.empty();
}

Progress::Progress(std::string task, double total)
    : task_(std::move(task)), total_(std::max(total, 1e-12)), start_(std::chrono::steady_clock::now()) {
  if (!g_any) return;
  emit(true);
  // The heartbeat: a long step still says the task goes on, once a second.
  heartbeat_ = std::jthread([this](std::stop_token stop) {
    std::unique_lock lock(mutex_);
    while (!stop.stop_requested()) {
      const auto due = last_emit_ + kHeartbeat;
      if (!cv_.wait_until(lock, stop, due, [&] { return std::chrono::steady_clock::now() >= last_emit_ + kHeartbeat; }))
        continue;
      if (finished_) return;
      last_emit_ = std::chrono::steady_clock::now();
      const ProgressUpdate u = updateLocked();
      lock.unlock();
      publish(u);
      lock.lock();
    }
  });
}

Progress::~Progress() { finish(); }

ProgressUpdate Progress::updateLocked() const {
  ProgressUpdate u;
  u.task = task_;
  u.fraction = std::clamp(done_ / total_, 0.0, 1.0);
  u.elapsed_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  if (u.fraction > 0.0 && !finished_) u.eta_s = u.elapsed_s * (1.0 - u.fraction) / u.fraction;
  if (finished_) u.eta_s = 0.0;
  u.detail = detail_;
  u.done = finished_;
  return u;
}

void Progress::emit(bool force) {
  std::unique_lock lock(mutex_);
  const auto now = std::chrono::steady_clock::now();
  if (!force && now - last_emit_ < kMinInterval) return;
  last_emit_ = now;
  const ProgressUpdate u = updateLocked();
  lock.unlock();
  publish(u);
}

void Progress::set(double done, std::string detail) {
  if (!g_any) return;
  bool new_detail = false;
  {
    std::lock_guard lock(mutex_);
    if (finished_) return;
    done_ = done;
    if (!detail.empty() && detail != detail_) {
      detail_ = std::move(detail);
      new_detail = true;
    }
  }
  emit(new_detail);  // a new step is always told; steps within one are thinned
}

void Progress::advance(double steps, std::string detail) {
  double done;
  {
    std::lock_guard lock(mutex_);
    done = done_ + steps;
  }
  set(done, std::move(detail));
}

void Progress::finish() {
  if (!g_any && !heartbeat_.joinable()) return;
  {
    std::lock_guard lock(mutex_);
    if (finished_) return;
    finished_ = true;
    done_ = total_;
  }
  heartbeat_.request_stop();
  if (heartbeat_.joinable()) heartbeat_.join();
  emit(true);
}

}  // namespace carmd
