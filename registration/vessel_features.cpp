#include "registration/vessel_features.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <utility>

#include "core/stats.hpp"

namespace carmd {
namespace {

// Grey values scaled to [0, 1] so thresholds do not depend on the bit depth.
cv::Mat normalisedFloat(const GreyImage& frame) {
  cv::Mat img(frame.height, frame.width, CV_32F);
  const float inv = 1.0f / static_cast<float>(frame.maxValue());
  for (int r = 0; r < frame.height; ++r) {
    float* row = img.ptr<float>(r);
    for (int c = 0; c < frame.width; ++c) row[c] = frame.at(c, r) * inv;
  }
  return img;
}

// Inside the circular shutter: pixels > 0, eroded so that the shutter's edge (a
// strong dark-bright step) never reads as a vessel.
cv::Mat shutterMask(const cv::Mat& raw_inside, int erode_px) {
  cv::Mat inside = raw_inside.clone();
  if (erode_px > 0) {
    const cv::Mat kernel = cv::getStructuringElement(cv::MORPH_ELLIPSE, {2 * erode_px + 1, 2 * erode_px + 1});
    cv::erode(inside, inside, kernel, {-1, -1}, 1, cv::BORDER_CONSTANT, 0);
  }
  return inside;
}

struct Vesselness {
  cv::Mat value;  // CV_32F, best response over scales
  cv::Mat angle;  // CV_32F, direction across the vessel (radians) at the best scale
};

// Frangi-like response for dark tubes: the large Hessian eigenvalue is positive
// across the vessel; scale-normalised by sigma^2 so scales compete fairly.
void accumulateScale(const cv::Mat& img, double sigma, double beta, Vesselness& best) {
  cv::Mat blurred, dxx, dyy, dxy;
  cv::GaussianBlur(img, blurred, {0, 0}, sigma, sigma, cv::BORDER_REPLICATE);
  cv::Sobel(blurred, dxx, CV_32F, 2, 0, 3, 1, 0, cv::BORDER_REPLICATE);
  cv::Sobel(blurred, dyy, CV_32F, 0, 2, 3, 1, 0, cv::BORDER_REPLICATE);
  cv::Sobel(blurred, dxy, CV_32F, 1, 1, 3, 0.25, 0, cv::BORDER_REPLICATE);  // the 3x3 mixed kernel sums to 4x
  const float s2 = static_cast<float>(sigma * sigma);
  const float inv_2b2 = static_cast<float>(1.0 / (2.0 * beta * beta));
  for (int r = 0; r < img.rows; ++r) {
    const float* a = dxx.ptr<float>(r);
    const float* c = dyy.ptr<float>(r);
    const float* b = dxy.ptr<float>(r);
    float* v = best.value.ptr<float>(r);
    float* th = best.angle.ptr<float>(r);
    for (int k = 0; k < img.cols; ++k) {
      const float root = std::sqrt((a[k] - c[k]) * (a[k] - c[k]) + 4.0f * b[k] * b[k]);
      const float l_large = 0.5f * (a[k] + c[k] + root);
      const float l_small = 0.5f * (a[k] + c[k] - root);
      if (l_large <= 0.0f || std::abs(l_small) >= l_large) continue;  // not a dark tube
      const float rb = l_small / l_large;
      const float response = s2 * l_large * std::exp(-rb * rb * inv_2b2);
      if (response > v[k]) {
        v[k] = response;
        th[k] = 0.5f * std::atan2(2.0f * b[k], a[k] - c[k]);  // eigenvector of l_large
      }
    }
  }
}

// A high percentile inside the shutter: robust to a few noisy peaks.
float percentileInside(const cv::Mat& value, const cv::Mat& inside, double q) {
  std::vector<float> vals;
  vals.reserve(static_cast<size_t>(cv::countNonZero(inside)));
  for (int r = 0; r < value.rows; ++r) {
    const float* v = value.ptr<float>(r);
    const unsigned char* m = inside.ptr<unsigned char>(r);
    for (int c = 0; c < value.cols; ++c)
      if (m[c]) vals.push_back(v[c]);
  }
  return percentile(std::move(vals), q, PercentileRank::Floor);
}

// The part of the frame the X-rays reach: non-zero pixels, less the dark regions
// (collimator blades, the detector's dark frame) that connect to the image border.
// Vessels are dark too but thin and mostly inside, so they survive.
cv::Mat exposedFieldOf(const cv::Mat& img, double dark_fraction) {
  const cv::Mat nonzero = img > 0.0f;
  cv::Mat blurred;
  cv::GaussianBlur(img, blurred, {0, 0}, 3.0, 3.0, cv::BORDER_REPLICATE);
  std::vector<float> vals(blurred.begin<float>(), blurred.end<float>());
  const float median = percentile(std::move(vals), 0.5, PercentileRank::Nearest);  // the upper median
  cv::Mat dark = blurred < static_cast<float>(dark_fraction) * median;
  cv::Mat labels;
  const int n = cv::connectedComponents(dark, labels, 8, CV_32S);
  std::vector<bool> touches(static_cast<size_t>(n), false);
  for (int c = 0; c < labels.cols; ++c) touches[labels.at<int>(0, c)] = touches[labels.at<int>(labels.rows - 1, c)] = true;
  for (int r = 0; r < labels.rows; ++r) touches[labels.at<int>(r, 0)] = touches[labels.at<int>(r, labels.cols - 1)] = true;
  cv::Mat field = nonzero.clone();
  for (int r = 0; r < labels.rows; ++r) {
    const int* l = labels.ptr<int>(r);
    const unsigned char* d = dark.ptr<unsigned char>(r);
    unsigned char* f = field.ptr<unsigned char>(r);
    for (int c = 0; c < labels.cols; ++c)
      if (d[c] && touches[static_cast<size_t>(l[c])]) f[c] = 0;
  }
  return field;
}

// Drops centreline fragments of fewer than min_px pixels (noise, not vessels) and
// lists the pixels of those of at least strong_px.
void dropShortFragments(cv::Mat& mask, int min_px, int strong_px, std::vector<cv::Point>& strong) {
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8, CV_32S);
  for (int r = 0; r < mask.rows; ++r) {
    const int* l = labels.ptr<int>(r);
    unsigned char* m = mask.ptr<unsigned char>(r);
    for (int c = 0; c < mask.cols; ++c) {
      if (!m[c] || l[c] <= 0 || l[c] >= n) continue;
      const int area = stats.at<int>(l[c], cv::CC_STAT_AREA);
      if (area < min_px) m[c] = 0;
      else if (area >= strong_px) strong.emplace_back(c, r);
    }
  }
}

std::vector<cv::Point> gridInside(const cv::Mat& mask, int step) {
  std::vector<cv::Point> out;
  step = std::max(1, step);
  for (int r = step / 2; r < mask.rows; r += step)
    for (int c = step / 2; c < mask.cols; c += step)
      if (mask.at<unsigned char>(r, c)) out.emplace_back(c, r);
  return out;
}

// Non-maximum suppression across the vessel: the ridge of the response is the centreline.
cv::Mat centreline(const Vesselness& ves, const cv::Mat& inside, float threshold) {
  cv::Mat mask = cv::Mat::zeros(ves.value.size(), CV_8U);
  const int rows = ves.value.rows, cols = ves.value.cols;
  for (int r = 1; r + 1 < rows; ++r) {
    const float* v = ves.value.ptr<float>(r);
    const float* th = ves.angle.ptr<float>(r);
    const unsigned char* in = inside.ptr<unsigned char>(r);
    unsigned char* out = mask.ptr<unsigned char>(r);
    for (int c = 1; c + 1 < cols; ++c) {
      if (!in[c] || v[c] < threshold) continue;
      const int dc = static_cast<int>(std::lround(std::cos(th[c])));
      const int dr = static_cast<int>(std::lround(std::sin(th[c])));
      const float ahead = ves.value.at<float>(r + dr, c + dc);
      const float behind = ves.value.at<float>(r - dr, c - dc);
      if (v[c] >= ahead && v[c] > behind) out[c] = 255;
    }
  }
  return mask;
}

// A level padded on every side; the distance keeps growing outside the image.
cv::Mat paddedLevel(const cv::Mat& distance, int pad, double slope) {
  const int rows = distance.rows, cols = distance.cols;
  cv::Mat out(rows + 2 * pad, cols + 2 * pad, CV_64F);
  for (int r = 0; r < out.rows; ++r) {
    const int ir = std::clamp(r - pad, 0, rows - 1);
    const double dr = r - pad - ir;
    const double* src = distance.ptr<double>(ir);
    double* dst = out.ptr<double>(r);
    for (int c = 0; c < out.cols; ++c) {
      const int ic = std::clamp(c - pad, 0, cols - 1);
      const double dc = c - pad - ic;
      const double beyond = (dr == 0.0 && dc == 0.0) ? 0.0 : std::hypot(dr, dc);  // hypot is slow: pad only
      dst[c] = src[ic] + slope * beyond;
    }
  }
  return out;
}

// Level 0 from the mask; coarser levels by area averaging (a smooth, wider basin),
// their values rescaled to level px.
void buildPyramid(const cv::Mat& mask, int levels, FeatureMaps& maps) {
  cv::Mat dist32;
  cv::distanceTransform(mask == 0, dist32, cv::DIST_L2, cv::DIST_MASK_PRECISE, CV_32F);
  cv::Mat level;
  dist32.convertTo(level, CV_64F);
  maps.distance.push_back(level);
  maps.scale.push_back(1.0);
  for (int l = 1; l < levels; ++l) {
    const cv::Mat& prev = maps.distance.back();
    cv::Mat half;
    cv::resize(prev, half, {(prev.cols + 1) / 2, (prev.rows + 1) / 2}, 0, 0, cv::INTER_AREA);
    maps.distance.push_back(half * 0.5);
    maps.scale.push_back(maps.scale.back() * 0.5);
  }
}

}  // namespace

FeatureMaps computeFeatureMaps(const GreyImage& frame, const FeatureParams& params, const cv::Mat& exposed_field) {
  FeatureMaps maps;
  if (frame.width <= 2 || frame.height <= 2 || frame.pixels.size() != static_cast<size_t>(frame.width) * frame.height)
    return maps;
  cv::Mat img = normalisedFloat(frame);
  const double max_sigma = params.sigmas_px.empty() ? 0.0 : *std::max_element(params.sigmas_px.begin(), params.sigmas_px.end());
  cv::Mat raw_inside = exposedFieldOf(img, params.collimator_fraction);
  if (!exposed_field.empty() && exposed_field.size() == raw_inside.size()) raw_inside &= exposed_field != 0;
  const int shutter_pixels = cv::countNonZero(raw_inside);
  if (shutter_pixels == 0) return maps;
  // Outside the shutter takes the mean inside value so blurring sees no step there.
  img.setTo(cv::mean(img, raw_inside)[0], ~raw_inside);
  const cv::Mat inside = shutterMask(raw_inside, params.shutter_erode_px + static_cast<int>(std::ceil(2.0 * max_sigma)));

  Vesselness ves{cv::Mat::zeros(img.size(), CV_32F), cv::Mat::zeros(img.size(), CV_32F)};
  for (double sigma : params.sigmas_px) accumulateScale(img, sigma, params.blobness_beta, ves);

  maps.field_mask = inside;
  const float top = percentileInside(ves.value, inside, 0.999);
  const float threshold = std::max(static_cast<float>(params.min_vesselness), static_cast<float>(params.threshold_frac) * top);
  maps.vessel_mask = centreline(ves, inside, threshold);
  dropShortFragments(maps.vessel_mask, params.min_centreline_px, params.strong_centreline_px, maps.strong_centreline);
  maps.field_samples = gridInside(inside, params.field_sample_step_px);
  maps.vessel_fraction = static_cast<double>(cv::countNonZero(maps.vessel_mask)) / shutter_pixels;
  if (maps.vessel_fraction > 0.0) {
    buildPyramid(maps.vessel_mask, std::max(1, params.levels), maps);
    maps.pad_px = std::max(0, params.pad_px);
    maps.pad_slope = params.pad_slope;
    for (const cv::Mat& level : maps.distance) maps.padded.push_back(paddedLevel(level, maps.pad_px, maps.pad_slope));
  }
  return maps;
}

}  // namespace carmd
