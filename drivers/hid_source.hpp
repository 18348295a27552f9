#pragma once
// The mirror controller on a real HID device (mouse, wireless receiver, jog/shuttle,
// SpaceMouse) read through hidapi's hidraw backend. The report descriptor comes from the
// hidraw node itself (Debian 12's hidapi 0.13 has no hid_get_report_descriptor), so any
// device is decoded by its own layout. Hot-plug: a read error or a vanished device makes
// the source Lost; it re-enumerates with backoff until a device matching the same
// selector is back and re-reads its descriptor. The mirror pose lives in MirrorController,
// so it simply holds meanwhile.
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "core/device_status.hpp"
#include "core/mirror_controller.hpp"
#include "core/source.hpp"
#include "drivers/hid_descriptor.hpp"
#include "drivers/hid_device_info.hpp"
#include "drivers/hid_mapping.hpp"

namespace carmd::drivers {

// Which device to use. Empty criteria match anything; all given criteria must match.
struct HidSelector {
  std::optional<std::uint16_t> vendor_id;
  std::optional<std::uint16_t> product_id;
  std::optional<std::uint16_t> usage_page;
  std::optional<std::uint16_t> usage;
  std::string path;  // exact node, e.g. /dev/hidraw3 (it may name another device after a replug)

  bool matches(const HidDeviceInfo& info) const;
  std::string describe() const;  // "045e:0040", "usage 0001:0002", "/dev/hidraw3", "any"
  // "VID:PID" (hex), "VID:PID@UP:U", "usage=UP:U", "/dev/hidrawN", "any"; throws
  // std::invalid_argument naming what it could not read.
  static HidSelector parse(const std::string& text);
};

// The device to open among an enumeration: the matching entries, and among those with no
// usage criterion the one whose usage is one carmd can drive (Mouse, Pointer, Joystick,
// Multi-axis Controller, Consumer Control, in that order), then the lowest path. One entry
// per path: the caller opens a path, not a collection.
std::optional<HidDeviceInfo> selectHidDevice(const std::vector<HidDeviceInfo>& devices, const HidSelector& selector);

// Problems reaching a device node (open, ioctl, sysfs): the message names the path.
// hidapi's wide strings (product, manufacturer, errors) as ASCII: others become '?'.
std::string narrowHidString(const wchar_t* w);

class HidDeviceError : public InputError {
 public:
  explicit HidDeviceError(const std::string& what) : InputError(what, "hid") {}
};

// The report descriptor of a hidraw node: HIDIOCGRDESCSIZE/HIDIOCGRDESC on the node, or
// else <sysfs_root>/hidrawN/device/report_descriptor. Throws HidDeviceError naming the path
// and why each way failed.
std::vector<std::uint8_t> readHidrawReportDescriptor(const std::string& device_path,
                                                     const std::string& sysfs_root = "/sys/class/hidraw");
// The kernel's name of a hidraw node (HIDIOCGRAWNAME); empty where it cannot be read.
std::string readHidrawName(const std::string& device_path);

// An open device. Only the source's reading thread uses it.
class HidConnection {
 public:
  virtual ~HidConnection() = default;
  // Bytes read (> 0), 0 when the timeout passed, < 0 on an error (device gone).
  virtual int read(std::span<std::uint8_t> buffer, int timeout_ms) = 0;
  virtual std::string lastError() const = 0;
};

// What the source needs from the system; the hidapi implementation is makeHidapiBackend(),
// tests give their own.
class HidBackend {
 public:
  virtual ~HidBackend() = default;
  virtual std::vector<HidDeviceInfo> enumerate() = 0;
  // Throws HidDeviceError.
  virtual std::vector<std::uint8_t> reportDescriptor(const std::string& path) = 0;
  // Null on failure, with the reason in `error`.
  virtual std::unique_ptr<HidConnection> open(const std::string& path, std::string& error) = 0;
};
std::unique_ptr<HidBackend> makeHidapiBackend();

struct HidSourceConfig {
  HidSelector selector;
  // Overrides the class's defaults (defaultHidMirrorMapping of the classified device).
  std::optional<HidMirrorMapping> mapping;
  int read_timeout_ms = 50;  // bounds how long stop() waits for a blocked read (at least 1)
  BackoffOptions reconnect_backoff;  // between enumerations while no device is open
  // Reports longer than the descriptor says are refused (and counted) by default; true
  // decodes their first bytes as the kernel does.
  bool accept_oversized_reports = false;
};

// Connects, reconnects and read errors (losses) are the device's (DeviceStatus).
struct HidSourceCounters {
  std::uint64_t reports = 0;  // read from the device
  std::uint64_t decoded_reports = 0;
  std::uint64_t short_reports = 0;
  std::uint64_t oversized_reports = 0;  // refused, or decoded with accept_oversized_reports
  std::uint64_t unknown_id_reports = 0;
  std::uint64_t events = 0;      // MirrorInput handed out
  std::uint64_t descriptor_errors = 0;  // descriptors that could not be read or parsed
  std::string last_report_problem;      // why the newest report that did not decode did not
};

class HidMirrorSource final : public Source<MirrorInput> {
 public:
  explicit HidMirrorSource(HidSourceConfig config, std::unique_ptr<HidBackend> backend = makeHidapiBackend());
  ~HidMirrorSource() override;
  HidMirrorSource(const HidMirrorSource&) = delete;
  HidMirrorSource& operator=(const HidMirrorSource&) = delete;

  std::string name() const override;
  // Blocks until the device produces mirror input; only stop() ends the stream.
  std::optional<MirrorInput> next() override;
  void stop() override;

  // Thread-safe snapshots. status(): Opening (no device yet: enumerating with backoff;
  // the reason says why the last try failed), Running (reading reports), Lost (the
  // device went away: enumerating with backoff until it is back), Stopped.
  DeviceStatus status() const { return status_.snapshot(); }
  HidSourceCounters counters() const;
  std::optional<HidDeviceInfo> device() const;        // the device open now or last
  std::optional<HidDeviceClass> deviceClass() const;  // of that device

 private:
  bool connect();      // reading thread: enumerate, read the descriptor, open
  void waitBackoff();  // reading thread: sleeps, returns early on stop()
  void handleReport(std::span<const std::uint8_t> bytes, TimeNs t_ns);
  void connectFailed(std::string problem);

  HidSourceConfig config_;
  std::unique_ptr<HidBackend> backend_;
  // Reading thread only.
  std::unique_ptr<HidConnection> connection_;
  std::optional<HidReportDescriptor> descriptor_;
  std::optional<HidMirrorMapper> mapper_;
  std::vector<MirrorInput> pending_;
  std::size_t pending_next_ = 0;
  std::vector<std::uint8_t> buffer_;
  Backoff backoff_;
  std::string loss_reason_;  // why the open device was lost, until it is back

  std::atomic<bool> stop_{false};
  DeviceStatusCell status_;
  mutable std::mutex mutex_;  // guards the members below and the stop wait
  std::condition_variable stop_cv_;
  HidSourceCounters counters_;
  std::optional<HidDeviceInfo> device_;
  std::optional<HidDeviceClass> device_class_;
};

}  // namespace carmd::drivers
