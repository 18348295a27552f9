#include "drivers/angulation_link.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <system_error>

namespace carmd::drivers {
namespace {

std::string errnoText(const std::string& what, int err) { return what + ": " + std::strerror(err); }

[[noreturn]] void throwErrno(const std::string& what) { throw std::system_error(errno, std::generic_category(), what); }

int pollTimeoutMs(TimeNs ns) {
  // Round up so a short remaining wait does not become a busy 0 ms poll.
  return static_cast<int>(std::clamp<TimeNs>((ns + kNsPerMs - 1) / kNsPerMs, 0, 60'000));
}

speed_t termiosSpeed(int baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 500000: return B500000;
    case 921600: return B921600;
    case 1000000: return B1000000;
    case 2000000: return B2000000;
    case 3000000: return B3000000;
    case 4000000: return B4000000;
    default:
      throw std::invalid_argument("angulation serial baud rate " + std::to_string(baud) +
                                  " is not one termios supports (9600 ... 4000000)");
  }
}

// Raw 8N1, no flow control. VMIN = 1, VTIME = 0: on our O_NONBLOCK descriptor a read
// with nothing there fails with EAGAIN, so a read of 0 bytes means hang-up (with
// VMIN = 0 the tty layer returns 0 for "no data" too). poll does the waiting.
// Returns an error text, empty on success.
std::string configureRawSerial(int fd, speed_t speed) {
  termios tio{};
  if (tcgetattr(fd, &tio) != 0) return errnoText("tcgetattr", errno);
  cfmakeraw(&tio);
  tio.c_cflag &= ~static_cast<tcflag_t>(CSIZE | PARENB | CSTOPB | CRTSCTS);
  tio.c_cflag |= CS8 | CLOCAL | CREAD;
  tio.c_iflag &= ~static_cast<tcflag_t>(IXON | IXOFF | IXANY);
  tio.c_cc[VMIN] = 1;
  tio.c_cc[VTIME] = 0;
  if (cfsetispeed(&tio, speed) != 0 || cfsetospeed(&tio, speed) != 0) return errnoText("cfsetspeed", errno);
  if (tcsetattr(fd, TCSANOW, &tio) != 0) return errnoText("tcsetattr", errno);
  return {};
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

// What both readers share: bytes in, timed samples out, and the status bookkeeping.
// The reader thread calls everything but status(); the mutex makes status() safe
// from any thread.
class LinkReceiver {
 public:
  explicit LinkReceiver(const AngulationLinkOptions& options)
      : options_(options), deframer_(options.limits), mapper_(options.clock) {}

  void onBytes(std::span<const std::uint8_t> bytes, TimeNs receive_ns, bool end_of_datagram) {
    std::vector<DeframedMessage> messages;
    std::lock_guard lock(mutex_);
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
        last_problem_ = rejected->reason;
      } else if (auto* heartbeat = std::get_if<CarmHeartbeat>(&message)) {
        mapper_.map(heartbeat->carm_time_us, receive_ns);
        last_heartbeat_ns_ = receive_ns;
        last_heartbeat_ = *heartbeat;
      }
    }
    counters_.frames = deframer_.counters();
    counters_.clock_jumps = mapper_.jumps();
  }

  std::optional<Timed<Angulation>> pop() {
    std::lock_guard lock(mutex_);
    if (pending_.empty()) return std::nullopt;
    Timed<Angulation> sample = std::move(pending_.front());
    pending_.pop_front();
    ++counters_.samples_delivered;
    return sample;
  }

  void onOpened() {
    std::lock_guard lock(mutex_);
    // A new connection: the C-arm (or adapter) may have restarted, so neither held
    // bytes nor the clock estimate carry over.
    deframer_.resetStream();
    mapper_.reset();
    frames_at_open_ = deframer_.counters().frames;
    counters_.frames = deframer_.counters();
    device_open_ = true;
    ++counters_.opens;
  }

  void onOpenFailed(std::string why) {
    std::lock_guard lock(mutex_);
    ++counters_.open_failures;
    last_problem_ = std::move(why);
  }

  void onLost(std::string why) {
    std::lock_guard lock(mutex_);
    if (device_open_) ++counters_.losses;
    device_open_ = false;
    last_problem_ = std::move(why);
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
    s.last_problem = last_problem_;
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
  std::deque<Timed<Angulation>> pending_;
  LinkCounters counters_;
  bool device_open_ = false;
  std::uint64_t frames_at_open_ = 0;
  std::optional<TimeNs> last_usable_ns_;
  std::optional<TimeNs> last_rejected_ns_;
  std::optional<TimeNs> last_heartbeat_ns_;
  std::optional<CarmHeartbeat> last_heartbeat_;
  std::string last_problem_;
};

// Doubling reopen delay; back to the start once the link carries frames again.
class Backoff {
 public:
  Backoff(TimeNs initial_ns, TimeNs max_ns)
      : initial_ns_(std::max<TimeNs>(initial_ns, kNsPerMs)),
        max_ns_(std::max(max_ns, initial_ns_)),
        delay_ns_(initial_ns_) {}
  // The time of the next attempt after a failure now; lengthens the delay after that.
  TimeNs scheduleAfterFailure(TimeNs now_ns) {
    const TimeNs at = now_ns + delay_ns_;
    delay_ns_ = std::min(delay_ns_ * 2, max_ns_);
    return at;
  }
  void reset() { delay_ns_ = initial_ns_; }

 private:
  TimeNs initial_ns_;
  TimeNs max_ns_;
  TimeNs delay_ns_;
};

constexpr std::size_t kReadChunkBytes = 4096;

}  // namespace

// ---- CarmClockMapper ---------------------------------------------------------

CarmClockMapper::CarmClockMapper(ClockMappingConfig config) : config_(config) {}

void CarmClockMapper::reset() { seeded_ = false; }

std::optional<TimeNs> CarmClockMapper::offsetNs() const {
  if (!seeded_) return std::nullopt;
  return static_cast<TimeNs>(offset_);
}

TimeNs CarmClockMapper::map(std::uint64_t carm_time_us, TimeNs host_receive_ns) {
  // Unsigned, modulo 2^64: the C-arm's epoch is arbitrary, and differences of nearby
  // times come out right as signed values whatever the epoch.
  const std::uint64_t carm_ns = carm_time_us * 1000u;
  const std::uint64_t observed = static_cast<std::uint64_t>(host_receive_ns) - carm_ns;
  if (seeded_) {
    const auto carm_step = static_cast<std::int64_t>(carm_ns - last_carm_ns_);
    const TimeNs host_step = std::max<TimeNs>(0, host_receive_ns - last_receive_ns_);
    // Let the estimate rise at the allowed drift, so a slower C-arm clock is followed.
    const auto leak = static_cast<std::uint64_t>(static_cast<double>(host_step) * config_.max_drift_ppm * 1e-6);
    const std::uint64_t leaked = offset_ + leak;
    const auto surprise = static_cast<std::int64_t>(observed - leaked);
    if (carm_step < 0 || surprise > config_.jump_threshold_ns || surprise < -config_.jump_threshold_ns) {
      // Backwards, or far off: a clock jump. (A big step down would be followed by
      // the minimum anyway; it is counted all the same.)
      ++jumps_;
      offset_ = observed;
    } else {
      offset_ = surprise < 0 ? observed : leaked;
    }
  } else {
    offset_ = observed;
    seeded_ = true;
  }
  last_carm_ns_ = carm_ns;
  last_receive_ns_ = host_receive_ns;
  return static_cast<TimeNs>(carm_ns + offset_);
}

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
        backoff(config.reopen_initial_ns, config.reopen_max_ns) {}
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
    receiver.onOpened();
    return true;
  }

  bool openFailed(std::string why) {
    receiver.onOpenFailed(std::move(why));
    next_open_at = backoff.scheduleAfterFailure(monotonicNowNs());
    return false;
  }

  void lose(std::string why) {
    closeDevice();
    receiver.onLost(std::move(why));
    next_open_at = backoff.scheduleAfterFailure(monotonicNowNs());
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
  }
  return std::nullopt;
}

LinkHealth SerialAngulationSource::health() const { return impl_->receiver.health(); }
LinkStatus SerialAngulationSource::status() const { return impl_->receiver.status(); }

// ---- UdpAngulationSource ---------------------------------------------------------

struct UdpAngulationSource::Impl {
  explicit Impl(UdpAngulationConfig c)
      : config(std::move(c)), receiver(config.link), backoff(config.link.poll_interval_ns, 2 * kNsPerS) {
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
    receiver.onOpened();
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
    next_open_at = backoff.scheduleAfterFailure(monotonicNowNs());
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
          s.receiver.onOpened();
          continue;
        } else {
          s.receiver.onOpenFailed(std::move(err));
          s.next_open_at = s.backoff.scheduleAfterFailure(now);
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
  }
  return std::nullopt;
}

LinkHealth UdpAngulationSource::health() const { return impl_->receiver.health(); }
LinkStatus UdpAngulationSource::status() const { return impl_->receiver.status(); }

// ---- Senders ---------------------------------------------------------------------

void AngulationSender::sendSample(const Angulation& angulation, std::uint64_t carm_time_us, bool valid) {
  sendBytes(encodeSampleFrame({sequence_, carm_time_us, angulation, valid}));
  ++sequence_;
}

void AngulationSender::sendHeartbeat(std::uint64_t carm_time_us, std::uint16_t status) {
  sendBytes(encodeHeartbeatFrame({sequence_, carm_time_us, status}));
  ++sequence_;
}

FdAngulationSender::FdAngulationSender(int fd, FdOwnership ownership) : fd_(fd), ownership_(ownership) {
  if (fd_ < 0) throw std::invalid_argument("FdAngulationSender: invalid file descriptor");
}

std::unique_ptr<FdAngulationSender> FdAngulationSender::openSerial(const std::string& device_path, int baud) {
  const speed_t speed = termiosSpeed(baud);
  const int fd = ::open(device_path.c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC);
  if (fd < 0) throwErrno("open " + device_path);
  if (isatty(fd)) {
    if (std::string err = configureRawSerial(fd, speed); !err.empty()) {
      ::close(fd);
      throw std::system_error(EIO, std::generic_category(), device_path + ": " + err);
    }
  }
  return std::make_unique<FdAngulationSender>(fd, FdOwnership::Owned);
}

FdAngulationSender::~FdAngulationSender() {
  if (ownership_ == FdOwnership::Owned) ::close(fd_);
}

void FdAngulationSender::sendBytes(std::span<const std::uint8_t> bytes) {
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd_, bytes.data() + done, bytes.size() - done);
    if (n > 0) {
      done += static_cast<std::size_t>(n);
      continue;
    }
    if (n == 0) throw std::system_error(EIO, std::generic_category(), "angulation write: wrote nothing");
    if (errno == EINTR) continue;
    if (errno == EAGAIN || errno == EWOULDBLOCK) {
      // A non-blocking fd whose output buffer is full: wait for room, not forever.
      pollfd p{fd_, POLLOUT, 0};
      const int ready = ::poll(&p, 1, 1000);
      if (ready == 0) throw std::system_error(ETIMEDOUT, std::generic_category(), "angulation write: no room for 1 s");
      if (ready < 0 && errno != EINTR) throwErrno("angulation write: poll");
      continue;
    }
    throwErrno("angulation write");
  }
}

UdpAngulationSender::UdpAngulationSender(const std::string& host, std::uint16_t port) {
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_port = htons(port);
  if (inet_pton(AF_INET, host.c_str(), &to.sin_addr) != 1)
    throw std::invalid_argument("angulation UDP destination '" + host + "' is not an IPv4 dotted quad");
  socket_ = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  if (socket_ < 0) throwErrno("socket");
  if (::connect(socket_, reinterpret_cast<const sockaddr*>(&to), sizeof to) != 0) {
    const int err = errno;
    ::close(socket_);
    throw std::system_error(err, std::generic_category(), "connect " + host + ":" + std::to_string(port));
  }
}

UdpAngulationSender::~UdpAngulationSender() { ::close(socket_); }

void UdpAngulationSender::sendBytes(std::span<const std::uint8_t> bytes) {
  for (;;) {
    if (::send(socket_, bytes.data(), bytes.size(), 0) >= 0) return;
    if (errno == EINTR) continue;
    // An earlier datagram found nobody listening (ICMP port unreachable): UDP.
    if (errno == ECONNREFUSED) continue;
    throwErrno("angulation UDP send");
  }
}

// ---- Streaming -------------------------------------------------------------------

namespace {

// Sleeps until monotonic time `deadline_ns`; false at once if `stop` is requested.
bool sleepUntil(TimeNs deadline_ns, const std::stop_token& stop) {
  std::mutex mutex;
  std::condition_variable_any cv;
  std::unique_lock lock(mutex);
  const auto wait = std::chrono::nanoseconds(std::max<TimeNs>(0, deadline_ns - monotonicNowNs()));
  cv.wait_for(lock, stop, wait, [] { return false; });
  return !stop.stop_requested();
}

std::uint64_t streamSamples(AngulationSender& sender, const std::function<Angulation(std::uint64_t, TimeNs)>& at,
                            std::uint64_t count, const TrajectoryStreamOptions& options, const std::stop_token& stop) {
  if (!(std::isfinite(options.rate_hz) && options.rate_hz > 0.0))
    throw std::invalid_argument("streamTrajectory: rate_hz must be > 0");
  const TimeNs period = periodFromRateNs(options.rate_hz);
  const TimeNs start = monotonicNowNs();
  const auto carmUs = [&](TimeNs since_start) {
    return options.carm_clock_start_us + static_cast<std::uint64_t>(since_start / 1000);
  };
  const TimeNs heartbeat = options.heartbeat_interval_ns;
  TimeNs next_heartbeat = heartbeat > 0 ? heartbeat : std::numeric_limits<TimeNs>::max();
  std::uint64_t sent = 0;
  for (std::uint64_t k = 0; count == 0 || k < count; ++k) {
    const TimeNs due = static_cast<TimeNs>(k) * period;
    for (; next_heartbeat < due; next_heartbeat += heartbeat) {
      if (!sleepUntil(start + next_heartbeat, stop)) return sent;
      sender.sendHeartbeat(carmUs(next_heartbeat));
    }
    if (!sleepUntil(start + due, stop)) return sent;
    sender.sendSample(at(k, due), carmUs(due));
    ++sent;
  }
  return sent;
}

}  // namespace

std::uint64_t streamTrajectory(AngulationSender& sender, const AngulationTrajectoryFn& trajectory,
                               const TrajectoryStreamOptions& options, std::stop_token stop) {
  return streamSamples(sender, [&](std::uint64_t, TimeNs t) { return trajectory(t); }, options.max_samples, options,
                       stop);
}

std::uint64_t streamTrajectory(AngulationSender& sender, const std::vector<Angulation>& samples,
                               const TrajectoryStreamOptions& options, std::stop_token stop) {
  const std::uint64_t count =
      options.max_samples == 0 ? samples.size() : std::min<std::uint64_t>(options.max_samples, samples.size());
  if (count == 0) return 0;
  return streamSamples(sender, [&](std::uint64_t k, TimeNs) { return samples[k]; }, count, options, stop);
}

}  // namespace carmd::drivers
