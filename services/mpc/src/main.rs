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
use stem_core::mpc::{MpcInput, PathFollower};
use stem_msgs::{DirectiveMsg, PolytopesMsg, ReferenceMsg, StateMsg, topic};
use stem_runtime::{
    Due, End, In, Late, Latency, Out, Policy, Result, StageArgs, Ticks, Wakeup, now_ns,
};

/// MPC stage of the STEM process graph.
#[derive(Parser, Debug)]
#[command(name = "stem-mpc", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

/// The inputs of one tick.
#[derive(Default)]
struct Slot {
    state: Option<(f64, Vec<DroneState>)>,
    /// The polygons, whether every one is safe, and their insets.
    polygons: Option<(Vec<ConvexPolygon>, bool, Vec<f64>)>,
    goals: Option<Vec<Vec2>>,
}

/// The subscribers.
struct Inputs {
    state: In<StateMsg>,
    polytopes: In<PolytopesMsg>,
    directive: In<DirectiveMsg>,
}

/// The stage: the path follower.
struct Mpc {
    args: StageArgs,
    mpc: Box<dyn PathFollower>,
    out: Out<ReferenceMsg>,
}

impl stem_runtime::Stage for Mpc {
    type Slot = Slot;
    type Inputs = Inputs;
    const ROLE: &'static str = "mpc";

    fn wake_on(i: &Inputs, _realtime: bool) -> Vec<&Wakeup> {
        // In lockstep the state is always in before the polygons and the directive that
        // follow from it, so only those wake this stage: one wake-up fewer per tick while the
        // LiDARs, woken by the same state, need the cores. In real time the state's arrival
        // starts the deadline.
        vec![i.polytopes.listener(), i.directive.listener()]
    }

    fn state(i: &Inputs) -> &In<StateMsg> {
        &i.state
    }

    fn put_state(slot: &mut Slot, m: &StateMsg) {
        slot.state = Some((m.header.t, m.states()));
    }

    fn drain(&mut self, i: &Inputs, ticks: &mut Ticks<Slot>, lat: &mut Latency) -> Result<()> {
        let role = Self::ROLE;
        i.polytopes.drain(|m, recv| {
            lat.hop(m, role, recv);
            if let Some(slot) = ticks.slot(m.header.tick) {
                slot.polygons = Some((m.polygons(), m.all_safe(), m.insets().to_vec()));
            }
        })?;
        i.directive.drain(|m, recv| {
            lat.hop(m, role, recv);
            if let Some(slot) = ticks.slot(m.header.tick) {
                slot.goals = Some(m.directive().goals);
            }
        })?;
        Ok(())
    }

    fn complete(&self, _: u64, s: &Slot) -> bool {
        s.state.is_some() && s.polygons.is_some() && s.goals.is_some()
    }

    fn step(&mut self, due: Due<Slot>) -> Result<Option<u64>> {
        let (tick, slot) = due.into_parts();
        let Some((t, states)) = slot.state else {
            return Ok(None);
        };
        let t0 = now_ns();
        let output = match (&slot.polygons, &slot.goals) {
            (Some((polygons, safe, insets)), Some(goals)) => self.mpc.step_checked(
                &MpcInput {
                    states: &states,
                    goals,
                    polygons,
                    insets,
                },
                *safe,
            ),
            // Late with inputs missing (counted by the driver): the shifted tail of the last
            // plan, which ends at rest inside its polygons.
            _ => self.mpc.fallback(&states),
        };
        let compute = now_ns().saturating_sub(t0);
        self.args.maybe_stall(tick);
        let stats = self.mpc.stats();
        self.out.publish(tick, t, compute, |m| {
            m.set(&output.references, &output.plan, output.outcome, stats)
        })?;
        Ok(Some(compute))
    }

    fn report(&mut self, _: End, ticks: &Ticks<Slot>) -> (u64, serde_json::Value) {
        let v = serde_json::json!({
            "mpc": self.mpc.stats(),
            "deadline_misses": ticks.misses(),
        });
        (ticks.last_stepped().unwrap_or(0), v)
    }
}

fn run(cli: &Cli) -> Result<()> {
    let (sc, bus) = cli.stage.open("mpc")?;
    let inputs = Inputs {
        state: bus.subscriber(topic::STATE)?,
        polytopes: bus.subscriber(topic::POLYTOPES)?,
        directive: bus.subscriber(topic::DIRECTIVE)?,
    };
    // In real time, when the polytopes or the directive of a tick are not in by 60 % of a
    // period after its state, the MPC falls back on the data it has.
    let period = cli.stage.rate.period(sc.params.ts);
    let policy = Policy::paced(period, Late::Fallback, |p| p * 6 / 10, |p| p / 8);
    let mut stage = Mpc {
        args: cli.stage.clone(),
        mpc: stem_core::mpc::path_follower(&sc),
        out: bus.publisher(topic::REFERENCE)?,
    };
    stem_runtime::drive(&bus, &inputs, &mut stage, policy)
}

fn main() -> std::process::ExitCode {
    stem_runtime::service(|_: &Cli| "mpc", run)
}
