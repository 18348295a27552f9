#pragma once
// [http]: the status and control API's settings (daemon/http_server.hpp).
#include <string>

#include "core/options.hpp"

namespace carmd {

struct HttpOptions {
  bool enabled = true;
  std::string address = "127.0.0.1";
  int port = 8080;  // 0: any free port (the log says which)
  // The control token: state-changing requests carry it (Authorization: Bearer).
  // Empty: $STATE_DIRECTORY/http-token under systemd, else
  // $XDG_STATE_HOME/carmd/http-token (~/.local/state). Created 0600 when missing.
  std::string token_file;
  std::string tls_cert, tls_key;      // PEM files; both set: HTTPS
  bool allow_plain_remote = false;    // serve plain HTTP beyond loopback anyway
  double preview_fps = 10.0;          // /api/frame.jpg and the MJPEG stream, at most
  int preview_quality = 80;           // JPEG quality
  int max_streams = 4;                // MJPEG clients at once

  template <class V>
  void visitFields(V& v) {
    v.field("enabled", enabled, "serve the status API, metrics and the web page");
    v.field("address", address, "listen address: loopback unless TLS is set or allow_plain_remote");
    v.field("port", port, "TCP port; 0: any free one (logged)", Range{0, 65535});
    v.field("token_file", token_file,
            "control token file (0600, created when missing); \"\": $STATE_DIRECTORY/http-token, "
            "else ~/.local/state/carmd/http-token");
    v.field("tls_cert", tls_cert, "PEM certificate: serve HTTPS (with tls_key)");
    v.field("tls_key", tls_key, "PEM private key of tls_cert");
    v.field("allow_plain_remote", allow_plain_remote,
            "serve plain HTTP on a non-loopback address (the token crosses the network in clear)");
    v.field("preview_fps", preview_fps, "preview frames encoded per second at most", Range{0.5, 60});
    v.field("preview_quality", preview_quality, "JPEG quality of the preview", Range{10, 100});
    v.field("max_streams", max_streams, "MJPEG stream clients at once", Range{1, 32});
  }
};

}  // namespace carmd
