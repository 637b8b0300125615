//! `stem sweep` end to end (design 3.2, docs/sweep.md): a small sweep runs, writes its table and
//! summary, is deterministic, and every generated scenario file is valid.

use serde_json::Value;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use stem_tests::{Run, scratch_dir, stem};

const SEED: &str = "11";
const COUNT: usize = 6;
const DRONES: &str = "2";

/// Columns whose values are wall-clock measurements (the only ones allowed to differ between
/// two sweeps with the same seed).
const TIMING: [&str; 6] = [
    "tick_p50_ms",
    "tick_p99_ms",
    "mpc_p50_ms",
    "mpc_p99_ms",
    "planner_max_ms",
    "run_s",
];

/// The mission outcomes a row may have (the sweep's own `invalid` and `error` excluded).
const OUTCOMES: [&str; 5] = ["completed", "blocked", "infeasible", "timeout", "aborted"];

fn run_sweep(name: &str) -> (Run, PathBuf) {
    let dir = scratch_dir(name);
    let args: Vec<OsString> = vec![
        "sweep".into(),
        "--seed".into(),
        SEED.into(),
        "--count".into(),
        COUNT.to_string().into(),
        "--drones".into(),
        DRONES.into(),
        "--out".into(),
        dir.clone().into_os_string(),
    ];
    let run = stem(args);
    (run, dir)
}

/// The first sweep, shared by the tests that only read it.
fn first() -> &'static (Run, PathBuf) {
    static FIRST: OnceLock<(Run, PathBuf)> = OnceLock::new();
    FIRST.get_or_init(|| run_sweep("sweep-a"))
}

/// Splits one CSV line (RFC 4180 quoting, no line breaks inside fields).
fn split_csv(line: &str) -> Vec<String> {
    let mut fields = Vec::new();
    let mut field = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => fields.push(std::mem::take(&mut field)),
            _ => field.push(c),
        }
    }
    fields.push(field);
    fields
}

/// The header and the rows of `DIR/table.csv`.
fn table(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let path = dir.join("table.csv");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let mut lines = text.lines();
    let header = split_csv(lines.next().unwrap_or_default());
    let rows: Vec<Vec<String>> = lines.map(split_csv).collect();
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(
            r.len(),
            header.len(),
            "row {i} of {}: {r:?}",
            path.display()
        );
    }
    (header, rows)
}

fn column(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

fn assert_ran(run: &Run) {
    assert!(!run.panicked(), "stem sweep panicked:\n{}", run.stderr);
    assert_eq!(
        run.code,
        Some(0),
        "stem sweep exit code (3 = a collision)\nstdout:\n{}\nstderr:\n{}",
        run.stdout,
        run.stderr
    );
}

#[test]
fn small_sweep_writes_table_and_summary() {
    let (run, dir) = first();
    assert_ran(run);
    assert!(run.stdout.contains("collisions"), "{}", run.stdout);

    let (header, rows) = table(dir);
    assert_eq!(rows.len(), COUNT);
    for name in [
        "name",
        "scenario",
        "target_kinds",
        "outcome",
        "message",
        "ticks",
        "strategies",
        "free_drones",
        "collisions",
        "min_drone_clearance",
        "min_tether_clearance",
        "min_inter_drone_distance",
        "max_tether_length",
        "max_abs_velocity",
        "max_abs_acceleration",
        "tether_overlength",
        "mpc_fallback_ticks",
        "mpc_infeasible_ticks",
    ]
    .into_iter()
    .chain(TIMING)
    {
        column(&header, name);
    }
    let (name, collisions) = (column(&header, "name"), column(&header, "collisions"));
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r[name], format!("sweep-s{SEED}-d{DRONES}-{i:04}"));
        assert_eq!(r[collisions], "0", "{r:?}");
        assert!(
            dir.join("runs")
                .join(&r[name])
                .join("summary.json")
                .is_file()
        );
    }

    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let summary: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(summary["count"], COUNT);
    assert_eq!(summary["collisions_total"], 0);
    let histogram: u64 = summary["outcomes"]
        .as_object()
        .map(|o| o.values().filter_map(Value::as_u64).sum())
        .unwrap_or(0);
    assert_eq!(histogram, COUNT as u64, "{text}");
    let share = summary["reachable_reached_share"].as_f64();
    assert!(share.is_some_and(|s| (0.0..=1.0).contains(&s)), "{text}");
    assert!(summary["wall_time_s"].as_f64().is_some_and(|t| t > 0.0));

    // The oracle (issue 18): every target classed; a beyond-reach target is never admissible,
    // and the summary counts the admissible ones and how many were reached.
    let (kinds, oracle, reached) = (
        column(&header, "target_kinds"),
        column(&header, "oracle"),
        column(&header, "reached"),
    );
    let (mut admissible, mut admissible_reached) = (0u64, 0u64);
    for r in &rows {
        let k: Vec<&str> = r[kinds].split(';').collect();
        let o: Vec<&str> = r[oracle].split(';').collect();
        let got: Vec<&str> = r[reached].split(';').collect();
        assert_eq!(k.len(), o.len(), "{r:?}");
        for ((kind, class), hit) in k.iter().zip(&o).zip(&got) {
            assert!(matches!(*class, "admissible" | "not_admissible"), "{r:?}");
            if *kind == "beyond_reach" {
                assert_eq!(*class, "not_admissible", "{r:?}");
            }
            if *class == "admissible" {
                admissible += 1;
                admissible_reached += u64::from(*hit == "yes");
            }
        }
    }
    assert_eq!(summary["admissible_targets"], admissible, "{text}");
    assert_eq!(summary["admissible_reached"], admissible_reached, "{text}");
}

#[test]
fn same_seed_gives_the_same_table_except_timing() {
    let (run_a, dir_a) = first();
    let (run_b, dir_b) = run_sweep("sweep-b");
    assert_ran(run_a);
    assert_ran(&run_b);
    let (header, rows_a) = table(dir_a);
    let (header_b, rows_b) = table(&dir_b);
    assert_eq!(header, header_b);
    assert_eq!(rows_a.len(), rows_b.len());
    let timing: Vec<usize> = TIMING.iter().map(|t| column(&header, t)).collect();
    for (a, b) in rows_a.iter().zip(&rows_b) {
        for (c, h) in header.iter().enumerate() {
            if !timing.contains(&c) {
                assert_eq!(a[c], b[c], "column {h} of {}", a[0]);
            }
        }
    }
}

#[test]
fn generated_scenarios_are_valid() {
    let (run, dir) = first();
    assert_ran(run);
    let (header, rows) = table(dir);
    let (outcome, file) = (column(&header, "outcome"), column(&header, "scenario"));
    for r in &rows {
        assert!(
            OUTCOMES.contains(&r[outcome].as_str()),
            "{}: outcome {:?} ({})",
            r[0],
            r[outcome],
            r[column(&header, "message")]
        );
        let path = dir.join(&r[file]);
        let check = stem([OsString::from("check"), path.clone().into_os_string()]);
        assert_eq!(
            check.code,
            Some(0),
            "stem check {}:\n{}",
            path.display(),
            check.stderr
        );
    }
}

#[test]
fn bad_arguments_exit_2_before_anything_runs() {
    let dir = scratch_dir("sweep-bad");
    for args in [
        ["--seed", "1", "--count", "0", "--drones", "2"],
        ["--seed", "1", "--count", "2", "--drones", "0"],
        ["--seed", "1", "--count", "2", "--drones", "17"],
        ["--seed", "x", "--count", "2", "--drones", "2"],
        ["--seed", "1", "--count", "2", "--on-unknown", "ignore"],
    ] {
        let mut argv: Vec<OsString> = vec!["sweep".into()];
        argv.extend(args.iter().map(OsString::from));
        argv.extend(["--out".into(), dir.clone().into_os_string()]);
        let run = stem(argv);
        assert_eq!(run.code, Some(2), "{args:?}: {}", run.stderr);
        assert!(!dir.join("table.csv").exists(), "{args:?} wrote a table");
    }
}

/// `--on-unknown` (issue 18) is written into every generated scenario's `[mission]`; without it
/// the files leave the key out (the default, `replan`).
#[test]
fn on_unknown_is_written_into_the_generated_scenarios() {
    let dir = scratch_dir("sweep-on-unknown");
    let run = stem([
        OsString::from("sweep"),
        "--seed".into(),
        SEED.into(),
        "--count".into(),
        "1".into(),
        "--drones".into(),
        DRONES.into(),
        "--on-unknown".into(),
        "stop".into(),
        "--out".into(),
        dir.clone().into_os_string(),
    ]);
    assert_ran(&run);
    let file = dir.join(format!("scenarios/sweep-s{SEED}-d{DRONES}-0000.toml"));
    let text = std::fs::read_to_string(&file).unwrap_or_default();
    assert!(
        text.contains("on_unknown = \"stop\""),
        "{}:\n{text}",
        file.display()
    );
    let (run, dir) = first();
    assert_ran(run);
    let text =
        std::fs::read_to_string(dir.join(format!("scenarios/sweep-s{SEED}-d{DRONES}-0000.toml")))
            .unwrap_or_default();
    assert!(!text.is_empty() && !text.contains("on_unknown"), "{text}");
}

/// `--freespace corridor` writes `[freespace] method = "corridor"` into every generated file
/// (which the runs read back); without the flag the files leave the section out. An unknown
/// method exits 2.
#[test]
fn freespace_method_is_written_into_the_generated_scenarios() {
    let dir = scratch_dir("sweep-freespace");
    let run = stem([
        OsString::from("sweep"),
        "--seed".into(),
        SEED.into(),
        "--count".into(),
        "1".into(),
        "--drones".into(),
        DRONES.into(),
        "--freespace".into(),
        "corridor".into(),
        "--out".into(),
        dir.clone().into_os_string(),
    ]);
    assert_ran(&run);
    let file = dir.join(format!("scenarios/sweep-s{SEED}-d{DRONES}-0000.toml"));
    let text = std::fs::read_to_string(&file).unwrap_or_default();
    assert!(
        text.contains("[freespace]") && text.contains("method = \"corridor\""),
        "{}:\n{text}",
        file.display()
    );
    let (run, first_dir) = first();
    assert_ran(run);
    let text = std::fs::read_to_string(
        first_dir.join(format!("scenarios/sweep-s{SEED}-d{DRONES}-0000.toml")),
    )
    .unwrap_or_default();
    assert!(!text.is_empty() && !text.contains("[freespace]"), "{text}");
    let bad = stem([
        OsString::from("sweep"),
        "--seed".into(),
        SEED.into(),
        "--count".into(),
        "1".into(),
        "--freespace".into(),
        "voronoi".into(),
    ]);
    assert_eq!(bad.code, Some(2), "{}", bad.stderr);
}
