//! Soak of the process graph (issue 8, item 7): a long lockstep run of `stem launch` with random
//! targets one after another, sampling the resident memory (`VmRSS` of `/proc/PID/status`) and
//! the open file descriptors (entries of `/proc/PID/fd`) of the launcher and of every process it
//! started, every few ticks (watching `DIR/ticks.jsonl` grow). Linux only (`/proc`, read with
//! the `procfs` crate).
//!
//! [`scenario_text`] writes the scenario, [`run`] runs and samples it, [`Report::check`] says
//! whether memory and descriptors stayed flat after the warm-up. The `soak` binary
//! (`bench/src/bin/soak.rs`) and the end-to-end test `tests/tests/soak.rs` use them.

use procfs::process::Process;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use stem_core::Vec2;
use stem_core::scenario::{Scenario, thesis_table_4_1};
use stem_core::sim::{NoClock, Stack};
use stem_core::supervisor::Outcome;

/// The descriptors at the end are the fewest held at any of this many last samples.
pub const END_SAMPLES: usize = 3;

/// What to soak.
#[derive(Clone, Debug)]
pub struct Config {
    /// Ticks of the run (`mission.max_ticks`).
    pub ticks: u64,
    /// Drones Nd.
    pub drones: usize,
    /// Seed of the targets.
    pub seed: u64,
    /// Sample every this many ticks.
    pub every: u64,
    /// Samples before this tick are the warm-up (allocators, caches, first plans) and do not
    /// count for flatness.
    pub warmup: u64,
    /// The run directory.
    pub out: PathBuf,
    /// The `stem` binary (the services are found next to it).
    pub stem: PathBuf,
    /// Allowed resident-memory growth from the warm-up to the end, kB: the larger of this and
    /// `rss_tolerance_pct` percent of the warm-up value.
    pub rss_tolerance_kb: u64,
    /// See `rss_tolerance_kb`.
    pub rss_tolerance_pct: f64,
}

/// The soak scenario: the world of thesis table 4.1, `drones` drones on the x axis, and more
/// random targets than the run can visit (each at least 3 m from the one before, at least
/// 1.5 m from every obstacle, within reach of the chain), such that the mission ends by
/// `max_ticks` (see [`scenario_text_with`]).
///
/// # Errors
///
/// If the scenario does not validate or no such list was found (the message says why).
pub fn scenario_text(cfg: &Config) -> Result<String, String> {
    scenario_text_with(cfg, "")
}

/// A generated target that takes more ticks than this (200 s of flight) counts as one the
/// chain cannot reach: [`scenario_text_with`] draws it anew.
pub const STUCK_TICKS: u64 = 400;

/// The generated mission (seed 1) of `ticks` ticks and `drones` drones that the latency,
/// growth and hosts benches fly, with `extra` TOML appended ([`scenario_text_with`]).
pub fn mission_text(ticks: u64, drones: usize, extra: &str) -> Result<String, String> {
    let cfg = Config {
        ticks,
        drones,
        seed: 1,
        every: ticks,
        warmup: 0,
        out: PathBuf::new(),
        stem: PathBuf::new(),
        rss_tolerance_kb: 0,
        rss_tolerance_pct: 0.0,
    };
    scenario_text_with(&cfg, extra)
}

/// [`scenario_text`] with `extra` appended to the file (e.g. a `[lidar]` table).
///
/// A random target can end the mission early: the obstacle check stops the chain when a known
/// obstacle lies in the triangle ahead of the leader, or the planner finds no configuration.
/// Or the chain can stand still short of it. The in-process loop (the same code as the process
/// graph, tick for tick) therefore flies the mission first; while it ends before `max_ticks`,
/// or spends more than [`STUCK_TICKS`] on one target, that target is dropped and the flight
/// repeated with the targets from there on drawn anew (at most 64 times).
///
/// # Errors
///
/// As [`scenario_text`].
pub fn scenario_text_with(cfg: &Config, extra: &str) -> Result<String, String> {
    let nd = cfg.drones;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let obstacles = thesis_table_4_1();
    // A phase lasts at least 6 ticks (3 m at 1 m/s per axis, ts = 0.5 s): never run out.
    let count = (cfg.ticks / 6 + 2) as usize;
    let reach = (nd as f64 * 6.0).min(14.0);
    let start = Vec2::new(1.5 * nd as f64, 0.0);
    // Draws targets after the last one until there are `count`.
    let mut fill = |targets: &mut Vec<Vec2>| -> Result<(), String> {
        let mut last = targets.last().copied().unwrap_or(start);
        let (mut tries, mut since) = (0u64, 0u64);
        while targets.len() < count {
            tries += 1;
            since += 1;
            if tries > 1_000_000 {
                return Err("cannot place the soak targets".into());
            }
            // A dead end (no clear leg out of the last target): drop it and draw again.
            if since > 20_000 && !targets.is_empty() {
                targets.pop();
                last = targets.last().copied().unwrap_or(start);
                since = 0;
            }
            let p = Vec2::new(rng.random_range(0.5..reach), rng.random_range(0.5..reach));
            let clear = obstacles.iter().all(|o| o.signed_distance(p) >= 1.5);
            // The straight leg from the last target clear of every obstacle too: a leg past an
            // obstacle makes the obstacle check stop the chain (a reading in the triangle ahead
            // of the leader), and the mission would end there.
            let leg = || obstacles.iter().all(|o| o.segment_distance(last, p) >= 1.0);
            // A single drone: beyond the planner's minimum tether length from the GS (2 m,
            // table 4.2), with room; it cannot stop closer. (A chain's leader can.)
            let far = nd > 1 || p.norm() >= 2.5;
            if clear && far && (p - last).norm() >= 3.0 && p.norm() <= reach && leg() {
                targets.push(p);
                last = p;
                since = 0;
            }
        }
        Ok(())
    };
    let mut targets: Vec<Vec2> = Vec::with_capacity(count);
    fill(&mut targets)?;
    let initial: Vec<String> = (1..=nd)
        .map(|i| format!("[{:.1}, 0.0]", 1.5 * (nd + 1 - i) as f64))
        .collect();
    let mut obstacle_text = String::new();
    for o in &obstacles {
        let (a, b) = o.semi_axes();
        let c = o.center();
        obstacle_text.push_str(&format!(
            "\n[[obstacle]]\ncenter = [{}, {}]\nsemi_axes = [{a}, {b}]\nangle = {}\n",
            c.x,
            c.y,
            o.angle()
        ));
    }
    let text_of = |targets: &[Vec2]| {
        let targets: Vec<String> = targets
            .iter()
            .map(|p| format!("[{:.3}, {:.3}]", p.x, p.y))
            .collect();
        format!(
            "# Generated by stem-bench soak (seed {seed}): random targets one after another.\n\
             name = \"soak-{seed}\"\n\n[chain]\ninitial = [{}]\n\n[mission]\nmax_ticks = {}\ntargets = [\n  {},\n]\n{obstacle_text}{extra}",
            initial.join(", "),
            cfg.ticks,
            targets.join(",\n  "),
            seed = cfg.seed
        )
    };
    for _ in 0..64 {
        let text = text_of(&targets);
        let scenario = Scenario::from_toml_str(&text, "soak.toml").map_err(|e| e.to_string())?;
        let mut stack = Stack::new(&scenario);
        // Ticks since the last target was reached: a chain that stands still this long on one
        // target counts as ended there too.
        let (mut done, mut since) = (0, 0u64);
        let mut stuck = false;
        while stack.finished().is_none() {
            stack.tick(&NoClock, &mut |_, _| {});
            let n = stack.phases().len();
            if n != done {
                (done, since) = (n, stack.ticks());
            } else if stack.ticks() - since > STUCK_TICKS && stack.ticks() < cfg.ticks {
                stuck = true;
                break;
            }
        }
        if !stuck && stack.finished() == Some(Outcome::Timeout) {
            return Ok(text);
        }
        // One phase per target, recorded when it starts: the one the mission ended (or stood
        // still) on is the last one recorded.
        let ended = stack.phases().len().saturating_sub(1);
        if ended >= targets.len() {
            break;
        }
        // Drop it and draw the rest anew, so the spacing rule still holds.
        targets.truncate(ended);
        fill(&mut targets)?;
    }
    Err(format!(
        "no soak mission of seed {} flies to max_ticks = {} (64 targets redrawn)",
        cfg.seed, cfg.ticks
    ))
}

/// One process at one sample.
#[derive(Clone, Debug, PartialEq)]
pub struct ProcSample {
    /// `launcher`, or the role (`physics`, `lidar-2`, `lidar-gs`, ...).
    pub name: String,
    /// Process id.
    pub pid: u32,
    /// Resident memory, kB.
    pub rss_kb: u64,
    /// Open file descriptors.
    pub fds: u64,
}

/// Every process at one tick.
#[derive(Clone, Debug)]
pub struct Sample {
    /// Ticks written to `ticks.jsonl` when the sample was taken.
    pub tick: u64,
    /// The launcher first, then its children by name.
    pub procs: Vec<ProcSample>,
}

/// Start, warm-up and end of one process.
#[derive(Clone, Debug)]
pub struct Row {
    /// Process name.
    pub name: String,
    /// Resident memory, kB, at the first sample, the first sample after the warm-up, and the
    /// last sample.
    pub rss_kb: [u64; 3],
    /// Open descriptors: at the first sample, the most held at any sample up to the warm-up,
    /// and the fewest held at any of the last [`END_SAMPLES`] samples. A process opens some
    /// descriptors for a moment (the recorder's wait set, a plot being written), so a single
    /// sample can read one more or one less; a leak raises the fewest held at the end.
    pub fds: [u64; 3],
    /// Least-squares slope of the resident memory over the samples after the warm-up, kB per
    /// 1000 ticks.
    pub rss_slope_kb_per_1k: f64,
    /// The process id changed between samples (a restart).
    pub restarted: bool,
}

/// What a soak measured.
#[derive(Clone, Debug)]
pub struct Report {
    /// The configuration.
    pub config: Config,
    /// Every sample.
    pub samples: Vec<Sample>,
    /// Ticks in `ticks.jsonl` at the end.
    pub ticks: u64,
    /// `outcome` of `summary.json`.
    pub outcome: String,
    /// Exit code of `stem launch`.
    pub exit_code: Option<i32>,
}

/// Resident memory (`VmRSS`, kB) and open descriptors of `pid`; `None` once it is gone.
fn usage(pid: u32) -> Option<(u64, u64)> {
    let p = Process::new(i32::try_from(pid).ok()?).ok()?;
    let rss_kb = p.status().ok()?.vmrss?;
    let fds = p.fd_count().ok()? as u64;
    Some((rss_kb, fds))
}

/// The role a service process plays, from its command line: `stem-lidar ... --drone 2` is
/// `lidar-2`, `... --gs` is `lidar-gs`, `stem-mpc` is `mpc`.
fn role_of(p: &Process) -> String {
    let args = p.cmdline().unwrap_or_default();
    let exe = args
        .first()
        .map_or("?", |a| a.rsplit('/').next().unwrap_or(a));
    let base = exe.strip_prefix("stem-").unwrap_or(exe).to_string();
    if let Some(i) = args.iter().position(|a| a == "--drone")
        && let Some(d) = args.get(i + 1)
    {
        return format!("{base}-{d}");
    }
    if args.iter().any(|a| a == "--gs") {
        return format!("{base}-gs");
    }
    base
}

/// The processes whose parent is `parent` (`ppid` of `/proc/PID/stat`).
fn children_of(parent: u32) -> Vec<Process> {
    let Ok(all) = procfs::process::all_processes() else {
        return Vec::new();
    };
    all.flatten()
        .filter(|p| p.stat().is_ok_and(|s| u32::try_from(s.ppid) == Ok(parent)))
        .collect()
}

fn sample(launcher: u32, tick: u64) -> Sample {
    let mut procs = Vec::new();
    let mut push = |name: String, pid: u32| {
        if let Some((rss_kb, fds)) = usage(pid) {
            procs.push(ProcSample {
                name,
                pid,
                rss_kb,
                fds,
            });
        }
    };
    push("launcher".into(), launcher);
    let mut kids: Vec<(String, u32)> = children_of(launcher)
        .into_iter()
        .filter_map(|p| Some((role_of(&p), u32::try_from(p.pid()).ok()?)))
        .collect();
    kids.sort();
    for (name, pid) in kids {
        push(name, pid);
    }
    Sample { tick, procs }
}

/// Counts the lines of a file as it grows.
struct LineCounter {
    path: PathBuf,
    offset: u64,
    lines: u64,
}

impl LineCounter {
    fn poll(&mut self) -> u64 {
        if let Ok(mut f) = std::fs::File::open(&self.path)
            && f.seek(SeekFrom::Start(self.offset)).is_ok()
        {
            let mut buf = Vec::new();
            if f.read_to_end(&mut buf).is_ok() {
                self.offset += buf.len() as u64;
                self.lines += buf.iter().filter(|b| **b == b'\n').count() as u64;
            }
        }
        self.lines
    }
}

fn wait_reaped(child: &mut Child) -> Option<i32> {
    child.wait().ok().and_then(|s| s.code())
}

/// Writes the scenario to `OUT/soak.toml`, runs `stem launch OUT/soak.toml --out OUT
/// --no-plots` (lockstep) and samples every process every `every` ticks until it exits.
///
/// # Errors
///
/// If the scenario cannot be written or `stem` cannot be started.
pub fn run(cfg: &Config) -> Result<Report, String> {
    let text = scenario_text(cfg)?;
    let _ = std::fs::remove_dir_all(&cfg.out);
    std::fs::create_dir_all(&cfg.out).map_err(|e| format!("{}: {e}", cfg.out.display()))?;
    let scenario = cfg.out.join("soak.toml");
    std::fs::write(&scenario, text).map_err(|e| format!("{}: {e}", scenario.display()))?;
    let log_path = cfg.out.join("launcher.log");
    let log =
        std::fs::File::create(&log_path).map_err(|e| format!("{}: {e}", log_path.display()))?;
    let log2 = log.try_clone().map_err(|e| e.to_string())?;
    let mut child = Command::new(&cfg.stem)
        .arg("launch")
        .arg(&scenario)
        .arg("--out")
        .arg(&cfg.out)
        .arg("--no-plots")
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(log2)
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", cfg.stem.display()))?;
    let pid = child.id();
    let mut counter = LineCounter {
        path: cfg.out.join("ticks.jsonl"),
        offset: 0,
        lines: 0,
    };
    let every = cfg.every.max(1);
    let mut next = 1;
    let mut samples = Vec::new();
    let exit_code = loop {
        if let Ok(Some(status)) = child.try_wait() {
            break status.code();
        }
        let tick = counter.poll();
        if tick >= next {
            let s = sample(pid, tick);
            // A sample taken while the graph is shutting down misses processes: keep it only
            // when every process of the first sample is still there.
            let complete = samples
                .first()
                .is_none_or(|f: &Sample| s.procs.len() >= f.procs.len());
            if complete && tick < cfg.ticks {
                samples.push(s);
            }
            next = (tick / every + 1) * every;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let exit_code = exit_code.or_else(|| wait_reaped(&mut child));
    let ticks = counter.poll();
    let outcome = std::fs::read_to_string(cfg.out.join("summary.json"))
        .ok()
        .and_then(|t| {
            let key = "\"outcome\": \"";
            let i = t.find(key)? + key.len();
            Some(t[i..].split('"').next()?.to_string())
        })
        .unwrap_or_else(|| "none".into());
    Ok(Report {
        config: cfg.clone(),
        samples,
        ticks,
        outcome,
        exit_code,
    })
}

fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    if points.len() < 2 {
        return 0.0;
    }
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx > 0.0 { sxy / sxx } else { 0.0 }
}

impl Report {
    /// The first sample at or after the warm-up (the last sample if none is).
    fn warm_index(&self) -> usize {
        self.samples
            .iter()
            .position(|s| s.tick >= self.config.warmup)
            .unwrap_or(self.samples.len().saturating_sub(1))
    }

    /// One row per process of the first sample.
    pub fn rows(&self) -> Vec<Row> {
        let (Some(first), Some(last)) = (self.samples.first(), self.samples.last()) else {
            return Vec::new();
        };
        let warm = &self.samples[self.warm_index()];
        let find = |s: &Sample, name: &str| s.procs.iter().find(|p| p.name == name).cloned();
        first
            .procs
            .iter()
            .map(|p0| {
                let w = find(warm, &p0.name).unwrap_or_else(|| p0.clone());
                let e = find(last, &p0.name).unwrap_or_else(|| w.clone());
                let after: Vec<(f64, f64)> = self.samples[self.warm_index()..]
                    .iter()
                    .filter_map(|s| {
                        find(s, &p0.name).map(|p| (s.tick as f64 / 1000.0, p.rss_kb as f64))
                    })
                    .collect();
                let held = |range: &[Sample]| -> Vec<u64> {
                    range
                        .iter()
                        .filter_map(|s| find(s, &p0.name).map(|p| p.fds))
                        .collect()
                };
                let warm_max = held(&self.samples[..=self.warm_index()])
                    .into_iter()
                    .max()
                    .unwrap_or(w.fds);
                let tail = self.samples.len().saturating_sub(END_SAMPLES);
                let end_min = held(&self.samples[tail.max(self.warm_index())..])
                    .into_iter()
                    .min()
                    .unwrap_or(e.fds);
                let restarted = self
                    .samples
                    .iter()
                    .filter_map(|s| find(s, &p0.name))
                    .any(|p| p.pid != p0.pid);
                Row {
                    name: p0.name.clone(),
                    rss_kb: [p0.rss_kb, w.rss_kb, e.rss_kb],
                    fds: [p0.fds, warm_max, end_min],
                    rss_slope_kb_per_1k: slope(&after),
                    restarted,
                }
            })
            .collect()
    }

    /// The allowed resident-memory growth after the warm-up of a process whose warm-up value
    /// is `warm_kb`.
    pub fn rss_allowance_kb(&self, warm_kb: u64) -> u64 {
        let pct = (warm_kb as f64 * self.config.rss_tolerance_pct / 100.0) as u64;
        self.config.rss_tolerance_kb.max(pct)
    }

    /// Every way the soak failed: the run ended early, too few samples, memory grew beyond
    /// the allowance, or a process held more descriptors at each of the last [`END_SAMPLES`]
    /// samples than at any sample up to the warm-up.
    pub fn check(&self) -> Vec<String> {
        let mut problems = Vec::new();
        let want = self.config.ticks;
        // The run ends at max_ticks (outcome timeout): it must not end much earlier.
        if self.ticks + self.config.every < want {
            problems.push(format!(
                "the run ended after {} of {want} ticks (outcome {})",
                self.ticks, self.outcome
            ));
        }
        let after = self.samples.len().saturating_sub(self.warm_index());
        if after < 3 {
            problems.push(format!(
                "{after} samples after the warm-up (tick {}); at least 3 are needed",
                self.config.warmup
            ));
        }
        for r in self.rows() {
            let growth = r.rss_kb[2].saturating_sub(r.rss_kb[1]);
            let allowed = self.rss_allowance_kb(r.rss_kb[1]);
            if growth > allowed {
                problems.push(format!(
                    "{}: resident memory grew {growth} kB after the warm-up ({} -> {} kB; allowed {allowed} kB)",
                    r.name, r.rss_kb[1], r.rss_kb[2]
                ));
            }
            if r.fds[2] > r.fds[1] {
                problems.push(format!(
                    "{}: at most {} open descriptors up to the warm-up, at least {} at each of the last samples",
                    r.name, r.fds[1], r.fds[2]
                ));
            }
            if r.restarted {
                problems.push(format!("{}: restarted during the soak", r.name));
            }
        }
        problems
    }

    /// A table of the rows, for people.
    pub fn table(&self) -> String {
        let ticks = |i: usize| self.samples.get(i).map_or(0, |s| s.tick);
        let (w, l) = (self.warm_index(), self.samples.len().saturating_sub(1));
        let mut out = format!(
            "{} ticks (outcome {}), {} samples; RSS kB at tick {} (start), {} (after warm-up), {} (end); fds at the start, most up to the warm-up, fewest in the last {END_SAMPLES} samples\n",
            self.ticks,
            self.outcome,
            self.samples.len(),
            ticks(0),
            ticks(w),
            ticks(l)
        );
        out.push_str(&format!(
            "{:<12} {:>9} {:>9} {:>9} {:>8} {:>13} {:>5} {:>5} {:>5}\n",
            "process",
            "rss start",
            "rss warm",
            "rss end",
            "growth",
            "kB/1k ticks",
            "fd0",
            "fdw",
            "fd end"
        ));
        for r in self.rows() {
            out.push_str(&format!(
                "{:<12} {:>9} {:>9} {:>9} {:>+8} {:>13.1} {:>5} {:>5} {:>5}\n",
                r.name,
                r.rss_kb[0],
                r.rss_kb[1],
                r.rss_kb[2],
                r.rss_kb[2] as i64 - r.rss_kb[1] as i64,
                r.rss_slope_kb_per_1k,
                r.fds[0],
                r.fds[1],
                r.fds[2]
            ));
        }
        out
    }

    /// The samples and rows as JSON.
    pub fn json(&self) -> String {
        let rows: Vec<String> = self
            .rows()
            .iter()
            .map(|r| {
                format!(
                    "{{\"name\": \"{}\", \"rss_kb\": [{}, {}, {}], \"fds\": [{}, {}, {}], \"rss_slope_kb_per_1k_ticks\": {:.2}, \"restarted\": {}}}",
                    r.name,
                    r.rss_kb[0],
                    r.rss_kb[1],
                    r.rss_kb[2],
                    r.fds[0],
                    r.fds[1],
                    r.fds[2],
                    r.rss_slope_kb_per_1k,
                    r.restarted
                )
            })
            .collect();
        let samples: Vec<String> = self
            .samples
            .iter()
            .map(|s| {
                let procs: Vec<String> = s
                    .procs
                    .iter()
                    .map(|p| {
                        format!(
                            "{{\"name\": \"{}\", \"pid\": {}, \"rss_kb\": {}, \"fds\": {}}}",
                            p.name, p.pid, p.rss_kb, p.fds
                        )
                    })
                    .collect();
                format!(
                    "{{\"tick\": {}, \"procs\": [{}]}}",
                    s.tick,
                    procs.join(", ")
                )
            })
            .collect();
        let problems: Vec<String> = self.check().iter().map(|p| format!("{p:?}")).collect();
        format!(
            "{{\"ticks\": {}, \"requested_ticks\": {}, \"drones\": {}, \"seed\": {}, \"warmup\": {}, \"outcome\": \"{}\", \"exit_code\": {},\n \"rss_tolerance_kb\": {}, \"rss_tolerance_pct\": {},\n \"problems\": [{}],\n \"rows\": [\n  {}\n ],\n \"samples\": [\n  {}\n ]}}\n",
            self.ticks,
            self.config.ticks,
            self.config.drones,
            self.config.seed,
            self.config.warmup,
            self.outcome,
            self.exit_code.map_or("null".into(), |c| c.to_string()),
            self.config.rss_tolerance_kb,
            self.config.rss_tolerance_pct,
            problems.join(", "),
            rows.join(",\n  "),
            samples.join(",\n  ")
        )
    }
}

/// The `stem` binary next to the running executable (`target/<profile>/stem`).
pub fn default_stem() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
        .map_or_else(|| PathBuf::from("stem"), |d| d.join("stem"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(ticks: u64, drones: usize, seed: u64) -> Config {
        Config {
            ticks,
            drones,
            seed,
            every: 100,
            warmup: 100,
            out: PathBuf::from("unused"),
            stem: PathBuf::from("stem"),
            rss_tolerance_kb: 5120,
            rss_tolerance_pct: 10.0,
        }
    }

    #[test]
    fn soak_scenarios_validate_and_have_more_targets_than_ticks_allow() {
        let mut first = String::new();
        for (ticks, nd, seed) in [(1000, 3, 1), (3000, 3, 7), (600, 5, 3), (500, 1, 0)] {
            let text = scenario_text(&cfg(ticks, nd, seed)).expect("valid");
            if first.is_empty() {
                first = text.clone();
            }
            let s = Scenario::from_toml_str(&text, "soak.toml").expect("valid");
            assert_eq!(s.nd(), nd);
            assert_eq!(s.max_ticks, ticks);
            assert!(s.targets.len() as u64 >= ticks / 6, "{}", s.targets.len());
            for w in s.targets.windows(2) {
                assert!((w[1] - w[0]).norm() >= 3.0);
            }
        }
        // The in-process loop flies it to max_ticks.
        let s = Scenario::from_toml_str(&first, "s").expect("valid");
        let mut stack = Stack::new(&s);
        while stack.finished().is_none() {
            stack.tick(&NoClock, &mut |_, _| {});
        }
        assert_eq!(stack.finished(), Some(Outcome::Timeout));
        assert!(stack.ticks() > 1000);
        // ... with the chain on the move: no target took longer than STUCK_TICKS.
        let phases = &stack.summary().phases;
        assert!(phases.len() >= 3, "{} phases", phases.len());
        for p in phases {
            assert!(p.end_tick - p.start_tick <= STUCK_TICKS + 1, "{p:?}");
        }
        // Deterministic in the seed.
        assert_eq!(
            scenario_text(&cfg(300, 3, 5)),
            scenario_text(&cfg(300, 3, 5))
        );
        assert_ne!(
            scenario_text(&cfg(300, 3, 5)),
            scenario_text(&cfg(300, 3, 6))
        );
    }

    fn report(series: &[(u64, u64, u64)]) -> Report {
        Report {
            config: cfg(1000, 3, 1),
            samples: series
                .iter()
                .map(|&(tick, rss_kb, fds)| Sample {
                    tick,
                    procs: vec![ProcSample {
                        name: "launcher".into(),
                        pid: 1,
                        rss_kb,
                        fds,
                    }],
                })
                .collect(),
            ticks: 1000,
            outcome: "timeout".into(),
            exit_code: Some(3),
        }
    }

    #[test]
    fn flat_series_pass_and_growth_fails() {
        let flat = report(&[
            (1, 1000, 9),
            (100, 40_000, 12),
            (500, 40_100, 12),
            (900, 40_050, 12),
        ]);
        assert_eq!(flat.check(), Vec::<String>::new(), "{}", flat.table());
        let rows = flat.rows();
        assert_eq!(rows[0].rss_kb, [1000, 40_000, 40_050]);
        assert!(rows[0].rss_slope_kb_per_1k.abs() < 200.0);
        // A descriptor open for a moment at one sample (CI saw 123, 124 in the launcher: its
        // recorder's wait set) is no leak; one held at each of the last samples is.
        let blip = report(&[
            (1, 1000, 124),
            (100, 40_000, 123),
            (300, 40_000, 123),
            (500, 40_000, 124),
            (700, 40_000, 123),
            (900, 40_000, 124),
        ]);
        assert_eq!(blip.check(), Vec::<String>::new(), "{}", blip.table());
        assert_eq!(blip.rows()[0].fds, [124, 124, 123]);
        let leak = report(&[
            (1, 1000, 9),
            (100, 40_000, 12),
            (300, 42_000, 12),
            (500, 45_000, 13),
            (700, 47_000, 13),
            (900, 50_000, 14),
        ]);
        let p = leak.check();
        assert_eq!(p.len(), 2, "{p:?}");
        assert!(p[0].contains("grew 10000 kB"), "{p:?}");
        assert!(
            p[1].contains("at most 12 open descriptors up to the warm-up, at least 13"),
            "{p:?}"
        );
        assert!((leak.rows()[0].rss_slope_kb_per_1k - 12_500.0).abs() < 1.0);
        let mut short = report(&[(1, 1000, 9), (100, 40_000, 12), (200, 40_000, 12)]);
        short.ticks = 250;
        let p = short.check();
        assert!(
            p.iter().any(|m| m.contains("ended after 250 of 1000")),
            "{p:?}"
        );
        assert!(
            p.iter().any(|m| m.contains("2 samples after the warm-up")),
            "{p:?}"
        );
    }
}
