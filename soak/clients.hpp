#pragma once
// The soak's clients of the run's servers: misbehaving ones that hold connections
// open (slow, dead) for as long as a fault lasts, and the probes that say when a
// server answers again. Plain sockets on loopback, so the misbehaviour is exact.
#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace carmd::soak {

// A TCP connection to 127.0.0.1:port; closed when it goes. connect() failing leaves it closed.
class Connection {
 public:
  explicit Connection(std::uint16_t port);
  ~Connection();
  Connection(Connection&& other) noexcept;
  Connection& operator=(Connection&&) = delete;
  Connection(const Connection&) = delete;
  bool open() const { return fd_ >= 0; }
  bool send(const std::string& bytes);  // false once the server closed it
  int fd() const { return fd_; }

 private:
  int fd_ = -1;
};

// GET /api/status over a fresh connection: the time until a 200 arrived, or none
// within `limit`.
std::optional<double> probeHttpMs(std::uint16_t port, std::chrono::milliseconds limit);
// A fresh OpenIGTLink connection: the time until a whole message header (58 bytes)
// arrived (the server streams on connect), or none within `limit`.
std::optional<double> probeIgtlMs(std::uint16_t port, std::chrono::milliseconds limit);

// A free TCP (or UDP) port on loopback, as the kernel hands one out now.
std::uint16_t freePort(bool udp);

}  // namespace carmd::soak
