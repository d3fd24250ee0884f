#!/usr/bin/env bash
# The whole test suite: installs what the tests need besides the Rust toolchain and Python 3
# (headless Chromium for the viewer's browser test; the Python package's virtual environment),
# runs `cargo test` with any arguments given, then the Python package's tests (python/test.sh:
# the extension built with the same profile, pytest). The downloads run while the Rust tests
# build.
set -euo pipefail
cd "$(dirname "$0")/.."
logs="$(mktemp -d)"
scripts/install-test-deps.sh >"$logs/chromium.log" 2>&1 &
chromium=$!
python/test.sh --setup >"$logs/python-setup.log" 2>&1 &
venv=$!
# a background step that failed: its log, then the failure
finish() {
  if ! wait "$1"; then
    cat "$2" >&2
    echo "error: $3 failed (log above)" >&2
    exit 1
  fi
  cat "$2"
}
# Property tests draw their cases from a fixed seed, so a failing run can be repeated case for
# case; set PROPTEST_RNG_SEED to another number to explore other cases.
export PROPTEST_RNG_SEED="${PROPTEST_RNG_SEED:-20261217}"
cargo test --no-run "$@"
finish "$chromium" "$logs/chromium.log" "installing Chromium"
cargo test "$@"
finish "$venv" "$logs/python-setup.log" "setting up the Python environment"
python/test.sh
