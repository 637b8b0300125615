//! Exports the peer-comparison problems of a scenario (default `thesis-known`) as JSON, with
//! our solvers' times and objectives measured on the same data, and checks peer answers.
//!
//! `cargo run --release -p stem-bench --bin export-peers -- [--scenario NAME] [--tick K]
//! [--reps N] [--out DIR]` writes `DIR/planner.json` (the offline-planner NLP of the first
//! target) and `DIR/mpc.json` (the conic program of the first path-following tick at or after
//! K). `--verify FILE` instead reads the peers' planner answers (`[{"solver", "configuration"}]`)
//! and prints the exact check and cost of each ([`stem_core::planner::violations`]).

use clap::Parser;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::process::ExitCode;
use stem_bench::peers::{self, load_scenario};
use stem_core::Vec2;
use stem_core::planner::{configuration_cost, violations};

/// Export of the peer-comparison problems.
#[derive(Parser, Debug)]
#[command(name = "export-peers")]
struct Cli {
    /// Scenario of launch/scenarios/.
    #[arg(long, default_value = "thesis-known")]
    scenario: String,
    /// First tick considered for the MPC program.
    #[arg(long, default_value_t = 20)]
    tick: u64,
    /// Timed runs of each of our solves (median).
    #[arg(long, default_value_t = 50)]
    reps: usize,
    /// Output directory.
    #[arg(long, default_value = "bench/peers/data")]
    out: PathBuf,
    /// Checks the planner answers in this file instead of exporting.
    #[arg(long)]
    verify: Option<PathBuf>,
}

#[derive(Deserialize)]
struct Answer {
    solver: String,
    configuration: Vec<[f64; 2]>,
}

#[derive(Serialize)]
struct Checked {
    solver: String,
    cost: f64,
    admissible: bool,
    violations: Vec<String>,
}

fn write_json(path: &PathBuf, value: &impl Serialize) -> Result<(), String> {
    let text = serde_json::to_string(value).map_err(|e| e.to_string())?;
    std::fs::write(path, text + "\n").map_err(|e| format!("{}: {e}", path.display()))
}

fn run(cli: &Cli) -> Result<(), String> {
    let scenario = load_scenario(&cli.scenario)?;
    if let Some(file) = &cli.verify {
        let (cfg, req) = peers::planner_case(&scenario).ok_or("the scenario has no target")?;
        let text = std::fs::read_to_string(file).map_err(|e| format!("{}: {e}", file.display()))?;
        let answers: Vec<Answer> = serde_json::from_str(&text).map_err(|e| e.to_string())?;
        let mut out = Vec::new();
        for a in answers {
            let c: Vec<Vec2> = a
                .configuration
                .iter()
                .map(|p| Vec2::new(p[0], p[1]))
                .collect();
            if c.len() != req.current.len() {
                return Err(format!(
                    "{}: {} drones, expected {}",
                    a.solver,
                    c.len(),
                    req.current.len()
                ));
            }
            let v = violations(&cfg, &c, req.free);
            out.push(Checked {
                solver: a.solver,
                cost: configuration_cost(&cfg, &c, req.target),
                admissible: v.is_empty(),
                violations: v.iter().map(ToString::to_string).collect(),
            });
        }
        println!(
            "{}",
            serde_json::to_string(&out).map_err(|e| e.to_string())?
        );
        return Ok(());
    }
    std::fs::create_dir_all(&cli.out).map_err(|e| format!("{}: {e}", cli.out.display()))?;
    let planner =
        peers::planner_export(&scenario, cli.reps.min(20)).ok_or("the scenario has no target")?;
    eprintln!(
        "planner: {} starts, cost {:.4}, {:.0} µs per plan",
        planner.starts.len(),
        planner.ours.cost,
        planner.ours.time_us
    );
    write_json(&cli.out.join("planner.json"), &planner)?;
    let mpc = peers::mpc_export(&scenario, cli.tick, cli.reps)?;
    eprintln!(
        "mpc: tick {}, {} variables, {} rows ({} equalities, {} inequalities, {} cones), \
         objective {:.6}, step {:.0} µs, fresh SOCP {:.0} µs, fresh QP {:.0} µs",
        mpc.tick,
        mpc.program.n,
        mpc.program.m,
        mpc.program.zero,
        mpc.program.nonneg,
        mpc.program.soc.len(),
        mpc.ours.objective,
        mpc.ours.step_us,
        mpc.ours.fresh_socp_us,
        mpc.ours.fresh_qp_us
    );
    write_json(&cli.out.join("mpc.json"), &mpc)?;
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("export-peers: {e}");
            ExitCode::from(1)
        }
    }
}
