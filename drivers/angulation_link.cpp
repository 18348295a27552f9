#include "drivers/angulation_link.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <deque>
#include <mutex>
#include <stdexcept>
#include <system_error>

#include "drivers/raw_serial.hpp"

namespace carmd::drivers {
namespace {

std::string errnoText(const std::string& what, int err) { return what + ": " + std::strerror(err); }

[[noreturn]] void throwErrno(const std::string& what) { throw std::system_error(errno, std::generic_category(), what); }

int pollTimeoutMs(TimeNs ns) {
  // Round up so a short remaining wait does not become a busy 0 ms poll.
  return static_cast<int>(std::clamp<TimeNs>((ns + kNsPerMs - 1) / kNsPerMs, 0, 60'000));
}

// Lets stop() wake a poll() on another thread at once. Once signalled it stays
// readable: stop is for good.
class Waker {
 public:
  Waker() : fd_(eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK)) {
    if (fd_ < 0) throwErrno("eventfd");
  }
  ~Waker() { ::close(fd_); }
  Waker(const Waker&) = delete;
  Waker& operator=(const Waker&) = delete;
  void signal() {
    const std::uint64_t one = 1;
    while (::write(fd_, &one, sizeof one) < 0 && errno == EINTR) {
    }
  }
  int fd() const { return fd_; }
  // Sleeps up to `ns` or until signalled.
  void waitFor(TimeNs ns) const {
    pollfd p{fd_, POLLIN, 0};
    ::poll(&p, 1, pollTimeoutMs(ns));  // EINTR: the caller's loop simply comes round again
  }

 private:
  int fd_;
};

// What both readers share: bytes in, timed samples out, the device's state and the
// link's bookkeeping. The reader thread calls everything but the status getters; the
// mutex (and the cell's own) make those safe from any thread.
class LinkReceiver {
 public:
  explicit LinkReceiver(const AngulationLinkOptions& options)
      : options_(options), deframer_(options.limits), mapper_(options.clock) {}

  DeviceStatusCell& device() { return device_; }
  const DeviceStatusCell& device() const { return device_; }

  void onBytes(std::span<const std::uint8_t> bytes, TimeNs receive_ns, bool end_of_datagram) {
    std::vector<DeframedMessage> messages;
    std::lock_guard lock(mutex_);
    const std::uint64_t frames_before = deframer_.counters().frames;
    counters_.bytes_received += bytes.size();
    deframer_.feed(bytes, messages);
    if (end_of_datagram) {
      ++counters_.datagrams;
      deframer_.endOfDatagram(messages);
    }
    for (DeframedMessage& message : messages) {
      if (auto* sample = std::get_if<AngulationSample>(&message)) {
        pending_.push_back({mapper_.map(sample->carm_time_us, receive_ns), sample->angulation});
        last_usable_ns_ = receive_ns;
      } else if (auto* rejected = std::get_if<RejectedSample>(&message)) {
        // The timestamp is still good clock information.
        mapper_.map(rejected->sample.carm_time_us, receive_ns);
        last_rejected_ns_ = receive_ns;
        last_rejection_ = rejected->reason;
      } else if (auto* heartbeat = std::get_if<CarmHeartbeat>(&message)) {
        mapper_.map(heartbeat->carm_time_us, receive_ns);
        last_heartbeat_ns_ = receive_ns;
        last_heartbeat_ = *heartbeat;
      }
    }
    counters_.frames = deframer_.counters();
    counters_.clock_jumps = mapper_.jumps();
    if (counters_.frames.frames > frames_before) {
      last_frame_ns_ = receive_ns;
      device_.set(DeviceState::Running);
    }
  }

  // The watchdog, on every wake-up of the reader: open, but no valid frame for
  // no_signal_after_ns (since the last one, or since the open).
  void checkSignal(TimeNs now_ns) {
    std::lock_guard lock(mutex_);
    if (!device_open_ || now_ns - last_frame_ns_ <= options_.no_signal_after_ns) return;
    if (device_.state() == DeviceState::NoSignal) return;
    device_.set(DeviceState::NoSignal, "no valid frame for " +
                                           std::to_string((now_ns - last_frame_ns_) / kNsPerMs) + " ms");
  }

  std::optional<Timed<Angulation>> pop() {
    std::lock_guard lock(mutex_);
    if (pending_.empty()) return std::nullopt;
    Timed<Angulation> sample = std::move(pending_.front());
    pending_.pop_front();
    ++counters_.samples_delivered;
    return sample;
  }

  void onOpened(TimeNs now_ns) {
    std::lock_guard lock(mutex_);
    // A new connection: the C-arm (or adapter) may have restarted, so neither held
    // bytes nor the clock estimate carry over.
    deframer_.resetStream();
    mapper_.reset();
    frames_at_open_ = deframer_.counters().frames;
    counters_.frames = deframer_.counters();
    device_open_ = true;
    last_frame_ns_ = now_ns;
    device_.opened();
  }

  void onOpenFailed(std::string why) { device_.error(std::move(why)); }

  void onLost(std::string why) {
    std::lock_guard lock(mutex_);
    device_open_ = false;
    device_.set(DeviceState::Lost, std::move(why));
    deframer_.resetStream();
    counters_.frames = deframer_.counters();
  }

  // Whether a CRC-valid frame has arrived since the last open (the link works).
  bool framesSinceOpen() const {
    std::lock_guard lock(mutex_);
    return deframer_.counters().frames > frames_at_open_;
  }

  LinkStatus status() const {
    const TimeNs now = monotonicNowNs();
    std::lock_guard lock(mutex_);
    LinkStatus s;
    s.health = classifyLinkHealth(device_open_, last_usable_ns_, last_rejected_ns_, now, options_.stale_after_ns);
    s.counters = counters_;
    s.last_usable_receive_ns = last_usable_ns_;
    s.last_heartbeat_receive_ns = last_heartbeat_ns_;
    s.last_heartbeat = last_heartbeat_;
    s.clock_offset_ns = mapper_.offsetNs();
    s.last_rejection = last_rejection_;
    return s;
  }

  LinkHealth health() const {
    const TimeNs now = monotonicNowNs();
    std::lock_guard lock(mutex_);
    return classifyLinkHealth(device_open_, last_usable_ns_, last_rejected_ns_, now, options_.stale_after_ns);
  }

 private:
  const AngulationLinkOptions options_;
  mutable std::mutex mutex_;
  AngulationDeframer deframer_;
  CarmClockMapper mapper_;
  DeviceStatusCell device_;
  std::deque<Timed<Angulation>> pending_;
  LinkCounters counters_;
  bool device_open_ = false;
  TimeNs last_frame_ns_ = 0;  // host receive time of the newest valid frame, or of the open
  std::uint64_t frames_at_open_ = 0;
  std::optional<TimeNs> last_usable_ns_;
  std::optional<TimeNs> last_rejected_ns_;
  std::optional<TimeNs> last_heartbeat_ns_;
  std::optional<CarmHeartbeat> last_heartbeat_;
  std::string last_rejection_;
};

constexpr std::size_t kReadChunkBytes = 4096;

}  // namespace

// ---- Health ------------------------------------------------------------------

const char* toString(LinkHealth health) {
  switch (health) {
    case LinkHealth::Lost: return "lost";
    case LinkHealth::Stale: return "stale";
    case LinkHealth::Receiving: return "receiving";
    case LinkHealth::OutOfRange: return "out-of-range";
  }
  return "unknown";
}

LinkHealth classifyLinkHealth(bool device_open, std::optional<TimeNs> last_usable_ns,
                              std::optional<TimeNs> last_rejected_ns, TimeNs now_ns, TimeNs stale_after_ns) {
  if (!device_open) return LinkHealth::Lost;
  const auto recent = [&](std::optional<TimeNs> t) { return t && now_ns - *t <= stale_after_ns; };
  if (recent(last_rejected_ns) && (!last_usable_ns || *last_rejected_ns >= *last_usable_ns))
    return LinkHealth::OutOfRange;
  if (recent(last_usable_ns)) return LinkHealth::Receiving;
  return LinkHealth::Stale;
}

// ---- SerialAngulationSource ------------------------------------------------------

struct SerialAngulationSource::Impl {
  explicit Impl(SerialAngulationConfig c)
      : config(std::move(c)),
        speed(termiosSpeed(config.baud)),
        receiver(config.link),
        backoff(config.reopen_backoff) {
    receiver.device().setDevice(config.device_path);
  }
  ~Impl() { closeDevice(); }

  bool tryOpen() {
    const int new_fd = ::open(config.device_path.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
    if (new_fd < 0) return openFailed(errnoText("open " + config.device_path, errno));
    if (isatty(new_fd)) {  // a FIFO or socket file is read as is
      if (std::string err = configureRawSerial(new_fd, speed); !err.empty()) {
        ::close(new_fd);
        return openFailed(config.device_path + ": " + err);
      }
      ioctl(new_fd, TIOCEXCL);  // no second reader; best effort (not on every tty)
      // Bytes queued before we listened cannot be timed: drop them.
      tcflush(new_fd, TCIFLUSH);
    }
    fd = new_fd;
    receiver.onOpened(monotonicNowNs());
    return true;
  }

  bool openFailed(std::string why) {
    receiver.onOpenFailed(std::move(why));
    next_open_at = backoff.dueFrom(monotonicNowNs());
    return false;
  }

  void lose(std::string why) {
    closeDevice();
    receiver.onLost(std::move(why));
    next_open_at = backoff.dueFrom(monotonicNowNs());
  }

  void closeDevice() {
    if (fd >= 0) ::close(fd);
    fd = -1;
  }

  // One read per wake-up, so that samples it completes go out before more is read.
  void readAvailable() {
    std::uint8_t buffer[kReadChunkBytes];
    for (;;) {
      const ssize_t n = ::read(fd, buffer, sizeof buffer);
      if (n > 0) {
        receiver.onBytes({buffer, static_cast<std::size_t>(n)}, monotonicNowNs(), false);
        if (receiver.framesSinceOpen()) backoff.reset();
        return;
      }
      if (n == 0) return lose(config.device_path + ": end of file (hang-up)");
      if (errno == EINTR) continue;
      if (errno == EAGAIN || errno == EWOULDBLOCK) return;
      // EIO (pty master closed, adapter unplugged mid-read), ENODEV, ENXIO, ...
      return lose(errnoText("read " + config.device_path, errno));
    }
  }

  SerialAngulationConfig config;
  speed_t speed;
  LinkReceiver receiver;
  Backoff backoff;
  Waker waker;
  std::atomic<bool> stopped{false};
  int fd = -1;  // touched only by the next() thread (and construction/destruction)
  TimeNs next_open_at = 0;
};

SerialAngulationSource::SerialAngulationSource(SerialAngulationConfig config)
    : impl_(std::make_unique<Impl>(std::move(config))) {
  impl_->tryOpen();
}

SerialAngulationSource::~SerialAngulationSource() = default;

std::string SerialAngulationSource::name() const { return "carm-serial:" + impl_->config.device_path; }

void SerialAngulationSource::stop() {
  impl_->stopped = true;
  impl_->receiver.device().set(DeviceState::Stopped);
  impl_->waker.signal();
}

std::optional<Timed<Angulation>> SerialAngulationSource::next() {
  Impl& s = *impl_;
  while (!s.stopped) {
    if (auto sample = s.receiver.pop()) return sample;
    if (s.fd < 0) {
      const TimeNs now = monotonicNowNs();
      if (now >= s.next_open_at && s.tryOpen()) continue;
      s.waker.waitFor(std::min(s.next_open_at - now, s.config.link.poll_interval_ns));
      continue;
    }
    pollfd fds[2] = {{s.fd, POLLIN, 0}, {s.waker.fd(), POLLIN, 0}};
    if (::poll(fds, 2, pollTimeoutMs(s.config.link.poll_interval_ns)) < 0) {
      if (errno != EINTR) s.lose(errnoText("poll " + s.config.device_path, errno));
      continue;
    }
    if (fds[1].revents != 0) break;
    if (fds[0].revents & POLLIN) s.readAvailable();
    if (s.fd >= 0 && (fds[0].revents & (POLLHUP | POLLERR | POLLNVAL)))
      s.lose(s.config.device_path + ((fds[0].revents & POLLHUP) ? ": hang-up" : ": device error"));
    s.receiver.checkSignal(monotonicNowNs());
  }
  return std::nullopt;
}

DeviceStatus SerialAngulationSource::status() const { return impl_->receiver.device().snapshot(); }
LinkHealth SerialAngulationSource::health() const { return impl_->receiver.health(); }
LinkStatus SerialAngulationSource::linkStatus() const { return impl_->receiver.status(); }

// ---- UdpAngulationSource ---------------------------------------------------------

struct UdpAngulationSource::Impl {
  explicit Impl(UdpAngulationConfig c)
      : config(std::move(c)),
        receiver(config.link),
        // A socket that fails is re-bound soon: from one poll interval, doubling to 2 s.
        backoff({std::chrono::duration_cast<std::chrono::milliseconds>(
                     std::chrono::nanoseconds(config.link.poll_interval_ns)),
                 std::chrono::milliseconds(2000)}) {
    if (inet_pton(AF_INET, config.bind_address.c_str(), &address.sin_addr) != 1)
      throw std::invalid_argument("angulation UDP bind address '" + config.bind_address +
                                  "' is not an IPv4 dotted quad");
    address.sin_family = AF_INET;
    address.sin_port = htons(config.port);
    int error_code = 0;
    if (std::string err = openSocket(&error_code); !err.empty())
      throw std::system_error(error_code, std::generic_category(), err);
    // Later re-binds (after a socket failure) keep the port we got.
    sockaddr_in bound{};
    socklen_t length = sizeof bound;
    if (getsockname(fd, reinterpret_cast<sockaddr*>(&bound), &length) != 0) throwErrno("getsockname");
    address.sin_port = bound.sin_port;
    receiver.device().setDevice("udp " + endpoint());
    receiver.onOpened(monotonicNowNs());
  }
  ~Impl() { closeSocket(); }

  std::string endpoint() const { return config.bind_address + ":" + std::to_string(ntohs(address.sin_port)); }

  // Returns an error text (and its errno in *error_code), empty on success.
  std::string openSocket(int* error_code = nullptr) {
    const int new_fd = ::socket(AF_INET, SOCK_DGRAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    if (new_fd < 0) {
      if (error_code) *error_code = errno;
      return errnoText("socket", errno);
    }
    if (::bind(new_fd, reinterpret_cast<const sockaddr*>(&address), sizeof address) != 0) {
      const int err = errno;
      ::close(new_fd);
      if (error_code) *error_code = err;
      return errnoText("bind " + endpoint(), err);
    }
    fd = new_fd;
    return {};
  }

  void closeSocket() {
    if (fd >= 0) ::close(fd);
    fd = -1;
  }

  void lose(std::string why) {
    closeSocket();
    receiver.onLost(std::move(why));
    next_open_at = backoff.dueFrom(monotonicNowNs());
  }

  // One datagram per wake-up, so that its samples go out before the next is read.
  void receiveAvailable() {
    for (;;) {
      const ssize_t n = ::recv(fd, buffer.data(), buffer.size(), 0);
      if (n >= 0) {
        receiver.onBytes({buffer.data(), static_cast<std::size_t>(n)}, monotonicNowNs(), true);
        if (receiver.framesSinceOpen()) backoff.reset();
        return;
      }
      if (errno == EINTR) continue;
      if (errno == EAGAIN || errno == EWOULDBLOCK) return;
      return lose(errnoText("recv " + endpoint(), errno));
    }
  }

  UdpAngulationConfig config;
  LinkReceiver receiver;
  Backoff backoff;
  Waker waker;
  std::atomic<bool> stopped{false};
  sockaddr_in address{};
  int fd = -1;
  TimeNs next_open_at = 0;
  // An IPv4 UDP payload is at most 65507 bytes, so a datagram is never truncated.
  std::vector<std::uint8_t> buffer = std::vector<std::uint8_t>(65536);
};

UdpAngulationSource::UdpAngulationSource(UdpAngulationConfig config)
    : impl_(std::make_unique<Impl>(std::move(config))) {}

UdpAngulationSource::~UdpAngulationSource() = default;

std::string UdpAngulationSource::name() const { return "carm-udp:" + impl_->endpoint(); }

std::uint16_t UdpAngulationSource::boundPort() const { return ntohs(impl_->address.sin_port); }

void UdpAngulationSource::stop() {
  impl_->stopped = true;
  impl_->receiver.device().set(DeviceState::Stopped);
  impl_->waker.signal();
}

std::optional<Timed<Angulation>> UdpAngulationSource::next() {
  Impl& s = *impl_;
  while (!s.stopped) {
    if (auto sample = s.receiver.pop()) return sample;
    if (s.fd < 0) {
      const TimeNs now = monotonicNowNs();
      if (now >= s.next_open_at) {
        if (std::string err = s.openSocket(); err.empty()) {
          s.receiver.onOpened(monotonicNowNs());
          continue;
        } else {
          s.receiver.onOpenFailed(std::move(err));
          s.next_open_at = s.backoff.dueFrom(now);
        }
      }
      s.waker.waitFor(std::min(s.next_open_at - now, s.config.link.poll_interval_ns));
      continue;
    }
    pollfd fds[2] = {{s.fd, POLLIN, 0}, {s.waker.fd(), POLLIN, 0}};
    if (::poll(fds, 2, pollTimeoutMs(s.config.link.poll_interval_ns)) < 0) {
      if (errno != EINTR) s.lose(errnoText("poll " + s.endpoint(), errno));
      continue;
    }
    if (fds[1].revents != 0) break;
    if (fds[0].revents & POLLIN) s.receiveAvailable();
    if (s.fd >= 0 && (fds[0].revents & (POLLERR | POLLNVAL))) s.lose(s.endpoint() + ": socket error");
    s.receiver.checkSignal(monotonicNowNs());
  }
  return std::nullopt;
}

DeviceStatus UdpAngulationSource::status() const { return impl_->receiver.device().snapshot(); }
LinkHealth UdpAngulationSource::health() const { return impl_->receiver.health(); }
LinkStatus UdpAngulationSource::linkStatus() const { return impl_->receiver.status(); }


}  // namespace carmd::drivers
