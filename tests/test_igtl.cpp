// OpenIGTLink on the wire (daemon/igtl_messages, daemon/igtl_reader): golden bytes
// for every message type carmd sends (the expected bytes were written from the
// protocol's tables, with CRC-64/ECMA-182 computed apart from the library), the
// image placement as a property over random C-arm views, and the reader framing
// a stream that holds header-version-2 messages, unknown types and bad CRCs.
#include <gtest/gtest.h>
#include <igtlPolyDataMessage.h>
#include <igtlMessageHeader.h>
#include <igtlPointMessage.h>

#include <Eigen/LU>
#include <cstring>
#include <random>

#include "daemon/igtl_messages.hpp"
#include "daemon/igtl_reader.hpp"

namespace carmd {
namespace {

std::string hex(const std::string& b) {
  static const char* d = "0123456789abcdef";
  std::string out;
  for (unsigned char c : b) out += {d[c >> 4], d[c & 15]};
  return out;
}

std::string unhex(const std::string& h) {
  std::string out;
  for (std::size_t i = 0; i + 1 < h.size(); i += 2) out.push_back(static_cast<char>(std::stoi(h.substr(i, 2), nullptr, 16)));
  return out;
}

TEST(IgtlGolden, TransformIsSentInRasWithTheFramesTime) {
  Eigen::Matrix4d pose = Eigen::Matrix4d::Identity();
  pose.block<3, 1>(0, 3) = Eigen::Vector3d(1, 2, 3);  // LPS: RAS (-1, -2, 3)
  EXPECT_EQ(hex(igtl::packTransform("carmd-registration", 1'500'000'000, pose)),
            "00015452414e53464f524d0000006361726d642d726567697374726174696f6e000000000001800000000000000000000030"
            "10bba003a25541323f8000000000000000000000000000003f8000000000000000000000000000003f800000bf800000c000"
            "000040400000");
}

TEST(IgtlGolden, Status) {
  EXPECT_EQ(hex(igtl::packStatus("carmd-capture", 2'000'000'000, igtl::StatusCode::HardwareFailure, "lost",
                                 "/dev/video0: gone")),
            "00015354415455530000000000006361726d642d6361707475726500000000000000000000020000000000000000000000302f"
            "2b335d5aeea152001200000000000000006c6f7374000000000000000000000000000000002f6465762f766964656f303a2067"
            "6f6e6500");
}

TEST(IgtlGolden, StringIsUtf8) {
  EXPECT_EQ(hex(igtl::packString("carmd-state", 3'000'000'000, R"({"a":1})")),
            "0001535452494e470000000000006361726d642d73746174650000000000000000000000000300000000000000000000000b9418"
            "7b6dfa021248006a00077b2261223a317d");
}

TEST(IgtlGolden, ImageIsRgbPlacedByItsCentre) {
  cv::Mat bgr(2, 2, CV_8UC3);
  bgr.at<cv::Vec3b>(0, 0) = {1, 2, 3};
  bgr.at<cv::Vec3b>(0, 1) = {4, 5, 6};
  bgr.at<cv::Vec3b>(1, 0) = {7, 8, 9};
  bgr.at<cv::Vec3b>(1, 1) = {10, 11, 12};
  igtl::ImagePlacement p{{10, 20, 30}, {1, 0, 0}, {0, 1, 0}, 0.5, 0.25};
  EXPECT_EQ(hex(igtl::packImage("carmd-overlay", 4'000'000'000, bgr, p)),
            "0001494d414745000000000000006361726d642d6f7665726c617900000000000000000000040000000000000000000000549d"
            "d95f8f0eda040d000103030101000200020001bf000000000000000000000000000000be8000000000000000000000000000003f"
            "800000c1240000c1a1000041f000000000000000000002000200010302010605040908070c0b0a");
}

TEST(IgtlGolden, PolyDataCarriesTheCenterlinesInRas) {
  VesselModel m;
  m.points = {{1, 2, 3}, {4, 5, 6}, {7, 8, 9}};
  m.segments = {{0, 1}, {1, 2}};
  const std::string bytes = igtl::packPolyData("carmd-model", 0, m);
  // Counts of points, vertices, lines (and their bytes), polygons, strips and
  // attributes; the points in RAS; each line as its point count and indices.
  EXPECT_EQ(hex(bytes),
            "0001504f4c5944415441000000006361726d642d6d6f64656c0000000000000000000000000000000000000000000000006"
            "4ec6008168608f2a400000003000000000000000000000002000000180000000000000000000000000000000000000000bf80"
            "0000c000000040400000c0800000c0a0000040c00000c0e00000c100000041100000000000020000000000000001000000020"
            "000000100000002");
  const igtl::Header h = igtl::parseHeader(bytes.substr(0, igtl::kHeaderSize));
  EXPECT_EQ(h.type, "POLYDATA");
  EXPECT_EQ(h.device, "carmd-model");
  EXPECT_EQ(h.body_size + igtl::kHeaderSize, bytes.size());
  EXPECT_EQ(h.crc, igtl::crc64(bytes.substr(igtl::kHeaderSize)));
  // The reference library reads it back.
  ::igtl::MessageHeader::Pointer header = ::igtl::MessageHeader::New();
  header->InitPack();
  std::memcpy(header->GetPackPointer(), bytes.data(), igtl::kHeaderSize);
  header->Unpack();
  ::igtl::PolyDataMessage::Pointer poly = ::igtl::PolyDataMessage::New();
  poly->SetMessageHeader(header);
  poly->AllocatePack();
  std::memcpy(poly->GetPackBodyPointer(), bytes.data() + igtl::kHeaderSize, h.body_size);
  ASSERT_TRUE(poly->Unpack(1) & ::igtl::MessageHeader::UNPACK_BODY);
  ASSERT_EQ(poly->GetPoints()->GetNumberOfPoints(), 3);
  igtlFloat32 p[3];
  poly->GetPoints()->GetPoint(2, p);
  EXPECT_FLOAT_EQ(p[0], -7);
  EXPECT_FLOAT_EQ(p[1], -8);
  EXPECT_FLOAT_EQ(p[2], 9);
  ASSERT_EQ(poly->GetLines()->GetNumberOfCells(), 2u);
  std::list<igtlUint32> cell;
  poly->GetLines()->GetCell(1, cell);
  EXPECT_EQ(std::vector<igtlUint32>(cell.begin(), cell.end()), (std::vector<igtlUint32>{1, 2}));
}

// Slicer places an IMAGE by its centre: pixel (i, j) lies at centre + t*sx*(i-(w-1)/2)
// + s*sy*(j-(h-1)/2) (RAS). For any view that must be the detector point of the
// pixel, and the view must project that point back onto the same pixel.
TEST(IgtlPlacement, PixelsLandOnTheDetectorAndProjectBack) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> angle(-90, 90), tilt(-40, 40), uni(0, 1);
  for (int k = 0; k < 50; ++k) {
    Angulation a;
    a.primary_deg = angle(rng);
    a.secondary_deg = tilt(rng);
    a.sid_mm = 900 + 300 * uni(rng);
    a.sod_mm = 600 + 150 * uni(rng);
    const Detector d{640 + static_cast<int>(uni(rng) * 400), 480 + static_cast<int>(uni(rng) * 400),
                     0.2 + 0.2 * uni(rng), 0.2 + 0.2 * uni(rng), 300, 250};
    const CarmView view = makeCarmView(a, d);
    const Eigen::Matrix4d m = igtl::imageMatrix(igtl::detectorPlacement(view), d.width, d.height);
    EXPECT_NEAR((m.block<3, 3>(0, 0).determinant()), 1.0, 1e-9);
    // The source's pose: a proper rotation at the focal spot, its z the beam.
    const Eigen::Matrix4d src = igtl::sourcePose(view);
    EXPECT_NEAR((src.block<3, 3>(0, 0).determinant()), 1.0, 1e-9);
    EXPECT_LT((src.block<3, 1>(0, 3) - view.source).norm(), 1e-9);
    EXPECT_LT((src.block<3, 1>(0, 2) - view.beam).norm(), 1e-9);
    for (int n = 0; n < 5; ++n) {
      const double i = uni(rng) * (d.width - 1), j = uni(rng) * (d.height - 1);
      const Eigen::Vector3d ras = m.block<3, 1>(0, 3) + m.block<3, 1>(0, 0) * d.spacing_col_mm * (i - (d.width - 1) / 2.0) +
                                  m.block<3, 1>(0, 1) * d.spacing_row_mm * (j - (d.height - 1) / 2.0);
      const Eigen::Vector3d lps = igtl::rasFromLps(ras);
      EXPECT_LT((lps - view.detectorPoint(i, j)).norm(), 1e-6);
      EXPECT_LT((view.project(lps) - Eigen::Vector2d(i, j)).norm(), 1e-6);
    }
  }
}

// A header-version-2 message as 3D Slicer 5 sends it: extended header, content,
// metadata index and values; the CRC over the whole body.
std::string v2Message(const std::string& type, const std::string& device, const std::string& content) {
  std::string meta_index, meta;
  const std::string key = "Status", value = "connected";
  auto be = [](std::string& o, std::uint64_t v, int n) {
    for (int i = n - 1; i >= 0; --i) o.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
  };
  be(meta_index, 1, 2);             // one entry
  be(meta_index, key.size(), 2);    // key size
  be(meta_index, 3, 2);             // value encoding: US-ASCII
  be(meta_index, value.size(), 4);  // value size
  meta = key + value;
  std::string body;
  be(body, 12, 2);
  be(body, meta_index.size(), 2);
  be(body, meta.size(), 4);
  be(body, 1, 4);  // message id
  body += content + meta_index + meta;
  igtl::Header h{2, type, device, 0, body.size(), igtl::crc64(body)};
  return igtl::headerBytes(h) + body;
}

TEST(IgtlReader, FramesEveryMessageByItsBodySizeWhateverItsVersion) {
  Eigen::Matrix4d soi = Eigen::Matrix4d::Identity();
  soi.block<3, 1>(0, 3) = Eigen::Vector3d(5, -6, 7);
  const std::string transform = igtl::packTransform("carmd-soi", 0, soi);
  std::string bad_crc = igtl::packString("x", 0, "hello");
  bad_crc.back() ^= 1;
  const std::string status_v2 = v2Message("STATUS", "Slicer", unhex("0001" "0000000000000000") + std::string(20, '\0') + "ok" + '\0');
  const std::string transform_v2 = v2Message("TRANSFORM", "carmd-soi", transform.substr(igtl::kHeaderSize));
  const std::string unknown = v2Message("SOMETHING", "x", std::string(300, 'z'));
  const std::string stream = status_v2 + unknown + bad_crc + transform + transform_v2;
  std::mt19937 rng(3);
  for (int trial = 0; trial < 20; ++trial) {
    igtl::Reader reader(1 << 20);
    std::vector<igtl::Message> got;
    for (std::size_t at = 0; at < stream.size();) {  // arbitrary TCP segmentation
      const std::size_t n = std::min<std::size_t>(stream.size() - at, 1 + rng() % 97);
      reader.feed(stream.data() + at, n);
      at += n;
      while (auto m = reader.next()) got.push_back(*m);
    }
    ASSERT_EQ(got.size(), 5u);
    EXPECT_EQ(got[0].header.type, "STATUS");
    EXPECT_EQ(got[0].header.version, 2);
    EXPECT_TRUE(got[0].crc_ok);
    EXPECT_FALSE(got[0].malformed);
    EXPECT_EQ(got[0].content.size(), 30u + 3u);
    EXPECT_EQ(got[1].header.type, "SOMETHING");
    EXPECT_FALSE(got[2].crc_ok);
    for (int k : {3, 4}) {
      const auto m = igtl::unpackTransform(got[k]);
      ASSERT_TRUE(m) << k;
      EXPECT_LT((m->block<3, 1>(0, 3) - Eigen::Vector3d(5, -6, 7)).norm(), 1e-6) << k;
    }
    EXPECT_FALSE(igtl::unpackTransform(got[2]));
    EXPECT_FALSE(igtl::unpackTransform(got[0]));  // not a TRANSFORM
    EXPECT_EQ(reader.buffered(), 0u);  // nothing left over: every byte framed
  }
}

TEST(IgtlReader, RefusesAnOversizeBodyAndFlagsInconsistentVersion2Sizes) {
  igtl::Reader reader(1000);
  const std::string big = igtl::packString("big", 0, std::string(2000, 'a'));
  reader.feed(big.data(), igtl::kHeaderSize);
  EXPECT_THROW(reader.next(), igtl::FramingError);

  std::string broken = v2Message("STATUS", "x", "abc");
  broken[igtl::kHeaderSize + 5] = 0x7f;  // metadata size far beyond the body
  igtl::Header h = igtl::parseHeader(broken.substr(0, igtl::kHeaderSize));
  h.crc = igtl::crc64(broken.substr(igtl::kHeaderSize));
  broken.replace(0, igtl::kHeaderSize, igtl::headerBytes(h));
  igtl::Reader r2(1 << 20);
  r2.feed(broken.data(), broken.size());
  const auto m = r2.next();
  ASSERT_TRUE(m);
  EXPECT_TRUE(m->crc_ok);
  EXPECT_TRUE(m->malformed);
}

// The 1.11 library reads a TRANSFORM's 48 bytes whatever the body holds: a short
// body (with a good CRC) must be refused before it gets there.
TEST(IgtlReader, ATransformOrPointOfTheWrongSizeIsRefused) {
  for (std::size_t size : {0u, 20u, 47u, 49u}) {
    const std::string body(size, '\x11');
    igtl::Header h{1, "TRANSFORM", "carmd-soi", 0, body.size(), igtl::crc64(body)};
    igtl::Reader reader(1 << 20);
    const std::string bytes = igtl::headerBytes(h) + body;
    reader.feed(bytes.data(), bytes.size());
    const auto m = reader.next();
    ASSERT_TRUE(m);
    EXPECT_TRUE(m->crc_ok);
    EXPECT_FALSE(igtl::unpackTransform(*m)) << size;
    h.type = "POINT";
    igtl::Reader points(1 << 20);
    const std::string pbytes = igtl::headerBytes(h) + body;
    points.feed(pbytes.data(), pbytes.size());
    EXPECT_FALSE(igtl::unpackPoint(*points.next())) << size;
  }
}

TEST(IgtlPoint, TheSpotOfInterestComesBackInLps) {
  // A POINT as Slicer's markups send it, packed by the reference library (RAS).
  ::igtl::PointMessage::Pointer pm = ::igtl::PointMessage::New();
  pm->SetDeviceName("carmd-soi");
  ::igtl::PointElement::Pointer e = ::igtl::PointElement::New();
  e->SetName("F-1");
  e->SetPosition(-10.0f, 20.0f, 30.0f);
  pm->AddPointElement(e);
  pm->Pack();
  const std::string bytes(static_cast<const char*>(pm->GetPackPointer()), pm->GetPackSize());
  igtl::Reader reader(1 << 20);
  reader.feed(bytes.data(), bytes.size());
  const auto m = reader.next();
  ASSERT_TRUE(m);
  const auto p = igtl::unpackPoint(*m);
  ASSERT_TRUE(p);
  EXPECT_LT((*p - Eigen::Vector3d(10, -20, 30)).norm(), 1e-5);
}

}  // namespace
}  // namespace carmd
