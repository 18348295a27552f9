#pragma once
// The subcommands behind main.cpp's command line.
#include <atomic>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/error.hpp"

namespace carmd {

// Bad usage that the flag parser cannot see (exit code 2).
class UsageError : public InputError {
 public:
  using InputError::InputError;
};

struct RunFlags {
  bool sim = false;
  std::optional<std::string> config_path;
  std::optional<std::string> model_path;
  std::optional<std::string> volume_path;
  std::optional<long> frames;
  std::optional<std::string> pacing;
  std::optional<std::string> record_dir;
  std::optional<std::string> raw_record_dir;  // --record-raw: the black-box recording of every input
  bool overwrite = false;
  std::optional<std::string> encoding;
  std::optional<long> seed;
  std::optional<double> primary_deg;
  std::optional<double> secondary_deg;
  std::vector<std::string> sets;
  // carmd replay of a video file
  std::optional<std::string> angulation_track;
  std::optional<std::string> crop;
  std::vector<double> pixel_spacing_mm;  // one value, or [between columns, between rows]
};

struct RenderFlags {
  std::string volume_path;
  std::string out_path;
  std::optional<std::string> config_path;
  std::optional<double> primary_deg, secondary_deg;
  int size = 512;
  bool no_mirror = false;
  std::vector<double> soi;  // x y z, LPS mm; empty: the volume's centre
  std::vector<std::string> sets;
};

struct GeometryFlags {
  std::optional<std::string> config_path;
  std::optional<double> primary_deg, secondary_deg, sid_mm, sod_mm;
};

struct ExportFlags {
  std::string dir;
  std::optional<std::string> config_path;
  std::optional<long> seed;
};

// `carmd replay FILE`: flags.model_path is required; `pose_path` or a registration first.
int commandReplay(const RunFlags& flags, const std::vector<std::string>& dicom_paths,
                  const std::optional<std::string>& pose_path,
                  const std::atomic<bool>& stop);
// `carmd sim angulation`: the C-arm interface's twin on a real wire (bench, VM rig).
int commandSimAngulation(const std::optional<std::string>& udp, const std::optional<std::string>& serial, int baud,
                         double rate_hz, double seconds, const std::optional<std::string>& config_path,
                         const std::optional<std::string>& key_file, const std::atomic<bool>& stop);
int commandRun(const RunFlags& flags, const std::atomic<bool>& stop);
int commandConfig(const std::optional<std::string>& check_path);
int commandDevices(bool json);
int commandRender(const RenderFlags& flags);
// The frames of an XA run as a lossless video (FFV1 in Matroska) and, with `track_path`,
// its angulation as the track `carmd replay VIDEO --angulation` reads.
int commandXaToVideo(const std::string& path, const std::string& video_path,
                     const std::optional<std::string>& track_path);
int commandXaInfo(const std::string& path, bool frames_only);
int commandGeometry(const GeometryFlags& flags);
int commandSimExport(const ExportFlags& flags);

}  // namespace carmd
