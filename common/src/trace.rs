//! What every runtime records: one row per robot and step ([`StepRecord`]), its flag bits, and
//! what a robot reports when the run ends ([`AgentReport`]). Plain data: the simulation writes it,
//! the evaluation and the records read it, the wire carries it.

use serde::{Deserialize, Serialize};

use crate::math::mpc::{MpcStatus, SolveRecord};
use crate::RobotId;

/// Bit flags recorded per step and robot.
pub mod flags {
    /// A neighbour's sample for `u - T` was missing; an older one was held.
    pub const MISSING_SAMPLE: u32 = 1;
    /// The measurement was not finite; the last good one was used.
    pub const MEASUREMENT_REJECTED: u32 = 1 << 1;
    /// `v2` was saturated at `vmax`.
    pub const SATURATED: u32 = 1 << 2;
    /// The fuzzy systems fired no rule.
    pub const FUZZY_FALLBACK: u32 = 1 << 3;
    /// The learning update was skipped.
    pub const LEARNING_SKIPPED: u32 = 1 << 4;
    /// No measurement this step (sensor denial of service); the last good one was held.
    pub const MEASUREMENT_MISSING: u32 = 1 << 5;
    /// The measurement failed a plausibility test (alarm).
    pub const MEASUREMENT_IMPLAUSIBLE: u32 = 1 << 6;
    /// The measurement failed a consistency test (alarm).
    pub const MEASUREMENT_INCONSISTENT: u32 = 1 << 7;
    /// The controller used the one-step prediction instead of the measurement.
    pub const MEASUREMENT_PREDICTED: u32 = 1 << 8;
    /// The measurement guard re-synchronised (took a value that failed a test).
    pub const MEASUREMENT_RESYNCED: u32 = 1 << 9;
    /// A neighbour sample failed a plausibility test (alarm).
    pub const SAMPLE_IMPLAUSIBLE: u32 = 1 << 10;
    /// A neighbour sample failed a consistency test (alarm).
    pub const SAMPLE_INCONSISTENT: u32 = 1 << 11;
    /// A neighbour term used a prediction.
    pub const SAMPLE_PREDICTED: u32 = 1 << 12;
    /// The W-MSR filter removed a neighbour value.
    pub const SAMPLE_TRIMMED: u32 = 1 << 13;
    /// A sample guard re-synchronised.
    pub const SAMPLE_RESYNCED: u32 = 1 << 14;
    /// A sample failed authentication (bad tag or replayed sequence number).
    pub const SAMPLE_FORGED: u32 = 1 << 15;
    /// Every flag by its name in outputs, in the order of its bit.
    pub const NAMES: [(&str, u32); 16] = [
        ("missing_sample", MISSING_SAMPLE),
        ("measurement_rejected", MEASUREMENT_REJECTED),
        ("saturated", SATURATED),
        ("fuzzy_fallback", FUZZY_FALLBACK),
        ("learning_skipped", LEARNING_SKIPPED),
        ("measurement_missing", MEASUREMENT_MISSING),
        ("measurement_implausible", MEASUREMENT_IMPLAUSIBLE),
        ("measurement_inconsistent", MEASUREMENT_INCONSISTENT),
        ("measurement_predicted", MEASUREMENT_PREDICTED),
        ("measurement_resynced", MEASUREMENT_RESYNCED),
        ("sample_implausible", SAMPLE_IMPLAUSIBLE),
        ("sample_inconsistent", SAMPLE_INCONSISTENT),
        ("sample_predicted", SAMPLE_PREDICTED),
        ("sample_trimmed", SAMPLE_TRIMMED),
        ("sample_resynced", SAMPLE_RESYNCED),
        ("sample_forged", SAMPLE_FORGED),
    ];

    /// Any alarm of the measurement guard.
    pub const MEASUREMENT_ALARM: u32 = MEASUREMENT_IMPLAUSIBLE | MEASUREMENT_INCONSISTENT;
    /// Any alarm of a sample guard.
    pub const SAMPLE_ALARM: u32 = SAMPLE_IMPLAUSIBLE | SAMPLE_INCONSISTENT;
}

/// One row of the trajectory: one robot at one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Step `u`.
    pub step: u64,
    /// Robot.
    pub robot: RobotId,
    /// Time `u Ts` in seconds.
    pub t_s: f64,
    /// True state `a_l(u)`.
    pub state: [f64; 2],
    /// Measured state used by the controller.
    pub measured: [f64; 2],
    /// `v1`.
    pub v1: f64,
    /// `v2`.
    pub v2: f64,
    /// Applied command `v`.
    pub v: f64,
    /// Consensus error `d_l(u)`.
    pub d: [f64; 2],
    /// `h_hat(a(u))`.
    pub h_hat: f64,
    /// `k_hat(a(u))`.
    pub k_hat: f64,
    /// True input gain over the one `v2` was divided by: the polytope's `gamma` scale the loop
    /// ran at (ground truth; [`crate::eval::certificate`]).
    pub gain_ratio: f64,
    /// Velocity prediction error `xi` (NaN at step 0).
    pub xi: f64,
    /// MPC status.
    pub mpc: MpcStatus,
    /// [`flags`] bits.
    pub flags: u32,
    /// The MPC solve attempted at this step (its time is statistics, not trajectory).
    pub solve: Option<SolveRecord>,
}

/// Counters of the controller side.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct NodeCounters {
    /// Samples accepted.
    pub samples_accepted: u64,
    /// Samples refused, by reason.
    pub samples_rejected: crate::security::sample::RejectionCounts,
    /// Neighbour terms that used a held sample.
    pub samples_missing: u64,
    /// Measurements rejected as non-finite.
    pub measurements_rejected: u64,
    /// Steps without a measurement (denied).
    pub measurements_missing: u64,
    /// Measurement alarms.
    pub measurement_alarms: crate::security::defence::GuardAlarms,
    /// Steps that used the prediction instead of the measurement.
    pub measurements_predicted: u64,
    /// Re-synchronisations of the measurement guard.
    pub measurement_resyncs: u64,
    /// Sample alarms.
    pub sample_alarms: crate::security::defence::GuardAlarms,
    /// Neighbour terms that used a prediction.
    pub samples_predicted: u64,
    /// Re-synchronisations of sample guards.
    pub sample_resyncs: u64,
    /// Neighbour values removed by W-MSR.
    pub samples_trimmed: u64,
    /// Samples accepted that an outsider made (spoofed or replayed): the authentication's miss.
    pub outsider_accepted: u64,
    /// Samples accepted that a compromised sender corrupted.
    pub insider_accepted: u64,
    /// Samples refused on arrival because they claim a step more than [`crate::sim::robot::MAX_AHEAD`] steps
    /// ahead of this robot, or arrive while [`crate::sim::robot::MAX_OFFERED`] are already waiting: a flood of
    /// far-future forgeries cannot grow the robot's memory.
    pub samples_early: u64,
}

/// What an agent reports when the run ends: its counters (sent as postcard bytes on the
/// wire's `report` channel; built directly in-process).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentReport {
    /// Robot index, 0-based (written 1-based in `summary.json`, as robots are numbered
    /// everywhere a user reads them; 0-based on the wire).
    #[serde(with = "one_based")]
    pub robot: u16,
    /// Controller-side counters (samples accepted, rejected by reason, missing, measurements).
    pub counters: NodeCounters,
    /// Failed MPC solves by solver status.
    pub failed_by_status: Vec<(crate::math::lmi::LmiStatus, u64)>,
    /// Solves the dense method handed to clarabel (`mpc.solver = "dense"`).
    pub dense_fallbacks: u64,
    /// Attack commands applied and refused (malformed, or not applicable here).
    pub injections: Injections,
    /// First and last step at which an attack command was applied (whoever sent it: the
    /// registered attacker, or an operator's `attacker --run DIR`).
    pub injection_steps: Option<StepSpan>,
    /// Control messages this agent refused: forged headers, ticks and attack commands,
    /// replayed attack commands.
    pub control: crate::security::auth::ControlRefusals,
}

/// What a robot's attack-injection port did with the commands that came due
/// (`{"applied": n, "refused": m}` in `summary.json`; an older summary's `[n, m]` still reads).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Injections {
    /// Applied.
    pub applied: u64,
    /// Refused when due: malformed, or not applicable to this robot.
    pub refused: u64,
}

impl Injections {
    /// Counts one due command, applied or refused.
    pub fn count(&mut self, applied: bool) {
        if applied {
            self.applied += 1;
        } else {
            self.refused += 1;
        }
    }
}

/// The first and the last step of something that happened (`{"first": u, "last": v}`; an
/// older summary's `[u, v]` still reads).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StepSpan {
    /// The first step.
    pub first: u64,
    /// The last step.
    pub last: u64,
}

impl StepSpan {
    /// The span of one step.
    pub fn at(u: u64) -> Self {
        Self { first: u, last: u }
    }

    /// The span grown to reach step `u`.
    pub fn through(self, u: u64) -> Self {
        Self {
            first: self.first.min(u),
            last: self.last.max(u),
        }
    }
}

/// A robot index read and written 1-based where people read it (JSON) and as the index on the
/// wire (postcard).
mod one_based {
    use serde::de::Error as _;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(index: &u16, s: S) -> Result<S::Ok, S::Error> {
        if s.is_human_readable() {
            (u32::from(*index) + 1).serialize(s)
        } else {
            index.serialize(s)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u16, D::Error> {
        if !d.is_human_readable() {
            return u16::deserialize(d);
        }
        let number = u32::deserialize(d)?;
        number
            .checked_sub(1)
            .and_then(|i| u16::try_from(i).ok())
            .ok_or_else(|| D::Error::custom(format!("robot {number}: robots are numbered from 1")))
    }
}

/// The first robot whose true state went non-finite: the plant diverged (a forcing or a
/// coefficient too large for `f64`), and the run cannot go on meaningfully.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Divergence {
    /// The robot.
    pub robot: RobotId,
    /// The step whose row shows it.
    pub step: u64,
}

impl Divergence {
    /// The first row of `rows` whose true state is not finite.
    pub fn find(rows: &[StepRecord]) -> Option<Self> {
        rows.iter()
            .find(|r| !r.state.iter().all(|x| x.is_finite()))
            .map(|r| Self {
                robot: r.robot,
                step: r.step,
            })
    }
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "robot {}'s state is not finite at step {}: the plant diverged",
            self.robot.number(),
            self.step
        )
    }
}

#[cfg(test)]
mod tests {
    use super::flags;

    #[test]
    fn the_flag_names_cover_each_bit_once_in_order() {
        for (i, (name, bit)) in flags::NAMES.iter().enumerate() {
            assert_eq!(*bit, 1 << i, "{name}");
        }
        let names: std::collections::BTreeSet<&str> =
            flags::NAMES.iter().map(|(n, _)| *n).collect();
        assert_eq!(names.len(), flags::NAMES.len());
        // The alarms are unions of named bits, not bits of their own.
        let all = flags::NAMES.iter().fold(0, |a, (_, b)| a | b);
        assert_eq!(all & flags::MEASUREMENT_ALARM, flags::MEASUREMENT_ALARM);
        assert_eq!(all & flags::SAMPLE_ALARM, flags::SAMPLE_ALARM);
    }
}
