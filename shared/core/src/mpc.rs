//! The MPC path follower (thesis 3.32-3.33) with the recursive-feasibility fallback of the
//! path-following algorithm in 3.4.4, for any number of drones, as one sparse conic program
//! solved by Clarabel.
//!
//! Decision variables `z = [u(0) .. u(N-1) | x(1) .. x(N)]`, `u(j)` the position references of
//! every drone (2 Nd) and `x(j)` the stacked states (4 Nd, `[P1 V1 P2 V2 ..]`).
//!
//! Constraints:
//! - dynamics (3.32b) with the exact ZOH model, `x(0)` the measured state (3.32c);
//! - the applied interval `[0, Ts]` is constrained **exactly at every physics substep**: the
//!   velocity and acceleration bounds (3.47-3.48) become an interval for each component of
//!   `u(0)`, the polygon constraints one half-plane per polygon edge on `u(0)`, and a tether
//!   that could reach `tether_max` within the tick gets one second-order cone per substep. What
//!   the plant does during the tick therefore satisfies every bound, not only the samples;
//! - at the predicted samples `j = 1..N`: velocity bounds, acceleration bounds at the start of
//!   each interval, the polygons with the visibility rule of 3.4.4 in our numbering (drone `i`
//!   in the polygons of both of its tethers, so both ends of every tether lie in that tether's
//!   convex polygon and the whole tether does), the minimum distance between consecutive
//!   drones (3.32h) linearised around the shifted previous plan (a conservative half-plane:
//!   `n . (p_i - p_{i+1}) >= d_min` with `|n| = 1` implies `|p_i - p_{i+1}| >= d_min`), every
//!   tether no longer than `tether_max` (second-order cones, beyond the thesis), and terminal
//!   rest (3.32j);
//! - a box around each drone's current position per step (`v_max t + 0.3` per axis) that
//!   never binds in practice and makes pruning far polygon edges exact.
//!
//! Cost (3.33): `sum_j sum_i q |p_i(j) - g_i|^2 + t_u sum_j |u(j) - u(j-1)|^2`, with `u(-1)` the
//! reference applied at the previous tick (the current position at the first tick, 3.44).

use crate::Vec2;
use crate::geometry::{ConvexPolygon, Halfspace};
use crate::model::{DroneModel, DroneState};
use crate::scenario::Scenario;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{Matrix4, Matrix4x2};
use serde::{Deserialize, Serialize};
use std::f64::consts::SQRT_2;

/// Static configuration of the MPC.
#[derive(Clone, Debug)]
pub struct MpcConfig {
    /// Number of drones.
    pub nd: usize,
    /// Prediction horizon N.
    pub horizon: usize,
    /// Sampling time, s.
    pub ts: f64,
    /// Low-level closed-loop model.
    pub model: DroneModel,
    /// Physics substeps per tick at which the applied interval is constrained.
    pub substeps: usize,
    /// Velocity bound per axis.
    pub v_max: f64,
    /// Acceleration bound per axis.
    pub a_max: f64,
    /// Minimum distance between consecutive drones.
    pub d_min: f64,
    /// Maximum tether length.
    pub tether_max: f64,
    /// Tracking weight Q.
    pub q_weight: f64,
    /// Input-rate weight T_u.
    pub tu_weight: f64,
    /// Ground-station position.
    pub ground_station: Vec2,
    /// Margin by which the solver's bounds are tightened, so that solver tolerance never shows
    /// as a violation in the audit.
    pub margin: f64,
    /// Extra margin, m, of the predicted positions (j >= 1) inside their polygons: room to
    /// stop that keeps the next tick's exact interval feasible.
    pub predicted_margin: f64,
    /// m, the robust margin added to `d_min` at the predicted samples (`[params] d_margin`).
    pub d_margin: f64,
    /// m, the robust margin taken off `tether_max` (the same uncertainty of two neighbours'
    /// distance as `d_margin`, [`RobustMargins::tether`]); 0 on the noise-free model.
    pub tether_margin: f64,
    /// m/s, the velocity estimate's error at 3 sigma (`3 velocity_noise_std`; 0 on the
    /// noise-free plant): the tail's filter takes a drone for heading out of an edge only when
    /// it moves out faster than this.
    pub velocity_noise: f64,
    /// m, the position estimate's error at 3 sigma (`3 state_noise_std`; 0 on the noise-free
    /// plant): the tail's filter does not brake hardest a drone whose exit, braked gently, the
    /// estimate could not tell from noise.
    pub position_noise: f64,
    /// Instants inside each predicted interval at which the polygons are also imposed.
    pub inner_samples: usize,
    /// m, the distance every drone but drone Nd keeps from the GS at the predicted samples
    /// (ours: the GS is a vehicle of `drone_radius` as the drones are, and the two discs keep
    /// `clearance_margin` between the samples too; drone Nd keeps `d_min`, its tether's
    /// other end).
    pub gs_keep_out: f64,
    /// Solve the condensed program (states eliminated through the model, only the inputs are
    /// variables) rather than the sparse one (states and inputs, dynamics as equalities). Both
    /// describe the same problem; the sparse one has far fewer nonzeros and solves faster for
    /// N = 5, so it is the default.
    pub condensed: bool,
}

impl MpcConfig {
    /// The configuration of a scenario.
    pub fn from_scenario(s: &Scenario) -> Self {
        let p = &s.params;
        let rm = robust_margins(s);
        Self {
            nd: s.nd(),
            horizon: p.horizon,
            ts: p.ts,
            model: DroneModel::new(p.k_pos, p.k_vel),
            substeps: (p.ts / p.substep).ceil().max(1.0) as usize,
            v_max: p.v_max - rm.v,
            a_max: p.a_max - rm.a,
            d_min: p.d_min,
            d_margin: rm.d,
            tether_margin: rm.tether,
            velocity_noise: 3.0 * s.plant.velocity_noise_std.max(0.0),
            position_noise: 3.0 * s.plant.state_noise_std.max(0.0),
            tether_max: p.tether_max,
            q_weight: p.q_weight,
            tu_weight: p.tu_weight,
            ground_station: s.ground_station,
            margin: 1e-5,
            // Between two samples a trajectory leaves the chord between them by at most
            // a_max ts^2 / 8 (6.25 cm with table 4.2): predicted positions that keep this much
            // room inside their polygons keep the next tick's exactly constrained interval
            // inside too, without constraining instants between the samples.
            predicted_margin: p.a_max * p.ts * p.ts / 8.0,
            inner_samples: 0,
            // The two discs apart by clearance_margin at every instant: the predicted samples
            // keep R with R^2 = (2 r + margin + a_max ts^2 / 8)^2 + (v ts / sqrt 2)^2 (a chord
            // of at most |v| ts = sqrt 2 v_max ts between two samples at R passes no nearer
            // than its half-length allows, and the trajectory leaves the chord by at most
            // a_max ts^2 / 8): 0.71 m with table 4.2.
            gs_keep_out: (2.0 * p.drone_radius + p.clearance_margin + p.a_max * p.ts * p.ts / 8.0)
                .hypot(p.v_max * p.ts / SQRT_2),
            // Measured on thesis-known: the sparse program solves faster (fewer nonzeros).
            condensed: false,
        }
    }
}

/// How much the MPC tightens its bounds against model and estimate error (`[params]`
/// `v_margin`, `a_margin`, `d_margin`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RobustMargins {
    /// m/s, off `v_max`.
    pub v: f64,
    /// m/s^2, off `a_max`.
    pub a: f64,
    /// m, added to `d_min`.
    pub d: f64,
    /// m, taken off `tether_max` at the predicted samples and over the applied interval: two
    /// neighbours' distance is uncertain by as much as `d` either way. 0 without noise or
    /// mismatch.
    pub tether: f64,
    /// m, added to the clearance the free space keeps from every reading: the readings are
    /// placed from the estimated position with noisy ranges, so the true surface may be
    /// nearer by the range error plus the position error, taken at 3 sigma
    /// (`3 sqrt(s_r^2 + 2 s_p^2)`). 0 without noise.
    pub clearance: f64,
}

/// The margins in force for a scenario: each `[params]` margin as given, or, when negative,
/// derived from `[plant]` (docs/plant.md, "Margins"):
///
/// - the state estimate: the MPC bounds the velocity and acceleration it predicts from the
///   estimate, so the true ones differ by the estimate error, taken at 3 sigma (`3 s_v` for the
///   velocity, `k_v (k_p 3 s_p + 3 s_v)` for the acceleration of (2.11)), and two neighbours'
///   distance by `3 sqrt(2) s_p`;
/// - the tethered plant: the pull of one taut tether that the disturbance observer has not
///   yet learnt (a tether coming taut or going slack; the steady pulls it has learnt),
///   `tension_ref / drone_mass` (the leader carries no winch), adds to the acceleration and
///   closes two neighbours by its effect over one tick, `(tension_ref / drone_mass) ts^2 / 2`;
///   and [`TETHERED_V_ALLOWANCE`] comes off `v_max`.
///
/// The noise-free control-oriented plant is the model itself: every margin is 0 and the
/// results are those of the thesis's setting.
pub fn robust_margins(s: &Scenario) -> RobustMargins {
    let p = &s.params;
    let pl = &s.plant;
    let sp = pl.state_noise_std.max(0.0);
    let sv = pl.velocity_noise_std.max(0.0);
    let mut auto = RobustMargins {
        v: 3.0 * sv,
        a: p.k_vel * (p.k_pos * 3.0 * sp + 3.0 * sv),
        d: 3.0 * SQRT_2 * sp,
        tether: 0.0,
        clearance: 0.0,
    };
    let sr = s.lidar.noise_std.max(0.0);
    let reading = 3.0 * (sr * sr + 2.0 * sp * sp).sqrt();
    if pl.model == crate::scenario::PlantModel::Tethered {
        // The lightest a drone can be: the vehicle alone (the leader carries no winch).
        let pull = pl.tension_ref.max(0.0) / pl.drone_mass.max(1e-3);
        auto.a += pull;
        auto.v += TETHERED_V_ALLOWANCE;
        auto.d += 0.5 * pull * p.ts * p.ts;
    }
    // A margin given in the file is checked against half its bound when the scenario is
    // read; a derived one (huge noise) is capped there.
    let pick = |given: f64, derived: f64, bound: f64| {
        if given >= 0.0 {
            given
        } else {
            derived.min(0.5 * bound)
        }
    };
    RobustMargins {
        v: pick(p.v_margin, auto.v, p.v_max),
        a: pick(p.a_margin, auto.a, p.a_max),
        d: pick(p.d_margin, auto.d, f64::INFINITY),
        // Never within 5 cm of what the planner keeps below tether_max at its configurations
        // ([`crate::planner::PLANNER_TETHER_MARGIN`]), so that goals stay reachable.
        tether: auto.d.min(crate::planner::PLANNER_TETHER_MARGIN - 0.05),
        clearance: if reading.is_finite() { reading } else { 0.0 },
    }
}

/// How [`Mpc::filtered`]'s nearest safe reference treats the tethers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tethers {
    /// Every tether within `tether_max` over the applied interval (cones).
    Hard,
    /// The same cones, each tether allowed to stretch by a penalised slack: the least stretch
    /// the polygons allow.
    Soft,
    /// No tether constraint.
    Ignored,
}

/// How the filter's program treats `d_min` at the end of the tick ([`Mpc::nearest_safe_with`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Apart {
    /// Not constrained.
    Ignored,
    /// Every pair at least `min(d_min + d_margin, distance now)` apart.
    Hard,
    /// The same rows, each with a penalised slack: the least shortfall the tethers and the
    /// polygons allow.
    Soft,
}

/// Cost per metre of a pair's shortfall below `d_min` at the end of the tick in the filter's
/// soft rows: an exact penalty too, below [`SOFT_TETHER_WEIGHT`] (a tether's stretch costs
/// more than a shortfall of `d_min`, as the hierarchy orders them).
const SOFT_APART_WEIGHT: f64 = 10.0;

/// Cost per metre of a tether's stretch beyond `tether_max` in the filter's soft branch,
/// against the squared move of the references (m^2): a centimetre of stretch costs as much as
/// moving the references by a metre, so the filter stretches a tether only as far as keeping
/// the drones in their polygons needs.
const SOFT_TETHER_WEIGHT: f64 = 100.0;

/// m/s off `v_max` on the tethered plant: the low-level controller overshoots the velocity
/// the model predicts by a little when a tether's pull changes (3.4e-5 m/s above `v_max` on
/// thesis-unknown-blocked-tethered without noise and without this allowance).
pub const TETHERED_V_ALLOWANCE: f64 = 0.06;

/// Everything the MPC needs at tick k.
#[derive(Clone, Copy, Debug)]
pub struct MpcInput<'a> {
    /// Measured state of every drone, leader first.
    pub states: &'a [DroneState],
    /// Goal of every drone (x_g).
    pub goals: &'a [Vec2],
    /// The safe set S(k): one polygon per tether (tether Nd joins drone Nd and the GS).
    pub polygons: &'a [ConvexPolygon],
    /// m per polygon, how much deeper than its edges the drones of that pair keep at the
    /// predicted samples: the full clearance minus the clearance the polygon was built with
    /// ([`crate::freespace::PairPolygon::inset`]; non-zero for a reduced pair). Empty: all 0.
    pub insets: &'a [f64],
}

/// A predicted plan: `inputs[j][i]` is `u_i(j|k)`, `states[j][i]` is `x_i(j|k)`, j = 0..N.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// N inputs per drone.
    pub inputs: Vec<Vec<[f64; 2]>>,
    /// N + 1 states per drone (`[px, py, vx, vy]`), the first the measured one.
    pub states: Vec<Vec<[f64; 4]>>,
}

impl Plan {
    /// The plan one tick later: drop the first step and append rest at the last position.
    pub fn shifted(&self) -> Plan {
        let mut inputs: Vec<Vec<[f64; 2]>> = self.inputs.iter().skip(1).cloned().collect();
        let mut states: Vec<Vec<[f64; 4]>> = self.states.iter().skip(1).cloned().collect();
        if let Some(last) = states.last().cloned() {
            inputs.push(last.iter().map(|s| [s[0], s[1]]).collect());
            states.push(last.iter().map(|s| [s[0], s[1], 0.0, 0.0]).collect());
        }
        Plan { inputs, states }
    }

    /// Predicted position of drone `i` at step `j`.
    pub fn position(&self, j: usize, i: usize) -> Vec2 {
        let s = self.states[j][i];
        Vec2::new(s[0], s[1])
    }
}

/// Which branch of the algorithm of 3.4.4 produced the reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MpcOutcome {
    /// The FHOCP with S(k) was solved.
    Solved,
    /// S(k) was infeasible; the FHOCP with the last feasible set S(k_) was solved.
    LastFeasibleSet,
    /// Both failed; the shifted tail of the last plan (which ends at rest) was applied.
    Tail,
    /// No plan exists yet and nothing could be solved: every drone holds its position.
    Hold,
}

/// The MPC's answer at tick k.
#[derive(Clone, Debug)]
pub struct MpcOutput {
    /// `u(0|k)` of every drone: the position references applied to the plant.
    pub references: Vec<Vec2>,
    /// The whole predicted plan.
    pub plan: Plan,
    /// Which branch produced it.
    pub outcome: MpcOutcome,
    /// Conic programs solved this tick.
    pub solves: usize,
    /// How the tick's first conic program ended.
    pub status: SolveStatus,
}

/// How the first conic program of a tick ended ([`MpcOutput::status`]; its text is the
/// `Display`).
#[derive(Clone, Debug, PartialEq)]
pub enum SolveStatus {
    /// Clarabel's own status (`Solved`, `AlmostSolved`, `PrimalInfeasible`, `MaxIterations`,
    /// ...).
    Solver(SolverStatus),
    /// Infeasible with the full `d_min` margin, solved with the margin phased in.
    MarginPhased,
    /// Not solved: a polygon of S(k) is not safe.
    UnsafeSet,
    /// Not solved: the tick had no fresh data ([`Mpc::fallback`]).
    NoData,
    /// Clarabel refused the settings.
    InvalidSettings,
    /// Clarabel refused the program (its message).
    SetupFailed(String),
    /// The solver reported success with a non-finite solution.
    NonFinite,
}

impl std::fmt::Display for SolveStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SolveStatus::Solver(s) => write!(f, "{s:?}"),
            SolveStatus::MarginPhased => f.write_str("solved with the d_min margin phased in"),
            SolveStatus::UnsafeSet => f.write_str("not solved: a polygon of S(k) is not safe"),
            SolveStatus::NoData => f.write_str("not solved"),
            SolveStatus::InvalidSettings => f.write_str("invalid settings"),
            SolveStatus::SetupFailed(e) => write!(f, "setup failed: {e}"),
            SolveStatus::NonFinite => f.write_str("non-finite solution"),
        }
    }
}

/// Counters over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MpcStats {
    /// Ticks at which the reference did not come from the FHOCP with the current S(k).
    pub fallback_ticks: u64,
    /// Ticks at which the FHOCP with S(k) was infeasible.
    pub infeasible_ticks: u64,
    /// Ticks at which the tail of the last plan was applied.
    pub tail_ticks: u64,
    /// Tail ticks at which the tail's first reference would have stretched a tether beyond
    /// `tether_max` and the safety filter replaced it.
    #[serde(default)]
    pub filtered_ticks: u64,
    /// Ticks at which S(k) was not solved with because a polygon failed the free space's
    /// checks (a blocked pair, or a reading nearer than the clearance): counted in
    /// `fallback_ticks`, not in `infeasible_ticks`.
    #[serde(default)]
    pub unsafe_set_ticks: u64,
    /// Ticks solved with S(k) only once the robust margin on `d_min` was phased in: some pair
    /// (or drone Nd and the GS) was closer than `d_min + d_margin` and the program with the
    /// whole margin at every sample was infeasible (see [`Mpc::step_checked`]).
    #[serde(default)]
    pub margin_phased_ticks: u64,
    /// The first of those ticks (counted from the MPC's first step).
    #[serde(default)]
    pub first_margin_phased_tick: Option<u64>,
    /// The longest run of consecutive ticks whose reference did not come from a program solved
    /// with S(k) (fallback ticks in a row).
    #[serde(default)]
    pub longest_fallback_streak: u64,
}

/// The MPC stage: configuration plus the internal state of 3.49 (last feasible set, last plan,
/// last applied reference).
#[derive(Clone, Debug)]
pub struct Mpc {
    cfg: MpcConfig,
    tick_f: Matrix4<f64>,
    tick_g: Matrix4x2<f64>,
    sub: Vec<(Matrix4<f64>, Matrix4x2<f64>)>,
    last_feasible: Option<Vec<ConvexPolygon>>,
    /// The insets of the last feasible set.
    last_insets: Vec<f64>,
    /// The insets of the polygons the next solve uses.
    solve_insets: Vec<f64>,
    last_plan: Option<Plan>,
    last_u: Option<Vec<Vec2>>,
    stats: MpcStats,
    ws: Workspace,
    /// Steps taken (ticks), for [`MpcStats::first_margin_phased_tick`].
    steps: u64,
    /// s, the braking coefficient: a drone heading out of an edge at `v` per axis (up to
    /// `v_max`) overshoots by at most `brake |v|` under the hardest reference each tick.
    brake: f64,
    /// Fallback ticks in a row so far.
    streak: u64,
    /// The `d_min` rows of the next solve phase their robust margin in
    /// ([`Mpc::d_min_at`]).
    phased: bool,
}

/// Work counters of the conic solver over a run (not part of the summary: they describe the
/// implementation, not the mission).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SolverCounters {
    /// Conic programs solved.
    pub solves: u64,
    /// Of those, the ones that needed a full Clarabel setup (a new sparsity pattern); the others
    /// only copied new values into the previous solver.
    pub setups: u64,
    /// Interior-point iterations, summed over the solves.
    pub iterations: u64,
}

/// A conic program exactly as it was handed to Clarabel, for export (peer comparisons,
/// debugging): minimise `0.5 z' P z + q' z` subject to `A z + s = b`, `s` in the product of
/// the cones in row order: `zero` equalities, then `nonneg` inequalities (`A z <= b`), then one
/// second-order cone per entry of `soc` (`s_0 >= |(s_1, .., s_{d-1})|`). Variables as in the
/// module documentation ([`ProgramLayout`]). Only the sparse program is captured.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ConicProgram {
    /// Variables.
    pub n: usize,
    /// Rows of `A`.
    pub m: usize,
    /// Upper triangle of `P` as `(row, column, value)`.
    pub p: Vec<(usize, usize, f64)>,
    /// Linear cost.
    pub q: Vec<f64>,
    /// `A` as `(row, column, value)`.
    pub a: Vec<(usize, usize, f64)>,
    /// Right-hand side.
    pub b: Vec<f64>,
    /// Equality rows (first).
    pub zero: usize,
    /// Inequality rows (next).
    pub nonneg: usize,
    /// Dimension of each second-order cone (last rows, in order).
    pub soc: Vec<usize>,
    /// The rows that linearise the minimum distance between consecutive drones (3.32h) and
    /// between drone `Nd` and the GS: the exact constraint each stands for.
    pub min_distance: Vec<MinDistanceRow>,
    /// Where the positions are in `z`.
    pub layout: ProgramLayout,
    /// Clarabel's status on this program.
    pub status: String,
    /// Clarabel's objective `0.5 z' P z + q' z` at its solution (NaN when not solved).
    pub objective: f64,
    /// Clarabel's solution.
    pub solution: Vec<f64>,
}

/// The exact constraint behind a linearised minimum-distance row: `|z[a] - z[b]| >= distance`
/// (positions, two variables each), with `b` the fixed point `point` when `None` (the GS).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MinDistanceRow {
    /// Row of `A` (an inequality row).
    pub row: usize,
    /// Variables of the first position (x, y).
    pub a: [usize; 2],
    /// Variables of the second position, or `None` for the fixed `point`.
    pub b: Option<[usize; 2]>,
    /// The fixed second point (the GS) when `b` is `None`.
    pub point: [f64; 2],
    /// Distance, m (`d_min` plus the solver margin).
    pub distance: f64,
}

/// Variable layout of a captured program: `u(j)` for `j = 0..N`, then `x(j)` for `j = 1..=N`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ProgramLayout {
    /// Drones.
    pub nd: usize,
    /// Horizon N.
    pub horizon: usize,
}

impl ProgramLayout {
    /// Index of component `c` (0 x, 1 y) of input `u_i(j)`, `j < N`.
    pub fn u(&self, j: usize, i: usize, c: usize) -> usize {
        Layout {
            nd: self.nd,
            n: self.horizon,
        }
        .u(j, i, c)
    }

    /// Index of component `c` (0, 1 position; 2, 3 velocity) of state `x_i(j)`, `1 <= j <= N`.
    pub fn x(&self, j: usize, i: usize, c: usize) -> usize {
        Layout {
            nd: self.nd,
            n: self.horizon,
        }
        .x(j, i, c)
    }
}

fn triplets(m: &CscMatrix<f64>) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::with_capacity(m.nzval.len());
    for c in 0..m.n {
        for k in m.colptr[c]..m.colptr[c + 1] {
            out.push((m.rowval[k], c, m.nzval[k]));
        }
    }
    out
}

/// Buffers reused from tick to tick, and the last Clarabel solver with the sparsity pattern it
/// was set up for. When the next program has the same pattern (the usual case: polygon rows are
/// padded to a reserved count per drone, see [`reserve_rows`]), only the new values are copied
/// into it (`update_P/q/A/b`) and Clarabel's setup (KKT assembly, AMD ordering, symbolic
/// factorisation, allocations) is skipped. The solution is the same as a fresh solver's: every
/// solve starts from Clarabel's default initial point.
#[derive(Default)]
struct Workspace {
    eq: Rows,
    ineq: Rows,
    soc: Rows,
    /// Dimension of each second-order cone, in the order of the rows of `soc`.
    soc_dims: Vec<usize>,
    /// Polygon rows reserved per drone: `[applied interval, each predicted sample]`.
    caps: Vec<[Reservation; 3]>,
    a: Csc,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
    cached: Option<Cached>,
    counters: SolverCounters,
    /// Whether to capture every program solved (see [`Mpc::capture_programs`]).
    capture: bool,
    /// The captured programs.
    captured: Vec<ConicProgram>,
    /// Minimum-distance rows of the program being built (only while capturing).
    min_rows: Vec<MinDistanceRow>,
}

/// A solver and the pattern it was set up for.
struct Cached {
    solver: DefaultSolver<f64>,
    p: CscMatrix<f64>,
    a_colptr: Vec<usize>,
    a_rowval: Vec<usize>,
    cones: Vec<SupportedConeT<f64>>,
}

impl Clone for Workspace {
    /// A clone keeps the reservations (so that it builds the same programs) and the counters,
    /// and starts with empty buffers and no solver (those are caches only).
    fn clone(&self) -> Self {
        Self {
            caps: self.caps.clone(),
            counters: self.counters,
            capture: self.capture,
            ..Self::default()
        }
    }
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workspace")
            .field("cached", &self.cached.is_some())
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

/// A compressed-column matrix under construction (the fields of Clarabel's `CscMatrix`).
#[derive(Default)]
struct Csc {
    m: usize,
    n: usize,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    nzval: Vec<f64>,
    /// Next free slot per column while scattering.
    next: Vec<usize>,
}

impl Csc {
    /// Fills the matrix from row-ordered blocks stacked on top of each other (block `k`'s row
    /// `r` is row `r + rows of blocks 0..k`), by a counting sort on the columns: within each
    /// column the rows come out sorted, and repeated entries are summed. `b` receives the
    /// right-hand sides in the same order.
    fn fill(&mut self, blocks: &[&Rows], n: usize, b: &mut Vec<f64>) {
        self.n = n;
        self.m = blocks.iter().map(|r| r.len()).sum();
        self.colptr.clear();
        self.colptr.resize(n + 1, 0);
        for rows in blocks {
            for &c in &rows.j {
                self.colptr[c + 1] += 1;
            }
        }
        for c in 0..n {
            self.colptr[c + 1] += self.colptr[c];
        }
        let nnz = self.colptr[n];
        self.rowval.clear();
        self.rowval.resize(nnz, 0);
        self.nzval.clear();
        self.nzval.resize(nnz, 0.0);
        self.next.clear();
        self.next.extend_from_slice(&self.colptr[..n]);
        b.clear();
        let mut offset = 0;
        for rows in blocks {
            for ((&r, &c), &v) in rows.i.iter().zip(&rows.j).zip(&rows.v) {
                let d = self.next[c];
                self.rowval[d] = r + offset;
                self.nzval[d] = v;
                self.next[c] += 1;
            }
            offset += rows.len();
            b.extend_from_slice(&rows.b);
        }
        // Sum repeated (row, column) entries, compacting in place.
        let mut w = 0;
        let mut start = 0;
        for c in 0..n {
            let end = self.colptr[c + 1];
            let first = w;
            for k in start..end {
                if w > first && self.rowval[w - 1] == self.rowval[k] {
                    self.nzval[w - 1] += self.nzval[k];
                } else {
                    self.rowval[w] = self.rowval[k];
                    self.nzval[w] = self.nzval[k];
                    w += 1;
                }
            }
            self.colptr[c + 1] = w;
            start = end;
        }
        self.rowval.truncate(w);
        self.nzval.truncate(w);
    }

    /// A Clarabel copy.
    fn to_clarabel(&self) -> CscMatrix<f64> {
        CscMatrix::new(
            self.m,
            self.n,
            self.colptr.clone(),
            self.rowval.clone(),
            self.nzval.clone(),
        )
    }
}

/// The polygon rows reserved for one group (a drone's applied interval, or its predicted
/// samples).
#[derive(Clone, Copy, Debug, Default)]
struct Reservation {
    rows: usize,
    /// Consecutive solves with more than [`PAD_SLACK`] rows unused.
    idle: usize,
}

/// Polygon rows to reserve for a group that needs `count`: the previous reservation while it
/// holds them, else `count +` [`PAD_HEADROOM`]; a reservation with more than [`PAD_SLACK`] rows
/// unused for [`PAD_PATIENCE`] solves in a row shrinks to `count +` [`PAD_HEADROOM`]. The
/// unused rows are `0 . u <= 1` on the same variables, so the sparsity pattern of the program
/// stays the same from tick to tick while the number of polygon edges changes by a few.
fn reserve_rows(res: &mut Reservation, count: usize) -> usize {
    if count > res.rows {
        res.rows = count + PAD_HEADROOM;
        res.idle = 0;
    } else if count + PAD_SLACK < res.rows {
        res.idle += 1;
        if res.idle >= PAD_PATIENCE {
            res.rows = count + PAD_HEADROOM;
            res.idle = 0;
        }
    } else {
        res.idle = 0;
    }
    res.rows
}

/// Spare polygon rows reserved when a group's reservation is (re)set.
const PAD_HEADROOM: usize = 3;
/// Unused reserved rows tolerated without shrinking.
const PAD_SLACK: usize = 6;
/// Solves with more than [`PAD_SLACK`] unused rows before a reservation shrinks.
const PAD_PATIENCE: usize = 10;

/// The triplets `(rows, columns, values)` of a sparse matrix.
type Triplets = (Vec<usize>, Vec<usize>, Vec<f64>);

/// The program being built (the workspace's row buffers) and what every block of rows needs.
struct Build<'a> {
    lay: Layout,
    x0: &'a [DroneState],
    /// The margin every bound keeps (`MpcConfig::margin`).
    m: f64,
    /// Record the distance rows for an exported program.
    capture: bool,
    eq: &'a mut Rows,
    ineq: &'a mut Rows,
    soc: &'a mut Rows,
    soc_dims: &'a mut Vec<usize>,
    caps: &'a mut Vec<[Reservation; 3]>,
    min_rows: &'a mut Vec<MinDistanceRow>,
}

/// What the rows of every predicted sample share ([`Mpc::samples`]).
struct Samples {
    /// Substep indices of the inner instants of a predicted interval.
    inner: Vec<usize>,
    /// Per drone: the polygon edges its largest reach box can touch, with margin and inset.
    pred_hs: Vec<Vec<(Halfspace, f64, f64)>>,
    /// Per drone: the reserved count of those rows.
    pred_rows: Vec<usize>,
    /// Pairs of drones (not consecutive) the reach boxes can bring together: `(i, k, now)`.
    near_pairs: Vec<(usize, usize, f64)>,
    /// Drones other than Nd the reach box can bring near the GS: `(i, now)`.
    gs_pairs: Vec<(usize, f64)>,
    /// The reach box of the first sample.
    first_r: f64,
}

/// Variable layout of the conic program.
struct Layout {
    nd: usize,
    n: usize,
}

impl Layout {
    fn u(&self, j: usize, i: usize, c: usize) -> usize {
        j * 2 * self.nd + 2 * i + c
    }
    /// State component `c` (0,1 position; 2,3 velocity) of drone `i` at step `j >= 1`.
    fn x(&self, j: usize, i: usize, c: usize) -> usize {
        self.n * 2 * self.nd + (j - 1) * 4 * self.nd + 4 * i + c
    }
    fn len(&self) -> usize {
        self.n * 6 * self.nd
    }
    /// Number of input variables (the first indices).
    fn inputs(&self) -> usize {
        self.n * 2 * self.nd
    }
    /// `(j, i, c)` of a state index.
    fn decode_x(&self, k: usize) -> (usize, usize, usize) {
        let r = k - self.inputs();
        (r / (4 * self.nd) + 1, (r % (4 * self.nd)) / 4, r % 4)
    }
}

/// The states as affine functions of the inputs: `x_i(j) = F^j x_i(0) + sum_l F^(j-1-l) G u_i(l)`.
struct Condenser<'a> {
    lay: &'a Layout,
    /// `F^j x_i(0)` for every step j = 0..N and drone i.
    free: Vec<Vec<nalgebra::Vector4<f64>>>,
    /// `F^k G` for k = 0..N-1.
    fg: Vec<Matrix4x2<f64>>,
}

impl Condenser<'_> {
    /// Rewrites a row over states and inputs as a row over inputs: `coeffs . z <= rhs` with the
    /// state entries expanded and their constant part moved to the right-hand side.
    fn lower(&self, coeffs: &[(usize, f64)], rhs: f64, out: &mut Vec<(usize, f64)>) -> f64 {
        out.clear();
        let mut rhs = rhs;
        for &(k, a) in coeffs {
            if k < self.lay.inputs() {
                out.push((k, a));
                continue;
            }
            let (j, i, c) = self.lay.decode_x(k);
            rhs -= a * self.free[j][i][c];
            for l in 0..j {
                let m = &self.fg[j - 1 - l];
                for cc in 0..2 {
                    let v = a * m[(c, cc)];
                    if v != 0.0 {
                        out.push((self.lay.u(l, i, cc), v));
                    }
                }
            }
        }
        out.sort_unstable_by_key(|e| e.0);
        out.dedup_by(|b, a| {
            if a.0 == b.0 {
                a.1 += b.1;
                true
            } else {
                false
            }
        });
        rhs
    }

    fn lower_rows(&self, rows: &Rows) -> Rows {
        let mut out = Rows::default();
        let mut buf = Vec::new();
        let mut start = 0;
        let mut tmp = Vec::new();
        for r in 0..rows.len() {
            tmp.clear();
            while start < rows.i.len() && rows.i[start] == r {
                tmp.push((rows.j[start], rows.v[start]));
                start += 1;
            }
            let rhs = self.lower(&tmp, rows.b[r], &mut buf);
            out.push(&buf, rhs);
        }
        out
    }
}

/// Rows of one cone kind, as triplets.
#[derive(Default)]
struct Rows {
    i: Vec<usize>,
    j: Vec<usize>,
    v: Vec<f64>,
    b: Vec<f64>,
}

impl Rows {
    /// Appends a row. Every coefficient given is kept, zeros too: the sparsity pattern depends
    /// only on which variables a row involves, never on its values.
    fn push(&mut self, coeffs: &[(usize, f64)], rhs: f64) {
        for &(c, v) in coeffs {
            self.add(c, v);
        }
        self.end(rhs);
    }
    /// Adds coefficient `v` of variable `c` to the row being built.
    fn add(&mut self, c: usize, v: f64) {
        self.i.push(self.b.len());
        self.j.push(c);
        self.v.push(v);
    }
    /// Closes the row being built with right-hand side `rhs`.
    fn end(&mut self, rhs: f64) {
        self.b.push(rhs);
    }
    fn len(&self) -> usize {
        self.b.len()
    }
    fn clear(&mut self) {
        self.i.clear();
        self.j.clear();
        self.v.clear();
        self.b.clear();
    }
}

/// The polygons (indices into S) that constrain drone `i`: both of its tethers.
pub fn incident_tethers(i: usize) -> std::ops::RangeInclusive<usize> {
    i.saturating_sub(1)..=i
}

/// A path follower, the seam `[mpc] method` selects ([`path_follower`]): on every tick, the
/// references of every drone towards its goal within the tick's safe set S(k), or a fallback
/// when S(k) is unsafe or infeasible (3.4.4). The thesis's is [`Mpc`]. A new method is one
/// file implementing this and one `method` value (`scenario::MpcMethod`).
pub trait PathFollower: Send {
    /// One tick: `safe` says whether every polygon of S(k) passed the free space's checks
    /// (see [`Mpc::step_checked`]).
    fn step_checked(&mut self, input: &MpcInput<'_>, safe: bool) -> MpcOutput;

    /// A tick without fresh data in time: the tail of the last plan, or hold (see
    /// [`Mpc::fallback`]).
    fn fallback(&mut self, states: &[DroneState]) -> MpcOutput;

    /// The counters of the run so far (the summary's `mpc`).
    fn stats(&self) -> MpcStats;

    /// The concrete follower, for tools that read a method's internals (the benches
    /// downcast to [`Mpc`]).
    fn as_any(&self) -> &dyn std::any::Any;
}

/// The path follower a scenario's `[mpc] method` names, with the scenario's parameters.
pub fn path_follower(s: &Scenario) -> Box<dyn PathFollower> {
    match s.methods.mpc {
        crate::scenario::MpcMethod::Thesis => Box::new(Mpc::new(MpcConfig::from_scenario(s))),
    }
}

impl PathFollower for Mpc {
    fn step_checked(&mut self, input: &MpcInput<'_>, safe: bool) -> MpcOutput {
        Mpc::step_checked(self, input, safe)
    }

    fn fallback(&mut self, states: &[DroneState]) -> MpcOutput {
        Mpc::fallback(self, states)
    }

    fn stats(&self) -> MpcStats {
        Mpc::stats(self)
    }

    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
}

impl Mpc {
    /// A new MPC with no history.
    pub fn new(cfg: MpcConfig) -> Self {
        let d = cfg.model.discretize(cfg.ts);
        let h = cfg.ts / cfg.substeps as f64;
        let sub = (0..=cfg.substeps)
            .map(|s| {
                let ds = cfg.model.discretize(h * s as f64);
                (ds.f, ds.g)
            })
            .collect();
        let mut mpc = Self {
            cfg,
            tick_f: d.f,
            tick_g: d.g,
            sub,
            last_feasible: None,
            last_insets: Vec::new(),
            solve_insets: Vec::new(),
            last_plan: None,
            last_u: None,
            stats: MpcStats::default(),
            ws: Workspace::default(),
            steps: 0,
            brake: 0.0,
            streak: 0,
            phased: false,
        };
        mpc.brake = mpc.brake_coefficient();
        mpc
    }

    /// The overshoot per m/s of a drone along one axis that starts at `v_max` and brakes with
    /// the hardest reference its exact intervals allow each tick, checked at every substep
    /// (the overshoot is convex in the speed and 0 at rest, so `brake v` bounds it for every
    /// speed up to `v_max`). 0.36 s with the thesis's gains and bounds, against `v / (2 a_max)`
    /// = 0.25 s for a pure double integrator: the closed loop lags its reference.
    fn brake_coefficient(&self) -> f64 {
        let v = self.cfg.v_max - self.cfg.margin;
        if v.is_nan() || v <= 0.0 {
            return 0.0;
        }
        let mut s = DroneState {
            p: Vec2::zeros(),
            v: Vec2::new(v, 0.0),
        };
        let mut top: f64 = 0.0;
        for _ in 0..1000 {
            let (lo, _) = self.applied_interval(&s, 0);
            if !lo.is_finite() {
                break;
            }
            let u = nalgebra::Vector2::new(lo, 0.0);
            let x0 = s.to_vector();
            for (fs, gs) in &self.sub {
                top = top.max((fs * x0 + gs * u)[0]);
            }
            if let Some((fs, gs)) = self.sub.last() {
                s = DroneState::from_vector(&(fs * x0 + gs * u));
            }
            if s.v.x <= 1e-9 {
                break;
            }
        }
        top / v
    }

    /// The configuration.
    pub fn config(&self) -> &MpcConfig {
        &self.cfg
    }

    /// Counters so far.
    pub fn stats(&self) -> MpcStats {
        self.stats
    }

    /// Solver work so far.
    pub fn solver_counters(&self) -> SolverCounters {
        self.ws.counters
    }

    /// From now on, keeps a copy of every conic program solved (`on`), or stops (`off`);
    /// [`Mpc::take_captured`] hands them out. Costs a copy of the program per solve.
    pub fn capture_programs(&mut self, on: bool) {
        self.ws.capture = on;
    }

    /// The programs captured since the last call, oldest first.
    pub fn take_captured(&mut self) -> Vec<ConicProgram> {
        std::mem::take(&mut self.ws.captured)
    }

    /// The last plan applied, if any.
    pub fn last_plan(&self) -> Option<&Plan> {
        self.last_plan.as_ref()
    }

    /// One tick of the algorithm of 3.4.4, with a safe set S(k) that passed the free space's
    /// checks ([`Mpc::step_checked`] with `safe = true`).
    pub fn step(&mut self, input: &MpcInput<'_>) -> MpcOutput {
        self.step_checked(input, true)
    }

    /// One tick of the algorithm of 3.4.4. `safe` says whether every polygon of S(k) passed
    /// the free space's checks ([`crate::freespace::PolygonFlags::is_safe`]); when one did not,
    /// S(k) is never solved with (counted in `unsafe_set_ticks`) and the tick goes on as if it
    /// were infeasible: the last feasible set, then the tail.
    pub fn step_checked(&mut self, input: &MpcInput<'_>, safe: bool) -> MpcOutput {
        let tick = self.steps;
        self.steps += 1;
        let out = self.step_inner(input, safe, tick);
        if out.outcome == MpcOutcome::Solved {
            self.streak = 0;
        } else {
            self.streak += 1;
            self.stats.longest_fallback_streak =
                self.stats.longest_fallback_streak.max(self.streak);
        }
        out
    }

    /// [`Mpc::step_checked`] without the streak bookkeeping. A program that is infeasible while
    /// some pair is closer than `d_min + d_margin` (a state that violates the tightened bound,
    /// whatever the physical one) is solved once more with the margin phased in
    /// ([`Mpc::d_min_at`]): the pair is asked to open by a little each sample instead of by the
    /// whole margin at once.
    fn step_inner(&mut self, input: &MpcInput<'_>, safe: bool, tick: u64) -> MpcOutput {
        let lin = self.linearisation_points(input.states);
        let tight = self.margin_violated(input.states);
        let mut solves = 0;
        let mut status = SolveStatus::UnsafeSet;
        if safe {
            self.solve_insets = input.insets.to_vec();
            let (first, st) = self.solve(input, input.polygons, &lin);
            solves = 1;
            status = st;
            if let Some(plan) = first {
                self.last_feasible = Some(input.polygons.to_vec());
                self.last_insets = input.insets.to_vec();
                let plan = self.clamped(plan, input.states);
                return self.apply(plan, MpcOutcome::Solved, solves, status);
            }
            if tight {
                self.phased = true;
                let (phased, _) = self.solve(input, input.polygons, &lin);
                self.phased = false;
                solves += 1;
                if let Some(plan) = phased {
                    self.stats.margin_phased_ticks += 1;
                    self.stats.first_margin_phased_tick.get_or_insert(tick);
                    self.last_feasible = Some(input.polygons.to_vec());
                    self.last_insets = input.insets.to_vec();
                    status = SolveStatus::MarginPhased;
                    let plan = self.clamped(plan, input.states);
                    return self.apply(plan, MpcOutcome::Solved, solves, status);
                }
            }
            self.stats.infeasible_ticks += 1;
        } else {
            self.stats.unsafe_set_ticks += 1;
        }
        self.stats.fallback_ticks += 1;
        if let Some(last) = self.last_feasible.take() {
            self.phased = tight;
            self.solve_insets = self.last_insets.clone();
            let (second, _) = self.solve(input, &last, &lin);
            self.phased = false;
            solves += 1;
            self.last_feasible = Some(last);
            if let Some(plan) = second {
                let plan = self.clamped(plan, input.states);
                return self.apply(plan, MpcOutcome::LastFeasibleSet, solves, status);
            }
        }
        self.stats.tail_ticks += 1;
        match &self.last_plan {
            Some(p) => {
                let tail = self.clamped(p.shifted(), input.states);
                let polys = self.last_feasible.take();
                let tail = self.filtered(tail, input.states, polys.as_deref());
                self.last_feasible = polys;
                self.apply(tail, MpcOutcome::Tail, solves, status)
            }
            None => {
                let plan = hold_plan(input.states, self.cfg.horizon);
                self.apply(plan, MpcOutcome::Hold, solves, status)
            }
        }
    }

    /// Makes `plan` (applied this tick) the last plan: the next [`Mpc::fallback`] applies its
    /// tail. For a scheduler that holds the chain when the MPC's reference is missing.
    pub fn hold_on(&mut self, plan: Plan) {
        self.last_plan = Some(plan);
    }

    /// Like [`Mpc::step`] but without solving: the tail of the last plan (or hold). Used when
    /// the stage has no fresh data in time (a late or missing upstream stage).
    pub fn fallback(&mut self, states: &[DroneState]) -> MpcOutput {
        self.steps += 1;
        self.streak += 1;
        self.stats.longest_fallback_streak = self.stats.longest_fallback_streak.max(self.streak);
        self.stats.fallback_ticks += 1;
        self.stats.tail_ticks += 1;
        let plan = match &self.last_plan {
            Some(p) => {
                let tail = self.clamped(p.shifted(), states);
                let polys = self.last_feasible.take();
                let tail = self.filtered(tail, states, polys.as_deref());
                self.last_feasible = polys;
                tail
            }
            None => hold_plan(states, self.cfg.horizon),
        };
        let outcome = if self.last_plan.is_some() {
            MpcOutcome::Tail
        } else {
            MpcOutcome::Hold
        };
        self.apply(plan, outcome, 0, SolveStatus::NoData)
    }

    fn apply(
        &mut self,
        plan: Plan,
        outcome: MpcOutcome,
        solves: usize,
        status: SolveStatus,
    ) -> MpcOutput {
        let references: Vec<Vec2> = plan
            .inputs
            .first()
            .map(|u| u.iter().map(|r| Vec2::new(r[0], r[1])).collect())
            .unwrap_or_default();
        self.last_u = Some(references.clone());
        self.last_plan = Some(plan.clone());
        MpcOutput {
            references,
            plan,
            outcome,
            solves,
            status,
        }
    }

    /// Positions around which (3.32h) is linearised: the shifted previous plan, or the current
    /// positions at the first tick.
    fn linearisation_points(&self, states: &[DroneState]) -> Vec<Vec<Vec2>> {
        let n = self.cfg.horizon;
        match &self.last_plan {
            Some(p) if p.states.len() == n + 1 && p.states[0].len() == states.len() => {
                let s = p.shifted();
                (0..=n)
                    .map(|j| (0..states.len()).map(|i| s.position(j, i)).collect())
                    .collect()
            }
            _ => (0..=n)
                .map(|_| states.iter().map(|s| s.p).collect())
                .collect(),
        }
    }

    /// The references `u` of component `c` (0 = x, 1 = y) for which the velocity and
    /// acceleration bounds hold at every physics substep of the coming tick from state `s`
    /// (each bound is affine in `u`). When they cannot all hold, only the thesis's sampled
    /// acceleration bound at the start of the interval is kept.
    fn applied_interval(&self, s: &DroneState, c: usize) -> (f64, f64) {
        let cfg = &self.cfg;
        let m = cfg.margin;
        let (kp, kv) = (cfg.model.k_pos, cfg.model.k_vel);
        let xi = s.to_vector();
        let mut lo = f64::NEG_INFINITY;
        let mut hi = f64::INFINITY;
        for (k, (fs, gs)) in self.sub.iter().enumerate() {
            let pos_free = (fs.row(c) * xi)[0];
            let pos_gain = gs[(c, c)];
            let vel_free = (fs.row(c + 2) * xi)[0];
            let vel_gain = gs[(c + 2, c)];
            if k > 0 {
                bound_interval(vel_free, vel_gain, cfg.v_max - m, &mut lo, &mut hi);
            }
            // a = kv kp u - kv kp p - kv v.
            let acc_free = -kv * kp * pos_free - kv * vel_free;
            let acc_gain = kv * kp - kv * kp * pos_gain - kv * vel_gain;
            bound_interval(acc_free, acc_gain, cfg.a_max - m, &mut lo, &mut hi);
        }
        if lo > hi {
            lo = f64::NEG_INFINITY;
            hi = f64::INFINITY;
            let acc_free = -kv * kp * xi[c] - kv * xi[c + 2];
            bound_interval(acc_free, kv * kp, cfg.a_max - m, &mut lo, &mut hi);
        }
        (lo, hi)
    }

    /// A plan whose first reference is clamped into the exact velocity and acceleration
    /// intervals of the current state: the tail's intervals were only checked at the samples,
    /// and a solved plan meets them only to the solver's tolerance (an `AlmostSolved` program
    /// of 16 drones overshot `a_max - margin` by 1.7e-5 m/s^2; sweep seed 11, Nd 16).
    fn clamped(&self, mut plan: Plan, states: &[DroneState]) -> Plan {
        if let Some(u0) = plan.inputs.first_mut() {
            for (u, s) in u0.iter_mut().zip(states) {
                for c in 0..2 {
                    let (lo, hi) = self.applied_interval(s, c);
                    if lo <= hi {
                        u[c] = u[c].clamp(lo, hi);
                    }
                }
            }
        }
        plan
    }

    /// The safety filter of a tail plan. Its first reference, clamped into the exact velocity
    /// and acceleration intervals, may no longer keep the tethers within `tether_max`, or the
    /// drones in the last feasible polygons, over the tick (the tail was planned from another
    /// reference, and checked only at the samples). When it does not, the reference
    /// nearest to it is solved for, with the exact intervals, the tether cones of the applied
    /// interval and the polygons of `polys` over the applied interval; failing that, without
    /// the polygons. The rest of the plan is propagated from the new first reference.
    fn filtered(
        &mut self,
        mut plan: Plan,
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
    ) -> Plan {
        let Some(u0) = plan.inputs.first() else {
            return plan;
        };
        let u0: Vec<Vec2> = u0.iter().map(|r| Vec2::new(r[0], r[1])).collect();
        let tethers_ok = self.tethers_hold(&u0, states);
        if tethers_ok && self.polygons_hold(&u0, states, polys) && self.d_min_holds(&u0, states) {
            return plan;
        }
        self.stats.filtered_ticks += 1;
        // The safety hierarchy (docs/mpc.md): the polygons (obstacle clearance) are never
        // traded; then the tethers; then d_min at the end of the tick. With polygons:
        // polygons, tethers and d_min, else polygons and tethers, else polygons with the least
        // stretch, else polygons alone, else the clamped tail, which brakes to rest. Without a
        // last feasible set (before any solve) only the tethers can be served.
        let safe = match polys {
            Some(p) => self
                .nearest_safe_apart(&u0, states, Some(p), Apart::Hard)
                .filter(|u| self.tethers_hold(u, states) && self.d_min_holds(u, states))
                .or_else(|| self.nearest_safe_apart(&u0, states, Some(p), Apart::Soft))
                .filter(|u| self.tethers_hold(u, states))
                .or_else(|| self.nearest_safe(&u0, states, Some(p), Tethers::Hard))
                .filter(|u| self.tethers_hold(u, states))
                .or_else(|| {
                    self.nearest_safe_with(&u0, states, Some(p), Tethers::Soft, Apart::Soft)
                })
                .or_else(|| {
                    self.nearest_safe_with(&u0, states, Some(p), Tethers::Ignored, Apart::Soft)
                }),
            // Without polygons the hard cones' answer serves even when a tether still
            // lengthens at the end of the tick: it is within tether_max over it.
            None => self
                .nearest_safe_apart(&u0, states, None, Apart::Hard)
                .filter(|u| self.tethers_within(u, states) && self.d_min_holds(u, states))
                .or_else(|| self.nearest_safe_apart(&u0, states, None, Apart::Soft))
                .filter(|u| self.tethers_within(u, states))
                .or_else(|| self.nearest_safe(&u0, states, None, Tethers::Hard))
                .filter(|u| self.tethers_within(u, states)),
        };
        let Some(safe) = safe else {
            return plan;
        };
        plan.inputs[0] = safe.iter().map(|u| [u.x, u.y]).collect();
        // Propagate the states of the plan from the new first reference.
        let mut x: Vec<nalgebra::Vector4<f64>> = states.iter().map(|s| s.to_vector()).collect();
        plan.states = vec![x.iter().map(|v| [v[0], v[1], v[2], v[3]]).collect()];
        for inputs in &plan.inputs {
            for (xi, u) in x.iter_mut().zip(inputs) {
                *xi = self.tick_f * *xi + self.tick_g * nalgebra::Vector2::new(u[0], u[1]);
            }
            plan.states
                .push(x.iter().map(|v| [v[0], v[1], v[2], v[3]]).collect());
        }
        plan
    }

    /// Whether references `u`, applied from `states` for one tick, keep every drone in the
    /// polygons `polys` of its tethers at every physics substep (the exact model). Found in the
    /// sweeps: a tail planned with a drone on a vertex of its polygon left it by 2 mm, and the
    /// drone touched an obstacle the polygon was 0.25 m clear of only at the readings.
    fn polygons_hold(
        &self,
        u: &[Vec2],
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
    ) -> bool {
        let Some(polys) = polys else {
            return true;
        };
        let nd = states.len();
        states.iter().enumerate().all(|(i, s)| {
            let xi = s.to_vector();
            let hs = drone_halfspaces(polys, i, nd);
            // A drone already outside cannot be held in: only the tethers are filtered for it.
            hs.iter().any(|h| h.eval(s.p) > 1e-9)
                || hs.iter().all(|h| {
                    self.applied_edge_bound(&xi, h)
                        .is_none_or(|best| h.n.dot(&u[i]) <= best + 1e-9)
                })
        })
    }

    /// Whether references `u`, applied from `states` for one tick, keep every tether within
    /// `tether_max` at every physics substep and end it with every tether able to stop within
    /// it ([`Mpc::tethers_within`], [`Mpc::tethers_can_stop`]).
    fn tethers_hold(&self, u: &[Vec2], states: &[DroneState]) -> bool {
        self.tethers_within(u, states) && self.tethers_can_stop(u, states)
    }

    /// Whether references `u`, applied from `states` for one tick, keep every tether within
    /// `tether_max` at every physics substep (the exact model).
    fn tethers_within(&self, u: &[Vec2], states: &[DroneState]) -> bool {
        let nd = states.len();
        let limit = self.cfg.tether_max - self.cfg.margin;
        self.sub.iter().all(|(fs, gs)| {
            (0..nd).all(|i| {
                let a = self.after(fs, gs, states, u, i);
                let other = if i + 1 < nd {
                    let b = self.after(fs, gs, states, u, i + 1);
                    Vec2::new(b[0], b[1])
                } else {
                    self.cfg.ground_station
                };
                (Vec2::new(a[0], a[1]) - other).norm() <= limit
            })
        })
    }

    /// The state of drone `i` after the substep `(fs, gs)` under reference `u[i]`.
    fn after(
        &self,
        fs: &Matrix4<f64>,
        gs: &Matrix4x2<f64>,
        states: &[DroneState],
        u: &[Vec2],
        i: usize,
    ) -> nalgebra::Vector4<f64> {
        fs * states[i].to_vector() + gs * nalgebra::Vector2::new(u[i].x, u[i].y)
    }

    /// Whether every tether that ends the tick under `u` lengthening can still stop within
    /// `tether_max`.
    fn tethers_can_stop(&self, u: &[Vec2], states: &[DroneState]) -> bool {
        let nd = states.len();
        let limit = self.cfg.tether_max - self.cfg.margin;
        // The length brakes at a_max / 4 (two drones braking apart can do 2 a_max; the rest is
        // for the controller's lag and for the neighbouring tethers that pull the same drones):
        // a tail that ended 4 mm short of tether_max, still lengthening, left no reference the
        // next tick that held the tether (sweep-s4242-d10-0001 after issue 16's insets: 6
        // substeps at up to 8.0009 m; braking at a_max, the same).
        let Some((fs, gs)) = self.sub.last() else {
            return true;
        };
        let brake = 0.5 * self.cfg.a_max.max(1e-6);
        (0..nd).all(|i| {
            let a = self.after(fs, gs, states, u, i);
            let (pb, vb) = if i + 1 < nd {
                let b = self.after(fs, gs, states, u, i + 1);
                (Vec2::new(b[0], b[1]), Vec2::new(b[2], b[3]))
            } else {
                (self.cfg.ground_station, Vec2::zeros())
            };
            let d = Vec2::new(a[0], a[1]) - pb;
            let len = d.norm();
            let rate = if len > 1e-12 {
                (Vec2::new(a[2], a[3]) - vb).dot(&d) / len
            } else {
                0.0
            };
            len + rate.max(0.0).powi(2) / brake <= limit
        })
    }

    /// The tether cones of the applied interval from `x0`: for each tether that could reach
    /// `tether_max` within the tick (its length changes at most by the relative speed, below
    /// `2 sqrt(2) v_max`, times `ts`), a cone every tenth substep and at the last, with 8 mm of
    /// margin for the curvature of the length between those instants (at most
    /// `|l''| dt^2 / 8 < 8 mm` for `dt = 0.1 s` with the acceleration bound; the planner keeps
    /// 15 cm below `tether_max`, so a chain parked at its targets never sits in that margin).
    /// Each is `(i, other, t, d, gain)`: `|u_i - u_other - d| <= t` with `u_other = 0` for the GS,
    /// that is `|fa - fb + gain (ua - ub)| <= L` divided by the substep's gain.
    fn applied_tether_cones(
        &self,
        x0: &[DroneState],
    ) -> Vec<(usize, Option<usize>, f64, Vec2, f64)> {
        let cfg = &self.cfg;
        let nd = x0.len();
        let reach = 2.0 * SQRT_2 * cfg.v_max * cfg.ts + 0.05;
        let cone_every = 10;
        let mut out = Vec::new();
        for i in 0..nd {
            let other = (i + 1 < nd).then_some(i + 1);
            let pb = other.map_or(cfg.ground_station, |o| x0[o].p);
            let limit = self.applied_tether_limit((x0[i].p - pb).norm());
            if (x0[i].p - pb).norm() + reach < limit {
                continue;
            }
            let xa = x0[i].to_vector();
            let xb = other.map(|o| x0[o].to_vector());
            for (s_idx, (fs, gs)) in self.sub.iter().enumerate().skip(1) {
                let gain = gs[(0, 0)];
                if gain <= 1e-12 || (s_idx % cone_every != 0 && s_idx != cfg.substeps) {
                    continue;
                }
                let fa = Vec2::new((fs.row(0) * xa)[0], (fs.row(1) * xa)[0]);
                let fb = match xb {
                    Some(xb) => Vec2::new((fs.row(0) * xb)[0], (fs.row(1) * xb)[0]),
                    None => cfg.ground_station,
                };
                let t = (limit - TETHER_CURVATURE_MARGIN - cfg.margin) / gain;
                out.push((i, other, t, (fa - fb) / gain, gain));
            }
        }
        out
    }

    /// The bound on `n . u` that keeps a drone starting from state `xi` inside half-plane `h`
    /// at every substep of the applied interval (`None` when no substep depends on `u`).
    fn applied_edge_bound(&self, xi: &nalgebra::Vector4<f64>, h: &Halfspace) -> Option<f64> {
        let mut best = f64::INFINITY;
        for (fs, gs) in self.sub.iter().skip(1) {
            let free = Vec2::new((fs.row(0) * xi)[0], (fs.row(1) * xi)[0]);
            let gain = gs[(0, 0)];
            if gain > 1e-12 {
                best = best.min((h.b - h.n.dot(&free)) / gain);
            }
        }
        best.is_finite().then_some(best)
    }

    /// How far (m) a drone in state `xi` leaves half-plane `h` at the worst substep of the
    /// applied interval when its reference's component along the normal is `c`.
    fn applied_exit(&self, xi: &nalgebra::Vector4<f64>, h: &Halfspace, c: f64) -> f64 {
        self.sub
            .iter()
            .skip(1)
            .map(|(fs, gs)| {
                let free = Vec2::new((fs.row(0) * xi)[0], (fs.row(1) * xi)[0]);
                h.n.dot(&free) + gs[(0, 0)] * c - h.b
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The references nearest to `u` whose applied interval keeps the exact velocity and
    /// acceleration bounds, every tether within `tether_max` (cones at every tenth substep with
    /// the curvature margin, as in the FHOCP) and, with `polys`, each drone in the polygons of
    /// its tethers. `None` when that program is not solved.
    fn nearest_safe(
        &self,
        u: &[Vec2],
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
        tethers: Tethers,
    ) -> Option<Vec<Vec2>> {
        self.nearest_safe_with(u, states, polys, tethers, Apart::Ignored)
    }

    /// [`Mpc::nearest_safe`] with hard tethers and, besides, every pair of drones (and drone
    /// Nd and the GS) at least `min(d_min + d_margin, distance now)` apart at the end of the tick,
    /// linearised along their direction at the end of the tick under `u` (conservative, as in
    /// the FHOCP).
    fn nearest_safe_apart(
        &self,
        u: &[Vec2],
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
        apart: Apart,
    ) -> Option<Vec<Vec2>> {
        self.nearest_safe_with(u, states, polys, Tethers::Hard, apart)
    }

    /// The pairs whose distance at the end of the tick under `u` must be checked: every pair
    /// of drones that one tick can bring within `d_min`, and every drone with the GS (drone Nd
    /// within `d_min`, the others within `gs_keep_out`), as `(i, Some(k) | None, end_i, end_k,
    /// required)`, with the end-of-tick positions under `u` and the distance required, the
    /// bound or the distance now, whichever is less.
    fn end_of_tick_pairs(
        &self,
        u: &[Vec2],
        states: &[DroneState],
    ) -> Vec<(usize, Option<usize>, Vec2, Vec2, f64)> {
        let cfg = &self.cfg;
        let Some((fs, gs)) = self.sub.last() else {
            return Vec::new();
        };
        let nd = states.len();
        let end = |i: usize| {
            let a = self.after(fs, gs, states, u, i);
            Vec2::new(a[0], a[1])
        };
        let reach = 2.0 * SQRT_2 * reach_box(cfg, cfg.ts);
        let mut out = Vec::new();
        for i in 0..nd {
            for k in (i + 1..nd).map(Some).chain(std::iter::once(None)) {
                let other_now = k.map_or(cfg.ground_station, |k| states[k].p);
                let now = (states[i].p - other_now).norm();
                // Drone Nd keeps d_min from the GS, the others `gs_keep_out`. With noise, `d_min`
                // plus its robust margin, as at the FHOCP's samples: the distance is estimated,
                // and a filter asking the estimate for `d_min` alone let a noisy pair's truth end
                // the tick 0.6 mm inside it (sweep-s7-d3-0005-tethered, tick 79).
                let keep = if k.is_none() && i + 1 < nd {
                    cfg.gs_keep_out
                } else {
                    self.d_min_robust()
                };
                if now >= keep + reach {
                    continue;
                }
                let other_end = k.map_or(cfg.ground_station, end);
                out.push((i, k, end(i), other_end, keep.min(now)));
            }
        }
        out
    }

    /// Whether references `u`, applied from `states` for one tick, end it with every pair of
    /// drones (and drone Nd and the GS) at least `min(d_min + d_margin, distance now)` apart.
    fn d_min_holds(&self, u: &[Vec2], states: &[DroneState]) -> bool {
        self.end_of_tick_pairs(u, states)
            .iter()
            .all(|&(_, _, a, b, need)| (a - b).norm() >= need - 1e-9)
    }

    /// The program behind [`Mpc::nearest_safe`] and [`Mpc::nearest_safe_apart`]: the
    /// references nearest `u` within the exact velocity and acceleration intervals, the
    /// polygons `polys` over the applied interval, the tethers as `tethers` says and the
    /// end-of-tick distances as `apart` says.
    fn nearest_safe_with(
        &self,
        u: &[Vec2],
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
        tethers: Tethers,
        apart: Apart,
    ) -> Option<Vec<Vec2>> {
        let cfg = &self.cfg;
        let nd = states.len();
        let var = |i: usize, c: usize| 2 * i + c;
        let m = cfg.margin;
        let mut ineq = Rows::default();
        let mut soc = Rows::default();
        let mut soc_dims = Vec::new();
        for (i, s) in states.iter().enumerate() {
            let xi = s.to_vector();
            let mut boxed = [(0.0, 0.0); 2];
            for (c, b) in boxed.iter_mut().enumerate() {
                let (lo, hi) = self.applied_interval(s, c);
                ineq.push(&[(var(i, c), 1.0)], hi);
                ineq.push(&[(var(i, c), -1.0)], -lo);
                *b = (lo, hi);
            }
            if let Some(polys) = polys {
                for h in drone_halfspaces(polys, i, nd) {
                    if let Some(best) = self.applied_edge_bound(&xi, &h) {
                        // A drone that no reference keeps inside this edge over the tick (it
                        // reached the tick heading out faster than it can brake: the samples
                        // of the plan it followed were inside) brakes against the edge as hard
                        // as the intervals allow: the least exit, then the rest of the program.
                        // One that is not heading out (at rest on the edge, or outside a last
                        // feasible polygon it has drifted from, or coming back; an outward
                        // velocity within the estimate's error is no heading out) is only kept
                        // from going further out: its reference no further along the normal
                        // than where it is. Sent back as hard as the intervals allow on noise,
                        // whole chains lunged 0.3 m in one tick and broke d_min or a tether
                        // the next (the tethered campaign of seeds 1-10: 4 of 540 scenarios,
                        // sweep-s7-d3-0005-tethered at 1.2808 m).
                        // With noise, a drone heading out is not braked hardest either when
                        // braked gently (its reference where it is along the normal) it would
                        // leave the edge by no more than the position estimate's error: the
                        // free space keeps more than that from every reading for the
                        // estimate's error, and the hardest brake pins the reference to a
                        // corner of the intervals, 0.3 m away, that drove two drones 0.14 m
                        // together in one tick (sweep-s10-d16-0000-tethered, 1.4840 m).
                        let hardest = hardest_brake(h.n, boxed);
                        let mut bound = (best - m).max(hardest);
                        let gentle = h.n.dot(&s.p);
                        let heading_out = h.n.dot(&s.v) > cfg.velocity_noise
                            && !(cfg.position_noise > 0.0
                                && self.applied_exit(&xi, &h, gentle) <= cfg.position_noise);
                        if best - m < hardest && !heading_out {
                            bound = bound.max(gentle);
                        }
                        ineq.push(&[(var(i, 0), h.n.x), (var(i, 1), h.n.y)], bound);
                    }
                }
            }
        }
        // d_min at the end of the tick: dir . (p_i(T) - p_k(T)) >= need, p(T) = fs x + gs u;
        // soft: dir . (..) + s_p >= need, s_p >= 0 (their variables after the tethers').
        let pairs = if apart == Apart::Ignored {
            Vec::new()
        } else {
            self.end_of_tick_pairs(u, states)
        };
        let mut apart_rows: Vec<(Vec<(usize, f64)>, f64)> = Vec::new();
        if let Some((fs, gs)) = self.sub.last() {
            for &(i, k, a, b, need) in &pairs {
                let dir = lin_direction(
                    a - b,
                    states[i].p - k.map_or(cfg.ground_station, |k| states[k].p),
                );
                let free = |j: usize| {
                    let f = fs * states[j].to_vector();
                    Vec2::new(f[0], f[1])
                };
                let (gx, gy) = (gs[(0, 0)], gs[(1, 1)]);
                let mut coeffs = vec![(var(i, 0), -dir.x * gx), (var(i, 1), -dir.y * gy)];
                let mut rhs = -need - m + dir.dot(&free(i));
                match k {
                    Some(k) => {
                        coeffs.push((var(k, 0), dir.x * gx));
                        coeffs.push((var(k, 1), dir.y * gy));
                        rhs -= dir.dot(&free(k));
                    }
                    None => rhs -= dir.dot(&cfg.ground_station),
                }
                apart_rows.push((coeffs, rhs));
            }
        }
        // The tether cones: hard, or (`Tethers::Soft`) each tether may stretch by a slack
        // `s_t >= 0` (m) that costs `SOFT_TETHER_WEIGHT` per metre, far above any move of the
        // references: an exact penalty, so that the stretch is the least the polygons allow.
        let cones = if tethers == Tethers::Ignored {
            Vec::new()
        } else {
            self.applied_tether_cones(states)
        };
        let soft = tethers == Tethers::Soft;
        let mut slack_of: Vec<usize> = Vec::new();
        for &(i, ..) in &cones {
            if soft && !slack_of.contains(&i) {
                slack_of.push(i);
            }
        }
        let soft_apart = if apart == Apart::Soft {
            apart_rows.len()
        } else {
            0
        };
        let n_tether_slacks = slack_of.len();
        let nz = 2 * nd + slack_of.len() + soft_apart;
        let slack = |i: usize| slack_of.iter().position(|&t| t == i).map(|k| 2 * nd + k);
        for k in 0..slack_of.len() + soft_apart {
            ineq.push(&[(2 * nd + k, -1.0)], 0.0);
        }
        for (r, (mut coeffs, rhs)) in apart_rows.into_iter().enumerate() {
            if soft_apart > 0 {
                coeffs.push((2 * nd + slack_of.len() + r, -1.0));
            }
            ineq.push(&coeffs, rhs);
        }
        for (i, other, t, d, gain) in cones {
            match slack(i) {
                // |...| <= t + s / gain: the length at the substep is gain |...|.
                Some(sv) if gain > 0.0 => soc.push(&[(sv, -1.0 / gain)], t),
                _ => soc.push(&[], t),
            }
            for c in 0..2 {
                soc.add(var(i, c), -1.0);
                if let Some(o) = other {
                    soc.add(var(o, c), 1.0);
                }
                soc.end(d[c]);
            }
            soc_dims.push(3);
        }
        // Cost |u' - u|^2 (+ the slacks' weight).
        let p_mat = CscMatrix::new_from_triplets(
            nz,
            nz,
            (0..2 * nd).collect(),
            (0..2 * nd).collect(),
            vec![2.0; 2 * nd],
        );
        let q: Vec<f64> = (0..nz)
            .map(|k| {
                if k < 2 * nd {
                    -2.0 * u[k / 2][k % 2]
                } else if k < 2 * nd + n_tether_slacks {
                    SOFT_TETHER_WEIGHT
                } else {
                    SOFT_APART_WEIGHT
                }
            })
            .collect();
        let mut a = Csc::default();
        let mut b = Vec::new();
        a.fill(&[&ineq, &soc], nz, &mut b);
        let mut cones = vec![SupportedConeT::NonnegativeConeT(ineq.len())];
        cones.extend(
            soc_dims
                .iter()
                .map(|&d| SupportedConeT::SecondOrderConeT(d)),
        );
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(100)
            .presolve_enable(false)
            .build()
            .ok()?;
        let mut solver =
            DefaultSolver::new(&p_mat, &q, &a.to_clarabel(), &b, &cones, settings).ok()?;
        solver.solve();
        if !matches!(
            solver.solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) {
            return None;
        }
        let z = &solver.solution.x;
        Some(
            (0..nd)
                .map(|i| Vec2::new(z[var(i, 0)], z[var(i, 1)]))
                .collect(),
        )
    }

    /// The distance two neighbours (or drone Nd and the GS) must keep at the predicted
    /// samples: `d_min` plus the robust margin.
    fn d_min_robust(&self) -> f64 {
        self.cfg.d_min + self.cfg.d_margin.max(0.0)
    }

    /// m per tick by which a pair closer than `d_min + d_margin` is asked to open while the
    /// margin is phased in: small enough that a whole chain in a line, every pair tight, can
    /// open together from rest (the leader then moves `(Nd + 1)` times the rate per tick, a
    /// quarter of the `a_max ts^2` a drone covers from rest in one tick).
    pub fn phase_rate(&self) -> f64 {
        let cfg = &self.cfg;
        cfg.a_max.max(0.0) * cfg.ts * cfg.ts / (4.0 * (cfg.nd + 1) as f64)
    }

    /// Whether some pair of drones (or drone Nd and the GS) is closer now than `d_min +
    /// d_margin` (than `d_min` itself without a margin), or a tether longer than `tether_max -
    /// tether_margin`.
    fn margin_violated(&self, states: &[DroneState]) -> bool {
        let dmin = self.d_min_robust();
        let tmax = self.cfg.tether_max - self.cfg.tether_margin.max(0.0);
        let tethers = (0..states.len()).any(|i| {
            let other = states.get(i + 1).map_or(self.cfg.ground_station, |s| s.p);
            let d = (states[i].p - other).norm();
            d < dmin || (self.cfg.tether_margin > 0.0 && d > tmax)
        });
        tethers
            || self
                .other_pairs(states, 0.0)
                .iter()
                .any(|&(.., d)| d < dmin)
    }

    /// The pairs of drones that are not tethered to each other, `(i, k)` with `k >= i + 2`,
    /// closer now than `d_min + d_margin + reach` (m), with their distance now.
    fn other_pairs(&self, states: &[DroneState], reach: f64) -> Vec<(usize, usize, f64)> {
        let nd = states.len();
        let within = self.d_min_robust() + self.cfg.margin + reach;
        let mut out = Vec::new();
        for i in 0..nd {
            for k in i + 2..nd {
                let d = (states[i].p - states[k].p).norm();
                if d < within {
                    out.push((i, k, d));
                }
            }
        }
        out
    }

    /// The longest a tether `now` long may be at predicted sample `j`: `tether_max -
    /// tether_margin`; when it is longer now, never longer than now (nor than `tether_max`),
    /// shortening by [`Mpc::phase_rate`] per sample until the margin is back.
    fn tether_limit_at(&self, j: usize, now: f64) -> f64 {
        let cfg = &self.cfg;
        let robust = cfg.tether_max - cfg.tether_margin.max(0.0);
        if now <= robust {
            robust
        } else {
            robust.max(now.min(cfg.tether_max) - j as f64 * self.phase_rate())
        }
    }

    /// The longest a tether `now` long may be over the applied interval: `tether_max -
    /// tether_margin`, or no longer than now (nor than `tether_max`) when it is longer.
    fn applied_tether_limit(&self, now: f64) -> f64 {
        let cfg = &self.cfg;
        let robust = cfg.tether_max - cfg.tether_margin.max(0.0);
        robust.max(now.min(cfg.tether_max))
    }

    /// The inset of half-plane `h` of drone `i`'s polygons: the largest inset among its
    /// incident polygons that carry `h` ([`MpcInput::insets`] of the solve).
    fn inset_of(&self, polys: &[ConvexPolygon], i: usize, h: &Halfspace) -> f64 {
        incident_tethers(i)
            .filter(|&t| t < polys.len())
            .filter(|&t| polys[t].halfspaces.iter().any(|g| g == h))
            .filter_map(|t| self.solve_insets.get(t).copied())
            .filter(|d| d.is_finite())
            .fold(0.0, f64::max)
    }

    /// The bound on `n . x(j)` of half-plane `h` at predicted sample `j` for a drone now at
    /// `p0`: `b - pm` (the predicted margin `pm`), and, for an inset `d > 0` (a reduced pair),
    /// the same rule on the edge moved `d` inwards; a drone beyond that edge now is asked to
    /// move towards it by [`Mpc::phase_rate`] per sample, never to come nearer the real edge.
    fn inset_bound(&self, h: &Halfspace, pm: f64, inset: f64, p0: Vec2, j: usize) -> f64 {
        let m = self.cfg.margin;
        let plain = h.b - pm;
        if inset <= 0.0 {
            return plain;
        }
        let b_in = h.b - inset;
        let now = h.n.dot(&p0);
        let room = b_in - now;
        if room >= 0.0 {
            plain.min(b_in - m - self.cfg.predicted_margin.min(0.5 * room))
        } else {
            plain.min((b_in - m).max(now - j as f64 * self.phase_rate()))
        }
    }

    /// The distance a pair `d_now` apart must keep at predicted sample `j`: `d_min + d_margin`;
    /// when the margin is phased in, `min(d_min + d_margin, d_now + j rate)` (never closer
    /// than now, opening by [`Mpc::phase_rate`] per sample until the whole margin is back).
    fn d_min_at(&self, j: usize, d_now: f64) -> f64 {
        let full = self.d_min_robust();
        if self.phased {
            full.min(d_now + j as f64 * self.phase_rate())
        } else {
            full
        }
    }

    /// Builds and solves the conic program with safe set `polys`. `None` when not solved.
    fn solve(
        &mut self,
        input: &MpcInput<'_>,
        polys: &[ConvexPolygon],
        lin: &[Vec<Vec2>],
    ) -> (Option<Plan>, SolveStatus) {
        let mut ws = std::mem::take(&mut self.ws);
        let out = self.solve_in(&mut ws, input, polys, lin);
        self.ws = ws;
        out
    }

    /// [`Mpc::solve`] with the reusable buffers and solver of `ws`.
    fn solve_in(
        &self,
        ws: &mut Workspace,
        input: &MpcInput<'_>,
        polys: &[ConvexPolygon],
        lin: &[Vec<Vec2>],
    ) -> (Option<Plan>, SolveStatus) {
        let cfg = &self.cfg;
        let nd = cfg.nd;
        let n = cfg.horizon;
        let lay = Layout { nd, n };
        let nz = lay.len();
        let m = cfg.margin;
        let x0 = input.states;
        let u_prev: Vec<Vec2> = match &self.last_u {
            Some(u) if u.len() == nd => u.clone(),
            _ => x0.iter().map(|s| s.p).collect(),
        };

        let (p_tri, q) = self.cost_terms(&lay, input, &u_prev);

        let Workspace {
            eq,
            ineq,
            soc,
            soc_dims,
            caps,
            a,
            b,
            cones,
            cached,
            counters,
            capture,
            captured,
            min_rows,
        } = ws;
        let capture = *capture && !cfg.condensed;
        min_rows.clear();
        eq.clear();
        ineq.clear();
        soc.clear();
        soc_dims.clear();
        caps.resize(nd, [Reservation::default(); 3]);

        let mut rows = Build {
            lay: Layout { nd, n },
            x0,
            m,
            capture,
            eq,
            ineq,
            soc,
            soc_dims,
            caps,
            min_rows,
        };
        self.dynamics_rows(&mut rows);
        // Each drone's constraint set: the non-redundant edges of the polygons of its tethers.
        let drone_hs: Vec<Vec<Halfspace>> =
            (0..nd).map(|i| drone_halfspaces(polys, i, nd)).collect();
        self.applied_rows(&mut rows, &drone_hs);
        // Predicted samples j = 1..N.
        let samples = self.samples(&mut rows, polys, &drone_hs);
        for j in 1..=n {
            for i in 0..nd {
                self.drone_sample_rows(&mut rows, &drone_hs, &samples, j, i);
            }
            self.distance_rows(&mut rows, lin, &samples, j);
            self.tether_sample_rows(&mut rows, j);
        }
        let Build {
            eq,
            ineq,
            soc,
            soc_dims,
            min_rows,
            ..
        } = rows;

        // The condensed program: inputs only; the dynamics are built into every row.
        let condensed_rows: (Rows, Rows, Rows);
        let (nz, p_mat, q, eq, ineq, soc): (usize, CscMatrix<f64>, Vec<f64>, &Rows, &Rows, &Rows) =
            if cfg.condensed {
                let (nu, p_mat, qu, c) = self.condense(&lay, x0, &p_tri, &q, ineq, soc);
                condensed_rows = c;
                (
                    nu,
                    p_mat,
                    qu,
                    &condensed_rows.0,
                    &condensed_rows.1,
                    &condensed_rows.2,
                )
            } else {
                let (pi, pj, pv) = p_tri;
                (
                    nz,
                    CscMatrix::new_from_triplets(nz, nz, pi, pj, pv),
                    q,
                    &*eq,
                    &*ineq,
                    &*soc,
                )
            };

        // Assemble A and b.
        a.fill(&[eq, ineq, soc], nz, b);
        cones.clear();
        cones.push(SupportedConeT::ZeroConeT(eq.len()));
        cones.push(SupportedConeT::NonnegativeConeT(ineq.len()));
        cones.extend(
            soc_dims
                .iter()
                .map(|&d| SupportedConeT::SecondOrderConeT(d)),
        );
        counters.solves += 1;
        let mut program = capture.then(|| ConicProgram {
            n: nz,
            m: a.m,
            p: triplets(&p_mat),
            q: q.clone(),
            a: triplets(&a.to_clarabel()),
            b: b.clone(),
            zero: eq.len(),
            nonneg: ineq.len(),
            soc: soc_dims.clone(),
            min_distance: std::mem::take(min_rows),
            layout: ProgramLayout { nd, horizon: n },
            status: String::new(),
            objective: f64::NAN,
            solution: Vec::new(),
        });

        // Same pattern as the cached solver: copy the values in, skip the setup.
        let same_pattern = cached.as_ref().is_some_and(|c| {
            c.a_colptr == a.colptr
                && c.a_rowval == a.rowval
                && c.cones == *cones
                && c.p.colptr == p_mat.colptr
                && c.p.rowval == p_mat.rowval
        });
        let mut updated = false;
        if same_pattern && let Some(c) = cached.as_mut() {
            let mut ok = true;
            if c.p.nzval != p_mat.nzval {
                ok = c.solver.update_P(&p_mat.nzval).is_ok();
                c.p.nzval.clone_from(&p_mat.nzval);
            }
            updated = ok
                && c.solver.update_q(&q).is_ok()
                && c.solver.update_A(&a.nzval).is_ok()
                && c.solver.update_b(&*b).is_ok();
        }
        if !updated {
            *cached = None;
            let Ok(settings) = solver_settings() else {
                return (None, SolveStatus::InvalidSettings);
            };
            let a_mat = a.to_clarabel();
            match DefaultSolver::new(&p_mat, &q, &a_mat, b, cones, settings) {
                Ok(solver) => {
                    *cached = Some(Cached {
                        solver,
                        p: p_mat,
                        a_colptr: a.colptr.clone(),
                        a_rowval: a.rowval.clone(),
                        cones: cones.clone(),
                    });
                }
                Err(e) => return (None, SolveStatus::SetupFailed(e.to_string())),
            }
            counters.setups += 1;
        }
        let Some(c) = cached.as_mut() else {
            return (None, SolveStatus::SetupFailed("no solver".into()));
        };
        let solver = &mut c.solver;
        solver.solve();
        counters.iterations += u64::from(solver.solution.iterations);
        let status = solver.solution.status;
        if let Some(mut p) = program.take() {
            p.status = format!("{status:?}");
            p.objective = solver.solution.obj_val;
            p.solution.clone_from(&solver.solution.x);
            captured.push(p);
        }
        if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            // A solver that failed is not reused: the next program gets a fresh setup.
            *cached = None;
            return (None, SolveStatus::Solver(status));
        }
        let z = &solver.solution.x;
        if z.iter().any(|v| !v.is_finite()) {
            return (None, SolveStatus::NonFinite);
        }
        (Some(self.decode(&lay, x0, z)), SolveStatus::Solver(status))
    }

    /// The cost (3.32a): tracking of the goals at every sample and the input rate, as the
    /// triplets of `P` and the vector `q`.
    fn cost_terms(
        &self,
        lay: &Layout,
        input: &MpcInput<'_>,
        u_prev: &[Vec2],
    ) -> (Triplets, Vec<f64>) {
        let cfg = &self.cfg;
        let (nd, n) = (lay.nd, lay.n);
        let nz = lay.len();
        let mut pi = Vec::new();
        let mut pj = Vec::new();
        let mut pv = Vec::new();
        let mut q = vec![0.0; nz];
        let qw = cfg.q_weight;
        let tu = cfg.tu_weight;
        for j in 1..=n {
            for i in 0..nd {
                for c in 0..2 {
                    let k = lay.x(j, i, c);
                    pi.push(k);
                    pj.push(k);
                    pv.push(2.0 * qw);
                    q[k] -= 2.0 * qw * input.goals[i][c];
                }
            }
        }
        for j in 0..n {
            for i in 0..nd {
                for c in 0..2 {
                    let k = lay.u(j, i, c);
                    // Diagonal: one rate term with the previous input, one with the next.
                    let mut diag = 2.0 * tu;
                    if j + 1 < n {
                        diag += 2.0 * tu;
                    }
                    pi.push(k);
                    pj.push(k);
                    pv.push(diag);
                    if j == 0 {
                        q[k] -= 2.0 * tu * u_prev[i][c];
                    } else {
                        let kprev = lay.u(j - 1, i, c);
                        pi.push(kprev);
                        pj.push(k);
                        pv.push(-2.0 * tu);
                    }
                }
            }
        }
        ((pi, pj, pv), q)
    }

    /// The dynamics (3.32b) (none when condensed) and the terminal rest (3.32j).
    fn dynamics_rows(&self, rows: &mut Build<'_>) {
        let cfg = &self.cfg;
        let (nd, n) = (rows.lay.nd, rows.lay.n);
        let (lay, x0) = (&rows.lay, rows.x0);
        let eq = &mut *rows.eq;
        // Dynamics (3.32b): x(j+1) = F x(j) + G u(j).
        let f = &self.tick_f;
        let g = &self.tick_g;
        for j in 0..if cfg.condensed { 0 } else { n } {
            for i in 0..nd {
                let xi = x0[i].to_vector();
                // The structural zeros of F and G (the axes are decoupled) are left out; they
                // are the same at every tick.
                for r in 0..4 {
                    eq.add(lay.x(j + 1, i, r), 1.0);
                    for c in 0..2 {
                        if g[(r, c)] != 0.0 {
                            eq.add(lay.u(j, i, c), -g[(r, c)]);
                        }
                    }
                    let mut rhs = 0.0;
                    if j == 0 {
                        rhs = (f.row(r) * xi)[0];
                    } else {
                        for c in 0..4 {
                            if f[(r, c)] != 0.0 {
                                eq.add(lay.x(j, i, c), -f[(r, c)]);
                            }
                        }
                    }
                    eq.end(rhs);
                }
            }
        }
        // Terminal rest (3.32j).
        for i in 0..nd {
            for c in 2..4 {
                eq.push(&[(lay.x(n, i, c), 1.0)], 0.0);
            }
        }
    }

    /// The applied interval's rows: input bounds, the polygons over every substep, the tether
    /// cones.
    fn applied_rows(&self, rows: &mut Build<'_>, drone_hs: &[Vec<Halfspace>]) {
        let nd = rows.lay.nd;
        let m = rows.m;
        let (lay, x0) = (&rows.lay, rows.x0);
        let (ineq, soc, soc_dims, caps) = (
            &mut *rows.ineq,
            &mut *rows.soc,
            &mut *rows.soc_dims,
            &mut *rows.caps,
        );
        // The applied interval, exactly at every substep.
        for i in 0..nd {
            let xi = x0[i].to_vector();
            for c in 0..2 {
                let (lo, hi) = self.applied_interval(&x0[i], c);
                ineq.push(&[(lay.u(0, i, c), 1.0)], hi);
                ineq.push(&[(lay.u(0, i, c), -1.0)], -lo);
            }
            // Polygons of both tethers of drone i over the applied interval.
            {
                let first = ineq.len();
                for h in &drone_hs[i] {
                    // The margin applies to u itself: dividing it by the small gains of the
                    // first substeps would demand centimetres of room from a drone at rest on
                    // an edge.
                    if let Some(best) = self.applied_edge_bound(&xi, h) {
                        ineq.push(
                            &[(lay.u(0, i, 0), h.n.x), (lay.u(0, i, 1), h.n.y)],
                            best - m,
                        );
                    }
                }
                let rows = reserve_rows(&mut caps[i][0], ineq.len() - first);
                while ineq.len() < first + rows {
                    ineq.push(&[(lay.u(0, i, 0), 0.0), (lay.u(0, i, 1), 0.0)], 1.0);
                }
            }
        }
        // The tether cones of the applied interval (see `applied_tether_cones`).
        for (i, other, t, d, _) in self.applied_tether_cones(x0) {
            // |fa - fb + gain (ua - ub)| <= L   <=>   [L/gain; (ua - ub) + (fa - fb)/gain] in SOC.
            soc.push(&[], t);
            for c in 0..2 {
                soc.add(lay.u(0, i, c), -1.0);
                if let Some(o) = other {
                    soc.add(lay.u(0, o, c), 1.0);
                }
                soc.end(d[c]);
            }
            soc_dims.push(3);
        }
    }

    /// What the rows of every predicted sample share: the inner instants, the polygon edges
    /// each drone's reach box can touch (with their margins and insets) and their reserved
    /// counts, the pairs near enough for a distance row.
    fn samples(
        &self,
        rows: &mut Build<'_>,
        polys: &[ConvexPolygon],
        drone_hs: &[Vec<Halfspace>],
    ) -> Samples {
        let cfg = &self.cfg;
        let (nd, n) = (rows.lay.nd, rows.lay.n);
        let m = rows.m;
        let x0 = rows.x0;
        let caps = &mut *rows.caps;
        let k_in = cfg.inner_samples;
        let inner: Vec<usize> = (1..=k_in)
            .map(|r| r * cfg.substeps / (k_in + 1))
            .filter(|&s| s > 0)
            .collect();
        // The polygon rows of the predicted samples: the edges the largest reach box (j = N)
        // can touch, each with its margin, at every sample (at an earlier sample, with a smaller
        // box, an edge the box cannot touch is redundant: the same rows at every sample keep the
        // sparsity pattern fixed at no cost in exactness), padded to the reserved count.
        let last_box = reach_box(cfg, n as f64 * cfg.ts);
        let pred_hs: Vec<Vec<(Halfspace, f64, f64)>> = (0..nd)
            .map(|i| {
                let p0 = x0[i].p;
                drone_hs[i]
                    .iter()
                    .filter_map(|h| {
                        // The predicted margin never asks for more than half the room the drone
                        // has now: a drone near an edge may still close in on it (halving its
                        // distance each tick at most), one farther away keeps the whole margin.
                        let room = (h.b - h.n.dot(&p0)).max(0.0);
                        let pm = m + cfg.predicted_margin.min(0.5 * room);
                        let inset = self.inset_of(polys, i, h);
                        let l1 = h.n.x.abs() + h.n.y.abs();
                        (h.n.dot(&p0) + last_box * l1 > h.b - pm - inset).then_some((*h, pm, inset))
                    })
                    .collect()
            })
            .collect();
        let pred_rows: Vec<usize> = (0..nd)
            .map(|i| reserve_rows(&mut caps[i][1], pred_hs[i].len()))
            .collect();
        let near_pairs = self.other_pairs(x0, 2.0 * SQRT_2 * last_box);
        let gs_pairs: Vec<(usize, f64)> = (0..nd.saturating_sub(1))
            .map(|i| (i, (x0[i].p - cfg.ground_station).norm()))
            .filter(|&(_, d)| d < cfg.gs_keep_out + m + SQRT_2 * last_box)
            .collect();
        let first_r = reach_box(cfg, cfg.ts);
        Samples {
            inner,
            pred_hs,
            pred_rows,
            near_pairs,
            gs_pairs,
            first_r,
        }
    }

    /// Drone `i`'s rows at predicted sample `j`: velocity and acceleration bounds, the reach
    /// box, its polygons at the sample and inside the interval, and at `j = 1` the braking
    /// room.
    fn drone_sample_rows(
        &self,
        rows: &mut Build<'_>,
        drone_hs: &[Vec<Halfspace>],
        s: &Samples,
        j: usize,
        i: usize,
    ) {
        let cfg = &self.cfg;
        let n = rows.lay.n;
        let m = rows.m;
        let (kp, kv) = (cfg.model.k_pos, cfg.model.k_vel);
        let (lay, x0) = (&rows.lay, rows.x0);
        let (ineq, caps) = (&mut *rows.ineq, &mut *rows.caps);
        let (inner, pred_hs, pred_rows, first_r) = (&s.inner, &s.pred_hs, &s.pred_rows, s.first_r);
        let t = j as f64 * cfg.ts;
        let box_r = reach_box(cfg, t);
        let p0 = x0[i].p;
        // Velocity bounds (3.48); at j = N the terminal rest fixes them.
        if j < n {
            for c in 2..4 {
                ineq.push(&[(lay.x(j, i, c), 1.0)], cfg.v_max - m);
                ineq.push(&[(lay.x(j, i, c), -1.0)], cfg.v_max - m);
            }
            // Acceleration at the start of interval j (3.47).
            for c in 0..2 {
                let coeffs = [
                    (lay.u(j, i, c), kv * kp),
                    (lay.x(j, i, c), -kv * kp),
                    (lay.x(j, i, c + 2), -kv),
                ];
                ineq.push(&coeffs, cfg.a_max - m);
                let neg: Vec<(usize, f64)> = coeffs.iter().map(|&(k, v)| (k, -v)).collect();
                ineq.push(&neg, cfg.a_max - m);
            }
        }
        // Reach box (makes pruning exact).
        for c in 0..2 {
            ineq.push(&[(lay.x(j, i, c), 1.0)], p0[c] + box_r);
            ineq.push(&[(lay.x(j, i, c), -1.0)], -(p0[c] - box_r));
        }
        // Polygons (visibility rule), pruned to the edges the box can reach, at the
        // sample and at instants inside the interval that starts there.
        let first = ineq.len();
        for (h, pm, inset) in &pred_hs[i] {
            ineq.push(
                &[(lay.x(j, i, 0), h.n.x), (lay.x(j, i, 1), h.n.y)],
                self.inset_bound(h, *pm, *inset, p0, j),
            );
        }
        while ineq.len() < first + pred_rows[i] {
            ineq.push(&[(lay.x(j, i, 0), 0.0), (lay.x(j, i, 1), 0.0)], 1.0);
        }
        let next_r = reach_box(cfg, t + cfg.ts);
        if !inner.is_empty() {
            for h in &drone_hs[i] {
                let room = (h.b - h.n.dot(&p0)).max(0.0);
                let pm = m + cfg.predicted_margin.min(0.5 * room);
                let l1 = h.n.x.abs() + h.n.y.abs();
                // Inner instants of every predicted interval: a plan constrained only at
                // the samples could commit to a speed towards an edge that no input can
                // stop within the edge once the interval becomes the applied one.
                if j == n || h.n.dot(&p0) + next_r * l1 <= h.b - pm {
                    continue;
                }
                for &sidx in inner {
                    let (fs, gs) = &self.sub[sidx];
                    ineq.push(
                        &[
                            (lay.x(j, i, 0), h.n.x * fs[(0, 0)]),
                            (lay.x(j, i, 2), h.n.x * fs[(0, 2)]),
                            (lay.x(j, i, 1), h.n.y * fs[(1, 1)]),
                            (lay.x(j, i, 3), h.n.y * fs[(1, 3)]),
                            (lay.u(j, i, 0), h.n.x * gs[(0, 0)]),
                            (lay.u(j, i, 1), h.n.y * gs[(1, 1)]),
                        ],
                        h.b - pm,
                    );
                }
            }
        }
        // The end of the applied interval, where the tail would start: the drone can
        // still brake within each edge near it, `n . p + c sum_c (n_c v_c)+ <= b - m`
        // with `c` = [`Mpc::brake`] (each axis brakes on its own and overshoots by at
        // most `c |v_c|`; the positive parts are one row per sign pattern). A plan
        // constrained only at the samples could end the tick heading out of an edge
        // faster than any reference can stop (sweep-s13-d16-0000: 1.5 mm inside at
        // 0.13 m/s; the last feasible set was infeasible the next tick, and so was
        // every branch of the filter). Never asked beyond what the drone needs now.
        if j == 1 && n > 1 {
            let first = ineq.len();
            let c = self.brake;
            let v0 = x0[i].v;
            for h in &drone_hs[i] {
                let l1 = h.n.x.abs() + h.n.y.abs();
                if h.n.dot(&p0) + (first_r + c * cfg.v_max) * l1 <= h.b - m {
                    continue;
                }
                let need_now =
                    h.n.dot(&p0) + c * ((h.n.x * v0.x).max(0.0) + (h.n.y * v0.y).max(0.0));
                let bound = (h.b - m).max(need_now);
                for (wx, wy) in [(1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                    ineq.push(
                        &[
                            (lay.x(j, i, 0), h.n.x),
                            (lay.x(j, i, 1), h.n.y),
                            (lay.x(j, i, 2), wx * c * h.n.x),
                            (lay.x(j, i, 3), wy * c * h.n.y),
                        ],
                        bound,
                    );
                }
            }
            let rows = reserve_rows(&mut caps[i][2], ineq.len() - first);
            while ineq.len() < first + rows {
                ineq.push(
                    &[
                        (lay.x(j, i, 0), 0.0),
                        (lay.x(j, i, 1), 0.0),
                        (lay.x(j, i, 2), 0.0),
                        (lay.x(j, i, 3), 0.0),
                    ],
                    1.0,
                );
            }
        }
    }

    /// The distance rows of predicted sample `j`: drone Nd from the GS, consecutive drones
    /// (3.32h), every other drone from the GS, every other near pair; linearised.
    fn distance_rows(&self, rows: &mut Build<'_>, lin: &[Vec<Vec2>], s: &Samples, j: usize) {
        let cfg = &self.cfg;
        let nd = rows.lay.nd;
        let m = rows.m;
        let capture = rows.capture;
        let (lay, x0) = (&rows.lay, rows.x0);
        let (eq, ineq, min_rows) = (&*rows.eq, &mut *rows.ineq, &mut *rows.min_rows);
        let (gs_pairs, near_pairs) = (&s.gs_pairs, &s.near_pairs);
        let box_r = reach_box(cfg, j as f64 * cfg.ts);
        // Drone Nd keeps d_min from the GS as from a drone (beyond the thesis: a drone
        // parked on the GS would sit on its winch), linearised the same way.
        {
            let i = nd - 1;
            let dir = lin_direction(lin[j][i] - cfg.ground_station, x0[i].p - cfg.ground_station);
            if capture {
                min_rows.push(MinDistanceRow {
                    row: eq.len() + ineq.len(),
                    a: [lay.x(j, i, 0), lay.x(j, i, 1)],
                    b: None,
                    point: [cfg.ground_station.x, cfg.ground_station.y],
                    distance: cfg.d_min + m,
                });
            }
            let dmin = self.d_min_at(j, (x0[i].p - cfg.ground_station).norm());
            ineq.push(
                &[(lay.x(j, i, 0), -dir.x), (lay.x(j, i, 1), -dir.y)],
                -(dmin + m) - dir.dot(&cfg.ground_station),
            );
        }
        // Minimum distance between consecutive drones (3.32h), linearised.
        for i in 0..nd.saturating_sub(1) {
            let dir = lin_direction(lin[j][i] - lin[j][i + 1], x0[i].p - x0[i + 1].p);
            if capture {
                min_rows.push(MinDistanceRow {
                    row: eq.len() + ineq.len(),
                    a: [lay.x(j, i, 0), lay.x(j, i, 1)],
                    b: Some([lay.x(j, i + 1, 0), lay.x(j, i + 1, 1)]),
                    point: [0.0; 2],
                    distance: cfg.d_min + m,
                });
            }
            // dir . (p_i - p_{i+1}) >= d_min (+ the robust margin).
            let dmin = self.d_min_at(j, (x0[i].p - x0[i + 1].p).norm());
            ineq.push(
                &[
                    (lay.x(j, i, 0), -dir.x),
                    (lay.x(j, i, 1), -dir.y),
                    (lay.x(j, i + 1, 0), dir.x),
                    (lay.x(j, i + 1, 1), dir.y),
                ],
                -(dmin + m),
            );
        }
        // Every other pair of drones (beyond the thesis, which constrains consecutive
        // drones only: two drones of a folded chain must not meet either), linearised the
        // same way. A pair that the reach boxes cannot bring within d_min by sample j keeps
        // a zero row there (the pattern stays the same); pairs they cannot bring together
        // within the horizon have no rows.
        // Every drone but Nd keeps `gs_keep_out` from the GS (never asked to be farther
        // than it is now plus the phase-in rate per sample), where the reach box can bring
        // it that near by sample j.
        for &(i, d_now) in gs_pairs {
            let keep = cfg.gs_keep_out.min(d_now + j as f64 * self.phase_rate());
            if d_now >= keep + m + SQRT_2 * box_r {
                ineq.push(&[(lay.x(j, i, 0), 0.0), (lay.x(j, i, 1), 0.0)], 1.0);
                continue;
            }
            let gs = cfg.ground_station;
            let dir = lin_direction(lin[j][i] - gs, x0[i].p - gs);
            ineq.push(
                &[(lay.x(j, i, 0), -dir.x), (lay.x(j, i, 1), -dir.y)],
                -(keep + m) - dir.dot(&gs),
            );
        }
        for &(i, k, d_now) in near_pairs {
            let dmin = self.d_min_at(j, d_now);
            if d_now >= dmin + m + 2.0 * SQRT_2 * box_r {
                let zero = [
                    (lay.x(j, i, 0), 0.0),
                    (lay.x(j, i, 1), 0.0),
                    (lay.x(j, k, 0), 0.0),
                    (lay.x(j, k, 1), 0.0),
                ];
                ineq.push(&zero, 1.0);
                continue;
            }
            let dir = lin_direction(lin[j][i] - lin[j][k], x0[i].p - x0[k].p);
            if capture {
                min_rows.push(MinDistanceRow {
                    row: eq.len() + ineq.len(),
                    a: [lay.x(j, i, 0), lay.x(j, i, 1)],
                    b: Some([lay.x(j, k, 0), lay.x(j, k, 1)]),
                    point: [0.0; 2],
                    distance: cfg.d_min + m,
                });
            }
            ineq.push(
                &[
                    (lay.x(j, i, 0), -dir.x),
                    (lay.x(j, i, 1), -dir.y),
                    (lay.x(j, k, 0), dir.x),
                    (lay.x(j, k, 1), dir.y),
                ],
                -(dmin + m),
            );
        }
    }

    /// The tether cones of predicted sample `j`.
    fn tether_sample_rows(&self, rows: &mut Build<'_>, j: usize) {
        let cfg = &self.cfg;
        let nd = rows.lay.nd;
        let m = rows.m;
        let (lay, x0) = (&rows.lay, rows.x0);
        let (soc, soc_dims) = (&mut *rows.soc, &mut *rows.soc_dims);
        // Tether length (beyond the thesis), with braking room at the predicted samples:
        // both ends may leave their chord by the predicted margin between samples, so a
        // tether keeps twice that below its limit (never more than half the room it has now),
        // and the next tick's exactly constrained interval, or the tail of this plan, stays
        // below.
        for i in 0..nd {
            let other = if i + 1 < nd {
                x0[i + 1].p
            } else {
                cfg.ground_station
            };
            let now = (x0[i].p - other).norm();
            let limit = self.tether_limit_at(j, now);
            let room = (limit - now).max(0.0);
            let keep = (2.0 * cfg.predicted_margin).min(0.5 * room);
            soc.push(&[], limit - m - keep);
            for c in 0..2 {
                if i + 1 < nd {
                    soc.push(&[(lay.x(j, i, c), -1.0), (lay.x(j, i + 1, c), 1.0)], 0.0);
                } else {
                    soc.push(&[(lay.x(j, i, c), -1.0)], -cfg.ground_station[c]);
                }
            }
            soc_dims.push(3);
        }
    }

    /// The condensed program (inputs only, the dynamics built into every row): its size, `P`,
    /// `q`, and the equality, inequality and cone rows.
    fn condense(
        &self,
        lay: &Layout,
        x0: &[DroneState],
        p_tri: &Triplets,
        q: &[f64],
        ineq: &Rows,
        soc: &Rows,
    ) -> (usize, CscMatrix<f64>, Vec<f64>, (Rows, Rows, Rows)) {
        let (nd, n) = (lay.nd, lay.n);
        let f = &self.tick_f;
        let g = &self.tick_g;
        let mut free = Vec::with_capacity(n + 1);
        let mut fpow = nalgebra::Matrix4::<f64>::identity();
        for _ in 0..=n {
            free.push(x0.iter().map(|s| fpow * s.to_vector()).collect());
            fpow = f * fpow;
        }
        let mut fg = Vec::with_capacity(n);
        let mut m = *g;
        for _ in 0..n {
            fg.push(m);
            m = f * m;
        }
        let cond = Condenser { lay, free, fg };
        let nu = lay.inputs();
        // Cost: every state entry of P is diagonal (the tracking terms).
        let mut dense = nalgebra::DMatrix::<f64>::zeros(nu, nu);
        let mut qu = vec![0.0; nu];
        let mut buf = Vec::new();
        for ((&r, &c), &v) in p_tri.0.iter().zip(&p_tri.1).zip(&p_tri.2) {
            if r < nu && c < nu {
                dense[(r, c)] += v;
                if r != c {
                    dense[(c, r)] += v;
                }
            } else {
                // 0.5 v x^2 with x = k + a.u: 0.5 v (a.u)^2 + v k a.u.
                let k = -cond.lower(&[(r, 1.0)], 0.0, &mut buf);
                for &(a_idx, a) in &buf {
                    qu[a_idx] += v * k * a;
                    for &(b_idx, bb) in &buf {
                        dense[(a_idx, b_idx)] += v * a * bb;
                    }
                }
            }
        }
        for (k, &qk) in q.iter().enumerate() {
            if qk == 0.0 {
                continue;
            }
            if k < nu {
                qu[k] += qk;
            } else {
                cond.lower(&[(k, 1.0)], 0.0, &mut buf);
                for &(a_idx, a) in &buf {
                    qu[a_idx] += qk * a;
                }
            }
        }
        let (mut ti, mut tj, mut tv) = (Vec::new(), Vec::new(), Vec::new());
        for c in 0..nu {
            for r in 0..=c {
                if dense[(r, c)] != 0.0 {
                    ti.push(r);
                    tj.push(c);
                    tv.push(dense[(r, c)]);
                }
            }
        }
        // Only the terminal rest remains as equalities.
        let mut eq_c = Rows::default();
        for i in 0..nd {
            for c in 2..4 {
                let rhs = cond.lower(&[(lay.x(n, i, c), 1.0)], 0.0, &mut buf);
                eq_c.push(&buf, rhs);
            }
        }
        let ineq_c = cond.lower_rows(ineq);
        let soc_c = cond.lower_rows(soc);
        (
            nu,
            CscMatrix::new_from_triplets(nu, nu, ti, tj, tv),
            qu,
            (eq_c, ineq_c, soc_c),
        )
    }

    /// The plan of the solution `z`: the inputs and the predicted states.
    fn decode(&self, lay: &Layout, x0: &[DroneState], z: &[f64]) -> Plan {
        let cfg = &self.cfg;
        let (nd, n) = (lay.nd, lay.n);
        let f = &self.tick_f;
        let g = &self.tick_g;
        let inputs: Vec<Vec<[f64; 2]>> = (0..n)
            .map(|j| {
                (0..nd)
                    .map(|i| [z[lay.u(j, i, 0)], z[lay.u(j, i, 1)]])
                    .collect()
            })
            .collect();
        let mut states = vec![x0.iter().map(|s| [s.p.x, s.p.y, s.v.x, s.v.y]).collect()];
        if cfg.condensed {
            let mut x: Vec<nalgebra::Vector4<f64>> = x0.iter().map(|s| s.to_vector()).collect();
            for u in &inputs {
                for (xi, ui) in x.iter_mut().zip(u) {
                    *xi = f * *xi + g * nalgebra::Vector2::new(ui[0], ui[1]);
                }
                states.push(x.iter().map(|v| [v[0], v[1], v[2], v[3]]).collect());
            }
        } else {
            for j in 1..=n {
                states.push(
                    (0..nd)
                        .map(|i| {
                            [
                                z[lay.x(j, i, 0)],
                                z[lay.x(j, i, 1)],
                                z[lay.x(j, i, 2)],
                                z[lay.x(j, i, 3)],
                            ]
                        })
                        .collect(),
                );
            }
        }
        Plan { inputs, states }
    }
}

/// Clarabel's settings for the MPC's conic program (also what the peer comparison hands it):
/// tolerances 1e-6, no equilibration, no iterative refinement, no presolve (it only drops rows
/// with infinite bounds, there are none, and a presolved solver refuses data updates).
pub fn solver_settings() -> Result<DefaultSettings<f64>, String> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(100)
        .tol_gap_abs(1e-6)
        .tol_gap_rel(1e-6)
        .tol_feas(1e-6)
        .equilibrate_enable(false)
        .iterative_refinement_enable(false)
        .presolve_enable(false)
        .build()
        .map_err(|e| format!("{e:?}"))
}

/// Half-width per axis of the box each drone's predicted position stays in, around its
/// current position, at time `t` ahead: what the velocity bound allows plus 0.3 m for the
/// overshoot between samples. It never binds in practice and lets the polygon edges beyond it
/// be dropped exactly.
fn reach_box(cfg: &MpcConfig, t: f64) -> f64 {
    cfg.v_max * t + 0.3
}

/// The half-planes constraining drone `i`: the non-redundant edges of the intersection of the
/// polygons of its tethers (each kept exactly as given). When the intersection is empty (a
/// stale set that no longer contains the drone) every half-plane is kept: the program is then
/// infeasible as it should be.
fn drone_halfspaces(polys: &[ConvexPolygon], i: usize, nd: usize) -> Vec<Halfspace> {
    let all: Vec<Halfspace> = incident_tethers(i)
        .filter(|&t| t < nd)
        .filter_map(|t| polys.get(t))
        .flat_map(|p| p.halfspaces.iter().copied())
        .collect();
    let bound = 1e4;
    let clipped = ConvexPolygon::from_halfspaces(all.clone(), bound);
    if clipped.vertices.len() < 3 {
        return all;
    }
    let tol = 1e-9 * (1.0 + bound);
    let mut kept: Vec<Halfspace> = all
        .iter()
        .filter(|h| {
            clipped
                .vertices
                .iter()
                .filter(|v| h.eval(**v).abs() <= tol)
                .count()
                >= 2
        })
        .copied()
        .collect();
    kept.dedup();
    kept
}

/// Margin, m, of the tether-length cones of the applied interval (see the cone sampling).
const TETHER_CURVATURE_MARGIN: f64 = 0.008;

/// The least `n . u` over the box of intervals `[(lo_x, hi_x), (lo_y, hi_y)]` (a hair above,
/// so that the row stays feasible to the solver's tolerance), `-inf` for an unbounded box.
fn hardest_brake(n: Vec2, boxed: [(f64, f64); 2]) -> f64 {
    let least = |w: f64, (lo, hi): (f64, f64)| {
        if w == 0.0 { 0.0 } else { (w * lo).min(w * hi) }
    };
    let v = least(n.x, boxed[0]) + least(n.y, boxed[1]);
    if v.is_finite() {
        v + 1e-7
    } else {
        f64::NEG_INFINITY
    }
}

/// Narrows `[lo, hi]` to the `u` with `|free + gain u| <= bound`.
fn bound_interval(free: f64, gain: f64, bound: f64, lo: &mut f64, hi: &mut f64) {
    if gain.abs() < 1e-12 {
        return;
    }
    let a = (-bound - free) / gain;
    let b = (bound - free) / gain;
    *lo = lo.max(a.min(b));
    *hi = hi.min(a.max(b));
}

/// Unit direction for the linearised distance constraint: the linearisation point's, else the
/// current one's, else x.
fn lin_direction(preferred: Vec2, current: Vec2) -> Vec2 {
    if preferred.norm() > 1e-9 {
        preferred.normalize()
    } else if current.norm() > 1e-9 {
        current.normalize()
    } else {
        Vec2::new(1.0, 0.0)
    }
}

/// A plan that holds every drone where it is (used before any plan exists).
fn hold_plan(states: &[DroneState], n: usize) -> Plan {
    let u: Vec<[f64; 2]> = states.iter().map(|s| [s.p.x, s.p.y]).collect();
    let x: Vec<[f64; 4]> = states
        .iter()
        .map(|s| [s.p.x, s.p.y, s.v.x, s.v.y])
        .collect();
    Plan {
        inputs: vec![u; n],
        states: vec![x; n + 1],
    }
}

#[cfg(test)]
mod tests;
