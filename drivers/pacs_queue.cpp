#include "drivers/pacs_queue.hpp"

#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>

#include "drivers/pacs_export.hpp"

namespace carmd::drivers {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::int64_t nowMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

json toJson(const PacsJob& j) {
  json files = json::array();
  for (const fs::path& f : j.files) files.push_back(f.string());
  return {{"id", j.id},
          {"recording", j.recording.string()},
          {"files", files},
          {"pacs", j.pacs},
          {"calling_aet", j.calling_aet},
          {"state", j.state},
          {"attempts", j.attempts},
          {"created_ms", j.created_ms},
          {"next_attempt_ms", j.next_attempt_ms},
          {"sent_ms", j.sent_ms},
          {"last_error", j.last_error},
          {"sop_instance_uids", j.sop_instance_uids}};
}

PacsJob fromJson(const json& j) {
  PacsJob job;
  job.id = j.at("id").get<std::string>();
  job.recording = j.at("recording").get<std::string>();
  for (const json& f : j.at("files")) job.files.emplace_back(f.get<std::string>());
  job.pacs = j.at("pacs").get<std::string>();
  job.calling_aet = j.at("calling_aet").get<std::string>();
  job.state = j.at("state").get<std::string>();
  job.attempts = j.at("attempts").get<int>();
  job.created_ms = j.at("created_ms").get<std::int64_t>();
  job.next_attempt_ms = j.at("next_attempt_ms").get<std::int64_t>();
  job.sent_ms = j.value("sent_ms", std::int64_t{0});
  job.last_error = j.value("last_error", "");
  job.sop_instance_uids = j.value("sop_instance_uids", std::vector<std::string>{});
  return job;
}

std::optional<PacsJob> readJob(const fs::path& path) {
  try {
    std::ifstream in(path);
    if (!in) return std::nullopt;
    return fromJson(json::parse(in));
  } catch (const json::exception& e) {
    spdlog::error("pacs queue: {}: unreadable job, left as it is: {}", path.string(), e.what());
    return std::nullopt;
  }
}

// An exclusive lock on the job's lock file, or none when another process holds it.
class JobLock {
 public:
  explicit JobLock(const fs::path& path) : fd_(::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644)) {
    if (fd_ >= 0 && ::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
      ::close(fd_);
      fd_ = -1;
    }
  }
  ~JobLock() {
    if (fd_ >= 0) ::close(fd_);
  }
  JobLock(const JobLock&) = delete;
  JobLock& operator=(const JobLock&) = delete;
  bool held() const { return fd_ >= 0; }

 private:
  int fd_;
};

}  // namespace

PacsQueue::PacsQueue(fs::path dir, PacsRetry retry, int timeout_s)
    : dir_(std::move(dir)), retry_(retry), timeout_s_(timeout_s) {
  std::error_code ec;
  fs::create_directories(dir_, ec);
  if (ec) throw InputError(dir_.string() + ": cannot create the PACS queue directory: " + ec.message(), "pacs");
}

// Durable: the job's bytes reach the disk before the rename, and the rename
// before save returns (a power cut leaves the old job or the new, never an empty one).
void PacsQueue::save(const PacsJob& job) const {
  const fs::path path = dir_ / (job.id + ".json"), tmp = dir_ / ("." + job.id + ".json.part");
  const std::string text = toJson(job).dump(2) + "\n";
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  const bool written = fd >= 0 && ::write(fd, text.data(), text.size()) == static_cast<ssize_t>(text.size()) &&
                       ::fsync(fd) == 0;
  if (fd >= 0) ::close(fd);
  if (!written) throw RuntimeFailure(tmp.string() + ": cannot write the PACS job", "pacs");
  fs::rename(tmp, path);
  const int dfd = ::open(dir_.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
}

std::vector<PacsJob> PacsQueue::jobs() const {
  std::vector<PacsJob> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir_, ec)) {
    const fs::path& p = e.path();
    if (p.extension() != ".json" || p.filename().string().front() == '.') continue;
    if (auto job = readJob(p)) out.push_back(std::move(*job));
  }
  std::sort(out.begin(), out.end(), [](const PacsJob& a, const PacsJob& b) {
    return a.created_ms != b.created_ms ? a.created_ms < b.created_ms : a.id < b.id;
  });
  return out;
}

std::size_t PacsQueue::pending() const {
  const auto all = jobs();
  return static_cast<std::size_t>(std::count_if(all.begin(), all.end(), [](const PacsJob& j) { return j.state == "pending"; }));
}

PacsJob PacsQueue::enqueue(const fs::path& recording, bool raw, const PacsPeer& peer, const std::string& calling_aet) {
  checkAeTitle(calling_aet, "calling AE title");
  const fs::path dir = fs::absolute(recording).lexically_normal();
  for (const PacsJob& j : jobs())
    if (j.state == "pending" && j.recording == dir && j.pacs == peer.str()) return j;
  const RecordingExport e = exportRecording(dir);
  PacsJob job;
  job.created_ms = nowMs();
  std::random_device rd;
  char suffix[9];
  std::snprintf(suffix, sizeof suffix, "%08x", rd());
  job.id = std::to_string(job.created_ms) + "-" + suffix;
  job.recording = dir;
  job.files = e.overlay;
  if (raw) {
    if (e.raw.empty())
      throw InputError(dir.string() + ": --raw: the recording holds no raw run (only a replayed DICOM run has one)",
                       "pacs");
    job.files.insert(job.files.end(), e.raw.begin(), e.raw.end());
  }
  job.pacs = peer.str();
  job.calling_aet = calling_aet;
  job.next_attempt_ms = job.created_ms;
  save(job);
  spdlog::info("pacs queue: {} queued for {} as job {} ({} files)", dir.string(), job.pacs, job.id, job.files.size());
  return job;
}

bool PacsQueue::attempt(PacsJob& job) {
  ++job.attempts;
  for (const fs::path& f : job.files)
    if (!fs::exists(f)) {
      job.state = "failed";
      job.last_error = f.string() + ": gone (the recording was replaced or removed); not retried";
      save(job);
      spdlog::error("pacs queue: job {}: {}", job.id, job.last_error);
      return true;  // no longer pending
    }
  try {
    const PacsPeer peer = parsePacsPeer(job.pacs, "job " + job.id);
    PacsSession session;
    session.calling_aet = job.calling_aet;
    session.timeout_s = timeout_s_;
    job.sop_instance_uids = pacsStore(peer, session, job.files);
    job.state = "sent";
    job.sent_ms = nowMs();
    job.last_error.clear();
    save(job);
    spdlog::info("pacs queue: job {} sent to {} on attempt {} ({})", job.id, job.pacs, job.attempts,
                 job.recording.string());
    return true;
  } catch (const std::exception& e) {
    const double delay_s = std::min(retry_.max_s, retry_.initial_s * std::pow(2.0, std::min(job.attempts - 1, 30)));
    job.last_error = e.what();
    job.next_attempt_ms = nowMs() + static_cast<std::int64_t>(delay_s * 1000.0);
    save(job);
    spdlog::warn("pacs queue: job {} attempt {} failed: {}; retry in {:.1f} s", job.id, job.attempts, e.what(),
                 delay_s);
    return false;
  }
}

std::size_t PacsQueue::processDue(bool ignore_backoff) {
  std::size_t left = 0;
  for (PacsJob listed : jobs()) {
    if (listed.state != "pending") continue;
    ++left;
    if (!ignore_backoff && listed.next_attempt_ms > nowMs()) continue;
    JobLock lock(dir_ / ("." + listed.id + ".lock"));
    if (!lock.held()) continue;  // another process is sending it
    auto job = readJob(dir_ / (listed.id + ".json"));  // as that process may have left it
    if (!job || job->state != "pending") {
      --left;
      continue;
    }
    if (attempt(*job)) --left;
  }
  return left;
}

std::optional<std::chrono::system_clock::time_point> PacsQueue::nextDue() const {
  std::optional<std::int64_t> next;
  for (const PacsJob& j : jobs())
    if (j.state == "pending") next = std::min(next.value_or(j.next_attempt_ms), j.next_attempt_ms);
  if (!next) return std::nullopt;
  return std::chrono::system_clock::time_point(std::chrono::milliseconds(*next));
}

PacsQueueWorker::PacsQueueWorker(PacsQueue& queue) : queue_(queue), thread_([this] { run(); }) {}

PacsQueueWorker::~PacsQueueWorker() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  cv_.notify_all();
  thread_.join();
}

void PacsQueueWorker::wake() {
  {
    std::lock_guard lock(mutex_);
    woken_ = true;
  }
  cv_.notify_all();
}

void PacsQueueWorker::run() {
  std::unique_lock lock(mutex_);
  while (!stop_) {
    woken_ = false;
    lock.unlock();
    std::optional<std::chrono::system_clock::time_point> due;
    try {
      queue_.processDue();
      due = queue_.nextDue();
    } catch (const std::exception& e) {  // the queue's disk: said, and tried again later
      spdlog::error("pacs queue {}: {}", queue_.dir().string(), e.what());
    }
    lock.lock();
    // Sleep until the next job is due (another process may queue one: look every
    // minute), at least a second (a job locked by another process is due at once).
    const auto now = std::chrono::system_clock::now();
    const auto until = std::max(std::min(due.value_or(now + std::chrono::minutes(1)), now + std::chrono::minutes(1)),
                                now + std::chrono::seconds(1));
    cv_.wait_until(lock, until, [this] { return stop_ || woken_; });
  }
}

}  // namespace carmd::drivers
