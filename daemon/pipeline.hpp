#pragma once
// `carmd run` and `carmd replay`: the three run modes (run_modes.cpp) build their
// sources and sinks through PipelineBuilder and run the one frame loop
// (pipeline.cpp): sources (one thread each) -> mailboxes -> compositor -> sinks.
#include <Eigen/Core>
#include <array>
#include <atomic>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/vessel_model.hpp"
#include "core/volume.hpp"
#include "daemon/config.hpp"
#include "daemon/raw_format.hpp"
#include "drivers/video_file.hpp"
#include "drivers/xa_run.hpp"
#include "sim/scenario.hpp"

namespace carmd {

struct Live;

struct RunOptions {
  Config config;
  std::optional<std::string> record_dir;
  bool overwrite = false;
  // The model to overlay; empty: the simulated phantom's own centerlines.
  std::optional<VesselModel> model;
  // The volume the 3D layer renders; empty: the simulated phantom's.
  std::optional<Volume> volume;
  // What the surfaces (HTTP API, web page) see and change of the run; may be null.
  Live* live = nullptr;
  // The black-box recording of every input (--record-raw DIR; [record] raw puts it in
  // record_dir/raw), and the files the model and volume came from, which it refers to.
  std::optional<std::string> raw_record_dir;
  std::optional<std::string> model_path, volume_path;
  // A replayed raw recording: the room's requests, applied before the frames they were
  // applied before when recorded.
  std::shared_ptr<const std::vector<RecordedControl>> control_script;
};

// Runs until config.run.frames output frames, the sources end, or `stop` is set
// (SIGINT/SIGTERM). Returns the process exit code.
int runSimulated(const RunOptions& options, const std::atomic<bool>& stop);

// The suite's devices: V4L2 capture, the C-arm link (serial or UDP), HID mirror
// control (or the script, or none), and optionally a V4L2 output; `model` is needed.
int runDevices(const RunOptions& options, const std::atomic<bool>& stop);

// A recorded DICOM XA run through the whole pipeline: its frames at their recorded
// times (or stepped), its per-frame angulation, the model registered from `pose`
// and tracked per frame, the scripted mirror input. run.frames = 0 plays the run
// once. Two runs are a biplane pair (planes A and B, paired by time: pairRuns).
// A video file (grabber capture, screen recording) replayed instead of DICOM runs.
struct VideoReplayOptions {
  std::string path;
  std::optional<std::string> track_path;  // angulation track (JSON lines); none: never live
  std::optional<drivers::VideoCrop> crop;
  std::optional<std::array<double, 2>> pixel_spacing_mm;  // [between columns, between rows]; default [detector]'s
};

struct RawRecording;

struct ReplayOptions {
  RunOptions run;
  std::shared_ptr<const RawRecording> raw;  // a black-box recording, instead of dicom_paths
  std::vector<std::string> dicom_paths;  // plane A's run, then plane B's
  std::optional<VideoReplayOptions> video;  // instead of dicom_paths
  std::optional<VesselModel> model;
  Eigen::Matrix4d pose = Eigen::Matrix4d::Identity();  // model -> patient at the start
  std::string pose_source = "identity";                 // where `pose` came from (summary)
  // The table position `pose` refers to (GE raw); the run's own when absent.
  std::optional<drivers::GeTablePosition> table_reference;
};
int runReplay(const ReplayOptions& options, const std::atomic<bool>& stop);

}  // namespace carmd
