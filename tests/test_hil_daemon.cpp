// The daemon on real kernel devices, inside the HIL VM (tests/vm): `carmd run`
// capturing from vivid with the C-arm angulation over UDP from `carmd sim
// angulation`, and the bench path end to end: `carmd replay` of a real GE run
// writing its composited frames into v4l2loopback while `carmd run` captures them.
// Outside the guest every test skips saying why.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <linux/videodev2.h>
#include <net/if.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "cli_support.hpp"

namespace fs = std::filesystem;
using carmd::test::freshDir;
using carmd::test::readJson;
using carmd::test::readJsonl;
using carmd::test::runCarmd;

namespace {

// GTEST_SKIP only returns from the function it is in: a macro, used in each test.
#define CARMD_REQUIRE_GUEST()                                                                   \
  do {                                                                                          \
    if (!std::getenv("CARMD_HIL_GUEST"))                                                        \
      GTEST_SKIP() << "not in the HIL VM (CARMD_HIL_GUEST unset): run ctest -L '^hil$'";        \
  } while (false)

// The guest boots with no network configured: UDP on 127.0.0.1 needs lo up.
void bringLoopbackUp() {
  const int fd = socket(AF_INET, SOCK_DGRAM, 0);
  ASSERT_GE(fd, 0);
  ifreq ifr{};
  std::strncpy(ifr.ifr_name, "lo", IFNAMSIZ - 1);
  ASSERT_EQ(ioctl(fd, SIOCGIFFLAGS, &ifr), 0) << std::strerror(errno);
  ifr.ifr_flags = static_cast<short>(ifr.ifr_flags | IFF_UP);
  ASSERT_EQ(ioctl(fd, SIOCSIFFLAGS, &ifr), 0) << std::strerror(errno);
  close(fd);
}

// Whether datagrams from `senders` different senders (source ports) arrive on
// 127.0.0.1:`port` within `limit`: every sender of a test is up before the daemon binds.
// The socket is closed again before the daemon binds the port.
bool datagramsFromSendersArrive(std::uint16_t port, std::size_t senders, std::chrono::seconds limit) {
  const int fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return false;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(port);
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  std::vector<std::uint16_t> seen;
  if (bind(fd, reinterpret_cast<const sockaddr*>(&a), sizeof a) == 0) {
    const auto end = std::chrono::steady_clock::now() + limit;
    while (seen.size() < senders) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(end - std::chrono::steady_clock::now());
      if (left.count() <= 0) break;
      pollfd p{fd, POLLIN, 0};
      if (poll(&p, 1, static_cast<int>(left.count())) != 1) break;
      char buf[2048];
      sockaddr_in from{};
      socklen_t from_len = sizeof from;
      if (recvfrom(fd, buf, sizeof buf, 0, reinterpret_cast<sockaddr*>(&from), &from_len) < 0) continue;
      if (std::find(seen.begin(), seen.end(), from.sin_port) == seen.end()) seen.push_back(from.sin_port);
    }
  }
  close(fd);
  return seen.size() >= senders;
}

// Whether a datagram arrives on 127.0.0.1:`port` within `limit` (a sender is up).
// The socket is closed again before the daemon binds the port.
bool datagramArrives(std::uint16_t port, std::chrono::seconds limit) {
  return datagramsFromSendersArrive(port, 1, limit);
}

// Whether a V4L2 node whose card is `card` offers a capture format within `limit`
// (v4l2loopback offers one once its writer has set its format).
bool captureFormatOffered(const std::string& card, std::chrono::seconds limit) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < end) {
    for (const auto& entry : fs::directory_iterator("/dev")) {
      if (entry.path().filename().string().rfind("video", 0) != 0) continue;
      const int fd = open(entry.path().c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
      if (fd < 0) continue;
      v4l2_capability cap{};
      v4l2_fmtdesc desc{};
      desc.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      const bool offered = ioctl(fd, VIDIOC_QUERYCAP, &cap) == 0 && reinterpret_cast<const char*>(cap.card) == card &&
                           ioctl(fd, VIDIOC_ENUM_FMT, &desc) == 0;
      close(fd);
      if (offered) return true;
    }
    usleep(100'000);
  }
  return false;
}

// A carmd process in the background, stopped (SIGTERM) and reaped on scope exit.
// Its output goes to its own log, for failure messages.
class Background {
 public:
  explicit Background(const std::string& args, const std::string& name)
      : log_path_("/tmp/carmd-bg-" + name + ".log") {
    pid_ = fork();
    if (pid_ == 0) {
      const std::string cmd = std::string(CARMD_BIN) + " " + args + " >" + log_path_ + " 2>&1";
      execl("/bin/sh", "sh", "-c", ("exec " + cmd).c_str(), static_cast<char*>(nullptr));
      _exit(127);
    }
  }
  ~Background() {
    if (pid_ > 0) {
      kill(pid_, SIGTERM);
      int status = 0;
      waitpid(pid_, &status, 0);
    }
  }
  Background(const Background&) = delete;
  Background& operator=(const Background&) = delete;

  std::string log() const {
    std::ostringstream text;
    text << std::ifstream(log_path_).rdbuf();
    return log_path_ + ": " + text.str();
  }

 private:
  std::string log_path_;
  pid_t pid_ = -1;
};

const std::string kData = CARMD_SHARED_DATA;

}  // namespace

TEST(HilDaemon, RunCapturesVividWithAngulationOverUdp) {
  CARMD_REQUIRE_GUEST();
  bringLoopbackUp();
  const fs::path dir = freshDir("hil-run");
  Background carm("sim angulation --udp 127.0.0.1:5011 --rate 50 --seconds 900", "angulation");
  ASSERT_TRUE(datagramArrives(5011, std::chrono::seconds(60))) << "the sender is not sending: " << carm.log();
  const auto r = runCarmd("run --model " + kData + "/xa-phantom/centerlines.vtk --frames 15 --record " + dir.string() +
                          " --set 'input.v4l2.device=\"vivid\"' --set 'input.v4l2.formats=[\"GREY\",\"YUYV\"]'"
                          " --set input.v4l2.fps=30.0 --set detector.width=640 --set detector.height=360"
                          " --set 'input.angulation=\"udp\"' --set 'input.udp.bind=\"127.0.0.1\"'"
                          " --set input.udp.port=5011 --set 'input.mirror=\"script\"' --set 'overlay.renderer=\"cpu\"'");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto recs = readJsonl(dir / "frames.jsonl");
  ASSERT_EQ(recs.size(), 15u);
  const auto s = readJson(dir / "summary.json");
  EXPECT_EQ(s["source"], "devices");
  EXPECT_GE(s["devices"]["capture"]["frames"].get<int>(), 15) << s["devices"];
  EXPECT_EQ(s["devices"]["angulation"]["health"], "receiving") << s["devices"] << "\n" << carm.log();
  // The angulation arrives: frames after the first few are live (fresh geometry).
  EXPECT_GT(s["overlay_states"]["live"].get<int>(), 5) << s["overlay_states"];
  for (size_t i = 1; i < recs.size(); ++i)
    EXPECT_GT(recs[i]["t_capture_ns"].get<std::int64_t>(), recs[i - 1]["t_capture_ns"].get<std::int64_t>());
  fs::remove_all(dir);
}

// Beyond loopback the angulation needs an allow list and a key: refused without,
// and with them only the authenticated C-arm steers while a plain sender on the
// same port is dropped and counted.
TEST(HilDaemon, AngulationBeyondLoopbackTakesOnlyAuthenticatedFrames) {
  CARMD_REQUIRE_GUEST();
  bringLoopbackUp();
  const fs::path dir = freshDir("hil-auth");
  fs::create_directories(dir);
  const std::string key = (dir / "carm.key").string();
  {
    const int fd = ::open(key.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
    ASSERT_GE(fd, 0);
    const std::string hex = "5e1f0c2b9a8d7e6f5a4b3c2d1e0f00112233445566778899aabbccddeeff0011\n";
    ASSERT_EQ(::write(fd, hex.data(), hex.size()), static_cast<ssize_t>(hex.size()));
    ::close(fd);
  }
  const std::string capture = "run --model " + kData + "/xa-phantom/centerlines.vtk --frames 15 --record " +
                              (dir / "rec").string() +
                              " --set 'input.v4l2.device=\"vivid\"' --set 'input.v4l2.formats=[\"GREY\",\"YUYV\"]'"
                              " --set input.v4l2.fps=30.0 --set detector.width=640 --set detector.height=360"
                              " --set 'input.angulation=\"udp\"' --set 'input.udp.bind=\"0.0.0.0\"'"
                              " --set input.udp.port=5013 --set 'input.mirror=\"none\"' --set 'overlay.renderer=\"cpu\"'";
  const auto refused = runCarmd(capture);
  EXPECT_EQ(refused.exit_code, 2) << refused.output;
  EXPECT_NE(refused.output.find("input.udp"), std::string::npos) << refused.output;
  EXPECT_NE(refused.output.find("key_file"), std::string::npos) << refused.output;

  Background carm("sim angulation --udp 127.0.0.1:5013 --rate 50 --seconds 900 --key-file " + key, "angulation-auth");
  Background intruder("sim angulation --udp 127.0.0.1:5013 --rate 20 --seconds 900", "angulation-plain");
  // Both senders are up (the plain one too: else "unauthenticated" depends on which
  // of the two processes happened to start first under emulation).
  ASSERT_TRUE(datagramsFromSendersArrive(5013, 2, std::chrono::seconds(120)))
      << "the senders are not both sending: " << carm.log() << "\n" << intruder.log();
  const auto r = runCarmd(capture + " --set 'input.udp.allow=\"127.0.0.1\"' --set 'input.udp.key_file=\"" + key + "\"'");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto s = readJson(dir / "rec" / "summary.json");
  const auto& link = s["devices"]["angulation"];
  EXPECT_EQ(link["health"], "receiving") << s["devices"] << "\n" << carm.log();
  EXPECT_GT(link["samples"].get<int>(), 0) << link;
  EXPECT_GT(link["unauthenticated"].get<int>(), 0) << link << "\n" << intruder.log();
  EXPECT_EQ(link["auth_failures"].get<int>(), 0) << link;
  EXPECT_GT(s["overlay_states"]["live"].get<int>(), 5) << s["overlay_states"];
  fs::remove_all(dir);
}

TEST(HilDaemon, ReplayIntoV4l2LoopbackIsCapturedByRun) {
  CARMD_REQUIRE_GUEST();
  bringLoopbackUp();
  const fs::path dir = freshDir("hil-bench");
  fs::create_directories(dir);
  const std::string d = kData + "/xa-phantom/";
  // The start pose of the replay: what `carmd --log-level warn register --json --model
  // centerlines.vtk --dicom IM2.dcm IM8.dcm` gives (global search, status ok, 0.83 px),
  // computed once natively. Registering here instead cost ~2 of this test's ~3 minutes
  // under TCG (a CPU-bound search, no device in it), which a loaded host pushed past the
  // test's 300 s limit; the registration has its own tests (label unit).
  std::ofstream(dir / "pose.json")
      << R"({"pose": [[-0.0026898723822392813, 0.041572367115560414, -0.999131874618649, -551.5847315526678],
                      [0.0633254542246844, 0.9971372204514547, 0.04131888717747362, -87.24764935856453],
                      [0.9979893042682394, -0.06315933725710295, -0.0053147609013834895, -92.6483172294422],
                      [0.0, 0.0, 0.0, 1.0]],
           "table_reference": {"lateral_mm": 9.2, "longitudinal_mm": 503.9, "vertical_mm": 84.0}})";

  // The replay loops the 14-frame run at its recorded 15 fps into the loopback until this
  // test stops it (--frames: only a safety limit, 15 min): it must outlast however long
  // `carmd run` takes to start under emulation on a loaded host.
  Background replay("replay " + d + "IM1.dcm --model " + d + "centerlines.vtk --pose " + (dir / "pose.json").string() +
                    " --frames 13500 --set 'output.v4l2.device=\"carmd-loopback\"' --set 'output.v4l2.format=\"GREY\"'",
                    "replay");
  Background carm("sim angulation --udp 127.0.0.1:5012 --rate 50 --seconds 900", "angulation");
  // The loopback has a format once the writer wrote its first frame.
  ASSERT_TRUE(captureFormatOffered("carmd-loopback", std::chrono::seconds(120))) << replay.log();
  ASSERT_TRUE(datagramArrives(5012, std::chrono::seconds(60))) << "the sender is not sending: " << carm.log();
  const auto r = runCarmd("run --model " + d + "centerlines.vtk --frames 20 --record " + (dir / "rec").string() +
                          " --set 'input.v4l2.device=\"carmd-loopback\"' --set 'input.v4l2.formats=[\"GREY\"]'"
                          " --set 'input.angulation=\"udp\"' --set 'input.udp.bind=\"127.0.0.1\"'"
                          " --set input.udp.port=5012 --set 'input.mirror=\"none\"' --set 'overlay.renderer=\"cpu\"'"
                          " --set registration.tracking=false");
  ASSERT_EQ(r.exit_code, 0) << r.output << "\n" << replay.log();
  const auto recs = readJsonl(dir / "rec" / "frames.jsonl");
  ASSERT_EQ(recs.size(), 20u);
  const auto s = readJson(dir / "rec" / "summary.json");
  EXPECT_GE(s["devices"]["capture"]["frames"].get<int>(), 20) << s["devices"];
  EXPECT_EQ(s["devices"]["capture"]["corrupt"].get<int>(), 0) << s["devices"];
  fs::remove_all(dir);
}
