#pragma once
// The status and control API, its metrics and its web page, served by
// cpp-httplib (Debian's libcpp-httplib) on its own threads. It reads what the
// run publishes (Live: status snapshots, the preview encoder) and sends changes
// through Live::control; nothing it does waits on the frame loop or makes the
// loop wait. docs/http-api.md lists the routes.
//
// Security: state-changing requests need the token of http.token_file
// (Authorization: Bearer); a request whose Origin is not this server's is
// refused (403), and on loopback so is one whose Host is not a loopback name
// (DNS rebinding); beyond loopback it serves only with TLS or
// http.allow_plain_remote.
#include <atomic>
#include <memory>
#include <string>
#include <thread>

#include "daemon/http_options.hpp"
#include "daemon/live.hpp"

namespace httplib {
class Server;
struct Request;
}

namespace carmd {

// The token file's token: read, or created (0600) when missing. Throws
// ConfigError naming http.token_file when it cannot be made or others may read it.
std::string loadOrCreateToken(const HttpOptions& options);
// The file loadOrCreateToken uses (resolving "").
std::string tokenPath(const HttpOptions& options);
bool isLoopbackAddress(const std::string& address);

class HttpServer {
 public:
  // Checks the bind policy and the token (ConfigError), then listens on its own
  // thread; a port in use is retried with backoff (logged), not fatal.
  HttpServer(const HttpOptions& options, Live& live);
  ~HttpServer();
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  void stop();

 private:
  void routes();
  void serve();
  bool tokenIn(const httplib::Request& req) const;  // carries this server's token

  HttpOptions options_;
  Live& live_;
  std::string token_;
  std::unique_ptr<httplib::Server> server_;
  std::atomic<bool> stopping_{false};
  std::atomic<bool> finished_{false};  // serve() returned
  std::atomic<int> streams_{0};
  std::thread thread_;
};

}  // namespace carmd
