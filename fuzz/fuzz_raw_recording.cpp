// A black-box recording read back (daemon/raw_format.hpp, readRawRecording): the input
// is, by its first byte, either the manifest (with well-formed line files beside it) or
// the text of every line file (frame index, angulation, mirror input, control) under a
// well-formed manifest.
#include <filesystem>
#include <fstream>

#include "core/error.hpp"
#include "daemon/raw_format.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

namespace {
constexpr const char* kManifest = R"({"format": "carmd-raw-recording", "version": 1, "config": "config.toml",
  "planes": [{"name": "A", "detector": {"width": 64, "height": 64, "spacing_col_mm": 0.3, "spacing_row_mm": 0.3,
              "cx": 31.5, "cy": 31.5}, "video": "plane-A.mkv", "index": "plane-A.jsonl",
              "angulation": "angulation-A.jsonl"}],
  "inputs": "inputs.jsonl", "control": "control.jsonl", "origin_ns": 1000, "pacing": "step",
  "source": {"source": "simulator"}, "model": {"source": "simulator"}, "volume": {"source": "simulator"},
  "machine_pose": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], "bits": 12})";
constexpr const char* kLine = R"({"seq":0,"t_ns":1000,"corrupt":false}
)";
}  // namespace

CARMD_FUZZ_TARGET(raw_recording) {
  fuzz::quiet();
  if (size < 1) return 0;
  static const std::filesystem::path dir = [] {
    const std::filesystem::path d = fuzz::scratchDir() + "/raw";
    std::filesystem::create_directories(d);
    return d;
  }();
  const std::string body(reinterpret_cast<const char*>(data) + 1, size - 1);
  const bool manifest = data[0] & 1;
  auto put = [](const std::filesystem::path& p, const std::string& text) {
    std::ofstream(p, std::ios::binary | std::ios::trunc) << text;
  };
  put(dir / "manifest.json", manifest ? body : std::string(kManifest));
  for (const char* f : {"plane-A.jsonl", "angulation-A.jsonl", "inputs.jsonl", "control.jsonl"})
    put(dir / f, manifest ? std::string(kLine) : body);
  try {
    (void)readRawRecording(dir.string());
  } catch (const InputError&) {
  }
  return 0;
}
