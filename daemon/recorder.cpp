#include "daemon/recorder.hpp"

#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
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

Recorder::Recorder(std::filesystem::path dir, bool overwrite, RecordOptions options)
    : dir_(std::move(dir)),
      options_(options),
      cell_("recording " + dir_.string()),
      worker_({.queue = WorkerQueue::BoundedFifo, .capacity = kMaxQueued}) {
  checkTarget(dir_, overwrite);
  std::error_code ec;
  if (overwrite) {
    std::filesystem::remove_all(dir_ / "frames", ec);
    std::filesystem::remove(dir_ / "summary.json", ec);
    std::filesystem::remove_all(dir_ / "pacs", ec);  // the old run's DICOM export (drivers/pacs_export.cpp)
  }
  std::filesystem::create_directories(dir_ / "frames", ec);
  if (ec) throw RecorderRefused(dir_.string() + ": cannot create: " + ec.message());
  try {
    jsonl_ = LineFile(dir_ / "frames.jsonl");
  } catch (const std::runtime_error& e) {
    throw RecorderError(e.what());
  }
  cell_.opened();
  worker_.start({.handle = [this](Item& item, std::uint64_t version) -> std::optional<std::monostate> {
    encode(item, version - 1);  // versions count from 1, the files from 0
    return std::monostate{};
  }});
}

// Whatever is queued is still written.
Recorder::~Recorder() {
  worker_.stop(/*finish_queued=*/true);
}

void Recorder::write(cv::Mat bgr, FrameRecord record) {
  worker_.submit({std::move(bgr), std::move(record)});  // waits while kMaxQueued are queued
}

void Recorder::encode(Item& item, std::uint64_t index) {
  bool png_ok = true;
  std::string failure;
  if (index % static_cast<std::uint64_t>(options_.png_every) == 0) {
    char name[32];
    std::snprintf(name, sizeof name, "%06llu.png", static_cast<unsigned long long>(index));
    const auto png = dir_ / "frames" / name;
    bool ok = false;
    try {
      ok = cv::imwrite(png.string(), item.bgr);
    } catch (const cv::Exception& e) {
      failure = e.what();
    }
    if (ok) {
      item.record.png = std::string("frames/") + name;
    } else {
      png_ok = false;
      if (failure.empty()) failure = png.string() + ": write failed";
      std::error_code ec;
      std::filesystem::remove(png, ec);  // no half-written PNG stays behind
    }
  }
  const bool line_ok = jsonl_.append(toJson(item.record).dump() + '\n');
  if (!line_ok) failure = (dir_ / "frames.jsonl").string() + ": write failed: " + std::strerror(errno);
  {
    std::lock_guard lock(mutex_);
    (line_ok ? counters_.recorded : counters_.unrecorded)++;
    if (item.record.png.size()) ++counters_.pngs;
    if (!png_ok) ++counters_.png_failures;
  }
  // While Lost every frame tries again: the first that fits is the recovery.
  if (line_ok && png_ok) {
    if (cell_.state() != DeviceState::Running) cell_.set(DeviceState::Running);
  } else if (cell_.state() != DeviceState::Lost) {
    cell_.set(DeviceState::Lost, failure);
  }
}

void Recorder::finish(nlohmann::json summary) {
  worker_.stop(/*finish_queued=*/true);
  jsonl_.close();
  const DeviceStatus st = status();
  nlohmann::json& recording = summary["recording"] = countersJson();
  recording.update({{"png_every", options_.png_every}, {"losses", st.losses}, {"last_error", st.last_error}});
  const auto tmp = dir_ / "summary.json.tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    out << summary.dump(2) << '\n';
    if (!out) {
      std::error_code ec;
      std::filesystem::remove(tmp, ec);
      throw RecorderError(tmp.string() + ": write failed");
    }
  }
  std::filesystem::rename(tmp, dir_ / "summary.json");
  cell_.set(DeviceState::Stopped);
}

nlohmann::json Recorder::countersJson() const {
  const RecordCounters c = counters();
  return {{"recorded", c.recorded}, {"unrecorded", c.unrecorded}, {"pngs", c.pngs}, {"png_failures", c.png_failures}};
}

std::uint64_t Recorder::written() const {
  std::lock_guard lock(mutex_);
  return counters_.recorded;
}

RecordCounters Recorder::counters() const {
  std::lock_guard lock(mutex_);
  return counters_;
}

}  // namespace carmd
