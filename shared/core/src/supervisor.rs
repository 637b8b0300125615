//! The mission supervisor: phases, the path and its goal indices (3.34-3.36), the obstacle
//! check (3.37-3.42), replanning and the follow/backtrack strategies (3.5), termination.
//!
//! The supervisor never calls the planner itself: it asks through a callback
//! (`&mut dyn FnMut(&PlanRequest) -> PlanResponse`), which the in-process loop answers by calling
//! the planner directly and the process graph by a request to the planner process.

use crate::Vec2;
use crate::geometry::Ellipse;
use crate::geometry::any_in_triangle;
use crate::map::{Chain, MAX_MAPPED, MapConfig, SeenMap, ellipse_row};
use crate::model::DroneState;
use crate::path::{Path, initial_indices};
use crate::scenario::{OnUnknown, OnUnreachable, Params};
use crate::steer::{Disc, SteerConfig, SteerGrid, clear_of_discs};
use crate::strategy::{self, Move, Strategy};
use serde::{Deserialize, Serialize};

/// The supervisor's call to the planner: the first plan or a replan, answered by a
/// [`PlanResponse`] (on the wire `stem::PlanRequestMsg` and `stem::PlanResponseMsg`). The
/// planner serves it with one or several solves ([`crate::planner::SolveRequest`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanRequest {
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

/// The planner's response to a [`PlanRequest`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanResponse {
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
    /// Strategy of the phase, `None` for a target without a plan; in the summary its name
    /// (`path_follow`, `direct_follow_N`, `backtrack_N`, `d2t2-d1t1`, ..., `none`).
    #[serde(with = "crate::strategy::none_by_name")]
    pub strategy: Option<Strategy>,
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
    /// Strategy of the current phase (`None` only when a message named none); its name in the
    /// JSON.
    #[serde(with = "crate::strategy::by_name")]
    pub strategy: Option<Strategy>,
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

/// What the mission is doing now (the supervisor's state machine; the record's [`Phase`] names
/// it for the outside). Not a stage of the pipeline: the whole supervisor is one.
#[derive(Clone, Debug, Serialize, Deserialize)]
enum Task {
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
    /// Only while [`Supervisor::advance`] has the task out of the supervisor; never kept.
    #[serde(skip)]
    Taken,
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
    #[serde(rename = "stage")]
    task: Task,
    strategy: Strategy,
    config_star: Option<Vec<Vec2>>,
    /// Positions held by drones that do not move in the current phase.
    held: Vec<Vec2>,
    phases: Vec<PhaseRecord>,
    outcome: Option<Outcome>,
    last_goals: Vec<Vec2>,
    /// The answer to the first problem, solved before tick 0 ([`Supervisor::offline_request`]).
    #[serde(default)]
    offline: Option<PlanResponse>,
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
    query: PlanRequest,
    hold: Vec<Vec2>,
    answer: Option<PlanResponse>,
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
            task: Task::Plan,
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
    pub fn offline_request(&self, initial: &[Vec2]) -> Option<PlanRequest> {
        let target = *self.cfg.targets.first()?;
        let fresh = matches!(self.task, Task::Plan)
            && self.mission_index == 0
            && self.phases.is_empty()
            && self.offline.is_none();
        fresh.then(|| PlanRequest {
            current: initial.to_vec(),
            target,
            replan: self.map.is_some(),
            mapped: Vec::new(),
        })
    }

    /// The planner's answer to [`Supervisor::offline_request`].
    pub fn set_offline(&mut self, answer: PlanResponse) {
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
            self.task = Task::Done;
        }
    }

    /// One tick, the planner answering at once (in process, and the process graph in
    /// lockstep).
    pub fn step(
        &mut self,
        obs: &Observation<'_>,
        planner: &mut dyn FnMut(&PlanRequest) -> PlanResponse,
    ) -> Directive {
        self.step_async(obs, &mut |q: &PlanRequest| Some(planner(q)))
    }

    /// One tick with a planner that may not have answered yet (the process graph in real
    /// time): `planner` returns `None` while the answer to the query is not in; the chain then
    /// holds where it stood when the query was made, the phase stays `planning`, and the same
    /// query is asked again on the next tick (a query never changes while it waits: the map
    /// it carries is the map of the tick it was made on).
    pub fn step_async(
        &mut self,
        obs: &Observation<'_>,
        planner: &mut dyn FnMut(&PlanRequest) -> Option<PlanResponse>,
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
        // A task may hand over to another within the same tick (plan -> follow, ...); the loop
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
            strategy: Some(self.strategy.clone()),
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
            self.task,
            Task::Follow(_) | Task::Sequence { .. } | Task::Backtrack { .. }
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
        let (nearest, furthest) = match &self.task {
            Task::Follow(f) => (to_cstar, f.t.iter().sum()),
            Task::Sequence { .. } => (to_cstar, 0),
            Task::Backtrack { t, .. } => (f64::MAX, t.iter().sum()),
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
            self.hold_blocked(pos, true);
        }
    }

    fn phase(&self) -> Phase {
        match &self.task {
            Task::Plan => Phase::Planning,
            Task::Follow(_) if self.mission_index == 0 => Phase::PathFollow,
            Task::Follow(_) | Task::Sequence { .. } => Phase::Follow,
            Task::Backtrack { .. } => Phase::Backtrack,
            Task::Blocked { .. } => Phase::Blocked,
            Task::Done | Task::Taken => Phase::Done,
        }
    }

    /// Advances the mission by one tick from `obs` (`pos` the drones' positions): the goals of
    /// this tick, or `None` when the task changed (the caller advances again). Each task has
    /// its method; the task is taken out of `self` while it advances and put back unless the
    /// method moved the mission to another task.
    fn advance(
        &mut self,
        obs: &Observation<'_>,
        pos: &[Vec2],
        planner: &mut dyn FnMut(&PlanRequest) -> Option<PlanResponse>,
    ) -> Option<Vec<Vec2>> {
        let p = self.cfg.params.clone();
        let mut task = std::mem::replace(&mut self.task, Task::Taken);
        let goals = match &mut task {
            Task::Done | Task::Taken => Some(self.last_goals.clone()),
            Task::Blocked { goals, stalled } => self.advance_blocked(obs, pos, goals, *stalled, &p),
            Task::Plan => {
                self.task = Task::Plan;
                self.advance_plan(obs, pos, planner, &p)
            }
            Task::Follow(f) => self.advance_follow(f, obs, pos, &p),
            Task::Sequence {
                order,
                current,
                stall,
            } => self.advance_sequence(order, current, stall, obs, pos, &p),
            Task::Backtrack {
                path,
                t,
                caps,
                free,
                advanced,
                stall,
            } => self.advance_backtrack(path, t, caps, *free, advanced, stall, obs, pos, &p),
        };
        if matches!(self.task, Task::Taken) {
            self.task = task;
        }
        goals
    }

    /// The `Blocked` task: hold `goals` until at rest, then replan around the map (within
    /// `max_replans`) or give the target up.
    fn advance_blocked(
        &mut self,
        obs: &Observation<'_>,
        pos: &[Vec2],
        goals: &[Vec2],
        stalled: bool,
        p: &Params,
    ) -> Option<Vec<Vec2>> {
        let goals = goals.to_vec();
        let why = if stalled {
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
                self.task = Task::Plan;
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

    /// Moves the mission to the `Blocked` task, holding `pos` (`stalled`: the path following
    /// stalled for good rather than the obstacle check firing); `None`, as a task that changed
    /// returns.
    fn hold_blocked(&mut self, pos: &[Vec2], stalled: bool) -> Option<Vec<Vec2>> {
        self.task = Task::Blocked {
            goals: pos.to_vec(),
            stalled,
        };
        None
    }

    fn finish_phase(&mut self, tick: u64) {
        self.close_phase(tick, true, "");
        self.end_target(Outcome::Completed);
        self.replans = 0;
        self.held = self.config_star.clone().unwrap_or_default();
        self.mission_index += 1;
        self.task = Task::Plan;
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
                self.task = Task::Done;
            }
            OnUnreachable::Next => {
                self.given_up.get_or_insert(outcome);
                self.replans = 0;
                self.replanning = false;
                self.held = pos.to_vec();
                self.mission_index += 1;
                self.task = Task::Plan;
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
    any_in_triangle(hits, g1, p1p, p2)
}

mod backtrack;
mod follow;
mod plan;

pub use backtrack::backtrack_path;
pub use follow::{GATHER_TETHER_MARGIN, GOAL_SEPARATION};
use follow::{following, separate_all};

#[cfg(test)]
mod tests;
