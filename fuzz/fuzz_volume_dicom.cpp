// DICOM volumes (drivers/volume_io.hpp: a single multi-frame file or a directory
// series): the input is one DICOM file, or several separated by the marker
// "CARMD-NEXT-FILE" (at most 4), which become the files of a series directory. The
// first file is also read on its own.
#include <filesystem>

#include "core/error.hpp"
#include "drivers/dicom_pixels.hpp"
#include "drivers/volume_io.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

CARMD_FUZZ_TARGET(volume_dicom) {
  drivers::registerDicomDecoders();  // first: quiet() then overrides its log level
  fuzz::quiet();
  static const std::string dir = [] {
    const std::string d = fuzz::scratchDir() + "/series";
    std::filesystem::create_directories(d);
    return d;
  }();
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  const auto files = fuzz::splitInput(input, "CARMD-NEXT-FILE", 4);
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec)) std::filesystem::remove(e.path(), ec);
  for (std::size_t i = 0; i < files.size(); ++i)
    (void)fuzz::writeScratch("series/slice" + std::to_string(i) + ".dcm", files[i]);
  try {
    (void)readVolume(dir + "/slice0.dcm", fuzz::limits());
  } catch (const InputError&) {
  }
  if (files.size() > 1) try {
      (void)readVolume(dir, fuzz::limits());
    } catch (const InputError&) {
    }
  return 0;
}
