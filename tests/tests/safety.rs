//! Issue 16: safety in worlds nobody tuned on. Each test flies a generated scenario that broke
//! an invariant before its fix (`stem sweep --seed 4242 --count 50 --drones 10` regenerates
//! them; the files are in `tests/fixtures/safety/`) and asserts the figure that broke, plus every
//! other invariant of the audit. A sample sweep over several seeds and chain lengths asserts
//! the same everywhere.

use serde_json::Value;
use stem_tests::{scratch_dir, stem};

/// `[params] clearance_margin` default, m.
const MARGIN: f64 = 0.05;

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    match cur.as_f64() {
        Some(x) => x,
        None => panic!("{path:?} is not a number in {v}"),
    }
}

/// Flies `tests/fixtures/<name>.toml` with `stem sim` and returns its summary.
fn fly(name: &str) -> Value {
    let out = scratch_dir(&format!("safety-{name}"));
    let path = format!("tests/fixtures/safety/{name}.toml");
    let out_s = out.display().to_string();
    let run = stem(["sim", path.as_str(), "--out", out_s.as_str(), "--no-plots"]);
    assert!(!run.panicked(), "stem sim {name} panicked:\n{}", run.stderr);
    assert!(
        !run.stderr.contains("SAFETY violation"),
        "{name}: {}",
        run.stderr
    );
    match std::fs::read_to_string(out.join("summary.json")) {
        Ok(t) => serde_json::from_str(&t).unwrap_or(Value::Null),
        Err(e) => panic!("no summary.json for {name}: {e}\n{}", run.stderr),
    }
}

/// Every invariant of the safety hierarchy, with the clearance margin kept (1 mm of
/// tolerance for the LiDAR's sampling of the surface between two beams).
fn assert_invariants(s: &Value, name: &str) {
    assert_eq!(num(s, &["safety", "collisions"]), 0.0, "{name}: collisions");
    assert_eq!(
        num(s, &["safety", "polygon_violations", "count"]),
        0.0,
        "{name}: polygon violations {}",
        s["safety"]["polygon_violations"]
    );
    assert_eq!(
        num(s, &["safety", "tether_overlength"]),
        0.0,
        "{name}: tether over-length"
    );
    if let Some(d) = s["safety"]["min_inter_drone_distance_ticks"].as_f64() {
        assert!(
            d >= 1.5 - 1e-6,
            "{name}: inter-drone distance {d} at a tick"
        );
    }
    for (what, key) in [
        ("drone", "min_drone_clearance"),
        ("tether", "min_tether_clearance"),
    ] {
        let c = num(s, &["safety", key]);
        assert!(c >= MARGIN - 1e-3, "{name}: {what} clearance {c}");
    }
    assert!(
        num(s, &["safety", "max_abs_velocity"]) <= 1.0 + 1e-6,
        "{name}"
    );
    assert!(
        num(s, &["safety", "max_abs_acceleration"]) <= 2.0 + 1e-6,
        "{name}"
    );
}

/// Before: a pair with a reading nearer its tether than `drone_radius` was flagged blocked,
/// its polygon ignored those readings, and the MPC used it all the same; the polygon came to
/// overlap the obstacle (0.0005 m^2 at tick 338, growing) and the tethers entered it (110 303
/// colliding instants). Now a blocked pair is never a safe set: the MPC keeps the last
/// feasible one.
#[test]
fn a_blocked_pair_is_never_used_as_a_safe_set() {
    let s = fly("sweep-s4242-d10-0013");
    assert_invariants(&s, "0013");
    // The pair does get blocked on this mission: the rule is exercised, not avoided.
    assert!(num(&s, &["safety", "polygon_violations", "unsafe_polygons"]) > 0.0);
    assert!(num(&s, &["mpc", "unsafe_set_ticks"]) > 0.0);
}

/// Before: a tether beside an obstacle came within `drone_radius` of its readings, the pair's
/// polygon ignored them and the chain flew into it (2880 colliding instants; an inter-drone
/// distance of 1.474 m at a tick). Now a tether nearer a reading than the full clearance keeps
/// the clearance it has (a reduced pair), and the drones keep `d_min`.
#[test]
fn a_tether_beside_an_obstacle_keeps_its_clearance() {
    let s = fly("sweep-s4242-d10-0044");
    assert_invariants(&s, "0044");
    assert!(num(&s, &["safety", "polygon_violations", "reduced_polygons"]) > 0.0);
}

/// Before: 1928 of 2601 ticks on the MPC's fallback with the blocked polygons, and a tether of
/// 8.012 m in 43 instants. Now no tether is ever longer than `tether_max`.
#[test]
fn ten_drones_on_the_fallback_never_stretch_a_tether() {
    let s = fly("sweep-s4242-d10-0001");
    assert_invariants(&s, "0001");
    let l = num(&s, &["safety", "max_tether_length"]);
    assert!(l <= 8.0, "max tether {l}");
}

/// A sample of the generator's worlds: five seeds, chain lengths 1, 2, 3, 5 and 10. `stem
/// sweep` exits 3 when any scenario breaks an invariant; each row is checked too.
#[test]
fn a_sample_sweep_over_seeds_and_chain_lengths_breaks_no_invariant() {
    for (seed, nd, count) in [
        (101, 1, 3),
        (202, 2, 3),
        (303, 3, 3),
        (404, 5, 2),
        (505, 10, 1),
    ] {
        let out = scratch_dir(&format!("safety-sweep-{seed}-{nd}"));
        let out_s = out.display().to_string();
        let (seed_s, nd_s, count_s) = (seed.to_string(), nd.to_string(), count.to_string());
        let run = stem([
            "sweep", "--seed", &seed_s, "--count", &count_s, "--drones", &nd_s, "--out", &out_s,
        ]);
        assert_eq!(
            run.code,
            Some(0),
            "sweep seed {seed} Nd {nd}:\n{}\n{}",
            run.stdout,
            run.stderr
        );
        let runs = out.join("runs");
        let entries = match std::fs::read_dir(&runs) {
            Ok(e) => e,
            Err(e) => panic!("{}: {e}", runs.display()),
        };
        let mut n = 0;
        for e in entries.flatten() {
            let text = std::fs::read_to_string(e.path().join("summary.json")).unwrap_or_default();
            let s: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
            assert_invariants(&s, &e.file_name().to_string_lossy());
            n += 1;
        }
        assert_eq!(n, count, "seed {seed} Nd {nd}");
    }
}
