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
//   DIR/control.jsonl       the room's requests (HTTP, OpenIGTLink) as the loop applied them,
//                           each with the frame it was applied before: {"plane", "seq", ...}
//   DIR/end.json            written last: the counters. Missing: the run did not end
//                           cleanly, and the recording plays up to its last indexed frame.
// Planes B's files are plane-B.*, angulation-B.jsonl. This file holds the line formats,
// both ways, so the recorder and the replay cannot disagree.
#include <Eigen/Core>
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

// The room's requests applied before one frame (plane, seq), in the loop's order:
// settings (key, TOML value), mirror commands, the spot of interest (patient LPS mm).
struct RecordedControl {
  std::string plane = "A";
  std::uint64_t seq = 0;
  std::vector<std::pair<std::string, std::string>> settings;
  std::vector<MirrorInput> mirror;
  std::optional<Eigen::Vector3d> soi_mm;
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

// Every whole line of a JSON-lines file, parsed; a last line cut short (a crash while it
// was written) is left out. Throws RawRecordingError for a bad line before the last.
std::vector<nlohmann::json> readJsonLines(const std::string& path);

// SHA-256 of a file's bytes, hex; throws RawRecordingError if it cannot be read.
std::string sha256File(const std::string& path);

}  // namespace carmd
