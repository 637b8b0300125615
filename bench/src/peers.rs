//! Problem data for the kernel benches and the peer comparison (`peers/run.sh`): a mid-mission
//! MPC tick replayed from a real in-process flight, the offline-planner problem of a
//! scenario's first target, and their export as JSON.
//!
//! Every number here comes from running the stack; nothing is typed in.

use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;
use stem_core::Vec2;
use stem_core::geometry::{ConvexPolygon, Ellipse};
use stem_core::model::DroneState;
use stem_core::mpc::{ConicProgram, Mpc, MpcInput, MpcOutcome};
use stem_core::planner::{PlannerConfig, SolveRequest, configuration_cost, plan, starts_for};
use stem_core::scenario::Scenario;
use stem_core::sim::{NoClock, Stack};

/// Path of a scenario of `launch/scenarios/` by name (`thesis-known`), from this crate.
pub fn scenario_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../launch/scenarios")
        .join(format!("{name}.toml"))
}

/// Loads a scenario of `launch/scenarios/` by name.
pub fn load_scenario(name: &str) -> Result<Scenario, String> {
    Scenario::load(&scenario_path(name)).map_err(|e| e.to_string())
}

/// The inputs of the MPC at one tick.
#[derive(Clone, Debug)]
pub struct TickInput {
    /// Tick k.
    pub tick: u64,
    /// Measured states.
    pub states: Vec<DroneState>,
    /// Goals x_g.
    pub goals: Vec<Vec2>,
    /// The safe set S(k).
    pub polygons: Vec<ConvexPolygon>,
}

impl TickInput {
    /// The MPC's inputs of the tick `r` recorded, whose measured states were `states`.
    pub fn of(states: Vec<DroneState>, r: &stem_core::sim::TickRecord) -> Self {
        let v = |a: &[f64; 2]| Vec2::new(a[0], a[1]);
        Self {
            tick: r.tick,
            states,
            goals: r.goals.iter().map(v).collect(),
            polygons: r
                .polytopes
                .iter()
                .map(|p| ConvexPolygon::from_ccw(p.iter().map(v).collect()))
                .collect(),
        }
    }

    /// As the MPC takes it.
    pub fn input(&self) -> MpcInput<'_> {
        MpcInput {
            states: &self.states,
            goals: &self.goals,
            polygons: &self.polygons,
            // The benchmark's cases are path-following ticks rebuilt from the record, which
            // carries no insets: the program solved is the one of a pair at full clearance.
            insets: &[],
        }
    }
}

/// A mid-mission MPC tick: the MPC as it was before tick `k - 1`, and the inputs of ticks
/// `k - 1` and `k`. Stepping a clone of `mpc` with `prev` and then `at` is tick `k` as the
/// stack solves it (with the solver of tick `k - 1` reused when the sparsity pattern allows).
#[derive(Clone, Debug)]
pub struct MpcCase {
    /// Scenario name.
    pub scenario: String,
    /// The MPC before tick `k - 1`.
    pub mpc: Mpc,
    /// Inputs of tick `k - 1`.
    pub prev: TickInput,
    /// Inputs of tick `k`.
    pub at: TickInput,
}

impl MpcCase {
    /// The MPC ready for tick `k`: a clone of [`MpcCase::mpc`] that has solved tick `k - 1`.
    pub fn ready(&self) -> Mpc {
        let mut m = self.mpc.clone();
        m.step(&self.prev.input());
        m
    }
}

/// Flies `scenario` in process and returns the first tick at or after `min_tick` in the
/// path-following phase (`path_follow`, the first target) solved by the FHOCP with S(k) at
/// that tick and the one before. The polygons are rebuilt from the tick record's vertices.
pub fn mpc_case(scenario: &Scenario, min_tick: u64) -> Option<MpcCase> {
    let mut stack = Stack::new(scenario);
    let mut last: Option<(Mpc, TickInput, bool)> = None;
    while stack.finished().is_none() {
        let before = stack.thesis_mpc()?.clone();
        let states = stack.states().to_vec();
        let r = stack.tick(&NoClock, &mut |_, _| {});
        let input = TickInput::of(states, &r);
        let ok = r.mpc == MpcOutcome::Solved && r.phase == stem_core::supervisor::Phase::PathFollow;
        if let Some((mpc, prev, prev_ok)) = last.take()
            && ok
            && prev_ok
            && r.tick >= min_tick
        {
            return Some(MpcCase {
                scenario: scenario.name.clone(),
                mpc,
                prev,
                at: input,
            });
        }
        last = Some((before, input, ok));
    }
    None
}

/// The planner problem of a scenario's first target from its initial chain.
pub fn planner_case(scenario: &Scenario) -> Option<(PlannerConfig, SolveRequest)> {
    let cfg = PlannerConfig::from_scenario(scenario);
    let target = *scenario.targets.first()?;
    let req = SolveRequest {
        current: scenario.initial.clone(),
        target,
        free: scenario.nd(),
    };
    Some((cfg, req))
}

/// Median wall time of `f`, microseconds: `reps` runs after one untimed run.
pub fn median_us(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let t: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    stem_core::sim::Percentiles::rank(&t, 0.5)
}

/// An ellipse as JSON.
#[derive(Clone, Debug, Serialize)]
pub struct EllipseData {
    /// Centre `[x, y]`.
    pub center: [f64; 2],
    /// Semi-axes `[a, b]` (a along the rotated x axis).
    pub semi_axes: [f64; 2],
    /// Rotation, rad, counter-clockwise.
    pub angle: f64,
}

impl From<&Ellipse> for EllipseData {
    fn from(e: &Ellipse) -> Self {
        let (a, b) = e.semi_axes();
        Self {
            center: [e.center().x, e.center().y],
            semi_axes: [a, b],
            angle: e.angle(),
        }
    }
}

/// Our answer to the planner problem, timed.
#[derive(Clone, Debug, Serialize)]
pub struct PlannerOurs {
    /// Status.
    pub status: String,
    /// Configuration, leader first.
    pub configuration: Vec<[f64; 2]>,
    /// Cost (3.6).
    pub cost: f64,
    /// Median wall time of one `plan` call (every start), microseconds.
    pub time_us: f64,
    /// Starts solved.
    pub starts_tried: usize,
}

/// The offline-planner NLP (3.3-3.13) as data: minimise
/// `alpha |x_1 - target|^2 + beta sum_i |x_i - x_{i+1}|^2` (`x_{Nd+1}` the GS) over the `Nd`
/// positions, subject to `tether_min <= |x_i - x_{i+1}| <= tether_max`, every drone at least
/// `delta` and every tether segment at least `sigma` from every ellipse (Euclidean distances).
#[derive(Clone, Debug, Serialize)]
pub struct PlannerExport {
    /// Scenario.
    pub scenario: String,
    /// Ground station.
    pub ground_station: [f64; 2],
    /// Known ellipses.
    pub obstacles: Vec<EllipseData>,
    /// Weights of (3.6).
    pub alpha: f64,
    /// Weights of (3.6).
    pub beta: f64,
    /// Tether bounds, m.
    pub tether_min: f64,
    /// Tether bounds, m.
    pub tether_max: f64,
    /// Drone clearance, m.
    pub delta: f64,
    /// Tether clearance, m.
    pub sigma: f64,
    /// Leader target.
    pub target: [f64; 2],
    /// Initial chain, leader first.
    pub current: Vec<[f64; 2]>,
    /// Our initial guesses (the primary starts), each leader first.
    pub starts: Vec<Vec<[f64; 2]>>,
    /// Our answer.
    pub ours: PlannerOurs,
}

fn xy(v: &Vec2) -> [f64; 2] {
    [v.x, v.y]
}

/// Builds the planner export, timing our planner (`reps` runs).
pub fn planner_export(scenario: &Scenario, reps: usize) -> Option<PlannerExport> {
    let (cfg, req) = planner_case(scenario)?;
    let result = plan(&cfg, &req);
    let time_us = median_us(reps, || {
        std::hint::black_box(plan(&cfg, &req));
    });
    Some(PlannerExport {
        scenario: scenario.name.clone(),
        ground_station: xy(&cfg.ground_station),
        obstacles: cfg.obstacles.iter().map(EllipseData::from).collect(),
        alpha: cfg.alpha,
        beta: cfg.beta,
        tether_min: cfg.tether_min,
        tether_max: cfg.tether_max,
        delta: cfg.delta,
        sigma: cfg.sigma,
        target: xy(&req.target),
        current: req.current.iter().map(xy).collect(),
        starts: starts_for(&cfg, &req)
            .into_iter()
            .map(|(_, s)| s.iter().map(xy).collect())
            .collect(),
        ours: PlannerOurs {
            status: format!("{:?}", result.status),
            cost: configuration_cost(&cfg, &result.configuration, req.target),
            configuration: result.configuration.iter().map(xy).collect(),
            time_us,
            starts_tried: result.starts_tried,
        },
    })
}

/// Our solves of the exported MPC program, timed.
#[derive(Clone, Debug, Serialize)]
pub struct MpcOurs {
    /// `Mpc::step` of tick k after tick k - 1 (the stack's case: solver reused when the
    /// pattern allows), median microseconds.
    pub step_us: f64,
    /// The exported program with a fresh Clarabel solver (setup and solve), median µs.
    pub fresh_socp_us: f64,
    /// Clarabel's status and objective on the program.
    pub status: String,
    /// Objective `0.5 z'Pz + q'z`.
    pub objective: f64,
    /// The program without its second-order cones (the QP handed to qpOASES) with a fresh
    /// Clarabel solver, median µs.
    pub fresh_qp_us: f64,
    /// Objective of that QP.
    pub objective_qp: f64,
    /// Largest violation of the dropped cones at the QP's solution (<= 0: the QP's solution
    /// satisfies them and is the program's).
    pub qp_cone_violation: f64,
}

/// One MPC tick as data: the conic program of [`ConicProgram`], the states, and a neutral
/// initial point for NLP solvers (every drone held where it is, at rest).
#[derive(Clone, Debug, Serialize)]
pub struct MpcExport {
    /// Scenario.
    pub scenario: String,
    /// Tick k.
    pub tick: u64,
    /// Measured positions at tick k.
    pub positions: Vec<[f64; 2]>,
    /// Measured velocities at tick k.
    pub velocities: Vec<[f64; 2]>,
    /// Initial point for the NLP solvers.
    pub hold: Vec<f64>,
    /// The program of tick k as the MPC built it.
    pub program: ConicProgram,
    /// Our timings.
    pub ours: MpcOurs,
}

/// Builds the MPC export of the first path-following tick at or after `min_tick`, timing our
/// solves (`reps` runs each).
pub fn mpc_export(scenario: &Scenario, min_tick: u64, reps: usize) -> Result<MpcExport, String> {
    let case = mpc_case(scenario, min_tick)
        .ok_or_else(|| format!("{}: no path-following tick found", scenario.name))?;
    // The whole program (every far pair's rows), the one the peers solve too.
    let mut m = case.ready();
    m.set_lazy_far_pairs_from(usize::MAX);
    m.capture_programs(true);
    let out = m.step(&case.at.input());
    let program = m
        .take_captured()
        .into_iter()
        .next()
        .ok_or("no program captured")?;
    if out.outcome != MpcOutcome::Solved {
        return Err(format!("tick {}: {:?}", case.at.tick, out.outcome));
    }
    // The step alone: `ready` (a clone that solves tick k - 1) is set-up.
    let step_us = {
        let mut t: Vec<f64> = (0..reps.max(1))
            .map(|_| {
                let mut m = case.ready();
                let s = Instant::now();
                std::hint::black_box(m.step(&case.at.input()));
                s.elapsed().as_secs_f64() * 1e6
            })
            .collect();
        t.sort_by(f64::total_cmp);
        t[t.len() / 2]
    };
    let socp = clarabel_solve(&program, true)?;
    let qp = clarabel_solve(&program, false)?;
    let fresh_socp_us = median_us(reps, || {
        let _ = std::hint::black_box(clarabel_solve(&program, true));
    });
    let fresh_qp_us = median_us(reps, || {
        let _ = std::hint::black_box(clarabel_solve(&program, false));
    });
    let v = |a: &Vec2| [a.x, a.y];
    let lay = program.layout;
    let mut hold = vec![0.0; program.n];
    for (i, s) in case.at.states.iter().enumerate() {
        for c in 0..2 {
            for j in 0..lay.horizon {
                hold[lay.u(j, i, c)] = s.p[c];
            }
            for j in 1..=lay.horizon {
                hold[lay.x(j, i, c)] = s.p[c];
            }
        }
    }
    Ok(MpcExport {
        scenario: case.scenario.clone(),
        tick: case.at.tick,
        positions: case.at.states.iter().map(|s| v(&s.p)).collect(),
        velocities: case.at.states.iter().map(|s| v(&s.v)).collect(),
        hold,
        ours: MpcOurs {
            step_us,
            fresh_socp_us,
            status: socp.0,
            objective: socp.1,
            fresh_qp_us,
            objective_qp: qp.1,
            qp_cone_violation: cone_violation(&program, &qp.2),
        },
        program,
    })
}

/// Largest violation `|s_1..| - s_0` of the program's second-order cones at `z`.
pub fn cone_violation(p: &ConicProgram, z: &[f64]) -> f64 {
    let mut s = p.b.clone();
    for &(r, c, v) in &p.a {
        if let (Some(sr), Some(zc)) = (s.get_mut(r), z.get(c)) {
            *sr -= v * zc;
        }
    }
    let mut row = p.zero + p.nonneg;
    let mut worst = f64::NEG_INFINITY;
    for &d in &p.soc {
        if row + d > s.len() || d == 0 {
            break;
        }
        let rest: f64 = s[row + 1..row + d]
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt();
        worst = worst.max(rest - s[row]);
        row += d;
    }
    worst
}

/// Solves a captured program with a fresh Clarabel solver and the MPC's settings, with its
/// second-order cones (`cones`) or without them. Status, objective, solution.
pub fn clarabel_solve(p: &ConicProgram, cones: bool) -> Result<(String, f64, Vec<f64>), String> {
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{DefaultSolver, IPSolver, SupportedConeT};
    let rows = if cones { p.m } else { p.zero + p.nonneg };
    let (mut ai, mut aj, mut av) = (Vec::new(), Vec::new(), Vec::new());
    for &(r, c, v) in &p.a {
        if r < rows {
            ai.push(r);
            aj.push(c);
            av.push(v);
        }
    }
    let a = CscMatrix::new_from_triplets(rows, p.n, ai, aj, av);
    let (pi, pj, pv): (Vec<usize>, Vec<usize>, Vec<f64>) = p.p.iter().fold(
        (Vec::new(), Vec::new(), Vec::new()),
        |(mut i, mut j, mut v), &(r, c, x)| {
            i.push(r);
            j.push(c);
            v.push(x);
            (i, j, v)
        },
    );
    let pm = CscMatrix::new_from_triplets(p.n, p.n, pi, pj, pv);
    let mut k = vec![
        SupportedConeT::ZeroConeT(p.zero),
        SupportedConeT::NonnegativeConeT(p.nonneg),
    ];
    if cones {
        k.extend(p.soc.iter().map(|&d| SupportedConeT::SecondOrderConeT(d)));
    }
    let settings = stem_core::mpc::solver_settings().map_err(|e| format!("settings: {e}"))?;
    let mut s = DefaultSolver::new(&pm, &p.q, &a, &p.b[..rows], &k, settings)
        .map_err(|e| format!("setup: {e}"))?;
    s.solve();
    Ok((
        format!("{:?}", s.solution.status),
        s.solution.obj_val,
        s.solution.x.clone(),
    ))
}
