//! One robot, split into plant and controller sides, and the in-process runner that steps them
//! all in one thread (the oracle the distributed runtime matches bit for bit), and the emulated
//! network link between hosts.

pub mod link;
pub mod robot;
pub mod runner;
