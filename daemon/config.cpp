#include "daemon/config.hpp"

#include <toml++/toml.h>

#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

namespace carmd {
namespace {

constexpr Choice<DisplayOutput> kDisplayOutputs[] = {
    {"none", DisplayOutput::None}, {"window", DisplayOutput::Window}, {"kms", DisplayOutput::Kms}};

// The one table: which TOML section holds which module's settings. A struct's
// visitFields names its keys; the few keys bound here are the daemon's own or
// those whose TOML shape needs the daemon (principal point, bits).
OptionList describe(Config& c) {
  OptionList v;
  v.section("run").fields(c.run);
  v.section("detector").fields(c.detector);
  v.field("principal_point", std::array{&c.principal_point[0], &c.principal_point[1]},
          "[column, row] of the central ray; negative: the image centre", Range{-1, 8192});
  v.field("bits", c.sim.fluoro.bits, "8..16 significant bits per pixel of the frames", Range{8, 16});
  v.section("carm").fields(c.angulation, c.carm);
  v.section("carm.move", "optional simulated C-arm motion (the overlay is stale while moving)").fields(c.move);
  v.section("sim").fields(c.sim);
  v.section("sim.devices", "faults and the C-arm link of a simulated run (what `carmd soak` sets)").fields(c.sim_devices);
  v.section("mirror").fields(c.mirror_look, c.mirror, c.mirror_script);
  v.section("overlay").fields(c.overlay);
  c.mirror.visitOverlayFields(v);
  v.fields(c.render, c.overlay_style);
  v.section("input", "the suite's devices (carmd run without --sim)").fields(c.input);
  v.section("input.v4l2").fields(c.capture);
  v.section("input.serial").fields(c.serial);
  v.section("input.udp").fields(c.udp);
  v.section("input.hid").field("device", c.input.hid_device,
                               "\"VID:PID\", \"VID:PID@page:usage\", \"usage=page:usage\", \"/dev/hidrawN\" or \"any\"");
  v.section("output.v4l2").fields(c.v4l2_output);
  v.section("output.display")
      .field("kind", c.display,
             "\"window\" (X11, the bench), \"kms\" (fullscreen on DRM/KMS, the kiosk: no X server) or \"none\"",
             kDisplayOutputs);
  v.fields(c.display_options);
  v.section("registration").fields(c.registration, c.tracker);
  v.section("instrument", "the live catheter or guidewire tip, placed on the model and shown in the overlay and "
                          "the mirror").fields(c.instrument);
  v.section("biplane", "a biplane system's second plane (B)").fields(c.biplane);
  v.section("biplane.carm", "plane B's start angulation in simulation (the table is plane A's)");
  v.field("primary_deg", c.angulation_b.primary_deg, "LAO +, RAO -", Range{-180, 180});
  v.field("secondary_deg", c.angulation_b.secondary_deg, "CRAN +, CAUD -", Range{-90, 90});
  v.field("sid_mm", c.angulation_b.sid_mm, "source to image (detector) distance", Range{100, 3000});
  v.field("sod_mm", c.angulation_b.sod_mm, "source to isocentre distance", Range{50, 2900});
  v.section("biplane.input.v4l2", "plane B's grabber, C-arm link (the kind of [input]) and output").fields(c.capture_b);
  v.section("biplane.input.serial").fields(c.serial_b);
  v.section("biplane.input.udp").fields(c.udp_b);
  v.section("biplane.output.v4l2").fields(c.v4l2_output_b);
  v.section("render").field("egl_device", c.egl_device,
                            "EGL device index; -1: CARMD_EGL_DEVICE, else the first that works", Range{-1, 64});
  v.section("http", "the status and control API and its web page (docs/http-api.md)").fields(c.http);
  v.section("record", "what `--record DIR` writes").fields(c.record);
  v.section("pacs", "sending finished recordings to the PACS (docs/pacs.md)").fields(c.pacs);
  v.section("igtl", "the OpenIGTLink server for navigation workstations (docs/openigtlink.md)").fields(c.igtl);
  v.section("limits", "memory one input may take once read; larger ones are refused before loading").fields(c.limits);
  return v;
}

// The table bound to one Config, with its options by key.
class Schema {
 public:
  explicit Schema(Config& c) : list_(describe(c)) {
    for (const Option& o : list_.options()) by_key_.emplace(o.key(), &o);
  }
  Schema(const Schema&) = delete;
  Schema& operator=(const Schema&) = delete;

  const Option* find(const std::string& key) const {
    const auto it = by_key_.find(key);
    return it == by_key_.end() ? nullptr : it->second;
  }
  bool isSection(const std::string& key) const {
    for (const auto& [k, o] : by_key_)
      if (k.rfind(key + ".", 0) == 0) return true;
    return false;
  }
  const OptionList& list() const { return list_; }

 private:
  OptionList list_;
  std::map<std::string, const Option*> by_key_;
};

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

double checkNumber(const std::string& origin, const toml::node& node, const std::string& key, const Range& range,
                   bool integer) {
  double value = 0;
  if (integer) {
    if (!node.is_integer()) fail(origin, node, key, "must be an integer");
    value = static_cast<double>(node.as_integer()->get());
  } else {
    if (!node.is_number()) fail(origin, node, key, "must be a number");
    value = node.is_integer() ? static_cast<double>(node.as_integer()->get()) : node.as_floating_point()->get();
  }
  if (!std::isfinite(value) || value < range.min || value > range.max) {
    std::ostringstream os;
    os << value << " is out of range [" << range.min << ", " << range.max << "]";
    fail(origin, node, key, os.str());
  }
  return value;
}

// The node's value as the option's kind, or a ConfigError naming origin, line and key.
OptionValue checkedValue(const std::string& origin, const toml::node& node, const std::string& key, const Option& o) {
  switch (o.kind) {
    case OptionKind::Integer:
      checkNumber(origin, node, key, o.range, true);
      return static_cast<std::int64_t>(node.as_integer()->get());
    case OptionKind::Number: return checkNumber(origin, node, key, o.range, false);
    case OptionKind::Bool:
      if (!node.is_boolean()) fail(origin, node, key, "must be true or false");
      return node.as_boolean()->get();
    case OptionKind::Text:
      if (!node.is_string()) fail(origin, node, key, "must be a string");
      return node.as_string()->get();
    case OptionKind::Choice: {
      if (!node.is_string()) fail(origin, node, key, "must be a string");
      const std::string s = node.as_string()->get();
      for (const auto& c : o.choices)
        if (c == s) return s;
      std::string all;
      for (const auto& c : o.choices) all += (all.empty() ? "\"" : ", \"") + c + "\"";
      fail(origin, node, key, "\"" + s + "\" is not one of " + all);
    }
    case OptionKind::ChoiceList: {
      const auto* arr = node.as_array();
      if (!arr || arr->empty()) fail(origin, node, key, "must be a non-empty array of strings");
      std::vector<std::string> out;
      for (size_t i = 0; i < arr->size(); ++i) {
        const auto* item = arr->get(i);
        const std::string item_key = key + "[" + std::to_string(i) + "]";
        if (!item->is_string()) fail(origin, *item, item_key, "must be a string");
        const std::string s = item->as_string()->get();
        bool known = false;
        for (const auto& c : o.choices) known |= c == s;
        if (!known) fail(origin, *item, item_key, "\"" + s + "\" is not a known format");
        out.push_back(s);
      }
      return out;
    }
    case OptionKind::Numbers: {
      const auto* arr = node.as_array();
      if (!arr || arr->size() != o.count)
        fail(origin, node, key, "must be an array of " + std::to_string(o.count) + " numbers");
      std::vector<double> out;
      for (size_t i = 0; i < o.count; ++i)
        out.push_back(checkNumber(origin, *arr->get(i), key + "[" + std::to_string(i) + "]", o.range, false));
      return out;
    }
  }
  fail(origin, node, key, "unsupported option kind");
}

// Checks every key of `table` against the schema and sets it.
void apply(const Schema& schema, const std::string& origin, const toml::table& table, const std::string& prefix) {
  for (const auto& [k, node] : table) {
    const std::string key = prefix.empty() ? std::string(k.str()) : prefix + "." + std::string(k.str());
    if (const auto* sub = node.as_table()) {
      if (!schema.isSection(key)) fail(origin, node, key, "unknown section");
      apply(schema, origin, *sub, key);
      continue;
    }
    const Option* o = schema.find(key);
    if (!o) fail(origin, node, key, "unknown key");
    o->set(checkedValue(origin, node, key, *o));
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

// ---- printing the documented default ------------------------------------------

std::string tomlNumber(double d) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, d);
  std::string s(buf, r.ptr);
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";  // stays a TOML float
  return s;
}

std::string tomlString(const std::string& s) {
  std::string out = "\"";
  for (const char ch : s) {
    if (ch == '"' || ch == '\\') out += '\\';
    out += ch;
  }
  return out + "\"";
}

std::string tomlValue(const OptionValue& v) {
  struct Format {
    std::string operator()(bool b) const { return b ? "true" : "false"; }
    std::string operator()(std::int64_t i) const { return std::to_string(i); }
    std::string operator()(double d) const { return tomlNumber(d); }
    std::string operator()(const std::string& s) const { return tomlString(s); }
    std::string operator()(const std::vector<double>& v) const {
      std::string out = "[";
      for (size_t i = 0; i < v.size(); ++i) out += (i ? ", " : "") + tomlNumber(v[i]);
      return out + "]";
    }
    std::string operator()(const std::vector<std::string>& v) const {
      std::string out = "[";
      for (size_t i = 0; i < v.size(); ++i) out += (i ? ", " : "") + tomlString(v[i]);
      return out + "]";
    }
  };
  return std::visit(Format{}, v);
}

// `text`, then its doc as a comment from column 27 (one space further if longer).
std::string documented(std::string text, const std::string& doc) {
  if (doc.empty()) return text + "\n";
  text.resize(std::max<size_t>(text.size() + 1, 27), ' ');
  return text + "# " + doc + "\n";
}

constexpr const char* kHeader =
    "# carmd configuration: every key carmd reads, with its default. `carmd config`\n"
    "# prints this file from the settings table (daemon/config.cpp, and the options\n"
    "# structs next to each module); a test checks that daemon/default_config.toml\n"
    "# is what it prints (regenerate it with `carmd config > daemon/default_config.toml`).\n"
    "# A file given with --config overrides any of these keys; command-line flags\n"
    "# override the file. Unknown keys and out-of-range values are refused with the\n"
    "# key's name and line.\n";

std::string printDefaults() {
  Config defaults;
  const Schema schema(defaults);
  std::string out = kHeader;
  for (const OptionSection& s : schema.list().sections()) {
    out += "\n" + documented("[" + s.name + "]", s.doc);
    for (const Option& o : schema.list().options())
      if (o.section == s.name) out += documented(o.name + " = " + tomlValue(o.get()), o.doc);
  }
  return out;
}

}  // namespace

std::string_view toString(DisplayOutput d) {
  for (const auto& c : kDisplayOutputs)
    if (c.value == d) return c.name;
  return "?";
}

std::string_view defaultConfigToml() {
  static const std::string text = printDefaults();
  return text;
}

std::vector<ConfigKey> configKeys() {
  Config c;
  const Schema schema(c);
  std::vector<ConfigKey> keys;
  for (const Option& o : schema.list().options())
    keys.push_back({o.key(), o.doc, tomlValue(o.get()), o.kind, o.range, o.choices, o.count});
  return keys;
}

std::string configToml(const Config& config) {
  Config copy = config;
  const Schema schema(copy);
  std::string text;
  for (const Option& o : schema.list().options()) text += o.key() + " = " + tomlValue(o.get()) + "\n";
  return text;
}

std::string configValue(const Config& config, const std::string& key) {
  Config copy = config;  // the table binds members it may set; this one only reads
  const Schema schema(copy);
  const Option* o = schema.find(key);
  if (!o) throw ConfigError(key + ": unknown key");
  return tomlValue(o->get());
}

void setConfigValue(Config& config, const std::string& key, const std::string& toml_value,
                    const std::string& origin) {
  // The value goes through the same checks as a file's: [section] key = value.
  const auto dot = key.rfind('.');
  const std::string doc = dot == std::string::npos
                              ? key + " = " + toml_value
                              : "[" + key.substr(0, dot) + "]\n" + key.substr(dot + 1) + " = " + toml_value;
  const Schema schema(config);
  apply(schema, origin, parseToml(doc, origin), "");
}

void resolveConfig(Config& c) {
  Detector& d = c.detector;
  d.cx = c.principal_point[0] < 0 ? (d.width - 1) / 2.0 : c.principal_point[0];
  d.cy = c.principal_point[1] < 0 ? (d.height - 1) / 2.0 : c.principal_point[1];
  c.sim.fluoro.seed = c.sim.noiseSeed();
  c.angulation_b.table_mm = c.angulation.table_mm;  // one table under both planes
  try {
    makeCarmView(c.angulation, c.detector);
  } catch (const GeometryError& e) {
    throw ConfigError(std::string("carm: impossible geometry: ") + e.what());
  }
  try {
    makeCarmView(c.angulation_b, c.detector);
  } catch (const GeometryError& e) {
    throw ConfigError(std::string("biplane.carm: impossible geometry: ") + e.what());
  }
}

Config loadConfig(const std::optional<std::string>& path,
                  const std::vector<std::pair<std::string, std::string>>& overrides) {
  Config c;
  if (path) {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(*path, ec)) throw ConfigError(*path + ": cannot read config file");
    std::ostringstream text;
    text << std::ifstream(*path).rdbuf();
    const Schema schema(c);
    apply(schema, *path, parseToml(text.str(), *path), "");
  }
  for (const auto& [key, value] : overrides) setConfigValue(c, key, value, "command line");
  resolveConfig(c);
  return c;
}

}  // namespace carmd
