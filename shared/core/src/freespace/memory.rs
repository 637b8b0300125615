//! Hits remembered over a few ticks for a LiDAR that drops beams (`[lidar] dropout > 0`) and
//! whose beams are so sparse that one dropped beam opens a gap wider than a drone ([`remembers`]).
//!
//! A dropped beam reads `R_L`, as a beam that hit nothing: one tick's scans then hold no trace
//! of an obstacle whose every beam dropped, and the free space grows into it. With 90 beams an
//! unknown ellipse 1 m across, 4.5 m from a drone, is hit by two beams; both dropped (and the
//! ground station's third) in `sweep-s29842-d5-0002-tethered` flown with `[lidar] rays = 90`,
//! and the pair's polygon overlapped it by 0.81 m^2 (tick 735). The world is static, so a hit
//! of one of the last [`REMEMBERED_TICKS`] scans of the same sensor is an obstacle point still:
//! each beam of the current scan that read nothing takes the nearest remembered hit within its
//! wedge (`+-` half a beam step about its direction) and within `R_L` as its reading. A beam
//! that hit something keeps its reading. Only nearer readings are added, so every polygon keeps
//! its clearance from every reading of the raw scans too. Without dropouts, or with beams dense
//! enough, nothing is remembered and the estimator sees the raw scans (the thesis's setting and
//! the default 360 beams are unchanged): remembering costs the polygons up to half a beam step
//! near every obstacle's silhouette (a remembered hit off the beam that takes it), which made a
//! taut sixteen-drone chain's FHOCP infeasible on 128 of 401 ticks instead of 67 at 360 beams.

use super::{Estimator, FreeSpaceParams, PairPolygon};
use crate::Vec2;
use crate::lidar::Scan;
use std::collections::VecDeque;
use std::f64::consts::TAU;

/// Scans per sensor whose hits are remembered: all the beams of an obstacle dropping on each of
/// them is a chance of `dropout^(hits x REMEMBERED_TICKS)`.
pub const REMEMBERED_TICKS: usize = 3;

/// Whether the estimator of scenario `s` remembers hits: its LiDAR drops beams, and one dropped
/// beam opens a gap wider than a drone at the range, `2 (2 pi / rays) R_L >= 2 drone_radius`
/// (the free space is obstacle-free when the beams are closer than that: docs/freespace.md). With
/// the default 360 beams, 8 m and 0.25 m that is 0.28 m against 0.5 m: not remembered, and the
/// polygons are the stage's own; with 90 or 180 beams, remembered.
pub fn remembers(s: &crate::scenario::Scenario) -> bool {
    let rays = s.lidar.rays.max(1) as f64;
    s.lidar.dropout > 0.0 && (TAU / rays) * s.lidar.range >= s.params.drone_radius
}

/// An estimator fed each sensor's scan with the dropped beams filled from the hits of its
/// last [`REMEMBERED_TICKS`] scans (see the module's comment).
pub struct Remembering {
    inner: Box<dyn Estimator>,
    /// Per drone (`i` for drone `i + 1`), the hits of its latest scans, newest last.
    hits: Vec<VecDeque<Vec<Vec2>>>,
    /// The same for the ground station's LiDAR.
    gs_hits: VecDeque<Vec<Vec2>>,
    drones: Vec<Scan>,
    gs: Option<Scan>,
}

impl Remembering {
    /// `inner` fed remembered hits.
    pub fn new(inner: Box<dyn Estimator>) -> Self {
        Self {
            inner,
            hits: Vec::new(),
            gs_hits: VecDeque::new(),
            drones: Vec::new(),
            gs: None,
        }
    }
}

/// `scan` with every beam that read nothing given the nearest of `remembered` in its wedge
/// within `R_L`, written into `out`.
pub fn filled(scan: &Scan, remembered: &VecDeque<Vec<Vec2>>, out: &mut Scan) {
    out.origin = scan.origin;
    out.range_max = scan.range_max;
    out.ranges.clear();
    out.ranges.extend_from_slice(&scan.ranges);
    let n = scan.len();
    if n == 0 {
        return;
    }
    let per_rad = n as f64 / TAU;
    for p in remembered.iter().flatten() {
        let d = p - scan.origin;
        let r = d.norm();
        if r.is_nan() || r >= scan.range_max || r <= 0.0 {
            continue;
        }
        let j = ((d.y.atan2(d.x) * per_rad).round() as i64).rem_euclid(n as i64) as usize;
        if scan.is_max(j) && r < out.ranges[j] {
            out.ranges[j] = r;
        }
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
        for (i, s) in drone_scans.iter().enumerate() {
            filled(s, &self.hits[i], &mut self.drones[i]);
        }
        let gs = gs_scan.map(|s| {
            let mut out = self.gs.take().unwrap_or_else(empty_scan);
            filled(s, &self.gs_hits, &mut out);
            out
        });
        let out = self
            .inner
            .compute(positions, ground_station, &self.drones, gs.as_ref(), shrink);
        self.gs = gs;
        // Remember the raw hits only: a filled reading is not seen again by itself.
        let remember = |slot: &mut VecDeque<Vec<Vec2>>, s: &Scan| {
            if slot.len() == REMEMBERED_TICKS {
                slot.pop_front();
            }
            slot.push_back(hits_of(s));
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
        let mut remembering = Remembering::new(Box::new(FreeSpace::new(&Params::default(), &lp)));
        assert!(overlap(&mut remembering, &seen) <= 1e-12);
        for _ in 0..REMEMBERED_TICKS {
            assert!(overlap(&mut remembering, &dropped) <= 1e-12);
        }
        // The memory is of raw hits: after REMEMBERED_TICKS dropped scans it is empty.
        assert!(overlap(&mut remembering, &dropped) > 0.1);
    }

    fn scan(origin: Vec2, ranges: Vec<f64>) -> Scan {
        Scan {
            origin,
            ranges,
            range_max: 8.0,
        }
    }

    #[test]
    fn hits_are_remembered_only_where_one_dropped_beam_opens_a_gap_wider_than_a_drone() {
        let text =
            "name = \"m\"\n[chain]\ninitial = [[1.0, 0.0]]\n[mission]\ntargets = [[2.0, 0.0]]\n";
        let Ok(mut s) = crate::scenario::Scenario::from_toml_str(text, "m.toml") else {
            panic!("the scenario does not parse");
        };
        assert!(!remembers(&s));
        s.lidar.dropout = 0.05;
        assert!(!remembers(&s), "360 beams: 0.28 m against 0.5 m");
        s.lidar.rays = 180;
        assert!(remembers(&s), "180 beams: 0.56 m");
        s.lidar.dropout = 0.0;
        assert!(!remembers(&s));
    }

    /// A dropped beam takes a remembered hit in its wedge; a beam that hit keeps its
    /// reading; hits beyond the range or outside every dropped beam's wedge change nothing.
    #[test]
    fn a_dropped_beam_takes_the_nearest_remembered_hit_in_its_wedge() {
        // Four beams: 0 (+x), 1 (+y), 2 (-x), 3 (-y).
        let now = scan(Vec2::zeros(), vec![8.0, 3.0, 8.0, 8.0]);
        let mut mem = VecDeque::new();
        mem.push_back(vec![
            Vec2::new(4.0, 0.5),  // in beam 0's wedge, at 4.03 m
            Vec2::new(5.0, -0.2), // also beam 0's, farther
            Vec2::new(0.1, 2.0),  // beam 1's: it hit, kept at 3
            Vec2::new(-9.0, 0.0), // beyond the range
        ]);
        mem.push_back(vec![Vec2::new(0.3, -6.0)]); // beam 3's, at 6.01 m
        let mut out = scan(Vec2::zeros(), Vec::new());
        filled(&now, &mem, &mut out);
        assert!((out.ranges[0] - Vec2::new(4.0, 0.5).norm()).abs() < 1e-12);
        assert_eq!(out.ranges[1], 3.0);
        assert_eq!(out.ranges[2], 8.0);
        assert!((out.ranges[3] - Vec2::new(0.3, -6.0).norm()).abs() < 1e-12);
    }
}
