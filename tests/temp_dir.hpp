#pragma once
// A scratch folder for one test, removed at its end: <tmp>/<prefix><pid>_<n>.
#include <unistd.h>

#include <filesystem>
#include <string>
#include <system_error>

namespace carmd::test {

class TempDir {
 public:
  explicit TempDir(const std::string& prefix)
      : dir_(std::filesystem::temp_directory_path() /
             (prefix + std::to_string(::getpid()) + "_" + std::to_string(next_++))) {
    std::filesystem::create_directories(dir_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(dir_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  std::string path(const std::string& name) const { return (dir_ / name).string(); }

 private:
  static inline int next_ = 0;
  std::filesystem::path dir_;
};

}  // namespace carmd::test
