#!/usr/bin/env bash
# The test suite under sanitizers (docs/trust.md, "Sanitizers").
#
#   bash scripts/sanitize.sh address,undefined [ctest args...]   # build-asan/
#   bash scripts/sanitize.sh thread            [ctest args...]   # build-tsan/
#   bash scripts/sanitize.sh address|undefined [ctest args...]   # build-address/, build-ubsan/
#
# Configures the build dir with -DCARMD_SANITIZE=..., builds it, and runs ctest there
# with the sanitizer options and the suppression files of tests/sanitizers/ (third-party
# libraries only). With no ctest arguments: ASan/UBSan run the labels unit and e2e (what
# CI runs), TSan runs the threaded tests ($tsan_tests below).
#
# Every process the tests start (the test binaries, the carmd daemons they spawn, their
# children) inherits the options: a report stops it with exit code 86 (ASan, UBSan; TSan
# reports at exit with 66) and is also written to <build>/sanitizer-reports/. After ctest
# the script prints every report there and fails if there is any, so a report in a
# daemon that a test killed, or whose exit status a test did not look at, still fails
# the run.
#
# Environment: CARMD_SANITIZE_CXX (compiler, default clang++-14; g++ works too, but its
# sanitized build of carmd took 4x as long: 34 s against 14 s for drivers/pacs_queue.cpp),
# CARMD_SANITIZE_BUILD_DIR (build dir), JOBS (build and ctest parallelism, default nproc),
# CARMD_SHARED_DATA (the shared real data, passed to cmake when set),
# CARMD_SANITIZE_NO_BUILD=1 (run ctest on the build dir as it is), CARMD_SANITIZE_TARGETS
# (the targets to build, space-separated; default: all, for TSan $tsan_targets).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

if [ $# -lt 1 ]; then
  echo "usage: bash scripts/sanitize.sh address,undefined|address|undefined|thread [ctest args...]" >&2
  exit 2
fi
san=$1
shift
case "$san" in
  address,undefined | undefined,address) san=address,undefined; dir=build-asan ;;
  address) dir=build-address ;;
  undefined) dir=build-ubsan ;;
  thread) dir=build-tsan ;;
  *)
    echo "sanitize.sh: unknown sanitizer set '$san' (address,undefined | address | undefined | thread)" >&2
    exit 2
    ;;
esac
build=${CARMD_SANITIZE_BUILD_DIR:-$dir}
case $build in /*) ;; *) build=$root/$build ;; esac
jobs=${JOBS:-$(nproc)}
cxx=${CARMD_SANITIZE_CXX:-clang++-14}
supp=$root/tests/sanitizers

# The threaded tests TSan runs by default: the frame pipeline and its workers, device
# status, the HTTP and OpenIGTLink servers, the simulated sources and the angulation
# links (docs/trust.md lists them).
tsan_tests='^(Worker|Mailbox|EventQueue|TimedHistory|DeviceStatusCell|Progress|RealTimePacer|RegistrationTracker|SimFrameSource|UdpAngulationLink|SerialAngulationLink|AngulationStreaming|HidMirrorSource|Http|Igtl|Service|SigintAndSigterm|SimulatedRun|Biplane)'

# What TSan builds by default: carmd and the test programs holding $tsan_tests (a
# whole build is not needed for them). ASan/UBSan build everything.
tsan_targets='carmd carmd_unit_tests carmd_angulation_tests carmd_hid_tests carmd_igtl_tests carmd_igtl_e2e_tests igtl_receive_client carmd_e2e_tests'

# Warnings are not errors here, even in CI: GCC's flow-based warnings
# (-Wmaybe-uninitialized in libstdc++'s <regex>, for one) misfire on sanitizer-
# instrumented code; the product build (scripts/build.sh) is where they are errors.
# -O2 as the product, with line tables only (-g1): a report's stack names files and lines,
# and the build is smaller and faster than with full debug information.
cmake_args=(-S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCARMD_SANITIZE="$san"
            "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O2 -g1 -DNDEBUG")
[ -n "${CARMD_SHARED_DATA:-}" ] && cmake_args+=(-DCARMD_SHARED_DATA="$CARMD_SHARED_DATA")
command -v ccache >/dev/null && cmake_args+=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
# A build dir configured with another compiler cannot be switched in place.
if [ -f "$build/CMakeCache.txt" ]; then
  old_cxx=$(sed -n 's/^CMAKE_CXX_COMPILER:[A-Z]*=//p' "$build/CMakeCache.txt")
  if [ -n "$old_cxx" ] && [ "$(readlink -f "$old_cxx")" != "$(readlink -f "$(command -v "$cxx")")" ]; then
    echo "sanitize.sh: $build was configured with $old_cxx, not $cxx; remove it or set CARMD_SANITIZE_BUILD_DIR" >&2
    exit 2
  fi
else
  cmake_args+=(-DCMAKE_CXX_COMPILER="$cxx" -DCARMD_WERROR=OFF)
fi

# Sanitizer options for every process (the build's gtest discovery included).
symbolizer=$(command -v llvm-symbolizer || command -v llvm-symbolizer-14 || true)
common="print_suppressions=0:halt_on_error=1:exitcode=86"
[ -n "$symbolizer" ] && common+=":external_symbolizer_path=$symbolizer"
export ASAN_OPTIONS="$common:detect_leaks=1:detect_stack_use_after_return=1:check_initialization_order=1:strict_init_order=1:detect_odr_violation=2:abort_on_error=0"
export LSAN_OPTIONS="suppressions=$supp/lsan.supp:print_suppressions=0"
export UBSAN_OPTIONS="$common:print_stacktrace=1:suppressions=$supp/ubsan.supp"
# TSan: report every race of a run (not just the first), fail at exit with 66.
export TSAN_OPTIONS="print_suppressions=0:halt_on_error=0:exitcode=66:second_deadlock_stack=1:suppressions=$supp/tsan.supp"
[ -n "$symbolizer" ] && TSAN_OPTIONS+=":external_symbolizer_path=$symbolizer"
# Each build reads only its own: TSan's runtime also takes UBSAN_OPTIONS (their common
# flags: exitcode, log_path), which would make its reports exit with 86 into ubsan.*.
if [ "$san" = thread ]; then unset ASAN_OPTIONS LSAN_OPTIONS UBSAN_OPTIONS; else unset TSAN_OPTIONS; fi

# ASan: keep run-time loaded libraries mapped until exit (tests/sanitizers/keep_modules.c,
# preloaded, uninstrumented), or LeakSanitizer reports what Mesa's unloaded GL driver
# still holds as leaks of "<unknown module>".
preload=
if [[ "$san" == *address* ]]; then
  mkdir -p "$build"
  preload=$build/keep_modules.so
  cc -shared -fPIC -O2 -o "$preload" "$supp/keep_modules.c"
  ASAN_OPTIONS+=":verify_asan_link_order=0"
fi
# TSan: OpenCV's parallel loops on the calling thread (tests/sanitizers/opencv_serial.cpp,
# preloaded, uninstrumented): TSan cannot see oneTBB's joins.
if [ "$san" = thread ]; then
  mkdir -p "$build"
  preload=$build/opencv_serial.so
  c++ -shared -fPIC -O2 -std=c++17 -I/usr/include/opencv4 -Wl,--no-undefined -o "$preload" "$supp/opencv_serial.cpp"
fi

start=$(date +%s)
if [ "${CARMD_SANITIZE_NO_BUILD:-}" != 1 ]; then  # 1: run the tests of the build as it is
  cmake "${cmake_args[@]}" >/dev/null
  targets=${CARMD_SANITIZE_TARGETS:-}
  [ -z "$targets" ] && [ "$san" = thread ] && targets=$tsan_targets
  # shellcheck disable=SC2086  # a list of target names
  cmake --build "$build" -j "$jobs" ${targets:+--target $targets}
fi
built=$(date +%s)
echo "sanitize.sh: $san build took $((built - start)) s"

# Reports of the test run, one file per reporting process (<exe>.<pid>).
reports=$build/sanitizer-reports
rm -rf "$reports"
mkdir -p "$reports"
if [ "$san" = thread ]; then
  TSAN_OPTIONS+=":log_path=$reports/tsan:log_exe_name=1"
else
  ASAN_OPTIONS+=":log_path=$reports/asan:log_exe_name=1"
  UBSAN_OPTIONS+=":log_path=$reports/ubsan:log_exe_name=1"
fi

if [ $# -eq 0 ]; then
  if [ "$san" = thread ]; then
    set -- -R "$tsan_tests"
  else
    set -- -L '^(unit|e2e)$'
  fi
fi

run=()
if [ "$san" = thread ]; then
  # TSan needs the address space layout it was built for; kernels with large
  # mmap_rnd_bits break it ("unexpected memory mapping"). setarch -R turns address
  # randomisation off for ctest and everything it starts.
  run=(setarch "$(uname -m)" -R)
fi

set +e
[ -n "$preload" ] && export LD_PRELOAD=$preload${LD_PRELOAD:+:$LD_PRELOAD}
"${run[@]}" ctest --test-dir "$build" --output-on-failure -j "$jobs" "$@"
rc=$?
set -e
echo "sanitize.sh: ctest took $(($(date +%s) - built)) s (exit $rc)"

shopt -s nullglob
found=("$reports"/*)
if [ ${#found[@]} -gt 0 ]; then
  echo "sanitize.sh: ${#found[@]} sanitizer report(s) in $reports:" >&2
  for f in "${found[@]}"; do
    echo "===== $(basename "$f") =====" >&2
    head -n 200 "$f" >&2
  done
  [ $rc -eq 0 ] && rc=1
fi
exit $rc
