#pragma once
// Synthetic fluoroscopy: X-ray frames of a contrast volume seen through a CarmView,
// over a smooth soft-tissue background, with quantum (Poisson) and electronic noise,
// log-compressed to grey values the way a C-arm's video output looks.
#include <cstdint>
#include <vector>

#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/volume.hpp"

namespace carmd::sim {

struct FluoroParams {
  int bits = 8;                       // output grey levels: 8..16
  double mu_contrast_per_mm = 0.3;    // attenuation of fully opacified vessel (iodine)
  double photons_per_pixel = 4000;    // unattenuated quanta per pixel
  double electronic_noise = 3.0;      // photons, standard deviation
  double shutter_radius_frac = 0.95;  // of min(w, h) / 2; <= 0 disables the circular shutter
  double tissue_mm = 160;             // mean water-equivalent patient thickness
  double mu_tissue_per_mm = 0.012;
  // Log display window: white is tissue at this fraction of tissue_mm, black is
  // display_log_range e-folds darker, so the background sits near mid-grey.
  double white_tissue_fraction = 0.4;
  double display_log_range = 3.0;
  std::uint64_t seed = 11;  // noise and background shape
};

// An instrument in the beam (a catheter, a guidewire): a tube of the given radius
// along the shaft polyline (LPS mm, entry first, tip last), far more opaque than
// iodine. Drawn over the cached contrast image, so a moving one costs little.
struct InstrumentShape {
  std::vector<Eigen::Vector3d> shaft;
  double radius_mm = 0.4;  // a microcatheter's (0.8 mm, 2.4 F)
  double mu_per_mm = 3.0;  // radio-opaque: ten times fully opacified contrast
};

// Per pixel (row-major): the path length in mm of the pixel's ray through the
// instrument's tube (zero almost everywhere).
std::vector<float> instrumentPathLengths(const carmd::CarmView& view, const InstrumentShape& instrument);

// Not thread-safe: it caches per-view results. One instance per rendering thread.
class FluoroSimulator {
 public:
  // `contrast` holds the contrast fraction per voxel (e.g. from voxelize); it is kept
  // by value, so pass an rvalue to avoid the copy. Throws std::invalid_argument naming
  // the field for bad params or an inconsistent volume.
  FluoroSimulator(carmd::Volume contrast, FluoroParams params);

  // Per pixel (row-major, detector width x height): contrast path length in mm, the
  // integral of the (trilinear) volume value along the ray from the source to the pixel
  // centre. Recomputed only when the view's P or detector changes; the reference stays
  // valid until the next call with another view.
  const std::vector<float>& lineIntegrals(const carmd::CarmView& view);

  // Water-equivalent soft-tissue thickness in mm at a pixel: smooth, deterministic in
  // FluoroParams::seed, defined in detector coordinates (it does not move with the view).
  double background(const carmd::CarmView& view, int col, int row) const;

  // Frame `frame_index`: the same index always gives the same image, another index
  // gives independent noise.
  carmd::GreyImage expose(const carmd::CarmView& view, std::uint64_t frame_index);
  // The same with an instrument in the beam.
  carmd::GreyImage expose(const carmd::CarmView& view, std::uint64_t frame_index, const InstrumentShape& instrument);
  // The expected image: no quantum or electronic noise.
  carmd::GreyImage exposeNoiseFree(const carmd::CarmView& view);

  const FluoroParams& params() const { return params_; }

 private:
  struct TissueBlob {
    double x, y;   // centre, fractions of the detector width / height
    double sigma;  // fraction of the detector size
    double amplitude;
  };

  void buildBricks();
  void buildBackground();
  bool sameView(const carmd::CarmView& view) const;
  void computeLineIntegrals(const carmd::CarmView& view);
  void computeExpectedCounts(const carmd::CarmView& view);
  double integrateRay(const Eigen::Vector3d& from_voxel, const Eigen::Vector3d& to_voxel) const;
  double sumSamples(const Eigen::Vector3d& from_voxel, const Eigen::Vector3d& direction, double t0, double t1,
                    double dt) const;
  float sample(const Eigen::Vector3d& p) const;
  bool brickOccupied(int bi, int bj, int bk) const;
  carmd::GreyImage render(const carmd::CarmView& view, const std::uint64_t* frame_index,
                          const InstrumentShape* instrument);

  carmd::Volume volume_;
  FluoroParams params_;

  // Occupancy of 8^3-voxel bricks (with a one-voxel halo): rays skip empty bricks.
  Eigen::Vector3i brick_dims_ = Eigen::Vector3i::Zero();
  std::vector<std::uint8_t> brick_occupied_;

  std::vector<TissueBlob> tissue_blobs_;
  double spine_x_ = 0.5;  // centre of the vertical spine band, fraction of the width

  // Cached per view: line integrals, then expected photon counts per pixel.
  bool have_view_ = false;
  carmd::Matrix34d cached_P_ = carmd::Matrix34d::Zero();
  carmd::Detector cached_detector_;
  std::vector<float> line_integrals_;
  std::vector<float> expected_counts_;
  bool expected_counts_valid_ = false;
};

}  // namespace carmd::sim
