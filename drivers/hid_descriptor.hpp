#pragma once
// HID report descriptors (HID 1.11 §6.2.2) parsed into the layout of every report, and
// input reports decoded with that layout. Written here rather than taken from a library:
// hidapi hands out raw bytes only, and the kernel's parser is not reachable from user space.
//
// Usages are "extended" 32-bit values throughout: usage page in the high 16 bits, usage ID
// in the low 16 bits (0x00010030 = Generic Desktop / X).
#include <cstddef>
#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/error.hpp"

namespace carmd::drivers {

// A descriptor that cannot be trusted: the message names the byte offset of the item at
// fault and what is wrong with it.
class HidDescriptorError : public InputError {
 public:
  // `source` (a file or device) prefixes the message where given.
  HidDescriptorError(std::size_t offset, const std::string& problem, const std::string& source = {});
  std::size_t offset() const { return offset_; }
  const std::string& problem() const { return problem_; }

 private:
  std::size_t offset_;
  std::string problem_;
};

enum class HidReportType : std::uint8_t { Input, Output, Feature };
const char* toString(HidReportType type);

// Largest report carmd accepts, report ID byte included (the kernel's HID_MAX_BUFFER_SIZE).
constexpr std::size_t kHidMaxReportBytes = 16384;

constexpr std::uint32_t hidUsage(std::uint16_t page, std::uint16_t id) {
  return (static_cast<std::uint32_t>(page) << 16) | id;
}
constexpr std::uint16_t hidUsagePage(std::uint32_t usage) { return static_cast<std::uint16_t>(usage >> 16); }
constexpr std::uint16_t hidUsageId(std::uint32_t usage) { return static_cast<std::uint16_t>(usage & 0xFFFF); }

namespace hid_page {
constexpr std::uint16_t kGenericDesktop = 0x01;
constexpr std::uint16_t kKeyboard = 0x07;
constexpr std::uint16_t kLed = 0x08;
constexpr std::uint16_t kButton = 0x09;
constexpr std::uint16_t kConsumer = 0x0C;
constexpr std::uint16_t kDigitizer = 0x0D;
}  // namespace hid_page

namespace hid_usage {
constexpr std::uint32_t kPointer = hidUsage(0x01, 0x01);
constexpr std::uint32_t kMouse = hidUsage(0x01, 0x02);
constexpr std::uint32_t kJoystick = hidUsage(0x01, 0x04);
constexpr std::uint32_t kKeyboard = hidUsage(0x01, 0x06);
constexpr std::uint32_t kMultiAxisController = hidUsage(0x01, 0x08);
constexpr std::uint32_t kX = hidUsage(0x01, 0x30);
constexpr std::uint32_t kY = hidUsage(0x01, 0x31);
constexpr std::uint32_t kZ = hidUsage(0x01, 0x32);
constexpr std::uint32_t kRx = hidUsage(0x01, 0x33);
constexpr std::uint32_t kRy = hidUsage(0x01, 0x34);
constexpr std::uint32_t kRz = hidUsage(0x01, 0x35);
constexpr std::uint32_t kDial = hidUsage(0x01, 0x37);
constexpr std::uint32_t kWheel = hidUsage(0x01, 0x38);
constexpr std::uint32_t kResolutionMultiplier = hidUsage(0x01, 0x48);
constexpr std::uint32_t kConsumerControl = hidUsage(0x0C, 0x01);
constexpr std::uint32_t kAcPan = hidUsage(0x0C, 0x238);
}  // namespace hid_usage

// Collection item data (HID 1.11 §6.2.2.6).
enum class HidCollectionType : std::uint8_t {
  Physical = 0,
  Application = 1,
  Logical = 2,
  Report = 3,
  NamedArray = 4,
  UsageSwitch = 5,
  UsageModifier = 6,
};
std::string toString(HidCollectionType type);  // vendor-defined types print as "vendor 0xNN"

struct HidCollection {
  HidCollectionType type = HidCollectionType::Physical;
  std::uint32_t usage = 0;  // the first usage declared before the Collection item (0: none)
  int parent = -1;          // index into HidReportDescriptor::collections(), -1 at top level
  std::size_t offset = 0;   // byte offset of the Collection item
};

// Consecutive usages [first, last] on one page.
struct HidUsageRange {
  std::uint32_t first = 0;
  std::uint32_t last = 0;
  std::uint32_t size() const { return last - first + 1; }
};

// Input/Output/Feature item data bits (HID 1.11 §6.2.2.5).
namespace hid_flag {
constexpr std::uint32_t kConstant = 1u << 0;
constexpr std::uint32_t kVariable = 1u << 1;
constexpr std::uint32_t kRelative = 1u << 2;
constexpr std::uint32_t kWrap = 1u << 3;
constexpr std::uint32_t kNonLinear = 1u << 4;
constexpr std::uint32_t kNoPreferredState = 1u << 5;
constexpr std::uint32_t kNullState = 1u << 6;
constexpr std::uint32_t kVolatile = 1u << 7;  // Output/Feature only
constexpr std::uint32_t kBufferedBytes = 1u << 8;
}  // namespace hid_flag

// One Input/Output/Feature main item: `count` controls of `bit_size` bits each, packed
// from `bit_offset` (counted from the first bit after the report ID byte, if any).
struct HidField {
  HidReportType report_type = HidReportType::Input;
  std::uint8_t report_id = 0;  // 0: the descriptor declares no report IDs
  std::uint32_t bit_offset = 0;
  std::uint32_t bit_size = 0;
  std::uint32_t count = 0;
  // 64-bit so that an unsigned 32-bit maximum (27 ff ff ff ff) keeps its value.
  std::int64_t logical_min = 0;
  std::int64_t logical_max = 0;
  std::int64_t physical_min = 0;  // both 0: the physical range is the logical one (§6.2.2.7)
  std::int64_t physical_max = 0;
  std::int32_t unit_exponent = 0;
  std::uint32_t unit = 0;
  std::uint32_t flags = 0;
  // Variable fields: control i has the i-th usage of these ranges taken in order, the last
  // usage repeating for any further controls. Array fields: a control holding value v
  // selects usage number (v - logical_min).
  std::vector<HidUsageRange> usages;
  std::vector<int> collection_path;  // indices into collections(), outermost first
  std::size_t offset = 0;            // byte offset of the main item

  bool isConstant() const { return (flags & hid_flag::kConstant) != 0; }
  bool isVariable() const { return (flags & hid_flag::kVariable) != 0; }
  bool isArray() const { return !isVariable(); }
  bool isRelative() const { return (flags & hid_flag::kRelative) != 0; }
  bool hasNullState() const { return (flags & hid_flag::kNullState) != 0; }
  // The controls hold two's complement values when the logical range reaches below 0.
  bool isSigned() const { return logical_min < 0; }
  std::uint32_t usageCount() const;
  // The usage at position `index` of the usage list (0 where the list is shorter or empty).
  std::uint32_t usageAt(std::uint32_t index) const;
  // The usage of control `control` of a variable field (last usage repeats).
  std::uint32_t controlUsage(std::uint32_t control) const;
  bool hasUsage(std::uint32_t usage) const;
};

struct HidReport {
  HidReportType type = HidReportType::Input;
  std::uint8_t id = 0;
  std::uint32_t bit_length = 0;  // of the data after the report ID byte
  std::vector<HidField> fields;
  // Bytes on the wire: the report ID byte (where IDs are used) plus the data rounded up.
  std::size_t byteLength(bool with_report_id) const { return (with_report_id ? 1 : 0) + (bit_length + 7) / 8; }
};

class HidReportDescriptor {
 public:
  // Throws HidDescriptorError.
  static HidReportDescriptor parse(std::span<const std::uint8_t> bytes);

  const std::vector<HidReport>& reports() const { return reports_; }
  const std::vector<HidCollection>& collections() const { return collections_; }
  const std::vector<std::uint8_t>& bytes() const { return bytes_; }
  bool usesReportIds() const { return uses_report_ids_; }
  const HidReport* find(HidReportType type, std::uint8_t id) const;
  // Report length on the wire, report ID byte included (0: no such report).
  std::size_t reportBytes(HidReportType type, std::uint8_t id) const;
  // Usages of the top-level (application) collections, in order.
  std::vector<std::uint32_t> applicationUsages() const;
  // The usage of the application collection a field belongs to (0: none).
  std::uint32_t applicationUsageOf(const HidField& field) const;
  // The first non-constant Input field that has this usage (null: none).
  const HidField* findInput(std::uint32_t usage) const;

 private:
  std::vector<std::uint8_t> bytes_;
  std::vector<HidReport> reports_;
  std::vector<HidCollection> collections_;
  bool uses_report_ids_ = false;
  friend class HidDescriptorParser;
};

// The value of one control in a decoded report. Constant (padding) fields give none.
struct HidControlValue {
  std::size_t field_index = 0;  // into HidReport::fields
  std::uint32_t control_index = 0;
  std::uint32_t usage = 0;  // variable: the control's usage; array: the usage selected (0: none)
  std::int64_t value = 0;   // as read, sign-extended for signed fields
  bool in_range = true;     // within logical min..max (outside: a null state, "no data")
  bool array = false;       // an array control: `value` is an index, `usage` what it selects
};

enum class HidDecodeStatus { Ok, ShortReport, OversizedReport, UnknownReportId };
const char* toString(HidDecodeStatus status);

// What the bytes do when they do not fill the report exactly. The kernel pads short
// reports with zeros and ignores extra bytes; carmd refuses both by default, since a
// misread report would move the mirror wrongly.
enum class HidLengthPolicy { Exact, IgnoreTrailingBytes };

struct HidDecodedReport {
  HidDecodeStatus status = HidDecodeStatus::Ok;
  std::string error;                  // empty when ok
  const HidReport* report = nullptr;  // the layout used (null when the ID is unknown)
  std::uint8_t report_id = 0;
  std::vector<HidControlValue> values;

  bool ok() const { return status == HidDecodeStatus::Ok; }
  // The first in-range value of a variable control with this usage.
  const HidControlValue* find(std::uint32_t usage) const;
  // Whether an array control selects `usage` or a variable control with it is non-zero.
  bool active(std::uint32_t usage) const;
};

// Decodes one input report as hidraw delivers it: a report ID first where the descriptor
// uses report IDs. Never throws: bad lengths and IDs come back as a status.
HidDecodedReport decodeInputReport(const HidReportDescriptor& descriptor, std::span<const std::uint8_t> bytes,
                                   HidLengthPolicy policy = HidLengthPolicy::Exact);

// Reads `bit_size` (1..32) bits little-endian from `bit_offset`; sign-extends when asked.
std::int64_t hidExtractBits(std::span<const std::uint8_t> data, std::uint32_t bit_offset, std::uint32_t bit_size,
                            bool is_signed);

// Human names of usage pages and usages (HID Usage Tables 1.3) for the common pages:
// Generic Desktop, Button, Consumer, some others by page only; "Vendor 0xFF00", "0x0001:0x00A0".
std::string hidUsagePageName(std::uint16_t page);
std::string hidUsageName(std::uint32_t usage);

}  // namespace carmd::drivers
