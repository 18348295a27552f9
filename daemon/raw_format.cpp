#include "daemon/raw_format.hpp"

#include <openssl/evp.h>

#include <cmath>
#include <fstream>

#include "daemon/json_eigen.hpp"

namespace carmd {
namespace {

template <class T>
T field(const nlohmann::json& j, const char* key, const std::string& where) {
  if (!j.is_object()) throw RawRecordingError(where + ": not a JSON object");
  const auto it = j.find(key);
  if (it == j.end()) throw RawRecordingError(where + ": no \"" + key + "\"");
  try {
    T value = it->get<T>();
    if constexpr (std::is_floating_point_v<T>)
      if (!std::isfinite(value)) throw RawRecordingError(where + ": \"" + key + "\" is not finite");
    return value;
  } catch (const nlohmann::json::exception&) {
    throw RawRecordingError(where + ": \"" + key + "\" has the wrong type");
  }
}

Eigen::Vector3d vector3(const nlohmann::json& j, const char* key, const std::string& where) {
  const auto v = field<std::vector<double>>(j, key, where);
  if (v.size() != 3 || !std::isfinite(v[0]) || !std::isfinite(v[1]) || !std::isfinite(v[2]))
    throw RawRecordingError(where + ": \"" + key + "\" is not three finite numbers");
  return {v[0], v[1], v[2]};
}

MirrorAction actionNamed(const std::string& name, const std::string& where) {
  for (auto a : {MirrorAction::Orbit, MirrorAction::Tilt, MirrorAction::Distance, MirrorAction::Resize,
                 MirrorAction::SnapAlign, MirrorAction::NextEncoding, MirrorAction::ToggleRoi})
    if (name == toString(a)) return a;
  throw RawRecordingError(where + ": \"action\" " + name + " is not a mirror action");
}

nlohmann::json inputJson(const MirrorInput& e) {
  return {{"t_ns", e.t_ns}, {"action", toString(e.action)}, {"a", e.a}, {"b", e.b}};
}

}  // namespace

nlohmann::json rawLine(const RawFrameLine& f) { return {{"seq", f.seq}, {"t_ns", f.t_ns}, {"corrupt", f.corrupt}}; }

nlohmann::json rawLine(const Timed<Angulation>& s) {
  const Angulation& a = s.value;
  return {{"t_ns", s.t_ns},         {"primary_deg", a.primary_deg}, {"secondary_deg", a.secondary_deg},
          {"sid_mm", a.sid_mm},     {"sod_mm", a.sod_mm},           {"table_mm", toJson(a.table_mm)},
          {"moving", a.moving}};
}

nlohmann::json rawLine(const MirrorInput& e) { return inputJson(e); }

nlohmann::json rawLine(const RecordedControl& c) {
  nlohmann::json j = {{"plane", c.plane}, {"seq", c.seq}};
  if (!c.settings.empty()) {
    nlohmann::json s = nlohmann::json::array();
    for (const auto& [key, value] : c.settings) s.push_back({key, value});
    j["settings"] = s;
  }
  if (!c.mirror.empty()) {
    nlohmann::json m = nlohmann::json::array();
    for (const MirrorInput& e : c.mirror) m.push_back(inputJson(e));
    j["mirror"] = m;
  }
  if (c.soi_mm) j["soi_mm"] = toJson(*c.soi_mm);
  return j;
}

nlohmann::json toJson(const Detector& d) {
  return {{"width", d.width}, {"height", d.height}, {"spacing_col_mm", d.spacing_col_mm},
          {"spacing_row_mm", d.spacing_row_mm}, {"cx", d.cx}, {"cy", d.cy}};
}

RawFrameLine rawFrameLine(const nlohmann::json& j, const std::string& where) {
  return {field<std::uint64_t>(j, "seq", where), field<TimeNs>(j, "t_ns", where), field<bool>(j, "corrupt", where)};
}

Timed<Angulation> rawAngulationLine(const nlohmann::json& j, const std::string& where) {
  Timed<Angulation> s;
  s.t_ns = field<TimeNs>(j, "t_ns", where);
  s.value.primary_deg = field<double>(j, "primary_deg", where);
  s.value.secondary_deg = field<double>(j, "secondary_deg", where);
  s.value.sid_mm = field<double>(j, "sid_mm", where);
  s.value.sod_mm = field<double>(j, "sod_mm", where);
  s.value.table_mm = vector3(j, "table_mm", where);
  s.value.moving = field<bool>(j, "moving", where);
  return s;
}

MirrorInput rawInputLine(const nlohmann::json& j, const std::string& where) {
  MirrorInput e;
  e.t_ns = field<TimeNs>(j, "t_ns", where);
  e.action = actionNamed(field<std::string>(j, "action", where), where);
  e.a = field<double>(j, "a", where);
  e.b = field<double>(j, "b", where);
  return e;
}

RecordedControl rawControlLine(const nlohmann::json& j, const std::string& where) {
  RecordedControl c;
  c.plane = field<std::string>(j, "plane", where);
  if (c.plane != "A" && c.plane != "B") throw RawRecordingError(where + ": \"plane\" is neither A nor B");
  c.seq = field<std::uint64_t>(j, "seq", where);
  if (j.contains("settings"))
    for (const auto& kv : field<std::vector<std::vector<std::string>>>(j, "settings", where)) {
      if (kv.size() != 2) throw RawRecordingError(where + ": \"settings\" holds a pair that is not [key, value]");
      c.settings.emplace_back(kv[0], kv[1]);
    }
  if (j.contains("mirror")) {
    if (!j["mirror"].is_array()) throw RawRecordingError(where + ": \"mirror\" is not a list");
    for (const auto& e : j["mirror"]) c.mirror.push_back(rawInputLine(e, where + " mirror"));
  }
  if (j.contains("soi_mm")) c.soi_mm = vector3(j, "soi_mm", where);
  return c;
}

Detector detectorFromJson(const nlohmann::json& j, const std::string& where) {
  Detector d;
  d.width = field<int>(j, "width", where);
  d.height = field<int>(j, "height", where);
  d.spacing_col_mm = field<double>(j, "spacing_col_mm", where);
  d.spacing_row_mm = field<double>(j, "spacing_row_mm", where);
  d.cx = field<double>(j, "cx", where);
  d.cy = field<double>(j, "cy", where);
  if (d.width < 1 || d.height < 1 || d.width > 16384 || d.height > 16384 || !(d.spacing_col_mm > 0) ||
      !(d.spacing_row_mm > 0))
    throw RawRecordingError(where + ": the detector's size or spacing is impossible");
  return d;
}

std::vector<nlohmann::json> readJsonLines(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw RawRecordingError(path + ": cannot be read");
  std::vector<nlohmann::json> lines;
  std::string line;
  std::size_t number = 0;
  while (std::getline(in, line)) {
    ++number;
    const bool whole = !in.eof();  // ended by a newline: written whole
    if (line.empty()) continue;
    try {
      lines.push_back(nlohmann::json::parse(line));
    } catch (const nlohmann::json::exception& e) {
      if (!whole) break;  // cut short by a crash: the recording ends before it
      throw RawRecordingError(path + ":" + std::to_string(number) + ": not JSON (" + e.what() + ")");
    }
    if (!whole) {
      lines.pop_back();  // no newline yet: its writer did not finish it
      break;
    }
  }
  return lines;
}

std::string sha256File(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw RawRecordingError(path + ": cannot be read for its checksum");
  EVP_MD_CTX* ctx = EVP_MD_CTX_new();
  EVP_DigestInit_ex(ctx, EVP_sha256(), nullptr);
  std::vector<char> buffer(1 << 20);
  while (in) {
    in.read(buffer.data(), static_cast<std::streamsize>(buffer.size()));
    if (in.gcount() > 0) EVP_DigestUpdate(ctx, buffer.data(), static_cast<std::size_t>(in.gcount()));
  }
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int length = 0;
  EVP_DigestFinal_ex(ctx, digest, &length);
  EVP_MD_CTX_free(ctx);
  static const char* hex = "0123456789abcdef";
  std::string out;
  for (unsigned i = 0; i < length; ++i) {
    out += hex[digest[i] >> 4];
    out += hex[digest[i] & 15];
  }
  return out;
}

}  // namespace carmd
