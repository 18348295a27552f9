#include "drivers/volume_io.hpp"

#include "core/progress.hpp"

#include <filesystem>
#include <system_error>

#include "drivers/volume_common.hpp"

namespace carmd {

VolumeError::VolumeError(const std::string& file, const std::string& field, const std::string& why)
    : InputError(file + ": " + field + ": " + why, "volume"), file_(file), field_(field) {}

Volume readVolume(const std::string& path, const InputLimits& limits) {
  namespace fs = std::filesystem;
  using namespace volume_detail;
  std::error_code ec;
  const fs::file_status status = fs::status(path, ec);
  if (!fs::exists(status)) fail(path, "file", "not found");
  // One step: the readers read whole files; the heartbeat says it goes on.
  Progress progress("loading volume " + fs::path(path).filename().string(), 1.0);
  progress.set(0.0, fs::is_directory(status) ? "reading the DICOM series" : "reading");
  if (fs::is_directory(status)) return readDicomDirectory(path, limits);

  const std::string name = lowercase(fs::path(path).filename().string());
  if (endsWith(name, ".mha") || endsWith(name, ".mhd")) return readMetaImage(path, limits);
  if (endsWith(name, ".nrrd") || endsWith(name, ".nhdr")) return readNrrd(path, limits);
  if (endsWith(name, ".nii") || endsWith(name, ".nii.gz")) return readNifti(path, limits);
  if (endsWith(name, ".dcm") || hasDicomPreamble(path)) return readDicomFile(path, limits);
  fail(path, "extension",
       "unknown format '" + fs::path(path).extension().string() +
           "' (expected .mha, .mhd, .nrrd, .nhdr, .nii, .nii.gz, .dcm or a DICOM directory)");
}

}  // namespace carmd
