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
        let out = self.solve_in(&mut ws, input, polys, lin);
        self.ws = ws;
        out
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
