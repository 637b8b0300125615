//! End-to-end tests of `stem check SCENARIO` (design 3.2): the real binary, the shipped
//! scenarios and invalid fixtures.

use stem_tests::{Run, scratch_dir, stem};

const SHIPPED: [&str; 3] = [
    "launch/scenarios/thesis-known.toml",
    "launch/scenarios/thesis-unknown-blocked.toml",
    "launch/scenarios/thesis-unknown-occluding.toml",
];

fn check(path: &str) -> Run {
    let run = stem(["check", path]);
    assert!(
        !run.panicked(),
        "stem check {path} panicked:\n{}",
        run.stderr
    );
    run
}

/// Asserts exit 2 with exactly one message on stderr, and returns that message.
fn rejected(path: &str) -> String {
    let run = check(path);
    assert_eq!(run.code, Some(2), "stem check {path}: {run:?}");
    assert!(run.stdout.is_empty(), "nothing on stdout: {}", run.stdout);
    let lines = run.stderr_lines();
    assert_eq!(lines.len(), 1, "one message expected:\n{}", run.stderr);
    assert!(
        lines[0].starts_with(&format!("error: {path}:")),
        "names the file: {}",
        lines[0]
    );
    lines[0].to_string()
}

/// The rows of the obstacle table: `#  center x  center y  a_e  b_e  rad  deg  map`.
fn obstacle_rows(run: &Run) -> Vec<Vec<String>> {
    run.stdout
        .lines()
        .skip_while(|l| !l.starts_with("obstacles ("))
        .skip(2)
        .take_while(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(str::to_string).collect())
        .collect()
}

#[test]
fn thesis_known_has_three_drones_and_six_known_obstacles() {
    let run = check("launch/scenarios/thesis-known.toml");
    assert_eq!(run.code, Some(0), "{run:?}");
    assert!(run.stderr.is_empty(), "{}", run.stderr);
    assert_eq!(run.field("scenario"), Some("thesis-known"));
    assert_eq!(run.field("drones"), Some("3"));
    assert_eq!(run.field("obstacles"), Some("6"));
    assert!(
        run.stdout.contains("6 (6 known, 0 unknown)"),
        "{}",
        run.stdout
    );
    let rows = obstacle_rows(&run);
    assert_eq!(rows.len(), 6, "{}", run.stdout);
    assert!(
        rows.iter()
            .all(|r| r.last().map(String::as_str) == Some("known")),
        "{rows:?}"
    );
    // Table 4.1, obstacle 3: (11.5, 4), semi-axes (2.5, 1), pi/2.
    assert_eq!(
        rows[2][..6],
        ["3", "11.5", "4", "2.5", "1", "1.5707963267948966"]
    );
    // The chain, leader first, and every parameter with its source.
    assert_eq!(run.field("drone"), Some("1"));
    assert!(
        run.stdout.contains("drone 3                0.5    1.5"),
        "{}",
        run.stdout
    );
    let ts = run
        .stdout
        .lines()
        .find(|l| l.trim_start().starts_with("params.ts "))
        .expect("a params.ts row");
    assert_eq!(
        ts.split_whitespace().take(3).collect::<Vec<_>>(),
        ["params.ts", "0.5", "default"]
    );
    assert!(run.stdout.contains("lidar.rays"), "{}", run.stdout);
}

#[test]
fn every_shipped_scenario_passes() {
    for path in SHIPPED {
        let run = check(path);
        assert_eq!(run.code, Some(0), "{path}: {}", run.stderr);
        assert_eq!(run.field("drones"), Some("3"), "{path}");
        assert!(run.stdout.contains("ok: "), "{path}");
    }
}

#[test]
fn unknown_obstacle_scenarios_have_unknown_obstacles() {
    let run = check("launch/scenarios/thesis-unknown-blocked.toml");
    assert!(
        run.stdout.contains("8 (6 known, 2 unknown)"),
        "{}",
        run.stdout
    );
    let rows = obstacle_rows(&run);
    assert_eq!(rows[6].last().map(String::as_str), Some("unknown"));
    assert_eq!(rows[7].last().map(String::as_str), Some("unknown"));
    let run = check("launch/scenarios/thesis-unknown-occluding.toml");
    assert!(
        run.stdout.contains("7 (6 known, 1 unknown)"),
        "{}",
        run.stdout
    );
}

#[test]
fn nan_value_is_rejected_with_its_key_and_place() {
    let m = rejected("tests/fixtures/nan-value.toml");
    assert!(
        m.contains("nan-value.toml:11:1: params.v_max must be finite"),
        "{m}"
    );
}

#[test]
fn unknown_key_is_rejected_with_its_place_and_the_expected_keys() {
    let m = rejected("tests/fixtures/unknown-key.toml");
    assert!(
        m.contains("unknown-key.toml:12:1: unknown field `spee`"),
        "{m}"
    );
    assert!(m.contains("expected one of `ts`"), "{m}");
    assert!(m.contains("(in [params])"), "{m}");
}

#[test]
fn syntax_error_is_rejected_with_line_and_column() {
    let m = rejected("tests/fixtures/syntax-error.toml");
    assert!(
        m.contains("syntax-error.toml:8:9: key with no value, expected `=`"),
        "{m}"
    );
}

#[test]
fn drone_inside_an_obstacle_is_rejected() {
    let m = rejected("tests/fixtures/drone-in-obstacle.toml");
    assert!(
        m.contains(":5:24: drone 2 at (1.5, 0) is inside known obstacle 1"),
        "{m}"
    );
}

#[test]
fn seventeen_drones_are_rejected() {
    let m = rejected("tests/fixtures/seventeen-drones.toml");
    assert!(
        m.contains(":5:1: chain.initial lists 17 drones; Nd must be in 1..=16"),
        "{m}"
    );
}

#[test]
fn missing_file_exits_2_naming_the_path() {
    let m = rejected("tests/fixtures/no-such-file.toml");
    assert!(m.contains("cannot read the scenario file"), "{m}");
}

#[test]
fn unreadable_input_never_panics() {
    let dir = scratch_dir("check-garbage");
    let cases: [(&str, &[u8]); 5] = [
        ("empty.toml", b""),
        ("binary.toml", &[0xff, 0xfe, 0x00, 0x9f]),
        ("nested.toml", b"name = [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]\n"),
        ("huge-int.toml", b"name = \"x\"\n[chain]\ninitial = [[1e308, 1e308]]\n[mission]\ntargets = [[0.0, 1.0]]\nmax_ticks = 99999999999999999999\n"),
        ("far.toml", b"name = \"x\"\n[chain]\ninitial = [[1e308, -1e308]]\n[mission]\ntargets = [[0.0, 1.0]]\n"),
    ];
    for (name, bytes) in cases {
        let path = dir.join(name);
        std::fs::write(&path, bytes).expect("write the case");
        let run = stem([std::ffi::OsStr::new("check"), path.as_os_str()]);
        assert!(!run.panicked(), "{name}: {}", run.stderr);
        assert_eq!(run.code, Some(2), "{name}: {run:?}");
        assert!(!run.stderr.trim().is_empty(), "{name}: a message");
    }
    // A directory is not a scenario file.
    let run = stem([std::ffi::OsStr::new("check"), dir.as_os_str()]);
    assert_eq!(run.code, Some(2), "{run:?}");
    assert!(!run.panicked());
}
