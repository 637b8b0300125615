//! `stem-replay`: plays back what a role published in a recording (`run.mcap`), in place of
//! that role, tick by tick in lockstep with the graph (issue 21).
//!
//! A drop-in for the role it replays: it takes the role's flags (`--scenario`, `--run`,
//! `--rate`, and a LiDAR's `--drone N` / `--gs`) plus `--from RUN.mcap`, and for every tick k
//! of `state` publishes what the role published at tick k of the recording:
//!
//! - `lidar-N`, `lidar-gs`: the scan of `/lidar/drone-N` (`/lidar/gs`) on `scan/<sensor>`;
//! - `freespace` (`--role freespace`): the polygons, half-planes, flags, insets and LP
//!   ellipses of `/freespace` on `polytopes`.
//!
//! So a stage can be re-run against recorded inputs: `stem launch SCENARIO --swap
//! "freespace=stem-replay --from runs/a/run.mcap --role freespace"`, or `stem replay
//! runs/a/run.mcap --role freespace`, which also compares the new run with the recording.
//! The recording must be whole (a killed run's file is refused: its last tick is missing);
//! a corrupt file, or one without the role's topic, exits 2 with one message.

use clap::Parser;
use foxglove::Decode;
use foxglove::messages::LaserScan;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use stem_core::Vec2;
use stem_core::lidar::{GROUND_STATION_SENSOR, Scan};
use stem_core::sim::PairOutput;
use stem_msgs::{PolytopesMsg, ScanMsg, StateMsg, topic};
use stem_runtime::{Bus, Latency, Result, RuntimeError, StageArgs, now_ns};

/// Plays back a recorded role.
#[derive(Parser, Debug)]
#[command(name = "stem-replay", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
    /// The recording (`run.mcap` of `stem sim` or `stem launch`).
    #[arg(long)]
    from: PathBuf,
    /// The role to play: `lidar-N`, `lidar-gs` or `freespace` (a LiDAR's `--drone N` or
    /// `--gs` says it too).
    #[arg(long)]
    role: Option<String>,
    /// With a LiDAR's flags: the drone carrying the sensor.
    #[arg(long)]
    drone: Option<usize>,
    /// With a LiDAR's flags: the ground station's sensor.
    #[arg(long)]
    gs: bool,
}

/// What is replayed.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Role {
    Lidar(usize),
    FreeSpace,
}

impl Role {
    fn parse(cli: &Cli, nd: usize) -> Result<Role> {
        let bad = |m: String| RuntimeError::Input(m);
        let role = match (&cli.role, cli.drone, cli.gs) {
            (Some(r), _, _) => r.clone(),
            (None, Some(i), _) => topic::lidar_role(i),
            (None, None, true) => topic::lidar_role(GROUND_STATION_SENSOR),
            (None, None, false) => {
                return Err(bad(
                    "--role ROLE (lidar-N, lidar-gs or freespace) is required".into(),
                ));
            }
        };
        match role.as_str() {
            "freespace" => Ok(Role::FreeSpace),
            "lidar-gs" => Ok(Role::Lidar(GROUND_STATION_SENSOR)),
            r => match r
                .strip_prefix("lidar-")
                .and_then(|n| n.parse::<usize>().ok())
            {
                Some(i) if (1..=nd).contains(&i) => Ok(Role::Lidar(i)),
                _ => Err(bad(format!(
                    "--role {role}: can replay lidar-1..lidar-{nd}, lidar-gs and freespace"
                ))),
            },
        }
    }

    fn name(self) -> String {
        match self {
            Role::Lidar(s) => topic::lidar_role(s),
            Role::FreeSpace => "freespace".into(),
        }
    }

    /// The recording's topic of what the role published.
    fn recorded_topic(self) -> String {
        match self {
            Role::Lidar(s) if s == GROUND_STATION_SENSOR => "/lidar/gs".into(),
            Role::Lidar(s) => format!("/lidar/drone-{s}"),
            Role::FreeSpace => "/freespace".into(),
        }
    }
}

/// The recorded messages of one topic by tick (the tick from `/state` of the same log time).
fn load(path: &Path, wanted: &str) -> Result<BTreeMap<u64, Vec<u8>>> {
    let bad = |m: String| RuntimeError::Input(format!("{}: {m}", path.display()));
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(bad("not an MCAP file (no MCAP magic at its start)".into()));
    }
    let mut ticks: BTreeMap<u64, u64> = BTreeMap::new();
    let mut by_time: BTreeMap<u64, Vec<u8>> = BTreeMap::new();
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| bad(e.to_string()))?;
    for m in stream {
        let m = m.map_err(|e| {
            bad(format!(
                "corrupt or truncated ({e}); a killed run's recording cannot be replayed whole"
            ))
        })?;
        match m.channel.topic.as_str() {
            "/state" => {
                let v: serde_json::Value =
                    serde_json::from_slice(&m.data).map_err(|e| bad(format!("/state: {e}")))?;
                let tick = v["tick"]
                    .as_u64()
                    .ok_or_else(|| bad("/state without a tick".into()))?;
                ticks.insert(m.log_time, tick);
            }
            t if t == wanted => {
                by_time.insert(m.log_time, m.data.into_owned());
            }
            _ => {}
        }
    }
    let out: BTreeMap<u64, Vec<u8>> = by_time
        .into_iter()
        .filter_map(|(t, d)| Some((*ticks.get(&t)?, d)))
        .collect();
    if out.is_empty() {
        return Err(bad(format!("no {wanted} message")));
    }
    Ok(out)
}

/// The scan recorded as a `foxglove.LaserScan` (the range comes from the scenario).
fn scan_of(data: &[u8], range_max: f64) -> Result<Scan> {
    let s = LaserScan::decode(data)
        .map_err(|e| RuntimeError::Input(format!("a recorded scan: {e}")))?;
    let o = s.pose.and_then(|p| p.position).unwrap_or_default();
    Ok(Scan {
        origin: Vec2::new(o.x, o.y),
        ranges: s.ranges,
        range_max,
    })
}

fn pairs_of(data: &[u8]) -> Result<Vec<PairOutput>> {
    let v: serde_json::Value = serde_json::from_slice(data)
        .map_err(|e| RuntimeError::Input(format!("/freespace: {e}")))?;
    serde_json::from_value(v["pairs"].clone())
        .map_err(|e| RuntimeError::Input(format!("/freespace pairs: {e}")))
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let role = Role::parse(cli, sc.nd())?;
    let name = role.name();
    let recorded = load(&cli.from, &role.recorded_topic())?;
    let bus = Bus::new(&cli.stage.run, &name)?;
    bus.expect(sc.nd())?;
    let state = bus.subscriber::<StateMsg>(topic::STATE)?;
    let scan_out = match role {
        Role::Lidar(s) => Some(bus.publisher::<ScanMsg>(&topic::scan(s))?),
        Role::FreeSpace => None,
    };
    let poly_out = match role {
        Role::FreeSpace => Some(bus.publisher::<PolytopesMsg>(topic::POLYTOPES)?),
        Role::Lidar(_) => None,
    };
    let answer = |tick: u64, t: f64, (): (), lat: &mut Latency| {
        let t0 = now_ns();
        let Some(data) = recorded.get(&tick) else {
            return Err(RuntimeError::Input(format!(
                "{}: the recording has no tick {tick} of {name} (it ends at tick {})",
                cli.from.display(),
                recorded.keys().next_back().copied().unwrap_or(0)
            )));
        };
        cli.stage.maybe_stall(tick);
        match (role, &scan_out, &poly_out) {
            (Role::Lidar(sensor), Some(out), _) => {
                let scan = scan_of(data, sc.lidar.range)?;
                let compute = now_ns().saturating_sub(t0);
                out.publish(tick, t, compute, |m| m.set(sensor, &scan))?;
            }
            (Role::FreeSpace, _, Some(out)) => {
                let pairs = pairs_of(data)?;
                let polygons: Vec<_> = pairs.iter().map(PairOutput::polygon).collect();
                let compute = now_ns().saturating_sub(t0);
                lat.compute(compute);
                out.publish(tick, t, compute, |m| {
                    m.set(&polygons).map(|()| {
                        for (j, p) in pairs.iter().enumerate() {
                            m.set_flags(j, p.blocked, p.reduced, p.reading_violation);
                            m.set_inset(j, p.inset);
                            m.set_ellipse(j, p.ellipse);
                        }
                    })
                })?;
            }
            _ => {}
        }
        Ok(())
    };
    let extra = match role {
        Role::FreeSpace => serde_json::json!({ "deadline_misses": 0 }),
        Role::Lidar(_) => serde_json::json!({}),
    };
    stem_runtime::follow_states(&bus, &name, &state, |_| (), answer, extra)
}

fn main() -> std::process::ExitCode {
    stem_runtime::service(
        |cli: &Cli| {
            cli.role
                .clone()
                .unwrap_or_else(|| topic::lidar_role(cli.drone.unwrap_or(GROUND_STATION_SENSOR)))
        },
        run,
    )
}
