//! The stack under model mismatch (issue 9): `stem sim` (the real binary) flies the thesis's
//! known-environment mission on the tethered plant with noisy sensors, and the run directory
//! reports the tethers.

use serde_json::Value;
use stem_tests::{num, scratch_dir, stem};

/// Runs `stem sim SCENARIO --no-plots` into a scratch directory named `name`; returns the
/// directory, the exit code and the summary.
fn sim(scenario: &str, name: &str) -> (std::path::PathBuf, Option<i32>, Value) {
    let out = scratch_dir(name);
    let out_s = out.display().to_string();
    let run = stem(["sim", scenario, "--out", out_s.as_str(), "--no-plots"]);
    assert!(!run.panicked(), "stem sim panicked:\n{}", run.stderr);
    let summary: Value = match std::fs::read_to_string(out.join("summary.json")) {
        Ok(t) => serde_json::from_str(&t).unwrap_or(Value::Null),
        Err(e) => panic!("no summary.json: {e}\n{}", run.stderr),
    };
    (out, run.code, summary)
}

#[test]
fn thesis_known_on_the_tethered_plant_completes_without_collision() {
    let (out, code, summary) = sim(
        "launch/scenarios/thesis-known-tethered.toml",
        "plant-known-tethered",
    );
    assert_eq!(code, Some(0), "{summary}");
    assert_eq!(summary["outcome"], "completed");
    let phases = summary["phases"].as_array().cloned().unwrap_or_default();
    assert_eq!(phases.len(), 2);
    assert!(phases.iter().all(|p| p["reached"] == true));

    // Safety against the true world, every 1 ms substep.
    let s = &summary["safety"];
    assert_eq!(num(s, &["collisions"]), 0.0);
    assert!(num(s, &["min_drone_clearance"]) > 0.0);
    assert!(num(s, &["min_tether_clearance"]) > 0.0);
    assert_eq!(num(s, &["tether_overlength"]), 0.0);
    assert!(num(s, &["max_tether_length"]) <= 8.0);
    // The bounds of the MPC hold on the true plant too (issue 9): the MPC tightens them by
    // the margins derived from [plant] (stem_core::mpc::robust_margins).
    assert!(num(s, &["max_abs_velocity"]) <= 1.0, "{s}");
    assert!(num(s, &["max_abs_acceleration"]) <= 2.0, "{s}");
    assert!(num(s, &["min_inter_drone_distance"]) >= 1.5 - 1e-9, "{s}");
    // 500 substeps per tick (1 ms), plus the initial instant; the last tick ends the mission
    // without integrating.
    let flown = num(&summary, &["ticks"]) - 1.0;
    assert_eq!(num(s, &["substeps"]), 500.0 * flown + 1.0);

    // The plant section: tensions, slack, winch lengths within their bounds.
    let p = &summary["plant"];
    assert_eq!(p["model"], "tethered");
    assert_eq!(num(p, &["substep"]), 0.001);
    let max_t = num(p, &["max_tension"]);
    assert!(max_t > 0.5 && max_t.is_finite(), "max tension {max_t}");
    for key in [
        "max_tension_per_tether",
        "slack_time_per_tether",
        "min_unwound_per_tether",
        "max_unwound_per_tether",
    ] {
        assert_eq!(p[key].as_array().map(Vec::len), Some(3), "{key}");
    }
    for j in 0..3 {
        let lo = p["min_unwound_per_tether"][j].as_f64().unwrap_or(f64::NAN);
        let hi = p["max_unwound_per_tether"][j].as_f64().unwrap_or(f64::NAN);
        assert!(
            lo >= 2.0 - 1e-9 && hi <= 8.0 + 1e-9,
            "tether {j}: {lo}..{hi}"
        );
    }
    // The chain starts bunched (every tether shorter than tether_min = 2 m), so each tether is
    // slack for a while, and taut for most of the flight out.
    let time = num(p, &["time"]);
    assert!((time - 0.5 * flown).abs() < 1e-6);
    for j in 0..3 {
        let slack = p["slack_time_per_tether"][j].as_f64().unwrap_or(f64::NAN);
        assert!(
            slack > 0.0 && slack < 0.5 * time,
            "tether {j} slack {slack} s"
        );
    }

    // trajectory.csv: the contract columns first, then the tether columns, on every row.
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap_or_default();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some(
            "t,drone,x,y,vx,vy,tether_unwound,tether_span,tension,slack,winch_rate,winch_torque,mass"
        )
    );
    let mut rows = 0usize;
    let mut max_csv_tension: f64 = 0.0;
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 13, "{line}");
        let v = |i: usize| f[i].parse::<f64>().unwrap_or(f64::NAN);
        let (unwound, span, tension, slack) = (v(6), v(7), v(8), v(9));
        assert!((2.0 - 1e-9..=8.0 + 1e-9).contains(&unwound), "{line}");
        // Slack exactly when the ends are no farther apart than the unwound length.
        assert_eq!(slack == 1.0, span <= unwound, "{line}");
        assert_eq!(slack == 1.0, tension == 0.0, "{line}");
        assert!(v(12) > 1.5, "{line}");
        max_csv_tension = max_csv_tension.max(tension);
        rows += 1;
    }
    assert_eq!(rows as f64, 3.0 * (500.0 * flown + 1.0));
    assert!((max_csv_tension - max_t).abs() < 1e-9 * max_t.max(1.0));
}

/// thesis-unknown-occluding on the tethered plant with noise: before the robust margins, the
/// inter-drone distance fell to 1.466 m (d_min 1.5) and the true acceleration reached
/// 2.38 m/s^2 (a_max 2).
#[test]
fn occluding_on_the_tethered_plant_keeps_every_bound() {
    let (_, code, summary) = sim(
        "launch/scenarios/thesis-unknown-occluding-tethered.toml",
        "plant-occluding-tethered",
    );
    assert_eq!(code, Some(0), "{summary}");
    assert_eq!(summary["outcome"], "completed", "{summary}");
    let s = &summary["safety"];
    assert_eq!(num(s, &["collisions"]), 0.0);
    assert_eq!(num(s, &["tether_overlength"]), 0.0);
    assert!(num(s, &["max_abs_velocity"]) <= 1.0, "{s}");
    assert!(num(s, &["max_abs_acceleration"]) <= 2.0, "{s}");
    assert!(num(s, &["min_inter_drone_distance"]) >= 1.5 - 1e-9, "{s}");
}
