#include "daemon/control_requests.hpp"

#include <spdlog/spdlog.h>

#include <utility>
#include <vector>

#include "daemon/config.hpp"
#include "daemon/live_control.hpp"

namespace carmd {
using nlohmann::json;

namespace {

// A JSON value as the TOML value text the configuration table reads.
std::string tomlText(const json& v) {
  if (v.is_string() || v.is_boolean() || v.is_number()) return v.dump();
  if (v.is_array()) return v.dump();
  throw ConfigError("expected a string, number, boolean or array");
}

// POST /api/mirror: {"action": ..., and its amounts}.
struct MirrorCommand {
  MirrorAction action;
  double a = 0, b = 0;
};
MirrorCommand mirrorCommand(const json& body) {
  if (!body.is_object() || !body.contains("action") || !body["action"].is_string())
    throw ConfigError("action: expected one of align, orbit, tilt, distance, resize, next_encoding, toggle_roi");
  const std::string action = body["action"];
  const auto number = [&](const char* key, double lo, double hi) {
    if (!body.contains(key)) return 0.0;
    if (!body[key].is_number()) throw ConfigError(std::string(key) + ": expected a number");
    const double v = body[key];
    if (!(v >= lo && v <= hi)) throw ConfigError(fmt::format("{}: {} is outside [{}, {}]", key, v, lo, hi));
    return v;
  };
  if (action == "align") return {MirrorAction::SnapAlign};
  if (action == "orbit") return {MirrorAction::Orbit, number("azimuth_deg", -360, 360), number("elevation_deg", -180, 180)};
  if (action == "tilt") return {MirrorAction::Tilt, number("yaw_deg", -90, 90), number("pitch_deg", -90, 90)};
  if (action == "distance") return {MirrorAction::Distance, number("delta_mm", -300, 300)};
  if (action == "resize") return {MirrorAction::Resize, number("delta_mm", -150, 150)};
  if (action == "next_encoding") return {MirrorAction::NextEncoding};
  if (action == "toggle_roi") return {MirrorAction::ToggleRoi};
  throw ConfigError("action: " + action +
                    " is not one of align, orbit, tilt, distance, resize, next_encoding, toggle_roi");
}

}  // namespace

json jsonValue(const std::string& toml) {
  json v = json::parse(toml, nullptr, false);
  return v.is_discarded() ? json(toml) : v;
}

HttpReply postSettings(LiveControl& control, const std::string& body_text) {
  const auto fail = [](const std::string& message, const std::string& field = {}) {
    json body = {{"error", message}};
    if (!field.empty()) body["field"] = field;
    return HttpReply{400, body.dump()};
  };
  const json body = json::parse(body_text, nullptr, false);
  if (!body.is_object() || body.empty())
    return fail("expected a JSON object of settings, e.g. {\"overlay.encoding\": \"HSI\"}");
  std::vector<std::pair<std::string, std::string>> changes;
  for (const auto& [key, value] : body.items()) {
    try {
      changes.emplace_back(key, tomlText(value));
    } catch (const ConfigError& e) {
      return fail(key + ": " + e.what(), key);
    }
  }
  try {
    json applied = json::object();
    for (const auto& [key, value] : control.changeSettings(changes, "POST /api/settings"))
      applied[key] = jsonValue(value);
    spdlog::info("http: settings changed: {}", applied.dump());
    return {200, json{{"applied", applied}}.dump()};
  } catch (const SettingError& e) {
    return fail(e.what(), e.key);
  }
}

HttpReply postMirror(LiveControl& control, const std::string& body_text) {
  const json body = json::parse(body_text, nullptr, false);
  try {
    const MirrorCommand c = mirrorCommand(body);
    control.mirror(c.action, c.a, c.b);
    return {202, json{{"queued", toString(c.action)}}.dump()};
  } catch (const ConfigError& e) {
    const std::string what = e.what();
    json out = {{"error", what}};
    const std::string field = what.substr(0, what.find(':'));
    if (!field.empty()) out["field"] = field;
    return {400, out.dump()};
  }
}

}  // namespace carmd
