//! `stem-bridge --host NAME`: one host's end of the process graph's bridge over Zenoh (issue 22).
//!
//! Each host of a multi-host graph is an iceoryx2 domain of its own; its bridge relays every
//! topic whose publisher and some subscriber sit on different hosts, both ways, as the bytes the
//! stage published (header included), with their wake-ups. What to carry is decided from the
//! hosts' announcements by [`stem_runtime::relay::plan`] (pure): proxy subscribers here for the
//! remote subscribers of a topic published here, a re-publisher here for a topic published on a
//! host that forwards it here. So the physics' readiness wait, the lossless `report` topic and
//! the receive-side checks mean on many hosts what they mean on one.
//!
//! Two threads, each with its own iceoryx2 node: the main one waits on the proxies' wake-ups and
//! sends what they receive to Zenoh (and announces the host); the other waits on Zenoh and
//! re-publishes here. The bridge leaves when SIGTERM or SIGINT asks, or once its host has had
//! stages of the run and none is left for 1 s.

use clap::Parser;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use stem_core::sim::FaultRecord;
use stem_msgs::{
    DirectiveMsg, Message, PhysicsMsg, PlanRequestMsg, PlanResponseMsg, PolytopesMsg, ReferenceMsg,
    ReportMsg, ScanMsg, StateMsg, TickMsg, topic,
};
use stem_runtime::relay::{
    ANNOUNCE_EVERY_MS, Announce, HOST_TIMEOUT_MS, PublisherId, RawIn, RawOut, TopicCounts,
    TopicWatch, announce_key, data_key, from_bytes, parse_key, plan, plan_key, to_bytes,
};
use stem_runtime::{Bus, Ipc, Result, RuntimeError, StageArgs, Waiter, Wake, wait, waitset};
use zenoh::Wait;

/// Bridge of one host of a multi-host STEM process graph, over Zenoh.
#[derive(Parser, Debug)]
#[command(name = "stem-bridge", version, about)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
    /// The host this bridge serves (its iceoryx2 domain).
    #[arg(long)]
    host: String,
    /// Zenoh endpoint to listen on (repeatable), e.g. `tcp/0.0.0.0:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable), e.g. `tcp/192.168.1.10:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// A Zenoh configuration file (JSON5) to start from; `--listen` and `--connect` are
    /// applied on top.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<std::path::PathBuf>,
}

/// Samples of a topic kept for a re-publisher that is not open yet (the first samples may come
/// in just before the announcement that opens it is acted on).
const PENDING: usize = 16;

/// The proxy subscribers of one topic published on this host.
trait Proxies {
    fn topic(&self) -> &str;
    /// Publishers and subscribers of the topic in this domain, the bridge's own included.
    fn counts(&self) -> (usize, usize);
    fn len(&self) -> usize;
    fn resize(&mut self, bus: &Bus, n: usize) -> Result<()>;
    /// Takes every waiting sample; hands on those of the first proxy (not sent by `skip`).
    fn forward(&self, skip: Option<PublisherId>, f: &mut dyn FnMut(&[u8])) -> Result<usize>;
    fn listeners(&self) -> Vec<&iceoryx2::port::listener::Listener<Ipc>>;
}

struct TypedProxies<T: Message> {
    topic: String,
    watch: TopicWatch<T>,
    ports: Vec<RawIn<T>>,
}

impl<T: Message> Proxies for TypedProxies<T> {
    fn topic(&self) -> &str {
        &self.topic
    }
    fn counts(&self) -> (usize, usize) {
        self.watch.counts()
    }
    fn len(&self) -> usize {
        self.ports.len()
    }
    fn resize(&mut self, bus: &Bus, n: usize) -> Result<()> {
        self.ports.truncate(n);
        while self.ports.len() < n {
            self.ports.push(bus.raw_subscriber::<T>(&self.topic)?);
        }
        Ok(())
    }
    fn forward(&self, skip: Option<PublisherId>, f: &mut dyn FnMut(&[u8])) -> Result<usize> {
        let mut n = 0;
        for (i, p) in self.ports.iter().enumerate() {
            if i == 0 {
                n = p.drain(skip, &mut *f)?;
            } else {
                // The others stand for more remote readers: emptied so that a lossless
                // topic's publisher never waits on them.
                p.drain(skip, |_| {})?;
            }
        }
        Ok(n)
    }
    fn listeners(&self) -> Vec<&iceoryx2::port::listener::Listener<Ipc>> {
        self.ports.iter().map(|p| p.listener()).collect()
    }
}

/// A re-publisher of one topic published on another host.
trait Incoming {
    fn send(&self, bytes: &[u8]) -> Result<()>;
    fn id(&self) -> PublisherId;
}

struct TypedOut<T: Message>(RawOut<T>);

impl<T: Message> Incoming for TypedOut<T> {
    fn send(&self, bytes: &[u8]) -> Result<()> {
        self.0.send(bytes)
    }
    fn id(&self) -> PublisherId {
        self.0.id()
    }
}

/// Calls `$f::<Type>($args)` with the payload type of topic `$t`.
macro_rules! typed {
    ($t:expr, $f:ident ( $($a:expr),* )) => {
        match $t {
            topic::STATE => $f::<StateMsg>($($a),*),
            topic::TICK => $f::<TickMsg>($($a),*),
            topic::PHYSICS => $f::<PhysicsMsg>($($a),*),
            topic::REPORT => $f::<ReportMsg>($($a),*),
            topic::POLYTOPES => $f::<PolytopesMsg>($($a),*),
            topic::DIRECTIVE => $f::<DirectiveMsg>($($a),*),
            topic::REFERENCE => $f::<ReferenceMsg>($($a),*),
            _ => $f::<ScanMsg>($($a),*),
        }
    };
}

fn proxies_of<T: Message>(bus: &Bus, t: &str) -> Result<Box<dyn Proxies>> {
    Ok(Box::new(TypedProxies::<T> {
        topic: t.into(),
        watch: bus.topic_watch::<T>(t)?,
        ports: Vec::new(),
    }))
}

fn incoming_of<T: Message>(bus: &Bus, t: &str) -> Result<Box<dyn Incoming>> {
    Ok(Box::new(TypedOut(bus.raw_publisher::<T>(t)?)))
}

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The tick in a `state` or `tick` message's bytes (the header's first field).
fn tick_of(bytes: &[u8]) -> Option<u64> {
    bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_ne_bytes)
}

/// What the two threads share.
#[derive(Default)]
struct Shared {
    /// The remote hosts' latest announcements and when each came.
    remotes: BTreeMap<String, (Announce, Instant)>,
    /// This host's counts (the bridge's ports left out), as the main thread last read them.
    local: BTreeMap<String, TopicCounts>,
    /// Topics re-published here, with the re-publisher's id.
    opened: BTreeMap<String, PublisherId>,
    /// A planner (a real server of `plan`) runs on this host.
    planner_here: bool,
    /// The newest tick of the physics' clock relayed either way (for `--stall`).
    tick: u64,
    /// The Zenoh session in use; `None` while the link is cut (`--stall`).
    session: Option<zenoh::Session>,
    /// A new session's subscriber for the re-publishing thread, after a cut.
    new_sub: Option<Sub>,
    /// Counts the sessions opened (the planner's side re-declares on a new one).
    generation: u64,
    /// The bridge is leaving.
    stop: bool,
    /// The thread that re-publishes failed.
    failed: Option<String>,
    /// Samples relayed each way, per topic.
    sent: BTreeMap<String, u64>,
    received: BTreeMap<String, u64>,
}

fn lock(s: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    s.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    fn live_remotes(&self) -> Vec<Announce> {
        self.remotes
            .values()
            .filter(|(_, at)| at.elapsed() < Duration::from_millis(HOST_TIMEOUT_MS))
            .map(|(a, _)| a.clone())
            .collect()
    }
}

fn zerr(what: &str, e: impl Into<stem_runtime::BoxError>) -> RuntimeError {
    RuntimeError::ipc(format!("zenoh: {what}"), e)
}

fn session(cli: &Cli) -> Result<zenoh::Session> {
    let mut cfg = match &cli.zenoh_config {
        Some(p) => zenoh::Config::from_file(p)
            .map_err(|e| RuntimeError::Input(format!("--zenoh-config {}: {e}", p.display())))?,
        None => zenoh::Config::default(),
    };
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let set = |cfg: &mut zenoh::Config, k: &str, v: &str| {
        cfg.insert_json5(k, v)
            .map_err(|e| RuntimeError::Input(format!("zenoh configuration `{k}` = {v}: {e}")))
    };
    if cli.zenoh_config.is_none() {
        set(&mut cfg, "mode", "\"peer\"")?;
        // Hosts are named by their endpoints, not found by multicast.
        set(&mut cfg, "scouting/multicast/enabled", "false")?;
    }
    if !cli.listen.is_empty() || cli.zenoh_config.is_none() {
        // Without `--listen` (and no configuration file) the bridge opens no port: it only
        // connects out (Zenoh's default would listen on every interface).
        set(&mut cfg, "listen/endpoints", &json(&cli.listen))?;
    }
    if !cli.connect.is_empty() {
        set(&mut cfg, "connect/endpoints", &json(&cli.connect))?;
        // Keep trying a peer that is not up yet (or whose link was cut).
        set(&mut cfg, "connect/timeout_ms", "-1")?;
        set(&mut cfg, "connect/exit_on_failure", "false")?;
    }
    zenoh::open(cfg).wait().map_err(|e| zerr("open", e))
}

/// A Zenoh session with the bridge's publishers on it.
struct Link {
    session: zenoh::Session,
    zpubs: Vec<zenoh::pubsub::Publisher<'static>>,
    announcer: zenoh::pubsub::Publisher<'static>,
}

impl Link {
    /// A new session, its publishers (one per topic, and the announcements) and the
    /// subscriber of everything of the run.
    fn open(cli: &Cli, run: &str, host: &str, topics: &[String]) -> Result<(Self, Sub)> {
        let session = session(cli)?;
        let mut zpubs = Vec::new();
        for t in topics {
            zpubs.push(
                session
                    .declare_publisher(data_key(run, host, t))
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .express(true)
                    .wait()
                    .map_err(|e| zerr("publisher", e))?,
            );
        }
        let announcer = session
            .declare_publisher(announce_key(run, host))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| zerr("publisher", e))?;
        let sub = session
            .declare_subscriber(format!("stem/{run}/**"))
            .wait()
            .map_err(|e| zerr("subscriber", e))?;
        Ok((
            Self {
                session,
                zpubs,
                announcer,
            },
            sub,
        ))
    }

    fn close(&self) {
        let _ = self.session.close().wait();
    }
}

/// A link fault: host `h` silent from tick `from` (to `to`, if it came back).
fn link_fault(h: &str, from: u64, to: Option<u64>) -> FaultRecord {
    FaultRecord {
        role: format!("bridge-{h}"),
        detected_tick: from,
        recovered_tick: to,
        held_ticks: to.map_or(0, |t| t.saturating_sub(from)),
        cause: format!(
            "the link to host `{h}` was silent (no word from its bridge for {HOST_TIMEOUT_MS} ms)"
        ),
        ..Default::default()
    }
}

/// The topics of the run.
fn topics(sc: &stem_core::scenario::Scenario) -> Vec<String> {
    let mut t: Vec<String> = [
        topic::STATE,
        topic::TICK,
        topic::PHYSICS,
        topic::REPORT,
        topic::POLYTOPES,
        topic::DIRECTIVE,
        topic::REFERENCE,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    t.extend(stem_runtime::sensors(sc).into_iter().map(topic::scan));
    t
}

/// The re-publishing side: Zenoh to this domain.
fn inbound(run: &str, host: &str, sub: Sub, shared: &Mutex<Shared>) -> Result<()> {
    let bus = Bus::new(run, &format!("bridge-{host}-in"))?;
    let mut sub = Some(sub);
    let mut outs: BTreeMap<String, Box<dyn Incoming>> = BTreeMap::new();
    let mut pending: BTreeMap<String, VecDeque<Vec<u8>>> = BTreeMap::new();
    let mut last_plan = Instant::now();
    loop {
        if let Some(n) = lock(shared).new_sub.take() {
            sub = Some(n);
        }
        // A cut link (`--stall`): the session is closed; wait for the next one.
        let got = match &sub {
            Some(z) => match z.recv_timeout(Duration::from_millis(20)) {
                Ok(g) => g,
                Err(_) if lock(shared).session.is_none() => {
                    sub = None;
                    None
                }
                Err(e) => return Err(zerr("receive", e)),
            },
            None => {
                std::thread::sleep(Duration::from_millis(20));
                None
            }
        };
        let mut announced = false;
        if let Some(sample) = got {
            let key = sample.key_expr().as_str().to_string();
            match parse_key(run, &key) {
                Some((true, h, _)) if h != host => {
                    let bytes = sample.payload().to_bytes();
                    match serde_json::from_slice::<Announce>(&bytes) {
                        Ok(a) => {
                            let mut s = lock(shared);
                            let known = s.remotes.get(h).is_some_and(|(o, at)| {
                                o.bye == a.bye
                                    && at.elapsed() < Duration::from_millis(HOST_TIMEOUT_MS)
                            });
                            if !known {
                                eprintln!(
                                    "bridge-{host}: {} host `{h}`",
                                    if a.bye { "goodbye from" } else { "hears" }
                                );
                            }
                            s.remotes.insert(h.to_string(), (a, Instant::now()));
                            announced = true;
                        }
                        Err(e) => eprintln!("bridge-{host}: an announcement of `{h}` refused: {e}"),
                    }
                }
                Some((false, h, t)) if h != host => {
                    let bytes = sample.payload().to_bytes();
                    if (t == topic::STATE || t == topic::TICK)
                        && let Some(k) = tick_of(&bytes)
                    {
                        let mut s = lock(shared);
                        s.tick = s.tick.max(k);
                    }
                    if let Some(o) = outs.get(t) {
                        o.send(&bytes)?;
                        *lock(shared).received.entry(t.to_string()).or_default() += 1;
                    } else {
                        let q = pending.entry(t.to_string()).or_default();
                        if q.len() == PENDING {
                            q.pop_front();
                        }
                        q.push_back(bytes.into_owned());
                    }
                }
                _ => {}
            }
        }
        let mut s = lock(shared);
        if s.stop {
            return Ok(());
        }
        // Re-planned on an announcement and every 20 ms (the main thread's counts change).
        if announced || last_plan.elapsed() >= Duration::from_millis(20) {
            last_plan = Instant::now();
            let p = plan(host, &s.local, &s.live_remotes());
            for t in p.incoming {
                if outs.contains_key(&t) {
                    continue;
                }
                // Opened under the lock: the main thread never counts it as a stage's.
                let o: Box<dyn Incoming> = typed!(t.as_str(), incoming_of(&bus, &t))?;
                s.opened.insert(t.clone(), o.id());
                eprintln!("bridge-{host}: re-publishes `{t}` here");
                if let Some(q) = pending.remove(&t) {
                    for b in q {
                        o.send(&b)?;
                        *s.received.entry(t.clone()).or_default() += 1;
                    }
                }
                outs.insert(t, o);
            }
        }
    }
}

/// Longest wait for the planner of another host to answer one request.
const PLAN_WAIT: Duration = Duration::from_secs(60);

/// The planner's request-response across hosts. On the planner's host: a Zenoh queryable
/// whose queries are sent to the planner here as they came (a client of `plan`). On a host
/// without a planner, once another host announces one: a server of `plan` here whose requests
/// go to that host's queryable. Each request and answer crosses as its message's bytes.
fn planner_side(run: &str, host: &str, shared: &Mutex<Shared>) -> Result<()> {
    let bus = Bus::new(run, &format!("bridge-{host}-plan"))?;
    let stopped = || lock(shared).stop;
    // Until one side or the other applies.
    let here = loop {
        if stopped() {
            return Ok(());
        }
        let real = bus.plan_servers()?;
        let remote = lock(shared).live_remotes().iter().any(|a| a.planner);
        lock(shared).planner_here = real > 0;
        if real > 0 {
            break true;
        }
        if remote {
            break false;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let key = plan_key(run);
    if here {
        let mut client = bus.plan_client()?;
        eprintln!("bridge-{host}: answers the plan requests of other hosts");
        // The queryable of the session in use, declared again on a new one (after a cut).
        let mut queryable = None;
        let mut generation = 0;
        loop {
            if stopped() {
                return Ok(());
            }
            let (current, g) = {
                let s = lock(shared);
                (s.session.clone(), s.generation)
            };
            if g != generation {
                queryable = None;
                if let Some(z) = current {
                    queryable = Some(
                        z.declare_queryable(&key)
                            .wait()
                            .map_err(|e| zerr("queryable", e))?,
                    );
                    generation = g;
                }
            }
            lock(shared).planner_here = bus.plan_servers()? > 0;
            let Some(q) = &queryable else {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            };
            let query = match q.recv_timeout(Duration::from_millis(20)) {
                Ok(Some(query)) => query,
                Ok(None) => continue,
                // The session was closed under it (a cut): wait for the next one.
                Err(_) => {
                    queryable = None;
                    generation = 0;
                    continue;
                }
            };
            let Some(req) = query
                .payload()
                .and_then(|p| from_bytes::<PlanRequestMsg>(&p.to_bytes()))
            else {
                eprintln!("bridge-{host}: a plan request of the wrong size refused");
                continue;
            };
            let mut stop = || lock(shared).stop;
            if let Some(resp) = client.ask_raw(&req, PLAN_WAIT, &mut stop)? {
                // A reply that cannot go (the link cut meanwhile) is asked for again.
                if query.reply(&key, to_bytes(&resp)).wait().is_ok() {
                    *lock(shared).sent.entry("plan".into()).or_default() += 1;
                }
            }
        }
    }
    let server = bus.plan_server()?;
    eprintln!("bridge-{host}: serves the planner of another host here");
    let ws = waitset()?;
    let _g = ws
        .attach_notification(server.listener())
        .map_err(|e| RuntimeError::ipc(format!("bridge-{host}: attach"), e))?;
    let _t = ws
        .attach_interval(Duration::from_millis(50))
        .map_err(|e| RuntimeError::ipc(format!("bridge-{host}: attach"), e))?;
    loop {
        if wait(&ws, Duration::from_millis(50))? == Wake::Stop || stopped() {
            return Ok(());
        }
        server.serve_raw(&mut |req| {
            let session = lock(shared).session.clone()?;
            let replies = session
                .get(&key)
                .payload(to_bytes(req))
                .timeout(PLAN_WAIT)
                .wait()
                .ok()?;
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result()
                    && let Some(r) = from_bytes::<PlanResponseMsg>(&sample.payload().to_bytes())
                {
                    *lock(shared).received.entry("plan".into()).or_default() += 1;
                    return Some(r);
                }
            }
            eprintln!(
                "bridge-{host}: no answer from the planner's host; the supervisor asks again"
            );
            None
        })?;
    }
}
/// Starts the thread `name` running `side` on the shared state; an error of it, prefixed with
/// `what`, is left in [`Shared::failed`] and stops the bridge.
fn spawn_side(
    name: &str,
    role: &str,
    shared: &Arc<Mutex<Shared>>,
    what: &'static str,
    side: impl FnOnce(&Mutex<Shared>) -> Result<()> + Send + 'static,
) -> Result<JoinHandle<()>> {
    let shared = Arc::clone(shared);
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            if let Err(e) = side(&shared) {
                let mut s = lock(&shared);
                s.failed = Some(format!("{what}{e}"));
                s.stop = true;
            }
        })
        .map_err(|e| RuntimeError::ipc(format!("{role}: thread"), e))
}

/// How a round of the main thread's loop (one wait set over the proxies) ended.
enum Round {
    /// The proxies are to be resized to these counts per topic (then a new round).
    Resize(BTreeMap<String, usize>),
    /// The bridge leaves, with this result (after its goodbye).
    Leave(Result<()>),
}

/// The proxy subscribers' counts per topic, `pl.proxies`, when they differ from those of
/// `ports`.
fn resize_to(
    ports: &[Box<dyn Proxies>],
    pl: &stem_runtime::relay::Plan,
) -> Option<BTreeMap<String, usize>> {
    let want: BTreeMap<String, usize> = ports
        .iter()
        .map(|p| {
            (
                p.topic().to_string(),
                pl.proxies.get(p.topic()).copied().unwrap_or(0),
            )
        })
        .collect();
    ports
        .iter()
        .any(|p| want.get(p.topic()) != Some(&p.len()))
        .then_some(want)
}

/// This host's counts of every topic, the bridge's own ports left out (`opened`: the topics
/// re-published here).
fn local_counts(
    ports: &[Box<dyn Proxies>],
    opened: &BTreeMap<String, PublisherId>,
) -> BTreeMap<String, TopicCounts> {
    let mut local = BTreeMap::new();
    for p in ports {
        let (np, ns) = p.counts();
        let own = usize::from(opened.contains_key(p.topic()));
        local.insert(
            p.topic().to_string(),
            TopicCounts {
                pubs: np.saturating_sub(own),
                subs: ns.saturating_sub(p.len()),
                cover: Default::default(),
            },
        );
    }
    local
}

/// The main thread's side: this domain to Zenoh (the proxies' samples), the host's
/// announcements, the links' faults, and when to leave.
struct Outbound<'a> {
    /// The command line.
    cli: &'a Cli,
    /// The bus of this host.
    bus: &'a Bus,
    /// The run.
    run: &'a str,
    /// The host this bridge serves.
    host: &'a str,
    /// `bridge-HOST`.
    role: &'a str,
    /// The topics of the run.
    topics: &'a [String],
    /// What the threads share.
    shared: &'a Mutex<Shared>,
    /// The Zenoh session in use.
    link: Link,
    /// `--stall TICK:MS`: the cut still to come.
    cut: Option<stem_runtime::Stall>,
    /// The links that went silent (heard of no more for HOST_TIMEOUT_MS): host -> the tick
    /// it went silent at.
    silent: BTreeMap<String, u64>,
    /// The closed link faults not reported yet. The physics' host reports each once it is
    /// over, and those still open with the run's end.
    link_faults: Vec<FaultRecord>,
    /// The physics' final state has gone through.
    final_seen: bool,
    /// The physics runs on this host (it publishes `state` here): this bridge reports the
    /// links.
    physics_here: bool,
    /// The report publisher, opened on the first link report.
    report_out: Option<stem_runtime::Out<ReportMsg>>,
    /// The links have been reported with the run's end.
    reported: bool,
    /// The sequence number of the next announcement.
    seq: u64,
    /// The last announcement's counts and planner flag, and when it went.
    last: Option<(BTreeMap<String, TopicCounts>, bool, Instant)>,
    /// The host has had stages of the run.
    had_stages: bool,
    /// The last housekeeping.
    last_care: Instant,
    /// The last look at the host's stages.
    last_nodes: Instant,
    /// Since when the host has had no stage left.
    alone_since: Option<Instant>,
}

impl Outbound<'_> {
    /// One round: a wait set over the wake-ups of `ports` (and a 20 ms interval), waited on
    /// until the proxies are to be resized or the bridge leaves. An error here ends the
    /// bridge at once (no goodbye).
    fn round(&mut self, ports: &[Box<dyn Proxies>]) -> Result<Round> {
        let role = self.role;
        let ws = waitset()?;
        let mut guards = Vec::new();
        // Housekeeping (counts, announcements) every 20 ms, and a wait set never empty.
        let _tick = ws
            .attach_interval(Duration::from_millis(20))
            .map_err(|e| RuntimeError::ipc(format!("{role}: attach"), e))?;
        for p in ports {
            for l in p.listeners() {
                guards.push(
                    ws.attach_notification(l)
                        .map_err(|e| RuntimeError::ipc(format!("{role}: attach"), e))?,
                );
            }
        }
        loop {
            if let Some(r) = self.wake(&ws, ports)? {
                return Ok(r);
            }
        }
    }

    /// One wake-up of a round: forwards what came, cuts the link when `--stall` says so,
    /// reports the links with the run's end, and at most every 20 ms does the housekeeping.
    /// `None`: wait again.
    fn wake(&mut self, ws: &Waiter, ports: &[Box<dyn Proxies>]) -> Result<Option<Round>> {
        if wait(ws, Duration::from_millis(20))? == Wake::Stop {
            return Ok(Some(Round::Leave(Ok(()))));
        }
        let (skip, failed) = {
            let s = lock(self.shared);
            (s.opened.clone(), s.failed.clone())
        };
        if let Some(f) = failed {
            return Ok(Some(Round::Leave(Err(RuntimeError::Failed(format!(
                "{}: inbound: {f}",
                self.role
            ))))));
        }
        if let Some(r) = self.forward(ports, &skip)? {
            return Ok(Some(r));
        }
        if let Some(r) = self.cut_if_due()? {
            return Ok(Some(r));
        }
        // The physics' host reports the links that went silent, with the run's end.
        if self.final_seen && !self.reported {
            self.reported = true;
            let tick = lock(self.shared).tick;
            for (h, at) in std::mem::take(&mut self.silent) {
                self.link_faults.push(link_fault(&h, at, None));
            }
            if !self.link_faults.is_empty() {
                self.report_links(tick)?;
            }
        }
        // Housekeeping at most every 20 ms (a sample's wake-up only forwards).
        if self.last_care.elapsed() < Duration::from_millis(20) {
            return Ok(None);
        }
        self.last_care = Instant::now();
        if let Some(r) = self.housekeeping(ports)? {
            return Ok(Some(r));
        }
        // Leave once the host's stages have all gone (looked at every 250 ms).
        if self.last_nodes.elapsed() < Duration::from_millis(250) {
            return Ok(None);
        }
        self.last_nodes = Instant::now();
        Ok(self.alone_for_a_second().then_some(Round::Leave(Ok(()))))
    }

    /// Sends every sample waiting at the proxies of `ports` to Zenoh (but those of the
    /// re-publishers `skip`), noting the newest tick of the clock and the physics' final
    /// state. `Some` when a sample could not go.
    fn forward(
        &mut self,
        ports: &[Box<dyn Proxies>],
        skip: &BTreeMap<String, PublisherId>,
    ) -> Result<Option<Round>> {
        for (p, z) in ports.iter().zip(&self.link.zpubs) {
            if p.len() == 0 {
                continue;
            }
            let mut err = None;
            let clocked = p.topic() == topic::STATE || p.topic() == topic::TICK;
            let is_state = p.topic() == topic::STATE;
            let mut newest = None;
            let final_seen = &mut self.final_seen;
            let n = p.forward(skip.get(p.topic()).copied(), &mut |b| {
                if clocked {
                    newest = tick_of(b).max(newest);
                }
                if is_state && from_bytes::<StateMsg>(b).is_some_and(|m| m.done()) {
                    *final_seen = true;
                }
                if err.is_none()
                    && let Err(e) = z.put(b.to_vec()).wait()
                {
                    err = Some(zerr("put", e));
                }
            })?;
            if let Some(e) = err {
                return Ok(Some(Round::Leave(Err(e))));
            }
            if n > 0 {
                let mut s = lock(self.shared);
                *s.sent.entry(p.topic().to_string()).or_default() += n as u64;
                if let Some(k) = newest {
                    s.tick = s.tick.max(k);
                }
            }
        }
        Ok(None)
    }

    /// `--stall TICK:MS`: once the clock has reached TICK, the link is cut for MS ms (the
    /// session closed, what comes meanwhile lost), then a new session is opened. `Some` when
    /// termination is asked for during the cut.
    fn cut_if_due(&mut self) -> Result<Option<Round>> {
        let Some(c) = self.cut else {
            return Ok(None);
        };
        if lock(self.shared).tick < c.tick {
            return Ok(None);
        }
        self.cut = None;
        eprintln!(
            "{}: the link is cut at tick {} for {} ms (--stall): Zenoh session closed",
            self.role,
            lock(self.shared).tick,
            c.ms
        );
        {
            let mut s = lock(self.shared);
            s.session = None;
        }
        self.link.close();
        let until = Instant::now() + Duration::from_millis(c.ms);
        while Instant::now() < until {
            if self.bus.termination_requested() {
                return Ok(Some(Round::Leave(Ok(()))));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let (l, sub) = Link::open(self.cli, self.run, self.host, self.topics)?;
        self.link = l;
        let mut s = lock(self.shared);
        s.session = Some(self.link.session.clone());
        s.new_sub = Some(sub);
        s.generation += 1;
        drop(s);
        eprintln!("{}: the link is back (a new Zenoh session)", self.role);
        self.last = None;
        Ok(None)
    }

    /// Publishes the link faults not reported yet on `report` (the publisher opened on the
    /// first report), at tick `tick`.
    fn report_links(&mut self, tick: u64) -> Result<()> {
        let v = serde_json::json!({ "role": self.role, "faults": std::mem::take(&mut self.link_faults) });
        if self.report_out.is_none() {
            self.report_out = Some(self.bus.publisher::<ReportMsg>(topic::REPORT)?);
        }
        if let Some(out) = &self.report_out {
            out.publish_report(tick, &v.to_string())?;
        }
        Ok(())
    }

    /// Notes the remote hosts that went silent, and those heard again (a link fault closed),
    /// at tick `tick`.
    fn watch_links(&mut self, remotes: &BTreeMap<String, (Announce, Instant)>, tick: u64) {
        for (h, (a, at)) in remotes {
            let quiet = !a.bye && at.elapsed() >= Duration::from_millis(HOST_TIMEOUT_MS);
            if quiet && !self.silent.contains_key(h) && !self.reported {
                eprintln!(
                    "{}: no word from host `{h}` for {} ms at tick {tick} (link cut or bridge down)",
                    self.role, HOST_TIMEOUT_MS
                );
                self.silent.insert(h.clone(), tick);
            } else if !quiet && let Some(from) = self.silent.remove(h) {
                eprintln!("{}: host `{h}` heard again at tick {tick}", self.role);
                self.link_faults.push(link_fault(h, from, Some(tick)));
            }
        }
    }

    /// The housekeeping: this host's counts, the links gone silent and back (reported on the
    /// physics' host), the plan of what to carry, the announcement when due. `Some` when the
    /// proxies are to be resized, or the announcement could not go.
    fn housekeeping(&mut self, ports: &[Box<dyn Proxies>]) -> Result<Option<Round>> {
        // The host's own counts, the bridge's ports left out (read under the lock, so a
        // re-publisher being opened is never counted as a stage's).
        let mut s = lock(self.shared);
        let mut local = local_counts(ports, &s.opened);
        let tick = s.tick;
        self.watch_links(&s.remotes, tick);
        // The physics' host reports each link fault to the recorder once it is over
        // (the ones still open, with the run's end).
        let link_report = self.physics_here && !self.link_faults.is_empty() && !self.reported;
        let pl = plan(self.host, &local, &s.live_remotes());
        for (t, c) in local.iter_mut() {
            if let Some(cv) = pl.cover.get(t) {
                c.cover = cv.clone();
            }
        }
        self.physics_here = local.get(topic::STATE).is_some_and(|c| c.pubs > 0);
        s.local = local.clone();
        let planner = s.planner_here;
        drop(s);
        if link_report {
            self.report_links(tick)?;
        }
        // The proxies first: the cover of a topic goes out only once its proxies are in place,
        // so that no host re-publishes the topic (and no physics starts on it) while a sample
        // could still be lost here. The announcement waits for the next housekeeping.
        if let Some(want) = resize_to(ports, &pl) {
            return Ok(Some(Round::Resize(want)));
        }
        Ok(self.announce_if_due(local, planner))
    }

    /// Announces the host (its counts `local` and whether a planner runs here) when they
    /// changed or every [`ANNOUNCE_EVERY_MS`]. `Some` when the announcement could not go.
    fn announce_if_due(
        &mut self,
        local: BTreeMap<String, TopicCounts>,
        planner: bool,
    ) -> Option<Round> {
        let due = self.last.as_ref().is_none_or(|(l, p, at)| {
            *l != local || *p != planner || at.elapsed() >= Duration::from_millis(ANNOUNCE_EVERY_MS)
        });
        if due {
            let a = Announce {
                host: self.host.to_string(),
                seq: self.seq,
                bye: false,
                topics: local.clone(),
                planner,
            };
            self.seq += 1;
            let text = serde_json::to_vec(&a).unwrap_or_default();
            if let Err(e) = self.link.announcer.put(text).wait() {
                return Some(Round::Leave(Err(zerr("announce", e))));
            }
            self.last = Some((local, planner, Instant::now()));
        }
        None
    }

    /// Whether the host, once it has had stages of the run, has had none for 1 s.
    fn alone_for_a_second(&mut self) -> bool {
        let stages = stem_runtime::nodes()
            .unwrap_or_default()
            .into_iter()
            .filter(|n| n.run == self.run && n.state == "alive" && !n.role.starts_with("bridge-"))
            .count();
        if stages > 0 {
            self.had_stages = true;
            self.alone_since = None;
        } else if self.had_stages {
            let since = *self.alone_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= Duration::from_secs(1) {
                return true;
            }
        }
        false
    }

    /// The goodbye announcement (errors ignored: the bridge is leaving).
    fn say_goodbye(&self) {
        let bye = Announce {
            host: self.host.to_string(),
            seq: self.seq,
            bye: true,
            topics: BTreeMap::new(),
            planner: false,
        };
        let _ = self
            .link
            .announcer
            .put(serde_json::to_vec(&bye).unwrap_or_default())
            .wait();
    }
}

/// The fault-injection knob of the tests: `STEM_BRIDGE_RESIZE_DELAY=HOST:MS` makes the bridge
/// of `HOST` wait `MS` ms before each resize of its proxies (a slow start-up, on which a sample
/// published meanwhile must not be lost). `None` for any other host, or without the variable.
fn resize_delay_ms(host: &str) -> Option<u64> {
    let v = std::env::var("STEM_BRIDGE_RESIZE_DELAY").ok()?;
    let (h, ms) = v.split_once(':')?;
    (h == host).then(|| ms.parse().ok()).flatten()
}

/// Resizes each proxy set of `ports` to its count in `want` (none when absent).
fn resize_ports(
    bus: &Bus,
    host: &str,
    ports: &mut [Box<dyn Proxies>],
    want: &BTreeMap<String, usize>,
) -> Result<()> {
    if let Some(ms) = resize_delay_ms(host) {
        std::thread::sleep(Duration::from_millis(ms));
    }
    for p in ports.iter_mut() {
        let n = want.get(p.topic()).copied().unwrap_or(0);
        if n != p.len() {
            eprintln!(
                "bridge-{host}: `{}` forwarded to {n} remote subscribers",
                p.topic()
            );
        }
        p.resize(bus, n)?;
    }
    Ok(())
}

/// Prints the samples relayed each way, per topic.
fn print_relayed(role: &str, s: &Shared) {
    let relayed: BTreeSet<&String> = s.sent.keys().chain(s.received.keys()).collect();
    eprintln!(
        "{role}: relayed {}",
        relayed
            .iter()
            .map(|t| format!(
                "{t} {} out / {} in",
                s.sent.get(*t).unwrap_or(&0),
                s.received.get(*t).unwrap_or(&0)
            ))
            .collect::<Vec<_>>()
            .join(", ")
    );
}

fn run(cli: &Cli) -> Result<()> {
    let sc = cli.stage.scenario()?;
    let host = cli.host.as_str();
    stem_runtime::set_domain(host)?;
    let run = cli.stage.run.as_str();
    let role = format!("bridge-{host}");
    let bus = Bus::new(run, &role)?;
    let topics = topics(&sc);
    let mut ports: Vec<Box<dyn Proxies>> = topics
        .iter()
        .map(|t| typed!(t.as_str(), proxies_of(&bus, t)))
        .collect::<Result<_>>()?;
    let (link, sub) = Link::open(cli, run, host, &topics)?;
    let shared = Arc::new(Mutex::new(Shared {
        session: Some(link.session.clone()),
        generation: 1,
        ..Shared::default()
    }));
    let inbound_thread = {
        let (run, host) = (run.to_string(), host.to_string());
        spawn_side("inbound", &role, &shared, "", move |s| {
            inbound(&run, &host, sub, s)
        })?
    };
    let plan_thread = {
        let (run, host) = (run.to_string(), host.to_string());
        spawn_side("planner", &role, &shared, "planner side: ", move |s| {
            planner_side(&run, &host, s)
        })?
    };
    let mut out = Outbound {
        cli,
        bus: &bus,
        run,
        host,
        role: &role,
        topics: &topics,
        shared: &shared,
        link,
        cut: cli.stage.stall,
        silent: BTreeMap::new(),
        link_faults: Vec::new(),
        final_seen: false,
        physics_here: false,
        report_out: None,
        reported: false,
        seq: 0,
        last: None,
        had_stages: false,
        last_care: Instant::now() - Duration::from_secs(1),
        last_nodes: Instant::now() - Duration::from_secs(1),
        alone_since: None,
    };
    let result = loop {
        match out.round(&ports)? {
            Round::Resize(want) => resize_ports(&bus, host, &mut ports, &want)?,
            Round::Leave(result) => break result,
        }
    };
    out.say_goodbye();
    lock(&shared).stop = true;
    let _ = inbound_thread.join();
    let _ = plan_thread.join();
    print_relayed(&role, &lock(&shared));
    out.link.close();
    result
}

fn main() -> std::process::ExitCode {
    stem_runtime::service(|cli: &Cli| format!("bridge-{}", cli.host), run)
}
