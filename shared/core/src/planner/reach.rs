//! Necessary conditions for a count to put the leader on the target, cheap next to a solve:
//! [`one_bend_cannot_reach`] (`NF = 2`: no place for drone 2), [`end_link_cannot_reach`]
//! (`NF >= 3`: no place for drone 2 or drone `NF` from which the other tethers reach in a
//! straight line) and [`chain_too_short`] (the count's tethers cannot span the shortest way
//! around the obstacles).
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

/// The visibility graph of [`chain_too_short`]: the anchor (node 0) and the vertices of the
/// inscribed polygons (their polygon and place) that a path of length `bound` from the target
/// can use.
struct Around {
    anchor: Vec2,
    nodes: Vec<(Vec2, Option<(usize, usize)>)>,
    rims: Vec<(Vec2, f64, [Vec2; VERTICES])>,
}

impl Around {
    /// The graph for paths from within `tt` of `t` to `anchor` of length at most `bound`
    /// (module documentation); `None` when an input is not finite or `rho <= MARGIN`.
    fn new(cfg: &PlannerConfig, t: Vec2, tt: f64, anchor: Vec2, bound: f64) -> Option<Self> {
        let rho = cfg.sigma - cfg.check_tolerance;
        let finite = |p: &Vec2| p.x.is_finite() && p.y.is_finite();
        if !(rho > MARGIN && tt >= 0.0 && bound.is_finite() && finite(&t) && finite(&anchor)) {
            return None;
        }
        let within = |p: Vec2| (p - t).norm() - tt + (p - anchor).norm() <= bound;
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
        Some(Self {
            anchor,
            nodes,
            rims,
        })
    }

    /// The segment `p-q` crosses none of the polygons moved `inset` inwards.
    fn clear(&self, p: Vec2, q: Vec2, inset: f64) -> bool {
        self.rims.iter().all(|(c, r, poly)| {
            point_segment_distance(*c, p, q) >= *r || !crosses(p, q, poly, inset)
        })
    }

    /// The edge between `from` and vertex `(o, k)` at `v`: its line supports the polygon
    /// there (both neighbours on one side), within 1e-9.
    fn tangent(&self, from: Vec2, v: Vec2, at: Option<(usize, usize)>) -> bool {
        let Some((o, k)) = at else { return true };
        let rim = &self.rims[o].2;
        let prev = rim[(k + VERTICES - 1) % VERTICES];
        let next = rim[(k + 1) % VERTICES];
        let (sp, sn) = (
            crate::geometry::cross(v - from, prev - v),
            crate::geometry::cross(v - from, next - v),
        );
        !((sp > 1e-9 && sn < -1e-9) || (sp < -1e-9 && sn > 1e-9))
    }

    /// True when every path through the graph from the `sources` to the anchor is longer than
    /// `bound`: an A* with the straight distance to the anchor as heuristic, tangent and clear
    /// edges only. A source is `(node, a lower bound on the way to it, exact)`; an inexact
    /// one is replaced, when the search reaches it, by `exact_source(node)` (no better than
    /// the bound; `None`: no way), so that a dear source is computed only if needed.
    fn longer_than(
        &self,
        sources: &[(usize, f64, bool)],
        exact_source: &dyn Fn(usize) -> Option<f64>,
        bound: f64,
    ) -> bool {
        let (nodes, anchor) = (&self.nodes, self.anchor);
        let n = nodes.len();
        let mut dist = vec![f64::INFINITY; n];
        let mut done = vec![false; n];
        let mut heap = BinaryHeap::new();
        for &(v, g, exact) in sources {
            let f = g + (nodes[v].0 - anchor).norm();
            if f <= bound && (!exact || g < dist[v]) {
                if exact {
                    dist[v] = g;
                }
                heap.push(Reverse((f.to_bits(), v, exact)));
            }
        }
        while let Some(Reverse((f, u, exact))) = heap.pop() {
            if done[u] {
                continue;
            }
            if f64::from_bits(f) > bound {
                return true;
            }
            if !exact {
                if let Some(g) = exact_source(u)
                    && g < dist[u]
                {
                    let f = g + (nodes[u].0 - anchor).norm();
                    if f <= bound {
                        dist[u] = g;
                        heap.push(Reverse((f.to_bits(), u, true)));
                    }
                }
                continue;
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
                if self.tangent(pv, pu, au)
                    && self.tangent(pu, pv, av)
                    && self.clear(pu, pv, SHRINK)
                {
                    dist[v] = g;
                    heap.push(Reverse(((g + (pv - anchor).norm()).to_bits(), v, true)));
                }
            }
        }
        true
    }
}

/// The anchor of `req`: drone `NF + 1`, or the ground station.
fn anchor_of(cfg: &PlannerConfig, req: &SolveRequest) -> Vec2 {
    if req.free < req.current.len() {
        req.current[req.free]
    } else {
        cfg.ground_station
    }
}

/// True when no configuration of `req` with the leader on the target can pass the exact
/// check because the count's tethers cannot span a path around the obstacles (module
/// documentation). Only a test: it never changes what a solve returns.
pub fn chain_too_short(cfg: &PlannerConfig, req: &SolveRequest) -> bool {
    way_round_longer_than(cfg, req, reach_bound(cfg, req) + 1e-9)
}

/// True when every way from the target's tolerance disc to the anchor around the obstacles'
/// polygons ([`Around`]) is longer than `bound` (and the straight line is within it).
fn way_round_longer_than(cfg: &PlannerConfig, req: &SolveRequest, bound: f64) -> bool {
    let nd = req.current.len();
    if req.free == 0 || req.free > nd {
        return false;
    }
    let (t, tt) = (req.target, cfg.target_tolerance);
    let anchor = anchor_of(cfg, req);
    let Some(graph) = Around::new(cfg, t, tt, anchor, bound) else {
        return false;
    };
    if (anchor - t).norm() - tt > bound {
        // Beyond the straight reach: `reject` reports it.
        return false;
    }
    // Start from every node the target sees.
    let sources: Vec<(usize, f64, bool)> = (0..graph.nodes.len())
        .filter_map(|v| {
            let p = graph.nodes[v].0;
            let g = ((p - t).norm() - tt).max(0.0);
            graph.clear(t, p, tt + SHRINK).then_some((v, g, true))
        })
        .collect();
    graph.longer_than(&sources, &|_| None, bound)
}

/// Squares [`rest_cannot_go_around`] examines at most before it gives up (a few
/// milliseconds: many squares mean room for drone 2, and a count that is not decided).
const MAX_PLACE_CELLS: usize = 2_000;

/// m: [`rest_cannot_go_around`] splits the places of drone 2 down to squares of this half-side.
const LEAF: f64 = 1.0 / 8.0;

/// True when no configuration of `req` with `NF >= 3` and the leader on the target can pass
/// the exact check because from no place of drone 2 ([`end_link_cannot_reach`]) can the other
/// `NF - 1` tethers span the way round the obstacles to the anchor. Dearer than the other
/// tests (the places are split down to [`LEAF`] and each vertex is looked for from them), so
/// [`plan_replan`] runs it on at most [`QUICK_PLACE_CELLS`] squares before a count's solve
/// ([`rest_cannot_go_around_quickly`]) and in full only on a count whose primary starts all
/// ended off the target.
///
/// Proof. Drone 2 of an admissible `C` with `|C_1 - t| <= tt` lies in a square that the split
/// of [`end_link_cannot_reach`] keeps (it only drops squares that hold no place), say of centre
/// `c` and half-diagonal `h`. The chain `C_2, ..., C_NF, a` avoids the polygons of
/// [`chain_too_short`] and is at most `(NF - 1) L` long; the shortest path from `C_2` that does
/// runs straight to a vertex `v` (or to `a`) and then along the visibility graph. That first
/// piece is at least `|c - v| - h` long, and the segment `c-v` keeps out of every polygon moved
/// `h + SHRINK` inwards (a point of it deeper than `h` inside a polygon would put the segment
/// from `C_2`, within `h` of it, inside too). The A* of [`chain_too_short`] from every vertex
/// at the least such bound over the kept squares is therefore no longer than the chain; if it
/// exceeds `(NF - 1) L`, no such `C` exists. (Squares and graph ignore visibility nowhere that
/// would lengthen a path: fewer polygons or edges only shorten it.)
pub fn rest_cannot_go_around(cfg: &PlannerConfig, req: &SolveRequest) -> bool {
    rest_cannot_go_around_within(cfg, req, MAX_PLACE_CELLS)
}

/// Squares [`rest_cannot_go_around_quickly`] examines at most.
const QUICK_PLACE_CELLS: usize = 300;

/// [`rest_cannot_go_around`] with at most [`QUICK_PLACE_CELLS`] squares: cheap enough to run
/// before any solve ([`plan_replan`]); it gives up (false) on more places of drone 2.
pub fn rest_cannot_go_around_quickly(cfg: &PlannerConfig, req: &SolveRequest) -> bool {
    rest_cannot_go_around_within(cfg, req, QUICK_PLACE_CELLS)
}

/// [`rest_cannot_go_around`] giving up after `max_cells` squares.
fn rest_cannot_go_around_within(cfg: &PlannerConfig, req: &SolveRequest, max_cells: usize) -> bool {
    let nd = req.current.len();
    if req.free < 3 || req.free > nd {
        return false;
    }
    let (t, tt, ctol) = (req.target, cfg.target_tolerance, cfg.check_tolerance);
    let anchor = anchor_of(cfg, req);
    let link = cfg.tether_max + ctol;
    let rest = (req.free - 1) as f64 * link + 1e-9;
    let Some((cells, squares)) = place_cells(cfg, &leader_side(cfg, req), max_cells) else {
        return false;
    };
    let leaf_h = LEAF * std::f64::consts::SQRT_2;
    // A vertex on such a path lies within `|p - t| - tt + |p - a| <= NF L + h`.
    let Some(graph) = Around::new(cfg, t, tt, anchor, rest + link + leaf_h + 1e-9) else {
        return false;
    };
    // Each vertex starts at its distance from the kept 1 m squares (no more than from the
    // leaves inside them); the search asks for the leaves' bound, which needs the
    // visibility, only when it reaches the vertex.
    let sources: Vec<(usize, f64, bool)> = (0..graph.nodes.len())
        .filter_map(|v| {
            let p = graph.nodes[v].0;
            let g = squares
                .iter()
                .map(|&(c, h)| ((c - p).norm() - h).max(0.0))
                .fold(f64::INFINITY, f64::min);
            g.is_finite().then_some((v, g, false))
        })
        .collect();
    let exact = |v: usize| -> Option<f64> {
        let p = graph.nodes[v].0;
        let mut by_distance: Vec<(f64, Vec2, f64)> = cells
            .iter()
            .map(|&(c, h)| (((c - p).norm() - h).max(0.0), c, h))
            .collect();
        by_distance.sort_by(|a, b| a.0.total_cmp(&b.0));
        by_distance
            .into_iter()
            .find(|&(_, c, h)| graph.clear(c, p, h + SHRINK))
            .map(|(g, _, _)| g)
    };
    graph.longer_than(&sources, &exact, rest)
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
    let a = if nd > 2 {
        req.current[2]
    } else {
        cfg.ground_station
    };
    let (ctol, tt) = (cfg.check_tolerance, cfg.target_tolerance);
    no_place(
        cfg,
        &PlaceBounds {
            u: req.target,
            far_u: cfg.tether_max + ctol + tt,
            near_u: cfg.tether_min - ctol - tt,
            clear_u: Some(cfg.sigma - ctol - tt),
            v: a,
            far_v: cfg.tether_max + ctol,
            near_v: cfg.tether_min - ctol,
            clear_v: Some(cfg.sigma - ctol),
            clear_p: cfg.delta - ctol,
        },
    )
}

/// True when no configuration of `req` with `NF >= 3` and the leader on the target can pass
/// the exact check because drone 2 or drone `NF` has no place: the first and the last free
/// tether are straight, so a target (or an anchor) hemmed in by obstacles on the side facing
/// the other end must send its tether off sideways, and the other `NF - 1` tethers cannot
/// span the rest in a straight line.
///
/// Proof. Let `C` pass the exact check with `|C_1 - t| <= tt`, `a` the anchor, `L =
/// tether_max + ctol`. Drone 2 at `p` (free): `tether_min - ctol - tt <= |p - t| <= L + tt`,
/// the segment `t-p` at least `sigma - ctol - tt` from every ellipse (it is within `tt` of the
/// tether `C_1-p`), `p` at least `delta - ctol` from every ellipse, and the `NF - 1` tethers
/// from `p` to `a` give `|p - a| <= (NF - 1) L`. Drone `NF` at `q` (free): `tether_min -
/// ctol <= |q - a| <= L`, the tether `q-a` at least `sigma - ctol` from every ellipse, `q` at
/// least `delta - ctol`, and `|q - t| <= (NF - 1) L + tt` through the `NF - 1` tethers to
/// `C_1`. Every quantity is 1-Lipschitz in the point, so the squares of
/// [`one_bend_cannot_reach`] rule out a region exactly as there; if either drone has no
/// place, no such `C` exists.
pub fn end_link_cannot_reach(cfg: &PlannerConfig, req: &SolveRequest) -> bool {
    let nd = req.current.len();
    if req.free < 3 || req.free > nd {
        return false;
    }
    no_place(cfg, &leader_side(cfg, req)) || no_place(cfg, &anchor_side(cfg, req))
}

/// The bounds on drone 2 of [`end_link_cannot_reach`] (`NF >= 2`).
fn leader_side(cfg: &PlannerConfig, req: &SolveRequest) -> PlaceBounds {
    let (ctol, tt) = (cfg.check_tolerance, cfg.target_tolerance);
    let link = cfg.tether_max + ctol;
    PlaceBounds {
        u: req.target,
        far_u: link + tt,
        near_u: cfg.tether_min - ctol - tt,
        clear_u: Some(cfg.sigma - ctol - tt),
        v: anchor_of(cfg, req),
        far_v: (req.free - 1) as f64 * link,
        near_v: f64::NEG_INFINITY,
        clear_v: None,
        clear_p: cfg.delta - ctol,
    }
}

/// The bounds on drone `NF` of [`end_link_cannot_reach`] (`NF >= 2`).
fn anchor_side(cfg: &PlannerConfig, req: &SolveRequest) -> PlaceBounds {
    let (ctol, tt) = (cfg.check_tolerance, cfg.target_tolerance);
    let link = cfg.tether_max + ctol;
    PlaceBounds {
        u: req.target,
        far_u: (req.free - 1) as f64 * link + tt,
        near_u: f64::NEG_INFINITY,
        clear_u: None,
        v: anchor_of(cfg, req),
        far_v: link,
        near_v: cfg.tether_min - ctol,
        clear_v: Some(cfg.sigma - ctol),
        clear_p: cfg.delta - ctol,
    }
}

/// The bounds a free drone at `p` must meet relative to two points `u` and `v` (the target,
/// the anchor), as in [`one_bend_cannot_reach`]: `near <= |p - x| <= far`, and, when given,
/// the segment `x-p` at least that far from every ellipse; `p` itself `clear` from every
/// ellipse (all with the tolerances already applied).
struct PlaceBounds {
    u: Vec2,
    far_u: f64,
    near_u: f64,
    clear_u: Option<f64>,
    v: Vec2,
    far_v: f64,
    near_v: f64,
    clear_v: Option<f64>,
    clear_p: f64,
}

/// How far the worst bound of `b` is missed at `c` (positive: missed), and whether `c`
/// misses one by more than `h`: `(ruled out, centre meets every bound)`.
fn missed(cfg: &PlannerConfig, b: &PlaceBounds, c: Vec2, h: f64) -> (bool, bool) {
    let (dv, du) = ((c - b.v).norm(), (c - b.u).norm());
    let mut worst = (dv - b.far_v)
        .max(du - b.far_u)
        .max(b.near_v - dv)
        .max(b.near_u - du);
    if worst > h + 1e-9 {
        return (true, true);
    }
    for e in &cfg.obstacles {
        let (ce, r) = (e.center(), e.bounding_radius());
        if (c - ce).norm() - r < b.clear_p + 1e-9 {
            worst = worst.max(b.clear_p - e.signed_distance(c));
        }
        if let Some(clear) = b.clear_v
            && point_segment_distance(ce, c, b.v) - r < clear + 1e-9
        {
            worst = worst.max(clear - e.segment_distance(c, b.v));
        }
        if let Some(clear) = b.clear_u
            && point_segment_distance(ce, b.u, c) - r < clear + 1e-9
        {
            worst = worst.max(clear - e.segment_distance(b.u, c));
        }
        if worst > h + 1e-9 {
            return (true, true);
        }
    }
    (false, worst < 0.0)
}

/// The 1 m squares covering the box common to the discs `|p - u| <= far_u` and
/// `|p - v| <= far_v` (centre, half-side); `None` when an input is not finite or the discs'
/// boxes do not meet (`reject` reports a target beyond reach).
fn first_squares(b: &PlaceBounds) -> Option<Vec<(Vec2, f64)>> {
    let finite = |p: &Vec2| p.x.is_finite() && p.y.is_finite();
    if !(finite(&b.u) && finite(&b.v) && b.far_u.is_finite() && b.far_v.is_finite()) {
        return None;
    }
    let lo = Vec2::new(
        (b.v.x - b.far_v).max(b.u.x - b.far_u),
        (b.v.y - b.far_v).max(b.u.y - b.far_u),
    );
    let hi = Vec2::new(
        (b.v.x + b.far_v).min(b.u.x + b.far_u),
        (b.v.y + b.far_v).min(b.u.y + b.far_u),
    );
    if lo.x > hi.x || lo.y > hi.y {
        return None;
    }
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
    Some(cells)
}

/// True when no point meets `b` (module documentation of [`one_bend_cannot_reach`]: squares
/// split until each is ruled out by a bound it misses by more than its half-diagonal).
fn no_place(cfg: &PlannerConfig, b: &PlaceBounds) -> bool {
    let Some(mut cells) = first_squares(b) else {
        return false;
    };
    let mut examined = 0;
    while let Some((c, s)) = cells.pop() {
        examined += 1;
        if examined > MAX_CELLS {
            return false;
        }
        let (out, centre_fine) = missed(cfg, b, c, s * std::f64::consts::SQRT_2);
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

/// The squares of half-side [`LEAF`] that may hold a point meeting `b`, and the first 1 m
/// squares that hold them (centre, half-diagonal): every such point lies in one of each.
/// `None` after `max_cells` squares.
#[allow(clippy::type_complexity)]
fn place_cells(
    cfg: &PlannerConfig,
    b: &PlaceBounds,
    max_cells: usize,
) -> Option<(Vec<(Vec2, f64)>, Vec<(Vec2, f64)>)> {
    let mut cells = first_squares(b)?;
    let (mut kept, mut squares) = (Vec::new(), Vec::new());
    let mut examined = 0;
    while let Some((c, s)) = cells.pop() {
        examined += 1;
        if examined > max_cells {
            return None;
        }
        let h = s * std::f64::consts::SQRT_2;
        if missed(cfg, b, c, h).0 {
            continue;
        }
        if s >= 0.5 {
            squares.push((c, h));
        }
        if s <= LEAF {
            kept.push((c, h));
            continue;
        }
        let q = 0.5 * s;
        for (dx, dy) in [(-q, -q), (q, -q), (-q, q), (q, q)] {
            cells.push((c + Vec2::new(dx, dy), q));
        }
    }
    Some((kept, squares))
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

    /// A target 20 m from the ground station with an obstacle 1.5 m beyond it on the straight
    /// route: the first tether must leave it at more than about 69 degrees from the route.
    fn hemmed(free: usize) -> (PlannerConfig, SolveRequest) {
        let mut cfg = PlannerConfig::new(&Params::default(), Vec2::zeros(), Vec::new());
        cfg.tether_max = 7.85;
        cfg.obstacles
            .push(Ellipse::new(v(18.5, 0.0), 0.4, 0.4, 0.0));
        cfg.obstacle_ids.push(1);
        let current = [v(6.0, 1.0), v(4.0, 0.5), v(2.0, 0.0), v(1.0, -1.0)];
        let req = SolveRequest {
            current: current[4 - free..].to_vec(),
            target: v(20.0, 0.0),
            free,
        };
        (cfg, req)
    }

    #[test]
    fn a_first_tether_sent_sideways_rejects_a_count_the_way_round_allows() {
        // Three tethers reach 23.55 m and the way round the obstacle is about 21.5 m, but
        // drone 2 would sit 18.8 m or more from the ground station, beyond two tethers.
        let (cfg, req) = hemmed(3);
        assert!(!chain_too_short(&cfg, &req));
        assert!(end_link_cannot_reach(&cfg, &req));
        // Drone 2 has no place at all, so the dearer test has no source either.
        assert!(rest_cannot_go_around(&cfg, &req));
        assert!(!plan(&cfg, &req).solved_on_target());
        // Four free drones have the slack, and the test lets them through.
        let (cfg, four) = hemmed(4);
        assert!(!end_link_cannot_reach(&cfg, &four));
        assert!(!rest_cannot_go_around(&cfg, &four));
        assert!(plan(&cfg, &four).solved_on_target());
        // Without the obstacle nothing is hemmed in.
        let (mut open, req) = hemmed(3);
        open.obstacles.clear();
        open.obstacle_ids.clear();
        assert!(!end_link_cannot_reach(&open, &req));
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
            // The quick test is the full one on fewer squares: it never says more.
            assert!(!rest_cannot_go_around_quickly(cfg, &req) || rest_cannot_go_around(cfg, &req));
            if chain_too_short(cfg, &req)
                || one_bend_cannot_reach(cfg, &req)
                || end_link_cannot_reach(cfg, &req)
                || rest_cannot_go_around(cfg, &req)
            {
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
