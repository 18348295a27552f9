#pragma once
// 2D vessel features of an X-ray frame for 2D/3D registration: multi-scale
// Hessian vesselness (dark tubes on a bright background) inside the shutter,
// thinned to a centreline mask, and its distance transform on a small pyramid.
#include <opencv2/core.hpp>
#include <vector>

#include "core/image.hpp"

namespace carmd {

struct FeatureParams {
  // Gaussian scales of the Hessian, full-res px. The simulator's vessels are 4-12 px
  // in radius at 0.3 mm pitch, so the largest scale reaches past the brief's ~4 px.
  std::vector<double> sigmas_px = {1.5, 3.0, 5.0};
  double blobness_beta = 0.5;      // Frangi's beta: suppresses blobs (|l1| ~ |l2|)
  double threshold_frac = 0.08;    // centreline threshold: fraction of the 99.9th percentile
  double min_vesselness = 0.004;   // absolute floor (normalised grey units): flat frames give none
  int shutter_erode_px = 4;        // plus 2 * largest sigma, keeps the shutter edge out
  // Collimator blades and dark frame borders: smoothed pixels darker than this
  // fraction of the median that connect to the image border are outside the field.
  double collimator_fraction = 0.45;
  int min_centreline_px = 4;       // shorter 8-connected centreline fragments are noise
  int levels = 3;                  // pyramid levels, each half the previous
  // Each level is also kept padded for the solver's interpolation: pad_px level px
  // on every side whose distance keeps growing (border value + pad_slope * the way
  // beyond the border), so a point that leaves the image is pulled back.
  int pad_px = 32;
  double pad_slope = 1.0;
  // Centreline fragments at least this long are "strong": vessels, not noise ridges.
  // What the projected model must explain (the image side of the quality check).
  int strong_centreline_px = 20;
  int field_sample_step_px = 8;    // grid of field pixels: what a random pose would score
};

struct FeatureMaps {
  std::vector<cv::Mat> distance;  // per level, CV_64F: px (at that level) to the nearest centreline pixel
  std::vector<double> scale;      // level px per full-res px: 1, 0.5, 0.25...
  std::vector<cv::Mat> padded;    // per level, CV_64F: distance with pad_px on every side (continuous)
  int pad_px = 0;
  double pad_slope = 1.0;         // also applies beyond the padded grid
  cv::Mat vessel_mask;            // CV_8U full-res centreline mask (255 = centreline)
  cv::Mat field_mask;             // CV_8U full-res, 255 where vessels can be detected (eroded shutter)
  double vessel_fraction = 0.0;   // centreline pixels / pixels inside the shutter
  std::vector<cv::Point> strong_centreline;  // pixels of the long centreline fragments
  std::vector<cv::Point> field_samples;      // a regular grid over field_mask
};

// An empty frame (or one without any pixel inside a shutter) gives maps with
// vessel_fraction 0 and no distance levels. `exposed_field` (CV_8U, non-zero inside),
// when given, is the shutter the recording states (DICOM XA); it is intersected with
// what the frame itself shows.
FeatureMaps computeFeatureMaps(const GreyImage& frame, const FeatureParams& params = {},
                               const cv::Mat& exposed_field = {});

}  // namespace carmd
