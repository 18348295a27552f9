#include "daemon/pipeline.hpp"

#include <spdlog/spdlog.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <numbers>
#include <chrono>
#include <memory>
#include <nlohmann/json.hpp>

#include "core/mailbox.hpp"
#include "core/pacer.hpp"
#include "core/source.hpp"
#include "daemon/compositor.hpp"
#include "daemon/recorder.hpp"
#include "registration/tracker.hpp"
#include "render/raycast_scene.hpp"
#include "sim/scenario.hpp"
#include "sim/sources.hpp"

namespace carmd {
sim::ScenarioParams scenarioParams(const Config& c) {
  sim::ScenarioParams p;
  p.phantom.seed = static_cast<std::uint64_t>(c.sim.seed);
  p.phantom.generations = c.sim.generations;
  p.phantom.aneurysm_radius_mm = c.sim.aneurysm_radius_mm;
  p.volume_dim = c.sim.volume_dim;
  p.voxel_mm = c.sim.voxel_mm;
  p.fluoro.bits = c.bits;
  p.fluoro.photons_per_pixel = c.sim.photons_per_pixel;
  p.fluoro.electronic_noise = c.sim.electronic_noise;
  p.fluoro.shutter_radius_frac = c.sim.shutter_radius;
  p.fluoro.seed = static_cast<std::uint64_t>(c.sim.seed) * 7919u + 11u;
  return p;
}

namespace {

sim::AngulationTrajectory trajectory(const Config& c) {
  sim::AngulationTrajectory t;
  t.from = c.angulation;
  t.to = c.angulation;
  t.to.primary_deg = c.move.primary_deg;
  t.to.secondary_deg = c.move.secondary_deg;
  t.moves = c.move.enabled;
  t.start_s = c.move.start_s;
  t.duration_s = c.move.duration_s;
  return t;
}

Eigen::Matrix4d simulatedMachinePose(const Config& c, const VesselModel& model) {
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& p : model.points) centroid += p;
  if (!model.points.empty()) centroid /= static_cast<double>(model.points.size());
  // A fixed oblique axis: the error is reproducible and not about any view's beam.
  const Eigen::Matrix3d R =
      Eigen::AngleAxisd(c.registration.sim_error_deg * std::numbers::pi / 180.0, Eigen::Vector3d(1, 2, 3).normalized())
          .toRotationMatrix();
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = R;
  T.topRightCorner<3, 1>() = centroid - R * centroid + c.registration.sim_error_mm;
  return T;
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double pos = q * static_cast<double>(v.size() - 1);
  const size_t lo = static_cast<size_t>(pos);
  const size_t hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (v[hi] - v[lo]) * (pos - static_cast<double>(lo));
}

}  // namespace

int runSimulated(const RunOptions& options, const std::atomic<bool>& stop) {
  const Config& config = options.config;
  const bool step = config.run.pacing == Pacing::Step;

  // The recording directory is checked before any work and created only once the
  // world is built, so a refusal or a failed start leaves nothing (and no old run lost).
  if (options.record_dir) Recorder::checkTarget(*options.record_dir, options.overwrite);

  spdlog::info("building the simulated world (seed {}, {}^3 voxels of {} mm)", config.sim.seed,
               config.sim.volume_dim, config.sim.voxel_mm);
  const sim::Scenario world = sim::buildScenario(scenarioParams(config), -config.angulation.table_mm);
  const VesselModel& model = options.model ? *options.model : world.model;
  // The spot of interest: the model's own, else the phantom's aneurysm (ground truth).
  const VesselModel& spots = model.spots_of_interest.empty() ? world.model : model;
  if (spots.spots_of_interest.empty()) throw std::runtime_error("no spot of interest: the phantom has no aneurysm");
  const Eigen::Vector3d soi = spots.spots_of_interest.front();
  const double soi_radius_mm = spots.spot_radii_mm.empty() ? 0.0 : spots.spot_radii_mm.front();

  // The 3D layer service owns its EGL context on its own thread. No usable EGL
  // device is a clear error (exit code 1) before anything is recorded.
  std::unique_ptr<LayerRenderer> renderer;
  if (config.overlay.gl) {
    const Volume& volume = options.volume ? *options.volume : world.volume;
    const auto window = options.volume ? valueWindow(volume, config.overlay.value_min, config.overlay.value_max)
                                       : std::pair{0.0, 1.0};  // the phantom holds contrast fractions
    renderer = std::make_unique<LayerRenderer>(volume, window.first, window.second, config.egl_device);
    spdlog::info("3D layer: {} ({}, EGL {})", renderer->eglInfo().gl_renderer, renderer->eglInfo().gl_version,
                 renderer->eglInfo().platform);
  }

  // Trace the start view's rays now, so the first frame is not late by that work.
  world.fluoro->lineIntegrals(makeCarmView(config.angulation, config.detector));

  std::unique_ptr<Pacer> pacer;
  StepClock* step_clock = nullptr;
  if (step) {
    auto clock = std::make_unique<StepClock>();
    step_clock = clock.get();
    pacer = std::move(clock);
  } else {
    pacer = std::make_unique<RealTimePacer>();
  }

  Mailbox<Frame> frames;
  TimedHistory<Angulation> angulation;
  EventQueue<MirrorInput> inputs;

  sim::SimFrameSource frame_source(*world.fluoro, trajectory(config), config.detector, config.sim.fps, *pacer);
  sim::SimAngulationSource carm_source(trajectory(config), config.carm_update_hz, *pacer);
  sim::SimMirrorInputSource input_source(
      {config.mirror.input_hz, config.mirror.azimuth_amplitude_deg, config.mirror.elevation_amplitude_deg,
       config.mirror.period_s},
      *pacer);

  // The stored (machine-based) model pose: identity, the simulator's truth, unless
  // the configuration displaces it so that tracking has an error to remove.
  const Eigen::Matrix4d machine_pose = simulatedMachinePose(config, model);
  std::unique_ptr<RegistrationTracker> tracker;
  if (config.registration.tracking) {
    TrackerParams tp;
    tp.min_vessel_fraction = config.registration.min_vessel_fraction;
    tp.max_from_machine_deg = config.registration.max_from_machine_deg;
    tp.max_from_machine_mm = config.registration.max_from_machine_mm;
    tracker = std::make_unique<RegistrationTracker>(model, machine_pose, tp);
  }

  Compositor compositor(config, model, soi, soi_radius_mm, renderer.get(), step, tracker.get(), machine_pose);

  // Created last, once everything that can fail at start-up has started.
  std::unique_ptr<Recorder> recorder;
  if (options.record_dir) recorder = std::make_unique<Recorder>(*options.record_dir, options.overwrite);
  std::vector<double> latencies_ms;
  std::uint64_t out_count = 0, sequence_gaps = 0, live = 0, stale = 0, hidden = 0;
  std::optional<std::uint64_t> last_seq;
  const TimeNs frame_period = periodFromRateNs(config.sim.fps);
  const TimeNs t_start = monotonicNowNs();

  {
    // Declared after the mailboxes and sources they feed: joined before those go.
    SourceThread<Timed<Angulation>> carm_thread(carm_source, [&](Timed<Angulation> s) { angulation.publish(s); });
    SourceThread<MirrorInput> input_thread(input_source, [&](MirrorInput e) { inputs.publish(e); });
    SourceThread<Frame> frame_thread(frame_source, [&](Frame f) { frames.publish(std::move(f)); },
                                     [&] { frames.close(); });

    const auto limit = static_cast<std::uint64_t>(config.run.frames);
    for (std::uint64_t k = 0; !stop && (limit == 0 || out_count < limit); ++k) {
      std::optional<Frame> frame;
      if (step) {
        step_clock->advanceTo(pacer->origin() + static_cast<TimeNs>(k) * frame_period);
        frame = frames.take();
      } else {
        frame = frames.waitTake(std::chrono::milliseconds(100));
      }
      if (!frame) {
        if (frames.closed()) break;
        continue;
      }
      const TimeNs t_dequeue = monotonicNowNs();
      // Every sequence number missing at the output is a lost frame, whether the
      // source skipped it or the mailbox overwrote it.
      sequence_gaps += frame->sequence - (last_seq ? *last_seq + 1 : 0);
      last_seq = frame->sequence;

      // Step mode runs on virtual time, in which a frame is never late.
      OutputFrame out = compositor.compose(*frame, angulation.validAt(frame->t_capture_ns),
                                           inputs.drainUntil(frame->t_capture_ns),
                                           step ? frame->t_capture_ns : t_dequeue);
      // Step mode runs on virtual time: its latency is the processing time alone.
      const TimeNs now = monotonicNowNs();
      out.t_output_ns = step ? frame->t_capture_ns + (now - t_dequeue) : now;
      out.record["t_output_ns"] = out.t_output_ns;
      latencies_ms.push_back(static_cast<double>(out.t_output_ns - out.t_capture_ns) / kNsPerMs);
      (out.state == OverlayState::Live ? live : out.state == OverlayState::Stale ? stale : hidden)++;
      ++out_count;
      if (recorder) recorder->write(std::move(out.bgr), std::move(out.record));
    }
    pacer->stop();
  }

  const MailboxCounters fc = frames.counters();
  nlohmann::json summary = {
      {"frames_in", fc.published},
      {"frames_out", out_count},
      {"dropped", sequence_gaps},
      {"dropped_mailbox", fc.dropped},
      {"dropped_at_source", sequence_gaps >= fc.dropped ? sequence_gaps - fc.dropped : 0},
      {"left_in_mailbox", fc.published - fc.taken - fc.dropped},
      {"latency_ms", {{"p50", percentile(latencies_ms, 0.50)},
                      {"p95", percentile(latencies_ms, 0.95)},
                      {"p99", percentile(latencies_ms, 0.99)}}},
      {"overlay_states", {{"live", live}, {"stale", stale}, {"hidden", hidden}}},
      {"angulation_samples", angulation.counters().published},
      {"mirror_inputs", inputs.counters().published},
      {"mirror_inputs_dropped", inputs.counters().dropped},
      {"pacing", step ? "step" : "realtime"},
      {"wall_s", static_cast<double>(monotonicNowNs() - t_start) / kNsPerS},
      {"stopped_by_signal", stop.load()},
  };
  if (tracker) {
    const TrackerStats ts = tracker->stats();
    const TrackedRegistration last = tracker->latest();
    summary["registration"] = {{"submitted", ts.submitted}, {"superseded", ts.superseded}, {"skipped", ts.skipped},
                               {"refined", ts.refined},     {"accepted", ts.accepted},     {"failed", ts.failed},
                               {"last_status", toString(last.last_attempt.status)},
                               {"last_reason", last.last_attempt.reason}};
  }
  if (renderer) {
    const LayerRendererStats rs = renderer->stats();
    summary["layer"] = {{"renderer", renderer->eglInfo().gl_renderer}, {"requests", rs.requests},
                        {"renders", rs.renders}, {"superseded", rs.superseded}, {"failures", rs.failures},
                        {"last_error", renderer->lastError()}};
  }
  if (recorder) {
    recorder->finish(summary);
    spdlog::info("recorded {} frames to {}", recorder->written(), recorder->dir().string());
  }
  spdlog::info("frames in {}, out {}, dropped {}, latency p50 {:.2f} ms p99 {:.2f} ms", fc.published, out_count,
               sequence_gaps, percentile(latencies_ms, 0.5), percentile(latencies_ms, 0.99));
  return 0;
}

}  // namespace carmd
