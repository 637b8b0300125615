"""World shapes beyond the generator's: mutate generated sweep scenarios and fly each with
`stem sim`, reporting every run that breaks a safety invariant.

    target/release/stem sweep --seed 7953 --count 10,6,3 --drones 3,10,16 --plant tethered --out /tmp/sw
    python3 bench/probe/world_shapes.py /tmp/sw/scenarios /tmp/shapes thin,small,clutter,allunknown,big,near_target

Variants (added to each scenario, placed near the chain's way to its targets, clear of the
initial chain, its tethers and the targets by 0.7 m): `thin` 4 walls 1.6-4 m long and 0.08-0.2 m
thick; `small` 15 ellipses 0.08-0.3 m across; `clutter` 12 ellipses 0.4-1.6 m across;
`allunknown` every obstacle unknown; `big` every obstacle 1.5 times larger (where still clear);
`near_target` one ellipse 0.8-1.5 m beyond each target's edge. Half the added obstacles are
known. Environment: STEM (the binary, default target/release/stem), SEED (the mutations' seed,
default 6). Each run directory keeps summary.json and ticks.jsonl (not the trajectory, the mcap
or the plots) and a .stderr file; a run "breaks" on a collision, a polygon violation, a SAFETY
line on stderr, or an exit code other than 0 (completed) and 3 (another outcome).
"""
import json, math, os, random, subprocess, sys, tomllib, pathlib
from concurrent.futures import ThreadPoolExecutor

STEM = os.environ.get("STEM", "target/release/stem")
SEED = int(os.environ.get("SEED", "6"))
if len(sys.argv) != 4:
    sys.exit(__doc__)
src, out, kinds = sys.argv[1], sys.argv[2], sys.argv[3].split(",")
unknown = set(kinds) - {"thin", "small", "clutter", "allunknown", "big", "near_target"}
if unknown:
    sys.exit(f"unknown variant(s) {sorted(unknown)}")
os.makedirs(out, exist_ok=True)

def seg_dist(p, a, b):
    ax, ay = a; bx, by = b; px, py = p
    dx, dy = bx - ax, by - ay
    L = dx * dx + dy * dy
    t = 0 if L == 0 else max(0, min(1, ((px - ax) * dx + (py - ay) * dy) / L))
    return math.hypot(px - ax - t * dx, py - ay - t * dy)

def clear(sc, c, r, margin=0.7):
    init = sc["chain"]["initial"]; gs = sc["chain"].get("ground_station", [0.0, 0.0])
    pts = [gs] + init
    for a, b in zip(pts, pts[1:]):
        if seg_dist(c, a, b) < r + margin: return False
    for t in sc["mission"]["targets"]:
        if math.hypot(c[0] - t[0], c[1] - t[1]) < r + margin: return False
    return True

def place(sc, rng, r, tries=200):
    init = sc["chain"]["initial"]; tg = sc["mission"]["targets"]
    for _ in range(tries):
        a = rng.choice(init); b = rng.choice(tg)
        t = rng.random()
        c = [a[0] + t * (b[0] - a[0]) + rng.gauss(0, 2.0), a[1] + t * (b[1] - a[1]) + rng.gauss(0, 2.0)]
        if clear(sc, c, r): return c
    return None

def mutate(sc, kind, rng):
    obs = sc.setdefault("obstacle", [])
    if kind == "thin":
        for _ in range(4):
            a = rng.uniform(0.8, 2.0); b = rng.uniform(0.04, 0.1)
            c = place(sc, rng, a)
            if c: obs.append(dict(center=c, semi_axes=[a, b], angle=rng.uniform(-3.1, 3.1), known=rng.random() < 0.5))
    elif kind == "small":
        for _ in range(15):
            a = rng.uniform(0.04, 0.15); b = rng.uniform(0.04, a)
            c = place(sc, rng, a)
            if c: obs.append(dict(center=c, semi_axes=[a, b], angle=rng.uniform(-3.1, 3.1), known=rng.random() < 0.5))
    elif kind == "clutter":
        for _ in range(12):
            a = rng.uniform(0.2, 0.8); b = rng.uniform(0.1, a)
            c = place(sc, rng, a)
            if c: obs.append(dict(center=c, semi_axes=[a, b], angle=rng.uniform(-3.1, 3.1), known=rng.random() < 0.5))
    elif kind == "allunknown":
        for o in obs: o["known"] = False
    elif kind == "big":
        keep = []
        for o in obs:
            s = [x * 1.5 for x in o["semi_axes"]]
            if clear(sc, o["center"], max(s)): o["semi_axes"] = s
            keep.append(o)
        sc["obstacle"] = keep
    elif kind == "near_target":
        for t in sc["mission"]["targets"]:
            for _ in range(50):
                a = rng.uniform(0.3, 1.0); ang = rng.uniform(0, 6.283); d = a + rng.uniform(0.8, 1.5)
                c = [t[0] + d * math.cos(ang), t[1] + d * math.sin(ang)]
                if clear(sc, c, a, 0.7):
                    obs.append(dict(center=c, semi_axes=[a, a * rng.uniform(0.3, 1)], angle=0.0, known=rng.random() < 0.5)); break

def val(v):
    if isinstance(v, bool): return "true" if v else "false"
    if isinstance(v, str): return json.dumps(v)
    if isinstance(v, list): return "[" + ", ".join(val(x) for x in v) + "]"
    return repr(v)

def dump(sc):
    lines = []
    for k, v in sc.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and v and not isinstance(v[0], dict)):
            lines.append(f"{k} = {val(v)}")
    for k, v in sc.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            for kk, vv in v.items(): lines.append(f"{kk} = {val(vv)}")
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for o in v:
                lines.append(f"\n[[{k}]]")
                for kk, vv in o.items(): lines.append(f"{kk} = {val(vv)}")
    return "\n".join(lines) + "\n"

jobs = []
for i, f in enumerate(sorted(pathlib.Path(src).glob("*.toml"))):
    base = tomllib.loads(f.read_text())
    for kind in kinds:
        sc = json.loads(json.dumps(base))
        rng = random.Random((SEED * 1000003 + i * 7919 + sum(map(ord, kind))))
        mutate(sc, kind, rng)
        sc["name"] = f"{sc['name']}-{kind}"
        p = pathlib.Path(out) / f"{sc['name']}.toml"
        p.write_text(dump(sc))
        jobs.append(p)

def run(p):
    d = str(p)[:-5]
    r = subprocess.run([STEM, "sim", str(p), "--out", d], capture_output=True, text=True)
    try: s = json.load(open(os.path.join(d, "summary.json")))
    except Exception: s = {}
    bad = ("SAFETY violation" in r.stderr) or ("COLLISION" in r.stderr)
    for f in ("run.mcap", "trajectory.csv"):
        try: os.remove(os.path.join(d, f))
        except OSError: pass
    import shutil; shutil.rmtree(os.path.join(d, "plots"), ignore_errors=True)
    open(d + ".stderr", "w").write(r.stderr[-3000:])
    col = s.get("safety", {}).get("collisions")
    pv = s.get("safety", {}).get("polygon_violations", {}).get("count")
    return p.stem, r.returncode, s.get("outcome"), col, pv, bad or not s, r.stderr.strip().splitlines()[-1:] if r.returncode not in (0, 3) else ""

with ThreadPoolExecutor(2) as ex:
    res = list(ex.map(run, jobs))
broke = 0
for name, rc, outc, col, pv, bad, err in res:
    flag = bad or (col not in (0, None)) or (pv not in (0, None)) or rc not in (0, 3)
    broke += flag
    print(("BROKE " if flag else "ok    ") + f"{name} rc {rc} {outc} col {col} pv {pv} {err}")
print(f"broke {broke} of {len(res)}")
