//! MPC benchmark: flies whole missions in process and reports the MPC's compute time per tick
//! (every solve of the tick: the FHOCP with S(k), and with the last feasible set when S(k) is
//! infeasible), with the other stages for context.
//!
//! `cargo run --release -p stem-bench --bin mpc -- [SCENARIO ...]` (default: the three thesis
//! scenarios and the 10-drone chain). Release build; medians and p99 over the ticks.
//!
//! Every mission is flown twice (the in-process loop is deterministic, so both flights are
//! the same): once timed with the wall clock (`std::time::Instant`), which is what a tick costs
//! on this machine and includes any time the thread was not scheduled, and once with the
//! thread's CPU-time clock (`CLOCK_THREAD_CPUTIME_ID`), which is the work the MPC did and does
//! not see the other processes on a shared machine. The solver columns count the conic
//! programs, the full Clarabel setups among them (the others reused the previous solver's
//! sparsity pattern) and the mean interior-point iterations per program.

use std::path::PathBuf;
use std::time::Instant;
use stem_core::scenario::Scenario;
use stem_core::sim::{Clock, Percentiles, Stack, Summary};

/// Wall clock.
struct Mono(Instant);

impl Clock for Mono {
    fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}

/// CPU time of the calling thread.
struct ThreadCpu;

impl Clock for ThreadCpu {
    fn now_ns(&self) -> u64 {
        let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
        (t.tv_sec as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(t.tv_nsec as u64)
    }
}

/// Flies the mission timed by `clock`: the summary, the MPC times per tick and the stack.
fn fly(scenario: &Scenario, clock: &dyn Clock) -> (Summary, Vec<f64>, Stack) {
    let mut stack = Stack::new(scenario);
    let mut mpc = Vec::new();
    while stack.finished().is_none() {
        let r = stack.tick(clock, &mut |_, _| {});
        mpc.push(r.times_ms.mpc);
    }
    (stack.summary(), mpc, stack)
}

#[derive(clap::Parser, Debug)]
#[command(name = "mpc", about = "MPC time per tick on scenario files")]
struct Cli {
    /// Scenario files (default: the thesis scenarios and chain-10).
    scenarios: Vec<PathBuf>,
}

fn main() {
    let mut paths = <Cli as clap::Parser>::parse().scenarios;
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
        "| scenario | Nd | ticks | outcome | MPC p50 ms | MPC p99 ms | MPC max ms | MPC CPU p50 ms | MPC CPU p99 ms | MPC CPU max ms | tick p50 ms | solves | setups | iterations per solve |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for path in paths {
        let scenario = match Scenario::load(&path) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(2);
            }
        };
        let (s, wall, stack) = fly(&scenario, &Mono(Instant::now()));
        let (s_cpu, cpu, _) = fly(&scenario, &ThreadCpu);
        if s_cpu.ticks != s.ticks || s_cpu.outcome.name() != s.outcome.name() {
            eprintln!(
                "{}: the two flights differ ({} and {} ticks)",
                s.scenario, s.ticks, s_cpu.ticks
            );
            std::process::exit(1);
        }
        let m = Percentiles::of(&wall);
        let c = Percentiles::of(&cpu);
        let w = stack
            .thesis_mpc()
            .map(|m| m.solver_counters())
            .unwrap_or_default();
        println!(
            "| {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {} | {:.1} |",
            s.scenario,
            s.drones,
            s.ticks,
            s.outcome.name(),
            m.p50,
            m.p99,
            m.max,
            c.p50,
            c.p99,
            c.max,
            s.timing_ms.tick.p50,
            w.solves,
            w.setups,
            w.iterations as f64 / w.solves.max(1) as f64
        );
    }
}
