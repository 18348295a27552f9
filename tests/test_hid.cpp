// The HID mirror-control driver on real descriptors and a real hid-recorder capture
// (shared/data/hid), plus hand-made descriptors for the classes the data lacks.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <random>
#include <thread>

#include "core/time.hpp"
#include "drivers/hid_describe.hpp"
#include "drivers/hid_descriptor.hpp"
#include "drivers/hid_mapping.hpp"
#include "drivers/hid_recording.hpp"
#include "drivers/hid_source.hpp"

using namespace carmd;
using namespace carmd::drivers;
using Bytes = std::vector<std::uint8_t>;

namespace {

const std::string kHidData = std::string(CARMD_SHARED_DATA) + "/hid/";
const std::string kIntelliEye = kHidData + "ms_3button_mouse_intellieye_045e_0040.rdesc.bin";
const std::string kNano = kHidData + "ms_nano_transceiver_v2_wireless_045e_0745_if1.rdesc.bin";
const std::string kRollerMouse = kHidData + "contour_rollermouse_red_0b33_1004.hid";

Bytes readBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  EXPECT_TRUE(in) << path;
  return Bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

HidReportDescriptor parseFile(const std::string& path) { return HidReportDescriptor::parse(readBytes(path)); }

HidReportDescriptor rollerMouse() {
  return HidReportDescriptor::parse(readHidRecording(kRollerMouse).devices.at(0).descriptor);
}

// Usages of a field's list, expanded (the lists here are short).
std::vector<std::uint32_t> usagesOf(const HidField& f) {
  std::vector<std::uint32_t> out;
  for (std::uint32_t k = 0; k < f.usageCount(); ++k) out.push_back(f.usageAt(k));
  return out;
}

const HidField& inputField(const HidReportDescriptor& d, std::uint8_t id, std::size_t index) {
  const HidReport* r = d.find(HidReportType::Input, id);
  if (!r || index >= r->fields.size()) throw std::runtime_error("no such input field");
  return r->fields[index];
}

std::int64_t valueOf(const HidDecodedReport& r, std::uint32_t usage) {
  const HidControlValue* v = r.find(usage);
  return v ? v->value : -999999;
}

constexpr std::uint32_t button(std::uint16_t n) { return hidUsage(hid_page::kButton, n); }

}  // namespace

// ---- the MS IntelliEye wired mouse (72 bytes, no report IDs) -----------------------------

// Worked out from the bytes:
//   05 01 09 02 a1 01            Generic Desktop / Mouse, Collection(Application)      [0]
//   09 01 a1 00                  Pointer, Collection(Physical)                         [1]
//   05 09 19 01 29 03 15 00 25 01 75 01 95 03 81 02   Buttons 1..3: 3 x 1 bit at bit 0, data var abs
//   75 05 95 01 81 01            5 constant bits at bit 3
//   05 01 09 30 09 31 09 38 15 81 25 7f 75 08 95 03 81 06   X, Y, Wheel: 3 x 8 bit at bit 8, -127..127, rel
//   c0 05 ff 09 02 15 00 25 01 75 01 95 01 b1 22   Feature: page 0x00FF usage 2, 1 bit, flags 0x22
//   75 07 95 01 b1 01 c0         7 constant feature bits
TEST(HidDescriptor, IntelliEyeMouseFieldsMatchTheBytes) {
  const Bytes bytes = readBytes(kIntelliEye);
  ASSERT_EQ(bytes.size(), 72u);
  const auto d = HidReportDescriptor::parse(bytes);
  EXPECT_FALSE(d.usesReportIds());
  ASSERT_EQ(d.reports().size(), 2u);
  ASSERT_EQ(d.collections().size(), 2u);
  EXPECT_EQ(d.collections()[0].type, HidCollectionType::Application);
  EXPECT_EQ(d.collections()[0].usage, hid_usage::kMouse);
  EXPECT_EQ(d.collections()[0].offset, 4u);
  EXPECT_EQ(d.collections()[1].type, HidCollectionType::Physical);
  EXPECT_EQ(d.collections()[1].usage, hid_usage::kPointer);
  EXPECT_EQ(d.collections()[1].parent, 0);
  EXPECT_EQ(d.applicationUsages(), std::vector<std::uint32_t>{hid_usage::kMouse});

  const HidReport* in = d.find(HidReportType::Input, 0);
  ASSERT_NE(in, nullptr);
  EXPECT_EQ(in->bit_length, 32u);
  EXPECT_EQ(d.reportBytes(HidReportType::Input, 0), 4u);
  ASSERT_EQ(in->fields.size(), 3u);

  const HidField& buttons = in->fields[0];
  EXPECT_EQ(buttons.bit_offset, 0u);
  EXPECT_EQ(buttons.bit_size, 1u);
  EXPECT_EQ(buttons.count, 3u);
  EXPECT_EQ(buttons.logical_min, 0);
  EXPECT_EQ(buttons.logical_max, 1);
  EXPECT_FALSE(buttons.isSigned());
  EXPECT_TRUE(buttons.isVariable());
  EXPECT_FALSE(buttons.isRelative());
  EXPECT_FALSE(buttons.isConstant());
  EXPECT_EQ(buttons.flags, 0x02u);
  EXPECT_EQ(usagesOf(buttons), (std::vector<std::uint32_t>{button(1), button(2), button(3)}));
  EXPECT_EQ(buttons.collection_path, (std::vector<int>{0, 1}));
  EXPECT_EQ(buttons.offset, 24u);

  const HidField& pad = in->fields[1];
  EXPECT_EQ(pad.bit_offset, 3u);
  EXPECT_EQ(pad.bit_size, 5u);
  EXPECT_EQ(pad.count, 1u);
  EXPECT_TRUE(pad.isConstant());
  EXPECT_TRUE(pad.usages.empty());

  const HidField& motion = in->fields[2];
  EXPECT_EQ(motion.bit_offset, 8u);
  EXPECT_EQ(motion.bit_size, 8u);
  EXPECT_EQ(motion.count, 3u);
  EXPECT_EQ(motion.logical_min, -127);
  EXPECT_EQ(motion.logical_max, 127);
  EXPECT_TRUE(motion.isSigned());
  EXPECT_TRUE(motion.isRelative());
  EXPECT_TRUE(motion.isVariable());
  EXPECT_EQ(motion.flags, 0x06u);
  EXPECT_EQ(motion.controlUsage(0), hid_usage::kX);
  EXPECT_EQ(motion.controlUsage(1), hid_usage::kY);
  EXPECT_EQ(motion.controlUsage(2), hid_usage::kWheel);
  EXPECT_EQ(motion.offset, 48u);

  const HidReport* feature = d.find(HidReportType::Feature, 0);
  ASSERT_NE(feature, nullptr);
  EXPECT_EQ(feature->bit_length, 8u);
  ASSERT_EQ(feature->fields.size(), 2u);
  EXPECT_EQ(feature->fields[0].flags, 0x22u);
  EXPECT_EQ(feature->fields[0].controlUsage(0), hidUsage(0x00FF, 0x02));  // 05 ff: page 0x00FF, not 0xFF00
  EXPECT_EQ(feature->fields[0].collection_path, (std::vector<int>{0}));
  EXPECT_TRUE(feature->fields[1].isConstant());
  EXPECT_EQ(feature->fields[1].bit_offset, 1u);
  EXPECT_EQ(feature->fields[1].bit_size, 7u);

  EXPECT_EQ(classifyHidDevice(d).device_class, HidDeviceClass::Mouse);
}

TEST(HidDescriptor, IntelliEyeReportDecodes) {
  const auto d = parseFile(kIntelliEye);
  // Buttons 1 and 3, X -5, Y +2, wheel -1.
  const Bytes report = {0x05, 0xFB, 0x02, 0xFF};
  const auto r = decodeInputReport(d, report);
  ASSERT_TRUE(r.ok()) << r.error;
  EXPECT_EQ(r.values.size(), 6u);  // 3 buttons + 3 axes, the padding gives none
  EXPECT_EQ(valueOf(r, button(1)), 1);
  EXPECT_EQ(valueOf(r, button(2)), 0);
  EXPECT_EQ(valueOf(r, button(3)), 1);
  EXPECT_EQ(valueOf(r, hid_usage::kX), -5);
  EXPECT_EQ(valueOf(r, hid_usage::kY), 2);
  EXPECT_EQ(valueOf(r, hid_usage::kWheel), -1);
  EXPECT_TRUE(r.active(button(1)));
  EXPECT_FALSE(r.active(button(2)));
  // -128 is outside -127..127: not a value.
  const auto out_of_range = decodeInputReport(d, Bytes{0x00, 0x80, 0x00, 0x00});
  ASSERT_TRUE(out_of_range.ok());
  EXPECT_EQ(out_of_range.find(hid_usage::kX), nullptr);
}

TEST(HidDescriptor, ShortOversizedAndEmptyReportsAreRefused) {
  const auto d = parseFile(kIntelliEye);
  const auto short_report = decodeInputReport(d, Bytes{0x01, 0x02, 0x03});
  EXPECT_EQ(short_report.status, HidDecodeStatus::ShortReport);
  EXPECT_NE(short_report.error.find("3 bytes"), std::string::npos) << short_report.error;
  EXPECT_TRUE(short_report.values.empty());
  const auto oversized = decodeInputReport(d, Bytes{0x01, 0x02, 0x03, 0x04, 0x05});
  EXPECT_EQ(oversized.status, HidDecodeStatus::OversizedReport);
  EXPECT_TRUE(oversized.values.empty());
  const auto lenient = decodeInputReport(d, Bytes{0x01, 0x02, 0x03, 0x04, 0x05}, HidLengthPolicy::IgnoreTrailingBytes);
  ASSERT_TRUE(lenient.ok());
  EXPECT_EQ(valueOf(lenient, hid_usage::kX), 2);
  EXPECT_EQ(decodeInputReport(d, Bytes{}).status, HidDecodeStatus::ShortReport);
  // Short is never rescued by the lenient policy.
  EXPECT_EQ(decodeInputReport(d, Bytes{1, 2}, HidLengthPolicy::IgnoreTrailingBytes).status,
            HidDecodeStatus::ShortReport);
}

// ---- the MS Nano Transceiver v2 (wireless receiver, report IDs) --------------------------

TEST(HidDescriptor, WirelessReceiverHasItsReportIdsAndMouseAndConsumerCollections) {
  const auto d = parseFile(kNano);
  EXPECT_TRUE(d.usesReportIds());
  EXPECT_EQ(d.applicationUsages(), (std::vector<std::uint32_t>{hid_usage::kMouse, hid_usage::kConsumerControl}));
  ASSERT_EQ(d.collections().size(), 7u);
  EXPECT_EQ(d.collections()[1].type, HidCollectionType::Logical);
  EXPECT_EQ(d.collections()[1].usage, hid_usage::kMouse);
  EXPECT_EQ(d.collections()[2].usage, hid_usage::kPointer);
  EXPECT_EQ(d.collections()[5].usage, hid_usage::kConsumerControl);
  EXPECT_EQ(d.collections()[5].parent, -1);

  // Report lengths on the wire, ID byte included: worked out from the Report Size/Count items.
  EXPECT_EQ(d.reportBytes(HidReportType::Input, 0x1A), 10u);   // 5 buttons + 3 pad + X,Y,wheel,pan 16 bit
  EXPECT_EQ(d.reportBytes(HidReportType::Input, 0x1F), 3u);    // AC Pan 16 bit
  EXPECT_EQ(d.reportBytes(HidReportType::Input, 0x16), 5u);    // consumer array 16 + vendor array 8 + pad 8
  EXPECT_EQ(d.reportBytes(HidReportType::Input, 0x1C), 4u);    // vendor 8 + 16
  EXPECT_EQ(d.reportBytes(HidReportType::Feature, 0x12), 2u);  // two 2-bit resolution multipliers + 4 pad
  EXPECT_EQ(d.reportBytes(HidReportType::Feature, 0x17), 2u);
  EXPECT_EQ(d.reportBytes(HidReportType::Output, 0x1A), 0u);
  std::size_t inputs = 0;
  for (const auto& r : d.reports()) inputs += r.type == HidReportType::Input;
  EXPECT_EQ(inputs, 4u);

  const HidField& buttons = inputField(d, 0x1A, 0);
  EXPECT_EQ(buttons.count, 5u);
  EXPECT_EQ(usagesOf(buttons).back(), button(5));
  EXPECT_EQ(buttons.collection_path, (std::vector<int>{0, 1, 2}));
  const HidField& xy = inputField(d, 0x1A, 2);
  EXPECT_EQ(xy.bit_offset, 8u);
  EXPECT_EQ(xy.bit_size, 16u);
  EXPECT_EQ(xy.count, 2u);
  EXPECT_EQ(xy.logical_min, -32767);
  EXPECT_EQ(xy.logical_max, 32767);
  EXPECT_TRUE(xy.isRelative());
  const HidField& wheel = inputField(d, 0x1A, 3);
  EXPECT_EQ(wheel.bit_offset, 40u);
  EXPECT_EQ(wheel.controlUsage(0), hid_usage::kWheel);
  EXPECT_EQ(wheel.collection_path, (std::vector<int>{0, 1, 2, 3}));
  const HidField& pan = inputField(d, 0x1A, 4);
  EXPECT_EQ(pan.bit_offset, 56u);
  EXPECT_EQ(pan.controlUsage(0), hid_usage::kAcPan);  // 0a 38 02 after 05 0c
  EXPECT_EQ(d.applicationUsageOf(pan), hid_usage::kMouse);

  const HidField& consumer = inputField(d, 0x16, 0);
  EXPECT_TRUE(consumer.isArray());
  EXPECT_EQ(consumer.usageCount(), 0x400u);
  EXPECT_EQ(consumer.logical_max, 0x3FF);
  EXPECT_EQ(d.applicationUsageOf(consumer), hid_usage::kConsumerControl);
  const HidField& vendor_array = inputField(d, 0x16, 1);
  EXPECT_EQ(vendor_array.usageAt(0), hidUsage(0xFF00, 0xFD01));
  EXPECT_EQ(vendor_array.logical_min, 1);
  EXPECT_EQ(vendor_array.logical_max, 255);  // 26 ff 00
  const HidField& vendor16 = inputField(d, 0x1C, 1);
  EXPECT_EQ(vendor16.logical_max, 65535);  // 27 ff ff 00 00
  EXPECT_FALSE(vendor16.isSigned());

  const HidReport* multipliers = d.find(HidReportType::Feature, 0x12);
  ASSERT_NE(multipliers, nullptr);
  EXPECT_EQ(multipliers->fields[0].controlUsage(0), hid_usage::kResolutionMultiplier);
  EXPECT_EQ(multipliers->fields[0].physical_min, 1);
  EXPECT_EQ(multipliers->fields[0].physical_max, 16);
}

TEST(HidDescriptor, WirelessReceiverReportsDecode) {
  const auto d = parseFile(kNano);
  // Report 0x1A: button 2, X = -300 (0xFED4), Y = +2, wheel +16, pan 0.
  const Bytes mouse = {0x1A, 0x02, 0xD4, 0xFE, 0x02, 0x00, 0x10, 0x00, 0x00, 0x00};
  const auto r = decodeInputReport(d, mouse);
  ASSERT_TRUE(r.ok()) << r.error;
  EXPECT_EQ(r.report_id, 0x1A);
  EXPECT_EQ(valueOf(r, button(1)), 0);
  EXPECT_EQ(valueOf(r, button(2)), 1);
  EXPECT_EQ(valueOf(r, hid_usage::kX), -300);
  EXPECT_EQ(valueOf(r, hid_usage::kY), 2);
  EXPECT_EQ(valueOf(r, hid_usage::kWheel), 16);
  // Report 0x16: consumer array selects Volume Increment (0xE9); vendor array 0 = none.
  const auto c = decodeInputReport(d, Bytes{0x16, 0xE9, 0x00, 0x00, 0x00});
  ASSERT_TRUE(c.ok()) << c.error;
  EXPECT_TRUE(c.active(hidUsage(hid_page::kConsumer, 0xE9)));
  EXPECT_FALSE(c.active(hidUsage(hid_page::kConsumer, 0xEA)));
  EXPECT_EQ(c.values.at(1).usage, 0u) << "vendor array value 0 is below its logical minimum 1: no usage";

  const auto unknown = decodeInputReport(d, Bytes{0x99, 0x00, 0x00});
  EXPECT_EQ(unknown.status, HidDecodeStatus::UnknownReportId);
  EXPECT_NE(unknown.error.find("153"), std::string::npos) << unknown.error;
  // A feature report ID is not an input report.
  EXPECT_EQ(decodeInputReport(d, Bytes{0x12, 0x00}).status, HidDecodeStatus::UnknownReportId);
  EXPECT_EQ(decodeInputReport(d, Bytes(mouse.begin(), mouse.end() - 1)).status, HidDecodeStatus::ShortReport);
}

TEST(HidMapping, ReceiverNeedsItsNameToBeToldFromAMouse) {
  const auto d = parseFile(kNano);
  EXPECT_EQ(classifyHidDevice(d).device_class, HidDeviceClass::Mouse);
  const auto named = classifyHidDevice(d, "Microsoft\xC2\xAE Nano Transceiver v2.0");
  EXPECT_EQ(named.device_class, HidDeviceClass::WirelessReceiver);
  EXPECT_NE(named.reason.find("Nano Transceiver"), std::string::npos);
  EXPECT_EQ(classifyHidDevice(d, "Some Gaming Mouse").device_class, HidDeviceClass::Mouse);
}

// ---- the Contour RollerMouse recording -----------------------------------------------------

TEST(HidRecording, RollerMouseCaptureReads) {
  const HidRecording rec = readHidRecording(kRollerMouse);
  ASSERT_EQ(rec.devices.size(), 1u);
  const auto& dev = rec.devices[0];
  EXPECT_EQ(dev.descriptor.size(), 220u);
  EXPECT_EQ(dev.descriptor.front(), 0x05);
  EXPECT_EQ(dev.descriptor.back(), 0xC0);
  EXPECT_EQ(dev.name, "Contour Design Contour RollerMouse Red");
  EXPECT_EQ(dev.bus, 3u);
  EXPECT_EQ(dev.vendor_id, 0x0B33);
  EXPECT_EQ(dev.product_id, 0x1004);
  ASSERT_EQ(dev.events.size(), 6u);
  EXPECT_DOUBLE_EQ(dev.events[0].t_s, 0.0);
  EXPECT_DOUBLE_EQ(dev.events[1].t_s, 0.003905);
  EXPECT_DOUBLE_EQ(dev.events[5].t_s, 0.171955);
  for (std::size_t k = 1; k < dev.events.size(); ++k) EXPECT_GT(dev.events[k].t_s, dev.events[k - 1].t_s);
  EXPECT_EQ(dev.events[0].line, 6u);
  EXPECT_EQ(dev.events[5].line, 16u);
  for (const auto& e : dev.events) {
    EXPECT_EQ(e.declared_size, 16u);
    EXPECT_EQ(e.bytes.size(), 16u);
    EXPECT_EQ(e.bytes[0], 0x01);
  }
  EXPECT_TRUE(rec.warnings.empty());
}

TEST(HidRecording, RollerMouseDescriptorParses) {
  const auto d = rollerMouse();
  EXPECT_TRUE(d.usesReportIds());
  EXPECT_EQ(d.applicationUsages(),
            (std::vector<std::uint32_t>{hid_usage::kMouse, hid_usage::kKeyboard, hid_usage::kConsumerControl}));
  // 8 buttons + X,Y 16 bit + wheel 8 + consumer 0xFF00 8 + 8 vendor bytes = 120 bits.
  EXPECT_EQ(d.reportBytes(HidReportType::Input, 1), 16u);
  EXPECT_EQ(d.reportBytes(HidReportType::Input, 2), 8u);
  EXPECT_EQ(d.reportBytes(HidReportType::Input, 3), 16u);
  EXPECT_EQ(d.reportBytes(HidReportType::Feature, 4), 16u);
  const HidField& xy = inputField(d, 1, 1);
  EXPECT_EQ(xy.bit_offset, 8u);
  EXPECT_EQ(xy.bit_size, 16u);
  EXPECT_EQ(xy.logical_min, -32760);  // 16 08 80
  EXPECT_EQ(xy.logical_max, 32767);
  const HidField& cff00 = inputField(d, 1, 3);
  EXPECT_EQ(cff00.controlUsage(0), hidUsage(hid_page::kConsumer, 0xFF00));
  EXPECT_EQ(cff00.bit_offset, 48u);
  // Report 3: buttons 9..24, a consumer array 0..0x3FF, System Power Down..Wake Up.
  const HidField& buttons3 = inputField(d, 3, 0);
  EXPECT_EQ(buttons3.usageAt(0), button(9));
  EXPECT_EQ(buttons3.count, 16u);
  EXPECT_EQ(inputField(d, 3, 2).usageAt(2), hidUsage(0x01, 0x83));
  EXPECT_EQ(classifyHidDevice(d, "Contour Design Contour RollerMouse Red").device_class, HidDeviceClass::Mouse);
}

TEST(HidRecording, RollerMouseEventsDecodeToTwoClicksWithoutMotion) {
  const HidRecording rec = readHidRecording(kRollerMouse);
  const auto d = HidReportDescriptor::parse(rec.devices[0].descriptor);
  std::vector<std::int64_t> left, vendor0, vendor1;
  std::int64_t sum_x = 0, sum_y = 0, sum_wheel = 0;
  for (const auto& e : rec.devices[0].events) {
    const auto r = decodeInputReport(d, e.bytes);
    ASSERT_TRUE(r.ok()) << r.error;
    // Field 4: the 8 vendor bytes (FF00:0001, -127..127); hid-decode's comments in the
    // capture read "Vendor Usage 1: 1 , -128 , 0 ..." (the last: "1 , 0 , 0 ...").
    for (const auto& v : r.values) {
      if (v.field_index == 4 && v.control_index == 0) vendor0.push_back(v.value);
      if (v.field_index == 4 && v.control_index == 1) {
        vendor1.push_back(v.value);
        EXPECT_EQ(v.in_range, v.value != -128) << "-128 is below the logical minimum -127";
      }
    }
    EXPECT_EQ(r.report_id, 1);
    left.push_back(valueOf(r, button(1)));
    for (int b = 2; b <= 8; ++b) EXPECT_EQ(valueOf(r, button(static_cast<std::uint16_t>(b))), 0);
    sum_x += valueOf(r, hid_usage::kX);
    sum_y += valueOf(r, hid_usage::kY);
    sum_wheel += valueOf(r, hid_usage::kWheel);
  }
  // The capture is of the double-click button: left down/up twice, the pointer still.
  EXPECT_EQ(left, (std::vector<std::int64_t>{0, 1, 0, 1, 0, 0}));
  EXPECT_EQ(sum_x, 0);
  EXPECT_EQ(sum_y, 0);
  EXPECT_EQ(sum_wheel, 0);
  EXPECT_EQ(vendor0, (std::vector<std::int64_t>{1, 1, 1, 1, 1, 1}));
  EXPECT_EQ(vendor1, (std::vector<std::int64_t>{-128, -128, -128, -128, -128, 0}));
}

TEST(HidRecording, RollerMouseCaptureMapsToPlausibleMirrorInput) {
  const HidRecording rec = readHidRecording(kRollerMouse);
  const auto d = HidReportDescriptor::parse(rec.devices[0].descriptor);
  // Default mouse mapping: left is the orbit button, clicks without motion move nothing.
  HidMirrorMapper plain(defaultHidMirrorMapping(HidDeviceClass::Mouse, &d));
  // A mapping with the left button on SnapAlign: one event per press edge, none on release.
  HidMirrorMapping snap_on_left = defaultHidMirrorMapping(HidDeviceClass::Mouse, &d);
  snap_on_left.snap_align_button = 1;
  HidMirrorMapper snapping(snap_on_left);
  std::vector<MirrorInput> from_plain, from_snapping;
  for (const auto& e : rec.devices[0].events) {
    const auto r = decodeInputReport(d, e.bytes);
    const auto t = static_cast<TimeNs>(e.t_s * 1e9);
    for (const auto& in : plain.map(r, t)) from_plain.push_back(in);
    for (const auto& in : snapping.map(r, t)) from_snapping.push_back(in);
  }
  EXPECT_TRUE(from_plain.empty());
  ASSERT_EQ(from_snapping.size(), 2u);
  EXPECT_EQ(from_snapping[0].action, MirrorAction::SnapAlign);
  EXPECT_EQ(from_snapping[1].action, MirrorAction::SnapAlign);
  EXPECT_EQ(from_snapping[0].t_ns, 3'905'000);
  EXPECT_EQ(from_snapping[1].t_ns, 11'843'000);
  // One byte too many on each report: refused, and refused reports do not move the mirror.
  HidMirrorMapper strict(snap_on_left);
  for (const auto& e : rec.devices[0].events) {
    Bytes padded = e.bytes;
    padded.push_back(0);
    const auto r = decodeInputReport(d, padded);
    EXPECT_EQ(r.status, HidDecodeStatus::OversizedReport);
    EXPECT_TRUE(strict.map(r, 0).empty());
  }
}

TEST(HidMapping, RollerMouseDragOrbitsWithConsistentSigns) {
  const auto d = rollerMouse();
  HidMirrorMapper mapper(defaultHidMirrorMapping(HidDeviceClass::Mouse, &d));
  const double gain = mapper.mapping().orbit_deg_per_count;
  auto report = [](std::uint8_t buttons, std::int16_t x, std::int16_t y, std::int8_t wheel) {
    Bytes b(16, 0);
    b[0] = 1;
    b[1] = buttons;
    b[2] = static_cast<std::uint8_t>(x & 0xFF);
    b[3] = static_cast<std::uint8_t>((x >> 8) & 0xFF);
    b[4] = static_cast<std::uint8_t>(y & 0xFF);
    b[5] = static_cast<std::uint8_t>((y >> 8) & 0xFF);
    b[6] = static_cast<std::uint8_t>(wheel);
    return b;
  };
  double azimuth = 0.0, elevation = 0.0;
  int orbits = 0;
  // Left held, the pointer moves right and away from the user (Y < 0) in ten steps.
  for (int k = 0; k < 10; ++k) {
    const auto r = decodeInputReport(d, report(0x01, 12, -3, 0));
    ASSERT_TRUE(r.ok()) << r.error;
    for (const auto& in : mapper.map(r, k)) {
      ASSERT_EQ(in.action, MirrorAction::Orbit);
      azimuth += in.a;
      elevation += in.b;
      ++orbits;
    }
  }
  EXPECT_EQ(orbits, 10);
  EXPECT_NEAR(azimuth, 120 * gain, 1e-9);
  EXPECT_NEAR(elevation, 30 * gain, 1e-9) << "pushing away raises the mirror";
  // Released: the same motion does nothing.
  EXPECT_TRUE(mapper.map(decodeInputReport(d, report(0x00, 12, -3, 0)), 11).empty());
  // Report 3 (the consumer collection's buttons 9..24) leaves the mouse buttons as they are.
  EXPECT_EQ(mapper.map(decodeInputReport(d, report(0x01, 0, 0, 0)), 12).size(), 0u);
  Bytes consumer(16, 0);
  consumer[0] = 3;
  EXPECT_TRUE(mapper.map(decodeInputReport(d, consumer), 13).empty());
  EXPECT_TRUE(mapper.buttonHeld(1));
  const auto still_orbiting = mapper.map(decodeInputReport(d, report(0x01, -4, 0, 0)), 14);
  ASSERT_EQ(still_orbiting.size(), 1u);
  EXPECT_LT(still_orbiting[0].a, 0.0);
}

// ---- mapping: edges and gains ------------------------------------------------------------

namespace {
// IntelliEye-layout reports: buttons bits 0..2, X, Y, wheel.
Bytes mouseReport(std::uint8_t buttons, std::int8_t x = 0, std::int8_t y = 0, std::int8_t wheel = 0) {
  return {buttons, static_cast<std::uint8_t>(x), static_cast<std::uint8_t>(y), static_cast<std::uint8_t>(wheel)};
}

// A five-button mouse: IntelliEye's layout with buttons 1..5.
Bytes fiveButtonMouseDescriptor() {
  return {0x05, 0x01, 0x09, 0x02, 0xA1, 0x01, 0x09, 0x01, 0xA1, 0x00, 0x05, 0x09, 0x19, 0x01, 0x29, 0x05, 0x15, 0x00,
          0x25, 0x01, 0x75, 0x01, 0x95, 0x05, 0x81, 0x02, 0x75, 0x03, 0x95, 0x01, 0x81, 0x01, 0x05, 0x01, 0x09, 0x30,
          0x09, 0x31, 0x09, 0x38, 0x15, 0x81, 0x25, 0x7F, 0x75, 0x08, 0x95, 0x03, 0x81, 0x06, 0xC0, 0xC0};
}

std::vector<MirrorInput> mapBytes(HidMirrorMapper& m, const HidReportDescriptor& d, const Bytes& b, TimeNs t = 0) {
  const auto r = decodeInputReport(d, b);
  EXPECT_TRUE(r.ok()) << r.error;
  return m.map(r, t);
}
}  // namespace

TEST(HidMapping, ButtonActionsFireOnPressEdgesOnly) {
  const auto d = HidReportDescriptor::parse(fiveButtonMouseDescriptor());
  HidMirrorMapper m(defaultHidMirrorMapping(HidDeviceClass::Mouse, &d));
  EXPECT_TRUE(mapBytes(m, d, mouseReport(0x00)).empty());
  auto first = mapBytes(m, d, mouseReport(0x04), 100);  // middle pressed
  ASSERT_EQ(first.size(), 1u);
  EXPECT_EQ(first[0].action, MirrorAction::SnapAlign);
  EXPECT_EQ(first[0].t_ns, 100);
  EXPECT_TRUE(mapBytes(m, d, mouseReport(0x04)).empty()) << "held: no repeat";
  EXPECT_TRUE(mapBytes(m, d, mouseReport(0x00)).empty()) << "release: nothing";
  EXPECT_EQ(mapBytes(m, d, mouseReport(0x04)).size(), 1u) << "pressed again";
  const auto side = mapBytes(m, d, mouseReport(0x04 | 0x08 | 0x10));  // middle held, both side buttons down
  ASSERT_EQ(side.size(), 2u);
  EXPECT_EQ(side[0].action, MirrorAction::NextEncoding);
  EXPECT_EQ(side[1].action, MirrorAction::ToggleRoi);
  EXPECT_TRUE(mapBytes(m, d, mouseReport(0x04 | 0x08 | 0x10)).empty());
  // After a reset (reconnect) a held button counts as a new press.
  m.reset();
  EXPECT_EQ(mapBytes(m, d, mouseReport(0x04)).size(), 1u);
}

TEST(HidMapping, MouseGainsAndModifiers) {
  const auto d = HidReportDescriptor::parse(fiveButtonMouseDescriptor());
  HidMirrorMapping cfg = defaultHidMirrorMapping(HidDeviceClass::Mouse, &d);
  cfg.orbit_deg_per_count = 0.5;
  cfg.tilt_deg_per_count = 0.1;
  cfg.distance_mm_per_step = 3.0;
  cfg.resize_mm_per_step = 1.5;
  EXPECT_EQ(cfg.wheel_counts_per_detent, 1.0) << "no Resolution Multiplier in this descriptor";
  HidMirrorMapper m(cfg);
  EXPECT_TRUE(mapBytes(m, d, mouseReport(0x00, 10, 10)).empty()) << "motion without a button does nothing";

  auto orbit = mapBytes(m, d, mouseReport(0x01, 10, 4));
  ASSERT_EQ(orbit.size(), 1u);
  EXPECT_EQ(orbit[0].action, MirrorAction::Orbit);
  EXPECT_DOUBLE_EQ(orbit[0].a, 5.0);
  EXPECT_DOUBLE_EQ(orbit[0].b, -2.0);  // Y grows towards the user: the mirror goes down

  auto tilt = mapBytes(m, d, mouseReport(0x02, -10, -20));
  ASSERT_EQ(tilt.size(), 1u);
  EXPECT_EQ(tilt[0].action, MirrorAction::Tilt);
  EXPECT_DOUBLE_EQ(tilt[0].a, -1.0);
  EXPECT_DOUBLE_EQ(tilt[0].b, 2.0);
  // Right overrides left: both held tilt.
  EXPECT_EQ(mapBytes(m, d, mouseReport(0x03, 1, 0)).at(0).action, MirrorAction::Tilt);

  auto distance = mapBytes(m, d, mouseReport(0x00, 0, 0, 2));
  ASSERT_EQ(distance.size(), 1u);
  EXPECT_EQ(distance[0].action, MirrorAction::Distance);
  EXPECT_DOUBLE_EQ(distance[0].a, 6.0);
  auto resize = mapBytes(m, d, mouseReport(0x02, 0, 0, -1));
  ASSERT_EQ(resize.size(), 1u);
  EXPECT_EQ(resize[0].action, MirrorAction::Resize);
  EXPECT_DOUBLE_EQ(resize[0].a, -1.5);

  // orbit_button 0: motion always orbits.
  cfg.orbit_button = 0;
  HidMirrorMapper free_orbit(cfg);
  EXPECT_EQ(mapBytes(free_orbit, d, mouseReport(0x00, 2, 0)).at(0).action, MirrorAction::Orbit);
}

TEST(HidMapping, HighResolutionWheelCountsDetentsByItsMultiplier) {
  const auto d = parseFile(kNano);
  const HidMirrorMapping cfg = defaultHidMirrorMapping(HidDeviceClass::WirelessReceiver, &d);
  EXPECT_DOUBLE_EQ(cfg.wheel_counts_per_detent, 16.0);  // physical maximum of the wheel's multiplier
  HidMirrorMapper m(cfg);
  const auto in = mapBytes(m, d, Bytes{0x1A, 0x00, 0x00, 0x00, 0x00, 0x00, 0x10, 0x00, 0x00, 0x00});
  ASSERT_EQ(in.size(), 1u);
  EXPECT_EQ(in[0].action, MirrorAction::Distance);
  EXPECT_DOUBLE_EQ(in[0].a, cfg.distance_mm_per_step);  // 16 counts = one detent
  // The consumer report leaves the held left button alone.
  EXPECT_TRUE(mapBytes(m, d, Bytes{0x1A, 0x01, 0, 0, 0, 0, 0, 0, 0, 0}).empty());
  EXPECT_TRUE(mapBytes(m, d, Bytes{0x16, 0xE9, 0x00, 0x00, 0x00}).empty());
  const auto drag = mapBytes(m, d, Bytes{0x1A, 0x01, 0x08, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00});
  ASSERT_EQ(drag.size(), 1u);
  EXPECT_EQ(drag[0].action, MirrorAction::Orbit);
  EXPECT_DOUBLE_EQ(drag[0].a, 8 * cfg.orbit_deg_per_count);
}

namespace {
// ShuttleXpress-like: Consumer Control application; shuttle = Dial -7..7, jog = Wheel 0..255
// absolute counter, 5 buttons, 3 padding bits.
Bytes jogShuttleDescriptor() {
  return {0x05, 0x0C, 0x09, 0x01, 0xA1, 0x01,                                                  //
          0x05, 0x01, 0x09, 0x37, 0x15, 0xF9, 0x25, 0x07, 0x75, 0x08, 0x95, 0x01, 0x81, 0x02,  // Dial abs
          0x09, 0x38, 0x15, 0x00, 0x26, 0xFF, 0x00, 0x75, 0x08, 0x95, 0x01, 0x81, 0x02,        // Wheel abs counter
          0x05, 0x09, 0x19, 0x01, 0x29, 0x05, 0x15, 0x00, 0x25, 0x01, 0x75, 0x01, 0x95, 0x05,
          0x81, 0x02, 0x75, 0x03, 0x95, 0x01, 0x81, 0x01, 0xC0};
}
// SpaceNavigator-like: Multi-axis Controller; report 1 X/Y/Z, report 2 Rx/Ry/Rz (16 bit
// -350..350), report 3 two buttons.
Bytes sixDofDescriptor() {
  return {0x05, 0x01, 0x09, 0x08, 0xA1, 0x01,                                                  //
          0xA1, 0x00, 0x85, 0x01, 0x16, 0xA2, 0xFE, 0x26, 0x5E, 0x01, 0x75, 0x10, 0x95, 0x03,  //
          0x09, 0x30, 0x09, 0x31, 0x09, 0x32, 0x81, 0x06, 0xC0,                                //
          0xA1, 0x00, 0x85, 0x02, 0x09, 0x33, 0x09, 0x34, 0x09, 0x35, 0x81, 0x06, 0xC0,        //
          0xA1, 0x02, 0x85, 0x03, 0x05, 0x09, 0x19, 0x01, 0x29, 0x02, 0x15, 0x00, 0x25, 0x01,  //
          0x75, 0x01, 0x95, 0x02, 0x81, 0x02, 0x95, 0x0E, 0x81, 0x03, 0xC0, 0xC0};
}
Bytes axes16(std::uint8_t id, std::int16_t a, std::int16_t b, std::int16_t c) {
  auto lo = [](std::int16_t v) { return static_cast<std::uint8_t>(v & 0xFF); };
  auto hi = [](std::int16_t v) { return static_cast<std::uint8_t>((v >> 8) & 0xFF); };
  return {id, lo(a), hi(a), lo(b), hi(b), lo(c), hi(c)};
}
}  // namespace

TEST(HidMapping, JogShuttleClassifiesAndSteps) {
  const auto d = HidReportDescriptor::parse(jogShuttleDescriptor());
  const auto cls = classifyHidDevice(d);
  ASSERT_EQ(cls.device_class, HidDeviceClass::JogShuttle) << cls.reason;
  const HidMirrorMapping cfg = defaultHidMirrorMapping(HidDeviceClass::JogShuttle, &d);
  HidMirrorMapper m(cfg);
  auto report = [](std::int8_t shuttle, std::uint8_t jog, std::uint8_t buttons) {
    return Bytes{static_cast<std::uint8_t>(shuttle), jog, buttons};
  };
  EXPECT_TRUE(mapBytes(m, d, report(0, 250, 0)).empty()) << "the first jog value is a baseline";
  auto jog = mapBytes(m, d, report(0, 3, 0));  // 250 -> 3 wraps: +9 steps
  ASSERT_EQ(jog.size(), 1u);
  EXPECT_EQ(jog[0].action, MirrorAction::Orbit);
  EXPECT_DOUBLE_EQ(jog[0].a, 9 * cfg.orbit_deg_per_count);
  EXPECT_DOUBLE_EQ(jog[0].b, 0.0);
  auto back = mapBytes(m, d, report(0, 1, 0));
  ASSERT_EQ(back.size(), 1u);
  EXPECT_DOUBLE_EQ(back[0].a, -2 * cfg.orbit_deg_per_count);
  auto up = mapBytes(m, d, report(3, 1, 0));  // shuttle 0 -> 3: three steps up
  ASSERT_EQ(up.size(), 1u);
  EXPECT_DOUBLE_EQ(up[0].b, 3 * cfg.shuttle_deg_per_step);
  EXPECT_TRUE(mapBytes(m, d, report(1, 1, 0)).empty()) << "springing back moves nothing";
  auto down = mapBytes(m, d, report(-2, 1, 0));
  ASSERT_EQ(down.size(), 1u);
  EXPECT_DOUBLE_EQ(down[0].b, -2 * cfg.shuttle_deg_per_step);
  // Button 1 snaps; with button 4 held the jog tilts; with button 5 it changes the distance.
  auto snap = mapBytes(m, d, report(0, 1, 0x01));
  ASSERT_EQ(snap.size(), 1u);
  EXPECT_EQ(snap[0].action, MirrorAction::SnapAlign);
  EXPECT_EQ(mapBytes(m, d, report(0, 2, 0x08)).at(0).action, MirrorAction::Tilt);
  const auto distance = mapBytes(m, d, report(0, 3, 0x10));
  ASSERT_EQ(distance.size(), 1u);
  EXPECT_EQ(distance[0].action, MirrorAction::Distance);
  EXPECT_DOUBLE_EQ(distance[0].a, cfg.distance_mm_per_step);
}

TEST(HidMapping, SixDofCapMovesTheMirrorWithADeadzone) {
  const auto d = HidReportDescriptor::parse(sixDofDescriptor());
  const auto cls = classifyHidDevice(d);
  ASSERT_EQ(cls.device_class, HidDeviceClass::SixDofMouse) << cls.reason;
  const HidMirrorMapping cfg = defaultHidMirrorMapping(HidDeviceClass::SixDofMouse, &d);
  HidMirrorMapper m(cfg);
  EXPECT_TRUE(mapBytes(m, d, axes16(1, 20, -20, 10)).empty()) << "inside the deadzone";
  auto push = mapBytes(m, d, axes16(1, 350, -175, 0));
  ASSERT_EQ(push.size(), 1u);
  EXPECT_EQ(push[0].action, MirrorAction::Orbit);
  EXPECT_DOUBLE_EQ(push[0].a, cfg.six_dof_orbit_deg);
  EXPECT_DOUBLE_EQ(push[0].b, 0.5 * cfg.six_dof_orbit_deg);
  auto lift = mapBytes(m, d, axes16(1, 0, 0, -350));
  ASSERT_EQ(lift.size(), 1u);
  EXPECT_EQ(lift[0].action, MirrorAction::Distance);
  EXPECT_DOUBLE_EQ(lift[0].a, cfg.six_dof_distance_mm);
  auto twist = mapBytes(m, d, axes16(2, 0, 350, -350));
  ASSERT_EQ(twist.size(), 2u);
  EXPECT_EQ(twist[0].action, MirrorAction::Tilt);
  EXPECT_DOUBLE_EQ(twist[0].a, cfg.six_dof_tilt_deg);
  EXPECT_EQ(twist[1].action, MirrorAction::Resize);
  EXPECT_DOUBLE_EQ(twist[1].a, -cfg.six_dof_resize_mm);
  auto buttons = mapBytes(m, d, Bytes{0x03, 0x03, 0x00});
  ASSERT_EQ(buttons.size(), 2u);
  EXPECT_EQ(buttons[0].action, MirrorAction::SnapAlign);
  EXPECT_EQ(buttons[1].action, MirrorAction::NextEncoding);
}

TEST(HidMapping, DeviceClassNamesRoundTrip) {
  for (auto c : {HidDeviceClass::Unknown, HidDeviceClass::Mouse, HidDeviceClass::WirelessReceiver,
                 HidDeviceClass::JogShuttle, HidDeviceClass::SixDofMouse}) {
    HidDeviceClass back = HidDeviceClass::Unknown;
    ASSERT_TRUE(parseHidDeviceClass(toString(c), back));
    EXPECT_EQ(back, c);
  }
  HidDeviceClass dummy;
  EXPECT_FALSE(parseHidDeviceClass("trackball", dummy));
  // A keyboard-only descriptor is nothing to steer with.
  const Bytes keyboard = {0x05, 0x01, 0x09, 0x06, 0xA1, 0x01, 0x05, 0x07, 0x19, 0xE0, 0x29, 0xE7,
                          0x15, 0x00, 0x25, 0x01, 0x75, 0x01, 0x95, 0x08, 0x81, 0x02, 0xC0};
  EXPECT_EQ(classifyHidDevice(HidReportDescriptor::parse(keyboard)).device_class, HidDeviceClass::Unknown);
}

// ---- parser rules and malformed descriptors ------------------------------------------------

namespace {
std::size_t errorOffset(const Bytes& b, std::string* message = nullptr) {
  try {
    HidReportDescriptor::parse(b);
  } catch (const HidDescriptorError& e) {
    if (message) *message = e.what();
    return e.offset();
  }
  ADD_FAILURE() << "parsed without error";
  return static_cast<std::size_t>(-1);
}
}  // namespace

TEST(HidDescriptorErrors, NamedWithTheirOffset) {
  std::string msg;
  EXPECT_EQ(errorOffset({0x05, 0x01, 0xB4}, &msg), 2u);
  EXPECT_NE(msg.find("byte 2"), std::string::npos) << msg;
  EXPECT_NE(msg.find("Pop without Push"), std::string::npos) << msg;
  EXPECT_EQ(errorOffset({0xC0}, &msg), 0u);
  EXPECT_NE(msg.find("End Collection without Collection"), std::string::npos) << msg;
  EXPECT_EQ(errorOffset({0x75, 0x00, 0x95, 0x01, 0x81, 0x02}, &msg), 4u);
  EXPECT_NE(msg.find("Report Size 0"), std::string::npos) << msg;
  EXPECT_EQ(errorOffset({0x75, 0x21}, &msg), 0u);
  EXPECT_NE(msg.find("33"), std::string::npos) << msg;
  // 32 bits x 5000 = 20000 bytes.
  EXPECT_EQ(errorOffset({0x75, 0x20, 0x96, 0x88, 0x13, 0x81, 0x02}, &msg), 5u);
  EXPECT_NE(msg.find("too long"), std::string::npos) << msg;
  EXPECT_EQ(errorOffset({0x26, 0xFF}, &msg), 0u);
  EXPECT_NE(msg.find("truncated"), std::string::npos) << msg;
  EXPECT_EQ(errorOffset({0x85, 0x00}, &msg), 0u);
  EXPECT_NE(msg.find("Report ID 0"), std::string::npos) << msg;
  EXPECT_EQ(errorOffset({0x0C}, &msg), 0u);  // type 3 is reserved
  EXPECT_EQ(errorOffset({0xA1, 0x01, 0x09, 0x01}, &msg), 4u);
  EXPECT_NE(msg.find("still open"), std::string::npos) << msg;
  EXPECT_EQ(errorOffset({0x05, 0x09, 0x19, 0x05, 0x29, 0x02, 0x75, 0x01, 0x95, 0x01, 0x81, 0x02}, &msg), 4u);
  EXPECT_NE(msg.find("below Usage Minimum"), std::string::npos) << msg;
  EXPECT_EQ(errorOffset({0xFE, 0x05, 0x10, 0x00}, &msg), 0u);
  EXPECT_NE(msg.find("long item"), std::string::npos) << msg;
  // Report ID declared after fields went into the unnumbered report.
  EXPECT_EQ(errorOffset({0x75, 0x08, 0x95, 0x01, 0x81, 0x01, 0x85, 0x01}, &msg), 6u);
  EXPECT_EQ(errorOffset({}, &msg), 0u);
}

TEST(HidDescriptorRules, PushPopLongItemsExtendedUsagesAndDelimiters) {
  // Push, a different report size inside, Pop: the second field is back to 8 bits.
  const Bytes push_pop = {0x05, 0x01, 0x15, 0x00, 0x26, 0xFF, 0x00, 0x75, 0x08, 0x95, 0x01, 0xA4, 0x75,
                          0x04, 0x09, 0x30, 0x81, 0x02, 0x81, 0x01, 0xB4, 0x09, 0x31, 0x81, 0x02};
  const auto pp = HidReportDescriptor::parse(push_pop);
  const HidReport* r = pp.find(HidReportType::Input, 0);
  ASSERT_NE(r, nullptr);
  ASSERT_EQ(r->fields.size(), 3u);
  EXPECT_EQ(r->fields[0].bit_size, 4u);
  EXPECT_EQ(r->fields[2].bit_size, 8u);
  EXPECT_EQ(r->fields[2].bit_offset, 8u);
  EXPECT_EQ(r->fields[2].logical_max, 255);

  // A long item is skipped: the IntelliEye descriptor with one in front parses the same.
  Bytes with_long = {0xFE, 0x03, 0xF0, 0xAA, 0xBB, 0xCC};
  const Bytes ie = readBytes(kIntelliEye);
  with_long.insert(with_long.end(), ie.begin(), ie.end());
  const auto wl = HidReportDescriptor::parse(with_long);
  EXPECT_EQ(wl.reportBytes(HidReportType::Input, 0), 4u);
  EXPECT_EQ(wl.collections()[0].offset, 10u);

  // A 4-byte usage names its own page; a short one takes the page declared last before the
  // main item, even after the usage (as Windows and Linux read it).
  const Bytes extended = {0x05, 0x01, 0x0B, 0x38, 0x02, 0x0C, 0x00, 0x09, 0x30,
                          0x05, 0x01, 0x75, 0x08, 0x95, 0x02, 0x81, 0x06};
  const auto ex = HidReportDescriptor::parse(extended);
  const HidField& f = ex.find(HidReportType::Input, 0)->fields[0];
  EXPECT_EQ(f.controlUsage(0), hid_usage::kAcPan);
  EXPECT_EQ(f.controlUsage(1), hid_usage::kX);
  const Bytes late_page = {0x09, 0x31, 0x05, 0x01, 0x75, 0x08, 0x95, 0x01, 0x81, 0x06};
  EXPECT_EQ(HidReportDescriptor::parse(late_page).find(HidReportType::Input, 0)->fields[0].controlUsage(0),
            hid_usage::kY);

  // Within a delimited set only the first usage counts.
  const Bytes delimited = {0x05, 0x01, 0xA9, 0x01, 0x09, 0x30, 0x09, 0x33, 0xA9,
                           0x00, 0x09, 0x31, 0x75, 0x08, 0x95, 0x02, 0x81, 0x06};
  const auto dd = HidReportDescriptor::parse(delimited);
  const HidField& dl = dd.find(HidReportType::Input, 0)->fields[0];
  EXPECT_EQ(usagesOf(dl), (std::vector<std::uint32_t>{hid_usage::kX, hid_usage::kY}));

  // Unit exponent is a 4-bit two's complement nibble: 0x0E = -2.
  const Bytes unit = {0x55, 0x0E, 0x75, 0x08, 0x95, 0x01, 0x81, 0x02};
  EXPECT_EQ(HidReportDescriptor::parse(unit).find(HidReportType::Input, 0)->fields[0].unit_exponent, -2);
}

TEST(HidDescriptorErrors, EveryTruncationOfTheRealDescriptorsIsAnErrorOrACollectionBoundary) {
  struct Case {
    Bytes bytes;
    // The cuts that leave a complete descriptor: after an item outside every collection
    // (before the first Collection, or after a top-level End Collection), worked out from
    // the bytes (Nano: c0 at 0x93 closes the mouse, 05 0c 09 01 follow; RollerMouse: its
    // mouse closes at 0x4d, its keyboard at 0x81).
    std::vector<std::size_t> valid_cuts;
  };
  const std::vector<Case> cases = {
      {readBytes(kIntelliEye), {2, 4}},
      {readBytes(kNano), {2, 4, 0x94, 0x96, 0x98}},
      {readHidRecording(kRollerMouse).devices.at(0).descriptor, {2, 4, 0x4E, 0x50, 0x52, 0x82, 0x84, 0x86}}};
  for (const auto& c : cases) {
    std::vector<std::size_t> parsed;
    for (std::size_t cut = 1; cut < c.bytes.size(); ++cut) {
      const Bytes prefix(c.bytes.begin(), c.bytes.begin() + static_cast<std::ptrdiff_t>(cut));
      try {
        HidReportDescriptor::parse(prefix);
        parsed.push_back(cut);
      } catch (const HidDescriptorError& e) {
        EXPECT_LE(e.offset(), cut) << "cut " << cut << ": " << e.what();
        EXPECT_NE(std::string(e.what()).find("byte "), std::string::npos);
      }
    }
    EXPECT_EQ(parsed, c.valid_cuts) << c.bytes.size() << "-byte descriptor";
  }
}

TEST(HidDescriptorErrors, RandomBytesNeverCrash) {
  std::mt19937 rng(20121105);
  std::uniform_int_distribution<int> byte(0, 255);
  const std::vector<Bytes> real = {readBytes(kIntelliEye), readBytes(kNano),
                                   readHidRecording(kRollerMouse).devices.at(0).descriptor};
  std::size_t parsed = 0, refused = 0, decoded = 0;
  for (int round = 0; round < 6000; ++round) {
    Bytes b;
    if (round % 2 == 0) {
      b.resize(static_cast<std::size_t>(1 + byte(rng) % 96));
      for (auto& x : b) x = static_cast<std::uint8_t>(byte(rng));
    } else {  // a real descriptor with a few bytes changed
      b = real[static_cast<std::size_t>(round / 2) % real.size()];
      const int flips = 1 + byte(rng) % 4;
      for (int k = 0; k < flips; ++k)
        b[static_cast<std::size_t>(byte(rng)) % b.size()] = static_cast<std::uint8_t>(byte(rng));
    }
    try {
      const auto d = HidReportDescriptor::parse(b);
      ++parsed;
      for (const auto& r : d.reports()) {
        if (r.type != HidReportType::Input) continue;
        const std::size_t want = r.byteLength(d.usesReportIds());
        for (std::size_t len : {want - 1, want, want + 1}) {
          Bytes report(len);
          for (auto& x : report) x = static_cast<std::uint8_t>(byte(rng));
          if (d.usesReportIds() && !report.empty()) report[0] = r.id;
          const auto out = decodeInputReport(d, report);
          EXPECT_EQ(out.ok(), len == want) << "length " << len << " of " << want;
          decoded += out.ok();
        }
      }
    } catch (const HidDescriptorError&) {
      ++refused;
    }
  }
  EXPECT_GT(parsed, 100u);
  EXPECT_GT(refused, 1000u);
  EXPECT_GT(decoded, 100u);
}

TEST(HidDescriptor, BitExtraction) {
  const Bytes data = {0xAB, 0xCD, 0xEF, 0x12, 0x80};
  EXPECT_EQ(hidExtractBits(data, 0, 8, false), 0xAB);
  EXPECT_EQ(hidExtractBits(data, 4, 8, false), 0xDA);
  EXPECT_EQ(hidExtractBits(data, 0, 16, true), static_cast<std::int16_t>(0xCDAB));
  EXPECT_EQ(hidExtractBits(data, 0, 32, false), 0x12EFCDAB);
  EXPECT_EQ(hidExtractBits(data, 39, 1, false), 1);
  EXPECT_EQ(hidExtractBits(data, 36, 4, true), -8);
  EXPECT_EQ(hidExtractBits(data, 36, 8, false), 0x08) << "bits past the end read as 0";
}

TEST(HidDescriptor, UsageNames) {
  EXPECT_EQ(hidUsageName(hid_usage::kX), "X");
  EXPECT_EQ(hidUsageName(hid_usage::kWheel), "Wheel");
  EXPECT_EQ(hidUsageName(button(3)), "Button 3");
  EXPECT_EQ(hidUsageName(hid_usage::kAcPan), "AC Pan");
  EXPECT_EQ(hidUsageName(hid_usage::kConsumerControl), "Consumer Control");
  EXPECT_EQ(hidUsageName(hidUsage(0xFF00, 0x01)), "Vendor 0xFF00 usage 0x01");
  EXPECT_EQ(hidUsagePageName(0x0C), "Consumer");
  EXPECT_EQ(hidUsagePageName(0x01), "Generic Desktop");
}

// ---- recording reader errors and forms ----------------------------------------------------

namespace {
std::string recordingError(const std::string& text) {
  try {
    parseHidRecording(text, "test.hid");
  } catch (const HidRecordingError& e) {
    return e.what();
  }
  return "no error";
}
}  // namespace

TEST(HidRecording, ErrorsNameFileAndLine) {
  EXPECT_EQ(recordingError("# c\nR: 2 05 zz\n"), "test.hid:2: 'zz' is not a hex byte");
  EXPECT_EQ(recordingError("R: 4 05 01 09\nN: x\n"), "test.hid:1: R: declares 4 bytes, lists 3");
  EXPECT_EQ(recordingError("R: 2 05 01 09\n"), "test.hid:1: R: declares 2 bytes, lists 3");
  EXPECT_EQ(recordingError("E: 0.0 1 01\n"), "test.hid:1: E: before any R: descriptor or D: device");
  EXPECT_EQ(recordingError("# nothing\n"), "test.hid:1: no R: report descriptor in the file");
  EXPECT_EQ(recordingError("R: 2 05 01\nI: 3 zz 1\n"), "test.hid:2: vendor id 'zz' is not a number");
  EXPECT_EQ(recordingError("R: 2 05 01\nE: x 1 01\n"), "test.hid:2: E: timestamp 'x' is not seconds.micros");
  EXPECT_EQ(recordingError("R: 2 05 01\nhello\n"), "test.hid:2: not a hid-recorder line (expected 'X: ...')");
  try {
    readHidRecording("/nonexistent/file.hid");
    FAIL();
  } catch (const HidRecordingError& e) {
    EXPECT_EQ(std::string(e.what()), "/nonexistent/file.hid:0: cannot open the file");
  }
}

TEST(HidRecording, WrappedDescriptorAndSeveralDevices) {
  // The capture as printed in its source README: R: wrapped over lines.
  const std::string wrapped =
      "R: 6 05 01 09\n02 a1\n01\nN: wrapped\nP: usb-0000:00:14.0-1/input0\nI: 3 045e 0040\n"
      "E: 000001.500000 2 01 02\n";
  const auto rec = parseHidRecording(wrapped, "w.hid");
  ASSERT_EQ(rec.devices.size(), 1u);
  EXPECT_EQ(rec.devices[0].descriptor, (Bytes{0x05, 0x01, 0x09, 0x02, 0xA1, 0x01}));
  EXPECT_EQ(rec.devices[0].phys, "usb-0000:00:14.0-1/input0");
  EXPECT_EQ(rec.devices[0].events.at(0).t_s, 1.5);
  EXPECT_EQ(rec.devices[0].events.at(0).line, 7u);
  EXPECT_TRUE(rec.warnings.empty());

  const std::string two =
      "D: 0\nR: 2 05 01\nN: first\nD: 1\nR: 2 05 0c\nN: second\nD: 0\nE: 0.1 1 aa\nD: 1\nE: 0.2 1 bb\n";
  const auto rec2 = parseHidRecording(two, "two.hid");
  ASSERT_EQ(rec2.devices.size(), 2u);
  EXPECT_EQ(rec2.devices[0].name, "first");
  EXPECT_EQ(rec2.devices[1].index, 1);
  EXPECT_EQ(rec2.devices[0].events.at(0).bytes, Bytes{0xAA});
  EXPECT_EQ(rec2.devices[1].events.at(0).bytes, Bytes{0xBB});
}

// ---- device selection and hidraw descriptor reading ------------------------------------------

TEST(HidSelector, ParsesAndDescribes) {
  const auto vp = HidSelector::parse("045e:0745");
  EXPECT_EQ(vp.vendor_id, 0x045E);
  EXPECT_EQ(vp.product_id, 0x0745);
  EXPECT_FALSE(vp.usage_page.has_value());
  EXPECT_EQ(vp.describe(), "045e:0745");
  const auto vpu = HidSelector::parse("045e:0745@0001:0002");
  EXPECT_EQ(vpu.usage_page, 0x0001);
  EXPECT_EQ(vpu.usage, 0x0002);
  EXPECT_EQ(vpu.describe(), "045e:0745 usage 0001:0002");
  const auto u = HidSelector::parse("usage=0001:0008");
  EXPECT_FALSE(u.vendor_id.has_value());
  EXPECT_EQ(u.usage, 0x0008);
  EXPECT_EQ(HidSelector::parse("/dev/hidraw3").path, "/dev/hidraw3");
  EXPECT_EQ(HidSelector::parse("any").describe(), "any");
  EXPECT_THROW(HidSelector::parse("mouse"), std::invalid_argument);
  EXPECT_THROW(HidSelector::parse("12345:0001"), std::invalid_argument);
  EXPECT_THROW(HidSelector::parse("usage=01"), std::invalid_argument);
}

namespace {
std::vector<HidDeviceInfo> benchDevices() {
  return {
      {"/dev/hidraw10", 0x045E, 0x0745, 0x0001, 0x0002, 1, "Microsoft", "Microsoft Nano Transceiver v2.0", ""},
      {"/dev/hidraw10", 0x045E, 0x0745, 0x000C, 0x0001, 1, "Microsoft", "Microsoft Nano Transceiver v2.0", ""},
      {"/dev/hidraw9", 0x045E, 0x0745, 0x0001, 0x0006, 0, "Microsoft", "Microsoft Nano Transceiver v2.0", ""},
      {"/dev/hidraw2", 0x045E, 0x0040, 0x0001, 0x0002, 0, "Microsoft", "IntelliEye", ""},
      {"/dev/hidraw11", 0x256F, 0xC635, 0x0001, 0x0008, 0, "3Dconnexion", "SpaceMouse Compact", ""},
      {"/dev/hidraw3", 0x0B33, 0x0020, 0x000C, 0x0001, 0, "Contour Design", "ShuttleXpress", ""},
      {"", 0x1234, 0x5678, 0x0001, 0x0002, 0, "", "no path", ""},
  };
}
}  // namespace

TEST(HidSelector, SelectsFromAnEnumeration) {
  const auto devices = benchDevices();
  // The receiver's keyboard interface is hidraw9, its mouse hidraw10: VID:PID picks the mouse.
  const auto receiver = selectHidDevice(devices, HidSelector::parse("045e:0745"));
  ASSERT_TRUE(receiver);
  EXPECT_EQ(receiver->path, "/dev/hidraw10");
  EXPECT_EQ(receiver->usage, 0x0002);
  const auto keyboard = selectHidDevice(devices, HidSelector::parse("045e:0745@0001:0006"));
  ASSERT_TRUE(keyboard);
  EXPECT_EQ(keyboard->path, "/dev/hidraw9");
  const auto spacemouse = selectHidDevice(devices, HidSelector::parse("usage=0001:0008"));
  ASSERT_TRUE(spacemouse);
  EXPECT_EQ(spacemouse->product, "SpaceMouse Compact");
  const auto by_path = selectHidDevice(devices, HidSelector::parse("/dev/hidraw3"));
  ASSERT_TRUE(by_path);
  EXPECT_EQ(by_path->product, "ShuttleXpress");
  // "any": a mouse first, the lowest hidraw number among equals (hidraw2 before hidraw10).
  const auto any = selectHidDevice(devices, HidSelector{});
  ASSERT_TRUE(any);
  EXPECT_EQ(any->path, "/dev/hidraw2");
  EXPECT_FALSE(selectHidDevice(devices, HidSelector::parse("dead:beef")));
  EXPECT_FALSE(selectHidDevice(devices, HidSelector::parse("1234:5678"))) << "an entry without a path cannot be opened";
  EXPECT_FALSE(selectHidDevice({}, HidSelector{}));
}

namespace {
struct TempDir {
  std::filesystem::path path;
  TempDir() {
    path = std::filesystem::temp_directory_path() /
           ("carmd_hid_test_" + std::to_string(::getpid()) + "_" + std::to_string(monotonicNowNs()));
    std::filesystem::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path, ec);
  }
};
}  // namespace

TEST(HidrawDescriptor, ReadFailuresNameThePathAndBothWays) {
  try {
    readHidrawReportDescriptor("/dev/hidraw_carmd_missing", "/nonexistent-sysfs");
    FAIL();
  } catch (const HidDeviceError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("/dev/hidraw_carmd_missing: no report descriptor"), std::string::npos) << m;
    EXPECT_NE(m.find("open:"), std::string::npos) << m;
    EXPECT_NE(m.find("/nonexistent-sysfs/hidraw_carmd_missing/device/report_descriptor"), std::string::npos) << m;
  }
  // A node that is not hidraw: the ioctl fails.
  try {
    readHidrawReportDescriptor("/dev/null", "/nonexistent-sysfs");
    FAIL();
  } catch (const HidDeviceError& e) {
    EXPECT_NE(std::string(e.what()).find("HIDIOCGRDESCSIZE"), std::string::npos) << e.what();
  }
  EXPECT_EQ(readHidrawName("/dev/null"), "");
}

TEST(HidrawDescriptor, FallsBackToSysfs) {
  TempDir tmp;
  const auto node = tmp.path / "hidraw7";
  { std::ofstream(node) << "not a device"; }
  std::filesystem::create_directories(tmp.path / "sys" / "hidraw7" / "device");
  const Bytes ie = readBytes(kIntelliEye);
  {
    std::ofstream out(tmp.path / "sys" / "hidraw7" / "device" / "report_descriptor", std::ios::binary);
    out.write(reinterpret_cast<const char*>(ie.data()), static_cast<std::streamsize>(ie.size()));
  }
  EXPECT_EQ(readHidrawReportDescriptor(node.string(), (tmp.path / "sys").string()), ie);
  // A udev-style symlink resolves to the kernel's node name.
  const auto link = tmp.path / "carm-mouse";
  std::filesystem::create_symlink(node, link);
  EXPECT_EQ(readHidrawReportDescriptor(link.string(), (tmp.path / "sys").string()), ie);
}

// ---- the source, over a scripted backend --------------------------------------------------

namespace {
// Plays the part of hidapi: a device list that can change (hot-plug) and a queue of reads.
struct FakeHid {
  std::mutex mutex;
  std::vector<HidDeviceInfo> devices;
  std::map<std::string, Bytes> descriptors;  // path -> bytes (missing: read fails)
  std::deque<std::optional<Bytes>> reads;    // nullopt: a read error (unplugged)
  int descriptor_reads = 0;
  int opens = 0;
  int enumerations = 0;
};

class FakeConnection final : public HidConnection {
 public:
  explicit FakeConnection(std::shared_ptr<FakeHid> hid) : hid_(std::move(hid)) {}
  int read(std::span<std::uint8_t> buffer, int timeout_ms) override {
    {
      std::lock_guard lock(hid_->mutex);
      if (!hid_->reads.empty()) {
        auto next = hid_->reads.front();
        hid_->reads.pop_front();
        if (!next) return -1;
        const std::size_t n = std::min(buffer.size(), next->size());
        std::copy_n(next->begin(), n, buffer.begin());
        return static_cast<int>(n);
      }
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(timeout_ms));
    return 0;
  }
  std::string lastError() const override { return "device disconnected"; }

 private:
  std::shared_ptr<FakeHid> hid_;
};

class FakeBackend final : public HidBackend {
 public:
  explicit FakeBackend(std::shared_ptr<FakeHid> hid) : hid_(std::move(hid)) {}
  std::vector<HidDeviceInfo> enumerate() override {
    std::lock_guard lock(hid_->mutex);
    ++hid_->enumerations;
    return hid_->devices;
  }
  std::vector<std::uint8_t> reportDescriptor(const std::string& path) override {
    std::lock_guard lock(hid_->mutex);
    ++hid_->descriptor_reads;
    const auto it = hid_->descriptors.find(path);
    if (it == hid_->descriptors.end()) throw HidDeviceError(path + ": no report descriptor (test)");
    return it->second;
  }
  std::unique_ptr<HidConnection> open(const std::string&, std::string&) override {
    std::lock_guard lock(hid_->mutex);
    ++hid_->opens;
    return std::make_unique<FakeConnection>(hid_);
  }

 private:
  std::shared_ptr<FakeHid> hid_;
};

const HidDeviceInfo kRoller = {
    "/dev/hidraw4", 0x0B33, 0x1004, 0x0001, 0x0002, 0, "Contour Design", "Contour RollerMouse Red", ""};

Bytes rollerReport(std::uint8_t buttons, std::int16_t x, std::int16_t y) {
  Bytes b(16, 0);
  b[0] = 1;
  b[1] = buttons;
  b[2] = static_cast<std::uint8_t>(x & 0xFF);
  b[3] = static_cast<std::uint8_t>((x >> 8) & 0xFF);
  b[4] = static_cast<std::uint8_t>(y & 0xFF);
  b[5] = static_cast<std::uint8_t>((y >> 8) & 0xFF);
  return b;
}

HidSourceConfig fastConfig(const std::string& selector) {
  HidSourceConfig c;
  c.selector = HidSelector::parse(selector);
  c.read_timeout_ms = 5;
  c.reconnect_backoff = {std::chrono::milliseconds(2), std::chrono::milliseconds(10)};
  return c;
}
}  // namespace

TEST(HidMirrorSource, ReadsDecodesCountsAndSurvivesReplug) {
  auto hid = std::make_shared<FakeHid>();
  hid->devices = {kRoller};
  hid->descriptors[kRoller.path] = readHidRecording(kRollerMouse).devices.at(0).descriptor;
  Bytes oversized = rollerReport(0x01, 0, 0);
  oversized.push_back(0);
  hid->reads = {rollerReport(0x01, 0, 0),   // left down
                Bytes{0x01, 0x01, 0x02},    // short
                oversized,                  // 17 bytes
                Bytes(16, 0x07),            // report ID 7: unknown
                rollerReport(0x01, 10, 0),  // drag: orbit
                std::nullopt};              // unplugged
  HidMirrorSource source(fastConfig("0b33:1004"), std::make_unique<FakeBackend>(hid));
  EXPECT_EQ(source.status().state, DeviceState::Opening);
  const TimeNs before = monotonicNowNs();
  const auto orbit = source.next();
  const TimeNs after = monotonicNowNs();
  ASSERT_TRUE(orbit);
  EXPECT_EQ(orbit->action, MirrorAction::Orbit);
  EXPECT_GT(orbit->a, 0.0);
  EXPECT_GE(orbit->t_ns, before);
  EXPECT_LE(orbit->t_ns, after);
  EXPECT_EQ(source.status().state, DeviceState::Running);
  EXPECT_EQ(source.deviceClass(), HidDeviceClass::Mouse);
  ASSERT_TRUE(source.device());
  EXPECT_EQ(source.device()->path, "/dev/hidraw4");
  auto c = source.counters();
  EXPECT_EQ(c.reports, 5u);
  EXPECT_EQ(c.decoded_reports, 2u);
  EXPECT_EQ(c.short_reports, 1u);
  EXPECT_EQ(c.oversized_reports, 1u);
  EXPECT_EQ(c.unknown_id_reports, 1u);
  EXPECT_EQ(c.events, 1u);
  EXPECT_FALSE(c.last_report_problem.empty()) << "the reports that did not decode say why";
  EXPECT_EQ(source.status().opens, 1u);
  EXPECT_EQ(source.status().reopens, 0u);

  // Unplug: the device leaves the enumeration; the next read fails; the source is lost and
  // waits. Replugged (as another node): it reconnects, re-reads the descriptor and goes on.
  {
    std::lock_guard lock(hid->mutex);
    hid->devices.clear();
  }
  std::optional<MirrorInput> after_replug;
  std::thread reader([&] { after_replug = source.next(); });
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (source.status().state != DeviceState::Lost && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  EXPECT_EQ(source.status().state, DeviceState::Lost);
  EXPECT_NE(source.status().reason.find("device disconnected"), std::string::npos) << source.status().reason;
  std::this_thread::sleep_for(std::chrono::milliseconds(30));
  EXPECT_EQ(source.status().state, DeviceState::Lost) << "still waiting for the device";
  {
    std::lock_guard lock(hid->mutex);
    HidDeviceInfo back = kRoller;
    back.path = "/dev/hidraw5";
    hid->devices = {back};
    hid->descriptors[back.path] = hid->descriptors[kRoller.path];
    hid->reads = {rollerReport(0x04, 0, 0)};  // middle: snap
  }
  reader.join();
  ASSERT_TRUE(after_replug);
  EXPECT_EQ(after_replug->action, MirrorAction::SnapAlign);
  EXPECT_EQ(source.status().state, DeviceState::Running);
  const DeviceStatus status = source.status();
  EXPECT_EQ(status.losses, 1u) << "the one read error";
  EXPECT_EQ(status.opens, 2u);
  EXPECT_EQ(status.reopens, 1u);
  EXPECT_TRUE(status.reason.empty()) << status.reason;
  EXPECT_NE(status.last_error.find("device disconnected"), std::string::npos) << status.last_error;
  EXPECT_EQ(source.device()->path, "/dev/hidraw5");
  std::lock_guard lock(hid->mutex);
  EXPECT_EQ(hid->descriptor_reads, 2);
}

TEST(HidMirrorSource, StopEndsAWaitingSourceQuickly) {
  auto hid = std::make_shared<FakeHid>();
  HidSourceConfig cfg = fastConfig("dead:beef");
  cfg.reconnect_backoff = {std::chrono::milliseconds(1000), std::chrono::milliseconds(5000)};  // stop() must not wait this out
  HidMirrorSource source(cfg, std::make_unique<FakeBackend>(hid));
  std::optional<MirrorInput> result = MirrorInput{};
  std::thread reader([&] { result = source.next(); });
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(source.status().state, DeviceState::Opening);
  EXPECT_NE(source.status().reason.find("no HID device matches dead:beef"), std::string::npos) << source.status().reason;
  const auto t0 = std::chrono::steady_clock::now();
  source.stop();
  reader.join();
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::milliseconds(500));
  EXPECT_FALSE(result.has_value());
  EXPECT_EQ(source.status().state, DeviceState::Stopped);
}

TEST(HidMirrorSource, StopEndsABlockedRead) {
  auto hid = std::make_shared<FakeHid>();
  hid->devices = {kRoller};
  hid->descriptors[kRoller.path] = readHidRecording(kRollerMouse).devices.at(0).descriptor;
  HidMirrorSource source(fastConfig("0b33:1004"), std::make_unique<FakeBackend>(hid));
  std::optional<MirrorInput> result = MirrorInput{};
  std::thread reader([&] { result = source.next(); });
  std::this_thread::sleep_for(std::chrono::milliseconds(30));
  EXPECT_EQ(source.status().state, DeviceState::Running);
  source.stop();
  reader.join();
  EXPECT_FALSE(result.has_value());
}

TEST(HidMirrorSource, DescriptorFailuresAreCountedAndRetried) {
  auto hid = std::make_shared<FakeHid>();
  hid->devices = {kRoller};  // no descriptor for its path yet: the read fails
  HidMirrorSource source(fastConfig("/dev/hidraw4"), std::make_unique<FakeBackend>(hid));
  std::optional<MirrorInput> result;
  std::thread reader([&] { result = source.next(); });
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (source.counters().descriptor_errors < 2 && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  EXPECT_GE(source.counters().descriptor_errors, 2u);
  EXPECT_EQ(source.status().state, DeviceState::Opening);
  EXPECT_NE(source.status().reason.find("/dev/hidraw4"), std::string::npos) << source.status().reason;
  {
    std::lock_guard lock(hid->mutex);
    hid->descriptors[kRoller.path] = {0x05, 0x01, 0xB4};  // Pop without Push
  }
  const auto until = source.counters().descriptor_errors + 2;
  while (source.counters().descriptor_errors < until && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  EXPECT_NE(source.status().reason.find("Pop without Push"), std::string::npos) << source.status().reason;
  EXPECT_EQ(source.status().opens, 0u);
  {
    std::lock_guard lock(hid->mutex);
    hid->descriptors[kRoller.path] = readHidRecording(kRollerMouse).devices.at(0).descriptor;
    hid->reads = {rollerReport(0x04, 0, 0)};
  }
  reader.join();
  ASSERT_TRUE(result);
  EXPECT_EQ(result->action, MirrorAction::SnapAlign);
  std::lock_guard lock(hid->mutex);
  EXPECT_EQ(hid->opens, 1) << "a device is opened only once its descriptor parsed";
}

TEST(HidMirrorSource, AcceptsOversizedReportsWhenConfigured) {
  auto hid = std::make_shared<FakeHid>();
  hid->devices = {kRoller};
  hid->descriptors[kRoller.path] = readHidRecording(kRollerMouse).devices.at(0).descriptor;
  // The recorded capture's reports, each with one byte too many (devices that pad).
  const HidRecording rec = readHidRecording(kRollerMouse);
  for (const auto& e : rec.devices.at(0).events) {
    Bytes padded = e.bytes;
    padded.push_back(0);
    hid->reads.push_back(padded);
  }
  HidSourceConfig cfg = fastConfig("0b33:1004");
  cfg.accept_oversized_reports = true;
  HidMirrorMapping m = defaultHidMirrorMapping(HidDeviceClass::Mouse);
  m.snap_align_button = 1;  // left clicks snap, so the capture's two clicks show
  cfg.mapping = m;
  HidMirrorSource source(cfg, std::make_unique<FakeBackend>(hid));
  std::vector<MirrorInput> got;
  for (int k = 0; k < 2; ++k) got.push_back(*source.next());
  EXPECT_EQ(got[0].action, MirrorAction::SnapAlign);
  EXPECT_EQ(got[1].action, MirrorAction::SnapAlign);
  EXPECT_LE(got[0].t_ns, got[1].t_ns);
  const auto c = source.counters();
  EXPECT_GE(c.reports, 4u);
  EXPECT_EQ(c.oversized_reports, c.reports) << "decoded, yet counted";
  source.stop();
}

// ---- describe (the CLI's `carmd hid describe`) --------------------------------------------------

TEST(HidDescribe, DescriptorFileJsonAndText) {
  const auto j = describeHid(kIntelliEye);
  EXPECT_EQ(j["kind"], "descriptor");
  EXPECT_EQ(j["class"], "mouse");
  EXPECT_EQ(j["descriptor_bytes"], 72);
  EXPECT_EQ(j["uses_report_ids"], false);
  ASSERT_EQ(j["reports"].size(), 2u);
  const auto& fields = j["reports"][0]["fields"];
  ASSERT_EQ(fields.size(), 3u);
  EXPECT_EQ(fields[0]["usages"][0]["name"], "Button 1 .. Button 3");
  EXPECT_EQ(fields[2]["bit_offset"], 8);
  EXPECT_EQ(fields[2]["logical_min"], -127);
  EXPECT_EQ(fields[2]["relative"], true);
  EXPECT_EQ(fields[2]["usages"][2]["name"], "Wheel");
  EXPECT_EQ(fields[2]["application"], "Mouse");
  const std::string text = renderHidDescription(j);
  EXPECT_NE(text.find("mouse (relative X/Y in a Mouse collection)"), std::string::npos) << text;
  EXPECT_NE(text.find("input report 0x00: 4 bytes"), std::string::npos) << text;
  EXPECT_NE(text.find("var rel  -127..127  X, Y, Wheel  (Mouse)"), std::string::npos) << text;
  EXPECT_NE(text.find("padding"), std::string::npos) << text;
  EXPECT_NE(text.find("feature report 0x00: 1 byte\n"), std::string::npos) << text;
}

TEST(HidDescribe, RecordingAndReceiver) {
  const auto rec = describeHid(kRollerMouse);
  EXPECT_EQ(rec["kind"], "hid-recorder");
  EXPECT_EQ(rec["name"], "Contour Design Contour RollerMouse Red");
  EXPECT_EQ(rec["class"], "mouse");
  EXPECT_EQ(rec["recording"]["events"], 6);
  EXPECT_EQ(rec["recording"]["decode"]["ok"], 6);
  EXPECT_EQ(rec["recording"]["decode"]["oversized report"], 0);
  EXPECT_TRUE(rec["recording"]["warnings"].empty());
  EXPECT_EQ(rec["recording"]["vendor_id"], "0x0B33");
  EXPECT_TRUE(rec["recording"]["mirror_inputs"].empty()) << "clicks without motion, left = orbit button";
  EXPECT_NE(renderHidDescription(rec).find("recording: 6 events, 6 ok"), std::string::npos)
      << renderHidDescription(rec);

  const auto nano = describeHid(kNano);
  std::vector<int> ids;
  for (const auto& r : nano["reports"])
    if (r["type"] == "input") ids.push_back(r["id"].get<int>());
  EXPECT_EQ(ids, (std::vector<int>{0x1A, 0x1F, 0x16, 0x1C}));
  EXPECT_EQ(nano["mapping"]["wheel_counts_per_detent"], 16.0);
  EXPECT_EQ(nano["collections"][5]["usage_name"], "Consumer Control");
}

TEST(HidDescribe, BadInputsGiveNamedErrors) {
  EXPECT_THROW(describeHid("/nonexistent/x.bin"), HidDeviceError);
  EXPECT_THROW(describeHid("/dev/null"), HidDeviceError);
  TempDir tmp;
  const auto bad = tmp.path / "bad.bin";
  {
    std::ofstream out(bad, std::ios::binary);
    out.write("\x05\x01\xb4", 3);
  }
  try {
    describeHid(bad.string());
    FAIL();
  } catch (const HidDescriptorError& e) {
    EXPECT_NE(std::string(e.what()).find(bad.string() + ": HID report descriptor, byte 2: Pop without Push"),
              std::string::npos)
        << e.what();
  }
}
