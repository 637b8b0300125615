//! Where the MPC's time goes on a mission (issue 23): the MPC replayed alone on the tick inputs
//! of an in-process flight, and every conic program it solved taken apart.
//!
//! `cargo run --release -p stem-bench --bin mpc-breakdown -- SCENARIO [--export FILE]`.
//! Release build; wall clock, medians over the programs. It prints:
//!
//! - the replay (a fresh [`Mpc`] stepped on the recorded inputs: the states, goals and polygons
//!   of each tick, the polygons rebuilt from the record's vertices, so the programs are those of
//!   the stack to within the rebuild; `--replays K`: each tick timed by the fastest of K
//!   replays): step p50, p90 and p99, solves, full setups, iterations per solve, and
//!   at every tick whether the plan of the solver as reused equals, bit for bit, the plan of a
//!   clone that sets its solver up from scratch;
//! - the sparsity patterns: how many distinct ones, and how many setups a cache of the `k` last
//!   solvers (keyed by pattern) would need;
//! - each program solved by a fresh Clarabel solver: setup and solve time, per iteration, the
//!   KKT matrix and its LDL factor under Clarabel's AMD ordering (nonzeros, the factor's work
//!   `sum_j nnz(L_j)^2`, one numeric refactorisation timed) and under two banded orderings
//!   (every row first, then the variables drone by drone or sample by sample);
//! - the same programs without their padding rows (`0 . x <= 1`): solve time, iterations and
//!   the largest relative change of the objective;
//! - what the distance rows between drones that are not neighbours in the chain cost: the LDL
//!   work and the solve time without them (not a safe program; a measure only);
//! - the same programs solved exactly by constraint generation on those rows (solve without the
//!   pairs, add the pairs the solution breaks, solve again): solves, pairs kept, the objective
//!   against the recorded one, the time against the whole program's and the bare one's.
//!
//! - the MPC's own interior-point method (`mpc::ipm`, [`ConicProgram::solve_ipm_with`]) on the
//!   same programs in order: solve time, iterations, objective against Clarabel's and the
//!   largest row violation of both (`--ipm-only` stops there; `--as-run` studies the programs
//!   the stack solves, far pairs by constraint generation, instead of the whole programs);
//! - `--ipm-repeat K`: only the own method, K times over the programs in order (its cache
//!   carried from one to the next), the best time of each: a steady target for a profiler.
//!
//! `--export FILE` writes the programs as JSON ([`ConicProgram`]) instead, for solver studies
//! outside the workspace (docs/benchmarks.md, growth section).

use clap::Parser;
use clarabel::algebra::CscMatrix;
use clarabel::qdldl::{QDLDLFactorisation, QDLDLSettingsBuilder};
use clarabel::solver::{DefaultSolver, IPSolver, SupportedConeT};
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Instant;
use stem_bench::peers::TickInput;
use stem_core::mpc::{ConicProgram, Mpc, MpcConfig};
use stem_core::scenario::Scenario;
use stem_core::sim::{NoClock, Stack};

#[derive(Parser, Debug)]
#[command(name = "mpc-breakdown", about)]
struct Cli {
    /// Scenario file.
    scenario: PathBuf,
    /// Write the programs solved as JSON to this file and stop.
    #[arg(long)]
    export: Option<PathBuf>,
    /// Stop after the study of the MPC's own interior-point method.
    #[arg(long)]
    ipm_only: bool,
    /// Study the programs the stack solves (far pairs by constraint generation) instead of
    /// the whole programs.
    #[arg(long)]
    as_run: bool,
    /// Solve the programs with the own interior-point method this many times over, print its
    /// solve time per program and stop (a steady target for a profiler).
    #[arg(long)]
    ipm_repeat: Option<usize>,
    /// Replay the mission this many times and time each tick's step by its fastest replay
    /// (the replays are the same computation; the minimum damps this machine's noise).
    #[arg(long, default_value_t = 1)]
    replays: usize,
}

/// `0.5 z'Pz + q'z` (P as its upper triangle).
fn objective(p: &ConicProgram, z: &[f64]) -> f64 {
    let quad: f64 =
        p.p.iter()
            .map(|&(i, j, v)| {
                if i == j {
                    0.5 * v * z[i] * z[i]
                } else {
                    v * z[i] * z[j]
                }
            })
            .sum();
    quad + p.q.iter().zip(z).map(|(a, b)| a * b).sum::<f64>()
}

/// The largest violation of `A z + s = b, s in K` by `z` (m).
fn violation(p: &ConicProgram, z: &[f64]) -> f64 {
    let mut s = p.b.clone();
    for &(i, j, v) in &p.a {
        s[i] -= v * z[j];
    }
    let mut worst = s[..p.zero].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for v in &s[p.zero..p.zero + p.nonneg] {
        worst = worst.max(-v);
    }
    let mut o = p.zero + p.nonneg;
    for &d in &p.soc {
        let t = s[o];
        let r = s[o + 1..o + d].iter().map(|v| v * v).sum::<f64>().sqrt();
        worst = worst.max(r - t);
        o += d;
    }
    worst
}

/// The MPC's inputs at every tick of an in-process flight.
fn inputs(sc: &Scenario) -> Vec<TickInput> {
    let mut stack = Stack::new(sc);
    let mut out = Vec::new();
    while stack.finished().is_none() {
        let states = stack.states().to_vec();
        let r = stack.tick(&NoClock, &mut |_, _| {});
        out.push(TickInput::of(states, &r));
    }
    out
}

fn med(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The `q` quantile (0..1) of `v`, nearest rank.
fn pct(mut v: Vec<f64>, q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((v.len() as f64 * q).ceil() as usize).clamp(1, v.len().max(1)) - 1;
    v.get(i).copied().unwrap_or(f64::NAN)
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n.max(1) as f64
}

/// Clarabel's `P` and `A` of a program.
fn mats(p: &ConicProgram) -> (CscMatrix<f64>, CscMatrix<f64>) {
    let split = |t: &[(usize, usize, f64)]| {
        let i = t.iter().map(|e| e.0).collect();
        let j = t.iter().map(|e| e.1).collect();
        let v = t.iter().map(|e| e.2).collect();
        (i, j, v)
    };
    let (pi, pj, pv) = split(&p.p);
    let (ai, aj, av) = split(&p.a);
    (
        CscMatrix::new_from_triplets(p.n, p.n, pi, pj, pv),
        CscMatrix::new_from_triplets(p.m, p.n, ai, aj, av),
    )
}

/// One fresh solve.
struct Run {
    setup_us: f64,
    solve_us: f64,
    iters: u32,
    obj: f64,
    z: Vec<f64>,
    /// Clarabel solved it (`Solved` or `AlmostSolved`).
    solved: bool,
}

fn run(p: &ConicProgram) -> Run {
    let (pm, a) = mats(p);
    let mut k = vec![
        SupportedConeT::ZeroConeT(p.zero),
        SupportedConeT::NonnegativeConeT(p.nonneg),
    ];
    k.extend(p.soc.iter().map(|&d| SupportedConeT::SecondOrderConeT(d)));
    let settings = stem_core::mpc::solver_settings().expect("settings");
    let t = Instant::now();
    let mut s = DefaultSolver::new(&pm, &p.q, &a, &p.b, &k, settings).expect("setup");
    let setup_us = t.elapsed().as_secs_f64() * 1e6;
    let t = Instant::now();
    s.solve();
    Run {
        setup_us,
        solve_us: t.elapsed().as_secs_f64() * 1e6,
        iters: s.solution.iterations,
        obj: s.solution.obj_val,
        z: s.solution.x.clone(),
        solved: matches!(
            s.solution.status,
            clarabel::solver::SolverStatus::Solved | clarabel::solver::SolverStatus::AlmostSolved
        ),
    }
}

/// The pattern of a program: its cones and the positions of its entries (hashed).
type Pattern = (usize, usize, Vec<usize>, u64);

fn pattern(p: &ConicProgram) -> Pattern {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    p.a.iter().for_each(|&(r, c, _)| (r, c).hash(&mut h));
    p.p.iter().for_each(|&(r, c, _)| (r, c).hash(&mut h));
    (p.zero, p.nonneg, p.soc.clone(), h.finish())
}

/// Setups a cache of the `k` most recently used solvers needs over `keys`.
fn lru_setups(keys: &[Pattern], k: usize) -> usize {
    let mut cache: Vec<&Pattern> = Vec::new();
    let mut setups = 0;
    for key in keys {
        if let Some(pos) = cache.iter().position(|c| *c == key) {
            let c = cache.remove(pos);
            cache.insert(0, c);
        } else {
            setups += 1;
            cache.insert(0, key);
            cache.truncate(k);
        }
    }
    setups
}

/// The upper triangle of a KKT matrix with the pattern Clarabel builds (`[P A'; A -H]`, `H`
/// diagonal on the linear cones and a dense block per second-order cone; values are stand-ins)
/// and the signs of its pivots.
fn kkt(p: &ConicProgram) -> (CscMatrix<f64>, Vec<i8>) {
    let dim = p.n + p.m;
    let mut t: Vec<(usize, usize, f64)> = p.p.clone();
    t.extend((0..p.n).map(|k| (k, k, 1e-8)));
    t.extend(p.a.iter().map(|&(r, c, x)| (c, p.n + r, x)));
    t.extend((0..p.zero + p.nonneg).map(|k| (p.n + k, p.n + k, -1.0)));
    let mut row = p.n + p.zero + p.nonneg;
    for &d in &p.soc {
        for a in 0..d {
            t.extend((a..d).map(|b| (row + a, row + b, if a == b { -1.0 } else { -0.01 })));
        }
        row += d;
    }
    let (i, j, v) = (
        t.iter().map(|e| e.0).collect(),
        t.iter().map(|e| e.1).collect(),
        t.iter().map(|e| e.2).collect(),
    );
    let mut signs = vec![1i8; dim];
    signs[p.n..].fill(-1);
    (CscMatrix::new_from_triplets(dim, dim, i, j, v), signs)
}

/// A banded ordering of the KKT matrix: every row of `A` first, then the variables drone by
/// drone (`by_drone`) or sample by sample.
fn banded(p: &ConicProgram, by_drone: bool) -> Vec<usize> {
    let (nd, n) = (p.layout.nd, p.layout.horizon);
    let inputs = n * 2 * nd;
    let key = |k: usize| {
        let (j, i) = if k < inputs {
            (k / (2 * nd), (k % (2 * nd)) / 2)
        } else {
            let r = k - inputs;
            (r / (4 * nd), (r % (4 * nd)) / 4)
        };
        if by_drone { (i, j, k) } else { (j, i, k) }
    };
    let mut vars: Vec<usize> = (0..p.n).collect();
    vars.sort_by_key(|&k| key(k));
    (p.n..p.n + p.m).chain(vars).collect()
}

/// nnz(L), the factor's work `sum_j nnz(L_j)^2` and one numeric refactorisation (µs, best of
/// 5) of the program's KKT matrix under `perm` (None: AMD as Clarabel calls it).
fn factor(p: &ConicProgram, perm: Option<Vec<usize>>) -> (usize, usize, f64) {
    let (m, signs) = kkt(p);
    let mut b = QDLDLSettingsBuilder::default();
    b.Dsigns(signs).amd_dense_scale(1.5);
    if let Some(perm) = perm {
        b.perm(perm);
    }
    let mut f = QDLDLFactorisation::new(&m, Some(b.build().expect("qdldl settings")))
        .expect("factorisation");
    let best = (0..5)
        .map(|_| {
            let t = Instant::now();
            f.refactor().expect("refactor");
            t.elapsed().as_secs_f64() * 1e6
        })
        .fold(f64::INFINITY, f64::min);
    let l = &f.L;
    let work = (0..l.n)
        .map(|c| (l.colptr[c + 1] - l.colptr[c]).pow(2))
        .sum();
    (l.nzval.len(), work, best)
}

/// All-zero inequality rows of a program (the padding).
fn padding(p: &ConicProgram) -> Vec<bool> {
    let mut pad: Vec<bool> = (0..p.m)
        .map(|r| r >= p.zero && r < p.zero + p.nonneg)
        .collect();
    for &(r, _, x) in &p.a {
        if x != 0.0 {
            pad[r] = false;
        }
    }
    pad
}

type Pair = (usize, usize);

/// The pair of drones that are not neighbours each row joins (by the row's entries, zero or
/// not), if any.
fn far_pair_of(p: &ConicProgram) -> Vec<Option<Pair>> {
    let (nd, n) = (p.layout.nd, p.layout.horizon);
    let inputs = n * 2 * nd;
    let drone = |k: usize| {
        if k < inputs {
            (k % (2 * nd)) / 2
        } else {
            ((k - inputs) % (4 * nd)) / 4
        }
    };
    let mut span: Vec<(usize, usize)> = vec![(usize::MAX, 0); p.m];
    for &(r, c, _) in &p.a {
        let d = drone(c);
        span[r] = (span[r].0.min(d), span[r].1.max(d));
    }
    span.iter()
        .map(|&(lo, hi)| (lo != usize::MAX && hi > lo + 1).then_some((lo, hi)))
        .collect()
}

/// Rows of a program that join two drones that are not neighbours in the chain (the distance
/// rows of the near pairs of a folded chain).
fn far_pair_rows(p: &ConicProgram) -> Vec<bool> {
    far_pair_of(p).iter().map(Option::is_some).collect()
}

/// `A z` of a program at `z`.
fn product(p: &ConicProgram, z: &[f64]) -> Vec<f64> {
    let mut ax = vec![0.0; p.m];
    for &(row, c, x) in &p.a {
        ax[row] += x * z[c];
    }
    ax
}

/// The far pairs with a row within `slack` of its bound at `z`.
fn pairs_within(p: &ConicProgram, z: &[f64], slack: f64) -> BTreeSet<Pair> {
    let pairs = far_pair_of(p);
    let ax = product(p, z);
    (0..p.m)
        .filter_map(|r| pairs[r].filter(|_| ax[r] > p.b[r] - slack))
        .collect()
}

/// One program solved by constraint generation on the far pairs.
struct Lazy {
    solves: usize,
    us: f64,
    obj: f64,
    kept: usize,
    pairs: usize,
}

/// Constraint generation on the far pairs: the program with the rows of the pairs in `seed`
/// only, then with every pair whose rows that solution breaks added, until none does. Exact:
/// the last solution satisfies every row of the whole program and is optimal for a relaxation
/// of it, so it is optimal for the whole program (the objective is strictly convex).
fn lazy(p: &ConicProgram, seed: &BTreeSet<Pair>) -> Lazy {
    let pairs = far_pair_of(p);
    let all: BTreeSet<Pair> = pairs.iter().flatten().copied().collect();
    let mut keep: BTreeSet<Pair> = seed.intersection(&all).copied().collect();
    let (mut solves, mut us) = (0, 0.0);
    loop {
        let drop: Vec<bool> = pairs
            .iter()
            .map(|q| q.is_some_and(|pr| !keep.contains(&pr)))
            .collect();
        let r = run(&without(p, &drop));
        solves += 1;
        us += r.setup_us + r.solve_us;
        let broken: Vec<Pair> = pairs_within(p, &r.z, 0.0)
            .into_iter()
            .filter(|pr| !keep.contains(pr))
            .collect();
        if broken.is_empty() || solves >= 10 {
            return Lazy {
                solves,
                us,
                obj: r.obj,
                kept: keep.len(),
                pairs: all.len(),
            };
        }
        keep.extend(broken);
    }
}

/// Prints constraint generation on the far pairs against the whole program and the program
/// without them, each program timed all three ways one after the other. Each program is
/// seeded with the pairs within `seed_slack` (the MPC's [`MpcConfig::far_seed_slack`]) of their
/// bound in the recorded solution of the one before (the MPC keeps them from its previous tick).
fn lazy_report(progs: &[ConicProgram], seed_slack: f64) {
    let mut seed = BTreeSet::new();
    let (mut moved, mut solves, mut kept, mut pairs) = (0, 0, 0, 0);
    let (mut lazy_us, mut full_us, mut bare_us) = (vec![], vec![], vec![]);
    for p in progs {
        let l = lazy(p, &seed);
        seed = pairs_within(p, &p.solution, seed_slack);
        moved += usize::from(((l.obj - p.objective) / p.objective.abs().max(1e-9)).abs() > 1e-6);
        (solves, kept, pairs) = (solves + l.solves, kept + l.kept, pairs + l.pairs);
        lazy_us.push(l.us);
        let f = run(p);
        full_us.push(f.setup_us + f.solve_us);
        let w = run(&without(p, &far_pair_rows(p)));
        bare_us.push(w.setup_us + w.solve_us);
    }
    println!(
        "far pairs by constraint generation (seeded by the previous program's pairs within {seed_slack} m): {solves} solves for {} programs, {kept} of {pairs} far pairs kept, objective moved by more than 1e-6 relative in {moved}; setup + solve p50 {:.0} µs, against {:.0} µs with every far pair and {:.0} µs with none",
        progs.len(),
        med(lazy_us),
        med(full_us),
        med(bare_us)
    );
}

/// The program without its padding rows.
fn unpadded(p: &ConicProgram) -> ConicProgram {
    without(p, &padding(p))
}

/// The program without the rows `drop` marks (inequality rows only).
fn without(p: &ConicProgram, drop: &[bool]) -> ConicProgram {
    let pad: Vec<bool> = (0..p.m)
        .map(|r| drop[r] && r >= p.zero && r < p.zero + p.nonneg)
        .collect();
    let mut new = vec![0; p.m];
    let mut b = Vec::new();
    for r in (0..p.m).filter(|&r| !pad[r]) {
        new[r] = b.len();
        b.push(p.b[r]);
    }
    ConicProgram {
        m: b.len(),
        nonneg: p.nonneg - (p.m - b.len()),
        a: p.a
            .iter()
            .filter(|e| !pad[e.0])
            .map(|&(r, c, x)| (new[r], c, x))
            .collect(),
        b,
        ..p.clone()
    }
}

/// Replays the MPC on `ins`: the programs solved, the step times (ms) and the ticks whose
/// reused-solver plan equals a fresh solver's bit for bit.
fn replay(cfg: MpcConfig, ins: &[TickInput]) -> (Vec<ConicProgram>, Vec<f64>, usize, Mpc) {
    let mut mpc = Mpc::new(cfg);
    mpc.capture_programs(true);
    let (mut progs, mut step_ms, mut same) = (Vec::new(), Vec::new(), 0);
    for inp in ins {
        let mut fresh = mpc.clone();
        let t = Instant::now();
        let a = std::hint::black_box(mpc.step(&inp.input()));
        step_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let b = fresh.step(&inp.input());
        same += usize::from(a.plan == b.plan && a.outcome == b.outcome);
        progs.extend(mpc.take_captured());
    }
    (progs, step_ms, same, mpc)
}

fn main() -> Result<(), String> {
    let cli = Cli::parse();
    let sc = Scenario::load(&cli.scenario).map_err(|e| e.to_string())?;
    let ins = inputs(&sc);
    // The programs with every far pair's rows (the whole programs), for the study below.
    let mut whole = MpcConfig::from_scenario(&sc);
    if !cli.as_run {
        whole.lazy_far_pairs_from = usize::MAX;
    }
    let (progs, mut step_ms, same, mpc) = replay(whole.clone(), &ins);
    for _ in 1..cli.replays {
        let (_, again, _, _) = replay(whole.clone(), &ins);
        for (t, a) in step_ms.iter_mut().zip(again) {
            *t = t.min(a);
        }
    }
    if let Some(path) = &cli.export {
        let text = serde_json::to_string(&progs).map_err(|e| e.to_string())?;
        return std::fs::write(path, text).map_err(|e| e.to_string());
    }
    if let Some(k) = cli.ipm_repeat {
        let mut cache = stem_core::mpc::IpmCache::default();
        let mut per = vec![f64::INFINITY; progs.len()];
        let mut iters = 0u64;
        for _ in 0..k {
            for (p, best) in progs.iter().zip(&mut per) {
                let a = Instant::now();
                let out = std::hint::black_box(p.solve_ipm_with(&mut cache));
                *best = best.min(a.elapsed().as_secs_f64() * 1e6);
                iters += out.map_or(0, |(_, it)| u64::from(it));
            }
        }
        let total: f64 = per.iter().sum();
        let c = mpc.solver_counters();
        println!(
            "replay: MPC step p50 {:.3} ms, p90 {:.3}, p99 {:.3}, mean {:.3} ms, {} solves, {:.2} iterations per solve",
            med(step_ms.clone()),
            pct(step_ms.clone(), 0.9),
            pct(step_ms.clone(), 0.99),
            step_ms.iter().sum::<f64>() / step_ms.len() as f64,
            c.solves,
            c.iterations as f64 / c.solves.max(1) as f64
        );
        println!(
            "own method, best of {k} per program: p50 {:.0} µs, mean {:.0} µs, {:.2} iterations per solve, {:.1} µs per iteration",
            med(per.clone()),
            total / per.len() as f64,
            iters as f64 / (k * progs.len()) as f64,
            total / (iters as f64 / k as f64)
        );
        return Ok(());
    }
    let c = mpc.solver_counters();
    println!(
        "{}: Nd {}, {} ticks; replay: MPC step p50 {:.3} ms, p90 {:.3}, p99 {:.3}, {} solves, {} setups, {:.2} iterations per solve; reused solver's plan == fresh solver's, bit for bit: {same} of {} ticks",
        sc.name,
        sc.nd(),
        ins.len(),
        med(step_ms.clone()),
        pct(step_ms.clone(), 0.9),
        pct(step_ms, 0.99),
        c.solves,
        c.setups,
        c.iterations as f64 / c.solves.max(1) as f64,
        ins.len()
    );
    let keys: Vec<Pattern> = progs.iter().map(pattern).collect();
    let mut distinct = keys.clone();
    distinct.sort();
    distinct.dedup();
    let lru: Vec<String> = [1, 2, 4, 8, 16]
        .iter()
        .map(|&k| format!("{k}: {}", lru_setups(&keys, k)))
        .collect();
    println!(
        "patterns: {} distinct over {} programs; setups with a cache of the k last solvers, k = {}",
        distinct.len(),
        progs.len(),
        lru.join(", ")
    );
    let runs: Vec<Run> = progs.iter().map(run).collect();
    let exact = progs
        .iter()
        .zip(&runs)
        .filter(|(p, r)| p.objective.to_bits() == r.obj.to_bits())
        .count();
    println!(
        "fresh Clarabel solver per program: setup p50 {:.0} µs, solve p50 {:.0} µs ({:.0} µs per iteration), objective bit-equal to the replay's: {exact} of {}",
        med(runs.iter().map(|r| r.setup_us).collect()),
        med(runs.iter().map(|r| r.solve_us).collect()),
        med(runs
            .iter()
            .map(|r| r.solve_us / f64::from(r.iters.max(1)))
            .collect()),
        progs.len()
    );
    // The MPC's own interior-point method on the same programs.
    let mut ipm_us = Vec::new();
    let mut cache = stem_core::mpc::IpmCache::default();
    let (mut solved, mut iters, mut worst_rel, mut worst_viol, mut beyond) =
        (0, 0u64, 0.0_f64, 0.0_f64, 0);
    let (mut both, mut clarabel_only, mut own_only) = (0, 0, 0);
    for (p, r) in progs.iter().zip(&runs) {
        let a = Instant::now();
        let out = p.solve_ipm_with(&mut cache);
        ipm_us.push(a.elapsed().as_secs_f64() * 1e6);
        match (&out, r.solved) {
            (Some(_), true) => both += 1,
            (None, true) => clarabel_only += 1,
            (Some(_), false) => own_only += 1,
            (None, false) => {}
        }
        if let Some((z, it)) = out {
            solved += 1;
            iters += u64::from(it);
            let rel = (objective(p, &z) - r.obj).abs() / r.obj.abs().max(1.0);
            worst_rel = worst_rel.max(rel);
            beyond += usize::from(rel > 1e-6);
            worst_viol = worst_viol.max(violation(p, &z));
        }
    }
    println!(
        "the MPC's interior-point method per program: solve p50 {:.0} µs (setup included), solved {solved} of {}, {:.2} iterations per solve, objective against Clarabel's: largest relative difference {worst_rel:.1e}, beyond 1e-6 in {beyond}; largest violation {worst_viol:.1e} m (Clarabel's {:.1e})",
        med(ipm_us),
        progs.len(),
        iters as f64 / f64::from(solved.max(1)),
        runs.iter()
            .zip(&progs)
            .map(|(r, p)| violation(p, &r.z))
            .fold(0.0_f64, f64::max),
    );
    println!(
        "  Clarabel solved {} programs: the own method {both} of them ({clarabel_only} not); it solved {own_only} that Clarabel did not",
        both + clarabel_only
    );
    if cli.ipm_only {
        return Ok(());
    }
    let p0 = &progs[progs.len() / 2];
    let (kkt0, _) = kkt(p0);
    println!(
        "median program: {} variables, {} rows ({} equalities, {} inequalities of which {} padding, {} second-order cones), KKT {} x {} with {} nonzeros (upper)",
        p0.n,
        p0.m,
        p0.zero,
        p0.nonneg,
        padding(p0).iter().filter(|&&x| x).count(),
        p0.soc.len(),
        kkt0.n,
        kkt0.n,
        kkt0.nnz()
    );
    for (name, perm) in [
        ("AMD (Clarabel's)", None),
        ("banded, drone by drone", Some(banded(p0, true))),
        ("banded, sample by sample", Some(banded(p0, false))),
    ] {
        let (nnz_l, work, us) = factor(p0, perm);
        println!("  LDL under {name}: nnz(L) {nnz_l}, work {work}, refactorisation {us:.0} µs");
    }
    let far = far_pair_rows(p0);
    let (nnz_l, work, us) = factor(&without(p0, &far), None);
    let pad = padding(p0);
    println!(
        "  without its {} rows between drones that are not neighbours ({} of them all zero) (AMD): nnz(L) {nnz_l}, work {work}, refactorisation {us:.0} µs",
        far.iter().filter(|&&x| x).count(),
        far.iter().zip(&pad).filter(|(f, z)| **f && **z).count()
    );
    let bare: Vec<Run> = progs.iter().map(|p| run(&unpadded(p))).collect();
    let dobj = progs
        .iter()
        .zip(&bare)
        .map(|(p, r)| ((r.obj - p.objective) / p.objective.abs().max(1e-9)).abs())
        .fold(0.0, f64::max);
    println!(
        "without the padding rows: solve p50 {:.0} µs, {:.2} iterations per solve (as built {:.2}), largest relative objective change {dobj:.1e}",
        med(bare.iter().map(|r| r.solve_us).collect()),
        mean(bare.iter().map(|r| f64::from(r.iters))),
        mean(runs.iter().map(|r| f64::from(r.iters))),
    );
    let near: Vec<Run> = progs
        .iter()
        .map(|p| run(&without(p, &far_pair_rows(p))))
        .collect();
    let moved = progs
        .iter()
        .zip(&near)
        .filter(|(p, r)| ((r.obj - p.objective) / p.objective.abs().max(1e-9)).abs() > 1e-6)
        .count();
    println!(
        "without the rows between drones that are not neighbours (not a safe program: what they cost): solve p50 {:.0} µs, setup p50 {:.0} µs, {:.2} iterations per solve, objective moved by more than 1e-6 relative in {moved} of {} programs",
        med(near.iter().map(|r| r.solve_us).collect()),
        med(near.iter().map(|r| r.setup_us).collect()),
        mean(near.iter().map(|r| f64::from(r.iters))),
        progs.len()
    );
    lazy_report(&progs, whole.far_seed_slack());
    let (_, lazy_ms, _, lazy_mpc) = replay(MpcConfig::from_scenario(&sc), &ins);
    let c = lazy_mpc.solver_counters();
    println!(
        "replay as the stack runs it (constraint generation from {} far pairs on): MPC step p50 {:.3} ms, {} solves, {} setups",
        lazy_mpc.config().lazy_far_pairs_from,
        med(lazy_ms),
        c.solves,
        c.setups
    );
    Ok(())
}
