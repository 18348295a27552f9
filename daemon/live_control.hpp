#pragma once
// How the room changes a running carmd: a surface (the HTTP API, later
// OpenIGTLink) sends mirror commands and settings changes, and the frame loop
// applies them between two frames, so every frame is drawn with one set of
// settings. A settings change goes through the configuration's own table
// (setConfigValue), with its checks and messages: all keys of a change are set,
// or none.
#include <cstdint>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "core/mailbox.hpp"
#include "core/mirror_controller.hpp"
#include "daemon/config.hpp"

namespace carmd {

// A refused settings change: the message names the key, `key` is it ("" when the
// change as a whole is impossible).
class SettingError : public ConfigError {
 public:
  SettingError(std::string k, const std::string& what) : ConfigError(what), key(std::move(k)) {}
  std::string key;
};

// The keys a running pipeline can change (the others need a restart).
const std::vector<std::string>& liveConfigKeys();

class LiveControl {
 public:
  explicit LiveControl(const Config& initial);

  // Surfaces. Sets each (key, TOML value) on a copy of the current settings and
  // publishes the copy for the loop; throws SettingError naming the key (an unknown
  // key, one that cannot change while running, a bad value) and changes nothing.
  // Returns the keys' values as now set (TOML text).
  std::vector<std::pair<std::string, std::string>> changeSettings(
      const std::vector<std::pair<std::string, std::string>>& changes, const std::string& origin);
  // The current value of a live key (TOML text).
  std::string value(const std::string& key) const;
  void mirror(MirrorAction action, double a = 0.0, double b = 0.0);
  // Moves the spot of interest (the mirror's orbit centre and the ROI's) to a
  // patient point (LPS mm); the newest one sent wins.
  void spotOfInterest(const Eigen::Vector3d& patient_mm);

  // The frame loop: the settings as changed since the last call, and the keys the
  // changes named (in order, repeats kept once), if any.
  struct SettingsChange {
    Config config;
    std::vector<std::string> keys;
  };
  std::optional<SettingsChange> takeSettings();
  // Every mirror command sent since the last call, oldest first.
  std::vector<MirrorInput> takeMirrorCommands();
  // The spot of interest sent since the last call, if any.
  std::optional<Eigen::Vector3d> takeSpotOfInterest();
  std::uint64_t mirrorCommands() const { return commands_.counters().published; }

 private:
  mutable std::mutex mutex_;
  Config current_;
  std::vector<std::string> changed_;
  EventQueue<MirrorInput> commands_{256};
  std::optional<Eigen::Vector3d> soi_;
};

}  // namespace carmd
