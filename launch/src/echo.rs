//! `stem echo RUN TOPIC [--hz] [--count N]`: the messages of a live topic, decoded, or its rate
//! and latency (issue 20). It joins the run as one more subscriber (role `echo-<pid>`); every
//! control-loop topic is keep-last, so a slow terminal never slows the graph.

use crate::CliError;
use std::time::{Duration, Instant};
use stem_msgs::{DirectiveMsg, Message, PolytopesMsg, ReferenceMsg, ScanMsg, StateMsg, topic};
use stem_runtime::{Bus, In, Wake, wait, waitset};

/// Arguments of `stem echo`.
#[derive(clap::Args, Debug)]
pub struct EchoArgs {
    /// Run name (as `stem ps` lists it).
    pub run: String,
    /// Topic: state, scan/<sensor> (0 the GS), polytopes, directive or reference.
    pub topic: String,
    /// Print the rate and the publish-to-receive latency once a second instead of messages.
    #[arg(long)]
    pub hz: bool,
    /// Stop after N messages (or N one-second reports with --hz).
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    /// Stop when nothing arrives for this many seconds (default 10).
    #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
    pub idle: f64,
}

/// One message as a JSON line: the header and the payload's main fields.
trait Echo: Message {
    fn echo(&self) -> serde_json::Value;
}

fn header(m: &impl Message) -> serde_json::Value {
    let h = m.header();
    serde_json::json!({ "tick": h.tick, "t": h.t, "role": h.role(), "compute_us": h.compute_ns as f64 * 1e-3 })
}

impl Echo for StateMsg {
    fn echo(&self) -> serde_json::Value {
        let nd = (self.nd as usize).min(stem_msgs::MAX_DRONES);
        serde_json::json!({
            "header": header(self), "nd": nd, "flags": self.flags,
            "positions": &self.positions[..nd], "velocities": &self.velocities[..nd],
        })
    }
}

impl Echo for ScanMsg {
    fn echo(&self) -> serde_json::Value {
        let n = (self.rays as usize).min(stem_msgs::MAX_RAYS);
        let hits: Vec<f64> = self.ranges[..n]
            .iter()
            .copied()
            .filter(|r| *r < self.range_max)
            .collect();
        let nearest = hits.iter().copied().fold(f64::INFINITY, f64::min);
        serde_json::json!({
            "header": header(self), "sensor": self.sensor, "rays": n, "origin": self.origin,
            "hits": hits.len(), "nearest": if nearest.is_finite() { Some(nearest) } else { None },
        })
    }
}

impl Echo for PolytopesMsg {
    fn echo(&self) -> serde_json::Value {
        let n = (self.count as usize).min(stem_msgs::MAX_DRONES);
        serde_json::json!({
            "header": header(self), "count": n, "vertex_counts": &self.vertex_counts[..n],
            "pair_flags": &self.pair_flags[..n], "insets": &self.insets[..n],
        })
    }
}

impl Echo for DirectiveMsg {
    fn echo(&self) -> serde_json::Value {
        let d = self.directive();
        let v = |p: &stem_core::Vec2| [p.x, p.y];
        serde_json::json!({
            "header": header(self), "phase": d.phase,
            "strategy": stem_core::strategy::name_or_empty(&d.strategy),
            "outcome": self.outcome, "goals": d.goals.iter().map(v).collect::<Vec<_>>(),
            "targets": d.targets.map(|t| t.iter().map(v).collect::<Vec<_>>()),
            "mapped": d.mapped.len(),
        })
    }
}

impl Echo for ReferenceMsg {
    fn echo(&self) -> serde_json::Value {
        let nd = (self.nd as usize).min(stem_msgs::MAX_DRONES);
        serde_json::json!({
            "header": header(self), "outcome": self.outcome, "steps": self.steps,
            "references": &self.references[..nd], "stats": self.stats,
        })
    }
}

/// Echoes the topic of a live run.
pub fn run(args: &EchoArgs) -> Result<u8, CliError> {
    let t = args.topic.as_str();
    match t {
        topic::STATE => echo::<StateMsg>(args),
        topic::POLYTOPES => echo::<PolytopesMsg>(args),
        topic::DIRECTIVE => echo::<DirectiveMsg>(args),
        topic::REFERENCE => echo::<ReferenceMsg>(args),
        _ if t
            .strip_prefix("scan/")
            .is_some_and(|s| s.parse::<usize>().is_ok()) =>
        {
            echo::<ScanMsg>(args)
        }
        topic::PHYSICS | topic::REPORT => Err(CliError::Input(format!(
            "topic `{t}` is lossless (the recorder's): a subscriber that reads slowly would hold \
             the graph back, so stem echo does not subscribe to it"
        ))),
        _ => Err(CliError::Input(format!(
            "unknown topic `{t}`: expected state, scan/<sensor>, polytopes, directive or reference"
        ))),
    }
}

fn live(run: &str) -> Result<bool, CliError> {
    Ok(stem_runtime::nodes()
        .map_err(|e| CliError::Internal(e.to_string()))?
        .iter()
        .any(|n| n.run == run && n.state == "alive"))
}

fn echo<T: Echo>(args: &EchoArgs) -> Result<u8, CliError> {
    if !live(&args.run)? {
        return Err(CliError::Input(format!(
            "no live run `{}` (stem ps lists the runs of this user)",
            args.run
        )));
    }
    let ipc = |e: stem_runtime::RuntimeError| CliError::Internal(e.to_string());
    let bus = Bus::new(&args.run, &format!("echo-{}", std::process::id())).map_err(ipc)?;
    let input: In<T> = bus.subscriber::<T>(&args.topic).map_err(ipc)?;
    let ws = waitset().map_err(ipc)?;
    let _g = ws
        .attach_notification(input.listener())
        .map_err(|e| CliError::Internal(format!("attach: {e:?}")))?;
    let (mut printed, mut last_msg) = (0u64, Instant::now());
    let mut window = (Instant::now(), Vec::<u64>::new());
    let idle = Duration::from_secs_f64(args.idle.max(0.1));
    while args.count.is_none_or(|n| printed < n) {
        if wait(&ws, Duration::from_millis(100)).map_err(ipc)? == Wake::Stop {
            break;
        }
        let mut lines = Vec::new();
        input
            .drain(|m, recv| {
                if args.hz {
                    window.1.push(recv.saturating_sub(m.header().stamp_ns));
                } else {
                    lines.push(m.echo().to_string());
                }
            })
            .map_err(ipc)?;
        if !lines.is_empty() || !window.1.is_empty() {
            last_msg = Instant::now();
        }
        for l in lines {
            if args.count.is_some_and(|n| printed >= n) {
                break;
            }
            println!("{l}");
            printed += 1;
        }
        if args.hz && window.0.elapsed() >= Duration::from_secs(1) {
            let secs = window.0.elapsed().as_secs_f64();
            let lat = stem_runtime::percentiles_us(&window.1);
            println!(
                "{}",
                serde_json::json!({ "topic": args.topic, "hz": window.1.len() as f64 / secs, "latency": lat })
            );
            printed += 1;
            window = (Instant::now(), Vec::new());
        }
        if last_msg.elapsed() > idle {
            eprintln!("stem echo: nothing on `{}` for {:?}", args.topic, idle);
            break;
        }
    }
    Ok(0)
}
