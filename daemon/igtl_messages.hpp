#pragma once
// The OpenIGTLink messages carmd sends, packed by the reference library
// (Debian's libopenigtlink 1.11, protocol 2, header version 1) into the bytes that
// go on the wire. Pure functions: the same inputs give the same bytes (the golden
// tests hold them). OpenIGTLink and 3D Slicer speak RAS; carmd's patient and
// model frames are LPS, so every position and matrix is converted here, once.
#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <string>

#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/time.hpp"
#include "core/vessel_model.hpp"

namespace carmd::igtl {

// OpenIGTLink STATUS codes (the protocol's table) carmd uses.
enum class StatusCode : std::uint16_t {
  Ok = 1,
  NotReady = 13,
  TimeOut = 7,
  Disabled = 15,
  HardwareFailure = 18,
  ShuttingDown = 19,
};

// The X-ray source's pose (LPS): at the focal spot, its axes the rows of the view's
// rotation R (-u, v, the beam): a proper rotation, x against the detector's columns.
Eigen::Matrix4d sourcePose(const CarmView& view);

// LPS <-> RAS: x and y change sign (the same map both ways).
Eigen::Vector3d rasFromLps(const Eigen::Vector3d& p);
// A rigid map between two LPS frames, as the same map between their RAS twins.
Eigen::Matrix4d rasFromLps(const Eigen::Matrix4d& m);

// Where an image's pixels lie in the patient frame (LPS): the centre of pixel
// (0, 0), the unit directions of increasing column and row, and the pitches.
struct ImagePlacement {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  Eigen::Vector3d col_dir = Eigen::Vector3d::UnitX();
  Eigen::Vector3d row_dir = Eigen::Vector3d::UnitY();
  double col_mm = 1.0, row_mm = 1.0;
};
// The detector plane of `view`: pixel (c, r) of its frames lies at view.detectorPoint(c, r).
ImagePlacement detectorPlacement(const CarmView& view);
// The image-to-patient matrix an IMAGE message carries (RAS; columns: the unit
// column, row and normal directions, then the image's centre, as OpenIGTLink
// places an image by its centre), for a `width` x `height` image.
Eigen::Matrix4d imageMatrix(const ImagePlacement& placement, int width, int height);

// IMAGE: a BGR frame (CV_8UC3, sent as RGB) or a grey one (CV_8UC1, CV_16UC1).
std::string packImage(const std::string& name, TimeNs wall_ns, const cv::Mat& image, const ImagePlacement& placement);
// IMAGE of a raw frame: 8-bit when its bits allow, else 16-bit.
std::string packImage(const std::string& name, TimeNs wall_ns, const GreyImage& image, const ImagePlacement& placement);
// TRANSFORM: a rigid map or pose in LPS, sent in RAS.
std::string packTransform(const std::string& name, TimeNs wall_ns, const Eigen::Matrix4d& lps);
std::string packStatus(const std::string& name, TimeNs wall_ns, StatusCode code, const std::string& error_name,
                       const std::string& status);
// STRING, UTF-8 (MIBenum 106).
std::string packString(const std::string& name, TimeNs wall_ns, const std::string& utf8);
// POLYDATA: the centerline points (model frame, RAS) and its segments as lines.
std::string packPolyData(const std::string& name, TimeNs wall_ns, const VesselModel& model);

}  // namespace carmd::igtl
