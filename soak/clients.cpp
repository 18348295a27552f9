#include "soak/clients.hpp"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>

#include "core/time.hpp"

namespace carmd::soak {
namespace {

sockaddr_in loopback(std::uint16_t port) {
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(port);
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  return a;
}

double msSince(TimeNs t0) { return static_cast<double>(monotonicNowNs() - t0) / kNsPerMs; }

// Reads into `got` until `want` bytes or the deadline; false at the deadline or EOF.
bool readUntil(int fd, std::string& got, std::size_t want, TimeNs deadline, const char* stop_at = nullptr) {
  char buf[4096];
  while (got.size() < want && !(stop_at && got.find(stop_at) != std::string::npos)) {
    const TimeNs left = deadline - monotonicNowNs();
    if (left <= 0) return false;
    pollfd p{fd, POLLIN, 0};
    if (poll(&p, 1, static_cast<int>(left / kNsPerMs) + 1) <= 0) continue;
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) return false;
    got.append(buf, static_cast<std::size_t>(n));
  }
  return true;
}

}  // namespace

Connection::Connection(std::uint16_t port) {
  fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd_ < 0) return;
  const sockaddr_in a = loopback(port);
  if (::connect(fd_, reinterpret_cast<const sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd_);
    fd_ = -1;
  }
}

Connection::~Connection() {
  if (fd_ >= 0) ::close(fd_);
}

Connection::Connection(Connection&& other) noexcept : fd_(other.fd_) { other.fd_ = -1; }

bool Connection::send(const std::string& bytes) {
  if (fd_ < 0) return false;
  return ::send(fd_, bytes.data(), bytes.size(), MSG_NOSIGNAL | MSG_DONTWAIT) == static_cast<ssize_t>(bytes.size());
}

std::optional<double> probeHttpMs(std::uint16_t port, std::chrono::milliseconds limit) {
  const TimeNs t0 = monotonicNowNs();
  const TimeNs deadline = t0 + std::chrono::duration_cast<std::chrono::nanoseconds>(limit).count();
  while (monotonicNowNs() < deadline) {
    Connection c(port);
    if (c.open() && c.send("GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")) {
      std::string got;
      readUntil(c.fd(), got, 1 << 20, deadline, "\r\n");
      if (got.starts_with("HTTP/1.1 200")) return msSince(t0);
    }
    ::usleep(20'000);
  }
  return std::nullopt;
}

std::optional<double> probeIgtlMs(std::uint16_t port, std::chrono::milliseconds limit) {
  const TimeNs t0 = monotonicNowNs();
  const TimeNs deadline = t0 + std::chrono::duration_cast<std::chrono::nanoseconds>(limit).count();
  while (monotonicNowNs() < deadline) {
    Connection c(port);
    std::string got;
    if (c.open() && readUntil(c.fd(), got, 58, deadline)) return msSince(t0);
    ::usleep(20'000);
  }
  return std::nullopt;
}

std::uint16_t freePort(bool udp) {
  const int fd = ::socket(AF_INET, (udp ? SOCK_DGRAM : SOCK_STREAM) | SOCK_CLOEXEC, 0);
  if (fd < 0) throw std::runtime_error(std::string("socket: ") + std::strerror(errno));
  sockaddr_in a = loopback(0);
  socklen_t len = sizeof a;
  if (::bind(fd, reinterpret_cast<const sockaddr*>(&a), sizeof a) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
    ::close(fd);
    throw std::runtime_error(std::string("bind 127.0.0.1:0: ") + std::strerror(errno));
  }
  ::close(fd);
  return ntohs(a.sin_port);
}

}  // namespace carmd::soak
