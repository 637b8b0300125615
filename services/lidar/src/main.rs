//! `stem-lidar`: the LiDAR of one drone (`--drone i`) or of the ground station (`--gs`).
//!
//! Subscribes to `state`; for every tick k ray-casts the true world (known and unknown
//! obstacles) from the sensor's position with the same [`stem_core::lidar::Lidar`] that
//! `stem sim` uses, and publishes `scan/<sensor>` (sensor 0 the GS, i drone i).

use clap::Parser;
use stem_core::Vec2;
use stem_core::lidar::{GROUND_STATION_SENSOR, Lidar};
use stem_msgs::{ReportMsg, ScanMsg, StateMsg, topic};
use stem_runtime::{Bus, POLL, Result, RuntimeError, StageArgs, Wake, now_ns, wait, waitset};

/// LiDAR stage of the STEM process graph.
#[derive(Parser, Debug)]
#[command(name = "stem-lidar", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
    /// Drone carrying this sensor (1 = leader).
    #[arg(long, conflicts_with = "gs", required_unless_present = "gs")]
    drone: Option<usize>,
    /// The ground station's sensor.
    #[arg(long)]
    gs: bool,
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let sensor = stem_runtime::lidar_sensor(&sc, cli.drone)?;
    if sensor == GROUND_STATION_SENSOR && !sc.lidar.ground_station {
        return Err(RuntimeError::Input(
            "--gs: the scenario's ground station has no LiDAR ([lidar] ground_station = false)"
                .into(),
        ));
    }
    let role = topic::lidar_role(sensor);
    let bus = Bus::new(&cli.stage.run, &role)?;
    bus.expect(sc.nd())?;
    let state = bus.subscriber::<StateMsg>(topic::STATE)?;
    let out = bus.publisher::<ScanMsg>(&topic::scan(sensor))?;
    let report = bus.publisher::<ReportMsg>(topic::REPORT)?;
    let world = sc.all_obstacles();
    let lidar = Lidar::new(&sc.lidar);
    let ws = waitset()?;
    let mut lat = stem_runtime::Latency::default();
    let _guard = ws
        .attach_notification(state.listener())
        .map_err(|e| RuntimeError::ipc(format!("{role}: attach"), e))?;
    loop {
        if wait(&ws, POLL)? == Wake::Stop {
            return Ok(());
        }
        // (tick, time, done, true position, estimated position)
        let mut ticks: Vec<(u64, f64, bool, Vec2, Vec2)> = Vec::new();
        state.drain(|m, recv| {
            lat.hop(m, &role, recv);
            let (p, e) = if sensor == GROUND_STATION_SENSOR {
                (sc.ground_station, sc.ground_station)
            } else {
                let a = m.true_positions[sensor - 1];
                let b = m.positions[sensor - 1];
                (Vec2::new(a[0], a[1]), Vec2::new(b[0], b[1]))
            };
            ticks.push((m.header.tick, m.header.t, m.done(), p, e));
        })?;
        for (tick, t, done, p, e) in ticks {
            if done {
                let text = serde_json::json!({ "role": role, "latency": lat.to_json() });
                return stem_runtime::finish(&bus, &report, tick, text);
            }
            let t0 = now_ns();
            // Cast from where the drone is; place the readings where the stack thinks it is
            // (as `stem_core::sim::scan_all_estimated`).
            let mut scan = lidar.scan(p, &world, tick, sensor);
            scan.origin = e;
            let compute = now_ns().saturating_sub(t0);
            lat.compute(compute);
            cli.stage.maybe_stall(tick);
            out.publish(tick, t, compute, |m| m.set(sensor, &scan))?;
        }
    }
}

fn main() -> std::process::ExitCode {
    stem_runtime::exit_with_parent();
    let cli = Cli::parse();
    let role = match cli.drone {
        Some(i) => topic::lidar_role(i),
        None => topic::lidar_role(0),
    };
    stem_runtime::main_of(&role, || run(&cli))
}
