#include "drivers/hid_describe.hpp"

#include <sys/stat.h>

#include <cstdio>
#include <fstream>
#include <iterator>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "drivers/hid_mapping.hpp"
#include "drivers/hid_recording.hpp"
#include "drivers/hid_source.hpp"

namespace carmd::drivers {
namespace {

using nlohmann::json;

std::string hex(std::uint64_t v, int digits) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "0x%0*llX", digits, static_cast<unsigned long long>(v));
  return buf;
}

json usagesJson(const HidField& f) {
  json out = json::array();
  for (const auto& r : f.usages) {
    if (r.first == r.last) {
      out.push_back({{"usage", hex(r.first, 8)}, {"name", hidUsageName(r.first)}});
    } else {
      out.push_back({{"usage_min", hex(r.first, 8)},
                     {"usage_max", hex(r.last, 8)},
                     {"name", hidUsageName(r.first) + " .. " + hidUsageName(r.last)}});
    }
  }
  return out;
}

json mappingJson(const HidMirrorMapping& m) {
  return {{"device_class", toString(m.device_class)},
          {"orbit_button", m.orbit_button},
          {"adjust_button", m.adjust_button},
          {"size_button", m.size_button},
          {"snap_align_button", m.snap_align_button},
          {"next_encoding_button", m.next_encoding_button},
          {"toggle_roi_button", m.toggle_roi_button},
          {"orbit_deg_per_count", m.orbit_deg_per_count},
          {"tilt_deg_per_count", m.tilt_deg_per_count},
          {"distance_mm_per_step", m.distance_mm_per_step},
          {"resize_mm_per_step", m.resize_mm_per_step},
          {"wheel_counts_per_detent", m.wheel_counts_per_detent},
          {"invert_y", m.invert_y},
          {"shuttle_deg_per_step", m.shuttle_deg_per_step},
          {"six_dof_deadzone", m.six_dof_deadzone},
          {"six_dof_orbit_deg", m.six_dof_orbit_deg},
          {"six_dof_tilt_deg", m.six_dof_tilt_deg},
          {"six_dof_distance_mm", m.six_dof_distance_mm},
          {"six_dof_resize_mm", m.six_dof_resize_mm}};
}

std::vector<std::uint8_t> readFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw HidDeviceError(path + ": cannot open the file");
  return std::vector<std::uint8_t>((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

// hid-recorder files are text (comments may hold UTF-8) with an R: line; a binary
// descriptor has control bytes (0x01, 0x02, ... are in nearly every item's data).
bool looksLikeRecording(const std::vector<std::uint8_t>& bytes) {
  for (std::uint8_t b : bytes)
    if (b != '\n' && b != '\r' && b != '\t' && (b < 0x20 || b == 0x7F)) return false;
  const std::string text(bytes.begin(), bytes.end());
  return text.rfind("R:", 0) == 0 || text.find("\nR:") != std::string::npos;
}

json recordingJson(const HidRecordedDevice& device, const HidReportDescriptor& descriptor,
                   const std::vector<std::string>& warnings) {
  std::map<std::string, int> statuses;
  for (auto s : {HidDecodeStatus::Ok, HidDecodeStatus::ShortReport, HidDecodeStatus::OversizedReport,
                 HidDecodeStatus::UnknownReportId})
    statuses[toString(s)] = 0;
  std::map<std::string, int> actions;
  HidMirrorMapper mapper(defaultHidMirrorMapping(classifyHidDevice(descriptor, device.name).device_class, &descriptor));
  for (const auto& e : device.events) {
    const auto report = decodeInputReport(descriptor, e.bytes);
    ++statuses[toString(report.status)];
    for (const auto& in : mapper.map(report, static_cast<TimeNs>(e.t_s * 1e9))) ++actions[toString(in.action)];
  }
  return {{"name", device.name},
          {"bus", device.bus},
          {"vendor_id", hex(device.vendor_id, 4)},
          {"product_id", hex(device.product_id, 4)},
          {"events", device.events.size()},
          {"decode", statuses},
          {"mirror_inputs", actions},
          {"warnings", warnings}};
}

}  // namespace

json describeHidDescriptor(const HidReportDescriptor& d, const std::string& product_name) {
  const HidClassification cls = classifyHidDevice(d, product_name);
  json collections = json::array();
  for (std::size_t i = 0; i < d.collections().size(); ++i) {
    const auto& c = d.collections()[i];
    collections.push_back({{"index", i},
                           {"type", toString(c.type)},
                           {"usage", hex(c.usage, 8)},
                           {"usage_name", c.usage ? hidUsageName(c.usage) : ""},
                           {"parent", c.parent},
                           {"offset", c.offset}});
  }
  json reports = json::array();
  for (const auto& r : d.reports()) {
    json fields = json::array();
    for (const auto& f : r.fields) {
      const std::uint32_t app = d.applicationUsageOf(f);
      fields.push_back({{"bit_offset", f.bit_offset},
                        {"bit_size", f.bit_size},
                        {"count", f.count},
                        {"logical_min", f.logical_min},
                        {"logical_max", f.logical_max},
                        {"physical_min", f.physical_min},
                        {"physical_max", f.physical_max},
                        {"unit", f.unit},
                        {"unit_exponent", f.unit_exponent},
                        {"signed", f.isSigned()},
                        {"constant", f.isConstant()},
                        {"variable", f.isVariable()},
                        {"relative", f.isRelative()},
                        {"flags", hex(f.flags, 3)},
                        {"usage_page", f.usages.empty() ? "" : hidUsagePageName(hidUsagePage(f.usages.front().first))},
                        {"usages", usagesJson(f)},
                        {"collection_path", f.collection_path},
                        {"application", app ? hidUsageName(app) : ""},
                        {"offset", f.offset}});
    }
    reports.push_back({{"type", toString(r.type)},
                       {"id", r.id},
                       {"bits", r.bit_length},
                       {"bytes", r.byteLength(d.usesReportIds())},
                       {"fields", fields}});
  }
  return {{"descriptor_bytes", d.bytes().size()},
          {"uses_report_ids", d.usesReportIds()},
          {"class", toString(cls.device_class)},
          {"class_reason", cls.reason},
          {"collections", collections},
          {"reports", reports},
          {"mapping", mappingJson(defaultHidMirrorMapping(cls.device_class, &d))}};
}

json describeHid(const std::string& path) {
  struct stat st {};
  const bool is_device = ::stat(path.c_str(), &st) == 0 && S_ISCHR(st.st_mode);
  if (is_device || path.rfind("/dev/", 0) == 0) {
    const std::string name = readHidrawName(path);
    const auto bytes = readHidrawReportDescriptor(path);
    HidReportDescriptor descriptor;
    try {
      descriptor = HidReportDescriptor::parse(bytes);
    } catch (const HidDescriptorError& e) {
      throw HidDescriptorError(e.offset(), e.problem(), path);
    }
    json out = describeHidDescriptor(descriptor, name);
    out["source"] = path;
    out["kind"] = "hidraw";
    out["name"] = name;
    return out;
  }
  const auto bytes = readFile(path);
  if (looksLikeRecording(bytes)) {
    const HidRecording rec = parseHidRecording(std::string(bytes.begin(), bytes.end()), path);
    const HidRecordedDevice* device = nullptr;
    for (const auto& d : rec.devices)
      if (!d.descriptor.empty() && !device) device = &d;
    HidReportDescriptor descriptor;
    try {
      descriptor = HidReportDescriptor::parse(device->descriptor);
    } catch (const HidDescriptorError& e) {
      throw HidDescriptorError(e.offset(), e.problem(), path + " (R:)");
    }
    json out = describeHidDescriptor(descriptor, device->name);
    out["source"] = path;
    out["kind"] = "hid-recorder";
    out["name"] = device->name;
    out["recording"] = recordingJson(*device, descriptor, rec.warnings);
    return out;
  }
  HidReportDescriptor descriptor;
  try {
    descriptor = HidReportDescriptor::parse(bytes);
  } catch (const HidDescriptorError& e) {
    throw HidDescriptorError(e.offset(), e.problem(), path);
  }
  json out = describeHidDescriptor(descriptor);
  out["source"] = path;
  out["kind"] = "descriptor";
  out["name"] = "";
  return out;
}

std::string renderHidDescription(const json& d) {
  std::ostringstream o;
  o << d.value("source", std::string("?")) << ": " << d.value("class", std::string("?")) << " ("
    << d.value("class_reason", std::string()) << ")\n";
  if (!d.value("name", std::string()).empty()) o << "name: " << d["name"].get<std::string>() << "\n";
  o << "descriptor: " << d.value("descriptor_bytes", 0) << " bytes, "
    << (d.value("uses_report_ids", false) ? "report IDs" : "no report IDs") << "\n";
  o << "collections:\n";
  for (const auto& c : d["collections"]) {
    int depth = 0;
    for (int p = c["parent"].get<int>(); p >= 0; p = d["collections"][static_cast<std::size_t>(p)]["parent"].get<int>())
      ++depth;
    o << "  " << std::string(static_cast<std::size_t>(depth) * 2, ' ') << "[" << c["index"].get<std::size_t>() << "] "
      << c["type"].get<std::string>() << " " << c["usage_name"].get<std::string>() << "\n";
  }
  for (const auto& r : d["reports"]) {
    char id[16];
    std::snprintf(id, sizeof id, "0x%02X", r["id"].get<unsigned>());
    const auto n = r["bytes"].get<std::size_t>();
    o << r["type"].get<std::string>() << " report " << id << ": " << n << (n == 1 ? " byte\n" : " bytes\n");
    for (const auto& f : r["fields"]) {
      const auto off = f["bit_offset"].get<std::uint32_t>();
      const auto bits = f["bit_size"].get<std::uint32_t>() * f["count"].get<std::uint32_t>();
      char head[96];
      std::snprintf(head, sizeof head, "  bits %4u..%-4u %3u x %2u bit  ", off, off + bits - 1,
                    f["count"].get<unsigned>(), f["bit_size"].get<unsigned>());
      o << head;
      if (f["constant"].get<bool>() && f["usages"].empty()) {
        o << "padding\n";
        continue;
      }
      o << (f["constant"].get<bool>() ? "const " : "") << (f["variable"].get<bool>() ? "var" : "array") << " "
        << (f["relative"].get<bool>() ? "rel" : "abs") << "  " << f["logical_min"].get<std::int64_t>() << ".."
        << f["logical_max"].get<std::int64_t>() << "  ";
      bool first = true;
      for (const auto& u : f["usages"]) {
        o << (first ? "" : ", ") << u["name"].get<std::string>();
        first = false;
      }
      if (!f["application"].get<std::string>().empty()) o << "  (" << f["application"].get<std::string>() << ")";
      o << "\n";
    }
  }
  if (d.contains("recording")) {
    const auto& rec = d["recording"];
    o << "recording: " << rec["events"].get<std::size_t>() << " events";
    for (const auto& [status, n] : rec["decode"].items())
      if (n.get<int>() > 0) o << ", " << n.get<int>() << " " << status;
    o << "\n";
    for (const auto& [action, n] : rec["mirror_inputs"].items())
      o << "  mirror input " << action << ": " << n.get<int>() << "\n";
    for (const auto& w : rec["warnings"]) o << "  warning: " << w.get<std::string>() << "\n";
  }
  const auto& m = d["mapping"];
  o << "default mapping (" << m["device_class"].get<std::string>() << "): orbit button " << m["orbit_button"].get<int>()
    << ", adjust button " << m["adjust_button"].get<int>() << ", snap " << m["snap_align_button"].get<int>()
    << ", next encoding " << m["next_encoding_button"].get<int>() << ", ROI " << m["toggle_roi_button"].get<int>()
    << ", " << m["orbit_deg_per_count"].get<double>() << " deg/count, wheel "
    << m["wheel_counts_per_detent"].get<double>() << " counts/detent\n";
  return o.str();
}

}  // namespace carmd::drivers
