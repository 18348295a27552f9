// The one frame loop every run mode shares: sources (one thread each) ->
// mailboxes -> the registration of the instant -> each plane's compositor ->
// sinks, and the run's summary. What it runs is built
// by PipelineBuilder (pipeline_builder.cpp) for each mode (run_modes.cpp).
#include "daemon/pipeline.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <deque>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <span>

#include "core/mailbox.hpp"
#include "core/stats.hpp"
#include "daemon/compositor.hpp"
#include "daemon/pipeline_builder.hpp"
#include "daemon/raw_recorder.hpp"
#include "daemon/recorder.hpp"
#include "daemon/journal.hpp"
#include "daemon/live.hpp"
#include "daemon/service_notifier.hpp"
#include "drivers/v4l2_output.hpp"
#include "registration/tracker.hpp"

namespace carmd {
namespace {

// What the loop counts of one plane.
struct RunCounters {
  std::vector<double> latencies_ms;
  std::uint64_t out = 0, sequence_gaps = 0, live = 0, stale = 0, hidden = 0;
  std::optional<std::uint64_t> last_seq;
};

// One plane as the loop runs it: its mailbox, its angulation history, its
// compositor and what it counted.
struct PlaneLoop {
  PlaneLoop(std::size_t i, Plane& p, const Config& config, const PipelineWorld& world,
            const MirrorController& mirror, bool step, bool biplane)
      : index(i), plane(p), compositor(config, p.detector, *world.model, world.soi, world.soi_radius_mm, mirror,
                             p.renderer.get(), step, biplane ? p.name : std::string()) {}
  std::size_t index;  // 0: plane A
  Plane& plane;
  Mailbox<Frame> frames;
  TimedHistory<Angulation> angulation;
  Compositor compositor;
  RunCounters n;

  // What the summary and the live status report of the plane (LiveStatus's form).
  PlaneCounters counters() const {
    const MailboxCounters fc = frames.counters();
    return {fc.published, n.out, fc.dropped, n.sequence_gaps >= fc.dropped ? n.sequence_gaps - fc.dropped : 0,
            n.live, n.stale, n.hidden};
  }

  // Every sequence number missing at the output is a lost frame, whether the
  // source skipped it or the mailbox overwrote it.
  void countSequence(const Frame& f) {
    n.sequence_gaps += f.sequence - (n.last_seq ? *n.last_seq + 1 : 0);
    n.last_seq = f.sequence;
  }
};

// The pose of this instant: the planes whose geometry is live are submitted, jointly
// (a moving or stale C-arm would teach the tracker a wrong pose); step mode waits
// for this instant's result. Without a tracker: the machine pose.
TrackedRegistration registrationFor(RegistrationTracker* tracker, const Eigen::Matrix4d& machine_pose,
                                    std::span<const RegistrationTracker::Shot> shots, bool wait) {
  if (!tracker) {
    TrackedRegistration machine;
    machine.shown = machine.last_attempt = machineRegistration(machine_pose, 0);
    return machine;
  }
  if (!shots.empty()) {
    tracker->submit(shots);
    if (wait)
      if (auto done = tracker->waitFor(shots.front().frame.t_capture_ns, std::chrono::seconds(30))) return *done;
  }
  return tracker->latest();
}

nlohmann::json trackerSummary(const RegistrationTracker& tracker) {
  const TrackerStats ts = tracker.stats();
  const TrackedRegistration last = tracker.latest();
  return {{"submitted", ts.submitted}, {"superseded", ts.superseded}, {"skipped", ts.skipped},
          {"refined", ts.refined},     {"accepted", ts.accepted},     {"failed", ts.failed},
          {"fall_backs", ts.fall_backs},   {"restarts", ts.restarts},
          {"last_status", toString(last.last_attempt.status)},
          {"last_reason", last.last_attempt.reason}, {"last_views", last.views}};
}

nlohmann::json layerSummary(const LayerRenderer& renderer) {
  const LayerRendererStats rs = renderer.stats();
  return {{"renderer", renderer.eglInfo().gl_renderer}, {"requests", rs.requests},
          {"renders", rs.renders}, {"superseded", rs.superseded}, {"failures", rs.failures},
          {"last_error", renderer.lastError()}};
}

// One plane's frames, drops, latency and overlay states.
nlohmann::json planeSummary(const PlaneLoop& pl) {
  const MailboxCounters fc = pl.frames.counters();
  const RunCounters& n = pl.n;
  const PlaneCounters c = pl.counters();
  return {
      {"frames_in", c.frames_in},
      {"frames_out", c.frames_out},
      {"dropped", n.sequence_gaps},
      {"dropped_mailbox", c.dropped_mailbox},
      {"dropped_at_source", c.dropped_at_source},
      {"left_in_mailbox", fc.published - fc.taken - fc.dropped},
      {"latency_ms", {{"p50", percentile(n.latencies_ms, 0.50)},
                      {"p95", percentile(n.latencies_ms, 0.95)},
                      {"p99", percentile(n.latencies_ms, 0.99)}}},
      {"overlay_states", {{"live", c.live}, {"stale", c.stale}, {"hidden", c.hidden}}},
      {"angulation_samples", pl.angulation.counters().published},
  };
}

// Every device's state change logged once, as it is seen (journald: with the
// device's fields); the first look logs each device's initial state.
class DeviceWatch {
 public:
  explicit DeviceWatch(const std::vector<DeviceReport>& devices)
      : devices_(devices), seen_(devices.size(), ~std::uint64_t{0}) {}
  // At most every 100 ms unless `now` (the run's end: the last states are logged).
  void poll(TimeNs now_ns, bool now = false) {
    if (!now && last_ns_ != 0 && now_ns - last_ns_ < 100 * kNsPerMs) return;
    last_ns_ = now_ns;
    for (size_t i = 0; i < devices_.size(); ++i) {
      const DeviceStatus s = devices_[i].status();
      if (s.transitions == seen_[i]) continue;
      seen_[i] = s.transitions;
      logDeviceState(devices_[i].role, s);
    }
  }

 private:
  const std::vector<DeviceReport>& devices_;
  std::vector<std::uint64_t> seen_;
  TimeNs last_ns_ = 0;
};

// The room's requests before one frame (from the surfaces, or a replayed recording's),
// applied between two frames: settings key by key through the configuration's table
// (the keys named, nothing else), then mirror commands, then the spot of interest (sent
// in the patient frame: into the model's by the pose last drawn).
struct ControlApplied {
  std::size_t mirror_commands = 0;
  std::optional<Eigen::Vector3d> soi_model_mm;
};
ControlApplied applyControl(const RecordedControl& c, Config& drawn, MirrorController& mirror,
                            const Eigen::Matrix4d& shown_pose) {
  for (const auto& [key, value] : c.settings) {
    setConfigValue(drawn, key, value, "the room's change");
    if (key == "overlay.encoding") mirror.setEncoding(drawn.mirror.encoding);
    if (key == "overlay.roi") mirror.setRoi(drawn.mirror.roi_enabled);
  }
  for (const MirrorInput& e : c.mirror) mirror.apply(e);
  ControlApplied applied{c.mirror.size(), std::nullopt};
  if (c.soi_mm) applied.soi_model_mm = transformPoint(Eigen::Matrix4d(shown_pose.inverse()), *c.soi_mm);
  return applied;
}

// What the surfaces sent since the last frame, as one request set.
RecordedControl takeControl(LiveControl& control) {
  RecordedControl c;
  if (auto change = control.takeSettings())
    for (const std::string& key : change->keys) c.settings.emplace_back(key, configValue(change->config, key));
  c.mirror = control.takeMirrorCommands();
  c.soi_mm = control.takeSpotOfInterest();
  return c;
}

// The service's one-line state (systemd STATUS=, `systemctl status`).
std::string serviceStatus(std::uint64_t frames_out, const FrameRecord& record) {
  return fmt::format("{} frames out; overlay {}; registration {}", frames_out, toString(record.state),
                     toString(record.registration.shown.status));
}

}  // namespace

int runPipeline(const RunOptions& options, Pipeline& p, const std::atomic<bool>& stop) {
  const Config& config = options.config;
  const bool step = p.step_clock != nullptr;
  const VesselModel& model = *p.world.model;
  const bool biplane = p.planes.size() > 1;

  EventQueue<MirrorInput> inputs;
  MirrorController mirror(config.mirror);  // the one mirror every plane shows
  // The settings the frames are drawn with: the run's, as the room changes them (Live).
  Config drawn = config;
  Live* live = options.live;
  std::deque<PlaneLoop> planes;
  for (Plane& plane : p.planes) planes.emplace_back(planes.size(), plane, drawn, p.world, mirror, step, biplane);
  PlaneLoop& a = planes.front();
  PlaneLoop* b = biplane ? &planes[1] : nullptr;

  std::unique_ptr<RegistrationTracker> tracker;
  if (config.registration.tracking)
    tracker = std::make_unique<RegistrationTracker>(model, p.world.machine_pose, config.tracker);

  // Created last, once everything that can fail at start-up has started: the black-box
  // recording of the inputs (its own directory), then the recording of the output.
  std::unique_ptr<RawRecorder> raw;
  std::optional<std::string> raw_dir = options.raw_record_dir;
  if (!raw_dir && config.record.raw) {
    if (!options.record_dir)
      throw ConfigError("record.raw: the raw recording goes to DIR/raw of --record DIR: give --record, or --record-raw DIR");
    raw_dir = (std::filesystem::path(*options.record_dir) / "raw").string();
  }
  if (raw_dir) {
    RawRecordingStart start;
    start.config = config;
    for (const Plane& plane : p.planes) start.planes.emplace_back(plane.name, plane.detector);
    start.origin_ns = p.pacer->origin();
    start.step = step;
    start.machine_pose = p.world.machine_pose;
    start.source = p.summary;
    start.model_path = options.model_path;
    start.volume_path = options.volume_path;
    raw = std::make_unique<RawRecorder>(*raw_dir, options.overwrite, start, config.record);
    const RawRecorder* r = raw.get();
    p.devices.push_back({"raw_recording", [r] { return r->status(); }, [r] { return r->countersJson(); }});
  }
  std::unique_ptr<Recorder> recorder;
  if (options.record_dir) {
    recorder = std::make_unique<Recorder>(*options.record_dir, options.overwrite, config.record);
    const Recorder* r = recorder.get();
    p.devices.push_back({"recording", [r] { return r->status(); }, [r] { return r->countersJson(); }});
  }
  // The recorders' reports go before the recorders do (the pipeline outlives this run).
  struct DropRecordingReport {
    std::vector<DeviceReport>& devices;
    ~DropRecordingReport() {
      std::erase_if(devices, [](const DeviceReport& d) { return d.role == "recording" || d.role == "raw_recording"; });
    }
  } drop_recording_report{p.devices};
  // A replayed recording's requests, in the order they were applied.
  std::size_t next_control = 0;
  const std::vector<RecordedControl> no_control;
  const std::vector<RecordedControl>& control_script = options.control_script ? *options.control_script : no_control;
  std::uint64_t paired = 0;
  // What the frames so far applied (the status reports these, not what was sent: a
  // command sent while a frame is on its way reaches the next one).
  std::uint64_t inputs_applied_total = 0, commands_applied_total = 0;
  Eigen::Matrix4d shown_pose = p.world.machine_pose;  // model -> patient, as last drawn
  const auto pair_within_ns = static_cast<TimeNs>(config.biplane.pair_within_ms * kNsPerMs);
  const TimeNs t_start = monotonicNowNs();
  ServiceNotifier service;  // systemd: READY=1, STATUS=, WATCHDOG=1 (a no-op elsewhere)
  DeviceWatch device_watch(p.devices);
  if (live) {
    std::vector<std::string> names;
    for (const PlaneLoop& pl : planes) names.push_back(pl.plane.name);
    live->status.runStarted(std::move(names), &p.devices, tracker != nullptr);
    live->igtl.runStarted(model);
  }
  // However the loop ends (an error included), readers stop reading the devices
  // before the pipeline that owns them goes.
  struct RunEnd {
    Live* live;
    ~RunEnd() {
      if (live) live->status.runEnded();
    }
  } run_end{live};

  // Composes one plane's frame with this instant's pose and hands it to the plane's sinks.
  auto output = [&](PlaneLoop& pl, const Frame& frame, const std::optional<Timed<Angulation>>& angulation,
                    const Compositor::Geometry& geometry, const TrackedRegistration& registration,
                    std::optional<std::uint64_t> paired_seq, std::size_t inputs_applied, TimeNs t_dequeue) {
    OutputFrame out = pl.compositor.compose(frame, angulation, geometry, registration);
    FrameRecord& record = out.record;
    record.tracking = tracker != nullptr;
    record.inputs_applied = inputs_applied;
    record.paired_seq = paired_seq;
    // Step mode runs on virtual time: its latency is the processing time alone.
    const TimeNs now = monotonicNowNs();
    record.t_output_ns = step ? frame.t_capture_ns + (now - t_dequeue) : now;
    RunCounters& n = pl.n;
    n.latencies_ms.push_back(static_cast<double>(record.t_output_ns - record.t_capture_ns) / kNsPerMs);
    (record.state == OverlayState::Live ? n.live : record.state == OverlayState::Stale ? n.stale : n.hidden)++;
    ++n.out;
    if (pl.plane.v4l2_out) pl.plane.v4l2_out->submit(out.bgr);  // converts a copy; never waits for the device
    if (pl.plane.display) pl.plane.display->show(out.bgr);      // a copy for its present thread
    if (&pl == &a && service.statusDue(now)) service.frameOut(now, serviceStatus(a.n.out, record));
    if (live) {
      if (&pl == &a && live->preview.wanted(now)) live->preview.offer(out.bgr, record.seq, record.t_capture_ns, now);
      live->status.frameOut(pl.index, record, pl.counters());
      if (&pl == &a && live->igtl.connected()) {  // OpenIGTLink: plane A's frames
        if (live->igtl.imageDue(now))
          live->igtl.offer(IgtlPictures{record, out.bgr.clone(), live->igtl.fluoroWanted() ? frame.image : GreyImage{}},
                           now);
        else
          live->igtl.offer(record);
      }
    }
    if (recorder) recorder->write(std::move(out.bgr), std::move(out.record));
  };

  {
    // Declared after the mailboxes and sources they feed: joined before those go.
    std::vector<std::unique_ptr<SourceThread<Timed<Angulation>>>> carm_threads;
    std::vector<std::unique_ptr<SourceThread<Frame>>> frame_threads;
    for (PlaneLoop& pl : planes) {
      // What came in goes to the raw recording first (it never blocks in real time).
      carm_threads.push_back(std::make_unique<SourceThread<Timed<Angulation>>>(
          *pl.plane.angulation, [&pl, &raw](Timed<Angulation> s) {
            if (raw) raw->angulation(pl.index, s);
            pl.angulation.publish(s);
          }));
      frame_threads.push_back(std::make_unique<SourceThread<Frame>>(
          *pl.plane.frames,
          [&pl, &raw](Frame f) {
            if (raw) raw->frame(pl.index, f);
            pl.frames.publish(std::move(f));
          },
          [&pl] { pl.frames.close(); }));
    }
    SourceThread<MirrorInput> input_thread(*p.inputs, [&](MirrorInput e) {
      if (raw) raw->input(e);
      inputs.publish(e);
    });

    const auto limit = static_cast<std::uint64_t>(config.run.frames);
    for (std::uint64_t k = 0; !stop && (limit == 0 || a.n.out < limit); ++k) {
      const TimeNs t_turn = monotonicNowNs();
      service.loopAlive(t_turn);  // every turn, frame or no signal: a hung loop stops the pings
      device_watch.poll(t_turn);
      // Plane A's frames drive the loop; plane B's newest frame goes with each.
      std::optional<Frame> fa;
      if (step) {
        const TimeNs t_step = p.pacer->origin() + p.step_time(k);
        if (raw) raw->step(t_step);
        p.step_clock->advanceTo(t_step);
        fa = a.frames.take();
        if (!fa && a.frames.closed()) break;
      } else {
        fa = a.frames.waitTake(std::chrono::milliseconds(100));
        if (!fa && a.frames.closed()) break;
      }
      std::optional<Frame> fb = b ? b->frames.take() : std::nullopt;
      if (!fa && !fb) continue;
      const TimeNs t_dequeue = monotonicNowNs();
      // Step mode runs on virtual time, in which a frame is never late.
      auto judge = [&](PlaneLoop& pl, const Frame& f, std::optional<Timed<Angulation>>& angulation) {
        pl.countSequence(f);
        angulation = pl.angulation.validAt(f.t_capture_ns);
        return pl.compositor.judgeGeometry(f, angulation, step ? f.t_capture_ns : t_dequeue);
      };
      std::optional<Timed<Angulation>> ang_a, ang_b;
      Compositor::Geometry geo_a, geo_b;
      if (fa) geo_a = judge(a, *fa, ang_a);
      if (fb) geo_b = judge(*b, *fb, ang_b);
      // An angulation that jumped: the pose fitted before it says nothing of this view.
      if (tracker) {
        if (fa && !geo_a.jump.empty()) tracker->restartFromMachine(fa->t_capture_ns, geo_a.jump);
        if (fb && !geo_b.jump.empty()) tracker->restartFromMachine(fb->t_capture_ns, geo_b.jump);
      }
      const bool pair = fa && fb && std::abs(fb->t_capture_ns - fa->t_capture_ns) <= pair_within_ns;
      paired += pair;

      // What moves the mirror and the settings between two frames: a replayed
      // recording's requests, then the surfaces', then the input events. In a replay
      // the events are the ones the recorded loop applied before this frame; else
      // those stamped up to this instant (plane A's frame, else B's). All of it is
      // recorded with this turn's frame, in that order.
      std::size_t applied = 0;
      {
        RecordedControl turn;
        turn.plane = fa ? a.plane.name : b->plane.name;
        turn.seq = fa ? fa->sequence : fb->sequence;
        std::size_t scripted_inputs = 0;
        auto apply = [&](const RecordedControl& c) {
          const ControlApplied done = applyControl(c, drawn, mirror, shown_pose);
          applied += done.mirror_commands;
          commands_applied_total += done.mirror_commands;
          if (done.soi_model_mm)
            for (PlaneLoop& pl : planes) pl.compositor.setSpotOfInterest(*done.soi_model_mm);
          turn.settings.insert(turn.settings.end(), c.settings.begin(), c.settings.end());
          turn.mirror.insert(turn.mirror.end(), c.mirror.begin(), c.mirror.end());
          if (c.soi_mm) turn.soi_mm = c.soi_mm;
        };
        // A recorded turn is due once its own plane's frame of this turn is the one it
        // was applied before, or later.
        auto due = [&](const RecordedControl& c) {
          if (c.plane == a.plane.name) return fa && fa->sequence >= c.seq;
          return b && fb && c.plane == b->plane.name && fb->sequence >= c.seq;
        };
        while (next_control < control_script.size() && due(control_script[next_control])) {
          const RecordedControl& c = control_script[next_control++];
          apply(c);
          scripted_inputs += c.inputs;
        }
        if (live) {
          RecordedControl c = takeControl(live->control);
          if (!c.empty()) apply(c);
        }
        const std::vector<MirrorInput> events =
            options.control_script ? inputs.drainFirst(scripted_inputs)
                                   : inputs.drainUntil(fa ? fa->t_capture_ns : fb->t_capture_ns);
        for (const MirrorInput& e : events) mirror.apply(e);
        applied += events.size();
        inputs_applied_total += events.size();
        turn.inputs = events.size();
        if (raw && !turn.empty()) raw->control(turn);
      }

      std::vector<RegistrationTracker::Shot> shots;
      if (fa && geo_a.view && geo_a.state == OverlayState::Live) shots.push_back({*fa, *geo_a.view});
      if (fb && geo_b.view && geo_b.state == OverlayState::Live && (pair || !fa)) shots.push_back({*fb, *geo_b.view});
      const TrackedRegistration registration = registrationFor(tracker.get(), p.world.machine_pose, shots, step);
      shown_pose = registration.shown.pose;

      if (live && tracker) live->status.trackerStats(tracker->stats());
      if (fa) output(a, *fa, ang_a, geo_a, registration, pair ? std::optional(fb->sequence) : std::nullopt,
                     applied, t_dequeue);
      if (fb) output(*b, *fb, ang_b, geo_b, registration, pair ? std::optional(fa->sequence) : std::nullopt,
                     fa ? 0 : applied, t_dequeue);
      // After the frames: whoever sees the count also sees a frame that applied them.
      if (live) live->status.inputs(inputs_applied_total, commands_applied_total);
    }
    p.pacer->stop();
  }

  service.stopping(fmt::format("stopping after {} frames", a.n.out));
  if (live) live->status.runEnded();  // before the devices it reads go
  device_watch.poll(monotonicNowNs(), true);
  nlohmann::json summary = p.summary;
  summary.update(planeSummary(a));  // plane A's at the top, as for a single plane
  summary.update({
      // What the frames applied, as the status API counts; and what arrived.
      {"mirror_inputs", inputs_applied_total},
      {"mirror_inputs_received", inputs.counters().published},
      {"mirror_inputs_dropped", inputs.counters().dropped},
      {"mirror_commands", commands_applied_total},
      {"mirror_commands_received", live ? live->control.mirrorCommands() : 0},
      {"pacing", step ? "step" : "realtime"},
      {"wall_s", static_cast<double>(monotonicNowNs() - t_start) / kNsPerS},
      {"stopped_by_signal", stop.load()},
  });
  if (b) {
    nlohmann::json per_plane = nlohmann::json::object();
    for (const PlaneLoop& pl : planes) {
      per_plane[pl.plane.name] = planeSummary(pl);
      per_plane[pl.plane.name]["detector"] = {{"width", pl.plane.detector.width},
                                              {"height", pl.plane.detector.height}};
    }
    summary["biplane"] = {{"pair_within_ms", config.biplane.pair_within_ms}, {"paired", paired},
                          {"planes", per_plane}};
  }
  if (tracker) summary["registration"] = trackerSummary(*tracker);
  // Every accepted frame presented or superseded before the display's counters are read.
  if (a.plane.display) a.plane.display->drain(std::chrono::seconds(5));
  if (!p.devices.empty()) summary["devices"] = devicesJson(p.devices);
  if (a.plane.renderer) summary["layer"] = layerSummary(*a.plane.renderer);
  if (b && b->plane.renderer) summary["biplane"]["planes"]["B"]["layer"] = layerSummary(*b->plane.renderer);
  if (raw) {
    raw->finish();
    summary["raw_recording"] = raw->countersJson();
    summary["raw_recording"]["dir"] = std::filesystem::absolute(raw->dir()).string();
    summary["raw_recording"]["last_error"] = raw->status().last_error;
  }
  if (recorder) {
    recorder->finish(summary);
    spdlog::info("recorded {} frames to {}", recorder->written(), recorder->dir().string());
  }
  spdlog::info("frames in {}, out {}, dropped {}, latency p50 {:.2f} ms p99 {:.2f} ms{}", a.frames.counters().published,
               a.n.out, a.n.sequence_gaps, percentile(a.n.latencies_ms, 0.5), percentile(a.n.latencies_ms, 0.99),
               b ? fmt::format("; plane B out {}, paired {}", b->n.out, paired) : std::string());
  return 0;
}

}  // namespace carmd
