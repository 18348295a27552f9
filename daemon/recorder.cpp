#include "daemon/recorder.hpp"

#include <unistd.h>

#include <cstdio>
#include <opencv2/imgcodecs.hpp>

namespace carmd {
namespace {
constexpr size_t kMaxQueued = 32;
}

void Recorder::checkTarget(const std::filesystem::path& dir, bool overwrite) {
  std::error_code ec;
  if (std::filesystem::exists(dir / "frames.jsonl", ec) && !overwrite)
    throw RecorderRefused(dir.string() + ": already holds a recording (frames.jsonl); use --overwrite to replace it");
  if (std::filesystem::exists(dir, ec) && !std::filesystem::is_directory(dir, ec))
    throw RecorderRefused(dir.string() + ": exists and is not a directory");
  // The nearest existing ancestor must be a writable directory.
  std::filesystem::path probe = std::filesystem::absolute(dir, ec);
  while (!probe.empty() && !std::filesystem::exists(probe, ec)) probe = probe.parent_path();
  if (probe.empty() || !std::filesystem::is_directory(probe, ec) || ::access(probe.c_str(), W_OK) != 0)
    throw RecorderRefused(dir.string() + ": cannot be created (" + probe.string() + " is not a writable directory)");
}

Recorder::Recorder(std::filesystem::path dir, bool overwrite) : dir_(std::move(dir)) {
  checkTarget(dir_, overwrite);
  std::error_code ec;
  if (overwrite) {
    std::filesystem::remove_all(dir_ / "frames", ec);
    std::filesystem::remove(dir_ / "summary.json", ec);
  }
  std::filesystem::create_directories(dir_ / "frames", ec);
  if (ec) throw RecorderRefused(dir_.string() + ": cannot create: " + ec.message());
  jsonl_.open(dir_ / "frames.jsonl", std::ios::trunc);
  if (!jsonl_) throw RecorderError((dir_ / "frames.jsonl").string() + ": cannot open for writing");
  thread_ = std::thread([this] { run(); });
}

Recorder::~Recorder() {
  {
    std::lock_guard lock(mutex_);
    closing_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void Recorder::write(cv::Mat bgr, FrameRecord record) {
  std::unique_lock lock(mutex_);
  cv_.wait(lock, [&] { return queue_.size() < kMaxQueued || !error_.empty(); });
  if (!error_.empty()) throw RecorderError(error_);
  queue_.push_back({std::move(bgr), std::move(record)});
  cv_.notify_all();
}

void Recorder::run() {
  for (;;) {
    Item item;
    std::uint64_t index = 0;
    {
      std::unique_lock lock(mutex_);
      cv_.wait(lock, [&] { return !queue_.empty() || closing_; });
      if (queue_.empty()) return;
      item = std::move(queue_.front());
      queue_.pop_front();
      index = index_++;
    }
    char name[32];
    std::snprintf(name, sizeof name, "%06llu.png", static_cast<unsigned long long>(index));
    const auto png = dir_ / "frames" / name;
    item.record.png = std::string("frames/") + name;
    const bool ok = cv::imwrite(png.string(), item.bgr);
    if (ok) {
      jsonl_ << toJson(item.record).dump() << '\n';
      jsonl_.flush();  // a crash or SIGKILL still leaves every completed line
    }
    std::lock_guard lock(mutex_);
    if (!ok || !jsonl_) error_ = png.string() + ": write failed";
    if (ok) ++written_;
    cv_.notify_all();
  }
}

void Recorder::finish(const nlohmann::json& summary) {
  {
    std::unique_lock lock(mutex_);
    cv_.wait(lock, [&] { return queue_.empty() || !error_.empty(); });
    closing_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
  jsonl_.close();
  const auto tmp = dir_ / "summary.json.tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    out << summary.dump(2) << '\n';
    if (!out) throw RecorderError(tmp.string() + ": write failed");
  }
  std::filesystem::rename(tmp, dir_ / "summary.json");
  if (!error_.empty()) throw RecorderError(error_);
}

std::uint64_t Recorder::written() const {
  std::lock_guard lock(mutex_);
  return written_;
}

}  // namespace carmd
