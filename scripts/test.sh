#!/usr/bin/env bash
# The whole test suite: installs what the tests need besides the Rust toolchain and Python 3
# (headless Chromium for the viewer's browser test), runs `cargo test` with any arguments
# given, then the Python package's tests (python/test.sh: its virtual environment, the
# extension built with the same profile, pytest).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-test-deps.sh
# Property tests draw their cases from a fixed seed, so a failing run can be repeated case for
# case; set PROPTEST_RNG_SEED to another number to explore other cases.
export PROPTEST_RNG_SEED="${PROPTEST_RNG_SEED:-20261217}"
cargo test "$@"
python/test.sh
