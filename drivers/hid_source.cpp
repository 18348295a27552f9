#include "drivers/hid_source.hpp"

#include <fcntl.h>
#include <hidapi/hidapi.h>
#include <linux/hidraw.h>
#include <sys/ioctl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "core/time.hpp"

namespace carmd::drivers {

std::string narrowHidString(const wchar_t* w) {
  if (!w) return {};
  std::string out;
  for (; *w; ++w) out.push_back(*w < 128 ? static_cast<char>(*w) : '?');
  return out;
}

std::vector<HidDeviceInfo> enumerateHidDevices() {
  std::vector<HidDeviceInfo> out;
  hid_device_info* all = hid_enumerate(0, 0);
  for (const hid_device_info* d = all; d; d = d->next) {
    out.push_back({d->path ? d->path : "", d->vendor_id, d->product_id, d->usage_page, d->usage, d->interface_number,
                   narrowHidString(d->manufacturer_string), narrowHidString(d->product_string),
                   narrowHidString(d->serial_number)});
  }
  hid_free_enumeration(all);
  return out;
}

namespace {


std::string hex4(std::uint16_t v) {
  char buf[8];
  std::snprintf(buf, sizeof buf, "%04x", v);
  return buf;
}

std::uint16_t parseHex16(const std::string& text, const std::string& whole) {
  if (text.empty() || text.size() > 4 || text.find_first_not_of("0123456789abcdefABCDEF") != std::string::npos)
    throw std::invalid_argument("HID selector '" + whole + "': '" + text + "' is not a 16-bit hex number");
  return static_cast<std::uint16_t>(std::stoul(text, nullptr, 16));
}

void parsePair(const std::string& text, const std::string& whole, std::optional<std::uint16_t>& a,
               std::optional<std::uint16_t>& b) {
  const auto colon = text.find(':');
  if (colon == std::string::npos)
    throw std::invalid_argument("HID selector '" + whole + "': expected XXXX:YYYY in '" + text + "'");
  a = parseHex16(text.substr(0, colon), whole);
  b = parseHex16(text.substr(colon + 1), whole);
}

// Usages carmd can drive, best first.
int usageRank(const HidDeviceInfo& d) {
  const std::uint32_t u = hidUsage(d.usage_page, d.usage);
  const std::uint32_t ranked[] = {hid_usage::kMouse, hid_usage::kPointer, hid_usage::kMultiAxisController,
                                  hid_usage::kJoystick, hid_usage::kConsumerControl};
  for (std::size_t k = 0; k < std::size(ranked); ++k)
    if (ranked[k] == u) return static_cast<int>(k);
  return static_cast<int>(std::size(ranked));
}

// /dev/hidraw2 before /dev/hidraw10.
bool pathLess(const std::string& a, const std::string& b) { return a.size() != b.size() ? a.size() < b.size() : a < b; }

class HidapiConnection final : public HidConnection {
 public:
  explicit HidapiConnection(hid_device* device) : device_(device) {}
  ~HidapiConnection() override { hid_close(device_); }
  HidapiConnection(const HidapiConnection&) = delete;
  HidapiConnection& operator=(const HidapiConnection&) = delete;

  int read(std::span<std::uint8_t> buffer, int timeout_ms) override {
    return hid_read_timeout(device_, buffer.data(), buffer.size(), timeout_ms);
  }
  std::string lastError() const override {
    const std::string e = narrowHidString(hid_error(device_));
    return e.empty() ? "unknown hidapi error" : e;
  }

 private:
  hid_device* device_;
};

class HidapiBackend final : public HidBackend {
 public:
  HidapiBackend() : initialised_(hid_init() == 0) {}

  std::vector<HidDeviceInfo> enumerate() override {
    if (!initialised_) return {};
    return enumerateHidDevices();
  }

  std::vector<std::uint8_t> reportDescriptor(const std::string& path) override {
    return readHidrawReportDescriptor(path);
  }

  std::unique_ptr<HidConnection> open(const std::string& path, std::string& error) override {
    if (!initialised_) {
      error = "hid_init failed";
      return nullptr;
    }
    hid_device* device = hid_open_path(path.c_str());
    if (!device) {
      error = narrowHidString(hid_error(nullptr));
      if (error.empty()) error = std::strerror(errno);
      return nullptr;
    }
    return std::make_unique<HidapiConnection>(device);
  }

 private:
  bool initialised_;
};

}  // namespace

// ---- selection ----------------------------------------------------------------------

bool HidSelector::matches(const HidDeviceInfo& d) const {
  if (!path.empty() && d.path != path) return false;
  if (vendor_id && d.vendor_id != *vendor_id) return false;
  if (product_id && d.product_id != *product_id) return false;
  if (usage_page && d.usage_page != *usage_page) return false;
  if (usage && d.usage != *usage) return false;
  return true;
}

std::string HidSelector::describe() const {
  std::string out;
  if (!path.empty()) out = path;
  if (vendor_id || product_id) {
    if (!out.empty()) out += " ";
    out += (vendor_id ? hex4(*vendor_id) : "*") + ":" + (product_id ? hex4(*product_id) : "*");
  }
  if (usage_page || usage) {
    if (!out.empty()) out += " ";
    out += "usage " + (usage_page ? hex4(*usage_page) : "*") + ":" + (usage ? hex4(*usage) : "*");
  }
  return out.empty() ? "any" : out;
}

HidSelector HidSelector::parse(const std::string& text) {
  HidSelector s;
  if (text.empty() || text == "any") return s;
  if (text[0] == '/') {
    s.path = text;
    return s;
  }
  if (text.rfind("usage=", 0) == 0) {
    parsePair(text.substr(6), text, s.usage_page, s.usage);
    return s;
  }
  const auto at = text.find('@');
  parsePair(text.substr(0, at), text, s.vendor_id, s.product_id);
  if (at != std::string::npos) parsePair(text.substr(at + 1), text, s.usage_page, s.usage);
  return s;
}

std::optional<HidDeviceInfo> selectHidDevice(const std::vector<HidDeviceInfo>& devices, const HidSelector& selector) {
  std::optional<HidDeviceInfo> best;
  const bool rank_by_usage = !selector.usage_page && !selector.usage;
  for (const auto& d : devices) {
    if (d.path.empty() || !selector.matches(d)) continue;
    if (!best) {
      best = d;
      continue;
    }
    const int rd = rank_by_usage ? usageRank(d) : 0;
    const int rb = rank_by_usage ? usageRank(*best) : 0;
    if (rd < rb || (rd == rb && pathLess(d.path, best->path))) best = d;
  }
  return best;
}

// ---- hidraw ----------------------------------------------------------------------------

std::vector<std::uint8_t> readHidrawReportDescriptor(const std::string& device_path, const std::string& sysfs_root) {
  std::string ioctl_problem;
  const int fd = ::open(device_path.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) {
    ioctl_problem = std::string("open: ") + std::strerror(errno);
  } else {
    int size = 0;
    if (::ioctl(fd, HIDIOCGRDESCSIZE, &size) != 0) {
      ioctl_problem = std::string("HIDIOCGRDESCSIZE: ") + std::strerror(errno);
    } else if (size <= 0 || size > HID_MAX_DESCRIPTOR_SIZE) {
      ioctl_problem = "HIDIOCGRDESCSIZE gave " + std::to_string(size) + " bytes";
    } else {
      hidraw_report_descriptor rd{};
      rd.size = static_cast<__u32>(size);
      if (::ioctl(fd, HIDIOCGRDESC, &rd) == 0) {
        ::close(fd);
        return std::vector<std::uint8_t>(rd.value, rd.value + size);
      }
      ioctl_problem = std::string("HIDIOCGRDESC: ") + std::strerror(errno);
    }
    ::close(fd);
  }
  // sysfs knows the node by its kernel name; a udev symlink (/dev/carm-mouse) resolves to it.
  std::error_code ec;
  const std::filesystem::path real = std::filesystem::weakly_canonical(device_path, ec);
  const std::string node = (ec ? std::filesystem::path(device_path) : real).filename().string();
  const std::string sysfs = sysfs_root + "/" + node + "/device/report_descriptor";
  std::string sysfs_problem;
  if (std::ifstream in{sysfs, std::ios::binary}) {
    std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (!bytes.empty()) return bytes;
    sysfs_problem = "empty";
  } else {
    sysfs_problem = "cannot be read";
  }
  throw HidDeviceError(device_path + ": no report descriptor (" + ioctl_problem + "; " + sysfs + ": " + sysfs_problem +
                       ")");
}

std::string readHidrawName(const std::string& device_path) {
  const int fd = ::open(device_path.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) return {};
  char name[256] = {};
  const int n = ::ioctl(fd, HIDIOCGRAWNAME(sizeof name - 1), name);
  ::close(fd);
  return n > 0 ? std::string(name, strnlen(name, sizeof name)) : std::string();
}

std::unique_ptr<HidBackend> makeHidapiBackend() { return std::make_unique<HidapiBackend>(); }

// ---- the source --------------------------------------------------------------------------

HidMirrorSource::HidMirrorSource(HidSourceConfig config, std::unique_ptr<HidBackend> backend)
    : config_(std::move(config)),
      backend_(std::move(backend)),
      backoff_(config_.reconnect_backoff),
      status_(config_.selector.describe()) {
  if (!backend_) throw std::invalid_argument("HidMirrorSource: no HID backend");
  // One byte more than the longest report there can be, so an oversized one shows as such.
  buffer_.resize(kHidMaxReportBytes + 1);
  // A zero timeout would make hid_read_timeout() poll and the reading thread spin.
  config_.read_timeout_ms = std::max(config_.read_timeout_ms, 1);
}

HidMirrorSource::~HidMirrorSource() = default;

std::string HidMirrorSource::name() const { return "hid-mirror " + config_.selector.describe(); }

void HidMirrorSource::stop() {
  stop_ = true;
  status_.set(DeviceState::Stopped);
  { std::lock_guard lock(mutex_); }  // a waitBackoff() between its check and its wait sees it
  stop_cv_.notify_all();
}

HidSourceCounters HidMirrorSource::counters() const {
  std::lock_guard lock(mutex_);
  return counters_;
}

std::optional<HidDeviceInfo> HidMirrorSource::device() const {
  std::lock_guard lock(mutex_);
  return device_;
}

std::optional<HidDeviceClass> HidMirrorSource::deviceClass() const {
  std::lock_guard lock(mutex_);
  return device_class_;
}

void HidMirrorSource::connectFailed(std::string problem) {
  // While lost, keep saying why the device went away.
  status_.error(loss_reason_.empty() ? std::move(problem) : loss_reason_ + "; " + problem);
}

std::optional<MirrorInput> HidMirrorSource::next() {
  while (!stop_) {
    if (pending_next_ < pending_.size()) {
      {
        std::lock_guard lock(mutex_);
        ++counters_.events;
      }
      return pending_[pending_next_++];
    }
    pending_.clear();
    pending_next_ = 0;
    if (!connection_ && !connect()) {
      waitBackoff();
      continue;
    }
    const int n = connection_->read(buffer_, config_.read_timeout_ms);
    const TimeNs t_read = monotonicNowNs();
    if (n == 0) continue;
    if (n < 0) {
      loss_reason_ = "lost: read: " + connection_->lastError();
      connection_.reset();
      status_.set(DeviceState::Lost, loss_reason_);
      backoff_.reset();
      continue;
    }
    handleReport(std::span<const std::uint8_t>(buffer_.data(), static_cast<std::size_t>(n)), t_read);
  }
  connection_.reset();
  status_.set(DeviceState::Stopped);
  return std::nullopt;
}

bool HidMirrorSource::connect() {
  const auto chosen = selectHidDevice(backend_->enumerate(), config_.selector);
  if (!chosen) {
    connectFailed("no HID device matches " + config_.selector.describe());
    return false;
  }
  std::optional<HidReportDescriptor> descriptor;
  try {
    descriptor = HidReportDescriptor::parse(backend_->reportDescriptor(chosen->path));
  } catch (const std::exception& e) {  // HidDeviceError or HidDescriptorError
    const std::string what = e.what();
    connectFailed(what.rfind(chosen->path, 0) == 0 ? what : chosen->path + ": " + what);
    std::lock_guard lock(mutex_);
    ++counters_.descriptor_errors;
    return false;
  }
  std::string error;
  auto connection = backend_->open(chosen->path, error);
  if (!connection) {
    connectFailed(chosen->path + ": cannot open: " + error);
    return false;
  }
  const HidClassification classification = classifyHidDevice(*descriptor, chosen->product);
  mapper_.emplace(config_.mapping ? *config_.mapping
                                  : defaultHidMirrorMapping(classification.device_class, &*descriptor));
  descriptor_ = std::move(descriptor);
  connection_ = std::move(connection);
  {
    std::lock_guard lock(mutex_);
    device_ = chosen;
    device_class_ = classification.device_class;
  }
  loss_reason_.clear();
  backoff_.reset();
  status_.setDevice(chosen->path);
  status_.opened();
  status_.set(DeviceState::Running);  // reading reports (a mouse sends none until it moves)
  return true;
}

void HidMirrorSource::waitBackoff() {
  const auto delay = backoff_.next();
  std::unique_lock lock(mutex_);
  stop_cv_.wait_for(lock, delay, [this] { return stop_.load(); });
}

void HidMirrorSource::handleReport(std::span<const std::uint8_t> bytes, TimeNs t_ns) {
  const HidLengthPolicy policy =
      config_.accept_oversized_reports ? HidLengthPolicy::IgnoreTrailingBytes : HidLengthPolicy::Exact;
  const HidDecodedReport report = decodeInputReport(*descriptor_, bytes, policy);
  {
    std::lock_guard lock(mutex_);
    ++counters_.reports;
    switch (report.status) {
      case HidDecodeStatus::Ok: ++counters_.decoded_reports; break;
      case HidDecodeStatus::ShortReport: ++counters_.short_reports; break;
      case HidDecodeStatus::OversizedReport: ++counters_.oversized_reports; break;
      case HidDecodeStatus::UnknownReportId: ++counters_.unknown_id_reports; break;
    }
    // Decoded despite trailing bytes: still worth counting.
    if (report.ok() && report.report && bytes.size() > report.report->byteLength(descriptor_->usesReportIds()))
      ++counters_.oversized_reports;
    if (!report.ok()) counters_.last_report_problem = report.error;
  }
  if (report.ok()) pending_ = mapper_->map(report, t_ns);
}

}  // namespace carmd::drivers
