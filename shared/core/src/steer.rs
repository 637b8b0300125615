//! Steering round a disc (beyond the thesis, issue 18): when the straight line from a drone to
//! its goal runs through a disc it must keep out of (the supervisor uses the `d_min` disc drone
//! Nd keeps round the GS, its tether's other end), the MPC is given a via-point instead: the
//! farthest point the drone can see of a shortest grid path to the goal, round the disc and
//! round the known obstacles and the readings seen.
//!
//! The MPC tracks its reference with a short horizon: sent across such a disc, a drone stops at
//! the constraint nearest the goal and stays there (a local minimum the thesis's chains, which
//! start near the GS on the side of their path, never meet). Steering changes only the
//! references; every safety constraint stays the MPC's and the free space's, so a poor
//! via-point can cost time, never clearance. A line through an obstacle alone keeps its goal
//! ([`SteerGrid::via`]).
//!
//! Pure: a grid of [`SteerConfig::cell`] metres over the drones, their goals and the GS,
//! cells within [`SteerConfig::clearance`] of a known obstacle or of a reading costly
//! ([`OCCUPIED_COST`] times a free step, so a drone already too near an obstacle can still
//! leave it), an 8-connected A* for a drone whose line is blocked.

use crate::Vec2;
use crate::geometry::{Ellipse, point_segment_distance};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// How the steering grid is built.
#[derive(Clone, Debug, PartialEq)]
pub struct SteerConfig {
    /// m, grid cell side.
    pub cell: f64,
    /// m, a cell nearer than this to a known obstacle or a reading is occupied: the
    /// vehicle's radius, the free space's margin and its emergency shrink, so a via-point lies
    /// where the drone's polygons reach.
    pub clearance: f64,
    /// m, around the drones, goals and GS the grid covers.
    pub pad: f64,
    /// Most cells along either side of the grid (the grid is cut to this round its centre).
    pub max_side: usize,
}

impl SteerConfig {
    /// The steering of a parameter set: 0.25 m cells, clearance `drone_radius +
    /// clearance_margin + d_emergency`.
    pub fn from_params(p: &crate::scenario::Params) -> Self {
        Self {
            cell: 0.25,
            clearance: p.drone_radius + p.clearance_margin + p.d_emergency,
            pad: 6.0,
            max_side: 320,
        }
    }
}

/// Cost of a step into an occupied cell, in free steps.
pub const OCCUPIED_COST: f64 = 25.0;

/// A disc a drone's line must keep out of (the GS's, a held drone's), `(centre, radius)`.
pub type Disc = (Vec2, f64);

/// The occupancy grid of one tick.
#[derive(Clone, Debug)]
pub struct SteerGrid {
    origin: Vec2,
    cell: f64,
    w: usize,
    h: usize,
    occ: Vec<bool>,
}

impl SteerGrid {
    /// A grid over `focus` (drones, goals, GS) padded by [`SteerConfig::pad`], occupied
    /// within [`SteerConfig::clearance`] of the `known` ellipses and of the `seen` readings.
    pub fn build<'a>(
        cfg: &SteerConfig,
        focus: &[Vec2],
        known: &[Ellipse],
        seen: impl Iterator<Item = &'a Vec2>,
    ) -> Self {
        let (mut lo, mut hi) = (Vec2::repeat(f64::INFINITY), Vec2::repeat(f64::NEG_INFINITY));
        for p in focus {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        if !lo.x.is_finite() {
            lo = Vec2::zeros();
            hi = Vec2::zeros();
        }
        let side = cfg.max_side as f64 * cfg.cell;
        let centre = (lo + hi) / 2.0;
        let half = ((hi - lo) / 2.0)
            .add_scalar(cfg.pad)
            .map(|v| v.min(side / 2.0));
        let origin = centre - half;
        let w = ((2.0 * half.x / cfg.cell).ceil() as usize).max(1);
        let h = ((2.0 * half.y / cfg.cell).ceil() as usize).max(1);
        let mut g = Self {
            origin,
            cell: cfg.cell,
            w,
            h,
            occ: vec![false; w * h],
        };
        let c = cfg.clearance;
        let top = origin + Vec2::new(w as f64, h as f64) * cfg.cell;
        // Known obstacles: a cell centre inside the ellipse grown by 1.25 c on each axis (the
        // grown ellipse holds nearly all of the c-offset; steering needs no exact offset).
        for e in known {
            let r = e.bounding_radius() + 1.25 * c;
            let ec = e.center();
            if ec.x + r < origin.x || ec.x - r > top.x || ec.y + r < origin.y || ec.y - r > top.y {
                continue;
            }
            let (a, b) = e.semi_axes();
            let grown = Ellipse::new(ec, a + 1.25 * c, b + 1.25 * c, e.angle());
            let (i0, j0) = g.index_clamped(ec - Vec2::repeat(r));
            let (i1, j1) = g.index_clamped(ec + Vec2::repeat(r));
            for j in j0..=j1 {
                for i in i0..=i1 {
                    if grown.contains(g.centre(i, j)) {
                        g.occ[j * w + i] = true;
                    }
                }
            }
        }
        // Readings: each reading's cell once, then the disc of radius c round it.
        let mut hit = vec![false; w * h];
        for p in seen {
            if let Some((i, j)) = g.index(*p) {
                hit[j * w + i] = true;
            }
        }
        let k = (c / cfg.cell).ceil() as isize + 1;
        let reach = c + cfg.cell * std::f64::consts::FRAC_1_SQRT_2;
        let stencil: Vec<(isize, isize)> = (-k..=k)
            .flat_map(|dj| (-k..=k).map(move |di| (di, dj)))
            .filter(|&(di, dj)| ((di * di + dj * dj) as f64).sqrt() * cfg.cell <= reach)
            .collect();
        for j in 0..h {
            for i in 0..w {
                if !hit[j * w + i] {
                    continue;
                }
                for &(di, dj) in &stencil {
                    let (ii, jj) = (i as isize + di, j as isize + dj);
                    if ii >= 0 && jj >= 0 && (ii as usize) < w && (jj as usize) < h {
                        g.occ[jj as usize * w + ii as usize] = true;
                    }
                }
            }
        }
        g
    }

    fn centre(&self, i: usize, j: usize) -> Vec2 {
        self.origin + Vec2::new(i as f64 + 0.5, j as f64 + 0.5) * self.cell
    }

    fn index(&self, p: Vec2) -> Option<(usize, usize)> {
        let q = (p - self.origin) / self.cell;
        (q.x >= 0.0 && q.y >= 0.0 && (q.x as usize) < self.w && (q.y as usize) < self.h)
            .then(|| (q.x as usize, q.y as usize))
    }

    fn index_clamped(&self, p: Vec2) -> (usize, usize) {
        let q = (p - self.origin) / self.cell;
        (
            (q.x.max(0.0) as usize).min(self.w - 1),
            (q.y.max(0.0) as usize).min(self.h - 1),
        )
    }

    /// Whether point `p` is occupied for a drone keeping out of `discs` (outside the grid: free).
    fn blocked_at(&self, p: Vec2, discs: &[Disc]) -> bool {
        discs.iter().any(|&(c, r)| (p - c).norm() < r)
            || self.index(p).is_some_and(|(i, j)| self.occ[j * self.w + i])
    }

    /// Whether the straight line from `from` to `to` stays free, sampled every half cell: the
    /// stretch at `from` that starts occupied (a drone already near an obstacle, leaving it)
    /// and the stretch at `to` that ends so are not held against the line, nor is a disc the
    /// line does not enter deeper than `from` already is.
    pub fn line_free(&self, from: Vec2, to: Vec2, discs: &[Disc]) -> bool {
        clear_of_discs(from, to, discs) && self.clear_of_cells(from, to)
    }

    /// [`SteerGrid::line_free`] for the occupied cells alone.
    fn clear_of_cells(&self, from: Vec2, to: Vec2) -> bool {
        let len = (to - from).norm();
        let n = ((2.0 * len / self.cell).ceil() as usize).max(1);
        let occ = |s: usize| {
            let p = from + (to - from) * (s as f64 / n as f64);
            self.index(p).is_some_and(|(i, j)| self.occ[j * self.w + i])
        };
        let first = (0..=n).find(|&s| !occ(s));
        let last = (0..=n).rev().find(|&s| !occ(s));
        match (first, last) {
            (Some(a), Some(b)) => (a..=b).all(|s| !occ(s)),
            _ => true,
        }
    }

    /// The point drone at `from` should head for to reach `goal`: `goal` when the line keeps
    /// out of the `discs` ([`clear_of_discs`]); otherwise the farthest point of an A* path to
    /// `goal` (round the discs and the occupied cells) that `from` sees. `goal` when no path
    /// exists.
    ///
    /// A line through an obstacle alone keeps its goal: the drone's tethers, not only the
    /// drone, must pass the obstacle, and the supervisor's stalls and replans handle that; a
    /// line through a disc (the GS's, a drone's standing still) is a local minimum of the MPC
    /// that nothing else resolves.
    pub fn via(&self, from: Vec2, goal: Vec2, discs: &[Disc]) -> Vec2 {
        if clear_of_discs(from, goal, discs) {
            return goal;
        }
        let (Some(s), Some(t)) = (self.index(from), self.index(goal)) else {
            return goal;
        };
        let Some(path) = self.astar(s, t, discs) else {
            return goal;
        };
        // The farthest path point seen from `from`, searched from the far end.
        let pts: Vec<Vec2> = path.iter().map(|&(i, j)| self.centre(i, j)).collect();
        let mut best = pts.first().copied().unwrap_or(goal);
        for k in (1..pts.len()).rev() {
            if self.line_free(from, pts[k], discs) {
                best = pts[k];
                break;
            }
        }
        if best == *pts.last().unwrap_or(&goal) {
            goal
        } else {
            best
        }
    }

    /// 8-connected A* from cell `s` to cell `t`; occupied cells cost [`OCCUPIED_COST`] times a
    /// free step. The cells of the path, `s` first.
    fn astar(
        &self,
        s: (usize, usize),
        t: (usize, usize),
        discs: &[Disc],
    ) -> Option<Vec<(usize, usize)>> {
        let w = self.w;
        let n = w * self.h;
        let idx = |(i, j): (usize, usize)| j * w + i;
        let blocked: Vec<bool> = if discs.is_empty() {
            self.occ.clone()
        } else {
            (0..n)
                .map(|k| self.occ[k] || self.blocked_at(self.centre(k % w, k / w), discs))
                .collect()
        };
        let tc = self.centre(t.0, t.1);
        let hfn = |k: usize| (self.centre(k % w, k / w) - tc).norm() / self.cell;
        let mut g = vec![f64::INFINITY; n];
        let mut prev = vec![usize::MAX; n];
        let mut closed = vec![false; n];
        let mut open = BinaryHeap::new();
        let (si, ti) = (idx(s), idx(t));
        g[si] = 0.0;
        open.push(Node { f: hfn(si), k: si });
        while let Some(Node { k, .. }) = open.pop() {
            if closed[k] {
                continue;
            }
            closed[k] = true;
            if k == ti {
                let mut out = vec![(k % w, k / w)];
                let mut c = k;
                while prev[c] != usize::MAX {
                    c = prev[c];
                    out.push((c % w, c / w));
                }
                out.reverse();
                return Some(out);
            }
            let (i, j) = ((k % w) as isize, (k / w) as isize);
            for (di, dj) in [
                (-1, 0),
                (1, 0),
                (0, -1),
                (0, 1),
                (-1, -1),
                (-1, 1),
                (1, -1),
                (1, 1),
            ] {
                let (ii, jj) = (i + di, j + dj);
                if ii < 0 || jj < 0 || ii as usize >= w || jj as usize >= self.h {
                    continue;
                }
                let m = jj as usize * w + ii as usize;
                if closed[m] {
                    continue;
                }
                let step = if di != 0 && dj != 0 {
                    std::f64::consts::SQRT_2
                } else {
                    1.0
                };
                let cost = if blocked[m] {
                    step * OCCUPIED_COST
                } else {
                    step
                };
                let cand = g[k] + cost;
                if cand < g[m] {
                    g[m] = cand;
                    prev[m] = k;
                    open.push(Node {
                        f: cand + hfn(m),
                        k: m,
                    });
                }
            }
        }
        None
    }
}

/// Whether the line from `from` to `to` keeps out of every disc: it comes no nearer a disc's
/// centre than its radius, or than `from` or `to` already is.
pub fn clear_of_discs(from: Vec2, to: Vec2, discs: &[Disc]) -> bool {
    discs.iter().all(|&(c, r)| {
        let nearest = point_segment_distance(c, from, to);
        let ends = (from - c).norm().min((to - c).norm());
        nearest >= r || nearest >= ends - 1e-6
    })
}

#[derive(PartialEq)]
struct Node {
    f: f64,
    k: usize,
}

impl Eq for Node {}

impl Ord for Node {
    fn cmp(&self, o: &Self) -> Ordering {
        // A min-heap on f, ties broken by index so the search is deterministic.
        o.f.total_cmp(&self.f).then_with(|| o.k.cmp(&self.k))
    }
}

impl PartialOrd for Node {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> SteerConfig {
        SteerConfig::from_params(&crate::scenario::Params::default())
    }

    #[test]
    fn a_free_line_keeps_its_goal() {
        let wall = [Ellipse::new(Vec2::new(0.0, 10.0), 3.0, 0.5, 0.0)];
        let (a, b) = (Vec2::new(0.0, 0.0), Vec2::new(5.0, 0.0));
        let g = SteerGrid::build(&cfg(), &[a, b], &wall, std::iter::empty());
        assert_eq!(g.via(a, b, &[]), b);
    }

    #[test]
    fn a_goal_behind_a_wall_alone_keeps_its_goal() {
        // The tethers must pass the wall too: not the steering's to resolve.
        let wall = [Ellipse::new(Vec2::new(0.0, 5.0), 3.0, 0.4, 0.0)];
        let (a, b) = (Vec2::new(0.0, 0.0), Vec2::new(0.0, 10.0));
        let g = SteerGrid::build(&cfg(), &[a, b], &wall, std::iter::empty());
        assert!(!g.line_free(a, b, &[]));
        assert_eq!(g.via(a, b, &[]), b);
    }

    #[test]
    fn round_a_disc_the_route_avoids_the_obstacles_and_readings_beside_it() {
        // Drone Nd d_min left of the GS, its goal above the GS: the way over the top is walled
        // by readings, so the route goes round below.
        let gs = Vec2::zeros();
        let (a, b) = (Vec2::new(-1.5, 0.0), Vec2::new(0.0, 2.5));
        let seen: Vec<Vec2> = (0..30)
            .map(|k| Vec2::new(-3.0 + 0.1 * k as f64, 1.2 + 0.05 * k as f64))
            .collect();
        let g = SteerGrid::build(&cfg(), &[a, b, gs], &[], seen.iter());
        let discs = [(gs, 1.7)];
        let v = g.via(a, b, &discs);
        assert!(v.y < 0.0, "{v:?}");
        assert!(g.line_free(a, v, &discs));
    }

    #[test]
    fn a_drone_beside_the_gs_is_steered_round_its_disc() {
        // Drone Nd d_min left of the GS, its goal up and to the right: the straight line cuts
        // the disc; the via-point goes round it.
        let gs = Vec2::zeros();
        let (a, b) = (Vec2::new(-1.5, 0.0), Vec2::new(0.4, 2.0));
        let discs = [(gs, 1.7)];
        let g = SteerGrid::build(&cfg(), &[a, b, gs], &[], std::iter::empty());
        assert!(!g.line_free(a, b, &discs));
        let v = g.via(a, b, &discs);
        assert_ne!(v, b);
        assert!(g.line_free(a, v, &discs));
        // A drone on the disc heading straight away from it is not held back.
        assert!(g.line_free(a, Vec2::new(-4.0, 0.0), &discs));
    }

    #[test]
    fn a_drone_inside_an_obstacle_margin_may_leave_it() {
        let e = [Ellipse::new(Vec2::new(0.0, 0.0), 1.0, 1.0, 0.0)];
        let (a, b) = (Vec2::new(1.4, 0.0), Vec2::new(6.0, 0.0));
        let g = SteerGrid::build(&cfg(), &[a, b], &e, std::iter::empty());
        assert!(g.line_free(a, b, &[]));
        assert_eq!(g.via(a, b, &[]), b);
    }
}
