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

/// A planning request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanRequest {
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
    /// [`PlanResult::reached`].
    Solved,
    /// No admissible configuration was found or none can exist; each string names a violated
    /// constraint or the reason, e.g. `"tether 2 length 8.700 > 8"`,
    /// `"drone 1 within 0.400 m of obstacle 3 (need 1)"`,
    /// `"target (30, 0) is 30.000 m from the ground station, beyond 3 x 8 = 24 m"`.
    Infeasible {
        /// The violated constraints or reasons.
        violated: Vec<String>,
    },
    /// The best configuration satisfies every constraint (exact check) but its SQP hit
    /// `max_iterations` before stopping.
    IterationLimit,
}

/// Result of a plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanResult {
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

impl PlanResult {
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
pub fn violations(cfg: &PlannerConfig, configuration: &[Vec2], free: usize) -> Vec<String> {
    let mut out = Vec::new();
    let nd = configuration.len();
    let tol = |held: bool| {
        if held {
            cfg.held_tolerance
        } else {
            cfg.check_tolerance
        }
    };
    let tag = |held: bool| if held { " (held)" } else { "" };
    for (i, p) in configuration.iter().enumerate() {
        if !(p.x.is_finite() && p.y.is_finite()) {
            out.push(format!(
                "drone {} has non-finite coordinates{}",
                i + 1,
                tag(i >= free)
            ));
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
        let len = (p - q).norm();
        if len > cfg.tether_max + tol(held) {
            out.push(format!(
                "tether {} length {:.3} > {}{}",
                i + 1,
                len,
                cfg.tether_max,
                tag(held)
            ));
        }
        if len < cfg.tether_min - tol(held) {
            out.push(format!(
                "tether {} length {:.3} < {}{}",
                i + 1,
                len,
                cfg.tether_min,
                tag(held)
            ));
        }
    }
    for (i, &p) in configuration.iter().enumerate() {
        let held = i >= free;
        for (k, e) in cfg.obstacles.iter().enumerate() {
            let sd = e.signed_distance(p);
            if sd < cfg.delta - tol(held) {
                out.push(if sd < 0.0 {
                    format!("drone {} inside obstacle {}{}", i + 1, cfg.id(k), tag(held))
                } else {
                    format!(
                        "drone {} within {:.3} m of obstacle {} (need {}){}",
                        i + 1,
                        sd,
                        cfg.id(k),
                        cfg.delta,
                        tag(held)
                    )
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
            let d = e.segment_distance(p, q);
            if d < cfg.sigma - tol(held) {
                out.push(if d <= 0.0 {
                    format!(
                        "tether {} crosses obstacle {}{}",
                        i + 1,
                        cfg.id(k),
                        tag(held)
                    )
                } else {
                    format!(
                        "tether {} within {:.3} m of obstacle {} (need {}){}",
                        i + 1,
                        d,
                        cfg.id(k),
                        cfg.sigma,
                        tag(held)
                    )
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
pub fn plan(cfg: &PlannerConfig, req: &PlanRequest) -> PlanResult {
    plan_with_report(cfg, req).0
}

/// [`plan`], also returning one [`StartReport`] per start solved.
pub fn plan_with_report(cfg: &PlannerConfig, req: &PlanRequest) -> (PlanResult, Vec<StartReport>) {
    if let Some(reasons) = reject(cfg, req) {
        return (rejected(cfg, req, reasons), Vec::new());
    }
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
    // The starts are independent: they are solved in parallel, and the reports keep the
    // order of the starts, so the result does not depend on the number of threads.
    let solve_all = |problem: &Problem, starts: &[(StartKind, Vec<Vec2>)]| -> Vec<StartReport> {
        starts
            .par_iter()
            .map(|(kind, start)| problem.report(*kind, req, &problem.solve(start)))
            .collect()
    };
    let mut reports = solve_all(&problem, &guesses[..primary]);
    let reached = |r: &StartReport| r.feasible && r.leader_error <= cfg.target_tolerance;
    if !reports.iter().any(reached) {
        reports.extend(solve_all(&problem, &guesses[primary..]));
    }
    if !reports.iter().any(reached) {
        // Pinned phase: (3.6) is a penalty form of C*_1 = P_target (3.1); its optimum may
        // leave the leader off the target (a shorter chain) although an on-target
        // configuration exists. Hold the leader on the target and optimise the others, from
        // every guess and every end point so far.
        let pinned = Problem::new(cfg, req, true);
        let mut seeds: Vec<(StartKind, Vec<Vec2>)> = guesses
            .iter()
            .map(|(k, g)| (*k, pinned.vars_of(g)))
            .collect();
        for r in &reports {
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
        for mut rep in solve_all(&pinned, &tried) {
            rep.pinned = true;
            reports.push(rep);
        }
    }
    (select(cfg, req, &reports), reports)
}

/// One local SQP solve of `req` from `start` (the free drones' initial guesses, leader
/// first, `req.free` of them), without the multi-start. For studies of the starts.
pub fn solve_from(cfg: &PlannerConfig, req: &PlanRequest, start: &[Vec2]) -> StartReport {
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
pub fn starts_for(cfg: &PlannerConfig, req: &PlanRequest) -> Vec<(StartKind, Vec<Vec2>)> {
    if reject(cfg, req).is_some() {
        return Vec::new();
    }
    let problem = Problem::new(cfg, req, false);
    let mut all = PRIMARY_STARTS.to_vec();
    all.extend(FALLBACK_STARTS);
    start_set_of(&problem, &req.current[..req.free], &all)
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
/// A count whose leader cannot be on the target ([`leader_cannot_reach`]) is solved only if
/// no count puts the leader on the target, for the fallback: the result is the same as
/// solving every count in order, without the cost of a solve that cannot succeed.
pub fn plan_replan(cfg: &PlannerConfig, current: &[Vec2], target: Vec2) -> PlanResult {
    let nd = current.len();
    let mut best: Option<PlanResult> = None;
    let mut last: Option<PlanResult> = None;
    // Only NF = 1 < Nd is ever deferred, so `last` is always the solve of NF = Nd.
    let mut deferred = Vec::new();
    let consider = |r: PlanResult, best: &mut Option<PlanResult>| {
        if !matches!(r.status, PlanStatus::Infeasible { .. })
            && best.as_ref().is_none_or(|b| r.cost < b.cost)
        {
            *best = Some(r.clone());
        }
        r
    };
    for free in 1..=nd.max(1) {
        let req = PlanRequest {
            current: current.to_vec(),
            target,
            free,
        };
        if leader_cannot_reach(cfg, &req) {
            deferred.push(req);
            continue;
        }
        let r = plan(cfg, &req);
        if r.solved_on_target() {
            return r;
        }
        last = Some(consider(r, &mut best));
    }
    // Nothing on the target: the deferred counts take part in the fallback, in the order
    // of the counts (ties in cost go to the lower count, as in the loop above).
    if !deferred.is_empty() {
        let mut results: Vec<(usize, PlanResult)> = deferred
            .iter()
            .map(|req| (req.free, plan(cfg, req)))
            .collect();
        if let Some(b) = best.take() {
            results.push((b.free, b));
        }
        results.sort_by_key(|(free, _)| *free);
        for (_, r) in results {
            consider(r, &mut best);
        }
    }
    match (best, last) {
        (Some(b), _) => b,
        (None, Some(l)) => l,
        (None, None) => rejected(
            cfg,
            &PlanRequest {
                current: current.to_vec(),
                target,
                free: 0,
            },
            vec!["no drones".to_string()],
        ),
    }
}

// ---------------------------------------------------------------------------------------------
// Request checks

/// True when no configuration of `req` with the leader within `target_tolerance` of the
/// target can pass the exact check, by a test on the target alone. With one free drone the
/// leader's tether runs from the leader to the held drone 2; the distance of that segment to
/// an obstacle moves by at most as much as its free end (1-Lipschitz), so if the segment from
/// the target is nearer an obstacle than `sigma - target_tolerance - check_tolerance`, every
/// segment from the disc around the target is nearer than `sigma - check_tolerance`.
pub fn leader_cannot_reach(cfg: &PlannerConfig, req: &PlanRequest) -> bool {
    if req.free != 1 || req.current.len() < 2 {
        return false;
    }
    let anchor = req.current[1];
    let need = cfg.sigma - cfg.target_tolerance - cfg.check_tolerance;
    cfg.obstacles
        .iter()
        .any(|e| e.segment_distance(req.target, anchor) < need)
}

/// Reasons that make the request unsolvable before any solve: malformed input, a target no
/// admissible leader position within `target_tolerance` can reach, held constraints violated.
fn reject(cfg: &PlannerConfig, req: &PlanRequest) -> Option<Vec<String>> {
    let nd = req.current.len();
    let mut out = Vec::new();
    if nd == 0 || nd > MAX_DRONES {
        out.push(format!("Nd = {nd} outside 1..={MAX_DRONES}"));
        return Some(out);
    }
    if req.free == 0 || req.free > nd {
        out.push(format!("free = {} outside 1..={nd}", req.free));
        return Some(out);
    }
    let finite = |p: &Vec2| p.x.is_finite() && p.y.is_finite();
    if !req.current.iter().all(finite) || !finite(&req.target) || !finite(&cfg.ground_station) {
        out.push("non-finite coordinates in the request".to_string());
        return Some(out);
    }
    let t = req.target;
    let tt = cfg.target_tolerance;
    let (anchor, anchor_name) = if req.free < nd {
        (req.current[req.free], format!("drone {}", req.free + 1))
    } else {
        (cfg.ground_station, "the ground station".to_string())
    };
    let reach = req.free as f64 * cfg.tether_max;
    let dist = (t - anchor).norm();
    if dist > reach + tt {
        out.push(format!(
            "target ({}, {}) is {:.3} m from {}, beyond {} x {} = {} m",
            t.x, t.y, dist, anchor_name, req.free, cfg.tether_max, reach
        ));
    }
    if req.free == 1 && dist < cfg.tether_min - tt {
        out.push(format!(
            "target ({}, {}) is {:.3} m from {}, within the minimum tether length {} m",
            t.x, t.y, dist, anchor_name, cfg.tether_min
        ));
    }
    for (k, e) in cfg.obstacles.iter().enumerate() {
        let sd = e.signed_distance(t);
        if sd < cfg.delta - tt {
            out.push(if sd < 0.0 {
                format!("target ({}, {}) is inside obstacle {}", t.x, t.y, cfg.id(k))
            } else {
                format!(
                    "target ({}, {}) is within {:.3} m of obstacle {} (need {})",
                    t.x,
                    t.y,
                    sd,
                    cfg.id(k),
                    cfg.delta
                )
            });
        }
    }
    // Constraints among held drones only: the solve cannot change them.
    if req.free < nd {
        out.extend(
            violations(cfg, &req.current, req.free)
                .into_iter()
                .filter(|v| v.ends_with("(held)")),
        );
    }
    if out.is_empty() { None } else { Some(out) }
}

fn rejected(cfg: &PlannerConfig, req: &PlanRequest, reasons: Vec<String>) -> PlanResult {
    let leader_error = req
        .current
        .first()
        .map_or(f64::INFINITY, |p| (p - req.target).norm());
    PlanResult {
        status: PlanStatus::Infeasible { violated: reasons },
        configuration: req.current.clone(),
        cost: configuration_cost(cfg, &req.current, req.target),
        free: req.free,
        iterations: 0,
        starts_tried: 0,
        leader_error,
        reached: false,
    }
}

fn select(cfg: &PlannerConfig, req: &PlanRequest, reports: &[StartReport]) -> PlanResult {
    let mut best: Option<&StartReport> = None;
    let on = |r: &StartReport| r.leader_error <= cfg.target_tolerance;
    for r in reports.iter().filter(|r| r.feasible) {
        // Leader on the target first (3.1), then the lowest cost; a finished solve wins over
        // an unfinished one of the same cost (within 1e-9 relative); the first on ties.
        let better = match best {
            None => true,
            Some(b) if on(r) != on(b) => on(r),
            Some(b) => {
                let same = (r.cost - b.cost).abs() <= 1e-9 * b.cost.abs().max(1.0);
                let rc = r.status != LocalStatus::IterationLimit;
                let bc = b.status != LocalStatus::IterationLimit;
                if same { rc && !bc } else { r.cost < b.cost }
            }
        };
        if better {
            best = Some(r);
        }
    }
    if let Some(b) = best {
        // A stall at a point that passes the exact check (violation between 1e-9 and the
        // check tolerance) is as final as convergence: no step improves the merit there.
        let status = if b.status == LocalStatus::IterationLimit {
            PlanStatus::IterationLimit
        } else {
            PlanStatus::Solved
        };
        return PlanResult {
            status,
            configuration: b.configuration.clone(),
            cost: b.cost,
            free: req.free,
            iterations: b.iterations,
            starts_tried: reports.len(),
            leader_error: b.leader_error,
            reached: b.leader_error <= cfg.target_tolerance,
        };
    }
    // Nothing feasible: report the least-violating end point.
    let mut least: Option<(usize, &StartReport)> = None;
    for r in reports {
        let v = violations(cfg, &r.configuration, req.free).len();
        if least.is_none_or(|(lv, _)| v < lv) {
            least = Some((v, r));
        }
    }
    match least {
        Some((_, r)) => PlanResult {
            status: PlanStatus::Infeasible {
                violated: violations(cfg, &r.configuration, req.free),
            },
            configuration: r.configuration.clone(),
            cost: r.cost,
            free: req.free,
            iterations: r.iterations,
            starts_tried: reports.len(),
            leader_error: r.leader_error,
            reached: false,
        },
        None => rejected(cfg, req, vec!["no start could be built".to_string()]),
    }
}

// ---------------------------------------------------------------------------------------------
// The nonlinear program with the held drones eliminated

/// A constraint `c(x) >= 0` linearised: value and gradients with respect to one or two free
/// drones.
#[derive(Clone, Copy, Debug)]
struct Lin {
    value: f64,
    a: Option<usize>,
    ga: Vec2,
    b: Option<usize>,
    gb: Vec2,
    /// Largest change of the linearisation over the box `|d_i| <= D`, divided by `D`.
    lipschitz: f64,
}

impl Lin {
    /// The linearisation at step `d`.
    fn at(&self, d: &[f64]) -> f64 {
        let mut v = self.value;
        for (var, g) in [(self.a, self.ga), (self.b, self.gb)] {
            if let Some(i) = var {
                v += g.x * d[2 * i] + g.y * d[2 * i + 1];
            }
        }
        v
    }

    /// The gradient as a dense vector of length `m`.
    fn dense(&self, m: usize) -> Vec<f64> {
        let mut g = vec![0.0; m];
        for (var, gv) in [(self.a, self.ga), (self.b, self.gb)] {
            if let Some(i) = var {
                g[2 * i] += gv.x;
                g[2 * i + 1] += gv.y;
            }
        }
        g
    }
}

/// A clearance constraint whose linearisation is computed only when asked for: its value has
/// a lower bound (the distance to the ellipse's centre less its bounding radius) that keeps it
/// out of every QP until the iterate comes near. Exact whenever used, so the SQP is the same
/// as with every constraint computed at once, with fewer closest-point computations.
enum Source {
    Point {
        i: usize,
        p: Vec2,
        e: Ellipse,
        clear: f64,
    },
    Segment {
        a: Option<usize>,
        b: Option<usize>,
        p: Vec2,
        q: Vec2,
        e: Ellipse,
        clear: f64,
    },
}

impl Source {
    fn lin(&self) -> Lin {
        match *self {
            Source::Point { i, p, e, clear } => {
                let pc = point_ellipse_closest(&e, p);
                Lin {
                    value: pc.distance - clear,
                    a: Some(i),
                    ga: pc.normal,
                    b: None,
                    gb: Vec2::zeros(),
                    lipschitz: std::f64::consts::SQRT_2,
                }
            }
            Source::Segment {
                a,
                b,
                p,
                q,
                e,
                clear,
            } => {
                let sc = segment_ellipse_closest(&e, p, q);
                Lin {
                    value: sc.distance - clear,
                    a,
                    ga: (1.0 - sc.t) * sc.normal,
                    b,
                    gb: sc.t * sc.normal,
                    lipschitz: std::f64::consts::SQRT_2,
                }
            }
        }
    }
}

/// One constraint of an [`Eval`]: computed, or deferred with a positive lower bound on its value.
struct Slot {
    lower: f64,
    lipschitz: f64,
    lin: std::cell::OnceCell<Lin>,
    source: Option<Source>,
}

impl Slot {
    fn now(l: Lin) -> Self {
        Self {
            lower: l.value,
            lipschitz: l.lipschitz,
            lin: std::cell::OnceCell::from(l),
            source: None,
        }
    }

    /// `source`, deferred when `lower` (a lower bound on its value) is positive.
    fn of(source: Source, lower: f64) -> Self {
        if lower > 0.0 {
            Self {
                lower,
                lipschitz: std::f64::consts::SQRT_2,
                lin: std::cell::OnceCell::new(),
                source: Some(source),
            }
        } else {
            Self::now(source.lin())
        }
    }

    /// The exact linearisation.
    fn get(&self) -> &Lin {
        self.lin.get_or_init(|| match &self.source {
            Some(s) => s.lin(),
            None => unreachable!("a slot without a source is computed at once"),
        })
    }
}

/// Constraint values and gradients at one iterate.
struct Eval {
    f: f64,
    grad: Vec<f64>,
    /// Nonconvex and convex-lower-bound constraints: tether minimum length, drone and tether
    /// clearances.
    lins: Vec<Slot>,
    /// Tether vectors `x_i - next_i`, one per free tether.
    tethers: Vec<Vec2>,
    /// Largest violation over every constraint (0 when feasible).
    violation: f64,
}

struct Problem<'a> {
    cfg: &'a PlannerConfig,
    target: Vec2,
    /// `NF`, the free drones (chain slots `0..slots`, leader first).
    slots: usize,
    /// The leader is fixed on the target (the pinned phase), not a variable.
    pinned: bool,
    /// Number of variable drones: `slots`, or `slots - 1` when pinned.
    n: usize,
    /// The free tethers with at least one variable end: (tether index, variable of its
    /// leader-side end, variable of its ground-side end).
    ends: Vec<(usize, Option<usize>, Option<usize>)>,
    anchor: Vec2,
    /// Cost of the tethers among held drones (constant).
    held_cost: f64,
    /// Constant Hessian of the cost, `K (x) I2`, K is `n x n` row-major.
    k: Vec<f64>,
}

/// One QP step: the step, the constraints used and their multipliers.
struct Qp {
    d: Vec<f64>,
    used: Vec<usize>,
    lambda: Vec<f64>,
    /// Largest elastic slack.
    slack: f64,
}

/// `d' H d` for a dense row-major `H`.
fn quad_form(h: &[f64], d: &[f64]) -> f64 {
    let m = d.len();
    let mut s = 0.0;
    for i in 0..m {
        let mut r = 0.0;
        for j in 0..m {
            r += h[i * m + j] * d[j];
        }
        s += d[i] * r;
    }
    s
}

/// `prog` solved by Clarabel (the fallback of [`cone_qp::Program::solve`]): primal and dual,
/// or `None` when Clarabel does not solve it either.
pub(crate) fn clarabel_solve(prog: &cone_qp::Program) -> Option<(Vec<f64>, Vec<f64>)> {
    let n = prog.n;
    let rows = prog.h.len();
    let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        for j in i..n {
            let v = prog.p[i * n + j];
            if v != 0.0 {
                pi.push(i);
                pj.push(j);
                pv.push(v);
            }
        }
    }
    let p = CscMatrix::new_from_triplets(n, n, pi, pj, pv);
    let (mut ai, mut aj, mut av) = (Vec::new(), Vec::new(), Vec::new());
    for r in 0..rows {
        for k in prog.start[r]..prog.start[r + 1] {
            ai.push(r);
            aj.push(prog.cols[k]);
            av.push(prog.vals[k]);
        }
    }
    let a = CscMatrix::new_from_triplets(rows, n, ai, aj, av);
    let mut cones = vec![SupportedConeT::NonnegativeConeT(prog.nonneg)];
    cones.extend((0..prog.socs).map(|_| SupportedConeT::SecondOrderConeT(3)));
    // Iterative refinement stays on: without it the static regularisation leaves residuals
    // of ~1e-5 on the linearised rows (the penalty entry of the cost amplifies it), and the
    // SQP stalls slightly infeasible.
    let settings = DefaultSettings::<f64> {
        verbose: false,
        max_iter: 100,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &prog.q, &a, &prog.h, &cones, settings).ok()?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            Some((solver.solution.x.clone(), solver.solution.z.clone()))
        }
        _ => None,
    }
}

struct Local {
    x: Vec<Vec2>,
    status: LocalStatus,
    iterations: usize,
    qp_solves: usize,
}

impl<'a> Problem<'a> {
    /// The problem of `req` with drones `free+1..` held; with `pinned`, the leader too is
    /// held, on the target.
    fn new(cfg: &'a PlannerConfig, req: &PlanRequest, pinned: bool) -> Self {
        let nd = req.current.len();
        let slots = req.free;
        let anchor = if slots < nd {
            req.current[slots]
        } else {
            cfg.ground_station
        };
        let mut held_cost = 0.0;
        for i in slots..nd {
            let next = req
                .current
                .get(i + 1)
                .copied()
                .unwrap_or(cfg.ground_station);
            held_cost += cfg.beta * (req.current[i] - next).norm_squared();
        }
        let pinned = pinned && slots > 0;
        let n = slots - usize::from(pinned);
        let var = |s: usize| if pinned { s.checked_sub(1) } else { Some(s) };
        let mut ends = Vec::new();
        for t in 0..slots {
            let a = var(t);
            let b = if t + 1 < slots { var(t + 1) } else { None };
            if a.is_some() || b.is_some() {
                ends.push((t, a, b));
            }
        }
        let mut k = vec![0.0; n * n];
        if !pinned && n > 0 {
            k[0] += 2.0 * cfg.alpha;
        }
        for &(_, a, b) in &ends {
            for i in [a, b].into_iter().flatten() {
                k[i * n + i] += 2.0 * cfg.beta;
            }
            if let (Some(a), Some(b)) = (a, b) {
                k[a * n + b] -= 2.0 * cfg.beta;
                k[b * n + a] -= 2.0 * cfg.beta;
            }
        }
        Self {
            cfg,
            target: req.target,
            slots,
            pinned,
            n,
            ends,
            anchor,
            held_cost,
            k,
        }
    }

    /// Position of chain slot `s` (`s == slots` is the anchor).
    fn slot_pos(&self, x: &[Vec2], s: usize) -> Vec2 {
        if s >= self.slots {
            self.anchor
        } else if self.pinned {
            if s == 0 { self.target } else { x[s - 1] }
        } else {
            x[s]
        }
    }

    /// The variables of a guess of the free drones (leader first): all of them, or all but
    /// the leader when pinned.
    fn vars_of(&self, guess: &[Vec2]) -> Vec<Vec2> {
        guess
            .get(usize::from(self.pinned)..)
            .unwrap_or_default()
            .to_vec()
    }

    fn full(&self, x: &[Vec2], req: &PlanRequest) -> Vec<Vec2> {
        let mut c: Vec<Vec2> = (0..self.slots).map(|s| self.slot_pos(x, s)).collect();
        c.extend_from_slice(&req.current[self.slots..]);
        c
    }

    fn cost(&self, x: &[Vec2]) -> f64 {
        let mut t = 0.0;
        for s in 0..self.slots {
            t += (self.slot_pos(x, s) - self.slot_pos(x, s + 1)).norm_squared();
        }
        let lead = self.slot_pos(x, 0) - self.target;
        self.cfg.alpha * lead.norm_squared() + self.cfg.beta * t + self.held_cost
    }

    /// The row of `source`, deferred when lazy ([`PlannerConfig::lazy_rows`]).
    fn slot(&self, source: Source, lower: f64) -> Slot {
        if self.cfg.lazy_rows {
            Slot::of(source, lower)
        } else {
            Slot::now(source.lin())
        }
    }

    fn eval(&self, x: &[Vec2]) -> Eval {
        let cfg = self.cfg;
        let n = self.n;
        let mut grad = vec![0.0; 2 * n];
        if !self.pinned && n > 0 {
            let lead = 2.0 * cfg.alpha * (x[0] - self.target);
            grad[0] += lead.x;
            grad[1] += lead.y;
        }
        let mut lins = Vec::new();
        let mut tethers = Vec::with_capacity(self.ends.len());
        let mut violation = 0.0_f64;
        for &(t, a, b) in &self.ends {
            let v = self.slot_pos(x, t) - self.slot_pos(x, t + 1);
            tethers.push(v);
            let g = 2.0 * cfg.beta * v;
            if let Some(i) = a {
                grad[2 * i] += g.x;
                grad[2 * i + 1] += g.y;
            }
            if let Some(j) = b {
                grad[2 * j] -= g.x;
                grad[2 * j + 1] -= g.y;
            }
            let len = v.norm();
            let u = if len > 1e-12 {
                v / len
            } else {
                Vec2::new(1.0, 0.0)
            };
            violation = violation.max(len - cfg.tether_max);
            let ends = usize::from(a.is_some()) + usize::from(b.is_some());
            lins.push(Slot::now(Lin {
                value: len - cfg.tether_min,
                a,
                ga: u,
                b,
                gb: -u,
                lipschitz: ends as f64 * std::f64::consts::SQRT_2,
            }));
        }
        for (i, &p) in x.iter().enumerate() {
            for e in &cfg.obstacles {
                let lower = (p - e.center()).norm() - e.bounding_radius() - cfg.delta;
                let clear = cfg.delta;
                lins.push(self.slot(Source::Point { i, p, e: *e, clear }, lower));
            }
        }
        for &(t, a, b) in &self.ends {
            let (p, q) = (self.slot_pos(x, t), self.slot_pos(x, t + 1));
            for e in &cfg.obstacles {
                let lower =
                    point_segment_distance(e.center(), p, q) - e.bounding_radius() - cfg.sigma;
                let clear = cfg.sigma;
                lins.push(self.slot(
                    Source::Segment {
                        a,
                        b,
                        p,
                        q,
                        e: *e,
                        clear,
                    },
                    lower,
                ));
            }
        }
        // A deferred constraint's lower bound is positive: it never adds to the violation.
        for l in &lins {
            violation = violation.max(-l.lower);
        }
        Eval {
            f: self.cost(x),
            grad,
            lins,
            tethers,
            violation,
        }
    }

    /// Tether vector `idx` of `ends` after the step `d`.
    fn tether_after(&self, e: &Eval, idx: usize, d: &[f64]) -> Vec2 {
        let (_, a, b) = self.ends[idx];
        let mut t = e.tethers[idx];
        if let Some(i) = a {
            t += Vec2::new(d[2 * i], d[2 * i + 1]);
        }
        if let Some(j) = b {
            t -= Vec2::new(d[2 * j], d[2 * j + 1]);
        }
        t
    }

    fn merit(&self, e: &Eval, mu: f64) -> f64 {
        e.f + mu * e.violation
    }

    /// The exact Hessian of the cost, `K (x) I2`, dense `2n x 2n` row-major.
    fn cost_hessian(&self) -> Vec<f64> {
        let n = self.n;
        let m = 2 * n;
        let mut h = vec![0.0; m * m];
        for i in 0..n {
            for j in 0..n {
                for c in 0..2 {
                    h[(2 * i + c) * m + 2 * j + c] = self.k[i * n + j];
                }
            }
        }
        h
    }

    /// Value of the model of the merit at step `d`, over the constraints `used`.
    fn model(&self, e: &Eval, hess: &[f64], used: &[usize], d: &[f64], mu: f64) -> f64 {
        let mut m = e.f + 0.5 * quad_form(hess, d);
        for (g, di) in e.grad.iter().zip(d) {
            m += g * di;
        }
        m + mu * self.model_violation(e, used, d)
    }

    /// Largest violation of the linearised constraints `used` and of the tether cones at step
    /// `d` (0 when they all hold).
    fn model_violation(&self, e: &Eval, used: &[usize], d: &[f64]) -> f64 {
        let mut viol = 0.0_f64;
        for &j in used {
            viol = viol.max(-e.lins[j].get().at(d));
        }
        for idx in 0..self.ends.len() {
            viol = viol.max(self.tether_after(e, idx, d).norm() - self.cfg.tether_max);
        }
        viol
    }

    /// The elastic QP of one SQP step within the box `|d_i| <= radius`. Returns the step
    /// and the constraints it used, or `None` if neither the dense solver nor Clarabel solved it.
    fn qp(&self, e: &Eval, hess: &[f64], radius: f64, mu: f64) -> Option<Qp> {
        let n = self.n;
        let nv = 2 * n;
        // Constraints that can become active within the box (a deferred one only once its
        // lower bound says it might: its exact value is never below it).
        let used: Vec<usize> = e
            .lins
            .iter()
            .enumerate()
            .filter(|(_, l)| {
                l.lower <= l.lipschitz * radius + 1e-6
                    && l.get().value <= l.lipschitz * radius + 1e-6
            })
            .map(|(j, _)| j)
            .collect();
        let ml = used.len();
        // Variables: the step (2n), then one elastic slack shared by every constraint (an
        // l-infinity penalty).
        let mut prog = cone_qp::Program::new(nv + 1);
        for i in 0..nv {
            prog.p[i * (nv + 1)..i * (nv + 1) + nv].copy_from_slice(&hess[i * nv..(i + 1) * nv]);
        }
        prog.q[..nv].copy_from_slice(&e.grad);
        prog.q[nv] = mu;
        // Rows G x + s = h: -J d - slack <= c per linearised constraint, the slack
        // nonnegative, the box; then per tether (tether_max + slack, v + d_a - d_b) in the
        // second-order cone.
        let mut entries: Vec<(usize, f64)> = Vec::with_capacity(5);
        for &j in &used {
            let l = e.lins[j].get();
            entries.clear();
            for (drone, g) in [(l.a, l.ga), (l.b, l.gb)] {
                if let Some(dr) = drone {
                    entries.push((2 * dr, -g[0]));
                    entries.push((2 * dr + 1, -g[1]));
                }
            }
            entries.push((nv, -1.0));
            prog.row(&entries, l.value);
        }
        prog.row(&[(nv, -1.0)], 0.0);
        for v in 0..nv {
            prog.row(&[(v, 1.0)], radius);
            prog.row(&[(v, -1.0)], radius);
        }
        prog.nonneg = prog.h.len();
        for (idx, &(_, ta, tb)) in self.ends.iter().enumerate() {
            prog.row(&[(nv, -1.0)], self.cfg.tether_max);
            for c in 0..2 {
                entries.clear();
                if let Some(i) = ta {
                    entries.push((2 * i + c, -1.0));
                }
                if let Some(j) = tb {
                    entries.push((2 * j + c, 1.0));
                }
                prog.row(&entries, e.tethers[idx][c]);
            }
        }
        prog.socs = self.ends.len();
        let (x, z) = match prog.solve() {
            Some(sol) => (sol.x, sol.z),
            None => clarabel_solve(&prog)?,
        };
        let d: Vec<f64> = x[..nv].iter().map(|v| v.clamp(-radius, radius)).collect();
        let lambda: Vec<f64> = z[..ml].iter().map(|z| z.max(0.0)).collect();
        let slack = x[nv..].iter().fold(0.0_f64, |m, v| m.max(*v));
        if d.iter().all(|v| v.is_finite()) {
            Some(Qp {
                d,
                used,
                lambda,
                slack,
            })
        } else {
            None
        }
    }

    /// Trust-region SQP from `start` (the free drones).
    fn solve(&self, start: &[Vec2]) -> Local {
        let mut qps = 0usize;
        if self.n == 0 {
            // Nothing to move (the pinned leader alone): the exact check decides.
            return Local {
                x: Vec::new(),
                status: LocalStatus::Converged,
                iterations: 0,
                qp_solves: 0,
            };
        }
        const FEAS_TOL: f64 = 1e-9;
        const STEP_TOL: f64 = 1e-7;
        const ETA: f64 = 0.1;
        const NEAR_FEASIBLE: f64 = 1e-4;
        let radius_max = 2.0 * self.cfg.tether_max;
        let mut x = start.to_vec();
        let mut e = self.eval(&x);
        let mut radius = 4.0_f64.min(radius_max);
        let mut hess = self.cost_hessian();
        let mu_max = self.cfg.penalty * 1e6;
        let mut mu = self.cfg.penalty;
        // Largest multiplier of the last QP whose slack vanished.
        let mut lambda_est = 0.0_f64;
        let mut it = 0;
        while it < self.cfg.max_iterations {
            it += 1;
            // Penalty steering (after Byrd, Nocedal and Waltz): near feasibility start from
            // twice the last multiplier estimate (a larger penalty there only causes the
            // Maratos effect); while the elastic QP keeps slack, raise the penalty by 10 until
            // the step achieves a tenth of the linearised-violation reduction that the largest
            // penalty would.
            if e.violation <= NEAR_FEASIBLE {
                mu = self.cfg.penalty.max(2.0 * lambda_est).min(mu_max);
            }
            qps += 1;
            let mut sol = self.qp(&e, &hess, radius, mu);
            if let Some(q) = &sol
                && q.slack > 1e-9
                && mu < mu_max
            {
                let zero = vec![0.0; q.d.len()];
                let v0 = self.model_violation(&e, &q.used, &zero);
                let best = self
                    .qp(&e, &hess, radius, mu_max)
                    .map(|b| self.model_violation(&e, &b.used, &b.d))
                    .unwrap_or(0.0);
                if v0 > FEAS_TOL && v0 - best <= 1e-9 + 1e-6 * v0 && radius >= 1e-3 {
                    // No step in the trust region reduces the linearised violation: a
                    // stationary point of the violation, locally infeasible.
                    return self.end(x, &e, FEAS_TOL, it, qps);
                }
                let mut vd = self.model_violation(&e, &q.used, &q.d);
                while vd - best > 0.1 * (v0 - best).max(0.0) + 1e-12 && mu < mu_max {
                    mu = (mu * 10.0).min(mu_max);
                    qps += 1;
                    sol = self.qp(&e, &hess, radius, mu);
                    match &sol {
                        Some(q) => vd = self.model_violation(&e, &q.used, &q.d),
                        None => break,
                    }
                }
            }
            if let Some(q) = &sol
                && q.slack <= 1e-9
            {
                let lmax = q.lambda.iter().fold(0.0_f64, |m, v| m.max(*v));
                lambda_est = lmax;
                mu = mu.max(2.0 * lmax).min(mu_max);
            }
            let phi = self.merit(&e, mu);
            let Some(Qp {
                d, used, lambda, ..
            }) = sol
            else {
                radius *= 0.25;
                if radius < 1e-9 {
                    return self.end(x, &e, FEAS_TOL, it, qps);
                }
                continue;
            };
            let step = d.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            let pred = phi - self.model(&e, &hess, &used, &d, mu);
            if step <= STEP_TOL || pred <= 1e-12 * (1.0 + phi.abs()) {
                return self.end(x, &e, FEAS_TOL, it, qps);
            }
            let trial: Vec<Vec2> = x
                .iter()
                .enumerate()
                .map(|(i, p)| p + Vec2::new(d[2 * i], d[2 * i + 1]))
                .collect();
            let mut et = self.eval(&trial);
            let mut rho = (phi - self.merit(&et, mu)) / pred;
            let mut trial = trial;
            let mut d = d;
            if rho < 0.75 && et.violation > 0.0 {
                // Second-order correction: the curvature of the active constraints made the
                // step infeasible (the Maratos effect); project it back onto them.
                if let Some(c) = self.correction(&e, &et, &used, &d) {
                    let dc: Vec<f64> = d.iter().zip(&c).map(|(a, b)| a + b).collect();
                    let tc: Vec<Vec2> = x
                        .iter()
                        .enumerate()
                        .map(|(i, p)| p + Vec2::new(dc[2 * i], dc[2 * i + 1]))
                        .collect();
                    let ec = self.eval(&tc);
                    let rc = (phi - self.merit(&ec, mu)) / pred;
                    if rc > rho {
                        rho = rc;
                        trial = tc;
                        et = ec;
                        d = dc;
                    }
                }
            }
            if rho >= ETA {
                self.bfgs(&mut hess, &e, &et, &used, &lambda, &d);
                x = trial;
                e = et;
            }
            if rho < 0.25 {
                radius = 0.25 * step;
            } else if rho > 0.75 && step > 0.99 * radius {
                radius = (2.0 * radius).min(radius_max);
            }
            if radius < 1e-9 {
                return self.end(x, &e, FEAS_TOL, it, qps);
            }
        }
        Local {
            status: LocalStatus::IterationLimit,
            x,
            iterations: it,
            qp_solves: qps,
        }
    }

    /// Second-order correction `c`: the least-norm step with `J_A c = -c_A(x + d)` for the
    /// constraints `A` that the QP step `d` made active (linearised value within 1e-7 of 0,
    /// tether cones within 1e-7 of `tether_max`), with `J_A` their gradients at `x`: it moves
    /// them back onto their boundary.
    fn correction(&self, e: &Eval, et: &Eval, used: &[usize], d: &[f64]) -> Option<Vec<f64>> {
        let m = d.len();
        let mut rows: Vec<(Vec<f64>, f64)> = Vec::new();
        for &j in used {
            let l = e.lins[j].get();
            if l.at(d).abs() <= 1e-7 {
                rows.push((l.dense(m), -et.lins[j].get().value));
            }
        }
        for (idx, &(_, a, b)) in self.ends.iter().enumerate() {
            let len = e.tethers[idx].norm();
            if self.tether_after(e, idx, d).norm() >= self.cfg.tether_max - 1e-7 && len > 1e-12 {
                // c(x) = tether_max - |v| >= 0, gradient -u at the leader-side end.
                let u = e.tethers[idx] / len;
                let cone = Lin {
                    value: 0.0,
                    a,
                    ga: -u,
                    b,
                    gb: u,
                    lipschitz: 0.0,
                };
                rows.push((
                    cone.dense(m),
                    -(self.cfg.tether_max - et.tethers[idx].norm()),
                ));
            }
        }
        if rows.is_empty() || rows.len() > m {
            return None;
        }
        let k = rows.len();
        let jj = nalgebra::DMatrix::from_fn(k, k, |a, b| {
            rows[a]
                .0
                .iter()
                .zip(&rows[b].0)
                .map(|(x, y)| x * y)
                .sum::<f64>()
                + if a == b { 1e-12 } else { 0.0 }
        });
        let rhs = nalgebra::DVector::from_fn(k, |a, _| rows[a].1);
        let w = jj.cholesky()?.solve(&rhs);
        let c: Vec<f64> = (0..m)
            .map(|i| (0..k).map(|a| rows[a].0[i] * w[a]).sum())
            .collect();
        if c.iter().all(|v| v.is_finite()) {
            Some(c)
        } else {
            None
        }
    }

    /// Damped BFGS update (Powell) of the Hessian of the Lagrangian of the linearised
    /// constraints (the tether cones are exact in the QP and need no curvature).
    fn bfgs(
        &self,
        hess: &mut [f64],
        e0: &Eval,
        e1: &Eval,
        used: &[usize],
        lambda: &[f64],
        s: &[f64],
    ) {
        let m = s.len();
        let mut y: Vec<f64> = e1.grad.iter().zip(&e0.grad).map(|(a, b)| a - b).collect();
        for (&j, &lam) in used.iter().zip(lambda) {
            if lam == 0.0 {
                continue;
            }
            let (g0, g1) = (e0.lins[j].get().dense(m), e1.lins[j].get().dense(m));
            for i in 0..m {
                y[i] -= lam * (g1[i] - g0[i]);
            }
        }
        let bs: Vec<f64> = (0..m)
            .map(|i| (0..m).map(|j| hess[i * m + j] * s[j]).sum())
            .collect();
        let sbs: f64 = s.iter().zip(&bs).map(|(a, b)| a * b).sum();
        let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
        if sbs.is_nan() || sbs <= 1e-16 {
            return;
        }
        let theta = if sy >= 0.2 * sbs {
            1.0
        } else {
            0.8 * sbs / (sbs - sy)
        };
        let r: Vec<f64> = y
            .iter()
            .zip(&bs)
            .map(|(yi, bi)| theta * yi + (1.0 - theta) * bi)
            .collect();
        let sr: f64 = s.iter().zip(&r).map(|(a, b)| a * b).sum();
        if sr.is_nan() || sr <= 1e-16 || !r.iter().all(|v| v.is_finite()) {
            return;
        }
        for i in 0..m {
            for j in 0..m {
                hess[i * m + j] += r[i] * r[j] / sr - bs[i] * bs[j] / sbs;
            }
        }
        // Keep it exactly symmetric.
        for i in 0..m {
            for j in 0..i {
                let a = 0.5 * (hess[i * m + j] + hess[j * m + i]);
                hess[i * m + j] = a;
                hess[j * m + i] = a;
            }
        }
    }

    fn end(&self, x: Vec<Vec2>, e: &Eval, feas_tol: f64, it: usize, qps: usize) -> Local {
        let status = if e.violation <= feas_tol {
            LocalStatus::Converged
        } else {
            LocalStatus::Stalled
        };
        Local {
            x,
            status,
            iterations: it,
            qp_solves: qps,
        }
    }

    fn report(&self, kind: StartKind, req: &PlanRequest, local: &Local) -> StartReport {
        let configuration = self.full(&local.x, req);
        let feasible = violations(self.cfg, &configuration, req.free).is_empty();
        StartReport {
            kind,
            pinned: self.pinned,
            status: local.status,
            feasible,
            cost: configuration_cost(self.cfg, &configuration, req.target),
            leader_error: (configuration[0] - req.target).norm(),
            iterations: local.iterations,
            qp_solves: local.qp_solves,
            configuration,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Starts

/// The guesses of `kinds` (free drones only), duplicates (within 1e-9 m) dropped.
fn start_set_of(
    problem: &Problem,
    current: &[Vec2],
    kinds: &[StartKind],
) -> Vec<(StartKind, Vec<Vec2>)> {
    let n = problem.n;
    let cfg = problem.cfg;
    let anchor = problem.anchor;
    let target = problem.target;
    let clear = cfg.delta.max(cfg.sigma);
    let mut grid: Option<Grid> = None;
    let mut paths: Vec<(Inflation, Option<Vec<Vec2>>)> = Vec::new();
    let mut path_for = |inf: Inflation| -> Option<Vec<Vec2>> {
        if let Some((_, p)) = paths.iter().find(|(i, _)| *i == inf) {
            return p.clone();
        }
        let g =
            grid.get_or_insert_with(|| Grid::new(anchor, target, Inflation::Wide.radius(clear)));
        let p = g.path(cfg, anchor, target, inf.radius(clear));
        paths.push((inf, p.clone()));
        p
    };
    let mut out: Vec<(StartKind, Vec<Vec2>)> = Vec::new();
    for &kind in kinds {
        let guess = match kind {
            StartKind::Current => Some(current.to_vec()),
            StartKind::LeaderOnTarget => {
                let mut lot = current.to_vec();
                lot[0] = target;
                Some(lot)
            }
            StartKind::StraightLine => Some(along(&[anchor, target], n)),
            StartKind::ZigZag(left) => Some(zigzag(anchor, target, n, 1.1 * cfg.tether_min, left)),
            StartKind::GridArc(inf) => path_for(inf).map(|p| along(&p, n)),
            StartKind::GridCorners(inf) => path_for(inf).map(|p| at_corners(&p, n)),
            StartKind::GridShifted(inf) => path_for(inf).map(|p| corners_shifted(&p, n)),
        };
        if let Some(s) = guess {
            let dup = out
                .iter()
                .any(|(_, o)| o.iter().zip(&s).all(|(a, b)| (a - b).norm() <= 1e-9));
            if !dup && s.len() == n {
                out.push((kind, s));
            }
        }
    }
    out
}

/// `n` points from `anchor` to `target` (leader on it, first) whose consecutive distances are
/// all `len` (or `|target - anchor| / n` if larger): every other point is offset sideways.
fn zigzag(anchor: Vec2, target: Vec2, n: usize, len: f64, left: bool) -> Vec<Vec2> {
    let d = target - anchor;
    let dist = d.norm();
    let u = if dist > 1e-12 {
        d / dist
    } else {
        Vec2::new(1.0, 0.0)
    };
    let perp = Vec2::new(-u.y, u.x) * if left { 1.0 } else { -1.0 };
    let step = dist / n as f64;
    let h = (len * len - step * step).max(0.0).sqrt();
    // Points k = 1..n from the anchor; the offset alternates so that the last (the leader) is
    // on the line: point k is offset when n - k is odd.
    (0..n)
        .map(|i| {
            let k = n - i;
            let off = if (n - k) % 2 == 1 { h } else { 0.0 };
            anchor + u * (step * k as f64) + perp * off
        })
        .collect()
}

/// `n` points on the polyline `path` (anchor to target), leader (on the target) first: one on
/// each interior corner, the rest splitting the longest pieces; [`along`] when there are more
/// corners than `n - 1`.
fn at_corners(path: &[Vec2], n: usize) -> Vec<Vec2> {
    let arcs = corner_arcs(path, n);
    arcs.iter().map(|&a| point_at(path, a)).collect()
}

/// The corner placement of [`at_corners`] with every drone but the leader moved halfway
/// along the path toward the next drone (toward the target): a chain bends at its drones,
/// and the best bend is often past the path's corner.
fn corners_shifted(path: &[Vec2], n: usize) -> Vec<Vec2> {
    let arcs = corner_arcs(path, n);
    (0..n)
        .map(|k| {
            let a = if k == 0 {
                arcs[0]
            } else {
                0.5 * (arcs[k] + arcs[k - 1])
            };
            point_at(path, a)
        })
        .collect()
}

/// Arc lengths from the anchor of the corner placement, leader (the whole length) first.
fn corner_arcs(path: &[Vec2], n: usize) -> Vec<f64> {
    let lens: Vec<f64> = path.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
    let total: f64 = lens.iter().sum();
    let interior = path.len().saturating_sub(2);
    if path.len() < 2 || interior + 1 > n {
        return (0..n).map(|k| total * (n - k) as f64 / n as f64).collect();
    }
    let mut pieces = vec![1usize; lens.len()];
    for _ in 0..(n - 1 - interior) {
        let mut best = 0;
        for i in 1..lens.len() {
            if lens[i] / pieces[i] as f64 > lens[best] / pieces[best] as f64 {
                best = i;
            }
        }
        pieces[best] += 1;
    }
    let mut arcs = Vec::with_capacity(n);
    let mut start = 0.0;
    for i in 0..lens.len() {
        for k in 1..=pieces[i] {
            arcs.push(start + lens[i] * (k as f64 / pieces[i] as f64));
        }
        start += lens[i];
    }
    if let Some(last) = arcs.last_mut() {
        *last = total;
    }
    arcs.reverse();
    arcs
}

/// The point at arc length `s` from the start of the polyline `path` (clamped to its ends).
fn point_at(path: &[Vec2], s: f64) -> Vec2 {
    let mut rest = s.max(0.0);
    for w in path.windows(2) {
        let l = (w[1] - w[0]).norm();
        if rest <= l {
            let t = if l > 0.0 { rest / l } else { 0.0 };
            return w[0] + (w[1] - w[0]) * t;
        }
        rest -= l;
    }
    path.last().copied().unwrap_or(Vec2::zeros())
}

/// `n` points on the polyline `path` (from the anchor to the target) at equal arc length,
/// leader (on the target) first, the last one `1/n` of the way from the anchor.
fn along(path: &[Vec2], n: usize) -> Vec<Vec2> {
    let total: f64 = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    (0..n)
        .map(|k| point_at(path, total * (n - k) as f64 / n as f64))
        .collect()
}

/// A distance grid over the box around the anchor and the target: the signed distance from
/// each cell centre to the nearest known ellipse, capped at `cap` (exact below it).
struct Grid {
    lo: Vec2,
    h: f64,
    nx: usize,
    ny: usize,
    cap: f64,
    /// Per cell, NaN until computed.
    dist: std::cell::RefCell<Vec<f64>>,
}

impl Grid {
    /// 0.25 m cells (coarser if the box would exceed 40 000 cells), `4 + cap` m of margin.
    fn new(from: Vec2, to: Vec2, cap: f64) -> Self {
        let margin = 4.0 + cap;
        let lo = Vec2::new(from.x.min(to.x) - margin, from.y.min(to.y) - margin);
        let hi = Vec2::new(from.x.max(to.x) + margin, from.y.max(to.y) + margin);
        let mut h = 0.25;
        while ((hi.x - lo.x) / h) * ((hi.y - lo.y) / h) > 40_000.0 {
            h *= 1.5;
        }
        let nx = ((hi.x - lo.x) / h).ceil() as usize + 1;
        let ny = ((hi.y - lo.y) / h).ceil() as usize + 1;
        Self {
            lo,
            h,
            nx,
            ny,
            cap,
            dist: std::cell::RefCell::new(vec![f64::NAN; nx * ny]),
        }
    }

    /// The capped distance of cell `c`, computed on first use (A* visits a fraction of the box).
    fn dist_at(&self, cfg: &PlannerConfig, c: usize) -> f64 {
        let mut dist = self.dist.borrow_mut();
        if dist[c].is_nan() {
            let p = self.center(c);
            let mut d = self.cap;
            for e in &cfg.obstacles {
                // The centre distance less the bounding radius is a lower bound on the signed
                // distance: an ellipse whose bound is not below `d` cannot lower it.
                if (p - e.center()).norm() - e.bounding_radius() < d {
                    d = d.min(e.signed_distance(p));
                }
            }
            dist[c] = d;
        }
        dist[c]
    }

    fn center(&self, c: usize) -> Vec2 {
        Vec2::new(
            self.lo.x + (c % self.nx) as f64 * self.h,
            self.lo.y + (c / self.nx) as f64 * self.h,
        )
    }

    fn cell(&self, p: Vec2) -> usize {
        let i = (((p.x - self.lo.x) / self.h).round().max(0.0) as usize).min(self.nx - 1);
        let j = (((p.y - self.lo.y) / self.h).round().max(0.0) as usize).min(self.ny - 1);
        j * self.nx + i
    }

    /// 8-connected A* from `from` to `to` through cells at least `inflate` from every
    /// ellipse (the end cells always allowed), then shortcut by line of sight keeping
    /// `0.9 * inflate` from every ellipse. `None` when the goal is walled off.
    fn path(&self, cfg: &PlannerConfig, from: Vec2, to: Vec2, inflate: f64) -> Option<Vec<Vec2>> {
        let (nx, ny, h) = (self.nx, self.ny, self.h);
        let (s, g) = (self.cell(from), self.cell(to));
        let gpos = self.center(g);
        let mut cost = vec![f64::INFINITY; nx * ny];
        let mut prev = vec![usize::MAX; nx * ny];
        let mut heap = BinaryHeap::new();
        cost[s] = 0.0;
        // Keys: non-negative finite f64 bits order like the values; the cell index breaks ties.
        heap.push(Reverse(((self.center(s) - gpos).norm().to_bits(), s)));
        while let Some(Reverse((_, c))) = heap.pop() {
            if c == g {
                break;
            }
            let (ci, cj) = ((c % nx) as i64, (c / nx) as i64);
            for (di, dj) in [
                (1, 0),
                (-1, 0),
                (0, 1),
                (0, -1),
                (1, 1),
                (1, -1),
                (-1, 1),
                (-1, -1),
            ] {
                let (ni, nj) = (ci + di, cj + dj);
                if ni < 0 || nj < 0 || ni >= nx as i64 || nj >= ny as i64 {
                    continue;
                }
                let nc = nj as usize * nx + ni as usize;
                if nc != g && self.dist_at(cfg, nc) < inflate {
                    continue;
                }
                let step = if di != 0 && dj != 0 {
                    h * std::f64::consts::SQRT_2
                } else {
                    h
                };
                let nd = cost[c] + step;
                if nd < cost[nc] {
                    cost[nc] = nd;
                    prev[nc] = c;
                    heap.push(Reverse((
                        (nd + (self.center(nc) - gpos).norm()).to_bits(),
                        nc,
                    )));
                }
            }
        }
        if !cost[g].is_finite() {
            return None;
        }
        let mut cells = vec![g];
        while let Some(&c) = cells.last() {
            if c == s || cells.len() > nx * ny {
                break;
            }
            cells.push(prev[c]);
        }
        cells.reverse();
        let mut pts: Vec<Vec2> = cells.iter().map(|&c| self.center(c)).collect();
        pts[0] = from;
        if let Some(last) = pts.last_mut() {
            *last = to;
        }
        // Line-of-sight shortcut, scanning forward from each kept point.
        let clear = 0.9 * inflate;
        let visible = |a: Vec2, b: Vec2| {
            cfg.obstacles.iter().all(|e| {
                point_segment_distance(e.center(), a, b) > e.bounding_radius() + clear
                    || e.segment_distance(a, b) >= clear
            })
        };
        let mut out = vec![pts[0]];
        let mut i = 0;
        while i + 1 < pts.len() {
            let mut j = i + 1;
            while j + 1 < pts.len() && visible(pts[i], pts[j + 1]) {
                j += 1;
            }
            out.push(pts[j]);
            i = j;
        }
        Some(out)
    }
}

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

mod cone_qp;

#[cfg(test)]
mod tests;
