//! A map of what the LiDARs have seen (beyond the thesis, issue 18): every reading that hit
//! something, of every LiDAR (the drones' and the GS's), accumulated over the run and turned
//! into ellipses the offline planner can avoid, as it avoids the known ones.
//!
//! The readings are binned in square cells of [`MapConfig::cell`] metres, each kept once per
//! grain of [`MapConfig::grain`] metres. A cell's readings are covered by one ellipse: the
//! bounding box of the readings in their principal axes, widened on every side by
//! [`MapConfig::pad`] (the readings' noise) and a grain's diagonal (a reading left out lies that
//! near one kept), and circumscribed (semi-axes `sqrt 2` times the box's half-widths).
//! **Conservative**: every reading seen lies inside a mapped ellipse. **Never
//! over the chain**: a cell whose ellipse would cover a drone, a tether or the GS of the chain
//! it is built for is split in four, down to [`MapConfig::depth`] times, and below that each
//! reading gets its own disc, no wider than its distance to the chain; a reading never lies on
//! the chain (the chain would be in collision), so every reading stays covered. Readings within
//! [`MapConfig::known_tolerance`] of a known obstacle are not mapped: the planner knows it (nor
//! is a reading in a grain whose first reading was such: it lies within the tolerance and a
//! grain's diagonal of the known obstacle).
//! Space never seen stays free (the usual optimistic assumption); the LiDARs check it again as
//! the chain gets there.

use crate::Vec2;
use crate::geometry::{Ellipse, point_segment_distance};
use crate::scenario::Scenario;
use rustc_hash::FxHashSet;
use std::collections::BTreeMap;

/// Most mapped obstacles handed to the planner with one request (the nearest to the leader and
/// its target first); the process graph's request carries as many.
pub const MAX_MAPPED: usize = 48;

/// How the map bins and covers its readings.
#[derive(Clone, Debug, PartialEq)]
pub struct MapConfig {
    /// m, side of a map cell: the readings of one cell are covered by one ellipse.
    pub cell: f64,
    /// m, readings of a cell closer than this are kept once.
    pub grain: f64,
    /// m, added on every side of a cell's readings before they are covered: the readings'
    /// error (3 sigma of the range noise and of the position estimate), at least 2 cm.
    pub pad: f64,
    /// Times a cell over the chain is split in four before its readings get a disc each.
    pub depth: usize,
    /// m, readings within this distance of a known obstacle are not mapped.
    pub known_tolerance: f64,
    /// m, the vehicles' radius: an ellipse keeps this far from every drone and the GS.
    pub drone_radius: f64,
}

impl Default for MapConfig {
    /// The map of the noise-free thesis setting.
    fn default() -> Self {
        Self {
            cell: 1.0,
            grain: 0.02,
            pad: 0.02,
            depth: 3,
            known_tolerance: 0.07,
            drone_radius: crate::scenario::Params::default().drone_radius,
        }
    }
}

impl MapConfig {
    /// The map of a scenario: 1 m cells, 5 cm grain, the readings' error as pad.
    pub fn from_scenario(s: &Scenario) -> Self {
        let sr = s.lidar.noise_std.max(0.0);
        let sp = s.plant.state_noise_std.max(0.0);
        let pad = (3.0 * (sr * sr + 2.0 * sp * sp).sqrt()).max(0.02);
        Self {
            cell: 1.0,
            grain: 0.02,
            pad,
            depth: 3,
            known_tolerance: pad + 0.05,
            drone_radius: s.params.drone_radius,
        }
    }
}

/// The map in `summary.json` (`on_unknown = "replan"`).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapSummary {
    /// Readings kept at the end of the run (one per 2 cm grain, known obstacles left out).
    pub readings: usize,
    /// Map cells with readings: the obstacles the map gives the planner, one per cell (more
    /// where a cell's ellipse would touch the chain).
    pub cells: usize,
    /// Replans after the obstacle check fired, over the run.
    pub replans: u32,
}

/// The chain a map's obstacles must keep clear of.
#[derive(Clone, Copy, Debug)]
pub struct Chain<'a> {
    /// Drone positions, leader first.
    pub drones: &'a [Vec2],
    /// The ground station.
    pub ground_station: Vec2,
}

impl Chain<'_> {
    /// The least distance from `p` to a drone, a tether or the GS, less the vehicles' radius
    /// for the drones and the GS (the tethers are lines).
    fn clearance(&self, p: Vec2, radius: f64) -> f64 {
        let mut best = (p - self.ground_station).norm() - radius;
        for (i, &d) in self.drones.iter().enumerate() {
            best = best.min((p - d).norm() - radius);
            let next = self
                .drones
                .get(i + 1)
                .copied()
                .unwrap_or(self.ground_station);
            best = best.min(point_segment_distance(p, d, next));
        }
        best
    }

    /// Whether ellipse `e` covers a drone's or the GS's disc, or meets a tether.
    fn touched_by(&self, e: &Ellipse, radius: f64) -> bool {
        let gs = self.ground_station;
        if e.signed_distance(gs) < radius {
            return true;
        }
        self.drones.iter().enumerate().any(|(i, &d)| {
            let next = self.drones.get(i + 1).copied().unwrap_or(gs);
            e.signed_distance(d) < radius || e.segment_intersects(d, next)
        })
    }
}

/// The readings seen so far, binned by cell.
#[derive(Clone, Debug)]
pub struct SeenMap {
    cfg: MapConfig,
    known: Vec<Ellipse>,
    cells: BTreeMap<(i64, i64), Vec<Vec2>>,
    /// Every grain a reading fell in, kept or not (membership only; a fast hash, as every
    /// reading of every tick looks its grain up).
    judged: FxHashSet<(i64, i64)>,
}

impl SeenMap {
    /// An empty map that leaves out readings on the `known` obstacles.
    pub fn new(cfg: MapConfig, known: Vec<Ellipse>) -> Self {
        Self {
            cfg,
            known,
            cells: BTreeMap::new(),
            judged: FxHashSet::default(),
        }
    }

    /// The empty map of a scenario (its known obstacles left out).
    pub fn from_scenario(s: &Scenario) -> Self {
        let known = s
            .obstacles
            .iter()
            .filter(|o| o.known)
            .map(|o| o.ellipse)
            .collect();
        Self::new(MapConfig::from_scenario(s), known)
    }

    /// Adds the readings of one tick; returns how many were new (not on a known obstacle, not
    /// within a grain of one kept before).
    pub fn add(&mut self, hits: &[Vec2]) -> usize {
        let mut added = 0;
        for &h in hits {
            if !(h.x.is_finite() && h.y.is_finite()) {
                continue;
            }
            // Each grain is judged once: a reading in a grain seen before (kept, or on a known
            // obstacle) adds nothing, and most readings of a tick are such repeats.
            let g = self.cfg.grain;
            let grain = ((h.x / g).floor() as i64, (h.y / g).floor() as i64);
            if !self.judged.insert(grain) {
                continue;
            }
            let tol = self.cfg.known_tolerance;
            let on_known = |e: &Ellipse| {
                (h - e.center()).norm() <= e.bounding_radius() + tol && e.signed_distance(h) <= tol
            };
            if self.known.iter().any(on_known) {
                continue;
            }
            let c = self.cfg.cell;
            let key = ((h.x / c).floor() as i64, (h.y / c).floor() as i64);
            self.cells.entry(key).or_default().push(h);
            added += 1;
        }
        added
    }

    /// m, what the covers keep round each reading kept: [`MapConfig::pad`] and the diagonal of
    /// a grain, within which a reading left out lies of one kept.
    pub fn pad(&self) -> f64 {
        self.cfg.pad + std::f64::consts::SQRT_2 * self.cfg.grain
    }

    /// Cells with readings: one mapped obstacle each where none touches the chain.
    pub fn cells(&self) -> usize {
        self.cells.len()
    }

    /// Readings kept.
    pub fn len(&self) -> usize {
        self.cells.values().map(Vec::len).sum()
    }

    /// No reading kept.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Every reading kept, cell by cell.
    pub fn points(&self) -> impl Iterator<Item = &Vec2> {
        self.cells.values().flatten()
    }

    /// The mapped obstacles: one ellipse per cell (more where a cell's would touch `chain`),
    /// every reading kept inside one, none touching `chain`.
    pub fn obstacles(&self, chain: &Chain<'_>) -> Vec<Ellipse> {
        let mut out = Vec::new();
        for pts in self.cells.values() {
            self.cover_into(pts, chain, self.cfg.depth, &mut out);
        }
        out
    }

    /// At most `max` of [`SeenMap::obstacles`], the nearest to `focus` (the leader and its
    /// target) first, in a deterministic order.
    pub fn obstacles_near(&self, chain: &Chain<'_>, focus: &[Vec2], max: usize) -> Vec<Ellipse> {
        let mut all: Vec<(f64, Ellipse)> = self
            .obstacles(chain)
            .into_iter()
            .map(|e| {
                let d = focus
                    .iter()
                    .map(|&f| (f - e.center()).norm() - e.bounding_radius())
                    .fold(f64::INFINITY, f64::min);
                (d, e)
            })
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0));
        all.into_iter().take(max).map(|(_, e)| e).collect()
    }

    fn cover_into(&self, pts: &[Vec2], chain: &Chain<'_>, depth: usize, out: &mut Vec<Ellipse>) {
        if pts.is_empty() {
            return;
        }
        let r = self.cfg.drone_radius;
        let pad = self.pad();
        let e = cover(pts, pad);
        if !chain.touched_by(&e, r) {
            out.push(e);
            return;
        }
        if depth == 0 || pts.len() == 1 {
            // A disc per reading, no wider than the reading's distance to the chain.
            for &p in pts {
                let room = chain.clearance(p, r);
                let radius = pad.min(0.5 * room);
                if radius > 1e-6 {
                    out.push(Ellipse::new(p, radius, radius, 0.0));
                }
            }
            return;
        }
        let (lo, hi) = bounds(pts);
        let mid = 0.5 * (lo + hi);
        let mut quads: [Vec<Vec2>; 4] = Default::default();
        for &p in pts {
            let q = usize::from(p.x > mid.x) + 2 * usize::from(p.y > mid.y);
            quads[q].push(p);
        }
        if quads.iter().filter(|q| !q.is_empty()).count() == 1 {
            // All on one side of both midlines cannot happen for two distinct points, but a
            // degenerate split must not recurse for ever.
            self.cover_into(pts, chain, 0, out);
            return;
        }
        for q in &quads {
            self.cover_into(q, chain, depth - 1, out);
        }
    }
}

/// An ellipse as `[cx, cy, a, b, angle]`, the form requests and records carry.
pub fn ellipse_row(e: &Ellipse) -> [f64; 5] {
    let c = e.center();
    let (a, b) = e.semi_axes();
    [c.x, c.y, a, b, e.angle()]
}

/// The ellipse of a row of [`ellipse_row`]; `None` unless every value is finite and both
/// semi-axes are positive.
pub fn row_ellipse(r: &[f64; 5]) -> Option<Ellipse> {
    let ok = r.iter().all(|v| v.is_finite()) && r[2] > 0.0 && r[3] > 0.0;
    ok.then(|| Ellipse::new(Vec2::new(r[0], r[1]), r[2], r[3], r[4]))
}

/// The axis-aligned bounds of `pts`.
fn bounds(pts: &[Vec2]) -> (Vec2, Vec2) {
    let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = -lo;
    for p in pts {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    (lo, hi)
}

/// An ellipse covering every point of `pts` with `pad` to spare on every side: the bounding box
/// of the points in their principal axes, widened by `pad`, circumscribed.
pub fn cover(pts: &[Vec2], pad: f64) -> Ellipse {
    let n = pts.len().max(1) as f64;
    let mean = pts.iter().fold(Vec2::zeros(), |a, p| a + p) / n;
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for p in pts {
        let d = p - mean;
        sxx += d.x * d.x;
        syy += d.y * d.y;
        sxy += d.x * d.y;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (c, s) = (angle.cos(), angle.sin());
    let (e1, e2) = (Vec2::new(c, s), Vec2::new(-s, c));
    let (mut ulo, mut uhi, mut vlo, mut vhi) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for p in pts {
        let (u, v) = (e1.dot(p), e2.dot(p));
        ulo = ulo.min(u);
        uhi = uhi.max(u);
        vlo = vlo.min(v);
        vhi = vhi.max(v);
    }
    let center = e1 * (0.5 * (ulo + uhi)) + e2 * (0.5 * (vlo + vhi));
    // The box [-hu, hu] x [-hv, hv] lies in the ellipse of semi-axes sqrt 2 (hu, hv); a hair
    // more keeps the corners inside against rounding.
    let k = std::f64::consts::SQRT_2 * (1.0 + 1e-9);
    let a = k * (0.5 * (uhi - ulo) + pad);
    let b = k * (0.5 * (vhi - vlo) + pad);
    Ellipse::new(center, a.max(1e-6), b.max(1e-6), angle)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lidar::Lidar;
    use crate::scenario::LidarParams;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cfg() -> MapConfig {
        MapConfig {
            cell: 1.0,
            grain: 0.05,
            pad: 0.03,
            depth: 3,
            known_tolerance: 0.08,
            drone_radius: 0.2,
        }
    }

    #[test]
    fn a_cover_holds_every_point_with_its_pad() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let n = rng.random_range(1..30);
            let c = Vec2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
            let pts: Vec<Vec2> = (0..n)
                .map(|_| c + Vec2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.1..0.1)))
                .collect();
            let e = cover(&pts, 0.03);
            for p in &pts {
                assert!(e.signed_distance(*p) <= -0.03 + 1e-9, "{p} in {e:?}");
            }
        }
    }

    /// Random worlds of ellipses, none known; LiDARs at random free positions; every reading
    /// that hit lies in a mapped obstacle, and no mapped obstacle touches the chain.
    #[test]
    fn every_reading_seen_is_inside_a_mapped_obstacle_and_none_touches_the_chain() {
        let mut rng = ChaCha8Rng::seed_from_u64(18);
        for world in 0..25u64 {
            let obstacles: Vec<Ellipse> = (0..rng.random_range(2..8))
                .map(|_| {
                    Ellipse::new(
                        Vec2::new(rng.random_range(-12.0..12.0), rng.random_range(-12.0..12.0)),
                        rng.random_range(0.3..3.0),
                        rng.random_range(0.3..3.0),
                        rng.random_range(0.0..std::f64::consts::PI),
                    )
                })
                .collect();
            // A chain clear of every obstacle, drones and tethers (the stack keeps it so).
            let free = |p: Vec2, last: Option<Vec2>| {
                obstacles.iter().all(|e| {
                    e.signed_distance(p) > 0.5
                        && last.is_none_or(|q| e.segment_distance(p, q) > 0.3)
                })
            };
            let mut chain: Vec<Vec2> = Vec::new();
            while chain.len() < 4 {
                let p = Vec2::new(rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0));
                if free(p, chain.last().copied()) {
                    chain.push(p);
                }
            }
            let gs = chain.pop().expect("four points");
            let lidar = Lidar::new(&LidarParams {
                noise_std: 0.02,
                seed: world,
                ..LidarParams::default()
            });
            let mut map = SeenMap::new(cfg(), Vec::new());
            let mut seen = Vec::new();
            for (k, &at) in chain.iter().chain(std::iter::once(&gs)).enumerate() {
                let scan = lidar.scan(at, &obstacles, world, k);
                let hits: Vec<Vec2> = (0..scan.len())
                    .filter(|&i| !scan.is_max(i))
                    .map(|i| scan.point(i))
                    .collect();
                map.add(&hits);
                seen.extend(hits);
            }
            let c = Chain {
                drones: &chain,
                ground_station: gs,
            };
            let mapped = map.obstacles(&c);
            for h in &seen {
                assert!(
                    mapped.iter().any(|e| e.contains(*h)),
                    "world {world}: reading {h} not mapped"
                );
            }
            for e in &mapped {
                assert!(
                    !c.touched_by(e, 0.2),
                    "world {world}: {e:?} touches the chain"
                );
            }
        }
    }

    #[test]
    fn readings_on_a_known_obstacle_are_not_mapped() {
        let known = Ellipse::new(Vec2::new(3.0, 0.0), 1.0, 1.0, 0.0);
        let mut map = SeenMap::new(cfg(), vec![known]);
        assert_eq!(map.add(&[Vec2::new(2.0, 0.0), Vec2::new(2.0, 0.03)]), 0);
        assert_eq!(map.add(&[Vec2::new(0.0, 5.0), Vec2::new(0.01, 5.0)]), 1);
        assert_eq!(map.len(), 1);
    }

    #[test]
    fn a_cell_over_a_tether_is_split_until_it_is_clear() {
        // An L of readings round a corner, with a tether cutting the L's hull but not the L.
        let mut pts = Vec::new();
        for k in 0..10 {
            pts.push(Vec2::new(0.05 + 0.09 * k as f64, 0.05));
            pts.push(Vec2::new(0.05, 0.05 + 0.09 * k as f64));
        }
        let drones = [Vec2::new(0.6, 0.6), Vec2::new(3.0, 3.0)];
        let c = Chain {
            drones: &drones,
            ground_station: Vec2::new(5.0, 5.0),
        };
        let mut map = SeenMap::new(cfg(), Vec::new());
        map.add(&pts);
        let one = cover(&pts, 0.03);
        assert!(c.touched_by(&one, 0.2), "the single cover must touch");
        let mapped = map.obstacles(&c);
        assert!(mapped.len() > 1);
        for p in &pts {
            assert!(mapped.iter().any(|e| e.contains(*p)));
        }
        for e in &mapped {
            assert!(!c.touched_by(e, 0.2));
        }
    }
}
