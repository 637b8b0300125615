//! Why the planner has no admissible configuration: a violated constraint of a configuration
//! ([`violations`](super::violations)) or a reason that rejects a request before any solve.
//! The text of each ([`Violation`]'s `Display`) is what the summaries and the sweep's causes
//! have always shown.

use crate::Vec2;
use serde::{Deserialize, Serialize};
use std::fmt;

/// What a tether of a request is anchored to: the drone after the free ones, or the GS.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Anchor {
    /// Drone `k` (1-based), the first held one.
    Drone(usize),
    /// The ground station (every drone free).
    GroundStation,
}

impl fmt::Display for Anchor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Anchor::Drone(k) => write!(f, "drone {k}"),
            Anchor::GroundStation => f.write_str("the ground station"),
        }
    }
}

/// One violated constraint of a configuration, or one reason a request is rejected. Drones,
/// tethers and obstacles are numbered as in the messages: drones and tethers from 1 (tether
/// `i` runs from drone `i` to drone `i + 1`, the last to the GS), obstacles by their id
/// ([`super::PlannerConfig::obstacle_ids`]). `held` marks a constraint among held drones only
/// (checked with `held_tolerance`; the solve cannot change it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Violation {
    /// A drone of the configuration has a non-finite coordinate.
    NonFinite {
        /// Drone.
        drone: usize,
        /// Held drone.
        held: bool,
    },
    /// A tether is longer than `tether_max`.
    TetherLong {
        /// Tether.
        tether: usize,
        /// Its length, m.
        length: f64,
        /// `tether_max`, m.
        max: f64,
        /// Between held drones.
        held: bool,
    },
    /// A tether is shorter than `tether_min`.
    TetherShort {
        /// Tether.
        tether: usize,
        /// Its length, m.
        length: f64,
        /// `tether_min`, m.
        min: f64,
        /// Between held drones.
        held: bool,
    },
    /// A drone is inside an obstacle.
    DroneInside {
        /// Drone.
        drone: usize,
        /// Obstacle id.
        obstacle: usize,
        /// Held drone.
        held: bool,
    },
    /// A drone is nearer an obstacle than `delta`.
    DroneNear {
        /// Drone.
        drone: usize,
        /// Obstacle id.
        obstacle: usize,
        /// Distance to the obstacle, m.
        distance: f64,
        /// `delta`, m.
        need: f64,
        /// Held drone.
        held: bool,
    },
    /// A tether crosses an obstacle.
    TetherCrosses {
        /// Tether.
        tether: usize,
        /// Obstacle id.
        obstacle: usize,
        /// Between held drones.
        held: bool,
    },
    /// A tether is nearer an obstacle than `sigma`.
    TetherNear {
        /// Tether.
        tether: usize,
        /// Obstacle id.
        obstacle: usize,
        /// Distance to the obstacle, m.
        distance: f64,
        /// `sigma`, m.
        need: f64,
        /// Between held drones.
        held: bool,
    },
    /// The request's chain has no drone or more than the planner handles.
    Drones {
        /// Nd of the request.
        nd: usize,
        /// The most the planner handles.
        max: usize,
    },
    /// The request's `free` is outside `1..=Nd`.
    Free {
        /// `free` of the request.
        free: usize,
        /// Nd of the request.
        nd: usize,
    },
    /// The request has a non-finite coordinate.
    NonFiniteRequest,
    /// The target is farther from the anchor than `free` tethers reach.
    TargetBeyond {
        /// The target.
        target: Vec2,
        /// Its distance to the anchor, m.
        distance: f64,
        /// The anchor.
        anchor: Anchor,
        /// Free drones.
        free: usize,
        /// `tether_max`, m.
        tether_max: f64,
    },
    /// One free drone and a target nearer its anchor than `tether_min`.
    TargetWithinMinimum {
        /// The target.
        target: Vec2,
        /// Its distance to the anchor, m.
        distance: f64,
        /// The anchor.
        anchor: Anchor,
        /// `tether_min`, m.
        tether_min: f64,
    },
    /// The target is inside an obstacle.
    TargetInside {
        /// The target.
        target: Vec2,
        /// Obstacle id.
        obstacle: usize,
    },
    /// The target is nearer an obstacle than `delta` (less the target tolerance).
    TargetNear {
        /// The target.
        target: Vec2,
        /// Its distance to the obstacle, m.
        distance: f64,
        /// Obstacle id.
        obstacle: usize,
        /// `delta`, m.
        need: f64,
    },
    /// No start could be built for the solve.
    NoStart,
    /// A replan of a chain without drones.
    NoDrones,
}

impl Violation {
    /// A constraint among held drones only.
    pub fn held(&self) -> bool {
        match self {
            Violation::NonFinite { held, .. }
            | Violation::TetherLong { held, .. }
            | Violation::TetherShort { held, .. }
            | Violation::DroneInside { held, .. }
            | Violation::DroneNear { held, .. }
            | Violation::TetherCrosses { held, .. }
            | Violation::TetherNear { held, .. } => *held,
            _ => false,
        }
    }
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let tag = if self.held() { " (held)" } else { "" };
        match self {
            Violation::NonFinite { drone, .. } => {
                write!(f, "drone {drone} has non-finite coordinates{tag}")
            }
            Violation::TetherLong {
                tether,
                length,
                max,
                ..
            } => write!(f, "tether {tether} length {length:.3} > {max}{tag}"),
            Violation::TetherShort {
                tether,
                length,
                min,
                ..
            } => write!(f, "tether {tether} length {length:.3} < {min}{tag}"),
            Violation::DroneInside {
                drone, obstacle, ..
            } => write!(f, "drone {drone} inside obstacle {obstacle}{tag}"),
            Violation::DroneNear {
                drone,
                obstacle,
                distance,
                need,
                ..
            } => write!(
                f,
                "drone {drone} within {distance:.3} m of obstacle {obstacle} (need {need}){tag}"
            ),
            Violation::TetherCrosses {
                tether, obstacle, ..
            } => write!(f, "tether {tether} crosses obstacle {obstacle}{tag}"),
            Violation::TetherNear {
                tether,
                obstacle,
                distance,
                need,
                ..
            } => write!(
                f,
                "tether {tether} within {distance:.3} m of obstacle {obstacle} (need {need}){tag}"
            ),
            Violation::Drones { nd, max } => write!(f, "Nd = {nd} outside 1..={max}"),
            Violation::Free { free, nd } => write!(f, "free = {free} outside 1..={nd}"),
            Violation::NonFiniteRequest => f.write_str("non-finite coordinates in the request"),
            Violation::TargetBeyond {
                target,
                distance,
                anchor,
                free,
                tether_max,
            } => write!(
                f,
                "target ({}, {}) is {distance:.3} m from {anchor}, beyond {free} x {tether_max} = {} m",
                target.x,
                target.y,
                *free as f64 * tether_max
            ),
            Violation::TargetWithinMinimum {
                target,
                distance,
                anchor,
                tether_min,
            } => write!(
                f,
                "target ({}, {}) is {distance:.3} m from {anchor}, within the minimum tether length {tether_min} m",
                target.x, target.y
            ),
            Violation::TargetInside { target, obstacle } => write!(
                f,
                "target ({}, {}) is inside obstacle {obstacle}",
                target.x, target.y
            ),
            Violation::TargetNear {
                target,
                distance,
                obstacle,
                need,
            } => write!(
                f,
                "target ({}, {}) is within {distance:.3} m of obstacle {obstacle} (need {need})",
                target.x, target.y
            ),
            Violation::NoStart => f.write_str("no start could be built"),
            Violation::NoDrones => f.write_str("no drones"),
        }
    }
}
