#!/usr/bin/env bash
# Installs ITK for the benchmark-only intensity-based peer (bench/itk_peer.cpp):
# Debian 12's libinsighttoolkit5-dev (ITK 5.2.1). CI does not run this; carmd builds
# without ITK and then simply leaves the peer out.
# Non-interactive and idempotent: nothing is fetched when the package is present.
set -euo pipefail

package=libinsighttoolkit5-dev

if dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed"; then
  echo "setup-itk: $package $(dpkg-query -W -f='${Version}' "$package") present"
  exit 0
fi

SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
echo "setup-itk: installing $package"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
# Recommends pull in documentation and GUI bits the peer does not need.
$SUDO apt-get install -y -qq --no-install-recommends "$package"
echo "setup-itk: $package $(dpkg-query -W -f='${Version}' "$package") installed"
