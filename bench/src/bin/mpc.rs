//! MPC benchmark: flies whole missions in process and reports the MPC's compute time per tick
//! (every solve of the tick: the FHOCP with S(k), and with the last feasible set when S(k) is
//! infeasible), with the other stages for context.
//!
//! `cargo run --release -p stem-bench --bin mpc -- [SCENARIO ...]` (default: the three thesis
//! scenarios and the 10-drone chain). Release build; medians and p99 over the ticks.

use std::path::PathBuf;
use std::time::Instant;
use stem_core::scenario::Scenario;
use stem_core::sim::{Clock, Percentiles, Stack};

struct Mono(Instant);

impl Clock for Mono {
    fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}

fn main() {
    let mut paths: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    if paths.is_empty() {
        paths = [
            "thesis-known",
            "thesis-unknown-blocked",
            "thesis-unknown-occluding",
            "chain-10",
        ]
        .iter()
        .map(|n| PathBuf::from(format!("launch/scenarios/{n}.toml")))
        .collect();
    }
    println!(
        "| scenario | Nd | ticks | outcome | MPC p50 ms | MPC p99 ms | MPC max ms | free space p50 ms | tick p50 ms | planner mean ms |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for path in paths {
        let scenario = match Scenario::load(&path) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(2);
            }
        };
        let clock = Mono(Instant::now());
        let mut stack = Stack::new(&scenario);
        let mut mpc = Vec::new();
        while stack.finished().is_none() {
            let r = stack.tick(&clock, &mut |_, _| {});
            mpc.push(r.times_ms.mpc);
        }
        let s = stack.summary();
        let m = Percentiles::of(&mpc);
        println!(
            "| {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} |",
            s.scenario,
            s.drones,
            s.ticks,
            s.outcome.name(),
            m.p50,
            m.p99,
            m.max,
            s.timing_ms.freespace.p50,
            s.timing_ms.tick.p50,
            s.timing_ms.planner.mean
        );
    }
}
