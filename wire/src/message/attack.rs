//! Attacker -> a robot's plant side: what to inject, and from when.

use common::security::auth::TAG_LEN;
use common::RobotId;
use iceoryx2::prelude::ZeroCopySend;

/// What an [`AttackCommand`] sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum AttackTarget {
    /// The plant side's sensor and actuator ([`common::security::attack::PlantEffect`]).
    Plant = 0,
    /// The robot's outgoing samples on the edge to `receiver` ([`common::security::attack::Tamper`]).
    Edge = 1,
}
byte_enum!(AttackTarget { Plant, Edge });

/// A command to a robot's attack-injection port: the plant side's effect, or the tamper on one
/// outgoing edge (a compromised sender). It holds from step `step` until the next command for
/// the same target; a scripted attacker sends each step's changes one step ahead.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusAttack")]
#[repr(C)]
pub struct AttackCommand {
    /// Target robot index.
    pub robot: u16,
    /// For edge commands: the receiver's index.
    pub receiver: u16,
    /// [`AttackTarget`] as `u8`.
    pub target: u8,
    /// Plant: 1 if the measurement is denied. Edge: 0 keep, 1 jam, 2 add, 3 set, 4 replay.
    pub mode: u8,
    /// Replay lag (edge, mode 4).
    pub lag: u32,
    /// First step it applies to (0: at once).
    pub step: u64,
    /// Plant: sensor bias, eq. (14). Edge: the value added or set.
    pub value: [f64; 2],
    /// Plant: sensor scale (1 = none).
    pub sensor_scale: f64,
    /// Plant: actuator bias, eq. (15).
    pub actuator_bias: f64,
    /// Sequence number: each command's must exceed the last one the robot accepted (replays
    /// are refused). The sender's clock in microseconds, kept strictly increasing.
    pub seq: u64,
    /// Signed by the attacker.
    pub tag: [u8; TAG_LEN],
}

/// What a command asks for, decoded (applied by [`common::security::attack::InForce::apply`]).
pub use common::security::attack::Injected;

impl AttackCommand {
    /// A plant command.
    pub fn plant(robot: RobotId, step: u64, e: &common::security::attack::PlantEffect) -> Self {
        Self {
            robot: robot.0,
            receiver: 0,
            target: AttackTarget::Plant as u8,
            mode: e.sensor_denied as u8,
            lag: 0,
            step,
            value: [e.sensor_bias[0], e.sensor_bias[1]],
            sensor_scale: e.sensor_scale,
            actuator_bias: e.actuator_bias,
            seq: 0,
            tag: [0; TAG_LEN],
        }
    }

    /// An edge command.
    pub fn edge(
        from: RobotId,
        to: RobotId,
        step: u64,
        t: common::security::attack::Tamper,
    ) -> Self {
        use common::security::attack::Tamper;
        let (mode, value, lag) = match t {
            Tamper::Keep => (0, [0.0; 2], 0),
            Tamper::Jam => (1, [0.0; 2], 0),
            Tamper::Add(x) => (2, [x[0], x[1]], 0),
            Tamper::Set(x) => (3, [x[0], x[1]], 0),
            Tamper::Replay(lag) => (4, [0.0; 2], lag),
        };
        Self {
            robot: from.0,
            receiver: to.0,
            target: AttackTarget::Edge as u8,
            mode,
            lag,
            step,
            value,
            sensor_scale: 1.0,
            actuator_bias: 0.0,
            seq: 0,
            tag: [0; TAG_LEN],
        }
    }

    /// What it asks for; `None` if malformed (unknown target or mode, non-finite plant values).
    /// Edge values may be NaN or infinite: sending those is what a Byzantine insider does.
    pub fn decode(&self) -> Option<Injected> {
        use common::security::attack::{PlantEffect, Tamper};
        let value = common::State::new(self.value[0], self.value[1]);
        match AttackTarget::try_from(self.target).ok()? {
            AttackTarget::Plant if self.mode <= 1 => {
                let e = PlantEffect {
                    sensor_scale: self.sensor_scale,
                    sensor_bias: value,
                    sensor_denied: self.mode == 1,
                    actuator_bias: self.actuator_bias,
                };
                e.is_finite().then_some(Injected::Plant(e))
            }
            AttackTarget::Edge => {
                let t = match self.mode {
                    0 => Tamper::Keep,
                    1 => Tamper::Jam,
                    2 => Tamper::Add(value),
                    3 => Tamper::Set(value),
                    4 if self.lag <= common::security::attack::MAX_LAG => Tamper::Replay(self.lag),
                    _ => return None,
                };
                Some(Injected::Edge(RobotId(self.receiver), t))
            }
            AttackTarget::Plant => None,
        }
    }
}
