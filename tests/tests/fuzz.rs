//! Fuzzing of the two file parsers (issue 8, item 6): the scenario parser
//! (`RawScenario::from_toml_str`, `Scenario::from_toml_str`) and the process-graph parser
//! (`Graph::parse`).
//!
//! Inputs: arbitrary bytes, a soup of TOML tokens and scenario keys, and structure-aware
//! mutations of the real files (`launch/scenarios/*.toml`, `tests/fixtures/*.toml`,
//! `launch/graphs/default.toml`): lines deleted, duplicated, swapped or inserted, characters
//! flipped, numbers replaced by NaN, infinities, huge, negative or mistyped values, unknown keys.
//!
//! Properties, for every input:
//! - the parser returns (no panic: proptest reports a panic as a failure, with the input);
//! - an error names the file and, on every line, a place (`FILE:LINE:COL:` whenever the
//!   problem has a place in the text, at least `FILE:`) and the problem;
//! - a scenario the parser accepts really is valid (every rule of design 3.1 re-checked here),
//!   re-serialises to TOML that parses to the same scenario, and passes `Scenario::from_raw`;
//! - a graph the parser accepts expands, for 1, 3 and 16 drones, to unique roles covering
//!   every core role and `lidar-1 .. lidar-N`, with no placeholder left.
//!
//! Cases: proptest's default (256 per property) in CI; `STEM_FUZZ_CASES=N` for a long run, e.g.
//! `STEM_FUZZ_CASES=100000 cargo test --release -p stem-tests --test fuzz`. The inputs worth
//! keeping (regressions found and hand-made edge cases) are in `tests/fuzz-corpus/{scenario,graph}/`
//! and replayed by [`corpus_replays`] on every run.

use proptest::prelude::*;
use proptest::sample::select;
use proptest::test_runner::Config;
use std::path::{Path, PathBuf};
use stem_cli::graph::{CORE_ROLES, Graph};
use stem_core::Vec2;
use stem_core::scenario::{
    ErrorKind, MAX_DRONES, MAX_HORIZON, MAX_NP, MAX_RAYS, RawScenario, Scenario, ScenarioError,
};
use stem_tests::workspace_path;

/// The file name the scenario parser is given (it only appears in messages).
const SCENARIO_FILE: &str = "fuzz/scenario.toml";
/// The source name the graph parser is given.
const GRAPH_FILE: &str = "fuzz/graph.toml";

// ---------------------------------------------------------------------------------------------
// Properties
// ---------------------------------------------------------------------------------------------

/// Checks one line of an error message: `FILE:` then either `LINE:COL: problem` or `problem`,
/// with a problem that says something.
fn check_message_line(line: &str, file: &str, text: &str) -> Result<(), String> {
    let rest = line
        .strip_prefix(file)
        .and_then(|r| r.strip_prefix(':'))
        .ok_or_else(|| format!("the line does not start with `{file}:`: {line:?}"))?;
    let mut parts = rest.splitn(3, ':');
    let (a, b) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let problem = match (a.parse::<usize>(), b.parse::<usize>(), parts.next()) {
        (Ok(l), Ok(c), Some(p)) => {
            let lines = text.split('\n').count();
            if l == 0 || l > lines || c == 0 {
                return Err(format!(
                    "place {l}:{c} is outside the text ({lines} lines): {line:?}"
                ));
            }
            p
        }
        _ => rest,
    };
    if !problem.chars().any(char::is_alphabetic) {
        return Err(format!("no problem named: {line:?}"));
    }
    Ok(())
}

/// An error of the scenario parser names the file, a place and the problem on every line.
fn check_scenario_error(e: &ScenarioError, text: &str) -> Result<(), String> {
    if e.file != SCENARIO_FILE {
        return Err(format!("error names file {:?}", e.file));
    }
    if e.issues.is_empty() {
        return Err("an error without a problem".into());
    }
    for issue in &e.issues {
        if issue.message.contains('\n') || issue.message.trim().is_empty() {
            return Err(format!("issue message {:?}", issue.message));
        }
        // Problems found by validation always have a place in the text: the key, or the
        // deepest part of its path that is written.
        if e.kind == ErrorKind::Invalid && issue.location.is_none() {
            return Err(format!("invalid value without a place: {}", issue.message));
        }
    }
    let shown = e.to_string();
    for line in shown.lines() {
        check_message_line(line, SCENARIO_FILE, text)?;
    }
    Ok(())
}

/// Re-checks every rule of design 3.1 on an accepted scenario.
fn check_valid_scenario(s: &Scenario) -> Result<(), String> {
    let fail = |what: String| Err(format!("accepted, but {what}"));
    let nd = s.nd();
    if !(1..=MAX_DRONES).contains(&nd) {
        return fail(format!("Nd = {nd}"));
    }
    if s.name.trim().is_empty() || s.name.contains('/') || s.name.chars().any(char::is_control) {
        return fail(format!("name {:?}", s.name));
    }
    if s.targets.is_empty() || s.max_ticks == 0 {
        return fail("no targets or max_ticks = 0".into());
    }
    let finite = |p: &Vec2| p.x.is_finite() && p.y.is_finite();
    if !finite(&s.ground_station) || !s.initial.iter().all(finite) || !s.targets.iter().all(finite)
    {
        return fail("a non-finite position".into());
    }
    let p = &s.params;
    let positive = [
        p.ts,
        p.tether_max,
        p.v_max,
        p.a_max,
        p.tau,
        p.k_pos,
        p.k_vel,
        p.substep,
        s.lidar.range,
        s.plant.substep,
    ];
    if !positive.iter().all(|v| v.is_finite() && *v > 0.0) {
        return fail(format!("a non-positive parameter in {positive:?}"));
    }
    let non_negative = [p.d_emergency, p.tether_min, p.d_min, p.delta, p.sigma];
    if !non_negative.iter().all(|v| v.is_finite() && *v >= 0.0) {
        return fail(format!("a negative parameter in {non_negative:?}"));
    }
    if p.tether_min > p.tether_max || p.substep > p.ts || p.substep > 0.01 {
        return fail("tether_min > tether_max or substep out of range".into());
    }
    if !(1..=MAX_HORIZON).contains(&p.horizon)
        || !(3..=MAX_NP).contains(&p.np)
        || !(1..=MAX_RAYS).contains(&s.lidar.rays)
        || p.v_follow == 0
        || p.v_backtrack == 0
    {
        return fail("a count out of range".into());
    }
    let r = p.drone_radius;
    if !(r.is_finite() && r >= 0.0) {
        return fail(format!("drone_radius {r}"));
    }
    let vehicles: Vec<Vec2> = s
        .initial
        .iter()
        .copied()
        .chain([s.ground_station])
        .collect();
    for o in &s.obstacles {
        let (a, b) = o.ellipse.semi_axes();
        if !(a.is_finite() && b.is_finite() && a > 0.0 && b > 0.0) {
            return fail(format!("semi-axes ({a}, {b})"));
        }
        if !o.ellipse.angle().is_finite() || !finite(&o.ellipse.center()) {
            return fail("a non-finite obstacle".into());
        }
        for v in &vehicles {
            let d = o.ellipse.signed_distance(*v);
            if d.is_nan() || d < r {
                return fail(format!("a vehicle at {v:?} is {d} m from an obstacle"));
            }
        }
    }
    for (i, w) in vehicles.windows(2).enumerate() {
        let len = (w[1] - w[0]).norm();
        if len.is_nan() || len > p.tether_max {
            return fail(format!("tether {} is {len} m long", i + 1));
        }
    }
    for (i, a) in vehicles.iter().enumerate() {
        for b in &vehicles[i + 1..] {
            let d = (a - b).norm();
            if d.is_nan() || d < 2.0 * r || d == 0.0 {
                return fail(format!("vehicles at {a:?} and {b:?} overlap"));
            }
        }
    }
    Ok(())
}

/// The scenario parser's properties for one text.
fn check_scenario(text: &str) -> Result<(), String> {
    let raw = RawScenario::from_toml_str(text, SCENARIO_FILE);
    let full = Scenario::from_toml_str(text, SCENARIO_FILE);
    match (raw, full) {
        (Err(e), Err(f)) => {
            if e != f {
                return Err(format!("the two parsers disagree:\n{e}\n---\n{f}"));
            }
            if e.kind != ErrorKind::Syntax {
                return Err(format!("RawScenario gave a non-syntax error: {e}"));
            }
            check_scenario_error(&e, text)
        }
        (Err(e), Ok(_)) => Err(format!("RawScenario rejects what Scenario accepts: {e}")),
        (Ok(raw), Err(e)) => {
            if e.kind != ErrorKind::Invalid {
                return Err(format!("a well-formed file gave a {:?} error: {e}", e.kind));
            }
            check_scenario_error(&e, text)?;
            // Validation without the text finds the same problems.
            match Scenario::from_raw(&raw, SCENARIO_FILE) {
                Ok(_) => Err(format!("from_raw accepts what from_toml_str rejects: {e}")),
                Err(g) => {
                    let m = |e: &ScenarioError| {
                        e.issues
                            .iter()
                            .map(|i| i.message.clone())
                            .collect::<Vec<_>>()
                    };
                    if m(&e) == m(&g) {
                        Ok(())
                    } else {
                        Err(format!("from_raw finds other problems:\n{e}\n---\n{g}"))
                    }
                }
            }
        }
        (Ok(raw), Ok(s)) => {
            check_valid_scenario(&s)?;
            Scenario::from_raw(&raw, SCENARIO_FILE)
                .map_err(|e| format!("from_raw rejects an accepted scenario: {e}"))?;
            let again = toml::to_string(&raw).map_err(|e| format!("cannot serialise: {e}"))?;
            let t = Scenario::from_toml_str(&again, SCENARIO_FILE)
                .map_err(|e| format!("the re-serialised scenario is rejected: {e}\n{again}"))?;
            // The same scenario, whatever text it was read from.
            let text_free = |s: &Scenario| {
                let mut s = s.clone();
                s.source.clear();
                format!("{s:?}")
            };
            if text_free(&s) == text_free(&t) {
                Ok(())
            } else {
                Err(format!("the re-serialised scenario differs:\n{again}"))
            }
        }
    }
}

/// A valid scenario of `nd` drones on the x axis, with or without the GS LiDAR.
fn line_scenario(nd: usize, gs_lidar: bool) -> Result<Scenario, String> {
    let initial: Vec<String> = (1..=nd)
        .rev()
        .map(|i| format!("[{}, 0.0]", 1.5 * i as f64))
        .collect();
    let text = format!(
        "name = \"line\"\n[chain]\ninitial = [{}]\n[mission]\ntargets = [[0.0, 5.0]]\n[lidar]\nground_station = {gs_lidar}\n",
        initial.join(", ")
    );
    Scenario::from_toml_str(&text, "line.toml").map_err(|e| e.to_string())
}

/// The graph parser's properties for one text.
fn check_graph(text: &str) -> Result<(), String> {
    let g = match Graph::parse(text, GRAPH_FILE) {
        Ok(g) => g,
        Err(m) => {
            if m.lines().count() != 1 {
                return Err(format!("a graph error is one line: {m:?}"));
            }
            return check_message_line(&m, GRAPH_FILE, text);
        }
    };
    for (nd, gs) in [(1, true), (3, false), (MAX_DRONES, true)] {
        let sc = line_scenario(nd, gs)?;
        let procs = g.expand(
            &sc,
            Path::new("s.toml"),
            "run-1",
            "lockstep",
            Path::new("runs/x"),
        );
        let roles: Vec<&str> = procs.iter().map(|p| p.role.as_str()).collect();
        for (i, r) in roles.iter().enumerate() {
            if roles[..i].contains(r) {
                return Err(format!("role {r} twice in {roles:?}"));
            }
        }
        let lidars = (1..=nd).map(|i| format!("lidar-{i}"));
        for want in CORE_ROLES.iter().map(|r| r.to_string()).chain(lidars) {
            if !roles.contains(&want.as_str()) {
                return Err(format!("no {want} in {roles:?} (Nd = {nd})"));
            }
        }
        for p in &procs {
            if p.role.is_empty()
                || !p
                    .role
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            {
                return Err(format!("role {:?} is not a file name", p.role));
            }
            if p.command.trim().is_empty() {
                return Err(format!("{} has no command", p.role));
            }
            for s in std::iter::once(&p.role).chain(&p.args) {
                for ph in ["{scenario}", "{run}", "{rate}", "{drone}", "{out}"] {
                    if s.contains(ph) {
                        return Err(format!("{} keeps {ph} in {s:?}", p.role));
                    }
                }
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Inputs
// ---------------------------------------------------------------------------------------------

/// The files in `dir` (relative to the workspace) whose names end in `.toml`, sorted.
fn toml_files(dir: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(workspace_path(dir))
        .unwrap_or_else(|e| panic!("{dir}: {e}"))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    files
}

fn read_lossy(path: &Path) -> String {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    String::from_utf8_lossy(&bytes).into_owned()
}

fn scenario_seeds() -> Vec<String> {
    let mut files = toml_files("launch/scenarios");
    files.extend(toml_files("tests/fixtures"));
    files.iter().map(|p| read_lossy(p)).collect()
}

fn graph_seeds() -> Vec<String> {
    vec![read_lossy(&workspace_path("launch/graphs/default.toml"))]
}

/// Values that replace a number.
const NUMBERS: &[&str] = &[
    "0.001",
    "1e-9",
    "0.5",
    "8.0",
    "100.0",
    "1e6",
    "1e7",
    "-1e6",
    "-2.5",
    "nan",
    "+nan",
    "-nan",
    "inf",
    "+inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e309",
    "1e-320",
    "0",
    "0.0",
    "-0.0",
    "-1",
    "-1.5",
    "1",
    "2",
    "3",
    "17",
    "100000",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "99999999999999999999",
    "1_000",
    "0x10",
    "0o7",
    "0b1",
    "1.",
    ".5",
    "3.0e",
    "1e2e3",
    "\"1.0\"",
    "true",
    "[]",
    "{}",
    "[1.0, 2.0, 3.0]",
    "1979-05-27",
];

/// Values that replace the value of a `key = value` line.
const VALUES: &[&str] = &[
    "\"\"",
    "\" \"",
    "\"a/b\"",
    "\"..\"",
    "\"\\u0000\"",
    "\"{drone}\"",
    "\"lidar-{drone}\"",
    "\"{bogus}\"",
    "\"physics\"",
    "\"never\"",
    "\"on-failure\"",
    "\"drone\"",
    "\"gs-lidar\"",
    "\"tethered\"",
    "\"control-oriented\"",
    "[]",
    "[[]]",
    "[[0.0, 0.0]]",
    "[[0.0, 0.0], [0.0, 0.0]]",
    "[[1e308, -1e308]]",
    "[[nan, 0.0]]",
    "[[1.0, 2.0, 3.0]]",
    "[\"{bogus}\", \"{\"]",
    "[\"{run}\", \"}{\", \"{}\"]",
    "{ policy = \"never\" }",
    "{ policy = \"on-failure\", max = -1 }",
    "{ policy = \"on-failure\", backoff_ms = 18446744073709551615 }",
    "{ policy = \"sometimes\" }",
    "{ polcy = \"never\" }",
    "'''multi\nline'''",
    "\"\"\"\n\"\"\"",
    "true",
    "-1",
    "1e308",
    "nan",
];

/// Lines inserted into a file.
const LINES: &[&str] = &[
    "[params]",
    "[lidar]",
    "[plant]",
    "[chain]",
    "[mission]",
    "[[obstacle]]",
    "[[process]]",
    "[defaults]",
    "[params.sub]",
    "[[params]]",
    "bogus = 1",
    "spee = 1.0",
    "a.b.c = 1",
    "\"quoted key\" = 1",
    "horizon = 0",
    "horizon = 101",
    "np = 2",
    "rays = 0",
    "rays = 100000",
    "ts = 0",
    "ts = 1e-300",
    "substep = 1",
    "tether_max = 0.1",
    "tether_min = 100",
    "drone_radius = 1e308",
    "offset_gain = 2",
    "dropout = -1",
    "model = \"tethered\"",
    "winch_inner_radius = 1",
    "center = [0.0, 0.0]",
    "center = [1e308, 1e308]",
    "semi_axes = [0.0, 1.0]",
    "semi_axes = [1e308, 1e308]",
    "angle = inf",
    "known = false",
    "initial = []",
    "initial = [[1.5, 0.0]]",
    "targets = []",
    "targets = [[1e308, 1e308]]",
    "ground_station = [1e308, 0.0]",
    "max_ticks = 0",
    "max_ticks = -1",
    "name = \"\"",
    "name = \"a/b\"",
    "obstacle = 3",
    "process = []",
    "role = \"physics\"",
    "role = \"lidar-{drone}\"",
    "role = \"{drone}\"",
    "per = \"drone\"",
    "when = \"gs-lidar\"",
    "command = \"\"",
    "command = \"x\"",
    "args = [\"{x}\"]",
    "restart = { policy = \"never\", max = 4294967296 }",
    "restart = { policy = \"on-failure\" }",
    "=",
    "[",
    "]]",
    "\"",
    "'",
    "#",
    "key = \"unterminated",
];

/// Characters written over or between others.
const CHARS: &[char] = &[
    '[', ']', '=', '"', '\'', ',', '.', '#', '\n', '\r', '{', '}', '-', '+', '_', '0', '9', 'e',
    'x', ' ', '\t', '\\', '\0', '\u{feff}', 'é', '🚁',
];

/// A position in a text or a list: taken modulo the length (see [`at`]).
type Pos = usize;

/// Position `i` in a list of `len` items (`len > 0`).
fn at(i: Pos, len: usize) -> usize {
    i % len
}

/// One structure-aware mutation.
#[derive(Clone, Debug)]
enum Mutation {
    DeleteLine(Pos),
    DuplicateLine(Pos),
    SwapLines(Pos, Pos),
    InsertLine(Pos, &'static str),
    ReplaceChar(Pos, char),
    InsertChar(Pos, char),
    DeleteChars(Pos, usize),
    Truncate(Pos),
    ReplaceNumber(Pos, &'static str),
    ReplaceValue(Pos, &'static str),
    RenameKey(Pos, &'static str),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    // Weighted towards the value-level mutations, which get past the TOML parser and reach
    // validation (see `mutated_scenarios_reach_syntax_validation_and_success`).
    prop_oneof![
        1 => any::<Pos>().prop_map(Mutation::DeleteLine),
        1 => any::<Pos>().prop_map(Mutation::DuplicateLine),
        1 => (any::<Pos>(), any::<Pos>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        2 => (any::<Pos>(), select(LINES)).prop_map(|(i, l)| Mutation::InsertLine(i, l)),
        1 => (any::<Pos>(), select(CHARS)).prop_map(|(i, c)| Mutation::ReplaceChar(i, c)),
        1 => (any::<Pos>(), select(CHARS)).prop_map(|(i, c)| Mutation::InsertChar(i, c)),
        1 => (any::<Pos>(), 1usize..40).prop_map(|(i, n)| Mutation::DeleteChars(i, n)),
        1 => any::<Pos>().prop_map(Mutation::Truncate),
        8 => (any::<Pos>(), select(NUMBERS)).prop_map(|(i, n)| Mutation::ReplaceNumber(i, n)),
        3 => (any::<Pos>(), select(VALUES)).prop_map(|(i, v)| Mutation::ReplaceValue(i, v)),
        1 => (
            any::<Pos>(),
            select(&["spee", "Name", "horizon", "initial", "role", "", "a b"][..])
        )
            .prop_map(|(i, k)| Mutation::RenameKey(i, k)),
    ]
}

/// Byte ranges of the numbers of `text`: maximal runs of `[0-9A-Za-z.+_-]` that start a
/// token (not inside a key) and contain a digit, or are `nan`/`inf`.
fn number_spans(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let tok = |c: u8| c.is_ascii_alphanumeric() || matches!(c, b'.' | b'+' | b'-' | b'_');
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if tok(b[i]) && (i == 0 || !tok(b[i - 1])) && (i == 0 || b[i - 1] != b'"') {
            let start = i;
            while i < b.len() && tok(b[i]) {
                i += 1;
            }
            let t = &text[start..i];
            let numeric = t.as_bytes()[0].is_ascii_digit()
                || (t.len() > 1
                    && matches!(t.as_bytes()[0], b'+' | b'-' | b'.')
                    && t.as_bytes()[1].is_ascii_digit());
            if numeric || t.ends_with("nan") || t.ends_with("inf") {
                out.push((start, i));
            }
        } else {
            i += 1;
        }
    }
    out
}

/// The lines of `text`, each with its line end.
fn lines(text: &str) -> Vec<&str> {
    text.split_inclusive('\n').collect()
}

/// The byte offset of a char boundary at or before `i`.
fn floor_boundary(text: &str, mut i: usize) -> usize {
    i = i.min(text.len());
    while !text.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// Applies one mutation (a no-op where the text has nothing to mutate).
fn apply(text: &str, m: &Mutation) -> String {
    let ls = lines(text);
    let mut out = text.to_string();
    match m {
        Mutation::DeleteLine(i) if !ls.is_empty() => {
            let k = at(*i, ls.len());
            out = ls
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != k)
                .map(|(_, l)| *l)
                .collect();
        }
        Mutation::DuplicateLine(i) if !ls.is_empty() => {
            let k = at(*i, ls.len());
            let mut v: Vec<String> = ls.iter().map(|l| l.to_string()).collect();
            let mut dup = v[k].clone();
            if !dup.ends_with('\n') {
                dup.push('\n');
                v[k].push('\n');
            }
            v.insert(k, dup);
            out = v.concat();
        }
        Mutation::SwapLines(a, b) if !ls.is_empty() => {
            let mut v: Vec<String> = ls.iter().map(|l| l.to_string()).collect();
            if let Some(last) = v.last_mut()
                && !last.ends_with('\n')
            {
                last.push('\n');
            }
            v.swap(at(*a, ls.len()), at(*b, ls.len()));
            out = v.concat();
        }
        Mutation::InsertLine(i, l) => {
            let k = at(*i, ls.len() + 1);
            let mut v: Vec<String> = ls.iter().map(|l| l.to_string()).collect();
            if let Some(last) = v.last_mut()
                && !last.ends_with('\n')
            {
                last.push('\n');
            }
            v.insert(k, format!("{l}\n"));
            out = v.concat();
        }
        Mutation::ReplaceChar(i, c) if !text.is_empty() => {
            let k = floor_boundary(text, at(*i, text.len()));
            let len = text[k..].chars().next().map_or(0, char::len_utf8);
            out.replace_range(k..k + len, &c.to_string());
        }
        Mutation::InsertChar(i, c) => {
            let k = floor_boundary(text, at(*i, text.len() + 1));
            out.insert(k, *c);
        }
        Mutation::DeleteChars(i, n) if !text.is_empty() => {
            let k = floor_boundary(text, at(*i, text.len()));
            let end = floor_boundary(text, k + n);
            out.replace_range(k..end.max(k), "");
        }
        Mutation::Truncate(i) => {
            out.truncate(floor_boundary(text, at(*i, text.len() + 1)));
        }
        Mutation::ReplaceNumber(i, n) => {
            let spans = number_spans(text);
            if !spans.is_empty() {
                let (s, e) = spans[at(*i, spans.len())];
                out.replace_range(s..e, n);
            }
        }
        Mutation::ReplaceValue(i, v) => {
            let kv: Vec<usize> = (0..ls.len())
                .filter(|&j| ls[j].contains('=') && !ls[j].trim_start().starts_with('#'))
                .collect();
            if !kv.is_empty() {
                let j = kv[at(*i, kv.len())];
                let line = ls[j];
                let eq = line.find('=').unwrap_or(0);
                let mut v2: Vec<String> = ls.iter().map(|l| l.to_string()).collect();
                v2[j] = format!("{}= {v}\n", &line[..eq]);
                out = v2.concat();
            }
        }
        Mutation::RenameKey(i, k) => {
            let kv: Vec<usize> = (0..ls.len())
                .filter(|&j| ls[j].contains('=') && !ls[j].trim_start().starts_with('#'))
                .collect();
            if !kv.is_empty() {
                let j = kv[at(*i, kv.len())];
                let line = ls[j];
                let eq = line.find('=').unwrap_or(0);
                let mut v2: Vec<String> = ls.iter().map(|l| l.to_string()).collect();
                v2[j] = format!("{k} {}", &line[eq..]);
                out = v2.concat();
            }
        }
        _ => {}
    }
    out
}

fn mutated(seeds: Vec<String>) -> impl Strategy<Value = String> {
    (select(seeds), prop::collection::vec(mutation(), 1..5))
        .prop_map(|(seed, ms)| ms.iter().fold(seed, |text, m| apply(&text, m)))
}

/// Pieces of TOML and the keys of both formats, strung together at random.
const TOKENS: &[&str] = &[
    "\n",
    " ",
    "=",
    " = ",
    "[",
    "]",
    "[[",
    "]]",
    ",",
    ".",
    "\"",
    "'",
    "{",
    "}",
    "#",
    "0",
    "1.5",
    "-3",
    "1e308",
    "nan",
    "inf",
    "true",
    "\"x\"",
    "[1.0, 2.0]",
    "[[1.5, 0.0]]",
    "name",
    "chain",
    "initial",
    "ground_station",
    "mission",
    "targets",
    "max_ticks",
    "obstacle",
    "center",
    "semi_axes",
    "angle",
    "known",
    "params",
    "lidar",
    "plant",
    "horizon",
    "ts",
    "rays",
    "model",
    "process",
    "defaults",
    "role",
    "command",
    "args",
    "per",
    "when",
    "restart",
    "policy",
    "max",
    "backoff_ms",
    "\"physics\"",
    "\"lidar-{drone}\"",
    "\"drone\"",
    "\"never\"",
];

fn token_soup() -> impl Strategy<Value = String> {
    prop::collection::vec(select(TOKENS), 0..80).prop_map(|v| v.concat())
}

fn arbitrary_text() -> impl Strategy<Value = String> {
    prop::collection::vec(any::<u8>(), 0..400)
        .prop_map(|b| String::from_utf8_lossy(&b).into_owned())
}

/// The hang detector's limit for one case: no parser call comes near it (the slowest seen take
/// milliseconds); a case past it is a hang, and the input is printed before the process aborts.
const CASE_LIMIT: std::time::Duration = std::time::Duration::from_secs(60);

type Running = std::collections::HashMap<std::thread::ThreadId, (std::time::Instant, String)>;

/// Runs one case under the hang detector: a thread that looks once a second at the case each
/// test thread is in, and aborts the run (with the input) when one is past [`CASE_LIMIT`].
fn guarded(text: &str, check: impl FnOnce(&str) -> Result<(), String>) -> Result<(), String> {
    use std::sync::{Mutex, OnceLock};
    static RUNNING: OnceLock<Mutex<Running>> = OnceLock::new();
    let running = RUNNING.get_or_init(|| {
        std::thread::spawn(|| {
            loop {
                std::thread::sleep(std::time::Duration::from_secs(1));
                let Some(m) = RUNNING.get() else { continue };
                let map = m.lock().unwrap_or_else(|e| e.into_inner());
                if let Some((_, input)) = map.values().find(|(t, _)| t.elapsed() > CASE_LIMIT) {
                    eprintln!("a case ran past {CASE_LIMIT:?} (a hang); input: {input:?}");
                    std::process::abort();
                }
            }
        });
        Mutex::new(Running::new())
    });
    let me = std::thread::current().id();
    let lock = || running.lock().unwrap_or_else(|e| e.into_inner());
    lock().insert(me, (std::time::Instant::now(), text.to_string()));
    let r = check(text);
    lock().remove(&me);
    r
}

/// Cases per property: `STEM_FUZZ_CASES`, else proptest's default.
fn config() -> Config {
    let default = Config::default();
    let cases = std::env::var("STEM_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default.cases);
    Config {
        cases,
        // The corpus in tests/fuzz-corpus keeps the inputs worth keeping.
        failure_persistence: None,
        ..default
    }
}

// ---------------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------------

proptest! {
    #![proptest_config(config())]

    #[test]
    fn scenario_parser_survives_arbitrary_bytes(text in arbitrary_text()) {
        guarded(&text, check_scenario).map_err(|e| TestCaseError::fail(format!("{e}\ninput: {text:?}")))?;
    }

    #[test]
    fn scenario_parser_survives_token_soup(text in token_soup()) {
        guarded(&text, check_scenario).map_err(|e| TestCaseError::fail(format!("{e}\ninput: {text:?}")))?;
    }

    #[test]
    fn scenario_parser_survives_mutated_scenarios(text in mutated(scenario_seeds())) {
        guarded(&text, check_scenario).map_err(|e| TestCaseError::fail(format!("{e}\ninput: {text:?}")))?;
    }

    #[test]
    fn graph_parser_survives_arbitrary_bytes(text in arbitrary_text()) {
        guarded(&text, check_graph).map_err(|e| TestCaseError::fail(format!("{e}\ninput: {text:?}")))?;
    }

    #[test]
    fn graph_parser_survives_token_soup(text in token_soup()) {
        guarded(&text, check_graph).map_err(|e| TestCaseError::fail(format!("{e}\ninput: {text:?}")))?;
    }

    #[test]
    fn graph_parser_survives_mutated_graphs(text in mutated(graph_seeds())) {
        guarded(&text, check_graph).map_err(|e| TestCaseError::fail(format!("{e}\ninput: {text:?}")))?;
    }
}

/// What a parser makes of a text: `valid`, or its error message.
fn scenario_outcome(text: &str) -> String {
    Scenario::from_toml_str(text, SCENARIO_FILE).map_or_else(|e| e.to_string(), |_| "valid".into())
}

fn graph_outcome(text: &str) -> String {
    Graph::parse(text, GRAPH_FILE).map_or_else(|e| e, |_| "valid".into())
}

/// Every input kept in `tests/fuzz-corpus/` still satisfies the properties, and where the file
/// says `# expect: TEXT` (a line of its own), the outcome (`valid` or the error message)
/// contains TEXT.
#[test]
fn corpus_replays() {
    type Check = fn(&str) -> Result<(), String>;
    type Outcome = fn(&str) -> String;
    let mut n = 0;
    for (dir, check, outcome) in [
        (
            "tests/fuzz-corpus/scenario",
            check_scenario as Check,
            scenario_outcome as Outcome,
        ),
        ("tests/fuzz-corpus/graph", check_graph, graph_outcome),
    ] {
        for path in toml_files(dir) {
            let text = read_lossy(&path);
            if let Err(e) = check(&text) {
                panic!("{}: {e}", path.display());
            }
            let got = outcome(&text);
            if std::env::var_os("STEM_FUZZ_SHOW").is_some() {
                println!("{}: {got}", path.display());
            }
            for want in text.lines().filter_map(|l| l.strip_prefix("# expect: ")) {
                assert!(
                    got.contains(want),
                    "{}: expected {want:?} in {got:?}",
                    path.display()
                );
            }
            n += 1;
        }
    }
    assert!(n >= 20, "the corpus has {n} inputs");
}

/// The seeds themselves: the shipped scenarios pass, the fixtures fail, the default graph
/// parses (so the mutations start from files on both sides of the line).
#[test]
fn seeds_are_what_they_claim() {
    for path in toml_files("launch/scenarios") {
        let text = read_lossy(&path);
        check_scenario(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            Scenario::from_toml_str(&text, SCENARIO_FILE).is_ok(),
            "{}",
            path.display()
        );
    }
    for path in toml_files("tests/fixtures") {
        let text = read_lossy(&path);
        check_scenario(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            Scenario::from_toml_str(&text, SCENARIO_FILE).is_err(),
            "{}",
            path.display()
        );
    }
    for text in graph_seeds() {
        check_graph(&text).unwrap_or_else(|e| panic!("default graph: {e}"));
        assert!(Graph::parse(&text, GRAPH_FILE).is_ok());
    }
}

/// The mutations do change the text, and a few reach the validator (not only the TOML parser):
/// a check that the structure-aware inputs are worth their name.
#[test]
fn mutations_reach_every_stage() {
    let seed = read_lossy(&workspace_path("launch/scenarios/thesis-known.toml"));
    let spans = number_spans(&seed);
    assert!(spans.len() > 30, "{spans:?}");
    assert_eq!(
        &seed[spans[0].0..spans[0].1],
        "4.1",
        "first number: in the comment"
    );
    let first: Pos = 0;
    let nan = apply(&seed, &Mutation::ReplaceValue(first, "nan"));
    assert!(nan.starts_with("# Thesis"), "comment lines are kept");
    let v = apply(
        &seed,
        &Mutation::InsertLine(lines(&seed).len(), "horizon = 0"),
    );
    let e = Scenario::from_toml_str(&v, SCENARIO_FILE).expect_err("horizon = 0 after an obstacle");
    assert_eq!(e.kind, ErrorKind::Syntax, "{e}");
    let v = format!("{seed}[params]\nhorizon = 0\n");
    let e = Scenario::from_toml_str(&v, SCENARIO_FILE).expect_err("horizon = 0");
    assert_eq!(e.kind, ErrorKind::Invalid, "{e}");
    check_scenario(&v).expect("a good error");
}

/// The structure-aware inputs reach every stage of the scenario parser: TOML and shape errors,
/// validation errors and valid scenarios all occur among 2000 of them (deterministic seed). Run
/// with `--nocapture` to see the shares.
#[test]
fn mutated_scenarios_reach_syntax_validation_and_success() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::deterministic();
    let strategy = mutated(scenario_seeds());
    let (mut syntax, mut invalid, mut valid) = (0, 0, 0);
    for _ in 0..2000 {
        let text = strategy.new_tree(&mut runner).expect("a value").current();
        match Scenario::from_toml_str(&text, SCENARIO_FILE) {
            Ok(_) => valid += 1,
            Err(e) if e.kind == ErrorKind::Syntax => syntax += 1,
            Err(_) => invalid += 1,
        }
    }
    println!("of 2000 mutated scenarios: {syntax} syntax, {invalid} invalid, {valid} valid");
    assert!(
        syntax >= 100 && invalid >= 100 && valid >= 100,
        "{syntax} {invalid} {valid}"
    );
}
