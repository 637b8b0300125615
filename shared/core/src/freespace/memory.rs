//! Hits remembered over a few ticks for a LiDAR that drops beams (`[lidar] dropout > 0`).
//!
//! A dropped beam reads `R_L`, as a beam that hit nothing: one tick's scans then hold no trace
//! of an obstacle whose every beam dropped, and the free space grows into it. With 90 beams an
//! unknown ellipse 1 m across, 4.5 m from a drone, is hit by two beams; both dropped (and the
//! ground station's third) in `sweep-s29842-d5-0002-tethered` flown with `[lidar] rays = 90`,
//! and the pair's polygon overlapped it by 0.81 m^2 (tick 735). At the default 360 beams the
//! same happens to an obstacle narrower than a few beams: a known ellipse 0.2 m across, 4.2 m
//! from drone 8 and hit by two beams, both dropped at tick 379 of a generated tethered world with
//! small obstacles added, and pair 8's polygon overlapped it by 0.025 m^2.
//!
//! The world is static, so a hit of an earlier scan of the same sensor is an obstacle point
//! still: a beam of the current scan that read nothing takes the nearest remembered hit within
//! its wedge (`+-` half a beam step about its direction) and within `R_L` as its reading. A
//! beam that hit something keeps its reading. Only nearer readings are added, so every polygon
//! keeps its clearance from every reading of the raw scans too. Every hit is remembered for
//! [`REMEMBERED_TICKS`] scans, and the hits of **narrow runs** (at most [`NARROW_BEAMS`] beams
//! in a row on one surface, [`narrow_hits`]: the obstacles that vanish when their few beams
//! drop) for [`NARROW_REMEMBERED_TICKS`]. Which dropped beams take one:
//!
//! - where the beams are so sparse that one dropped beam opens a gap wider than a drone
//!   ([`one_drop_opens_a_gap`]; 90 or 180 beams at 8 m), every dropped beam;
//! - at denser beams, a dropped beam whose remembered hit is nearer than both neighbouring
//!   beams' readings by more than the clearance margin ([`filled`]'s `nearer_by`). Elsewhere
//!   the neighbours' readings already keep the polygon off the surface the beam missed: a
//!   dropped beam inside a wide obstacle's silhouette leaves a gap narrower than a drone. What
//!   the rule catches is the obstacle whose few beams all dropped (its neighbours read
//!   nothing) and the nearest beam of a surface seen at a grazing angle: a thin wall 0.16 m
//!   across, seen end-on from 6.8 m by four beams of the default 360, lost its nearest beam,
//!   and the polygon reached over its tip.
//!
//! Taking every remembered hit at dense beams, as at sparse ones, costs the polygons up to half
//! a beam step near every obstacle's silhouette (a remembered hit off the beam that takes it):
//! that made a taut sixteen-drone chain's FHOCP infeasible on 128 of 401 ticks instead of 67 at
//! 360 beams. Without dropouts nothing is remembered and the estimator sees the raw scans (the
//! thesis's setting).

use super::{Estimator, FreeSpaceParams, PairPolygon};
use crate::Vec2;
use crate::lidar::Scan;
use std::collections::VecDeque;
use std::f64::consts::TAU;

/// Scans per sensor whose every hit is remembered: all the beams of an obstacle dropping on
/// each of them is a chance of `dropout^(hits x REMEMBERED_TICKS)`.
pub const REMEMBERED_TICKS: usize = 3;

/// A run of at most this many beams in a row on one surface is narrow: its hits are
/// remembered longer ([`narrow_hits`], [`NARROW_REMEMBERED_TICKS`]). An obstacle hit by `n` beams vanishes
/// from a scan with the chance `dropout^n`: 1.3e-4 for three beams at the tethered twins' 5 %,
/// against 6e-6 for four.
pub const NARROW_BEAMS: usize = 3;

/// Beams in a row that may read nothing inside one surface's run ([`narrow_hits`]): two
/// neighbouring dropped beams at 5 % dropouts are a chance of 2.5e-3 per pair of beams.
pub const BRIDGED_BEAMS: usize = 2;

/// Scans per sensor whose narrow runs are remembered: one beam on an obstacle dropping on
/// each of them is a chance of `0.05^8 = 4e-11` at 5 % dropouts.
pub const NARROW_REMEMBERED_TICKS: usize = 8;

/// Whether the estimator of scenario `s` remembers hits: its LiDAR drops beams (see the
/// module's comment).
pub fn remembers(s: &crate::scenario::Scenario) -> bool {
    s.lidar.dropout > 0.0
}

/// Whether one dropped beam opens a gap wider than a drone at the range, `2 (2 pi / rays) R_L
/// >= 2 drone_radius` (the free space is obstacle-free when the beams are closer than that:
/// docs/freespace.md), so that every dropped beam takes a remembered hit. With the default 360
/// beams, 8 m and 0.25 m that is 0.28 m against 0.5 m: no; with 90 or 180 beams, yes.
pub fn one_drop_opens_a_gap(s: &crate::scenario::Scenario) -> bool {
    let rays = s.lidar.rays.max(1) as f64;
    (TAU / rays) * s.lidar.range >= s.params.drone_radius
}

/// The hits of one scan that are remembered.
#[derive(Default)]
struct Remembered {
    /// Every hit.
    all: Vec<Vec2>,
    /// The hits of the narrow runs.
    narrow: Vec<Vec2>,
}

/// An estimator fed each sensor's scan with the dropped beams filled from the hits of its
/// latest scans (see the module's comment).
pub struct Remembering {
    inner: Box<dyn Estimator>,
    /// Every dropped beam takes a remembered hit, not only one nearer than its neighbours'
    /// readings ([`one_drop_opens_a_gap`]).
    every_dropped: bool,
    /// Hits nearer each other than this are on one surface ([`narrow_hits`]).
    join: f64,
    /// Per drone (`i` for drone `i + 1`), the hits of its latest scans, newest last.
    hits: Vec<VecDeque<Remembered>>,
    /// The same for the ground station's LiDAR.
    gs_hits: VecDeque<Remembered>,
    drones: Vec<Scan>,
    gs: Option<Scan>,
    /// The remembered points in force for one sensor (scratch): every hit, and the narrow
    /// runs'.
    wide: Vec<Vec2>,
    narrow: Vec<Vec2>,
}

impl Remembering {
    /// `inner` fed remembered hits (the narrow runs' are hits nearer each other than `join`):
    /// into every dropped beam if `every_dropped`, else only where nearer than the beam's
    /// neighbours by more than `inner`'s clearance margin.
    pub fn new(inner: Box<dyn Estimator>, every_dropped: bool, join: f64) -> Self {
        Self {
            inner,
            every_dropped,
            join,
            hits: Vec::new(),
            gs_hits: VecDeque::new(),
            drones: Vec::new(),
            gs: None,
            wide: Vec::new(),
            narrow: Vec::new(),
        }
    }

    /// The estimator scenario `s` flies with `inner`: see [`one_drop_opens_a_gap`]; two hits
    /// are on one surface when a drone cannot pass between them (`2 drone_radius`).
    pub fn for_scenario(inner: Box<dyn Estimator>, s: &crate::scenario::Scenario) -> Self {
        Self::new(inner, one_drop_opens_a_gap(s), 2.0 * s.params.drone_radius)
    }
}

/// The points of `remembered` in force now: into `wide`, every hit of the newest
/// [`REMEMBERED_TICKS`] scans; into `narrow`, the narrow runs' of all of them.
fn in_force(remembered: &VecDeque<Remembered>, wide: &mut Vec<Vec2>, narrow: &mut Vec<Vec2>) {
    wide.clear();
    narrow.clear();
    for (age, r) in remembered.iter().rev().enumerate() {
        if age < REMEMBERED_TICKS {
            wide.extend_from_slice(&r.all);
        }
        narrow.extend_from_slice(&r.narrow);
    }
}

/// The hits of `scan` in narrow runs: hits on one surface spanning at most [`NARROW_BEAMS`]
/// beams. Two hits `k` beams apart are on one surface when at most [`BRIDGED_BEAMS`] beams
/// between them read nothing and they lie within `k join` of each other: a dropped beam does
/// not cut a wide obstacle's run into narrow ones. A run may wrap past beam 0; a scan whose
/// hits all lie on one surface round the sensor has no narrow run.
pub fn narrow_hits(scan: &Scan, join: f64) -> Vec<Vec2> {
    let n = scan.len();
    let hits: Vec<(usize, Vec2)> = (0..n)
        .filter(|&i| !scan.is_max(i))
        .map(|i| (i, scan.point(i)))
        .filter(|(_, p)| p.x.is_finite() && p.y.is_finite())
        .collect();
    let m = hits.len();
    // Whether hit `k` and the next hit (round the scan) are on one surface.
    let linked = |k: usize| {
        let (i, p) = hits[k];
        let (i2, p2) = hits[(k + 1) % m];
        let gap = (i2 + n - i) % n;
        let gap = if gap == 0 { n } else { gap };
        gap <= 1 + BRIDGED_BEAMS && (p - p2).norm() <= gap as f64 * join
    };
    // Start just after a break, so that no run is cut in two by the wrap.
    let Some(start) = (0..m).find(|&k| !linked(k)).map(|k| (k + 1) % m) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut first = start;
    for step in 0..m {
        let k = (start + step) % m;
        if !linked(k) {
            let span = (hits[k].0 + n - hits[first].0) % n + 1;
            if span <= NARROW_BEAMS {
                let len = (k + m - first) % m + 1;
                out.extend((0..len).map(|t| hits[(first + t) % m].1));
            }
            first = (k + 1) % m;
        }
    }
    out
}

/// `scan` with every beam that read nothing given the nearest remembered hit in its wedge
/// within `R_L` (of `wide` or `narrow`), written into `out`. With `nearer_by = None`, every
/// such beam takes one. With `Some(t)`, a beam takes a hit nearer than both neighbouring beams'
/// raw readings by more than `t`, and a hit of `wide` only beside a neighbour that hit: where
/// both neighbours read nothing too, only a narrow run's hit (an obstacle that can hide between
/// two beams) is taken, not one on the silhouette of a wide obstacle that the sensor's motion or
/// its position error moved by a beam or two.
pub fn filled(scan: &Scan, wide: &[Vec2], narrow: &[Vec2], nearer_by: Option<f64>, out: &mut Scan) {
    out.origin = scan.origin;
    out.range_max = scan.range_max;
    out.ranges.clear();
    out.ranges.extend_from_slice(&scan.ranges);
    let n = scan.len();
    if n == 0 {
        return;
    }
    let per_rad = n as f64 / TAU;
    let lists = [(wide, false), (narrow, true)];
    for (p, is_narrow) in lists
        .iter()
        .flat_map(|(l, k)| l.iter().map(move |p| (p, *k)))
    {
        let d = p - scan.origin;
        let r = d.norm();
        if r.is_nan() || r >= scan.range_max || r <= 0.0 {
            continue;
        }
        let j = ((d.y.atan2(d.x) * per_rad).round() as i64).rem_euclid(n as i64) as usize;
        if !scan.is_max(j) || r >= out.ranges[j] {
            continue;
        }
        if let Some(t) = nearer_by {
            let beside = scan.ranges[(j + n - 1) % n].min(scan.ranges[(j + 1) % n]);
            if r >= beside - t || (!is_narrow && beside >= scan.range_max) {
                continue;
            }
        }
        out.ranges[j] = r;
    }
}

/// A scan buffer to fill.
fn empty_scan() -> Scan {
    Scan {
        origin: Vec2::zeros(),
        ranges: Vec::new(),
        range_max: 0.0,
    }
}

/// The hits of `scan` as world points.
fn hits_of(scan: &Scan) -> Vec<Vec2> {
    (0..scan.len())
        .filter(|&i| !scan.is_max(i))
        .map(|i| scan.point(i))
        .filter(|p| p.x.is_finite() && p.y.is_finite())
        .collect()
}

impl Estimator for Remembering {
    fn params(&self) -> &FreeSpaceParams {
        self.inner.params()
    }

    fn prepare(&self) {
        self.inner.prepare();
    }

    fn compute(
        &mut self,
        positions: &[Vec2],
        ground_station: Vec2,
        drone_scans: &[Scan],
        gs_scan: Option<&Scan>,
        shrink: &[bool],
    ) -> Vec<PairPolygon> {
        if self.hits.len() < drone_scans.len() {
            self.hits.resize_with(drone_scans.len(), VecDeque::new);
        }
        self.drones.resize_with(drone_scans.len(), empty_scan);
        let nearer_by = (!self.every_dropped).then_some(self.inner.params().clearance_margin);
        for (i, s) in drone_scans.iter().enumerate() {
            in_force(&self.hits[i], &mut self.wide, &mut self.narrow);
            filled(s, &self.wide, &self.narrow, nearer_by, &mut self.drones[i]);
        }
        let gs = gs_scan.map(|s| {
            let mut out = self.gs.take().unwrap_or_else(empty_scan);
            in_force(&self.gs_hits, &mut self.wide, &mut self.narrow);
            filled(s, &self.wide, &self.narrow, nearer_by, &mut out);
            out
        });
        let out = self
            .inner
            .compute(positions, ground_station, &self.drones, gs.as_ref(), shrink);
        self.gs = gs;
        // Remember the raw hits only: a filled reading is not seen again by itself.
        let join = self.join;
        let remember = |slot: &mut VecDeque<Remembered>, s: &Scan| {
            if slot.len() == NARROW_REMEMBERED_TICKS.max(REMEMBERED_TICKS) {
                slot.pop_front();
            }
            slot.push_back(Remembered {
                all: hits_of(s),
                narrow: narrow_hits(s, join),
            });
        };
        for (i, s) in drone_scans.iter().enumerate() {
            remember(&mut self.hits[i], s);
        }
        if let Some(s) = gs_scan {
            remember(&mut self.gs_hits, s);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::freespace::{FreeSpace, polygon_ellipse_overlap_area};
    use crate::geometry::Ellipse;
    use crate::lidar::Lidar;
    use crate::scenario::{LidarParams, Params};

    /// An obstacle seen on one tick and every beam on it dropped the next: the plain stage's
    /// polygon grows into it, the remembering stage's does not.
    #[test]
    fn an_obstacle_whose_beams_all_drop_stays_out_of_the_polygon() {
        let lp = LidarParams {
            rays: 90,
            ..LidarParams::default()
        };
        let lidar = Lidar::new(&lp);
        let world = [Ellipse::new(Vec2::new(2.0, 2.2), 0.5, 0.5, 0.0)];
        let pos = [Vec2::new(0.0, 0.0), Vec2::new(4.0, 0.0)];
        let gs = Vec2::new(4.0, -5.0);
        let seen: Vec<Scan> = pos
            .iter()
            .enumerate()
            .map(|(i, p)| lidar.scan(*p, &world, 0, i + 1))
            .collect();
        let dropped: Vec<Scan> = seen
            .iter()
            .map(|s| Scan {
                ranges: vec![s.range_max; s.len()],
                ..s.clone()
            })
            .collect();
        assert!(seen.iter().all(|s| (0..s.len()).any(|i| !s.is_max(i))));
        let overlap = |est: &mut dyn Estimator, scans: &[Scan]| {
            let out = est.compute(&pos, gs, scans, None, &[false; 2]);
            polygon_ellipse_overlap_area(&out[0].polygon.vertices, &world[0])
        };
        let mut plain = FreeSpace::new(&Params::default(), &lp);
        assert!(overlap(&mut plain, &seen) <= 1e-12);
        assert!(
            overlap(&mut plain, &dropped) > 0.1,
            "the test needs the polygon to grow"
        );
        let inner = Box::new(FreeSpace::new(&Params::default(), &lp));
        let mut remembering = Remembering::new(inner, true, 0.5);
        assert!(overlap(&mut remembering, &seen) <= 1e-12);
        for _ in 0..REMEMBERED_TICKS {
            assert!(overlap(&mut remembering, &dropped) <= 1e-12);
        }
        // The memory is of raw hits: after REMEMBERED_TICKS dropped scans it is empty (the
        // obstacle spans more than NARROW_BEAMS beams from both drones).
        assert!(overlap(&mut remembering, &dropped) > 0.1);
    }

    /// At the default 360 beams an obstacle a few beams wide vanishes when its beams drop;
    /// its hits are remembered for NARROW_REMEMBERED_TICKS scans, and only its.
    #[test]
    fn a_small_obstacle_whose_few_beams_drop_stays_out_at_360_beams() {
        let lp = LidarParams::default();
        assert_eq!(lp.rays, 360);
        let lidar = Lidar::new(&lp);
        let small = Ellipse::new(Vec2::new(2.0, 2.8), 0.08, 0.08, 0.0);
        let wide = Ellipse::new(Vec2::new(2.0, -3.5), 1.5, 0.5, 0.0);
        let world = [small, wide];
        let pos = [Vec2::new(0.0, 0.0), Vec2::new(4.0, 0.0)];
        let gs = Vec2::new(4.0, -5.0);
        let seen: Vec<Scan> = pos
            .iter()
            .enumerate()
            .map(|(i, p)| lidar.scan(*p, &world, 0, i + 1))
            .collect();
        // Both drones see the small obstacle with 2 or 3 beams, the wide one with more.
        for s in &seen {
            let on = |e: &Ellipse| {
                (0..s.len())
                    .filter(|&i| !s.is_max(i) && e.signed_distance(s.point(i)).abs() < 1e-6)
                    .count()
            };
            assert!((1..=NARROW_BEAMS).contains(&on(&small)), "{}", on(&small));
            assert!(on(&wide) > NARROW_BEAMS);
        }
        // Every beam on the small obstacle dropped; the wide one still seen.
        let dropped: Vec<Scan> = seen
            .iter()
            .map(|s| {
                let mut d = s.clone();
                for i in 0..d.len() {
                    if small.signed_distance(s.point(i)).abs() < 1e-6 {
                        d.ranges[i] = d.range_max;
                    }
                }
                d
            })
            .collect();
        let overlap = |est: &mut dyn Estimator, scans: &[Scan]| {
            let out = est.compute(&pos, gs, scans, None, &[false; 2]);
            polygon_ellipse_overlap_area(&out[0].polygon.vertices, &small)
        };
        let mut plain = FreeSpace::new(&Params::default(), &lp);
        assert!(overlap(&mut plain, &seen) <= 1e-12);
        assert!(
            overlap(&mut plain, &dropped) > 1e-3,
            "the test needs the polygon to grow over the small obstacle"
        );
        let inner = Box::new(FreeSpace::new(&Params::default(), &lp));
        let mut remembering = Remembering::new(inner, false, 0.5);
        // Seen once, the small obstacle is remembered for NARROW_REMEMBERED_TICKS scans.
        assert!(overlap(&mut remembering, &seen) <= 1e-12);
        for _ in 0..NARROW_REMEMBERED_TICKS {
            assert!(overlap(&mut remembering, &dropped) <= 1e-12);
        }
        assert!(overlap(&mut remembering, &dropped) > 1e-3);
        // The wide obstacle's hits are not remembered at 360 beams: its polygon is the
        // plain stage's once the narrow memory is empty.
        let mut plain = FreeSpace::new(&Params::default(), &lp);
        let a = plain.compute(&pos, gs, &dropped, None, &[false; 2]);
        let b = remembering.compute(&pos, gs, &dropped, None, &[false; 2]);
        assert_eq!(a[0].polygon.vertices, b[0].polygon.vertices);
    }

    /// Narrow runs: hits on one surface spanning at most NARROW_BEAMS beams; a jump in range
    /// or more than BRIDGED_BEAMS beams that read nothing end a run; runs wrap past beam 0.
    #[test]
    fn narrow_runs_are_short_runs_of_hits_on_one_surface() {
        let n = 360;
        let mut r = vec![8.0; n];
        // Beams 10-11: a run of 2 at 3 m (narrow).
        r[10] = 3.0;
        r[11] = 3.0;
        // Beams 20-23: a run of 4 (not narrow).
        for x in &mut r[20..24] {
            *x = 3.0;
        }
        // Beams 30-33 at 3 m, but 32-33 jump to 6 m: two runs of 2 (both narrow).
        for x in &mut r[30..32] {
            *x = 3.0;
        }
        for x in &mut r[32..34] {
            *x = 6.0;
        }
        // Beams 358, 359, 0: a run of 3 across the wrap (narrow).
        r[358] = 4.0;
        r[359] = 4.0;
        r[0] = 4.0;
        // Beams 40, 41, 43, 46, 47: one surface with dropped beams inside (not narrow).
        for i in [40, 41, 43, 46, 47] {
            r[i] = 3.0;
        }
        // Beams 60 and 64: three beams between them read nothing (two narrow runs).
        r[60] = 3.0;
        r[64] = 3.0;
        let s = scan(Vec2::new(1.0, 2.0), r);
        let got = narrow_hits(&s, 0.5);
        let mut want: Vec<Vec2> = [10, 11, 30, 31, 32, 33, 358, 359, 0, 60, 64]
            .iter()
            .map(|&i| s.point(i))
            .collect();
        let key = |p: &Vec2| (p.x.to_bits(), p.y.to_bits());
        let mut got_sorted = got.clone();
        got_sorted.sort_by_key(key);
        want.sort_by_key(key);
        assert_eq!(got_sorted, want);
        // A scan that hits one surface all round has no narrow run; one without hits neither.
        assert!(narrow_hits(&scan(Vec2::zeros(), vec![3.0; n]), 0.5).is_empty());
        assert!(narrow_hits(&scan(Vec2::zeros(), vec![8.0; n]), 0.5).is_empty());
    }

    fn scan(origin: Vec2, ranges: Vec<f64>) -> Scan {
        Scan {
            origin,
            ranges,
            range_max: 8.0,
        }
    }

    #[test]
    fn hits_are_remembered_with_dropouts_and_fill_every_dropped_beam_where_one_opens_a_gap() {
        let text =
            "name = \"m\"\n[chain]\ninitial = [[1.0, 0.0]]\n[mission]\ntargets = [[2.0, 0.0]]\n";
        let Ok(mut s) = crate::scenario::Scenario::from_toml_str(text, "m.toml") else {
            panic!("the scenario does not parse");
        };
        assert!(!remembers(&s));
        assert!(!one_drop_opens_a_gap(&s), "360 beams: 0.28 m against 0.5 m");
        s.lidar.dropout = 0.05;
        assert!(remembers(&s), "at any density");
        s.lidar.rays = 180;
        assert!(one_drop_opens_a_gap(&s), "180 beams: 0.56 m");
        s.lidar.dropout = 0.0;
        assert!(!remembers(&s));
    }

    /// A dropped beam takes a remembered hit in its wedge; a beam that hit keeps its
    /// reading; hits beyond the range or outside every dropped beam's wedge change nothing.
    #[test]
    fn a_dropped_beam_takes_the_nearest_remembered_hit_in_its_wedge() {
        // Four beams: 0 (+x), 1 (+y), 2 (-x), 3 (-y).
        let now = scan(Vec2::zeros(), vec![8.0, 3.0, 8.0, 8.0]);
        let mem = [
            Vec2::new(4.0, 0.5),  // in beam 0's wedge, at 4.03 m
            Vec2::new(5.0, -0.2), // also beam 0's, farther
            Vec2::new(0.1, 2.0),  // beam 1's: it hit, kept at 3
            Vec2::new(-9.0, 0.0), // beyond the range
            Vec2::new(0.3, -6.0), // beam 3's, at 6.01 m
        ];
        let mut out = scan(Vec2::zeros(), Vec::new());
        filled(&now, &mem, &[], None, &mut out);
        assert!((out.ranges[0] - Vec2::new(4.0, 0.5).norm()).abs() < 1e-12);
        assert_eq!(out.ranges[1], 3.0);
        assert_eq!(out.ranges[2], 8.0);
        assert!((out.ranges[3] - Vec2::new(0.3, -6.0).norm()).abs() < 1e-12);
        // Dense beams: only a hit nearer than both neighbours' readings by more than 0.1 m.
        // Beam 0's neighbours read 3 (beam 1) and 8 (beam 3): 4.03 is not nearer than 3.
        filled(&now, &mem, &[], Some(0.1), &mut out);
        assert_eq!(out.ranges[0], 8.0);
        // Beam 3's neighbours read 8 and 8: a wide obstacle's hit is not taken there, a
        // narrow run's is.
        assert_eq!(out.ranges[3], 8.0);
        filled(&now, &[], &mem, Some(0.1), &mut out);
        assert!((out.ranges[3] - Vec2::new(0.3, -6.0).norm()).abs() < 1e-12);
        assert_eq!(
            out.ranges[0], 8.0,
            "a narrow hit is held to the neighbours too"
        );
        // Beside a neighbour that hit: a hit nearer than it by more than 0.1 m is taken.
        let grazing = scan(Vec2::zeros(), vec![8.0, 6.05, 8.0, 6.5]);
        filled(&grazing, &[Vec2::new(6.0, 0.0)], &[], Some(0.1), &mut out);
        assert_eq!(out.ranges[0], 8.0, "6.0 is not nearer than 6.05 by 0.1");
        filled(&grazing, &[Vec2::new(5.9, 0.0)], &[], Some(0.1), &mut out);
        assert_eq!(out.ranges[0], 5.9);
    }
}
