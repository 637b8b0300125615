//! `stem launch [SCENARIO] [--graph FILE] [--swap ROLE=CMD]... [--rate R] [--out DIR]`: runs the
//! mission as a process graph over iceoryx2 and writes the same run directory as `stem sim`.
//!
//! The launcher subscribes its recorder to every topic first (so each topic exists with its
//! contract payload type, and a process that opens one with another type fails at once and is
//! reported), starts every process of the graph with its output in `DIR/logs/<role>.log`,
//! watches them (restarting per the graph's policy), records every tick, and stops them all at
//! the end or on Ctrl-C.

use crate::CliError;
use crate::graph::{Graph, Policy, Process, resolve};
use crate::mcaplog::RunLog;
use crate::record::Recorder;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use stem_core::scenario::Scenario;
use stem_core::sim::FaultRecord;
use stem_runtime::Rate;

/// Arguments of `stem launch`.
#[derive(clap::Args, Debug)]
pub struct LaunchArgs {
    /// Scenario file (TOML); default `launch/scenarios/thesis-known.toml`.
    pub scenario: Option<PathBuf>,
    /// Process graph (TOML); default `launch/graphs/default.toml` (built in).
    #[arg(long)]
    pub graph: Option<PathBuf>,
    /// Run CMD in ROLE instead of the graph's command, with the role's arguments appended.
    /// CMD is split as a shell splits it (quotes). Examples that ship with stem:
    /// `--swap "lidar-2=.venv/bin/python python/stages/lidar.py"`,
    /// `--swap "mpc=.venv/bin/python python/stages/follower.py"`,
    /// `--swap "lidar-1=stem-replay --from runs/a/run.mcap"` (docs/graph.md).
    #[arg(long = "swap", value_name = "ROLE=CMD")]
    pub swap: Vec<String>,
    /// Pacing: lockstep (deterministic, as fast as possible), realtime, or xN.
    #[arg(long, default_value = "lockstep")]
    pub rate: Rate,
    /// Run directory (default `runs/<name>-<time>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run name: the service-name prefix (default `<scenario name>-<pid>`; with `--host`, the
    /// scenario's name, so that the hosts of one run agree on it).
    #[arg(long)]
    pub run: Option<String>,
    /// Skip the plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Also write every LiDAR scan to `scans.jsonl` (for `stem-lidar-replay`).
    #[arg(long)]
    pub record_scans: bool,
    /// Add per-edge and per-stage latency percentiles to `summary.json`.
    #[arg(long)]
    pub latency: bool,
    /// Do not write `run.mcap` (the run for Foxglove, written by default).
    #[arg(long)]
    pub no_mcap: bool,
    /// Serve the run live over the Foxglove WebSocket protocol on ADDR while it flies
    /// (default 127.0.0.1:8765; port 0 picks a free one).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live: Option<String>,
    /// Fault injection: SIGKILL ROLE when tick TICK is recorded (`ROLE@TICK`).
    #[arg(long = "kill", value_name = "ROLE@TICK")]
    pub kill: Vec<String>,
    /// Fault injection: ROLE sleeps MS ms before publishing tick TICK (`ROLE@TICK:MS`).
    #[arg(long = "stall", value_name = "ROLE@TICK:MS")]
    pub stall: Vec<String>,
    /// Seconds without references after which the physics records a stalled stage as a
    /// fault (default 5; in lockstep the tick is then held).
    #[arg(long, value_name = "SECONDS")]
    pub watchdog: Option<f64>,
    /// In a multi-host graph (`launch/graphs/hosts.toml`): start only host NAME's processes
    /// and its bridge, with the endpoints of the graph's `[[host]]` entry. Without it every
    /// host runs on this machine, each in its own iceoryx2 domain, bridged over loopback.
    #[arg(long, value_name = "NAME")]
    pub host: Option<String>,
}

/// A notice about a process of the graph: on the launcher's stderr (above the progress bar
/// when there is one; a hidden bar would swallow it) and appended to the process's log.
fn notice(bar: &ProgressBar, logs: &Path, role: &str, msg: &str) {
    let line = format!("{role}: {msg}");
    if bar.is_hidden() {
        eprintln!("stem launch: {line}");
    } else {
        bar.println(format!("stem launch: {line}"));
    }
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(logs.join(format!("{role}.log")))
    {
        use std::io::Write;
        let _ = writeln!(f, "stem launch: {line}");
    }
}

/// The default scenario of `stem launch`.
pub fn default_scenario() -> PathBuf {
    let rel = PathBuf::from("launch/scenarios/thesis-known.toml");
    if rel.is_file() {
        return rel;
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/thesis-known.toml");
    if built.is_file() { built } else { rel }
}

/// A running process of the graph.
struct Running {
    spec: Process,
    child: Option<Child>,
    restarts: u32,
    /// Tick at which it was seen dead, while it is down.
    down_since: Option<u64>,
    /// When to start it again.
    restart_at: Option<Instant>,
}

impl Running {
    /// Process `spec`, just started as `child`.
    fn started(spec: Process, child: Child) -> Self {
        Running {
            spec,
            child: Some(child),
            restarts: 0,
            down_since: None,
            restart_at: None,
        }
    }

    /// After an exit with `status`: schedules the restart the graph's policy allows (the
    /// backoff doubled each time; never for exit 2, bad input) and returns its wait in ms, or
    /// `None` when the process stays down.
    fn schedule_restart(&mut self, status: std::process::ExitStatus) -> Option<u64> {
        let can = self.spec.restart.policy == Policy::OnFailure
            && self.restarts < self.spec.restart.max
            && status.code() != Some(2);
        if !can {
            return None;
        }
        let wait = self
            .spec
            .restart
            .backoff_ms
            .saturating_mul(1 << self.restarts.min(10));
        self.restarts += 1;
        self.restart_at = Some(Instant::now() + Duration::from_millis(wait));
        Some(wait)
    }
}

/// The words of a process's command, split as a POSIX shell splits them (quotes and
/// backslashes; no expansion): `python3 "my stage.py" --gain 2` is three words.
fn command_words(command: &str) -> Result<Vec<String>, String> {
    match shlex::split(command) {
        Some(w) if !w.is_empty() => Ok(w),
        Some(_) => Err(format!("`{command}`: empty command")),
        None => Err(format!(
            "`{command}`: unbalanced quotes or a trailing backslash"
        )),
    }
}

fn spawn(p: &Process, logs: &Path, run: &str) -> Result<Child, CliError> {
    let words =
        command_words(&p.command).map_err(|e| CliError::Input(format!("role {}: {e}", p.role)))?;
    let program = words[0].as_str();
    let words = &words[1..];
    let log_path = logs.join(format!("{}.log", p.role));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|e| CliError::Input(format!("{}: {e}", log_path.display())))?;
    let err = log
        .try_clone()
        .map_err(|e| CliError::Internal(format!("{}: {e}", log_path.display())))?;
    Command::new(resolve(program))
        .args(words)
        .args(&p.args)
        .env(stem_runtime::RUN_LOCK_ENV, run)
        // Each host of a multi-host graph is an iceoryx2 domain of its own.
        .env(stem_runtime::DOMAIN_ENV, p.host.as_deref().unwrap_or(""))
        // A stage in another language finds `stem` (for `stem check --json`) here.
        .env(
            "STEM_EXE",
            std::env::current_exe().unwrap_or_else(|_| "stem".into()),
        )
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err)
        .spawn()
        .map_err(|e| {
            CliError::Input(format!(
                "role {}: cannot start `{}`: {e}",
                p.role, p.command
            ))
        })
}

/// Whether `program` names an executable file the way [`spawn`] looks for it: a path as
/// given, else next to `stem`, else on PATH.
fn runnable(program: &str) -> bool {
    use std::os::unix::fs::PermissionsExt;
    let exec = |p: &Path| {
        std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    };
    let here = resolve(program);
    if program.contains('/') || here.is_absolute() {
        return exec(&here);
    }
    std::env::var_os("PATH")
        .is_some_and(|path| std::env::split_paths(&path).any(|dir| exec(&dir.join(program))))
}

fn terminate(children: &mut [Running], grace: Duration) {
    for r in children.iter_mut() {
        if let Some(c) = r.child.as_mut()
            && matches!(c.try_wait(), Ok(None))
        {
            let _ = rustix::process::kill_process(
                rustix::process::Pid::from_child(c),
                rustix::process::Signal::TERM,
            );
        }
    }
    let until = Instant::now() + grace;
    for r in children.iter_mut() {
        if let Some(c) = r.child.as_mut() {
            while matches!(c.try_wait(), Ok(None)) && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(5));
            }
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

fn log_tail(logs: &Path, role: &str, lines: usize) -> String {
    let text = std::fs::read_to_string(logs.join(format!("{role}.log"))).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// `ROLE@TICK` or `ROLE@TICK:MS`.
fn parse_fault(s: &str, with_ms: bool) -> Result<(String, u64, u64), CliError> {
    let bad = || {
        CliError::Input(format!(
            "`{s}`: expected {}",
            if with_ms { "ROLE@TICK:MS" } else { "ROLE@TICK" }
        ))
    };
    let (role, rest) = s.split_once('@').ok_or_else(bad)?;
    let (tick, ms) = if with_ms {
        let (t, m) = rest.split_once(':').ok_or_else(bad)?;
        (t, m.parse::<u64>().map_err(|_| bad())?)
    } else {
        (rest, 0)
    };
    Ok((role.to_string(), tick.parse().map_err(|_| bad())?, ms))
}

/// A free TCP port on loopback for the primary bridge when every host runs here, outside the
/// kernel's ephemeral range (`ip_local_port_range`): a port from that range can be handed to
/// any outgoing connection (another run's bridges connecting to theirs) between this check
/// and the bridge's bind, which then fails with "address in use". Ports below the range are
/// only ever taken by an explicit bind. Falls back to a kernel-chosen port.
fn free_port() -> Result<u16, CliError> {
    let (lo, hi) = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|t| {
            let mut it = t.split_whitespace().map(|v| v.parse::<u32>().ok());
            Some((it.next()??, it.next()??))
        })
        .unwrap_or((32768, 60999));
    let (from, to) = if lo > 11_000 {
        (10_000, lo - 1)
    } else {
        (hi.min(65_000) + 1, 65_535)
    };
    if from < to {
        use std::hash::{BuildHasher, Hasher};
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        let mut x = h.finish();
        for _ in 0..64 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let port = from + ((x >> 33) % u64::from(to - from + 1)) as u32;
            if let Ok(port) = u16::try_from(port)
                && std::net::TcpListener::bind(("127.0.0.1", port)).is_ok()
            {
                return Ok(port);
            }
        }
    }
    let l = std::net::TcpListener::bind("127.0.0.1:0")
        .map_err(|e| CliError::Internal(format!("no free port on loopback: {e}")))?;
    l.local_addr()
        .map(|a| a.port())
        .map_err(|e| CliError::Internal(format!("no free port on loopback: {e}")))
}

/// For a multi-host graph: adds one bridge per host started here (`bridge-<host>`), keeps the
/// processes of the hosts started here (all, or `--host`'s), and returns the primary host (the
/// physics'). `None` for a one-host graph.
fn hosts_of(
    graph: &Graph,
    procs: &mut Vec<Process>,
    args: &LaunchArgs,
    scenario_path: &Path,
    run: &str,
) -> Result<Option<String>, CliError> {
    if procs.iter().all(|p| p.host.is_none()) {
        if let Some(h) = &args.host {
            return Err(CliError::Input(format!(
                "--host {h}: the graph {} names no hosts (see launch/graphs/hosts.toml)",
                graph.source
            )));
        }
        return Ok(None);
    }
    let primary = procs
        .iter()
        .find(|p| p.role == "physics")
        .and_then(|p| p.host.clone())
        .ok_or_else(|| CliError::Input(format!("{}: the physics has no host", graph.source)))?;
    let mut hosts = vec![primary.clone()];
    for p in procs.iter() {
        if let Some(h) = &p.host
            && !hosts.contains(h)
        {
            hosts.push(h.clone());
        }
    }
    if let Some(h) = &args.host
        && !hosts.contains(h)
    {
        return Err(CliError::Input(format!(
            "--host {h}: not a host of the graph {} for this scenario (hosts: {})",
            graph.source,
            hosts.join(", ")
        )));
    }
    let here: Vec<String> = match &args.host {
        Some(h) => vec![h.clone()],
        None => hosts.clone(),
    };
    let port = if args.host.is_none() { free_port()? } else { 0 };
    for h in &here {
        let mut a: Vec<String> = [
            "--scenario",
            &scenario_path.display().to_string(),
            "--run",
            run,
            "--rate",
            &args.rate.to_string(),
            "--host",
            h,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if args.host.is_none() {
            // Every host here: the primary's bridge listens on a free loopback port, the others
            // connect to it (and listen on loopback only).
            a.push("--listen".into());
            if *h == primary {
                a.push(format!("tcp/127.0.0.1:{port}"));
            } else {
                a.push("tcp/127.0.0.1:0".into());
                a.push("--connect".into());
                a.push(format!("tcp/127.0.0.1:{port}"));
            }
        } else {
            let spec = graph.host_spec(h).ok_or_else(|| {
                CliError::Input(format!(
                    "--host {h}: the graph {} has no [[host]] entry for `{h}` with its bridge's endpoints",
                    graph.source
                ))
            })?;
            for e in &spec.listen {
                a.extend(["--listen".to_string(), e.clone()]);
            }
            for e in &spec.connect {
                a.extend(["--connect".to_string(), e.clone()]);
            }
            if let Some(c) = &spec.zenoh_config {
                a.extend(["--zenoh-config".to_string(), c.clone()]);
            }
        }
        procs.push(Process {
            role: format!("bridge-{h}"),
            command: "stem-bridge".into(),
            args: a,
            restart: graph.default_restart,
            host: Some(h.clone()),
        });
    }
    procs.retain(|p| p.host.as_ref().is_some_and(|h| here.contains(h)));
    Ok(Some(primary))
}

/// `stem launch --host NAME` for a host without the physics: starts its processes and its
/// bridge, restarts them per the graph's policy, and returns when every one has ended.
fn supervise_host(procs: Vec<Process>, logs: &Path, run: &str, host: &str) -> Result<u8, CliError> {
    let mut children: Vec<Running> = Vec::new();
    for p in procs {
        let c = spawn(&p, logs, run)?;
        children.push(Running::started(p, c));
    }
    eprintln!(
        "stem launch: host `{host}` of run `{run}`: {} ({}), logs in {}",
        children.len(),
        children
            .iter()
            .map(|r| r.spec.role.as_str())
            .collect::<Vec<_>>()
            .join(" "),
        logs.display()
    );
    let mut failed = false;
    loop {
        let mut running = 0;
        for r in children.iter_mut() {
            if let Some(at) = r.restart_at
                && Instant::now() >= at
            {
                r.restart_at = None;
                r.child = Some(spawn(&r.spec, logs, run)?);
            }
            if r.restart_at.is_some() {
                running += 1;
            }
            let Some(c) = r.child.as_mut() else { continue };
            match c.try_wait() {
                Ok(None) => running += 1,
                Ok(Some(status)) => {
                    r.child = None;
                    if status.success() {
                        continue;
                    }
                    if let Some(wait) = r.schedule_restart(status) {
                        running += 1;
                        eprintln!(
                            "stem launch: {} exited ({status}); restart {} of {} in {wait} ms",
                            r.spec.role, r.restarts, r.spec.restart.max
                        );
                    } else {
                        eprintln!(
                            "stem launch: {} exited ({status}); last lines of its log:\n{}",
                            r.spec.role,
                            log_tail(logs, &r.spec.role, 15)
                        );
                        failed = true;
                    }
                }
                Err(_) => {}
            }
        }
        if running == 0 {
            return Ok(u8::from(failed));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Runs `stem launch`; returns the exit code (0 completed, 3 otherwise).
pub fn run(args: &LaunchArgs) -> Result<u8, CliError> {
    let (scenario_path, scenario) = load_scenario(args)?;
    let graph = match &args.graph {
        Some(p) => Graph::load(p),
        None => Graph::default_graph(),
    }
    .map_err(CliError::Input)?;
    let run_name = run_name(args, &scenario);
    // One run, one name (issue 17): a second launch with the name of a live run would share
    // its topics and mix the two runs' data. Held until this function returns.
    // With `--host`, one computer's share of the run: claimed per host (several hosts of one
    // run may be started on one machine to try a deployment out).
    let claim_name = match &args.host {
        Some(h) => format!("{run_name}.{h}"),
        None => run_name.clone(),
    };
    let _claim = stem_runtime::lock_run(&claim_name).map_err(CliError::Input)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| crate::sim::default_run_dir(&scenario.name));
    let mut procs = graph.expand(
        &scenario,
        &scenario_path,
        &run_name,
        &args.rate.to_string(),
        &out,
    );
    let primary = hosts_of(&graph, &mut procs, args, &scenario_path, &run_name)?;
    let roles: Vec<String> = procs.iter().map(|p| p.role.clone()).collect();
    let kills = apply_command_line(&mut procs, args, &graph, &roles)?;
    check_commands(&procs)?;
    let logs = out.join("logs");
    // A checkpoint left by an earlier run in the same directory is not this run's.
    let _ = std::fs::remove_file(out.join("supervisor.checkpoint.json"));
    std::fs::create_dir_all(&logs)
        .map_err(|e| CliError::Input(format!("{}: {e}", logs.display())))?;

    if let (Some(primary), Some(here)) = (&primary, &args.host)
        && primary != here
    {
        // A host without the physics records nothing: it runs its processes and its bridge.
        return supervise_host(procs, &logs, &run_name, here);
    }
    if let Some(primary) = &primary {
        // The recorder is in the domain of the physics' host.
        stem_runtime::set_domain(primary).map_err(|e| CliError::Input(e.to_string()))?;
    }
    let mut recorder = start_recorder(&scenario, &run_name, &out, args, &procs, &primary)?;
    let children = spawn_all(procs, &logs, &run_name)?;
    eprintln!(
        "stem launch: run `{run_name}`, {} processes ({}), rate {}, logs in {}",
        children.len(),
        roles.join(" "),
        args.rate,
        logs.display()
    );
    let bar = ProgressBar::new(scenario.max_ticks);
    if let Ok(style) =
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] tick {pos} {msg}")
    {
        bar.set_style(style);
    }
    let mut watch = Watch {
        children,
        kills,
        faults: Vec::new(),
        failure: None,
        input_failure: false,
        bar: &bar,
        logs: &logs,
        run: &run_name,
    };
    let result = {
        let mut progress = |p: crate::record::Progress| {
            bar.set_position(p.tick);
            bar.set_message(p.phase);
        };
        recorder.run(Duration::from_secs(10), &mut progress, &mut |rec| {
            watch.check(rec)
        })
    };
    bar.finish_and_clear();
    let Watch {
        mut children,
        faults,
        failure,
        input_failure,
        ..
    } = watch;
    let ended = match result {
        Ok(e) => e,
        Err(e) => {
            terminate(&mut children, Duration::from_secs(2));
            return Err(e);
        }
    };
    recorder.faults = faults;
    let summary = recorder.finish(!args.no_plots)?;
    stop_at_end(&mut children, ended);
    if let Some(f) = &failure {
        eprintln!("stem launch: {f}");
        if input_failure && summary.ticks == 0 {
            return Err(CliError::Input(format!("the graph could not start: {f}")));
        }
    }
    let code = crate::sim::print_result(&summary, &scenario, &out);
    // An aborted run is not a mission outcome (design 3.2, issue 17): 1 when a stage failed
    // for good, 130 when a signal stopped the launcher (the recorder saw the termination
    // request before the end).
    if summary.outcome == stem_core::supervisor::Outcome::Aborted {
        return Ok(if failure.is_none() && !ended { 130 } else { 1 });
    }
    Ok(code)
}

/// The scenario of `stem launch` (the default one without `SCENARIO`), with its path; an
/// error when it is larger than the process graph's messages carry.
fn load_scenario(args: &LaunchArgs) -> Result<(PathBuf, Scenario), CliError> {
    let scenario_path = args.scenario.clone().unwrap_or_else(default_scenario);
    let scenario = Scenario::load(&scenario_path).map_err(|e| CliError::Input(e.to_string()))?;
    if scenario.nd() > stem_msgs::MAX_DRONES || scenario.lidar.rays > stem_msgs::MAX_RAYS {
        return Err(CliError::Input(format!(
            "{}: the process graph carries at most {} drones and {} rays",
            scenario_path.display(),
            stem_msgs::MAX_DRONES,
            stem_msgs::MAX_RAYS
        )));
    }
    Ok((scenario_path, scenario))
}

/// The run's name: `--run`, else the scenario's name made safe for service names (letters,
/// digits and `-`; anything else `_`), followed by `-<pid>` unless `--host` is given.
fn run_name(args: &LaunchArgs, scenario: &Scenario) -> String {
    args.run.clone().unwrap_or_else(|| {
        let clean: String = scenario
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        // Every host of a run started one by one (`--host`) must name the same run: its
        // default is then the scenario's name alone.
        if args.host.is_some() {
            clean
        } else {
            format!("{clean}-{}", std::process::id())
        }
    })
}

/// Applies the command line to the processes of the graph, in this order: `--swap` (another
/// command for a role), `--kill` (checked here, injected while the run goes: returned as
/// `(role, tick)`), `--stall` (an argument of the role) and `--watchdog` (an argument of the
/// physics). Every role named must be one of `roles`.
fn apply_command_line(
    procs: &mut [Process],
    args: &LaunchArgs,
    graph: &Graph,
    roles: &[String],
) -> Result<Vec<(String, u64)>, CliError> {
    let unknown_role = |r: &str| {
        CliError::Input(format!(
            "role `{r}` is not in the graph {} (roles: {})",
            graph.source,
            roles.join(", ")
        ))
    };
    for s in &args.swap {
        let (role, cmd) = s
            .split_once('=')
            .ok_or_else(|| CliError::Input(format!("--swap `{s}`: expected ROLE=CMD")))?;
        command_words(cmd).map_err(|e| CliError::Input(format!("--swap `{s}`: {e}")))?;
        let p = procs
            .iter_mut()
            .find(|p| p.role == role)
            .ok_or_else(|| unknown_role(role))?;
        p.command = cmd.to_string();
    }
    let mut kills: Vec<(String, u64)> = Vec::new();
    for k in &args.kill {
        let (role, tick, _) = parse_fault(k, false)?;
        if !roles.contains(&role) {
            return Err(unknown_role(&role));
        }
        kills.push((role, tick));
    }
    for s in &args.stall {
        let (role, tick, ms) = parse_fault(s, true)?;
        let p = procs
            .iter_mut()
            .find(|p| p.role == role)
            .ok_or_else(|| unknown_role(&role))?;
        p.args.push("--stall".into());
        p.args.push(format!("{tick}:{ms}"));
    }
    if let Some(w) = args.watchdog {
        if !(w.is_finite() && w > 0.0 && w <= 3600.0) {
            return Err(CliError::Input(format!(
                "--watchdog {w}: expected seconds in (0, 3600]"
            )));
        }
        if let Some(p) = procs.iter_mut().find(|p| p.role == "physics") {
            p.args.push("--watchdog".into());
            p.args.push(w.to_string());
        }
    }
    Ok(kills)
}

/// Every command must be found before anything starts: a graph problem stops nothing.
fn check_commands(procs: &[Process]) -> Result<(), CliError> {
    for p in procs {
        let words = command_words(&p.command)
            .map_err(|e| CliError::Input(format!("role {}: {e}", p.role)))?;
        let program = words[0].as_str();
        if !runnable(program) {
            return Err(CliError::Input(format!(
                "role {}: cannot start `{}`: no such executable (next to `stem`, or on PATH); nothing was started",
                p.role, p.command
            )));
        }
    }
    Ok(())
}

/// The recorder of the run, subscribed before any process starts (every topic then exists
/// with its contract payload type), with the processes of other hosts (and the bridges) as
/// remote roles when the graph has hosts (`primary`: the physics' host), and `run.mcap` or the
/// live view when asked for.
fn start_recorder(
    scenario: &Scenario,
    run_name: &str,
    out: &Path,
    args: &LaunchArgs,
    procs: &[Process],
    primary: &Option<String>,
) -> Result<Recorder, CliError> {
    let mut recorder = Recorder::new(scenario, run_name, out, args.record_scans)?;
    recorder.with_latency = args.latency;
    if let Some(primary) = primary {
        recorder.remote_roles = procs
            .iter()
            .filter(|p| p.role.starts_with("bridge-") || p.host.as_ref() != Some(primary))
            .map(|p| p.role.clone())
            .collect();
    }
    recorder.keep_records = !args.no_plots;
    if !args.no_mcap || args.live.is_some() {
        let mcap = out.join("run.mcap");
        let (log, bound) = RunLog::create(
            scenario,
            (!args.no_mcap).then_some(mcap.as_path()),
            args.live.as_deref(),
        )?;
        if let Some(bound) = bound {
            eprintln!(
                "stem launch: live on ws://{bound} (Foxglove: open connection, Foxglove WebSocket)"
            );
        }
        recorder.log_to(log);
    }
    Ok(recorder)
}

/// Starts every process of the graph; when one cannot start, stops those already started.
fn spawn_all(procs: Vec<Process>, logs: &Path, run: &str) -> Result<Vec<Running>, CliError> {
    let mut children: Vec<Running> = Vec::new();
    for p in procs {
        match spawn(&p, logs, run) {
            Ok(c) => children.push(Running::started(p, c)),
            Err(e) => {
                terminate(&mut children, Duration::from_secs(2));
                return Err(e);
            }
        }
    }
    Ok(children)
}

/// After the recording: at the end (`ended`) every stage exits by itself and gets 5 s for it;
/// then stragglers get SIGTERM, then SIGKILL.
fn stop_at_end(children: &mut [Running], ended: bool) {
    let grace = if ended {
        Duration::from_secs(5)
    } else {
        Duration::from_secs(2)
    };
    let until = Instant::now() + grace;
    if ended {
        for r in children.iter_mut() {
            if let Some(c) = r.child.as_mut() {
                while matches!(c.try_wait(), Ok(None)) && Instant::now() < until {
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
        }
    }
    terminate(children, Duration::from_secs(2));
}

/// The launcher's watch over the processes of the graph while the recorder runs: it injects
/// the `--kill` faults, restarts what exits per the graph's policy, and records the faults and
/// the failure that ends the run.
struct Watch<'a> {
    /// The processes.
    children: Vec<Running>,
    /// Kills still to inject: role, tick.
    kills: Vec<(String, u64)>,
    /// Every process exit seen, with its recovery.
    faults: Vec<FaultRecord>,
    /// Why the run was stopped: a process down for good, or one that could not restart.
    failure: Option<String>,
    /// The process down for good exited with 2 (invalid input).
    input_failure: bool,
    /// The progress bar (notices go above it).
    bar: &'a ProgressBar,
    /// The directory of the processes' logs.
    logs: &'a Path,
    /// The run's name.
    run: &'a str,
}

impl Watch<'_> {
    /// One look at the processes, after every step of the recorder; true stops the run.
    fn check(&mut self, rec: &mut Recorder) -> bool {
        let ticks = rec.ticks();
        // After the end: no restart; a process that dies now (not by exiting 0 at the
        // end) is still a fault, and its report is not waited for.
        let ended = rec.done();
        self.inject_kills(ticks);
        for k in 0..self.children.len() {
            if ended {
                self.reap_after_end(k, ticks);
                continue;
            }
            self.note_recovery(k, ticks);
            if self.restart_if_due(k) || self.reap(k, ticks) {
                return true;
            }
        }
        rec.absent = self
            .children
            .iter()
            .filter(|r| r.child.is_none())
            .map(|r| r.spec.role.clone())
            .collect();
        false
    }

    /// Kills (SIGKILL) the roles whose `--kill` tick has been recorded.
    fn inject_kills(&mut self, ticks: u64) {
        let children = &mut self.children;
        self.kills.retain(|(role, tick)| {
            if ticks < *tick {
                return true;
            }
            if let Some(r) = children.iter_mut().find(|r| &r.spec.role == role)
                && let Some(c) = r.child.as_mut()
            {
                let _ = c.kill();
            }
            false
        });
    }

    /// After the mission's end: process `k` is not restarted; if it exited other than with
    /// success, that is a fault.
    fn reap_after_end(&mut self, k: usize, ticks: u64) {
        let r = &mut self.children[k];
        r.restart_at = None;
        let Some(c) = r.child.as_mut() else { return };
        let Ok(Some(status)) = c.try_wait() else {
            return;
        };
        r.child = None;
        if !status.success() {
            notice(
                self.bar,
                self.logs,
                &r.spec.role,
                &format!("exited ({status}) at tick {ticks}, after the end"),
            );
            self.faults.push(FaultRecord {
                role: r.spec.role.clone(),
                detected_tick: ticks,
                recovered_tick: None,
                held_ticks: 0,
                cause: format!("exited ({status}) after the mission's end"),
                ..Default::default()
            });
        }
    }

    /// Recovered: a restarted process `k` is up and ticks move again; its fault records when.
    fn note_recovery(&mut self, k: usize, ticks: u64) {
        let r = &mut self.children[k];
        if let (Some(since), None) = (r.down_since, r.restart_at)
            && r.child.is_some()
            && ticks > since + 1
        {
            if let Some(f) = self
                .faults
                .iter_mut()
                .rev()
                .find(|f| f.role == r.spec.role && f.recovered_tick.is_none())
            {
                f.recovered_tick = Some(ticks);
                f.held_ticks = ticks - f.detected_tick;
            }
            r.down_since = None;
        }
    }

    /// Starts process `k` again when its restart is due; true (stop the run) if it cannot.
    fn restart_if_due(&mut self, k: usize) -> bool {
        let r = &mut self.children[k];
        if let Some(at) = r.restart_at
            && Instant::now() >= at
        {
            r.restart_at = None;
            match spawn(&r.spec, self.logs, self.run) {
                Ok(c) => r.child = Some(c),
                Err(e) => {
                    self.failure = Some(e.to_string());
                    return true;
                }
            }
        }
        false
    }

    /// If process `k` has exited: records the fault and schedules its restart, or, when the
    /// policy allows none, records the failure and returns true (stop the run).
    fn reap(&mut self, k: usize, ticks: u64) -> bool {
        let r = &mut self.children[k];
        let Some(c) = r.child.as_mut() else {
            return false;
        };
        let Ok(Some(status)) = c.try_wait() else {
            return false;
        };
        r.child = None;
        self.faults.push(FaultRecord {
            role: r.spec.role.clone(),
            detected_tick: ticks,
            recovered_tick: None,
            held_ticks: 0,
            cause: format!("exited ({status})"),
            ..Default::default()
        });
        r.down_since = Some(ticks);
        if let Some(wait) = r.schedule_restart(status) {
            notice(
                self.bar,
                self.logs,
                &r.spec.role,
                &format!(
                    "exited ({status}) at tick {ticks}; restart {} of {} in {wait} ms",
                    r.restarts, r.spec.restart.max
                ),
            );
            false
        } else {
            self.input_failure |= status.code() == Some(2);
            self.failure = Some(format!(
                "{} exited ({status}) at tick {ticks}; last lines of its log:\n{}",
                r.spec.role,
                log_tail(self.logs, &r.spec.role, 15)
            ));
            true
        }
    }
}
