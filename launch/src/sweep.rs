//! `stem sweep --seed S --count N [--drones K] [--out DIR]`: random scenarios, run in parallel,
//! one safety table (design 3.2, issue 5 item 8).
//!
//! Scenario `i` of the sweep is [`stem_core::sweep::generate`]`(S, i, K)`. Each is written to
//! `DIR/scenarios/<name>.toml`, validated from that file's text (a file that fails validation is
//! a generator bug: its row says `invalid`), and run in process with
//! [`crate::sim::run_to_dir`] into `DIR/runs/<name>/` (no plots), on every core with rayon.
//! `DIR/table.csv` has one row per scenario, `DIR/summary.json` the totals; a short table goes to
//! stdout. The same seed gives the same table except the timing columns (`tick_*_ms`,
//! `mpc_*_ms`), which are wall-clock measurements.
//!
//! Exit codes: 0 the sweep ran, whatever the mission outcomes; 3 some scenario collided (said on
//! stderr, with the scenario names); 1 an internal failure (a run failed or panicked, or a
//! generated file was invalid); 2 bad arguments, nothing run.

use crate::CliError;
use crate::sim::run_to_dir;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{BufRead, BufReader, IsTerminal};
use std::path::{Path, PathBuf};
use std::time::Instant;
use stem_core::Vec2;
use stem_core::geometry::ConvexPolygon;
use stem_core::scenario::{MAX_DRONES, Params, Scenario};
use stem_core::sim::{Summary, TickRecord};
use stem_core::supervisor::{Outcome, PhaseRecord};
use stem_core::sweep::{TargetKind, generate};

/// Arguments of `stem sweep`.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Seed of the sweep: scenario `i` is `generate(seed, i, drones)`.
    #[arg(long)]
    pub seed: u64,
    /// Number of scenarios.
    #[arg(long)]
    pub count: usize,
    /// Drones per scenario (Nd, 1..=16).
    #[arg(long, default_value_t = 3)]
    pub drones: usize,
    /// Sweep directory (default `runs/sweep-s<SEED>-d<DRONES>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Ticks at the end of a timed-out run looked at to say where it was stuck.
const STUCK_WINDOW: usize = 40;

/// Leader displacement (m) over [`STUCK_WINDOW`] ticks below which a chain counts as stuck.
const STUCK_DISPLACEMENT: f64 = 0.5;

/// Distance (m) from the planned path within which an unknown obstacle counts as "near" it.
const NEAR_PATH: f64 = 1.0;

/// Outcome names in the order of the histogram: the mission outcomes, then the sweep's own.
const OUTCOMES: [&str; 7] = [
    "completed",
    "blocked",
    "infeasible",
    "timeout",
    "aborted",
    "invalid",
    "error",
];

/// Where a timed-out run was at its end, from the last [`STUCK_WINDOW`] ticks of `ticks.jsonl`.
#[derive(Clone, Debug)]
struct Stuck {
    /// Supervisor phase at the last tick (`path_follow`, `follow`, `backtrack`, ...).
    phase: String,
    /// Strategy at the last tick.
    strategy: String,
    /// Leader displacement over the window, m.
    leader_moved: f64,
    /// Ticks of the window whose MPC reference did not come from the FHOCP with S(k).
    mpc_fallback: usize,
    /// Ticks in the window.
    window: usize,
    /// Leader's distance to its C* at the last tick, m.
    leader_to_goal: f64,
    /// Drones (1-based) farther than `goal_tolerance` from their goal point at the last active
    /// tick: the supervisor advances the goals only when every drone is on its goal.
    short: Vec<usize>,
    /// Those of `short` whose goal lies outside the free-space polygon of one of their
    /// tethers: the MPC cannot bring them there, whatever the tick.
    goal_outside: Vec<usize>,
    /// Those of `short` whose goal is farther than `tether_max` from the goal of a neighbour
    /// (the GS for drone Nd): the goal set itself is out of reach of the tethers.
    goal_too_far: Vec<usize>,
    /// Those of `short` whose goal is closer than `d_min` to the goal of a neighbour (the GS
    /// for drone Nd): the MPC keeps them `d_min` apart (3.32h).
    goal_too_close: Vec<usize>,
}

impl Stuck {
    /// A grouping key: where, and whether the chain still moved.
    fn key(&self) -> String {
        let motion = if self.leader_moved < STUCK_DISPLACEMENT {
            "at rest"
        } else {
            "still moving"
        };
        let mpc = if 2 * self.mpc_fallback > self.window {
            ", MPC on fallback"
        } else {
            ""
        };
        let family = family(&self.strategy);
        let after = if family == self.phase {
            String::new()
        } else {
            format!(" ({family})")
        };
        format!(
            "timeout in {}{after}, {motion}{mpc}, {}",
            self.phase,
            self.cause()
        )
    }

    /// Why the goals stopped advancing, in the order the checks are made: the first that holds
    /// for some drone short of its goal.
    fn cause(&self) -> &'static str {
        if self.short.is_empty() {
            "every drone on its goal"
        } else if !self.goal_too_far.is_empty() {
            "goals of neighbours farther apart than tether_max"
        } else if !self.goal_too_close.is_empty() {
            "goals of neighbours closer than d_min"
        } else if !self.goal_outside.is_empty() {
            "a drone short of a goal outside its polygons"
        } else {
            "a drone short of its goal"
        }
    }

    fn describe(&self) -> String {
        format!(
            "{}: leader moved {:.2} m in the last {} ticks, {:.2} m from its C*; MPC fallback {}/{}; \
             drones short of their goals {:?}: goal outside a polygon {:?}, goal beyond \
             tether_max of a neighbour's {:?}, goal within d_min of a neighbour's {:?}",
            self.key(),
            self.leader_moved,
            self.window,
            self.leader_to_goal,
            self.mpc_fallback,
            self.window,
            self.short,
            self.goal_outside,
            self.goal_too_far,
            self.goal_too_close
        )
    }
}

/// A strategy name without its drone numbers (`backtrack_2` -> `backtrack`, `d2t2-d1t1` ->
/// `sequence`), to group reasons.
fn family(strategy: &str) -> String {
    let mut chars = strategy.chars();
    if chars.next() == Some('d') && chars.next().is_some_and(|c| c.is_ascii_digit()) {
        return "sequence".into();
    }
    strategy
        .trim_end_matches(|c: char| c.is_ascii_digit())
        .trim_end_matches('_')
        .to_string()
}

/// Why a target was not reached.
#[derive(Debug)]
struct Reason {
    /// Coarse cause, to count by.
    cause: String,
    /// Finer grouping key (the cause with where it happened).
    key: String,
    /// Details of this case.
    detail: String,
}

impl Reason {
    fn new(cause: impl Into<String>, key: impl Into<String>, detail: impl Into<String>) -> Self {
        Self {
            cause: cause.into(),
            key: key.into(),
            detail: detail.into(),
        }
    }
}

/// What happened to one scenario of the sweep.
#[derive(Debug)]
enum RunResult {
    /// The generated file failed validation (a generator bug).
    Invalid(String),
    /// The run failed (I/O) or panicked.
    Error(String),
    /// The run finished.
    Ran {
        summary: Box<Summary>,
        stuck: Option<Stuck>,
    },
}

/// One row of the table.
#[derive(Debug)]
struct Row {
    name: String,
    /// The scenario file, relative to the sweep directory (so that the table does not depend
    /// on where the sweep was written).
    file: PathBuf,
    kinds: Vec<TargetKind>,
    targets: Vec<Vec2>,
    scenario: Option<Scenario>,
    result: RunResult,
}

impl Row {
    fn outcome(&self) -> &'static str {
        match &self.result {
            RunResult::Invalid(_) => "invalid",
            RunResult::Error(_) => "error",
            RunResult::Ran { summary, .. } => summary.outcome.name(),
        }
    }

    fn summary(&self) -> Option<&Summary> {
        match &self.result {
            RunResult::Ran { summary, .. } => Some(summary),
            _ => None,
        }
    }

    /// The safety invariants the run broke ([`stem_core::plant::SafetySummary::violations`]).
    fn violations(&self) -> Vec<String> {
        match (self.summary(), &self.scenario) {
            (Some(s), Some(sc)) => s.safety.violations(&sc.params),
            _ => Vec::new(),
        }
    }

    fn collisions(&self) -> u64 {
        self.summary().map_or(0, |s| s.safety.collisions)
    }

    /// Whether target `i` was reached: its phase (phases are one per target, in order) ended
    /// with every drone on C*.
    fn reached(&self, i: usize) -> bool {
        let Some(s) = self.summary() else {
            return false;
        };
        let t = self.targets[i];
        s.phases
            .get(i)
            .is_some_and(|p| p.reached && p.target == [t.x, t.y])
    }

    /// Why target `i` (not reached) was not reached.
    fn reason(&self, i: usize) -> Reason {
        let s = match &self.result {
            RunResult::Invalid(m) => {
                return Reason::new("invalid scenario file", "invalid scenario file", m.clone());
            }
            RunResult::Error(m) => return Reason::new("run failed", "run failed", m.clone()),
            RunResult::Ran { summary, .. } => summary,
        };
        let t = self.targets[i];
        let Some(phase) = s.phases.get(i).filter(|p| p.target == [t.x, t.y]) else {
            // The mission stops at the first target it does not reach.
            let failed = (0..i).find(|&j| !self.reached(j));
            let kind = failed.map_or("earlier", |j| self.kinds[j].name());
            return Reason::new(
                "not attempted: an earlier target ended the mission",
                format!(
                    "not attempted: an earlier {kind} target ended the mission ({})",
                    s.outcome.name()
                ),
                format!("mission ended {} before target {}", s.outcome.name(), i + 1),
            );
        };
        match s.outcome {
            Outcome::Infeasible => Reason::new(
                "planner infeasible",
                format!("planner infeasible ({})", generalise(&phase.note)),
                phase.note.clone(),
            ),
            Outcome::Blocked => {
                let (relation, detail) = self.unknown_relation(phase);
                Reason::new(
                    "blocked by the obstacle check",
                    format!("blocked: {relation}"),
                    detail,
                )
            }
            Outcome::Timeout => match &self.result {
                RunResult::Ran {
                    stuck: Some(st), ..
                } => {
                    let (relation, detail) = self.unknown_relation(phase);
                    Reason::new(
                        format!("timeout: {}", st.cause()),
                        format!("{}; {relation}", st.key()),
                        format!("{}; {detail}", st.describe()),
                    )
                }
                _ => Reason::new("timeout", "timeout", phase.note.clone()),
            },
            Outcome::Aborted => Reason::new("aborted", "aborted", phase.note.clone()),
            Outcome::Completed => Reason::new(
                "completed without reaching it",
                "completed without reaching it",
                phase.note.clone(),
            ),
        }
    }

    /// The unknown obstacle nearest to the planned path `Γ = [P0, C*_Nd, .., C*_1]` (3.36) of
    /// `phase`, and its distance (0 when it crosses the path).
    fn nearest_unknown(&self, phase: &PhaseRecord) -> Option<(usize, f64)> {
        let sc = self.scenario.as_ref()?;
        let mut gamma = vec![sc.ground_station];
        gamma.extend(
            phase
                .configuration
                .iter()
                .rev()
                .map(|c| Vec2::new(c[0], c[1])),
        );
        sc.obstacles
            .iter()
            .enumerate()
            .filter(|(_, o)| !o.known)
            .map(|(j, o)| {
                let d = gamma
                    .windows(2)
                    .map(|w| o.ellipse.segment_distance(w[0], w[1]))
                    .fold(f64::INFINITY, f64::min);
                (j, d)
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// Where the nearest unknown obstacle is with respect to the planned path of `phase`: a
    /// grouping phrase and a detail.
    fn unknown_relation(&self, phase: &PhaseRecord) -> (&'static str, String) {
        match self.nearest_unknown(phase) {
            Some((j, d)) => (
                if d <= 0.0 {
                    "unknown obstacle across the planned path"
                } else if d < NEAR_PATH {
                    "unknown obstacle near the planned path"
                } else {
                    "no unknown obstacle near the planned path"
                },
                format!(
                    "nearest unknown obstacle {} at {d:.2} m from the planned path",
                    j + 1
                ),
            ),
            None => (
                "no unknown obstacle near the planned path",
                "no unknown obstacle".into(),
            ),
        }
    }
}

/// A message with its numbers replaced by `#`, so that messages differing only in values group
/// together.
fn generalise(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut in_number = false;
    for ch in message.chars() {
        let numeric = ch.is_ascii_digit() || (in_number && (ch == '.' || ch == 'e'));
        if numeric {
            if !in_number {
                out.push('#');
            }
            in_number = true;
        } else {
            in_number = false;
            out.push(ch);
        }
    }
    out
}

/// Reads the last [`STUCK_WINDOW`] ticks of `ticks.jsonl`; `params` those of the scenario.
fn stuck(ticks: &Path, params: &Params, ground_station: Vec2) -> Result<Stuck, String> {
    let file = std::fs::File::open(ticks).map_err(|e| format!("{}: {e}", ticks.display()))?;
    let mut window: std::collections::VecDeque<TickRecord> =
        std::collections::VecDeque::with_capacity(STUCK_WINDOW + 1);
    for line in BufReader::new(file).lines() {
        let line = line.map_err(|e| format!("{}: {e}", ticks.display()))?;
        let rec: TickRecord =
            serde_json::from_str(&line).map_err(|e| format!("{}: {e}", ticks.display()))?;
        window.push_back(rec);
        if window.len() > STUCK_WINDOW {
            window.pop_front();
        }
    }
    let (Some(first), Some(last)) = (window.front(), window.back()) else {
        return Err(format!("{}: no ticks", ticks.display()));
    };
    let p = |r: &TickRecord| {
        r.positions
            .first()
            .map_or(Vec2::zeros(), |q| Vec2::new(q[0], q[1]))
    };
    let goal = last
        .targets
        .first()
        .map_or(p(last), |q| Vec2::new(q[0], q[1]));
    // The last tick says `done` (the tick limit closed the mission): the phase is the one before.
    let active = window
        .iter()
        .rev()
        .find(|r| r.phase != "done")
        .unwrap_or(last);
    let v = |q: &[f64; 2]| Vec2::new(q[0], q[1]);
    let nd = active.positions.len();
    let polygons: Vec<ConvexPolygon> = active
        .polytopes
        .iter()
        .map(|vs| ConvexPolygon::from_ccw(vs.iter().map(v).collect()))
        .collect();
    let goals: Vec<Vec2> = active.goals.iter().map(v).collect();
    let mut short = Vec::new();
    let mut goal_outside = Vec::new();
    let mut goal_too_far = Vec::new();
    let mut goal_too_close = Vec::new();
    for (i, (pos, goal)) in active.positions.iter().zip(&goals).enumerate() {
        if (v(pos) - goal).norm() <= params.goal_tolerance {
            continue;
        }
        short.push(i + 1);
        // Goals of the neighbours: drone i - 1 (none for the leader), drone i + 1 or the GS.
        let neighbours = [
            i.checked_sub(1).and_then(|j| goals.get(j)).copied(),
            Some(goals.get(i + 1).copied().unwrap_or(ground_station)),
        ];
        let gaps: Vec<f64> = neighbours
            .iter()
            .flatten()
            .map(|n| (goal - n).norm())
            .collect();
        if gaps.iter().any(|&g| g > params.tether_max) {
            goal_too_far.push(i + 1);
        }
        if gaps.iter().any(|&g| g < params.d_min) {
            goal_too_close.push(i + 1);
        }
        // Drone i (0-based) is an end of tethers i - 1 and i (tether nd - 1 to the GS).
        let outside = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter(|&t| t < nd)
            .filter_map(|t| polygons.get(t))
            .any(|poly| !poly.contains(*goal, 0.0));
        if outside {
            goal_outside.push(i + 1);
        }
    }
    Ok(Stuck {
        short,
        goal_outside,
        goal_too_far,
        goal_too_close,
        phase: active.phase.clone(),
        strategy: active.strategy.clone(),
        leader_moved: (p(last) - p(first)).norm(),
        mpc_fallback: window
            .iter()
            .filter(|r| r.mpc != stem_core::mpc::MpcOutcome::Solved)
            .count(),
        window: window.len(),
        leader_to_goal: (p(last) - goal).norm(),
    })
}

/// Runs one generated scenario (already written and validated) into `runs/<name>/`.
fn run_one(scenario: &Scenario, runs: &Path) -> RunResult {
    let out = runs.join(&scenario.name);
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_to_dir(scenario, &out, false, false, false)
    }));
    match run {
        Ok(Ok(summary)) => {
            let stuck = if summary.outcome == Outcome::Timeout {
                stuck(
                    &out.join("ticks.jsonl"),
                    &scenario.params,
                    scenario.ground_station,
                )
                .ok()
            } else {
                None
            };
            RunResult::Ran {
                summary: Box::new(summary),
                stuck,
            }
        }
        Ok(Err(e)) => RunResult::Error(e.to_string()),
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            RunResult::Error(format!("panicked: {what}"))
        }
    }
}

/// The table's header, in column order.
const HEADER: [&str; 32] = [
    "name",
    "scenario",
    "target_kinds",
    "outcome",
    "message",
    "ticks",
    "reached",
    "unreached_reason",
    "unreached_detail",
    "strategies",
    "free_drones",
    "collisions",
    "min_drone_clearance",
    "min_tether_clearance",
    "min_inter_drone_distance",
    "min_inter_drone_distance_ticks",
    "max_tether_length",
    "max_abs_velocity",
    "max_abs_acceleration",
    "tether_overlength",
    "mpc_fallback_ticks",
    "mpc_infeasible_ticks",
    "leader_to_goal",
    "tick_p50_ms",
    "tick_p99_ms",
    "mpc_p50_ms",
    "mpc_p99_ms",
    "planner_max_ms",
    "polygon_violations",
    "unsafe_polygons",
    "mpc_unsafe_set_ticks",
    "safety_violations",
];

/// One CSV field, quoted when it holds a comma, a quote or a line break (RFC 4180).
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| x.to_string())
}

fn csv_row(row: &Row) -> String {
    let kinds: Vec<&str> = row.kinds.iter().map(|k| k.name()).collect();
    let reached: Vec<&str> = (0..row.targets.len())
        .map(|i| if row.reached(i) { "yes" } else { "no" })
        .collect();
    let first_unreached = (0..row.targets.len()).find(|&i| !row.reached(i));
    let (reason, detail) = first_unreached.map_or_else(
        || (String::new(), String::new()),
        |i| {
            let r = row.reason(i);
            (r.key, r.detail)
        },
    );
    let mut f: Vec<String> = vec![
        row.name.clone(),
        row.file.display().to_string(),
        kinds.join(";"),
        row.outcome().into(),
    ];
    match &row.result {
        RunResult::Invalid(m) | RunResult::Error(m) => {
            f.push(m.replace('\n', " | "));
            f.push(String::new());
            f.push(reached.join(";"));
            f.push(reason);
            f.push(detail);
            f.extend(std::iter::repeat_n(String::new(), HEADER.len() - f.len()));
        }
        RunResult::Ran { summary: s, stuck } => {
            let strategies: Vec<&str> = s.phases.iter().map(|p| p.strategy.as_str()).collect();
            let nf: Vec<String> = s.phases.iter().map(|p| p.free_drones.to_string()).collect();
            let sf = &s.safety;
            f.extend([
                s.message.clone(),
                s.ticks.to_string(),
                reached.join(";"),
                reason,
                detail,
                strategies.join(";"),
                nf.join(";"),
                sf.collisions.to_string(),
                opt(sf.min_drone_clearance),
                opt(sf.min_tether_clearance),
                opt(sf.min_inter_drone_distance),
                opt(sf.min_inter_drone_distance_ticks),
                sf.max_tether_length.to_string(),
                sf.max_abs_velocity.to_string(),
                sf.max_abs_acceleration.to_string(),
                sf.tether_overlength.to_string(),
                s.mpc.fallback_ticks.to_string(),
                s.mpc.infeasible_ticks.to_string(),
                stuck
                    .as_ref()
                    .map_or_else(String::new, |st| format!("{:.3}", st.leader_to_goal)),
                format!("{:.3}", s.timing_ms.tick.p50),
                format!("{:.3}", s.timing_ms.tick.p99),
                format!("{:.3}", s.timing_ms.mpc.p50),
                format!("{:.3}", s.timing_ms.mpc.p99),
                format!("{:.3}", s.timing_ms.planner.max),
                sf.polygon_violations.count.to_string(),
                sf.polygon_violations.unsafe_polygons.to_string(),
                s.mpc.unsafe_set_ticks.to_string(),
                row.violations().join("; "),
            ]);
        }
    }
    let fields: Vec<String> = f.iter().map(|x| csv_field(x)).collect();
    fields.join(",")
}

/// Targets of one kind: how many, how many reached.
#[derive(Debug, Default, Serialize)]
struct KindCount {
    count: usize,
    reached: usize,
    share: f64,
}

/// `DIR/summary.json`.
#[derive(Debug, Serialize)]
struct SweepSummary {
    seed: u64,
    drones: usize,
    count: usize,
    threads: usize,
    /// Wall time of the whole sweep, s (generation, runs, table).
    wall_time_s: f64,
    outcomes: BTreeMap<String, usize>,
    collisions_total: u64,
    scenarios_with_collisions: Vec<String>,
    tether_overlength_total: u64,
    /// Polygon violations over every run (safe polygons overlapping a true obstacle or nearer
    /// a reading than their clearance).
    polygon_violations_total: u64,
    /// Scenarios that broke any safety invariant, with what they broke.
    scenarios_with_violations: Vec<String>,
    /// Per-scenario minimum drone clearance: 1st and 5th percentiles over the scenarios, m.
    drone_clearance_p1: Option<f64>,
    drone_clearance_p5: Option<f64>,
    /// Per-scenario minimum tether clearance: 1st and 5th percentiles over the scenarios, m.
    tether_clearance_p1: Option<f64>,
    tether_clearance_p5: Option<f64>,
    targets: BTreeMap<String, KindCount>,
    reachable_reached_share: f64,
    /// Reachable targets not reached, grouped by coarse cause, most frequent first.
    unreached_reachable_by_cause: Vec<ReasonCount>,
    /// The same, grouped by the finer key (where, MPC branch, unknown obstacles).
    unreached_reachable: Vec<ReasonCount>,
    min_drone_clearance: Option<f64>,
    min_tether_clearance: Option<f64>,
    min_inter_drone_distance: Option<f64>,
    /// The same minimum over the tick instants only, where the MPC imposes `d_min` (3.32h).
    min_inter_drone_distance_ticks: Option<f64>,
    max_tether_length: f64,
    max_abs_velocity: f64,
    max_abs_acceleration: f64,
    invalid: Vec<String>,
    errors: Vec<String>,
}

/// A reason with its count and the scenarios (with the target number) it applies to.
#[derive(Debug, Serialize)]
struct ReasonCount {
    reason: String,
    count: usize,
    targets: Vec<String>,
}

fn min_opt(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, None) => x,
        (None, y) => y,
    }
}

/// Groups into [`ReasonCount`]s, most frequent first (ties by name).
fn grouped(groups: BTreeMap<String, Vec<String>>) -> Vec<ReasonCount> {
    let mut out: Vec<ReasonCount> = groups
        .into_iter()
        .map(|(reason, targets)| ReasonCount {
            reason,
            count: targets.len(),
            targets,
        })
        .collect();
    out.sort_by(|a, b| b.count.cmp(&a.count).then_with(|| a.reason.cmp(&b.reason)));
    out
}

fn summarise(args: &SweepArgs, rows: &[Row], wall: f64) -> SweepSummary {
    let mut outcomes: BTreeMap<String, usize> =
        OUTCOMES.iter().map(|o| (o.to_string(), 0)).collect();
    let mut targets: BTreeMap<String, KindCount> = BTreeMap::new();
    for k in [
        TargetKind::Reachable,
        TargetKind::BeyondReach,
        TargetKind::InsideUnknown,
    ] {
        targets.insert(k.name().into(), KindCount::default());
    }
    let mut reasons: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let (mut drone_mins, mut tether_mins) = (Vec::new(), Vec::new());
    let mut causes: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut s = SweepSummary {
        seed: args.seed,
        drones: args.drones,
        count: rows.len(),
        threads: rayon::current_num_threads(),
        wall_time_s: wall,
        outcomes: BTreeMap::new(),
        collisions_total: 0,
        scenarios_with_collisions: Vec::new(),
        tether_overlength_total: 0,
        polygon_violations_total: 0,
        scenarios_with_violations: Vec::new(),
        drone_clearance_p1: None,
        drone_clearance_p5: None,
        tether_clearance_p1: None,
        tether_clearance_p5: None,
        targets: BTreeMap::new(),
        reachable_reached_share: 0.0,
        unreached_reachable_by_cause: Vec::new(),
        unreached_reachable: Vec::new(),
        min_drone_clearance: None,
        min_tether_clearance: None,
        min_inter_drone_distance: None,
        min_inter_drone_distance_ticks: None,
        max_tether_length: 0.0,
        max_abs_velocity: 0.0,
        max_abs_acceleration: 0.0,
        invalid: Vec::new(),
        errors: Vec::new(),
    };
    for row in rows {
        *outcomes.entry(row.outcome().into()).or_insert(0) += 1;
        match &row.result {
            RunResult::Invalid(m) => s.invalid.push(format!("{}: {m}", row.name)),
            RunResult::Error(m) => s.errors.push(format!("{}: {m}", row.name)),
            RunResult::Ran { summary, .. } => {
                let sf = &summary.safety;
                s.collisions_total += sf.collisions;
                if sf.collisions > 0 {
                    s.scenarios_with_collisions.push(row.name.clone());
                }
                s.tether_overlength_total += sf.tether_overlength;
                s.polygon_violations_total += sf.polygon_violations.count;
                let broke = row.violations();
                if !broke.is_empty() {
                    s.scenarios_with_violations
                        .push(format!("{}: {}", row.name, broke.join("; ")));
                }
                drone_mins.extend(sf.min_drone_clearance);
                tether_mins.extend(sf.min_tether_clearance);
                s.min_drone_clearance = min_opt(s.min_drone_clearance, sf.min_drone_clearance);
                s.min_tether_clearance = min_opt(s.min_tether_clearance, sf.min_tether_clearance);
                s.min_inter_drone_distance =
                    min_opt(s.min_inter_drone_distance, sf.min_inter_drone_distance);
                s.min_inter_drone_distance_ticks = min_opt(
                    s.min_inter_drone_distance_ticks,
                    sf.min_inter_drone_distance_ticks,
                );
                s.max_tether_length = s.max_tether_length.max(sf.max_tether_length);
                s.max_abs_velocity = s.max_abs_velocity.max(sf.max_abs_velocity);
                s.max_abs_acceleration = s.max_abs_acceleration.max(sf.max_abs_acceleration);
            }
        }
        for (i, kind) in row.kinds.iter().enumerate() {
            let reached = row.reached(i);
            if let Some(k) = targets.get_mut(kind.name()) {
                k.count += 1;
                k.reached += usize::from(reached);
            }
            if *kind == TargetKind::Reachable && !reached {
                let reason = row.reason(i);
                let which = format!("{} target {}", row.name, i + 1);
                causes.entry(reason.cause).or_default().push(which.clone());
                reasons.entry(reason.key).or_default().push(which);
            }
        }
    }
    for k in targets.values_mut() {
        k.share = if k.count == 0 {
            0.0
        } else {
            k.reached as f64 / k.count as f64
        };
    }
    let pct = |v: &[f64], q: f64| (!v.is_empty()).then(|| stem_core::sim::Percentiles::rank(v, q));
    s.drone_clearance_p1 = pct(&drone_mins, 0.01);
    s.drone_clearance_p5 = pct(&drone_mins, 0.05);
    s.tether_clearance_p1 = pct(&tether_mins, 0.01);
    s.tether_clearance_p5 = pct(&tether_mins, 0.05);
    s.reachable_reached_share = targets.get("reachable").map_or(0.0, |k| k.share);
    s.unreached_reachable_by_cause = grouped(causes);
    s.unreached_reachable = grouped(reasons);
    s.outcomes = outcomes;
    s.targets = targets;
    s
}

fn fmt_m(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.3} m"))
}

/// The short table printed to stdout.
fn report(s: &SweepSummary, dir: &Path) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "sweep seed {} drones {}: {} scenarios in {:.1} s on {} threads -> {}",
        s.seed,
        s.drones,
        s.count,
        s.wall_time_s,
        s.threads,
        dir.display()
    );
    let _ = writeln!(o, "  {:<12} {:>6}", "outcome", "count");
    for name in OUTCOMES {
        let n = s.outcomes.get(name).copied().unwrap_or(0);
        if n > 0 || OUTCOMES[..5].contains(&name) {
            let _ = writeln!(o, "  {name:<12} {n:>6}");
        }
    }
    let _ = writeln!(
        o,
        "  collisions   {:>6} (in {} scenarios); tether over-length instants {}",
        s.collisions_total,
        s.scenarios_with_collisions.len(),
        s.tether_overlength_total
    );
    let _ = writeln!(
        o,
        "  {:<16} {:>6} {:>8} {:>7}",
        "targets", "count", "reached", "share"
    );
    for (name, k) in &s.targets {
        let _ = writeln!(
            o,
            "  {name:<16} {:>6} {:>8} {:>6.1}%",
            k.count,
            k.reached,
            100.0 * k.share
        );
    }
    if !s.unreached_reachable_by_cause.is_empty() {
        let _ = writeln!(
            o,
            "  reachable targets not reached, by cause (details in summary.json):"
        );
        for r in &s.unreached_reachable_by_cause {
            let _ = writeln!(o, "  {:>6}  {}", r.count, r.reason);
        }
    }
    // Worded so that a clean sweep's report never contains the word a log search for
    // failures looks for; a failing one says "violation" on stderr.
    let _ = writeln!(
        o,
        "  polygons failing the exact checks {}; scenarios breaking a safety invariant {}",
        s.polygon_violations_total,
        s.scenarios_with_violations.len()
    );
    let _ = writeln!(
        o,
        "  clearance over the scenarios' minima: drone p1 {} p5 {}, tether p1 {} p5 {}",
        fmt_m(s.drone_clearance_p1),
        fmt_m(s.drone_clearance_p5),
        fmt_m(s.tether_clearance_p1),
        fmt_m(s.tether_clearance_p5)
    );
    let _ = writeln!(
        o,
        "  min clearance: drone {}, tether {}; min inter-drone distance {} ({} at ticks); \
         max tether {:.3} m",
        fmt_m(s.min_drone_clearance),
        fmt_m(s.min_tether_clearance),
        fmt_m(s.min_inter_drone_distance),
        fmt_m(s.min_inter_drone_distance_ticks),
        s.max_tether_length
    );
    let _ = writeln!(
        o,
        "  max |v| {:.3} m/s, max |a| {:.3} m/s^2; table {}",
        s.max_abs_velocity,
        s.max_abs_acceleration,
        dir.join("table.csv").display()
    );
    o
}

/// A file of the sweep directory could not be written: a usage problem (`--out`), exit 2, as
/// for `stem sim`.
fn io_err(path: &Path, e: std::io::Error) -> CliError {
    CliError::Input(format!("{}: {e}", path.display()))
}

/// Runs `stem sweep`; returns the exit code (0 ran, 3 a collision happened, 1 a run failed or
/// a generated scenario was invalid).
pub fn run(args: &SweepArgs) -> Result<u8, CliError> {
    if args.count == 0 {
        return Err(CliError::Input("--count must be at least 1".into()));
    }
    if !(1..=MAX_DRONES).contains(&args.drones) {
        return Err(CliError::Input(format!(
            "--drones {} must be in 1..={MAX_DRONES}",
            args.drones
        )));
    }
    let start = Instant::now();
    let dir = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!("sweep-s{}-d{}", args.seed, args.drones))
    });
    let scenarios_dir = dir.join("scenarios");
    let runs_dir = dir.join("runs");
    for d in [&scenarios_dir, &runs_dir] {
        std::fs::create_dir_all(d).map_err(|e| io_err(d, e))?;
    }

    // Generate and write every file first (cheap, serial); validate from the file's own text.
    let mut rows = Vec::with_capacity(args.count);
    for i in 0..args.count {
        let g = generate(args.seed, i, args.drones);
        let name = g.raw.name.clone();
        let rel = Path::new("scenarios").join(format!("{name}.toml"));
        let file = dir.join(&rel);
        let text = g
            .to_toml()
            .map_err(|e| CliError::Internal(format!("{name}: cannot write TOML: {e}")))?;
        std::fs::write(&file, &text).map_err(|e| io_err(&file, e))?;
        let (scenario, result) = match Scenario::from_toml_str(&text, &file.display().to_string()) {
            Ok(s) => (Some(s), None),
            Err(e) => (None, Some(RunResult::Invalid(e.to_string()))),
        };
        rows.push((
            Row {
                name,
                file: rel,
                targets: g
                    .raw
                    .mission
                    .targets
                    .iter()
                    .map(|t| Vec2::new(t[0], t[1]))
                    .collect(),
                kinds: g.kinds,
                scenario,
                result: RunResult::Error(String::new()),
            },
            result,
        ));
    }

    let bar = if std::io::stderr().is_terminal() {
        let b = ProgressBar::new(args.count as u64);
        if let Ok(style) = ProgressStyle::with_template(
            "{bar:40} {pos}/{len} scenarios [{elapsed_precise} < {eta_precise}] {msg}",
        ) {
            b.set_style(style);
        }
        b
    } else {
        ProgressBar::hidden()
    };
    let collided = std::sync::atomic::AtomicU64::new(0);
    let rows: Vec<Row> = rows
        .into_par_iter()
        .map(|(mut row, invalid)| {
            row.result = match (invalid, &row.scenario) {
                (Some(r), _) => r,
                (None, Some(s)) => run_one(s, &runs_dir),
                (None, None) => RunResult::Error("no scenario".into()),
            };
            if row.collisions() > 0 {
                let n = collided.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                bar.set_message(format!("COLLISIONS in {n} scenarios"));
            }
            bar.inc(1);
            row
        })
        .collect();
    bar.finish_and_clear();

    let table_path = dir.join("table.csv");
    let mut table = HEADER.join(",");
    table.push('\n');
    for row in &rows {
        table.push_str(&csv_row(row));
        table.push('\n');
    }
    std::fs::write(&table_path, table).map_err(|e| io_err(&table_path, e))?;

    let summary = summarise(args, &rows, start.elapsed().as_secs_f64());
    let summary_path = dir.join("summary.json");
    let text =
        serde_json::to_string_pretty(&summary).map_err(|e| CliError::Internal(e.to_string()))?;
    std::fs::write(&summary_path, text + "\n").map_err(|e| io_err(&summary_path, e))?;
    print!("{}", report(&summary, &dir));

    for m in summary.invalid.iter().chain(&summary.errors) {
        eprintln!("error: {m}");
    }
    if summary.collisions_total > 0 {
        eprintln!(
            "COLLISION: {} colliding substep instants in {} of {} scenarios: {}",
            summary.collisions_total,
            summary.scenarios_with_collisions.len(),
            summary.count,
            summary.scenarios_with_collisions.join(", ")
        );
        eprintln!(
            "COLLISION: rerun one alone with `stem sim {}/<name>.toml`",
            scenarios_dir.display()
        );
        return Ok(3);
    }
    if !summary.scenarios_with_violations.is_empty() {
        for v in &summary.scenarios_with_violations {
            eprintln!("SAFETY violation: {v}");
        }
        eprintln!(
            "SAFETY violation: {} of {} scenarios broke a safety invariant; rerun one alone \
             with `stem sim {}/<name>.toml`",
            summary.scenarios_with_violations.len(),
            summary.count,
            scenarios_dir.display()
        );
        return Ok(3);
    }
    if !summary.invalid.is_empty() || !summary.errors.is_empty() {
        eprintln!(
            "error: {} generated scenarios invalid, {} runs failed (see {})",
            summary.invalid.len(),
            summary.errors.len(),
            table_path.display()
        );
        return Ok(1);
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_fields_are_quoted_when_needed() {
        assert_eq!(csv_field("plain"), "plain");
        assert_eq!(csv_field("a, b"), "\"a, b\"");
        assert_eq!(csv_field("say \"hi\""), "\"say \"\"hi\"\"\"");
    }

    #[test]
    fn messages_group_without_their_numbers() {
        assert_eq!(
            generalise("target (31.5, -2e3) is inside obstacle 4"),
            "target (#, -#) is inside obstacle #"
        );
    }

    #[test]
    fn strategy_families() {
        assert_eq!(family("backtrack_2"), "backtrack");
        assert_eq!(family("direct_follow_3"), "direct_follow");
        assert_eq!(family("path_follow"), "path_follow");
        assert_eq!(family("d2t2-d1t1"), "sequence");
    }
}
