#pragma once
// `carmd hid describe FILE|/dev/hidrawN`: what a HID device's report descriptor declares
// (reports, fields, usages by name, collections), which device class carmd takes it for and
// the mirror mapping it would use by default. A bench tester's answer to "why does this
// jog/shuttle do nothing".
#include <nlohmann/json_fwd.hpp>
#include <string>

#include "drivers/hid_descriptor.hpp"

namespace carmd::drivers {

// `path_or_device`: a raw descriptor (.bin, e.g. a copy of sysfs report_descriptor), a
// hid-recorder file (its first R: descriptor; the recorded events are counted and decoded),
// or a hidraw node (descriptor by ioctl or sysfs, name by HIDIOCGRAWNAME). Throws
// HidDescriptorError, HidRecordingError or HidDeviceError with a message naming the input.
nlohmann::json describeHid(const std::string& path_or_device);

// The same for a descriptor already parsed (`product_name` helps tell receivers from mice).
nlohmann::json describeHidDescriptor(const HidReportDescriptor& descriptor, const std::string& product_name = {});

// A plain-text rendering of describeHid()'s result, one line per collection and field.
std::string renderHidDescription(const nlohmann::json& description);

}  // namespace carmd::drivers
