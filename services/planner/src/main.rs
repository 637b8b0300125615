//! `stem-planner`: the offline problems (3.3-3.13) and replanning with the fewest free drones
//! (3.53-3.58), served over iceoryx2 request-response (`plan`). It does not tick: it answers
//! each request of the supervisor with the planner `[planner] method` names
//! ([`stem_core::planner::for_scenario`], the one `stem sim` calls), and exits when the run
//! ends (the physics' end-of-run report). It does not subscribe to `state`: a state wake-up
//! every tick would take a core from the LiDARs.

use clap::Parser;
use stem_msgs::{ReportMsg, topic};
use stem_runtime::{POLL, Result, RuntimeError, StageArgs, Wake, wait, waitset};

/// Planner stage of the STEM process graph.
#[derive(Parser, Debug)]
#[command(name = "stem-planner", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn run(cli: &Cli) -> Result<()> {
    let role = "planner";
    let (sc, bus) = cli.stage.open(role)?;
    let server = bus.plan_server()?;
    let report = bus.subscriber::<ReportMsg>(topic::REPORT)?;
    let planner = stem_core::planner::for_scenario(&sc);
    let ws = waitset()?;
    let attach_err = |e| RuntimeError::ipc(format!("{role}: attach"), e);
    let _g1 = ws
        .attach_notification(server.listener())
        .map_err(attach_err)?;
    let _g2 = ws
        .attach_notification(report.listener())
        .map_err(attach_err)?;
    let mut stalled = false;
    loop {
        if wait(&ws, POLL)? == Wake::Stop {
            return Ok(());
        }
        // The run has ended when the physics reports (a bridge of a multi-host graph may
        // report a link fault while the run goes on).
        let mut ended = false;
        report.drain(|m, _| ended |= m.header.role() == "physics")?;
        server.serve(&mut |tick, q| {
            // `--stall planner@TICK:MS`: the planner does not tick, so the first request of
            // tick TICK or later is answered MS late (once).
            if let Some(s) = cli.stage.stall.filter(|s| !stalled && tick >= s.tick) {
                stalled = true;
                cli.stage.maybe_stall(s.tick);
            }
            planner.answer(q)
        })?;
        if ended {
            return Ok(());
        }
    }
}

fn main() -> std::process::ExitCode {
    stem_runtime::service(|_: &Cli| "planner", run)
}
