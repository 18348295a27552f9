#include "registration/vtk_centerlines.hpp"

#include <algorithm>
#include <array>
#include <bit>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <sstream>
#include <utility>

#include "registration/vtk_centerlines_internal.hpp"

namespace carmd {
namespace vtk_detail {

void fail(const std::string& path, const std::string& field, const std::string& why) {
  throw ModelError(path + ": " + field + ": " + why);
}

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string number(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}


double decodeScalar(const unsigned char* p, ScalarType t, bool big_endian) {
  std::uint64_t u = 0;
  for (int i = 0; i < t.size; ++i) {
    const int shift = 8 * (big_endian ? t.size - 1 - i : i);
    u |= static_cast<std::uint64_t>(p[i]) << shift;
  }
  switch (t.kind) {
    case Kind::Float:
      return t.size == 4 ? static_cast<double>(std::bit_cast<float>(static_cast<std::uint32_t>(u)))
                         : std::bit_cast<double>(u);
    case Kind::UInt:
      return static_cast<double>(u);
    case Kind::Int:
      if (t.size < 8 && (u >> (8 * t.size - 1)) != 0) u |= ~std::uint64_t{0} << (8 * t.size);  // sign
      return static_cast<double>(static_cast<std::int64_t>(u));
  }
  return 0;
}

std::optional<double> parseNumber(std::string_view tok) {
  if (!tok.empty() && tok.front() == '+') tok.remove_prefix(1);
  double v = 0;
  const auto [end, ec] = std::from_chars(tok.data(), tok.data() + tok.size(), v);
  if (ec != std::errc() || end != tok.data() + tok.size()) return std::nullopt;
  return v;
}

bool isIndex(double v) { return std::isfinite(v) && v == std::floor(v); }


// Radius arrays by preference: 0 is best, -1 is not a radius.
int radiusRank(const std::string& name) {
  const std::string n = lower(name);
  if (n == "maximuminscribedsphereradius") return 0;
  if (n == "radius") return 1;
  if (n == "radii") return 2;
  if (n.find("radius") != std::string::npos || n.find("radii") != std::string::npos) return 3;
  return -1;
}

void checkRadii(const std::string& path, const std::string& field, const std::vector<double>& r) {
  for (std::size_t i = 0; i < r.size(); ++i)
    if (!std::isfinite(r[i]) || !(r[i] > 0))
      fail(path, field + "[" + str(i) + "]", "radius must be a finite number > 0");
}

// Turns flat cells into index lists, checking each index against the point count.
void checkLines(const std::string& path, const std::string& field, const std::vector<std::vector<std::int64_t>>& lines,
                std::size_t npoints) {
  for (std::size_t c = 0; c < lines.size(); ++c)
    for (const std::int64_t i : lines[c])
      if (i < 0 || static_cast<std::size_t>(i) >= npoints)
        fail(path, field + "[" + str(c) + "]",
             "point index " + std::to_string(i) + " out of range 0.." +
                 std::to_string(static_cast<long long>(npoints) - 1));
}

}  // namespace vtk_detail

namespace {

using namespace vtk_detail;

std::string extensionOf(const std::string& path) {
  const auto slash = path.find_last_of("/\\");
  const auto dot = path.find_last_of('.');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  return lower(path.substr(dot));
}

std::string readWholeFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) fail(path, "file", std::string("cannot open (") + std::strerror(errno) + ")");
  std::ostringstream s;
  s << in.rdbuf();
  if (in.bad()) fail(path, "file", "read error");
  return std::move(s).str();
}


// The VesselModel graph from either reader's polylines (the rules are in the header).
LoadedModel assemble(const std::string& path, RawCenterlines raw, const VtkReadOptions& options) {
  LoadedModel out;
  out.file_points = raw.points.size();
  out.polylines = raw.lines.size();
  out.notes = std::move(raw.notes);
  if (raw.lines.empty()) fail(path, raw.lines_field, "no lines: the file holds no line or polyline cells");

  out.radius_array = raw.radius_array;
  if (raw.radii.empty()) {
    raw.radii.assign(raw.points.size(), kDefaultVesselRadiusMm);
    out.notes.push_back(
        "no radius point-data array (MaximumInscribedSphereRadius, Radius, Radii or a name "
        "containing 'radius'): every radius is the default " +
        number(kDefaultVesselRadiusMm) + " mm");
  }

  // Point index map: identity, or exactly equal coordinates onto the first of them.
  const std::size_t n = raw.points.size();
  std::vector<int> remap(n);
  VesselModel& m = out.model;
  if (options.merge_coincident_points) {
    std::map<std::array<double, 3>, int> seen;
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d& p = raw.points[i];
      const auto [it, added] = seen.try_emplace({p.x(), p.y(), p.z()}, static_cast<int>(m.points.size()));
      if (added) {
        m.points.push_back(p);
        m.radii_mm.push_back(raw.radii[i]);
      } else {
        m.radii_mm[static_cast<std::size_t>(it->second)] =
            std::max(m.radii_mm[static_cast<std::size_t>(it->second)], raw.radii[i]);
      }
      remap[i] = it->second;
    }
    if (m.points.size() < n)
      out.notes.push_back("merged " + str(n - m.points.size()) +
                          " points that repeat the exact coordinates of an earlier point (branch joins), so the "
                          "segment graph connects; a merged point keeps the largest radius");
  } else {
    m.points = std::move(raw.points);
    m.radii_mm = std::move(raw.radii);
    for (std::size_t i = 0; i < n; ++i) remap[i] = static_cast<int>(i);
  }

  std::set<std::pair<int, int>> made;
  std::size_t zero_length = 0, repeated = 0;
  std::vector<bool> used(m.points.size(), false);
  for (const auto& line : raw.lines) {
    for (std::size_t k = 0; k < line.size(); ++k)
      used[static_cast<std::size_t>(remap[static_cast<std::size_t>(line[k])])] = true;
    for (std::size_t k = 1; k < line.size(); ++k) {
      const int a = remap[static_cast<std::size_t>(line[k - 1])], b = remap[static_cast<std::size_t>(line[k])];
      if (a == b || m.points[static_cast<std::size_t>(a)] == m.points[static_cast<std::size_t>(b)]) {
        ++zero_length;
        continue;
      }
      if (!made.insert({std::min(a, b), std::max(a, b)}).second) {
        ++repeated;
        continue;
      }
      m.segments.emplace_back(a, b);
    }
  }
  if (zero_length > 0)
    out.notes.push_back("skipped " + str(zero_length) + " zero-length segments (a line repeats a point)");
  if (repeated > 0) out.notes.push_back("skipped " + str(repeated) + " segments that another line already gave");
  if (m.segments.empty()) fail(path, raw.lines_field, "no lines: the lines hold no segment of non-zero length");
  const auto unused = static_cast<std::size_t>(std::count(used.begin(), used.end(), false));
  if (unused > 0) out.notes.push_back(str(unused) + " points belong to no line; kept as unconnected centerline points");
  return out;
}

}  // namespace

LoadedModel readVesselModelVtk(const std::string& path, const VtkReadOptions& options) {
  const std::string ext = extensionOf(path);
  if (ext != ".vtk" && ext != ".vtp")
    fail(path, "extension", "'" + ext + "' is not a VTK centerline format (.vtk or .vtp expected)");
  const std::string data = readWholeFile(path);
  vtk_detail::RawCenterlines raw = ext == ".vtk" ? vtk_detail::readLegacyVtk(path, data) : vtk_detail::readXmlVtp(path, data);
  return assemble(path, std::move(raw), options);
}

LoadedModel readVesselModel(const std::string& path, const VtkReadOptions& options) {
  const std::string ext = extensionOf(path);
  if (ext == ".json") {
    LoadedModel out;
    out.model = loadVesselModelJson(path);
    out.file_points = out.model.points.size();
    out.radius_array = "radii_mm";
    return out;
  }
  if (ext == ".vtk" || ext == ".vtp") return readVesselModelVtk(path, options);
  fail(path, "extension", "'" + ext + "' is not a model format (.json, .vtk or .vtp expected)");
}

VesselModel loadVesselModelVtk(const std::string& path) { return readVesselModelVtk(path).model; }
VesselModel loadVesselModel(const std::string& path) { return readVesselModel(path).model; }

}  // namespace carmd
