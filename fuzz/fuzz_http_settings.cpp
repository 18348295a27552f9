// POST /api/settings bodies of the control API (daemon/control_requests.hpp postSettings):
// the input is the request body, applied to a LiveControl over the default
// configuration as the route does. The reply must be JSON with status 200 or 400.
#include <nlohmann/json.hpp>

#include <cstdlib>

#include "daemon/config.hpp"
#include "daemon/control_requests.hpp"
#include "daemon/live_control.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

CARMD_FUZZ_TARGET(http_settings) {
  fuzz::quiet();
  static const Config initial = loadConfig(std::nullopt);
  LiveControl control(initial);
  const HttpReply r = postSettings(control, std::string(reinterpret_cast<const char*>(data), size));
  if ((r.status != 200 && r.status != 400) || nlohmann::json::parse(r.body, nullptr, false).is_discarded())
    std::abort();
  return 0;
}
