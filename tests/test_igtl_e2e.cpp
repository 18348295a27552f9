// The OpenIGTLink server of a running carmd, on loopback, against real clients:
// the reference library's own example ReceiveClient (Debian openigtlink-examples,
// built from its source), and Slicer-like clients written with the reference
// library's socket and message classes: a header-version-2 STATUS on connect then
// a v1 GET_IMAGE that must be answered, the spot of interest sent as a POINT, a
// client that never reads, and one that announces an oversize body. Every wait is
// on a log line or a state the status API reports, never on time.
#include <gtest/gtest.h>
#include <igtlClientSocket.h>
#include <igtlImageMessage.h>
#include <igtlMessageHeader.h>
#include <igtlPointMessage.h>
#include <igtlStatusMessage.h>
#include <igtl_util.h>

#include <Eigen/Core>
#include <httplib.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstring>

#include "tests/cli_support.hpp"
#include "tests/daemon_process.hpp"

namespace carmd::test {
namespace {

using nlohmann::json;

std::string be(std::uint64_t v, int n) {
  std::string o;
  for (int i = n - 1; i >= 0; --i) o.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
  return o;
}

std::uint64_t crc(const std::string& b) {
  return ::crc64(reinterpret_cast<unsigned char*>(const_cast<char*>(b.data())), b.size(), 0ULL);
}

std::string fixedField(const std::string& s, std::size_t n) {
  std::string f = s.substr(0, n);
  f.resize(n, '\0');
  return f;
}

// What 3D Slicer 5 sends on connect: a header-version-2 STATUS with metadata,
// made by hand from the protocol's tables (the 1.11 library cannot make one).
std::string slicerConnectStatus() {
  const std::string content = be(1, 2) + be(0, 8) + fixedField("", 20) + std::string("Connected") + '\0';
  const std::string key = "Version", value = "5.6.2";
  const std::string index = be(1, 2) + be(key.size(), 2) + be(3, 2) + be(value.size(), 4);
  const std::string body = be(12, 2) + be(index.size(), 2) + be(key.size() + value.size(), 4) + be(1, 4) + content +
                           index + key + value;
  return be(2, 2) + fixedField("STATUS", 12) + fixedField("Slicer", 20) + be(0, 8) + be(body.size(), 8) +
         be(crc(body), 8) + body;
}

std::string packed(::igtl::MessageBase& m) {
  m.Pack();
  return {static_cast<const char*>(m.GetPackPointer()), static_cast<std::size_t>(m.GetPackSize())};
}

// A carmd in real time with the OpenIGTLink server and the status API on free ports.
struct IgtlRun {
  explicit IgtlRun(const std::string& name, std::vector<std::string> extra = {}) {
    dir = freshDir(name);
    std::filesystem::create_directories(dir);
    std::vector<std::string> args = {"run", "--sim", "--set", "run.pacing=\"realtime\"", "--set", "http.port=0",
                                     "--set", "http.token_file=\"" + (dir / "token").string() + "\"",
                                     "--set", "igtl.port=0"};
    for (std::string& e : extra) args.insert(args.end(), {"--set", e});
    daemon = std::make_unique<DaemonProcess>(args, dir / "log.txt");
    if (auto m = daemon->waitForLog(R"(web page and API on http://127\.0\.0\.1:(\d+)/)")) http_port = std::stoi((*m)[1]);
    if (auto m = daemon->waitForLog(R"(igtl: OpenIGTLink on 127\.0\.0\.1:(\d+))")) igtl_port = std::stoi((*m)[1]);
  }
  json status() const {
    httplib::Client c("127.0.0.1", http_port);
    auto r = c.Get("/api/status");
    return r && r->status == 200 ? json::parse(r->body) : json();
  }
  // Polls the status API until `ok` holds (bounded by count, a guard against a hung test).
  template <class F>
  json waitStatus(F ok, int tries = 3000) const {
    for (int i = 0; i < tries; ++i) {
      json s = status();
      try {
        if (!s.is_null() && ok(s)) return s;
      } catch (const json::exception&) {  // not there yet (no plane, no frame)
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return json();
  }
  std::filesystem::path dir;
  std::unique_ptr<DaemonProcess> daemon;
  int http_port = 0, igtl_port = 0;
};

::igtl::ClientSocket::Pointer connectTo(int port) {
  ::igtl::ClientSocket::Pointer s = ::igtl::ClientSocket::New();
  if (s->ConnectToServer("127.0.0.1", port) != 0) return nullptr;
  s->SetReceiveTimeout(120'000);  // ms: a guard against a hung test only
  return s;
}

// Reads messages (header, then body) until one of `type` named `name` arrives;
// returns its header and body. Each message is framed by its header's body size.
std::optional<std::pair<::igtl::MessageHeader::Pointer, std::string>> readUntil(::igtl::ClientSocket* s,
                                                                                 const std::string& type,
                                                                                 const std::string& name,
                                                                                 std::vector<std::string>* seen = nullptr,
                                                                                 int max_messages = 2000) {
  for (int k = 0; k < max_messages; ++k) {
    ::igtl::MessageHeader::Pointer h = ::igtl::MessageHeader::New();
    h->InitPack();
    if (s->Receive(h->GetPackPointer(), h->GetPackSize()) != h->GetPackSize()) return std::nullopt;
    h->Unpack();
    std::string body(h->GetBodySizeToRead(), '\0');
    if (!body.empty() && s->Receive(body.data(), body.size()) != static_cast<int>(body.size())) return std::nullopt;
    if (seen) seen->push_back(std::string(h->GetDeviceType()) + ":" + h->GetDeviceName());
    if (type == h->GetDeviceType() && name == h->GetDeviceName()) return std::make_pair(h, body);
  }
  return std::nullopt;
}

TEST(IgtlE2e, TheReferenceReceiveClientGetsImagesTransformsStatusAndState) {
  IgtlRun run("igtl-receive");
  ASSERT_GT(run.igtl_port, 0) << run.daemon->log();
  DaemonProcess client(IGTL_RECEIVE_CLIENT, {"127.0.0.1", std::to_string(run.igtl_port)}, run.dir / "client.txt");
  ASSERT_TRUE(client.started());
  ASSERT_TRUE(client.waitForLog(R"(Device Name\s+: carmd-overlay)")) << client.log() << run.daemon->log();
  ASSERT_TRUE(client.waitForLog(R"(Receiving TRANSFORM data type)")) << client.log();
  ASSERT_TRUE(client.waitForLog(R"(Receiving STATUS data type)")) << client.log();
  ASSERT_TRUE(client.waitForLog(R"(\n Code      : 1\n)")) << client.log();  // OK: a device running
  ASSERT_TRUE(client.waitForLog(R"(Receiving STRING data type)")) << client.log();
  auto dims = client.waitForLog(R"(Dimensions\s+: \((\d+), (\d+), 1\))");
  ASSERT_TRUE(dims);
  json s = run.waitStatus([](const json& j) { return j.at("planes").at(0).at("frame").is_object(); });
  ASSERT_FALSE(s.is_null());
  EXPECT_EQ(std::stoi((*dims)[1]), s["planes"][0]["frame"]["detector"]["width"].get<int>());
  EXPECT_EQ(std::stoi((*dims)[2]), s["planes"][0]["frame"]["detector"]["height"].get<int>());
  json c = run.waitStatus([](const json& j) {
    return j.at("igtl").at("clients").size() == 1 && j.at("igtl").at("clients").at(0).at("messages_sent").get<int>() > 0;
  });
  ASSERT_FALSE(c.is_null()) << run.status()["igtl"].dump();
  client.terminate();
  // The client went: the server notices and reports none.
  EXPECT_FALSE(run.waitStatus([](const json& j) { return j.at("igtl").at("clients").empty(); }).is_null());
  EXPECT_EQ(run.daemon->terminate(), 0) << run.daemon->log();
}

TEST(IgtlE2e, ASlicerLikeClientsVersion2StatusDoesNotBreakTheStreamAndGetImageIsAnswered) {
  IgtlRun run("igtl-slicer", {"igtl.stream_on_connect=false"});
  ASSERT_GT(run.igtl_port, 0) << run.daemon->log();
  // Frames are flowing (before, a GET_IMAGE is answered NOT_READY, as the next test of it shows).
  ASSERT_FALSE(run.waitStatus([](const json& j) { return j.at("planes").at(0).at("frame").is_object(); }).is_null());
  auto sock = connectTo(run.igtl_port);
  ASSERT_TRUE(sock);
  const std::string hello = slicerConnectStatus();
  ASSERT_EQ(sock->Send(hello.data(), hello.size()), 1);
  ::igtl::GetImageMessage::Pointer get = ::igtl::GetImageMessage::New();
  get->SetDeviceName("carmd-overlay");
  const std::string ask = packed(*get);
  ASSERT_EQ(sock->Send(ask.data(), ask.size()), 1);
  std::vector<std::string> seen;
  auto image = readUntil(sock, "IMAGE", "carmd-overlay", &seen);
  ASSERT_TRUE(image) << run.daemon->log();
  ::igtl::ImageMessage::Pointer m = ::igtl::ImageMessage::New();
  m->SetMessageHeader(image->first);
  m->AllocatePack();
  std::memcpy(m->GetPackBodyPointer(), image->second.data(), image->second.size());
  ASSERT_TRUE(m->Unpack(1) & ::igtl::MessageHeader::UNPACK_BODY);  // CRC checked
  int size[3];
  m->GetDimensions(size);
  EXPECT_GT(size[0], 0);
  EXPECT_EQ(m->GetNumComponents(), 3);
  // Nothing was streamed unasked: only the model (once per connection) came before.
  for (const std::string& t : seen) EXPECT_TRUE(t == "POLYDATA:carmd-model" || t == "IMAGE:carmd-overlay") << t;
  // Both messages were read, neither counted unknown or malformed.
  json s = run.waitStatus([](const json& j) {
    return j.at("igtl").at("clients").size() == 1 && j.at("igtl").at("clients").at(0).at("received") == 2;
  });
  ASSERT_FALSE(s.is_null()) << run.status().dump();
  EXPECT_EQ(s["igtl"]["clients"][0]["unknown"], 0);
  EXPECT_EQ(s["igtl"]["clients"][0]["malformed"], 0);
  EXPECT_EQ(s["igtl"]["clients"][0]["crc_errors"], 0);
  // STT_ and STP_ start and stop a stream for this client.
  for (const char* type : {"STT_IMAGE", "STP_IMAGE"}) {
    const std::string msg = be(1, 2) + fixedField(type, 12) + fixedField("carmd-overlay", 20) + be(0, 8) + be(0, 8) +
                          be(crc(""), 8);
    ASSERT_EQ(sock->Send(msg.data(), msg.size()), 1);
    const bool on = type[2] == 'T';
    EXPECT_FALSE(run.waitStatus([on](const json& j) {
                      return j.at("igtl").at("clients").at(0).at("streaming").at("images") == on;
                    }).is_null())
        << type << run.status()["igtl"].dump();
  }
  sock->CloseSocket();
  EXPECT_EQ(run.daemon->terminate(), 0) << run.daemon->log();
}

TEST(IgtlE2e, APointNamedCarmdSoiMovesTheSpotOfInterest) {
  IgtlRun run("igtl-soi");
  ASSERT_GT(run.igtl_port, 0) << run.daemon->log();
  json before = run.waitStatus([](const json& j) { return j.at("planes").at(0).at("frame").is_object(); });
  ASSERT_FALSE(before.is_null());
  const Eigen::Vector3d old_soi = vec3(before["planes"][0]["frame"]["soi_mm"]);
  const Eigen::Vector3d target = old_soi + Eigen::Vector3d(4, -3, 2);  // LPS
  auto sock = connectTo(run.igtl_port);
  ASSERT_TRUE(sock);
  ::igtl::PointMessage::Pointer pm = ::igtl::PointMessage::New();
  pm->SetDeviceName("carmd-soi");
  ::igtl::PointElement::Pointer e = ::igtl::PointElement::New();
  e->SetName("F-1");
  e->SetPosition(static_cast<float>(-target.x()), static_cast<float>(-target.y()), static_cast<float>(target.z()));  // RAS
  pm->AddPointElement(e);
  const std::string bytes = packed(*pm);
  ASSERT_EQ(sock->Send(bytes.data(), bytes.size()), 1);
  ASSERT_TRUE(run.daemon->waitForLog("spot of interest moved")) << run.daemon->log();
  json after = run.waitStatus([&](const json& j) {
    return j.at("planes").at(0).at("frame").is_object() && (vec3(j.at("planes").at(0).at("frame").at("soi_mm")) - target).norm() < 0.01;
  });
  EXPECT_FALSE(after.is_null()) << run.status()["planes"][0]["frame"]["soi_mm"].dump();
  sock->CloseSocket();
  EXPECT_EQ(run.daemon->terminate(), 0) << run.daemon->log();
}

TEST(IgtlE2e, ASlowClientNeverSlowsTheFramesAndAStuckOrOversizeOneIsDropped) {
  IgtlRun run("igtl-slow", {"igtl.client_timeout_s=2", "igtl.max_body_kib=64"});
  ASSERT_GT(run.igtl_port, 0) << run.daemon->log();
  // A plain socket that connects and never reads.
  const int slow = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<std::uint16_t>(run.igtl_port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::connect(slow, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  json first = run.waitStatus([](const json& j) {
    return j.at("igtl").at("clients").size() == 1 && j.at("planes").at(0).at("frame").is_object();
  });
  ASSERT_FALSE(first.is_null());
  // Its queue keeps only the newest of each stream: replaced messages are counted
  // while frames go on leaving at the source's pace.
  json later = run.waitStatus([](const json& j) {
    return !j.at("igtl").at("clients").empty() && j.at("igtl").at("clients").at(0).at("dropped").get<int>() > 10;
  });
  ASSERT_FALSE(later.is_null()) << run.status()["igtl"].dump();
  EXPECT_LE(later["igtl"]["clients"][0]["queued"].get<int>(), 16);
  EXPECT_GT(later["planes"][0]["frames_out"].get<int>(), first["planes"][0]["frames_out"].get<int>());
  // Taking nothing for client_timeout_s drops it (carmd's own check, or the kernel's
  // TCP_USER_TIMEOUT set to the same limit, whichever fires first).
  ASSERT_TRUE(run.daemon->waitForLog(R"(dropped: (took nothing for|Connection timed out))")) << run.daemon->log();
  ::close(slow);

  // A body larger than max_body_kib drops its client; the server goes on serving.
  auto big = connectTo(run.igtl_port);
  ASSERT_TRUE(big);
  const std::string header = be(1, 2) + fixedField("STRING", 12) + fixedField("big", 20) + be(0, 8) +
                             be(100u << 20, 8) + be(0, 8);
  ASSERT_EQ(big->Send(header.data(), header.size()), 1);
  ASSERT_TRUE(run.daemon->waitForLog(R"(dropped: a STRING message of 104857600 bytes)")) << run.daemon->log();
  auto next = connectTo(run.igtl_port);
  ASSERT_TRUE(next);
  EXPECT_TRUE(readUntil(next, "STRING", "carmd-state")) << run.daemon->log();
  next->CloseSocket();
  EXPECT_EQ(run.daemon->terminate(), 0) << run.daemon->log();
}

}  // namespace
}  // namespace carmd::test
