#pragma once
// Helpers shared by the fuzz targets (fuzz/CMakeLists.txt, docs/fuzzing.md).
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "core/input_limits.hpp"

// Each target's entry point. The fuzz build makes it libFuzzer's; built with
// CARMD_FUZZ_NO_MAIN (tests/test_fuzz_regressions.cpp) it is carmd_fuzz_NAME, so the
// regression tests run the very same code on the inputs that once crashed.
#ifdef CARMD_FUZZ_NO_MAIN
#define CARMD_FUZZ_TARGET(name) int carmd_fuzz_##name(const std::uint8_t* data, std::size_t size)
#else
#define CARMD_FUZZ_TARGET(name) extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
#endif

namespace carmd::fuzz {

// The memory limits the file targets read with: well under libFuzzer's
// -malloc_limit_mb (2048), so a header claiming a huge volume or run must be refused
// by carmd's own check (a clear error) rather than reach the allocator.
inline carmd::InputLimits limits() {
  carmd::InputLimits l;
  l.max_volume_mib = 512;
  l.max_run_mib = 512;
  return l;
}

// Quietens logging (spdlog off, DCMTK fatal only) once per process; every target calls it first.
void quiet();

// A private directory in /dev/shm (tmpfs), made once per process: file-based readers
// read the fuzz input from a file there.
const std::string& scratchDir();

// Writes `bytes` to scratchDir()/name (replacing it) and returns the path.
std::string writeScratch(const std::string& name, const std::uint8_t* data, std::size_t size);
std::string writeScratch(const std::string& name, std::string_view bytes);

// Splits the input at every occurrence of `sep` (a multi-byte marker that the seeds
// and dictionaries use), at most `max_parts` parts (the last keeps the rest).
std::vector<std::string_view> splitInput(std::string_view input, std::string_view sep, std::size_t max_parts);

}  // namespace carmd::fuzz
