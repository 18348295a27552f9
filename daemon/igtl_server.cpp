#include "daemon/igtl_server.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <spdlog/spdlog.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <deque>
#include <list>
#include <map>
#include <netdb.h>
#include <nlohmann/json.hpp>

#include "core/device_status.hpp"
#include "daemon/http_server.hpp"
#include "daemon/igtl_messages.hpp"
#include "daemon/igtl_reader.hpp"

namespace carmd {
namespace {

using Bytes = std::shared_ptr<const std::string>;

constexpr const char* kOverlay = "carmd-overlay";
constexpr const char* kFluoro = "carmd-fluoro";
constexpr const char* kRegistration = "carmd-registration";
constexpr const char* kMirror = "carmd-mirror";
constexpr const char* kSource = "carmd-source";
constexpr const char* kState = "carmd-state";
constexpr const char* kModel = "carmd-model";
constexpr const char* kSoi = "carmd-soi";
constexpr TimeNs kStatusPeriodNs = kNsPerS;
constexpr TimeNs kImageWaitNs = 3 * kNsPerS;  // a GET_IMAGE before any picture waits this long for one
constexpr int kTickMs = 100;
constexpr double kMaxPatientMm = 10'000.0;        // a spot of interest farther out is no patient's
constexpr std::size_t kMaxReadPerWake = 256 * 1024;  // one client's bytes per poll turn: the others get theirs

// What a client can repeat at will is logged the 1st, 10th, 100th... time.
bool worthLogging(std::uint64_t n) {
  while (n >= 10 && n % 10 == 0) n /= 10;
  return n == 1;
}

Bytes shared(std::string s) { return std::make_shared<const std::string>(std::move(s)); }

igtl::StatusCode statusCode(DeviceState s) {
  switch (s) {
    case DeviceState::Running: return igtl::StatusCode::Ok;
    case DeviceState::Opening:
    case DeviceState::Reopening: return igtl::StatusCode::NotReady;
    case DeviceState::NoSignal: return igtl::StatusCode::TimeOut;
    case DeviceState::Lost: return igtl::StatusCode::HardwareFailure;
    case DeviceState::Closed: return igtl::StatusCode::Disabled;
    case DeviceState::Stopped: return igtl::StatusCode::ShuttingDown;
  }
  return igtl::StatusCode::NotReady;
}

// A device's STATUS name: "carmd-" and its role, within the header's 20 bytes.
std::string statusName(const std::string& role) { return ("carmd-" + role).substr(0, 20); }

// Whether the registration may be given out as good: only what is drawn live.
bool registrationLive(const FrameRecord& r) {
  return r.state == OverlayState::Live && r.registration.shown.status != RegistrationStatus::Failed;
}

nlohmann::json stateJson(const FrameRecord& r) {
  nlohmann::json j = {{"seq", r.seq},
                      {"t_capture_ns", r.t_capture_ns},
                      {"overlay", toString(r.state)},
                      {"reason", r.reason},
                      {"registration",
                       {{"status", toString(r.registration.shown.status)},
                        {"residual_px", r.registration.shown.residual_px ? nlohmann::json(*r.registration.shown.residual_px)
                                                                         : nlohmann::json()},
                        {"last_attempt", toString(r.registration.last_attempt.status)},
                        {"reason", r.registration.last_attempt.reason}}},
                      {"soi_mm", {r.soi_mm.x(), r.soi_mm.y(), r.soi_mm.z()}},
                      {"frame", "LPS"}};
  if (r.angulation) {
    const Angulation& a = r.angulation->value;
    j["angulation"] = {{"primary_deg", a.primary_deg}, {"secondary_deg", a.secondary_deg}, {"sid_mm", a.sid_mm},
                       {"sod_mm", a.sod_mm}};
  }
  if (!r.plane.empty()) j["plane"] = r.plane;
  return j;
}

std::string peerName(const sockaddr_storage& a) {
  char host[INET6_ADDRSTRLEN] = "?";
  int port = 0;
  if (a.ss_family == AF_INET) {
    const auto* in = reinterpret_cast<const sockaddr_in*>(&a);
    inet_ntop(AF_INET, &in->sin_addr, host, sizeof host);
    port = ntohs(in->sin_port);
  } else if (a.ss_family == AF_INET6) {
    const auto* in = reinterpret_cast<const sockaddr_in6*>(&a);
    inet_ntop(AF_INET6, &in->sin6_addr, host, sizeof host);
    port = ntohs(in->sin6_port);
  }
  return std::string(host) + ":" + std::to_string(port);
}

}  // namespace

class IgtlServer::Loop {
 public:
  Loop(const IgtlOptions& options, Live& live)
      : options_(options), live_(live), stop_fd_(eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC)) {
    if (!isLoopbackAddress(options.address))
      throw ConfigError("igtl.address " + options.address +
                        ": OpenIGTLink has no authentication, so carmd serves it on loopback only; "
                        "reach it from a workstation through an authenticated tunnel (ssh -L 18944:127.0.0.1:18944)");
    if (stop_fd_ < 0) throw RuntimeFailure(std::string("eventfd: ") + std::strerror(errno), "igtl");
  }
  ~Loop() {
    for (Client& c : clients_) ::close(c.fd);
    if (listen_fd_ >= 0) ::close(listen_fd_);
    ::close(stop_fd_);
  }
  void stop() {
    const std::uint64_t one = 1;
    [[maybe_unused]] const ssize_t n = ::write(stop_fd_, &one, sizeof one);
  }
  void run();

 private:
  struct Out {
    std::string key;  // the stream: "TYPE:name"
    Bytes bytes;
    std::size_t offset = 0;  // sent so far (an entry being sent is never replaced)
  };
  struct Client {
    Client(int socket, std::size_t max_body, TimeNs now) : fd(socket), reader(max_body), t_progress_ns(now) {}
    int fd = -1;
    IgtlClientStats stats;
    igtl::Reader reader;
    std::deque<Out> queue;
    TimeNs t_progress_ns = 0;  // last byte taken, or the queue empty
    bool model_sent = false;
    bool statuses = true, strings = true;
    std::optional<TimeNs> image_asked_ns;  // a GET_IMAGE waiting for the first picture
    bool asked_fluoro = false;              // ... of carmd-fluoro
    std::uint64_t soi_moves = 0;
    bool closed_by_peer = false;
    bool drop = false;
    std::string why;
  };

  bool listen();
  void accept(TimeNs now);
  void read(Client& c);
  void handle(Client& c, const igtl::Message& m);
  void write(Client& c, TimeNs now);
  void enqueue(Client& c, const std::string& key, Bytes bytes);
  void frame(const IgtlTake& take);
  void sendStatuses(Client& c);
  void sendTransforms(Client& c, const std::string& only = {});
  void tick(TimeNs now);
  void drop(Client& c, std::string why) {
    if (!c.drop) c.why = std::move(why);
    c.drop = true;
  }
  void publish();

  IgtlOptions options_;
  Live& live_;
  int stop_fd_;
  int listen_fd_ = -1;
  int port_ = 0;
  std::list<Client> clients_;
  IgtlStats stats_;
  // The newest of each, for GET_ answers and new clients.
  std::optional<FrameRecord> record_;
  Bytes overlay_, fluoro_, state_;
  std::map<std::string, Bytes> transforms_;  // name -> message
  std::map<std::string, Bytes> statuses_;    // name -> message
  TimeNs t_statuses_ns_ = 0;
  TimeNs t_published_ns_ = 0;
  std::size_t published_clients_ = 0;
  TimeNs accept_paused_until_ns_ = 0;
  std::shared_ptr<const VesselModel> packed_model_;  // the model model_bytes_ holds
  Bytes model_bytes_;
};

bool IgtlServer::Loop::listen() {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_NUMERICSERV | AI_PASSIVE;
  addrinfo* res = nullptr;
  const std::string service = std::to_string(options_.port);
  if (getaddrinfo(options_.address.c_str(), service.c_str(), &hints, &res) != 0 || !res) return false;
  const int fd = ::socket(res->ai_family, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  const int yes = 1;
  bool ok = fd >= 0 && setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes) == 0 &&
            ::bind(fd, res->ai_addr, res->ai_addrlen) == 0 && ::listen(fd, 16) == 0;
  const int saved = errno;
  freeaddrinfo(res);
  if (!ok) {
    if (fd >= 0) ::close(fd);
    errno = saved;
    return false;
  }
  sockaddr_storage bound{};
  socklen_t len = sizeof bound;
  getsockname(fd, reinterpret_cast<sockaddr*>(&bound), &len);
  port_ = bound.ss_family == AF_INET6 ? ntohs(reinterpret_cast<sockaddr_in6*>(&bound)->sin6_port)
                                      : ntohs(reinterpret_cast<sockaddr_in*>(&bound)->sin_port);
  listen_fd_ = fd;
  spdlog::info("igtl: OpenIGTLink on {}:{}", options_.address, port_);
  return true;
}

void IgtlServer::Loop::accept(TimeNs now) {
  for (;;) {
    sockaddr_storage peer{};
    socklen_t len = sizeof peer;
    const int fd = ::accept4(listen_fd_, reinterpret_cast<sockaddr*>(&peer), &len, SOCK_NONBLOCK | SOCK_CLOEXEC);
    if (fd < 0) {
      if (errno == EMFILE || errno == ENFILE || errno == ENOBUFS || errno == ENOMEM) {
        spdlog::warn("igtl: cannot accept a client ({}); not accepting for a second", std::strerror(errno));
        accept_paused_until_ns_ = now + kNsPerS;  // the socket stays readable: poll would spin
      }
      return;
    }
    const std::string name = peerName(peer);
    if (static_cast<int>(clients_.size()) >= options_.max_clients) {
      ++stats_.refused;
      spdlog::warn("igtl: refused {}: {} clients already (igtl.max_clients)", name, clients_.size());
      ::close(fd);
      continue;
    }
    const int yes = 1, idle = 5, interval = 2, count = 3;
    const unsigned user_timeout_ms = static_cast<unsigned>(options_.client_timeout_s * 1000);
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &yes, sizeof yes);
    setsockopt(fd, SOL_SOCKET, SO_KEEPALIVE, &yes, sizeof yes);  // a peer gone without a word
    setsockopt(fd, IPPROTO_TCP, TCP_KEEPIDLE, &idle, sizeof idle);
    setsockopt(fd, IPPROTO_TCP, TCP_KEEPINTVL, &interval, sizeof interval);
    setsockopt(fd, IPPROTO_TCP, TCP_KEEPCNT, &count, sizeof count);
    setsockopt(fd, IPPROTO_TCP, TCP_USER_TIMEOUT, &user_timeout_ms, sizeof user_timeout_ms);
    Client& c = clients_.emplace_back(fd, static_cast<std::size_t>(options_.max_body_kib) * 1024, now);
    c.stats.peer = name;
    c.stats.t_connected_ns = now;
    c.stats.images = c.stats.transforms = c.statuses = c.strings = options_.stream_on_connect;
    ++stats_.accepted;
    spdlog::info("igtl: client {} connected ({} in all)", name, clients_.size());
    // What a new client gets at once: the model, the devices, the newest state and poses.
    if (c.statuses) sendStatuses(c);
    if (c.strings && state_) enqueue(c, std::string("STRING:") + kState, state_);
    if (c.stats.transforms) sendTransforms(c);
  }
}

void IgtlServer::Loop::read(Client& c) {
  char buf[65536];
  for (std::size_t taken = 0; taken < kMaxReadPerWake && !c.drop;) {
    const ssize_t n = ::recv(c.fd, buf, sizeof buf, 0);
    if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)) break;
    if (n < 0) return drop(c, std::strerror(errno));
    if (n > 0) {
      c.reader.feed(buf, static_cast<std::size_t>(n));
      taken += static_cast<std::size_t>(n);
    }
    try {  // framed as it comes: the buffer holds at most one message in the making
      while (auto m = c.reader.next()) handle(c, *m);
    } catch (const igtl::FramingError& e) {
      return drop(c, e.what());
    }
    if (n == 0) {
      c.closed_by_peer = true;
      return drop(c, "closed by the client");
    }
  }
}

void IgtlServer::Loop::handle(Client& c, const igtl::Message& m) {
  ++c.stats.received;
  const std::string& type = m.header.type;
  if (!m.crc_ok) {
    ++c.stats.crc_errors;
    if (worthLogging(c.stats.crc_errors))
      spdlog::warn("igtl: {}: a message with a bad CRC, skipped ({} so far)", c.stats.peer, c.stats.crc_errors);
    return;
  }
  if (m.malformed) {
    ++c.stats.malformed;
    if (worthLogging(c.stats.malformed))
      spdlog::warn("igtl: {}: a header version {} message whose body sizes do not add up, skipped ({} so far)",
                   c.stats.peer, m.header.version, c.stats.malformed);
    return;
  }
  auto stream = [&](const std::string& kind, bool on) {
    if (kind == "IMAGE") c.stats.images = on;
    else if (kind == "TRANSFORM") c.stats.transforms = on;
    else if (kind == "STATUS") c.statuses = on;
    else if (kind == "STRING") c.strings = on;
    else return false;
    return true;
  };
  if (type == "GET_IMAGE") {
    const bool fluoro = m.header.device == kFluoro;
    const Bytes& image = fluoro ? fluoro_ : overlay_;
    const std::string name = fluoro ? kFluoro : kOverlay;
    if (fluoro && !options_.send_fluoro)
      enqueue(c, "STATUS:" + name, shared(igtl::packStatus(name, wallClockFromMonotonicNs(monotonicNowNs()),
                                                          igtl::StatusCode::Disabled, "DISABLED",
                                                          "raw frames are not sent (igtl.send_fluoro = false)")));
    else if (image) enqueue(c, "IMAGE:" + name, image);
    else {  // answered by the next picture, or NOT_READY
      c.image_asked_ns = monotonicNowNs();
      c.asked_fluoro = fluoro;
    }
  } else if (type == "GET_STATUS") {
    sendStatuses(c);
  } else if (type == "GET_TRANSFORM") {
    sendTransforms(c, m.header.device);
  } else if (type == "GET_STRING") {
    if (state_) enqueue(c, std::string("STRING:") + kState, state_);
  } else if (type == "GET_POLYDATA") {
    c.model_sent = false;  // sent again by the next tick
  } else if (type.rfind("STT_", 0) == 0 || type.rfind("STP_", 0) == 0) {
    if (!stream(type.substr(4), type.rfind("STT_", 0) == 0)) ++c.stats.unknown;
  } else if ((type == "TRANSFORM" || type == "POINT") && m.header.device == kSoi) {
    std::optional<Eigen::Vector3d> soi;
    if (type == "TRANSFORM") {
      if (auto t = igtl::unpackTransform(m)) soi = t->block<3, 1>(0, 3);
    } else {
      soi = igtl::unpackPoint(m);
    }
    if (!soi || !soi->allFinite() || soi->cwiseAbs().maxCoeff() > kMaxPatientMm) {
      ++c.stats.malformed;
      if (worthLogging(c.stats.malformed))
        spdlog::warn("igtl: {}: {} carmd-soi unreadable or beyond {} mm, skipped ({} so far)", c.stats.peer, type,
                     kMaxPatientMm, c.stats.malformed);
      return;
    }
    live_.control.spotOfInterest(*soi);
    ++c.soi_moves;
    if (worthLogging(c.soi_moves))
      spdlog::info("igtl: {}: spot of interest moved to ({:.1f}, {:.1f}, {:.1f}) mm LPS ({} moves so far)",
                   c.stats.peer, soi->x(), soi->y(), soi->z(), c.soi_moves);
  } else if (type == "STATUS" || type == "TRANSFORM" || type == "POINT" || type == "STRING" ||
             type == "CAPABILITY") {
    // Known, and nothing for carmd to do (Slicer's connect STATUS, other nodes).
  } else {
    ++c.stats.unknown;
    spdlog::debug("igtl: {}: {} {} skipped (not a type carmd reads)", c.stats.peer, type, m.header.device);
  }
}

void IgtlServer::Loop::enqueue(Client& c, const std::string& key, Bytes bytes) {
  for (Out& o : c.queue)
    if (o.key == key && o.offset == 0) {
      o.bytes = std::move(bytes);
      ++c.stats.dropped;
      return;
    }
  if (c.queue.empty()) c.t_progress_ns = monotonicNowNs();
  c.queue.push_back({key, std::move(bytes), 0});
}

void IgtlServer::Loop::write(Client& c, TimeNs now) {
  while (!c.queue.empty()) {
    Out& o = c.queue.front();
    const ssize_t n = ::send(c.fd, o.bytes->data() + o.offset, o.bytes->size() - o.offset, MSG_NOSIGNAL);
    if (n < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) break;
      return drop(c, std::strerror(errno));
    }
    o.offset += static_cast<std::size_t>(n);
    c.stats.bytes_sent += static_cast<std::uint64_t>(n);
    c.t_progress_ns = now;
    if (o.offset == o.bytes->size()) {
      ++c.stats.messages_sent;
      c.queue.pop_front();
    }
  }
  if (c.queue.empty()) c.t_progress_ns = now;
}

void IgtlServer::Loop::sendStatuses(Client& c) {
  for (const auto& [name, bytes] : statuses_) enqueue(c, "STATUS:" + name, bytes);
}

void IgtlServer::Loop::sendTransforms(Client& c, const std::string& only) {
  for (const auto& [name, bytes] : transforms_)
    if (only.empty() || only == name) enqueue(c, "TRANSFORM:" + name, bytes);
}

void IgtlServer::Loop::frame(const IgtlTake& take) {
  if (take.record) {
    const FrameRecord& r = *take.record;
    const TimeNs t = wallClockFromMonotonicNs(r.t_capture_ns);
    record_ = r;
    state_ = shared(igtl::packString(kState, t, stateJson(r).dump()));
    transforms_.clear();
    if (registrationLive(r)) transforms_[kRegistration] = shared(igtl::packTransform(kRegistration, t, r.registration.shown.pose));
    if (r.view) transforms_[kSource] = shared(igtl::packTransform(kSource, t, igtl::sourcePose(*r.view)));
    if (r.mirror && r.mirror->valid) transforms_[kMirror] = shared(igtl::packTransform(kMirror, t, r.mirror->pose.localToWorld()));
    // The registration's STATUS follows every frame: a pose that may not be shown is said so at once.
    const bool live = registrationLive(r);
    statuses_[kRegistration] = shared(igtl::packStatus(
        kRegistration, t, live ? igtl::StatusCode::Ok : igtl::StatusCode::NotReady, live ? "" : "NOT_READY",
        std::string(toString(r.state)) + ", registration " + toString(r.registration.shown.status) +
            (r.reason.empty() ? "" : ": " + r.reason)));
    for (Client& c : clients_) {
      if (!live)  // not sent after all: a pose that is no longer live never goes out
        std::erase_if(c.queue, [](const Out& o) { return o.offset == 0 && o.key == std::string("TRANSFORM:") + kRegistration; });
      if (c.strings) enqueue(c, std::string("STRING:") + kState, state_);
      if (c.stats.transforms) sendTransforms(c);
      if (c.statuses) enqueue(c, std::string("STATUS:") + kRegistration, statuses_[kRegistration]);
    }
  }
  if (take.pictures) {
    const IgtlPictures& p = *take.pictures;
    const TimeNs t = wallClockFromMonotonicNs(p.record.t_capture_ns);
    igtl::ImagePlacement placement;  // no geometry (hidden): the detector's pitch at the origin
    placement.col_mm = p.record.detector.spacing_col_mm;
    placement.row_mm = p.record.detector.spacing_row_mm;
    if (p.record.view) placement = igtl::detectorPlacement(*p.record.view);
    overlay_ = shared(igtl::packImage(kOverlay, t, p.bgr, placement));
    if (!p.raw.pixels.empty()) fluoro_ = shared(igtl::packImage(kFluoro, t, p.raw, placement));
    for (Client& c : clients_) {  // the feed offers pictures at most image_fps
      const bool asked = c.image_asked_ns.has_value();
      if (!c.stats.images && !asked) continue;
      c.image_asked_ns.reset();
      if (c.stats.images || !c.asked_fluoro) enqueue(c, std::string("IMAGE:") + kOverlay, overlay_);
      if (fluoro_ && !p.raw.pixels.empty() && (c.stats.images || c.asked_fluoro))
        enqueue(c, std::string("IMAGE:") + kFluoro, fluoro_);
    }
  }
}

void IgtlServer::Loop::tick(TimeNs now) {
  if (now - t_statuses_ns_ >= kStatusPeriodNs) {  // every device, once a second
    t_statuses_ns_ = now;
    const TimeNs t = wallClockFromMonotonicNs(now);
    for (const auto& [role, s] : live_.status.deviceStates())
      statuses_[statusName(role)] = shared(igtl::packStatus(statusName(role), t, statusCode(s.state),
                                                            std::string(toString(s.state)), s.device +
                                                            (s.reason.empty() ? "" : ": " + s.reason)));
    for (Client& c : clients_)
      if (c.statuses) sendStatuses(c);
  }
  const auto model = live_.igtl.model();
  if (model && model != packed_model_) {  // packed once per model, whoever asks how often
    packed_model_ = model;
    model_bytes_ = shared(igtl::packPolyData(kModel, wallClockFromMonotonicNs(now), *model));
  }
  for (Client& c : clients_) {
    if (!c.model_sent && model) {
      enqueue(c, std::string("POLYDATA:") + kModel, model_bytes_);
      c.model_sent = true;
    }
    if (c.image_asked_ns && now - *c.image_asked_ns > kImageWaitNs) {  // no picture came: say why
      c.image_asked_ns.reset();
      const char* name = c.asked_fluoro ? kFluoro : kOverlay;
      enqueue(c, std::string("STATUS:") + name,
              shared(igtl::packStatus(name, wallClockFromMonotonicNs(now), igtl::StatusCode::NotReady,
                                      "NOT_READY", "no frame to send (no run, or no signal)")));
    }
    if (!c.queue.empty() && now - c.t_progress_ns > static_cast<TimeNs>(options_.client_timeout_s * kNsPerS))
      drop(c, "took nothing for " + std::to_string(options_.client_timeout_s) + " s (igtl.client_timeout_s)");
  }
}

void IgtlServer::Loop::publish() {
  IgtlStats s = stats_;
  s.listening = listen_fd_ >= 0;
  s.port = port_;
  for (const Client& c : clients_) {
    IgtlClientStats cs = c.stats;
    cs.queued = c.queue.size();
    s.clients.push_back(std::move(cs));
  }
  // Pictures come while anyone is connected: a client not streaming images may still GET_IMAGE.
  published_clients_ = clients_.size();
  live_.igtl.setWanted(static_cast<int>(clients_.size()), options_.image_fps, options_.send_fluoro);
  live_.igtl.publish(std::move(s));
}

void IgtlServer::Loop::run() {
  Backoff backoff(BackoffOptions{std::chrono::milliseconds(250), std::chrono::milliseconds(5000)});
  TimeNs t_retry = 0;
  bool warned = false;
  for (;;) {
    const TimeNs now = monotonicNowNs();
    if (listen_fd_ < 0 && now >= t_retry) {
      if (listen()) {
        backoff.reset();
      } else {
        if (!warned)
          spdlog::warn("igtl: cannot listen on {}:{} ({}); retrying", options_.address, options_.port,
                       std::strerror(errno));
        warned = true;
        t_retry = backoff.dueFrom(now);
      }
    }
    std::vector<pollfd> fds = {{stop_fd_, POLLIN, 0}, {live_.igtl.eventFd(), POLLIN, 0}};
    const bool accepting = listen_fd_ >= 0 && now >= accept_paused_until_ns_;
    fds.push_back({accepting ? listen_fd_ : -1, POLLIN, 0});  // fd -1: ignored by poll
    const std::size_t first_client = fds.size();
    for (const Client& c : clients_)
      fds.push_back({c.fd, static_cast<short>(POLLIN | (c.queue.empty() ? 0 : POLLOUT)), 0});
    if (::poll(fds.data(), fds.size(), kTickMs) < 0 && errno != EINTR) {
      spdlog::error("igtl: poll: {}; OpenIGTLink stops", std::strerror(errno));
      ::close(listen_fd_);
      listen_fd_ = -1;
      publish();
      break;
    }
    if (fds[0].revents) break;  // stop()
    const TimeNs t = monotonicNowNs();
    if (fds[1].revents) frame(live_.igtl.take());
    std::size_t i = first_client;
    for (Client& c : clients_) {
      const short ev = fds[i++].revents;
      if (ev & (POLLIN | POLLHUP | POLLERR)) read(c);
    }
    if (accepting && fds[2].revents) accept(t);
    tick(t);
    for (Client& c : clients_)
      if (!c.drop && !c.queue.empty()) write(c, t);
    for (auto it = clients_.begin(); it != clients_.end();) {
      if (!it->drop) {
        ++it;
        continue;
      }
      spdlog::info("igtl: client {} dropped: {} ({} messages sent, {} replaced by newer)", it->stats.peer, it->why,
                   it->stats.messages_sent, it->stats.dropped);
      ++(it->closed_by_peer ? stats_.closed_clients : stats_.dropped_clients);
      ::close(it->fd);
      it = clients_.erase(it);
    }
    if (clients_.empty() && record_) {  // nobody to feed: the loop stops offering, so what is here grows old
      record_.reset();
      state_.reset();
      overlay_.reset();
      fluoro_.reset();
      transforms_.clear();
      statuses_.erase(kRegistration);
    }
    if (t - t_published_ns_ >= kTickMs * kNsPerMs || clients_.size() != published_clients_) {
      t_published_ns_ = t;
      publish();
    }
  }
  live_.igtl.setWanted(0, options_.image_fps, false);
}

IgtlServer::IgtlServer(const IgtlOptions& options, Live& live) : loop_(std::make_unique<Loop>(options, live)) {
  thread_ = std::thread([this] { loop_->run(); });
}

IgtlServer::~IgtlServer() { stop(); }

void IgtlServer::stop() {
  if (!thread_.joinable()) return;
  loop_->stop();
  thread_.join();
}

}  // namespace carmd
