#pragma once
// `carmd bench instrument`: the live instrument (registration/instrument.hpp) against
// the simulator's truth. A catheter advances through the phantom's tree in several
// C-arm views, from outside the field to the deepest leaf and on out of the vessels;
// every frame is exposed with quantum noise, the tip found and back-projected onto
// the model under the true pose (and under a pose off by a small registration
// error). Reported: the fraction of frames, where the tip is visible inside a vessel,
// whose 3D tip lies within 1 mm of the truth (target >= 90 %), the error's median and
// p95, and the frames with the tip outside the vessels that were tracked anyway
// (target 0: lost, never wrong). JSON on stdout; nothing asserts on it.
#include <cstdint>
#include <nlohmann/json.hpp>

namespace carmd {

struct BenchInstrumentOptions {
  bool quick = false;          // two views, a coarser advance (CI)
  std::uint32_t seed = 1;      // phantom, noise and the registration error's direction
  double step_mm = 0.5;        // how far the tip advances between frames
};

nlohmann::json benchInstrument(const BenchInstrumentOptions& options);

}  // namespace carmd
