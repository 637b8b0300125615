//! `stem-rogue`: a hostile publisher on a running graph. Once the run's state reaches tick
//! `--after`, it sends, on every topic the control loop reads, messages that the receive-side
//! checks of `shared/runtime` must drop: a forged role, a tick far ahead of the physics'
//! clock, NaN, a wrong Nd, a count beyond capacity, and well-formed messages from a second
//! publisher of a role whose own stage is alive. Every one of them, if acted on, would steer
//! the chain (references at the origin, an empty free space, a state from nowhere), so a run
//! that flies as `stem sim` does shows that none was. Used by `tests/tests/faults.rs` and the
//! fault table of the README; not a stage of any graph.

use clap::Parser;
use std::time::{Duration, Instant};
use stem_msgs::{
    DirectiveMsg, MAX_RAYS, PolytopesMsg, ReferenceMsg, ScanMsg, StateMsg, TickMsg, topic,
};
use stem_runtime::{Bus, Result, RuntimeError};

#[derive(Parser, Debug)]
#[command(
    name = "stem-rogue",
    about = "A hostile publisher on a running graph (tests)"
)]
struct Cli {
    /// The run to attack.
    #[arg(long)]
    run: String,
    /// The run's Nd (the forged messages are well formed for it unless said).
    #[arg(long)]
    nd: usize,
    /// Attack once the run's state reaches this tick.
    #[arg(long, default_value_t = 20)]
    after: u64,
    /// Rounds of attacks, one per state tick seen.
    #[arg(long, default_value_t = 3)]
    rounds: u64,
    /// Give up when the run has not reached `--after` within this many seconds.
    #[arg(long, default_value_t = 60.0)]
    timeout: f64,
}

/// Sends one round of forged messages at state tick `k`.
fn round(buses: &Buses, k: u64, nd: usize) -> Result<()> {
    let t = k as f64 * 0.1;
    let n = nd as u32;
    // A stranger stamping its own role on the references; the MPC's role: a tick far ahead,
    // NaN, and a well-formed reference from a second MPC.
    let references = [
        (&buses.stranger_reference, k, false),
        (&buses.reference, k + 1_000_000, false),
        (&buses.reference, k, true),
        (&buses.reference, k, false),
    ];
    for (out, tick, nan) in references {
        out.publish(tick, t, 0, |m: &mut ReferenceMsg| {
            m.nd = n;
            if nan {
                m.references[0] = [f64::NAN, 0.0];
            }
            Ok(())
        })?;
    }
    // The supervisor's role with the wrong Nd, and from a second supervisor.
    for nd in [n + 1, n] {
        buses.directive.publish(k, t, 0, |m: &mut DirectiveMsg| {
            m.nd = nd;
            Ok(())
        })?;
    }
    // The free space's role: far ahead, and more polygons than the run has.
    for (tick, count) in [(k + 1_000_000, n), (k, n + 5)] {
        buses
            .polytopes
            .publish(tick, t, 0, |m: &mut PolytopesMsg| {
                m.count = count;
                Ok(())
            })?;
    }
    // The physics' role: a clock far ahead and a state from a second physics.
    buses
        .clock
        .publish(k + 1_000_000, t, 0, |_: &mut TickMsg| Ok(()))?;
    buses.state.publish(k, t, 0, |m: &mut StateMsg| {
        m.nd = n;
        Ok(())
    })?;
    // A LiDAR's role: more rays than a scan holds.
    buses.scan.publish(k, t, 0, |m: &mut ScanMsg| {
        m.sensor = 1;
        m.rays = (MAX_RAYS + 1) as u32;
        Ok(())
    })?;
    Ok(())
}

struct Buses {
    stranger_reference: stem_runtime::Out<ReferenceMsg>,
    reference: stem_runtime::Out<ReferenceMsg>,
    directive: stem_runtime::Out<DirectiveMsg>,
    polytopes: stem_runtime::Out<PolytopesMsg>,
    clock: stem_runtime::Out<TickMsg>,
    state: stem_runtime::Out<StateMsg>,
    scan: stem_runtime::Out<ScanMsg>,
    // The nodes the ports live on.
    _nodes: Vec<Bus>,
}

fn run(cli: &Cli) -> Result<()> {
    let bus = |role: &str| Bus::new(&cli.run, role);
    // Wait on the physics' clock (not on `state`, whose subscribers the physics counts before
    // tick 0), and take the stages' roles only then (a node of the run's `physics` role before
    // the run starts would make `stem launch` refuse the run name).
    let stranger = bus("rogue")?;
    let clock_in = stranger.subscriber::<TickMsg>(topic::TICK)?;
    let start = Instant::now();
    let mut newest = None;
    while newest.is_none_or(|k| k < cli.after) {
        clock_in.drain(|m, _| newest = Some(m.header.tick))?;
        if start.elapsed().as_secs_f64() > cli.timeout {
            return Err(RuntimeError::Input(format!(
                "run `{}` did not reach tick {} within {} s",
                cli.run, cli.after, cli.timeout
            )));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let (mpc, supervisor, freespace, physics, lidar) = (
        bus("mpc")?,
        bus("supervisor")?,
        bus("freespace")?,
        bus("physics")?,
        bus("lidar-1")?,
    );
    let buses = Buses {
        stranger_reference: stranger.publisher(topic::REFERENCE)?,
        reference: mpc.publisher(topic::REFERENCE)?,
        directive: supervisor.publisher(topic::DIRECTIVE)?,
        polytopes: freespace.publisher(topic::POLYTOPES)?,
        clock: physics.publisher(topic::TICK)?,
        state: physics.publisher(topic::STATE)?,
        scan: lidar.publisher(&topic::scan(1))?,
        _nodes: vec![stranger, mpc, supervisor, freespace, physics, lidar],
    };
    let mut last = None;
    let mut rounds = 0;
    while rounds < cli.rounds {
        clock_in.drain(|m, _| newest = Some(m.header.tick))?;
        if let Some(k) = newest.filter(|&k| Some(k) != last) {
            round(&buses, k, cli.nd)?;
            eprintln!("stem-rogue: round {} sent at tick {k}", rounds + 1);
            last = Some(k);
            rounds += 1;
        } else if start.elapsed().as_secs_f64() > cli.timeout {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    stem_runtime::main_of("stem-rogue", || run(&cli))
}
