//! What the bridge's two threads share, and what a bridge counts.

use std::sync::atomic::AtomicBool;

use crate::route::EdgeTraffic;

/// What a bridge counted.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct Counts {
    /// Messages sent to other hosts, by kind (`forged`: the altered copies of
    /// [`crate::FORGE_TEST_ENV`]).
    pub sent: Sent,
    /// Messages published here from other hosts, by kind.
    pub delivered: std::collections::BTreeMap<&'static str, u64>,
    /// Arrivals that were not one message (refused).
    pub malformed: u64,
    /// Arrivals on a channel this host does not take from that host (refused).
    pub unrouted: u64,
    /// Bridges' own messages (seen, gone) whose tag did not verify (refused).
    pub forged: u64,
    /// Transmissions the emulated links lost (sent again, or dropped if best-effort).
    pub lost: u64,
    /// Most lockstep ticks held at once by the gate.
    pub held_max: usize,
    /// Each edge that crosses to or from this host.
    pub edges: Vec<EdgeTraffic>,
}

/// What the two threads share.
#[derive(Debug)]
pub(crate) struct Flags {
    /// The inbound side is done: the outbound one stops.
    pub(crate) done: AtomicBool,
    /// The stop tick has gone through (either side saw it).
    pub(crate) stopped: AtomicBool,
    /// The run is in lockstep (the header says; until it has come, assumed): edge samples
    /// are then reliable, and best-effort in real time (a lost one is missing).
    pub(crate) lockstep: AtomicBool,
}

impl Default for Flags {
    /// Running, not stopped, in lockstep until the header says otherwise.
    fn default() -> Self {
        Self {
            done: AtomicBool::new(false),
            stopped: AtomicBool::new(false),
            lockstep: AtomicBool::new(true),
        }
    }
}

/// Messages sent, by kind.
pub(crate) type Sent = std::collections::BTreeMap<&'static str, u64>;

pub(crate) trait Count {
    fn count(&mut self, kind: &'static str);
}

impl Count for Sent {
    fn count(&mut self, kind: &'static str) {
        *self.entry(kind).or_default() += 1;
    }
}
