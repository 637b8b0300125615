//! A dense primal-dual interior-point solver for the planner's small SQP steps: a convex QP
//! over a nonnegative cone and 3-dimensional second-order cones,
//!
//! ```text
//! minimise ½ x'Px + q'x   subject to   G x + s = h,   s in R+^l x Q3 x ... x Q3,
//! ```
//!
//! with few variables (`2 NF + 1`, at most 21) and a hundred or so sparse rows. It reduces
//! every Newton system to the `n x n` matrix `P + G' W^-2 G` (Nesterov-Todd scaling `W`) and
//! factors it densely, so an iteration costs about ten microseconds where a general sparse
//! conic solver spends most of its time on set-up, ordering and refinement of a KKT system of
//! `n + m` rows. The method is Mehrotra's predictor-corrector as in Vandenberghe's CVXOPT
//! `coneqp` (its initial point and step rules), with ECOS's form of the cones' scaling. The
//! planner falls back to Clarabel when this returns `None`.

/// The program: `P` dense `n x n` row-major (symmetric, positive semidefinite), `G` by rows
/// (compressed: row `r` is `cols/vals[start[r]..start[r + 1]]`), the first `nonneg` rows the
/// nonnegative cone, then `socs` blocks of three rows, each a second-order cone
/// `s0 >= ||(s1, s2)||`.
pub struct Program {
    pub n: usize,
    pub p: Vec<f64>,
    pub q: Vec<f64>,
    pub start: Vec<usize>,
    pub cols: Vec<usize>,
    pub vals: Vec<f64>,
    pub h: Vec<f64>,
    pub nonneg: usize,
    pub socs: usize,
}

/// A solution: primal `x` and duals `z` (one per row).
pub struct Solution {
    pub x: Vec<f64>,
    pub z: Vec<f64>,
}

/// Relative tolerances of the residuals and of the duality gap (relative to the cost).
const TOL: f64 = 1e-9;
const GAP_TOL: f64 = 1e-11;
/// An iterate whose largest relative residual or gap is below this is returned when the
/// iteration cannot go on (a Newton matrix singular to rounding near the optimum).
const ALMOST: f64 = 1e-8;
const MAX_ITER: usize = 60;
/// Iterations without a better iterate before the solve stops at the best.
const STALL: usize = 4;
/// Fraction of the step to the boundary taken.
const STEP: f64 = 0.99;

impl Program {
    /// An empty program of `n` variables (zero cost, no rows).
    pub fn new(n: usize) -> Self {
        Self {
            n,
            p: vec![0.0; n * n],
            q: vec![0.0; n],
            start: vec![0],
            cols: Vec::new(),
            vals: Vec::new(),
            h: Vec::new(),
            nonneg: 0,
            socs: 0,
        }
    }

    /// Appends the row `sum vals[k] x[cols[k]] + s = h` (the caller keeps the cone order:
    /// every nonnegative row before the first cone's rows).
    pub fn row(&mut self, entries: &[(usize, f64)], h: f64) {
        for &(c, v) in entries {
            if v != 0.0 {
                self.cols.push(c);
                self.vals.push(v);
            }
        }
        self.start.push(self.cols.len());
        self.h.push(h);
    }

    fn rows(&self) -> usize {
        self.h.len()
    }

    /// `out = G x`.
    fn g_times(&self, x: &[f64], out: &mut [f64]) {
        for (r, o) in out.iter_mut().enumerate() {
            let mut acc = 0.0;
            for k in self.start[r]..self.start[r + 1] {
                acc += self.vals[k] * x[self.cols[k]];
            }
            *o = acc;
        }
    }

    /// `out += G' z`.
    fn gt_add(&self, z: &[f64], out: &mut [f64]) {
        for (r, &zr) in z.iter().enumerate() {
            if zr != 0.0 {
                for k in self.start[r]..self.start[r + 1] {
                    out[self.cols[k]] += self.vals[k] * zr;
                }
            }
        }
    }

    /// `out = P x`.
    fn p_times(&self, p: &[f64], x: &[f64], out: &mut [f64]) {
        let n = self.n;
        for (i, o) in out.iter_mut().enumerate() {
            let row = &p[i * n..(i + 1) * n];
            *o = row.iter().zip(x).map(|(a, b)| a * b).sum();
        }
    }

    /// Solves the program; `None` when the iteration limit is reached first or a Newton
    /// matrix is not positive definite (the caller falls back to a general solver).
    pub fn solve(&self) -> Option<Solution> {
        // The cost scaled to entries of at most 1 (the elastic penalty reaches 1e7): the
        // same minimiser, duals divided by the scale, and a better-centred initial point.
        let c = self
            .q
            .iter()
            .chain(&self.p)
            .fold(1.0_f64, |a, v| a.max(v.abs()));
        if c == 1.0 {
            return self.solve_with(&self.p, &self.q, 1.0);
        }
        let p: Vec<f64> = self.p.iter().map(|v| v / c).collect();
        let q: Vec<f64> = self.q.iter().map(|v| v / c).collect();
        let mut sol = self.solve_with(&p, &q, 1.0 / c)?;
        for z in &mut sol.z {
            *z *= c;
        }
        Some(sol)
    }

    /// The initial point (coneqp): the least-squares point of the KKT system with W = I, its
    /// slack and dual shifted into the cones; `(x, s, z)`, `None` when the Newton matrix does
    /// not factorise.
    fn initial_point(&self, p: &[f64], q: &[f64]) -> Option<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let (m, l) = (self.rows(), self.nonneg);
        let mut s = vec![0.0; m];
        let mut z = vec![0.0; m];
        let ones = Scaling::identity(l, self.socs);
        let chol = self.newton_matrix(p, &ones)?;
        let mut rhs: Vec<f64> = q.iter().map(|v| -v).collect();
        self.gt_add(&self.h, &mut rhs);
        let x = chol.solve(&rhs);
        let mut gx = vec![0.0; m];
        self.g_times(&x, &mut gx);
        for r in 0..m {
            s[r] = self.h[r] - gx[r];
            z[r] = gx[r] - self.h[r];
        }
        shift_into_cone(&mut s, l, self.socs);
        shift_into_cone(&mut z, l, self.socs);
        Some((x, s, z))
    }

    /// [`Program::solve`] with the cost `(p, q)` in place of the program's (the program's
    /// divided by `1 / unit`): the duality gap is measured relative to the cost, or to `unit`
    /// (1 before the scaling) when smaller.
    fn solve_with(&self, p: &[f64], q: &[f64], unit: f64) -> Option<Solution> {
        let n = self.n;
        let m = self.rows();
        let l = self.nonneg;
        if m != l + 3 * self.socs || p.len() != n * n || q.len() != n {
            return None;
        }
        let nu = (l + self.socs) as f64;
        let h_norm = self.h.iter().fold(1.0_f64, |a, v| a.max(v.abs()));
        let q_norm = q.iter().fold(1.0_f64, |a, v| a.max(v.abs()));

        let (mut x, mut s, mut z) = self.initial_point(p, q)?;

        let mut rx = vec![0.0; n];
        let mut rz = vec![0.0; m];
        let mut gx = vec![0.0; m];
        let (mut bx, mut bz) = (vec![0.0; n], vec![0.0; m]);
        let (mut neg_lambda, mut wi_ds, mut w_dz) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        let (mut bc, mut corr, mut u) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        let mut work = Work {
            wiu: vec![0.0; m],
            t: vec![0.0; m],
            gdx: vec![0.0; m],
        };
        let (mut aff, mut dir) = (Step::new(n, m), Step::new(n, m));
        // The best iterate so far by its largest relative residual, for an early stop.
        let mut best: Option<(f64, Vec<f64>, Vec<f64>, usize)> = None;
        let give_up = |best: Option<(f64, Vec<f64>, Vec<f64>, usize)>| {
            best.filter(|b| b.0 <= ALMOST)
                .map(|(_, x, z, _)| Solution { x, z })
        };
        for it in 0..MAX_ITER {
            // Residuals.
            self.p_times(p, &x, &mut rx);
            for (r, qv) in rx.iter_mut().zip(q) {
                *r += qv;
            }
            let px_q: f64 = x.iter().zip(&rx).map(|(a, b)| a * b).sum::<f64>();
            let pcost = 0.5 * (px_q + x.iter().zip(q).map(|(a, b)| a * b).sum::<f64>());
            self.gt_add(&z, &mut rx);
            self.g_times(&x, &mut gx);
            for r in 0..m {
                rz[r] = gx[r] + s[r] - self.h[r];
            }
            let gap: f64 = s.iter().zip(&z).map(|(a, b)| a * b).sum();
            let pres = inf_norm(&rz) / h_norm;
            let dres = inf_norm(&rx) / q_norm;
            let rel_gap = gap / pcost.abs().max(unit);
            if pres <= TOL && dres <= TOL && rel_gap <= GAP_TOL {
                return Some(Solution { x, z });
            }
            let worst = pres.max(dres).max(rel_gap);
            if best.as_ref().is_none_or(|b| worst < b.0) {
                best = Some((worst, x.clone(), z.clone(), it));
            } else if best
                .as_ref()
                .is_some_and(|b| b.0 <= ALMOST && it >= b.3 + STALL)
            {
                // Nearly solved and no progress for STALL iterations: rounding has the last
                // word.
                return give_up(best);
            }
            let mu = gap / nu;
            // Rounding can put a cone's slack or dual on its boundary (near the optimum both
            // approach it; their first entries are then the difference of nearly equal
            // numbers): push it back in by a relative 1e-12, which the next Newton step
            // absorbs as a residual.
            nudge_inside(&mut s, l, self.socs);
            nudge_inside(&mut z, l, self.socs);
            let Some(w) = Scaling::new(&s, &z, l, self.socs) else {
                return give_up(best);
            };
            let Some(chol) = self.newton_matrix(p, &w) else {
                return give_up(best);
            };

            // Affine (predictor) direction: bc = -λ∘λ, so u = λ \ bc = -λ.
            for r in 0..m {
                neg_lambda[r] = -w.lambda[r];
                bz[r] = -rz[r];
            }
            for i in 0..n {
                bx[i] = -rx[i];
            }
            self.direction(&chol, &w, &bx, &bz, &neg_lambda, &mut work, &mut aff);
            // Step lengths in the scaled space, where s and z are both λ (W is an automorphism
            // of the cones): better conditioned near the boundary than in s and z.
            w.apply_inv(&aff.s, &mut wi_ds);
            w.apply(&aff.z, &mut w_dz);
            let alpha_a = max_step(&w.lambda, &wi_ds, l, self.socs)
                .min(max_step(&w.lambda, &w_dz, l, self.socs))
                .min(1.0);
            let mut gap_a = 0.0;
            for r in 0..m {
                gap_a += (s[r] + alpha_a * aff.s[r]) * (z[r] + alpha_a * aff.z[r]);
            }
            let sigma = (gap_a / gap).clamp(0.0, 1.0).powi(3);

            // Combined direction: bc = -λ∘λ - (W^-1 ds_a)∘(W dz_a) + σ μ e.
            jordan(&w.lambda, &w.lambda, l, self.socs, &mut bc);
            jordan(&wi_ds, &w_dz, l, self.socs, &mut corr);
            for r in 0..m {
                bc[r] = -bc[r] - corr[r];
            }
            for r in 0..l {
                bc[r] += sigma * mu;
            }
            for c in 0..self.socs {
                bc[l + 3 * c] += sigma * mu;
            }
            if !jordan_div(&w.lambda, &bc, l, self.socs, &mut u) {
                return give_up(best);
            }
            self.direction(&chol, &w, &bx, &bz, &u, &mut work, &mut dir);
            w.apply_inv(&dir.s, &mut wi_ds);
            w.apply(&dir.z, &mut w_dz);
            let alpha = (STEP
                * max_step(&w.lambda, &wi_ds, l, self.socs)
                    .min(max_step(&w.lambda, &w_dz, l, self.socs)))
            .min(1.0);
            for (a, b) in x.iter_mut().zip(&dir.x) {
                *a += alpha * b;
            }
            for r in 0..m {
                s[r] += alpha * dir.s[r];
                z[r] += alpha * dir.z[r];
            }
            if !x.iter().all(|v| v.is_finite()) {
                return give_up(best);
            }
        }
        give_up(best)
    }

    /// The Cholesky factor of `P + G' W^-2 G`.
    fn newton_matrix(&self, p: &[f64], w: &Scaling) -> Option<Cholesky> {
        let n = self.n;
        let l = self.nonneg;
        let mut mat = p.to_vec();
        for r in 0..l {
            let d = w.inv2[r];
            let span = self.start[r]..self.start[r + 1];
            for a in span.clone() {
                let (ca, va) = (self.cols[a], self.vals[a] * d);
                for b in span.clone() {
                    mat[ca * n + self.cols[b]] += va * self.vals[b];
                }
            }
        }
        for c in 0..self.socs {
            let r0 = l + 3 * c;
            let hm = &w.soc_inv2[c];
            for i in 0..3 {
                for a in self.start[r0 + i]..self.start[r0 + i + 1] {
                    let (ca, va) = (self.cols[a], self.vals[a]);
                    for j in 0..3 {
                        let hij = hm[i][j] * va;
                        for b in self.start[r0 + j]..self.start[r0 + j + 1] {
                            mat[ca * n + self.cols[b]] += hij * self.vals[b];
                        }
                    }
                }
            }
        }
        // Near the optimum `W^-2` spans many orders of magnitude and rounding can make the
        // matrix indefinite: retry with a growing static regularisation.
        let scale = (0..n)
            .fold(0.0_f64, |a, i| a.max(mat[i * n + i].abs()))
            .max(1.0);
        if let Some(c) = Cholesky::new(mat.clone(), n) {
            return Some(c);
        }
        for reg in [1e-14, 1e-12, 1e-10] {
            let mut a = mat.clone();
            for i in 0..n {
                a[i * n + i] += reg * scale;
            }
            if let Some(c) = Cholesky::new(a, n) {
                return Some(c);
            }
        }
        None
    }

    /// Solves `P dx + G'dz = bx`, `G dx + ds = bz`, `W dz + W^-1 ds = u` (with `u` the
    /// Jordan quotient of the complementarity right-hand side by λ) into `d`.
    #[allow(clippy::too_many_arguments)]
    fn direction(
        &self,
        chol: &Cholesky,
        w: &Scaling,
        bx: &[f64],
        bz: &[f64],
        u: &[f64],
        work: &mut Work,
        d: &mut Step,
    ) {
        let m = self.rows();
        // dz = W^-2 (G dx - bz) + W^-1 u; M dx = bx + G' W^-2 bz - G' W^-1 u.
        w.apply_inv(u, &mut work.wiu);
        w.apply_inv2(bz, &mut work.t);
        for r in 0..m {
            work.t[r] -= work.wiu[r];
        }
        d.x.copy_from_slice(bx);
        self.gt_add(&work.t, &mut d.x);
        chol.solve_in_place(&mut d.x);
        self.g_times(&d.x, &mut work.gdx);
        for r in 0..m {
            work.t[r] = work.gdx[r] - bz[r];
            // ds = bz - G dx.
            d.s[r] = bz[r] - work.gdx[r];
        }
        w.apply_inv2(&work.t, &mut d.z);
        for r in 0..m {
            d.z[r] += work.wiu[r];
        }
    }
}

/// Scratch vectors of one solve.
struct Work {
    wiu: Vec<f64>,
    t: Vec<f64>,
    gdx: Vec<f64>,
}

/// A direction: `dx`, `ds`, `dz`.
struct Step {
    x: Vec<f64>,
    s: Vec<f64>,
    z: Vec<f64>,
}

impl Step {
    fn new(n: usize, m: usize) -> Self {
        Self {
            x: vec![0.0; n],
            s: vec![0.0; m],
            z: vec![0.0; m],
        }
    }
}

pub(crate) fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0_f64, |a, b| a.max(b.abs()))
}

/// `x'Jy` with `J = diag(1, -1, -1)`.
fn jdot(x: &[f64], y: &[f64]) -> f64 {
    x[0] * y[0] - x[1] * y[1] - x[2] * y[2]
}

/// `x'Jx` as `(x0 - |x1|)(x0 + |x1|)`: accurate near the cone's boundary, where the
/// difference of squares cancels.
pub(crate) fn jnorm2(x: &[f64]) -> f64 {
    let r = (x[1] * x[1] + x[2] * x[2]).sqrt();
    (x[0] - r) * (x[0] + r)
}

/// Adds `(1 + a) e` when `a`, the largest violation of the cones, is not negative (`e` = 1
/// on the nonnegative rows and `(1, 0, 0)` on a cone).
pub(crate) fn shift_into_cone(v: &mut [f64], l: usize, socs: usize) {
    let mut a = f64::NEG_INFINITY;
    for &x in &v[..l] {
        a = a.max(-x);
    }
    for c in 0..socs {
        let b = &v[l + 3 * c..l + 3 * c + 3];
        a = a.max(b[1].hypot(b[2]) - b[0]);
    }
    if a >= -1e-8 {
        let shift = 1.0 + a.max(0.0);
        for x in &mut v[..l] {
            *x += shift;
        }
        for c in 0..socs {
            v[l + 3 * c] += shift;
        }
    }
}

/// Moves every cone block of `v` to at least a relative `1e-12` inside its cone.
pub(crate) fn nudge_inside(v: &mut [f64], l: usize, socs: usize) {
    for c in 0..socs {
        let o = l + 3 * c;
        let r = (v[o + 1] * v[o + 1] + v[o + 2] * v[o + 2]).sqrt();
        let floor = r * (1.0 + 1e-12) + 1e-300;
        if v[o] < floor {
            v[o] = floor;
        }
    }
}

/// Jordan product `x∘y` cone by cone, into `out`.
pub(crate) fn jordan(x: &[f64], y: &[f64], l: usize, socs: usize, out: &mut [f64]) {
    for r in 0..l {
        out[r] = x[r] * y[r];
    }
    for c in 0..socs {
        let o = l + 3 * c;
        out[o] = x[o] * y[o] + x[o + 1] * y[o + 1] + x[o + 2] * y[o + 2];
        out[o + 1] = x[o] * y[o + 1] + y[o] * x[o + 1];
        out[o + 2] = x[o] * y[o + 2] + y[o] * x[o + 2];
    }
}

/// `u` with `λ∘u = r`, cone by cone (`λ` in the interior); false when a cone's `λ` is not.
pub(crate) fn jordan_div(lambda: &[f64], r: &[f64], l: usize, socs: usize, u: &mut [f64]) -> bool {
    for k in 0..l {
        u[k] = r[k] / lambda[k];
    }
    for c in 0..socs {
        let o = l + 3 * c;
        let lm = &lambda[o..o + 3];
        let det = jnorm2(lm);
        if det <= 0.0 || lm[0] <= 0.0 {
            return false;
        }
        let u0 = (lm[0] * r[o] - lm[1] * r[o + 1] - lm[2] * r[o + 2]) / det;
        u[o] = u0;
        u[o + 1] = (r[o + 1] - u0 * lm[1]) / lm[0];
        u[o + 2] = (r[o + 2] - u0 * lm[2]) / lm[0];
    }
    true
}

/// The largest `α` (infinity when unbounded) with `v + α d` in the cones.
pub(crate) fn max_step(v: &[f64], d: &[f64], l: usize, socs: usize) -> f64 {
    let mut a = f64::INFINITY;
    for r in 0..l {
        if d[r] < 0.0 {
            a = a.min(-v[r] / d[r]);
        }
    }
    a.min(max_step_cones(v, d, l, socs))
}

/// [`max_step`] on the cones alone.
pub(crate) fn max_step_cones(v: &[f64], d: &[f64], l: usize, socs: usize) -> f64 {
    let mut a = f64::INFINITY;
    for c in 0..socs {
        let o = l + 3 * c;
        let (x, dd) = (&v[o..o + 3], &d[o..o + 3]);
        // f(α) = (x + α d)'J(x + α d) = qa α² + qb α + qc, qc > 0: the first positive root
        // is where the ray leaves the cone.
        let qa = jdot(dd, dd);
        let qb = 2.0 * jdot(x, dd);
        let qc = jnorm2(x).max(0.0);
        let root = smallest_positive_root(qa, qb, qc);
        a = a.min(root);
        if dd[0] < 0.0 {
            a = a.min(-x[0] / dd[0]);
        }
    }
    a
}

fn smallest_positive_root(a: f64, b: f64, c: f64) -> f64 {
    let scale = a.abs().max(b.abs()).max(c.abs());
    if scale == 0.0 {
        return f64::INFINITY;
    }
    if a.abs() <= 1e-14 * scale {
        return if b < 0.0 { -c / b } else { f64::INFINITY };
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return f64::INFINITY;
    }
    let sq = disc.sqrt();
    let qq = -0.5 * (b + if b >= 0.0 { sq } else { -sq });
    let mut best = f64::INFINITY;
    for r in [qq / a, if qq != 0.0 { c / qq } else { f64::INFINITY }] {
        if r > 0.0 {
            best = best.min(r);
        }
    }
    best
}

/// The Nesterov-Todd scaling at `(s, z)`: per nonnegative row `W = sqrt(s/z)`, per cone
/// `W = η [w0, w1'; w1, I + w1 w1'/(1 + w0)]` (as ECOS); `λ = W z = W^-1 s`.
pub(crate) struct Scaling {
    l: usize,
    /// Nonnegative rows: `W`, `W^-1` and `W^-2 = z/s`.
    w: Vec<f64>,
    winv: Vec<f64>,
    pub(crate) inv2: Vec<f64>,
    /// Per cone: `W`, `W^-1`, `W^-2`.
    soc_w: Vec<[[f64; 3]; 3]>,
    soc_inv: Vec<[[f64; 3]; 3]>,
    pub(crate) soc_inv2: Vec<[[f64; 3]; 3]>,
    pub(crate) lambda: Vec<f64>,
}

fn mat3_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut o = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

impl Scaling {
    pub(crate) fn identity(l: usize, socs: usize) -> Self {
        let eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        Self {
            l,
            w: vec![1.0; l],
            winv: vec![1.0; l],
            inv2: vec![1.0; l],
            soc_w: vec![eye; socs],
            soc_inv: vec![eye; socs],
            soc_inv2: vec![eye; socs],
            lambda: Vec::new(),
        }
    }

    pub(crate) fn new(s: &[f64], z: &[f64], l: usize, socs: usize) -> Option<Self> {
        let mut w = Self::identity(0, 0);
        w.update(s, z, l, socs).then_some(w)
    }

    /// The scaling at `(s, z)` in place (the buffers kept); false when a point is not in the
    /// interior.
    pub(crate) fn update(&mut self, s: &[f64], z: &[f64], l: usize, socs: usize) -> bool {
        self.l = l;
        self.w.clear();
        self.winv.clear();
        self.inv2.clear();
        self.soc_w.clear();
        self.soc_inv.clear();
        self.soc_inv2.clear();
        self.lambda.clear();
        self.lambda.resize(s.len(), 0.0);
        let (sl, zl) = (&s[..l], &z[..l]);
        if sl.iter().zip(zl).any(|(&a, &b)| a <= 0.0 || b <= 0.0) {
            return false;
        }
        // Pass by pass, so that each vectorises.
        self.w
            .extend(sl.iter().zip(zl).map(|(a, b)| (a / b).sqrt()));
        self.winv.extend(self.w.iter().map(|w| 1.0 / w));
        self.inv2.extend(sl.iter().zip(zl).map(|(a, b)| b / a));
        let lambda = &mut self.lambda;
        for ((o, a), b) in lambda.iter_mut().zip(sl).zip(zl) {
            *o = (a * b).sqrt();
        }
        for c in 0..socs {
            let o = l + 3 * c;
            let (sc, zc) = (&s[o..o + 3], &z[o..o + 3]);
            let (sn2, zn2) = (jnorm2(sc), jnorm2(zc));
            if sn2 <= 0.0 || zn2 <= 0.0 || sc[0] <= 0.0 || zc[0] <= 0.0 {
                return false;
            }
            let (sn, zn) = (sn2.sqrt(), zn2.sqrt());
            let sb = [sc[0] / sn, sc[1] / sn, sc[2] / sn];
            let zb = [zc[0] / zn, zc[1] / zn, zc[2] / zn];
            let dot = sb[0] * zb[0] + sb[1] * zb[1] + sb[2] * zb[2];
            let gamma = ((1.0 + dot) / 2.0).sqrt();
            let wb = [
                (sb[0] + zb[0]) / (2.0 * gamma),
                (sb[1] - zb[1]) / (2.0 * gamma),
                (sb[2] - zb[2]) / (2.0 * gamma),
            ];
            // ECOS's form of the scaling: W = η [w0, w1'; w1, I + w1 w1'/(1 + w0)],
            // W^-1 = (1/η) [w0, -w1'; -w1, I + w1 w1'/(1 + w0)], η = (s'Js / z'Jz)^(1/4).
            let eta = (sn / zn).sqrt();
            let k = 1.0 / (1.0 + wb[0]);
            let mut wm = [[0.0; 3]; 3];
            let mut wi = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    let v = if i == 0 && j == 0 {
                        wb[0]
                    } else if i == 0 || j == 0 {
                        wb[i + j]
                    } else {
                        f64::from(u8::from(i == j)) + wb[i] * wb[j] * k
                    };
                    let sign = if (i == 0) != (j == 0) { -1.0 } else { 1.0 };
                    wm[i][j] = eta * v;
                    wi[i][j] = sign * v / eta;
                }
            }
            for i in 0..3 {
                lambda[o + i] = (0..3).map(|j| wm[i][j] * zc[j]).sum();
            }
            self.soc_inv2.push(mat3_mul(&wi, &wi));
            self.soc_w.push(wm);
            self.soc_inv.push(wi);
        }
        true
    }

    fn apply_with(
        &self,
        v: &[f64],
        out: &mut [f64],
        diag: impl Fn(usize) -> f64,
        m: &[[[f64; 3]; 3]],
    ) {
        let l = self.l;
        for r in 0..l {
            out[r] = diag(r) * v[r];
        }
        for (c, mm) in m.iter().enumerate() {
            let o = l + 3 * c;
            let (a, b, d) = (v[o], v[o + 1], v[o + 2]);
            for i in 0..3 {
                out[o + i] = mm[i][0] * a + mm[i][1] * b + mm[i][2] * d;
            }
        }
    }

    pub(crate) fn apply(&self, v: &[f64], out: &mut [f64]) {
        self.apply_with(v, out, |r| self.w[r], &self.soc_w)
    }

    pub(crate) fn apply_inv(&self, v: &[f64], out: &mut [f64]) {
        self.apply_with(v, out, |r| self.winv[r], &self.soc_inv)
    }

    pub(crate) fn apply_inv2(&self, v: &[f64], out: &mut [f64]) {
        self.apply_with(v, out, |r| self.inv2[r], &self.soc_inv2)
    }
}

/// A dense Cholesky factor `L L'` (row-major lower triangle).
struct Cholesky {
    n: usize,
    lo: Vec<f64>,
}

impl Cholesky {
    fn new(mut a: Vec<f64>, n: usize) -> Option<Self> {
        for j in 0..n {
            let mut d = a[j * n + j];
            for k in 0..j {
                d -= a[j * n + k] * a[j * n + k];
            }
            if d.is_nan() || d <= 0.0 {
                return None;
            }
            let d = d.sqrt();
            a[j * n + j] = d;
            for i in j + 1..n {
                let mut v = a[i * n + j];
                for k in 0..j {
                    v -= a[i * n + k] * a[j * n + k];
                }
                a[i * n + j] = v / d;
            }
        }
        Some(Self { n, lo: a })
    }

    fn solve(&self, b: &[f64]) -> Vec<f64> {
        let mut y = b.to_vec();
        self.solve_in_place(&mut y);
        y
    }

    fn solve_in_place(&self, y: &mut [f64]) {
        let n = self.n;
        for i in 0..n {
            let mut v = y[i];
            for k in 0..i {
                v -= self.lo[i * n + k] * y[k];
            }
            y[i] = v / self.lo[i * n + i];
        }
        for i in (0..n).rev() {
            let mut v = y[i];
            for k in i + 1..n {
                v -= self.lo[k * n + i] * y[k];
            }
            y[i] = v / self.lo[i * n + i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `λ = W z = W^-1 s` and `W W^-1 = I` on random interior points.
    #[test]
    fn nesterov_todd_scaling_maps_z_and_s_to_the_same_point() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut rnd = || rng.random_range(-1.0_f64..1.0);
        for _ in 0..200 {
            let (s1, s2, z1, z2) = (rnd(), rnd(), rnd(), rnd());
            let s = [s1.hypot(s2) + 0.01 + rnd().abs(), s1, s2];
            let z = [z1.hypot(z2) + 0.01 + rnd().abs(), z1, z2];
            let w = Scaling::new(&s, &z, 0, 1).expect("interior points");
            let mut ws = [0.0; 3];
            w.apply_inv(&s, &mut ws);
            for i in 0..3 {
                assert!((ws[i] - w.lambda[i]).abs() <= 1e-9 * (1.0 + ws[i].abs()));
            }
            let id = mat3_mul(&w.soc_w[0], &w.soc_inv[0]);
            for (i, row) in id.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    let e = if i == j { 1.0 } else { 0.0 };
                    assert!((v - e).abs() <= 1e-9, "{id:?}");
                }
            }
        }
    }

    /// A small program with a known answer: min (x - 3)^2 + (y - 1)^2 with x + y <= 2 and
    /// ||(x, y)|| <= 1.5.
    #[test]
    fn a_small_program_is_solved_to_its_known_optimum() {
        let mut p = Program::new(2);
        p.p = vec![2.0, 0.0, 0.0, 2.0];
        p.q = vec![-6.0, -2.0];
        p.row(&[(0, 1.0), (1, 1.0)], 2.0);
        p.nonneg = 1;
        p.row(&[], 1.5);
        p.row(&[(0, -1.0)], 0.0);
        p.row(&[(1, -1.0)], 0.0);
        p.socs = 1;
        let sol = p.solve().expect("solved");
        // The unconstrained optimum (3, 1) projected: the circle of radius 1.5 binds first
        // along (3, 1)/|(3, 1)|, and x + y = 1.897 there is below 2.
        // The cost is flat to first order along the circle, so the point is as accurate as
        // the square root of the gap.
        let r = 1.5 / 10f64.sqrt();
        assert!((sol.x[0] - 3.0 * r).abs() < 1e-5, "{:?}", sol.x);
        assert!((sol.x[1] - r).abs() < 1e-5, "{:?}", sol.x);
        assert!(sol.z[0].abs() < 1e-7);
    }

    /// Random programs of the planner's shape (steps of a chain, an elastic slack, linearised
    /// clearances, a box, tether cones): the same optimum as Clarabel's within its
    /// tolerances (1e-6 relative: Clarabel's answer may be infeasible by 1e-8 and so a little
    /// cheaper), every row within 1e-7 of feasible.
    #[test]
    fn random_planner_shaped_programs_agree_with_clarabel() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut rnd = || rng.random::<f64>();
        let mut solved = 0;
        for case in 0..300 {
            let drones = 1 + case % 8;
            let nv = 2 * drones;
            let n = nv + 1;
            let mut p = Program::new(n);
            // A random positive definite Hessian of the steps.
            let mut b = vec![0.0; nv * nv];
            for v in &mut b {
                *v = rnd() - 0.5;
            }
            for i in 0..nv {
                for j in 0..nv {
                    let mut acc = if i == j { 0.05 } else { 0.0 };
                    for k in 0..nv {
                        acc += b[i * nv + k] * b[j * nv + k];
                    }
                    p.p[i * n + j] = 4.0 * acc;
                }
                p.q[i] = 10.0 * (rnd() - 0.5);
            }
            p.q[nv] = [1.0, 1e3, 1e7][case % 3];
            let rows = 5 + (rnd() * 120.0) as usize;
            for _ in 0..rows {
                let d = (rnd() * drones as f64) as usize;
                let (gx, gy) = (rnd() - 0.5, rnd() - 0.5);
                let norm = gx.hypot(gy).max(1e-9);
                let value = 3.0 * rnd() - 0.5;
                p.row(
                    &[(2 * d, -gx / norm), (2 * d + 1, -gy / norm), (nv, -1.0)],
                    value,
                );
            }
            p.row(&[(nv, -1.0)], 0.0);
            let radius = 0.5 + 4.0 * rnd();
            for v in 0..nv {
                p.row(&[(v, 1.0)], radius);
                p.row(&[(v, -1.0)], radius);
            }
            p.nonneg = p.h.len();
            for t in 0..drones {
                p.row(&[(nv, -1.0)], 8.0);
                for c in 0..2 {
                    let mut e = vec![(2 * t + c, -1.0)];
                    if t + 1 < drones {
                        e.push((2 * (t + 1) + c, 1.0));
                    }
                    p.row(&e, 9.0 * (rnd() - 0.5));
                }
            }
            p.socs = drones;
            let Some(ours) = p.solve() else {
                continue;
            };
            solved += 1;
            let (xc, _) = crate::planner::clarabel_solve(&p).expect("Clarabel solves it");
            let cost = |x: &[f64]| {
                let mut c = 0.0;
                for i in 0..n {
                    c += p.q[i] * x[i];
                    for j in 0..n {
                        c += 0.5 * x[i] * p.p[i * n + j] * x[j];
                    }
                }
                c
            };
            let (a, c) = (cost(&ours.x), cost(&xc));
            assert!(
                a <= c + 1e-6 * c.abs().max(1.0),
                "case {case}: ours {a} Clarabel {c}"
            );
            let mut gx = vec![0.0; p.h.len()];
            p.g_times(&ours.x, &mut gx);
            let s: Vec<f64> = p.h.iter().zip(&gx).map(|(h, g)| h - g).collect();
            for (r, v) in s[..p.nonneg].iter().enumerate() {
                assert!(*v >= -1e-7, "case {case}: row {r} slack {v}");
            }
            for t in 0..p.socs {
                let o = p.nonneg + 3 * t;
                assert!(
                    s[o + 1].hypot(s[o + 2]) <= s[o] + 1e-7,
                    "case {case}: cone {t}"
                );
            }
        }
        assert!(
            solved >= 297,
            "the dense solver solved only {solved} of 300"
        );
    }
}
