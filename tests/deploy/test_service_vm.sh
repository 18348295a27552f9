#!/usr/bin/env bash
# The appliance under a real systemd: the .deb CPack builds from this build dir,
# installed into the host's root booted in the HIL VM with systemd as init
# (tests/vm/run-hil.sh --systemd), checked there by service-check.sh: READY, up,
# restarted by the watchdog when hung, stopped cleanly. 77 = skipped, saying why.
# usage: test_service_vm.sh BUILD_DIR [TIMEOUT_S]
set -euo pipefail
build="$(cd "${1:?usage: test_service_vm.sh BUILD_DIR [TIMEOUT_S]}" && pwd)"
here="$(cd "$(dirname "$0")" && pwd)"
command -v cpack >/dev/null || { echo "service_vm: SKIP: cpack not installed"; exit 77; }
[ -x /lib/systemd/systemd ] || { echo "service_vm: SKIP: no /lib/systemd/systemd to boot (Debian package systemd)"; exit 77; }
pkg="$build/service-vm-pkg"
rm -rf "$pkg"
cpack --config "$build/CPackConfig.cmake" -B "$pkg" >/dev/null
deb="$(ls "$pkg"/carmd_*_amd64.deb)"
echo "service_vm: package $(basename "$deb")"
exec bash "$here/../vm/run-hil.sh" --build-dir "$build" --cache "$build/vm-cache" --timeout "${2:-1500}" --systemd "$deb"
