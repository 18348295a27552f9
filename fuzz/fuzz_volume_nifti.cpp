// 3D volumes (drivers/volume_io.hpp): the input is a .nii file, read from a scratch path
// with readVolume, as `carmd register --volume` and the ray caster's loader do.
#include "core/error.hpp"
#include "drivers/volume_io.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

CARMD_FUZZ_TARGET(volume_nifti) {
  fuzz::quiet();
  const std::string path = fuzz::writeScratch("volume.nii", data, size);
  try {
    (void)readVolume(path, fuzz::limits());
  } catch (const InputError&) {
  }
  return 0;
}
