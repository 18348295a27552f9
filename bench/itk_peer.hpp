#pragma once
// Benchmark peer for the feature-based refinement (refine.hpp): ITK's classic
// intensity-based 2D/3D registration, after ITK's IntensityBased2D3DRegistration
// example. A ray-cast DRR of the contrast volume (itk::RayCastInterpolateImageFunction)
// is compared with the X-ray frame by normalized correlation
// (itk::NormalizedCorrelationImageToImageMetric, mean subtracted) and a rigid
// correction (itk::Euler3DTransform) is searched by itk::PowellOptimizer, coarse to
// fine. Built only where ITK is installed (CARMD_HAVE_ITK); no ITK type leaks out of
// this header.
#include <Eigen/Core>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/volume.hpp"

namespace carmd {

struct ItkPeerParams {
  // Pyramid levels. Level l (0 = finest) samples the DRR every finest_pitch_px * 2^l
  // detector pixels (the frame is box-averaged over each sample's block) and casts
  // rays through the volume bin-averaged by finest_volume_shrink * 2^l per axis.
  // Three levels (16, 8, 4 px; 4, 2, 1 mm voxels): the coarse ones widen the capture
  // range (two levels lost most 10-15 mm starts), the finest sets the accuracy.
  int levels = 3;
  // DRR sample pitch at the finest level, detector pixels. ITK's ray caster runs on one
  // thread and visits every voxel plane a ray crosses, so pitch and shrink set the time
  // (defaults: 512^2 frame, 256^3 volume -> ~11k rays through 128 planes, 4-10 s a case).
  int finest_pitch_px = 4;
  // Bin-averaging of the volume at the finest level: 2 turns the simulator's 0.5 mm
  // voxels into 1 mm, about the 4 px DRR pitch at the isocentre (0.9 mm).
  int finest_volume_shrink = 2;
  // One view sees a shift along the beam only as a ~0.13 %/mm change of magnification:
  // NC is nearly flat along it and Powell lets depth wander while trading it against
  // rotation (on 11 simulated cases 6 DoF ended 0.1-2 mm mTRE where 5 DoF ended
  // 0.07-0.6 mm, at 1.5-2.5x the time). Off, the correction's depth translation stays
  // at the initial pose's (5 DoF), the counterpart of refine's depth prior; on, ITK's
  // full 6-DoF Euler search.
  bool optimize_depth = false;
  // On the coarsest level, search the in-plane shift alone before the full correction
  // (as refine's translation_first).
  bool translation_first = true;
  int max_iterations = 6;        // Powell iterations (sweeps over all directions) per level
  int max_line_iterations = 20;  // Brent iterations per line search
  // Powell's initial bracketing step at the coarsest level, in scaled units (one unit
  // is rotation_unit_deg or translation_unit_mm); halved at each finer level.
  double step_length = 2.0;
  double step_tolerance = 0.02;   // line search ends within this (scaled units)
  double value_tolerance = 1e-5;  // relative change of the metric that ends a level
  double rotation_unit_deg = 1.0;    // one scaled Powell unit of rotation
  double translation_unit_mm = 1.0;  // one scaled Powell unit of translation
  // The DRR is cast only over the detector rectangle that the volume's non-zero
  // content covers at the initial pose, grown by this margin (mm on the detector),
  // intersected with the collimated (non-shutter) field.
  double roi_margin_mm = 12.0;
  // Optional: remove the frame's smooth background (soft tissue, bone) before
  // correlating, minus its Gaussian blur of this sigma (mm on the detector). Off by
  // default: at 10 mm it lost 5 of 12 simulated cases that the raw frame registers.
  double background_sigma_mm = 0.0;
  // Search box of the correction, per Euler angle and per translation component: the
  // cost is NC's worst value (+1) outside it.
  double max_rotation_deg = 20.0;
  double max_translation_mm = 40.0;
};

struct ItkPeerResult {
  Eigen::Matrix4d pose = Eigen::Matrix4d::Identity();  // model -> patient (LPS)
  double seconds = 0;
  int iterations = 0;          // Powell iterations, all levels
  int metric_evaluations = 0;  // DRR + NC evaluations, all levels
  double metric = 0;           // ITK's NC at the end of the finest level: -1 is a perfect match
  bool converged = false;      // the finest level stopped on value_tolerance, not on max_iterations
  int rays_finest = 0;         // DRR samples per evaluation at the finest level
  std::string reason;          // the optimizer's stop conditions per level, or the error
};

// Registers `volume` (voxel values proportional to attenuation, e.g. contrast
// fraction; placed in patient space by the pose, identity = the volume's own
// origin/direction) to `frame`, a log-compressed fluoroscopy frame as the C-arm's
// video shows it (dark = attenuating), seen through `view`. Starting from
// initial_pose, returns the pose that maximises the correlation; on an ITK error the
// initial pose with converged = false and the error in `reason`.
ItkPeerResult itkIntensityRegister(const Volume& volume, const CarmView& view, const GreyImage& frame,
                                   const Eigen::Matrix4d& initial_pose, const ItkPeerParams& params = {});

// The DRR exactly as the peer casts it (for tests and inspection): sample (i, j) is
// the ray integral (value x mm) from the source to detector position
// (first_col + i * pitch_px, first_row + j * pitch_px), pixel coordinates as in
// CarmView::project, through the volume placed by `pose`.
struct ItkDrr {
  double first_col = 0, first_row = 0;
  int pitch_px = 1;
  int cols = 0, rows = 0;
  std::vector<float> values;  // row-major, cols x rows
  float at(int i, int j) const { return values[static_cast<size_t>(j) * cols + i]; }
};
ItkDrr itkRenderDrr(const Volume& volume, const CarmView& view, const Eigen::Matrix4d& pose, double first_col,
                    double first_row, int cols, int rows, int pitch_px = 1);

}  // namespace carmd
