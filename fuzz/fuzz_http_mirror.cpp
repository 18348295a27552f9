// POST /api/mirror bodies of the control API (daemon/control_requests.hpp postMirror):
// the input is the request body, applied to a LiveControl over the default
// configuration as the route does (a queued command). The reply: JSON, 202 or 400.
#include <nlohmann/json.hpp>

#include <cstdlib>

#include "daemon/config.hpp"
#include "daemon/control_requests.hpp"
#include "daemon/live_control.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

CARMD_FUZZ_TARGET(http_mirror) {
  fuzz::quiet();
  static const Config initial = loadConfig(std::nullopt);
  LiveControl control(initial);
  const HttpReply r = postMirror(control, std::string(reinterpret_cast<const char*>(data), size));
  if ((r.status != 202 && r.status != 400) || nlohmann::json::parse(r.body, nullptr, false).is_discarded())
    std::abort();
  return 0;
}
