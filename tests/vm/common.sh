# Shared by the HIL rig's scripts (sourced, not run).
# Exit code 77 tells ctest "skipped": the rig could not be had here, which is
# never reported as a pass. Every skip prints exactly one line saying why.
HIL_SKIP=77

hil_skip() {
  echo "hil: SKIP: $*"
  exit "$HIL_SKIP"
}

hil_log() {
  echo "hil: $*" >&2
}

# Seconds since the epoch with a fraction, for timing lines in the log.
hil_now() {
  date +%s.%N
}

# Seconds elapsed since a hil_now reading, to one decimal.
hil_since() {
  awk -v a="$1" -v b="$(hil_now)" 'BEGIN { printf "%.1f", b - a }'
}
