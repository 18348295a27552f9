#include "drivers/angulation_sender.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <system_error>

#include "drivers/raw_serial.hpp"

namespace carmd::drivers {
namespace {

[[noreturn]] void throwErrno(const std::string& what) { throw std::system_error(errno, std::generic_category(), what); }

}  // namespace

// ---- Senders ---------------------------------------------------------------------

void AngulationSender::sendFrame(const std::vector<std::uint8_t>& frame) {
  if (key_) sendBytes(encodeAuthenticatedFrame(*key_, auth_clock_.next(), frame));
  else sendBytes(frame);
}

void AngulationSender::sendSample(const Angulation& angulation, std::uint64_t carm_time_us, bool valid) {
  sendFrame(encodeSampleFrame({sequence_, carm_time_us, angulation, valid}));
  ++sequence_;
}

void AngulationSender::sendHeartbeat(std::uint64_t carm_time_us, std::uint16_t status) {
  sendFrame(encodeHeartbeatFrame({sequence_, carm_time_us, status}));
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
