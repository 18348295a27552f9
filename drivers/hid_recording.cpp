#include "drivers/hid_recording.hpp"

#include <cctype>
#include <cstdlib>
#include <fstream>
#include <sstream>

namespace carmd::drivers {
namespace {

std::vector<std::string> tokens(const std::string& s) {
  std::vector<std::string> out;
  std::istringstream in(s);
  for (std::string t; in >> t;) out.push_back(t);
  return out;
}

bool isHexByte(const std::string& t) {
  if (t.empty() || t.size() > 2) return false;
  for (char c : t)
    if (!std::isxdigit(static_cast<unsigned char>(c))) return false;
  return true;
}

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) return {};
  const auto e = s.find_last_not_of(" \t\r\n");
  return s.substr(b, e - b + 1);
}

class Reader {
 public:
  explicit Reader(const std::string& name) { out_.path = name; }

  HidRecording run(const std::string& text) {
    std::istringstream in(text);
    std::string raw;
    while (std::getline(in, raw)) {
      ++line_;
      const std::string line = trim(raw);
      if (line.empty() || line[0] == '#') continue;
      if (pendingDescriptor()) {
        if (continuesDescriptor(line)) continue;
        fail(descriptor_line_, "R: declares " + std::to_string(descriptor_declared_) + " bytes, lists " +
                                   std::to_string(current().descriptor.size()));
      }
      if (line.size() < 2 || line[1] != ':' || !std::isalpha(static_cast<unsigned char>(line[0]))) {
        fail(line_, "not a hid-recorder line (expected 'X: ...')");
      }
      const char kind = line[0];
      const std::string rest = trim(line.substr(2));
      switch (kind) {
        case 'D':
          device(rest);
          break;
        case 'R':
          descriptor(rest);
          break;
        case 'N':
          needDevice("N:").name = rest;
          break;
        case 'P':
          needDevice("P:").phys = rest;
          break;
        case 'I':
          identity(rest);
          break;
        case 'E':
          event(rest);
          break;
        default:
          warn(line_, std::string("unknown line type '") + kind + ":' skipped");
          break;
      }
    }
    if (pendingDescriptor())
      fail(descriptor_line_, "R: declares " + std::to_string(descriptor_declared_) + " bytes, lists " +
                                 std::to_string(current().descriptor.size()));
    bool any_descriptor = false;
    for (const auto& d : out_.devices) any_descriptor = any_descriptor || !d.descriptor.empty();
    if (!any_descriptor) fail(line_, "no R: report descriptor in the file");
    return std::move(out_);
  }

 private:
  [[noreturn]] void fail(std::size_t line, const std::string& what) const {
    throw HidRecordingError(out_.path + ":" + std::to_string(line) + ": " + what);
  }
  void warn(std::size_t line, const std::string& what) {
    out_.warnings.push_back(out_.path + ":" + std::to_string(line) + ": " + what);
  }

  HidRecordedDevice& current() { return out_.devices[current_]; }
  HidRecordedDevice& needDevice(const char* what) {
    if (out_.devices.empty()) fail(line_, std::string(what) + " before any R: descriptor or D: device");
    return current();
  }
  bool pendingDescriptor() const {
    return !out_.devices.empty() && out_.devices[current_].descriptor.size() < descriptor_declared_;
  }

  std::vector<std::uint8_t> hexBytes(const std::vector<std::string>& toks, std::size_t from) const {
    std::vector<std::uint8_t> out;
    for (std::size_t k = from; k < toks.size(); ++k) {
      if (!isHexByte(toks[k])) fail(line_, "'" + toks[k] + "' is not a hex byte");
      out.push_back(static_cast<std::uint8_t>(std::strtoul(toks[k].c_str(), nullptr, 16)));
    }
    return out;
  }

  unsigned long number(const std::string& t, int base, const char* what) const {
    char* end = nullptr;
    const unsigned long v = std::strtoul(t.c_str(), &end, base);
    if (t.empty() || *end != '\0' || t[0] == '-') fail(line_, std::string(what) + " '" + t + "' is not a number");
    return v;
  }

  // hid-recorder writes R: on one line; copies in documents are often wrapped, so lines of
  // bare hex bytes continue a descriptor that is shorter than its stated length.
  bool continuesDescriptor(const std::string& line) {
    const auto toks = tokens(line);
    for (const auto& t : toks)
      if (!isHexByte(t)) return false;
    const auto more = hexBytes(toks, 0);
    auto& d = current().descriptor;
    d.insert(d.end(), more.begin(), more.end());
    if (d.size() > descriptor_declared_)
      fail(descriptor_line_,
           "R: declares " + std::to_string(descriptor_declared_) + " bytes, lists " + std::to_string(d.size()));
    return true;
  }

  void device(const std::string& rest) {
    const auto toks = tokens(rest);
    if (toks.size() != 1) fail(line_, "D: expects one device index");
    const int index = static_cast<int>(number(toks[0], 10, "device index"));
    for (std::size_t k = 0; k < out_.devices.size(); ++k) {
      if (out_.devices[k].index == index) {
        current_ = k;
        descriptor_declared_ = out_.devices[k].descriptor.size();
        return;
      }
    }
    out_.devices.push_back({});
    out_.devices.back().index = index;
    current_ = out_.devices.size() - 1;
    descriptor_declared_ = 0;
    explicit_devices_ = true;
  }

  void descriptor(const std::string& rest) {
    const auto toks = tokens(rest);
    if (toks.empty()) fail(line_, "R: without a length");
    const std::size_t declared = number(toks[0], 10, "descriptor length");
    if (declared == 0) fail(line_, "R: declares an empty descriptor");
    // Without D: lines, each R: starts the next device.
    if (out_.devices.empty() || (!current().descriptor.empty() && !explicit_devices_)) {
      out_.devices.push_back({});
      out_.devices.back().index = static_cast<int>(out_.devices.size() - 1);
      current_ = out_.devices.size() - 1;
    } else if (!current().descriptor.empty()) {
      fail(line_, "second R: for device " + std::to_string(current().index));
    }
    current().descriptor = hexBytes(toks, 1);
    descriptor_declared_ = declared;
    descriptor_line_ = line_;
    if (current().descriptor.size() > declared)
      fail(line_,
           "R: declares " + std::to_string(declared) + " bytes, lists " + std::to_string(current().descriptor.size()));
  }

  void identity(const std::string& rest) {
    const auto toks = tokens(rest);
    if (toks.size() != 3) fail(line_, "I: expects 'bus vendor product' in hex");
    auto& d = needDevice("I:");
    d.bus = static_cast<std::uint32_t>(number(toks[0], 16, "bus"));
    const unsigned long vid = number(toks[1], 16, "vendor id");
    const unsigned long pid = number(toks[2], 16, "product id");
    if (vid > 0xFFFF || pid > 0xFFFF) fail(line_, "I: vendor/product id exceeds 16 bits");
    d.vendor_id = static_cast<std::uint16_t>(vid);
    d.product_id = static_cast<std::uint16_t>(pid);
  }

  void event(const std::string& rest) {
    const auto toks = tokens(rest);
    if (toks.size() < 2) fail(line_, "E: expects 'seconds.micros size bytes...'");
    auto& d = needDevice("E:");
    HidRecordedEvent e;
    e.line = line_;
    char* end = nullptr;
    e.t_s = std::strtod(toks[0].c_str(), &end);
    if (*end != '\0' || toks[0][0] == '-') fail(line_, "E: timestamp '" + toks[0] + "' is not seconds.micros");
    e.declared_size = number(toks[1], 10, "report size");
    e.bytes = hexBytes(toks, 2);
    if (e.bytes.empty()) fail(line_, "E: lists no report bytes");
    if (e.bytes.size() != e.declared_size)
      warn(line_,
           "E: states " + std::to_string(e.declared_size) + " bytes but lists " + std::to_string(e.bytes.size()));
    d.events.push_back(std::move(e));
  }

  HidRecording out_;
  std::size_t line_ = 0;
  std::size_t current_ = 0;
  std::size_t descriptor_declared_ = 0;
  std::size_t descriptor_line_ = 0;
  bool explicit_devices_ = false;
};

}  // namespace

HidRecording parseHidRecording(const std::string& text, const std::string& name) { return Reader(name).run(text); }

HidRecording readHidRecording(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw HidRecordingError(path + ":0: cannot open the file");
  std::ostringstream text;
  text << in.rdbuf();
  return parseHidRecording(text.str(), path);
}

}  // namespace carmd::drivers
