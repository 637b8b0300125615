//! LiDAR kernel benchmarks: one 360-ray scan against ten ellipses around the sensor (six within
//! range, four beyond it) and against the six ellipses of thesis table 4.1 from (3, 0).
//!
//! `cargo bench -p stem-bench --bench lidar`

use divan::{Bencher, black_box};
use std::f64::consts::PI;
use stem_core::Vec2;
use stem_core::geometry::Ellipse;
use stem_core::lidar::Lidar;
use stem_core::scenario::LidarParams;

fn main() {
    divan::main();
}

/// Ten ellipses on a ring around the origin, at 3, 5, 6.5, 10 and 14 m: the last two
/// distances are out of the 8 m range.
fn ring_world() -> Vec<Ellipse> {
    let dist = [3.0, 5.0, 6.5, 10.0, 14.0];
    (0..10)
        .map(|k| {
            let th = k as f64 * PI / 5.0;
            let c = Vec2::new(th.cos(), th.sin()) * dist[k % 5];
            Ellipse::new(c, 0.8 + 0.1 * k as f64, 0.5, 0.7 * k as f64)
        })
        .collect()
}

/// Thesis table 4.1.
fn thesis_world() -> Vec<Ellipse> {
    stem_core::scenario::thesis_table_4_1()
}

fn lidar(noise_std: f64) -> Lidar {
    Lidar::new(&LidarParams {
        rays: 360,
        range: 8.0,
        noise_std,
        seed: 1,
        ..LidarParams::default()
    })
}

#[divan::bench]
fn scan_360_rays_10_ellipses(bencher: Bencher) {
    let l = lidar(0.0);
    let world = ring_world();
    bencher.bench(|| l.scan(black_box(Vec2::zeros()), black_box(&world), 0, 1));
}

#[divan::bench]
fn scan_360_rays_10_ellipses_noisy(bencher: Bencher) {
    let l = lidar(0.02);
    let world = ring_world();
    bencher.bench(|| l.scan(black_box(Vec2::zeros()), black_box(&world), 7, 1));
}

#[divan::bench]
fn scan_360_rays_thesis_world_from_3_0(bencher: Bencher) {
    let l = lidar(0.0);
    let world = thesis_world();
    bencher.bench(|| l.scan(black_box(Vec2::new(3.0, 0.0)), black_box(&world), 0, 1));
}
