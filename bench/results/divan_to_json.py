"""Turns divan's printed table (stdin) into JSON (stdout): one row per bench and argument with
fastest, slowest, median and mean in microseconds, samples and iterations.

cargo bench -p stem-bench --bench kernels | python3 bench/results/divan_to_json.py
"""

import json
import re
import sys

UNIT = {"ns": 1e-3, "µs": 1.0, "us": 1.0, "ms": 1e3, "s": 1e6}


def us(cell):
    m = re.match(r"\s*([0-9.]+)\s*(ns|µs|us|ms|s)\s*$", cell)
    return float(m.group(1)) * UNIT[m.group(2)] if m else None


rows, group, header, table = [], None, [], False
for line in sys.stdin:
    line = line.rstrip("\n")
    if "fastest" in line and "│" in line:
        table = True
        continue
    if not table:
        if line.strip():
            header.append(line)
        continue
    line = re.sub(r"^[\s│├╰─]+", "", line)
    cells = line.split("│")
    m = re.match(r"^(.*?)\s{2,}([0-9.]+\s*\S+)\s*$", cells[0])
    if not m:
        group = cells[0].strip() or group
        continue
    name = m.group(1).strip()
    values = [m.group(2)] + [c.strip() for c in cells[1:]]
    if len(values) < 6:
        continue
    rows.append(
        {
            "bench": group,
            "arg": name,
            "fastest_us": us(values[0]),
            "slowest_us": us(values[1]),
            "median_us": us(values[2]),
            "mean_us": us(values[3]),
            "samples": int(values[4]),
            "iters": int(values[5]),
        }
    )
json.dump({"preamble": header, "rows": rows}, sys.stdout, indent=1, ensure_ascii=False)
print()
