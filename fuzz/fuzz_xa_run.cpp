// DICOM XA runs (drivers/xa_run.hpp, dicom_pixels.hpp; carmd's code over DCMTK): the
// input is a DICOM file, read from a scratch path with readXaRun (frames, timing,
// geometry, shutter, GE table) and readXaFramesOnly.
#include "core/error.hpp"
#include "drivers/dicom_pixels.hpp"
#include "drivers/xa_run.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

CARMD_FUZZ_TARGET(xa_run) {
  drivers::registerDicomDecoders();  // first: quiet() then overrides its log level
  fuzz::quiet();
  const std::string path = fuzz::writeScratch("run.dcm", data, size);
  try {
    const drivers::XaRun run = drivers::readXaRun(path, fuzz::limits());
    if (!run.frames.empty()) (void)run.shutter.contains(run.frames[0].width / 2.0, run.frames[0].height / 2.0);
  } catch (const InputError&) {
  }
  try {
    (void)drivers::readXaFramesOnly(path, fuzz::limits());
  } catch (const InputError&) {
  }
  return 0;
}
