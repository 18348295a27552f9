#pragma once
// A black-box recording (daemon/raw_format.hpp) read back, and played as the devices
// it came from: each plane's grabber (its frames at their recorded kernel times, with
// their sequence numbers and corrupt flags), its C-arm interface (every sample at its
// time) and the mirror input (every event at its time), all on a Pacer. On a StepClock
// started at the recording's origin the times are the recorded ones, exactly.
#include <Eigen/Core>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/pacer.hpp"
#include "core/source.hpp"
#include "daemon/raw_format.hpp"

namespace carmd {
namespace drivers {
class VideoReader;
}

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
  bool complete = false;  // end.json is there: the run ended cleanly
};

// Whether `path` is a directory holding a raw recording (its manifest.json).
bool isRawRecording(const std::string& path);
// Reads and checks the manifest and every line file; errors name the file, line and key.
RawRecording readRawRecording(const std::string& dir);
// The file a reference names, checked against its recorded SHA-256 (a RawRecordingError
// naming both when it changed or is gone).
std::string checkedReference(const RawReference& ref, const std::string& what);

class RawFrameSource final : public Source<Frame>, private PacedSource {
 public:
  RawFrameSource(const RawRecording& recording, std::size_t plane, Pacer& pacer);
  ~RawFrameSource() override;
  std::string name() const override { return "raw-replay:" + video_; }
  std::optional<Frame> next() override;
  void stop() override { pacer_.stop(); }

 private:
  std::string video_;
  std::vector<RawFrameLine> index_;
  TimeNs recorded_origin_;
  std::unique_ptr<drivers::VideoReader> reader_;
  std::size_t k_ = 0;
};

class RawAngulationSource final : public Source<Timed<Angulation>>, private PacedSource {
 public:
  RawAngulationSource(std::vector<Timed<Angulation>> samples, TimeNs recorded_origin, Pacer& pacer, bool step);
  std::string name() const override { return "raw-replay angulation"; }
  std::optional<Timed<Angulation>> next() override;
  void stop() override { pacer_.stop(); }

 private:
  std::vector<Timed<Angulation>> samples_;
  TimeNs recorded_origin_;
  bool step_;
  std::size_t k_ = 0;
};

class RawInputSource final : public Source<MirrorInput>, private PacedSource {
 public:
  RawInputSource(std::vector<MirrorInput> events, TimeNs recorded_origin, Pacer& pacer);
  std::string name() const override { return "raw-replay mirror input"; }
  std::optional<MirrorInput> next() override;
  void stop() override { pacer_.stop(); }

 private:
  std::vector<MirrorInput> events_;
  TimeNs recorded_origin_;
  std::size_t k_ = 0;
};

}  // namespace carmd
