//! `stem-lidar`: the LiDAR of one drone (`--drone i`) or of the ground station (`--gs`).
//!
//! Subscribes to `state`; for every tick k ray-casts the true world (known and unknown
//! obstacles) from the sensor's position with the same [`stem_core::lidar::Lidar`] that
//! `stem sim` uses, and publishes `scan/<sensor>` (sensor 0 the GS, i drone i).

use clap::Parser;
use stem_core::Vec2;
use stem_core::lidar::{GROUND_STATION_SENSOR, Lidar};
use stem_msgs::{ScanMsg, StateMsg, topic};
use stem_runtime::{Bus, Latency, Result, RuntimeError, StageArgs, now_ns};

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
    let world = sc.all_obstacles();
    let lidar = Lidar::new(&sc.lidar);
    // The true position (cast from where the drone is) and the estimated one (where the stack
    // thinks it is: the readings are placed there, as `stem_core::sim::scan_all_estimated`).
    let pick = |m: &StateMsg| {
        if sensor == GROUND_STATION_SENSOR {
            (sc.ground_station, sc.ground_station)
        } else {
            let a = m.true_positions[sensor - 1];
            let b = m.positions[sensor - 1];
            (Vec2::new(a[0], a[1]), Vec2::new(b[0], b[1]))
        }
    };
    let answer = |tick: u64, t: f64, (p, e): (Vec2, Vec2), lat: &mut Latency| {
        let t0 = now_ns();
        let mut scan = lidar.scan(p, &world, tick, sensor);
        scan.origin = e;
        let compute = now_ns().saturating_sub(t0);
        lat.compute(compute);
        cli.stage.maybe_stall(tick);
        out.publish(tick, t, compute, |m| m.set(sensor, &scan))
    };
    stem_runtime::follow_states(&bus, &role, &state, pick, answer, serde_json::json!({}))
}

fn main() -> std::process::ExitCode {
    stem_runtime::service(|cli: &Cli| topic::lidar_role(cli.drone.unwrap_or(0)), run)
}
