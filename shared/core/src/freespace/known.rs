//! The known map bounds the polygons too: a polygon that overlaps a known obstacle is cut off
//! it ([`KnownMap`]).
//!
//! The free space is built from LiDAR readings, which are samples of the obstacles: an obstacle
//! narrower than the beam spacing at its range (`2 pi R / rays`, 0.14 m at 8 m with the default
//! 360 beams) can lie between two beams that both read nothing, and the polygon then grows over
//! it. Thin walls seen end-on and posts a few centimetres across do that: a known ellipse
//! 0.11 x 0.10 m, 4.8 m from drone 7 of a generated sixteen-drone world with small obstacles
//! added, was overlapped by pair 7's polygon on 3 ticks; a known wall 3.3 m long and 0.10 m
//! thick, by pair 1's on 38 (the chain seeing it end-on from 5.5 m). The known obstacles are the
//! planner's map and every stage may read them: after the estimator, each polygon that overlaps
//! a known ellipse ([`overlaps`], exact) is clipped by
//! the half-plane that separates the ellipse from the pair's tether: its line is parallel to the
//! tangent at the ellipse point nearest the tether, moved off the ellipse by the polygon's
//! clearance (at most half the tether's distance to the ellipse, so that the pair stays inside),
//! and keeps the estimator's vertex count (a vertex that the pair does not need goes).
//! A polygon that does not overlap a known obstacle is left as it is (the thesis scenarios'
//! polygons never do: their ticks are unchanged). An unknown obstacle has no such bound; the
//! memory of memory.rs fills the beams that missed it with what any sensor has seen of it.

use super::{Estimator, FreeSpaceParams, PairPolygon, pair_input};
use crate::Vec2;
use crate::geometry::{
    ConvexPolygon, Ellipse, Halfspace, clip_by_halfspace, cross, point_in_triangle,
    point_segment_distance, polygon_area, segment_ellipse_closest,
};
use crate::lidar::Scan;

/// An estimator whose polygons are cut off the known obstacles (see the module's comment).
pub struct KnownMap {
    inner: Box<dyn Estimator>,
    known: Vec<Ellipse>,
}

impl KnownMap {
    /// `inner`'s polygons cut off `known`.
    pub fn new(inner: Box<dyn Estimator>, known: Vec<Ellipse>) -> Self {
        Self { inner, known }
    }
}

/// Cuts `pp` (the polygon of the tether `a`-`b`) off every ellipse of `known` it overlaps:
/// returns how many cuts were made.
pub fn cut_off_known(pp: &mut PairPolygon, a: Vec2, b: Vec2, known: &[Ellipse]) -> usize {
    let mut cuts = 0;
    // A cut adds at most one vertex; the polygon keeps the estimator's count (the graph's
    // messages hold a bounded number).
    let most = pp.polygon.vertices.len();
    for e in known {
        let v = &pp.polygon.vertices;
        if v.len() < 3 || !near(v, e) || !overlaps(v, e) {
            continue;
        }
        let c = segment_ellipse_closest(e, a, b);
        if c.distance <= 0.0 {
            // The tether meets the obstacle: no half-plane keeps the pair off it (the
            // plant's audit counts the contact); the polygon is left to the estimator.
            continue;
        }
        let n = c.normal;
        let offset = pp.clearance.min(0.5 * c.distance).max(0.0);
        // Keep `n . (x - q) >= offset`, i.e. `-n . x <= -n . q - offset`.
        let h = Halfspace {
            n: -n,
            b: -n.dot(&c.ellipse_point) - offset,
        };
        let mut clipped = clip_by_halfspace(v, &h);
        if clipped.len() < 3 {
            continue;
        }
        while clipped.len() > most.max(3) && drop_a_vertex(&mut clipped, a, b) {}
        pp.area = polygon_area(&clipped);
        pp.polygon = ConvexPolygon::from_ccw(clipped);
        cuts += 1;
    }
    cuts
}

/// Drops the vertex of the convex polygon `v` whose removal loses the least area and keeps
/// `a` and `b` inside (the rest is a convex polygon inside the old one); false if none can go.
fn drop_a_vertex(v: &mut Vec<Vec2>, a: Vec2, b: Vec2) -> bool {
    let n = v.len();
    let mut best: Option<(usize, f64)> = None;
    for k in 0..n {
        let (p, q, r) = (v[(k + n - 1) % n], v[k], v[(k + 1) % n]);
        // Either end on the chord p-r or beyond it (inside the triangle p, q, r) would be lost.
        let keeps = |x: Vec2| cross(r - p, x - p) >= 0.0 || !point_in_triangle(x, p, q, r);
        let area = cross(q - p, r - p).abs();
        if keeps(a) && keeps(b) && best.is_none_or(|(_, s)| area < s) {
            best = Some((k, area));
        }
    }
    match best {
        Some((k, _)) => {
            v.remove(k);
            true
        }
        None => false,
    }
}

/// Whether the convex polygon of counter-clockwise `v` and `e` share interior points: mapped
/// to the ellipse's unit-disc frame, the disc's centre is inside the polygon or an edge passes
/// nearer it than 1 (exact up to rounding; touching is not overlapping).
pub fn overlaps(v: &[Vec2], e: &Ellipse) -> bool {
    let (a, b) = e.semi_axes();
    let map = |p: &Vec2| {
        let q = e.to_local(*p);
        Vec2::new(q.x / a, q.y / b)
    };
    let n = v.len();
    let mut inside = true;
    for i in 0..n {
        let (p, q) = (map(&v[i]), map(&v[(i + 1) % n]));
        if point_segment_distance(Vec2::zeros(), p, q) < 1.0 {
            return true;
        }
        inside &= cross(q - p, -p) >= 0.0;
    }
    inside
}

/// Whether the bounding boxes of `v` and `e` meet (the cheap test before [`overlaps`]).
fn near(v: &[Vec2], e: &Ellipse) -> bool {
    let r = e.bounding_radius();
    let c = e.center();
    let (mut lo, mut hi) = (Vec2::repeat(f64::INFINITY), Vec2::repeat(f64::NEG_INFINITY));
    for p in v {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    c.x + r >= lo.x && c.x - r <= hi.x && c.y + r >= lo.y && c.y - r <= hi.y
}

impl Estimator for KnownMap {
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
        let mut out = self
            .inner
            .compute(positions, ground_station, drone_scans, gs_scan, shrink);
        for (j, pp) in out.iter_mut().enumerate() {
            let pair = pair_input(j, positions, ground_station, drone_scans, gs_scan);
            cut_off_known(pp, pair.a, pair.b, &self.known);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::freespace::FreeSpace;
    use crate::freespace::area::polygon_ellipse_overlap_area;
    use crate::lidar::Lidar;
    use crate::scenario::{LidarParams, Params};

    /// A post 0.08 m across that both drones' beams missed (it lies between two beams of
    /// each): the plain stage's polygon grows over it; cut off the known map, the polygon
    /// keeps its clearance from it and its pair.
    #[test]
    fn a_known_post_between_the_beams_is_cut_out_of_the_polygon() {
        let lp = LidarParams::default();
        let lidar = Lidar::new(&lp);
        let pos = [Vec2::new(0.0, 0.0), Vec2::new(3.0, 0.0)];
        let gs = Vec2::new(3.0, -6.0);
        let post = Ellipse::new(Vec2::new(1.5, 3.0), 0.04, 0.04, 0.0);
        let wall = Ellipse::new(Vec2::new(1.5, -3.0), 2.0, 0.5, 0.0);
        // The scans see the wall and miss the post.
        let scans: Vec<Scan> = pos
            .iter()
            .enumerate()
            .map(|(i, p)| lidar.scan(*p, &[wall], 0, i + 1))
            .collect();
        let mut plain = FreeSpace::new(&Params::default(), &lp);
        let before = plain.compute(&pos, gs, &scans, None, &[false; 2]);
        let area = polygon_ellipse_overlap_area(&before[0].polygon.vertices, &post);
        assert!(
            area > 1e-3,
            "the test needs the polygon over the post ({area})"
        );
        let inner = Box::new(FreeSpace::new(&Params::default(), &lp));
        let mut cut = KnownMap::new(inner, vec![post, wall]);
        let after = cut.compute(&pos, gs, &scans, None, &[false; 2]);
        for pp in &after {
            assert!(!overlaps(&pp.polygon.vertices, &post));
            assert!(polygon_ellipse_overlap_area(&pp.polygon.vertices, &post) <= 1e-12);
            let dist = pp
                .polygon
                .vertices
                .iter()
                .map(|v| post.signed_distance(*v))
                .fold(f64::INFINITY, f64::min);
            assert!(dist >= 0.0);
        }
        let p = &after[0].polygon;
        assert!(p.contains(pos[0], 1e-9) && p.contains(pos[1], 1e-9));
        assert!(p.vertices.len() <= before[0].polygon.vertices.len());
        // The cut keeps the polygon's clearance from the post along the cut: no polygon
        // point nearer the post than that.
        let clearance = after[0].clearance;
        for w in p.vertices.windows(2) {
            let d = post.segment_distance(w[0], w[1]);
            assert!(d >= clearance - 1e-9, "{d} < {clearance}");
        }
        // The other pair (drone 2 to the GS) keeps off the wall it sees: untouched.
        assert!(!overlaps(&before[1].polygon.vertices, &post));
        assert_eq!(after[1].polygon.vertices, before[1].polygon.vertices);
    }

    /// A polygon clear of every known obstacle is returned as the estimator built it.
    #[test]
    fn a_polygon_clear_of_the_known_obstacles_is_left_as_it_is() {
        let lp = LidarParams::default();
        let lidar = Lidar::new(&lp);
        let pos = [Vec2::new(0.0, 0.0), Vec2::new(3.0, 0.0)];
        let gs = Vec2::new(3.0, -6.0);
        let wall = Ellipse::new(Vec2::new(1.5, 3.0), 2.0, 0.5, 0.0);
        let world = [wall];
        let scans: Vec<Scan> = pos
            .iter()
            .enumerate()
            .map(|(i, p)| lidar.scan(*p, &world, 0, i + 1))
            .collect();
        let mut plain = FreeSpace::new(&Params::default(), &lp);
        let before = plain.compute(&pos, gs, &scans, None, &[false; 2]);
        let inner = Box::new(FreeSpace::new(&Params::default(), &lp));
        let mut cut = KnownMap::new(inner, vec![wall]);
        let after = cut.compute(&pos, gs, &scans, None, &[false; 2]);
        assert_eq!(before, after);
    }

    /// A cut across a corner of a square adds a vertex; the least-area vertex that keeps the
    /// pair inside goes, and the polygon keeps the estimator's count.
    #[test]
    fn a_cut_keeps_the_vertex_count() {
        let a = Vec2::new(-0.5, 0.0);
        let b = Vec2::new(0.5, 0.0);
        let square = vec![
            Vec2::new(-1.0, -1.0),
            Vec2::new(1.0, -1.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(-1.0, 1.0),
        ];
        let mut pp = PairPolygon {
            area: polygon_area(&square),
            polygon: ConvexPolygon::from_ccw(square),
            ellipse: None,
            flags: Default::default(),
            clearance: 0.1,
            reading_clearance: f64::INFINITY,
        };
        // A small post at the upper right corner, off the diagonal.
        let e = Ellipse::new(Vec2::new(0.95, 0.9), 0.05, 0.05, 0.0);
        assert!(overlaps(&pp.polygon.vertices, &e));
        assert_eq!(cut_off_known(&mut pp, a, b, &[e]), 1);
        let v = &pp.polygon.vertices;
        assert_eq!(v.len(), 4, "{v:?}");
        assert!(!overlaps(v, &e));
        assert!(pp.polygon.contains(a, 1e-12) && pp.polygon.contains(b, 1e-12));
        assert!(pp.polygon.is_convex(1e-12));
        assert!((pp.area - polygon_area(v)).abs() < 1e-12);
    }

    /// A tether through a known obstacle: no half-plane keeps the pair off it, the polygon is
    /// the estimator's.
    #[test]
    fn a_tether_through_a_known_obstacle_is_not_cut() {
        let a = Vec2::new(0.0, 0.0);
        let b = Vec2::new(4.0, 0.0);
        let e = Ellipse::new(Vec2::new(2.0, 0.0), 0.3, 0.3, 0.0);
        let square = vec![
            Vec2::new(-1.0, -1.0),
            Vec2::new(5.0, -1.0),
            Vec2::new(5.0, 1.0),
            Vec2::new(-1.0, 1.0),
        ];
        let mut pp = PairPolygon {
            area: polygon_area(&square),
            polygon: ConvexPolygon::from_ccw(square),
            ellipse: None,
            flags: Default::default(),
            clearance: 0.35,
            reading_clearance: f64::INFINITY,
        };
        let before = pp.clone();
        assert_eq!(cut_off_known(&mut pp, a, b, &[e]), 0);
        assert_eq!(pp, before);
        // Moved off the tether by 0.5 m, it is cut out with 0.25 m (half the distance).
        let e = Ellipse::new(Vec2::new(2.0, 0.8), 0.3, 0.3, 0.0);
        assert_eq!(cut_off_known(&mut pp, a, b, &[e]), 1);
        assert!(!overlaps(&pp.polygon.vertices, &e));
        let top = pp
            .polygon
            .vertices
            .iter()
            .map(|v| v.y)
            .fold(f64::MIN, f64::max);
        assert!((top - 0.25).abs() < 1e-9, "{top}");
    }
}
