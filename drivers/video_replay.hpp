#pragma once
// A video file played back as the frame grabber it was captured from, and its
// angulation track as the C-arm interface: frames at their container timestamps,
// samples at theirs, both on a Pacer (real time, or a StepClock for bench runs).
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/image.hpp"
#include "core/mailbox.hpp"
#include "core/pacer.hpp"
#include "core/source.hpp"
#include "drivers/angulation_track.hpp"
#include "drivers/replay_time.hpp"
#include "drivers/video_file.hpp"

namespace carmd::drivers {

class VideoReplayFrameSource final : public Source<Frame>, private PacedSource {
 public:
  // `frames`: total frames to play (the video again from its start after its end, as
  // replayTime loops); 0: the video once. A damaged frame is played marked corrupt; a
  // reader that fails ends the stream (logged), as the end of the file would.
  VideoReplayFrameSource(std::string path, std::optional<VideoCrop> crop, Pacer& pacer, std::uint64_t frames = 0);
  std::string name() const override { return "video-replay:" + path_; }
  std::optional<Frame> next() override;
  void stop() override { pacer_.stop(); }
  // Every frame's time from the first (0), as the container says.
  const std::vector<TimeNs>& frameOffsets() const { return offsets_; }
  const VideoInfo& info() const { return reader_->info(); }

 private:
  std::string path_;
  std::optional<VideoCrop> crop_;
  std::unique_ptr<VideoReader> reader_;
  std::vector<TimeNs> offsets_;
  std::uint64_t total_;
  std::uint64_t k_ = 0;
};

class TrackReplayAngulationSource final : public Source<Timed<Angulation>>, private PacedSource {
 public:
  // `loops` times the track, each loop `loop_ns` after the one before (the video's own
  // loop length, replayTime(offsets, n)), so that a looped video keeps its geometry.
  TrackReplayAngulationSource(std::string path, std::vector<TrackSample> track, Pacer& pacer,
                              std::uint64_t loops = 1, TimeNs loop_ns = 0);
  std::string name() const override { return "angulation-track:" + path_; }
  std::optional<Timed<Angulation>> next() override;
  void stop() override { pacer_.stop(); }

 private:
  std::string path_;
  std::vector<TrackSample> track_;
  std::uint64_t loops_;
  TimeNs loop_ns_;
  std::uint64_t k_ = 0;
};

}  // namespace carmd::drivers
