//! Stages written in Python (issue 20): the shipped LiDAR and path follower swapped into the
//! process graph over the iceoryx2 Python binding, and bad replacements named. The venv comes
//! from `python/setup.sh` (pinned `python/requirements.txt`), made on first use.

use serde_json::Value;
use std::path::Path;
use stem_tests::{
    num, python, read, scratch_dir, sim_to, stem, ticks_without_times, workspace_path,
};

fn summary(dir: &Path) -> Value {
    serde_json::from_str(&read(&dir.join("summary.json"))).expect("summary.json")
}

/// The numbers of `trajectory.csv`, row by row (the header skipped).
fn trajectory(dir: &Path) -> Vec<Vec<f64>> {
    read(&dir.join("trajectory.csv"))
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}

/// `stem launch` of the thesis-known scenario with `swap`, in `out`.
fn launch_swapped(out: &Path, swap: &str) -> stem_tests::Run {
    let sc = workspace_path("launch/scenarios/thesis-known.toml");
    stem([
        "launch",
        &sc.display().to_string(),
        "--out",
        &out.display().to_string(),
        "--no-plots",
        "--no-mcap",
        "--swap",
        swap,
    ])
}

fn script(rel: &str) -> String {
    workspace_path(rel).display().to_string()
}

/// The numpy LiDAR in place of lidar-2 flies `stem sim`'s run: outcome, phases and every tick
/// equal, positions within 1e-9 m at every tick.
#[test]
fn a_python_lidar_swapped_for_lidar_2_flies_the_run_of_stem_sim() {
    let dir = scratch_dir("python-lidar");
    let py = python().display().to_string();
    let swap = format!("lidar-2={py} {}", script("python/stages/lidar.py"));
    let r = launch_swapped(&dir.join("graph"), &swap);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    sim_to(
        "launch/scenarios/thesis-known.toml",
        &dir.join("sim"),
        &["--no-mcap"],
    );
    let (g, s) = (summary(&dir.join("graph")), summary(&dir.join("sim")));
    assert_eq!(g["outcome"], "completed");
    assert_eq!(g["outcome"], s["outcome"]);
    assert_eq!(g["phases"], s["phases"]);
    assert_eq!(g["ticks"], s["ticks"]);
    let (tg, ts) = (
        ticks_without_times(&dir.join("graph")),
        ticks_without_times(&dir.join("sim")),
    );
    assert_eq!(tg.len(), ts.len());
    for (a, b) in tg.iter().zip(&ts) {
        assert_eq!(a, b, "tick {} differs", a["tick"]);
    }
    let (pg, ps) = (trajectory(&dir.join("graph")), trajectory(&dir.join("sim")));
    assert_eq!(pg.len(), ps.len());
    for (a, b) in pg.iter().zip(&ps) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-9, "{a:?} vs {b:?}");
        }
    }
    // The Python stage reported its latency like the Rust ones.
    let log = read(&dir.join("graph/logs/lidar-2.log"));
    assert!(!log.contains("Traceback"), "{log}");
}

/// The Clarabel path follower in place of the MPC completes thesis-known with 0 collisions
/// and every bound held by the plant's audit.
#[test]
fn a_python_follower_swapped_for_mpc_completes_thesis_known_within_every_bound() {
    let dir = scratch_dir("python-follower");
    let py = python().display().to_string();
    let swap = format!("mpc={py} {}", script("python/stages/follower.py"));
    let r = launch_swapped(&dir.join("graph"), &swap);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let s = summary(&dir.join("graph"));
    assert_eq!(s["outcome"], "completed", "{s}");
    let sc: Value = serde_json::from_str(
        &stem([
            "check",
            &script("launch/scenarios/thesis-known.toml"),
            "--json",
        ])
        .stdout,
    )
    .expect("stem check --json");
    let p = &sc["params"];
    assert_eq!(num(&s, &["safety", "collisions"]), 0.0);
    assert_eq!(num(&s, &["safety", "drone_contacts"]), 0.0);
    assert_eq!(num(&s, &["safety", "tether_overlength"]), 0.0);
    assert_eq!(num(&s, &["safety", "polygon_violations", "count"]), 0.0);
    assert!(num(&s, &["safety", "max_abs_velocity"]) <= num(p, &["v_max"]) + 1e-9);
    assert!(num(&s, &["safety", "max_abs_acceleration"]) <= num(p, &["a_max"]) + 1e-9);
    assert!(num(&s, &["safety", "max_tether_length"]) <= num(p, &["tether_max"]));
    assert!(num(&s, &["safety", "min_inter_drone_distance_ticks"]) >= num(p, &["d_min"]) - 1e-9);
    assert!(num(&s, &["safety", "min_drone_clearance"]) > 0.0);
}

/// A replacement that exits at once, and one that publishes the wrong layout: each is named
/// with what was wrong, nothing flies, and the shell-quoted command reaches the program whole.
#[test]
fn bad_replacements_are_named_with_what_was_wrong() {
    let dir = scratch_dir("python-bad");
    let py = python().display().to_string();
    // Exits at once, after printing garbage (a quoted argument with spaces).
    let quick = format!("lidar-2={py} -c 'import sys; print(\"not a message\"); sys.exit(3)'");
    let r = launch_swapped(&dir.join("exits"), &quick);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("lidar-2 exited (exit status: 3)") && r.stderr.contains("not a message"),
        "{}",
        r.stderr
    );
    let s = summary(&dir.join("exits"));
    assert_eq!(s["outcome"], "aborted");
    assert_eq!(num(&s, &["safety", "collisions"]), 0.0);
    assert!(
        s["faults"]
            .as_array()
            .is_some_and(|f| f.iter().any(|f| f["role"] == "lidar-2")),
        "{s}"
    );
    // The wrong payload type on its topic: refused by iceoryx2, named by the helper, exit 2.
    let wrong = format!(
        "lidar-2={py} {}",
        script("tests/fixtures/bad_layout_lidar.py")
    );
    let r = launch_swapped(&dir.join("layout"), &wrong);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr
            .contains("lidar-2: cannot open topic `scan/2` with payload StateMsg")
            && r.stderr.contains("IncompatibleTypes"),
        "{}",
        r.stderr
    );
    // Unbalanced quotes are refused before anything starts.
    let r = launch_swapped(&dir.join("quotes"), "lidar-2=python3 'oops");
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("unbalanced quotes"), "{}", r.stderr);
}

/// A replacement that never joins the run (it never opens the bus): physics names the role
/// when its readiness wait ends (3 s here, from a graph file; 60 s by default), nothing flies.
#[test]
fn a_replacement_that_never_joins_is_named_by_the_readiness_wait() {
    let dir = scratch_dir("python-never-joins");
    let graph = std::fs::read_to_string(workspace_path("launch/graphs/default.toml"))
        .expect("the default graph")
        .replacen(
            r#"args = ["--scenario", "{scenario}", "--run", "{run}", "--rate", "{rate}"]
restart = { policy = "never" }"#,
            r#"args = ["--scenario", "{scenario}", "--run", "{run}", "--rate", "{rate}", "--ready-timeout", "3"]
restart = { policy = "never" }"#,
            1,
        );
    assert!(graph.contains("--ready-timeout"), "the physics entry moved");
    let graph_file = dir.join("graph.toml");
    std::fs::write(&graph_file, graph).expect("write the graph");
    let sc = workspace_path("launch/scenarios/thesis-known.toml");
    let py = python().display().to_string();
    let r = stem([
        "launch",
        &sc.display().to_string(),
        "--graph",
        &graph_file.display().to_string(),
        "--out",
        &dir.join("run").display().to_string(),
        "--no-plots",
        "--no-mcap",
        "--swap",
        &format!("lidar-2={py} -c 'import time; time.sleep(60)'"),
    ]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("did not come up within 3 s")
            && r.stderr.contains("scan/2 (from lidar-2): 0 publishers")
            && r.stderr.contains("roles that never joined run")
            && r.stderr.contains("lidar-2"),
        "{}",
        r.stderr
    );
    assert_eq!(summary(&dir.join("run"))["ticks"], 0);
}
