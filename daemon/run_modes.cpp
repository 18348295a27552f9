// The three run modes: which sources each reads. Everything else (the world, the
// 3D layer, pacing, sinks, device reports) goes through PipelineBuilder, and the
// frames through the one loop in pipeline.cpp.
#include <spdlog/spdlog.h>

#include <filesystem>

#include <Eigen/Geometry>
#include <numbers>

#include "core/progress.hpp"
#include "daemon/commands.hpp"
#include "daemon/json_eigen.hpp"
#include "daemon/pipeline.hpp"
#include "daemon/pipeline_builder.hpp"
#include "daemon/raw_replay.hpp"
#include "drivers/angulation_link.hpp"
#include "drivers/hid_source.hpp"
#include "drivers/v4l2_capture.hpp"
#include "drivers/video_replay.hpp"
#include "drivers/xa_replay.hpp"
#include "sim/faults.hpp"
#include "sim/scenario.hpp"
#include "sim/sources.hpp"

namespace carmd {

namespace {

// The stored (machine-based) model pose of a simulated run: identity, the
// simulator's truth, unless the configuration displaces it so that tracking has
// an error to remove (a rotation about the model centroid and a shift).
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

// One plane's C-arm link (the kind [input] names), reported as a device. A bind the
// policy refuses, a key file that cannot be read: a ConfigError naming the section.
std::unique_ptr<drivers::AngulationLinkSource> angulationLink(PipelineBuilder& build, const Config& config,
                                                              const drivers::UdpAngulationConfig& udp_options,
                                                              const drivers::SerialAngulationConfig& serial_options,
                                                              const std::string& role) {
  std::unique_ptr<drivers::AngulationLinkSource> source;
  if (config.input.angulation == AngulationInput::Udp) {
    drivers::UdpAngulationConfig udp = udp_options;
    udp.link.stale_after_ns = config.carm.staleAfterNs();
    const std::string section = role == "angulation" ? "input.udp" : "biplane.input.udp";
    try {
      source = std::make_unique<drivers::UdpAngulationSource>(udp);
    } catch (const std::invalid_argument& e) {  // the bind policy, the allow list
      throw ConfigError(section + ": " + e.what());
    } catch (const std::runtime_error& e) {  // the key file; a socket that cannot bind
      throw ConfigError(section + ": " + e.what());
    }
  } else {
    drivers::SerialAngulationConfig serial = serial_options;
    serial.link.stale_after_ns = config.carm.staleAfterNs();
    source = std::make_unique<drivers::SerialAngulationSource>(serial);
  }
  const drivers::AngulationLinkSource* carm = source.get();
  build.device({role, [carm] { return carm->status(); }, [carm] {
                  const drivers::LinkStatus ls = carm->linkStatus();
                  const drivers::DeframerCounters& f = ls.counters.frames;
                  return nlohmann::json{{"health", toString(ls.health)},
                                        {"last_rejection", ls.last_rejection},
                                        {"frames", f.frames},
                                        {"samples", f.samples},
                                        {"crc_failures", f.crc_failures},
                                        {"garbage_bytes", f.garbage_bytes},
                                        {"out_of_range", f.out_of_range},
                                        {"clock_jumps", ls.counters.clock_jumps},
                                        {"missed_frames", f.missed_frames},
                                        {"unauthenticated", f.unauthenticated},
                                        {"auth_failures", f.auth_failures},
                                        {"replayed", f.replayed},
                                        {"auth_stale", f.auth_stale},
                                        {"unknown_senders", ls.counters.unknown_senders}};
                }});
  return source;
}

// The simulator's world (phantom, volume, fluoroscopy) from the configuration: the same
// seed gives the same world.
std::shared_ptr<const sim::Scenario> simulatedScenario(const Config& config) {
  spdlog::info("building the simulated world (seed {}, {}^3 voxels of {} mm)", config.sim.phantom.seed,
               config.sim.volume_dim, config.sim.voxel_mm);
  Progress progress("building the simulated world", 1.0);
  progress.set(0.0, "phantom, volume and fluoroscopy");
  return std::make_shared<const sim::Scenario>(sim::buildScenario(config.sim, -config.angulation.table_mm));
}

}  // namespace

int runSimulated(const RunOptions& options, const std::atomic<bool>& stop) {
  const Config& config = options.config;
  PipelineBuilder build(options);
  const std::shared_ptr<const sim::Scenario> scenario = simulatedScenario(config);
  build.keep(scenario);
  // The spot of interest: the model's own, else the phantom's aneurysm (ground truth).
  const VesselModel& model = options.model ? *options.model : scenario->model;
  if (model.spots_of_interest.empty() && scenario->model.spots_of_interest.empty())
    throw std::runtime_error("no spot of interest: the phantom has no aneurysm");
  build.world(model, simulatedMachinePose(config, model), &scenario->model);
  if (config.overlay.renderer == OverlayRenderer::Gl)
    build.renderer(options.volume ? *options.volume : scenario->volume, options.volume.has_value());

  // Trace the start view's rays now, so the first frame is not late by that work.
  scenario->fluoro->lineIntegrals(makeCarmView(config.angulation, config.detector));

  build.pacing(config.run.pacing == Pacing::Step);
  const TimeNs frame_period = periodFromRateNs(config.sim.fps);
  const sim::AngulationTrajectory trajectory = config.move.from(config.angulation);
  // The faults the simulated devices follow (carmd soak), if a schedule is given.
  std::shared_ptr<const sim::FaultSchedule> faults;
  if (!config.sim_devices.faults.empty()) {
    try {
      faults = std::make_shared<const sim::FaultSchedule>(sim::FaultSchedule::load(config.sim_devices.faults));
    } catch (const std::runtime_error& e) {
      throw ConfigError(std::string("sim.devices.faults: ") + e.what());
    }
  }
  const std::string grabber = fmt::format("simulated fluoroscopy {} fps", config.sim.fps);
  auto fluoro_frames = std::make_unique<sim::SimFrameSource>(*scenario->fluoro, trajectory, config.detector,
                                                             config.sim.fps, build.pacer());
  if (scenario->catheter) fluoro_frames->withCatheter(*scenario->catheter, config.sim.catheter_speed_mm_s);
  std::unique_ptr<Source<Frame>> frames;
  if (faults) {
    // A grabber with faults reports its states as the V4L2 driver does (its watchdog too).
    auto faulty = std::make_unique<sim::FaultyFrameSource>(
        std::move(fluoro_frames), faults, grabber,
        static_cast<TimeNs>(config.capture.no_signal_after_intervals * static_cast<double>(frame_period)));
    const sim::FaultyFrameSource* f = faulty.get();
    build.device({"capture", [f] { return f->status(); }, [f] {
                    const sim::FaultyFrameCounters c = f->counters();
                    return nlohmann::json{{"frames", c.frames}, {"lost", c.lost}, {"corrupt", c.corrupt}};
                  }});
    frames = std::move(faulty);
  } else {
    frames = build.reported<Frame>("capture", grabber, "frames", std::move(fluoro_frames));
  }
  build.frames(std::move(frames), [frame_period](std::uint64_t k) { return static_cast<TimeNs>(k) * frame_period; });
  if (config.sim_devices.carm_link) {
    if (config.run.pacing == Pacing::Step)
      throw UsageError("run: sim.devices.carm_link takes the wall clock's angulation: not with step pacing");
    build.angulation(angulationLink(build, config, config.udp, config.serial, "angulation"));
  } else {
    build.angulation(build.reported<Timed<Angulation>>(
        "angulation", fmt::format("simulated C-arm {} Hz", config.carm.update_hz), "samples",
        std::make_unique<sim::SimAngulationSource>(trajectory, config.carm.update_hz, build.pacer())));
  }
  if (config.biplane.enabled) {
    // Plane B: static at its own angulation, exposed between plane A's frames (as a
    // biplane system pulses its two tubes in turn) by its own simulator (another noise).
    sim::FluoroParams fluoro_b = scenario->fluoro->params();
    fluoro_b.seed += 1;
    auto fluoro = std::make_shared<sim::FluoroSimulator>(scenario->volume, fluoro_b);
    build.keep(fluoro);
    const sim::AngulationTrajectory still{config.angulation_b, config.angulation_b};
    fluoro->lineIntegrals(makeCarmView(config.angulation_b, config.detector));
    build.planeB(config.detector,
                 build.reported<Frame>("capture_b", fmt::format("simulated fluoroscopy {} fps", config.sim.fps),
                                       "frames",
                                       std::make_unique<sim::SimFrameSource>(*fluoro, still, config.detector,
                                                                             config.sim.fps, build.pacer(), 0,
                                                                             frame_period / 2)),
                 build.reported<Timed<Angulation>>(
                     "angulation_b", fmt::format("simulated C-arm {} Hz", config.carm.update_hz), "samples",
                     std::make_unique<sim::SimAngulationSource>(still, config.carm.update_hz, build.pacer())));
  }
  if (faults) {
    auto faulty = std::make_unique<sim::FaultyMirrorInputSource>(
        std::make_unique<sim::SimMirrorInputSource>(config.mirror_script, build.pacer()), faults,
        "scripted mirror swing");
    const sim::FaultyMirrorInputSource* m = faulty.get();
    build.device({"mirror", [m] { return m->status(); }, [m] { return nlohmann::json{{"dropped", m->dropped()}}; }});
    build.inputs(std::move(faulty));
  } else {
    build.scriptedInputs();
  }
  build.summary({{"source", "simulator"}});
  Pipeline pipeline = build.build();
  return runPipeline(options, pipeline, stop);
}

int runDevices(const RunOptions& options, const std::atomic<bool>& stop) {
  const Config& config = options.config;
  if (!options.model) throw UsageError("run: a --model is needed with the suite's devices (or use --sim)");
  if (config.run.pacing == Pacing::Step) throw UsageError("run: step pacing is for the simulator and replay only");
  PipelineBuilder build(options);
  build.world(*options.model, Eigen::Matrix4d::Identity());
  if (config.overlay.renderer == OverlayRenderer::Gl && options.volume) build.renderer(*options.volume, true);
  build.pacing(false);

  // One plane's grabber and C-arm link (the kind [input] names), reported as devices.
  auto grabberOf = [&](const drivers::V4l2CaptureOptions& grabber_options, const std::string& role) {
    drivers::V4l2CaptureOptions capture = grabber_options;
    capture.width = config.detector.width;
    capture.height = config.detector.height;
    auto source = std::make_unique<drivers::V4l2CaptureSource>(capture);
    spdlog::info("frames ({}): {}", role, source->name());
    const drivers::V4l2CaptureSource* grabber = source.get();
    build.device({role, [grabber] { return grabber->status(); }, [grabber] {
                    const drivers::CaptureCounters cc = grabber->counters();
                    return nlohmann::json{{"frames", cc.frames},           {"drops", cc.drops},
                                          {"corrupt", cc.corrupt},         {"wrong_size", cc.wrong_size},
                                          {"dequeue_stamped", cc.dequeue_stamped}};
                  }});
    return source;
  };
  build.frames(grabberOf(config.capture, "capture"));
  build.angulation(angulationLink(build, config, config.udp, config.serial, "angulation"));
  if (config.biplane.enabled)
    build.planeB(config.detector, grabberOf(config.capture_b, "capture_b"),
                 angulationLink(build, config, config.udp_b, config.serial_b, "angulation_b"));

  if (config.input.mirror == MirrorInputKind::Hid) {
    drivers::HidSourceConfig hc;
    hc.selector = drivers::HidSelector::parse(config.input.hid_device);
    auto hid = std::make_unique<drivers::HidMirrorSource>(hc);
    const drivers::HidMirrorSource* h = hid.get();
    build.device({"mirror", [h] { return h->status(); }, [h] {
                    const drivers::HidSourceCounters n = h->counters();
                    return nlohmann::json{{"reports", n.reports}, {"events", n.events},
                                          {"last_report_problem", n.last_report_problem}};
                  }});
    build.inputs(std::move(hid));
  } else if (config.input.mirror == MirrorInputKind::Script) {
    build.scriptedInputs();
  } else {
    build.inputs(std::make_unique<IdleSource<MirrorInput>>("no mirror input"));
  }
  build.summary({{"source", "devices"}});
  Pipeline pipeline = build.build();
  return runPipeline(options, pipeline, stop);
}

namespace {

// A video file and its angulation track (or none: never live), as a grabber and a
// C-arm interface. The detector is the video's picture (after the crop) with the
// given pixel spacing, else the configured detector's.
int runVideoReplay(const ReplayOptions& replay, const std::atomic<bool>& stop) {
  RunOptions options = replay.run;
  const VideoReplayOptions& video = *replay.video;
  if (!replay.model) throw UsageError("replay: a --model is needed (the recording has no 3D model)");
  PipelineBuilder build(options);
  Config& config = options.config;
  build.pacing(config.run.pacing == Pacing::Step);
  auto source = std::make_unique<drivers::VideoReplayFrameSource>(video.path, video.crop, build.pacer(),
                                                                  static_cast<std::uint64_t>(config.run.frames));
  const drivers::VideoInfo info = source->info();
  const std::vector<TimeNs> offsets = source->frameOffsets();
  const std::array<double, 2> spacing = video.pixel_spacing_mm.value_or(
      std::array{config.detector.spacing_col_mm, config.detector.spacing_row_mm});
  config.detector = Detector{info.width, info.height, spacing[0], spacing[1], (info.width - 1) / 2.0,
                             (info.height - 1) / 2.0};
  config.sim.fluoro.bits = info.bits;
  if (replay.table_reference)
    spdlog::warn("replay {}: the pose was fitted at a recorded table position, which a video does not have: the "
                 "track's table_mm is taken as the table's move from there", video.path);
  build.world(*replay.model, replay.pose);
  if (config.overlay.renderer == OverlayRenderer::Gl && options.volume) build.renderer(*options.volume, true);
  build.frames(build.reported<Frame>("capture", "replay of " + video.path, "frames", std::move(source)),
               [offsets](std::uint64_t k) { return drivers::replayTime(offsets, k); });
  std::string angulation = "none: no --angulation track, so the overlay is never live";
  if (video.track_path) {
    std::vector<drivers::TrackSample> track = drivers::readAngulationTrack(*video.track_path);
    angulation = *video.track_path + " (" + std::to_string(track.size()) + " samples)";
    build.angulation(build.reported<Timed<Angulation>>(
        "angulation", "track " + *video.track_path, "samples",
        std::make_unique<drivers::TrackReplayAngulationSource>(
            *video.track_path, std::move(track), build.pacer(),
            // As many loops as the video plays (--frames beyond its length loops it).
            config.run.frames > 0 ? (static_cast<std::uint64_t>(config.run.frames) + offsets.size() - 1) / offsets.size()
                                  : 1,
            drivers::replayTime(offsets, offsets.size()))));
  } else {
    spdlog::warn("replay {}: no --angulation track: the overlay is never live (no angulation)", video.path);
    build.angulation(std::make_unique<IdleSource<Timed<Angulation>>>("no angulation track"));
  }
  char spacing_text[96];
  std::snprintf(spacing_text, sizeof spacing_text, "%.4g x %.4g mm (%s)", spacing[0], spacing[1],
                video.pixel_spacing_mm ? "--pixel-spacing" : "the configured [detector]");
  nlohmann::json about = {{"source", "replay"},
                          {"file", std::filesystem::absolute(video.path).string()},
                          {"video", {{"codec", info.codec}, {"pixel_format", info.pixel_format},
                                     {"bits", info.bits}, {"width", info.width}, {"height", info.height}}},
                          {"run_frames", offsets.size()},
                          {"angulation", angulation},
                          {"pixel_spacing", spacing_text},
                          {"start_pose", replay.pose_source},
                          {"soi", replay.model->spots_of_interest.empty() ? "model centroid" : "model spot"},
                          {"renderer", config.overlay.renderer == OverlayRenderer::Gl && options.volume ? "gl" : "cpu"}};
  if (video.crop)
    about["crop"] = {video.crop->x, video.crop->y, video.crop->width, video.crop->height};
  build.scriptedInputs();
  build.summary(about);
  Pipeline pipeline = build.build();
  return runPipeline(options, pipeline, stop);
}

// A black-box recording (carmd run --record-raw DIR) through the same pipeline: its
// frames, angulation and mirror input as the devices they came from, the room's
// requests at the frames they were applied before, the recorded configuration
// (options.config: commandReplay read it), world and stored pose. In step mode on the
// recording's own clock, so that the records are the recorded run's.
int runRawReplay(const ReplayOptions& replay, const std::atomic<bool>& stop) {
  RunOptions options = replay.run;
  const RawRecording& rec = *replay.raw;
  Config& config = options.config;
  config.detector = rec.planes[0].detector;
  config.sim.fluoro.bits = rec.bits;
  config.biplane.enabled = rec.planes.size() == 2;
  PipelineBuilder build(options);
  // The world as the recorded mode built it: the simulator's (its phantom, spots and
  // volume, from the configuration's seed) or the suite's and a replay's (the files).
  const bool simulated = rec.source.value("source", "") == "simulator";
  if (!simulated && !replay.model) throw RawRecordingError(rec.dir.string() + ": the recording names no model file");
  std::shared_ptr<const sim::Scenario> scenario;
  if (simulated) {
    scenario = simulatedScenario(config);
    build.keep(scenario);
  }
  const VesselModel& model = replay.model ? *replay.model : scenario->model;
  build.world(model, rec.machine_pose, scenario ? &scenario->model : nullptr);
  if (config.overlay.renderer == OverlayRenderer::Gl && (options.volume || scenario))
    build.renderer(options.volume ? *options.volume : scenario->volume, options.volume.has_value());
  const bool step = config.run.pacing == Pacing::Step;
  build.pacing(step, step ? std::optional(rec.origin_ns) : std::nullopt);

  const std::string about_dir = rec.dir.string();
  if (rec.planes[0].frames.empty()) throw RawRecordingError(about_dir + ": plane A has no recorded frames");
  // Step mode turns when the recorded step run turned, else at plane A's frames.
  std::vector<TimeNs> offsets;
  if (!rec.steps_ns.empty())
    for (TimeNs t : rec.steps_ns) offsets.push_back(t - rec.origin_ns);
  else
    for (const RawFrameLine& f : rec.planes[0].frames) offsets.push_back(f.t_ns - rec.origin_ns);
  build.frames(build.reported<Frame>("capture", "replay of " + about_dir + " plane A", "frames",
                                     std::make_unique<RawFrameSource>(rec, 0, build.pacer())),
               [offsets](std::uint64_t k) {
                 return k < offsets.size() ? offsets[k] : offsets.back() + static_cast<TimeNs>(k + 1 - offsets.size());
               });
  build.angulation(build.reported<Timed<Angulation>>(
      "angulation", "replay of " + about_dir + " plane A", "samples",
      std::make_unique<RawAngulationSource>(rec.planes[0].angulation, rec.origin_ns, build.pacer(), step)));
  if (rec.planes.size() == 2)
    build.planeB(rec.planes[1].detector,
                 build.reported<Frame>("capture_b", "replay of " + about_dir + " plane B", "frames",
                                       std::make_unique<RawFrameSource>(rec, 1, build.pacer())),
                 build.reported<Timed<Angulation>>(
                     "angulation_b", "replay of " + about_dir + " plane B", "samples",
                     std::make_unique<RawAngulationSource>(rec.planes[1].angulation, rec.origin_ns, build.pacer(), step)));
  build.inputs(build.reported<MirrorInput>("mirror", "replay of " + about_dir + " mirror input", "events",
                                           std::make_unique<RawInputSource>(rec.inputs, rec.origin_ns, build.pacer(), step)));
  options.control_script = std::make_shared<const std::vector<RecordedControl>>(rec.control);
  nlohmann::json frames = nlohmann::json::object();
  for (const RawRecordingPlane& p : rec.planes) frames[p.name] = p.frames.size();
  build.summary({{"source", "replay"},
                 {"file", about_dir},
                 {"raw", {{"recorded", rec.source},
                          {"recorded_pacing", rec.pacing},
                          {"complete", rec.complete},
                          {"frames", frames},
                          {"inputs", rec.inputs.size()},
                          {"controls", rec.control.size()}}}});
  Pipeline pipeline = build.build();
  return runPipeline(options, pipeline, stop);
}

}  // namespace

int runReplay(const ReplayOptions& replay, const std::atomic<bool>& stop) {
  if (replay.raw) return runRawReplay(replay, stop);
  if (replay.video) return runVideoReplay(replay, stop);
  RunOptions options = replay.run;
  if (replay.dicom_paths.empty() || replay.dicom_paths.size() > 2)
    throw UsageError("replay: give one XA run, or two (a biplane pair: plane A, plane B)");
  PipelineBuilder build(options);
  // Each run's table move from the pose's reference position (plane A's run's
  // without one): one table under both planes.
  std::vector<std::shared_ptr<const drivers::XaRun>> runs;
  std::optional<drivers::GeTablePosition> reference = replay.table_reference;
  nlohmann::json table_mm = nlohmann::json::array();
  for (const std::string& path : replay.dicom_paths) {
    drivers::XaRun recorded = drivers::readXaRun(path, replay.run.config.limits);
    if (!reference) reference = recorded.ge_table;
    const Eigen::Vector3d table = drivers::geTableDisplacementLps(recorded.ge_table, *reference);
    for (Angulation& a : recorded.angulation) a.table_mm = table;
    table_mm.push_back(toJson(table));
    runs.push_back(std::make_shared<const drivers::XaRun>(std::move(recorded)));
  }
  const bool biplane = runs.size() == 2;
  Config& config = options.config;
  config.biplane.enabled = biplane;
  config.detector = runs[0]->detector;  // the recording's own geometry, not the configured grabber's
  config.sim.fluoro.bits = runs[0]->frames.front().bits;
  if (!replay.model) throw UsageError("replay: a --model is needed (the recording has no 3D model)");

  build.world(*replay.model, replay.pose);
  if (config.overlay.renderer == OverlayRenderer::Gl && options.volume) build.renderer(*options.volume, true);
  build.pacing(config.run.pacing == Pacing::Step);
  const auto frames = static_cast<std::uint64_t>(config.run.frames);
  // A biplane pair's runs start as they were acquired (or together; pairRuns).
  const drivers::RunPairing pairing = biplane ? drivers::pairRuns(*runs[0], *runs[1]) : drivers::RunPairing{};
  const TimeNs offset_a = std::max<TimeNs>(0, -pairing.b_after_a_ns);
  const TimeNs offset_b = std::max<TimeNs>(0, pairing.b_after_a_ns);
  const auto& run = runs[0];
  const auto replayed = [&](const std::string& role, const std::string& path, auto source) {
    using T = typename decltype(source)::element_type::value_type;
    return build.reported<T>(role, "replay of " + path, role.starts_with("capture") ? "frames" : "samples",
                             std::move(source));
  };
  build.frames(replayed("capture", replay.dicom_paths[0],
                        std::make_unique<drivers::XaReplayFrameSource>(run, build.pacer(), frames, offset_a)),
               [run, offset_a](std::uint64_t k) { return offset_a + drivers::replayTime(*run, k); });
  build.angulation(replayed("angulation", replay.dicom_paths[0],
                            std::make_unique<drivers::XaReplayAngulationSource>(run, build.pacer(), frames, offset_a)));
  nlohmann::json about = {{"source", "replay"},
                          {"file", std::filesystem::absolute(replay.dicom_paths[0]).string()},
                          {"run_frames", run->frames.size()},
                          {"start_pose", replay.pose_source},
                          {"table_mm", table_mm[0]},
                          {"soi", replay.model->spots_of_interest.empty() ? "model centroid" : "model spot"},
                          {"renderer", config.overlay.renderer == OverlayRenderer::Gl && options.volume ? "gl" : "cpu"}};
  if (biplane) {
    const auto& b = runs[1];
    // Plane B's frames are as many as plane A's loop needs: the run once, or looped alongside.
    build.planeB(b->detector,
                 replayed("capture_b", replay.dicom_paths[1],
                          std::make_unique<drivers::XaReplayFrameSource>(b, build.pacer(), frames, offset_b)),
                 replayed("angulation_b", replay.dicom_paths[1],
                          std::make_unique<drivers::XaReplayAngulationSource>(b, build.pacer(), frames, offset_b)));
    about["files"] = {std::filesystem::absolute(replay.dicom_paths[0]).string(),
                      std::filesystem::absolute(replay.dicom_paths[1]).string()};
    about["image_planes"] = {run->image_plane, b->image_plane};
    about["pairing"] = pairing.how;
    about["b_after_a_ms"] = static_cast<double>(pairing.b_after_a_ns) / kNsPerMs;
    about["table_mm_b"] = table_mm[1];
  }
  build.scriptedInputs();
  build.summary(about);
  Pipeline pipeline = build.build();
  return runPipeline(options, pipeline, stop);
}

}  // namespace carmd
