// VTK centerlines (registration/vtk_centerlines.hpp): the input is a .vtp file, read
// from a scratch path with readVesselModelVtk, with and without merging coincident points.
#include "core/error.hpp"
#include "fuzz/fuzz_support.hpp"
#include "registration/vtk_centerlines.hpp"

using namespace carmd;

CARMD_FUZZ_TARGET(vtk_xml) {
  fuzz::quiet();
  const std::string path = fuzz::writeScratch("centerlines.vtp", data, size);
  for (const bool merge : {true, false}) {
    try {
      VtkReadOptions options;
      options.merge_coincident_points = merge;
      (void)readVesselModelVtk(path, options);
    } catch (const InputError&) {
    }
  }
  return 0;
}
