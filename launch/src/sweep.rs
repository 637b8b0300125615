//! `stem sweep (--seed S | --seeds A..B) --count N[,..] [--drones K[,..]] [--plant P[,..]]
//! [--trajectories] [--out DIR]`: random scenarios, run in parallel, one safety table (design
//! 3.2 and 6, issue 5 item 8, issue 16 item 6).
//!
//! Scenario `i` of seed `S` with `K` drones is [`stem_core::sweep::generate`]`(S, i, K)`; on
//! `--plant tethered` the same world is flown on the tethered plant with the chapter-4 twins'
//! sensor noise ([`stem_core::sweep::Generated::on_tethered_plant`], name `...-tethered`).
//! Each is written to `DIR/scenarios/<name>.toml`, validated from that file's text (a file that
//! fails validation is a generator bug: its row says `invalid`), and run in process with
//! [`crate::sim::run_to_dir`] into `DIR/runs/<name>/` (no plots; `trajectory.csv` only with
//! `--trajectories`: `stem sim` on the file writes it again), on every core with rayon, one
//! progress bar (or a line every tenth of the sweep when stderr is not a terminal).
//! `DIR/table.csv` has one row per scenario, `DIR/summary.json` the totals and one group per
//! plant and chain length; a short table goes to stdout. The same seeds give the same table
//! except the timing columns (`tick_*_ms`, `mpc_*_ms`, `planner_max_ms`, `run_s`), which are
//! wall-clock measurements.
//!
//! Exit codes: 0 the sweep ran, whatever the mission outcomes; 3 some scenario collided or broke
//! a safety invariant (said on stderr, with the scenario names); 1 an internal failure (a run
//! failed or panicked, or a generated file was invalid); 2 bad arguments, nothing run.

use crate::CliError;
// A file of the sweep directory that cannot be written is a usage problem (`--out`), exit 2,
// as for `stem sim` (`io_err`).
use crate::sim::{RunFiles, io_err, run_to_dir};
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
use stem_core::strategy::{Strategy, name_or_none};
use stem_core::supervisor::{Outcome, PhaseRecord};
use stem_core::sweep::{TargetKind, generate};

/// Arguments of `stem sweep`.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Seed of the sweep: scenario `i` is `generate(seed, i, drones)`.
    #[arg(long, conflicts_with = "seeds", required_unless_present = "seeds")]
    pub seed: Option<u64>,
    /// Several seeds: a range `A..B` (both included) or a list `1,5,9`.
    #[arg(long, value_parser = parse_seeds)]
    pub seeds: Option<SeedList>,
    /// Number of scenarios per seed, chain length and plant: one number, or one per chain
    /// length of `--drones` (`--drones 1,16 --count 50,2`).
    #[arg(long, value_delimiter = ',', required = true)]
    pub count: Vec<usize>,
    /// Drones per scenario (Nd, 1..=16), one or a list (`1,2,3,5,10,16`).
    #[arg(long, value_delimiter = ',', default_value = "3")]
    pub drones: Vec<usize>,
    /// The plant the worlds are flown on, one or a list: `control-oriented` (the thesis's
    /// model, noise-free) or `tethered` (thesis chapter 2, with the chapter-4 twins' sensor
    /// noise).
    #[arg(long, value_delimiter = ',', default_value = "control-oriented")]
    pub plant: Vec<SweepPlant>,
    /// What the chain does when the obstacle check finds an unknown obstacle on its path:
    /// `replan` (default: map what was seen and plan around it) or `stop` (the thesis: the run
    /// ends blocked). Written into each generated scenario's `[mission] on_unknown`.
    #[arg(long, value_enum)]
    pub on_unknown: Option<SweepOnUnknown>,
    /// The free-space estimator: `thesis` (default) or `corridor` (ours, the largest
    /// reading-free rectangle along each tether). Written into each generated scenario's
    /// `[freespace] method`.
    #[arg(long, value_enum)]
    pub freespace: Option<SweepFreeSpace>,
    /// Write each run's `trajectory.csv` too (large: every physics substep; `stem sim` on the
    /// scenario file writes the same one again).
    #[arg(long)]
    pub trajectories: bool,
    /// Sweep directory (default `runs/sweep-s<SEED>-d<DRONES>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `stem sweep --on-unknown`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SweepOnUnknown {
    /// The thesis: an unknown obstacle on the path ends the run blocked.
    Stop,
    /// Map what the LiDARs have seen and replan around it.
    Replan,
}

/// `stem sweep --freespace`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SweepFreeSpace {
    /// The thesis's estimator (3.14-3.31).
    Thesis,
    /// The corridor baseline (`docs/freespace.md`).
    Corridor,
}

/// The plant a sweep flies its worlds on.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum SweepPlant {
    /// The control-oriented model (2.10-2.11), noise-free: the thesis's setting.
    ControlOriented,
    /// The tethered plant with noisy LiDAR and state estimate.
    Tethered,
}

impl SweepPlant {
    fn name(self) -> &'static str {
        match self {
            Self::ControlOriented => "control-oriented",
            Self::Tethered => "tethered",
        }
    }
}

/// The seeds of `--seeds`.
#[derive(Clone, Debug)]
pub struct SeedList(pub Vec<u64>);

/// Parses `A..B` (inclusive, A <= B, at most 10 000 seeds) or `a,b,c`.
fn parse_seeds(text: &str) -> Result<SeedList, String> {
    let num = |t: &str| {
        t.trim()
            .parse::<u64>()
            .map_err(|e| format!("`{t}` is not a seed: {e}"))
    };
    let seeds: Vec<u64> = if let Some((a, b)) = text.split_once("..") {
        let (a, b) = (num(a)?, num(b.trim_start_matches('='))?);
        if a > b {
            return Err(format!("the range {a}..{b} is empty"));
        }
        if b - a >= 10_000 {
            return Err(format!("{a}..{b} has more than 10000 seeds"));
        }
        (a..=b).collect()
    } else {
        text.split(',').map(num).collect::<Result<_, _>>()?
    };
    if seeds.is_empty() {
        return Err("no seed given".into());
    }
    Ok(SeedList(seeds))
}

/// The items in their first order, without repeats.
fn unique<'a, T: PartialEq + Copy + 'a>(items: impl IntoIterator<Item = &'a T>) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for x in items {
        if !out.contains(x) {
            out.push(*x);
        }
    }
    out
}

impl SweepArgs {
    /// The seeds, in order, without repeats.
    fn seed_list(&self) -> Vec<u64> {
        unique(self.seed.iter().chain(self.seeds.iter().flat_map(|l| &l.0)))
    }

    /// The number of scenarios for each chain length of [`SweepArgs::drone_list`].
    fn counts(&self) -> Result<Vec<(usize, usize)>, CliError> {
        let drones = self.drone_list();
        match self.count.as_slice() {
            [n] => Ok(drones.iter().map(|&d| (d, *n)).collect()),
            many if many.len() == self.drones.len() && drones.len() == self.drones.len() => {
                Ok(drones.iter().copied().zip(many.iter().copied()).collect())
            }
            many => Err(CliError::Input(format!(
                "--count has {} numbers: give one, or one per chain length of --drones \
                 ({} distinct)",
                many.len(),
                drones.len()
            ))),
        }
    }

    fn drone_list(&self) -> Vec<usize> {
        unique(&self.drones)
    }

    fn plant_list(&self) -> Vec<SweepPlant> {
        unique(&self.plant)
    }

    /// `runs/sweep-s<SEED>-d<DRONES>` for one seed, one chain length, the control-oriented
    /// plant; otherwise `runs/sweep-s<A>-<B>-d<K1>-<K2>..[-tethered]`.
    fn default_dir(&self) -> PathBuf {
        let seeds = self.seed_list();
        let drones = self.drone_list();
        let plants = self.plant_list();
        let mut name = match seeds.as_slice() {
            [s] => format!("sweep-s{s}"),
            [first, .., last] => format!("sweep-s{first}-{last}"),
            [] => "sweep".into(),
        };
        let ds: Vec<String> = drones.iter().map(|d| d.to_string()).collect();
        name.push_str(&format!("-d{}", ds.join("-")));
        if plants != [SweepPlant::ControlOriented] {
            for p in plants {
                name.push('-');
                name.push_str(p.name());
            }
        }
        PathBuf::from("runs").join(name)
    }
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
    strategy: Option<Strategy>,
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
        let family = self.strategy.as_ref().map_or("", Strategy::family);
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
        /// The oracle's class of each target ([`oracle`]): `true` when admissible.
        oracle: Vec<bool>,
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
    seed: u64,
    drones: usize,
    plant: SweepPlant,
    /// Wall time of the run, s.
    run_s: f64,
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

    /// The last phase of target `i` (a target takes one phase, and one more per replan).
    fn phase_of(s: &Summary, i: usize) -> Option<&PhaseRecord> {
        s.phases.iter().rfind(|p| p.target_index == i)
    }

    /// The oracle's class of target `i` (`None` when the run did not finish).
    fn admissible(&self, i: usize) -> Option<bool> {
        match &self.result {
            RunResult::Ran { oracle, .. } => oracle.get(i).copied(),
            _ => None,
        }
    }

    /// Whether target `i` was reached: its last phase ended with every drone on C*.
    fn reached(&self, i: usize) -> bool {
        let Some(s) = self.summary() else {
            return false;
        };
        let t = self.targets[i];
        Self::phase_of(s, i).is_some_and(|p| p.reached && p.target == [t.x, t.y])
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
        let Some(phase) = Self::phase_of(s, i).filter(|p| p.target == [t.x, t.y]) else {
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
        // The target's own outcome (the mission may have gone on past it, `on_unreachable =
        // "next"`), else the run's.
        match phase.outcome.unwrap_or(s.outcome) {
            Outcome::Infeasible => Reason::new(
                "planner infeasible",
                format!("planner infeasible ({})", generalise(&phase.note)),
                phase.note.clone(),
            ),
            Outcome::Blocked
                if phase
                    .note
                    .starts_with("blocked: no admissible configuration in the map") =>
            {
                Reason::new(
                    "blocked: no admissible configuration in the map",
                    format!("blocked in the map ({})", generalise(&phase.note)),
                    phase.note.clone(),
                )
            }
            Outcome::Blocked if phase.note.starts_with("stalled short of its goals") => {
                Reason::new(
                    "blocked: stalled short of its goals after max_replans",
                    format!("blocked when stalled ({})", generalise(&phase.note)),
                    phase.note.clone(),
                )
            }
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
        .find(|r| r.phase != stem_core::supervisor::Phase::Done)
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
        phase: active.phase.to_string(),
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

/// The positions of one `ticks.jsonl` line (the other fields are skipped).
#[derive(serde::Deserialize)]
struct TickPositions {
    tick: u64,
    positions: Vec<[f64; 2]>,
}

/// The oracle of issue 18: for each target, whether the offline planner with **every** obstacle
/// known (the truth, which the flight never sees) finds an admissible configuration with the
/// leader on it, from the chain as it stood when the target's first phase started (the initial
/// chain, every drone free, for the first target; the fewest free drones from there for the
/// others; where the run ended for a target never attempted).
fn oracle(scenario: &Scenario, summary: &Summary, ticks: &Path) -> Vec<bool> {
    let mut truth = scenario.clone();
    for o in &mut truth.obstacles {
        o.known = true;
    }
    let cfg = stem_core::sim::planner_config(&truth);
    // The tick each target's first phase started at.
    let mut starts: Vec<Option<u64>> = vec![None; scenario.targets.len()];
    for p in &summary.phases {
        if let Some(s) = starts.get_mut(p.target_index) {
            s.get_or_insert(p.start_tick);
        }
    }
    let mut at: BTreeMap<u64, Vec<Vec2>> = BTreeMap::new();
    let mut last: Option<Vec<Vec2>> = None;
    if let Ok(f) = std::fs::File::open(ticks) {
        for line in BufReader::new(f).lines().map_while(Result::ok) {
            let Ok(t) = serde_json::from_str::<TickPositions>(&line) else {
                continue;
            };
            let pos: Vec<Vec2> = t.positions.iter().map(|p| Vec2::new(p[0], p[1])).collect();
            if starts.contains(&Some(t.tick)) {
                at.insert(t.tick, pos.clone());
            }
            last = Some(pos);
        }
    }
    scenario
        .targets
        .iter()
        .enumerate()
        .map(|(i, &target)| {
            let current = if i == 0 {
                scenario.initial.clone()
            } else {
                match starts[i].and_then(|t| at.get(&t)) {
                    Some(p) => p.clone(),
                    None => last.clone().unwrap_or_else(|| scenario.initial.clone()),
                }
            };
            stem_core::sim::answer(
                &cfg,
                &stem_core::supervisor::PlanRequest {
                    current,
                    target,
                    replan: i > 0,
                    mapped: Vec::new(),
                },
            )
            .solved
        })
        .collect()
}

/// Runs one generated scenario (already written and validated) into `runs/<name>/`.
fn run_one(scenario: &Scenario, runs: &Path, trajectory: bool) -> RunResult {
    let out = runs.join(&scenario.name);
    let files = RunFiles {
        plots: false,
        progress: false,
        record_scans: false,
        mcap: false,
        trajectory,
    };
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_to_dir(scenario, &out, files)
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
            let oracle = oracle(scenario, &summary, &out.join("ticks.jsonl"));
            RunResult::Ran {
                summary: Box::new(summary),
                stuck,
                oracle,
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
const HEADER: [&str; 40] = [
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
    "drone_contacts",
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
    "seed",
    "drones",
    "plant",
    "mpc_margin_phased_ticks",
    "mpc_longest_fallback_streak",
    "run_s",
    "oracle",
];

/// The CSV writer of `DIR/table.csv`: fields separated by commas and quoted only when they
/// hold a comma, a quote or a line break, quotes doubled (RFC 4180), every record ended by
/// `\n`. Every record has as many fields as the header (the writer refuses one that does not).
fn table_writer<W: std::io::Write>(out: W) -> csv::Writer<W> {
    csv::WriterBuilder::new()
        .delimiter(b',')
        .quote(b'"')
        .double_quote(true)
        .quote_style(csv::QuoteStyle::Necessary)
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(out)
}

/// The text of `DIR/table.csv`: the header, then one record per row.
fn table_csv(rows: &[Row]) -> Result<Vec<u8>, String> {
    let mut table = table_writer(Vec::new());
    table.write_record(HEADER).map_err(|e| e.to_string())?;
    for row in rows {
        table
            .write_record(csv_fields(row))
            .map_err(|e| e.to_string())?;
    }
    table.into_inner().map_err(|e| e.to_string())
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| x.to_string())
}

/// The fields of `row`'s record in the table, in [`HEADER`] order, unquoted.
fn csv_fields(row: &Row) -> Vec<String> {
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
    let tail = [
        row.seed.to_string(),
        row.drones.to_string(),
        row.plant.name().to_string(),
    ];
    match &row.result {
        RunResult::Invalid(m) | RunResult::Error(m) => {
            f.push(m.replace('\n', " | "));
            f.push(String::new());
            f.push(reached.join(";"));
            f.push(reason);
            f.push(detail);
            // Empty up to the tail's columns (`seed`, `drones`, `plant` and the 4 after them).
            f.extend(std::iter::repeat_n(
                String::new(),
                HEADER.len() - 7 - f.len(),
            ));
            f.extend(tail);
            f.extend([
                String::new(),
                String::new(),
                format!("{:.3}", row.run_s),
                String::new(),
            ]);
        }
        RunResult::Ran {
            summary: s,
            stuck,
            oracle,
        } => {
            let strategies: Vec<String> =
                s.phases.iter().map(|p| name_or_none(&p.strategy)).collect();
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
                sf.drone_contacts.to_string(),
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
            f.extend(tail);
            f.extend([
                s.mpc.margin_phased_ticks.to_string(),
                s.mpc.longest_fallback_streak.to_string(),
                format!("{:.3}", row.run_s),
                oracle
                    .iter()
                    .map(|&a| if a { "admissible" } else { "not_admissible" })
                    .collect::<Vec<_>>()
                    .join(";"),
            ]);
        }
    }
    f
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
    /// The seeds swept.
    seeds: Vec<u64>,
    /// The chain lengths swept.
    drones: Vec<usize>,
    /// The plants swept.
    plants: Vec<String>,
    /// Scenarios per seed and plant of each chain length (`--count`), in the order of
    /// `drones`.
    count_per_combination: Vec<usize>,
    /// Scenarios in all.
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
    /// Targets the oracle finds admissible, and how many of them were reached.
    admissible_targets: usize,
    admissible_reached: usize,
    admissible_reached_share: f64,
    /// Admissible targets not reached, grouped by coarse cause, most frequent first.
    unreached_admissible_by_cause: Vec<ReasonCount>,
    /// Reachable targets not reached, grouped by coarse cause, most frequent first.
    unreached_reachable_by_cause: Vec<ReasonCount>,
    /// The same, grouped by the finer key (where, MPC branch, unknown obstacles).
    unreached_reachable: Vec<ReasonCount>,
    min_drone_clearance: Option<f64>,
    min_tether_clearance: Option<f64>,
    min_inter_drone_distance: Option<f64>,
    #[serde(flatten)]
    extremes: Extremes,
    invalid: Vec<String>,
    errors: Vec<String>,
    /// The same figures per plant and chain length (the campaign table).
    groups: Vec<GroupSummary>,
}

/// The extreme safety figures over some runs (flattened into the summaries).
#[derive(Debug, Default, Serialize)]
struct Extremes {
    /// The minimum inter-drone distance over the tick instants, where the MPC imposes `d_min`
    /// (3.32h).
    min_inter_drone_distance_ticks: Option<f64>,
    max_tether_length: f64,
    max_abs_velocity: f64,
    max_abs_acceleration: f64,
}

impl Extremes {
    fn add(&mut self, sf: &stem_core::plant::SafetySummary) {
        self.min_inter_drone_distance_ticks = min_opt(
            self.min_inter_drone_distance_ticks,
            sf.min_inter_drone_distance_ticks,
        );
        self.max_tether_length = self.max_tether_length.max(sf.max_tether_length);
        self.max_abs_velocity = self.max_abs_velocity.max(sf.max_abs_velocity);
        self.max_abs_acceleration = self.max_abs_acceleration.max(sf.max_abs_acceleration);
    }
}

/// One plant and chain length of a sweep.
#[derive(Debug, Serialize)]
struct GroupSummary {
    plant: String,
    drones: usize,
    scenarios: usize,
    outcomes: BTreeMap<String, usize>,
    collisions: u64,
    polygon_violations: u64,
    tether_overlength: u64,
    scenarios_with_violations: usize,
    /// Per-scenario minimum drone clearance beyond `drone_radius`: 1st percentile and minimum
    /// over the scenarios, m.
    drone_clearance_p1: Option<f64>,
    drone_clearance_min: Option<f64>,
    tether_clearance_p1: Option<f64>,
    tether_clearance_min: Option<f64>,
    #[serde(flatten)]
    extremes: Extremes,
    /// Scenarios in which the MPC phased its `d_min` margin in.
    margin_phased_scenarios: usize,
    /// Scenarios with an MPC fault (a fallback streak of `MPC_FALLBACK_FAULT_TICKS`).
    mpc_fault_scenarios: usize,
    reachable_reached_share: f64,
    /// Targets the oracle finds admissible, and how many of them were reached.
    admissible_targets: usize,
    admissible_reached: usize,
    /// Sum of the runs' wall times, s (they ran in parallel: the sweep's wall time is less).
    run_time_s: f64,
}

fn group_summary(plant: SweepPlant, drones: usize, rows: &[&Row]) -> GroupSummary {
    let mut outcomes: BTreeMap<String, usize> =
        OUTCOMES.iter().map(|o| (o.to_string(), 0)).collect();
    let (mut dm, mut tm) = (Vec::new(), Vec::new());
    let mut g = GroupSummary {
        plant: plant.name().into(),
        drones,
        scenarios: rows.len(),
        outcomes: BTreeMap::new(),
        collisions: 0,
        polygon_violations: 0,
        tether_overlength: 0,
        scenarios_with_violations: 0,
        drone_clearance_p1: None,
        drone_clearance_min: None,
        tether_clearance_p1: None,
        tether_clearance_min: None,
        extremes: Extremes::default(),
        margin_phased_scenarios: 0,
        mpc_fault_scenarios: 0,
        reachable_reached_share: 0.0,
        admissible_targets: 0,
        admissible_reached: 0,
        run_time_s: 0.0,
    };
    let (mut reachable, mut reached) = (0usize, 0usize);
    for row in rows {
        *outcomes.entry(row.outcome().into()).or_insert(0) += 1;
        g.run_time_s += row.run_s;
        g.scenarios_with_violations += usize::from(!row.violations().is_empty());
        for (i, k) in row.kinds.iter().enumerate() {
            if *k == TargetKind::Reachable {
                reachable += 1;
                reached += usize::from(row.reached(i));
            }
            if row.admissible(i) == Some(true) {
                g.admissible_targets += 1;
                g.admissible_reached += usize::from(row.reached(i));
            }
        }
        let Some(s) = row.summary() else { continue };
        let sf = &s.safety;
        g.collisions += sf.collisions;
        g.polygon_violations += sf.polygon_violations.count;
        g.tether_overlength += sf.tether_overlength;
        dm.extend(sf.min_drone_clearance);
        tm.extend(sf.min_tether_clearance);
        g.extremes.add(sf);
        g.margin_phased_scenarios += usize::from(s.mpc.margin_phased_ticks > 0);
        g.mpc_fault_scenarios += usize::from(s.faults.iter().any(|f| f.role == "mpc"));
    }
    let pct = |v: &[f64], q: f64| (!v.is_empty()).then(|| stem_core::sim::Percentiles::rank(v, q));
    let min = |v: &[f64]| v.iter().copied().reduce(f64::min);
    g.drone_clearance_p1 = pct(&dm, 0.01);
    g.drone_clearance_min = min(&dm);
    g.tether_clearance_p1 = pct(&tm, 0.01);
    g.tether_clearance_min = min(&tm);
    g.reachable_reached_share = if reachable == 0 {
        0.0
    } else {
        reached as f64 / reachable as f64
    };
    g.outcomes = outcomes;
    g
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
    let mut admissible_causes: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut groups = Vec::new();
    for plant in args.plant_list() {
        for nd in args.drone_list() {
            let members: Vec<&Row> = rows
                .iter()
                .filter(|r| r.plant == plant && r.drones == nd)
                .collect();
            groups.push(group_summary(plant, nd, &members));
        }
    }
    let mut s = SweepSummary {
        seeds: args.seed_list(),
        drones: args.drone_list(),
        plants: args.plant_list().iter().map(|p| p.name().into()).collect(),
        count_per_combination: args
            .counts()
            .unwrap_or_default()
            .iter()
            .map(|c| c.1)
            .collect(),
        groups,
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
        admissible_targets: 0,
        admissible_reached: 0,
        admissible_reached_share: 0.0,
        unreached_admissible_by_cause: Vec::new(),
        unreached_reachable_by_cause: Vec::new(),
        unreached_reachable: Vec::new(),
        min_drone_clearance: None,
        min_tether_clearance: None,
        min_inter_drone_distance: None,
        extremes: Extremes::default(),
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
                s.extremes.add(sf);
            }
        }
        for (i, kind) in row.kinds.iter().enumerate() {
            let reached = row.reached(i);
            if let Some(k) = targets.get_mut(kind.name()) {
                k.count += 1;
                k.reached += usize::from(reached);
            }
            if row.admissible(i) == Some(true) {
                s.admissible_targets += 1;
                s.admissible_reached += usize::from(reached);
                if !reached {
                    let which = format!("{} target {}", row.name, i + 1);
                    admissible_causes
                        .entry(row.reason(i).cause)
                        .or_default()
                        .push(which);
                }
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
    s.unreached_admissible_by_cause = grouped(admissible_causes);
    s.admissible_reached_share = if s.admissible_targets == 0 {
        0.0
    } else {
        s.admissible_reached as f64 / s.admissible_targets as f64
    };
    s.unreached_reachable = grouped(reasons);
    s.outcomes = outcomes;
    s.targets = targets;
    s
}

fn fmt_m(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.3} m"))
}

/// The short table printed to stdout: what ran, the outcomes, the targets, the safety
/// margins, one row per group of runs (with several plants or chain lengths) and the extremes.
fn report(s: &SweepSummary, dir: &Path) -> String {
    let mut o = String::new();
    let drones: Vec<String> = s.drones.iter().map(usize::to_string).collect();
    let _ = writeln!(
        o,
        "sweep {} drones {} plant {}: {} scenarios in {:.1} s on {} threads -> {}",
        seeds_text(&s.seeds),
        drones.join(","),
        s.plants.join(","),
        s.count,
        s.wall_time_s,
        s.threads,
        dir.display()
    );
    report_outcomes(&mut o, s);
    report_targets(&mut o, s);
    report_safety(&mut o, s);
    if s.groups.len() > 1 {
        report_groups(&mut o, s);
    }
    let _ = writeln!(
        o,
        "  max |v| {:.3} m/s, max |a| {:.3} m/s^2; table {}",
        s.extremes.max_abs_velocity,
        s.extremes.max_abs_acceleration,
        dir.join("table.csv").display()
    );
    o
}

/// The seeds of a sweep in words: `seed 7`, `seeds 1..5` (a range) or `seeds 1,5,9`.
fn seeds_text(seeds: &[u64]) -> String {
    match seeds {
        [one] => format!("seed {one}"),
        many if many.windows(2).all(|w| w[1] == w[0] + 1) => {
            format!("seeds {}..{}", many[0], many[many.len() - 1])
        }
        many => format!(
            "seeds {}",
            many.iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(",")
        ),
    }
}

/// The outcome counts (the five outcomes of a mission always, errors and invalid files when
/// there are any) and the collisions.
fn report_outcomes(o: &mut String, s: &SweepSummary) {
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
}

/// The targets by kind, the admissible ones reached, and the causes of those not reached.
fn report_targets(o: &mut String, s: &SweepSummary) {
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
    let _ = writeln!(
        o,
        "  admissible targets (the planner with every obstacle known) {}, reached {} ({:.1}%)",
        s.admissible_targets,
        s.admissible_reached,
        100.0 * s.admissible_reached_share
    );
    if !s.unreached_admissible_by_cause.is_empty() {
        let _ = writeln!(o, "  admissible targets not reached, by cause:");
        for r in &s.unreached_admissible_by_cause {
            let _ = writeln!(o, "  {:>6}  {}", r.count, r.reason);
        }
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
}

/// The polygon checks, the safety invariants, and the clearances and distances.
fn report_safety(o: &mut String, s: &SweepSummary) {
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
        fmt_m(s.extremes.min_inter_drone_distance_ticks),
        s.extremes.max_tether_length
    );
}

/// One row per group of runs (plant and chain length).
fn report_groups(o: &mut String, s: &SweepSummary) {
    let _ = writeln!(
        o,
        "  {:<16} {:>3} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>5} {:>5} {:>15} {:>15} {:>9} {:>8}",
        "plant",
        "Nd",
        "runs",
        "compl",
        "block",
        "infeas",
        "tmout",
        "abort",
        "coll",
        "broke",
        "drone p1/min",
        "tether p1/min",
        "admissible",
        "run s"
    );
    for g in &s.groups {
        let n = |k: &str| g.outcomes.get(k).copied().unwrap_or(0);
        let pair = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) => format!("{a:.3}/{b:.3}"),
            _ => "-".into(),
        };
        let _ = writeln!(
            o,
            "  {:<16} {:>3} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>5} {:>5} {:>15} {:>15} {:>9} {:>8.0}",
            g.plant,
            g.drones,
            g.scenarios,
            n("completed"),
            n("blocked"),
            n("infeasible"),
            n("timeout"),
            n("aborted") + n("error") + n("invalid"),
            g.collisions,
            g.scenarios_with_violations,
            pair(g.drone_clearance_p1, g.drone_clearance_min),
            pair(g.tether_clearance_p1, g.tether_clearance_min),
            format!("{}/{}", g.admissible_reached, g.admissible_targets),
            g.run_time_s
        );
    }
}

/// Generates scenario `index` of `seed` with `nd` drones on `plant`, writes its file under
/// `dir/scenarios/` and validates it from the file's text.
fn generated_row(
    dir: &Path,
    seed: u64,
    nd: usize,
    index: usize,
    plant: SweepPlant,
    args: &SweepArgs,
) -> Result<(Row, Option<RunResult>), CliError> {
    let mut g = generate(seed, index, nd);
    g.raw.mission.on_unknown = args.on_unknown.map(|o| match o {
        SweepOnUnknown::Stop => stem_core::scenario::OnUnknown::Stop,
        SweepOnUnknown::Replan => stem_core::scenario::OnUnknown::Replan,
    });
    g.raw.freespace.method = args.freespace.map(|m| match m {
        SweepFreeSpace::Thesis => stem_core::scenario::FreeSpaceMethod::Thesis,
        SweepFreeSpace::Corridor => stem_core::scenario::FreeSpaceMethod::Corridor,
    });
    if plant == SweepPlant::Tethered {
        // Noise seeds differ between scenarios and do not depend on the order of the sweep.
        let noise = seed.wrapping_mul(1_000_003) ^ ((nd as u64) << 32) ^ index as u64;
        g = g.on_tethered_plant(noise);
    }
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
    Ok((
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
            seed,
            drones: nd,
            plant,
            run_s: 0.0,
        },
        result,
    ))
}

/// Runs `stem sweep`; returns the exit code (0 ran, 3 a collision happened, 1 a run failed or
/// a generated scenario was invalid).
pub fn run(args: &SweepArgs) -> Result<u8, CliError> {
    let counts = args.counts()?;
    if counts.iter().any(|&(_, n)| n == 0) {
        return Err(CliError::Input("--count must be at least 1".into()));
    }
    let drones = args.drone_list();
    if let Some(d) = drones.iter().find(|d| !(1..=MAX_DRONES).contains(*d)) {
        return Err(CliError::Input(format!(
            "--drones {d} must be in 1..={MAX_DRONES}"
        )));
    }
    let seeds = args.seed_list();
    let plants = args.plant_list();
    let total = seeds.len() * plants.len() * counts.iter().map(|c| c.1).sum::<usize>();
    if total > 1_000_000 {
        return Err(CliError::Input(format!(
            "{total} scenarios: at most 1000000 in one sweep"
        )));
    }
    let start = Instant::now();
    let dir = args.out.clone().unwrap_or_else(|| args.default_dir());
    let scenarios_dir = dir.join("scenarios");
    let runs_dir = dir.join("runs");
    for d in [&scenarios_dir, &runs_dir] {
        std::fs::create_dir_all(d).map_err(|e| io_err(d, e))?;
    }

    // Generate and write every file first (cheap, serial); validate from the file's own text.
    let mut rows = Vec::with_capacity(total);
    for &plant in &plants {
        for &seed in &seeds {
            for &(nd, count) in &counts {
                for i in 0..count {
                    rows.push(generated_row(&dir, seed, nd, i, plant, args)?);
                }
            }
        }
    }

    let terminal = std::io::stderr().is_terminal();
    let bar = if terminal {
        let b = ProgressBar::new(total as u64);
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
    let done = std::sync::atomic::AtomicUsize::new(0);
    // Without a terminal, a line on stderr every tenth of the sweep (long campaigns in logs).
    let step = total.div_ceil(10).max(1);
    let rows: Vec<Row> = rows
        .into_par_iter()
        .with_max_len(1)
        .map(|(mut row, invalid)| {
            let t0 = Instant::now();
            row.result = match (invalid, &row.scenario) {
                (Some(r), _) => r,
                (None, Some(s)) => run_one(s, &runs_dir, args.trajectories),
                (None, None) => RunResult::Error("no scenario".into()),
            };
            row.run_s = t0.elapsed().as_secs_f64();
            if row.collisions() > 0 || !row.violations().is_empty() {
                let n = collided.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                bar.set_message(format!("{n} scenarios unsafe"));
            }
            bar.inc(1);
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if !terminal && (n.is_multiple_of(step) || n == total) && total >= 20 {
                eprintln!(
                    "sweep: {n}/{total} scenarios, {:.0} s",
                    start.elapsed().as_secs_f64()
                );
            }
            row
        })
        .collect();
    bar.finish_and_clear();

    let table_path = dir.join("table.csv");
    let table = table_csv(&rows)
        .map_err(|e| CliError::Internal(format!("{}: {e}", table_path.display())))?;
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
        let mut table = table_writer(Vec::new());
        let record = ["plain", "a, b", "say \"hi\"", "two\nlines", "cr\r", ""];
        table.write_record(record).expect("writes");
        table
            .write_record(["x", "y", "", "", "", "z"])
            .expect("writes");
        let text = String::from_utf8(table.into_inner().expect("flushes")).expect("UTF-8");
        assert_eq!(
            text,
            "plain,\"a, b\",\"say \"\"hi\"\"\",\"two\nlines\",\"cr\r\",\nx,y,,,,z\n"
        );
        let mut strict = table_writer(Vec::new());
        strict.write_record(["a", "b"]).expect("writes");
        assert!(
            strict.write_record(["short"]).is_err(),
            "a record shorter than the first is refused"
        );
    }

    #[test]
    fn a_scenario_that_did_not_run_has_a_field_per_column() {
        for result in [
            RunResult::Invalid("bad, file".into()),
            RunResult::Error("panicked".into()),
        ] {
            let row = Row {
                name: "s".into(),
                file: PathBuf::from("scenarios/s.toml"),
                kinds: Vec::new(),
                targets: Vec::new(),
                scenario: None,
                result,
                seed: 42,
                drones: 3,
                plant: SweepPlant::ControlOriented,
                run_s: 0.5,
            };
            let f = csv_fields(&row);
            assert_eq!(f.len(), HEADER.len());
            let col = |name: &str| {
                let i = HEADER.iter().position(|h| *h == name).expect("a column");
                f[i].as_str()
            };
            assert_eq!((col("seed"), col("drones")), ("42", "3"));
            assert_eq!(col("run_s"), "0.500");
            let text = String::from_utf8(table_csv(&[row]).expect("writes")).expect("UTF-8");
            assert_eq!(text.lines().count(), 2);
        }
    }

    #[test]
    fn messages_group_without_their_numbers() {
        assert_eq!(
            generalise("target (31.5, -2e3) is inside obstacle 4"),
            "target (#, -#) is inside obstacle #"
        );
    }
}
