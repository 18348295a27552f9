#pragma once
// Simulated devices for CI and demos. Each implements the same Source<T> a real
// driver does; a Pacer decides when the next value is due (wall clock or step).
#include <cstdint>
#include <vector>

#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/mailbox.hpp"
#include "core/mirror_controller.hpp"
#include "core/options.hpp"
#include "core/pacer.hpp"
#include "core/source.hpp"
#include "sim/catheter.hpp"
#include "sim/fluoro.hpp"

namespace carmd::sim {

// The simulated C-arm's motion: static at `from`, or a move from `from` to `to`
// starting at start_s and lasting duration_s (moving is reported meanwhile).
struct AngulationTrajectory {
  Angulation from;
  Angulation to;
  bool moves = false;
  double start_s = 0.0;
  double duration_s = 0.0;

  Angulation at(double t_s) const;
};

// A configured C-arm move ([carm.move]): from the start angulation to these angles.
struct CarmMove {
  bool enabled = false;
  double primary_deg = -20.0;  // target angles
  double secondary_deg = 0.0;
  double start_s = 5.0;
  double duration_s = 3.0;

  AngulationTrajectory from(const Angulation& start) const {
    AngulationTrajectory t{start, start, enabled, start_s, duration_s};
    t.to.primary_deg = primary_deg;
    t.to.secondary_deg = secondary_deg;
    return t;
  }

  template <class V>
  void visitFields(V& v) {
    v.field("enabled", enabled, "");
    v.field("primary_deg", primary_deg, "target angles", Range{-180, 180});
    v.field("secondary_deg", secondary_deg, "", Range{-90, 90});
    v.field("start_s", start_s, "when the motion starts, seconds from the start of the run", Range{0, 1e6});
    v.field("duration_s", duration_s, "", Range{0, 1e6});
  }
};


// The frame grabber's twin: fluoroscopy exposed at the trajectory's geometry,
// stamped like a V4L2 buffer (monotonic capture time, sequence number). Frame k is
// exposed at offset_ns + k / fps (a biplane system's second plane pulses between
// the first's frames).
class SimFrameSource final : public Source<Frame>, private PacedSource {
 public:
  SimFrameSource(FluoroSimulator& fluoro, AngulationTrajectory trajectory, Detector detector, double fps,
                 Pacer& pacer, std::uint64_t max_frames = 0, TimeNs offset_ns = 0);
  std::string name() const override { return "sim-fluoro"; }
  std::optional<Frame> next() override;
  void stop() override { pacer_.stop(); }
  // A catheter in the beam, its tip at path.tipAt(t, speed) (the path outlives the source).
  void withCatheter(const CatheterPath& path, double speed_mm_s) {
    catheter_ = &path;
    catheter_speed_mm_s_ = speed_mm_s;
  }

 private:
  FluoroSimulator& fluoro_;
  const CatheterPath* catheter_ = nullptr;
  double catheter_speed_mm_s_ = 0.0;
  AngulationTrajectory trajectory_;
  Detector detector_;
  TimeNs period_ns_;
  std::uint64_t max_frames_;
  TimeNs offset_ns_;
  std::uint64_t sequence_ = 0;
};

// The C-arm interface's twin: angulation samples at `rate_hz`.
class SimAngulationSource final : public Source<Timed<Angulation>>, private PacedSource {
 public:
  SimAngulationSource(AngulationTrajectory trajectory, double rate_hz, Pacer& pacer);
  std::string name() const override { return "sim-carm"; }
  std::optional<Timed<Angulation>> next() override;
  void stop() override { pacer_.stop(); }

 private:
  AngulationTrajectory trajectory_;
  TimeNs period_ns_;
  std::uint64_t k_ = 0;
};

// Scripted mirror input: the same MirrorInput events a HID controller produces.
// The default script snaps the mirror to the spot of interest and orbits it.
struct MirrorScript {
  double rate_hz = 30.0;
  // The mirror swings back and forth about its start azimuth (so it stays on the
  // side of the spot of interest it started on, in the field of view) while its
  // elevation swings at twice the rate.
  double azimuth_amplitude_deg = 60.0;
  double elevation_amplitude_deg = 20.0;
  double period_s = 16.0;

  // The configured script ([mirror]).
  template <class V>
  void visitFields(V& v) {
    v.field("input_hz", rate_hz, "rate of the scripted mirror input in simulation", Range{1, 1000});
    v.field("azimuth_amplitude_deg", azimuth_amplitude_deg,
            "scripted input: the orbit swings this far either side of azimuth_deg", Range{0, 180});
    v.field("elevation_amplitude_deg", elevation_amplitude_deg,
            "scripted input: elevation swing (at twice the azimuth's rate)", Range{0, 75});
    v.field("period_s", period_s, "scripted input: one azimuth swing back and forth", Range{0.5, 3600});
  }
};

class SimMirrorInputSource final : public Source<MirrorInput>, private PacedSource {
 public:
  SimMirrorInputSource(MirrorScript script, Pacer& pacer);
  std::string name() const override { return "sim-mirror-input"; }
  std::optional<MirrorInput> next() override;
  void stop() override { pacer_.stop(); }

 private:
  MirrorScript script_;
  TimeNs period_ns_;
  std::uint64_t k_ = 0;
  std::vector<MirrorInput> pending_;  // several events may share one tick
};

}  // namespace carmd::sim
