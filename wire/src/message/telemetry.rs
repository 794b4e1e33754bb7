//! Agent -> coordinator: the step's acknowledgement with its record and counters.

use common::math::mpc::MpcStatus;
use common::math::mpc::SolveRecord;
use common::security::auth::TAG_LEN;
use common::security::sample::Rejection;
use common::trace::StepRecord;
use common::RobotId;
use iceoryx2::prelude::ZeroCopySend;

/// One robot's record of one step: the step's acknowledgement to the coordinator.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusTelemetry")]
#[repr(C)]
pub struct Telemetry {
    /// Step.
    pub step: u64,
    /// Robot index.
    pub robot: u16,
    /// [`MpcStatus`] as `u8`.
    pub mpc: u8,
    /// 1 if the MPC attempted a solve this step.
    pub solve_attempted: u8,
    /// 1 if that solve was usable.
    pub solve_ok: u8,
    /// Record flags.
    pub flags: u32,
    /// Solve wall time (us).
    pub solve_us: u32,
    /// Solve iterations.
    pub solve_iterations: u32,
    /// True state.
    pub state: [f64; 2],
    /// The measurement the controller used (after the guard).
    pub measured: [f64; 2],
    /// What the sensor read this step, before any screening (NaN when the measurement was
    /// denied; the row's own `measured` for rows made without a sensor, and 0 in
    /// acknowledgements): what a replay feeds the controller side.
    pub sensed: [f64; 2],
    /// `[v1, v2, v]`.
    pub input: [f64; 3],
    /// Consensus error.
    pub d: [f64; 2],
    /// `[h_hat, k_hat, xi, gain_ratio]`.
    pub model: [f64; 4],
    /// Neighbour samples refused so far, by reason ([`Rejection::ALL`]'s order), then those
    /// refused on arrival as too far ahead (`samples_early`); 0 in acknowledgements.
    pub refused: [u32; REFUSAL_REASONS],
    /// What the robot's attack-injection port did with the commands it got so far (0 in
    /// acknowledgements): how an attacker learns whether its commands took.
    pub commands: CommandCounts,
    /// Signed by the robot (or the attacker, for its acknowledgements).
    pub tag: [u8; TAG_LEN],
}

/// A robot's attack-injection port's counts of the commands it got: applied, refused when due
/// (another robot's, not applicable here, non-finite), and refused on arrival by reason.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("SecureConsensusCommandCounts")]
#[repr(C)]
pub struct CommandCounts {
    /// Applied to the plant side or an outgoing edge.
    pub applied: u32,
    /// Authentic, but not for this robot or not applicable (refused when due).
    pub not_applied: u32,
    /// Tag under another key than the run's attacker key.
    pub forged: u32,
    /// Authentic, but its sequence number did not grow.
    pub replayed: u32,
    /// Authentic, but over the port's queue.
    pub malformed: u32,
}

impl CommandCounts {
    /// From a port's applied and refused-when-due counts and its refusals on arrival.
    pub fn of(due: common::trace::Injections, refused: &common::security::auth::Refusals) -> Self {
        let n = |v: u64| u32::try_from(v).unwrap_or(u32::MAX);
        Self {
            applied: n(due.applied),
            not_applied: n(due.refused),
            forged: n(refused.forged),
            replayed: n(refused.replayed),
            malformed: n(refused.malformed),
        }
    }

    /// All refused (when due or on arrival).
    pub fn refused(&self) -> u64 {
        [self.not_applied, self.forged, self.replayed, self.malformed]
            .iter()
            .map(|&n| u64::from(n))
            .sum()
    }
}

/// The [`MpcStatus`] a telemetry byte names (a byte that names none reads as `NotMpc`).
pub fn status_from_u8(v: u8) -> MpcStatus {
    match v {
        0 => MpcStatus::Solved,
        1 => MpcStatus::Reused,
        2 => MpcStatus::KeptLast,
        3 => MpcStatus::Fallback,
        4 => MpcStatus::Idle,
        6 => MpcStatus::Offline,
        _ => MpcStatus::NotMpc,
    }
}

/// Reasons a robot refuses a neighbour sample, as [`Telemetry::refused`] counts them.
pub const REFUSAL_REASONS: usize = Rejection::ALL.len() + 1;

/// The names of [`Telemetry::refused`]'s counters.
pub fn refusal_names() -> [&'static str; REFUSAL_REASONS] {
    let mut names = ["early"; REFUSAL_REASONS];
    for (n, r) in names.iter_mut().zip(Rejection::ALL) {
        *n = r.name();
    }
    names
}

impl Telemetry {
    /// The same row with the robot's counters of refused samples so far.
    pub fn with_counters(self, c: &common::trace::NodeCounters) -> Self {
        let mut refused = [0u32; REFUSAL_REASONS];
        let all = c
            .samples_rejected
            .iter()
            .map(|(_, n)| n)
            .chain([c.samples_early]);
        for (r, n) in refused.iter_mut().zip(all) {
            *r = u32::try_from(n).unwrap_or(u32::MAX);
        }
        Self { refused, ..self }
    }

    /// The same row with the robot's injection port's counts so far.
    pub fn with_commands(self, commands: CommandCounts) -> Self {
        Self { commands, ..self }
    }

    /// The same row with what the sensor read this step (`None`: denied).
    pub fn with_sensed(self, sensed: Option<common::State>) -> Self {
        Self {
            sensed: sensed.map_or([f64::NAN; 2], |y| [y[0], y[1]]),
            ..self
        }
    }

    /// From a step record.
    pub fn from_record(r: &StepRecord) -> Self {
        let solve = r.solve.unwrap_or_default();
        Self {
            step: r.step,
            robot: r.robot.0,
            mpc: r.mpc as u8,
            solve_attempted: r.solve.is_some() as u8,
            solve_ok: solve.ok as u8,
            flags: r.flags,
            solve_us: solve.us,
            solve_iterations: solve.iterations,
            state: r.state,
            measured: r.measured,
            sensed: r.measured,
            input: [r.v1, r.v2, r.v],
            d: r.d,
            model: [r.h_hat, r.k_hat, r.xi, r.gain_ratio],
            refused: [0; REFUSAL_REASONS],
            commands: CommandCounts::default(),
            tag: [0; TAG_LEN],
        }
    }

    /// A bare acknowledgement of `step` by participant `robot` (no record: the attacker's, or
    /// an agent's in the lockstep benchmark).
    pub fn ack(step: u64, robot: RobotId) -> Self {
        Self {
            step,
            robot: robot.0,
            mpc: MpcStatus::NotMpc as u8,
            solve_attempted: 0,
            solve_ok: 0,
            flags: 0,
            solve_us: 0,
            solve_iterations: 0,
            state: [0.0; 2],
            measured: [0.0; 2],
            sensed: [0.0; 2],
            input: [0.0; 3],
            d: [0.0; 2],
            model: [0.0; 4],
            refused: [0; REFUSAL_REASONS],
            commands: CommandCounts::default(),
            tag: [0; TAG_LEN],
        }
    }

    /// Back to a step record (`t_s` from the step and `Ts`).
    pub fn to_record(&self, ts_s: f64) -> StepRecord {
        StepRecord {
            step: self.step,
            robot: RobotId(self.robot),
            t_s: self.step as f64 * ts_s,
            state: self.state,
            measured: self.measured,
            v1: self.input[0],
            v2: self.input[1],
            v: self.input[2],
            d: self.d,
            h_hat: self.model[0],
            k_hat: self.model[1],
            xi: self.model[2],
            gain_ratio: self.model[3],
            mpc: status_from_u8(self.mpc),
            flags: self.flags,
            solve: (self.solve_attempted != 0).then_some(SolveRecord {
                ok: self.solve_ok != 0,
                us: self.solve_us,
                iterations: self.solve_iterations,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn telemetry_carries_the_refusal_counters_by_reason() {
        let c = common::trace::NodeCounters {
            samples_rejected: [1, 2, 3, 4, 5, 6, 7].into(),
            samples_early: u64::from(u32::MAX) + 9,
            ..Default::default()
        };
        let t = Telemetry::ack(0, RobotId(0)).with_counters(&c);
        assert_eq!(t.refused, [1, 2, 3, 4, 5, 6, 7, u32::MAX]);
        let names = refusal_names();
        assert_eq!(
            (names[5], names[6], names[7]),
            ("bad_tag", "replayed", "early")
        );
    }
}
