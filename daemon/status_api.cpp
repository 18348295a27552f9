#include "daemon/status_api.hpp"

#include <fmt/format.h>

#include "core/stats.hpp"

namespace carmd {

#ifndef CARMD_VERSION
#define CARMD_VERSION "unknown"
#endif
const char* const kCarmdVersion = CARMD_VERSION;

namespace {

using nlohmann::json;

std::vector<double> recent(const PlaneSnapshot& p) { return {p.recent_latency_ms.begin(), p.recent_latency_ms.end()}; }

json histogramJson(const Histogram& h) {
  return {{"bounds_ms", h.kBoundsMs}, {"counts", h.counts}, {"count", h.count}, {"sum_ms", h.sum}};
}

json planeJson(const PlaneSnapshot& p) {
  const PlaneCounters& c = p.counters;
  json j = {{"name", p.name},
            {"frames_in", c.frames_in},
            {"frames_out", c.frames_out},
            {"dropped", {{"mailbox", c.dropped_mailbox}, {"at_source", c.dropped_at_source}}},
            {"overlay_states", {{"live", c.live}, {"stale", c.stale}, {"hidden", c.hidden}}},
            {"fps", framesPerSecond(p)},
            // Over the newest LiveStatus::kRecent frames: the latency now, not the run's.
            {"latency_ms", {{"p50", percentile(recent(p), 0.50)}, {"p99", percentile(recent(p), 0.99)},
                            {"frames", p.recent_latency_ms.size()}}},
            {"latency_histogram", histogramJson(p.latency_ms)},
            {"render_histogram", histogramJson(p.render_ms)},
            {"frame", p.last ? toJson(*p.last) : json(nullptr)}};
  return j;
}

json igtlJson(const IgtlStats& g, TimeNs now_ns) {
  json clients = json::array();
  for (const IgtlClientStats& c : g.clients)
    clients.push_back({{"peer", c.peer},
                       {"connected_s", static_cast<double>(now_ns - c.t_connected_ns) / kNsPerS},
                       {"messages_sent", c.messages_sent},
                       {"bytes_sent", c.bytes_sent},
                       {"dropped", c.dropped},
                       {"queued", c.queued},
                       {"received", c.received},
                       {"unknown", c.unknown},
                       {"crc_errors", c.crc_errors},
                       {"malformed", c.malformed},
                       {"streaming", {{"images", c.images}, {"transforms", c.transforms}}}});
  return {{"listening", g.listening},        {"port", g.port},
          {"accepted", g.accepted},          {"refused", g.refused},
          {"dropped_clients", g.dropped_clients}, {"closed_clients", g.closed_clients},
          {"frames_offered", g.frames_offered},
          {"frames_superseded", g.frames_superseded}, {"clients", clients}};
}

}  // namespace

json statusJson(const StatusInputs& in) {
  const LiveSnapshot& s = in.run;
  json planes = json::array();
  for (const PlaneSnapshot& p : s.planes) planes.push_back(planeJson(p));
  const FrameRecord* last = !s.planes.empty() && s.planes[0].last ? &*s.planes[0].last : nullptr;
  json j = {
      {"version", kCarmdVersion},
      {"uptime_s", static_cast<double>(in.now_ns - s.t_process_start_ns) / kNsPerS},
      {"phase", s.phase},
      {"devices", in.devices},
      {"planes", planes},
      {"tracking", s.tracking},
      {"registration_counts", {{"submitted", s.tracker.submitted}, {"refined", s.tracker.refined},
                               {"accepted", s.tracker.accepted}, {"failed", s.tracker.failed},
                               {"skipped", s.tracker.skipped}, {"superseded", s.tracker.superseded}}},
      {"mirror_inputs", s.mirror_inputs},
      {"mirror_commands", s.mirror_commands},
      {"preview", {{"offered", in.preview.offered}, {"encoded", in.preview.encoded},
                   {"superseded", in.preview.superseded}}},
      {"igtl", igtlJson(in.igtl, in.now_ns)},
      {"progress", nullptr},
  };
  // Plane A's newest frame at the top: what the room sees now.
  if (last) {
    const json frame = j["planes"][0]["frame"];
    // How old what the status shows is: no frame for a while is no signal, and the
    // overlay and registration below are then of the past.
    j["frame_age_ms"] = static_cast<double>(in.now_ns - last->t_output_ns) / kNsPerMs;
    j["fps"] = j["planes"][0]["fps"];
    j["latency_ms"] = j["planes"][0]["latency_ms"];
    j["overlay"] = {{"state", frame["overlay_state"]}, {"reason", frame["overlay_reason"]}};
    j["registration"] = frame["registration"];
    j["mirror"] = frame["mirror"];
    j["encoding"] = frame["encoding"];
    j["roi_enabled"] = frame["roi_enabled"];
    j["roi_radius_mm"] = frame["roi_radius_mm"];
    j["angulation"] = frame["angulation"];
    j["instrument"] = frame["instrument"];
  }
  if (s.progress) {
    const ProgressUpdate& p = *s.progress;
    j["progress"] = {{"task", p.task},       {"fraction", p.fraction}, {"detail", p.detail},
                     {"done", p.done},       {"elapsed_s", p.elapsed_s},
                     {"eta_s", p.eta_s ? json(*p.eta_s) : json(nullptr)}};
  }
  return j;
}

namespace {

// A label value, escaped as the exposition format asks (backslash, quote, newline).
std::string label(const std::string& v) {
  std::string out;
  for (char ch : v) {
    if (ch == '\\' || ch == '"') out += '\\';
    if (ch == '\n') {
      out += "\\n";
      continue;
    }
    out += ch;
  }
  return out;
}

void family(std::string& out, const char* name, const char* type, const char* help) {
  out += fmt::format("# HELP {} {}\n# TYPE {} {}\n", name, help, name, type);
}

void histogram(std::string& out, const char* name, const std::string& labels, const Histogram& h) {
  std::uint64_t cumulative = 0;
  for (std::size_t i = 0; i < h.kBoundsMs.size(); ++i) {
    cumulative += h.counts[i];
    out += fmt::format("{}_bucket{{{},le=\"{}\"}} {}\n", name, labels, h.kBoundsMs[i] / 1000.0, cumulative);
  }
  out += fmt::format("{}_bucket{{{},le=\"+Inf\"}} {}\n", name, labels, h.count);
  out += fmt::format("{}_sum{{{}}} {}\n{}_count{{{}}} {}\n", name, labels, h.sum / 1000.0, name, labels, h.count);
}

}  // namespace

std::string metricsText(const StatusInputs& in) {
  const LiveSnapshot& s = in.run;
  std::string out;
  family(out, "carmd_up_seconds", "gauge", "Seconds since carmd started.");
  out += fmt::format("carmd_up_seconds {}\n", static_cast<double>(in.now_ns - s.t_process_start_ns) / kNsPerS);

  family(out, "carmd_frames_in_total", "counter", "Frames the plane's source delivered.");
  for (const PlaneSnapshot& p : s.planes)
    out += fmt::format("carmd_frames_in_total{{plane=\"{}\"}} {}\n", p.name, p.counters.frames_in);
  family(out, "carmd_frames_out_total", "counter", "Composited frames that left the pipeline.");
  for (const PlaneSnapshot& p : s.planes)
    out += fmt::format("carmd_frames_out_total{{plane=\"{}\"}} {}\n", p.name, p.counters.frames_out);
  family(out, "carmd_frames_dropped_total", "counter",
         "Frames lost, by cause: overwritten in the mailbox by a newer one, or never delivered by the source.");
  for (const PlaneSnapshot& p : s.planes) {
    out += fmt::format("carmd_frames_dropped_total{{plane=\"{}\",cause=\"mailbox\"}} {}\n", p.name,
                       p.counters.dropped_mailbox);
    out += fmt::format("carmd_frames_dropped_total{{plane=\"{}\",cause=\"source\"}} {}\n", p.name,
                       p.counters.dropped_at_source);
  }
  family(out, "carmd_overlay_frames_total", "counter", "Frames out by overlay state.");
  for (const PlaneSnapshot& p : s.planes)
    for (const auto& [state, n] : {std::pair{"live", p.counters.live}, std::pair{"stale", p.counters.stale},
                                   std::pair{"hidden", p.counters.hidden}})
      out += fmt::format("carmd_overlay_frames_total{{plane=\"{}\",state=\"{}\"}} {}\n", p.name, state, n);
  family(out, "carmd_latency_seconds", "histogram", "Capture to output latency of each frame.");
  for (const PlaneSnapshot& p : s.planes)
    histogram(out, "carmd_latency_seconds", fmt::format("plane=\"{}\"", p.name), p.latency_ms);
  family(out, "carmd_render_seconds", "histogram", "Render time of the 3D layers the frames showed.");
  for (const PlaneSnapshot& p : s.planes)
    histogram(out, "carmd_render_seconds", fmt::format("plane=\"{}\"", p.name), p.render_ms);

  family(out, "carmd_registration_total", "counter", "Per-frame registration outcomes.");
  for (const auto& [outcome, n] :
       {std::pair{"submitted", s.tracker.submitted}, std::pair{"superseded", s.tracker.superseded},
        std::pair{"skipped", s.tracker.skipped}, std::pair{"refined", s.tracker.refined},
        std::pair{"accepted", s.tracker.accepted}, std::pair{"failed", s.tracker.failed}})
    out += fmt::format("carmd_registration_total{{outcome=\"{}\"}} {}\n", outcome, n);
  family(out, "carmd_last_frame_age_seconds", "gauge", "Time since the plane's newest frame left the pipeline.");
  for (const PlaneSnapshot& p : s.planes)
    if (p.last)
      out += fmt::format("carmd_last_frame_age_seconds{{plane=\"{}\"}} {}\n", p.name,
                         static_cast<double>(in.now_ns - p.last->t_output_ns) / kNsPerS);
  if (!s.planes.empty() && s.planes[0].last) {
    const FrameRecord& r = *s.planes[0].last;
    const bool failed = registrationAttemptFailed(r);
    family(out, "carmd_registration_state", "gauge",
           "1 for the registration state of the newest frame (failed: its newest attempt failed).");
    out += fmt::format("carmd_registration_state{{status=\"{}\"}} 1\n",
                       failed ? "failed" : std::string(toString(r.registration.shown.status)));
    // The residual of a pose only while it is the newest attempt's good answer.
    if (!failed && r.registration.shown.residual_px) {
      family(out, "carmd_registration_residual_px", "gauge", "Residual of the pose drawn now.");
      out += fmt::format("carmd_registration_residual_px {}\n", *r.registration.shown.residual_px);
    }
  }

  family(out, "carmd_device_state", "gauge", "1 for each device's current state.");
  for (const auto& [role, st] : in.device_states)
    out += fmt::format("carmd_device_state{{role=\"{}\",device=\"{}\",state=\"{}\"}} 1\n", label(role),
                       label(st.device), toString(st.state));
  family(out, "carmd_device_losses_total", "counter", "Times each device was lost.");
  for (const auto& [role, st] : in.device_states)
    out += fmt::format("carmd_device_losses_total{{role=\"{}\"}} {}\n", label(role), st.losses);

  family(out, "carmd_preview_frames_total", "counter", "Preview frames, by what became of them.");
  out += fmt::format("carmd_preview_frames_total{{outcome=\"encoded\"}} {}\n", in.preview.encoded);
  out += fmt::format("carmd_preview_frames_total{{outcome=\"superseded\"}} {}\n", in.preview.superseded);

  family(out, "carmd_igtl_clients", "gauge", "OpenIGTLink clients connected.");
  out += fmt::format("carmd_igtl_clients {}\n", in.igtl.clients.size());
  family(out, "carmd_igtl_clients_dropped_total", "counter", "OpenIGTLink clients dropped (dead, stuck, oversize).");
  out += fmt::format("carmd_igtl_clients_dropped_total {}\n", in.igtl.dropped_clients);
  // Summed over the clients connected now (a label per connection would make a
  // series per connection); each client's own counts are in /api/status.
  std::uint64_t sent = 0, replaced = 0;
  for (const IgtlClientStats& c : in.igtl.clients) sent += c.messages_sent, replaced += c.dropped;
  family(out, "carmd_igtl_messages", "gauge",
         "OpenIGTLink messages of the clients connected now: sent, or replaced in a queue by a newer one.");
  out += fmt::format("carmd_igtl_messages{{outcome=\"sent\"}} {}\n", sent);
  out += fmt::format("carmd_igtl_messages{{outcome=\"replaced\"}} {}\n", replaced);
  return out;
}

}  // namespace carmd
