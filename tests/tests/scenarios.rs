//! The shipped scenarios do what `docs/scenarios.md` says of them: the offline planner (3.3)
//! reaches every target of the known map, and the unknown obstacles we placed for thesis
//! section 4.2 are off the planned paths, or across them, as intended.

use stem_core::Vec2;
use stem_core::planner::{PlannerConfig, SolveRequest, plan};
use stem_core::scenario::{Obstacle, Scenario};

fn load(name: &str) -> Scenario {
    let path = stem_tests::workspace_path(&format!("launch/scenarios/{name}.toml"));
    match Scenario::load(&path) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

/// For each target in turn, `C*` planned from the previous configuration (the first from the
/// initial positions), and the path vertices `Γ = [P0, C*_Nd, ..., C*_1]` of (3.36).
fn phases(s: &Scenario) -> Vec<(Vec<Vec2>, Vec<Vec2>)> {
    let cfg = PlannerConfig::from_scenario(s);
    let mut current = s.initial.clone();
    let mut out = Vec::new();
    for target in &s.targets {
        let req = SolveRequest {
            current: current.clone(),
            target: *target,
            free: s.nd(),
        };
        let r = plan(&cfg, &req);
        assert!(
            r.solved_on_target(),
            "{}: target {target:?}: {:?}",
            s.name,
            r.status
        );
        let mut gamma = vec![s.ground_station];
        gamma.extend(r.configuration.iter().rev().copied());
        current = r.configuration.clone();
        out.push((r.configuration, gamma));
    }
    out
}

/// The smallest distance between the path polyline and the obstacle (0: they meet).
fn path_distance(gamma: &[Vec2], o: &Obstacle) -> f64 {
    gamma
        .windows(2)
        .map(|w| o.ellipse.segment_distance(w[0], w[1]))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn thesis_known_targets_are_admissible() {
    let s = load("thesis-known");
    let p = phases(&s);
    assert_eq!(p.len(), 2);
    // Delta in metres (docs/parameters.md): the leader sits on (11.5, 8.5).
    assert!((p[0].0[0] - Vec2::new(11.5, 8.5)).norm() <= s.params.target_tolerance);
}

#[test]
fn blocked_case_unknowns_spare_target_1_and_cut_the_way_to_target_2() {
    let s = load("thesis-unknown-blocked");
    let near = s.obstacles[6];
    let wall = s.obstacles[7];
    assert!(!near.known && !wall.known);
    let p = phases(&s);
    // Phase 1: neither unknown obstacle is on the path, and the one near target 1 is close.
    assert!(
        path_distance(&p[0].1, &near) > 1.5,
        "{}",
        path_distance(&p[0].1, &near)
    );
    assert!(
        path_distance(&p[0].1, &wall) > 2.5,
        "{}",
        path_distance(&p[0].1, &wall)
    );
    let d = near.ellipse.signed_distance(s.targets[0]);
    assert!(d > 1.0 && d < 3.0, "obstacle 7 is {d} m from target 1");
    // Phase 2: the wall crosses the planned path, and target 2 is outside it.
    assert_eq!(path_distance(&p[1].1, &wall), 0.0);
    assert!(wall.ellipse.signed_distance(s.targets[1]) > 1.0);
    // Around either end of the wall is longer than the chain: 3 x 8 m.
    let (a, _) = wall.ellipse.semi_axes();
    let axis = Vec2::new(wall.ellipse.angle().cos(), wall.ellipse.angle().sin());
    for tip in [
        wall.ellipse.center() - axis * a,
        wall.ellipse.center() + axis * a,
    ] {
        let around = (tip - s.ground_station).norm() + (s.targets[1] - tip).norm();
        assert!(around > s.nd() as f64 * s.params.tether_max, "{around}");
    }
}

#[test]
fn occluding_case_unknown_is_off_the_path_but_in_lidar_range() {
    let s = load("thesis-unknown-occluding");
    let unknown: Vec<&Obstacle> = s.obstacles.iter().filter(|o| !o.known).collect();
    assert_eq!(unknown.len(), 1);
    for (configuration, gamma) in phases(&s) {
        let off = path_distance(&gamma, unknown[0]);
        assert!(off > 2.0, "the unknown obstacle is {off} m from the path");
        let seen = unknown[0].ellipse.signed_distance(configuration[0]);
        assert!(
            seen < s.lidar.range,
            "the leader's LiDAR sees it ({seen} m)"
        );
    }
}
