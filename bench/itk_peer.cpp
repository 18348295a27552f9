#include "bench/itk_peer.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <deque>
#include <exception>
#include <limits>
#include <numbers>
#include <sstream>
#include <stdexcept>
#include <utility>
#include <vector>

#include <itkAffineTransform.h>
#include <itkBinShrinkImageFilter.h>
#include <itkCompositeTransform.h>
#include <itkEuler3DTransform.h>
#include <itkImage.h>
#include <itkImageMaskSpatialObject.h>
#include <itkNormalizedCorrelationImageToImageMetric.h>
#include <itkPowellOptimizer.h>
#include <itkRayCastInterpolateImageFunction.h>
#include <itkSingleValuedCostFunction.h>

namespace carmd {
namespace {

using VolumeImage = itk::Image<float, 3>;
using FixedImage = itk::Image<float, 3>;  // one slice: the detector, in the camera frame
using MaskImage = itk::Image<unsigned char, 3>;
using MaskObject = itk::ImageMaskSpatialObject<3>;
using Composite = itk::CompositeTransform<double, 3>;
using Euler = itk::Euler3DTransform<double>;
using Affine = itk::AffineTransform<double, 3>;
using RayCaster = itk::RayCastInterpolateImageFunction<VolumeImage, double>;
using NcMetric = itk::NormalizedCorrelationImageToImageMetric<FixedImage, VolumeImage>;

// The cost Powell sees: ITK's NC metric over the active parameters of the Euler
// correction (all six, or five with the depth translation frozen at its start value),
// counting how often it is asked for a value (one DRR each).
class ActiveParameterCost : public itk::SingleValuedCostFunction {
 public:
  using Self = ActiveParameterCost;
  using Superclass = itk::SingleValuedCostFunction;
  using Pointer = itk::SmartPointer<Self>;
  using ConstPointer = itk::SmartPointer<const Self>;
  itkNewMacro(Self)  // expands to complete member definitions: no semicolon under -Wpedantic

  void configure(const NcMetric* metric, const ParametersType& full, std::vector<unsigned> active) {
    metric_ = metric;
    full_ = full;
    active_ = std::move(active);
  }
  ParametersType activeOf(const ParametersType& full) const {
    ParametersType p(static_cast<unsigned>(active_.size()));
    for (unsigned i = 0; i < active_.size(); ++i) p[i] = full[active_[i]];
    return p;
  }
  ParametersType fullOf(const ParametersType& p) const {
    ParametersType full = full_;
    for (unsigned i = 0; i < active_.size(); ++i) full[active_[i]] = p[i];
    return full;
  }
  unsigned int GetNumberOfParameters() const override { return static_cast<unsigned>(active_.size()); }
  MeasureType GetValue(const ParametersType& p) const override {
    ++evaluations;
    const ParametersType full = fullOf(p);
    // Powell's line bracketing is unbounded: beyond the search box the cost is NC's
    // worst value, so a line search cannot run off into a far, spurious optimum.
    for (unsigned a = 0; a < 3; ++a)
      if (std::abs(full[a]) > max_angle_rad_ || std::abs(full[a + 3]) > max_shift_mm_) return 1.0;
    return metric_->GetValue(full);
  }
  void setBounds(double max_angle_rad, double max_shift_mm) {
    max_angle_rad_ = max_angle_rad;
    max_shift_mm_ = max_shift_mm;
  }
  void GetDerivative(const ParametersType&, DerivativeType&) const override {
    itkExceptionMacro(<< "the ray-cast NC metric has no analytic derivative: use a derivative-free optimizer");
  }
  mutable int evaluations = 0;

 protected:
  ActiveParameterCost() = default;
  ~ActiveParameterCost() override = default;

 private:
  const NcMetric* metric_ = nullptr;
  double max_angle_rad_ = std::numeric_limits<double>::infinity();
  double max_shift_mm_ = std::numeric_limits<double>::infinity();
  ParametersType full_;
  std::vector<unsigned> active_;
};

// The fixed space is a camera frame: origin at the source, axes (u, v, -beam). It is
// a proper frame (u x v = -beam), the detector is the plane z = -SID with the pixel
// grid axis-aligned, so the fixed image needs no direction matrix, and the Euler
// correction's translation reads as (along u, along v, towards the source).
struct CameraFrame {
  Eigen::Matrix4d patient_from_camera = Eigen::Matrix4d::Identity();

  explicit CameraFrame(const CarmView& view) {
    patient_from_camera.block<3, 1>(0, 0) = view.u;
    patient_from_camera.block<3, 1>(0, 1) = view.v;
    patient_from_camera.block<3, 1>(0, 2) = -view.beam;
    patient_from_camera.block<3, 1>(0, 3) = view.source;
  }
  Eigen::Matrix4d cameraFromPatient() const { return patient_from_camera.inverse(); }
};

// itk::RayCastInterpolateImageFunction ignores the image direction (its ray helper
// works from origin and spacing alone), so the ITK volume lives in its own
// axis-aligned frame A: a = D'^T (m - o') for model point m. A volume whose direction
// is a reflection is stored with k reversed, which makes D' proper.
struct ItkVolume {
  VolumeImage::Pointer image;
  Eigen::Matrix4d a_from_model = Eigen::Matrix4d::Identity();
  Eigen::Vector3d centroid_model = Eigen::Vector3d::Zero();  // value-weighted
  std::vector<Eigen::Vector3d> content_corners_model;        // box of the non-zero voxels
};

void validateVolume(const Volume& v) {
  for (int a = 0; a < 3; ++a) {
    if (v.dims[a] < 2) throw std::invalid_argument("volume dims[" + std::to_string(a) + "] < 2");
    if (!(v.spacing[a] > 0.0) || !std::isfinite(v.spacing[a]))
      throw std::invalid_argument("volume spacing[" + std::to_string(a) + "] not finite and > 0");
  }
  if (v.data.size() != static_cast<size_t>(v.dims.prod())) throw std::invalid_argument("volume data size != dims");
  if ((v.direction.transpose() * v.direction - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() > 1e-6)
    throw std::invalid_argument("volume direction not orthonormal");
}

ItkVolume toItk(const Volume& v) {
  validateVolume(v);
  const bool flip = v.direction.determinant() < 0.0;
  const int nx = v.dims.x(), ny = v.dims.y(), nz = v.dims.z();

  ItkVolume out;
  out.image = VolumeImage::New();
  VolumeImage::RegionType region;
  region.SetSize({static_cast<itk::SizeValueType>(nx), static_cast<itk::SizeValueType>(ny),
                  static_cast<itk::SizeValueType>(nz)});
  out.image->SetRegions(region);
  VolumeImage::SpacingType spacing;
  for (int a = 0; a < 3; ++a) spacing[a] = v.spacing[a];
  out.image->SetSpacing(spacing);
  out.image->Allocate();
  float* dst = out.image->GetBufferPointer();

  Eigen::Vector3i lo(nx, ny, nz), hi(-1, -1, -1);
  Eigen::Vector3d weighted = Eigen::Vector3d::Zero();
  double mass = 0.0;
  for (int k = 0; k < nz; ++k) {
    const int kk = flip ? nz - 1 - k : k;
    for (int j = 0; j < ny; ++j) {
      const float* src = &v.data[v.index(0, j, k)];
      float* row = dst + (static_cast<size_t>(kk) * ny + j) * nx;
      for (int i = 0; i < nx; ++i) {
        row[i] = src[i];
        if (src[i] != 0.0f) {
          lo = lo.cwiseMin(Eigen::Vector3i(i, j, k));
          hi = hi.cwiseMax(Eigen::Vector3i(i, j, k));
          weighted += static_cast<double>(src[i]) * Eigen::Vector3d(i, j, k);
          mass += src[i];
        }
      }
    }
  }
  if (hi.x() < 0 || !(mass > 0.0)) throw std::invalid_argument("volume has no positive content");
  out.centroid_model = v.voxelToPatient(weighted / mass);
  for (int c = 0; c < 8; ++c) {
    const Eigen::Vector3d ijk((c & 1) ? hi.x() + 0.5 : lo.x() - 0.5, (c & 2) ? hi.y() + 0.5 : lo.y() - 0.5,
                              (c & 4) ? hi.z() + 0.5 : lo.z() - 0.5);
    out.content_corners_model.push_back(v.voxelToPatient(ijk));
  }

  Eigen::Matrix3d d = v.direction;
  Eigen::Vector3d o = v.origin;
  if (flip) {
    o += (nz - 1) * v.spacing.z() * d.col(2);
    d.col(2) = -d.col(2);
  }
  out.a_from_model.topLeftCorner<3, 3>() = d.transpose();
  out.a_from_model.topRightCorner<3, 1>() = -d.transpose() * o;
  return out;
}

Affine::Pointer toAffine(const Eigen::Matrix4d& m) {
  Affine::Pointer t = Affine::New();
  Affine::MatrixType matrix;
  Affine::OutputVectorType offset;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) matrix(r, c) = m(r, c);
    offset[r] = m(r, 3);
  }
  t->SetMatrix(matrix);
  t->SetOffset(offset);
  return t;
}

Eigen::Matrix4d toEigen(const Euler& e) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) m(r, c) = e.GetMatrix()(r, c);
    m(r, 3) = e.GetOffset()[r];
  }
  return m;
}

// One slice of cols x rows samples; sample (i, j) sits on detector position
// (first_col + i * pitch, first_row + j * pitch), at z = -SID in the camera frame.
FixedImage::Pointer makeFixedImage(const CarmView& view, double first_col, double first_row, int cols, int rows,
                                   int pitch) {
  const Detector& d = view.detector;
  FixedImage::Pointer image = FixedImage::New();
  FixedImage::RegionType region;
  region.SetSize({static_cast<itk::SizeValueType>(cols), static_cast<itk::SizeValueType>(rows), 1});
  image->SetRegions(region);
  FixedImage::SpacingType spacing;
  spacing[0] = pitch * d.spacing_col_mm;
  spacing[1] = pitch * d.spacing_row_mm;
  spacing[2] = 1.0;
  image->SetSpacing(spacing);
  FixedImage::PointType origin;
  origin[0] = (first_col - d.cx) * d.spacing_col_mm;
  origin[1] = (first_row - d.cy) * d.spacing_row_mm;
  origin[2] = -view.angulation.sid_mm;
  image->SetOrigin(origin);
  image->Allocate();
  image->FillBuffer(0.0f);
  return image;
}

// The transform the metric and the ray caster share: camera point x -> frame A point
// M(E(x)), E the Euler correction being optimized, M fixed by the initial pose.
struct PeerTransform {
  Composite::Pointer composite;
  Euler::Pointer correction;
};

PeerTransform makeTransform(const ItkVolume& vol, const CameraFrame& camera, const Eigen::Matrix4d& initial_pose) {
  PeerTransform t;
  const Eigen::Matrix4d m = vol.a_from_model * initial_pose.inverse() * camera.patient_from_camera;
  t.correction = Euler::New();
  Euler::InputPointType center;
  const Eigen::Vector4d c_patient = initial_pose * vol.centroid_model.homogeneous();
  const Eigen::Vector4d c_camera = camera.cameraFromPatient() * c_patient;
  for (int a = 0; a < 3; ++a) center[a] = c_camera[a];
  t.correction->SetCenter(center);  // rotate about the vessels, not about the source
  t.composite = Composite::New();
  t.composite->AddTransform(toAffine(m));  // applied second
  t.composite->AddTransform(t.correction);  // applied first
  t.composite->SetOnlyMostRecentTransformToOptimizeOn();
  return t;
}

RayCaster::Pointer makeRayCaster(const VolumeImage* image, const PeerTransform& t) {
  RayCaster::Pointer caster = RayCaster::New();
  caster->SetInputImage(image);
  caster->SetTransform(t.composite);
  RayCaster::InputPointType focal;
  focal.Fill(0.0);  // the source is the camera frame's origin
  caster->SetFocalPoint(focal);
  caster->SetThreshold(0.0);
  return caster;
}

// Pixels of the circular (or any) shutter: zeros connected to the image border. A
// saturated vessel inside the field is also 0 but not connected, so it stays in.
std::vector<std::uint8_t> fieldMask(const GreyImage& frame) {
  const int w = frame.width, h = frame.height;
  std::vector<std::uint8_t> field(static_cast<size_t>(w) * h, 1);
  std::deque<std::pair<int, int>> queue;
  const auto seed = [&](int c, int r) {
    const size_t i = static_cast<size_t>(r) * w + c;
    if (field[i] && frame.pixels[i] == 0) {
      field[i] = 0;
      queue.emplace_back(c, r);
    }
  };
  for (int c = 0; c < w; ++c) {
    seed(c, 0);
    seed(c, h - 1);
  }
  for (int r = 0; r < h; ++r) {
    seed(0, r);
    seed(w - 1, r);
  }
  while (!queue.empty()) {
    const auto [c, r] = queue.front();
    queue.pop_front();
    if (c > 0) seed(c - 1, r);
    if (c + 1 < w) seed(c + 1, r);
    if (r > 0) seed(c, r - 1);
    if (r + 1 < h) seed(c, r + 1);
  }
  return field;
}

struct Roi {
  int col0 = 0, row0 = 0, col1 = -1, row1 = -1;  // inclusive pixel bounds
};

Roi contentRoi(const ItkVolume& vol, const CarmView& view, const Eigen::Matrix4d& pose,
               const std::vector<std::uint8_t>& field, double margin_mm) {
  const Detector& d = view.detector;
  double cmin = std::numeric_limits<double>::infinity(), rmin = cmin;
  double cmax = -cmin, rmax = -cmin;
  for (const Eigen::Vector3d& m : vol.content_corners_model) {
    const Eigen::Vector3d p = (pose * m.homogeneous()).head<3>();
    if (view.depth(p) <= 1.0) throw std::invalid_argument("volume reaches behind the X-ray source");
    const Eigen::Vector2d px = view.project(p);
    cmin = std::min(cmin, px.x());
    cmax = std::max(cmax, px.x());
    rmin = std::min(rmin, px.y());
    rmax = std::max(rmax, px.y());
  }
  const double mc = margin_mm / d.spacing_col_mm, mr = margin_mm / d.spacing_row_mm;
  Roi roi;
  roi.col0 = static_cast<int>(std::max(0.0, std::floor(cmin - mc)));
  roi.row0 = static_cast<int>(std::max(0.0, std::floor(rmin - mr)));
  roi.col1 = static_cast<int>(std::min(d.width - 1.0, std::ceil(cmax + mc)));
  roi.row1 = static_cast<int>(std::min(d.height - 1.0, std::ceil(rmax + mr)));
  // Shrink to the collimated field's bounding box.
  int fc0 = d.width, fr0 = d.height, fc1 = -1, fr1 = -1;
  for (int r = 0; r < d.height; ++r)
    for (int c = 0; c < d.width; ++c)
      if (field[static_cast<size_t>(r) * d.width + c]) {
        fc0 = std::min(fc0, c);
        fc1 = std::max(fc1, c);
        fr0 = std::min(fr0, r);
        fr1 = std::max(fr1, r);
      }
  roi.col0 = std::max(roi.col0, fc0);
  roi.row0 = std::max(roi.row0, fr0);
  roi.col1 = std::min(roi.col1, fc1);
  roi.row1 = std::min(roi.row1, fr1);
  if (roi.col1 < roi.col0 || roi.row1 < roi.row0) throw std::invalid_argument("volume does not project into the field");
  return roi;
}

// Subtracts the mask-normalized Gaussian blur (sigma in samples) from the in-field
// samples: the smooth soft-tissue and bone background has no counterpart in the
// contrast DRR, and at coarse pitches its variance would rival the vessels' in the NC.
void subtractBackground(float* values, const unsigned char* inside, int cols, int rows, double sigma) {
  if (!(sigma > 0.0)) return;
  const int radius = static_cast<int>(std::ceil(3.0 * sigma));
  std::vector<double> kernel(static_cast<size_t>(2 * radius + 1));
  for (int k = -radius; k <= radius; ++k) kernel[static_cast<size_t>(k + radius)] = std::exp(-0.5 * k * k / (sigma * sigma));
  const size_t n = static_cast<size_t>(cols) * rows;
  std::vector<double> v(n), w(n), tv(n), tw(n);
  for (size_t i = 0; i < n; ++i) {
    w[i] = inside[i] ? 1.0 : 0.0;
    v[i] = inside[i] ? values[i] : 0.0;
  }
  const auto blur = [&](const std::vector<double>& in, std::vector<double>& out, bool along_rows) {
    for (int j = 0; j < rows; ++j)
      for (int i = 0; i < cols; ++i) {
        double acc = 0.0;
        for (int k = -radius; k <= radius; ++k) {
          const int ii = along_rows ? i + k : i, jj = along_rows ? j : j + k;
          if (ii < 0 || jj < 0 || ii >= cols || jj >= rows) continue;
          acc += kernel[static_cast<size_t>(k + radius)] * in[static_cast<size_t>(jj) * cols + ii];
        }
        out[static_cast<size_t>(j) * cols + i] = acc;
      }
  };
  blur(v, tv, true);
  blur(tv, v, false);
  blur(w, tw, true);
  blur(tw, w, false);
  for (size_t i = 0; i < n; ++i)
    if (inside[i] && w[i] > 1e-9) values[i] -= static_cast<float>(v[i] / w[i]);
}

// One pyramid level's fixed image: the frame turned into attenuation (max - grey:
// the video is already log-compressed, grey = a - b * (mu L + tissue), so this is
// affine in the line integral the DRR computes; the mean-subtracted NC ignores a and
// b) and box-averaged over pitch x pitch blocks. A block touching the shutter is
// masked out.
struct FixedLevel {
  FixedImage::Pointer image;
  MaskObject::Pointer mask;  // null when every block is inside the field
  int samples = 0;
};

FixedLevel makeFixedLevel(const CarmView& view, const GreyImage& frame, const std::vector<std::uint8_t>& field,
                          const Roi& roi, int pitch, double background_sigma_mm) {
  const int cols = (roi.col1 - roi.col0 + 1) / pitch, rows = (roi.row1 - roi.row0 + 1) / pitch;
  if (cols < 4 || rows < 4) throw std::invalid_argument("region of interest too small for the DRR pitch");
  // The sample sits at the centre of its block.
  const double half = (pitch - 1) / 2.0;
  FixedLevel level;
  level.image = makeFixedImage(view, roi.col0 + half, roi.row0 + half, cols, rows, pitch);
  MaskImage::Pointer mask = MaskImage::New();
  mask->CopyInformation(level.image);
  mask->SetRegions(level.image->GetLargestPossibleRegion());
  mask->Allocate();
  float* values = level.image->GetBufferPointer();
  unsigned char* inside = mask->GetBufferPointer();
  const double max_value = frame.maxValue();
  bool all_inside = true;
  for (int j = 0; j < rows; ++j) {
    for (int i = 0; i < cols; ++i) {
      double sum = 0.0;
      bool in_field = true;
      for (int r = roi.row0 + j * pitch; r < roi.row0 + (j + 1) * pitch; ++r) {
        for (int c = roi.col0 + i * pitch; c < roi.col0 + (i + 1) * pitch; ++c) {
          const size_t p = static_cast<size_t>(r) * frame.width + c;
          in_field = in_field && field[p];
          sum += max_value - frame.pixels[p];
        }
      }
      const size_t s = static_cast<size_t>(j) * cols + i;
      values[s] = static_cast<float>(sum / (pitch * pitch));
      inside[s] = in_field ? 1 : 0;
      all_inside = all_inside && in_field;
      level.samples += in_field ? 1 : 0;
    }
  }
  if (level.samples < 16) throw std::invalid_argument("fewer than 16 DRR samples inside the field");
  subtractBackground(values, inside, cols, rows, background_sigma_mm / (pitch * view.detector.spacing_col_mm));
  if (!all_inside) {
    level.mask = MaskObject::New();
    level.mask->SetImage(mask);
    level.mask->Update();
  }
  return level;
}

}  // namespace

ItkPeerResult itkIntensityRegister(const Volume& volume, const CarmView& view, const GreyImage& frame,
                                   const Eigen::Matrix4d& initial_pose, const ItkPeerParams& params) {
  const auto t0 = std::chrono::steady_clock::now();
  ItkPeerResult result;
  result.pose = initial_pose;
  std::ostringstream reason;
  try {
    if (!initial_pose.allFinite()) throw std::invalid_argument("initial pose has NaN/inf");
    if (frame.width != view.detector.width || frame.height != view.detector.height ||
        frame.pixels.size() != static_cast<size_t>(frame.width) * frame.height)
      throw std::invalid_argument("frame size does not match the view's detector");
    if (params.levels < 1 || params.finest_pitch_px < 1 || params.finest_volume_shrink < 1 || params.max_iterations < 1 ||
        params.max_line_iterations < 1 || !(params.rotation_unit_deg > 0) || !(params.translation_unit_mm > 0))
      throw std::invalid_argument("ItkPeerParams out of range");

    const ItkVolume vol = toItk(volume);
    const CameraFrame camera(view);
    const std::vector<std::uint8_t> field = fieldMask(frame);
    const Roi roi = contentRoi(vol, view, initial_pose, field, params.roi_margin_mm);
    const PeerTransform transform = makeTransform(vol, camera, initial_pose);

    // Powell divides each direction by its scale: one scaled unit moves a rotation by
    // rotation_unit_deg and a translation by translation_unit_mm.
    itk::PowellOptimizer::ScalesType scales(6);
    for (int a = 0; a < 3; ++a) {
      scales[a] = 1.0 / (params.rotation_unit_deg * std::numbers::pi / 180.0);
      scales[a + 3] = 1.0 / params.translation_unit_mm;
    }
    Euler::ParametersType position = transform.correction->GetParameters();  // zero: the initial pose
    // Euler parameters: angles about u, v, -beam, then shifts along u, v, -beam (depth).
    std::vector<unsigned> active = {0, 1, 2, 3, 4};
    if (params.optimize_depth) active.push_back(5);

    for (int level = params.levels - 1; level >= 0; --level) {
      const int factor = 1 << level;
      const int pitch = params.finest_pitch_px * factor;
      const int shrink_factor = params.finest_volume_shrink * factor;
      VolumeImage::Pointer moving = vol.image;
      // Bin-average the volume to the level's resolution (ITK keeps the physical frame).
      const auto size = vol.image->GetLargestPossibleRegion().GetSize();
      if (shrink_factor > 1 &&
          std::min({size[0], size[1], size[2]}) >= static_cast<itk::SizeValueType>(4 * shrink_factor)) {
        using Shrink = itk::BinShrinkImageFilter<VolumeImage, VolumeImage>;
        Shrink::Pointer shrink = Shrink::New();
        shrink->SetInput(vol.image);
        shrink->SetShrinkFactors(static_cast<unsigned int>(shrink_factor));
        shrink->Update();
        moving = shrink->GetOutput();
      }
      const FixedLevel fixed = makeFixedLevel(view, frame, field, roi, pitch, params.background_sigma_mm);
      if (level == 0) result.rays_finest = fixed.samples;

      NcMetric::Pointer metric = NcMetric::New();
      metric->SetFixedImage(fixed.image);
      metric->SetMovingImage(moving);
      metric->SetTransform(transform.composite);
      metric->SetInterpolator(makeRayCaster(moving, transform));
      metric->SetFixedImageRegion(fixed.image->GetBufferedRegion());
      if (fixed.mask) metric->SetFixedImageMask(fixed.mask);
      metric->SetSubtractMean(true);  // the frame carries an offset (tissue, display window)
      metric->ComputeGradientOff();   // Powell needs no gradient; ITK would smooth the whole volume for it
      metric->Initialize();

      // One Powell run over a subset of the Euler parameters, from `position`.
      int level_evaluations = 0;
      const auto powell = [&](const std::vector<unsigned>& subset) {
        ActiveParameterCost::Pointer cost = ActiveParameterCost::New();
        cost->configure(metric, position, subset);
        cost->setBounds(params.max_rotation_deg * std::numbers::pi / 180.0, params.max_translation_mm);
        itk::PowellOptimizer::ScalesType subset_scales(static_cast<unsigned>(subset.size()));
        for (unsigned i = 0; i < subset.size(); ++i) subset_scales[i] = scales[subset[i]];

        itk::PowellOptimizer::Pointer optimizer = itk::PowellOptimizer::New();
        optimizer->SetCostFunction(cost);
        optimizer->SetMaximize(false);  // ITK's NC is -correlation
        optimizer->SetScales(subset_scales);
        optimizer->SetInitialPosition(cost->activeOf(position));
        optimizer->SetStepLength(params.step_length / (1 << (params.levels - 1 - level)));
        optimizer->SetStepTolerance(params.step_tolerance);
        optimizer->SetValueTolerance(params.value_tolerance);
        optimizer->SetMaximumIteration(static_cast<unsigned>(params.max_iterations));
        optimizer->SetMaximumLineIteration(static_cast<unsigned>(params.max_line_iterations));
        optimizer->StartOptimization();

        position = cost->fullOf(optimizer->GetCurrentPosition());
        const int iterations = static_cast<int>(optimizer->GetCurrentIteration());
        result.iterations += std::min(iterations, params.max_iterations);
        result.metric_evaluations += cost->evaluations;
        level_evaluations += cost->evaluations;
        result.metric = optimizer->GetCurrentCost();
        result.converged = iterations <= params.max_iterations;
        return optimizer->GetStopConditionDescription();
      };
      // The shift across the beam first, on the coarsest level: a start error is
      // mostly a shift, and a 2-D search cannot trade it against rotation.
      if (params.translation_first && level == params.levels - 1) powell({3, 4});
      const std::string stop = powell(active);
      reason << "level " << level << " (" << pitch << " px, volume /" << shrink_factor << ", " << fixed.samples
             << " rays, " << level_evaluations << " evaluations): " << stop << "; ";
    }

    transform.correction->SetParameters(position);
    const Eigen::Matrix4d e = toEigen(*transform.correction);
    result.pose = camera.patient_from_camera * e.inverse() * camera.cameraFromPatient() * initial_pose;
    if (!result.pose.allFinite()) {
      result.pose = initial_pose;
      result.converged = false;
      reason << "non-finite result pose";
    }
  } catch (const itk::ExceptionObject& e) {
    result.pose = initial_pose;
    result.converged = false;
    reason << "ITK: " << e.GetDescription();
  } catch (const std::exception& e) {
    result.pose = initial_pose;
    result.converged = false;
    reason << e.what();
  }
  result.reason = reason.str();
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

ItkDrr itkRenderDrr(const Volume& volume, const CarmView& view, const Eigen::Matrix4d& pose, double first_col,
                    double first_row, int cols, int rows, int pitch_px) {
  if (cols < 1 || rows < 1 || pitch_px < 1) throw std::invalid_argument("itkRenderDrr: empty sample grid");
  const ItkVolume vol = toItk(volume);
  const CameraFrame camera(view);
  const PeerTransform transform = makeTransform(vol, camera, pose);
  const RayCaster::Pointer caster = makeRayCaster(vol.image, transform);
  const FixedImage::Pointer grid = makeFixedImage(view, first_col, first_row, cols, rows, pitch_px);

  ItkDrr drr;
  drr.first_col = first_col;
  drr.first_row = first_row;
  drr.pitch_px = pitch_px;
  drr.cols = cols;
  drr.rows = rows;
  drr.values.resize(static_cast<size_t>(cols) * rows);
  // The same mapping the metric applies: camera point -> frame A -> ray integral.
  for (int j = 0; j < rows; ++j) {
    for (int i = 0; i < cols; ++i) {
      FixedImage::IndexType index = {{i, j, 0}};
      FixedImage::PointType x;
      grid->TransformIndexToPhysicalPoint(index, x);
      drr.values[static_cast<size_t>(j) * cols + i] =
          static_cast<float>(caster->Evaluate(transform.composite->TransformPoint(x)));
    }
  }
  return drr;
}

}  // namespace carmd
