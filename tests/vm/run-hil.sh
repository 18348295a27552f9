#!/usr/bin/env bash
# The hardware-in-the-loop rig's host side: boots Debian's own kernel in qemu
# (TCG; KVM where /dev/kvm is usable) with the host's root read-only over 9p and
# the guest modules loaded (vivid, v4l2loopback, uhid, usbhid, ...), runs the
# guest command there, and exits with the guest's exit code. A virtio-gpu (2D, no
# display window: -nographic) gives the guest a DRM/KMS device, /dev/dri/card0, with one
# connector (Virtual-1) for the KMS display sink's guest tests (tests/display.cmake).
# Exits 77 with one line saying why when qemu, busybox-static, the kernel
# packages or their download cannot be had: never a silent pass.
#
# usage: run-hil.sh --build-dir DIR [--cache DIR] [--timeout SECONDS] [--memory MB]
#                   [--command 'GUEST COMMAND'] [--angulation-feeder PATH|none]
#                   [--systemd DEB]
# The default guest command runs every ctest test labelled hil-guest in DIR.
# The guest's second serial port (/dev/ttyS1, a 16550; ttyS0 is the console) is a Unix
# socket on this side, served by the angulation feeder (default
# DIR/bin/carmd_hil_angulation_feeder, built by tests/hilguest.cmake): the guest tests ask
# it for bursts of C-arm angulation frames over that port. Without the feeder ttyS1 stays
# unconnected and those tests skip saying so.
# --systemd DEB boots the host's root with systemd as init instead (an overlay takes
# the writes), installs DEB and runs the guest command (default
# tests/deploy/service-check.sh) as a unit: the appliance under a real systemd.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
. "$here/common.sh"

build_dir=""
cache=""
timeout_s=900
memory_mb=1536
command=""
feeder=""
deb=""
while [ $# -gt 0 ]; do
  case "$1" in
    --build-dir) build_dir="$2"; shift 2 ;;
    --cache) cache="$2"; shift 2 ;;
    --timeout) timeout_s="$2"; shift 2 ;;
    --memory) memory_mb="$2"; shift 2 ;;
    --command) command="$2"; shift 2 ;;
    --angulation-feeder) feeder="$2"; shift 2 ;;
    --systemd) deb="$(cd "$(dirname "$2")" && pwd)/$(basename "$2")"; feeder=none; shift 2 ;;
    *) echo "run-hil.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
[ -n "$build_dir" ] || { echo "run-hil.sh: --build-dir is required" >&2; exit 2; }
build_dir="$(cd "$build_dir" && pwd)"
cache="${cache:-$build_dir/vm-cache}"
mkdir -p "$cache"
cache="$(cd "$cache" && pwd)"
# -L is a regular expression: anchor it so "hil" (this test) never runs inside itself.
if [ -n "$deb" ]; then
  [ -f "$deb" ] || { echo "hil: FAIL: no package $deb"; exit 1; }
  command="${command:-$(cd "$here/../deploy" && pwd)/service-check.sh}"
else
  command="${command:-ctest --test-dir $build_dir -L '^hil-guest\$' --output-on-failure --no-tests=error}"
fi

qemu="$(command -v qemu-system-x86_64 || true)"
[ -n "$qemu" ] || hil_skip "qemu-system-x86_64 not installed (scripts/setup.sh installs qemu-system-x86)"
command -v timeout >/dev/null || hil_skip "coreutils timeout not found"

t_start=$(hil_now)
bash "$here/fetch-kernel.sh" "$cache"  # exits 77 itself when the kernel cannot be had
version="$(cat "$cache/kernel-version")"
kernel="$cache/root/boot/vmlinuz-$version"
hil_log "kernel $version ready in $(hil_since "$t_start") s"

initramfs="$cache/initramfs.cpio.gz"
bash "$here/make-initramfs.sh" "$cache" "$build_dir" "$initramfs" "$command" "$deb"
# The guest mounts a tmpfs over this so ctest can write its logs on a read-only root.
mkdir -p "$build_dir/Testing"

# TCG by default: it is what was measured to work on CI's machines (a /dev/kvm
# there may be present without working nested virtualisation: the guest hangs).
# CARMD_HIL_ACCEL=kvm asks for KVM where it is known to work.
accel=(-accel "${CARMD_HIL_ACCEL:-tcg}")

# The C-arm serial link: the feeder listens on a Unix socket, qemu connects to it as the
# guest's ttyS1, and the kernel command line tells the guest's /init which port it is.
feeder="${feeder:-$build_dir/bin/carmd_hil_angulation_feeder}"
serial_args=()
append_extra=""
feeder_pid=""
feeder_log="$cache/angulation-feeder.log"
sock_dir=""
cleanup() {
  if [ -n "$feeder_pid" ] && kill -0 "$feeder_pid" 2>/dev/null; then
    kill "$feeder_pid" 2>/dev/null || true
    wait "$feeder_pid" 2>/dev/null || true
  fi
  [ -z "$sock_dir" ] || rm -rf "$sock_dir"
}
trap cleanup EXIT
if [ "$feeder" != none ] && [ -x "$feeder" ]; then
  # A short path: a Unix socket's name is limited to 107 bytes.
  sock_dir="$(mktemp -d /tmp/carmd-hil.XXXXXX)"
  sock="$sock_dir/angulation.sock"
  "$feeder" --socket "$sock" --timeout "$timeout_s" > "$feeder_log" 2>&1 &
  feeder_pid=$!
  for _ in $(seq 100); do
    [ -S "$sock" ] && break
    kill -0 "$feeder_pid" 2>/dev/null || break
    sleep 0.05
  done
  if [ -S "$sock" ]; then
    serial_args=(-chardev "socket,id=carm,path=$sock" -serial chardev:carm)
    append_extra=" carmd.angulation=ttyS1"
    hil_log "angulation feeder $feeder on ttyS1 (log: $feeder_log)"
  else
    hil_log "angulation feeder $feeder did not start (log: $feeder_log): no feed on ttyS1"
  fi
else
  hil_log "no angulation feeder ($feeder): ttyS1 unconnected, the serial-link guest tests will skip"
fi

log="$cache/last-run.log"
hil_log "booting qemu (${accel[*]}), console log: $log"
t_boot=$(hil_now)
set +e
# Nehalem (x86-64-v2: SSE4.2, POPCNT): the default qemu64 lacks them and some host
# libraries use them (a carmd linked with ITK died of SIGILL); with AVX2 (-cpu max,
# Haswell) llvmpipe, the KMS test's GL, crashes under TCG. CARMD_HIL_CPU overrides.
timeout --kill-after=10 "$timeout_s" "$qemu" "${accel[@]}" -cpu "${CARMD_HIL_CPU:-Nehalem}" -m "$memory_mb" -smp 2 \
  -nographic -no-reboot -nic none -monitor none -serial stdio "${serial_args[@]}" \
  -kernel "$kernel" -initrd "$initramfs" \
  -append "console=ttyS0 panic=1 loglevel=4 carmd.hil=1$append_extra${deb:+ carmd.systemd=1}" \
  -virtfs local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap \
  -device qemu-xhci,id=xhci -device usb-kbd,bus=xhci.0 -device usb-tablet,bus=xhci.0 \
  -device virtio-gpu-pci \
  < /dev/null 2>&1 | tee "$log"
qemu_rc=${PIPESTATUS[0]}
set -e
hil_log "guest ran $(hil_since "$t_boot") s (whole rig $(hil_since "$t_start") s)"
if [ -n "$feeder_pid" ]; then
  # qemu's exit hangs up the socket: the feeder ends by itself.
  for _ in $(seq 40); do kill -0 "$feeder_pid" 2>/dev/null || break; sleep 0.05; done
  while read -r line; do hil_log "$line"; done < "$feeder_log"
fi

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
