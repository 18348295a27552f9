#pragma once
// What carmd does with a parsed HID descriptor, shared by fuzz_hid_descriptor and
// fuzz_hid_recording: describe it, classify it, decode reports and map them to mirror input.
#include <nlohmann/json.hpp>

#include <cstdint>
#include <span>
#include <vector>

#include "drivers/hid_describe.hpp"
#include "drivers/hid_descriptor.hpp"
#include "drivers/hid_mapping.hpp"

namespace carmd::fuzz {

inline void exerciseHid(const drivers::HidReportDescriptor& d, std::span<const std::uint8_t> report_bytes,
                        const std::vector<std::vector<std::uint8_t>>& reports) {
  using namespace drivers;
  (void)renderHidDescription(describeHidDescriptor(d, "Nano Receiver"));
  const HidClassification c = classifyHidDevice(d);
  HidMirrorMapper mapper(defaultHidMirrorMapping(c.device_class, &d));
  HidMirrorMapper jog(defaultHidMirrorMapping(HidDeviceClass::JogShuttle, &d));
  HidMirrorMapper six(defaultHidMirrorMapping(HidDeviceClass::SixDofMouse, &d));
  TimeNs t = 0;
  const auto decode = [&](std::span<const std::uint8_t> bytes) {
    for (const HidLengthPolicy policy : {HidLengthPolicy::Exact, HidLengthPolicy::IgnoreTrailingBytes}) {
      const HidDecodedReport r = decodeInputReport(d, bytes, policy);
      t += 1000000;
      (void)mapper.map(r, t);
      (void)jog.map(r, t);
      (void)six.map(r, t);
      for (const std::uint32_t usage : {hid_usage::kX, hid_usage::kWheel, hidUsage(hid_page::kButton, 1)}) {
        (void)r.find(usage);
        (void)r.active(usage);
      }
    }
  };
  for (const auto& r : reports) decode(r);
  // Reports of every input layout's exact length, cut from `report_bytes` in turn.
  if (report_bytes.empty()) return;
  std::size_t at = 0;
  std::vector<std::uint8_t> buf;
  for (int round = 0; round < 2; ++round)
    for (const HidReport& layout : d.reports()) {
      if (layout.type != HidReportType::Input) continue;
      const std::size_t n = std::min(layout.byteLength(d.usesReportIds()), kHidMaxReportBytes);
      buf.resize(n);
      for (std::size_t i = 0; i < n; ++i) buf[i] = report_bytes[(at + i) % report_bytes.size()];
      if (d.usesReportIds() && n > 0) buf[0] = layout.id;
      at += n;
      decode(buf);
    }
  mapper.reset();
}

}  // namespace carmd::fuzz
