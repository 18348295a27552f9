#pragma once
// How much memory one input may take once read: a 3D volume, a recorded XA run.
// Checked from the header, before anything is allocated, so that a huge (or
// lying) file is refused with a clear error instead of exhausting the machine.
#include <cstdint>

#include "core/options.hpp"

namespace carmd {

struct InputLimits {
  double max_volume_mib = 4096.0;  // voxels as held (float): 512^3 is 512 MiB, 1024^3 is 4 GiB
  double max_run_mib = 4096.0;     // decoded frames (16 bits a pixel): 1024^2 x 2000 frames is 4 GiB

  std::uint64_t volumeBytes() const { return static_cast<std::uint64_t>(max_volume_mib * 1024.0 * 1024.0); }
  std::uint64_t runBytes() const { return static_cast<std::uint64_t>(max_run_mib * 1024.0 * 1024.0); }

  // [limits]
  template <class V>
  void visitFields(V& v) {
    v.field("max_volume_mib", max_volume_mib, "a volume larger than this once read is refused", Range{1, 1 << 20});
    v.field("max_run_mib", max_run_mib, "an XA run whose decoded frames are larger than this is refused",
            Range{1, 1 << 20});
  }
};

}  // namespace carmd
