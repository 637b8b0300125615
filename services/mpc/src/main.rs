//! `stem-mpc`: the MPC path follower with its recursive-feasibility fallback (3.32-3.52).
//!
//! Subscribes to `state`, `polytopes` and `directive`; for tick k, once all three are in, runs
//! the path follower `[mpc] method` names ([`stem_core::mpc::path_follower`]; the thesis's
//! [`stem_core::mpc::Mpc`]) and publishes `reference` (u(0|k) and the whole plan). In a
//! real-time mode, when the polytopes or the directive of tick k are not in by 60 % of a
//! period after the state, the MPC falls back on the data it has
//! ([`stem_core::mpc::Mpc::fallback`]: the shifted tail of its last plan, which ends at rest
//! inside its polygons) and counts a deadline miss. At the end it publishes its counters on `report`.

use clap::Parser;
use stem_core::Vec2;
use stem_core::geometry::ConvexPolygon;
use stem_core::model::DroneState;
use stem_core::mpc::MpcInput;
use stem_msgs::{DirectiveMsg, PolytopesMsg, ReferenceMsg, ReportMsg, StateMsg, topic};
use stem_runtime::{
    Bus, Gather, POLL, Result, RuntimeError, StageArgs, Wake, now_ns, wait, waitset,
};

/// MPC stage of the STEM process graph.
#[derive(Parser, Debug)]
#[command(name = "stem-mpc", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

#[derive(Default)]
struct Slot {
    state: Option<(f64, Vec<DroneState>, u64)>,
    /// The polygons, whether every one is safe, and their insets.
    polygons: Option<(Vec<ConvexPolygon>, bool, Vec<f64>)>,
    goals: Option<Vec<Vec2>>,
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let role = "mpc";
    let bus = Bus::new(&cli.stage.run, role)?;
    bus.expect(sc.nd())?;
    let state = bus.subscriber::<StateMsg>(topic::STATE)?;
    let polytopes = bus.subscriber::<PolytopesMsg>(topic::POLYTOPES)?;
    let directive = bus.subscriber::<DirectiveMsg>(topic::DIRECTIVE)?;
    let out = bus.publisher::<ReferenceMsg>(topic::REFERENCE)?;
    let report = bus.publisher::<ReportMsg>(topic::REPORT)?;
    let ws = waitset()?;
    let mut lat = stem_runtime::Latency::default();
    let attach_err = |e| RuntimeError::Ipc(format!("{role}: attach: {e:?}"));
    let period = cli.stage.rate.period(sc.params.ts);
    // In lockstep the state is always in before the polygons and the directive that follow
    // from it, so only those wake this stage: one wake-up fewer per tick while the LiDARs,
    // woken by the same state, need the cores. In real time the state's arrival starts the
    // deadline.
    let _g1 = match period {
        Some(_) => Some(
            ws.attach_notification(state.listener())
                .map_err(attach_err)?,
        ),
        None => None,
    };
    let _g2 = ws
        .attach_notification(polytopes.listener())
        .map_err(attach_err)?;
    let _g3 = ws
        .attach_notification(directive.listener())
        .map_err(attach_err)?;
    let mut mpc = stem_core::mpc::path_follower(&sc);
    let mut gather: Gather<Slot> = Gather::default();
    let mut next_tick = 0u64;
    let mut deadline_misses = 0u64;
    let mut last_tick = 0u64;
    loop {
        let timeout = period.map_or(POLL, |p| (p / 8).min(POLL));
        if wait(&ws, timeout)? == Wake::Stop {
            return Ok(());
        }
        polytopes.drain(|m, recv| {
            lat.hop(m, role, recv);
            if m.header.tick >= next_tick {
                gather.slot(m.header.tick).polygons =
                    Some((m.polygons(), m.all_safe(), m.insets().to_vec()));
            }
        })?;
        directive.drain(|m, recv| {
            lat.hop(m, role, recv);
            if m.header.tick >= next_tick {
                gather.slot(m.header.tick).goals = Some(m.directive().goals);
            }
        })?;
        let mut done = false;
        state.drain(|m, recv| {
            if period.is_some() {
                lat.hop(m, role, recv);
            }
            if m.done() {
                done = true;
            } else if m.header.tick >= next_tick {
                gather.slot(m.header.tick).state = Some((m.header.t, m.states(), recv));
            }
        })?;
        if done {
            let text = serde_json::json!({
                "role": role,
                "latency": lat.to_json(),
                "mpc": mpc.stats(),
                "deadline_misses": deadline_misses,
            });
            bus.report(&report, last_tick, text)?;
            stem_runtime::linger(&bus, topic::REPORT);
            return Ok(());
        }
        let now = now_ns();
        let late = period.map(|p| (p.as_nanos() as u64) * 6 / 10);
        if late.is_some() {
            // Real time: only the newest tick with a state matters; older ones are past.
            if let Some(newest) = gather.newest(|_, s| s.state.is_some()) {
                deadline_misses += gather.drop_before(newest) as u64;
            }
        }
        while let Some((tick, slot)) = gather.take_ready(|_, s| {
            s.state.is_some()
                && ((s.polygons.is_some() && s.goals.is_some())
                    || late.is_some_and(|l| {
                        s.state
                            .as_ref()
                            .is_some_and(|(_, _, recv)| now.saturating_sub(*recv) > l)
                    }))
        }) {
            gather.drop_before(tick);
            next_tick = tick + 1;
            last_tick = tick;
            let Some((t, states, _)) = slot.state else {
                continue;
            };
            let t0 = now_ns();
            let output = match (&slot.polygons, &slot.goals) {
                (Some((polygons, safe, insets)), Some(goals)) => mpc.step_checked(
                    &MpcInput {
                        states: &states,
                        goals,
                        polygons,
                        insets,
                    },
                    *safe,
                ),
                _ => {
                    deadline_misses += 1;
                    mpc.fallback(&states)
                }
            };
            let compute = now_ns().saturating_sub(t0);
            lat.compute(compute);
            cli.stage.maybe_stall(tick);
            let stats = mpc.stats();
            out.publish(tick, t, compute, |m| {
                m.set(&output.references, &output.plan, output.outcome, stats)
            })?;
        }
    }
}

fn main() -> std::process::ExitCode {
    stem_runtime::exit_with_parent();
    let cli = Cli::parse();
    stem_runtime::main_of("mpc", || run(&cli))
}
