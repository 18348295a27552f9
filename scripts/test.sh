#!/usr/bin/env bash
# The whole test suite on a fresh Debian 12 machine: set-up, build, ctest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/build.sh
ctest --test-dir build --output-on-failure -j "$(nproc)" "$@"
# A short pass of every fuzz target (docs/fuzzing.md): fails on any crash.
[ "${CARMD_FUZZ_SECONDS:-10}" = 0 ] || bash scripts/fuzz.sh "${CARMD_FUZZ_SECONDS:-10}"
