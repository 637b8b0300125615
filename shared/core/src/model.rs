//! The control-oriented model (thesis 2.10-2.15): each drone in closed loop with its low-level
//! position controller is the LTI system
//!
//! ```text
//! x = [Px, Py, Vx, Vy],  u = [Pref_x, Pref_y]
//! A = [[0, 0, 1, 0], [0, 0, 0, 1], [-kv kp, 0, -kv, 0], [0, -kv kp, 0, -kv]]
//! B = [[0, 0], [0, 0], [kv kp, 0], [0, kv kp]]
//! ```
//!
//! i.e. the acceleration (3.46) `A(t) = kv (kp (Pref - P) - V)`. The discrete model (2.12-2.13)
//! is the exact zero-order hold `F = e^{A dt}`, `G = int_0^dt e^{A s} B ds`, obtained from one
//! matrix exponential of the augmented matrix `[[A, B], [0, 0]] dt` (Van Loan). The stacked
//! chain model (2.14-2.15) is block diagonal with state ordering `[P1 V1 P2 V2 ...]`, drone 1
//! (the leader) first.

use crate::Vec2;
use crate::scenario::Params;
use nalgebra::{DMatrix, Matrix4, Matrix4x2, Matrix6, Vector4};

/// State of one drone: position and velocity, world frame.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct DroneState {
    /// Position `P_i`, m.
    pub p: Vec2,
    /// Velocity `V_i`, m/s.
    pub v: Vec2,
}

impl DroneState {
    /// A drone at rest at `p`.
    pub fn at_rest(p: Vec2) -> Self {
        Self {
            p,
            v: Vec2::zeros(),
        }
    }

    /// The state vector `[Px, Py, Vx, Vy]` of (2.10).
    pub fn to_vector(&self) -> Vector4<f64> {
        Vector4::new(self.p.x, self.p.y, self.v.x, self.v.y)
    }

    /// The state of a vector `[Px, Py, Vx, Vy]`.
    pub fn from_vector(x: &Vector4<f64>) -> Self {
        Self {
            p: Vec2::new(x[0], x[1]),
            v: Vec2::new(x[2], x[3]),
        }
    }

    /// True if every component is finite.
    pub fn is_finite(&self) -> bool {
        self.p.iter().chain(self.v.iter()).all(|x| x.is_finite())
    }
}

/// The closed-loop drone (2.10-2.11) with its low-level gains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DroneModel {
    /// Position gain `k_pos`, 1/s.
    pub k_pos: f64,
    /// Velocity gain `k_vel`, 1/s.
    pub k_vel: f64,
}

/// The zero-order-hold discretisation of a [`DroneModel`] (2.12-2.13):
/// `x(k+1) = F x(k) + G u(k)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Discrete {
    /// State matrix `F = e^{A dt}`.
    pub f: Matrix4<f64>,
    /// Input matrix `G = int_0^dt e^{A s} B ds`.
    pub g: Matrix4x2<f64>,
}

impl DroneModel {
    /// A model with the given gains.
    pub fn new(k_pos: f64, k_vel: f64) -> Self {
        Self { k_pos, k_vel }
    }

    /// The gains `params.k_pos`, `params.k_vel`.
    pub fn from_params(params: &Params) -> Self {
        Self::new(params.k_pos, params.k_vel)
    }

    /// The continuous-time matrices `(A, B)` of (2.11).
    pub fn continuous(&self) -> (Matrix4<f64>, Matrix4x2<f64>) {
        let kk = self.k_vel * self.k_pos;
        let kv = self.k_vel;
        #[rustfmt::skip]
        let a = Matrix4::new(
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            -kk, 0.0, -kv, 0.0,
            0.0, -kk, 0.0, -kv,
        );
        #[rustfmt::skip]
        let b = Matrix4x2::new(
            0.0, 0.0,
            0.0, 0.0,
            kk, 0.0,
            0.0, kk,
        );
        (a, b)
    }

    /// Exact zero-order-hold discretisation over `dt` seconds (2.13): the top blocks of
    /// `exp([[A, B], [0, 0]] dt)`. `dt = 0` gives `F = I`, `G = 0`. One 6x6 Pade matrix
    /// exponential (a few microseconds); compute it once per sampling time and reuse it.
    pub fn discretize(&self, dt: f64) -> Discrete {
        let (a, b) = self.continuous();
        let mut m = Matrix6::<f64>::zeros();
        m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * dt));
        m.fixed_view_mut::<4, 2>(0, 4).copy_from(&(b * dt));
        let e = m.exp();
        Discrete {
            f: e.fixed_view::<4, 4>(0, 0).into_owned(),
            g: e.fixed_view::<4, 2>(0, 4).into_owned(),
        }
    }

    /// The most the true velocity can differ from the one the model predicts from an estimate
    /// off by up to `dp` in position and `dv` in velocity (per axis), at any time after the
    /// estimate: `max_t (|F_vp(t)| dp + |F_vv(t)| dv)`, with `F_vp`, `F_vv` the velocity's free
    /// response of (2.11) to a unit position and velocity error (the references are the same
    /// for both, so only the free response differs). With `k_pos = 1`, `k_vel = 4` (critically
    /// damped, `w = 2`): `F_vp(t) = -4 t e^{-2t}` peaks at `2/e = 0.736` at `t = 0.5` s, and
    /// `F_vv(t) = (1 - 2t) e^{-2t}` is largest at `t = 0`. Sampled every 5 ms over 10 time
    /// constants.
    pub fn velocity_error_bound(&self, dp: f64, dv: f64) -> f64 {
        let w = (self.k_vel * self.k_pos).abs().sqrt().max(1e-3);
        let dt = 0.005_f64.min(0.01 / w);
        let step = self.discretize(dt).f;
        let steps = (10.0 / w.min(self.k_vel.abs().max(1e-3)) / dt)
            .ceil()
            .min(1e5) as usize;
        let (mut xp, mut xv) = (
            Vector4::new(1.0, 0.0, 0.0, 0.0),
            Vector4::new(0.0, 0.0, 1.0, 0.0),
        );
        let mut most = dv.abs();
        for _ in 0..steps {
            xp = step * xp;
            xv = step * xv;
            most = most.max(xp[2].abs() * dp.abs() + xv[2].abs() * dv.abs());
        }
        most
    }

    /// The acceleration (3.46) of a drone in state `s` tracking `reference`:
    /// `k_vel (k_pos (reference - p) - v)`.
    #[inline]
    pub fn acceleration(&self, s: &DroneState, reference: Vec2) -> Vec2 {
        ((reference - s.p) * self.k_pos - s.v) * self.k_vel
    }
}

impl Discrete {
    /// One sample: the state after holding `reference` for the discretisation interval.
    #[inline]
    pub fn step(&self, s: &DroneState, reference: Vec2) -> DroneState {
        DroneState::from_vector(&(self.f * s.to_vector() + self.g * reference))
    }
}

/// The chain model (2.14-2.15) of `nd` identical drones: the block-diagonal `A_dt`
/// (`4 nd x 4 nd`, blocks `F`) and `B_dt` (`4 nd x 2 nd`, blocks `G`). State ordering
/// `[P1 V1 P2 V2 ...]`, input ordering `[P1ref P2ref ...]`, drone 1 (the leader) first.
pub fn stacked(d: &Discrete, nd: usize) -> (DMatrix<f64>, DMatrix<f64>) {
    let mut a = DMatrix::zeros(4 * nd, 4 * nd);
    let mut b = DMatrix::zeros(4 * nd, 2 * nd);
    for i in 0..nd {
        a.fixed_view_mut::<4, 4>(4 * i, 4 * i).copy_from(&d.f);
        b.fixed_view_mut::<4, 2>(4 * i, 2 * i).copy_from(&d.g);
    }
    (a, b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Gains: critically damped (1, 4), under-damped (2, 3), over-damped (0.5, 5), fast (3, 8).
    const GAINS: [(f64, f64); 4] = [(1.0, 4.0), (2.0, 3.0), (0.5, 5.0), (3.0, 8.0)];

    fn rk4(m: &DroneModel, x: Vector4<f64>, u: Vec2, t: f64, h: f64) -> Vector4<f64> {
        let (a, b) = m.continuous();
        let bu = b * u;
        let f = |x: &Vector4<f64>| a * x + bu;
        let n = (t / h).round() as usize;
        let h = t / n as f64;
        let mut x = x;
        for _ in 0..n {
            let k1 = f(&x);
            let k2 = f(&(x + k1 * (0.5 * h)));
            let k3 = f(&(x + k2 * (0.5 * h)));
            let k4 = f(&(x + k3 * h));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        }
        x
    }

    fn random_state(rng: &mut ChaCha8Rng) -> DroneState {
        DroneState {
            p: Vec2::new(rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0)),
            v: Vec2::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)),
        }
    }

    #[test]
    fn continuous_matrices_match_2_11() {
        let m = DroneModel::new(1.5, 4.0);
        let (a, b) = m.continuous();
        assert_eq!(a[(0, 2)], 1.0);
        assert_eq!(a[(1, 3)], 1.0);
        assert_eq!(a[(2, 0)], -6.0);
        assert_eq!(a[(3, 1)], -6.0);
        assert_eq!(a[(2, 2)], -4.0);
        assert_eq!(a[(3, 3)], -4.0);
        assert_eq!(a.iter().filter(|x| **x != 0.0).count(), 6);
        assert_eq!(b[(2, 0)], 6.0);
        assert_eq!(b[(3, 1)], 6.0);
        assert_eq!(b.iter().filter(|x| **x != 0.0).count(), 2);
        // A x + B u is the state derivative [V, acceleration (3.46)].
        let s = DroneState {
            p: Vec2::new(1.0, -2.0),
            v: Vec2::new(0.3, 0.7),
        };
        let r = Vec2::new(4.0, 1.0);
        let dx = a * s.to_vector() + b * r;
        let acc = m.acceleration(&s, r);
        assert_eq!(Vec2::new(dx[0], dx[1]), s.v);
        assert!((Vec2::new(dx[2], dx[3]) - acc).norm() < 1e-12);
        assert!((acc - Vec2::new(4.0 * (1.5 * 3.0 - 0.3), 4.0 * (1.5 * 3.0 - 0.7))).norm() < 1e-12);
    }

    #[test]
    fn zoh_matches_fine_rk4_at_sample_instants() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for &(kp, kv) in &GAINS {
            let m = DroneModel::new(kp, kv);
            for dt in [0.5, 0.01, 0.23] {
                let d = m.discretize(dt);
                for _ in 0..3 {
                    let mut s = random_state(&mut rng);
                    let mut x = s.to_vector();
                    // A few samples with a new reference each: the reference is held per sample.
                    for _ in 0..3 {
                        let r =
                            Vec2::new(rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0));
                        s = d.step(&s, r);
                        x = rk4(&m, x, r, dt, 1e-5);
                        let err = (s.to_vector() - x).amax();
                        assert!(err < 1e-9, "kp {kp} kv {kv} dt {dt}: error {err}");
                    }
                }
            }
        }
    }

    #[test]
    fn zero_interval_is_identity() {
        let d = DroneModel::new(1.0, 4.0).discretize(0.0);
        assert_eq!(d.f, Matrix4::identity());
        assert_eq!(d.g, Matrix4x2::zeros());
    }

    #[test]
    fn zoh_composes_over_substeps() {
        // Holding a reference for 50 substeps of 10 ms equals holding it for 0.5 s.
        let m = DroneModel::new(1.0, 4.0);
        let fine = m.discretize(0.01);
        let coarse = m.discretize(0.5);
        let s0 = DroneState {
            p: Vec2::new(2.0, -1.0),
            v: Vec2::new(0.5, 0.25),
        };
        let r = Vec2::new(-3.0, 4.0);
        let mut s = s0;
        for _ in 0..50 {
            s = fine.step(&s, r);
        }
        let c = coarse.step(&s0, r);
        assert!((s.to_vector() - c.to_vector()).amax() < 1e-12);
    }

    #[test]
    fn constant_reference_is_the_steady_state() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for &(kp, kv) in &GAINS {
            let d = DroneModel::new(kp, kv).discretize(0.5);
            let r = Vec2::new(rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0));
            // Fixed point of (F, G): x* = [r, 0].
            let rest = DroneState::at_rest(r);
            let next = d.step(&rest, r);
            assert!(
                (next.to_vector() - rest.to_vector()).amax() < 1e-12,
                "{next:?}"
            );
            // Equivalently (I - F) x* = G r.
            let lhs = (Matrix4::identity() - d.f) * rest.to_vector();
            assert!((lhs - d.g * r).amax() < 1e-12);
            // A long simulation from a random state converges to it.
            let mut s = random_state(&mut rng);
            for _ in 0..400 {
                s = d.step(&s, r);
            }
            assert!((s.p - r).amax() < 1e-9, "kp {kp} kv {kv}: {s:?}");
            assert!(s.v.amax() < 1e-9);
        }
    }

    #[test]
    fn critically_damped_step_response_is_analytic() {
        // kp = 1, kv = 4: p(t) = r - (r - p0)(1 + 2t) e^{-2t} from rest.
        let d = DroneModel::new(1.0, 4.0).discretize(0.5);
        let p0 = Vec2::new(1.0, 2.0);
        let r = Vec2::new(4.0, -2.0);
        let mut s = DroneState::at_rest(p0);
        for k in 1..=20 {
            s = d.step(&s, r);
            let t = 0.5 * k as f64;
            let p = r - (r - p0) * ((1.0 + 2.0 * t) * (-2.0 * t).exp());
            let v = (r - p0) * (4.0 * t * (-2.0 * t).exp());
            assert!((s.p - p).amax() < 1e-12, "t {t}");
            assert!((s.v - v).amax() < 1e-12, "t {t}");
        }
    }

    #[test]
    fn the_velocity_error_bound_is_the_free_responses_peak() {
        let m = DroneModel::new(1.0, 4.0);
        // A position error alone: 4 t e^{-2t} peaks at 2/e (t = 0.5 s).
        let peak = 2.0 / std::f64::consts::E;
        assert!((m.velocity_error_bound(1.0, 0.0) - peak).abs() < 1e-6);
        // A velocity error alone: its own size, at t = 0.
        assert!((m.velocity_error_bound(0.0, 0.3) - 0.3).abs() < 1e-12);
        // Both: the largest of the sum over time, below the sum of the peaks and above each.
        let both = m.velocity_error_bound(0.06, 0.03);
        let by_hand = (0..=20_000)
            .map(|k| {
                let t = k as f64 * 1e-4;
                4.0 * t * (-2.0 * t).exp() * 0.06
                    + ((1.0 - 2.0 * t) * (-2.0 * t).exp()).abs() * 0.03
            })
            .fold(0.0, f64::max);
        assert!((both - by_hand).abs() < 1e-5, "{both} {by_hand}");
        assert!(both > peak * 0.06 && both < peak * 0.06 + 0.03, "{both}");
        // An underdamped loop overshoots more than the critically damped one.
        assert!(DroneModel::new(4.0, 1.0).velocity_error_bound(1.0, 0.0) > peak);
    }

    #[test]
    fn stacked_is_block_diagonal() {
        let d = DroneModel::new(1.0, 4.0).discretize(0.5);
        for nd in [1, 3, 16] {
            let (a, b) = stacked(&d, nd);
            assert_eq!(a.shape(), (4 * nd, 4 * nd));
            assert_eq!(b.shape(), (4 * nd, 2 * nd));
            for i in 0..nd {
                for j in 0..nd {
                    let ab = a.view((4 * i, 4 * j), (4, 4));
                    let bb = b.view((4 * i, 2 * j), (4, 2));
                    if i == j {
                        assert_eq!(ab, d.f);
                        assert_eq!(bb, d.g);
                    } else {
                        assert!(ab.iter().all(|x| *x == 0.0));
                        assert!(bb.iter().all(|x| *x == 0.0));
                    }
                }
            }
            // The stacked step equals the per-drone steps, ordering [P1 V1 P2 V2 ...].
            let mut rng = ChaCha8Rng::seed_from_u64(nd as u64);
            let states: Vec<DroneState> = (0..nd).map(|_| random_state(&mut rng)).collect();
            let refs: Vec<Vec2> = (0..nd).map(|_| random_state(&mut rng).p).collect();
            let x = nalgebra::DVector::from_iterator(
                4 * nd,
                states
                    .iter()
                    .flat_map(|s| s.to_vector().into_iter().copied().collect::<Vec<_>>()),
            );
            let u = nalgebra::DVector::from_iterator(2 * nd, refs.iter().flat_map(|r| [r.x, r.y]));
            let next = &a * x + &b * u;
            for i in 0..nd {
                let s = d.step(&states[i], refs[i]);
                let xi = next.rows(4 * i, 4);
                assert!((xi - s.to_vector()).amax() < 1e-12);
            }
        }
    }
}
