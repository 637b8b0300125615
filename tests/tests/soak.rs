//! A short soak of the process graph (issue 8, item 7; the long one is `target/release/soak
//! --ticks 10000`, see the README): `stem launch` in lockstep for 1000 ticks with random
//! targets one after another, sampling the resident memory and the open descriptors of the
//! launcher and of every child every 100 ticks. After a warm-up of 200 ticks each must stay
//! within max(5 MB, 10 %) of its resident memory and open no descriptor more. No wall clock is
//! asserted.

use stem_bench::soak::{Config, run};
use stem_tests::{scratch_dir, stem_bin};

#[test]
fn a_thousand_lockstep_ticks_keep_memory_and_descriptors_flat() {
    let cfg = Config {
        ticks: 1000,
        drones: 3,
        seed: 11,
        every: 100,
        warmup: 200,
        out: scratch_dir("soak-1000").join("run"),
        stem: stem_bin().to_path_buf(),
        rss_tolerance_kb: 5120,
        rss_tolerance_pct: 10.0,
    };
    let report = run(&cfg).expect("the soak runs");
    let table = report.table();
    println!("{table}");
    assert_eq!(report.exit_code, Some(3), "ends by max_ticks: {table}");
    assert_eq!(report.outcome, "timeout", "{table}");
    assert!(report.ticks >= 1000, "{table}");
    // Every process of the graph was watched: launcher, physics, lidar-1..3, lidar-gs,
    // freespace, planner, supervisor, mpc.
    let names: Vec<String> = report.rows().iter().map(|r| r.name.clone()).collect();
    for want in [
        "launcher",
        "physics",
        "lidar-1",
        "lidar-2",
        "lidar-3",
        "lidar-gs",
        "freespace",
        "planner",
        "supervisor",
        "mpc",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} not sampled: {names:?}"
        );
    }
    assert!(report.samples.len() >= 6, "{table}");
    assert!(
        report
            .rows()
            .iter()
            .all(|r| r.rss_kb[1] > 0 && r.fds[1] > 2),
        "{table}"
    );
    let problems = report.check();
    assert!(problems.is_empty(), "{problems:#?}\n{table}");
}
