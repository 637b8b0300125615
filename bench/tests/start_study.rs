//! The start study of the offline planner (docs/planner.md): which initial guesses of the
//! multi-start find the best configuration, on stem-core's public planner API
//! ([`starts_of`], [`solve_from`]). Ignored: it is a measurement, not a check.

use rand::{Rng, SeedableRng};
use stem_bench::worlds::{folded_chain, lattice_world, thesis_world};
use stem_core::Vec2;
use stem_core::planner::{
    ALL_STARTS, FALLBACK_STARTS, PRIMARY_STARTS, PlannerConfig, SolveRequest, SolveResult,
    StartKind, StartReport, plan, solve_from, starts_of,
};
use stem_core::scenario::Params;

fn v(x: f64, y: f64) -> Vec2 {
    Vec2::new(x, y)
}

fn thesis_cfg() -> PlannerConfig {
    PlannerConfig::new(&Params::default(), Vec2::zeros(), thesis_world())
}

/// Section 4.1 initial chain.
fn initial() -> Vec<Vec2> {
    vec![v(3.0, 0.0), v(1.5, 0.0), v(0.5, 1.5)]
}

/// The plan to (11.5, 8.5) from the initial chain (section 4.1's first target).
fn first_solution() -> SolveResult {
    plan(
        &thesis_cfg(),
        &SolveRequest {
            current: initial(),
            target: v(11.5, 8.5),
            free: 3,
        },
    )
}

/// The start study of docs/planner.md: for random admissible targets, which start kinds
/// reach the best configuration found by any of them, checked against 60 random starts.
/// `cargo test --release -p stem-bench --test start_study -- --ignored --nocapture`
#[test]
#[ignore]
fn start_study() {
    let thesis = thesis_cfg();
    let lattice = PlannerConfig::new(&Params::default(), Vec2::zeros(), lattice_world(28.0));
    let first = first_solution();
    let sets: Vec<(&str, &PlannerConfig, Vec<Vec2>, f64)> = vec![
        (
            "thesis world, Nd = 3, from the initial chain",
            &thesis,
            initial(),
            20.0,
        ),
        (
            "thesis world, Nd = 3, from C* of (11.5, 8.5)",
            &thesis,
            first.configuration.clone(),
            20.0,
        ),
        (
            "lattice world, Nd = 5, folded chain",
            &lattice,
            folded_chain(5),
            30.0,
        ),
    ];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let kinds = ALL_STARTS.len();
    for (name, cfg, current, extent) in sets {
        let nd = current.len();
        let reach = nd as f64 * cfg.tether_max;
        let (mut wins, mut on_target, mut iters, mut qps, mut solved) = (
            vec![0usize; kinds],
            vec![0usize; kinds],
            vec![0usize; kinds],
            vec![0usize; kinds],
            vec![0usize; kinds],
        );
        let (mut good_sets, mut on_sets, mut qp_sets) = (Vec::new(), Vec::new(), Vec::new());
        let (mut problems, mut oracle_better, mut oracle_reached) = (0, 0, 0);
        while problems < 100 {
            let t = v(
                rng.random_range(-5.0..extent),
                rng.random_range(-5.0..extent),
            );
            if t.norm() > reach - 0.5
                || cfg
                    .obstacles
                    .iter()
                    .any(|e| e.signed_distance(t) < cfg.delta + 0.05)
            {
                continue;
            }
            problems += 1;
            let req = SolveRequest {
                current: current.clone(),
                target: t,
                free: nd,
            };
            let starts = starts_of(cfg, &req, &ALL_STARTS);
            let mut res: Vec<Option<StartReport>> = vec![None; kinds];
            let mut qv = vec![0usize; kinds];
            for (kind, st) in &starts {
                let rep = solve_from(cfg, &req, st);
                if let Some(k) = ALL_STARTS.iter().position(|x| x == kind) {
                    qv[k] = rep.qp_solves;
                    qps[k] += rep.qp_solves;
                    iters[k] += rep.iterations;
                    solved[k] += 1;
                    res[k] = Some(rep);
                }
            }
            // A guess identical to an earlier one shares its result (and costs nothing).
            for k in 0..kinds {
                if res[k].is_none()
                    && let Some((_, g)) = starts_of(cfg, &req, &ALL_STARTS[k..=k]).first()
                    && let Some((kk, _)) = starts
                        .iter()
                        .find(|(_, s)| s.iter().zip(g).all(|(a, b)| (a - b).norm() <= 1e-9))
                    && let Some(p) = ALL_STARTS.iter().position(|x| x == kk)
                {
                    res[k] = res[p].clone();
                }
            }
            let mut best = res
                .iter()
                .flatten()
                .filter(|r| r.feasible)
                .map(|r| r.cost)
                .fold(f64::INFINITY, f64::min);
            // The oracle: 60 random chains in the box.
            let mut orng = rand_chacha::ChaCha8Rng::seed_from_u64(problems as u64);
            let (mut ob, mut oreach) = (f64::INFINITY, false);
            for _ in 0..60 {
                let st: Vec<Vec2> = (0..nd)
                    .map(|_| {
                        v(
                            orng.random_range(-5.0..extent),
                            orng.random_range(-5.0..extent),
                        )
                    })
                    .collect();
                let rep = solve_from(cfg, &req, &st);
                if rep.feasible {
                    ob = ob.min(rep.cost);
                    oreach |= rep.leader_error <= cfg.target_tolerance;
                }
            }
            oracle_reached += usize::from(oreach);
            if ob < best - 1e-6 * best.max(1.0) {
                oracle_better += 1;
                println!("  oracle better at {t:?}: {ob:.4} < {best:.4}");
            }
            best = best.min(ob);
            let good = |r: &StartReport| r.feasible && r.cost <= best + 1e-6 * best.max(1.0);
            let on = |r: &StartReport| r.feasible && r.leader_error <= cfg.target_tolerance;
            good_sets.push(
                res.iter()
                    .map(|r| r.as_ref().is_some_and(good))
                    .collect::<Vec<_>>(),
            );
            on_sets.push(
                res.iter()
                    .map(|r| r.as_ref().is_some_and(on))
                    .collect::<Vec<_>>(),
            );
            qp_sets.push(qv);
            for k in 0..kinds {
                if let Some(r) = &res[k] {
                    wins[k] += usize::from(good(r));
                    on_target[k] += usize::from(on(r));
                }
            }
        }
        println!(
            "\n{name}: {problems} targets; the oracle (60 random starts) reaches {oracle_reached}, beats all kinds on {oracle_better}"
        );
        println!("| start | finds the best | leader on target | mean iterations | mean QPs |");
        println!("|---|---|---|---|---|");
        for k in 0..kinds {
            let n = solved[k].max(1) as f64;
            println!(
                "| {:?} | {} | {} | {:.1} | {:.1} |",
                ALL_STARTS[k],
                wins[k],
                on_target[k],
                iters[k] as f64 / n,
                qps[k] as f64 / n
            );
        }
        let idx = |set: &[StartKind]| -> Vec<usize> {
            set.iter()
                .filter_map(|k| ALL_STARTS.iter().position(|x| x == k))
                .collect()
        };
        let (pi, fi) = (idx(&PRIMARY_STARTS), idx(&FALLBACK_STARTS));
        let (mut cover, mut reached, mut fell, mut q_total, mut q_max) = (0, 0, 0, 0usize, 0usize);
        for p in 0..problems {
            let mut ks = pi.clone();
            if !pi.iter().any(|&k| on_sets[p][k]) {
                ks.extend(&fi);
                fell += 1;
            }
            cover += usize::from(ks.iter().any(|&k| good_sets[p][k]));
            reached += usize::from(ks.iter().any(|&k| on_sets[p][k]));
            let q: usize = ks.iter().map(|&k| qp_sets[p][k]).sum();
            q_total += q;
            q_max = q_max.max(q);
        }
        let all = idx(&ALL_STARTS);
        let all_cover = (0..problems)
            .filter(|&p| all.iter().any(|&k| good_sets[p][k]))
            .count();
        let all_q: usize = (0..problems)
            .map(|p| qp_sets[p].iter().sum::<usize>())
            .sum();
        println!(
            "plan (primary, fallback when needed): finds the best {cover}, leader on target {reached}, fallback ran {fell}, QPs mean {:.1} max {q_max}",
            q_total as f64 / problems as f64
        );
        println!(
            "every kind: finds the best {all_cover}, QPs mean {:.1}",
            all_q as f64 / problems as f64
        );
        // Greedy cover of "finds the best".
        let mut covered = vec![false; problems];
        let mut chosen = Vec::new();
        loop {
            let gain = |k: usize| {
                (0..problems)
                    .filter(|&p| good_sets[p][k] && !covered[p])
                    .count()
            };
            let Some(k) = (0..kinds).max_by_key(|&k| (gain(k), std::cmp::Reverse(k))) else {
                break;
            };
            if gain(k) == 0 {
                break;
            }
            for p in 0..problems {
                covered[p] |= good_sets[p][k];
            }
            chosen.push((ALL_STARTS[k], covered.iter().filter(|c| **c).count()));
        }
        println!("greedy cover: {chosen:?}");
    }
}
