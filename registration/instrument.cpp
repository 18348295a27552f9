#include "registration/instrument.hpp"

#include <Eigen/Geometry>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <deque>
#include <limits>

namespace carmd {
namespace {

// Breadth-first over one component's pixels (8-connected): the step counts from
// `from`, and each pixel's predecessor on a shortest way back.
struct Sweep {
  cv::Mat dist;  // CV_32S, -1 outside the component
  cv::Mat from;  // CV_32S: row * width + col of the predecessor
  cv::Point farthest;
};

Sweep sweep(const cv::Mat& labels, int label, cv::Point start) {
  Sweep s{cv::Mat(labels.size(), CV_32S, cv::Scalar(-1)), cv::Mat(labels.size(), CV_32S, cv::Scalar(-1)), start};
  std::deque<cv::Point> queue{start};
  s.dist.at<int>(start) = 0;
  int best = 0;
  while (!queue.empty()) {
    const cv::Point p = queue.front();
    queue.pop_front();
    const int d = s.dist.at<int>(p);
    if (d > best) {
      best = d;
      s.farthest = p;
    }
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const cv::Point q(p.x + dx, p.y + dy);
        if ((dx == 0 && dy == 0) || q.x < 0 || q.y < 0 || q.x >= labels.cols || q.y >= labels.rows) continue;
        if (labels.at<int>(q) != label || s.dist.at<int>(q) >= 0) continue;
        s.dist.at<int>(q) = d + 1;
        s.from.at<int>(q) = p.y * labels.cols + p.x;
        queue.push_back(q);
      }
  }
  return s;
}

Eigen::Vector2d toEigen(cv::Point p) { return {p.x, p.y}; }

constexpr int kMinPiecePx = 6;  // smaller dark specks are noise, not a piece of wire
// Wire within twice the closing's width of its end, over what a straight end of the
// wire's width leaves there: more is a wire folded over itself.
constexpr double kFoldedEnd = 1.0;  // (straight ends seen: 0.75-0.85; a curled end: 1.2)
// Several vessels along the tip's ray: the one the ray meets within this fraction of
// its radius from the centreline is taken when every other is met no closer than
// kGrazingScore of its radius (near or beyond its wall).
constexpr double kCentralScore = 0.5;
// The vessel holding the tip must cross the ray at 20 degrees or more: a detection
// 0.3 mm off across the ray is then at most 0.8 mm off along the vessel.
constexpr double kMinSinToRay = 0.342;
constexpr double kGrazingScore = 1.0;

// Closest approach of the line source + t dir (t > 0) to the segment a-b: the point on
// the segment, its parameter (0..1) and the distance.
struct Approach {
  Eigen::Vector3d on_segment;
  double w = 0;
  double distance = 0;
};

Approach approach(const Eigen::Vector3d& source, const Eigen::Vector3d& dir, const Eigen::Vector3d& a,
                  const Eigen::Vector3d& b) {
  const Eigen::Vector3d ab = b - a;
  const double len2 = ab.squaredNorm();
  const Eigen::Vector3d w0 = a - source;
  // Minimise |a + w ab - (source + t dir)| over w in [0, 1] (dir unit): t = dir.(a + w ab - source).
  const Eigen::Vector3d perp_ab = ab - dir * dir.dot(ab);
  const Eigen::Vector3d perp_w0 = w0 - dir * dir.dot(w0);
  double w = perp_ab.squaredNorm() > 1e-12 * std::max(len2, 1e-12) ? -perp_w0.dot(perp_ab) / perp_ab.squaredNorm() : 0;
  w = std::clamp(w, 0.0, 1.0);
  const Eigen::Vector3d q = a + w * ab;
  const Eigen::Vector3d off = (q - source) - dir * dir.dot(q - source);
  return {q, w, off.norm()};
}

// Distance from p to the 2D segment a-b.
double segmentDistance(const Eigen::Vector2d& p, const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double w = len2 > 0 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return (a + w * ab - p).norm();
}

}  // namespace

TipDetection detectTip(const GreyImage& frame, const InstrumentParams& params,
                       const std::optional<Eigen::Vector2d>& previous_tip_px) {
  TipDetection out;
  if (frame.width <= 0 || frame.height <= 0) {
    out.reason = "no frame";
    return out;
  }
  cv::Mat grey(frame.height, frame.width, CV_16U, const_cast<std::uint16_t*>(frame.pixels.data()));
  cv::Mat image;
  grey.convertTo(image, CV_32F, 1.0 / frame.maxValue());
  // The exposed field: where most of the neighbourhood is lit, away from the shutter's
  // edge (the wire itself may be black: an opaque wire in a filled vessel).
  const int k = params.max_width_px | 1;
  cv::Mat lit = grey > 0, lit_fraction, field;
  cv::boxFilter(lit, lit_fraction, CV_32F, cv::Size(4 * k + 1, 4 * k + 1), cv::Point(-1, -1), true,
                cv::BORDER_CONSTANT);
  field = lit_fraction > (255.0 * 0.6);
  cv::erode(field, field, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(5, 5)));
  cv::Mat field_padded, border_distance;
  cv::copyMakeBorder(field, field_padded, 1, 1, 1, 1, cv::BORDER_CONSTANT, cv::Scalar(0));
  cv::distanceTransform(field_padded, border_distance, cv::DIST_L2, 3);
  border_distance = border_distance(cv::Rect(1, 1, frame.width, frame.height));
  const auto at_border = [&](const Eigen::Vector2d& p) {
    return border_distance.at<float>(static_cast<int>(p.y()), static_cast<int>(p.x())) <= params.border_px;
  };

  // Dark and narrower than the closing's element: the wire; the vessels are wider.
  // `closed` is the background the wire lies on.
  cv::GaussianBlur(image, image, cv::Size(0, 0), 1.0);
  cv::Mat closed;
  cv::morphologyEx(image, closed, cv::MORPH_CLOSE, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(k, k)));
  cv::Mat mask = (closed - image) >= params.min_darkening;
  mask &= field;
  // A place too dark for the wire to show on (contrast on a saturated display).
  const auto hides_wire = [&](const Eigen::Vector2d& q) {
    const cv::Point p(static_cast<int>(std::lround(q.x())), static_cast<int>(std::lround(q.y())));
    return p.x >= 0 && p.y >= 0 && p.x < frame.width && p.y < frame.height && field.at<std::uint8_t>(p) &&
           closed.at<float>(p) < 1.2 * params.min_darkening;
  };

  // The pieces of wire: each component's way from end to end, swept within its box
  // (noise leaves many specks: those too small to be wire are not swept).
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8, CV_32S);
  std::vector<std::vector<Eigen::Vector2d>> pieces;
  std::vector<int> piece_area;
  for (int l = 1; l < n; ++l) {
    if (stats.at<int>(l, cv::CC_STAT_AREA) < kMinPiecePx) continue;
    const cv::Rect box(stats.at<int>(l, cv::CC_STAT_LEFT), stats.at<int>(l, cv::CC_STAT_TOP),
                       stats.at<int>(l, cv::CC_STAT_WIDTH), stats.at<int>(l, cv::CC_STAT_HEIGHT));
    const cv::Mat local = labels(box);
    cv::Point seed(-1, -1);
    for (int r = 0; r < local.rows && seed.x < 0; ++r)
      for (int c = 0; c < local.cols; ++c)
        if (local.at<int>(r, c) == l) {
          seed = cv::Point(c, r);
          break;
        }
    const Sweep first = sweep(local, l, seed);
    const Sweep second = sweep(local, l, first.farthest);
    std::vector<Eigen::Vector2d> piece;
    for (cv::Point p = second.farthest;;) {
      piece.push_back(toEigen(p + box.tl()));
      const int f = second.from.at<int>(p);
      if (f < 0) break;
      p = cv::Point(f % local.cols, f / local.cols);
    }
    pieces.push_back(std::move(piece));
    piece_area.push_back(stats.at<int>(l, cv::CC_STAT_AREA));
  }
  // The wire starts where it enters the field (the longest piece that does), else
  // (its entry in view) at the end away from the last tip.
  int start = -1;
  bool reversed = false;
  for (size_t i = 0; i < pieces.size(); ++i) {
    const bool a = at_border(pieces[i].front()), b = at_border(pieces[i].back());
    if ((a || b) && static_cast<int>(pieces[i].size()) >= params.min_length_px &&
        (start < 0 || pieces[i].size() > pieces[static_cast<size_t>(start)].size())) {
      start = static_cast<int>(i);
      reversed = b && !a;
    }
  }
  if (start < 0 && previous_tip_px) {
    for (size_t i = 0; i < pieces.size(); ++i)
      if (static_cast<int>(pieces[i].size()) >= params.min_length_px &&
          (start < 0 || pieces[i].size() > pieces[static_cast<size_t>(start)].size()))
        start = static_cast<int>(i);
    if (start >= 0)
      reversed = (pieces[static_cast<size_t>(start)].back() - *previous_tip_px).norm() >
                 (pieces[static_cast<size_t>(start)].front() - *previous_tip_px).norm();
  }
  if (start < 0) {
    const bool any = std::any_of(pieces.begin(), pieces.end(),
                                 [&](const auto& p) { return static_cast<int>(p.size()) >= params.min_length_px; });
    out.reason = any ? "the wire's entry is in the field: which end is the tip is not known yet"
                     : "no instrument in the frame";
    return out;
  }
  // From the entry towards the tip: wire_px holds the way, entry first (reversed at the end).
  std::vector<Eigen::Vector2d> wire = pieces[static_cast<size_t>(start)];
  if (reversed) std::reverse(wire.begin(), wire.end());  // its entry was its last pixel
  if (at_border(wire.front()) && at_border(wire.back()) && wire.size() > 1) {
    out.reason = "the tip is outside the field";
    return out;
  }
  // Where the wire crosses something too dark to show it, it goes on beyond in line:
  // the next piece whose end lies ahead across a gap that could hide it.
  std::vector<bool> used(pieces.size(), false);
  used[static_cast<size_t>(start)] = true;
  const auto direction = [&] {
    const size_t back = std::min<size_t>(wire.size() - 1, 2 * static_cast<size_t>(k));
    return Eigen::Vector2d((wire.back() - wire[wire.size() - 1 - back]).normalized());
  };
  for (;;) {
    const Eigen::Vector2d end = wire.back(), dir = direction();
    int next = -1;
    bool next_reversed = false;
    double best = 1e9;
    for (size_t i = 0; i < pieces.size(); ++i) {
      if (used[i]) continue;
      for (bool rev : {false, true}) {
        const Eigen::Vector2d p = rev ? pieces[i].back() : pieces[i].front();
        const Eigen::Vector2d gap = p - end;
        const double len = gap.norm();
        if (len > params.max_gap_px || len >= best) continue;
        if (len > 3 && gap.dot(dir) < std::cos(M_PI / 4) * len) continue;
        bool hidden = len <= 3;
        for (double t = 0.25; t < 1 && !hidden; t += 0.25) hidden = hides_wire(end + t * gap);
        if (!hidden) continue;
        best = len;
        next = static_cast<int>(i);
        next_reversed = rev;
      }
    }
    if (next < 0) break;
    used[static_cast<size_t>(next)] = true;
    std::vector<Eigen::Vector2d> piece = pieces[static_cast<size_t>(next)];
    if (next_reversed) std::reverse(piece.begin(), piece.end());  // from its end nearest the wire
    wire.insert(wire.end(), piece.begin(), piece.end());
  }
  // Where the wire ends may be where it vanishes into something too dark to show it:
  // then its tip is not known.
  const Eigen::Vector2d end = wire.back(), dir = direction();
  for (int d = 2; d <= 2 * k; ++d)
    if (hides_wire(end + d * dir)) {
      out.reason = "the wire runs into a region too dark to show it (contrast): its tip may lie beyond";
      return out;
    }
  // A wire that curls back over itself near its end (its vessel turning towards the
  // beam) hides where it ends: far more wire lies around the end than a straight end
  // of its width leaves.
  {
    const double width = static_cast<double>(piece_area[static_cast<size_t>(start)]) /
                         static_cast<double>(pieces[static_cast<size_t>(start)].size());
    const int r = 2 * k;
    int around = 0;
    for (int dy = -r; dy <= r; ++dy)
      for (int dx = -r; dx <= r; ++dx) {
        const int x = static_cast<int>(end.x()) + dx, y = static_cast<int>(end.y()) + dy;
        if (dx * dx + dy * dy <= r * r && x >= 0 && y >= 0 && x < frame.width && y < frame.height &&
            mask.at<std::uint8_t>(y, x))
          ++around;
      }
    if (around > kFoldedEnd * width * r) {
      out.reason = "the wire curls over itself near its end: where it ends cannot be seen";
      return out;
    }
  }
  if (at_border(end)) {
    out.reason = "the tip is outside the field";
    return out;
  }
  std::reverse(wire.begin(), wire.end());
  out.tip_px = wire.front();
  out.wire_px = std::move(wire);
  return out;
}

InstrumentRecord backProjectTip(const TipDetection& tip, const CarmView& view, const VesselModel& model,
                                const Eigen::Matrix4d& pose, const InstrumentParams& params,
                                const std::optional<Eigen::Vector3d>& previous_tip_mm, int frames_since_prior) {
  InstrumentRecord rec;
  rec.tip_px = tip.tip_px;
  if (!tip.tip_px) {
    rec.reason = tip.reason;
    return rec;
  }
  // Everything in the model's frame: its points stay where they are.
  const CarmView mv = viewInModelFrame(view, pose);
  const Eigen::Vector3d dir = (mv.detectorPoint(tip.tip_px->x(), tip.tip_px->y()) - mv.source).normalized();
  const Eigen::Matrix4d inv = pose.inverse();
  // (Not an optional: GCC 12 cannot see an optional Eigen vector initialised.)
  const bool has_prior = previous_tip_mm.has_value();
  const Eigen::Vector3d prior =
      has_prior ? Eigen::Vector3d((inv * previous_tip_mm->homogeneous()).hnormalized()) : Eigen::Vector3d::Zero();

  struct Candidate {
    Eigen::Vector3d point;  // on the centreline, model frame
    double score;           // distance / radius: smaller holds the tip better
    size_t segment;
    double w;               // where on it (0: its first point)
    double sin_to_ray;      // of the angle between the vessel and the ray
  };
  std::vector<Candidate> candidates;
  for (size_t s = 0; s < model.segments.size(); ++s) {
    const auto [i, j] = model.segments[s];
    const Eigen::Vector3d& a = model.points[static_cast<size_t>(i)];
    const Eigen::Vector3d& b = model.points[static_cast<size_t>(j)];
    const Approach ap = approach(mv.source, dir, a, b);
    const double radius = (1 - ap.w) * model.radii_mm[static_cast<size_t>(i)] + ap.w * model.radii_mm[static_cast<size_t>(j)];
    if (ap.distance <= radius + params.radius_tolerance_mm)
      candidates.push_back({ap.on_segment, ap.distance / std::max(radius, 0.1), s, ap.w,
                            (b - a).normalized().cross(dir).norm()});
  }
  if (candidates.empty()) {
    rec.reason = "no vessel of the model along the tip's ray";
    return rec;
  }
  // Along the tree: how far each point is from a place (segment, w), up to `limit`.
  std::vector<std::vector<size_t>> at_point(model.points.size());
  for (size_t s = 0; s < model.segments.size(); ++s) {
    at_point[static_cast<size_t>(model.segments[s].first)].push_back(s);
    at_point[static_cast<size_t>(model.segments[s].second)].push_back(s);
  }
  const auto length = [&](size_t s) {
    return (model.points[static_cast<size_t>(model.segments[s].second)] -
            model.points[static_cast<size_t>(model.segments[s].first)]).norm();
  };
  auto reachFrom = [&](size_t segment, double w, double limit) {
    std::vector<double> reach(model.points.size(), std::numeric_limits<double>::infinity());
    const auto [i0, j0] = model.segments[segment];
    reach[static_cast<size_t>(i0)] = w * length(segment);
    reach[static_cast<size_t>(j0)] = (1 - w) * length(segment);
    std::deque<size_t> queue{static_cast<size_t>(i0), static_cast<size_t>(j0)};
    while (!queue.empty()) {
      const size_t p = queue.front();
      queue.pop_front();
      for (size_t s : at_point[p]) {
        const auto [i, j] = model.segments[s];
        const size_t q = static_cast<size_t>(static_cast<size_t>(i) == p ? j : i);
        const double r = reach[p] + length(s);
        if (r < reach[q] && r <= limit) {
          reach[q] = r;
          queue.push_back(q);
        }
      }
    }
    return reach;
  };
  // The vessel around a place: the segments within near_mm of it along the tree (not
  // through space, where another vessel may pass close by).
  auto neighbourhood = [&](const Candidate& c) {
    const std::vector<double> reach = reachFrom(c.segment, c.w, params.near_mm);
    std::vector<size_t> out;
    for (size_t s = 0; s < model.segments.size(); ++s)
      if (s == c.segment || reach[static_cast<size_t>(model.segments[s].first)] <= params.near_mm ||
          reach[static_cast<size_t>(model.segments[s].second)] <= params.near_mm)
        out.push_back(s);
    return out;
  };

  // The wire behind the tip must run in the place's vessel, as projected.
  const double spacing = std::max(view.detector.spacing_col_mm, view.detector.spacing_row_mm);
  auto supported = [&](const Candidate& c) {
    const std::vector<size_t> near = neighbourhood(c);
    const double px_per_mm = view.angulation.sid_mm / std::max(mv.depth(c.point), 1.0) / spacing;
    const double support_px = params.support_mm * px_per_mm;
    int on = 0, total = 0;
    for (size_t k = 0; k < tip.wire_px.size() && static_cast<double>(k) <= support_px; ++k) {
      const Eigen::Vector2d& w = tip.wire_px[k];
      ++total;
      for (size_t s : near) {
        const auto [i, j] = model.segments[s];
        const Eigen::Vector3d& a = model.points[static_cast<size_t>(i)];
        const Eigen::Vector3d& b = model.points[static_cast<size_t>(j)];
        const double r_px = std::max(model.radii_mm[static_cast<size_t>(i)], model.radii_mm[static_cast<size_t>(j)]) * px_per_mm;
        if (segmentDistance(w, mv.project(a), mv.project(b)) <= r_px + params.radius_tolerance_mm * px_per_mm + 1.0) {
          ++on;
          break;
        }
      }
    }
    return total > 0 && on >= params.min_support * total;
  };
  // Every vessel along the ray that carries the wire; one place per vessel (its
  // neighbouring segments give the same place).
  std::sort(candidates.begin(), candidates.end(), [](const Candidate& x, const Candidate& y) { return x.score < y.score; });
  // One vessel's neighbouring segments give the same place: segments within 3 mm of
  // each other along one unbranched stretch of vessel (not across a bifurcation,
  // where siblings meet).
  const auto sameVessel = [&](size_t x, size_t y) {
    if (x == y) return true;
    for (int end : {model.segments[x].first, model.segments[x].second}) {
      size_t s = x;
      double way = 0;
      for (int p = end; at_point[static_cast<size_t>(p)].size() == 2 && way <= 3.0;) {
        const auto& both = at_point[static_cast<size_t>(p)];
        s = both[0] == s ? both[1] : both[0];
        if (s == y) return true;
        way += length(s);
        p = model.segments[s].first == p ? model.segments[s].second : model.segments[s].first;
      }
    }
    return false;
  };
  std::vector<Candidate> held;
  for (const Candidate& c : candidates)
    if (std::none_of(held.begin(), held.end(), [&](const Candidate& h) { return sameVessel(h.segment, c.segment); }) &&
        supported(c))
      held.push_back(c);
  if (held.empty()) {
    rec.reason = "the wire does not run in any vessel of the model along the tip's ray";
    return rec;
  }
  std::vector<Candidate> reachable = held;
  if (has_prior) {
    // The tip moves along its vessel: the places within max_step_mm per frame of the
    // last one along the tree are where it can be now. The last tip lies on every
    // segment passing within 0.5 mm of it (at a bifurcation, each branch); the way
    // along the tree is measured from all of them.
    std::vector<std::pair<size_t, double>> last;  // segment, w
    std::vector<double> last_distance(model.segments.size());
    double nearest = std::numeric_limits<double>::infinity();
    std::vector<double> w_of(model.segments.size());
    for (size_t s = 0; s < model.segments.size(); ++s) {
      const Eigen::Vector3d& a = model.points[static_cast<size_t>(model.segments[s].first)];
      const Eigen::Vector3d ab = model.points[static_cast<size_t>(model.segments[s].second)] - a;
      w_of[s] = ab.squaredNorm() > 0 ? std::clamp((prior - a).dot(ab) / ab.squaredNorm(), 0.0, 1.0) : 0.0;
      last_distance[s] = (a + w_of[s] * ab - prior).norm();
      nearest = std::min(nearest, last_distance[s]);
    }
    const double limit = params.max_step_mm * std::max(1, frames_since_prior);
    std::vector<double> reach(model.points.size(), std::numeric_limits<double>::infinity());
    for (size_t s = 0; s < model.segments.size(); ++s)
      if (last_distance[s] <= nearest + 0.5) {
        const std::vector<double> r = reachFrom(s, w_of[s], limit);
        for (size_t p = 0; p < reach.size(); ++p) reach[p] = std::min(reach[p], r[p]);
        last.emplace_back(s, w_of[s]);
      }
    const auto from_last = [&](const Candidate& c) {
      double d = std::numeric_limits<double>::infinity();
      for (const auto& [s, w] : last)
        if (s == c.segment) d = std::min(d, std::abs(c.w - w) * length(s));
      const auto [i, j] = model.segments[c.segment];
      return std::min({d, reach[static_cast<size_t>(i)] + c.w * length(c.segment),
                       reach[static_cast<size_t>(j)] + (1 - c.w) * length(c.segment)});
    };
    reachable.clear();
    for (const Candidate& c : held)
      if (from_last(c) <= limit) reachable.push_back(c);
    if (reachable.empty()) {
      rec.reason = "the tip jumped from where it was tracked (no vessel it could have moved to holds it)";
      return rec;
    }
  }
  // Of several vessels along the ray, one whose centreline the ray meets (the tip is
  // in its lumen, well inside) while every other only grazes its wall holds the tip
  // (`held`, and so `reachable`, keep the candidates' order: best score first).
  if (reachable.size() > 1 && !(reachable[0].score <= kCentralScore && reachable[1].score >= kGrazingScore)) {
    rec.reason = "ambiguous: vessels at several depths hold the tip";
    return rec;
  }
  if (reachable[0].score > kGrazingScore) {
    rec.reason = "the tip's ray only grazes a vessel's wall";
    return rec;
  }
  // A vessel running along the ray: where along it the tip is, one view cannot say (a
  // pixel off across the ray is 1/tan of that along the vessel).
  if (reachable[0].sin_to_ray < kMinSinToRay) {
    rec.reason = "the vessel runs along the tip's ray: where along it the tip is cannot be seen";
    return rec;
  }
  const Candidate* chosen = &reachable[0];
  rec.tracked = true;
  rec.tip_mm = (pose * chosen->point.homogeneous()).hnormalized();
  return rec;
}

InstrumentRecord InstrumentTracker::update(const GreyImage& frame, const CarmView& view, const VesselModel& model,
                                           const Eigen::Matrix4d& pose, bool pose_live) {
  const TipDetection tip = detectTip(frame, params_, last_px_);
  InstrumentRecord rec;
  if (!pose_live) {
    rec.tip_px = tip.tip_px;
    rec.reason = "registration not live";
  } else {
    rec = backProjectTip(tip, view, model, pose, params_, last_mm_, lost_frames_ + 1);
  }
  if (rec.tracked) {
    last_px_ = rec.tip_px;
    last_mm_ = rec.tip_mm;
    lost_frames_ = 0;
  } else if (++lost_frames_ > kPriorFrames) {
    // A prior this old says nothing of where the tip is now.
    last_px_.reset();
    last_mm_.reset();
  }
  return rec;
}

}  // namespace carmd
