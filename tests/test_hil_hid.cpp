// Hardware-in-the-loop: carmd's HID mirror control on real kernel HID devices.
//
// Inside the HIL VM (tests/vm) each test creates a HID device through /dev/uhid with a
// real report descriptor from shared/data/hid (UHID_CREATE2, the VID:PID, bus and name
// of the device it came from), feeds reports with UHID_INPUT2 and reads them back the
// way the daemon does: HidMirrorSource over hidapi's hidraw backend (hid_enumerate,
// the descriptor from the hidraw node, hid_read_timeout), selected by VID:PID. The
// kernel's HID core, hid-generic and hidraw sit in between, so what is checked here is
// what a real USB mouse would give: the RollerMouse capture replayed with its timing,
// drags, a destroy/re-create mid-stream (hot-plug), and a receiver with report IDs.
//
// Outside the VM (or without /dev/uhid) every test skips saying why.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <linux/uhid.h>
#include <poll.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <thread>
#include <vector>

#include "drivers/hid_descriptor.hpp"
#include "drivers/hid_mapping.hpp"
#include "drivers/hid_recording.hpp"
#include "drivers/hid_source.hpp"

using namespace carmd;
using namespace carmd::drivers;
using Bytes = std::vector<std::uint8_t>;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

namespace {

const std::string kHidData = std::string(CARMD_SHARED_DATA) + "/hid/";
const std::string kIntelliEye = kHidData + "ms_3button_mouse_intellieye_045e_0040.rdesc.bin";
const std::string kNano = kHidData + "ms_nano_transceiver_v2_wireless_045e_0745_if1.rdesc.bin";
const std::string kRollerMouse = kHidData + "contour_rollermouse_red_0b33_1004.hid";

constexpr std::uint16_t kBusUsb = 0x03;  // BUS_USB, linux/input.h

Bytes readBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read " + path);
  return Bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

template <class Pred>
bool waitFor(Pred pred, std::chrono::milliseconds timeout) {
  const auto end = Clock::now() + timeout;
  while (!pred()) {
    if (Clock::now() > end) return false;
    std::this_thread::sleep_for(5ms);
  }
  return true;
}

// ---- a userspace HID device over /dev/uhid --------------------------------------------

struct UhidSpec {
  std::string name;
  std::string phys;
  std::string uniq;
  std::uint16_t bus = kBusUsb;
  std::uint32_t vendor = 0;
  std::uint32_t product = 0;
  std::uint32_t version = 0x0111;
  Bytes descriptor;
};

// One /dev/uhid file = one kernel HID device. A pump thread answers what the kernel asks
// of a device (GET_REPORT / SET_REPORT from hid-input, e.g. the wheel's resolution
// multiplier; unanswered, each costs a 5 s timeout) and tracks START/OPEN.
class UhidDevice {
 public:
  explicit UhidDevice(const UhidSpec& spec) : fd_(::open("/dev/uhid", O_RDWR | O_CLOEXEC)) {
    if (fd_ < 0) {
      error_ = std::string("open /dev/uhid: ") + std::strerror(errno);
      return;
    }
    pump_ = std::thread([this] { pump(); });
    uhid_event ev{};
    ev.type = UHID_CREATE2;
    auto& c = ev.u.create2;
    std::strncpy(reinterpret_cast<char*>(c.name), spec.name.c_str(), sizeof c.name - 1);
    std::strncpy(reinterpret_cast<char*>(c.phys), spec.phys.c_str(), sizeof c.phys - 1);
    std::strncpy(reinterpret_cast<char*>(c.uniq), spec.uniq.c_str(), sizeof c.uniq - 1);
    if (spec.descriptor.size() > sizeof c.rd_data) {
      error_ = "descriptor too long for UHID_CREATE2";
      return;
    }
    c.rd_size = static_cast<std::uint16_t>(spec.descriptor.size());
    c.bus = spec.bus;
    c.vendor = spec.vendor;
    c.product = spec.product;
    c.version = spec.version;
    c.country = 0;
    std::memcpy(c.rd_data, spec.descriptor.data(), spec.descriptor.size());
    if (!send(ev)) error_ = "UHID_CREATE2: " + lastWriteError();
  }

  ~UhidDevice() {
    if (fd_ < 0) return;
    if (!destroyed_) destroy();
    stop_ = true;
    if (pump_.joinable()) pump_.join();
    ::close(fd_);
  }
  UhidDevice(const UhidDevice&) = delete;
  UhidDevice& operator=(const UhidDevice&) = delete;

  bool ok() const { return error_.empty(); }
  const std::string& error() const { return error_; }
  // The kernel started the device (a HID driver bound): UHID_INPUT2 is accepted from now.
  bool waitStarted(std::chrono::milliseconds timeout) const {
    return waitFor([this] { return started_.load(); }, timeout);
  }
  int opens() const { return opens_.load(); }  // hidraw (or evdev) users, from UHID_OPEN/CLOSE

  // One input report as the device would send it (report ID first where the descriptor
  // uses IDs). False once the device is destroyed (the kernel refuses with EINVAL).
  bool input(std::span<const std::uint8_t> report) {
    uhid_event ev{};
    ev.type = UHID_INPUT2;
    if (report.size() > sizeof ev.u.input2.data) return false;
    ev.u.input2.size = static_cast<std::uint16_t>(report.size());
    std::memcpy(ev.u.input2.data, report.data(), report.size());
    return send(ev);
  }

  // UHID_DESTROY: the kernel removes the HID device (and its hidraw node) at once.
  bool destroy() {
    uhid_event ev{};
    ev.type = UHID_DESTROY;
    destroyed_ = true;
    return send(ev);
  }

  std::uint64_t getReportRequests() const { return get_reports_.load(); }
  std::uint64_t setReportRequests() const { return set_reports_.load(); }

 private:
  bool send(const uhid_event& ev) {
    std::lock_guard lock(write_mutex_);
    for (;;) {
      const ssize_t n = ::write(fd_, &ev, sizeof ev);
      if (n == static_cast<ssize_t>(sizeof ev)) return true;
      if (n < 0 && errno == EINTR) continue;
      write_errno_ = n < 0 ? errno : EIO;
      return false;
    }
  }
  std::string lastWriteError() const { return std::strerror(write_errno_); }

  void pump() {
    while (!stop_) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, 20) <= 0 || !(p.revents & POLLIN)) continue;
      uhid_event ev{};
      if (::read(fd_, &ev, sizeof ev) <= 0) continue;
      switch (ev.type) {
        case UHID_START:
          started_ = true;
          break;
        case UHID_STOP:
          started_ = false;
          break;
        case UHID_OPEN:
          ++opens_;
          break;
        case UHID_CLOSE:
          --opens_;
          break;
        case UHID_GET_REPORT: {
          ++get_reports_;
          uhid_event reply{};
          reply.type = UHID_GET_REPORT_REPLY;
          reply.u.get_report_reply.id = ev.u.get_report.id;
          reply.u.get_report_reply.err = EIO;  // nothing to report: the caller gets -EIO
          reply.u.get_report_reply.size = 0;
          send(reply);
          break;
        }
        case UHID_SET_REPORT: {
          ++set_reports_;
          uhid_event reply{};
          reply.type = UHID_SET_REPORT_REPLY;
          reply.u.set_report_reply.id = ev.u.set_report.id;
          reply.u.set_report_reply.err = 0;  // accepted (the resolution multiplier, say)
          send(reply);
          break;
        }
        default:  // UHID_OUTPUT (LEDs of the RollerMouse's keyboard collection) and others
          break;
      }
    }
  }

  int fd_ = -1;
  std::string error_;
  std::thread pump_;
  std::atomic<bool> stop_{false};
  std::atomic<bool> started_{false};
  std::atomic<int> opens_{0};
  std::atomic<std::uint64_t> get_reports_{0};
  std::atomic<std::uint64_t> set_reports_{0};
  std::mutex write_mutex_;
  int write_errno_ = 0;
  bool destroyed_ = false;
};

// ---- the source on its own thread, as the daemon runs it -------------------------------

struct SourceRun {
  explicit SourceRun(HidSourceConfig config)
      : source(std::move(config)), thread([this] {
          while (auto e = source.next()) {
            std::lock_guard lock(mutex);
            events.push_back(*e);
          }
        }) {}
  ~SourceRun() {
    source.stop();
    thread.join();
  }
  SourceRun(const SourceRun&) = delete;
  SourceRun& operator=(const SourceRun&) = delete;

  std::size_t count() {
    std::lock_guard lock(mutex);
    return events.size();
  }
  std::vector<MirrorInput> snapshot() {
    std::lock_guard lock(mutex);
    return events;
  }
  bool waitEvents(std::size_t n, std::chrono::milliseconds timeout) {
    return waitFor([&] { return count() >= n; }, timeout);
  }
  bool waitReports(std::uint64_t n, std::chrono::milliseconds timeout) {
    return waitFor([&] { return source.counters().reports >= n; }, timeout);
  }
  bool waitState(DeviceState s, std::chrono::milliseconds timeout) {
    return waitFor([&] { return source.status().state == s; }, timeout);
  }

  HidMirrorSource source;
  std::mutex mutex;
  std::vector<MirrorInput> events;
  std::thread thread;  // last: starts once the members above exist
};

HidSourceConfig configFor(const std::string& selector) {
  HidSourceConfig c;
  c.selector = HidSelector::parse(selector);
  c.read_timeout_ms = 20;
  c.reconnect_backoff = {20ms, 200ms};  // a re-created device is found within ~0.2 s
  return c;
}

std::string describe(const HidMirrorSource& s) {
  const auto c = s.counters();
  const DeviceStatus d = s.status();
  return std::string("state ") + std::string(toString(d.state)) + ", reports " + std::to_string(c.reports) +
         " (decoded " + std::to_string(c.decoded_reports) + ", short " + std::to_string(c.short_reports) +
         ", oversized " + std::to_string(c.oversized_reports) + "), events " + std::to_string(c.events) + ", opens " +
         std::to_string(d.opens) + ", reopens " + std::to_string(d.reopens) + ", losses " + std::to_string(d.losses) +
         ", reason: '" + d.reason + "', last error: '" + d.last_error + "'";
}

// RollerMouse report 1: 8 buttons, X/Y 16 bit, wheel 8 bit, consumer 0xFF00, 8 vendor bytes.
Bytes rollerReport(std::uint8_t buttons, std::int16_t x = 0, std::int16_t y = 0, std::int8_t wheel = 0) {
  Bytes b(16, 0);
  b[0] = 0x01;
  b[1] = buttons;
  b[2] = static_cast<std::uint8_t>(x & 0xFF);
  b[3] = static_cast<std::uint8_t>((x >> 8) & 0xFF);
  b[4] = static_cast<std::uint8_t>(y & 0xFF);
  b[5] = static_cast<std::uint8_t>((y >> 8) & 0xFF);
  b[6] = static_cast<std::uint8_t>(wheel);
  b[9] = 0x01;  // the vendor bytes as the real device sends them
  b[10] = 0x80;
  return b;
}

UhidSpec rollerMouseSpec(const HidRecordedDevice& dev) {
  UhidSpec s;
  s.name = dev.name;  // "Contour Design Contour RollerMouse Red"
  s.phys = "usb-0000:00:14.0-2/input0";
  s.bus = static_cast<std::uint16_t>(dev.bus);  // I: 3 = USB
  s.vendor = dev.vendor_id;
  s.product = dev.product_id;
  s.descriptor = dev.descriptor;
  return s;
}

// The HIL VM's /init sets CARMD_HIL_GUEST; anywhere else there is no /dev/uhid to use.
class HilHid : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!std::getenv("CARMD_HIL_GUEST"))
      GTEST_SKIP() << "not inside the carmd HIL VM (CARMD_HIL_GUEST unset): `ctest -L '^hil$'` boots it "
                      "(tests/vm/run-hil.sh) and runs these there";
    if (::access("/dev/uhid", R_OK | W_OK) != 0)
      GTEST_SKIP() << "/dev/uhid is missing or not writable (" << std::strerror(errno)
                   << "): the uhid module did not load (tests/vm/guest-modules.txt)";
  }

  // A started uhid device, or a fatal failure naming why.
  std::unique_ptr<UhidDevice> makeDevice(const UhidSpec& spec) {
    auto dev = std::make_unique<UhidDevice>(spec);
    if (!dev->ok()) {
      ADD_FAILURE() << spec.name << ": " << dev->error();
      return nullptr;
    }
    if (!dev->waitStarted(10s)) {
      ADD_FAILURE() << spec.name << ": no UHID_START within 10 s (no HID driver bound: hid_generic loaded?)";
      return nullptr;
    }
    return dev;
  }
};

}  // namespace

// The hid-recorder capture's six E: reports, replayed with their timestamps: the same two
// left-click press edges the unit tests find (RollerMouseCaptureMapsToPlausibleMirrorInput)
// come out of the real hidraw node as SnapAlign when the left button is mapped to it.
TEST_F(HilHid, RollerMouseRecordingReplaysThroughHidrawWithItsTiming) {
  const HidRecording rec = readHidRecording(kRollerMouse);
  ASSERT_EQ(rec.devices.size(), 1u);
  const HidRecordedDevice& dev = rec.devices[0];
  ASSERT_EQ(dev.events.size(), 6u);
  auto uhid = makeDevice(rollerMouseSpec(dev));
  ASSERT_TRUE(uhid);

  const auto descriptor = HidReportDescriptor::parse(dev.descriptor);
  HidSourceConfig config = configFor("0b33:1004");
  HidMirrorMapping snap_on_left = defaultHidMirrorMapping(HidDeviceClass::Mouse, &descriptor);
  snap_on_left.snap_align_button = 1;
  config.mapping = snap_on_left;
  SourceRun run(config);
  ASSERT_TRUE(run.waitState(DeviceState::Running, 10s)) << describe(run.source);

  // What hidapi enumerated and the kernel gives back for the node.
  const auto info = run.source.device();
  ASSERT_TRUE(info);
  EXPECT_EQ(info->vendor_id, 0x0B33);
  EXPECT_EQ(info->product_id, 0x1004);
  EXPECT_EQ(info->product, dev.name);
  EXPECT_EQ(info->path.rfind("/dev/hidraw", 0), 0u) << info->path;
  EXPECT_EQ(info->usage_page, 0x0001);
  EXPECT_EQ(info->usage, 0x0002) << "of Mouse, Keyboard and Consumer Control the Mouse collection is chosen";
  EXPECT_EQ(readHidrawReportDescriptor(info->path), dev.descriptor) << "the kernel returns the descriptor as given";
  EXPECT_EQ(readHidrawName(info->path), dev.name);
  EXPECT_EQ(run.source.deviceClass(), HidDeviceClass::Mouse);
  EXPECT_GE(uhid->opens(), 1) << "hidraw open reaches the device as UHID_OPEN";

  // Replay with the recorded timing (the first E: at t = 0).
  const auto t0 = Clock::now();
  for (const auto& e : dev.events) {
    std::this_thread::sleep_until(t0 + std::chrono::microseconds(static_cast<long long>(e.t_s * 1e6)));
    ASSERT_TRUE(uhid->input(e.bytes)) << "UHID_INPUT2 of line " << e.line;
  }
  ASSERT_TRUE(run.waitReports(6, 5s)) << describe(run.source);
  ASSERT_TRUE(run.waitEvents(2, 2s)) << describe(run.source);
  std::this_thread::sleep_for(100ms);  // nothing more may come
  const auto events = run.snapshot();
  ASSERT_EQ(events.size(), 2u) << describe(run.source);
  EXPECT_EQ(events[0].action, MirrorAction::SnapAlign);
  EXPECT_EQ(events[1].action, MirrorAction::SnapAlign);
  // Press edges at 3.905 and 11.843 ms: read-time stamps keep their order and roughly the
  // gap (emulation adds jitter, never reorders).
  const TimeNs gap = events[1].t_ns - events[0].t_ns;
  EXPECT_GT(gap, 0);
  EXPECT_LT(gap, 500 * kNsPerMs);
  const auto c = run.source.counters();
  EXPECT_EQ(c.reports, 6u);
  EXPECT_EQ(c.decoded_reports, 6u);
  EXPECT_EQ(c.short_reports + c.oversized_reports + c.unknown_id_reports, 0u);
  EXPECT_EQ(c.events, 2u);
  EXPECT_EQ(run.source.status().opens, 1u);
  EXPECT_EQ(run.source.status().reopens, 0u);
  EXPECT_EQ(run.source.status().losses, 0u);
}

// Synthetic reports on the RollerMouse, default mouse mapping: a left drag orbits with the
// configured gain (right = +azimuth, away from the user = +elevation), release stops it,
// middle snaps, the wheel changes the distance. An oversized report reaches hidraw as sent
// and is refused (counted); a short one is dropped by the HID core of Debian's 6.1 kernel
// before hidraw (seen in this rig); if a kernel hands it on, it must be counted short. Neither
// moves anything.
TEST_F(HilHid, RollerMouseDragOrbitsWithTheConfiguredSignAndGain) {
  const HidRecording rec = readHidRecording(kRollerMouse);
  const HidRecordedDevice& dev = rec.devices.at(0);
  auto uhid = makeDevice(rollerMouseSpec(dev));
  ASSERT_TRUE(uhid);
  SourceRun run(configFor("0b33:1004"));  // no mapping override: the class default
  ASSERT_TRUE(run.waitState(DeviceState::Running, 10s)) << describe(run.source);
  const auto descriptor = HidReportDescriptor::parse(dev.descriptor);
  const HidMirrorMapping mapping = defaultHidMirrorMapping(HidDeviceClass::Mouse, &descriptor);
  ASSERT_EQ(mapping.orbit_button, 1);
  ASSERT_EQ(mapping.snap_align_button, 3);

  ASSERT_TRUE(uhid->input(rollerReport(0x01)));  // left down, no motion: nothing
  for (int k = 0; k < 10; ++k) {
    ASSERT_TRUE(uhid->input(rollerReport(0x01, 12, -3)));
    std::this_thread::sleep_for(8ms);
  }
  ASSERT_TRUE(uhid->input(rollerReport(0x00, 12, -3)));  // released: motion does nothing
  ASSERT_TRUE(uhid->input(rollerReport(0x04)));          // middle: snap
  ASSERT_TRUE(uhid->input(rollerReport(0x00, 0, 0, 1)));  // one wheel detent away
  Bytes short_report = rollerReport(0x01, 50, 50);
  short_report.resize(8);
  ASSERT_TRUE(uhid->input(short_report));
  Bytes oversized = rollerReport(0x01, 50, 50);
  oversized.push_back(0);
  ASSERT_TRUE(uhid->input(oversized));
  // In order: once the oversized one is in, the short one was dealt with.
  ASSERT_TRUE(waitFor([&] { return run.source.counters().oversized_reports >= 1; }, 5s)) << describe(run.source);
  ASSERT_TRUE(run.waitEvents(12, 2s)) << describe(run.source);
  std::this_thread::sleep_for(100ms);

  const auto events = run.snapshot();
  ASSERT_EQ(events.size(), 12u) << describe(run.source);
  double azimuth = 0.0, elevation = 0.0;
  for (int k = 0; k < 10; ++k) {
    ASSERT_EQ(events[k].action, MirrorAction::Orbit) << k;
    EXPECT_DOUBLE_EQ(events[k].a, 12 * mapping.orbit_deg_per_count);
    EXPECT_DOUBLE_EQ(events[k].b, 3 * mapping.orbit_deg_per_count) << "pushing away (Y < 0) raises the mirror";
    if (k > 0) {
      EXPECT_GE(events[k].t_ns, events[k - 1].t_ns);
    }
    azimuth += events[k].a;
    elevation += events[k].b;
  }
  EXPECT_NEAR(azimuth, 120 * mapping.orbit_deg_per_count, 1e-9);
  EXPECT_NEAR(elevation, 30 * mapping.orbit_deg_per_count, 1e-9);
  EXPECT_EQ(events[10].action, MirrorAction::SnapAlign);
  EXPECT_EQ(events[11].action, MirrorAction::Distance);
  EXPECT_DOUBLE_EQ(events[11].a, mapping.distance_mm_per_step / mapping.wheel_counts_per_detent);
  const auto c = run.source.counters();
  EXPECT_EQ(c.reports - c.short_reports, 15u);
  EXPECT_LE(c.short_reports, 1u);
  EXPECT_EQ(c.decoded_reports, 14u);
  EXPECT_EQ(c.oversized_reports, 1u) << "a 17-byte report 1 reaches hidraw as 17 bytes";
  EXPECT_EQ(c.events, 12u);
  std::printf("[ info ] an 8-byte report 1 %s\n",
              c.short_reports ? "reached hidraw and was counted short" : "was dropped by the kernel before hidraw");
}

// Hot-plug on the real stack: reports stream at ~100 Hz while the uhid device is
// destroyed (the hidraw node goes away under the open hid_device): the source goes Lost,
// keeps looking while there is no device, finds the re-created one (a new UHID_CREATE2 on a
// new /dev/uhid file, possibly a new hidraw number) and events flow again.
TEST_F(HilHid, RollerMouseDestroyedMidStreamIsLostThenReconnects) {
  const HidRecording rec = readHidRecording(kRollerMouse);
  const UhidSpec spec = rollerMouseSpec(rec.devices.at(0));
  auto first = makeDevice(spec);
  ASSERT_TRUE(first);
  SourceRun run(configFor("0b33:1004"));
  ASSERT_TRUE(run.waitState(DeviceState::Running, 10s)) << describe(run.source);
  const std::string first_path = run.source.device()->path;

  std::mutex device_mutex;
  UhidDevice* current = first.get();
  std::atomic<bool> streaming{true};
  std::atomic<std::uint64_t> refused{0};
  std::thread streamer([&] {
    // Left held, 4 counts right per report: every report after the press orbits.
    while (streaming) {
      {
        std::lock_guard lock(device_mutex);
        if (!current || !current->input(rollerReport(0x01, 4, 0))) ++refused;
      }
      std::this_thread::sleep_for(10ms);
    }
  });
  struct Join {
    std::atomic<bool>& flag;
    std::thread& t;
    ~Join() {
      flag = false;
      if (t.joinable()) t.join();
    }
  } join{streaming, streamer};

  ASSERT_TRUE(run.waitEvents(5, 10s)) << describe(run.source);
  // Mid-stream: the device goes away.
  {
    std::lock_guard lock(device_mutex);
    ASSERT_TRUE(first->destroy());
  }
  ASSERT_TRUE(run.waitState(DeviceState::Lost, 5s)) << describe(run.source);
  EXPECT_NE(run.source.status().reason.find("lost"), std::string::npos) << run.source.status().reason;
  EXPECT_EQ(run.source.status().losses, 1u);
  const std::size_t events_at_loss = run.count();
  // Nothing to find meanwhile: the source stays Lost, nothing comes out.
  std::this_thread::sleep_for(400ms);
  EXPECT_EQ(run.source.status().state, DeviceState::Lost) << describe(run.source);
  EXPECT_EQ(run.source.status().reopens, 0u);
  EXPECT_GT(refused.load(), 0u) << "the streamer kept writing into the destroyed device";
  EXPECT_LE(run.count(), events_at_loss + 1);

  // Plugged back in.
  auto second = makeDevice(spec);
  ASSERT_TRUE(second);
  {
    std::lock_guard lock(device_mutex);
    current = second.get();
  }
  ASSERT_TRUE(run.waitState(DeviceState::Running, 10s)) << describe(run.source);
  const std::size_t events_at_reconnect = run.count();
  ASSERT_TRUE(run.waitEvents(events_at_reconnect + 5, 10s)) << describe(run.source);
  streaming = false;
  streamer.join();

  const auto c = run.source.counters();
  const DeviceStatus d = run.source.status();
  EXPECT_EQ(d.opens, 2u);
  EXPECT_EQ(d.reopens, 1u);
  EXPECT_EQ(d.losses, 1u);
  EXPECT_EQ(c.descriptor_errors, 0u);
  EXPECT_TRUE(d.reason.empty()) << d.reason;
  const auto info = run.source.device();
  ASSERT_TRUE(info);
  EXPECT_EQ(info->vendor_id, 0x0B33);
  EXPECT_EQ(info->path.rfind("/dev/hidraw", 0), 0u) << info->path << " (was " << first_path << ")";
  for (const auto& e : run.snapshot()) {
    ASSERT_EQ(e.action, MirrorAction::Orbit);
    EXPECT_DOUBLE_EQ(e.a, 4 * 0.25);
    EXPECT_DOUBLE_EQ(e.b, 0.0);
  }
  {
    std::lock_guard lock(device_mutex);
    current = nullptr;
  }
}

// The MS Nano Transceiver v2 descriptor (mouse + consumer collections, report IDs, a
// Resolution Multiplier feature): hidapi lists both collections, the source opens the
// node for the mouse, the product name makes it a wireless receiver, and its high-
// resolution wheel counts 16 per detent.
TEST_F(HilHid, WirelessReceiverWithReportIdsDecodesAndMaps) {
  UhidSpec spec;
  spec.name = "Microsoft Nano Transceiver v2.0";
  spec.phys = "usb-0000:00:14.0-3/input1";
  spec.vendor = 0x045E;
  spec.product = 0x0745;
  spec.descriptor = readBytes(kNano);
  auto uhid = makeDevice(spec);
  ASSERT_TRUE(uhid);
  SourceRun run(configFor("045e:0745"));
  ASSERT_TRUE(run.waitState(DeviceState::Running, 10s)) << describe(run.source);
  EXPECT_EQ(run.source.deviceClass(), HidDeviceClass::WirelessReceiver);
  const auto info = run.source.device();
  ASSERT_TRUE(info);
  EXPECT_EQ(info->usage_page, 0x0001);
  EXPECT_EQ(info->usage, 0x0002);
  EXPECT_EQ(readHidrawReportDescriptor(info->path), spec.descriptor);
  const auto descriptor = HidReportDescriptor::parse(spec.descriptor);
  const HidMirrorMapping mapping = defaultHidMirrorMapping(HidDeviceClass::WirelessReceiver, &descriptor);
  ASSERT_EQ(mapping.wheel_counts_per_detent, 16.0);

  // Report 0x1A: buttons, X/Y 16 bit, wheel 16 bit, pan 16 bit.
  auto mouse = [](std::uint8_t buttons, std::int16_t x, std::int16_t y, std::int16_t wheel) {
    return Bytes{0x1A,
                 buttons,
                 static_cast<std::uint8_t>(x & 0xFF),
                 static_cast<std::uint8_t>((x >> 8) & 0xFF),
                 static_cast<std::uint8_t>(y & 0xFF),
                 static_cast<std::uint8_t>((y >> 8) & 0xFF),
                 static_cast<std::uint8_t>(wheel & 0xFF),
                 static_cast<std::uint8_t>((wheel >> 8) & 0xFF),
                 0x00,
                 0x00};
  };
  ASSERT_TRUE(uhid->input(mouse(0x01, -300, 8, 0)));  // left drag: left, towards the user
  ASSERT_TRUE(uhid->input(mouse(0x00, 0, 0, 16)));    // released; one detent of the hi-res wheel
  ASSERT_TRUE(uhid->input(Bytes{0x16, 0xE9, 0x00, 0x00, 0x00}));  // consumer: Volume Increment
  ASSERT_TRUE(uhid->input(mouse(0x04, 0, 0, 0)));                 // middle: snap
  ASSERT_TRUE(run.waitReports(4, 5s)) << describe(run.source);
  ASSERT_TRUE(run.waitEvents(3, 2s)) << describe(run.source);
  std::this_thread::sleep_for(100ms);
  const auto events = run.snapshot();
  ASSERT_EQ(events.size(), 3u) << describe(run.source);
  EXPECT_EQ(events[0].action, MirrorAction::Orbit);
  EXPECT_DOUBLE_EQ(events[0].a, -300 * mapping.orbit_deg_per_count);
  EXPECT_DOUBLE_EQ(events[0].b, -8 * mapping.orbit_deg_per_count);
  EXPECT_EQ(events[1].action, MirrorAction::Distance);
  EXPECT_DOUBLE_EQ(events[1].a, mapping.distance_mm_per_step);
  EXPECT_EQ(events[2].action, MirrorAction::SnapAlign);
  const auto c = run.source.counters();
  EXPECT_EQ(c.reports, 4u);
  EXPECT_EQ(c.decoded_reports, 4u) << "the consumer report decodes too (and moves nothing)";
  EXPECT_EQ(c.unknown_id_reports, 0u);
}

// The MS IntelliEye wired mouse: no report IDs, so hidraw hands out bare 4-byte reports.
// Right drag tilts, the wheel changes the distance.
TEST_F(HilHid, WiredMouseWithoutReportIdsTiltsAndZooms) {
  UhidSpec spec;
  spec.name = "Microsoft Microsoft 3-Button Mouse with IntelliEye(TM)";
  spec.phys = "usb-0000:00:14.0-4/input0";
  spec.vendor = 0x045E;
  spec.product = 0x0040;
  spec.descriptor = readBytes(kIntelliEye);
  auto uhid = makeDevice(spec);
  ASSERT_TRUE(uhid);
  SourceRun run(configFor("045e:0040"));
  ASSERT_TRUE(run.waitState(DeviceState::Running, 10s)) << describe(run.source);
  EXPECT_EQ(run.source.deviceClass(), HidDeviceClass::Mouse);
  const auto descriptor = HidReportDescriptor::parse(spec.descriptor);
  const HidMirrorMapping mapping = defaultHidMirrorMapping(HidDeviceClass::Mouse, &descriptor);
  ASSERT_EQ(mapping.adjust_button, 2);

  ASSERT_TRUE(uhid->input(Bytes{0x02, 0xFB, 0x02, 0x00}));  // right held, X -5, Y +2
  ASSERT_TRUE(uhid->input(Bytes{0x00, 0x00, 0x00, 0xFF}));  // released, wheel -1
  ASSERT_TRUE(run.waitEvents(2, 5s)) << describe(run.source);
  std::this_thread::sleep_for(100ms);
  const auto events = run.snapshot();
  ASSERT_EQ(events.size(), 2u) << describe(run.source);
  EXPECT_EQ(events[0].action, MirrorAction::Tilt);
  EXPECT_DOUBLE_EQ(events[0].a, -5 * mapping.tilt_deg_per_count);
  EXPECT_DOUBLE_EQ(events[0].b, -2 * mapping.tilt_deg_per_count);
  EXPECT_EQ(events[1].action, MirrorAction::Distance);
  EXPECT_DOUBLE_EQ(events[1].a, -mapping.distance_mm_per_step);
  EXPECT_EQ(run.source.counters().decoded_reports, 2u);
}
