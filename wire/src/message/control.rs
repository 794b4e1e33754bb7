//! Coordinator <-> participants: the run's header, hellos, ticks and goodbyes.

use common::security::auth::TAG_LEN;
use iceoryx2::prelude::ZeroCopySend;

/// The run's header, published once by the coordinator with history 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusHeader")]
#[repr(C)]
pub struct Header {
    /// [`PROTOCOL_VERSION`] of the coordinator.
    pub protocol: u32,
    /// Robots in the run.
    pub robots: u32,
    /// Steps in the run.
    pub steps: u64,
    /// [`common::io::scenario::Scenario::hash`] of the coordinator's scenario.
    pub scenario_hash: u64,
    /// 1 in real-time mode, 0 in lockstep.
    pub realtime: u8,
    /// The coordinator's process id (its liveness, for the participants: [`process_alive`]).
    pub pid: u32,
    /// Signed by the coordinator.
    pub tag: [u8; TAG_LEN],
}

/// Who a participant is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Role {
    /// A robot.
    Agent = 0,
    /// The attacker.
    Attacker = 1,
    /// The message recorder.
    Recorder = 2,
}
byte_enum!(Role {
    Agent,
    Attacker,
    Recorder
});

/// A participant announcing itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusHello")]
#[repr(C)]
pub struct Hello {
    /// Its [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// [`Role`] as `u8`.
    pub role: u8,
    /// Robot index (agents).
    pub robot: u16,
    /// Its scenario's hash.
    pub scenario_hash: u64,
    /// Its process id.
    pub pid: u32,
    /// Signed by the robot (or the attacker).
    pub tag: [u8; TAG_LEN],
}

/// What a tick asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum TickCommand {
    /// Run step `step`.
    Step = 0,
    /// The run is over (or stopped): exit.
    Stop = 1,
    /// Send the end-of-run report and keep waiting for `Stop` (a publisher's samples can vanish
    /// with its process, so the agent stays alive until the coordinator has read them).
    Report = 2,
}
byte_enum!(TickCommand { Step, Stop, Report });

/// The coordinator's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusTick")]
#[repr(C)]
pub struct Tick {
    /// Step to run.
    pub step: u64,
    /// [`TickCommand`] as `u8`.
    pub command: u8,
    /// Signed by the coordinator.
    pub tag: [u8; TAG_LEN],
}

impl Tick {
    /// An unsigned tick (sign it with [`sign`]).
    pub fn new(step: u64, command: TickCommand) -> Self {
        Self {
            step,
            command: command as u8,
            tag: [0; TAG_LEN],
        }
    }
}

/// A robot of another host found gone by its host's bridge (its process died, or that
/// host's bridge went): published on host 0 by host 0's bridge for the coordinator, which
/// cannot see the processes of other machines. Not signed: a bridge that lied could only cut
/// robots off, which it can do anyway by relaying nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusGone")]
#[repr(C)]
pub struct Gone {
    /// Robot index.
    pub robot: u16,
}
