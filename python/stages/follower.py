"""A path follower in Python: a linear MPC over the chain, solved with Clarabel.

Swap it in for the MPC:

    stem launch launch/scenarios/thesis-known.toml \
        --swap "mpc=.venv/bin/python python/stages/follower.py"

Each tick it reads `state`, `polytopes` and `directive` of that tick and publishes `reference`.
The program (our own formulation, simpler than stem's MPC; copy it and change what you study):

- inputs: each drone's position reference u(j), held over each of the N intervals; the model is
  the low-level closed loop (thesis 2.11) discretised exactly, so every predicted state, and
  every state inside the first interval, is affine in the inputs (condensed form);
- cost: Q |p(j) - goal|^2 over the horizon plus T_u |u(j) - u(j-1)|^2;
- over the interval that is applied (at every physics substep) and at the predicted samples:
  every drone inside the polygons of both its tethers, |v| <= v_max and |a| <= a_max per axis,
  every tether at most tether_max (second-order cones);
- at the predicted samples: every two drones at least d_min apart, and every drone clear of the
  ground station, linearised along the line between them now (a convex inner approximation).

When the program has no solution, or the free space flags a polygon as unsafe, it applies the
next input of its last plan (the tail), else holds every drone where it is.
"""

import math
import os
import sys
import time

import clarabel
import numpy as np
import scipy.linalg
import scipy.sparse as sp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import stem_node as sn  # noqa: E402  (puts bindings/ on the path)
import stem_msgs  # noqa: E402

SOLVED, TAIL, HOLD = 0, 2, 3


def discretize(kp, kv, dt):
    """Exact zero-order-hold F, G of the closed loop p'' = kv (kp (u - p) - v) over dt."""
    kk = kp * kv
    a = np.zeros((6, 6))
    a[0, 2] = a[1, 3] = 1.0
    a[2, 0] = a[3, 1] = -kk
    a[2, 2] = a[3, 3] = -kv
    a[2, 4] = a[3, 5] = kk
    e = scipy.linalg.expm(a * dt)
    return e[:4, :4], e[:4, 4:]


class Follower:
    def __init__(self, sc):
        m = sc["mpc"]
        self.m, self.nd, self.n = m, sc["nd"], m["horizon"]
        self.gs = np.array(sc["ground_station"])
        self.kp, self.kv = m["k_pos"], m["k_vel"]
        self.f, self.g = discretize(self.kp, self.kv, m["ts"])
        h = m["ts"] / m["substeps"]
        self.sub = [discretize(self.kp, self.kv, h * s) for s in range(1, m["substeps"] + 1)]
        self.nz = 2 * self.nd * self.n
        self.plan = None  # (inputs [N][Nd][2], states [N+1][Nd][4])
        self.stats = [0, 0, 0, 0]  # fallback, infeasible, tail, filtered ticks

    def z(self, j, i):
        """Index of u(j) of drone i (x; y is the next one)."""
        return (j * self.nd + i) * 2

    def predicted(self, x0):
        """x(j) = M[j][i] z + c[j][i] for j = 0..N: the affine maps of every predicted state."""
        out = []
        for j in range(self.n + 1):
            row = []
            for i in range(self.nd):
                mm = np.zeros((4, self.nz))
                for k in range(j):
                    mm[:, self.z(k, i) : self.z(k, i) + 2] = (
                        np.linalg.matrix_power(self.f, j - 1 - k) @ self.g
                    )
                row.append((mm, np.linalg.matrix_power(self.f, j) @ x0[i]))
            out.append(row)
        return out

    def inside_first(self, x0, i):
        """The affine maps of drone i's state at every substep of the first interval."""
        out = []
        for fs, gs in self.sub:
            mm = np.zeros((4, self.nz))
            mm[:, self.z(0, i) : self.z(0, i) + 2] = gs
            out.append((mm, fs @ x0[i]))
        return out

    def solve(self, x0, goals, polys, insets, previous):
        m, nd, n = self.m, self.nd, self.n
        margin, pm = m["margin"], m["predicted_margin"]
        pred = self.predicted(x0)
        rows, rhs = [], []  # a . z <= b
        cones_soc = []  # (A 3 x nz, b 3): b - A z in the second-order cone

        def le(a, b):
            rows.append(a)
            rhs.append(b)

        def bounds(mm, c, k, limit):
            # |x_k| <= limit for state component k.
            le(mm[k], limit - c[k])
            le(-mm[k], limit + c[k])

        def accel(mm, c, j, i, limit):
            # a = kv (kp (u - p) - v), u = u(j) of drone i, per axis.
            for ax in range(2):
                a = -self.kv * (self.kp * mm[ax] + mm[2 + ax])
                a[self.z(j, i) + ax] += self.kv * self.kp
                const = -self.kv * (self.kp * c[ax] + c[2 + ax])
                le(a, limit - const)
                le(-a, limit + const)

        def in_polygons(mm, c, i, p_now, predicted_sample):
            for t in (i - 1, i):
                if t < 0 or t >= len(polys):
                    continue
                for nx, ny, b in polys[t]:
                    now = nx * p_now[0] + ny * p_now[1]
                    if predicted_sample:
                        room = max(0.0, 0.5 * (b - margin - now))
                        bound = b - margin - min(pm, room)
                    else:
                        bound = b - margin
                    if insets[t] > 0:
                        bound = min(bound, max(b - insets[t], now))
                    le(nx * mm[0] + ny * mm[1], bound - nx * c[0] - ny * c[1])

        def tether(ma, ca, mb, cb):
            # |p_a - p_b| <= tether_max - margin; (mb, cb) may be the GS (mb = 0).
            a = np.zeros((3, self.nz))
            a[1:] = -(ma[:2] - mb[:2])
            b = np.array([m["tether_max"] - m["tether_margin"] - margin, *(ca[:2] - cb[:2])])
            cones_soc.append((a, b))

        gs_map = (np.zeros((4, self.nz)), np.array([*self.gs, 0.0, 0.0]))
        vmax, amax = m["v_max"] - margin, m["a_max"] - margin
        for i in range(nd):
            p_now = x0[i][:2]
            inside = self.inside_first(x0, i)
            accel(np.zeros((4, self.nz)), x0[i], 0, i, amax)
            for s, (mm, c) in enumerate(inside):
                bounds(mm, c, 2, vmax)
                bounds(mm, c, 3, vmax)
                if s + 1 < len(inside):
                    accel(mm, c, 0, i, amax)
                in_polygons(mm, c, i, p_now, False)
            for j in range(1, n + 1):
                mm, c = pred[j][i]
                bounds(mm, c, 2, vmax)
                bounds(mm, c, 3, vmax)
                if j < n:
                    accel(mm, c, j, i, amax)
                in_polygons(mm, c, i, p_now, True)
        # Tethers over the first interval (every substep) and at the samples.
        chains = [(i, i + 1) for i in range(nd - 1)] + [(nd - 1, None)]
        for a_i, b_i in chains:
            ins_a = self.inside_first(x0, a_i)
            ins_b = self.inside_first(x0, b_i) if b_i is not None else [gs_map] * len(ins_a)
            for (ma, ca), (mb, cb) in zip(ins_a, ins_b):
                tether(ma, ca, mb, cb)
            for j in range(1, n + 1):
                mb, cb = pred[j][b_i] if b_i is not None else gs_map
                tether(*pred[j][a_i], mb, cb)
        # Distances at the samples, linearised along the line between the two now.
        rate = 0.05
        pairs = [(i, k, m["d_min"] + m["d_margin"]) for i in range(nd) for k in range(i + 1, nd)]
        pairs += [(i, None, m["gs_keep_out"]) for i in range(nd - 1)]
        pairs += [(nd - 1, None, m["d_min"])]
        for i, k, dist in pairs:
            other = x0[k][:2] if k is not None else self.gs
            d = x0[i][:2] - other
            d_now = float(np.hypot(*d))
            if d_now < 1e-9:
                continue
            u = d / d_now
            for j in range(1, n + 1):
                keep = min(dist, d_now + rate * j) + margin
                if d_now - keep > 2.0 * m["v_max"] * m["ts"] * j:
                    continue  # they cannot come this near by sample j
                mi, ci = pred[j][i]
                mk, ck = pred[j][k] if k is not None else gs_map
                # u . (p_i - p_k) >= keep
                le(-(u[0] * (mi[0] - mk[0]) + u[1] * (mi[1] - mk[1])),
                   u[0] * (ci[0] - ck[0]) + u[1] * (ci[1] - ck[1]) - keep)
        # Cost.
        pq = np.zeros((self.nz, self.nz))
        q = np.zeros(self.nz)
        for j in range(1, n + 1):
            for i in range(nd):
                mm, c = pred[j][i]
                mp = mm[:2]
                pq += 2.0 * m["q_weight"] * mp.T @ mp
                q += 2.0 * m["q_weight"] * mp.T @ (c[:2] - goals[i])
        for j in range(n):
            for i in range(nd):
                for ax in range(2):
                    d = np.zeros(self.nz)
                    d[self.z(j, i) + ax] = 1.0
                    const = 0.0
                    if j == 0:
                        const = -previous[i][ax]
                    else:
                        d[self.z(j - 1, i) + ax] = -1.0
                    pq += 2.0 * m["tu_weight"] * np.outer(d, d)
                    q += 2.0 * m["tu_weight"] * const * d
        a_lin, b_lin = np.array(rows), np.array(rhs)
        a_all = np.vstack([a_lin] + [a for a, _ in cones_soc])
        b_all = np.concatenate([b_lin] + [b for _, b in cones_soc])
        cones = [clarabel.NonnegativeConeT(len(rows))] + [
            clarabel.SecondOrderConeT(3) for _ in cones_soc
        ]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        solver = clarabel.DefaultSolver(
            sp.csc_matrix(np.triu(pq + 1e-9 * np.eye(self.nz))),
            q,
            sp.csc_matrix(a_all),
            b_all,
            cones,
            settings,
        )
        sol = solver.solve()
        if sol.status != clarabel.SolverStatus.Solved:
            return None
        zz = np.array(sol.x)
        inputs = zz.reshape(n, nd, 2)
        states = np.array([[mm @ zz + c for mm, c in pred[j]] for j in range(n + 1)])
        return inputs, states

    def step(self, x0, goals, polys, insets, safe, previous):
        """(references, inputs, states, outcome) for one tick."""
        plan = self.solve(x0, goals, polys, insets, previous) if safe else None
        if plan is not None:
            self.plan = plan
            return plan[0][0], plan[0], plan[1], SOLVED
        self.stats[0] += 1
        self.stats[1] += 1
        if self.plan is not None and len(self.plan[0]) > 1:
            inputs = np.concatenate([self.plan[0][1:], self.plan[0][-1:]])
            states = np.concatenate([self.plan[1][1:], self.plan[1][-1:]])
            self.plan = (inputs, states)
            self.stats[2] += 1
            return inputs[0], inputs, states, TAIL
        hold = np.array([x[:2] for x in x0])
        return hold, np.array([hold] * self.n), np.array([x0] * (self.n + 1)), HOLD


def polygons(msg):
    out, insets = [], []
    for t in range(msg.count):
        hs = [tuple(msg.halfspaces[t][h]) for h in range(msg.halfspace_counts[t])]
        out.append(hs)
        insets.append(msg.insets[t])
    bad = stem_msgs.PAIR_BLOCKED | stem_msgs.PAIR_READING_VIOLATION
    return out, insets, all(msg.pair_flags[t] & bad == 0 for t in range(msg.count))


def run():
    stage = sn.Stage("mpc", "Python path follower (linear MPC, Clarabel)")
    nd = stage.nd
    follower = Follower(stage.scenario)
    state = stage.subscribe("state", wake=False)
    polys_in = stage.subscribe("polytopes")
    directive = stage.subscribe("directive")
    out = stage.publish("reference")
    slots = {}  # tick -> {"state", "polys", "goals"}
    previous = None
    done = False
    while not done:
        if not stage.wait():
            return
        for m in stage.drain(polys_in):
            slots.setdefault(m.header.tick, {})["polys"] = polygons(m)
        for m in stage.drain(directive):
            goals = np.array([m.goals[i][:] for i in range(nd)])
            slots.setdefault(m.header.tick, {})["goals"] = goals
        for m in stage.drain(state):
            stage.last_tick = max(stage.last_tick, m.header.tick)
            if m.flags & stem_msgs.FLAG_DONE:
                done = True
                break
            x0 = np.array(
                [[*m.positions[i], *m.velocities[i]] for i in range(nd)], dtype=float
            )
            slots.setdefault(m.header.tick, {})["state"] = (m.header.t, x0)
        # The newest tick with all three inputs (in lockstep the only one; in real time older
        # ticks are past, and answering them would only put this stage further behind).
        ready = [k for k, s in slots.items() if all(x in s for x in ("state", "polys", "goals"))]
        for tick in sorted(ready)[-1:]:
            s = slots.pop(tick)
            for old in [k for k in slots if k < tick]:
                del slots[old]
            t, x0 = s["state"]
            if previous is None:
                previous = x0[:, :2].copy()
            t0 = sn.now_ns()
            polys, insets, safe = s["polys"]
            refs, inputs, states, outcome = follower.step(
                x0, s["goals"], polys, insets, safe, previous
            )
            previous = np.array(refs)
            compute = sn.now_ns() - t0
            stage.timed(compute)

            def fill(msg, refs=refs, inputs=inputs, states=states, outcome=outcome):
                msg.nd, msg.outcome, msg.steps = nd, outcome, follower.n
                for k in range(4):
                    msg.stats[k] = follower.stats[k]
                for i in range(nd):
                    msg.references[i][0], msg.references[i][1] = refs[i]
                np.ctypeslib.as_array(msg.inputs)[: follower.n, :nd] = inputs
                np.ctypeslib.as_array(msg.states)[: follower.n + 1, :nd] = states

            stage.send(out, tick, t, compute, fill)
    fallback, infeasible, tail, filtered = follower.stats
    stage.finish(
        {
            "mpc": {
                "fallback_ticks": fallback,
                "infeasible_ticks": infeasible,
                "tail_ticks": tail,
                "filtered_ticks": filtered,
            },
            "deadline_misses": 0,
        }
    )


if __name__ == "__main__":
    sn.main(run)
