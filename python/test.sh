#!/usr/bin/env bash
# The Python package's tests (`--setup`: only the environment): creates the virtual
# environment .venv at the repository root (once), installs maturin, numpy, scipy, pytest,
# quantecon and ray into it, builds the extension into it in the dev profile, which equals
# `cargo test`'s (Cargo.toml), with the library's features of `cargo test`, so that
# everything `cargo test` built in the same CARGO_TARGET_DIR is reused, and runs pytest. The
# tests run the `parasdm` binary that `cargo test` builds (or PARASDM_CLI).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="$(dirname "$here")/.venv"
if [[ ! -x "$venv/bin/python" ]]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --disable-pip-version-check --progress-bar off \
  maturin numpy scipy pytest quantecon ray
# `--setup`: the environment only (scripts/test.sh runs it while the Rust tests build)
if [[ "${1:-}" == "--setup" ]]; then
  exit 0
fi
cd "$here"
VIRTUAL_ENV="$venv" "$venv/bin/maturin" develop --quiet --features reuse-test-build
"$venv/bin/python" -m pytest -q tests "$@"
