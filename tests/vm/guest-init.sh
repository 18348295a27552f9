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
. /hil/config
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
