// DICOM XA reader (drivers/xa_run) on the real GE Innova phantom runs and the WG04 JPEG
// lossless sample in ../shared/data, plus edited copies of them (written with DCMTK) for
// the refusals.
#include <dcmtk/config/osconfig.h>  // must come before every other DCMTK header
#include <dcmtk/dcmdata/dctk.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <string>
#include <vector>

#include "drivers/xa_replay.hpp"
#include "drivers/xa_run.hpp"
#include "tests/temp_dir.hpp"

namespace carmd::drivers {
namespace {

namespace fs = std::filesystem;

std::string shared(const std::string& name) { return std::string(CARMD_SHARED_DATA) + "/" + name; }
std::string phantom(const std::string& name) { return shared("xa-phantom/" + name + ".dcm"); }

#define SKIP_UNLESS_PRESENT(file) \
  if (!fs::exists(file)) GTEST_SKIP() << (file) << " not present"

// The XaError message of `read(path, limits)`, or "" if it did not throw.
std::string errorOf(XaRun (*read)(const std::string&, const InputLimits&), const std::string& path,
                    const InputLimits& limits = {}) {
  try {
    read(path, limits);
  } catch (const XaError& e) {
    return e.what();
  }
  return {};
}

// Each test's own scratch folder.
struct TempDir : test::TempDir {
  TempDir() : test::TempDir("carmd_xa_") {}
};

// A copy of `source` with its dataset edited (pixel data stays compressed as it was).
std::string editedCopy(const TempDir& tmp, const std::string& source, const std::string& name,
                       const std::function<void(DcmDataset&)>& edit) {
  DcmFileFormat ff;
  EXPECT_TRUE(ff.loadFile(source.c_str()).good());
  edit(*ff.getDataset());
  const std::string out = tmp.path(name);
  EXPECT_TRUE(ff.saveFile(out.c_str(), EXS_Unknown).good()) << out;
  return out;
}

double median(std::vector<std::uint16_t> v) {
  std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

// ---------------------------------------------------------------------------------
// The four GE phantom runs

struct PhantomRun {
  const char* name;
  double primary_deg, secondary_deg;
  bool stored_spacing;  // ImagerPixelSpacing present (IM5, IM8) or derived (IM1, IM2)
};

class GePhantom : public ::testing::TestWithParam<PhantomRun> {};

TEST_P(GePhantom, DecodesFramesWithStoredValues) {
  const std::string file = phantom(GetParam().name);
  SKIP_UNLESS_PRESENT(file);
  const XaRun run = readXaRun(file);
  EXPECT_EQ(run.path, file);
  ASSERT_GE(run.frames.size(), 8u);
  ASSERT_LE(run.frames.size(), 16u);
  for (const GreyImage& f : run.frames) {
    ASSERT_EQ(f.width, 512);
    ASSERT_EQ(f.height, 512);
    ASSERT_EQ(f.bits, 8);
    ASSERT_EQ(f.pixels.size(), 512u * 512u);
    const auto [lo, hi] = std::minmax_element(f.pixels.begin(), f.pixels.end());
    EXPECT_LT(*lo + 100, *hi) << "frame looks flat";
  }
  // A static phantom: the last two frames are nearly the same image, not the same bytes.
  const GreyImage& a = run.frames[run.frames.size() - 2];
  const GreyImage& b = run.frames.back();
  double diff = 0.0;
  for (size_t n = 0; n < a.pixels.size(); ++n) diff += std::abs(double(a.pixels[n]) - double(b.pixels[n]));
  diff /= static_cast<double>(a.pixels.size());
  EXPECT_GT(diff, 0.1) << "two frames are identical: decoded the same frame twice?";
  EXPECT_LT(diff, 15.0) << "consecutive frames of a static scene differ too much";
}

// Contrast-filled vessels are dark thin structures on a bright field; outside the shutter
// the image is blanked. Checked on the last frame (exposure settled).
TEST_P(GePhantom, VesselsDarkInsideTheShutterBlankOutside) {
  const std::string file = phantom(GetParam().name);
  SKIP_UNLESS_PRESENT(file);
  const XaRun run = readXaRun(file);
  ASSERT_EQ(run.shutter.kind, XaShutter::Rectangular);
  const GreyImage& f = run.frames.back();
  std::vector<std::uint16_t> inside, outside;
  for (int r = 0; r < f.height; ++r)
    for (int c = 0; c < f.width; ++c) (run.shutter.contains(c, r) ? inside : outside).push_back(f.at(c, r));
  ASSERT_FALSE(outside.empty());
  const double field = median(inside);
  EXPECT_GT(field, 60.0);
  const auto fraction = [&](auto pred) {
    return static_cast<double>(std::count_if(inside.begin(), inside.end(), pred)) / static_cast<double>(inside.size());
  };
  const double dark = fraction([&](std::uint16_t v) { return v < field / 2; });
  const double bright = fraction([&](std::uint16_t v) { return v > field * 2; });
  EXPECT_GT(dark, 0.003) << "no dark vessels";
  EXPECT_LT(dark, 0.2) << "too much dark: not thin vessels";
  EXPECT_LT(bright, 0.005) << "bright structures: inverted?";
  double outside_mean = 0.0;
  for (std::uint16_t v : outside) outside_mean += v;
  outside_mean /= static_cast<double>(outside.size());
  EXPECT_LT(outside_mean, 0.25 * field) << "the shutter does not match the blanked border";
}

TEST_P(GePhantom, GeometryMatchesTheFile) {
  const PhantomRun& p = GetParam();
  const std::string file = phantom(p.name);
  SKIP_UNLESS_PRESENT(file);
  const XaRun run = readXaRun(file);
  ASSERT_TRUE(run.hasGeometry());
  ASSERT_EQ(run.angulation.size(), run.frames.size());
  for (const Angulation& a : run.angulation) {
    EXPECT_NEAR(a.primary_deg, p.primary_deg, 1e-9);
    EXPECT_NEAR(a.secondary_deg, p.secondary_deg, 1e-9);
    EXPECT_GE(a.sid_mm, 860.0);
    EXPECT_LE(a.sid_mm, 976.0);
    EXPECT_DOUBLE_EQ(a.sod_mm, 720.0);
    EXPECT_TRUE(a.table_mm.isZero(0.0));
    EXPECT_FALSE(a.moving);
    EXPECT_NO_THROW(makeCarmView(a, run.detector));
  }
  EXPECT_EQ(run.detector.width, 512);
  EXPECT_EQ(run.detector.height, 512);
  EXPECT_EQ(run.detector.spacing_col_mm, 0.390625);  // exact: 200 mm / 512
  EXPECT_EQ(run.detector.spacing_row_mm, 0.390625);
  EXPECT_DOUBLE_EQ(run.detector.cx, 255.5);
  EXPECT_DOUBLE_EQ(run.detector.cy, 255.5);
  EXPECT_EQ(run.patient_position, "HFS");
  const auto noted = [&](const std::string& text) {
    return std::any_of(run.notes.begin(), run.notes.end(),
                       [&](const std::string& n) { return n.find(text) != n.npos; });
  };
  if (p.stored_spacing) {
    EXPECT_EQ(run.spacing_source, "ImagerPixelSpacing (0018,1164)");
    EXPECT_TRUE(noted("ImagerPixelSpacing agrees with FieldOfViewDimensions"));
  } else {
    EXPECT_NE(run.spacing_source.find("FieldOfViewDimensions (0018,1149)"), std::string::npos) << run.spacing_source;
    EXPECT_TRUE(noted("pixel spacing derived"));
  }
  EXPECT_TRUE(noted("principal point"));
  EXPECT_TRUE(noted("table_mm = 0"));
}

TEST_P(GePhantom, FrameTimesFromFrameTime) {
  const std::string file = phantom(GetParam().name);
  SKIP_UNLESS_PRESENT(file);
  const XaRun run = readXaRun(file);
  ASSERT_EQ(run.frame_offsets_ns.size(), run.frames.size());
  EXPECT_EQ(run.frame_offsets_ns.front(), 0);
  for (size_t k = 1; k < run.frame_offsets_ns.size(); ++k) {
    EXPECT_GT(run.frame_offsets_ns[k], run.frame_offsets_ns[k - 1]);
    EXPECT_NEAR(static_cast<double>(run.frame_offsets_ns[k] - run.frame_offsets_ns[k - 1]), 66.6667e6, 1.0);
  }
}

TEST_P(GePhantom, ShutterParsed) {
  const std::string file = phantom(GetParam().name);
  SKIP_UNLESS_PRESENT(file);
  const XaShutter s = readXaRun(file).shutter;
  EXPECT_EQ(s.kind, XaShutter::Rectangular);
  // DICOM 1-based edges 7..8 / 508 / 6 / 506 -> 0-based.
  EXPECT_GE(s.left, 6);
  EXPECT_LE(s.left, 7);
  EXPECT_EQ(s.right, 507);
  EXPECT_EQ(s.top, 5);
  EXPECT_EQ(s.bottom, 505);
  EXPECT_TRUE(s.contains(255.5, 255.5));
  EXPECT_FALSE(s.contains(2, 255));
  EXPECT_FALSE(s.contains(255, 510));
}

INSTANTIATE_TEST_SUITE_P(Real, GePhantom,
                         ::testing::Values(PhantomRun{"IM1", 31.3, 0.1, false}, PhantomRun{"IM2", -27.3, -0.1, false},
                                           PhantomRun{"IM5", -26.5, -32.7, true}, PhantomRun{"IM8", 30.7, 23.6, true}),
                         [](const auto& param_info) { return std::string(param_info.param.name); });

// GE's private table position (DLX_SERIE_01 xx21..xx23): IM1 and IM2 share a table
// position, IM5 was lowered, IM8 moved on all three axes.
TEST(GePhantomTable, PrivateTablePositionRead) {
  for (const char* name : {"IM1", "IM5", "IM8"}) SKIP_UNLESS_PRESENT(phantom(name));
  const GeTablePosition t1 = readXaRun(phantom("IM1")).ge_table;
  const GeTablePosition t5 = readXaRun(phantom("IM5")).ge_table;
  const GeTablePosition t8 = readXaRun(phantom("IM8")).ge_table;
  ASSERT_TRUE(t1.present && t5.present && t8.present);
  EXPECT_DOUBLE_EQ(t1.vertical_mm, 84.0);
  EXPECT_DOUBLE_EQ(t1.longitudinal_mm, 503.9);
  EXPECT_DOUBLE_EQ(t1.lateral_mm, 9.2);
  EXPECT_DOUBLE_EQ(t5.vertical_mm, 66.3);
  EXPECT_DOUBLE_EQ(t5.longitudinal_mm, 503.9);
  EXPECT_DOUBLE_EQ(t8.vertical_mm, 55.1);
  EXPECT_DOUBLE_EQ(t8.longitudinal_mm, 522.3);
  EXPECT_DOUBLE_EQ(t8.lateral_mm, 29.6);
}

TEST(GePhantomFramesOnly, SameFramesAsTheFullReader) {
  const std::string file = phantom("IM8");
  SKIP_UNLESS_PRESENT(file);
  const XaRun full = readXaRun(file);
  const XaRun frames = readXaFramesOnly(file);
  EXPECT_FALSE(frames.hasGeometry());
  ASSERT_EQ(frames.frames.size(), full.frames.size());
  for (size_t k = 0; k < frames.frames.size(); ++k) EXPECT_EQ(frames.frames[k].pixels, full.frames[k].pixels);
  EXPECT_EQ(frames.frame_offsets_ns, full.frame_offsets_ns);
  EXPECT_EQ(frames.detector.spacing_col_mm, 0.390625);
}

// ---------------------------------------------------------------------------------
// WG04 sample: 1024x1024, 10 bits in 16, JPEG lossless, no positioner attributes

TEST(XaJpegLossless, FramesDecodeButGeometryIsRefused) {
  const std::string file = shared("dicom-decode/XA1_JPLL.dcm");
  SKIP_UNLESS_PRESENT(file);
  const std::string error = errorOf(readXaRun, file);
  EXPECT_NE(error.find(file), std::string::npos) << error;
  for (const char* tag : {"PositionerPrimaryAngle (0018,1510)", "PositionerSecondaryAngle (0018,1511)",
                          "DistanceSourceToDetector (0018,1110)", "DistanceSourceToPatient (0018,1111)"})
    EXPECT_NE(error.find(tag), std::string::npos) << error;

  const XaRun run = readXaFramesOnly(file);
  EXPECT_FALSE(run.hasGeometry());
  ASSERT_EQ(run.frames.size(), 1u);
  const GreyImage& f = run.frames[0];
  EXPECT_EQ(f.width, 1024);
  EXPECT_EQ(f.height, 1024);
  EXPECT_EQ(f.bits, 10);
  const auto [lo, hi] = std::minmax_element(f.pixels.begin(), f.pixels.end());
  EXPECT_LE(*hi, 1023) << "values beyond 10 bits";
  EXPECT_GT(*hi, 255) << "10-bit data squeezed into 8 bits?";
  EXPECT_LT(*lo + 200, *hi);
  EXPECT_EQ(run.frame_offsets_ns, std::vector<TimeNs>{0});
  EXPECT_TRUE(std::isnan(run.detector.spacing_col_mm));
  EXPECT_EQ(run.spacing_source, "unknown");
}

// MONOCHROME1 (bright = more attenuation) is turned into MONOCHROME2: the same stored
// values, inverted within BitsStored. The copy keeps IM8's JPEG lossless pixel data.
TEST(XaMonochrome1, FramesAreInvertedWithinBitsStored) {
  const std::string source = phantom("IM8");
  SKIP_UNLESS_PRESENT(source);
  TempDir tmp;
  const std::string file = editedCopy(tmp, source, "mono1.dcm", [](DcmDataset& ds) {
    ds.putAndInsertString(DCM_PhotometricInterpretation, "MONOCHROME1");
  });
  DcmFileFormat ff;
  ASSERT_TRUE(ff.loadFile(source.c_str()).good());
  Uint16 bits_stored = 0;
  ASSERT_TRUE(ff.getDataset()->findAndGetUint16(DCM_BitsStored, bits_stored).good());
  const int top = (1 << bits_stored) - 1;
  const XaRun original = readXaFramesOnly(source);
  const XaRun inverted = readXaFramesOnly(file);
  ASSERT_EQ(inverted.frames.size(), original.frames.size());
  for (size_t k = 0; k < original.frames.size(); ++k) {
    const GreyImage& a = original.frames[k];
    const GreyImage& b = inverted.frames[k];
    ASSERT_EQ(b.bits, a.bits);
    ASSERT_EQ(b.pixels.size(), a.pixels.size());
    for (size_t n = 0; n < a.pixels.size(); ++n)
      ASSERT_EQ(int{b.pixels[n]}, top - a.pixels[n]) << "frame " << k << " pixel " << n;
  }
}

// ---------------------------------------------------------------------------------
// Bad input

// ---------------------------------------------------------------------------------
// Biplane pairs: which plane a run is, when it was acquired, how two runs line up

TEST(XaBiplane, AcquisitionTimeAndPlaneAreRead) {
  const std::string source = phantom("IM1");
  SKIP_UNLESS_PRESENT(source);
  const XaRun run = readXaRun(source);
  EXPECT_EQ(run.image_plane, "SINGLE PLANE");  // ImageType DERIVED\PRIMARY\SINGLE PLANE
  ASSERT_TRUE(run.acquisition_start_s.has_value());
  EXPECT_DOUBLE_EQ(*run.acquisition_start_s, 1412693838.0);  // 20141007 145718.000
}

TEST(XaBiplane, APairIsLinedUpByItsAcquisitionTimes) {
  const std::string a_source = phantom("IM1"), b_source = phantom("IM5");
  SKIP_UNLESS_PRESENT(a_source);
  SKIP_UNLESS_PRESENT(b_source);
  TempDir tmp;
  // The two planes of one acquisition: plane B's first pulse 33 ms after plane A's.
  // A's time as a DateTime with a zone, B's as Date + Time (both forms are read).
  const std::string a_file = editedCopy(tmp, a_source, "a.dcm", [](DcmDataset& ds) {
    ds.putAndInsertString(DCM_ImageType, "ORIGINAL\\PRIMARY\\BIPLANE A");
    ds.putAndInsertString(DCM_AcquisitionDateTime, "20141007145718.250+0200");
  });
  const std::string b_file = editedCopy(tmp, b_source, "b.dcm", [](DcmDataset& ds) {
    ds.putAndInsertString(DCM_ImageType, "ORIGINAL\\PRIMARY\\BIPLANE B");
    ds.putAndInsertString(DCM_AcquisitionDate, "20141007");
    ds.putAndInsertString(DCM_AcquisitionTime, "145718.283");
  });
  const XaRun a = readXaRun(a_file), b = readXaRun(b_file);
  EXPECT_EQ(a.image_plane, "BIPLANE A");
  EXPECT_EQ(b.image_plane, "BIPLANE B");
  const RunPairing pair = pairRuns(a, b);
  EXPECT_NEAR(static_cast<double>(pair.b_after_a_ns), 33e6, 1e3) << pair.how;  // seconds since 1970 in a double
  EXPECT_NE(pair.how.find("acquisition times"), std::string::npos) << pair.how;
  EXPECT_NEAR(static_cast<double>(pairRuns(b, a).b_after_a_ns), -33e6, 1e3);

  // Runs acquired minutes apart (the shared GE runs) are not one acquisition: they
  // start together, and the pairing says why.
  const RunPairing apart = pairRuns(readXaRun(a_source), readXaRun(b_source));
  EXPECT_EQ(apart.b_after_a_ns, 0);
  EXPECT_NE(apart.how.find("128.0 s apart"), std::string::npos) << apart.how;

  const std::string untimed = editedCopy(tmp, b_source, "untimed.dcm", [](DcmDataset& ds) {
    for (const DcmTagKey& key : {DCM_AcquisitionDate, DCM_AcquisitionTime, DCM_AcquisitionDateTime})
      delete ds.remove(key);
  });
  const XaRun no_time = readXaRun(untimed);
  EXPECT_FALSE(no_time.acquisition_start_s.has_value());
  const RunPairing unknown = pairRuns(a, no_time);
  EXPECT_EQ(unknown.b_after_a_ns, 0);
  EXPECT_NE(unknown.how.find(untimed + " has no acquisition time"), std::string::npos) << unknown.how;
}

// limits.max_run_mib: a run whose decoded frames would exceed it is refused from
// its header (NumberOfFrames x Columns x Rows), naming the file and the limit.
TEST(XaBadInput, ARunAboveTheMemoryLimitIsRefusedBeforeDecoding) {
  const std::string file = phantom("IM1");
  SKIP_UNLESS_PRESENT(file);
  const XaRun run = readXaRun(file);
  const double mib = static_cast<double>(run.frames.size()) * run.detector.width * run.detector.height * 2 / 1048576.0;
  InputLimits limits;
  limits.max_run_mib = std::floor(mib) - 1;
  for (auto* read : {&readXaRun, &readXaFramesOnly}) {
    const std::string error = errorOf(read, file, limits);
    EXPECT_EQ(error.rfind(file + ": ", 0), 0u) << error;
    EXPECT_NE(error.find("(NumberOfFrames, Columns, Rows)"), std::string::npos) << error;
    EXPECT_NE(error.find("more than limits.max_run_mib = " + std::to_string(static_cast<long long>(limits.max_run_mib))),
              std::string::npos)
        << error;
  }
  limits.max_run_mib = std::ceil(mib) + 1;
  EXPECT_EQ(readXaRun(file, limits).frames.size(), run.frames.size());
}

TEST(XaBadInput, MissingFileNamesThePath) {
  const std::string file = "/nonexistent/carmd/run.dcm";
  const std::string error = errorOf(readXaRun, file);
  EXPECT_NE(error.find(file), std::string::npos) << error;
  EXPECT_NE(error.find("no such file"), std::string::npos) << error;
  EXPECT_NE(errorOf(readXaFramesOnly, file).find(file), std::string::npos);
}

TEST(XaBadInput, NotDicomNamesThePath) {
  TempDir tmp;
  const std::string file = tmp.path("notes.txt");
  std::ofstream(file) << "This is a bench note, not a DICOM file.\n";
  const std::string error = errorOf(readXaRun, file);
  EXPECT_NE(error.find(file), std::string::npos) << error;
  EXPECT_NE(errorOf(readXaFramesOnly, file).find(file), std::string::npos);

  const std::string empty = tmp.path("empty.dcm");
  std::ofstream{empty};
  EXPECT_NE(errorOf(readXaRun, empty).find(empty), std::string::npos);
}

TEST(XaBadInput, TruncatedRunIsRefused) {
  const std::string source = phantom("IM8");
  SKIP_UNLESS_PRESENT(source);
  TempDir tmp;
  std::ifstream in(source, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string file = tmp.path("truncated.dcm");
  std::ofstream(file, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(bytes.size() * 6 / 10));
  const std::string error = errorOf(readXaRun, file);
  EXPECT_NE(error.find(file), std::string::npos) << error;
}

TEST(XaBadInput, ImpossibleGeometryNamesFrameAndField) {
  const std::string source = phantom("IM8");
  SKIP_UNLESS_PRESENT(source);
  TempDir tmp;
  const std::string file = editedCopy(tmp, source, "sid.dcm", [](DcmDataset& ds) {
    ds.putAndInsertString(DCM_DistanceSourceToDetector, "700");  // SID < SOD 720
  });
  const std::string error = errorOf(readXaRun, file);
  EXPECT_NE(error.find(file), std::string::npos) << error;
  EXPECT_NE(error.find("frame 1 of 8"), std::string::npos) << error;
  EXPECT_NE(error.find("sid_mm"), std::string::npos) << error;
  EXPECT_NE(error.find("DistanceSourceToDetector (0018,1110)"), std::string::npos) << error;
}

TEST(XaBadInput, UnknownSpacingIsRefused) {
  const std::string source = phantom("IM8");
  SKIP_UNLESS_PRESENT(source);
  TempDir tmp;
  const std::string file = editedCopy(tmp, source, "nospacing.dcm", [](DcmDataset& ds) {
    ds.findAndDeleteElement(DCM_ImagerPixelSpacing);
    ds.findAndDeleteElement(DCM_FieldOfViewDimensions);
  });
  const std::string error = errorOf(readXaRun, file);
  EXPECT_NE(error.find("ImagerPixelSpacing (0018,1164)"), std::string::npos) << error;
  EXPECT_NE(error.find("FieldOfViewDimensions (0018,1149)"), std::string::npos) << error;
  // The frames alone are still readable.
  EXPECT_EQ(readXaFramesOnly(file).frames.size(), 8u);

  const std::string round = editedCopy(tmp, source, "round.dcm", [](DcmDataset& ds) {
    ds.findAndDeleteElement(DCM_ImagerPixelSpacing);
    ds.putAndInsertString(DCM_FieldOfViewShape, "ROUND");
    ds.putAndInsertString(DCM_FieldOfViewDimensions, "200");
  });
  EXPECT_NE(errorOf(readXaRun, round).find("ROUND"), std::string::npos) << errorOf(readXaRun, round);
}

// Found by the xa_run fuzz target: Columns re-typed FL with its 2 bytes (VM 0) was read
// as a value that was not there.
TEST(XaBadInput, AnAttributeWhoseBytesHoldNoWholeValueIsNamed) {
  const std::string source = phantom("IM8");
  SKIP_UNLESS_PRESENT(source);
  TempDir tmp;
  const std::string file = editedCopy(tmp, source, "columns.dcm", [](DcmDataset&) {});
  std::string bytes;
  {
    std::ifstream in(file, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  const std::string columns("\x28\x00\x11\x00US\x02\x00", 8);  // (0028,0011) US, 2 bytes
  const auto at = bytes.find(columns);
  ASSERT_NE(at, std::string::npos);
  bytes.replace(at + 4, 2, "FL");
  std::ofstream(file, std::ios::binary | std::ios::trunc) << bytes;

  for (auto read : {readXaRun, readXaFramesOnly}) {
    const std::string error = errorOf(read, file);
    EXPECT_NE(error.find("Columns (0028,0011)"), std::string::npos) << error;
    EXPECT_NE(error.find("2 bytes hold no whole FL value"), std::string::npos) << error;
  }
}

TEST(XaBadInput, NonXaModalityIsRefused) {
  const std::string source = phantom("IM8");
  SKIP_UNLESS_PRESENT(source);
  TempDir tmp;
  const std::string file =
      editedCopy(tmp, source, "ct.dcm", [](DcmDataset& ds) { ds.putAndInsertString(DCM_Modality, "CT"); });
  EXPECT_NE(errorOf(readXaRun, file).find("Modality (0008,0060)"), std::string::npos);
}

// ---------------------------------------------------------------------------------
// Rotational runs and frame time vectors (PS3.3 C.8.7.5.1.3, C.7.6.5)

TEST(XaRotational, PerFrameIncrementsAreOffsetsFromTheInitialAngle) {
  const std::string source = phantom("IM8");
  SKIP_UNLESS_PRESENT(source);
  TempDir tmp;
  const std::string file = editedCopy(tmp, source, "rot.dcm", [](DcmDataset& ds) {
    ds.putAndInsertString(DCM_PositionerMotion, "DYNAMIC");
    ds.putAndInsertString(DCM_PositionerPrimaryAngleIncrement, "0\\2\\4\\6\\8\\10\\12\\14");  // one per frame
    ds.putAndInsertString(DCM_PositionerSecondaryAngleIncrement, "-0.5");                     // mean per frame
  });
  const XaRun run = readXaRun(file);
  ASSERT_EQ(run.angulation.size(), 8u);
  for (size_t k = 0; k < 8; ++k) {
    EXPECT_NEAR(run.angulation[k].primary_deg, 30.7 + 2.0 * static_cast<double>(k), 1e-9);
    EXPECT_NEAR(run.angulation[k].secondary_deg, 23.6 - 0.5 * static_cast<double>(k), 1e-9);
    EXPECT_FALSE(run.angulation[k].moving);
  }

  const std::string bad = editedCopy(tmp, source, "rot_bad.dcm", [](DcmDataset& ds) {
    ds.putAndInsertString(DCM_PositionerPrimaryAngleIncrement, "1\\2\\3");
  });
  EXPECT_NE(errorOf(readXaRun, bad).find("PositionerPrimaryAngleIncrement (0018,1520)"), std::string::npos);

  const std::string dynamic = editedCopy(
      tmp, source, "dynamic.dcm", [](DcmDataset& ds) { ds.putAndInsertString(DCM_PositionerMotion, "DYNAMIC"); });
  EXPECT_TRUE(readXaRun(dynamic).angulation.front().moving) << "motion without per-frame angles";
}

TEST(XaTiming, FrameTimeVectorIsCumulative) {
  const std::string source = phantom("IM8");
  SKIP_UNLESS_PRESENT(source);
  TempDir tmp;
  const std::string file = editedCopy(tmp, source, "ftv.dcm", [](DcmDataset& ds) {
    ds.findAndDeleteElement(DCM_FrameTime);
    ds.putAndInsertString(DCM_FrameTimeVector, "0\\33.3\\33.4\\66.7\\33.3\\33.3\\40\\30");
  });
  const XaRun run = readXaRun(file);
  const std::vector<TimeNs> expected{0,           33'300'000,  66'700'000,  133'400'000,
                                     166'700'000, 200'000'000, 240'000'000, 270'000'000};
  EXPECT_EQ(run.frame_offsets_ns, expected);

  const std::string none = editedCopy(tmp, source, "notime.dcm", [](DcmDataset& ds) {
    ds.findAndDeleteElement(DCM_FrameTime);
    ds.findAndDeleteElement(DCM_CineRate);
    ds.findAndDeleteElement(DCM_RecommendedDisplayFrameRate);
  });
  EXPECT_NE(errorOf(readXaRun, none).find("FrameTime (0018,1063)"), std::string::npos);
}

// ---------------------------------------------------------------------------------
// Shutter geometry (no file needed)

TEST(XaShutterShape, CircularAndPolygonalIntersect) {
  XaShutter s;
  s.kind = XaShutter::Circular | XaShutter::Polygonal;
  s.center_col = 100;
  s.center_row = 100;
  s.radius = 50;
  s.vertices = {{0, 0}, {120, 0}, {120, 200}, {0, 200}};  // (col, row): keeps col < 120
  EXPECT_TRUE(s.contains(100, 100));
  EXPECT_FALSE(s.contains(130, 100));  // in the circle, outside the polygon
  EXPECT_FALSE(s.contains(100, 160));  // in the polygon, outside the circle
  EXPECT_TRUE(XaShutter{}.contains(-5, 1e6)) << "no shutter: everything is field";
}

}  // namespace
}  // namespace carmd::drivers
