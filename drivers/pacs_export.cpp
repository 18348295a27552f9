#include "drivers/pacs_export.hpp"

#include <dcmtk/config/osconfig.h>  // first of DCMTK's headers
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcitem.h>
#include <dcmtk/dcmdata/dcpixel.h>
#include <dcmtk/dcmdata/dcuid.h>
#include <dcmtk/ofstd/ofdatime.h>

#include <cstdio>
#include <ctime>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/error.hpp"

namespace carmd::drivers {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

[[noreturn]] void refuse(const std::string& what) { throw InputError(what, "pacs"); }

std::string newUid() {
  char buf[100];
  dcmGenerateUniqueIdentifier(buf, SITE_INSTANCE_UID_ROOT);
  return buf;
}

// The patient, study and source-instance attributes a derived image takes from the
// DICOM run it was made from.
const DcmTagKey kCopied[] = {DCM_SpecificCharacterSet, DCM_PatientName, DCM_PatientID, DCM_PatientBirthDate,
                             DCM_PatientSex, DCM_StudyInstanceUID, DCM_StudyDate, DCM_StudyTime, DCM_StudyID,
                             DCM_AccessionNumber, DCM_ReferringPhysicianName, DCM_StudyDescription};

struct Source {
  std::unique_ptr<DcmFileFormat> file;  // header only (up to the pixel data)
  fs::path path;
};

Source readSource(const fs::path& path, const fs::path& summary) {
  Source s{std::make_unique<DcmFileFormat>(), path};
  if (!fs::exists(path))
    refuse(summary.string() + ": the replayed run " + path.string() +
           " is gone; its patient and study identifiers are needed to send this recording");
  const OFCondition c = s.file->loadFileUntilTag(path.c_str(), EXS_Unknown, EGL_noChange, DCM_MaxReadLength,
                                                 ERM_autoDetect, DCM_PixelData);
  if (c.bad()) refuse(path.string() + ": not a readable DICOM file: " + c.text());
  return s;
}

std::string ds(double ms) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3f", ms);
  return buf;
}

// Pixels per instance at most: well inside the 32-bit length of an uncompressed
// PixelData element, and what one conversion holds in memory. A longer run is sent
// as several instances of one series (consecutive frames, each its own frame times).
constexpr std::uint64_t kMaxInstanceBytes = std::uint64_t{1} << 30;

struct Plane {
  std::string name;  // "" (one plane), "A", "B"
  std::vector<fs::path> pngs;
  std::vector<std::int64_t> t_capture_ns;
};

void writeInstance(const Plane& plane, const fs::path& out, const Source* source, const std::string& study_uid,
                   const std::string& series_uid, int instance_number) {
  DcmFileFormat file;
  DcmDataset& d = *file.getDataset();
  const auto put = [&](const DcmTagKey& tag, const std::string& value) {
    const OFCondition c = d.putAndInsertOFStringArray(tag, value.c_str());
    if (c.bad()) throw RuntimeFailure(out.string() + ": " + DcmTag(tag).getTagName() + ": " + c.text(), "pacs");
  };
  OFDateTime now = OFDateTime::getCurrentDateTime();
  OFString date, time;
  now.getDate().getISOFormattedDate(date, OFFalse);
  now.getTime().getISOFormattedTime(time, OFTrue, OFFalse, OFFalse, OFFalse);

  const std::string sop_uid = newUid();
  put(DCM_SOPClassUID, UID_MultiframeTrueColorSecondaryCaptureImageStorage);
  put(DCM_SOPInstanceUID, sop_uid);
  put(DCM_InstanceCreationDate, date.c_str());
  put(DCM_InstanceCreationTime, time.c_str());
  // Patient and study: the source run's, else empty (type 2) and a new study.
  for (const DcmTagKey& tag : kCopied) put(tag, "");
  if (source) {
    DcmDataset& s = *source->file->getDataset();
    for (const DcmTagKey& tag : kCopied) {
      OFString v;
      if (s.findAndGetOFStringArray(tag, v).good()) put(tag, v.c_str());
    }
    if (OFString v; s.findAndGetOFString(DCM_SpecificCharacterSet, v).bad() || v.empty())
      d.findAndDeleteElement(DCM_SpecificCharacterSet);
  } else {
    d.findAndDeleteElement(DCM_SpecificCharacterSet);
    put(DCM_StudyDate, date.c_str());
    put(DCM_StudyTime, time.c_str());
  }
  put(DCM_StudyInstanceUID, study_uid);
  // Series and equipment.
  put(DCM_Modality, source ? "XA" : "OT");
  put(DCM_SeriesInstanceUID, series_uid);
  put(DCM_SeriesNumber, "900");
  put(DCM_SeriesDescription, "carmd overlay" + (plane.name.empty() ? "" : " plane " + plane.name));
  put(DCM_ConversionType, "WSD");
  put(DCM_Manufacturer, "carmd");
  put(DCM_SecondaryCaptureDeviceManufacturer, "carmd");
  put(DCM_SecondaryCaptureDeviceManufacturerModelName, "carmd virtual mirror");
  // The image.
  put(DCM_InstanceNumber, std::to_string(instance_number));
  put(DCM_PatientOrientation, "");
  put(DCM_ContentDate, date.c_str());
  put(DCM_ContentTime, time.c_str());
  put(DCM_ImageType, "DERIVED\\SECONDARY");
  put(DCM_DerivationDescription, "carmd: live frames with the registered vessel overlay and the virtual mirror");
  put(DCM_BurnedInAnnotation, "NO");
  if (source) {
    DcmDataset& s = *source->file->getDataset();
    OFString cls, inst;
    if (s.findAndGetOFString(DCM_SOPClassUID, cls).good() && s.findAndGetOFString(DCM_SOPInstanceUID, inst).good()) {
      DcmItem* item = nullptr;
      if (d.findOrCreateSequenceItem(DCM_SourceImageSequence, item).good()) {
        item->putAndInsertOFStringArray(DCM_ReferencedSOPClassUID, cls);
        item->putAndInsertOFStringArray(DCM_ReferencedSOPInstanceUID, inst);
      }
    }
  }
  // Pixels: every PNG as RGB, all of the first one's size, decoded straight into
  // the element's own buffer.
  const cv::Mat first = cv::imread(plane.pngs.front().string(), cv::IMREAD_COLOR);
  if (first.empty()) refuse(plane.pngs.front().string() + ": missing or not a readable PNG");
  const int rows = first.rows, cols = first.cols;
  if (rows > 65535 || cols > 65535) refuse(plane.pngs.front().string() + ": too large for DICOM rows/columns");
  const std::size_t frame_bytes = static_cast<std::size_t>(rows) * cols * 3;
  const std::uint64_t total_bytes = static_cast<std::uint64_t>(frame_bytes) * plane.pngs.size();
  if (total_bytes > kMaxInstanceBytes)  // exportRecording splits runs below this
    throw RuntimeFailure(out.string() + ": " + std::to_string(total_bytes) + " bytes of pixels for one instance", "pacs");
  auto pixel_data = std::make_unique<DcmPixelData>(DcmTag(DCM_PixelData, EVR_OB));
  Uint8* pixels = nullptr;
  if (pixel_data->createUint8Array(static_cast<Uint32>(total_bytes), pixels).bad() || !pixels)
    throw RuntimeFailure(out.string() + ": no memory for " + std::to_string(plane.pngs.size()) + " frames", "pacs");
  for (std::size_t k = 0; k < plane.pngs.size(); ++k) {
    const fs::path& png = plane.pngs[k];
    const cv::Mat bgr = k == 0 ? first : cv::imread(png.string(), cv::IMREAD_COLOR);
    if (bgr.empty()) refuse(png.string() + ": missing or not a readable PNG");
    if (bgr.rows != rows || bgr.cols != cols)
      refuse(png.string() + ": " + std::to_string(bgr.cols) + "x" + std::to_string(bgr.rows) + ", the run's frames are " +
             std::to_string(cols) + "x" + std::to_string(rows));
    cv::Mat rgb(rows, cols, CV_8UC3, pixels + k * frame_bytes);
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  }
  d.putAndInsertUint16(DCM_SamplesPerPixel, 3);
  put(DCM_PhotometricInterpretation, "RGB");
  d.putAndInsertUint16(DCM_PlanarConfiguration, 0);
  d.putAndInsertUint16(DCM_Rows, static_cast<Uint16>(rows));
  d.putAndInsertUint16(DCM_Columns, static_cast<Uint16>(cols));
  d.putAndInsertUint16(DCM_BitsAllocated, 8);
  d.putAndInsertUint16(DCM_BitsStored, 8);
  d.putAndInsertUint16(DCM_HighBit, 7);
  d.putAndInsertUint16(DCM_PixelRepresentation, 0);
  // Frame times (ms) from the capture timestamps: the vector (0, then each interval)
  // and their mean.
  put(DCM_NumberOfFrames, std::to_string(plane.pngs.size()));
  d.putAndInsertTagKey(DCM_FrameIncrementPointer, DCM_FrameTimeVector);
  std::string vector = "0";
  double total_ms = 0;
  for (std::size_t k = 1; k < plane.t_capture_ns.size(); ++k) {
    const double ms = static_cast<double>(plane.t_capture_ns[k] - plane.t_capture_ns[k - 1]) / 1e6;
    total_ms += ms;
    vector += "\\" + ds(ms);
  }
  put(DCM_FrameTimeVector, vector);
  if (plane.t_capture_ns.size() > 1)
    put(DCM_FrameTime, ds(total_ms / static_cast<double>(plane.t_capture_ns.size() - 1)));
  const OFCondition pc = d.insert(pixel_data.get(), OFTrue);
  if (pc.bad()) throw RuntimeFailure(out.string() + ": pixel data: " + pc.text(), "pacs");
  pixel_data.release();  // the data set's now

  const fs::path tmp = out.string() + ".part";
  const OFCondition c = file.saveFile(tmp.c_str(), EXS_LittleEndianExplicit);
  if (c.bad()) throw RuntimeFailure(tmp.string() + ": cannot write: " + c.text(), "pacs");
  fs::rename(tmp, out);
}

}  // namespace

RecordingExport exportRecording(const fs::path& dir) {
  const fs::path summary_path = dir / "summary.json", jsonl_path = dir / "frames.jsonl";
  const fs::path pacs_dir = dir / "pacs", manifest_path = pacs_dir / "export.json";
  if (!fs::exists(jsonl_path)) refuse(dir.string() + ": not a carmd recording (no frames.jsonl)");
  if (!fs::exists(summary_path)) refuse(dir.string() + ": the recording is not finished (no summary.json)");
  json summary;
  try {
    std::ifstream in(summary_path);
    summary = json::parse(in);
  } catch (const json::exception& e) {
    refuse(summary_path.string() + ": " + e.what());
  }
  RecordingExport result;
  // The raw run: what was replayed (a recording of devices or the simulator keeps no raw frames).
  if (summary.value("source", "") == "replay") {
    const json files = summary.contains("files") ? summary["files"] : json::array({summary.value("file", "")});
    for (const json& f : files) result.raw.push_back(fs::absolute(f.get<std::string>()));
  }
  // Converted before: the same instances again.
  if (fs::exists(manifest_path)) {
    try {
      std::ifstream in(manifest_path);
      const json m = json::parse(in);
      for (const json& f : m.at("overlay")) result.overlay.push_back(pacs_dir / f.get<std::string>());
      result.frames = m.at("frames").get<std::size_t>();
      bool complete = true;
      for (const fs::path& p : result.overlay) complete = complete && fs::exists(p);
      if (complete) return result;
      result.overlay.clear();
    } catch (const json::exception&) {
      result.overlay.clear();
    }
  }

  std::map<std::string, Plane> planes;
  {
    std::ifstream in(jsonl_path);
    std::string line;
    std::size_t n = 0;
    while (std::getline(in, line)) {
      ++n;
      if (line.empty()) continue;
      json rec;
      try {
        rec = json::parse(line);
      } catch (const json::exception& e) {
        refuse(jsonl_path.string() + ":" + std::to_string(n) + ": " + e.what());
      }
      if (!rec.contains("t_capture_ns")) refuse(jsonl_path.string() + ":" + std::to_string(n) + ": record without t_capture_ns");
      // A frame recorded without its picture ([record] png_every, or a PNG the disk refused).
      if (!rec.contains("png")) continue;
      Plane& p = planes[rec.value("plane", "")];
      p.name = rec.value("plane", "");
      p.pngs.push_back(dir / rec["png"].get<std::string>());
      p.t_capture_ns.push_back(rec["t_capture_ns"].get<std::int64_t>());
    }
  }
  if (planes.empty()) refuse(jsonl_path.string() + ": no frames recorded");

  std::vector<Source> sources;
  for (const fs::path& raw : result.raw) sources.push_back(readSource(raw, summary_path));
  std::string study_uid = newUid();
  if (!sources.empty()) {
    OFString v;
    if (sources[0].file->getDataset()->findAndGetOFString(DCM_StudyInstanceUID, v).good() && !v.empty())
      study_uid = v.c_str();
  }
  const std::string series_uid = newUid();
  std::error_code ec;
  fs::create_directories(pacs_dir, ec);
  if (ec) refuse(pacs_dir.string() + ": cannot create: " + ec.message());
  json names = json::array();
  int number = 0;
  for (const auto& [name, plane] : planes) {
    const Source* source = nullptr;
    if (!sources.empty()) source = &sources[(name == "B" && sources.size() > 1) ? 1 : 0];
    const std::string stem = name.empty() || name == "A" ? "overlay" : "overlay-" + name;
    // Frames per instance, from the first frame's size.
    const cv::Mat first = cv::imread(plane.pngs.front().string(), cv::IMREAD_COLOR);
    if (first.empty()) refuse(plane.pngs.front().string() + ": missing or not a readable PNG");
    const std::uint64_t frame_bytes = static_cast<std::uint64_t>(first.rows) * first.cols * 3;
    const std::size_t per = static_cast<std::size_t>(std::max<std::uint64_t>(1, kMaxInstanceBytes / frame_bytes));
    for (std::size_t at = 0, part = 0; at < plane.pngs.size(); at += per, ++part) {
      const std::size_t end = std::min(plane.pngs.size(), at + per);
      Plane chunk{plane.name, {plane.pngs.begin() + at, plane.pngs.begin() + end},
                  {plane.t_capture_ns.begin() + at, plane.t_capture_ns.begin() + end}};
      const std::string file = stem + (part == 0 ? "" : "-" + std::to_string(part + 1)) + ".dcm";
      writeInstance(chunk, pacs_dir / file, source, study_uid, series_uid, ++number);
      result.overlay.push_back(pacs_dir / file);
      result.frames += chunk.pngs.size();
      names.push_back(file);
    }
  }
  const fs::path tmp = manifest_path.string() + ".part";
  std::ofstream(tmp) << json{{"overlay", names}, {"frames", result.frames}}.dump(2) << "\n";
  fs::rename(tmp, manifest_path);
  return result;
}

}  // namespace carmd::drivers
