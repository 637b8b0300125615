//! Offline planner (thesis 3.2, 3.5): one `plan` call, every multi-start included.
//!
//! Run: `cargo bench -p stem-bench --bench planner`.

use std::f64::consts::PI;
use stem_core::Vec2;
use stem_core::geometry::Ellipse;
use stem_core::planner::{PlanRequest, PlannerConfig, plan};
use stem_core::scenario::Params;

fn main() {
    divan::main();
}

fn v(x: f64, y: f64) -> Vec2 {
    Vec2::new(x, y)
}

/// Table 4.1, all known.
fn thesis_world() -> Vec<Ellipse> {
    vec![
        Ellipse::new(v(3.5, 3.0), 1.5, 1.0, 0.0),
        Ellipse::new(v(12.0, 11.0), 2.0, 1.0, 0.0),
        Ellipse::new(v(11.5, 4.0), 2.5, 1.0, PI / 2.0),
        Ellipse::new(v(7.0, 5.0), 1.0, 1.25, PI / 2.0),
        Ellipse::new(v(6.5, 9.0), 2.0, 1.0, PI / 4.0),
        Ellipse::new(v(1.0, 9.0), 1.0, 2.5, PI),
    ]
}

/// A lattice of rotated ellipses (7 m pitch) covering `[0, extent]^2`, for the synthetic cases.
fn lattice_world(extent: f64) -> Vec<Ellipse> {
    let mut out = Vec::new();
    let k = (extent / 7.0).ceil() as usize;
    for i in 0..k {
        for j in 0..k {
            let c = v(3.5 + 7.0 * i as f64, 3.5 + 7.0 * j as f64);
            let angle = ((i * 3 + j * 5) % 7) as f64 * PI / 7.0;
            out.push(Ellipse::new(c, 1.6, 0.9, angle));
        }
    }
    out
}

/// A chain of `nd` drones folded near the ground station (tethers 2.5 m, zig-zag).
fn folded_chain(nd: usize) -> Vec<Vec2> {
    (0..nd)
        .map(|k| {
            let i = (nd - k) as f64;
            v(-1.5 * (k % 2) as f64 - 0.5, 2.0 * i)
        })
        .collect()
}

fn thesis_cfg() -> PlannerConfig {
    PlannerConfig::new(&Params::default(), Vec2::zeros(), thesis_world())
}

#[divan::bench]
fn thesis_target1_nd3(bencher: divan::Bencher) {
    let cfg = thesis_cfg();
    let req = PlanRequest {
        current: vec![v(3.0, 0.0), v(1.5, 0.0), v(0.5, 1.5)],
        target: v(11.5, 8.5),
        free: 3,
    };
    bencher.bench(|| plan(divan::black_box(&cfg), divan::black_box(&req)));
}

#[divan::bench]
fn thesis_target2_nd3(bencher: divan::Bencher) {
    let cfg = thesis_cfg();
    let first = plan(
        &cfg,
        &PlanRequest {
            current: vec![v(3.0, 0.0), v(1.5, 0.0), v(0.5, 1.5)],
            target: v(11.5, 8.5),
            free: 3,
        },
    );
    let req = PlanRequest {
        current: first.configuration,
        target: v(14.0, 6.0),
        free: 3,
    };
    bencher.bench(|| plan(divan::black_box(&cfg), divan::black_box(&req)));
}

#[divan::bench]
fn synthetic_nd5(bencher: divan::Bencher) {
    let cfg = PlannerConfig::new(&Params::default(), Vec2::zeros(), lattice_world(28.0));
    let req = PlanRequest {
        current: folded_chain(5),
        target: v(24.5, 21.0),
        free: 5,
    };
    bencher.bench(|| plan(divan::black_box(&cfg), divan::black_box(&req)));
}

#[divan::bench]
fn synthetic_nd10(bencher: divan::Bencher) {
    let cfg = PlannerConfig::new(&Params::default(), Vec2::zeros(), lattice_world(49.0));
    let req = PlanRequest {
        current: folded_chain(10),
        target: v(42.0, 38.5),
        free: 10,
    };
    bencher.bench(|| plan(divan::black_box(&cfg), divan::black_box(&req)));
}
