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
    /// estimate could not tell from noise; a pair phasing its `d_min` margin in opens from
    /// where the truth may be ([`Mpc::d_min_at`]).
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
    /// Solve the distance rows of the drones that are not neighbours by constraint generation
    /// on a tick with at least this many such pairs within reach ([`Mpc`]'s far pairs): the
    /// program with the pairs that were near their bound at the last solve, then with every
    /// pair its solution breaks added, until none does. The same optimum as the program with
    /// every pair (a relaxation's optimum that meets every row is the whole program's), found
    /// with fewer coupling rows. Below it (and with `usize::MAX`) every pair's rows are built
    /// into one program.
    pub lazy_far_pairs_from: usize,
    /// Solve the sparse program with the MPC's own interior-point method ([`ipm`]: the cone
    /// rows eliminated, the `n + e` rows of the reduced KKT system factored) on chains of at
    /// least this many drones, Clarabel deciding every program it does not solve; below it
    /// (and with `usize::MAX`) Clarabel solves every program.
    pub own_solver_from: usize,
}

impl MpcConfig {
    /// Slack, m, under which a far pair's distance rows count as near their bound: the pairs
    /// the next tick's first program keeps ([`MpcConfig::lazy_far_pairs_from`]). One tick of
    /// two drones closing at full speed along an axis, `2 v_max ts` (1 m with table 4.2): a
    /// pair farther from its bound than that is rarely reached by the next plan. Only the
    /// number of programs solved depends on it, and the plan within the solver's tolerance.
    /// Measured on the growth bench's Nd = 16 mission (`mpc-breakdown --as-run --ipm-repeat 1
    /// --replays 3`): 203 programs for 201 ticks and a step p99 of 5.2-6.3 ms, against 258 and
    /// 10.3-10.7 ms with the 0.05 m used before; p50 alike (3.2-4.2 ms); Nd = 12: p99 4.3 ->
    /// 1.8 ms.
    pub fn far_seed_slack(&self) -> f64 {
        2.0 * self.v_max * self.ts
    }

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
            d_min: p.d_min.max(pair_contact_floor(p)),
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
            // A drone and the GS at rest: 0.71 m with table 4.2.
            gs_keep_out: keep_out_between_samples(p, 1.0),
            // Measured on thesis-known: the sparse program solves faster (fewer nonzeros).
            condensed: false,
            // 10 pairs: no chain of 5 or fewer drones has as many (their programs are solved
            // whole, as before), and below it the relaxation saved nothing measurable (chain-10,
            // 13 pairs per tick: 1.13x; the growth bench's Nd = 10 mission, 33: 1.25x; Nd = 16,
            // 100: 1.55x; `mpc-breakdown`).
            lazy_far_pairs_from: 10,
            // Chains of 8 or more: there the reduced system is much smaller than Clarabel's
            // (Nd = 16: 832 against 4419 rows); the chains of 5 or fewer of the thesis and its
            // tests keep Clarabel's answers bit for bit.
            own_solver_from: 8,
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
///   estimate, so the true ones differ by the free response of (2.11) to the estimate's error,
///   taken at 3 sigma: for the velocity its largest over time,
///   [`DroneModel::velocity_error_bound`] of `3 s_p` and `3 s_v` (`0.736 x 3 s_p` at `t = ts`
///   with the thesis's gains, as the position error is corrected; `3 s_v` at once), for the
///   acceleration `k_v (k_p 3 s_p + 3 s_v)` (at once), and two neighbours' distance by `3
///   sqrt(2) s_p`;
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
        v: DroneModel::from_params(p).velocity_error_bound(3.0 * sp, 3.0 * sv),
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

/// The distance, m, two vehicles must keep at the predicted samples for their discs to stay
/// `clearance_margin` apart at every instant between two samples, when `moving` of them (1:
/// a drone and the GS, 2: two drones) move: `R` with `R^2 = (2 r + clearance_margin + moving
/// a_max ts^2 / 8)^2 + (moving v_max ts / sqrt 2)^2`. Their relative position moves at most
/// `moving sqrt 2 v_max ts` in a tick, a chord between two samples at `R` passes no nearer
/// than its half-length allows, and the relative trajectory leaves the chord by at most
/// `moving a_max ts^2 / 8`.
pub fn keep_out_between_samples(p: &crate::scenario::Params, moving: f64) -> f64 {
    (2.0 * p.drone_radius + p.clearance_margin + moving * p.a_max * p.ts * p.ts / 8.0)
        .hypot(moving * p.v_max * p.ts / SQRT_2)
}

/// The least distance, m, two drones keep at the predicted samples whatever `d_min` says
/// ([`keep_out_between_samples`] of two moving drones): 0.98 m with table 4.2, below its
/// `d_min` of 1.5 m (`MpcConfig::gs_keep_out` is the rule for a drone and the GS at rest).
/// Found with `[params] d_min = 0.6`: two drones that are not neighbours kept 0.60 m at ticks
/// 44 and 45 and passed 0.48 m apart between them, their discs touching.
pub fn pair_contact_floor(p: &crate::scenario::Params) -> f64 {
    keep_out_between_samples(p, 2.0)
}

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

/// The MPC's prediction over the horizon (its plan of the tick): `inputs[j][i]` is `u_i(j|k)`,
/// `states[j][i]` is `x_i(j|k)`, j = 0..N.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// N inputs per drone.
    pub inputs: Vec<Vec<[f64; 2]>>,
    /// N + 1 states per drone (`[px, py, vx, vy]`), the first the measured one.
    pub states: Vec<Vec<[f64; 4]>>,
}

impl Prediction {
    /// The plan one tick later: drop the first step and append rest at the last position.
    pub fn shifted(&self) -> Prediction {
        let mut inputs: Vec<Vec<[f64; 2]>> = self.inputs.iter().skip(1).cloned().collect();
        let mut states: Vec<Vec<[f64; 4]>> = self.states.iter().skip(1).cloned().collect();
        if let Some(last) = states.last().cloned() {
            inputs.push(last.iter().map(|s| [s[0], s[1]]).collect());
            states.push(last.iter().map(|s| [s[0], s[1], 0.0, 0.0]).collect());
        }
        Prediction { inputs, states }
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
    pub plan: Prediction,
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
    last_plan: Option<Prediction>,
    last_u: Option<Vec<Vec2>>,
    stats: MpcStats,
    ws: Workspace,
    /// Steps taken (ticks), for [`MpcStats::first_margin_phased_tick`].
    steps: u64,
    /// `(F_pp(j), F_pv(j))`, j = 0..=N: the position's free response to a unit position and
    /// velocity error after `j` samples (the `(0, 0)` and `(0, 2)` entries of `F^j`), for
    /// [`Mpc::d_min_at`].
    free_response: Vec<(f64, f64)>,
    /// s, the braking coefficient: a drone heading out of an edge at `v` per axis (up to
    /// `v_max`) overshoots by at most `brake |v|` under the hardest reference each tick.
    brake: f64,
    /// Fallback ticks in a row so far.
    streak: u64,
    /// How the `d_min` rows of the next solve phase their robust margin in
    /// ([`Mpc::d_min_at`]).
    phased: Phasing,
    /// The far pairs (sorted) within [`MpcConfig::far_seed_slack`] of a distance row at the
    /// last solve: the pairs the next program starts with ([`MpcConfig::lazy_far_pairs_from`]).
    far_seed: Vec<(usize, usize)>,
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
        let free_response = std::iter::successors(Some(Matrix4::identity()), |fj| Some(d.f * fj))
            .take(cfg.horizon + 1)
            .map(|fj| (fj[(0, 0)], fj[(0, 2)]))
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
            free_response,
            brake: 0.0,
            streak: 0,
            phased: Phasing::Off,
            far_seed: Vec::new(),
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

    /// Solve by constraint generation on the far pairs from `from` pairs on
    /// ([`MpcConfig::lazy_far_pairs_from`]; `usize::MAX`: every program whole, as an export of
    /// the whole program needs).
    pub fn set_lazy_far_pairs_from(&mut self, from: usize) {
        self.cfg.lazy_far_pairs_from = from;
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
    pub fn last_plan(&self) -> Option<&Prediction> {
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
        self.ws.own_off = false;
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
                // Opening from where the truth may be; with noise, if the chain cannot open
                // that fast, holding where the truth may be (never closer than d_min).
                let noisy = self.cfg.position_noise > 0.0 || self.cfg.velocity_noise > 0.0;
                let tries: &[Phasing] = if noisy {
                    &[Phasing::Opening, Phasing::Holding]
                } else {
                    &[Phasing::Opening]
                };
                for &how in tries {
                    self.phased = how;
                    let (phased, _) = self.solve(input, input.polygons, &lin);
                    self.phased = Phasing::Off;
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
            }
            self.stats.infeasible_ticks += 1;
        } else {
            self.stats.unsafe_set_ticks += 1;
        }
        self.stats.fallback_ticks += 1;
        if let Some(last) = self.last_feasible.take() {
            self.phased = if tight {
                Phasing::Opening
            } else {
                Phasing::Off
            };
            self.solve_insets = self.last_insets.clone();
            let (second, _) = self.solve(input, &last, &lin);
            self.phased = Phasing::Off;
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
    pub fn hold_on(&mut self, plan: Prediction) {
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
        plan: Prediction,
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
    /// (each bound is affine in `u`). A start already faster than the velocity bound (the
    /// plant or the estimate off the model) keeps the acceleration bound and a velocity bound
    /// that falls from the start's speed at the steepest rate the acceleration bound allows,
    /// to the bound itself. When that cannot hold either, only the thesis's sampled
    /// acceleration bound at the start of the interval is kept.
    ///
    /// Found with `[params] v_max = 0.5` on the tethered plant (a fresh-seed world of Nd 5): a
    /// tether's pull took the truth 0.057 m/s past the tightened bound in one tick, the next
    /// tick's intervals were empty and only the acceleration was kept, so the reference drove
    /// the speed on to 0.5146 m/s.
    fn applied_interval(&self, s: &DroneState, c: usize) -> (f64, f64) {
        let cfg = &self.cfg;
        let m = cfg.margin;
        let (kp, kv) = (cfg.model.k_pos, cfg.model.k_vel);
        let xi = s.to_vector();
        let v_bound = cfg.v_max - m;
        let dt = cfg.ts / cfg.substeps.max(1) as f64;
        // The interval with the velocity bound at substep k `v_bound`, or with `Some(rate)`
        // the start's speed falling at `rate` to it.
        let within = |fall: Option<f64>| {
            let mut lo = f64::NEG_INFINITY;
            let mut hi = f64::INFINITY;
            for (k, (fs, gs)) in self.sub.iter().enumerate() {
                let pos_free = (fs.row(c) * xi)[0];
                let pos_gain = gs[(c, c)];
                let vel_free = (fs.row(c + 2) * xi)[0];
                let vel_gain = gs[(c + 2, c)];
                if k > 0 {
                    let bound = fall.map_or(v_bound, |rate| {
                        v_bound.max(s.v[c].abs() - rate * k as f64 * dt)
                    });
                    bound_interval(vel_free, vel_gain, bound, &mut lo, &mut hi);
                }
                // a = kv kp u - kv kp p - kv v.
                let acc_free = -kv * kp * pos_free - kv * vel_free;
                let acc_gain = kv * kp - kv * kp * pos_gain - kv * vel_gain;
                bound_interval(acc_free, acc_gain, cfg.a_max - m, &mut lo, &mut hi);
            }
            (lo, hi)
        };
        let (mut lo, mut hi) = within(None);
        if lo > hi && s.v[c].abs() > v_bound {
            let steepest = (cfg.a_max - m).max(0.0);
            let ok = |r: f64| {
                let (l, h) = within(Some(r));
                l <= h
            };
            if ok(0.0) {
                let rate = if ok(steepest) {
                    steepest
                } else {
                    let (mut good, mut bad) = (0.0, steepest);
                    for _ in 0..24 {
                        let mid = 0.5 * (good + bad);
                        if ok(mid) { good = mid } else { bad = mid }
                    }
                    good
                };
                return within(Some(rate));
            }
        }
        if lo > hi {
            lo = f64::NEG_INFINITY;
            hi = f64::INFINITY;
            let acc_free = -kv * kp * xi[c] - kv * xi[c + 2];
            bound_interval(acc_free, kv * kp, cfg.a_max - m, &mut lo, &mut hi);
        }
        (lo, hi)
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
    /// shortening by [`Mpc::phase_rate`] per sample until the margin is back. One the noisy
    /// estimate puts beyond `tether_max` itself shortens by the larger of the rate and what
    /// the truth needs ([`Mpc::truth_tether_limit`]), not by the whole excess at once.
    fn tether_limit_at(&self, j: usize, now: f64) -> f64 {
        let cfg = &self.cfg;
        let robust = cfg.tether_max - cfg.tether_margin.max(0.0);
        if now <= robust {
            return robust;
        }
        let shortening = now.min(cfg.tether_max) - j as f64 * self.phase_rate();
        let pp = self.free_response.get(j).map_or(0.0, |r| r.0);
        let truth = self
            .truth_tether_limit(pp, now)
            .min(now - j as f64 * self.phase_rate());
        robust.max(shortening).max(truth)
    }

    /// The longest a tether `now` long may be over the applied interval: `tether_max -
    /// tether_margin`, or, when it is longer now, its length now plus the curvature margin of
    /// the cones (nor longer than `tether_max`): the cones then ask for no more than now.
    /// Asked for `now` less that margin, a tether the noisy estimate put beyond `tether_max -
    /// tether_margin` had to be 8 mm shorter at the first cone, 0.1 s into the tick, which its
    /// lag seldom allows: the FHOCP was infeasible, and the chain fell back on its tail
    /// on 790 of 3598 ticks (sweep-s22059-d16-0003-tethered; 98 of 2822 with this rule).
    fn applied_tether_limit(&self, now: f64) -> f64 {
        let cfg = &self.cfg;
        let robust = cfg.tether_max - cfg.tether_margin.max(0.0);
        robust.max((now + TETHER_CURVATURE_MARGIN).min(cfg.tether_max))
    }

    /// [`Mpc::applied_tether_limit`] at substep `s` of the applied interval: a tether the
    /// noisy estimate puts beyond `tether_max` itself is asked for no more than what the truth
    /// needs there ([`Mpc::truth_tether_limit`], plus the cones' curvature margin), instead of
    /// `tether_max` at once: a tail that asked the estimate to shed a 3 cm excess in 0.1 s
    /// sent a drone's reference 0.56 m away, and the taut chain's swing overran a true tether
    /// by 4.5 mm (sweep-s14192-d16-0009-tethered, tick 873).
    pub(super) fn applied_tether_limit_at(&self, now: f64, s: usize) -> f64 {
        let base = self.applied_tether_limit(now);
        // F_pp at substep s: the (0, 0) entry of its transition.
        let pp = self.sub.get(s).map_or(0.0, |(fs, _)| fs[(0, 0)]);
        base.max(self.truth_tether_limit(pp, now) + TETHER_CURVATURE_MARGIN)
    }

    /// With noise, the longest the estimate of a tether `now` long may predict it where the
    /// position's free response keeps `pp` of an error (`F_pp`): `now - (1 - pp) min(now -
    /// tether_max, E)` (`E = 3 sqrt(2) s_p`). A tether truly no longer than `tether_max` that
    /// the estimate puts at `now > tether_max` is `now - tether_max` shorter than estimated,
    /// and the truth makes up `1 - pp` of that by itself (as for `d_min`, [`Mpc::d_min_at`]);
    /// an excess beyond `E` is not the estimate's, and the truth is then asked not to grow.
    /// `-inf` without noise or for a tether estimated within `tether_max`.
    fn truth_tether_limit(&self, pp: f64, now: f64) -> f64 {
        let cfg = &self.cfg;
        let e = SQRT_2 * cfg.position_noise.max(0.0);
        if e <= 0.0 || now <= cfg.tether_max {
            return f64::NEG_INFINITY;
        }
        now - (1.0 - pp) * (now - cfg.tether_max).min(e)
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

    /// The distance a pair `d_now` apart must keep at predicted sample `j`: `d_min + d_margin`
    /// (never more). When the margin is phased in ([`Phasing`]), opening: `max(d_now,
    /// hold(j)) + j rate` (by [`Mpc::phase_rate`] per sample until the whole margin is back,
    /// from where it is now or from where the truth may be), and, where the chain cannot open
    /// that fast, holding: `hold(j)`, the nearest the estimated pair may come at sample `j`
    /// while the truth keeps `d_min` (every pair: one outside the margin too, which the truth
    /// keeps `d_min` for however it is estimated; keeping the whole margin there made the
    /// holding program infeasible where it served, 115 instead of 67 infeasible ticks of 401
    /// in sweep-s22059-d16-0003-tethered).
    ///
    /// A prediction from an estimate off by `e` in position and `w` in velocity puts the truth
    /// `F_pp(j) e + F_pv(j) w` off at sample `j` (the free response of (2.11); `F_pp = (1 + 2t)
    /// e^{-2t}`, `F_pv = t e^{-2t}` with the thesis's gains, 0.736 and 0.184 at `t = ts`): the
    /// truth makes up `1 - F_pp` of the estimate's error by itself. With the pair's errors at
    /// 3 sigma, `E = 3 sqrt(2) s_p` and `W = 3 sqrt(2) s_v`, a pair truly no closer than `d_min`
    /// keeps `d_min` at sample `j` when its estimate keeps `hold(j) = d_min + F_pp(j) min(E,
    /// d_now - d_min) + F_pv(j) W`; for a pair estimated closer than `d_min`, `d_now + (1 -
    /// F_pp(j)) min(d_min - d_now, E) + F_pv(j) W` (the deficit beyond `E` is not the
    /// estimate's: the truth is then asked not to close). Opening from `d_now` alone, a pair
    /// truly at `d_min` closed by up to `(1 - F_pp) E - rate` (2.8 cm at 4 cm of noise; the
    /// thesis-unknown-occluding-tethered mission starts two drones at `d_min`). Without noise
    /// `hold(j)` is `min(d_now, d_min)` and the pair opens from `d_now`, as before.
    fn d_min_at(&self, j: usize, d_now: f64) -> f64 {
        let full = self.d_min_robust();
        if self.phased == Phasing::Off {
            return full;
        }
        let cfg = &self.cfg;
        let (pp, pv) = self.free_response.get(j).copied().unwrap_or((0.0, 0.0));
        let e = SQRT_2 * cfg.position_noise.max(0.0);
        let w = SQRT_2 * cfg.velocity_noise.max(0.0);
        let hold = pv * w
            + if d_now >= cfg.d_min {
                cfg.d_min + pp * e.min(d_now - cfg.d_min)
            } else {
                d_now + (1.0 - pp) * e.min(cfg.d_min - d_now)
            };
        match self.phased {
            Phasing::Holding => full.min(hold),
            _ => full.min(d_now.max(hold) + j as f64 * self.phase_rate()),
        }
    }
}

/// How the `d_min` rows of a solve keep the robust margin ([`Mpc::d_min_at`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phasing {
    /// The whole margin at every sample.
    Off,
    /// A pair inside the margin opens by the phase rate per sample.
    Opening,
    /// A pair inside the margin keeps what the truth needs to stay `d_min` apart (with noise,
    /// when opening is infeasible).
    Holding,
}

/// Margin, m, of the tether-length cones of the applied interval (see the cone sampling).
const TETHER_CURVATURE_MARGIN: f64 = 0.008;

/// A plan that holds every drone where it is (used before any plan exists).
fn hold_plan(states: &[DroneState], n: usize) -> Prediction {
    let u: Vec<[f64; 2]> = states.iter().map(|s| [s.p.x, s.p.y]).collect();
    let x: Vec<[f64; 4]> = states
        .iter()
        .map(|s| [s.p.x, s.p.y, s.v.x, s.v.y])
        .collect();
    Prediction {
        inputs: vec![u; n],
        states: vec![x; n + 1],
    }
}

mod filter;
mod ipm;
mod ldl;
mod program;
mod solve;

/// What the MPC's interior-point method keeps from one program to the next.
#[derive(Default)]
pub struct IpmCache(ipm::Cache);

impl ConicProgram {
    /// The program solved by the MPC's own sparse interior-point method (`mpc::ipm`): the
    /// primal solution and the iterations, `None` when it does not solve it (infeasible, or a
    /// cone other than the 3-dimensional second-order one).
    pub fn solve_ipm(&self) -> Option<(Vec<f64>, u32)> {
        self.solve_ipm_with(&mut IpmCache::default())
    }

    /// [`ConicProgram::solve_ipm`] with the symbolic factorisation of the last program's
    /// pattern kept in `cache` (as the MPC keeps it from tick to tick).
    pub fn solve_ipm_with(&self, cache: &mut IpmCache) -> Option<(Vec<f64>, u32)> {
        if self.soc.iter().any(|&d| d != 3) {
            return None;
        }
        let csc = |m: usize, n: usize, t: &[(usize, usize, f64)]| {
            CscMatrix::new_from_triplets(
                m,
                n,
                t.iter().map(|e| e.0).collect(),
                t.iter().map(|e| e.1).collect(),
                t.iter().map(|e| e.2).collect(),
            )
        };
        let p = csc(self.n, self.n, &self.p);
        let a = csc(self.m, self.n, &self.a);
        let sol = ipm::Program {
            p: &p,
            q: &self.q,
            a: &a,
            b: &self.b,
            zero: self.zero,
            nonneg: self.nonneg,
            socs: self.soc.len(),
        }
        .solve(&mut cache.0)?;
        Some((sol.x, sol.iterations))
    }
}

use filter::*;
use program::*;
pub use solve::solver_settings;

#[cfg(test)]
mod tests;
