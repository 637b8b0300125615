//! Random scenarios for sweeps: known and unknown ellipses, a chain that starts safe, reachable
//! and unreachable targets. Pure and seeded: the same `(seed, index, drones)` always gives the
//! same scenario, on any machine.

use crate::Vec2;
use crate::geometry::Ellipse;
use crate::scenario::{RawChain, RawLidar, RawMission, RawObstacle, RawParams, RawScenario};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What kind of target a generated scenario was given (for the sweep table).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetKind {
    /// Within reach of the chain and outside every obstacle (inflated).
    Reachable,
    /// Farther from the ground station than `Nd * tether_max`: no admissible configuration.
    BeyondReach,
    /// Inside an unknown obstacle: the planner cannot know, the obstacle check must stop it.
    InsideUnknown,
}

/// A generated scenario and what it is meant to test.
#[derive(Clone, Debug)]
pub struct Generated {
    /// The scenario file content.
    pub raw: RawScenario,
    /// Kind of each target.
    pub kinds: Vec<TargetKind>,
}

const TETHER_MAX: f64 = 8.0;
const DRONE_RADIUS: f64 = 0.25;

/// Generates scenario `index` of sweep `seed` with `nd` drones.
pub fn generate(seed: u64, index: usize, nd: usize) -> Generated {
    let mut rng = ChaCha8Rng::seed_from_u64(
        seed.wrapping_mul(0x2545_F491_4F6C_DD1D)
            ^ (index as u64).wrapping_mul(0x9E37_79B9)
            ^ (nd as u64) << 48,
    );
    let gs = Vec2::zeros();
    let nd = nd.clamp(1, 16);
    // A chain that starts near the GS: a random heading, 2-3.5 m between drones, gentle bends.
    let heading: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let mut chain = Vec::with_capacity(nd);
    let mut p = gs;
    let mut dir = heading;
    for _ in 0..nd {
        dir += rng.random_range(-0.5..0.5);
        p += Vec2::new(dir.cos(), dir.sin()) * rng.random_range(2.0..3.5);
        chain.push(p);
    }
    chain.reverse(); // leader first: the farthest from the GS
    let reach = nd as f64 * TETHER_MAX;
    let world = 0.75 * reach + 6.0;
    // Obstacles: rejected if they touch the initial chain or the GS (with margin).
    let count = rng.random_range(3..=(4 + nd).min(12));
    let mut obstacles: Vec<(Ellipse, bool)> = Vec::new();
    let mut attempts = 0;
    while obstacles.len() < count && attempts < 400 {
        attempts += 1;
        let c = Vec2::new(
            rng.random_range(-world..world),
            rng.random_range(-world..world),
        );
        let a: f64 = rng.random_range(0.5..2.5);
        let b = rng.random_range(0.4..a.max(0.5));
        let e = Ellipse::new(c, a, b, rng.random_range(-3.14..3.14));
        let known = rng.random_bool(0.7);
        if safe_chain(&e, &chain, gs, 0.8) {
            obstacles.push((e, known));
        }
    }
    // Targets: one or two; mostly reachable.
    let n_targets = rng.random_range(1..=2);
    let mut targets = Vec::new();
    let mut kinds = Vec::new();
    for _ in 0..n_targets {
        let roll: f64 = rng.random();
        if roll < 0.1 {
            let ang: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let t = Vec2::new(ang.cos(), ang.sin()) * (reach + rng.random_range(2.0..6.0));
            targets.push(t);
            kinds.push(TargetKind::BeyondReach);
            continue;
        }
        let unknown: Vec<&Ellipse> = obstacles
            .iter()
            .filter(|(_, k)| !k)
            .map(|(e, _)| e)
            .collect();
        if roll < 0.15 && !unknown.is_empty() {
            let e = unknown[rng.random_range(0..unknown.len())];
            targets.push(e.center());
            kinds.push(TargetKind::InsideUnknown);
            continue;
        }
        let mut placed = None;
        for _ in 0..200 {
            let ang: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let r = rng.random_range(3.0..0.7 * reach);
            let t = Vec2::new(ang.cos(), ang.sin()) * r;
            if obstacles.iter().all(|(e, _)| e.signed_distance(t) > 1.2) {
                placed = Some(t);
                break;
            }
        }
        if let Some(t) = placed {
            targets.push(t);
            kinds.push(TargetKind::Reachable);
        }
    }
    if targets.is_empty() {
        targets.push(chain[0] + Vec2::new(0.5, 0.5));
        kinds.push(TargetKind::Reachable);
    }
    let raw = RawScenario {
        name: format!("sweep-s{seed}-d{nd}-{index:04}"),
        description: Some(format!(
            "random scenario {index} of sweep seed {seed}, {nd} drones"
        )),
        chain: RawChain {
            ground_station: Some([gs.x, gs.y]),
            initial: chain.iter().map(|p| [p.x, p.y]).collect(),
        },
        mission: RawMission {
            targets: targets.iter().map(|p| [p.x, p.y]).collect(),
            max_ticks: Some(600 + 200 * nd as u64),
        },
        obstacles: obstacles
            .iter()
            .map(|(e, known)| {
                let (a, b) = e.semi_axes();
                RawObstacle {
                    center: [e.center().x, e.center().y],
                    semi_axes: [a, b],
                    angle: e.angle(),
                    known: Some(*known),
                }
            })
            .collect(),
        params: RawParams::default(),
        lidar: RawLidar::default(),
    };
    Generated { raw, kinds }
}

/// True if every drone (disc) and tether of the chain is at least `margin` from `e`, and the GS too.
fn safe_chain(e: &Ellipse, chain: &[Vec2], gs: Vec2, margin: f64) -> bool {
    if e.signed_distance(gs) < DRONE_RADIUS + margin {
        return false;
    }
    if chain
        .iter()
        .any(|p| e.signed_distance(*p) < DRONE_RADIUS + margin)
    {
        return false;
    }
    let mut prev = gs;
    for p in chain.iter().rev() {
        if e.segment_distance(prev, *p) < margin {
            return false;
        }
        prev = *p;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    #[test]
    fn generation_is_deterministic_and_valid() {
        for nd in [1, 3, 5] {
            for i in 0..30 {
                let a = generate(7, i, nd);
                let b = generate(7, i, nd);
                let ta = toml::to_string(&a.raw).unwrap_or_default();
                assert_eq!(ta, toml::to_string(&b.raw).unwrap_or_default());
                let s = Scenario::from_toml_str(&ta, "generated");
                assert!(
                    s.is_ok(),
                    "{}: {:?}\n{ta}",
                    a.raw.name,
                    s.err().map(|e| e.to_string())
                );
                assert_eq!(a.kinds.len(), a.raw.mission.targets.len());
            }
        }
    }
}
