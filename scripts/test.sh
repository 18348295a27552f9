#!/usr/bin/env bash
# The whole test suite on a fresh Debian 12 machine: set-up, build, ctest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/build.sh
ctest --test-dir build --output-on-failure -j "$(nproc)" "$@"
# A short pass of every fuzz target (docs/fuzzing.md): fails on any crash.
[ "${CARMD_FUZZ_SECONDS:-10}" = 0 ] || bash scripts/fuzz.sh "${CARMD_FUZZ_SECONDS:-10}"
# The unit and end-to-end tests again, built with clang's ASan + UBSan in build-asan/
# (docs/trust.md, "Sanitizers"): fails on any test failure or sanitizer report.
[ "${CARMD_SANITIZE_CI:-1}" = 0 ] || bash scripts/sanitize.sh address,undefined
