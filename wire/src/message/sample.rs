//! Robot -> robot: a time-stamped, signed state sample on an edge.

use common::RobotId;
use iceoryx2::prelude::ZeroCopySend;

/// A state sample on a graph edge.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusSample")]
#[repr(C)]
pub struct WireSample {
    /// Sender robot index.
    pub from: u16,
    /// Receiver robot index.
    pub to: u16,
    /// Sequence number per edge.
    pub seq: u64,
    /// Step at which the state was measured.
    pub step: u64,
    /// The measured state.
    pub state: [f64; 2],
    /// Authentication tag (zero when authentication is off).
    pub tag: [u8; 32],
    /// [`common::security::sample::Origin`] as `u8`: ground truth for the counters, never for decisions.
    pub origin: u8,
}

impl WireSample {
    /// From a sample on edge `from -> to`.
    pub fn from_sample(to: RobotId, x: &common::security::sample::NeighbourSample) -> Self {
        Self {
            from: x.from.0,
            to: to.0,
            seq: x.seq,
            step: x.step.0,
            state: [x.state[0], x.state[1]],
            tag: x.tag,
            origin: x.origin as u8,
        }
    }

    /// Back to a sample (the caller checks that the channel matches `from` and `to`).
    pub fn to_sample(&self) -> common::security::sample::NeighbourSample {
        common::security::sample::NeighbourSample {
            from: RobotId(self.from),
            step: common::Step(self.step),
            state: common::State::new(self.state[0], self.state[1]),
            seq: self.seq,
            tag: self.tag,
            origin: common::security::sample::Origin::from_u8(self.origin),
        }
    }
}
