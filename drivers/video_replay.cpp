#include "drivers/video_replay.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>

namespace carmd::drivers {

VideoReplayFrameSource::VideoReplayFrameSource(std::string path, std::optional<VideoCrop> crop, Pacer& pacer,
                                               std::uint64_t frames)
    : PacedSource(pacer),
      path_(std::move(path)),
      crop_(crop),
      reader_(std::make_unique<VideoReader>(path_, crop_)),
      offsets_(reader_->info().frame_offsets_ns),
      total_(frames == 0 ? offsets_.size() : frames) {}

std::optional<Frame> VideoReplayFrameSource::next() {
  if (k_ >= total_) {
    finish();
    return std::nullopt;
  }
  // Decode first, then wait for the frame's time: decoding is not added to its latency.
  // Nothing may escape (this is the source's thread): a reader that fails ends the
  // stream there, logged, after the frames before it were played.
  std::optional<VideoReader::Decoded> decoded;
  try {
    decoded = reader_->next();
    if (!decoded && k_ % offsets_.size() == 0 && k_ > 0) {  // looping: the video again
      reader_ = std::make_unique<VideoReader>(path_, crop_);
      decoded = reader_->next();
    }
  } catch (const std::exception& e) {
    spdlog::error("replay: {} (the video ends here, after {} frames)", e.what(), k_);
    decoded.reset();
  }
  if (!decoded) {
    finish();
    return std::nullopt;
  }
  // The frame's place in the index: a decoder that dropped frames (H.264 before a
  // recovery point, HEVC's RASL pictures) gives the next one, which keeps its own time
  // and sequence number (the gap is counted as drops). A time the index does not hold
  // is not trusted: the frame is played in the next slot, marked corrupt.
  const std::uint64_t n = offsets_.size();
  bool corrupt = decoded->damaged;
  if (decoded->offset_ns >= 0 && decoded->offset_ns != offsets_[k_ % n]) {
    std::uint64_t j = k_ % n;
    while (j < n && offsets_[j] < decoded->offset_ns) ++j;
    if (j < n && offsets_[j] == decoded->offset_ns) {
      spdlog::warn("replay {}: the decoder gave no frame for {} index entries", path_, j - k_ % n);
      k_ += j - k_ % n;
    } else {
      spdlog::warn("replay {}: frame {} has a time the index does not hold: marked corrupt", path_, k_ + 1);
      corrupt = true;
    }
  }
  const TimeNs t = pacer_.origin() + replayTime(offsets_, k_);
  if (k_ >= total_ || !pacer_.waitUntil(t)) {
    finish();
    return std::nullopt;
  }
  Frame f;
  f.image = std::move(decoded->image);
  f.corrupt = corrupt;  // never shown as live
  f.t_capture_ns = t;
  f.sequence = k_++;
  return f;
}

TrackReplayAngulationSource::TrackReplayAngulationSource(std::string path, std::vector<TrackSample> track,
                                                         Pacer& pacer, std::uint64_t loops, TimeNs loop_ns)
    : PacedSource(pacer), path_(std::move(path)), track_(std::move(track)), loops_(std::max<std::uint64_t>(1, loops)),
      loop_ns_(loop_ns) {}

std::optional<Timed<Angulation>> TrackReplayAngulationSource::next() {
  if (track_.empty() || k_ >= loops_ * track_.size()) {
    finish();
    return std::nullopt;
  }
  const TrackSample& sample = track_[k_ % track_.size()];
  const TimeNs t = pacer_.origin() + static_cast<TimeNs>(k_ / track_.size()) * loop_ns_ + sample.t_ns;
  if (!pacer_.waitUntil(std::max(t - kAngulationLeadNs, pacer_.origin()))) {
    finish();
    return std::nullopt;
  }
  ++k_;
  return Timed<Angulation>{t, sample.angulation};
}

}  // namespace carmd::drivers
