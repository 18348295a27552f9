#include "fuzz/fuzz_support.hpp"

#include <dcmtk/config/osconfig.h>  // must come before every other DCMTK header
#include <dcmtk/oflog/oflog.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <stdexcept>

namespace carmd::fuzz {

void quiet() {
  static const bool done = [] {
    spdlog::set_level(spdlog::level::off);
    // DCMTK's own warnings on every malformed element ("Dataset not in ascending tag
    // order"): millions of lines to stderr, half an execution's time on the DICOM targets.
    // dcmimgle's level is set by drivers::registerDicomDecoders (its warnings shown in
    // the product), so the DICOM targets register the decoders before calling this.
    OFLog::configure(OFLogger::FATAL_LOG_LEVEL);
    OFLog::getLogger("dcmtk.dcmimgle").setLogLevel(OFLogger::FATAL_LOG_LEVEL);
    return true;
  }();
  (void)done;
}

const std::string& scratchDir() {
  // Never destroyed: the atexit handler below runs after static destructors would.
  static const std::string* dir = [] {
    const char* base = std::getenv("CARMD_FUZZ_SCRATCH");
    auto* d = new std::string(std::string(base && *base ? base : "/dev/shm") + "/carmd-fuzz-" +
                              std::to_string(::getpid()));
    std::filesystem::create_directories(*d);
    // Removed at exit (a crash leaves it: it names the pid).
    std::atexit([] {
      std::error_code ec;
      std::filesystem::remove_all(*dir, ec);
    });
    return d;
  }();
  return *dir;
}

std::string writeScratch(const std::string& name, const std::uint8_t* data, std::size_t size) {
  const std::string path = scratchDir() + "/" + name;
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) throw std::runtime_error("fuzz: cannot write " + path);
  if (size != 0 && std::fwrite(data, 1, size, f) != size) {
    std::fclose(f);
    throw std::runtime_error("fuzz: short write to " + path);
  }
  std::fclose(f);
  return path;
}

std::string writeScratch(const std::string& name, std::string_view bytes) {
  return writeScratch(name, reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size());
}

std::vector<std::string_view> splitInput(std::string_view input, std::string_view sep, std::size_t max_parts) {
  std::vector<std::string_view> parts;
  while (parts.size() + 1 < max_parts) {
    const std::size_t at = input.find(sep);
    if (at == std::string_view::npos) break;
    parts.push_back(input.substr(0, at));
    input.remove_prefix(at + sep.size());
  }
  parts.push_back(input);
  return parts;
}

}  // namespace carmd::fuzz
