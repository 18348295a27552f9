#pragma once
// A black-box recording (read back by daemon/raw_format.hpp) played as the devices it
// came from: each plane's grabber (its frames at their recorded kernel times, with
// their sequence numbers and corrupt flags), its C-arm interface (every sample at its
// time) and the mirror input (every event at its time), all on a Pacer. On a StepClock
// started at the recording's origin the times are the recorded ones, exactly.
#include <memory>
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
  RawInputSource(std::vector<MirrorInput> events, TimeNs recorded_origin, Pacer& pacer, bool step);
  std::string name() const override { return "raw-replay mirror input"; }
  std::optional<MirrorInput> next() override;
  void stop() override { pacer_.stop(); }

 private:
  std::vector<MirrorInput> events_;
  TimeNs recorded_origin_;
  bool step_;
  std::size_t k_ = 0;
};

}  // namespace carmd
