//! The seeded benchmark set of the free space: random worlds with a safe pair in each
//! (`cargo bench -p stem-bench --bench freespace` and the free-space tests of
//! `bench/tests/freespace.rs` use `benchmark_worlds(1, 200)`), and [`varied_worlds`], the
//! set with tighter worlds that reaches the stage's rarer paths.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;
use stem_core::Vec2;
use stem_core::geometry::Ellipse;

/// A random world and a safe pair in it.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchWorld {
    /// The obstacles (all seen by the LiDAR).
    pub obstacles: Vec<Ellipse>,
    /// First drone of the pair.
    pub a: Vec2,
    /// Second drone of the pair.
    pub b: Vec2,
}

/// How [`random_world`] draws a world.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldSpec {
    /// Number of ellipses.
    pub obstacles: usize,
    /// m, the world is the box `[0, size]^2` (ellipse centres and drones).
    pub size: f64,
    /// Semi-axes are drawn in this range, m.
    pub semi_axes: (f64, f64),
    /// m, both drones and the segment between them keep more than this from every ellipse.
    pub clearance: f64,
    /// Tether length range, m.
    pub length: (f64, f64),
}

impl Default for WorldSpec {
    /// The benchmark set: 8 ellipses with semi-axes 0.3-2 m in a 20 x 20 m box, tethers of
    /// 1-6 m, clearance `drone_radius + 0.05` with the default `drone_radius` 0.25 m.
    fn default() -> Self {
        Self {
            obstacles: 8,
            size: 20.0,
            semi_axes: (0.3, 2.0),
            clearance: 0.3,
            length: (1.0, 6.0),
        }
    }
}

/// Draws a world and a safe pair from `rng` (rejection sampling; a world without a safe pair
/// after 1000 tries is redrawn).
pub fn random_world<R: Rng>(rng: &mut R, spec: &WorldSpec) -> BenchWorld {
    loop {
        let obstacles: Vec<Ellipse> = (0..spec.obstacles)
            .map(|_| {
                let c = Vec2::new(
                    rng.random_range(0.0..spec.size),
                    rng.random_range(0.0..spec.size),
                );
                let ea = rng.random_range(spec.semi_axes.0..spec.semi_axes.1);
                let eb = rng.random_range(spec.semi_axes.0..spec.semi_axes.1);
                Ellipse::new(
                    c,
                    ea,
                    eb,
                    rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
                )
            })
            .collect();
        for _ in 0..1000 {
            let a = Vec2::new(
                rng.random_range(0.0..spec.size),
                rng.random_range(0.0..spec.size),
            );
            let th: f64 = rng.random_range(0.0..TAU);
            let l = rng.random_range(spec.length.0..spec.length.1);
            let b = a + Vec2::new(th.cos(), th.sin()) * l;
            let inside = |p: Vec2| p.x >= 0.0 && p.y >= 0.0 && p.x <= spec.size && p.y <= spec.size;
            if !inside(b) {
                continue;
            }
            let safe = obstacles.iter().all(|e| {
                e.signed_distance(a) > spec.clearance
                    && e.signed_distance(b) > spec.clearance
                    && e.segment_distance(a, b) > spec.clearance
            });
            if safe {
                return BenchWorld { obstacles, a, b };
            }
        }
    }
}

/// The seeded benchmark set: `count` worlds of [`WorldSpec::default`] drawn from ChaCha8
/// seeded with `seed`. The bench and later methods use `benchmark_worlds(1, 200)`.
pub fn benchmark_worlds(seed: u64, count: usize) -> Vec<BenchWorld> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let spec = WorldSpec::default();
    (0..count).map(|_| random_world(&mut rng, &spec)).collect()
}

/// 140 worlds for the stage's rarer paths (blocked, reduced and hull-seeded pairs, limited
/// shrinks): 60 of the benchmark set (`bench_seed`), 40 tight (14 ellipses, the pair 0.26 m
/// clear) and 40 touching (0.02 m clear) drawn from `seed`.
pub fn varied_worlds(bench_seed: u64, seed: u64) -> Vec<BenchWorld> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let tight = WorldSpec {
        obstacles: 14,
        clearance: 0.26,
        ..WorldSpec::default()
    };
    let touching = WorldSpec {
        clearance: 0.02,
        ..tight.clone()
    };
    let mut worlds = benchmark_worlds(bench_seed, 60);
    worlds.extend((0..40).map(|_| random_world(&mut rng, &tight)));
    worlds.extend((0..40).map(|_| random_world(&mut rng, &touching)));
    worlds
}

/// The planner's test worlds (the planner bench and its start study): table 4.1, all known.
pub fn thesis_world() -> Vec<Ellipse> {
    let v = Vec2::new;
    use std::f64::consts::PI;
    vec![
        Ellipse::new(v(3.5, 3.0), 1.5, 1.0, 0.0),
        Ellipse::new(v(12.0, 11.0), 2.0, 1.0, 0.0),
        Ellipse::new(v(11.5, 4.0), 2.5, 1.0, PI / 2.0),
        Ellipse::new(v(7.0, 5.0), 1.0, 1.25, PI / 2.0),
        Ellipse::new(v(6.5, 9.0), 2.0, 1.0, PI / 4.0),
        Ellipse::new(v(1.0, 9.0), 1.0, 2.5, PI),
    ]
}

/// A lattice of rotated ellipses (7 m pitch) covering `[0, extent]^2`, for the planner's
/// synthetic cases.
pub fn lattice_world(extent: f64) -> Vec<Ellipse> {
    let mut out = Vec::new();
    let k = (extent / 7.0).ceil() as usize;
    for i in 0..k {
        for j in 0..k {
            let c = Vec2::new(3.5 + 7.0 * i as f64, 3.5 + 7.0 * j as f64);
            let angle = ((i * 3 + j * 5) % 7) as f64 * std::f64::consts::PI / 7.0;
            out.push(Ellipse::new(c, 1.6, 0.9, angle));
        }
    }
    out
}

/// A chain of `nd` drones folded near the ground station (tethers 2.5 m, zig-zag).
pub fn folded_chain(nd: usize) -> Vec<Vec2> {
    (0..nd)
        .map(|k| Vec2::new(-1.5 * (k % 2) as f64 - 0.5, 2.0 * (nd - k) as f64))
        .collect()
}
