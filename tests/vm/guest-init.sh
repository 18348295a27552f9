#!/bin/busybox sh
# /init of the HIL initramfs: load the modules, mount the host's root read-only
# over 9p, chroot into it, run the guest command, print the result marker on the
# serial console and power off. Written by make-initramfs.sh (do not run on a host).
/bin/busybox mkdir -p /proc /sys /dev /newroot
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
echo "carmd-hil: kernel $(uname -r), loading modules"

# Every insmod failure is reported; the guest tests then say what is missing.
while read -r module params; do
  [ -n "$module" ] || continue
  out=$(insmod "/modules/$module" $params 2>&1) || case "$out" in
    *"File exists"*) ;;
    *) echo "carmd-hil: insmod $module: $out" ;;
  esac
done < /modules/load.list

finish() {
  echo "CARMD-HIL-RESULT exit=$1"
  sync
  poweroff -f
}

. /hil/config

# carmd.systemd=1 (run-hil.sh --systemd): the host's root booted as a Debian system
# with systemd as init: a tmpfs over it (overlayfs) takes every write, carmd's .deb
# is installed into it as on a new machine, the unit runs the simulator (a drop-in),
# and the check unit runs HIL_COMMAND, which prints the result marker and powers off.
if grep -q 'carmd.systemd=1' /proc/cmdline; then
  mkdir -p /lower /rw
  mount -t 9p -o trans=virtio,version=9p2000.L,ro,cache=loose,msize=262144 hostroot /lower ||
    { echo "carmd-hil: cannot mount the host root over 9p"; finish 125; }
  mount -t tmpfs tmpfs /rw && mkdir -p /rw/upper /rw/work
  mount -t overlay overlay -o lowerdir=/lower,upperdir=/rw/upper,workdir=/rw/work /newroot ||
    { echo "carmd-hil: cannot mount an overlay over the host root"; finish 125; }
  # A new machine: nothing of carmd's from the host image, its own machine id.
  rm -rf /newroot/etc/carmd /newroot/var/lib/carmd /newroot/etc/systemd/system/carmd.service.d
  : > /newroot/etc/machine-id
  # Not a container (the host image's marker would keep udev from running).
  rm -f /newroot/.dockerenv
  mkdir -p /newroot/opt/carmd-check
  cp "/newroot$HIL_DEB" /newroot/opt/carmd-check/carmd.deb &&
    cp "/newroot$HIL_COMMAND" /newroot/opt/carmd-check/check.sh ||
    { echo "carmd-hil: --systemd needs the package and a check script's path ($HIL_COMMAND)"; finish 126; }
  mount -t proc proc /newroot/proc
  mount -t sysfs sysfs /newroot/sys
  mount -t devtmpfs devtmpfs /newroot/dev
  mount -t tmpfs tmpfs /newroot/run
  chroot /newroot /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin DEBIAN_FRONTEND=noninteractive \
    dpkg -i /opt/carmd-check/carmd.deb > /dev/console 2>&1 || { echo "carmd-hil: dpkg -i failed"; finish 126; }
  # The suite's site drop-in for this machine: the simulator as the devices, a
  # smaller world, the recording kept, and longer start, stop and watchdog limits:
  # TCG emulates the CPU, tens of times slower (a stop that takes 0.3 s natively took
  # 18-42 s here, the summary written within the first second). The watchdog: the
  # frame loop pings at most every WatchdogSec/2, so one turn longer than half the
  # limit can miss it; here a turn (composite + 3D layer on llvmpipe) takes ~1 s and
  # frame latency reached p99 3.4 s on a loaded 2-core host: with the unit's 5 s a slow
  # turn got carmd killed before the check's own hang. 30 s still tells a hung
  # (SIGSTOPped) process from a slow one; the check waits on NRestarts, not on time.
  mkdir -p /newroot/etc/systemd/system/carmd.service.d
  cat > /newroot/etc/systemd/system/carmd.service.d/vm.conf <<'UNIT'
[Service]
ExecStart=
ExecStart=/usr/bin/carmd run --sim --config /etc/carmd/carmd.toml --set sim.volume_dim=128 --record /var/lib/carmd/rec --overwrite
TimeoutStartSec=600s
TimeoutStopSec=300s
WatchdogSec=30s
UNIT
  cat > /newroot/etc/systemd/system/carmd-check.service <<'UNIT'
[Unit]
Description=carmd's service test (tests/deploy/service-check.sh)
After=basic.target
# A check that dies before its result still ends the VM (no result: the host fails).
FailureAction=poweroff-force
[Service]
Type=oneshot
ExecStart=/bin/sh /opt/carmd-check/check.sh
StandardOutput=journal+console
StandardError=journal+console
UNIT
  ln -sf /etc/systemd/system/carmd-check.service /newroot/etc/systemd/system/multi-user.target.wants/carmd-check.service
  # The console is the result's: no login prompt on it.
  ln -sf /dev/null /newroot/etc/systemd/system/serial-getty@ttyS0.service
  ln -sf /dev/null /newroot/etc/systemd/system/getty@tty1.service
  umount /newroot/run /newroot/dev /newroot/sys /newroot/proc
  # A new machine's empty /tmp and /var/tmp (tmpfiles would otherwise walk the
  # host's over 9p for minutes).
  mount -t tmpfs tmpfs /newroot/tmp
  mount -t tmpfs tmpfs /newroot/var/tmp
  echo "carmd-hil: uptime $(cut -d' ' -f1 /proc/uptime) s, booting systemd"
  exec switch_root /newroot /lib/systemd/systemd --show-status=true
fi

mount -t 9p -o trans=virtio,version=9p2000.L,ro,cache=loose,msize=262144 hostroot /newroot ||
  { echo "carmd-hil: cannot mount the host root over 9p"; finish 125; }
mount -t devtmpfs devtmpfs /newroot/dev
mkdir -p /newroot/dev/shm /newroot/dev/pts
mount -t tmpfs tmpfs /newroot/dev/shm
mount -t devpts devpts /newroot/dev/pts
mount -t proc proc /newroot/proc
mount -t sysfs sysfs /newroot/sys
# Writable scratch dirs. What the host keeps in /tmp and /var/tmp stays visible (a
# build dir or a clone under /tmp, say): each entry is bound, read-only as the rest
# of the root, into the fresh tmpfs; links are recreated.
mount -t tmpfs tmpfs "/newroot/run"
for dir in /tmp /var/tmp; do
  [ -d "/newroot$dir" ] || continue
  mkdir -p "/hostside$dir"
  mount -o bind "/newroot$dir" "/hostside$dir"
  mount -t tmpfs tmpfs "/newroot$dir"
  for entry in "/hostside$dir"/* "/hostside$dir"/.[!.]*; do
    [ -e "$entry" ] || [ -L "$entry" ] || continue
    name="${entry##*/}"
    if [ -L "$entry" ]; then
      ln -s "$(readlink "$entry")" "/newroot$dir/$name"
    elif [ -d "$entry" ]; then
      mkdir "/newroot$dir/$name" && mount -o bind "$entry" "/newroot$dir/$name"
    fi
  done
done
# ctest writes its logs under <build>/Testing: a tmpfs there keeps the host's
# build dir untouched and lets ctest run over the read-only root.
[ -d "/newroot$HIL_BUILD_DIR/Testing" ] && mount -t tmpfs tmpfs "/newroot$HIL_BUILD_DIR/Testing"

# run-hil.sh puts carmd.angulation=ttyS1 on the command line when a host feeder sits
# behind that serial port: the angulation guest tests read it (and skip without it).
hil_env=""
for arg in $(cat /proc/cmdline); do
  case "$arg" in
    carmd.angulation=*)
      tty="/dev/${arg#carmd.angulation=}"
      if [ -c "$tty" ]; then
        hil_env="CARMD_HIL_ANGULATION_TTY=$tty"
        echo "carmd-hil: angulation feed on $tty"
      else
        echo "carmd-hil: angulation feed: $tty missing"
      fi
      ;;
  esac
done

echo "carmd-hil: uptime $(cut -d' ' -f1 /proc/uptime) s, running: $HIL_COMMAND"
chroot /newroot /usr/bin/env -i PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin HOME=/tmp \
  TERM=dumb CARMD_HIL_GUEST=1 GTEST_COLOR=no $hil_env /bin/sh -c "cd \"$HIL_BUILD_DIR\" && $HIL_COMMAND" < /dev/console
rc=$?
echo "carmd-hil: uptime $(cut -d' ' -f1 /proc/uptime) s"
finish "$rc"
