//! iceoryx2 glue of the STEM process graph: the node of a stage, typed publish/subscribe ports
//! that pair every topic with an event service for wake-ups, the planner's request-response,
//! the pacing modes of the scheduler, monotonic stamps, and the flags every service shares.
//!
//! Nothing here knows an algorithm: the services in `services/<role>` build a core stage and
//! move its inputs and outputs through these ports.

mod follow;
pub mod relay;
pub mod stage;

pub use follow::follow_states;
pub use stage::{Due, End, Late, Policy, ScanSet, Stage, Ticks, Wakeup, drive};

use clap::Args;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use std::cell::{Cell, RefCell};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::rc::Rc;
use std::time::Duration;
use stem_core::sim::FaultRecord;
use stem_msgs::{Header, Message, PlanRequestMsg, PlanResponseMsg, TickMsg, topic};

/// The iceoryx2 service flavour: inter-process, single-threaded ports.
pub type Ipc = ipc::Service;

/// The error a call beneath the runtime returned (iceoryx2, the operating system, Zenoh,
/// serde_json), kept as it is for [`std::error::Error::source`].
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A failure of the runtime, with the exit code a service should end with.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// Invalid input (a flag, a scenario): exit 2.
    #[error("{0}")]
    Input(String),
    /// A shared-memory or transport call failed: exit 1. Shown as `what: source` (the
    /// services print only the top error), with `source` also kept as the error's source.
    #[error("{what}: {source}")]
    Ipc {
        /// What was being done, with the role when it is known (`mpc: publisher of ...`).
        what: String,
        /// The error the call returned.
        source: BoxError,
    },
    /// A failure the runtime found itself, with no error beneath it (a peer that never came
    /// up, a shared file of another user): exit 1.
    #[error("{0}")]
    Failed(String),
    /// A name made from the input (a role, a run, a prefix) that iceoryx2 refuses: exit 2.
    /// Shown as `what: source`, with iceoryx2's error kept as the source.
    #[error("{what}: {source}")]
    Name {
        /// The name and what it names (`role `m p c``).
        what: String,
        /// iceoryx2's reason (`SemanticStringError`, `ServiceNameError`).
        source: BoxError,
    },
}

impl RuntimeError {
    /// Exit code (design 3.2): 2 invalid input, 1 internal failure.
    pub fn exit_code(&self) -> u8 {
        match self {
            RuntimeError::Input(_) | RuntimeError::Name { .. } => 2,
            RuntimeError::Ipc { .. } | RuntimeError::Failed(_) => 1,
        }
    }

    /// A name iceoryx2 refuses: `what` names it, `source` is iceoryx2's reason.
    pub fn name(what: impl std::fmt::Display, source: impl Into<BoxError>) -> Self {
        RuntimeError::Name {
            what: what.to_string(),
            source: source.into(),
        }
    }

    /// A failed call: `what` was being done, `source` is the error it returned.
    pub fn ipc(what: impl std::fmt::Display, source: impl Into<BoxError>) -> Self {
        RuntimeError::Ipc {
            what: what.to_string(),
            source: source.into(),
        }
    }
}

/// Result of the runtime.
pub type Result<T> = std::result::Result<T, RuntimeError>;

/// A scheduling class of the kernel ([`set_class`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SchedClass {
    /// The normal class (`SCHED_OTHER`), at the nice value the thread has.
    Normal,
    /// `SCHED_BATCH`: the normal class's fair share of the cores, but woken without preempting
    /// the thread that runs. For the stages that take every LiDAR's scan, the free space and
    /// the supervisor: each scan that comes in wakes them, and in the normal class each
    /// wake-up preempted the LiDAR that sent it, so a tick's scans came in one context switch
    /// at a time; batched, a LiDAR finishes and the stage drains the scans that are in when it
    /// gets a core (Nd = 16 x 1440 on 2 cores, `latency --drones 16 --rays 1440`, four
    /// interleaved rounds: tick p50 8.8-9.9 -> 7.6-9.2 ms, p99 without planning 13-22 -> 11-16
    /// ms). The LiDARs, the MPC and the physics stay in the normal class (batched LiDARs or MPC
    /// measured no gain). A wake-up waits at most for the running thread's slice to end, far
    /// below a real-time stage's deadline (half a period).
    Batch,
    /// `SCHED_IDLE`: the thread runs only on a core no other thread wants (the launcher's
    /// `run.mcap` writer).
    Idle,
}

/// Puts the calling thread, and every thread it starts from then on, in `class`. Per thread
/// on Linux; returns whether the kernel took it (always `false` elsewhere).
pub fn set_class(class: SchedClass) -> bool {
    #[cfg(target_os = "linux")]
    {
        let policy = match class {
            SchedClass::Normal => libc::SCHED_OTHER,
            SchedClass::Batch => libc::SCHED_BATCH,
            SchedClass::Idle => libc::SCHED_IDLE,
        };
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: `sched_setscheduler` reads `param` (a valid, initialised struct that
        // outlives the call) and changes only the scheduling class of the calling thread
        // (pid 0); threads it creates later inherit the class.
        #[allow(unsafe_code)]
        let rc = unsafe { libc::sched_setscheduler(0, policy, &param) };
        rc == 0
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = class;
        false
    }
}

/// CLOCK_MONOTONIC in nanoseconds: one clock for every process of the machine, so a publish
/// stamp of one process and a receive time of another can be subtracted.
pub fn now_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    (t.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(t.tv_nsec as u64)
}

/// How the scheduler paces ticks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rate {
    /// The next tick starts as soon as every stage has published the current one:
    /// deterministic, as fast as the stages allow.
    Lockstep,
    /// One tick every `Ts / factor` of wall time (`realtime` is factor 1, `x10` factor 10).
    Scaled(f64),
}

impl Rate {
    /// Wall-clock period of a tick for a simulated period `ts`, or `None` in lockstep.
    pub fn period(&self, ts: f64) -> Option<Duration> {
        match self {
            Rate::Lockstep => None,
            Rate::Scaled(f) => Some(Duration::from_secs_f64(ts / f)),
        }
    }
}

impl std::str::FromStr for Rate {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "lockstep" => Ok(Rate::Lockstep),
            "realtime" => Ok(Rate::Scaled(1.0)),
            _ => {
                let f: Option<f64> = s.strip_prefix('x').and_then(|n| n.parse().ok());
                match f {
                    Some(f) if f.is_finite() && f > 0.0 && f <= 1e4 => Ok(Rate::Scaled(f)),
                    _ => Err(format!(
                        "`{s}`: expected lockstep, realtime or xN with 0 < N <= 10000 (e.g. x10)"
                    )),
                }
            }
        }
    }
}

impl std::fmt::Display for Rate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rate::Lockstep => f.write_str("lockstep"),
            Rate::Scaled(x) if *x == 1.0 => f.write_str("realtime"),
            Rate::Scaled(x) => write!(f, "x{x}"),
        }
    }
}

/// Flags every service takes.
#[derive(Args, Debug, Clone)]
pub struct StageArgs {
    /// Scenario file (TOML); every stage of a graph reads the same one.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Run name: the service-name prefix that keeps graphs running at once apart.
    #[arg(long, default_value = "default")]
    pub run: String,
    /// Pacing: lockstep, realtime or xN (N times faster than real time).
    #[arg(long, default_value = "lockstep")]
    pub rate: Rate,
    /// Fault injection: sleep MS milliseconds before publishing tick TICK (`TICK:MS`).
    #[arg(long, value_name = "TICK:MS")]
    pub stall: Option<Stall>,
}

/// A stall to inject (`--stall TICK:MS`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stall {
    /// Tick at which the stage stalls.
    pub tick: u64,
    /// How long, ms.
    pub ms: u64,
}

impl std::str::FromStr for Stall {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (t, m) = s
            .split_once(':')
            .ok_or_else(|| format!("`{s}`: expected TICK:MS"))?;
        Ok(Stall {
            tick: t.parse().map_err(|_| format!("`{t}`: not a tick number"))?,
            ms: m
                .parse()
                .map_err(|_| format!("`{m}`: not a number of ms"))?,
        })
    }
}

impl StageArgs {
    /// Loads the scenario (exit 2 on a bad file).
    pub fn scenario(&self) -> Result<stem_core::scenario::Scenario> {
        let s = stem_core::scenario::Scenario::load(&self.scenario)
            .map_err(|e| RuntimeError::Input(e.to_string()))?;
        if s.nd() > stem_msgs::MAX_DRONES || s.lidar.rays > stem_msgs::MAX_RAYS {
            return Err(RuntimeError::Input(format!(
                "{}: the process graph carries at most {} drones and {} rays",
                self.scenario.display(),
                stem_msgs::MAX_DRONES,
                stem_msgs::MAX_RAYS
            )));
        }
        Ok(s)
    }

    /// Loads the scenario and joins the run as `role`, with the scenario's Nd expected
    /// ([`Bus::expect`]): the preamble of every stage.
    pub fn open(&self, role: &str) -> Result<(stem_core::scenario::Scenario, Bus)> {
        let sc = self.scenario()?;
        let bus = Bus::new(&self.run, role)?;
        bus.expect(sc.nd())?;
        Ok((sc, bus))
    }

    /// Sleeps if a stall is configured for `tick`.
    pub fn maybe_stall(&self, tick: u64) {
        if let Some(s) = self.stall
            && s.tick == tick
        {
            std::thread::sleep(Duration::from_millis(s.ms));
        }
    }
}

/// The iceoryx2 configuration of every STEM process: the default one, with the file prefix
/// `STEM_IPC_PREFIX` (default `stem_`), so STEM's shared-memory files are recognisable and a
/// test can use a universe of its own.
pub fn config() -> Result<Config> {
    config_in(domain()?.as_deref())
}

/// [`config`] of domain `domain` (a host of a multi-host graph; `None` the one-host graph's).
pub fn config_in(domain: Option<&str>) -> Result<Config> {
    // iceoryx2 warns that no config file was loaded: the defaults are what STEM wants, so only
    // errors are logged unless IOX2_LOG_LEVEL says otherwise.
    set_log_level_from_env_or(LogLevel::Error);
    let uid = rustix::process::getuid().as_raw();
    // Per user: the file prefix (shared memory in /dev/shm) and the root directory (node and
    // service files), so another user's run neither shares nor blocks this one's.
    let mut prefix = std::env::var("STEM_IPC_PREFIX").unwrap_or_else(|_| format!("stem{uid}_"));
    // A host of a multi-host graph (issue 22) is a domain of its own: its prefix and root,
    // so no shared memory crosses between hosts run on one machine (the bridge relays).
    if let Some(d) = domain {
        check_domain(d)?;
        prefix.push_str(&format!("{d}_"));
    }
    let mut cfg = Config::global_config().clone();
    cfg.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| RuntimeError::name(format!("STEM_IPC_PREFIX `{prefix}`"), e))?;
    let sub = match domain {
        Some(d) => format!("iceoryx2/{d}"),
        None => "iceoryx2".to_string(),
    };
    let root = user_dir(&sub).map_err(RuntimeError::Failed)?;
    let text = format!("{}/", root.display());
    let path = Path::new(text.as_bytes())
        .map_err(|e| RuntimeError::ipc(format!("iceoryx2 root `{text}`"), e))?;
    cfg.global.set_root_path(&path);
    Ok(cfg)
}

/// The environment variable that names this process's iceoryx2 domain: the host of a
/// multi-host graph it belongs to (set by `stem launch` for every process of such a graph).
pub const DOMAIN_ENV: &str = "STEM_IPC_DOMAIN";

static DOMAIN: std::sync::OnceLock<String> = std::sync::OnceLock::new();

/// Puts this process in domain `name` (a host of a multi-host graph) for every later
/// [`config`]: the launcher's recorder joins the host of the physics this way. Set once;
/// it wins over [`DOMAIN_ENV`].
pub fn set_domain(name: &str) -> Result<()> {
    check_domain(name)?;
    if DOMAIN.get().is_some_and(|d| d != name) {
        return Err(RuntimeError::Input(format!(
            "domain `{name}`: this process is already in domain `{}`",
            DOMAIN.get().map_or("", |d| d.as_str())
        )));
    }
    let _ = DOMAIN.set(name.to_string());
    Ok(())
}

/// This process's domain ([`set_domain`], else [`DOMAIN_ENV`]); `None` for the one-host graph.
pub fn domain() -> Result<Option<String>> {
    if let Some(d) = DOMAIN.get() {
        return Ok(Some(d.clone()));
    }
    match std::env::var(DOMAIN_ENV) {
        Ok(d) if d.is_empty() => Ok(None),
        Ok(d) => {
            check_domain(&d)?;
            Ok(Some(d))
        }
        Err(_) => Ok(None),
    }
}

/// The domains (hosts) this user's STEM processes have made on this machine: the directories
/// beside the default domain's under the iceoryx2 root, sorted.
pub fn domains() -> Vec<String> {
    let Ok(root) = user_dir("iceoryx2") else {
        return Vec::new();
    };
    let mut out: Vec<String> = std::fs::read_dir(root)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| check_domain(n).is_ok())
        .collect();
    out.sort();
    out
}

fn check_domain(name: &str) -> Result<()> {
    if matches!(name, "nodes" | "services" | "events" | "tmp") {
        return Err(RuntimeError::Input(format!(
            "domain (host) `{name}`: the name of one of iceoryx2's own directories"
        )));
    }
    if name.is_empty()
        || name.len() > 32
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(RuntimeError::Input(format!(
            "domain (host) `{}`: expected 1 to 32 ASCII letters, digits, `-` or `_`",
            name.escape_debug()
        )));
    }
    Ok(())
}

/// iceoryx2's one world-writable file: the node-id counter in `/dev/shm`, which iceoryx2
/// creates `0666` so that every user may share it. Another user who wrote into it could block
/// every later run (`UnableToGenerateUniqueNodeId`). STEM's prefix is per user, so the counter
/// is this user's alone: it is refused when another user owns it, and made `0600` once it
/// exists.
fn secure_node_counter(cfg: &Config) -> Result<()> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let prefix = cfg.global.prefix.to_string();
    let uid = rustix::process::getuid().as_raw();
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return Ok(());
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(name.starts_with(&prefix) && name.ends_with("global_mgmt")) {
            continue;
        }
        let path = e.path();
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if meta.uid() != uid {
            return Err(RuntimeError::Failed(format!(
                "{} belongs to user {}, not to this user ({uid}): remove it, or set \
                 STEM_IPC_PREFIX to a prefix of your own",
                path.display(),
                meta.uid()
            )));
        }
        if meta.mode() & 0o077 != 0 {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).map_err(
                |e| RuntimeError::ipc(format!("cannot make {} private", path.display()), e),
            )?;
        }
    }
    Ok(())
}

/// A stage's connection to the graph: one iceoryx2 node, named after the role, and the run
/// prefix of every service name (`stem/<run>/<topic>`).
pub struct Bus {
    node: Node<Ipc>,
    run: String,
    role: String,
    guard: Rc<Guard>,
    /// The parent process when the bus was made (the launcher, for a graph's stage).
    parent: Option<rustix::process::Pid>,
}

/// The receive-side checks a process applies to every message before a stage sees it (issue
/// 17): the header's role is the topic's publisher role, the message is valid for the run's Nd
/// ([`Message::validate`]: counts, capacities, finite numbers), its tick is one the graph can
/// have made (at most one past the physics' clock), and it comes from the topic's one live
/// publisher (a second publisher of a topic whose first is alive is refused). A message that
/// fails is dropped, never acted on, logged once per topic and counted as a fault of the role it
/// claims ([`Bus::rejected_faults`]).
///
/// What this is not: authentication. Any process of the same user can open the run's shared
/// memory; these checks keep a malformed or forged message from steering the chain, not a
/// process that kills the stages.
struct Guard {
    /// The role of this process (named in the faults).
    receiver: String,
    /// The run's Nd, once [`Bus::expect`] named it.
    nd: Cell<Option<usize>>,
    /// The newest tick of the physics' clock seen.
    clock: Cell<Option<u64>>,
    /// The clock's subscriber, opened by [`Bus::expect`].
    clock_in: RefCell<Option<ClockIn>>,
    /// The iceoryx2 config (to tell a live publisher's node from a dead one).
    config: Config,
    /// Rejections per topic, claimed role and kind of check.
    rejected: RefCell<BTreeMap<(String, String, &'static str), Rejection>>,
}

/// The subscriber of the physics' clock, read only when a message's tick is beyond it.
struct ClockIn {
    subscriber: Subscriber<Ipc, TickMsg, ()>,
    pinned: Cell<Option<PublisherId>>,
    factory: PubSub<TickMsg>,
}

type PublisherId = iceoryx2::identifiers::UniquePublisherId;
type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;

/// The node of a publisher of a service, while the service lists it.
fn node_of<T: Message>(
    factory: &PubSub<T>,
    publisher: PublisherId,
) -> Option<iceoryx2::identifiers::UniqueNodeId> {
    let mut node = None;
    factory.dynamic_config().list_publishers(|d| {
        if d.publisher_id == publisher {
            node = Some(d.node_id);
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    node
}

/// Pins a topic to its first publisher: whether a sample of publisher `id` is taken. Another
/// publisher's sample is refused while the pinned one's node is alive; once it is dead (a
/// stage restarted after a crash), the new publisher is pinned.
fn admit(
    pinned: &Cell<Option<PublisherId>>,
    id: PublisherId,
    config: &Config,
    node_of: impl FnOnce(PublisherId) -> Option<iceoryx2::identifiers::UniqueNodeId>,
) -> bool {
    let Some(first) = pinned.get() else {
        pinned.set(Some(id));
        return true;
    };
    if first == id {
        return true;
    }
    let alive = node_of(first).is_some_and(|node| {
        use iceoryx2::node::NodeView;
        let mut alive = false;
        let _ = Node::<Ipc>::list(config, |state| {
            if let NodeState::Alive(v) = &state
                && *v.id() == node
            {
                alive = true;
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        alive
    });
    if !alive {
        pinned.set(Some(id));
    }
    !alive
}

/// The messages one topic rejected for one claimed role and one kind of check.
struct Rejection {
    count: u64,
    reason: String,
    first: u64,
    last: u64,
}

/// Why a message was dropped: the kind of check (`role`, `content`, `tick`, `publisher`) and
/// the first such message's reason in words.
type Refusal = (&'static str, String);

impl Guard {
    /// The physics' clock, read again from its topic when `tick` is beyond what was seen.
    /// A clock sample is taken only from the physics (its role, its one live publisher).
    fn clock_for(&self, tick: u64) -> Option<u64> {
        if self.clock.get().is_some_and(|c| tick <= c + 1) {
            return self.clock.get();
        }
        if let Ok(clock_in) = self.clock_in.try_borrow()
            && let Some(c) = clock_in.as_ref()
        {
            while let Ok(Some(sample)) = c.subscriber.receive() {
                let h = sample.payload().header;
                let id = sample.header().publisher_id();
                let role = h.role();
                if role != "physics" {
                    let why = format!("its role is `{role}`, the clock's is `physics`");
                    self.reject(topic::TICK, &h, ("role", why));
                } else if admit(&c.pinned, id, &self.config, |p| node_of(&c.factory, p)) {
                    self.advance(h.tick);
                } else {
                    let why = "a second publisher of the physics' clock".into();
                    self.reject(topic::TICK, &h, ("publisher", why));
                }
            }
        }
        self.clock.get()
    }

    /// The physics' clock has reached tick `t` (a state or a clock sample of it).
    fn advance(&self, t: u64) {
        self.clock
            .set(Some(self.clock.get().map_or(t, |c| c.max(t))));
    }

    fn reject(&self, topic: &str, h: &Header, (kind, reason): Refusal) {
        let at = self.clock.get().unwrap_or(0);
        let mut map = self.rejected.borrow_mut();
        let claimed = h.role();
        let key = (topic.to_string(), claimed.clone(), kind);
        let r = map.entry(key).or_insert_with(|| {
            eprintln!(
                "{}: dropped a message on `{topic}` (claimed by `{claimed}`, tick {}): {reason}; \
                 not acted on, counted as a fault",
                self.receiver, h.tick
            );
            Rejection {
                count: 0,
                reason,
                first: at,
                last: at,
            }
        });
        r.count += 1;
        r.last = at;
    }
}

impl Bus {
    /// Joins run `run` as `role`; stale resources of dead processes are removed first.
    pub fn new(run: &str, role: &str) -> Result<Self> {
        if run.is_empty() || run.contains(['/', ' ']) {
            return Err(RuntimeError::Input(format!(
                "run name `{run}`: expected a non-empty name without `/` or spaces"
            )));
        }
        let cfg = config()?;
        secure_node_counter(&cfg)?;
        // The node is named `<run>:<role>`, so a stage can tell which role of its run died.
        let full = format!("{run}:{role}");
        let name =
            NodeName::new(&full).map_err(|e| RuntimeError::name(format!("role `{role}`"), e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(|e| RuntimeError::ipc(format!("{role}: creating the iceoryx2 node"), e))?;
        secure_node_counter(&cfg)?;
        // What dead processes of other runs left (a run killed with SIGKILL). The dead
        // processes of this run are left to the physics, which records each as a fault.
        reap(&node, |r| !r.starts_with(&format!("{run}:")));
        Ok(Self {
            parent: rustix::process::getppid(),
            node,
            run: run.into(),
            role: role.into(),
            guard: Rc::new(Guard {
                receiver: role.into(),
                nd: Cell::new(None),
                clock: Cell::new(None),
                clock_in: RefCell::new(None),
                config: cfg.clone(),
                rejected: RefCell::new(BTreeMap::new()),
            }),
        })
    }

    /// Names the run's Nd and opens the physics' clock: from now on every message received is
    /// checked against both as well as its role and publisher ([`Guard`]). Call it once the
    /// scenario is read, before the first receive.
    pub fn expect(&self, nd: usize) -> Result<()> {
        self.guard.nd.set(Some(nd));
        let factory = self.pubsub::<TickMsg>(topic::TICK)?;
        let subscriber = factory.subscriber_builder().create().map_err(|e| {
            RuntimeError::ipc(format!("{}: subscriber of `{}`", self.role, topic::TICK), e)
        })?;
        *self.guard.clock_in.borrow_mut() = Some(ClockIn {
            subscriber,
            pinned: Cell::new(None),
            factory,
        });
        Ok(())
    }

    /// Publishes this stage's end-of-run report `v` (a JSON object) on `out`, with the messages
    /// it refused under `rejected` ([`Bus::rejected_faults`]; the recorder merges them into the
    /// run's faults).
    pub fn report(
        &self,
        out: &Out<stem_msgs::ReportMsg>,
        tick: u64,
        mut v: serde_json::Value,
    ) -> Result<()> {
        if let Some(o) = v.as_object_mut() {
            let rejected = serde_json::to_value(self.rejected_faults())
                .map_err(|e| RuntimeError::ipc(format!("{}: report", self.role), e))?;
            o.insert("rejected".into(), rejected);
        }
        out.publish_report(tick, &v.to_string())
    }

    /// The messages this process dropped, one fault per topic, named after the role each
    /// claimed; the cause says how many, why, and which stage refused them.
    pub fn rejected_faults(&self) -> Vec<FaultRecord> {
        self.guard
            .rejected
            .borrow()
            .iter()
            .map(|((topic, claimed, _), r)| FaultRecord {
                role: if claimed.is_empty() {
                    "?".into()
                } else {
                    claimed.clone()
                },
                detected_tick: r.first,
                recovered_tick: Some(r.last),
                held_ticks: 0,
                cause: format!("on `{topic}` ({})", r.reason),
                dropped: r.count,
                dropped_by: vec![self.guard.receiver.clone()],
            })
            .collect()
    }

    /// The role of this stage.
    pub fn role(&self) -> &str {
        &self.role
    }

    /// The run name.
    pub fn run(&self) -> &str {
        &self.run
    }

    /// The iceoryx2 node.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// The full service name of a topic.
    pub fn service_name(&self, topic: &str) -> Result<ServiceName> {
        let s = format!("stem/{}/{}", self.run, topic);
        ServiceName::new(&s).map_err(|e| RuntimeError::name(format!("service name `{s}`"), e))
    }

    fn pubsub<T: Message>(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>> {
        let q = topic::qos(topic);
        self.node
            .service_builder(&self.service_name(topic)?)
            .publish_subscribe::<T>()
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .max_nodes(topic::MAX_NODES)
            .subscriber_max_buffer_size(q.buffer)
            .subscriber_max_borrowed_samples(topic::BORROWED_SAMPLES)
            .history_size(q.history)
            // Keep-last for the control loop's topics: a publisher never waits on a slow or
            // stopped subscriber (the oldest sample in its buffer is overwritten, the stage gets
            // the newest and counts the ticks it skipped), so the scheduler's watchdog and
            // deadlines keep running. The recorder's topics (physics, report) stay lossless.
            .enable_safe_overflow(q.safe_overflow)
            .open_or_create()
            .map_err(|e| RuntimeError::ipc(format!("{}: opening topic `{topic}`", self.role), e))
    }

    fn event(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>> {
        self.node
            .service_builder(&self.service_name(topic)?)
            .event()
            .max_listeners(topic::MAX_LISTENERS)
            // Every stage notifies `report` once at the end: 17 LiDARs and five more roles at
            // Nd = 16 (as the publishers of `pubsub`).
            .max_notifiers(topic::qos(topic).max_notifiers)
            .max_nodes(topic::MAX_NODES)
            .open_or_create()
            .map_err(|e| RuntimeError::ipc(format!("{}: opening event `{topic}`", self.role), e))
    }

    /// The iceoryx2 publisher of `topic` (the graph's settings) and its notifier.
    fn publisher_ports<T: Message>(
        &self,
        topic: &str,
    ) -> Result<(Publisher<Ipc, T, ()>, Notifier<Ipc>)> {
        let publisher = self
            .pubsub::<T>(topic)?
            .publisher_builder()
            .max_loaned_samples(topic::LOANED_SAMPLES)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .create()
            .map_err(|e| RuntimeError::ipc(format!("{}: publisher of `{topic}`", self.role), e))?;
        Ok((publisher, self.notifier(topic)?))
    }

    /// The notifier of event `topic`.
    fn notifier(&self, topic: &str) -> Result<Notifier<Ipc>> {
        self.event(topic)?
            .notifier_builder()
            .create()
            .map_err(|e| RuntimeError::ipc(format!("{}: notifier of `{topic}`", self.role), e))
    }

    /// The listener of event `topic`.
    fn listener(&self, topic: &str) -> Result<Listener<Ipc>> {
        self.event(topic)?
            .listener_builder()
            .create()
            .map_err(|e| RuntimeError::ipc(format!("{}: listener of `{topic}`", self.role), e))
    }

    /// The iceoryx2 subscriber of `topic` and its listener.
    fn subscriber_ports<T: Message>(
        &self,
        topic: &str,
    ) -> Result<(Subscriber<Ipc, T, ()>, Listener<Ipc>)> {
        let subscriber = self
            .pubsub::<T>(topic)?
            .subscriber_builder()
            .create()
            .map_err(|e| RuntimeError::ipc(format!("{}: subscriber of `{topic}`", self.role), e))?;
        Ok((subscriber, self.listener(topic)?))
    }

    /// A publisher of `topic` with its notifier.
    pub fn publisher<T: Message>(&self, topic: &str) -> Result<Out<T>> {
        let (publisher, notifier) = self.publisher_ports::<T>(topic)?;
        Ok(Out {
            publisher,
            notifier,
            role: self.role.clone(),
            topic: topic.into(),
        })
    }

    /// A subscriber of `topic` with its listener.
    pub fn subscriber<T: Message>(&self, topic: &str) -> Result<In<T>> {
        let (subscriber, listener) = self.subscriber_ports::<T>(topic)?;
        Ok(In {
            subscriber,
            listener,
            topic: topic.into(),
            publisher_role: publisher_role(topic).map(|r| {
                let bytes = Header::new(0, 0.0, &r).role;
                (r, bytes)
            }),
            pinned: Cell::new(None),
            factory: self.pubsub::<T>(topic)?,
            guard: Rc::clone(&self.guard),
        })
    }

    /// Publishers and subscribers now connected to `topic`, opened with payload type `T`: an
    /// error names the topic when the service exists with another payload type.
    pub fn topic_counts<T: Message>(&self, topic: &str) -> Result<(usize, usize)> {
        let f = self.pubsub::<T>(topic)?;
        let d = f.dynamic_config();
        Ok((d.number_of_publishers(), d.number_of_subscribers()))
    }

    /// Servers of the planner's request-response service.
    pub fn plan_servers(&self) -> Result<usize> {
        Ok(self.plan_service()?.dynamic_config().number_of_servers())
    }

    fn plan_service(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::request_response::PortFactory<
            Ipc,
            PlanRequestMsg,
            (),
            PlanResponseMsg,
            (),
        >,
    > {
        self.node
            .service_builder(&self.service_name(topic::PLAN)?)
            .request_response::<PlanRequestMsg, PlanResponseMsg>()
            .max_clients(4)
            .max_servers(2)
            .max_nodes(64)
            .open_or_create()
            .map_err(|e| {
                RuntimeError::ipc(format!("{}: opening the planner service", self.role), e)
            })
    }

    /// The supervisor's side of the planner service.
    pub fn plan_client(&self) -> Result<PlanClient> {
        let client = self
            .plan_service()?
            .client_builder()
            .create()
            .map_err(|e| RuntimeError::ipc(format!("{}: plan client", self.role), e))?;
        Ok(PlanClient {
            client,
            notify_request: self.notifier("plan/request")?,
            response: self.listener("plan/response")?,
            next_id: 1,
            lost_announced: false,
            outstanding: None,
        })
    }

    /// The planner's side of the planner service.
    pub fn plan_server(&self) -> Result<PlanServer> {
        let server = self
            .plan_service()?
            .server_builder()
            .create()
            .map_err(|e| RuntimeError::ipc(format!("{}: plan server", self.role), e))?;
        Ok(PlanServer {
            server,
            request: self.listener("plan/request")?,
            notify_response: self.notifier("plan/response")?,
        })
    }

    /// The roles of this run whose process died without cleaning up (iceoryx2 finds dead
    /// nodes only when asked: this asks). Their stale ports and services are removed.
    pub fn reap_dead(&self) -> Vec<String> {
        let prefix = format!("{}:", self.run);
        reap(&self.node, |n| n.starts_with(&prefix))
            .into_iter()
            .filter_map(|n| n.strip_prefix(&prefix).map(String::from))
            .collect()
    }

    /// Whether SIGTERM or SIGINT asked this process to stop.
    pub fn termination_requested(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }
}

/// One iceoryx2 node of this user's STEM universe, as [`nodes`] lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// The run the node belongs to (its name before `:`; empty when the name has none).
    pub run: String,
    /// The role (the name after `:`).
    pub role: String,
    /// The process id, when the node's details are readable.
    pub pid: Option<i32>,
    /// The executable's file name, when readable.
    pub executable: String,
    /// `alive`, `dead` (its process died without cleaning up), `inaccessible` or `undefined`.
    pub state: &'static str,
    /// Its domain: the host of a multi-host graph (empty for the one-host graph's).
    pub host: String,
}

/// Every node under this user's prefix and root ([`config`]), sorted by run, role and pid:
/// what `stem ps` shows. Nothing is changed (dead nodes are listed, not removed).
pub fn nodes() -> Result<Vec<NodeInfo>> {
    nodes_in(domain()?.as_deref())
}

/// [`nodes`] of domain `domain`.
pub fn nodes_in(domain: Option<&str>) -> Result<Vec<NodeInfo>> {
    use iceoryx2::node::NodeView;
    let cfg = config_in(domain)?;
    let host = domain.unwrap_or("").to_string();
    let mut out = Vec::new();
    let view = |v: &dyn NodeView, state| {
        let (name, pid, exe) = v.details().as_ref().map_or_else(
            || (String::new(), None, String::new()),
            |d| {
                (
                    d.name().as_str().to_string(),
                    Some(d.process_id().value()),
                    d.executable().to_string(),
                )
            },
        );
        let (run, role) = name
            .split_once(':')
            .map_or((String::new(), name.clone()), |(a, b)| (a.into(), b.into()));
        NodeInfo {
            run,
            role,
            pid,
            executable: exe,
            state,
            host: host.clone(),
        }
    };
    Node::<Ipc>::list(&cfg, |state| {
        out.push(match &state {
            NodeState::Alive(v) => view(v, "alive"),
            NodeState::Dead(v) => view(v, "dead"),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => NodeInfo {
                run: String::new(),
                role: String::new(),
                pid: None,
                executable: String::new(),
                state: if matches!(state, NodeState::Inaccessible(_)) {
                    "inaccessible"
                } else {
                    "undefined"
                },
                host: host.clone(),
            },
        });
        CallbackProgression::Continue
    })
    .map_err(|e| RuntimeError::ipc("listing the nodes", e))?;
    out.sort_by(|a, b| (&a.run, &a.role, a.pid).cmp(&(&b.run, &b.role, b.pid)));
    Ok(out)
}

/// Removes what the dead nodes of this user's universe left (`stem ps --clean`); returns how
/// many were cleaned.
pub fn clean_dead_nodes() -> Result<usize> {
    clean_dead_nodes_in(domain()?.as_deref())
}

/// [`clean_dead_nodes`] of domain `domain`.
pub fn clean_dead_nodes_in(domain: Option<&str>) -> Result<usize> {
    let cfg = config_in(domain)?;
    let name = NodeName::new("stem:clean").map_err(|e| RuntimeError::ipc("node name", e))?;
    let node = NodeBuilder::new()
        .name(&name)
        .config(&cfg)
        .create::<Ipc>()
        .map_err(|e| RuntimeError::ipc("creating the cleaning node", e))?;
    Ok(node.try_cleanup_dead_nodes().cleanups as usize)
}

/// Removes the resources of every dead node whose name `select` accepts; returns their names.
fn reap(node: &Node<Ipc>, select: impl Fn(&str) -> bool) -> Vec<String> {
    use iceoryx2::node::NodeView;
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(node.config(), |state| {
        if let NodeState::Dead(view) = state {
            let name = view
                .details()
                .as_ref()
                .map(|d| d.name().as_str().to_string())
                .unwrap_or_default();
            if select(&name) {
                dead.push(name);
                let _ = view.try_remove_stale_resources();
            }
        }
        CallbackProgression::Continue
    });
    dead
}

impl Drop for Bus {
    /// On the way out, removes what dead processes left (a launcher killed with SIGKILL, whose
    /// stages are stopping because of it, leaves its node behind).
    fn drop(&mut self) {
        let first = self.node.try_cleanup_dead_nodes();
        // The kernel's parent-death signal comes when the launcher's main thread ends, which
        // can be well before its other threads have let go of its node: its recording thread
        // runs in the idle class, and on a busy machine it takes seconds to be scheduled and
        // die. Until then the node is not dead, and this process still has the launcher as
        // its parent (children pass to a live thread of the same process). So when the
        // launcher's main thread has ended, look again until its last thread has ended (then
        // once more), for at most 30 s.
        let Some(parent) = self.parent.map(|p| p.as_raw_nonzero().get()) else {
            return;
        };
        if first.cleanups == 0 && parent_state(parent) != Parent::Running {
            let started = std::time::Instant::now();
            while started.elapsed() < Duration::from_secs(30) {
                let gone = parent_state(parent) == Parent::Gone;
                std::thread::sleep(Duration::from_millis(50));
                if self.node.try_cleanup_dead_nodes().cleanups > 0 || gone {
                    break;
                }
            }
        }
    }
}

/// Where the launcher process is on its way out.
#[derive(Debug, PartialEq, Eq)]
enum Parent {
    /// Its main thread runs.
    Running,
    /// Its main thread has ended, other threads have not.
    Dying,
    /// Every thread has ended (it is a lone zombie, or gone).
    Gone,
}

/// The state of process `pid` from `/proc/PID/stat` and the count of `/proc/PID/task`.
fn parent_state(pid: i32) -> Parent {
    let Ok(stat) = procfs::process::Process::new(pid).and_then(|p| p.stat().map(|s| (p, s))) else {
        return Parent::Gone;
    };
    let (process, stat) = stat;
    if !matches!(stat.state, 'Z' | 'X') {
        return Parent::Running;
    }
    let threads = process.tasks().map_or(0, |t| t.count());
    if threads <= 1 {
        Parent::Gone
    } else {
        Parent::Dying
    }
}

/// The sending side of a topic.
pub struct Out<T: Message> {
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    role: String,
    topic: String,
}

impl<T: Message> Out<T> {
    /// Loans a sample in shared memory, lets `fill` write the payload in place, stamps the
    /// header (tick, time, role, compute time, publish stamp), sends it and wakes the
    /// subscribers.
    pub fn publish(
        &self,
        tick: u64,
        t: f64,
        compute_ns: u64,
        fill: impl FnOnce(&mut T) -> std::result::Result<(), stem_msgs::MsgError>,
    ) -> Result<()> {
        let mut sample = self.publisher.loan().map_err(|e| {
            RuntimeError::ipc(format!("{}: loan on `{}`", self.role, self.topic), e)
        })?;
        fill(sample.payload_mut())
            .map_err(|e| RuntimeError::Input(format!("{}: {e}", self.role)))?;
        let h: &mut Header = sample.payload_mut().header_mut();
        *h = Header::new(tick, t, &self.role);
        h.compute_ns = compute_ns;
        h.stamp_ns = now_ns();
        sample.send().map_err(|e| {
            RuntimeError::ipc(format!("{}: send on `{}`", self.role, self.topic), e)
        })?;
        self.notifier.notify().map_err(|e| {
            RuntimeError::ipc(format!("{}: notify on `{}`", self.role, self.topic), e)
        })?;
        Ok(())
    }
}

impl Out<stem_msgs::ReportMsg> {
    /// Publishes an end-of-run report: one message, or its parts in order when the text is
    /// longer than one message holds ([`stem_msgs::report_parts`]; the recorder joins them).
    pub fn publish_report(&self, tick: u64, json: &str) -> Result<()> {
        for part in stem_msgs::report_parts(json) {
            self.publish(tick, 0.0, 0, |m| m.set(&part))?;
        }
        Ok(())
    }
}

/// The role that publishes `topic` (`None` for the reports, which every stage sends).
fn publisher_role(t: &str) -> Option<String> {
    match t {
        topic::STATE | topic::TICK | topic::PHYSICS => Some("physics".into()),
        topic::POLYTOPES => Some("freespace".into()),
        topic::DIRECTIVE => Some("supervisor".into()),
        topic::REFERENCE => Some("mpc".into()),
        _ => t
            .strip_prefix("scan/")
            .and_then(|s| s.parse().ok())
            .map(topic::lidar_role),
    }
}

/// The receiving side of a topic.
pub struct In<T: Message> {
    subscriber: Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    topic: String,
    /// The role every message must claim, and its header bytes (compared without a copy).
    publisher_role: Option<(String, [u8; 16])>,
    /// The publisher this topic's messages come from while it lives.
    pinned: Cell<Option<PublisherId>>,
    factory: PubSub<T>,
    guard: Rc<Guard>,
}

impl<T: Message> In<T> {
    /// The listener to attach to a [`WaitSet`].
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// The topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Hands every waiting sample that passes the receive-side checks ([`Guard`]) to `f` (read
    /// in place in shared memory) with its receive time, oldest first, and clears the
    /// wake-ups. Returns how many were handed on.
    pub fn drain(&self, mut f: impl FnMut(&T, u64)) -> Result<usize> {
        let _ = self.listener.try_wait(|_| {});
        let mut n = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    let t = now_ns();
                    let m = sample.payload();
                    match self.check(m, sample.header().publisher_id()) {
                        Ok(()) => {
                            f(m, t);
                            n += 1;
                        }
                        Err(reason) => self.guard.reject(&self.topic, m.header(), reason),
                    }
                }
                Ok(None) => return Ok(n),
                Err(e) => return Err(RuntimeError::ipc(format!("receive on `{}`", self.topic), e)),
            }
        }
    }
}

impl<T: Message> In<T> {
    /// The receive-side checks of one message ([`Guard`]); the reason it is refused.
    fn check(&self, m: &T, id: PublisherId) -> std::result::Result<(), Refusal> {
        let h = m.header();
        if let Some((want, bytes)) = &self.publisher_role
            && h.role != *bytes
        {
            let got = h.role();
            let why = format!("its role is `{got}`, the topic's publisher is `{want}`");
            return Err(("role", why));
        }
        if let Some(nd) = self.guard.nd.get() {
            m.validate(nd).map_err(|why| ("content", why))?;
        }
        let clocked = !matches!(
            self.topic.as_str(),
            topic::TICK | topic::STATE | topic::PHYSICS | topic::REPORT
        );
        if clocked
            && let Some(c) = self.guard.clock_for(h.tick)
            && h.tick > c + 1
        {
            let why = format!("tick {} is ahead of the physics' clock ({c})", h.tick);
            return Err(("tick", why));
        }
        if self.publisher_role.is_some() {
            self.admit(id).map_err(|why| ("publisher", why))?;
        }
        if self.topic == topic::STATE {
            self.guard.advance(h.tick);
        }
        Ok(())
    }

    /// [`admit`] on this topic.
    fn admit(&self, id: PublisherId) -> std::result::Result<(), String> {
        if admit(&self.pinned, id, &self.guard.config, |p| {
            node_of(&self.factory, p)
        }) {
            Ok(())
        } else {
            Err("a second publisher on the topic while its first is alive".into())
        }
    }
}

/// What ended a wait.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wake {
    /// An attached listener fired or the timeout passed: look at the inputs.
    Ready,
    /// SIGTERM or SIGINT: stop.
    Stop,
}

/// The wait set of a stage ([`waitset`], [`wait`]).
pub type Waiter = WaitSet<Ipc>;

/// A wait set that reports SIGTERM and SIGINT.
pub fn waitset() -> Result<WaitSet<Ipc>> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|e| RuntimeError::ipc("creating a wait set", e))
}

/// Waits until an attached listener fires or `timeout` passes (no busy loop).
pub fn wait(ws: &WaitSet<Ipc>, timeout: Duration) -> Result<Wake> {
    match ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout) {
        Ok(WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt) => Ok(Wake::Stop),
        Ok(_) => Ok(Wake::Ready),
        Err(e) => Err(RuntimeError::ipc("waiting", e)),
    }
}

/// The supervisor's planner client.
pub struct PlanClient {
    client: iceoryx2::port::client::Client<Ipc, PlanRequestMsg, (), PlanResponseMsg, ()>,
    notify_request: Notifier<Ipc>,
    response: Listener<Ipc>,
    next_id: u64,
    /// Whether the loss of a request to a vanished planner was told (once per loss).
    lost_announced: bool,
    /// The request [`PlanClient::poll`] waits for.
    outstanding: Option<Outstanding>,
}

/// A request sent by [`PlanClient::poll`] and not answered yet.
struct Outstanding {
    query: stem_core::supervisor::PlanRequest,
    id: u64,
    pending: PendingPlan,
    sent: std::time::Instant,
}

/// A plan request awaiting its response.
type PendingPlan =
    iceoryx2::pending_response::PendingResponse<Ipc, PlanRequestMsg, (), PlanResponseMsg, ()>;

impl PlanClient {
    /// Sends `query` as a new request (numbered, stamped, the planner notified).
    fn send(
        &mut self,
        tick: u64,
        query: &stem_core::supervisor::PlanRequest,
    ) -> Result<(u64, PendingPlan)> {
        let id = self.next_id;
        self.next_id += 1;
        let mut req = self
            .client
            .loan()
            .map_err(|e| RuntimeError::ipc("plan request", e))?;
        req.payload_mut()
            .set(query)
            .map_err(|e| RuntimeError::Input(e.to_string()))?;
        req.payload_mut().id = id;
        let mut h = Header::new(tick, 0.0, "supervisor");
        h.stamp_ns = now_ns();
        req.payload_mut().header = h;
        let pending = req
            .send()
            .map_err(|e| RuntimeError::ipc("plan request send", e))?;
        self.notify_request
            .notify()
            .map_err(|e| RuntimeError::ipc("plan request notify", e))?;
        Ok((id, pending))
    }

    /// Asks without waiting for good (the process graph in real time): the answer to `query`
    /// if it is in within `wait`, else `None`, the request staying out; asked again with the
    /// same query, it goes on waiting for that request (sent again after `resend`, or at once
    /// when no planner holds it any more). A different query replaces the one outstanding.
    pub fn poll(
        &mut self,
        tick: u64,
        query: &stem_core::supervisor::PlanRequest,
        wait: Duration,
        resend: Duration,
    ) -> Result<Option<stem_core::supervisor::PlanResponse>> {
        let start = std::time::Instant::now();
        let keep = self.outstanding.as_ref().is_some_and(|o| {
            o.query == *query && o.sent.elapsed() < resend && o.pending.is_connected()
        });
        if !keep {
            let (id, pending) = self.send(tick, query)?;
            self.outstanding = Some(Outstanding {
                query: query.clone(),
                id,
                pending,
                sent: std::time::Instant::now(),
            });
        }
        loop {
            if let Some(o) = &self.outstanding {
                while let Some(r) = o
                    .pending
                    .receive()
                    .map_err(|e| RuntimeError::ipc("plan response", e))?
                {
                    if r.payload().id == o.id {
                        let answer = r.payload().response();
                        self.outstanding = None;
                        return Ok(Some(answer));
                    }
                }
            }
            let left = wait.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Ok(None);
            }
            let _ = self
                .response
                .timed_wait(|_| {}, left.min(Duration::from_millis(5)));
        }
    }

    /// Sends a query and waits for its answer. `alive()` is asked every `poll` while waiting;
    /// when it says no, the wait ends with `None`. A query unanswered for `resend` is sent
    /// again (a planner that died with it is restarted by the launcher without it).
    pub fn ask(
        &mut self,
        tick: u64,
        query: &stem_core::supervisor::PlanRequest,
        poll: Duration,
        resend: Duration,
        alive: &mut dyn FnMut() -> bool,
    ) -> Result<Option<stem_core::supervisor::PlanResponse>> {
        loop {
            let (id, pending) = self.send(tick, query)?;
            let sent = std::time::Instant::now();
            let mut lost = false;
            while sent.elapsed() < resend {
                while let Some(r) = pending
                    .receive()
                    .map_err(|e| RuntimeError::ipc("plan response", e))?
                {
                    if r.payload().id == id {
                        self.lost_announced = false;
                        return Ok(Some(r.payload().response()));
                    }
                }
                // No server holds the request any more (the planner died with it, or none
                // was up): ask again at once, so that a restarted planner gets it (issue 17:
                // the 5 s resend after a restart once cost a mission).
                if !pending.is_connected() {
                    while let Some(r) = pending
                        .receive()
                        .map_err(|e| RuntimeError::ipc("plan response", e))?
                    {
                        if r.payload().id == id {
                            self.lost_announced = false;
                            return Ok(Some(r.payload().response()));
                        }
                    }
                    lost = true;
                }
                let _ = self.response.timed_wait(|_| {}, poll);
                if !alive() {
                    return Ok(None);
                }
                if lost {
                    break;
                }
            }
            if lost {
                if !self.lost_announced {
                    eprintln!(
                        "supervisor: no planner holds the request; asking again as soon as one is up"
                    );
                }
                self.lost_announced = true;
            } else {
                eprintln!("supervisor: no answer from the planner in {resend:?}; asking again");
            }
        }
    }
}

/// The planner's server.
pub struct PlanServer {
    server: iceoryx2::port::server::Server<Ipc, PlanRequestMsg, (), PlanResponseMsg, ()>,
    request: Listener<Ipc>,
    notify_response: Notifier<Ipc>,
}

impl PlanServer {
    /// The listener that fires on a request.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.request
    }

    /// Answers every waiting request with `solve` (given the tick of the request). Returns
    /// how many were answered.
    pub fn serve(
        &self,
        solve: &mut dyn FnMut(
            u64,
            &stem_core::supervisor::PlanRequest,
        ) -> stem_core::supervisor::PlanResponse,
    ) -> Result<usize> {
        let mut failed = None;
        let n = self.serve_raw(&mut |req| {
            let t0 = now_ns();
            let tick = req.header.tick;
            let answer = solve(tick, &req.request());
            let mut resp = PlanResponseMsg::default();
            if let Err(e) = resp.set(&answer) {
                failed = Some(e.to_string());
                return None;
            }
            let mut h = Header::new(tick, 0.0, "planner");
            h.compute_ns = now_ns().saturating_sub(t0);
            h.stamp_ns = now_ns();
            resp.header = h;
            Some(resp)
        })?;
        failed.map_or(Ok(n), |e| Err(RuntimeError::Input(e)))
    }

    /// Answers every waiting request with `answer`, which gets the request as sent and
    /// returns the response to send as it is (its id set to the request's), or `None` to
    /// leave the request unanswered (the client asks again). The bridge's side of a planner
    /// on another host. Returns how many were answered.
    pub fn serve_raw(
        &self,
        answer: &mut dyn FnMut(&PlanRequestMsg) -> Option<PlanResponseMsg>,
    ) -> Result<usize> {
        let _ = self.request.try_wait(|_| {});
        let mut n = 0;
        while let Some(active) = self
            .server
            .receive()
            .map_err(|e| RuntimeError::ipc("plan server receive", e))?
        {
            let Some(mut r) = answer(active.payload()) else {
                continue;
            };
            r.id = active.payload().id;
            active
                .send_copy(r)
                .map_err(|e| RuntimeError::ipc("plan response send", e))?;
            self.notify_response
                .notify()
                .map_err(|e| RuntimeError::ipc("plan response notify", e))?;
            n += 1;
        }
        Ok(n)
    }
}

/// The end of a stage's run: publishes its report `v` on `out` ([`Bus::report`]) and waits for
/// the recorder to take it ([`linger`]).
pub fn finish(
    bus: &Bus,
    out: &Out<stem_msgs::ReportMsg>,
    tick: u64,
    v: serde_json::Value,
) -> Result<()> {
    bus.report(out, tick, v)?;
    linger(bus, topic::REPORT);
    Ok(())
}

/// After a stage's last message: waits (at most 5 s) until `topic` has no subscriber left,
/// i.e. the recorder has taken what it needs and left, so the last samples are not torn down
/// with this process before they are read.
pub fn linger(bus: &Bus, topic: &str) {
    let until = std::time::Instant::now() + Duration::from_secs(5);
    while std::time::Instant::now() < until
        && bus
            .topic_counts::<stem_msgs::ReportMsg>(topic)
            .is_ok_and(|(_, s)| s > 0)
    {
        if bus.termination_requested() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// An exclusive claim on a run name, held for the life of the value. Two `stem launch --run
/// dup` at once used to share every topic and mix their data (issue 17); the second one is now
/// refused. The claim is an advisory lock (`flock`) on `stem-<uid>/runs/<run>.lock` under the
/// temporary directory, in a directory only this user can enter: the kernel releases it when the
/// process ends, however it ends, so a crashed run never blocks its name.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
    /// The lock file.
    pub path: PathBuf,
}

/// The directory of this user's run locks, created `0700`; an error when it exists and
/// belongs to another user (then it is not ours to trust).
fn run_lock_dir() -> std::result::Result<PathBuf, String> {
    user_dir("runs")
}

/// `$TMPDIR/stem-<uid>/<sub>`, created `0700` and refused when it or its parent belongs to
/// another user: the run claims and iceoryx2's files live there.
fn user_dir(sub: &str) -> std::result::Result<PathBuf, String> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    let uid = rustix::process::getuid().as_raw();
    let user_dir = std::env::temp_dir().join(format!("stem-{uid}"));
    let dir = user_dir.join(sub);
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(&dir)
        .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    for d in [&user_dir, &dir] {
        let meta = std::fs::symlink_metadata(d).map_err(|e| format!("{}: {e}", d.display()))?;
        if meta.uid() != uid || !meta.is_dir() {
            return Err(format!(
                "{} belongs to user {}, not to this user ({uid}), or is not a directory: \
                 remove it or set TMPDIR",
                d.display(),
                meta.uid()
            ));
        }
    }
    Ok(dir)
}

/// Environment variable `stem launch` sets for its children to the run name whose claim it
/// holds ([`lock_run`]); physics claims the name itself when it is not set to its run.
pub const RUN_LOCK_ENV: &str = "STEM_RUN_CLAIMED";

/// Claims run name `run` ([`RunLock`]).
///
/// # Errors
///
/// When a live process holds the name (the message says which file and what to do), or the
/// lock directory cannot be made or is another user's.
pub fn lock_run(run: &str) -> std::result::Result<RunLock, String> {
    use std::io::Write;
    // Any character that is not safe in a file name becomes `_` (two names that differ only
    // there then share a claim: refused rather than mixed).
    let file_name: String = run
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    let path = run_lock_dir()?.join(format!("{file_name}.lock"));
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| format!("cannot open {}: {e}", path.display()))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            return Err(format!(
                "run `{run}` is in use by a live process{} ({}); give another --run",
                holder
                    .trim()
                    .parse::<u32>()
                    .map_or_else(|_| String::new(), |pid| format!(" (pid {pid})")),
                path.display()
            ));
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(format!("cannot lock {}: {e}", path.display()));
        }
    }
    let _ = file.set_len(0);
    let _ = write!(file, "{}", std::process::id());
    Ok(RunLock { _file: file, path })
}

/// Asks the kernel to send SIGTERM to this process when its parent dies, so the stages of a
/// launcher that was killed do not linger.
pub fn exit_with_parent() {
    let _ = rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM));
}

/// A service's `main`: ends with the parent process ([`exit_with_parent`]), parses the flags
/// `C`, runs `run` and returns its exit code, an error printed as `<role>: error: ...`
/// (`role` named from the flags).
pub fn service<C: clap::Parser, R: AsRef<str>>(
    role: impl FnOnce(&C) -> R,
    run: impl FnOnce(&C) -> Result<()>,
) -> std::process::ExitCode {
    exit_with_parent();
    let cli = C::parse();
    let role = role(&cli);
    main_of(role.as_ref(), || run(&cli))
}

/// Runs a service's main: prints an error and returns its exit code.
pub fn main_of(role: &str, f: impl FnOnce() -> Result<()>) -> std::process::ExitCode {
    match f() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{role}: error: {e}");
            std::process::ExitCode::from(e.exit_code())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The scheduling policy of the calling thread (field 41 of `/proc/thread-self/stat`).
    #[cfg(target_os = "linux")]
    fn policy() -> u32 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").expect("stat");
        let after = &stat[stat.rfind(')').expect("comm") + 2..];
        after
            .split(' ')
            .nth(38)
            .expect("policy")
            .parse()
            .expect("a number")
    }

    /// `set_class(Batch)` puts the thread in `SCHED_BATCH` (3) and the threads it starts later
    /// inherit it; the other threads stay as they were; `Normal` puts it back (0).
    #[cfg(target_os = "linux")]
    #[test]
    fn the_batch_class_holds_for_the_thread_and_its_children() {
        let before = policy();
        let (mine, child) = std::thread::spawn(|| {
            assert!(
                set_class(SchedClass::Batch),
                "the kernel refused SCHED_BATCH"
            );
            let child = std::thread::spawn(policy).join().expect("child");
            let batched = policy();
            assert!(set_class(SchedClass::Normal));
            assert_eq!(policy(), 0);
            (batched, child)
        })
        .join()
        .expect("thread");
        assert_eq!((mine, child), (3, 3));
        assert_eq!(policy(), before);
    }

    /// A failed call keeps iceoryx2's error as its source; the text a user sees names the call
    /// and the error once.
    #[test]
    fn an_ipc_error_keeps_the_error_beneath_it() {
        use std::error::Error;
        let e = RuntimeError::ipc(
            "mpc: notify on `ref`",
            iceoryx2::port::notifier::NotifierNotifyError::EventIdOutOfBounds,
        );
        assert_eq!(e.exit_code(), 1);
        assert_eq!(
            e.to_string(),
            "mpc: notify on `ref`: NotifierNotifyError::EventIdOutOfBounds"
        );
        let source = e.source().expect("a source");
        assert!(
            source
                .downcast_ref::<iceoryx2::port::notifier::NotifierNotifyError>()
                .is_some(),
            "{source:?}"
        );
        let failed = RuntimeError::Failed("supervisor: no planner server after 30 s".into());
        assert_eq!(failed.exit_code(), 1);
        assert!(failed.source().is_none());
        assert_eq!(RuntimeError::Input("bad".into()).exit_code(), 2);
    }

    /// A name iceoryx2 refuses is invalid input (exit 2) and keeps iceoryx2's reason.
    #[test]
    fn a_refused_name_is_input_and_keeps_the_reason() {
        use std::error::Error;
        let source = NodeName::new(&"x".repeat(100_000)).expect_err("too long");
        let e = RuntimeError::name("role `xx`", source);
        assert_eq!(e.exit_code(), 2);
        assert_eq!(
            e.to_string(),
            "role `xx`: SemanticStringError::ExceedsMaximumLength"
        );
        let beneath = e.source().expect("a source");
        assert!(beneath.downcast_ref::<SemanticStringError>().is_some());
    }

    #[test]
    fn a_run_name_is_claimed_once_at_a_time() {
        let name = format!("claim-test-{}", std::process::id());
        let first = lock_run(&name).expect("free");
        // flock locks belong to open files: a second claim fails in this process too.
        let second = lock_run(&name).expect_err("held");
        assert!(second.contains("is in use by a live process"), "{second}");
        assert!(
            second.contains(&format!("pid {}", std::process::id())),
            "{second}"
        );
        drop(first);
        let third = lock_run(&name).expect("released");
        let _ = std::fs::remove_file(&third.path);
    }

    #[test]
    fn rates_parse() {
        assert_eq!("lockstep".parse::<Rate>(), Ok(Rate::Lockstep));
        assert_eq!("realtime".parse::<Rate>(), Ok(Rate::Scaled(1.0)));
        assert_eq!("x20".parse::<Rate>(), Ok(Rate::Scaled(20.0)));
        assert!("x0".parse::<Rate>().is_err());
        assert!("fast".parse::<Rate>().is_err());
        assert!("x-3".parse::<Rate>().is_err());
        assert_eq!(
            Rate::Scaled(10.0).period(0.5),
            Some(Duration::from_millis(50))
        );
        assert_eq!(Rate::Lockstep.period(0.5), None);
    }

    #[test]
    fn stalls_parse() {
        assert_eq!("40:900".parse::<Stall>(), Ok(Stall { tick: 40, ms: 900 }));
        assert!("40".parse::<Stall>().is_err());
        assert!("a:1".parse::<Stall>().is_err());
    }

    #[test]
    fn monotonic_stamps_increase() {
        let a = now_ns();
        let b = now_ns();
        assert!(b >= a && a > 0);
    }
}

/// How long a stage waits on its wait set before looking at its inputs again.
pub const POLL: Duration = Duration::from_millis(100);

/// Per-edge hop latencies (receive time minus publish stamp) and per-stage compute times
/// that a stage collects over a run, reported at the end as percentiles.
#[derive(Debug, Default)]
pub struct Latency {
    edges: std::collections::BTreeMap<String, Vec<u64>>,
    bytes: std::collections::BTreeMap<String, usize>,
    compute: Vec<u64>,
}

impl Latency {
    /// Records one message of `T` from `from` received at `recv_ns` by `to`.
    pub fn hop<T: Message>(&mut self, m: &T, to: &str, recv_ns: u64) {
        let h = m.header();
        let name = format!("{}->{to}", h.role());
        self.bytes.insert(name.clone(), std::mem::size_of::<T>());
        self.edges
            .entry(name)
            .or_default()
            .push(recv_ns.saturating_sub(h.stamp_ns));
    }

    /// Records one compute time of the stage, ns.
    pub fn compute(&mut self, ns: u64) {
        self.compute.push(ns);
    }

    /// `{"edges": {name: {bytes, n, p50_us, p90_us, p99_us, max_us}}, "compute": {...}}`.
    pub fn to_json(&self) -> serde_json::Value {
        let edges: serde_json::Map<String, serde_json::Value> = self
            .edges
            .iter()
            .map(|(k, v)| {
                let mut p = percentiles_us(v);
                if let Some(o) = p.as_object_mut() {
                    o.insert(
                        "bytes".into(),
                        self.bytes.get(k).copied().unwrap_or(0).into(),
                    );
                }
                (k.clone(), p)
            })
            .collect();
        serde_json::json!({ "edges": edges, "compute": percentiles_us(&self.compute) })
    }
}

/// n, p50, p90, p99 and max of nanosecond samples, in µs (nearest rank, as
/// [`stem_core::sim::Percentiles`]).
pub fn percentiles_us(ns: &[u64]) -> serde_json::Value {
    let mut v: Vec<f64> = ns.iter().map(|&x| x as f64).collect();
    v.sort_by(f64::total_cmp);
    let rank = |q: f64| -> f64 {
        if v.is_empty() {
            return 0.0;
        }
        stem_core::sim::Percentiles::rank_sorted(&v, q) * 1e-3
    };
    serde_json::json!({
        "n": v.len(),
        "p50_us": rank(0.5),
        "p90_us": rank(0.9),
        "p99_us": rank(0.99),
        "max_us": rank(1.0),
    })
}

/// The LiDAR sensors of a scenario, in the order the stages take their scans: drones 1..=Nd,
/// then the ground station (sensor 0) when it carries one.
pub fn sensors(sc: &stem_core::scenario::Scenario) -> Vec<usize> {
    let mut s: Vec<usize> = (1..=sc.nd()).collect();
    if sc.lidar.ground_station {
        s.push(stem_core::lidar::GROUND_STATION_SENSOR);
    }
    s
}

/// The sensor a LiDAR process stands for: drone `i` (`--drone i`, one of the scenario's) or,
/// without `--drone`, the ground station's (sensor 0).
pub fn lidar_sensor(sc: &stem_core::scenario::Scenario, drone: Option<usize>) -> Result<usize> {
    match drone {
        Some(i) if (1..=sc.nd()).contains(&i) => Ok(i),
        Some(i) => Err(RuntimeError::Input(format!(
            "--drone {i}: the scenario has drones 1..={}",
            sc.nd()
        ))),
        None => Ok(stem_core::lidar::GROUND_STATION_SENSOR),
    }
}

/// One subscriber to the scan topic of each sensor.
pub fn scan_inputs(bus: &Bus, sensors: &[usize]) -> Result<Vec<In<stem_msgs::ScanMsg>>> {
    sensors
        .iter()
        .map(|&s| bus.subscriber::<stem_msgs::ScanMsg>(&topic::scan(s)))
        .collect()
}
