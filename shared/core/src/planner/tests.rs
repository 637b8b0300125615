use super::*;
use std::f64::consts::PI;

fn v(x: f64, y: f64) -> Vec2 {
    Vec2::new(x, y)
}

/// Table 4.1, all known.
/// The texts of violations, as the messages show them.
fn texts(violated: &[Violation]) -> Vec<String> {
    violated.iter().map(ToString::to_string).collect()
}

fn thesis_world() -> Vec<Ellipse> {
    vec![
        Ellipse::new(v(3.5, 3.0), 1.5, 1.0, 0.0),
        Ellipse::new(v(12.0, 11.0), 2.0, 1.0, 0.0),
        Ellipse::new(v(11.5, 4.0), 2.5, 1.0, PI / 2.0),
        Ellipse::new(v(7.0, 5.0), 1.0, 1.25, PI / 2.0),
        Ellipse::new(v(6.5, 9.0), 2.0, 1.0, PI / 4.0),
        Ellipse::new(v(1.0, 9.0), 1.0, 2.5, PI),
    ]
}

fn thesis_cfg() -> PlannerConfig {
    PlannerConfig::new(&Params::default(), Vec2::zeros(), thesis_world())
}

/// Section 4.1 initial chain.
fn initial() -> Vec<Vec2> {
    vec![v(3.0, 0.0), v(1.5, 0.0), v(0.5, 1.5)]
}

/// Section 4.2 initial chain.
fn initial_42() -> Vec<Vec2> {
    vec![v(-1.5, 0.0), v(-1.5, 1.5), v(-3.5, 2.0)]
}

/// Lattice of rotated ellipses (7 m pitch) over `[0, extent]^2`, as in the bench.
fn lattice_world(extent: f64) -> Vec<Ellipse> {
    let mut out = Vec::new();
    let k = (extent / 7.0).ceil() as usize;
    for i in 0..k {
        for j in 0..k {
            let c = v(3.5 + 7.0 * i as f64, 3.5 + 7.0 * j as f64);
            let angle = ((i * 3 + j * 5) % 7) as f64 * PI / 7.0;
            out.push(Ellipse::new(c, 1.6, 0.9, angle));
        }
    }
    out
}

/// `nd` drones folded near the ground station, 2.5 m tethers.
fn folded_chain(nd: usize) -> Vec<Vec2> {
    (0..nd)
        .map(|k| v(-1.5 * (k % 2) as f64 - 0.5, 2.0 * (nd - k) as f64))
        .collect()
}

/// Every constraint of (3.7), (3.10), (3.12) by exact geometry, independently of
/// [`violations`], to 1e-6.
fn assert_admissible(cfg: &PlannerConfig, c: &[Vec2]) {
    for i in 0..c.len() {
        let q = c.get(i + 1).copied().unwrap_or(cfg.ground_station);
        let len = (c[i] - q).norm();
        assert!(
            len <= cfg.tether_max + 1e-6 && len >= cfg.tether_min - 1e-6,
            "tether {} length {len}",
            i + 1
        );
        for (k, e) in cfg.obstacles.iter().enumerate() {
            let sd = e.signed_distance(c[i]);
            assert!(
                sd >= cfg.delta - 1e-6,
                "drone {} at {sd} from obstacle {}",
                i + 1,
                k + 1
            );
            let d = e.segment_distance(c[i], q);
            assert!(
                d >= cfg.sigma - 1e-6,
                "tether {} at {d} from obstacle {}",
                i + 1,
                k + 1
            );
        }
    }
    assert!(violations(cfg, c, c.len()).is_empty());
}

fn assert_on_target(cfg: &PlannerConfig, r: &SolveResult, target: Vec2) {
    assert_eq!(r.status, PlanStatus::Solved, "{r:?}");
    assert!(r.reached, "{r:?}");
    let err = (r.configuration[0] - target).norm();
    assert!(
        err <= cfg.target_tolerance,
        "leader {err} m from the target"
    );
    assert!((err - r.leader_error).abs() < 1e-12);
    assert_admissible(cfg, &r.configuration);
    let cost = configuration_cost(cfg, &r.configuration, target);
    assert!((cost - r.cost).abs() <= 1e-12 * cost.max(1.0));
}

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

/// The lazy clearance rows change nothing: the same plans, bit for bit, on the thesis
/// world and on generated worlds with every obstacle known, first problems and replans.
#[test]
fn lazy_rows_give_the_same_plans() {
    let mut cases: Vec<(PlannerConfig, Vec<Vec2>, Vec2)> = Vec::new();
    cases.push((thesis_cfg(), initial(), v(11.5, 8.5)));
    for seed in 1..=6 {
        let g = crate::sweep::generate(seed, 0, 3 + (seed as usize % 3));
        let sc = Scenario::from_toml_str(&g.to_toml().expect("toml"), "g").expect("valid");
        let mut cfg = PlannerConfig::from_scenario(&sc);
        for o in sc.obstacles.iter().filter(|o| !o.known) {
            cfg.obstacles.push(o.ellipse);
            cfg.obstacle_ids.push(cfg.obstacle_ids.len() + 1);
        }
        cases.push((cfg, sc.initial.clone(), sc.targets[0]));
    }
    for (cfg, current, target) in cases {
        let mut eager = cfg.clone();
        eager.lazy_rows = false;
        let req = SolveRequest {
            current: current.clone(),
            target,
            free: current.len(),
        };
        let (a, b) = (plan(&cfg, &req), plan(&eager, &req));
        assert_eq!(a.configuration, b.configuration);
        assert_eq!(a.cost.to_bits(), b.cost.to_bits());
        let (a, b) = (
            plan_replan(&cfg, &current, target),
            plan_replan(&eager, &current, target),
        );
        assert_eq!(a.configuration, b.configuration);
        assert_eq!(a.free, b.free);
    }
}

#[test]
fn thesis_known_target1_from_the_initial_chain() {
    let cfg = thesis_cfg();
    let r = first_solution();
    assert_on_target(&cfg, &r, v(11.5, 8.5));
    assert_eq!(r.free, 3);
    // The leader sits at alpha/beta-balanced distance from the target: well within 1 cm.
    assert!(r.leader_error < 0.01, "{}", r.leader_error);
}

#[test]
fn a_local_solve_from_the_initial_chain_stops_short_of_target1() {
    // The multimodality the multi-start exists for (docs/planner.md).
    let cfg = thesis_cfg();
    let req = SolveRequest {
        current: initial(),
        target: v(11.5, 8.5),
        free: 3,
    };
    let local = solve_from(&cfg, &req, &initial());
    assert!(local.feasible);
    assert!(local.leader_error > 0.4, "{}", local.leader_error);
    assert!(local.cost > 4.0 * first_solution().cost);
}

#[test]
fn thesis_known_target2_from_the_first_solution() {
    let cfg = thesis_cfg();
    let first = first_solution();
    let r = plan(
        &cfg,
        &SolveRequest {
            current: first.configuration.clone(),
            target: v(14.0, 6.0),
            free: 3,
        },
    );
    assert_on_target(&cfg, &r, v(14.0, 6.0));
    let rr = plan_replan(&cfg, &first.configuration, v(14.0, 6.0));
    assert_on_target(&cfg, &rr, v(14.0, 6.0));
    // Held drones are copied bit for bit.
    for i in rr.free..3 {
        assert_eq!(rr.configuration[i], first.configuration[i]);
    }
}

#[test]
fn section_4_2_target1() {
    let cfg = thesis_cfg();
    let r = plan(
        &cfg,
        &SolveRequest {
            current: initial_42(),
            target: v(1.0, 14.0),
            free: 3,
        },
    );
    assert_on_target(&cfg, &r, v(1.0, 14.0));
}

#[test]
fn scale_factor_reading_of_delta_would_reject_target1() {
    // (3.10) with (1 + delta)^2 = 4 asks (X/a)^2 + (Y/b)^2 >= 4; obstacle 3 gives 3.24 at
    // (11.5, 8.5), which is 2 m from it in metres (docs/planner.md).
    let e = thesis_world()[2];
    let t = v(11.5, 8.5);
    assert!((e.implicit(t) - 3.24).abs() < 1e-9);
    assert!((e.signed_distance(t) - 2.0).abs() < 1e-9);
}

#[test]
fn target_beyond_reach_is_infeasible() {
    let cfg = thesis_cfg();
    let r = plan(
        &cfg,
        &SolveRequest {
            current: initial(),
            target: v(30.0, 0.0),
            free: 3,
        },
    );
    let PlanStatus::Infeasible { violated } = &r.status else {
        panic!("{r:?}")
    };
    assert!(
        violated
            .iter()
            .any(|m| m.to_string().contains("beyond 3 x 8 = 24 m")),
        "{violated:?}"
    );
    assert!(!r.reached);
    assert_eq!(r.starts_tried, 0);
    let rr = plan_replan(&cfg, &initial(), v(30.0, 0.0));
    assert!(matches!(rr.status, PlanStatus::Infeasible { .. }));
    assert_eq!(rr.free, 3);
}

#[test]
fn target_inside_a_known_obstacle_is_infeasible() {
    let cfg = thesis_cfg();
    let r = plan(
        &cfg,
        &SolveRequest {
            current: initial(),
            target: v(3.5, 3.0),
            free: 3,
        },
    );
    assert_eq!(
        r.status,
        PlanStatus::Infeasible {
            violated: vec![Violation::TargetInside {
                target: v(3.5, 3.0),
                obstacle: 1
            }]
        }
    );
    assert_eq!(
        r.status.to_string(),
        r#"Infeasible { violated: ["target (3.5, 3) is inside obstacle 1"] }"#
    );
    // Too close, not inside: 0.5 m from obstacle 1's right vertex (5, 3).
    let r = plan(
        &cfg,
        &SolveRequest {
            current: initial(),
            target: v(5.5, 3.0),
            free: 3,
        },
    );
    let PlanStatus::Infeasible { violated } = &r.status else {
        panic!("{r:?}")
    };
    assert_eq!(
        texts(violated),
        vec!["target (5.5, 3) is within 0.500 m of obstacle 1 (need 1)"]
    );
}

#[test]
fn replanning_moves_only_the_leader_when_that_suffices() {
    let cfg = thesis_cfg();
    let first = first_solution();
    let target = v(11.0, 9.0);
    let r = plan_replan(&cfg, &first.configuration, target);
    assert_on_target(&cfg, &r, target);
    assert_eq!(r.free, 1);
    assert_eq!(r.configuration[1..], first.configuration[1..]);
    for i in 1..3 {
        assert_eq!(
            r.configuration[i].x.to_bits(),
            first.configuration[i].x.to_bits()
        );
        assert_eq!(
            r.configuration[i].y.to_bits(),
            first.configuration[i].y.to_bits()
        );
    }
}

#[test]
fn replanning_increases_nf_when_the_leader_alone_cannot_reach() {
    let cfg = thesis_cfg();
    let first = first_solution();
    // Beyond one tether (8 m) from drone 2.
    let target = v(18.0, 9.0);
    assert!((target - first.configuration[1]).norm() > 8.0);
    let one = plan(
        &cfg,
        &SolveRequest {
            current: first.configuration.clone(),
            target,
            free: 1,
        },
    );
    assert!(matches!(one.status, PlanStatus::Infeasible { .. }));
    let r = plan_replan(&cfg, &first.configuration, target);
    assert_on_target(&cfg, &r, target);
    assert!(r.free >= 2);
    assert_eq!(r.configuration[r.free..], first.configuration[r.free..]);
}

/// `plan_replan` as it was before counts were deferred: every count solved in order.
fn replan_every_count(cfg: &PlannerConfig, current: &[Vec2], target: Vec2) -> SolveResult {
    let mut best: Option<SolveResult> = None;
    let mut last = None;
    for free in 1..=current.len() {
        let r = plan(
            cfg,
            &SolveRequest {
                current: current.to_vec(),
                target,
                free,
            },
        );
        if r.solved_on_target() {
            return r;
        }
        if !matches!(r.status, PlanStatus::Infeasible { .. })
            && best.as_ref().is_none_or(|b| r.cost < b.cost)
        {
            best = Some(r.clone());
        }
        last = Some(r);
    }
    best.or(last).expect("at least one drone")
}

#[test]
fn a_leader_that_cannot_reach_is_not_solved_and_the_replan_is_unchanged() {
    // Targets all around the first solution of thesis-known: the leader's tether to the
    // held drone 2 passes near an obstacle for some, not for others.
    let cfg = thesis_cfg();
    let first = first_solution();
    let (mut deferred, mut unsolved, mut solved_after) = (0, 0, 0);
    for i in 0..7 {
        for j in 0..6 {
            let target = v(4.0 + 2.0 * i as f64, 2.0 + 2.0 * j as f64);
            let req = SolveRequest {
                current: first.configuration.clone(),
                target,
                free: 1,
            };
            let cannot = leader_cannot_reach(&cfg, &req);
            if cannot {
                deferred += 1;
                // Sound: the solve it spares would not have put the leader on the target.
                assert!(!plan(&cfg, &req).solved_on_target(), "{target:?}");
            }
            let r = plan_replan(&cfg, &first.configuration, target);
            assert_eq!(
                r,
                replan_every_count(&cfg, &first.configuration, target),
                "{target:?}"
            );
            if cannot && r.solved_on_target() {
                solved_after += 1;
            }
            if !r.solved_on_target() {
                unsolved += 1;
            }
        }
    }
    assert!(deferred >= 3, "{deferred} deferred");
    assert!(solved_after >= 1, "no deferred count followed by a solve");
    assert!(
        unsolved >= 1,
        "every target solved: the fallback is not covered"
    );
    // Only NF = 1 with a held drone 2 is ever judged.
    let lone = SolveRequest {
        current: vec![v(2.0, 0.0)],
        target: v(8.0, 0.0),
        free: 1,
    };
    assert!(!leader_cannot_reach(&cfg, &lone));
}

#[test]
fn held_drones_that_violate_a_constraint_are_reported() {
    let cfg = thesis_cfg();
    // Drone 2 held 0.3 m from obstacle 1 (its top vertex is (3.5, 4)).
    let current = vec![v(3.5, 7.0), v(3.5, 4.3), v(1.0, 0.5)];
    let r = plan(
        &cfg,
        &SolveRequest {
            current: current.clone(),
            target: v(4.0, 9.0),
            free: 1,
        },
    );
    let PlanStatus::Infeasible { violated } = &r.status else {
        panic!("{r:?}")
    };
    assert!(
        violated
            .iter()
            .any(|m| m.held()
                && m.to_string() == "drone 2 within 0.300 m of obstacle 1 (need 1) (held)"),
        "{violated:?}"
    );
    // With every drone free the planner moves it away.
    let all = plan(
        &cfg,
        &SolveRequest {
            current,
            target: v(4.0, 9.0),
            free: 3,
        },
    );
    assert!(all.solved_on_target(), "{all:?}");
}

#[test]
fn malformed_requests_are_rejected_with_a_reason() {
    let cfg = thesis_cfg();
    let r = plan(
        &cfg,
        &SolveRequest {
            current: initial(),
            target: v(5.0, 0.0),
            free: 0,
        },
    );
    assert_eq!(
        r.status,
        PlanStatus::Infeasible {
            violated: vec![Violation::Free { free: 0, nd: 3 }]
        }
    );
    let r = plan(
        &cfg,
        &SolveRequest {
            current: Vec::new(),
            target: v(5.0, 0.0),
            free: 1,
        },
    );
    assert!(
        matches!(&r.status, PlanStatus::Infeasible { violated } if violated[0].to_string() == format!("Nd = 0 outside 1..={MAX_DRONES}"))
    );
    let r = plan(
        &cfg,
        &SolveRequest {
            current: initial(),
            target: v(f64::NAN, 0.0),
            free: 3,
        },
    );
    assert!(
        matches!(&r.status, PlanStatus::Infeasible { violated } if violated == &[Violation::NonFiniteRequest])
    );
}

#[test]
fn non_finite_configurations_fail_the_check() {
    let cfg = thesis_cfg();
    let mut c = first_solution().configuration;
    assert!(violations(&cfg, &c, 3).is_empty());
    c[1].y = f64::NAN;
    assert_eq!(
        texts(&violations(&cfg, &c, 3)),
        vec!["drone 2 has non-finite coordinates"]
    );
}

#[test]
fn the_leader_is_pinned_on_the_target_when_the_penalty_optimum_leaves_it_off() {
    // alpha = beta = 1 and no obstacles: (3.6)'s optimum is (4, 0), (2, 0), 2 m short of
    // (6, 0); the pinned phase puts the leader on it with the chain (6, 0), (3, 0).
    let mut cfg = PlannerConfig::new(&Params::default(), Vec2::zeros(), Vec::new());
    cfg.alpha = 1.0;
    cfg.beta = 1.0;
    let req = SolveRequest {
        current: vec![v(2.0, 1.0), v(1.0, 2.0)],
        target: v(6.0, 0.0),
        free: 2,
    };
    let (r, reports) = plan_with_report(&cfg, &req);
    let soft = reports
        .iter()
        .filter(|r| !r.pinned && r.feasible)
        .map(|r| r.leader_error)
        .fold(f64::INFINITY, f64::min);
    assert!((soft - 2.0).abs() < 1e-3, "{soft}");
    assert!(reports.iter().any(|r| r.pinned && r.feasible));
    assert_on_target(&cfg, &r, v(6.0, 0.0));
    assert!(
        (r.configuration[1] - v(3.0, 0.0)).norm() < 1e-3,
        "{:?}",
        r.configuration
    );
    // One drone: the pinned configuration is the target itself.
    let one = plan(
        &cfg,
        &SolveRequest {
            current: vec![v(2.0, 1.0)],
            target: v(6.0, 0.0),
            free: 1,
        },
    );
    assert_on_target(&cfg, &one, v(6.0, 0.0));
    assert_eq!(one.configuration[0], v(6.0, 0.0));
}

#[test]
fn section_4_2_occluding_case_target1_is_reached() {
    // Target (11, 8.5) of launch/scenarios/thesis-unknown-occluding.toml: every primary
    // start ends 0.15 m short; the shifted-corner fallback finds a cheaper configuration on
    // the target.
    let cfg = thesis_cfg();
    let req = SolveRequest {
        current: vec![v(0.5, 1.5), v(1.5, 0.0), v(3.0, 0.0)],
        target: v(11.0, 8.5),
        free: 3,
    };
    let (r, reports) = plan_with_report(&cfg, &req);
    assert_on_target(&cfg, &r, v(11.0, 8.5));
    let short = reports
        .iter()
        .filter(|p| p.feasible && p.leader_error > 0.1)
        .map(|p| p.cost)
        .fold(f64::INFINITY, f64::min);
    assert!(r.cost < short, "{} {short}", r.cost);
}

#[test]
fn one_drone() {
    let cfg = thesis_cfg();
    let target = v(-4.0, 3.0);
    let r = plan(
        &cfg,
        &SolveRequest {
            current: vec![v(2.0, 0.0)],
            target,
            free: 1,
        },
    );
    assert_on_target(&cfg, &r, target);
    let far = plan(
        &cfg,
        &SolveRequest {
            current: vec![v(2.0, 0.0)],
            target: v(-9.0, 0.0),
            free: 1,
        },
    );
    assert!(matches!(far.status, PlanStatus::Infeasible { .. }));
    let rr = plan_replan(&cfg, &[v(2.0, 0.0)], target);
    assert_eq!(rr, r);
}

#[test]
fn five_drones_through_a_lattice() {
    let cfg = PlannerConfig::new(&Params::default(), Vec2::zeros(), lattice_world(28.0));
    let target = v(24.5, 21.0);
    let r = plan(
        &cfg,
        &SolveRequest {
            current: folded_chain(5),
            target,
            free: 5,
        },
    );
    assert_on_target(&cfg, &r, target);
    assert_eq!(r.configuration.len(), 5);
}

#[test]
fn ten_drones_through_a_lattice() {
    let cfg = PlannerConfig::new(&Params::default(), Vec2::zeros(), lattice_world(49.0));
    let target = v(42.0, 38.5);
    let r = plan(
        &cfg,
        &SolveRequest {
            current: folded_chain(10),
            target,
            free: 10,
        },
    );
    assert_on_target(&cfg, &r, target);
}

#[test]
fn folded_chain_for_a_near_target() {
    // 5 m from the ground station with three tethers of at least 2 m: the chain must fold.
    let cfg = thesis_cfg();
    let target = v(-3.0, 4.0);
    let r = plan(
        &cfg,
        &SolveRequest {
            current: initial(),
            target,
            free: 3,
        },
    );
    assert_on_target(&cfg, &r, target);
}

#[test]
fn plans_are_deterministic() {
    let cfg = thesis_cfg();
    let req = SolveRequest {
        current: initial(),
        target: v(11.5, 8.5),
        free: 3,
    };
    let a = plan_with_report(&cfg, &req);
    let b = plan_with_report(&cfg, &req);
    assert_eq!(a, b);
    for (p, q) in a.0.configuration.iter().zip(&b.0.configuration) {
        assert_eq!(
            (p.x.to_bits(), p.y.to_bits()),
            (q.x.to_bits(), q.y.to_bits())
        );
    }
    assert_eq!(a.0.cost.to_bits(), b.0.cost.to_bits());
    let c = plan_replan(&cfg, &a.0.configuration, v(14.0, 6.0));
    let d = plan_replan(&cfg, &a.0.configuration, v(14.0, 6.0));
    assert_eq!(c, d);
}

#[test]
fn request_and_result_round_trip_through_json() {
    let req = SolveRequest {
        current: initial(),
        target: v(11.5, 8.5),
        free: 3,
    };
    let text = serde_json::to_string(&req).unwrap_or_default();
    assert!(text.contains("[3.0,0.0]"), "{text}");
    let back: Option<SolveRequest> = serde_json::from_str(&text).ok();
    assert_eq!(back.as_ref(), Some(&req));
    let r = plan(
        &thesis_cfg(),
        &SolveRequest {
            current: initial(),
            target: v(30.0, 0.0),
            free: 3,
        },
    );
    let text = serde_json::to_string(&r).unwrap_or_default();
    let back: Option<SolveResult> = serde_json::from_str(&text).ok();
    assert_eq!(back.as_ref(), Some(&r));
}

#[test]
fn from_scenario_numbers_obstacles_by_file_position() {
    let text = r#"
            name = "t"
            [chain]
            initial = [[3.0, 0.0]]
            [mission]
            targets = [[5.0, 5.0]]
            [[obstacle]]
            center = [20.0, 20.0]
            semi_axes = [1.0, 1.0]
            known = false
            [[obstacle]]
            center = [3.5, 3.0]
            semi_axes = [1.5, 1.0]
        "#;
    let Ok(s) = Scenario::from_toml_str(text, "t.toml") else {
        panic!("scenario did not parse")
    };
    let cfg = PlannerConfig::from_scenario(&s);
    assert_eq!(cfg.obstacles.len(), 1);
    assert_eq!(cfg.obstacle_ids, vec![2]);
    let r = plan(
        &cfg,
        &SolveRequest {
            current: s.initial.clone(),
            target: v(3.5, 3.0),
            free: 1,
        },
    );
    assert_eq!(
        r.status,
        PlanStatus::Infeasible {
            violated: vec![Violation::TargetInside {
                target: v(3.5, 3.0),
                obstacle: 2
            }]
        }
    );
}

#[test]
fn segment_gradient_matches_finite_differences() {
    // Apart and crossing, every ellipse of table 4.1 (the crossing measure is smooth where
    // the segment misses the centre).
    let world = thesis_world();
    let h = 1e-6;
    for e in &world {
        for i in 0..60 {
            let a = v(-2.0 + 0.37 * i as f64, 1.0 + 0.29 * ((i * 7) % 13) as f64);
            let b = v(12.0 - 0.21 * i as f64, 9.0 - 0.41 * ((i * 3) % 11) as f64);
            let c = segment_ellipse_closest(e, a, b);
            let f = |a: Vec2, b: Vec2| segment_ellipse_closest(e, a, b).distance;
            let fd = |da: Vec2, db: Vec2| (f(a + da, b + db) - f(a - da, b - db)) / (2.0 * h);
            let ga = v(fd(v(h, 0.0), Vec2::zeros()), fd(v(0.0, h), Vec2::zeros()));
            let gb = v(fd(Vec2::zeros(), v(h, 0.0)), fd(Vec2::zeros(), v(0.0, h)));
            assert!(
                (ga - (1.0 - c.t) * c.normal).norm() < 1e-5,
                "{a:?} {b:?} {c:?} {ga:?}"
            );
            assert!(
                (gb - c.t * c.normal).norm() < 1e-5,
                "{a:?} {b:?} {c:?} {gb:?}"
            );
            if c.distance > 0.0 {
                assert!((c.distance - e.segment_distance(a, b)).abs() < 1e-9);
            } else {
                assert!(e.segment_intersects(a, b));
            }
        }
    }
}

#[test]
fn segment_measure_is_continuous_at_contact() {
    // A horizontal segment sliding down onto the top of a circle of radius 2: the
    // distance goes through 0 with slope 1 on both sides.
    let e = Ellipse::new(Vec2::zeros(), 2.0, 2.0, 0.3);
    for &y in &[2.0 + 1e-7, 2.0, 2.0 - 1e-7] {
        let c = segment_ellipse_closest(&e, v(-3.0, y), v(3.0, y));
        assert!((c.distance - (y - 2.0)).abs() < 1e-9, "{y} {c:?}");
    }
}
