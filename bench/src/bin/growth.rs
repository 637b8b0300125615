//! How the stack's time grows with the chain and the LiDAR resolution (issue 23).
//!
//! `cargo run --release -p stem-bench --bin growth -- [--nds 1,2,3,5,8,10,12,16]
//! [--rays 360,720,1440] [--ticks 200] [--repeats K] [--json FILE] [--plot FILE.png]`. For every Nd and ray
//! count it generates the soak mission (thesis world, Nd drones, targets the chain can reach;
//! [`stem_bench::soak::scenario_text_with`]), flies it with `stem sim` (the in-process loop,
//! the same stage code as the graph) and takes the median per tick of each stage's time from
//! `ticks.jsonl`: the free space (per tick and per pair), the MPC, the supervisor, the planner,
//! the LiDARs and the whole tick. It fits the exponent of each in Nd (least squares of log time
//! on log Nd over Nd >= 3) and in the rays (over the ray counts, per Nd), prints the table and
//! draws time against Nd, one line per ray count. Release build; build the binaries first
//! (`cargo build --release --workspace --bins`).

use clap::Parser;
use plotters::prelude::*;
use serde_json::{Value, json};
use std::path::PathBuf;
use std::process::{Command, ExitCode};
use stem_bench::soak;
use stem_core::sim::Percentiles;

#[derive(Parser, Debug)]
#[command(name = "growth", about)]
struct Cli {
    /// Chain lengths Nd.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,5,8,10,12,16")]
    nds: Vec<usize>,
    /// LiDAR rays per scan.
    #[arg(long, value_delimiter = ',', default_value = "360,720,1440")]
    rays: Vec<usize>,
    /// Ticks of each run.
    #[arg(long, default_value_t = 200)]
    ticks: u64,
    /// Working directory (scenarios and run directories).
    #[arg(long, default_value = "target/growth")]
    work: PathBuf,
    /// Also write the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Draw tick and free-space time against Nd to this PNG.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Fly every cell this many times, in rounds over all the cells (so that a slow spell of
    /// the machine spreads over them), and keep the median of each stage's medians.
    #[arg(long, default_value_t = 1)]
    repeats: usize,
}

/// The stages whose median per tick is taken (`ticks.jsonl` `times_ms` keys).
const STAGES: [&str; 6] = ["tick", "freespace", "mpc", "supervisor", "planner", "lidar"];

/// Least-squares slope of log y on log x (points with y > 0).
fn exponent(points: &[(f64, f64)]) -> f64 {
    let p: Vec<(f64, f64)> = points
        .iter()
        .filter(|(x, y)| *x > 0.0 && *y > 0.0)
        .map(|(x, y)| (x.ln(), y.ln()))
        .collect();
    let n = p.len() as f64;
    if p.len() < 2 {
        return f64::NAN;
    }
    let (mx, my) = (
        p.iter().map(|q| q.0).sum::<f64>() / n,
        p.iter().map(|q| q.1).sum::<f64>() / n,
    );
    let sxy: f64 = p.iter().map(|q| (q.0 - mx) * (q.1 - my)).sum();
    let sxx: f64 = p.iter().map(|q| (q.0 - mx).powi(2)).sum();
    sxy / sxx
}

/// Medians (ms) of every stage of one run, and the free space per pair.
fn measure(cli: &Cli, nd: usize, rays: usize) -> Result<Value, String> {
    let stem = soak::default_stem();
    let dir = cli.work.join(format!("nd{nd}-r{rays}"));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let text = soak::mission_text(cli.ticks, nd, &format!("\n[lidar]\nrays = {rays}\n"))?;
    let sc = dir.join("scenario.toml");
    std::fs::write(&sc, text).map_err(|e| format!("{}: {e}", sc.display()))?;
    let out = dir.join("run");
    let o = Command::new(&stem)
        .arg("sim")
        .arg(&sc)
        .args(["--no-plots", "--no-mcap", "--out"])
        .arg(&out)
        .output()
        .map_err(|e| format!("{}: {e}", stem.display()))?;
    if !matches!(o.status.code(), Some(0 | 3)) {
        return Err(format!("stem sim: {}", String::from_utf8_lossy(&o.stderr)));
    }
    let ticks = std::fs::read_to_string(out.join("ticks.jsonl")).map_err(|e| e.to_string())?;
    let rows: Vec<Value> = ticks
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .map(|v| v["times_ms"].clone())
        .collect();
    let mut m = serde_json::Map::new();
    m.insert("nd".into(), nd.into());
    m.insert("rays".into(), rays.into());
    m.insert("ticks".into(), rows.len().into());
    for s in STAGES {
        let v: Vec<f64> = rows.iter().filter_map(|r| r[s].as_f64()).collect();
        m.insert(format!("{s}_ms"), Percentiles::of(&v).p50.into());
    }
    let fs = m["freespace_ms"].as_f64().unwrap_or(0.0);
    m.insert("freespace_pair_us".into(), (fs * 1e3 / nd as f64).into());
    Ok(Value::Object(m))
}

fn plot(path: &PathBuf, cli: &Cli, rows: &[Value]) -> Result<(), String> {
    static FONT: &[u8] = include_bytes!("../../../launch/assets/DejaVuSans.ttf");
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| "font".to_string())?;
    let root = BitMapBackend::new(path, (1100, 460)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (left, right) = root.split_horizontally(550);
    let max_nd = cli.nds.iter().copied().max().unwrap_or(16) as f64;
    let colors = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
    ];
    for (area, key, title) in [
        (&left, "tick_ms", "whole tick (stem sim), ms"),
        (&right, "freespace_ms", "free space per tick, ms"),
    ] {
        let top = rows
            .iter()
            .filter_map(|r| r[key].as_f64())
            .fold(0.0, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(52)
            .build_cartesian_2d(0.0..max_nd + 0.5, 0.0..top.max(0.1))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("drones Nd")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| e.to_string())?;
        for (k, &r) in cli.rays.iter().enumerate() {
            let c = colors[k % colors.len()];
            let pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|v| v["rays"] == r)
                .filter_map(|v| Some((v["nd"].as_f64()?, v[key].as_f64()?)))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(format!("{r} rays"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c));
            chart
                .draw_series(pts.iter().map(|p| Circle::new(*p, 3, c.filled())))
                .map_err(|e| e.to_string())?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE)
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

/// The cell of several runs: each stage's median (nearest rank) over the runs.
fn combine(runs: &[Value]) -> Value {
    let mut m = runs[0].as_object().cloned().unwrap_or_default();
    for s in STAGES
        .iter()
        .map(|s| format!("{s}_ms"))
        .chain(["freespace_pair_us".into()])
    {
        let v: Vec<f64> = runs.iter().filter_map(|r| r[&s].as_f64()).collect();
        if !v.is_empty() {
            m.insert(s, Percentiles::rank(&v, 0.5).into());
        }
    }
    m.insert("repeats".into(), runs.len().into());
    Value::Object(m)
}

fn run(cli: &Cli) -> Result<(), String> {
    let cells: Vec<(usize, usize)> = cli
        .nds
        .iter()
        .flat_map(|&nd| cli.rays.iter().map(move |&r| (nd, r)))
        .collect();
    let mut runs: Vec<Vec<Value>> = vec![Vec::new(); cells.len()];
    for round in 0..cli.repeats.max(1) {
        for (&(nd, r), cell) in cells.iter().zip(&mut runs) {
            eprintln!("growth: round {}, Nd = {nd}, {r} rays ...", round + 1);
            cell.push(measure(cli, nd, r)?);
        }
    }
    let rows: Vec<Value> = runs.iter().map(|c| combine(c)).collect();
    println!(
        "{:>3} {:>5} {:>6} {:>9} {:>9} {:>11} {:>8} {:>9} {:>9} {:>8}",
        "Nd",
        "rays",
        "ticks",
        "tick ms",
        "fs ms",
        "fs/pair µs",
        "mpc ms",
        "superv ms",
        "planner",
        "lidar"
    );
    for v in &rows {
        let g = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{:>3} {:>5} {:>6} {:>9.3} {:>9.3} {:>11.1} {:>8.3} {:>9.3} {:>9.3} {:>8.3}",
            v["nd"].as_u64().unwrap_or(0),
            v["rays"].as_u64().unwrap_or(0),
            v["ticks"].as_u64().unwrap_or(0),
            g("tick_ms"),
            g("freespace_ms"),
            g("freespace_pair_us"),
            g("mpc_ms"),
            g("supervisor_ms"),
            g("planner_ms"),
            g("lidar_ms")
        );
    }
    // Exponents: in Nd over Nd >= 3 per ray count; in rays per Nd.
    let mut fits = Vec::new();
    for s in STAGES {
        let key = format!("{s}_ms");
        for &r in &cli.rays {
            let pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|v| v["rays"] == r && v["nd"].as_u64() >= Some(3))
                .filter_map(|v| Some((v["nd"].as_f64()?, v[&key].as_f64()?)))
                .collect();
            fits.push(json!({"stage": s, "in": "nd", "rays": r, "exponent": exponent(&pts)}));
        }
        for &nd in &cli.nds {
            let pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|v| v["nd"] == nd)
                .filter_map(|v| Some((v["rays"].as_f64()?, v[&key].as_f64()?)))
                .collect();
            fits.push(json!({"stage": s, "in": "rays", "nd": nd, "exponent": exponent(&pts)}));
        }
    }
    println!("\nfitted exponents (time ~ Nd^e over Nd >= 3; time ~ rays^e)");
    for s in ["tick", "freespace", "mpc"] {
        let line: Vec<String> = fits
            .iter()
            .filter(|f| f["stage"] == s)
            .map(|f| {
                let at = if f["in"] == "nd" {
                    format!("Nd @{} rays", f["rays"])
                } else {
                    format!("rays @Nd {}", f["nd"])
                };
                format!("{at}: {:.2}", f["exponent"].as_f64().unwrap_or(f64::NAN))
            })
            .collect();
        println!("{s:>10}: {}", line.join(", "));
    }
    if let Some(p) = &cli.json {
        let doc =
            json!({"rows": rows, "fits": fits, "command": std::env::args().collect::<Vec<_>>()});
        std::fs::write(
            p,
            serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?,
        )
        .map_err(|e| format!("{}: {e}", p.display()))?;
    }
    if let Some(p) = &cli.plot {
        plot(p, cli, &rows)?;
        eprintln!("growth: wrote {}", p.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("growth: {e}");
            ExitCode::FAILURE
        }
    }
}
