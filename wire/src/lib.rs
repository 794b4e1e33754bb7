//! The wire: every message type, service name and channel of the distributed runtime, in one
//! place. The only crate of the workspace that depends on iceoryx2: the math and the simulation
//! (`common`) build and test without it.
//!
//! | module | holds |
//! |---|---|
//! | `message` | the messages, one file per direction: `control` (coordinator and participants), `sample` (robot to robot), `attack` (attacker to a plant), `telemetry` (agent to coordinator), `monitor` (coordinator to live views) |
//! | `sign` | which messages carry a tag, under whose key, over which bytes |
//! | `node` | iceoryx2 nodes under a run's prefix, liveness, and the clean-up of a run's own files |
//! | `channel` | every service, opened with the same limits by every process; send and drain |
//! | `report` | the end-of-run reports' codec over a byte channel |
//! | `join` | waiting for the run's header and announcing oneself |
//! | `participant` | following the coordinator's ticks |
//! | `process` | a binary's edge: logging, signals, exit codes |
//! | `error` | [`ProtocolError`] |
//!
//! Services live under a per-run prefix (iceoryx2's `global.prefix`), so concurrent runs and tests
//! never collide. Channels, all opened through the functions below so every process asks for the
//! same limits:
//!
//! | service | pattern | from -> to | payload |
//! |---|---|---|---|
//! | `header` | pub/sub, history 1 | coordinator -> all | [`Header`]: protocol version, scenario hash |
//! | `hello` + `hello.ev` | pub/sub + event | participant -> coordinator | [`Hello`] |
//! | `tick` + `tick.ev` | pub/sub + event | coordinator -> all | [`Tick`] |
//! | `edge.M.L` | pub/sub | robot M -> robot L (L hears M) | [`WireSample`] |
//! | `telemetry` + `telemetry.ev` | pub/sub + event | agent -> coordinator | [`Telemetry`] (the step's ack) |
//! | `attack.L` | pub/sub | attacker -> robot L's plant side | [`AttackCommand`] |
//! | `report` | pub/sub of bytes | agent -> coordinator, at the end | [`AgentReport`], postcard |
//! | `monitor` | pub/sub, lossy | coordinator -> live views | [`Monitor`], a few times a second |
//!
//! Every control-plane message carries a tag ([`Signed`]): HMAC-SHA256 under its signer's key
//! ([`common::security::auth::Signer`]) over its other fields, so a process without the run's keys can
//! neither forge nor alter a tick, header, hello, acknowledgement, report or attack command;
//! receivers refuse and count what does not verify. Replays are harmless by construction (a
//! tick or acknowledgement of a step already done is ignored, a hello or report is idempotent)
//! except for attack commands, which carry a sequence number that must grow.
//!
//! Fixed-size payloads are `#[repr(C)]` zero-copy types. Events coalesce, so receivers always
//! drain every subscriber after a wake-up, and poll again after a timeout before concluding
//! anything (a lost wake-up was seen in iceoryx2 0.10 lockstep runs).

mod channel;
mod error;
mod join;
mod message;
mod node;
mod process;
mod report;
mod sign;
mod ticks;

pub use channel::*;
pub use error::*;
pub use join::*;
pub use message::*;
pub use node::*;
pub use process::{init_logging, main_with, stop_on_signals, ArgList};
pub use report::*;
pub use sign::*;
pub use ticks::{follow_ticks, Followed, Participant, TickPorts};

// What the wire's users name through it.
pub use common::security::auth::{ControlRefusals, Refusals};
pub use iceoryx2::identifiers::UniquePublisherId;
pub use iceoryx2::prelude::ZeroCopySend;
