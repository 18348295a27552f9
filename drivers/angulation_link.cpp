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
#include <cctype>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <deque>
#include <mutex>
#include <span>
#include <stdexcept>
#include <system_error>
#include <vector>

#include "drivers/angulation_auth.hpp"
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
      : options_(options), deframer_(options.limits, options.auth), mapper_(options.clock) {}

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

  // A datagram from a sender the allow list does not name: dropped unread.
  void onRefusedSender() {
    std::lock_guard lock(mutex_);
    ++counters_.unknown_senders;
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

// ---- The reader loop both transports share ----------------------------------------

// The poll loop, reopening with backoff, losses and stop(), over a transport (a
// serial device or a UDP socket) that says how it opens, reads and fails.
struct AngulationLinkSource::Impl {
  Impl(const AngulationLinkOptions& options, BackoffOptions reopen_backoff)
      : poll_interval_ns(options.poll_interval_ns), receiver(options), backoff(reopen_backoff) {}
  virtual ~Impl() { closeFd(); }
  Impl(const Impl&) = delete;
  Impl& operator=(const Impl&) = delete;

  virtual std::string name() const = 0;   // Source::name()
  virtual std::string where() const = 0;  // in error texts: the device path, or address:port
  virtual std::string openFd() = 0;       // sets fd; an error text, empty on success
  virtual ssize_t readFd(std::span<std::uint8_t> buffer) = 0;
  // Why these poll events mean the device is gone; empty if they do not.
  virtual std::string pollFailure(short revents) const = 0;
  virtual bool datagrams() const = 0;     // each read is one whole datagram
  virtual const char* readCall() const = 0;  // "read" or "recv", for error texts

  bool tryOpen() {
    if (std::string err = openFd(); !err.empty()) {
      receiver.onOpenFailed(std::move(err));
      next_open_at = backoff.dueFrom(monotonicNowNs());
      return false;
    }
    receiver.onOpened(monotonicNowNs());
    return true;
  }

  void lose(std::string why) {
    closeFd();
    receiver.onLost(std::move(why));
    next_open_at = backoff.dueFrom(monotonicNowNs());
  }

  void closeFd() {
    if (fd >= 0) ::close(fd);
    fd = -1;
  }

  // One read (one datagram) per wake-up, so that samples it completes go out before
  // more is read.
  void readAvailable() {
    for (;;) {
      const ssize_t n = readFd(buffer);
      if (n > 0 || (n == 0 && datagrams())) {
        receiver.onBytes({buffer.data(), static_cast<std::size_t>(n)}, monotonicNowNs(), datagrams());
        if (receiver.framesSinceOpen()) backoff.reset();
        return;
      }
      if (n == 0) return lose(where() + ": end of file (hang-up)");
      if (errno == EINTR) continue;
      if (errno == EAGAIN || errno == EWOULDBLOCK) return;
      // EIO (pty master closed, adapter unplugged mid-read), ENODEV, ENXIO, ...
      return lose(errnoText(std::string(readCall()) + " " + where(), errno));
    }
  }

  std::optional<Timed<Angulation>> next() {
    while (!stopped) {
      if (auto sample = receiver.pop()) return sample;
      if (fd < 0) {
        const TimeNs now = monotonicNowNs();
        if (now >= next_open_at && tryOpen()) continue;
        waker.waitFor(std::min(next_open_at - now, poll_interval_ns));
        continue;
      }
      pollfd fds[2] = {{fd, POLLIN, 0}, {waker.fd(), POLLIN, 0}};
      if (::poll(fds, 2, pollTimeoutMs(poll_interval_ns)) < 0) {
        if (errno != EINTR) lose(errnoText("poll " + where(), errno));
        continue;
      }
      if (fds[1].revents != 0) break;
      if (fds[0].revents & POLLIN) readAvailable();
      if (fd >= 0)
        if (std::string why = pollFailure(fds[0].revents); !why.empty()) lose(std::move(why));
      receiver.checkSignal(monotonicNowNs());
    }
    return std::nullopt;
  }

  void stop() {
    stopped = true;
    receiver.device().set(DeviceState::Stopped);
    waker.signal();
  }

  const TimeNs poll_interval_ns;
  LinkReceiver receiver;
  Backoff backoff;
  Waker waker;
  std::atomic<bool> stopped{false};
  int fd = -1;  // touched only by the next() thread (and construction/destruction)
  TimeNs next_open_at = 0;
  std::vector<std::uint8_t> buffer;  // sized by the transport
};

AngulationLinkSource::AngulationLinkSource(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
AngulationLinkSource::~AngulationLinkSource() = default;

std::string AngulationLinkSource::name() const { return impl_->name(); }
std::optional<Timed<Angulation>> AngulationLinkSource::next() { return impl_->next(); }
void AngulationLinkSource::stop() { impl_->stop(); }
DeviceStatus AngulationLinkSource::status() const { return impl_->receiver.device().snapshot(); }
LinkHealth AngulationLinkSource::health() const { return impl_->receiver.health(); }
LinkStatus AngulationLinkSource::linkStatus() const { return impl_->receiver.status(); }

// ---- SerialAngulationSource ------------------------------------------------------

namespace {

struct SerialLink final : AngulationLinkSource::Impl {
  explicit SerialLink(SerialAngulationConfig c)
      : Impl(c.link, c.reopen_backoff), config(std::move(c)), speed(termiosSpeed(config.baud)) {
    buffer.resize(kReadChunkBytes);
    receiver.device().setDevice(config.device_path);
  }

  std::string name() const override { return "carm-serial:" + config.device_path; }
  std::string where() const override { return config.device_path; }
  bool datagrams() const override { return false; }
  const char* readCall() const override { return "read"; }
  ssize_t readFd(std::span<std::uint8_t> b) override { return ::read(fd, b.data(), b.size()); }

  std::string openFd() override {
    const int new_fd = ::open(config.device_path.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
    if (new_fd < 0) return errnoText("open " + config.device_path, errno);
    if (isatty(new_fd)) {  // a FIFO or socket file is read as is
      if (std::string err = configureRawSerial(new_fd, speed); !err.empty()) {
        ::close(new_fd);
        return config.device_path + ": " + err;
      }
      ioctl(new_fd, TIOCEXCL);  // no second reader; best effort (not on every tty)
      // Bytes queued before we listened cannot be timed: drop them.
      tcflush(new_fd, TCIFLUSH);
    }
    fd = new_fd;
    return {};
  }

  std::string pollFailure(short revents) const override {
    if (!(revents & (POLLHUP | POLLERR | POLLNVAL))) return {};
    return config.device_path + ((revents & POLLHUP) ? ": hang-up" : ": device error");
  }

  SerialAngulationConfig config;
  speed_t speed;
};

// An IPv4 UDP payload is at most 65507 bytes, so a datagram is never truncated.
constexpr std::size_t kDatagramBytes = 65536;

struct Ipv4Net {
  std::uint32_t address = 0;  // host order
  std::uint32_t mask = 0;
  bool contains(std::uint32_t a) const { return (a & mask) == (address & mask); }
};

// "10.1.2.3, 10.1.4.0/24" -> networks; throws std::invalid_argument naming the entry.
std::vector<Ipv4Net> parseAllowList(const std::string& text) {
  std::vector<Ipv4Net> nets;
  std::string entry;
  const auto flush = [&] {
    if (entry.empty()) return;
    const auto slash = entry.find('/');
    const std::string host = entry.substr(0, slash);
    int bits = 32;
    if (slash != std::string::npos) {
      const std::string tail = entry.substr(slash + 1);
      if (tail.empty() || tail.size() > 2 || !std::all_of(tail.begin(), tail.end(), ::isdigit) ||
          (bits = std::stoi(tail)) > 32)
        throw std::invalid_argument("allow: '" + entry + "' has no prefix length 0..32 after '/'");
    }
    in_addr a{};
    if (inet_pton(AF_INET, host.c_str(), &a) != 1)
      throw std::invalid_argument("allow: '" + entry + "' is not an IPv4 address or a.b.c.d/n network");
    Ipv4Net n;
    n.address = ntohl(a.s_addr);
    n.mask = bits == 0 ? 0u : ~std::uint32_t{0} << (32 - bits);
    nets.push_back(n);
    entry.clear();
  };
  for (char c : text) {
    if (c == ',' || c == ' ' || c == '\t') flush();
    else entry += c;
  }
  flush();
  return nets;
}

// The link's options with the authentication the configuration asks for, checked
// against the bind policy: beyond loopback, only allowed senders with a key.
AngulationLinkOptions securedLinkOptions(const UdpAngulationConfig& c, const sockaddr_in& bind_address,
                                         const std::vector<Ipv4Net>& allowed) {
  AngulationLinkOptions link = c.link;
  const bool loopback = (ntohl(bind_address.sin_addr.s_addr) >> 24) == 127;
  if (!loopback && (allowed.empty() || c.key_file.empty()))
    throw std::invalid_argument("angulation UDP bind " + c.bind_address +
                                " is beyond loopback: it needs allow (the C-arm's address) and key_file (an HMAC "
                                "key, docs/angulation-protocol.md); bind 127.0.0.1 otherwise");
  if (!c.key_file.empty()) {
    link.auth.key = loadAngulationKey(c.key_file, "key_file");
    link.auth.max_skew_us = static_cast<std::uint64_t>(c.max_skew_ms * 1000.0);
  }
  return link;
}

sockaddr_in bindAddressOf(const UdpAngulationConfig& c) {
  sockaddr_in address{};
  if (inet_pton(AF_INET, c.bind_address.c_str(), &address.sin_addr) != 1)
    throw std::invalid_argument("angulation UDP bind address '" + c.bind_address + "' is not an IPv4 dotted quad");
  address.sin_family = AF_INET;
  address.sin_port = htons(c.port);
  return address;
}

struct UdpLink final : AngulationLinkSource::Impl {
  UdpLink(UdpAngulationConfig c, sockaddr_in bind_to, std::vector<Ipv4Net> allowed_senders)
      : Impl(securedLinkOptions(c, bind_to, allowed_senders),
             // A socket that fails is re-bound soon: from one poll interval, doubling to 2 s.
             {std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::nanoseconds(c.link.poll_interval_ns)),
              std::chrono::milliseconds(2000)}),
        config(std::move(c)),
        address(bind_to),
        allowed(std::move(allowed_senders)) {
    buffer.resize(kDatagramBytes);
    int error_code = 0;
    if (std::string err = openSocket(&error_code); !err.empty())
      throw std::system_error(error_code, std::generic_category(), err);
    // Later re-binds (after a socket failure) keep the port we got.
    sockaddr_in bound{};
    socklen_t length = sizeof bound;
    if (getsockname(fd, reinterpret_cast<sockaddr*>(&bound), &length) != 0) throwErrno("getsockname");
    address.sin_port = bound.sin_port;
    receiver.device().setDevice("udp " + where());
    receiver.onOpened(monotonicNowNs());
  }

  std::string name() const override { return "carm-udp:" + where(); }
  std::string where() const override { return config.bind_address + ":" + std::to_string(ntohs(address.sin_port)); }
  bool datagrams() const override { return true; }
  const char* readCall() const override { return "recv"; }
  ssize_t readFd(std::span<std::uint8_t> b) override {
    sockaddr_in from{};
    socklen_t length = sizeof from;
    const ssize_t n = ::recvfrom(fd, b.data(), b.size(), 0, reinterpret_cast<sockaddr*>(&from), &length);
    if (n >= 0 && !allowed.empty() &&
        std::none_of(allowed.begin(), allowed.end(), [&](const Ipv4Net& net) { return net.contains(ntohl(from.sin_addr.s_addr)); })) {
      receiver.onRefusedSender();
      errno = EAGAIN;  // nothing for the deframer; the next datagram on the next wake-up
      return -1;
    }
    return n;
  }
  std::string openFd() override { return openSocket(); }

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
      return errnoText("bind " + where(), err);
    }
    fd = new_fd;
    return {};
  }

  std::string pollFailure(short revents) const override {
    return (revents & (POLLERR | POLLNVAL)) ? where() + ": socket error" : std::string();
  }

  UdpAngulationConfig config;
  sockaddr_in address{};
  std::vector<Ipv4Net> allowed;  // empty: any sender (a loopback bind)
};

}  // namespace

SerialAngulationSource::SerialAngulationSource(SerialAngulationConfig config)
    : AngulationLinkSource(std::make_unique<SerialLink>(std::move(config))) {
  impl_->tryOpen();
}

UdpAngulationSource::UdpAngulationSource(UdpAngulationConfig config)
    : AngulationLinkSource([&] {
        const sockaddr_in bind_to = bindAddressOf(config);
        std::vector<Ipv4Net> allowed = parseAllowList(config.allow);
        return std::make_unique<UdpLink>(std::move(config), bind_to, std::move(allowed));
      }()) {}

std::uint16_t UdpAngulationSource::boundPort() const {
  return ntohs(static_cast<const UdpLink&>(*impl_).address.sin_port);
}

}  // namespace carmd::drivers
