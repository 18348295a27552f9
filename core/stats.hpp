#pragma once
// Percentiles of a sample: one definition for the project (the run summary's
// latencies, the vesselness threshold, the benchmarks' medians and tails).
// Callers pick how the rank falls between two samples; each keeps the convention
// its reported figures were made with, so results stay bit-identical.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <vector>

namespace carmd {

// With the n values sorted as x[0..n-1] and p = q * (n - 1), percentile q is
enum class PercentileRank {
  Linear,   // x[floor(p)] + (x[floor(p) + 1] - x[floor(p)]) * (p - floor(p)), numpy's default
  Floor,    // x[floor(p)]
  Nearest,  // x[round(p)], halves away from zero (std::lround); at q = 0.5 that is x[n / 2]
};

// Percentile q (0 <= q <= 1) of `values`, which it reorders (hence by value; move in
// what is not needed afterwards). 0 for no values. std::nth_element, no full sort:
// the order statistics are the same as a sort's, so are the results.
template <typename T>
T percentile(std::vector<T> values, double q, PercentileRank rank = PercentileRank::Linear) {
  if (values.empty()) return T{};
  const double pos = q * static_cast<double>(values.size() - 1);
  const std::size_t k =
      rank == PercentileRank::Nearest ? static_cast<std::size_t>(std::lround(pos)) : static_cast<std::size_t>(pos);
  const auto kth = values.begin() + static_cast<std::ptrdiff_t>(k);
  std::nth_element(values.begin(), kth, values.end());
  if (rank != PercentileRank::Linear || k + 1 >= values.size()) return *kth;
  const T next = *std::min_element(kth + 1, values.end());  // x[k + 1]: the smallest above the k-th
  return *kth + (next - *kth) * static_cast<T>(pos - static_cast<double>(k));
}

}  // namespace carmd
