#pragma once
// What the VTK centerline readers share; internal to registration/vtk_centerlines*.cpp.
// Each format's reader (vtk_legacy_reader.cpp for .vtk, vtk_xml_reader.cpp for .vtp)
// turns the file into RawCenterlines; assemble() (vtk_centerlines.cpp) builds the one
// VesselModel graph from them the same way for both.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "registration/vtk_centerlines.hpp"

namespace carmd::vtk_detail {

// Throws ModelError("<path>: <field>: <why>").
[[noreturn]] void fail(const std::string& path, const std::string& field, const std::string& why);

std::string lower(std::string s);
inline std::string str(std::size_t v) { return std::to_string(v); }
std::string number(double v);

// Scalar values as stored: integer or float of 1, 2, 4 or 8 bytes, in either byte order.
enum class Kind { Int, UInt, Float };
struct ScalarType {
  int size = 0;
  Kind kind = Kind::Float;
};
double decodeScalar(const unsigned char* p, ScalarType t, bool big_endian);

// A whole token as a number (from_chars: locale-independent), else nullopt.
std::optional<double> parseNumber(std::string_view tok);
bool isIndex(double v);

// What both formats deliver, then turned into a VesselModel the same way.
struct RawCenterlines {
  std::vector<Eigen::Vector3d> points;
  std::vector<std::vector<std::int64_t>> lines;  // point indices, checked in range
  std::vector<double> radii;                     // one per point, or empty
  std::string radius_array;
  std::string lines_field;  // where to point a "no lines" error
  std::vector<std::string> notes;
};

// Radius arrays by preference: 0 is best, -1 is not a radius.
int radiusRank(const std::string& name);
// Each radius finite and > 0, else an error naming field[i].
void checkRadii(const std::string& path, const std::string& field, const std::vector<double>& r);
// Each point index of each line in [0, npoints), else an error naming field[line].
void checkLines(const std::string& path, const std::string& field, const std::vector<std::vector<std::int64_t>>& lines,
                std::size_t npoints);

// The readers, over the whole file's bytes.
RawCenterlines readLegacyVtk(const std::string& path, const std::string& data);
RawCenterlines readXmlVtp(const std::string& path, const std::string& data);

}  // namespace carmd::vtk_detail
