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

Recorder::Recorder(std::filesystem::path dir, bool overwrite)
    : dir_(std::move(dir)), worker_({.queue = WorkerQueue::BoundedFifo, .capacity = kMaxQueued}) {
  checkTarget(dir_, overwrite);
  std::error_code ec;
  if (overwrite) {
    std::filesystem::remove_all(dir_ / "frames", ec);
    std::filesystem::remove(dir_ / "summary.json", ec);
    std::filesystem::remove_all(dir_ / "pacs", ec);  // the old run's DICOM export (drivers/pacs_export.cpp)
  }
  std::filesystem::create_directories(dir_ / "frames", ec);
  if (ec) throw RecorderRefused(dir_.string() + ": cannot create: " + ec.message());
  jsonl_.open(dir_ / "frames.jsonl", std::ios::trunc);
  if (!jsonl_) throw RecorderError((dir_ / "frames.jsonl").string() + ": cannot open for writing");
  worker_.start({.handle = [this](Item& item, std::uint64_t version) -> std::optional<std::monostate> {
    encode(item, version - 1);  // versions count from 1, the files from 0
    return std::monostate{};
  }});
}

// Whatever is queued is still written.
Recorder::~Recorder() { worker_.stop(/*finish_queued=*/true); }

std::string Recorder::error() const {
  std::lock_guard lock(mutex_);
  return error_;
}

void Recorder::write(cv::Mat bgr, FrameRecord record) {
  if (std::string e = error(); !e.empty()) throw RecorderError(e);
  worker_.submit({std::move(bgr), std::move(record)});  // waits while kMaxQueued are queued
}

void Recorder::encode(Item& item, std::uint64_t index) {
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
}

void Recorder::finish(const nlohmann::json& summary) {
  worker_.stop(/*finish_queued=*/true);
  jsonl_.close();
  const auto tmp = dir_ / "summary.json.tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    out << summary.dump(2) << '\n';
    if (!out) throw RecorderError(tmp.string() + ": write failed");
  }
  std::filesystem::rename(tmp, dir_ / "summary.json");
  if (std::string e = error(); !e.empty()) throw RecorderError(e);
}

std::uint64_t Recorder::written() const {
  std::lock_guard lock(mutex_);
  return written_;
}

}  // namespace carmd
