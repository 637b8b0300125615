//! `hosts`: the process graph across hosts (issue 22) against the one-host graph, and the
//! bridged edges against a raw Zenoh ping-pong at the same payload size, measured in one run.
//!
//! Runs `stem launch --latency` on the same mission with the default graph and with
//! `launch/graphs/hosts.toml` (one GS host, one host per drone, each an iceoryx2 domain, bridged
//! over Zenoh on loopback), alternating, `--runs` times each; then a ping-pong between two
//! processes over Zenoh (the same session settings as `stem-bridge`: peer mode, TCP on loopback,
//! express, blocking congestion control) at every payload size a bridged edge carries. An edge
//! is bridged when its two stages sit on different hosts; its latency is the receive time minus
//! the publish stamp of the original stage (CLOCK_MONOTONIC), so it holds both iceoryx2 hops
//! and the Zenoh one.
//!
//! `cargo run --release -p stem-bench --bin hosts -- --runs 5 --json bench/results/hosts.json`

use clap::Parser;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Command, ExitCode};
use std::time::{Duration, Instant};
use stem_bench::soak;
use zenoh::Wait;

/// The graph across hosts against the one-host graph and a raw Zenoh ping-pong.
#[derive(Parser, Debug)]
#[command(name = "hosts")]
struct Cli {
    /// Ticks of the generated mission.
    #[arg(long, default_value_t = 1000)]
    ticks: u64,
    /// Drones Nd of the generated mission.
    #[arg(long, default_value_t = 3)]
    drones: usize,
    /// Runs of each graph (alternating); the tables are the medians over runs.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Ping-pong samples per payload size.
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// Also write the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Working directory.
    #[arg(long, default_value = "target/hosts-bench")]
    work: PathBuf,
    /// (internal) Answer a ping-pong: connect to ENDPOINT and echo.
    #[arg(long, hide = true)]
    pong: Option<String>,
}

fn session(listen: &[String], connect: &[String]) -> Result<zenoh::Session, String> {
    let mut cfg = zenoh::Config::default();
    let set = |cfg: &mut zenoh::Config, k: &str, v: &str| {
        cfg.insert_json5(k, v)
            .map_err(|e| format!("zenoh config {k}: {e}"))
    };
    set(&mut cfg, "mode", "\"peer\"")?;
    set(&mut cfg, "scouting/multicast/enabled", "false")?;
    let j = |v: &[String]| serde_json::to_string(v).unwrap_or_default();
    set(&mut cfg, "listen/endpoints", &j(listen))?;
    if !connect.is_empty() {
        set(&mut cfg, "connect/endpoints", &j(connect))?;
    }
    zenoh::open(cfg)
        .wait()
        .map_err(|e| format!("zenoh open: {e}"))
}

/// The pong side: echoes every `bench/ping` sample on `bench/pong` until `bench/stop`.
fn pong(endpoint: &str) -> Result<(), String> {
    let s = session(&["tcp/127.0.0.1:0".into()], &[endpoint.to_string()])?;
    let sub = s
        .declare_subscriber("bench/**")
        .wait()
        .map_err(|e| e.to_string())?;
    let back = s
        .declare_publisher("bench/pong")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| e.to_string())?;
    let started = Instant::now();
    loop {
        let Some(sample) = sub
            .recv_timeout(Duration::from_secs(30))
            .map_err(|e| e.to_string())?
        else {
            return Err("pong: no ping for 30 s".into());
        };
        match sample.key_expr().as_str() {
            "bench/ping" => back
                .put(sample.payload().to_bytes().into_owned())
                .wait()
                .map_err(|e| e.to_string())?,
            "bench/stop" => return Ok(()),
            _ => {}
        }
        if started.elapsed() > Duration::from_secs(600) {
            return Err("pong: ran for 10 minutes".into());
        }
    }
}

/// One hop (round trip / 2) over Zenoh at each payload size, µs: p50 and p99.
fn ping_pong(sizes: &[usize], samples: usize) -> Result<BTreeMap<usize, (f64, f64)>, String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| e.to_string())?
        .port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let s = session(std::slice::from_ref(&ep), &[])?;
    let sub = s
        .declare_subscriber("bench/pong")
        .wait()
        .map_err(|e| e.to_string())?;
    let ping = s
        .declare_publisher("bench/ping")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| e.to_string())?;
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut child = Command::new(exe)
        .args(["--pong", &ep])
        .spawn()
        .map_err(|e| e.to_string())?;
    let mut out = BTreeMap::new();
    let result = (|| -> Result<(), String> {
        // Until the pong answers.
        let t0 = Instant::now();
        loop {
            ping.put(vec![0u8; 8]).wait().map_err(|e| e.to_string())?;
            if sub
                .recv_timeout(Duration::from_millis(100))
                .map_err(|e| e.to_string())?
                .is_some()
            {
                break;
            }
            if t0.elapsed() > Duration::from_secs(20) {
                return Err("the pong process did not answer in 20 s".into());
            }
        }
        while sub.try_recv().ok().flatten().is_some() {}
        for &n in sizes {
            let payload = vec![7u8; n];
            let mut hops = Vec::with_capacity(samples);
            for i in 0..samples + samples / 10 {
                let t = Instant::now();
                ping.put(payload.clone())
                    .wait()
                    .map_err(|e| e.to_string())?;
                sub.recv_timeout(Duration::from_secs(5))
                    .map_err(|e| e.to_string())?
                    .ok_or("a ping was not answered in 5 s")?;
                if i >= samples / 10 {
                    hops.push(t.elapsed().as_secs_f64() * 1e6 / 2.0);
                }
            }
            let q = |p: f64| stem_core::sim::Percentiles::rank(&hops, p);
            out.insert(n, (q(0.5), q(0.99)));
        }
        Ok(())
    })();
    let _ = s.put("bench/stop", vec![0u8]).wait();
    let _ = child.wait();
    result.map(|()| out)
}

fn f(v: &Value, k: &str) -> f64 {
    v.get(k).and_then(Value::as_f64).unwrap_or(0.0)
}

fn median(v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    stem_core::sim::Percentiles::rank(&v, 0.5)
}

/// The host of a stage of `hosts.toml`.
fn host_of(stage: &str) -> String {
    match stage.strip_prefix("lidar-") {
        Some("gs") | None => "gs".into(),
        Some(i) => format!("drone-{i}"),
    }
}

/// The two graphs compared, in the order each run flies them.
const GRAPHS: [&str; 2] = ["one host", "hosts"];

/// The workspace's graph file of the hosts (the bench runs from the workspace root, or finds
/// it from the binary's place in `target/release`).
fn hosts_graph() -> Result<PathBuf, String> {
    [
        PathBuf::from("launch/graphs/hosts.toml"),
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/graphs/hosts.toml"),
    ]
    .into_iter()
    .find(|p| p.is_file())
    .ok_or_else(|| "launch/graphs/hosts.toml not found: run from the workspace root".into())
}

/// Flies scenario `sc` (Nd `nd`) with the one-host graph and with `graph` (the hosts),
/// alternating, `--runs` times each: the summaries per graph.
fn launch_all(
    cli: &Cli,
    stem: &std::path::Path,
    sc: &std::path::Path,
    graph: &std::path::Path,
    nd: usize,
) -> Result<BTreeMap<&'static str, Vec<Value>>, String> {
    let mut results: BTreeMap<&str, Vec<Value>> = BTreeMap::new();
    for r in 0..cli.runs.max(1) {
        for (name, extra) in [
            (GRAPHS[0], Vec::<String>::new()),
            (
                GRAPHS[1],
                vec!["--graph".to_string(), graph.display().to_string()],
            ),
        ] {
            eprintln!(
                "hosts: {name}, Nd = {nd}, {} ticks (run {} of {}) ...",
                cli.ticks,
                r + 1,
                cli.runs.max(1)
            );
            let out = cli
                .work
                .join(format!("{}-{}", name.replace(' ', "-"), r + 1));
            let o = Command::new(stem)
                .arg("launch")
                .arg(sc)
                .args(["--latency", "--no-plots", "--no-mcap", "--out"])
                .arg(&out)
                .args(&extra)
                .output()
                .map_err(|e| format!("{}: {e}", stem.display()))?;
            if !matches!(o.status.code(), Some(0 | 3)) {
                return Err(format!(
                    "stem launch ({name}) failed: {}",
                    String::from_utf8_lossy(&o.stderr)
                ));
            }
            let v: Value = serde_json::from_str(
                &std::fs::read_to_string(out.join("summary.json")).map_err(|e| e.to_string())?,
            )
            .map_err(|e| e.to_string())?;
            results.entry(name).or_default().push(v);
        }
    }
    Ok(results)
}

/// The edges of a run's summary: name, payload bytes, p50 and p99 µs.
fn edges_of(v: &Value) -> Vec<(String, usize, f64, f64)> {
    v["latency"]["edges"]
        .as_array()
        .cloned()
        .unwrap_or_default()
        .iter()
        .map(|e| {
            (
                e["name"].as_str().unwrap_or("").to_string(),
                e["bytes"].as_u64().unwrap_or(0) as usize,
                f(e, "p50_us"),
                f(e, "p99_us"),
            )
        })
        .collect()
}

/// Per edge: its payload and its p50s and p99s over the runs.
type BridgedEdges = BTreeMap<String, (usize, Vec<f64>, Vec<f64>)>;

/// Per edge: its p50s and p99s over the runs.
type LocalEdges = BTreeMap<String, (Vec<f64>, Vec<f64>)>;

/// The edges of the hosts graph whose stages sit on different hosts, and every edge of the
/// one-host graph, with their percentiles over the runs.
fn split_edges(results: &BTreeMap<&str, Vec<Value>>) -> (BridgedEdges, LocalEdges) {
    let mut bridged = BridgedEdges::new();
    let mut local = LocalEdges::new();
    for v in &results["hosts"] {
        for (name, bytes, p50, p99) in edges_of(v) {
            let Some((a, b)) = name.split_once("->") else {
                continue;
            };
            if host_of(a) != host_of(b) {
                let e = bridged
                    .entry(name.clone())
                    .or_insert((bytes, vec![], vec![]));
                e.1.push(p50);
                e.2.push(p99);
            }
        }
    }
    for v in &results["one host"] {
        for (name, _, p50, p99) in edges_of(v) {
            let e = local.entry(name).or_default();
            e.0.push(p50);
            e.1.push(p99);
        }
    }
    (bridged, local)
}

/// Prints the bridged edges against the same edges on one host and the Zenoh ping-pong `pp`
/// at their size (medians over `runs` runs); their rows as JSON.
fn print_bridged(
    bridged: &BridgedEdges,
    local: &LocalEdges,
    pp: &BTreeMap<usize, (f64, f64)>,
    runs: usize,
) -> Vec<Value> {
    println!("\nbridged edges (medians over {runs} runs; µs):");
    println!(
        "{:<22} {:>7} {:>10} {:>10} {:>12} {:>12} {:>12} {:>12}",
        "edge",
        "bytes",
        "hosts p50",
        "hosts p99",
        "1 host p50",
        "1 host p99",
        "zenoh p50",
        "zenoh p99"
    );
    let mut edge_json = Vec::new();
    for (name, (bytes, p50, p99)) in bridged {
        let (l50, l99) = local.get(name).map_or((f64::NAN, f64::NAN), |(a, b)| {
            (median(a.clone()), median(b.clone()))
        });
        let (z50, z99) = pp.get(bytes).copied().unwrap_or((f64::NAN, f64::NAN));
        let (h50, h99) = (median(p50.clone()), median(p99.clone()));
        println!(
            "{name:<22} {bytes:>7} {h50:>10.1} {h99:>10.1} {l50:>12.1} {l99:>12.1} {z50:>12.1} {z99:>12.1}"
        );
        edge_json.push(json!({
            "edge": name, "bytes": bytes, "hosts_p50_us": h50, "hosts_p99_us": h99,
            "one_host_p50_us": l50, "one_host_p99_us": l99,
            "zenoh_pingpong_p50_us": z50, "zenoh_pingpong_p99_us": z99,
        }));
    }
    edge_json
}

/// Prints the tick of each graph (medians over the runs; tick period `ts`); the rows as
/// JSON.
fn print_ticks(results: &BTreeMap<&str, Vec<Value>>, ts: f64) -> serde_json::Map<String, Value> {
    let tick = |name: &str, k: &str| -> f64 {
        median(
            results[name]
                .iter()
                .map(|v| f(&v["latency"]["tick"], k))
                .collect(),
        )
    };
    let rtf = |name: &str| tick(name, "ticks_per_s") * ts;
    println!("\ntick (medians over runs):");
    println!(
        "{:<10} {:>10} {:>10} {:>16}",
        "graph", "p50 µs", "p99 µs", "real-time factor"
    );
    let mut tick_json = serde_json::Map::new();
    for name in GRAPHS {
        println!(
            "{name:<10} {:>10.0} {:>10.0} {:>16.1}",
            tick(name, "p50_us"),
            tick(name, "p99_us"),
            rtf(name)
        );
        tick_json.insert(
            name.into(),
            json!({"p50_us": tick(name, "p50_us"), "p99_us": tick(name, "p99_us"), "real_time_factor": rtf(name)}),
        );
    }
    tick_json
}

fn run(cli: &Cli) -> Result<(), String> {
    let stem = soak::default_stem();
    if !stem.is_file() {
        return Err(format!(
            "{} is missing: run `cargo build --release --workspace --bins` first",
            stem.display()
        ));
    }
    std::fs::create_dir_all(&cli.work).map_err(|e| format!("{}: {e}", cli.work.display()))?;
    let sc = cli.work.join("hosts.toml");
    std::fs::write(&sc, soak::mission_text(cli.ticks, cli.drones, "")?)
        .map_err(|e| format!("{}: {e}", sc.display()))?;
    let parsed = stem_core::scenario::Scenario::load(&sc).map_err(|e| e.to_string())?;
    let graph = hosts_graph()?;
    let results = launch_all(cli, &stem, &sc, &graph, parsed.nd())?;
    let (bridged, local) = split_edges(&results);
    let mut sizes: Vec<usize> = bridged.values().map(|(b, _, _)| *b).collect();
    sizes.sort_unstable();
    sizes.dedup();
    eprintln!("hosts: a Zenoh ping-pong at {sizes:?} bytes ...");
    let pp = ping_pong(&sizes, cli.samples)?;

    let edge_json = print_bridged(&bridged, &local, &pp, cli.runs.max(1));
    let tick_json = print_ticks(&results, parsed.params.ts);
    let outcomes: Vec<String> = results
        .iter()
        .flat_map(|(n, v)| {
            v.iter()
                .map(move |s| format!("{n}: {} {}", s["outcome"], s["ticks"]))
        })
        .collect();
    println!("\noutcomes: {}", outcomes.join("; "));
    if let Some(path) = &cli.json {
        let v = json!({
            "command": format!("cargo run --release -p stem-bench --bin hosts -- --ticks {} --drones {} --runs {} --samples {}", cli.ticks, cli.drones, cli.runs, cli.samples),
            "nd": parsed.nd(), "ticks": cli.ticks, "runs": cli.runs,
            "edges": edge_json, "tick": tick_json, "outcomes": outcomes,
        });
        std::fs::write(
            path,
            serde_json::to_string_pretty(&v).map_err(|e| e.to_string())?,
        )
        .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}
fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(ep) = &cli.pong {
        return match pong(ep) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("hosts --pong: {e}");
                ExitCode::FAILURE
            }
        };
    }
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hosts: {e}");
            ExitCode::FAILURE
        }
    }
}
