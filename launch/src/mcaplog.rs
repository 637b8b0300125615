//! `run.mcap` (issue 21): the run as Foxglove reads it, written tick by tick by `stem sim` and
//! by the graph's recorder from the same [`TickRecord`]s (so both files hold the same
//! messages), stamped with simulated time.
//!
//! Written with the `foxglove` crate (the Foxglove SDK): its channels and its MCAP writer are
//! the ones Foxglove itself reads, and the same channels can be served live over its WebSocket
//! protocol (`--live`) without a second encoder. The work is done off the recorder's
//! thread ([`RunLog`]). Channels:
//!
//! | topic | schema | per tick |
//! |---|---|---|
//! | `/scene` | `foxglove.SceneUpdate` (protobuf) | obstacles (known, unknown, mapped), GS, drones, tethers, polygons, the free space's LP ellipses, path Γ, goals, C*, MPC prediction |
//! | `/lidar/drone-N`, `/lidar/gs` | `foxglove.LaserScan` (protobuf) | one per sensor |
//! | `/state` | `stem.State` (JSON) | tick, t, positions, velocities |
//! | `/reference` | `stem.Reference` (JSON) | MPC branch and counters, references, predicted positions |
//! | `/directive` | `stem.Directive` (JSON) | phase, strategy, goals, C*, mapped obstacles |
//! | `/times` | `stem.StageTimes` (JSON) | stage times, ms |
//! | `/freespace` | `stem.FreeSpace` (JSON) | per tether: the polygon's vertices, its flags and inset (what `stem-replay` republishes) |
//! | `/faults` | `stem.Faults` (JSON) | once, at the end: the faults of the run |
//! | `/summary` | `stem.Summary` (JSON) | once, at the end: outcome, phases, safety, faults |
//!
//! The file is flushed as the run goes (the chunk closed and written at the end of a tick once
//! [`FLUSH_EVERY`] of wall time has passed since the last flush: every tick in real time),
//! so a run that is killed leaves a file whose chunks up to its last flush can be read by a
//! streaming reader (the summary section and the footer are missing; indexed readers refuse
//! such a file, `mcap recover` rebuilds them).

use crate::CliError;
use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, LaserScan, LinePrimitive, Point3, Pose, Quaternion,
    SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3, line_primitive,
};
use foxglove::{
    Channel, Context, McapCompression, McapWriteOptions, McapWriterHandle, PartialMetadata,
    RawChannel, Schema,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use stem_core::Vec2;
use stem_core::geometry::Ellipse;
use stem_core::lidar::{GROUND_STATION_SENSOR, Scan};
use stem_core::scenario::Scenario;
use stem_core::sim::{PairOutput, Summary, TickRecord};

/// Name of the attachment holding the scenario's TOML text.
pub const SCENARIO_ATTACHMENT: &str = "scenario.toml";

/// Name of the MCAP metadata record that describes the run ([`metadata`]).
pub const METADATA: &str = "stem";

/// What a reader needs besides the channels: the scenario's name, `Nd`, the LiDAR's range
/// (a `foxglove.LaserScan` has none: a beam at `range_max` hit nothing) and rays, the drone
/// radius and the tick period `ts`.
pub fn metadata(scenario: &Scenario) -> BTreeMap<String, String> {
    [
        ("scenario", scenario.name.clone()),
        ("drones", scenario.nd().to_string()),
        ("lidar.range_max", scenario.lidar.range.to_string()),
        ("lidar.rays", scenario.lidar.rays.to_string()),
        ("drone_radius", scenario.params.drone_radius.to_string()),
        ("ts", scenario.params.ts.to_string()),
        ("stem", env!("CARGO_PKG_VERSION").to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

/// The topic of a sensor's scans: `/lidar/drone-N`, or `/lidar/gs` for the ground station.
pub fn lidar_topic(sensor: usize) -> String {
    if sensor == GROUND_STATION_SENSOR {
        "/lidar/gs".to_string()
    } else {
        format!("/lidar/drone-{sensor}")
    }
}

/// The simulated time `t` (s) as the log time of a message, ns.
pub fn log_time(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

/// What a tick's record of `ticks.jsonl` does not hold and `run.mcap` does.
#[derive(Default)]
pub struct TickExtras {
    /// The scans, `(sensor, scan)`, sensor 0 the GS; drones in order, the GS last.
    pub scans: Vec<(usize, Scan)>,
    /// What the free space handed on, one entry per tether.
    pub pairs: Vec<PairOutput>,
    /// The MPC's counters after the tick (fallbacks, infeasible and tail ticks, ...).
    pub mpc: Option<stem_core::mpc::MpcStats>,
}

/// What the recorder hands to the writing thread.
enum Job {
    Tick(Box<TickRecord>, Box<TickExtras>),
    Finish(Box<Summary>, f64),
}

/// The log of one run: the channels, the MCAP file and the live server live in a thread of
/// their own in the kernel's idle class (`SCHED_IDLE`; the normal class at nice 19 while it is
/// more than a quarter of [`QUEUE`] behind), so that encoding, compressing and writing
/// take only the CPU the graph's stages leave; the ticks go to it through a bounded queue
/// (a recorder more than [`QUEUE`] ticks ahead waits: nothing is dropped).
pub struct RunLog {
    jobs: std::sync::mpsc::SyncSender<Job>,
    thread: std::thread::JoinHandle<Result<(), CliError>>,
    /// Jobs sent and not yet taken by the thread.
    queued: Arc<AtomicUsize>,
}

/// Puts the calling thread in the kernel's idle class when `idle`, else in the normal class
/// ([`stem_runtime::set_class`]). Returns whether the kernel took it.
fn set_idle(idle: bool) -> bool {
    use stem_runtime::SchedClass;
    stem_runtime::set_class(if idle {
        SchedClass::Idle
    } else {
        SchedClass::Normal
    })
}

/// Ticks the writing thread may fall behind before [`RunLog::tick`] waits.
pub const QUEUE: usize = 256;

impl RunLog {
    /// The log of a run of `scenario`: `mcap` is the file to write (`DIR/run.mcap`) or
    /// `None`, `live` the address to serve the channels on over the Foxglove WebSocket
    /// protocol (`HOST:PORT`, port 0 picks a free one) or `None`. Returns the log and the
    /// address bound.
    pub fn create(
        scenario: &Scenario,
        mcap: Option<&Path>,
        live: Option<&str>,
    ) -> Result<(Self, Option<String>), CliError> {
        let mut w = Writer::create(scenario, mcap)?;
        let bound = match live {
            Some(addr) => Some(w.serve(addr)?),
            None => None,
        };
        let (jobs, rx) = std::sync::mpsc::sync_channel::<Job>(QUEUE);
        let backlog = Arc::new(AtomicUsize::new(0));
        let queued = Arc::clone(&backlog);
        let thread = std::thread::Builder::new()
            .name("run.mcap".into())
            .spawn(move || {
                // Per thread on Linux: the stages keep their priority. Nice 19 first, kept
                // when the thread leaves the idle class: a writer that falls behind (a machine
                // busy with other work starves the idle class) is moved to the normal class
                // until it has caught up, so the queue never fills for want of CPU.
                let _ = rustix::process::nice(19);
                let mut idle = set_idle(true);
                let mut first_error = None;
                for job in rx {
                    let queued = backlog.fetch_sub(1, Ordering::Relaxed);
                    if idle && queued > QUEUE / 4 {
                        idle = !set_idle(false);
                    } else if !idle && queued < QUEUE / 16 {
                        idle = set_idle(true);
                    }
                    match job {
                        Job::Tick(rec, extras) => {
                            if first_error.is_none() {
                                first_error = w.tick(&rec, &extras).err();
                            }
                        }
                        Job::Finish(summary, t) => {
                            // The launcher waits for this: no longer only on idle cores.
                            set_idle(false);
                            return match first_error {
                                Some(e) => Err(e),
                                None => w.finish(&summary, t),
                            };
                        }
                    }
                }
                first_error.map_or(Ok(()), Err)
            })
            .map_err(|e| CliError::Internal(format!("run.mcap thread: {e}")))?;
        Ok((
            Self {
                jobs,
                thread,
                queued,
            },
            bound,
        ))
    }

    /// Queues tick `rec`, its scans (`(sensor, scan)`, sensor 0 the GS) and what the free
    /// space handed on (one entry per tether).
    pub fn tick(&mut self, rec: &TickRecord, extras: TickExtras) -> Result<(), CliError> {
        self.queued.fetch_add(1, Ordering::Relaxed);
        self.jobs
            .send(Job::Tick(Box::new(rec.clone()), Box::new(extras)))
            .map_err(|_| CliError::Internal("run.mcap: the writing thread ended".into()))
    }

    /// Queues the summary (stamped with the last tick's time `t`), then waits for the thread
    /// to write everything and close the file; the first write error, if any.
    pub fn finish(self, summary: &Summary, t: f64) -> Result<(), CliError> {
        self.queued.fetch_add(1, Ordering::Relaxed);
        let _ = self.jobs.send(Job::Finish(Box::new(summary.clone()), t));
        drop(self.jobs);
        self.thread
            .join()
            .map_err(|_| CliError::Internal("run.mcap: the writing thread panicked".into()))?
    }
}

/// The channels of one run, its MCAP file and its live server, if any.
struct Writer {
    ctx: Arc<Context>,
    file: Option<(McapWriterHandle<BufWriter<File>>, PathBuf)>,
    server: Option<foxglove::WebSocketServerHandle>,
    scene: Channel<SceneUpdate>,
    scans: BTreeMap<usize, Channel<LaserScan>>,
    state: Arc<RawChannel>,
    reference: Arc<RawChannel>,
    directive: Arc<RawChannel>,
    times: Arc<RawChannel>,
    free_space: Arc<RawChannel>,
    faults: Arc<RawChannel>,
    summary: Arc<RawChannel>,
    world: Vec<SceneEntity>,
    scenario: Scenario,
    /// The mapped obstacles last sent to the planner, drawn until the next replan.
    mapped: Vec<[f64; 5]>,
    /// When the file's chunk was last closed and written.
    flushed: std::time::Instant,
}

/// Wall time between two flushes of `run.mcap` (each closes the chunk and writes it): what a
/// killed run may lose of its recording at most (`ticks.jsonl` is flushed every tick).
pub const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_millis(200);

fn fox(path: &Path, e: foxglove::FoxgloveError) -> CliError {
    CliError::Internal(format!("{}: {e}", path.display()))
}

/// A JSON channel with a JSON schema of the given properties (`name: type`).
fn json_channel(
    ctx: &Arc<Context>,
    topic: &str,
    schema: &str,
    properties: &[(&str, serde_json::Value)],
) -> Result<Arc<RawChannel>, CliError> {
    let props: serde_json::Map<String, serde_json::Value> = properties
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    let doc = serde_json::json!({ "type": "object", "properties": props });
    let bytes = serde_json::to_vec(&doc).map_err(|e| CliError::Internal(e.to_string()))?;
    ctx.channel_builder(topic)
        .message_encoding("json")
        .schema(Schema::new(schema, "jsonschema", bytes))
        .build_raw()
        .map_err(|e| CliError::Internal(format!("channel {topic}: {e}")))
}

impl Writer {
    /// The channels of a run of `scenario`; `mcap` is the file to write (`DIR/run.mcap`), or
    /// `None` for a live view alone.
    fn create(scenario: &Scenario, mcap: Option<&Path>) -> Result<Self, CliError> {
        let ctx = Context::new();
        let file = match mcap {
            Some(path) => {
                // zstd at its fastest level, in the writing thread: a compressor thread pool
                // would take the core the graph's next stage needs.
                let options = McapWriteOptions::new()
                    .compression(Some(McapCompression::Zstd))
                    .compression_level(1)
                    .compression_threads(0)
                    .profile("stem")
                    .library(format!("stem {}", env!("CARGO_PKG_VERSION")));
                // Created (or truncated, as `ticks.jsonl` is) by us: the SDK's own
                // `create_new_buffered_file` refuses a file that exists.
                let file = File::create(path)
                    .map_err(|e| CliError::Input(format!("{}: {e}", path.display())))?;
                let handle = ctx
                    .mcap_writer_with_options(options)
                    .create(BufWriter::new(file))
                    .map_err(|e| fox(path, e))?;
                handle
                    .write_metadata(METADATA, metadata(scenario))
                    .map_err(|e| fox(path, e))?;
                if !scenario.source.is_empty() {
                    handle
                        .attach(&foxglove::McapAttachment {
                            log_time: 0,
                            create_time: 0,
                            name: SCENARIO_ATTACHMENT.into(),
                            media_type: "application/toml".into(),
                            data: std::borrow::Cow::Borrowed(scenario.source.as_bytes()),
                        })
                        .map_err(|e| fox(path, e))?;
                }
                Some((handle, path.to_path_buf()))
            }
            None => None,
        };
        let num = serde_json::json!({ "type": "number" });
        let text = serde_json::json!({ "type": "string" });
        let points = serde_json::json!({ "type": "array", "items": { "type": "array", "items": { "type": "number" } } });
        let state = json_channel(
            &ctx,
            "/state",
            "stem.State",
            &[
                ("tick", num.clone()),
                ("t", num.clone()),
                ("positions", points.clone()),
                ("velocities", points.clone()),
            ],
        )?;
        let reference = json_channel(
            &ctx,
            "/reference",
            "stem.Reference",
            &[
                ("tick", num.clone()),
                ("mpc", text.clone()),
                ("references", points.clone()),
                (
                    "predicted",
                    serde_json::json!({ "type": "array", "items": points }),
                ),
            ],
        )?;
        let directive = json_channel(
            &ctx,
            "/directive",
            "stem.Directive",
            &[
                ("tick", num.clone()),
                ("phase", text.clone()),
                ("strategy", text.clone()),
                ("goals", points.clone()),
                ("targets", points.clone()),
                ("mapped", points.clone()),
            ],
        )?;
        let times = json_channel(
            &ctx,
            "/times",
            "stem.StageTimes",
            &[
                ("tick", num.clone()),
                ("lidar", num.clone()),
                ("freespace", num.clone()),
                ("supervisor", num.clone()),
                ("planner", num.clone()),
                ("mpc", num.clone()),
                ("physics", num.clone()),
                ("tick_ms", num.clone()),
            ],
        )?;
        let free_space = json_channel(
            &ctx,
            "/freespace",
            "stem.FreeSpace",
            &[
                ("tick", num.clone()),
                (
                    "pairs",
                    serde_json::json!({ "type": "array", "items": { "type": "object" } }),
                ),
            ],
        )?;
        let faults = json_channel(
            &ctx,
            "/faults",
            "stem.Faults",
            &[(
                "faults",
                serde_json::json!({ "type": "array", "items": { "type": "object" } }),
            )],
        )?;
        let summary = json_channel(
            &ctx,
            "/summary",
            "stem.Summary",
            &[
                ("scenario", text.clone()),
                ("outcome", text),
                ("ticks", num),
            ],
        )?;
        let scene = ctx.channel_builder("/scene").build::<SceneUpdate>();
        Ok(Self {
            world: world_entities(scenario),
            scenario: scenario.clone(),
            mapped: Vec::new(),
            flushed: std::time::Instant::now(),
            ctx,
            file,
            server: None,
            scene,
            scans: BTreeMap::new(),
            state,
            reference,
            directive,
            times,
            free_space,
            faults,
            summary,
        })
    }

    /// Serves the channels live over the Foxglove WebSocket protocol on `addr` (`HOST:PORT`;
    /// port 0 picks a free one). Returns the address bound.
    fn serve(&mut self, addr: &str) -> Result<String, CliError> {
        let (host, port) = addr
            .rsplit_once(':')
            .and_then(|(h, p)| Some((h.to_string(), p.parse::<u16>().ok()?)))
            .ok_or_else(|| CliError::Input(format!("--live {addr}: expected HOST:PORT")))?;
        let server = self
            .ctx
            .websocket_server()
            .name("stem")
            .bind(host.as_str(), port)
            .start_blocking()
            .map_err(|e| CliError::Input(format!("--live {addr}: {e}")))?;
        let bound = format!("{host}:{}", server.port());
        self.server = Some(server);
        Ok(bound)
    }

    /// Logs tick `rec` and its scans (`(sensor, scan)`, sensor 0 the GS), then flushes the
    /// file's chunk.
    fn tick(&mut self, rec: &TickRecord, extras: &TickExtras) -> Result<(), CliError> {
        let scans = &extras.scans;
        let pairs = &extras.pairs;
        let ns = log_time(rec.t);
        let stamp = timestamp(ns);
        if !rec.mapped.is_empty() {
            self.mapped.clone_from(&rec.mapped);
        }
        let mut entities = self.world.clone();
        entities.extend(tick_entities(&self.scenario, rec, &self.mapped));
        for e in &mut entities {
            e.timestamp = Some(stamp);
        }
        self.scene.log_with_time(
            &SceneUpdate {
                deletions: Vec::new(),
                entities,
            },
            ns,
        );
        for (sensor, scan) in scans {
            let sensor = *sensor;
            let ctx = &self.ctx;
            let ch = self
                .scans
                .entry(sensor)
                .or_insert_with(|| ctx.channel_builder(lidar_topic(sensor)).build());
            let n = scan.len().max(1);
            ch.log_with_time(
                &LaserScan {
                    timestamp: Some(stamp),
                    frame_id: "world".into(),
                    pose: Some(pose(scan.origin, 0.0, 0.0)),
                    start_angle: 0.0,
                    end_angle: Scan::angle(n - 1, n),
                    ranges: scan.ranges.clone(),
                    intensities: Vec::new(),
                },
                ns,
            );
        }
        let meta = || PartialMetadata::with_log_time(ns);
        // Serialised straight from the record (no intermediate JSON values).
        let tick = rec.tick;
        self.state.log_with_meta(
            &json(&StateOut {
                tick,
                t: rec.t,
                positions: &rec.positions,
                velocities: &rec.velocities,
            }),
            meta(),
        );
        self.reference.log_with_meta(
            &json(&ReferenceOut {
                tick,
                mpc: rec.mpc,
                stats: extras.mpc.as_ref(),
                references: &rec.references,
                predicted: &rec.predicted,
            }),
            meta(),
        );
        self.directive.log_with_meta(
            &json(&DirectiveOut {
                tick,
                phase: rec.phase.name(),
                strategy: &stem_core::strategy::name_or_empty(&rec.strategy),
                goals: &rec.goals,
                targets: &rec.targets,
                mapped: &rec.mapped,
            }),
            meta(),
        );
        let t = &rec.times_ms;
        self.times.log_with_meta(
            &json(&TimesOut {
                tick,
                lidar: t.lidar,
                freespace: t.freespace,
                supervisor: t.supervisor,
                planner: t.planner,
                mpc: t.mpc,
                physics: t.physics,
                tick_ms: t.tick,
            }),
            meta(),
        );
        self.free_space
            .log_with_meta(&json(&FreeSpaceOut { tick, pairs }), meta());
        // Closing a chunk costs a compressor reset and an index per channel: once every
        // FLUSH_EVERY of wall time is enough for a killed run to lose at most that much.
        if let Some((handle, path)) = &self.file
            && self.flushed.elapsed() >= FLUSH_EVERY
        {
            handle.flush().map_err(|e| fox(path, e))?;
            self.flushed = std::time::Instant::now();
        }
        Ok(())
    }

    /// Logs the summary (stamped with the last tick's time `t`) and closes the file.
    fn finish(self, summary: &Summary, t: f64) -> Result<(), CliError> {
        let faults = serde_json::to_vec(&serde_json::json!({ "faults": summary.faults }))
            .map_err(|e| CliError::Internal(e.to_string()))?;
        self.faults
            .log_with_meta(&faults, PartialMetadata::with_log_time(log_time(t)));
        let bytes = serde_json::to_vec(summary).map_err(|e| CliError::Internal(e.to_string()))?;
        self.summary
            .log_with_meta(&bytes, PartialMetadata::with_log_time(log_time(t)));
        if let Some((handle, path)) = self.file {
            handle.close().map_err(|e| fox(&path, e))?;
        }
        if let Some(server) = self.server {
            drop(server.stop());
        }
        Ok(())
    }
}

/// A JSON message's bytes (serialising plain data cannot fail; empty if it did).
fn json<T: serde::Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec(v).unwrap_or_default()
}

#[derive(serde::Serialize)]
struct StateOut<'a> {
    tick: u64,
    t: f64,
    positions: &'a [[f64; 2]],
    velocities: &'a [[f64; 2]],
}

#[derive(serde::Serialize)]
struct ReferenceOut<'a> {
    tick: u64,
    mpc: stem_core::mpc::MpcOutcome,
    stats: Option<&'a stem_core::mpc::MpcStats>,
    references: &'a [[f64; 2]],
    predicted: &'a [Vec<[f64; 2]>],
}

#[derive(serde::Serialize)]
struct DirectiveOut<'a> {
    tick: u64,
    phase: &'a str,
    strategy: &'a str,
    goals: &'a [[f64; 2]],
    targets: &'a [[f64; 2]],
    mapped: &'a [[f64; 5]],
}

#[derive(serde::Serialize)]
struct TimesOut {
    tick: u64,
    lidar: f64,
    freespace: f64,
    supervisor: f64,
    planner: f64,
    mpc: f64,
    physics: f64,
    tick_ms: f64,
}

#[derive(serde::Serialize)]
struct FreeSpaceOut<'a> {
    tick: u64,
    pairs: &'a [PairOutput],
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn pose(p: Vec2, z: f64, yaw: f64) -> Pose {
    let h = 0.5 * yaw;
    Pose {
        position: Some(Vector3 { x: p.x, y: p.y, z }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: h.sin(),
            w: h.cos(),
        }),
    }
}

fn point(p: [f64; 2]) -> Point3 {
    Point3 {
        x: p[0],
        y: p[1],
        z: 0.0,
    }
}

fn entity(id: impl Into<String>) -> SceneEntity {
    SceneEntity {
        frame_id: "world".into(),
        id: id.into(),
        ..SceneEntity::default()
    }
}

fn cylinder(e: &Ellipse, color: Option<Color>) -> CylinderPrimitive {
    let (a, b) = e.semi_axes();
    CylinderPrimitive {
        pose: Some(pose(e.center(), 0.0, e.angle())),
        size: Some(Vector3 {
            x: 2.0 * a,
            y: 2.0 * b,
            z: 0.2,
        }),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color,
    }
}

fn line(kind: line_primitive::Type, points: Vec<Point3>, color: Option<Color>) -> LinePrimitive {
    LinePrimitive {
        r#type: kind as i32,
        pose: Some(pose(Vec2::zeros(), 0.0, 0.0)),
        thickness: 2.0,
        scale_invariant: true,
        points,
        color,
        ..LinePrimitive::default()
    }
}

fn sphere(p: [f64; 2], d: f64, color: Option<Color>) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(pose(Vec2::new(p[0], p[1]), 0.0, 0.0)),
        size: Some(Vector3 { x: d, y: d, z: d }),
        color,
    }
}

/// What does not change during a run: the obstacles (`obstacle/known/K`,
/// `obstacle/unknown/K`, numbered from 1 in scenario order) and the GS.
fn world_entities(scenario: &Scenario) -> Vec<SceneEntity> {
    let mut out = Vec::new();
    for (k, o) in scenario.obstacles.iter().enumerate() {
        let (kind, color) = if o.known {
            ("known", rgba(0.45, 0.45, 0.45, 0.8))
        } else {
            ("unknown", rgba(0.95, 0.55, 0.1, 0.6))
        };
        let mut e = entity(format!("obstacle/{kind}/{}", k + 1));
        e.cylinders.push(cylinder(&o.ellipse, color));
        out.push(e);
    }
    let gs = scenario.ground_station;
    let mut e = entity("ground_station");
    e.cubes.push(CubePrimitive {
        pose: Some(pose(gs, 0.0, 0.0)),
        size: Some(Vector3 {
            x: 0.6,
            y: 0.6,
            z: 0.6,
        }),
        color: rgba(0.1, 0.1, 0.1, 1.0),
    });
    out.push(e);
    out
}

/// What a tick shows: drones, tethers, polygons, the LP ellipses (`ellipse/J`, J the tether
/// from 1), the path, goals, C*, the MPC prediction and the mapped obstacles.
fn tick_entities(
    scenario: &Scenario,
    rec: &TickRecord,
    mapped_rows: &[[f64; 5]],
) -> Vec<SceneEntity> {
    use line_primitive::Type::{LineLoop, LineStrip};
    let gs = [scenario.ground_station.x, scenario.ground_station.y];
    let d = 2.0 * scenario.params.drone_radius;
    let mut drones = entity("drones");
    for p in &rec.positions {
        drones
            .spheres
            .push(sphere(*p, d, rgba(0.12, 0.35, 0.85, 1.0)));
    }
    let mut tethers = entity("tethers");
    let mut chain: Vec<Point3> = rec.positions.iter().map(|p| point(*p)).collect();
    chain.push(point(gs));
    tethers
        .lines
        .push(line(LineStrip, chain, rgba(0.0, 0.0, 0.0, 1.0)));
    let mut polygons = entity("polygons");
    for poly in &rec.polytopes {
        polygons.lines.push(line(
            LineLoop,
            poly.iter().map(|v| point(*v)).collect(),
            rgba(0.1, 0.65, 0.25, 1.0),
        ));
    }
    // The LP ellipse of tether J as `ellipse/J` (a flat translucent cylinder), when it has one.
    let ellipses = rec.ellipses.iter().enumerate().filter_map(|(j, row)| {
        let e = row.as_ref().and_then(stem_core::map::row_ellipse)?;
        let mut ent = entity(format!("ellipse/{}", j + 1));
        ent.cylinders
            .push(cylinder(&e, rgba(0.1, 0.65, 0.25, 0.15)));
        Some(ent)
    });
    let mut path = entity("path");
    if !rec.targets.is_empty() {
        let mut pts = vec![point(gs)];
        pts.extend(rec.targets.iter().rev().map(|p| point(*p)));
        path.lines
            .push(line(LineStrip, pts, rgba(0.0, 0.7, 0.8, 0.8)));
    }
    let mut goals = entity("goals");
    for g in &rec.goals {
        goals
            .spheres
            .push(sphere(*g, 0.25, rgba(0.9, 0.1, 0.6, 1.0)));
    }
    let mut targets = entity("targets");
    for c in &rec.targets {
        targets
            .spheres
            .push(sphere(*c, 0.4, rgba(1.0, 0.85, 0.0, 1.0)));
    }
    let mut predicted = entity("mpc_prediction");
    let nd = rec.positions.len();
    for i in 0..nd {
        let pts: Vec<Point3> = rec
            .predicted
            .iter()
            .filter_map(|step| step.get(i))
            .map(|p| point(*p))
            .collect();
        if !pts.is_empty() {
            predicted
                .lines
                .push(line(LineStrip, pts, rgba(0.5, 0.2, 0.8, 0.9)));
        }
    }
    let mut mapped = entity("mapped");
    for m in mapped_rows {
        let e = Ellipse::new(Vec2::new(m[0], m[1]), m[2], m[3], m[4]);
        mapped
            .cylinders
            .push(cylinder(&e, rgba(0.85, 0.15, 0.15, 0.35)));
    }
    let mut out = vec![drones, tethers, polygons];
    out.extend(ellipses);
    out.extend([path, goals, targets, predicted, mapped]);
    out
}
