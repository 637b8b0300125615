//! `stem show SCENARIO --out world.png`: the world as in the thesis's figures 2.4 and 2.6.
//!
//! Draws every obstacle (known blue, unknown red), the ground station, the drones at their
//! initial positions, the tethers, the leader's targets and the LiDAR readings of every sensor
//! at tick 0: each drone's, and the ground station's when `[lidar] ground_station` is true,
//! cast against all obstacles (the true world).

use crate::CliError;
use crate::plot::{FigureStyle, PlotErrorKind, SIZE_RANGE, WorldMap};
use std::path::PathBuf;
use stem_core::Vec2;
use stem_core::lidar::{GROUND_STATION_SENSOR, Lidar};
use stem_core::scenario::Scenario;

/// Arguments of `stem show`.
#[derive(clap::Args, Debug)]
pub struct ShowArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Output PNG (parent directories are created).
    #[arg(long, default_value = "world.png")]
    pub out: PathBuf,
    /// Image width, pixels.
    #[arg(long, default_value_t = 1200, value_parser = clap::value_parser!(u32).range(i64::from(SIZE_RANGE.0)..=i64::from(SIZE_RANGE.1)))]
    pub width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u32).range(i64::from(SIZE_RANGE.0)..=i64::from(SIZE_RANGE.1)))]
    pub height: u32,
    /// Which LiDAR readings to draw.
    #[arg(long, value_enum, default_value_t = LidarDrawing::All)]
    pub lidar: LidarDrawing,
}

/// Which LiDAR readings `stem show` draws.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum LidarDrawing {
    /// Hits, and the beams that hit nothing as faint dots at range R_L.
    All,
    /// Only the beams that hit an obstacle.
    Hits,
    /// No readings.
    None,
}

/// Draws the scenario; returns the exit code (0 once the PNG is written).
///
/// Errors: an unreadable or invalid scenario, or an output path that cannot be written, is
/// [`CliError::Input`] (exit 2); any other drawing failure is [`CliError::Internal`].
pub fn run(args: &ShowArgs) -> Result<u8, CliError> {
    let scenario = Scenario::load(&args.scenario).map_err(|e| CliError::Input(e.to_string()))?;
    let map = world_map(
        &scenario,
        FigureStyle::sized(args.width, args.height),
        args.lidar,
    );
    map.save(&args.out).map_err(|e| match e.kind {
        PlotErrorKind::Output => CliError::Input(e.to_string()),
        PlotErrorKind::Draw => CliError::Internal(e.to_string()),
    })?;
    println!("wrote {}", args.out.display());
    Ok(0)
}

/// The map of `scenario` at tick 0: obstacles, ground station, chain, leader targets and the
/// readings of every sensor selected by `lidar`.
pub fn world_map(scenario: &Scenario, style: FigureStyle, lidar: LidarDrawing) -> WorldMap {
    let known = scenario.obstacles.iter().filter(|o| o.known).count();
    let unknown = scenario.obstacles.len() - known;
    let nd = scenario.nd();
    let title = format!(
        "{}: {nd} drone{}, {known} known + {unknown} unknown obstacle{}",
        scenario.name,
        if nd == 1 { "" } else { "s" },
        if known + unknown == 1 { "" } else { "s" },
    );
    let mut map = WorldMap::with_style(title, style);
    // Legend rows follow the call order: world, chain, mission, sensors.
    map.obstacles(&scenario.obstacles);
    map.ground_station(scenario.ground_station);
    map.drones(&scenario.initial);
    map.tethers(scenario.ground_station, &scenario.initial);
    map.leader_targets(&scenario.targets);
    if lidar != LidarDrawing::None {
        let sensor = Lidar::new(&scenario.lidar);
        let world = scenario.all_obstacles();
        let mut sensors: Vec<(usize, Vec2)> = scenario
            .initial
            .iter()
            .enumerate()
            .map(|(k, p)| (k + 1, *p))
            .collect();
        if scenario.lidar.ground_station {
            sensors.push((GROUND_STATION_SENSOR, scenario.ground_station));
        }
        for (id, origin) in sensors {
            let scan = sensor.scan(origin, &world, 0, id);
            if lidar == LidarDrawing::All {
                map.lidar(id, &scan);
            } else {
                map.lidar_hits(id, &scan);
            }
        }
    }
    map
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;
    use stem_core::geometry::Ellipse;
    use stem_core::scenario::{LidarParams, Obstacle, Params};

    /// The thesis's section 4.1 start, with one unknown obstacle added.
    fn sample() -> Scenario {
        let ob = |x: f64, y: f64, a: f64, b: f64, ang: f64, known: bool| Obstacle {
            ellipse: Ellipse::new(Vec2::new(x, y), a, b, ang),
            known,
        };
        Scenario {
            name: "sample".into(),
            description: String::new(),
            ground_station: Vec2::zeros(),
            initial: vec![
                Vec2::new(3.0, 0.0),
                Vec2::new(1.5, 0.0),
                Vec2::new(0.5, 1.5),
            ],
            targets: vec![Vec2::new(11.5, 8.5), Vec2::new(14.0, 6.0)],
            max_ticks: 100,
            obstacles: vec![
                ob(3.5, 4.0, 1.5, 1.0, 0.0, true),
                ob(8.0, 2.5, 1.0, 2.0, 0.4, true),
                ob(9.0, 7.5, 1.2, 1.2, 0.0, false),
            ],
            params: Params::default(),
            lidar: LidarParams::default(),
            param_rows: vec![],
        }
    }

    fn unique_dir() -> PathBuf {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        std::env::temp_dir().join(format!("stem-show-{}-{nanos}", std::process::id()))
    }

    fn rgb_at(buf: &[u8], width: u32, (x, y): (i32, i32)) -> (u8, u8, u8) {
        let i = (y as usize * width as usize + x as usize) * 3;
        (buf[i], buf[i + 1], buf[i + 2])
    }

    #[test]
    fn renders_the_sample_world_with_obstacle_colours() {
        let s = sample();
        let map = world_map(&s, FigureStyle::default(), LidarDrawing::All);
        let (buf, proj) = map.render_rgb().expect("renders");
        let w = FigureStyle::default().width;
        // Centres of the known obstacles are blue-ish, of the unknown one red-ish.
        for o in &s.obstacles {
            let (r, g, b) = rgb_at(&buf, w, proj.pixel(o.ellipse.center()));
            if o.known {
                assert!(
                    b > 150 && b > r + 40,
                    "known at {:?}: {r},{g},{b}",
                    o.ellipse.center()
                );
            } else {
                assert!(
                    r > 150 && r > b + 40,
                    "unknown at {:?}: {r},{g},{b}",
                    o.ellipse.center()
                );
            }
        }
        // Everything drawn is inside the view.
        let d = map.data_bounds();
        assert!(proj.bounds.contains(d.x_min, d.y_min) && proj.bounds.contains(d.x_max, d.y_max));
    }

    #[test]
    fn writes_a_png_of_the_requested_size() {
        let dir = unique_dir();
        let path = dir.join("world.png");
        let map = world_map(&sample(), FigureStyle::sized(900, 700), LidarDrawing::All);
        map.save(&path).expect("saves");
        let bytes = std::fs::read(&path).expect("readable");
        let be = |s: &[u8]| u32::from_be_bytes([s[0], s[1], s[2], s[3]]);
        assert_eq!((be(&bytes[16..20]), be(&bytes[20..24])), (900, 700));
        assert!(
            bytes.len() > 10_000,
            "a real picture, not a blank one: {} bytes",
            bytes.len()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_scenario_is_an_input_error() {
        let args = ShowArgs {
            scenario: Path::new("/nonexistent/stem/scenario.toml").to_path_buf(),
            out: unique_dir().join("x.png"),
            width: 1200,
            height: 1000,
            lidar: LidarDrawing::All,
        };
        match run(&args) {
            Err(CliError::Input(m)) => {
                assert!(m.contains("/nonexistent/stem/scenario.toml"), "{m}")
            }
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    #[test]
    fn unwritable_output_is_an_input_error_naming_it() {
        let dir = unique_dir();
        std::fs::create_dir_all(&dir).expect("temp dir");
        let scenario = dir.join("s.toml");
        std::fs::write(
            &scenario,
            "name = \"s\"\n[chain]\ninitial = [[1.0, 0.0]]\n[mission]\ntargets = [[2.0, 1.0]]\n",
        )
        .expect("scenario written");
        // A regular file where a directory is needed.
        let blocker = dir.join("file");
        std::fs::write(&blocker, b"x").expect("blocker");
        let mut args = ShowArgs {
            scenario,
            out: blocker.join("world.png"),
            width: 400,
            height: 300,
            lidar: LidarDrawing::Hits,
        };
        match run(&args) {
            Err(CliError::Input(m)) => assert!(m.contains("world.png"), "{m}"),
            other => panic!("expected an input error, got {other:?}"),
        }
        args.out = dir.join("ok.png");
        assert!(matches!(run(&args), Ok(0)));
        assert!(args.out.is_file());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
