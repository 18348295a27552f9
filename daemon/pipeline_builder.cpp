#include "daemon/pipeline_builder.hpp"

#include <spdlog/spdlog.h>

#include "daemon/raw_recorder.hpp"
#include "daemon/recorder.hpp"
#include "drivers/v4l2_output.hpp"
#include "render/raycast_scene.hpp"
#include "sim/sources.hpp"

namespace carmd {

Plane::Plane() = default;
Plane::~Plane() = default;
Plane::Plane(Plane&&) noexcept = default;
Plane& Plane::operator=(Plane&&) noexcept = default;

Pipeline::Pipeline() = default;
Pipeline::~Pipeline() = default;
Pipeline::Pipeline(Pipeline&&) noexcept = default;
Pipeline& Pipeline::operator=(Pipeline&&) noexcept = default;

nlohmann::json devicesJson(const std::vector<DeviceReport>& devices) {
  nlohmann::json out = nlohmann::json::object();
  for (const DeviceReport& d : devices) {
    const DeviceStatus s = d.status();
    nlohmann::json j = {{"device", s.device},         {"state", toString(s.state)},   {"reason", s.reason},
                        {"last_error", s.last_error}, {"transitions", s.transitions}, {"opens", s.opens},
                        {"reopens", s.reopens},       {"losses", s.losses},           {"no_signals", s.no_signals},
                        {"errors", s.errors}};
    if (d.counters) j.update(d.counters());
    out[d.role] = std::move(j);
  }
  return out;
}

namespace {

// A plane's composited frames as a V4L2 camera (e.g. into v4l2loopback), if configured.
std::unique_ptr<drivers::V4l2OutputSink> openV4l2Output(drivers::V4l2OutputOptions out, const Detector& detector,
                                                        double fps) {
  if (out.device.empty()) return nullptr;
  out.width = detector.width;
  out.height = detector.height;
  out.fps = fps;
  return std::make_unique<drivers::V4l2OutputSink>(out);
}

// The configured display: a window for the bench or the KMS screen for the kiosk.
std::unique_ptr<DisplaySink> openDisplaySink(const Config& config) {
  if (config.display == DisplayOutput::None) return nullptr;
  DisplayOptions d = config.display_options;
  d.kind = std::string(toString(config.display));
  return openDisplay(d);
}

}  // namespace

PipelineBuilder::PipelineBuilder(const RunOptions& options) : options_(options) {
  // The recording directory is checked before any work and created only once the
  // pipeline runs, so a refusal or a failed start leaves nothing (and no old run lost).
  if (options_.record_dir) Recorder::checkTarget(*options_.record_dir, options_.overwrite);
  if (options_.raw_record_dir) RawRecorder::checkTarget(*options_.raw_record_dir, options_.overwrite);
  pipeline_.planes.emplace_back().name = "A";
}

Plane& PipelineBuilder::planeA() { return pipeline_.planes.front(); }

PipelineBuilder& PipelineBuilder::world(const VesselModel& model, const Eigen::Matrix4d& machine_pose,
                                        const VesselModel* spots) {
  PipelineWorld& w = pipeline_.world;
  w.model = &model;
  w.machine_pose = machine_pose;
  const VesselModel& with_spots = model.spots_of_interest.empty() && spots ? *spots : model;
  if (!with_spots.spots_of_interest.empty()) {
    w.soi = with_spots.spots_of_interest.front();
    w.soi_radius_mm = with_spots.spot_radii_mm.empty() ? 0.0 : with_spots.spot_radii_mm.front();
  } else {
    w.soi = model.centroid();
  }
  return *this;
}

PipelineBuilder& PipelineBuilder::renderer(const Volume& volume, bool automatic_window) {
  const Config& config = options_.config;
  volume_ = &volume;
  window_ = automatic_window ? valueWindow(volume, config.overlay.value_min, config.overlay.value_max)
                             : std::pair{0.0, 1.0};  // the phantom holds contrast fractions
  return *this;
}

PipelineBuilder& PipelineBuilder::pacing(bool step, std::optional<TimeNs> step_origin) {
  if (step) {
    auto clock = step_origin ? std::make_unique<StepClock>(*step_origin) : std::make_unique<StepClock>();
    pipeline_.step_clock = clock.get();
    pipeline_.pacer = std::move(clock);
  } else {
    pipeline_.pacer = std::make_unique<RealTimePacer>();
  }
  return *this;
}

PipelineBuilder& PipelineBuilder::keep(std::shared_ptr<const void> object) {
  pipeline_.keep.push_back(std::move(object));
  return *this;
}

PipelineBuilder& PipelineBuilder::frames(std::unique_ptr<Source<Frame>> source,
                                         std::function<TimeNs(std::uint64_t)> step_time) {
  planeA().frames = std::move(source);
  pipeline_.step_time = std::move(step_time);
  return *this;
}

PipelineBuilder& PipelineBuilder::angulation(std::unique_ptr<Source<Timed<Angulation>>> source) {
  planeA().angulation = std::move(source);
  return *this;
}

PipelineBuilder& PipelineBuilder::planeB(const Detector& detector, std::unique_ptr<Source<Frame>> frames,
                                         std::unique_ptr<Source<Timed<Angulation>>> angulation) {
  if (pipeline_.planes.size() > 1) throw std::logic_error("planeB: plane B is already set");
  Plane& b = pipeline_.planes.emplace_back();
  b.name = "B";
  b.detector = detector;
  b.frames = std::move(frames);
  b.angulation = std::move(angulation);
  return *this;
}

PipelineBuilder& PipelineBuilder::inputs(std::unique_ptr<Source<MirrorInput>> source) {
  pipeline_.inputs = std::move(source);
  return *this;
}

PipelineBuilder& PipelineBuilder::scriptedInputs() {
  return inputs(reported<MirrorInput>("mirror", "scripted mirror swing", "events",
                                      std::make_unique<sim::SimMirrorInputSource>(options_.config.mirror_script, pacer())));
}

PipelineBuilder& PipelineBuilder::device(DeviceReport report) {
  pipeline_.devices.push_back(std::move(report));
  return *this;
}

PipelineBuilder& PipelineBuilder::summary(nlohmann::json about) {
  pipeline_.summary.update(about);
  return *this;
}

Pipeline PipelineBuilder::build() {
  const Config& config = options_.config;
  planeA().detector = config.detector;  // a replay sets the recording's before building
  const bool biplane = pipeline_.planes.size() > 1;
  for (Plane& plane : pipeline_.planes) {
    // Each plane its own layer service: the two views' scenes would supersede each other in one.
    if (volume_) {
      plane.renderer = std::make_unique<LayerRenderer>(*volume_, window_.first, window_.second, config.egl_device);
      const EglInfo& egl = plane.renderer->eglInfo();
      spdlog::info("3D layer{}: {} ({}, EGL {})", biplane ? " of plane " + plane.name : "", egl.gl_renderer,
                   egl.gl_version, egl.platform);
    }
    const bool a = &plane == &pipeline_.planes.front();
    plane.v4l2_out = openV4l2Output(a ? config.v4l2_output : config.v4l2_output_b, plane.detector,
                                    a ? config.capture.fps : config.capture_b.fps);
    if (drivers::V4l2OutputSink* out = plane.v4l2_out.get()) {
      device({a ? "v4l2_output" : "v4l2_output_b", [out] { return out->status(); }, [out] {
                const drivers::OutputCounters oc = out->counters();
                return nlohmann::json{{"submitted", oc.submitted}, {"written", oc.written},
                                      {"superseded", oc.superseded}, {"not_ready", oc.not_ready},
                                      {"rejected", oc.rejected}};
              }});
    }
  }
  planeA().display = openDisplaySink(config);
  if (DisplaySink* display = planeA().display.get()) {
    device({"display", [display] { return display->status(); }, [display] {
              const DisplayCounters dc = display->counters();
              return nlohmann::json{{"accepted", dc.accepted}, {"presented", dc.presented},
                                    {"superseded", dc.superseded}, {"rejected", dc.rejected}};
            }});
  }
  return std::move(pipeline_);
}

}  // namespace carmd
