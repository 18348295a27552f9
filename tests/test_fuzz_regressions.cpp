// Inputs that once crashed a fuzz target (fuzz/, docs/fuzzing.md), kept as files under
// tests/fuzz-regressions/<target>/ and run through the very harness code of that target
// (fuzz/fuzz_<target>.cpp built with CARMD_FUZZ_NO_MAIN): each must now be refused with
// a clear error or accepted, never crash. The hand-written seeds under fuzz/seeds/ run
// the same way, so the harnesses themselves are checked by every build.
#include <gtest/gtest.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#define CARMD_FUZZ_TARGETS(X)                                                                                     \
  X(angulation_serial) X(angulation_udp) X(hid_descriptor) X(hid_recording) X(config) X(xa_run)                  \
  X(volume_metaimage) X(volume_nrrd) X(volume_nifti) X(volume_dicom) X(vtk_legacy) X(vtk_xml) X(igtl)            \
  X(http_settings) X(http_mirror) X(pacs_received) X(angulation_track) X(raw_recording)

#define CARMD_DECLARE(name) int carmd_fuzz_##name(const std::uint8_t* data, std::size_t size);
CARMD_FUZZ_TARGETS(CARMD_DECLARE)
#undef CARMD_DECLARE

namespace {
namespace fs = std::filesystem;

struct Target {
  const char* name;
  int (*run)(const std::uint8_t*, std::size_t);
};
#define CARMD_ENTRY(name) Target{#name, &carmd_fuzz_##name},
const std::vector<Target> kTargets = {CARMD_FUZZ_TARGETS(CARMD_ENTRY)};
#undef CARMD_ENTRY

// Runs every file under root/<target>/ through its target; returns how many ran.
int runAll(const fs::path& root) {
  int ran = 0;
  for (const Target& t : kTargets) {
    const fs::path dir = root / t.name;
    if (!fs::is_directory(dir)) continue;
    for (const auto& e : fs::directory_iterator(dir)) {
      if (!e.is_regular_file()) continue;
      std::ifstream in(e.path(), std::ios::binary);
      const std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
      SCOPED_TRACE(e.path().string());
      EXPECT_NO_THROW(t.run(bytes.data(), bytes.size()));
      ++ran;
    }
  }
  return ran;
}
}  // namespace

TEST(FuzzRegressions, EveryInputThatOnceCrashedIsHandled) {
  const fs::path root = fs::path(CARMD_SOURCE_DIR) / "tests" / "fuzz-regressions";
  ASSERT_TRUE(fs::is_directory(root)) << root;
  runAll(root);
}

TEST(FuzzRegressions, EveryHandWrittenSeedRuns) {
  EXPECT_GT(runAll(fs::path(CARMD_SOURCE_DIR) / "fuzz" / "seeds"), 10);
}
