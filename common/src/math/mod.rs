//! The paper's equations, pure: no files, clocks, processes or attack models.

pub mod control;
pub mod estimator;
pub mod fuzzy;
pub mod graph;
pub mod ipm;
pub mod lmi;
pub mod mpc;
pub mod numerics;
pub mod offline;
pub mod plant;
pub mod robustness;
pub mod rpi;
pub mod theorem;
