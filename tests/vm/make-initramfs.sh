#!/usr/bin/env bash
# Builds the HIL initramfs: static busybox, the guest modules (dependencies
# resolved here with modprobe -d over the unpacked kernel, decompressed for
# busybox insmod) and /init (guest-init.sh) with the guest command.
#
# usage: make-initramfs.sh CACHE BUILD_DIR OUTPUT GUEST_COMMAND [DEB]
# With DEB (run-hil.sh --systemd) the guest boots systemd with DEB installed and
# GUEST_COMMAND is the check script its check unit runs.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
. "$here/common.sh"

cache="${1:?usage: make-initramfs.sh CACHE BUILD_DIR OUTPUT GUEST_COMMAND}"
build_dir="${2:?}"
output="${3:?}"
command="${4:?}"
deb="${5:-}"
version="$(cat "$cache/kernel-version")"
root="$cache/root"

busybox="$(command -v busybox || true)"
[ -n "$busybox" ] || hil_skip "busybox not found (scripts/setup.sh installs busybox-static)"
if ldd "$busybox" >/dev/null 2>&1; then
  hil_skip "$busybox is dynamically linked (install busybox-static)"
fi

stage="$(mktemp -d "$cache/initramfs.XXXXXX")"
trap 'rm -rf "$stage"' EXIT
mkdir -p "$stage/bin" "$stage/modules" "$stage/hil" "$stage/proc" "$stage/sys" "$stage/dev" "$stage/newroot"
cp "$busybox" "$stage/bin/busybox"
install -m 0755 "$here/guest-init.sh" "$stage/init"

# Load order: each module's dependencies first, every file once.
declare -A have
: > "$stage/modules/load.list"
while read -r name params; do
  case "$name" in "" | "#"*) continue ;; esac
  deps="$(modprobe -d "$root" -S "$version" --show-depends "$name" 2>&1)" ||
    { echo "hil: FAIL: module $name not in linux-image-$version: $deps"; exit 1; }
  while read -r kind path _; do
    [ "$kind" = insmod ] || continue  # "builtin NAME": nothing to load
    base="$(basename "$path")"
    plain="${base%.xz}"; plain="${plain%.zst}"; plain="${plain%.gz}"
    [ -z "${have[$plain]:-}" ] || continue
    have[$plain]=1
    case "$base" in
      *.xz) xz -dc "$path" > "$stage/modules/$plain" ;;
      *.zst) zstd -qdc "$path" > "$stage/modules/$plain" ;;
      *.gz) gzip -dc "$path" > "$stage/modules/$plain" ;;
      *) cp "$path" "$stage/modules/$plain" ;;
    esac
    # Parameters belong to the listed module, not to its dependencies.
    if [ "$(echo "${plain%.ko}" | tr - _)" = "$(echo "$name" | tr - _)" ]; then
      echo "$plain $params" >> "$stage/modules/load.list"
    else
      echo "$plain" >> "$stage/modules/load.list"
    fi
  done <<< "$deps"
done < "$here/guest-modules.txt"

{
  printf 'HIL_BUILD_DIR=%q\n' "$build_dir"
  printf 'HIL_COMMAND=%q\n' "$command"
  printf 'HIL_DEB=%q\n' "$deb"
} > "$stage/hil/config"

(cd "$stage" && find . -print0 | cpio --null -o -H newc --quiet | gzip -1) > "$output.tmp"
mv "$output.tmp" "$output"
