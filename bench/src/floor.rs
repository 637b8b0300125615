//! The transport floor: a raw ping-pong between two processes with a given payload size, one
//! hop being half a round trip, in three modes:
//!
//! - [`Mode::Event`]: iceoryx2 publish-subscribe with an event notifier per direction and the
//!   receiver blocked on a [`WaitSet`](iceoryx2::waitset::WaitSet) (the wake-up mode of every
//!   stage: [`stem_runtime::waitset`] and [`stem_runtime::wait`]);
//! - [`Mode::Busy`]: iceoryx2 publish-subscribe, the receiver spinning on `receive()`;
//! - [`Mode::Uds`]: a Unix-domain stream socket, blocking reads, the payload copied through
//!   the kernel both ways (for contrast).
//!
//! # What a hop is
//!
//! The ping fills its payload (one `memcpy` of `bytes` into the loaned sample, or into its
//! socket buffer), takes a CLOCK_MONOTONIC stamp `t0`, sends (and notifies), and waits for the
//! reply; `t1` is taken as soon as the reply is received. The pong stamps `tr` when it has the
//! request, fills its reply the same way, and writes its turnaround `now - tr` into the reply
//! just before sending. One hop is `(t1 - t0 - turnaround) / 2`. This excludes the fill of the
//! payload on both sides, exactly like the per-edge stamps of the graph (`Out::publish`
//! stamps after the fill, the receiver stamps when `receive()` returns), and includes what the
//! transport costs: for iceoryx2 the send, the notification and the wake-up; for the socket
//! also the two copies through the kernel.
//!
//! # Processes
//!
//! The pong is the current executable re-run with the hidden first argument [`PONG_FLAG`]:
//! every binary that calls [`measure`] must start its `main` with [`serve_pong_if_asked`].
//! Each measurement uses service names of its own (`stem/floor-<pid>-<n>/...`), and the pong
//! exits when the ping says stop (iceoryx2) or closes its socket (UDS), when the ping process
//! dies (parent-death signal), or after [`PONG_IDLE`] without a message.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use serde::Serialize;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use stem_runtime::{BoxError, Ipc, RuntimeError, Wake, now_ns};

/// Hidden first argument that turns a binary into the pong of a measurement.
pub const PONG_FLAG: &str = "--floor-pong";

/// A pong with no message for this long exits.
pub const PONG_IDLE: Duration = Duration::from_secs(20);

/// Smallest payload: the sequence number and the turnaround (8 bytes each).
pub const MIN_BYTES: usize = 16;

/// Sequence number that tells the pong to exit.
const STOP: u64 = u64::MAX;

/// How long the ping waits for one reply before it counts as lost (and the pong as not ready
/// during the handshake).
const REPLY_TIMEOUT: Duration = Duration::from_millis(50);

/// How long the ping waits for the pong to come up.
const HANDSHAKE: Duration = Duration::from_secs(10);

/// A failed call of a measurement: `what` was being done, `e` the error the call returned
/// (kept as the error's source).
fn err(what: impl std::fmt::Display, e: impl Into<BoxError>) -> RuntimeError {
    RuntimeError::ipc(what, e)
}

/// Result of a measurement.
pub type Result<T> = std::result::Result<T, RuntimeError>;

/// Transport and wake-up mode of a ping-pong.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// iceoryx2, event notifier and wait set (the stages' mode).
    Event,
    /// iceoryx2, receiver spinning on `receive()`.
    Busy,
    /// Unix-domain stream socket, blocking reads.
    Uds,
}

impl Mode {
    /// Every mode, in table order.
    pub const ALL: [Mode; 3] = [Mode::Event, Mode::Busy, Mode::Uds];

    /// The name used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Event => "event",
            Mode::Busy => "busy",
            Mode::Uds => "uds",
        }
    }

    fn parse(s: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.name() == s)
    }
}

/// A payload size of the sweep, named after the message it stands for.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Payload {
    /// What it stands for (`ScanMsg, 360 rays`).
    pub name: String,
    /// Bytes.
    pub bytes: usize,
}

/// Bytes of a `ScanMsg` that carries `rays` beams: everything before the ranges and `rays`
/// ranges (the message itself always has room for [`stem_msgs::MAX_RAYS`]).
pub fn scan_bytes(rays: usize) -> usize {
    std::mem::offset_of!(stem_msgs::ScanMsg, ranges) + rays * std::mem::size_of::<f64>()
}

/// Bytes of a `PolytopesMsg` that carries `nd` polygons: the header and counts, and `nd`
/// polygons of vertices and half-planes (the message always has room for
/// [`stem_msgs::MAX_DRONES`]; at `nd = 16` this is its size).
pub fn polytopes_bytes(nd: usize) -> usize {
    use stem_msgs::PolytopesMsg as P;
    let fixed = std::mem::offset_of!(P, vertices);
    let per_polygon = (std::mem::size_of::<P>() - fixed) / stem_msgs::MAX_DRONES;
    fixed + nd * per_polygon
}

/// The sweep: `StateMsg`, `ScanMsg` at 360 and 1440 rays, `PolytopesMsg` at Nd = 3, 10, 16.
pub fn payloads() -> Vec<Payload> {
    let mut out = vec![Payload {
        name: "StateMsg".into(),
        bytes: std::mem::size_of::<stem_msgs::StateMsg>(),
    }];
    for rays in [360, 1440] {
        out.push(Payload {
            name: format!("ScanMsg, {rays} rays"),
            bytes: scan_bytes(rays),
        });
    }
    for nd in [3, 10, 16] {
        out.push(Payload {
            name: format!("PolytopesMsg, Nd = {nd}"),
            bytes: polytopes_bytes(nd),
        });
    }
    out
}

/// Percentiles of the hop latency of one measurement, microseconds (nearest rank).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct HopStats {
    /// Hops measured (replies lost are not counted; see `lost`).
    pub samples: usize,
    /// Replies that did not come within the reply timeout.
    pub lost: usize,
    /// Mean.
    pub mean_us: f64,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Maximum.
    pub max_us: f64,
}

impl HopStats {
    /// Of hop times in nanoseconds.
    pub fn of_ns(hops: &[u64], lost: usize) -> Self {
        let mut v: Vec<f64> = hops.iter().map(|&h| h as f64 / 1000.0).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n == 0 {
            return Self {
                lost,
                ..Self::default()
            };
        }
        let rank = |p: f64| stem_core::sim::Percentiles::rank_sorted(&v, p);
        Self {
            samples: n,
            lost,
            mean_us: v.iter().sum::<f64>() / n as f64,
            p50_us: rank(0.50),
            p90_us: rank(0.90),
            p99_us: rank(0.99),
            max_us: v[n - 1],
        }
    }
}

/// Options of a measurement.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Hops measured.
    pub samples: usize,
    /// Exchanges before the measured ones (connection set-up, caches, page faults).
    pub warmup: usize,
    /// Pause before each measured exchange (0: back to back). With a pause of a tick's order
    /// both processes sleep between hops, as the graph's stages do, and each hop pays for
    /// waking an idle core.
    pub gap: Duration,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            samples: 5000,
            warmup: 200,
            gap: Duration::ZERO,
        }
    }
}

/// One ping-pong of `bytes` per message in `mode` with a fresh pong process.
pub fn measure(mode: Mode, bytes: usize, opts: Options) -> Result<HopStats> {
    if bytes < MIN_BYTES {
        return Err(RuntimeError::Failed(format!(
            "payload of {bytes} bytes: at least {MIN_BYTES}"
        )));
    }
    let run = unique_run();
    match mode {
        Mode::Event | Mode::Busy => ping_iceoryx2(mode, bytes, &run, opts),
        Mode::Uds => ping_uds(bytes, &run, opts),
    }
}

/// Every mode of the sweep at one payload size, in [`Mode::ALL`] order.
pub fn measure_all(bytes: usize, opts: Options) -> Result<Vec<(Mode, HopStats)>> {
    Mode::ALL
        .into_iter()
        .map(|m| measure(m, bytes, opts).map(|s| (m, s)))
        .collect()
}

/// A run name no other measurement of this machine uses at the same time.
fn unique_run() -> String {
    static N: AtomicU64 = AtomicU64::new(0);
    format!(
        "floor-{}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed),
        now_ns() % 1_000_000_000
    )
}

/// The pong process; killed (and reaped) on drop if it has not exited by then.
struct PongProcess(Child);

impl PongProcess {
    fn spawn(mode: Mode, bytes: usize, run: &str, extra: Option<&Path>) -> Result<Self> {
        let exe = std::env::current_exe().map_err(|e| err("current executable", e))?;
        let mut cmd = Command::new(exe);
        cmd.arg(PONG_FLAG)
            .arg(mode.name())
            .arg(bytes.to_string())
            .arg(run)
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        if let Some(p) = extra {
            cmd.arg(p);
        }
        cmd.spawn()
            .map(PongProcess)
            .map_err(|e| err("starting the pong process", e))
    }

    /// Waits up to `timeout` for the pong to exit on its own.
    fn finish(&mut self, timeout: Duration) {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for PongProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

fn put_u64(buf: &mut [u8], at: usize, v: u64) {
    buf[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

fn get_u64(buf: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&buf[at..at + 8]);
    u64::from_le_bytes(a)
}

/// The iceoryx2 ports of one side: a publisher (and notifier) towards the other side, a
/// subscriber (and listener) from it.
struct Side {
    node: Node<Ipc>,
    publisher: Publisher<Ipc, [u8], ()>,
    notifier: Notifier<Ipc>,
    subscriber: Subscriber<Ipc, [u8], ()>,
    listener: Listener<Ipc>,
}

impl Side {
    fn open(run: &str, role: &str, out_topic: &str, in_topic: &str, bytes: usize) -> Result<Self> {
        let cfg = stem_runtime::config()?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(role).map_err(|e| err("node name", e))?)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(|e| err("creating the iceoryx2 node", e))?;
        let service = |topic: &str| {
            ServiceName::new(&format!("stem/{run}/{topic}")).map_err(|e| err("service name", e))
        };
        let pubsub = |topic: &str| {
            node.service_builder(&service(topic)?)
                .publish_subscribe::<[u8]>()
                .max_publishers(1)
                .max_subscribers(1)
                .history_size(0)
                .subscriber_max_buffer_size(4)
                .open_or_create()
                .map_err(|e| err(format!("opening `{topic}`"), e))
        };
        let event = |topic: &str| {
            node.service_builder(&service(topic)?)
                .event()
                .open_or_create()
                .map_err(|e| err(format!("opening event `{topic}`"), e))
        };
        let publisher = pubsub(out_topic)?
            .publisher_builder()
            .initial_max_slice_len(bytes)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| err("publisher", e))?;
        let notifier = event(out_topic)?
            .notifier_builder()
            .create()
            .map_err(|e| err("notifier", e))?;
        let subscriber = pubsub(in_topic)?
            .subscriber_builder()
            .create()
            .map_err(|e| err("subscriber", e))?;
        let listener = event(in_topic)?
            .listener_builder()
            .create()
            .map_err(|e| err("listener", e))?;
        Ok(Self {
            node,
            publisher,
            notifier,
            subscriber,
            listener,
        })
    }

    /// Fills a sample with `template` carrying `seq`, then writes `turnaround(now)` into it
    /// (the pong's turnaround; 0 for the ping), sends it and, in event mode, notifies.
    /// Returns the stamp taken after the fill, just before the send.
    fn send(
        &self,
        template: &mut [u8],
        seq: u64,
        event: bool,
        turnaround_since: Option<u64>,
    ) -> Result<u64> {
        put_u64(template, 0, seq);
        let sample = self
            .publisher
            .loan_slice_uninit(template.len())
            .map_err(|e| err("loan", e))?;
        let mut sample = sample.write_from_slice(template);
        let t = now_ns();
        if let Some(tr) = turnaround_since {
            put_u64(sample.payload_mut(), 8, t.saturating_sub(tr));
        }
        sample.send().map_err(|e| err("send", e))?;
        if event {
            self.notifier.notify().map_err(|e| err("notify", e))?;
        }
        Ok(t)
    }
}

fn ping_iceoryx2(mode: Mode, bytes: usize, run: &str, opts: Options) -> Result<HopStats> {
    let event = mode == Mode::Event;
    let side = Side::open(run, "floor-ping", "ping", "pong", bytes)?;
    let ws = stem_runtime::waitset()?;
    let _guard = ws
        .attach_notification(&side.listener)
        .map_err(|e| err("attaching the listener", e))?;
    let mut pong = PongProcess::spawn(mode, bytes, run, None)?;

    // One exchange: Some(hop ns) or None when the reply did not come in time.
    let mut template = vec![0xa5u8; bytes];
    let mut exchange = |seq: u64| -> Result<Option<u64>> {
        let t0 = side.send(&mut template, seq, event, None)?;
        let deadline = t0 + REPLY_TIMEOUT.as_nanos() as u64;
        loop {
            if event {
                let _ = side.listener.try_wait(|_| {});
            }
            while let Some(s) = side.subscriber.receive().map_err(|e| err("receive", e))? {
                let t1 = now_ns();
                let p = s.payload();
                if p.len() >= MIN_BYTES && get_u64(p, 0) == seq {
                    let rtt = t1.saturating_sub(t0).saturating_sub(get_u64(p, 8));
                    return Ok(Some(rtt / 2));
                }
            }
            let now = now_ns();
            if now >= deadline {
                return Ok(None);
            }
            if event {
                if stem_runtime::wait(&ws, Duration::from_nanos(deadline - now))? == Wake::Stop {
                    return Err(RuntimeError::Failed("interrupted".into()));
                }
            } else {
                std::hint::spin_loop();
            }
        }
    };

    // Handshake: probe until the pong answers (its ports connect when it sends).
    let mut seq = 0u64;
    let start = Instant::now();
    loop {
        seq += 1;
        if exchange(seq)?.is_some() {
            break;
        }
        if let Ok(Some(status)) = pong.0.try_wait() {
            return Err(RuntimeError::Failed(format!(
                "the pong process ended: {status}"
            )));
        }
        if start.elapsed() > HANDSHAKE {
            return Err(RuntimeError::Failed(
                "the pong process did not answer".into(),
            ));
        }
    }
    for _ in 0..opts.warmup {
        seq += 1;
        exchange(seq)?;
    }
    let mut hops = Vec::with_capacity(opts.samples);
    let mut lost = 0;
    for _ in 0..opts.samples {
        seq += 1;
        if !opts.gap.is_zero() {
            std::thread::sleep(opts.gap);
        }
        match exchange(seq)? {
            Some(h) => hops.push(h),
            None => lost += 1,
        }
    }

    side.send(&mut vec![0u8; bytes], STOP, event, None)?;
    pong.finish(Duration::from_secs(2));
    Ok(HopStats::of_ns(&hops, lost))
}

fn socket_path(run: &str) -> PathBuf {
    std::env::temp_dir().join(format!("stem-{run}.sock"))
}

/// Removes the socket file when dropped.
struct SocketFile(PathBuf);

impl Drop for SocketFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn ping_uds(bytes: usize, run: &str, opts: Options) -> Result<HopStats> {
    let path = socket_path(run);
    let listener = UnixListener::bind(&path).map_err(|e| err("binding the socket", e))?;
    let _file = SocketFile(path.clone());
    listener
        .set_nonblocking(true)
        .map_err(|e| err("socket", e))?;
    let mut pong = PongProcess::spawn(Mode::Uds, bytes, run, Some(&path))?;
    let start = Instant::now();
    let mut stream = loop {
        match listener.accept() {
            Ok((s, _)) => break s,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if let Ok(Some(status)) = pong.0.try_wait() {
                    return Err(RuntimeError::Failed(format!(
                        "the pong process ended: {status}"
                    )));
                }
                if start.elapsed() > HANDSHAKE {
                    return Err(RuntimeError::Failed(
                        "the pong process did not connect".into(),
                    ));
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(err("accept", e)),
        }
    };
    stream
        .set_nonblocking(false)
        .map_err(|e| err("socket", e))?;
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .map_err(|e| err("socket", e))?;
    let template = vec![0xa5u8; bytes];
    let mut out = vec![0u8; bytes];
    let mut back = vec![0u8; bytes];
    let mut exchange = |seq: u64| -> Result<u64> {
        out.copy_from_slice(&template);
        put_u64(&mut out, 0, seq);
        let t0 = now_ns();
        stream.write_all(&out).map_err(|e| err("write", e))?;
        stream.read_exact(&mut back).map_err(|e| err("read", e))?;
        let t1 = now_ns();
        if get_u64(&back, 0) != seq {
            return Err(RuntimeError::Failed("reply out of sequence".into()));
        }
        Ok(t1.saturating_sub(t0).saturating_sub(get_u64(&back, 8)) / 2)
    };
    let mut seq = 0;
    for _ in 0..opts.warmup {
        seq += 1;
        exchange(seq)?;
    }
    let mut hops = Vec::with_capacity(opts.samples);
    for _ in 0..opts.samples {
        seq += 1;
        hops.push(exchange(seq)?);
    }
    drop(stream);
    pong.finish(Duration::from_secs(2));
    Ok(HopStats::of_ns(&hops, 0))
}

/// The pong's command line, after [`PONG_FLAG`]: `MODE BYTES RUN [SOCKET]`.
#[derive(clap::Parser, Debug)]
#[command(name = PONG_FLAG)]
struct PongArgs {
    /// Transport and wake-up mode: event, busy or uds.
    #[arg(value_parser = parse_mode)]
    mode: Mode,
    /// Payload size, bytes.
    bytes: usize,
    /// The measurement's run name (its iceoryx2 services).
    run: String,
    /// The ping's Unix-domain socket (mode uds).
    socket: Option<PathBuf>,
}

/// A [`Mode`] by its name, for the pong's command line.
fn parse_mode(s: &str) -> std::result::Result<Mode, String> {
    Mode::parse(s).ok_or_else(|| format!("unknown mode `{s}`"))
}

/// When this process was started as a pong ([`PONG_FLAG`] first), serves the ping and returns
/// the exit code; otherwise `None`. Call it first in `main` of every binary that measures.
pub fn serve_pong_if_asked() -> Option<ExitCode> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) != Some(PONG_FLAG) {
        return None;
    }
    stem_runtime::exit_with_parent();
    // The flag stands where clap expects the binary's name.
    let Ok(pong) = <PongArgs as clap::Parser>::try_parse_from(&args) else {
        eprintln!("{PONG_FLAG} MODE BYTES RUN [SOCKET]: bad arguments {args:?}");
        return Some(ExitCode::from(2));
    };
    let result = match pong.mode {
        Mode::Event | Mode::Busy => pong_iceoryx2(pong.mode, pong.bytes, &pong.run),
        Mode::Uds => match &pong.socket {
            Some(p) => pong_uds(pong.bytes, p),
            None => Err(RuntimeError::Failed("no socket path".into())),
        },
    };
    Some(match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("floor pong: {e}");
            ExitCode::from(1)
        }
    })
}

fn pong_iceoryx2(mode: Mode, bytes: usize, run: &str) -> Result<()> {
    let event = mode == Mode::Event;
    let side = Side::open(run, "floor-pong", "pong", "ping", bytes)?;
    let ws = stem_runtime::waitset()?;
    let _guard = ws
        .attach_notification(&side.listener)
        .map_err(|e| err("attaching the listener", e))?;
    let mut template = vec![0xa5u8; bytes];
    let mut last = Instant::now();
    let mut spins = 0u32;
    loop {
        if event {
            if stem_runtime::wait(&ws, Duration::from_secs(1))? == Wake::Stop {
                return Ok(());
            }
            let _ = side.listener.try_wait(|_| {});
        }
        let mut got = false;
        while let Some(s) = side.subscriber.receive().map_err(|e| err("receive", e))? {
            let tr = now_ns();
            let p = s.payload();
            if p.len() < MIN_BYTES {
                continue;
            }
            let seq = get_u64(p, 0);
            drop(s);
            if seq == STOP {
                return Ok(());
            }
            side.send(&mut template, seq, event, Some(tr))?;
            got = true;
        }
        if got {
            last = Instant::now();
            continue;
        }
        if !event {
            std::hint::spin_loop();
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(65_536) {
                continue;
            }
            if side.node.wait(Duration::ZERO).is_err() {
                return Ok(());
            }
        }
        if last.elapsed() > PONG_IDLE {
            return Err(RuntimeError::Failed(format!(
                "no message for {PONG_IDLE:?}"
            )));
        }
    }
}

fn pong_uds(bytes: usize, path: &Path) -> Result<()> {
    let mut stream = UnixStream::connect(path).map_err(|e| err("connect", e))?;
    stream
        .set_read_timeout(Some(PONG_IDLE))
        .map_err(|e| err("socket", e))?;
    let template = vec![0xa5u8; bytes];
    let mut msg = vec![0u8; bytes];
    let mut reply = vec![0u8; bytes];
    loop {
        match stream.read_exact(&mut msg) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(()),
            Err(e) => return Err(err("read", e)),
        }
        let tr = now_ns();
        reply.copy_from_slice(&template);
        put_u64(&mut reply, 0, get_u64(&msg, 0));
        put_u64(&mut reply, 8, now_ns().saturating_sub(tr));
        stream.write_all(&reply).map_err(|e| err("write", e))?;
    }
}
