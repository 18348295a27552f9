#pragma once
// The real carmd binary in the background, as a service runs: started with its
// log in a file, waited on by what it logs (never by time), stopped with SIGTERM
// and reaped for its exit code.
#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <optional>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

extern char** environ;

namespace carmd::test {

class DaemonProcess {
 public:
  // Runs `CARMD_BIN args...` with stdout and stderr into `log`.
  DaemonProcess(const std::vector<std::string>& args, std::filesystem::path log)
      : DaemonProcess(CARMD_BIN, args, std::move(log)) {}
  // Runs another program (a peer of carmd's: a client, a server) the same way.
  DaemonProcess(const std::string& program, const std::vector<std::string>& args, std::filesystem::path log)
      : log_(std::move(log)) {
    std::vector<std::string> argv_s{program};
    argv_s.insert(argv_s.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (std::string& a : argv_s) argv.push_back(a.data());
    argv.push_back(nullptr);
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 1, log_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_adddup2(&fa, 1, 2);
    if (posix_spawn(&pid_, program.c_str(), &fa, nullptr, argv.data(), environ) != 0) pid_ = -1;
    posix_spawn_file_actions_destroy(&fa);
  }
  ~DaemonProcess() {
    if (pid_ > 0 && !exit_code_) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
  }
  DaemonProcess(const DaemonProcess&) = delete;
  DaemonProcess& operator=(const DaemonProcess&) = delete;

  bool started() const { return pid_ > 0; }
  std::string log() const {
    std::ifstream in(log_);
    return std::string(std::istreambuf_iterator<char>(in), {});
  }
  // The first match of `pattern` in the log, once it is there; nullopt if the
  // process ends first (or after `limit`, a guard against a hung test only).
  std::optional<std::smatch> waitForLog(const std::string& pattern,
                                        std::chrono::seconds limit = std::chrono::seconds(300)) {
    const std::regex re(pattern);
    const auto until = std::chrono::steady_clock::now() + limit;
    while (std::chrono::steady_clock::now() < until) {
      text_ = log();
      std::smatch m;
      if (std::regex_search(text_, m, re)) return m;
      if (exited()) return std::nullopt;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return std::nullopt;
  }
  // Whether it has ended (reaps it).
  bool exited() {
    if (exit_code_) return true;
    int status = 0;
    if (::waitpid(pid_, &status, WNOHANG) == pid_) exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    return exit_code_.has_value();
  }
  // SIGTERM, then its exit code (-1: killed by a signal).
  int terminate() {
    if (!exit_code_) {
      ::kill(pid_, SIGTERM);
      int status = 0;
      ::waitpid(pid_, &status, 0);
      exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    }
    return *exit_code_;
  }
  // Waits for it to end by itself.
  int wait() {
    if (!exit_code_) {
      int status = 0;
      ::waitpid(pid_, &status, 0);
      exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    }
    return *exit_code_;
  }

 private:
  std::filesystem::path log_;
  pid_t pid_ = -1;
  std::optional<int> exit_code_;
  std::string text_;
};

}  // namespace carmd::test
