#pragma once
// What one `carmd run` / `carmd replay` needs, built the same way for the three
// run modes (simulator, the suite's devices, a recorded run): the model and its
// spot of interest, the 3D layer service, the pacing, the three sources, the
// sinks and the device reports. Each mode (daemon/run_modes.cpp) only says which
// sources it reads; the builder does the rest, and runPipeline (pipeline.cpp)
// runs what it built.
#include <Eigen/Core>
#include <functional>
#include <optional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "core/device_status.hpp"
#include "core/mailbox.hpp"
#include "core/mirror_controller.hpp"
#include "core/pacer.hpp"
#include "core/reported_source.hpp"
#include "core/source.hpp"
#include "core/vessel_model.hpp"
#include "core/volume.hpp"
#include "daemon/pipeline.hpp"
#include "render/display_sink.hpp"
#include "render/layer_renderer.hpp"

namespace carmd {
namespace drivers {
class V4l2OutputSink;
}

// What one run overlays: the model, its spot of interest (model frame) and the
// stored (machine-based) model -> patient pose the registration starts from.
struct PipelineWorld {
  const VesselModel* model = nullptr;
  Eigen::Vector3d soi = Eigen::Vector3d::Zero();
  double soi_radius_mm = 0.0;
  Eigen::Matrix4d machine_pose = Eigen::Matrix4d::Identity();
};

// One device in summary.json (and later the status API): its DeviceStatus and
// its own counters, reported the same way for every device.
struct DeviceReport {
  std::string role;  // "capture", "angulation", "mirror", "v4l2_output", "display"
  std::function<DeviceStatus()> status;
  std::function<nlohmann::json()> counters;  // device-specific; may be empty
};
nlohmann::json devicesJson(const std::vector<DeviceReport>& devices);

// One imaging plane: its frames, its C-arm geometry and its outputs. A run has one
// (plane A) or, on a biplane system, two: A's frames drive the frame loop and B's
// newest frame is paired with each of A's in time.
struct Plane {
  std::string name;  // "A", "B"
  Detector detector;
  std::unique_ptr<Source<Frame>> frames;
  std::unique_ptr<Source<Timed<Angulation>>> angulation;
  std::unique_ptr<LayerRenderer> renderer;  // this plane's 3D layer (its own EGL context), if any
  std::unique_ptr<drivers::V4l2OutputSink> v4l2_out;
  std::unique_ptr<DisplaySink> display;  // plane A's
  Plane();
  ~Plane();
  Plane(Plane&&) noexcept;
  Plane& operator=(Plane&&) noexcept;
};

// Everything a run owns, in the order it must be torn down in reverse: what the
// sources read first, then the pacer they wait on, the planes (sources, layers,
// sinks), the mirror input.
struct Pipeline {
  std::vector<std::shared_ptr<const void>> keep;  // the scenario, the recorded run
  PipelineWorld world;
  std::unique_ptr<Pacer> pacer;
  StepClock* step_clock = nullptr;  // the pacer, in step mode
  std::vector<Plane> planes;        // A, then B on a biplane system
  std::unique_ptr<Source<MirrorInput>> inputs;
  std::function<TimeNs(std::uint64_t)> step_time;  // step mode: when plane A's frame k is due, from the origin
  std::vector<DeviceReport> devices;
  nlohmann::json summary;  // what the mode says about itself ("source", the file...)
  Pipeline();
  ~Pipeline();
  Pipeline(Pipeline&&) noexcept;
  Pipeline& operator=(Pipeline&&) noexcept;
};

class PipelineBuilder {
 public:
  // Checks the recording target before any work: a refusal leaves nothing.
  explicit PipelineBuilder(const RunOptions& options);

  // The model (which must outlive the run), its spot of interest (its own, else
  // `spots`'s, else its centroid) and the stored pose.
  PipelineBuilder& world(const VesselModel& model, const Eigen::Matrix4d& machine_pose,
                         const VesselModel* spots = nullptr);
  // A 3D layer service for `volume` in each plane (automatic value window, or the
  // phantom's [0, 1]); `volume` must outlive build(). No usable EGL device is a
  // RenderError at build(), before anything is recorded.
  PipelineBuilder& renderer(const Volume& volume, bool automatic_window);
  // Step mode on a StepClock (from `step_origin` when given: a replayed recording's
  // own time zero), else real time.
  PipelineBuilder& pacing(bool step, std::optional<TimeNs> step_origin = std::nullopt);
  Pacer& pacer() { return *pipeline_.pacer; }
  PipelineBuilder& keep(std::shared_ptr<const void> object);
  // Plane A's frames (on config.detector) and angulation.
  PipelineBuilder& frames(std::unique_ptr<Source<Frame>> source, std::function<TimeNs(std::uint64_t)> step_time = {});
  PipelineBuilder& angulation(std::unique_ptr<Source<Timed<Angulation>>> source);
  // Plane B of a biplane system: its detector, frames and angulation; its V4L2
  // output is [biplane.output.v4l2].
  PipelineBuilder& planeB(const Detector& detector, std::unique_ptr<Source<Frame>> frames,
                          std::unique_ptr<Source<Timed<Angulation>>> angulation);
  PipelineBuilder& inputs(std::unique_ptr<Source<MirrorInput>> source);
  // The simulator's scripted mirror swing (mirror.* settings) as the mirror input.
  PipelineBuilder& scriptedInputs();
  PipelineBuilder& device(DeviceReport report);
  // A source with no device state of its own (the simulator's, a recorded run's),
  // reported as device `role`: `device` says what it is, `counter` names its count.
  template <class T>
  std::unique_ptr<Source<T>> reported(const std::string& role, const std::string& device, const std::string& counter,
                                      std::unique_ptr<Source<T>> source) {
    auto wrapped = std::make_unique<ReportedSource<T>>(std::move(source), device);
    const ReportedSource<T>* r = wrapped.get();
    this->device({role, [r] { return r->status(); }, [r, counter] { return nlohmann::json{{counter, r->values()}}; }});
    return wrapped;
  }
  PipelineBuilder& summary(nlohmann::json about);
  // Adds the 3D layers and the sinks every mode has (each plane's V4L2 output and
  // plane A's display, as configured) and hands the pipeline over.
  Pipeline build();

 private:
  Plane& planeA();

  const RunOptions& options_;
  Pipeline pipeline_;
  const Volume* volume_ = nullptr;  // the 3D layers'
  std::pair<double, double> window_{0.0, 1.0};
};

// Runs a built pipeline until run.frames output frames, the sources end, or
// `stop` is set (SIGINT/SIGTERM). Returns the process exit code.
int runPipeline(const RunOptions& options, Pipeline& pipeline, const std::atomic<bool>& stop);

}  // namespace carmd
