//! Free-space stage benchmarks (thesis 3.3): merge, ellipse LP, polygon growth and shrink.
//!
//! - `one_pair`: pair 1 of thesis-known's initial chain, drones (3, 0) and (1.5, 0), 2 x 360
//!   readings, with the `d_emergency` shrink (target: median <= 50 us);
//! - `thesis_known_chain`: the three pairs of the initial chain, GS LiDAR on (target <= 200 us);
//! - `seeded_worlds`: the 200 pairs of `benchmark_worlds(1, 200)` ([`stem_bench::worlds`]) at
//!   360 and at 1440 beams per scan, one iteration computes all of them (divide the median by
//!   200 for the time per pair);
//! - `lp_exact` / `lp_clarabel`: the ellipse LP alone on pair 1's 720 merged readings.
//!
//! Before the timings, the mean polygon area over the seeded set is printed.
//!
//! `cargo bench -p stem-bench --bench freespace`

use divan::{Bencher, black_box};
use stem_bench::worlds::{BenchWorld, benchmark_worlds};
use stem_core::Vec2;
use stem_core::freespace::{
    FreeSpace, K_MIN, merge_scans, solve_ellipse_lp, solve_ellipse_lp_clarabel,
};
use stem_core::geometry::Ellipse;
use stem_core::lidar::{Lidar, Scan};
use stem_core::scenario::{LidarParams, Params};

fn main() {
    let (full, shrunk) = mean_area(&benchmark_worlds(1, 200));
    println!(
        "benchmark_worlds(1, 200): mean polygon area {full:.3} m^2 without the shrink, \
         {shrunk:.3} m^2 with the d_emergency shrink"
    );
    divan::main();
}

/// Thesis table 4.1.
fn thesis_world() -> Vec<Ellipse> {
    stem_core::scenario::thesis_table_4_1()
}

const CHAIN: [[f64; 2]; 3] = [[3.0, 0.0], [1.5, 0.0], [0.5, 1.5]];

fn stage() -> (FreeSpace, Lidar) {
    let lp = LidarParams::default();
    (FreeSpace::new(&Params::default(), &lp), Lidar::new(&lp))
}

fn chain_scans(lidar: &Lidar) -> (Vec<Vec2>, Vec<Scan>, Scan) {
    let world = thesis_world();
    let pos: Vec<Vec2> = CHAIN.iter().map(|p| Vec2::new(p[0], p[1])).collect();
    let scans = pos
        .iter()
        .enumerate()
        .map(|(i, p)| lidar.scan(*p, &world, 0, i + 1))
        .collect();
    let gs = lidar.scan(Vec2::zeros(), &world, 0, 0);
    (pos, scans, gs)
}

fn mean_area(worlds: &[BenchWorld]) -> (f64, f64) {
    let (mut fs, lidar) = stage();
    let (mut full, mut shrunk) = (0.0, 0.0);
    for w in worlds {
        let sa = lidar.scan(w.a, &w.obstacles, 0, 1);
        let sb = lidar.scan(w.b, &w.obstacles, 0, 2);
        full += fs.compute_pair(w.a, w.b, Some(&sa), Some(&sb), false).area;
        shrunk += fs.compute_pair(w.a, w.b, Some(&sa), Some(&sb), true).area;
    }
    let n = worlds.len().max(1) as f64;
    (full / n, shrunk / n)
}

#[divan::bench]
fn one_pair(bencher: Bencher) {
    let (mut fs, lidar) = stage();
    let (pos, scans, _) = chain_scans(&lidar);
    bencher.bench_local(|| {
        fs.compute_pair(
            black_box(pos[0]),
            black_box(pos[1]),
            Some(&scans[0]),
            Some(&scans[1]),
            true,
        )
    });
}

#[divan::bench]
fn thesis_known_chain(bencher: Bencher) {
    let (mut fs, lidar) = stage();
    let (pos, scans, gs) = chain_scans(&lidar);
    bencher.bench_local(|| {
        fs.compute(
            black_box(&pos),
            Vec2::zeros(),
            black_box(&scans),
            Some(&gs),
            &[true; 3],
        )
    });
}

#[divan::bench(args = [360, 1440])]
fn seeded_worlds(bencher: Bencher, rays: usize) {
    let lp = LidarParams {
        rays,
        ..LidarParams::default()
    };
    let (mut fs, lidar) = (FreeSpace::new(&Params::default(), &lp), Lidar::new(&lp));
    let worlds = benchmark_worlds(1, 200);
    let scans: Vec<(Scan, Scan)> = worlds
        .iter()
        .map(|w| {
            (
                lidar.scan(w.a, &w.obstacles, 0, 1),
                lidar.scan(w.b, &w.obstacles, 0, 2),
            )
        })
        .collect();
    bencher
        .counter(divan::counter::ItemsCount::new(worlds.len()))
        .bench_local(|| {
            let mut area = 0.0;
            for (w, (sa, sb)) in worlds.iter().zip(&scans) {
                area += fs.compute_pair(w.a, w.b, Some(sa), Some(sb), true).area;
            }
            area
        });
}

/// Pair 1's merged readings in the tether frame, and the half length.
fn pair1_local() -> (Vec<Vec2>, f64) {
    let (_, lidar) = stage();
    let (pos, scans, _) = chain_scans(&lidar);
    let mut merged = Vec::new();
    merge_scans(Some(&scans[0]), Some(&scans[1]), &mut merged);
    let c = (pos[0] + pos[1]) * 0.5;
    let d = pos[1] - pos[0];
    let e1 = d / d.norm();
    let local = merged
        .iter()
        .map(|m| {
            let v = m.point - c;
            Vec2::new(v.dot(&e1), e1.x * v.y - e1.y * v.x)
        })
        .collect();
    (local, 0.5 * d.norm())
}

#[divan::bench]
fn lp_exact(bencher: Bencher) {
    let (local, half) = pair1_local();
    bencher.bench(|| solve_ellipse_lp(black_box(&local), half, 1.0, K_MIN));
}

#[divan::bench]
fn lp_clarabel(bencher: Bencher) {
    let (local, half) = pair1_local();
    bencher.bench(|| solve_ellipse_lp_clarabel(black_box(&local), half, 1.0, K_MIN));
}
