//! The messages of the runtime, by who sends them: the coordinator's control (`control`), the robots' samples to each other (`sample`), the attacker's commands (`attack`), the agents' acknowledgements (`telemetry`) and the coordinator's live view (`monitor`).

/// `TryFrom<u8>` for a `#[repr(u8)]` enum that travels as a byte: the variant the byte names,
/// or [`crate::ProtocolError::UnknownByte`].
macro_rules! byte_enum {
    ($t:ident { $($v:ident),+ $(,)? }) => {
        impl TryFrom<u8> for $t {
            type Error = crate::ProtocolError;

            fn try_from(byte: u8) -> Result<Self, Self::Error> {
                $(if byte == $t::$v as u8 {
                    return Ok($t::$v);
                })+
                Err(crate::ProtocolError::UnknownByte {
                    what: stringify!($t),
                    byte,
                })
            }
        }
    };
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn byte_enums_round_trip_and_refuse_other_bytes() {
        for r in [Role::Agent, Role::Attacker, Role::Recorder] {
            assert_eq!(Role::try_from(r as u8).unwrap(), r);
        }
        for c in [TickCommand::Step, TickCommand::Stop, TickCommand::Report] {
            assert_eq!(TickCommand::try_from(c as u8).unwrap(), c);
        }
        for t in [AttackTarget::Plant, AttackTarget::Edge] {
            assert_eq!(AttackTarget::try_from(t as u8).unwrap(), t);
        }
        for b in 3..=u8::MAX {
            assert!(Role::try_from(b).is_err() && TickCommand::try_from(b).is_err());
        }
        let e = AttackTarget::try_from(2).unwrap_err().to_string();
        assert_eq!(e, "2 is no AttackTarget");
    }
}
