//! `stem-freespace`: the convex free-space estimate of every tether (3.14-3.31).
//!
//! Subscribes to `state`, every `scan/<sensor>` and `directive`; for tick k, once the state
//! and every scan of tick k are in (and, in lockstep, the directive of tick k-1, whose C*
//! decides the `d_emergency` shrink as in `stem sim`), runs the estimator `[freespace] method`
//! names ([`stem_core::freespace::estimator`]) and publishes `polytopes` (with each pair's LP
//! ellipse, for the record). In a real-time mode, a tick whose scans are not all in by half a
//! period after its state is skipped and counted: the MPC then falls back (3.4.4).

use clap::Parser;
use std::collections::BTreeMap;
use stem_core::Vec2;
use stem_core::freespace::Estimator;
use stem_core::scenario::Scenario;
use stem_core::sim::shrink_flags;
use stem_msgs::{DirectiveMsg, FLAG_HELD, PolytopesMsg, ScanMsg, StateMsg, topic};
use stem_runtime::stage::{ScanSet, drain_scans};
use stem_runtime::{
    Due, End, In, Late, Latency, Out, Policy, Result, StageArgs, Ticks, Wakeup, now_ns,
};

/// Free-space stage of the STEM process graph.
#[derive(Parser, Debug)]
#[command(name = "stem-freespace", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

/// The inputs of one tick.
#[derive(Default)]
struct Slot {
    /// Time and the drones' positions.
    state: Option<(f64, Vec<Vec2>)>,
    /// The previous tick was held: its directive may never come.
    held: bool,
    scans: ScanSet,
}

/// The subscribers.
struct Inputs {
    state: In<StateMsg>,
    directive: In<DirectiveMsg>,
    scans: Vec<In<ScanMsg>>,
}

/// The stage: the estimator and the C* of the latest directives.
struct FreeSpace {
    sc: Scenario,
    args: StageArgs,
    fs: Box<dyn Estimator>,
    /// How many scans a tick needs.
    sensors: usize,
    out: Out<PolytopesMsg>,
    /// The graph runs on a clock (in lockstep the polygons wait for the directive).
    realtime: bool,
    /// The C* of the latest directives by tick (the supervisor runs beside this stage, so
    /// the directive of tick k may be in before the polygons of tick k are computed: those
    /// use the one of tick k-1, as in `stem sim`).
    directives: BTreeMap<u64, Option<Vec<Vec2>>>,
}

impl stem_runtime::Stage for FreeSpace {
    type Slot = Slot;
    type Inputs = Inputs;
    const ROLE: &'static str = "freespace";

    fn wake_on(i: &Inputs, realtime: bool) -> Vec<&Wakeup> {
        // In lockstep the scans of tick k, which follow its state, wake this stage: the
        // directive it needs (that of tick k - 1) is in before the state of tick k is
        // published, so one wake-up fewer per tick while the LiDARs need the cores. In real
        // time the state's arrival starts the deadline, and the directive wakes it too.
        let mut l: Vec<&Wakeup> = i.scans.iter().map(In::listener).collect();
        if realtime {
            l.push(i.directive.listener());
        }
        l
    }

    fn state(i: &Inputs) -> &In<StateMsg> {
        &i.state
    }

    fn put_state(slot: &mut Slot, m: &StateMsg) {
        let positions = m.states().iter().map(|s| s.p).collect();
        slot.state = Some((m.header.t, positions));
        slot.held = m.flags & FLAG_HELD != 0;
    }

    fn drain(&mut self, i: &Inputs, ticks: &mut Ticks<Slot>, lat: &mut Latency) -> Result<()> {
        // A tick's scans are coming: the estimator's helper threads wake while the rest come in.
        self.fs.prepare();
        let role = Self::ROLE;
        i.directive.drain(|m, recv| {
            if self.realtime {
                lat.hop(m, role, recv);
            }
            self.directives.insert(m.header.tick, m.directive().targets);
        })?;
        drain_scans(&i.scans, ticks, lat, role, |s| &mut s.scans)
    }

    fn complete(&self, tick: u64, s: &Slot) -> bool {
        // In lockstep the polygons of tick k wait for the directive of tick k - 1, whose C*
        // decides the shrink (unless tick k - 1 was held: its directive may never come).
        let directive_tick = self.directives.keys().next_back().copied();
        s.state.is_some()
            && s.scans.all_in(self.sensors)
            && (self.realtime
                || tick == 0
                || s.held
                || directive_tick.is_some_and(|d| d + 1 >= tick))
    }

    fn step(&mut self, due: Due<Slot>) -> Result<Option<u64>> {
        let (tick, slot) = due.into_parts();
        let Some((t, positions)) = slot.state else {
            return Ok(None);
        };
        let (drone_scans, gs_scan) = slot.scans.split(self.sc.nd());
        let t0 = now_ns();
        // Directives older than the one of tick k-1 are no longer needed.
        while self.directives.len() > 1
            && self
                .directives
                .keys()
                .nth(1)
                .is_some_and(|&second| second < tick)
        {
            self.directives.pop_first();
        }
        let targets = self
            .directives
            .range(..tick)
            .next_back()
            .and_then(|(_, t)| t.as_deref());
        let shrink = shrink_flags(&positions, targets, self.sc.params.shrink_distance);
        let pairs = self.fs.compute(
            &positions,
            self.sc.ground_station,
            &drone_scans,
            gs_scan.as_ref(),
            &shrink,
        );
        let flags: Vec<_> = pairs.iter().map(|p| p.flags).collect();
        let insets: Vec<f64> = pairs.iter().map(|p| p.inset(self.fs.params())).collect();
        let ellipses = stem_core::sim::ellipse_rows(&pairs);
        let polygons: Vec<_> = pairs.into_iter().map(|p| p.polygon).collect();
        let compute = now_ns().saturating_sub(t0);
        self.args.maybe_stall(tick);
        self.out.publish(tick, t, compute, |m| {
            m.set(&polygons).map(|()| {
                for (j, f) in flags.iter().enumerate() {
                    m.set_flags(j, f.blocked, f.reduced, f.reading_violation);
                }
                for (j, d) in insets.iter().enumerate() {
                    m.set_inset(j, *d);
                }
                for (j, e) in ellipses.iter().enumerate() {
                    m.set_ellipse(j, *e);
                }
            })
        })?;
        Ok(Some(compute))
    }

    fn report(&mut self, _: End, ticks: &Ticks<Slot>) -> (u64, serde_json::Value) {
        let v = serde_json::json!({ "deadline_misses": ticks.misses() });
        (ticks.next_tick(), v)
    }
}

fn run(cli: &Cli) -> Result<()> {
    // Woken by every LiDAR's scan: batched, it drains several per wake-up instead of
    // preempting each LiDAR as it publishes (before its helper threads start, so they inherit it).
    stem_runtime::set_class(stem_runtime::SchedClass::Batch);
    let (sc, bus) = cli.stage.open("freespace")?;
    let inputs = Inputs {
        state: bus.subscriber(topic::STATE)?,
        directive: bus.subscriber(topic::DIRECTIVE)?,
        scans: stem_runtime::scan_inputs(&bus, &stem_runtime::sensors(&sc))?,
    };
    let period = cli.stage.rate.period(sc.params.ts);
    // In real time a tick whose scans are not all in by half a period is given up.
    let policy = Policy::paced(period, Late::Skip, |p| p / 2, |p| p / 4);
    let mut stage = FreeSpace {
        fs: stem_core::freespace::estimator(&sc),
        sensors: inputs.scans.len(),
        out: bus.publisher(topic::POLYTOPES)?,
        realtime: policy.realtime,
        directives: BTreeMap::new(),
        args: cli.stage.clone(),
        sc,
    };
    stem_runtime::drive(&bus, &inputs, &mut stage, policy)
}

fn main() -> std::process::ExitCode {
    stem_runtime::service(|_: &Cli| "freespace", run)
}
