#include "daemon/raw_recorder.hpp"

#include <spdlog/spdlog.h>

#include <cerrno>
#include <cstring>
#include <fstream>

#include "daemon/json_eigen.hpp"
#include "daemon/recorder.hpp"
#include "drivers/video_file.hpp"

namespace carmd {

struct RawRecorder::Plane {
  std::string name;
  std::unique_ptr<drivers::VideoWriter> video;  // made at the first frame (its size and bits)
  bool broken = false;                          // a write failed: no more frames into this file
  int index_file = 0, angulation_file = 0;
  TimeNs last_offset_ns = -1;  // in the video (Matroska: whole, increasing milliseconds)
  std::uint64_t video_bytes = 0;
};

namespace {

// Written next to its final name, then renamed: never half a file.
void writeAtomically(const std::filesystem::path& path, const std::string& text) {
  const auto tmp = path.string() + ".tmp";
  {
    std::ofstream out(tmp, std::ios::trunc | std::ios::binary);
    out << text;
    out.flush();
    if (!out) throw RecorderError(tmp + ": write failed");
  }
  std::filesystem::rename(tmp, path);
}

}  // namespace

void RawRecorder::checkTarget(const std::filesystem::path& dir, bool overwrite) {
  std::error_code ec;
  if (std::filesystem::exists(dir / "manifest.json", ec) && !overwrite)
    throw RecorderRefused(dir.string() + ": already holds a raw recording (manifest.json); use --overwrite to replace it");
  Recorder::checkTarget(dir, true);  // a directory, or one that can be made
}

RawRecorder::RawRecorder(std::filesystem::path dir, bool overwrite, const RawRecordingStart& start,
                         const RecordOptions& options)
    : dir_(std::move(dir)),
      options_(options),
      step_(start.step),
      origin_ns_(start.origin_ns),
      cell_("raw recording " + dir_.string()),
      // Room for the frames the option allows and the lines between them.
      worker_({.queue = WorkerQueue::BoundedFifo, .capacity = static_cast<std::size_t>(options.raw_queue_frames) * 8}) {
  checkTarget(dir_, overwrite);
  std::error_code ec;
  if (overwrite)
    for (const char* name : {"manifest.json", "config.toml", "plane-A.mkv", "plane-A.jsonl", "plane-B.mkv",
                             "plane-B.jsonl", "angulation-A.jsonl", "angulation-B.jsonl", "inputs.jsonl",
                             "control.jsonl", "steps.jsonl", "end.json"})
      std::filesystem::remove(dir_ / name, ec);
  std::filesystem::create_directories(dir_, ec);
  if (ec) throw RecorderRefused(dir_.string() + ": cannot create: " + ec.message());

  std::vector<std::string> files;
  nlohmann::json planes = nlohmann::json::array();
  for (const auto& [name, detector] : start.planes) {
    auto plane = std::make_unique<Plane>();
    plane->name = name;
    plane->index_file = static_cast<int>(files.size());
    files.push_back("plane-" + name + ".jsonl");
    plane->angulation_file = static_cast<int>(files.size());
    files.push_back("angulation-" + name + ".jsonl");
    planes.push_back({{"name", name}, {"detector", toJson(detector)}, {"video", "plane-" + name + ".mkv"},
                      {"index", "plane-" + name + ".jsonl"}, {"angulation", "angulation-" + name + ".jsonl"}});
    planes_.push_back(std::move(plane));
  }
  inputs_file_ = static_cast<int>(files.size());
  files.push_back("inputs.jsonl");
  control_file_ = static_cast<int>(files.size());
  files.push_back("control.jsonl");
  if (step_) {
    steps_file_ = static_cast<int>(files.size());
    files.push_back("steps.jsonl");
  }
  counters_.frames.assign(planes_.size(), 0);
  counters_.frames_dropped.assign(planes_.size(), 0);
  counters_.frames_lost.assign(planes_.size(), 0);
  counters_.samples.assign(planes_.size(), 0);

  auto reference = [](const std::optional<std::string>& path) -> nlohmann::json {
    if (!path) return {{"source", "simulator"}};
    return {{"path", std::filesystem::absolute(*path).string()}, {"sha256", sha256File(*path)}};
  };
  const nlohmann::json manifest = {
      {"format", kRawFormat},
      {"version", kRawFormatVersion},
      {"config", "config.toml"},
      {"planes", planes},
      {"inputs", "inputs.jsonl"},
      {"control", "control.jsonl"},
      {"steps", step_ ? nlohmann::json("steps.jsonl") : nlohmann::json()},
      {"origin_ns", start.origin_ns},
      {"pacing", start.step ? "step" : "realtime"},
      {"source", start.source},
      {"model", reference(start.model_path)},
      {"volume", reference(start.volume_path)},
      {"machine_pose", rowMajor(start.machine_pose)},
      {"bits", start.config.sim.fluoro.bits},
  };
  writeAtomically(dir_ / "config.toml", configToml(start.config));
  for (const std::string& f : files) {
    try {
      lines_.emplace_back(dir_ / f);
    } catch (const std::runtime_error& e) {
      throw RecorderError(e.what());
    }
  }
  writeAtomically(dir_ / "manifest.json", manifest.dump(2) + "\n");
  cell_.opened();
  worker_.start({.handle = [this](Item& item, std::uint64_t) -> std::optional<std::monostate> {
    write(item);
    return std::monostate{};
  }});
}

RawRecorder::~RawRecorder() {
  try {
    finish();
  } catch (const std::exception& e) {
    spdlog::error("raw recording {}: {}", dir_.string(), e.what());
  }
}

void RawRecorder::frame(std::size_t plane, const Frame& f) {
  if (plane >= planes_.size()) return;
  const auto limit = static_cast<std::size_t>(options_.raw_queue_frames);
  bool room = true;
  {
    std::unique_lock lock(queue_mutex_);
    // Real time: never wait for the disk (the source must not block). Step mode waits
    // for room: virtual time does not run away, and memory stays bounded.
    if (step_) queue_cv_.wait(lock, [&] { return frames_queued_ < limit || stopped_writing_ || worker_.stopping(); });
    room = frames_queued_ < limit;
    if (room) ++frames_queued_;
  }
  const auto count = [&](std::vector<std::uint64_t> RawRecordCounters::*which) {
    std::lock_guard lock(mutex_);
    ++(counters_.*which)[plane];
  };
  if (stopped_writing_) {
    if (room) frameDone();
    return count(&RawRecordCounters::frames_lost);
  }
  if (!room) return count(&RawRecordCounters::frames_dropped);
  Item item = FrameItem{plane, f};
  if ((step_ ? worker_.submit(std::move(item)) : worker_.trySubmit(std::move(item))) == 0) {
    frameDone();
    count(&RawRecordCounters::frames_dropped);
  }
}

void RawRecorder::frameDone() {
  {
    std::lock_guard lock(queue_mutex_);
    --frames_queued_;
  }
  queue_cv_.notify_all();
}

void RawRecorder::step(TimeNs t_ns) {
  if (steps_file_ >= 0) submitLine(steps_file_, nlohmann::json{{"t_ns", t_ns}}.dump() + "\n");
}

void RawRecorder::submitLine(int file, std::string line) {
  if (!stopped_writing_) {
    Item item = LineItem{file, std::move(line)};
    if ((step_ ? worker_.submit(std::move(item)) : worker_.trySubmit(std::move(item))) != 0) return;
  }
  std::lock_guard lock(mutex_);
  ++counters_.lines_lost;
}

void RawRecorder::angulation(std::size_t plane, const Timed<Angulation>& sample) {
  if (plane < planes_.size()) submitLine(planes_[plane]->angulation_file, rawLine(sample).dump() + "\n");
}

void RawRecorder::input(const MirrorInput& event) { submitLine(inputs_file_, rawLine(event).dump() + "\n"); }

void RawRecorder::control(const RecordedControl& applied) {
  submitLine(control_file_, rawLine(applied).dump() + "\n");
}

bool RawRecorder::withinLimit(std::uint64_t more) {
  std::uint64_t bytes;
  {
    std::lock_guard lock(mutex_);
    bytes = counters_.bytes;
  }
  if (static_cast<double>(bytes + more) <= options_.raw_max_mb * 1024.0 * 1024.0) return true;
  lose("the raw recording reached record.raw_max_mb (" + std::to_string(options_.raw_max_mb) +
       " MB): nothing more is recorded");
  return false;
}

void RawRecorder::lose(const std::string& why) {
  if (!stopped_writing_.exchange(true)) {
    spdlog::error("raw recording {}: {}", dir_.string(), why);
    cell_.set(DeviceState::Lost, why);
  }
  queue_cv_.notify_all();
}

bool RawRecorder::appendLine(int file, const std::string& line) {
  LineFile& out = lines_[static_cast<std::size_t>(file)];
  if (!out.append(line)) {
    lose("writing " + (dir_ / "").string() + " failed: " + std::strerror(errno));
    return false;
  }
  std::lock_guard lock(mutex_);
  counters_.bytes += line.size();
  return true;
}

void RawRecorder::write(Item& item) {
  if (auto* f = std::get_if<FrameItem>(&item)) {
    try {
      writeFrame(*f);
    } catch (const std::exception& e) {  // nothing escapes the worker: the frame is lost, counted
      lose(e.what());
      std::lock_guard lock(mutex_);
      ++counters_.frames_lost[f->plane];
    }
    frameDone();
    return;
  }
  auto& l = std::get<LineItem>(item);
  const bool ok = !stopped_writing_ && withinLimit(l.line.size()) && appendLine(l.file, l.line);
  std::lock_guard lock(mutex_);
  if (!ok) {
    ++counters_.lines_lost;
  } else if (l.file == inputs_file_) {
    ++counters_.inputs;
  } else if (l.file == control_file_) {
    ++counters_.controls;
  } else {
    for (std::size_t p = 0; p < planes_.size(); ++p)
      if (planes_[p]->angulation_file == l.file) ++counters_.samples[p];
  }
}

void RawRecorder::writeFrame(FrameItem& item) {
  Plane& plane = *planes_[item.plane];
  const Frame& f = item.frame;
  const auto lost = [&] {
    std::lock_guard lock(mutex_);
    ++counters_.frames_lost[item.plane];
  };
  const std::uint64_t frame_bytes = f.image.pixels.size() * (f.image.bits > 8 ? 2 : 1);
  if (stopped_writing_ || plane.broken || !withinLimit(frame_bytes)) return lost();
  const auto path = dir_ / ("plane-" + plane.name + ".mkv");
  try {
    if (!plane.video) plane.video = std::make_unique<drivers::VideoWriter>(path.string(), f.image.width, f.image.height,
                                                                           f.image.bits);
    // The video's own times are whole, increasing milliseconds; the exact time is the index's.
    TimeNs offset = std::max<TimeNs>(0, f.t_capture_ns - origin_ns_) / kNsPerMs * kNsPerMs;
    if (plane.last_offset_ns >= 0 && offset <= plane.last_offset_ns) offset = plane.last_offset_ns + kNsPerMs;
    plane.video->write(f.image, offset);
    plane.video->flush();
    plane.last_offset_ns = offset;
  } catch (const std::exception& e) {
    plane.broken = true;
    lose(e.what());
    return lost();
  }
  std::error_code ec;
  const std::uint64_t size = std::filesystem::file_size(path, ec);
  if (!ec) {
    std::lock_guard lock(mutex_);
    counters_.bytes += size - std::min(size, plane.video_bytes);
    plane.video_bytes = size;
  }
  if (!appendLine(plane.index_file, rawLine(RawFrameLine{f.sequence, f.t_capture_ns, f.corrupt}).dump() + "\n"))
    return lost();
  {
    std::lock_guard lock(mutex_);
    ++counters_.frames[item.plane];
  }
  if (cell_.state() != DeviceState::Running && !stopped_writing_) cell_.set(DeviceState::Running);
}

void RawRecorder::finish() {
  if (worker_.stopping() && cell_.state() == DeviceState::Stopped) return;
  worker_.stop(/*finish_queued=*/true);
  queue_cv_.notify_all();
  for (auto& plane : planes_) {
    try {
      if (plane->video) plane->video->close();
    } catch (const std::exception& e) {
      lose(e.what());
    }
  }
  for (LineFile& f : lines_) f.close();
  const DeviceStatus st = status();
  nlohmann::json end = countersJson();
  end["complete"] = !stopped_writing_.load();
  end["last_error"] = st.last_error;
  try {
    writeAtomically(dir_ / "end.json", end.dump(2) + "\n");
  } catch (const std::exception& e) {
    spdlog::error("raw recording {}: {}", dir_.string(), e.what());
  }
  cell_.set(DeviceState::Stopped);
}

RawRecordCounters RawRecorder::counters() const {
  std::lock_guard lock(mutex_);
  return counters_;
}

nlohmann::json RawRecorder::countersJson() const {
  const RawRecordCounters c = counters();
  nlohmann::json planes = nlohmann::json::object();
  for (std::size_t p = 0; p < planes_.size(); ++p)
    planes[planes_[p]->name] = {{"frames", c.frames[p]}, {"frames_dropped", c.frames_dropped[p]},
                                {"frames_lost", c.frames_lost[p]}, {"samples", c.samples[p]}};
  return {{"planes", planes}, {"inputs", c.inputs}, {"controls", c.controls}, {"lines_lost", c.lines_lost},
          {"bytes", c.bytes}};
}

}  // namespace carmd
