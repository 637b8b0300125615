//! Beams that read nothing filled with obstacle points that some sensor saw: its own earlier
//! hits, and other sensors' views of small obstacles.
//!
//! A beam that read nothing reads `R_L`, whether it dropped (`[lidar] dropout`) or passed an
//! obstacle narrower than the beam spacing. One tick's scans then can hold no trace of an
//! obstacle, and the free space grows into it. With 90 beams an unknown ellipse 1 m across, 4.5
//! m from a drone, is hit by two beams; both dropped (and the ground station's third) in
//! `sweep-s29842-d5-0002-tethered` flown with `[lidar] rays = 90`, and the pair's polygon
//! overlapped it by 0.81 m^2 (tick 735). At the default 360 beams the same happens to an
//! obstacle narrower than a few beams: a known ellipse 0.2 m across, 4.2 m from drone 8 and hit
//! by two beams, both dropped at tick 379 of a generated tethered world with small obstacles
//! added, and pair 8's polygon overlapped it by 0.025 m^2; and without dropouts, a post 0.1 m
//! across between two beams of a drone 6 m away, which another drone saw from 0.4 m.
//!
//! The world is static, so a hit of any sensor, now or in its last scans, is an obstacle point
//! still: a beam of the current scan that read nothing takes the nearest such point within its
//! wedge (`+-` half a beam step about its direction) and within `R_L` as its reading. A beam
//! that hit something keeps its reading. Only nearer readings are added, so every polygon keeps
//! its clearance from every reading of the raw scans too. Each sensor's **narrow runs** ([`narrow_runs`]: at most
//! [`NARROW_BEAMS`] beams in a row on one surface, or at most `drone_radius` from end to end) are
//! kept for [`NARROW_REMEMBERED_TICKS`] scans; the **small** ones (`drone_radius` from end to
//! end) are shared with every other sensor, which takes one only farther than `drone_radius`
//! from its own hits ([`filled`]); with dropouts ([`remembers`]) every hit of the sensor's own
//! is kept for [`REMEMBERED_TICKS`] scans. Which beams take one:
//!
//! - with dropouts and beams so sparse that one dropped beam opens a gap wider than a drone
//!   ([`one_drop_opens_a_gap`]; 90 or 180 beams at 8 m), every beam that read nothing;
//! - otherwise, a beam whose point is nearer than both neighbouring beams' readings by more
//!   than the clearance margin ([`filled`]'s `nearer_by`). Elsewhere the neighbours' readings
//!   already keep the polygon off the surface the beam missed: a dropped beam inside a wide
//!   obstacle's silhouette leaves a gap narrower than a drone. What the rule catches is the
//!   obstacle whose few beams all dropped or missed (its neighbours read nothing) and the
//!   nearest beam of a surface seen at a grazing angle: a thin wall 0.16 m across, seen end-on
//!   from 6.8 m by four beams of the default 360, lost its nearest beam, and the polygon reached
//!   over its tip.
//!
//! Taking every remembered hit at dense beams, as at sparse ones, costs the polygons up to half
//! a beam step near every obstacle's silhouette (a remembered hit off the beam that takes it):
//! that made a taut sixteen-drone chain's FHOCP infeasible on 128 of 401 ticks instead of 67 at
//! 360 beams. The shipped control-oriented scenarios (the thesis's) fly the raw scans' ticks:
//! none of their beams takes a point.

use super::{Estimator, FreeSpaceParams, PairPolygon};
use crate::Vec2;
use crate::lidar::Scan;
use std::collections::VecDeque;
use std::f64::consts::TAU;

/// Scans per sensor whose every hit is remembered: all the beams of an obstacle dropping on
/// each of them is a chance of `dropout^(hits x REMEMBERED_TICKS)`.
pub const REMEMBERED_TICKS: usize = 3;

/// A run of at most this many beams in a row on one surface is narrow: its hits are
/// remembered longer ([`narrow_runs`], [`NARROW_REMEMBERED_TICKS`]). An obstacle hit by `n` beams vanishes
/// from a scan with the chance `dropout^n`: 1.3e-4 for three beams at the tethered twins' 5 %,
/// against 6e-6 for four.
pub const NARROW_BEAMS: usize = 3;

/// Beams in a row that may read nothing inside one surface's run ([`narrow_runs`]): two
/// neighbouring dropped beams at 5 % dropouts are a chance of 2.5e-3 per pair of beams.
pub const BRIDGED_BEAMS: usize = 2;

/// Scans per sensor whose narrow runs are remembered: one beam on an obstacle dropping on
/// each of them is a chance of `0.05^8 = 4e-11` at 5 % dropouts.
pub const NARROW_REMEMBERED_TICKS: usize = 8;

/// Whether the estimator of scenario `s` remembers every hit of a sensor's own last scans, not
/// only its narrow runs: its LiDAR drops beams (see the module's comment).
pub fn remembers(s: &crate::scenario::Scenario) -> bool {
    s.lidar.dropout > 0.0
}

/// Whether one dropped beam opens a gap wider than a drone at the range,
/// `2 (2 pi / rays) R_L >= 2 drone_radius` (the free space is obstacle-free when the beams are closer than that:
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
    /// The hits of the narrow runs: few beams ([`Narrow::few`]), small ([`Narrow::small`]).
    narrow: Narrow,
}

/// The hits of a scan's narrow runs ([`narrow_runs`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Narrow {
    /// Of runs of at most [`NARROW_BEAMS`] beams that are not small: kept for the sensor that saw
    /// them (a far silhouette's few beams are not another sensor's business).
    pub few: Vec<Vec2>,
    /// Of runs at most `join / 2` from end to end: obstacles narrower than a drone's radius,
    /// shared with every sensor (one farther away may see them between two of its beams).
    pub small: Vec<Vec2>,
}

/// An estimator fed each sensor's scan with the beams that read nothing filled from points
/// some sensor saw: its own latest scans' and every sensor's small runs (see the module's
/// comment).
pub struct Remembering {
    inner: Box<dyn Estimator>,
    /// Every dropped beam takes a remembered hit, not only one nearer than its neighbours'
    /// readings ([`one_drop_opens_a_gap`]).
    every_dropped: bool,
    /// Hits nearer each other than this are on one surface ([`narrow_runs`]).
    join: f64,
    /// Every hit is remembered (the LiDAR drops beams), not only the narrow runs'.
    remember_all: bool,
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
    /// Every sensor's small runs, now and remembered (scratch).
    shared: Vec<Vec2>,
}

impl Remembering {
    /// `inner` fed remembered hits (the narrow runs' are hits nearer each other than `join`;
    /// every own hit too if `remember_all`): into every beam that read nothing if
    /// `every_dropped`, else only where nearer than the beam's neighbours by more than
    /// `inner`'s clearance margin.
    pub fn new(
        inner: Box<dyn Estimator>,
        every_dropped: bool,
        remember_all: bool,
        join: f64,
    ) -> Self {
        Self {
            inner,
            every_dropped,
            join,
            remember_all,
            hits: Vec::new(),
            gs_hits: VecDeque::new(),
            drones: Vec::new(),
            gs: None,
            wide: Vec::new(),
            narrow: Vec::new(),
            shared: Vec::new(),
        }
    }

    /// The estimator scenario `s` flies with `inner`: see [`one_drop_opens_a_gap`]; two hits
    /// are on one surface when a drone cannot pass between them (`2 drone_radius`).
    pub fn for_scenario(inner: Box<dyn Estimator>, s: &crate::scenario::Scenario) -> Self {
        let all = remembers(s);
        Self::new(
            inner,
            all && one_drop_opens_a_gap(s),
            all,
            2.0 * s.params.drone_radius,
        )
    }
}

/// The sensor's own points in force: into `wide`, every hit of the newest
/// [`REMEMBERED_TICKS`] scans of `remembered`; into `narrow`, the narrow runs of all of them.
fn in_force(remembered: &VecDeque<Remembered>, wide: &mut Vec<Vec2>, narrow: &mut Vec<Vec2>) {
    wide.clear();
    for r in remembered.iter().rev().take(REMEMBERED_TICKS) {
        wide.extend_from_slice(&r.all);
    }
    narrow.clear();
    for r in remembered {
        narrow.extend_from_slice(&r.narrow.few);
        narrow.extend_from_slice(&r.narrow.small);
    }
}

/// The hits of `scan` in narrow runs: hits on one surface spanning at most [`NARROW_BEAMS`]
/// beams, or at most `join / 2` from end to end (an obstacle narrower than a drone's radius,
/// which another sensor farther away may see between two of its beams). Two hits `k` beams
/// apart are on one surface when at most [`BRIDGED_BEAMS`] beams between them read nothing and
/// they lie within `k join` of each other: a dropped beam does
/// not cut a wide obstacle's run into narrow ones. A run may wrap past beam 0; a scan whose
/// hits all lie on one surface round the sensor has no narrow run. The small runs are kept apart
/// from the runs of few beams ([`Narrow`]).
pub fn narrow_runs(scan: &Scan, join: f64) -> Narrow {
    let n = scan.len();
    let mut out = Narrow::default();
    if n == 0 {
        return out;
    }
    // In polar form (beam, range): the distance of two readings `k` beams apart is
    // `sqrt(r1^2 + r2^2 - 2 r1 r2 cos(k step))`, no trigonometry per reading; one pass over the
    // beams, no division in it (the stage runs it on every scan of every tick).
    let step = TAU / n as f64;
    let mut cos_gap = [0.0; 2 + BRIDGED_BEAMS];
    for (k, c) in cos_gap.iter_mut().enumerate() {
        *c = (k as f64 * step).cos();
    }
    // Whether hits `gap` beams apart at ranges `r1`, `r2` are on one surface.
    let linked = |gap: usize, r1: f64, r2: f64| {
        if gap == 0 || gap > 1 + BRIDGED_BEAMS {
            return false;
        }
        let d2 = r1 * r1 + r2 * r2 - 2.0 * r1 * r2 * cos_gap[gap];
        let lim = gap as f64 * join;
        d2 <= lim * lim
    };
    // Runs in beam order, as (first beam, last beam, first range, last range).
    let mut runs: Vec<(usize, usize, f64, f64)> = Vec::new();
    for (i, &r) in scan.ranges.iter().enumerate() {
        if r >= scan.range_max || !r.is_finite() {
            continue;
        }
        match runs.last_mut() {
            Some(run) if linked(i - run.1, run.3, r) => {
                run.1 = i;
                run.3 = r;
            }
            _ => runs.push((i, i, r, r)),
        }
    }
    let (Some(&first), Some(&last)) = (runs.first(), runs.last()) else {
        return out;
    };
    // A run that goes on past beam 0 is the last one and the first together.
    if linked(first.0 + n - last.1, last.3, first.2) {
        if runs.len() == 1 {
            // One surface all round the sensor: no narrow run.
            return out;
        }
        runs.pop();
        runs[0] = (last.0, first.1, last.2, first.3);
    }
    let apart = |r1: f64, r2: f64, beams: usize| {
        let c = (beams as f64 * step).cos();
        (r1 * r1 + r2 * r2 - 2.0 * r1 * r2 * c).max(0.0).sqrt()
    };
    for &(b0, b1, r0, r1) in &runs {
        let span = if b1 >= b0 {
            b1 - b0 + 1
        } else {
            b1 + n - b0 + 1
        };
        let into = if apart(r0, r1, span - 1) <= 0.5 * join {
            &mut out.small
        } else if span <= NARROW_BEAMS {
            &mut out.few
        } else {
            continue;
        };
        let beams = (b0..b0 + span).map(|i| if i >= n { i - n } else { i });
        let hit = |i: &usize| !scan.is_max(*i) && scan.ranges[*i].is_finite();
        into.extend(beams.filter(hit).map(|i| scan.point(i)));
    }
    out
}

/// The points that may fill a scan's beams that read nothing ([`filled`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct Fill<'a> {
    /// The sensor's own recent hits (with dropouts).
    pub wide: &'a [Vec2],
    /// The sensor's own narrow runs.
    pub narrow: &'a [Vec2],
    /// Every sensor's small runs.
    pub shared: &'a [Vec2],
}

/// `scan` with every beam that read nothing given the nearest point of `fill` in its wedge
/// within `R_L`, written into `out`. With `nearer_by = None`, every such beam takes one. With
/// `Some(t)`, a beam takes a point nearer than both neighbouring beams' raw readings by more
/// than `t`, and a point of `fill.wide` only beside a neighbour that hit: where both neighbours
/// read nothing too, only a narrow run's point (an obstacle that can hide between two beams) is
/// taken, not one on the silhouette of a wide obstacle that the sensor's motion or its position
/// error moved by a beam or two. A point of `fill.shared` is taken only farther than `near` from
/// every hit of `scan`: another sensor's view of a surface this one sees, moved off it by the
/// two position errors, is not a new obstacle (it was a ground station's silhouette, one beam
/// over, on 1008 beams of a taut noisy sixteen-drone run).
pub fn filled(scan: &Scan, fill: Fill<'_>, nearer_by: Option<f64>, near: f64, out: &mut Scan) {
    out.origin = scan.origin;
    out.range_max = scan.range_max;
    out.ranges.clear();
    out.ranges.extend_from_slice(&scan.ranges);
    let n = scan.len();
    if n == 0 {
        return;
    }
    let per_rad = n as f64 / TAU;
    let step = TAU / n as f64;
    let lists = [
        (fill.wide, Kind::Wide),
        (fill.narrow, Kind::Narrow),
        (fill.shared, Kind::Shared),
    ];
    for (p, kind) in lists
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
            if r >= beside - t || (kind == Kind::Wide && beside >= scan.range_max) {
                continue;
            }
        }
        if kind == Kind::Shared && hit_within(scan, j, r, near, step) {
            continue;
        }
        out.ranges[j] = r;
    }
}

/// Which list of [`Fill`] a point is of.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Wide,
    Narrow,
    Shared,
}

/// Whether a hit of `scan` lies within `near` of the point at range `r` along beam `j` (the
/// beams within `near` of it by angle; polar distances, no trigonometry per beam).
fn hit_within(scan: &Scan, j: usize, r: f64, near: f64, step: f64) -> bool {
    let n = scan.len();
    let reach = if near >= r {
        n / 2
    } else {
        (((near / r).asin() / step).ceil() as usize + 1).min(n / 2)
    };
    (0..=2 * reach).any(|k| {
        let i = (j + n + k - reach) % n;
        if scan.is_max(i) {
            return false;
        }
        let ri = scan.ranges[i];
        let c = ((k as f64 - reach as f64) * step).cos();
        ri * ri + r * r - 2.0 * ri * r * c <= near * near
    })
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
        let join = self.join;
        // The small runs every sensor sees now and saw in its last scans: a post between two
        // beams of one drone is often on the beams of another (the world is static).
        let now_narrow: Vec<Narrow> = drone_scans
            .iter()
            .chain(gs_scan)
            .map(|s| narrow_runs(s, join))
            .collect();
        self.shared.clear();
        for v in &now_narrow {
            self.shared.extend_from_slice(&v.small);
        }
        for r in self
            .hits
            .iter()
            .chain(std::iter::once(&self.gs_hits))
            .flatten()
        {
            self.shared.extend_from_slice(&r.narrow.small);
        }
        let near = 0.5 * join;
        for (i, s) in drone_scans.iter().enumerate() {
            in_force(&self.hits[i], &mut self.wide, &mut self.narrow);
            let fill = Fill {
                wide: &self.wide,
                narrow: &self.narrow,
                shared: &self.shared,
            };
            filled(s, fill, nearer_by, near, &mut self.drones[i]);
        }
        let gs = gs_scan.map(|s| {
            let mut out = self.gs.take().unwrap_or_else(empty_scan);
            in_force(&self.gs_hits, &mut self.wide, &mut self.narrow);
            let fill = Fill {
                wide: &self.wide,
                narrow: &self.narrow,
                shared: &self.shared,
            };
            filled(s, fill, nearer_by, near, &mut out);
            out
        });
        let out = self
            .inner
            .compute(positions, ground_station, &self.drones, gs.as_ref(), shrink);
        self.gs = gs;
        // Remember the raw hits only: a filled reading is not seen again by itself.
        let all = self.remember_all;
        let remember = |slot: &mut VecDeque<Remembered>, s: &Scan, narrow: Narrow| {
            if slot.len() == NARROW_REMEMBERED_TICKS.max(REMEMBERED_TICKS) {
                slot.pop_front();
            }
            slot.push_back(Remembered {
                all: if all { hits_of(s) } else { Vec::new() },
                narrow,
            });
        };
        let mut now_narrow = now_narrow.into_iter();
        for (i, s) in drone_scans.iter().enumerate() {
            remember(&mut self.hits[i], s, now_narrow.next().unwrap_or_default());
        }
        if let Some(s) = gs_scan {
            remember(&mut self.gs_hits, s, now_narrow.next().unwrap_or_default());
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
        let mut remembering = Remembering::new(inner, true, true, 0.5);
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
        let mut remembering = Remembering::new(inner, false, true, 0.5);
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

    /// A post 0.08 m across that the pair's beams missed and a third drone saw from 1.1 m (on
    /// 4 beams, 0.08 m from end to end: narrow by its extent): its hits fill the pair's beams
    /// that read nothing, without dropouts, and the pair's polygon keeps off it.
    #[test]
    fn a_post_seen_by_another_drone_stays_out_of_the_pairs_polygon() {
        let lp = LidarParams::default();
        let lidar = Lidar::new(&lp);
        let pos = [
            Vec2::new(0.0, 0.0),
            Vec2::new(3.0, 0.0),
            Vec2::new(0.5, 2.5),
        ];
        let gs = Vec2::new(3.0, -6.0);
        let post = Ellipse::new(Vec2::new(1.5, 3.0), 0.04, 0.04, 0.0);
        let wall = Ellipse::new(Vec2::new(1.5, -3.0), 2.0, 0.5, 0.0);
        let scans = vec![
            lidar.scan(pos[0], &[wall], 0, 1),
            lidar.scan(pos[1], &[wall], 0, 2),
            lidar.scan(pos[2], &[post, wall], 0, 3),
        ];
        let on_post = (0..scans[2].len())
            .filter(|&i| !scans[2].is_max(i) && post.signed_distance(scans[2].point(i)) < 1e-6)
            .count();
        assert!(
            on_post > NARROW_BEAMS,
            "narrow by its extent, not its beams: {on_post}"
        );
        let overlap = |est: &mut dyn Estimator| {
            let out = est.compute(&pos, gs, &scans, None, &[false; 3]);
            polygon_ellipse_overlap_area(&out[0].polygon.vertices, &post)
        };
        let mut plain = FreeSpace::new(&Params::default(), &lp);
        assert!(
            overlap(&mut plain) > 1e-3,
            "the test needs the polygon over the post"
        );
        let inner = Box::new(FreeSpace::new(&Params::default(), &lp));
        let mut shared = Remembering::new(inner, false, true, 0.5);
        assert!(overlap(&mut shared) <= 1e-12);
    }

    /// Another sensor's point is taken only farther than `near` from every hit of the scan: one
    /// 0.15 m from a hit two beams over (the same surface, moved by position errors) is not.
    #[test]
    fn a_shared_point_beside_a_hit_of_the_scan_is_not_taken() {
        let mut r = vec![8.0; 360];
        r[13] = 3.0;
        let now = scan(Vec2::zeros(), r);
        let at = |beam: usize, range: f64| {
            let a = (beam as f64).to_radians();
            Vec2::new(a.cos(), a.sin()) * range
        };
        let shared = [at(11, 2.9), at(100, 2.9)];
        let fill = Fill {
            shared: &shared,
            ..Fill::default()
        };
        let mut out = scan(Vec2::zeros(), Vec::new());
        filled(&now, fill, Some(0.05), 0.25, &mut out);
        assert_eq!(out.ranges[11], 8.0, "0.15 m from the hit of beam 13");
        assert!((out.ranges[100] - 2.9).abs() < 1e-9);
        // As the sensor's own narrow run, the point beside the hit is taken.
        let fill = Fill {
            narrow: &shared,
            ..Fill::default()
        };
        filled(&now, fill, Some(0.05), 0.25, &mut out);
        assert!((out.ranges[11] - 2.9).abs() < 1e-9);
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
        // Beams 20-23: a run of 4 at 7 m, 0.37 m from end to end (not narrow).
        for x in &mut r[20..24] {
            *x = 7.0;
        }
        // Beams 80-85: a run of 6 at 1 m, 0.087 m from end to end (narrow).
        for x in &mut r[80..86] {
            *x = 1.0;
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
        // Beams 120-122 at 7.5 m: 3 beams, 0.26 m from end to end (narrow, not small).
        for x in &mut r[120..123] {
            *x = 7.5;
        }
        let s = scan(Vec2::new(1.0, 2.0), r);
        let split = narrow_runs(&s, 0.5);
        let few: Vec<Vec2> = (120..123).map(|i| s.point(i)).collect();
        assert_eq!(split.few, few, "only the far run of three is not small");
        let all = |s: &Scan| {
            let Narrow { mut few, small } = narrow_runs(s, 0.5);
            few.extend(small);
            few
        };
        let got = all(&s);
        let mut want: Vec<Vec2> = [
            10, 11, 30, 31, 32, 33, 358, 359, 0, 60, 64, 80, 81, 82, 83, 84, 85, 120, 121, 122,
        ]
        .iter()
        .map(|&i| s.point(i))
        .collect();
        let key = |p: &Vec2| (p.x.to_bits(), p.y.to_bits());
        let mut got_sorted = got.clone();
        got_sorted.sort_by_key(key);
        want.sort_by_key(key);
        assert_eq!(got_sorted, want);
        // A scan that hits one surface all round has no narrow run; one without hits neither.
        assert!(all(&scan(Vec2::zeros(), vec![3.0; n])).is_empty());
        assert!(all(&scan(Vec2::zeros(), vec![8.0; n])).is_empty());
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
        let wide = Fill {
            wide: &mem,
            ..Fill::default()
        };
        filled(&now, wide, None, 0.25, &mut out);
        assert!((out.ranges[0] - Vec2::new(4.0, 0.5).norm()).abs() < 1e-12);
        assert_eq!(out.ranges[1], 3.0);
        assert_eq!(out.ranges[2], 8.0);
        assert!((out.ranges[3] - Vec2::new(0.3, -6.0).norm()).abs() < 1e-12);
        // Dense beams: only a hit nearer than both neighbours' readings by more than 0.1 m.
        // Beam 0's neighbours read 3 (beam 1) and 8 (beam 3): 4.03 is not nearer than 3.
        filled(&now, wide, Some(0.1), 0.25, &mut out);
        assert_eq!(out.ranges[0], 8.0);
        // Beam 3's neighbours read 8 and 8: a wide obstacle's hit is not taken there, a
        // narrow run's is.
        assert_eq!(out.ranges[3], 8.0);
        let narrow = Fill {
            narrow: &mem,
            ..Fill::default()
        };
        filled(&now, narrow, Some(0.1), 0.25, &mut out);
        assert!((out.ranges[3] - Vec2::new(0.3, -6.0).norm()).abs() < 1e-12);
        assert_eq!(
            out.ranges[0], 8.0,
            "a narrow hit is held to the neighbours too"
        );
        // Beside a neighbour that hit: a hit nearer than it by more than 0.1 m is taken.
        let grazing = scan(Vec2::zeros(), vec![8.0, 6.05, 8.0, 6.5]);
        let at = [Vec2::new(6.0, 0.0)];
        let fill = Fill {
            wide: &at,
            ..Fill::default()
        };
        filled(&grazing, fill, Some(0.1), 0.25, &mut out);
        assert_eq!(out.ranges[0], 8.0, "6.0 is not nearer than 6.05 by 0.1");
        let at = [Vec2::new(5.9, 0.0)];
        let fill = Fill {
            wide: &at,
            ..Fill::default()
        };
        filled(&grazing, fill, Some(0.1), 0.25, &mut out);
        assert_eq!(out.ranges[0], 5.9);
    }
}
