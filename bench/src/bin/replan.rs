//! Replanning with mapped obstacles (issue 18): the planner's time per replan when the map of
//! what the LiDARs have seen joins the known obstacles.
//!
//! `cargo run --release -p stem-bench --bin replan -- [--seeds 1..100] [--drones 3,5,10]
//! [--min-mapped 30]`. For every generated world (`stem_core::sweep::generate`, scenario 0 of
//! each seed and chain length), every LiDAR (the drones' and the GS's) scans the true world
//! from the initial chain and from the chain moved in 15 steps towards the first target (the
//! leader all the way, the others a share), the readings go
//! into a [`SeenMap`] (known obstacles mapped too, so that the replan carries as many obstacles
//! as a world can give), and the supervisor's replan query (the fewest free drones, 3.53, the
//! known and the nearest `MAX_MAPPED` mapped obstacles) is solved from the initial chain and
//! timed with the wall clock. The scans stop once the map gives `--min-mapped` obstacles;
//! worlds that never do are skipped. Prints p50, p99 and max over the replans,
//! release build.

use clap::Parser;
use std::time::Instant;
use stem_core::Vec2;
use stem_core::lidar::{GROUND_STATION_SENSOR, Lidar};
use stem_core::map::{Chain, MAX_MAPPED, MapConfig, SeenMap, ellipse_row};
use stem_core::sim::{Percentiles, answer, collect_hits, planner_config};
use stem_core::supervisor::PlanRequest;
use stem_core::sweep::generate;

#[derive(Parser, Debug)]
#[command(
    name = "replan",
    about = "Planner time per replan with mapped obstacles"
)]
struct Cli {
    /// First and last seed, `A..B`.
    #[arg(long, default_value = "1..100")]
    seeds: String,
    /// Chain lengths.
    #[arg(long, value_delimiter = ',', default_value = "3,5,10")]
    drones: Vec<usize>,
    /// Fewest mapped obstacles a replan must carry to be timed.
    #[arg(long, default_value_t = 30)]
    min_mapped: usize,
    /// Compute every clearance row of the planner at every iterate
    /// (`PlannerConfig::lazy_rows = false`), to time what the lazy rows save.
    #[arg(long)]
    eager_rows: bool,
    /// Print one line per replan to stderr: seed, time, the count that answered, and per
    /// count solved the time, the starts and the SQP iterations (and whether a necessary
    /// condition defers it: the replan solves it only if no count reaches the target).
    #[arg(long)]
    detail: bool,
    /// Write every replan's `SolveResult` (the replan of 3.53 with the mapped obstacles, solved
    /// once more after the timing) to this file, one JSON line per replan with the
    /// configuration's bits, to compare the planner's answers before and after a change.
    #[arg(long)]
    results: Option<std::path::PathBuf>,
}

/// One line of `--results`: the seed, the chain length and the replan's result, with the
/// configuration's and the cost's bits so that equal lines mean bit-identical results.
fn result_line(
    nd: usize,
    seed: u64,
    cfg: &stem_core::planner::PlannerConfig,
    q: &PlanRequest,
) -> String {
    let c = stem_core::sim::with_mapped(cfg, &q.mapped);
    let r = stem_core::planner::plan_replan(&c, &q.current, q.target);
    let bits: Vec<String> = r
        .configuration
        .iter()
        .map(|p| format!("{:016x}:{:016x}", p.x.to_bits(), p.y.to_bits()))
        .collect();
    serde_json::json!({
        "nd": nd,
        "seed": seed,
        "result": r,
        "bits": bits,
        "cost_bits": format!("{:016x}", r.cost.to_bits()),
    })
    .to_string()
}

/// Every count `NF = 1..=Nd` of `q` solved alone: its time, starts and SQP iterations.
fn per_count(cfg: &stem_core::planner::PlannerConfig, q: &PlanRequest) -> String {
    let c = stem_core::sim::with_mapped(cfg, &q.mapped);
    let mut out = Vec::new();
    for free in 1..=q.current.len() {
        let req = stem_core::planner::SolveRequest {
            current: q.current.clone(),
            target: q.target,
            free,
        };
        let t0 = Instant::now();
        let cannot = stem_core::planner::leader_cannot_reach(&c, &req)
            || stem_core::planner::one_bend_cannot_reach(&c, &req)
            || stem_core::planner::end_link_cannot_reach(&c, &req)
            || stem_core::planner::rest_cannot_go_around(&c, &req)
            || stem_core::planner::chain_too_short(&c, &req);
        let test_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t0 = Instant::now();
        let (r, reports) = stem_core::planner::plan_with_report(&c, &req);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let iters: usize = reports.iter().map(|r| r.iterations).sum();
        let pinned = reports.iter().filter(|r| r.pinned).count();
        out.push(format!(
            "[{free}: {ms:.1} ms, {} starts ({pinned} pinned), {iters} SQP iterations{}{}]",
            reports.len(),
            if cannot {
                format!(", cannot reach ({test_ms:.2} ms test): deferred")
            } else {
                String::new()
            },
            if r.solved_on_target() {
                ", on target"
            } else {
                ""
            },
        ));
        if r.solved_on_target() {
            break;
        }
    }
    out.join(" ")
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let Some((a, b)) = cli
        .seeds
        .split_once("..")
        .and_then(|(a, b)| Some((a.parse::<u64>().ok()?, b.parse::<u64>().ok()?)))
    else {
        eprintln!("replan: --seeds must be A..B, got {}", cli.seeds);
        return std::process::ExitCode::from(2);
    };
    let mut results = Vec::new();
    println!(
        "{:>4} {:>8} {:>8} {:>9} {:>9} {:>9} {:>8}",
        "Nd", "replans", "mapped", "p50 ms", "p99 ms", "max ms", "solved"
    );
    for &nd in &cli.drones {
        let mut times = Vec::new();
        let (mut mapped_total, mut solved) = (0usize, 0usize);
        for seed in a..=b {
            let g = generate(seed, 0, nd);
            let Ok(text) = g.to_toml() else { continue };
            let Ok(sc) = stem_core::scenario::Scenario::from_toml_str(&text, "generated") else {
                continue;
            };
            let world = sc.all_obstacles();
            let lidar = Lidar::new(&sc.lidar);
            // Every obstacle seen is mapped, known ones too (the planner then avoids them
            // twice): the most obstacles a replan of this world could carry.
            let mut map = SeenMap::new(MapConfig::from_scenario(&sc), Vec::new());
            let target = sc.targets[0];
            let chain = sc.initial.clone();
            let mut mapped = Vec::new();
            for step in 0..16 {
                // The chain moved a little further towards the target (leader first).
                let f = step as f64 / 15.0;
                let moved: Vec<Vec2> = sc
                    .initial
                    .iter()
                    .enumerate()
                    .map(|(i, p)| p + (target - p) * f * (nd - i) as f64 / nd as f64)
                    .collect();
                let scans: Vec<_> = moved
                    .iter()
                    .enumerate()
                    .map(|(i, p)| lidar.scan(*p, &world, step, i + 1))
                    .collect();
                let gs = lidar.scan(sc.ground_station, &world, step, GROUND_STATION_SENSOR);
                map.add(&collect_hits(&scans, Some(&gs)));
                mapped = map.obstacles_near(
                    &Chain {
                        drones: &chain,
                        ground_station: sc.ground_station,
                    },
                    &[chain[0], target],
                    MAX_MAPPED,
                );
                if mapped.len() >= cli.min_mapped {
                    break;
                }
            }
            if mapped.len() < cli.min_mapped {
                continue;
            }
            let mut cfg = planner_config(&sc);
            cfg.lazy_rows = !cli.eager_rows;
            let q = PlanRequest {
                current: chain,
                target,
                replan: true,
                mapped: mapped.iter().map(ellipse_row).collect(),
            };
            let t0 = Instant::now();
            let ans = answer(&cfg, &q);
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            times.push(ms);
            if cli.detail {
                eprintln!(
                    "Nd {nd} seed {seed}: {ms:.1} ms, {} mapped, NF {} solved {}, per count: {}",
                    mapped.len(),
                    ans.free,
                    ans.solved,
                    per_count(&cfg, &q)
                );
            }
            if cli.results.is_some() {
                results.push(result_line(nd, seed, &cfg, &q));
            }
            mapped_total += mapped.len();
            solved += usize::from(ans.solved);
        }
        if times.is_empty() {
            println!(
                "{nd:>4} {:>8} (no world mapped {} obstacles)",
                0, cli.min_mapped
            );
            continue;
        }
        let p = Percentiles::of(&times);
        println!(
            "{nd:>4} {:>8} {:>8.1} {:>9.2} {:>9.2} {:>9.2} {:>8}",
            times.len(),
            mapped_total as f64 / times.len() as f64,
            p.p50,
            p.p99,
            p.max,
            solved
        );
    }
    if let Some(path) = &cli.results {
        let mut text = results.join("\n");
        text.push('\n');
        if let Err(e) = std::fs::write(path, text) {
            eprintln!("replan: cannot write {}: {e}", path.display());
            return std::process::ExitCode::FAILURE;
        }
    }
    std::process::ExitCode::SUCCESS
}
