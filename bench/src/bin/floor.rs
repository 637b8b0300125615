//! The transport floor: iceoryx2 ping-pong between two processes (event-driven and busy
//! polling) and a Unix-domain-socket ping-pong, over the payload sizes of the graph's messages.
//! See [`stem_bench::floor`] for what is measured.
//!
//! `cargo run --release -p stem-bench --bin floor -- [--samples N] [--warmup N] [--json FILE]`

use clap::Parser;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use stem_bench::Machine;
use stem_bench::floor::{self, HopStats, Mode, Options, Payload};

/// Transport floor of the process graph.
#[derive(Parser, Debug)]
#[command(name = "floor")]
struct Cli {
    /// Hops measured per mode and payload.
    #[arg(long, default_value_t = 5000)]
    samples: usize,
    /// Exchanges before the measured ones.
    #[arg(long, default_value_t = 200)]
    warmup: usize,
    /// Pause before each measured exchange, µs (0: back to back; a tick's order puts both
    /// processes to sleep between hops, as the graph's stages are).
    #[arg(long, default_value_t = 0)]
    gap_us: u64,
    /// Modes to run (default: event, busy, uds).
    #[arg(long, value_delimiter = ',')]
    modes: Option<Vec<String>>,
    /// Writes the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Serialize)]
struct Row {
    payload: Payload,
    modes: BTreeMap<&'static str, HopStats>,
}

#[derive(Serialize)]
struct Report {
    machine: Machine,
    command: String,
    samples: usize,
    warmup: usize,
    rows: Vec<Row>,
}

fn main() -> ExitCode {
    if let Some(code) = floor::serve_pong_if_asked() {
        return code;
    }
    let cli = Cli::parse();
    let modes: Vec<Mode> = match &cli.modes {
        None => Mode::ALL.to_vec(),
        Some(names) => {
            let mut out = Vec::new();
            for n in names {
                match Mode::ALL.into_iter().find(|m| m.name() == n) {
                    Some(m) => out.push(m),
                    None => {
                        eprintln!("floor: unknown mode `{n}` (event, busy, uds)");
                        return ExitCode::from(2);
                    }
                }
            }
            out
        }
    };
    let opts = Options {
        samples: cli.samples.max(1),
        warmup: cli.warmup,
        gap: std::time::Duration::from_micros(cli.gap_us),
    };
    let machine = Machine::detect();
    println!("machine: {}", machine.line());
    println!(
        "one hop = (round trip - pong turnaround) / 2, {} samples per cell, µs",
        opts.samples
    );
    println!();
    println!("| payload | bytes | mode | p50 | p90 | p99 | max |");
    println!("|---|---:|---|---:|---:|---:|---:|");
    let mut rows = Vec::new();
    for payload in floor::payloads() {
        let mut cells = BTreeMap::new();
        for &mode in &modes {
            let s = match floor::measure(mode, payload.bytes, opts) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("floor: {} {}: {e}", payload.name, mode.name());
                    return ExitCode::from(1);
                }
            };
            println!(
                "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} |{}",
                payload.name,
                payload.bytes,
                mode.name(),
                s.p50_us,
                s.p90_us,
                s.p99_us,
                s.max_us,
                if s.lost > 0 {
                    format!(" ({} lost)", s.lost)
                } else {
                    String::new()
                }
            );
            cells.insert(mode.name(), s);
        }
        rows.push(Row {
            payload,
            modes: cells,
        });
    }
    if let Some(path) = &cli.json {
        let report = Report {
            machine,
            command: std::iter::once("floor".to_string())
                .chain(std::env::args().skip(1))
                .collect::<Vec<_>>()
                .join(" "),
            samples: opts.samples,
            warmup: opts.warmup,
            rows,
        };
        let text = match serde_json::to_string_pretty(&report) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("floor: {e}");
                return ExitCode::from(1);
            }
        };
        if let Err(e) = std::fs::write(path, text + "\n") {
            eprintln!("floor: {}: {e}", path.display());
            return ExitCode::from(1);
        }
    }
    ExitCode::SUCCESS
}
