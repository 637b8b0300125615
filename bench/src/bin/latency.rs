//! The stage-latency benchmark (design 3.4):
//! `cargo run --release -p stem-bench --bin latency -- --ticks N --drones K [--rays R] [--runs R] [--json FILE]`.
//!
//! Runs the real process graph (`stem launch --rate lockstep --latency`) on a generated mission
//! of K drones that lasts N ticks, and prints, for each edge, the hop latency (receive time
//! minus publish stamp, CLOCK_MONOTONIC) next to the iceoryx2 floor measured in the same run on
//! the same machine with the same payload size and wake-up mode (a raw event-driven ping-pong
//! between two processes; busy polling and a Unix-socket ping-pong for contrast); each stage's
//! compute time; the end-to-end tick (state published to the reference received by the
//! plant); and the ticks per second of `stem sim` and of the graph on the same scenario.
//! Build the binaries first: `cargo build --release --workspace --bins`.

use clap::Parser;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Command, ExitCode};
use std::time::Instant;
use stem_bench::Machine;
use stem_bench::floor::{self, Mode, Options};
use stem_bench::soak;

/// Stage latencies of the process graph against the iceoryx2 floor.
#[derive(Parser, Debug)]
#[command(name = "latency", about)]
struct Cli {
    /// Ticks of the run.
    #[arg(long, default_value_t = 1000)]
    ticks: u64,
    /// Drones Nd (1..=16).
    #[arg(long, default_value_t = 3)]
    drones: usize,
    /// LiDAR rays per scan (at most 1440).
    #[arg(long, default_value_t = 360)]
    rays: usize,
    /// Ping-pong samples per floor measurement.
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// Also write the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Run this scenario file instead of a generated mission (`--ticks`, `--drones` and
    /// `--rays` then come from the file), e.g. `launch/scenarios/thesis-known.toml`.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Working directory for the scenario and the run directories.
    #[arg(long, default_value = "target/latency")]
    work: PathBuf,
    /// Runs of the graph: the tables are those of the run with the median tick p50, and one
    /// line per run shows the spread (a shared machine's numbers move from run to run).
    #[arg(long, default_value_t = 1)]
    runs: usize,
    /// Run without `run.mcap` (`stem launch --no-mcap`), to measure what the recording costs.
    #[arg(long)]
    no_mcap: bool,
    /// Swap a role of the graph (`stem launch --swap ROLE=CMD`), e.g.
    /// `--swap "lidar-2=.venv/bin/python python/stages/lidar.py"`.
    #[arg(long = "swap", value_name = "ROLE=CMD")]
    swap: Vec<String>,
}

/// Runs `stem <command> SCENARIO <args> --out OUT` (`launch` or `sim`): its summary and its
/// wall time. Exit 3 (a mission that did not complete) is a result, not a failure.
fn stem_run(
    stem: &std::path::Path,
    command: &str,
    sc: &std::path::Path,
    args: &[&str],
    out: &std::path::Path,
) -> Result<(Value, f64), String> {
    let t0 = Instant::now();
    let o = Command::new(stem)
        .arg(command)
        .arg(sc)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .map_err(|e| format!("{}: {e}", stem.display()))?;
    let secs = t0.elapsed().as_secs_f64();
    if !matches!(o.status.code(), Some(0 | 3)) {
        return Err(format!(
            "stem {command} failed: {}",
            String::from_utf8_lossy(&o.stderr)
        ));
    }
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).map_err(|e| e.to_string())?,
    )
    .map_err(|e| e.to_string())?;
    Ok((summary, secs))
}

fn f(v: &Value, k: &str) -> f64 {
    v.get(k).and_then(Value::as_f64).unwrap_or(0.0)
}
/// The `stem` binary next to this one, or what to do when it is missing.
fn stem_binary() -> Result<PathBuf, String> {
    let stem = soak::default_stem();
    if !stem.is_file() {
        return Err(format!(
            "{} is missing: run `cargo build --release --workspace --bins` first",
            stem.display()
        ));
    }
    Ok(stem)
}

/// The scenario file to run: `--scenario`, or a generated mission of `--ticks`, `--drones`
/// and `--rays` written into the working directory.
fn scenario_file(cli: &Cli) -> Result<PathBuf, String> {
    match &cli.scenario {
        Some(file) => {
            let parsed = stem_core::scenario::Scenario::load(file).map_err(|e| e.to_string())?;
            if parsed.nd() != cli.drones || parsed.lidar.rays != cli.rays {
                eprintln!(
                    "latency: {} has Nd = {} and {} rays; --drones and --rays do not apply",
                    file.display(),
                    parsed.nd(),
                    parsed.lidar.rays
                );
            }
            Ok(file.clone())
        }
        None => {
            let text = soak::mission_text(
                cli.ticks,
                cli.drones,
                &format!("\n[lidar]\nrays = {}\n", cli.rays),
            )?;
            let sc = cli.work.join("latency.toml");
            std::fs::write(&sc, text).map_err(|e| format!("{}: {e}", sc.display()))?;
            Ok(sc)
        }
    }
}

/// The graph on `sc`, lockstep, with latency records, `--runs` times: each run's summary and
/// wall time.
fn graph_runs(
    cli: &Cli,
    stem: &std::path::Path,
    sc: &std::path::Path,
    nd: usize,
) -> Result<Vec<(Value, f64)>, String> {
    let mut runs: Vec<(Value, f64)> = Vec::new();
    for r in 0..cli.runs.max(1) {
        eprintln!(
            "latency: the process graph on {}, Nd = {nd} (run {} of {}) ...",
            sc.display(),
            r + 1,
            cli.runs.max(1)
        );
        let swaps: Vec<&str> = cli
            .swap
            .iter()
            .flat_map(|s| ["--swap", s.as_str()])
            .collect();
        runs.push(stem_run(
            stem,
            "launch",
            sc,
            &[
                &["--rate", "lockstep", "--latency", "--no-plots"][..],
                if cli.no_mcap {
                    &["--no-mcap"][..]
                } else {
                    &[][..]
                },
                &swaps[..],
            ]
            .concat(),
            &cli.work.join(format!("graph-{}", r + 1)),
        )?);
    }
    Ok(runs)
}

/// The runs of the graph, the one whose tick p50 is the median kept whole.
struct GraphRuns {
    /// One line per run: tick p50 and p99, p99 without planning, real-time factor.
    lines: Vec<Value>,
    /// The index of the median run.
    median: usize,
    /// The median run's summary.
    summary: Value,
    /// The median run's wall time, s.
    wall_s: f64,
}

impl GraphRuns {
    /// Picks the median run of `runs` (tick period `ts`).
    fn of(mut runs: Vec<(Value, f64)>, ts: f64) -> Self {
        let p50_of = |v: &Value| f(&v["latency"]["tick"], "p50_us");
        let mut order: Vec<usize> = (0..runs.len()).collect();
        order.sort_by(|&a, &b| p50_of(&runs[a].0).total_cmp(&p50_of(&runs[b].0)));
        let median = order[order.len() / 2];
        let lines: Vec<Value> = runs
            .iter()
            .map(|(v, _)| {
                let t = &v["latency"]["tick"];
                json!({
                    "tick_p50_us": f(t, "p50_us"), "tick_p99_us": f(t, "p99_us"),
                    "without_planning_p99_us": f(&t["without_planning"], "p99_us"),
                    "real_time_factor": f(t, "ticks_per_s") * ts,
                })
            })
            .collect();
        let (summary, wall_s) = runs.swap_remove(median);
        Self {
            lines,
            median,
            summary,
            wall_s,
        }
    }
}

/// The iceoryx2 floor measured next to the graph's edges.
struct Floors {
    /// The edges of the graph (those into the recorder left out), by name.
    edges: Vec<Value>,
    /// Every mode's floor at every payload size an edge carries.
    by_bytes: BTreeMap<usize, Vec<(Mode, floor::HopStats)>>,
    /// The graph's mean tick, s (the gap of the idle floor).
    mean_tick: f64,
    /// The state's size, bytes (that of the idle floor).
    state_bytes: usize,
    /// The event floor with both processes asleep between hops.
    idle: floor::HopStats,
}

impl Floors {
    /// Measures the floor at the payload size of every edge of `lat` (the median run's
    /// latency records), and the idle floor.
    fn measure(cli: &Cli, lat: &Value) -> Result<Self, String> {
        let opts = Options {
            samples: cli.samples,
            warmup: 200,
            gap: std::time::Duration::ZERO,
        };
        let mut edges: Vec<Value> = lat["edges"].as_array().cloned().unwrap_or_default();
        edges.retain(|e| {
            let n = e["name"].as_str().unwrap_or("");
            !n.ends_with("->recorder")
        });
        edges.sort_by(|a, b| a["name"].as_str().cmp(&b["name"].as_str()));
        let mut by_bytes: BTreeMap<usize, Vec<(Mode, floor::HopStats)>> = BTreeMap::new();
        for e in &edges {
            let bytes = e["bytes"].as_u64().unwrap_or(0) as usize;
            if let std::collections::btree_map::Entry::Vacant(v) = by_bytes.entry(bytes) {
                eprintln!("latency: the floor at {bytes} bytes ...");
                v.insert(floor::measure_all(bytes, opts).map_err(|e| e.to_string())?);
            }
        }
        // The event floor with both processes asleep between hops for the graph's mean
        // tick, as the stages are: what waking an idle core costs here.
        let mean_tick = if f(&lat["tick"], "ticks_per_s") > 0.0 {
            1.0 / f(&lat["tick"], "ticks_per_s")
        } else {
            0.002
        };
        let idle_opts = Options {
            samples: (cli.samples / 4).max(50),
            warmup: 20,
            gap: std::time::Duration::from_secs_f64(mean_tick),
        };
        eprintln!(
            "latency: the event floor with {:.2} ms between hops ...",
            mean_tick * 1e3
        );
        // At the state's size: physics -> each LiDAR is the hop that wakes stages asleep
        // since the last tick.
        let state_bytes = edges
            .iter()
            .find(|e| {
                e["name"]
                    .as_str()
                    .is_some_and(|n| n.starts_with("physics->lidar"))
            })
            .and_then(|e| e["bytes"].as_u64())
            .unwrap_or(1080) as usize;
        let idle =
            floor::measure(Mode::Event, state_bytes, idle_opts).map_err(|e| e.to_string())?;
        Ok(Self {
            edges,
            by_bytes,
            mean_tick,
            state_bytes,
            idle,
        })
    }

    /// The floor at `bytes` in `mode` (zero when not measured).
    fn at(&self, bytes: usize, mode: Mode) -> floor::HopStats {
        self.by_bytes
            .get(&bytes)
            .and_then(|v| v.iter().find(|(m, _)| *m == mode).map(|(_, s)| *s))
            .unwrap_or_default()
    }
}

/// Everything measured, to print and to write as JSON.
struct Results<'a> {
    /// The scenario file.
    sc: &'a std::path::Path,
    /// Drones Nd of the scenario.
    nd: usize,
    /// Rays per scan.
    rays: usize,
    /// The tick period Ts, s.
    ts: f64,
    /// The runs of the graph.
    graph: GraphRuns,
    /// Ticks flown by the median run.
    ticks: u64,
    /// The median run's latency records.
    lat: Value,
    /// `stem sim`'s summary on the same scenario.
    sim_summary: Value,
    /// `stem sim`'s wall time, s.
    sim_s: f64,
    /// The floor.
    floors: Floors,
    /// This machine.
    machine: Machine,
}

impl Results<'_> {
    /// An edge's payload, floor (event mode) and ratio of its p50 to the floor's.
    fn edge_floor(&self, e: &Value) -> (usize, floor::HopStats, f64) {
        let bytes = e["bytes"].as_u64().unwrap_or(0) as usize;
        let fl = self.floors.at(bytes, Mode::Event);
        let ratio = if fl.p50_us > 0.0 {
            f(e, "p50_us") / fl.p50_us
        } else {
            0.0
        };
        (bytes, fl, ratio)
    }

    /// The stages' compute times of the median run.
    fn stages(&self) -> Vec<Value> {
        self.lat["stages"].as_array().cloned().unwrap_or_default()
    }

    /// Ticks per second: `stem sim` and the graph over the whole command, and steady
    /// (start-up and shut-down left out: the graph's from the physics, first state to last
    /// reference; the loop's from its mean tick).
    fn rates(&self) -> Rates {
        let sim_tick_ms = self.sim_summary["timing_ms"]["tick"]["mean"]
            .as_f64()
            .unwrap_or(0.0);
        Rates {
            in_process: self.ticks as f64 / self.sim_s,
            graph: self.ticks as f64 / self.graph.wall_s,
            graph_steady: f(&self.lat["tick"], "ticks_per_s"),
            sim_steady: if sim_tick_ms > 0.0 {
                1e3 / sim_tick_ms
            } else {
                0.0
            },
        }
    }

    /// Prints the tables.
    fn print(&self) {
        self.print_edges();
        self.print_stages();
        self.print_tick();
        self.print_floors();
        self.print_rates();
    }

    /// The heading and the edges against the floor.
    fn print_edges(&self) {
        let summary = &self.graph.summary;
        println!(
            "stage latency, {}: Nd = {}, {} rays, {} ticks (lockstep; outcome {}, MPC fallback on {} ticks) on {} ({} CPUs)\n",
            self.sc.display(),
            self.nd,
            self.rays,
            self.ticks,
            summary["outcome"].as_str().unwrap_or("?"),
            summary["mpc"]["fallback_ticks"].as_u64().unwrap_or(0),
            self.machine.cpu,
            self.machine.nproc
        );
        println!(
            "{:<26} {:>7} {:>9} {:>9} {:>9} {:>9} {:>11} {:>7}",
            "edge", "bytes", "p50 µs", "p90 µs", "p99 µs", "max µs", "floor p50", "ratio"
        );
        for e in &self.floors.edges {
            let (bytes, fl, ratio) = self.edge_floor(e);
            println!(
                "{:<26} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>11.1} {:>7.1}",
                e["name"].as_str().unwrap_or(""),
                bytes,
                f(e, "p50_us"),
                f(e, "p90_us"),
                f(e, "p99_us"),
                f(e, "max_us"),
                fl.p50_us,
                ratio
            );
        }
    }

    /// The stages' compute times.
    fn print_stages(&self) {
        println!(
            "\n{:<26} {:>9} {:>9} {:>9}",
            "stage (compute)", "p50 µs", "p99 µs", "max µs"
        );
        for s in self.stages() {
            println!(
                "{:<26} {:>9.1} {:>9.1} {:>9.1}",
                s["name"].as_str().unwrap_or(""),
                f(&s, "p50_us"),
                f(&s, "p99_us"),
                f(&s, "max_us")
            );
        }
    }

    /// The end-to-end tick (all ticks, and those without a planner call), and the spread
    /// over the runs.
    fn print_tick(&self) {
        let tick = &self.lat["tick"];
        println!(
            "\nend-to-end tick (state published -> reference at the plant): p50 {:.1} µs, p90 {:.1}, p99 {:.1}, max {:.1}",
            f(tick, "p50_us"),
            f(tick, "p90_us"),
            f(tick, "p99_us"),
            f(tick, "max_us")
        );
        let control = &tick["without_planning"];
        println!(
            "  the {} ticks without a planner call: p50 {:.1} µs, p90 {:.1}, p99 {:.1}, max {:.1}",
            control["n"].as_u64().unwrap_or(0),
            f(control, "p50_us"),
            f(control, "p90_us"),
            f(control, "p99_us"),
            f(control, "max_us")
        );
        let lines = &self.graph.lines;
        if lines.len() > 1 {
            println!(
                "\n{} runs of the graph (the tables above are run {}, the median tick p50):",
                lines.len(),
                self.graph.median + 1
            );
            for (i, r) in lines.iter().enumerate() {
                println!(
                    "  run {}: tick p50 {:.0} µs, p99 {:.0} µs ({:.0} µs without planning), {:.0}x real time",
                    i + 1,
                    f(r, "tick_p50_us"),
                    f(r, "tick_p99_us"),
                    f(r, "without_planning_p99_us"),
                    f(r, "real_time_factor")
                );
            }
        }
    }

    /// The idle floor, and the floor of every mode at every payload size.
    fn print_floors(&self) {
        let fl = &self.floors;
        println!(
            "\nidle floor: the event ping-pong at {} bytes with {:.2} ms between hops (both processes asleep, as the stages are between ticks): p50 {:.1} µs, p99 {:.1}",
            fl.state_bytes,
            fl.mean_tick * 1e3,
            fl.idle.p50_us,
            fl.idle.p99_us
        );
        println!("\nfloor (two processes, one hop = round trip / 2):");
        println!(
            "{:>7} {:>22} {:>22} {:>22}",
            "bytes", "event p50/p99 µs", "busy p50/p99 µs", "uds p50/p99 µs"
        );
        for (bytes, v) in &fl.by_bytes {
            let cell = |m: Mode| {
                v.iter()
                    .find(|(x, _)| *x == m)
                    .map_or("-".to_string(), |(_, s)| {
                        format!("{:.1} / {:.1}", s.p50_us, s.p99_us)
                    })
            };
            println!(
                "{:>7} {:>22} {:>22} {:>22}",
                bytes,
                cell(Mode::Event),
                cell(Mode::Busy),
                cell(Mode::Uds)
            );
        }
    }

    /// Ticks per second of `stem sim` and of the graph.
    fn print_rates(&self) {
        let r = self.rates();
        let ts = self.ts;
        println!(
            "\nticks per second, steady (first tick to last): stem sim {:.0}, stem launch {:.0} (ratio {:.2}); the graph runs {:.0}x faster than real time",
            r.sim_steady,
            r.graph_steady,
            r.sim_steady / r.graph_steady.max(1e-9),
            r.graph_steady * ts
        );
        println!(
            "ticks per second, whole command (start-up included): stem sim {:.0}, stem launch {:.0} (ratio {:.2}, {:.0}x real time)",
            r.in_process,
            r.graph,
            r.in_process / r.graph.max(1e-9),
            r.graph * ts
        );
    }

    /// The results as the JSON of `--json`.
    fn to_json(&self) -> Value {
        let fl = &self.floors;
        let edges_json: Vec<Value> = fl
            .edges
            .iter()
            .map(|e| {
                let (bytes, floor, ratio) = self.edge_floor(e);
                json!({
                    "name": e["name"], "bytes": bytes,
                    "p50_us": f(e, "p50_us"), "p90_us": f(e, "p90_us"), "p99_us": f(e, "p99_us"),
                    "max_us": f(e, "max_us"), "floor_p50_us": floor.p50_us, "ratio_p50": ratio,
                })
            })
            .collect();
        let stages_json: Vec<Value> = self
            .stages()
            .iter()
            .map(|s| {
                json!({
                    "name": s["name"], "p50_us": f(s, "p50_us"), "p99_us": f(s, "p99_us"),
                    "max_us": f(s, "max_us"),
                })
            })
            .collect();
        // The floor entry of the contract: at the scan message's size (the largest per-tick
        // fan-in of the graph).
        let scan = floor::scan_bytes(1440);
        let pick = |m: Mode| {
            let s = fl
                .by_bytes
                .get(&scan)
                .and_then(|v| v.iter().find(|(x, _)| *x == m).map(|(_, s)| *s))
                .unwrap_or_default();
            json!({ "p50_us": s.p50_us, "p99_us": s.p99_us })
        };
        let all_floors: Vec<Value> = fl
            .by_bytes
            .iter()
            .flat_map(|(b, v)| {
                v.iter()
                    .map(move |(m, s)| json!({ "bytes": b, "mode": m.name(), "stats": s }))
            })
            .collect();
        let tick = &self.lat["tick"];
        let summary = &self.graph.summary;
        let machine = &self.machine;
        let r = self.rates();
        let ts = self.ts;
        json!({
            "machine": format!("{} ({} CPUs, Linux {})", machine.cpu, machine.nproc, machine.kernel),
            "scenario": self.sc.display().to_string(), "outcome": summary["outcome"].clone(),
            "mpc": summary["mpc"].clone(),
            "ticks": self.ticks, "drones": self.nd, "rays": self.rays,
            "edges": edges_json, "stages": stages_json,
            "tick": { "p50_us": f(tick, "p50_us"), "p90_us": f(tick, "p90_us"),
                      "p99_us": f(tick, "p99_us"), "max_us": f(tick, "max_us"),
                      "without_planning": tick["without_planning"].clone() },
            "floor": { "event": pick(Mode::Event), "busy": pick(Mode::Busy), "uds": pick(Mode::Uds) },
            "floors": all_floors,
            "idle_floor": { "bytes": fl.state_bytes, "gap_ms": fl.mean_tick * 1e3, "stats": fl.idle },
            "in_process_ticks_per_s": r.in_process, "graph_ticks_per_s": r.graph,
            "in_process_steady_ticks_per_s": r.sim_steady, "graph_steady_ticks_per_s": r.graph_steady,
            "graph_real_time_factor": r.graph_steady * ts,
            "runs": self.graph.lines, "median_run": self.graph.median + 1,
        })
    }

    /// Writes [`Results::to_json`] to `path`.
    fn write_json(&self, path: &std::path::Path) -> Result<(), String> {
        let text = serde_json::to_string_pretty(&self.to_json()).map_err(|e| e.to_string())?;
        if let Some(dir) = path.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        std::fs::write(path, text + "\n").map_err(|e| format!("{}: {e}", path.display()))
    }
}

/// Ticks per second of `stem sim` and of the graph on the same scenario.
struct Rates {
    /// `stem sim`, the whole command.
    in_process: f64,
    /// The graph, the whole command.
    graph: f64,
    /// `stem sim`, from its mean tick.
    sim_steady: f64,
    /// The graph, from the physics' first state to its last reference.
    graph_steady: f64,
}

fn run(cli: &Cli) -> Result<(), String> {
    if !(1..=16).contains(&cli.drones) || cli.rays == 0 || cli.rays > 1440 || cli.ticks == 0 {
        return Err("--drones 1..=16, --rays 1..=1440 and --ticks > 0".into());
    }
    let stem = stem_binary()?;
    std::fs::create_dir_all(&cli.work).map_err(|e| format!("{}: {e}", cli.work.display()))?;
    let sc = scenario_file(cli)?;
    let parsed = stem_core::scenario::Scenario::load(&sc).map_err(|e| e.to_string())?;
    let (nd, rays) = (parsed.nd(), parsed.lidar.rays);
    let ts = parsed.params.ts;
    let graph = GraphRuns::of(graph_runs(cli, &stem, &sc, nd)?, ts);
    let ticks = graph.summary["ticks"].as_u64().unwrap_or(0);
    let lat = graph.summary["latency"].clone();

    // The same scenario in process.
    eprintln!("latency: the same scenario in process ...");
    let (sim_summary, sim_s) = stem_run(&stem, "sim", &sc, &["--no-plots"], &cli.work.join("sim"))?;

    let floors = Floors::measure(cli, &lat)?;
    let results = Results {
        sc: &sc,
        nd,
        rays,
        ts,
        graph,
        ticks,
        lat,
        sim_summary,
        sim_s,
        floors,
        machine: Machine::detect(),
    };
    results.print();
    if let Some(path) = &cli.json {
        results.write_json(path)?;
    }
    Ok(())
}
fn main() -> ExitCode {
    if let Some(code) = floor::serve_pong_if_asked() {
        return code;
    }
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("latency: {e}");
            ExitCode::from(1)
        }
    }
}
