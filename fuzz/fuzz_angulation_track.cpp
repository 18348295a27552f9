// A video's angulation track (drivers/angulation_track.hpp): the input is a JSON-lines
// file, read from a scratch path with readAngulationTrack.
#include "core/error.hpp"
#include "drivers/angulation_track.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

CARMD_FUZZ_TARGET(angulation_track) {
  fuzz::quiet();
  const std::string path = fuzz::writeScratch("track.jsonl", data, size);
  try {
    (void)drivers::readAngulationTrack(path);
  } catch (const InputError&) {
  }
  return 0;
}
