// The settings table (daemon/config.cpp over the modules' visitFields): the
// checked-in default file is what it prints, every key it lists can be set from
// the command line with the file's checks and messages, and bad input names the
// file, line and key.
#include <gtest/gtest.h>
#include <unistd.h>
#include <toml++/toml.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "daemon/config.hpp"

namespace carmd {
namespace {

namespace fs = std::filesystem;

std::string readFile(const fs::path& p) {
  std::ostringstream os;
  os << std::ifstream(p).rdbuf();
  return os.str();
}

// The error text a load gives, or "" when it loads.
std::string loadError(const std::optional<std::string>& path,
                      const std::vector<std::pair<std::string, std::string>>& overrides = {}) {
  try {
    loadConfig(path, overrides);
  } catch (const ConfigError& e) {
    return e.what();
  }
  return "";
}

// What follows "origin:line: " in a ConfigError, so a file's and a flag's compare.
std::string afterOrigin(const std::string& message, const std::string& origin) {
  EXPECT_EQ(message.rfind(origin + ":", 0), 0u) << message;
  const auto colon = message.find(": ", origin.size());
  return colon == std::string::npos ? message : message.substr(colon + 2);
}

// Parses `value` as the TOML value of a key (for comparing two spellings of it).
toml::table asToml(const std::string& value) { return toml::parse("v = " + value); }

// A valid value other than the default, in TOML, for each kind.
std::string otherNumber(double d, const Range& r, bool integer) {
  double v = d + 1.0 <= r.max ? d + 1.0 : d - 1.0;
  if (!integer && r.max - r.min < 4.0) v = d + 0.25 * (d + 0.25 <= r.max ? 1 : -1) * std::min(1.0, r.max - r.min);
  std::ostringstream os;
  os.precision(17);
  os << v;
  std::string s = os.str();
  if (!integer && s.find_first_of(".e") == std::string::npos) s += ".0";
  return s;
}

std::string otherValue(const ConfigKey& k) {
  const toml::table t = asToml(k.default_value);
  const toml::node& n = *t.get("v");
  switch (k.kind) {
    case OptionKind::Bool: return n.as_boolean()->get() ? "false" : "true";
    case OptionKind::Integer: return otherNumber(static_cast<double>(n.as_integer()->get()), k.range, true);
    case OptionKind::Number: return otherNumber(n.value<double>().value(), k.range, false);
    case OptionKind::Text: return "\"settings-test\"";
    case OptionKind::Choice:
      for (const auto& c : k.choices)
        if ("\"" + c + "\"" != k.default_value) return "\"" + c + "\"";
      return k.default_value;  // a single choice
    case OptionKind::ChoiceList: return "[\"" + k.choices.front() + "\"]";
    case OptionKind::Numbers: {
      std::string out = "[";
      for (size_t i = 0; i < k.count; ++i)
        out += (i ? ", " : "") + otherNumber(n.as_array()->get(i)->value<double>().value(), k.range, false);
      return out + "]";
    }
  }
  return k.default_value;
}

TEST(Config, TheCheckedInDefaultFileIsWhatTheTablePrints) {
  const fs::path file = fs::path(CARMD_SOURCE_DIR) / "daemon" / "default_config.toml";
  ASSERT_TRUE(fs::is_regular_file(file)) << file;
  EXPECT_EQ(readFile(file), std::string(defaultConfigToml()))
      << "regenerate it: build/bin/carmd config > daemon/default_config.toml";
}

TEST(Config, ThePrintedDefaultLoadsAndHoldsEveryKeyOnce) {
  const fs::path file = fs::path(CARMD_SOURCE_DIR) / "daemon" / "default_config.toml";
  EXPECT_EQ(loadError(file.string()), "");
  const toml::table printed = toml::parse(defaultConfigToml());
  std::set<std::string> keys;
  const Config defaults;
  for (const ConfigKey& k : configKeys()) {
    EXPECT_TRUE(keys.insert(k.key).second) << "bound twice: " << k.key;
    const toml::node* n = printed.at_path(k.key).node();
    ASSERT_NE(n, nullptr) << k.key << " is not in the printed default";
    EXPECT_EQ(configValue(defaults, k.key), k.default_value) << k.key;
  }
  EXPECT_GT(keys.size(), 80u);
}

// Each key set alone (as --set does) changes that key and no other: the table
// binds every key to its own member, and reads back what it was given.
TEST(Config, EveryKeyRoundTripsThroughSet) {
  const std::vector<ConfigKey> keys = configKeys();
  for (const ConfigKey& k : keys) {
    const std::string value = otherValue(k);
    Config c;
    ASSERT_NO_THROW(setConfigValue(c, k.key, value, "command line")) << k.key << " = " << value;
    const std::string read = configValue(c, k.key);
    EXPECT_TRUE(asToml(value) == asToml(read)) << k.key << ": set " << value << ", read " << read;
    if (k.kind != OptionKind::Choice || k.choices.size() > 1) {
      EXPECT_NE(read, k.default_value) << k.key;
    }
    for (const ConfigKey& other : keys) {
      if (other.key != k.key) {
        EXPECT_EQ(configValue(c, other.key), other.default_value) << k.key << " moved " << other.key;
      }
    }
  }
}

// configToml writes every key of a configuration so that loadConfig reads back the
// same settings (the raw recording's config.toml): every key changed at once.
TEST(Config, AWrittenConfigurationLoadsBackToTheSameSettings) {
  Config c;
  for (const ConfigKey& k : configKeys()) {
    if (k.key.starts_with("carm.") || k.key.starts_with("biplane.carm.") || k.key.starts_with("detector.") ||
        k.key == "run.pacing" || k.key.find("sod_mm") != std::string::npos)
      continue;  // the geometry must stay possible (resolveConfig checks it)
    setConfigValue(c, k.key, otherValue(k), "test");
  }
  setConfigValue(c, "carm.primary_deg", "-12.345678901234567", "test");
  resolveConfig(c);
  const std::string text = configToml(c);
  const auto path = std::filesystem::temp_directory_path() / ("carmd-config-" + std::to_string(::getpid()) + ".toml");
  std::ofstream(path) << text;
  const Config back = loadConfig(path.string());
  std::filesystem::remove(path);
  EXPECT_EQ(configToml(back), text);
  for (const ConfigKey& k : configKeys()) EXPECT_EQ(configValue(back, k.key), configValue(c, k.key)) << k.key;
}

// An out-of-range or mistyped value is refused with the same message from a file
// and from --set; the file's names the file, its line and the key.
TEST(Config, BadValuesGetTheSameMessageFromTheFileAndFromSet) {
  const fs::path dir = fs::temp_directory_path() / ("carmd-config-test-" + std::to_string(getpid()));
  fs::create_directories(dir);
  const fs::path file = dir / "bad.toml";
  size_t checked = 0;
  for (const ConfigKey& k : configKeys()) {
    std::string bad;
    if ((k.kind == OptionKind::Integer || k.kind == OptionKind::Number) && k.range.max < 1e299)
      bad = k.kind == OptionKind::Integer ? std::to_string(static_cast<long long>(k.range.max) + 1)
                                          : std::to_string(k.range.max * 2 + 1);
    else if (k.kind == OptionKind::Choice)
      bad = "\"no-such-choice\"";
    else if (k.kind == OptionKind::Bool)
      bad = "\"yes\"";
    else if (k.kind == OptionKind::Numbers)
      bad = "[1.0]";
    else
      continue;
    const auto dot = k.key.rfind('.');
    std::ofstream(file) << "# line 1\n[" << k.key.substr(0, dot) << "]\n" << k.key.substr(dot + 1) << " = " << bad
                        << "\n";
    const std::string from_file = loadError(file.string());
    const std::string from_flag = loadError(std::nullopt, {{k.key, bad}});
    ASSERT_FALSE(from_file.empty()) << k.key << " = " << bad << " was accepted";
    EXPECT_EQ(from_file.rfind(file.string() + ":3: " + k.key + ": ", 0), 0u) << from_file;
    EXPECT_EQ(afterOrigin(from_file, file.string()), afterOrigin(from_flag, "command line")) << k.key;
    ++checked;
  }
  EXPECT_GT(checked, 70u);
  fs::remove_all(dir);
}

TEST(Config, OutOfRangeAndUnknownNamesNameFileLineAndKey) {
  const fs::path dir = fs::temp_directory_path() / ("carmd-config-names-" + std::to_string(getpid()));
  fs::create_directories(dir);
  const fs::path file = dir / "c.toml";
  std::ofstream(file) << "[input.v4l2]\ndevice = \"/dev/video3\"\nbuffers = 33\n";
  EXPECT_EQ(loadError(file.string()), file.string() + ":3: input.v4l2.buffers: 33 is out of range [2, 32]");
  EXPECT_EQ(loadError(std::nullopt, {{"input.v4l2.buffers", "33"}}),
            "command line:2: input.v4l2.buffers: 33 is out of range [2, 32]");
  std::ofstream(file) << "[overlay]\n\nroi_radius = 3.0\n";
  EXPECT_EQ(loadError(file.string()), file.string() + ":3: overlay.roi_radius: unknown key");
  EXPECT_EQ(loadError(std::nullopt, {{"overlay.roi_radius", "3.0"}}), "command line:2: overlay.roi_radius: unknown key");
  std::ofstream(file) << "[input.v4l2]\nformats = [\"Y16\", \"NV12\"]\n";
  EXPECT_EQ(loadError(file.string()), file.string() + ":2: input.v4l2.formats[1]: \"NV12\" is not a known format");
  fs::remove_all(dir);
}

// A file written today's way still loads to the same settings (keys and meaning kept).
TEST(Config, KeysReachTheModulesTheyConfigure) {
  const Config c = loadConfig(std::nullopt, {{"detector.principal_point", "[100.0, -1.0]"},
                                             {"detector.width", "300"},
                                             {"input.angulation", "\"udp\""},
                                             {"output.display.kind", "\"kms\""},
                                             {"overlay.renderer", "\"cpu\""},
                                             {"overlay.compositing", "\"front-to-back\""},
                                             {"input.v4l2.formats", "[\"MJPEG\", \"GREY\"]"},
                                             {"sim.seed", "3"}});
  EXPECT_DOUBLE_EQ(c.detector.cx, 100.0);
  EXPECT_DOUBLE_EQ(c.detector.cy, (512 - 1) / 2.0);
  EXPECT_EQ(c.detector.width, 300);
  EXPECT_EQ(c.input.angulation, AngulationInput::Udp);
  EXPECT_EQ(c.display, DisplayOutput::Kms);
  EXPECT_EQ(c.overlay.renderer, OverlayRenderer::Cpu);
  EXPECT_EQ(c.render.compositing, Compositing::FrontToBack);
  EXPECT_EQ(c.capture.formats,
            (std::vector<drivers::CapturePixelFormat>{drivers::CapturePixelFormat::Mjpeg, drivers::CapturePixelFormat::Grey}));
  EXPECT_EQ(c.sim.phantom.seed, 3u);
  EXPECT_EQ(c.sim.fluoro.seed, 3u * 7919u + 11u);
}

}  // namespace
}  // namespace carmd
