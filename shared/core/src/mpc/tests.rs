use super::*;
use crate::geometry::ConvexPolygon;

fn square(c: Vec2, r: f64) -> ConvexPolygon {
    ConvexPolygon::from_ccw(vec![
        c + Vec2::new(-r, -r),
        c + Vec2::new(r, -r),
        c + Vec2::new(r, r),
        c + Vec2::new(-r, r),
    ])
}

fn cfg(nd: usize) -> MpcConfig {
    MpcConfig {
        nd,
        horizon: 5,
        ts: 0.5,
        model: DroneModel::new(1.0, 4.0),
        substeps: 50,
        v_max: 1.0,
        a_max: 2.0,
        d_min: 1.5,
        tether_max: 100.0,
        q_weight: 1.0,
        tu_weight: 0.5,
        // Far away, so that the drone-Nd-to-GS distance bound plays no part.
        ground_station: Vec2::new(-50.0, 0.0),
        margin: 1e-5,
        // Between two samples a trajectory leaves the chord between them by at most
        // a_max ts^2 / 8 (6.25 cm with table 4.2): predicted positions that keep this much
        // room inside their polygons keep the next tick's exactly constrained interval
        // inside too, without constraining instants between the samples.
        predicted_margin: 2.0 * 0.5 * 0.5 / 8.0,
        d_margin: 0.0,
        tether_margin: 0.0,
        velocity_noise: 0.0,
        position_noise: 0.0,
        inner_samples: 0,
        gs_keep_out: 0.71,
        condensed: true,
        lazy_far_pairs_from: 10,
        own_solver_from: 8,
    }
}

/// Simulates one tick at the substeps and checks every bound and polygon.
fn check_tick(mpc: &Mpc, states: &[DroneState], refs: &[Vec2], polys: &[ConvexPolygon]) {
    let c = mpc.config();
    for (i, s) in states.iter().enumerate() {
        for (fs, gs) in &mpc.sub {
            let x = fs * s.to_vector() + gs * nalgebra::Vector2::new(refs[i].x, refs[i].y);
            let st = DroneState::from_vector(&x);
            let a = c.model.acceleration(&st, refs[i]);
            assert!(st.v.x.abs() <= c.v_max + 1e-6 && st.v.y.abs() <= c.v_max + 1e-6);
            assert!(
                a.x.abs() <= c.a_max + 1e-6 && a.y.abs() <= c.a_max + 1e-6,
                "{a:?}"
            );
            for t in incident_tethers(i).filter(|&t| t < c.nd) {
                assert!(
                    polys[t].contains(st.p, 1e-6),
                    "drone {i} leaves polygon {t}"
                );
            }
        }
    }
}

/// Flies `s` for `ticks` closed-loop ticks towards `goals` in `polys` on the exact model,
/// checking every tick ([`check_tick`]); returns the states after each tick.
fn fly(
    mpc: &mut Mpc,
    s: &mut [DroneState],
    goals: &[Vec2],
    polys: &[ConvexPolygon],
    ticks: usize,
) -> Vec<Vec<DroneState>> {
    let d = mpc.config().model.discretize(mpc.config().ts);
    (0..ticks)
        .map(|_| {
            let out = mpc.step(&MpcInput {
                states: s,
                goals,
                polygons: polys,
                insets: &[],
            });
            check_tick(mpc, s, &out.references, polys);
            for (x, r) in s.iter_mut().zip(&out.references) {
                *x = d.step(x, *r);
            }
            s.to_vec()
        })
        .collect()
}

#[test]
fn condensed_and_sparse_programs_agree() {
    let mut c = cfg(2);
    c.ground_station = Vec2::new(-3.0, 0.0);
    c.tether_max = 8.0;
    let s = vec![
        DroneState {
            p: Vec2::new(1.0, 0.5),
            v: Vec2::new(0.3, -0.2),
        },
        DroneState {
            p: Vec2::new(-1.0, 0.0),
            v: Vec2::zeros(),
        },
    ];
    let goal = [Vec2::new(2.5, 2.0), Vec2::new(0.5, 1.0)];
    let polys = [
        square(Vec2::new(0.5, 0.5), 2.2),
        square(Vec2::new(-1.0, 0.0), 2.5),
    ];
    let mut sparse_cfg = c.clone();
    sparse_cfg.condensed = false;
    let a = Mpc::new(c).step(&MpcInput {
        states: &s,
        goals: &goal,
        polygons: &polys,
        insets: &[],
    });
    let b = Mpc::new(sparse_cfg).step(&MpcInput {
        states: &s,
        goals: &goal,
        polygons: &polys,
        insets: &[],
    });
    assert_eq!(a.outcome, MpcOutcome::Solved);
    assert_eq!(b.outcome, MpcOutcome::Solved);
    for (ua, ub) in a.plan.inputs.iter().zip(&b.plan.inputs) {
        for (x, y) in ua.iter().zip(ub) {
            assert!(
                (x[0] - y[0]).abs() < 1e-4 && (x[1] - y[1]).abs() < 1e-4,
                "{x:?} {y:?}"
            );
        }
    }
}

#[test]
fn reused_solver_matches_a_fresh_one() {
    // Two drones flying past polygon edges: the solver of the previous tick is reused
    // whenever the pattern is unchanged, and every plan equals a fresh solver's, bit for bit.
    let mut c = cfg(2);
    c.condensed = false;
    c.ground_station = Vec2::new(-3.0, 0.0);
    c.tether_max = 8.0;
    let mut mpc = Mpc::new(c);
    let mut s = vec![
        DroneState::at_rest(Vec2::new(1.0, 0.5)),
        DroneState::at_rest(Vec2::new(-1.0, 0.0)),
    ];
    let goal = [Vec2::new(6.0, 3.0), Vec2::new(3.0, 1.0)];
    let d = mpc.config().model.discretize(0.5);
    for k in 0..25 {
        // The polygons move with the chain, so their edges' values change every tick.
        let shift = Vec2::new(0.15 * k as f64, 0.05 * k as f64);
        let polys = [
            square(Vec2::new(1.5, 1.0) + shift, 2.6),
            square(Vec2::new(-0.5, 0.5) + shift, 2.8),
        ];
        let input = MpcInput {
            states: &s,
            goals: &goal,
            polygons: &polys,
            insets: &[],
        };
        // A clone has no solver: it sets one up from scratch.
        let mut fresh = mpc.clone();
        let before = mpc.solver_counters().setups;
        let a = mpc.step(&input);
        let b = fresh.step(&input);
        assert_eq!(a.outcome, MpcOutcome::Solved, "{}", a.status);
        assert_eq!(b.outcome, MpcOutcome::Solved);
        assert_eq!(fresh.solver_counters().setups, before + 1);
        // Bit for bit: the reused solver starts from Clarabel's default point as a fresh one
        // does, on the same data (the byte-identity of the recorded runs rests on this).
        assert_eq!(a.plan, b.plan, "tick {k}");
        assert_eq!(a.references, b.references, "tick {k}");
        for i in 0..2 {
            s[i] = d.step(&s[i], a.references[i]);
        }
    }
    let w = mpc.solver_counters();
    assert_eq!(w.solves, 25);
    assert!(w.setups < 10, "{w:?}");
}

#[test]
fn csc_fill_matches_clarabel_triplets() {
    // Two blocks, unsorted columns within rows, a repeated entry and an empty row.
    let mut top = Rows::default();
    top.push(&[(3, 1.0), (0, -2.0)], 1.0);
    top.push(&[], 2.0);
    top.push(&[(1, 0.0), (3, 4.0), (1, 0.5)], 3.0);
    let mut bottom = Rows::default();
    bottom.push(&[(2, 7.0), (0, 1.5)], -1.0);
    let mut csc = Csc::default();
    let mut b = Vec::new();
    csc.fill(&[&top, &bottom], 4, &mut b);
    let (mut ti, mut tj, mut tv) = (Vec::new(), Vec::new(), Vec::new());
    for (off, rows) in [(0, &top), (3, &bottom)] {
        for k in 0..rows.i.len() {
            ti.push(rows.i[k] + off);
            tj.push(rows.j[k]);
            tv.push(rows.v[k]);
        }
    }
    let want = CscMatrix::new_from_triplets(4, 4, ti, tj, tv);
    assert_eq!((csc.m, csc.n), (4, 4));
    assert_eq!(csc.colptr, want.colptr);
    assert_eq!(csc.rowval, want.rowval);
    assert_eq!(csc.nzval, want.nzval);
    assert_eq!(b, vec![1.0, 2.0, 3.0, -1.0]);
}

#[test]
fn reservations_grow_at_once_and_shrink_slowly() {
    let mut r = Reservation::default();
    assert_eq!(reserve_rows(&mut r, 10), 10 + PAD_HEADROOM);
    // Within the reservation: unchanged.
    assert_eq!(reserve_rows(&mut r, 11), 10 + PAD_HEADROOM);
    assert_eq!(reserve_rows(&mut r, 10 + PAD_HEADROOM), 10 + PAD_HEADROOM);
    // Beyond it: grows at once.
    assert_eq!(reserve_rows(&mut r, 14), 14 + PAD_HEADROOM);
    // Far below it: shrinks only after PAD_PATIENCE solves in a row.
    for _ in 1..PAD_PATIENCE {
        assert_eq!(reserve_rows(&mut r, 2), 14 + PAD_HEADROOM);
    }
    assert_eq!(reserve_rows(&mut r, 2), 2 + PAD_HEADROOM);
}

#[test]
fn incident_tethers_follow_the_numbering() {
    assert_eq!(incident_tethers(0).collect::<Vec<_>>(), vec![0]);
    assert_eq!(incident_tethers(2).collect::<Vec<_>>(), vec![1, 2]);
}

#[test]
fn single_drone_reaches_goal_within_bounds() {
    let mut mpc = Mpc::new(cfg(1));
    let mut s = vec![DroneState::at_rest(Vec2::new(1.0, 0.0))];
    let goal = [Vec2::new(4.0, 2.0)];
    let polys = [square(Vec2::new(2.0, 1.0), 4.0)];
    let d = mpc.config().model.discretize(0.5);
    for _ in 0..40 {
        let out = mpc.step(&MpcInput {
            states: &s,
            goals: &goal,
            polygons: &polys,
            insets: &[],
        });
        assert_eq!(out.outcome, MpcOutcome::Solved, "{}", out.status);
        check_tick(&mpc, &s, &out.references, &polys);
        s[0] = d.step(&s[0], out.references[0]);
    }
    assert!((s[0].p - goal[0]).norm() < 1e-3, "{:?}", s[0]);
    assert!(s[0].v.norm() < 1e-3);
}

#[test]
fn polygon_wall_is_never_crossed() {
    // Goal outside the polygon: the drone must stop at the wall, never beyond, at every substep.
    let mut mpc = Mpc::new(cfg(1));
    let mut s = vec![DroneState::at_rest(Vec2::new(0.0, 0.0))];
    let goal = [Vec2::new(10.0, 0.0)];
    let polys = [square(Vec2::zeros(), 2.0)];
    let d = mpc.config().model.discretize(0.5);
    for _ in 0..30 {
        let out = mpc.step(&MpcInput {
            states: &s,
            goals: &goal,
            polygons: &polys,
            insets: &[],
        });
        assert_eq!(
            out.outcome,
            MpcOutcome::Solved,
            "{} at {:?}",
            out.status,
            s[0]
        );
        check_tick(&mpc, &s, &out.references, &polys);
        s[0] = d.step(&s[0], out.references[0]);
    }
    assert!(s[0].p.x <= 2.0 + 1e-6 && s[0].p.x > 1.9, "{:?}", s[0]);
}

#[test]
fn consecutive_drones_keep_d_min_and_tether() {
    // Two drones whose goals swap: the linearised constraint must keep them 1.5 m apart.
    let mut c = cfg(2);
    c.ground_station = Vec2::new(-3.0, 0.0);
    c.tether_max = 8.0;
    let mut mpc = Mpc::new(c);
    let mut s = vec![
        DroneState::at_rest(Vec2::new(1.0, 0.0)),
        DroneState::at_rest(Vec2::new(-1.0, 0.0)),
    ];
    let goal = [Vec2::new(-1.0, 0.0), Vec2::new(1.0, 0.0)];
    let polys = [square(Vec2::zeros(), 5.0), square(Vec2::zeros(), 5.0)];
    let mut min_dist = f64::INFINITY;
    for t in fly(&mut mpc, &mut s, &goal, &polys, 40) {
        min_dist = min_dist.min((t[0].p - t[1].p).norm());
        assert!((t[1].p - Vec2::new(-3.0, 0.0)).norm() <= 8.0 + 1e-6);
    }
    assert!(min_dist >= 1.5 - 1e-6, "{min_dist}");
}

#[test]
fn drones_that_are_not_tethered_to_each_other_keep_d_min_too() {
    // A folded chain (the case of sweep seed 9, Nd 5, scenario 3): drone 3's goal is on
    // drone 1, drone 2 off to the side, and drone 1 held on its goal. Without rows between
    // drones 1 and 3 they meet (0.002 m in that run); with them they stay d_min apart.
    let gs = Vec2::new(-2.5, 2.3);
    let mut c = cfg(3);
    c.ground_station = gs;
    c.tether_max = 8.0;
    let mut mpc = Mpc::new(c);
    let mut s = vec![
        DroneState::at_rest(Vec2::new(0.0, 0.0)),
        DroneState::at_rest(Vec2::new(-1.5, 1.0)),
        DroneState::at_rest(Vec2::new(0.0, 3.0)),
    ];
    let goal = [
        Vec2::new(0.0, 0.0),
        Vec2::new(-1.5, 1.0),
        Vec2::new(0.0, 0.0),
    ];
    let polys = [
        square(Vec2::zeros(), 6.0),
        square(Vec2::zeros(), 6.0),
        square(Vec2::zeros(), 6.0),
    ];
    let d13 = fly(&mut mpc, &mut s, &goal, &polys, 40)
        .iter()
        .map(|t| (t[0].p - t[2].p).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(d13 >= 1.5 - 1e-6, "drones 1 and 3: {d13}");
    assert!(
        d13 <= 1.5 + 0.05,
        "drone 3 not driven to d_min from drone 1: {d13}"
    );
}

#[test]
fn far_pairs_by_constraint_generation_give_the_whole_programs_plan() {
    // A folded chain of five: drones 3 and 5 sent onto drones 1 and 3, so rows between drones
    // that are not neighbours bind. At every tick the plan solved by constraint generation on
    // those pairs has the objective of the program with every pair (to the solver's
    // tolerance), keeps every pair d_min apart at its samples, and some tick needed a far pair.
    let gs = Vec2::new(-3.0, 4.0);
    let mut c = cfg(5);
    c.ground_station = gs;
    c.tether_max = 8.0;
    c.condensed = false;
    c.lazy_far_pairs_from = 1;
    let mut mpc = Mpc::new(c);
    mpc.capture_programs(true);
    let mut s = vec![
        DroneState::at_rest(Vec2::new(0.0, 0.0)),
        DroneState::at_rest(Vec2::new(-1.5, 1.0)),
        DroneState::at_rest(Vec2::new(0.0, 2.0)),
        DroneState::at_rest(Vec2::new(-1.5, 3.0)),
        DroneState::at_rest(Vec2::new(0.0, 4.0)),
    ];
    let goal = [
        Vec2::new(0.0, 0.0),
        Vec2::new(-1.5, 1.0),
        Vec2::new(0.0, 0.0),
        Vec2::new(-1.5, 3.0),
        Vec2::new(0.0, 2.0),
    ];
    let polys: Vec<ConvexPolygon> = (0..5).map(|_| square(Vec2::zeros(), 7.0)).collect();
    let d = mpc.config().model.discretize(0.5);
    let (mut seeded, mut extra) = (0, 0);
    for _ in 0..30 {
        let input = MpcInput {
            states: &s,
            goals: &goal,
            polygons: &polys,
            insets: &[],
        };
        let mut whole = mpc.clone();
        whole.cfg.lazy_far_pairs_from = usize::MAX;
        let before = mpc.solver_counters().solves;
        let a = mpc.step(&input);
        extra += mpc.solver_counters().solves - before - 1;
        seeded += usize::from(!mpc.far_seed.is_empty());
        let b = whole.step(&input);
        assert_eq!(a.outcome, MpcOutcome::Solved, "{}", a.status);
        assert_eq!(b.outcome, MpcOutcome::Solved);
        let (oa, ob) = (
            mpc.take_captured().last().expect("captured").objective,
            whole.take_captured().last().expect("captured").objective,
        );
        // The bound for "the same answer": the objective within 1e-6 relative (measured
        // up to 4e-7 here; the references then agree to 1e-3 m).
        assert!(
            ((oa - ob) / ob.abs()).abs() <= 1e-6,
            "objective {oa} against {ob}"
        );
        for j in 1..=5 {
            for i in 0..5 {
                for k in i + 2..5 {
                    let dist = (a.plan.position(j, i) - a.plan.position(j, k)).norm();
                    assert!(
                        dist >= 1.5 - 1e-6,
                        "drones {i} and {k} at sample {j}: {dist}"
                    );
                }
            }
        }
        for (x, r) in s.iter_mut().zip(&a.references) {
            *x = d.step(x, *r);
        }
    }
    assert!(seeded > 0, "no far pair was ever near its bound");
    println!("far pairs: {seeded} ticks seeded, {extra} programs solved again");
}

#[test]
fn the_own_solver_gives_clarabels_plan_on_a_folded_chain_of_ten() {
    // Ten drones in a zigzag whose goals fold the chain (far pairs bind, tethers near
    // tether_max get their cones): the MPC's own interior-point method solves the programs
    // (Clarabel decides what it does not), to Clarabel's objective within
    // 1e-6 relative, with the same first references to a millimetre, and its plan keeps every
    // pair d_min apart at its samples.
    let gs = Vec2::new(-1.0, 9.5);
    let mut c = cfg(10);
    c.ground_station = gs;
    c.tether_max = 1.9;
    c.condensed = false;
    assert!(c.nd >= c.own_solver_from);
    let mut mpc = Mpc::new(c);
    mpc.capture_programs(true);
    let mut s: Vec<DroneState> = (0..10)
        .map(|i| DroneState::at_rest(Vec2::new(if i % 2 == 0 { 0.0 } else { -1.0 }, i as f64)))
        .collect();
    let goal: Vec<Vec2> = (0..10)
        .map(|i| Vec2::new(if i % 2 == 0 { 0.6 } else { -1.6 }, 0.7 * i as f64))
        .collect();
    let polys: Vec<ConvexPolygon> = (0..10).map(|_| square(Vec2::new(0.0, 5.0), 8.0)).collect();
    let d = mpc.config().model.discretize(0.5);
    let mut own = 0;
    for _ in 0..25 {
        let input = MpcInput {
            states: &s,
            goals: &goal,
            polygons: &polys,
            insets: &[],
        };
        let mut reference = mpc.clone();
        reference.cfg.own_solver_from = usize::MAX;
        let a = mpc.step(&input);
        let b = reference.step(&input);
        assert_eq!(a.outcome, MpcOutcome::Solved, "{}", a.status);
        assert_eq!(b.outcome, MpcOutcome::Solved, "{}", b.status);
        let pa = mpc.take_captured().pop().expect("captured");
        let pb = reference.take_captured().pop().expect("captured");
        own += usize::from(pa.status.contains("own"));
        assert!(!pb.status.contains("own"));
        let (oa, ob) = (pa.objective, pb.objective);
        assert!(
            ((oa - ob) / ob.abs().max(1.0)).abs() <= 1e-6,
            "objective {oa} against Clarabel's {ob}"
        );
        for (ra, rb) in a.references.iter().zip(&b.references) {
            assert!((ra - rb).norm() <= 1e-3, "{ra:?} against {rb:?}");
        }
        for j in 1..=5 {
            for i in 0..10 {
                for k in i + 1..10 {
                    let dist = (a.plan.position(j, i) - a.plan.position(j, k)).norm();
                    assert!(
                        dist >= 1.5 - 1e-6,
                        "drones {i} and {k} at sample {j}: {dist}"
                    );
                }
            }
        }
        for (x, r) in s.iter_mut().zip(&a.references) {
            *x = d.step(x, *r);
        }
    }
    // On this chain, tethers held at their cones tick after tick, the own method gives 3 of
    // the 25 programs up (Clarabel solves them, to the same plan as the reference's).
    assert!(own >= 20, "the own solver solved {own} of 25 programs");
}

#[test]
fn the_own_solver_hands_an_infeasible_program_to_clarabel() {
    // x >= 1 and x <= 0: no solution; the own method returns none (it certifies nothing),
    // and so does a padding row 0 <= -1.
    let prog = |rows: Vec<(usize, usize, f64)>, b: Vec<f64>| ConicProgram {
        n: 1,
        m: b.len(),
        p: vec![(0, 0, 1.0)],
        q: vec![0.0],
        a: rows,
        b,
        zero: 0,
        nonneg: 2,
        ..ConicProgram::default()
    };
    assert!(
        prog(vec![(0, 0, -1.0), (1, 0, 1.0)], vec![-1.0, 0.0])
            .solve_ipm()
            .is_none()
    );
    assert!(
        prog(vec![(0, 0, 1.0)], vec![2.0, -1.0])
            .solve_ipm()
            .is_none()
    );
    // Feasible: x >= 1 (and a padding row 0 <= 1): x = 1.
    let (x, _) = prog(vec![(0, 0, -1.0)], vec![-1.0, 1.0])
        .solve_ipm()
        .expect("solved");
    assert!((x[0] - 1.0).abs() <= 1e-6, "{x:?}");
}

#[test]
fn every_drone_keeps_out_of_the_ground_station() {
    // Drone 1 of two, sent onto the GS: it stops `gs_keep_out` from it (drone 2, the
    // GS tether's end, keeps d_min as before). In sweep-s9-d5-0003 drone 4 of 5 flew
    // 0.17 m from the GS.
    let gs = Vec2::new(0.0, 0.0);
    let mut c = cfg(2);
    c.ground_station = gs;
    let keep = c.gs_keep_out;
    let mut mpc = Mpc::new(c);
    let mut s = vec![
        DroneState::at_rest(Vec2::new(2.0, 2.0)),
        DroneState::at_rest(Vec2::new(3.0, -1.0)),
    ];
    let goal = [gs, Vec2::new(3.0, -1.0)];
    let polys = [square(Vec2::zeros(), 6.0), square(Vec2::zeros(), 6.0)];
    let nearest = fly(&mut mpc, &mut s, &goal, &polys, 40)
        .iter()
        .map(|t| (t[0].p - gs).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(nearest >= keep - 1e-6, "{nearest} < {keep}");
    assert!((s[0].p - gs).norm() <= keep + 0.05, "{:?}", s[0].p);
}

/// A start faster than the velocity bound (the tethered plant's pull took the truth past it):
/// the interval keeps the acceleration bound and brings the speed down, instead of keeping the
/// acceleration alone (with `v_max = 0.5` on the tethered plant a reference then drove a
/// drone from 0.451 to 0.5146 m/s).
#[test]
fn a_start_beyond_the_velocity_bound_is_slowed_not_left_free() {
    let mpc = Mpc::new(cfg(1));
    let v_bound = mpc.cfg.v_max - mpc.cfg.margin;
    let s = DroneState {
        p: Vec2::zeros(),
        v: Vec2::new(v_bound + 0.06, 0.0),
    };
    let (lo, hi) = mpc.applied_interval(&s, 0);
    assert!(lo <= hi && lo.is_finite() && hi.is_finite(), "({lo}, {hi})");
    for u in [lo, 0.5 * (lo + hi), hi] {
        let mut last = f64::INFINITY;
        for (k, (fs, gs)) in mpc.sub.iter().enumerate() {
            let x = fs * s.to_vector() + gs * nalgebra::Vector2::new(u, 0.0);
            let at = DroneState {
                p: Vec2::new(x[0], x[1]),
                v: Vec2::new(x[2], x[3]),
            };
            let a = mpc.cfg.model.acceleration(&at, Vec2::new(u, 0.0));
            assert!(
                a.x.abs() <= mpc.cfg.a_max + 1e-9,
                "u {u}, substep {k}: a {}",
                a.x
            );
            assert!(
                x[2] <= s.v.x + 1e-9,
                "u {u}, substep {k}: v {} above the start's",
                x[2]
            );
            last = x[2];
        }
        assert!(
            last <= v_bound + 1e-9,
            "u {u}: the tick ends at {last}, above the bound"
        );
    }
    // The upper end is what the old fallback allowed: faster at the end of the tick.
    let free_hi = {
        let kvkp = mpc.cfg.model.k_vel * mpc.cfg.model.k_pos;
        (mpc.cfg.a_max - mpc.cfg.margin + mpc.cfg.model.k_vel * s.v.x) / kvkp
    };
    assert!(
        hi < free_hi - 0.1,
        "hi {hi} against the acceleration-only {free_hi}"
    );
}

/// A `d_min` below the distance at which two drones' discs can meet between two samples is
/// raised to it; the default is kept.
#[test]
fn a_d_min_that_lets_discs_meet_between_samples_is_raised_to_the_contact_floor() {
    use crate::scenario::Scenario;
    let text = "name = \"m\"\n[chain]\ninitial = [[1.0, 0.0], [3.0, 0.0]]\n[mission]\ntargets = [[2.0, 5.0]]\n";
    let Ok(mut s) = Scenario::from_toml_str(text, "m.toml") else {
        panic!("the scenario does not parse");
    };
    let floor = pair_contact_floor(&s.params);
    assert!(floor > 0.9 && floor < 1.0, "{floor}");
    assert_eq!(MpcConfig::from_scenario(&s).d_min, 1.5);
    s.params.d_min = 0.6;
    assert_eq!(MpcConfig::from_scenario(&s).d_min, floor);
    // A one-second tick: the floor passes the thesis's 1.5 m.
    s.params.d_min = 1.5;
    s.params.ts = 1.0;
    assert!(MpcConfig::from_scenario(&s).d_min > 1.7);
}

#[test]
fn robust_margins_follow_the_plant() {
    use crate::scenario::{PlantModel, Scenario};
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../launch/scenarios/thesis-known.toml"
    ))
    .unwrap_or_default();
    let Ok(mut s) = Scenario::from_toml_str(&text, "thesis-known.toml") else {
        panic!("thesis-known.toml does not parse");
    };
    // The exact, noise-free plant: no margin, the thesis's bounds as they are.
    assert_eq!(robust_margins(&s), RobustMargins::default());
    let c = MpcConfig::from_scenario(&s);
    assert_eq!((c.v_max, c.a_max, c.d_margin), (1.0, 2.0, 0.0));
    // Noise: 3 sigma of the estimate error.
    s.plant.state_noise_std = 0.02;
    s.plant.velocity_noise_std = 0.01;
    let m = robust_margins(&s);
    // The velocity: the largest the free response of (2.11) to both errors gets over time,
    // above the position error's 0.736 x 0.06 (at t = ts) and below it plus 0.03.
    let model = DroneModel::from_params(&s.params);
    assert_eq!(m.v, model.velocity_error_bound(0.06, 0.03));
    assert!(
        m.v > 0.06 * 2.0 / std::f64::consts::E && m.v < 0.06 * 0.736 + 0.03,
        "{}",
        m.v
    );
    assert!((m.a - 4.0 * (0.06 + 0.03)).abs() < 1e-12);
    assert!((m.d - 0.06 * SQRT_2).abs() < 1e-12);
    // The tethered plant adds one tether's pull.
    s.plant.model = PlantModel::Tethered;
    let t = robust_margins(&s);
    let pull = 0.5 / 1.5;
    assert!((t.a - m.a - pull).abs() < 1e-12);
    assert!((t.d - m.d - 0.5 * pull * 0.25).abs() < 1e-12);
    assert!((t.v - m.v - TETHERED_V_ALLOWANCE).abs() < 1e-12);
    // A margin given in the file wins.
    s.params.a_margin = 0.1;
    assert_eq!(robust_margins(&s).a, 0.1);
    let c = MpcConfig::from_scenario(&s);
    assert!((c.a_max - 1.9).abs() < 1e-12);
}

/// Two drones on the x axis at `+-x`, flying apart at `v` each, and an MPC with
/// `tether_max` = 8 m and the GS far behind them.
fn receding_pair(x: f64, v: f64) -> (Mpc, Vec<DroneState>) {
    let mut c = cfg(2);
    c.tether_max = 8.0;
    c.ground_station = Vec2::new(-6.0, 0.0);
    pair_on_x(c, x, v)
}

/// An MPC of `c` and two drones on the x axis at `+-x`, flying apart at `v` each.
fn pair_on_x(c: MpcConfig, x: f64, v: f64) -> (Mpc, Vec<DroneState>) {
    let s = [1.0, -1.0]
        .iter()
        .map(|sign| DroneState {
            p: Vec2::new(sign * x, 0.0),
            v: Vec2::new(sign * v, 0.0),
        })
        .collect();
    (Mpc::new(c), s)
}

#[test]
fn a_tail_that_would_stretch_a_tether_is_filtered() {
    // Two drones 7.7 m apart moving apart at 0.5 m/s each, and a last plan whose next
    // reference pulls them further apart: applied as is, tether 1 would pass 8 m.
    let (mut mpc, s) = receding_pair(3.85, 0.5);
    let mut plan = hold_plan(&s, 5);
    plan.inputs[1] = vec![[4.3, 0.0], [-4.3, 0.0]];
    mpc.last_plan = Some(plan.clone());
    let raw = mpc.clamped(plan.shifted(), &s);
    let u: Vec<Vec2> = raw.inputs[0]
        .iter()
        .map(|r| Vec2::new(r[0], r[1]))
        .collect();
    assert!(
        !mpc.tethers_hold(&u, &s),
        "the raw tail must stretch the tether"
    );
    let out = mpc.fallback(&s);
    assert_eq!(out.outcome, MpcOutcome::Tail);
    assert_eq!(mpc.stats().filtered_ticks, 1);
    assert!(mpc.tethers_within(&out.references, &s));
    // Every substep: the tether within 8 m, and the velocity and acceleration bounds.
    for (fs, gs) in &mpc.sub {
        let at = |i: usize| {
            let r = out.references[i];
            DroneState::from_vector(
                &(fs * s[i].to_vector() + gs * nalgebra::Vector2::new(r.x, r.y)),
            )
        };
        let (a, b) = (at(0), at(1));
        assert!((a.p - b.p).norm() <= 8.0, "{a:?} {b:?}");
        for (st, r) in [(a, out.references[0]), (b, out.references[1])] {
            assert!(st.v.amax() <= 1.0 + 1e-6);
            assert!(mpc.config().model.acceleration(&st, r).amax() <= 2.0 + 1e-6);
        }
    }
    // The plan's states follow from the filtered reference.
    let next = &out.plan.states[1];
    let (fs, gs) = mpc.sub.last().expect("substeps");
    let r = out.references[0];
    let x = fs * s[0].to_vector() + gs * nalgebra::Vector2::new(r.x, r.y);
    assert!((next[0][0] - x[0]).abs() < 1e-9);
    // A tail that keeps the tethers is left alone.
    let calm = vec![
        DroneState::at_rest(Vec2::new(1.0, 0.0)),
        DroneState::at_rest(Vec2::new(-1.0, 0.0)),
    ];
    mpc.last_plan = Some(hold_plan(&calm, 5));
    let out = mpc.fallback(&calm);
    assert_eq!(mpc.stats().filtered_ticks, 1);
    assert_eq!(out.references, vec![calm[0].p, calm[1].p]);
}

#[test]
fn a_tail_that_would_bring_two_drones_within_d_min_is_filtered() {
    // Two drones 1.8 m apart closing at 0.4 m/s each, and a last plan whose next reference
    // pulls them together: applied as is, they would end the tick closer than d_min.
    let end_distance = |mpc: &Mpc, s: &[DroneState], u: &[Vec2]| {
        let (fs, gs) = mpc.sub.last().expect("substeps");
        let at = |i: usize| fs * s[i].to_vector() + gs * nalgebra::Vector2::new(u[i].x, u[i].y);
        let (a, b) = (at(0), at(1));
        (a[0] - b[0]).hypot(a[1] - b[1])
    };
    let first_reference = |plan: &Prediction| -> Vec<Vec2> {
        plan.inputs[0]
            .iter()
            .map(|r| Vec2::new(r[0], r[1]))
            .collect()
    };
    let (mut mpc, s) = receding_pair(0.9, -0.4);
    let mut plan = hold_plan(&s, 5);
    plan.inputs[1] = vec![[0.3, 0.0], [-0.3, 0.0]];
    mpc.last_plan = Some(plan.clone());
    let raw = first_reference(&mpc.clamped(plan.shifted(), &s));
    assert!(
        end_distance(&mpc, &s, &raw) < 1.5,
        "the raw tail must close in"
    );
    let out = mpc.fallback(&s);
    assert_eq!(mpc.stats().filtered_ticks, 1);
    let d = end_distance(&mpc, &s, &out.references);
    assert!(d >= 1.5 - 1e-6, "filtered: {d}");
    assert!(d <= 1.5 + 0.01, "the least move that keeps d_min: {d}");
    // Too fast to hold d_min within the tick: the least shortfall, with v and a held.
    let (mut mpc, s) = receding_pair(0.8, -0.95);
    let mut plan = hold_plan(&s, 5);
    plan.inputs[1] = vec![[0.0, 0.0], [0.0, 0.0]];
    mpc.last_plan = Some(plan.clone());
    let raw = first_reference(&mpc.clamped(plan.shifted(), &s));
    let raw_d = end_distance(&mpc, &s, &raw);
    let out = mpc.fallback(&s);
    let d = end_distance(&mpc, &s, &out.references);
    assert!(d < 1.5 && d > raw_d + 0.1, "raw {raw_d}, filtered {d}");
    for (fs, gs) in &mpc.sub {
        for i in 0..2 {
            let r = out.references[i];
            let st = DroneState::from_vector(
                &(fs * s[i].to_vector() + gs * nalgebra::Vector2::new(r.x, r.y)),
            );
            assert!(st.v.amax() <= 1.0 + 1e-6);
            assert!(mpc.config().model.acceleration(&st, r).amax() <= 2.0 + 1e-6);
        }
    }
}

#[test]
fn with_a_robust_margin_the_tail_keeps_d_min_plus_the_margin_in_the_estimate() {
    // The same closing pair with an estimate error: the distance the filter reads is the
    // estimate's, so the filter must keep `d_min + d_margin` of it, as the FHOCP's samples
    // do; `d_min` alone let a noisy pair's truth end a tick at 1.4994 m
    // (sweep-s7-d3-0005-tethered).
    let (mpc, s) = receding_pair(0.9, -0.4);
    let mut c = mpc.config().clone();
    c.d_margin = 0.1;
    let mut mpc = Mpc::new(c);
    let mut plan = hold_plan(&s, 5);
    plan.inputs[1] = vec![[0.3, 0.0], [-0.3, 0.0]];
    mpc.last_plan = Some(plan);
    let out = mpc.fallback(&s);
    assert_eq!(mpc.stats().filtered_ticks, 1);
    let (fs, gs) = mpc.sub.last().expect("substeps");
    let at = |i: usize| {
        let r = out.references[i];
        fs * s[i].to_vector() + gs * nalgebra::Vector2::new(r.x, r.y)
    };
    let (a, b) = (at(0), at(1));
    let d = (a[0] - b[0]).hypot(a[1] - b[1]);
    assert!(d >= 1.6 - 1e-6, "filtered: {d}");
    assert!(d <= 1.6 + 0.01, "the least move that keeps the margin: {d}");
}

#[test]
fn a_tail_that_would_leave_its_polygon_is_filtered() {
    // A drone 0.3 m from the edge x = 1 of its last feasible polygon, moving towards it at
    // 0.4 m/s, and a last plan whose next reference lies beyond the edge: applied as is
    // (clamped into the velocity and acceleration intervals), the drone would cross it.
    let mut mpc = Mpc::new(cfg(1));
    let s = vec![DroneState {
        p: Vec2::new(0.7, 0.0),
        v: Vec2::new(0.4, 0.0),
    }];
    let poly = vec![square(Vec2::zeros(), 1.0)];
    let mut plan = hold_plan(&s, 5);
    plan.inputs[1] = vec![[1.6, 0.0]];
    mpc.last_plan = Some(plan.clone());
    mpc.last_feasible = Some(poly.clone());
    let raw = mpc.clamped(plan.shifted(), &s);
    let u = vec![Vec2::new(raw.inputs[0][0][0], raw.inputs[0][0][1])];
    assert!(mpc.tethers_hold(&u, &s));
    assert!(
        !mpc.polygons_hold(&u, &s, Some(&poly)),
        "the raw tail must leave the polygon"
    );
    let out = mpc.fallback(&s);
    assert_eq!(out.outcome, MpcOutcome::Tail);
    assert_eq!(mpc.stats().filtered_ticks, 1);
    assert!(mpc.polygons_hold(&out.references, &s, Some(&poly)));
    for (fs, gs) in &mpc.sub {
        let r = out.references[0];
        let st = DroneState::from_vector(
            &(fs * s[0].to_vector() + gs * nalgebra::Vector2::new(r.x, r.y)),
        );
        assert!(st.p.x <= 1.0 + 1e-9, "{st:?}");
    }
}

#[test]
fn a_drone_that_cannot_be_held_in_its_polygon_brakes_hardest_and_keeps_its_tether() {
    // A drone 1 mm inside the edge y = 1 of its last feasible polygon, heading out at
    // 0.4 m/s (braking takes about 4 cm), tethered to a GS 7.96 m away, and a last plan
    // whose next reference pulls it 3 m along +x: no reference keeps it inside the edge.
    // Filtered, it brakes against the edge as hard as its intervals allow and the tether
    // stays within tether_max; without that, every branch with polygons is infeasible and
    // the raw tail stretches the tether.
    let mut c = cfg(1);
    c.tether_max = 8.0;
    c.ground_station = Vec2::new(-7.4, 0.0);
    let mut mpc = Mpc::new(c);
    let s = vec![DroneState {
        p: Vec2::new(0.5, 0.999),
        v: Vec2::new(0.0, 0.4),
    }];
    let poly = vec![square(Vec2::zeros(), 1.0)];
    let mut plan = hold_plan(&s, 5);
    plan.inputs[1] = vec![[3.5, 1.5]];
    mpc.last_plan = Some(plan.clone());
    mpc.last_feasible = Some(poly.clone());
    let raw = mpc.clamped(plan.shifted(), &s);
    let raw = vec![Vec2::new(raw.inputs[0][0][0], raw.inputs[0][0][1])];
    assert!(
        !mpc.tethers_hold(&raw, &s),
        "the raw tail must stretch the tether"
    );
    let out = mpc.fallback(&s);
    assert_eq!(out.outcome, MpcOutcome::Tail);
    assert_eq!(mpc.stats().filtered_ticks, 1);
    assert!(mpc.tethers_hold(&out.references, &s));
    let (lo_y, _) = mpc.applied_interval(&s[0], 1);
    assert!(
        (out.references[0].y - lo_y).abs() <= 1e-5,
        "brakes hardest in y: {} vs {lo_y}",
        out.references[0].y
    );
    let mut top = f64::NEG_INFINITY;
    for (fs, gs) in &mpc.sub {
        let r = out.references[0];
        let x = fs * s[0].to_vector() + gs * nalgebra::Vector2::new(r.x, r.y);
        top = top.max(x[1]);
    }
    // 5.3 cm: the acceleration the reference sets decays with the closed loop's response.
    assert!(top > 1.0 && top < 1.06, "the least exit: y up to {top}");
}

#[test]
fn a_drone_drifting_out_within_the_estimate_noise_is_not_sent_back_in_a_lunge() {
    // A drone at rest 2 cm outside the edge y = 1 of its last feasible polygon (it drifted
    // there on the tethered plant), with 1 cm/s of estimated velocity out of it, and the
    // GS 1.5 m beyond: the tail (hold) would end the tick nearer the GS than now, so the
    // filter's program runs. The velocity is within the estimate's error (3 cm/s at 3
    // sigma): the drone is only kept from going further out, and its reference moves by
    // millimetres. Taken for heading out, it was sent back as hard as its intervals allow
    // (the lunges of the tethered campaign).
    let s = vec![DroneState {
        p: Vec2::new(0.5, 1.02),
        v: Vec2::new(0.0, 0.01),
    }];
    let poly = vec![square(Vec2::zeros(), 1.0)];
    let filtered = |velocity_noise: f64| {
        let mut c = cfg(1);
        c.ground_station = Vec2::new(0.5, 2.52);
        c.velocity_noise = velocity_noise;
        let mut mpc = Mpc::new(c);
        let plan = hold_plan(&s, 5);
        mpc.last_plan = Some(plan.clone());
        mpc.last_feasible = Some(poly.clone());
        let hold = mpc.clamped(plan.shifted(), &s);
        let hold = vec![Vec2::new(hold.inputs[0][0][0], hold.inputs[0][0][1])];
        assert!(
            !mpc.d_min_holds(&hold, &s),
            "the hold must come nearer the GS"
        );
        let out = mpc.fallback(&s);
        assert_eq!(mpc.stats().filtered_ticks, 1);
        assert!(mpc.d_min_holds(&out.references, &s));
        out.references[0]
    };
    let u = filtered(0.03);
    assert!(
        (u - s[0].p).norm() < 0.01,
        "a small move: {u} from {}",
        s[0].p
    );
    assert!(u.y <= s[0].p.y + 1e-9, "no further out: {u}");
    let lunge = filtered(0.0);
    assert!(
        s[0].p.y - lunge.y > 0.1,
        "heading out, it brakes hardest: {lunge}"
    );
}

#[test]
fn a_drone_whose_gentle_exit_is_within_the_position_noise_is_not_braked_hardest() {
    // A drone on the edge y = 1 of its last feasible polygon heading out at 6 cm/s, above
    // the velocity estimate's error (3 cm/s): no reference keeps it inside over the tick.
    // Braked gently (its reference where it is) it leaves the edge by about a centimetre,
    // less than the position estimate's error (6 cm at 3 sigma), which the free space
    // keeps from every reading: no corner lunge. Without noise it brakes hardest.
    let s = vec![DroneState {
        p: Vec2::new(0.5, 1.0),
        v: Vec2::new(0.0, 0.06),
    }];
    let poly = vec![square(Vec2::zeros(), 1.0)];
    let filtered = |position_noise: f64| {
        let mut c = cfg(1);
        c.ground_station = Vec2::new(0.5, -6.0);
        c.tether_max = 8.0;
        c.velocity_noise = 0.03;
        c.position_noise = position_noise;
        let mut mpc = Mpc::new(c);
        let plan = hold_plan(&s, 5);
        mpc.last_plan = Some(plan.clone());
        mpc.last_feasible = Some(poly.clone());
        let h = Halfspace {
            n: Vec2::new(0.0, 1.0),
            b: 1.0,
        };
        let exit = mpc.applied_exit(&s[0].to_vector(), &h, s[0].p.y);
        assert!(exit > 0.005 && exit < 0.02, "gentle exit {exit}");
        let out = mpc.fallback(&s);
        assert_eq!(mpc.stats().filtered_ticks, 1);
        out.references[0]
    };
    let u = filtered(0.06);
    assert!(u.y <= s[0].p.y + 1e-9, "no further out: {u}");
    assert!((u - s[0].p).norm() < 0.01, "a small move: {u}");
    let lunge = filtered(0.0);
    assert!(
        s[0].p.y - lunge.y > 0.1,
        "without noise it brakes hardest: {lunge}"
    );
}

/// One MPC tick that must be solved with S(k), checked at every substep, and the states it
/// leads to on the exact model.
fn solved_tick(
    mpc: &mut Mpc,
    states: &[DroneState],
    goals: &[Vec2],
    polys: &[ConvexPolygon],
    insets: &[f64],
    tick: usize,
) -> Vec<DroneState> {
    let out = mpc.step(&MpcInput {
        states,
        goals,
        polygons: polys,
        insets,
    });
    assert_eq!(
        out.outcome,
        MpcOutcome::Solved,
        "tick {tick}: {}",
        out.status
    );
    check_tick(mpc, states, &out.references, polys);
    let (f, g) = (mpc.tick_f, mpc.tick_g);
    states
        .iter()
        .zip(&out.references)
        .map(|(s, r)| {
            DroneState::from_vector(&(f * s.to_vector() + g * nalgebra::Vector2::new(r.x, r.y)))
        })
        .collect()
}

#[test]
fn the_braking_coefficient_bounds_the_overshoot_of_the_closed_loop() {
    let mpc = Mpc::new(cfg(1));
    // 0.36 s with the thesis's gains (1/s, 4/s) and bounds; a double integrator braking at
    // a_max would need v / (2 a_max) = 0.25 s.
    assert!((mpc.brake - 0.361).abs() < 0.005, "{}", mpc.brake);
}

/// Item 5 of issue 16: five drones in a line exactly `d_min` apart, the last one `d_min`
/// from the GS, with a robust margin. Asking for `d_min + d_margin` at the first sample is
/// infeasible (the leader would have to move 5 margins in one tick); the margin phased in
/// is not, every pair keeps at least its distance and opens, and the whole margin comes
/// back within a few ticks.
#[test]
fn a_chain_at_d_min_phases_its_margin_in_instead_of_freezing() {
    let mut c = cfg(5);
    c.ground_station = Vec2::zeros();
    c.d_margin = 0.127;
    let mut mpc = Mpc::new(c.clone());
    let mut states: Vec<DroneState> = (0..5)
        .map(|i| DroneState::at_rest(Vec2::new(1.5 * (5 - i) as f64, 0.0)))
        .collect();
    let goals: Vec<Vec2> = states.iter().map(|s| s.p + Vec2::new(3.0, 0.0)).collect();
    let polys: Vec<ConvexPolygon> = (0..5).map(|_| square(Vec2::new(5.0, 0.0), 20.0)).collect();
    // The whole margin at once: infeasible (checked on a copy that is never phased).
    let mut strict = Mpc::new(c.clone());
    strict.phased = Phasing::Off;
    let lin = strict.linearisation_points(&states);
    let input = MpcInput {
        states: &states,
        goals: &goals,
        polygons: &polys,
        insets: &[],
    };
    assert!(strict.solve(&input, &polys, &lin).0.is_none());
    let gap = |s: &[DroneState]| {
        (0..5)
            .map(|i| (s[i].p - s.get(i + 1).map_or(Vec2::zeros(), |n| n.p)).norm())
            .fold(f64::INFINITY, f64::min)
    };
    let mut last_gap = gap(&states);
    for tick in 0..30 {
        states = solved_tick(&mut mpc, &states, &goals, &polys, &[], tick);
        let now = gap(&states);
        assert!(
            now >= c.d_min - 1e-6,
            "tick {tick}: a pair at {now} < d_min"
        );
        assert!(
            now >= last_gap.min(c.d_min + c.d_margin) - 1e-4,
            "tick {tick}: closed in"
        );
        last_gap = now;
    }
    let st = mpc.stats();
    assert!(st.margin_phased_ticks >= 1, "{st:?}");
    assert_eq!(st.first_margin_phased_tick, Some(0));
    assert_eq!(st.fallback_ticks, 0);
    assert!(
        last_gap >= c.d_min + c.d_margin - 1e-3,
        "margin not back: {last_gap}"
    );
}

/// Five drones truly in a line at `d_min`, at rest, with a noisy estimate that puts the leader
/// 0.1 m nearer drone 2 (4 cm of position noise: `E = 3 sqrt(2) 0.04 = 0.17 m`). The truth
/// moves `1 - F_pp(ts) = 0.264` of the estimate's error towards the prediction by itself: asked
/// only to open from the estimate by the phase rate (2.1 cm), the leader's pair truly closed
/// to about 1.494 m. Now the phased margin asks the estimate for what the truth needs, and the
/// truth keeps `d_min` at the next tick on every pair.
#[test]
fn a_pair_estimated_inside_d_min_keeps_d_min_in_truth() {
    let mut c = cfg(5);
    c.ground_station = Vec2::zeros();
    c.position_noise = 3.0 * 0.04;
    c.d_margin = SQRT_2 * c.position_noise;
    let mut mpc = Mpc::new(c.clone());
    let truth: Vec<DroneState> = (0..5)
        .map(|i| DroneState::at_rest(Vec2::new(1.5 * (5 - i) as f64, 0.0)))
        .collect();
    let mut estimate = truth.clone();
    estimate[0].p.x -= 0.1;
    let goals: Vec<Vec2> = truth.iter().map(|s| s.p + Vec2::new(3.0, 0.0)).collect();
    let polys: Vec<ConvexPolygon> = (0..5).map(|_| square(Vec2::new(5.0, 0.0), 20.0)).collect();
    let out = mpc.step(&MpcInput {
        states: &estimate,
        goals: &goals,
        polygons: &polys,
        insets: &[],
    });
    assert_eq!(out.outcome, MpcOutcome::Solved, "{}", out.status);
    assert_eq!(out.status, SolveStatus::MarginPhased);
    // The estimated pair opens by at least (1 - F_pp(ts)) of its deficit at the first sample.
    let f_pp = 2.0 * (-1.0_f64).exp();
    let opened = (out.plan.position(1, 0) - out.plan.position(1, 1)).norm() - 1.4;
    assert!(opened >= (1.0 - f_pp) * 0.1 - 1e-6, "opened {opened}");
    let (f, g) = (mpc.tick_f, mpc.tick_g);
    let next: Vec<Vec2> = truth
        .iter()
        .zip(&out.references)
        .map(|(s, r)| {
            DroneState::from_vector(&(f * s.to_vector() + g * nalgebra::Vector2::new(r.x, r.y))).p
        })
        .collect();
    for i in 0..5 {
        let other = next.get(i + 1).copied().unwrap_or(Vec2::zeros());
        let d = (next[i] - other).norm();
        assert!(d >= c.d_min - 1e-6, "pair {i}: {d} m apart in truth");
    }
}

/// A reduced pair: its polygon keeps only 0.05 m of the clearance from a reading beside
/// the drone, 0.2 m less than the full clearance (the inset). The drone, 0.05 m from that
/// edge, is asked to win the inset back: it moves away from the edge tick after tick, never
/// nearer it, until it is the inset deep, and stays; without the inset it would sit at the
/// edge's predicted margin.
#[test]
fn a_reduced_pair_wins_its_clearance_back() {
    let mut c = cfg(1);
    c.ground_station = Vec2::new(-3.0, 0.0);
    let mut mpc = Mpc::new(c.clone());
    // The edge x <= 1 is the one near the reading; the goal lies beyond it.
    let poly = ConvexPolygon::from_ccw(vec![
        Vec2::new(-4.0, -3.0),
        Vec2::new(1.0, -3.0),
        Vec2::new(1.0, 3.0),
        Vec2::new(-4.0, 3.0),
    ]);
    let polys = [poly];
    let goals = [Vec2::new(3.0, 0.0)];
    let inset = 0.2;
    let mut states = vec![DroneState::at_rest(Vec2::new(0.95, 0.0))];
    let mut room = 1.0 - states[0].p.x;
    for tick in 0..40 {
        states = solved_tick(&mut mpc, &states, &goals, &polys, &[inset], tick);
        let now = 1.0 - states[0].p.x;
        assert!(
            now >= room.min(inset) - 1e-3,
            "tick {tick}: {now} m from the edge, was {room}"
        );
        room = now;
    }
    assert!(room >= inset - 1e-3, "only {room} m deep after 40 ticks");
    assert!(
        room <= inset + c.predicted_margin + 0.02,
        "{room} m deep: drifted off the goal"
    );
}

#[test]
fn a_fallback_streak_becomes_a_fault_and_recovers() {
    let mut w = crate::sim::FallbackWatch::default();
    assert!(w.observe(0, MpcOutcome::Solved).is_none());
    let limit = crate::sim::MPC_FALLBACK_FAULT_TICKS;
    for t in 1..limit {
        assert!(w.observe(t, MpcOutcome::Tail).is_none(), "tick {t}");
    }
    let f = w.observe(limit, MpcOutcome::LastFeasibleSet).cloned();
    let f = f.expect("the streak reached the limit");
    assert_eq!((f.role.as_str(), f.detected_tick), ("mpc", limit));
    assert!(f.cause.contains("from tick 1"), "{}", f.cause);
    assert!(w.observe(limit + 1, MpcOutcome::Tail).is_none());
    assert_eq!(w.faults()[0].recovered_tick, None);
    w.observe(limit + 2, MpcOutcome::Solved);
    let all = w.faults();
    assert_eq!(all.len(), 1);
    assert_eq!(all[0].recovered_tick, Some(limit + 2));
    assert_eq!(all[0].held_ticks, limit + 1);
    // A shorter streak is no fault.
    for t in 0..limit - 1 {
        w.observe(100 + t, MpcOutcome::Hold);
    }
    w.observe(200, MpcOutcome::Solved);
    assert_eq!(w.faults().len(), 1);
}

#[test]
fn an_unsafe_set_is_never_solved_with() {
    let mut mpc = Mpc::new(cfg(1));
    let s = vec![DroneState::at_rest(Vec2::new(0.0, 0.0))];
    let goal = [Vec2::new(2.5, 0.0)];
    let small = [square(Vec2::zeros(), 1.0)];
    let out = mpc.step(&MpcInput {
        states: &s,
        goals: &goal,
        polygons: &small,
        insets: &[],
    });
    assert_eq!(out.outcome, MpcOutcome::Solved);
    // A larger set that would be feasible, flagged not safe by the free space: it is not
    // solved with; the last feasible (small) set is.
    let large = [square(Vec2::zeros(), 3.0)];
    let input = MpcInput {
        states: &s,
        goals: &goal,
        polygons: &large,
        insets: &[],
    };
    let out = mpc.step_checked(&input, false);
    assert_eq!(out.outcome, MpcOutcome::LastFeasibleSet);
    let st = mpc.stats();
    assert_eq!(
        (st.unsafe_set_ticks, st.infeasible_ticks, st.fallback_ticks),
        (1, 0, 1)
    );
    for x in &out.plan.states {
        assert!(x[0][0] <= 1.0 + 1e-6, "left the last feasible set: {x:?}");
    }
    // The same set, safe: solved, and it becomes the last feasible set.
    let out = mpc.step_checked(&input, true);
    assert_eq!(out.outcome, MpcOutcome::Solved);
    assert!(out.plan.states.iter().any(|x| x[0][0] > 1.0 + 1e-3));
}

#[test]
fn a_tail_that_cannot_keep_its_tethers_keeps_its_polygons() {
    // Two drones 7.99 m apart flying apart at 1 m/s each: no reference keeps tether 1
    // within 8 m (braking takes 0.25 m each). The last feasible polygon ends 0.6 m beyond
    // them and the last plan's next reference pulls them past it: the filter keeps them
    // in the polygon (obstacle clearance comes before tether_max) and lets the tether
    // stretch, instead of dropping the polygon.
    let (mut mpc, s) = receding_pair(3.995, 1.0);
    let poly = square(Vec2::zeros(), 4.6);
    mpc.last_feasible = Some(vec![poly.clone(), poly.clone()]);
    let mut plan = hold_plan(&s, 5);
    plan.inputs[1] = vec![[7.0, 0.0], [-7.0, 0.0]];
    mpc.last_plan = Some(plan);
    let out = mpc.fallback(&s);
    assert_eq!(out.outcome, MpcOutcome::Tail);
    assert_eq!(mpc.stats().filtered_ticks, 1);
    assert!(!mpc.tethers_hold(&out.references, &s));
    for (fs, gs) in &mpc.sub {
        for (i, st) in s.iter().enumerate() {
            let r = out.references[i];
            let x = fs * st.to_vector() + gs * nalgebra::Vector2::new(r.x, r.y);
            assert!(
                poly.max_violation(Vec2::new(x[0], x[1])) <= 1e-6,
                "drone {i} left its polygon: {x:?}"
            );
        }
    }
}

#[test]
fn infeasible_set_falls_back_to_last_feasible_then_tail() {
    let mut mpc = Mpc::new(cfg(1));
    let s = vec![DroneState::at_rest(Vec2::new(0.0, 0.0))];
    let goal = [Vec2::new(1.0, 0.0)];
    let good = [square(Vec2::zeros(), 3.0)];
    let out = mpc.step(&MpcInput {
        states: &s,
        goals: &goal,
        polygons: &good,
        insets: &[],
    });
    assert_eq!(out.outcome, MpcOutcome::Solved);
    // A polygon that excludes the drone: infeasible, so the last feasible set is used.
    let bad = [square(Vec2::new(10.0, 10.0), 1.0)];
    let out = mpc.step(&MpcInput {
        states: &s,
        goals: &goal,
        polygons: &bad,
        insets: &[],
    });
    assert_eq!(out.outcome, MpcOutcome::LastFeasibleSet);
    assert_eq!(mpc.stats().infeasible_ticks, 1);
    // A state the last set cannot hold either (outside it, moving fast): the tail is applied.
    let far = vec![DroneState {
        p: Vec2::new(20.0, 0.0),
        v: Vec2::new(1.0, 0.0),
    }];
    let out = mpc.step(&MpcInput {
        states: &far,
        goals: &goal,
        polygons: &bad,
        insets: &[],
    });
    assert_eq!(out.outcome, MpcOutcome::Tail);
    assert_eq!(mpc.stats().tail_ticks, 1);
    // The tail's reference is clamped so the velocity and acceleration bounds still hold at
    // every substep of the tick.
    for (fs, gs) in &mpc.sub {
        let r = out.references[0];
        let x = fs * far[0].to_vector() + gs * nalgebra::Vector2::new(r.x, r.y);
        let st = DroneState::from_vector(&x);
        let a = mpc.config().model.acceleration(&st, r);
        assert!(st.v.amax() <= 1.0 + 1e-6, "{st:?}");
        assert!(a.amax() <= 2.0 + 1e-6, "{a:?}");
    }
    // The tail ends at rest.
    let last = out
        .plan
        .states
        .last()
        .map(|x| x[0])
        .unwrap_or([f64::NAN; 4]);
    assert!(last[2].abs() < 1e-9 && last[3].abs() < 1e-9);
}

/// Two drones `len` m apart on the x axis, each flying outwards at `v`, with `tether_max` = 8 m
/// and the robust margins of the tethered plant with the sweeps' noise (0.1 m off
/// `tether_max`), the GS 2 m behind the second drone.
fn noisy_taut_pair(len: f64, v: f64) -> (Mpc, Vec<DroneState>) {
    let mut c = cfg(2);
    c.tether_max = 8.0;
    c.tether_margin = 0.1;
    // The bounds less the tethered plant's robust margins with the sweeps' noise.
    c.v_max = 0.91;
    c.a_max = 1.35;
    c.condensed = false;
    c.ground_station = Vec2::new(-0.5 * len - 2.0, 0.0);
    pair_on_x(c, 0.5 * len, v)
}

#[test]
fn a_tether_estimated_beyond_its_robust_limit_is_held_where_it_is_not_given_up() {
    // The estimate puts tether 1 at 7.95 m, beyond tether_max - tether_margin = 7.9 m, and
    // lengthening by 4 cm/s; the leader's goal pulls it further. The FHOCP must stay feasible
    // (the tether no longer than now at the end of the tick, within the cones' curvature
    // margin of it over the tick, shortening over the horizon): asked for 8 mm less than now
    // 0.1 s into the tick, it was infeasible and the chain fell back on its tail.
    let (mut mpc, s) = noisy_taut_pair(7.95, 0.02);
    let out = pulled_apart(&mut mpc, &s);
    let lengths = tether_over_tick(&mpc, &s, &out.references);
    let longest = lengths.iter().copied().fold(0.0, f64::max);
    let end = lengths.last().copied().unwrap_or(0.0);
    assert!(longest <= 7.95 + TETHER_CURVATURE_MARGIN, "{longest}");
    assert!(end <= 7.95 + 1e-6, "{end}");
    // Over the horizon the tether shortens towards its robust limit.
    let last = out.plan.states.last().expect("states");
    let len = (last[0][0] - last[1][0]).hypot(last[0][1] - last[1][1]);
    assert!(len < 7.95, "{len}");
}

#[test]
fn a_tether_estimated_beyond_tether_max_is_shortened_at_the_truths_pace() {
    // The estimate puts tether 1 at 8.03 m, 3 cm beyond tether_max, with 2 cm of position
    // noise (E = 3 sqrt(2) 0.02 = 8.5 cm): the truth, at 8.0 m, is 3 cm shorter. Asked to
    // shed the whole excess 0.1 s into the tick, the FHOCP was infeasible and the chain held
    // or lunged; the truth moves 1 - F_pp of the estimate's error towards the prediction by
    // itself, so the estimate need only shorten at that pace, and the true tether stays within
    // tether_max over the tick.
    let (mut mpc, s) = noisy_taut_pair(8.03, 0.0);
    mpc.cfg.position_noise = 0.06;
    let out = pulled_apart(&mut mpc, &s);
    let truth: Vec<DroneState> = s
        .iter()
        .map(|d| DroneState {
            p: d.p * (8.0 / 8.03),
            v: d.v,
        })
        .collect();
    for len in tether_over_tick(&mpc, &truth, &out.references) {
        assert!(len <= 8.0 + 1e-6, "true tether {len}");
    }
}

/// One solved step of a taut pair whose leader's goal pulls it further out (drone 2 holds).
fn pulled_apart(mpc: &mut Mpc, s: &[DroneState]) -> MpcOutput {
    let goals = [Vec2::new(10.0, 0.0), s[1].p];
    let polys = [square(Vec2::zeros(), 20.0), square(Vec2::zeros(), 20.0)];
    let out = mpc.step(&MpcInput {
        states: s,
        goals: &goals,
        polygons: &polys,
        insets: &[],
    });
    assert_eq!(out.outcome, MpcOutcome::Solved, "{:?}", out.status);
    out
}

/// The length of tether 1 at every physics substep of the tick from `from` under `u` (the
/// exact model).
fn tether_over_tick(mpc: &Mpc, from: &[DroneState], u: &[Vec2]) -> Vec<f64> {
    mpc.sub
        .iter()
        .map(|(fs, gs)| {
            let at =
                |i: usize| fs * from[i].to_vector() + gs * nalgebra::Vector2::new(u[i].x, u[i].y);
            let (a, b) = (at(0), at(1));
            (a[0] - b[0]).hypot(a[1] - b[1])
        })
        .collect()
}

#[test]
fn the_tails_tether_check_keeps_the_robust_limit() {
    // At 7.85 m, inside tether_max - tether_margin = 7.9 m: references that end the tick at
    // 7.95 m keep tether_max but not the robust limit, and the tail's check must say so (it
    // checked tether_max itself, and a noisy estimate 1 cm inside it let a true tether pass it).
    let (mpc, s) = noisy_taut_pair(7.85, 0.0);
    let (fs, gs) = mpc.sub.last().expect("substeps");
    // The reference that puts each drone 5 cm further out at the end of the tick.
    let gain = gs[(0, 0)];
    let u: Vec<Vec2> = s
        .iter()
        .map(|st| {
            let free = (fs * st.to_vector())[0];
            let target = st.p.x + 0.05_f64.copysign(st.p.x);
            Vec2::new((target - free) / gain, 0.0)
        })
        .collect();
    let end = {
        let at = |i: usize| fs * s[i].to_vector() + gs * nalgebra::Vector2::new(u[i].x, u[i].y);
        at(0)[0] - at(1)[0]
    };
    assert!((end - 7.95).abs() < 1e-9, "{end}");
    assert!(!mpc.tethers_within(&u, &s));
    // Without the margin (the noise-free plant) the same references keep tether_max.
    let mut c = mpc.config().clone();
    c.tether_margin = 0.0;
    assert!(Mpc::new(c).tethers_within(&u, &s));
}
