//! `stem-physics`: the plant and the scheduler of the graph.
//!
//! Owns the true world and the [`stem_core::plant::Plant`] of `stem sim`: at tick k it
//! publishes `state`, waits for the `reference` and `directive` of tick k, integrates the
//! closed loop over the tick at every substep while the [`stem_core::plant::Audit`] checks
//! every substep against every obstacle by exact geometry, and publishes the substeps on
//! `physics`. Pacing (`--rate`): in lockstep the next tick starts as soon as the references
//! of this one are in; in a real-time mode every `Ts / N` of wall time, and a reference that is
//! not in by the end of the period is replaced by the next step of the last plan received (the
//! tail fallback of 3.4.4, which ends at rest inside its polygons) and counted.
//!
//! Before tick 0 it waits until every topic of the graph has its publishers and subscribers,
//! so no stage misses a message. At the end it publishes a `state` with the done flag and its
//! safety summary on `report`.

use clap::Parser;
use std::collections::BTreeSet;
use std::time::{Duration, Instant};
use stem_core::Vec2;
use stem_core::geometry::Ellipse;
use stem_core::model::DroneState;
use stem_core::mpc::{Mpc, MpcConfig, Prediction};
use stem_core::offset::OffsetObserver;
use stem_core::plant::{Audit, Plant, StateNoise, Substep};
use stem_core::sim::FaultRecord;
use stem_msgs::{
    DirectiveMsg, FLAG_ABORTED, FLAG_DONE, FLAG_HELD, MAX_SUBSTEPS, PhysicsMsg, PolytopesMsg,
    ReferenceMsg, ReportMsg, ScanMsg, StateMsg, TickMsg, topic,
};
use stem_runtime::{
    Bus, In, Latency, Out, POLL, Result, RuntimeError, StageArgs, Waiter, Wake, now_ns, wait,
    waitset,
};

/// One substep, owned: end time, `[px, py, vx, vy]` of every drone, tethers
/// `[unwound, span, tension, slack, winch_rate, winch_torque]`, masses.
struct OwnedSubstep {
    t: f64,
    states: Vec<[f64; 4]>,
    tethers: Vec<[f64; 6]>,
    masses: Vec<f64>,
}

fn owned(sub: &Substep<'_>) -> OwnedSubstep {
    OwnedSubstep {
        t: sub.t,
        states: sub
            .states
            .iter()
            .map(|s| [s.p.x, s.p.y, s.v.x, s.v.y])
            .collect(),
        tethers: sub
            .tethers
            .iter()
            .map(|x| {
                [
                    x.unwound,
                    x.span,
                    x.tension,
                    f64::from(u8::from(x.slack)),
                    x.winch_rate,
                    x.winch_torque,
                ]
            })
            .collect(),
        masses: sub.masses.to_vec(),
    }
}

/// Writes substeps into a physics message.
fn put_substeps(m: &mut PhysicsMsg, nd: usize, subs: &[OwnedSubstep]) {
    m.nd = nd as u32;
    m.substeps = subs.len() as u32;
    m.tether_count = subs.first().map_or(0, |s| s.tethers.len()) as u32;
    for (k, sub) in subs.iter().enumerate().take(MAX_SUBSTEPS) {
        m.times[k] = sub.t;
        for (i, x) in sub.states.iter().enumerate().take(stem_msgs::MAX_DRONES) {
            m.states[k][i] = *x;
        }
        for (i, x) in sub.tethers.iter().enumerate().take(stem_msgs::MAX_DRONES) {
            m.tethers[k][i] = *x;
        }
        for (i, x) in sub.masses.iter().enumerate().take(stem_msgs::MAX_DRONES) {
            m.masses[k][i] = *x;
        }
    }
}

/// Physics stage (plant and scheduler) of the STEM process graph.
#[derive(Parser, Debug)]
#[command(name = "stem-physics", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
    /// Seconds to wait for every stage to connect before tick 0.
    #[arg(long, default_value_t = 60.0)]
    ready_timeout: f64,
    /// Watchdog, s. Lockstep: a tick whose reference has not come after this long, with no
    /// stage known dead, is held (the tail of the last plan is applied) and counted as a fault
    /// of the stage it waits on. Real time: ticks are held at their deadlines; no reference
    /// for this long is a fault of the stage the held tick waits on.
    #[arg(long, default_value_t = 5.0)]
    watchdog: f64,
    /// Lockstep, while a stage is known dead: how long each tick waits for it before it is
    /// held, ms.
    #[arg(long, default_value_t = 200)]
    hold_wait_ms: u64,
}

/// The faults seen so far (design 3.3 `faults`).
#[derive(Default)]
struct Faults {
    list: Vec<FaultRecord>,
}

impl Faults {
    fn active(&self) -> bool {
        self.list.iter().any(|f| f.recovered_tick.is_none())
    }

    fn open(&mut self, role: &str, tick: u64) {
        self.open_with(role, tick, String::new());
    }

    fn open_with(&mut self, role: &str, tick: u64, cause: String) {
        if !self
            .list
            .iter()
            .any(|f| f.role == role && f.recovered_tick.is_none())
        {
            if cause.is_empty() {
                eprintln!("physics: {role} is missing at tick {tick}; the chain holds");
            } else {
                eprintln!("physics: {role} at tick {tick}: {cause}");
            }
            self.list.push(FaultRecord {
                role: role.to_string(),
                detected_tick: tick,
                recovered_tick: None,
                held_ticks: 0,
                cause,
                ..Default::default()
            });
        }
    }

    /// One more held tick for the open faults `which` selects.
    fn held_where(&mut self, which: impl Fn(&str) -> bool) {
        for f in self
            .list
            .iter_mut()
            .filter(|f| f.recovered_tick.is_none() && which(&f.role))
        {
            f.held_ticks += 1;
        }
    }

    fn held(&mut self) {
        self.held_where(|_| true);
    }

    /// Closes the open faults `which` selects.
    fn recovered_where(&mut self, tick: u64, which: impl Fn(&str) -> bool) {
        for f in self
            .list
            .iter_mut()
            .filter(|f| f.recovered_tick.is_none() && which(&f.role))
        {
            eprintln!("physics: {} is back at tick {tick}", f.role);
            f.recovered_tick = Some(tick);
        }
    }
}

/// The newest tick each stage upstream of the MPC has published (the physics reads only the
/// headers, in place in shared memory), to name the stage a held tick waits on: the first in
/// the order the tick flows (the LiDARs, the free space, the supervisor, the MPC) that has not
/// published it.
struct Upstream {
    scans: Vec<(String, stem_runtime::In<ScanMsg>)>,
    polytopes: stem_runtime::In<PolytopesMsg>,
    /// Per role: the newest tick, and when it came.
    seen: std::collections::BTreeMap<String, (u64, Instant)>,
    /// When the loop started (for a stage that never published).
    start: Instant,
}

impl Upstream {
    fn new(bus: &Bus, sensors: &[usize]) -> Result<Self> {
        let scans = sensors
            .iter()
            .map(|&s| {
                Ok((
                    topic::lidar_role(s),
                    bus.subscriber::<ScanMsg>(&topic::scan(s))?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            scans,
            polytopes: bus.subscriber::<PolytopesMsg>(topic::POLYTOPES)?,
            seen: Default::default(),
            start: Instant::now(),
        })
    }

    /// The roles it watches, in the order a tick flows through them.
    fn roles(&self) -> impl Iterator<Item = &str> {
        self.scans
            .iter()
            .map(|(r, _)| r.as_str())
            .chain(std::iter::once("freespace"))
    }

    /// Whether `role` (watched here) has not published tick `tick` yet.
    fn behind(&self, role: &str, tick: u64) -> bool {
        self.seen.get(role).is_none_or(|&(k, _)| k < tick)
    }

    /// Whether `role` is watched here.
    fn watches(&self, role: &str) -> bool {
        self.roles().any(|r| r == role)
    }

    /// The watched roles that have published nothing new for `watchdog` s and are behind
    /// `tick`, with their newest tick.
    fn stale(&self, tick: u64, watchdog: f64) -> Vec<(String, Option<u64>)> {
        self.roles()
            .filter(|r| self.behind(r, tick))
            .filter_map(|r| {
                let (k, at) = self
                    .seen
                    .get(r)
                    .map_or((None, self.start), |&(k, at)| (Some(k), at));
                (at.elapsed().as_secs_f64() >= watchdog).then(|| (r.to_string(), k))
            })
            .collect()
    }

    fn poll(&mut self) -> Result<()> {
        let Self {
            scans,
            polytopes,
            seen,
            ..
        } = self;
        let mut bump = |role: &str, tick: u64| {
            let e = seen
                .entry(role.to_string())
                .or_insert((tick, Instant::now()));
            if tick > e.0 {
                *e = (tick, Instant::now());
            }
        };
        for (role, s) in scans.iter() {
            s.drain(|m, _| bump(role, m.header.tick))?;
        }
        polytopes.drain(|m, _| bump("freespace", m.header.tick))?;
        Ok(())
    }

    /// The stage tick `tick` waits on, given whether its directive is in.
    fn culprit(&self, tick: u64, have_directive: bool) -> String {
        if let Some(r) = self.roles().find(|r| self.behind(r, tick)) {
            r.to_string()
        } else if !have_directive {
            "supervisor".into()
        } else {
            "mpc".into()
        }
    }
}

/// What is still missing before tick 0, in words (empty when the graph is complete).
fn missing(bus: &Bus, sensors: &[usize]) -> Result<Vec<String>> {
    let mut out = Vec::new();
    let mut need = |name: &str, (p, s): (usize, usize), np: usize, ns: usize| {
        if p < np || s < ns {
            out.push(format!(
                "{name}: {p} publishers (need {np}), {s} subscribers (need {ns})"
            ));
        }
    };
    for &s in sensors {
        let t = topic::scan(s);
        let name = format!("{t} (from {})", topic::lidar_role(s));
        need(&name, bus.topic_counts::<ScanMsg>(&t)?, 1, 3);
    }
    // One publisher each; the subscribers: every stage of the state, two of the polytopes
    // (MPC, recorder), three of the directive (free space, MPC, recorder).
    let topics = [
        (
            topic::STATE,
            bus.topic_counts::<StateMsg>(topic::STATE)?,
            sensors.len() + 4,
        ),
        (
            topic::POLYTOPES,
            bus.topic_counts::<PolytopesMsg>(topic::POLYTOPES)?,
            2,
        ),
        (
            topic::DIRECTIVE,
            bus.topic_counts::<DirectiveMsg>(topic::DIRECTIVE)?,
            3,
        ),
        (
            topic::REFERENCE,
            bus.topic_counts::<ReferenceMsg>(topic::REFERENCE)?,
            1,
        ),
        (
            topic::PHYSICS,
            bus.topic_counts::<PhysicsMsg>(topic::PHYSICS)?,
            1,
        ),
    ];
    for (name, counts, ns) in topics {
        need(name, counts, 1, ns);
    }
    let servers = bus.plan_servers()?;
    if servers < 1 {
        out.push("plan: no planner server".into());
    }
    Ok(out)
}

/// The role of this stage on the bus.
const ROLE: &str = "physics";

/// The claim on the run's name, when this process has to make it: `stem launch` holds the
/// claim for its children; a graph started by hand (launch/graph.sh) claims it here.
fn claim_run(cli: &Cli) -> Result<Option<stem_runtime::RunLock>> {
    if std::env::var(stem_runtime::RUN_LOCK_ENV).ok().as_deref() == Some(&cli.stage.run) {
        Ok(None)
    } else {
        Ok(Some(
            stem_runtime::lock_run(&cli.stage.run).map_err(RuntimeError::Input)?,
        ))
    }
}

/// The physics' own ports on the bus.
struct Ports {
    /// The clock every stage judges a message's tick by, sent just before each state.
    clock: Out<TickMsg>,
    /// The (estimated) state of every drone, once a tick.
    state: Out<StateMsg>,
    /// The substeps integrated over each tick.
    physics: Out<PhysicsMsg>,
    /// The end-of-run report.
    report: Out<ReportMsg>,
    /// The MPC's references (and plan) of each tick.
    reference: In<ReferenceMsg>,
    /// The supervisor's directive of each tick.
    directive: In<DirectiveMsg>,
}

impl Ports {
    /// Opens the ports, publishers first.
    fn open(bus: &Bus) -> Result<Self> {
        Ok(Self {
            clock: bus.publisher::<TickMsg>(topic::TICK)?,
            state: bus.publisher::<StateMsg>(topic::STATE)?,
            physics: bus.publisher::<PhysicsMsg>(topic::PHYSICS)?,
            report: bus.publisher::<ReportMsg>(topic::REPORT)?,
            reference: bus.subscriber::<ReferenceMsg>(topic::REFERENCE)?,
            directive: bus.subscriber::<DirectiveMsg>(topic::DIRECTIVE)?,
        })
    }
}

/// Waits until every topic of the graph has its publishers and subscribers (an error after
/// `--ready-timeout`); `false` when termination is asked for meanwhile.
fn wait_for_graph(cli: &Cli, bus: &Bus, sensors: &[usize]) -> Result<bool> {
    let started = Instant::now();
    loop {
        let m = missing(bus, sensors)?;
        if m.is_empty() {
            return Ok(true);
        }
        if bus.termination_requested() {
            return Ok(false);
        }
        if started.elapsed().as_secs_f64() > cli.ready_timeout {
            return Err(RuntimeError::Failed(format!(
                "the graph did not come up within {} s: {}{}",
                cli.ready_timeout,
                m.join("; "),
                never_joined(&cli.stage.run, sensors)
            )));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The roles that never joined run `run` (no node of this run under their name), as the tail
/// of the readiness error (empty when every role did): a replacement that never opened the
/// bus, or opened it under another run or prefix.
fn never_joined(run: &str, sensors: &[usize]) -> String {
    // Every domain of this machine: the hosts of a multi-host graph run here too (a role on
    // another computer is not seen, and the message says so).
    let mut domains: Vec<Option<String>> = vec![None];
    domains.extend(stem_runtime::domains().into_iter().map(Some));
    let alive: Vec<String> = domains
        .iter()
        .flat_map(|d| stem_runtime::nodes_in(d.as_deref()).unwrap_or_default())
        .filter(|n| n.run == run && n.state == "alive")
        .map(|n| n.role)
        .collect();
    let mut roles: Vec<String> = sensors.iter().map(|&s| topic::lidar_role(s)).collect();
    roles.extend(["freespace", "planner", "supervisor", "mpc"].map(String::from));
    let absent: Vec<String> = roles.into_iter().filter(|r| !alive.contains(r)).collect();
    if absent.is_empty() {
        String::new()
    } else {
        format!(
            " (roles that never joined run `{run}`{}: {})",
            if stem_runtime::domain().ok().flatten().is_some() {
                " on this machine"
            } else {
                ""
            },
            absent.join(", ")
        )
    }
}

/// The end-to-end tick times of the report: state k published to the reference of tick k
/// received.
struct TickTimes {
    /// Every tick's, ns.
    all_ns: Vec<u64>,
    /// The same, of the ticks in which the supervisor did not call the planner.
    control_ns: Vec<u64>,
    /// The ticks in which the supervisor called the planner.
    planned: BTreeSet<u64>,
    /// When the first state was published, ns: with `loop_end`, the wall time of the ticks
    /// flown (the graph's steady pace, start-up and shut-down left out).
    loop_start: u64,
    /// When the last reference was received, ns.
    loop_end: u64,
}

impl TickTimes {
    /// Starts the clock.
    fn start() -> Self {
        let loop_start = now_ns();
        Self {
            all_ns: Vec::new(),
            control_ns: Vec::new(),
            planned: BTreeSet::new(),
            loop_start,
            loop_end: loop_start,
        }
    }

    /// The reference of tick `tick`, published after the state stamped `state_stamp`, was
    /// received at `recv`.
    fn reference_in(&mut self, tick: u64, state_stamp: u64, recv: u64) {
        self.all_ns.push(recv.saturating_sub(state_stamp));
        if !self.planned.contains(&tick) {
            self.control_ns.push(recv.saturating_sub(state_stamp));
        }
        self.loop_end = recv;
    }

    /// The report's `tick` entry: percentiles, span and pace, and the percentiles of the
    /// ticks without planning.
    fn to_json(&self) -> serde_json::Value {
        let mut tick_json = stem_runtime::percentiles_us(&self.all_ns);
        let span = self.loop_end.saturating_sub(self.loop_start) as f64 * 1e-9;
        if let Some(o) = tick_json.as_object_mut() {
            o.insert("span_s".into(), serde_json::json!(span));
            let rate = if span > 0.0 {
                self.all_ns.len() as f64 / span
            } else {
                0.0
            };
            o.insert("ticks_per_s".into(), serde_json::json!(rate));
            o.insert(
                "without_planning".into(),
                stem_runtime::percentiles_us(&self.control_ns),
            );
        }
        tick_json
    }
}

/// What came in for a tick before it was applied or held.
#[derive(Default)]
struct Inputs {
    /// The MPC's references and plan of the tick.
    refs: Option<(Vec<Vec2>, Prediction)>,
    /// The mission's outcome, once the directive says it has ended.
    outcome: Option<stem_core::supervisor::Outcome>,
    /// The supervisor's directive of the tick is in.
    have_directive: bool,
}

/// How a tick of the loop ended.
enum Flow {
    /// On to the next tick.
    Next,
    /// The mission has ended (or the plant aborted): the end report follows.
    End,
    /// SIGTERM or SIGINT: leave at once, with no end report.
    Stopped,
}

/// The tick loop: the plant and its audit, the vehicle side of the stack, the hold on the last
/// plan, the faults, and what the end report counts.
struct Scheduler<'a> {
    /// The command line.
    cli: &'a Cli,
    /// The bus of the run.
    bus: &'a Bus,
    /// The physics' ports.
    ports: &'a Ports,
    /// The wait set the references (and in real time the directives) wake.
    ws: &'a Waiter,
    /// Drones Nd.
    nd: usize,
    /// The tick period Ts, s.
    ts: f64,
    /// Real time: the wall time of a tick (`--rate`); `None` in lockstep.
    period: Option<Duration>,
    /// Every obstacle of the true world.
    world: Vec<Ellipse>,
    /// The plant.
    plant: Plant,
    /// The exact check of every substep against every obstacle.
    audit: Audit,
    /// The state estimate the stages see.
    estimator: StateNoise,
    /// The disturbance observer between the MPC's references and the low-level controllers.
    observer: OffsetObserver,
    /// The hold: the MPC's own fallback on the last plan received (its tail, clamped into the
    /// exact velocity and acceleration intervals of the state and filtered for the tethers),
    /// not the raw plan, whose steps after the first were checked only at the samples.
    holder: Mpc,
    /// The newest tick of each stage upstream of the MPC.
    upstream: Upstream,
    /// The hop latencies into the physics and its compute times.
    lat: Latency,
    /// The faults seen so far.
    faults: Faults,
    /// The end-to-end tick times.
    times: TickTimes,
    /// The tick being flown.
    tick: u64,
    /// Real time: the ticks whose references missed their deadline.
    missed_ticks: u64,
    /// The plant refused a step.
    aborted: bool,
    /// Real time: when the current tick started.
    next_start: Instant,
    /// The last tick applied from the MPC's references (the real-time watchdog's clock).
    last_applied: Instant,
    /// The previous tick was held (its state goes out with [`FLAG_HELD`]).
    held_previous: bool,
}

impl<'a> Scheduler<'a> {
    /// The plant of scenario `sc` at rest at its start, whose initial substep goes out on
    /// `physics`.
    fn new(
        cli: &'a Cli,
        bus: &'a Bus,
        ports: &'a Ports,
        ws: &'a Waiter,
        sc: &stem_core::scenario::Scenario,
        upstream: Upstream,
    ) -> Result<Self> {
        let nd = sc.nd();
        let world = sc.all_obstacles();
        let plant = Plant::new(sc);
        let audit = plant.new_audit(&world);
        // The vehicle side of the stack: the state estimate the stages see, and the
        // disturbance observer between the MPC's references and the low-level controllers
        // (as in `stem sim`).
        let estimator = StateNoise::new(&sc.plant);
        let observer = OffsetObserver::new(&sc.params, nd);
        {
            let tethers = plant.tethers();
            let masses = plant.masses();
            let sub = Substep {
                t: 0.0,
                states: plant.states(),
                tethers: &tethers,
                masses: &masses,
            };
            ports.physics.publish(0, 0.0, 0, |m| {
                m.initial = 1;
                put_substeps(m, nd, &[owned(&sub)]);
                Ok(())
            })?;
        }
        let ts = sc.params.ts;
        let period = cli.stage.rate.period(ts);
        let holder = Mpc::new(MpcConfig::from_scenario(sc));
        let next_start = Instant::now();
        let last_applied = Instant::now();
        Ok(Self {
            cli,
            bus,
            ports,
            ws,
            nd,
            ts,
            period,
            world,
            plant,
            audit,
            estimator,
            observer,
            holder,
            upstream,
            lat: Latency::default(),
            faults: Faults::default(),
            times: TickTimes::start(),
            tick: 0,
            missed_ticks: 0,
            aborted: false,
            next_start,
            last_applied,
            held_previous: false,
        })
    }

    /// Whether the graph runs in real time (rather than lockstep).
    fn realtime(&self) -> bool {
        self.period.is_some()
    }

    /// One tick: publishes the state, waits for the tick's references, applies them (or holds
    /// on the last plan), integrates and publishes the substeps, and keeps the pace.
    fn step(&mut self) -> Result<Flow> {
        let tick = self.tick;
        let t = tick as f64 * self.ts;
        let truth = self.plant.states().to_vec();
        let states = self.estimator.observe(&truth, tick);
        self.observer.observe(&states);
        let state_stamp = now_ns();
        self.ports.clock.publish(tick, t, 0, |_| Ok(()))?;
        let held_previous = self.held_previous;
        self.ports.state.publish(tick, t, 0, |m| {
            m.set_estimated(&states, &truth)?;
            if held_previous {
                m.flags |= FLAG_HELD;
            }
            Ok(())
        })?;
        let Some(inputs) = self.await_inputs(state_stamp)? else {
            return Ok(Flow::Stopped);
        };
        if inputs.outcome.is_some() {
            self.publish_end(inputs, t)?;
            self.tick += 1;
            return Ok(Flow::End);
        }
        let (applied, missed) = self.references(inputs, &states);
        // Real time: a LiDAR or the free space silent for the watchdog's time is a fault of
        // its own, even while the MPC's fallback keeps the references coming.
        if self.realtime() {
            self.open_stale();
        }
        self.cli.stage.maybe_stall(tick);
        self.integrate(&states, &applied, missed, t)?;
        self.held_previous = missed;
        self.tick += 1;
        if self.aborted {
            return Ok(Flow::End);
        }
        self.keep_pace();
        Ok(Flow::Next)
    }

    /// Waits for the directive and the references of the tick whose state was stamped
    /// `state_stamp`: until both are in, the deadline passes (real time) or the tick is held
    /// (lockstep). `None` when termination is asked for.
    fn await_inputs(&mut self, state_stamp: u64) -> Result<Option<Inputs>> {
        let tick = self.tick;
        let realtime = self.realtime();
        let deadline = self.period.map(|p| self.next_start + p);
        let waiting = Instant::now();
        let mut reaped_at = Instant::now();
        if realtime {
            // Real time: look for dead stages once a tick (the deadlines do the holding).
            for role in self.bus.reap_dead() {
                self.faults.open(&role, tick);
            }
        }
        let mut inputs = Inputs::default();
        let ports = self.ports;
        loop {
            self.upstream.poll()?;
            // The directive first: it says whether this tick planned.
            ports.directive.drain(|m, recv| {
                if realtime {
                    self.lat.hop(m, ROLE, recv);
                }
                if m.header.tick == tick {
                    inputs.have_directive = true;
                    inputs.outcome = stem_msgs::outcome_of(m.outcome);
                    if m.planner_called != 0 {
                        self.times.planned.insert(tick);
                    }
                }
            })?;
            ports.reference.drain(|m, recv| {
                self.lat.hop(m, ROLE, recv);
                if m.header.tick == tick {
                    self.times.reference_in(tick, state_stamp, recv);
                    inputs.refs = Some((m.references(), m.plan()));
                }
            })?;
            if inputs.refs.is_some() && inputs.have_directive {
                break;
            }
            if deadline.is_none() && self.lockstep_hold(waiting, &mut reaped_at, &inputs) {
                break;
            }
            let timeout = match deadline {
                None => POLL,
                Some(d) => {
                    let now = Instant::now();
                    if now >= d {
                        break;
                    }
                    (d - now).min(POLL)
                }
            };
            if wait(self.ws, timeout)? == Wake::Stop {
                return Ok(None);
            }
        }
        Ok(Some(inputs))
    }

    /// Lockstep: whether the tick, waiting since `waiting`, is to be held now. A stage that
    /// died is found by polling iceoryx2's dead nodes (at most every [`POLL`], from
    /// `reaped_at`); the tick is then held after a short wait, or after the watchdog if
    /// nothing is known dead (a stage that stalls), and a fault is opened on the stage it
    /// waits on.
    fn lockstep_hold(
        &mut self,
        waiting: Instant,
        reaped_at: &mut Instant,
        inputs: &Inputs,
    ) -> bool {
        if reaped_at.elapsed() >= POLL {
            *reaped_at = Instant::now();
            for role in self.bus.reap_dead() {
                self.faults.open(&role, self.tick);
            }
        }
        let hold_after = if self.faults.active() {
            Duration::from_millis(self.cli.hold_wait_ms)
        } else {
            Duration::from_secs_f64(self.cli.watchdog)
        };
        if waiting.elapsed() < hold_after {
            return false;
        }
        if !self.faults.active() {
            let culprit = self.upstream.culprit(self.tick, inputs.have_directive);
            self.faults.open(&culprit, self.tick);
        }
        true
    }

    /// The mission has ended: nothing more is integrated (as in `stem sim`); the tick's
    /// physics message carries the references and the collisions.
    fn publish_end(&mut self, inputs: Inputs, t: f64) -> Result<()> {
        let applied = inputs.refs.map(|r| r.0).unwrap_or_default();
        let (nd, collisions) = (self.nd, self.audit.summary().collisions);
        self.ports.physics.publish(self.tick, t, 0, |m| {
            m.nd = nd as u32;
            for (i, r) in applied.iter().enumerate().take(stem_msgs::MAX_DRONES) {
                m.applied[i] = [r.x, r.y];
            }
            m.collisions = collisions;
            Ok(())
        })
    }

    /// The references to apply this tick, and whether the tick is held: the MPC's when they
    /// and the directive are in, else the next step of the tail of the last plan (held at
    /// its end, or the positions before any plan), with the faults brought up to date.
    fn references(&mut self, inputs: Inputs, states: &[DroneState]) -> (Vec<Vec2>, bool) {
        let tick = self.tick;
        let Inputs {
            refs,
            have_directive,
            ..
        } = inputs;
        match refs {
            Some((r, plan)) if have_directive => {
                self.holder.hold_on(plan);
                // A watched upstream stage is back once it has published the tick before
                // this one (the MPC may have run on its fallback without it).
                let upstream = &self.upstream;
                self.faults.recovered_where(tick, |r| {
                    !upstream.watches(r) || !upstream.behind(r, tick.saturating_sub(1))
                });
                // Still behind: the chain is on the MPC's fallback because of it.
                self.faults.held_where(|r| upstream.watches(r));
                self.last_applied = Instant::now();
                (r, false)
            }
            _ => {
                // Real time: a stage that has let every deadline pass for the watchdog's
                // time is a fault, as in lockstep (it may be alive but stuck).
                if self.realtime()
                    && !self.faults.active()
                    && self.last_applied.elapsed().as_secs_f64() >= self.cli.watchdog
                {
                    let culprit = self.upstream.culprit(tick, have_directive);
                    self.faults.open(&culprit, tick);
                }
                self.faults.held();
                if self.realtime() {
                    self.missed_ticks += 1;
                }
                (self.holder.fallback(states).references, true)
            }
        }
    }

    /// Real time: opens a fault on each LiDAR or the free space that has published nothing
    /// for the watchdog's time.
    fn open_stale(&mut self) {
        let watchdog = self.cli.watchdog;
        for (r, k) in self.upstream.stale(self.tick, watchdog) {
            let last = k.map_or("none".to_string(), |k| k.to_string());
            self.faults.open_with(
                &r,
                self.tick,
                format!(
                    "published nothing for {watchdog} s (its newest tick {last}); the MPC runs on its fallback"
                ),
            );
        }
    }

    /// Integrates the closed loop over the tick from the references `applied` (held when
    /// `missed`), the audit checking every substep, and publishes the substeps on `physics`
    /// in chunks of at most [`MAX_SUBSTEPS`].
    fn integrate(
        &mut self,
        states: &[DroneState],
        applied: &[Vec2],
        missed: bool,
        t: f64,
    ) -> Result<()> {
        let t0 = now_ns();
        // The disturbance observer's correction (exactly none without model mismatch).
        let corrected = self.observer.apply(states, applied);
        let mut subs: Vec<OwnedSubstep> = Vec::new();
        let stepped =
            self.plant
                .step_observed(&corrected, &self.world, &mut self.audit, &mut |sub| {
                    subs.push(owned(sub));
                });
        let compute = now_ns().saturating_sub(t0);
        self.lat.compute(compute);
        if stepped.is_err() {
            self.aborted = true;
        }
        let collisions = self.audit.summary().collisions;
        let chunks: Vec<&[OwnedSubstep]> = if subs.is_empty() {
            vec![&subs[..]]
        } else {
            subs.chunks(MAX_SUBSTEPS).collect()
        };
        let last = chunks.len() - 1;
        let nd = self.nd;
        for (c, chunk) in chunks.iter().enumerate() {
            self.ports
                .physics
                .publish(self.tick, t, if c == last { compute } else { 0 }, |m| {
                    m.chunk = c as u32;
                    m.last = u32::from(c == last);
                    m.collisions = collisions;
                    m.missed = u32::from(missed);
                    for (i, r) in applied.iter().enumerate().take(stem_msgs::MAX_DRONES) {
                        m.applied[i] = [r.x, r.y];
                    }
                    put_substeps(m, nd, chunk);
                    Ok(())
                })?;
        }
        Ok(())
    }

    /// Real time: sleeps until the next tick's start (or starts it now when late).
    fn keep_pace(&mut self) {
        if let Some(p) = self.period {
            self.next_start += p;
            let now = Instant::now();
            if self.next_start > now {
                std::thread::sleep(self.next_start - now);
            } else {
                self.next_start = now;
            }
        }
    }

    /// The end: the last state with the done flag (and the abort flag), and the report
    /// (latencies, tick times, safety, plant, faults) on `report`.
    fn finish(self) -> Result<()> {
        let tick = self.tick;
        let t = tick as f64 * self.ts;
        let flags = FLAG_DONE | if self.aborted { FLAG_ABORTED } else { 0 };
        let states = self.plant.states().to_vec();
        self.ports.clock.publish(tick, t, 0, |_| Ok(()))?;
        self.ports.state.publish(tick, t, 0, |m| {
            m.set(&states)?;
            m.flags = flags;
            Ok(())
        })?;
        let text = serde_json::json!({
            "role": ROLE,
            "latency": self.lat.to_json(),
            "tick": self.times.to_json(),
            "safety": self.audit.summary(),
            "plant": self.plant.summary(),
            "aborted": self.aborted,
            "missed_ticks": self.missed_ticks,
            "faults": self.faults.list,
        });
        self.bus.report(&self.ports.report, tick, text)?;
        stem_runtime::linger(self.bus, topic::REPORT);
        Ok(())
    }
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let _claim = claim_run(cli)?;
    let bus = Bus::new(&cli.stage.run, ROLE)?;
    bus.expect(sc.nd())?;
    let ports = Ports::open(&bus)?;
    let ws = waitset()?;
    let attach_err = |e| RuntimeError::ipc(format!("{ROLE}: attach"), e);
    let _reference_wakes = ws
        .attach_notification(ports.reference.listener())
        .map_err(attach_err)?;
    // In lockstep the directive of a tick is always in before its reference (the MPC needs
    // it), so only the reference wakes the physics; in real time the directive does too (it
    // says whether the tick planned, and the MPC may miss its deadline).
    let realtime = cli.stage.rate.period(sc.params.ts).is_some();
    let _directive_wakes = if realtime {
        Some(
            ws.attach_notification(ports.directive.listener())
                .map_err(attach_err)?,
        )
    } else {
        None
    };
    let sensors = stem_runtime::sensors(&sc);
    let upstream = Upstream::new(&bus, &sensors)?;
    if !wait_for_graph(cli, &bus, &sensors)? {
        return Ok(());
    }
    let mut scheduler = Scheduler::new(cli, &bus, &ports, &ws, &sc, upstream)?;
    loop {
        match scheduler.step()? {
            Flow::Next => {}
            Flow::End => break,
            Flow::Stopped => return Ok(()),
        }
    }
    scheduler.finish()
}

fn main() -> std::process::ExitCode {
    stem_runtime::service(|_: &Cli| ROLE, run)
}
