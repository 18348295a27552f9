#include "daemon/pacs_command.hpp"

#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdlib>
#include <iostream>
#include <nlohmann/json.hpp>
#include <thread>

#include "daemon/config.hpp"
#include "drivers/pacs_export.hpp"
#include "drivers/pacs_net.hpp"
#include "drivers/pacs_queue.hpp"

namespace carmd {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

Config pacsConfig(const PacsCli& cli) {
  std::vector<std::pair<std::string, std::string>> overrides;
  for (const std::string& s : cli.sets) {
    const auto eq = s.find('=');
    if (eq == std::string::npos) throw ConfigError("--set " + s + ": expected section.key=value");
    overrides.emplace_back(s.substr(0, eq), s.substr(eq + 1));
  }
  return loadConfig(cli.config_path, overrides);
}

drivers::PacsPeer peerOf(const PacsCli& cli, const PacsOptions& o) {
  if (cli.pacs) return drivers::parsePacsPeer(*cli.pacs, "--pacs");
  if (o.pacs.empty()) throw ConfigError("no PACS: give --pacs AET@HOST:PORT or set pacs.pacs");
  return drivers::parsePacsPeer(o.pacs, "pacs.pacs");
}

drivers::PacsSession sessionOf(const PacsCli& cli, const PacsOptions& o) {
  drivers::PacsSession s;
  s.calling_aet = cli.calling_aet.value_or(o.calling_aet);
  drivers::checkAeTitle(s.calling_aet, cli.calling_aet ? "--calling-aet" : "pacs.calling_aet");
  s.timeout_s = o.timeout_s;
  return s;
}

drivers::PacsQueue makeQueue(const PacsOptions& o) {
  return drivers::PacsQueue(pacsQueueDir(o), {o.retry_initial_s, o.retry_max_s}, o.timeout_s);
}

json jobJson(const drivers::PacsJob& j) {
  json files = json::array();
  for (const fs::path& f : j.files) files.push_back(f.string());
  return {{"id", j.id},           {"recording", j.recording.string()}, {"pacs", j.pacs},
          {"state", j.state},     {"attempts", j.attempts},            {"last_error", j.last_error},
          {"files", files},       {"sop_instance_uids", j.sop_instance_uids},
          {"next_attempt_ms", j.next_attempt_ms}};
}

int send(const PacsCli& cli) {
  const Config config = pacsConfig(cli);
  const drivers::PacsPeer peer = peerOf(cli, config.pacs);
  const drivers::PacsSession session = sessionOf(cli, config.pacs);
  const bool raw = cli.raw || config.pacs.send_raw;
  if (cli.queue) {
    drivers::PacsQueue queue = makeQueue(config.pacs);
    std::cout << jobJson(queue.enqueue(cli.recording, raw, peer, session.calling_aet)).dump(2) << "\n";
    return 0;
  }
  const drivers::RecordingExport e = drivers::exportRecording(cli.recording);
  std::vector<fs::path> files = e.overlay;
  if (raw) {
    if (e.raw.empty())
      throw InputError(cli.recording + ": --raw: the recording holds no raw run (only a replayed DICOM run has one)",
                       "pacs");
    files.insert(files.end(), e.raw.begin(), e.raw.end());
  }
  const std::vector<std::string> uids = drivers::pacsStore(peer, session, files);
  json names = json::array();
  for (const fs::path& f : files) names.push_back(f.string());
  spdlog::info("pacs: {} sent to {} ({} frames)", cli.recording, peer.str(), e.frames);
  std::cout << json{{"pacs", peer.str()}, {"frames", e.frames}, {"files", names}, {"sop_instance_uids", uids}}.dump(2)
            << "\n";
  return 0;
}

int store(const PacsCli& cli) {
  const Config config = pacsConfig(cli);
  std::vector<fs::path> files(cli.files.begin(), cli.files.end());
  const std::vector<std::string> uids = drivers::pacsStore(peerOf(cli, config.pacs), sessionOf(cli, config.pacs), files);
  std::cout << json{{"sop_instance_uids", uids}}.dump(2) << "\n";
  return 0;
}

int fetch(const PacsCli& cli) {
  const Config config = pacsConfig(cli);
  const drivers::FetchResult r =
      drivers::pacsFetch(peerOf(cli, config.pacs), sessionOf(cli, config.pacs), {cli.study, cli.patient}, cli.out);
  json files = json::array();
  for (const fs::path& f : r.files) files.push_back(f.string());
  std::cout << json{{"studies", r.studies}, {"files", files}}.dump(2) << "\n";
  return 0;
}

int listen(const PacsCli& cli, const std::atomic<bool>& stop) {
  const Config config = pacsConfig(cli);
  drivers::ListenerOptions o;
  o.port = cli.port;
  o.aet = cli.aet;
  o.out_dir = cli.out;
  o.accept_aets = cli.accept_aets;
  o.allow_remote = cli.allow_remote;
  if (!cli.tls_key.empty() || !cli.tls_cert.empty() || !cli.tls_ca.empty())
    o.tls = drivers::TlsFiles{cli.tls_key, cli.tls_cert, cli.tls_ca};
  o.timeout_s = config.pacs.timeout_s;
  const drivers::ListenerCounters c = drivers::pacsListen(o, stop);
  std::cout << json{{"stored", c.stored}, {"refused_objects", c.refused_objects},
                    {"refused_associations", c.refused_associations}}
                   .dump(2)
            << "\n";
  return 0;
}

int queue(const PacsCli& cli, const std::atomic<bool>& stop) {
  const Config config = pacsConfig(cli);
  drivers::PacsQueue q = makeQueue(config.pacs);
  if (cli.flush) {
    // Until every job is sent (or SIGINT/SIGTERM): each when due, with backoff.
    spdlog::info("pacs queue: flushing {} ({} pending)", q.dir().string(), q.pending());
    while (!stop && q.processDue() > 0) {
      const auto due = q.nextDue();
      while (!stop && due && std::chrono::system_clock::now() < *due)
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
  json jobs = json::array();
  std::size_t pending = 0;
  for (const drivers::PacsJob& j : q.jobs()) {
    jobs.push_back(jobJson(j));
    pending += j.state == "pending";
  }
  std::cout << json{{"queue", q.dir().string()}, {"pending", pending}, {"jobs", jobs}}.dump(2) << "\n";
  if (cli.flush && pending > 0) {
    spdlog::warn("pacs queue: stopped with {} job(s) pending", pending);
    return 1;
  }
  return 0;
}

int echo(const PacsCli& cli) {
  const Config config = pacsConfig(cli);
  const drivers::PacsPeer peer = peerOf(cli, config.pacs);
  drivers::pacsEcho(peer, sessionOf(cli, config.pacs));
  std::cout << peer.str() << ": C-ECHO ok\n";
  return 0;
}

}  // namespace

bool PacsCli::selected() const {
  for (const CLI::App* c : {send, store, fetch, listen, queue_cmd, echo})
    if (c && c->parsed()) return true;
  return false;
}

void addPacsCommands(CLI::App& app, PacsCli& cli) {
  CLI::App* group = app.add_subcommand("pacs", "DICOM networking with the PACS (DCMTK): send, fetch, listen");
  group->require_subcommand(1);
  const auto common = [&](CLI::App* c, bool peer) {
    c->add_option("--config", cli.config_path, "TOML file over the embedded default ([pacs])")->check(CLI::ExistingFile);
    c->add_option("--set", cli.sets, "Any config key: --set pacs.key=TOML-value (repeatable)");
    if (!peer) return;
    c->add_option("--pacs", cli.pacs, "The PACS: AET@HOST:PORT (default: pacs.pacs)");
    c->add_option("--calling-aet", cli.calling_aet, "carmd's AE title (default: pacs.calling_aet, CARMD)");
  };
  cli.send = group->add_subcommand("send", "Send a recording as a multi-frame DICOM Secondary Capture (C-STORE)");
  cli.send->add_option("recording", cli.recording, "Recording directory (carmd run/replay --record)")->required();
  cli.send->add_flag("--raw", cli.raw, "Also send the replayed DICOM run, as it is (pacs.send_raw)");
  cli.send->add_flag("--queue", cli.queue,
                     "Queue it (pacs.queue_dir) for the daemon or `carmd pacs queue --flush` instead of sending now");
  common(cli.send, true);

  cli.store = group->add_subcommand("store", "C-STORE DICOM files as they are");
  cli.store->add_option("files", cli.files, "DICOM files")->required()->check(CLI::ExistingFile);
  common(cli.store, true);

  cli.fetch = group->add_subcommand("fetch", "Retrieve a study (C-FIND, then C-GET) into a directory");
  auto* study = cli.fetch->add_option("--study", cli.study, "Study Instance UID");
  auto* patient = cli.fetch->add_option("--patient", cli.patient, "Patient ID: every study of the patient");
  study->excludes(patient);
  cli.fetch->add_option("--out", cli.out, "Directory: each object as <SOPInstanceUID>.dcm")->required();
  common(cli.fetch, true);

  cli.listen = group->add_subcommand("listen", "C-STORE SCP: store what a workstation pushes (until SIGINT/SIGTERM)");
  cli.listen->add_option("--port", cli.port, "TCP port")->check(CLI::Range(1, 65535));
  cli.listen->add_option("--out", cli.out, "Directory: each object as <SOPInstanceUID>.dcm")->required();
  cli.listen->add_option("--aet", cli.aet, "The listener's AE title");
  cli.listen->add_option("--accept-aet", cli.accept_aets, "Calling AE titles accepted (repeatable; default: any)");
  cli.listen->add_flag("--allow-remote", cli.allow_remote,
                       "Accept associations from non-loopback hosts (default: loopback only); needs TLS");
  cli.listen->add_option("--tls-key", cli.tls_key, "DICOM TLS: the listener's private key (PEM, mode 0600)");
  cli.listen->add_option("--tls-cert", cli.tls_cert, "DICOM TLS: the listener's certificate (PEM)");
  cli.listen->add_option("--tls-ca", cli.tls_ca,
                         "DICOM TLS: the CA certificate (PEM) a peer's certificate must be signed by");
  common(cli.listen, false);

  cli.queue_cmd = group->add_subcommand("queue", "Show the send queue (JSON), or send what is pending");
  cli.queue_cmd->add_flag("--flush", cli.flush,
                          "Send every pending job, retrying with backoff until all are sent (or SIGINT/SIGTERM)");
  common(cli.queue_cmd, false);

  cli.echo = group->add_subcommand("echo", "C-ECHO the PACS");
  common(cli.echo, true);
}

int runPacsCommand(const PacsCli& cli, const std::atomic<bool>& stop) {
  if (cli.send->parsed()) return send(cli);
  if (cli.store->parsed()) return store(cli);
  if (cli.fetch->parsed()) return fetch(cli);
  if (cli.listen->parsed()) return listen(cli, stop);
  if (cli.queue_cmd->parsed()) return queue(cli, stop);
  return echo(cli);
}

fs::path pacsQueueDir(const PacsOptions& o) {
  if (!o.queue_dir.empty()) return o.queue_dir;
  if (const char* state = std::getenv("STATE_DIRECTORY"); state && *state) {
    const std::string all(state);
    return fs::path(all.substr(0, all.find(':'))) / "pacs-queue";  // the first of StateDirectory='s
  }
  if (const char* xdg = std::getenv("XDG_STATE_HOME"); xdg && *xdg) return fs::path(xdg) / "carmd" / "pacs-queue";
  const char* home = std::getenv("HOME");
  if (!home || !*home) throw ConfigError("pacs.queue_dir: not set, and no HOME (or STATE_DIRECTORY) to keep it under");
  return fs::path(home) / ".local/state/carmd/pacs-queue";
}

PacsAutoSend::PacsAutoSend(const PacsOptions& options) : options_(options) {
  if (!options_.enabled) return;
  drivers::parsePacsPeer(options_.pacs, "pacs.pacs");
  drivers::checkAeTitle(options_.calling_aet, "pacs.calling_aet");
  queue_ = std::make_unique<drivers::PacsQueue>(makeQueue(options_));
  worker_ = std::make_unique<drivers::PacsQueueWorker>(*queue_);
}

PacsAutoSend::~PacsAutoSend() = default;

void PacsAutoSend::recordingFinished(const fs::path& dir) {
  if (!queue_) return;
  // The run succeeded and its recording is on disk whatever happens here: a
  // recording that cannot be queued is said so, never turned into a failed run.
  try {
    const drivers::PacsPeer peer = drivers::parsePacsPeer(options_.pacs, "pacs.pacs");
    queue_->enqueue(dir, options_.send_raw, peer, options_.calling_aet);
  } catch (const std::exception& e) {
    spdlog::error("pacs: {} could not be queued for {}: {} (send it with `carmd pacs send`)", dir.string(),
                  options_.pacs, e.what());
    return;
  }
  worker_.reset();  // one attempt here, now, rather than on the worker
  std::size_t left = 0;
  try {
    left = queue_->processDue();
  } catch (const std::exception& e) {
    spdlog::error("pacs: the send queue {}: {}", queue_->dir().string(), e.what());
    return;
  }
  if (left > 0)
    spdlog::warn("pacs: {} job(s) still pending in {}: sent by the next run or `carmd pacs queue --flush`", left,
                 queue_->dir().string());
}

}  // namespace carmd
