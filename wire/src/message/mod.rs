//! The messages of the runtime, by who sends them: the coordinator's control (`control`), the robots' samples to each other (`sample`), the attacker's commands (`attack`), the agents' acknowledgements (`telemetry`) and the coordinator's live view (`monitor`).

mod attack;
mod control;
mod monitor;
mod sample;
mod telemetry;

pub use attack::*;
pub use control::*;
pub use monitor::*;
pub use sample::*;
pub use telemetry::*;

use common::RobotId;

/// Version of this protocol; processes of different versions refuse to run together.
pub const PROTOCOL_VERSION: u32 = 8;

/// The participant id the attacker acknowledges ticks with (in the telemetry channel's `robot`).
pub const ATTACKER: RobotId = RobotId(u16::MAX);

/// The participant id the message recorder acknowledges ticks with.
pub const RECORDER: RobotId = RobotId(u16::MAX - 1);

/// Whether participant `id` is a robot (not the attacker or the recorder).
pub fn is_robot(id: RobotId) -> bool {
    id != ATTACKER && id != RECORDER
}
