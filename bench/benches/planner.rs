//! Offline planner (thesis 3.2, 3.5): one `plan` call, every multi-start included.
//!
//! Run: `cargo bench -p stem-bench --bench planner`.

use stem_bench::worlds::{folded_chain, lattice_world, thesis_world};
use stem_core::Vec2;
use stem_core::planner::{PlannerConfig, SolveRequest, plan};
use stem_core::scenario::Params;

fn main() {
    divan::main();
}

fn v(x: f64, y: f64) -> Vec2 {
    Vec2::new(x, y)
}

fn thesis_cfg() -> PlannerConfig {
    PlannerConfig::new(&Params::default(), Vec2::zeros(), thesis_world())
}

#[divan::bench]
fn thesis_target1_nd3(bencher: divan::Bencher) {
    let cfg = thesis_cfg();
    let req = SolveRequest {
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
        &SolveRequest {
            current: vec![v(3.0, 0.0), v(1.5, 0.0), v(0.5, 1.5)],
            target: v(11.5, 8.5),
            free: 3,
        },
    );
    let req = SolveRequest {
        current: first.configuration,
        target: v(14.0, 6.0),
        free: 3,
    };
    bencher.bench(|| plan(divan::black_box(&cfg), divan::black_box(&req)));
}

#[divan::bench]
fn synthetic_nd5(bencher: divan::Bencher) {
    let cfg = PlannerConfig::new(&Params::default(), Vec2::zeros(), lattice_world(28.0));
    let req = SolveRequest {
        current: folded_chain(5),
        target: v(24.5, 21.0),
        free: 5,
    };
    bencher.bench(|| plan(divan::black_box(&cfg), divan::black_box(&req)));
}

#[divan::bench]
fn synthetic_nd10(bencher: divan::Bencher) {
    let cfg = PlannerConfig::new(&Params::default(), Vec2::zeros(), lattice_world(49.0));
    let req = SolveRequest {
        current: folded_chain(10),
        target: v(42.0, 38.5),
        free: 10,
    };
    bencher.bench(|| plan(divan::black_box(&cfg), divan::black_box(&req)));
}
