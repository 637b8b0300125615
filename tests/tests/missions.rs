//! End-to-end missions with `stem sim` (the real binary): the thesis's chapter-4 cases fly to
//! the outcome the thesis reports, safely, with every bound of the MPC held on every physics
//! substep, and the run directory of design 3.3 is complete and deterministic.

use serde_json::Value;
use stem_tests::{num, scratch_dir, stem};

struct Mission {
    dir: std::path::PathBuf,
    code: Option<i32>,
    summary: Value,
    ticks: Vec<Value>,
}

fn fly(scenario: &str, dir_name: &str, plots: bool) -> Mission {
    fly_path(
        &format!("launch/scenarios/{scenario}.toml"),
        dir_name,
        plots,
    )
}

fn fly_path(scenario: &str, dir_name: &str, plots: bool) -> Mission {
    let out = scratch_dir(dir_name);
    let out_s = out.display().to_string();
    let mut args = vec!["sim", scenario, "--out", out_s.as_str()];
    if !plots {
        args.push("--no-plots");
    }
    let run = stem(args);
    assert!(
        !run.panicked(),
        "stem sim {scenario} panicked:\n{}",
        run.stderr
    );
    let summary: Value = match std::fs::read_to_string(out.join("summary.json")) {
        Ok(t) => serde_json::from_str(&t).unwrap_or(Value::Null),
        Err(e) => panic!("no summary.json for {scenario}: {e}\n{}", run.stderr),
    };
    let ticks = std::fs::read_to_string(out.join("ticks.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| match serde_json::from_str(l) {
            Ok(v) => v,
            Err(e) => panic!("ticks.jsonl line does not parse: {e}: {l}"),
        })
        .collect();
    Mission {
        dir: out,
        code: run.code,
        summary,
        ticks,
    }
}

/// The bounds of issue 4, from the audit of every substep (inter-drone distance at the ticks).
fn assert_safe(m: &Mission, name: &str) {
    let s = &m.summary;
    assert_eq!(num(s, &["safety", "collisions"]), 0.0, "{name}: collisions");
    assert!(num(s, &["safety", "min_drone_clearance"]) > 0.0, "{name}");
    assert!(num(s, &["safety", "min_tether_clearance"]) > 0.0, "{name}");
    let d = num(s, &["safety", "min_inter_drone_distance_ticks"]);
    assert!(
        d >= 1.5 - 1e-6,
        "{name}: inter-drone distance {d} at the ticks"
    );
    let v = num(s, &["safety", "max_abs_velocity"]);
    assert!(v <= 1.0 + 1e-6, "{name}: velocity {v}");
    let a = num(s, &["safety", "max_abs_acceleration"]);
    assert!(a <= 2.0 + 1e-6, "{name}: acceleration {a}");
    let l = num(s, &["safety", "max_tether_length"]);
    assert!(l <= 8.0 + 1e-9, "{name}: tether {l}");
    assert_eq!(num(s, &["safety", "tether_overlength"]), 0.0, "{name}");
}

fn phases(m: &Mission) -> Vec<Value> {
    m.summary["phases"].as_array().cloned().unwrap_or_default()
}

#[test]
fn thesis_known_completes_both_targets_safely() {
    let m = fly("thesis-known", "mission-known", true);
    assert_eq!(m.code, Some(0), "{}", m.summary);
    assert_eq!(m.summary["outcome"], "completed");
    assert_safe(&m, "thesis-known");
    let ph = phases(&m);
    assert_eq!(ph.len(), 2);
    assert_eq!(ph[0]["strategy"], "path_follow");
    assert!(ph.iter().all(|p| p["reached"] == true));
    // The leader ends on the second target.
    let last = m.ticks.last().cloned().unwrap_or(Value::Null);
    let x = last["positions"][0][0].as_f64().unwrap_or(f64::NAN);
    let y = last["positions"][0][1].as_f64().unwrap_or(f64::NAN);
    assert!(
        ((x - 14.0).powi(2) + (y - 6.0).powi(2)).sqrt() < 0.15,
        "leader at ({x}, {y})"
    );
    // The run directory of design 3.3.
    let dir = &m.dir;
    for f in [
        "trajectory.csv",
        "plots/map_end.png",
        "plots/positions.png",
        "plots/velocities.png",
        "plots/distances.png",
        "plots/compute.png",
    ] {
        assert!(dir.join(f).is_file(), "missing {f}");
    }
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap_or_default();
    assert_eq!(csv.lines().next(), Some("t,drone,x,y,vx,vy"));
    // Ticks are consecutive and carry the fields of design 3.3.
    for (k, t) in m.ticks.iter().enumerate() {
        assert_eq!(t["tick"].as_u64(), Some(k as u64));
        for key in [
            "t",
            "phase",
            "strategy",
            "positions",
            "velocities",
            "references",
            "goals",
            "polytopes",
            "times_ms",
        ] {
            assert!(!t[key].is_null(), "tick {k} lacks {key}");
        }
        assert_eq!(t["polytopes"].as_array().map(Vec::len), Some(3));
    }
}

#[test]
fn thesis_unknown_blocked_stops_at_rest_before_the_wall() {
    let m = fly("thesis-unknown-blocked", "mission-blocked", false);
    assert_eq!(m.code, Some(3), "{}", m.summary);
    assert_eq!(m.summary["outcome"], "blocked");
    assert_safe(&m, "thesis-unknown-blocked");
    let ph = phases(&m);
    assert_eq!(ph.len(), 2);
    assert_eq!(ph[0]["reached"], true);
    assert_eq!(ph[1]["reached"], false);
    // At rest at the end.
    let last = m.ticks.last().cloned().unwrap_or(Value::Null);
    for v in last["velocities"].as_array().cloned().unwrap_or_default() {
        let (vx, vy) = (v[0].as_f64().unwrap_or(1.0), v[1].as_f64().unwrap_or(1.0));
        assert!(vx.abs() < 0.05 && vy.abs() < 0.05, "moving at the end: {v}");
    }
}

/// Beyond the thesis (issue 18): an unknown wall across the direct route with a way around.
/// With `on_unknown = "replan"` the obstacle check still fires, the chain holds, the planner
/// replans around the mapped readings and the mission completes; the same world with the
/// thesis's `"stop"` ends blocked.
#[test]
fn an_unknown_wall_is_mapped_and_gone_around_with_replan_and_stops_the_chain_without() {
    let m = fly("unknown-wall", "mission-wall-replan", true);
    assert_eq!(m.code, Some(0), "{}", m.summary);
    assert_eq!(m.summary["outcome"], "completed");
    assert_safe(&m, "unknown-wall");
    let ph = phases(&m);
    assert!(ph.len() >= 2, "a replan: {ph:?}");
    assert_eq!(ph[0]["reached"], false);
    assert!(
        ph[0]["note"]
            .as_str()
            .unwrap_or("")
            .contains("replan 1 of 5"),
        "{}",
        ph[0]["note"]
    );
    // The replanned phase avoided the mapped readings, and every mapped obstacle lies on the
    // wall (within its readings' pad of the true ellipse, centre (1.5, 9), semi-axes 3 x 0.4).
    let mapped = ph[1]["mapped"].as_array().cloned().unwrap_or_default();
    assert!(!mapped.is_empty(), "no mapped obstacle in {}", ph[1]);
    for o in &mapped {
        let (cx, cy) = (
            o[0].as_f64().unwrap_or(f64::NAN),
            o[1].as_f64().unwrap_or(f64::NAN),
        );
        let inside = ((cx - 1.5) / 3.6).powi(2) + ((cy - 9.0) / 1.0).powi(2);
        assert!(inside <= 1.0, "a mapped obstacle off the wall: {o}");
    }
    assert_eq!(
        ph.last().map(|p| p["reached"].clone()),
        Some(Value::Bool(true))
    );
    // The tick of the replan carries the same mapped obstacles in ticks.jsonl.
    let at = ph[1]["start_tick"].as_u64();
    let tick = m.ticks.iter().find(|t| t["tick"].as_u64() == at);
    assert_eq!(tick.map(|t| &t["mapped"]), Some(&ph[1]["mapped"]));
    assert!(m.dir.join("plots/map_end.png").is_file());

    let s = fly("unknown-wall-stop", "mission-wall-stop", false);
    assert_eq!(s.code, Some(3), "{}", s.summary);
    assert_eq!(s.summary["outcome"], "blocked");
    assert_safe(&s, "unknown-wall-stop");
    assert_eq!(phases(&s).len(), 1);
}

/// `thesis-unknown-blocked` with `on_unknown = "replan"`: the wall to the second target is
/// seen while the first is reached; no admissible configuration exists around what has been
/// mapped, and the run ends blocked with the planner's statement (not infeasible: without the
/// map the planner would place the leader on the target).
#[test]
fn thesis_unknown_blocked_with_replan_ends_blocked_with_the_planners_statement() {
    let text = std::fs::read_to_string(
        stem_tests::workspace_root().join("launch/scenarios/thesis-unknown-blocked.toml"),
    )
    .unwrap_or_default()
    .replace("on_unknown = \"stop\"", "on_unknown = \"replan\"");
    assert!(text.contains("on_unknown = \"replan\""));
    let dir = scratch_dir("mission-blocked-replan-file");
    let path = dir.join("thesis-unknown-blocked-replan.toml");
    if let Err(e) = std::fs::write(&path, text) {
        panic!("{}: {e}", path.display());
    }
    let m = fly_path(&path.display().to_string(), "mission-blocked-replan", false);
    assert_eq!(m.code, Some(3), "{}", m.summary);
    assert_eq!(m.summary["outcome"], "blocked");
    assert_safe(&m, "thesis-unknown-blocked (replan)");
    let ph = phases(&m);
    let last = ph.last().cloned().unwrap_or(Value::Null);
    let note = last["note"].as_str().unwrap_or("");
    assert!(
        note.starts_with("blocked: no admissible configuration in the map"),
        "{note}"
    );
    assert!(last["mapped"].as_array().is_some_and(|m| !m.is_empty()));
}

#[test]
fn thesis_unknown_occluding_completes_both_targets() {
    let m = fly("thesis-unknown-occluding", "mission-occluding", false);
    assert_eq!(m.code, Some(0), "{}", m.summary);
    assert_eq!(m.summary["outcome"], "completed");
    assert_safe(&m, "thesis-unknown-occluding");
}

#[test]
fn in_process_runs_are_deterministic() {
    let strip = |m: &Mission| -> Vec<Value> {
        m.ticks
            .iter()
            .map(|t| {
                let mut t = t.clone();
                if let Some(o) = t.as_object_mut() {
                    o.remove("times_ms");
                }
                t
            })
            .collect()
    };
    let a = fly("thesis-unknown-blocked", "determinism-a", false);
    let b = fly("thesis-unknown-blocked", "determinism-b", false);
    assert_eq!(strip(&a), strip(&b));
    assert!(a.dir.join("trajectory.csv").is_file());
}

#[test]
fn a_missing_scenario_is_exit_2_without_running() {
    let run = stem(["sim", "launch/scenarios/does-not-exist.toml", "--no-plots"]);
    assert_eq!(run.code, Some(2));
    assert!(!run.panicked());
    assert!(run.stderr.contains("does-not-exist.toml"), "{}", run.stderr);
}
