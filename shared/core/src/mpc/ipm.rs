//! A sparse primal-dual interior-point solver for the MPC's conic program (issue 23):
//!
//! ```text
//! minimise ½ x'Px + q'x   subject to   A_e x = b_e,   G x + s = h,   s in R+^l x Q3 x ... x Q3,
//! ```
//!
//! the rows of [`ConicProgram`](super::ConicProgram)'s form in its order (the equalities, the nonnegative rows, then
//! the 3-dimensional second-order cones). Clarabel factors the `n + m` rows of the whole KKT
//! system at every iteration (4419 at Nd = 16 with 1440 beams); this one eliminates the cone
//! rows first, as CVXOPT's `coneqp` does, and factors the quasi-definite
//!
//! ```text
//! [ P + G' W^-2 G + εI   A_e' ]
//! [ A_e                 -δI   ]
//! ```
//!
//! of `n + e` rows (832 there) with a sparse LDL ([`super::ldl`]: Clarabel's QDLDL ordering
//! (AMD) and pattern, refactored on the kept pattern without QDLDL's symbolic walk; both are
//! kept while the matrix's pattern stays the same, which it does when rows come and go on the
//! same variables). Nonnegative rows without a
//! nonzero entry (the MPC's padding, `0 <= 1`) are left out. The method is the planner's
//! ([`crate::planner::cone_qp`]: Mehrotra's predictor-corrector with Nesterov-Todd scaling,
//! coneqp's initial point and step rules) with the equalities added; its tolerances (1e-7
//! relative on the residuals and the gap) are ten times tighter than the MPC's Clarabel
//! settings, so its optimum is Clarabel's to within Clarabel's own tolerance (measured on the
//! growth bench's Nd = 16 mission: 252 of 252 programs solved, objectives within 2.0e-7
//! relative, rows met to 6e-9 m where Clarabel's meet them to 4e-7; `mpc-breakdown --as-run
//! --ipm-only`). It certifies nothing about infeasibility: a program it does not solve within
//! its iterations returns `None`, and the MPC hands it to Clarabel, which decides.

use super::ldl::Ldl;
use crate::planner::cone_qp::{
    Scaling, inf_norm, jnorm2, jordan, jordan_div, max_step_cones, nudge_inside, shift_into_cone,
};
use clarabel::algebra::CscMatrix;

/// Relative tolerance of the residuals and of the duality gap.
const TOL: f64 = 1e-7;
/// An iterate this good (the MPC's Clarabel tolerance) is returned when the iteration stalls.
const ALMOST: f64 = 1e-6;
const MAX_ITER: usize = 30;
/// From this iteration on, a primal residual above [`GIVE_UP_PRES`] ends the solve.
const GIVE_UP_AT: usize = 10;
const GIVE_UP_PRES: f64 = 1e-4;
/// Iterations without a better iterate before the solve stops at the best.
const STALL: usize = 4;
/// The initial complementarity of every row and cone (the cost is scaled to entries of at
/// most 1; 0.5 to 2 measured alike, 0.1 failed 2 programs of 246).
const MU0: f64 = 1.0;
/// Fraction of the step to the boundary taken.
const STEP: f64 = 0.99;
/// Static regularisation of the two diagonal blocks (Clarabel's default constant).
const REG: f64 = 1e-8;

/// The program, in Clarabel's data: `P` upper triangular, `A` with the equality rows first,
/// then `nonneg` rows, then `socs` cones of three rows.
pub(crate) struct Program<'a> {
    pub(crate) p: &'a CscMatrix<f64>,
    pub(crate) q: &'a [f64],
    pub(crate) a: &'a CscMatrix<f64>,
    pub(crate) b: &'a [f64],
    pub(crate) zero: usize,
    pub(crate) nonneg: usize,
    pub(crate) socs: usize,
}

/// A solution: the primal `x` and the iterations taken.
pub(crate) struct Solution {
    pub(crate) x: Vec<f64>,
    pub(crate) iterations: u32,
}

/// The rows of the program as solved (compressed by rows): the equalities, the nonnegative
/// rows that have an entry, then the cones' rows.
struct Rows {
    start: Vec<usize>,
    cols: Vec<u32>,
    vals: Vec<f64>,
}

impl Rows {
    /// The rows of `a` without the nonnegative rows that have no nonzero entry (`0 <= b`:
    /// always met, the MPC's padding), with their right-hand sides and the nonnegative rows
    /// kept; `None` when such a row has `b < 0` (infeasible: Clarabel decides).
    fn of(a: &CscMatrix<f64>, b: &[f64], e: usize, l: usize) -> Option<(Self, Vec<f64>, usize)> {
        let m = a.m;
        let mut count = vec![0usize; m];
        for (&r, &v) in a.rowval.iter().zip(&a.nzval) {
            if v != 0.0 {
                count[r] += 1;
            }
        }
        // New index of each row kept.
        let mut index = vec![usize::MAX; m];
        let mut kept_b = Vec::with_capacity(m);
        let mut start = vec![0usize];
        let mut l_kept = 0;
        for r in 0..m {
            let padding = r >= e && r < e + l && count[r] == 0;
            if padding {
                if b[r] < 0.0 || b[r].is_nan() {
                    return None;
                }
                continue;
            }
            l_kept += usize::from(r >= e && r < e + l);
            index[r] = kept_b.len();
            kept_b.push(b[r]);
            start.push(start[start.len() - 1] + count[r]);
        }
        let nnz = start[start.len() - 1];
        let mut next = start[..start.len() - 1].to_vec();
        let (mut cols, mut vals) = (vec![0; nnz], vec![0.0; nnz]);
        for c in 0..a.n {
            for k in a.colptr[c]..a.colptr[c + 1] {
                let (r, v) = (a.rowval[k], a.nzval[k]);
                if v != 0.0 && index[r] != usize::MAX {
                    let d = &mut next[index[r]];
                    cols[*d] = c as u32;
                    vals[*d] = v;
                    *d += 1;
                }
            }
        }
        Some((Self { start, cols, vals }, kept_b, l_kept))
    }

    fn span(&self, r: usize) -> std::ops::Range<usize> {
        self.start[r]..self.start[r + 1]
    }

    /// `out = A[rows] x` for the rows `first..first + out.len()`.
    fn times(&self, first: usize, x: &[f64], out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate() {
            let mut acc = 0.0;
            for k in self.span(first + i) {
                acc += self.vals[k] * x[self.cols[k] as usize];
            }
            *o = acc;
        }
    }

    /// `out += A[rows]' z` for the rows `first..first + z.len()`.
    fn t_add(&self, first: usize, z: &[f64], out: &mut [f64]) {
        for (i, &zr) in z.iter().enumerate() {
            if zr != 0.0 {
                for k in self.span(first + i) {
                    out[self.cols[k] as usize] += self.vals[k] * zr;
                }
            }
        }
    }
}

/// What an entry of the KKT matrix's upper triangle is made of.
#[derive(Clone, Copy)]
enum Src {
    /// Entry `k` of `P`.
    P(usize),
    /// The diagonal entry of column `i` (the regularisation).
    Diag(usize),
    /// An entry of `A_e'` (constant).
    Eq(f64),
    /// `coef` times the `W^-2` of nonnegative row `r`.
    Row(u32, f64),
    /// `coef` times entry `(i, j)` of cone `c`'s `W^-2`.
    Cone(u32, u8, u8, f64),
}

/// The KKT matrix's pattern (upper triangle, `n + e` columns) and how to fill its values.
struct Kkt {
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    /// Slot and index of each entry of `P`'s upper triangle.
    p_slots: Vec<(usize, usize)>,
    /// Slot of each diagonal entry.
    diag: Vec<usize>,
    /// Slot and value of each equality entry.
    eq: Vec<(usize, f64)>,
    /// `(slot, row, coef)`: `vals[slot] += W^-2[row] coef`.
    rows: Vec<(u32, u32, f64)>,
    /// `(slot, cone, 3 i + j, coef)`: `vals[slot] += W^-2_cone[i][j] coef`.
    cones: Vec<(u32, u32, u8, f64)>,
    /// Entries of the matrix factored (its pattern may cover more than this one's).
    len: usize,
}

impl Kkt {
    fn new(prog: &Program<'_>, rows: &Rows, l: usize) -> Self {
        let n = prog.p.n;
        let e = prog.zero;
        let dim = n + e;
        // Every contribution `(row, column)` of the upper triangle with what it is.
        let mut at: Vec<(u32, u32)> = Vec::new();
        let mut src: Vec<Src> = Vec::new();
        let mut push = |i: usize, j: usize, s: Src| {
            at.push((i.min(j) as u32, i.max(j) as u32));
            src.push(s);
        };
        for c in 0..n {
            for k in prog.p.colptr[c]..prog.p.colptr[c + 1] {
                if prog.p.rowval[k] <= c {
                    push(prog.p.rowval[k], c, Src::P(k));
                }
            }
        }
        for i in 0..dim {
            push(i, i, Src::Diag(i));
        }
        for r in 0..e {
            for k in rows.span(r) {
                push(rows.cols[k] as usize, n + r, Src::Eq(rows.vals[k]));
            }
        }
        for r in 0..l {
            let span = rows.span(e + r);
            for a in span.clone() {
                for b in span.clone() {
                    let (ca, cb) = (rows.cols[a] as usize, rows.cols[b] as usize);
                    if ca <= cb {
                        push(ca, cb, Src::Row(r as u32, rows.vals[a] * rows.vals[b]));
                    }
                }
            }
        }
        let socs = (rows.start.len() - 1 - e - l) / 3;
        for c in 0..socs {
            let r0 = e + l + 3 * c;
            for i in 0..3u8 {
                for j in 0..3u8 {
                    for a in rows.span(r0 + usize::from(i)) {
                        for b in rows.span(r0 + usize::from(j)) {
                            let (ca, cb) = (rows.cols[a] as usize, rows.cols[b] as usize);
                            if ca <= cb {
                                let coef = rows.vals[a] * rows.vals[b];
                                push(ca, cb, Src::Cone(c as u32, i, j, coef));
                            }
                        }
                    }
                }
            }
        }
        // Bucket the contributions by column, then give each distinct row of a column its
        // slot (rows sorted within the column).
        let mut colptr = vec![0usize; dim + 1];
        for &(_, j) in &at {
            colptr[j as usize + 1] += 1;
        }
        for c in 0..dim {
            colptr[c + 1] += colptr[c];
        }
        let mut order = vec![0u32; at.len()];
        let mut next = colptr[..dim].to_vec();
        for (t, &(_, j)) in at.iter().enumerate() {
            order[next[j as usize]] = t as u32;
            next[j as usize] += 1;
        }
        let mut slot_of_row = vec![0usize; dim];
        let mut mark = vec![usize::MAX; dim];
        let mut slot = vec![0usize; at.len()];
        let mut rowval = Vec::with_capacity(at.len());
        let mut out_colptr = vec![0usize; dim + 1];
        let mut uniq = Vec::new();
        for j in 0..dim {
            let bucket = &order[colptr[j]..colptr[j + 1]];
            uniq.clear();
            for &t in bucket {
                let i = at[t as usize].0 as usize;
                if mark[i] != j {
                    mark[i] = j;
                    uniq.push(i);
                }
            }
            uniq.sort_unstable();
            for &i in &uniq {
                slot_of_row[i] = rowval.len();
                rowval.push(i);
            }
            for &t in bucket {
                slot[t as usize] = slot_of_row[at[t as usize].0 as usize];
            }
            out_colptr[j + 1] = rowval.len();
        }
        let mut kkt = Self {
            colptr: out_colptr,
            rowval,
            p_slots: Vec::new(),
            diag: vec![0; dim],
            eq: Vec::new(),
            rows: Vec::new(),
            cones: Vec::new(),
            len: 0,
        };
        kkt.len = kkt.rowval.len();
        for (t, s) in src.into_iter().enumerate() {
            let k = slot[t];
            match s {
                Src::P(i) => kkt.p_slots.push((k, i)),
                Src::Diag(i) => kkt.diag[i] = k,
                Src::Eq(v) => kkt.eq.push((k, v)),
                Src::Row(r, coef) => kkt.rows.push((k as u32, r, coef)),
                Src::Cone(c, i, j, coef) => kkt.cones.push((k as u32, c, 3 * i + j, coef)),
            }
        }
        kkt
    }

    fn nnz(&self) -> usize {
        self.len
    }

    /// Moves every slot to its place `map[slot]` in a pattern of `len` entries.
    fn remap(&mut self, map: &[u32], len: usize) {
        for (s, _) in &mut self.p_slots {
            *s = map[*s] as usize;
        }
        for s in &mut self.diag {
            *s = map[*s] as usize;
        }
        for (s, _) in &mut self.eq {
            *s = map[*s] as usize;
        }
        for (s, _, _) in &mut self.rows {
            *s = map[*s as usize];
        }
        for (s, _, _, _) in &mut self.cones {
            *s = map[*s as usize];
        }
        self.len = len;
    }

    /// The values for scaling `w` into `vals` (regularised).
    fn fill(&self, prog: &Program<'_>, w: &Scaling, vals: &mut [f64]) {
        vals.fill(0.0);
        for &(s, k) in &self.p_slots {
            vals[s] += prog.p.nzval[k];
        }
        for &(s, v) in &self.eq {
            vals[s] += v;
        }
        for &(s, r, coef) in &self.rows {
            vals[s as usize] += w.inv2[r as usize] * coef;
        }
        for &(s, c, ij, coef) in &self.cones {
            let m = &w.soc_inv2[c as usize];
            vals[s as usize] += m[usize::from(ij / 3)][usize::from(ij % 3)] * coef;
        }
        let n = prog.p.n;
        for (i, &s) in self.diag.iter().enumerate() {
            vals[s] += if i < n { REG } else { -REG };
        }
    }
}

/// The symbolic factorisation of a KKT pattern, reused while the programs' patterns fall
/// within it (rows come and go on the same variables: a tether's cones near `tether_max`, the
/// far pairs of the constraint generation), the entries a program does not have factored as
/// zeros. A union of the last patterns, to be set up less often, cost more in fill than it
/// saved (growth Nd = 16 mission, 25 % more entries allowed: 2.9 -> 3.3 ms per program).
#[derive(Default)]
pub(crate) struct Cache {
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    n: usize,
    ldl: Option<Ldl>,
}

/// How many more entries than a program's own the cached pattern may have to be reused.
const REUSE_SLACK: f64 = 0.1;

/// Where each entry of pattern `b` is in pattern `a` (both by columns, rows sorted); `None`
/// when `b` has an entry `a` has not.
fn place_in(a: (&[usize], &[usize]), b: (&[usize], &[usize])) -> Option<Vec<u32>> {
    let mut map = Vec::with_capacity(b.1.len());
    for j in 0..b.0.len() - 1 {
        let (mut p, end) = (a.0[j], a.0[j + 1]);
        for &r in &b.1[b.0[j]..b.0[j + 1]] {
            while p < end && a.1[p] < r {
                p += 1;
            }
            if p == end || a.1[p] != r {
                return None;
            }
            map.push(p as u32);
            p += 1;
        }
    }
    Some(map)
}

impl Cache {
    /// Makes the cached pattern cover `kkt`'s (a new symbolic factorisation when it does not)
    /// and moves `kkt`'s slots to their places in it.
    fn adopt(&mut self, kkt: &mut Kkt, n: usize) -> Option<()> {
        let own = (&kkt.colptr[..], &kkt.rowval[..]);
        let same_size = self.ldl.is_some()
            && self.n == n
            && self.colptr.len() == own.0.len()
            && self.rowval.len() as f64 <= (1.0 + REUSE_SLACK) * own.1.len() as f64;
        let cached = (&self.colptr[..], &self.rowval[..]);
        if let Some(map) = same_size.then(|| place_in(cached, own)).flatten() {
            kkt.remap(&map, self.rowval.len());
            return Some(());
        }
        // A new pattern: `kkt`'s own slots are its places. (The old factorisation goes first.)
        self.ldl = None;
        self.ldl = Some(Ldl::new(own.0, own.1, n)?);
        self.colptr.clone_from(&kkt.colptr);
        self.rowval.clone_from(&kkt.rowval);
        self.n = n;
        Some(())
    }

    /// The factorisation of the cached pattern with values `vals`; `None` on a zero pivot.
    fn factor(&mut self, vals: &[f64]) -> Option<&mut Ldl> {
        let ldl = self.ldl.as_mut()?;
        if ldl.refactor(vals) {
            self.ldl.as_mut()
        } else {
            self.ldl = None;
            None
        }
    }
}

/// The largest `α` (infinity when unbounded) with both `λ + α a` and `λ + α b` in the cones,
/// `inv` the inverses of `λ`'s nonnegative rows (its length is their count).
fn max_step_both(lambda: &[f64], inv: &[f64], a: &[f64], b: &[f64], socs: usize) -> f64 {
    let l = inv.len();
    // 1/α = the largest -d/λ: no division and no branch, four lanes the compiler vectorises.
    let mut lanes = [0.0_f64; 4];
    let (ic, ac, bc) = (
        inv.chunks_exact(4),
        a[..l].chunks_exact(4),
        b[..l].chunks_exact(4),
    );
    let tail = ic
        .remainder()
        .iter()
        .zip(ac.remainder())
        .zip(bc.remainder());
    for ((i, x), y) in ic.zip(ac).zip(bc) {
        for k in 0..4 {
            let t = -x[k] * i[k];
            let u = -y[k] * i[k];
            let t = if u > t { u } else { t };
            lanes[k] = if t > lanes[k] { t } else { lanes[k] };
        }
    }
    let mut m = lanes.iter().fold(0.0_f64, |a, &b| a.max(b));
    for ((&i, &x), &y) in tail {
        m = m.max(-x * i).max(-y * i);
    }
    let rows = if m > 0.0 { 1.0 / m } else { f64::INFINITY };
    rows.min(max_step_cones(lambda, a, l, socs))
        .min(max_step_cones(lambda, b, l, socs))
}

/// `out = P x` for `P` stored as its upper triangle.
fn p_times(p: &CscMatrix<f64>, x: &[f64], out: &mut [f64]) {
    out.fill(0.0);
    for c in 0..p.n {
        for k in p.colptr[c]..p.colptr[c + 1] {
            let r = p.rowval[k];
            let v = p.nzval[k];
            if r < c {
                out[r] += v * x[c];
                out[c] += v * x[r];
            } else if r == c {
                out[r] += v * x[c];
            }
        }
    }
}

/// A direction `(dx, dy, ds, dz)`.
struct Step {
    x: Vec<f64>,
    y: Vec<f64>,
    s: Vec<f64>,
    z: Vec<f64>,
}

impl Step {
    fn new(n: usize, e: usize, m: usize) -> Self {
        Self {
            x: vec![0.0; n],
            y: vec![0.0; e],
            s: vec![0.0; m],
            z: vec![0.0; m],
        }
    }
}

/// Scratch vectors of the Newton directions.
struct Newton {
    rhs: Vec<f64>,
    wiu: Vec<f64>,
    t: Vec<f64>,
    gdx: Vec<f64>,
}

impl Program<'_> {
    /// Solves the program; `None` when it is not solved within the iterations (infeasible,
    /// or too hard for this method: the caller falls back to Clarabel). `cache` keeps the
    /// symbolic factorisation for the next program.
    pub(crate) fn solve(&self, cache: &mut Cache) -> Option<Solution> {
        // The cost scaled to entries of at most 1: the same minimiser and a better-centred
        // initial point (as the planner's solver).
        let c = self
            .q
            .iter()
            .chain(&self.p.nzval)
            .fold(1.0_f64, |a, v| a.max(v.abs()));
        if c == 1.0 || !c.is_finite() {
            return self.solve_with(1.0, cache);
        }
        let mut p = self.p.clone();
        for v in &mut p.nzval {
            *v /= c;
        }
        let q: Vec<f64> = self.q.iter().map(|v| v / c).collect();
        Program {
            p: &p,
            q: &q,
            ..*self
        }
        .solve_with(1.0 / c, cache)
    }

    /// [`Program::solve`] on the cost as it is, the duality gap measured relative to the cost
    /// or to `unit` (1 before the scaling) when smaller.
    fn solve_with(&self, unit: f64, cache: &mut Cache) -> Option<Solution> {
        let n = self.p.n;
        let e = self.zero;
        if self.a.m != e + self.nonneg + 3 * self.socs
            || self.a.n != n
            || self.q.len() != n
            || self.b.len() != self.a.m
        {
            return None;
        }
        let (rows, b, l) = Rows::of(self.a, self.b, e, self.nonneg)?;
        let socs = self.socs;
        let mc = l + 3 * socs;
        let mut kkt = Kkt::new(self, &rows, l);
        cache.adopt(&mut kkt, n)?;
        let (be, h) = b.split_at(e);
        let nu = (l + socs) as f64;
        let h_norm = b.iter().fold(1.0_f64, |a, v| a.max(v.abs()));
        let q_norm = self.q.iter().fold(1.0_f64, |a, v| a.max(v.abs()));

        // The initial point (coneqp): the KKT system with W = I.
        let mut vals = vec![0.0; kkt.nnz()];
        kkt.fill(self, &Scaling::identity(l, socs), &mut vals);
        let mut nw = Newton {
            rhs: vec![0.0; n + e],
            wiu: vec![0.0; mc],
            t: vec![0.0; mc],
            gdx: vec![0.0; mc],
        };
        let mut x = vec![0.0; n];
        let mut y = vec![0.0; e];
        let mut s = vec![0.0; mc];
        let mut z = vec![0.0; mc];
        // `G x`, kept up to date with the steps (`G dx` is the direction's).
        let mut gx = vec![0.0; mc];
        {
            let ldl = cache.factor(&vals)?;
            for (r, v) in nw.rhs[..n].iter_mut().zip(self.q) {
                *r = -v;
            }
            rows.t_add(e, h, &mut nw.rhs[..n]);
            nw.rhs[n..].copy_from_slice(be);
            ldl.solve(&mut nw.rhs);
            x.copy_from_slice(&nw.rhs[..n]);
            y.copy_from_slice(&nw.rhs[n..]);
            rows.times(e, &x, &mut nw.gdx);
            gx.copy_from_slice(&nw.gdx);
            for r in 0..mc {
                s[r] = h[r] - nw.gdx[r];
                z[r] = nw.gdx[r] - h[r];
            }
            shift_into_cone(&mut s, l, socs);
            // The dual centred on the slack, `s o z = MU0 e`, rather than coneqp's `z = -s`
            // shifted into the cone: a row with a large slack (a far bound) then starts with a
            // small dual instead of lifting every dual by its slack (Nd = 16 mission: 18.7 ->
            // 14.3 iterations per solve).
            for r in 0..l {
                z[r] = MU0 / s[r];
            }
            for c in 0..socs {
                let o = l + 3 * c;
                let det = jnorm2(&s[o..o + 3]);
                z[o] = MU0 * s[o] / det;
                z[o + 1] = -MU0 * s[o + 1] / det;
                z[o + 2] = -MU0 * s[o + 2] / det;
            }
        }

        let mut rx = vec![0.0; n];
        let mut ry = vec![0.0; e];
        let mut rz = vec![0.0; mc];
        let (mut bx, mut by, mut bz) = (vec![0.0; n], vec![0.0; e], vec![0.0; mc]);
        let (mut neg_lambda, mut wi_ds, mut w_dz) = (vec![0.0; mc], vec![0.0; mc], vec![0.0; mc]);
        let (mut bc, mut corr, mut u) = (vec![0.0; mc], vec![0.0; mc], vec![0.0; mc]);
        let (mut aff, mut dir) = (Step::new(n, e, mc), Step::new(n, e, mc));
        let mut px = vec![0.0; n];
        let mut w = Scaling::identity(0, 0);
        let mut inv_lambda = vec![0.0; l];
        let mut best: Option<(f64, Vec<f64>, usize)> = None;
        let give_up = |best: Option<(f64, Vec<f64>, usize)>, it: usize| {
            best.filter(|b| b.0 <= ALMOST).map(|(_, x, _)| Solution {
                x,
                iterations: it as u32,
            })
        };
        for it in 0..MAX_ITER {
            // Residuals.
            p_times(self.p, &x, &mut px);
            let pcost = 0.5 * x.iter().zip(&px).map(|(a, b)| a * b).sum::<f64>()
                + x.iter().zip(self.q).map(|(a, b)| a * b).sum::<f64>();
            for i in 0..n {
                rx[i] = px[i] + self.q[i];
            }
            rows.t_add(0, &y, &mut rx);
            rows.t_add(e, &z, &mut rx);
            rows.times(0, &x, &mut ry);
            for (r, v) in ry.iter_mut().zip(be) {
                *r -= v;
            }
            for r in 0..mc {
                rz[r] = gx[r] + s[r] - h[r];
            }
            let gap: f64 = s.iter().zip(&z).map(|(a, b)| a * b).sum();
            let pres = inf_norm(&rz).max(inf_norm(&ry)) / h_norm;
            let dres = inf_norm(&rx) / q_norm;
            let rel_gap = gap / pcost.abs().max(unit);
            if !(pres.is_finite() && dres.is_finite() && rel_gap.is_finite()) {
                return give_up(best, it);
            }
            if pres <= TOL && dres <= TOL && rel_gap <= TOL {
                return Some(Solution {
                    x,
                    iterations: it as u32,
                });
            }
            // A program still this far from feasible after this many iterations is taken for
            // infeasible (the MPC's fallback ticks: Clarabel decides them); a feasible one is
            // within 1e-4 by then (`mpc-breakdown --ipm-only`: every program Clarabel solves on
            // a tethered sixteen-drone mission with 80 tail ticks in 500 is still solved).
            if it >= GIVE_UP_AT && pres > GIVE_UP_PRES {
                return None;
            }
            let worst = pres.max(dres).max(rel_gap);
            if best.as_ref().is_none_or(|b| worst < b.0) {
                best = Some((worst, x.clone(), it));
            } else if best
                .as_ref()
                .is_some_and(|b| b.0 <= ALMOST && it >= b.2 + STALL)
            {
                return give_up(best, it);
            }
            let mu = gap / nu.max(1.0);
            nudge_inside(&mut s, l, socs);
            nudge_inside(&mut z, l, socs);
            if !w.update(&s, &z, l, socs) {
                return give_up(best, it);
            }
            for (i, v) in inv_lambda.iter_mut().zip(&w.lambda) {
                *i = 1.0 / v;
            }
            kkt.fill(self, &w, &mut vals);
            let Some(ldl) = cache.factor(&vals) else {
                return give_up(best, it);
            };

            // Affine (predictor) direction.
            for r in 0..mc {
                neg_lambda[r] = -w.lambda[r];
                bz[r] = -rz[r];
            }
            for i in 0..n {
                bx[i] = -rx[i];
            }
            for i in 0..e {
                by[i] = -ry[i];
            }
            self.direction(
                &rows,
                ldl,
                &mut nw,
                &w,
                (&bx, &by, &bz),
                &neg_lambda,
                &mut aff,
            );
            w.apply_inv(&aff.s, &mut wi_ds);
            w.apply(&aff.z, &mut w_dz);
            let alpha_a = max_step_both(&w.lambda, &inv_lambda, &wi_ds, &w_dz, socs).min(1.0);
            let mut gap_a = 0.0;
            for r in 0..mc {
                gap_a += (s[r] + alpha_a * aff.s[r]) * (z[r] + alpha_a * aff.z[r]);
            }
            let sigma = (gap_a / gap).clamp(0.0, 1.0).powi(3);

            // Combined direction.
            jordan(&w.lambda, &w.lambda, l, socs, &mut bc);
            jordan(&wi_ds, &w_dz, l, socs, &mut corr);
            for r in 0..mc {
                bc[r] = -bc[r] - corr[r];
            }
            for v in &mut bc[..l] {
                *v += sigma * mu;
            }
            for c in 0..socs {
                bc[l + 3 * c] += sigma * mu;
            }
            if !jordan_div(&w.lambda, &bc, l, socs, &mut u) {
                return give_up(best, it);
            }
            self.direction(&rows, ldl, &mut nw, &w, (&bx, &by, &bz), &u, &mut dir);
            w.apply_inv(&dir.s, &mut wi_ds);
            w.apply(&dir.z, &mut w_dz);
            let alpha =
                (STEP * max_step_both(&w.lambda, &inv_lambda, &wi_ds, &w_dz, socs)).min(1.0);
            for (a, b) in x.iter_mut().zip(&dir.x) {
                *a += alpha * b;
            }
            for (a, b) in y.iter_mut().zip(&dir.y) {
                *a += alpha * b;
            }
            for r in 0..mc {
                s[r] += alpha * dir.s[r];
                z[r] += alpha * dir.z[r];
                gx[r] += alpha * nw.gdx[r];
            }
            if !x.iter().all(|v| v.is_finite()) {
                return give_up(best, MAX_ITER);
            }
        }
        give_up(best, MAX_ITER)
    }

    /// Solves `P dx + A_e'dy + G'dz = bx`, `A_e dx = by`, `G dx + ds = bz`,
    /// `W dz + W^-1 ds = u` into `d`.
    #[allow(clippy::too_many_arguments)]
    fn direction(
        &self,
        rows: &Rows,
        ldl: &mut Ldl,
        nw: &mut Newton,
        w: &Scaling,
        (bx, by, bz): (&[f64], &[f64], &[f64]),
        u: &[f64],
        d: &mut Step,
    ) {
        let n = self.p.n;
        let e = self.zero;
        let mc = bz.len();
        // dz = W^-2 (G dx - bz) + W^-1 u; H dx + A_e'dy = bx + G' (W^-2 bz - W^-1 u).
        w.apply_inv(u, &mut nw.wiu);
        w.apply_inv2(bz, &mut nw.t);
        for r in 0..mc {
            nw.t[r] -= nw.wiu[r];
        }
        nw.rhs[..n].copy_from_slice(bx);
        rows.t_add(e, &nw.t, &mut nw.rhs[..n]);
        nw.rhs[n..].copy_from_slice(by);
        ldl.solve(&mut nw.rhs);
        d.x.copy_from_slice(&nw.rhs[..n]);
        d.y.copy_from_slice(&nw.rhs[n..]);
        rows.times(e, &d.x, &mut nw.gdx);
        for r in 0..mc {
            nw.t[r] = nw.gdx[r] - bz[r];
            d.s[r] = bz[r] - nw.gdx[r];
        }
        w.apply_inv2(&nw.t, &mut d.z);
        for r in 0..mc {
            d.z[r] += nw.wiu[r];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::place_in;

    #[test]
    fn a_pattern_is_placed_in_a_pattern_that_covers_it() {
        // Columns: [0], [0 1], [1 2]; the smaller one lacks entry (0, 1).
        let big = (&[0usize, 1, 3, 5][..], &[0usize, 0, 1, 1, 2][..]);
        let small = (&[0usize, 1, 2, 4][..], &[0usize, 1, 1, 2][..]);
        assert_eq!(place_in(big, small), Some(vec![0, 2, 3, 4]));
        assert_eq!(place_in(big, big), Some(vec![0, 1, 2, 3, 4]));
        // An entry the cached pattern has not.
        assert_eq!(place_in(small, big), None);
        let other = (&[0usize, 1, 2, 4][..], &[0usize, 1, 0, 2][..]);
        assert_eq!(place_in(big, other), None);
    }
}
