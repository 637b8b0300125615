use super::*;
use crate::supervisor::follow::separate;

fn params() -> Params {
    Params::default()
}

/// The answer of a planner that always solves: the leader on the target, then `rest`.
fn solved(q: &PlanRequest, rest: &[Vec2]) -> PlanResponse {
    let mut configuration = vec![q.target];
    configuration.extend_from_slice(rest);
    PlanResponse {
        solved: true,
        free: configuration.len(),
        configuration,
        message: String::new(),
    }
}

/// A supervisor configuration without known obstacles, with the default map.
fn mission(
    params: Params,
    ground_station: Vec2,
    targets: Vec<Vec2>,
    max_ticks: u64,
    on_unknown: OnUnknown,
    max_replans: u32,
) -> SupervisorConfig {
    SupervisorConfig {
        params,
        ground_station,
        targets,
        max_ticks,
        on_unknown,
        max_replans,
        on_unreachable: OnUnreachable::default_for(on_unknown),
        map: MapConfig::default(),
        known: Vec::new(),
    }
}

#[test]
fn obstacle_check_fires_only_for_a_reading_in_the_triangle_near_the_goal() {
    let p = params();
    let pos = [Vec2::new(2.0, 0.0), Vec2::new(0.0, 0.0)];
    let goals = [Vec2::new(3.0, 0.5), Vec2::new(0.0, 0.0)];
    let gs = Vec2::new(-2.0, 0.0);
    // Inside the triangle (x_g1, P1 + (λ, λ), P2).
    assert!(obstacle_check(&pos, &goals, gs, &[Vec2::new(2.0, 0.1)], &p));
    // Outside it.
    assert!(!obstacle_check(
        &pos,
        &goals,
        gs,
        &[Vec2::new(2.0, -1.0)],
        &p
    ));
    // The leader far from its goal: the check is off (figure 3.11).
    let far = [Vec2::new(9.0, 0.5), Vec2::new(0.0, 0.0)];
    assert!(!obstacle_check(&pos, &far, gs, &[Vec2::new(2.0, 0.1)], &p));
    // One drone: the GS plays P2.
    assert!(obstacle_check(
        &pos[..1],
        &goals[..1],
        gs,
        &[Vec2::new(1.0, 0.05)],
        &p
    ));
}

#[test]
fn separation_clears_the_goals_of_every_drone_behind() {
    // Along y = 0: the goal at x = 1 is clear of the drone right behind (x = -1) but crowds
    // one farther back whose goal is x = 2 (a folded chain): it advances until it is
    // 1.7 m from both: x = 4.0, the first sample at least 1.7 m past x = 2.
    let path = Path::sample(&[Vec2::new(-2.0, 0.0), Vec2::new(10.0, 0.0)], 0.5);
    let mut t = 6; // x = 1
    let others = [Vec2::new(-1.0, 0.0), Vec2::new(2.0, 0.0)];
    separate_all(&path, &mut t, path.last_index(), &others, 1.7);
    for o in others {
        assert!((path.at(t) - o).norm() >= 1.7, "{:?}", path.at(t));
    }
    assert!((path.at(t).x - 4.0).abs() < 1e-9, "{:?}", path.at(t));
}

#[test]
fn separation_advances_a_goal_that_crowds_the_one_behind() {
    let path = Path::sample(&[Vec2::zeros(), Vec2::new(10.0, 0.0)], 0.5);
    let mut t = 2; // 1 m from the origin
    separate(&path, &mut t, path.last_index(), Vec2::zeros(), 1.7);
    assert!((path.at(t) - Vec2::zeros()).norm() >= 1.7);
    assert_eq!(t, 4);
    // Never past the cap.
    let mut t = 0;
    separate(&path, &mut t, 1, Vec2::zeros(), 5.0);
    assert_eq!(t, 1);
}

#[test]
fn backtrack_path_runs_from_the_leader_through_the_chain_to_the_anchor() {
    let pos = [Vec2::new(4.0, 0.0), Vec2::new(2.0, 0.0)];
    let path = backtrack_path(&pos, Vec2::zeros(), 0.5);
    assert_eq!(path.points[0], pos[0]);
    assert_eq!(path.points[path.vertex_index[1]], pos[1]);
    assert_eq!(path.points[path.last_index()], Vec2::zeros());
    assert_eq!(path.len(), 9);
}

/// The first problem solved offline gives tick 0 the directive and the phase of asking at
/// tick 0, without a call to the planner; it is asked once, before the mission starts.
#[test]
fn the_offline_plan_stands_in_for_the_tick_0_call() {
    let cfg = mission(
        params(),
        Vec2::zeros(),
        vec![Vec2::new(6.0, 0.0), Vec2::new(5.0, 3.0)],
        500,
        OnUnknown::Stop,
        5,
    );
    let answer = |q: &PlanRequest| solved(q, &[Vec2::new(3.0, 0.0)]);
    let initial = [Vec2::new(1.0, 0.0), Vec2::new(0.5, 0.0)];
    let state = initial.map(DroneState::at_rest);
    let obs = Observation {
        tick: 0,
        states: &state,
        hits: &[],
    };
    let mut asked = Supervisor::new(cfg.clone());
    let mut calls = 0;
    let d_asked = asked.step(&obs, &mut |q| {
        calls += 1;
        answer(q)
    });
    assert_eq!(calls, 1);

    let mut offline = Supervisor::new(cfg);
    let q = offline
        .offline_request(&initial)
        .expect("a query before tick 0");
    assert_eq!(q.current, initial.to_vec());
    assert_eq!(q.target, Vec2::new(6.0, 0.0));
    assert!(!q.replan);
    offline.set_offline(answer(&q));
    assert_eq!(offline.offline_request(&initial), None, "asked once");
    let d_offline = offline.step(&obs, &mut |_| panic!("tick 0 called the planner"));
    assert_eq!(d_offline, d_asked);
    assert_eq!(offline.phases(), asked.phases());
    assert_eq!(
        offline.offline_request(&initial),
        None,
        "the mission has started"
    );
    // A supervisor that has started (restored from a checkpoint) asks nothing offline.
    let restored =
        Supervisor::restore(offline.cfg.clone(), &offline.checkpoint()).expect("restore");
    assert_eq!(restored.offline_request(&initial), None);
}

/// An asynchronous planner: while the answer is not in, the chain holds where it stood
/// when the query was made (phase `planning`), the same query is asked again each tick, and
/// the answer, once in, starts the phase as the synchronous one does.
#[test]
fn a_plan_not_answered_yet_holds_the_chain_and_asks_the_same_query_again() {
    let cfg = mission(
        params(),
        Vec2::zeros(),
        vec![Vec2::new(6.0, 0.0)],
        500,
        OnUnknown::Replan,
        5,
    );
    let answer = |q: &PlanRequest| solved(q, &[Vec2::new(3.0, 0.0)]);
    let initial = [Vec2::new(1.0, 0.0), Vec2::new(0.5, 1.2)];
    let state = initial.map(DroneState::at_rest);
    let obs = |tick| Observation {
        tick,
        states: &state,
        hits: &[],
    };
    let mut sync = Supervisor::new(cfg.clone());
    let d_sync = sync.step(&obs(0), &mut |q| answer(q));
    let mut lazy = Supervisor::new(cfg);
    let mut queries: Vec<PlanRequest> = Vec::new();
    for tick in 0..3 {
        let d = lazy.step_async(&obs(tick), &mut |q| {
            queries.push(q.clone());
            None
        });
        assert_eq!(d.phase, Phase::Planning);
        assert_eq!(d.goals, initial.to_vec(), "holds where it stood");
        assert!(lazy.phases().is_empty());
    }
    assert_eq!(queries.len(), 3);
    assert!(queries.iter().all(|q| *q == queries[0]), "the same query");
    let d = lazy.step_async(&obs(3), &mut |q| Some(answer(q)));
    assert_eq!(d.goals, d_sync.goals);
    assert_eq!(d.phase, d_sync.phase);
    assert_eq!(lazy.phases()[0].start_tick, 3);
    assert_eq!(
        lazy.phases()[0].configuration,
        sync.phases()[0].configuration
    );
}

/// With a map, a path following that makes no progress (the chain never nearer C*, its
/// goals no further) holds and replans after [`WATCH_TICKS`] ticks even if the chain never
/// comes to rest (a drone dithering at a polygon edge); without a map it waits.
#[test]
fn a_phase_without_progress_is_stalled_by_the_watch() {
    for on_unknown in [OnUnknown::Replan, OnUnknown::Stop] {
        let cfg = mission(
            params(),
            Vec2::zeros(),
            vec![Vec2::new(6.0, 0.0)],
            500,
            on_unknown,
            5,
        );
        let mut sup = Supervisor::new(cfg);
        let planner = |q: &PlanRequest| solved(q, &[Vec2::new(3.0, 0.0)]);
        // Never at rest, never anywhere else.
        let state = [Vec2::new(1.0, 0.0), Vec2::new(0.5, 1.2)].map(|p| DroneState {
            p,
            v: Vec2::new(0.1, 0.0),
        });
        let mut blocked_at = None;
        for tick in 0..200 {
            let obs = Observation {
                tick,
                states: &state,
                hits: &[],
            };
            let d = sup.step(&obs, &mut |q| planner(q));
            if d.phase == Phase::Blocked && blocked_at.is_none() {
                blocked_at = Some(tick);
            }
        }
        match on_unknown {
            OnUnknown::Replan => {
                let at = blocked_at.expect("the watch stalled the phase");
                assert!((WATCH_TICKS..WATCH_TICKS + 5).contains(&at), "{at}");
            }
            OnUnknown::Stop => assert_eq!(blocked_at, None),
        }
    }
}

/// With `on_unreachable = "next"` a target the planner cannot reach is given up (its
/// phase says `infeasible`) and the mission goes on to the next; the run's outcome is the
/// given-up target's. With `"end"` the run ends there.
#[test]
fn an_unreachable_target_is_given_up_and_the_next_one_planned() {
    for next in [true, false] {
        let mut cfg = mission(
            params(),
            Vec2::zeros(),
            vec![Vec2::new(60.0, 0.0), Vec2::new(5.0, 0.0)],
            500,
            OnUnknown::Replan,
            5,
        );
        cfg.on_unreachable = if next {
            OnUnreachable::Next
        } else {
            OnUnreachable::End
        };
        let planner = |q: &PlanRequest| PlanResponse {
            solved: q.target.x < 10.0,
            configuration: vec![q.target, Vec2::new(2.5, 0.0)],
            free: 2,
            message: if q.target.x < 10.0 {
                String::new()
            } else {
                "beyond reach".into()
            },
        };
        let initial = [Vec2::new(1.0, 0.0), Vec2::new(0.5, 1.2)];
        let state = initial.map(DroneState::at_rest);
        let mut sup = Supervisor::new(cfg);
        let obs = Observation {
            tick: 0,
            states: &state,
            hits: &[],
        };
        let _ = sup.step(&obs, &mut |q| planner(q));
        let ph = sup.phases();
        assert_eq!(ph[0].target_index, 0);
        assert_eq!(ph[0].outcome, Some(Outcome::Infeasible));
        assert!(!ph[0].reached);
        if next {
            assert_eq!(ph.len(), 2, "{ph:?}");
            assert_eq!(ph[1].target_index, 1);
            assert_eq!(ph[1].outcome, None, "under way");
            assert_eq!(sup.outcome(), None);
        } else {
            assert_eq!(ph.len(), 1);
            assert_eq!(sup.outcome(), Some(Outcome::Infeasible));
        }
    }
}

/// A one-drone mission in open space, driven by hand (goal reached = drone moved there):
/// plan, path following to C*, completion, and the phase record.
#[test]
fn a_mission_runs_its_phases_in_order() {
    let mut p = params();
    p.near_target = 0.5;
    let target = Vec2::new(6.0, 0.0);
    let mut sup = Supervisor::new(mission(
        p,
        Vec2::zeros(),
        vec![target],
        500,
        OnUnknown::Stop,
        5,
    ));
    let mut planner = |q: &PlanRequest| solved(q, &[]);
    let mut state = [DroneState::at_rest(Vec2::new(2.0, 0.0))];
    let mut last = None;
    for tick in 0..200 {
        let d = sup.step(
            &Observation {
                tick,
                states: &state,
                hits: &[],
            },
            &mut planner,
        );
        if d.outcome.is_some() {
            last = d.outcome;
            break;
        }
        // An ideal follower: reach the goal at once, at rest.
        state[0] = DroneState::at_rest(d.goals[0]);
    }
    assert_eq!(last, Some(Outcome::Completed));
    let ph = sup.phases();
    assert_eq!(ph.len(), 1);
    assert_eq!(ph[0].strategy, Some(Strategy::PathFollow));
    assert!(ph[0].reached);
    assert_eq!(ph[0].configuration, vec![[6.0, 0.0]]);
}

/// A supervisor restored from a checkpoint taken mid-mission gives the same directives
/// as the one that went on (the graph restarts a dead supervisor this way).
#[test]
fn a_restored_checkpoint_continues_the_mission_exactly() {
    let mut p = params();
    p.near_target = 0.5;
    let cfg = mission(
        p,
        Vec2::zeros(),
        vec![Vec2::new(6.0, 0.0), Vec2::new(6.0, 3.0)],
        500,
        OnUnknown::Stop,
        5,
    );
    let mut planner = |q: &PlanRequest| solved(q, &[]);
    let mut a = Supervisor::new(cfg.clone());
    let mut state = [DroneState::at_rest(Vec2::new(2.0, 0.0))];
    let mut run =
        |sup: &mut Supervisor, state: &mut [DroneState; 1], ticks: std::ops::Range<u64>| {
            let mut out = Vec::new();
            for tick in ticks {
                let d = sup.step(
                    &Observation {
                        tick,
                        states: &state[..],
                        hits: &[],
                    },
                    &mut planner,
                );
                state[0] = DroneState::at_rest(Vec2::new(
                    0.5 * (state[0].p.x + d.goals[0].x),
                    0.5 * (state[0].p.y + d.goals[0].y),
                ));
                out.push(d);
            }
            out
        };
    run(&mut a, &mut state, 0..7);
    let mut b = Supervisor::restore(cfg, &a.checkpoint()).expect("restores");
    let mut state_b = state;
    let da = run(&mut a, &mut state, 7..80);
    let db = run(&mut b, &mut state_b, 7..80);
    assert_eq!(da, db);
    assert_eq!(a.phases(), b.phases());
    assert!(da.iter().any(|d| d.outcome == Some(Outcome::Completed)));
    assert!(Supervisor::restore(SupervisorConfig::default(), "{").is_err());
}

/// A drone held back by a wall at x = 3 (it stops 0.3 m short of a goal just beyond it,
/// at rest): without the stall rule the goals never move again; with it they advance
/// after `stall_ticks` ticks, and the drone, past the wall, completes.
/// Beyond the thesis: with `on_unknown = "replan"` a fired obstacle check is followed by a
/// replan of the same target with the mapped readings, up to `max_replans` times; a plan
/// admissible only without the map ends the run blocked with the planner's statement. One
/// drone that reaches each goal at once, a wall of readings at x = 4 on the way to (6, 0).
#[test]
fn a_fired_obstacle_check_replans_with_the_map_then_ends_blocked() {
    let wall: Vec<Vec2> = (0..21)
        .map(|k| Vec2::new(4.0, -0.5 + 0.05 * k as f64))
        .collect();
    let fly = |max_replans: u32, admissible_in_map: bool| {
        let mut sup = Supervisor::new(mission(
            params(),
            Vec2::zeros(),
            vec![Vec2::new(6.0, 0.0)],
            2000,
            OnUnknown::Replan,
            max_replans,
        ));
        let mut with_map = 0;
        let mut planner = |q: &PlanRequest| {
            with_map += usize::from(!q.mapped.is_empty());
            let solved = admissible_in_map || q.mapped.is_empty();
            PlanResponse {
                solved,
                configuration: vec![q.target],
                free: 1,
                message: if solved {
                    String::new()
                } else {
                    "no way round".into()
                },
            }
        };
        let mut state = [DroneState::at_rest(Vec2::new(1.0, 0.0))];
        for tick in 0..2000 {
            let d = sup.step(
                &Observation {
                    tick,
                    states: &state,
                    hits: &wall,
                },
                &mut planner,
            );
            if let Some(o) = d.outcome {
                return (o, sup.phases().to_vec(), with_map, sup.map_summary());
            }
            state[0] = DroneState::at_rest(d.goals[0]);
        }
        panic!("no outcome in 2000 ticks");
    };
    let (o, phases, with_map, map) = fly(2, true);
    assert_eq!(o, Outcome::Blocked);
    assert_eq!(phases.len(), 3, "{phases:?}");
    assert!(
        phases[0].note.contains("replan 1 of 2"),
        "{}",
        phases[0].note
    );
    assert!(
        phases[2].note.contains("after 2 replans"),
        "{}",
        phases[2].note
    );
    // The first plan (tick 0, no answer solved before it) carries the wall seen at tick 0
    // too: with a map the first target is planned as every later one.
    assert_eq!(with_map, 3);
    assert!(phases.iter().all(|p| !p.mapped.is_empty()));
    let map = map.expect("a map");
    assert_eq!((map.readings, map.replans), (21, 2));
    let (o, phases, ..) = fly(5, false);
    assert_eq!(o, Outcome::Blocked);
    let last = phases.last().expect("a phase");
    assert!(
        last.note
            .starts_with("blocked: no admissible configuration in the map"),
        "{}",
        last.note
    );
}

/// The map survives a checkpoint: a restored supervisor has the same readings.
#[test]
fn the_map_is_in_the_checkpoint() {
    let cfg = || {
        mission(
            params(),
            Vec2::zeros(),
            vec![Vec2::new(6.0, 0.0)],
            100,
            OnUnknown::Replan,
            5,
        )
    };
    let mut sup = Supervisor::new(cfg());
    let hits = [
        Vec2::new(4.0, 1.0),
        Vec2::new(4.0, 1.5),
        Vec2::new(-3.0, 2.0),
    ];
    let mut planner = |q: &PlanRequest| solved(q, &[]);
    let state = [DroneState::at_rest(Vec2::new(1.0, 0.0))];
    sup.step(
        &Observation {
            tick: 0,
            states: &state,
            hits: &hits,
        },
        &mut planner,
    );
    let back = Supervisor::restore(cfg(), &sup.checkpoint()).expect("restore");
    assert_eq!(back.map_summary(), sup.map_summary());
    assert_eq!(back.map().map(SeenMap::len), Some(3));
}

/// With a map, a path following that stalls for good is replanned from where the chain
/// stands (ours): a drone that can never reach its goal (it stops 0.3 m short of every goal
/// beyond x = 2.9) stalls, is replanned `max_replans` times, and the run ends blocked,
/// never by timeout.
#[test]
fn a_path_following_stalled_for_good_is_replanned_then_ends_blocked() {
    let mut p = params();
    p.stall_ticks = 5;
    let mut sup = Supervisor::new(mission(
        p,
        Vec2::zeros(),
        vec![Vec2::new(6.0, 0.0)],
        3000,
        OnUnknown::Replan,
        2,
    ));
    let mut planner = |q: &PlanRequest| solved(q, &[]);
    let mut state = [DroneState::at_rest(Vec2::new(2.0, 0.0))];
    let mut outcome = None;
    for tick in 0..3000 {
        let d = sup.step(
            &Observation {
                tick,
                states: &state,
                hits: &[],
            },
            &mut planner,
        );
        if d.outcome.is_some() {
            outcome = d.outcome;
            break;
        }
        let g = d.goals[0];
        state[0] = DroneState::at_rest(if g.x > 2.9 {
            Vec2::new(2.9_f64.min(g.x - 0.3), g.y)
        } else {
            g
        });
    }
    assert_eq!(outcome, Some(Outcome::Blocked));
    let ph = sup.phases();
    assert!(
        ph[0]
            .note
            .starts_with("stalled short of its goals: replan 1 of 2"),
        "{ph:?}"
    );
    assert!(
        ph.last().is_some_and(|p| p
            .note
            .contains("stalled short of its goals after 2 replans")),
        "{ph:?}"
    );
}

#[test]
fn a_stalled_path_following_advances_its_goals() {
    for stall_ticks in [0, 5] {
        let mut p = params();
        p.near_target = 0.5;
        p.stall_ticks = stall_ticks;
        let mut sup = Supervisor::new(mission(
            p,
            Vec2::zeros(),
            vec![Vec2::new(6.0, 0.0)],
            300,
            OnUnknown::Stop,
            5,
        ));
        let mut planner = |q: &PlanRequest| solved(q, &[]);
        let mut state = [DroneState::at_rest(Vec2::new(2.0, 0.0))];
        let mut outcome = None;
        let mut goal_changes = 0;
        let mut last_goal = None;
        for tick in 0..=300 {
            let d = sup.step(
                &Observation {
                    tick,
                    states: &state,
                    hits: &[],
                },
                &mut planner,
            );
            if d.outcome.is_some() {
                outcome = d.outcome;
                break;
            }
            if last_goal != Some(d.goals[0]) {
                goal_changes += 1;
                last_goal = Some(d.goals[0]);
            }
            // The wall: a goal in (2.9, 3.6) is out of reach, the drone stops 0.3 m short.
            let g = d.goals[0];
            let stop = if g.x > 2.9 && g.x < 3.6 {
                Vec2::new(g.x - 0.3, g.y)
            } else {
                g
            };
            state[0] = DroneState::at_rest(stop);
        }
        if stall_ticks == 0 {
            assert_eq!(outcome, Some(Outcome::Timeout), "{goal_changes}");
        } else {
            assert_eq!(outcome, Some(Outcome::Completed), "{goal_changes}");
            assert!(sup.phases()[0].reached);
        }
    }
}

/// A backtrack whose drones cannot move (held at rest short of their goals, as two drones
/// the MPC keeps `d_min` apart on a folded backtrack path): without the stall rule it never
/// ends; with it the second path following starts after `stall_ticks` ticks.
#[test]
fn a_stalled_backtrack_ends_by_stall() {
    // The geometry of `choice_follows_the_free_triangles`: both move orders blocked.
    let pos = [
        Vec2::new(4.0, 0.0),
        Vec2::new(2.0, 0.0),
        Vec2::new(0.0, 2.0),
    ];
    let tgt = vec![
        Vec2::new(4.0, 3.0),
        Vec2::new(3.5, 1.0),
        Vec2::new(0.0, 2.0),
    ];
    // ... and the exit triangle (P1, P2, C*_2) too.
    let hits = [
        Vec2::new(3.2, 1.5),
        Vec2::new(3.85, 1.5),
        Vec2::new(3.0, 0.3),
    ];
    for stall_ticks in [0, 5] {
        let mut p = params();
        p.stall_ticks = stall_ticks;
        let mut sup = Supervisor::new(mission(
            p,
            Vec2::zeros(),
            vec![pos[0], tgt[0]],
            1000,
            OnUnknown::Stop,
            5,
        ));
        // The first target (the leader's position) is passed at once; the second: `tgt`,
        // NF = 2.
        let mut planner = |q: &PlanRequest| PlanResponse {
            solved: true,
            configuration: if q.replan { tgt.clone() } else { pos.to_vec() },
            free: 2,
            message: String::new(),
        };
        let state = pos.map(DroneState::at_rest);
        let mut exit_tick = None;
        for tick in 0..100 {
            let d = sup.step(
                &Observation {
                    tick,
                    states: &state,
                    hits: &hits,
                },
                &mut planner,
            );
            if sup.phases().len() == 2 && sup.phases()[1].backtrack_exit.is_some() {
                exit_tick = Some(tick);
                break;
            }
            assert!(d.outcome.is_none(), "{tick} {:?}", d.outcome);
        }
        let ph = sup.phases();
        assert_eq!(ph.len(), 2);
        assert_eq!(ph[1].strategy, Some(Strategy::Backtrack(2)));
        if stall_ticks == 0 {
            assert_eq!(exit_tick, None);
            assert_eq!(ph[1].backtrack_exit, None);
        } else {
            assert_eq!(ph[1].backtrack_exit, Some(BacktrackExit::Stall));
            let start = ph[1].start_tick;
            let exit = exit_tick.expect("the backtrack ended");
            assert!(exit >= start + 5 && exit <= start + 7, "{start} {exit}");
            assert_eq!(ph[1].backtrack_exit_tick, Some(exit));
        }
    }
}

#[test]
fn an_unsolvable_target_ends_the_mission_infeasible() {
    let mut sup = Supervisor::new(mission(
        params(),
        Vec2::zeros(),
        vec![Vec2::new(100.0, 0.0)],
        10,
        OnUnknown::Stop,
        5,
    ));
    let mut planner = |_: &PlanRequest| PlanResponse {
        solved: false,
        configuration: vec![],
        free: 1,
        message: "beyond reach".into(),
    };
    let state = [DroneState::at_rest(Vec2::new(2.0, 0.0))];
    let d = sup.step(
        &Observation {
            tick: 0,
            states: &state,
            hits: &[],
        },
        &mut planner,
    );
    assert_eq!(d.outcome, Some(Outcome::Infeasible));
    assert_eq!(sup.phases()[0].note, "beyond reach");
    // The chain holds.
    assert_eq!(d.goals, vec![Vec2::new(2.0, 0.0)]);
}
