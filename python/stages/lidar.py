"""A LiDAR stage in Python: numpy ray casting against the scenario's ellipses.

Swap it in for one drone's LiDAR:

    stem launch launch/scenarios/thesis-known.toml \
        --swap "lidar-2=.venv/bin/python python/stages/lidar.py --drone 2"

It reads `state`, casts every beam from the drone's true position against every obstacle
(known and unknown), and publishes `scan/<drone>` with the readings placed at the estimated
position, as `stem-lidar` does. The arithmetic is that of stem_core::lidar, operation for
operation, so the run equals `stem sim`'s. Range noise and dropouts are not modelled here
(their generator is Rust's ChaCha8): a scenario with either is refused.
"""

import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import stem_node as sn  # noqa: E402


class Lidar:
    def __init__(self, lidar, obstacles):
        n = lidar["rays"]
        angles = [math.tau * i / n for i in range(n)]
        # math.cos/sin are the C library's, as Rust's f64::cos/sin.
        self.dx = np.array([math.cos(a) for a in angles])
        self.dy = np.array([math.sin(a) for a in angles])
        self.n = n
        self.range = lidar["range"]
        self.obstacles = []
        for o in obstacles:
            (cx, cy), (a, b), ang = o["center"], o["semi_axes"], o["angle"]
            self.obstacles.append((cx, cy, a, b, math.cos(ang), math.sin(ang)))

    def scan(self, px, py):
        n, r = self.n, np.full(self.n, self.range)
        for cx, cy, a, b, c, s in self.obstacles:
            tx, ty = cx - px, cy - py
            dist = math.sqrt(tx * tx + ty * ty)
            radius = max(a, b)
            near = dist - radius
            if not near < self.range or n == 0:
                continue
            # The origin in the ellipse frame, scaled to the unit disc.
            lx, ly = px - cx, py - cy
            ox, oy = (lx * c + ly * s) / a, (ly * c - lx * s) / b
            cq = ox * ox + oy * oy - 1.0
            if cq <= 0.0:
                r[:] = 0.0  # inside this obstacle
                continue
            if dist > radius:
                phi = math.atan2(ty, tx)
                half = math.asin(radius / dist) + 1e-9
                per_rad = n / math.tau
                lo, hi = math.floor((phi - half) * per_rad), math.ceil((phi + half) * per_rad)
                count = int(hi - lo) + 1
                first, count = (0, n) if count >= n else (int(lo) % n, count)
            else:
                first, count = 0, n
            idx = (np.arange(first, first + count)) % n
            idx = idx[near < r[idx]]
            dxl = (self.dx[idx] * c + self.dy[idx] * s) / a
            dyl = (self.dy[idx] * c - self.dx[idx] * s) / b
            bq = ox * dxl + oy * dyl
            aq = dxl * dxl + dyl * dyl
            disc = bq * bq - aq * cq
            ok = (bq < 0.0) & (disc >= 0.0)
            t = np.full(idx.shape, np.inf)
            t[ok] = cq / (-bq[ok] + np.sqrt(disc[ok]))
            hit = t < r[idx]
            r[idx[hit]] = t[hit]
        return r


def run():
    def args(p):
        g = p.add_mutually_exclusive_group(required=True)
        g.add_argument("--drone", type=int, help="drone carrying this sensor (1 = leader)")
        g.add_argument("--gs", action="store_true", help="the ground station's sensor")

    stage = sn.Stage(
        lambda a: "lidar-gs" if a.gs else f"lidar-{a.drone}", "Python LiDAR", args
    )
    sc, sensor = stage.scenario, (0 if stage.args.gs else stage.args.drone)
    if not 0 <= sensor <= sc["nd"]:
        raise sn.StageError(f"--drone {sensor}: the scenario has drones 1..={sc['nd']}")
    if sc["lidar"]["noise_std"] > 0 or sc["lidar"]["dropout"] > 0:
        raise sn.StageError("the Python LiDAR models neither range noise nor dropouts")
    lidar = Lidar(sc["lidar"], sc["obstacles"])
    state = stage.subscribe("state")
    out = stage.publish(f"scan/{sensor}")
    gs = sc["ground_station"]
    for m in stage.states(state):
        t0 = sn.now_ns()
        if sensor == 0:
            (px, py), (ex, ey) = gs, gs
        else:
            px, py = m.true_positions[sensor - 1]
            ex, ey = m.positions[sensor - 1]
        ranges = lidar.scan(px, py)
        compute = sn.now_ns() - t0
        stage.timed(compute)

        def fill(msg):
            msg.sensor, msg.rays = sensor, lidar.n
            msg.origin[0], msg.origin[1] = ex, ey
            msg.range_max = lidar.range
            np.ctypeslib.as_array(msg.ranges)[: lidar.n] = ranges

        stage.send(out, m.header.tick, m.header.t, compute, fill)
    stage.finish()


if __name__ == "__main__":
    sn.main(run)
