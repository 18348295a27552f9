#pragma once
// hid-recorder captures (hid-tools text format: D:, R:, N:, P:, I:, E: lines, # comments).
// Hand-written because no Debian library reads this text format (hid-tools is Python only).
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/error.hpp"

namespace carmd::drivers {

// The message names the file and the line at fault.
class HidRecordingError : public InputError {
 public:
  explicit HidRecordingError(const std::string& what) : InputError(what, "hid") {}
};

struct HidRecordedEvent {
  double t_s = 0.0;                 // seconds since the recording started
  std::size_t declared_size = 0;    // the size the E: line states
  std::vector<std::uint8_t> bytes;  // the bytes it lists (a report ID first, where used)
  std::size_t line = 0;             // 1-based line in the file
};

struct HidRecordedDevice {
  int index = 0;                         // D: (0 when the file records one device)
  std::vector<std::uint8_t> descriptor;  // R:
  std::string name;                      // N:
  std::string phys;                      // P:
  std::uint32_t bus = 0;                 // I: bus (3 = USB, 5 = Bluetooth, as in linux/input.h)
  std::uint16_t vendor_id = 0;           // I: (hex)
  std::uint16_t product_id = 0;          // I: (hex)
  std::vector<HidRecordedEvent> events;
};

struct HidRecording {
  std::string path;
  std::vector<HidRecordedDevice> devices;
  // Things the reader accepted but a user should know, each naming its line (e.g. an E: line
  // whose byte count differs from the size it states).
  std::vector<std::string> warnings;
};

// Reads a recording; throws HidRecordingError ("FILE:LINE: what is wrong") for a file that
// cannot be opened, malformed hex, a descriptor shorter than its R: length, an E: before
// any device, or a file without any R: descriptor.
HidRecording readHidRecording(const std::string& path);
// The same from text in memory; `name` stands for the file in messages.
HidRecording parseHidRecording(const std::string& text, const std::string& name);

}  // namespace carmd::drivers
