#!/usr/bin/env bash
# What recording run.mcap costs the process graph (issue 21): the end-to-end tick p50/p99 of
# `stem launch --rate lockstep --latency` with and without `--no-mcap`, alternating runs on the
# latency bench's generated mission (1000 ticks), and the size of run.mcap.
#
#   cargo build --release --workspace --bins && bench/mcap-cost.sh [RUNS] [DRONES...]
#
# Prints one line per run (drones, mode, tick p50 us, tick p99 us, ticks, run.mcap bytes) and
# the median of each mode. This machine's run-to-run spread is large (a shared VM): compare
# medians over many alternating runs, never two single runs.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-7}
shift || true
drones=("${@:-3 16}")
work=target/mcap-cost
for nd in ${drones[@]}; do
  mkdir -p "$work/nd$nd"
  # The latency bench writes its generated mission to WORK/latency.toml.
  target/release/latency --ticks 1000 --drones "$nd" --samples 100 --work "$work/nd$nd" >/dev/null 2>&1
  sc="$work/nd$nd/latency.toml"
  for i in $(seq "$runs"); do
    for mode in mcap no-mcap; do
      out="$work/nd$nd/run"
      rm -rf "$out"
      flag=(); [ "$mode" = no-mcap ] && flag=(--no-mcap)
      target/release/stem launch "$sc" --out "$out" --no-plots --latency "${flag[@]}" >/dev/null 2>&1 || true
      python3 - "$out" "$nd" "$mode" <<'PY'
import json, os, sys
out, nd, mode = sys.argv[1:4]
s = json.load(open(os.path.join(out, "summary.json")))
t = s["latency"]["tick"]
p = os.path.join(out, "run.mcap")
print(nd, mode, round(t["p50_us"]), round(t["p99_us"]), s["ticks"], os.path.getsize(p) if os.path.exists(p) else 0)
PY
    done
  done
done | tee "$work/runs.txt"
python3 - "$work/runs.txt" <<'PY'
import sys, statistics
rows = [l.split() for l in open(sys.argv[1]) if l.strip()]
for nd in sorted({r[0] for r in rows}, key=int):
    for mode in ("mcap", "no-mcap"):
        p50 = [int(r[2]) for r in rows if r[0] == nd and r[1] == mode]
        p99 = [int(r[3]) for r in rows if r[0] == nd and r[1] == mode]
        size = [int(r[5]) for r in rows if r[0] == nd and r[1] == mode]
        print(f"Nd {nd:>2} {mode:>8}: tick p50 median {statistics.median(p50):.0f} us "
              f"(min {min(p50)}, max {max(p50)}), p99 median {statistics.median(p99):.0f} us, "
              f"run.mcap {statistics.median(size)/1e6:.1f} MB per {rows[0][4]} ticks, {len(p50)} runs")
PY
