#pragma once
// The two kinds of error carmd reports, and so its exit codes: every error class of
// the project derives from one of them (main.cpp catches these, not each class).
//   InputError      bad input or usage: a file, key, field or flag the user can fix (exit 2)
//   RuntimeFailure  the input was fine but something failed while running (exit 1)
// `domain()` is the word main.cpp prints before the message ("carmd: config: ...");
// empty for none.
#include <stdexcept>
#include <string>

namespace carmd {

class InputError : public std::runtime_error {
 public:
  explicit InputError(const std::string& what, const char* domain = "") : std::runtime_error(what), domain_(domain) {}
  const char* domain() const noexcept { return domain_; }

 private:
  const char* domain_;  // a string literal
};

class RuntimeFailure : public std::runtime_error {
 public:
  explicit RuntimeFailure(const std::string& what, const char* domain = "error")
      : std::runtime_error(what), domain_(domain) {}
  const char* domain() const noexcept { return domain_; }

 private:
  const char* domain_;  // a string literal
};

}  // namespace carmd
