//! Coordinator -> live views: a few times a second, each robot's latest state and counts.

use crate::{status_from_u8, CommandCounts, Telemetry, REFUSAL_REASONS};
use common::math::mpc::MpcStatus;
use common::security::auth::TAG_LEN;
use common::RobotId;
use iceoryx2::prelude::ZeroCopySend;

/// One robot in the coordinator's live snapshot of the run, for a live view (`launch top`):
/// published a few times a second on `monitor`, one message per robot, every one carrying the
/// run's progress too. Nothing in the run reads it, and the channel drops what a slow view has
/// not read (safe overflow), so a view can never hold the run up.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("SecureConsensusMonitor")]
#[repr(C)]
pub struct Monitor {
    /// Snapshot number (every robot's message of one snapshot has the same).
    pub snapshot: u64,
    /// Steps recorded so far.
    pub steps_done: u64,
    /// Steps of the run.
    pub steps: u64,
    /// Wall time since the coordinator started (us).
    pub elapsed_us: u64,
    /// The robot's last recorded step (`u64::MAX`: none yet).
    pub step: u64,
    /// The coordinator's pid (a view stops when it is gone).
    pub coordinator_pid: u32,
    /// Robots in the run.
    pub robots: u16,
    /// Robot index.
    pub robot: u16,
    /// 1 in real time, 0 in lockstep.
    pub realtime: u8,
    /// 1 in the run's last snapshot.
    pub ended: u8,
    /// 0 once the robot has failed (died or missed its deadline).
    pub live: u8,
    /// The last row's [`MpcStatus`] as `u8`.
    pub mpc: u8,
    /// The last row's consensus error.
    pub d: [f64; 2],
    /// The last solve's wall time (us).
    pub solve_us: u32,
    /// The last solve's iterations.
    pub solve_iterations: u32,
    /// Solves attempted so far.
    pub solves: u32,
    /// Solves that were not usable.
    pub solve_failures: u32,
    /// Acknowledgements that arrived after the next tick (real time).
    pub late_acks: u32,
    /// Attack kinds of the script active on this robot now, one bit per
    /// `common::io::script::KINDS` index.
    pub attacks: u32,
    /// Steps so far that carried each record flag bit (`common::trace::flags`, bit `i`).
    pub flag_steps: [u32; 16],
    /// The robot's samples refused so far, as [`Telemetry::refused`].
    pub refused: [u32; REFUSAL_REASONS],
    /// The robot's injection port's counts so far, as [`Telemetry::commands`].
    pub commands: CommandCounts,
    /// Signed by the coordinator.
    pub tag: [u8; TAG_LEN],
}

/// [`Monitor::step`] of a robot with no row yet.
pub const NO_STEP: u64 = u64::MAX;

impl Monitor {
    /// Robot `robot`'s entry before any row, in a run of `robots` robots and `steps` steps.
    pub fn new(robot: RobotId, robots: usize, steps: u64, realtime: bool) -> Self {
        Self {
            snapshot: 0,
            steps_done: 0,
            steps,
            elapsed_us: 0,
            step: NO_STEP,
            coordinator_pid: std::process::id(),
            robots: u16::try_from(robots).unwrap_or(u16::MAX),
            robot: robot.0,
            realtime: realtime as u8,
            ended: 0,
            live: 1,
            mpc: MpcStatus::NotMpc as u8,
            d: [f64::NAN; 2],
            solve_us: 0,
            solve_iterations: 0,
            solves: 0,
            solve_failures: 0,
            late_acks: 0,
            attacks: 0,
            flag_steps: [0; 16],
            refused: [0; REFUSAL_REASONS],
            commands: CommandCounts::default(),
            tag: [0; TAG_LEN],
        }
    }

    /// Takes the robot's acknowledgement of a step: its row becomes the last one, its flags
    /// and solve are counted.
    pub fn observe(&mut self, t: &Telemetry) {
        self.step = t.step;
        self.mpc = t.mpc;
        self.d = t.d;
        if t.solve_attempted != 0 {
            self.solves = self.solves.saturating_add(1);
            self.solve_failures = self
                .solve_failures
                .saturating_add(u32::from(t.solve_ok == 0));
            self.solve_us = t.solve_us;
            self.solve_iterations = t.solve_iterations;
        }
        for (i, n) in self.flag_steps.iter_mut().enumerate() {
            *n = n.saturating_add((t.flags >> i) & 1);
        }
        self.refused = t.refused;
        self.commands = t.commands;
    }

    /// Steps so far that carried any bit of `flags` counted bit by bit (a step with two of
    /// them counts twice).
    pub fn flagged(&self, flags: u32) -> u64 {
        (0..16)
            .filter(|i| flags >> i & 1 == 1)
            .map(|i| u64::from(self.flag_steps[i]))
            .sum()
    }

    /// The last row's MPC status.
    pub fn status(&self) -> MpcStatus {
        status_from_u8(self.mpc)
    }
}

/// Live views a run admits at once (subscribers of `monitor`).
pub const MAX_VIEWS: usize = 4;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{sign, verify};
    use common::security::auth::{RunKey, Signer};
    use common::security::sample::Rejection;

    /// A robot's acknowledgement of step `u` with `flags`, a solve (ok or not) or none.
    fn ack_of(
        u: u64,
        flags: u32,
        solve: Option<(bool, u32)>,
        refused: [u32; REFUSAL_REASONS],
    ) -> Telemetry {
        let mut t = Telemetry::ack(u, RobotId(2));
        t.flags = flags;
        t.d = [0.5, -(u as f64)];
        t.mpc = MpcStatus::Solved as u8;
        if let Some((ok, us)) = solve {
            t.solve_attempted = 1;
            t.solve_ok = ok as u8;
            t.solve_us = us;
            t.solve_iterations = 17;
        }
        Telemetry { refused, ..t }
    }

    #[test]
    fn a_monitor_entry_counts_flags_solves_and_keeps_the_last_row() {
        use common::trace::flags as f;
        let mut m = Monitor::new(RobotId(2), 4, 100, false);
        assert_eq!((m.step, m.solves, m.flagged(u32::MAX)), (NO_STEP, 0, 0));
        let mut refused = [0; REFUSAL_REASONS];
        m.observe(&ack_of(
            0,
            f::SAMPLE_FORGED | f::MISSING_SAMPLE,
            Some((true, 900)),
            refused,
        ));
        refused[Rejection::BadTag as usize] = 3;
        m.observe(&ack_of(1, f::SAMPLE_FORGED, None, refused));
        m.observe(&ack_of(
            2,
            f::MEASUREMENT_IMPLAUSIBLE | f::MEASUREMENT_INCONSISTENT,
            Some((false, 1200)),
            refused,
        ));
        // By hand: forged on steps 0 and 1, missing on 0, both measurement alarms on 2.
        assert_eq!(m.flagged(f::SAMPLE_FORGED), 2);
        assert_eq!(m.flagged(f::MISSING_SAMPLE), 1);
        assert_eq!(m.flagged(f::MEASUREMENT_ALARM), 2);
        assert_eq!(m.flagged(f::SAMPLE_ALARM), 0);
        assert_eq!(m.flagged(u32::MAX), 5);
        // The last row; the last solve (step 1 had none); two solves, one failed.
        assert_eq!((m.step, m.d), (2, [0.5, -2.0]));
        assert_eq!(
            (m.solves, m.solve_failures, m.solve_us, m.solve_iterations),
            (2, 1, 1200, 17)
        );
        assert_eq!(m.status(), MpcStatus::Solved);
        assert_eq!(m.refused[Rejection::BadTag as usize], 3);
        // It signs and verifies as every control message does.
        let key = RunKey::from_bytes([7; 32]).control_key(Signer::Coordinator);
        let signed = sign(m, &key);
        assert!(verify(&signed, &key));
        let altered = Monitor {
            steps_done: 3,
            ..signed
        };
        assert!(!verify(&altered, &key));
    }
}
