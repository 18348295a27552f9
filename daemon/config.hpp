#pragma once
// carmd's configuration: the modules' own settings structs (each names its fields,
// docs and ranges once: core/options.hpp), a user file over their defaults, flags
// over both. config.cpp binds TOML sections to these members in one table; the
// default file (default_config.toml) is what that table prints.
#include <Eigen/Core>
#include <array>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "core/error.hpp"
#include "core/geometry.hpp"
#include "core/input_limits.hpp"
#include "core/mirror_controller.hpp"
#include "core/options.hpp"
#include "daemon/http_options.hpp"
#include "daemon/pacs_options.hpp"
#include "daemon/record_options.hpp"
#include "daemon/igtl_options.hpp"
#include "drivers/angulation_link.hpp"
#include "drivers/v4l2_capture.hpp"
#include "drivers/v4l2_output.hpp"
#include "registration/instrument.hpp"
#include "registration/tracker.hpp"
#include "render/cpu_overlay.hpp"
#include "render/display_sink.hpp"
#include "render/raycast_scene.hpp"
#include "sim/faults.hpp"
#include "sim/scenario.hpp"
#include "sim/sources.hpp"

namespace carmd {

// Bad configuration: the message names the file, line and key.
class ConfigError : public InputError {
 public:
  explicit ConfigError(const std::string& what) : InputError(what, "config") {}
};

enum class Pacing { RealTime, Step };

// [run]
struct RunSettings {
  long frames = 0;
  Pacing pacing = Pacing::RealTime;

  template <class V>
  void visitFields(V& v) {
    v.field("frames", frames, "stop after this many output frames (0: run until SIGINT/SIGTERM)", Range{0, 1e9});
    v.field("pacing", pacing,
            "\"realtime\": sources follow the wall clock; \"step\": as fast as possible, deterministic",
            {{"realtime", Pacing::RealTime}, {"step", Pacing::Step}});
  }
};

// [carm], besides the start angulation.
struct CarmSettings {
  double stale_after_ms = 200.0;
  double update_hz = 50.0;
  double max_speed_deg_s = 60.0;

  TimeNs staleAfterNs() const { return static_cast<TimeNs>(stale_after_ms * kNsPerMs); }

  template <class V>
  void visitFields(V& v) {
    v.field("stale_after_ms", stale_after_ms,
            "older angulation at a frame's capture time: overlay is stale, not live", Range{1, 60000});
    v.field("update_hz", update_hz, "rate of the (simulated) C-arm interface", Range{1, 1000});
    v.field("max_speed_deg_s", max_speed_deg_s,
            "angles that change faster than this without the C-arm saying it moves are a glitch: the overlay is "
            "not live until a registration on a frame after the jump confirms the new geometry",
            Range{1, 1000});
  }
};

// [overlay], besides the ray caster's, the CPU overlay's and the mirror's own.
enum class OverlayRenderer { Gl, Cpu };
struct OverlaySettings {
  bool enabled = true;
  OverlayRenderer renderer = OverlayRenderer::Gl;
  double value_min = 0.0, value_max = 0.0;  // both 0: automatic
  double window = 0.0, level = 0.0;         // 0: the full range of the frame's bits

  template <class V>
  void visitFields(V& v) {
    v.field("enabled", enabled, "draw the overlay on the live frame; false: the frame alone (changeable while running)");
    v.field("renderer", renderer,
            "\"gl\": EGL ray caster (contours, depth colour, mirror); \"cpu\": projected centerlines only",
            {{"gl", OverlayRenderer::Gl}, {"cpu", OverlayRenderer::Cpu}});
    v.field("value_min", value_min, "volume values mapped to the ray caster's [0, 1]; both 0: automatic",
            Range{-1e9, 1e9});
    v.field("value_max", value_max,
            "(the simulator's phantom is [0, 1]; automatic is the median to the 99.5th percentile)", Range{-1e9, 1e9});
    v.field("window", window, "grey window of the frame; 0: the full range of `bits`", Range{0, 65536});
    v.field("level", level, "grey level (centre of the window)", Range{0, 65536});
  }
};

// [input]: where frames, angulation and mirror input come from outside --sim.
enum class FrameInput { V4l2 };
enum class AngulationInput { Serial, Udp };
enum class MirrorInputKind { Hid, Script, None };
struct InputSettings {
  FrameInput frames = FrameInput::V4l2;
  AngulationInput angulation = AngulationInput::Serial;
  MirrorInputKind mirror = MirrorInputKind::Hid;
  // [input.hid]: parsed by drivers::HidSelector::parse when the device is opened.
  std::string hid_device = "any";

  template <class V>
  void visitFields(V& v) {
    v.field("frames", frames, "the frame grabber: V4L2 capture", {{"v4l2", FrameInput::V4l2}});
    v.field("angulation", angulation,
            "the C-arm interface (docs/angulation-protocol.md): \"serial\" or \"udp\"",
            {{"serial", AngulationInput::Serial}, {"udp", AngulationInput::Udp}});
    v.field("mirror", mirror, "mirror control: \"hid\", \"script\" (the simulator's scripted swing) or \"none\"",
            {{"hid", MirrorInputKind::Hid}, {"script", MirrorInputKind::Script}, {"none", MirrorInputKind::None}});
  }
};

// [output.display] kind: none, or one of render/display_sink's.
enum class DisplayOutput { None, Window, Kms };
std::string_view toString(DisplayOutput d);  // "none", "window", "kms" (the configuration's spelling)

// [registration], besides the tracker's.
struct RegistrationSettings {
  bool tracking = true;  // refine per frame on a worker thread
  // A refined pose the newest attempts fail to confirm for this long is doubtful.
  double unconfirmed_after_ms = 250.0;
  // Simulator only: how far the stored (machine) model pose is from the truth,
  // a rotation about the model centroid and a shift, so tracking has work to do.
  double sim_error_deg = 0.0;
  Eigen::Vector3d sim_error_mm = Eigen::Vector3d::Zero();

  template <class V>
  void visitFields(V& v) {
    v.field("tracking", tracking, "refine the model pose on every contrast-filled frame (worker thread)");
    v.field("unconfirmed_after_ms", unconfirmed_after_ms,
            "a refined pose that the newest attempts have failed to confirm for this long is doubtful: not live",
            Range{0, 60000});
    v.field("sim_error_deg", sim_error_deg,
            "simulator only: stored model pose rotated from the truth (about the model centroid)", Range{0, 45});
    v.field("sim_error_mm", std::array{&sim_error_mm[0], &sim_error_mm[1], &sim_error_mm[2]},
            "... and shifted (LPS mm), so tracking has an error to remove", Range{-100, 100});
  }
};

// [biplane]: the second imaging plane (B) of a biplane system. Plane A's frames
// drive the frame loop; plane B's newest frame is paired with each of A's in time
// and the pose is refined on both at once (the second view observes the depth).
struct BiplaneSettings {
  bool enabled = false;
  double pair_within_ms = 50.0;

  template <class V>
  void visitFields(V& v) {
    v.field("enabled", enabled,
            "a second plane (B): the simulator's, or a second grabber and C-arm link "
            "(`carmd replay A.dcm B.dcm` turns it on)");
    v.field("pair_within_ms", pair_within_ms,
            "plane B's newest frame is registered jointly with plane A's when captured this close to it",
            Range{0, 10000});
  }
};

// A module's settings struct with some members set to the daemon's defaults.
template <class T, class F>
T daemonDefaults(F set) {
  T t;
  set(t);
  return t;
}

// Every setting, held in the struct of the module that uses it. The initializers
// here are the daemon's defaults where they differ from a module's own.
struct Config {
  RunSettings run;
  Detector detector;  // cx, cy resolved from principal_point
  std::array<double, 2> principal_point = {-1.0, -1.0};  // negative: the image centre
  Angulation angulation = daemonDefaults<Angulation>([](auto& a) { a.primary_deg = 30.0, a.secondary_deg = 15.0; });
  CarmSettings carm;
  sim::CarmMove move;
  sim::SimDeviceSettings sim_devices;
  sim::ScenarioParams sim;  // fluoro.bits is the detector's bits; fluoro.seed follows the seed
  MirrorState mirror = daemonDefaults<MirrorState>([](auto& m) { m.distance_mm = 35.0, m.half_size_mm = 16.0; });
  MirrorSpec mirror_look;  // shape and rim; enabled and pose follow the controller
  sim::MirrorScript mirror_script;
  OverlaySettings overlay;
  RenderSettings render;      // the ray caster's look; encoding and ROI follow `mirror`
  OverlayStyle overlay_style;  // the CPU overlay's line width and mirror switch
  int egl_device = -1;
  InputSettings input;
  // Size: the detector's.
  drivers::V4l2CaptureOptions capture = daemonDefaults<drivers::V4l2CaptureOptions>([](auto& o) { o.device = "/dev/video0"; });
  drivers::SerialAngulationConfig serial =
      daemonDefaults<drivers::SerialAngulationConfig>([](auto& o) { o.device_path = "/dev/ttyUSB0"; });
  drivers::UdpAngulationConfig udp = daemonDefaults<drivers::UdpAngulationConfig>([](auto& o) { o.port = 5005; });
  drivers::V4l2OutputOptions v4l2_output;  // size and rate: the input's
  DisplayOutput display = DisplayOutput::None;
  DisplayOptions display_options = daemonDefaults<DisplayOptions>([](auto& o) { o.width = o.height = 1024; });
  TrackerParams tracker;
  RegistrationSettings registration;
  InstrumentParams instrument;
  // Plane B: its start angulation (the simulator's; a suite's comes from its link,
  // the table being plane A's), grabber, C-arm link and output. Its detector is
  // [detector] (a replayed run's is its own).
  BiplaneSettings biplane;
  Angulation angulation_b = daemonDefaults<Angulation>([](auto& a) { a.primary_deg = -60.0, a.secondary_deg = 0.0; });
  drivers::V4l2CaptureOptions capture_b =
      daemonDefaults<drivers::V4l2CaptureOptions>([](auto& o) { o.device = "/dev/video1"; });
  drivers::SerialAngulationConfig serial_b =
      daemonDefaults<drivers::SerialAngulationConfig>([](auto& o) { o.device_path = "/dev/ttyUSB1"; });
  drivers::UdpAngulationConfig udp_b = daemonDefaults<drivers::UdpAngulationConfig>([](auto& o) { o.port = 5006; });
  drivers::V4l2OutputOptions v4l2_output_b;
  HttpOptions http;
  RecordOptions record;
  PacsOptions pacs;
  IgtlOptions igtl;
  InputLimits limits;  // memory one volume or XA run may take
};

// What `carmd config` prints: every key with its default and doc, from the table.
std::string_view defaultConfigToml();

// One key the table binds, as a surface that lists or sets keys shows it.
struct ConfigKey {
  std::string key;  // "section.name"
  std::string doc;
  std::string default_value;  // TOML text
  OptionKind kind = OptionKind::Bool;
  Range range;
  std::vector<std::string> choices;
  std::size_t count = 0;  // Numbers
};

// Every key the table binds, in the printed order: what --set (and any later
// surface that sets a key) accepts.
std::vector<ConfigKey> configKeys();

// Every key with its value in `config`, one `section.key = value` line each: a file
// loadConfig reads back to the same settings (the raw recording's config.toml).
std::string configToml(const Config& config);

// A key's current value as TOML text. Throws ConfigError for an unknown key.
std::string configValue(const Config& config, const std::string& key);

// Sets one key from its TOML value text (e.g. ("sim.seed", "3")) with the file's
// checks and messages, `origin` naming where it came from. Throws ConfigError.
// Derived values (principal point, noise seed) follow in resolveConfig.
void setConfigValue(Config& config, const std::string& key, const std::string& toml_value,
                    const std::string& origin);

// Derives what follows from other keys and checks that the geometry can exist
// (SID > SOD...). Throws ConfigError.
void resolveConfig(Config& config);

// The defaults, a user file over them, then `overrides`: (key, TOML value) pairs
// from the command line, e.g. ("sim.seed", "3"). Throws ConfigError.
Config loadConfig(const std::optional<std::string>& path,
                  const std::vector<std::pair<std::string, std::string>>& overrides = {});

}  // namespace carmd
