//! The mission supervisor: phases, the path and its goal indices (3.34-3.36), the obstacle
//! check (3.37-3.42), replanning and the follow/backtrack strategies (3.5), termination.
//!
//! The supervisor never calls the planner itself: it asks through a callback
//! (`&mut dyn FnMut(&PlanQuery) -> PlanAnswer`), which the in-process loop answers by calling
//! the planner directly and the process graph by a request to the planner process.

use crate::Vec2;
use crate::geometry::Ellipse;
use crate::geometry::point_in_triangle;
use crate::map::{Chain, MAX_MAPPED, MapConfig, SeenMap, ellipse_row};
use crate::model::DroneState;
use crate::path::{Path, initial_indices};
use crate::scenario::{OnUnknown, OnUnreachable, Params};
use crate::steer::{Disc, SteerConfig, SteerGrid, clear_of_discs};
use crate::strategy::{self, Move, Strategy};
use serde::{Deserialize, Serialize};

/// A request to the planner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanQuery {
    /// Current drone positions, leader first.
    pub current: Vec<Vec2>,
    /// Leader target.
    pub target: Vec2,
    /// `false`: the first offline problem (every drone free, 3.3); `true`: replanning with the
    /// fewest free drones (3.53).
    pub replan: bool,
    /// Obstacles the LiDARs have mapped ([`crate::map`]), as `[cx, cy, a, b, angle]`, for the
    /// planner to avoid besides the known ones (`on_unknown = "replan"`; empty otherwise).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub mapped: Vec<[f64; 5]>,
}

/// The planner's answer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanAnswer {
    /// An admissible configuration with the leader on the target was found.
    pub solved: bool,
    /// The configuration C*, leader first (meaningful when `solved`).
    pub configuration: Vec<Vec2>,
    /// Free drones NF of the solution.
    pub free: usize,
    /// Why it failed, when it did.
    pub message: String,
}

/// How a run ends (design 3.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Every target reached.
    Completed,
    /// The obstacle check stopped the chain before an insurmountable obstacle.
    Blocked,
    /// The planner found no admissible configuration for a target.
    Infeasible,
    /// The tick limit was reached.
    Timeout,
    /// Stopped from outside.
    Aborted,
}

impl Outcome {
    /// The lowercase name used in the summary.
    pub fn name(&self) -> &'static str {
        match self {
            Outcome::Completed => "completed",
            Outcome::Blocked => "blocked",
            Outcome::Infeasible => "infeasible",
            Outcome::Timeout => "timeout",
            Outcome::Aborted => "aborted",
        }
    }
}

/// What the chain is doing on a tick (the directive's and `ticks.jsonl`'s `phase`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Waiting for the planner's C*.
    #[default]
    Planning,
    /// The first target's path following (3.34-3.36).
    PathFollow,
    /// Following towards a later target (a follow strategy, or a sequence of moves).
    Follow,
    /// A backtrack strategy reeling the chain in (3.65-3.70).
    Backtrack,
    /// Stopped: the obstacle check fired (`on_unknown = "stop"`) or the chain stalled.
    Blocked,
    /// The mission has ended.
    Done,
    /// No directive of the tick reached a recorder of the process graph (written `""`).
    #[serde(rename = "")]
    Missing,
}

impl Phase {
    /// Every phase, in declaration order.
    pub const ALL: [Phase; 7] = [
        Phase::Planning,
        Phase::PathFollow,
        Phase::Follow,
        Phase::Backtrack,
        Phase::Blocked,
        Phase::Done,
        Phase::Missing,
    ];

    /// The name written in directives and `ticks.jsonl`.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Planning => "planning",
            Phase::PathFollow => "path_follow",
            Phase::Follow => "follow",
            Phase::Backtrack => "backtrack",
            Phase::Blocked => "blocked",
            Phase::Done => "done",
            Phase::Missing => "",
        }
    }

    /// The phase of a name ([`Phase::name`]); `None` for any other text.
    pub fn from_name(name: &str) -> Option<Phase> {
        Phase::ALL.into_iter().find(|p| p.name() == name)
    }
}

impl std::fmt::Display for Phase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How a backtrack ended (the summary's `backtrack_exit`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BacktrackExit {
    /// The leader came within `backtrack_exit_distance` of the end of its backtrack path
    /// (figure 3.25).
    Distance,
    /// An exit triangle held no reading (table 3.4).
    Triangle,
    /// The chain stood still for `stall_ticks` (ours).
    Stall,
}

impl BacktrackExit {
    /// The name written in the summary.
    pub fn name(self) -> &'static str {
        match self {
            BacktrackExit::Distance => "distance",
            BacktrackExit::Triangle => "triangle",
            BacktrackExit::Stall => "stall",
        }
    }
}

/// One phase of the summary (design 3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhaseRecord {
    /// Leader target of the phase.
    pub target: [f64; 2],
    /// Free drones NF.
    pub free_drones: usize,
    /// Strategy name (`path_follow`, `direct_follow_N`, `backtrack_N`, `d2t2-d1t1`, ...).
    pub strategy: String,
    /// Whether every drone reached its C*.
    pub reached: bool,
    /// Tick at which the phase ended (or the run stopped).
    pub end_tick: u64,
    /// The configuration C*, leader first.
    pub configuration: Vec<[f64; 2]>,
    /// Tick at which the phase started.
    pub start_tick: u64,
    /// Tick at which a backtrack ended and its second path following started, if any.
    pub backtrack_exit_tick: Option<u64>,
    /// How the backtrack ended: `distance`, `triangle` or `stall`.
    pub backtrack_exit: Option<BacktrackExit>,
    /// Free-text note (why a phase failed).
    pub note: String,
    /// The mapped obstacles the planner avoided when it planned this phase, as `[cx, cy, a, b,
    /// angle]` (`on_unknown = "replan"`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub mapped: Vec<[f64; 5]>,
    /// Index of the phase's target in `[mission] targets` (a target may take several phases:
    /// one per replan).
    #[serde(default)]
    pub target_index: usize,
    /// How the phase's target ended, on the target's last phase: `completed` when reached,
    /// `blocked` or `infeasible` when the mission gave it up (`on_unreachable`), `timeout` or
    /// `aborted` when the run stopped during it. Absent on a phase a replan followed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outcome: Option<Outcome>,
}

/// What the supervisor observes at tick k.
#[derive(Clone, Copy, Debug)]
pub struct Observation<'a> {
    /// Tick index.
    pub tick: u64,
    /// Drone states, leader first.
    pub states: &'a [DroneState],
    /// Every LiDAR reading of tick k that hit something (not at max range), all sensors:
    /// the matrix L_n of (3.38).
    pub hits: &'a [Vec2],
}

/// The supervisor's directive for tick k.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Directive {
    /// Goal x_g of every drone.
    pub goals: Vec<Vec2>,
    /// Current C* (targets), for the free-space shrink rule; `None` before the first plan.
    pub targets: Option<Vec<Vec2>>,
    /// What the chain is doing.
    pub phase: Phase,
    /// Strategy of the current phase.
    pub strategy: String,
    /// Set once the mission has ended.
    pub outcome: Option<Outcome>,
    /// The mapped obstacles the planner was given on this tick (`[cx, cy, a, b, angle]`;
    /// empty unless a plan with the map was made on this tick).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub mapped: Vec<[f64; 5]>,
}

/// Static configuration.
#[derive(Clone, Debug, Default)]
pub struct SupervisorConfig {
    /// Parameters in force.
    pub params: Params,
    /// Ground-station position P0.
    pub ground_station: Vec2,
    /// Leader targets in order.
    pub targets: Vec<Vec2>,
    /// Tick limit.
    pub max_ticks: u64,
    /// What the chain does when the obstacle check fires (`[mission] on_unknown`).
    pub on_unknown: OnUnknown,
    /// Replans for one target before the run ends blocked (`[mission] max_replans`).
    pub max_replans: u32,
    /// What the mission does after a target it cannot reach (`[mission] on_unreachable`).
    pub on_unreachable: OnUnreachable,
    /// How the map of what the LiDARs have seen is built (used with `OnUnknown::Replan`).
    pub map: MapConfig,
    /// The known obstacles, whose readings the map leaves out.
    pub known: Vec<Ellipse>,
}

impl SupervisorConfig {
    /// The supervisor configuration of a scenario.
    pub fn from_scenario(s: &crate::scenario::Scenario) -> Self {
        Self {
            params: s.params.clone(),
            ground_station: s.ground_station,
            targets: s.targets.clone(),
            max_ticks: s.max_ticks,
            on_unknown: s.on_unknown,
            max_replans: s.max_replans,
            on_unreachable: s.on_unreachable,
            map: MapConfig::from_scenario(s),
            known: s.known_obstacles(),
        }
    }
}

/// Path following towards C* (the first phase, a second path following after a backtrack,
/// and the moves of the follow strategies).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Following {
    path: Path,
    /// Goal index t_i of every drone.
    t: Vec<usize>,
    /// Sample index of every drone's own target (its cap).
    caps: Vec<usize>,
    /// Drones that move (the others hold their position).
    moving: Vec<bool>,
    /// While gathering onto the first goals, the positions the drones hold until every drone
    /// ahead of them (towards the leader) has reached its goal; `None` once gathered.
    gather: Option<Vec<Vec2>>,
    /// The goals of the previous tick.
    last_goals: Option<Vec<Vec2>>,
    /// Consecutive ticks the chain has stood still short of unchanged goals.
    stall: usize,
    /// Stalls of this phase (`stall_ticks` at rest each) after which the goals advanced.
    #[serde(default)]
    stalls: usize,
}

/// Stalls of one path following after which a supervisor with a map (`on_unknown =
/// "replan"`) replans from where the chain stands, as after a fired obstacle check (ours).
pub const STALLS_BEFORE_REPLAN: usize = 3;

#[derive(Clone, Debug, Serialize, Deserialize)]
enum Stage {
    /// Waiting to plan for the target `mission_index`.
    Plan,
    /// Path following to C* with the drones in `Following.moving`.
    Follow(Following),
    /// A sequence strategy: each move in order, the next starting when the previous drone
    /// has reached its target.
    Sequence {
        order: Vec<usize>,
        current: usize,
        /// Consecutive ticks the chain has stood at rest short of the moving drones' targets.
        #[serde(default)]
        stall: usize,
    },
    /// Backtrack towards drone NF+1 (or the GS) along `path` (3.65-3.66): goal indices `t`,
    /// each capped at `caps` so a drone stops one goal spacing short of the one ahead of it.
    Backtrack {
        path: Path,
        t: Vec<usize>,
        caps: Vec<usize>,
        free: usize,
        advanced: bool,
        /// Consecutive ticks the chain has stood still short of unchanged goals.
        #[serde(default)]
        stall: usize,
    },
    /// The obstacle check fired (or, with a map, the path following stalled for good: `stalled`):
    /// hold `goals` until at rest.
    Blocked {
        goals: Vec<Vec2>,
        #[serde(default)]
        stalled: bool,
    },
    /// Every drone holds; the mission is over.
    Done,
}

/// The supervisor stage.
///
/// Its mission state (everything but the configuration) serialises, so a supervisor process
/// that is restarted resumes where the last one stopped ([`Supervisor::checkpoint`],
/// [`Supervisor::restore`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Supervisor {
    #[serde(skip)]
    cfg: SupervisorConfig,
    mission_index: usize,
    stage: Stage,
    strategy: Strategy,
    config_star: Option<Vec<Vec2>>,
    /// Positions held by drones that do not move in the current phase.
    held: Vec<Vec2>,
    phases: Vec<PhaseRecord>,
    outcome: Option<Outcome>,
    last_goals: Vec<Vec2>,
    /// The answer to the first problem, solved before tick 0 ([`Supervisor::offline_query`]).
    #[serde(default)]
    offline: Option<PlanAnswer>,
    /// What the LiDARs have seen (`OnUnknown::Replan`); in the checkpoint as its readings.
    #[serde(skip)]
    map: Option<SeenMap>,
    /// Replans for the current target after the obstacle check fired.
    #[serde(default)]
    replans: u32,
    /// The next plan is a replan of the current target after the obstacle check fired.
    #[serde(default)]
    replanning: bool,
    /// Replans over the run.
    #[serde(default)]
    replans_total: u32,
    /// The mapped obstacles given to the planner on the current tick.
    #[serde(skip)]
    tick_mapped: Vec<[f64; 5]>,
    /// The outcome of the first target the mission gave up (`on_unreachable = "next"`): the
    /// run's outcome once the last target is done.
    #[serde(default)]
    given_up: Option<Outcome>,
    /// The progress watch of the current phase ([`Supervisor::watch`]).
    #[serde(default)]
    watch: Watch,
    /// A plan asked for and not answered yet ([`Supervisor::step_async`]).
    #[serde(default)]
    pending: Option<Pending>,
}

/// A query to the planner whose answer is not in yet, the positions the chain holds meanwhile,
/// and the first answer when the second query (without the map) is the one waited for.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Pending {
    query: PlanQuery,
    hold: Vec<Vec2>,
    answer: Option<PlanAnswer>,
}

/// The progress of one phase (with a map): the least sum of the drones' distances to C* and
/// the largest sum of their goal indices so far, and the tick either last improved.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Watch {
    phase: usize,
    nearest: f64,
    furthest: usize,
    since: u64,
}

/// Ticks a phase may go on without progress (the chain no nearer C*, by [`WATCH_GAIN`] m in
/// all, and its goals no further along the path) before a supervisor with a map treats it as
/// stalled and replans (ours: a chain that dithers at a polygon edge, never at rest, would
/// otherwise wait for the tick limit).
pub const WATCH_TICKS: u64 = 80;

/// m, the gain in the summed distance to C* that counts as progress.
pub const WATCH_GAIN: f64 = 0.1;

impl Supervisor {
    /// A supervisor for a mission; nothing is planned until the first step.
    pub fn new(cfg: SupervisorConfig) -> Self {
        Self {
            cfg,
            mission_index: 0,
            stage: Stage::Plan,
            strategy: Strategy::PathFollow,
            config_star: None,
            held: Vec::new(),
            phases: Vec::new(),
            outcome: None,
            last_goals: Vec::new(),
            offline: None,
            map: None,
            replans: 0,
            replanning: false,
            replans_total: 0,
            tick_mapped: Vec::new(),
            given_up: None,
            watch: Watch::default(),
            pending: None,
        }
        .with_map()
    }

    /// Gives a supervisor that replans around what it has seen its (empty) map.
    fn with_map(mut self) -> Self {
        if self.cfg.on_unknown == OnUnknown::Replan && self.map.is_none() {
            self.map = Some(SeenMap::new(self.cfg.map.clone(), self.cfg.known.clone()));
        }
        self
    }

    /// The map of what the LiDARs have seen (`on_unknown = "replan"`).
    pub fn map(&self) -> Option<&SeenMap> {
        self.map.as_ref()
    }

    /// The map for `summary.json` (`None` with `on_unknown = "stop"`).
    pub fn map_summary(&self) -> Option<crate::map::MapSummary> {
        self.map.as_ref().map(|m| crate::map::MapSummary {
            readings: m.len(),
            cells: m.cells(),
            replans: self.replans_total,
        })
    }

    /// The first problem (3.3, every drone free), to solve offline, before tick 0, from the
    /// chain's initial configuration `initial`: `Some` until the mission has started or the
    /// answer is in. The answer goes to [`Supervisor::set_offline`]; tick 0 then uses it and
    /// does not call the planner, so the control loop never waits for the offline planner.
    pub fn offline_query(&self, initial: &[Vec2]) -> Option<PlanQuery> {
        let target = *self.cfg.targets.first()?;
        let fresh = matches!(self.stage, Stage::Plan)
            && self.mission_index == 0
            && self.phases.is_empty()
            && self.offline.is_none();
        fresh.then(|| PlanQuery {
            current: initial.to_vec(),
            target,
            replan: self.map.is_some(),
            mapped: Vec::new(),
        })
    }

    /// The planner's answer to [`Supervisor::offline_query`].
    pub fn set_offline(&mut self, answer: PlanAnswer) {
        self.offline = Some(answer);
    }

    /// The mission state as JSON (numbers round-trip exactly), the map as its readings.
    pub fn checkpoint(&self) -> String {
        let Ok(mut v) = serde_json::to_value(self) else {
            return String::new();
        };
        if let (Some(map), Some(obj)) = (&self.map, v.as_object_mut()) {
            let seen: Vec<[f64; 2]> = map.points().map(|p| [p.x, p.y]).collect();
            obj.insert("seen".into(), serde_json::json!(seen));
        }
        v.to_string()
    }

    /// A supervisor for `cfg` in the mission state of a [`Supervisor::checkpoint`].
    pub fn restore(cfg: SupervisorConfig, checkpoint: &str) -> Result<Self, String> {
        let err = |e: serde_json::Error| format!("supervisor checkpoint: {e}");
        let mut v: serde_json::Value = serde_json::from_str(checkpoint).map_err(err)?;
        let seen: Vec<[f64; 2]> = match v.as_object_mut().and_then(|o| o.remove("seen")) {
            Some(s) => serde_json::from_value(s).map_err(err)?,
            None => Vec::new(),
        };
        let mut s: Supervisor = serde_json::from_value(v).map_err(err)?;
        s.cfg = cfg;
        let mut s = s.with_map();
        if let Some(map) = &mut s.map {
            let pts: Vec<Vec2> = seen.iter().map(|p| Vec2::new(p[0], p[1])).collect();
            map.add(&pts);
        }
        Ok(s)
    }

    /// The phases so far.
    pub fn phases(&self) -> &[PhaseRecord] {
        &self.phases
    }

    /// The outcome, once the mission has ended.
    pub fn outcome(&self) -> Option<Outcome> {
        self.outcome
    }

    /// Ends the mission from outside (tick limit, abort) and closes the open phase.
    pub fn stop(&mut self, outcome: Outcome, tick: u64) {
        if self.outcome.is_none() {
            self.close_phase(tick, false, outcome.name());
            self.end_target(outcome);
            self.outcome = Some(outcome);
            self.stage = Stage::Done;
        }
    }

    /// One tick, the planner answering at once (in process, and the process graph in
    /// lockstep).
    pub fn step(
        &mut self,
        obs: &Observation<'_>,
        planner: &mut dyn FnMut(&PlanQuery) -> PlanAnswer,
    ) -> Directive {
        self.step_async(obs, &mut |q: &PlanQuery| Some(planner(q)))
    }

    /// One tick with a planner that may not have answered yet (the process graph in real
    /// time): `planner` returns `None` while the answer to the query is not in; the chain then
    /// holds where it stood when the query was made, the phase stays `planning`, and the same
    /// query is asked again on the next tick (a query never changes while it waits: the map
    /// it carries is the map of the tick it was made on).
    pub fn step_async(
        &mut self,
        obs: &Observation<'_>,
        planner: &mut dyn FnMut(&PlanQuery) -> Option<PlanAnswer>,
    ) -> Directive {
        let positions: Vec<Vec2> = obs.states.iter().map(|s| s.p).collect();
        if let Some(map) = &mut self.map {
            map.add(obs.hits);
        }
        if self.last_goals.len() != positions.len() {
            self.last_goals = positions.clone();
        }
        if self.outcome.is_none() && obs.tick >= self.cfg.max_ticks {
            self.stop(Outcome::Timeout, obs.tick);
        }
        // A stage may hand over to another within the same tick (plan -> follow, ...); the loop
        // is bounded because every hand-over moves forward in the mission.
        self.watch(obs.tick, &positions);
        let mut goals = None;
        for _ in 0..8 {
            match self.advance(obs, &positions, planner) {
                Some(g) => {
                    goals = Some(g);
                    break;
                }
                None => continue,
            }
        }
        let goals = goals.unwrap_or_else(|| self.last_goals.clone());
        self.last_goals = goals.clone();
        Directive {
            goals: self.steer(&positions, goals),
            targets: self.config_star.clone(),
            phase: self.phase(),
            strategy: self.strategy.name(),
            outcome: self.outcome,
            mapped: std::mem::take(&mut self.tick_mapped),
        }
    }

    /// With a map (`on_unknown = "replan"`), the goals the MPC is given: drone Nd, when its
    /// straight line to its goal runs through the `d_min` disc it keeps round the GS, heads for
    /// a via-point round the disc (and round the known and seen obstacles) instead
    /// ([`crate::steer`]). The supervisor's own logic keeps the goals themselves.
    fn steer(&self, pos: &[Vec2], goals: Vec<Vec2>) -> Vec<Vec2> {
        let Some(map) = &self.map else {
            return goals;
        };
        if !matches!(
            self.stage,
            Stage::Follow(_) | Stage::Sequence { .. } | Stage::Backtrack { .. }
        ) || goals.len() != pos.len()
            || pos.is_empty()
        {
            return goals;
        }
        let p = &self.cfg.params;
        let last = pos.len() - 1;
        // Drone Nd keeps d_min from the GS, its tether's other end: the one disc that pins a
        // drone (the others keep two vehicle radii from the GS, and the MPC slides a drone
        // round another; discs round the drones held while the chain gathers sent drones the
        // long way round them, measured on thesis-unknown-occluding: 186 -> 206 ticks).
        let gs = self.cfg.ground_station;
        let disc: [Disc; 1] = [(gs, p.d_min + GOAL_SEPARATION)];
        let (from, goal) = (pos[last], goals[last]);
        if (goal - from).norm() < p.goal_tolerance || clear_of_discs(from, goal, &disc) {
            return goals;
        }
        let mut focus = pos.to_vec();
        focus.extend_from_slice(&goals);
        focus.push(gs);
        let grid = SteerGrid::build(
            &SteerConfig::from_params(p),
            &focus,
            &self.cfg.known,
            map.points(),
        );
        let mut steered = goals;
        steered[last] = grid.via(from, goal, &disc);
        steered
    }

    /// With a map, a path following, a sequence or a backtrack that has made no progress for
    /// [`WATCH_TICKS`] ticks is stalled: the chain holds where it is and replans (or the target
    /// is given up after `max_replans`), as when it stands at rest short of its goals.
    fn watch(&mut self, tick: u64, pos: &[Vec2]) {
        if self.map.is_none() {
            return;
        }
        let Some(cstar) = self.config_star.as_ref().filter(|c| c.len() == pos.len()) else {
            return;
        };
        let to_cstar: f64 = pos.iter().zip(cstar).map(|(a, b)| (a - b).norm()).sum();
        // A backtrack moves away from C* on purpose: its progress is its goal indices alone.
        let (nearest, furthest) = match &self.stage {
            Stage::Follow(f) => (to_cstar, f.t.iter().sum()),
            Stage::Sequence { .. } => (to_cstar, 0),
            Stage::Backtrack { t, .. } => (f64::MAX, t.iter().sum()),
            _ => return,
        };
        let w = &mut self.watch;
        if w.phase != self.phases.len() {
            *w = Watch {
                phase: self.phases.len(),
                nearest,
                furthest,
                since: tick,
            };
            return;
        }
        if nearest < w.nearest - WATCH_GAIN || furthest > w.furthest {
            w.nearest = w.nearest.min(nearest);
            w.furthest = w.furthest.max(furthest);
            w.since = tick;
        } else if tick.saturating_sub(w.since) >= WATCH_TICKS {
            self.stage = Stage::Blocked {
                goals: pos.to_vec(),
                stalled: true,
            };
        }
    }

    fn phase(&self) -> Phase {
        match &self.stage {
            Stage::Plan => Phase::Planning,
            Stage::Follow(_) if self.mission_index == 0 => Phase::PathFollow,
            Stage::Follow(_) | Stage::Sequence { .. } => Phase::Follow,
            Stage::Backtrack { .. } => Phase::Backtrack,
            Stage::Blocked { .. } => Phase::Blocked,
            Stage::Done => Phase::Done,
        }
    }

    /// Runs the current stage; `None` means "the stage changed, run again".
    fn advance(
        &mut self,
        obs: &Observation<'_>,
        pos: &[Vec2],
        planner: &mut dyn FnMut(&PlanQuery) -> Option<PlanAnswer>,
    ) -> Option<Vec<Vec2>> {
        let p = self.cfg.params.clone();
        let nd = pos.len();
        match &mut self.stage {
            Stage::Done => Some(self.last_goals.clone()),
            Stage::Blocked { goals, stalled } => {
                let goals = goals.clone();
                let why = if *stalled {
                    "stalled short of its goals"
                } else {
                    "blocked by an obstacle on the path"
                };
                if at_rest(obs.states, p.rest_speed) {
                    let replan = self.map.is_some() && self.replans < self.cfg.max_replans;
                    if replan {
                        // Beyond the thesis: plan again for the same target, around what the
                        // LiDARs have seen, from the chain at rest.
                        self.replans += 1;
                        self.replans_total += 1;
                        let note = format!(
                            "{why}: replan {} of {} around the map",
                            self.replans, self.cfg.max_replans
                        );
                        self.close_phase(obs.tick, false, &note);
                        self.replanning = true;
                        self.stage = Stage::Plan;
                        return None;
                    }
                    let note = if self.map.is_some() {
                        format!(
                            "{why} after {} replans ([mission] max_replans)",
                            self.replans
                        )
                    } else {
                        "blocked by an obstacle on the path".to_string()
                    };
                    self.close_phase(obs.tick, false, &note);
                    self.give_up(Outcome::Blocked, pos);
                    // The mission goes on to the next target (run again) unless it has ended.
                    self.outcome?;
                }
                Some(goals)
            }
            Stage::Plan => self.advance_plan(obs, pos, planner, &p),
            Stage::Follow(f) => {
                let cstar = self.config_star.clone().unwrap_or_else(|| pos.to_vec());
                // Gathering: from the leader inward, a drone heads for its goal only once every
                // moving drone ahead of it has reached its own (judged on the previous tick's
                // goals), so that no two drones converge onto the path at once and push each
                // other past their goals: in the plane two tethered drones cannot swap order.
                // A drone holds only while the goal of the drone ahead stays within tether reach
                // of its held position: otherwise the leader could never get there.
                let reach = p.tether_max - GATHER_TETHER_MARGIN;
                let holding: Vec<bool> = match (&f.gather, &f.last_goals) {
                    (Some(hold_at), Some(last)) => {
                        let mut ahead_settled = true;
                        (0..nd)
                            .map(|i| {
                                let within = i == 0 || (last[i - 1] - hold_at[i]).norm() < reach;
                                let hold = f.moving[i] && !ahead_settled && within;
                                if f.moving[i] {
                                    ahead_settled &= (pos[i] - last[i]).norm() < p.goal_tolerance;
                                }
                                hold
                            })
                            .collect()
                    }
                    (Some(_), None) => (0..nd).map(|i| i > 0 && f.moving[i]).collect(),
                    (None, _) => vec![false; nd],
                };
                let mut goals = vec![Vec2::zeros(); nd];
                // From the anchor end forward, so each goal can keep clear of the final goal
                // of the drone behind it.
                for i in (0..nd).rev() {
                    goals[i] = if !f.moving[i] {
                        self.held[i]
                    } else if holding[i] {
                        f.gather.as_ref().map_or(pos[i], |h| h[i])
                    } else if f.t[i] >= f.caps[i] || (pos[i] - cstar[i]).norm() < p.near_target {
                        cstar[i]
                    } else {
                        // Clear of the goal of every drone behind (the MPC keeps every pair
                        // d_min apart, not only neighbours), or of the GS for drone Nd.
                        let behind: Vec<Vec2> = if i + 1 < nd {
                            goals[i + 1..].to_vec()
                        } else {
                            vec![self.cfg.ground_station]
                        };
                        separate_all(
                            &f.path,
                            &mut f.t[i],
                            f.caps[i],
                            &behind,
                            p.d_min + GOAL_SEPARATION,
                        );
                        if f.t[i] >= f.caps[i] {
                            cstar[i]
                        } else {
                            f.path.at(f.t[i])
                        }
                    };
                }
                let on_goals = (0..nd).all(|i| (pos[i] - goals[i]).norm() < p.goal_tolerance);
                // A stall: every drone at rest, some drone short of its goal, the goals as they
                // were. A drone that waits at a polygon edge, short of a goal outside the
                // polygon, waits for good: the goals only advance once every drone is on its
                // goal. After `stall_ticks` the goals advance as if reached (or the gathering
                // ends), so the chain moves on along the path, whose later samples may lie in
                // the polygons the new positions give.
                let unchanged = f.last_goals.as_ref().is_some_and(|g| *g == goals);
                let at_caps = (0..nd).all(|i| !f.moving[i] || f.t[i] >= f.caps[i]);
                // With a map, a chain at rest on its final goals but not on C* (within
                // `goal_tolerance`, not `target_tolerance`: a tether held off an obstacle seen
                // near C*) stalls too, so it is replanned around what was seen.
                let short = self.map.is_some()
                    && on_goals
                    && at_caps
                    && !reached(pos, &cstar, obs.states, &p);
                if unchanged && (!on_goals || short) && at_rest(obs.states, p.rest_speed) {
                    f.stall += 1;
                } else {
                    f.stall = 0;
                }
                let stalled = p.stall_ticks > 0 && f.stall >= p.stall_ticks;
                if stalled {
                    f.stall = 0;
                }
                // With a map, a path following that stalls for good (its goals at their caps, or
                // stalled `STALLS_BEFORE_REPLAN` times) is replanned from where the chain stands,
                // as after a fired obstacle check: the goal it waits for lies where its polygons
                // never reach (behind an obstacle, seen or not).
                if stalled && self.map.is_some() && f.gather.is_none() {
                    f.stalls += 1;
                    if at_caps || f.stalls >= STALLS_BEFORE_REPLAN {
                        self.stage = Stage::Blocked {
                            goals: pos.to_vec(),
                            stalled: true,
                        };
                        return None;
                    }
                }
                if f.gather.is_some() && ((!holding.iter().any(|&h| h) && on_goals) || stalled) {
                    f.gather = None;
                } else if f.gather.is_none() && stalled {
                    for i in 0..nd {
                        f.t[i] = (f.t[i] + p.v_follow).min(f.caps[i]);
                    }
                }
                f.last_goals = Some(goals.clone());
                if obstacle_check(pos, &goals, self.cfg.ground_station, obs.hits, &p) {
                    self.stage = Stage::Blocked {
                        goals: pos.to_vec(),
                        stalled: false,
                    };
                    return None;
                }
                if f.gather.is_none()
                    && (0..nd).all(|i| (pos[i] - goals[i]).norm() < p.goal_tolerance)
                {
                    for i in 0..nd {
                        f.t[i] = (f.t[i] + p.v_follow).min(f.caps[i]);
                    }
                }
                if reached(pos, &cstar, obs.states, &p) {
                    self.finish_phase(obs.tick);
                    return None;
                }
                Some(goals)
            }
            Stage::Sequence {
                order,
                current,
                stall,
            } => {
                let cstar = self.config_star.clone().unwrap_or_else(|| pos.to_vec());
                let mut goals = self.held.clone();
                // With a map, a move that stands at rest short of its targets for
                // `STALLS_BEFORE_REPLAN` stalls is replanned from where the chain stands.
                if at_rest(obs.states, p.rest_speed) && !reached(pos, &cstar, obs.states, &p) {
                    *stall += 1;
                } else {
                    *stall = 0;
                }
                if self.map.is_some()
                    && p.stall_ticks > 0
                    && *stall >= p.stall_ticks * STALLS_BEFORE_REPLAN
                {
                    self.stage = Stage::Blocked {
                        goals: pos.to_vec(),
                        stalled: true,
                    };
                    return None;
                }
                if *current == usize::MAX {
                    // Direct follow: every free drone at once.
                    for &d in order.iter() {
                        goals[d] = cstar[d];
                    }
                    if obstacle_check(pos, &goals, self.cfg.ground_station, obs.hits, &p) {
                        self.stage = Stage::Blocked {
                            goals: pos.to_vec(),
                            stalled: false,
                        };
                        return None;
                    }
                    if reached(pos, &cstar, obs.states, &p) {
                        self.finish_phase(obs.tick);
                        return None;
                    }
                    return Some(goals);
                }
                // Drones earlier in the order hold their targets; the current one moves.
                for &d in order.iter().take(*current + 1) {
                    goals[d] = cstar[d];
                }
                if obstacle_check(pos, &goals, self.cfg.ground_station, obs.hits, &p) {
                    self.stage = Stage::Blocked {
                        goals: pos.to_vec(),
                        stalled: false,
                    };
                    return None;
                }
                let d = order[*current];
                if (pos[d] - cstar[d]).norm() < p.target_tolerance
                    && obs.states[d].v.amax() < p.rest_speed
                {
                    self.held[d] = cstar[d];
                    *current += 1;
                    if *current >= order.len() {
                        self.finish_phase(obs.tick);
                        return None;
                    }
                }
                Some(goals)
            }
            Stage::Backtrack {
                path,
                t,
                caps,
                free,
                advanced,
                stall,
            } => {
                let cstar = self.config_star.clone().unwrap_or_else(|| pos.to_vec());
                let free = (*free).min(nd);
                // Goals: drones 1..free walk back along the path; the others hold.
                let mut goals = self.held.clone();
                for i in 0..free {
                    if i > 0 {
                        separate_all(
                            path,
                            &mut t[i],
                            caps[i],
                            &goals[..i],
                            p.d_min + GOAL_SEPARATION,
                        );
                    }
                    goals[i] = path.at(t[i]);
                }
                // Exit by distance (figure 3.25, generalised from backtrack_1's |P1 - P2| < eps):
                // the chain has reeled in, the leader within eps of the end of its backtrack path
                // (one goal spacing per drone short of the anchor), so the second path following
                // starts, as the first one does, with the chain gathered at the anchor.
                let leader_end = path.at(caps[0]);
                let by_distance = (t[0] >= caps[0]
                    && (pos[0] - leader_end).norm() < p.backtrack_exit_distance)
                    || ((0..free).all(|i| t[i] >= caps[i]) && at_rest(obs.states, p.rest_speed));
                // Exit by triangle (figure 3.26), once the chain has moved back and the leader is
                // near the point where the second path following resumes.
                let resume = following(&self.cfg, pos, &cstar, free, None);
                let by_triangle = if *advanced && free >= 2 {
                    strategy::exit_triangle(pos, &cstar, free, obs.hits).filter(|&j| {
                        let f = following(&self.cfg, pos, &cstar, free, Some(j));
                        (pos[0] - f.path.at(f.t[0])).norm() < p.backtrack_resume_distance
                    })
                } else {
                    None
                };
                // Exit by stall (ours): every drone at rest, some free drone short of its goal,
                // for `stall_ticks`. On a folded backtrack path (the chain bent back on itself)
                // goals one arc spacing apart can lie closer than d_min: the MPC holds the two
                // drones d_min apart and neither reaches its goal, so the goals never advance.
                // The chain has then reeled in as far as it can and the second path following
                // starts from where it stands.
                let on_goals = (0..free).all(|i| (pos[i] - goals[i]).norm() < p.goal_tolerance);
                if !on_goals && at_rest(obs.states, p.rest_speed) {
                    *stall += 1;
                } else {
                    *stall = 0;
                }
                let by_stall = p.stall_ticks > 0 && *stall >= p.stall_ticks;
                if by_triangle.is_some() || by_distance || by_stall {
                    let how = if by_triangle.is_some() {
                        BacktrackExit::Triangle
                    } else if by_distance {
                        BacktrackExit::Distance
                    } else {
                        BacktrackExit::Stall
                    };
                    if let Some(rec) = self.phases.last_mut() {
                        rec.backtrack_exit_tick = Some(obs.tick);
                        rec.backtrack_exit = Some(how);
                    }
                    // Second path following (3.68-3.70) of the free drones from the anchor; the
                    // held drones keep their targets (C*_i = P_i).
                    self.held = pos.to_vec();
                    self.held[free..].copy_from_slice(&cstar[free..]);
                    self.stage = Stage::Follow(match by_triangle {
                        Some(j) => following(&self.cfg, pos, &cstar, free, Some(j)),
                        None => resume,
                    });
                    return None;
                }
                if on_goals {
                    for i in 0..free {
                        t[i] = (t[i] + p.v_backtrack).min(caps[i]);
                    }
                    *advanced = true;
                }
                Some(goals)
            }
        }
    }

    /// The `Plan` stage: the next target planned (asynchronously in real time), and the
    /// strategy chosen; `None` when the stage changed.
    fn advance_plan(
        &mut self,
        obs: &Observation<'_>,
        pos: &[Vec2],
        planner: &mut dyn FnMut(&PlanQuery) -> Option<PlanAnswer>,
        p: &Params,
    ) -> Option<Vec<Vec2>> {
        let nd = pos.len();
        let Some(&target) = self.cfg.targets.get(self.mission_index) else {
            self.outcome = Some(self.given_up.unwrap_or(Outcome::Completed));
            self.stage = Stage::Done;
            return Some(pos.to_vec());
        };
        let around = self.replanning;
        // Beyond the thesis, with a map, the first target is planned as every later
        // one (3.53: the fewest free drones from where the chain stands, the strategy
        // by the triangle method) rather than by the first problem (every drone free,
        // path following along Γ from the GS): a chain that starts anywhere moves only
        // the drones it must (issue 18's first approach).
        let first = self.mission_index == 0 && !around;
        let replan = !first || self.map.is_some();
        // The answer solved before tick 0 stands in for the first plan (made from the
        // initial chain, with no map yet).
        let offline = if first { self.offline.take() } else { None };
        // The query is made once; while its answer is not in, it is asked again as it
        // was, and the chain holds where it stood.
        let mut pending = match self.pending.take() {
            Some(w) => w,
            None => {
                let mapped: Vec<[f64; 5]> = match (&self.map, replan) {
                    (Some(map), true) if offline.is_none() => map
                        .obstacles_near(
                            &Chain {
                                drones: pos,
                                ground_station: self.cfg.ground_station,
                            },
                            &[pos[0], target],
                            MAX_MAPPED,
                        )
                        .iter()
                        .map(ellipse_row)
                        .collect(),
                    _ => Vec::new(),
                };
                Pending {
                    query: PlanQuery {
                        current: pos.to_vec(),
                        target,
                        replan,
                        mapped,
                    },
                    hold: pos.to_vec(),
                    answer: offline,
                }
            }
        };
        let Some(answer) = pending.answer.clone().or_else(|| planner(&pending.query)) else {
            return Some(self.wait_for(pending));
        };
        pending.answer = Some(answer.clone());
        let failed = |a: &PlanAnswer| !a.solved || a.configuration.len() != nd;
        // Not admissible around what has been seen: is it without the map (the known
        // obstacles only)? Asked as a second query, answered asynchronously too.
        let without_map = if failed(&answer) && !pending.query.mapped.is_empty() {
            let q = PlanQuery {
                mapped: Vec::new(),
                ..pending.query.clone()
            };
            match planner(&q) {
                Some(a) => Some(a),
                None => return Some(self.wait_for(pending)),
            }
        } else {
            None
        };
        self.replanning = false;
        let mapped = pending.query.mapped;
        let pos = pending.hold.as_slice();
        if !mapped.is_empty() {
            self.tick_mapped = mapped.clone();
        }
        if failed(&answer) {
            // Not admissible around what has been seen but admissible without it (the
            // known map only): the seen obstacles block the target, the run ends
            // `blocked` with the planner's statement. Not even then: beyond reach.
            let in_map = without_map.as_ref().is_some_and(|a| !failed(a));
            let (outcome, note) = if in_map {
                let note = format!(
                    "blocked: no admissible configuration in the map ({} mapped obstacles; {})",
                    mapped.len(),
                    answer.message
                );
                (Outcome::Blocked, note)
            } else {
                (Outcome::Infeasible, answer.message)
            };
            self.phases.push(PhaseRecord {
                target: [target.x, target.y],
                free_drones: answer.free,
                strategy: "none".into(),
                reached: false,
                end_tick: obs.tick,
                configuration: answer.configuration.iter().map(|c| [c.x, c.y]).collect(),
                start_tick: obs.tick,
                backtrack_exit_tick: None,
                backtrack_exit: None,
                note,
                mapped,
                target_index: self.mission_index,
                outcome: None,
            });
            self.give_up(outcome, pos);
            return self.outcome.is_some().then(|| pos.to_vec());
        }
        let cstar = answer.configuration.clone();
        let free = answer.free.clamp(1, nd);
        self.held = pos.to_vec();
        self.config_star = Some(cstar.clone());
        // The triangle method against the map too: a triangle with a reading seen on
        // an earlier tick is not free either.
        let seen: Vec<Vec2> = match &self.map {
            Some(map) => obs.hits.iter().chain(map.points()).copied().collect(),
            None => obs.hits.to_vec(),
        };
        self.strategy = if replan {
            strategy::choose(&strategy::ChoiceInput {
                positions: pos,
                targets: &cstar,
                ground_station: self.cfg.ground_station,
                free,
                hits: &seen,
                tether_max: p.tether_max,
            })
        } else {
            Strategy::PathFollow
        };
        self.phases.push(PhaseRecord {
            target: [target.x, target.y],
            free_drones: free,
            strategy: self.strategy.name(),
            reached: false,
            end_tick: obs.tick,
            configuration: cstar.iter().map(|c| [c.x, c.y]).collect(),
            start_tick: obs.tick,
            backtrack_exit_tick: None,
            backtrack_exit: None,
            note: String::new(),
            mapped,
            target_index: self.mission_index,
            outcome: None,
        });
        self.stage = match self.strategy.clone() {
            Strategy::PathFollow => Stage::Follow(following(&self.cfg, pos, &cstar, free, None)),
            Strategy::DirectFollow(_) => Stage::Sequence {
                order: (0..free).collect(),
                current: usize::MAX,
                stall: 0,
            },
            Strategy::Sequence(moves) => Stage::Sequence {
                order: moves.iter().map(|Move(d)| *d).collect(),
                current: 0,
                stall: 0,
            },
            Strategy::Backtrack(nf) => {
                let nf = nf.clamp(1, nd);
                let path = backtrack_path(
                    &pos[..nf],
                    if nf < nd {
                        pos[nf]
                    } else {
                        self.cfg.ground_station
                    },
                    p.tau,
                );
                // Each free drone starts at its own vertex of the path and the chain reels
                // in along itself: arc spacing is kept, so no tether lengthens, and the
                // path is the current tether line, inside the current polygons. Caps keep
                // one goal spacing between drones at the anchor end.
                let t: Vec<usize> = (0..nf).map(|i| path.vertex_index[i]).collect();
                let mut caps = vec![0; nf];
                let mut cap = path.last_index();
                for i in (0..nf).rev() {
                    cap = cap.saturating_sub(p.goal_spacing).max(t[i]);
                    caps[i] = cap;
                }
                Stage::Backtrack {
                    path,
                    t,
                    caps,
                    free: nf,
                    advanced: false,
                    stall: 0,
                }
            }
        };
        None
    }

    fn finish_phase(&mut self, tick: u64) {
        self.close_phase(tick, true, "");
        self.end_target(Outcome::Completed);
        self.replans = 0;
        self.held = self.config_star.clone().unwrap_or_default();
        self.mission_index += 1;
        self.stage = Stage::Plan;
    }

    /// Keeps `pending` for the next tick (its answer is not in) and returns the positions the
    /// chain holds meanwhile.
    fn wait_for(&mut self, pending: Pending) -> Vec<Vec2> {
        let hold = pending.hold.clone();
        self.pending = Some(pending);
        hold
    }

    /// Gives up the current target with `outcome` (its last phase is closed): the mission goes
    /// on to the next target from where the chain stands (`on_unreachable = "next"`) or ends
    /// (`"end"`, the thesis).
    fn give_up(&mut self, outcome: Outcome, pos: &[Vec2]) {
        self.end_target(outcome);
        match self.cfg.on_unreachable {
            OnUnreachable::End => {
                self.outcome = Some(outcome);
                self.stage = Stage::Done;
            }
            OnUnreachable::Next => {
                self.given_up.get_or_insert(outcome);
                self.replans = 0;
                self.replanning = false;
                self.held = pos.to_vec();
                self.mission_index += 1;
                self.stage = Stage::Plan;
            }
        }
    }

    /// Marks the last phase, if it is the current target's, with how the target ended.
    fn end_target(&mut self, outcome: Outcome) {
        if let Some(rec) = self.phases.last_mut()
            && rec.target_index == self.mission_index
            && rec.outcome.is_none()
        {
            rec.outcome = Some(outcome);
        }
    }

    fn close_phase(&mut self, tick: u64, reached: bool, note: &str) {
        if let Some(rec) = self.phases.last_mut()
            && rec.end_tick <= tick
            && !rec.reached
        {
            rec.end_tick = tick;
            rec.reached = reached;
            if rec.note.is_empty() {
                rec.note = note.into();
            }
        }
    }
}

/// Path following of the first `free` drones (3.36 / 3.68) along the path from `start` (the
/// GS, or the held drone `free + 1` after a `backtrack_free`) through C*_free .. C*_1; the
/// other drones hold. With `reachable = Some(j)` (a backtrack ended because the leader can
/// reach C*_j, 3.69) the leader's goal starts at the sample before C*_j and the others behind
/// it; otherwise the indices best match the current positions (3.36, 3.70).
fn following(
    cfg: &SupervisorConfig,
    pos: &[Vec2],
    cstar: &[Vec2],
    free: usize,
    reachable: Option<usize>,
) -> Following {
    let nd = pos.len();
    let free = free.clamp(1, nd);
    let start = if free < nd {
        cstar[free]
    } else {
        cfg.ground_station
    };
    let mut vertices = vec![start];
    vertices.extend(cstar[..free].iter().rev());
    let path = Path::sample(&vertices, cfg.params.tau);
    // Drone i's target C*_i is vertex free - i; held drones are capped at their own target.
    let caps: Vec<usize> = (0..nd)
        .map(|i| {
            if i < free {
                path.vertex_index[free - i]
            } else {
                0
            }
        })
        .collect();
    let spacing = cfg.params.goal_spacing;
    let mut t = match reachable {
        Some(j) if j < free => {
            let before = caps[j].saturating_sub(1);
            (0..nd)
                .map(|i| before.saturating_sub(spacing * i).min(caps[i]))
                .collect()
        }
        _ => {
            let mut t = initial_indices(&path, &pos[..free], &caps[..free], spacing);
            t.resize(nd, 0);
            t
        }
    };
    t.truncate(nd);
    Following {
        path,
        t,
        caps,
        moving: (0..nd).map(|i| i < free).collect(),
        gather: Some(pos.to_vec()),
        last_goals: None,
        stall: 0,
        stalls: 0,
    }
}

/// Margin, m, below `tether_max` within which a gathering drone may hold while the drone ahead
/// goes to its goal.
pub const GATHER_TETHER_MARGIN: f64 = 0.5;

/// Extra distance, m, beyond `d_min` kept between the goals of consecutive drones.
pub const GOAL_SEPARATION: f64 = 0.2;

/// Advances the goal index `t` (up to `cap`) until its sample is at least `min_dist` from
/// `other`: goals of consecutive drones closer than `d_min` could never both be reached (the
/// MPC keeps the drones `d_min` apart) and would stall the path following.
fn separate(path: &Path, t: &mut usize, cap: usize, other: Vec2, min_dist: f64) {
    while *t < cap && (path.at(*t) - other).norm() < min_dist {
        *t += 1;
    }
}

/// [`separate`] from every point of `others`: advances `t` (up to `cap`) until its sample is
/// at least `min_dist` from each of them.
fn separate_all(path: &Path, t: &mut usize, cap: usize, others: &[Vec2], min_dist: f64) {
    loop {
        let before = *t;
        for &o in others {
            separate(path, t, cap, o, min_dist);
        }
        if *t == before {
            return;
        }
    }
}

/// Every drone within `target_tolerance` of its C* and slower than `rest_speed` per axis.
fn reached(pos: &[Vec2], cstar: &[Vec2], states: &[DroneState], p: &Params) -> bool {
    pos.iter()
        .zip(cstar)
        .all(|(a, b)| (a - b).norm() < p.target_tolerance)
        && at_rest(states, p.rest_speed)
}

fn at_rest(states: &[DroneState], rest: f64) -> bool {
    states.iter().all(|s| s.v.amax() < rest)
}

/// The obstacle check of 3.4.3: a reading inside the triangle `(x_g1, P1 + (lambda, lambda),
/// P2)` stops the chain. Active only while the leader is within `check_distance` of its goal.
/// For a single drone the tether's other end, the GS, plays P2.
pub fn obstacle_check(pos: &[Vec2], goals: &[Vec2], gs: Vec2, hits: &[Vec2], p: &Params) -> bool {
    let (Some(&p1), Some(&g1)) = (pos.first(), goals.first()) else {
        return false;
    };
    if (p1 - g1).norm() >= p.check_distance || (p1 - g1).norm() < 1e-9 {
        return false;
    }
    let p2 = pos.get(1).copied().unwrap_or(gs);
    let p1p = p1 + Vec2::new(p.lambda, p.lambda);
    hits.iter().any(|&h| point_in_triangle(h, g1, p1p, p2))
}

/// The backtrack path (3.65): from P1 through the free drones' positions to `anchor` (drone
/// NF+1, or the GS for backtrack_Nd), sampled every `tau`.
pub fn backtrack_path(free_positions: &[Vec2], anchor: Vec2, tau: f64) -> Path {
    let mut vertices: Vec<Vec2> = free_positions.to_vec();
    vertices.push(anchor);
    Path::sample(&vertices, tau)
}

#[cfg(test)]
mod tests;
