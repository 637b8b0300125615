//! `stem sim SCENARIO [--out DIR]`: the whole mission in process, deterministic.
//!
//! Writes the run directory of design 3.3 as the run goes: `ticks.jsonl` and `trajectory.csv`
//! are flushed every tick, so a crash loses at most the tick in progress; `summary.json` and
//! `plots/` at the end.
//!
//! With the tethered plant (`[plant] model = "tethered"`) every row of `trajectory.csv` also
//! carries tether `i` of drone `i` (the tether from drone `i` towards the ground station) and
//! the drone's mass: `tether_unwound,tether_span,tension,slack,winch_rate,winch_torque,mass`.
//! The control-oriented plant writes the contract columns only, as before.

use crate::CliError;
use crate::figures;
use crate::mcaplog::{RunLog, TickExtras};
use indicatif::{ProgressBar, ProgressStyle};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;
use stem_core::plant::Substep;
use stem_core::scenario::{PlantModel, Scenario};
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
    /// Do not write `run.mcap` (the run for Foxglove, written by default).
    #[arg(long)]
    pub no_mcap: bool,
    /// Serve the run live over the Foxglove WebSocket protocol on ADDR (default
    /// 127.0.0.1:8765; port 0 picks a free one) and pace the ticks in real time
    /// (`[params] ts` each), so that it can be watched as it flies.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live: Option<String>,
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
    let files = RunFiles {
        plots: !args.no_plots,
        progress: true,
        record_scans: args.record_scans,
        trajectory: true,
        mcap: !args.no_mcap,
    };
    let summary = run_with(&scenario, &out, files, args.live.as_deref())?;
    Ok(print_result(&summary, &scenario, &out))
}

/// Prints the one-line result of a run (stdout) and every safety invariant it broke
/// (stderr, `SAFETY violation: ...`); returns the exit code: 0 completed, 3 otherwise.
/// `stem sim`, `stem launch` and `stem record` all end with it.
pub fn print_result(summary: &Summary, scenario: &Scenario, out: &Path) -> u8 {
    println!(
        "{}: {} after {} ticks ({}); collisions {}; polygon violations {}; run directory {}",
        summary.scenario,
        summary.outcome.name(),
        summary.ticks,
        summary.message,
        summary.safety.collisions,
        summary.safety.polygon_violations.count,
        out.display()
    );
    for v in summary.safety.violations(&scenario.params) {
        eprintln!("SAFETY violation: {}: {v}", summary.scenario);
    }
    let m = &summary.mpc;
    if m.margin_phased_ticks > 0 {
        println!(
            "  d_margin phased in on {} ticks from tick {}: a pair was closer than d_min + \
             d_margin and asking for the whole margin at once was infeasible",
            m.margin_phased_ticks,
            m.first_margin_phased_tick.unwrap_or(0)
        );
    }
    for f in summary.faults.iter().filter(|f| !f.cause.is_empty()) {
        if f.dropped > 0 {
            eprintln!(
                "fault: {}: {} message{} {} dropped by {} (ticks {} to {}); none acted on",
                f.role,
                f.dropped,
                if f.dropped == 1 { "" } else { "s" },
                f.cause,
                f.dropped_by.join(", "),
                f.detected_tick,
                f.recovered_tick.unwrap_or(f.detected_tick)
            );
            continue;
        }
        let end = f.recovered_tick.map_or_else(
            || "never recovered".to_string(),
            |t| format!("recovered at tick {t}"),
        );
        eprintln!(
            "fault: {} at tick {}: {}; {end} after {} ticks",
            f.role, f.detected_tick, f.cause, f.held_ticks
        );
    }
    if summary.outcome == Outcome::Completed {
        0
    } else {
        3
    }
}

/// A file that cannot be created before the run starts (a bad `--out`): invalid input.
pub(crate) fn io_err(path: &Path, e: std::io::Error) -> CliError {
    CliError::Input(format!("{}: {e}", path.display()))
}

/// A write that failed once the run had started (a full disk, a removed directory): the run
/// stops there with exit 1 (issue 17), naming the file; what was written so far stays.
pub(crate) fn write_err(path: &Path, e: std::io::Error) -> CliError {
    CliError::Internal(format!(
        "{}: write failed: {e}; the run was stopped",
        path.display()
    ))
}

/// What [`run_to_dir`] writes besides `summary.json` and `ticks.jsonl`.
#[derive(Clone, Copy, Debug)]
pub struct RunFiles {
    /// `plots/`.
    pub plots: bool,
    /// A progress spinner on stderr.
    pub progress: bool,
    /// `scans.bin` (`--record-scans`).
    pub record_scans: bool,
    /// `run.mcap` (on unless `--no-mcap`).
    pub mcap: bool,
    /// `trajectory.csv` (every physics substep; sweeps leave it out unless asked).
    pub trajectory: bool,
}

/// Runs a scenario in process and writes the run directory. Used by `stem sim` and `stem sweep`.
pub fn run_to_dir(scenario: &Scenario, out: &Path, files: RunFiles) -> Result<Summary, CliError> {
    run_with(scenario, out, files, None)
}

/// [`run_to_dir`], and with `live` (`HOST:PORT`) serving the run live over the Foxglove
/// WebSocket protocol, one tick every `[params] ts` of wall time.
fn run_with(
    scenario: &Scenario,
    out: &Path,
    files: RunFiles,
    live: Option<&str>,
) -> Result<Summary, CliError> {
    let RunFiles {
        plots,
        progress,
        record_scans,
        trajectory,
        mcap,
    } = files;
    std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
    let mcap_path = out.join("run.mcap");
    let mut log = if mcap || live.is_some() {
        let (log, bound) = RunLog::create(scenario, mcap.then_some(mcap_path.as_path()), live)?;
        if let Some(bound) = bound {
            eprintln!(
                "stem sim: live on ws://{bound} (Foxglove: open connection, Foxglove WebSocket)"
            );
        }
        Some(log)
    } else {
        None
    };
    let pace = live.map(|_| (Instant::now(), scenario.params.ts));
    let ticks_path = out.join("ticks.jsonl");
    let traj_path = out.join("trajectory.csv");
    let mut ticks = BufWriter::new(File::create(&ticks_path).map_err(|e| io_err(&ticks_path, e))?);
    let mut traj: Box<dyn Write> = if trajectory {
        Box::new(BufWriter::new(
            File::create(&traj_path).map_err(|e| io_err(&traj_path, e))?,
        ))
    } else {
        Box::new(std::io::sink())
    };
    let tethered = scenario.plant.model == PlantModel::Tethered;
    let header = if tethered {
        format!("{CONTRACT_COLUMNS},{TETHER_COLUMNS}")
    } else {
        CONTRACT_COLUMNS.to_string()
    };
    writeln!(traj, "{header}").map_err(|e| io_err(&traj_path, e))?;

    let mut stack = Stack::new(scenario);
    let mut scan_log = if record_scans {
        Some(crate::scanlog::ScanLog::create(out)?)
    } else {
        None
    };
    {
        let tethers = stack.plant().tethers();
        let masses = stack.plant().masses();
        let first = Substep {
            t: 0.0,
            states: stack.states(),
            tethers: &tethers,
            masses: &masses,
        };
        write_rows(&mut traj, &first, true).map_err(|e| write_err(&traj_path, e))?;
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
        let mut on_substep = |sub: &Substep<'_>| {
            if io_error.is_some() {
                return;
            }
            if let Err(e) = write_rows(&mut traj, sub, false) {
                io_error = Some(write_err(&traj_path, e));
            }
        };
        let rec = stack.tick_observed(&clock, &mut on_substep);
        if let Some(e) = io_error.take() {
            return Err(e);
        }
        let line = serde_json::to_string(&rec).map_err(|e| CliError::Internal(e.to_string()))?;
        writeln!(ticks, "{line}").map_err(|e| write_err(&ticks_path, e))?;
        ticks.flush().map_err(|e| write_err(&ticks_path, e))?;
        traj.flush().map_err(|e| write_err(&traj_path, e))?;
        if let Some(log) = log.as_mut() {
            let (drones, gs) = stack.last_scans();
            let mut scans: Vec<(usize, stem_core::lidar::Scan)> = drones
                .iter()
                .enumerate()
                .map(|(i, s)| (i + 1, s.clone()))
                .collect();
            if let Some(g) = gs {
                scans.push((stem_core::lidar::GROUND_STATION_SENSOR, g.clone()));
            }
            log.tick(
                &rec,
                TickExtras {
                    scans,
                    pairs: stack.last_free_space(),
                    mpc: Some(stack.mpc().stats()),
                },
            )?;
        }
        if let Some((start, ts)) = pace {
            let due = start + std::time::Duration::from_secs_f64(ts * (rec.tick + 1) as f64);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        bar.set_position(rec.tick);
        bar.set_message(format!(
            "{} {}",
            rec.phase,
            stem_core::strategy::name_or_empty(&rec.strategy)
        ));
        records.push(rec);
    }
    bar.finish_and_clear();
    let summary = stack.summary();
    let summary_path = out.join("summary.json");
    let text =
        serde_json::to_string_pretty(&summary).map_err(|e| CliError::Internal(e.to_string()))?;
    std::fs::write(&summary_path, text + "\n").map_err(|e| write_err(&summary_path, e))?;
    if let Some(log) = log {
        log.finish(&summary, records.last().map_or(0.0, |r| r.t))?;
    }
    if plots {
        figures::write_all(scenario, &records, &summary, &out.join("plots"))?;
    }
    Ok(summary)
}

/// The contract columns of `trajectory.csv` (design 3.3), always first.
pub const CONTRACT_COLUMNS: &str = "t,drone,x,y,vx,vy";

/// The columns the tethered plant adds: tether `i` (drone `i` towards the ground station),
/// unwound length (m), span (m), tension (N), slack (0/1), paying-out rate (m/s), the torque of
/// its winch (N m; the winch of tether `i` is on drone `i + 1`, or on the GS for tether `Nd`),
/// and drone `i`'s mass (kg).
pub const TETHER_COLUMNS: &str =
    "tether_unwound,tether_span,tension,slack,winch_rate,winch_torque,mass";

/// One row per drone of one substep. `initial` writes the time as `0` (the contract's first
/// rows, unchanged from before the tethered plant).
pub fn write_rows(out: &mut impl Write, sub: &Substep<'_>, initial: bool) -> std::io::Result<()> {
    for (i, s) in sub.states.iter().enumerate() {
        if initial {
            write!(out, "0,")?;
        } else {
            write!(out, "{},", sub.t)?;
        }
        write!(out, "{},{},{},{},{}", i + 1, s.p.x, s.p.y, s.v.x, s.v.y)?;
        if let (Some(tt), Some(m)) = (sub.tethers.get(i), sub.masses.get(i)) {
            write!(
                out,
                ",{},{},{},{},{},{},{}",
                tt.unwound,
                tt.span,
                tt.tension,
                u8::from(tt.slack),
                tt.winch_rate,
                tt.winch_torque,
                m
            )?;
        }
        writeln!(out)?;
    }
    Ok(())
}
