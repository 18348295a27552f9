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
#include "daemon/json_eigen.hpp"
#include "daemon/recorder.hpp"
#include "registration/tracker.hpp"
#include "render/display_sink.hpp"
#include "render/raycast_scene.hpp"
#include "sim/scenario.hpp"
#include "sim/sources.hpp"
#include "drivers/angulation_link.hpp"
#include "drivers/hid_source.hpp"
#include "drivers/v4l2_capture.hpp"
#include "drivers/v4l2_output.hpp"
#include "drivers/xa_replay.hpp"
#include "daemon/commands.hpp"
#include <functional>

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
  const Eigen::Vector3d centroid = model.centroid();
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

namespace {

// What one run overlays and the sources it reads; the same loop serves the
// simulator, recorded runs and (later) the suite's devices.
struct PipelineWorld {
  const VesselModel* model = nullptr;
  Eigen::Vector3d soi = Eigen::Vector3d::Zero();  // model frame
  double soi_radius_mm = 0.0;
  Eigen::Matrix4d machine_pose = Eigen::Matrix4d::Identity();
};

struct PipelineSources {
  Source<Frame>* frames = nullptr;
  Source<Timed<Angulation>>* angulation = nullptr;
  Source<MirrorInput>* inputs = nullptr;
  std::function<TimeNs(std::uint64_t)> step_time;  // step mode: when output frame k is due, from the origin
};

struct PipelineSinks {
  drivers::V4l2OutputSink* v4l2 = nullptr;           // composited frames out as a camera, or null
  DisplaySink* display = nullptr;                    // a window or the KMS screen, or null
  std::function<nlohmann::json()> device_summary;  // device counters and states for summary.json
};

int runPipeline(const RunOptions& options, const PipelineWorld& world, LayerRenderer* renderer, Pacer& pacer,
                StepClock* step_clock, const PipelineSources& sources, const std::atomic<bool>& stop,
                nlohmann::json summary, const PipelineSinks& sinks = {}) {
  const Config& config = options.config;
  const bool step = step_clock != nullptr;
  const VesselModel& model = *world.model;

  Mailbox<Frame> frames;
  TimedHistory<Angulation> angulation;
  EventQueue<MirrorInput> inputs;

  std::unique_ptr<RegistrationTracker> tracker;
  if (config.registration.tracking) {
    TrackerParams tp;
    tp.min_vessel_fraction = config.registration.min_vessel_fraction;
    tp.max_from_machine_deg = config.registration.max_from_machine_deg;
    tp.max_from_machine_mm = config.registration.max_from_machine_mm;
    tracker = std::make_unique<RegistrationTracker>(model, world.machine_pose, tp);
  }
  Compositor compositor(config, model, world.soi, world.soi_radius_mm, renderer, step, tracker.get(),
                        world.machine_pose);

  // Created last, once everything that can fail at start-up has started.
  std::unique_ptr<Recorder> recorder;
  if (options.record_dir) recorder = std::make_unique<Recorder>(*options.record_dir, options.overwrite);
  std::vector<double> latencies_ms;
  std::uint64_t out_count = 0, sequence_gaps = 0, live = 0, stale = 0, hidden = 0;
  std::optional<std::uint64_t> last_seq;
  const TimeNs t_start = monotonicNowNs();

  {
    // Declared after the mailboxes and sources they feed: joined before those go.
    SourceThread<Timed<Angulation>> carm_thread(*sources.angulation,
                                                [&](Timed<Angulation> s) { angulation.publish(s); });
    SourceThread<MirrorInput> input_thread(*sources.inputs, [&](MirrorInput e) { inputs.publish(e); });
    SourceThread<Frame> frame_thread(*sources.frames, [&](Frame f) { frames.publish(std::move(f)); },
                                     [&] { frames.close(); });

    const auto limit = static_cast<std::uint64_t>(config.run.frames);
    for (std::uint64_t k = 0; !stop && (limit == 0 || out_count < limit); ++k) {
      std::optional<Frame> frame;
      if (step) {
        step_clock->advanceTo(pacer.origin() + sources.step_time(k));
        frame = frames.take();
        if (!frame && frames.closed()) break;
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
      if (sinks.v4l2) sinks.v4l2->submit(out.bgr);  // converts a copy; never waits for the device
      if (sinks.display) sinks.display->show(out.bgr);  // a copy for its present thread
      if (recorder) recorder->write(std::move(out.bgr), std::move(out.record));
    }
    pacer.stop();
  }

  const MailboxCounters fc = frames.counters();
  summary.update({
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
  });
  if (tracker) {
    const TrackerStats ts = tracker->stats();
    const TrackedRegistration last = tracker->latest();
    summary["registration"] = {{"submitted", ts.submitted}, {"superseded", ts.superseded}, {"skipped", ts.skipped},
                               {"refined", ts.refined},     {"accepted", ts.accepted},     {"failed", ts.failed},
                               {"last_status", toString(last.last_attempt.status)},
                               {"last_reason", last.last_attempt.reason}};
  }
  if (sinks.device_summary) summary["devices"] = sinks.device_summary();
  if (sinks.display) {
    const DisplayCounters dc = sinks.display->counters();
    summary["display"] = {{"kind", config.output.display},  {"state", toString(sinks.display->state())},
                          {"reason", sinks.display->stateReason()}, {"accepted", dc.accepted},
                          {"presented", dc.presented},       {"superseded", dc.superseded},
                          {"rejected", dc.rejected}};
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

std::unique_ptr<LayerRenderer> makeRenderer(const Config& config, const Volume& volume, bool automatic_window) {
  const auto window = automatic_window ? valueWindow(volume, config.overlay.value_min, config.overlay.value_max)
                                       : std::pair{0.0, 1.0};  // the phantom holds contrast fractions
  auto renderer = std::make_unique<LayerRenderer>(volume, window.first, window.second, config.egl_device);
  spdlog::info("3D layer: {} ({}, EGL {})", renderer->eglInfo().gl_renderer, renderer->eglInfo().gl_version,
               renderer->eglInfo().platform);
  return renderer;
}

struct PacerChoice {
  std::unique_ptr<Pacer> pacer;
  StepClock* step_clock = nullptr;
};

PacerChoice makePacing(bool step) {
  PacerChoice p;
  if (step) {
    auto clock = std::make_unique<StepClock>();
    p.step_clock = clock.get();
    p.pacer = std::move(clock);
  } else {
    p.pacer = std::make_unique<RealTimePacer>();
  }
  return p;
}

// A model from a file: its own spot of interest, else its centroid.
PipelineWorld worldOf(const VesselModel& model, const Eigen::Matrix4d& pose) {
  PipelineWorld world;
  world.model = &model;
  world.machine_pose = pose;
  if (!model.spots_of_interest.empty()) {
    world.soi = model.spots_of_interest.front();
    world.soi_radius_mm = model.spot_radii_mm.empty() ? 0.0 : model.spot_radii_mm.front();
  } else {
    world.soi = model.centroid();
  }
  return world;
}

// The composited frames as a V4L2 camera (e.g. into v4l2loopback), if configured.
std::unique_ptr<drivers::V4l2OutputSink> openV4l2Output(const Config& config) {
  if (config.output.v4l2_device.empty()) return nullptr;
  drivers::V4l2OutputOptions out;
  out.device = config.output.v4l2_device;
  out.width = config.detector.width;
  out.height = config.detector.height;
  out.format = *drivers::parseOutputPixelFormat(config.output.v4l2_format);
  out.fps = config.input.v4l2_fps;
  return std::make_unique<drivers::V4l2OutputSink>(out);
}

// The configured display: a window for the bench or the KMS screen for the kiosk.
std::unique_ptr<DisplaySink> openDisplaySink(const Config& config) {
  if (config.output.display == "none") return nullptr;
  DisplayOptions d;
  d.kind = config.output.display;
  d.drm_device = config.output.drm_device;
  d.connector = config.output.connector;
  d.width = config.output.window_width;
  d.height = config.output.window_height;
  d.fullscreen = config.output.fullscreen;
  return openDisplay(d);
}

nlohmann::json outputSummary(const Config& config, const drivers::V4l2OutputSink& sink) {
  const drivers::OutputCounters oc = sink.counters();
  return {{"device", config.output.v4l2_device}, {"submitted", oc.submitted}, {"written", oc.written},
          {"superseded", oc.superseded},         {"not_ready", oc.not_ready}, {"errors", oc.errors}};
}

sim::MirrorScript mirrorScript(const Config& c) {
  return {c.mirror.input_hz, c.mirror.azimuth_amplitude_deg, c.mirror.elevation_amplitude_deg, c.mirror.period_s};
}

}  // namespace

int runSimulated(const RunOptions& options, const std::atomic<bool>& stop) {
  const Config& config = options.config;

  // The recording directory is checked before any work and created only once the
  // world is built, so a refusal or a failed start leaves nothing (and no old run lost).
  if (options.record_dir) Recorder::checkTarget(*options.record_dir, options.overwrite);

  spdlog::info("building the simulated world (seed {}, {}^3 voxels of {} mm)", config.sim.seed,
               config.sim.volume_dim, config.sim.voxel_mm);
  const sim::Scenario scenario = sim::buildScenario(scenarioParams(config), -config.angulation.table_mm);
  PipelineWorld world;
  world.model = options.model ? &*options.model : &scenario.model;
  // The spot of interest: the model's own, else the phantom's aneurysm (ground truth).
  const VesselModel& spots = world.model->spots_of_interest.empty() ? scenario.model : *world.model;
  if (spots.spots_of_interest.empty()) throw std::runtime_error("no spot of interest: the phantom has no aneurysm");
  world.soi = spots.spots_of_interest.front();
  world.soi_radius_mm = spots.spot_radii_mm.empty() ? 0.0 : spots.spot_radii_mm.front();
  // The stored (machine-based) model pose: identity, the simulator's truth, unless
  // the configuration displaces it so that tracking has an error to remove.
  world.machine_pose = simulatedMachinePose(config, *world.model);

  // The 3D layer service owns its EGL context on its own thread. No usable EGL
  // device is a clear error (exit code 1) before anything is recorded.
  std::unique_ptr<LayerRenderer> renderer;
  if (config.overlay.gl)
    renderer = makeRenderer(config, options.volume ? *options.volume : scenario.volume, options.volume.has_value());

  // Trace the start view's rays now, so the first frame is not late by that work.
  scenario.fluoro->lineIntegrals(makeCarmView(config.angulation, config.detector));

  PacerChoice pacing = makePacing(config.run.pacing == Pacing::Step);
  sim::SimFrameSource frame_source(*scenario.fluoro, trajectory(config), config.detector, config.sim.fps,
                                   *pacing.pacer);
  sim::SimAngulationSource carm_source(trajectory(config), config.carm_update_hz, *pacing.pacer);
  sim::SimMirrorInputSource input_source(mirrorScript(config), *pacing.pacer);
  const TimeNs frame_period = periodFromRateNs(config.sim.fps);
  PipelineSources sources{&frame_source, &carm_source, &input_source,
                          [frame_period](std::uint64_t k) { return static_cast<TimeNs>(k) * frame_period; }};
  const std::unique_ptr<drivers::V4l2OutputSink> v4l2_out = openV4l2Output(config);
  const std::unique_ptr<DisplaySink> display = openDisplaySink(config);
  PipelineSinks sinks{v4l2_out.get(), display.get(), {}};
  return runPipeline(options, world, renderer.get(), *pacing.pacer, pacing.step_clock, sources, stop,
                     {{"source", "simulator"}}, sinks);
}

int runDevices(const RunOptions& options, const std::atomic<bool>& stop) {
  const Config& config = options.config;
  if (!options.model) throw UsageError("run: a --model is needed with the suite's devices (or use --sim)");
  if (config.run.pacing == Pacing::Step) throw UsageError("run: step pacing is for the simulator and replay only");
  if (options.record_dir) Recorder::checkTarget(*options.record_dir, options.overwrite);
  const PipelineWorld world = worldOf(*options.model, Eigen::Matrix4d::Identity());

  std::unique_ptr<LayerRenderer> renderer;
  if (config.overlay.gl && options.volume) renderer = makeRenderer(config, *options.volume, true);

  drivers::V4l2CaptureOptions capture;
  capture.device = config.input.v4l2_device;
  capture.width = config.detector.width;
  capture.height = config.detector.height;
  capture.fps = config.input.v4l2_fps;
  capture.buffers = config.input.v4l2_buffers;
  capture.no_signal_after_intervals = config.input.no_signal_after_frames;
  capture.formats.clear();
  for (const std::string& f : config.input.v4l2_formats) capture.formats.push_back(*drivers::parseCapturePixelFormat(f));
  drivers::V4l2CaptureSource frame_source(capture);
  spdlog::info("frames: {}", frame_source.name());

  drivers::AngulationLinkOptions link;
  link.stale_after_ns = static_cast<TimeNs>(config.stale_after_ms * kNsPerMs);
  std::unique_ptr<drivers::AngulationLinkSource> carm_source;
  if (config.input.angulation == "udp") {
    drivers::UdpAngulationConfig udp;
    udp.bind_address = config.input.udp_bind;
    udp.port = static_cast<std::uint16_t>(config.input.udp_port);
    udp.link = link;
    carm_source = std::make_unique<drivers::UdpAngulationSource>(udp);
  } else {
    drivers::SerialAngulationConfig serial;
    serial.device_path = config.input.serial_device;
    serial.baud = config.input.serial_baud;
    serial.link = link;
    carm_source = std::make_unique<drivers::SerialAngulationSource>(serial);
  }

  RealTimePacer pacer;
  std::unique_ptr<Source<MirrorInput>> input_source;
  drivers::HidMirrorSource* hid = nullptr;
  if (config.input.mirror == "hid") {
    drivers::HidSourceConfig hc;
    hc.selector = drivers::HidSelector::parse(config.input.hid_device);
    auto source = std::make_unique<drivers::HidMirrorSource>(hc);
    hid = source.get();
    input_source = std::move(source);
  } else if (config.input.mirror == "script") {
    input_source = std::make_unique<sim::SimMirrorInputSource>(mirrorScript(config), pacer);
  } else {
    input_source = std::make_unique<IdleSource<MirrorInput>>("no mirror input");
  }

  std::unique_ptr<drivers::V4l2OutputSink> v4l2_out = openV4l2Output(config);

  const std::unique_ptr<DisplaySink> display = openDisplaySink(config);
  PipelineSinks sinks;
  sinks.v4l2 = v4l2_out.get();
  sinks.display = display.get();
  sinks.device_summary = [&] {
    const drivers::CaptureCounters cc = frame_source.counters();
    const DeviceStatus cs = frame_source.status();
    const drivers::LinkStatus ls = carm_source->linkStatus();
    nlohmann::json d = {
        {"capture", {{"device", frame_source.format().path}, {"state", toString(cs.state)},
                     {"frames", cc.frames}, {"drops", cc.drops}, {"corrupt", cc.corrupt}, {"wrong_size", cc.wrong_size},
                     {"reopens", cs.reopens}, {"no_signal", cs.no_signals}, {"dequeue_stamped", cc.dequeue_stamped},
                     {"last_error", cs.last_error}}},
        {"angulation", {{"link", carm_source->name()}, {"health", toString(ls.health)},
                        {"last_problem", carm_source->status().last_error}, {"last_rejection", ls.last_rejection}}},
    };
    if (hid) d["mirror"] = {{"state", toString(hid->status().state)}, {"problem", hid->status().reason}};
    if (v4l2_out) d["v4l2_output"] = outputSummary(config, *v4l2_out);
    return d;
  };
  PipelineSources sources{&frame_source, carm_source.get(), input_source.get(), {}};
  return runPipeline(options, world, renderer.get(), pacer, nullptr, sources, stop, {{"source", "devices"}}, sinks);
}

int runReplay(const ReplayOptions& replay, const std::atomic<bool>& stop) {
  RunOptions options = replay.run;
  if (options.record_dir) Recorder::checkTarget(*options.record_dir, options.overwrite);
  drivers::XaRun recorded = drivers::readXaRun(replay.dicom_path);
  // The run's table move from the pose's reference position (none without one).
  const Eigen::Vector3d table =
      drivers::geTableDisplacementLps(recorded.ge_table, replay.table_reference.value_or(recorded.ge_table));
  for (Angulation& a : recorded.angulation) a.table_mm = table;
  auto run = std::make_shared<const drivers::XaRun>(std::move(recorded));
  Config& config = options.config;
  config.detector = run->detector;  // the recording's own geometry, not the configured grabber's
  config.bits = run->frames.front().bits;
  if (!replay.model) throw UsageError("replay: a --model is needed (the recording has no 3D model)");

  PipelineWorld world = worldOf(*replay.model, replay.pose);

  std::unique_ptr<LayerRenderer> renderer;
  if (config.overlay.gl && options.volume) renderer = makeRenderer(config, *options.volume, true);

  PacerChoice pacing = makePacing(config.run.pacing == Pacing::Step);
  const auto frames = static_cast<std::uint64_t>(config.run.frames);
  drivers::XaReplayFrameSource frame_source(run, *pacing.pacer, frames);
  drivers::XaReplayAngulationSource carm_source(run, *pacing.pacer, frames);
  sim::SimMirrorInputSource input_source(mirrorScript(config), *pacing.pacer);
  PipelineSources sources{&frame_source, &carm_source, &input_source,
                          [run](std::uint64_t k) { return drivers::replayTime(*run, k); }};
  std::unique_ptr<drivers::V4l2OutputSink> v4l2_out = openV4l2Output(config);
  const std::unique_ptr<DisplaySink> display = openDisplaySink(config);
  PipelineSinks sinks;
  sinks.v4l2 = v4l2_out.get();
  sinks.display = display.get();
  if (v4l2_out) sinks.device_summary = [&] { return nlohmann::json{{"v4l2_output", outputSummary(config, *v4l2_out)}}; };
  nlohmann::json summary = {{"source", "replay"},
                            {"file", replay.dicom_path},
                            {"run_frames", run->frames.size()},
                            {"start_pose", replay.pose_source},
                            {"table_mm", toJson(table)},
                            {"soi", world.model->spots_of_interest.empty() ? "model centroid" : "model spot"},
                            {"renderer", renderer ? "gl" : "cpu"}};
  return runPipeline(options, world, renderer.get(), *pacing.pacer, pacing.step_clock, sources, stop, summary, sinks);
}

}  // namespace carmd
