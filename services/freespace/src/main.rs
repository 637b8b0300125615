//! `stem-freespace`: the convex free-space estimate of every tether (3.14-3.31).
//!
//! Subscribes to `state`, every `scan/<sensor>` and `directive`; for tick k, once the state
//! and every scan of tick k are in (and, in lockstep, the directive of tick k-1, whose C*
//! decides the `d_emergency` shrink as in `stem sim`), runs the estimator `[freespace] method`
//! names ([`stem_core::freespace::estimator`]) and publishes `polytopes`. In a real-time mode,
//! a tick whose scans are not all in by half a period after its state is skipped and counted:
//! the MPC then falls back (3.4.4).

use clap::Parser;
use stem_core::Vec2;
use stem_core::lidar::Scan;
use stem_core::sim::shrink_flags;
use stem_msgs::{DirectiveMsg, FLAG_HELD, PolytopesMsg, ReportMsg, StateMsg, topic};
use stem_runtime::{
    Bus, Gather, POLL, Rate, Result, RuntimeError, StageArgs, Wake, now_ns, wait, waitset,
};

/// Free-space stage of the STEM process graph.
#[derive(Parser, Debug)]
#[command(name = "stem-freespace", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

#[derive(Default)]
struct Slot {
    state: Option<(f64, Vec<Vec2>, u64)>,
    /// The previous tick was held: its directive may never come.
    held: bool,
    scans: Vec<Option<Scan>>,
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let nd = sc.nd();
    let role = "freespace";
    let bus = Bus::new(&cli.stage.run, role)?;
    bus.expect(nd)?;
    let state = bus.subscriber::<StateMsg>(topic::STATE)?;
    let directive = bus.subscriber::<DirectiveMsg>(topic::DIRECTIVE)?;
    let sensors = stem_runtime::sensors(&sc);
    let scans = stem_runtime::scan_inputs(&bus, &sensors)?;
    let out = bus.publisher::<PolytopesMsg>(topic::POLYTOPES)?;
    let report = bus.publisher::<ReportMsg>(topic::REPORT)?;
    let ws = waitset()?;
    let mut lat = stem_runtime::Latency::default();
    let attach_err = |e| RuntimeError::Ipc(format!("{role}: attach: {e:?}"));
    let period = cli.stage.rate.period(sc.params.ts);
    // In lockstep the scans, which follow the state, wake this stage (the state is in by
    // then): one wake-up fewer per tick while the LiDARs need the cores. In real time the
    // state's arrival starts the deadline.
    let mut guards = Vec::new();
    if period.is_some() {
        guards.push(
            ws.attach_notification(state.listener())
                .map_err(attach_err)?,
        );
    }
    // In lockstep the scans of tick k wake this stage: the directive it needs (that of tick
    // k - 1) is in before the state of tick k is published. In real time the directive and
    // the state wake it too.
    if period.is_some() {
        guards.push(
            ws.attach_notification(directive.listener())
                .map_err(attach_err)?,
        );
    }
    for s in &scans {
        guards.push(ws.attach_notification(s.listener()).map_err(attach_err)?);
    }
    let lockstep = cli.stage.rate == Rate::Lockstep;
    let mut fs = stem_core::freespace::estimator(&sc);
    // The C* of the latest directives by tick (the supervisor runs beside this stage, so the
    // directive of tick k may be in before the polygons of tick k are computed: those use
    // the one of tick k-1, as in `stem sim`).
    let mut directives: std::collections::BTreeMap<u64, Option<Vec<Vec2>>> =
        std::collections::BTreeMap::new();
    let mut gather: Gather<Slot> = Gather::default();
    let mut next_tick = 0u64;
    let mut missed = 0u64;
    let slots = sensors.len();
    loop {
        let timeout = period.map_or(POLL, |p| (p / 4).min(POLL));
        if wait(&ws, timeout)? == Wake::Stop {
            return Ok(());
        }
        directive.drain(|m, recv| {
            if period.is_some() {
                lat.hop(m, role, recv);
            }
            directives.insert(m.header.tick, m.directive().targets);
        })?;
        for (idx, s) in scans.iter().enumerate() {
            s.drain(|m, recv| {
                lat.hop(m, role, recv);
                if m.header.tick >= next_tick {
                    let slot = gather.slot(m.header.tick);
                    slot.scans.resize(slots, None);
                    slot.scans[idx] = Some(m.scan());
                }
            })?;
        }
        let mut done = false;
        state.drain(|m, recv| {
            if period.is_some() {
                lat.hop(m, role, recv);
            }
            if m.done() {
                done = true;
            } else if m.header.tick >= next_tick {
                let positions = m.states().iter().map(|s| s.p).collect();
                let slot = gather.slot(m.header.tick);
                slot.state = Some((m.header.t, positions, recv));
                slot.held = m.flags & FLAG_HELD != 0;
            }
        })?;
        if done {
            let text = serde_json::json!({ "role": role, "deadline_misses": missed, "latency": lat.to_json() });
            bus.report(&report, next_tick, text)?;
            stem_runtime::linger(&bus, topic::REPORT);
            return Ok(());
        }
        let directive_tick = directives.keys().next_back().copied();
        while let Some((tick, slot)) = gather.take_ready(|tick, s| {
            s.state.is_some()
                && s.scans.len() == slots
                && s.scans.iter().all(Option::is_some)
                && (!lockstep
                    || tick == 0
                    || s.held
                    || directive_tick.is_some_and(|d| d + 1 >= tick))
        }) {
            missed += gather.drop_before(tick) as u64;
            next_tick = tick + 1;
            let Some((t, positions, _)) = slot.state else {
                continue;
            };
            let all: Vec<Scan> = slot.scans.into_iter().flatten().collect();
            let (drone_scans, gs_scan) = all.split_at(nd);
            let t0 = now_ns();
            // Directives older than the one of tick k-1 are no longer needed.
            while directives.len() > 1
                && directives
                    .keys()
                    .nth(1)
                    .is_some_and(|&second| second < tick)
            {
                directives.pop_first();
            }
            let targets = directives
                .range(..tick)
                .next_back()
                .and_then(|(_, t)| t.as_deref());
            let shrink = shrink_flags(&positions, targets, sc.params.shrink_distance);
            let pairs = fs.compute(
                &positions,
                sc.ground_station,
                drone_scans,
                gs_scan.first(),
                &shrink,
            );
            let flags: Vec<_> = pairs.iter().map(|p| p.flags).collect();
            let insets: Vec<f64> = pairs.iter().map(|p| p.inset(fs.params())).collect();
            let polygons: Vec<_> = pairs.into_iter().map(|p| p.polygon).collect();
            let compute = now_ns().saturating_sub(t0);
            lat.compute(compute);
            cli.stage.maybe_stall(tick);
            out.publish(tick, t, compute, |m| {
                m.set(&polygons).map(|()| {
                    for (j, f) in flags.iter().enumerate() {
                        m.set_flags(j, f.blocked, f.reduced, f.reading_violation);
                    }
                    for (j, d) in insets.iter().enumerate() {
                        m.set_inset(j, *d);
                    }
                })
            })?;
        }
        // Real time: a tick whose inputs are not all in by half a period is given up.
        if let Some(p) = period {
            let late = (p / 2).as_nanos() as u64;
            let now = now_ns();
            while let Some((tick, _)) = gather.take_ready(|_, s| {
                s.state
                    .as_ref()
                    .is_some_and(|(_, _, recv)| now.saturating_sub(*recv) > late)
            }) {
                missed += 1;
                next_tick = next_tick.max(tick + 1);
            }
        }
    }
}

fn main() -> std::process::ExitCode {
    stem_runtime::exit_with_parent();
    let cli = Cli::parse();
    stem_runtime::main_of("freespace", || run(&cli))
}
