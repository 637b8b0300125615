//! `stem-lidar-replay`: plays a recorded run's scans back in place of a LiDAR.
//!
//! A drop-in for `stem-lidar` (same flags, plus `--from DIR`): it reads `DIR/scans.jsonl`
//! (written by `stem sim --record-scans` or `stem launch --record-scans`), and for every tick k
//! of `state` publishes the recorded scan of its sensor at tick k on `scan/<sensor>`. Use it to
//! fly the stack on recorded sensor data (`stem launch --swap "lidar-2=stem-lidar-replay --from
//! runs/x"`). A tick beyond the recording repeats the last recorded scan and says so once.

use clap::Parser;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::PathBuf;
use stem_core::Vec2;
use stem_core::lidar::Scan;
use stem_msgs::{ScanMsg, StateMsg, topic};
use stem_runtime::{Bus, Latency, Result, RuntimeError, StageArgs, now_ns};

/// Replays recorded LiDAR scans in place of a LiDAR stage.
#[derive(Parser, Debug)]
#[command(name = "stem-lidar-replay", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
    /// Run directory holding `scans.jsonl`.
    #[arg(long)]
    from: PathBuf,
    /// Drone carrying this sensor (1 = leader).
    #[arg(long, conflicts_with = "gs", required_unless_present = "gs")]
    drone: Option<usize>,
    /// The ground station's sensor.
    #[arg(long)]
    gs: bool,
}

#[derive(Deserialize)]
struct Line {
    tick: u64,
    sensor: usize,
    origin: [f64; 2],
    range_max: f64,
    ranges: Vec<f64>,
}

/// The recorded scans of one sensor, by tick.
fn load(path: &std::path::Path, sensor: usize) -> Result<BTreeMap<u64, Scan>> {
    let file = std::fs::File::open(path)
        .map_err(|e| RuntimeError::Input(format!("{}: {e}", path.display())))?;
    let mut out = BTreeMap::new();
    for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|e| RuntimeError::Input(format!("{}: {e}", path.display())))?;
        if line.trim().is_empty() {
            continue;
        }
        let l: Line = serde_json::from_str(&line).map_err(|e| {
            RuntimeError::Input(format!("{}:{}:{}: {e}", path.display(), n + 1, e.column()))
        })?;
        if l.sensor == sensor {
            out.insert(
                l.tick,
                Scan {
                    origin: Vec2::new(l.origin[0], l.origin[1]),
                    ranges: l.ranges,
                    range_max: l.range_max,
                },
            );
        }
    }
    if out.is_empty() {
        return Err(RuntimeError::Input(format!(
            "{}: no scan of sensor {sensor}",
            path.display()
        )));
    }
    Ok(out)
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let sensor = stem_runtime::lidar_sensor(&sc, cli.drone)?;
    let role = topic::lidar_role(sensor);
    let scans = load(&cli.from.join("scans.jsonl"), sensor)?;
    let bus = Bus::new(&cli.stage.run, &role)?;
    bus.expect(sc.nd())?;
    let state = bus.subscriber::<StateMsg>(topic::STATE)?;
    let out = bus.publisher::<ScanMsg>(&topic::scan(sensor))?;
    let mut warned = false;
    let answer = |tick: u64, t: f64, (): (), _: &mut Latency| {
        let t0 = now_ns();
        let Some((&at, scan)) = scans.range(..=tick).next_back() else {
            return Err(RuntimeError::Input(format!(
                "{}: no scan of sensor {sensor} at or before tick {tick}",
                cli.from.display()
            )));
        };
        if at != tick && !warned {
            warned = true;
            eprintln!("{role}: the recording ends at tick {at}; repeating its last scan");
        }
        let compute = now_ns().saturating_sub(t0);
        cli.stage.maybe_stall(tick);
        out.publish(tick, t, compute, |m| m.set(sensor, scan))
    };
    stem_runtime::follow_states(&bus, &role, &state, |_| (), answer, serde_json::json!({}))
}

fn main() -> std::process::ExitCode {
    stem_runtime::service(|cli: &Cli| topic::lidar_role(cli.drone.unwrap_or(0)), run)
}
