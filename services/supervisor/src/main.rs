//! `stem-supervisor`: the mission (phases, path and goal indices, obstacle check, triangle
//! method and strategy choice, backtrack and exit conditions, termination).
//!
//! Subscribes to `state` and every `scan/<sensor>`; for tick k, once the state and every scan
//! of tick k are in, runs [`stem_core::supervisor::Supervisor::step`] (asking the planner over
//! request-response when it needs a configuration) and publishes `directive`. At the end it
//! publishes the phases on `report`.

use clap::Parser;
use std::time::Duration;
use stem_core::lidar::Scan;
use stem_core::model::DroneState;
use stem_core::sim::collect_hits;
use stem_core::supervisor::{Observation, Outcome, PlanAnswer, Supervisor, SupervisorConfig};
use stem_msgs::{DirectiveMsg, FLAG_ABORTED, ReportMsg, StateMsg, topic};
use stem_runtime::{
    Bus, Gather, POLL, Result, RuntimeError, StageArgs, Wake, now_ns, wait, waitset,
};

/// Supervisor stage of the STEM process graph.
#[derive(Parser, Debug)]
#[command(name = "stem-supervisor", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
    /// Mission-state checkpoint, rewritten after every tick; a supervisor started with an
    /// existing one resumes the mission from it (a restart after a crash).
    #[arg(long)]
    checkpoint: Option<std::path::PathBuf>,
}

/// Writes a checkpoint atomically (a crash mid-write leaves the previous one).
fn save(path: &std::path::Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| RuntimeError::Input(format!("{}: {e}", path.display())))
}

#[derive(Default)]
struct Slot {
    state: Option<(f64, Vec<DroneState>)>,
    scans: Vec<Option<Scan>>,
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let nd = sc.nd();
    let role = "supervisor";
    let bus = Bus::new(&cli.stage.run, role)?;
    bus.expect(sc.nd())?;
    let state = bus.subscriber::<StateMsg>(topic::STATE)?;
    let sensors = stem_runtime::sensors(&sc);
    let scans = stem_runtime::scan_inputs(&bus, &sensors)?;
    let mut planner = bus.plan_client()?;
    let ws = waitset()?;
    let mut lat = stem_runtime::Latency::default();
    let attach_err = |e| RuntimeError::Ipc(format!("{role}: attach: {e:?}"));
    // In lockstep the scans, which follow the state, wake this stage (the state is in by
    // then): one wake-up fewer per tick while the LiDARs need the cores.
    let realtime = cli.stage.rate.period(sc.params.ts).is_some();
    let mut guards = Vec::new();
    if realtime {
        guards.push(
            ws.attach_notification(state.listener())
                .map_err(attach_err)?,
        );
    }
    for s in &scans {
        guards.push(ws.attach_notification(s.listener()).map_err(attach_err)?);
    }
    let cfg = SupervisorConfig::from_scenario(&sc);
    let mut sup = match cli.checkpoint.as_deref().filter(|p| p.is_file()) {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| RuntimeError::Input(format!("{}: {e}", p.display())))?;
            let s = Supervisor::restore(cfg, &text)
                .map_err(|e| RuntimeError::Input(format!("{}: {e}", p.display())))?;
            eprintln!("{role}: resuming the mission from {}", p.display());
            s
        }
        None => Supervisor::new(cfg),
    };
    // The first problem is offline (3.3): solved from the initial configuration before the
    // directive's publisher opens, so the physics, which waits for it, starts tick 0 with the
    // answer in.
    let mut offline_ms: Option<f64> = None;
    if let Some(q) = sup.offline_query(&sc.initial) {
        let waiting = std::time::Instant::now();
        while bus.plan_servers()? < 1 {
            if bus.termination_requested() {
                return Ok(());
            }
            if waiting.elapsed() > Duration::from_secs(30) {
                return Err(RuntimeError::Ipc(format!(
                    "{role}: no planner server after 30 s"
                )));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let a = now_ns();
        match planner.ask(
            0,
            &q,
            Duration::from_millis(50),
            Duration::from_secs(5),
            &mut || !bus.termination_requested(),
        )? {
            Some(ans) => sup.set_offline(ans),
            None => return Ok(()),
        }
        offline_ms = Some(now_ns().saturating_sub(a) as f64 * 1e-6);
    }
    let out = bus.publisher::<DirectiveMsg>(topic::DIRECTIVE)?;
    let report = bus.publisher::<ReportMsg>(topic::REPORT)?;
    let mut gather: Gather<Slot> = Gather::default();
    let mut next_tick = 0u64;
    let slots = sensors.len();
    loop {
        if wait(&ws, POLL)? == Wake::Stop {
            return Ok(());
        }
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
        let mut end: Option<(u64, u32)> = None;
        state.drain(|m, recv| {
            if realtime {
                lat.hop(m, role, recv);
            }
            if m.done() {
                end = Some((m.header.tick, m.flags));
            } else if m.header.tick >= next_tick {
                gather.slot(m.header.tick).state = Some((m.header.t, m.states()));
            }
        })?;
        if let Some((tick, flags)) = end {
            if flags & FLAG_ABORTED != 0 {
                sup.stop(Outcome::Aborted, tick.saturating_sub(1));
            }
            let text = serde_json::json!({
                "role": role,
                "latency": lat.to_json(),
                "outcome": sup.outcome(),
                "phases": sup.phases(),
                "map": sup.map_summary(),
                "offline_planner_ms": offline_ms,
            });
            bus.report(&report, tick, text)?;
            stem_runtime::linger(&bus, topic::REPORT);
            return Ok(());
        }
        while let Some((tick, slot)) = gather.take_ready(|_, s| {
            s.state.is_some() && s.scans.len() == slots && s.scans.iter().all(Option::is_some)
        }) {
            gather.drop_before(tick);
            next_tick = tick + 1;
            let Some((t, states)) = slot.state else {
                continue;
            };
            let all: Vec<Scan> = slot.scans.into_iter().flatten().collect();
            let (drone_scans, gs_scan) = all.split_at(nd);
            let hits = collect_hits(drone_scans, gs_scan.first());
            let obs = Observation {
                tick,
                states: &states,
                hits: &hits,
            };
            let t0 = now_ns();
            let mut planner_ns = 0u64;
            let mut failure: Option<RuntimeError> = None;
            // In real time the planner answers asynchronously: a query whose answer is not in
            // within a tenth of the period leaves the chain holding (phase `planning`) and is
            // asked again on the next tick, so a slow plan never stalls the tick. In lockstep
            // the tick waits for the answer, as `stem sim` does.
            let budget = cli.stage.rate.period(sc.params.ts).map(|p| p / 10);
            let mut ask = |q: &stem_core::supervisor::PlanQuery| {
                let a = now_ns();
                let asked = match budget {
                    Some(wait) => planner.poll(tick, q, wait, Duration::from_secs(5)),
                    None => planner
                        .ask(
                            tick,
                            q,
                            Duration::from_millis(50),
                            Duration::from_secs(5),
                            &mut || !bus.termination_requested(),
                        )
                        .map(|a| {
                            Some(a.unwrap_or_else(|| PlanAnswer {
                                solved: false,
                                configuration: q.current.clone(),
                                free: 0,
                                message: "planner: no answer (stopped)".into(),
                            }))
                        }),
                };
                let answer = match asked {
                    Ok(a) => a,
                    Err(e) => {
                        let msg = format!("planner: {e}");
                        failure = Some(e);
                        Some(PlanAnswer {
                            solved: false,
                            configuration: q.current.clone(),
                            free: 0,
                            message: msg,
                        })
                    }
                };
                planner_ns += now_ns().saturating_sub(a);
                answer
            };
            let d = sup.step_async(&obs, &mut ask);
            if let Some(e) = failure {
                return Err(e);
            }
            let compute = now_ns().saturating_sub(t0).saturating_sub(planner_ns);
            lat.compute(compute);
            let called = planner_ns > 0 || d.phase == stem_core::supervisor::Phase::Planning;
            if let Some(p) = &cli.checkpoint {
                save(p, &sup.checkpoint())?;
            }
            cli.stage.maybe_stall(tick);
            out.publish(tick, t, compute, |m| {
                m.set(&d)?;
                m.planner_ns = planner_ns;
                m.planner_called = u32::from(called);
                Ok(())
            })?;
        }
    }
}

fn main() -> std::process::ExitCode {
    stem_runtime::exit_with_parent();
    let cli = Cli::parse();
    stem_runtime::main_of("supervisor", || run(&cli))
}
