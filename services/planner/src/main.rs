//! `stem-planner`: the offline problems (3.3-3.13) and replanning with the fewest free drones
//! (3.53-3.58), served over iceoryx2 request-response (`plan`). It does not tick: it answers
//! each request of the supervisor with [`stem_core::sim::answer`], the function `stem sim`
//! calls, and exits when the run ends.

use clap::Parser;
use stem_msgs::{StateMsg, topic};
use stem_runtime::{Bus, POLL, Result, RuntimeError, StageArgs, Wake, wait, waitset};

/// Planner stage of the STEM process graph.
#[derive(Parser, Debug)]
#[command(name = "stem-planner", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let role = "planner";
    let bus = Bus::new(&cli.stage.run, role)?;
    let server = bus.plan_server()?;
    let state = bus.subscriber::<StateMsg>(topic::STATE)?;
    let cfg = stem_core::sim::planner_config(&sc);
    let ws = waitset()?;
    let attach_err = |e| RuntimeError::Ipc(format!("{role}: attach: {e:?}"));
    let _g1 = ws
        .attach_notification(server.listener())
        .map_err(attach_err)?;
    let _g2 = ws
        .attach_notification(state.listener())
        .map_err(attach_err)?;
    let mut tick = 0u64;
    loop {
        if wait(&ws, POLL)? == Wake::Stop {
            return Ok(());
        }
        let mut done = false;
        state.drain(|m, _| {
            done |= m.done();
            tick = m.header.tick;
        })?;
        cli.stage.maybe_stall(tick);
        server.serve(&mut |q| stem_core::sim::answer(&cfg, q))?;
        if done {
            return Ok(());
        }
    }
}

fn main() -> std::process::ExitCode {
    stem_runtime::exit_with_parent();
    let cli = Cli::parse();
    stem_runtime::main_of("planner", || run(&cli))
}
