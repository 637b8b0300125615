//! The STEM navigation stack's algorithms: no IPC, no clock.
//!
//! Every stage is a plain struct with a step function; the in-process loop (`stem sim`) and the
//! process graph (`stem launch`) call the same code.

/// A point or vector of the plane, metres.
pub type Vec2 = nalgebra::Vector2<f64>;

pub mod freespace;
pub mod geometry;
pub mod lidar;
pub mod map;
pub mod model;
pub mod mpc;
pub mod offset;
pub mod path;
pub mod planner;
pub mod plant;
pub mod scenario;
pub mod sim;
pub mod steer;
pub mod strategy;
pub mod supervisor;
pub mod sweep;
pub mod tethered;
