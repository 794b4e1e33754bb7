//! Control core of the secure-consensus testbed: the paper's controller as pure library code
//! (no processes, no IPC: the wire is the `wire` crate). Layers, each using only those above it:
//!
//! | layer | what it holds |
//! |---|---|
//! | [`math`] | the paper's equations: fuzzy systems, learning, plant, graph, LMIs, Theorem 5.1, controllers |
//! | [`security`] | attack models, defences, authentication |
//! | [`trace`] | what a step records: rows, flags, end-of-run reports |
//! | [`eval`] | what a trace shows: metrics, certificate coverage, attack assessment, ensemble statistics |
//! | [`sim`] | one robot (plant and controller sides) and the in-process runner |
//! | [`io`] | the scenario file, records on disk, exit codes |
//!
//! `ARCHITECTURE.md` maps each of the paper's equations to the function that implements it.

pub mod eval;
pub mod ids;
pub mod io;
pub mod limits;
pub mod math;
pub mod nan_null;
pub mod pairs;
pub mod security;
pub mod sim;
pub mod trace;

pub use ids::{RobotId, Step};

/// A robot's state `a_l = [position, velocity]`.
pub type State = nalgebra::Vector2<f64>;
