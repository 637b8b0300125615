//! The starts of the multi-start SQP: chains along grid A* paths, lines, zig-zags.

use super::*;
use std::sync::atomic::{AtomicU64, Ordering};

/// The guesses of `kinds` (free drones only), duplicates (within 1e-9 m) dropped.
pub(super) fn start_set_of(
    problem: &Problem,
    current: &[Vec2],
    kinds: &[StartKind],
) -> Vec<(StartKind, Vec<Vec2>)> {
    let n = problem.n;
    let cfg = problem.cfg;
    let anchor = problem.anchor;
    let target = problem.target;
    let clear = cfg.delta.max(cfg.sigma);
    // The grid paths of the inflations the kinds use, in order of first use: independent
    // searches on one shared distance grid, run in parallel (each is deterministic, and the
    // grid's distances do not depend on which search computes them first).
    let mut inflations: Vec<Inflation> = Vec::new();
    for kind in kinds {
        if let StartKind::GridArc(i) | StartKind::GridCorners(i) | StartKind::GridShifted(i) = *kind
            && !inflations.contains(&i)
        {
            inflations.push(i);
        }
    }
    let paths: Vec<(Inflation, Option<Vec<Vec2>>)> = if inflations.is_empty() {
        Vec::new()
    } else {
        let grid = Grid::new(cfg, anchor, target, Inflation::Wide.radius(clear));
        inflations
            .par_iter()
            .map(|&inf| (inf, grid.path(cfg, anchor, target, inf.radius(clear))))
            .collect()
    };
    let path_for = |inf: Inflation| -> Option<&Vec<Vec2>> {
        paths
            .iter()
            .find(|(i, _)| *i == inf)
            .and_then(|(_, p)| p.as_ref())
    };
    let mut out: Vec<(StartKind, Vec<Vec2>)> = Vec::new();
    for &kind in kinds {
        let guess = match kind {
            StartKind::Current => Some(current.to_vec()),
            StartKind::LeaderOnTarget => {
                let mut lot = current.to_vec();
                lot[0] = target;
                Some(lot)
            }
            StartKind::StraightLine => Some(along(&[anchor, target], n)),
            StartKind::ZigZag(left) => Some(zigzag(anchor, target, n, 1.1 * cfg.tether_min, left)),
            StartKind::GridArc(inf) => path_for(inf).map(|p| along(p, n)),
            StartKind::GridCorners(inf) => path_for(inf).map(|p| at_corners(p, n)),
            StartKind::GridShifted(inf) => path_for(inf).map(|p| corners_shifted(p, n)),
        };
        if let Some(s) = guess {
            let dup = out
                .iter()
                .any(|(_, o)| o.iter().zip(&s).all(|(a, b)| (a - b).norm() <= 1e-9));
            if !dup && s.len() == n {
                out.push((kind, s));
            }
        }
    }
    out
}

/// `n` points from `anchor` to `target` (leader on it, first) whose consecutive distances are
/// all `len` (or `|target - anchor| / n` if larger): every other point is offset sideways.
pub(super) fn zigzag(anchor: Vec2, target: Vec2, n: usize, len: f64, left: bool) -> Vec<Vec2> {
    let d = target - anchor;
    let dist = d.norm();
    let u = if dist > 1e-12 {
        d / dist
    } else {
        Vec2::new(1.0, 0.0)
    };
    let perp = Vec2::new(-u.y, u.x) * if left { 1.0 } else { -1.0 };
    let step = dist / n as f64;
    let h = (len * len - step * step).max(0.0).sqrt();
    // Points k = 1..n from the anchor; the offset alternates so that the last (the leader) is
    // on the line: point k is offset when n - k is odd.
    (0..n)
        .map(|i| {
            let k = n - i;
            let off = if (n - k) % 2 == 1 { h } else { 0.0 };
            anchor + u * (step * k as f64) + perp * off
        })
        .collect()
}

/// `n` points on the polyline `path` (anchor to target), leader (on the target) first: one on
/// each interior corner, the rest splitting the longest pieces; [`along`] when there are more
/// corners than `n - 1`.
pub(super) fn at_corners(path: &[Vec2], n: usize) -> Vec<Vec2> {
    let arcs = corner_arcs(path, n);
    arcs.iter().map(|&a| point_at(path, a)).collect()
}

/// The corner placement of [`at_corners`] with every drone but the leader moved halfway
/// along the path toward the next drone (toward the target): a chain bends at its drones,
/// and the best bend is often past the path's corner.
pub(super) fn corners_shifted(path: &[Vec2], n: usize) -> Vec<Vec2> {
    let arcs = corner_arcs(path, n);
    (0..n)
        .map(|k| {
            let a = if k == 0 {
                arcs[0]
            } else {
                0.5 * (arcs[k] + arcs[k - 1])
            };
            point_at(path, a)
        })
        .collect()
}

/// Arc lengths from the anchor of the corner placement, leader (the whole length) first.
pub(super) fn corner_arcs(path: &[Vec2], n: usize) -> Vec<f64> {
    let lens: Vec<f64> = path.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
    let total: f64 = lens.iter().sum();
    let interior = path.len().saturating_sub(2);
    if path.len() < 2 || interior + 1 > n {
        return (0..n).map(|k| total * (n - k) as f64 / n as f64).collect();
    }
    let mut pieces = vec![1usize; lens.len()];
    for _ in 0..(n - 1 - interior) {
        let mut best = 0;
        for i in 1..lens.len() {
            if lens[i] / pieces[i] as f64 > lens[best] / pieces[best] as f64 {
                best = i;
            }
        }
        pieces[best] += 1;
    }
    let mut arcs = Vec::with_capacity(n);
    let mut start = 0.0;
    for i in 0..lens.len() {
        for k in 1..=pieces[i] {
            arcs.push(start + lens[i] * (k as f64 / pieces[i] as f64));
        }
        start += lens[i];
    }
    if let Some(last) = arcs.last_mut() {
        *last = total;
    }
    arcs.reverse();
    arcs
}

/// The point at arc length `s` from the start of the polyline `path` (clamped to its ends).
pub(super) fn point_at(path: &[Vec2], s: f64) -> Vec2 {
    let mut rest = s.max(0.0);
    for w in path.windows(2) {
        let l = (w[1] - w[0]).norm();
        if rest <= l {
            let t = if l > 0.0 { rest / l } else { 0.0 };
            return w[0] + (w[1] - w[0]) * t;
        }
        rest -= l;
    }
    path.last().copied().unwrap_or(Vec2::zeros())
}

/// `n` points on the polyline `path` (from the anchor to the target) at equal arc length,
/// leader (on the target) first, the last one `1/n` of the way from the anchor.
pub(super) fn along(path: &[Vec2], n: usize) -> Vec<Vec2> {
    let total: f64 = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    (0..n)
        .map(|k| point_at(path, total * (n - k) as f64 / n as f64))
        .collect()
}

/// True when `p` lies outside the box `|x| <= a, |y| <= b` of `e` (in its frame), at least
/// `d + 1e-9` from it: the box contains the ellipse, so the signed distance from `p` to the
/// ellipse is then at least `d` (1e-9 m covers the rounding of either distance). Inside the
/// box it is false: the signed distance may be negative there.
fn box_clears(e: &Ellipse, p: Vec2, d: f64) -> bool {
    let q = e.to_local(p);
    let (a, b) = e.semi_axes();
    let gap = Vec2::new((q.x.abs() - a).max(0.0), (q.y.abs() - b).max(0.0)).norm();
    gap > 0.0 && gap >= d + 1e-9
}

/// Cells per side of a bucket of [`Grid`]'s obstacle index.
const BUCKET: usize = 8;

/// A distance grid over the box around the anchor and the target: the signed distance from
/// each cell centre to the nearest known ellipse, capped at `cap` (exact below it).
pub(super) struct Grid {
    pub(super) lo: Vec2,
    pub(super) h: f64,
    pub(super) nx: usize,
    pub(super) ny: usize,
    pub(super) cap: f64,
    /// Per cell, the bits of the distance, NaN until computed (atomic, so that several
    /// searches share the grid; a cell computed twice gets the same bits).
    pub(super) dist: Vec<AtomicU64>,
    /// Buckets of `BUCKET x BUCKET` cells in rows of `bx`.
    bx: usize,
    /// Per bucket, the obstacles (ascending) whose bounding disc widened by `cap` reaches one
    /// of its cell centres: the others cannot lower a distance capped at `cap` there.
    near: Vec<Vec<usize>>,
}

impl Grid {
    /// 0.25 m cells (coarser if the box would exceed 40 000 cells), `4 + cap` m of margin.
    pub(super) fn new(cfg: &PlannerConfig, from: Vec2, to: Vec2, cap: f64) -> Self {
        let margin = 4.0 + cap;
        let lo = Vec2::new(from.x.min(to.x) - margin, from.y.min(to.y) - margin);
        let hi = Vec2::new(from.x.max(to.x) + margin, from.y.max(to.y) + margin);
        let mut h = 0.25;
        while ((hi.x - lo.x) / h) * ((hi.y - lo.y) / h) > 40_000.0 {
            h *= 1.5;
        }
        let nx = ((hi.x - lo.x) / h).ceil() as usize + 1;
        let ny = ((hi.y - lo.y) / h).ceil() as usize + 1;
        let (bx, by) = (nx.div_ceil(BUCKET), ny.div_ceil(BUCKET));
        let mut near = vec![Vec::new(); bx * by];
        for (k, e) in cfg.obstacles.iter().enumerate() {
            // 1e-6 m of margin covers the rounding of the centres and of the distances.
            let reach = e.bounding_radius() + cap + 1e-6;
            let c = e.center();
            for bj in 0..by {
                let y0 = lo.y + (bj * BUCKET) as f64 * h;
                let y1 = lo.y + ((bj * BUCKET + BUCKET - 1).min(ny - 1)) as f64 * h;
                let dy = (y0 - c.y).max(c.y - y1).max(0.0);
                if dy >= reach {
                    continue;
                }
                for bi in 0..bx {
                    let x0 = lo.x + (bi * BUCKET) as f64 * h;
                    let x1 = lo.x + ((bi * BUCKET + BUCKET - 1).min(nx - 1)) as f64 * h;
                    let dx = (x0 - c.x).max(c.x - x1).max(0.0);
                    if dx.hypot(dy) < reach {
                        near[bj * bx + bi].push(k);
                    }
                }
            }
        }
        Self {
            lo,
            h,
            nx,
            ny,
            cap,
            dist: (0..nx * ny)
                .map(|_| AtomicU64::new(f64::NAN.to_bits()))
                .collect(),
            bx,
            near,
        }
    }

    /// The capped distance of cell `c`, computed on first use (A* visits a fraction of the box).
    pub(super) fn dist_at(&self, cfg: &PlannerConfig, c: usize) -> f64 {
        let known = f64::from_bits(self.dist[c].load(Ordering::Relaxed));
        if !known.is_nan() {
            return known;
        }
        let p = self.center(c);
        let mut d = self.cap;
        let bucket = (c / self.nx / BUCKET) * self.bx + (c % self.nx) / BUCKET;
        for &k in &self.near[bucket] {
            let e = &cfg.obstacles[k];
            // The centre distance less the bounding radius is a lower bound on the signed
            // distance: an ellipse whose bound is not below `d` cannot lower it. So is the
            // distance to the ellipse's bounding box from outside it ([`box_clears`]),
            // tighter for a long ellipse; both skip only what cannot change `d` (and so does
            // the bucket index, for the ellipses it leaves out).
            if (p - e.center()).norm() - e.bounding_radius() < d && !box_clears(e, p, d) {
                d = d.min(e.signed_distance(p));
            }
        }
        self.dist[c].store(d.to_bits(), Ordering::Relaxed);
        d
    }

    pub(super) fn center(&self, c: usize) -> Vec2 {
        Vec2::new(
            self.lo.x + (c % self.nx) as f64 * self.h,
            self.lo.y + (c / self.nx) as f64 * self.h,
        )
    }

    pub(super) fn cell(&self, p: Vec2) -> usize {
        let i = (((p.x - self.lo.x) / self.h).round().max(0.0) as usize).min(self.nx - 1);
        let j = (((p.y - self.lo.y) / self.h).round().max(0.0) as usize).min(self.ny - 1);
        j * self.nx + i
    }

    /// 8-connected A* from `from` to `to` through cells at least `inflate` from every
    /// ellipse (the end cells always allowed), then shortcut by line of sight keeping
    /// `0.9 * inflate` from every ellipse. `None` when the goal is walled off.
    pub(super) fn path(
        &self,
        cfg: &PlannerConfig,
        from: Vec2,
        to: Vec2,
        inflate: f64,
    ) -> Option<Vec<Vec2>> {
        let (nx, ny, h) = (self.nx, self.ny, self.h);
        let (s, g) = (self.cell(from), self.cell(to));
        let gpos = self.center(g);
        let mut cost = vec![f64::INFINITY; nx * ny];
        let mut prev = vec![usize::MAX; nx * ny];
        let mut heap = BinaryHeap::new();
        cost[s] = 0.0;
        // Keys: non-negative finite f64 bits order like the values; the cell index breaks ties.
        heap.push(Reverse(((self.center(s) - gpos).norm().to_bits(), s)));
        while let Some(Reverse((key, c))) = heap.pop() {
            if c == g {
                break;
            }
            // An entry pushed before `c`'s cost last fell: `c` was expanded at that cost
            // already (its later entry has the lower key), and expanding it again would change
            // nothing.
            if key != (cost[c] + (self.center(c) - gpos).norm()).to_bits() {
                continue;
            }
            let (ci, cj) = ((c % nx) as i64, (c / nx) as i64);
            for (di, dj) in [
                (1, 0),
                (-1, 0),
                (0, 1),
                (0, -1),
                (1, 1),
                (1, -1),
                (-1, 1),
                (-1, -1),
            ] {
                let (ni, nj) = (ci + di, cj + dj);
                if ni < 0 || nj < 0 || ni >= nx as i64 || nj >= ny as i64 {
                    continue;
                }
                let nc = nj as usize * nx + ni as usize;
                if nc != g && self.dist_at(cfg, nc) < inflate {
                    continue;
                }
                let step = if di != 0 && dj != 0 {
                    h * std::f64::consts::SQRT_2
                } else {
                    h
                };
                let nd = cost[c] + step;
                if nd < cost[nc] {
                    cost[nc] = nd;
                    prev[nc] = c;
                    heap.push(Reverse((
                        (nd + (self.center(nc) - gpos).norm()).to_bits(),
                        nc,
                    )));
                }
            }
        }
        if !cost[g].is_finite() {
            return None;
        }
        let mut cells = vec![g];
        while let Some(&c) = cells.last() {
            if c == s || cells.len() > nx * ny {
                break;
            }
            cells.push(prev[c]);
        }
        cells.reverse();
        let mut pts: Vec<Vec2> = cells.iter().map(|&c| self.center(c)).collect();
        pts[0] = from;
        if let Some(last) = pts.last_mut() {
            *last = to;
        }
        // Line-of-sight shortcut, scanning forward from each kept point.
        let clear = 0.9 * inflate;
        let visible = |a: Vec2, b: Vec2| {
            cfg.obstacles.iter().all(|e| {
                point_segment_distance(e.center(), a, b) > e.bounding_radius() + clear
                    || e.segment_distance(a, b) >= clear
            })
        };
        let mut out = vec![pts[0]];
        let mut i = 0;
        while i + 1 < pts.len() {
            let mut j = i + 1;
            while j + 1 < pts.len() && visible(pts[i], pts[j + 1]) {
                j += 1;
            }
            out.push(pts[j]);
            i = j;
        }
        Some(out)
    }
}
