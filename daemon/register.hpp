#pragma once
// `carmd register`: the vessel model registered to recorded X-ray views (DICOM XA),
// one view or several of the same static scene jointly, or a given pose applied
// without refinement. Also the XA -> RegistrationView loading the benchmarks share.
#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "drivers/xa_run.hpp"
#include "registration/refine.hpp"
#include "registration/vessel_features.hpp"

namespace carmd {

// One frame of a recorded run as a registration view. The table displacement is
// relative to the first file of the set (geTableDisplacementLps).
struct XaRegistrationView {
  std::string path;
  int frame = 0;
  int frame_count = 0;
  Angulation angulation;
  RegistrationView view;
};

// `frame`: the frame of every file (default: each run's middle frame). Throws
// drivers::XaError for unreadable files or unknown geometry, UsageError for a
// frame index out of range.
// `table_reference`: the table position the patient frame refers to; default the
// first file's.
std::vector<XaRegistrationView> loadXaViews(const std::vector<std::string>& paths, std::optional<int> frame,
                                            const FeatureParams& features = {},
                                            const std::optional<drivers::GeTablePosition>& table_reference = {});

struct RegisterOptions {
  std::string model_path;
  std::vector<std::string> dicom_paths;
  std::optional<int> frame;
  std::optional<std::string> pose_path;  // apply this pose (JSON "pose": 4x4) instead of registering
  std::string start = "auto";            // auto | machine | search
};

// A pose file: JSON with "pose" (4 rows of 4, model -> patient), e.g. the output of
// `carmd register --json`, and the table position its patient frame refers to
// ("table_reference", GE raw table values), so another run of the study is placed
// with its own table move. Throws UsageError naming the file and field.
struct PoseFile {
  Eigen::Matrix4d pose = Eigen::Matrix4d::Identity();
  std::optional<drivers::GeTablePosition> table_reference;
};
PoseFile readPoseFile(const std::string& path);

// The whole report (see docs/registration.md for its fields).
nlohmann::json registerXa(const RegisterOptions& options);

// The report as a few lines of text for a person at the bench.
std::string registerReportText(const nlohmann::json& report);

}  // namespace carmd
