// HID report descriptors and input reports (drivers/hid_descriptor.hpp, hid_mapping.hpp,
// hid_describe.hpp). The input is a descriptor, optionally followed by the marker
// "HIDREPORTS" and input reports, each one length byte and that many bytes. Without
// reports, reports of every declared length are cut from the input itself.
#include <string_view>

#include "fuzz/fuzz_support.hpp"
#include "fuzz/hid_exercise.hpp"

using namespace carmd::drivers;

CARMD_FUZZ_TARGET(hid_descriptor) {
  carmd::fuzz::quiet();
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  const auto parts = carmd::fuzz::splitInput(input, "HIDREPORTS", 2);
  const auto bytes = [](std::string_view s) {
    return std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(s.data()), s.size());
  };
  std::vector<std::vector<std::uint8_t>> reports;
  if (parts.size() == 2) {
    const auto r = bytes(parts[1]);
    for (std::size_t at = 0; at < r.size();) {
      const std::size_t n = std::min<std::size_t>(r[at], r.size() - at - 1);
      reports.emplace_back(r.begin() + static_cast<std::ptrdiff_t>(at + 1),
                           r.begin() + static_cast<std::ptrdiff_t>(at + 1 + n));
      at += 1 + n;
    }
  }
  try {
    const HidReportDescriptor d = HidReportDescriptor::parse(bytes(parts[0]));
    carmd::fuzz::exerciseHid(d, parts.size() == 2 ? bytes(parts[1]) : bytes(parts[0]), reports);
  } catch (const HidDescriptorError&) {
  }
  return 0;
}
