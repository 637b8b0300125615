//! The closed loop of one tick, in process: physics state -> LiDAR -> free space -> supervisor
//! (with the planner) -> MPC -> physics. The process graph runs the same stage functions in
//! separate processes; in lockstep both produce the same [`TickRecord`]s.
//!
//! The core reads no clock: the host passes a [`Clock`] and stage times are differences of
//! its readings (a test can pass a clock that always says 0).

use crate::Vec2;
use crate::freespace::{Estimator, PairPolygon};
use crate::geometry::{ConvexPolygon, Ellipse};
use crate::lidar::{GROUND_STATION_SENSOR, Lidar, Scan};
use crate::model::DroneState;
use crate::mpc::{Mpc, MpcOutcome, MpcStats, PathFollower};
use crate::offset::OffsetObserver;
use crate::planner::Planner;
use crate::plant::{Audit, Plant, PolygonAudit, PolygonCheck, SafetySummary, StateNoise, Substep};
use crate::scenario::Scenario;
use crate::supervisor::{
    Directive, Observation, Outcome, PhaseRecord, PlanRequest, Supervisor, SupervisorConfig,
};
use crate::tethered::PlantSummary;
use serde::{Deserialize, Serialize};

/// A monotonic clock in nanoseconds, supplied by the host.
pub trait Clock {
    /// Nanoseconds since an arbitrary origin.
    fn now_ns(&self) -> u64;
}

/// A clock that always reads 0 (deterministic tests).
pub struct NoClock;

impl Clock for NoClock {
    fn now_ns(&self) -> u64 {
        0
    }
}

/// Stage compute times of one tick, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    /// Every LiDAR scan of the tick.
    pub lidar: f64,
    /// Free-space estimation, every pair.
    pub freespace: f64,
    /// Supervisor, excluding the planner.
    pub supervisor: f64,
    /// Planner, when it was called this tick (else 0).
    pub planner: f64,
    /// MPC, every solve of the tick.
    pub mpc: f64,
    /// Physics over the tick.
    pub physics: f64,
    /// The whole tick.
    pub tick: f64,
}

/// One line of `ticks.jsonl` (design 3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TickRecord {
    /// Tick k.
    pub tick: u64,
    /// Simulated time at the start of the tick, s.
    pub t: f64,
    /// Supervisor phase.
    pub phase: crate::supervisor::Phase,
    /// Strategy of the phase (`None` on a tick without a directive); its name in the JSON.
    #[serde(with = "crate::strategy::by_name")]
    pub strategy: Option<crate::strategy::Strategy>,
    /// Drone positions at the start of the tick, leader first.
    pub positions: Vec<[f64; 2]>,
    /// Drone velocities at the start of the tick.
    pub velocities: Vec<[f64; 2]>,
    /// References applied over the tick (u(0|k)).
    pub references: Vec<[f64; 2]>,
    /// Goals x_g.
    pub goals: Vec<[f64; 2]>,
    /// Current C* (empty before the first plan).
    pub targets: Vec<[f64; 2]>,
    /// One vertex list per tether (the polygon D_j).
    pub polytopes: Vec<Vec<[f64; 2]>>,
    /// The free space's optimal LP ellipse of every tether (3.16-3.26), `[cx, cy, a, b,
    /// angle]` as [`crate::map::ellipse_row`] writes it, `null` where the LP had no solution
    /// or the method has none ([`PairPolygon::ellipse`]); one per polygon, empty when the
    /// tick has no polygons. Drawn by the figures; absent in records written before it.
    #[serde(default)]
    pub ellipses: Vec<Option<[f64; 5]>>,
    /// MPC branch.
    pub mpc: MpcOutcome,
    /// Predicted positions of the MPC plan, `[step][drone]`.
    pub predicted: Vec<Vec<[f64; 2]>>,
    /// Stage times, ms.
    pub times_ms: StageTimes,
    /// The mapped obstacles the planner was given on this tick (`on_unknown = "replan"`),
    /// `[cx, cy, a, b, angle]`; absent on other ticks.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub mapped: Vec<[f64; 5]>,
}

/// Percentiles of a series.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

impl Percentiles {
    /// The nearest-rank `q` quantile (0..=1) of a non-empty sample.
    pub fn rank(values: &[f64], q: f64) -> f64 {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        Self::rank_sorted(&v, q)
    }

    /// The nearest-rank `q` quantile (0..=1) of a non-empty sample sorted ascending.
    pub fn rank_sorted(v: &[f64], q: f64) -> f64 {
        v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
    }

    /// Of a sample (nearest-rank percentiles); zeros for an empty one.
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let rank = |q: f64| Self::rank_sorted(&v, q);
        Self {
            mean: v.iter().sum::<f64>() / v.len() as f64,
            p50: rank(0.5),
            p99: rank(0.99),
            max: v[v.len() - 1],
        }
    }
}

/// Timing section of the summary.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimingSummary {
    /// Whole tick.
    pub tick: Percentiles,
    /// MPC per tick.
    pub mpc: Percentiles,
    /// Free space per tick.
    pub freespace: Percentiles,
    /// LiDAR per tick (all sensors).
    pub lidar: Percentiles,
    /// Planner per call.
    pub planner: Percentiles,
    /// Supervisor per tick.
    pub supervisor: Percentiles,
    /// Physics per tick.
    pub physics: Percentiles,
}

/// A recorded fault: a stage of the process graph that failed (its role, held ticks), or, in
/// either host, an MPC that found no reference with S(k) for [`MPC_FALLBACK_FAULT_TICKS`] ticks
/// in a row ([`FallbackWatch`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FaultRecord {
    /// Role.
    pub role: String,
    /// Tick at which it was detected.
    pub detected_tick: u64,
    /// Tick at which it recovered.
    pub recovered_tick: Option<u64>,
    /// Ticks held.
    pub held_ticks: u64,
    /// What went wrong, in words (empty for a process fault: the role says it).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub cause: String,
    /// Messages claiming this role that the receive-side checks of the graph dropped (0 for
    /// every other fault); `detected_tick` and `recovered_tick` are then the physics' ticks
    /// of the first and the last.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub dropped: u64,
    /// The stages that dropped them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dropped_by: Vec<String>,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// Merges the dropped-message faults that name the same role and cause (one forged message is
/// dropped by every stage that reads its topic): one record each, with the most any stage
/// dropped, every stage that dropped them, and the first and last tick. Other faults are kept
/// as they are, in order.
pub fn merge_dropped(faults: Vec<FaultRecord>) -> Vec<FaultRecord> {
    let mut out: Vec<FaultRecord> = Vec::with_capacity(faults.len());
    for f in faults {
        if f.dropped == 0 {
            out.push(f);
            continue;
        }
        match out
            .iter_mut()
            .find(|g| g.dropped > 0 && g.role == f.role && g.cause == f.cause)
        {
            Some(g) => {
                g.dropped = g.dropped.max(f.dropped);
                g.detected_tick = g.detected_tick.min(f.detected_tick);
                g.recovered_tick = g.recovered_tick.max(f.recovered_tick);
                for by in f.dropped_by {
                    if !g.dropped_by.contains(&by) {
                        g.dropped_by.push(by);
                    }
                }
            }
            None => out.push(f),
        }
    }
    out
}

/// Ticks in a row without a reference from a program solved with S(k) (the MPC on its
/// fallback: the last feasible set, the tail, or hold) after which the MPC is in fault: 10 s
/// with table 4.2. A tail ends at rest within N ticks, so by then the chain has stopped and
/// waits for a feasible program, which is a state the user must hear of.
pub const MPC_FALLBACK_FAULT_TICKS: u64 = 20;

/// Watches the MPC's branch tick by tick and turns a fallback streak of
/// [`MPC_FALLBACK_FAULT_TICKS`] into a [`FaultRecord`] of role `mpc` (recovered at the next
/// solved tick). The same function runs in `stem sim` and in the process graph's recorder, on
/// the same branches, so both report the same faults.
#[derive(Clone, Debug, Default)]
pub struct FallbackWatch {
    start: Option<u64>,
    streak: u64,
    open: Option<FaultRecord>,
    faults: Vec<FaultRecord>,
}

impl FallbackWatch {
    /// The branch of tick `tick` (ticks in order). Returns the fault when it opens on this
    /// tick, for a host to announce.
    pub fn observe(&mut self, tick: u64, outcome: MpcOutcome) -> Option<&FaultRecord> {
        if outcome == MpcOutcome::Solved {
            if let Some(mut f) = self.open.take() {
                f.recovered_tick = Some(tick);
                f.held_ticks = self.streak;
                self.faults.push(f);
            }
            self.start = None;
            self.streak = 0;
            return None;
        }
        let start = *self.start.get_or_insert(tick);
        self.streak += 1;
        if let Some(f) = &mut self.open {
            f.held_ticks = self.streak;
            return None;
        }
        if self.streak < MPC_FALLBACK_FAULT_TICKS {
            return None;
        }
        self.open = Some(FaultRecord {
            role: "mpc".into(),
            detected_tick: tick,
            recovered_tick: None,
            held_ticks: self.streak,
            cause: format!(
                "no reference solved with S(k) for {MPC_FALLBACK_FAULT_TICKS} ticks in a row \
                 (from tick {start}): the FHOCP is infeasible or its polygons unsafe, and the \
                 chain brakes on the last plan's tail inside its last feasible polygons"
            ),
            ..Default::default()
        });
        self.open.as_ref()
    }

    /// The faults so far, the open one included (with `recovered_tick` empty).
    pub fn faults(&self) -> Vec<FaultRecord> {
        let mut out = self.faults.clone();
        out.extend(self.open.clone());
        out
    }
}

/// `summary.json` (design 3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Nd.
    pub drones: usize,
    /// Outcome.
    pub outcome: Outcome,
    /// Why, in words.
    pub message: String,
    /// Ticks run.
    pub ticks: u64,
    /// Phases, one per target attempted.
    pub phases: Vec<PhaseRecord>,
    /// Safety audit over every physics substep.
    pub safety: SafetySummary,
    /// Stage times.
    pub timing_ms: TimingSummary,
    /// MPC counters.
    pub mpc: MpcStats,
    /// Faults (process graph).
    pub faults: Vec<FaultRecord>,
    /// Ticks at which a stage of the process graph missed its deadline in a real-time mode,
    /// by role (`physics`: the reference came late and the plan's tail was applied; `mpc`: its
    /// inputs came late and it fell back; `freespace`: its scans came late). Empty in process
    /// and in lockstep.
    #[serde(default)]
    pub deadline_misses: std::collections::BTreeMap<String, u64>,
    /// Process graph with `--latency`: per-edge hop latencies (receive minus publish stamp),
    /// per-stage compute times and the end-to-end tick, percentiles in µs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency: Option<serde_json::Value>,
    /// The tethered plant's figures (tensions, slack, winches, masses); absent for the
    /// control-oriented plant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant: Option<PlantSummary>,
    /// The map of what the LiDARs have seen (`on_unknown = "replan"`); absent with `"stop"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<crate::map::MapSummary>,
}

/// The whole in-process stack.
pub struct Stack {
    scenario: Scenario,
    world: Vec<Ellipse>,
    plant: Plant,
    audit: Audit,
    polygon_audit: PolygonAudit,
    estimator: StateNoise,
    observer: OffsetObserver,
    lidar: Lidar,
    freespace: Box<dyn Estimator>,
    mpc: Box<dyn PathFollower>,
    supervisor: Supervisor,
    planner: Box<dyn Planner>,
    fallback_watch: FallbackWatch,
    last_directive: Option<Directive>,
    times: Vec<StageTimes>,
    planner_times: Vec<f64>,
    tick: u64,
    finished: Option<Outcome>,
    last_scans: (Vec<Scan>, Option<Scan>),
    last_pairs: Vec<PairPolygon>,
}

/// What the free space hands on for one tether on a tick (the graph's `polytopes` message
/// carries the same): the polygon `D_j`, the flags the MPC reads, the inset and the LP ellipse
/// (for the record). Serialised in
/// `run.mcap` (`/freespace`), from which a replay republishes it. The half-planes are not
/// kept: every polygon of the free space is [`ConvexPolygon::from_ccw`] of its vertices, so
/// [`PairOutput::polygon`] rebuilds them bit for bit (the replay test checks it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairOutput {
    /// Counter-clockwise vertices `[x, y]`.
    pub vertices: Vec<[f64; 2]>,
    /// No safe polygon exists ([`crate::freespace::PolygonFlags::blocked`]).
    pub blocked: bool,
    /// The clearance was reduced ([`crate::freespace::PolygonFlags::reduced`]).
    pub reduced: bool,
    /// The exact check failed ([`crate::freespace::PolygonFlags::reading_violation`]).
    pub reading_violation: bool,
    /// m, how much deeper than its edges the drones keep ([`PairPolygon::inset`]).
    pub inset: f64,
    /// The LP ellipse `[cx, cy, a, b, angle]` ([`TickRecord::ellipses`]); absent where there
    /// is none and in recordings made before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ellipse: Option<[f64; 5]>,
}

impl PairOutput {
    /// Of a polygon, its flags, its inset and its LP ellipse.
    pub fn of(
        polygon: &ConvexPolygon,
        flags: crate::freespace::PolygonFlags,
        inset: f64,
        ellipse: Option<[f64; 5]>,
    ) -> Self {
        Self {
            vertices: polygon.vertices.iter().map(|v| [v.x, v.y]).collect(),
            blocked: flags.blocked,
            reduced: flags.reduced,
            reading_violation: flags.reading_violation,
            inset,
            ellipse,
        }
    }

    /// The polygon: its vertices and the half-planes [`ConvexPolygon::from_ccw`] builds of
    /// them, as the free space built it.
    pub fn polygon(&self) -> ConvexPolygon {
        ConvexPolygon::from_ccw(
            self.vertices
                .iter()
                .map(|v| Vec2::new(v[0], v[1]))
                .collect(),
        )
    }
}

/// The record of tick `k` at time `t` (design 3.3): the true states, the directive, the
/// references, the polygons, the MPC's outcome and plan, and the stage times.
#[allow(clippy::too_many_arguments)] // the tick's parts, each from a different stage
fn tick_record(
    k: u64,
    t: f64,
    truth: &[DroneState],
    directive: &Directive,
    references: &[Vec2],
    polygons: &[ConvexPolygon],
    ellipses: Vec<Option<[f64; 5]>>,
    out: &crate::mpc::MpcOutput,
    times: StageTimes,
) -> TickRecord {
    let v2 = |v: &Vec2| [v.x, v.y];
    TickRecord {
        tick: k,
        t,
        phase: directive.phase,
        strategy: directive.strategy.clone(),
        positions: truth.iter().map(|s| v2(&s.p)).collect(),
        velocities: truth.iter().map(|s| v2(&s.v)).collect(),
        references: references.iter().map(v2).collect(),
        goals: directive.goals.iter().map(v2).collect(),
        targets: directive
            .targets
            .as_deref()
            .unwrap_or(&[])
            .iter()
            .map(v2)
            .collect(),
        polytopes: polygons
            .iter()
            .map(|p| p.vertices.iter().map(v2).collect())
            .collect(),
        ellipses,
        mpc: out.outcome,
        predicted: out
            .plan
            .states
            .iter()
            .map(|st| st.iter().map(|s| [s[0], s[1]]).collect())
            .collect(),
        times_ms: times,
        mapped: directive.mapped.clone(),
    }
}

impl Stack {
    /// A stack for a validated scenario, nothing run yet.
    pub fn new(scenario: &Scenario) -> Self {
        let world = scenario.all_obstacles();
        let plant = Plant::new(scenario);
        let audit = plant.new_audit(&world);
        Self {
            world,
            audit,
            polygon_audit: PolygonAudit::default(),
            plant,
            estimator: StateNoise::new(&scenario.plant),
            observer: OffsetObserver::new(&scenario.params, scenario.nd()),
            lidar: Lidar::new(&scenario.lidar),
            freespace: crate::freespace::estimator(scenario),
            mpc: crate::mpc::path_follower(scenario),
            supervisor: Supervisor::new(SupervisorConfig::from_scenario(scenario)),
            planner: crate::planner::for_scenario(scenario),
            fallback_watch: FallbackWatch::default(),
            scenario: scenario.clone(),
            last_directive: None,
            times: Vec::new(),
            planner_times: Vec::new(),
            tick: 0,
            finished: None,
            last_scans: (Vec::new(), None),
            last_pairs: Vec::new(),
        }
    }

    /// The outcome once the mission has ended.
    pub fn finished(&self) -> Option<Outcome> {
        self.finished
    }

    /// The path follower (its counters).
    pub fn mpc(&self) -> &dyn PathFollower {
        &*self.mpc
    }

    /// The thesis's MPC, when `[mpc] method` is it (its solver work, for the benches).
    pub fn thesis_mpc(&self) -> Option<&Mpc> {
        self.mpc.as_any().downcast_ref::<Mpc>()
    }

    /// The phases completed so far (one per leader target), oldest first.
    pub fn phases(&self) -> &[PhaseRecord] {
        self.supervisor.phases()
    }

    /// Ticks run so far.
    pub fn ticks(&self) -> u64 {
        self.tick
    }

    /// The true world.
    pub fn world(&self) -> &[Ellipse] {
        &self.world
    }

    /// Current drone states (the truth).
    pub fn states(&self) -> &[DroneState] {
        self.plant.states()
    }

    /// The plant.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Every scan of the current state: drones (leader first) and, if configured, the GS.
    pub fn scans(&self) -> (Vec<Scan>, Option<Scan>) {
        scan_all(
            &self.lidar,
            &self.scenario,
            self.plant.states(),
            &self.world,
            self.tick,
        )
    }

    /// The scans of the last tick run, as the stack used them (cast from the true positions,
    /// readings placed at the estimated ones): drones (leader first) and, if configured, the
    /// GS. Empty before the first tick.
    pub fn last_scans(&self) -> (&[Scan], Option<&Scan>) {
        (&self.last_scans.0, self.last_scans.1.as_ref())
    }

    /// What the free space handed on in the last tick run, one entry per tether.
    pub fn last_free_space(&self) -> Vec<PairOutput> {
        self.last_pairs
            .iter()
            .map(|p| {
                let inset = p.inset(self.freespace.params());
                let ellipse = p.ellipse.as_ref().map(crate::map::ellipse_row);
                PairOutput::of(&p.polygon, p.flags, inset, ellipse)
            })
            .collect()
    }

    /// Runs one tick. `on_substep(t, states)` sees every physics substep.
    pub fn tick(
        &mut self,
        clock: &dyn Clock,
        on_substep: &mut dyn FnMut(f64, &[DroneState]),
    ) -> TickRecord {
        self.tick_observed(clock, &mut |s: &Substep<'_>| on_substep(s.t, s.states))
    }

    /// [`Stack::tick`] reporting every physics substep with the tethers and masses of the
    /// tethered plant ([`Plant::step_observed`]).
    ///
    /// The stack (free space, supervisor, MPC) sees the state estimate of `[plant]`
    /// (`state_noise_std`, `velocity_noise_std`); the LiDARs cast from the true positions and
    /// their readings are placed at the estimated ones; the plant and the audit use the truth.
    /// The record's `positions` and `velocities` are the truth.
    pub fn tick_observed(
        &mut self,
        clock: &dyn Clock,
        on_substep: &mut dyn FnMut(&Substep<'_>),
    ) -> TickRecord {
        let k = self.tick;
        let truth: Vec<DroneState> = self.plant.states().to_vec();
        // The first problem is offline (3.3): solved from the initial configuration before
        // tick 0, outside the tick's time.
        let initial: Vec<Vec2> = truth.iter().map(|s| s.p).collect();
        if let Some(q) = self.supervisor.offline_request(&initial) {
            let a = clock.now_ns();
            let ans = self.planner.answer(&q);
            self.planner_times
                .push(clock.now_ns().saturating_sub(a) as f64 * 1e-6);
            self.supervisor.set_offline(ans);
        }
        let t_start = clock.now_ns();
        let states: Vec<DroneState> = self.estimator.observe(&truth, k);
        let positions: Vec<Vec2> = states.iter().map(|s| s.p).collect();
        self.observer.observe(&states);

        let t0 = clock.now_ns();
        let (drone_scans, gs_scan) =
            scan_all_estimated(&self.lidar, &self.scenario, &truth, &states, &self.world, k);
        let t1 = clock.now_ns();

        let shrink = shrink_flags(
            &positions,
            self.last_directive
                .as_ref()
                .and_then(|d| d.targets.as_deref()),
            self.scenario.params.shrink_distance,
        );
        let pairs = self.freespace.compute(
            &positions,
            self.scenario.ground_station,
            &drone_scans,
            gs_scan.as_ref(),
            &shrink,
        );
        let polygons: Vec<_> = pairs
            .iter()
            .map(|p: &PairPolygon| p.polygon.clone())
            .collect();
        let all_safe = pairs.iter().all(|p| p.flags.is_safe());
        let insets: Vec<f64> = pairs
            .iter()
            .map(|p| p.inset(self.freespace.params()))
            .collect();
        let t2 = clock.now_ns();
        // The audit's check of the polygons against the true world (not part of the tick's
        // time: the estimator never sees the truth).
        self.polygon_audit
            .record(k, &polygon_checks(&pairs), &self.world);

        let hits = collect_hits(&drone_scans, gs_scan.as_ref());
        let ellipses = ellipse_rows(&pairs);
        self.last_scans = (drone_scans, gs_scan);
        self.last_pairs = pairs;
        let obs = Observation {
            tick: k,
            states: &states,
            hits: &hits,
        };
        let mut planner_ns = 0u64;
        let planner = &*self.planner;
        let mut ask = |q: &PlanRequest| {
            let a = clock.now_ns();
            let ans = planner.answer(q);
            planner_ns += clock.now_ns().saturating_sub(a);
            ans
        };
        let directive = self.supervisor.step(&obs, &mut ask);
        let t3 = clock.now_ns();
        if planner_ns > 0 || directive.phase == crate::supervisor::Phase::Planning {
            self.planner_times.push(planner_ns as f64 * 1e-6);
        }

        let out = self.mpc.step_checked(
            &crate::mpc::MpcInput {
                states: &states,
                goals: &directive.goals,
                polygons: &polygons,
                insets: &insets,
            },
            all_safe,
        );
        let t4 = clock.now_ns();
        self.fallback_watch.observe(k, out.outcome);

        let references = out.references.clone();
        // The physics comes before the next tick's free space: its helper threads wake meanwhile
        // (no result changes; woken before the MPC instead, their spin slowed the MPC).
        self.freespace.prepare();
        if directive.outcome.is_none() {
            // The disturbance observer's correction (exactly none without model mismatch).
            let applied = self.observer.apply(&states, &references);
            // The references are finite and one per drone by construction; a refusal would be a
            // bug, and then the plant holds (nothing integrated) and the run is aborted.
            if self
                .plant
                .step_observed(&applied, &self.world, &mut self.audit, on_substep)
                .is_err()
            {
                self.supervisor.stop(Outcome::Aborted, k);
                self.finished = Some(Outcome::Aborted);
            }
        } else {
            self.finished = directive.outcome;
        }
        let t5 = clock.now_ns();
        let ms = |a: u64, b: u64| b.saturating_sub(a) as f64 * 1e-6;
        let times = StageTimes {
            lidar: ms(t0, t1),
            freespace: ms(t1, t2),
            supervisor: ms(t2, t3) - planner_ns as f64 * 1e-6,
            planner: planner_ns as f64 * 1e-6,
            mpc: ms(t3, t4),
            physics: ms(t4, t5),
            tick: ms(t_start, t5),
        };
        self.times.push(times);
        let record = tick_record(
            k,
            k as f64 * self.scenario.params.ts,
            &truth,
            &directive,
            &references,
            &polygons,
            ellipses,
            &out,
            times,
        );
        self.last_directive = Some(directive);
        if self.finished.is_none() {
            self.tick += 1;
        } else {
            self.tick = k + 1;
        }
        record
    }

    /// Ends the run from outside (e.g. a tick limit imposed by the host).
    pub fn abort(&mut self, outcome: Outcome) {
        self.supervisor.stop(outcome, self.tick);
        self.finished = Some(outcome);
    }

    /// The summary so far.
    pub fn summary(&self) -> Summary {
        let outcome = self.finished.unwrap_or(Outcome::Aborted);
        let phases = self.supervisor.phases().to_vec();
        Summary {
            scenario: self.scenario.name.clone(),
            drones: self.scenario.nd(),
            outcome,
            message: summary_message(outcome, self.scenario.targets.len(), &phases),
            ticks: self.tick,
            phases,
            safety: SafetySummary {
                polygon_violations: self.polygon_audit.summary(),
                ..self.audit.summary()
            },
            timing_ms: timing_summary(&self.times, &self.planner_times),
            mpc: self.mpc.stats(),
            faults: self.fallback_watch.faults(),
            deadline_misses: Default::default(),
            latency: None,
            plant: self.plant.summary(),
            map: self.supervisor.map_summary(),
        }
    }
}

/// The LP ellipse of every pair as [`TickRecord::ellipses`] records it.
pub fn ellipse_rows(pairs: &[PairPolygon]) -> Vec<Option<[f64; 5]>> {
    pairs
        .iter()
        .map(|p| p.ellipse.as_ref().map(crate::map::ellipse_row))
        .collect()
}

/// What the audit checks of each pair's polygon ([`PolygonAudit::record`]).
pub fn polygon_checks(pairs: &[PairPolygon]) -> Vec<PolygonCheck<'_>> {
    pairs
        .iter()
        .map(|p| PolygonCheck {
            vertices: &p.polygon.vertices,
            safe: p.flags.is_safe(),
            reduced: p.flags.reduced,
            reading_violation: p.flags.reading_violation,
        })
        .collect()
}

/// The summary's message: why the run ended, in words.
pub fn summary_message(outcome: Outcome, targets: usize, phases: &[PhaseRecord]) -> String {
    // The mission went on past a target it gave up (`on_unreachable = "next"`): every target
    // that ended unreached, with why.
    let unreached: Vec<&PhaseRecord> = phases
        .iter()
        .filter(|p| p.outcome.is_some_and(|o| o != Outcome::Completed))
        .collect();
    let last = phases.last().map_or(0, |p| p.target_index);
    let went_on = unreached.iter().any(|u| u.target_index < last);
    if outcome != Outcome::Completed && went_on {
        let reached = phases.iter().filter(|p| p.reached).count();
        let why: Vec<String> = unreached
            .iter()
            .map(|p| {
                let note = if p.note.is_empty() {
                    p.outcome.map_or("", |o| o.name()).to_string()
                } else {
                    p.note.clone()
                };
                format!("target {}: {note}", p.target_index + 1)
            })
            .collect();
        return format!("{reached} of {targets} targets reached; {}", why.join("; "));
    }
    match outcome {
        Outcome::Completed => format!("all {targets} targets reached"),
        _ => phases
            .last()
            .map(|p| p.note.clone())
            .filter(|n| !n.is_empty())
            .unwrap_or_else(|| outcome.name().into()),
    }
}

/// Percentiles of every stage over a run's ticks; `planner` holds one time per planner call.
pub fn timing_summary(times: &[StageTimes], planner: &[f64]) -> TimingSummary {
    let col = |f: fn(&StageTimes) -> f64| -> Vec<f64> { times.iter().map(f).collect() };
    TimingSummary {
        tick: Percentiles::of(&col(|t| t.tick)),
        mpc: Percentiles::of(&col(|t| t.mpc)),
        freespace: Percentiles::of(&col(|t| t.freespace)),
        lidar: Percentiles::of(&col(|t| t.lidar)),
        planner: Percentiles::of(planner),
        supervisor: Percentiles::of(&col(|t| t.supervisor)),
        physics: Percentiles::of(&col(|t| t.physics)),
    }
}

/// Scans of every drone (sensor i for drone i) and of the GS (sensor 0) when it has a LiDAR.
pub fn scan_all(
    lidar: &Lidar,
    scenario: &Scenario,
    states: &[DroneState],
    world: &[Ellipse],
    tick: u64,
) -> (Vec<Scan>, Option<Scan>) {
    scan_all_estimated(lidar, scenario, states, states, world, tick)
}

/// [`scan_all`] with a state estimate: drone `i`'s beams are cast from its true position
/// `truth[i]`, and the scan is placed at its estimated position `estimate[i]` (the stack turns
/// the ranges into points from where it believes the drone is). The GS position is exact.
pub fn scan_all_estimated(
    lidar: &Lidar,
    scenario: &Scenario,
    truth: &[DroneState],
    estimate: &[DroneState],
    world: &[Ellipse],
    tick: u64,
) -> (Vec<Scan>, Option<Scan>) {
    let drones = truth
        .iter()
        .zip(estimate)
        .enumerate()
        .map(|(i, (s, e))| {
            let mut scan = lidar.scan(s.p, world, tick, i + 1);
            scan.origin = e.p;
            scan
        })
        .collect();
    let gs = scenario
        .lidar
        .ground_station
        .then(|| lidar.scan(scenario.ground_station, world, tick, GROUND_STATION_SENSOR));
    (drones, gs)
}

/// Every reading that hit something (L_n of 3.38).
pub fn collect_hits(drones: &[Scan], gs: Option<&Scan>) -> Vec<Vec2> {
    drones
        .iter()
        .chain(gs)
        .flat_map(|s| {
            (0..s.len())
                .filter(|&i| !s.is_max(i))
                .map(move |i| s.point(i))
        })
        .collect()
}

/// The shrink rule of 3.3: the `d_emergency` shrink of pair j applies while either drone of the
/// pair is farther than `distance` from its target (always before the first plan).
pub fn shrink_flags(positions: &[Vec2], targets: Option<&[Vec2]>, distance: f64) -> Vec<bool> {
    let nd = positions.len();
    (0..nd)
        .map(|j| match targets {
            None => true,
            Some(t) => {
                let far = |i: usize| (positions[i] - t[i]).norm() > distance;
                far(j) || (j + 1 < nd && far(j + 1))
            }
        })
        .collect()
}

pub use crate::planner::{
    MAPPED_ID_BASE, PLANNER_TETHER_MARGIN, answer, planner_config, with_mapped,
};

#[cfg(test)]
mod tests {
    use super::*;

    /// A tick's record crosses `ticks.jsonl` whole, its LP ellipses included (one per tether,
    /// the estimator's); a record written before the field loads with none.
    #[test]
    fn a_record_with_its_ellipses_round_trips_and_an_older_one_loads() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../launch/scenarios/thesis-known.toml"
        );
        let scenario = Scenario::load(std::path::Path::new(path)).expect("thesis-known");
        let mut stack = Stack::new(&scenario);
        for _ in 0..3 {
            let rec = stack.tick(&NoClock, &mut |_, _| {});
            assert_eq!(rec.ellipses, ellipse_rows(&stack.last_pairs));
            assert_eq!(rec.ellipses.len(), scenario.nd());
            assert!(rec.ellipses.iter().all(Option::is_some));
            let line = serde_json::to_string(&rec).expect("serialises");
            let back: TickRecord = serde_json::from_str(&line).expect("parses");
            assert_eq!(back, rec);
            let mut old: serde_json::Value = serde_json::from_str(&line).expect("JSON");
            old.as_object_mut().expect("object").remove("ellipses");
            let old: TickRecord = serde_json::from_value(old).expect("an older record loads");
            assert!(old.ellipses.is_empty());
            assert_eq!(
                old,
                TickRecord {
                    ellipses: Vec::new(),
                    ..rec
                }
            );
        }
    }

    /// One forged message dropped by two stages is one fault naming both; other faults stay as
    /// they are, in order.
    #[test]
    fn dropped_messages_merge_per_role_and_cause() {
        let dropped = |by: &str, n, first, last| FaultRecord {
            role: "mpc".into(),
            detected_tick: first,
            recovered_tick: Some(last),
            cause: "on `reference` (nd 4, expected 3)".into(),
            dropped: n,
            dropped_by: vec![by.into()],
            ..Default::default()
        };
        let process = FaultRecord {
            role: "mpc".into(),
            detected_tick: 7,
            ..Default::default()
        };
        let other = FaultRecord {
            cause: "on `reference` (a second publisher)".into(),
            ..dropped("physics", 1, 3, 3)
        };
        let merged = merge_dropped(vec![
            dropped("physics", 3, 20, 22),
            process.clone(),
            dropped("recorder", 2, 19, 24),
            other.clone(),
            dropped("physics", 1, 30, 30),
        ]);
        assert_eq!(merged.len(), 3);
        assert_eq!(merged[0].dropped, 3);
        assert_eq!(merged[0].dropped_by, vec!["physics", "recorder"]);
        assert_eq!(
            (merged[0].detected_tick, merged[0].recovered_tick),
            (19, Some(30))
        );
        assert_eq!(merged[1], process);
        assert_eq!(merged[2], other);
    }
}
