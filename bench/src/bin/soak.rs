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

use std::path::PathBuf;
use std::process::ExitCode;
use stem_bench::soak::{Config, default_stem, run};

fn usage(msg: &str) -> ExitCode {
    eprintln!(
        "error: {msg}\nusage: soak --ticks N [--drones K] [--seed S] [--every M] [--warmup W] [--out DIR] [--json FILE] [--stem PATH] [--rss-tolerance-kb KB] [--rss-tolerance-pct PCT]"
    );
    ExitCode::from(2)
}

fn main() -> ExitCode {
    let mut ticks: u64 = 10_000;
    let mut drones: usize = 3;
    let mut seed: u64 = 1;
    let mut every: Option<u64> = None;
    let mut warmup: Option<u64> = None;
    let mut out = PathBuf::from("runs/soak");
    let mut json: Option<PathBuf> = None;
    let mut stem = default_stem();
    let mut tol_kb: u64 = 5120;
    let mut tol_pct: f64 = 10.0;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let flag = args[i].as_str();
        let Some(value) = args.get(i + 1) else {
            return usage(&format!("{flag} needs a value"));
        };
        let bad = || usage(&format!("{flag} {value}: not a valid value"));
        match flag {
            "--ticks" => match value.parse() {
                Ok(v) if v > 0 => ticks = v,
                _ => return bad(),
            },
            "--drones" => match value.parse() {
                Ok(v) if (1..=16).contains(&v) => drones = v,
                _ => return bad(),
            },
            "--seed" => match value.parse() {
                Ok(v) => seed = v,
                _ => return bad(),
            },
            "--every" => match value.parse() {
                Ok(v) if v > 0 => every = Some(v),
                _ => return bad(),
            },
            "--warmup" => match value.parse() {
                Ok(v) => warmup = Some(v),
                _ => return bad(),
            },
            "--rss-tolerance-kb" => match value.parse() {
                Ok(v) => tol_kb = v,
                _ => return bad(),
            },
            "--rss-tolerance-pct" => match value.parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => tol_pct = v,
                _ => return bad(),
            },
            "--out" => out = PathBuf::from(value),
            "--json" => json = Some(PathBuf::from(value)),
            "--stem" => stem = PathBuf::from(value),
            _ => return usage(&format!("unknown flag {flag}")),
        }
        i += 2;
    }
    let cfg = Config {
        ticks,
        drones,
        seed,
        every: every.unwrap_or((ticks / 20).max(1)),
        warmup: warmup.unwrap_or(ticks / 10),
        out,
        stem,
        rss_tolerance_kb: tol_kb,
        rss_tolerance_pct: tol_pct,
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
    if let Some(path) = json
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
