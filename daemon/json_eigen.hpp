#pragma once
// Eigen values in carmd's JSON records: vectors as arrays, matrices as arrays of rows.
#include <Eigen/Core>
#include <nlohmann/json.hpp>

namespace carmd {

inline nlohmann::json toJson(const Eigen::Vector3d& v) { return nlohmann::json::array({v.x(), v.y(), v.z()}); }

template <int R, int C>
nlohmann::json rowMajor(const Eigen::Matrix<double, R, C>& m) {
  nlohmann::json rows = nlohmann::json::array();
  for (int r = 0; r < R; ++r) {
    nlohmann::json row = nlohmann::json::array();
    for (int c = 0; c < C; ++c) row.push_back(m(r, c));
    rows.push_back(row);
  }
  return rows;
}

}  // namespace carmd
