#pragma once
// The OpenIGTLink server (docs/openigtlink.md): navigation workstations such as
// 3D Slicer connect (several at once) and receive, stamped with each frame's own
// capture time, the composited frame (IMAGE carmd-overlay, and carmd-fluoro the
// raw frame when asked), placed where the detector is; the registration, mirror
// and source poses (TRANSFORM); every device's state (STATUS); the run's state
// (STRING carmd-state, JSON); and the vessel model once per connection
// (POLYDATA carmd-model). They may send the spot of interest (TRANSFORM or POINT
// named carmd-soi), GET_ queries and STT_/STP_ streaming control.
//
// One thread, one poll() loop over the listening socket, the clients and the
// feed's eventfd; packing happens here, never on the frame path. Each client has
// a bounded queue, one entry per stream (newest wins, the replaced one counted);
// a client that takes nothing for client_timeout_s, sends an oversize body or
// closes is dropped. Loopback only: OpenIGTLink has no authentication.
#include <atomic>
#include <memory>
#include <thread>

#include "daemon/igtl_options.hpp"
#include "daemon/live.hpp"

namespace carmd {

class IgtlServer {
 public:
  // Checks the bind policy (ConfigError naming igtl.address), then serves on its
  // own thread; a port in use is retried with backoff (logged), not fatal.
  IgtlServer(const IgtlOptions& options, Live& live);
  ~IgtlServer();
  IgtlServer(const IgtlServer&) = delete;
  IgtlServer& operator=(const IgtlServer&) = delete;
  void stop();

 private:
  class Loop;
  std::unique_ptr<Loop> loop_;
  std::thread thread_;
};

}  // namespace carmd
