#include "drivers/hid_descriptor.hpp"

#include <algorithm>
#include <cstdio>
#include <map>
#include <optional>

namespace carmd::drivers {
namespace {

std::string hex(std::uint64_t v, int digits) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "0x%0*llX", digits, static_cast<unsigned long long>(v));
  return buf;
}

// Nesting limits: far beyond any real device, low enough that hostile bytes cannot make
// the parser allocate without bound.
constexpr std::size_t kMaxGlobalStack = 32;
constexpr std::size_t kMaxCollectionDepth = 64;
constexpr std::uint32_t kMaxFieldBits = 32;

struct GlobalState {
  std::uint16_t usage_page = 0;
  std::int64_t logical_min = 0;
  std::int64_t logical_max = 0;
  std::int64_t physical_min = 0;
  std::int64_t physical_max = 0;
  std::int32_t unit_exponent = 0;
  std::uint32_t unit = 0;
  std::uint32_t report_size = 0;
  std::uint32_t report_count = 0;
  std::uint8_t report_id = 0;
};

// A usage as written: 1-2 byte data is an ID on the page in effect at the next main item
// (§6.2.2.8, and what Windows and Linux do), 4-byte data carries its own page.
struct WrittenUsage {
  std::uint32_t value = 0;
  bool extended = false;
  std::size_t offset = 0;
};

struct WrittenRange {
  WrittenUsage first;
  WrittenUsage last;
};

struct LocalState {
  std::vector<WrittenRange> usages;
  std::optional<WrittenUsage> usage_min;
  std::optional<WrittenUsage> usage_max;
  bool delimiter_open = false;
  bool delimiter_took_usage = false;  // within a delimited set only the first usage counts
};

}  // namespace

HidDescriptorError::HidDescriptorError(std::size_t offset, const std::string& problem, const std::string& source)
    : InputError((source.empty() ? "" : source + ": ") + "HID report descriptor, byte " + std::to_string(offset) +
                     ": " + problem,
                 "hid"),
      offset_(offset),
      problem_(problem) {}

const char* toString(HidReportType type) {
  switch (type) {
    case HidReportType::Input:
      return "input";
    case HidReportType::Output:
      return "output";
    case HidReportType::Feature:
      return "feature";
  }
  return "?";
}

std::string toString(HidCollectionType type) {
  switch (type) {
    case HidCollectionType::Physical:
      return "physical";
    case HidCollectionType::Application:
      return "application";
    case HidCollectionType::Logical:
      return "logical";
    case HidCollectionType::Report:
      return "report";
    case HidCollectionType::NamedArray:
      return "named array";
    case HidCollectionType::UsageSwitch:
      return "usage switch";
    case HidCollectionType::UsageModifier:
      return "usage modifier";
  }
  const auto raw = static_cast<unsigned>(type);
  return (raw >= 0x80 ? "vendor " : "reserved ") + hex(raw, 2);
}

const char* toString(HidDecodeStatus status) {
  switch (status) {
    case HidDecodeStatus::Ok:
      return "ok";
    case HidDecodeStatus::ShortReport:
      return "short report";
    case HidDecodeStatus::OversizedReport:
      return "oversized report";
    case HidDecodeStatus::UnknownReportId:
      return "unknown report id";
  }
  return "?";
}

std::uint32_t HidField::usageCount() const {
  std::uint64_t n = 0;
  for (const auto& r : usages) n += r.size();
  return static_cast<std::uint32_t>(std::min<std::uint64_t>(n, 0xFFFFFFFFu));
}

std::uint32_t HidField::usageAt(std::uint32_t index) const {
  for (const auto& r : usages) {
    if (index < r.size()) return r.first + index;
    index -= r.size();
  }
  return 0;
}

std::uint32_t HidField::controlUsage(std::uint32_t control) const {
  const std::uint32_t n = usageCount();
  if (n == 0) return 0;
  return usageAt(std::min(control, n - 1));
}

bool HidField::hasUsage(std::uint32_t usage) const {
  return std::any_of(usages.begin(), usages.end(),
                     [&](const HidUsageRange& r) { return usage >= r.first && usage <= r.last; });
}

// Builds a HidReportDescriptor item by item.
class HidDescriptorParser {
 public:
  explicit HidDescriptorParser(std::span<const std::uint8_t> bytes) : bytes_(bytes) {}

  HidReportDescriptor run() {
    if (bytes_.empty()) throw HidDescriptorError(0, "empty report descriptor");
    out_.bytes_.assign(bytes_.begin(), bytes_.end());
    std::size_t at = 0;
    while (at < bytes_.size()) at = item(at);
    if (!collection_stack_.empty())
      throw HidDescriptorError(bytes_.size(), std::to_string(collection_stack_.size()) +
                                                  " collection(s) still open at the end of the descriptor");
    if (local_.delimiter_open) throw HidDescriptorError(bytes_.size(), "delimiter set still open at the end");
    return std::move(out_);
  }

 private:
  std::size_t item(std::size_t at) {
    const std::uint8_t prefix = bytes_[at];
    if (prefix == 0xFE) {  // long item: bDataSize, bLongItemTag, data; no long items are defined, skip
      if (at + 3 > bytes_.size()) throw HidDescriptorError(at, "truncated long item header");
      const std::size_t size = bytes_[at + 1];
      if (at + 3 + size > bytes_.size())
        throw HidDescriptorError(at, "truncated long item: " + std::to_string(size) + " data bytes declared, " +
                                         std::to_string(bytes_.size() - at - 3) + " left");
      return at + 3 + size;
    }
    static constexpr std::size_t kSizes[4] = {0, 1, 2, 4};
    const std::size_t size = kSizes[prefix & 0x3];
    const unsigned type = (prefix >> 2) & 0x3;
    const unsigned tag = prefix >> 4;
    if (at + 1 + size > bytes_.size())
      throw HidDescriptorError(at, "truncated item " + hex(prefix, 2) + ": needs " + std::to_string(size) +
                                       " data bytes, " + std::to_string(bytes_.size() - at - 1) + " left");
    std::uint32_t udata = 0;
    for (std::size_t k = 0; k < size; ++k) udata |= static_cast<std::uint32_t>(bytes_[at + 1 + k]) << (8 * k);
    std::int64_t sdata = udata;
    if (size == 1) sdata = static_cast<std::int8_t>(udata);
    if (size == 2) sdata = static_cast<std::int16_t>(udata);
    if (size == 4) sdata = static_cast<std::int32_t>(udata);
    const Item it{at, prefix, tag, size, udata, sdata};
    switch (type) {
      case 0:
        mainItem(it);
        break;
      case 1:
        globalItem(it);
        break;
      case 2:
        localItem(it);
        break;
      default:
        throw HidDescriptorError(at, "reserved item type in prefix " + hex(prefix, 2));
    }
    return at + 1 + size;
  }

  struct Item {
    std::size_t offset;
    std::uint8_t prefix;
    unsigned tag;
    std::size_t size;
    std::uint32_t udata;
    std::int64_t sdata;
  };

  void globalItem(const Item& it) {
    switch (it.tag) {
      case 0x0:
        global_.usage_page = static_cast<std::uint16_t>(it.udata);
        break;
      case 0x1:
        global_.logical_min = it.sdata;
        break;
      // Many devices write an unsigned maximum in too few bytes (25 ff for 255): like the
      // kernel, read the maximum unsigned unless the minimum is negative.
      case 0x2:
        global_.logical_max = global_.logical_min < 0 ? it.sdata : it.udata;
        break;
      case 0x3:
        global_.physical_min = it.sdata;
        break;
      case 0x4:
        global_.physical_max = global_.physical_min < 0 ? it.sdata : it.udata;
        break;
      case 0x5:  // a 4-bit two's complement nibble (§6.2.2.7), some devices write a plain int
        global_.unit_exponent = (it.udata & ~0xFu) == 0 ? static_cast<std::int32_t>((it.udata ^ 0x8u) - 0x8u)
                                                        : static_cast<std::int32_t>(it.sdata);
        break;
      case 0x6:
        global_.unit = it.udata;
        break;
      case 0x7:
        if (it.udata > kMaxFieldBits)
          throw HidDescriptorError(it.offset, "Report Size " + std::to_string(it.udata) + " bits: more than " +
                                                  std::to_string(kMaxFieldBits) + " is not supported");
        global_.report_size = it.udata;
        break;
      case 0x8:
        if (it.udata == 0) throw HidDescriptorError(it.offset, "Report ID 0 is reserved");
        if (it.udata > 0xFF)
          throw HidDescriptorError(it.offset, "Report ID " + std::to_string(it.udata) + " exceeds 255");
        if (!out_.uses_report_ids_ && !out_.reports_.empty())
          throw HidDescriptorError(it.offset, "Report ID after fields were already declared without one");
        out_.uses_report_ids_ = true;
        global_.report_id = static_cast<std::uint8_t>(it.udata);
        break;
      case 0x9:
        global_.report_count = it.udata;
        break;
      case 0xA:
        if (global_stack_.size() >= kMaxGlobalStack)
          throw HidDescriptorError(it.offset, "Push nested deeper than " + std::to_string(kMaxGlobalStack));
        global_stack_.push_back(global_);
        break;
      case 0xB:
        if (global_stack_.empty()) throw HidDescriptorError(it.offset, "Pop without Push");
        global_ = global_stack_.back();
        global_stack_.pop_back();
        break;
      default:
        throw HidDescriptorError(it.offset, "reserved global item tag " + hex(it.tag, 1));
    }
  }

  void localItem(const Item& it) {
    const WrittenUsage usage{it.udata, it.size == 4, it.offset};
    // Inside a delimited set (alternative usages for one control), keep the first only.
    const bool ignored = local_.delimiter_open && local_.delimiter_took_usage;
    switch (it.tag) {
      case 0x0:
        if (!ignored) local_.usages.push_back({usage, usage});
        local_.delimiter_took_usage = local_.delimiter_open;
        break;
      case 0x1:
        if (!ignored) local_.usage_min = usage;
        takeRangeIfComplete();
        break;
      case 0x2:
        if (!ignored) local_.usage_max = usage;
        takeRangeIfComplete();
        break;
      case 0xA:
        if (it.udata == 1) {
          if (local_.delimiter_open) throw HidDescriptorError(it.offset, "nested Delimiter open");
          local_.delimiter_open = true;
          local_.delimiter_took_usage = false;
        } else if (it.udata == 0) {
          if (!local_.delimiter_open) throw HidDescriptorError(it.offset, "Delimiter close without open");
          local_.delimiter_open = false;
        } else {
          throw HidDescriptorError(it.offset, "Delimiter data " + std::to_string(it.udata) + " (0 or 1 expected)");
        }
        break;
      default:
        break;  // designators and strings do not change the layout
    }
  }

  void takeRangeIfComplete() {
    if (local_.usage_min && local_.usage_max) {
      local_.usages.push_back({*local_.usage_min, *local_.usage_max});
      local_.usage_min.reset();
      local_.usage_max.reset();
      local_.delimiter_took_usage = local_.delimiter_open;
    }
  }

  std::uint32_t resolve(const WrittenUsage& u) const {
    return u.extended ? u.value : hidUsage(global_.usage_page, static_cast<std::uint16_t>(u.value));
  }

  std::vector<HidUsageRange> resolvedUsages() {
    // A lone Usage Minimum or Maximum counts as a single usage.
    if (local_.usage_min) local_.usages.push_back({*local_.usage_min, *local_.usage_min});
    if (local_.usage_max) local_.usages.push_back({*local_.usage_max, *local_.usage_max});
    std::vector<HidUsageRange> out;
    for (const auto& w : local_.usages) {
      const HidUsageRange r{resolve(w.first), resolve(w.last)};
      if (hidUsagePage(r.first) != hidUsagePage(r.last))
        throw HidDescriptorError(w.last.offset, "Usage Minimum " + hex(r.first, 8) + " and Maximum " + hex(r.last, 8) +
                                                    " on different usage pages");
      if (r.last < r.first)
        throw HidDescriptorError(w.last.offset,
                                 "Usage Maximum " + hex(r.last, 8) + " below Usage Minimum " + hex(r.first, 8));
      out.push_back(r);
    }
    return out;
  }

  void mainItem(const Item& it) {
    switch (it.tag) {
      case 0x8:
        field(it, HidReportType::Input);
        break;
      case 0x9:
        field(it, HidReportType::Output);
        break;
      case 0xB:
        field(it, HidReportType::Feature);
        break;
      case 0xA: {
        if (collection_stack_.size() >= kMaxCollectionDepth)
          throw HidDescriptorError(it.offset, "collections nested deeper than " + std::to_string(kMaxCollectionDepth));
        if (it.udata > 0xFF)
          throw HidDescriptorError(it.offset, "Collection type " + hex(it.udata, 2) + " exceeds 0xFF");
        const auto usages = resolvedUsages();
        HidCollection c;
        c.type = static_cast<HidCollectionType>(it.udata);
        c.usage = usages.empty() ? 0 : usages.front().first;
        c.parent = collection_stack_.empty() ? -1 : collection_stack_.back();
        c.offset = it.offset;
        out_.collections_.push_back(c);
        collection_stack_.push_back(static_cast<int>(out_.collections_.size() - 1));
        break;
      }
      case 0xC:
        if (collection_stack_.empty()) throw HidDescriptorError(it.offset, "End Collection without Collection");
        collection_stack_.pop_back();
        break;
      default:
        throw HidDescriptorError(it.offset, "reserved main item tag " + hex(it.tag, 1));
    }
    local_ = LocalState{};  // local items apply to the next main item only
  }

  void field(const Item& it, HidReportType type) {
    if (local_.delimiter_open) throw HidDescriptorError(it.offset, "main item inside an open Delimiter set");
    auto usages = resolvedUsages();
    if (global_.report_count == 0) return;  // declares nothing
    if (global_.report_size == 0)
      throw HidDescriptorError(it.offset, std::string(toString(type)) + " item with Report Size 0");
    HidReport& report = reportFor(type, global_.report_id);
    const std::uint64_t bits = static_cast<std::uint64_t>(global_.report_size) * global_.report_count;
    const std::uint64_t total_bits = report.bit_length + bits;
    const std::uint64_t wire_bytes = (out_.uses_report_ids_ ? 1 : 0) + (total_bits + 7) / 8;
    if (wire_bytes > kHidMaxReportBytes)
      throw HidDescriptorError(it.offset, std::string(toString(type)) + " report " + std::to_string(global_.report_id) +
                                              " too long: " + std::to_string(wire_bytes) + " bytes, at most " +
                                              std::to_string(kHidMaxReportBytes));
    HidField f;
    f.report_type = type;
    f.report_id = global_.report_id;
    f.bit_offset = report.bit_length;
    f.bit_size = global_.report_size;
    f.count = global_.report_count;
    f.logical_min = global_.logical_min;
    f.logical_max = global_.logical_max;
    f.physical_min = global_.physical_min;
    f.physical_max = global_.physical_max;
    f.unit_exponent = global_.unit_exponent;
    f.unit = global_.unit;
    f.flags = it.udata;
    f.usages = std::move(usages);
    f.collection_path = collection_stack_;
    f.offset = it.offset;
    report.fields.push_back(std::move(f));
    report.bit_length = static_cast<std::uint32_t>(total_bits);
  }

  HidReport& reportFor(HidReportType type, std::uint8_t id) {
    for (auto& r : out_.reports_)
      if (r.type == type && r.id == id) return r;
    HidReport r;
    r.type = type;
    r.id = id;
    out_.reports_.push_back(std::move(r));
    return out_.reports_.back();
  }

  std::span<const std::uint8_t> bytes_;
  HidReportDescriptor out_;
  GlobalState global_;
  std::vector<GlobalState> global_stack_;
  LocalState local_;
  std::vector<int> collection_stack_;
};

HidReportDescriptor HidReportDescriptor::parse(std::span<const std::uint8_t> bytes) {
  return HidDescriptorParser(bytes).run();
}

const HidReport* HidReportDescriptor::find(HidReportType type, std::uint8_t id) const {
  for (const auto& r : reports_)
    if (r.type == type && r.id == id) return &r;
  return nullptr;
}

std::size_t HidReportDescriptor::reportBytes(HidReportType type, std::uint8_t id) const {
  const HidReport* r = find(type, id);
  return r ? r->byteLength(uses_report_ids_) : 0;
}

std::vector<std::uint32_t> HidReportDescriptor::applicationUsages() const {
  std::vector<std::uint32_t> out;
  for (const auto& c : collections_)
    if (c.parent < 0) out.push_back(c.usage);
  return out;
}

std::uint32_t HidReportDescriptor::applicationUsageOf(const HidField& field) const {
  for (int index : field.collection_path)
    if (collections_[static_cast<std::size_t>(index)].type == HidCollectionType::Application)
      return collections_[static_cast<std::size_t>(index)].usage;
  return 0;
}

const HidField* HidReportDescriptor::findInput(std::uint32_t usage) const {
  for (const auto& r : reports_) {
    if (r.type != HidReportType::Input) continue;
    for (const auto& f : r.fields)
      if (!f.isConstant() && f.hasUsage(usage)) return &f;
  }
  return nullptr;
}

std::int64_t hidExtractBits(std::span<const std::uint8_t> data, std::uint32_t bit_offset, std::uint32_t bit_size,
                            bool is_signed) {
  if (bit_size == 0 || bit_size > 32) return 0;
  std::uint64_t raw = 0;
  for (std::uint32_t k = 0; k < bit_size; ++k) {
    const std::uint32_t bit = bit_offset + k;
    const std::size_t byte = bit / 8;
    if (byte >= data.size()) break;  // callers check lengths; stay in bounds regardless
    raw |= static_cast<std::uint64_t>((data[byte] >> (bit % 8)) & 1u) << k;
  }
  if (is_signed && (raw & (1ull << (bit_size - 1)))) return static_cast<std::int64_t>(raw) - (1ll << bit_size);
  return static_cast<std::int64_t>(raw);
}

const HidControlValue* HidDecodedReport::find(std::uint32_t usage) const {
  for (const auto& v : values)
    if (!v.array && v.usage == usage && v.in_range) return &v;
  return nullptr;
}

bool HidDecodedReport::active(std::uint32_t usage) const {
  for (const auto& v : values) {
    if (v.usage != usage || !v.in_range) continue;
    if (v.array || v.value != 0) return true;
  }
  return false;
}

HidDecodedReport decodeInputReport(const HidReportDescriptor& descriptor, std::span<const std::uint8_t> bytes,
                                   HidLengthPolicy policy) {
  HidDecodedReport out;
  if (bytes.empty()) {
    out.status = HidDecodeStatus::ShortReport;
    out.error = "empty report";
    return out;
  }
  std::span<const std::uint8_t> data = bytes;
  if (descriptor.usesReportIds()) {
    out.report_id = bytes[0];
    data = bytes.subspan(1);
  }
  out.report = descriptor.find(HidReportType::Input, out.report_id);
  if (!out.report) {
    out.status = HidDecodeStatus::UnknownReportId;
    out.error = descriptor.usesReportIds()
                    ? "report ID " + std::to_string(out.report_id) + " is not an input report of this device"
                    : "the descriptor declares no input report";
    return out;
  }
  const std::size_t expected = out.report->byteLength(descriptor.usesReportIds());
  const std::string name = "input report " + std::to_string(out.report_id);
  if (bytes.size() < expected) {
    out.status = HidDecodeStatus::ShortReport;
    out.error = name + ": " + std::to_string(bytes.size()) + " bytes, the descriptor needs " + std::to_string(expected);
    return out;
  }
  if (bytes.size() > expected && policy == HidLengthPolicy::Exact) {
    out.status = HidDecodeStatus::OversizedReport;
    out.error =
        name + ": " + std::to_string(bytes.size()) + " bytes, the descriptor declares " + std::to_string(expected);
    return out;
  }
  const auto& fields = out.report->fields;
  for (std::size_t fi = 0; fi < fields.size(); ++fi) {
    const HidField& f = fields[fi];
    if (f.isConstant()) continue;
    for (std::uint32_t c = 0; c < f.count; ++c) {
      HidControlValue v;
      v.field_index = fi;
      v.control_index = c;
      v.value = hidExtractBits(data, f.bit_offset + c * f.bit_size, f.bit_size, f.isSigned());
      v.in_range = v.value >= f.logical_min && v.value <= f.logical_max;
      v.array = f.isArray();
      if (v.array) {
        const std::int64_t index = v.value - f.logical_min;
        v.usage = v.in_range && index < static_cast<std::int64_t>(f.usageCount())
                      ? f.usageAt(static_cast<std::uint32_t>(index))
                      : 0;
      } else {
        v.usage = f.controlUsage(c);
      }
      out.values.push_back(v);
    }
  }
  return out;
}

// ---- names (HID Usage Tables 1.3) -----------------------------------------------------

std::string hidUsagePageName(std::uint16_t page) {
  static const std::map<std::uint16_t, const char*> kPages = {
      {0x01, "Generic Desktop"},
      {0x02, "Simulation Controls"},
      {0x03, "VR Controls"},
      {0x04, "Sport Controls"},
      {0x05, "Game Controls"},
      {0x06, "Generic Device Controls"},
      {0x07, "Keyboard/Keypad"},
      {0x08, "LED"},
      {0x09, "Button"},
      {0x0A, "Ordinal"},
      {0x0B, "Telephony Device"},
      {0x0C, "Consumer"},
      {0x0D, "Digitizers"},
      {0x0F, "Physical Input Device"},
      {0x14, "Auxiliary Display"},
      {0x20, "Sensors"},
      {0x40, "Medical Instrument"},
      {0x59, "Lighting And Illumination"},
      {0x84, "Power Device"},
      {0x85, "Battery System"},
  };
  if (const auto it = kPages.find(page); it != kPages.end()) return it->second;
  if (page >= 0xFF00) return "Vendor " + hex(page, 4);
  return "Page " + hex(page, 4);
}

std::string hidUsageName(std::uint32_t usage) {
  static const std::map<std::uint32_t, const char*> kNames = {
      // Generic Desktop
      {hidUsage(0x01, 0x01), "Pointer"},
      {hidUsage(0x01, 0x02), "Mouse"},
      {hidUsage(0x01, 0x04), "Joystick"},
      {hidUsage(0x01, 0x05), "Game Pad"},
      {hidUsage(0x01, 0x06), "Keyboard"},
      {hidUsage(0x01, 0x07), "Keypad"},
      {hidUsage(0x01, 0x08), "Multi-axis Controller"},
      {hidUsage(0x01, 0x30), "X"},
      {hidUsage(0x01, 0x31), "Y"},
      {hidUsage(0x01, 0x32), "Z"},
      {hidUsage(0x01, 0x33), "Rx"},
      {hidUsage(0x01, 0x34), "Ry"},
      {hidUsage(0x01, 0x35), "Rz"},
      {hidUsage(0x01, 0x36), "Slider"},
      {hidUsage(0x01, 0x37), "Dial"},
      {hidUsage(0x01, 0x38), "Wheel"},
      {hidUsage(0x01, 0x39), "Hat Switch"},
      {hidUsage(0x01, 0x3A), "Counted Buffer"},
      {hidUsage(0x01, 0x3B), "Byte Count"},
      {hidUsage(0x01, 0x3C), "Motion Wakeup"},
      {hidUsage(0x01, 0x3D), "Start"},
      {hidUsage(0x01, 0x3E), "Select"},
      {hidUsage(0x01, 0x40), "Vx"},
      {hidUsage(0x01, 0x41), "Vy"},
      {hidUsage(0x01, 0x42), "Vz"},
      {hidUsage(0x01, 0x43), "Vbrx"},
      {hidUsage(0x01, 0x44), "Vbry"},
      {hidUsage(0x01, 0x45), "Vbrz"},
      {hidUsage(0x01, 0x46), "Vno"},
      {hidUsage(0x01, 0x47), "Feature Notification"},
      {hidUsage(0x01, 0x48), "Resolution Multiplier"},
      {hidUsage(0x01, 0x80), "System Control"},
      {hidUsage(0x01, 0x81), "System Power Down"},
      {hidUsage(0x01, 0x82), "System Sleep"},
      {hidUsage(0x01, 0x83), "System Wake Up"},
      {hidUsage(0x01, 0x90), "D-pad Up"},
      {hidUsage(0x01, 0x91), "D-pad Down"},
      {hidUsage(0x01, 0x92), "D-pad Right"},
      {hidUsage(0x01, 0x93), "D-pad Left"},
      // Consumer
      {hidUsage(0x0C, 0x01), "Consumer Control"},
      {hidUsage(0x0C, 0x02), "Numeric Key Pad"},
      {hidUsage(0x0C, 0x03), "Programmable Buttons"},
      {hidUsage(0x0C, 0x30), "Power"},
      {hidUsage(0x0C, 0x40), "Menu"},
      {hidUsage(0x0C, 0x6F), "Display Brightness Increment"},
      {hidUsage(0x0C, 0x70), "Display Brightness Decrement"},
      {hidUsage(0x0C, 0xB0), "Play"},
      {hidUsage(0x0C, 0xB1), "Pause"},
      {hidUsage(0x0C, 0xB2), "Record"},
      {hidUsage(0x0C, 0xB3), "Fast Forward"},
      {hidUsage(0x0C, 0xB4), "Rewind"},
      {hidUsage(0x0C, 0xB5), "Scan Next Track"},
      {hidUsage(0x0C, 0xB6), "Scan Previous Track"},
      {hidUsage(0x0C, 0xB7), "Stop"},
      {hidUsage(0x0C, 0xB8), "Eject"},
      {hidUsage(0x0C, 0xCD), "Play/Pause"},
      {hidUsage(0x0C, 0xE0), "Volume"},
      {hidUsage(0x0C, 0xE2), "Mute"},
      {hidUsage(0x0C, 0xE9), "Volume Increment"},
      {hidUsage(0x0C, 0xEA), "Volume Decrement"},
      {hidUsage(0x0C, 0x183), "AL Consumer Control Configuration"},
      {hidUsage(0x0C, 0x18A), "AL Email Reader"},
      {hidUsage(0x0C, 0x192), "AL Calculator"},
      {hidUsage(0x0C, 0x194), "AL Local Machine Browser"},
      {hidUsage(0x0C, 0x221), "AC Search"},
      {hidUsage(0x0C, 0x223), "AC Home"},
      {hidUsage(0x0C, 0x224), "AC Back"},
      {hidUsage(0x0C, 0x225), "AC Forward"},
      {hidUsage(0x0C, 0x226), "AC Stop"},
      {hidUsage(0x0C, 0x227), "AC Refresh"},
      {hidUsage(0x0C, 0x22A), "AC Bookmarks"},
      {hidUsage(0x0C, 0x232), "AC Zoom In"},
      {hidUsage(0x0C, 0x233), "AC Zoom Out"},
      {hidUsage(0x0C, 0x238), "AC Pan"},
  };
  if (const auto it = kNames.find(usage); it != kNames.end()) return it->second;
  const std::uint16_t page = hidUsagePage(usage);
  const std::uint16_t id = hidUsageId(usage);
  if (page == hid_page::kButton) return id == 0 ? "No Button" : "Button " + std::to_string(id);
  if (page == hid_page::kKeyboard) return "Key " + hex(id, 2);
  if (page >= 0xFF00) return "Vendor " + hex(page, 4) + " usage " + hex(id, 2);
  return hidUsagePageName(page) + " " + hex(id, 2);
}

}  // namespace carmd::drivers
