//! Bad input on the command line (issue 8, item 6; design 3.2): every bad flag, scenario or
//! graph file exits 2 with one message, never a panic or a backtrace, and nothing runs; an
//! unreachable target ends the run with outcome `infeasible` and a message, not a hang.

use serde_json::Value;
use std::path::{Path, PathBuf};
use stem_tests::{Run, scratch_dir, stem_env, workspace_path};

/// Runs `stem` with backtraces on, so that a panic would show one.
fn stem_bt(args: &[&str]) -> Run {
    stem_env(args, &[("RUST_BACKTRACE", "1")])
}

/// Asserts the contract of a rejected command line: exit 2, nothing on stdout, one `error:`
/// message on stderr (clap's usage lines may follow it), no panic, no backtrace. Returns the
/// message line.
fn rejected(args: &[&str]) -> String {
    let run = stem_bt(args);
    let what = format!("stem {}", args.join(" "));
    assert!(!run.panicked(), "{what} panicked:\n{}", run.stderr);
    assert!(
        !run.stderr.contains("stack backtrace") && !run.stderr.contains("RUST_BACKTRACE"),
        "{what}: a backtrace:\n{}",
        run.stderr
    );
    assert_eq!(run.code, Some(2), "{what}: {run:?}");
    assert!(run.stdout.is_empty(), "{what}: stdout {:?}", run.stdout);
    let errors: Vec<&str> = run
        .stderr_lines()
        .into_iter()
        .filter(|l| l.starts_with("error"))
        .collect();
    assert_eq!(errors.len(), 1, "{what}: one message:\n{}", run.stderr);
    errors[0].to_string()
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

const KNOWN: &str = "launch/scenarios/thesis-known.toml";

#[test]
fn bad_flags_exit_2_with_one_message() {
    // No arguments at all: clap's help, on stderr, exit 2.
    let run = stem_bt(&[]);
    assert_eq!(run.code, Some(2), "{run:?}");
    assert!(!run.panicked() && run.stdout.is_empty(), "{run:?}");
    assert!(
        run.stderr.contains("Usage: stem <COMMAND>"),
        "{}",
        run.stderr
    );
    let cases: &[&[&str]] = &[
        &["frobnicate"],
        &["sim"],
        &["sim", KNOWN, "--bogus"],
        &["sim", KNOWN, "--out"],
        &["check"],
        &["check", KNOWN, "--print", "colour"],
        &["launch", KNOWN, "--rate", "fast"],
        &["launch", KNOWN, "--rate", "x"],
        &["launch", KNOWN, "--rate", "x-3"],
        &["launch", KNOWN, "--graph"],
        &["sweep", "--count", "many"],
        &["sweep", "--count", "-1"],
        &["show", KNOWN, "--bogus"],
        &["record", KNOWN],
    ];
    for args in cases {
        rejected(args);
    }
}

#[test]
fn bad_swaps_name_the_problem() {
    let m = rejected(&["launch", KNOWN, "--swap", "mpc"]);
    assert!(m.contains("expected ROLE=CMD"), "{m}");
    let m = rejected(&["launch", KNOWN, "--swap", "ghost=stem-mpc"]);
    assert!(m.contains("role `ghost` is not in the graph"), "{m}");
    let m = rejected(&["launch", KNOWN, "--swap", "mpc= "]);
    assert!(m.contains("empty command"), "{m}");
}

#[test]
fn bad_scenarios_are_rejected_by_every_command() {
    let dir = scratch_dir("badinput-scenarios");
    let missing = dir.join("no-such-file.toml");
    let nan = workspace_path("tests/fixtures/nan-value.toml");
    let far = workspace_path("tests/fuzz-corpus/scenario/obstacle-center-1e308.toml");
    for file in [&missing, &nan, &far] {
        rejected_by_every_command(&dir, file);
    }
}

/// Runs `check`, `sim`, `launch` and `show` on `file` (run directories under `dir`) and
/// asserts each is [`rejected`] with a message naming the file, and that nothing ran (no run
/// directory). Returns each command's message.
fn rejected_by_every_command(dir: &Path, file: &Path) -> Vec<(&'static str, String)> {
    let f = path_str(file);
    ["check", "sim", "launch", "show"]
        .into_iter()
        .map(|cmd| {
            let out = dir.join(format!("out-{cmd}"));
            let args: Vec<&str> = match cmd {
                "sim" | "launch" => vec![cmd, f, "--out", path_str(&out), "--no-plots"],
                "show" => vec![cmd, f, "--out", path_str(&out)],
                _ => vec![cmd, f],
            };
            let m = rejected(&args);
            assert!(m.starts_with(&format!("error: {f}:")), "{cmd}: {m}");
            assert!(
                !out.exists(),
                "stem {cmd} {f}: nothing runs, no run directory"
            );
            (cmd, m)
        })
        .collect()
}

/// Issue 17, item 4: files that looked valid and crashed or hung a command (`ts = 1e9`: a
/// 1.9e13-byte allocation; `range = 1e300`: a free space that never stopped growing;
/// `max_ticks = 1e15`: a recording without end; 4 million targets: 3.2 GB in `stem check`; a
/// FIFO: `stem check` blocked for ever) are refused by every command with exit 2, the bound in
/// the message, and nothing run.
#[test]
fn files_that_would_crash_or_hang_are_refused_with_their_bound() {
    let dir = scratch_dir("badinput-bounds");
    let base = "name = \"b\"\n[chain]\ninitial = [[3.0, 0.0], [1.5, 0.0]]\n[mission]\n";
    let targets = "targets = [[11.5, 8.5]]\n";
    let many: Vec<&str> = vec!["[11.5, 8.5]"; 10_001];
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "ts",
            format!("{base}{targets}[params]\nts = 1e9\n"),
            "at most 10000 per tick",
        ),
        (
            "range",
            format!("{base}{targets}[lidar]\nrange = 1e300\n"),
            "at most 1000 m",
        ),
        (
            "ticks",
            format!("{base}{targets}max_ticks = 1000000000000000\n"),
            "must be in 1..=50000",
        ),
        (
            "targets",
            format!("{base}targets = [{}]\n", many.join(", ")),
            "10001 targets; at most 10000",
        ),
        (
            "big",
            format!("{base}{targets}{}", "# padding\n".repeat(120_000)),
            "at most 1048576 bytes",
        ),
    ];
    let mut files = Vec::new();
    for (name, text, want) in &cases {
        let f = dir.join(format!("{name}.toml"));
        if let Err(e) = std::fs::write(&f, text) {
            panic!("cannot write {}: {e}", f.display());
        }
        files.push((f, *want));
    }
    let fifo = dir.join("fifo.toml");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    assert!(made.is_ok_and(|s| s.success()), "mkfifo {}", fifo.display());
    files.push((fifo, "not a regular file"));
    for (file, want) in &files {
        for (cmd, m) in rejected_by_every_command(&dir, file) {
            assert!(m.contains(want), "stem {cmd} {}: {m}", file.display());
        }
    }
}

/// Issue 17, item 6: a full disk used to be noticed at the end (`ticks.jsonl` stopped at tick
/// 18 while the mission flew on, then exit 2, "invalid input"). The first failed write now
/// stops the run, exit 1, with the file named. `/dev/full` plays the full disk: `ticks.jsonl`
/// is a link to it.
#[test]
fn a_failed_write_stops_the_run_with_exit_1() {
    let dir = scratch_dir("badinput-full-disk");
    for cmd in ["sim", "launch"] {
        let out = dir.join(cmd);
        let _ = std::fs::create_dir_all(&out);
        let link = out.join("ticks.jsonl");
        if let Err(e) = std::os::unix::fs::symlink("/dev/full", &link) {
            panic!("cannot link {}: {e}", link.display());
        }
        let run = stem_bt(&[cmd, KNOWN, "--out", path_str(&out), "--no-plots"]);
        assert!(!run.panicked(), "{cmd}: {}", run.stderr);
        assert_eq!(run.code, Some(1), "{cmd}: {run:?}");
        assert!(
            run.stderr.contains("ticks.jsonl: write failed") && run.stderr.contains("stopped"),
            "{cmd}: {}",
            run.stderr
        );
        assert!(
            !run.stdout.contains("after"),
            "{cmd} flew on: {}",
            run.stdout
        );
    }
}

/// Every invalid file of the fuzz corpus gives, through `stem check`, one `error:` line naming
/// the file, then only lines naming the file (one per problem).
#[test]
fn the_fuzz_corpus_through_stem_check() {
    let dir = workspace_path("tests/fuzz-corpus/scenario");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("the corpus")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    files.sort();
    let mut invalid = 0;
    for file in &files {
        let f = path_str(file);
        let run = stem_bt(&["check", f]);
        assert!(!run.panicked(), "{f}: {}", run.stderr);
        if run.code == Some(0) {
            continue;
        }
        invalid += 1;
        let m = rejected(&["check", f]);
        assert!(m.starts_with(&format!("error: {f}:")), "{m}");
        for line in run.stderr_lines().iter().skip(1) {
            assert!(line.starts_with(&format!("{f}:")), "{f}: {line}");
        }
    }
    assert!(invalid >= 10, "{invalid} invalid files in the corpus");
}

#[test]
fn bad_graph_files_are_rejected_before_anything_runs() {
    let dir = scratch_dir("badinput-graphs");
    let corpus = workspace_path("tests/fuzz-corpus/graph");
    for name in [
        "when-on-core-role.toml",
        "literal-lidar-1.toml",
        "role-with-slash.toml",
        "drone-arg-without-per.toml",
        "multi-line-value.toml",
        "empty.toml",
    ] {
        let g = corpus.join(name);
        let out = dir.join(name);
        let m = rejected(&[
            "launch",
            KNOWN,
            "--graph",
            path_str(&g),
            "--out",
            path_str(&out),
            "--no-plots",
        ]);
        assert!(
            m.starts_with(&format!("error: {}:", g.display())),
            "{name}: {m}"
        );
        assert!(!out.exists(), "{name}: nothing runs");
    }
    let m = rejected(&["launch", KNOWN, "--graph", "no/such/graph.toml"]);
    assert!(m.starts_with("error: no/such/graph.toml:"), "{m}");
}

/// A target beyond the reach of the chain (three tethers of at most 8 m, a target 60 m out):
/// the first target is reached, the second ends the run `infeasible` with a message, at once.
#[test]
fn an_unreachable_target_ends_infeasible_with_a_message() {
    let dir = scratch_dir("badinput-infeasible");
    let scenario = dir.join("unreachable.toml");
    std::fs::write(
        &scenario,
        "name = \"unreachable\"\n[chain]\ninitial = [[3.0, 0.0], [1.5, 0.0], [0.5, 1.5]]\n\
         [mission]\ntargets = [[4.0, 2.0], [60.0, 0.0]]\nmax_ticks = 3000\n",
    )
    .expect("write the scenario");
    let out = dir.join("run");
    let run = stem_bt(&[
        "sim",
        path_str(&scenario),
        "--out",
        path_str(&out),
        "--no-plots",
    ]);
    assert!(!run.panicked(), "{}", run.stderr);
    assert_eq!(run.code, Some(3), "{run:?}");
    assert!(
        run.stdout.contains("unreachable: infeasible after"),
        "{}",
        run.stdout
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let s: Value = serde_json::from_str(&text).expect("JSON");
    assert_eq!(s["outcome"], "infeasible", "{s}");
    let phases = s["phases"].as_array().expect("phases");
    assert_eq!(phases.len(), 2, "{s}");
    assert_eq!(phases[0]["reached"], true, "{s}");
    assert_eq!(phases[1]["reached"], false, "{s}");
    let note = phases[1]["note"].as_str().unwrap_or("");
    assert!(!note.trim().is_empty(), "the phase says why: {s}");
    let ticks = s["ticks"].as_u64().expect("ticks");
    assert_eq!(
        ticks,
        phases[1]["end_tick"].as_u64().expect("end_tick") + 1,
        "the run ends on the tick the target is found infeasible: {s}"
    );
    assert!(ticks < 3000, "{s}");
}
