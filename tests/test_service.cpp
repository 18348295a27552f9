// The systemd notify protocol as the daemon speaks it, against a real AF_UNIX
// datagram socket standing in for the service manager (NOTIFY_SOCKET and
// WATCHDOG_USEC as systemd sets them for a Type=notify unit with WatchdogSec=).
#include <gtest/gtest.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <thread>
#include <vector>

#include "cli_support.hpp"

namespace carmd::test {
namespace {

namespace fs = std::filesystem;

class NotifySocket {
 public:
  explicit NotifySocket(const fs::path& path) : path_(path) {
    fd_ = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    path.string().copy(addr.sun_path, sizeof addr.sun_path - 1);
    bound_ = fd_ >= 0 && bind(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0;
    timeval tv{0, 200000};  // receive() returns now and then to look at `done`
    setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  }
  ~NotifySocket() {
    if (fd_ >= 0) close(fd_);
    fs::remove(path_);
  }
  bool bound() const { return bound_; }
  // Every datagram until `done` is set and the socket has been quiet once.
  std::vector<std::string> receiveUntil(const std::atomic<bool>& done) {
    std::vector<std::string> out;
    char buf[4096];
    for (;;) {
      const ssize_t n = recv(fd_, buf, sizeof buf, 0);
      if (n > 0) {
        out.emplace_back(buf, static_cast<size_t>(n));
      } else if (done) {
        return out;
      }
    }
  }

 private:
  fs::path path_;
  int fd_ = -1;
  bool bound_ = false;
};

// A simulated run as systemd would start it: READY=1 only once a frame is out,
// watchdog pings from the frame loop, STOPPING=1 last; the pings and the
// READY come before the stop whatever the machine's speed.
TEST(Service, NotifiesReadyWatchdogAndStoppingInOrder) {
  const fs::path dir = freshDir("service-notify");
  fs::create_directories(dir);
  NotifySocket manager(dir / "notify.sock");
  ASSERT_TRUE(manager.bound()) << "cannot bind " << (dir / "notify.sock");
  setenv("NOTIFY_SOCKET", (dir / "notify.sock").c_str(), 1);
  setenv("WATCHDOG_USEC", "200000", 1);
  unsetenv("WATCHDOG_PID");

  std::atomic<bool> done{false};
  std::vector<std::string> messages;
  std::thread listener([&] { messages = manager.receiveUntil(done); });
  const CommandResult r = runCarmd("run --sim --set run.frames=20 --set 'run.pacing=\"realtime\"' --record " +
                                   (dir / "rec").string());
  done = true;
  listener.join();
  unsetenv("NOTIFY_SOCKET");
  unsetenv("WATCHDOG_USEC");
  ASSERT_EQ(r.exit_code, 0) << r.output;

  ASSERT_FALSE(messages.empty()) << "no notification reached the socket";
  int ready = 0, pings = 0, stopping = 0;
  size_t ready_at = 0, stopping_at = 0;
  for (size_t i = 0; i < messages.size(); ++i) {
    const std::string& m = messages[i];
    if (m.find("READY=1") != std::string::npos) {
      ++ready;
      ready_at = i;
      // Sent with the first frame out, and says so.
      EXPECT_NE(m.find("STATUS=1 frames out; overlay "), std::string::npos) << m;
    }
    pings += m == "WATCHDOG=1";
    if (m.find("STOPPING=1") != std::string::npos) {
      ++stopping;
      stopping_at = i;
      EXPECT_NE(m.find("STATUS=stopping after 20 frames"), std::string::npos) << m;
    }
  }
  EXPECT_EQ(ready, 1);
  EXPECT_EQ(stopping, 1);
  EXPECT_GE(pings, 1);
  EXPECT_LT(ready_at, stopping_at);
  EXPECT_EQ(stopping_at, messages.size() - 1) << "a notification after STOPPING=1";
  // The recording the frames went to is complete (SIGTERM would end the same way).
  EXPECT_EQ(readJsonl(dir / "rec" / "frames.jsonl").size(), 20u);
  fs::remove_all(dir);
}

// With stderr on the journal (JOURNAL_STREAM naming stderr's device and inode, as
// systemd sets it) the log goes to journald instead; with a JOURNAL_STREAM that is
// not stderr it stays there.
TEST(Service, LogsToTheJournalOnlyWhenStderrIsTheJournalStream) {
  const fs::path dir = freshDir("service-journal");
  fs::create_directories(dir);
  const fs::path err = dir / "stderr.txt";
  const std::string run = std::string(CARMD_BIN) + " run --sim --set run.frames=3 --set 'run.pacing=\"step\"'";
  const auto logged = [&](const std::string& stream) {
    writeFile(err, "");
    const std::string cmd = "JOURNAL_STREAM=" + stream + " " + run + " >/dev/null 2>" + err.string();
    EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
    std::ifstream in(err);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  const std::string journal = logged("$(stat -L -c %d:%i " + err.string() + ")");
  EXPECT_EQ(journal.find("frames in 3, out 3"), std::string::npos) << journal;
  const std::string other = logged("1:2");
  EXPECT_NE(other.find("frames in 3, out 3"), std::string::npos) << other;
  fs::remove_all(dir);
}

// Outside systemd nothing is sent and nothing changes.
TEST(Service, RunsWithoutANotifySocket) {
  unsetenv("NOTIFY_SOCKET");
  const CommandResult r = runCarmd("run --sim --set run.frames=3 --set 'run.pacing=\"step\"'");
  EXPECT_EQ(r.exit_code, 0) << r.output;
}

}  // namespace
}  // namespace carmd::test
