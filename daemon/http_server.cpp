#include "daemon/http_server.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <sys/random.h>
#include <sys/stat.h>
#include <unistd.h>

#include <httplib.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/device_status.hpp"
#include "core/secret_file.hpp"
#include "daemon/control_requests.hpp"
#include "daemon/status_api.hpp"
#include "daemon/web_assets.hpp"

namespace carmd {
namespace fs = std::filesystem;
using nlohmann::json;

std::string tokenPath(const HttpOptions& options) {
  if (!options.token_file.empty()) return options.token_file;
  if (const char* state = std::getenv("STATE_DIRECTORY"); state && *state) {
    const std::string all(state);
    return all.substr(0, all.find(':')) + "/http-token";  // the first of StateDirectory='s
  }
  if (const char* xdg = std::getenv("XDG_STATE_HOME"); xdg && *xdg) return std::string(xdg) + "/carmd/http-token";
  const char* home = std::getenv("HOME");
  if (!home || !*home)
    throw ConfigError("http.token_file: not set, and no HOME (or STATE_DIRECTORY) to keep the token under");
  return std::string(home) + "/.local/state/carmd/http-token";
}

std::string loadOrCreateToken(const HttpOptions& options) {
  const std::string path = tokenPath(options);
  const auto fail = [&](const std::string& why) { return ConfigError("http.token_file " + path + ": " + why); };
  // A missing token is made; an existing one must be private (core/secret_file.hpp).
  std::error_code exists_ec;
  if (!fs::exists(fs::symlink_status(path, exists_ec))) {
    // Written whole to a private new file, then linked into place: a second carmd
    // starting at the same moment reads a complete token, the first one's.
    const fs::path dir = fs::path(path).parent_path();
    std::error_code ec;
    if (!dir.empty() && !fs::exists(dir)) {
      fs::create_directories(dir, ec);
      if (ec) throw fail("cannot make its directory: " + ec.message());
      fs::permissions(dir, fs::perms::owner_all, ec);
    }
    unsigned char raw[32];
    if (getrandom(raw, sizeof raw, 0) != static_cast<ssize_t>(sizeof raw)) throw fail("no random bytes for a token");
    std::string token;
    for (unsigned char b : raw) token += fmt::format("{:02x}", b);
    const std::string tmp = path + fmt::format(".{}.tmp", ::getpid());
    const int out = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0600);
    if (out < 0) throw fail(std::string("cannot create: ") + std::strerror(errno));
    const std::string line = token + "\n";
    const bool ok = ::write(out, line.data(), line.size()) == static_cast<ssize_t>(line.size()) && ::fsync(out) == 0;
    ::close(out);
    const int linked = ok ? ::link(tmp.c_str(), path.c_str()) : -1;
    const int link_errno = errno;
    ::unlink(tmp.c_str());
    if (!ok) throw fail("cannot write the new token");
    if (linked == 0) {
      spdlog::info("http: created the control token in {}", path);
      return token;
    }
    if (link_errno != EEXIST) throw fail(std::string("cannot create: ") + std::strerror(link_errno));
  }
  std::string text;
  try {
    text = readPrivateFile(path, "http.token_file " + path);
  } catch (const std::runtime_error& e) {
    throw ConfigError(e.what());
  }
  std::istringstream in(text);
  std::string token;
  if (!(in >> token) || token.size() < 16) throw fail("holds no token (at least 16 characters on its first line)");
  return token;
}

bool isLoopbackAddress(const std::string& address) {
  if (address == "localhost") return true;
  in_addr v4{};
  if (inet_pton(AF_INET, address.c_str(), &v4) == 1) return (ntohl(v4.s_addr) >> 24) == 127;
  in6_addr v6{};
  return inet_pton(AF_INET6, address.c_str(), &v6) == 1 && IN6_IS_ADDR_LOOPBACK(&v6);
}

namespace {

// Equal, in time that does not depend on where they differ.
bool sameSecret(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (std::size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

void reply(httplib::Response& res, int status, const json& body) {
  res.status = status;
  res.set_content(body.dump(), "application/json");
}

void error(httplib::Response& res, int status, const std::string& message, const std::string& field = {}) {
  json body = {{"error", message}};
  if (!field.empty()) body["field"] = field;
  reply(res, status, body);
}

// The host name of a Host header, without its port ("[::1]:8080" -> "[::1]").
std::string hostName(const std::string& host) {
  if (!host.empty() && host.front() == '[') return host.substr(0, host.find(']') + 1);
  return host.substr(0, host.find(':'));
}

StatusInputs statusInputs(Live& live) {
  return {live.status.snapshot(), live.status.devices(), live.status.deviceStates(), live.preview.counters(),
          live.igtl.stats(), monotonicNowNs()};
}

}  // namespace

HttpServer::HttpServer(const HttpOptions& options, Live& live) : options_(options), live_(live) {
  const bool tls = !options.tls_cert.empty() || !options.tls_key.empty();
  if (tls && (options.tls_cert.empty() || options.tls_key.empty()))
    throw ConfigError("http.tls_cert and http.tls_key: set both for HTTPS, or neither");
  if (!isLoopbackAddress(options.address) && !tls && !options.allow_plain_remote)
    throw ConfigError("http.address " + options.address +
                      ": beyond loopback carmd serves only HTTPS (http.tls_cert, http.tls_key), or plain HTTP "
                      "with http.allow_plain_remote = true");
  token_ = loadOrCreateToken(options);
  if (tls) {
    for (const std::string* f : {&options.tls_cert, &options.tls_key})
      if (!fs::is_regular_file(*f)) throw ConfigError("http TLS file " + *f + ": not found");
    auto ssl = std::make_unique<httplib::SSLServer>(options.tls_cert.c_str(), options.tls_key.c_str());
    if (!ssl->is_valid()) throw ConfigError("http.tls_cert " + options.tls_cert + " / http.tls_key " +
                                            options.tls_key + ": not a usable certificate and key (PEM)");
    server_ = std::move(ssl);
  } else {
    server_ = std::make_unique<httplib::Server>();
  }
  // Every stream may hold a thread; the rest answer requests.
  const std::size_t threads = static_cast<std::size_t>(options.max_streams) + 8;
  server_->new_task_queue = [threads] { return new httplib::ThreadPool(threads); };
  // Small requests, short waits: a slow or idle client holds a thread briefly.
  server_->set_payload_max_length(16 * 1024);
  server_->set_read_timeout(2, 0);
  server_->set_write_timeout(5, 0);
  server_->set_keep_alive_timeout(2);
  routes();
  thread_ = std::thread([this] { serve(); });
}

HttpServer::~HttpServer() { stop(); }

void HttpServer::stop() {
  if (stopping_.exchange(true)) return;
  // The server may be between bind and listen, where stop() does not reach it yet.
  // Its pool waits for open connections; a client that holds one (a slow or stuck
  // peer) must not hold up the daemon's stop beyond a few seconds.
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(3);
  while (!finished_ && std::chrono::steady_clock::now() < give_up) {
    server_->stop();
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  if (finished_) {
    thread_.join();
    return;
  }
  // Left to the process's exit: a thread still reading a request touches only the
  // server, which is kept (leaked) for it.
  spdlog::warn("http: connections still open at stop; not waiting for them");
  thread_.detach();
  (void)server_.release();
}

void HttpServer::serve() {
  Backoff backoff(BackoffOptions{std::chrono::milliseconds(250), std::chrono::milliseconds(5000)});
  const std::string scheme = options_.tls_cert.empty() ? "http" : "https";
  bool warned = false;
  while (!stopping_) {
    int port = options_.port;
    bool bound = false;
    if (port == 0) {
      port = server_->bind_to_any_port(options_.address);
      bound = port > 0;
    } else {
      bound = server_->bind_to_port(options_.address, port);
    }
    if (bound) {
      spdlog::info("http: web page and API on {}://{}:{}/ (control token in {})", scheme,
                   options_.address.find(':') != std::string::npos ? "[" + options_.address + "]" : options_.address,
                   port, tokenPath(options_));
      backoff.reset();
      warned = false;
      server_->listen_after_bind();  // until stop()
      continue;
    }
    if (!warned)
      spdlog::warn("http: cannot listen on {}:{} ({}); retrying", options_.address, options_.port,
                   std::strerror(errno));
    warned = true;
    const auto wait = backoff.next();
    for (auto waited = std::chrono::milliseconds(0); waited < wait && !stopping_; waited += std::chrono::milliseconds(50))
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  finished_ = true;
}

bool HttpServer::tokenIn(const httplib::Request& req) const {
  const std::string auth = req.get_header_value("Authorization");
  const std::string prefix = "Bearer ";
  return auth.rfind(prefix, 0) == 0 && sameSecret(auth.substr(prefix.size()), token_);
}

void HttpServer::routes() {
  httplib::Server& s = *server_;
  const bool loopback = isLoopbackAddress(options_.address);
  const std::string scheme = options_.tls_cert.empty() ? "http" : "https";

  // Every request: a loopback server answers only loopback host names (a page
  // whose name was rebound to 127.0.0.1 is not ours), and a browser's Origin must
  // be this server's own.
  s.set_pre_routing_handler([this, loopback, scheme](const httplib::Request& req, httplib::Response& res) {
    const std::string host = req.get_header_value("Host");
    if (loopback && !host.empty()) {
      const std::string name = hostName(host);
      if (name != "localhost" && name != "[::1]" && !isLoopbackAddress(name)) {
        error(res, 403, "Host " + host + " is not this server's (loopback) name");
        return httplib::Server::HandlerResponse::Handled;
      }
    }
    // One representation per request: a Range (many ranges of one frame) is refused.
    if (req.has_header("Range")) {
      error(res, 416, "ranges are not served");
      return httplib::Server::HandlerResponse::Handled;
    }
    if (req.has_header("Origin")) {
      const std::string origin = req.get_header_value("Origin");
      if (host.empty() || origin != scheme + "://" + host) {
        error(res, 403, "Origin " + origin + " is not this server's");
        return httplib::Server::HandlerResponse::Handled;
      }
    }
    // Beyond loopback the pictures and the status are the patient's: the token is
    // needed to read them too (the page itself carries nothing).
    if (!loopback && (req.path.rfind("/api/", 0) == 0 || req.path == "/metrics") && !tokenIn(req)) {
      res.set_header("WWW-Authenticate", "Bearer realm=\"carmd\"");
      error(res, 401, "beyond loopback every request needs the control token (Authorization: Bearer)");
      return httplib::Server::HandlerResponse::Handled;
    }
    return httplib::Server::HandlerResponse::Unhandled;
  });

  const auto authorised = [this](const httplib::Request& req, httplib::Response& res) {
    if (tokenIn(req)) return true;
    const std::string auth = req.get_header_value("Authorization");
    res.set_header("WWW-Authenticate", "Bearer realm=\"carmd\"");
    error(res, 401, auth.empty() ? "this request changes the run: it needs the control token (Authorization: Bearer)"
                                 : "wrong control token");
    return false;
  };

  s.Get("/api/status", [this](const httplib::Request&, httplib::Response& res) {
    reply(res, 200, statusJson(statusInputs(live_)));
  });
  s.Get("/metrics", [this](const httplib::Request&, httplib::Response& res) {
    res.set_content(metricsText(statusInputs(live_)), "text/plain; version=0.0.4; charset=utf-8");
  });
  s.Get("/api/settings", [this](const httplib::Request&, httplib::Response& res) {
    json out = json::object();
    const auto keys = configKeys();
    for (const std::string& key : liveConfigKeys()) {
      json k = {{"value", jsonValue(live_.control.value(key))}};
      for (const ConfigKey& ck : keys)
        if (ck.key == key) {
          k["doc"] = ck.doc;
          k["choices"] = ck.choices;
          if (ck.kind == OptionKind::Number || ck.kind == OptionKind::Integer)
            k["range"] = {ck.range.min, ck.range.max};
        }
      out[key] = k;
    }
    reply(res, 200, out);
  });
  s.Post("/api/settings", [this, authorised](const httplib::Request& req, httplib::Response& res) {
    if (!authorised(req, res)) return;
    const HttpReply r = postSettings(live_.control, req.body);
    res.status = r.status;
    res.set_content(r.body, "application/json");
  });
  s.Post("/api/mirror", [this, authorised](const httplib::Request& req, httplib::Response& res) {
    if (!authorised(req, res)) return;
    const HttpReply r = postMirror(live_.control, req.body);
    res.status = r.status;
    res.set_content(r.body, "application/json");
  });

  s.Get("/api/frame.jpg", [this](const httplib::Request& req, httplib::Response& res) {
    // The newest preview (?after=N: newer than preview number N); the first
    // request of a while waits for one to be made.
    const std::uint64_t after = req.has_param("after") ? std::strtoull(req.get_param_value("after").c_str(), nullptr, 10) : 0;
    if (auto jpeg = live_.preview.waitNewer(after, std::chrono::seconds(3))) {
      res.set_header("Cache-Control", "no-store");
      res.set_header("X-Carmd-Seq", std::to_string(jpeg->seq));
      res.set_header("X-Carmd-Number", std::to_string(jpeg->number));
      res.set_content(*jpeg->bytes, "image/jpeg");
    } else {
      error(res, 503, "no frame yet");
    }
  });
  s.Get("/api/stream.mjpg", [this](const httplib::Request& req, httplib::Response& res) {
    if (streams_.fetch_add(1) >= options_.max_streams) {
      streams_.fetch_sub(1);
      return error(res, 503, fmt::format("{} preview streams are open (http.max_streams)", options_.max_streams));
    }
    // ?frames=N ends the stream after N frames (a bounded look).
    const long limit = req.has_param("frames") ? std::max(1L, std::atol(req.get_param_value("frames").c_str())) : 0;
    res.set_header("Cache-Control", "no-store");
    auto sent = std::make_shared<std::uint64_t>(0);
    auto count = std::make_shared<long>(0);
    res.set_content_provider(
        "multipart/x-mixed-replace; boundary=carmdframe",
        [this, sent, count, limit](std::size_t, httplib::DataSink& sink) {
          while (!stopping_) {
            auto jpeg = live_.preview.waitNewer(*sent, std::chrono::seconds(1));
            if (!sink.is_writable()) return false;
            if (!jpeg) continue;
            *sent = jpeg->number;
            const std::string head = fmt::format(
                "--carmdframe\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\nX-Carmd-Seq: {}\r\n\r\n",
                jpeg->bytes->size(), jpeg->seq);
            if (!sink.write(head.data(), head.size()) || !sink.write(jpeg->bytes->data(), jpeg->bytes->size()) ||
                !sink.write("\r\n", 2))
              return false;
            if (limit > 0 && ++*count >= limit) {
              sink.done();
              return true;
            }
          }
          return false;
        },
        [this](bool) { streams_.fetch_sub(1); });
  });

  s.Get(R"(/(|index\.html|[a-z_]+\.(js|css)))", [](const httplib::Request& req, httplib::Response& res) {
    const WebAsset* asset = webAsset(req.path == "/" ? "/index.html" : req.path);
    if (!asset) return error(res, 404, "no such page: " + req.path);
    res.set_header("Cache-Control", "no-cache");
    // The page loads nothing from elsewhere, and no other site may frame it.
    res.set_header("Content-Security-Policy",
                   "default-src 'self'; img-src 'self' blob: data:; style-src 'self'; script-src 'self'; "
                   "connect-src 'self'; frame-ancestors 'none'");
    res.set_header("X-Content-Type-Options", "nosniff");
    res.set_content(std::string(asset->body), std::string(asset->content_type).c_str());
  });
}

}  // namespace carmd
