#pragma once
// `carmd pacs ...`: DICOM networking with the PACS (docs/pacs.md), and the automatic
// send of a finished recording when [pacs] is enabled.
#include <atomic>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "daemon/pacs_options.hpp"

namespace CLI {
class App;
}

namespace carmd {

namespace drivers {
class PacsQueue;
class PacsQueueWorker;
}  // namespace drivers

// The flags of every `carmd pacs` subcommand, and which one was given.
struct PacsCli {
  std::optional<std::string> config_path;
  std::vector<std::string> sets;
  std::optional<std::string> pacs, calling_aet;
  std::string recording;
  bool raw = false, queue = false;
  std::vector<std::string> files;
  std::string study, patient, out;
  int port = 11112;
  std::string aet = "CARMD";
  std::vector<std::string> accept_aets;
  bool allow_remote = false;
  std::string tls_key, tls_cert, tls_ca;  // listen over TLS (all three, or none)
  bool flush = false;
  CLI::App *send = nullptr, *store = nullptr, *fetch = nullptr, *listen = nullptr, *queue_cmd = nullptr,
           *echo = nullptr;
  bool selected() const;
};

// Adds `carmd pacs` and its subcommands to the command line, bound to `cli`.
void addPacsCommands(CLI::App& app, PacsCli& cli);
// Runs the one given; `stop` (SIGINT/SIGTERM) ends listen and queue --flush.
int runPacsCommand(const PacsCli& cli, const std::atomic<bool>& stop);

// The queue directory [pacs] names, or its default under the state directory.
std::filesystem::path pacsQueueDir(const PacsOptions& options);

// With [pacs] enabled: works the send queue on a thread while a run lasts, and
// queues the run's recording when it is finished (one attempt right away; what
// fails is retried with backoff by the next run or `carmd pacs queue --flush`).
// Disabled: does nothing. Checks the settings when made (InputError).
class PacsAutoSend {
 public:
  explicit PacsAutoSend(const PacsOptions& options);
  ~PacsAutoSend();
  PacsAutoSend(const PacsAutoSend&) = delete;
  PacsAutoSend& operator=(const PacsAutoSend&) = delete;
  void recordingFinished(const std::filesystem::path& dir);

 private:
  PacsOptions options_;
  std::unique_ptr<drivers::PacsQueue> queue_;
  std::unique_ptr<drivers::PacsQueueWorker> worker_;
};

}  // namespace carmd
