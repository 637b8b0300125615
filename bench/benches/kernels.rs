//! The four kernels at Nd = 3, 5 and 10 (`thesis-known`, `chain-5`, `chain-10`), each on the
//! data of a real in-process flight: the first tick at or after 20 of the path-following phase
//! ([`stem_bench::peers::mpc_case`]).
//!
//! - `lidar_scan`: one 360-ray scan of the leader from its position at that tick, in the true
//!   world (known and unknown ellipses); `lidar_tick`: every scan of the tick (Nd drones and
//!   the GS);
//! - `freespace_pair`: pair 1 (leader and drone 2) with the `d_emergency` shrink;
//!   `freespace_tick`: every pair of the tick;
//! - `mpc_step`: `Mpc::step` of that tick after the tick before it (the stack's case, the
//!   previous solver reused when the sparsity pattern allows);
//! - `planner_plan`: one `plan` call (every start) for the first target from the initial chain.
//!
//! `cargo bench -p stem-bench --bench kernels`

use divan::{Bencher, black_box};
use std::sync::OnceLock;
use stem_bench::peers::{MpcCase, load_scenario, mpc_case, planner_case};
use stem_core::freespace::FreeSpace;
use stem_core::geometry::Ellipse;
use stem_core::lidar::{Lidar, Scan};
use stem_core::planner::plan;
use stem_core::scenario::Scenario;
use stem_core::sim::{Stack, scan_all};

const SCENARIOS: [&str; 3] = ["thesis-known", "chain-5", "chain-10"];

struct Case {
    scenario: Scenario,
    world: Vec<Ellipse>,
    mpc: MpcCase,
    scans: (Vec<Scan>, Option<Scan>),
}

fn case(name: &str) -> &'static Case {
    static CASES: OnceLock<Vec<Case>> = OnceLock::new();
    let all = CASES.get_or_init(|| {
        SCENARIOS
            .iter()
            .map(|n| {
                let scenario = load_scenario(n).expect("scenario");
                let world = Stack::new(&scenario).world().to_vec();
                let mpc = mpc_case(&scenario, 20).expect("a path-following tick");
                let lidar = Lidar::new(&scenario.lidar);
                let scans = scan_all(&lidar, &scenario, &mpc.at.states, &world, mpc.at.tick);
                Case {
                    scenario,
                    world,
                    mpc,
                    scans,
                }
            })
            .collect()
    });
    let i = SCENARIOS.iter().position(|n| *n == name).expect("known");
    &all[i]
}

fn main() {
    for n in SCENARIOS {
        let c = case(n);
        println!(
            "{n}: Nd = {}, tick {}, {} ellipses, {} rays",
            c.scenario.nd(),
            c.mpc.at.tick,
            c.world.len(),
            c.scenario.lidar.rays
        );
    }
    divan::main();
}

#[divan::bench(args = SCENARIOS)]
fn lidar_scan(bencher: Bencher, name: &str) {
    let c = case(name);
    let lidar = Lidar::new(&c.scenario.lidar);
    let p = c.mpc.at.states[0].p;
    bencher.bench(|| lidar.scan(black_box(p), black_box(&c.world), 0, 1));
}

#[divan::bench(args = SCENARIOS)]
fn lidar_tick(bencher: Bencher, name: &str) {
    let c = case(name);
    let lidar = Lidar::new(&c.scenario.lidar);
    bencher.bench(|| {
        scan_all(
            &lidar,
            &c.scenario,
            black_box(&c.mpc.at.states),
            &c.world,
            c.mpc.at.tick,
        )
    });
}

#[divan::bench(args = SCENARIOS)]
fn freespace_pair(bencher: Bencher, name: &str) {
    let c = case(name);
    let mut fs = FreeSpace::for_scenario(&c.scenario);
    let s = &c.mpc.at.states;
    let (drones, _) = &c.scans;
    bencher.bench_local(|| {
        fs.compute_pair(
            black_box(s[0].p),
            black_box(s[1].p),
            Some(&drones[0]),
            Some(&drones[1]),
            true,
        )
    });
}

#[divan::bench(args = SCENARIOS)]
fn freespace_tick(bencher: Bencher, name: &str) {
    let c = case(name);
    let mut fs = FreeSpace::for_scenario(&c.scenario);
    let positions: Vec<_> = c.mpc.at.states.iter().map(|s| s.p).collect();
    let (drones, gs) = &c.scans;
    let shrink = vec![true; positions.len()];
    bencher.bench_local(|| {
        fs.compute(
            black_box(&positions),
            c.scenario.ground_station,
            drones,
            gs.as_ref(),
            &shrink,
        )
    });
}

#[divan::bench(args = SCENARIOS)]
fn mpc_step(bencher: Bencher, name: &str) {
    let c = case(name);
    let input = c.mpc.at.input();
    bencher
        .with_inputs(|| c.mpc.ready())
        .bench_local_values(|mut m| m.step(black_box(&input)));
}

#[divan::bench(args = SCENARIOS, sample_count = 10, sample_size = 1)]
fn planner_plan(bencher: Bencher, name: &str) {
    let c = case(name);
    let (cfg, req) = planner_case(&c.scenario).expect("a target");
    bencher.bench(|| plan(black_box(&cfg), black_box(&req)));
}
