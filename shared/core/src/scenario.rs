//! Scenario files (design 3.1): the TOML format, defaults and validation.
//!
//! [`Scenario::load`] and [`Scenario::from_toml_str`] parse and validate; every parameter left
//! out of the file takes the default documented in `docs/parameters.md`, and
//! [`Scenario::param_table`] says, for each one, the value in force and whether it came from the
//! file or the default. A rejected file gives a [`ScenarioError`]: one line per problem,
//! `FILE:LINE:COLUMN: message`, naming the field and its value. The rules are listed in
//! `docs/scenarios.md` ("Validation").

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

            /// True when the section sets no field (it is then left out of a written file).
            pub fn is_unset(&self) -> bool {
                true $( && self.$field.is_none() )*
            }

            /// Names of the fields written with a NaN or infinite value, in declaration order.
            pub fn non_finite_fields(&self) -> Vec<&'static str> {
                let mut out = Vec::new();
                $( if let Some(x) = &self.$field {
                    if !FiniteValue::is_finite_value(x) {
                        out.push(stringify!($field));
                    }
                } )*
                out
            }
        }
    };
}

/// Values of parameter fields that can be checked for NaN and infinity.
trait FiniteValue {
    fn is_finite_value(&self) -> bool;
}

impl FiniteValue for f64 {
    fn is_finite_value(&self) -> bool {
        self.is_finite()
    }
}

/// Field types that are always finite.
macro_rules! always_finite {
    ($($t:ty),*) => {
        $(impl FiniteValue for $t {
            fn is_finite_value(&self) -> bool {
                true
            }
        })*
    };
}

always_finite!(
    usize,
    u64,
    bool,
    PlantModel,
    FreeSpaceMethod,
    MpcMethod,
    PlannerMethod
);

/// An enum of a stage's methods: each variant's name in files (`name`, serde), and a `Debug`
/// that writes the name (the parameter table shows `"thesis"`).
macro_rules! method_enum {
    (
        $(#[$meta:meta])* $name:ident {
            $( $(#[$vmeta:meta])* $variant:ident = $text:literal, )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
        pub enum $name {
            $( $(#[$vmeta])* #[serde(rename = $text)] $variant, )*
        }

        impl $name {
            /// The name written in scenario files.
            pub fn name(self) -> &'static str {
                match self {
                    $( Self::$variant => $text, )*
                }
            }
        }

        impl std::fmt::Debug for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "{:?}", self.name())
            }
        }
    };
}

method_enum! {
    /// Which free-space estimator builds the polygons (`[freespace] method`).
    FreeSpaceMethod {
        /// The thesis's (3.14-3.31): the ellipse LP, its polygon expanded vertex by vertex,
        /// the `d_emergency` shrink (`crate::freespace::FreeSpace`).
        #[default]
        Thesis = "thesis",
        /// Ours, a simple baseline: the largest rectangle along the tether clear of every
        /// reading, grown one side at a time (`crate::freespace::corridor`).
        Corridor = "corridor",
    }
}

method_enum! {
    /// Which path follower computes the references (`[mpc] method`).
    MpcMethod {
        /// The thesis's FHOCP (3.32-3.33) with the recursive-feasibility fallback (3.4.4)
        /// (`crate::mpc::Mpc`).
        #[default]
        Thesis = "thesis",
    }
}

method_enum! {
    /// Which planner computes the configurations C* (`[planner] method`).
    PlannerMethod {
        /// The thesis's NLP (3.2-3.13, 3.53) solved by SQP from several starts
        /// (`crate::planner`).
        #[default]
        Thesis = "thesis",
    }
}

/// Which plant integrates the chain (`[plant] model`).
#[derive(Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum PlantModel {
    /// The control-oriented model (2.10-2.11): each drone the LTI closed loop, exact
    /// zero-order-hold substeps. The model the MPC plans with.
    #[default]
    #[serde(rename = "control-oriented")]
    ControlOriented,
    /// The model of chapter 2 (2.1, 2.5-2.9): planar translational dynamics of each drone
    /// under the same low-level controller, with variable mass, elastic tethers and winches;
    /// integrated by RK4 (`crate::tethered`).
    #[serde(rename = "tethered")]
    Tethered,
}

impl PlantModel {
    /// The name written in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Self::ControlOriented => "control-oriented",
            Self::Tethered => "tethered",
        }
    }
}

impl std::fmt::Debug for PlantModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.name())
    }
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
        clearance_margin: f64 = 0.05, "m, clearance the free space keeps from every reading beyond drone_radius, for drones and tethers (ours; a tether nearer than that keeps what it has, never less than drone_radius; docs/freespace.md)";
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
        stall_ticks: usize = 10, "ticks a path following may stand still (every drone at rest, goals unchanged, some drone not on its goal) before its goals advance as if reached, or its gathering ends; a backtrack that stands still this long ends (ours; 0 disables)";
        goal_spacing: usize = 4, "path-index spacing between consecutive drones' goals (3.36, 3.66)";
        backtrack_exit_distance: f64 = 0.5, "m, a backtrack ends once the leader is this close to the end of its backtrack path, the chain reeled in (figure 3.25 epsilon)";
        backtrack_resume_distance: f64 = 3.0, "m, an exit triangle ends a backtrack only once the leader is this close to the point where the second path following resumes (3.69)";
        v_margin: f64 = -1.0, "m/s, by how much the MPC tightens v_max against model and estimate error; negative: derived from [plant] (docs/plant.md; 0 for the exact, noise-free plant)";
        a_margin: f64 = -1.0, "m/s^2, by how much the MPC tightens a_max against model and estimate error; negative: derived from [plant] (docs/plant.md)";
        d_margin: f64 = -1.0, "m, by how much the MPC widens d_min against model and estimate error; negative: derived from [plant] (docs/plant.md)";
        offset_gain: f64 = 0.2, "weight of the newest residual in the reference-offset estimate of the disturbance observer (0 turns it off; docs/plant.md)";
        offset_max: f64 = 0.3, "m, largest reference offset the disturbance observer corrects";
    }
}

param_struct! {
    /// LiDAR model (`[lidar]`, section 2.4).
    LidarParams, RawLidar, "lidar" {
        rays: usize = 360, "beams over 360 degrees (1 degree resolution)";
        range: f64 = 8.0, "m, maximum range R_L";
        noise_std: f64 = 0.0, "m, standard deviation of Gaussian range noise";
        seed: u64 = 0, "seed of the range noise and dropouts";
        ground_station: bool = true, "the ground station carries a LiDAR like the drones";
        dropout: f64 = 0.0, "probability that a beam returns nothing (reads the maximum range), per beam and scan";
    }
}

param_struct! {
    /// The plant and the state estimate (`[plant]`). The tethered model's defaults describe a
    /// small quadcopter; `docs/plant.md` gives the sources.
    PlantParams, RawPlant, "plant" {
        model: PlantModel = PlantModel::ControlOriented, "\"control-oriented\" (2.10-2.11, exact ZOH) or \"tethered\" (2.1, 2.5-2.9, RK4)";
        substep: f64 = 0.001, "s, RK4 step of the tethered model (<= 1 ms)";
        drone_mass: f64 = 1.5, "kg, vehicle mass without winch and cable (2.1)";
        winch_mass: f64 = 0.2, "kg, winch with an empty drum (2.5)";
        winch_radius: f64 = 0.02, "m, external drum radius r_e (2.5-2.9)";
        winch_inner_radius: f64 = 0.015, "m, internal drum radius r_i (2.6)";
        winch_friction: f64 = 1e-4, "N m s/rad, viscous winch friction (2.9)";
        winch_torque_min: f64 = -0.2, "N m, lower winch torque bound (2.9; negative reels in)";
        winch_torque_max: f64 = 0.2, "N m, upper winch torque bound (2.9; positive pays out)";
        cable_density: f64 = 0.01, "kg/m, tether mass per length (2.5)";
        tether_stiffness: f64 = 2000.0, "N/m, tether stiffness K_t (2.8)";
        tension_ref: f64 = 0.5, "N, tension the winch controller holds on a taut tether";
        winch_stiffness: f64 = 200.0, "N/m, winch controller gain on the unwound-length error";
        winch_damping: f64 = 30.0, "N s/m, winch controller gain on the unwinding-rate error";
        state_noise_std: f64 = 0.0, "m, standard deviation of the Gaussian noise on the positions the stack sees (either model)";
        velocity_noise_std: f64 = 0.0, "m/s, standard deviation of the Gaussian noise on the velocities the stack sees (either model)";
        seed: u64 = 0, "seed of the state-estimate noise";
    }
}

param_struct! {
    /// The free-space stage (`[freespace]`).
    FreeSpaceSection, RawFreeSpace, "freespace" {
        method: FreeSpaceMethod = FreeSpaceMethod::Thesis, "\"thesis\" (3.14-3.31: ellipse LP, expansion, shrink) or \"corridor\" (ours: the largest reading-free rectangle along the tether; docs/freespace.md)";
    }
}

param_struct! {
    /// The path follower (`[mpc]`).
    MpcSection, RawMpc, "mpc" {
        method: MpcMethod = MpcMethod::Thesis, "\"thesis\" (the FHOCP 3.32-3.33 with the fallback of 3.4.4)";
    }
}

param_struct! {
    /// The planner (`[planner]`).
    PlannerSection, RawPlanner, "planner" {
        method: PlannerMethod = PlannerMethod::Thesis, "\"thesis\" (the NLP 3.2-3.13 by SQP, the fewest drones moved first 3.53)";
    }
}

/// The method chosen for each replaceable stage (`[freespace]`, `[mpc]`, `[planner]`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Methods {
    /// `[freespace] method`.
    pub freespace: FreeSpaceMethod,
    /// `[mpc] method`.
    pub mpc: MpcMethod,
    /// `[planner] method`.
    pub planner: PlannerMethod,
}

/// Largest RK4 step of the tethered plant, s (issue 9: 1 ms or finer).
pub const MAX_TETHERED_SUBSTEP: f64 = 0.001;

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
    /// What the chain does when the obstacle check finds an unknown obstacle on its path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub on_unknown: Option<OnUnknown>,
    /// Replans for one target before the run ends `blocked` (`on_unknown = "replan"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_replans: Option<u32>,
    /// What the mission does after a target it cannot reach.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub on_unreachable: Option<OnUnreachable>,
}

/// `[mission] on_unknown`: what the chain does when the obstacle check (3.37-3.42) finds an
/// unknown obstacle on its path.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnUnknown {
    /// The thesis: the chain stops and the run ends `blocked`.
    Stop,
    /// Beyond the thesis: the chain holds, maps what its LiDARs have seen and replans around
    /// it, up to `max_replans` times per target.
    #[default]
    Replan,
}

/// `[mission] on_unreachable`: what the mission does once a target has ended unreached
/// (`blocked` or `infeasible`). Default: `next` with `on_unknown = "replan"`, `end` with
/// `"stop"` (the thesis).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnUnreachable {
    /// The run ends with that target's outcome (the thesis).
    #[default]
    End,
    /// Beyond the thesis: the target is given up (its outcome in its phase) and the chain goes
    /// on to the next one; the run's outcome is the first given-up target's.
    Next,
}

impl OnUnreachable {
    /// The default for an `on_unknown`.
    pub fn default_for(on_unknown: OnUnknown) -> Self {
        match on_unknown {
            OnUnknown::Stop => OnUnreachable::End,
            OnUnknown::Replan => OnUnreachable::Next,
        }
    }
}

/// Default `[mission] max_replans`.
pub const DEFAULT_MAX_REPLANS: u32 = 5;

/// Largest `[mission] max_replans` (each replan is a planner call with the mapped obstacles).
pub const MAX_REPLANS: u32 = 100;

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
    /// `[plant]`.
    #[serde(default)]
    pub plant: RawPlant,
    /// `[freespace]`.
    #[serde(default, skip_serializing_if = "RawFreeSpace::is_unset")]
    pub freespace: RawFreeSpace,
    /// `[mpc]`.
    #[serde(default, skip_serializing_if = "RawMpc::is_unset")]
    pub mpc: RawMpc,
    /// `[planner]`.
    #[serde(default, skip_serializing_if = "RawPlanner::is_unset")]
    pub planner: RawPlanner,
}

/// An obstacle of the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obstacle {
    /// Its shape.
    pub ellipse: Ellipse,
    /// In the planner's map (true) or only seen by LiDAR (false).
    pub known: bool,
}

/// The six ellipses of thesis table 4.1 (the world of chapter 4), in table order.
pub fn thesis_table_4_1() -> Vec<Ellipse> {
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    [
        (3.5, 3.0, 1.5, 1.0, 0.0),
        (12.0, 11.0, 2.0, 1.0, 0.0),
        (11.5, 4.0, 2.5, 1.0, FRAC_PI_2),
        (7.0, 5.0, 1.0, 1.25, FRAC_PI_2),
        (6.5, 9.0, 2.0, 1.0, FRAC_PI_4),
        (1.0, 9.0, 1.0, 2.5, PI),
    ]
    .iter()
    .map(|&(x, y, a, b, t)| Ellipse::new(Vec2::new(x, y), a, b, t))
    .collect()
}

/// Default tick limit when `[mission] max_ticks` is absent.
pub const DEFAULT_MAX_TICKS: u64 = 3000;

/// Largest number of drones.
pub const MAX_DRONES: usize = 16;

/// Largest absolute value, m, of a coordinate (positions, targets, obstacle centres) and of a
/// semi-axis: a typo guard that also keeps the squares of the geometry far from overflow.
pub const MAX_COORDINATE: f64 = 1e6;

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
    /// `[mission] on_unknown`.
    pub on_unknown: OnUnknown,
    /// `[mission] max_replans`.
    pub max_replans: u32,
    /// `[mission] on_unreachable` (its default resolved).
    pub on_unreachable: OnUnreachable,
    /// All obstacles, known and unknown, in file order.
    pub obstacles: Vec<Obstacle>,
    /// Parameters in force.
    pub params: Params,
    /// LiDAR parameters in force.
    pub lidar: LidarParams,
    /// Plant and state-estimate parameters in force.
    pub plant: PlantParams,
    /// The method of each replaceable stage.
    pub methods: Methods,
    /// Every parameter with its source.
    pub param_rows: Vec<ParamRow>,
    /// The TOML text the scenario was read from (recordings carry it, so that a replay
    /// flies the same scenario); empty for a scenario built in code.
    pub source: String,
}

impl Scenario {
    /// Number of drones Nd.
    pub fn nd(&self) -> usize {
        self.initial.len()
    }

    /// The known obstacles (the planner's map).
    pub fn known_obstacles(&self) -> Vec<Ellipse> {
        self.obstacles
            .iter()
            .filter(|o| o.known)
            .map(|o| o.ellipse)
            .collect()
    }

    /// Every obstacle (the true world).
    pub fn all_obstacles(&self) -> Vec<Ellipse> {
        self.obstacles.iter().map(|o| o.ellipse).collect()
    }

    /// Every parameter in force with its source: `[params]`, `[lidar]`, `[plant]`, then the
    /// stage methods (`[freespace]`, `[mpc]`, `[planner]`).
    pub fn param_table(&self) -> &[ParamRow] {
        &self.param_rows
    }
}

/// Largest number of LiDAR beams accepted in `[lidar] rays` (a quarter of a degree).
pub const MAX_RAYS: usize = 1440;

/// Largest prediction horizon accepted in `[params] horizon` (a typo guard: the FHOCP grows
/// with the horizon and 100 steps are 50 s at the thesis's `ts`).
pub const MAX_HORIZON: usize = 100;

/// Largest vertex count accepted in `[params] np` (a typo guard for the free-space polygon).
pub const MAX_NP: usize = 256;

/// Largest scenario file read, bytes (1 MiB): [`MAX_OBSTACLES`] obstacles and [`MAX_TARGETS`]
/// targets written out take about 400 KB.
pub const MAX_FILE_BYTES: u64 = 1 << 20;

/// Most leader targets in `[mission] targets`: each is one planner call and one phase in the
/// summary. A soak of [`MAX_TICKS`] ticks visits at most one target per 6 ticks (8 334).
pub const MAX_TARGETS: usize = 10_000;

/// Most obstacles: every LiDAR beam of every sensor is cast against each, every tick, and the
/// audit checks each at every substep.
pub const MAX_OBSTACLES: usize = 1000;

/// Largest `[mission] max_ticks`. `ticks.jsonl` takes 2-30 KB per tick (3 to 16 drones), and the
/// in-process loop keeps the tick times: 50 000 ticks (7 simulated hours at `ts` = 0.5 s) are at
/// most about 1.5 GB of recording.
pub const MAX_TICKS: u64 = 50_000;

/// Most physics substeps per tick (`ts / substep`, for `[params]` and for the tethered plant's
/// `[plant] substep`): a tick's substeps are integrated, audited and kept for the trajectory.
pub const MAX_SUBSTEPS_PER_TICK: f64 = 10_000.0;

/// Largest `[lidar] range`, m: a beam that hits nothing reads the range, and the free-space
/// polygon grows towards it in steps of `[params] epsilon`.
pub const MAX_RANGE: f64 = 1000.0;

/// Most free-space growth steps per vertex, `range / epsilon`.
pub const MAX_GROWTH_STEPS: f64 = 20_000.0;

/// Most problems listed in one [`ScenarioError`]; the rest are counted in a last line.
pub const MAX_LISTED_ISSUES: usize = 20;

impl RawScenario {
    /// Parses the TOML text of a scenario file into its raw, unvalidated form.
    ///
    /// Errors ([`ErrorKind::Syntax`]): malformed TOML, wrong types, missing required keys and
    /// unknown keys, each with the line and column and what was expected. `file` only names the
    /// file in the messages.
    pub fn from_toml_str(text: &str, file: &str) -> Result<RawScenario, ScenarioError> {
        toml::from_str::<RawScenario>(text).map_err(|e| {
            let offset = e.span().map(|s| s.start);
            let location = offset.map(|o| Location::from_offset(text, o));
            let context = offset.and_then(|o| Locator::new(text).context_at(o));
            let message = e.message().trim().replace('\n', " ");
            let message = match context {
                // On the offending key itself (unknown field, duplicate key): name its table.
                Some(Context::Key { table }) if !table.is_empty() => {
                    format!("{message} (in [{}])", table.join("."))
                }
                Some(Context::Value { path }) => format!("{}: {message}", path.join(".")),
                _ => message,
            };
            ScenarioError::single(file, ErrorKind::Syntax, location, message)
        })
    }
}

impl Scenario {
    /// Parses and validates a scenario file's text (design 3.1).
    ///
    /// `file` names the file in the messages. Errors: [`ErrorKind::Syntax`] as
    /// [`RawScenario::from_toml_str`]; [`ErrorKind::Invalid`] with every problem found by
    /// the checks of `docs/scenarios.md` ("Validation"), each with its line and column.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
        let raw = RawScenario::from_toml_str(text, file)?;
        let mut s = validate(&raw, file, &Locator::new(text))?;
        s.source = text.to_string();
        Ok(s)
    }

    /// Reads, parses and validates a scenario file. A missing or unreadable file is an
    /// [`ErrorKind::Io`] error naming the path.
    pub fn load(path: &std::path::Path) -> Result<Scenario, ScenarioError> {
        let file = path.display().to_string();
        let text = read_scenario_text(path).map_err(|e| {
            ScenarioError::single(
                &file,
                ErrorKind::Io,
                None,
                format!("cannot read the scenario file: {e}"),
            )
        })?;
        Scenario::from_toml_str(&text, &file)
    }

    /// Validates a scenario built in code (no file, so no line numbers); the same checks as
    /// [`Scenario::from_toml_str`]. `file` names the scenario in the messages.
    pub fn from_raw(raw: &RawScenario, file: &str) -> Result<Scenario, ScenarioError> {
        validate(raw, file, &Locator::none())
    }
}

/// The text of a scenario file: a regular file (a FIFO, a device or a directory would block
/// or mislead the reader) of at most [`MAX_FILE_BYTES`], read once.
pub fn read_scenario_text(path: &std::path::Path) -> std::io::Result<String> {
    use std::io::Read;
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file",
        ));
    }
    if meta.len() > MAX_FILE_BYTES {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!(
                "{} bytes; at most {MAX_FILE_BYTES} bytes are read",
                meta.len()
            ),
        ));
    }
    let mut text = String::new();
    std::fs::File::open(path)?
        .take(MAX_FILE_BYTES + 1)
        .read_to_string(&mut text)?;
    if text.len() as u64 > MAX_FILE_BYTES {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("longer than {MAX_FILE_BYTES} bytes"),
        ));
    }
    Ok(text)
}

mod error;
mod validate;

use error::*;
pub use error::{ErrorKind, Issue, Location, ScenarioError};
use validate::*;

#[cfg(test)]
mod tests;
