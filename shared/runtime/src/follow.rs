//! The loop of a stage that answers every state of the physics in order, with no other input
//! and no deadline: the LiDARs and the replays. The gathering stages use [`crate::drive`].

use crate::{Bus, In, Latency, POLL, Result, RuntimeError, Wake, wait, waitset};
use stem_msgs::{ReportMsg, StateMsg, topic};

/// Follows the physics as `role` until its last state or SIGTERM / SIGINT. For each state, in
/// order: `pick` takes what the answer needs while the sample is borrowed (its hop is recorded
/// first), then `answer(tick, t, picked, latency)` computes and publishes. On the last state
/// the report `{"role", "latency"}` plus the fields of `extra` is published and the loop ends.
pub fn follow_states<T>(
    bus: &Bus,
    role: &str,
    state: &In<StateMsg>,
    mut pick: impl FnMut(&StateMsg) -> T,
    mut answer: impl FnMut(u64, f64, T, &mut Latency) -> Result<()>,
    extra: serde_json::Value,
) -> Result<()> {
    let report = bus.publisher::<ReportMsg>(topic::REPORT)?;
    let mut lat = Latency::default();
    let ws = waitset()?;
    let _guard = ws
        .attach_notification(state.listener())
        .map_err(|e| RuntimeError::ipc(format!("{role}: attach"), e))?;
    loop {
        if wait(&ws, POLL)? == Wake::Stop {
            return Ok(());
        }
        let mut ticks: Vec<(u64, f64, bool, T)> = Vec::new();
        state.drain(|m, recv| {
            lat.hop(m, role, recv);
            ticks.push((m.header.tick, m.header.t, m.done(), pick(m)));
        })?;
        for (tick, t, done, picked) in ticks {
            if done {
                let mut text = serde_json::json!({ "role": role, "latency": lat.to_json() });
                if let (Some(all), serde_json::Value::Object(more)) = (text.as_object_mut(), extra)
                {
                    all.extend(more);
                }
                return crate::finish(bus, &report, tick, text);
            }
            answer(tick, t, picked, &mut lat)?;
        }
    }
}
