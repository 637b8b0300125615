//! The applied-input filter (3.4.4 made exact): the first reference clamped into its exact
//! intervals, checked over the applied interval at every physics substep (polygons, tethers,
//! `d_min`), and else replaced by the nearest safe reference.

use super::*;

/// How [`Mpc::filtered`]'s nearest safe reference treats the tethers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Tethers {
    /// Every tether within `tether_max` over the applied interval (cones).
    Hard,
    /// The same cones, each tether allowed to stretch by a penalised slack: the least stretch
    /// the polygons allow.
    Soft,
    /// No tether constraint.
    Ignored,
}

/// How the filter's program treats `d_min` at the end of the tick ([`Mpc::nearest_safe_with`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Apart {
    /// Not constrained.
    Ignored,
    /// Every pair at least `min(d_min + d_margin, distance now)` apart.
    Hard,
    /// The same rows, each with a penalised slack: the least shortfall the tethers and the
    /// polygons allow.
    Soft,
}

/// Cost per metre of a pair's shortfall below `d_min` at the end of the tick in the filter's
/// soft rows: an exact penalty too, below [`SOFT_TETHER_WEIGHT`] (a tether's stretch costs
/// more than a shortfall of `d_min`, as the hierarchy orders them).
pub(super) const SOFT_APART_WEIGHT: f64 = 10.0;

/// Cost per metre of a tether's stretch beyond `tether_max` in the filter's soft branch,
/// against the squared move of the references (m^2): a centimetre of stretch costs as much as
/// moving the references by a metre, so the filter stretches a tether only as far as keeping
/// the drones in their polygons needs.
pub(super) const SOFT_TETHER_WEIGHT: f64 = 100.0;

/// The least `n . u` over the box of intervals `[(lo_x, hi_x), (lo_y, hi_y)]` (a hair above,
/// so that the row stays feasible to the solver's tolerance), `-inf` for an unbounded box.
pub(super) fn hardest_brake(n: Vec2, boxed: [(f64, f64); 2]) -> f64 {
    let least = |w: f64, (lo, hi): (f64, f64)| {
        if w == 0.0 { 0.0 } else { (w * lo).min(w * hi) }
    };
    let v = least(n.x, boxed[0]) + least(n.y, boxed[1]);
    if v.is_finite() {
        v + 1e-7
    } else {
        f64::NEG_INFINITY
    }
}

/// Narrows `[lo, hi]` to the `u` with `|free + gain u| <= bound`.
pub(super) fn bound_interval(free: f64, gain: f64, bound: f64, lo: &mut f64, hi: &mut f64) {
    if gain.abs() < 1e-12 {
        return;
    }
    let a = (-bound - free) / gain;
    let b = (bound - free) / gain;
    *lo = lo.max(a.min(b));
    *hi = hi.min(a.max(b));
}

impl Mpc {
    /// A plan whose first reference is clamped into the exact velocity and acceleration
    /// intervals of the current state: the tail's intervals were only checked at the samples,
    /// and a solved plan meets them only to the solver's tolerance (an `AlmostSolved` program
    /// of 16 drones overshot `a_max - margin` by 1.7e-5 m/s^2; sweep seed 11, Nd 16).
    pub(super) fn clamped(&self, mut plan: Prediction, states: &[DroneState]) -> Prediction {
        if let Some(u0) = plan.inputs.first_mut() {
            for (u, s) in u0.iter_mut().zip(states) {
                for c in 0..2 {
                    let (lo, hi) = self.applied_interval(s, c);
                    if lo <= hi {
                        u[c] = u[c].clamp(lo, hi);
                    }
                }
            }
        }
        plan
    }

    /// The safety filter of a tail plan. Its first reference, clamped into the exact velocity
    /// and acceleration intervals, may no longer keep the tethers within `tether_max`, or the
    /// drones in the last feasible polygons, over the tick (the tail was planned from another
    /// reference, and checked only at the samples). When it does not, the reference
    /// nearest to it is solved for, with the exact intervals, the tether cones of the applied
    /// interval and the polygons of `polys` over the applied interval; failing that, without
    /// the polygons. The rest of the plan is propagated from the new first reference.
    pub(super) fn filtered(
        &mut self,
        mut plan: Prediction,
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
    ) -> Prediction {
        let Some(u0) = plan.inputs.first() else {
            return plan;
        };
        let u0: Vec<Vec2> = u0.iter().map(|r| Vec2::new(r[0], r[1])).collect();
        let tethers_ok = self.tethers_hold(&u0, states);
        if tethers_ok && self.polygons_hold(&u0, states, polys) && self.d_min_holds(&u0, states) {
            return plan;
        }
        self.stats.filtered_ticks += 1;
        // The safety hierarchy (docs/mpc.md): the polygons (obstacle clearance) are never
        // traded; then the tethers; then d_min at the end of the tick. With polygons:
        // polygons, tethers and d_min, else polygons and tethers, else polygons with the least
        // stretch, else polygons alone, else the clamped tail, which brakes to rest. Without a
        // last feasible set (before any solve) only the tethers can be served.
        let safe = match polys {
            Some(p) => self
                .nearest_safe_apart(&u0, states, Some(p), Apart::Hard)
                .filter(|u| self.tethers_hold(u, states) && self.d_min_holds(u, states))
                .or_else(|| self.nearest_safe_apart(&u0, states, Some(p), Apart::Soft))
                .filter(|u| self.tethers_hold(u, states))
                .or_else(|| self.nearest_safe(&u0, states, Some(p), Tethers::Hard))
                .filter(|u| self.tethers_hold(u, states))
                .or_else(|| {
                    self.nearest_safe_with(&u0, states, Some(p), Tethers::Soft, Apart::Soft)
                })
                .or_else(|| {
                    self.nearest_safe_with(&u0, states, Some(p), Tethers::Ignored, Apart::Soft)
                }),
            // Without polygons the hard cones' answer serves even when a tether still
            // lengthens at the end of the tick: it is within tether_max over it.
            None => self
                .nearest_safe_apart(&u0, states, None, Apart::Hard)
                .filter(|u| self.tethers_within(u, states) && self.d_min_holds(u, states))
                .or_else(|| self.nearest_safe_apart(&u0, states, None, Apart::Soft))
                .filter(|u| self.tethers_within(u, states))
                .or_else(|| self.nearest_safe(&u0, states, None, Tethers::Hard))
                .filter(|u| self.tethers_within(u, states)),
        };
        let Some(safe) = safe else {
            return plan;
        };
        plan.inputs[0] = safe.iter().map(|u| [u.x, u.y]).collect();
        // Propagate the states of the plan from the new first reference.
        let mut x: Vec<nalgebra::Vector4<f64>> = states.iter().map(|s| s.to_vector()).collect();
        plan.states = vec![x.iter().map(|v| [v[0], v[1], v[2], v[3]]).collect()];
        for inputs in &plan.inputs {
            for (xi, u) in x.iter_mut().zip(inputs) {
                *xi = self.tick_f * *xi + self.tick_g * nalgebra::Vector2::new(u[0], u[1]);
            }
            plan.states
                .push(x.iter().map(|v| [v[0], v[1], v[2], v[3]]).collect());
        }
        plan
    }

    /// Whether references `u`, applied from `states` for one tick, keep every drone in the
    /// polygons `polys` of its tethers at every physics substep (the exact model). Found in the
    /// sweeps: a tail planned with a drone on a vertex of its polygon left it by 2 mm, and the
    /// drone touched an obstacle the polygon was 0.25 m clear of only at the readings.
    pub(super) fn polygons_hold(
        &self,
        u: &[Vec2],
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
    ) -> bool {
        let Some(polys) = polys else {
            return true;
        };
        let nd = states.len();
        states.iter().enumerate().all(|(i, s)| {
            let xi = s.to_vector();
            let hs = drone_halfspaces(polys, i, nd);
            // A drone already outside cannot be held in: only the tethers are filtered for it.
            hs.iter().any(|h| h.eval(s.p) > 1e-9)
                || hs.iter().all(|h| {
                    self.applied_edge_bound(&xi, h)
                        .is_none_or(|best| h.n.dot(&u[i]) <= best + 1e-9)
                })
        })
    }

    /// Whether references `u`, applied from `states` for one tick, keep every tether within
    /// `tether_max` at every physics substep and end it with every tether able to stop within
    /// it ([`Mpc::tethers_within`], [`Mpc::tethers_can_stop`]).
    pub(super) fn tethers_hold(&self, u: &[Vec2], states: &[DroneState]) -> bool {
        self.tethers_within(u, states) && self.tethers_can_stop(u, states)
    }

    /// Whether references `u`, applied from `states` for one tick, keep every tether within
    /// its limit ([`Mpc::applied_tether_limits`]; `tether_max` on the noise-free plant) at
    /// every physics substep (the exact model).
    pub(super) fn tethers_within(&self, u: &[Vec2], states: &[DroneState]) -> bool {
        let nd = states.len();
        let nows = self.tether_lengths(states);
        self.sub.iter().enumerate().all(|(s, (fs, gs))| {
            (0..nd).all(|i| {
                let limit = self.applied_tether_limit_at(nows[i], s) - self.cfg.margin;
                let a = self.after(fs, gs, states, u, i);
                let other = if i + 1 < nd {
                    let b = self.after(fs, gs, states, u, i + 1);
                    Vec2::new(b[0], b[1])
                } else {
                    self.cfg.ground_station
                };
                (Vec2::new(a[0], a[1]) - other).norm() <= limit
            })
        })
    }

    /// The longest each tether (drone `i` to drone `i + 1`, drone Nd to the GS) may be at the
    /// end of the applied interval, less the solver's margin: the limit of the tether cones
    /// ([`Mpc::applied_tether_limit_at`] at the last substep), `tether_max - tether_margin`
    /// (when it is longer now, its length now plus the cones' curvature margin). With noise the
    /// lengths are estimated: a check against `tether_max` itself let a tail whose estimate kept
    /// 1 cm inside it stretch a true tether 5 mm beyond it (sweep-s22059-d16-0003-tethered,
    /// tick 1069, the cable's winch limit caught it).
    pub(super) fn applied_tether_limits(&self, states: &[DroneState]) -> Vec<f64> {
        let last = self.sub.len().saturating_sub(1);
        self.tether_lengths(states)
            .into_iter()
            .map(|now| self.applied_tether_limit_at(now, last) - self.cfg.margin)
            .collect()
    }

    /// The length of every tether now (drone `i` to drone `i + 1`, drone Nd to the GS).
    pub(super) fn tether_lengths(&self, states: &[DroneState]) -> Vec<f64> {
        (0..states.len())
            .map(|i| {
                let other = states.get(i + 1).map_or(self.cfg.ground_station, |s| s.p);
                (states[i].p - other).norm()
            })
            .collect()
    }

    /// The state of drone `i` after the substep `(fs, gs)` under reference `u[i]`.
    pub(super) fn after(
        &self,
        fs: &Matrix4<f64>,
        gs: &Matrix4x2<f64>,
        states: &[DroneState],
        u: &[Vec2],
        i: usize,
    ) -> nalgebra::Vector4<f64> {
        fs * states[i].to_vector() + gs * nalgebra::Vector2::new(u[i].x, u[i].y)
    }

    /// Whether every tether that ends the tick under `u` lengthening can still stop within its
    /// limit ([`Mpc::applied_tether_limits`]; `tether_max` on the noise-free plant).
    pub(super) fn tethers_can_stop(&self, u: &[Vec2], states: &[DroneState]) -> bool {
        let nd = states.len();
        let limits = self.applied_tether_limits(states);
        // The length brakes at a_max / 4 (two drones braking apart can do 2 a_max; the rest is
        // for the controller's lag and for the neighbouring tethers that pull the same drones):
        // a tail that ended 4 mm short of tether_max, still lengthening, left no reference the
        // next tick that held the tether (sweep-s4242-d10-0001 after issue 16's insets: 6
        // substeps at up to 8.0009 m; braking at a_max, the same).
        let Some((fs, gs)) = self.sub.last() else {
            return true;
        };
        let brake = 0.5 * self.cfg.a_max.max(1e-6);
        (0..nd).all(|i| {
            let limit = limits[i];
            let a = self.after(fs, gs, states, u, i);
            let (pb, vb) = if i + 1 < nd {
                let b = self.after(fs, gs, states, u, i + 1);
                (Vec2::new(b[0], b[1]), Vec2::new(b[2], b[3]))
            } else {
                (self.cfg.ground_station, Vec2::zeros())
            };
            let d = Vec2::new(a[0], a[1]) - pb;
            let len = d.norm();
            let rate = if len > 1e-12 {
                (Vec2::new(a[2], a[3]) - vb).dot(&d) / len
            } else {
                0.0
            };
            len + rate.max(0.0).powi(2) / brake <= limit
        })
    }

    /// The tether cones of the applied interval from `x0`: for each tether that could reach
    /// `tether_max` within the tick (its length changes at most by the relative speed, below
    /// `2 sqrt(2) v_max`, times `ts`), a cone every tenth substep and at the last, with 8 mm of
    /// margin for the curvature of the length between those instants (at most
    /// `|l''| dt^2 / 8 < 8 mm` for `dt = 0.1 s` with the acceleration bound; the planner keeps
    /// 15 cm below `tether_max`, so a chain parked at its targets never sits in that margin).
    /// Each is `(i, other, t, d, gain)`: `|u_i - u_other - d| <= t` with `u_other = 0` for the GS,
    /// that is `|fa - fb + gain (ua - ub)| <= L` divided by the substep's gain.
    pub(super) fn applied_tether_cones(
        &self,
        x0: &[DroneState],
    ) -> Vec<(usize, Option<usize>, f64, Vec2, f64)> {
        let cfg = &self.cfg;
        let nd = x0.len();
        let reach = 2.0 * SQRT_2 * cfg.v_max * cfg.ts + 0.05;
        let cone_every = 10;
        let mut out = Vec::new();
        for i in 0..nd {
            let other = (i + 1 < nd).then_some(i + 1);
            let pb = other.map_or(cfg.ground_station, |o| x0[o].p);
            let now = (x0[i].p - pb).norm();
            if now + reach < self.applied_tether_limit(now) {
                continue;
            }
            let xa = x0[i].to_vector();
            let xb = other.map(|o| x0[o].to_vector());
            for (s_idx, (fs, gs)) in self.sub.iter().enumerate().skip(1) {
                let gain = gs[(0, 0)];
                if gain <= 1e-12 || (s_idx % cone_every != 0 && s_idx != cfg.substeps) {
                    continue;
                }
                let fa = Vec2::new((fs.row(0) * xa)[0], (fs.row(1) * xa)[0]);
                let fb = match xb {
                    Some(xb) => Vec2::new((fs.row(0) * xb)[0], (fs.row(1) * xb)[0]),
                    None => cfg.ground_station,
                };
                let limit = self.applied_tether_limit_at(now, s_idx);
                let t = (limit - TETHER_CURVATURE_MARGIN - cfg.margin) / gain;
                out.push((i, other, t, (fa - fb) / gain, gain));
            }
        }
        out
    }

    /// The bound on `n . u` that keeps a drone starting from state `xi` inside half-plane `h`
    /// at every substep of the applied interval (`None` when no substep depends on `u`).
    pub(super) fn applied_edge_bound(
        &self,
        xi: &nalgebra::Vector4<f64>,
        h: &Halfspace,
    ) -> Option<f64> {
        let mut best = f64::INFINITY;
        for (fs, gs) in self.sub.iter().skip(1) {
            let free = Vec2::new((fs.row(0) * xi)[0], (fs.row(1) * xi)[0]);
            let gain = gs[(0, 0)];
            if gain > 1e-12 {
                best = best.min((h.b - h.n.dot(&free)) / gain);
            }
        }
        best.is_finite().then_some(best)
    }

    /// How far (m) a drone in state `xi` leaves half-plane `h` at the worst substep of the
    /// applied interval when its reference's component along the normal is `c`.
    pub(super) fn applied_exit(&self, xi: &nalgebra::Vector4<f64>, h: &Halfspace, c: f64) -> f64 {
        self.sub
            .iter()
            .skip(1)
            .map(|(fs, gs)| {
                let free = Vec2::new((fs.row(0) * xi)[0], (fs.row(1) * xi)[0]);
                h.n.dot(&free) + gs[(0, 0)] * c - h.b
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The references nearest to `u` whose applied interval keeps the exact velocity and
    /// acceleration bounds, every tether within `tether_max` (cones at every tenth substep with
    /// the curvature margin, as in the FHOCP) and, with `polys`, each drone in the polygons of
    /// its tethers. `None` when that program is not solved.
    pub(super) fn nearest_safe(
        &self,
        u: &[Vec2],
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
        tethers: Tethers,
    ) -> Option<Vec<Vec2>> {
        self.nearest_safe_with(u, states, polys, tethers, Apart::Ignored)
    }

    /// [`Mpc::nearest_safe`] with hard tethers and, besides, every pair of drones (and drone
    /// Nd and the GS) at least `min(d_min + d_margin, distance now)` apart at the end of the tick,
    /// linearised along their direction at the end of the tick under `u` (conservative, as in
    /// the FHOCP).
    pub(super) fn nearest_safe_apart(
        &self,
        u: &[Vec2],
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
        apart: Apart,
    ) -> Option<Vec<Vec2>> {
        self.nearest_safe_with(u, states, polys, Tethers::Hard, apart)
    }

    /// The pairs whose distance at the end of the tick under `u` must be checked: every pair
    /// of drones that one tick can bring within `d_min`, and every drone with the GS (drone Nd
    /// within `d_min`, the others within `gs_keep_out`), as `(i, Some(k) | None, end_i, end_k,
    /// required)`, with the end-of-tick positions under `u` and the distance required, the
    /// bound or the distance now, whichever is less.
    pub(super) fn end_of_tick_pairs(
        &self,
        u: &[Vec2],
        states: &[DroneState],
    ) -> Vec<(usize, Option<usize>, Vec2, Vec2, f64)> {
        let cfg = &self.cfg;
        let Some((fs, gs)) = self.sub.last() else {
            return Vec::new();
        };
        let nd = states.len();
        let end = |i: usize| {
            let a = self.after(fs, gs, states, u, i);
            Vec2::new(a[0], a[1])
        };
        let reach = 2.0 * SQRT_2 * reach_box(cfg, cfg.ts);
        let mut out = Vec::new();
        for i in 0..nd {
            for k in (i + 1..nd).map(Some).chain(std::iter::once(None)) {
                let other_now = k.map_or(cfg.ground_station, |k| states[k].p);
                let now = (states[i].p - other_now).norm();
                // Drone Nd keeps d_min from the GS, the others `gs_keep_out`. With noise, `d_min`
                // plus its robust margin, as at the FHOCP's samples: the distance is estimated,
                // and a filter asking the estimate for `d_min` alone let a noisy pair's truth end
                // the tick 0.6 mm inside it (sweep-s7-d3-0005-tethered, tick 79).
                let keep = if k.is_none() && i + 1 < nd {
                    cfg.gs_keep_out
                } else {
                    self.d_min_robust()
                };
                if now >= keep + reach {
                    continue;
                }
                let other_end = k.map_or(cfg.ground_station, end);
                out.push((i, k, end(i), other_end, keep.min(now)));
            }
        }
        out
    }

    /// Whether references `u`, applied from `states` for one tick, end it with every pair of
    /// drones (and drone Nd and the GS) at least `min(d_min + d_margin, distance now)` apart.
    pub(super) fn d_min_holds(&self, u: &[Vec2], states: &[DroneState]) -> bool {
        self.end_of_tick_pairs(u, states)
            .iter()
            .all(|&(_, _, a, b, need)| (a - b).norm() >= need - 1e-9)
    }

    /// The rows of `d_min` at the end of the tick for the filter's program (none with
    /// [`Apart::Ignored`]): `dir . (p_i(T) - p_k(T)) >= need`, `p(T) = fs x + gs u`, as
    /// `coeffs . u <= rhs` over the references' variables (a soft row gets its slack `s_p >= 0`,
    /// its variable after the tethers', from the caller).
    fn end_of_tick_apart_rows(
        &self,
        u: &[Vec2],
        states: &[DroneState],
        apart: Apart,
    ) -> Vec<(Vec<(usize, f64)>, f64)> {
        let cfg = &self.cfg;
        let var = |i: usize, c: usize| 2 * i + c;
        let m = cfg.margin;
        let pairs = if apart == Apart::Ignored {
            Vec::new()
        } else {
            self.end_of_tick_pairs(u, states)
        };
        let mut apart_rows: Vec<(Vec<(usize, f64)>, f64)> = Vec::new();
        if let Some((fs, gs)) = self.sub.last() {
            for &(i, k, a, b, need) in &pairs {
                let dir = lin_direction(
                    a - b,
                    states[i].p - k.map_or(cfg.ground_station, |k| states[k].p),
                );
                let free = |j: usize| {
                    let f = fs * states[j].to_vector();
                    Vec2::new(f[0], f[1])
                };
                let (gx, gy) = (gs[(0, 0)], gs[(1, 1)]);
                let mut coeffs = vec![(var(i, 0), -dir.x * gx), (var(i, 1), -dir.y * gy)];
                let mut rhs = -need - m + dir.dot(&free(i));
                match k {
                    Some(k) => {
                        coeffs.push((var(k, 0), dir.x * gx));
                        coeffs.push((var(k, 1), dir.y * gy));
                        rhs -= dir.dot(&free(k));
                    }
                    None => rhs -= dir.dot(&cfg.ground_station),
                }
                apart_rows.push((coeffs, rhs));
            }
        }
        apart_rows
    }

    /// The program behind [`Mpc::nearest_safe`] and [`Mpc::nearest_safe_apart`]: the
    /// references nearest `u` within the exact velocity and acceleration intervals, the
    /// polygons `polys` over the applied interval, the tethers as `tethers` says and the
    /// end-of-tick distances as `apart` says.
    pub(super) fn nearest_safe_with(
        &self,
        u: &[Vec2],
        states: &[DroneState],
        polys: Option<&[ConvexPolygon]>,
        tethers: Tethers,
        apart: Apart,
    ) -> Option<Vec<Vec2>> {
        let cfg = &self.cfg;
        let nd = states.len();
        let var = |i: usize, c: usize| 2 * i + c;
        let m = cfg.margin;
        let mut ineq = Rows::default();
        let mut soc = Rows::default();
        let mut soc_dims = Vec::new();
        for (i, s) in states.iter().enumerate() {
            let xi = s.to_vector();
            let mut boxed = [(0.0, 0.0); 2];
            for (c, b) in boxed.iter_mut().enumerate() {
                let (lo, hi) = self.applied_interval(s, c);
                ineq.push(&[(var(i, c), 1.0)], hi);
                ineq.push(&[(var(i, c), -1.0)], -lo);
                *b = (lo, hi);
            }
            if let Some(polys) = polys {
                for h in drone_halfspaces(polys, i, nd) {
                    if let Some(best) = self.applied_edge_bound(&xi, &h) {
                        // A drone that no reference keeps inside this edge over the tick (it
                        // reached the tick heading out faster than it can brake: the samples
                        // of the plan it followed were inside) brakes against the edge as hard
                        // as the intervals allow: the least exit, then the rest of the program.
                        // One that is not heading out (at rest on the edge, or outside a last
                        // feasible polygon it has drifted from, or coming back; an outward
                        // velocity within the estimate's error is no heading out) is only kept
                        // from going further out: its reference no further along the normal
                        // than where it is. Sent back as hard as the intervals allow on noise,
                        // whole chains lunged 0.3 m in one tick and broke d_min or a tether
                        // the next (the tethered campaign of seeds 1-10: 4 of 540 scenarios,
                        // sweep-s7-d3-0005-tethered at 1.2808 m).
                        // With noise, a drone heading out is not braked hardest either when
                        // braked gently (its reference where it is along the normal) it would
                        // leave the edge by no more than the position estimate's error: the
                        // free space keeps more than that from every reading for the
                        // estimate's error, and the hardest brake pins the reference to a
                        // corner of the intervals, 0.3 m away, that drove two drones 0.14 m
                        // together in one tick (sweep-s10-d16-0000-tethered, 1.4840 m).
                        let hardest = hardest_brake(h.n, boxed);
                        let mut bound = (best - m).max(hardest);
                        let gentle = h.n.dot(&s.p);
                        let heading_out = h.n.dot(&s.v) > cfg.velocity_noise
                            && !(cfg.position_noise > 0.0
                                && self.applied_exit(&xi, &h, gentle) <= cfg.position_noise);
                        if best - m < hardest && !heading_out {
                            bound = bound.max(gentle);
                        }
                        ineq.push(&[(var(i, 0), h.n.x), (var(i, 1), h.n.y)], bound);
                    }
                }
            }
        }
        let apart_rows = self.end_of_tick_apart_rows(u, states, apart);
        // The tether cones: hard, or (`Tethers::Soft`) each tether may stretch by a slack
        // `s_t >= 0` (m) that costs `SOFT_TETHER_WEIGHT` per metre, far above any move of the
        // references: an exact penalty, so that the stretch is the least the polygons allow.
        let cones = if tethers == Tethers::Ignored {
            Vec::new()
        } else {
            self.applied_tether_cones(states)
        };
        let soft = tethers == Tethers::Soft;
        let mut slack_of: Vec<usize> = Vec::new();
        for &(i, ..) in &cones {
            if soft && !slack_of.contains(&i) {
                slack_of.push(i);
            }
        }
        let soft_apart = if apart == Apart::Soft {
            apart_rows.len()
        } else {
            0
        };
        let n_tether_slacks = slack_of.len();
        let nz = 2 * nd + slack_of.len() + soft_apart;
        let slack = |i: usize| slack_of.iter().position(|&t| t == i).map(|k| 2 * nd + k);
        for k in 0..slack_of.len() + soft_apart {
            ineq.push(&[(2 * nd + k, -1.0)], 0.0);
        }
        for (r, (mut coeffs, rhs)) in apart_rows.into_iter().enumerate() {
            if soft_apart > 0 {
                coeffs.push((2 * nd + slack_of.len() + r, -1.0));
            }
            ineq.push(&coeffs, rhs);
        }
        for (i, other, t, d, gain) in cones {
            match slack(i) {
                // |...| <= t + s / gain: the length at the substep is gain |...|.
                Some(sv) if gain > 0.0 => soc.push(&[(sv, -1.0 / gain)], t),
                _ => soc.push(&[], t),
            }
            for c in 0..2 {
                soc.add(var(i, c), -1.0);
                if let Some(o) = other {
                    soc.add(var(o, c), 1.0);
                }
                soc.end(d[c]);
            }
            soc_dims.push(3);
        }
        solve_filter_program(nd, u, &ineq, &soc, &soc_dims, nz, n_tether_slacks)
    }
}

/// Solves the filter's program: the least `|u' - u|^2` (plus the slacks' weights: the tether
/// slacks first, `n_tether_slacks` of them, then the `d_min` slacks) over the rows `ineq` and
/// the cones `soc` (`soc_dims`); `None` when Clarabel does not solve it.
fn solve_filter_program(
    nd: usize,
    u: &[Vec2],
    ineq: &Rows,
    soc: &Rows,
    soc_dims: &[usize],
    nz: usize,
    n_tether_slacks: usize,
) -> Option<Vec<Vec2>> {
    let var = |i: usize, c: usize| 2 * i + c;
    // Cost |u' - u|^2 (+ the slacks' weight).
    let p_mat = CscMatrix::new_from_triplets(
        nz,
        nz,
        (0..2 * nd).collect(),
        (0..2 * nd).collect(),
        vec![2.0; 2 * nd],
    );
    let q: Vec<f64> = (0..nz)
        .map(|k| {
            if k < 2 * nd {
                -2.0 * u[k / 2][k % 2]
            } else if k < 2 * nd + n_tether_slacks {
                SOFT_TETHER_WEIGHT
            } else {
                SOFT_APART_WEIGHT
            }
        })
        .collect();
    let mut a = Csc::default();
    let mut b = Vec::new();
    a.fill(&[ineq, soc], nz, &mut b);
    let mut cones = vec![SupportedConeT::NonnegativeConeT(ineq.len())];
    cones.extend(
        soc_dims
            .iter()
            .map(|&d| SupportedConeT::SecondOrderConeT(d)),
    );
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(100)
        .presolve_enable(false)
        .build()
        .ok()?;
    let mut solver = DefaultSolver::new(&p_mat, &q, &a.to_clarabel(), &b, &cones, settings).ok()?;
    solver.solve();
    if !matches!(
        solver.solution.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    ) {
        return None;
    }
    let z = &solver.solution.x;
    Some(
        (0..nd)
            .map(|i| Vec2::new(z[var(i, 0)], z[var(i, 1)]))
            .collect(),
    )
}
