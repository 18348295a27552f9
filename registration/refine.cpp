#include "registration/refine.hpp"

#include <ceres/ceres.h>
#include <ceres/cubic_interpolation.h>
#include <ceres/rotation.h>

#include <opencv2/imgproc.hpp>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <memory>
#include <numbers>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

namespace carmd {
namespace {

using Grid = ceres::Grid2D<double, 1>;
using Interpolator = ceres::BiCubicInterpolator<Grid>;

// One pyramid level's padded distance map (FeatureMaps::padded, built once per
// frame), interpolated bicubically; it references the frame's data.
struct PaddedMap {
  PaddedMap(const FeatureMaps& maps, size_t level)
      : rows(maps.distance[level].rows),
        cols(maps.distance[level].cols),
        pad(maps.pad_px),
        scale(maps.scale[level]),
        pad_slope(maps.pad_slope),
        grid(std::make_unique<Grid>(maps.padded[level].ptr<double>(), 0, rows + 2 * pad, 0, cols + 2 * pad)),
        interpolator(std::make_unique<Interpolator>(*grid)) {}
  PaddedMap(const PaddedMap&) = delete;  // the grid points into the frame's maps
  PaddedMap& operator=(const PaddedMap&) = delete;

  int rows, cols, pad;
  double scale;      // level px per full-res px
  double pad_slope;  // also applied beyond the padded grid, where the grid clamps
  std::unique_ptr<Grid> grid;
  std::unique_ptr<Interpolator> interpolator;

  // Distance (level px) at a full-res pixel position; generic for ceres::Jet.
  template <typename T>
  T evaluate(const T& col, const T& row) const {
    // Pixel centres: full-res x maps to (x + 0.5) * scale - 0.5 at this level.
    T gc = (col + 0.5) * scale - 0.5 + double(pad);
    T gr = (row + 0.5) * scale - 0.5 + double(pad);
    T beyond(0.0);
    clampInto(gc, double(cols + 2 * pad - 1), beyond);
    clampInto(gr, double(rows + 2 * pad - 1), beyond);
    T d;
    interpolator->Evaluate(gr, gc, &d);
    return d + pad_slope * beyond;
  }

 private:
  template <typename T>
  static void clampInto(T& x, double hi, T& beyond) {
    if (x < T(0.0)) {
      beyond += -x;
      x = T(0.0);
    } else if (x > T(hi)) {
      beyond += x - hi;
      x = T(hi);
    }
  }
};

// Rigid correction about `centre`: y = R(aa) (x - centre) + centre + t.
template <typename T>
void applyCorrection(const T* angle_axis, const T* translation, const Eigen::Vector3d& x,
                     const Eigen::Vector3d& centre, T* y) {
  const T rel[3] = {T(x.x() - centre.x()), T(x.y() - centre.y()), T(x.z() - centre.z())};
  ceres::AngleAxisRotatePoint(angle_axis, rel, y);
  for (int i = 0; i < 3; ++i) y[i] += centre[i] + translation[i];
}

// Residual: the distance-map value at the projection of one (already posed) model point.
struct DistanceResidual {
  DistanceResidual(const Eigen::Vector3d& point, const Eigen::Vector3d& centre, const Matrix34d& projection,
                   const PaddedMap& level_map)
      : x(point), c(centre), P(projection), map(level_map) {}

  template <typename T>
  bool operator()(const T* angle_axis, const T* translation, T* residual) const {
    T y[3];
    applyCorrection(angle_axis, translation, x, c, y);
    T h[3];
    for (int i = 0; i < 3; ++i) h[i] = P(i, 0) * y[0] + P(i, 1) * y[1] + P(i, 2) * y[2] + P(i, 3);
    if (!(h[2] > T(1e-6))) return false;  // behind the source: reject the step
    residual[0] = map.evaluate(h[0] / h[2], h[1] / h[2]);
    return true;
  }

  static ceres::CostFunction* Create(const Eigen::Vector3d& point, const Eigen::Vector3d& centre,
                                     const Matrix34d& projection, const PaddedMap& level_map) {
    return new ceres::AutoDiffCostFunction<DistanceResidual, 1, 3, 3>(
        new DistanceResidual(point, centre, projection, level_map));
  }

  Eigen::Vector3d x, c;
  Matrix34d P;
  const PaddedMap& map;
};

// Depth prior: penalises the depth of the corrected model centroid along the
// poorly observed axis, relative to an anchor (offset = axis . (centre - anchor)).
struct DepthPrior {
  DepthPrior(const Eigen::Vector3d& axis_dir, double anchor_offset_mm, double w)
      : axis(axis_dir), offset(anchor_offset_mm), weight(w) {}

  template <typename T>
  bool operator()(const T* translation, T* residual) const {
    residual[0] =
        weight * (axis.x() * translation[0] + axis.y() * translation[1] + axis.z() * translation[2] + offset);
    return true;
  }

  static ceres::CostFunction* Create(const Eigen::Vector3d& axis_dir, double anchor_offset_mm, double w) {
    return new ceres::AutoDiffCostFunction<DepthPrior, 1, 3>(new DepthPrior(axis_dir, anchor_offset_mm, w));
  }

  Eigen::Vector3d axis;
  double offset;
  double weight;
};

RegistrationRecord failedRecord(const Eigen::Matrix4d& initial_pose, std::string reason) {
  RegistrationRecord rec;
  rec.status = RegistrationStatus::Failed;
  rec.pose = initial_pose;
  rec.reason = std::move(reason);
  return rec;
}

RefineResult failed(const Eigen::Matrix4d& initial_pose, std::string reason) {
  RefineResult r;
  r.record = failedRecord(initial_pose, std::move(reason));
  return r;
}

bool allFinite(const VesselModel& model) {
  return std::all_of(model.points.begin(), model.points.end(), [](const Eigen::Vector3d& p) { return p.allFinite(); });
}

// The posed points used: an even stride through the model, at most max_points.
std::vector<Eigen::Vector3d> posedSample(const VesselModel& model, const Eigen::Matrix4d& pose, int max_points) {
  const size_t n = model.points.size();
  const size_t stride = std::max<size_t>(1, (n + static_cast<size_t>(std::max(1, max_points)) - 1) /
                                                static_cast<size_t>(std::max(1, max_points)));
  std::vector<Eigen::Vector3d> out;
  for (size_t i = 0; i < n; i += stride)
    out.push_back(pose.topLeftCorner<3, 3>() * model.points[i] + pose.topRightCorner<3, 1>());
  return out;
}

// Whether a posed point projects where the frame's features are defined (inside
// the eroded shutter): elsewhere no vessel can be seen, so its distance means nothing.
bool inField(const Eigen::Vector3d& y, const CarmView& view, const FeatureMaps& maps) {
  if (!(view.depth(y) > 0.0)) return false;
  const Eigen::Vector2d px = view.project(y);
  const long c = std::lround(px.x()), r = std::lround(px.y());
  if (c < 0 || r < 0 || c >= view.detector.width || r >= view.detector.height) return false;
  return maps.field_mask.empty() || maps.field_mask.at<unsigned char>(static_cast<int>(r), static_cast<int>(c)) != 0;
}

double insideFraction(const std::vector<Eigen::Vector3d>& pts, const CarmView& view, const FeatureMaps& maps) {
  const auto inside = std::count_if(pts.begin(), pts.end(), [&](const Eigen::Vector3d& p) { return inField(p, view, maps); });
  return static_cast<double>(inside) / static_cast<double>(pts.size());
}

std::string viewLabel(size_t i, size_t n) { return n > 1 ? "view " + std::to_string(i + 1) + ": " : std::string(); }

// Why the inputs cannot be refined, or empty when they can.
std::string inputProblem(const VesselModel& model, std::span<const RegistrationView> views, const Eigen::Matrix4d& pose,
                         const RefineParams& params) {
  if (model.points.empty()) return "empty model";
  if (views.empty()) return "no views";
  if (!pose.allFinite() || !allFinite(model)) return "NaN input: pose or model points not finite";
  const std::vector<Eigen::Vector3d> pts = posedSample(model, pose, params.max_points);
  for (size_t i = 0; i < views.size(); ++i) {
    const CarmView& view = views[i].view;
    const FeatureMaps& maps = views[i].maps;
    const std::string label = viewLabel(i, views.size());
    if (!view.P.allFinite()) return label + "NaN input: view geometry not finite";
    if (maps.distance.empty() || maps.vessel_fraction < params.min_vessel_fraction) return label + "no vessels in frame";
    if (maps.distance.size() != maps.scale.size() || maps.padded.size() != maps.distance.size() ||
        maps.distance[0].cols != view.detector.width ||
        maps.distance[0].rows != view.detector.height || maps.distance[0].type() != CV_64F)
      return label + "feature maps do not match the detector";
    if (maps.distance.size() != views[0].maps.distance.size()) return label + "pyramid depth differs from view 1";
    const double inside = insideFraction(pts, view, maps);
    if (inside < params.min_inside_fraction) {
      std::ostringstream os;
      os << label << "model projects outside the image (" << std::lround(100 * inside) << " % of points inside)";
      return os.str();
    }
  }
  return {};
}

Eigen::Vector3d corrected(const Eigen::Vector3d& p, const Eigen::Vector3d& centre, const double* angle_axis,
                          const double* translation) {
  double y[3];
  applyCorrection(angle_axis, translation, p, centre, y);
  return {y[0], y[1], y[2]};
}

// The points that currently project into the view's feature field; re-chosen per level.
std::vector<Eigen::Vector3d> pointsInField(const std::vector<Eigen::Vector3d>& pts, const Eigen::Vector3d& centre,
                                           const RegistrationView& rv, const double* angle_axis,
                                           const double* translation) {
  std::vector<Eigen::Vector3d> out;
  for (const Eigen::Vector3d& p : pts)
    if (inField(corrected(p, centre, angle_axis, translation), rv.view, rv.maps)) out.push_back(p);
  return out;
}

// The direction no view observes well, when the views are (nearly) parallel: the
// mean beam. Empty when the views see the scene from different enough directions.
std::optional<Eigen::Vector3d> poorlyObservedDepth(std::span<const RegistrationView> views, double parallel_deg) {
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const RegistrationView& v : views) mean += v.view.beam;
  mean.normalize();
  const double cos_limit = std::cos(parallel_deg * std::numbers::pi / 180.0);
  for (const RegistrationView& a : views)
    for (const RegistrationView& b : views)
      if (std::abs(a.view.beam.dot(b.view.beam)) < cos_limit) return std::nullopt;
  return mean;
}

struct LevelResult {
  bool usable = false;
  bool converged = false;
  int iterations = 0;
  double cost = 0.0;
  std::string message;
};

// One view's points and map at one level.
struct LevelTerm {
  const std::vector<Eigen::Vector3d>* points;
  const CarmView* view;
  const PaddedMap* map;
};

LevelResult solveLevel(const std::vector<LevelTerm>& terms, const Eigen::Vector3d& centre,
                       const std::optional<Eigen::Vector3d>& depth_axis, double depth_offset_mm,
                       const RefineParams& params,
                       bool translation_only, double* angle_axis, double* translation) {
  ceres::Problem problem;
  size_t n = 0;
  const double scale = terms.front().map->scale;
  for (const LevelTerm& term : terms) {
    for (const Eigen::Vector3d& p : *term.points)
      problem.AddResidualBlock(DistanceResidual::Create(p, centre, term.view->P, *term.map),
                               new ceres::CauchyLoss((scale < 1.0 ? params.loss_scale_px : params.fine_loss_scale_px) * scale),
                               angle_axis, translation);
    n += term.points->size();
  }
  if (depth_axis) {
    const double w = scale * std::sqrt(static_cast<double>(n)) / params.depth_sigma_mm;
    problem.AddResidualBlock(DepthPrior::Create(*depth_axis, depth_offset_mm, w), nullptr, translation);
  }
  if (translation_only) problem.SetParameterBlockConstant(angle_axis);

  ceres::Solver::Options options;
  options.linear_solver_type = ceres::DENSE_QR;
  options.max_num_iterations = scale < 1.0 ? params.max_iterations_per_level : params.finest_max_iterations;
  // Coarse levels only need to bring the pose into the fine level's basin.
  if (scale < 1.0) options.function_tolerance = params.coarse_function_tolerance;
  options.logging_type = ceres::SILENT;
  options.minimizer_progress_to_stdout = false;
  options.num_threads = 1;
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  return {summary.IsSolutionUsable(), summary.termination_type == ceres::CONVERGENCE,
          static_cast<int>(summary.iterations.size()), summary.final_cost, summary.message};
}

// Full-res distances of the in-field points of one view at the corrected pose.
ViewFit fitOf(const std::vector<Eigen::Vector3d>& in_field, const Eigen::Vector3d& centre, const CarmView& view,
              const PaddedMap& full, const double* angle_axis, const double* translation, double inlier_px) {
  std::vector<double> d;
  d.reserve(in_field.size());
  for (const Eigen::Vector3d& p : in_field) {
    const Eigen::Vector2d px = view.project(corrected(p, centre, angle_axis, translation));
    d.push_back(full.evaluate(px.x(), px.y()) / full.scale);  // full-res px at any level
  }
  ViewFit fit;
  fit.points_in_field = static_cast<int>(d.size());
  if (d.empty()) return fit;
  int inliers = 0;
  double sum_in = 0.0, sum = 0.0;
  for (double x : d) {
    sum += x;
    if (x < inlier_px) {
      ++inliers;
      sum_in += x;
    }
  }
  std::nth_element(d.begin(), d.begin() + static_cast<long>(d.size() / 2), d.end());
  fit.inlier_fraction = static_cast<double>(inliers) / static_cast<double>(d.size());
  fit.mean_inlier_px = inliers > 0 ? sum_in / inliers : 0.0;
  fit.mean_px = sum / static_cast<double>(d.size());
  fit.median_px = d[d.size() / 2];
  const double pitch = view.detector.spacing_col_mm, to_iso = 1.0 / view.magnification();
  fit.mean_mm_detector = fit.mean_px * pitch;
  fit.mean_mm_isocentre = fit.mean_mm_detector * to_iso;
  fit.median_mm_isocentre = fit.median_px * pitch * to_iso;
  return fit;
}

// The image side of a fit: how much of the frame's strong centreline the projected
// model (every segment) explains, and what a random pose would score, from the
// frame's grid of field samples. The band within coverage_px is drawn at full
// resolution; "local" (within local_px) is read from a quarter-resolution
// distance map of the drawn model, which is plenty for a 25 px radius.
}  // namespace

double chanceInlierFraction(const FeatureMaps& maps, double inlier_px) {
  if (maps.field_samples.empty() || maps.distance.empty()) return 0.0;
  int near = 0;
  for (const cv::Point& p : maps.field_samples) near += maps.distance[0].at<double>(p) < inlier_px;
  return static_cast<double>(near) / static_cast<double>(maps.field_samples.size());
}

namespace {

void addImageSide(const VesselModel& model, const Eigen::Matrix4d& pose, const RegistrationView& rv,
                  const RefineParams& params, ViewFit& fit) {
  const FeatureMaps& maps = rv.maps;
  if (maps.vessel_mask.empty() || maps.distance.empty() || maps.field_samples.empty()) return;
  const CarmView& view = rv.view;
  constexpr int kQuarter = 4;
  const cv::Size full = maps.vessel_mask.size();
  cv::Mat band = cv::Mat::zeros(full, CV_8U);
  cv::Mat coarse(cv::Size((full.width + kQuarter - 1) / kQuarter, (full.height + kQuarter - 1) / kQuarter), CV_8U,
                 cv::Scalar(255));
  std::vector<cv::Point> px(model.points.size());
  std::vector<bool> front(model.points.size());
  constexpr int kShift = 4;  // cv::line's fractional bits: sub-pixel end points
  for (size_t i = 0; i < model.points.size(); ++i) {
    const Eigen::Vector3d y = pose.topLeftCorner<3, 3>() * model.points[i] + pose.topRightCorner<3, 1>();
    front[i] = view.depth(y) > 0.0;
    const Eigen::Vector2d p = view.project(y);
    px[i] = {static_cast<int>(std::lround(std::clamp(p.x(), -1e4, 1e4) * (1 << kShift))),
             static_cast<int>(std::lround(std::clamp(p.y(), -1e4, 1e4) * (1 << kShift)))};
  }
  const int thickness = 2 * static_cast<int>(std::lround(params.coverage_px)) + 1;
  for (const auto& [a, b] : model.segments) {
    const size_t i = static_cast<size_t>(a), j = static_cast<size_t>(b);
    if (!front[i] || !front[j]) continue;
    cv::line(band, px[i], px[j], cv::Scalar(255), thickness, cv::LINE_8, kShift);
    cv::line(coarse, px[i] / kQuarter, px[j] / kQuarter, cv::Scalar(0), 1, cv::LINE_8, kShift);
  }
  cv::Mat to_model;  // quarter-res px
  cv::distanceTransform(coarse, to_model, cv::DIST_L2, cv::DIST_MASK_3, CV_32F);
  const float local_q = static_cast<float>(params.local_px / kQuarter);
  const auto isLocal = [&](const cv::Point& p) { return to_model.at<float>(p.y / kQuarter, p.x / kQuarter) <= local_q; };
  const auto inBand = [&](const cv::Point& p) { return band.at<unsigned char>(p) != 0; };

  int covered = 0, local = 0, local_covered = 0;
  for (const cv::Point& p : maps.strong_centreline) {
    const bool b = inBand(p);
    covered += b;
    if (isLocal(p)) {
      ++local;
      local_covered += b;
    }
  }
  int field_band = 0, field_local = 0, field_local_band = 0;
  for (const cv::Point& p : maps.field_samples) {
    const bool b = inBand(p);
    field_band += b;
    if (isLocal(p)) {
      ++field_local;
      field_local_band += b;
    }
  }
  const auto ratio = [](int a, int b) { return b > 0 ? static_cast<double>(a) / b : 0.0; };
  fit.centreline_px = static_cast<int>(maps.strong_centreline.size());
  fit.coverage = ratio(covered, fit.centreline_px);
  fit.local_coverage = ratio(local_covered, local);
  const int samples = static_cast<int>(maps.field_samples.size());
  fit.chance_inlier_fraction = chanceInlierFraction(maps, params.inlier_px);
  fit.chance_coverage = ratio(field_band, samples);
  fit.chance_local_coverage = ratio(field_local_band, field_local);
}

// Why the image side refuses a fit, or empty.
std::string imageSideProblem(const ViewFit& fit, const RefineParams& params, const std::string& label) {
  const auto pct = [](double x) { return std::to_string(std::lround(100 * x)) + " %"; };
  if (fit.chance_inlier_fraction > params.max_chance_inlier_fraction)
    return label + "frame cannot confirm a pose: its centreline is mostly noise (a random pose has " +
           pct(fit.chance_inlier_fraction) + " inliers)";
  const double chance = fit.chance_local_coverage;
  if (!(coverageGain(fit) >= params.min_local_coverage))
    return label + "the model does not explain the vessels near it: " + pct(fit.local_coverage) +
           " of them within " + std::to_string(std::lround(params.coverage_px)) + " px (a random pose: " + pct(chance) +
           ")";
  return {};
}

Eigen::Matrix4d composePose(const Eigen::Matrix4d& initial, const Eigen::Vector3d& centre, const double* angle_axis,
                            const double* translation) {
  double rot[9];
  ceres::AngleAxisToRotationMatrix(angle_axis, ceres::ColumnMajorAdapter3x3(rot));
  const Eigen::Map<const Eigen::Matrix3d> R(rot);  // Eigen's default is column-major too
  Eigen::Matrix4d correction = Eigen::Matrix4d::Identity();
  correction.topLeftCorner<3, 3>() = R;
  correction.topRightCorner<3, 1>() = centre - R * centre + Eigen::Vector3d(translation[0], translation[1], translation[2]);
  return correction * initial;
}

using LevelMaps = std::vector<std::unique_ptr<PaddedMap>>;

LevelMaps paddedLevels(const FeatureMaps& maps, size_t count) {
  LevelMaps levels;
  for (size_t l = 0; l < count; ++l) levels.push_back(std::make_unique<PaddedMap>(maps, l));
  return levels;
}

// The quality gate over the views' fits at `pose`: Ok, Weak, or Failed with the reason.
RegistrationRecord judge(const std::vector<ViewFit>& fits, const Eigen::Matrix4d& pose, bool converged,
                         const RefineParams& params) {
  int in_field = 0;
  double inliers = 0.0, inlier_sum = 0.0;
  for (const ViewFit& fit : fits) {
    in_field += fit.points_in_field;
    inliers += fit.inlier_fraction * fit.points_in_field;
    inlier_sum += fit.mean_inlier_px * fit.inlier_fraction * fit.points_in_field;
  }
  const double inlier_fraction = inliers / std::max(1, in_field);
  const double mean_inlier_px = inliers > 0.0 ? inlier_sum / inliers : 0.0;
  std::ostringstream os;
  os << std::lround(100 * inlier_fraction) << " % inliers, mean " << mean_inlier_px << " px";
  std::string refused;
  for (size_t i = 0; i < fits.size() && refused.empty(); ++i)
    refused = imageSideProblem(fits[i], params, viewLabel(i, fits.size()));
  const bool partial = inlier_fraction < params.weak_inlier_fraction &&
                       inlier_fraction >= params.partial_inlier_fraction &&
                       std::all_of(fits.begin(), fits.end(), [&](const ViewFit& f) {
                         return coverageGain(f) >= params.partial_min_coverage;
                       });
  if (refused.empty() && inlier_fraction < params.weak_inlier_fraction && !partial)
    refused = "too few inliers: " + os.str();
  if (!refused.empty()) return failedRecord(pose, refused);

  RegistrationRecord rec;
  rec.pose = pose;
  rec.residual_px = mean_inlier_px;
  if (partial) {
    rec.status = RegistrationStatus::Weak;
    rec.reason = "partial fill: " + os.str() + "; the vessels seen near the model are explained";
    return rec;
  }
  const bool good = inlier_fraction >= params.ok_inlier_fraction && mean_inlier_px <= params.ok_mean_inlier_px;
  if (good && converged) {
    rec.status = RegistrationStatus::Ok;
  } else {
    rec.status = RegistrationStatus::Weak;
    rec.reason = (converged ? "marginal quality: " : "did not converge in the iteration limit: ") + os.str();
  }
  return rec;
}

}  // namespace

double coverageGain(const ViewFit& fit) {
  const double chance = fit.chance_local_coverage;
  return chance < 1.0 ? (fit.local_coverage - chance) / (1.0 - chance) : 0.0;
}

RefineResult refineViews(const VesselModel& model, std::span<const RegistrationView> views,
                         const Eigen::Matrix4d& initial_pose, const RefineParams& params) {
  if (std::string why = inputProblem(model, views, initial_pose, params); !why.empty())
    return failed(initial_pose, std::move(why));

  const std::vector<Eigen::Vector3d> pts = posedSample(model, initial_pose, params.max_points);
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& p : pts) centre += p;
  centre /= static_cast<double>(pts.size());

  const size_t level_count = views[0].maps.distance.size();
  std::vector<LevelMaps> levels;
  for (const RegistrationView& v : views) levels.push_back(paddedLevels(v.maps, level_count));
  const std::optional<Eigen::Vector3d> depth_axis = poorlyObservedDepth(views, params.parallel_views_deg);
  double depth_offset_mm = 0.0;
  if (depth_axis && params.depth_anchor_pose && params.depth_anchor_pose->allFinite()) {
    Eigen::Vector3d anchor = Eigen::Vector3d::Zero();
    for (const Eigen::Vector3d& p : posedSample(model, *params.depth_anchor_pose, params.max_points)) anchor += p;
    anchor /= static_cast<double>(pts.size());
    depth_offset_mm = depth_axis->dot(centre - anchor);
  }

  // Coarse to fine: the coarse maps' wider basins bring the pose close, the full-res
  // map finishes it. The coarsest level first solves the shift alone: a large
  // in-plane offset would otherwise be partly explained by a spurious rotation that
  // then diverges.
  struct Stage {
    size_t level;
    bool translation_only;
  };
  std::vector<Stage> stages;
  const size_t finest = std::min(level_count - 1, static_cast<size_t>(std::max(0, params.finest_level)));
  if (params.translation_first && !params.translation_only) stages.push_back({level_count - 1, true});
  for (size_t l = level_count; l-- > finest;) stages.push_back({l, params.translation_only});

  double angle_axis[3] = {0, 0, 0}, translation[3] = {0, 0, 0};
  const size_t min_points =
      std::max<size_t>(6, static_cast<size_t>(std::ceil(params.min_inside_fraction * static_cast<double>(pts.size()))));
  LevelResult last;
  int iterations = 0;
  for (const Stage& stage : stages) {
    std::vector<std::vector<Eigen::Vector3d>> used(views.size());
    std::vector<LevelTerm> terms;
    for (size_t i = 0; i < views.size(); ++i) {
      used[i] = pointsInField(pts, centre, views[i], angle_axis, translation);
      if (used[i].size() < min_points)
        return failed(initial_pose, viewLabel(i, views.size()) + "model projects outside the image");
      terms.push_back({&used[i], &views[i].view, levels[i][stage.level].get()});
    }
    last = solveLevel(terms, centre, depth_axis, depth_offset_mm, params, stage.translation_only, angle_axis,
                      translation);
    iterations += last.iterations;
    if (!last.usable) return failed(initial_pose, "did not converge: " + last.message);
  }
  // Visibility gating: once the pose is close, model points with no centreline
  // within support_px (unfilled, washed-in or missing segments) stop pulling; the
  // finest level is solved again on the supported points alone.
  if (params.support_px > 0.0) {
    std::vector<std::vector<Eigen::Vector3d>> supported(views.size());
    std::vector<LevelTerm> terms;
    bool enough = true;
    size_t in_field = 0, kept = 0;
    for (size_t i = 0; i < views.size(); ++i) {
      const PaddedMap& full = *levels[i][finest];
      for (const Eigen::Vector3d& p : pointsInField(pts, centre, views[i], angle_axis, translation)) {
        const Eigen::Vector2d px = views[i].view.project(corrected(p, centre, angle_axis, translation));
        if (full.evaluate(px.x(), px.y()) / full.scale < params.support_px) supported[i].push_back(p);
        ++in_field;
      }
      kept += supported[i].size();
      enough = enough && supported[i].size() >= min_points / 2;
      terms.push_back({&supported[i], &views[i].view, &full});
    }
    // Where (nearly) every point has support, that solve was this one.
    if (enough && static_cast<double>(kept) < params.support_resolve_below * static_cast<double>(in_field)) {
      RefineParams resolve = params;  // the pose is close: a few iterations finish it
      resolve.max_iterations_per_level = std::min(params.max_iterations_per_level, params.support_iterations);
      resolve.finest_max_iterations = std::min(params.finest_max_iterations, params.support_iterations);
      last = solveLevel(terms, centre, depth_axis, depth_offset_mm, resolve, false, angle_axis, translation);
      iterations += last.iterations;
      if (!last.usable) return failed(initial_pose, "did not converge: " + last.message);
    }
  }

  const double rot_deg = Eigen::Vector3d(angle_axis[0], angle_axis[1], angle_axis[2]).norm() * 180.0 / std::numbers::pi;
  const double trans_mm = Eigen::Vector3d(translation[0], translation[1], translation[2]).norm();
  if (!std::isfinite(rot_deg) || !std::isfinite(trans_mm) || rot_deg > params.max_rotation_deg ||
      trans_mm > params.max_translation_mm) {
    std::ostringstream os;
    os << "diverged: correction of " << rot_deg << " deg, " << trans_mm << " mm";
    return failed(initial_pose, os.str());
  }

  RefineResult result;
  result.iterations = iterations;
  result.cost = last.cost;
  result.depth_prior = depth_axis.has_value();
  const Eigen::Matrix4d pose = composePose(initial_pose, centre, angle_axis, translation);
  for (size_t i = 0; i < views.size(); ++i) {
    const std::vector<Eigen::Vector3d> final_pts = pointsInField(pts, centre, views[i], angle_axis, translation);
    if (final_pts.size() < min_points)
      return failed(initial_pose, viewLabel(i, views.size()) + "model projects outside the image after refinement");
    ViewFit fit =
        fitOf(final_pts, centre, views[i].view, *levels[i][finest], angle_axis, translation, params.inlier_px);
    addImageSide(model, pose, views[i], params, fit);
    result.views.push_back(fit);
  }
  result.record = judge(result.views, pose, last.converged, params);
  result.reached_pose = pose;
  if (result.record.status == RegistrationStatus::Failed) result.record.pose = initial_pose;
  return result;
}

RegistrationRecord refineSingleView(const VesselModel& model, const CarmView& view, const FeatureMaps& maps,
                                    const Eigen::Matrix4d& initial_pose, const RefineParams& params) {
  const RegistrationView single{view, maps};
  return refineViews(model, std::span(&single, 1), initial_pose, params).record;
}

RefineResult assessPose(const VesselModel& model, std::span<const RegistrationView> views, const Eigen::Matrix4d& pose,
                        const RefineParams& params) {
  if (std::string why = inputProblem(model, views, pose, params); !why.empty()) return failed(pose, std::move(why));
  RefineResult result;
  for (const RegistrationView& rv : views) result.views.push_back(evaluateFit(model, rv, pose, params));
  result.record = judge(result.views, pose, true, params);
  return result;
}

ViewFit evaluateFit(const VesselModel& model, const RegistrationView& rv, const Eigen::Matrix4d& pose,
                    const RefineParams& params) {
  if (model.points.empty() || rv.maps.distance.empty() || !pose.allFinite() || !rv.view.P.allFinite()) return {};
  const std::vector<Eigen::Vector3d> pts = posedSample(model, pose, params.max_points);
  if (rv.maps.padded.size() != rv.maps.distance.size()) return {};
  const PaddedMap full(rv.maps, 0);
  const double zero[3] = {0, 0, 0};
  ViewFit fit = fitOf(pointsInField(pts, Eigen::Vector3d::Zero(), rv, zero, zero), Eigen::Vector3d::Zero(), rv.view,
                      full, zero, zero, params.inlier_px);
  addImageSide(model, pose, rv, params, fit);
  return fit;
}

}  // namespace carmd
