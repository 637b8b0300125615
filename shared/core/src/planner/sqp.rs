//! The nonlinear program with the held drones eliminated, and its trust-region SQP.

use super::*;

/// A constraint `c(x) >= 0` linearised: value and gradients with respect to one or two free
/// drones.
#[derive(Clone, Copy, Debug)]
pub(super) struct Lin {
    pub(super) value: f64,
    pub(super) a: Option<usize>,
    pub(super) ga: Vec2,
    pub(super) b: Option<usize>,
    pub(super) gb: Vec2,
    /// Largest change of the linearisation over the box `|d_i| <= D`, divided by `D`.
    pub(super) lipschitz: f64,
}

impl Lin {
    /// The linearisation at step `d`.
    pub(super) fn at(&self, d: &[f64]) -> f64 {
        let mut v = self.value;
        for (var, g) in [(self.a, self.ga), (self.b, self.gb)] {
            if let Some(i) = var {
                v += g.x * d[2 * i] + g.y * d[2 * i + 1];
            }
        }
        v
    }

    /// The gradient as a dense vector of length `m`.
    pub(super) fn dense(&self, m: usize) -> Vec<f64> {
        let mut g = vec![0.0; m];
        for (var, gv) in [(self.a, self.ga), (self.b, self.gb)] {
            if let Some(i) = var {
                g[2 * i] += gv.x;
                g[2 * i + 1] += gv.y;
            }
        }
        g
    }
}

/// A clearance constraint whose linearisation is computed only when asked for: its value has
/// a lower bound (the distance to the ellipse's centre less its bounding radius) that keeps it
/// out of every QP until the iterate comes near. Exact whenever used, so the SQP is the same
/// as with every constraint computed at once, with fewer closest-point computations.
pub(super) enum Source {
    Point {
        i: usize,
        p: Vec2,
        e: Ellipse,
        clear: f64,
    },
    Segment {
        a: Option<usize>,
        b: Option<usize>,
        p: Vec2,
        q: Vec2,
        e: Ellipse,
        clear: f64,
    },
}

impl Source {
    pub(super) fn lin(&self) -> Lin {
        match *self {
            Source::Point { i, p, e, clear } => {
                let pc = point_ellipse_closest(&e, p);
                Lin {
                    value: pc.distance - clear,
                    a: Some(i),
                    ga: pc.normal,
                    b: None,
                    gb: Vec2::zeros(),
                    lipschitz: std::f64::consts::SQRT_2,
                }
            }
            Source::Segment {
                a,
                b,
                p,
                q,
                e,
                clear,
            } => {
                let sc = segment_ellipse_closest(&e, p, q);
                Lin {
                    value: sc.distance - clear,
                    a,
                    ga: (1.0 - sc.t) * sc.normal,
                    b,
                    gb: sc.t * sc.normal,
                    lipschitz: std::f64::consts::SQRT_2,
                }
            }
        }
    }
}

/// One constraint of an [`Eval`]: computed, or deferred with a positive lower bound on its value.
pub(super) struct Slot {
    pub(super) lower: f64,
    pub(super) lipschitz: f64,
    pub(super) lin: std::cell::OnceCell<Lin>,
    pub(super) source: Option<Source>,
}

impl Slot {
    pub(super) fn now(l: Lin) -> Self {
        Self {
            lower: l.value,
            lipschitz: l.lipschitz,
            lin: std::cell::OnceCell::from(l),
            source: None,
        }
    }

    /// `source`, deferred when `lower` (a lower bound on its value) is positive.
    pub(super) fn of(source: Source, lower: f64) -> Self {
        if lower > 0.0 {
            Self {
                lower,
                lipschitz: std::f64::consts::SQRT_2,
                lin: std::cell::OnceCell::new(),
                source: Some(source),
            }
        } else {
            Self::now(source.lin())
        }
    }

    /// The exact linearisation.
    pub(super) fn get(&self) -> &Lin {
        self.lin.get_or_init(|| match &self.source {
            Some(s) => s.lin(),
            None => unreachable!("a slot without a source is computed at once"),
        })
    }
}

/// Constraint values and gradients at one iterate.
pub(super) struct Eval {
    pub(super) f: f64,
    pub(super) grad: Vec<f64>,
    /// Nonconvex and convex-lower-bound constraints: tether minimum length, drone and tether
    /// clearances.
    pub(super) lins: Vec<Slot>,
    /// Tether vectors `x_i - next_i`, one per free tether.
    pub(super) tethers: Vec<Vec2>,
    /// Largest violation over every constraint (0 when feasible).
    pub(super) violation: f64,
}

pub(super) struct Problem<'a> {
    pub(super) cfg: &'a PlannerConfig,
    pub(super) target: Vec2,
    /// `NF`, the free drones (chain slots `0..slots`, leader first).
    pub(super) slots: usize,
    /// The leader is fixed on the target (the pinned phase), not a variable.
    pub(super) pinned: bool,
    /// Number of variable drones: `slots`, or `slots - 1` when pinned.
    pub(super) n: usize,
    /// The free tethers with at least one variable end: (tether index, variable of its
    /// leader-side end, variable of its ground-side end).
    pub(super) ends: Vec<(usize, Option<usize>, Option<usize>)>,
    pub(super) anchor: Vec2,
    /// Cost of the tethers among held drones (constant).
    pub(super) held_cost: f64,
    /// Constant Hessian of the cost, `K (x) I2`, K is `n x n` row-major.
    pub(super) k: Vec<f64>,
}

/// One QP step: the step, the constraints used and their multipliers.
pub(super) struct Qp {
    pub(super) d: Vec<f64>,
    pub(super) used: Vec<usize>,
    pub(super) lambda: Vec<f64>,
    /// Largest elastic slack.
    pub(super) slack: f64,
}

/// `d' H d` for a dense row-major `H`.
pub(super) fn quad_form(h: &[f64], d: &[f64]) -> f64 {
    let m = d.len();
    let mut s = 0.0;
    for i in 0..m {
        let mut r = 0.0;
        for j in 0..m {
            r += h[i * m + j] * d[j];
        }
        s += d[i] * r;
    }
    s
}

/// `prog` solved by Clarabel (the fallback of [`cone_qp::Program::solve`]): primal and dual,
/// or `None` when Clarabel does not solve it either.
pub(crate) fn clarabel_solve(prog: &cone_qp::Program) -> Option<(Vec<f64>, Vec<f64>)> {
    let n = prog.n;
    let rows = prog.h.len();
    let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        for j in i..n {
            let v = prog.p[i * n + j];
            if v != 0.0 {
                pi.push(i);
                pj.push(j);
                pv.push(v);
            }
        }
    }
    let p = CscMatrix::new_from_triplets(n, n, pi, pj, pv);
    let (mut ai, mut aj, mut av) = (Vec::new(), Vec::new(), Vec::new());
    for r in 0..rows {
        for k in prog.start[r]..prog.start[r + 1] {
            ai.push(r);
            aj.push(prog.cols[k]);
            av.push(prog.vals[k]);
        }
    }
    let a = CscMatrix::new_from_triplets(rows, n, ai, aj, av);
    let mut cones = vec![SupportedConeT::NonnegativeConeT(prog.nonneg)];
    cones.extend((0..prog.socs).map(|_| SupportedConeT::SecondOrderConeT(3)));
    // Iterative refinement stays on: without it the static regularisation leaves residuals
    // of ~1e-5 on the linearised rows (the penalty entry of the cost amplifies it), and the
    // SQP stalls slightly infeasible.
    let settings = DefaultSettings::<f64> {
        verbose: false,
        max_iter: 100,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &prog.q, &a, &prog.h, &cones, settings).ok()?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            Some((solver.solution.x.clone(), solver.solution.z.clone()))
        }
        _ => None,
    }
}

pub(super) struct Local {
    pub(super) x: Vec<Vec2>,
    pub(super) status: LocalStatus,
    pub(super) iterations: usize,
    pub(super) qp_solves: usize,
}

impl<'a> Problem<'a> {
    /// The problem of `req` with drones `free+1..` held; with `pinned`, the leader too is
    /// held, on the target.
    pub(super) fn new(cfg: &'a PlannerConfig, req: &SolveRequest, pinned: bool) -> Self {
        let nd = req.current.len();
        let slots = req.free;
        let anchor = if slots < nd {
            req.current[slots]
        } else {
            cfg.ground_station
        };
        let mut held_cost = 0.0;
        for i in slots..nd {
            let next = req
                .current
                .get(i + 1)
                .copied()
                .unwrap_or(cfg.ground_station);
            held_cost += cfg.beta * (req.current[i] - next).norm_squared();
        }
        let pinned = pinned && slots > 0;
        let n = slots - usize::from(pinned);
        let var = |s: usize| if pinned { s.checked_sub(1) } else { Some(s) };
        let mut ends = Vec::new();
        for t in 0..slots {
            let a = var(t);
            let b = if t + 1 < slots { var(t + 1) } else { None };
            if a.is_some() || b.is_some() {
                ends.push((t, a, b));
            }
        }
        let mut k = vec![0.0; n * n];
        if !pinned && n > 0 {
            k[0] += 2.0 * cfg.alpha;
        }
        for &(_, a, b) in &ends {
            for i in [a, b].into_iter().flatten() {
                k[i * n + i] += 2.0 * cfg.beta;
            }
            if let (Some(a), Some(b)) = (a, b) {
                k[a * n + b] -= 2.0 * cfg.beta;
                k[b * n + a] -= 2.0 * cfg.beta;
            }
        }
        Self {
            cfg,
            target: req.target,
            slots,
            pinned,
            n,
            ends,
            anchor,
            held_cost,
            k,
        }
    }

    /// Position of chain slot `s` (`s == slots` is the anchor).
    pub(super) fn slot_pos(&self, x: &[Vec2], s: usize) -> Vec2 {
        if s >= self.slots {
            self.anchor
        } else if self.pinned {
            if s == 0 { self.target } else { x[s - 1] }
        } else {
            x[s]
        }
    }

    /// The variables of a guess of the free drones (leader first): all of them, or all but
    /// the leader when pinned.
    pub(super) fn vars_of(&self, guess: &[Vec2]) -> Vec<Vec2> {
        guess
            .get(usize::from(self.pinned)..)
            .unwrap_or_default()
            .to_vec()
    }

    pub(super) fn full(&self, x: &[Vec2], req: &SolveRequest) -> Vec<Vec2> {
        let mut c: Vec<Vec2> = (0..self.slots).map(|s| self.slot_pos(x, s)).collect();
        c.extend_from_slice(&req.current[self.slots..]);
        c
    }

    pub(super) fn cost(&self, x: &[Vec2]) -> f64 {
        let mut t = 0.0;
        for s in 0..self.slots {
            t += (self.slot_pos(x, s) - self.slot_pos(x, s + 1)).norm_squared();
        }
        let lead = self.slot_pos(x, 0) - self.target;
        self.cfg.alpha * lead.norm_squared() + self.cfg.beta * t + self.held_cost
    }

    /// The row of `source`, deferred when lazy ([`PlannerConfig::lazy_rows`]).
    pub(super) fn slot(&self, source: Source, lower: f64) -> Slot {
        if self.cfg.lazy_rows {
            Slot::of(source, lower)
        } else {
            Slot::now(source.lin())
        }
    }

    pub(super) fn eval(&self, x: &[Vec2]) -> Eval {
        let cfg = self.cfg;
        let n = self.n;
        let mut grad = vec![0.0; 2 * n];
        if !self.pinned && n > 0 {
            let lead = 2.0 * cfg.alpha * (x[0] - self.target);
            grad[0] += lead.x;
            grad[1] += lead.y;
        }
        let mut lins = Vec::new();
        let mut tethers = Vec::with_capacity(self.ends.len());
        let mut violation = 0.0_f64;
        for &(t, a, b) in &self.ends {
            let v = self.slot_pos(x, t) - self.slot_pos(x, t + 1);
            tethers.push(v);
            let g = 2.0 * cfg.beta * v;
            if let Some(i) = a {
                grad[2 * i] += g.x;
                grad[2 * i + 1] += g.y;
            }
            if let Some(j) = b {
                grad[2 * j] -= g.x;
                grad[2 * j + 1] -= g.y;
            }
            let len = v.norm();
            let u = if len > 1e-12 {
                v / len
            } else {
                Vec2::new(1.0, 0.0)
            };
            violation = violation.max(len - cfg.tether_max);
            let ends = usize::from(a.is_some()) + usize::from(b.is_some());
            lins.push(Slot::now(Lin {
                value: len - cfg.tether_min,
                a,
                ga: u,
                b,
                gb: -u,
                lipschitz: ends as f64 * std::f64::consts::SQRT_2,
            }));
        }
        for (i, &p) in x.iter().enumerate() {
            for e in &cfg.obstacles {
                let lower = (p - e.center()).norm() - e.bounding_radius() - cfg.delta;
                let clear = cfg.delta;
                lins.push(self.slot(Source::Point { i, p, e: *e, clear }, lower));
            }
        }
        for &(t, a, b) in &self.ends {
            let (p, q) = (self.slot_pos(x, t), self.slot_pos(x, t + 1));
            for e in &cfg.obstacles {
                let lower =
                    point_segment_distance(e.center(), p, q) - e.bounding_radius() - cfg.sigma;
                let clear = cfg.sigma;
                lins.push(self.slot(
                    Source::Segment {
                        a,
                        b,
                        p,
                        q,
                        e: *e,
                        clear,
                    },
                    lower,
                ));
            }
        }
        // A deferred constraint's lower bound is positive: it never adds to the violation.
        for l in &lins {
            violation = violation.max(-l.lower);
        }
        Eval {
            f: self.cost(x),
            grad,
            lins,
            tethers,
            violation,
        }
    }

    /// Tether vector `idx` of `ends` after the step `d`.
    pub(super) fn tether_after(&self, e: &Eval, idx: usize, d: &[f64]) -> Vec2 {
        let (_, a, b) = self.ends[idx];
        let mut t = e.tethers[idx];
        if let Some(i) = a {
            t += Vec2::new(d[2 * i], d[2 * i + 1]);
        }
        if let Some(j) = b {
            t -= Vec2::new(d[2 * j], d[2 * j + 1]);
        }
        t
    }

    pub(super) fn merit(&self, e: &Eval, mu: f64) -> f64 {
        e.f + mu * e.violation
    }

    /// The exact Hessian of the cost, `K (x) I2`, dense `2n x 2n` row-major.
    pub(super) fn cost_hessian(&self) -> Vec<f64> {
        let n = self.n;
        let m = 2 * n;
        let mut h = vec![0.0; m * m];
        for i in 0..n {
            for j in 0..n {
                for c in 0..2 {
                    h[(2 * i + c) * m + 2 * j + c] = self.k[i * n + j];
                }
            }
        }
        h
    }

    /// Value of the model of the merit at step `d`, over the constraints `used`.
    pub(super) fn model(&self, e: &Eval, hess: &[f64], used: &[usize], d: &[f64], mu: f64) -> f64 {
        let mut m = e.f + 0.5 * quad_form(hess, d);
        for (g, di) in e.grad.iter().zip(d) {
            m += g * di;
        }
        m + mu * self.model_violation(e, used, d)
    }

    /// Largest violation of the linearised constraints `used` and of the tether cones at step
    /// `d` (0 when they all hold).
    pub(super) fn model_violation(&self, e: &Eval, used: &[usize], d: &[f64]) -> f64 {
        let mut viol = 0.0_f64;
        for &j in used {
            viol = viol.max(-e.lins[j].get().at(d));
        }
        for idx in 0..self.ends.len() {
            viol = viol.max(self.tether_after(e, idx, d).norm() - self.cfg.tether_max);
        }
        viol
    }

    /// The elastic QP of one SQP step within the box `|d_i| <= radius`. Returns the step
    /// and the constraints it used, or `None` if neither the dense solver nor Clarabel solved it.
    pub(super) fn qp(&self, e: &Eval, hess: &[f64], radius: f64, mu: f64) -> Option<Qp> {
        let n = self.n;
        let nv = 2 * n;
        // Constraints that can become active within the box (a deferred one only once its
        // lower bound says it might: its exact value is never below it).
        let used: Vec<usize> = e
            .lins
            .iter()
            .enumerate()
            .filter(|(_, l)| {
                l.lower <= l.lipschitz * radius + 1e-6
                    && l.get().value <= l.lipschitz * radius + 1e-6
            })
            .map(|(j, _)| j)
            .collect();
        let ml = used.len();
        // Variables: the step (2n), then one elastic slack shared by every constraint (an
        // l-infinity penalty).
        let mut prog = cone_qp::Program::new(nv + 1);
        for i in 0..nv {
            prog.p[i * (nv + 1)..i * (nv + 1) + nv].copy_from_slice(&hess[i * nv..(i + 1) * nv]);
        }
        prog.q[..nv].copy_from_slice(&e.grad);
        prog.q[nv] = mu;
        // Rows G x + s = h: -J d - slack <= c per linearised constraint, the slack
        // nonnegative, the box; then per tether (tether_max + slack, v + d_a - d_b) in the
        // second-order cone.
        let mut entries: Vec<(usize, f64)> = Vec::with_capacity(5);
        for &j in &used {
            let l = e.lins[j].get();
            entries.clear();
            for (drone, g) in [(l.a, l.ga), (l.b, l.gb)] {
                if let Some(dr) = drone {
                    entries.push((2 * dr, -g[0]));
                    entries.push((2 * dr + 1, -g[1]));
                }
            }
            entries.push((nv, -1.0));
            prog.row(&entries, l.value);
        }
        prog.row(&[(nv, -1.0)], 0.0);
        for v in 0..nv {
            prog.row(&[(v, 1.0)], radius);
            prog.row(&[(v, -1.0)], radius);
        }
        prog.nonneg = prog.h.len();
        for (idx, &(_, ta, tb)) in self.ends.iter().enumerate() {
            prog.row(&[(nv, -1.0)], self.cfg.tether_max);
            for c in 0..2 {
                entries.clear();
                if let Some(i) = ta {
                    entries.push((2 * i + c, -1.0));
                }
                if let Some(j) = tb {
                    entries.push((2 * j + c, 1.0));
                }
                prog.row(&entries, e.tethers[idx][c]);
            }
        }
        prog.socs = self.ends.len();
        let (x, z) = match prog.solve() {
            Some(sol) => (sol.x, sol.z),
            None => clarabel_solve(&prog)?,
        };
        let d: Vec<f64> = x[..nv].iter().map(|v| v.clamp(-radius, radius)).collect();
        let lambda: Vec<f64> = z[..ml].iter().map(|z| z.max(0.0)).collect();
        let slack = x[nv..].iter().fold(0.0_f64, |m, v| m.max(*v));
        if d.iter().all(|v| v.is_finite()) {
            Some(Qp {
                d,
                used,
                lambda,
                slack,
            })
        } else {
            None
        }
    }

    /// Trust-region SQP from `start` (the free drones).
    pub(super) fn solve(&self, start: &[Vec2]) -> Local {
        let mut qps = 0usize;
        if self.n == 0 {
            // Nothing to move (the pinned leader alone): the exact check decides.
            return Local {
                x: Vec::new(),
                status: LocalStatus::Converged,
                iterations: 0,
                qp_solves: 0,
            };
        }
        const FEAS_TOL: f64 = 1e-9;
        const STEP_TOL: f64 = 1e-7;
        const ETA: f64 = 0.1;
        const NEAR_FEASIBLE: f64 = 1e-4;
        let radius_max = 2.0 * self.cfg.tether_max;
        let mut x = start.to_vec();
        let mut e = self.eval(&x);
        let mut radius = 4.0_f64.min(radius_max);
        let mut hess = self.cost_hessian();
        let mu_max = self.cfg.penalty * 1e6;
        let mut mu = self.cfg.penalty;
        // Largest multiplier of the last QP whose slack vanished.
        let mut lambda_est = 0.0_f64;
        let mut it = 0;
        while it < self.cfg.max_iterations {
            it += 1;
            // Penalty steering (after Byrd, Nocedal and Waltz): near feasibility start from
            // twice the last multiplier estimate (a larger penalty there only causes the
            // Maratos effect); while the elastic QP keeps slack, raise the penalty by 10 until
            // the step achieves a tenth of the linearised-violation reduction that the largest
            // penalty would.
            if e.violation <= NEAR_FEASIBLE {
                mu = self.cfg.penalty.max(2.0 * lambda_est).min(mu_max);
            }
            qps += 1;
            let mut sol = self.qp(&e, &hess, radius, mu);
            if let Some(q) = &sol
                && q.slack > 1e-9
                && mu < mu_max
            {
                let zero = vec![0.0; q.d.len()];
                let v0 = self.model_violation(&e, &q.used, &zero);
                let best = self
                    .qp(&e, &hess, radius, mu_max)
                    .map(|b| self.model_violation(&e, &b.used, &b.d))
                    .unwrap_or(0.0);
                if v0 > FEAS_TOL && v0 - best <= 1e-9 + 1e-6 * v0 && radius >= 1e-3 {
                    // No step in the trust region reduces the linearised violation: a
                    // stationary point of the violation, locally infeasible.
                    return self.end(x, &e, FEAS_TOL, it, qps);
                }
                let mut vd = self.model_violation(&e, &q.used, &q.d);
                while vd - best > 0.1 * (v0 - best).max(0.0) + 1e-12 && mu < mu_max {
                    mu = (mu * 10.0).min(mu_max);
                    qps += 1;
                    sol = self.qp(&e, &hess, radius, mu);
                    match &sol {
                        Some(q) => vd = self.model_violation(&e, &q.used, &q.d),
                        None => break,
                    }
                }
            }
            if let Some(q) = &sol
                && q.slack <= 1e-9
            {
                let lmax = q.lambda.iter().fold(0.0_f64, |m, v| m.max(*v));
                lambda_est = lmax;
                mu = mu.max(2.0 * lmax).min(mu_max);
            }
            let phi = self.merit(&e, mu);
            let Some(Qp {
                d, used, lambda, ..
            }) = sol
            else {
                radius *= 0.25;
                if radius < 1e-9 {
                    return self.end(x, &e, FEAS_TOL, it, qps);
                }
                continue;
            };
            let step = d.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            let pred = phi - self.model(&e, &hess, &used, &d, mu);
            if step <= STEP_TOL || pred <= 1e-12 * (1.0 + phi.abs()) {
                return self.end(x, &e, FEAS_TOL, it, qps);
            }
            let trial: Vec<Vec2> = x
                .iter()
                .enumerate()
                .map(|(i, p)| p + Vec2::new(d[2 * i], d[2 * i + 1]))
                .collect();
            let mut et = self.eval(&trial);
            let mut rho = (phi - self.merit(&et, mu)) / pred;
            let mut trial = trial;
            let mut d = d;
            if rho < 0.75 && et.violation > 0.0 {
                // Second-order correction: the curvature of the active constraints made the
                // step infeasible (the Maratos effect); project it back onto them.
                if let Some(c) = self.correction(&e, &et, &used, &d) {
                    let dc: Vec<f64> = d.iter().zip(&c).map(|(a, b)| a + b).collect();
                    let tc: Vec<Vec2> = x
                        .iter()
                        .enumerate()
                        .map(|(i, p)| p + Vec2::new(dc[2 * i], dc[2 * i + 1]))
                        .collect();
                    let ec = self.eval(&tc);
                    let rc = (phi - self.merit(&ec, mu)) / pred;
                    if rc > rho {
                        rho = rc;
                        trial = tc;
                        et = ec;
                        d = dc;
                    }
                }
            }
            if rho >= ETA {
                self.bfgs(&mut hess, &e, &et, &used, &lambda, &d);
                x = trial;
                e = et;
            }
            if rho < 0.25 {
                radius = 0.25 * step;
            } else if rho > 0.75 && step > 0.99 * radius {
                radius = (2.0 * radius).min(radius_max);
            }
            if radius < 1e-9 {
                return self.end(x, &e, FEAS_TOL, it, qps);
            }
        }
        Local {
            status: LocalStatus::IterationLimit,
            x,
            iterations: it,
            qp_solves: qps,
        }
    }

    /// Second-order correction `c`: the least-norm step with `J_A c = -c_A(x + d)` for the
    /// constraints `A` that the QP step `d` made active (linearised value within 1e-7 of 0,
    /// tether cones within 1e-7 of `tether_max`), with `J_A` their gradients at `x`: it moves
    /// them back onto their boundary.
    pub(super) fn correction(
        &self,
        e: &Eval,
        et: &Eval,
        used: &[usize],
        d: &[f64],
    ) -> Option<Vec<f64>> {
        let m = d.len();
        let mut rows: Vec<(Vec<f64>, f64)> = Vec::new();
        for &j in used {
            let l = e.lins[j].get();
            if l.at(d).abs() <= 1e-7 {
                rows.push((l.dense(m), -et.lins[j].get().value));
            }
        }
        for (idx, &(_, a, b)) in self.ends.iter().enumerate() {
            let len = e.tethers[idx].norm();
            if self.tether_after(e, idx, d).norm() >= self.cfg.tether_max - 1e-7 && len > 1e-12 {
                // c(x) = tether_max - |v| >= 0, gradient -u at the leader-side end.
                let u = e.tethers[idx] / len;
                let cone = Lin {
                    value: 0.0,
                    a,
                    ga: -u,
                    b,
                    gb: u,
                    lipschitz: 0.0,
                };
                rows.push((
                    cone.dense(m),
                    -(self.cfg.tether_max - et.tethers[idx].norm()),
                ));
            }
        }
        if rows.is_empty() || rows.len() > m {
            return None;
        }
        let k = rows.len();
        let jj = nalgebra::DMatrix::from_fn(k, k, |a, b| {
            rows[a]
                .0
                .iter()
                .zip(&rows[b].0)
                .map(|(x, y)| x * y)
                .sum::<f64>()
                + if a == b { 1e-12 } else { 0.0 }
        });
        let rhs = nalgebra::DVector::from_fn(k, |a, _| rows[a].1);
        let w = jj.cholesky()?.solve(&rhs);
        let c: Vec<f64> = (0..m)
            .map(|i| (0..k).map(|a| rows[a].0[i] * w[a]).sum())
            .collect();
        if c.iter().all(|v| v.is_finite()) {
            Some(c)
        } else {
            None
        }
    }

    /// Damped BFGS update (Powell) of the Hessian of the Lagrangian of the linearised
    /// constraints (the tether cones are exact in the QP and need no curvature).
    pub(super) fn bfgs(
        &self,
        hess: &mut [f64],
        e0: &Eval,
        e1: &Eval,
        used: &[usize],
        lambda: &[f64],
        s: &[f64],
    ) {
        let m = s.len();
        let mut y: Vec<f64> = e1.grad.iter().zip(&e0.grad).map(|(a, b)| a - b).collect();
        for (&j, &lam) in used.iter().zip(lambda) {
            if lam == 0.0 {
                continue;
            }
            let (g0, g1) = (e0.lins[j].get().dense(m), e1.lins[j].get().dense(m));
            for i in 0..m {
                y[i] -= lam * (g1[i] - g0[i]);
            }
        }
        let bs: Vec<f64> = (0..m)
            .map(|i| (0..m).map(|j| hess[i * m + j] * s[j]).sum())
            .collect();
        let sbs: f64 = s.iter().zip(&bs).map(|(a, b)| a * b).sum();
        let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
        if sbs.is_nan() || sbs <= 1e-16 {
            return;
        }
        let theta = if sy >= 0.2 * sbs {
            1.0
        } else {
            0.8 * sbs / (sbs - sy)
        };
        let r: Vec<f64> = y
            .iter()
            .zip(&bs)
            .map(|(yi, bi)| theta * yi + (1.0 - theta) * bi)
            .collect();
        let sr: f64 = s.iter().zip(&r).map(|(a, b)| a * b).sum();
        if sr.is_nan() || sr <= 1e-16 || !r.iter().all(|v| v.is_finite()) {
            return;
        }
        for i in 0..m {
            for j in 0..m {
                hess[i * m + j] += r[i] * r[j] / sr - bs[i] * bs[j] / sbs;
            }
        }
        // Keep it exactly symmetric.
        for i in 0..m {
            for j in 0..i {
                let a = 0.5 * (hess[i * m + j] + hess[j * m + i]);
                hess[i * m + j] = a;
                hess[j * m + i] = a;
            }
        }
    }

    pub(super) fn end(
        &self,
        x: Vec<Vec2>,
        e: &Eval,
        feas_tol: f64,
        it: usize,
        qps: usize,
    ) -> Local {
        let status = if e.violation <= feas_tol {
            LocalStatus::Converged
        } else {
            LocalStatus::Stalled
        };
        Local {
            x,
            status,
            iterations: it,
            qp_solves: qps,
        }
    }

    pub(super) fn report(&self, kind: StartKind, req: &SolveRequest, local: &Local) -> StartReport {
        let configuration = self.full(&local.x, req);
        let feasible = violations(self.cfg, &configuration, req.free).is_empty();
        StartReport {
            kind,
            pinned: self.pinned,
            status: local.status,
            feasible,
            cost: configuration_cost(self.cfg, &configuration, req.target),
            leader_error: (configuration[0] - req.target).norm(),
            iterations: local.iterations,
            qp_solves: local.qp_solves,
            configuration,
        }
    }
}
