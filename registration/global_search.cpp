#include "registration/global_search.hpp"

#include "core/progress.hpp"

#include <Eigen/Geometry>
#include <opencv2/imgproc.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <optional>
#include <utility>
#include <numbers>
#include <random>
#include <vector>

namespace carmd {
namespace {

std::vector<Eigen::Vector3d> strided(const VesselModel& model, int max_points) {
  const size_t n = model.points.size(), m = static_cast<size_t>(std::max(1, max_points));
  const size_t stride = std::max<size_t>(1, (n + m - 1) / m);
  std::vector<Eigen::Vector3d> out;
  for (size_t i = 0; i < n; i += stride) out.push_back(model.points[i]);
  return out;
}

// Least-squares meeting point of the rays from each source through its view's
// vessel centroid. A weak pull towards the isocentre along each beam keeps a single
// view (or parallel views) determined: there the point lands at the isocentre's depth.
Eigen::Vector3d triangulateVesselCentroid(std::span<const RegistrationView> views) {
  Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
  Eigen::Vector3d b = Eigen::Vector3d::Zero();
  constexpr double kDepthPull = 1e-3;
  for (const RegistrationView& rv : views) {
    const cv::Moments m = cv::moments(rv.maps.vessel_mask, true);
    const CarmView& v = rv.view;
    Eigen::Vector3d direction = v.beam;
    if (m.m00 > 0) direction = (v.detectorPoint(m.m10 / m.m00, m.m01 / m.m00) - v.source).normalized();
    const Eigen::Matrix3d across = Eigen::Matrix3d::Identity() - direction * direction.transpose();
    A += across;
    b += across * v.source;
    const Eigen::Matrix3d along = kDepthPull * v.beam * v.beam.transpose();
    A += along;
    b += along * v.isocenter;
  }
  return A.ldlt().solve(b);
}

// Shoemake's uniform random rotations.
std::vector<Eigen::Matrix3d> uniformRotations(int count, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::vector<Eigen::Matrix3d> out{Eigen::Matrix3d::Identity()};
  while (static_cast<int>(out.size()) < count) {
    const double u1 = unit(rng), u2 = 2 * std::numbers::pi * unit(rng), u3 = 2 * std::numbers::pi * unit(rng);
    const Eigen::Quaterniond q(std::sqrt(u1) * std::cos(u3), std::sqrt(1 - u1) * std::sin(u2),
                               std::sqrt(1 - u1) * std::cos(u2), std::sqrt(u1) * std::sin(u3));
    out.push_back(q.toRotationMatrix());
  }
  return out;
}

// Mean over views of each point's distance (full-res px) to the nearest centreline,
// saturated at truncate_px, read from the chosen pyramid level (bilinear).
double truncatedScore(const std::vector<Eigen::Vector3d>& posed, std::span<const RegistrationView> views, size_t level,
                      double truncate_px) {
  double total = 0.0;
  for (const RegistrationView& rv : views) {
    const cv::Mat& dist = rv.maps.distance[level];
    const double s = rv.maps.scale[level];
    double sum = 0.0;
    for (const Eigen::Vector3d& y : posed) {
      double d = truncate_px;
      if (rv.view.depth(y) > 0.0) {
        const Eigen::Vector2d px = rv.view.project(y);
        const double gc = (px.x() + 0.5) * s - 0.5, gr = (px.y() + 0.5) * s - 0.5;
        const int c0 = static_cast<int>(std::floor(gc)), r0 = static_cast<int>(std::floor(gr));
        if (c0 >= 0 && r0 >= 0 && c0 + 1 < dist.cols && r0 + 1 < dist.rows) {
          const double fc = gc - c0, fr = gr - r0;
          const double v = (1 - fr) * ((1 - fc) * dist.at<double>(r0, c0) + fc * dist.at<double>(r0, c0 + 1)) +
                           fr * ((1 - fc) * dist.at<double>(r0 + 1, c0) + fc * dist.at<double>(r0 + 1, c0 + 1));
          d = std::min(truncate_px, v / s);
        }
      }
      sum += d;
    }
    total += sum / static_cast<double>(posed.size());
  }
  return total / static_cast<double>(views.size());
}

Eigen::Matrix4d poseAbout(const Eigen::Matrix3d& R, const Eigen::Vector3d& model_centroid, const Eigen::Vector3d& at) {
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = R;
  T.topRightCorner<3, 1>() = at - R * model_centroid;
  return T;
}

std::vector<Eigen::Vector3d> posedPoints(const std::vector<Eigen::Vector3d>& pts, const Eigen::Matrix4d& T) {
  std::vector<Eigen::Vector3d> out;
  out.reserve(pts.size());
  for (const Eigen::Vector3d& p : pts) out.push_back(T.topLeftCorner<3, 3>() * p + T.topRightCorner<3, 1>());
  return out;
}

// Chamfer matching over every in-plane shift at once: the mean truncated distance
// of the projected points, for each shift of them across one view's coarsest map,
// is a cross-correlation of their point image with the map (cv::matchTemplate,
// DFT-based for large templates). The map is padded with the truncation value so a
// shift that carries points off the image pays for them.
class InPlaneChamfer {
 public:
  InPlaneChamfer(const RegistrationView& rv, size_t level, double truncate_px)
      : view_(rv.view), scale_(rv.maps.scale[level] * kHalf), cap_(static_cast<float>(truncate_px * scale_)) {
    // Half the coarsest level again: the shift is polished afterwards anyway.
    const cv::Mat& coarse = rv.maps.distance[level];
    cv::Mat half;
    cv::resize(coarse, half, {(coarse.cols + 1) / 2, (coarse.rows + 1) / 2}, 0, 0, cv::INTER_AREA);
    half.convertTo(map_, CV_32F, kHalf);
    cv::min(map_, cap_, map_);
  }

  // The mean truncated distance (full-res px) at the best shift, and that shift as a
  // 3D translation parallel to the detector at the depth of `anchor`.
  std::pair<double, Eigen::Vector3d> bestShift(const std::vector<Eigen::Vector3d>& posed,
                                               const Eigen::Vector3d& anchor) const {
    std::vector<cv::Point> at;
    int c0 = INT32_MAX, r0 = INT32_MAX, c1 = INT32_MIN, r1 = INT32_MIN;
    for (const Eigen::Vector3d& y : posed) {
      if (!(view_.depth(y) > 0.0)) continue;
      const Eigen::Vector2d px = view_.project(y);
      const cv::Point p(static_cast<int>(std::lround((px.x() + 0.5) * scale_ - 0.5)),
                        static_cast<int>(std::lround((px.y() + 0.5) * scale_ - 0.5)));
      if (std::abs(p.x) > 100000 || std::abs(p.y) > 100000) continue;
      at.push_back(p);
      c0 = std::min(c0, p.x), r0 = std::min(r0, p.y), c1 = std::max(c1, p.x), r1 = std::max(r1, p.y);
    }
    if (at.empty() || c1 - c0 >= map_.cols || r1 - r0 >= map_.rows) return {truncateFull(), Eigen::Vector3d::Zero()};
    cv::Mat templ = cv::Mat::zeros(r1 - r0 + 1, c1 - c0 + 1, CV_32F);
    for (const cv::Point& p : at) templ.at<float>(p.y - r0, p.x - c0) += 1.0f;
    // Placements keep at least the template's centre on the image.
    const int pad_c = templ.cols / 2, pad_r = templ.rows / 2;
    cv::Mat padded;
    cv::copyMakeBorder(map_, padded, pad_r, pad_r, pad_c, pad_c, cv::BORDER_CONSTANT, cv::Scalar(cap_));
    cv::Mat score;
    cv::matchTemplate(padded, templ, score, cv::TM_CCORR);
    double lo = 0.0;
    cv::Point best;
    cv::minMaxLoc(score, &lo, nullptr, &best, nullptr);
    // Template origin at (best - pad) in map px; it sat at (c0, r0).
    const double dc = (best.x - pad_c - c0) / scale_, dr = (best.y - pad_r - r0) / scale_;
    const Eigen::Vector2d a = view_.project(anchor);
    const double to_depth = view_.depth(anchor) / view_.angulation.sid_mm;
    const Eigen::Vector3d shift =
        (view_.detectorPoint(a.x() + dc, a.y() + dr) - view_.detectorPoint(a.x(), a.y())) * to_depth;
    return {lo / static_cast<double>(at.size()) / scale_, shift};
  }

 private:
  static constexpr double kHalf = 0.5;
  double truncateFull() const { return cap_ / scale_; }
  const CarmView& view_;
  double scale_;
  float cap_;
  cv::Mat map_;
};

// R turned by every grid rotation (axis-angle components multiples of step_deg)
// within max_deg of identity: a local neighbourhood, R itself first.
std::vector<Eigen::Matrix3d> rotationsAround(const Eigen::Matrix3d& R, double max_deg, double step_deg) {
  std::vector<Eigen::Matrix3d> out;
  const int n = static_cast<int>(std::floor(max_deg / step_deg));
  for (int i = -n; i <= n; ++i)
    for (int j = -n; j <= n; ++j)
      for (int k = -n; k <= n; ++k) {
        const Eigen::Vector3d w = Eigen::Vector3d(i, j, k) * step_deg * std::numbers::pi / 180.0;
        if (w.norm() * 180.0 / std::numbers::pi > max_deg + 1e-9) continue;
        const double angle = w.norm();
        out.push_back(angle > 0 ? Eigen::Matrix3d(Eigen::AngleAxisd(angle, w / angle) * R) : R);
      }
  std::stable_partition(out.begin(), out.end(), [&](const Eigen::Matrix3d& m) { return m.isApprox(R); });
  return out;
}

double angleBetweenDeg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return Eigen::AngleAxisd(a.transpose() * b).angle() * 180.0 / std::numbers::pi;
}

}  // namespace

namespace {

GlobalSearchResult searchJointly(const VesselModel& model, std::span<const RegistrationView> views,
                                 const GlobalSearchParams& search, const RefineParams& refine) {
  const auto t0 = std::chrono::steady_clock::now();
  GlobalSearchResult out;
  out.start_pose = Eigen::Matrix4d::Identity();
  if (model.points.empty() || views.empty()) {
    out.best.record.status = RegistrationStatus::Failed;
    out.best.record.reason = model.points.empty() ? "empty model" : "no views";
    return out;
  }
  for (const RegistrationView& rv : views)
    if (rv.maps.distance.empty() || rv.maps.vessel_mask.empty()) {
      out.best.record.status = RegistrationStatus::Failed;
      out.best.record.reason = "no vessels in frame";
      return out;
    }

  const std::vector<Eigen::Vector3d> pts = strided(model, search.max_points);
  const Eigen::Vector3d model_centroid = model.centroid();
  out.centroid_lps = search.around_pose ? Eigen::Vector3d(search.around_pose->topLeftCorner<3, 3>() * model_centroid +
                                                          search.around_pose->topRightCorner<3, 1>())
                                        : triangulateVesselCentroid(views);
  if (views.size() == 1 && refine.depth_anchor_pose && !search.around_pose) {
    // One view and a pose that knows the depth (the machine pose): the centroid goes
    // on the same ray, at the depth that pose gives the model's centroid.
    const CarmView& v = views[0].view;
    const Eigen::Matrix4d& A = *refine.depth_anchor_pose;
    const double depth = v.depth(A.topLeftCorner<3, 3>() * model_centroid + A.topRightCorner<3, 1>());
    const Eigen::Vector3d ray = (out.centroid_lps - v.source).normalized();
    if (depth > 0.0 && ray.dot(v.beam) > 0.0) out.centroid_lps = v.source + ray * (depth / ray.dot(v.beam));
  }
  const size_t coarsest = views[0].maps.distance.size() - 1;

  struct Scored {
    double score;
    Eigen::Matrix3d R;
    Eigen::Vector3d t;  // model -> patient translation
    Eigen::Matrix4d pose() const {
      Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
      T.topLeftCorner<3, 3>() = R;
      T.topRightCorner<3, 1>() = t;
      return T;
    }
  };
  // Its phases' shares of the whole, as they took time on the GE runs: scoring
  // every orientation 75 %, shifting the best 15 %, refining the candidates 6 %,
  // polishing the winner 4 %.
  Progress progress(views.size() == 1 ? "global pose search (one view)" : "global pose search", 1.0);
  std::vector<Scored> scored;
  const std::optional<InPlaneChamfer> chamfer =
      views.size() == 1 ? std::optional<InPlaneChamfer>(std::in_place, views[0], coarsest, search.truncate_px)
                        : std::nullopt;
  for (const Eigen::Matrix3d& R : search.around_pose ? rotationsAround(search.around_pose->topLeftCorner<3, 3>(),
                                                                       search.around_deg, search.around_step_deg)
                                                     : uniformRotations(search.rotation_samples, search.seed)) {
    const Eigen::Matrix4d T = poseAbout(R, model_centroid, out.centroid_lps);
    if (scored.size() % 64 == 0)
      progress.set(std::min(0.75, 0.75 * static_cast<double>(scored.size()) / std::max(1, search.rotation_samples)),
                   "scoring orientations");
    if (chamfer) {
      // One view: every orientation gets its best shift in the detector plane (depth
      // held where the centroid was put), so no orientation is judged off-centre.
      const auto [score, shift] = chamfer->bestShift(posedPoints(pts, T), out.centroid_lps);
      scored.push_back({score, R, T.topRightCorner<3, 1>() + shift});
      continue;
    }
    scored.push_back({truncatedScore(posedPoints(pts, T), views, coarsest, search.truncate_px), R,
                      T.topRightCorner<3, 1>()});
  }
  std::sort(scored.begin(), scored.end(), [](const Scored& a, const Scored& b) { return a.score < b.score; });
  // Where nothing holds the depth (no anchor pose), it starts at the isocentre's and
  // is only loosely held: the object sits within a few cm of the isocentre, and a
  // table move shifts it (IM8 alone needs ~30 mm of freedom).
  RefineParams base = refine;
  if (search.around_pose && !base.depth_anchor_pose) base.depth_anchor_pose = search.around_pose;
  if (!base.depth_anchor_pose) base.depth_sigma_mm = std::max(refine.depth_sigma_mm, search.free_depth_sigma_mm);
  // Candidates are refined without the quality gate: a wrong orientation is told
  // apart by its score, not refused early.
  RefineParams ungated = base;
  ungated.support_px = 0.0;  // every point pulls while the candidates are far from the answer
  ungated.weak_inlier_fraction = 0.0;
  ungated.min_local_coverage = -1.0;
  ungated.max_chance_inlier_fraction = 1.0;

  // The best orientations get their own shift (translation-only, coarsest level):
  // the triangulated centroid is only as good as the vessels' image centroids.
  RefineParams shift_only = ungated;
  shift_only.translation_only = true;
  shift_only.finest_level = static_cast<int>(coarsest);
  shift_only.max_translation_mm = 80.0;
  const size_t shifted = std::min(scored.size(), static_cast<size_t>(search.shifted_candidates));
  for (size_t i = 0; i < shifted; ++i) {
    progress.set(0.75 + 0.15 * static_cast<double>(i) / static_cast<double>(shifted), "shifting the best orientations");
    const RefineResult r = refineViews(model, views, scored[i].pose(), shift_only);
    const Eigen::Matrix4d& pose = r.record.pose;
    scored[i].t = pose.topRightCorner<3, 1>();
    scored[i].score = truncatedScore(posedPoints(pts, pose), views, coarsest, search.truncate_px);
  }
  std::sort(scored.begin(), scored.begin() + static_cast<long>(shifted),
            [](const Scored& a, const Scored& b) { return a.score < b.score; });

  // The best candidates, each at least two sample spacings from a better one, so
  // the refinements explore different basins.
  std::vector<const Scored*> picked;
  const double spacing_deg =
      search.around_pose ? search.around_step_deg
                         : std::cbrt(8 * std::numbers::pi * std::numbers::pi / search.rotation_samples) * 180.0 /
                               std::numbers::pi;
  for (size_t i = 0; i < shifted; ++i) {
    if (static_cast<int>(picked.size()) >= search.candidates) break;
    const bool distinct = std::none_of(picked.begin(), picked.end(), [&](const Scored* s) {
      return angleBetweenDeg(s->R, scored[i].R) < 2 * spacing_deg;
    });
    if (distinct) picked.push_back(&scored[i]);
  }

  // The winner is refined once more with the caller's checks, which give the status.
  RefineParams wide = ungated;
  wide.max_rotation_deg = std::max(refine.max_rotation_deg, 4 * spacing_deg);
  wide.max_translation_mm = std::max(refine.max_translation_mm, 60.0);
  wide.loss_scale_px = search.candidate_loss_scale_px.value_or(refine.loss_scale_px);
  wide.fine_loss_scale_px = wide.loss_scale_px;
  // Both directions: the model's distance to the centrelines (0..1 of the
  // truncation) plus the part of the vessels near it the model leaves unexplained.
  const auto fitScore = [&](const RefineResult& r) {
    double unexplained = 0.0;
    for (const ViewFit& f : r.views) unexplained += 1.0 - coverageGain(f);
    unexplained /= static_cast<double>(std::max<size_t>(1, r.views.size()));
    return truncatedScore(posedPoints(pts, r.record.pose), views, 0, search.truncate_px) / search.truncate_px +
           unexplained;
  };
  double best_score = std::numeric_limits<double>::infinity();
  Eigen::Matrix4d best_pose = Eigen::Matrix4d::Identity();
  const auto consider = [&](const Eigen::Matrix4d& start) {
    const RefineResult r = refineViews(model, views, start, wide);
    ++out.candidates_refined;
    if (r.record.status == RegistrationStatus::Failed) return;
    const double score = fitScore(r);
    if (score < best_score) {
      best_score = score;
      best_pose = r.record.pose;
      out.start_pose = start;
    }
  };
  for (size_t i = 0; i < picked.size(); ++i) {
    progress.set(0.9 + 0.06 * static_cast<double>(i) / static_cast<double>(picked.size()), "refining candidates");
    consider(picked[i]->pose());
  }
  if (!std::isfinite(best_score)) {
    out.best.record.status = RegistrationStatus::Failed;
    out.best.record.reason = "no orientation candidate refined successfully";
    out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return out;
  }
  // Polish: the winner turned a few degrees about each axis and refined again; a
  // refinement can stop in a shallow minimum next to the true one (IM8 alone: 2.7 deg).
  for (int round = 0; round < search.polish_rounds; ++round) {
    progress.set(0.96 + 0.04 * round / std::max(1, search.polish_rounds), "polishing the best pose");
    const Eigen::Matrix4d centre = best_pose;
    const Eigen::Vector3d about = centre.topLeftCorner<3, 3>() * model_centroid + centre.topRightCorner<3, 1>();
    for (int axis = 0; axis < 3; ++axis)
      for (const double deg : {-search.polish_deg, search.polish_deg}) {
        Eigen::Matrix4d turn = Eigen::Matrix4d::Identity();
        turn.topLeftCorner<3, 3>() =
            Eigen::AngleAxisd(deg * std::numbers::pi / 180.0, Eigen::Vector3d::Unit(axis)).toRotationMatrix();
        turn.topRightCorner<3, 1>() = about - turn.topLeftCorner<3, 3>() * about;
        consider(turn * centre);
      }
    if (best_pose == centre) break;  // no neighbour did better
  }
  out.best = refineViews(model, views, best_pose, base);
  out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return out;
}

}  // namespace

GlobalSearchResult globalPoseSearch(const VesselModel& model, std::span<const RegistrationView> views,
                                    const GlobalSearchParams& search, const RefineParams& refine) {
  GlobalSearchResult joint = searchJointly(model, views, search, refine);
  if (views.size() < 2 || joint.best.record.status != RegistrationStatus::Failed) return joint;
  // Views the joint search could not solve (it scores orientations without a shift
  // per view, so views whose vessel centroids triangulate poorly mislead it, e.g.
  // IM1 + IM5): each view alone (the single-view search, chamfer matched), then every
  // view refined from there; the first pose all views accept is the answer.
  for (size_t i = 0; i < views.size(); ++i) {
    const GlobalSearchResult one = searchJointly(model, views.subspan(i, 1), search, refine);
    joint.seconds += one.seconds;
    joint.candidates_refined += one.candidates_refined;
    if (one.best.record.status == RegistrationStatus::Failed) continue;
    RefineResult all = refineViews(model, views, one.best.record.pose, refine);
    ++joint.candidates_refined;
    if (all.record.status == RegistrationStatus::Failed) continue;
    joint.best = std::move(all);
    joint.start_pose = one.best.record.pose;
    joint.centroid_lps = one.centroid_lps;
    return joint;
  }
  return joint;
}

GlobalSearchParams localSearchParams(const Eigen::Matrix4d& around) {
  GlobalSearchParams p;
  p.around_pose = around;
  p.shifted_candidates = 40;
  p.candidates = 6;
  p.polish_rounds = 1;
  p.candidate_loss_scale_px.reset();  // near the start: the refinement's own kernel
  return p;
}

bool searchable(const RefineResult& refused, const RefineParams& refine) {
  if (refused.record.status != RegistrationStatus::Failed) return false;
  // (A diverged refinement reports no fits: it is searched.)
  for (const ViewFit& f : refused.views)
    if (f.chance_inlier_fraction > refine.max_chance_inlier_fraction) return false;
  return true;
}

RefineResult searchNear(const VesselModel& model, std::span<const RegistrationView> views,
                        const Eigen::Matrix4d& start, const RefineParams& refine) {
  return globalPoseSearch(model, views, localSearchParams(start), refine).best;
}

RefineResult recoverNear(const VesselModel& model, std::span<const RegistrationView> views,
                         const Eigen::Matrix4d& start, const RefineParams& refine, bool* searched) {
  RefineResult r = refineViews(model, views, start, refine);
  if (searched) *searched = false;
  if (!searchable(r, refine)) return r;
  if (searched) *searched = true;
  RefineResult found = searchNear(model, views, start, refine);
  return found.record.status == RegistrationStatus::Failed ? r : found;
}

}  // namespace carmd
