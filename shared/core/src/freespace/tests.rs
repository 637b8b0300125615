use super::*;
use crate::lidar::Lidar;
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_4, PI, TAU};

/// Exact distance from `p` to a convex polygon (0 inside).
fn poly_dist(poly: &ConvexPolygon, p: Vec2) -> f64 {
    if poly.max_violation(p) <= 0.0 {
        return 0.0;
    }
    let n = poly.vertices.len();
    (0..n)
        .map(|i| {
            crate::geometry::point_segment_distance(p, poly.vertices[i], poly.vertices[(i + 1) % n])
        })
        .fold(f64::INFINITY, f64::min)
}

fn scan_of(origin: Vec2, ranges: Vec<f64>, range_max: f64) -> Scan {
    Scan {
        origin,
        ranges,
        range_max,
    }
}

fn params(drone_radius: f64) -> FreeSpaceParams {
    FreeSpaceParams {
        drone_radius,
        clearance_margin: 0.0,
        d_emergency: 0.5,
        q: 1.0,
        np: 16,
        epsilon: 0.1,
        expansion_limit: 8.0,
        lp: LpMethod::Exact,
    }
}

// ---- LP ----

#[test]
fn lp_known_solution() {
    // Readings on the axes: the ellipse through (3, 0) and (0, 2).
    let pts = [
        Vec2::new(3.0, 0.0),
        Vec2::new(-3.0, 0.0),
        Vec2::new(0.0, 2.0),
        Vec2::new(0.0, -2.0),
    ];
    let s = solve_ellipse_lp(&pts, 1.0, 1.0, K_MIN).expect("feasible");
    assert!(
        (s.k1 - 1.0 / 9.0).abs() < 1e-15 && (s.k2 - 0.25).abs() < 1e-15,
        "{s:?}"
    );
    let (a, b) = s.semi_axes();
    assert!((a - 3.0).abs() < 1e-12 && (b - 2.0).abs() < 1e-12);
    // The axis-ratio bound binds when the across reading is farther than the along one.
    let pts = [Vec2::new(2.0, 0.0), Vec2::new(0.0, 5.0)];
    let s = solve_ellipse_lp(&pts, 1.0, 1.0, K_MIN).expect("feasible");
    assert!(
        (s.k1 - 0.25).abs() < 1e-15 && (s.k2 - 0.25).abs() < 1e-15,
        "{s:?}"
    );
    match solve_ellipse_lp_clarabel(&pts, 1.0, 1.0, K_MIN) {
        ClarabelLp::Solved(c) => assert!((c.objective() - s.objective()).abs() < 1e-9, "{c:?}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn lp_drones_bound_the_major_axis() {
    // Nothing along the axis: k1 stops at the drone constraint 1/half^2 only if pushed
    // there; here a diagonal reading makes the objective prefer a = half.
    let pts = [Vec2::new(1.0, 0.5)];
    let s = solve_ellipse_lp(&pts, 1.0, 0.1, K_MIN).expect("feasible");
    assert!(s.k1 <= 1.0 + 1e-15);
    assert!(s.k1 + s.k2 * 0.25 >= 1.0 - 1e-12);
    match solve_ellipse_lp_clarabel(&pts, 1.0, 0.1, K_MIN) {
        ClarabelLp::Solved(c) => {
            assert!((c.objective() - s.objective()).abs() < 1e-9, "{c:?} {s:?}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn lp_reading_on_the_tether_is_infeasible() {
    let pts = [Vec2::new(0.3, 0.0), Vec2::new(4.0, 4.0)];
    assert!(solve_ellipse_lp(&pts, 1.0, 1.0, K_MIN).is_none());
    assert_eq!(
        solve_ellipse_lp_clarabel(&pts, 1.0, 1.0, K_MIN),
        ClarabelLp::Infeasible
    );
    assert!(solve_ellipse_lp(&[Vec2::zeros()], 1.0, 1.0, K_MIN).is_none());
    // Beyond the drones on the axis it is feasible: a = 1.5.
    let s = solve_ellipse_lp(&[Vec2::new(1.5, 0.0)], 1.0, 1.0, K_MIN).expect("feasible");
    assert!((s.k1 - 1.0 / 2.25).abs() < 1e-15);
}

fn arb_lp() -> impl Strategy<Value = (Vec<Vec2>, f64, f64)> {
    (
        0.05..4.0f64,
        0.2..3.0f64,
        prop::collection::vec((-9.0..9.0f64, -9.0..9.0f64), 1..400),
    )
        .prop_map(|(half, q, raw)| {
            let pts = raw
                .into_iter()
                .map(|(x, y)| Vec2::new(x, y))
                // Keep the LP feasible: nothing within 1 cm of the segment.
                .filter(|p| seg_dist2(*p, Vec2::new(-half, 0.0), Vec2::new(half, 0.0)) > 1e-4)
                .collect();
            (pts, half, q)
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(150))]

    /// The exact solver and Clarabel agree to 1e-9 (relative to the objective), beyond the
    /// rounding of the lines' form, and the exact optimum is feasible.
    #[test]
    fn lp_exact_matches_clarabel((pts, half, q) in arb_lp()) {
        lp_matches_clarabel(&pts, half, q)?;
    }
}

/// [`lp_exact_matches_clarabel`] on one program. The exact walk holds each reading as the line
/// `k2 >= 1/y^2 - (x^2/y^2) k1`: on a reading `|y|` from the tether's axis, `k2` at the optimum
/// carries the rounding of `k1` times the slope `x^2/y^2` (2e-7 for `|y|` = 2.4e-5 m, 0.33 m
/// ahead); the objectives are compared to 1e-9 relative plus that rounding.
fn lp_matches_clarabel(pts: &[Vec2], half: f64, q: f64) -> Result<(), TestCaseError> {
    let exact = solve_ellipse_lp(pts, half, q, K_MIN);
    let s = exact.expect("feasible by construction");
    for p in pts {
        prop_assert!(s.k1 * p.x * p.x + s.k2 * p.y * p.y >= 1.0 - 1e-12);
    }
    prop_assert!(s.k1 * half * half <= 1.0 + 1e-12);
    prop_assert!(s.k1 * q * q <= s.k2 * (1.0 + 1e-12));
    let steepest = pts
        .iter()
        .filter(|p| p.y != 0.0)
        .map(|p| (p.x * p.x) / (p.y * p.y))
        .fold(0.0_f64, f64::max);
    let rounding = 8.0 * f64::EPSILON * steepest * s.k1;
    match solve_ellipse_lp_clarabel(pts, half, q, K_MIN) {
        ClarabelLp::Solved(c) => {
            let scale = s.objective().max(1.0);
            prop_assert!(
                (c.objective() - s.objective()).abs() <= 1e-9 * scale + rounding,
                "exact {:?} clarabel {:?}",
                s,
                c
            );
        }
        other => prop_assert!(false, "clarabel: {:?}", other),
    }
    Ok(())
}

/// The case a CI run's proptest found (a reading 2.4e-5 m from the axis): the exact optimum's
/// `k2` is 1.25e-7 above Clarabel's, within its lines' rounding (not within 1e-9 relative).
#[test]
fn a_reading_almost_on_the_axis_matches_clarabel_within_the_rounding() {
    let pts = [Vec2::new(0.3315724869498519, -2.3817758279533225e-5)];
    lp_matches_clarabel(&pts, 0.05, 0.2).expect("within the rounding");
    let s = solve_ellipse_lp(&pts, 0.05, 0.2, K_MIN).expect("feasible");
    let ClarabelLp::Solved(c) = solve_ellipse_lp_clarabel(&pts, 0.05, 0.2, K_MIN) else {
        panic!("clarabel");
    };
    // Not within the plain 1e-9: the rounding is what the tolerance above adds.
    assert!((c.objective() - s.objective()).abs() > 1e-9 * s.objective());
}

// ---- merge ----

#[test]
fn merge_drops_max_range_points_inside_the_other_disc() {
    // Sensor a at the origin, b at (3, 0), range 4, four beams (0, 90, 180, 270 degrees).
    let a = scan_of(Vec2::zeros(), vec![4.0, 4.0, 1.0, 4.0], 4.0);
    let b = scan_of(Vec2::new(3.0, 0.0), vec![4.0, 2.0, 4.0, 4.0], 4.0);
    let mut out = Vec::new();
    merge_scans(Some(&a), Some(&b), &mut out);
    let pts: Vec<(u8, u32)> = out.iter().map(|m| (m.sensor, m.beam)).collect();
    // a: beam 0 ends at (4, 0), 1 from b: dropped. Beam 1 at (0, 4), 5 from b: kept.
    // Beam 2 is a hit: kept. Beam 3 at (0, -4): kept.
    // b: beam 0 at (7, 0), 7 from a: kept. Beam 1 is a hit. Beam 2 at (-1, 0), 1 from a:
    // dropped. Beam 3 at (3, -4), 5 from a: kept.
    assert_eq!(pts, vec![(0, 1), (0, 2), (0, 3), (1, 0), (1, 1), (1, 3)]);
    assert!(
        out.iter()
            .find(|m| m.sensor == 0 && m.beam == 2)
            .is_some_and(|m| m.hit)
    );
    // Without the second scan nothing is removed (no sensor sees the other disc).
    merge_scans(Some(&a), None, &mut out);
    assert_eq!(out.len(), 4);
    // (3.37): within range of both drones.
    merge_scans(Some(&a), Some(&b), &mut out);
    let obs = obstacle_readings(&out, a.origin, b.origin, 4.0);
    assert_eq!(obs, vec![Vec2::new(3.0, 2.0)]);
}

#[test]
fn pair_numbering() {
    let pos = [
        Vec2::new(3.0, 0.0),
        Vec2::new(1.5, 0.0),
        Vec2::new(0.5, 1.5),
    ];
    let scans: Vec<Scan> = pos.iter().map(|p| scan_of(*p, vec![8.0; 4], 8.0)).collect();
    let gs = scan_of(Vec2::zeros(), vec![8.0; 4], 8.0);
    let p0 = pair_input(0, &pos, Vec2::zeros(), &scans, Some(&gs));
    assert_eq!((p0.a, p0.b), (pos[0], pos[1]));
    let p2 = pair_input(2, &pos, Vec2::zeros(), &scans, Some(&gs));
    assert_eq!((p2.a, p2.b), (pos[2], Vec2::zeros()));
    assert!(p2.scan_b.is_some_and(|s| s.origin == Vec2::zeros()));
    let p2 = pair_input(2, &pos, Vec2::zeros(), &scans, None);
    assert!(p2.scan_b.is_none() && p2.scan_a.is_some());
    assert_eq!(merged_readings(&pos, Vec2::zeros(), &scans, None).len(), 3);
}

// ---- overlap area ----

#[test]
fn overlap_area_known_cases() {
    let e = Ellipse::new(Vec2::new(1.0, -2.0), 2.0, 0.5, 0.7);
    let square = |c: Vec2, h: f64| {
        vec![
            c + Vec2::new(-h, -h),
            c + Vec2::new(h, -h),
            c + Vec2::new(h, h),
            c + Vec2::new(-h, h),
        ]
    };
    // Containing the ellipse: pi a b.
    let big = square(Vec2::new(1.0, -2.0), 5.0);
    assert!((polygon_ellipse_overlap_area(&big, &e) - PI).abs() < 1e-12);
    // Disjoint.
    assert!(polygon_ellipse_overlap_area(&square(Vec2::new(10.0, 10.0), 1.0), &e).abs() < 1e-15);
    // A half-plane through the centre (a rectangle on one side of the major axis): half.
    let (c, s) = (0.7f64.cos(), 0.7f64.sin());
    let ux = Vec2::new(c, s);
    let uy = Vec2::new(-s, c);
    let o = Vec2::new(1.0, -2.0);
    let half = vec![
        o - ux * 9.0,
        o + ux * 9.0,
        o + ux * 9.0 + uy * 9.0,
        o - ux * 9.0 + uy * 9.0,
    ];
    assert!((polygon_ellipse_overlap_area(&half, &e) - PI / 2.0).abs() < 1e-12);
    // Unit disc: inscribed square has its own area; a square with corners outside.
    let sq = square(Vec2::zeros(), FRAC_PI_4.sin());
    assert!((convex_polygon_unit_disc_area(&sq) - 2.0).abs() < 1e-12);
    // Square of half-side 1 minus ... : exact value 4 * (segment areas): the square [-1,1]^2
    // contains the disc: pi.
    let v = convex_polygon_unit_disc_area(&square(Vec2::zeros(), 1.0));
    assert!((v - PI).abs() < 1e-12, "{v}");
    // A chord: the region x >= 0.5 of the disc has area acos(0.5) - 0.5 sqrt(0.75).
    let cap = vec![
        Vec2::new(0.5, -2.0),
        Vec2::new(3.0, -2.0),
        Vec2::new(3.0, 2.0),
        Vec2::new(0.5, 2.0),
    ];
    let want = 0.5f64.acos() - 0.5 * 0.75f64.sqrt();
    assert!((convex_polygon_unit_disc_area(&cap) - want).abs() < 1e-12);
    // A polygon inside: its own area; a thin triangle crossing the disc.
    let tri = vec![
        Vec2::new(-0.2, -0.1),
        Vec2::new(0.3, -0.1),
        Vec2::new(0.0, 0.4),
    ];
    assert!(
        (convex_polygon_unit_disc_area(&tri) - crate::geometry::polygon_area(&tri)).abs() < 1e-15
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(60))]

    /// The exact overlap agrees with a fine grid count.
    #[test]
    fn overlap_area_matches_grid(cx in -1.5..1.5f64, cy in -1.5..1.5f64, h in 0.1..1.5f64, th in -PI..PI) {
        let (c, s) = (th.cos(), th.sin());
        let ctr = Vec2::new(cx, cy);
        let v: Vec<Vec2> = [(-1.0, -0.6), (1.0, -0.6), (0.7, 0.8), (-0.5, 1.0)]
            .iter()
            .map(|&(x, y)| ctr + Vec2::new(c * x - s * y, s * x + c * y) * h)
            .collect();
        let poly = ConvexPolygon::from_ccw(v.clone());
        let exact = convex_polygon_unit_disc_area(&v);
        let n = 600;
        let mut count = 0usize;
        for i in 0..n {
            for j in 0..n {
                let p = Vec2::new(-1.0 + (i as f64 + 0.5) * 2.0 / n as f64, -1.0 + (j as f64 + 0.5) * 2.0 / n as f64);
                if p.norm_squared() <= 1.0 && poly.contains(p, 0.0) {
                    count += 1;
                }
            }
        }
        let grid = count as f64 * 4.0 / (n * n) as f64;
        prop_assert!((exact - grid).abs() < 0.02, "exact {} grid {}", exact, grid);
    }
}

// ---- kernels ----

proptest! {
    #![proptest_config(ProptestConfig::with_cases(150))]

    /// The contact radius of a growing fan triangle is where the distance first reaches r
    /// (bisection on the monotone distance).
    #[test]
    fn contact_radius_matches_bisection(
        px in -6.0..6.0f64, py in -6.0..6.0f64, ax in -3.0..3.0f64, ay in -3.0..3.0f64,
        th in -PI..PI, r in 0.05..0.6f64,
    ) {
        let p = Vec2::new(px, py);
        let a = Vec2::new(ax, ay);
        let u = Vec2::new(th.cos(), th.sin());
        let tri_d2 = |rho: f64| {
            let v = u * rho;
            let (v1, v2) = if cross(a, v) >= 0.0 { (a, v) } else { (v, a) };
            if cross(v1, v2).abs() < 1e-12 {
                return seg_dist2(p, Vec2::zeros(), a).min(seg_dist2(p, Vec2::zeros(), v)).min(seg_dist2(p, a, v));
            }
            fan_triangle_dist2(p, v1, v2)
        };
        // Only configurations that start clear (the expansion's invariant), triangle < pi.
        prop_assume!(tri_d2(0.0) > r * r * 1.0001);
        let got = contact_radius(p, a, u, r);
        let hi = 30.0;
        if tri_d2(hi) >= r * r {
            prop_assert!(got >= hi - 1e-9 || (got.is_finite() && tri_d2(got) >= r * r * (1.0 - 1e-9)),
                "no contact expected below {}, got {}", hi, got);
        } else {
            let (mut lo, mut up) = (0.0, hi);
            for _ in 0..200 {
                let m = 0.5 * (lo + up);
                if tri_d2(m) < r * r { up = m } else { lo = m }
            }
            prop_assert!((got - lo).abs() < 1e-7, "contact {} bisection {}", got, lo);
        }
    }
}

// ---- the stage on hand-made scans ----

#[test]
fn all_max_range_is_bounded_by_the_ring() {
    let mut fs = FreeSpace::with_params(params(0.25));
    let a = Vec2::new(0.0, 0.0);
    let b = Vec2::new(2.0, 0.0);
    let sa = scan_of(a, vec![8.0; 360], 8.0);
    let sb = scan_of(b, vec![8.0; 360], 8.0);
    let out = fs.compute_pair(a, b, Some(&sa), Some(&sb), false);
    assert!(
        out.flags.all_max_range && !out.flags.blocked && !out.flags.lp_infeasible,
        "{:?}",
        out.flags
    );
    assert!(out.polygon.is_convex(1e-9));
    assert!(out.polygon.contains(a, 1e-9) && out.polygon.contains(b, 1e-9));
    // Within the expansion limit of the centre, and at least drone_radius inside the ring.
    for v in &out.polygon.vertices {
        assert!((v - Vec2::new(1.0, 0.0)).norm() <= 8.0 + 1e-9);
    }
    let mut merged = Vec::new();
    merge_scans(Some(&sa), Some(&sb), &mut merged);
    for m in &merged {
        assert!(poly_dist(&out.polygon, m.point) >= 0.25 - 1e-9);
    }
    // A large polygon: more than 80 % of the disc of radius 7.
    assert!(out.area > 0.8 * PI * 49.0, "area {}", out.area);
    let e = out.ellipse.expect("ellipse");
    assert!(e.semi_axes().0 >= e.semi_axes().1 - 1e-12);
}

#[test]
fn reading_on_the_tether_blocks_the_pair() {
    let mut fs = FreeSpace::with_params(params(0.25));
    let a = Vec2::new(0.0, 0.0);
    let b = Vec2::new(2.0, 0.0);
    // Beam 0 of a (direction +x) hits at 1 m: on the tether.
    let mut ranges = vec![8.0; 360];
    ranges[0] = 1.0;
    let sa = scan_of(a, ranges, 8.0);
    let sb = scan_of(b, vec![8.0; 360], 8.0);
    for shrink in [false, true] {
        let out = fs.compute_pair(a, b, Some(&sa), Some(&sb), shrink);
        assert!(
            out.flags.lp_infeasible && out.flags.blocked && out.ellipse.is_none(),
            "{:?}",
            out.flags
        );
        assert!(!out.flags.is_safe());
        assert!(out.polygon.is_convex(1e-9));
        assert!(out.polygon.contains(a, 1e-9) && out.polygon.contains(b, 1e-9));
    }
    // A reading 0.1 m beside the tether: LP feasible, but still blocked.
    let mut ranges = vec![8.0; 360];
    ranges[6] = 1.0 / (6.0f64.to_radians()).cos();
    let sa = scan_of(a, ranges, 8.0);
    let out = fs.compute_pair(a, b, Some(&sa), Some(&sb), false);
    assert!(
        !out.flags.lp_infeasible && out.flags.blocked,
        "{:?}",
        out.flags
    );
    assert!(out.polygon.contains(a, 1e-9) && out.polygon.contains(b, 1e-9));
}

#[test]
fn coincident_drones() {
    let mut fs = FreeSpace::with_params(params(0.25));
    let world = [Ellipse::new(Vec2::new(2.0, 1.0), 0.5, 0.8, 0.3)];
    let lidar = Lidar::new(&LidarParams::default());
    for b in [Vec2::new(0.0, 0.0), Vec2::new(3e-7, -2e-7)] {
        let a = Vec2::zeros();
        let sa = lidar.scan(a, &world, 0, 1);
        let sb = lidar.scan(b, &world, 0, 2);
        for shrink in [false, true] {
            let out = fs.compute_pair(a, b, Some(&sa), Some(&sb), shrink);
            assert!(
                out.flags.degenerate_pair && !out.flags.blocked,
                "{:?}",
                out.flags
            );
            assert!(out.polygon.is_convex(1e-9));
            assert!(out.polygon.contains(a, 1e-12) && out.polygon.contains(b, 1e-12));
            // The x axis: the ellipse is axis-aligned.
            assert_eq!(out.ellipse.map(|e| e.angle()), Some(0.0));
            assert!(polygon_ellipse_overlap_area(&out.polygon.vertices, &world[0]) <= 1e-12);
        }
    }
}

/// The pair that locked a generated mission (`latency --ticks 2000 --drones 3`, tick 500):
/// drone a 0.41 m from the left side of thesis ellipse 1, open space behind drone b. The
/// hull seed's straight runs used to stop the expansion at once: 0.89 m², both drones on
/// the boundary, exactly `d_min` apart, and the MPC infeasible for 1500 ticks. The seed
/// now also keeps room around the tether, so neither drone is on the boundary.
#[test]
fn a_hull_seed_beside_an_obstacle_still_expands() {
    let mut fs = FreeSpace::with_params(params(0.25));
    let world = thesis_known();
    let a = Vec2::new(1.8836632629399066, 3.7455853961047114);
    let b = Vec2::new(0.6806551927109766, 2.849593452896727);
    let lidar = Lidar::new(&LidarParams::default());
    let sa = lidar.scan(a, &world, 0, 1);
    let sb = lidar.scan(b, &world, 0, 2);
    for shrink in [false, true] {
        let out = fs.compute_pair(a, b, Some(&sa), Some(&sb), shrink);
        assert!(out.flags.hull_seed && !out.flags.blocked, "{:?}", out.flags);
        assert!(out.polygon.is_convex(1e-9));
        assert!(out.area > 15.0, "shrink {shrink}: area {}", out.area);
        // Room around drone a, beside the obstacle (the hexagon of the seed), and more
        // around drone b, on the open side.
        assert!(
            out.polygon.max_violation(a) < -0.02,
            "shrink {shrink}: a {} inside",
            -out.polygon.max_violation(a)
        );
        assert!(
            out.polygon.max_violation(b) < -0.3,
            "shrink {shrink}: b {} inside",
            -out.polygon.max_violation(b)
        );
        // Still clear of every reading by drone_radius.
        let mut merged = Vec::new();
        merge_scans(Some(&sa), Some(&sb), &mut merged);
        for m in &merged {
            assert!(poly_dist(&out.polygon, m.point) >= 0.25 - 1e-9);
        }
    }
}

#[test]
fn shrink_is_limited_next_to_an_obstacle() {
    let mut fs = FreeSpace::with_params(params(0.25));
    // An obstacle 0.45 m beside drone a: the shrink by 0.5 would cut a out.
    let a = Vec2::new(0.0, 0.0);
    let b = Vec2::new(3.0, 0.0);
    let world = [Ellipse::new(Vec2::new(0.0, 1.45), 1.0, 1.0, 0.0)];
    let lidar = Lidar::new(&LidarParams::default());
    let sa = lidar.scan(a, &world, 0, 1);
    let sb = lidar.scan(b, &world, 0, 2);
    let out = fs.compute_pair(a, b, Some(&sa), Some(&sb), true);
    assert!(
        out.flags.shrunk && out.flags.shrink_limited && !out.flags.blocked,
        "{:?}",
        out.flags
    );
    assert!(out.polygon.contains(a, 1e-9) && out.polygon.contains(b, 1e-9));
    assert!(out.polygon.is_convex(1e-9));
    let full = fs.compute_pair(a, b, Some(&sa), Some(&sb), false);
    assert!(out.area < full.area);
    // Far from everything the shrink is complete: every edge moved by d_emergency.
    let c = Vec2::new(10.0, 0.0);
    let far = fs.compute_pair(
        a + c,
        b + c,
        Some(&lidar.scan(a + c, &[], 0, 1)),
        Some(&lidar.scan(b + c, &[], 0, 2)),
        true,
    );
    assert!(far.flags.shrunk && !far.flags.shrink_limited);
}

#[test]
fn clarabel_path_matches_the_exact_path() {
    let world = thesis_known();
    let lp = LidarParams::default();
    let lidar = Lidar::new(&lp);
    let (a, b) = (Vec2::new(3.0, 0.0), Vec2::new(1.5, 0.0));
    let sa = lidar.scan(a, &world, 0, 1);
    let sb = lidar.scan(b, &world, 0, 2);
    let exact =
        FreeSpace::new(&Params::default(), &lp).compute_pair(a, b, Some(&sa), Some(&sb), true);
    let mut p = FreeSpaceParams::new(&Params::default(), &lp);
    p.lp = LpMethod::Clarabel;
    let clar = FreeSpace::with_params(p).compute_pair(a, b, Some(&sa), Some(&sb), true);
    let (ea, eb) = (
        exact.ellipse.expect("exact"),
        clar.ellipse.expect("clarabel"),
    );
    assert!((ea.semi_axes().0 - eb.semi_axes().0).abs() < 1e-6);
    assert!((ea.semi_axes().1 - eb.semi_axes().1).abs() < 1e-6);
    assert_eq!(exact.flags, clar.flags);
    assert!(
        (exact.area - clar.area).abs() < 1e-3 * exact.area,
        "{} {}",
        exact.area,
        clar.area
    );
}

// ---- the reference expansion (literal epsilon steps) ----

fn star_dist2(rays: &[Vec2], rad: &[f64], p: Vec2) -> f64 {
    let np = rays.len();
    (0..np)
        .map(|j| fan_triangle_dist2(p, rays[j] * rad[j], rays[(j + 1) % np] * rad[(j + 1) % np]))
        .fold(f64::INFINITY, f64::min)
}

fn star_convex(rays: &[Vec2], rad: &[f64]) -> bool {
    let np = rays.len();
    (0..np).all(|i| {
        let a = rays[(i + np - 1) % np] * rad[(i + np - 1) % np];
        let b = rays[i] * rad[i];
        let c = rays[(i + 1) % np] * rad[(i + 1) % np];
        // Hull seeds have collinear vertices: allow rounding.
        cross(b - a, c - b) >= -1e-12
    })
}

/// The thesis's procedure, literally: move one vertex by epsilon, check the whole polygon
/// against every reading, move back and freeze on a reading, stop on convexity.
fn expand_reference(rays: &[Vec2], w: &mut Work, eps: f64, cap: f64, r: f64) {
    let np = rays.len();
    loop {
        let mut moved = false;
        for i in 0..np {
            while !w.frozen[i] {
                let cand = w.base[i] + (w.steps[i] + 1) as f64 * eps;
                if cand > cap {
                    w.frozen[i] = true;
                    break;
                }
                let mut rad = w.rad.clone();
                rad[i] = cand;
                if w.pts.iter().any(|&p| star_dist2(rays, &rad, p) < r * r) {
                    w.frozen[i] = true;
                    break;
                }
                if !star_convex(rays, &rad) {
                    break;
                }
                w.steps[i] += 1;
                w.rad[i] = cand;
                moved = true;
            }
        }
        if !moved {
            break;
        }
    }
}

/// A world of the comparisons of the stage with its references below: ellipses, all seen by
/// the LiDAR, and a pair clear of them.
#[derive(Clone, Debug)]
struct World {
    obstacles: Vec<Ellipse>,
    a: Vec2,
    b: Vec2,
}

/// [`World`]s of `n` ellipses (centres in `[0, size]^2`, semi-axes in `semi`, any angle) and
/// a pair drawn in them until one fits: both drones in the box, the tether `len` long, the
/// nearest ellipse to the drones and the tether farther than `clear.0` and nearer than
/// `clear.1` (infinite: no bound). The free space's seeded benchmark worlds are stem-bench's
/// (`stem_bench::worlds`, which stem-core cannot depend on); the tests of the stage's public
/// guarantees on them are in `bench/tests/freespace.rs`.
fn arb_world(
    n: usize,
    size: f64,
    semi: (f64, f64),
    clear: (f64, f64),
    len: (f64, f64),
) -> impl Strategy<Value = World> {
    let ellipse = (
        0.0..size,
        0.0..size,
        semi.0..semi.1,
        semi.0..semi.1,
        -PI..PI,
    )
        .prop_map(|(x, y, ea, eb, angle)| Ellipse::new(Vec2::new(x, y), ea, eb, angle));
    prop::collection::vec(ellipse, n).prop_flat_map(move |obstacles| {
        let pair = (0.0..size, 0.0..size, 0.0..TAU, len.0..len.1).prop_map(|(x, y, th, l)| {
            let a = Vec2::new(x, y);
            (a, a + Vec2::new(th.cos(), th.sin()) * l)
        });
        let fits = obstacles.clone();
        let fit = move |&(a, b): &(Vec2, Vec2)| {
            let inside = |p: Vec2| p.x >= 0.0 && p.y >= 0.0 && p.x <= size && p.y <= size;
            let near = fits
                .iter()
                .map(|e| {
                    e.signed_distance(a)
                        .min(e.signed_distance(b))
                        .min(e.segment_distance(a, b))
                })
                .fold(f64::INFINITY, f64::min);
            inside(b) && near > clear.0 && near < clear.1
        };
        pair.prop_filter("a pair in the box at its distance from the ellipses", fit)
            .prop_map(move |(a, b)| World {
                obstacles: obstacles.clone(),
                a,
                b,
            })
    })
}

fn run_with(
    fs: &mut FreeSpace,
    world: &World,
    lidar: &Lidar,
    shrink: bool,
    e: Expander,
) -> (PairPolygon, Vec<u32>) {
    let sa = lidar.scan(world.a, &world.obstacles, 0, 1);
    let sb = lidar.scan(world.b, &world.obstacles, 0, 2);
    if fs.pool.is_empty() {
        fs.pool.push(Default::default());
    }
    let FreeSpace {
        params, rays, pool, ..
    } = fs;
    let (beams, work) = &mut pool[0];
    let out = build_pair(
        params,
        rays,
        beams,
        work,
        world.a,
        world.b,
        Some(&sa),
        Some(&sb),
        shrink,
        e,
    );
    (out, work.steps.clone())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// The fast expansion (exact contact radii, one evaluation per vertex and pass) takes
    /// exactly the steps of the literal epsilon stepping.
    #[test]
    fn fast_expansion_equals_literal_stepping(world in arb_world(6, 12.0, (0.3, 1.5), (0.3, f64::INFINITY), (1.0, 4.0)), np in 4usize..12, eps in 0.15..0.4f64) {
        let lidar = Lidar::new(&LidarParams { rays: 90, range: 5.0, ..LidarParams::default() });
        let mut fs = FreeSpace::with_params(FreeSpaceParams { np, epsilon: eps, expansion_limit: 5.0, ..params(0.25) });
        let (fast, fast_steps) = run_with(&mut fs, &world, &lidar, false, expand);
        let (slow, slow_steps) = run_with(&mut fs, &world, &lidar, false, expand_reference);
        prop_assert_eq!(&fast_steps, &slow_steps);
        prop_assert!((fast.area - slow.area).abs() < 1e-12);
    }
}

// ---- the thesis-known world, tick by tick ----

/// Thesis table 4.1.
fn thesis_known() -> Vec<Ellipse> {
    crate::scenario::thesis_table_4_1()
}

/// Pairs built in parallel (issue 23) are the pairs built one after the other: 16 drones at
/// 1440 beams (past [`PARALLEL_WORK`]) in a pool of one thread, in one of four, and from a
/// thread outside every pool.
#[test]
fn parallel_pairs_do_not_depend_on_the_thread_count() {
    let world = thesis_known();
    let lp = LidarParams {
        rays: 1440,
        ..LidarParams::default()
    };
    let lidar = Lidar::new(&lp);
    let gs = Vec2::zeros();
    let pos: Vec<Vec2> = (0..16)
        .map(|i| Vec2::new(0.6 + 0.8 * i as f64, 0.4 + 0.35 * (i % 5) as f64))
        .collect();
    assert!(pos.len() * lp.rays >= PARALLEL_WORK);
    let scans: Vec<Scan> = pos
        .iter()
        .enumerate()
        .map(|(i, p)| lidar.scan(*p, &world, 3, i + 1))
        .collect();
    let gs_scan = lidar.scan(gs, &world, 3, 0);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a pool");
        let mut fs = FreeSpace::new(&Params::default(), &lp);
        pool.install(|| fs.compute(&pos, gs, &scans, Some(&gs_scan), &[true; 16]))
    };
    let one = run(1);
    assert_eq!(one.len(), 16);
    assert_eq!(one, run(4));
    // Called from a thread outside any pool (the calling thread takes pairs too, the global
    // pool's helpers as they wake), again and again, whoever takes which pair.
    let mut fs = FreeSpace::new(&Params::default(), &lp);
    for _ in 0..4 {
        assert_eq!(
            fs.compute(&pos, gs, &scans, Some(&gs_scan), &[true; 16]),
            one
        );
    }
    // With the helpers woken ahead (the stage then splits from WARM_PARALLEL_WORK on): the
    // same polygons, and for three pairs (below PARALLEL_WORK) the same as one after another.
    for _ in 0..4 {
        fs.wake_helpers();
        assert_eq!(
            fs.compute(&pos, gs, &scans, Some(&gs_scan), &[true; 16]),
            one
        );
    }
    assert!(3 * lp.rays < PARALLEL_WORK && 3 * lp.rays >= WARM_PARALLEL_WORK);
    let three = |fs: &mut FreeSpace| fs.compute(&pos[..3], gs, &scans[..3], None, &[true; 3]);
    let in_turn = three(&mut FreeSpace::new(&Params::default(), &lp));
    assert_eq!(in_turn.len(), 3);
    let mut fs = FreeSpace::new(&Params::default(), &lp);
    assert_eq!(three(&mut fs), in_turn);
    for _ in 0..4 {
        fs.wake_helpers();
        assert_eq!(three(&mut fs), in_turn);
    }
    // And the stage for one pair gives the same polygon as the pair of the chain.
    let mut fs = FreeSpace::new(&Params::default(), &lp);
    let p = pair_input(5, &pos, gs, &scans, Some(&gs_scan));
    assert_eq!(fs.compute_pair(p.a, p.b, p.scan_a, p.scan_b, true), one[5]);
}

#[test]
fn thesis_known_chain_never_overlaps_an_obstacle() {
    let world = thesis_known();
    let lp = LidarParams::default();
    let lidar = Lidar::new(&lp);
    let mut fs = FreeSpace::new(&Params::default(), &lp);
    let gs = Vec2::zeros();
    let start = [
        Vec2::new(3.0, 0.0),
        Vec2::new(1.5, 0.0),
        Vec2::new(0.5, 1.5),
    ];
    // Translate the chain along +x by 5 cm per tick for 120 ticks (6 m): it passes under
    // obstacle 1 and towards obstacle 3 while staying clear of everything.
    let mut min_clear = f64::INFINITY;
    for tick in 0..=120u64 {
        let shift = Vec2::new(0.05 * tick as f64, 0.0);
        let pos: Vec<Vec2> = start.iter().map(|p| p + shift).collect();
        let ends: Vec<(Vec2, Vec2)> = (0..3)
            .map(|j| (pos[j], if j + 1 < 3 { pos[j + 1] } else { gs }))
            .collect();
        for (p, q) in &ends {
            for e in &world {
                min_clear = min_clear.min(e.segment_distance(*p, *q));
            }
        }
        let scans: Vec<Scan> = pos
            .iter()
            .enumerate()
            .map(|(i, p)| lidar.scan(*p, &world, tick, i + 1))
            .collect();
        let gs_scan = lidar.scan(gs, &world, tick, 0);
        for shrink in [false, true] {
            let out = fs.compute(&pos, gs, &scans, Some(&gs_scan), &[shrink; 3]);
            assert_eq!(out.len(), 3);
            for (j, pp) in out.iter().enumerate() {
                assert!(!pp.flags.blocked, "tick {tick} pair {j}: {:?}", pp.flags);
                assert!(
                    pp.polygon.contains(ends[j].0, 1e-9) && pp.polygon.contains(ends[j].1, 1e-9)
                );
                for (k, e) in world.iter().enumerate() {
                    let ov = polygon_ellipse_overlap_area(&pp.polygon.vertices, e);
                    assert!(
                        ov <= 1e-12,
                        "tick {tick} pair {j} overlaps obstacle {k} by {ov}"
                    );
                }
            }
        }
    }
    // The script is meaningful: the chain came within 1.5 m of an obstacle.
    assert!(
        min_clear > 0.25 && min_clear < 1.5,
        "min clearance {min_clear}"
    );
}

/// The GS without a LiDAR: the last pair uses drone Nd's readings only.
#[test]
fn ground_station_without_lidar() {
    let world = thesis_known();
    let lp = LidarParams::default();
    let lidar = Lidar::new(&lp);
    let mut fs = FreeSpace::new(&Params::default(), &lp);
    let pos = [
        Vec2::new(3.0, 0.0),
        Vec2::new(1.5, 0.0),
        Vec2::new(0.5, 1.5),
    ];
    let scans: Vec<Scan> = pos
        .iter()
        .enumerate()
        .map(|(i, p)| lidar.scan(*p, &world, 0, i + 1))
        .collect();
    let out = fs.compute(&pos, Vec2::zeros(), &scans, None, &[true; 3]);
    let last = &out[2];
    assert!(!last.flags.blocked && last.polygon.contains(Vec2::zeros(), 1e-9));
    for e in &world {
        assert!(polygon_ellipse_overlap_area(&last.polygon.vertices, e) <= 1e-12);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    /// The pruned LP walk gives the unpruned walk's answer bit for bit (issue 23): random
    /// readings around a tether, as dense as 1440-beam scans of two drones, with duplicates,
    /// readings on the axes and mirror images (ties between lines).
    #[test]
    fn the_pruned_lp_walk_is_the_full_walk_bit_for_bit(
        seed in 0u64..u64::MAX,
        n in 64usize..3000,
        half in 0.0..4.0f64,
        spread in 0.5..9.0f64,
        q in 0.5..1.5f64,
    ) {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut pts: Vec<Vec2> = Vec::with_capacity(n);
        while pts.len() < n {
            let p = Vec2::new(rng.random_range(-spread..spread), rng.random_range(-spread..spread));
            // Never on the open segment between the drones (the LP is infeasible there).
            if p.y.abs() < 1e-3 && p.x.abs() <= half {
                continue;
            }
            match rng.random_range(0..10) {
                0 => pts.push(Vec2::new(p.x, 0.0).map(|v| if v.abs() <= half { half + 0.5 } else { v })),
                // Almost on the axis beyond a drone: lines of huge terms (chain-4's pair 2).
                4 if rng.random_range(0..4) == 0 => {
                    let x = if p.x.abs() <= half { half + 0.5 } else { p.x.abs() };
                    let y = 10f64.powf(rng.random_range(-10.0..-1.0));
                    pts.push(Vec2::new(x * p.x.signum(), y * p.y.signum()));
                }
                1 => { pts.push(p); pts.push(p); }
                2 => { pts.push(p); pts.push(Vec2::new(-p.x, p.y)); pts.push(Vec2::new(p.x, -p.y)); }
                // A ring of readings at one distance (a round obstacle all around).
                3 => { let a: f64 = rng.random_range(0.0..TAU); pts.push(Vec2::new(a.cos(), a.sin()) * spread); }
                // Straight across the midpoint: a line of slope -0.0, beside k_min's +0.0.
                5 if p.y.abs() >= 1e-3 => pts.push(Vec2::new(0.0, p.y)),
                // Twice as far on the same bearing: the same slope to the last bit, another
                // intercept (the slope-sorted walk's ties).
                6 => { pts.push(p); pts.push(p * 2.0); }
                _ => pts.push(p),
            }
        }
        let mut scratch = LpScratch::default();
        let pruned = lp_exact(&pts, half, q, K_MIN, &mut scratch);
        let full = lp_exact_unpruned(&pts, half, q, K_MIN);
        let no_dominance = lp_exact_with(&pts, half, q, K_MIN, &mut scratch, false);
        prop_assert_eq!(no_dominance, full);
        prop_assert_eq!(pruned.map(|s| (s.k1.to_bits(), s.k2.to_bits())), full.map(|s| (s.k1.to_bits(), s.k2.to_bits())));
        // And the pruned walk itself answered (no fallback), whatever the line count.
        if let Some((lo, hi)) = lp_lines(&pts, half, q, K_MIN, &mut scratch.lines) {
            let direct = walk_pruned(&mut scratch, lo, hi);
            prop_assert!(direct.is_some(), "the pruned walk fell back");
            prop_assert_eq!(direct, full);
            prop_assert!(scratch.prune.kept.len() <= scratch.lines.len());
            // The dominance filter answers too when every line is tame, with the same bits,
            // from fewer lines.
            let tame = scratch.lines.iter().all(|&(c, m)| c.abs() + (m * hi).abs() <= lp::TAME_TERMS);
            let undominated = walk_undominated(&pts, &mut scratch, lo, hi);
            prop_assert_eq!(undominated.is_some(), tame, "the dominance filter fell back");
            if tame {
                prop_assert_eq!(undominated, full);
                prop_assert!(scratch.undominated.len() <= scratch.lines.len());
            }
        }
        // And on the tame readings alone (most of the sets above have a near-axis one).
        let h2 = if half > 0.0 { 1.0 / (half * half) } else { f64::INFINITY };
        let tame_pts: Vec<Vec2> = pts
            .iter()
            .copied()
            .filter(|p| p.y == 0.0 || (1.0 + p.x * p.x * h2) / (p.y * p.y) <= lp::TAME_TERMS)
            .collect();
        if let Some((lo, hi)) = lp_lines(&tame_pts, half, q, K_MIN, &mut scratch.lines) {
            let reference = lp_exact_unpruned(&tame_pts, half, q, K_MIN);
            // The bound k2 >= q^2 k1 is tame unless the tether is shorter than about 1 mm.
            let tame = scratch.lines.iter().all(|&(c, m)| c.abs() + (m * hi).abs() <= lp::TAME_TERMS);
            let undominated = walk_undominated(&tame_pts, &mut scratch, lo, hi);
            prop_assert_eq!(undominated.is_some(), tame, "the dominance filter fell back");
            if tame {
                prop_assert_eq!(undominated, reference);
            }
        }
    }
}

/// The stage with every reading and every LP line: the reference of the shortcuts.
fn reference_stage(params: FreeSpaceParams, pairs: usize) -> FreeSpace {
    let mut fs = FreeSpace::with_params(params);
    fs.pool.resize_with(pairs, Default::default);
    for (_, w) in &mut fs.pool {
        w.reference = true;
    }
    fs
}

/// The shortcuts leave every polygon of the scenario files' flights as it was: each tick's
/// scans of the first 150 ticks of every `launch/scenarios/*.toml`, the stage against its
/// reference, every pair, bit for bit (issue 23; chain-4's pair 2 on tick 1 has a reading
/// 4e-9 m off the tether's axis, whose LP line of huge terms once misled a shortcut).
#[test]
fn the_shortcuts_leave_the_scenario_files_polygons_as_they_were() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/scenarios");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("launch/scenarios")
        .map(|e| e.expect("a directory entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 11, "{dir:?}");
    let mut compared = 0usize;
    for f in &files {
        let sc = crate::scenario::Scenario::load(f).expect("a scenario file");
        let mut stack = crate::sim::Stack::new(&sc);
        let mut fast = FreeSpace::for_scenario(&sc);
        let mut slow = reference_stage(fast.params().clone(), sc.nd());
        for _ in 0..150 {
            if stack.finished().is_some() {
                break;
            }
            stack.tick(&crate::sim::NoClock, &mut |_, _| {});
            let (scans, gs) = stack.last_scans();
            let pos: Vec<Vec2> = scans.iter().map(|s| s.origin).collect();
            if pos.len() != sc.nd() {
                continue;
            }
            let shrink: Vec<bool> = (0..sc.nd()).map(|j| j % 2 == 0).collect();
            let gsp = sc.ground_station;
            let a = fast.compute(&pos, gsp, scans, gs, &shrink);
            let b = slow.compute(&pos, gsp, scans, gs, &shrink);
            for (x, y) in a.iter().zip(&b) {
                assert_eq!(x.polygon.vertices, y.polygon.vertices, "{f:?}");
                assert_eq!((x.ellipse, x.flags), (y.ellipse, y.flags), "{f:?}");
                compared += 1;
            }
        }
    }
    assert!(compared > 3000, "{compared}");
}

/// The stage equals its reference (every reading in the growth and the final check, every
/// LP line) on every pair of 150 random worlds, 60 like the benchmark set and 90 drawn tighter
/// (blocked, reduced and hull-seeded pairs), at 360, 720 and 1440 beams, with and without the
/// shrink (issue 23): the same vertices bit for bit, the same ellipse, flags, area and
/// clearance, and the same reading clearance wherever it is below the clearance.
#[test]
fn the_shortcuts_leave_every_polygon_as_it_was() {
    use proptest::strategy::ValueTree;
    // 8 ellipses in 20 m, the pair 0.3 m clear (the benchmark set's kind); 14 ellipses, 0.26 m
    // clear (tight); 14, 0.02 m clear (touching); 14, the pair 0.26-0.3 m from the nearest
    // (grazing: reduced pairs with the clearance margin of 0.05 m, rare in the others).
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let mut worlds = Vec::new();
    let kinds = [
        (8, (0.3, f64::INFINITY), 60),
        (14, (0.26, f64::INFINITY), 40),
        (14, (0.02, f64::INFINITY), 40),
        (14, (0.26, 0.3), 10),
    ];
    for (n, clear, count) in kinds {
        let strategy = arb_world(n, 20.0, (0.3, 2.0), clear, (1.0, 6.0));
        for _ in 0..count {
            let tree = strategy.new_tree(&mut runner).expect("a world");
            worlds.push(tree.current());
        }
    }
    let mut seen = PolygonFlags::default();
    let mut undominated = 0usize;
    for rays in [360usize, 720, 1440] {
        let lp = LidarParams {
            rays,
            ..LidarParams::default()
        };
        let lidar = Lidar::new(&lp);
        let mut prm = FreeSpaceParams::new(&Params::default(), &lp);
        prm.clearance_margin = 0.05;
        let mut fast = FreeSpace::with_params(prm.clone());
        let mut slow = FreeSpace::with_params(prm.clone());
        slow.pool.push(Default::default());
        slow.pool[0].1.reference = true;
        for w in &worlds {
            let sa = lidar.scan(w.a, &w.obstacles, 0, 1);
            let sb = lidar.scan(w.b, &w.obstacles, 0, 2);
            for shrink in [false, true] {
                let f = fast.compute_pair(w.a, w.b, Some(&sa), Some(&sb), shrink);
                let s = slow.compute_pair(w.a, w.b, Some(&sa), Some(&sb), shrink);
                assert_eq!(
                    f.polygon.vertices, s.polygon.vertices,
                    "{rays} beams, {w:?}"
                );
                assert_eq!(f.ellipse, s.ellipse);
                assert_eq!(f.flags, s.flags);
                assert_eq!(f.area.to_bits(), s.area.to_bits());
                assert_eq!(f.clearance.to_bits(), s.clearance.to_bits());
                if s.reading_clearance < s.clearance || f.reading_clearance < f.clearance {
                    assert_eq!(f.reading_clearance.to_bits(), s.reading_clearance.to_bits());
                } else {
                    assert!(f.reading_clearance >= s.reading_clearance);
                }
                seen.blocked |= s.flags.blocked;
                seen.reduced |= s.flags.reduced;
                seen.hull_seed |= s.flags.hull_seed;
            }
            undominated += fast.pool[0].1.lp.undominated.len();
        }
    }
    // The worlds reach the stage's rarer paths, and the LP filter had work to do.
    assert!(seen.blocked && seen.reduced && seen.hull_seed, "{seen:?}");
    assert!(undominated > 0);
}
