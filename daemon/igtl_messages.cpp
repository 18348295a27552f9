#include "daemon/igtl_messages.hpp"

#include <igtlImageMessage.h>
#include <igtlPolyDataMessage.h>
#include <igtlStatusMessage.h>
#include <igtlStringMessage.h>
#include <igtlTransformMessage.h>

#include <Eigen/Geometry>
#include <cstring>
#include <opencv2/imgproc.hpp>

namespace carmd::igtl {
namespace {

// The header's 64-bit timestamp: seconds and a binary fraction of one, exact
// (the library's igtl_nanosec_to_frac truncates 0.5 s to 0x7fffffff).
void stamp(::igtl::MessageBase& m, TimeNs wall_ns) {
  const TimeNs ns = wall_ns < 0 ? 0 : wall_ns;
  const auto sub = static_cast<std::uint64_t>(ns % kNsPerS);  // < 2^30: shifted, it fits 64 bits
  m.SetTimeStamp(static_cast<unsigned int>(ns / kNsPerS), static_cast<unsigned int>((sub << 32) / kNsPerS));
}

std::string bytes(::igtl::MessageBase& m) {
  m.Pack();
  return {static_cast<const char*>(m.GetPackPointer()), static_cast<std::size_t>(m.GetPackSize())};
}

void toIgtl(const Eigen::Matrix4d& m, ::igtl::Matrix4x4& out) {
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) out[r][c] = static_cast<float>(m(r, c));
}

const Eigen::Matrix4d kFlip = Eigen::Vector4d(-1, -1, 1, 1).asDiagonal();

}  // namespace

// 0 - x rather than -x: a zero stays +0 on the wire.
Eigen::Vector3d rasFromLps(const Eigen::Vector3d& p) { return {0.0 - p.x(), 0.0 - p.y(), p.z()}; }

Eigen::Matrix4d rasFromLps(const Eigen::Matrix4d& m) { return (kFlip * m * kFlip).array() + 0.0; }

Eigen::Matrix4d sourcePose(const CarmView& v) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.block<3, 3>(0, 0) = v.R.transpose();
  m.block<3, 1>(0, 3) = v.source;
  return m;
}

ImagePlacement detectorPlacement(const CarmView& view) {
  const Eigen::Vector3d o = view.detectorPoint(0, 0);
  const Eigen::Vector3d dc = view.detectorPoint(1, 0) - o;
  const Eigen::Vector3d dr = view.detectorPoint(0, 1) - o;
  return {o, dc.normalized(), dr.normalized(), dc.norm(), dr.norm()};
}

Eigen::Matrix4d imageMatrix(const ImagePlacement& p, int width, int height) {
  const Eigen::Vector3d t = rasFromLps(p.col_dir), s = rasFromLps(p.row_dir);
  const Eigen::Vector3d n = t.cross(s).normalized();
  const Eigen::Vector3d centre =
      rasFromLps(p.origin) + t * (p.col_mm * (width - 1) / 2.0) + s * (p.row_mm * (height - 1) / 2.0);
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.block<3, 1>(0, 0) = t;
  m.block<3, 1>(0, 1) = s;
  m.block<3, 1>(0, 2) = n;
  m.block<3, 1>(0, 3) = centre;
  return m;
}

namespace {

// An IMAGE of one slice with `components` values per pixel of `scalar_type`,
// its scalars copied row by row from `rows` (each `row_bytes` long).
std::string image(const std::string& name, TimeNs wall_ns, int width, int height, int components, int scalar_type,
                  const ImagePlacement& placement, const auto& copy_rows) {
  ::igtl::ImageMessage::Pointer m = ::igtl::ImageMessage::New();
  m->SetDeviceName(name.c_str());
  stamp(*m, wall_ns);
  m->SetDimensions(width, height, 1);
  m->SetSpacing(static_cast<float>(placement.col_mm), static_cast<float>(placement.row_mm), 1.0f);
  m->SetScalarType(scalar_type);
  m->SetNumComponents(components);
  m->SetEndian(::igtl::ImageMessage::ENDIAN_BIG);
  m->SetCoordinateSystem(::igtl::ImageMessage::COORDINATE_RAS);
  ::igtl::Matrix4x4 matrix;
  toIgtl(imageMatrix(placement, width, height), matrix);
  m->SetMatrix(matrix);
  m->AllocateScalars();
  copy_rows(static_cast<std::uint8_t*>(m->GetScalarPointer()));
  return bytes(*m);
}

}  // namespace

std::string packImage(const std::string& name, TimeNs wall_ns, const cv::Mat& img, const ImagePlacement& placement) {
  if (img.type() == CV_8UC3) {
    cv::Mat rgb;
    cv::cvtColor(img, rgb, cv::COLOR_BGR2RGB);
    return image(name, wall_ns, img.cols, img.rows, 3, ::igtl::ImageMessage::TYPE_UINT8, placement,
                 [&](std::uint8_t* out) {
                   for (int r = 0; r < rgb.rows; ++r) std::memcpy(out + r * rgb.cols * 3, rgb.ptr(r), rgb.cols * 3);
                 });
  }
  if (img.type() == CV_8UC1)
    return image(name, wall_ns, img.cols, img.rows, 1, ::igtl::ImageMessage::TYPE_UINT8, placement,
                 [&](std::uint8_t* out) {
                   for (int r = 0; r < img.rows; ++r) std::memcpy(out + r * img.cols, img.ptr(r), img.cols);
                 });
  if (img.type() == CV_16UC1)
    return image(name, wall_ns, img.cols, img.rows, 1, ::igtl::ImageMessage::TYPE_UINT16, placement,
                 [&](std::uint8_t* out) {
                   for (int r = 0; r < img.rows; ++r)
                     for (int c = 0; c < img.cols; ++c) {  // big endian, as the message says
                       const std::uint16_t v = img.at<std::uint16_t>(r, c);
                       out[2 * (r * img.cols + c)] = static_cast<std::uint8_t>(v >> 8);
                       out[2 * (r * img.cols + c) + 1] = static_cast<std::uint8_t>(v & 0xff);
                     }
                 });
  throw std::invalid_argument("packImage: unsupported image type " + std::to_string(img.type()));
}

std::string packImage(const std::string& name, TimeNs wall_ns, const GreyImage& img, const ImagePlacement& placement) {
  if (img.bits <= 8) {
    cv::Mat grey(img.height, img.width, CV_8UC1);
    for (int r = 0; r < img.height; ++r)
      for (int c = 0; c < img.width; ++c) grey.at<std::uint8_t>(r, c) = static_cast<std::uint8_t>(img.at(c, r));
    return packImage(name, wall_ns, grey, placement);
  }
  const cv::Mat wide(img.height, img.width, CV_16UC1, const_cast<std::uint16_t*>(img.pixels.data()));
  return packImage(name, wall_ns, wide, placement);
}

std::string packTransform(const std::string& name, TimeNs wall_ns, const Eigen::Matrix4d& lps) {
  ::igtl::TransformMessage::Pointer m = ::igtl::TransformMessage::New();
  m->SetDeviceName(name.c_str());
  stamp(*m, wall_ns);
  ::igtl::Matrix4x4 matrix;
  toIgtl(rasFromLps(lps), matrix);
  m->SetMatrix(matrix);
  return bytes(*m);
}

std::string packStatus(const std::string& name, TimeNs wall_ns, StatusCode code, const std::string& error_name,
                       const std::string& status) {
  ::igtl::StatusMessage::Pointer m = ::igtl::StatusMessage::New();
  m->SetDeviceName(name.c_str());
  stamp(*m, wall_ns);
  m->SetCode(static_cast<int>(code));
  m->SetSubCode(0);
  m->SetErrorName(error_name.substr(0, 19).c_str());  // the field holds 20 bytes, NUL included
  m->SetStatusString(status.c_str());
  return bytes(*m);
}

std::string packString(const std::string& name, TimeNs wall_ns, const std::string& utf8) {
  ::igtl::StringMessage::Pointer m = ::igtl::StringMessage::New();
  m->SetDeviceName(name.c_str());
  stamp(*m, wall_ns);
  m->SetEncoding(106);  // IANA MIBenum: UTF-8
  m->SetString(utf8.c_str());
  return bytes(*m);
}

std::string packPolyData(const std::string& name, TimeNs wall_ns, const VesselModel& model) {
  ::igtl::PolyDataMessage::Pointer m = ::igtl::PolyDataMessage::New();
  m->SetDeviceName(name.c_str());
  stamp(*m, wall_ns);
  ::igtl::PolyDataPointArray::Pointer points = ::igtl::PolyDataPointArray::New();
  for (const Eigen::Vector3d& p : model.points) {
    const Eigen::Vector3d ras = rasFromLps(p);
    points->AddPoint(static_cast<float>(ras.x()), static_cast<float>(ras.y()), static_cast<float>(ras.z()));
  }
  ::igtl::PolyDataCellArray::Pointer lines = ::igtl::PolyDataCellArray::New();
  for (const auto& [a, b] : model.segments) {
    igtlUint32 cell[2] = {static_cast<igtlUint32>(a), static_cast<igtlUint32>(b)};
    lines->AddCell(2, cell);
  }
  m->SetPoints(points);
  m->SetLines(lines);
  return bytes(*m);
}

}  // namespace carmd::igtl
