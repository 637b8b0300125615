//! `stem-supervisor`: the mission (phases, path and goal indices, obstacle check, triangle
//! method and strategy choice, backtrack and exit conditions, termination).
//!
//! Subscribes to `state` and every `scan/<sensor>`; for tick k, once the state and every scan
//! of tick k are in, runs [`stem_core::supervisor::Supervisor::step`] (asking the planner over
//! request-response when it needs a configuration) and publishes `directive`. At the end it
//! publishes the phases on `report`.

use clap::Parser;
use std::time::Duration;
use stem_core::Vec2;
use stem_core::model::DroneState;
use stem_core::sim::collect_hits;
use stem_core::supervisor::{
    Observation, Outcome, PlanRequest, PlanResponse, Supervisor, SupervisorConfig,
};
use stem_msgs::{DirectiveMsg, FLAG_ABORTED, ScanMsg, StateMsg, topic};
use stem_runtime::stage::{ScanSet, drain_scans};
use stem_runtime::{
    Bus, Due, End, In, Late, Latency, Out, PlanClient, Policy, Result, RuntimeError, StageArgs,
    Ticks, Wakeup, now_ns,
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

/// The inputs of one tick.
#[derive(Default)]
struct Slot {
    state: Option<(f64, Vec<DroneState>)>,
    scans: ScanSet,
}

/// The subscribers.
struct Inputs {
    state: In<StateMsg>,
    scans: Vec<In<ScanMsg>>,
}

/// The stage: the mission, and the planner it asks.
struct Mission<'a> {
    cli: &'a Cli,
    bus: &'a Bus,
    nd: usize,
    /// How many scans a tick needs.
    sensors: usize,
    /// Each query's answer budget in real time (a tenth of the period); `None` in lockstep.
    budget: Option<Duration>,
    sup: Supervisor,
    planner: PlanClient,
    out: Out<DirectiveMsg>,
    /// The offline problem's time, ms (when it was solved here, not restored).
    offline_ms: Option<f64>,
}

impl stem_runtime::Stage for Mission<'_> {
    type Slot = Slot;
    type Inputs = Inputs;
    const ROLE: &'static str = "supervisor";

    fn wake_on(i: &Inputs, _realtime: bool) -> Vec<&Wakeup> {
        // In lockstep the scans, which follow the state, wake this stage (the state is in by
        // then): one wake-up fewer per tick while the LiDARs need the cores.
        i.scans.iter().map(In::listener).collect()
    }

    fn state(i: &Inputs) -> &In<StateMsg> {
        &i.state
    }

    fn put_state(slot: &mut Slot, m: &StateMsg) {
        slot.state = Some((m.header.t, m.states()));
    }

    fn drain(&mut self, i: &Inputs, ticks: &mut Ticks<Slot>, lat: &mut Latency) -> Result<()> {
        drain_scans(&i.scans, ticks, lat, Self::ROLE, |s| &mut s.scans)
    }

    fn complete(&self, _: u64, s: &Slot) -> bool {
        s.state.is_some() && s.scans.all_in(self.sensors)
    }

    fn step(&mut self, due: Due<Slot>) -> Result<Option<u64>> {
        let (tick, slot) = due.into_parts();
        let Some((t, states)) = slot.state else {
            return Ok(None);
        };
        let (drone_scans, gs_scan) = slot.scans.split(self.nd);
        let hits = collect_hits(&drone_scans, gs_scan.as_ref());
        let obs = Observation {
            tick,
            states: &states,
            hits: &hits,
        };
        let t0 = now_ns();
        let mut planner_ns = 0u64;
        let mut failure: Option<RuntimeError> = None;
        let (planner, bus, budget) = (&mut self.planner, self.bus, self.budget);
        let mut ask = |q: &PlanRequest| {
            let a = now_ns();
            let answer = match ask_planner(planner, bus, budget, tick, q) {
                Ok(a) => a,
                Err(e) => {
                    let msg = format!("planner: {e}");
                    failure = Some(e);
                    Some(unanswered(q, msg))
                }
            };
            planner_ns += now_ns().saturating_sub(a);
            answer
        };
        let d = self.sup.step_async(&obs, &mut ask);
        if let Some(e) = failure {
            return Err(e);
        }
        let compute = now_ns().saturating_sub(t0).saturating_sub(planner_ns);
        let called = planner_ns > 0 || d.phase == stem_core::supervisor::Phase::Planning;
        if let Some(p) = &self.cli.checkpoint {
            save(p, &self.sup.checkpoint())?;
        }
        self.cli.stage.maybe_stall(tick);
        self.out.publish(tick, t, compute, |m| {
            m.set(&d)?;
            m.planner_ns = planner_ns;
            m.planner_called = u32::from(called);
            Ok(())
        })?;
        Ok(Some(compute))
    }

    fn report(&mut self, end: End, _: &Ticks<Slot>) -> (u64, serde_json::Value) {
        if end.flags & FLAG_ABORTED != 0 {
            self.sup.stop(Outcome::Aborted, end.tick.saturating_sub(1));
        }
        let v = serde_json::json!({
            "outcome": self.sup.outcome(),
            "phases": self.sup.phases(),
            "map": self.sup.map_summary(),
            "offline_planner_ms": self.offline_ms,
        });
        (end.tick, v)
    }
}

/// A query the planner did not answer: not solved, the chain where it is.
fn unanswered(q: &PlanRequest, message: String) -> PlanResponse {
    PlanResponse {
        solved: false,
        configuration: q.current.clone(),
        free: 0,
        message,
    }
}

/// Asks the planner `q` for tick `tick`. In real time (`budget`) the planner answers
/// asynchronously: a query whose answer is not in within the budget leaves the chain holding
/// (phase `planning`; `None`) and is asked again on the next tick, so a slow plan never stalls
/// the tick. In lockstep the tick waits for the answer, as `stem sim` does.
fn ask_planner(
    planner: &mut PlanClient,
    bus: &Bus,
    budget: Option<Duration>,
    tick: u64,
    q: &PlanRequest,
) -> Result<Option<PlanResponse>> {
    match budget {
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
                Some(a.unwrap_or_else(|| unanswered(q, "planner: no answer (stopped)".into())))
            }),
    }
}

/// The mission, restored from `--checkpoint` when the file exists.
fn mission(cli: &Cli, cfg: SupervisorConfig) -> Result<Supervisor> {
    let Some(p) = cli.checkpoint.as_deref().filter(|p| p.is_file()) else {
        return Ok(Supervisor::new(cfg));
    };
    let text = std::fs::read_to_string(p)
        .map_err(|e| RuntimeError::Input(format!("{}: {e}", p.display())))?;
    let s = Supervisor::restore(cfg, &text)
        .map_err(|e| RuntimeError::Input(format!("{}: {e}", p.display())))?;
    eprintln!("supervisor: resuming the mission from {}", p.display());
    Ok(s)
}

/// The first problem is offline (3.3): solved from the initial configuration before the
/// directive's publisher opens, so the physics, which waits for it, starts tick 0 with the
/// answer in.
fn solve_offline(
    bus: &Bus,
    planner: &mut PlanClient,
    sup: &mut Supervisor,
    initial: &[Vec2],
) -> Result<Offline> {
    let Some(q) = sup.offline_request(initial) else {
        return Ok(Offline::NotNeeded);
    };
    let waiting = std::time::Instant::now();
    while bus.plan_servers()? < 1 {
        if bus.termination_requested() {
            return Ok(Offline::Stopped);
        }
        if waiting.elapsed() > Duration::from_secs(30) {
            return Err(RuntimeError::Failed(
                "supervisor: no planner server after 30 s".into(),
            ));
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
        None => return Ok(Offline::Stopped),
    }
    Ok(Offline::Solved(now_ns().saturating_sub(a) as f64 * 1e-6))
}

/// How the offline problem went.
enum Offline {
    /// Solved, in this many ms.
    Solved(f64),
    /// The mission asks none ([`Supervisor::offline_request`]).
    NotNeeded,
    /// Stopped (SIGTERM) while waiting.
    Stopped,
}

fn run(cli: &Cli) -> Result<()> {
    // Woken by every LiDAR's scan: batched, it drains several per wake-up instead of
    // preempting each LiDAR as it publishes.
    stem_runtime::set_class(stem_runtime::SchedClass::Batch);
    let (sc, bus) = cli.stage.open("supervisor")?;
    let inputs = Inputs {
        state: bus.subscriber(topic::STATE)?,
        scans: stem_runtime::scan_inputs(&bus, &stem_runtime::sensors(&sc))?,
    };
    let mut planner = bus.plan_client()?;
    let mut sup = mission(cli, SupervisorConfig::from_scenario(&sc))?;
    let offline_ms = match solve_offline(&bus, &mut planner, &mut sup, &sc.initial)? {
        Offline::Solved(ms) => Some(ms),
        Offline::NotNeeded => None,
        Offline::Stopped => return Ok(()),
    };
    let period = cli.stage.rate.period(sc.params.ts);
    // The supervisor has no deadline: it waits for the scans of every tick.
    let policy = Policy::paced(
        period,
        Late::Wait,
        |_| Duration::ZERO,
        |_| stem_runtime::POLL,
    );
    let mut stage = Mission {
        cli,
        bus: &bus,
        nd: sc.nd(),
        sensors: inputs.scans.len(),
        budget: period.map(|p| p / 10),
        sup,
        planner,
        out: bus.publisher(topic::DIRECTIVE)?,
        offline_ms,
    };
    stem_runtime::drive(&bus, &inputs, &mut stage, policy)
}

fn main() -> std::process::ExitCode {
    stem_runtime::service(|_: &Cli| "supervisor", run)
}
