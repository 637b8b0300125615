//! The plant and its safety audit (design section 1, "physics").
//!
//! [`Plant`] integrates every drone in closed loop with its low-level controller (2.10-2.11),
//! holding the position reference of the tick, at `n = ceil(ts / substep)` substeps of `ts / n`
//! seconds (`substep` is capped at [`MAX_SUBSTEP`]), each one an exact zero-order-hold step of
//! [`crate::model`]. The plant has no contact physics: drones and tethers pass through obstacles,
//! and the [`Audit`] counts it.
//!
//! With `[plant] model = "tethered"` the same interface integrates the model of chapter 2
//! instead ([`crate::tethered`]: variable mass, elastic tethers, winches; RK4 at 1 ms or finer),
//! and reports each tether at every substep ([`Plant::step_observed`]).
//!
//! [`Audit`] checks every substep instant against the true world (known and unknown ellipses)
//! with exact distances ([`Ellipse::signed_distance`], [`Ellipse::segment_distance`]). A bounding
//! circle test skips the exact distance only when it cannot change any result, so the summary is
//! the same as a brute-force check of every pair.

use crate::Vec2;
use crate::geometry::{Ellipse, point_segment_distance, to_parry};
use crate::model::{Discrete, DroneModel, DroneState};
use crate::scenario::{MAX_TETHERED_SUBSTEP, Params, PlantModel, PlantParams, Scenario};
use crate::tethered::{PlantSummary, TetherSample, TetheredChain};
use parry2d_f64::bounding_volume::Aabb;
use parry2d_f64::query::PointQuery;
use parry2d_f64::shape::Ball;
use serde::{Deserialize, Serialize};

/// Largest physics substep, s (design: "10 ms or finer").
pub const MAX_SUBSTEP: f64 = 0.01;

/// Slack above `tether_max` before a tether counts as over-length, m.
pub const TETHER_OVERLENGTH_TOL: f64 = 1e-9;

/// Why a [`Plant::step`] was refused. The state is left unchanged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PlantError {
    /// The number of references is not the number of drones.
    ReferenceCount {
        /// Number of drones.
        expected: usize,
        /// Number of references given.
        got: usize,
    },
    /// The reference of drone `drone` (1-based, leader = 1) is NaN or infinite.
    NonFiniteReference {
        /// 1-based drone index.
        drone: usize,
    },
}

impl std::fmt::Display for PlantError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::ReferenceCount { expected, got } => {
                write!(f, "expected {expected} position references, got {got}")
            }
            Self::NonFiniteReference { drone } => {
                write!(f, "position reference of drone {drone} is not finite")
            }
        }
    }
}

impl std::error::Error for PlantError {}

/// Number of substeps of one tick: `ceil(ts / min(substep, MAX_SUBSTEP))`, at least 1. A
/// non-positive or NaN `substep` means [`MAX_SUBSTEP`]. The ratio is rounded up only when it
/// exceeds an integer by more than 1e-9, so `ts = 0.5`, `substep = 0.01` gives 50.
pub fn substep_count(ts: f64, substep: f64) -> usize {
    let h = if substep > 0.0 {
        substep.min(MAX_SUBSTEP)
    } else {
        MAX_SUBSTEP
    };
    let ratio = ts / h;
    if ratio.is_finite() && ratio > 1.0 {
        (ratio - 1e-9).ceil() as usize
    } else {
        1
    }
}

/// Number of RK4 steps of one tick of the tethered plant: `ceil(ts / min(substep, 1 ms))`, at
/// least 1, rounded as [`substep_count`].
pub fn tethered_substep_count(ts: f64, substep: f64) -> usize {
    let h = if substep > 0.0 {
        substep.min(MAX_TETHERED_SUBSTEP)
    } else {
        MAX_TETHERED_SUBSTEP
    };
    let ratio = ts / h;
    if ratio.is_finite() && ratio > 1.0 {
        (ratio - 1e-9).ceil() as usize
    } else {
        1
    }
}

/// One physics substep as the plant reports it to [`Plant::step_observed`].
#[derive(Clone, Copy, Debug)]
pub struct Substep<'a> {
    /// Simulated time at the end of the substep, s.
    pub t: f64,
    /// True drone states, leader first.
    pub states: &'a [DroneState],
    /// Tethers, tether 1 first (the ground-station tether last); empty for the
    /// control-oriented plant, which has no tether state.
    pub tethers: &'a [TetherSample],
    /// Drone masses, kg, leader first; empty for the control-oriented plant.
    pub masses: &'a [f64],
}

/// How the plant integrates.
#[derive(Clone, Debug)]
enum Dynamics {
    /// Exact zero-order-hold substeps of the control-oriented model.
    ControlOriented(Discrete),
    /// RK4 of the tethered model.
    Tethered(Box<TetheredChain>),
}

/// The simulated chain: true states of every drone, leader first.
#[derive(Clone, Debug)]
pub struct Plant {
    states: Vec<DroneState>,
    model: DroneModel,
    dynamics: Dynamics,
    substeps: usize,
    ts: f64,
    ticks: u64,
    ground_station: Vec2,
    params: Params,
}

impl Plant {
    /// The plant of a scenario (`[plant] model`): drones at rest at their initial positions,
    /// `t = 0`.
    pub fn new(scenario: &Scenario) -> Self {
        match scenario.plant.model {
            PlantModel::ControlOriented => {
                Self::with_params(&scenario.initial, scenario.ground_station, &scenario.params)
            }
            PlantModel::Tethered => Self::tethered(
                &scenario.initial,
                scenario.ground_station,
                &scenario.params,
                &scenario.plant,
            ),
        }
    }

    /// The tethered plant ([`crate::tethered`]) with drones at rest at `initial`, the winches
    /// at the lengths their controllers hold, `ceil(ts / plant.substep)` RK4 steps per tick.
    pub fn tethered(
        initial: &[Vec2],
        ground_station: Vec2,
        params: &Params,
        plant: &PlantParams,
    ) -> Self {
        let model = DroneModel::from_params(params);
        let substeps = tethered_substep_count(params.ts, plant.substep);
        let h = params.ts / substeps as f64;
        let chain = TetheredChain::new(initial, ground_station, params, plant, h);
        Self {
            states: chain.states(),
            model,
            dynamics: Dynamics::Tethered(Box::new(chain)),
            substeps,
            ts: params.ts,
            ticks: 0,
            ground_station,
            params: params.clone(),
        }
    }

    /// Which model integrates the chain.
    pub fn kind(&self) -> PlantModel {
        match self.dynamics {
            Dynamics::ControlOriented(_) => PlantModel::ControlOriented,
            Dynamics::Tethered(_) => PlantModel::Tethered,
        }
    }

    /// The tethered chain, when that is the model.
    pub fn tethered_chain(&self) -> Option<&TetheredChain> {
        match &self.dynamics {
            Dynamics::Tethered(c) => Some(c),
            Dynamics::ControlOriented(_) => None,
        }
    }

    /// Every tether now (tether 1 first); empty for the control-oriented plant.
    pub fn tethers(&self) -> Vec<TetherSample> {
        self.tethered_chain()
            .map(TetheredChain::tethers)
            .unwrap_or_default()
    }

    /// Drone masses now, kg; empty for the control-oriented plant.
    pub fn masses(&self) -> Vec<f64> {
        self.tethered_chain()
            .map(|c| c.masses().to_vec())
            .unwrap_or_default()
    }

    /// The tethered plant's figures (`summary.json` `plant`); `None` for the control-oriented
    /// plant.
    pub fn summary(&self) -> Option<PlantSummary> {
        self.tethered_chain().map(TetheredChain::summary)
    }

    /// A plant with drones at rest at `initial` (leader first), the GS at `ground_station`,
    /// and the gains, `ts`, `substep`, `drone_radius` and `tether_max` of `params`.
    pub fn with_params(initial: &[Vec2], ground_station: Vec2, params: &Params) -> Self {
        let model = DroneModel::from_params(params);
        let substeps = substep_count(params.ts, params.substep);
        let sub = model.discretize(params.ts / substeps as f64);
        Self {
            states: initial.iter().map(|p| DroneState::at_rest(*p)).collect(),
            model,
            dynamics: Dynamics::ControlOriented(sub),
            substeps,
            ts: params.ts,
            ticks: 0,
            ground_station,
            params: params.clone(),
        }
    }

    /// True states, leader first.
    pub fn states(&self) -> &[DroneState] {
        &self.states
    }

    /// Replaces the states (tests, scripted starts). The time is unchanged; the tethered
    /// plant's winches are unchanged.
    pub fn set_states(&mut self, states: &[DroneState]) {
        self.states = states.to_vec();
        if let Dynamics::Tethered(c) = &mut self.dynamics {
            c.set_states(states);
        }
    }

    /// Simulated time, s: `ticks * ts`.
    pub fn time(&self) -> f64 {
        self.ticks as f64 * self.ts
    }

    /// Ticks integrated so far.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Substeps per tick.
    pub fn substeps_per_tick(&self) -> usize {
        self.substeps
    }

    /// Substep length `ts / substeps_per_tick()`, s.
    pub fn substep(&self) -> f64 {
        self.ts / self.substeps as f64
    }

    /// The closed-loop model in use.
    pub fn model(&self) -> &DroneModel {
        &self.model
    }

    /// Ground-station position.
    pub fn ground_station(&self) -> Vec2 {
        self.ground_station
    }

    /// A new audit for this plant with the current state recorded as its first instant.
    /// `world` is the true world (every ellipse, known and unknown).
    pub fn new_audit(&self, world: &[Ellipse]) -> Audit {
        let mut audit = Audit::new(self.ground_station, &self.params);
        audit.record_state(self.time(), &self.states, world);
        audit.record_tick(&self.states);
        audit
    }

    /// Integrates one tick of `ts`, holding `references[i]` for drone `i + 1`.
    ///
    /// The audit gets the acceleration just after the reference switches (at the tick's start,
    /// where (3.46) jumps), then every substep instant: state and geometry against `world`
    /// (the true world) and the acceleration under the held reference. `on_substep(t, states)`
    /// is called after each substep (for `trajectory.csv`); the last call has `t = time()`.
    ///
    /// Refused, with nothing changed, if the reference count is wrong or a reference is not
    /// finite.
    pub fn step(
        &mut self,
        references: &[Vec2],
        world: &[Ellipse],
        audit: &mut Audit,
        on_substep: &mut dyn FnMut(f64, &[DroneState]),
    ) -> Result<(), PlantError> {
        self.step_observed(references, world, audit, &mut |s: &Substep<'_>| {
            on_substep(s.t, s.states)
        })
    }

    /// [`Plant::step`] reporting every substep with the tethers and masses of the tethered
    /// plant. For the tethered plant the audit gets the true accelerations (tether pulls and
    /// mass included) instead of those of (3.46).
    pub fn step_observed(
        &mut self,
        references: &[Vec2],
        world: &[Ellipse],
        audit: &mut Audit,
        on_substep: &mut dyn FnMut(&Substep<'_>),
    ) -> Result<(), PlantError> {
        if references.len() != self.states.len() {
            return Err(PlantError::ReferenceCount {
                expected: self.states.len(),
                got: references.len(),
            });
        }
        if let Some(i) = references
            .iter()
            .position(|r| !(r.x.is_finite() && r.y.is_finite()))
        {
            return Err(PlantError::NonFiniteReference { drone: i + 1 });
        }
        let t0 = self.time();
        let h = self.substep();
        let n = self.substeps;
        let end = (self.ticks + 1) as f64 * self.ts;
        let time_of = |j: usize| if j == n { end } else { t0 + j as f64 * h };
        match &mut self.dynamics {
            Dynamics::ControlOriented(sub) => {
                audit.record_acceleration(&self.states, references);
                for j in 1..=n {
                    for (s, r) in self.states.iter_mut().zip(references) {
                        *s = sub.step(s, *r);
                    }
                    let t = time_of(j);
                    audit.record(t, &self.states, references, world);
                    on_substep(&Substep {
                        t,
                        states: &self.states,
                        tethers: &[],
                        masses: &[],
                    });
                }
            }
            Dynamics::Tethered(chain) => {
                chain.evaluate_current(references);
                audit.record_accelerations(chain.accelerations());
                for j in 1..=n {
                    chain.step(references);
                    self.states = chain.states();
                    let t = time_of(j);
                    audit.record_state(t, &self.states, world);
                    audit.record_accelerations(chain.accelerations());
                    let tethers = chain.tethers();
                    on_substep(&Substep {
                        t,
                        states: &self.states,
                        tethers: &tethers,
                        masses: chain.masses(),
                    });
                }
            }
        }
        self.ticks += 1;
        audit.record_tick(&self.states);
        Ok(())
    }
}

/// The safety figures of a run (design 3.3 `safety`, plus per-axis maxima and counts).
///
/// Quantities that are undefined for a run are `None` (JSON `null`): the clearances when the
/// world has no obstacle, the inter-drone distance for a single drone. With no instant recorded
/// the lengths and maxima are 0.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SafetySummary {
    /// Substep instants at which a drone disc overlapped an obstacle, a tether met one, or
    /// the discs of two vehicles (drones, the GS) overlapped.
    pub collisions: u64,
    /// Of those, the instants at which the discs of two drones, or of a drone and the GS,
    /// overlapped (`drone_radius` each: closer than twice it).
    #[serde(default)]
    pub drone_contacts: u64,
    /// m, min over instants, drones and obstacles of `signed_distance(p) - drone_radius`.
    pub min_drone_clearance: Option<f64>,
    /// m, min over instants, tethers (GS tether included) and obstacles of the exact
    /// segment-to-ellipse distance (0 when they meet).
    pub min_tether_clearance: Option<f64>,
    /// m, min over instants of the distance between any two drones (consecutive or not).
    pub min_inter_drone_distance: Option<f64>,
    /// m, the same minimum over the tick instants only (where the MPC imposes `d_min`: 3.32h
    /// for consecutive drones, ours for the others).
    pub min_inter_drone_distance_ticks: Option<f64>,
    /// The pair of drones closest to its floor at a tick instant (distance minus floor at
    /// its least; `None` for a single drone, or a summary that predates the figure): the
    /// floor is `d_min`, except for a pair that starts the run closer than `d_min`
    /// (accepted: the MPC opens it), whose floor is its starting distance until a tick finds
    /// it at `d_min` or more. Below its floor is a violation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub d_min_tightest: Option<DminTightest>,
    /// m, longest tether (GS tether included) over all instants.
    pub max_tether_length: f64,
    /// m, shortest tether (GS tether included) over all instants.
    pub min_tether_length: f64,
    /// m/s, largest `|V|` component, either axis.
    pub max_abs_velocity: f64,
    /// m/s^2, largest `|A|` component of (3.46), either axis.
    pub max_abs_acceleration: f64,
    /// m/s, largest `|Vx|`, `|Vy|`.
    pub max_abs_velocity_xy: [f64; 2],
    /// m/s^2, largest `|Ax|`, `|Ay|`.
    pub max_abs_acceleration_xy: [f64; 2],
    /// Substep instants at which a tether was longer than `tether_max` + 1e-9.
    pub tether_overlength: u64,
    /// Instants audited (the initial state included when recorded).
    pub substeps: u64,
    /// The free-space invariant, checked every tick ([`PolygonAudit`]).
    #[serde(default)]
    pub polygon_violations: PolygonViolations,
}

/// The pair closest to its `d_min` floor at a tick ([`SafetySummary::d_min_tightest`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DminTightest {
    /// Drones of the pair, numbered from 1 (leader first).
    pub pair: [usize; 2],
    /// Tick instant: 0 is the start of the run, `k` the end of tick `k`.
    pub tick: u64,
    /// m, the pair's distance there.
    pub distance: f64,
    /// m, its floor there: `d_min`, or the starting distance of a pair not yet opened to it.
    pub floor: f64,
}

impl SafetySummary {
    /// Every safety invariant the run broke, in words (empty when none): collisions, polygon
    /// violations, tether over-length, `d_min` at the ticks (where the MPC imposes it), the
    /// velocity and acceleration bounds (1e-6 of tolerance for rounding).
    pub fn violations(&self, p: &Params) -> Vec<String> {
        let mut out = Vec::new();
        if self.collisions > 0 {
            let contacts = if self.drone_contacts > 0 {
                format!(" ({} of two drones touching)", self.drone_contacts)
            } else {
                String::new()
            };
            out.push(format!(
                "{} colliding substep instants{contacts}",
                self.collisions
            ));
        }
        let pv = &self.polygon_violations;
        if pv.count > 0 {
            out.push(format!(
                "{} polygon violations ({} against the true world, {} against the readings; \
                 first at tick {} on tether {}, largest overlap {:.2e} m^2)",
                pv.count,
                pv.truth,
                pv.readings,
                pv.first_tick.map_or_else(|| "-".into(), |t| t.to_string()),
                pv.first_pair.map_or_else(|| "-".into(), |t| t.to_string()),
                pv.max_overlap_area
            ));
        }
        if self.tether_overlength > 0 {
            out.push(format!(
                "{} tether over-length instants (longest {:.4} m > tether_max {} m)",
                self.tether_overlength, self.max_tether_length, p.tether_max
            ));
        }
        if let Some(s) = &self.d_min_tightest {
            if s.distance < s.floor - 1e-6 {
                let floor = if s.floor < p.d_min {
                    format!("the {:.4} m it started at (d_min = {} m)", s.floor, p.d_min)
                } else {
                    format!("d_min = {} m", p.d_min)
                };
                out.push(format!(
                    "inter-drone distance {:.4} m at a tick (drones {} and {}, tick {}), below {floor}",
                    s.distance, s.pair[0], s.pair[1], s.tick
                ));
            }
        } else if let Some(d) = self.min_inter_drone_distance_ticks
            && d < p.d_min - 1e-6
        {
            // A summary written before the floors were kept.
            out.push(format!(
                "inter-drone distance {d:.4} m at a tick, below d_min = {} m",
                p.d_min
            ));
        }
        if self.max_abs_velocity > p.v_max + 1e-6 {
            out.push(format!(
                "|v| {:.4} m/s above v_max = {} m/s",
                self.max_abs_velocity, p.v_max
            ));
        }
        if self.max_abs_acceleration > p.a_max + 1e-6 {
            out.push(format!(
                "|a| {:.4} m/s^2 above a_max = {} m/s^2",
                self.max_abs_acceleration, p.a_max
            ));
        }
        out
    }
}

/// The free-space invariant over a run (`safety.polygon_violations`): every polygon the free
/// space publishes as safe contains no true obstacle and keeps its clearance from every
/// reading. Counted per tick and polygon.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PolygonViolations {
    /// Violations: safe polygons that overlap a true obstacle by more than
    /// [`OVERLAP_TOLERANCE`] plus those the free space's own check found nearer a reading than
    /// their clearance.
    pub count: u64,
    /// Of `count`, the overlaps with the true world (simulation only: the estimator never sees
    /// the truth; the audit does).
    pub truth: u64,
    /// Of `count`, the polygons nearer a reading than their clearance.
    pub readings: u64,
    /// Tick of the first violation.
    pub first_tick: Option<u64>,
    /// Tether (1-based) of the first violation.
    pub first_pair: Option<usize>,
    /// m^2, the largest overlap of a safe polygon with a true obstacle.
    pub max_overlap_area: f64,
    /// Polygons the free space flagged not safe (blocked: a reading nearer the tether than
    /// `drone_radius`), which the MPC did not use; not violations.
    #[serde(default)]
    pub unsafe_polygons: u64,
    /// Polygons built with less than the full clearance (a tether nearer a reading than
    /// `drone_radius` + `clearance_margin`), still safe.
    #[serde(default)]
    pub reduced_polygons: u64,
}

/// m^2, overlap area of a polygon with an obstacle that counts as a violation (rounding of
/// the exact area computation stays far below).
pub const OVERLAP_TOLERANCE: f64 = 1e-9;

/// What the audit needs of one published polygon.
#[derive(Clone, Copy, Debug)]
pub struct PolygonCheck<'a> {
    /// Counter-clockwise vertices.
    pub vertices: &'a [Vec2],
    /// The free space published it as safe.
    pub safe: bool,
    /// Built with less than the full clearance.
    pub reduced: bool,
    /// The free space's own check found a reading nearer than its clearance.
    pub reading_violation: bool,
}

/// Running check of the free-space invariant against the true world, every tick
/// ([`PolygonViolations`]). The in-process loop and the process graph's recorder call it
/// with the same polygons.
#[derive(Clone, Debug, Default)]
pub struct PolygonAudit {
    v: PolygonViolations,
}

impl PolygonAudit {
    /// Records the polygons of tick `k`, tether 1 first.
    pub fn record(&mut self, k: u64, polygons: &[PolygonCheck<'_>], world: &[Ellipse]) {
        for (j, p) in polygons.iter().enumerate() {
            // A polygon nearer a reading than its clearance is a fault of the construction,
            // whether or not it was used; a blocked one is flagged and not used.
            if !p.safe && !p.reading_violation {
                self.v.unsafe_polygons += 1;
                continue;
            }
            if p.reduced {
                self.v.reduced_polygons += 1;
            }
            let overlap = if p.safe {
                world
                    .iter()
                    .filter(|e| bbox_may_meet(p.vertices, e))
                    .map(|e| crate::freespace::polygon_ellipse_overlap_area(p.vertices, e))
                    .fold(0.0_f64, f64::max)
            } else {
                0.0
            };
            let truth = overlap > OVERLAP_TOLERANCE;
            self.v.max_overlap_area = self.v.max_overlap_area.max(overlap);
            if truth || p.reading_violation {
                self.v.count += 1;
                self.v.truth += u64::from(truth);
                self.v.readings += u64::from(p.reading_violation);
                if self.v.first_tick.is_none() {
                    self.v.first_tick = Some(k);
                    self.v.first_pair = Some(j + 1);
                }
            }
        }
    }

    /// The figures so far.
    pub fn summary(&self) -> PolygonViolations {
        self.v.clone()
    }
}

/// False when the polygon's bounding box is farther from the ellipse's centre than its
/// bounding radius (they cannot meet). The box and its distance are parry2d's.
fn bbox_may_meet(vertices: &[Vec2], e: &Ellipse) -> bool {
    if vertices.is_empty() {
        return false;
    }
    let bbox = Aabb::from_points(vertices.iter().map(|&v| to_parry(v)));
    bbox.distance_to_local_point(to_parry(e.center()), true) <= e.bounding_radius()
}

/// m, the smallest distance between two drones of `states` (every pair; infinite for fewer
/// than two).
fn nearest_pair(states: &[DroneState]) -> f64 {
    let mut best = f64::INFINITY;
    for (i, a) in states.iter().enumerate() {
        for b in &states[i + 1..] {
            best = best.min((a.p - b.p).norm());
        }
    }
    best
}

/// Running safety audit; see [`SafetySummary`] for the figures.
#[derive(Clone, Debug)]
pub struct Audit {
    ground_station: Vec2,
    drone_radius: f64,
    tether_max: f64,
    model: DroneModel,
    collisions: u64,
    drone_contacts: u64,
    first_collision: Option<f64>,
    min_drone_clearance: f64,
    min_tether_clearance: f64,
    min_inter_drone: f64,
    min_inter_drone_ticks: f64,
    d_min: f64,
    /// Per pair `(i, k)`, `i < k`, in row order: its floor at the tick instants (`d_min`, or
    /// its starting distance until it opens to `d_min`); empty before the first tick instant.
    pair_floors: Vec<f64>,
    tick_instants: u64,
    d_min_tightest: Option<DminTightest>,
    max_tether: f64,
    min_tether: f64,
    max_v: [f64; 2],
    max_a: [f64; 2],
    tether_overlength: u64,
    instants: u64,
}

impl Audit {
    /// An empty audit for a chain anchored at `ground_station`, with `drone_radius`,
    /// `tether_max` and the gains of `params`.
    pub fn new(ground_station: Vec2, params: &Params) -> Self {
        Self {
            ground_station,
            drone_radius: params.drone_radius,
            tether_max: params.tether_max,
            model: DroneModel::from_params(params),
            collisions: 0,
            drone_contacts: 0,
            first_collision: None,
            min_drone_clearance: f64::INFINITY,
            min_tether_clearance: f64::INFINITY,
            min_inter_drone: f64::INFINITY,
            min_inter_drone_ticks: f64::INFINITY,
            d_min: params.d_min,
            pair_floors: Vec::new(),
            tick_instants: 0,
            d_min_tightest: None,
            max_tether: f64::NEG_INFINITY,
            min_tether: f64::INFINITY,
            max_v: [0.0; 2],
            max_a: [0.0; 2],
            tether_overlength: 0,
            instants: 0,
        }
    }

    /// Records one instant: [`Audit::record_state`] then [`Audit::record_acceleration`].
    pub fn record(
        &mut self,
        t: f64,
        states: &[DroneState],
        references: &[Vec2],
        world: &[Ellipse],
    ) {
        self.record_state(t, states, world);
        self.record_acceleration(states, references);
    }

    /// Records the geometry and velocities of one instant `t` against `world` (the true
    /// world). Cost: `O(Nd * obstacles)` bounding-circle tests, exact distances only where a
    /// result can change.
    pub fn record_state(&mut self, t: f64, states: &[DroneState], world: &[Ellipse]) {
        self.instants += 1;
        let mut collided = false;
        for s in states {
            for e in world {
                // signed_distance >= |p - c| - R (the ellipse lies in its bounding circle,
                // parry2d's ball; the exact distance to the ellipse is ours: parry has none).
                let bound = Ball::new(e.bounding_radius());
                let lower = bound.distance_to_local_point(to_parry(s.p - e.center()), false)
                    - self.drone_radius;
                if lower < 0.0 || lower < self.min_drone_clearance {
                    let c = e.signed_distance(s.p) - self.drone_radius;
                    collided |= c < 0.0;
                    self.min_drone_clearance = self.min_drone_clearance.min(c);
                }
            }
            for k in 0..2 {
                self.max_v[k] = self.max_v[k].max(s.v[k].abs());
            }
        }
        let mut over = false;
        for (p0, p1) in tethers(states, self.ground_station) {
            let len = (p1 - p0).norm();
            self.max_tether = self.max_tether.max(len);
            self.min_tether = self.min_tether.min(len);
            over |= len > self.tether_max + TETHER_OVERLENGTH_TOL;
            for e in world {
                // segment_distance >= dist(c, segment) - R (parry2d's point-segment distance).
                let lower = point_segment_distance(e.center(), p0, p1) - e.bounding_radius();
                if lower <= 0.0 || lower < self.min_tether_clearance {
                    let c = e.segment_distance(p0, p1);
                    collided |= c <= 0.0;
                    self.min_tether_clearance = self.min_tether_clearance.min(c);
                }
            }
        }
        let nearest = nearest_pair(states);
        self.min_inter_drone = self.min_inter_drone.min(nearest);
        // The GS is a vehicle of drone_radius too (the scenario's validation treats it so).
        let gs = states
            .iter()
            .map(|s| (s.p - self.ground_station).norm())
            .fold(f64::INFINITY, f64::min);
        if nearest.min(gs) < 2.0 * self.drone_radius {
            self.drone_contacts += 1;
            collided = true;
        }
        if collided {
            self.collisions += 1;
            self.first_collision.get_or_insert(t);
        }
        if over {
            self.tether_overlength += 1;
        }
    }

    /// Records the accelerations (3.46) of `states` under `references` (pairs beyond the
    /// shorter slice are ignored).
    pub fn record_acceleration(&mut self, states: &[DroneState], references: &[Vec2]) {
        for (s, r) in states.iter().zip(references) {
            let a = self.model.acceleration(s, *r);
            for k in 0..2 {
                self.max_a[k] = self.max_a[k].max(a[k].abs());
            }
        }
    }

    /// Records accelerations given directly (the tethered plant's true accelerations).
    pub fn record_accelerations(&mut self, accelerations: &[Vec2]) {
        for a in accelerations {
            for k in 0..2 {
                self.max_a[k] = self.max_a[k].max(a[k].abs());
            }
        }
    }

    /// Records a tick instant (the start of the run and the end of every tick): the
    /// inter-drone distances of every pair, where the MPC imposes `d_min`, against each
    /// pair's floor ([`SafetySummary::d_min_tightest`]). A scenario may start a pair inside
    /// `d_min` (docs/scenarios.md): that start is no violation, a pair closing from it is.
    pub fn record_tick(&mut self, states: &[DroneState]) {
        self.min_inter_drone_ticks = self.min_inter_drone_ticks.min(nearest_pair(states));
        let nd = states.len();
        let first = self.pair_floors.is_empty();
        let mut r = 0;
        for i in 0..nd {
            for k in i + 1..nd {
                let d = (states[i].p - states[k].p).norm();
                if first {
                    self.pair_floors.push(d.min(self.d_min));
                }
                if let Some(floor) = self.pair_floors.get_mut(r) {
                    let slack = d - *floor;
                    let tightest = self.d_min_tightest.as_ref();
                    if tightest.is_none_or(|s| slack < s.distance - s.floor) {
                        self.d_min_tightest = Some(DminTightest {
                            pair: [i + 1, k + 1],
                            tick: self.tick_instants,
                            distance: d,
                            floor: *floor,
                        });
                    }
                    if d >= self.d_min {
                        *floor = self.d_min;
                    }
                }
                r += 1;
            }
        }
        self.tick_instants += 1;
    }

    /// Time of the first instant with a collision, if any.
    pub fn first_collision(&self) -> Option<f64> {
        self.first_collision
    }

    /// The figures so far.
    pub fn summary(&self) -> SafetySummary {
        let finite = |x: f64| x.is_finite().then_some(x);
        let (max_tether, min_tether) = if self.max_tether.is_finite() {
            (self.max_tether, self.min_tether)
        } else {
            (0.0, 0.0)
        };
        SafetySummary {
            collisions: self.collisions,
            drone_contacts: self.drone_contacts,
            min_drone_clearance: finite(self.min_drone_clearance),
            min_tether_clearance: finite(self.min_tether_clearance),
            min_inter_drone_distance: finite(self.min_inter_drone),
            min_inter_drone_distance_ticks: finite(self.min_inter_drone_ticks),
            d_min_tightest: self.d_min_tightest.clone(),
            max_tether_length: max_tether,
            min_tether_length: min_tether,
            max_abs_velocity: self.max_v[0].max(self.max_v[1]),
            max_abs_acceleration: self.max_a[0].max(self.max_a[1]),
            max_abs_velocity_xy: self.max_v,
            max_abs_acceleration_xy: self.max_a,
            tether_overlength: self.tether_overlength,
            substeps: self.instants,
            polygon_violations: PolygonViolations::default(),
        }
    }
}

/// The state estimate the stack sees (`[plant] state_noise_std`, `velocity_noise_std`,
/// `seed`): the true states plus independent Gaussian noise, drawn from a generator seeded
/// from `(seed, tick, drone)`, so runs are reproducible and the noise of one drone does not
/// depend on the others. With both deviations 0 the estimate is the truth, bit for bit. The
/// audit always uses the truth.
#[derive(Clone, Debug, PartialEq)]
pub struct StateNoise {
    position_std: f64,
    velocity_std: f64,
    seed: u64,
}

impl StateNoise {
    /// The estimator of `[plant]`.
    pub fn new(plant: &PlantParams) -> Self {
        Self {
            position_std: plant.state_noise_std,
            velocity_std: plant.velocity_noise_std,
            seed: plant.seed,
        }
    }

    /// True when the estimate is the truth.
    pub fn is_exact(&self) -> bool {
        !(self.position_std > 0.0 || self.velocity_std > 0.0)
    }

    /// The estimate of `truth` at tick `tick`: drone `i` (leader first) gets the noise of
    /// generator `(seed, tick, i + 1)`.
    pub fn observe(&self, truth: &[DroneState], tick: u64) -> Vec<DroneState> {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        if self.is_exact() {
            return truth.to_vec();
        }
        truth
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let key = self
                    .seed
                    .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    .wrapping_add(tick.wrapping_mul(0xBF58_476D_1CE4_E5B9))
                    .wrapping_add(((i + 1) as u64).wrapping_mul(0x94D0_49BB_1331_11EB))
                    ^ 0x5851_F42D_4C95_7F2D;
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(key);
                let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
                let dp = Vec2::new(n(), n()) * self.position_std;
                let dv = Vec2::new(n(), n()) * self.velocity_std;
                DroneState {
                    p: s.p + dp,
                    v: s.v + dv,
                }
            })
            .collect()
    }
}

/// The tether segments of a chain, tether 1 first: drone `i` to drone `i + 1`, then drone `Nd`
/// to the ground station. Empty for no drones.
pub fn tethers(
    states: &[DroneState],
    ground_station: Vec2,
) -> impl Iterator<Item = (Vec2, Vec2)> + '_ {
    let n = states.len();
    (0..n).map(move |i| {
        (
            states[i].p,
            if i + 1 < n {
                states[i + 1].p
            } else {
                ground_station
            },
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn params() -> Params {
        Params {
            ts: 0.5,
            substep: 0.01,
            k_pos: 1.0,
            k_vel: 4.0,
            drone_radius: 0.25,
            tether_max: 8.0,
            ..Params::default()
        }
    }

    fn circle(x: f64, y: f64, r: f64) -> Ellipse {
        Ellipse::new(Vec2::new(x, y), r, r, 0.0)
    }

    /// Brute-force reference of the audit's geometry for one instant.
    fn brute(states: &[DroneState], gs: Vec2, world: &[Ellipse], radius: f64) -> (f64, f64, bool) {
        let mut dmin = f64::INFINITY;
        let mut tmin = f64::INFINITY;
        let mut hit = false;
        for s in states {
            for e in world {
                let c = e.signed_distance(s.p) - radius;
                dmin = dmin.min(c);
                hit |= c < 0.0;
            }
        }
        for (p0, p1) in tethers(states, gs) {
            for e in world {
                tmin = tmin.min(e.segment_distance(p0, p1));
                hit |= e.segment_intersects(p0, p1);
            }
        }
        (dmin, tmin, hit)
    }

    #[test]
    fn substep_count_divides_the_tick() {
        assert_eq!(substep_count(0.5, 0.01), 50);
        assert_eq!(substep_count(0.5, 0.005), 100);
        assert_eq!(substep_count(0.5, 0.007), 72);
        assert_eq!(substep_count(0.5, 0.03), 50, "capped at 10 ms");
        assert_eq!(substep_count(0.5, 0.1), 50, "capped at 10 ms");
        assert_eq!(substep_count(0.5, 0.0), 50);
        assert_eq!(substep_count(0.5, f64::NAN), 50);
        assert_eq!(substep_count(0.005, 0.01), 1);
        let plant = Plant::with_params(&[Vec2::new(1.0, 0.0)], Vec2::zeros(), &params());
        assert_eq!(plant.substeps_per_tick(), 50);
        assert!((plant.substep() - 0.01).abs() < 1e-15);
    }

    #[test]
    fn one_tick_calls_back_every_substep_and_ends_on_the_tick() {
        let mut plant = Plant::with_params(
            &[Vec2::new(1.0, 0.0), Vec2::new(0.5, 0.0)],
            Vec2::zeros(),
            &params(),
        );
        let mut audit = plant.new_audit(&[]);
        let mut times = Vec::new();
        for _ in 0..3 {
            let refs = [Vec2::new(2.0, 1.0), Vec2::new(1.0, 0.5)];
            plant
                .step(&refs, &[], &mut audit, &mut |t, s| {
                    assert_eq!(s.len(), 2);
                    times.push(t);
                })
                .expect("valid references");
        }
        assert_eq!(times.len(), 150);
        assert_eq!(audit.summary().substeps, 151);
        assert_eq!(plant.ticks(), 3);
        assert_eq!(plant.time(), 1.5);
        assert_eq!(times[49], 0.5);
        assert_eq!(times[149], 1.5);
        for (j, t) in times.iter().enumerate() {
            assert!((t - 0.01 * (j + 1) as f64).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_references_are_refused_without_change() {
        let mut plant = Plant::with_params(
            &[Vec2::new(1.0, 0.0), Vec2::new(0.5, 0.0)],
            Vec2::zeros(),
            &params(),
        );
        let mut audit = plant.new_audit(&[]);
        let before = plant.states().to_vec();
        let r = plant.step(&[Vec2::new(1.0, 1.0)], &[], &mut audit, &mut |_, _| {});
        assert_eq!(
            r,
            Err(PlantError::ReferenceCount {
                expected: 2,
                got: 1
            })
        );
        let r = plant.step(
            &[Vec2::new(1.0, 1.0), Vec2::new(f64::NAN, 0.0)],
            &[],
            &mut audit,
            &mut |_, _| {},
        );
        assert_eq!(r, Err(PlantError::NonFiniteReference { drone: 2 }));
        assert_eq!(plant.states(), &before[..]);
        assert_eq!(plant.ticks(), 0);
        assert_eq!(audit.summary().substeps, 1);
    }

    #[test]
    fn tick_equals_one_zoh_step_of_ts() {
        let p = Params {
            substep: 0.003,
            ..params()
        };
        let mut plant = Plant::with_params(&[Vec2::new(1.0, 2.0)], Vec2::zeros(), &p);
        assert_eq!(plant.substeps_per_tick(), 167);
        let s0 = DroneState {
            p: Vec2::new(1.0, 2.0),
            v: Vec2::new(0.3, -0.2),
        };
        plant.set_states(&[s0]);
        let r = Vec2::new(-1.0, 4.0);
        let mut audit = plant.new_audit(&[]);
        plant
            .step(&[r], &[], &mut audit, &mut |_, _| {})
            .expect("valid");
        let expect = DroneModel::new(1.0, 4.0).discretize(0.5).step(&s0, r);
        assert!((plant.states()[0].to_vector() - expect.to_vector()).amax() < 1e-12);
    }

    #[test]
    fn step_response_matches_the_critically_damped_solution() {
        // k_pos = 1, k_vel = 4: p(t) = r - (r - p0)(1 + 2t) e^{-2t}, v = (r - p0) 4t e^{-2t},
        // a = (r - p0) 4 (1 - 2t) e^{-2t}; |v| peaks at t = 0.5 (2/e |r - p0|), |a| at t = 0+.
        let p0 = Vec2::new(1.0, 2.0);
        let r = Vec2::new(3.0, 1.0);
        let mut plant = Plant::with_params(&[p0], Vec2::zeros(), &params());
        let mut audit = plant.new_audit(&[]);
        let mut worst: f64 = 0.0;
        for _ in 0..20 {
            plant
                .step(&[r], &[], &mut audit, &mut |t, s| {
                    let e = (-2.0 * t).exp();
                    let p = r - (r - p0) * ((1.0 + 2.0 * t) * e);
                    let v = (r - p0) * (4.0 * t * e);
                    worst = worst.max((s[0].p - p).amax()).max((s[0].v - v).amax());
                })
                .expect("valid");
        }
        assert!(
            worst < 1e-11,
            "deviation from the analytic response {worst}"
        );
        let s = audit.summary();
        let d = r - p0;
        let vpeak = 2.0 / std::f64::consts::E;
        assert!((s.max_abs_velocity_xy[0] - vpeak * d.x.abs()).abs() < 1e-12);
        assert!((s.max_abs_velocity_xy[1] - vpeak * d.y.abs()).abs() < 1e-12);
        assert!((s.max_abs_acceleration_xy[0] - 4.0 * d.x.abs()).abs() < 1e-12);
        assert!((s.max_abs_acceleration_xy[1] - 4.0 * d.y.abs()).abs() < 1e-12);
        assert_eq!(s.max_abs_velocity, s.max_abs_velocity_xy[0]);
        assert_eq!(s.max_abs_acceleration, 8.0);
        // The single tether runs from the drone to the GS.
        // |p(t)| grows monotonically here (the segment p0-r moves away from the GS).
        assert!((s.max_tether_length - plant.states()[0].p.norm()).abs() < 1e-12);
        assert!((s.max_tether_length - r.norm()).abs() < 1e-6);
        assert!((s.min_tether_length - p0.norm()).abs() < 1e-12);
        assert_eq!(s.min_inter_drone_distance, None);
        assert_eq!(s.min_drone_clearance, None);
        assert_eq!(s.collisions, 0);
    }

    #[test]
    fn drone_collides_exactly_within_its_radius() {
        // Unit circle at (5, 0): a drone at x has clearance 5 - x - 1 - 0.25. The critically
        // damped response never overshoots, so a reference at x = 3.75 -+ 0.01 stops the
        // drone 0.01 short of contact, or overlaps the obstacle by 0.01.
        let world = [circle(5.0, 0.0, 1.0)];
        let gs = Vec2::new(-1.0, 0.0);
        for (rx, expect_hit) in [(3.74, false), (3.76, true)] {
            let mut plant = Plant::with_params(&[Vec2::zeros()], gs, &params());
            let mut audit = plant.new_audit(&world);
            let mut hits = 0u64;
            let mut first = None;
            for _ in 0..40 {
                plant
                    .step(&[Vec2::new(rx, 0.0)], &world, &mut audit, &mut |t, s| {
                        if 5.0 - s[0].p.x - 1.0 - 0.25 < 0.0 {
                            hits += 1;
                            first.get_or_insert(t);
                        }
                    })
                    .expect("valid");
            }
            let s = audit.summary();
            assert_eq!(s.collisions, hits);
            assert_eq!(audit.first_collision(), first);
            assert_eq!(s.collisions > 0, expect_hit, "reference {rx}");
            let final_clearance = 5.0 - plant.states()[0].p.x - 1.25;
            let c = s.min_drone_clearance.expect("one obstacle");
            assert!(
                (c - final_clearance).abs() < 1e-12,
                "{c} vs {final_clearance}"
            );
            assert!((c - (3.75 - rx)).abs() < 1e-6);
            // The tether to the GS points away from the obstacle: its clearance is the drone's.
            let tc = s.min_tether_clearance.expect("one obstacle");
            assert!((tc - (c + 0.25)).abs() < 1e-9);
        }
    }

    #[test]
    fn hand_placed_collisions() {
        let p = params();
        let world = [circle(5.0, 0.0, 1.0)];
        let at = |x: f64, y: f64| DroneState::at_rest(Vec2::new(x, y));
        // Clearance -0.01: the disc overlaps although the centre is outside the obstacle.
        let mut a = Audit::new(Vec2::new(-2.0, 0.0), &p);
        a.record_state(0.0, &[at(3.76, 0.0)], &world);
        assert_eq!(a.summary().collisions, 1);
        assert!((a.summary().min_drone_clearance.unwrap_or(f64::NAN) + 0.01).abs() < 1e-12);
        // Clearance +0.01, and exactly 0 (touching): no collision.
        let mut a = Audit::new(Vec2::new(-2.0, 0.0), &p);
        a.record_state(0.0, &[at(3.74, 0.0)], &world);
        a.record_state(0.01, &[at(5.0, 1.25)], &world);
        assert_eq!(a.summary().collisions, 0);
        assert_eq!(a.summary().min_drone_clearance, Some(0.0));
        assert_eq!(a.first_collision(), None);
        // A drone far away: the bounding-circle skip leaves the minimum exact.
        let mut a = Audit::new(Vec2::new(-2.0, 0.0), &p);
        a.record_state(0.0, &[at(3.0, 0.0)], &world);
        a.record_state(0.01, &[at(30.0, 0.0)], &world);
        assert!((a.summary().min_drone_clearance.unwrap_or(f64::NAN) - 0.75).abs() < 1e-12);
    }

    /// A folded chain: drones 1 and 3 (not tethered to each other) meet. Their discs
    /// overlapping is a collision, and the inter-drone minima cover every pair, not only
    /// consecutive ones.
    #[test]
    fn two_drones_of_a_folded_chain_touching_is_a_collision() {
        let p = params();
        let at = |x: f64, y: f64| DroneState::at_rest(Vec2::new(x, y));
        let gs = Vec2::new(0.0, -3.0);
        let mut a = Audit::new(gs, &p);
        // d1 (0, 0.49), d2 (3, 0), d3 (0, 0): 0.49 m < 2 drone_radius = 0.5 m.
        a.record_state(0.0, &[at(0.0, 0.49), at(3.0, 0.0), at(0.0, 0.0)], &[]);
        a.record_tick(&[at(0.0, 0.49), at(3.0, 0.0), at(0.0, 0.0)]);
        let s = a.summary();
        assert_eq!((s.collisions, s.drone_contacts), (1, 1));
        assert!((s.min_inter_drone_distance.unwrap_or(f64::NAN) - 0.49).abs() < 1e-12);
        assert!((s.min_inter_drone_distance_ticks.unwrap_or(f64::NAN) - 0.49).abs() < 1e-12);
        let v = s.violations(&p);
        assert!(
            v.iter().any(|l| l.contains("1 of two drones touching")),
            "{v:?}"
        );
        // Starting inside d_min is accepted (the MPC opens the pair); closing from there is not.
        assert!(
            !v.iter().any(|l| l.contains("inter-drone distance")),
            "{v:?}"
        );
        a.record_tick(&[at(0.0, 0.45), at(3.0, 0.0), at(0.0, 0.0)]);
        let v = a.summary().violations(&p);
        assert!(
            v.iter()
                .any(|l| l.contains("(drones 1 and 3, tick 1), below the 0.4900 m it started at")),
            "{v:?}"
        );
        // 0.51 m apart: closer than d_min (a violation at a tick), but no contact.
        let mut a = Audit::new(gs, &p);
        a.record_state(0.0, &[at(0.0, 0.51), at(3.0, 0.0), at(0.0, 0.0)], &[]);
        assert_eq!((a.summary().collisions, a.summary().drone_contacts), (0, 0));
        // A drone on the GS (a vehicle of drone_radius too) is a contact as well.
        let mut a = Audit::new(gs, &p);
        a.record_state(0.0, &[at(0.0, 2.0), at(3.0, 0.0), at(0.0, -2.6)], &[]);
        assert_eq!((a.summary().collisions, a.summary().drone_contacts), (1, 1));
    }

    /// A pair that starts inside `d_min` has its starting distance as floor until a tick
    /// finds it at `d_min`; from then on `d_min` is its floor, as for every other pair.
    #[test]
    fn a_pair_started_inside_d_min_keeps_d_min_once_opened_to_it() {
        let p = params();
        let at = |x: f64, y: f64| DroneState::at_rest(Vec2::new(x, y));
        let gs = Vec2::new(0.0, -10.0);
        let pair = |d: f64| [at(0.0, 0.0), at(d, 0.0)];
        let run = |ds: &[f64]| {
            let mut a = Audit::new(gs, &p);
            for &d in ds {
                a.record_tick(&pair(d));
            }
            a.summary().violations(&p)
        };
        let dm = p.d_min;
        assert!(run(&[dm - 0.5, dm - 0.3, dm, dm + 0.2]).is_empty());
        // Closing from its start.
        let v = run(&[dm - 0.5, dm - 0.6]);
        assert!(v.iter().any(|l| l.contains("tick 1), below the")), "{v:?}");
        // Opened to d_min, then back inside it (though not closer than it started).
        let v = run(&[dm - 0.5, dm, dm - 0.1]);
        assert!(
            v.iter()
                .any(|l| l.contains(&format!("tick 2), below d_min = {dm} m"))),
            "{v:?}"
        );
        // A pair that starts at d_min or more keeps d_min at every tick.
        let v = run(&[dm + 1.0, dm - 0.01]);
        assert!(v.iter().any(|l| l.contains("below d_min")), "{v:?}");
    }

    #[test]
    fn tether_crossing_an_ellipse_collides_with_both_drones_outside() {
        let p = params();
        // Flat ellipse centred at (5, 0): x in [3, 7], y in [-0.5, 0.5].
        let world = [Ellipse::new(Vec2::new(5.0, 0.0), 2.0, 0.5, 0.0)];
        let chain = [
            DroneState::at_rest(Vec2::new(5.0, 2.0)),
            DroneState::at_rest(Vec2::new(5.0, -2.0)),
        ];
        let gs = Vec2::new(5.0, -10.0);
        let mut a = Audit::new(gs, &p);
        a.record_state(0.0, &chain, &world);
        let s = a.summary();
        assert_eq!(s.collisions, 1);
        assert_eq!(a.first_collision(), Some(0.0));
        assert_eq!(s.min_tether_clearance, Some(0.0));
        assert!((s.min_drone_clearance.unwrap_or(f64::NAN) - 1.25).abs() < 1e-12);
        assert_eq!(s.max_tether_length, 8.0);
        assert_eq!(s.min_tether_length, 4.0);
        assert_eq!(s.tether_overlength, 0);
        // The GS tether alone crossing counts too: move the chain above, the GS below.
        let chain = [
            DroneState::at_rest(Vec2::new(5.0, 3.0)),
            DroneState::at_rest(Vec2::new(5.0, 1.0)),
        ];
        let mut a = Audit::new(Vec2::new(5.0, -1.0), &p);
        a.record_state(0.0, &chain, &world);
        assert_eq!(a.summary().collisions, 1);
        // Shift the tether sideways off the ellipse's end: no collision, clearance 0.1.
        let chain = [
            DroneState::at_rest(Vec2::new(7.1, 2.0)),
            DroneState::at_rest(Vec2::new(7.1, -2.0)),
        ];
        let mut a = Audit::new(Vec2::new(7.1, -10.0), &p);
        a.record_state(0.0, &chain, &world);
        assert_eq!(a.summary().collisions, 0);
        assert!((a.summary().min_tether_clearance.unwrap_or(f64::NAN) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn minima_match_hand_computed_values() {
        let p = params();
        // Circle radius 1 at (0, 4); ellipse at (3, -3) with its 1.5 semi-axis vertical, so its
        // top is (3, -1.5). Chain d1 (3, 4), d2 (3, 0), d3 (1, 0), GS (0, 0).
        let world = [
            circle(0.0, 4.0, 1.0),
            Ellipse::new(Vec2::new(3.0, -3.0), 1.5, 0.5, FRAC_PI_2),
        ];
        let chain = [
            DroneState {
                p: Vec2::new(3.0, 4.0),
                v: Vec2::new(0.5, -0.2),
            },
            DroneState {
                p: Vec2::new(3.0, 0.0),
                v: Vec2::new(-0.7, 0.1),
            },
            DroneState {
                p: Vec2::new(1.0, 0.0),
                v: Vec2::new(0.0, 0.3),
            },
        ];
        let refs = [
            Vec2::new(3.5, 4.0),
            Vec2::new(3.0, 0.0),
            Vec2::new(1.0, -0.25),
        ];
        let mut a = Audit::new(Vec2::zeros(), &p);
        a.record(0.0, &chain, &refs, &world);
        let s = a.summary();
        // d1 to the circle 2, d2 to the ellipse top 1.5; minus the radius.
        assert!((s.min_drone_clearance.unwrap_or(f64::NAN) - 1.25).abs() < 1e-12);
        // Tether 1 (x = 3, y in [0, 4]) and tether 2 (y = 0, x in [1, 3]) reach the ellipse
        // top at 1.5; tether 1 is 2 from the circle, tether 3 is 3 from it.
        assert!((s.min_tether_clearance.unwrap_or(f64::NAN) - 1.5).abs() < 1e-12);
        assert_eq!(s.min_inter_drone_distance, Some(2.0));
        assert_eq!(s.max_tether_length, 4.0);
        assert_eq!(s.min_tether_length, 1.0);
        assert_eq!(s.max_abs_velocity_xy, [0.7, 0.3]);
        assert_eq!(s.max_abs_velocity, 0.7);
        // a = 4 ((r - p) - v): d1 (4 (0.5 - 0.5), 4 (0 + 0.2)) = (0, 0.8), d2 (2.8, -0.4),
        // d3 (0, 4 (-0.25 - 0.3)) = (0, -2.2).
        assert!((s.max_abs_acceleration_xy[0] - 2.8).abs() < 1e-12);
        assert!((s.max_abs_acceleration_xy[1] - 2.2).abs() < 1e-12);
        assert!((s.max_abs_acceleration - 2.8).abs() < 1e-12);
        assert_eq!(s.collisions, 0);
        assert_eq!(s.substeps, 1);
        let (d, t, hit) = brute(&chain, Vec2::zeros(), &world, 0.25);
        assert_eq!(s.min_drone_clearance, Some(d));
        assert_eq!(s.min_tether_clearance, Some(t));
        assert!(!hit);
    }

    #[test]
    fn tether_overlength_is_counted_per_instant() {
        let p = params();
        let mut a = Audit::new(Vec2::zeros(), &p);
        a.record_state(0.0, &[DroneState::at_rest(Vec2::new(8.0, 0.0))], &[]);
        a.record_state(
            0.01,
            &[DroneState::at_rest(Vec2::new(8.0 + 1e-6, 0.0))],
            &[],
        );
        a.record_state(0.02, &[DroneState::at_rest(Vec2::new(0.0, 9.0))], &[]);
        let s = a.summary();
        assert_eq!(s.tether_overlength, 2);
        assert_eq!(s.max_tether_length, 9.0);
        assert_eq!(s.min_tether_length, 8.0);
        assert_eq!(s.collisions, 0);
    }

    #[test]
    fn audit_over_a_flight_equals_brute_force() {
        // A 3-drone chain flying across a field of ellipses; the culled audit equals an
        // exhaustive check of every pair at every substep.
        let world = [
            Ellipse::new(Vec2::new(3.5, 3.0), 1.5, 1.0, 0.0),
            Ellipse::new(Vec2::new(7.0, 5.0), 1.0, 1.25, FRAC_PI_2),
            Ellipse::new(Vec2::new(6.5, 9.0), 2.0, 1.0, std::f64::consts::FRAC_PI_4),
            Ellipse::new(Vec2::new(11.5, 4.0), 2.5, 1.0, FRAC_PI_2),
        ];
        let gs = Vec2::zeros();
        let initial = [
            Vec2::new(3.0, 0.0),
            Vec2::new(1.5, 0.0),
            Vec2::new(0.5, 1.5),
        ];
        let mut plant = Plant::with_params(&initial, gs, &params());
        let mut audit = plant.new_audit(&world);
        let (mut dmin, mut tmin, hit0) = brute(plant.states(), gs, &world, 0.25);
        let mut hits = u64::from(hit0);
        let refs = [
            Vec2::new(11.0, 8.0),
            Vec2::new(6.0, 4.0),
            Vec2::new(2.0, 2.0),
        ];
        for _ in 0..30 {
            plant
                .step(&refs, &world, &mut audit, &mut |_, s| {
                    let (d, t, hit) = brute(s, gs, &world, 0.25);
                    dmin = dmin.min(d);
                    tmin = tmin.min(t);
                    hits += u64::from(hit);
                })
                .expect("valid");
        }
        let s = audit.summary();
        assert!(hits > 0, "the test flight should cross obstacles");
        assert_eq!(s.collisions, hits);
        assert_eq!(s.min_drone_clearance, Some(dmin));
        assert_eq!(s.min_tether_clearance, Some(tmin));
        assert_eq!(s.substeps, 1 + 30 * 50);
    }

    #[test]
    fn state_noise_is_seeded_per_tick_and_drone_and_has_its_std() {
        let truth: Vec<DroneState> = (0..3)
            .map(|i| DroneState {
                p: Vec2::new(i as f64, 1.0),
                v: Vec2::new(0.5, -0.5),
            })
            .collect();
        let exact = StateNoise::new(&PlantParams::default());
        assert!(exact.is_exact());
        assert_eq!(exact.observe(&truth, 5), truth);
        let pl = PlantParams {
            state_noise_std: 0.02,
            velocity_noise_std: 0.01,
            seed: 7,
            ..PlantParams::default()
        };
        let noise = StateNoise::new(&pl);
        let a = noise.observe(&truth, 5);
        assert_eq!(a, StateNoise::new(&pl).observe(&truth, 5));
        assert_ne!(a, noise.observe(&truth, 6));
        assert_ne!(a[0].p - truth[0].p, a[1].p - truth[1].p);
        // A drone's noise does not depend on the others.
        assert_eq!(noise.observe(&truth[..1], 5)[0], a[0]);
        let other = StateNoise::new(&PlantParams {
            seed: 8,
            ..pl.clone()
        });
        assert_ne!(other.observe(&truth, 5), a);
        let (mut dp, mut dv) = (Vec::new(), Vec::new());
        for tick in 0..2000 {
            for (e, t) in noise.observe(&truth, tick).iter().zip(&truth) {
                dp.extend([e.p.x - t.p.x, e.p.y - t.p.y]);
                dv.extend([e.v.x - t.v.x, e.v.y - t.v.y]);
            }
        }
        for (d, std) in [(&dp, 0.02), (&dv, 0.01)] {
            let n = d.len() as f64;
            let mean = d.iter().sum::<f64>() / n;
            let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            assert!(mean.abs() < 5.0 * std / n.sqrt(), "mean {mean}");
            assert!((sd - std).abs() < 5.0 * std / (2.0 * n).sqrt(), "std {sd}");
        }
    }

    #[test]
    fn tethered_plant_reports_every_millisecond_and_audits_true_accelerations() {
        use crate::scenario::PlantModel;
        let pl = PlantParams {
            model: PlantModel::Tethered,
            ..PlantParams::default()
        };
        let start = [Vec2::new(4.0, 0.0), Vec2::new(1.0, 0.0)];
        let mut plant = Plant::tethered(&start, Vec2::zeros(), &params(), &pl);
        assert_eq!(plant.kind(), PlantModel::Tethered);
        assert_eq!(plant.substeps_per_tick(), 500);
        let mut audit = plant.new_audit(&[]);
        let mut times = Vec::new();
        let refs = [Vec2::new(5.0, 0.0), Vec2::new(1.0, 0.0)];
        plant
            .step_observed(&refs, &[], &mut audit, &mut |s| {
                assert_eq!(s.tethers.len(), 2);
                assert_eq!(s.masses.len(), 2);
                times.push(s.t);
            })
            .expect("valid");
        assert_eq!(times.len(), 500);
        assert_eq!(times[499], 0.5);
        assert!((times[0] - 0.001).abs() < 1e-15);
        assert_eq!(audit.summary().substeps, 501);
        // Drone 1 starts 3 m from drone 2, tether 1 taut at 0.5 N (the winch's length), so
        // its first acceleration is (4 m/s^2 from (3.46) on the controller's mass, minus the
        // pull) divided by its mass: less than the model's 4 m/s^2.
        let a = audit.summary().max_abs_acceleration;
        assert!(a < 4.0 && a > 3.5, "{a}");
        // The control-oriented plant audits the model's 4 m/s^2.
        let mut co = Plant::with_params(&start, Vec2::zeros(), &params());
        let mut audit = co.new_audit(&[]);
        co.step(&refs, &[], &mut audit, &mut |_, _| {})
            .expect("valid");
        assert!((audit.summary().max_abs_acceleration - 4.0).abs() < 1e-12);
        assert!(co.summary().is_none() && co.tethers().is_empty());
        let s = plant.summary().expect("tethered");
        assert_eq!(s.max_tension_per_tether.len(), 2);
    }

    #[test]
    fn summary_round_trips_through_json() {
        let mut a = Audit::new(Vec2::zeros(), &params());
        a.record_state(0.0, &[DroneState::at_rest(Vec2::new(1.0, 1.0))], &[]);
        let s = a.summary();
        let json = serde_json::to_string(&s).expect("serialisable");
        assert!(json.contains("\"min_inter_drone_distance\":null"), "{json}");
        assert!(json.contains("\"min_drone_clearance\":null"), "{json}");
        let back: SafetySummary = serde_json::from_str(&json).expect("parses");
        assert_eq!(back, s);
        let empty = Audit::new(Vec2::zeros(), &params()).summary();
        assert_eq!(empty.substeps, 0);
        assert_eq!(empty.max_tether_length, 0.0);
        assert!(serde_json::to_string(&empty).is_ok());
    }
}
