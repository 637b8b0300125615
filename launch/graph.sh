#!/usr/bin/env bash
# Starts the default process graph by hand, without the launcher: one process per role, the
# same binaries and arguments as launch/graphs/default.toml, and `stem record` writing the run
# directory. Read it, edit it, swap a line for your own process.
#
#   launch/graph.sh SCENARIO OUT_DIR [RATE]      (RATE: lockstep | realtime | xN; default lockstep)
#
# Binaries come from $STEM_BIN (default target/release; build them with
# `cargo build --release --workspace --bins`). Ctrl-C stops every process.
set -euo pipefail
if [ $# -lt 2 ]; then
    echo "usage: $0 SCENARIO OUT_DIR [RATE]" >&2
    exit 2
fi
SCENARIO=$1
OUT=$2
RATE=${3:-lockstep}
BIN=${STEM_BIN:-target/release}
RUN=byhand-$$
ND=$("$BIN/stem" check "$SCENARIO" --print drones)
GS=$("$BIN/stem" check "$SCENARIO" --print gs-lidar)
COMMON=(--scenario "$SCENARIO" --run "$RUN" --rate "$RATE")
mkdir -p "$OUT/logs"

pids=()
stop() { kill "${pids[@]}" 2>/dev/null || true; }
trap stop INT TERM

# The recorder subscribes first, so it sees tick 0; the physics waits for every stage.
"$BIN/stem" record "$SCENARIO" --run "$RUN" --out "$OUT" --no-plots &
recorder=$!
"$BIN/stem-physics" "${COMMON[@]}" 2>"$OUT/logs/physics.log" & pids+=($!)
for i in $(seq 1 "$ND"); do
    "$BIN/stem-lidar" "${COMMON[@]}" --drone "$i" 2>"$OUT/logs/lidar-$i.log" & pids+=($!)
done
if [ "$GS" = true ]; then
    "$BIN/stem-lidar" "${COMMON[@]}" --gs 2>"$OUT/logs/lidar-gs.log" & pids+=($!)
fi
"$BIN/stem-freespace" "${COMMON[@]}" 2>"$OUT/logs/freespace.log" & pids+=($!)
"$BIN/stem-planner" "${COMMON[@]}" 2>"$OUT/logs/planner.log" & pids+=($!)
rm -f "$OUT/supervisor.checkpoint.json"
"$BIN/stem-supervisor" "${COMMON[@]}" --checkpoint "$OUT/supervisor.checkpoint.json" 2>"$OUT/logs/supervisor.log" & pids+=($!)
"$BIN/stem-mpc" "${COMMON[@]}" 2>"$OUT/logs/mpc.log" & pids+=($!)

# The recorder's exit code is the mission's (0 completed, 3 otherwise); the stages end with it.
set +e
wait "$recorder"
code=$?
wait "${pids[@]}" 2>/dev/null
exit $code
