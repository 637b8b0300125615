//! Relaying a run's topics between hosts (issue 22): the bytes of a message as they are in
//! shared memory ([`RawIn`], [`RawOut`]), and the pure bookkeeping of what a host's bridge
//! must carry ([`Announce`], [`plan`]).
//!
//! Each host of a multi-host graph is an iceoryx2 domain of its own ([`crate::DOMAIN_ENV`]).
//! Its bridge announces, per topic, what the host's own processes have: real publishers, real
//! subscribers (its *demand*), and which remote hosts it already forwards the topic to (its
//! *cover*). From every host's announcement each bridge derives, per topic:
//!
//! - **proxies**: one subscriber in its own domain per subscriber that a remote host has,
//!   when the topic is published here. The publisher's domain then counts the same
//!   subscribers as the one-host graph (the physics' readiness wait means the same), and a
//!   lossless topic (`report`) waits for the remote reader as it would for a local one.
//! - **incoming**: a local publisher that re-publishes the remote samples, when the host has a
//!   subscriber of a topic that a remote host publishes *and already forwards to this host*.
//!   So a topic's publisher appears in a subscriber's domain only once nothing it sends can be
//!   lost on the way, and the physics' wait for every topic's publisher still means "every
//!   stage is up".
//!
//! A relayed message keeps its bytes, header included: the role, tick and publish stamp of the
//! stage that sent it. The receive-side checks pass it as they pass the stage's own, and the
//! edge latency of a bridged hop is measured from the original publish. Both hosts must share
//! the architecture (the `#[repr(C)]` layouts are compared by size and type name).

use crate::{Bus, Ipc, Result, RuntimeError};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use stem_msgs::Message;

/// The bytes of a message in place.
#[allow(unsafe_code)]
fn bytes_of<T: Message>(m: &T) -> &[u8] {
    // SAFETY: `m` is a live `#[repr(C)]` message (plain integers, floats and arrays of them,
    // `ZeroCopySend`); its `size_of::<T>()` bytes stay readable for the borrow.
    unsafe { std::slice::from_raw_parts((m as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// A copy of a message's bytes (the planner's requests and answers cross hosts so).
pub fn to_bytes<T: Message>(m: &T) -> Vec<u8> {
    bytes_of(m).to_vec()
}

/// The message of type `T` whose bytes are `b` ([`to_bytes`]); `None` for a length other
/// than `T`'s.
#[allow(unsafe_code)]
pub fn from_bytes<T: Message>(b: &[u8]) -> Option<T> {
    if b.len() != std::mem::size_of::<T>() {
        return None;
    }
    let mut m = std::mem::MaybeUninit::<T>::uninit();
    // SAFETY: `b` has `T`'s size and every field of a message is a plain number, so any bytes
    // are a valid `T` (as in [`RawOut::send`]).
    unsafe {
        std::ptr::copy_nonoverlapping(b.as_ptr(), m.as_mut_ptr().cast::<u8>(), b.len());
        Some(m.assume_init())
    }
}

/// A subscriber that hands on the bytes of every sample, unchecked (the bridge forwards them;
/// the receiving stages check them).
pub struct RawIn<T: Message> {
    subscriber: Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    topic: String,
}

/// The publisher id of a sample's sender.
pub type PublisherId = iceoryx2::identifiers::UniquePublisherId;

impl<T: Message> RawIn<T> {
    /// The listener to attach to a wait set.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Hands every waiting sample's bytes to `f`, except those sent by `skip` (the bridge's
    /// own re-publisher: nothing is echoed back). Returns how many were handed on.
    pub fn drain(&self, skip: Option<PublisherId>, mut f: impl FnMut(&[u8])) -> Result<usize> {
        let _ = self.listener.try_wait(|_| {});
        let mut n = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    if skip == Some(sample.header().publisher_id()) {
                        continue;
                    }
                    f(bytes_of(sample.payload()));
                    n += 1;
                }
                Ok(None) => return Ok(n),
                Err(e) => return Err(RuntimeError::ipc(format!("receive on `{}`", self.topic), e)),
            }
        }
    }
}

/// A publisher that sends given bytes as a message, header untouched.
pub struct RawOut<T: Message> {
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    topic: String,
}

impl<T: Message> RawOut<T> {
    /// This publisher's id.
    pub fn id(&self) -> PublisherId {
        self.publisher.id()
    }

    /// Sends `bytes` (a message of type `T` as [`RawIn::drain`] gave it) and wakes the
    /// subscribers. A length other than `T`'s is refused with an error.
    #[allow(unsafe_code)]
    pub fn send(&self, bytes: &[u8]) -> Result<()> {
        let size = std::mem::size_of::<T>();
        if bytes.len() != size {
            return Err(RuntimeError::Input(format!(
                "a relayed message on `{}` of {} bytes, expected {size}",
                self.topic,
                bytes.len()
            )));
        }
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RuntimeError::ipc(format!("loan on `{}`", self.topic), e))?;
        let dst = sample.payload_mut().as_mut_ptr().cast::<u8>();
        // SAFETY: `dst` is the sample's `size` bytes; `bytes` is a message of the same type
        // (same size, checked; the topic's type, by its key) whose every field is a plain
        // number, so any bytes are a valid `T`.
        let sample = unsafe {
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), dst, size);
            sample.assume_init()
        };
        sample
            .send()
            .map_err(|e| RuntimeError::ipc(format!("send on `{}`", self.topic), e))?;
        self.notifier
            .notify()
            .map_err(|e| RuntimeError::ipc(format!("notify on `{}`", self.topic), e))?;
        Ok(())
    }
}

/// The publisher and subscriber counts of one topic, with its service kept open (reading
/// them is then a look at shared memory, not an open of the service).
pub struct TopicWatch<T: Message> {
    factory: crate::PubSub<T>,
}

impl<T: Message> TopicWatch<T> {
    /// Publishers and subscribers now connected.
    pub fn counts(&self) -> (usize, usize) {
        let d = self.factory.dynamic_config();
        (d.number_of_publishers(), d.number_of_subscribers())
    }
}

impl Bus {
    /// A [`TopicWatch`] of `topic`.
    pub fn topic_watch<T: Message>(&self, topic: &str) -> Result<TopicWatch<T>> {
        Ok(TopicWatch {
            factory: self.pubsub::<T>(topic)?,
        })
    }

    /// A [`RawIn`] of `topic` (the graph's settings for it).
    pub fn raw_subscriber<T: Message>(&self, topic: &str) -> Result<RawIn<T>> {
        let (subscriber, listener) = self.subscriber_ports::<T>(topic)?;
        Ok(RawIn {
            subscriber,
            listener,
            topic: topic.into(),
        })
    }

    /// A [`RawOut`] of `topic` (the graph's settings for it).
    pub fn raw_publisher<T: Message>(&self, topic: &str) -> Result<RawOut<T>> {
        let (publisher, notifier) = self.publisher_ports::<T>(topic)?;
        Ok(RawOut {
            publisher,
            notifier,
            topic: topic.into(),
        })
    }
}

impl crate::PlanClient {
    /// Sends `req` as it is (a new id) and waits at most `wait` for its response, returned as
    /// it is; `None` when none came or no planner holds the request any more. The bridge's side
    /// of a supervisor on another host.
    pub fn ask_raw(
        &mut self,
        req: &stem_msgs::PlanRequestMsg,
        wait: std::time::Duration,
        stop: &mut dyn FnMut() -> bool,
    ) -> Result<Option<stem_msgs::PlanResponseMsg>> {
        let id = self.next_id;
        self.next_id += 1;
        let mut r = *req;
        r.id = id;
        let pending = self
            .client
            .send_copy(r)
            .map_err(|e| RuntimeError::ipc("plan request send", e))?;
        self.notify_request
            .notify()
            .map_err(|e| RuntimeError::ipc("plan request notify", e))?;
        let sent = std::time::Instant::now();
        while sent.elapsed() < wait {
            while let Some(resp) = pending
                .receive()
                .map_err(|e| RuntimeError::ipc("plan response", e))?
            {
                if resp.payload().id == id {
                    return Ok(Some(*resp.payload()));
                }
            }
            if !pending.is_connected() || stop() {
                return Ok(None);
            }
            let _ = self
                .response
                .timed_wait(|_| {}, std::time::Duration::from_millis(5));
        }
        Ok(None)
    }
}

/// What one host's own processes have of one topic.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TopicCounts {
    /// Publishers (the bridge's own re-publisher not counted).
    pub pubs: usize,
    /// Subscribers (the bridge's proxies not counted): the host's demand.
    pub subs: usize,
    /// The remote hosts this host forwards the topic to (their demand is in its proxies).
    #[serde(default, skip_serializing_if = "BTreeSet::is_empty")]
    pub cover: BTreeSet<String>,
}

/// A bridge's announcement of its host, sent over Zenoh whenever it changes and every
/// [`ANNOUNCE_EVERY_MS`] ms.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Announce {
    /// The host.
    pub host: String,
    /// Counter of announcements (a restarted bridge starts again at 0).
    pub seq: u64,
    /// The bridge is leaving: its host demands and forwards nothing any more.
    #[serde(default)]
    pub bye: bool,
    /// Per topic.
    pub topics: BTreeMap<String, TopicCounts>,
    /// A planner (a server of the `plan` request-response) runs here.
    #[serde(default)]
    pub planner: bool,
}

/// How often a bridge announces its host when nothing changes.
pub const ANNOUNCE_EVERY_MS: u64 = 100;

/// A host not heard of for this long is taken as gone (its demand and cover dropped) until it
/// is heard again: a cut link or a dead bridge.
pub const HOST_TIMEOUT_MS: u64 = 2000;

/// What a host's bridge must run for the local counts `local` (its own ports left out) and the
/// remote hosts' latest announcements.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Plan {
    /// Proxy subscribers per topic published here: the remote subscribers' count.
    pub proxies: BTreeMap<String, usize>,
    /// The remote hosts whose demand the proxies carry, per topic.
    pub cover: BTreeMap<String, BTreeSet<String>>,
    /// Topics to re-publish here: subscribed here, published on a host that forwards them here.
    pub incoming: BTreeSet<String>,
}

/// The bridge's ports for `local` and `remotes` (see the module's text). Pure.
pub fn plan(host: &str, local: &BTreeMap<String, TopicCounts>, remotes: &[Announce]) -> Plan {
    let mut out = Plan::default();
    let live: Vec<&Announce> = remotes
        .iter()
        .filter(|a| !a.bye && a.host != host)
        .collect();
    for (t, c) in local {
        if c.pubs > 0 {
            let mut n = 0;
            let mut cover = BTreeSet::new();
            for a in &live {
                if let Some(rc) = a.topics.get(t)
                    && rc.subs > 0
                {
                    n += rc.subs;
                    cover.insert(a.host.clone());
                }
            }
            if n > 0 {
                out.proxies.insert(t.clone(), n);
                out.cover.insert(t.clone(), cover);
            }
        }
        if c.subs > 0
            && live.iter().any(|a| {
                a.topics
                    .get(t)
                    .is_some_and(|rc| rc.pubs > 0 && rc.cover.contains(host))
            })
        {
            out.incoming.insert(t.clone());
        }
    }
    out
}

/// The Zenoh key of a host's announcements in run `run` (no `@` chunk: Zenoh's wildcards
/// never match those).
pub fn announce_key(run: &str, host: &str) -> String {
    format!("stem/{run}/host/{host}")
}

/// The Zenoh key of the samples of `topic` sent by `host` in run `run`.
pub fn data_key(run: &str, host: &str, topic: &str) -> String {
    format!("stem/{run}/data/{host}/{topic}")
}

/// The Zenoh key of the planner's queryable in run `run` (declared by the bridge of the
/// planner's host).
pub fn plan_key(run: &str) -> String {
    format!("stem/{run}/plan")
}

/// What a key of run `run` carries: `(true, host, "")` an announcement, `(false, host,
/// topic)` a sample.
pub fn parse_key<'a>(run: &str, key: &'a str) -> Option<(bool, &'a str, &'a str)> {
    let rest = key
        .strip_prefix("stem/")?
        .strip_prefix(run)?
        .strip_prefix('/')?;
    if let Some(h) = rest.strip_prefix("host/") {
        return Some((true, h, ""));
    }
    let rest = rest.strip_prefix("data/")?;
    let (h, t) = rest.split_once('/')?;
    Some((false, h, t))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(pairs: &[(&str, usize, usize, &[&str])]) -> BTreeMap<String, TopicCounts> {
        pairs
            .iter()
            .map(|(t, p, s, c)| {
                (
                    t.to_string(),
                    TopicCounts {
                        pubs: *p,
                        subs: *s,
                        cover: c.iter().map(|h| h.to_string()).collect(),
                    },
                )
            })
            .collect()
    }

    fn announce(host: &str, c: BTreeMap<String, TopicCounts>) -> Announce {
        Announce {
            host: host.into(),
            seq: 1,
            bye: false,
            topics: c,
            planner: false,
        }
    }

    /// The start-up of a GS host (physics, the recorder) and one drone host (its LiDAR): each
    /// step is what the two bridges do with the other's latest announcement, and no topic's
    /// publisher appears where its samples could still be lost.
    #[test]
    fn a_topic_is_republished_only_where_its_publisher_forwards_it() {
        // The drone's LiDAR is up: it reads `state`, publishes `scan/1`.
        let drone = counts(&[("state", 0, 1, &[]), ("scan/1", 1, 0, &[])]);
        // The GS: physics publishes `state`; four stages read `scan/1`.
        let gs = counts(&[("state", 1, 4, &[]), ("scan/1", 0, 4, &[])]);
        // Nothing announced yet: no ports.
        assert_eq!(plan("gs", &gs, &[]), Plan::default());
        // The GS hears the drone: one proxy of `state` (the LiDAR), no `scan/1` yet (the drone
        // does not forward it to the GS yet).
        let p = plan("gs", &gs, &[announce("drone-1", drone.clone())]);
        assert_eq!(p.proxies.get("state"), Some(&1));
        assert!(p.incoming.is_empty());
        // The drone hears the GS (which now covers it for `state`): four proxies of `scan/1`,
        // and `state` re-published on the drone.
        let mut gs2 = gs.clone();
        gs2.get_mut("state")
            .map(|c| c.cover.insert("drone-1".into()));
        let d = plan("drone-1", &drone, &[announce("gs", gs2.clone())]);
        assert_eq!(d.proxies.get("scan/1"), Some(&4));
        assert_eq!(d.incoming, BTreeSet::from(["state".to_string()]));
        // Once the drone covers the GS for `scan/1`, the GS re-publishes it.
        let mut drone2 = drone.clone();
        drone2
            .get_mut("scan/1")
            .map(|c| c.cover.insert("gs".into()));
        let p = plan("gs", &gs, &[announce("drone-1", drone2)]);
        assert_eq!(p.incoming, BTreeSet::from(["scan/1".to_string()]));
        assert_eq!(p.cover.get("state").map(|c| c.len()), Some(1));
        // A bridge that says goodbye is forgotten.
        let mut bye = announce("drone-1", drone);
        bye.bye = true;
        assert_eq!(plan("gs", &gs, &[bye]), Plan::default());
    }

    #[test]
    fn keys_name_the_host_and_the_topic() {
        let k = data_key("r1", "drone-2", "scan/2");
        assert_eq!(parse_key("r1", &k), Some((false, "drone-2", "scan/2")));
        let k = announce_key("r1", "gs");
        assert_eq!(parse_key("r1", &k), Some((true, "gs", "")));
        assert_eq!(parse_key("r2", &k), None);
        assert_eq!(parse_key("r1", "stem/r1/other"), None);
    }
}
