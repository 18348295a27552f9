#include "daemon/raw_replay.hpp"

#include <spdlog/spdlog.h>

#include <fstream>

#include "drivers/replay_time.hpp"
#include "drivers/video_file.hpp"

namespace carmd {
namespace {

std::string where(const std::filesystem::path& file, std::size_t line) {
  return file.string() + ":" + std::to_string(line);
}

template <class T, class F>
std::vector<T> readLines(const std::filesystem::path& file, F parse) {
  std::vector<T> out;
  std::size_t n = 0;
  for (const nlohmann::json& j : readJsonLines(file.string())) out.push_back(parse(j, where(file, ++n)));
  return out;
}

std::string text(const nlohmann::json& m, const char* key, const std::string& file) {
  if (!m.contains(key) || !m[key].is_string()) throw RawRecordingError(file + ": no \"" + key + "\" text");
  return m[key].get<std::string>();
}

// A file the manifest names: inside the recording, no path of its own.
std::filesystem::path member(const std::filesystem::path& dir, const nlohmann::json& m, const char* key,
                             const std::string& file) {
  const std::string name = text(m, key, file);
  if (name.empty() || name.find('/') != std::string::npos || name.starts_with("."))
    throw RawRecordingError(file + ": \"" + key + "\" names a file outside the recording: " + name);
  return dir / name;
}

RawReference reference(const nlohmann::json& m, const char* key, const std::string& file) {
  if (!m.contains(key) || !m[key].is_object()) throw RawRecordingError(file + ": no \"" + key + "\"");
  const nlohmann::json& r = m[key];
  if (r.contains("source") && r["source"] == "simulator") return {};
  return {text(r, "path", file + " " + key), text(r, "sha256", file + " " + key)};
}

}  // namespace

bool isRawRecording(const std::string& path) {
  std::error_code ec;
  return std::filesystem::is_directory(path, ec) && std::filesystem::exists(std::filesystem::path(path) / "manifest.json", ec);
}

RawRecording readRawRecording(const std::string& dir_text) {
  RawRecording r;
  r.dir = std::filesystem::absolute(dir_text);
  const auto manifest_path = r.dir / "manifest.json";
  const std::string file = manifest_path.string();
  nlohmann::json m;
  {
    std::ifstream in(manifest_path);
    if (!in) throw RawRecordingError(file + ": cannot be read (not a raw recording?)");
    try {
      m = nlohmann::json::parse(in);
    } catch (const nlohmann::json::exception& e) {
      throw RawRecordingError(file + ": not JSON (" + std::string(e.what()) + ")");
    }
  }
  if (!m.is_object() || m.value("format", "") != kRawFormat)
    throw RawRecordingError(file + ": \"format\" is not " + std::string(kRawFormat));
  if (m.value("version", 0) != kRawFormatVersion)
    throw RawRecordingError(file + ": version " + m.value("version", nlohmann::json()).dump() + " is not " +
                            std::to_string(kRawFormatVersion) + ", which this carmd reads");
  r.config_path = member(r.dir, m, "config", file);
  r.pacing = text(m, "pacing", file);
  if (!m.contains("origin_ns") || !m["origin_ns"].is_number_integer()) throw RawRecordingError(file + ": no \"origin_ns\"");
  r.origin_ns = m["origin_ns"].get<TimeNs>();
  r.source = m.value("source", nlohmann::json::object());
  r.model = reference(m, "model", file);
  r.volume = reference(m, "volume", file);
  r.bits = m.value("bits", 8);
  if (r.bits < 1 || r.bits > 16) throw RawRecordingError(file + ": \"bits\" is outside 1..16");
  const nlohmann::json& pose = m.value("machine_pose", nlohmann::json());
  if (!pose.is_array() || pose.size() != 4) throw RawRecordingError(file + ": \"machine_pose\" is not 4 rows");
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) {
      if (!pose[i].is_array() || pose[i].size() != 4 || !pose[i][j].is_number())
        throw RawRecordingError(file + ": \"machine_pose\" is not 4 x 4 numbers");
      r.machine_pose(i, j) = pose[i][j].get<double>();
    }
  if (!m.contains("planes") || !m["planes"].is_array() || m["planes"].empty() || m["planes"].size() > 2)
    throw RawRecordingError(file + ": \"planes\" is not one or two planes");
  for (const nlohmann::json& p : m["planes"]) {
    RawRecordingPlane plane;
    plane.name = text(p, "name", file);
    plane.detector = detectorFromJson(p.value("detector", nlohmann::json()), file + " planes " + plane.name);
    plane.video = member(r.dir, p, "video", file);
    plane.frames = readLines<RawFrameLine>(member(r.dir, p, "index", file), rawFrameLine);
    plane.angulation = readLines<Timed<Angulation>>(member(r.dir, p, "angulation", file), rawAngulationLine);
    r.planes.push_back(std::move(plane));
  }
  r.inputs = readLines<MirrorInput>(member(r.dir, m, "inputs", file), rawInputLine);
  r.control = readLines<RecordedControl>(member(r.dir, m, "control", file), rawControlLine);
  std::error_code ec;
  r.complete = std::filesystem::exists(r.dir / "end.json", ec);
  return r;
}

std::string checkedReference(const RawReference& ref, const std::string& what) {
  if (!ref.path) throw RawRecordingError(what + ": the recording's is the simulator's, not a file");
  const std::string now = sha256File(*ref.path);
  if (now != ref.sha256)
    throw RawRecordingError(what + " " + *ref.path + " is not the file recorded (SHA-256 " + now + ", recorded " +
                            ref.sha256 + ")");
  return *ref.path;
}

RawFrameSource::RawFrameSource(const RawRecording& recording, std::size_t plane, Pacer& pacer)
    : PacedSource(pacer),
      video_(recording.planes.at(plane).video.string()),
      index_(recording.planes.at(plane).frames),
      recorded_origin_(recording.origin_ns) {
  if (!index_.empty()) reader_ = std::make_unique<drivers::VideoReader>(video_);
}

RawFrameSource::~RawFrameSource() = default;

std::optional<Frame> RawFrameSource::next() {
  // The index holds only frames that reached the disk; a video cut short by a crash
  // ends the stream at its last whole frame. Nothing escapes this thread.
  std::optional<drivers::VideoReader::Decoded> decoded;
  if (k_ < index_.size()) {
    try {
      decoded = reader_->next();
    } catch (const std::exception& e) {
      spdlog::error("replay: {} (the recording ends here, after {} frames)", e.what(), k_);
    }
    if (!decoded) spdlog::warn("replay {}: the video ends after {} of the index's {} frames", video_, k_, index_.size());
  }
  if (!decoded) {
    finish();
    return std::nullopt;
  }
  const RawFrameLine& line = index_[k_++];
  const TimeNs t = pacer_.origin() + (line.t_ns - recorded_origin_);
  if (!pacer_.waitUntil(t)) {
    finish();
    return std::nullopt;
  }
  Frame f;
  f.image = std::move(decoded->image);
  f.t_capture_ns = t;
  f.sequence = line.seq;
  f.corrupt = line.corrupt || decoded->damaged;
  return f;
}

RawAngulationSource::RawAngulationSource(std::vector<Timed<Angulation>> samples, TimeNs recorded_origin,
                                         Pacer& pacer, bool step)
    : PacedSource(pacer), samples_(std::move(samples)), recorded_origin_(recorded_origin), step_(step) {}

std::optional<Timed<Angulation>> RawAngulationSource::next() {
  if (k_ >= samples_.size()) {
    finish();
    return std::nullopt;
  }
  Timed<Angulation> s = samples_[k_++];
  s.t_ns = pacer_.origin() + (s.t_ns - recorded_origin_);
  // Step mode: published at its time, as it arrived; real time a little before, so
  // that a frame of that very time finds it however the threads are scheduled.
  const TimeNs at = step_ ? s.t_ns : s.t_ns - drivers::kAngulationLeadNs;
  if (!pacer_.waitUntil(std::max(at, pacer_.origin()))) {
    finish();
    return std::nullopt;
  }
  return s;
}

RawInputSource::RawInputSource(std::vector<MirrorInput> events, TimeNs recorded_origin, Pacer& pacer)
    : PacedSource(pacer), events_(std::move(events)), recorded_origin_(recorded_origin) {}

std::optional<MirrorInput> RawInputSource::next() {
  if (k_ >= events_.size()) {
    finish();
    return std::nullopt;
  }
  MirrorInput e = events_[k_++];
  e.t_ns = pacer_.origin() + (e.t_ns - recorded_origin_);
  if (!pacer_.waitUntil(std::max(e.t_ns, pacer_.origin()))) {
    finish();
    return std::nullopt;
  }
  return e;
}

}  // namespace carmd
