//! `stem sim SCENARIO [--out DIR]`: the whole mission in process, deterministic.
//!
//! Writes the run directory of design 3.3 as the run goes: `ticks.jsonl` and `trajectory.csv`
//! are flushed every tick, so a crash loses at most the tick in progress; `summary.json` and
//! `plots/` at the end.

use crate::CliError;
use crate::figures;
use indicatif::{ProgressBar, ProgressStyle};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;
use stem_core::scenario::Scenario;
use stem_core::sim::{Clock, Stack, Summary, TickRecord};
use stem_core::supervisor::Outcome;

/// Arguments of `stem sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Run directory (default `runs/<name>-<time>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Skip the plots (faster, for sweeps and tests).
    #[arg(long)]
    pub no_plots: bool,
    /// Also write every LiDAR scan to `scans.jsonl` (for `stem-lidar-replay`).
    #[arg(long)]
    pub record_scans: bool,
}

/// Monotonic wall clock for stage times.
pub struct Monotonic(Instant);

impl Monotonic {
    /// A clock starting now.
    pub fn new() -> Self {
        Self(Instant::now())
    }
}

impl Default for Monotonic {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for Monotonic {
    fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}

/// Default run directory name: `runs/<name>-<unix seconds>`.
pub fn default_run_dir(name: &str) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    PathBuf::from("runs").join(format!("{name}-{secs}"))
}

/// Runs `stem sim`; returns the exit code (0 completed, 3 otherwise).
pub fn run(args: &SimArgs) -> Result<u8, CliError> {
    let scenario = Scenario::load(&args.scenario).map_err(|e| CliError::Input(e.to_string()))?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_run_dir(&scenario.name));
    let summary = run_to_dir(&scenario, &out, !args.no_plots, true, args.record_scans)?;
    println!(
        "{}: {} after {} ticks ({}); collisions {}; run directory {}",
        summary.scenario,
        summary.outcome.name(),
        summary.ticks,
        summary.message,
        summary.safety.collisions,
        out.display()
    );
    Ok(if summary.outcome == Outcome::Completed {
        0
    } else {
        3
    })
}

fn io_err(path: &Path, e: std::io::Error) -> CliError {
    CliError::Input(format!("{}: {e}", path.display()))
}

/// Runs a scenario in process and writes the run directory. Used by `stem sim` and `stem sweep`.
pub fn run_to_dir(
    scenario: &Scenario,
    out: &Path,
    plots: bool,
    progress: bool,
    record_scans: bool,
) -> Result<Summary, CliError> {
    std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
    let ticks_path = out.join("ticks.jsonl");
    let traj_path = out.join("trajectory.csv");
    let mut ticks = BufWriter::new(File::create(&ticks_path).map_err(|e| io_err(&ticks_path, e))?);
    let mut traj = BufWriter::new(File::create(&traj_path).map_err(|e| io_err(&traj_path, e))?);
    writeln!(traj, "t,drone,x,y,vx,vy").map_err(|e| io_err(&traj_path, e))?;

    let mut stack = Stack::new(scenario);
    let mut scan_log = if record_scans {
        Some(crate::scanlog::ScanLog::create(out)?)
    } else {
        None
    };
    for (i, s) in stack.states().iter().enumerate() {
        writeln!(traj, "0,{},{},{},{},{}", i + 1, s.p.x, s.p.y, s.v.x, s.v.y)
            .map_err(|e| io_err(&traj_path, e))?;
    }
    let clock = Monotonic::new();
    let bar = if progress {
        let b = ProgressBar::new(scenario.max_ticks);
        if let Ok(style) =
            ProgressStyle::with_template("{spinner} [{elapsed_precise}] tick {pos} {msg}")
        {
            b.set_style(style);
        }
        b
    } else {
        ProgressBar::hidden()
    };
    let mut records: Vec<TickRecord> = Vec::new();
    let mut io_error: Option<CliError> = None;
    while stack.finished().is_none() {
        if let Some(log) = scan_log.as_mut() {
            let (drones, gs) = stack.scans();
            for (i, s) in drones.iter().enumerate() {
                log.write(stack.ticks(), i + 1, s)?;
            }
            if let Some(s) = gs {
                log.write(stack.ticks(), stem_core::lidar::GROUND_STATION_SENSOR, &s)?;
            }
            log.flush()?;
        }
        let mut on_substep = |t: f64, states: &[stem_core::model::DroneState]| {
            if io_error.is_some() {
                return;
            }
            for (i, s) in states.iter().enumerate() {
                if let Err(e) = writeln!(
                    traj,
                    "{t},{},{},{},{},{}",
                    i + 1,
                    s.p.x,
                    s.p.y,
                    s.v.x,
                    s.v.y
                ) {
                    io_error = Some(io_err(&traj_path, e));
                }
            }
        };
        let rec = stack.tick(&clock, &mut on_substep);
        if let Some(e) = io_error.take() {
            return Err(e);
        }
        let line = serde_json::to_string(&rec).map_err(|e| CliError::Internal(e.to_string()))?;
        writeln!(ticks, "{line}").map_err(|e| io_err(&ticks_path, e))?;
        ticks.flush().map_err(|e| io_err(&ticks_path, e))?;
        traj.flush().map_err(|e| io_err(&traj_path, e))?;
        bar.set_position(rec.tick);
        bar.set_message(format!("{} {}", rec.phase, rec.strategy));
        records.push(rec);
    }
    bar.finish_and_clear();
    let summary = stack.summary();
    let summary_path = out.join("summary.json");
    let text =
        serde_json::to_string_pretty(&summary).map_err(|e| CliError::Internal(e.to_string()))?;
    std::fs::write(&summary_path, text + "\n").map_err(|e| io_err(&summary_path, e))?;
    if plots {
        figures::write_all(scenario, &records, &summary, &out.join("plots"))?;
    }
    Ok(summary)
}
