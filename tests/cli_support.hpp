#pragma once
// Runs the real carmd binary for end-to-end tests, and reads what it records.
#include <sys/wait.h>

#include <Eigen/Core>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "core/geometry.hpp"

namespace carmd::test {

struct CommandResult {
  int exit_code = -1;
  std::string output;  // stdout and stderr together
};

inline CommandResult runCarmd(const std::string& args) {
  CommandResult r;
  const std::string cmd = std::string(CARMD_BIN) + " " + args + " 2>&1";
  FILE* pipe = popen(cmd.c_str(), "r");
  if (!pipe) return r;
  char buf[4096];
  size_t n = 0;
  while ((n = fread(buf, 1, sizeof buf, pipe)) > 0) r.output.append(buf, n);
  const int status = pclose(pipe);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

inline std::filesystem::path freshDir(const std::string& name) {
  const auto dir = std::filesystem::temp_directory_path() / ("carmd-test-" + name + "-" + std::to_string(getpid()));
  std::filesystem::remove_all(dir);
  return dir;
}

inline std::vector<nlohmann::json> readJsonl(const std::filesystem::path& path) {
  std::vector<nlohmann::json> out;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line))
    if (!line.empty()) out.push_back(nlohmann::json::parse(line));
  return out;
}

inline nlohmann::json readJson(const std::filesystem::path& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

inline void writeFile(const std::filesystem::path& path, const std::string& text) { std::ofstream(path) << text; }

// A JSON array [x, y, z] / a row-major matrix of a record.
inline Eigen::Vector3d vec3(const nlohmann::json& j) {
  return {j[0].get<double>(), j[1].get<double>(), j[2].get<double>()};
}

template <int R, int C>
Eigen::Matrix<double, R, C> matrix(const nlohmann::json& j) {
  Eigen::Matrix<double, R, C> m;
  for (int r = 0; r < R; ++r)
    for (int c = 0; c < C; ++c) m(r, c) = j[r][c].get<double>();
  return m;
}

// The view a frame record's own angulation and detector give (what its P must be).
inline CarmView viewOf(const nlohmann::json& rec) {
  Angulation a;
  a.primary_deg = rec["angulation"]["primary_deg"];
  a.secondary_deg = rec["angulation"]["secondary_deg"];
  a.sid_mm = rec["angulation"]["sid_mm"];
  a.sod_mm = rec["angulation"]["sod_mm"];
  a.table_mm = vec3(rec["angulation"]["table_mm"]);
  const nlohmann::json& d = rec["detector"];
  Detector det{d["width"], d["height"], d["pixel_spacing_mm"][0], d["pixel_spacing_mm"][1],
               d["principal_point"][0], d["principal_point"][1]};
  return makeCarmView(a, det);
}

// `carmd register` of the four shared GE views jointly, as JSON (`d`: their folder).
inline CommandResult registerFourGeViews(const std::string& d) {
  // warn: no progress lines on stderr, which the caller reads with stdout as JSON.
  return runCarmd("--log-level warn register --json --model " + d + "centerlines.vtk --dicom " + d + "IM1.dcm " + d + "IM2.dcm " + d +
                  "IM5.dcm " + d + "IM8.dcm");
}

}  // namespace carmd::test
