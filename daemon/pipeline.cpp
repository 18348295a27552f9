// The one frame loop every run mode shares: sources (one thread each) ->
// mailboxes -> compositor -> sinks, and the run's summary. What it runs is built
// by PipelineBuilder (pipeline_builder.cpp) for each mode (run_modes.cpp).
#include "daemon/pipeline.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <memory>
#include <nlohmann/json.hpp>

#include "core/mailbox.hpp"
#include "core/stats.hpp"
#include "daemon/compositor.hpp"
#include "daemon/pipeline_builder.hpp"
#include "daemon/recorder.hpp"
#include "drivers/v4l2_output.hpp"
#include "registration/tracker.hpp"

namespace carmd {
namespace {

// What the loop counts of one run.
struct RunCounters {
  std::vector<double> latencies_ms;
  std::uint64_t out = 0, sequence_gaps = 0, live = 0, stale = 0, hidden = 0;
  std::optional<std::uint64_t> last_seq;
};

nlohmann::json trackerSummary(const RegistrationTracker& tracker) {
  const TrackerStats ts = tracker.stats();
  const TrackedRegistration last = tracker.latest();
  return {{"submitted", ts.submitted}, {"superseded", ts.superseded}, {"skipped", ts.skipped},
          {"refined", ts.refined},     {"accepted", ts.accepted},     {"failed", ts.failed},
          {"last_status", toString(last.last_attempt.status)},
          {"last_reason", last.last_attempt.reason}};
}

nlohmann::json layerSummary(const LayerRenderer& renderer) {
  const LayerRendererStats rs = renderer.stats();
  return {{"renderer", renderer.eglInfo().gl_renderer}, {"requests", rs.requests},
          {"renders", rs.renders}, {"superseded", rs.superseded}, {"failures", rs.failures},
          {"last_error", renderer.lastError()}};
}

}  // namespace

int runPipeline(const RunOptions& options, Pipeline& p, const std::atomic<bool>& stop) {
  const Config& config = options.config;
  const bool step = p.step_clock != nullptr;
  const VesselModel& model = *p.world.model;

  Mailbox<Frame> frames;
  TimedHistory<Angulation> angulation;
  EventQueue<MirrorInput> inputs;

  std::unique_ptr<RegistrationTracker> tracker;
  if (config.registration.tracking)
    tracker = std::make_unique<RegistrationTracker>(model, p.world.machine_pose, config.tracker);
  Compositor compositor(config, model, p.world.soi, p.world.soi_radius_mm, p.renderer.get(), step, tracker.get(),
                        p.world.machine_pose);

  // Created last, once everything that can fail at start-up has started.
  std::unique_ptr<Recorder> recorder;
  if (options.record_dir) recorder = std::make_unique<Recorder>(*options.record_dir, options.overwrite);
  RunCounters n;
  const TimeNs t_start = monotonicNowNs();

  {
    // Declared after the mailboxes and sources they feed: joined before those go.
    SourceThread<Timed<Angulation>> carm_thread(*p.angulation, [&](Timed<Angulation> s) { angulation.publish(s); });
    SourceThread<MirrorInput> input_thread(*p.inputs, [&](MirrorInput e) { inputs.publish(e); });
    SourceThread<Frame> frame_thread(*p.frames, [&](Frame f) { frames.publish(std::move(f)); },
                                     [&] { frames.close(); });

    const auto limit = static_cast<std::uint64_t>(config.run.frames);
    for (std::uint64_t k = 0; !stop && (limit == 0 || n.out < limit); ++k) {
      std::optional<Frame> frame;
      if (step) {
        p.step_clock->advanceTo(p.pacer->origin() + p.step_time(k));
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
      n.sequence_gaps += frame->sequence - (n.last_seq ? *n.last_seq + 1 : 0);
      n.last_seq = frame->sequence;

      // Step mode runs on virtual time, in which a frame is never late.
      OutputFrame out = compositor.compose(*frame, angulation.validAt(frame->t_capture_ns),
                                           inputs.drainUntil(frame->t_capture_ns),
                                           step ? frame->t_capture_ns : t_dequeue);
      // Step mode runs on virtual time: its latency is the processing time alone.
      const TimeNs now = monotonicNowNs();
      FrameRecord& record = out.record;
      record.t_output_ns = step ? frame->t_capture_ns + (now - t_dequeue) : now;
      n.latencies_ms.push_back(static_cast<double>(record.t_output_ns - record.t_capture_ns) / kNsPerMs);
      (record.state == OverlayState::Live ? n.live : record.state == OverlayState::Stale ? n.stale : n.hidden)++;
      ++n.out;
      if (p.v4l2_out) p.v4l2_out->submit(out.bgr);      // converts a copy; never waits for the device
      if (p.display) p.display->show(out.bgr);          // a copy for its present thread
      if (recorder) recorder->write(std::move(out.bgr), std::move(out.record));
    }
    p.pacer->stop();
  }

  const MailboxCounters fc = frames.counters();
  nlohmann::json summary = p.summary;
  summary.update({
      {"frames_in", fc.published},
      {"frames_out", n.out},
      {"dropped", n.sequence_gaps},
      {"dropped_mailbox", fc.dropped},
      {"dropped_at_source", n.sequence_gaps >= fc.dropped ? n.sequence_gaps - fc.dropped : 0},
      {"left_in_mailbox", fc.published - fc.taken - fc.dropped},
      {"latency_ms", {{"p50", percentile(n.latencies_ms, 0.50)},
                      {"p95", percentile(n.latencies_ms, 0.95)},
                      {"p99", percentile(n.latencies_ms, 0.99)}}},
      {"overlay_states", {{"live", n.live}, {"stale", n.stale}, {"hidden", n.hidden}}},
      {"angulation_samples", angulation.counters().published},
      {"mirror_inputs", inputs.counters().published},
      {"mirror_inputs_dropped", inputs.counters().dropped},
      {"pacing", step ? "step" : "realtime"},
      {"wall_s", static_cast<double>(monotonicNowNs() - t_start) / kNsPerS},
      {"stopped_by_signal", stop.load()},
  });
  if (tracker) summary["registration"] = trackerSummary(*tracker);
  // Every accepted frame presented or superseded before the display's counters are read.
  if (p.display) p.display->drain(std::chrono::seconds(5));
  if (!p.devices.empty()) summary["devices"] = devicesJson(p.devices);
  if (p.renderer) summary["layer"] = layerSummary(*p.renderer);
  if (recorder) {
    recorder->finish(summary);
    spdlog::info("recorded {} frames to {}", recorder->written(), recorder->dir().string());
  }
  spdlog::info("frames in {}, out {}, dropped {}, latency p50 {:.2f} ms p99 {:.2f} ms", fc.published, n.out,
               n.sequence_gaps, percentile(n.latencies_ms, 0.5), percentile(n.latencies_ms, 0.99));
  return 0;
}

}  // namespace carmd
