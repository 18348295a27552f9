// Legacy VTK (.vtk) centerlines: POLYDATA lines or UNSTRUCTURED_GRID (poly)line cells,
// ASCII or BINARY (registration/vtk_centerlines.hpp lists what is read).
#include <array>
#include <bit>
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "registration/vtk_centerlines_internal.hpp"

namespace carmd::vtk_detail {
namespace {

// ---------------------------------------------------------------------------------------------
// Legacy VTK.

class LegacyReader {
 public:
  LegacyReader(const std::string& path, const std::string& data) : path_(path), d_(data) {}

  RawCenterlines parse() {
    const std::string first = line();
    if (first.rfind("# vtk DataFile", 0) != 0)
      fail(path_, "header", "line 1 must be '# vtk DataFile Version x.y' (not a legacy VTK file)");
    if (pos_ >= d_.size()) fail(path_, "header", "the file ends after line 1");
    line();  // title
    const std::string format = lower(trim(line()));
    if (format == "binary")
      binary_ = true;
    else if (format != "ascii")
      fail(path_, "format", "line 3 must be ASCII or BINARY, not '" + format + "'");
    if (lower(need("DATASET")) != "dataset") fail(path_, "DATASET", "line 4 must be 'DATASET <type>'");
    const std::string type = lower(need("DATASET"));
    if (type != "polydata" && type != "unstructured_grid")
      fail(path_, "DATASET", "type '" + type + "' holds no lines (POLYDATA or UNSTRUCTURED_GRID expected)");
    const bool poly = type == "polydata";

    RawCenterlines raw;
    raw.lines_field = poly ? "LINES" : "CELLS";
    bool have_points = false, have_cells = false, have_types = false;
    std::vector<std::vector<std::int64_t>> cells;
    std::vector<double> types;
    Section section = Section::Dataset;
    std::size_t section_count = 0;
    int best_rank = std::numeric_limits<int>::max();
    std::size_t ignored_cells = 0;

    std::string tok;
    while (token(tok)) {
      const std::string k = lower(tok);
      if (k == "points") {
        if (have_points) fail(path_, "POINTS", "appears twice");
        const std::size_t n = count("POINTS");
        const std::string t = need("POINTS");
        const std::vector<double> v = readArray("POINTS", t, 3 * n);
        for (std::size_t i = 0; i < n; ++i) {
          raw.points.emplace_back(v[3 * i], v[3 * i + 1], v[3 * i + 2]);
          if (!raw.points.back().allFinite()) fail(path_, "POINTS[" + str(i) + "]", "coordinates must be finite");
        }
        if (n == 0) fail(path_, "POINTS", "no points");
        have_points = true;
      } else if (section == Section::Dataset && poly &&
                 (k == "lines" || k == "vertices" || k == "polygons" || k == "triangle_strips")) {
        const std::string field = upper(k);
        auto c = readCells(field);
        if (k == "lines") {
          if (have_cells) fail(path_, "LINES", "appears twice");
          have_cells = true;
          cells = std::move(c);
        } else {
          ignored_cells += c.size();
        }
      } else if (section == Section::Dataset && !poly && k == "cells") {
        if (have_cells) fail(path_, "CELLS", "appears twice");
        cells = readCells("CELLS");
        have_cells = true;
      } else if (section == Section::Dataset && !poly && k == "cell_types") {
        if (have_types) fail(path_, "CELL_TYPES", "appears twice");
        const std::size_t n = count("CELL_TYPES");
        types = readArray("CELL_TYPES", "int", n);
        have_types = true;
      } else if (k == "point_data" || k == "cell_data") {
        section = k == "point_data" ? Section::PointData : Section::CellData;
        const std::string field = upper(k);
        section_count = count(field);
        if (!have_points) fail(path_, field, "comes before POINTS");
        if (section == Section::PointData && section_count != raw.points.size())
          fail(path_, "POINT_DATA", "count " + str(section_count) + " does not match POINTS " + str(raw.points.size()));
      } else if (k == "field") {
        // Field data: of the dataset, or arrays of the current attribute section.
        const std::string name = decodeName(need("FIELD"));
        const std::size_t arrays = count("FIELD " + name);
        for (std::size_t a = 0; a < arrays; ++a) {
          const std::string aname = decodeName(need("FIELD " + name));
          if (lower(aname) == "null_array") continue;
          const std::string field = sectionName(section) + "FIELD " + name + " " + aname;
          const std::size_t comps = count(field);
          const std::size_t tuples = count(field);
          const std::string t = need(field);
          std::vector<double> v = readArray(field, t, comps * tuples);
          skipMetadata();
          const int rank = radiusRank(aname);
          if (section == Section::PointData && comps == 1 && tuples == section_count && rank >= 0 && rank < best_rank) {
            checkRadii(path_, field, v);
            best_rank = rank;
            raw.radii = std::move(v);
            raw.radius_array = aname;
          }
        }
      } else if (section != Section::Dataset && (k == "scalars")) {
        const std::string name = decodeName(need("SCALARS"));
        const std::string field = sectionName(section) + "SCALARS " + name;
        const std::string t = need(field);
        std::string next = need(field);
        std::size_t comps = 1;
        if (lower(next) != "lookup_table") {
          comps = countOf(field, next);
          next = need(field);
        }
        if (lower(next) != "lookup_table") fail(path_, field, "LOOKUP_TABLE expected, not '" + next + "'");
        need(field);  // table name
        std::vector<double> v = readArray(field, t, comps * section_count);
        skipMetadata();
        const int rank = radiusRank(name);
        if (section == Section::PointData && comps == 1 && rank >= 0 && rank < best_rank) {
          checkRadii(path_, field, v);
          best_rank = rank;
          raw.radii = std::move(v);
          raw.radius_array = name;
        }
      } else if (section != Section::Dataset && k == "color_scalars") {
        const std::string field = sectionName(section) + "COLOR_SCALARS " + decodeName(need("COLOR_SCALARS"));
        const std::size_t comps = count(field);
        readArray(field, binary_ ? "unsigned_char" : "float", comps * section_count);
      } else if (k == "lookup_table") {
        const std::string field = "LOOKUP_TABLE " + decodeName(need("LOOKUP_TABLE"));
        const std::size_t size = count(field);
        readArray(field, binary_ ? "unsigned_char" : "float", 4 * size);
      } else if (section != Section::Dataset &&
                 (k == "vectors" || k == "normals" || k == "tensors" || k == "tensors6" || k == "global_ids" ||
                  k == "pedigree_ids" || k == "edge_flags")) {
        const std::string field = sectionName(section) + upper(k) + " " + decodeName(need(upper(k)));
        const std::size_t comps = k == "tensors" ? 9 : k == "tensors6" ? 6 : (k == "vectors" || k == "normals") ? 3 : 1;
        readArray(field, need(field), comps * section_count);
        skipMetadata();
      } else if (section != Section::Dataset && k == "texture_coordinates") {
        const std::string field =
            sectionName(section) + "TEXTURE_COORDINATES " + decodeName(need("TEXTURE_COORDINATES"));
        const std::size_t dim = count(field);
        readArray(field, need(field), dim * section_count);
        skipMetadata();
      } else if (k == "metadata") {
        skipMetadataBody();
      } else {
        fail(path_, tok, "unknown or misplaced keyword");
      }
    }

    if (!have_points) fail(path_, "POINTS", "missing");
    if (poly) {
      if (!have_cells) fail(path_, "LINES", "missing: no lines in the file");
      raw.lines = std::move(cells);
      checkLines(path_, "LINES", raw.lines, raw.points.size());
      if (ignored_cells > 0) raw.notes.push_back("ignored " + str(ignored_cells) + " vertex, polygon and strip cells");
    } else {
      if (!have_cells) fail(path_, "CELLS", "missing: no cells in the file");
      if (!have_types) fail(path_, "CELL_TYPES", "missing");
      if (types.size() != cells.size())
        fail(path_, "CELL_TYPES", "count " + str(types.size()) + " does not match CELLS " + str(cells.size()));
      checkLines(path_, "CELLS", cells, raw.points.size());
      for (std::size_t c = 0; c < cells.size(); ++c) {
        if (types[c] == 3 || types[c] == 4)
          raw.lines.push_back(std::move(cells[c]));
        else
          ++ignored_cells;
      }
      if (raw.lines.empty()) fail(path_, "CELL_TYPES", "no lines: no cell of type 3 (VTK_LINE) or 4 (VTK_POLY_LINE)");
      if (ignored_cells > 0)
        raw.notes.push_back("ignored " + str(ignored_cells) + " cells that are not lines or polylines (types 3, 4)");
    }
    return raw;
  }

 private:
  static std::string trim(const std::string& s) {
    const auto b = s.find_first_not_of(" \t\r\n");
    if (b == std::string::npos) return "";
    return s.substr(b, s.find_last_not_of(" \t\r\n") - b + 1);
  }
  static std::string upper(std::string s) {
    for (char& c : s) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
    return s;
  }
  enum class Section { Dataset, PointData, CellData };
  static std::string sectionName(Section s) {
    return s == Section::PointData ? "POINT_DATA " : s == Section::CellData ? "CELL_DATA " : "";
  }
  // Names in VTK >= 4.2 files encode spaces and such as %XX.
  static std::string decodeName(const std::string& s) {
    std::string out;
    for (std::size_t i = 0; i < s.size(); ++i) {
      if (s[i] == '%' && i + 2 < s.size() && std::isxdigit(static_cast<unsigned char>(s[i + 1])) &&
          std::isxdigit(static_cast<unsigned char>(s[i + 2]))) {
        out += static_cast<char>(std::stoi(s.substr(i + 1, 2), nullptr, 16));
        i += 2;
      } else {
        out += s[i];
      }
    }
    return out;
  }

  static bool space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\f' || c == '\v'; }

  std::string line() {
    const auto e = d_.find('\n', pos_);
    std::string l = d_.substr(pos_, e == std::string::npos ? std::string::npos : e - pos_);
    pos_ = e == std::string::npos ? d_.size() : e + 1;
    if (!l.empty() && l.back() == '\r') l.pop_back();
    return l;
  }
  bool token(std::string& out) {
    while (pos_ < d_.size() && space(d_[pos_])) ++pos_;
    if (pos_ >= d_.size()) return false;
    const std::size_t b = pos_;
    while (pos_ < d_.size() && !space(d_[pos_])) ++pos_;
    out.assign(d_, b, pos_ - b);
    return true;
  }
  std::string need(const std::string& field) {
    std::string t;
    if (!token(t)) fail(path_, field, "the file ends early");
    return t;
  }
  std::string peek() {
    const std::size_t save = pos_;
    std::string t;
    token(t);
    pos_ = save;
    return t;
  }
  std::size_t countOf(const std::string& field, const std::string& t) {
    const auto v = parseNumber(t);
    if (!v || !isIndex(*v) || *v < 0 || *v > 1e12) fail(path_, field, "'" + t + "' is not a count");
    return static_cast<std::size_t>(*v);
  }
  std::size_t count(const std::string& field) { return countOf(field, need(field)); }

  // METADATA blocks (VTK >= 9 writes them after arrays): text up to an empty line.
  void skipMetadata() {
    if (lower(peek()) != "metadata") return;
    std::string t;
    token(t);
    skipMetadataBody();
  }
  void skipMetadataBody() {
    line();  // rest of the METADATA line
    while (pos_ < d_.size() && !trim(line()).empty()) {
    }
  }

  ScalarType typeOf(const std::string& field, const std::string& t) {
    const std::string k = lower(t);
    if (k == "float") return {4, Kind::Float};
    if (k == "double") return {8, Kind::Float};
    if (k == "char" || k == "signed_char") return {1, Kind::Int};
    if (k == "unsigned_char") return {1, Kind::UInt};
    if (k == "short") return {2, Kind::Int};
    if (k == "unsigned_short") return {2, Kind::UInt};
    if (k == "int") return {4, Kind::Int};
    if (k == "unsigned_int") return {4, Kind::UInt};
    if (k == "long" || k == "vtktypeint64" || k == "vtkidtype") return {8, Kind::Int};
    if (k == "unsigned_long" || k == "vtktypeuint64") return {8, Kind::UInt};
    if (k == "bit") return {0, Kind::UInt};
    fail(path_, field, "unsupported data type '" + t + "'");
  }

  // n values of type t: tokens (ASCII) or big-endian bytes after the end of the current line.
  std::vector<double> readArray(const std::string& field, const std::string& t, std::size_t n) {
    const ScalarType st = typeOf(field, t);
    std::vector<double> v;
    v.reserve(std::min<std::size_t>(n, d_.size()));
    if (!binary_) {
      std::string tok;
      for (std::size_t i = 0; i < n; ++i) {
        if (!token(tok)) fail(path_, field, "the file ends after " + str(i) + " of " + str(n) + " values");
        const auto x = parseNumber(tok);
        if (!x) fail(path_, field, "'" + tok + "' is not a number (value " + str(i) + " of " + str(n) + ")");
        v.push_back(*x);
      }
      return v;
    }
    line();  // binary data starts after the line that announces it
    const std::size_t bytes = st.size == 0 ? (n + 7) / 8 : n * static_cast<std::size_t>(st.size);
    if (d_.size() - pos_ < bytes)
      fail(path_, field,
           "the file ends inside the binary data (" + str(bytes) + " bytes expected, " + str(d_.size() - pos_) +
               " left)");
    const auto* p = reinterpret_cast<const unsigned char*>(d_.data() + pos_);
    for (std::size_t i = 0; i < n; ++i)
      v.push_back(st.size == 0 ? static_cast<double>((p[i / 8] >> (7 - i % 8)) & 1)
                               : decodeScalar(p + i * static_cast<std::size_t>(st.size), st, true));
    pos_ += bytes;
    return v;
  }

  std::int64_t index(const std::string& field, double v) {
    if (!isIndex(v) || std::abs(v) > 4e18) fail(path_, field, "'" + number(v) + "' is not an integer index");
    return static_cast<std::int64_t>(v);
  }

  // "LINES n size" + n lists "k i1 .. ik", or (5.1) "LINES noffsets nconn" + OFFSETS + CONNECTIVITY.
  std::vector<std::vector<std::int64_t>> readCells(const std::string& field) {
    const std::size_t a = count(field), b = count(field);
    std::vector<std::vector<std::int64_t>> cells;
    if (lower(peek()) == "offsets") {
      need(field);
      const std::vector<double> off = readArray(field + " OFFSETS", need(field + " OFFSETS"), a);
      if (lower(need(field)) != "connectivity") fail(path_, field, "CONNECTIVITY expected after OFFSETS");
      const std::vector<double> conn = readArray(field + " CONNECTIVITY", need(field + " CONNECTIVITY"), b);
      if (a == 0) return cells;
      if (index(field + " OFFSETS", off[0]) != 0) fail(path_, field + " OFFSETS", "must start at 0");
      if (static_cast<std::size_t>(index(field + " OFFSETS", off[a - 1])) != b)
        fail(path_, field + " OFFSETS",
             "last offset " + number(off[a - 1]) + " does not match the " + str(b) + " connectivity entries");
      for (std::size_t c = 0; c + 1 < a; ++c) {
        const std::int64_t s = index(field + " OFFSETS", off[c]), e = index(field + " OFFSETS", off[c + 1]);
        if (e < s || static_cast<std::size_t>(e) > b)
          fail(path_, field + " OFFSETS[" + str(c + 1) + "]",
               "offsets must not decrease nor pass the connectivity size");
        std::vector<std::int64_t> cell;
        for (std::int64_t k = s; k < e; ++k)
          cell.push_back(index(field + " CONNECTIVITY", conn[static_cast<std::size_t>(k)]));
        cells.push_back(std::move(cell));
      }
      return cells;
    }
    const std::vector<double> flat = readArray(field, "int", b);
    std::size_t k = 0;
    for (std::size_t c = 0; c < a; ++c) {
      if (k >= b)
        fail(path_, field,
             "size " + str(b) + " does not match the cell lists: it ends in cell " + str(c) + " of " + str(a));
      const std::int64_t np = index(field + "[" + str(c) + "]", flat[k++]);
      if (np < 0 || static_cast<std::size_t>(np) > b - k)
        fail(path_, field,
             "size " + str(b) + " does not match the cell lists: cell " + str(c) + " has " + std::to_string(np) +
                 " points");
      std::vector<std::int64_t> cell;
      for (std::int64_t i = 0; i < np; ++i) cell.push_back(index(field + "[" + str(c) + "]", flat[k++]));
      cells.push_back(std::move(cell));
    }
    if (k != b)
      fail(path_, field,
           "size " + str(b) + " does not match the cell lists (" + str(a) + " cells take " + str(k) + ")");
    return cells;
  }

  const std::string& path_;
  const std::string& d_;
  std::size_t pos_ = 0;
  bool binary_ = false;
};

}  // namespace

RawCenterlines readLegacyVtk(const std::string& path, const std::string& data) { return LegacyReader(path, data).parse(); }

}  // namespace carmd::vtk_detail
