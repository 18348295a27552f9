#include "daemon/live_control.hpp"

#include <algorithm>
#include <limits>

namespace carmd {

const std::vector<std::string>& liveConfigKeys() {
  // What the compositor and the 3D layer read per frame: the picture's look.
  static const std::vector<std::string> keys = {
      "overlay.enabled",       "overlay.encoding",    "overlay.roi",       "overlay.roi_radius_mm",
      "overlay.threshold",     "overlay.occlusion_w", "overlay.compositing", "overlay.mirror",
      "overlay.window",        "overlay.level",
  };
  return keys;
}

LiveControl::LiveControl(const Config& initial) : current_(initial) {}

std::vector<std::pair<std::string, std::string>> LiveControl::changeSettings(
    const std::vector<std::pair<std::string, std::string>>& changes, const std::string& origin) {
  const auto& live = liveConfigKeys();
  std::lock_guard lock(mutex_);
  Config next = current_;
  for (const auto& [key, value] : changes) {
    if (std::find(live.begin(), live.end(), key) == live.end()) {
      const auto keys = configKeys();
      const std::string& name = key;  // clang 14 cannot capture a structured binding
      const bool known = std::any_of(keys.begin(), keys.end(), [&](const ConfigKey& k) { return k.key == name; });
      throw SettingError(key, origin + ": " + key +
                                  (known ? ": cannot change while running (set it in the configuration and restart)"
                                         : ": unknown setting"));
    }
    try {
      setConfigValue(next, key, value, origin);
    } catch (const ConfigError& e) {
      throw SettingError(key, e.what());
    }
  }
  try {
    resolveConfig(next);
  } catch (const ConfigError& e) {
    throw SettingError("", e.what());
  }
  current_ = std::move(next);
  for (const auto& change : changes)
    if (std::find(changed_.begin(), changed_.end(), change.first) == changed_.end()) changed_.push_back(change.first);
  std::vector<std::pair<std::string, std::string>> now;
  for (const auto& change : changes) now.emplace_back(change.first, configValue(current_, change.first));
  return now;
}

std::string LiveControl::value(const std::string& key) const {
  std::lock_guard lock(mutex_);
  return configValue(current_, key);
}

void LiveControl::mirror(MirrorAction action, double a, double b) {
  commands_.publish({monotonicNowNs(), action, a, b});
}

std::optional<LiveControl::SettingsChange> LiveControl::takeSettings() {
  std::lock_guard lock(mutex_);
  if (changed_.empty()) return std::nullopt;
  SettingsChange change{current_, std::move(changed_)};
  changed_.clear();
  return change;
}

void LiveControl::spotOfInterest(const Eigen::Vector3d& patient_mm) {
  std::lock_guard lock(mutex_);
  soi_ = patient_mm;
}

std::optional<Eigen::Vector3d> LiveControl::takeSpotOfInterest() {
  std::lock_guard lock(mutex_);
  std::optional<Eigen::Vector3d> out;
  out.swap(soi_);
  return out;
}

std::vector<MirrorInput> LiveControl::takeMirrorCommands() {
  return commands_.drainUntil(std::numeric_limits<TimeNs>::max());
}

}  // namespace carmd
