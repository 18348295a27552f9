#include "daemon/raw_replay.hpp"

#include <spdlog/spdlog.h>

#include "drivers/replay_time.hpp"
#include "drivers/video_file.hpp"

namespace carmd {
namespace {

// The next recorded sample or event, moved to the replay's time zero and published
// at its time. Step mode: at its time, as it arrived. Real time: a little before, so
// that a frame of that very time finds it however the threads are scheduled (input
// events may come early, never late: the loop applies as many before a frame as the
// recorded loop did, control.jsonl). None once they are all out or the pacer stops.
template <class T>
std::optional<T> nextRecorded(const std::vector<T>& items, std::size_t& k, TimeNs recorded_origin, bool step,
                              Pacer& pacer) {
  if (k >= items.size()) return std::nullopt;
  T item = items[k++];
  item.t_ns = pacer.origin() + (item.t_ns - recorded_origin);
  const TimeNs at = step ? item.t_ns : item.t_ns - drivers::kAngulationLeadNs;
  if (!pacer.waitUntil(std::max(at, pacer.origin()))) return std::nullopt;
  return item;
}

}  // namespace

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
  auto s = nextRecorded(samples_, k_, recorded_origin_, step_, pacer_);
  if (!s) finish();
  return s;
}

RawInputSource::RawInputSource(std::vector<MirrorInput> events, TimeNs recorded_origin, Pacer& pacer, bool step)
    : PacedSource(pacer), events_(std::move(events)), recorded_origin_(recorded_origin), step_(step) {}

std::optional<MirrorInput> RawInputSource::next() {
  auto e = nextRecorded(events_, k_, recorded_origin_, step_, pacer_);
  if (!e) finish();
  return e;
}

}  // namespace carmd
