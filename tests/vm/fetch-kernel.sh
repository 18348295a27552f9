#!/usr/bin/env bash
# Fetches Debian's current amd64 kernel (the one linux-image-amd64 points at),
# its modules, the matching headers and kbuild, and the v4l2loopback-dkms source;
# unpacks them with dpkg -x under CACHE (nothing is installed on the host) and
# builds v4l2loopback.ko against those headers.
#
# usage: fetch-kernel.sh CACHE
# On success CACHE/kernel-version names the version and CACHE/root holds
# lib/modules/<version>/ (with depmod run, v4l2loopback in updates/) and
# boot/vmlinuz-<version>. Exits 77 with one line when a part cannot be had.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
. "$here/common.sh"

cache="${1:?usage: fetch-kernel.sh CACHE}"
mkdir -p "$cache"
cache="$(cd "$cache" && pwd)"

for tool in apt-get apt-cache dpkg depmod modprobe make gcc; do
  command -v "$tool" >/dev/null 2>&1 || hil_skip "'$tool' not found (run scripts/setup.sh)"
done

# The version linux-image-amd64 depends on, e.g. linux-image-6.1.0-58-amd64.
depends_of() { apt-cache depends "$1" 2>/dev/null | awk '/^  Depends: /{print $2}'; }
image_pkg="$(depends_of linux-image-amd64 | grep -m1 '^linux-image-' || true)"
if [ -z "$image_pkg" ] && [ "$(id -u)" -eq 0 ]; then
  # Fresh machine without package lists: fetch them once and ask again.
  apt-get update -qq >/dev/null 2>&1 || true
  image_pkg="$(depends_of linux-image-amd64 | grep -m1 '^linux-image-' || true)"
fi
[ -n "$image_pkg" ] || hil_skip "apt cannot resolve linux-image-amd64 (no package lists; run apt-get update)"
version="${image_pkg#linux-image-}"

stamp="$cache/ready-$version"
if [ -f "$stamp" ] && [ -f "$cache/root/lib/modules/$version/updates/v4l2loopback.ko" ]; then
  echo "$version" > "$cache/kernel-version"
  exit 0
fi

headers_pkg="linux-headers-$version"
common_pkg="$(depends_of "$headers_pkg" | grep -m1 -- '-common$' || true)"
kbuild_pkg="$(depends_of "$headers_pkg" | grep -m1 '^linux-kbuild-' || true)"
[ -n "$common_pkg" ] && [ -n "$kbuild_pkg" ] ||
  hil_skip "apt cannot resolve the dependencies of $headers_pkg"

debs="$cache/debs"
mkdir -p "$debs"
t0=$(hil_now)
download() { (cd "$debs" && apt-get download -qq "$1" >/dev/null 2>&1); }
for pkg in "$image_pkg" "$headers_pkg" "$common_pkg" "$kbuild_pkg" v4l2loopback-dkms; do
  ls "$debs/${pkg}_"*.deb >/dev/null 2>&1 && continue
  if ! download "$pkg"; then
    # Stale package lists name a version the mirror no longer has: refresh
    # once and start over with the version they name then.
    if [ "$(id -u)" -eq 0 ] && [ -z "${HIL_LISTS_REFRESHED:-}" ]; then
      apt-get update -qq >/dev/null 2>&1 || true
      HIL_LISTS_REFRESHED=1 exec bash "$0" "$cache"
    fi
    hil_skip "apt-get download $pkg failed (no network or no such package)"
  fi
done
hil_log "packages fetched in $(hil_since "$t0") s"

root="$cache/root"
rm -rf "$root"
mkdir -p "$root"
for deb in "$debs"/*.deb; do dpkg -x "$deb" "$root"; done

# Bookworm ships modules under /lib, later releases under /usr/lib: depmod -b
# wants BASE/lib/modules, so make the later layout look like the former.
if [ ! -d "$root/lib/modules/$version" ] && [ -d "$root/usr/lib/modules/$version" ]; then
  mkdir -p "$root/lib/modules"
  ln -s "../../usr/lib/modules/$version" "$root/lib/modules/$version"
fi
[ -d "$root/lib/modules/$version/kernel" ] || hil_skip "$image_pkg unpacked without lib/modules/$version"
kernel_image="$(ls "$root/boot/vmlinuz-$version" 2>/dev/null || true)"
[ -n "$kernel_image" ] || hil_skip "$image_pkg unpacked without boot/vmlinuz-$version"

# v4l2loopback from the dkms source tree, against the unpacked headers.
src="$(ls -d "$root"/usr/src/v4l2loopback-* 2>/dev/null | head -n1)"
[ -n "$src" ] || hil_skip "v4l2loopback-dkms unpacked without usr/src/v4l2loopback-*"
headers="$root/usr/src/linux-headers-$version"
[ -d "$headers" ] || hil_skip "$headers_pkg unpacked without usr/src/linux-headers-$version"
# The headers' absolute symlinks (scripts, tools, the -common tree) point at
# /usr/...: re-point them into the unpacked root.
while IFS= read -r link; do
  target="$(readlink "$link")"
  case "$target" in
    /*) ln -sfn "$root$target" "$link" ;;
  esac
done < <(find "$root/usr/src" "$root/usr/lib" -maxdepth 3 -type l 2>/dev/null)

# The arch headers' Makefile includes the -common tree by absolute path.
sed -i "s|include /usr/src/|include $root/usr/src/|" "$headers/Makefile"

build="$cache/v4l2loopback-build"
rm -rf "$build"
cp -r "$src" "$build"
t0=$(hil_now)
if ! make -C "$headers" M="$build" modules > "$cache/v4l2loopback-build.log" 2>&1; then
  tail -n 20 "$cache/v4l2loopback-build.log" >&2
  echo "hil: FAIL: building v4l2loopback against $headers_pkg failed (log: $cache/v4l2loopback-build.log)"
  exit 1
fi
hil_log "v4l2loopback built in $(hil_since "$t0") s"
mkdir -p "$root/lib/modules/$version/updates"
cp "$build/v4l2loopback.ko" "$root/lib/modules/$version/updates/"
depmod -b "$root" "$version"

echo "$version" > "$cache/kernel-version"
touch "$stamp"
