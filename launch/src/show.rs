//! `stem show SCENARIO --out world.png`: the world as in the thesis's figures 2.4 and 2.6.
//! `stem show RUN.mcap [--tick K]`: a tick of a recording, drawn from the file alone
//! ([`mcap_map`]).
//!
//! Draws every obstacle (known blue, unknown red), the ground station, the drones at their
//! initial positions, the tethers, the leader's targets and the LiDAR readings of every sensor
//! at tick 0: each drone's, and the ground station's when `[lidar] ground_station` is true,
//! cast against all obstacles (the true world).
//!
//! With `--freespace`, the free space of the initial chain instead of the raw readings, as in
//! the thesis's figures 3.4-3.6 and 4.1: for every pair `j` (tether `j`) its merged readings
//! `L_{j,j+1}` (dots in the colour of drone `j`), its optimal LP ellipse (dashed) and its
//! polygon `D_j` (translucent), computed exactly as tick 0 of `stem sim` computes them (same
//! scans, `d_emergency` shrink applied since no target is planned yet). `--lidar` then selects
//! the merged readings drawn: `all` adds the readings at range `R_L` (faint), `hits` draws only
//! those that hit an obstacle, `none` none.

use crate::CliError;
use crate::plot::{FigureStyle, PlotErrorKind, SIZE_RANGE, WorldMap};
use foxglove::Decode;
use foxglove::messages::{CylinderPrimitive, LaserScan, Pose, SceneEntity, SceneUpdate};
use std::path::PathBuf;
use stem_core::Vec2;
use stem_core::freespace::{MergedReading, PairPolygon, merged_readings};
use stem_core::geometry::{ConvexPolygon, Ellipse};
use stem_core::lidar::{GROUND_STATION_SENSOR, Lidar};
use stem_core::model::DroneState;
use stem_core::scenario::Scenario;
use stem_core::sim::{scan_all, shrink_flags};

/// Arguments of `stem show`.
#[derive(clap::Args, Debug)]
pub struct ShowArgs {
    /// Scenario file (TOML), or a recording (`RUN.mcap`) to draw one of its ticks.
    pub scenario: PathBuf,
    /// With a recording: the tick to draw (default the last recorded).
    #[arg(long)]
    pub tick: Option<u64>,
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
    /// Overlay the free space of the initial chain: merged readings, optimal LP ellipses and
    /// polygons of every pair (thesis figures 3.4-3.6, 4.1).
    #[arg(long)]
    pub freespace: bool,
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
    let style = FigureStyle::sized(args.width, args.height);
    let map = if args.scenario.extension().is_some_and(|e| e == "mcap") {
        mcap_map(&args.scenario, args.tick, style, args.lidar)?
    } else if let Some(t) = args.tick {
        return Err(CliError::Input(format!(
            "--tick {t}: only for a recording (RUN.mcap), not a scenario"
        )));
    } else {
        let scenario =
            Scenario::load(&args.scenario).map_err(|e| CliError::Input(e.to_string()))?;
        scenario_map(&scenario, style, args)
    };
    map.save(&args.out).map_err(|e| match e.kind {
        PlotErrorKind::Output => CliError::Input(e.to_string()),
        PlotErrorKind::Draw => CliError::Internal(e.to_string()),
    })?;
    println!("wrote {}", args.out.display());
    Ok(0)
}

fn scenario_map(scenario: &Scenario, style: FigureStyle, args: &ShowArgs) -> WorldMap {
    if args.freespace {
        free_space_map(scenario, style, args.lidar)
    } else {
        world_map(scenario, style, args.lidar)
    }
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

/// The free space of `scenario`'s initial chain, as tick 0 of `stem sim` computes it: the
/// scans of every sensor against the true world, the polygons with the `d_emergency` shrink.
/// Returns one pair per tether (tether 1 first) and the merged readings of each.
pub fn initial_free_space(scenario: &Scenario) -> (Vec<PairPolygon>, Vec<Vec<MergedReading>>) {
    let states: Vec<DroneState> = scenario
        .initial
        .iter()
        .map(|p| DroneState::at_rest(*p))
        .collect();
    let lidar = Lidar::new(&scenario.lidar);
    let world = scenario.all_obstacles();
    let (scans, gs_scan) = scan_all(&lidar, scenario, &states, &world, 0);
    let shrink = shrink_flags(&scenario.initial, None, scenario.params.shrink_distance);
    let pairs = stem_core::freespace::estimator(scenario).compute(
        &scenario.initial,
        scenario.ground_station,
        &scans,
        gs_scan.as_ref(),
        &shrink,
    );
    let merged = merged_readings(
        &scenario.initial,
        scenario.ground_station,
        &scans,
        gs_scan.as_ref(),
    );
    (pairs, merged)
}

/// The map of `scenario` at tick 0 with the free space of the initial chain (`stem show
/// --freespace`): obstacles, chain, leader targets, and for every pair its polygon, optimal
/// ellipse and the merged readings selected by `lidar`.
pub fn free_space_map(scenario: &Scenario, style: FigureStyle, lidar: LidarDrawing) -> WorldMap {
    let (pairs, merged) = initial_free_space(scenario);
    let nd = scenario.nd();
    let blocked = pairs.iter().filter(|p| p.flags.blocked).count();
    let title = format!(
        "{}: free space of the initial chain, {nd} polygon{} D_j shrunk by d_emergency = {} m{}",
        scenario.name,
        if nd == 1 { "" } else { "s" },
        scenario.params.d_emergency,
        if blocked > 0 {
            format!(" ({blocked} blocked)")
        } else {
            String::new()
        },
    );
    let mut map = WorldMap::with_style(title, style);
    map.obstacles(&scenario.obstacles);
    map.ground_station(scenario.ground_station);
    map.drones(&scenario.initial);
    map.tethers(scenario.ground_station, &scenario.initial);
    map.leader_targets(&scenario.targets);
    let readings: &[Vec<MergedReading>] = if lidar == LidarDrawing::None {
        &[]
    } else {
        &merged
    };
    map.free_space(&pairs, readings, lidar == LidarDrawing::All);
    map
}

/// `stem show RUN.mcap [--tick K]`: the map of tick `K` (default the last) drawn from the
/// recording alone, read back with the `mcap` crate's streaming reader (so a killed run's file
/// draws up to its last complete tick): the `/scene` message of that tick (obstacles, GS,
/// drones, tethers, polygons, the free space's LP ellipses, path, goals, C*, MPC prediction,
/// mapped obstacles), the trajectories from the `/state` messages up to it and the LiDAR hits
/// of its `/lidar/*` scans. The same picture as the run's own map figures, from another source.
pub fn mcap_map(
    path: &std::path::Path,
    tick: Option<u64>,
    style: FigureStyle,
    lidar: LidarDrawing,
) -> Result<WorldMap, CliError> {
    let bad = |m: String| CliError::Input(format!("{}: {m}", path.display()));
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let recording = Recording::read(&bytes).map_err(bad)?;
    let Some(last) = recording.scenes.len().checked_sub(1) else {
        return Err(bad("no /scene message".into()));
    };
    let k = tick.map_or(last, |t| t as usize);
    let Some(scene) = recording.scenes.get(k) else {
        return Err(bad(format!("tick {k} not recorded (ticks 0 to {last})")));
    };
    let scene =
        SceneUpdate::decode(&scene[..]).map_err(|e| bad(format!("/scene of tick {k}: {e}")))?;
    let title = format!("{} tick {k}, read back from run.mcap", recording.name);
    let mut map = WorldMap::with_style(title, style);
    scene_world(&mut map, &scene);
    let drones = scene_chain(&mut map, &scene);
    scene_plan(&mut map, &scene);
    recorded_trajectories(&mut map, &recording.states, k, drones);
    scene_predictions(&mut map, &scene);
    if lidar != LidarDrawing::None {
        recorded_scans(&mut map, &scene, &recording, lidar);
    }
    Ok(map)
}

/// What `stem show` reads back from a recording.
struct Recording {
    /// The `/scene` message of every tick, encoded, tick 0 first.
    scenes: Vec<Vec<u8>>,
    /// The `/state` message of every tick (JSON; `null` where it did not parse).
    states: Vec<serde_json::Value>,
    /// The `/lidar/*` scans: sensor, log time (ns), scan.
    scans: Vec<(usize, u64, LaserScan)>,
    /// `R_L` from the run's metadata (infinite without it).
    range_max: f64,
    /// The scenario's name from the run's metadata (empty without it).
    name: String,
}

impl Recording {
    /// Reads the MCAP file `bytes` up to its last complete chunk; an error names what is wrong
    /// with the file.
    fn read(bytes: &[u8]) -> Result<Recording, String> {
        if !bytes.starts_with(mcap::MAGIC) {
            return Err("not an MCAP file (no MCAP magic at its start)".into());
        }
        let stream =
            mcap::MessageStream::new(bytes).map_err(|e| format!("not an MCAP file: {e}"))?;
        let (range_max, name) = run_metadata(bytes);
        let mut recording = Recording {
            scenes: Vec::new(),
            states: Vec::new(),
            scans: Vec::new(),
            range_max,
            name,
        };
        for m in stream {
            // A truncated file (a killed run) ends at its last complete chunk.
            let Ok(m) = m else { break };
            match m.channel.topic.as_str() {
                "/scene" => recording.scenes.push(m.data.into_owned()),
                "/state" => recording
                    .states
                    .push(serde_json::from_slice(&m.data).unwrap_or_default()),
                t if t.starts_with("/lidar/") => {
                    let sensor = t
                        .strip_prefix("/lidar/drone-")
                        .and_then(|n| n.parse().ok())
                        .unwrap_or(GROUND_STATION_SENSOR);
                    if let Ok(s) = LaserScan::decode(&m.data[..]) {
                        recording.scans.push((sensor, m.log_time, s));
                    }
                }
                _ => {}
            }
        }
        Ok(recording)
    }
}

/// `R_L` and the scenario's name from the run's metadata record (infinite and empty when the
/// file has none).
fn run_metadata(bytes: &[u8]) -> (f64, String) {
    let mut range_max = f64::INFINITY;
    let mut name = String::new();
    if let Ok(records) = mcap::read::LinearReader::new(bytes) {
        for r in records {
            let Ok(r) = r else { break };
            if let mcap::records::Record::Metadata(m) = r
                && m.name == crate::mcaplog::METADATA
            {
                range_max = m
                    .metadata
                    .get("lidar.range_max")
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(range_max);
                name = m.metadata.get("scenario").cloned().unwrap_or_default();
                break;
            }
        }
    }
    (range_max, name)
}

/// The position of a pose in the plane (the origin without one).
fn pose_position(p: &Option<Pose>) -> Vec2 {
    let q = p.as_ref().and_then(|p| p.position.as_ref());
    Vec2::new(q.map_or(0.0, |q| q.x), q.map_or(0.0, |q| q.y))
}

/// The heading of a pose, rad (0 without one).
fn pose_yaw(p: &Option<Pose>) -> f64 {
    p.as_ref()
        .and_then(|p| p.orientation.as_ref())
        .map_or(0.0, |q| 2.0 * q.z.atan2(q.w))
}

/// The ellipse a cylinder of the scene stands for (an obstacle).
fn cylinder_ellipse(c: &CylinderPrimitive) -> Ellipse {
    let s = c.size.as_ref();
    Ellipse::new(
        pose_position(&c.pose),
        s.map_or(1.0, |s| 0.5 * s.x).max(1e-6),
        s.map_or(1.0, |s| 0.5 * s.y).max(1e-6),
        pose_yaw(&c.pose),
    )
}

/// The points of line `i` of entity `e` (none if it has no such line).
fn entity_line(e: &SceneEntity, i: usize) -> Vec<Vec2> {
    e.lines.get(i).map_or(Vec::new(), |l| {
        l.points.iter().map(|p| Vec2::new(p.x, p.y)).collect()
    })
}

/// The entity `id` of the scene.
fn entity<'a>(scene: &'a SceneUpdate, id: &str) -> Option<&'a SceneEntity> {
    scene.entities.iter().find(|e| e.id == id)
}

/// The world of a scene: its obstacles (known or not by their id) and the obstacles the
/// planner mapped.
fn scene_world(map: &mut WorldMap, scene: &SceneUpdate) {
    for e in &scene.entities {
        if let Some(kind) = e.id.strip_prefix("obstacle/")
            && let Some(c) = e.cylinders.first()
        {
            map.obstacle(&cylinder_ellipse(c), kind.starts_with("known"));
        }
    }
    if let Some(m) = entity(scene, "mapped") {
        let rows: Vec<[f64; 5]> = m
            .cylinders
            .iter()
            .map(|c| {
                let e = cylinder_ellipse(c);
                let (a, b) = e.semi_axes();
                [e.center().x, e.center().y, a, b, e.angle()]
            })
            .collect();
        map.mapped_obstacles(&rows);
    }
}

/// The chain of a scene: the ground station, the drones and the tethers; returns the number of
/// drones.
fn scene_chain(map: &mut WorldMap, scene: &SceneUpdate) -> usize {
    let gs = entity(scene, "ground_station")
        .and_then(|e| e.cubes.first())
        .map_or(Vec2::zeros(), |c| pose_position(&c.pose));
    let drones: Vec<Vec2> = entity(scene, "drones").map_or(Vec::new(), |e| {
        e.spheres.iter().map(|s| pose_position(&s.pose)).collect()
    });
    map.ground_station(gs);
    map.drones(&drones);
    map.tethers(gs, &drones);
    drones.len()
}

/// The plan of a scene: the targets C*, the goals, the polygons and the path.
fn scene_plan(map: &mut WorldMap, scene: &SceneUpdate) {
    if let Some(t) = entity(scene, "targets") {
        let c: Vec<Vec2> = t.spheres.iter().map(|s| pose_position(&s.pose)).collect();
        if !c.is_empty() {
            map.configuration(&c, crate::plot::Marker::Star, "targets C*");
        }
    }
    if let Some(g) = entity(scene, "goals") {
        map.goals(
            &g.spheres
                .iter()
                .map(|s| pose_position(&s.pose))
                .collect::<Vec<_>>(),
        );
    }
    if let Some(p) = entity(scene, "polygons") {
        let polys: Vec<ConvexPolygon> = (0..p.lines.len())
            .map(|i| ConvexPolygon::from_ccw(entity_line(p, i)))
            .collect();
        map.polytopes(&polys);
        map.optimal_ellipses(&scene_ellipses(scene, polys.len()));
    }
    if let Some(p) = entity(scene, "path") {
        let pts = entity_line(p, 0);
        if pts.len() >= 2 {
            map.path(&pts);
        }
    }
}

/// The LP ellipses of a scene's `n` tethers (entities `ellipse/J`, J from 1; none where the
/// scene has no such entity).
fn scene_ellipses(scene: &SceneUpdate, n: usize) -> Vec<Option<Ellipse>> {
    (1..=n)
        .map(|j| {
            entity(scene, &format!("ellipse/{j}"))
                .and_then(|e| e.cylinders.first())
                .map(cylinder_ellipse)
        })
        .collect()
}

/// The trajectory of each of the `drones` drones up to tick `k`, from the `/state` messages.
fn recorded_trajectories(
    map: &mut WorldMap,
    states: &[serde_json::Value],
    k: usize,
    drones: usize,
) {
    for i in 0..drones {
        let traj: Vec<Vec2> = states
            .iter()
            .take(k + 1)
            .filter_map(|s| s["positions"].get(i))
            .filter_map(|p| Some(Vec2::new(p.get(0)?.as_f64()?, p.get(1)?.as_f64()?)))
            .collect();
        if traj.len() >= 2 {
            map.trajectory(i + 1, &traj);
        }
    }
}

/// The MPC's predicted trajectories of a scene, one line per drone.
fn scene_predictions(map: &mut WorldMap, scene: &SceneUpdate) {
    if let Some(p) = entity(scene, "mpc_prediction") {
        for i in 0..p.lines.len() {
            let pts = entity_line(p, i);
            if pts.len() >= 2 {
                map.predicted(i + 1, &pts);
            }
        }
    }
}

/// The LiDAR readings selected by `lidar` of the scans taken at the scene's time.
fn recorded_scans(
    map: &mut WorldMap,
    scene: &SceneUpdate,
    recording: &Recording,
    lidar: LidarDrawing,
) {
    let t = scene
        .entities
        .first()
        .and_then(|e| e.timestamp)
        .map_or(0, |s| {
            u64::from(s.sec()) * 1_000_000_000 + u64::from(s.nsec())
        });
    for (sensor, _, s) in recording.scans.iter().filter(|(_, lt, _)| *lt == t) {
        let scan = stem_core::lidar::Scan {
            origin: pose_position(&s.pose),
            ranges: s.ranges.clone(),
            range_max: recording.range_max,
        };
        if lidar == LidarDrawing::All {
            map.lidar(*sensor, &scan);
        } else {
            map.lidar_hits(*sensor, &scan);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::{POLYGON_ALPHA, drone_color};
    use std::path::Path;
    use stem_core::freespace::polygon_ellipse_overlap_area;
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
            on_unknown: stem_core::scenario::OnUnknown::Stop,
            on_unreachable: stem_core::scenario::OnUnreachable::End,
            max_replans: 5,
            obstacles: vec![
                ob(3.5, 4.0, 1.5, 1.0, 0.0, true),
                ob(8.0, 2.5, 1.0, 2.0, 0.4, true),
                ob(9.0, 7.5, 1.2, 1.2, 0.0, false),
            ],
            params: Params::default(),
            lidar: LidarParams::default(),
            plant: stem_core::scenario::PlantParams::default(),
            methods: Default::default(),
            source: String::new(),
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

    fn thesis_known() -> Scenario {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/thesis-known.toml");
        Scenario::load(&path).expect("thesis-known loads")
    }

    #[test]
    fn freespace_polygons_of_thesis_known_hold_their_tether_and_no_obstacle() {
        let s = thesis_known();
        let (pairs, merged) = initial_free_space(&s);
        assert_eq!(pairs.len(), 3);
        assert_eq!(merged.len(), 3);
        for (j, p) in pairs.iter().enumerate() {
            assert!(!p.flags.blocked, "pair {} blocked", j + 1);
            assert!(p.ellipse.is_some(), "pair {} has its LP ellipse", j + 1);
            let a = s.initial[j];
            let b = s.initial.get(j + 1).copied().unwrap_or(s.ground_station);
            // Convex, so holding both ends means holding the whole tether.
            assert!(
                p.polygon.contains(a, 1e-9) && p.polygon.contains(b, 1e-9),
                "D_{} holds its tether",
                j + 1
            );
            for o in &s.obstacles {
                let overlap = polygon_ellipse_overlap_area(&p.polygon.vertices, &o.ellipse);
                assert!(
                    overlap < 1e-9,
                    "D_{} overlaps an obstacle by {overlap} m^2",
                    j + 1
                );
            }
            assert!(
                merged[j].iter().any(|r| r.hit),
                "pair {} sees obstacles",
                j + 1
            );
        }
    }

    #[test]
    fn freespace_render_shows_each_polygon_in_its_colour() {
        let s = thesis_known();
        let style = FigureStyle::default();
        let w = style.width;
        let map = free_space_map(&s, style, LidarDrawing::All);
        let (buf, proj) = map.render_rgb().expect("renders");
        let (pairs, _) = initial_free_space(&s);
        // Sample points at least 0.2 m inside or outside every polygon: white under the fills of
        // the polygons that contain the point, drawn in pair order with alpha POLYGON_ALPHA,
        // except where a reading, an ellipse, a grid line, the chain or a label is drawn over
        // it. Most of the points of each polygon must have exactly that colour.
        let mut b = crate::plot::Bounds::EMPTY;
        pairs
            .iter()
            .flat_map(|p| p.polygon.vertices.iter())
            .for_each(|v| b.include_point(*v));
        let (mut total, mut tinted) = (vec![0usize; pairs.len()], vec![0usize; pairs.len()]);
        let step = 0.1;
        let mut y = b.y_min;
        while y <= b.y_max {
            let mut x = b.x_min;
            while x <= b.x_max {
                let q = Vec2::new(x, y);
                let v: Vec<f64> = pairs.iter().map(|p| p.polygon.max_violation(q)).collect();
                if v.iter().all(|&m| m.abs() > 0.2) && v.iter().any(|&m| m < 0.0) {
                    let mut expected = (255.0, 255.0, 255.0);
                    for (j, _) in v.iter().enumerate().filter(|(_, m)| **m < 0.0) {
                        let c = drone_color(j + 1);
                        let mix = |under: f64, over: u8| {
                            f64::from(over) * POLYGON_ALPHA + under * (1.0 - POLYGON_ALPHA)
                        };
                        expected = (
                            mix(expected.0, c.0),
                            mix(expected.1, c.1),
                            mix(expected.2, c.2),
                        );
                    }
                    let (r, g, bl) = rgb_at(&buf, w, proj.pixel(q));
                    let close = |v: u8, e: f64| (f64::from(v) - e).abs() <= 3.0;
                    let ok = close(r, expected.0) && close(g, expected.1) && close(bl, expected.2);
                    for (j, _) in v.iter().enumerate().filter(|(_, m)| **m < 0.0) {
                        total[j] += 1;
                        tinted[j] += ok as usize;
                    }
                }
                x += step;
            }
            y += step;
        }
        for j in 0..pairs.len() {
            assert!(total[j] >= 50, "D_{}: {} sample points", j + 1, total[j]);
            assert!(
                tinted[j] * 2 > total[j],
                "D_{}: {} of {} pixels in the colours of the polygons over them",
                j + 1,
                tinted[j],
                total[j]
            );
        }
    }

    #[test]
    fn freespace_flag_keeps_the_plain_picture_otherwise() {
        let dir = unique_dir();
        let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/thesis-known.toml");
        let mut args = ShowArgs {
            scenario,
            out: dir.join("plain.png"),
            width: 600,
            height: 500,
            lidar: LidarDrawing::All,
            freespace: false,
            tick: None,
        };
        assert!(matches!(run(&args), Ok(0)));
        args.out = dir.join("freespace.png");
        args.freespace = true;
        assert!(matches!(run(&args), Ok(0)));
        let plain = std::fs::read(dir.join("plain.png")).expect("plain written");
        let fs = std::fs::read(dir.join("freespace.png")).expect("freespace written");
        assert_ne!(plain, fs, "--freespace draws another picture");
        // The plain picture is world_map's.
        let s = thesis_known();
        let (a, _) = world_map(&s, FigureStyle::sized(600, 500), LidarDrawing::All)
            .render_rgb()
            .expect("renders");
        let (b, _) = free_space_map(&s, FigureStyle::sized(600, 500), LidarDrawing::All)
            .render_rgb()
            .expect("renders");
        assert_ne!(a, b);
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
            freespace: false,
            tick: None,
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
            freespace: false,
            tick: None,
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
