//! Necessary conditions for a count to put the leader on the target, cheap next to a solve:
//! [`one_bend_cannot_reach`] (`NF = 2`: no place for drone 2) and [`chain_too_short`] (the
//! count's tethers cannot span the shortest way around the obstacles).
//!
//! Proof of [`chain_too_short`]. Let `C` be a configuration that passes the exact check
//! ([`violations`]) with `|C_1 - t| <= tt` (`t` the target, `tt = target_tolerance`), `a` the
//! anchor (drone `NF + 1` or the ground station) and `rho = sigma - check_tolerance`. Every
//! free tether (drones `1..=NF` and the one from drone `NF` to `a`) keeps `rho` from every
//! ellipse, and so do its end points, so the polyline `C_1, ..., C_NF, a` avoids the open
//! `rho`-neighbourhood of every ellipse; its length is at most
//! `L = NF (tether_max + check_tolerance)`. A convex polygon `P` whose vertices lie on the
//! boundary of the (convex) `rho - MARGIN` neighbourhood of an ellipse is inside it, so the
//! polyline avoids the polygons' interiors and is at least as long as the shortest path from
//! `C_1` to `a` that does. That path bends only at polygon vertices, where it is tangent to
//! the vertex's polygon (the visibility graph); its first piece, from `C_1` to a vertex `v` or
//! to `a`, avoids the interiors too, so the segment from `t` (within `tt` of `C_1`) avoids the
//! interior of `P` with every edge moved `tt` inwards, and `|t - v| - tt <= |C_1 - v|`.
//! The search below finds a path no longer than that: its nodes are the vertices and `a`; it
//! starts from every node `v` whose segment from `t` keeps out of the polygons moved
//! `tt + SHRINK` inwards, at `|t - v| - tt`; an edge between nodes is refused only when it
//! crosses the polygons moved [`SHRINK`] inwards (a tangent edge keeps out of those by far more
//! than the rounding) or is not tangent at a vertex end by more than 1e-9; it stops at `L`
//! (every comparison with it allows 1e-9 m of rounding). Any subset of the obstacles gives a
//! shorter or equal path, so the obstacles whose inflated bounding disc lies wholly where
//! `|x - t| - tt + |x - a| > L` are left out, and so are the vertices there (no path of
//! length `<= L` from a point within `tt` of `t` uses them). If even this lower bound is
//! longer than `L`, no admissible `C` has the leader on the target.

use super::*;

/// Vertices of each inscribed polygon.
const VERTICES: usize = 16;

/// m: an edge is refused when it crosses a polygon with its edges moved this far inwards.
const SHRINK: f64 = 5e-3;

/// m: the vertices lie on the `rho - MARGIN` neighbourhood (rounding of their coordinates).
const MARGIN: f64 = 1e-6;

/// The longest chain, m, that count `req.free` can make from the leader to the anchor:
/// `NF (tether_max + check_tolerance)`.
pub(super) fn reach_bound(cfg: &PlannerConfig, req: &SolveRequest) -> f64 {
    req.free as f64 * (cfg.tether_max + cfg.check_tolerance)
}

/// The vertices, counter-clockwise, of the polygon inscribed in the `r`-neighbourhood of `e`.
fn inscribed(e: &Ellipse, r: f64) -> [Vec2; VERTICES] {
    let (a, b) = e.semi_axes();
    std::array::from_fn(|k| {
        let th = std::f64::consts::TAU * k as f64 / VERTICES as f64;
        let (s, c) = th.sin_cos();
        let n = Vec2::new(c / a, s / b).normalize();
        e.to_world(Vec2::new(a * c, b * s) + r * n)
    })
}

/// True when the segment `p-q` crosses the interior of the convex counter-clockwise polygon
/// `poly` with every edge moved `inset` inwards, along more than 1e-9 of its length
/// (Cyrus-Beck clipping).
fn crosses(p: Vec2, q: Vec2, poly: &[Vec2], inset: f64) -> bool {
    let d = q - p;
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for k in 0..poly.len() {
        let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
        let edge = b - a;
        // Inside is cross(edge, x - a) > inset |edge|.
        let num = crate::geometry::cross(edge, p - a) - inset * edge.norm();
        let den = crate::geometry::cross(edge, d);
        if den.abs() <= 1e-15 {
            if num <= 1e-12 {
                return false;
            }
            continue;
        }
        let t = -num / den;
        if den > 0.0 {
            t0 = t0.max(t);
        } else {
            t1 = t1.min(t);
        }
        if t1 - t0 <= 1e-9 {
            return false;
        }
    }
    true
}

/// True when no configuration of `req` with the leader on the target can pass the exact
/// check because the count's tethers cannot span a path around the obstacles (module
/// documentation). Only a test: it never changes what a solve returns.
pub fn chain_too_short(cfg: &PlannerConfig, req: &SolveRequest) -> bool {
    let nd = req.current.len();
    if req.free == 0 || req.free > nd {
        return false;
    }
    let (t, tt) = (req.target, cfg.target_tolerance);
    let anchor = if req.free < nd {
        req.current[req.free]
    } else {
        cfg.ground_station
    };
    let bound = reach_bound(cfg, req) + 1e-9;
    let rho = cfg.sigma - cfg.check_tolerance;
    let finite = |p: &Vec2| p.x.is_finite() && p.y.is_finite();
    if !(rho > MARGIN && tt >= 0.0 && bound.is_finite() && finite(&t) && finite(&anchor)) {
        return false;
    }
    let within = |p: Vec2| (p - t).norm() - tt + (p - anchor).norm() <= bound;
    if !within(anchor) {
        // Beyond the straight reach: `reject` reports it.
        return false;
    }
    // Nodes: the anchor, then the vertices (their polygon and place) within reach.
    let mut nodes: Vec<(Vec2, Option<(usize, usize)>)> = vec![(anchor, None)];
    let mut rims: Vec<(Vec2, f64, [Vec2; VERTICES])> = Vec::new();
    for e in &cfg.obstacles {
        let c = e.center();
        let reach = e.bounding_radius() + rho;
        if (c - t).norm() - tt + (c - anchor).norm() - 2.0 * reach > bound {
            continue;
        }
        let rim = inscribed(e, rho - MARGIN);
        let o = rims.len();
        for (k, &p) in rim.iter().enumerate() {
            if within(p) {
                nodes.push((p, Some((o, k))));
            }
        }
        rims.push((c, reach, rim));
    }
    let clear = |p: Vec2, q: Vec2, inset: f64| {
        rims.iter().all(|(c, r, poly)| {
            point_segment_distance(*c, p, q) >= *r || !crosses(p, q, poly, inset)
        })
    };
    // The edge between `from` and vertex `(o, k)` at `v`: its line supports the polygon there
    // (both neighbours on one side), within 1e-9.
    let tangent = |from: Vec2, v: Vec2, at: Option<(usize, usize)>| {
        let Some((o, k)) = at else { return true };
        let rim = &rims[o].2;
        let prev = rim[(k + VERTICES - 1) % VERTICES];
        let next = rim[(k + 1) % VERTICES];
        let (sp, sn) = (
            crate::geometry::cross(v - from, prev - v),
            crate::geometry::cross(v - from, next - v),
        );
        !((sp > 1e-9 && sn < -1e-9) || (sp < -1e-9 && sn > 1e-9))
    };
    // A* towards the anchor (node 0), the straight distance to it as heuristic, from every
    // node the target sees.
    let n = nodes.len();
    let mut dist = vec![f64::INFINITY; n];
    let mut done = vec![false; n];
    let mut heap = BinaryHeap::new();
    for (v, &(p, _)) in nodes.iter().enumerate() {
        let g = ((p - t).norm() - tt).max(0.0);
        if g + (p - anchor).norm() <= bound && clear(t, p, tt + SHRINK) {
            dist[v] = g;
            heap.push(Reverse(((g + (p - anchor).norm()).to_bits(), v)));
        }
    }
    while let Some(Reverse((f, u))) = heap.pop() {
        if done[u] {
            continue;
        }
        if f64::from_bits(f) > bound {
            return true;
        }
        if u == 0 {
            return false;
        }
        done[u] = true;
        let (pu, au) = nodes[u];
        for v in 0..n {
            let (pv, av) = nodes[v];
            let g = dist[u] + (pv - pu).norm();
            if done[v] || g >= dist[v] || g + (pv - anchor).norm() > bound {
                continue;
            }
            if tangent(pv, pu, au) && tangent(pu, pv, av) && clear(pu, pv, SHRINK) {
                dist[v] = g;
                heap.push(Reverse(((g + (pv - anchor).norm()).to_bits(), v)));
            }
        }
    }
    true
}

/// Cells the test of [`one_bend_cannot_reach`] examines at most before it gives up.
const MAX_CELLS: usize = 20_000;

/// m: the smallest half-side of a cell of [`one_bend_cannot_reach`].
const MIN_HALF_SIDE: f64 = 1.0 / 128.0;

/// True when no configuration of `req` with `NF = 2` and the leader on the target can pass
/// the exact check: no position of drone 2 satisfies the constraints it takes part in.
///
/// Proof. With `C_1` within `tt` of the target `t` and `a` the anchor (drone 3 or the ground
/// station), an admissible drone 2 at `p` has `tether_min - ctol <= |p - a| <= tether_max +
/// ctol`, `tether_min - ctol - tt <= |p - t| <= tether_max + ctol + tt`, `p` at least
/// `delta - ctol` from every ellipse (signed distance), the segment `p-a` at least
/// `sigma - ctol` from every ellipse and the segment `t-p` at least `sigma - ctol - tt` (it is
/// within `tt` of the tether `C_1-p`). Each of these quantities moves by at most `|p - p'|`
/// when `p` moves to `p'` (a distance, a signed distance to a convex set's boundary, a
/// segment's distance to a set with one end moved). A square cell of half-diagonal `h`
/// around `c` therefore holds no admissible `p` if one of them at `c` misses its bound by more
/// than `h` (and 1e-9 m of rounding). The squares covering both discs' common box are split
/// until each is ruled out; any cell that is not, once at [`MIN_HALF_SIDE`] or after
/// [`MAX_CELLS`], or whose centre satisfies every bound, makes the test answer `false`.
pub fn one_bend_cannot_reach(cfg: &PlannerConfig, req: &SolveRequest) -> bool {
    let nd = req.current.len();
    if req.free != 2 || nd < 2 {
        return false;
    }
    let t = req.target;
    let a = if nd > 2 {
        req.current[2]
    } else {
        cfg.ground_station
    };
    let (ctol, tt) = (cfg.check_tolerance, cfg.target_tolerance);
    let (far_a, far_t) = (cfg.tether_max + ctol, cfg.tether_max + ctol + tt);
    let (near_a, near_t) = (cfg.tether_min - ctol, cfg.tether_min - ctol - tt);
    let (clear_p, clear_a, clear_t) = (cfg.delta - ctol, cfg.sigma - ctol, cfg.sigma - ctol - tt);
    let finite = |p: &Vec2| p.x.is_finite() && p.y.is_finite();
    if !(finite(&t) && finite(&a) && far_a.is_finite() && far_t.is_finite()) {
        return false;
    }
    let lo = Vec2::new(
        (a.x - far_a).max(t.x - far_t),
        (a.y - far_a).max(t.y - far_t),
    );
    let hi = Vec2::new(
        (a.x + far_a).min(t.x + far_t),
        (a.y + far_a).min(t.y + far_t),
    );
    if lo.x > hi.x || lo.y > hi.y {
        // The discs do not meet: `reject` reports the target beyond reach.
        return false;
    }
    // How far the worst bound is missed at `c` (positive: missed), and whether `c` misses
    // one by more than `h`.
    let missed = |c: Vec2, h: f64| -> (bool, bool) {
        let (da, dt) = ((c - a).norm(), (c - t).norm());
        let mut worst = (da - far_a)
            .max(dt - far_t)
            .max(near_a - da)
            .max(near_t - dt);
        if worst > h + 1e-9 {
            return (true, true);
        }
        for e in &cfg.obstacles {
            let (ce, r) = (e.center(), e.bounding_radius());
            if (c - ce).norm() - r < clear_p + 1e-9 {
                worst = worst.max(clear_p - e.signed_distance(c));
            }
            if point_segment_distance(ce, c, a) - r < clear_a + 1e-9 {
                worst = worst.max(clear_a - e.segment_distance(c, a));
            }
            if point_segment_distance(ce, t, c) - r < clear_t + 1e-9 {
                worst = worst.max(clear_t - e.segment_distance(t, c));
            }
            if worst > h + 1e-9 {
                return (true, true);
            }
        }
        (false, worst < 0.0)
    };
    let mut cells: Vec<(Vec2, f64)> = Vec::new();
    let mut y = lo.y;
    while y < hi.y {
        let mut x = lo.x;
        while x < hi.x {
            cells.push((Vec2::new(x + 0.5, y + 0.5), 0.5));
            x += 1.0;
        }
        y += 1.0;
    }
    let mut examined = 0;
    while let Some((c, s)) = cells.pop() {
        examined += 1;
        if examined > MAX_CELLS {
            return false;
        }
        let (out, centre_fine) = missed(c, s * std::f64::consts::SQRT_2);
        if out {
            continue;
        }
        if centre_fine || s <= MIN_HALF_SIDE {
            return false;
        }
        let q = 0.5 * s;
        for (dx, dy) in [(-q, -q), (q, -q), (-q, q), (q, q)] {
            cells.push((c + Vec2::new(dx, dy), q));
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn v(x: f64, y: f64) -> Vec2 {
        Vec2::new(x, y)
    }

    /// A chain of three drones at the ground station's side of a wall across the straight
    /// route to a target 14 m away (two free drones reach 2 x 7.85 m).
    fn walled(wall: bool) -> (PlannerConfig, SolveRequest) {
        let mut cfg = PlannerConfig::new(&Params::default(), Vec2::zeros(), Vec::new());
        cfg.tether_max = 7.85;
        if wall {
            cfg.obstacles
                .push(Ellipse::new(v(7.0, 0.0), 7.0, 0.5, PI / 2.0));
            cfg.obstacle_ids.push(1);
        }
        let req = SolveRequest {
            current: vec![v(-2.0, 7.0), v(-1.0, 5.0), v(0.0, 3.0)],
            target: v(14.0, 3.0),
            free: 2,
        };
        (cfg, req)
    }

    #[test]
    fn a_wall_that_two_free_drones_cannot_go_around_rejects_the_count() {
        let (cfg, req) = walled(true);
        assert!(chain_too_short(&cfg, &req));
        assert!(one_bend_cannot_reach(&cfg, &req));
        // Sound: the solve it spares does not put the leader on the target.
        assert!(!plan(&cfg, &req).solved_on_target());
        // Three free drones go around it.
        let three = SolveRequest { free: 3, ..req };
        assert!(!chain_too_short(&cfg, &three));
        assert!(plan(&cfg, &three).solved_on_target());
        let (open, req) = walled(false);
        assert!(!chain_too_short(&open, &req));
        assert!(!one_bend_cannot_reach(&open, &req));
        assert!(plan(&open, &req).solved_on_target());
    }

    /// The generated world of `seed` (every obstacle known, the sweep's generator) and its
    /// chain, the planner configuration of the stack.
    fn world(seed: u64, nd: usize) -> (PlannerConfig, Scenario) {
        let g = crate::sweep::generate(seed, 0, nd);
        let text = g.to_toml().expect("generated toml");
        let sc = Scenario::from_toml_str(&text, "generated").expect("generated scenario");
        let mut cfg = crate::planner::planner_config(&sc);
        cfg.obstacles = sc.all_obstacles();
        cfg.obstacle_ids = (1..=cfg.obstacles.len()).collect();
        (cfg, sc)
    }

    /// Every count of `target` from the world's chain: the tests never reject one the solve
    /// puts on the target, and the replan equals solving every count in order. Returns how
    /// many counts the tests rejected.
    fn check_counts(cfg: &PlannerConfig, current: &[Vec2], target: Vec2) -> usize {
        let nd = current.len();
        let (mut best, mut last, mut answer): (Option<SolveResult>, _, Option<SolveResult>) =
            (None, None, None);
        let mut rejected = 0;
        for free in 1..=nd {
            let req = SolveRequest {
                current: current.to_vec(),
                target,
                free,
            };
            let r = plan(cfg, &req);
            if chain_too_short(cfg, &req) || one_bend_cannot_reach(cfg, &req) {
                rejected += 1;
                assert!(!r.solved_on_target(), "{target:?} NF {free}");
            }
            if answer.is_none() {
                if r.solved_on_target() {
                    answer = Some(r.clone());
                } else if !matches!(r.status, PlanStatus::Infeasible { .. })
                    && best.as_ref().is_none_or(|b| r.cost < b.cost)
                {
                    best = Some(r.clone());
                }
            }
            last = Some(r);
        }
        let every = answer.or(best).or(last).expect("a count");
        assert_eq!(plan_replan(cfg, current, target), every, "{target:?}");
        rejected
    }

    #[test]
    fn the_tests_reject_counts_of_generated_worlds_and_the_replan_is_unchanged() {
        // Targets on a ring around each world's chain, where the tether lengths run short.
        let mut rejected = 0;
        for seed in 1..=6 {
            let (cfg, sc) = world(seed, 3);
            for k in 0..8 {
                let th = std::f64::consts::TAU * k as f64 / 8.0;
                let target = sc.initial[2] + 14.5 * Vec2::new(th.cos(), th.sin());
                rejected += check_counts(&cfg, &sc.initial, target);
            }
        }
        assert!(rejected >= 3, "{rejected} counts rejected");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// Over generated worlds and targets, no count the tests reject is one the full solve
        /// puts on the target, and the replan equals solving every count in order.
        #[test]
        fn never_rejects_a_count_the_solve_puts_on_the_target(
            seed in 1u64..100_000,
            nd in prop::sample::select(vec![3usize, 5]),
            (r, th) in (4.0..24.0_f64, 0.0..std::f64::consts::TAU),
        ) {
            let (cfg, sc) = world(seed, nd);
            let target = sc.initial[nd - 1] + r * Vec2::new(th.cos(), th.sin());
            check_counts(&cfg, &sc.initial, target);
        }
    }
}
