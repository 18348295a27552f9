// The three run modes: which sources each reads. Everything else (the world, the
// 3D layer, pacing, sinks, device reports) goes through PipelineBuilder, and the
// frames through the one loop in pipeline.cpp.
#include <spdlog/spdlog.h>

#include <Eigen/Geometry>
#include <numbers>

#include "daemon/commands.hpp"
#include "daemon/json_eigen.hpp"
#include "daemon/pipeline.hpp"
#include "daemon/pipeline_builder.hpp"
#include "drivers/angulation_link.hpp"
#include "drivers/hid_source.hpp"
#include "drivers/v4l2_capture.hpp"
#include "drivers/xa_replay.hpp"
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

}  // namespace

int runSimulated(const RunOptions& options, const std::atomic<bool>& stop) {
  const Config& config = options.config;
  PipelineBuilder build(options);
  spdlog::info("building the simulated world (seed {}, {}^3 voxels of {} mm)", config.sim.phantom.seed,
               config.sim.volume_dim, config.sim.voxel_mm);
  auto scenario = std::make_shared<const sim::Scenario>(
      sim::buildScenario(config.sim, -config.angulation.table_mm));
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
  build.frames(std::make_unique<sim::SimFrameSource>(*scenario->fluoro, trajectory, config.detector,
                                                     config.sim.fps, build.pacer()),
               [frame_period](std::uint64_t k) { return static_cast<TimeNs>(k) * frame_period; });
  build.angulation(std::make_unique<sim::SimAngulationSource>(trajectory, config.carm.update_hz, build.pacer()));
  build.scriptedInputs();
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

  drivers::V4l2CaptureOptions capture = config.capture;
  capture.width = config.detector.width;
  capture.height = config.detector.height;
  auto frame_source = std::make_unique<drivers::V4l2CaptureSource>(capture);
  spdlog::info("frames: {}", frame_source->name());
  const drivers::V4l2CaptureSource* grabber = frame_source.get();
  build.device({"capture", [grabber] { return grabber->status(); }, [grabber] {
                  const drivers::CaptureCounters cc = grabber->counters();
                  return nlohmann::json{{"frames", cc.frames},           {"drops", cc.drops},
                                        {"corrupt", cc.corrupt},         {"wrong_size", cc.wrong_size},
                                        {"dequeue_stamped", cc.dequeue_stamped}};
                }});
  build.frames(std::move(frame_source));

  std::unique_ptr<drivers::AngulationLinkSource> carm_source;
  if (config.input.angulation == AngulationInput::Udp) {
    drivers::UdpAngulationConfig udp = config.udp;
    udp.link.stale_after_ns = config.carm.staleAfterNs();
    carm_source = std::make_unique<drivers::UdpAngulationSource>(udp);
  } else {
    drivers::SerialAngulationConfig serial = config.serial;
    serial.link.stale_after_ns = config.carm.staleAfterNs();
    carm_source = std::make_unique<drivers::SerialAngulationSource>(serial);
  }
  const drivers::AngulationLinkSource* carm = carm_source.get();
  build.device({"angulation", [carm] { return carm->status(); }, [carm] {
                  const drivers::LinkStatus ls = carm->linkStatus();
                  return nlohmann::json{{"health", toString(ls.health)}, {"last_rejection", ls.last_rejection}};
                }});
  build.angulation(std::move(carm_source));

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

int runReplay(const ReplayOptions& replay, const std::atomic<bool>& stop) {
  RunOptions options = replay.run;
  PipelineBuilder build(options);
  drivers::XaRun recorded = drivers::readXaRun(replay.dicom_path);
  // The run's table move from the pose's reference position (none without one).
  const Eigen::Vector3d table =
      drivers::geTableDisplacementLps(recorded.ge_table, replay.table_reference.value_or(recorded.ge_table));
  for (Angulation& a : recorded.angulation) a.table_mm = table;
  auto run = std::make_shared<const drivers::XaRun>(std::move(recorded));
  Config& config = options.config;
  config.detector = run->detector;  // the recording's own geometry, not the configured grabber's
  config.sim.fluoro.bits = run->frames.front().bits;
  if (!replay.model) throw UsageError("replay: a --model is needed (the recording has no 3D model)");

  build.world(*replay.model, replay.pose);
  if (config.overlay.renderer == OverlayRenderer::Gl && options.volume) build.renderer(*options.volume, true);
  build.pacing(config.run.pacing == Pacing::Step);
  const auto frames = static_cast<std::uint64_t>(config.run.frames);
  build.frames(std::make_unique<drivers::XaReplayFrameSource>(run, build.pacer(), frames),
               [run](std::uint64_t k) { return drivers::replayTime(*run, k); });
  build.angulation(std::make_unique<drivers::XaReplayAngulationSource>(run, build.pacer(), frames));
  build.scriptedInputs();
  build.summary({{"source", "replay"},
                 {"file", replay.dicom_path},
                 {"run_frames", run->frames.size()},
                 {"start_pose", replay.pose_source},
                 {"table_mm", toJson(table)},
                 {"soi", replay.model->spots_of_interest.empty() ? "model centroid" : "model spot"},
                 {"renderer", config.overlay.renderer == OverlayRenderer::Gl && options.volume ? "gl" : "cpu"}});
  Pipeline pipeline = build.build();
  return runPipeline(options, pipeline, stop);
}

}  // namespace carmd
