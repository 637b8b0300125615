//! Offset-free tracking under model mismatch: a disturbance observer between the MPC and the
//! plant (issue 9).
//!
//! The MPC plans with the control-oriented model (2.12), in which a drone at rest settles on its
//! reference. A constant force on the drone (the pull of a taut tether, a wind) shifts that rest
//! point: with the low-level controller of (2.11) a force `f` holds the drone `f / (m k_vel
//! k_pos)` off its reference, and nothing in the model removes the offset. A drone whose goal
//! lies on its polygon's edge then rests farther than the goal tolerance from it and the chain
//! waits for ever (the tethered `thesis-unknown-blocked` without noise did, 0.07 m short).
//!
//! The observer models the mismatch as a constant offset `delta_i` of each drone's reference,
//! `x(k+1) = F x(k) + G (u(k) + delta_i)`, and estimates it from the one-tick prediction
//! residual `r = x(k) - F x(k-1) - G u(k-1)` of the state the stack sees, by least squares over
//! the four components (`G = [g_p I; g_v I]`, so `delta = (g_p r_p + g_v r_v) / (g_p^2 +
//! g_v^2)`), smoothed exponentially with weight `offset_gain` and clamped to `offset_max`. The
//! plant then gets `u - delta`: if the disturbance is constant the loop behaves exactly like the
//! model under `u`, so the MPC's guarantees carry over. The estimate uses only what the stack
//! sees (the applied references and the estimated states), never the truth.
//!
//! On the control-oriented plant the residual is rounding (1e-15), below the 1 mm dead band:
//! the correction is exactly zero and the references are applied bit for bit as before.

use crate::Vec2;
use crate::model::{Discrete, DroneModel, DroneState};
use crate::scenario::Params;

/// Corrections smaller than this are not applied, m (see the module documentation).
pub const OFFSET_DEADBAND: f64 = 1e-3;

/// The disturbance observer of every drone.
#[derive(Clone, Debug)]
pub struct OffsetObserver {
    model: Discrete,
    gain: f64,
    max: f64,
    g_p: f64,
    g_v: f64,
    delta: Vec<Vec2>,
    last: Option<(Vec<DroneState>, Vec<Vec2>)>,
}

impl OffsetObserver {
    /// An observer for `nd` drones with the gains and `ts` of `params`, estimates at zero.
    pub fn new(params: &Params, nd: usize) -> Self {
        let model = DroneModel::from_params(params).discretize(params.ts);
        Self {
            g_p: model.g[(0, 0)],
            g_v: model.g[(2, 0)],
            model,
            gain: params.offset_gain.clamp(0.0, 1.0),
            max: params.offset_max.max(0.0),
            delta: vec![Vec2::zeros(); nd],
            last: None,
        }
    }

    /// The current estimates `delta_i`, m, leader first.
    pub fn estimates(&self) -> &[Vec2] {
        &self.delta
    }

    /// Updates the estimates with the states seen at the start of a tick (after a tick in
    /// which [`OffsetObserver::apply`] gave the plant its references).
    pub fn observe(&mut self, states: &[DroneState]) {
        let Some((prev, applied)) = self.last.take() else {
            return;
        };
        if self.gain <= 0.0 || prev.len() != states.len() {
            return;
        }
        let norm = self.g_p * self.g_p + self.g_v * self.g_v;
        if norm <= 0.0 {
            return;
        }
        for ((d, (x0, u)), x1) in self
            .delta
            .iter_mut()
            .zip(prev.iter().zip(&applied))
            .zip(states)
        {
            let pred = self.model.step(x0, *u);
            let rp = x1.p - pred.p;
            let rv = x1.v - pred.v;
            let sample = (rp * self.g_p + rv * self.g_v) / norm;
            let next = *d + (sample - *d) * self.gain;
            let n = next.norm();
            *d = if n > self.max && n > 0.0 {
                next * (self.max / n)
            } else {
                next
            };
        }
    }

    /// The references the plant gets for the MPC's `references` from the `states` seen:
    /// `u - delta` (a correction below [`OFFSET_DEADBAND`] is not applied). Remembers both for
    /// the next [`OffsetObserver::observe`].
    pub fn apply(&mut self, states: &[DroneState], references: &[Vec2]) -> Vec<Vec2> {
        let out: Vec<Vec2> = references
            .iter()
            .enumerate()
            .map(|(i, u)| match self.delta.get(i) {
                Some(d) if d.norm() > OFFSET_DEADBAND => u - d,
                _ => *u,
            })
            .collect();
        self.last = Some((states.to_vec(), out.clone()));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> Params {
        Params {
            offset_gain: 0.3,
            offset_max: 0.3,
            ..Params::default()
        }
    }

    /// A drone under the model with a constant reference offset `delta` (a constant force).
    fn fly(delta: Vec2, goal: Vec2, ticks: usize, observer: bool) -> (DroneState, Vec2) {
        let p = params();
        let d = DroneModel::from_params(&p).discretize(p.ts);
        let mut obs = OffsetObserver::new(&p, 1);
        let mut s = DroneState::at_rest(Vec2::new(1.0, 1.0));
        for _ in 0..ticks {
            obs.observe(&[s]);
            let u = if observer {
                obs.apply(&[s], &[goal])[0]
            } else {
                goal
            };
            s = d.step(&s, u + delta);
        }
        (s, obs.estimates()[0])
    }

    #[test]
    fn a_constant_offset_is_estimated_and_removed() {
        let delta = Vec2::new(-0.07, 0.04);
        let goal = Vec2::new(3.0, 2.0);
        let (s, _) = fly(delta, goal, 60, false);
        assert!(
            ((s.p - goal) - delta).norm() < 1e-6,
            "uncorrected rest is goal + delta"
        );
        let (s, est) = fly(delta, goal, 60, true);
        assert!((est - delta).norm() < 1e-6, "estimate {est}");
        assert!((s.p - goal).norm() < 1e-6, "corrected rest {:?}", s.p);
    }

    #[test]
    fn no_mismatch_means_no_correction_bit_for_bit() {
        // The plant's 50 exact substeps differ from the one-step model by rounding only.
        let p = params();
        let fine = DroneModel::from_params(&p).discretize(p.ts / 50.0);
        let mut obs = OffsetObserver::new(&p, 1);
        let mut s = DroneState::at_rest(Vec2::new(1.0, 1.0));
        for k in 0..40 {
            obs.observe(&[s]);
            let u = Vec2::new((k as f64).sin() * 3.0, 2.0);
            assert_eq!(obs.apply(&[s], &[u])[0], u);
            for _ in 0..50 {
                s = fine.step(&s, u);
            }
        }
        assert!(obs.estimates()[0].norm() < OFFSET_DEADBAND);
    }

    #[test]
    fn the_estimate_is_clamped() {
        let (_, est) = fly(Vec2::new(2.0, 0.0), Vec2::new(3.0, 2.0), 60, true);
        assert!((est.norm() - 0.3).abs() < 1e-12, "{est}");
    }
}
