//! Control core of the secure-consensus testbed: the paper's controller as pure library code
//! (no processes, no IPC). See `../shared/DESIGN.md` for how each equation maps to a module.

pub mod fuzzy;
pub mod lmi;
pub mod plant;

/// A robot's state `a_l = [position, velocity]`.
pub type State = nalgebra::Vector2<f64>;
pub mod estimator;
pub mod graph;
pub mod ids;
pub mod metrics;
pub mod mpc;
pub mod numerics;
pub mod pairs;

pub use ids::{RobotId, Step};
pub mod assess;
pub mod attack;
pub mod auth;
pub mod certificate;
pub mod control;
pub mod defence;
pub mod exit;
pub mod record;
pub mod robot;
pub mod runner;
pub mod scenario;
pub mod stats;
pub mod tomlspan;
