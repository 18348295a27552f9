// The TOML configuration and `--set KEY=VALUE` (daemon/config.hpp): the input is a
// configuration file, optionally followed by a line "#--set" and override lines
// KEY=TOML-VALUE. loadConfig reads the file from a scratch path with the overrides
// and resolves it. (Printing every key back and setting it again, as `carmd config`
// does, is carmd's own output, not outside input; it cost 95 % of the time here.)
#include <string>
#include <utility>
#include <vector>

#include "daemon/config.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

CARMD_FUZZ_TARGET(config) {
  fuzz::quiet();
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  const auto parts = fuzz::splitInput(input, "\n#--set\n", 2);
  std::vector<std::pair<std::string, std::string>> overrides;
  if (parts.size() == 2)
    for (const std::string_view line : fuzz::splitInput(parts[1], "\n", 64)) {
      const std::size_t eq = line.find('=');
      if (eq != std::string_view::npos)
        overrides.emplace_back(std::string(line.substr(0, eq)), std::string(line.substr(eq + 1)));
    }
  const std::string path = fuzz::writeScratch("carmd.toml", parts[0]);
  try {
    Config c = loadConfig(path, overrides);
    resolveConfig(c);
  } catch (const ConfigError&) {
  }
  return 0;
}
