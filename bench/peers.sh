#!/usr/bin/env bash
# Peer comparison: parasdm vs QuantEcon DiscreteDP and pymdptoolbox on the same seeded random
# sparse MDPs. Usage: bench/peers.sh [sizes] [timeout-seconds-per-peer-run] [repeats] [rounds]
#   e.g. bench/peers.sh 1000,10000,100000 120 3 2
# Every method, parasdm's and the peers', is timed `repeats` times (default 3) in each of
# `rounds` rounds (default 2; parasdm first in even rounds, the peers first in odd ones, so
# that a drift of the shared machine's speed does not favour either); the table gives the
# shortest of all.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
sizes="${1:-1000,10000,100000,1000000}"
timeout="${2:-120}"
repeats="${3:-3}"
rounds="${4:-2}"
cd "$here/.."
if [ ! -x "$here/.venv/bin/python" ]; then
    python3 -m venv "$here/.venv"
fi
"$here/.venv/bin/pip" install -q quantecon pymdptoolbox
mkdir -p "$here/data"
cargo build --release --example export_mdp
PARASDM_EXPORT_KEEP_GOING=1 PARASDM_EXPORT_REPEATS="$repeats" PARASDM_EXPORT_SIZES="$sizes" PARASDM_EXPORT_DIR="$here/data" ./target/release/examples/export_mdp
"$here/.venv/bin/python" "$here/peers.py" --data "$here/data" --sizes "$sizes" --timeout "$timeout" --repeats "$repeats" \
    --rounds "$rounds" --retime ./target/release/examples/export_mdp --markdown "$here/data/table.md"
