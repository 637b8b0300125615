//! Scenario files (design 3.1): the TOML format, defaults and validation.
//!
//! [`Scenario::from_toml_str`] parses and validates; every parameter left out of the file takes
//! the default documented in `docs/parameters.md`, and [`Scenario::param_table`] says, for each
//! one, the value in force and whether it came from the file or the default.

use crate::Vec2;
use crate::geometry::Ellipse;
use serde::{Deserialize, Serialize};

/// Where a parameter's value came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// Written in the scenario file.
    File,
    /// The documented default.
    Default,
}

/// One row of [`Scenario::param_table`].
#[derive(Clone, Debug, Serialize)]
pub struct ParamRow {
    /// `section.name`, e.g. `params.ts`.
    pub key: String,
    /// The value in force, formatted.
    pub value: String,
    /// File or default.
    pub source: Source,
    /// Unit and meaning.
    pub doc: &'static str,
}

macro_rules! param_struct {
    (
        $(#[$meta:meta])* $name:ident, $raw:ident, $section:literal {
            $( $(#[$fmeta:meta])* $field:ident : $ty:ty = $default:expr, $doc:literal; )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq, Serialize)]
        pub struct $name {
            $( #[doc = $doc] $(#[$fmeta])* pub $field: $ty, )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $( $field: $default, )* }
            }
        }

        /// The section as written in the file: every field optional.
        #[derive(Clone, Debug, Default, Deserialize, Serialize)]
        #[serde(deny_unknown_fields)]
        pub struct $raw {
            $( #[doc = $doc] pub $field: Option<$ty>, )*
        }

        impl $raw {
            /// Fill the missing fields with defaults and record each value's source.
            pub fn resolve(&self) -> ($name, Vec<ParamRow>) {
                let d = $name::default();
                let mut rows = Vec::new();
                let v = $name {
                    $( $field: match &self.$field {
                        Some(x) => {
                            rows.push(ParamRow { key: format!("{}.{}", $section, stringify!($field)),
                                value: format!("{:?}", x), source: Source::File, doc: $doc });
                            x.clone()
                        }
                        None => {
                            rows.push(ParamRow { key: format!("{}.{}", $section, stringify!($field)),
                                value: format!("{:?}", d.$field), source: Source::Default, doc: $doc });
                            d.$field.clone()
                        }
                    }, )*
                };
                (v, rows)
            }
        }
    };
}

param_struct! {
    /// Algorithm parameters (`[params]`). Defaults: thesis table 4.2 where it gives a value,
    /// otherwise the choices of `docs/parameters.md`.
    Params, RawParams, "params" {
        ts: f64 = 0.5, "s, sampling time of the high-level loop (table 4.2)";
        horizon: usize = 5, "prediction horizon N of the FHOCP (table 4.2)";
        d_emergency: f64 = 0.5, "m, offset of the polytope reduction (3.28-3.31, table 4.2)";
        tether_max: f64 = 8.0, "m, maximum tether length (3.2, table 4.2)";
        tether_min: f64 = 2.0, "m, minimum tether length in the planner (3.2, table 4.2)";
        d_min: f64 = 1.5, "m, minimum distance between consecutive drones in the MPC (3.32h, table 4.2)";
        v_max: f64 = 1.0, "m/s, velocity bound per axis (3.48, table 4.2)";
        a_max: f64 = 2.0, "m/s^2, acceleration bound per axis (3.47, table 4.2)";
        delta: f64 = 1.0, "m, planner clearance of drones from known ellipses (3.10, table 4.2; metres, see docs)";
        sigma: f64 = 1.0, "m, planner clearance of tethers from known ellipses (3.12, table 4.2)";
        v_follow: usize = 2, "goal index increment while following (table 4.2)";
        v_backtrack: usize = 1, "goal index increment while backtracking (table 4.2)";
        tau: f64 = 0.5, "m, path sampling step (3.35)";
        drone_radius: f64 = 0.25, "m, vehicle encumbrance removed from the readings (3.3)";
        k_pos: f64 = 1.0, "1/s, low-level position gain (2.11; thesis leaves it open)";
        k_vel: f64 = 4.0, "1/s, low-level velocity gain (2.11; critically damped with k_pos = 1)";
        substep: f64 = 0.01, "s, physics integration substep (<= 10 ms)";
        alpha: f64 = 100.0, "planner weight of the leader-to-target term (3.6)";
        beta: f64 = 0.1, "planner weight of the tether-length term (3.6)";
        q_weight: f64 = 1.0, "MPC position tracking weight Q (3.33), times identity";
        tu_weight: f64 = 0.5, "MPC input-rate weight T_u (3.33), times identity";
        ellipse_q: f64 = 1.0, "axis-ratio bound q of the free-space ellipse, a/b >= q (3.24)";
        np: usize = 16, "vertices Np of the discretised free-space ellipse (3.3)";
        epsilon: f64 = 0.1, "m, vertex expansion step of the free-space polygon (3.3)";
        shrink_distance: f64 = 1.0, "m, the d_emergency shrink applies while a drone of the pair is farther than this from its target (3.3)";
        lambda: f64 = 0.05, "m, perturbation of the leader in the obstacle-check triangle (3.39)";
        check_distance: f64 = 1.5, "m, the obstacle check is active while the leader is within this distance of its goal (3.4.3)";
        goal_tolerance: f64 = 0.15, "m, a drone has reached its goal point within this distance (3.4.2)";
        target_tolerance: f64 = 0.1, "m, a drone has reached its target C* within this distance (3.4.2)";
        near_target: f64 = 1.0, "m, within this distance of C*_i the target replaces the path goal (3.4.2)";
        rest_speed: f64 = 0.02, "m/s, every drone slower than this per axis counts as at rest";
        goal_spacing: usize = 4, "path-index spacing between consecutive drones' goals (3.36, 3.66)";
        backtrack_exit_distance: f64 = 2.0, "m, backtrack_1 ends when |P1 - P2| is below this (figure 3.25 epsilon)";
    }
}

param_struct! {
    /// LiDAR model (`[lidar]`, section 2.4).
    LidarParams, RawLidar, "lidar" {
        rays: usize = 360, "beams over 360 degrees (1 degree resolution)";
        range: f64 = 8.0, "m, maximum range R_L";
        noise_std: f64 = 0.0, "m, standard deviation of Gaussian range noise";
        seed: u64 = 0, "seed of the range noise";
        ground_station: bool = true, "the ground station carries a LiDAR like the drones";
    }
}

/// `[chain]` as written.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawChain {
    /// Ground-station position, default origin.
    pub ground_station: Option<[f64; 2]>,
    /// Initial drone positions, leader first.
    pub initial: Vec<[f64; 2]>,
}

/// `[mission]` as written.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawMission {
    /// Leader targets, visited in order.
    pub targets: Vec<[f64; 2]>,
    /// Tick limit of the whole run.
    pub max_ticks: Option<u64>,
}

/// One `[[obstacle]]` as written.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawObstacle {
    /// Centre.
    pub center: [f64; 2],
    /// Semi-axes `[a_e, b_e]`.
    pub semi_axes: [f64; 2],
    /// Radians, counter-clockwise from x.
    #[serde(default)]
    pub angle: f64,
    /// Known to the planner (default) or seen only by LiDAR.
    pub known: Option<bool>,
}

/// The whole file as written.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawScenario {
    /// Scenario name.
    pub name: String,
    /// Free text.
    pub description: Option<String>,
    /// `[chain]`.
    pub chain: RawChain,
    /// `[mission]`.
    pub mission: RawMission,
    /// `[[obstacle]]` tables.
    #[serde(default, rename = "obstacle")]
    pub obstacles: Vec<RawObstacle>,
    /// `[params]`.
    #[serde(default)]
    pub params: RawParams,
    /// `[lidar]`.
    #[serde(default)]
    pub lidar: RawLidar,
}

/// An obstacle of the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obstacle {
    /// Its shape.
    pub ellipse: Ellipse,
    /// In the planner's map (true) or only seen by LiDAR (false).
    pub known: bool,
}

/// Default tick limit when `[mission] max_ticks` is absent.
pub const DEFAULT_MAX_TICKS: u64 = 3000;

/// Largest number of drones.
pub const MAX_DRONES: usize = 16;

/// A validated scenario.
#[derive(Clone, Debug)]
pub struct Scenario {
    /// Name.
    pub name: String,
    /// Description.
    pub description: String,
    /// Ground-station position P0.
    pub ground_station: Vec2,
    /// Initial positions, leader first (drone 1 .. Nd).
    pub initial: Vec<Vec2>,
    /// Leader targets in order.
    pub targets: Vec<Vec2>,
    /// Tick limit.
    pub max_ticks: u64,
    /// All obstacles, known and unknown, in file order.
    pub obstacles: Vec<Obstacle>,
    /// Parameters in force.
    pub params: Params,
    /// LiDAR parameters in force.
    pub lidar: LidarParams,
    /// Every parameter with its source.
    pub param_rows: Vec<ParamRow>,
}

impl Scenario {
    /// Number of drones Nd.
    pub fn nd(&self) -> usize {
        self.initial.len()
    }

    /// The known obstacles (the planner's map).
    pub fn known_obstacles(&self) -> Vec<Ellipse> {
        self.obstacles.iter().filter(|o| o.known).map(|o| o.ellipse).collect()
    }

    /// Every obstacle (the true world).
    pub fn all_obstacles(&self) -> Vec<Ellipse> {
        self.obstacles.iter().map(|o| o.ellipse).collect()
    }

    /// Every parameter in force with its source, `[params]` then `[lidar]`.
    pub fn param_table(&self) -> &[ParamRow] {
        &self.param_rows
    }
}
