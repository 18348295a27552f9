#!/usr/bin/env bash
# The hardware-in-the-loop rig's host side: boots Debian's own kernel in qemu
# (TCG; KVM where /dev/kvm is usable) with the host's root read-only over 9p and
# the guest modules loaded (vivid, v4l2loopback, uhid, usbhid, ...), runs the
# guest command there, and exits with the guest's exit code.
# Exits 77 with one line saying why when qemu, busybox-static, the kernel
# packages or their download cannot be had: never a silent pass.
#
# usage: run-hil.sh --build-dir DIR [--cache DIR] [--timeout SECONDS] [--memory MB]
#                   [--command 'GUEST COMMAND']
# The default guest command runs every ctest test labelled hil-guest in DIR.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
. "$here/common.sh"

build_dir=""
cache=""
timeout_s=900
memory_mb=1536
command=""
while [ $# -gt 0 ]; do
  case "$1" in
    --build-dir) build_dir="$2"; shift 2 ;;
    --cache) cache="$2"; shift 2 ;;
    --timeout) timeout_s="$2"; shift 2 ;;
    --memory) memory_mb="$2"; shift 2 ;;
    --command) command="$2"; shift 2 ;;
    *) echo "run-hil.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
[ -n "$build_dir" ] || { echo "run-hil.sh: --build-dir is required" >&2; exit 2; }
build_dir="$(cd "$build_dir" && pwd)"
cache="${cache:-$build_dir/vm-cache}"
mkdir -p "$cache"
cache="$(cd "$cache" && pwd)"
# -L is a regular expression: anchor it so "hil" (this test) never runs inside itself.
command="${command:-ctest --test-dir $build_dir -L '^hil-guest\$' --output-on-failure --no-tests=error}"

qemu="$(command -v qemu-system-x86_64 || true)"
[ -n "$qemu" ] || hil_skip "qemu-system-x86_64 not installed (scripts/setup.sh installs qemu-system-x86)"
command -v timeout >/dev/null || hil_skip "coreutils timeout not found"

t_start=$(hil_now)
bash "$here/fetch-kernel.sh" "$cache"  # exits 77 itself when the kernel cannot be had
version="$(cat "$cache/kernel-version")"
kernel="$cache/root/boot/vmlinuz-$version"
hil_log "kernel $version ready in $(hil_since "$t_start") s"

initramfs="$cache/initramfs.cpio.gz"
bash "$here/make-initramfs.sh" "$cache" "$build_dir" "$initramfs" "$command"
# The guest mounts a tmpfs over this so ctest can write its logs on a read-only root.
mkdir -p "$build_dir/Testing"

# TCG by default: it is what was measured to work on CI's machines (a /dev/kvm
# there may be present without working nested virtualisation: the guest hangs).
# CARMD_HIL_ACCEL=kvm asks for KVM where it is known to work.
accel=(-accel "${CARMD_HIL_ACCEL:-tcg}")

log="$cache/last-run.log"
hil_log "booting qemu (${accel[*]}), console log: $log"
t_boot=$(hil_now)
set +e
timeout --kill-after=10 "$timeout_s" "$qemu" "${accel[@]}" -m "$memory_mb" -smp 2 \
  -nographic -no-reboot -nic none -monitor none -serial stdio \
  -kernel "$kernel" -initrd "$initramfs" \
  -append "console=ttyS0 panic=1 loglevel=4 carmd.hil=1" \
  -virtfs local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap \
  -device qemu-xhci,id=xhci -device usb-kbd,bus=xhci.0 -device usb-tablet,bus=xhci.0 \
  < /dev/null 2>&1 | tee "$log"
qemu_rc=${PIPESTATUS[0]}
set -e
hil_log "guest ran $(hil_since "$t_boot") s (whole rig $(hil_since "$t_start") s)"

marker="$(grep -a -o 'CARMD-HIL-RESULT exit=[0-9]*' "$log" | tail -n 1 || true)"
if [ -z "$marker" ]; then
  if [ "$qemu_rc" -eq 124 ] || [ "$qemu_rc" -eq 137 ]; then
    echo "hil: FAIL: the guest did not finish within $timeout_s s (log: $log)"
  else
    echo "hil: FAIL: qemu exited $qemu_rc without a result marker (kernel panic or boot failure? log: $log)"
  fi
  exit 1
fi
guest_rc="${marker##*=}"
echo "hil: guest exit code $guest_rc"
# 77 from inside is the guest command's own skip: pass it on as a skip.
exit "$guest_rc"
