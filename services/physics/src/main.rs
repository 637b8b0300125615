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
use std::time::{Duration, Instant};
use stem_core::Vec2;
use stem_core::mpc::Plan;
use stem_core::offset::OffsetObserver;
use stem_core::plant::{Plant, StateNoise, Substep};
use stem_core::sim::FaultRecord;
use stem_msgs::{
    DirectiveMsg, FLAG_ABORTED, FLAG_DONE, FLAG_HELD, MAX_SUBSTEPS, PhysicsMsg, PolytopesMsg,
    ReferenceMsg, ReportMsg, ScanMsg, StateMsg, TickMsg, topic,
};
use stem_runtime::{Bus, POLL, Result, RuntimeError, StageArgs, Wake, now_ns, wait, waitset};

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
    need(
        topic::STATE,
        bus.topic_counts::<StateMsg>(topic::STATE)?,
        1,
        sensors.len() + 4,
    );
    need(
        topic::POLYTOPES,
        bus.topic_counts::<PolytopesMsg>(topic::POLYTOPES)?,
        1,
        2,
    );
    need(
        topic::DIRECTIVE,
        bus.topic_counts::<DirectiveMsg>(topic::DIRECTIVE)?,
        1,
        3,
    );
    need(
        topic::REFERENCE,
        bus.topic_counts::<ReferenceMsg>(topic::REFERENCE)?,
        1,
        1,
    );
    need(
        topic::PHYSICS,
        bus.topic_counts::<PhysicsMsg>(topic::PHYSICS)?,
        1,
        1,
    );
    let servers = bus.plan_servers()?;
    if servers < 1 {
        out.push("plan: no planner server".into());
    }
    Ok(out)
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let nd = sc.nd();
    let role = "physics";
    // One run, one name: `stem launch` holds the claim for its children; a graph started by
    // hand (launch/graph.sh) claims it here.
    let _claim =
        if std::env::var(stem_runtime::RUN_LOCK_ENV).ok().as_deref() == Some(&cli.stage.run) {
            None
        } else {
            Some(stem_runtime::lock_run(&cli.stage.run).map_err(RuntimeError::Input)?)
        };
    let bus = Bus::new(&cli.stage.run, role)?;
    bus.expect(nd)?;
    // The clock every stage judges a message's tick by, sent just before each state.
    let clock = bus.publisher::<TickMsg>(topic::TICK)?;
    let state_out = bus.publisher::<StateMsg>(topic::STATE)?;
    let physics_out = bus.publisher::<PhysicsMsg>(topic::PHYSICS)?;
    let report = bus.publisher::<ReportMsg>(topic::REPORT)?;
    let reference = bus.subscriber::<ReferenceMsg>(topic::REFERENCE)?;
    let directive = bus.subscriber::<DirectiveMsg>(topic::DIRECTIVE)?;
    let ws = waitset()?;
    let mut lat = stem_runtime::Latency::default();
    let attach_err = |e| RuntimeError::Ipc(format!("{role}: attach: {e:?}"));
    let _g1 = ws
        .attach_notification(reference.listener())
        .map_err(attach_err)?;
    // In lockstep the directive of a tick is always in before its reference (the MPC needs
    // it), so only the reference wakes the physics; in real time the directive does too (it
    // says whether the tick planned, and the MPC may miss its deadline).
    let realtime = cli.stage.rate.period(sc.params.ts).is_some();
    let _g2 = if realtime {
        Some(
            ws.attach_notification(directive.listener())
                .map_err(attach_err)?,
        )
    } else {
        None
    };

    let sensors = stem_runtime::sensors(&sc);
    let mut upstream = Upstream::new(&bus, &sensors)?;
    let started = Instant::now();
    loop {
        let m = missing(&bus, &sensors)?;
        if m.is_empty() {
            break;
        }
        if bus.termination_requested() {
            return Ok(());
        }
        if started.elapsed().as_secs_f64() > cli.ready_timeout {
            // Which roles never joined (no node of this run under their name): a replacement
            // that never opened the bus, or opened it under another run or prefix.
            // Every domain of this machine: the hosts of a multi-host graph run here too (a
            // role on another computer is not seen, and the message says so).
            let mut domains: Vec<Option<String>> = vec![None];
            domains.extend(stem_runtime::domains().into_iter().map(Some));
            let alive: Vec<String> = domains
                .iter()
                .flat_map(|d| stem_runtime::nodes_in(d.as_deref()).unwrap_or_default())
                .filter(|n| n.run == cli.stage.run && n.state == "alive")
                .map(|n| n.role)
                .collect();
            let mut roles: Vec<String> = sensors.iter().map(|&s| topic::lidar_role(s)).collect();
            roles.extend(["freespace", "planner", "supervisor", "mpc"].map(String::from));
            let absent: Vec<String> = roles.into_iter().filter(|r| !alive.contains(r)).collect();
            let absent = if absent.is_empty() {
                String::new()
            } else {
                format!(
                    " (roles that never joined run `{}`{}: {})",
                    cli.stage.run,
                    if stem_runtime::domain().ok().flatten().is_some() {
                        " on this machine"
                    } else {
                        ""
                    },
                    absent.join(", ")
                )
            };
            return Err(RuntimeError::Ipc(format!(
                "the graph did not come up within {} s: {}{absent}",
                cli.ready_timeout,
                m.join("; ")
            )));
        }
        std::thread::sleep(Duration::from_millis(10));
    }

    let world = sc.all_obstacles();
    let mut plant = Plant::new(&sc);
    let mut audit = plant.new_audit(&world);
    // The vehicle side of the stack: the state estimate the stages see, and the disturbance
    // observer between the MPC's references and the low-level controllers (as in `stem sim`).
    let estimator = StateNoise::new(&sc.plant);
    let mut observer = OffsetObserver::new(&sc.params, nd);
    {
        let tethers = plant.tethers();
        let masses = plant.masses();
        let sub = Substep {
            t: 0.0,
            states: plant.states(),
            tethers: &tethers,
            masses: &masses,
        };
        physics_out.publish(0, 0.0, 0, |m| {
            m.initial = 1;
            put_substeps(m, nd, &[owned(&sub)]);
            Ok(())
        })?;
    }
    let ts = sc.params.ts;
    let period = cli.stage.rate.period(ts);
    // The hold: the MPC's own fallback on the last plan received (its tail, clamped into the
    // exact velocity and acceleration intervals of the state and filtered for the tethers),
    // not the raw plan, whose steps after the first were checked only at the samples.
    let mut holder = stem_core::mpc::Mpc::new(stem_core::mpc::MpcConfig::from_scenario(&sc));
    let mut missed_ticks = 0u64;
    let mut aborted = false;
    let mut tick = 0u64;
    let mut next_start = Instant::now();
    let mut faults = Faults::default();
    // The last tick applied from the MPC's references (the real-time watchdog's clock).
    let mut last_applied = Instant::now();
    // End-to-end tick: state k published to the reference of tick k received, ns.
    let mut tick_ns: Vec<u64> = Vec::new();
    // The same, of the ticks in which the supervisor did not call the planner.
    let mut control_ns: Vec<u64> = Vec::new();
    let mut planned = std::collections::BTreeSet::new();
    let mut held_previous = false;
    // The ticks flown and the wall time from the first state to the last reference (the
    // graph's steady pace, start-up and shut-down left out).
    let loop_start = now_ns();
    let mut loop_end = loop_start;
    loop {
        let t = tick as f64 * ts;
        let truth = plant.states().to_vec();
        let states = estimator.observe(&truth, tick);
        observer.observe(&states);
        let state_stamp = now_ns();
        clock.publish(tick, t, 0, |_| Ok(()))?;
        state_out.publish(tick, t, 0, |m| {
            m.set_estimated(&states, &truth)?;
            if held_previous {
                m.flags |= FLAG_HELD;
            }
            Ok(())
        })?;
        let deadline = period.map(|p| next_start + p);
        let waiting = Instant::now();
        let mut reaped_at = Instant::now();
        if period.is_some() {
            // Real time: look for dead stages once a tick (the deadlines do the holding).
            for role in bus.reap_dead() {
                faults.open(&role, tick);
            }
        }
        let mut refs: Option<(Vec<Vec2>, Plan)> = None;
        let mut outcome = None;
        let mut have_directive = false;
        loop {
            upstream.poll()?;
            // The directive first: it says whether this tick planned.
            directive.drain(|m, recv| {
                if realtime {
                    lat.hop(m, role, recv);
                }
                if m.header.tick == tick {
                    have_directive = true;
                    outcome = stem_msgs::outcome_of(m.outcome);
                    if m.planner_called != 0 {
                        planned.insert(tick);
                    }
                }
            })?;
            reference.drain(|m, recv| {
                lat.hop(m, role, recv);
                if m.header.tick == tick {
                    tick_ns.push(recv.saturating_sub(state_stamp));
                    if !planned.contains(&tick) {
                        control_ns.push(recv.saturating_sub(state_stamp));
                    }
                    loop_end = recv;
                }
                if m.header.tick == tick {
                    refs = Some((m.references(), m.plan()));
                }
            })?;
            if refs.is_some() && have_directive {
                break;
            }
            if deadline.is_none() {
                // Lockstep: a stage that died is found by polling iceoryx2's dead nodes; the
                // tick is then held after a short wait, or after the watchdog if nothing
                // is known dead (a stage that stalls).
                if reaped_at.elapsed() >= POLL {
                    reaped_at = Instant::now();
                    for role in bus.reap_dead() {
                        faults.open(&role, tick);
                    }
                }
                let hold_after = if faults.active() {
                    Duration::from_millis(cli.hold_wait_ms)
                } else {
                    Duration::from_secs_f64(cli.watchdog)
                };
                if waiting.elapsed() >= hold_after {
                    if !faults.active() {
                        faults.open(&upstream.culprit(tick, have_directive), tick);
                    }
                    break;
                }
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
            if wait(&ws, timeout)? == Wake::Stop {
                return Ok(());
            }
        }
        if outcome.is_some() {
            // The mission has ended: nothing more is integrated (as in `stem sim`).
            let applied = refs.map(|r| r.0).unwrap_or_default();
            physics_out.publish(tick, t, 0, |m| {
                m.nd = nd as u32;
                for (i, r) in applied.iter().enumerate().take(stem_msgs::MAX_DRONES) {
                    m.applied[i] = [r.x, r.y];
                }
                m.collisions = audit.summary().collisions;
                Ok(())
            })?;
            tick += 1;
            break;
        }
        let (applied, missed) = match refs {
            Some((r, plan)) if have_directive => {
                holder.hold_on(plan);
                // A watched upstream stage is back once it has published the tick before
                // this one (the MPC may have run on its fallback without it).
                faults.recovered_where(tick, |r| {
                    !upstream.watches(r) || !upstream.behind(r, tick.saturating_sub(1))
                });
                // Still behind: the chain is on the MPC's fallback because of it.
                faults.held_where(|r| upstream.watches(r));
                last_applied = Instant::now();
                (r, false)
            }
            _ => {
                // Real time: a stage that has let every deadline pass for the watchdog's
                // time is a fault, as in lockstep (it may be alive but stuck).
                if period.is_some()
                    && !faults.active()
                    && last_applied.elapsed().as_secs_f64() >= cli.watchdog
                {
                    faults.open(&upstream.culprit(tick, have_directive), tick);
                }
                faults.held();
                if period.is_some() {
                    missed_ticks += 1;
                }
                // The tail of the last plan, one step per held tick, held at its end (or the
                // positions before any plan).
                (holder.fallback(&states).references, true)
            }
        };
        // Real time: a LiDAR or the free space silent for the watchdog's time is a fault of
        // its own, even while the MPC's fallback keeps the references coming.
        if realtime {
            for (r, k) in upstream.stale(tick, cli.watchdog) {
                let last = k.map_or("none".to_string(), |k| k.to_string());
                faults.open_with(
                    &r,
                    tick,
                    format!(
                        "published nothing for {} s (its newest tick {last}); the MPC runs on its fallback",
                        cli.watchdog
                    ),
                );
            }
        }
        cli.stage.maybe_stall(tick);
        let t0 = now_ns();
        // The disturbance observer's correction (exactly none without model mismatch).
        let corrected = observer.apply(&states, &applied);
        let mut subs: Vec<OwnedSubstep> = Vec::new();
        let stepped = plant.step_observed(&corrected, &world, &mut audit, &mut |sub| {
            subs.push(owned(sub));
        });
        let compute = now_ns().saturating_sub(t0);
        lat.compute(compute);
        if stepped.is_err() {
            aborted = true;
        }
        let collisions = audit.summary().collisions;
        let chunks: Vec<&[OwnedSubstep]> = if subs.is_empty() {
            vec![&subs[..]]
        } else {
            subs.chunks(MAX_SUBSTEPS).collect()
        };
        let last = chunks.len() - 1;
        for (c, chunk) in chunks.iter().enumerate() {
            physics_out.publish(tick, t, if c == last { compute } else { 0 }, |m| {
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
        held_previous = missed;
        tick += 1;
        if aborted {
            break;
        }
        if let Some(p) = period {
            next_start += p;
            let now = Instant::now();
            if next_start > now {
                std::thread::sleep(next_start - now);
            } else {
                next_start = now;
            }
        }
    }
    let flags = FLAG_DONE | if aborted { FLAG_ABORTED } else { 0 };
    let states = plant.states().to_vec();
    clock.publish(tick, tick as f64 * ts, 0, |_| Ok(()))?;
    state_out.publish(tick, tick as f64 * ts, 0, |m| {
        m.set(&states)?;
        m.flags = flags;
        Ok(())
    })?;
    let mut tick_json = stem_runtime::percentiles_us(&tick_ns);
    let span = loop_end.saturating_sub(loop_start) as f64 * 1e-9;
    if let Some(o) = tick_json.as_object_mut() {
        o.insert("span_s".into(), serde_json::json!(span));
        let rate = if span > 0.0 {
            tick_ns.len() as f64 / span
        } else {
            0.0
        };
        o.insert("ticks_per_s".into(), serde_json::json!(rate));
        o.insert(
            "without_planning".into(),
            stem_runtime::percentiles_us(&control_ns),
        );
    }
    let text = serde_json::json!({
        "role": role,
        "latency": lat.to_json(),
        "tick": tick_json,
        "safety": audit.summary(),
        "plant": plant.summary(),
        "aborted": aborted,
        "missed_ticks": missed_ticks,
        "faults": faults.list,
    });
    bus.report(&report, tick, text)?;
    stem_runtime::linger(&bus, topic::REPORT);
    Ok(())
}

fn main() -> std::process::ExitCode {
    stem_runtime::exit_with_parent();
    let cli = Cli::parse();
    stem_runtime::main_of("physics", || run(&cli))
}
