//! Soak of the process graph (issue 8, item 7): `stem launch` in lockstep over many ticks with
//! random targets one after another; resident memory and open descriptors of the launcher and
//! of every child, sampled every few ticks, must stay flat after the warm-up.
//!
//! ```text
//! cargo build --release --workspace --bins
//! target/release/soak --ticks 10000 [--drones 3] [--seed 1] [--every 500] [--warmup 1000]
//!                     [--out runs/soak] [--json FILE] [--stem target/release/stem]
//!                     [--rss-tolerance-kb 5120] [--rss-tolerance-pct 10]
//! ```
//!
//! Prints a table (start, after warm-up, end) and the problems; exit 0 when flat, 1 when not
//! (or the run ended early), 2 on a bad flag.

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use stem_bench::soak::{Config, default_stem, run};

#[derive(Parser, Debug)]
#[command(
    name = "soak",
    about = "Soak of the process graph: memory and descriptors stay flat"
)]
struct Cli {
    /// Ticks of the mission.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(1..))]
    ticks: u64,
    /// Chain length.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=16))]
    drones: u64,
    /// Seed of the random targets.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Sample every M ticks (default: a twentieth of the ticks).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    every: Option<u64>,
    /// Ticks of warm-up before the baseline (default: a tenth of the ticks).
    #[arg(long)]
    warmup: Option<u64>,
    /// Run directory.
    #[arg(long, default_value = "runs/soak")]
    out: PathBuf,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// The `stem` binary (default: next to this one).
    #[arg(long)]
    stem: Option<PathBuf>,
    /// Resident-memory growth allowed, kB (the larger of this and the percentage).
    #[arg(long = "rss-tolerance-kb", default_value_t = 5120)]
    rss_tolerance_kb: u64,
    /// Resident-memory growth allowed, per cent.
    #[arg(long = "rss-tolerance-pct", default_value_t = 10.0, value_parser = non_negative)]
    rss_tolerance_pct: f64,
}

fn non_negative(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("{s}: not a finite number >= 0")),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let ticks = cli.ticks;
    let cfg = Config {
        ticks,
        drones: cli.drones as usize,
        seed: cli.seed,
        every: cli.every.unwrap_or((ticks / 20).max(1)),
        warmup: cli.warmup.unwrap_or(ticks / 10),
        out: cli.out,
        stem: cli.stem.unwrap_or_else(default_stem),
        rss_tolerance_kb: cli.rss_tolerance_kb,
        rss_tolerance_pct: cli.rss_tolerance_pct,
    };
    eprintln!(
        "soak: {} ticks, {} drones, seed {}, sampling every {} ticks, warm-up {} ticks, run directory {}",
        cfg.ticks,
        cfg.drones,
        cfg.seed,
        cfg.every,
        cfg.warmup,
        cfg.out.display()
    );
    let report = match run(&cfg) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    print!("{}", report.table());
    if let Some(path) = cli.json
        && let Err(e) = std::fs::write(&path, report.json())
    {
        eprintln!("error: {}: {e}", path.display());
        return ExitCode::from(1);
    }
    let problems = report.check();
    if problems.is_empty() {
        println!(
            "flat: every process within max({} kB, {} %) of its resident memory after the warm-up, no descriptor more",
            cfg.rss_tolerance_kb, cfg.rss_tolerance_pct
        );
        ExitCode::SUCCESS
    } else {
        for p in &problems {
            println!("NOT FLAT: {p}");
        }
        ExitCode::from(1)
    }
}
