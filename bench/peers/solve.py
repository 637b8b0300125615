"""Peer solvers on the problems exported by `export-peers` (see run.sh).

Planner NLP (thesis 3.3-3.13, first target of thesis-known): scipy SLSQP and CasADi + IPOPT,
from each of our primary starts, best admissible end point kept. Clearances are Euclidean
distances to ellipses; neither peer has an exact point-ellipse or segment-ellipse distance, so
the ellipse boundary is sampled (SAMPLES points each; distance to a sample >= the exact
distance, so the sampled constraints are a slight relaxation) and every peer answer is then
checked with our exact geometry (`export-peers --verify`).

MPC tick (a path-following tick of thesis-known, the conic program our MPC built):
CasADi + qpOASES on the program without its second-order cones (qpOASES takes QPs only; the
script reports whether the cones hold at its solution), and CasADi + IPOPT on the NLP with the
exact minimum-distance constraints |p_i - p_j| >= d in place of our linearised rows, the
cones as smooth quadratic constraints.

Times are wall-clock medians of repeated solves (problem construction excluded), ours were
measured by `export-peers` in Rust on the same data.

Usage: python solve.py DATA_DIR OUT_JSON -- VERIFY_COMMAND...
"""

import json
import math
import subprocess
import sys
import time

import numpy as np
import scipy
from scipy.optimize import minimize
import casadi as ca

SAMPLES = 72
FEAS_TOL = 1e-6


def median_time(fn, reps):
    out = None
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2], out


def boundary(e, k=SAMPLES):
    (cx, cy), (a, b), th = e["center"], e["semi_axes"], e["angle"]
    t = np.linspace(0.0, 2.0 * math.pi, k, endpoint=False)
    c, s = math.cos(th), math.sin(th)
    x, y = a * np.cos(t), b * np.sin(t)
    return np.stack([cx + c * x - s * y, cy + s * x + c * y], axis=1)


class Planner:
    def __init__(self, d):
        self.d = d
        self.nd = len(d["current"])
        self.gs = np.array(d["ground_station"])
        self.target = np.array(d["target"])
        self.obs = d["obstacles"]
        self.bpts = np.concatenate([boundary(e) for e in self.obs])  # (E*K, 2)

    def chain(self, x):
        return np.vstack([x.reshape(self.nd, 2), self.gs])

    def cost(self, x):
        c = self.chain(x)
        d = self.d
        return d["alpha"] * np.sum((c[0] - self.target) ** 2) + d["beta"] * np.sum(
            (c[:-1] - c[1:]) ** 2
        )

    def cons(self, x):
        """Every constraint as g(x) >= 0 (numpy)."""
        d = self.d
        c = self.chain(x)
        seg = c[1:] - c[:-1]
        l2 = np.sum(seg**2, axis=1)
        g = [l2 - d["tether_min"] ** 2, d["tether_max"] ** 2 - l2]
        drones = c[:-1]
        for e in self.obs:
            (cx, cy), (a, b), th = e["center"], e["semi_axes"], e["angle"]
            co, si = math.cos(th), math.sin(th)
            rx, ry = drones[:, 0] - cx, drones[:, 1] - cy
            lx, ly = co * rx + si * ry, -si * rx + co * ry
            g.append((lx / a) ** 2 + (ly / b) ** 2 - 1.0)
        q = self.bpts
        dd = drones[:, None, :] - q[None, :, :]
        g.append((np.sum(dd**2, axis=2) - d["delta"] ** 2).ravel())
        p0 = c[:-1][:, None, :]
        s = seg[:, None, :]
        t = np.clip(np.sum((q[None] - p0) * s, axis=2) / np.maximum(l2[:, None], 1e-12), 0, 1)
        foot = p0 + t[:, :, None] * s
        g.append((np.sum((foot - q[None]) ** 2, axis=2) - d["sigma"] ** 2).ravel())
        return np.concatenate([np.atleast_1d(v).ravel() for v in g])

    def casadi_problem(self):
        d = self.d
        x = ca.SX.sym("x", 2 * self.nd)
        pts = [ca.vertcat(x[2 * i], x[2 * i + 1]) for i in range(self.nd)] + [ca.DM(self.gs)]
        f = d["alpha"] * ca.sumsqr(pts[0] - ca.DM(self.target))
        g = []
        for i in range(self.nd):
            seg = pts[i + 1] - pts[i]
            l2 = ca.sumsqr(seg)
            f += d["beta"] * l2
            g += [l2 - d["tether_min"] ** 2, d["tether_max"] ** 2 - l2]
        for i in range(self.nd):
            for e in self.obs:
                (cx, cy), (a, b), th = e["center"], e["semi_axes"], e["angle"]
                co, si = math.cos(th), math.sin(th)
                rx, ry = pts[i][0] - cx, pts[i][1] - cy
                g.append(((co * rx + si * ry) / a) ** 2 + ((-si * rx + co * ry) / b) ** 2 - 1.0)
        q = self.bpts
        for i in range(self.nd):
            for k in range(len(q)):
                g.append(ca.sumsqr(pts[i] - ca.DM(q[k])) - d["delta"] ** 2)
        for i in range(self.nd):
            p0, seg = pts[i], pts[i + 1] - pts[i]
            l2 = ca.fmax(ca.sumsqr(seg), 1e-12)
            for k in range(len(q)):
                qk = ca.DM(q[k])
                t = ca.fmin(ca.fmax(ca.dot(qk - p0, seg) / l2, 0), 1)
                g.append(ca.sumsqr(p0 + t * seg - qk) - d["sigma"] ** 2)
        g = ca.vertcat(*g)
        return x, f, g

    def best(self, ends):
        ok = [(self.cost(x), x) for x in ends if x is not None and np.min(self.cons(x)) >= -FEAS_TOL]
        if not ok:
            return None
        return min(ok, key=lambda p: p[0])[1]


def run_planner(d, reps):
    pl = Planner(d)
    starts = [np.array(s, dtype=float).ravel() for s in d["starts"]]
    out = []

    def slsqp():
        ends = []
        for x0 in starts:
            r = minimize(
                pl.cost,
                x0,
                method="SLSQP",
                constraints=[{"type": "ineq", "fun": pl.cons}],
                options={"maxiter": 200, "ftol": 1e-9},
            )
            ends.append(r.x)
        return pl.best(ends)

    t, x = median_time(slsqp, reps)
    out.append(("scipy SLSQP", t, x))

    xs, f, g = pl.casadi_problem()
    solver = ca.nlpsol(
        "planner",
        "ipopt",
        {"x": xs, "f": f, "g": g},
        {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-8},
    )
    ng = g.shape[0]

    def ipopt():
        ends = []
        for x0 in starts:
            r = solver(x0=x0, lbg=np.zeros(ng), ubg=np.full(ng, np.inf))
            ends.append(np.array(r["x"]).ravel())
        return pl.best(ends)

    t, x = median_time(ipopt, reps)
    out.append(("CasADi + IPOPT", t, x))
    return pl, out


def dense(trip, rows, cols, symmetric=False):
    m = np.zeros((rows, cols))
    for r, c, v in trip:
        m[r, c] += v
        if symmetric and r != c:
            m[c, r] += v
    return m


def cone_violation(p, A, z):
    s = np.array(p["b"]) - A @ z
    row = p["zero"] + p["nonneg"]
    worst = -np.inf
    for dim in p["soc"]:
        worst = max(worst, np.linalg.norm(s[row + 1 : row + dim]) - s[row])
        row += dim
    return worst


def run_mpc(d, reps):
    p = d["program"]
    n, m = p["n"], p["m"]
    P = dense(p["p"], n, n, symmetric=True)
    q = np.array(p["q"])
    A = dense(p["a"], m, n)
    b = np.array(p["b"])
    ne, ni = p["zero"], p["nonneg"]
    out = []

    # qpOASES: the program without its cones.
    rows = ne + ni
    lba = np.concatenate([b[:ne], np.full(ni, -np.inf)])
    qp = ca.conic(
        "mpc_qp",
        "qpoases",
        {"h": ca.DM(P).sparsity(), "a": ca.DM(A[:rows]).sparsity()},
        {"printLevel": "none", "error_on_fail": False},
    )
    H, G, Aq, LBA, UBA = ca.DM(P), ca.DM(q), ca.DM(A[:rows]), ca.DM(lba), ca.DM(b[:rows])
    t, sol = median_time(lambda: qp(h=H, g=G, a=Aq, lba=LBA, uba=UBA), reps)
    z = np.array(sol["x"]).ravel()
    out.append(
        (
            "CasADi + qpOASES (QP: our program without its cones)",
            t,
            float(0.5 * z @ P @ z + q @ z),
            qp.stats().get("return_status", qp.stats().get("success")),
            cone_violation(p, A, z),
        )
    )

    # IPOPT: exact minimum distance, cones as quadratic constraints.
    zs = ca.SX.sym("z", n)
    f = 0.5 * ca.mtimes([zs.T, ca.DM(P), zs]) + ca.dot(ca.DM(q), zs)
    md = {r["row"]: r for r in p["min_distance"]}
    g, lbg, ubg = [], [], []
    Az = ca.mtimes(ca.DM(A), zs)
    for r in range(ne):
        g.append(Az[r] - b[r])
        lbg.append(0.0)
        ubg.append(0.0)
    for r in range(ne, ne + ni):
        if r in md:
            row = md[r]
            pa = ca.vertcat(zs[row["a"][0]], zs[row["a"][1]])
            pb = (
                ca.vertcat(zs[row["b"][0]], zs[row["b"][1]])
                if row["b"] is not None
                else ca.DM(row["point"])
            )
            g.append(ca.sumsqr(pa - pb) - row["distance"] ** 2)
        else:
            g.append(b[r] - Az[r])
        lbg.append(0.0)
        ubg.append(np.inf)
    row = ne + ni
    for dim in p["soc"]:
        s = [b[row + k] - Az[row + k] for k in range(dim)]
        g.append(s[0])
        g.append(s[0] ** 2 - sum(v**2 for v in s[1:]))
        lbg += [0.0, 0.0]
        ubg += [np.inf, np.inf]
        row += dim
    nlp = ca.nlpsol(
        "mpc_nlp",
        "ipopt",
        {"x": zs, "f": f, "g": ca.vertcat(*g)},
        {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"},
    )
    x0 = np.array(d["hold"])
    t, sol = median_time(lambda: nlp(x0=x0, lbg=lbg, ubg=ubg), reps)
    out.append(
        (
            "CasADi + IPOPT (NLP: exact min distance)",
            t,
            float(sol["f"]),
            nlp.stats().get("return_status"),
            None,
        )
    )
    return out


def main():
    args = sys.argv[1:]
    sep = args.index("--") if "--" in args else len(args)
    data, out_json, verify = args[0], args[1], args[sep + 1 :]
    planner = json.load(open(f"{data}/planner.json"))
    mpc = json.load(open(f"{data}/mpc.json"))
    print(f"numpy {np.__version__}, scipy {scipy.__version__}, casadi {ca.__version__}")
    pl, prow = run_planner(planner, reps=3)
    answers = [
        {"solver": name, "configuration": x.reshape(-1, 2).tolist()}
        for name, _, x in prow
        if x is not None
    ]
    checked = {}
    if verify and answers:
        path = f"{data}/answers.json"
        json.dump(answers, open(path, "w"))
        res = subprocess.run(verify + ["--verify", path], capture_output=True, text=True, check=True)
        checked = {c["solver"]: c for c in json.loads(res.stdout.strip().splitlines()[-1])}
    ours = planner["ours"]
    results = {"planner": [], "mpc": []}
    print()
    print(f"Planner NLP, {planner['scenario']} first target, {len(planner['starts'])} starts")
    print("| solver | time ms | objective | admissible (exact check) |")
    print("|---|---:|---:|---|")
    print(f"| ours (SQP, Rust: dense QP solver, Clarabel fallback) | {ours['time_us'] / 1e3:.2f} | {ours['cost']:.4f} | {ours['status']} |")
    for name, t, x in prow:
        if x is None:
            print(f"| {name} | {t * 1e3:.2f} | no admissible end point | - |")
            results["planner"].append({"solver": name, "time_ms": t * 1e3, "objective": None})
            continue
        c = checked.get(name, {})
        adm = "yes" if c.get("admissible") else ("; ".join(c.get("violations", [])) or "unchecked")
        print(f"| {name} | {t * 1e3:.2f} | {pl.cost(x):.4f} | {adm} |")
        results["planner"].append(
            {"solver": name, "time_ms": t * 1e3, "objective": pl.cost(x), "check": c}
        )
    mrows = run_mpc(mpc, reps=20)
    o = mpc["ours"]
    print()
    print(
        f"MPC tick {mpc['tick']} of {mpc['scenario']}: {mpc['program']['n']} variables, "
        f"{mpc['program']['m']} rows, {len(mpc['program']['soc'])} cones"
    )
    print("| solver | time ms | objective | status | cone violation |")
    print("|---|---:|---:|---|---:|")
    print(f"| ours: Mpc::step (the own interior-point method from 8 drones on, else Clarabel; reused) | {o['step_us'] / 1e3:.3f} | {o['objective']:.6f} | {o['status']} | - |")
    print(f"| ours: Clarabel, fresh setup, SOCP | {o['fresh_socp_us'] / 1e3:.3f} | {o['objective']:.6f} | {o['status']} | - |")
    print(f"| ours: Clarabel, fresh setup, QP without cones | {o['fresh_qp_us'] / 1e3:.3f} | {o['objective_qp']:.6f} | - | {o['qp_cone_violation']:.3g} |")
    for name, t, obj, status, viol in mrows:
        v = "-" if viol is None else f"{viol:.3g}"
        print(f"| {name} | {t * 1e3:.3f} | {obj:.6f} | {status} | {v} |")
        results["mpc"].append(
            {"solver": name, "time_ms": t * 1e3, "objective": obj, "status": str(status), "cone_violation": viol}
        )
    results["ours"] = {"planner": ours, "mpc": o}
    results["versions"] = {"numpy": np.__version__, "scipy": scipy.__version__, "casadi": ca.__version__}
    json.dump(results, open(out_json, "w"), indent=1)


if __name__ == "__main__":
    main()
