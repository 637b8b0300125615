//! The conic program of a tick (3.32): its rows (dynamics, the applied interval, the
//! samples' bounds, polygons, distances and tether cones), the cost, the condensed form, the
//! sparse buffers reused from tick to tick, and the plan decoded from a solution.

use super::*;

pub(super) fn triplets(m: &CscMatrix<f64>) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::with_capacity(m.nzval.len());
    for c in 0..m.n {
        for k in m.colptr[c]..m.colptr[c + 1] {
            out.push((m.rowval[k], c, m.nzval[k]));
        }
    }
    out
}

/// Buffers reused from tick to tick, and the last Clarabel solver with the sparsity pattern it
/// was set up for. When the next program has the same pattern (the usual case: polygon rows are
/// padded to a reserved count per drone, see [`reserve_rows`]), only the new values are copied
/// into it (`update_P/q/A/b`) and Clarabel's setup (KKT assembly, AMD ordering, symbolic
/// factorisation, allocations) is skipped. The solution is the same as a fresh solver's: every
/// solve starts from Clarabel's default initial point.
#[derive(Default)]
pub(super) struct Workspace {
    pub(super) eq: Rows,
    pub(super) ineq: Rows,
    pub(super) soc: Rows,
    /// Dimension of each second-order cone, in the order of the rows of `soc`.
    pub(super) soc_dims: Vec<usize>,
    /// Polygon rows reserved per drone: `[applied interval, each predicted sample]`.
    pub(super) caps: Vec<[Reservation; 3]>,
    pub(super) a: Csc,
    pub(super) b: Vec<f64>,
    pub(super) cones: Vec<SupportedConeT<f64>>,
    pub(super) cached: Option<Cached>,
    pub(super) counters: SolverCounters,
    /// Whether to capture every program solved (see [`Mpc::capture_programs`]).
    pub(super) capture: bool,
    /// The captured programs.
    pub(super) captured: Vec<ConicProgram>,
    /// The symbolic factorisation of the MPC's own solver's last program.
    pub(super) ipm: super::ipm::Cache,
    /// The own solver gave up on a program of this tick (taken for infeasible): Clarabel
    /// solves the rest of the tick's programs (the fallback's, which are rarely feasible then).
    pub(super) own_off: bool,
    /// Minimum-distance rows of the program being built (only while capturing).
    pub(super) min_rows: Vec<MinDistanceRow>,
}

/// A solver and the pattern it was set up for.
pub(super) struct Cached {
    pub(super) solver: DefaultSolver<f64>,
    pub(super) p: CscMatrix<f64>,
    pub(super) a_colptr: Vec<usize>,
    pub(super) a_rowval: Vec<usize>,
    pub(super) cones: Vec<SupportedConeT<f64>>,
}

impl Clone for Workspace {
    /// A clone keeps the reservations (so that it builds the same programs) and the counters,
    /// and starts with empty buffers and no solver (those are caches only).
    fn clone(&self) -> Self {
        Self {
            caps: self.caps.clone(),
            counters: self.counters,
            capture: self.capture,
            ..Self::default()
        }
    }
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workspace")
            .field("cached", &self.cached.is_some())
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

/// A compressed-column matrix under construction (the fields of Clarabel's `CscMatrix`).
#[derive(Default)]
pub(super) struct Csc {
    pub(super) m: usize,
    pub(super) n: usize,
    pub(super) colptr: Vec<usize>,
    pub(super) rowval: Vec<usize>,
    pub(super) nzval: Vec<f64>,
    /// Next free slot per column while scattering.
    pub(super) next: Vec<usize>,
}

impl Csc {
    /// Fills the matrix from row-ordered blocks stacked on top of each other (block `k`'s row
    /// `r` is row `r + rows of blocks 0..k`), by a counting sort on the columns: within each
    /// column the rows come out sorted, and repeated entries are summed. `b` receives the
    /// right-hand sides in the same order.
    pub(super) fn fill(&mut self, blocks: &[&Rows], n: usize, b: &mut Vec<f64>) {
        self.n = n;
        self.m = blocks.iter().map(|r| r.len()).sum();
        self.colptr.clear();
        self.colptr.resize(n + 1, 0);
        for rows in blocks {
            for &c in &rows.j {
                self.colptr[c + 1] += 1;
            }
        }
        for c in 0..n {
            self.colptr[c + 1] += self.colptr[c];
        }
        let nnz = self.colptr[n];
        self.rowval.clear();
        self.rowval.resize(nnz, 0);
        self.nzval.clear();
        self.nzval.resize(nnz, 0.0);
        self.next.clear();
        self.next.extend_from_slice(&self.colptr[..n]);
        b.clear();
        let mut offset = 0;
        for rows in blocks {
            for ((&r, &c), &v) in rows.i.iter().zip(&rows.j).zip(&rows.v) {
                let d = self.next[c];
                self.rowval[d] = r + offset;
                self.nzval[d] = v;
                self.next[c] += 1;
            }
            offset += rows.len();
            b.extend_from_slice(&rows.b);
        }
        // Sum repeated (row, column) entries, compacting in place.
        let mut w = 0;
        let mut start = 0;
        for c in 0..n {
            let end = self.colptr[c + 1];
            let first = w;
            for k in start..end {
                if w > first && self.rowval[w - 1] == self.rowval[k] {
                    self.nzval[w - 1] += self.nzval[k];
                } else {
                    self.rowval[w] = self.rowval[k];
                    self.nzval[w] = self.nzval[k];
                    w += 1;
                }
            }
            self.colptr[c + 1] = w;
            start = end;
        }
        self.rowval.truncate(w);
        self.nzval.truncate(w);
    }

    /// A Clarabel copy.
    pub(super) fn to_clarabel(&self) -> CscMatrix<f64> {
        CscMatrix::new(
            self.m,
            self.n,
            self.colptr.clone(),
            self.rowval.clone(),
            self.nzval.clone(),
        )
    }
}

/// The polygon rows reserved for one group (a drone's applied interval, or its predicted
/// samples).
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Reservation {
    pub(super) rows: usize,
    /// Consecutive solves with more than [`PAD_SLACK`] rows unused.
    pub(super) idle: usize,
}

/// Polygon rows to reserve for a group that needs `count`: the previous reservation while it
/// holds them, else `count +` [`PAD_HEADROOM`]; a reservation with more than [`PAD_SLACK`] rows
/// unused for [`PAD_PATIENCE`] solves in a row shrinks to `count +` [`PAD_HEADROOM`]. The
/// unused rows are `0 . u <= 1` on the same variables, so the sparsity pattern of the program
/// stays the same from tick to tick while the number of polygon edges changes by a few.
pub(super) fn reserve_rows(res: &mut Reservation, count: usize) -> usize {
    if count > res.rows {
        res.rows = count + PAD_HEADROOM;
        res.idle = 0;
    } else if count + PAD_SLACK < res.rows {
        res.idle += 1;
        if res.idle >= PAD_PATIENCE {
            res.rows = count + PAD_HEADROOM;
            res.idle = 0;
        }
    } else {
        res.idle = 0;
    }
    res.rows
}

/// Spare polygon rows reserved when a group's reservation is (re)set.
pub(super) const PAD_HEADROOM: usize = 3;
/// Unused reserved rows tolerated without shrinking.
pub(super) const PAD_SLACK: usize = 6;
/// Solves with more than [`PAD_SLACK`] unused rows before a reservation shrinks.
pub(super) const PAD_PATIENCE: usize = 10;

/// The triplets `(rows, columns, values)` of a sparse matrix.
pub(super) type Triplets = (Vec<usize>, Vec<usize>, Vec<f64>);

/// The program being built (the workspace's row buffers) and what every block of rows needs.
pub(super) struct Build<'a> {
    pub(super) lay: Layout,
    pub(super) x0: &'a [DroneState],
    /// The margin every bound keeps (`MpcConfig::margin`).
    pub(super) m: f64,
    /// Record the distance rows for an exported program.
    pub(super) capture: bool,
    /// The far pairs whose rows this program has, `(i, k, now)` ([`Mpc::near_pairs`], every
    /// one of them or those constraint generation keeps, in that order).
    pub(super) pairs: &'a [(usize, usize, f64)],
    pub(super) eq: &'a mut Rows,
    pub(super) ineq: &'a mut Rows,
    pub(super) soc: &'a mut Rows,
    pub(super) soc_dims: &'a mut Vec<usize>,
    pub(super) caps: &'a mut Vec<[Reservation; 3]>,
    pub(super) min_rows: &'a mut Vec<MinDistanceRow>,
}

/// What the rows of every predicted sample share ([`Mpc::samples`]).
pub(super) struct Samples {
    /// Substep indices of the inner instants of a predicted interval.
    pub(super) inner: Vec<usize>,
    /// Per drone: the polygon edges its largest reach box can touch, with margin and inset.
    pub(super) pred_hs: Vec<Vec<(Halfspace, f64, f64)>>,
    /// Per drone: the reserved count of those rows.
    pub(super) pred_rows: Vec<usize>,
    /// Pairs of drones (not consecutive) the reach boxes can bring together: `(i, k, now)`.
    pub(super) near_pairs: Vec<(usize, usize, f64)>,
    /// Drones other than Nd the reach box can bring near the GS: `(i, now)`.
    pub(super) gs_pairs: Vec<(usize, f64)>,
    /// The reach box of the first sample.
    pub(super) first_r: f64,
}

/// Variable layout of the conic program.
pub(super) struct Layout {
    pub(super) nd: usize,
    pub(super) n: usize,
}

impl Layout {
    pub(super) fn u(&self, j: usize, i: usize, c: usize) -> usize {
        j * 2 * self.nd + 2 * i + c
    }
    /// State component `c` (0,1 position; 2,3 velocity) of drone `i` at step `j >= 1`.
    pub(super) fn x(&self, j: usize, i: usize, c: usize) -> usize {
        self.n * 2 * self.nd + (j - 1) * 4 * self.nd + 4 * i + c
    }
    pub(super) fn len(&self) -> usize {
        self.n * 6 * self.nd
    }
    /// Number of input variables (the first indices).
    pub(super) fn inputs(&self) -> usize {
        self.n * 2 * self.nd
    }
    /// `(j, i, c)` of a state index.
    pub(super) fn decode_x(&self, k: usize) -> (usize, usize, usize) {
        let r = k - self.inputs();
        (r / (4 * self.nd) + 1, (r % (4 * self.nd)) / 4, r % 4)
    }
}

/// The states as affine functions of the inputs: `x_i(j) = F^j x_i(0) + sum_l F^(j-1-l) G u_i(l)`.
pub(super) struct Condenser<'a> {
    pub(super) lay: &'a Layout,
    /// `F^j x_i(0)` for every step j = 0..N and drone i.
    pub(super) free: Vec<Vec<nalgebra::Vector4<f64>>>,
    /// `F^k G` for k = 0..N-1.
    pub(super) fg: Vec<Matrix4x2<f64>>,
}

impl Condenser<'_> {
    /// Rewrites a row over states and inputs as a row over inputs: `coeffs . z <= rhs` with the
    /// state entries expanded and their constant part moved to the right-hand side.
    pub(super) fn lower(
        &self,
        coeffs: &[(usize, f64)],
        rhs: f64,
        out: &mut Vec<(usize, f64)>,
    ) -> f64 {
        out.clear();
        let mut rhs = rhs;
        for &(k, a) in coeffs {
            if k < self.lay.inputs() {
                out.push((k, a));
                continue;
            }
            let (j, i, c) = self.lay.decode_x(k);
            rhs -= a * self.free[j][i][c];
            for l in 0..j {
                let m = &self.fg[j - 1 - l];
                for cc in 0..2 {
                    let v = a * m[(c, cc)];
                    if v != 0.0 {
                        out.push((self.lay.u(l, i, cc), v));
                    }
                }
            }
        }
        out.sort_unstable_by_key(|e| e.0);
        out.dedup_by(|b, a| {
            if a.0 == b.0 {
                a.1 += b.1;
                true
            } else {
                false
            }
        });
        rhs
    }

    pub(super) fn lower_rows(&self, rows: &Rows) -> Rows {
        let mut out = Rows::default();
        let mut buf = Vec::new();
        let mut start = 0;
        let mut tmp = Vec::new();
        for r in 0..rows.len() {
            tmp.clear();
            while start < rows.i.len() && rows.i[start] == r {
                tmp.push((rows.j[start], rows.v[start]));
                start += 1;
            }
            let rhs = self.lower(&tmp, rows.b[r], &mut buf);
            out.push(&buf, rhs);
        }
        out
    }
}

/// Rows of one cone kind, as triplets.
#[derive(Default)]
pub(super) struct Rows {
    pub(super) i: Vec<usize>,
    pub(super) j: Vec<usize>,
    pub(super) v: Vec<f64>,
    pub(super) b: Vec<f64>,
}

impl Rows {
    /// Appends a row. Every coefficient given is kept, zeros too: the sparsity pattern depends
    /// only on which variables a row involves, never on its values.
    pub(super) fn push(&mut self, coeffs: &[(usize, f64)], rhs: f64) {
        for &(c, v) in coeffs {
            self.add(c, v);
        }
        self.end(rhs);
    }
    /// Adds coefficient `v` of variable `c` to the row being built.
    pub(super) fn add(&mut self, c: usize, v: f64) {
        self.i.push(self.b.len());
        self.j.push(c);
        self.v.push(v);
    }
    /// Closes the row being built with right-hand side `rhs`.
    pub(super) fn end(&mut self, rhs: f64) {
        self.b.push(rhs);
    }
    pub(super) fn len(&self) -> usize {
        self.b.len()
    }
    pub(super) fn clear(&mut self) {
        self.i.clear();
        self.j.clear();
        self.v.clear();
        self.b.clear();
    }
}

/// Half-width per axis of the box each drone's predicted position stays in, around its
/// current position, at time `t` ahead: what the velocity bound allows plus 0.3 m for the
/// overshoot between samples. It never binds in practice and lets the polygon edges beyond it
/// be dropped exactly.
pub(super) fn reach_box(cfg: &MpcConfig, t: f64) -> f64 {
    cfg.v_max * t + 0.3
}

/// The half-planes constraining drone `i`: the non-redundant edges of the intersection of the
/// polygons of its tethers (each kept exactly as given). When the intersection is empty (a
/// stale set that no longer contains the drone) every half-plane is kept: the program is then
/// infeasible as it should be.
pub(super) fn drone_halfspaces(polys: &[ConvexPolygon], i: usize, nd: usize) -> Vec<Halfspace> {
    let all: Vec<Halfspace> = incident_tethers(i)
        .filter(|&t| t < nd)
        .filter_map(|t| polys.get(t))
        .flat_map(|p| p.halfspaces.iter().copied())
        .collect();
    let bound = 1e4;
    let clipped = ConvexPolygon::from_halfspaces(all.clone(), bound);
    if clipped.vertices.len() < 3 {
        return all;
    }
    let tol = 1e-9 * (1.0 + bound);
    let mut kept: Vec<Halfspace> = all
        .iter()
        .filter(|h| {
            clipped
                .vertices
                .iter()
                .filter(|v| h.eval(**v).abs() <= tol)
                .count()
                >= 2
        })
        .copied()
        .collect();
    kept.dedup();
    kept
}

/// Unit direction for the linearised distance constraint: the linearisation point's, else the
/// current one's, else x.
pub(super) fn lin_direction(preferred: Vec2, current: Vec2) -> Vec2 {
    if preferred.norm() > 1e-9 {
        preferred.normalize()
    } else if current.norm() > 1e-9 {
        current.normalize()
    } else {
        Vec2::new(1.0, 0.0)
    }
}

impl Mpc {
    /// The cost (3.32a): tracking of the goals at every sample and the input rate, as the
    /// triplets of `P` and the vector `q`.
    pub(super) fn cost_terms(
        &self,
        lay: &Layout,
        input: &MpcInput<'_>,
        u_prev: &[Vec2],
    ) -> (Triplets, Vec<f64>) {
        let cfg = &self.cfg;
        let (nd, n) = (lay.nd, lay.n);
        let nz = lay.len();
        let mut pi = Vec::new();
        let mut pj = Vec::new();
        let mut pv = Vec::new();
        let mut q = vec![0.0; nz];
        let qw = cfg.q_weight;
        let tu = cfg.tu_weight;
        for j in 1..=n {
            for i in 0..nd {
                for c in 0..2 {
                    let k = lay.x(j, i, c);
                    pi.push(k);
                    pj.push(k);
                    pv.push(2.0 * qw);
                    q[k] -= 2.0 * qw * input.goals[i][c];
                }
            }
        }
        for j in 0..n {
            for i in 0..nd {
                for c in 0..2 {
                    let k = lay.u(j, i, c);
                    // Diagonal: one rate term with the previous input, one with the next.
                    let mut diag = 2.0 * tu;
                    if j + 1 < n {
                        diag += 2.0 * tu;
                    }
                    pi.push(k);
                    pj.push(k);
                    pv.push(diag);
                    if j == 0 {
                        q[k] -= 2.0 * tu * u_prev[i][c];
                    } else {
                        let kprev = lay.u(j - 1, i, c);
                        pi.push(kprev);
                        pj.push(k);
                        pv.push(-2.0 * tu);
                    }
                }
            }
        }
        ((pi, pj, pv), q)
    }

    /// The dynamics (3.32b) (none when condensed) and the terminal rest (3.32j).
    pub(super) fn dynamics_rows(&self, rows: &mut Build<'_>) {
        let cfg = &self.cfg;
        let (nd, n) = (rows.lay.nd, rows.lay.n);
        let (lay, x0) = (&rows.lay, rows.x0);
        let eq = &mut *rows.eq;
        // Dynamics (3.32b): x(j+1) = F x(j) + G u(j).
        let f = &self.tick_f;
        let g = &self.tick_g;
        for j in 0..if cfg.condensed { 0 } else { n } {
            for i in 0..nd {
                let xi = x0[i].to_vector();
                // The structural zeros of F and G (the axes are decoupled) are left out; they
                // are the same at every tick.
                for r in 0..4 {
                    eq.add(lay.x(j + 1, i, r), 1.0);
                    for c in 0..2 {
                        if g[(r, c)] != 0.0 {
                            eq.add(lay.u(j, i, c), -g[(r, c)]);
                        }
                    }
                    let mut rhs = 0.0;
                    if j == 0 {
                        rhs = (f.row(r) * xi)[0];
                    } else {
                        for c in 0..4 {
                            if f[(r, c)] != 0.0 {
                                eq.add(lay.x(j, i, c), -f[(r, c)]);
                            }
                        }
                    }
                    eq.end(rhs);
                }
            }
        }
        // Terminal rest (3.32j).
        for i in 0..nd {
            for c in 2..4 {
                eq.push(&[(lay.x(n, i, c), 1.0)], 0.0);
            }
        }
    }

    /// The applied interval's rows: input bounds, the polygons over every substep, the tether
    /// cones.
    pub(super) fn applied_rows(&self, rows: &mut Build<'_>, drone_hs: &[Vec<Halfspace>]) {
        let nd = rows.lay.nd;
        let m = rows.m;
        let (lay, x0) = (&rows.lay, rows.x0);
        let (ineq, soc, soc_dims, caps) = (
            &mut *rows.ineq,
            &mut *rows.soc,
            &mut *rows.soc_dims,
            &mut *rows.caps,
        );
        // The applied interval, exactly at every substep.
        for i in 0..nd {
            let xi = x0[i].to_vector();
            for c in 0..2 {
                let (lo, hi) = self.applied_interval(&x0[i], c);
                ineq.push(&[(lay.u(0, i, c), 1.0)], hi);
                ineq.push(&[(lay.u(0, i, c), -1.0)], -lo);
            }
            // Polygons of both tethers of drone i over the applied interval.
            {
                let first = ineq.len();
                for h in &drone_hs[i] {
                    // The margin applies to u itself: dividing it by the small gains of the
                    // first substeps would demand centimetres of room from a drone at rest on
                    // an edge.
                    if let Some(best) = self.applied_edge_bound(&xi, h) {
                        ineq.push(
                            &[(lay.u(0, i, 0), h.n.x), (lay.u(0, i, 1), h.n.y)],
                            best - m,
                        );
                    }
                }
                let rows = reserve_rows(&mut caps[i][0], ineq.len() - first);
                while ineq.len() < first + rows {
                    ineq.push(&[(lay.u(0, i, 0), 0.0), (lay.u(0, i, 1), 0.0)], 1.0);
                }
            }
        }
        // The tether cones of the applied interval (see `applied_tether_cones`).
        for (i, other, t, d, _) in self.applied_tether_cones(x0) {
            // |fa - fb + gain (ua - ub)| <= L   <=>   [L/gain; (ua - ub) + (fa - fb)/gain] in SOC.
            soc.push(&[], t);
            for c in 0..2 {
                soc.add(lay.u(0, i, c), -1.0);
                if let Some(o) = other {
                    soc.add(lay.u(0, o, c), 1.0);
                }
                soc.end(d[c]);
            }
            soc_dims.push(3);
        }
    }

    /// What the rows of every predicted sample share: the inner instants, the polygon edges
    /// each drone's reach box can touch (with their margins and insets) and their reserved
    /// counts, the pairs near enough for a distance row.
    pub(super) fn samples(
        &self,
        rows: &mut Build<'_>,
        polys: &[ConvexPolygon],
        drone_hs: &[Vec<Halfspace>],
    ) -> Samples {
        let cfg = &self.cfg;
        let (nd, n) = (rows.lay.nd, rows.lay.n);
        let m = rows.m;
        let x0 = rows.x0;
        let caps = &mut *rows.caps;
        let k_in = cfg.inner_samples;
        let inner: Vec<usize> = (1..=k_in)
            .map(|r| r * cfg.substeps / (k_in + 1))
            .filter(|&s| s > 0)
            .collect();
        // The polygon rows of the predicted samples: the edges the largest reach box (j = N)
        // can touch, each with its margin, at every sample (at an earlier sample, with a smaller
        // box, an edge the box cannot touch is redundant: the same rows at every sample keep the
        // sparsity pattern fixed at no cost in exactness), padded to the reserved count.
        let last_box = reach_box(cfg, n as f64 * cfg.ts);
        let pred_hs: Vec<Vec<(Halfspace, f64, f64)>> = (0..nd)
            .map(|i| {
                let p0 = x0[i].p;
                drone_hs[i]
                    .iter()
                    .filter_map(|h| {
                        // The predicted margin never asks for more than half the room the drone
                        // has now: a drone near an edge may still close in on it (halving its
                        // distance each tick at most), one farther away keeps the whole margin.
                        let room = (h.b - h.n.dot(&p0)).max(0.0);
                        let pm = m + cfg.predicted_margin.min(0.5 * room);
                        let inset = self.inset_of(polys, i, h);
                        let l1 = h.n.x.abs() + h.n.y.abs();
                        (h.n.dot(&p0) + last_box * l1 > h.b - pm - inset).then_some((*h, pm, inset))
                    })
                    .collect()
            })
            .collect();
        let pred_rows: Vec<usize> = (0..nd)
            .map(|i| reserve_rows(&mut caps[i][1], pred_hs[i].len()))
            .collect();
        let near_pairs = rows.pairs.to_vec();
        let gs_pairs: Vec<(usize, f64)> = (0..nd.saturating_sub(1))
            .map(|i| (i, (x0[i].p - cfg.ground_station).norm()))
            .filter(|&(_, d)| d < cfg.gs_keep_out + m + SQRT_2 * last_box)
            .collect();
        let first_r = reach_box(cfg, cfg.ts);
        Samples {
            inner,
            pred_hs,
            pred_rows,
            near_pairs,
            gs_pairs,
            first_r,
        }
    }

    /// Drone `i`'s rows at predicted sample `j`: velocity and acceleration bounds, the reach
    /// box, its polygons at the sample and inside the interval, and at `j = 1` the braking
    /// room.
    pub(super) fn drone_sample_rows(
        &self,
        rows: &mut Build<'_>,
        drone_hs: &[Vec<Halfspace>],
        s: &Samples,
        j: usize,
        i: usize,
    ) {
        let cfg = &self.cfg;
        let n = rows.lay.n;
        let m = rows.m;
        let (kp, kv) = (cfg.model.k_pos, cfg.model.k_vel);
        let (lay, x0) = (&rows.lay, rows.x0);
        let (ineq, caps) = (&mut *rows.ineq, &mut *rows.caps);
        let (inner, pred_hs, pred_rows, first_r) = (&s.inner, &s.pred_hs, &s.pred_rows, s.first_r);
        let t = j as f64 * cfg.ts;
        let box_r = reach_box(cfg, t);
        let p0 = x0[i].p;
        // Velocity bounds (3.48); at j = N the terminal rest fixes them.
        if j < n {
            for c in 2..4 {
                ineq.push(&[(lay.x(j, i, c), 1.0)], cfg.v_max - m);
                ineq.push(&[(lay.x(j, i, c), -1.0)], cfg.v_max - m);
            }
            // Acceleration at the start of interval j (3.47).
            for c in 0..2 {
                let coeffs = [
                    (lay.u(j, i, c), kv * kp),
                    (lay.x(j, i, c), -kv * kp),
                    (lay.x(j, i, c + 2), -kv),
                ];
                ineq.push(&coeffs, cfg.a_max - m);
                let neg: Vec<(usize, f64)> = coeffs.iter().map(|&(k, v)| (k, -v)).collect();
                ineq.push(&neg, cfg.a_max - m);
            }
        }
        // Reach box (makes pruning exact).
        for c in 0..2 {
            ineq.push(&[(lay.x(j, i, c), 1.0)], p0[c] + box_r);
            ineq.push(&[(lay.x(j, i, c), -1.0)], -(p0[c] - box_r));
        }
        // Polygons (visibility rule), pruned to the edges the box can reach, at the
        // sample and at instants inside the interval that starts there.
        let first = ineq.len();
        for (h, pm, inset) in &pred_hs[i] {
            ineq.push(
                &[(lay.x(j, i, 0), h.n.x), (lay.x(j, i, 1), h.n.y)],
                self.inset_bound(h, *pm, *inset, p0, j),
            );
        }
        while ineq.len() < first + pred_rows[i] {
            ineq.push(&[(lay.x(j, i, 0), 0.0), (lay.x(j, i, 1), 0.0)], 1.0);
        }
        let next_r = reach_box(cfg, t + cfg.ts);
        if !inner.is_empty() {
            for h in &drone_hs[i] {
                let room = (h.b - h.n.dot(&p0)).max(0.0);
                let pm = m + cfg.predicted_margin.min(0.5 * room);
                let l1 = h.n.x.abs() + h.n.y.abs();
                // Inner instants of every predicted interval: a plan constrained only at
                // the samples could commit to a speed towards an edge that no input can
                // stop within the edge once the interval becomes the applied one.
                if j == n || h.n.dot(&p0) + next_r * l1 <= h.b - pm {
                    continue;
                }
                for &sidx in inner {
                    let (fs, gs) = &self.sub[sidx];
                    ineq.push(
                        &[
                            (lay.x(j, i, 0), h.n.x * fs[(0, 0)]),
                            (lay.x(j, i, 2), h.n.x * fs[(0, 2)]),
                            (lay.x(j, i, 1), h.n.y * fs[(1, 1)]),
                            (lay.x(j, i, 3), h.n.y * fs[(1, 3)]),
                            (lay.u(j, i, 0), h.n.x * gs[(0, 0)]),
                            (lay.u(j, i, 1), h.n.y * gs[(1, 1)]),
                        ],
                        h.b - pm,
                    );
                }
            }
        }
        // The end of the applied interval, where the tail would start: the drone can
        // still brake within each edge near it, `n . p + c sum_c (n_c v_c)+ <= b - m`
        // with `c` = [`Mpc::brake`] (each axis brakes on its own and overshoots by at
        // most `c |v_c|`; the positive parts are one row per sign pattern). A plan
        // constrained only at the samples could end the tick heading out of an edge
        // faster than any reference can stop (sweep-s13-d16-0000: 1.5 mm inside at
        // 0.13 m/s; the last feasible set was infeasible the next tick, and so was
        // every branch of the filter). Never asked beyond what the drone needs now.
        if j == 1 && n > 1 {
            let first = ineq.len();
            let c = self.brake;
            let v0 = x0[i].v;
            for h in &drone_hs[i] {
                let l1 = h.n.x.abs() + h.n.y.abs();
                if h.n.dot(&p0) + (first_r + c * cfg.v_max) * l1 <= h.b - m {
                    continue;
                }
                let need_now =
                    h.n.dot(&p0) + c * ((h.n.x * v0.x).max(0.0) + (h.n.y * v0.y).max(0.0));
                let bound = (h.b - m).max(need_now);
                for (wx, wy) in [(1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                    ineq.push(
                        &[
                            (lay.x(j, i, 0), h.n.x),
                            (lay.x(j, i, 1), h.n.y),
                            (lay.x(j, i, 2), wx * c * h.n.x),
                            (lay.x(j, i, 3), wy * c * h.n.y),
                        ],
                        bound,
                    );
                }
            }
            let rows = reserve_rows(&mut caps[i][2], ineq.len() - first);
            while ineq.len() < first + rows {
                ineq.push(
                    &[
                        (lay.x(j, i, 0), 0.0),
                        (lay.x(j, i, 1), 0.0),
                        (lay.x(j, i, 2), 0.0),
                        (lay.x(j, i, 3), 0.0),
                    ],
                    1.0,
                );
            }
        }
    }

    /// The distance rows of predicted sample `j`: drone Nd from the GS, consecutive drones
    /// (3.32h), every other drone from the GS, every other near pair; linearised.
    pub(super) fn distance_rows(
        &self,
        rows: &mut Build<'_>,
        lin: &[Vec<Vec2>],
        s: &Samples,
        j: usize,
    ) {
        let cfg = &self.cfg;
        let nd = rows.lay.nd;
        let m = rows.m;
        let capture = rows.capture;
        let (lay, x0) = (&rows.lay, rows.x0);
        let (eq, ineq, min_rows) = (&*rows.eq, &mut *rows.ineq, &mut *rows.min_rows);
        let (gs_pairs, near_pairs) = (&s.gs_pairs, &s.near_pairs);
        let box_r = reach_box(cfg, j as f64 * cfg.ts);
        // Drone Nd keeps d_min from the GS as from a drone (beyond the thesis: a drone
        // parked on the GS would sit on its winch), linearised the same way.
        {
            let i = nd - 1;
            let dir = lin_direction(lin[j][i] - cfg.ground_station, x0[i].p - cfg.ground_station);
            if capture {
                min_rows.push(MinDistanceRow {
                    row: eq.len() + ineq.len(),
                    a: [lay.x(j, i, 0), lay.x(j, i, 1)],
                    b: None,
                    point: [cfg.ground_station.x, cfg.ground_station.y],
                    distance: cfg.d_min + m,
                });
            }
            let dmin = self.d_min_at(j, (x0[i].p - cfg.ground_station).norm());
            ineq.push(
                &[(lay.x(j, i, 0), -dir.x), (lay.x(j, i, 1), -dir.y)],
                -(dmin + m) - dir.dot(&cfg.ground_station),
            );
        }
        // Minimum distance between consecutive drones (3.32h), linearised.
        for i in 0..nd.saturating_sub(1) {
            let dir = lin_direction(lin[j][i] - lin[j][i + 1], x0[i].p - x0[i + 1].p);
            if capture {
                min_rows.push(MinDistanceRow {
                    row: eq.len() + ineq.len(),
                    a: [lay.x(j, i, 0), lay.x(j, i, 1)],
                    b: Some([lay.x(j, i + 1, 0), lay.x(j, i + 1, 1)]),
                    point: [0.0; 2],
                    distance: cfg.d_min + m,
                });
            }
            // dir . (p_i - p_{i+1}) >= d_min (+ the robust margin).
            let dmin = self.d_min_at(j, (x0[i].p - x0[i + 1].p).norm());
            ineq.push(
                &[
                    (lay.x(j, i, 0), -dir.x),
                    (lay.x(j, i, 1), -dir.y),
                    (lay.x(j, i + 1, 0), dir.x),
                    (lay.x(j, i + 1, 1), dir.y),
                ],
                -(dmin + m),
            );
        }
        // Every other pair of drones (beyond the thesis, which constrains consecutive
        // drones only: two drones of a folded chain must not meet either), linearised the
        // same way. A pair that the reach boxes cannot bring within d_min by sample j keeps
        // a zero row there (the pattern stays the same); pairs they cannot bring together
        // within the horizon have no rows.
        // Every drone but Nd keeps `gs_keep_out` from the GS (never asked to be farther
        // than it is now plus the phase-in rate per sample), where the reach box can bring
        // it that near by sample j.
        for &(i, d_now) in gs_pairs {
            let keep = cfg.gs_keep_out.min(d_now + j as f64 * self.phase_rate());
            if d_now >= keep + m + SQRT_2 * box_r {
                ineq.push(&[(lay.x(j, i, 0), 0.0), (lay.x(j, i, 1), 0.0)], 1.0);
                continue;
            }
            let gs = cfg.ground_station;
            let dir = lin_direction(lin[j][i] - gs, x0[i].p - gs);
            ineq.push(
                &[(lay.x(j, i, 0), -dir.x), (lay.x(j, i, 1), -dir.y)],
                -(keep + m) - dir.dot(&gs),
            );
        }
        for &pair in near_pairs {
            let (i, k, _) = pair;
            let Some((dir, bound)) = self.far_row(lin, x0, m, j, pair) else {
                let zero = [
                    (lay.x(j, i, 0), 0.0),
                    (lay.x(j, i, 1), 0.0),
                    (lay.x(j, k, 0), 0.0),
                    (lay.x(j, k, 1), 0.0),
                ];
                ineq.push(&zero, 1.0);
                continue;
            };
            if capture {
                min_rows.push(MinDistanceRow {
                    row: eq.len() + ineq.len(),
                    a: [lay.x(j, i, 0), lay.x(j, i, 1)],
                    b: Some([lay.x(j, k, 0), lay.x(j, k, 1)]),
                    point: [0.0; 2],
                    distance: cfg.d_min + m,
                });
            }
            ineq.push(
                &[
                    (lay.x(j, i, 0), -dir.x),
                    (lay.x(j, i, 1), -dir.y),
                    (lay.x(j, k, 0), dir.x),
                    (lay.x(j, k, 1), dir.y),
                ],
                -bound,
            );
        }
    }

    /// The pairs of drones that are not neighbours the reach boxes of the last sample can bring
    /// together (`(i, k, now)`): the candidates for distance rows.
    pub(super) fn near_pairs(&self, x0: &[DroneState]) -> Vec<(usize, usize, f64)> {
        let last_box = reach_box(&self.cfg, self.cfg.horizon as f64 * self.cfg.ts);
        self.other_pairs(x0, 2.0 * SQRT_2 * last_box)
    }

    /// The linearised distance row of the far pair `(i, k, now)` at sample `j`: `dir . (p_i -
    /// p_k) >= bound`; `None` where the reach boxes cannot bring the pair within `d_min` by
    /// sample `j` (a zero row keeps the pattern there).
    pub(super) fn far_row(
        &self,
        lin: &[Vec<Vec2>],
        x0: &[DroneState],
        m: f64,
        j: usize,
        (i, k, d_now): (usize, usize, f64),
    ) -> Option<(Vec2, f64)> {
        let dmin = self.d_min_at(j, d_now);
        let box_r = reach_box(&self.cfg, j as f64 * self.cfg.ts);
        if d_now >= dmin + m + 2.0 * SQRT_2 * box_r {
            return None;
        }
        let dir = lin_direction(lin[j][i] - lin[j][k], x0[i].p - x0[k].p);
        Some((dir, dmin + m))
    }

    /// The tether cones of predicted sample `j`.
    pub(super) fn tether_sample_rows(&self, rows: &mut Build<'_>, j: usize) {
        let cfg = &self.cfg;
        let nd = rows.lay.nd;
        let m = rows.m;
        let (lay, x0) = (&rows.lay, rows.x0);
        let (soc, soc_dims) = (&mut *rows.soc, &mut *rows.soc_dims);
        // Tether length (beyond the thesis), with braking room at the predicted samples:
        // both ends may leave their chord by the predicted margin between samples, so a
        // tether keeps twice that below its limit (never more than half the room it has now),
        // and the next tick's exactly constrained interval, or the tail of this plan, stays
        // below.
        for i in 0..nd {
            let other = if i + 1 < nd {
                x0[i + 1].p
            } else {
                cfg.ground_station
            };
            let now = (x0[i].p - other).norm();
            let limit = self.tether_limit_at(j, now);
            let room = (limit - now).max(0.0);
            let keep = (2.0 * cfg.predicted_margin).min(0.5 * room);
            soc.push(&[], limit - m - keep);
            for c in 0..2 {
                if i + 1 < nd {
                    soc.push(&[(lay.x(j, i, c), -1.0), (lay.x(j, i + 1, c), 1.0)], 0.0);
                } else {
                    soc.push(&[(lay.x(j, i, c), -1.0)], -cfg.ground_station[c]);
                }
            }
            soc_dims.push(3);
        }
    }

    /// The condensed program (inputs only, the dynamics built into every row): its size, `P`,
    /// `q`, and the equality, inequality and cone rows.
    pub(super) fn condense(
        &self,
        lay: &Layout,
        x0: &[DroneState],
        p_tri: &Triplets,
        q: &[f64],
        ineq: &Rows,
        soc: &Rows,
    ) -> (usize, CscMatrix<f64>, Vec<f64>, (Rows, Rows, Rows)) {
        let (nd, n) = (lay.nd, lay.n);
        let f = &self.tick_f;
        let g = &self.tick_g;
        let mut free = Vec::with_capacity(n + 1);
        let mut fpow = nalgebra::Matrix4::<f64>::identity();
        for _ in 0..=n {
            free.push(x0.iter().map(|s| fpow * s.to_vector()).collect());
            fpow = f * fpow;
        }
        let mut fg = Vec::with_capacity(n);
        let mut m = *g;
        for _ in 0..n {
            fg.push(m);
            m = f * m;
        }
        let cond = Condenser { lay, free, fg };
        let nu = lay.inputs();
        // Cost: every state entry of P is diagonal (the tracking terms).
        let mut dense = nalgebra::DMatrix::<f64>::zeros(nu, nu);
        let mut qu = vec![0.0; nu];
        let mut buf = Vec::new();
        for ((&r, &c), &v) in p_tri.0.iter().zip(&p_tri.1).zip(&p_tri.2) {
            if r < nu && c < nu {
                dense[(r, c)] += v;
                if r != c {
                    dense[(c, r)] += v;
                }
            } else {
                // 0.5 v x^2 with x = k + a.u: 0.5 v (a.u)^2 + v k a.u.
                let k = -cond.lower(&[(r, 1.0)], 0.0, &mut buf);
                for &(a_idx, a) in &buf {
                    qu[a_idx] += v * k * a;
                    for &(b_idx, bb) in &buf {
                        dense[(a_idx, b_idx)] += v * a * bb;
                    }
                }
            }
        }
        for (k, &qk) in q.iter().enumerate() {
            if qk == 0.0 {
                continue;
            }
            if k < nu {
                qu[k] += qk;
            } else {
                cond.lower(&[(k, 1.0)], 0.0, &mut buf);
                for &(a_idx, a) in &buf {
                    qu[a_idx] += qk * a;
                }
            }
        }
        let (mut ti, mut tj, mut tv) = (Vec::new(), Vec::new(), Vec::new());
        for c in 0..nu {
            for r in 0..=c {
                if dense[(r, c)] != 0.0 {
                    ti.push(r);
                    tj.push(c);
                    tv.push(dense[(r, c)]);
                }
            }
        }
        // Only the terminal rest remains as equalities.
        let mut eq_c = Rows::default();
        for i in 0..nd {
            for c in 2..4 {
                let rhs = cond.lower(&[(lay.x(n, i, c), 1.0)], 0.0, &mut buf);
                eq_c.push(&buf, rhs);
            }
        }
        let ineq_c = cond.lower_rows(ineq);
        let soc_c = cond.lower_rows(soc);
        (
            nu,
            CscMatrix::new_from_triplets(nu, nu, ti, tj, tv),
            qu,
            (eq_c, ineq_c, soc_c),
        )
    }

    /// The plan of the solution `z`: the inputs and the predicted states.
    pub(super) fn decode(&self, lay: &Layout, x0: &[DroneState], z: &[f64]) -> Prediction {
        let cfg = &self.cfg;
        let (nd, n) = (lay.nd, lay.n);
        let f = &self.tick_f;
        let g = &self.tick_g;
        let inputs: Vec<Vec<[f64; 2]>> = (0..n)
            .map(|j| {
                (0..nd)
                    .map(|i| [z[lay.u(j, i, 0)], z[lay.u(j, i, 1)]])
                    .collect()
            })
            .collect();
        let mut states = vec![x0.iter().map(|s| [s.p.x, s.p.y, s.v.x, s.v.y]).collect()];
        if cfg.condensed {
            let mut x: Vec<nalgebra::Vector4<f64>> = x0.iter().map(|s| s.to_vector()).collect();
            for u in &inputs {
                for (xi, ui) in x.iter_mut().zip(u) {
                    *xi = f * *xi + g * nalgebra::Vector2::new(ui[0], ui[1]);
                }
                states.push(x.iter().map(|v| [v[0], v[1], v[2], v[3]]).collect());
            }
        } else {
            for j in 1..=n {
                states.push(
                    (0..nd)
                        .map(|i| {
                            [
                                z[lay.x(j, i, 0)],
                                z[lay.x(j, i, 1)],
                                z[lay.x(j, i, 2)],
                                z[lay.x(j, i, 3)],
                            ]
                        })
                        .collect(),
                );
            }
        }
        Prediction { inputs, states }
    }
}
