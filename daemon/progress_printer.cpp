#include "daemon/progress_printer.hpp"

#include <fmt/format.h>
#include <unistd.h>

#include <cstdio>
#include <mutex>
#include <nlohmann/json.hpp>

#include "core/progress.hpp"

namespace carmd {
namespace {

std::string bar(const ProgressUpdate& u) {
  constexpr int kWidth = 30;
  const int filled = static_cast<int>(u.fraction * kWidth + 0.5);
  std::string eta = u.done ? fmt::format("{:.1f} s", u.elapsed_s)
                           : u.eta_s ? fmt::format("{:.0f} s left", *u.eta_s) : std::string("...");
  return fmt::format("\r{} [{}{}] {:3.0f} % {}{}{}\x1b[K", u.task, std::string(filled, '#'),
                     std::string(kWidth - filled, ' '), u.fraction * 100.0, eta, u.detail.empty() ? "" : "  ",
                     u.detail);
}

std::string jsonLine(const ProgressUpdate& u) {
  nlohmann::json j = {{"progress", u.task},
                      {"percent", std::round(u.fraction * 1000.0) / 10.0},
                      {"eta_s", u.eta_s ? nlohmann::json(std::round(*u.eta_s * 10.0) / 10.0) : nlohmann::json(nullptr)},
                      {"elapsed_s", std::round(u.elapsed_s * 10.0) / 10.0},
                      {"detail", u.detail},
                      {"done", u.done}};
  return j.dump() + "\n";
}

}  // namespace

void installProgressPrinter() {
  static std::once_flag once;
  std::call_once(once, [] {
    const bool terminal = ::isatty(STDERR_FILENO) == 1;
    addProgressSink([terminal](const ProgressUpdate& u) {
      const std::string text = terminal ? bar(u) + (u.done ? "\n" : "") : jsonLine(u);
      std::fputs(text.c_str(), stderr);
      std::fflush(stderr);
    });
  });
}

}  // namespace carmd
