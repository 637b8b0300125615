//! Model and plant benchmarks: the exact zero-order-hold discretisation, the stacked chain
//! matrices and one physics tick (50 substeps with the safety audit).
//!
//! `cargo bench -p stem-bench --bench model`

use divan::{Bencher, black_box};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
use stem_core::Vec2;
use stem_core::geometry::Ellipse;
use stem_core::model::{DroneModel, stacked};
use stem_core::plant::Plant;
use stem_core::scenario::Params;

fn main() {
    divan::main();
}

#[divan::bench(args = [0.5, 0.01])]
fn discretize(dt: f64) -> stem_core::model::Discrete {
    DroneModel::new(black_box(1.0), black_box(4.0)).discretize(black_box(dt))
}

#[divan::bench(args = [3, 16])]
fn stacked_matrices(bencher: Bencher, nd: usize) {
    let d = DroneModel::new(1.0, 4.0).discretize(0.5);
    bencher.bench(|| stacked(black_box(&d), black_box(nd)));
}

/// One tick of an `nd`-drone chain among the table 4.1 ellipses, audit included.
#[divan::bench(args = [3, 16])]
fn plant_tick(bencher: Bencher, nd: usize) {
    let world: Vec<Ellipse> = [
        (3.5, 3.0, 1.5, 1.0, 0.0),
        (12.0, 11.0, 2.0, 1.0, 0.0),
        (11.5, 4.0, 2.5, 1.0, FRAC_PI_2),
        (7.0, 5.0, 1.0, 1.25, FRAC_PI_2),
        (6.5, 9.0, 2.0, 1.0, FRAC_PI_4),
        (1.0, 9.0, 1.0, 2.5, PI),
    ]
    .iter()
    .map(|&(x, y, a, b, t)| Ellipse::new(Vec2::new(x, y), a, b, t))
    .collect();
    let initial: Vec<Vec2> = (0..nd)
        .map(|i| Vec2::new(3.0 - 0.2 * i as f64, 0.1 * i as f64))
        .collect();
    let refs: Vec<Vec2> = initial.iter().map(|p| p + Vec2::new(0.5, 0.4)).collect();
    let params = Params::default();
    bencher
        .with_inputs(|| {
            let plant = Plant::with_params(&initial, Vec2::zeros(), &params);
            let audit = plant.new_audit(&world);
            (plant, audit)
        })
        .bench_local_refs(|(plant, audit)| {
            plant.step(black_box(&refs), black_box(&world), audit, &mut |_, _| {})
        });
}
