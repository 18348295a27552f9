#include "daemon/raw_replay.hpp"

#include <spdlog/spdlog.h>

#include "drivers/replay_time.hpp"
#include "drivers/video_file.hpp"

namespace carmd {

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

RawInputSource::RawInputSource(std::vector<MirrorInput> events, TimeNs recorded_origin, Pacer& pacer, bool step)
    : PacedSource(pacer), events_(std::move(events)), recorded_origin_(recorded_origin), step_(step) {}

std::optional<MirrorInput> RawInputSource::next() {
  if (k_ >= events_.size()) {
    finish();
    return std::nullopt;
  }
  MirrorInput e = events_[k_++];
  e.t_ns = pacer_.origin() + (e.t_ns - recorded_origin_);
  // The loop applies as many events before a frame as the recorded loop did
  // (control.jsonl), so in real time an event may come early, never late: published
  // a little before its time, as angulation is.
  const TimeNs at = step_ ? e.t_ns : e.t_ns - drivers::kAngulationLeadNs;
  if (!pacer_.waitUntil(std::max(at, pacer_.origin()))) {
    finish();
    return std::nullopt;
  }
  return e;
}

}  // namespace carmd
