//! Newtypes for robot identities and discrete time steps.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A robot, by 0-based index into the scenario's robot list. Shown to people 1-based
/// ("robot 1" is index 0), as the paper numbers them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct RobotId(pub u16);

impl RobotId {
    /// 0-based index.
    pub fn index(self) -> usize {
        self.0 as usize
    }

    /// From a 0-based index.
    pub fn from_index(i: usize) -> Self {
        Self(i as u16)
    }

    /// The 1-based number the paper and the user interface use.
    pub fn number(self) -> usize {
        self.index() + 1
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "robot {}", self.number())
    }
}

/// A sample instant `u` (time `u * Ts`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
pub struct Step(pub u64);

impl Step {
    /// `u - k`, or `None` before the start.
    pub fn back(self, k: u64) -> Option<Step> {
        self.0.checked_sub(k).map(Step)
    }

    /// `u + 1`.
    pub fn next(self) -> Step {
        Step(self.0 + 1)
    }
}

impl fmt::Display for Step {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "step {}", self.0)
    }
}
