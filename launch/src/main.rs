//! The `stem` command: validate, draw and run STEM scenarios (design 3.2).
//!
//! Exit codes: 0 the mission completed (or the command succeeded); 3 the mission ended
//! otherwise; 2 invalid input or usage, nothing run; 1 an internal failure.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use stem_cli::graph;

mod check;
mod echo;
mod figures;
mod launch;
mod mcaplog;
mod plot;
mod ps;
mod record;
mod replay;
mod scanlog;
mod show;
mod sim;
mod sweep;

/// Navigation stack for systems of tethered multicopters.
#[derive(Parser, Debug)]
#[command(name = "stem", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Validate a scenario file and print what it describes and every parameter in force.
    Check {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Print one value only (for scripts such as `launch/graph.sh`).
        #[arg(long, value_enum, conflicts_with = "json")]
        print: Option<Field>,
        /// Print the resolved scenario as JSON (obstacles, parameters in force, the MPC's
        /// bounds): what a stage in another language reads.
        #[arg(long)]
        json: bool,
    },
    /// Draw the world, the chain and the LiDAR readings of every sensor to a PNG.
    Show(show::ShowArgs),
    /// Run the mission in process (deterministic) and write the run directory.
    Sim(sim::SimArgs),
    /// Generate random scenarios, run them in parallel and write a safety table.
    Sweep(sweep::SweepArgs),
    /// Run the mission as a process graph over iceoryx2 and write the run directory.
    Launch(launch::LaunchArgs),
    /// Record a process graph started by hand (`launch/graph.sh`) into a run directory.
    Record(RecordArgs),
    /// Re-run the process graph of a recording with ROLE played back from it, and compare.
    Replay(replay::ReplayArgs),
    /// List the live runs of this user: their roles, PIDs and state.
    Ps(ps::PsArgs),
    /// Print the decoded messages of a live topic, or its rate and latency (--hz).
    Echo(echo::EchoArgs),
}

/// Arguments of `stem record`.
#[derive(clap::Args, Debug)]
struct RecordArgs {
    /// Scenario file the graph runs.
    scenario: PathBuf,
    /// Run name of the graph (its `--run`).
    #[arg(long)]
    run: String,
    /// Run directory.
    #[arg(long)]
    out: PathBuf,
    /// Skip the plots.
    #[arg(long)]
    no_plots: bool,
    /// Do not write `run.mcap`.
    #[arg(long)]
    no_mcap: bool,
}

fn record(args: &RecordArgs) -> Result<u8, CliError> {
    let scenario = stem_core::scenario::Scenario::load(&args.scenario)
        .map_err(|e| CliError::Input(e.to_string()))?;
    let mut rec = record::Recorder::new(&scenario, &args.run, &args.out, false)?;
    rec.keep_records = !args.no_plots;
    if !args.no_mcap {
        let mcap = args.out.join("run.mcap");
        rec.log_to(mcaplog::RunLog::create(&scenario, Some(&mcap), None)?.0);
    }
    eprintln!("stem record: waiting for run `{}`", args.run);
    rec.run(
        std::time::Duration::from_secs(10),
        &mut |p| {
            if p.tick % 20 == 0 {
                eprintln!("tick {} {}", p.tick, p.phase);
            }
        },
        &mut |_| false,
    )?;
    let summary = rec.finish(!args.no_plots)?;
    Ok(sim::print_result(&summary, &scenario, &args.out))
}

/// A value `stem check --print` prints.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum Field {
    /// The scenario's name.
    Name,
    /// Nd.
    Drones,
    /// `true` when the ground station carries a LiDAR.
    GsLidar,
}

fn print_field(path: &std::path::Path, field: Field) -> Result<u8, CliError> {
    let s =
        stem_core::scenario::Scenario::load(path).map_err(|e| CliError::Input(e.to_string()))?;
    match field {
        Field::Name => println!("{}", s.name),
        Field::Drones => println!("{}", s.nd()),
        Field::GsLidar => println!("{}", s.lidar.ground_station),
    }
    Ok(0)
}

/// An error that ends the command, with its exit code.
#[derive(Debug)]
pub enum CliError {
    /// Invalid input or usage (exit 2): the message names the file, the place and the problem.
    Input(String),
    /// An internal failure (exit 1).
    Internal(String),
}

impl CliError {
    fn exit_code(&self) -> u8 {
        match self {
            CliError::Input(_) => 2,
            CliError::Internal(_) => 1,
        }
    }
}

impl std::fmt::Display for CliError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CliError::Input(m) | CliError::Internal(m) => f.write_str(m),
        }
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let result = match cli.command {
        Command::Check {
            scenario,
            print: Some(f),
            ..
        } => print_field(&scenario, f),
        Command::Check {
            scenario,
            json: true,
            ..
        } => check::json(&scenario),
        Command::Check { scenario, .. } => check::run(&scenario),
        Command::Show(args) => show::run(&args),
        Command::Sim(args) => sim::run(&args),
        Command::Sweep(args) => sweep::run(&args),
        Command::Launch(args) => launch::run(&args),
        Command::Record(args) => record(&args),
        Command::Replay(args) => replay::run(&args),
        Command::Ps(args) => ps::run(&args),
        Command::Echo(args) => echo::run(&args),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
