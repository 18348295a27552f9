// hid-recorder files (drivers/hid_recording.hpp): the input is the file's text. Every
// device's descriptor is then parsed and its recorded events decoded and mapped, as
// `carmd hid` and the replaying source do.
#include <string>

#include "drivers/hid_recording.hpp"
#include "fuzz/fuzz_support.hpp"
#include "fuzz/hid_exercise.hpp"

using namespace carmd::drivers;

CARMD_FUZZ_TARGET(hid_recording) {
  carmd::fuzz::quiet();
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const HidRecording rec = parseHidRecording(text, "fuzz.hid");
    for (const HidRecordedDevice& dev : rec.devices) {
      std::vector<std::vector<std::uint8_t>> reports;
      for (const HidRecordedEvent& e : dev.events) reports.push_back(e.bytes);
      try {
        const HidReportDescriptor d = HidReportDescriptor::parse(dev.descriptor);
        carmd::fuzz::exerciseHid(d, {}, reports);
      } catch (const HidDescriptorError&) {
      }
    }
  } catch (const HidRecordingError&) {
  }
  return 0;
}
