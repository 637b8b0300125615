//! One solve of the tick's program with Clarabel: the program built into the reused
//! workspace, its pattern compared with the last one (values updated in place, setup
//! skipped), solved, and its status mapped to a plan.

use super::*;

/// Clarabel's settings for the MPC's conic program (also what the peer comparison hands it):
/// tolerances 1e-6, no equilibration, no iterative refinement, no presolve (it only drops rows
/// with infinite bounds, there are none, and a presolved solver refuses data updates).
pub fn solver_settings() -> Result<DefaultSettings<f64>, String> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(100)
        .tol_gap_abs(1e-6)
        .tol_gap_rel(1e-6)
        .tol_feas(1e-6)
        .equilibrate_enable(false)
        .iterative_refinement_enable(false)
        .presolve_enable(false)
        .build()
        .map_err(|e| format!("{e:?}"))
}

/// The cached solver with the values of this program copied in when its sparsity pattern is
/// the cached one's (Clarabel's setup skipped), else a fresh solver set up for it (counted in
/// `counters.setups`).
fn ready_solver<'c>(
    cached: &'c mut Option<Cached>,
    counters: &mut SolverCounters,
    p_mat: CscMatrix<f64>,
    q: &Vec<f64>,
    a: &Csc,
    b: &Vec<f64>,
    cones: &[SupportedConeT<f64>],
) -> Result<&'c mut DefaultSolver<f64>, SolveStatus> {
    let same_pattern = cached.as_ref().is_some_and(|c| {
        c.a_colptr == a.colptr
            && c.a_rowval == a.rowval
            && c.cones == cones
            && c.p.colptr == p_mat.colptr
            && c.p.rowval == p_mat.rowval
    });
    let mut updated = false;
    if same_pattern && let Some(c) = cached.as_mut() {
        let mut ok = true;
        if c.p.nzval != p_mat.nzval {
            ok = c.solver.update_P(&p_mat.nzval).is_ok();
            c.p.nzval.clone_from(&p_mat.nzval);
        }
        updated = ok
            && c.solver.update_q(q).is_ok()
            && c.solver.update_A(&a.nzval).is_ok()
            && c.solver.update_b(b).is_ok();
    }
    if !updated {
        *cached = None;
        let settings = solver_settings().map_err(|_| SolveStatus::InvalidSettings)?;
        let a_mat = a.to_clarabel();
        let solver = DefaultSolver::new(&p_mat, q, &a_mat, b, cones, settings)
            .map_err(|e| SolveStatus::SetupFailed(e.to_string()))?;
        *cached = Some(Cached {
            solver,
            p: p_mat,
            a_colptr: a.colptr.clone(),
            a_rowval: a.rowval.clone(),
            cones: cones.to_vec(),
        });
        counters.setups += 1;
    }
    match cached.as_mut() {
        Some(c) => Ok(&mut c.solver),
        None => Err(SolveStatus::SetupFailed("no solver".into())),
    }
}

impl Mpc {
    /// Builds and solves the conic program with safe set `polys`. `None` when not solved.
    pub(super) fn solve(
        &mut self,
        input: &MpcInput<'_>,
        polys: &[ConvexPolygon],
        lin: &[Vec<Vec2>],
    ) -> (Option<Prediction>, SolveStatus) {
        let mut ws = std::mem::take(&mut self.ws);
        let cands = self.near_pairs(input.states);
        let out = if cands.len() >= self.cfg.lazy_far_pairs_from {
            self.solve_lazy(&mut ws, input, polys, lin, &cands)
        } else {
            self.solve_in(&mut ws, input, polys, lin, &cands)
        };
        self.ws = ws;
        out
    }

    /// [`Mpc::solve`] by constraint generation on the far pairs `cands`
    /// ([`MpcConfig::lazy_far_pairs_from`]). The first program has the rows of the near pairs
    /// that were within [`MpcConfig::far_seed_slack`] of a row at the last solve; every pair
    /// with a row its solution breaks (by any amount) is added and the program solved again,
    /// until the solution meets every row of every near pair. That solution is optimal for a
    /// relaxation of the whole program (fewer rows) and feasible for the whole program, so it
    /// is the whole program's optimum (unique: the objective is strictly convex). A relaxation
    /// that does not solve hands the decision to the whole program (every pair), so
    /// infeasibility and solver failures are the whole program's. At most one program more
    /// than there are near pairs.
    fn solve_lazy(
        &mut self,
        ws: &mut Workspace,
        input: &MpcInput<'_>,
        polys: &[ConvexPolygon],
        lin: &[Vec<Vec2>],
        cands: &[(usize, usize, f64)],
    ) -> (Option<Prediction>, SolveStatus) {
        let x0 = input.states;
        let seed_slack = self.cfg.far_seed_slack();
        let mut keep: Vec<(usize, usize)> = cands
            .iter()
            .map(|&(i, k, _)| (i, k))
            .filter(|p| self.far_seed.binary_search(p).is_ok())
            .collect();
        loop {
            let whole = keep.len() == cands.len();
            let kept: Vec<(usize, usize, f64)> = cands
                .iter()
                .filter(|&&(i, k, _)| keep.contains(&(i, k)))
                .copied()
                .collect();
            let (plan, status) = self.solve_in(ws, input, polys, lin, &kept);
            let Some(plan) = plan else {
                if whole {
                    return (None, status);
                }
                keep = cands.iter().map(|&(i, k, _)| (i, k)).collect();
                continue;
            };
            let slack: Vec<f64> = cands
                .iter()
                .map(|&c| self.far_slack(lin, x0, &plan, c))
                .collect();
            let broken: Vec<(usize, usize)> = cands
                .iter()
                .zip(&slack)
                .filter(|&(&(i, k, _), &s)| s < 0.0 && !keep.contains(&(i, k)))
                .map(|(&(i, k, _), _)| (i, k))
                .collect();
            if broken.is_empty() {
                self.far_seed = cands
                    .iter()
                    .zip(&slack)
                    .filter(|&(_, &s)| s < seed_slack)
                    .map(|(&(i, k, _), _)| (i, k))
                    .collect();
                self.far_seed.sort_unstable();
                return (Some(plan), status);
            }
            keep.extend(broken);
        }
    }

    /// The least slack, m, of the far pair `c`'s distance rows at `plan`'s samples (infinite
    /// when it has none).
    fn far_slack(
        &self,
        lin: &[Vec<Vec2>],
        x0: &[DroneState],
        plan: &Prediction,
        c: (usize, usize, f64),
    ) -> f64 {
        let (i, k, _) = c;
        (1..=self.cfg.horizon)
            .filter_map(|j| {
                let (dir, bound) = self.far_row(lin, x0, self.cfg.margin, j, c)?;
                Some(dir.dot(&(plan.position(j, i) - plan.position(j, k))) - bound)
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Every row of the program into `rows`: the dynamics, the applied interval, and at each
    /// predicted sample `j = 1..N` each drone's rows, the distances and the tethers.
    fn all_rows(&self, rows: &mut Build<'_>, polys: &[ConvexPolygon], lin: &[Vec<Vec2>]) {
        let (nd, n) = (self.cfg.nd, self.cfg.horizon);
        self.dynamics_rows(rows);
        // Each drone's constraint set: the non-redundant edges of the polygons of its tethers.
        let drone_hs: Vec<Vec<Halfspace>> =
            (0..nd).map(|i| drone_halfspaces(polys, i, nd)).collect();
        self.applied_rows(rows, &drone_hs);
        // Predicted samples j = 1..N.
        let samples = self.samples(rows, polys, &drone_hs);
        for j in 1..=n {
            for i in 0..nd {
                self.drone_sample_rows(rows, &drone_hs, &samples, j, i);
            }
            self.distance_rows(rows, lin, &samples, j);
            self.tether_sample_rows(rows, j);
        }
    }

    /// [`Mpc::solve`] with the reusable buffers and solver of `ws`.
    pub(super) fn solve_in(
        &self,
        ws: &mut Workspace,
        input: &MpcInput<'_>,
        polys: &[ConvexPolygon],
        lin: &[Vec<Vec2>],
        pairs: &[(usize, usize, f64)],
    ) -> (Option<Prediction>, SolveStatus) {
        let cfg = &self.cfg;
        let nd = cfg.nd;
        let n = cfg.horizon;
        let lay = Layout { nd, n };
        let nz = lay.len();
        let m = cfg.margin;
        let x0 = input.states;
        let u_prev: Vec<Vec2> = match &self.last_u {
            Some(u) if u.len() == nd => u.clone(),
            _ => x0.iter().map(|s| s.p).collect(),
        };

        let (p_tri, q) = self.cost_terms(&lay, input, &u_prev);

        let Workspace {
            eq,
            ineq,
            soc,
            soc_dims,
            caps,
            a,
            b,
            cones,
            cached,
            counters,
            capture,
            captured,
            min_rows,
            ipm,
            own_off,
        } = ws;
        let capture = *capture && !cfg.condensed;
        min_rows.clear();
        eq.clear();
        ineq.clear();
        soc.clear();
        soc_dims.clear();
        caps.resize(nd, [Reservation::default(); 3]);

        let mut rows = Build {
            lay: Layout { nd, n },
            x0,
            m,
            capture,
            pairs,
            eq,
            ineq,
            soc,
            soc_dims,
            caps,
            min_rows,
        };
        self.all_rows(&mut rows, polys, lin);
        let Build {
            eq,
            ineq,
            soc,
            soc_dims,
            min_rows,
            ..
        } = rows;

        // The condensed program: inputs only; the dynamics are built into every row.
        let condensed_rows: (Rows, Rows, Rows);
        let (nz, p_mat, q, eq, ineq, soc): (usize, CscMatrix<f64>, Vec<f64>, &Rows, &Rows, &Rows) =
            if cfg.condensed {
                let (nu, p_mat, qu, c) = self.condense(&lay, x0, &p_tri, &q, ineq, soc);
                condensed_rows = c;
                (
                    nu,
                    p_mat,
                    qu,
                    &condensed_rows.0,
                    &condensed_rows.1,
                    &condensed_rows.2,
                )
            } else {
                let (pi, pj, pv) = p_tri;
                (
                    nz,
                    CscMatrix::new_from_triplets(nz, nz, pi, pj, pv),
                    q,
                    &*eq,
                    &*ineq,
                    &*soc,
                )
            };

        // Assemble A and b.
        a.fill(&[eq, ineq, soc], nz, b);
        cones.clear();
        cones.push(SupportedConeT::ZeroConeT(eq.len()));
        cones.push(SupportedConeT::NonnegativeConeT(ineq.len()));
        cones.extend(
            soc_dims
                .iter()
                .map(|&d| SupportedConeT::SecondOrderConeT(d)),
        );
        counters.solves += 1;
        let mut program = capture.then(|| ConicProgram {
            n: nz,
            m: a.m,
            p: triplets(&p_mat),
            q: q.clone(),
            a: triplets(&a.to_clarabel()),
            b: b.clone(),
            zero: eq.len(),
            nonneg: ineq.len(),
            soc: soc_dims.clone(),
            min_distance: std::mem::take(min_rows),
            layout: ProgramLayout { nd, horizon: n },
            objective: f64::NAN,
            ..ConicProgram::default()
        });

        if nd >= cfg.own_solver_from
            && !cfg.condensed
            && !*own_off
            && soc_dims.iter().all(|&d| d == 3)
        {
            let a_mat = CscMatrix::new(
                a.m,
                a.n,
                a.colptr.clone(),
                a.rowval.clone(),
                a.nzval.clone(),
            );
            let own = super::ipm::Program {
                p: &p_mat,
                q: &q,
                a: &a_mat,
                b,
                zero: eq.len(),
                nonneg: ineq.len(),
                socs: soc_dims.len(),
            }
            .solve(ipm);
            if let Some(sol) = own.filter(|s| s.x.iter().all(|v| v.is_finite())) {
                counters.iterations += u64::from(sol.iterations);
                if let Some(mut p) = program.take() {
                    p.status = "Solved (own interior-point method)".into();
                    p.objective = objective(&p_mat, &q, &sol.x);
                    p.solution.clone_from(&sol.x);
                    captured.push(p);
                }
                let status = SolveStatus::Solver(SolverStatus::Solved);
                return (Some(self.decode(&lay, x0, &sol.x)), status);
            }
            // Not solved: Clarabel decides (and its counters count the solve once).
            *own_off = true;
        }
        let solver = match ready_solver(cached, counters, p_mat, &q, a, b, cones) {
            Ok(s) => s,
            Err(status) => return (None, status),
        };
        solver.solve();
        counters.iterations += u64::from(solver.solution.iterations);
        let status = solver.solution.status;
        if let Some(mut p) = program.take() {
            p.status = format!("{status:?}");
            p.objective = solver.solution.obj_val;
            p.solution.clone_from(&solver.solution.x);
            captured.push(p);
        }
        if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            // A solver that failed is not reused: the next program gets a fresh setup.
            *cached = None;
            return (None, SolveStatus::Solver(status));
        }
        let z = &solver.solution.x;
        if z.iter().any(|v| !v.is_finite()) {
            return (None, SolveStatus::NonFinite);
        }
        (Some(self.decode(&lay, x0, z)), SolveStatus::Solver(status))
    }
}

/// `0.5 z'Pz + q'z` with `P` its upper triangle.
fn objective(p: &CscMatrix<f64>, q: &[f64], z: &[f64]) -> f64 {
    let mut quad = 0.0;
    for c in 0..p.n {
        for k in p.colptr[c]..p.colptr[c + 1] {
            let r = p.rowval[k];
            let v = p.nzval[k] * z[r] * z[c];
            quad += if r == c { 0.5 * v } else { v };
        }
    }
    quad + q.iter().zip(z).map(|(a, b)| a * b).sum::<f64>()
}
