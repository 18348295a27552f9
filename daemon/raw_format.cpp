#include "daemon/raw_format.hpp"

#include <openssl/evp.h>

#include <cmath>
#include <limits>
#include <type_traits>
#include <fstream>

#include "daemon/json_eigen.hpp"

namespace carmd {
namespace {

// A value of the JSON type T asks for: integers only as JSON integers within T's range
// (nlohmann would convert 1e300 into an integer, undefined behaviour), numbers finite.
template <class T>
bool holds(const nlohmann::json& v) {
  if constexpr (std::is_same_v<T, bool>) {
    return v.is_boolean();
  } else if constexpr (std::is_integral_v<T> && std::is_unsigned_v<T>) {
    return v.is_number_unsigned() || (v.is_number_integer() && v.get<std::int64_t>() >= 0);
  } else if constexpr (std::is_integral_v<T>) {
    if (v.is_number_unsigned()) return v.get<std::uint64_t>() <= static_cast<std::uint64_t>(std::numeric_limits<T>::max());
    if (!v.is_number_integer()) return false;
    const auto i = v.get<std::int64_t>();
    return i >= std::numeric_limits<T>::min() && i <= std::numeric_limits<T>::max();
  } else if constexpr (std::is_floating_point_v<T>) {
    return v.is_number() && std::isfinite(v.get<double>());
  } else if constexpr (std::is_same_v<T, std::string>) {
    return v.is_string();
  } else {  // a list
    if (!v.is_array()) return false;
    for (const auto& e : v)
      if (!holds<typename T::value_type>(e)) return false;
    return true;
  }
}

template <class T>
T field(const nlohmann::json& j, const char* key, const std::string& where) {
  if (!j.is_object()) throw RawRecordingError(where + ": not a JSON object");
  const auto it = j.find(key);
  if (it == j.end()) throw RawRecordingError(where + ": no \"" + key + "\"");
  if (!holds<T>(*it)) throw RawRecordingError(where + ": \"" + key + "\" has the wrong type or is out of range");
  return it->get<T>();
}

// A time of the recording: within about a day and a half of its time zero, so that the
// replay's arithmetic (time zero + offset) cannot overflow.
TimeNs recordedTime(const nlohmann::json& j, const char* key, TimeNs origin, const std::string& where) {
  const auto t = field<TimeNs>(j, key, where);
  constexpr TimeNs kSpan = 100'000 * kNsPerS;
  TimeNs offset = 0;
  if (__builtin_sub_overflow(t, origin, &offset) || offset < -kSpan || offset > kSpan)
    throw RawRecordingError(where + ": \"" + key + "\" is more than 100000 s from the recording's time zero");
  return t;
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



std::string where(const std::filesystem::path& file, std::size_t line) {
  return file.string() + ":" + std::to_string(line);
}

// Every line of a line file, parsed; each one's time checked against the time zero.
template <class T, class F>
std::vector<T> readLines(const std::filesystem::path& file, F parse, TimeNs origin) {
  std::vector<T> out;
  for (const JsonLine& line : readJsonLines(file.string())) {
    const std::string at = where(file, line.number);
    out.push_back(parse(line.value, at));
    if constexpr (requires { out.back().t_ns; }) recordedTime(line.value, "t_ns", origin, at);
  }
  return out;
}

std::string text(const nlohmann::json& m, const char* key, const std::string& file) {
  if (!m.contains(key) || !m[key].is_string()) throw RawRecordingError(file + ": no \"" + key + "\" text");
  return m[key].get<std::string>();
}

// A file the manifest names: inside the recording, no path of its own.
std::filesystem::path member(const std::filesystem::path& dir, const nlohmann::json& m, const char* key,
                             const std::string& file) {
  const std::string name = text(m, key, file);
  if (name.empty() || name.find('/') != std::string::npos || name.starts_with("."))
    throw RawRecordingError(file + ": \"" + key + "\" names a file outside the recording: " + name);
  return dir / name;
}

RawReference reference(const nlohmann::json& m, const char* key, const std::string& file) {
  if (!m.contains(key) || !m[key].is_object()) throw RawRecordingError(file + ": no \"" + key + "\"");
  const nlohmann::json& r = m[key];
  if (r.contains("source") && r["source"] == "simulator") return {};
  return {text(r, "path", file + " " + key), text(r, "sha256", file + " " + key)};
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
  if (c.inputs > 0) j["inputs"] = c.inputs;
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
  if (j.contains("inputs")) c.inputs = field<std::size_t>(j, "inputs", where);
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

std::vector<JsonLine> readJsonLines(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw RawRecordingError(path + ": cannot be read");
  std::vector<JsonLine> lines;
  std::string line;
  std::size_t number = 0;
  while (std::getline(in, line)) {
    ++number;
    // Ended by a newline: written whole. The last line without one is what a writer
    // that died left: the file ends before it.
    if (in.eof()) break;
    if (line.empty()) continue;
    try {
      lines.push_back({number, nlohmann::json::parse(line)});
    } catch (const nlohmann::json::exception& e) {
      throw RawRecordingError(path + ":" + std::to_string(number) + ": not JSON (" + e.what() + ")");
    }
  }
  return lines;
}

bool isRawRecording(const std::string& path) {
  std::error_code ec;
  return std::filesystem::is_directory(path, ec) && std::filesystem::exists(std::filesystem::path(path) / "manifest.json", ec);
}

RawRecording readRawRecording(const std::string& dir_text) {
  RawRecording r;
  r.dir = std::filesystem::absolute(dir_text);
  const auto manifest_path = r.dir / "manifest.json";
  const std::string file = manifest_path.string();
  nlohmann::json m;
  {
    std::ifstream in(manifest_path);
    if (!in) throw RawRecordingError(file + ": cannot be read (not a raw recording?)");
    try {
      m = nlohmann::json::parse(in);
    } catch (const nlohmann::json::exception& e) {
      throw RawRecordingError(file + ": not JSON (" + std::string(e.what()) + ")");
    }
  }
  if (!m.is_object() || !m.contains("format") || m["format"] != kRawFormat)
    throw RawRecordingError(file + ": \"format\" is not " + std::string(kRawFormat));
  if (!m.contains("version") || m["version"] != kRawFormatVersion)
    throw RawRecordingError(file + ": version " + (m.contains("version") ? m["version"].dump() : "none") + " is not " +
                            std::to_string(kRawFormatVersion) + ", which this carmd reads");
  r.config_path = member(r.dir, m, "config", file);
  r.pacing = text(m, "pacing", file);
  if (r.pacing != "step" && r.pacing != "realtime") throw RawRecordingError(file + ": \"pacing\" is neither step nor realtime");
  r.origin_ns = field<TimeNs>(m, "origin_ns", file);
  r.source = m.contains("source") && m["source"].is_object() ? m["source"] : nlohmann::json::object();
  r.model = reference(m, "model", file);
  r.volume = reference(m, "volume", file);
  r.bits = field<int>(m, "bits", file);
  if (r.bits < 1 || r.bits > 16) throw RawRecordingError(file + ": \"bits\" is outside 1..16");
  const auto pose = field<std::vector<std::vector<double>>>(m, "machine_pose", file);
  if (pose.size() != 4) throw RawRecordingError(file + ": \"machine_pose\" is not 4 rows");
  for (int i = 0; i < 4; ++i) {
    if (pose[i].size() != 4) throw RawRecordingError(file + ": \"machine_pose\" is not 4 x 4 numbers");
    for (int j = 0; j < 4; ++j) r.machine_pose(i, j) = pose[i][j];
  }
  if (m.contains("steps") && !m["steps"].is_null()) {
    for (const JsonLine& line : readJsonLines(member(r.dir, m, "steps", file).string()))
      r.steps_ns.push_back(recordedTime(line.value, "t_ns", r.origin_ns, where(r.dir / "steps.jsonl", line.number)));
  }
  if (!m.contains("planes") || !m["planes"].is_array() || m["planes"].empty() || m["planes"].size() > 2)
    throw RawRecordingError(file + ": \"planes\" is not one or two planes");
  for (const nlohmann::json& p : m["planes"]) {
    RawRecordingPlane plane;
    plane.name = text(p, "name", file);
    if (plane.name != (r.planes.empty() ? "A" : "B")) throw RawRecordingError(file + ": the planes are not A, then B");
    if (!p.is_object() || !p.contains("detector")) throw RawRecordingError(file + ": a plane has no \"detector\"");
    plane.detector = detectorFromJson(p["detector"], file + " planes " + plane.name);
    plane.video = member(r.dir, p, "video", file);
    plane.frames = readLines<RawFrameLine>(member(r.dir, p, "index", file), rawFrameLine, r.origin_ns);
    plane.angulation = readLines<Timed<Angulation>>(member(r.dir, p, "angulation", file), rawAngulationLine, r.origin_ns);
    r.planes.push_back(std::move(plane));
  }
  r.inputs = readLines<MirrorInput>(member(r.dir, m, "inputs", file), rawInputLine, r.origin_ns);
  r.control = readLines<RecordedControl>(member(r.dir, m, "control", file), rawControlLine, r.origin_ns);
  std::error_code ec;
  r.complete = std::filesystem::exists(r.dir / "end.json", ec);
  return r;
}

std::string checkedReference(const RawReference& ref, const std::string& what) {
  if (!ref.path) throw RawRecordingError(what + ": the recording's is the simulator's, not a file");
  const std::string now = sha256File(*ref.path);
  if (now != ref.sha256)
    throw RawRecordingError(what + " " + *ref.path + " is not the file recorded (SHA-256 " + now + ", recorded " +
                            ref.sha256 + ")");
  return *ref.path;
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
