#!/bin/sh
# Inside the VM booted with systemd as init (tests/vm/run-hil.sh --systemd): carmd's
# package is installed, its unit runs the simulator; this checks the service as
# an operator would, prints the result marker on the console and powers off.
#   - READY: the unit goes active (Type=notify) and runs as the carmd user;
#   - it stays up: frames keep coming out (the status API on loopback says so);
#   - the control token was made at install, 0600, owned by carmd;
#   - a hung process (SIGSTOP: no more watchdog pings) is killed by the watchdog and
#     restarted, and comes back READY;
#   - `systemctl stop` ends it cleanly (exit 0) with the recording flushed.
# Waits are on states, bounded only to end a hung test.
log() { echo "service-check: $*" > /dev/console; }
result() {
  log "journal of carmd:"
  journalctl -u carmd --no-pager -o short-monotonic 2>&1 | tail -n 60 > /dev/console
  echo "CARMD-HIL-RESULT exit=$1" > /dev/console
  sync
  systemctl poweroff --force --force
  exit "$1"
}
fail() { log "FAIL: $*"; result 1; }
prop() { systemctl show -p "$1" --value carmd; }
# until CONDITION: waits for a shell condition, up to 600 s.
until_() {
  i=0
  while ! eval "$1"; do
    i=$((i + 1))
    [ "$i" -le 1200 ] || fail "gave up waiting for: $1 (carmd $(prop ActiveState)/$(prop SubState))"
    sleep 0.5
  done
}
api() { curl -s --max-time 10 "http://127.0.0.1:8080$1"; }
frames_out() { api /api/status | sed -n 's/.*"frames_out":\([0-9]*\).*/\1/p' | head -n 1; }

log "systemd $(systemctl --version | head -n 1); waiting for carmd"
until_ '[ "$(prop ActiveState)" = active ] || [ "$(prop ActiveState)" = failed ]'
[ "$(prop ActiveState)" = active ] || fail "carmd did not start: $(prop Result)"
pid1=$(prop MainPID)
log "carmd active (READY), pid $pid1, status: $(prop StatusText)"
[ "$(ps -o user= -p "$pid1" | tr -d ' ')" = carmd ] || fail "carmd runs as $(ps -o user= -p "$pid1")"
[ "$(stat -c '%a %U' /var/lib/carmd/http-token)" = "600 carmd" ] ||
  fail "token: $(stat -c '%a %U' /var/lib/carmd/http-token 2>&1)"

# Its devices' groups: the GPU's render node opens (EGL), no permission refused.
if [ -e /dev/dri/renderD128 ] && journalctl -u carmd --no-pager | grep -q "renderD128: Permission denied"; then
  fail "carmd cannot open the GPU's render node: $(ls -l /dev/dri/renderD128)"
fi

# Up and producing: frames out grow while we watch; no restart so far.
until_ '[ -n "$(frames_out)" ]'
first=$(frames_out)
until_ '[ "$(frames_out)" -gt "$((first + 10))" ]'
[ "$(prop NRestarts)" = 0 ] || fail "restarted $(prop NRestarts) times before the hang"
log "frames out $first -> $(frames_out), status: $(prop StatusText)"

# The hang: the whole process stopped, so the frame loop's pings stop.
kill -STOP "$pid1"
log "pid $pid1 stopped; waiting for the watchdog to restart carmd"
until_ '[ "$(prop NRestarts)" -ge 1 ] && [ "$(prop ActiveState)" = active ] && [ "$(prop MainPID)" != "$pid1" ]'
journalctl --no-pager | grep -q "carmd.service: Watchdog timeout" || fail "restarted, but not by the watchdog"
pid2=$(prop MainPID)
log "restarted by the watchdog: pid $pid2, restarts $(prop NRestarts)"
until_ '[ -n "$(frames_out)" ] && [ "$(frames_out)" -gt 5 ]'

# A clean stop: SIGTERM, exit 0, the recording closed with its summary.
systemctl stop carmd
[ "$(prop Result)" = success ] || fail "stop: result $(prop Result), exit status $(prop ExecMainStatus)"
[ "$(prop ExecMainStatus)" = 0 ] || fail "stop: exit status $(prop ExecMainStatus)"
[ -s /var/lib/carmd/rec/summary.json ] || fail "no summary.json after the stop"
grep -q -E '"stopped_by_signal": *true' /var/lib/carmd/rec/summary.json || fail "summary.json: not stopped by the signal"
log "stopped cleanly: $(wc -l < /var/lib/carmd/rec/frames.jsonl) frames recorded"
log "PASS"
result 0
