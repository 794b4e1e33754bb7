//! Scenarios: one TOML file holds every parameter of a run.
//!
//! [`Scenario::default`] is the paper's example (Table 1, eqs. 93, 94, 96, `Y_d`, `Y_v`) plus the
//! values the paper does not give, each chosen and documented on its field. The bundled
//! `scenarios/paper.toml` spells out the same values and a test keeps the two equal.
//!
//! Unknown fields are errors (serde `deny_unknown_fields`); invalid values are errors that name
//! the field and, when it came from a file, the line. `--set key=value` overrides any field.
//!
//! | module | holds |
//! |---|---|
//! | this file | the [`Scenario`], its errors, and what it says directly (sizes, periods, hash) |
//! | `sections` | one struct per TOML section, with the defaults and the reasons for them |
//! | `load` | reading a file, `--set` overrides, and turning errors into file, line and field |
//! | `seam` | the parameter structs of the math and the runners, derived from the sections |
//! | `validate` | every value's check, section by section, with the field's path |

mod load;
mod seam;
mod sections;
mod validate;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::io::source::SourceError;
use crate::limits;
use crate::math::control::SmcGains;
use crate::math::estimator::NominalModel;
use crate::math::plant::DuffingParams;
use crate::{RobotId, State};

pub use sections::*;

/// The paper's scenario file, bundled.
pub const PAPER_TOML: &str = include_str!("../../../../scenarios/paper.toml");

/// The sections a scenario file must state (the rest default to the paper's values).
pub const REQUIRED_SECTIONS: [&str; 2] = ["run", "graph"];

/// Errors loading a scenario.
#[derive(Debug, Error)]
pub enum ScenarioError {
    /// The file could not be read, or is not TOML of the right shape.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// A value that parses but is not valid.
    #[error("{}: {field}: {reason}", location(.origin, *.line))]
    Invalid {
        /// File name or `--set`.
        origin: String,
        /// 1-based line of the field in the file, when known.
        line: Option<usize>,
        /// Dotted field path, e.g. `fuzzy.levels[1]`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A malformed `--set` argument.
    #[error("--set {arg}: {reason}")]
    Override {
        /// The argument.
        arg: String,
        /// What is wrong.
        reason: String,
    },
}

fn location(origin: &str, line: Option<usize>) -> String {
    match line {
        Some(l) => format!("{origin}:{l}"),
        None => origin.to_string(),
    }
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Name, the start of the run directory's name: letters, digits, `-`, `_`, `.` (not first),
    /// at most 64; empty names the directory `run`.
    pub name: String,
    /// Sampling and initial conditions.
    pub run: RunSection,
    /// Plant parameters (eq. 94).
    pub plant: DuffingParams,
    /// Communication graph.
    pub graph: GraphSection,
    /// Delay.
    pub delay: DelaySection,
    /// Fuzzy systems.
    pub fuzzy: FuzzySection,
    /// Controller.
    pub control: ControlSection,
    /// Robust MPC.
    pub mpc: MpcSection,
    /// Sliding-mode baseline.
    pub smc: SmcGains,
    /// The nominal model the baselines use.
    pub nominal: NominalModel,
    /// Distributed runtime.
    pub runtime: RuntimeSection,
    /// Defences.
    pub security: SecuritySection,
    /// Hosts (one unless stated).
    #[serde(skip_serializing_if = "HostsSection::is_single")]
    pub hosts: HostsSection,
}

impl Scenario {
    /// A 64-bit FNV-1a hash of the scenario's canonical TOML: processes started with different
    /// scenarios refuse to run together (a consistency check, not a security measure).
    pub fn hash(&self) -> u64 {
        crate::io::fnv1a(self.to_toml().as_bytes())
    }

    /// The scenario as TOML (for the run directory's copy).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a scenario always serialises")
    }

    /// `Ts` as a duration: a real-time run's tick period.
    pub fn sample_period(&self) -> std::time::Duration {
        limits::validated_seconds(self.run.ts_s)
    }

    /// `runtime.step_deadline_s` as a duration.
    pub fn step_deadline(&self) -> std::time::Duration {
        limits::validated_seconds(self.runtime.step_deadline_s)
    }

    /// `runtime.join_timeout_s` as a duration.
    pub fn join_timeout(&self) -> std::time::Duration {
        limits::validated_seconds(self.runtime.join_timeout_s)
    }

    /// Number of robots `w`.
    pub fn robots(&self) -> usize {
        self.run.initial_states.len()
    }

    /// Number of steps of the run.
    pub fn steps(&self) -> u64 {
        (self.run.duration_s / self.run.ts_s).round() as u64
    }

    /// Initial state of a robot.
    pub fn initial_state(&self, l: RobotId) -> State {
        let s = self.run.initial_states[l.index()];
        State::new(s[0], s[1])
    }
}

#[cfg(test)]
mod tests;
