//! The free-space stages on the seeded random worlds of [`stem_bench::worlds`], through
//! stem-core's public API: the thesis's polygons keep every guarantee on random worlds seen by
//! the real LiDAR, the benchmark set's mean area (`benchmark_worlds(1, 200)`), and the
//! corridor's polygons against the thesis's on the varied worlds.

use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use stem_bench::worlds::{WorldSpec, benchmark_worlds, random_world, varied_worlds};
use stem_core::Vec2;
use stem_core::freespace::corridor::Corridor;
use stem_core::freespace::{
    FreeSpace, FreeSpaceParams, LpMethod, PolygonFlags, merge_scans, polygon_distance,
    polygon_ellipse_overlap_area,
};
use stem_core::geometry::ConvexPolygon;
use stem_core::lidar::{Lidar, Scan};
use stem_core::scenario::{LidarParams, Params};

/// Exact distance from `p` to a convex polygon (0 inside).
fn poly_dist(poly: &ConvexPolygon, p: Vec2) -> f64 {
    if poly.max_violation(p) <= 0.0 {
        return 0.0;
    }
    let n = poly.vertices.len();
    (0..n)
        .map(|i| {
            stem_core::geometry::point_segment_distance(
                p,
                poly.vertices[i],
                poly.vertices[(i + 1) % n],
            )
        })
        .fold(f64::INFINITY, f64::min)
}

#[derive(Clone, Debug)]
struct Case {
    seed: u64,
    obstacles: usize,
    np: usize,
    eps: f64,
    q: f64,
    drone_radius: f64,
    d_emergency: f64,
    rays: usize,
    range: f64,
    b_scans: bool,
    noise_std: f64,
}

fn arb_case() -> impl Strategy<Value = Case> {
    (
        any::<u64>(),
        0usize..14,
        3usize..25,
        0.05..0.3f64,
        0.5..2.0f64,
        0.05..0.4f64,
        0.0..0.8f64,
        prop::sample::select(vec![120usize, 360, 720]),
        6.0..10.0f64,
        any::<bool>(),
        prop::sample::select(vec![0.0, 0.0, 0.03]),
    )
        .prop_map(
            |(
                seed,
                obstacles,
                np,
                eps,
                q,
                drone_radius,
                d_emergency,
                rays,
                range,
                b_scans,
                noise_std,
            )| {
                Case {
                    noise_std,
                    seed,
                    obstacles,
                    np,
                    eps,
                    q,
                    drone_radius,
                    d_emergency,
                    rays,
                    range,
                    b_scans,
                }
            },
        )
}

/// Checks every guarantee of one pair; returns the area.
fn check_pair(
    fs: &mut FreeSpace,
    a: Vec2,
    b: Vec2,
    sa: &Scan,
    sb: Option<&Scan>,
) -> Result<f64, TestCaseError> {
    let p = fs.params().clone();
    let r = p.clearance();
    let full = fs.compute_pair(a, b, Some(sa), sb, false);
    let shrunk = fs.compute_pair(a, b, Some(sa), sb, true);
    let mut merged = Vec::new();
    merge_scans(Some(sa), sb, &mut merged);
    prop_assert!(!full.flags.blocked, "safe pair blocked: {:?}", full.flags);
    let centre = (a + b) * 0.5;
    let cap = p.expansion_limit.max(0.5 * (b - a).norm());
    for out in [&full, &shrunk] {
        let poly = &out.polygon;
        prop_assert!(poly.is_convex(1e-9), "not convex: {:?}", poly.vertices);
        prop_assert_eq!(poly.halfspaces.len(), poly.vertices.len());
        for t in [0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0] {
            let s = a + (b - a) * t;
            prop_assert!(
                poly.contains(s, 1e-9),
                "segment point {} outside: {}",
                t,
                poly.max_violation(s)
            );
        }
        for v in &poly.vertices {
            prop_assert!((v - centre).norm() <= cap + 1e-9);
        }
        prop_assert!(out.area > 0.0 && (out.area - poly.area()).abs() < 1e-12);
    }
    // Encumbrance: every merged reading at least drone_radius from the polygon; after a
    // complete shrink, drone_radius + d_emergency.
    let extra = if shrunk.flags.shrunk && !shrunk.flags.shrink_limited {
        p.d_emergency
    } else {
        0.0
    };
    for m in &merged {
        let d = poly_dist(&full.polygon, m.point);
        prop_assert!(d >= r - 1e-9, "reading {:?} at {} < {}", m, d, r);
        let d = poly_dist(&shrunk.polygon, m.point);
        prop_assert!(
            d >= r + extra - 1e-9,
            "shrunk: reading {:?} at {} < {}",
            m,
            d,
            r + extra
        );
    }
    prop_assert!(shrunk.area <= full.area + 1e-9);
    Ok(full.area)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    /// Convex, contains the pair and its tether, every merged reading at least drone_radius
    /// outside (plus d_emergency after a complete shrink), within the expansion limit.
    #[test]
    fn polygon_invariants(c in arb_case()) {
        let mut rng = ChaCha8Rng::seed_from_u64(c.seed);
        let spec = WorldSpec {
            obstacles: c.obstacles,
            size: 16.0,
            semi_axes: (0.2, 2.5),
            // Noisy hits come closer than the obstacles: 8 sigma.
            clearance: c.drone_radius + 0.02 + 8.0 * c.noise_std,
            length: (0.5, 6.0f64.min(c.range - 1.0)),
        };
        let world = random_world(&mut rng, &spec);
        let lidar = Lidar::new(&LidarParams {
            rays: c.rays,
            range: c.range,
            noise_std: c.noise_std,
            seed: c.seed,
            ..LidarParams::default()
        });
        let mut fs = FreeSpace::with_params(FreeSpaceParams {
            drone_radius: c.drone_radius,
            clearance_margin: 0.0,
            d_emergency: c.d_emergency,
            q: c.q,
            np: c.np,
            epsilon: c.eps,
            expansion_limit: c.range,
            lp: LpMethod::Exact,
        });
        let sa = lidar.scan(world.a, &world.obstacles, 0, 1);
        let sb = lidar.scan(world.b, &world.obstacles, 0, 2);
        check_pair(&mut fs, world.a, world.b, &sa, c.b_scans.then_some(&sb))?;
    }
}

/// The seeded benchmark set: every polygon valid; prints the mean area (compare methods
/// with `cargo test --release -p stem-bench --test freespace benchmark_set -- --nocapture`).
#[test]
fn benchmark_set_mean_area() {
    let worlds = benchmark_worlds(1, 200);
    assert_eq!(worlds, benchmark_worlds(1, 200), "the set is deterministic");
    let lp = LidarParams::default();
    let lidar = Lidar::new(&lp);
    let mut fs = FreeSpace::new(&Params::default(), &lp);
    let (mut full_sum, mut shrunk_sum, mut hull, mut limited) = (0.0, 0.0, 0, 0);
    for w in &worlds {
        let sa = lidar.scan(w.a, &w.obstacles, 0, 1);
        let sb = lidar.scan(w.b, &w.obstacles, 0, 2);
        let full = fs.compute_pair(w.a, w.b, Some(&sa), Some(&sb), false);
        let shrunk = fs.compute_pair(w.a, w.b, Some(&sa), Some(&sb), true);
        assert!(
            !full.flags.blocked
                && full.polygon.contains(w.a, 1e-9)
                && full.polygon.contains(w.b, 1e-9)
        );
        for e in &w.obstacles {
            assert!(polygon_ellipse_overlap_area(&full.polygon.vertices, e) <= 1e-12);
        }
        full_sum += full.area;
        shrunk_sum += shrunk.area;
        hull += full.flags.hull_seed as usize;
        limited += shrunk.flags.shrink_limited as usize;
    }
    let n = worlds.len() as f64;
    println!(
        "benchmark_worlds(1, 200): mean area {:.3} m^2 (after the d_emergency shrink {:.3} m^2); hull seeds {hull}, limited shrinks {limited}",
        full_sum / n,
        shrunk_sum / n
    );
    assert!(full_sum / n > 10.0);
    // Both seed paths are exercised by the set.
    assert!(hull > 0 && hull < worlds.len());
}

/// On random worlds (the benchmark set and tight ones), every polygon contains its pair,
/// keeps its clearance from every merged reading (never less than `drone_radius`), and
/// blocks exactly when the thesis's method does; the thesis's polygons are larger most of
/// the time (rectangles lose the room along the diagonals).
#[test]
fn corridor_polygons_are_safe_on_random_worlds() {
    let worlds = varied_worlds(2, 19);
    let p = FreeSpaceParams::new(&Params::default(), &LidarParams::default());
    let lidar = Lidar::new(&LidarParams::default());
    let mut corridor = Corridor::with_params(p.clone());
    let mut thesis = FreeSpace::with_params(p.clone());
    let (mut safe, mut smaller, mut seen) = (0usize, 0usize, PolygonFlags::default());
    for w in &worlds {
        let sa = lidar.scan(w.a, &w.obstacles, 0, 1);
        let sb = lidar.scan(w.b, &w.obstacles, 0, 2);
        for shrink in [false, true] {
            let c = corridor.compute_pair(w.a, w.b, Some(&sa), Some(&sb), shrink);
            let t = thesis.compute_pair(w.a, w.b, Some(&sa), Some(&sb), shrink);
            assert_eq!(c.polygon.vertices.len(), 4);
            assert!(c.polygon.contains(w.a, 1e-9) && c.polygon.contains(w.b, 1e-9));
            assert!(!c.flags.reading_violation, "{w:?}");
            assert_eq!(c.flags.blocked, t.flags.blocked, "{w:?}");
            assert_eq!(c.flags.reduced, t.flags.reduced, "{w:?}");
            seen.blocked |= c.flags.blocked;
            seen.reduced |= c.flags.reduced;
            seen.shrink_limited |= c.flags.shrink_limited;
            if c.flags.is_safe() {
                safe += 1;
                assert!(c.clearance >= p.physical_clearance());
                // Every merged reading, in the world, by the exact distance.
                let mut merged = Vec::new();
                merge_scans(Some(&sa), Some(&sb), &mut merged);
                for q in &merged {
                    let d = polygon_distance(&c.polygon, q.point, 1.0);
                    assert!(d >= c.clearance * (1.0 - 1e-6) - 1e-9, "{w:?}");
                }
                smaller += usize::from(c.area < t.area);
            }
        }
    }
    assert!(
        safe > 250 && seen.blocked && seen.reduced && seen.shrink_limited,
        "{safe} {seen:?}"
    );
    assert!(smaller * 3 > safe * 2, "{smaller} of {safe}");
}
