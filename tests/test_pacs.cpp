// carmd pacs against a real PACS: Debian's Orthanc, started here on loopback with a
// temporary configuration (its own storage, free ports, carmd registered as a
// modality), checked through its REST API; and carmd's own C-STORE SCP fed by
// DCMTK's storescu. Every wait is a bounded poll on a state, never a timing.
// (Eigen, through cli_support.hpp, before DCMTK: glibc's resolv.h, which DCMTK
// pulls in, defines a macro `_res` that Eigen uses as a parameter name.)
#include "cli_support.hpp"
#include "daemon_process.hpp"

#include <arpa/inet.h>
#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcpixel.h>
#include <dcmtk/dcmdata/dcpixseq.h>
#include <dcmtk/dcmdata/dcpxitem.h>
#include <dcmtk/dcmdata/dcuid.h>
#include <gtest/gtest.h>

#include <fstream>
#include <sstream>
#include <httplib.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <set>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace fs = std::filesystem;
using nlohmann::json;
using carmd::test::CommandResult;
using carmd::test::DaemonProcess;
using carmd::test::freshDir;
using carmd::test::readJson;
using carmd::test::readJsonl;
using carmd::test::runCarmd;

namespace {

const std::string kOrthanc = "/usr/sbin/Orthanc";
const fs::path kXa = fs::path(CARMD_SHARED_DATA) / "xa-phantom" / "IM1.dcm";

int freePort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  socklen_t len = sizeof a;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  ::close(fd);
  return ntohs(a.sin_port);
}

// Any program in the background, its output in a file; killed when it goes.
class Spawned {
 public:
  Spawned(const std::vector<std::string>& args, const fs::path& log) {
    std::vector<std::string> a = args;
    std::vector<char*> argv;
    for (std::string& s : a) argv.push_back(s.data());
    argv.push_back(nullptr);
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
    posix_spawn_file_actions_adddup2(&fa, 1, 2);
    if (posix_spawn(&pid_, argv[0], &fa, nullptr, argv.data(), environ) != 0) pid_ = -1;
    posix_spawn_file_actions_destroy(&fa);
  }
  ~Spawned() { kill(SIGKILL); }
  Spawned(const Spawned&) = delete;
  Spawned& operator=(const Spawned&) = delete;
  bool alive() {
    if (pid_ <= 0) return false;
    int status = 0;
    if (::waitpid(pid_, &status, WNOHANG) == pid_) pid_ = -1;
    return pid_ > 0;
  }
  void kill(int sig) {
    if (pid_ <= 0) return;
    ::kill(pid_, sig);
    ::waitpid(pid_, nullptr, 0);
    pid_ = -1;
  }

 private:
  pid_t pid_ = -1;
};

std::string readText(const fs::path& p) {
  std::ifstream in(p);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// Orthanc on loopback with its own storage and free ports; carmd (AE CARMD) is a
// known modality. Stopped (SIGKILL) and restartable on the same storage and ports.
class Orthanc {
 public:
  explicit Orthanc(const fs::path& dir) : dir_(dir), http_port_(freePort()), dicom_port_(freePort()) {
    fs::create_directories(dir_ / "storage");
    json config = {{"Name", "carmd-test"},
                   {"StorageDirectory", (dir_ / "storage").string()},
                   {"IndexDirectory", (dir_ / "storage").string()},
                   {"HttpPort", http_port_},
                   {"DicomPort", dicom_port_},
                   {"DicomAet", "ORTHANC"},
                   {"RemoteAccessAllowed", false},
                   {"AuthenticationEnabled", false},
                   {"DicomCheckCalledAet", false},
                   {"DicomModalities", {{"carmd", {"CARMD", "127.0.0.1", freePort()}}}},
                   {"DicomAlwaysAllowEcho", true},
                   {"DicomAlwaysAllowStore", true},
                   {"DicomAlwaysAllowFind", true},
                   {"DicomAlwaysAllowGet", true},
                   {"Plugins", json::array()},
                   {"StorageCompression", false}};
    std::ofstream(dir_ / "orthanc.json") << config.dump(2);
  }

  // Starts it and waits (bounded polling) for its REST API; "" or why it did not come up.
  std::string start() {
    if (!fs::exists(kOrthanc)) return kOrthanc + " is not installed (Debian package orthanc)";
    process_ = std::make_unique<Spawned>(std::vector<std::string>{kOrthanc, (dir_ / "orthanc.json").string()},
                                         dir_ / "orthanc.log");
    for (int i = 0; i < 600; ++i) {
      if (!process_->alive()) return "Orthanc exited: " + readText(dir_ / "orthanc.log");
      httplib::Client c("127.0.0.1", http_port_);
      if (auto r = c.Get("/system"); r && r->status == 200) return {};
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    return "Orthanc's REST API did not answer on port " + std::to_string(http_port_);
  }
  void kill() {
    if (process_) process_->kill(SIGKILL);
  }
  std::string peer() const { return "ORTHANC@127.0.0.1:" + std::to_string(dicom_port_); }

  json get(const std::string& path) const {
    httplib::Client c("127.0.0.1", http_port_);
    auto r = c.Get(path);
    if (!r || r->status != 200) return nullptr;
    return json::parse(r->body);
  }
  std::string getRaw(const std::string& path) const {
    httplib::Client c("127.0.0.1", http_port_);
    auto r = c.Get(path);
    return r && r->status == 200 ? r->body : std::string();
  }

 private:
  fs::path dir_;
  int http_port_, dicom_port_;
  std::unique_ptr<Spawned> process_;
};

#define START_ORTHANC(o)                                  \
  do {                                                    \
    const std::string why = (o).start();                  \
    if (!why.empty()) GTEST_SKIP() << "no Orthanc: " << why; \
  } while (0)

// Orthanc again, once it ran in this test: a restart that fails is a failure, not a skip.
#define RESTART_ORTHANC(o) ASSERT_EQ((o).start(), "") << "Orthanc did not come back"

// A guard against a hung test only: every wait ends on a state long before.
constexpr std::chrono::seconds kWait{120};

const std::string kRunFlags = "--pacing step --set overlay.renderer='\"cpu\"' --set http.enabled=false ";

// A finished simulator recording of `frames` frames.
fs::path record(const std::string& name, int frames, const std::string& extra = "") {
  const fs::path dir = freshDir(name);
  const CommandResult r =
      runCarmd("run --sim --frames " + std::to_string(frames) + " " + kRunFlags + extra + " --record " + dir.string());
  EXPECT_EQ(r.exit_code, 0) << r.output;
  return dir;
}

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::stringstream in(s);
  std::string part;
  while (std::getline(in, part, sep)) out.push_back(part);
  return out;
}

// The one instance Orthanc holds, once it is there (bounded polling).
std::string onlyInstance(const Orthanc& orthanc) {
  for (int i = 0; i < 100; ++i) {
    const json ids = orthanc.get("/instances");
    if (ids.is_array() && !ids.empty()) return ids.size() == 1 ? ids[0].get<std::string>() : "several";
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return {};
}

// What a sent recording must be in Orthanc: the tags, one frame per record, each
// frame's intervals from the records' capture times, and the pixels of the PNGs.
void expectRecordingInOrthanc(const Orthanc& orthanc, const fs::path& dir) {
  const std::string id = onlyInstance(orthanc);
  ASSERT_FALSE(id.empty());
  ASSERT_NE(id, "several");
  const json tags = orthanc.get("/instances/" + id + "/simplified-tags");
  const auto records = readJsonl(dir / "frames.jsonl");
  ASSERT_FALSE(records.empty());
  EXPECT_EQ(tags["SOPClassUID"], UID_MultiframeTrueColorSecondaryCaptureImageStorage);
  EXPECT_EQ(tags["NumberOfFrames"], std::to_string(records.size()));
  EXPECT_EQ(tags["PhotometricInterpretation"], "RGB");
  EXPECT_EQ(tags["SamplesPerPixel"], "3");
  EXPECT_EQ(tags["Modality"], "OT");
  EXPECT_EQ(tags["SeriesDescription"], "carmd overlay");
  EXPECT_EQ(tags["ConversionType"], "WSD");
  const cv::Mat first = cv::imread((dir / records[0]["png"].get<std::string>()).string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(first.empty());
  EXPECT_EQ(tags["Rows"], std::to_string(first.rows));
  EXPECT_EQ(tags["Columns"], std::to_string(first.cols));
  const auto times = split(tags["FrameTimeVector"].get<std::string>(), '\\');
  ASSERT_EQ(times.size(), records.size());
  EXPECT_DOUBLE_EQ(std::stod(times[0]), 0.0);
  for (std::size_t k = 1; k < records.size(); ++k) {
    const double ms = (records[k]["t_capture_ns"].get<double>() - records[k - 1]["t_capture_ns"].get<double>()) / 1e6;
    EXPECT_NEAR(std::stod(times[k]), ms, 0.0006) << "frame " << k;
  }
  const json frames = orthanc.get("/instances/" + id + "/frames");
  ASSERT_TRUE(frames.is_array());
  EXPECT_EQ(frames.size(), records.size());
  // Frame 0's raw pixels are the first PNG, RGB, row by row.
  cv::Mat rgb;
  cv::cvtColor(first, rgb, cv::COLOR_BGR2RGB);
  const std::string raw = orthanc.getRaw("/instances/" + id + "/frames/0/raw");
  ASSERT_EQ(raw.size(), rgb.total() * 3);
  EXPECT_EQ(0, std::memcmp(raw.data(), rgb.data, raw.size()));
}

// The bytes of the pixel data element: native, or every encapsulated fragment.
std::string pixelBytes(DcmDataset& ds) {
  DcmElement* el = nullptr;
  if (ds.findAndGetElement(DCM_PixelData, el).bad()) return {};
  auto* pd = static_cast<DcmPixelData*>(el);
  DcmPixelSequence* seq = nullptr;
  if (pd->getEncapsulatedRepresentation(ds.getOriginalXfer(), nullptr, seq).good() && seq) {
    std::string out;
    for (unsigned long i = 0; i < seq->card(); ++i) {
      DcmPixelItem* item = nullptr;
      seq->getItem(item, i);
      Uint8* data = nullptr;
      item->getUint8Array(data);
      out.append(reinterpret_cast<const char*>(data), item->getLength());
      out += "|";  // fragment boundary
    }
    return out;
  }
  Uint8* data = nullptr;
  el->getUint8Array(data);
  return std::string(reinterpret_cast<const char*>(data), el->getLength());
}

std::string tagOf(DcmDataset& ds, const DcmTagKey& tag) {
  OFString v;
  ds.findAndGetOFString(tag, v);
  return v.c_str();
}

TEST(Pacs, SendsARecordingAsAMultiFrameSecondaryCapture) {
  const fs::path work = freshDir("pacs-send");
  Orthanc orthanc(work / "orthanc");
  START_ORTHANC(orthanc);
  const fs::path dir = record("pacs-send-rec", 5);
  const CommandResult r = runCarmd("pacs send " + dir.string() + " --pacs " + orthanc.peer());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  expectRecordingInOrthanc(orthanc, dir);
  // Sent again (as a retry would): the same instance, not a second one.
  const CommandResult again = runCarmd("pacs send " + dir.string() + " --pacs " + orthanc.peer());
  ASSERT_EQ(again.exit_code, 0) << again.output;
  EXPECT_EQ(orthanc.get("/instances").size(), 1u);
  // Nothing of the recording went.
  EXPECT_TRUE(fs::exists(dir / "frames.jsonl"));
  EXPECT_TRUE(fs::exists(dir / "summary.json"));
  EXPECT_TRUE(fs::exists(dir / "frames" / "000004.png"));
}

TEST(Pacs, AFinishedRunIsQueuedAndSentWhenPacsIsEnabled) {
  const fs::path work = freshDir("pacs-auto");
  Orthanc orthanc(work / "orthanc");
  START_ORTHANC(orthanc);
  const fs::path queue = work / "queue";
  const fs::path dir = record("pacs-auto-rec", 3,
                              "--set pacs.enabled=true --set 'pacs.pacs=\"" + orthanc.peer() +
                                  "\"' --set 'pacs.queue_dir=\"" + queue.string() + "\"'");
  expectRecordingInOrthanc(orthanc, dir);
  std::vector<json> jobs;
  for (const auto& e : fs::directory_iterator(queue))
    if (e.path().extension() == ".json") jobs.push_back(readJson(e.path()));
  ASSERT_EQ(jobs.size(), 1u);
  EXPECT_EQ(jobs[0]["state"], "sent");
  EXPECT_EQ(jobs[0]["recording"], fs::absolute(dir).lexically_normal().string());
}

// What an earlier run left pending (the PACS was down) is sent by the next run's
// queue worker, along with that run's own recording.
TEST(Pacs, TheNextRunSendsWhatAnEarlierOneLeftPending) {
  const fs::path work = freshDir("pacs-leftover");
  Orthanc orthanc(work / "orthanc");
  START_ORTHANC(orthanc);
  const fs::path queue = work / "queue";
  // retry_initial_s 0.1: the failed job is due again by the time the next run starts.
  const std::string pacs = "--set pacs.enabled=true --set 'pacs.pacs=\"" + orthanc.peer() +
                           "\"' --set 'pacs.queue_dir=\"" + queue.string() + "\"' --set pacs.retry_initial_s=0.1 ";
  const auto jobs = [&] {
    std::vector<json> out;
    for (const auto& e : fs::directory_iterator(queue))
      if (e.path().extension() == ".json") out.push_back(readJson(e.path()));
    return out;
  };
  orthanc.kill();
  const fs::path first = record("pacs-leftover-1", 2, pacs);  // ends 0; its one attempt fails
  ASSERT_EQ(jobs().size(), 1u);
  EXPECT_EQ(jobs()[0]["state"], "pending");
  EXPECT_EQ(jobs()[0]["attempts"], 1);
  RESTART_ORTHANC(orthanc);
  const fs::path second = record("pacs-leftover-2", 3, pacs);
  const auto all = jobs();
  ASSERT_EQ(all.size(), 2u);
  for (const json& j : all) EXPECT_EQ(j["state"], "sent") << j.dump(2);
  const json ids = orthanc.get("/instances");
  ASSERT_EQ(ids.size(), 2u);
  std::multiset<std::string> frames;
  for (const json& id : ids)
    frames.insert(orthanc.get("/instances/" + id.get<std::string>() + "/simplified-tags")["NumberOfFrames"]);
  EXPECT_EQ(frames, (std::multiset<std::string>{"2", "3"}));
}

// A recording of a replayed XA run goes to that run's patient and study, and --raw
// sends the run itself along.
TEST(Pacs, AReplayedRunsRecordingKeepsItsPatientAndStudy) {
  const fs::path work = freshDir("pacs-replay");
  Orthanc orthanc(work / "orthanc");
  START_ORTHANC(orthanc);
  const fs::path dir = freshDir("pacs-replay-rec");
  const CommandResult rec = runCarmd("replay " + kXa.string() + " --model " +
                                     (fs::path(CARMD_SHARED_DATA) / "xa-phantom" / "centerlines.vtk").string() +
                                     " --frames 3 " + kRunFlags + " --record " + dir.string());
  ASSERT_EQ(rec.exit_code, 0) << rec.output;
  const CommandResult r = runCarmd("pacs send " + dir.string() + " --raw --pacs " + orthanc.peer());
  ASSERT_EQ(r.exit_code, 0) << r.output;

  DcmFileFormat original;
  ASSERT_TRUE(original.loadFile(kXa.c_str()).good());
  DcmDataset& o = *original.getDataset();
  const json ids = orthanc.get("/instances");
  ASSERT_EQ(ids.size(), 2u) << ids;  // the overlay and the raw run
  int overlays = 0, raws = 0;
  for (const json& id : ids) {
    const json tags = orthanc.get("/instances/" + id.get<std::string>() + "/simplified-tags");
    EXPECT_EQ(tags["PatientID"], tagOf(o, DCM_PatientID));
    EXPECT_EQ(tags["PatientName"], tagOf(o, DCM_PatientName));
    EXPECT_EQ(tags["StudyInstanceUID"], tagOf(o, DCM_StudyInstanceUID));
    if (tags["SOPClassUID"] == UID_MultiframeTrueColorSecondaryCaptureImageStorage) {
      ++overlays;
      EXPECT_EQ(tags["NumberOfFrames"], "3");
      EXPECT_EQ(tags["Modality"], "XA");
      EXPECT_NE(tags["SeriesInstanceUID"], tagOf(o, DCM_SeriesInstanceUID));
      ASSERT_TRUE(tags["SourceImageSequence"].is_array()) << tags;
      EXPECT_EQ(tags["SourceImageSequence"][0]["ReferencedSOPInstanceUID"], tagOf(o, DCM_SOPInstanceUID));
    } else {
      ++raws;
      EXPECT_EQ(tags["SOPInstanceUID"], tagOf(o, DCM_SOPInstanceUID));
    }
  }
  EXPECT_EQ(overlays, 1);
  EXPECT_EQ(raws, 1);
  // A recording of the simulator has no raw run to send.
  const fs::path sim = record("pacs-replay-sim", 2);
  const CommandResult no_raw = runCarmd("pacs send " + sim.string() + " --raw --pacs " + orthanc.peer());
  EXPECT_EQ(no_raw.exit_code, 2) << no_raw.output;
  EXPECT_NE(no_raw.output.find("holds no raw run"), std::string::npos) << no_raw.output;
}

TEST(Pacs, FetchesARealXaRunBackWithIdenticalPixelData) {
  const fs::path work = freshDir("pacs-fetch");
  Orthanc orthanc(work / "orthanc");
  START_ORTHANC(orthanc);
  const CommandResult stored = runCarmd("pacs store " + kXa.string() + " --pacs " + orthanc.peer());
  ASSERT_EQ(stored.exit_code, 0) << stored.output;

  DcmFileFormat original;
  ASSERT_TRUE(original.loadFile(kXa.c_str()).good());
  DcmDataset& o = *original.getDataset();
  const std::string study = tagOf(o, DCM_StudyInstanceUID), sop = tagOf(o, DCM_SOPInstanceUID);
  ASSERT_FALSE(study.empty());

  const fs::path out = work / "fetched";
  const CommandResult r = runCarmd("pacs fetch --pacs " + orthanc.peer() + " --study " + study + " --out " + out.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const fs::path file = out / (sop + ".dcm");
  ASSERT_TRUE(fs::exists(file)) << r.output;
  DcmFileFormat fetched;
  ASSERT_TRUE(fetched.loadFile(file.c_str()).good());
  DcmDataset& f = *fetched.getDataset();
  EXPECT_EQ(f.getOriginalXfer(), o.getOriginalXfer()) << "transfer syntax changed on the way";
  EXPECT_EQ(tagOf(f, DCM_PatientID), tagOf(o, DCM_PatientID));
  EXPECT_EQ(tagOf(f, DCM_NumberOfFrames), tagOf(o, DCM_NumberOfFrames));
  const std::string a = pixelBytes(o), b = pixelBytes(f);
  ASSERT_GT(a.size(), 1000u);
  EXPECT_EQ(a.size(), b.size());
  EXPECT_TRUE(a == b) << "pixel data differs";

  // By patient: the same study.
  const fs::path by_patient = work / "by-patient";
  const CommandResult p =
      runCarmd("pacs fetch --pacs " + orthanc.peer() + " --patient " + tagOf(o, DCM_PatientID) + " --out " +
               by_patient.string());
  ASSERT_EQ(p.exit_code, 0) << p.output;
  EXPECT_TRUE(fs::exists(by_patient / (sop + ".dcm")));

  // A study that is not there: a clear error, exit 2, nothing written.
  const fs::path none = work / "none";
  const CommandResult missing =
      runCarmd("pacs fetch --pacs " + orthanc.peer() + " --study 1.2.3.4.5.6.7 --out " + none.string());
  EXPECT_EQ(missing.exit_code, 2) << missing.output;
  EXPECT_NE(missing.output.find("has no study 1.2.3.4.5.6.7"), std::string::npos) << missing.output;
  EXPECT_TRUE(!fs::exists(none) || fs::is_empty(none));
}

TEST(Pacs, AQueuedSendIsRetriedUntilThePacsIsBackAndNothingIsLost) {
  const fs::path work = freshDir("pacs-retry");
  Orthanc orthanc(work / "orthanc");
  START_ORTHANC(orthanc);
  const fs::path dir = record("pacs-retry-rec", 5);
  const fs::path queue = work / "queue";
  const std::string q = "--set 'pacs.queue_dir=\"" + queue.string() + "\"' ";
  orthanc.kill();  // the PACS goes down

  const CommandResult queued = runCarmd("pacs send " + dir.string() + " --queue --pacs " + orthanc.peer() + " " + q);
  ASSERT_EQ(queued.exit_code, 0) << queued.output;
  const std::vector<std::string> flush = {"pacs", "queue", "--flush", "--set",
                                          "pacs.queue_dir=\"" + queue.string() + "\"", "--set",
                                          "pacs.retry_initial_s=0.2", "--set", "pacs.retry_max_s=0.5"};
  {
    // Retried with backoff while it is down; stopped, the job stays pending on disk.
    DaemonProcess first(flush, work / "flush1.log");
    ASSERT_TRUE(first.waitForLog("attempt 2 failed: ORTHANC@127\\.0\\.0\\.1:\\d+: association failed", kWait))
        << first.log();
    EXPECT_EQ(first.terminate(), 1) << first.log();
  }
  const CommandResult shown = runCarmd("pacs queue " + q);
  ASSERT_EQ(shown.exit_code, 0) << shown.output;
  EXPECT_NE(shown.output.find("\"pending\": 1"), std::string::npos) << shown.output;
  EXPECT_EQ(orthanc.get("/instances"), nullptr);  // down

  // A new process (a restart) picks the job up; the PACS comes back while it retries.
  DaemonProcess second(flush, work / "flush2.log");
  ASSERT_TRUE(second.waitForLog("attempt \\d+ failed", kWait)) << second.log();
  RESTART_ORTHANC(orthanc);
  ASSERT_TRUE(second.waitForLog("sent to ORTHANC@\\S+ on attempt (\\d+)", kWait)) << second.log();
  EXPECT_EQ(second.wait(), 0) << second.log();
  expectRecordingInOrthanc(orthanc, dir);
  std::vector<json> jobs;
  for (const auto& e : fs::directory_iterator(queue))
    if (e.path().extension() == ".json") jobs.push_back(readJson(e.path()));
  ASSERT_EQ(jobs.size(), 1u);
  EXPECT_EQ(jobs[0]["state"], "sent");
  EXPECT_GE(jobs[0]["attempts"].get<int>(), 3);
  EXPECT_EQ(jobs[0]["sop_instance_uids"].size(), 1u);
  // Nothing local was lost.
  EXPECT_EQ(readJsonl(dir / "frames.jsonl").size(), 5u);
  EXPECT_TRUE(fs::exists(dir / "frames" / "000004.png"));
}

TEST(Pacs, ListenerRefusesUnknownAeTitlesAndMalformedObjectsAndKeepsRunning) {
  if (!fs::exists("/usr/bin/storescu")) GTEST_SKIP() << "no storescu (Debian package dcmtk)";
  const fs::path work = freshDir("pacs-listen");
  fs::create_directories(work);
  const fs::path out = work / "in";
  const int port = freePort();
  DaemonProcess listener({"pacs", "listen", "--port", std::to_string(port), "--out", out.string(), "--aet", "CARMD",
                          "--accept-aet", "GOOD"},
                         work / "listen.log");
  ASSERT_TRUE(listener.waitForLog("listening on port", kWait)) << listener.log();
  // Loopback by default: every socket listening on the port is bound to 127.0.0.1
  // (the kernel's table, /proc/net/tcp and tcp6: local address, state 0A = LISTEN).
  {
    int listening = 0;
    for (const char* table : {"/proc/net/tcp", "/proc/net/tcp6"}) {
      std::ifstream in(table);
      std::string line;
      std::getline(in, line);  // header
      while (std::getline(in, line)) {
        std::istringstream f(line);
        std::string slot, local, remote, state;
        f >> slot >> local >> remote >> state;
        const auto colon = local.rfind(':');
        if (state != "0A" || std::stoi(local.substr(colon + 1), nullptr, 16) != port) continue;
        ++listening;
        EXPECT_EQ(local.substr(0, colon), "0100007F") << table << ": " << line;  // 127.0.0.1
      }
    }
    EXPECT_EQ(listening, 1);
  }
  const auto storescu = [&](const std::string& aet, const fs::path& file) {
    const std::string cmd = "storescu -xs -aet " + aet + " -aec CARMD 127.0.0.1 " + std::to_string(port) + " " +
                            file.string() + " >> " + (work / "storescu.log").string() + " 2>&1";
    return std::system(cmd.c_str());
  };

  // An unknown calling AE title: refused, named in the log.
  storescu("EVIL", kXa);
  ASSERT_TRUE(listener.waitForLog("calling AE title \"EVIL\" refused", kWait)) << listener.log();
  EXPECT_FALSE(listener.exited());

  // A malformed object: 64x64 pixels declared, 100 bytes of pixel data.
  const fs::path bad = work / "bad.dcm";
  {
    DcmFileFormat file;
    DcmDataset& d = *file.getDataset();
    char uid[100];
    d.putAndInsertString(DCM_SOPClassUID, UID_SecondaryCaptureImageStorage);
    d.putAndInsertString(DCM_SOPInstanceUID, dcmGenerateUniqueIdentifier(uid));
    d.putAndInsertString(DCM_StudyInstanceUID, dcmGenerateUniqueIdentifier(uid));
    d.putAndInsertString(DCM_SeriesInstanceUID, dcmGenerateUniqueIdentifier(uid));
    d.putAndInsertString(DCM_Modality, "OT");
    d.putAndInsertUint16(DCM_Rows, 64);
    d.putAndInsertUint16(DCM_Columns, 64);
    d.putAndInsertUint16(DCM_SamplesPerPixel, 1);
    d.putAndInsertString(DCM_PhotometricInterpretation, "MONOCHROME2");
    d.putAndInsertUint16(DCM_BitsAllocated, 8);
    d.putAndInsertUint16(DCM_BitsStored, 8);
    d.putAndInsertUint16(DCM_HighBit, 7);
    d.putAndInsertUint16(DCM_PixelRepresentation, 0);
    std::vector<Uint8> few(100, 7);
    d.putAndInsertUint8Array(DCM_PixelData, few.data(), few.size());
    ASSERT_TRUE(file.saveFile(bad.c_str(), EXS_LittleEndianExplicit).good());
  }
  // (sent by carmd's own C-STORE, which names the PACS and the DIMSE status it refused with)
  const CommandResult refused = runCarmd("pacs store " + bad.string() + " --calling-aet GOOD --pacs CARMD@127.0.0.1:" +
                                         std::to_string(port));
  EXPECT_EQ(refused.exit_code, 1) << refused.output;
  EXPECT_NE(refused.output.find("CARMD@127.0.0.1:" + std::to_string(port) + ": C-STORE of " + bad.string() +
                                " refused, DIMSE status 0xA900"),
            std::string::npos)
      << refused.output;
  ASSERT_TRUE(listener.waitForLog("malformed object [0-9.]+ from GOOD@127\\.0\\.0\\.1 refused: Pixel Data holds 100 "
                                  "bytes", kWait))
      << listener.log();
  EXPECT_FALSE(listener.exited());

  // Still running: a good object from an accepted title is stored as it came.
  storescu("GOOD", kXa);
  ASSERT_TRUE(listener.waitForLog("stored \\S+\\.dcm from GOOD", kWait)) << listener.log();
  DcmFileFormat original;
  ASSERT_TRUE(original.loadFile(kXa.c_str()).good());
  const fs::path got = out / (tagOf(*original.getDataset(), DCM_SOPInstanceUID) + ".dcm");
  ASSERT_TRUE(fs::exists(got));
  DcmFileFormat received;
  ASSERT_TRUE(received.loadFile(got.c_str()).good());
  EXPECT_TRUE(pixelBytes(*received.getDataset()) == pixelBytes(*original.getDataset()));
  std::size_t files = 0;
  for (const auto& e : fs::directory_iterator(out)) files += e.path().extension() == ".dcm";
  EXPECT_EQ(files, 1u);  // nothing of the refused ones

  // SIGTERM stops it cleanly, with its counts.
  EXPECT_EQ(listener.terminate(), 0) << listener.log();
  EXPECT_NE(listener.log().find("1 stored, 1 objects refused, 1 associations refused"), std::string::npos)
      << listener.log();
}

// A test PKI made with the openssl tool: a CA, the listener's and a peer's key and
// certificate signed by it, and a peer with a certificate of another CA. RSA 2048,
// SHA-256: what the BCP 195 profile accepts.
struct TestPki {
  fs::path ca, key, cert, peer_key, peer_cert, foreign_key, foreign_cert;
};

bool makeTestPki(const fs::path& dir, TestPki& pki) {
  fs::create_directories(dir);
  const auto run = [&](const std::string& args) {
    return std::system(("cd " + dir.string() + " && openssl " + args + " >> openssl.log 2>&1").c_str()) == 0;
  };
  const auto signedBy = [&](const std::string& name, const std::string& ca) {
    return run("req -newkey rsa:2048 -nodes -keyout " + name + ".key -out " + name + ".csr -subj /CN=" + name) &&
           run("x509 -req -sha256 -days 2 -in " + name + ".csr -CA " + ca + ".crt -CAkey " + ca +
               ".key -CAcreateserial -out " + name + ".crt");
  };
  if (!run("req -x509 -sha256 -newkey rsa:2048 -nodes -days 2 -keyout ca.key -out ca.crt -subj /CN=carmd-test-ca") ||
      !run("req -x509 -sha256 -newkey rsa:2048 -nodes -days 2 -keyout other-ca.key -out other-ca.crt "
           "-subj /CN=someone-elses-ca") ||
      !signedBy("listener", "ca") || !signedBy("peer", "ca") || !signedBy("foreign", "other-ca"))
    return false;
  for (const char* k : {"listener.key", "peer.key", "foreign.key"})
    fs::permissions(dir / k, fs::perms::owner_read | fs::perms::owner_write);
  pki = {dir / "ca.crt",   dir / "listener.key", dir / "listener.crt", dir / "peer.key",
         dir / "peer.crt", dir / "foreign.key",  dir / "foreign.crt"};
  return true;
}

// Beyond loopback a DICOM listener needs authentication, which DICOM's upper layer
// does not have: TLS with certificates does. Only a peer whose certificate the CA
// signed is heard; a plain connection and a foreign certificate are refused, and the
// listener keeps running.
TEST(Pacs, ListenerOverTlsHearsOnlyPeersWithACertificateOfItsCa) {
  if (!fs::exists("/usr/bin/storescu") || !fs::exists("/usr/bin/openssl"))
    GTEST_SKIP() << "no storescu or openssl (Debian packages dcmtk, openssl)";
  const fs::path work = freshDir("pacs-tls");
  TestPki pki;
  ASSERT_TRUE(makeTestPki(work / "pki", pki)) << "openssl failed: " << (work / "pki" / "openssl.log");
  const fs::path out = work / "in";
  const std::string port = std::to_string(freePort());
  const std::string tls = " --tls-key " + pki.key.string() + " --tls-cert " + pki.cert.string() + " --tls-ca " +
                          pki.ca.string();

  // Beyond loopback without TLS, and a key others may read: refused before listening.
  CommandResult r = runCarmd("pacs listen --allow-remote --port " + port + " --out " + out.string());
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("--allow-remote needs TLS"), std::string::npos) << r.output;
  fs::permissions(pki.key, fs::perms::group_read, fs::perm_options::add);
  r = runCarmd("pacs listen --port " + port + " --out " + out.string() + tls);
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("--tls-key " + pki.key.string()), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("chmod 600"), std::string::npos) << r.output;
  fs::permissions(pki.key, fs::perms::group_read, fs::perm_options::remove);

  DaemonProcess listener({"pacs", "listen", "--port", port, "--out", out.string(), "--tls-key", pki.key.string(),
                          "--tls-cert", pki.cert.string(), "--tls-ca", pki.ca.string()},
                         work / "listen.log");
  ASSERT_TRUE(listener.waitForLog("listening on port .*TLS with peer certificates", kWait)) << listener.log();
  const auto storescu = [&](const std::string& tls_args) {
    const std::string cmd = "storescu -xs -aet PEER -aec CARMD " + tls_args + " 127.0.0.1 " + port + " " +
                            kXa.string() + " >> " + (work / "storescu.log").string() + " 2>&1";
    return std::system(cmd.c_str());
  };
  const auto stored = [&] {
    std::size_t n = 0;
    if (fs::exists(out))
      for (const auto& e : fs::directory_iterator(out)) n += e.path().extension() == ".dcm";
    return n;
  };

  EXPECT_NE(storescu(""), 0) << "a plain association to a TLS listener";
  EXPECT_NE(storescu("+tls " + pki.foreign_key.string() + " " + pki.foreign_cert.string() + " +cf " +
                     pki.ca.string()),
            0)
      << "a certificate of another CA";
  EXPECT_NE(storescu("+tla +cf " + pki.ca.string()), 0) << "TLS without a certificate";
  EXPECT_EQ(stored(), 0u);
  EXPECT_FALSE(listener.exited()) << listener.log();

  // The peer with a certificate of the CA: stored as it came.
  ASSERT_EQ(storescu("+tls " + pki.peer_key.string() + " " + pki.peer_cert.string() + " +cf " + pki.ca.string()), 0)
      << std::ifstream(work / "storescu.log").rdbuf();
  ASSERT_TRUE(listener.waitForLog("stored \\S+\\.dcm from PEER", kWait)) << listener.log();
  EXPECT_EQ(stored(), 1u);
  EXPECT_EQ(listener.terminate(), 0) << listener.log();
  EXPECT_NE(listener.log().find("1 stored, 0 objects refused, 3 associations refused"), std::string::npos)
      << listener.log();
  for (const char* why : {"certificate verify failed", "peer did not return a certificate"})
    EXPECT_NE(listener.log().find(std::string("association refused: TLS error: ") + why), std::string::npos)
        << listener.log();
}

TEST(Pacs, BadPeerAndRecordingAreInputErrors) {
  const fs::path dir = freshDir("pacs-bad");
  fs::create_directories(dir);
  CommandResult r = runCarmd("pacs send " + dir.string() + " --pacs ORTHANC@127.0.0.1:104");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("not a carmd recording"), std::string::npos) << r.output;
  r = runCarmd("pacs echo --pacs ORTHANC-127.0.0.1:104");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("is not AET@HOST:PORT"), std::string::npos) << r.output;
  r = runCarmd("pacs echo --pacs ORTHANC@127.0.0.1:99999");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  // A PACS that is not there: a runtime failure naming it.
  r = runCarmd("pacs echo --pacs NOBODY@127.0.0.1:" + std::to_string(freePort()));
  EXPECT_EQ(r.exit_code, 1) << r.output;
  EXPECT_NE(r.output.find("NOBODY@127.0.0.1"), std::string::npos) << r.output;
}

}  // namespace
