#include "sim/fluoro.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>

#include "sim/rng.hpp"

namespace carmd::sim {
namespace {

using Eigen::Vector3d;

constexpr int kBrick = 8;            // voxels per brick edge
constexpr double kStepVoxels = 0.5;  // ray sampling step inside occupied bricks
constexpr int kThreads = 2;


// Soft-tissue thickness variation, as fractions of tissue_mm.
constexpr int kTissueBlobs = 5;
constexpr double kBlobAmplitude = 0.12;
constexpr double kSpineAmplitude = 0.15;
constexpr double kSpineSigma = 0.08;  // fraction of the detector width
constexpr double kMaxTissueVariation = 0.25;
constexpr std::uint64_t kBackgroundStream = 0xB4C6'0000'0000'0001ull;  // seed sub-stream for the shape

void require(bool ok, const std::string& field, double value, const char* why) {
  if (ok) return;
  std::ostringstream os;
  os << field << " = " << value << ": " << why;
  throw std::invalid_argument(os.str());
}

bool nonNegativeFinite(double x) { return std::isfinite(x) && x >= 0.0; }

void validate(const FluoroParams& p) {
  require(p.bits >= 8 && p.bits <= 16, "FluoroParams.bits", p.bits, "must be within [8, 16]");
  require(nonNegativeFinite(p.mu_contrast_per_mm), "FluoroParams.mu_contrast_per_mm", p.mu_contrast_per_mm,
          "must be finite and >= 0");
  require(std::isfinite(p.photons_per_pixel) && p.photons_per_pixel > 0.0, "FluoroParams.photons_per_pixel",
          p.photons_per_pixel, "must be finite and > 0");
  require(nonNegativeFinite(p.electronic_noise), "FluoroParams.electronic_noise", p.electronic_noise,
          "must be finite and >= 0");
  require(std::isfinite(p.shutter_radius_frac), "FluoroParams.shutter_radius_frac", p.shutter_radius_frac,
          "must be finite");
  require(nonNegativeFinite(p.tissue_mm), "FluoroParams.tissue_mm", p.tissue_mm, "must be finite and >= 0");
  require(nonNegativeFinite(p.mu_tissue_per_mm), "FluoroParams.mu_tissue_per_mm", p.mu_tissue_per_mm,
          "must be finite and >= 0");
  require(nonNegativeFinite(p.white_tissue_fraction), "FluoroParams.white_tissue_fraction", p.white_tissue_fraction,
          "must be finite and >= 0");
  require(std::isfinite(p.display_log_range) && p.display_log_range > 0.0, "FluoroParams.display_log_range",
          p.display_log_range, "must be finite and > 0");
}

void validate(const Volume& v) {
  for (int a = 0; a < 3; ++a) {
    const std::string axis = "[" + std::to_string(a) + "]";
    require(v.dims[a] >= 2, "Volume.dims" + axis, v.dims[a], "must be >= 2");
    require(std::isfinite(v.spacing[a]) && v.spacing[a] > 0.0, "Volume.spacing" + axis, v.spacing[a],
            "must be finite and > 0");
    require(std::isfinite(v.origin[a]), "Volume.origin" + axis, v.origin[a], "must be finite");
  }
  const size_t count = static_cast<size_t>(v.dims.x()) * v.dims.y() * v.dims.z();
  require(v.data.size() == count, "Volume.data.size()", static_cast<double>(v.data.size()), "must equal dims.prod()");
  // patientToVoxel inverts the direction by transposing it.
  const double error = (v.direction.transpose() * v.direction - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  require(error < 1e-6, "Volume.direction", error, "must be orthonormal (max deviation shown)");
}

bool sameDetector(const Detector& a, const Detector& b) {
  return a.width == b.width && a.height == b.height && a.spacing_col_mm == b.spacing_col_mm &&
         a.spacing_row_mm == b.spacing_row_mm && a.cx == b.cx && a.cy == b.cy;
}

int floorDiv(int a, int b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

// Rows are interleaved between threads so dense and empty parts of the image spread evenly.
template <typename RowFn>
void forEachRowInParallel(int rows, const RowFn& fn) {
  std::vector<std::thread> workers;
  for (int t = 0; t < kThreads; ++t) {
    workers.emplace_back([&fn, rows, t] {
      for (int row = t; row < rows; row += kThreads) fn(row);
    });
  }
  for (std::thread& w : workers) w.join();
}

// Detected quanta for an expected count: Poisson quantum noise plus Gaussian electronic
// noise. Above the Poisson's normal-approximation threshold both are normal, so their
// sum is drawn as one normal: one Box-Muller half per pixel keeps a 1024^2 frame fast.
double noisyCount(Rng& rng, double expected, double electronic_sigma) {
  if (expected >= Rng::kPoissonNormalFrom) {
    return expected + std::sqrt(expected + electronic_sigma * electronic_sigma) * rng.normal();
  }
  const double quanta = static_cast<double>(rng.poisson(expected));  // drawn first, on every compiler
  return quanta + electronic_sigma * rng.normal();
}

}  // namespace

FluoroSimulator::FluoroSimulator(Volume contrast, FluoroParams params) : volume_(std::move(contrast)), params_(params) {
  validate(params_);
  validate(volume_);
  buildBricks();
  buildBackground();
}

// A brick is occupied when any voxel that a trilinear sample taken inside it (or within
// rounding of its faces) can touch is non-zero: voxels [8b - 1, 8b + 9] on each axis.
void FluoroSimulator::buildBricks() {
  const Eigen::Vector3i& n = volume_.dims;
  for (int a = 0; a < 3; ++a) brick_dims_[a] = (n[a] + kBrick - 1) / kBrick;
  brick_occupied_.assign(static_cast<size_t>(brick_dims_.prod()), 0);
  const auto brickRange = [this](int voxel, int axis) {
    return std::pair{std::max(0, floorDiv(voxel - 9 + kBrick - 1, kBrick)),
                     std::min(brick_dims_[axis] - 1, (voxel + 1) / kBrick)};
  };
  for (int k = 0; k < n.z(); ++k) {
    for (int j = 0; j < n.y(); ++j) {
      const float* row = &volume_.data[volume_.index(0, j, k)];
      for (int i = 0; i < n.x(); ++i) {
        if (row[i] == 0.0f) continue;
        const auto [i0, i1] = brickRange(i, 0);
        const auto [j0, j1] = brickRange(j, 1);
        const auto [k0, k1] = brickRange(k, 2);
        for (int bk = k0; bk <= k1; ++bk)
          for (int bj = j0; bj <= j1; ++bj)
            for (int bi = i0; bi <= i1; ++bi)
              brick_occupied_[(static_cast<size_t>(bk) * brick_dims_.y() + bj) * brick_dims_.x() + bi] = 1;
      }
    }
  }
}

bool FluoroSimulator::brickOccupied(int bi, int bj, int bk) const {
  return brick_occupied_[(static_cast<size_t>(bk) * brick_dims_.y() + bj) * brick_dims_.x() + bi] != 0;
}

void FluoroSimulator::buildBackground() {
  Rng rng(mixSeed(params_.seed, kBackgroundStream));
  tissue_blobs_.clear();
  for (int b = 0; b < kTissueBlobs; ++b) {
    tissue_blobs_.push_back({rng.uniform(0.15, 0.85), rng.uniform(0.15, 0.85), rng.uniform(0.12, 0.3),
                             rng.uniform(-kBlobAmplitude, kBlobAmplitude)});
  }
  spine_x_ = 0.5 + rng.uniform(-0.12, 0.12);
}

double FluoroSimulator::background(const CarmView& view, int col, int row) const {
  const double x = (col + 0.5) / view.detector.width;
  const double y = (row + 0.5) / view.detector.height;
  double variation = 0.0;
  for (const TissueBlob& blob : tissue_blobs_) {
    const double r2 = (x - blob.x) * (x - blob.x) + (y - blob.y) * (y - blob.y);
    variation += blob.amplitude * std::exp(-r2 / (2.0 * blob.sigma * blob.sigma));
  }
  const double dx = x - spine_x_;
  variation += kSpineAmplitude * std::exp(-dx * dx / (2.0 * kSpineSigma * kSpineSigma));
  variation = std::clamp(variation, -kMaxTissueVariation, kMaxTissueVariation);
  return params_.tissue_mm * (1.0 + variation);
}

bool FluoroSimulator::sameView(const CarmView& view) const {
  return have_view_ && view.P == cached_P_ && sameDetector(view.detector, cached_detector_);
}

const std::vector<float>& FluoroSimulator::lineIntegrals(const CarmView& view) {
  if (!sameView(view)) {
    computeLineIntegrals(view);
    cached_P_ = view.P;
    cached_detector_ = view.detector;
    have_view_ = true;
    expected_counts_valid_ = false;
  }
  return line_integrals_;
}

void FluoroSimulator::computeLineIntegrals(const CarmView& view) {
  const int width = view.detector.width;
  line_integrals_.assign(static_cast<size_t>(width) * view.detector.height, 0.0f);
  // patientToVoxel is affine, so pixel centres step linearly in voxel space too.
  const Vector3d from = volume_.patientToVoxel(view.source);
  const Vector3d corner = volume_.patientToVoxel(view.detectorPoint(0, 0));
  const Vector3d per_col = volume_.patientToVoxel(view.detectorPoint(1, 0)) - corner;
  const Vector3d per_row = volume_.patientToVoxel(view.detectorPoint(0, 1)) - corner;
  forEachRowInParallel(view.detector.height, [&](int row) {
    for (int col = 0; col < width; ++col) {
      const Vector3d to = corner + col * per_col + row * per_row;
      const double length_mm = (view.detectorPoint(col, row) - view.source).norm();
      line_integrals_[static_cast<size_t>(row) * width + col] = static_cast<float>(length_mm * integrateRay(from, to));
    }
  });
}

// Integral over t in [0, 1] of the volume along from + t (to - from), in voxel
// coordinates. A 3D DDA walks the bricks the ray crosses (Amanatides & Woo) and samples
// only occupied ones. Samples sit on one lattice t = n dt along the whole ray, so brick
// boundaries neither double-count nor drop a sample.
double FluoroSimulator::integrateRay(const Vector3d& from, const Vector3d& to) const {
  const Vector3d d = to - from;
  double t_in = 0.0;
  double t_out = 1.0;
  for (int a = 0; a < 3; ++a) {  // clip to the box of voxel centres
    const double hi = volume_.dims[a] - 1;
    if (d[a] == 0.0) {
      if (from[a] < 0.0 || from[a] > hi) return 0.0;
      continue;
    }
    double ta = -from[a] / d[a];
    double tb = (hi - from[a]) / d[a];
    if (ta > tb) std::swap(ta, tb);
    t_in = std::max(t_in, ta);
    t_out = std::min(t_out, tb);
  }
  if (t_in >= t_out) return 0.0;

  const double dt = kStepVoxels / d.norm();
  const Vector3d entry = from + t_in * d;
  Eigen::Vector3i brick, step;
  Vector3d t_next, t_delta;
  constexpr double kNever = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {
    brick[a] = std::clamp(static_cast<int>(std::floor(entry[a] / kBrick)), 0, brick_dims_[a] - 1);
    step[a] = d[a] > 0.0 ? 1 : (d[a] < 0.0 ? -1 : 0);
    const double face = (brick[a] + (step[a] > 0 ? 1 : 0)) * kBrick;
    t_next[a] = step[a] == 0 ? kNever : (face - from[a]) / d[a];
    t_delta[a] = step[a] == 0 ? kNever : kBrick / std::abs(d[a]);
  }

  double sum = 0.0;
  double t = t_in;
  while (t < t_out) {
    int axis = 0;
    t_next.minCoeff(&axis);
    const double t_leave = std::min(t_next[axis], t_out);
    if (brickOccupied(brick.x(), brick.y(), brick.z())) sum += sumSamples(from, d, t, t_leave, dt);
    t = t_leave;
    brick[axis] += step[axis];
    t_next[axis] += t_delta[axis];
    if (brick[axis] < 0 || brick[axis] >= brick_dims_[axis]) break;
  }
  return sum * dt;
}

double FluoroSimulator::sumSamples(const Vector3d& from, const Vector3d& d, double t0, double t1, double dt) const {
  double sum = 0.0;
  for (double n = std::ceil(t0 / dt); n * dt < t1; n += 1.0) sum += sample(from + (n * dt) * d);
  return sum;
}

// Trilinear interpolation at voxel coordinates p, clamped to the volume.
float FluoroSimulator::sample(const Vector3d& p) const {
  const Eigen::Vector3i& n = volume_.dims;
  int base[3];
  float f[3];
  for (int a = 0; a < 3; ++a) {
    const double x = std::clamp(p[a], 0.0, static_cast<double>(n[a] - 1));
    base[a] = std::min(static_cast<int>(x), n[a] - 2);
    f[a] = static_cast<float>(x - base[a]);
  }
  const size_t sx = 1;
  const size_t sy = static_cast<size_t>(n.x());
  const size_t sz = sy * n.y();
  const float* v = &volume_.data[volume_.index(base[0], base[1], base[2])];
  const auto lerp = [](float a, float b, float w) { return a + w * (b - a); };
  const float c00 = lerp(v[0], v[sx], f[0]);
  const float c10 = lerp(v[sy], v[sy + sx], f[0]);
  const float c01 = lerp(v[sz], v[sz + sx], f[0]);
  const float c11 = lerp(v[sz + sy], v[sz + sy + sx], f[0]);
  return lerp(lerp(c00, c10, f[1]), lerp(c01, c11, f[1]), f[2]);
}

// Beer-Lambert: expected quanta behind the contrast path and the soft tissue.
void FluoroSimulator::computeExpectedCounts(const CarmView& view) {
  const int width = view.detector.width;
  expected_counts_.assign(line_integrals_.size(), 0.0f);
  forEachRowInParallel(view.detector.height, [&](int row) {
    for (int col = 0; col < width; ++col) {
      const size_t i = static_cast<size_t>(row) * width + col;
      const double attenuation =
          params_.mu_contrast_per_mm * line_integrals_[i] + params_.mu_tissue_per_mm * background(view, col, row);
      expected_counts_[i] = static_cast<float>(params_.photons_per_pixel * std::exp(-attenuation));
    }
  });
  expected_counts_valid_ = true;
}

GreyImage FluoroSimulator::expose(const CarmView& view, std::uint64_t frame_index) {
  return render(view, &frame_index, nullptr);
}

GreyImage FluoroSimulator::expose(const CarmView& view, std::uint64_t frame_index, const InstrumentShape& instrument) {
  return render(view, &frame_index, &instrument);
}

GreyImage FluoroSimulator::exposeNoiseFree(const CarmView& view) { return render(view, nullptr, nullptr); }

std::vector<float> instrumentPathLengths(const CarmView& view, const InstrumentShape& instrument) {
  const int width = view.detector.width, height = view.detector.height;
  std::vector<float> length(static_cast<size_t>(width) * height, 0.0f);
  const double r = instrument.radius_mm;
  // Pixels per mm at a point's depth (the detector's coarser pitch, so the band is wide enough).
  const double px_per_mm_at_detector = 1.0 / std::min(view.detector.spacing_col_mm, view.detector.spacing_row_mm);
  for (size_t k = 0; k + 1 < instrument.shaft.size(); ++k) {
    const Eigen::Vector3d a = instrument.shaft[k], b = instrument.shaft[k + 1];
    const Eigen::Vector3d ab = b - a;
    const double len = ab.norm();
    if (len <= 0) continue;
    const Eigen::Vector3d axis = ab / len;
    const Eigen::Vector2d pa = view.project(a), pb = view.project(b);
    const double scale = view.angulation.sid_mm / std::min(view.depth(a), view.depth(b));
    const double band = r * scale * px_per_mm_at_detector + 2.0;
    const int c0 = std::max(0, static_cast<int>(std::floor(std::min(pa.x(), pb.x()) - band)));
    const int c1 = std::min(width - 1, static_cast<int>(std::ceil(std::max(pa.x(), pb.x()) + band)));
    const int r0 = std::max(0, static_cast<int>(std::floor(std::min(pa.y(), pb.y()) - band)));
    const int r1 = std::min(height - 1, static_cast<int>(std::ceil(std::max(pa.y(), pb.y()) + band)));
    for (int row = r0; row <= r1; ++row)
      for (int col = c0; col <= c1; ++col) {
        // The pixel's ray against the segment's axis: the closest approach, then the
        // chord of a cylinder of radius r cut at the ray's angle to the axis.
        const Eigen::Vector3d dir = (view.detectorPoint(col, row) - view.source).normalized();
        const Eigen::Vector3d w0 = view.source - a;
        const double bd = dir.dot(axis), d = dir.dot(w0), e = axis.dot(w0);
        const double denom = 1.0 - bd * bd;
        double s = denom > 1e-12 ? (e - bd * d) / denom : e;  // along the axis from a
        s = std::clamp(s, 0.0, len);
        const Eigen::Vector3d q = a + s * axis;
        const double t = (q - view.source).dot(dir);
        const double dist = (view.source + t * dir - q).norm();
        if (dist >= r) continue;
        const double sin_angle = std::max(std::sqrt(std::max(denom, 0.0)), 0.2);
        const double chord = std::min(2.0 * std::sqrt(r * r - dist * dist) / sin_angle, len + 2.0 * r);
        float& out = length[static_cast<size_t>(row) * width + col];
        out = std::max(out, static_cast<float>(chord));  // joints overlap: the longer, not the sum
      }
  }
  return length;
}

// frame_index == nullptr: the expected image.
GreyImage FluoroSimulator::render(const CarmView& view, const std::uint64_t* frame_index,
                                  const InstrumentShape* instrument) {
  lineIntegrals(view);
  if (!expected_counts_valid_) computeExpectedCounts(view);
  const std::vector<float> wire = instrument ? instrumentPathLengths(view, *instrument) : std::vector<float>();

  const int width = view.detector.width;
  const int height = view.detector.height;
  GreyImage image(width, height, params_.bits);
  const double max_value = image.maxValue();
  const double log_white =
      std::log(params_.photons_per_pixel) - params_.mu_tissue_per_mm * params_.tissue_mm * params_.white_tissue_fraction;
  const double log_black = log_white - params_.display_log_range;
  const double grey_per_log = max_value / params_.display_log_range;

  const double shutter_radius = params_.shutter_radius_frac * std::min(width, height) / 2.0;
  const bool shutter = params_.shutter_radius_frac > 0.0;
  const double cx = (width - 1) / 2.0;
  const double cy = (height - 1) / 2.0;
  const std::uint64_t frame_seed = frame_index ? mixSeed(params_.seed, *frame_index) : 0;

  forEachRowInParallel(height, [&](int row) {
    // One stream per row: the frame does not depend on how rows are split over threads.
    Rng rng(mixSeed(frame_seed, static_cast<std::uint64_t>(row)));
    const double dy = row - cy;
    for (int col = 0; col < width; ++col) {
      const double dx = col - cx;
      if (shutter && dx * dx + dy * dy > shutter_radius * shutter_radius) continue;  // stays 0
      const size_t i = static_cast<size_t>(row) * width + col;
      double quanta = expected_counts_[i];
      if (instrument && wire[i] > 0) quanta *= std::exp(-instrument->mu_per_mm * wire[i]);
      if (frame_index) quanta = noisyCount(rng, quanta, params_.electronic_noise);
      const double grey = (std::log(std::max(quanta, 1.0)) - log_black) * grey_per_log;
      image.pixels[i] = static_cast<std::uint16_t>(std::lround(std::clamp(grey, 0.0, max_value)));
    }
  });
  return image;
}

}  // namespace carmd::sim
