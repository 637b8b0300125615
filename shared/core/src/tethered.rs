//! The tethered plant of thesis chapter 2 (2.1, 2.5-2.9), planar: the model the stack does
//! *not* plan with. `docs/plant.md` describes it and the choices the thesis leaves open.
//!
//! State: every drone's position and velocity, and every winch's angle `theta` and rate. In
//! our numbering tether `j` joins drone `j` and drone `j + 1` (the ground station for
//! `j = Nd`); its winch sits at the end nearer the ground station (on drone `j + 1`, or on the
//! ground station), so the leader carries none. The unwound length is `L_j = r_e theta_j`.
//!
//! - **Drone** `i` (2.4, translational part, in the plane): `m_i(t) a_i = F_ctrl,i + F_t`, with
//!   `F_ctrl,i = m_ctrl,i k_vel (k_pos (P_ref,i - P_i) - V_i)` the low-level controller of
//!   (2.11) tuned for the mass `m_ctrl,i = m_i(0)`, and `F_t` the pulls of its tethers (2.8).
//! - **Mass** (2.1, 2.5): `m_i = m_d + [winch] (m_w + rho (l_bar - L_{i-1}))` plus half of the
//!   unwound cable of each tether attached to the drone; the drum holds `l_bar = tether_max`.
//! - **Tether** (2.7-2.8): elongation `e = max(0, |P_b - P_a| - L)`, tension `K_t e` along the
//!   segment; slack (no force) when the ends are closer than `L`.
//! - **Winch** (2.6, 2.9): `J(t) theta'' = r_e K_t e - beta theta' + u_w`, `J = m_w(t)
//!   (r_e^2 + r_i^2) / 2`, `u_w` saturated to `[u_min, u_max]`; end stops (inelastic) at
//!   `L = tether_min` (a stop on the cable) and `L = l_bar = tether_max` (the drum is empty),
//!   so the unwound length always lies in `[tether_min, tether_max]`.
//! - **Winch controller** (ours; the thesis only says the local controller sets the winch
//!   torque): a PD on the unwound length towards `L* = clamp(d - T_ref / K_t, tether_min,
//!   tether_max)` with the rate feed-forward `d'`, plus the tension feed-forward `-r_e T_ref`
//!   while the target is above `tether_min`, so a taut tether settles at the tension `T_ref`.
//!
//! Integration: classical RK4 at a fixed step of at most 1 ms, with the controllers evaluated
//! in every stage (continuous-time controllers). The stiffest mode, the tether against the
//! drum's inertia, is near 100 rad/s with the defaults, so `omega h ~ 0.1`: deep inside RK4's
//! stability region (|omega h| < 2.8) and accurate to about 1e-8 per period. Semi-implicit
//! Euler is stable there too, but only first order: it could not reproduce the exact
//! zero-order-hold control-oriented model to 1e-6, and its energy error oscillates at
//! `omega h / 2` (5 %). See `docs/plant.md`.

use crate::Vec2;
use crate::model::DroneState;
use crate::scenario::{Params, PlantParams};
use serde::{Deserialize, Serialize};

/// s, look-ahead of the winch controller: a slack tether whose span will reach `tether_min`
/// within this time at its current rate gets the rate feed-forward already.
pub const WINCH_LEAD: f64 = 0.1;

/// One tether at one instant.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct TetherSample {
    /// m, unwound length `r_e theta` from the winch state.
    pub unwound: f64,
    /// m, distance between the two ends.
    pub span: f64,
    /// N, tension `K_t e` (0 when slack).
    pub tension: f64,
    /// True when the ends are no farther apart than the unwound length (no tension).
    pub slack: bool,
    /// m/s, paying-out rate `r_e theta'` (negative reels in).
    pub winch_rate: f64,
    /// N m, winch torque applied (after the bounds).
    pub winch_torque: f64,
}

/// The tethered plant's figures over a run (`summary.json` `plant`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlantSummary {
    /// `"tethered"`.
    pub model: String,
    /// s, RK4 step.
    pub substep: f64,
    /// s, simulated time.
    pub time: f64,
    /// N, largest tension of any tether at any substep.
    pub max_tension: f64,
    /// N, largest tension per tether (tether 1 first, the ground-station tether last).
    pub max_tension_per_tether: Vec<f64>,
    /// N, mean tension per tether over the time it was taut (0 if never).
    pub mean_taut_tension_per_tether: Vec<f64>,
    /// s, time each tether was slack.
    pub slack_time_per_tether: Vec<f64>,
    /// s, time at least one tether was slack.
    pub slack_time_any: f64,
    /// m, shortest unwound length per tether.
    pub min_unwound_per_tether: Vec<f64>,
    /// m, longest unwound length per tether.
    pub max_unwound_per_tether: Vec<f64>,
    /// m, largest elongation `e` of any tether.
    pub max_elongation: f64,
    /// s, time each winch's torque sat on a bound.
    pub winch_saturated_time_per_tether: Vec<f64>,
    /// kg, lightest mass per drone.
    pub min_mass_per_drone: Vec<f64>,
    /// kg, heaviest mass per drone.
    pub max_mass_per_drone: Vec<f64>,
}

/// Constants of the tethered model, from `[params]` and `[plant]`.
#[derive(Clone, Debug, PartialEq)]
struct Constants {
    k_pos: f64,
    k_vel: f64,
    m_drone: f64,
    m_winch: f64,
    r_e: f64,
    r_i: f64,
    beta: f64,
    u_min: f64,
    u_max: f64,
    rho: f64,
    l_bar: f64,
    k_t: f64,
    t_ref: f64,
    k_w: f64,
    c_w: f64,
    l_min: f64,
    l_max: f64,
}

/// What one evaluation of the right-hand side found, besides the derivative.
#[derive(Clone, Debug, Default)]
struct Eval {
    tension: Vec<f64>,
    span: Vec<f64>,
    torque: Vec<f64>,
    saturated: Vec<bool>,
    /// Net winch torque (tension, friction and control), N m.
    net_torque: Vec<f64>,
    mass: Vec<f64>,
    accel: Vec<Vec2>,
}

impl Eval {
    fn new(nd: usize) -> Self {
        Self {
            tension: vec![0.0; nd],
            span: vec![0.0; nd],
            torque: vec![0.0; nd],
            saturated: vec![false; nd],
            net_torque: vec![0.0; nd],
            mass: vec![0.0; nd],
            accel: vec![Vec2::zeros(); nd],
        }
    }
}

/// Running figures of [`PlantSummary`].
#[derive(Clone, Debug)]
struct Stats {
    time: f64,
    max_tension: Vec<f64>,
    taut_impulse: Vec<f64>,
    taut_time: Vec<f64>,
    slack_time: Vec<f64>,
    slack_any: f64,
    min_unwound: Vec<f64>,
    max_unwound: Vec<f64>,
    max_elongation: f64,
    saturated_time: Vec<f64>,
    min_mass: Vec<f64>,
    max_mass: Vec<f64>,
}

/// The tethered chain: drones, tethers and winches, integrated by RK4.
#[derive(Clone, Debug)]
pub struct TetheredChain {
    c: Constants,
    nd: usize,
    ground_station: Vec2,
    /// `[px, py, vx, vy]` per drone, then `[theta, theta']` per winch.
    x: Vec<f64>,
    ctrl_mass: Vec<f64>,
    locked: Vec<bool>,
    k: [Vec<f64>; 4],
    tmp: Vec<f64>,
    eval: Eval,
    stats: Stats,
    h: f64,
}

impl TetheredChain {
    /// A chain at rest at `initial` (leader first) anchored at `ground_station`, with each
    /// winch unwound to `clamp(span - T_ref / K_t, tether_min, tether_max)` (the length its
    /// controller holds), and the low-level controllers tuned for the starting masses. `h` is
    /// the RK4 step.
    pub fn new(
        initial: &[Vec2],
        ground_station: Vec2,
        params: &Params,
        plant: &PlantParams,
        h: f64,
    ) -> Self {
        let nd = initial.len();
        let c = Constants {
            k_pos: params.k_pos,
            k_vel: params.k_vel,
            m_drone: plant.drone_mass,
            m_winch: plant.winch_mass,
            r_e: plant.winch_radius,
            r_i: plant.winch_inner_radius,
            beta: plant.winch_friction,
            u_min: plant.winch_torque_min,
            u_max: plant.winch_torque_max,
            rho: plant.cable_density,
            l_bar: params.tether_max,
            k_t: plant.tether_stiffness,
            t_ref: plant.tension_ref,
            k_w: plant.winch_stiffness,
            c_w: plant.winch_damping,
            l_min: params.tether_min.min(params.tether_max),
            l_max: params.tether_max,
        };
        let mut x = vec![0.0; 6 * nd];
        for (i, p) in initial.iter().enumerate() {
            x[4 * i] = p.x;
            x[4 * i + 1] = p.y;
        }
        for j in 0..nd {
            let a = initial[j];
            let b = if j + 1 < nd {
                initial[j + 1]
            } else {
                ground_station
            };
            let span = (b - a).norm();
            let l = (span - c.t_ref / c.k_t).clamp(c.l_min, c.l_max);
            x[4 * nd + 2 * j] = l / c.r_e;
        }
        let mut chain = Self {
            c,
            nd,
            ground_station,
            x,
            ctrl_mass: vec![0.0; nd],
            locked: vec![false; nd],
            k: std::array::from_fn(|_| vec![0.0; 6 * nd]),
            tmp: vec![0.0; 6 * nd],
            eval: Eval::new(nd),
            stats: Stats {
                time: 0.0,
                max_tension: vec![0.0; nd],
                taut_impulse: vec![0.0; nd],
                taut_time: vec![0.0; nd],
                slack_time: vec![0.0; nd],
                slack_any: 0.0,
                min_unwound: vec![f64::INFINITY; nd],
                max_unwound: vec![f64::NEG_INFINITY; nd],
                max_elongation: 0.0,
                saturated_time: vec![0.0; nd],
                min_mass: vec![f64::INFINITY; nd],
                max_mass: vec![f64::NEG_INFINITY; nd],
            },
            h,
        };
        chain.ctrl_mass = chain.masses_at(&chain.x);
        let refs: Vec<Vec2> = initial.to_vec();
        chain.evaluate_current(&refs);
        chain.record_extremes();
        chain
    }

    /// Number of drones.
    pub fn nd(&self) -> usize {
        self.nd
    }

    /// The RK4 step, s.
    pub fn step_size(&self) -> f64 {
        self.h
    }

    /// Drone states, leader first.
    pub fn states(&self) -> Vec<DroneState> {
        (0..self.nd)
            .map(|i| DroneState {
                p: Vec2::new(self.x[4 * i], self.x[4 * i + 1]),
                v: Vec2::new(self.x[4 * i + 2], self.x[4 * i + 3]),
            })
            .collect()
    }

    /// Replaces the drone states (the winches are unchanged).
    pub fn set_states(&mut self, states: &[DroneState]) {
        for (i, s) in states.iter().enumerate().take(self.nd) {
            self.x[4 * i] = s.p.x;
            self.x[4 * i + 1] = s.p.y;
            self.x[4 * i + 2] = s.v.x;
            self.x[4 * i + 3] = s.v.y;
        }
    }

    /// Sets winch `j` (0-based, tether `j + 1`) to the unwound length `length` at the rate
    /// `rate` (m/s). For tests and scripted starts.
    pub fn set_winch(&mut self, j: usize, length: f64, rate: f64) {
        if j < self.nd {
            self.x[4 * self.nd + 2 * j] = length / self.c.r_e;
            self.x[4 * self.nd + 2 * j + 1] = rate / self.c.r_e;
        }
    }

    /// The low-level controllers' masses (the drones' masses at the start), kg.
    pub fn controller_masses(&self) -> &[f64] {
        &self.ctrl_mass
    }

    /// Every tether at the last evaluated instant, tether 1 first.
    pub fn tethers(&self) -> Vec<TetherSample> {
        (0..self.nd)
            .map(|j| {
                let l = self.x[4 * self.nd + 2 * j] * self.c.r_e;
                TetherSample {
                    unwound: l,
                    span: self.eval.span[j],
                    tension: self.eval.tension[j],
                    slack: self.eval.tension[j] <= 0.0,
                    winch_rate: self.x[4 * self.nd + 2 * j + 1] * self.c.r_e,
                    winch_torque: self.eval.torque[j],
                }
            })
            .collect()
    }

    /// Drone masses at the last evaluated instant, kg.
    pub fn masses(&self) -> &[f64] {
        &self.eval.mass
    }

    /// True accelerations of the drones at the last evaluated instant, under the references
    /// of that evaluation, m/s^2.
    pub fn accelerations(&self) -> &[Vec2] {
        &self.eval.accel
    }

    /// Re-evaluates the right-hand side at the current state under `references` (after a
    /// reference switch), so [`TetheredChain::accelerations`] and the winch torques describe
    /// the new input.
    pub fn evaluate_current(&mut self, references: &[Vec2]) {
        let x = std::mem::take(&mut self.x);
        let mut dx = std::mem::take(&mut self.tmp);
        let mut eval = std::mem::take(&mut self.eval);
        self.rhs(&x, references, &mut dx, Some(&mut eval));
        self.x = x;
        self.tmp = dx;
        self.eval = eval;
    }

    /// Energy of the mechanical system, J: kinetic energy of the drones and winches plus the
    /// elastic energy of the tethers. Conserved when the controllers, the friction and the
    /// cable mass are zero (the energy test); the winch torque does work otherwise.
    pub fn energy(&self) -> f64 {
        let nd = self.nd;
        let m = self.masses_at(&self.x);
        let mut e = 0.0;
        for i in 0..nd {
            let v2 = self.x[4 * i + 2].powi(2) + self.x[4 * i + 3].powi(2);
            e += 0.5 * m[i] * v2;
        }
        for j in 0..nd {
            let l = self.x[4 * nd + 2 * j] * self.c.r_e;
            let w = self.x[4 * nd + 2 * j + 1];
            let mw = self.winch_mass_of(l);
            let jw = 0.5 * mw * (self.c.r_e.powi(2) + self.c.r_i.powi(2));
            e += 0.5 * jw * w * w;
            let (a, b) = self.ends(&self.x, j);
            let el = ((b - a).norm() - l).max(0.0);
            e += 0.5 * self.c.k_t * el * el;
        }
        e
    }

    /// One RK4 step of `h` holding `references`, then the end stops, then the figures of the
    /// new instant.
    pub fn step(&mut self, references: &[Vec2]) {
        let nd = self.nd;
        let h = self.h;
        let theta_max = self.c.l_bar / self.c.r_e;
        let theta_min = self.c.l_min / self.c.r_e;
        // End stops: a winch on a stop, pushed into it and not moving away, stays put this step.
        for j in 0..nd {
            let th = self.x[4 * nd + 2 * j];
            let w = self.x[4 * nd + 2 * j + 1];
            let tq = self.eval.net_torque[j];
            self.locked[j] = (th >= theta_max && w >= 0.0 && tq >= 0.0)
                || (th <= theta_min && w <= 0.0 && tq <= 0.0);
        }
        let x0 = std::mem::take(&mut self.x);
        let mut k = std::mem::replace(&mut self.k, std::array::from_fn(|_| Vec::new()));
        let mut tmp = std::mem::take(&mut self.tmp);
        self.rhs(&x0, references, &mut k[0], None);
        for s in 1..4 {
            let c = if s == 3 { h } else { 0.5 * h };
            for n in 0..x0.len() {
                tmp[n] = x0[n] + c * k[s - 1][n];
            }
            self.rhs(&tmp, references, &mut k[s], None);
        }
        let mut x = x0;
        for n in 0..x.len() {
            x[n] += h / 6.0 * (k[0][n] + 2.0 * k[1][n] + 2.0 * k[2][n] + k[3][n]);
        }
        for j in 0..nd {
            let (ti, wi) = (4 * nd + 2 * j, 4 * nd + 2 * j + 1);
            if self.locked[j] {
                x[wi] = 0.0;
            }
            if x[ti] > theta_max {
                x[ti] = theta_max;
                x[wi] = x[wi].min(0.0);
            } else if x[ti] < theta_min {
                x[ti] = theta_min;
                x[wi] = x[wi].max(0.0);
            }
        }
        self.x = x;
        self.k = k;
        self.tmp = tmp;
        self.evaluate_current(references);
        self.stats.time += h;
        self.record_interval(h);
        self.record_extremes();
    }

    /// The summary so far.
    pub fn summary(&self) -> PlantSummary {
        let s = &self.stats;
        let fin = |v: &[f64]| -> Vec<f64> {
            v.iter()
                .map(|x| if x.is_finite() { *x } else { 0.0 })
                .collect()
        };
        PlantSummary {
            model: "tethered".into(),
            substep: self.h,
            time: s.time,
            max_tension: s.max_tension.iter().copied().fold(0.0, f64::max),
            max_tension_per_tether: s.max_tension.clone(),
            mean_taut_tension_per_tether: s
                .taut_impulse
                .iter()
                .zip(&s.taut_time)
                .map(|(i, t)| if *t > 0.0 { i / t } else { 0.0 })
                .collect(),
            slack_time_per_tether: s.slack_time.clone(),
            slack_time_any: s.slack_any,
            min_unwound_per_tether: fin(&s.min_unwound),
            max_unwound_per_tether: fin(&s.max_unwound),
            max_elongation: s.max_elongation,
            winch_saturated_time_per_tether: s.saturated_time.clone(),
            min_mass_per_drone: fin(&s.min_mass),
            max_mass_per_drone: fin(&s.max_mass),
        }
    }

    /// Time-weighted figures of the interval just integrated, sampled at its end.
    fn record_interval(&mut self, h: f64) {
        let mut any = false;
        for j in 0..self.nd {
            let t = self.eval.tension[j];
            if t <= 0.0 {
                self.stats.slack_time[j] += h;
                any = true;
            } else {
                self.stats.taut_time[j] += h;
                self.stats.taut_impulse[j] += t * h;
            }
            if self.eval.saturated[j] {
                self.stats.saturated_time[j] += h;
            }
        }
        if any {
            self.stats.slack_any += h;
        }
    }

    /// Extremes at the current instant.
    fn record_extremes(&mut self) {
        let nd = self.nd;
        for j in 0..nd {
            let t = self.eval.tension[j];
            let l = self.x[4 * nd + 2 * j] * self.c.r_e;
            let s = &mut self.stats;
            s.max_tension[j] = s.max_tension[j].max(t);
            s.max_elongation = s.max_elongation.max(t / self.c.k_t);
            s.min_unwound[j] = s.min_unwound[j].min(l);
            s.max_unwound[j] = s.max_unwound[j].max(l);
        }
        for i in 0..nd {
            let m = self.eval.mass[i];
            self.stats.min_mass[i] = self.stats.min_mass[i].min(m);
            self.stats.max_mass[i] = self.stats.max_mass[i].max(m);
        }
    }

    /// Mass of the winch of a tether with `l` unwound: empty drum plus the cable still on it.
    fn winch_mass_of(&self, l: f64) -> f64 {
        self.c.m_winch + self.c.rho * (self.c.l_bar - l).max(0.0)
    }

    /// Drone masses (2.1, 2.5) in state `x`.
    fn masses_at(&self, x: &[f64]) -> Vec<f64> {
        (0..self.nd).map(|i| self.mass_of(x, i)).collect()
    }

    /// Mass of drone `i` (0-based) in state `x`: the vehicle, half the unwound cable of each
    /// tether attached to it, and (all but the leader) the winch with the cable on its drum.
    fn mass_of(&self, x: &[f64], i: usize) -> f64 {
        let nd = self.nd;
        let l = |j: usize| x[4 * nd + 2 * j] * self.c.r_e;
        let mut m = self.c.m_drone + 0.5 * self.c.rho * l(i);
        if i >= 1 {
            m += self.winch_mass_of(l(i - 1)) + 0.5 * self.c.rho * l(i - 1);
        }
        m
    }

    /// Ends of tether `j` (drone `j`, then drone `j + 1` or the GS): positions.
    fn ends(&self, x: &[f64], j: usize) -> (Vec2, Vec2) {
        let a = Vec2::new(x[4 * j], x[4 * j + 1]);
        let b = if j + 1 < self.nd {
            Vec2::new(x[4 * (j + 1)], x[4 * (j + 1) + 1])
        } else {
            self.ground_station
        };
        (a, b)
    }

    /// The right-hand side `dx = f(x, references)`; with `eval`, also the tensions, torques,
    /// masses and accelerations.
    fn rhs(&self, x: &[f64], references: &[Vec2], dx: &mut [f64], eval: Option<&mut Eval>) {
        let nd = self.nd;
        let c = &self.c;
        let mut force = [Vec2::zeros(); crate::scenario::MAX_DRONES];
        let mut eval = eval;
        for j in 0..nd {
            let th = x[4 * nd + 2 * j];
            let w = x[4 * nd + 2 * j + 1];
            let l = th * c.r_e;
            let (a, b) = self.ends(x, j);
            let va = Vec2::new(x[4 * j + 2], x[4 * j + 3]);
            let vb = if j + 1 < nd {
                Vec2::new(x[4 * (j + 1) + 2], x[4 * (j + 1) + 3])
            } else {
                Vec2::zeros()
            };
            let delta = b - a;
            let span = delta.norm();
            let u = if span > 1e-12 {
                delta / span
            } else {
                Vec2::zeros()
            };
            let span_rate = u.dot(&(vb - va));
            let tension = c.k_t * (span - l).max(0.0);
            force[j] += u * tension;
            if j + 1 < nd {
                force[j + 1] -= u * tension;
            }
            // Winch controller: PD on the unwound length towards L*, feed-forwards d' and T_ref.
            let raw = span - c.t_ref / c.k_t;
            let target = raw.clamp(c.l_min, c.l_max);
            let inside = raw > c.l_min && raw < c.l_max;
            // A slack tether about to reach tether_min (within WINCH_LEAD at the current rate):
            // the winch starts paying out at the span's rate, so the tether does not snap taut.
            let engaging =
                raw <= c.l_min && span_rate > 0.0 && raw + span_rate * WINCH_LEAD > c.l_min;
            let target_rate = if inside || engaging { span_rate } else { 0.0 };
            let ff = if raw > c.l_min { c.t_ref } else { 0.0 };
            let line = -ff + c.k_w * (target - l) + c.c_w * (target_rate - w * c.r_e);
            let demand = c.r_e * line;
            let torque = demand.clamp(c.u_min, c.u_max);
            let net = c.r_e * tension - c.beta * w + torque;
            let jw = 0.5 * self.winch_mass_of(l) * (c.r_e * c.r_e + c.r_i * c.r_i);
            if self.locked[j] {
                dx[4 * nd + 2 * j] = 0.0;
                dx[4 * nd + 2 * j + 1] = 0.0;
            } else {
                dx[4 * nd + 2 * j] = w;
                dx[4 * nd + 2 * j + 1] = net / jw;
            }
            if let Some(ev) = eval.as_deref_mut() {
                ev.tension[j] = tension;
                ev.span[j] = span;
                ev.torque[j] = torque;
                ev.saturated[j] = torque != demand;
                ev.net_torque[j] = net;
            }
        }
        for i in 0..nd {
            let m = self.mass_of(x, i);
            let p = Vec2::new(x[4 * i], x[4 * i + 1]);
            let v = Vec2::new(x[4 * i + 2], x[4 * i + 3]);
            let a_des = ((references[i] - p) * c.k_pos - v) * c.k_vel;
            let acc = (a_des * self.ctrl_mass[i] + force[i]) / m;
            dx[4 * i] = v.x;
            dx[4 * i + 1] = v.y;
            dx[4 * i + 2] = acc.x;
            dx[4 * i + 3] = acc.y;
            if let Some(ev) = eval.as_deref_mut() {
                ev.mass[i] = m;
                ev.accel[i] = acc;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::Plant;

    fn params() -> Params {
        Params {
            ts: 0.5,
            k_pos: 1.0,
            k_vel: 4.0,
            tether_min: 2.0,
            tether_max: 8.0,
            ..Params::default()
        }
    }

    fn tethered() -> PlantParams {
        PlantParams {
            model: crate::scenario::PlantModel::Tethered,
            ..PlantParams::default()
        }
    }

    /// Flies both plants through the same references; the largest state difference and the
    /// largest tension seen.
    fn compare(initial: &[Vec2], p: &Params, pl: &PlantParams, refs: &[Vec<Vec2>]) -> (f64, f64) {
        let gs = Vec2::zeros();
        let mut a = Plant::with_params(initial, gs, p);
        let mut b = Plant::tethered(initial, gs, p, pl);
        let mut audit_a = a.new_audit(&[]);
        let mut audit_b = b.new_audit(&[]);
        let mut worst: f64 = 0.0;
        let mut max_tension: f64 = 0.0;
        for (tick, r) in refs.iter().enumerate() {
            let t0 = tick as f64 * p.ts;
            let mut fine = Vec::new();
            b.step_observed(r, &[], &mut audit_b, &mut |s| {
                fine.push((s.t, s.states.to_vec()));
                for t in s.tethers {
                    max_tension = max_tension.max(t.tension);
                }
            })
            .expect("valid");
            assert_eq!(fine.len(), 500);
            // The control-oriented plant at the same instants (1 ms exact ZOH substeps).
            let q = Params {
                substep: 0.001,
                ..p.clone()
            };
            let mut c = Plant::with_params(initial, gs, &q);
            c.set_states(a.states());
            let mut audit_c = c.new_audit(&[]);
            let mut k = 0;
            c.step(r, &[], &mut audit_c, &mut |t, s| {
                let (tb, sb) = &fine[k];
                assert!((t0 + t - tb).abs() < 1e-9);
                for (x, y) in s.iter().zip(sb) {
                    worst = worst.max((x.to_vector() - y.to_vector()).amax());
                }
                k += 1;
            })
            .expect("valid");
            a.step(r, &[], &mut audit_a, &mut |_, _| {}).expect("valid");
            for (x, y) in a.states().iter().zip(b.states()) {
                worst = worst.max((x.to_vector() - y.to_vector()).amax());
            }
        }
        (worst, max_tension)
    }

    #[test]
    fn slack_tethers_and_constant_mass_reduce_to_the_control_oriented_model() {
        // Two drones close to each other and to the GS, tether_min = 4 m: every tether stays
        // slack. Cable density 0: every mass is constant. The references move both drones
        // around a 1.5 m box, with steps (3.46 jumps) at every tick.
        let p = Params {
            tether_min: 4.0,
            ..params()
        };
        let pl = PlantParams {
            cable_density: 0.0,
            ..tethered()
        };
        let initial = [Vec2::new(1.5, 1.0), Vec2::new(0.5, -0.5)];
        let refs: Vec<Vec<Vec2>> = (0..12)
            .map(|k| {
                let s = (k as f64 * 0.7).sin();
                let c = (k as f64 * 0.4).cos();
                vec![
                    Vec2::new(1.5 + 0.6 * s, 1.0 + 0.5 * c),
                    Vec2::new(0.5 - 0.4 * c, -0.5 + 0.6 * s),
                ]
            })
            .collect();
        let (worst, max_tension) = compare(&initial, &p, &pl, &refs);
        assert_eq!(max_tension, 0.0, "the tethers must stay slack");
        eprintln!("deviation from the control-oriented model: {worst:e}");
        assert!(
            worst < 1e-6,
            "deviation {worst} from the control-oriented model"
        );

        // The same flight with taut tethers (tether_min 0.5 m, the winches hold 0.5 N): the
        // tether pulls make the plants differ, so the comparison above can fail.
        let p = Params {
            tether_min: 0.5,
            ..params()
        };
        let (worst, max_tension) = compare(&initial, &p, &pl, &refs);
        assert!(max_tension > 0.4, "taut: {max_tension}");
        assert!(
            worst > 1e-3,
            "taut tethers should change the flight: {worst}"
        );
    }

    #[test]
    fn undamped_tether_spring_conserves_energy_over_10_s() {
        // One drone on a tether from the GS, the winch on its end stop (the whole 8 m unwound,
        // pulled outwards, so it stays locked), no controllers, no friction, no cable mass:
        // a mass on a spring. A light drone (0.2 kg) puts the radial mode at
        // sqrt(K / m) = 100 rad/s, the stiffest mode of the default chain. Started stretched
        // 1.5 cm with a tangential velocity near the circular orbit, it orbits with a radial
        // oscillation, always taut.
        let p = Params {
            k_pos: 0.0,
            k_vel: 0.0,
            ..params()
        };
        let pl = PlantParams {
            drone_mass: 0.2,
            cable_density: 0.0,
            winch_friction: 0.0,
            tension_ref: 0.0,
            winch_stiffness: 0.0,
            winch_damping: 0.0,
            ..tethered()
        };
        let e_orbit: f64 = 0.01;
        let d = 8.0 + e_orbit;
        let v = (pl.tether_stiffness * e_orbit * d / pl.drone_mass).sqrt();
        let mut chain = TetheredChain::new(&[Vec2::new(8.015, 0.0)], Vec2::zeros(), &p, &pl, 0.001);
        chain.set_winch(0, 8.0, 0.0);
        chain.set_states(&[DroneState {
            p: Vec2::new(8.015, 0.0),
            v: Vec2::new(0.0, v),
        }]);
        let refs = [Vec2::zeros()];
        chain.evaluate_current(&refs);
        let e0 = chain.energy();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut worst: f64 = 0.0;
        for _ in 0..10_000 {
            chain.step(&refs);
            let t = chain.tethers()[0];
            assert!(t.tension > 0.0, "slack at {t:?}");
            assert_eq!(t.unwound, 8.0);
            lo = lo.min(t.tension);
            hi = hi.max(t.tension);
            worst = worst.max((chain.energy() - e0).abs() / e0);
        }
        // The spring really oscillates (tension between about 10 and 30 N)...
        assert!(hi - lo > 5.0, "tension {lo}..{hi}");
        // ...and RK4 at 1 ms keeps the energy within 1e-6 of its start. The orbit carries most
        // of it; against the energy of the radial oscillation alone, ½ K (amplitude)², the
        // error stays below 1e-3.
        let k = pl.tether_stiffness;
        let osc = 0.5 * k * ((hi - lo) / (2.0 * k)).powi(2);
        eprintln!(
            "relative energy error {worst:e}, {:e} of the oscillation",
            worst * e0 / osc
        );
        assert!(worst < 1e-6, "relative energy error {worst}");
        assert!(worst * e0 < 1e-3 * osc, "{} J against {osc} J", worst * e0);
    }

    #[test]
    fn winches_keep_tethers_taut_within_bounds() {
        // One drone flies out from 3 m to 7.5 m from the GS, holds, and comes back to 1.5 m
        // (closer than tether_min = 2 m, where the tether must go slack). The reference moves
        // 0.5 m per tick (1 m/s, v_max), as the MPC's references do.
        let p = params();
        let pl = tethered();
        let mut plant = Plant::tethered(&[Vec2::new(3.0, 0.0)], Vec2::zeros(), &p, &pl);
        let mut audit = plant.new_audit(&[]);
        let mut samples = Vec::new();
        let legs = [(3.0, 7.5), (7.5, 1.5)];
        for (from, x) in legs {
            for k in 1..=24 {
                let r = from + (x - from) * (k as f64 / 12.0).min(1.0);
                plant
                    .step_observed(&[Vec2::new(r, 0.0)], &[], &mut audit, &mut |s| {
                        samples.push((s.t, s.states[0].p.x, s.tethers[0]));
                    })
                    .expect("valid");
            }
            // At rest at the end of the leg: taut at T_ref out there, slack at 1.5 m.
            let t = plant.tethers()[0];
            if x > 2.0 {
                assert!((t.tension - pl.tension_ref).abs() < 0.02, "{t:?}");
                // The low-level controller has no integral action: the pull of T_ref holds
                // the drone short of its reference by T_ref / (m k_vel k_pos).
                let m = plant.masses()[0];
                let short = pl.tension_ref / (m * p.k_vel * p.k_pos);
                assert!((t.span - (x - short)).abs() < 0.005, "{t:?}, {short}");
            } else {
                assert!(t.slack && t.tension == 0.0, "{t:?}");
                assert!((t.unwound - p.tether_min).abs() < 1e-12, "{t:?}");
            }
        }
        for (t, x, s) in &samples {
            assert!(
                s.unwound >= p.tether_min - 1e-12 && s.unwound <= p.tether_max + 1e-12,
                "{t}: {s:?}"
            );
            // Beyond tether_min (plus the travel of a snap) the winch keeps the tether taut.
            if *x > p.tether_min + 0.05 {
                assert!(!s.slack, "slack at t = {t}, x = {x}: {s:?}");
            }
            // No snap: the winch pays out ahead of a tether reaching tether_min.
            assert!(s.tension < 2.0, "{t}: {s:?}");
        }
        let summary = plant.summary().expect("tethered");
        assert!(summary.slack_time_per_tether[0] > 1.0);
        assert!(summary.max_unwound_per_tether[0] > 7.4);
        assert!((summary.min_unwound_per_tether[0] - p.tether_min).abs() < 1e-12);
    }

    #[test]
    fn masses_follow_the_unwound_cable() {
        // Three drones; the winch of tether 1 on drone 2, of tether 2 on drone 3, of tether 3
        // on the GS.
        let p = params();
        let pl = tethered();
        let initial = [
            Vec2::new(9.0, 0.0),
            Vec2::new(6.0, 0.0),
            Vec2::new(3.0, 0.0),
        ];
        let chain = TetheredChain::new(&initial, Vec2::zeros(), &p, &pl, 0.001);
        let l = 3.0 - pl.tension_ref / pl.tether_stiffness;
        let rho = pl.cable_density;
        let drum = pl.winch_mass + rho * (8.0 - l);
        let m = chain.masses();
        assert!((m[0] - (1.5 + 0.5 * rho * l)).abs() < 1e-12);
        assert!((m[1] - (1.5 + drum + rho * l)).abs() < 1e-12);
        assert!((m[2] - (1.5 + drum + rho * l)).abs() < 1e-12);
        assert_eq!(chain.controller_masses(), m);
        for t in chain.tethers() {
            assert!((t.unwound - l).abs() < 1e-12);
            assert!((t.tension - pl.tension_ref).abs() < 1e-9);
        }
    }
}
