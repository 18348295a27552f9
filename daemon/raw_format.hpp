#pragma once
// The black-box recording (carmd run ... --record-raw DIR, or [record] raw): everything
// that came in, so that `carmd replay DIR` runs it through the same pipeline again.
//
//   DIR/manifest.json       written first (atomically): the format, each plane's detector
//                           and files, the pacer's origin, the world (model and volume
//                           references with their SHA-256, the stored pose), the source
//   DIR/config.toml         the run's effective configuration, every key
//   DIR/plane-A.mkv         every frame plane A's grabber delivered (before the mailbox:
//                           frames the loop never took are kept), FFV1 at its bit depth
//   DIR/plane-A.jsonl       one line per frame in that video, in its order:
//                           {"seq", "t_ns", "corrupt"} (the exact kernel timestamp:
//                           Matroska keeps milliseconds). A line is written only once its
//                           frame is on disk, so after a crash every line has its frame.
//   DIR/angulation-A.jsonl  every C-arm sample: {"t_ns", Angulation's fields}
//   DIR/inputs.jsonl        every mirror input event (HID, the script): {"t_ns", "action", "a", "b"}
//   DIR/steps.jsonl         a step run's loop turns {"t_ns"}: the replay steps at the same times
//   DIR/control.jsonl       what the loop applied before a frame: the room's requests (HTTP,
//                           OpenIGTLink) and how many input events: {"plane", "seq", ...}
//   DIR/end.json            written last: the counters. Missing: the run did not end
//                           cleanly, and the recording plays up to its last indexed frame.
// Plane B's files are plane-B.*, angulation-B.jsonl. This file holds the line formats,
// both ways, and the recording read back (manifest and lines, checked), so the recorder
// (raw_recorder.hpp) and the replay (raw_replay.hpp) cannot disagree.
#include <Eigen/Core>
#include <filesystem>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "core/error.hpp"
#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/mailbox.hpp"
#include "core/mirror_controller.hpp"

namespace carmd {

inline constexpr const char* kRawFormat = "carmd-raw-recording";
inline constexpr int kRawFormatVersion = 1;

// A recording that cannot be read: the message names the file, the line and the key.
class RawRecordingError : public InputError {
 public:
  explicit RawRecordingError(const std::string& what) : InputError(what, "raw recording") {}
};

// One line of plane-X.jsonl.
struct RawFrameLine {
  std::uint64_t seq = 0;
  TimeNs t_ns = 0;
  bool corrupt = false;
};

// What the loop applied before one frame (plane, seq) besides the frame itself, in its
// order: the room's settings (key, TOML value), mirror commands and spot of interest
// (patient LPS mm), then `inputs` mirror input events (the next ones of inputs.jsonl:
// in real time an event can reach the loop a frame after its time, and the replay
// applies it where the run did).
struct RecordedControl {
  std::string plane = "A";
  std::uint64_t seq = 0;
  std::vector<std::pair<std::string, std::string>> settings;
  std::vector<MirrorInput> mirror;
  std::optional<Eigen::Vector3d> soi_mm;
  std::size_t inputs = 0;
  bool empty() const { return settings.empty() && mirror.empty() && !soi_mm && inputs == 0; }
};

nlohmann::json rawLine(const RawFrameLine& f);
nlohmann::json rawLine(const Timed<Angulation>& s);
nlohmann::json rawLine(const MirrorInput& e);
nlohmann::json rawLine(const RecordedControl& c);
nlohmann::json toJson(const Detector& d);

// `where` names the file and line in the error ("DIR/inputs.jsonl:12").
RawFrameLine rawFrameLine(const nlohmann::json& j, const std::string& where);
Timed<Angulation> rawAngulationLine(const nlohmann::json& j, const std::string& where);
MirrorInput rawInputLine(const nlohmann::json& j, const std::string& where);
RecordedControl rawControlLine(const nlohmann::json& j, const std::string& where);
Detector detectorFromJson(const nlohmann::json& j, const std::string& where);

// Every whole line of a JSON-lines file, parsed, with its line number; a last line
// without its newline (a crash while it was written) is left out. Throws
// RawRecordingError naming the file and line for a line that is not JSON.
struct JsonLine {
  std::size_t number = 0;
  nlohmann::json value;
};
std::vector<JsonLine> readJsonLines(const std::string& path);

struct RawRecordingPlane {
  std::string name;
  Detector detector;
  std::filesystem::path video;
  std::vector<RawFrameLine> frames;  // the index: the frames on disk
  std::vector<Timed<Angulation>> angulation;
};

// A model or volume the recording refers to; no path: the simulator's phantom.
struct RawReference {
  std::optional<std::string> path;
  std::string sha256;
};

struct RawRecording {
  std::filesystem::path dir;
  std::filesystem::path config_path;
  std::vector<RawRecordingPlane> planes;  // A (and B)
  TimeNs origin_ns = 0;
  std::string pacing;   // "step", "realtime": how it was recorded
  nlohmann::json source;  // the mode and what it read
  RawReference model, volume;
  Eigen::Matrix4d machine_pose = Eigen::Matrix4d::Identity();
  int bits = 8;
  std::vector<MirrorInput> inputs;
  std::vector<RecordedControl> control;
  std::vector<TimeNs> steps_ns;  // a step run's loop turns, in time order (steps.jsonl)
  bool complete = false;  // end.json is there: the run ended cleanly
};

// Whether `path` is a directory holding a raw recording (its manifest.json).
bool isRawRecording(const std::string& path);
// Reads and checks the manifest and every line file; errors name the file, line and key.
RawRecording readRawRecording(const std::string& dir);
// The file a reference names, checked against its recorded SHA-256 (a RawRecordingError
// naming both when it changed or is gone).
std::string checkedReference(const RawReference& ref, const std::string& what);

// SHA-256 of a file's bytes, hex; throws RawRecordingError if it cannot be read.
std::string sha256File(const std::string& path);

}  // namespace carmd
