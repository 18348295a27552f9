#pragma once
// A JSON-lines file that only ever holds whole lines, for the recorders: opened for
// appending (O_APPEND), each line written whole or not at all (a write the disk cuts
// short is truncated back), so that after a crash or SIGKILL every line in it is whole.
// One writer thread at a time.
#include <cstdint>
#include <filesystem>
#include <string>

namespace carmd {

class LineFile {
 public:
  LineFile() = default;
  // Creates (or empties) the file; throws std::runtime_error naming it and the reason.
  explicit LineFile(const std::filesystem::path& path);
  ~LineFile();
  LineFile(LineFile&& other) noexcept;
  LineFile& operator=(LineFile&& other) noexcept;
  LineFile(const LineFile&) = delete;
  LineFile& operator=(const LineFile&) = delete;

  // `line` with its newline, whole; false (errno set, the file as before) if it could not be.
  bool append(const std::string& line);
  // fsync, then close; appending after it fails.
  void close();
  std::uint64_t bytes() const { return bytes_; }  // the length after the last whole line

 private:
  int fd_ = -1;
  std::uint64_t bytes_ = 0;
};

}  // namespace carmd
