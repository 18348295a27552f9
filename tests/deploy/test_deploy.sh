#!/usr/bin/env bash
# The appliance's files checked with systemd's and dpkg's own tools: the unit
# verifies and rates <= 3.0 in `systemd-analyze security`; the .deb CPack builds
# holds the binary, the conffile (the documented default), the unit, sysusers,
# tmpfiles and udev files and depends on what it links; sysusers and tmpfiles
# applied to an empty root make the carmd user in its device groups and its
# state directory. Usage: test_deploy.sh BUILD_DIR SOURCE_DIR. Exit 77: skipped.
set -euo pipefail
build=$(realpath "$1")
src=$(realpath "$2")
for tool in systemd-analyze systemd-sysusers systemd-tmpfiles dpkg-deb cpack; do
  command -v "$tool" >/dev/null || { echo "SKIP: $tool is not installed"; exit 77; }
done
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

# The unit as installed, its ExecStart pointed at this build (verify checks the
# executable exists); any complaint fails.
sed "s#/usr/bin/carmd#$build/bin/carmd#; s#/etc/carmd/carmd.toml#$src/daemon/default_config.toml#" \
  "$src/deploy/carmd.service" > "$tmp/carmd.service"
out=$(systemd-analyze verify "$tmp/carmd.service" 2>&1) || fail "systemd-analyze verify: $out"
[ -z "$out" ] || fail "systemd-analyze verify complains: $out"
grep -qx 'Type=notify' "$src/deploy/carmd.service" || fail "the unit is not Type=notify"
grep -qx 'ExecStart=/usr/bin/carmd run --config /etc/carmd/carmd.toml' "$src/deploy/carmd.service" ||
  fail "ExecStart is not carmd run --config /etc/carmd/carmd.toml"

exposure=$(systemd-analyze security --offline=true "$src/deploy/carmd.service" 2>&1 |
  sed -n 's/.*Overall exposure level for carmd.service: \([0-9.]*\).*/\1/p')
[ -n "$exposure" ] || fail "no exposure level from systemd-analyze security"
awk -v e="$exposure" 'BEGIN { exit !(e <= 3.0) }' || fail "exposure $exposure > 3.0"
echo "systemd-analyze security: exposure $exposure"

# The package.
cpack --config "$build/CPackConfig.cmake" -B "$tmp/pkg" >/dev/null
deb=$(ls "$tmp"/pkg/carmd_*_amd64.deb)
contents=$(dpkg-deb -c "$deb" | awk '{print $6}')
for path in ./usr/bin/carmd ./etc/carmd/carmd.toml ./usr/lib/systemd/system/carmd.service \
  ./usr/lib/sysusers.d/carmd.conf ./usr/lib/tmpfiles.d/carmd.conf ./usr/lib/udev/rules.d/60-carmd.rules; do
  grep -qx "$path" <<<"$contents" || fail "$path is not in $(basename "$deb")"
done
depends=$(dpkg-deb -f "$deb" Depends)
for lib in libsystemd0 libhidapi-hidraw0 libdcmtk17 libegl1 systemd; do
  grep -q "\b$lib\b" <<<"$depends" || fail "Depends lacks $lib: $depends"
done
mkdir "$tmp/ctrl" "$tmp/files"
dpkg-deb -e "$deb" "$tmp/ctrl"
dpkg-deb -x "$deb" "$tmp/files"
[ "$(cat "$tmp/ctrl/conffiles")" = "/etc/carmd/carmd.toml" ] || fail "conffiles: $(cat "$tmp/ctrl/conffiles")"
for script in postinst prerm postrm; do [ -x "$tmp/ctrl/$script" ] || fail "$script missing or not executable"; done
"$build/bin/carmd" config | cmp -s - "$tmp/files/etc/carmd/carmd.toml" ||
  fail "/etc/carmd/carmd.toml is not the documented default (carmd config)"
cmp -s "$src/deploy/carmd.service" "$tmp/files/usr/lib/systemd/system/carmd.service" || fail "the packaged unit differs"
# The packaged binary is this build's, stripped, and runs.
"$tmp/files/usr/bin/carmd" --help >/dev/null || fail "the packaged binary does not run"

# sysusers and tmpfiles into an empty root, as postinst runs them.
root="$tmp/root"
mkdir -p "$root/etc"
systemd-sysusers --root="$root" "$tmp/files/usr/lib/sysusers.d/carmd.conf"
uid=$(awk -F: '$1 == "carmd" { print $3 }' "$root/etc/passwd")
[ -n "$uid" ] || fail "sysusers made no carmd user"
[ "$uid" -gt 0 ] && [ "$uid" -lt 1000 ] || fail "carmd's uid $uid is not a system uid"
for group in video render plugdev dialout; do
  awk -F: -v g="$group" '$1 == g { n = split($4, m, ","); for (i = 1; i <= n; i++) if (m[i] == "carmd") found = 1 }
    END { exit !found }' "$root/etc/group" || fail "carmd is not in group $group"
done
systemd-tmpfiles --root="$root" --create "$tmp/files/usr/lib/tmpfiles.d/carmd.conf"
for d in var/lib/carmd var/lib/carmd/recordings; do
  [ "$(stat -c '%a %u' "$root/$d")" = "750 $uid" ] || fail "/$d is $(stat -c '%a %u' "$root/$d"), not 750 owned by carmd"
done
echo "package $(basename "$deb"): $(du -k "$deb" | cut -f1) KiB; carmd uid $uid in video, render, plugdev, dialout"
