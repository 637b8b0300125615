//! Cross-check of the exact ellipse code against parry2d, which has no ellipse: on random
//! ellipses, every query is bracketed by the same query on two convex polygons, one inscribed
//! in the ellipse and one circumscribed about it.
//!
//! For sets `A ⊂ B` a signed distance, a distance, a first ray hit and a containment test are
//! monotonic (`sd_B <= sd_A`, `d_B <= d_A`, `t_B <= t_A`, in `A` implies in `B`), so with
//! `inner ⊂ E ⊂ outer` the ellipse's value lies between parry's two. The polygons are the
//! affine images of regular `N`-gons about the unit circle, so the bracket is at most
//! `max(a, b) (sec(pi/N) - cos(pi/N))` wide; that width is checked too, so the bracket is
//! never vacuous.

use super::*;
use parry2d_f64::math::Pose;
use parry2d_f64::query::{self, PointQuery, Ray, RayCast};
use parry2d_f64::shape::{ConvexPolygon as ParryPolygon, Segment};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Sides of the bracketing polygons.
const N: usize = 128;
/// Cases per test.
const CASES: usize = 2000;
/// Relative margin by which the inner polygon is shrunk and the outer one grown, so that the
/// inclusions stay strict under rounding (the boolean checks are then robust).
const MARGIN: f64 = 1e-9;
/// m, slack on parry's iterative distances (GJK, EPA) and on the rounding of ours.
const TOL: f64 = 1e-7;

/// The inscribed and circumscribed polygons of `e`, and the width of the bracket.
struct Bracket {
    inner: ParryPolygon,
    outer: ParryPolygon,
    width: f64,
}

fn polygon(e: &Ellipse, radius: f64, phase: f64) -> ParryPolygon {
    let (a, b) = e.semi_axes();
    let pts = (0..N)
        .map(|k| {
            let t = phase + 2.0 * PI * k as f64 / N as f64;
            to_parry(e.to_world(Vec2::new(a * radius * t.cos(), b * radius * t.sin())))
        })
        .collect();
    ParryPolygon::from_convex_polyline(pts).unwrap_or_else(|| panic!("degenerate polygon {e:?}"))
}

fn bracket(e: &Ellipse) -> Bracket {
    let half = PI / N as f64;
    // The inner polygon's vertices lie on the ellipse; the outer one's edges touch it at the
    // inner one's vertices (a regular N-gon about the unit circle, mapped).
    let inner = polygon(e, 1.0 - MARGIN, 0.0);
    let outer = polygon(e, (1.0 + MARGIN) / half.cos(), half);
    let (a, b) = e.semi_axes();
    let width = a.max(b) * ((1.0 + MARGIN) / half.cos() - (1.0 - MARGIN) * half.cos());
    Bracket {
        inner,
        outer,
        width,
    }
}

fn random_ellipse(rng: &mut ChaCha8Rng) -> Ellipse {
    Ellipse::new(
        Vec2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)),
        rng.random_range(0.05..4.0),
        rng.random_range(0.05..4.0),
        rng.random_range(-PI..PI),
    )
}

/// A point anywhere in the box, or (half the time) near the ellipse's boundary, inside or out.
fn random_point(rng: &mut ChaCha8Rng, e: &Ellipse) -> Vec2 {
    if rng.random_bool(0.5) {
        Vec2::new(rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0))
    } else {
        let (a, b) = e.semi_axes();
        let t: f64 = rng.random_range(-PI..PI);
        let r: f64 = rng.random_range(0.0..1.6);
        e.to_world(Vec2::new(a * r * t.cos(), b * r * t.sin()))
    }
}

/// Signed distance to `poly`: parry's containment test for the sign, the smallest of parry's
/// point-segment distances to the edges for the magnitude. (Parry's own signed distance goes
/// through EPA inside the polygon, which stops short on these 128-gons: 0.028 m for a true
/// depth of 0.033 m.) Outside, it is checked against parry's GJK distance.
fn signed_distance(poly: &ParryPolygon, p: Vec2) -> f64 {
    let q = to_parry(p);
    let v = poly.points();
    let boundary = (0..v.len())
        .map(|i| Segment::new(v[i], v[(i + 1) % v.len()]).distance_to_local_point(q, true))
        .fold(f64::INFINITY, f64::min);
    if poly.contains_local_point(q) {
        -boundary
    } else {
        let gjk = poly.distance_to_local_point(q, true);
        assert!((gjk - boundary).abs() <= TOL, "GJK {gjk}, edges {boundary}");
        boundary
    }
}

fn segment_distance(poly: &ParryPolygon, seg: &Segment) -> f64 {
    match query::distance(&Pose::IDENTITY, poly, &Pose::IDENTITY, seg) {
        Ok(d) => d.distance,
        Err(e) => panic!("parry: {e:?}"),
    }
}

fn segment_meets(poly: &ParryPolygon, seg: &Segment) -> bool {
    match query::intersection_test(&Pose::IDENTITY, poly, &Pose::IDENTITY, seg) {
        Ok(i) => i.intersecting,
        Err(e) => panic!("parry: {e:?}"),
    }
}

#[test]
fn point_queries_lie_between_the_inscribed_and_circumscribed_polygons() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0001);
    for case in 0..CASES {
        let e = random_ellipse(&mut rng);
        let br = bracket(&e);
        let p = random_point(&mut rng, &e);
        let (lo, hi) = (signed_distance(&br.outer, p), signed_distance(&br.inner, p));
        let d = e.signed_distance(p);
        assert!(
            lo - TOL <= d && d <= hi + TOL,
            "case {case}: {e:?} {p:?}: outer {lo} ellipse {d} inner {hi}"
        );
        assert!(hi - lo <= br.width + TOL, "case {case}: bracket {lo} {hi}");
        // Containment: in the inner polygon implies in the ellipse, which implies in the outer.
        let inside = e.contains(p);
        if br.inner.contains_local_point(to_parry(p)) {
            assert!(inside, "case {case}: {e:?} {p:?} in the inner polygon only");
        }
        if inside {
            assert!(
                br.outer.contains_local_point(to_parry(p)),
                "case {case}: {e:?} {p:?} in the ellipse, not the outer polygon"
            );
        }
    }
}

#[test]
fn segment_queries_lie_between_the_inscribed_and_circumscribed_polygons() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0002);
    let mut meets = 0;
    for case in 0..CASES {
        let e = random_ellipse(&mut rng);
        let br = bracket(&e);
        let p0 = random_point(&mut rng, &e);
        // Short and long segments, so that some miss and some cross.
        let p1 = if rng.random_bool(0.5) {
            random_point(&mut rng, &e)
        } else {
            p0 + Vec2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
        };
        let seg = Segment::new(to_parry(p0), to_parry(p1));
        let (lo, hi) = (
            segment_distance(&br.outer, &seg),
            segment_distance(&br.inner, &seg),
        );
        let d = e.segment_distance(p0, p1);
        assert!(
            lo - TOL <= d && d <= hi + TOL,
            "case {case}: {e:?} {p0:?} {p1:?}: outer {lo} ellipse {d} inner {hi}"
        );
        assert!(hi - lo <= br.width + TOL, "case {case}: bracket {lo} {hi}");
        let hit = e.segment_intersects(p0, p1);
        meets += usize::from(hit);
        if segment_meets(&br.inner, &seg) {
            assert!(
                hit,
                "case {case}: {e:?} {p0:?} {p1:?} meets the inner polygon only"
            );
        }
        if hit {
            assert!(
                segment_meets(&br.outer, &seg),
                "case {case}: {e:?} {p0:?} {p1:?} meets the ellipse, not the outer polygon"
            );
        }
        assert_eq!(hit, d == 0.0, "case {case}");
    }
    // Both outcomes are exercised.
    assert!(
        meets > CASES / 10 && meets < CASES * 9 / 10,
        "{meets} of {CASES} meet"
    );
}

#[test]
fn ray_hits_lie_between_the_inscribed_and_circumscribed_polygons() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0003);
    let mut hits = 0;
    for case in 0..CASES {
        let e = random_ellipse(&mut rng);
        let br = bracket(&e);
        let o = random_point(&mut rng, &e);
        // Aimed near the centre, so that about half the rays hit.
        let to_c = e.center() - o;
        let aim = to_c.y.atan2(to_c.x) + rng.random_range(-0.6..0.6);
        let dir = Vec2::new(aim.cos(), aim.sin()) * rng.random_range(0.5..2.0);
        let ray = Ray::new(to_parry(o), to_parry(dir));
        let far = 1e6;
        let (outer, inner) = (
            br.outer.cast_local_ray(&ray, far, true),
            br.inner.cast_local_ray(&ray, far, true),
        );
        let t = e.ray_hit(o, dir);
        hits += usize::from(t.is_some());
        match (t, outer, inner) {
            (None, _, Some(ti)) => panic!("case {case}: {e:?} {o:?} {dir:?}: inner hit {ti}"),
            (Some(t), None, _) => panic!("case {case}: {e:?} {o:?} {dir:?}: outer miss, {t}"),
            (Some(t), Some(to), inner) => {
                assert!(to - TOL <= t, "case {case}: outer {to} ellipse {t}");
                if let Some(ti) = inner {
                    assert!(t <= ti + TOL, "case {case}: ellipse {t} inner {ti}");
                }
                assert_eq!(t == 0.0, e.contains(o), "case {case}");
                if t > 0.0 {
                    // The hit lies between the polygons: in the outer, not inside the inner.
                    let q = o + dir * t;
                    assert!(signed_distance(&br.outer, q) <= TOL, "case {case}: {q:?}");
                    assert!(signed_distance(&br.inner, q) >= -TOL, "case {case}: {q:?}");
                }
            }
            (None, _, None) => {}
        }
    }
    assert!(
        hits > CASES / 10 && hits < CASES * 9 / 10,
        "{hits} of {CASES} hit"
    );
}
