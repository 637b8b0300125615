//! The recorder of the process graph: subscribes to every topic, rebuilds each tick's
//! [`TickRecord`] from the messages of that tick, and writes the run directory of design 3.3
//! (`ticks.jsonl` and `trajectory.csv` flushed every tick, `summary.json` and `plots/` at the
//! end): the same files `stem sim` writes. `stem launch` runs it in the launcher; `stem record`
//! runs it alone for a graph started by hand (`launch/graph.sh`).

use crate::CliError;
use crate::figures;
use crate::mcaplog::RunLog;
use crate::sim::{CONTRACT_COLUMNS, TETHER_COLUMNS, io_err, write_err, write_rows};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use stem_core::Vec2;
use stem_core::model::DroneState;
use stem_core::mpc::{MpcOutcome, MpcStats};
use stem_core::plant::{SafetySummary, Substep};
use stem_core::scenario::PlantModel;
use stem_core::scenario::Scenario;
use stem_core::sim::{
    FaultRecord, StageTimes, Summary, TickRecord, summary_message, timing_summary,
};
use stem_core::supervisor::{Outcome, PhaseRecord};
use stem_core::tethered::PlantSummary;
use stem_core::tethered::TetherSample;
use stem_msgs::{
    DirectiveMsg, PhysicsMsg, PolytopesMsg, ReferenceMsg, ReportAssembler, ReportMsg, ScanMsg,
    StateMsg, topic,
};
use stem_runtime::{Bus, In, RuntimeError, Waiter, Wake, wait, waitset};

/// The MPC's part of a tick: branch, predicted positions, references, compute ns, counters.
type RefPart = (MpcOutcome, Vec<Vec<[f64; 2]>>, Vec<[f64; 2]>, u64, MpcStats);

/// The state of a tick: time, positions, velocities, publish stamp.
type StatePart = (f64, Vec<[f64; 2]>, Vec<[f64; 2]>, u64);

/// One physics substep as received: time, true states, tethers, masses.
#[derive(Clone, Default)]
struct Sub {
    t: f64,
    states: Vec<DroneState>,
    tethers: Vec<TetherSample>,
    masses: Vec<f64>,
}

/// The polygons, flags, insets and LP ellipses of a `polytopes` message, as `stem sim`
/// records them.
fn pair_outputs(m: &PolytopesMsg) -> Vec<stem_core::sim::PairOutput> {
    use stem_msgs::{PAIR_BLOCKED, PAIR_READING_VIOLATION, PAIR_REDUCED};
    m.polygons()
        .iter()
        .zip(m.flags())
        .zip(m.insets())
        .zip(m.ellipses())
        .map(|(((p, f), inset), ellipse)| {
            let flags = stem_core::freespace::PolygonFlags {
                blocked: f & PAIR_BLOCKED != 0,
                reduced: f & PAIR_REDUCED != 0,
                reading_violation: f & PAIR_READING_VIOLATION != 0,
                ..Default::default()
            };
            stem_core::sim::PairOutput::of(p, flags, *inset, ellipse)
        })
        .collect()
}

fn subs_of(m: &PhysicsMsg) -> Vec<Sub> {
    let nd = (m.nd as usize).min(stem_msgs::MAX_DRONES);
    let nt = (m.tether_count as usize).min(stem_msgs::MAX_DRONES);
    (0..(m.substeps as usize).min(stem_msgs::MAX_SUBSTEPS))
        .map(|k| Sub {
            t: m.times[k],
            states: m.states[k][..nd]
                .iter()
                .map(|s| DroneState {
                    p: Vec2::new(s[0], s[1]),
                    v: Vec2::new(s[2], s[3]),
                })
                .collect(),
            tethers: m.tethers[k][..nt]
                .iter()
                .map(|x| TetherSample {
                    unwound: x[0],
                    span: x[1],
                    tension: x[2],
                    slack: x[3] != 0.0,
                    winch_rate: x[4],
                    winch_torque: x[5],
                })
                .collect(),
            masses: if nt > 0 {
                m.masses[k][..nd].to_vec()
            } else {
                Vec::new()
            },
        })
        .collect()
}

/// Vertices of every polygon, the free space's compute time, its flags and LP ellipse per
/// polygon.
type PolygonsPart = (Vec<Vec<[f64; 2]>>, u64, Vec<u32>, Vec<Option<[f64; 5]>>);

/// Everything of one tick that has arrived so far.
#[derive(Default)]
struct Slot {
    state: Option<StatePart>,
    directive: Option<DirectiveMsg>,
    polygons: Option<PolygonsPart>,
    reference: Option<RefPart>,
    lidar_ns: u64,
    /// The scans, `(sensor, scan)`, kept only for `run.mcap`.
    scans: Vec<(usize, stem_core::lidar::Scan)>,
    /// What the free space handed on, kept only for `run.mcap`.
    free_space: Vec<stem_core::sim::PairOutput>,
    physics: Vec<Sub>,
    physics_done: Option<(Vec<[f64; 2]>, u64, u64, bool)>,
}

/// What a stage said at the end of the run.
#[derive(Default, Debug)]
struct Reports {
    safety: Option<SafetySummary>,
    aborted: bool,
    missed_ticks: u64,
    phases: Option<Vec<PhaseRecord>>,
    plant: Option<PlantSummary>,
    faults: Vec<FaultRecord>,
    /// The messages the stages refused (receive-side checks, `rejected` in every report).
    rejected: Vec<FaultRecord>,
    outcome: Option<Outcome>,
    mpc: Option<MpcStats>,
    mpc_deadline_misses: u64,
    freespace_deadline_misses: u64,
    /// Each stage's `latency` report, by role.
    latency: BTreeMap<String, serde_json::Value>,
    /// The physics's end-to-end tick percentiles.
    tick: Option<serde_json::Value>,
    /// The supervisor's offline plan before tick 0, ms.
    offline_planner_ms: Option<f64>,
    /// The supervisor's map (`on_unknown = "replan"`).
    map: Option<stem_core::map::MapSummary>,
    /// The links between hosts that the primary host's bridge saw go silent (issue 22).
    link_faults: Vec<FaultRecord>,
}

/// Per-tick progress a host can show.
pub struct Progress {
    /// Tick just written.
    pub tick: u64,
    /// Phase and strategy.
    pub phase: String,
}

/// The recorder: its ports, the files and what it has rebuilt.
pub struct Recorder {
    scenario: Scenario,
    out: PathBuf,
    /// Keeps the recorder's node (and so its ports) alive.
    bus: Bus,
    state: In<StateMsg>,
    scans: Vec<In<ScanMsg>>,
    polytopes: In<PolytopesMsg>,
    directive: In<DirectiveMsg>,
    reference: In<ReferenceMsg>,
    physics: In<PhysicsMsg>,
    report: In<ReportMsg>,
    /// The wait set of [`Recorder::step`], made once (not one epoll descriptor per tick).
    ws: Waiter,
    ticks_file: BufWriter<File>,
    traj_file: BufWriter<File>,
    slots: BTreeMap<u64, Slot>,
    /// The tick records, kept for the plots only (a long run without plots keeps none).
    records: Vec<TickRecord>,
    written: u64,
    /// Whether to keep the tick records for the plots.
    pub keep_records: bool,
    times: Vec<StageTimes>,
    planner_times: Vec<f64>,
    /// The free-space invariant against the true world, tick by tick (as `stem sim`).
    polygon_audit: stem_core::plant::PolygonAudit,
    world: Vec<stem_core::geometry::Ellipse>,
    reports: Reports,
    /// Parts of long reports not yet complete.
    report_parts: ReportAssembler,
    done_at: Option<u64>,
    initial: Option<Sub>,
    wrote_initial: bool,
    last_collisions: u64,
    scan_log: Option<crate::scanlog::ScanLog>,
    /// Whether the summary gets the `latency` section.
    pub with_latency: bool,
    /// Faults seen by the host (the launcher fills them in).
    pub faults: Vec<FaultRecord>,
    /// The roles outside the physics' domain (other hosts' processes and every bridge, in a
    /// multi-host graph): their exits, as the launcher saw them, join the physics' faults.
    pub remote_roles: std::collections::BTreeSet<String>,
    /// Roles whose process is down (the launcher keeps it up to date): their end-of-run
    /// reports are not waited for.
    pub absent: std::collections::BTreeSet<String>,
    /// The MPC's fallback streaks, from each tick's branch (as `stem sim` watches them).
    fallback_watch: stem_core::sim::FallbackWatch,
    /// `run.mcap` and the live view, when on ([`Recorder::log_to`]).
    log: Option<RunLog>,
    /// Simulated time of the last tick written.
    last_t: f64,
}

fn rt(e: RuntimeError) -> CliError {
    match e {
        RuntimeError::Input(m) => CliError::Input(m),
        e => CliError::Internal(e.to_string()),
    }
}

impl Recorder {
    /// Subscribes to every topic of run `run` and creates the run directory.
    pub fn new(
        scenario: &Scenario,
        run: &str,
        out: &Path,
        record_scans: bool,
    ) -> Result<Self, CliError> {
        std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
        let ticks_path = out.join("ticks.jsonl");
        let traj_path = out.join("trajectory.csv");
        let ticks_file =
            BufWriter::new(File::create(&ticks_path).map_err(|e| io_err(&ticks_path, e))?);
        let mut traj_file =
            BufWriter::new(File::create(&traj_path).map_err(|e| io_err(&traj_path, e))?);
        let header = if scenario.plant.model == PlantModel::Tethered {
            format!("{CONTRACT_COLUMNS},{TETHER_COLUMNS}")
        } else {
            CONTRACT_COLUMNS.to_string()
        };
        writeln!(traj_file, "{header}").map_err(|e| io_err(&traj_path, e))?;
        let bus = Bus::new(run, "recorder").map_err(rt)?;
        bus.expect(scenario.nd()).map_err(rt)?;
        let sensors = stem_runtime::sensors(scenario);
        let scans = stem_runtime::scan_inputs(&bus, &sensors).map_err(rt)?;
        Ok(Self {
            scenario: scenario.clone(),
            out: out.to_path_buf(),
            state: bus.subscriber(topic::STATE).map_err(rt)?,
            scans,
            polytopes: bus.subscriber(topic::POLYTOPES).map_err(rt)?,
            directive: bus.subscriber(topic::DIRECTIVE).map_err(rt)?,
            reference: bus.subscriber(topic::REFERENCE).map_err(rt)?,
            physics: bus.subscriber(topic::PHYSICS).map_err(rt)?,
            report: bus.subscriber(topic::REPORT).map_err(rt)?,
            ws: waitset().map_err(rt)?,
            bus,
            ticks_file,
            traj_file,
            slots: BTreeMap::new(),
            records: Vec::new(),
            written: 0,
            keep_records: true,
            times: Vec::new(),
            planner_times: Vec::new(),
            polygon_audit: Default::default(),
            world: scenario.all_obstacles(),
            reports: Reports::default(),
            report_parts: ReportAssembler::default(),
            absent: Default::default(),
            done_at: None,
            initial: None,
            wrote_initial: false,
            last_collisions: 0,
            scan_log: if record_scans {
                Some(crate::scanlog::ScanLog::create(out)?)
            } else {
                None
            },
            with_latency: false,
            faults: Vec::new(),
            remote_roles: Default::default(),
            fallback_watch: stem_core::sim::FallbackWatch::default(),
            log: None,
            last_t: 0.0,
        })
    }

    /// Writes every tick to `log` too (`run.mcap`, the live view) from now on.
    pub fn log_to(&mut self, log: RunLog) {
        self.log = Some(log);
    }

    /// Ticks written so far.
    pub fn ticks(&self) -> u64 {
        self.written
    }

    /// Whether the physics has announced the end of the run.
    pub fn done(&self) -> bool {
        self.done_at.is_some()
    }

    /// Whether the end-of-run reports of every stage are in (physics, supervisor, mpc,
    /// freespace and each LiDAR).
    pub fn reports_complete(&self) -> bool {
        let lidars = self.scans.len();
        let gone = |role: &str| self.absent.contains(role);
        (self.reports.safety.is_some() || gone("physics"))
            && (self.reports.phases.is_some() || gone("supervisor"))
            && (self.reports.mpc.is_some() || gone("mpc"))
            && (self.reports.latency.contains_key("freespace") || gone("freespace"))
            && self
                .reports
                .latency
                .keys()
                .chain(self.absent.iter())
                .filter(|k| k.starts_with("lidar-"))
                .collect::<std::collections::BTreeSet<_>>()
                .len()
                >= lidars
    }

    /// Waits for messages (at most `timeout`), takes every waiting one and writes every
    /// complete tick. Returns `Ok(false)` on SIGINT or SIGTERM.
    pub fn step(
        &mut self,
        timeout: Duration,
        progress: &mut dyn FnMut(Progress),
    ) -> Result<bool, CliError> {
        let ws = &self.ws;
        let attach = |l| {
            ws.attach_notification(l)
                .map_err(|e| CliError::Internal(format!("recorder: attach: {e:?}")))
        };
        let g = [
            attach(self.physics.listener())?,
            attach(self.report.listener())?,
        ];
        // Not the state: its physics message follows every state the recorder needs, and the
        // LiDARs, which the state wakes, should have the cores to themselves.
        let wake = wait(ws, timeout).map_err(rt)?;
        drop(g);
        if wake == Wake::Stop {
            return Ok(false);
        }
        self.take()?;
        self.flush_complete(progress)?;
        Ok(true)
    }

    /// Takes every waiting message, physics first: whatever a tick's physics message follows
    /// (its state, scans, polygons, directive and reference) is already in the queues then.
    fn take(&mut self) -> Result<(), CliError> {
        let slots = &mut self.slots;
        let last_collisions = &mut self.last_collisions;
        let initial = &mut self.initial;
        self.physics
            .drain(|m, _| {
                if m.initial != 0 {
                    *initial = subs_of(m).into_iter().next();
                    return;
                }
                let slot = slots.entry(m.header.tick).or_default();
                let nd = m.nd as usize;
                slot.physics.extend(subs_of(m));
                *last_collisions = m.collisions;
                if m.last != 0 {
                    slot.physics_done = Some((
                        m.applied[..nd].to_vec(),
                        m.header.compute_ns,
                        m.header.stamp_ns,
                        m.missed != 0,
                    ));
                }
            })
            .map_err(rt)?;
        let nd = self.scenario.nd();
        let mut done_at = self.done_at;
        self.state
            .drain(|m, _| {
                if m.done() {
                    done_at = Some(m.header.tick);
                } else {
                    slots.entry(m.header.tick).or_default().state = Some((
                        m.header.t,
                        m.true_positions[..nd].to_vec(),
                        m.true_velocities[..nd].to_vec(),
                        m.header.stamp_ns,
                    ));
                }
            })
            .map_err(rt)?;
        self.done_at = done_at;
        let mut log_err: Option<CliError> = None;
        let for_log = self.log.is_some();
        for s in &self.scans {
            s.drain(|m, _| {
                let slot = slots.entry(m.header.tick).or_default();
                slot.lidar_ns += m.header.compute_ns;
                if for_log {
                    slot.scans.push((m.sensor as usize, m.scan()));
                }
                if let Some(log) = self.scan_log.as_mut()
                    && let Err(e) = log.write(m.header.tick, m.sensor as usize, &m.scan())
                {
                    log_err = Some(e);
                }
            })
            .map_err(rt)?;
        }
        if let Some(e) = log_err {
            return Err(e);
        }
        if let Some(log) = self.scan_log.as_mut() {
            log.flush()?;
        }
        self.polytopes
            .drain(|m, _| {
                let polys = (0..(m.count as usize).min(stem_msgs::MAX_DRONES))
                    .map(|j| m.vertices[j][..m.vertex_counts[j] as usize].to_vec())
                    .collect();
                let slot = slots.entry(m.header.tick).or_default();
                if for_log {
                    slot.free_space = pair_outputs(m);
                }
                slot.polygons =
                    Some((polys, m.header.compute_ns, m.flags().to_vec(), m.ellipses()));
            })
            .map_err(rt)?;
        self.directive
            .drain(|m, _| {
                slots.entry(m.header.tick).or_default().directive = Some(*m);
            })
            .map_err(rt)?;
        self.reference
            .drain(|m, _| {
                let plan = m.plan();
                let predicted = plan
                    .states
                    .iter()
                    .map(|st| st.iter().map(|s| [s[0], s[1]]).collect())
                    .collect();
                let refs = m.references.iter().take(nd).copied().collect();
                slots.entry(m.header.tick).or_default().reference = Some((
                    m.mpc_outcome(),
                    predicted,
                    refs,
                    m.header.compute_ns,
                    m.mpc_stats(),
                ));
            })
            .map_err(rt)?;
        let reports = &mut self.reports;
        let parts = &mut self.report_parts;
        let mut bad: Option<String> = None;
        self.report
            .drain(|m, _| {
                let Some(text) = parts.push(&m.header.role(), m.text()) else {
                    return;
                };
                match serde_json::from_str::<serde_json::Value>(&text) {
                    Ok(v) => absorb(reports, &v),
                    Err(e) => bad = Some(format!("report of {}: {e}", m.header.role())),
                }
            })
            .map_err(rt)?;
        if let Some(b) = bad {
            return Err(CliError::Internal(b));
        }
        Ok(())
    }

    fn flush_complete(&mut self, progress: &mut dyn FnMut(Progress)) -> Result<(), CliError> {
        let ticks_path = self.out.join("ticks.jsonl");
        let traj_path = self.out.join("trajectory.csv");
        // Physics publishes its ticks in order: a slot without physics before one with it is
        // a late message of a tick already written (real-time modes), or of a tick that will
        // not come.
        if let Some(first_done) = self
            .slots
            .iter()
            .find(|(_, s)| s.physics_done.is_some())
            .map(|(t, _)| *t)
        {
            self.slots
                .retain(|t, s| *t >= first_done || s.physics_done.is_some());
        }
        while let Some((&tick, slot)) = self.slots.iter().next() {
            if slot.physics_done.is_none() {
                break;
            }
            let Some(slot) = self.slots.remove(&tick) else {
                break;
            };
            let Some(rec) = self.assemble(tick, &slot) else {
                continue;
            };
            if !self.wrote_initial {
                self.wrote_initial = true;
                let first = self.initial.clone().unwrap_or_else(|| Sub {
                    t: 0.0,
                    states: rec
                        .positions
                        .iter()
                        .zip(&rec.velocities)
                        .map(|(p, v)| DroneState {
                            p: Vec2::new(p[0], p[1]),
                            v: Vec2::new(v[0], v[1]),
                        })
                        .collect(),
                    ..Sub::default()
                });
                write_sub(&mut self.traj_file, &first, true)
                    .map_err(|e| write_err(&traj_path, e))?;
            }
            for sub in &slot.physics {
                write_sub(&mut self.traj_file, sub, false).map_err(|e| write_err(&traj_path, e))?;
            }
            let line =
                serde_json::to_string(&rec).map_err(|e| CliError::Internal(e.to_string()))?;
            writeln!(self.ticks_file, "{line}").map_err(|e| write_err(&ticks_path, e))?;
            self.ticks_file
                .flush()
                .map_err(|e| write_err(&ticks_path, e))?;
            self.traj_file
                .flush()
                .map_err(|e| write_err(&traj_path, e))?;
            if let Some(log) = self.log.as_mut() {
                let mut scans = slot.scans;
                // Drones in order, then the GS (as `stem sim` logs them).
                scans.sort_by_key(|(k, _)| {
                    if *k == stem_core::lidar::GROUND_STATION_SENSOR {
                        usize::MAX
                    } else {
                        *k
                    }
                });
                log.tick(
                    &rec,
                    crate::mcaplog::TickExtras {
                        scans,
                        pairs: slot.free_space,
                        mpc: slot.reference.as_ref().map(|r| r.4),
                    },
                )?;
            }
            self.last_t = rec.t;
            progress(Progress {
                tick,
                phase: format!(
                    "{} {}",
                    rec.phase,
                    stem_core::strategy::name_or_empty(&rec.strategy)
                ),
            });
            self.times.push(rec.times_ms);
            self.written += 1;
            if self.keep_records {
                self.records.push(rec);
            }
        }
        Ok(())
    }

    fn assemble(&mut self, tick: u64, slot: &Slot) -> Option<TickRecord> {
        let (t, positions, velocities, state_stamp) = slot.state.clone()?;
        let (applied, physics_ns, physics_stamp, missed) = slot.physics_done.clone()?;
        if let Some((polys, _, flags, _)) = &slot.polygons {
            use stem_msgs::{PAIR_BLOCKED, PAIR_READING_VIOLATION, PAIR_REDUCED};
            let vertices: Vec<Vec<Vec2>> = polys
                .iter()
                .map(|p| p.iter().map(|v| Vec2::new(v[0], v[1])).collect())
                .collect();
            let checks: Vec<stem_core::plant::PolygonCheck<'_>> = vertices
                .iter()
                .zip(flags)
                .map(|(v, f)| stem_core::plant::PolygonCheck {
                    vertices: v,
                    safe: f & (PAIR_BLOCKED | PAIR_READING_VIOLATION) == 0,
                    reduced: f & PAIR_REDUCED != 0,
                    reading_violation: f & PAIR_READING_VIOLATION != 0,
                })
                .collect();
            self.polygon_audit.record(tick, &checks, &self.world);
        }
        let ms = |ns: u64| ns as f64 * 1e-6;
        let d = slot.directive.as_ref().map(|m| m.directive());
        let (planner_ns, planner_called, supervisor_ns) =
            slot.directive.as_ref().map_or((0, false, 0), |m| {
                (m.planner_ns, m.planner_called != 0, m.header.compute_ns)
            });
        if planner_called {
            self.planner_times.push(ms(planner_ns));
        }
        // The MPC's references (before the observer's correction, as `stem sim` records
        // them), or, when they came late, what the plant applied instead.
        let (mpc, predicted, mpc_ns, references) = match &slot.reference {
            Some((o, p, r, ns, _)) if !missed => (*o, p.clone(), *ns, r.clone()),
            _ => (MpcOutcome::Tail, Vec::new(), 0, applied),
        };
        self.fallback_watch.observe(tick, mpc);
        let times = StageTimes {
            lidar: ms(slot.lidar_ns),
            freespace: slot.polygons.as_ref().map_or(0.0, |p| ms(p.1)),
            supervisor: ms(supervisor_ns),
            planner: ms(planner_ns),
            mpc: ms(mpc_ns),
            physics: ms(physics_ns),
            tick: ms(physics_stamp.saturating_sub(state_stamp)),
        };
        Some(TickRecord {
            tick,
            t,
            phase: d
                .as_ref()
                .map_or(stem_core::supervisor::Phase::Missing, |d| d.phase),
            strategy: d.as_ref().and_then(|d| d.strategy.clone()),
            positions,
            velocities,
            references,
            goals: d
                .as_ref()
                .map_or(Vec::new(), |d| d.goals.iter().map(|g| [g.x, g.y]).collect()),
            targets: d
                .as_ref()
                .and_then(|d| d.targets.as_ref())
                .map_or(Vec::new(), |t| t.iter().map(|g| [g.x, g.y]).collect()),
            polytopes: slot.polygons.as_ref().map_or(Vec::new(), |p| p.0.clone()),
            ellipses: slot.polygons.as_ref().map_or(Vec::new(), |p| p.3.clone()),
            mpc,
            predicted,
            times_ms: times,
            mapped: d.as_ref().map_or(Vec::new(), |d| d.mapped.clone()),
        })
    }

    /// Runs until the physics announces the end and every report is in (or `grace` has passed
    /// since the end), or until a signal or `stop()` says to stop. `stop` is also called after
    /// the end (its answer then ignored), so that the host still sees processes that die while
    /// the reports come in. Returns whether the run reached its end.
    pub fn run(
        &mut self,
        grace: Duration,
        progress: &mut dyn FnMut(Progress),
        stop: &mut dyn FnMut(&mut Recorder) -> bool,
    ) -> Result<bool, CliError> {
        let mut end_seen: Option<Instant> = None;
        loop {
            if !self.step(Duration::from_millis(50), progress)? {
                return Ok(false);
            }
            if self.done() {
                let _ = stop(self);
                let since = *end_seen.get_or_insert_with(Instant::now);
                if self.reports_complete() || since.elapsed() > grace {
                    // One more pass: anything published just before the end.
                    self.take()?;
                    self.flush_complete(progress)?;
                    return Ok(true);
                }
            } else if stop(self) {
                return Ok(false);
            }
        }
    }

    /// The summary of what was recorded (outcome `aborted` when the run did not end).
    pub fn summary(&self) -> Summary {
        let r = &self.reports;
        let outcome = if r.aborted || self.done_at.is_none() {
            Outcome::Aborted
        } else {
            r.outcome.unwrap_or(Outcome::Aborted)
        };
        let phases = r.phases.clone().unwrap_or_default();
        let last_stats = self
            .slots
            .values()
            .filter_map(|s| s.reference.as_ref().map(|r| r.4))
            .next_back();
        let mut message = summary_message(outcome, self.scenario.targets.len(), &phases);
        if self.done_at.is_none() {
            message = "the run was stopped before its end".into();
        }
        Summary {
            scenario: self.scenario.name.clone(),
            drones: self.scenario.nd(),
            outcome,
            message,
            ticks: self.written,
            phases,
            safety: SafetySummary {
                polygon_violations: self.polygon_audit.summary(),
                ..r.safety.clone().unwrap_or_default()
            },
            timing_ms: timing_summary(&self.times, &{
                // Every planner call, the offline one before tick 0 included (as `stem sim`).
                let mut calls: Vec<f64> = r.offline_planner_ms.into_iter().collect();
                calls.extend(&self.planner_times);
                calls
            }),
            mpc: r.mpc.or(last_stats).unwrap_or_default(),
            // The physics saw each fault tick by tick (it holds the chain); the launcher only
            // knows which process exited.
            faults: {
                let mut f = if r.faults.is_empty() {
                    self.faults.clone()
                } else {
                    let mut f = r.faults.clone();
                    // What the physics cannot see: a process of another host (issue 22), or a
                    // bridge, dies in a domain it does not look into; the launcher saw it exit.
                    f.extend(
                        self.faults
                            .iter()
                            .filter(|x| self.remote_roles.contains(&x.role))
                            .cloned(),
                    );
                    f
                };
                f.extend(r.link_faults.iter().cloned());
                f.extend(self.fallback_watch.faults());
                f.extend(r.rejected.iter().cloned());
                f.extend(self.bus.rejected_faults());
                stem_core::sim::merge_dropped(f)
            },
            plant: r.plant.clone(),
            map: r.map.clone(),
            latency: self.with_latency.then(|| latency_section(r)),
            deadline_misses: [
                ("physics", r.missed_ticks),
                ("mpc", r.mpc_deadline_misses),
                ("freespace", r.freespace_deadline_misses),
            ]
            .into_iter()
            .filter(|(_, n)| *n > 0)
            .map(|(k, n)| (k.to_string(), n))
            .collect(),
        }
    }

    /// Writes `summary.json`, leaves the graph (stages waiting for the recorder to take their
    /// last messages may then exit), then writes `plots/` when asked; returns the summary.
    pub fn finish(self, plots: bool) -> Result<Summary, CliError> {
        let summary = self.summary();
        let path = self.out.join("summary.json");
        let text = serde_json::to_string_pretty(&summary)
            .map_err(|e| CliError::Internal(e.to_string()))?;
        std::fs::write(&path, text + "\n").map_err(|e| write_err(&path, e))?;
        let Recorder {
            scenario,
            records,
            out,
            log,
            last_t,
            ..
        } = self;
        if let Some(log) = log {
            log.finish(&summary, last_t)?;
        }
        if plots {
            figures::write_all(&scenario, &records, &summary, &out.join("plots"))?;
        }
        Ok(summary)
    }
}

/// The summary's `latency` section from the stages' reports.
fn latency_section(r: &Reports) -> serde_json::Value {
    let mut edges = Vec::new();
    let mut stages = Vec::new();
    for (role, l) in &r.latency {
        if let Some(e) = l.get("edges").and_then(|e| e.as_object()) {
            for (name, p) in e {
                let mut p = p.clone();
                if let Some(o) = p.as_object_mut() {
                    o.insert("name".into(), name.clone().into());
                }
                edges.push(p);
            }
        }
        if let Some(c) = l.get("compute") {
            let mut c = c.clone();
            if let Some(o) = c.as_object_mut() {
                o.insert("name".into(), role.clone().into());
            }
            stages.push(c);
        }
    }
    serde_json::json!({
        "edges": edges,
        "stages": stages,
        "tick": r.tick.clone().unwrap_or(serde_json::Value::Null),
    })
}

fn write_sub(out: &mut impl Write, sub: &Sub, initial: bool) -> std::io::Result<()> {
    write_rows(
        out,
        &Substep {
            t: sub.t,
            states: &sub.states,
            tethers: &sub.tethers,
            masses: &sub.masses,
        },
        initial,
    )
}

fn absorb(r: &mut Reports, v: &serde_json::Value) {
    if let Some(list) = v
        .get("rejected")
        .and_then(|s| serde_json::from_value::<Vec<FaultRecord>>(s.clone()).ok())
    {
        r.rejected.extend(list);
    }
    if let (Some(role), Some(l)) = (v.get("role").and_then(|x| x.as_str()), v.get("latency")) {
        r.latency.insert(role.to_string(), l.clone());
    }
    if let Some(t) = v.get("tick") {
        r.tick = Some(t.clone());
    }
    match v.get("role").and_then(|x| x.as_str()) {
        Some(role) if role.starts_with("bridge-") => {
            if let Some(list) = v
                .get("faults")
                .and_then(|s| serde_json::from_value::<Vec<FaultRecord>>(s.clone()).ok())
            {
                r.link_faults.extend(list);
            }
        }
        Some("physics") => {
            r.safety = v
                .get("safety")
                .and_then(|s| serde_json::from_value(s.clone()).ok());
            r.faults = v
                .get("faults")
                .and_then(|s| serde_json::from_value(s.clone()).ok())
                .unwrap_or_default();
            r.plant = v
                .get("plant")
                .and_then(|s| serde_json::from_value(s.clone()).ok());
            r.aborted = v.get("aborted").and_then(|x| x.as_bool()).unwrap_or(false);
            r.missed_ticks = v.get("missed_ticks").and_then(|x| x.as_u64()).unwrap_or(0);
        }
        Some("supervisor") => {
            r.phases = v
                .get("phases")
                .and_then(|s| serde_json::from_value(s.clone()).ok());
            r.outcome = v
                .get("outcome")
                .and_then(|s| serde_json::from_value(s.clone()).ok());
            r.offline_planner_ms = v.get("offline_planner_ms").and_then(|x| x.as_f64());
            r.map = v
                .get("map")
                .and_then(|s| serde_json::from_value(s.clone()).ok());
        }
        Some("mpc") => {
            r.mpc = v
                .get("mpc")
                .and_then(|s| serde_json::from_value(s.clone()).ok());
            r.mpc_deadline_misses = v
                .get("deadline_misses")
                .and_then(|x| x.as_u64())
                .unwrap_or(0);
        }
        Some("freespace") => {
            r.freespace_deadline_misses = v
                .get("deadline_misses")
                .and_then(|x| x.as_u64())
                .unwrap_or(0);
        }
        _ => {}
    }
}
