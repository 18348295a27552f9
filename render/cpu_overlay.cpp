#include "render/cpu_overlay.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "core/mirror.hpp"
#include "render/depth_encoding.hpp"

namespace carmd {
namespace {

constexpr int kShift = 4;  // sub-pixel bits for cv drawing
constexpr double kSubpixel = 1 << kShift;

cv::Point subpixel(const Eigen::Vector2d& p) {
  return {static_cast<int>(std::lround(p.x() * kSubpixel)), static_cast<int>(std::lround(p.y() * kSubpixel))};
}
cv::Point pixel(const Eigen::Vector2d& p) {
  return {static_cast<int>(std::lround(p.x())), static_cast<int>(std::lround(p.y()))};
}

cv::Scalar toBgr(const Rgb& rgb, double scale = 1.0) {
  return {255.0 * rgb[2] * scale, 255.0 * rgb[1] * scale, 255.0 * rgb[0] * scale};
}

// Eq 8's D_near / D_far: the ROI sphere's depth span, else the model's extent.
std::pair<double, double> depthRange(const CarmView& view, const std::vector<Eigen::Vector3d>& pts,
                                     const Eigen::Vector3d& soi, const OverlayStyle& style) {
  if (style.roi_enabled) {
    const double d = view.depth(soi);
    return {d - style.roi_radius_mm, d + style.roi_radius_mm};
  }
  double lo = 1e300, hi = -1e300;
  for (const auto& p : pts) {
    lo = std::min(lo, view.depth(p));
    hi = std::max(hi, view.depth(p));
  }
  return {lo, hi};
}

struct SegmentStyle {
  cv::Scalar colour;
  int thickness;
};

SegmentStyle styleFor(const CarmView& view, const Eigen::Vector3d& mid, const Eigen::Vector3d& soi,
                      std::pair<double, double> range, const OverlayStyle& style, OverlayState state) {
  const bool inside_roi = !style.roi_enabled || (mid - soi).norm() <= style.roi_radius_mm;
  const double keep = inside_roi ? 1.0 : style.roi_outside_factor;
  if (state != OverlayState::Live) return {cv::Scalar(150, 150, 150) * keep, 1};  // never look live
  const double g = depthRatio(view.depth(mid), range.first, range.second);
  return {toBgr(encodeDepth(style.encoding, g), keep), inside_roi ? style.line_px : 1};
}

// Draws the centerlines into `img`, whose pixel (0, 0) is image pixel `origin`.
void drawModel(cv::Mat& img, const Eigen::Vector2d& origin, const CarmView& view,
               const std::vector<Eigen::Vector3d>& pts, const std::vector<std::pair<int, int>>& segments,
               const Eigen::Vector3d& soi, double soi_radius_mm, const OverlayStyle& style, OverlayState state,
               const Eigen::Matrix4d* reflect, const MirrorPose* front_of) {
  const auto range = depthRange(view, pts, soi, style);
  for (const auto& [a, b] : segments) {
    if (front_of) {  // only what lies in front of the mirror is reflected
      const Eigen::Vector3d n = front_of->normal();
      if (n.dot(pts[a] - front_of->center) <= 0 || n.dot(pts[b] - front_of->center) <= 0) continue;
    }
    const Eigen::Vector3d pa = reflect ? transformPoint(*reflect, pts[a]) : pts[a];
    const Eigen::Vector3d pb = reflect ? transformPoint(*reflect, pts[b]) : pts[b];
    if (view.depth(pa) <= 0 || view.depth(pb) <= 0) continue;
    // Colour by the unreflected point's depth: mirroring the depth vector and its
    // origin with M (§2.5) gives the same value, since M is an isometry.
    const SegmentStyle s = styleFor(view, 0.5 * (pts[a] + pts[b]), soi, range, style, state);
    cv::line(img, subpixel(view.project(pa) - origin), subpixel(view.project(pb) - origin), s.colour, s.thickness,
             cv::LINE_AA, kShift);
  }
  // The spot of interest (e.g. the aneurysm) as the outline of its sphere.
  const Eigen::Vector3d spot = reflect ? transformPoint(*reflect, soi) : soi;
  if (soi_radius_mm > 0 && view.depth(spot) > 0 && (!front_of || front_of->normal().dot(soi - front_of->center) > 0)) {
    const double radius_px = soi_radius_mm * view.angulation.sid_mm / view.depth(spot) / view.detector.spacing_col_mm;
    const SegmentStyle s = styleFor(view, soi, soi, range, style, state);
    cv::circle(img, subpixel(view.project(spot) - origin), static_cast<int>(std::lround(radius_px * kSubpixel)),
               s.colour, s.thickness, cv::LINE_AA, kShift);
  }
}

void drawPointer(cv::Mat& img, const Eigen::Vector2d& target, const cv::Scalar& colour) {
  const Eigen::Vector2d from = target + Eigen::Vector2d(-28, -28);
  cv::arrowedLine(img, pixel(from), pixel(target + Eigen::Vector2d(-5, -5)), colour, 2, cv::LINE_AA, 0, 0.3);
}

// The instrument's tip: a disc in its depth colour (Eq 8-11, like the vessel it is in)
// ringed in white so it reads over the vessels.
void drawTip(cv::Mat& img, const Eigen::Vector2d& at, const CarmView& view, const Eigen::Vector3d& tip,
             const std::vector<Eigen::Vector3d>& pts, const Eigen::Vector3d& soi, const OverlayStyle& style) {
  const double g = [&] {
    const auto range = depthRange(view, pts, soi, style);
    return depthRatio(view.depth(tip), range.first, range.second);
  }();
  cv::circle(img, subpixel(at), static_cast<int>(6 * kSubpixel), cv::Scalar(255, 255, 255), 2, cv::LINE_AA, kShift);
  cv::circle(img, subpixel(at), static_cast<int>(4 * kSubpixel), toBgr(encodeDepth(style.encoding, g)), cv::FILLED,
             cv::LINE_AA, kShift);
}

void drawMirror(cv::Mat& img, const OverlayInput& in, const std::vector<Eigen::Vector3d>& pts,
                const OverlayStyle& style, OverlayAnnotations& drawn) {
  const CarmView& view = *in.view;
  const MirrorFrame& mirror = *in.mirror;
  const MirrorPose& pose = mirror.pose;
  const Eigen::Vector3d ey = pose.axes.col(1) * pose.half_size_mm.x();
  const Eigen::Vector3d ez = pose.axes.col(2) * pose.half_size_mm.y();
  // The outline, and the four points the §3.4 arrows start from: the corners of a
  // rectangle, or the diagonals' ends on a circle.
  std::vector<Eigen::Vector3d> outline;
  const int n = style.mirror_circle ? 64 : 4;
  for (int i = 0; i < n; ++i) {
    const double a = std::numbers::pi / 4 + 2.0 * std::numbers::pi * i / n;
    outline.push_back(style.mirror_circle
                          ? Eigen::Vector3d(pose.center + std::cos(a) * ey + std::sin(a) * pose.axes.col(2) *
                                                                                pose.half_size_mm.x())
                          : Eigen::Vector3d(pose.center + (std::cos(a) > 0 ? ey : -ey) + (std::sin(a) > 0 ? ez : -ez)));
  }
  std::vector<cv::Point> poly;
  std::vector<Eigen::Vector2d> corners;
  for (int i = 0; i < n; ++i) {
    if (view.depth(outline[i]) <= 0) return;
    const Eigen::Vector2d p = view.project(outline[i]);
    poly.push_back(pixel(p));
    if (i % (n / 4) == 0) corners.push_back(p);
  }
  const cv::Rect box = cv::boundingRect(poly) & cv::Rect(0, 0, img.cols, img.rows);
  if (box.area() <= 0) return;

  // The face: darkened so the reflection reads clearly, reflection clipped to it.
  cv::Mat roi = img(box);
  cv::Mat mask = cv::Mat::zeros(box.size(), CV_8U);
  std::vector<cv::Point> local;
  for (const auto& p : poly) local.push_back(p - box.tl());
  cv::fillConvexPoly(mask, local, 255, cv::LINE_AA);
  if (style.cpu_layer) {
    cv::Mat face = roi * 0.3;
    if (mirror.valid && in.state != OverlayState::Hidden) {
      const Eigen::Matrix4d M = mirror.M();
      drawModel(face, Eigen::Vector2d(box.x, box.y), view, pts, in.model->segments, in.soi, in.soi_radius_mm, style,
                in.state, &M, &pose);
    }
    face.copyTo(roi, mask);
  }

  const bool live = in.state == OverlayState::Live;
  const cv::Scalar frame_colour = live && mirror.aligned ? cv::Scalar(255, 160, 40) : cv::Scalar(180, 180, 180);
  cv::polylines(img, poly, true, frame_colour, 2, cv::LINE_AA);
  for (const auto& p : outline) drawn.mirror_outline_px.push_back(view.project(p));
  // §3.4: small arrows at the corners pointing to the spot of interest.
  const Eigen::Vector2d soi_px = view.project(in.soi);
  for (const auto& c : corners) {
    const Eigen::Vector2d dir = (soi_px - c).normalized();
    cv::arrowedLine(img, pixel(c), pixel(c + 16.0 * dir), frame_colour, 1, cv::LINE_AA, 0, 0.4);
  }
  if (live && mirror.aligned) {
    drawn.mirrored_soi_px = view.project(transformPoint(mirror.M(), in.soi));
    drawPointer(img, *drawn.mirrored_soi_px, {40, 40, 255});
  }
  // The tip seen from the side: its reflection, where it lies in front of the mirror.
  if (live && mirror.valid && in.instrument_tip && pose.normal().dot(*in.instrument_tip - pose.center) > 0) {
    const Eigen::Vector3d reflected = transformPoint(mirror.M(), *in.instrument_tip);
    if (view.depth(reflected) > 0) {
      drawn.mirrored_instrument_px = view.project(reflected);
      drawTip(img, *drawn.mirrored_instrument_px, view, *in.instrument_tip, pts, in.soi, style);
    }
  }
}

void drawBanner(cv::Mat& img, OverlayState state, const std::string& text) {
  const cv::Scalar colour = state == OverlayState::Live    ? cv::Scalar(80, 220, 80)
                            : state == OverlayState::Stale ? cv::Scalar(0, 170, 255)
                                                           : cv::Scalar(60, 60, 255);
  const double scale = std::max(0.4, img.cols / 1400.0);
  const int thick = img.cols >= 1024 ? 2 : 1;
  const std::string line = std::string(toString(state)) + (text.empty() ? "" : ": " + text);
  cv::putText(img, line, {8, static_cast<int>(22 * scale / 0.4 * 0.6) + 8}, cv::FONT_HERSHEY_SIMPLEX, scale,
              colour, thick, cv::LINE_AA);
}

}  // namespace

const char* toString(OverlayState s) {
  switch (s) {
    case OverlayState::Live: return "live";
    case OverlayState::Stale: return "stale";
    case OverlayState::Hidden: return "hidden";
  }
  return "?";
}

void greyToBgr(const GreyImage& grey, double window, double level, cv::Mat& bgr) {
  const double max_value = grey.maxValue();
  if (window <= 0) {
    window = max_value + 1.0;
    level = window / 2.0;
  }
  // value -> 255 * (value - (level - window/2)) / window, saturated.
  const double alpha = 255.0 / window;
  const double beta = -alpha * (level - window / 2.0);
  const cv::Mat src(grey.height, grey.width, CV_16U, const_cast<std::uint16_t*>(grey.pixels.data()));
  cv::Mat grey8;
  src.convertTo(grey8, CV_8U, alpha, beta);
  cv::cvtColor(grey8, bgr, cv::COLOR_GRAY2BGR);
}

void compositeLayer(cv::Mat& bgr, const std::uint8_t* rgba, bool grey) {
  for (int r = 0; r < bgr.rows; ++r) {
    cv::Vec3b* out = bgr.ptr<cv::Vec3b>(r);
    const std::uint8_t* px = rgba + static_cast<size_t>(r) * bgr.cols * 4;
    for (int c = 0; c < bgr.cols; ++c, px += 4) {
      const int a = px[3];
      if (a == 0) continue;
      int red = px[0], green = px[1], blue = px[2];
      if (grey) red = green = blue = (77 * red + 150 * green + 29 * blue) >> 8;
      const int keep = 255 - a;
      out[c][0] = static_cast<std::uint8_t>(std::min(255, blue + (out[c][0] * keep + 127) / 255));
      out[c][1] = static_cast<std::uint8_t>(std::min(255, green + (out[c][1] * keep + 127) / 255));
      out[c][2] = static_cast<std::uint8_t>(std::min(255, red + (out[c][2] * keep + 127) / 255));
    }
  }
}

OverlayAnnotations drawOverlay(cv::Mat& bgr, const OverlayInput& in, const OverlayStyle& style) {
  OverlayAnnotations drawn;
  if (in.state != OverlayState::Hidden && in.view && in.model) {
    std::vector<Eigen::Vector3d> pts;
    pts.reserve(in.model->points.size());
    for (const auto& p : in.model->points) pts.push_back(transformPoint(in.model_to_patient, p));
    const CarmView& view = *in.view;
    if (style.cpu_layer)
      drawModel(bgr, Eigen::Vector2d::Zero(), view, pts, in.model->segments, in.soi, in.soi_radius_mm, style,
                in.state, nullptr, nullptr);
    if (in.state == OverlayState::Live && view.depth(in.soi) > 0) {
      drawn.soi_px = view.project(in.soi);
      drawPointer(bgr, *drawn.soi_px, {40, 40, 255});
    }
    if (in.state == OverlayState::Live && in.instrument_tip && view.depth(*in.instrument_tip) > 0) {
      drawn.instrument_px = view.project(*in.instrument_tip);
      drawTip(bgr, *drawn.instrument_px, view, *in.instrument_tip, pts, in.soi, style);
    }
    if (style.mirror_enabled && in.mirror) drawMirror(bgr, in, pts, style, drawn);
  }
  drawBanner(bgr, in.state, in.status_text);
  return drawn;
}

}  // namespace carmd
