//! The offline planner (thesis 3.2, eqs 3.3-3.13) and the replanning problem with `NF` free
//! drones (3.5, eqs 3.53-3.58).
//!
//! Given the known ellipses and a leader target, [`plan`] finds an admissible configuration
//! `C*` (leader first) minimising (3.6)
//!
//! ```text
//! f(x) = alpha |x_1 - x_T|^2 + beta * sum over the Nd tethers of |tether|^2
//! ```
//!
//! subject to `tether_min <= |tether| <= tether_max` for every tether including the one to the
//! ground station (3.7), every drone at least `delta` metres from every known ellipse (3.10, in
//! metres: see `docs/planner.md`), and every tether at least `sigma` metres from every known
//! ellipse (3.12, with the exact segment-ellipse distance instead of the perpendicular-line
//! method). Drones `NF+1 .. Nd` are held where they are (3.54-3.58) and eliminated from the
//! variables; `NF = Nd` is problem (3.3).
//!
//! The solver is a trust-region SQP in elastic mode: every step is a Clarabel QP with a damped
//! BFGS Hessian of the Lagrangian (started from the exact, constant Hessian of the cost), the
//! tether-length upper bounds as exact second-order cones, the other constraints linearised
//! with one shared slack (an l-infinity exact penalty with steering), a second-order
//! correction, and a box trust region. Several deterministic starts (chains laid along grid A*
//! paths around the inflated ellipses, the straight line, folded zig-zags; then, if the leader
//! is still off the target, shifted corners, the current chain and the leader moved onto the
//! target; then a phase with the leader pinned on the target) are solved and the best verified
//! configuration is kept. Every returned configuration is checked with exact geometry
//! ([`violations`]).
//!
//! Everything here is pure and deterministic: same input, bit-identical output.

use crate::Vec2;
use crate::geometry::{
    Ellipse, point_ellipse_closest, point_segment_distance, segment_ellipse_closest,
};
use crate::scenario::{MAX_DRONES, Params, Scenario};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Everything the planner needs besides the request: weights, bounds, the known map.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannerConfig {
    /// Ground-station position `P0`.
    pub ground_station: Vec2,
    /// The known ellipses (the planner's map).
    pub obstacles: Vec<Ellipse>,
    /// Number of each obstacle in messages (1-based), parallel to `obstacles`: its position in
    /// the scenario file when built by [`PlannerConfig::from_scenario`], else `1..`.
    pub obstacle_ids: Vec<usize>,
    /// Weight of the leader-to-target term of (3.6).
    pub alpha: f64,
    /// Weight of the tether-length term of (3.6).
    pub beta: f64,
    /// m, minimum tether length (3.7).
    pub tether_min: f64,
    /// m, maximum tether length (3.7).
    pub tether_max: f64,
    /// m, clearance of every drone from every known ellipse (3.10, metres).
    pub delta: f64,
    /// m, clearance of every tether from every known ellipse (3.12).
    pub sigma: f64,
    /// m, the leader is on the target when `|C*_1 - target| <= target_tolerance`.
    pub target_tolerance: f64,
    /// Tolerance of the exact check of every constraint that involves a free drone (m).
    pub check_tolerance: f64,
    /// Tolerance of the check of constraints among held drones only (m): they cannot be
    /// changed by the solve, and a drone that reached its `C*` may sit up to
    /// `Params::target_tolerance` away from it. Default `2 * Params::target_tolerance`.
    pub held_tolerance: f64,
    /// SQP iterations per start.
    pub max_iterations: usize,
    /// Initial l-infinity penalty on constraint violation (merit function and elastic slacks). It is
    /// multiplied by 10, up to `penalty * 1e6`, whenever the elastic QP leaves a slack
    /// saturated, and raised to twice the largest multiplier.
    pub penalty: f64,
    /// Compute a clearance row only when a QP, a correction or an update needs it (its lower
    /// bound, the distance to the ellipse's centre less its bounding radius, keeps it out of
    /// every QP until then). The result is the same either way (test
    /// `lazy_rows_give_the_same_plans`); `false` computes every row at every iterate.
    pub lazy_rows: bool,
}

impl PlannerConfig {
    /// The planner configuration of `params` (table 4.2 defaults), with the given ground
    /// station and known ellipses (numbered `1..` in messages).
    pub fn new(params: &Params, ground_station: Vec2, known: Vec<Ellipse>) -> Self {
        let ids = (1..=known.len()).collect();
        Self {
            ground_station,
            obstacles: known,
            obstacle_ids: ids,
            alpha: params.alpha,
            beta: params.beta,
            tether_min: params.tether_min,
            tether_max: params.tether_max,
            delta: params.delta,
            sigma: params.sigma,
            target_tolerance: 0.05,
            check_tolerance: 1e-6,
            held_tolerance: 2.0 * params.target_tolerance,
            max_iterations: 100,
            penalty: 10.0,
            lazy_rows: true,
        }
    }

    /// The configuration of a scenario: its parameters, ground station and known obstacles,
    /// numbered by their position in the file.
    pub fn from_scenario(s: &Scenario) -> Self {
        let mut cfg = Self::new(&s.params, s.ground_station, Vec::new());
        for (i, o) in s.obstacles.iter().enumerate() {
            if o.known {
                cfg.obstacles.push(o.ellipse);
                cfg.obstacle_ids.push(i + 1);
            }
        }
        cfg
    }

    fn id(&self, k: usize) -> usize {
        self.obstacle_ids.get(k).copied().unwrap_or(k + 1)
    }
}

/// One solve of the offline problem with `free` free drones (a
/// [`crate::supervisor::PlanRequest`] is served by one or several).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolveRequest {
    /// Current drone positions, leader first (drone 1 .. Nd).
    #[serde(with = "vec2_list")]
    pub current: Vec<Vec2>,
    /// The leader's target.
    #[serde(with = "vec2_one")]
    pub target: Vec2,
    /// `NF`: drones `1..=NF` are free, drones `NF+1..=Nd` are held (3.54-3.58); `1..=Nd`.
    pub free: usize,
}

/// Outcome of a plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum PlanStatus {
    /// The SQP stopped because no step improves the merit (small step or predicted decrease,
    /// or a trust region below 1e-9 m) and the configuration satisfies every constraint by
    /// exact geometry ([`violations`], 1e-6). Whether the leader is on the target is
    /// [`SolveResult::reached`].
    Solved,
    /// No admissible configuration was found or none can exist; each [`Violation`] names a
    /// violated constraint or the reason, shown as e.g. `tether 2 length 8.700 > 8`,
    /// `drone 1 within 0.400 m of obstacle 3 (need 1)`,
    /// `target (30, 0) is 30.000 m from the ground station, beyond 3 x 8 = 24 m`.
    Infeasible {
        /// The violated constraints or reasons.
        violated: Vec<Violation>,
    },
    /// The best configuration satisfies every constraint (exact check) but its SQP hit
    /// `max_iterations` before stopping.
    IterationLimit,
}

/// The text the planner's messages give: the same as the status's form in Rust source, with
/// each violation as its quoted text (`Infeasible { violated: ["tether 2 length 8.700 > 8"] }`).
impl std::fmt::Display for PlanStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlanStatus::Solved => f.write_str("Solved"),
            PlanStatus::IterationLimit => f.write_str("IterationLimit"),
            PlanStatus::Infeasible { violated } => {
                f.write_str("Infeasible { violated: [")?;
                for (k, v) in violated.iter().enumerate() {
                    let sep = if k == 0 { "" } else { ", " };
                    write!(f, "{sep}{:?}", v.to_string())?;
                }
                f.write_str("] }")
            }
        }
    }
}

/// The result of one solve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolveResult {
    /// Outcome.
    pub status: PlanStatus,
    /// `C*`, leader first, all `Nd` drones; held drones are copied bit for bit from the
    /// request. On `Infeasible` it is the least-violating iterate, or the request's positions
    /// when the request was rejected before solving.
    #[serde(with = "vec2_list")]
    pub configuration: Vec<Vec2>,
    /// The cost (3.6) of `configuration`, all `Nd` tethers included.
    pub cost: f64,
    /// `NF`, the number of free drones of this solve.
    pub free: usize,
    /// SQP iterations of the start that gave `configuration`.
    pub iterations: usize,
    /// Starts solved (0 when the request was rejected before solving).
    pub starts_tried: usize,
    /// `|C*_1 - target|`, m.
    pub leader_error: f64,
    /// Status `Solved` (or `IterationLimit`) and `leader_error <= target_tolerance`.
    pub reached: bool,
}

impl SolveResult {
    /// True when the status is `Solved` and the leader is on the target.
    pub fn solved_on_target(&self) -> bool {
        self.status == PlanStatus::Solved && self.reached
    }
}

/// The initial guesses of the multi-start, in the order they are solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StartKind {
    /// The free drones where they are.
    Current,
    /// The free drones where they are, the leader moved onto the target.
    LeaderOnTarget,
    /// The free drones evenly spaced on the segment from the anchor (drone `NF+1`, or the
    /// ground station) to the target.
    StraightLine,
    /// A zig-zag from the anchor to the target with every tether `1.1 * tether_min` long
    /// (alternate drones offset to the left, `true`, or right of the line): the folded
    /// chains a target closer than `NF * tether_min` needs. The straight line otherwise.
    ZigZag(bool),
    /// Evenly spaced (arc length) along a grid A* path from the anchor to the target around
    /// the inflated ellipses, shortcut by line of sight.
    GridArc(Inflation),
    /// On the corners of the same shortcut path (a chain bends only at drones), the drones
    /// left over splitting the longest pieces; equal arc length when the path has more
    /// corners than drones.
    GridCorners(Inflation),
    /// The `GridCorners` placement with every drone but the leader moved halfway toward the
    /// next one along the path.
    GridShifted(Inflation),
}

/// How much the grid A* of a [`StartKind`] inflates the ellipses, with `c = max(delta, sigma)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Inflation {
    /// `c / 2`: keeps gaps narrower than the clearances open (the solver pushes the chain out).
    Tight,
    /// `c`: the gaps the constraints allow.
    Exact,
    /// `c + 1.5` m: closes narrow gaps, so another homotopy class.
    Wide,
}

impl Inflation {
    /// The inflation radius for the clearance `c`, m.
    pub fn radius(self, c: f64) -> f64 {
        match self {
            Inflation::Tight => 0.5 * c,
            Inflation::Exact => c,
            Inflation::Wide => c + 1.5,
        }
    }
}

/// The starts [`plan`] always solves, in order: the set chosen by the start study of
/// `docs/planner.md` (each of them is the only one to find the best configuration on some
/// problem of the study).
pub const PRIMARY_STARTS: [StartKind; 6] = [
    StartKind::GridCorners(Inflation::Exact),
    StartKind::GridCorners(Inflation::Tight),
    StartKind::StraightLine,
    StartKind::ZigZag(true),
    StartKind::ZigZag(false),
    StartKind::GridArc(Inflation::Wide),
];

/// The starts [`plan`] adds when no primary start put the leader on the target: the path
/// corners shifted toward the target (the bend of the chain past a gap's corner), a local
/// solve from where the chain is (the thesis's own method, so the planner is never worse than
/// it), and the same with the leader moved onto the target. Costly or rarely better, hence not
/// always run.
pub const FALLBACK_STARTS: [StartKind; 3] = [
    StartKind::GridShifted(Inflation::Exact),
    StartKind::Current,
    StartKind::LeaderOnTarget,
];

/// Every start kind, for studies.
pub const ALL_STARTS: [StartKind; 14] = [
    StartKind::Current,
    StartKind::LeaderOnTarget,
    StartKind::StraightLine,
    StartKind::ZigZag(true),
    StartKind::ZigZag(false),
    StartKind::GridArc(Inflation::Tight),
    StartKind::GridArc(Inflation::Exact),
    StartKind::GridArc(Inflation::Wide),
    StartKind::GridCorners(Inflation::Tight),
    StartKind::GridCorners(Inflation::Exact),
    StartKind::GridCorners(Inflation::Wide),
    StartKind::GridShifted(Inflation::Tight),
    StartKind::GridShifted(Inflation::Exact),
    StartKind::GridShifted(Inflation::Wide),
];

/// How one local SQP solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LocalStatus {
    /// Small step (`<= 1e-7` m) or no predicted decrease, at a point whose largest violation
    /// is `<= 1e-9`.
    Converged,
    /// `max_iterations` reached.
    IterationLimit,
    /// No acceptable step although the point violates a constraint by more than `1e-9`: the
    /// trust region collapsed below `1e-9` m, or no step reduces the linearised violation (a
    /// local minimum of the violation). The exact check decides whether the point is usable.
    Stalled,
}

/// One local solve of the multi-start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartReport {
    /// Which start.
    pub kind: StartKind,
    /// Solved in the pinned phase: the leader held on the target, the other free drones
    /// optimised (see [`plan`]).
    pub pinned: bool,
    /// How the SQP ended.
    pub status: LocalStatus,
    /// The end point passed the exact check.
    pub feasible: bool,
    /// Cost (3.6) at the end point.
    pub cost: f64,
    /// `|C_1 - target|` at the end point.
    pub leader_error: f64,
    /// SQP iterations.
    pub iterations: usize,
    /// Clarabel QPs solved (more than `iterations` when the penalty is steered).
    pub qp_solves: usize,
    /// The end configuration, all `Nd` drones, leader first.
    #[serde(with = "vec2_list")]
    pub configuration: Vec<Vec2>,
}

/// The cost (3.6) of a whole configuration (leader first, all `Nd` tethers).
pub fn configuration_cost(cfg: &PlannerConfig, configuration: &[Vec2], target: Vec2) -> f64 {
    let Some(&leader) = configuration.first() else {
        return 0.0;
    };
    let mut tether = 0.0;
    for i in 0..configuration.len() {
        let next = configuration
            .get(i + 1)
            .copied()
            .unwrap_or(cfg.ground_station);
        tether += (configuration[i] - next).norm_squared();
    }
    cfg.alpha * (leader - target).norm_squared() + cfg.beta * tether
}

/// Every violated constraint of `configuration` (leader first), by exact geometry
/// ([`Ellipse::signed_distance`], [`Ellipse::segment_distance`]). Constraints involving one of
/// the drones `1..=free` are checked with `check_tolerance`, those among held drones only
/// (drones `free+1..`, tethers `free+1..`) with `held_tolerance` and marked `(held)`.
/// A non-finite coordinate is reported alone. Empty when the configuration is admissible.
pub fn violations(cfg: &PlannerConfig, configuration: &[Vec2], free: usize) -> Vec<Violation> {
    let mut out = Vec::new();
    let nd = configuration.len();
    let tol = |held: bool| {
        if held {
            cfg.held_tolerance
        } else {
            cfg.check_tolerance
        }
    };
    for (i, p) in configuration.iter().enumerate() {
        if !(p.x.is_finite() && p.y.is_finite()) {
            out.push(Violation::NonFinite {
                drone: i + 1,
                held: i >= free,
            });
        }
    }
    if !out.is_empty() {
        return out;
    }
    for i in 0..nd {
        let held = i >= free;
        let p = configuration[i];
        let q = configuration
            .get(i + 1)
            .copied()
            .unwrap_or(cfg.ground_station);
        let length = (p - q).norm();
        let tether = i + 1;
        if length > cfg.tether_max + tol(held) {
            out.push(Violation::TetherLong {
                tether,
                length,
                max: cfg.tether_max,
                held,
            });
        }
        if length < cfg.tether_min - tol(held) {
            out.push(Violation::TetherShort {
                tether,
                length,
                min: cfg.tether_min,
                held,
            });
        }
    }
    for (i, &p) in configuration.iter().enumerate() {
        let held = i >= free;
        for (k, e) in cfg.obstacles.iter().enumerate() {
            // The distance to the bounding disc is a lower bound on the signed distance: an
            // ellipse whose bound clears the need by 1e-9 m (far more than the rounding of
            // the exact distance) is not violated, and its exact distance is not needed.
            if (p - e.center()).norm() - e.bounding_radius() >= cfg.delta - tol(held) + 1e-9 {
                continue;
            }
            let sd = e.signed_distance(p);
            if sd < cfg.delta - tol(held) {
                let (drone, obstacle) = (i + 1, cfg.id(k));
                out.push(if sd < 0.0 {
                    Violation::DroneInside {
                        drone,
                        obstacle,
                        held,
                    }
                } else {
                    Violation::DroneNear {
                        drone,
                        obstacle,
                        distance: sd,
                        need: cfg.delta,
                        held,
                    }
                });
            }
        }
    }
    for i in 0..nd {
        let held = i >= free;
        let p = configuration[i];
        let q = configuration
            .get(i + 1)
            .copied()
            .unwrap_or(cfg.ground_station);
        for (k, e) in cfg.obstacles.iter().enumerate() {
            // As above, with the segment's distance to the bounding disc.
            let lower = point_segment_distance(e.center(), p, q) - e.bounding_radius();
            if lower >= cfg.sigma - tol(held) + 1e-9 {
                continue;
            }
            let d = e.segment_distance(p, q);
            if d < cfg.sigma - tol(held) {
                let (tether, obstacle) = (i + 1, cfg.id(k));
                out.push(if d <= 0.0 {
                    Violation::TetherCrosses {
                        tether,
                        obstacle,
                        held,
                    }
                } else {
                    Violation::TetherNear {
                        tether,
                        obstacle,
                        distance: d,
                        need: cfg.sigma,
                        held,
                    }
                });
            }
        }
    }
    out
}

/// Solves the offline problem (3.3) (`free == Nd`) or the replanning problem (3.53) with
/// `NF = free` free drones. Phases: the [`PRIMARY_STARTS`]; if no end point has the leader on
/// the target, the [`FALLBACK_STARTS`]; if still none, the pinned phase (leader held on the
/// target, the other free drones optimised from every guess and end point so far; (3.6) is a
/// penalty form of `C*_1 = P_target` (3.1) and its optimum may leave the leader off). Among the
/// configurations that pass the exact check it returns one with the leader on the target if
/// any, the lowest cost first. Pure and deterministic.
pub fn plan(cfg: &PlannerConfig, req: &SolveRequest) -> SolveResult {
    plan_with_report(cfg, req).0
}

/// [`plan`], also returning one [`StartReport`] per start solved.
pub fn plan_with_report(
    cfg: &PlannerConfig,
    req: &SolveRequest,
) -> (SolveResult, Vec<StartReport>) {
    if let Some(reasons) = reject(cfg, req) {
        return (rejected(cfg, req, reasons), Vec::new());
    }
    solve_request(cfg, req)
}

/// [`plan_with_report`] of a request that [`reject`] lets through.
fn solve_request(cfg: &PlannerConfig, req: &SolveRequest) -> (SolveResult, Vec<StartReport>) {
    Started::new(cfg, req).finish()
}

/// A solve of [`plan`] after its primary starts: [`Started::finish`] runs the rest, so that a
/// caller can look at the primary phase (did a start put the leader on the target?) first.
struct Started<'a> {
    cfg: &'a PlannerConfig,
    req: &'a SolveRequest,
    problem: Problem<'a>,
    guesses: Vec<(StartKind, Vec<Vec2>)>,
    primary: usize,
    reports: Vec<StartReport>,
}

/// The starts are independent: they are solved in parallel, and the reports keep the order
/// of the starts, so the result does not depend on the number of threads.
fn solve_all(
    problem: &Problem,
    req: &SolveRequest,
    starts: &[(StartKind, Vec<Vec2>)],
) -> Vec<StartReport> {
    starts
        .par_iter()
        .map(|(kind, start)| problem.report(*kind, req, &problem.solve(start)))
        .collect()
}

impl<'a> Started<'a> {
    /// The guesses and the primary phase of `req` (which [`reject`] lets through).
    fn new(cfg: &'a PlannerConfig, req: &'a SolveRequest) -> Self {
        let problem = Problem::new(cfg, req, false);
        let current = &req.current[..req.free];
        let mut all = PRIMARY_STARTS.to_vec();
        all.extend(FALLBACK_STARTS);
        // Primary guesses come first; a guess identical to an earlier one is dropped.
        let guesses = start_set_of(&problem, current, &all);
        let primary = guesses
            .iter()
            .take_while(|(k, _)| PRIMARY_STARTS.contains(k))
            .count();
        let reports = solve_all(&problem, req, &guesses[..primary]);
        Self {
            cfg,
            req,
            problem,
            guesses,
            primary,
            reports,
        }
    }

    /// Some start so far ended feasible with the leader on the target.
    fn reached(&self) -> bool {
        self.reports
            .iter()
            .any(|r| r.feasible && r.leader_error <= self.cfg.target_tolerance)
    }

    /// The fallback and pinned phases (each only if no start so far reached), the selection.
    fn finish(mut self) -> (SolveResult, Vec<StartReport>) {
        let (cfg, req) = (self.cfg, self.req);
        if !self.reached() {
            let fallback = solve_all(&self.problem, req, &self.guesses[self.primary..]);
            self.reports.extend(fallback);
        }
        if !self.reached() {
            // Pinned phase: (3.6) is a penalty form of C*_1 = P_target (3.1); its optimum may
            // leave the leader off the target (a shorter chain) although an on-target
            // configuration exists. Hold the leader on the target and optimise the others,
            // from every guess and every end point so far.
            let pinned = Problem::new(cfg, req, true);
            let mut seeds: Vec<(StartKind, Vec<Vec2>)> = self
                .guesses
                .iter()
                .map(|(k, g)| (*k, pinned.vars_of(g)))
                .collect();
            for r in &self.reports {
                seeds.push((r.kind, pinned.vars_of(&r.configuration[..req.free])));
            }
            let mut tried: Vec<(StartKind, Vec<Vec2>)> = Vec::new();
            for (kind, seed) in seeds {
                if !tried
                    .iter()
                    .any(|(_, t)| t.iter().zip(&seed).all(|(a, b)| (a - b).norm() <= 1e-9))
                {
                    tried.push((kind, seed));
                }
            }
            for mut rep in solve_all(&pinned, req, &tried) {
                rep.pinned = true;
                self.reports.push(rep);
            }
        }
        (select(cfg, req, &self.reports), self.reports)
    }
}

/// One local SQP solve of `req` from `start` (the free drones' initial guesses, leader
/// first, `req.free` of them), without the multi-start. For studies of the starts.
pub fn solve_from(cfg: &PlannerConfig, req: &SolveRequest, start: &[Vec2]) -> StartReport {
    if let Some(reasons) = reject(cfg, req) {
        let r = rejected(cfg, req, reasons);
        return StartReport {
            kind: StartKind::Current,
            pinned: false,
            status: LocalStatus::Stalled,
            feasible: false,
            cost: r.cost,
            leader_error: r.leader_error,
            iterations: 0,
            qp_solves: 0,
            configuration: r.configuration,
        };
    }
    let problem = Problem::new(cfg, req, false);
    let mut s: Vec<Vec2> = start.iter().take(req.free).copied().collect();
    while s.len() < req.free {
        s.push(req.current[s.len()]);
    }
    let local = problem.solve(&s);
    problem.report(StartKind::Current, req, &local)
}

/// The initial guesses [`plan`] may solve for `req` (primary, then fallback), each with all
/// `Nd` drones (held ones copied). Empty when the request is rejected before solving.
pub fn starts_for(cfg: &PlannerConfig, req: &SolveRequest) -> Vec<(StartKind, Vec<Vec2>)> {
    let mut all = PRIMARY_STARTS.to_vec();
    all.extend(FALLBACK_STARTS);
    starts_of(cfg, req, &all)
}

/// The initial guesses of `kinds` for `req`, in that order, a guess identical to an earlier
/// one (within 1e-9 m) dropped, each with all `Nd` drones (held ones copied): [`starts_for`]
/// for any kinds, for studies of the starts ([`ALL_STARTS`]). Empty when the request is
/// rejected before solving.
pub fn starts_of(
    cfg: &PlannerConfig,
    req: &SolveRequest,
    kinds: &[StartKind],
) -> Vec<(StartKind, Vec<Vec2>)> {
    if reject(cfg, req).is_some() {
        return Vec::new();
    }
    let problem = Problem::new(cfg, req, false);
    start_set_of(&problem, &req.current[..req.free], kinds)
        .into_iter()
        .map(|(k, s)| (k, problem.full(&s, req)))
        .collect()
}

/// Replanning (3.5): tries `NF = 1, 2, ..., Nd` in order and returns the first plan that
/// solves with the leader on the target (status `Solved` and
/// `leader_error <= target_tolerance`). If none does, returns the feasible plan
/// (`Solved` or `IterationLimit`, `reached == false`) of lowest cost, with its `NF`; if no
/// `NF` gives a feasible plan, the `Infeasible` result of `NF = Nd`.
///
/// A count whose leader cannot be on the target ([`leader_cannot_reach`],
/// [`one_bend_cannot_reach`], [`end_link_cannot_reach`], [`chain_too_short`])
/// is solved only if no count puts the leader on the target, for the fallback: the result is
/// the same as solving every count in order, without the cost of a solve that cannot succeed.
/// So is a count that [`rest_cannot_go_around`] proves no start can put the leader on: on few
/// squares ([`rest_cannot_go_around_quickly`]) before the count's solve, in full (dearer,
/// hence only then) once its primary starts all end off the target.
pub fn plan_replan(cfg: &PlannerConfig, current: &[Vec2], target: Vec2) -> SolveResult {
    let nd = current.len();
    let mut results: Vec<SolveResult> = Vec::new();
    let mut deferred = Vec::new();
    for free in 1..=nd.max(1) {
        let req = SolveRequest {
            current: current.to_vec(),
            target,
            free,
        };
        let r = match reject(cfg, &req) {
            Some(reasons) => rejected(cfg, &req, reasons),
            None if leader_cannot_reach(cfg, &req)
                || one_bend_cannot_reach(cfg, &req)
                || end_link_cannot_reach(cfg, &req)
                || chain_too_short(cfg, &req) =>
            {
                deferred.push(req);
                continue;
            }
            // The dearer test on few squares first, before any solve.
            None if rest_cannot_go_around_quickly(cfg, &req) => {
                deferred.push(req);
                continue;
            }
            None => {
                let started = Started::new(cfg, &req);
                if !started.reached() && rest_cannot_go_around(cfg, &req) {
                    // Its primary starts ended off the target, and the dearer test proves no
                    // start can do better: deferred like the others.
                    drop(started);
                    deferred.push(req);
                    continue;
                }
                started.finish().0
            }
        };
        if r.solved_on_target() {
            return r;
        }
        results.push(r);
    }
    // Nothing on the target: the deferred counts take part in the fallback, every count in
    // order (ties in cost go to the lower count), the last one `NF = Nd`.
    results.extend(deferred.iter().map(|req| plan(cfg, req)));
    results.sort_by_key(|r| r.free);
    let mut best: Option<&SolveResult> = None;
    for r in &results {
        if !matches!(r.status, PlanStatus::Infeasible { .. })
            && best.is_none_or(|b| r.cost < b.cost)
        {
            best = Some(r);
        }
    }
    match best.or(results.last()) {
        Some(r) => r.clone(),
        None => rejected(
            cfg,
            &SolveRequest {
                current: current.to_vec(),
                target,
                free: 0,
            },
            vec![Violation::NoDrones],
        ),
    }
}

/// Margin, m, below `tether_max` the planner plans with, so the configurations the MPC tracks
/// never sit on the tether limit: the MPC keeps `a_max ts^2 / 4` (12.5 cm) of braking room on
/// every predicted tether length, so a C* closer to the limit could not be reached.
pub const PLANNER_TETHER_MARGIN: f64 = 0.15;

/// The planner configuration of a scenario as the stack uses it.
pub fn planner_config(scenario: &Scenario) -> PlannerConfig {
    let mut cfg = PlannerConfig::from_scenario(scenario);
    cfg.tether_max -= PLANNER_TETHER_MARGIN;
    cfg
}

/// Mapped obstacles are numbered from this plus one in the planner's messages (the known ones
/// by their place in the scenario file).
pub const MAPPED_ID_BASE: usize = 1000;

/// `cfg` with the mapped obstacles (`[cx, cy, a, b, angle]` rows) joining the known ones,
/// numbered from [`MAPPED_ID_BASE`] + 1 in the planner's messages; `cfg` itself without any.
pub fn with_mapped<'a>(
    cfg: &'a PlannerConfig,
    mapped: &[[f64; 5]],
) -> std::borrow::Cow<'a, PlannerConfig> {
    if mapped.is_empty() {
        return std::borrow::Cow::Borrowed(cfg);
    }
    let mut c = cfg.clone();
    for (j, e) in mapped
        .iter()
        .filter_map(crate::map::row_ellipse)
        .enumerate()
    {
        c.obstacles.push(e);
        c.obstacle_ids.push(MAPPED_ID_BASE + j + 1);
    }
    std::borrow::Cow::Owned(c)
}

/// Answers a supervisor's query with the planner (the first problem, or replanning).
pub fn answer(
    cfg: &PlannerConfig,
    q: &crate::supervisor::PlanRequest,
) -> crate::supervisor::PlanResponse {
    let cfg = &*with_mapped(cfg, &q.mapped);
    let result = if q.replan {
        plan_replan(cfg, &q.current, q.target)
    } else {
        plan(
            cfg,
            &SolveRequest {
                current: q.current.clone(),
                target: q.target,
                free: q.current.len(),
            },
        )
    };
    let solved = result.solved_on_target();
    crate::supervisor::PlanResponse {
        solved,
        configuration: result.configuration.clone(),
        free: result.free,
        message: if solved {
            String::new()
        } else if let Some(leader) = result.configuration.first() {
            format!(
                "planner: {}, the leader {:.2} m from the target at best",
                result.status,
                (leader - q.target).norm()
            )
        } else {
            format!("planner: {}", result.status)
        },
    }
}

/// A planner, the seam `[planner] method` selects ([`for_scenario`]): answers the supervisor's
/// queries (the first problem of a target, or a replan with the fewest drones moved) with a
/// configuration C* or the reason there is none. The thesis's is [`ThesisPlanner`]. A new
/// method is one file implementing this and one `method` value (`scenario::PlannerMethod`).
pub trait Planner: Send {
    /// The answer to one query (its mapped obstacles join the known ones).
    fn answer(&self, q: &crate::supervisor::PlanRequest) -> crate::supervisor::PlanResponse;
}

/// The thesis's planner (3.2-3.13, 3.53): [`plan`] and [`plan_replan`] with a configuration.
#[derive(Clone, Debug)]
pub struct ThesisPlanner {
    /// Weights, bounds and the known map ([`planner_config`]).
    pub cfg: PlannerConfig,
}

impl Planner for ThesisPlanner {
    fn answer(&self, q: &crate::supervisor::PlanRequest) -> crate::supervisor::PlanResponse {
        answer(&self.cfg, q)
    }
}

/// The planner a scenario's `[planner] method` names, with the scenario's parameters.
pub fn for_scenario(s: &Scenario) -> Box<dyn Planner> {
    match s.methods.planner {
        crate::scenario::PlannerMethod::Thesis => Box::new(ThesisPlanner {
            cfg: planner_config(s),
        }),
    }
}

mod check;
pub(crate) mod cone_qp;
mod reach;
mod sqp;
mod starts;
mod violation;

pub use check::leader_cannot_reach;
use check::*;
pub use reach::{
    chain_too_short, end_link_cannot_reach, one_bend_cannot_reach, rest_cannot_go_around,
    rest_cannot_go_around_quickly,
};
use sqp::*;
use starts::*;
pub use violation::{Anchor, Violation};

// ---------------------------------------------------------------------------------------------
// serde helpers: `Vec2` as `[x, y]`

mod vec2_one {
    use crate::Vec2;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &Vec2, s: S) -> Result<S::Ok, S::Error> {
        [v.x, v.y].serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec2, D::Error> {
        let a = <[f64; 2]>::deserialize(d)?;
        Ok(Vec2::new(a[0], a[1]))
    }
}

mod vec2_list {
    use crate::Vec2;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[Vec2], s: S) -> Result<S::Ok, S::Error> {
        v.iter()
            .map(|p| [p.x, p.y])
            .collect::<Vec<_>>()
            .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec2>, D::Error> {
        let a = Vec::<[f64; 2]>::deserialize(d)?;
        Ok(a.into_iter().map(|p| Vec2::new(p[0], p[1])).collect())
    }
}

#[cfg(test)]
mod tests;
