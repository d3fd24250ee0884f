#!/usr/bin/env bash
# The whole test suite: installs what the tests need besides the Rust toolchain (headless
# Chromium for the viewer's browser test), then runs `cargo test` with any arguments given.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-test-deps.sh
cargo test "$@"
