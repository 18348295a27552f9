#pragma once
// [igtl]: the OpenIGTLink server's settings (daemon/igtl_server.hpp).
#include <string>

#include "core/options.hpp"

namespace carmd {

struct IgtlOptions {
  bool enabled = true;
  // OpenIGTLink has no authentication: the server listens on loopback only, and a
  // workstation elsewhere reaches it through an authenticated tunnel (ssh -L).
  std::string address = "127.0.0.1";
  int port = 18944;           // 0: any free port (the log says which)
  int max_clients = 8;        // connections beyond are refused (counted)
  double image_fps = 15.0;    // IMAGE messages per client per second, at most
  bool stream_on_connect = true;  // a client gets the streams at once; false: only what it asks (GET_, STT_)
  bool send_fluoro = false;   // also the raw frame as IMAGE carmd-fluoro (8/16-bit grey)
  int max_body_kib = 1024;    // an incoming message's body above this drops its client
  double client_timeout_s = 10.0;  // a client whose queue does not drain for this long is dropped

  template <class V>
  void visitFields(V& v) {
    v.field("enabled", enabled, "serve OpenIGTLink (3D Slicer and other navigation systems)");
    v.field("address", address, "listen address: loopback only (OpenIGTLink has no authentication; tunnel it)");
    v.field("port", port, "TCP port (18944: Slicer's default); 0: any free one (logged)", Range{0, 65535});
    v.field("max_clients", max_clients, "clients connected at once; more are refused", Range{1, 64});
    v.field("image_fps", image_fps, "IMAGE messages sent to each client per second, at most", Range{0.5, 60});
    v.field("stream_on_connect", stream_on_connect,
            "stream images, poses, states and statuses to a client from its connect (as Slicer expects); "
            "false: only what it asks for with GET_ and STT_");
    v.field("send_fluoro", send_fluoro, "also send the raw frame as IMAGE carmd-fluoro");
    v.field("max_body_kib", max_body_kib, "largest incoming message body (KiB); a larger one drops the client",
            Range{1, 65536});
    v.field("client_timeout_s", client_timeout_s,
            "a client that takes nothing from its queue for this long is dropped", Range{1, 600});
  }
};

}  // namespace carmd
