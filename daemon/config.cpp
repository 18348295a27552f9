#include "daemon/config.hpp"

#include <toml++/toml.h>

#include <cmath>
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>

#include "daemon/default_config_toml.hpp"

namespace carmd {
namespace {

enum class Kind { Int, Double, Bool, String, StringList, Vec2, Vec3 };  // String without choices: free text

struct KeySpec {
  Kind kind;
  double min = -1e300;
  double max = 1e300;
  std::vector<std::string> choices = {};
};

// Every key carmd reads, with its type and range. The documentation and default
// values are in default_config.toml; a key missing there fails the start-up test.
const std::map<std::string, KeySpec>& schema() {
  static const std::map<std::string, KeySpec> keys = {
      {"run.frames", {Kind::Int, 0, 1e9}},
      {"run.pacing", {Kind::String, 0, 0, {"realtime", "step"}}},
      {"detector.width", {Kind::Int, 16, 8192}},
      {"detector.height", {Kind::Int, 16, 8192}},
      {"detector.pixel_spacing_mm", {Kind::Vec2, 1e-3, 10}},
      {"detector.principal_point", {Kind::Vec2, -1, 8192}},
      {"detector.bits", {Kind::Int, 8, 16}},
      {"carm.primary_deg", {Kind::Double, -180, 180}},
      {"carm.secondary_deg", {Kind::Double, -90, 90}},
      {"carm.sid_mm", {Kind::Double, 100, 3000}},
      {"carm.sod_mm", {Kind::Double, 50, 2900}},
      {"carm.table_mm", {Kind::Vec3, -3000, 3000}},
      {"carm.stale_after_ms", {Kind::Double, 1, 60000}},
      {"carm.update_hz", {Kind::Double, 1, 1000}},
      {"carm.move.enabled", {Kind::Bool}},
      {"carm.move.primary_deg", {Kind::Double, -180, 180}},
      {"carm.move.secondary_deg", {Kind::Double, -90, 90}},
      {"carm.move.start_s", {Kind::Double, 0, 1e6}},
      {"carm.move.duration_s", {Kind::Double, 0, 1e6}},
      {"sim.seed", {Kind::Int, 0, 9.0e15}},
      {"sim.fps", {Kind::Double, 0.5, 240}},
      {"sim.generations", {Kind::Int, 1, 7}},
      {"sim.aneurysm_radius_mm", {Kind::Double, 0.5, 20}},
      {"sim.volume_dim", {Kind::Int, 32, 512}},
      {"sim.voxel_mm", {Kind::Double, 0.05, 5}},
      {"sim.photons_per_pixel", {Kind::Double, 1, 1e7}},
      {"sim.electronic_noise", {Kind::Double, 0, 1e4}},
      {"sim.shutter_radius", {Kind::Double, 0, 2}},
      {"mirror.shape", {Kind::String, 0, 0, {"rectangle", "circle"}}},
      {"mirror.rim_mm", {Kind::Double, 0, 20}},
      {"mirror.distance_mm", {Kind::Double, 10, 300}},
      {"mirror.half_size_mm", {Kind::Double, 5, 150}},
      {"mirror.azimuth_deg", {Kind::Double, -360, 360}},
      {"mirror.elevation_deg", {Kind::Double, -75, 75}},
      {"mirror.input_hz", {Kind::Double, 1, 1000}},
      {"mirror.azimuth_amplitude_deg", {Kind::Double, 0, 180}},
      {"mirror.period_s", {Kind::Double, 0.5, 3600}},
      {"mirror.elevation_amplitude_deg", {Kind::Double, 0, 75}},
      {"overlay.renderer", {Kind::String, 0, 0, {"gl", "cpu"}}},
      {"overlay.compositing", {Kind::String, 0, 0, {"occlusive", "front-to-back"}}},
      {"overlay.value_min", {Kind::Double, -1e9, 1e9}},
      {"overlay.value_max", {Kind::Double, -1e9, 1e9}},
      {"overlay.occlusion_w", {Kind::Double, 0, 1}},
      {"overlay.contour_exponent", {Kind::Double, 0.25, 8}},
      {"overlay.opacity_per_mm", {Kind::Double, 0, 10}},
      {"overlay.threshold", {Kind::Double, 0.05, 0.95}},
      {"overlay.step_mm", {Kind::Double, 0.05, 5}},
      {"overlay.depth_fade", {Kind::Bool}},
      {"render.egl_device", {Kind::Int, -1, 64}},
      {"overlay.encoding", {Kind::String, 0, 0, {"RGB", "RB", "HSI", "GRAY"}}},
      {"overlay.roi", {Kind::Bool}},
      {"overlay.roi_radius_mm", {Kind::Double, 1, 500}},
      {"overlay.roi_outside_factor", {Kind::Double, 0, 1}},
      {"overlay.mirror", {Kind::Bool}},
      {"overlay.line_px", {Kind::Int, 1, 16}},
      {"overlay.window", {Kind::Double, 0, 65536}},
      {"overlay.level", {Kind::Double, 0, 65536}},
      {"input.frames", {Kind::String, 0, 0, {"v4l2"}}},
      {"input.angulation", {Kind::String, 0, 0, {"serial", "udp"}}},
      {"input.mirror", {Kind::String, 0, 0, {"hid", "script", "none"}}},
      {"input.v4l2.device", {Kind::String}},
      {"input.v4l2.formats", {Kind::StringList, 0, 0, {"GREY", "Y10", "Y12", "Y16", "YUYV", "MJPG", "MJPEG"}}},
      {"input.v4l2.buffers", {Kind::Int, 2, 32}},
      {"input.v4l2.fps", {Kind::Double, 0.5, 240}},
      {"input.v4l2.no_signal_after_frames", {Kind::Double, 1, 1000}},
      {"input.serial.device", {Kind::String}},
      {"input.serial.baud", {Kind::Int, 1200, 4000000}},
      {"input.udp.bind", {Kind::String}},
      {"input.udp.port", {Kind::Int, 1, 65535}},
      {"input.hid.device", {Kind::String}},
      {"output.v4l2.device", {Kind::String}},
      {"output.v4l2.format", {Kind::String, 0, 0, {"GREY", "YUYV", "RGB24", "BGR24"}}},
      {"output.display.kind", {Kind::String, 0, 0, {"none", "window", "kms"}}},
      {"output.display.drm_device", {Kind::String}},
      {"output.display.connector", {Kind::String}},
      {"output.display.width", {Kind::Int, 64, 16384}},
      {"output.display.height", {Kind::Int, 64, 16384}},
      {"output.display.fullscreen", {Kind::Bool}},
      {"registration.tracking", {Kind::Bool}},
      {"registration.min_vessel_fraction", {Kind::Double, 0, 1}},
      {"registration.max_from_machine_deg", {Kind::Double, 0, 90}},
      {"registration.max_from_machine_mm", {Kind::Double, 0, 500}},
      {"registration.sim_error_deg", {Kind::Double, 0, 45}},
      {"registration.sim_error_mm", {Kind::Vec3, -100, 100}},
  };
  return keys;
}

std::string where(const std::string& origin, const toml::node& node) {
  std::ostringstream os;
  os << origin;
  if (node.source().begin.line > 0) os << ":" << node.source().begin.line;
  return os.str();
}

[[noreturn]] void fail(const std::string& origin, const toml::node& node, const std::string& key,
                       const std::string& msg) {
  throw ConfigError(where(origin, node) + ": " + key + ": " + msg);
}

std::string rangeText(const KeySpec& spec) {
  std::ostringstream os;
  os << "[" << spec.min << ", " << spec.max << "]";
  return os.str();
}

void checkNumber(const std::string& origin, const toml::node& node, const std::string& key, const KeySpec& spec,
                 bool integer) {
  double value = 0;
  if (integer) {
    if (!node.is_integer()) fail(origin, node, key, "must be an integer");
    value = static_cast<double>(node.as_integer()->get());
  } else {
    if (!node.is_number()) fail(origin, node, key, "must be a number");
    value = node.is_integer() ? static_cast<double>(node.as_integer()->get()) : node.as_floating_point()->get();
  }
  if (!std::isfinite(value) || value < spec.min || value > spec.max) {
    std::ostringstream os;
    os << value << " is out of range " << rangeText(spec);
    fail(origin, node, key, os.str());
  }
}

void checkValue(const std::string& origin, const toml::node& node, const std::string& key, const KeySpec& spec) {
  switch (spec.kind) {
    case Kind::Int: return checkNumber(origin, node, key, spec, true);
    case Kind::Double: return checkNumber(origin, node, key, spec, false);
    case Kind::Bool:
      if (!node.is_boolean()) fail(origin, node, key, "must be true or false");
      return;
    case Kind::String: {
      if (!node.is_string()) fail(origin, node, key, "must be a string");
      const std::string s = node.as_string()->get();
      if (spec.choices.empty()) return;
      for (const auto& c : spec.choices)
        if (c == s) return;
      std::string all;
      for (const auto& c : spec.choices) all += (all.empty() ? "\"" : ", \"") + c + "\"";
      fail(origin, node, key, "\"" + s + "\" is not one of " + all);
    }
    case Kind::StringList: {
      const auto* arr = node.as_array();
      if (!arr || arr->empty()) fail(origin, node, key, "must be a non-empty array of strings");
      for (size_t i = 0; i < arr->size(); ++i) {
        const auto* item = arr->get(i);
        if (!item->is_string()) fail(origin, *item, key + "[" + std::to_string(i) + "]", "must be a string");
        const std::string v = item->as_string()->get();
        if (std::find(spec.choices.begin(), spec.choices.end(), v) == spec.choices.end())
          fail(origin, *item, key + "[" + std::to_string(i) + "]", "\"" + v + "\" is not a known format");
      }
      return;
    }
    case Kind::Vec2:
    case Kind::Vec3: {
      const size_t n = spec.kind == Kind::Vec2 ? 2 : 3;
      const auto* arr = node.as_array();
      if (!arr || arr->size() != n) fail(origin, node, key, "must be an array of " + std::to_string(n) + " numbers");
      for (size_t i = 0; i < n; ++i)
        checkNumber(origin, *arr->get(i), key + "[" + std::to_string(i) + "]", spec, false);
      return;
    }
  }
}

// Checks every key of `table` against the schema and copies it into `merged`.
void mergeChecked(const std::string& origin, const toml::table& table, const std::string& prefix,
                  toml::table& merged) {
  for (const auto& [k, node] : table) {
    const std::string key = prefix.empty() ? std::string(k.str()) : prefix + "." + std::string(k.str());
    if (const auto* sub = node.as_table()) {
      bool known_section = false;
      for (const auto& [name, spec] : schema()) known_section |= name.rfind(key + ".", 0) == 0;
      if (!known_section) fail(origin, node, key, "unknown section");
      auto* target = merged[k].as_table();
      if (!target) target = merged.insert_or_assign(k, toml::table{}).first->second.as_table();
      mergeChecked(origin, *sub, key, *target);
      continue;
    }
    const auto it = schema().find(key);
    if (it == schema().end()) fail(origin, node, key, "unknown key");
    checkValue(origin, node, key, it->second);
    merged.insert_or_assign(k, node);
  }
}

toml::table parseToml(std::string_view text, const std::string& origin) {
  try {
    return toml::parse(text, origin);
  } catch (const toml::parse_error& e) {
    std::ostringstream os;
    os << origin << ":" << e.source().begin.line << ": " << e.description();
    throw ConfigError(os.str());
  }
}

// Typed access to the merged table (every key is present: the default has all).
struct Reader {
  const toml::table& t;
  const toml::node& node(const std::string& key) const {
    const toml::node* n = t.at_path(key).node();
    if (!n) throw ConfigError("embedded default: missing key " + key);
    return *n;
  }
  double num(const std::string& key) const { return node(key).value<double>().value(); }
  long integer(const std::string& key) const { return static_cast<long>(node(key).value<int64_t>().value()); }
  bool flag(const std::string& key) const { return node(key).value<bool>().value(); }
  std::string str(const std::string& key) const { return node(key).value<std::string>().value(); }
  std::vector<std::string> strings(const std::string& key) const {
    std::vector<std::string> out;
    for (const auto& item : *node(key).as_array()) out.push_back(item.value<std::string>().value());
    return out;
  }
  double at(const std::string& key, size_t i) const { return node(key).as_array()->get(i)->value<double>().value(); }
};

Config fromTable(const toml::table& t) {
  const Reader r{t};
  Config c;
  c.run.frames = r.integer("run.frames");
  c.run.pacing = r.str("run.pacing") == "step" ? Pacing::Step : Pacing::RealTime;

  c.detector.width = static_cast<int>(r.integer("detector.width"));
  c.detector.height = static_cast<int>(r.integer("detector.height"));
  c.detector.spacing_col_mm = r.at("detector.pixel_spacing_mm", 0);
  c.detector.spacing_row_mm = r.at("detector.pixel_spacing_mm", 1);
  const double px = r.at("detector.principal_point", 0), py = r.at("detector.principal_point", 1);
  c.detector.cx = px < 0 ? (c.detector.width - 1) / 2.0 : px;
  c.detector.cy = py < 0 ? (c.detector.height - 1) / 2.0 : py;
  c.bits = static_cast<int>(r.integer("detector.bits"));

  c.angulation.primary_deg = r.num("carm.primary_deg");
  c.angulation.secondary_deg = r.num("carm.secondary_deg");
  c.angulation.sid_mm = r.num("carm.sid_mm");
  c.angulation.sod_mm = r.num("carm.sod_mm");
  for (int i = 0; i < 3; ++i) c.angulation.table_mm[i] = r.at("carm.table_mm", static_cast<size_t>(i));
  c.stale_after_ms = r.num("carm.stale_after_ms");
  c.carm_update_hz = r.num("carm.update_hz");
  c.move = {r.flag("carm.move.enabled"), r.num("carm.move.primary_deg"), r.num("carm.move.secondary_deg"),
            r.num("carm.move.start_s"), r.num("carm.move.duration_s")};

  c.sim.seed = r.integer("sim.seed");
  c.sim.fps = r.num("sim.fps");
  c.sim.generations = static_cast<int>(r.integer("sim.generations"));
  c.sim.aneurysm_radius_mm = r.num("sim.aneurysm_radius_mm");
  c.sim.volume_dim = static_cast<int>(r.integer("sim.volume_dim"));
  c.sim.voxel_mm = r.num("sim.voxel_mm");
  c.sim.photons_per_pixel = r.num("sim.photons_per_pixel");
  c.sim.electronic_noise = r.num("sim.electronic_noise");
  c.sim.shutter_radius = r.num("sim.shutter_radius");

  c.mirror = {r.num("mirror.distance_mm"),  r.num("mirror.half_size_mm"),    r.num("mirror.azimuth_deg"),
              r.num("mirror.elevation_deg"), r.num("mirror.input_hz"),       r.num("mirror.azimuth_amplitude_deg"),
              r.num("mirror.elevation_amplitude_deg"), r.num("mirror.period_s")};

  c.mirror.circle = r.str("mirror.shape") == "circle";
  c.mirror.rim_mm = r.num("mirror.rim_mm");
  c.overlay.gl = r.str("overlay.renderer") == "gl";
  c.overlay.occlusive = r.str("overlay.compositing") == "occlusive";
  c.overlay.value_min = r.num("overlay.value_min");
  c.overlay.value_max = r.num("overlay.value_max");
  c.overlay.occlusion_w = r.num("overlay.occlusion_w");
  c.overlay.contour_exponent = r.num("overlay.contour_exponent");
  c.overlay.opacity_per_mm = r.num("overlay.opacity_per_mm");
  c.overlay.threshold = r.num("overlay.threshold");
  c.overlay.step_mm = r.num("overlay.step_mm");
  c.overlay.depth_fade = r.flag("overlay.depth_fade");
  c.egl_device = static_cast<int>(r.integer("render.egl_device"));
  parseDepthEncoding(r.str("overlay.encoding"), c.overlay.encoding);
  c.overlay.roi = r.flag("overlay.roi");
  c.overlay.roi_radius_mm = r.num("overlay.roi_radius_mm");
  c.overlay.roi_outside_factor = r.num("overlay.roi_outside_factor");
  c.overlay.mirror = r.flag("overlay.mirror");
  c.overlay.line_px = static_cast<int>(r.integer("overlay.line_px"));
  c.overlay.window = r.num("overlay.window");
  c.overlay.level = r.num("overlay.level");
  c.input.frames = r.str("input.frames");
  c.input.angulation = r.str("input.angulation");
  c.input.mirror = r.str("input.mirror");
  c.input.v4l2_device = r.str("input.v4l2.device");
  c.input.v4l2_formats = r.strings("input.v4l2.formats");
  c.input.v4l2_buffers = static_cast<int>(r.integer("input.v4l2.buffers"));
  c.input.v4l2_fps = r.num("input.v4l2.fps");
  c.input.no_signal_after_frames = r.num("input.v4l2.no_signal_after_frames");
  c.input.serial_device = r.str("input.serial.device");
  c.input.serial_baud = static_cast<int>(r.integer("input.serial.baud"));
  c.input.udp_bind = r.str("input.udp.bind");
  c.input.udp_port = static_cast<int>(r.integer("input.udp.port"));
  c.input.hid_device = r.str("input.hid.device");
  c.output.v4l2_device = r.str("output.v4l2.device");
  c.output.v4l2_format = r.str("output.v4l2.format");
  c.output.display = r.str("output.display.kind");
  c.output.drm_device = r.str("output.display.drm_device");
  c.output.connector = r.str("output.display.connector");
  c.output.window_width = static_cast<int>(r.integer("output.display.width"));
  c.output.window_height = static_cast<int>(r.integer("output.display.height"));
  c.output.fullscreen = r.flag("output.display.fullscreen");
  c.registration.tracking = r.flag("registration.tracking");
  c.registration.min_vessel_fraction = r.num("registration.min_vessel_fraction");
  c.registration.max_from_machine_deg = r.num("registration.max_from_machine_deg");
  c.registration.max_from_machine_mm = r.num("registration.max_from_machine_mm");
  c.registration.sim_error_deg = r.num("registration.sim_error_deg");
  for (int i = 0; i < 3; ++i)
    c.registration.sim_error_mm[i] = r.at("registration.sim_error_mm", static_cast<size_t>(i));
  return c;
}

}  // namespace

std::string_view defaultConfigToml() { return kDefaultConfigToml; }

Config loadConfig(const std::optional<std::string>& path,
                  const std::vector<std::pair<std::string, std::string>>& overrides) {
  toml::table merged;
  mergeChecked("embedded default", parseToml(defaultConfigToml(), "embedded default"), "", merged);
  for (const auto& [key, spec] : schema())
    if (!merged.at_path(key)) throw ConfigError("embedded default: key " + key + " is not documented there");

  if (path) {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(*path, ec)) throw ConfigError(*path + ": cannot read config file");
    std::ostringstream text;
    text << std::ifstream(*path).rdbuf();
    mergeChecked(*path, parseToml(text.str(), *path), "", merged);
  }
  for (const auto& [key, value] : overrides) {
    // A flag's value goes through the same checks as the file's: key = value.
    const std::string origin = "command line";
    const auto dot = key.rfind('.');
    std::string doc = dot == std::string::npos ? key + " = " + value
                                               : "[" + key.substr(0, dot) + "]\n" + key.substr(dot + 1) + " = " + value;
    mergeChecked(origin, parseToml(doc, origin), "", merged);
  }

  Config c = fromTable(merged);
  try {
    makeCarmView(c.angulation, c.detector);
  } catch (const GeometryError& e) {
    throw ConfigError(std::string("carm: impossible geometry: ") + e.what());
  }
  return c;
}

}  // namespace carmd
