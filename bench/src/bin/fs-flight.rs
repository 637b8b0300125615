//! The free space on a flight's own inputs, pair by pair (issue 23).
//!
//! `cargo run --release -p stem-bench --bin fs-flight -- SCENARIO [--ticks N] [--repeats R]`.
//! Flies the scenario in process ([`Stack`]), keeps every tick's positions and scans, then
//! times the free space on them: each pair alone on one thread ([`FreeSpace::compute_pair`],
//! with the `d_emergency` shrink), and the whole tick as the stack runs it
//! ([`FreeSpace::compute`], pairs in parallel from [`stem_core::freespace::PARALLEL_WORK`]).
//! Prints the medians and p99, and a digest of every polygon's vertices, flags and clearances
//! (bit for bit: two builds that print the same digest built the same polygons).
//! Release build; wall clock (monotonic); the best of `R` repeats per measurement.

use clap::Parser;
use std::hash::{Hash, Hasher};
use std::path::PathBuf;
use std::time::Instant;
use stem_core::Vec2;
use stem_core::freespace::{FreeSpace, PairPolygon, pair_input};
use stem_core::lidar::Scan;
use stem_core::scenario::Scenario;
use stem_core::sim::{NoClock, Percentiles, Stack};

#[derive(Parser, Debug)]
#[command(name = "fs-flight", about)]
struct Cli {
    /// Scenario file.
    scenario: PathBuf,
    /// Ticks flown (at most).
    #[arg(long, default_value_t = 200)]
    ticks: u64,
    /// Repeats of each measurement (the fastest is kept).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Busy work on this thread before each whole-tick measurement, ms (as the MPC and the
    /// physics take the rest of a tick: rayon's workers fall asleep meanwhile).
    #[arg(long, default_value_t = 0.0)]
    gap_ms: f64,
    /// Wake the pool's helpers before the busy work ([`FreeSpace::wake_helpers`], as the
    /// stack does before its physics).
    #[arg(long)]
    warm: bool,
}

struct Tick {
    positions: Vec<Vec2>,
    scans: Vec<Scan>,
    gs: Option<Scan>,
}

fn digest(h: &mut std::collections::hash_map::DefaultHasher, p: &PairPolygon) {
    for v in &p.polygon.vertices {
        v.x.to_bits().hash(h);
        v.y.to_bits().hash(h);
    }
    format!("{:?}", p.flags).hash(h);
    p.clearance.to_bits().hash(h);
    p.reading_clearance.to_bits().hash(h);
    if let Some(e) = &p.ellipse {
        format!("{e:?}").hash(h);
    }
}

fn main() -> Result<(), String> {
    let cli = Cli::parse();
    let sc = Scenario::load(&cli.scenario).map_err(|e| e.to_string())?;
    let mut stack = Stack::new(&sc);
    let mut ticks = Vec::new();
    while stack.finished().is_none() && (ticks.len() as u64) < cli.ticks {
        let positions: Vec<Vec2> = stack.states().iter().map(|s| s.p).collect();
        stack.tick(&NoClock, &mut |_, _| {});
        let (scans, gs) = stack.last_scans();
        ticks.push(Tick {
            positions,
            scans: scans.to_vec(),
            gs: gs.cloned(),
        });
    }
    let nd = sc.initial.len();
    let mut fs = FreeSpace::for_scenario(&sc);
    let mut pair_us = Vec::new();
    let mut seq_ms = Vec::new();
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for t in &ticks {
        let mut sum = 0.0;
        for j in 0..nd {
            let p = pair_input(j, &t.positions, sc.ground_station, &t.scans, t.gs.as_ref());
            let mut best = f64::INFINITY;
            let mut out = None;
            for _ in 0..cli.repeats.max(1) {
                let a = Instant::now();
                let r = fs.compute_pair(p.a, p.b, p.scan_a, p.scan_b, true);
                best = best.min(a.elapsed().as_secs_f64() * 1e6);
                out = Some(r);
            }
            if let Some(r) = &out {
                digest(&mut h, r);
            }
            pair_us.push(best);
            sum += best;
        }
        seq_ms.push(sum * 1e-3);
    }
    let shrink = vec![true; nd];
    let mut par_ms = Vec::new();
    let inside = std::env::var_os("FS_FLIGHT_INSTALL").is_some();
    let pool = rayon::ThreadPoolBuilder::new()
        .build()
        .map_err(|e| e.to_string())?;
    let mut run = || {
        for t in &ticks {
            let mut best = f64::INFINITY;
            for _ in 0..cli.repeats.max(1) {
                if cli.warm {
                    fs.wake_helpers();
                }
                let g = Instant::now();
                let mut x = 0u64;
                while g.elapsed().as_secs_f64() * 1e3 < cli.gap_ms {
                    x = std::hint::black_box(x.wrapping_add(1));
                }
                let a = Instant::now();
                let r = fs.compute(
                    &t.positions,
                    sc.ground_station,
                    &t.scans,
                    t.gs.as_ref(),
                    &shrink,
                );
                best = best.min(a.elapsed().as_secs_f64() * 1e3);
                std::hint::black_box(r);
            }
            par_ms.push(best);
        }
    };
    if inside {
        pool.install(run);
    } else {
        run();
    }
    if std::env::var_os("FS_FLIGHT_PAIRS").is_some() {
        for j in 0..nd {
            let v: Vec<f64> = pair_us.iter().skip(j).step_by(nd).copied().collect();
            let pj = Percentiles::of(&v);
            println!(
                "pair {j}: p50 {:.1} us, p99 {:.1} us, mean {:.1}",
                pj.p50, pj.p99, pj.mean
            );
        }
    }
    let (p, s, q) = (
        Percentiles::of(&pair_us),
        Percentiles::of(&seq_ms),
        Percentiles::of(&par_ms),
    );
    println!(
        "{}: Nd {nd}, {} ticks, {} beams; per pair p50 {:.1} us p99 {:.1}; per tick one \
         thread p50 {:.3} ms, as run p50 {:.3} ms p99 {:.3}; digest {:016x}",
        sc.name,
        ticks.len(),
        ticks
            .first()
            .and_then(|t| t.scans.first())
            .map_or(0, |s| s.len()),
        p.p50,
        p.p99,
        s.p50,
        q.p50,
        q.p99,
        h.finish()
    );
    Ok(())
}
