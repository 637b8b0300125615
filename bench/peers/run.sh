#!/usr/bin/env bash
# Peer comparison: exports the planner NLP and one MPC tick of thesis-known (with our times on
# the same data), installs scipy and CasADi from PyPI into a venv, and solves the same problems
# with scipy SLSQP, CasADi + IPOPT and CasADi + qpOASES. See solve.py.
#
# bench/peers/run.sh [OUT_JSON]   (default bench/results/peers.json); PEERS_VENV overrides the
# venv directory (default bench/peers/.venv); PEERS_SCENARIO the scenario of launch/scenarios/
# (default thesis-known; chain-10 for Nd = 10) and PEERS_TICK the first MPC tick (default 20).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
out=${1:-$root/bench/results/peers.json}
venv=${PEERS_VENV:-$here/.venv}
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install --quiet --disable-pip-version-check numpy scipy casadi
cd "$root"
cargo build --release --quiet -p stem-bench --bin export-peers
target=${CARGO_TARGET_DIR:-$root/target}
scenario=${PEERS_SCENARIO:-thesis-known}
if [ "$scenario" = thesis-known ]; then data="$here/data"; else data="$here/data-$scenario"; fi
mkdir -p "$data"
"$target/release/export-peers" --scenario "$scenario" --tick "${PEERS_TICK:-20}" --out "$data"
mkdir -p "$(dirname "$out")"
"$venv/bin/python" "$here/solve.py" "$data" "$out" -- "$target/release/export-peers" --scenario "$scenario"
