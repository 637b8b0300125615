//! The stage driver: what every ticking stage of the graph (free space, MPC, supervisor) does
//! around its one core call, written once.
//!
//! A stage gathers the inputs of each tick from several topics ([`Ticks`]: one slot per tick,
//! earliest first, inputs of ticks already stepped refused), steps a tick once its inputs are
//! all in, and in real time gives up or falls back on a tick whose inputs are late
//! ([`Late`]). [`drive`] runs a [`Stage`]: it attaches the stage's wake-ups to a wait set,
//! drains the inputs on every wake-up, steps the ticks that are due, records hop and compute
//! latencies, and at the physics' last state publishes the stage's report on `report` and
//! waits for the recorder to take it. [`Ticks`] is pure (no IPC, no clock: the time is an
//! argument), so the gather, deadline and fallback rules are tested here with synthetic slots.

use crate::{Bus, In, Ipc, Latency, POLL, Result, RuntimeError, Wake, now_ns, wait};
use std::time::Duration;
use stem_core::lidar::Scan;
use stem_msgs::{ReportMsg, ScanMsg, StateMsg, topic};

/// A listener that wakes a stage (attached to its wait set).
pub type Wakeup = iceoryx2::port::listener::Listener<Ipc>;

/// What a stage does with a tick whose inputs are not all in by its deadline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Late {
    /// Wait for every input however long it takes (lockstep; stages without a deadline).
    Wait,
    /// Give the tick up, counted as a miss (the free space: the MPC then falls back).
    Skip,
    /// Step the tick with the inputs that are in, counted as a miss (the MPC's fallback,
    /// 3.4.4); ticks older than the newest one whose state is in are given up first (counted):
    /// only the newest state matters to a controller.
    Fallback,
}

/// How a stage waits and when a tick is late.
#[derive(Clone, Copy, Debug)]
pub struct Policy {
    /// The graph runs on a clock (not in lockstep).
    pub realtime: bool,
    /// The wait set's timeout: how often the inputs are looked at without a wake-up.
    pub poll: Duration,
    /// What is done with a late tick.
    pub late: Late,
    /// How long after its state's arrival a tick is late (unused with [`Late::Wait`]).
    pub deadline: Duration,
}

impl Policy {
    /// Wait for every input, look every [`POLL`].
    pub fn wait() -> Self {
        Self {
            realtime: false,
            poll: POLL,
            late: Late::Wait,
            deadline: Duration::ZERO,
        }
    }

    /// In real time (`period` is `Some`), `late` after `deadline(period)`, looking every
    /// `poll(period)` (at most [`POLL`]); in lockstep, [`Policy::wait`].
    pub fn paced(
        period: Option<Duration>,
        late: Late,
        deadline: impl Fn(Duration) -> Duration,
        poll: impl Fn(Duration) -> Duration,
    ) -> Self {
        match period {
            Some(p) => Self {
                realtime: true,
                poll: poll(p).min(POLL),
                late,
                deadline: deadline(p),
            },
            None => Self::wait(),
        }
    }
}

/// A tick handed to [`Stage::step`].
#[derive(Debug, PartialEq)]
pub enum Due<S> {
    /// Every input is in.
    Ready(u64, S),
    /// Its deadline passed with inputs missing ([`Late::Fallback`]); already counted as a miss.
    Late(u64, S),
}

impl<S> Due<S> {
    /// The tick and its slot, ready or late.
    pub fn into_parts(self) -> (u64, S) {
        let (Due::Ready(tick, slot) | Due::Late(tick, slot)) = self;
        (tick, slot)
    }
}

/// The inputs of the ticks not yet stepped, one slot per tick, and the rules that decide which
/// tick is due. Pure: the time is an argument.
#[derive(Debug)]
pub struct Ticks<S> {
    slots: std::collections::BTreeMap<u64, Entry<S>>,
    next: u64,
    misses: u64,
    last: Option<u64>,
    late: Late,
    deadline_ns: u64,
}

/// A slot and when its deadline clock started (its state's receive time, ns).
#[derive(Debug, Default)]
struct Entry<S> {
    slot: S,
    arrived: Option<u64>,
}

impl<S: Default> Ticks<S> {
    /// No slot yet; `late` and `deadline` as in [`Policy`].
    pub fn new(late: Late, deadline: Duration) -> Self {
        Self {
            slots: std::collections::BTreeMap::new(),
            next: 0,
            misses: 0,
            last: None,
            late,
            deadline_ns: deadline.as_nanos() as u64,
        }
    }

    /// The slot of `tick`, created empty; `None` for a tick already stepped or given up (its
    /// inputs came too late to be used).
    pub fn slot(&mut self, tick: u64) -> Option<&mut S> {
        (tick >= self.next).then(|| &mut self.slots.entry(tick).or_default().slot)
    }

    /// Starts the deadline clock of `tick` at `recv` (ns; its state's receive time), unless
    /// the tick was already stepped or given up.
    pub fn arrive(&mut self, tick: u64, recv: u64) {
        if tick >= self.next {
            self.slots.entry(tick).or_default().arrived = Some(recv);
        }
    }

    /// The earliest tick not yet stepped or given up.
    pub fn next_tick(&self) -> u64 {
        self.next
    }

    /// The last tick stepped.
    pub fn last_stepped(&self) -> Option<u64> {
        self.last
    }

    /// Ticks given up or stepped late.
    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// Slots held.
    pub fn pending(&self) -> usize {
        self.slots.len()
    }

    /// Removes and returns the earliest slot for which `ready` holds.
    fn take(&mut self, mut ready: impl FnMut(u64, &Entry<S>) -> bool) -> Option<(u64, Entry<S>)> {
        let tick = self
            .slots
            .iter()
            .find(|(t, s)| ready(**t, s))
            .map(|(t, _)| *t)?;
        self.slots.remove(&tick).map(|s| (tick, s))
    }

    /// Gives up every slot before `tick` (counted as misses) and marks `tick` stepped.
    fn step_to(&mut self, tick: u64) {
        let keep = self.slots.split_off(&tick);
        self.misses += self.slots.len() as u64;
        self.slots = keep;
        self.next = tick + 1;
        self.last = Some(tick);
    }

    /// The next tick to step at time `now` (ns), earliest first, or `None`. `complete` says
    /// whether a slot holds every input of its tick; its deadline clock starts when its state
    /// arrives ([`Ticks::arrive`]). A complete tick gives up the incomplete ones
    /// before it (counted as misses). In real time ([`Late::Skip`], [`Late::Fallback`]) a tick
    /// whose state arrived more than the deadline ago is given up or handed on as
    /// [`Due::Late`].
    pub fn due(&mut self, now: u64, mut complete: impl FnMut(u64, &S) -> bool) -> Option<Due<S>> {
        let deadline = self.deadline_ns;
        let past = |e: &Entry<S>| e.arrived.is_some_and(|r| now.saturating_sub(r) > deadline);
        match self.late {
            Late::Wait => self.take(|t, e| complete(t, &e.slot)).map(|(tick, e)| {
                self.step_to(tick);
                Due::Ready(tick, e.slot)
            }),
            Late::Skip => loop {
                if let Some((tick, e)) = self.take(|t, e| complete(t, &e.slot)) {
                    self.step_to(tick);
                    return Some(Due::Ready(tick, e.slot));
                }
                let (tick, _) = self.take(|_, s| past(s))?;
                self.misses += 1;
                self.next = self.next.max(tick + 1);
            },
            Late::Fallback => {
                let newest = self
                    .slots
                    .iter()
                    .rev()
                    .find(|(_, e)| e.arrived.is_some())
                    .map(|(t, _)| *t)?;
                let before = self.slots.len();
                self.slots = self.slots.split_off(&newest);
                self.misses += (before - self.slots.len()) as u64;
                let (tick, e) =
                    self.take(|t, e| e.arrived.is_some() && (complete(t, &e.slot) || past(e)))?;
                self.step_to(tick);
                if complete(tick, &e.slot) {
                    Some(Due::Ready(tick, e.slot))
                } else {
                    self.misses += 1;
                    Some(Due::Late(tick, e.slot))
                }
            }
        }
    }
}

/// The physics' last state: the run is over.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct End {
    /// Its tick.
    pub tick: u64,
    /// Its flags (`stem_msgs::FLAG_ABORTED`, ...).
    pub flags: u32,
}

/// One ticking stage of the graph, run by [`drive`]: its inputs, which of them wake it, how
/// they fill a tick's slot, when a slot is complete, the step, and the end-of-run report.
pub trait Stage {
    /// The inputs gathered for one tick.
    type Slot: Default;
    /// The stage's subscribers (held apart from the stage so the wait set can borrow their
    /// listeners while the stage changes).
    type Inputs;
    /// The role on the bus (`freespace`, `mpc`, `supervisor`).
    const ROLE: &'static str;

    /// The physics' `state` among the inputs. [`drive`] drains it after the others (its
    /// last one ends the run) and, in real time, is woken by it: its arrival starts a tick's
    /// deadline.
    fn state(inputs: &Self::Inputs) -> &In<StateMsg>;

    /// The other listeners that wake the stage (`realtime`: the graph runs on a clock).
    fn wake_on(inputs: &Self::Inputs, realtime: bool) -> Vec<&Wakeup>;

    /// Moves every waiting message of the inputs other than the state into its tick's slot.
    fn drain(
        &mut self,
        inputs: &Self::Inputs,
        ticks: &mut Ticks<Self::Slot>,
        lat: &mut Latency,
    ) -> Result<()>;

    /// Puts the state `m` of the slot's tick into the slot (its receive time starts the
    /// tick's deadline clock, [`Ticks::arrive`]).
    fn put_state(slot: &mut Self::Slot, m: &StateMsg);

    /// Whether `slot` holds every input of `tick`.
    fn complete(&self, tick: u64, slot: &Self::Slot) -> bool;

    /// Computes and publishes one tick; returns its compute time (ns) to record, if any.
    fn step(&mut self, due: Due<Self::Slot>) -> Result<Option<u64>>;

    /// The end-of-run report (a JSON object; [`drive`] adds `role` and `latency`) and the tick
    /// to stamp it with.
    fn report(&mut self, end: End, ticks: &Ticks<Self::Slot>) -> (u64, serde_json::Value);
}

/// Runs `stage` until the physics' last state (its report published) or SIGTERM / SIGINT.
pub fn drive<S: Stage>(bus: &Bus, inputs: &S::Inputs, stage: &mut S, policy: Policy) -> Result<()> {
    let report = bus.publisher::<ReportMsg>(topic::REPORT)?;
    let ws = crate::waitset()?;
    let mut wake = S::wake_on(inputs, policy.realtime);
    if policy.realtime {
        wake.insert(0, S::state(inputs).listener());
    }
    let _guards = wake
        .into_iter()
        .map(|l| {
            ws.attach_notification(l)
                .map_err(|e| RuntimeError::ipc(format!("{}: attach", S::ROLE), e))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut ticks = Ticks::new(policy.late, policy.deadline);
    let mut lat = Latency::default();
    loop {
        if wait(&ws, policy.poll)? == Wake::Stop {
            return Ok(());
        }
        stage.drain(inputs, &mut ticks, &mut lat)?;
        let end = drain_state(
            S::state(inputs),
            &mut ticks,
            &mut lat,
            S::ROLE,
            policy.realtime,
            S::put_state,
        )?;
        if let Some(end) = end {
            let (tick, mut v) = stage.report(end, &ticks);
            if let Some(o) = v.as_object_mut() {
                o.insert("role".into(), S::ROLE.into());
                o.insert("latency".into(), lat.to_json());
            }
            return crate::finish(bus, &report, tick, v);
        }
        while let Some(due) = ticks.due(now_ns(), |t, s| stage.complete(t, s)) {
            if let Some(ns) = stage.step(due)? {
                lat.compute(ns);
            }
        }
    }
}

/// Drains the physics' `state` into the slots (`put`; its receive time starts the tick's
/// deadline clock); returns the end
/// of the run when its last state came. `hop`: record the edge's latency (in real time; in
/// lockstep the state only starts a tick).
fn drain_state<S: Default>(
    input: &In<StateMsg>,
    ticks: &mut Ticks<S>,
    lat: &mut Latency,
    role: &str,
    hop: bool,
    mut put: impl FnMut(&mut S, &StateMsg),
) -> Result<Option<End>> {
    let mut end = None;
    input.drain(|m, recv| {
        if hop {
            lat.hop(m, role, recv);
        }
        if m.done() {
            end = Some(End {
                tick: m.header.tick,
                flags: m.flags,
            });
        } else if let Some(slot) = ticks.slot(m.header.tick) {
            put(slot, m);
            ticks.arrive(m.header.tick, recv);
        }
    })?;
    Ok(end)
}

/// The scans of one tick, one per sensor in the order of [`crate::sensors`].
#[derive(Debug, Default)]
pub struct ScanSet(Vec<Option<Scan>>);

impl ScanSet {
    /// Whether the scan of each of `sensors` sensors is in.
    pub fn all_in(&self, sensors: usize) -> bool {
        self.0.len() == sensors && self.0.iter().all(Option::is_some)
    }

    /// The drones' scans (the first `nd`) and the ground station's, if it has one.
    pub fn split(self, nd: usize) -> (Vec<Scan>, Option<Scan>) {
        let mut all: Vec<Scan> = self.0.into_iter().flatten().collect();
        let gs = (all.len() > nd).then(|| all.remove(nd));
        (all, gs)
    }
}

/// Drains every scan topic (`inputs` in sensor order) into the slots' [`ScanSet`] (`set`).
pub fn drain_scans<S: Default>(
    inputs: &[In<ScanMsg>],
    ticks: &mut Ticks<S>,
    lat: &mut Latency,
    role: &str,
    set: impl Fn(&mut S) -> &mut ScanSet,
) -> Result<()> {
    let n = inputs.len();
    for (idx, s) in inputs.iter().enumerate() {
        s.drain(|m, recv| {
            lat.hop(m, role, recv);
            if let Some(slot) = ticks.slot(m.header.tick) {
                let scans = &mut set(slot).0;
                scans.resize(n, None);
                scans[idx] = Some(m.scan());
            }
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic slot: the state's receive time, and whether the other inputs are in.
    #[derive(Debug, Default, PartialEq)]
    struct Slot {
        state: Option<u64>,
        rest: bool,
    }

    fn complete(_: u64, s: &Slot) -> bool {
        s.state.is_some() && s.rest
    }

    fn put(t: &mut Ticks<Slot>, tick: u64, state: Option<u64>, rest: bool) -> bool {
        let Some(s) = t.slot(tick) else {
            return false;
        };
        s.rest |= rest;
        if s.state.is_none()
            && let Some(r) = state
        {
            s.state = Some(r);
            t.arrive(tick, r);
        }
        true
    }

    fn tick_of(d: Option<Due<Slot>>) -> Option<(u64, bool)> {
        d.map(|d| match d {
            Due::Ready(t, _) => (t, true),
            Due::Late(t, _) => (t, false),
        })
    }

    #[test]
    fn waiting_steps_ticks_in_order_once_complete_and_refuses_old_inputs() {
        let mut t = Ticks::new(Late::Wait, Duration::ZERO);
        put(&mut t, 1, Some(10), true);
        put(&mut t, 0, Some(5), false);
        // Tick 0 is not complete, but tick 1 is: tick 0 is given up, tick 1 stepped.
        assert_eq!(tick_of(t.due(1_000, complete)), Some((1, true)));
        assert_eq!(t.misses(), 1);
        assert_eq!(t.next_tick(), 2);
        assert_eq!(t.last_stepped(), Some(1));
        // Inputs of ticks stepped or given up are refused.
        assert!(!put(&mut t, 0, None, true));
        assert!(!put(&mut t, 1, None, true));
        // However late, a waiting stage never gives up an incomplete tick on its own.
        put(&mut t, 2, Some(20), false);
        assert_eq!(tick_of(t.due(u64::MAX, complete)), None);
        put(&mut t, 2, None, true);
        assert_eq!(tick_of(t.due(0, complete)), Some((2, true)));
        assert_eq!(t.misses(), 1);
        assert_eq!(t.pending(), 0);
    }

    #[test]
    fn skipping_gives_up_a_tick_past_its_deadline_and_goes_on() {
        let mut t = Ticks::new(Late::Skip, Duration::from_nanos(100));
        put(&mut t, 0, Some(1_000), false);
        // Within the deadline: wait.
        assert_eq!(tick_of(t.due(1_050, complete)), None);
        assert_eq!(t.misses(), 0);
        // Past it: given up, counted, and nothing to step.
        assert_eq!(tick_of(t.due(1_101, complete)), None);
        assert_eq!((t.misses(), t.next_tick()), (1, 1));
        // Its late inputs are refused; the next tick steps when complete.
        assert!(!put(&mut t, 0, None, true));
        put(&mut t, 1, Some(1_200), true);
        assert_eq!(tick_of(t.due(1_201, complete)), Some((1, true)));
        // A tick without its state has no deadline yet.
        put(&mut t, 2, None, true);
        assert_eq!(tick_of(t.due(u64::MAX, complete)), None);
        assert_eq!(t.misses(), 1);
    }

    #[test]
    fn a_skip_lets_a_complete_later_tick_step_at_once() {
        let mut t = Ticks::new(Late::Skip, Duration::from_nanos(100));
        put(&mut t, 3, Some(0), false);
        put(&mut t, 4, Some(50), true);
        // Tick 4 is complete: tick 3 is given up as it is stepped.
        assert_eq!(tick_of(t.due(60, complete)), Some((4, true)));
        assert_eq!((t.misses(), t.next_tick()), (1, 5));
        put(&mut t, 5, Some(100), false);
        put(&mut t, 6, Some(150), true);
        // Tick 6 complete steps; tick 5 is given up with it.
        assert_eq!(tick_of(t.due(500, complete)), Some((6, true)));
        assert_eq!(t.misses(), 2);
    }

    #[test]
    fn falling_back_steps_the_newest_state_late_and_gives_up_older_ones() {
        let mut t = Ticks::new(Late::Fallback, Duration::from_nanos(100));
        put(&mut t, 0, Some(0), false);
        put(&mut t, 1, Some(10), false);
        // Inputs without a state (a polygon ahead of its state) do not start a deadline.
        put(&mut t, 2, None, true);
        // Tick 1 is the newest with its state: tick 0 is given up; tick 1 is not late yet.
        assert_eq!(tick_of(t.due(50, complete)), None);
        assert_eq!((t.misses(), t.pending()), (1, 2));
        // Past its deadline with inputs missing: handed on late, counted.
        assert_eq!(tick_of(t.due(111, complete)), Some((1, false)));
        assert_eq!((t.misses(), t.next_tick()), (2, 2));
        // A complete tick is ready however late.
        put(&mut t, 2, Some(200), false);
        assert_eq!(tick_of(t.due(10_000, complete)), Some((2, true)));
        assert_eq!(t.misses(), 2);
        assert_eq!(tick_of(t.due(10_000, complete)), None);
    }

    #[test]
    fn a_late_tick_keeps_the_inputs_that_are_in() {
        let mut t = Ticks::new(Late::Fallback, Duration::from_nanos(10));
        put(&mut t, 7, Some(0), false);
        match t.due(100, complete) {
            Some(Due::Late(7, s)) => assert_eq!(
                s,
                Slot {
                    state: Some(0),
                    rest: false
                }
            ),
            other => panic!("expected tick 7 late, got {other:?}"),
        }
    }

    #[test]
    fn policies_follow_the_pacing() {
        let p = Policy::paced(
            Some(Duration::from_millis(100)),
            Late::Skip,
            |p| p / 2,
            |p| p / 4,
        );
        assert!(p.realtime);
        assert_eq!(p.late, Late::Skip);
        assert_eq!(p.deadline, Duration::from_millis(50));
        assert_eq!(p.poll, Duration::from_millis(25));
        let slow = Policy::paced(Some(Duration::from_secs(10)), Late::Skip, |p| p, |p| p);
        assert_eq!(slow.poll, POLL);
        let lockstep = Policy::paced(None, Late::Fallback, |p| p, |p| p);
        assert!(!lockstep.realtime);
        assert_eq!(lockstep.late, Late::Wait);
        assert_eq!(lockstep.poll, POLL);
    }

    #[test]
    fn a_scan_set_splits_drones_from_the_ground_station() {
        // The range marks the sensor.
        let scan = |sensor: u32| Scan {
            origin: stem_core::Vec2::zeros(),
            ranges: Vec::new(),
            range_max: f64::from(sensor),
        };
        let mut s = ScanSet::default();
        assert!(!s.all_in(3));
        s.0 = vec![Some(scan(1)), Some(scan(2)), None];
        assert!(!s.all_in(3));
        s.0[2] = Some(scan(0));
        assert!(s.all_in(3));
        let (drones, gs) = s.split(2);
        assert_eq!(
            drones.iter().map(|d| d.range_max).collect::<Vec<_>>(),
            [1.0, 2.0]
        );
        assert_eq!(gs.map(|g| g.range_max), Some(0.0));
        let (drones, gs) = ScanSet(vec![Some(scan(1))]).split(1);
        assert_eq!((drones.len(), gs.is_none()), (1, true));
    }
}
