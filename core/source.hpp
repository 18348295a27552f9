#pragma once
// The one interface every device implements, real (drivers/) or simulated
// (sim/): a blocking next() that a SourceThread runs on its own thread.
#include <atomic>
#include <condition_variable>
#include <mutex>
#include <functional>
#include <optional>
#include <string>
#include <thread>

namespace carmd {

template <class T>
class Source {
 public:
  using value_type = T;
  virtual ~Source() = default;
  virtual std::string name() const = 0;
  // Blocks until the next value; empty at the end of the stream or after stop().
  virtual std::optional<T> next() = 0;
  // Makes a blocked next() return; callable from any thread.
  virtual void stop() = 0;
};

// A source that has nothing to say until stopped (an input that is switched off):
// the pipeline's threads stay uniform.
template <class T>
class IdleSource final : public Source<T> {
 public:
  explicit IdleSource(std::string name) : name_(std::move(name)) {}
  std::string name() const override { return name_; }
  std::optional<T> next() override {
    std::unique_lock lock(mutex_);
    stopped_cv_.wait(lock, [&] { return stopped_; });
    return std::nullopt;
  }
  void stop() override {
    {
      std::lock_guard lock(mutex_);
      stopped_ = true;
    }
    stopped_cv_.notify_all();
  }

 private:
  std::string name_;
  std::mutex mutex_;
  std::condition_variable stopped_cv_;
  bool stopped_ = false;
};

// Runs a source on its own thread and hands every value to `publish`, which must
// not block (a Mailbox, EventQueue or TimedHistory). `on_end` runs once when the
// stream ends.
template <class T>
class SourceThread {
 public:
  SourceThread(Source<T>& source, std::function<void(T)> publish, std::function<void()> on_end = {})
      : source_(source), thread_([this, publish = std::move(publish), on_end = std::move(on_end)] {
          while (auto value = source_.next()) publish(std::move(*value));
          finished_ = true;
          if (on_end) on_end();
        }) {}
  ~SourceThread() { stop(); }
  SourceThread(const SourceThread&) = delete;
  SourceThread& operator=(const SourceThread&) = delete;

  void stop() {
    source_.stop();
    if (thread_.joinable()) thread_.join();
  }
  bool finished() const { return finished_; }

 private:
  Source<T>& source_;
  std::atomic<bool> finished_{false};
  std::thread thread_;
};

}  // namespace carmd
