#!/usr/bin/env bash
# libFuzzer targets for every parser of outside input (docs/fuzzing.md).
#   bash scripts/fuzz.sh SECONDS [TARGET...]
# Configures and builds build-fuzz/ (clang-14, ASan + UBSan, UBSan findings fatal),
# seeds a working corpus per target (fuzz/seeds/, the formats' examples in the tree,
# the shared real data under CARMD_SHARED_DATA, default ../shared/data), runs each
# target for SECONDS and prints one JSON line per target:
#   {"target":"…","execs":N,"crashes":K,"corpus":M,"seconds":S}
# Exit status 1 if any target crashed (or leaked, timed out, ran out of memory).
# Environment: FUZZ_JOBS (build parallelism, 2), FUZZ_PARALLEL (targets run at once, 2),
# FUZZ_RUNS (stop each target after that many executions, SECONDS still the cap),
# CARMD_FUZZ_BIG_SEEDS=1 (add one whole JPEG frame of a real run to the DICOM targets:
# slower executions, the JPEG decoder reached), CC/CXX (clang-14 by default).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

seconds=${1:?usage: bash scripts/fuzz.sh SECONDS [TARGET...]}
shift
all_targets=(angulation_serial angulation_udp hid_descriptor hid_recording config xa_run
             volume_metaimage volume_nrrd volume_nifti volume_dicom vtk_legacy vtk_xml
             igtl http_settings http_mirror pacs_received angulation_track raw_recording)
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=("${all_targets[@]}")
for t in "${targets[@]}"; do
  [[ " ${all_targets[*]} " == *" $t "* ]] || { echo "fuzz.sh: unknown target '$t' (one of: ${all_targets[*]})" >&2; exit 2; }
done

shared=${CARMD_SHARED_DATA:-$root/../shared/data}
build=$root/build-fuzz
jobs=${FUZZ_JOBS:-2}
parallel=${FUZZ_PARALLEL:-2}
flags="-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"

# --- build --------------------------------------------------------------------
launcher=()
command -v ccache >/dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
if [ ! -f "$build/build.ninja" ]; then
  CC=${CC:-clang-14} CXX=${CXX:-clang++-14} cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DCARMD_FUZZ=ON -DBUILD_TESTING=OFF -DCARMD_SHARED_DATA="$shared" "${launcher[@]}" \
    -DCMAKE_CXX_FLAGS="$flags" >"$build.configure.log" 2>&1 || { cat "$build.configure.log" >&2; exit 1; }
fi
build_targets=()
for t in "${targets[@]}"; do build_targets+=("fuzz_$t"); done
# -k 0: a target that does not build is reported (and fails the run); the others still run.
if ! cmake --build "$build" -j "$jobs" --target "${build_targets[@]}" -- -k 0 >"$build/build.log" 2>&1; then
  grep -E 'error|FAILED' "$build/build.log" | head -20 >&2
fi
built=()
status=0
for t in "${targets[@]}"; do
  if [ -x "$build/bin/fuzz_$t" ] && ! grep -q "FAILED: .*fuzz_$t\b" "$build/build.log"; then
    built+=("$t")
  else
    printf '{"target":"%s","error":"build failed (build-fuzz/build.log)"}\n' "$t"
    status=1
  fi
done
targets=("${built[@]}")

# --- corpora --------------------------------------------------------------------
# Seeds per target: directories and files. Missing shared data is skipped (a note).
seeds_for() {
  case $1 in
    hid_descriptor) echo "$shared/hid/ms_3button_mouse_intellieye_045e_0040.rdesc.bin
                          $shared/hid/ms_nano_transceiver_v2_wireless_045e_0745_if1.rdesc.bin" ;;
    hid_recording) echo "$shared/hid/contour_rollermouse_red_0b33_1004.hid" ;;
    config) echo "$root/daemon/default_config.toml" ;;
    vtk_legacy) echo "$shared/xa-phantom/centerlines.vtk" ;;
    vtk_xml) echo "$shared/mra-aorta/aorta-centerline.vtp" ;;
  esac
}
made_seeds() {  # DICOM seeds made from the shared runs (fuzz/make_seeds.py), into $2
  local t=$1 dir=$2 mk="python3 $root/fuzz/make_seeds.py"
  case $t in
    xa_run)
      for im in IM1 IM2 IM5 IM8; do
        [ -f "$shared/xa-phantom/$im.dcm" ] && $mk xa "$shared/xa-phantom/$im.dcm" "$dir/seed-$im-native.dcm"
      done
      [ -f "$shared/dicom-decode/XA1_JPLL.dcm" ] && $mk xa "$shared/dicom-decode/XA1_JPLL.dcm" "$dir/seed-XA1-native.dcm"
      if [ "${CARMD_FUZZ_BIG_SEEDS:-0}" = 1 ] && [ -f "$shared/xa-phantom/IM8.dcm" ]; then
        $mk xa-jpeg "$shared/xa-phantom/IM8.dcm" "$dir/seed-IM8-jpeg1.dcm"
      fi ;;
    volume_dicom)
      $mk series "$dir/seed-ct"
      [ -f "$shared/dicom-decode/XA1_JPLL.dcm" ] && $mk xa "$shared/dicom-decode/XA1_JPLL.dcm" "$dir/seed-XA1-native.dcm"
      [ -f "$shared/xa-phantom/IM5.dcm" ] && $mk xa "$shared/xa-phantom/IM5.dcm" "$dir/seed-IM5-native.dcm" ;;
    pacs_received)
      [ -f "$shared/xa-phantom/IM1.dcm" ] && $mk dataset "$shared/xa-phantom/IM1.dcm" "$dir/seed-IM1-dataset"
      [ -f "$shared/xa-phantom/IM5.dcm" ] && $mk xa "$shared/xa-phantom/IM5.dcm" "$dir/seed-IM5-file.dcm"
      $mk series "$dir/seed-ct" && rm -f "$dir/seed-ct.series" ;;
  esac
  return 0
}

run_one() {
  local t=$1 corpus=$build/corpus/$1 art=$build/artifacts/$1 log=$build/logs/$1.log
  mkdir -p "$corpus" "$art" "$build/logs"
  if [ -d "$root/fuzz/seeds/$t" ]; then cp -n "$root/fuzz/seeds/$t"/* "$corpus/" 2>/dev/null || true; fi
  for s in $(seeds_for "$t"); do
    if [ -f "$s" ]; then cp -n "$s" "$corpus/seed-$(basename "$s")"; else echo "fuzz.sh: $t: seed $s not found" >&2; fi
  done
  made_seeds "$t" "$corpus" || echo "fuzz.sh: $t: making the DICOM seeds failed" >&2
  local before
  find "$art" -type f \( -name 'crash-*' -o -name 'leak-*' -o -name 'timeout-*' -o -name 'oom-*' \) | sort >"$build/logs/$t.before"
  before=$(wc -l <"$build/logs/$t.before")
  local args=(-max_total_time="$seconds" -print_final_stats=1 -rss_limit_mb=2048 -malloc_limit_mb=2048
              -timeout=25 -artifact_prefix="$art/")
  [ -n "${FUZZ_RUNS:-}" ] && args+=(-runs="$FUZZ_RUNS")
  [ -f "$root/fuzz/dict/$t.dict" ] && args+=(-dict="$root/fuzz/dict/$t.dict")
  # Per-target flags (later flags win), one per line, # comments.
  if [ -f "$root/fuzz/options/$t.options" ]; then
    while read -r opt; do [ -n "$opt" ] && [ "${opt#\#}" = "$opt" ] && args+=("$opt"); done <"$root/fuzz/options/$t.options"
  fi
  local start=$SECONDS
  ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:allocator_may_return_null=1} \
  UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1} \
    "$build/bin/fuzz_$t" "${args[@]}" "$corpus" >"$log" 2>&1 || true
  local execs crashes files
  execs=$(sed -n 's/^stat::number_of_executed_units: *\([0-9]*\).*/\1/p' "$log" | tail -1)
  crashes=$(( $(find "$art" -type f \( -name 'crash-*' -o -name 'leak-*' -o -name 'timeout-*' -o -name 'oom-*' \) | wc -l) - before ))
  find "$art" -type f \( -name 'crash-*' -o -name 'leak-*' -o -name 'timeout-*' -o -name 'oom-*' \) | sort |
    comm -13 "$build/logs/$t.before" - >"$build/logs/$t.new"
  files=$(find "$corpus" -type f | wc -l)
  # A run that died before its stats (a crash in the seeds) still counts its artifacts.
  printf '{"target":"%s","execs":%s,"crashes":%s,"corpus":%s,"seconds":%s}\n' \
    "$t" "${execs:-0}" "$crashes" "$files" "$((SECONDS - start))" >"$build/logs/$t.json"
}

pids=()
for t in "${targets[@]}"; do
  run_one "$t" &
  pids+=($!)
  if [ ${#pids[@]} -ge "$parallel" ]; then wait "${pids[0]}"; pids=("${pids[@]:1}"); fi
done
wait

for t in "${targets[@]}"; do
  cat "$build/logs/$t.json"
  grep -q '"crashes":0,' "$build/logs/$t.json" && continue
  status=1
  echo "fuzz.sh: $t: see $build/logs/$t.log and $build/artifacts/$t/" >&2
  # What a CI log needs to reproduce it elsewhere: the sanitizer's report and the input.
  sed -n '/^==[0-9]*==ERROR\|runtime error:\|^terminate called\|^==[0-9]*== ERROR: libFuzzer/,/^SUMMARY:/p' "$build/logs/$t.log" | head -80 >&2
  while read -r a; do
    [ -f "$a" ] || continue
    if [ "$(stat -c %s "$a")" -le 65536 ]; then
      echo "fuzz.sh: $t: input $(basename "$a") (base64, decode with base64 -d):" >&2
      base64 -w 100 "$a" >&2
    else
      echo "fuzz.sh: $t: input $(basename "$a") is $(stat -c %s "$a") bytes, not printed" >&2
    fi
  done <"$build/logs/$t.new"
done
exit $status
