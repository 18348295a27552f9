#include "drivers/angulation_track.hpp"

#include <nlohmann/json.hpp>

#include <cmath>
#include <fstream>
#include <set>

#include "core/options.hpp"

namespace carmd::drivers {
namespace {

[[noreturn]] void fail(const std::string& path, std::size_t line, const std::string& what) {
  throw AngulationTrackError(path + ":" + std::to_string(line) + ": " + what);
}

double number(const std::string& path, std::size_t line, const nlohmann::json& v, const std::string& key) {
  if (!v.is_number()) fail(path, line, key + ": " + v.dump() + " is not a number");
  const double x = v.get<double>();
  if (!std::isfinite(x)) fail(path, line, key + ": not a finite number");
  return x;
}

// One sample: t_s and moving here, the rest through Angulation's own fields.
TrackSample parseSample(const std::string& path, std::size_t line, const nlohmann::json& j) {
  if (!j.is_object()) fail(path, line, "not a JSON object");
  TrackSample s;
  OptionList fields;
  fields.fields(s.angulation);
  std::set<std::string> known = {"t_s", "moving"};
  for (const Option& o : fields.options()) known.insert(o.name);
  for (const auto& [key, value] : j.items())
    if (!known.contains(key)) fail(path, line, "unknown key '" + key + "'");
  if (!j.contains("t_s")) fail(path, line, "t_s missing (seconds from the video's first frame)");
  const double t_s = number(path, line, j["t_s"], "t_s");
  if (std::abs(t_s) > 1e6) fail(path, line, "t_s: " + std::to_string(t_s) + " outside -1e6..1e6 s");
  s.t_ns = static_cast<TimeNs>(std::llround(t_s * kNsPerS));
  for (const Option& o : fields.options()) {
    const std::string& key = o.name;
    if (!j.contains(key)) {
      if (key == "table_mm") continue;  // optional: the table where the pose was fitted
      fail(path, line, key + " missing");
    }
    const nlohmann::json& v = j[key];
    auto inRange = [&](double x) {
      if (x < o.range.min || x > o.range.max)
        fail(path, line, key + ": " + std::to_string(x) + " outside " + std::to_string(o.range.min) + ".." +
                             std::to_string(o.range.max) + " (" + o.doc + ")");
      return x;
    };
    if (o.kind == OptionKind::Number) {
      o.set(inRange(number(path, line, v, key)));
    } else if (o.kind == OptionKind::Numbers) {
      if (!v.is_array() || v.size() != o.count)
        fail(path, line, key + ": " + v.dump() + " is not " + std::to_string(o.count) + " numbers");
      std::vector<double> xs;
      for (const auto& x : v) xs.push_back(inRange(number(path, line, x, key)));
      o.set(xs);
    } else {
      fail(path, line, key + ": not a track field");  // a new Angulation field this reader does not know
    }
  }
  if (j.contains("moving")) {
    if (!j["moving"].is_boolean()) fail(path, line, "moving: " + j["moving"].dump() + " is not true or false");
    s.angulation.moving = j["moving"].get<bool>();
  }
  if (s.angulation.sod_mm >= s.angulation.sid_mm)
    fail(path, line, "sod_mm " + std::to_string(s.angulation.sod_mm) + " is not less than sid_mm " +
                         std::to_string(s.angulation.sid_mm));
  return s;
}

}  // namespace

std::vector<TrackSample> readAngulationTrack(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw AngulationTrackError(path + ": cannot open");
  std::vector<TrackSample> samples;
  std::string text;
  for (std::size_t line = 1; std::getline(in, text); ++line) {
    if (text.find_first_not_of(" \t\r") == std::string::npos) continue;
    nlohmann::json j;
    try {
      j = nlohmann::json::parse(text);
    } catch (const nlohmann::json::exception& e) {  // parse_error, and out_of_range for 1e999
      fail(path, line, std::string("not JSON (") + e.what() + ")");
    }
    TrackSample s = parseSample(path, line, j);
    if (!samples.empty() && s.t_ns <= samples.back().t_ns)
      fail(path, line, "t_s is not after the previous sample's");
    samples.push_back(std::move(s));
  }
  if (in.bad()) throw AngulationTrackError(path + ": read error");
  if (samples.empty()) throw AngulationTrackError(path + ": no samples");
  return samples;
}

void writeAngulationTrack(const std::string& path, const std::vector<TrackSample>& samples) {
  std::ofstream out(path, std::ios::trunc);
  if (!out) throw RuntimeFailure(path + ": cannot create", "angulation track");
  for (const TrackSample& s : samples) {
    const Angulation& a = s.angulation;
    nlohmann::json j = {{"t_s", static_cast<double>(s.t_ns) / kNsPerS},
                        {"primary_deg", a.primary_deg},
                        {"secondary_deg", a.secondary_deg},
                        {"sid_mm", a.sid_mm},
                        {"sod_mm", a.sod_mm},
                        {"table_mm", {a.table_mm.x(), a.table_mm.y(), a.table_mm.z()}},
                        {"moving", a.moving}};
    out << j.dump() << '\n';
  }
  out.flush();
  if (!out) throw RuntimeFailure(path + ": write error", "angulation track");
}

}  // namespace carmd::drivers
