//! Issue 16: safety in worlds nobody tuned on. Each test flies a generated scenario that broke
//! an invariant before its fix (`stem sweep --seed 4242 --count 50 --drones 10` regenerates
//! them; the files are in `tests/fixtures/safety/`) and asserts the figure that broke, plus every
//! other invariant of the audit. A sample sweep over several seeds and chain lengths asserts
//! the same everywhere.

use serde_json::Value;
use stem_tests::{num, scratch_dir, stem};

/// `[params] clearance_margin` default, m.
const MARGIN: f64 = 0.05;

/// Flies `tests/fixtures/<name>.toml` with `stem sim` and returns its summary.
fn fly(name: &str) -> Value {
    fly_in(name).0
}

/// [`fly`], with the run directory.
fn fly_in(name: &str) -> (Value, std::path::PathBuf) {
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
        Ok(t) => (serde_json::from_str(&t).unwrap_or(Value::Null), out),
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

/// A folded chain (`stem sweep --seed 9 --count 4 --drones 5`, scenario 3). Its first target
/// lies inside an unknown obstacle: the leader stalls beside it while drone 3 follows its goals
/// onto the leader. Before: the MPC kept `d_min` between consecutive drones only (3.32h), drones
/// 1 and 3 sat 0.0016 m apart for over 1000 ticks, uncounted by the audit, and drones 2 and 3
/// were squeezed to 1.4502 m at a tick. Now every pair keeps `d_min` (and every drone the GS),
/// and two drone discs touching counts as a collision.
#[test]
fn drones_of_a_folded_chain_never_meet() {
    let (s, dir) = fly_in("sweep-s9-d5-0003");
    assert_invariants(&s, "sweep-s9-d5-0003");
    assert_eq!(num(&s, &["safety", "drone_contacts"]), 0.0);
    // Independently of the audit: every pair at every recorded tick.
    let ticks = dir.join("ticks.jsonl");
    let text = std::fs::read_to_string(&ticks).unwrap_or_default();
    let mut nearest = f64::INFINITY;
    let mut rows = 0;
    for line in text.lines() {
        let v: Value = serde_json::from_str(line).unwrap_or(Value::Null);
        let p: Vec<(f64, f64)> = v["positions"]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|q| {
                        (
                            q[0].as_f64().unwrap_or(f64::NAN),
                            q[1].as_f64().unwrap_or(f64::NAN),
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        for i in 0..p.len() {
            for k in i + 1..p.len() {
                nearest = nearest.min((p[i].0 - p[k].0).hypot(p[i].1 - p[k].1));
            }
        }
        rows += 1;
    }
    assert!(rows > 100, "{rows} ticks in {}", ticks.display());
    assert!(
        nearest >= 1.5 - 1e-6,
        "two drones {nearest} m apart at a tick"
    );
}

/// Item 5: five drones in a line exactly `d_min` apart on the tethered plant with noise. Before:
/// the robust margin on `d_min` made the MPC infeasible at tick 0 and on all 601 ticks; the
/// chain never moved (and drifted to 1.4485 m at a tick on the tail). Now the margin is phased
/// in: the mission completes, every tick is solved with S(k), `d_min` holds at every tick, and
/// the summary says when the margin was phased in.
#[test]
fn a_chain_started_at_d_min_phases_its_margin_in_and_flies() {
    let s = fly("line-5-at-d-min-tethered");
    assert_eq!(s["outcome"], "completed", "{}", s["message"]);
    assert!(
        num(&s, &["mpc", "margin_phased_ticks"]) >= 1.0,
        "{}",
        s["mpc"]
    );
    assert_eq!(num(&s, &["mpc", "first_margin_phased_tick"]), 0.0);
    assert_eq!(num(&s, &["mpc", "fallback_ticks"]), 0.0, "{}", s["mpc"]);
    assert_eq!(
        s["faults"].as_array().map(Vec::len),
        Some(0),
        "{}",
        s["faults"]
    );
    let d = num(&s, &["safety", "min_inter_drone_distance_ticks"]);
    assert!(d >= 1.5 - 1e-6, "inter-drone distance {d} at a tick");
    assert_eq!(num(&s, &["safety", "collisions"]), 0.0);
}

/// Before: on the tethered plant with noise, a drone hovered for hundreds of ticks beside an
/// unknown obstacle on a *reduced* pair (its tether nearer a reading than the full clearance).
/// Each new polygon kept only the clearance the tether had, the noise let the drone drift to its
/// edge, and the next polygon kept less: the clearance ratcheted down to `drone_radius` and the
/// drone hit the obstacle (141 106 colliding instants from tick 528, min clearance -0.026 m).
/// Now the MPC asks the drones of a reduced pair to win the lost clearance back (the insets).
#[test]
fn a_reduced_pair_does_not_ratchet_its_clearance_away() {
    let s = fly("sweep-s21-d2-0000-tethered");
    assert_invariants(&s, "sweep-s21-d2-0000-tethered");
    let c = num(&s, &["safety", "min_drone_clearance"]);
    assert!(c >= 0.1, "drone clearance {c}");
}

/// Before: a pair with a reading nearer its tether than `drone_radius` was flagged blocked,
/// its polygon ignored those readings, and the MPC used it all the same; the polygon came to
/// overlap the obstacle (0.0005 m^2 at tick 338, growing) and the tethers entered it (110 303
/// colliding instants). Now a blocked pair is never a safe set: the MPC keeps the last
/// feasible one (unit test `an_unsafe_set_is_never_solved_with`). Since the reduced pairs' insets
/// the tether here comes near the obstacle (reduced polygons) and wins its clearance back
/// before the pair is ever blocked.
#[test]
fn a_blocked_pair_is_never_used_as_a_safe_set() {
    let s = fly("sweep-s4242-d10-0013");
    assert_invariants(&s, "0013");
    assert!(num(&s, &["safety", "polygon_violations", "reduced_polygons"]) > 0.0);
    // Whenever a polygon was not safe, the MPC did not solve with its set.
    let unsafe_polygons = num(&s, &["safety", "polygon_violations", "unsafe_polygons"]);
    let refused = num(&s, &["mpc", "unsafe_set_ticks"]);
    assert!(unsafe_polygons == 0.0 || refused > 0.0, "{}", s["mpc"]);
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

/// Sixteen drones jammed against their polygons, tethers at 7.992 m (`stem sweep --seed 13
/// --count 1 --drones 16`, cut to 1500 ticks). Before: a tick ended with drone 6 1.5 mm inside
/// an edge heading out at 0.13 m/s, faster than any reference could brake within it; the last
/// feasible set was infeasible, so was every branch of the tail's filter, and the raw tail
/// stretched tether 1 to 8.0010 m in 6 substeps. Now each solved tick ends where every drone
/// can still brake within its polygons (no tail at all here), and a drone that cannot brakes
/// as hard as it can and keeps its tethers.
#[test]
fn a_jammed_chain_of_sixteen_ends_each_tick_able_to_brake() {
    let s = fly("sweep-s13-d16-0000");
    assert_invariants(&s, "s13-d16-0000");
    let l = num(&s, &["safety", "max_tether_length"]);
    assert!(l <= 8.0, "max tether {l}");
    assert_eq!(num(&s, &["mpc", "tail_ticks"]), 0.0, "{}", s["mpc"]);
}

/// The tethered campaign of seeds 1-10 (issue 16): 4 of 540 scenarios broke an invariant
/// after each tick was made to end able to brake. Here, 10 drones on the tethered plant with
/// noise: drones on an edge of their last feasible polygons with an outward velocity within the
/// estimate's error were taken for heading out, and the tail's filter sent them back as hard as
/// their intervals allow, lunges of up to 0.4 m that the next tick could not hold (236 substeps
/// with a tether at up to 8.0093 m, |a| 9.16 m/s^2 at the reference jumps). Now such a drone is
/// only kept from going further out.
#[test]
fn a_noisy_tethered_chain_on_its_edges_is_never_sent_back_in_a_lunge() {
    let s = fly("sweep-s1-d10-0001-tethered");
    assert_invariants(&s, "s1-d10-0001-tethered");
    let l = num(&s, &["safety", "max_tether_length"]);
    assert!(l <= 8.0, "max tether {l}");
    let a = num(&s, &["safety", "max_abs_acceleration"]);
    assert!(a <= 2.0, "max |a| {a}");
}

/// Three drones on the tethered plant with 2 cm / 1 cm/s of estimate noise
/// (`stem sweep --seed 7 --drones 3 --count 10 --plant tethered`, scenario 5). The tail's
/// filter asked the *estimated* end-of-tick distance for `d_min` alone; the truth of drones 1
/// and 2 ended tick 78 at 1.4994 m, the one invariant the 3150-scenario campaign broke. Now the
/// filter asks for `d_min + d_margin`, as the FHOCP's samples do.
#[test]
fn a_noisy_pair_near_d_min_is_kept_apart_by_the_robust_margin_on_the_tail() {
    let s = fly("sweep-s7-d3-0005-tethered");
    assert_invariants(&s, "s7-d3-0005-tethered");
    let d = num(&s, &["safety", "min_inter_drone_distance_ticks"]);
    assert!(d >= 1.5, "inter-drone distance {d} at a tick");
}

/// Sixteen drones on the tethered plant with noise (`stem sweep --seeds 1..10 --drones
/// 1,2,3,5,10,16 --count 20,15,10,6,2,1 --plant tethered`, seed 10, Nd 16, scenario 0). Two
/// drones on edges of their polygons, heading out at 5-7 cm/s (above the velocity estimate's
/// error), were braked hardest: the references pinned to corners of their intervals 0.3 m away
/// drove them 0.14 m together in one tick (1.4840 m at tick 126). Braked gently they leave the
/// edges by about a centimetre, within the position estimate's error that the free space
/// already keeps from every reading.
#[test]
fn a_noisy_drone_on_its_edge_is_braked_gently_not_into_its_neighbour() {
    let s = fly("sweep-s10-d16-0000-tethered");
    assert_invariants(&s, "s10-d16-0000-tethered");
    let d = num(&s, &["safety", "min_inter_drone_distance_ticks"]);
    assert!(d >= 1.5, "inter-drone distance {d} at a tick");
}

/// Sixteen drones on the tethered plant with noise, a taut chain pulled towards a far target
/// (`stem sweep --seed 22059 --count 4 --drones 16 --plant tethered`, scenario 3, cut to 400
/// ticks). The noisy estimate put tethers beyond `tether_max - tether_margin` again and again,
/// and the FHOCP then asked each to be 8 mm shorter (the cones' curvature margin) 0.1 s into
/// the tick: infeasible on 116 of the first 401 ticks (790 of 3598 in all), the tails' check,
/// against `tether_max` itself, let two drones end tick 134 1.4972 m apart and, at tick 1069
/// (beyond the cut), a true tether reach 8.0051 m. Now such a tether is asked to be no longer
/// than now over the tick (62 infeasible ticks of 401; 98 of 2822 in all) and the
/// tail is checked against the cones' own limits. The count moves with every change of the
/// polygons (the chain lives at its limits: 67 with the raw scans, 75 with the dropped beams'
/// memory, 94 with the small runs shared between sensors), so the bound is a quarter of the
/// ticks, below the 116 of the old tether limits.
#[test]
fn a_taut_noisy_chain_of_sixteen_keeps_its_tethers_and_its_plan() {
    let s = fly("sweep-s22059-d16-0003-tethered");
    assert_invariants(&s, "s22059-d16-0003-tethered");
    let l = num(&s, &["safety", "max_tether_length"]);
    assert!(l <= 8.0, "max tether {l}");
    let ticks = num(&s, &["ticks"]);
    let infeasible = num(&s, &["mpc", "infeasible_ticks"]);
    assert!(
        infeasible < 0.25 * ticks,
        "{infeasible} infeasible ticks of {ticks}"
    );
}

/// Flies a long taut chain's fixture: every invariant, every tether within `tether_max`. Its
/// `trajectory.csv` (every physics substep, about a gigabyte) is not kept.
fn fly_taut(name: &str) {
    let (s, dir) = fly_in(name);
    let _ = std::fs::remove_file(dir.join("trajectory.csv"));
    assert_invariants(&s, name);
    let l = num(&s, &["safety", "max_tether_length"]);
    assert!(l <= 8.0, "{name}: max tether {l}");
}

/// A taut chain of eight on the tethered plant (a fresh seed, `stem sweep --seed 25502`):
/// before the estimate's error was in the margins, the FHOCP was infeasible on 448 of 1915
/// ticks, and a tail stretched a true tether to 8.0065 m at tick 483 (the winch's hard stop
/// caught it at 7.99 m/s^2). Kept to 500 ticks, as a check of that class: the world now flies
/// another trajectory, and the class is a known limit (docs/safety.md).
#[test]
fn a_taut_noisy_chain_of_eight_keeps_its_tethers() {
    fly_taut("sweep-s25502-d8-0004-tethered");
}

/// Sixteen drones pulled taut on the tethered plant (`stem sweep --seed 14192`): the estimate
/// put a tether 3 cm beyond `tether_max` at tick 873, the FHOCP that asked for it at
/// `tether_max` 0.1 s into the tick was infeasible, the tail's filter sent references up to
/// 0.5 m from the drones, and a true tether overran by 4.5 mm. Now such a tether shortens at
/// the pace the truth needs (it is shorter than estimated). Kept to 880 ticks.
#[test]
fn a_tether_estimated_beyond_tether_max_is_not_shed_at_once() {
    fly_taut("sweep-s14192-d16-0009-tethered");
}

/// Twice and three times the sweeps' noise: the margins follow the estimate's error through
/// the model. A pair the estimate puts inside `d_min` opens from where the truth may be (the
/// truth moves `1 - F_pp` of the estimate's error towards the prediction by itself; before,
/// drones started at `d_min` fell to 1.4834 m at tick 1 with 4 cm of noise, and a line of five
/// to 1.4928 m with 6 cm), and `v_margin` holds the position error's effect on the velocity
/// (before, |v| 1.0006 m/s with 4 cm of position noise on the control-oriented plant).
#[test]
fn twice_the_sweeps_noise_keeps_d_min_and_v_max() {
    for name in [
        "occluding-tethered-4cm-noise",
        "occluding-4cm-position-noise",
        "line-5-at-d-min-tethered-6cm-noise",
    ] {
        let s = fly(name);
        assert_eq!(s["outcome"], "completed", "{name}: {}", s["message"]);
        assert_invariants(&s, name);
    }
}

/// A sample of the generator's worlds in one `stem sweep` call: five seeds, chain lengths 1,
/// 2, 3 and 5, and one seed at 10 drones. `stem sweep` exits 3 when any scenario breaks an
/// invariant; each row is checked too, and the summary has one group per chain length.
#[test]
fn a_sample_sweep_over_seeds_and_chain_lengths_breaks_no_invariant() {
    for (seeds, drones, groups) in [("101..105", "1,2,3,5", 4usize), ("505", "10", 1)] {
        let out = scratch_dir(&format!("safety-sweep-{drones}"));
        let out_s = out.display().to_string();
        let run = stem([
            "sweep", "--seeds", seeds, "--count", "1", "--drones", drones, "--out", &out_s,
        ]);
        assert_eq!(
            run.code,
            Some(0),
            "sweep seeds {seeds} Nd {drones}:\n{}\n{}",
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
        let seeds_n = if seeds.contains("..") { 5 } else { 1 };
        assert_eq!(n, seeds_n * groups, "seeds {seeds} Nd {drones}");
        let text = std::fs::read_to_string(out.join("summary.json")).unwrap_or_default();
        let summary: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        let g = summary["groups"].as_array().map_or(0, Vec::len);
        assert_eq!(g, groups, "{text}");
        assert_eq!(summary["count"], n, "{text}");
    }
}

/// `--plant tethered` flies the same generated worlds on the tethered plant with the twins'
/// sensor noise: the files say so, the runs have the tethered plant's figures, and the table
/// names the plant.
#[test]
fn a_sweep_on_the_tethered_plant_flies_the_same_worlds_with_noise() {
    let out = scratch_dir("safety-sweep-tethered");
    let out_s = out.display().to_string();
    let run = stem([
        "sweep",
        "--seeds",
        "7,8",
        "--count",
        "1",
        "--drones",
        "1,2",
        "--plant",
        "control-oriented,tethered",
        "--out",
        &out_s,
    ]);
    assert!(
        matches!(run.code, Some(0 | 3)),
        "{}\n{}",
        run.stdout,
        run.stderr
    );
    let table = std::fs::read_to_string(out.join("table.csv")).unwrap_or_default();
    let rows: Vec<&str> = table.lines().skip(1).collect();
    assert_eq!(rows.len(), 8, "{table}");
    let tethered: Vec<&&str> = rows.iter().filter(|r| r.contains(",tethered,")).collect();
    assert_eq!(tethered.len(), 4, "{table}");
    for name in ["sweep-s7-d1-0000", "sweep-s8-d2-0000"] {
        let plain =
            std::fs::read_to_string(out.join(format!("scenarios/{name}.toml"))).unwrap_or_default();
        let noisy = std::fs::read_to_string(out.join(format!("scenarios/{name}-tethered.toml")))
            .unwrap_or_default();
        assert!(!plain.contains("tethered"), "{plain}");
        assert!(noisy.contains("model = \"tethered\""), "{noisy}");
        assert!(noisy.contains("state_noise_std = 0.02"), "{noisy}");
        // The same world: the obstacles and targets are those of the plain file.
        let obstacles = |t: &str| t.lines().filter(|l| l.starts_with("center")).count();
        assert_eq!(obstacles(&plain), obstacles(&noisy));
        let text = std::fs::read_to_string(out.join(format!("runs/{name}-tethered/summary.json")))
            .unwrap_or_default();
        let s: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        assert!(
            s["plant"].is_object(),
            "{name}: no tethered plant figures: {text}"
        );
    }
}
