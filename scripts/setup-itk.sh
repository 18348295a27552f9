#!/usr/bin/env bash
# Installs ITK for the benchmark-only intensity-based peer (bench/itk_peer.cpp):
# Debian 12's libinsighttoolkit5-dev (ITK 5.2.1). CI does not run this; carmd builds
# without ITK and then simply leaves the peer out.
# Non-interactive and idempotent: nothing is fetched when the package is present.
set -euo pipefail

package=libinsighttoolkit5-dev

"$(dirname "$0")/setup.sh" --only "$package"
echo "setup-itk: $package $(dpkg-query -W -f='${Version}' "$package")"
