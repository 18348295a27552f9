#include "daemon/register.hpp"

#include <Eigen/LU>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iomanip>
#include <sstream>

#include "daemon/commands.hpp"
#include "daemon/json_eigen.hpp"
#include "drivers/xa_run.hpp"
#include "registration/global_search.hpp"
#include "registration/vtk_centerlines.hpp"

namespace carmd {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

double msSince(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

cv::Mat shutterField(const drivers::XaShutter& shutter, int width, int height) {
  if (shutter.kind == drivers::XaShutter::None) return {};
  cv::Mat field(height, width, CV_8U);
  for (int r = 0; r < height; ++r)
    for (int c = 0; c < width; ++c) field.at<unsigned char>(r, c) = shutter.contains(c, r) ? 255 : 0;
  return field;
}

json fitJson(const ViewFit& f) {
  return {{"points_in_field", f.points_in_field},       {"inlier_fraction", f.inlier_fraction},
          {"mean_px", f.mean_px},                       {"median_px", f.median_px},
          {"mean_inlier_px", f.mean_inlier_px},         {"mean_mm_detector", f.mean_mm_detector},
          {"mean_mm_isocentre", f.mean_mm_isocentre}, {"median_mm_isocentre", f.median_mm_isocentre},
          {"chance_inlier_fraction", f.chance_inlier_fraction}, {"coverage", f.coverage},
          {"chance_coverage", f.chance_coverage}, {"local_coverage", f.local_coverage},
          {"chance_local_coverage", f.chance_local_coverage}, {"centreline_px", f.centreline_px}};
}

json angulationJson(const Angulation& a) {
  return {{"primary_deg", a.primary_deg}, {"secondary_deg", a.secondary_deg}, {"sid_mm", a.sid_mm},
          {"sod_mm", a.sod_mm},           {"table_mm", toJson(a.table_mm)}};
}

}  // namespace

PoseFile readPoseFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw UsageError("--pose " + path + ": cannot open");
  json j;
  try {
    in >> j;
  } catch (const json::exception& e) {
    throw UsageError("--pose " + path + ": not JSON: " + e.what());
  }
  if (j.is_object() && j.value("status", "") == "failed")
    throw UsageError("--pose " + path + ": the registration it records failed (" + j.value("reason", "") +
                     "): it holds no pose to apply");
  const json& rows = j.contains("pose") ? j["pose"] : j;
  Eigen::Matrix4d T;
  if (!rows.is_array() || rows.size() != 4) throw UsageError("--pose " + path + ": \"pose\" must be 4 rows of 4 numbers");
  for (int r = 0; r < 4; ++r) {
    if (!rows[r].is_array() || rows[r].size() != 4)
      throw UsageError("--pose " + path + ": \"pose\" row " + std::to_string(r) + " must hold 4 numbers");
    for (int c = 0; c < 4; ++c) {
      if (!rows[r][c].is_number())
        throw UsageError("--pose " + path + ": \"pose\"[" + std::to_string(r) + "][" + std::to_string(c) +
                         "] is not a number");
      T(r, c) = rows[r][c].get<double>();
    }
  }
  const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
  if (!T.allFinite() || (R * R.transpose() - Eigen::Matrix3d::Identity()).norm() > 1e-4 || R.determinant() < 0 ||
      T.row(3) != Eigen::RowVector4d(0, 0, 0, 1))
    throw UsageError("--pose " + path + ": \"pose\" is not a rigid transform (rotation + translation, last row 0 0 0 1)");
  PoseFile file{T, std::nullopt};
  if (j.contains("table_reference") && !j["table_reference"].is_null()) {
    const json& t = j["table_reference"];
    drivers::GeTablePosition ref;
    ref.present = true;
    try {
      ref.vertical_mm = t.at("vertical_mm").get<double>();
      ref.longitudinal_mm = t.at("longitudinal_mm").get<double>();
      ref.lateral_mm = t.at("lateral_mm").get<double>();
    } catch (const json::exception&) {
      throw UsageError("--pose " + path + ": \"table_reference\" needs numbers vertical_mm, longitudinal_mm, lateral_mm");
    }
    file.table_reference = ref;
  }
  return file;
}

namespace {

double meanOver(const std::vector<ViewFit>& fits, double ViewFit::*field) {
  double s = 0.0;
  for (const ViewFit& f : fits) s += f.*field;
  return fits.empty() ? 0.0 : s / static_cast<double>(fits.size());
}

}  // namespace

std::vector<XaRegistrationView> loadXaViews(const std::vector<std::string>& paths, std::optional<int> frame,
                                            const FeatureParams& features,
                                            const std::optional<drivers::GeTablePosition>& table_reference) {
  std::vector<XaRegistrationView> out;
  drivers::GeTablePosition reference = table_reference.value_or(drivers::GeTablePosition{});
  for (const std::string& path : paths) {
    const drivers::XaRun run = drivers::readXaRun(path);
    const int n = static_cast<int>(run.frames.size());
    const int k = frame.value_or(n / 2);
    if (k < 0 || k >= n)
      throw UsageError(path + ": --frame " + std::to_string(k) + " out of range (the run has " + std::to_string(n) +
                       " frames, 0.." + std::to_string(n - 1) + ")");
    if (out.empty() && !table_reference) reference = run.ge_table;
    XaRegistrationView v;
    v.path = path;
    v.frame = k;
    v.frame_count = n;
    v.angulation = run.angulation[static_cast<size_t>(k)];
    v.angulation.table_mm = drivers::geTableDisplacementLps(run.ge_table, reference);
    v.view.view = makeCarmView(v.angulation, run.detector);
    const GreyImage& image = run.frames[static_cast<size_t>(k)];
    v.view.maps = computeFeatureMaps(image, features, shutterField(run.shutter, image.width, image.height));
    out.push_back(std::move(v));
  }
  return out;
}

json registerXa(const RegisterOptions& options) {
  const auto t_total = Clock::now();
  if (options.dicom_paths.empty()) throw UsageError("register: at least one --dicom file is needed");
  if (options.start != "auto" && options.start != "machine" && options.start != "search")
    throw UsageError("register: --start must be auto, machine or search (got \"" + options.start + "\")");
  const VesselModel model = loadVesselModel(options.model_path);
  const std::optional<PoseFile> pose_file =
      options.pose_path ? std::optional(readPoseFile(*options.pose_path)) : std::nullopt;
  const std::optional<Eigen::Matrix4d> given = pose_file ? std::optional(pose_file->pose) : std::nullopt;

  const auto t_features = Clock::now();
  const std::vector<XaRegistrationView> xa =
      loadXaViews(options.dicom_paths, options.frame, {}, pose_file ? pose_file->table_reference : std::nullopt);
  const double features_ms = msSince(t_features);
  std::vector<RegistrationView> views;
  for (const XaRegistrationView& v : xa) views.push_back(v.view);

  json report = {{"model", options.model_path}, {"model_points", model.points.size()}};
  Eigen::Matrix4d initial = given.value_or(Eigen::Matrix4d::Identity());
  RefineResult result;
  std::string start = given ? "pose" : options.start;
  double search_ms = 0.0, refine_ms = 0.0;
  json search_json = nullptr;
  if (!given) {
    const auto t_refine = Clock::now();
    // The machine start: the model's stored pose (identity: the model is in patient
    // coordinates) under the C-arm's geometry. Where the model is in some other frame
    // it projects outside the views or fails to refine; `auto` then searches.
    if (options.start != "search") result = refineViews(model, views, initial);
    refine_ms = msSince(t_refine);
    if (options.start == "search" || (options.start == "auto" && result.record.status == RegistrationStatus::Failed)) {
      if (options.start == "auto") report["machine_start"] = {{"status", "failed"}, {"reason", result.record.reason}};
      start = "search";
      const GlobalSearchResult g = globalPoseSearch(model, views);
      search_ms = g.seconds * 1e3;
      initial = g.start_pose;
      result = g.best;
      search_json = {{"centroid_mm", toJson(g.centroid_lps)}, {"candidates_refined", g.candidates_refined},
                     {"ms", search_ms}};
    } else {
      start = "machine";
    }
  }
  const Eigen::Matrix4d final_pose = given ? *given : result.record.pose;

  json views_json = json::array();
  std::vector<ViewFit> initial_fits, final_fits;
  for (size_t i = 0; i < xa.size(); ++i) {
    const ViewFit before = evaluateFit(model, views[i], initial);
    const ViewFit after = evaluateFit(model, views[i], final_pose);
    initial_fits.push_back(before);
    final_fits.push_back(after);
    views_json.push_back({{"file", xa[i].path},
                          {"frame", xa[i].frame},
                          {"frames", xa[i].frame_count},
                          {"angulation", angulationJson(xa[i].angulation)},
                          {"pixel_spacing_mm", xa[i].view.view.detector.spacing_col_mm},
                          {"vessel_fraction", xa[i].view.maps.vessel_fraction},
                          {"initial", fitJson(before)},
                          {"final", fitJson(after)}});
  }
  report["views"] = views_json;
  report["start"] = start;
  report["search"] = search_json;
  report["initial_pose"] = rowMajor(initial);
  // model -> patient (LPS), what --pose reads back. A refused pose is reported apart,
  // so that no later step applies it by accident.
  const bool refused = !given && result.record.status == RegistrationStatus::Failed;
  report["pose"] = refused ? json(nullptr) : rowMajor(final_pose);
  report["refused_pose"] = refused ? rowMajor(final_pose) : json(nullptr);
  report["pose_frame"] = "model -> patient (DICOM LPS, mm) at the table position table_reference";
  const drivers::GeTablePosition reference =
      pose_file && pose_file->table_reference ? *pose_file->table_reference : drivers::readXaRun(xa.front().path).ge_table;
  report["table_reference"] = reference.present ? json{{"vertical_mm", reference.vertical_mm},
                                                       {"longitudinal_mm", reference.longitudinal_mm},
                                                       {"lateral_mm", reference.lateral_mm}}
                                                 : json(nullptr);
  if (given) {
    report["status"] = "applied";
    report["reason"] = "pose given with --pose: not refined";
  } else {
    report["status"] = toString(result.record.status);
    report["reason"] = result.record.reason;
    report["residual_px"] = result.record.residual_px ? json(*result.record.residual_px) : json(nullptr);
    report["iterations"] = result.iterations;
    report["depth_prior"] = result.depth_prior;
  }
  report["mean_reprojection"] = {{"initial_mm_detector", meanOver(initial_fits, &ViewFit::mean_mm_detector)},
                                 {"final_mm_detector", meanOver(final_fits, &ViewFit::mean_mm_detector)},
                                 {"final_mm_isocentre", meanOver(final_fits, &ViewFit::mean_mm_isocentre)},
                                 {"final_median_mm_isocentre", meanOver(final_fits, &ViewFit::median_mm_isocentre)}};
  report["time_ms"] = {{"features", features_ms}, {"machine_refine", refine_ms}, {"search", search_ms},
                       {"total", msSince(t_total)}};
  return report;
}

std::string registerReportText(const json& r) {
  std::ostringstream os;
  os << std::fixed << std::setprecision(3);
  os << "model " << r["model"].get<std::string>() << " (" << r["model_points"] << " points), start "
     << r["start"].get<std::string>() << "\n";
  os << "status " << r["status"].get<std::string>();
  if (!r["reason"].get<std::string>().empty()) os << " (" << r["reason"].get<std::string>() << ")";
  os << "\n";
  for (const json& v : r["views"]) {
    if (v["final"]["points_in_field"].get<int>() == 0) {
      os << "  " << v["file"].get<std::string>() << " frame " << v["frame"]
         << ": no model point projects into the field at the reported pose\n";
      continue;
    }
    os << "  " << v["file"].get<std::string>() << " frame " << v["frame"] << ": mean reprojection "
       << v["initial"]["mean_mm_detector"].get<double>() << " -> " << v["final"]["mean_mm_detector"].get<double>()
       << " mm at the detector (" << v["final"]["mean_mm_isocentre"].get<double>() << " mm at the isocentre, median "
       << v["final"]["median_mm_isocentre"].get<double>() << "), " << std::setprecision(0)
       << 100 * v["final"]["inlier_fraction"].get<double>() << " % inliers" << std::setprecision(3) << "\n";
  }
  const bool refused = r["pose"].is_null();
  os << (refused ? "refused pose, not to be applied (model -> patient LPS):\n" : "pose (model -> patient LPS):\n");
  for (const json& row : refused ? r["refused_pose"] : r["pose"]) {
    os << "  ";
    for (const json& x : row) os << std::setw(11) << x.get<double>();
    os << "\n";
  }
  os << "time " << r["time_ms"]["total"].get<double>() << " ms\n";
  return os.str();
}

}  // namespace carmd
