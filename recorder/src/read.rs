//! Reading a recording back: one robot's inputs and decisions, from `messages.mcap`.
//!
//! Messages are read as their recorded forms ([`crate::view`]) and taken back to the wire's.
//! JSON writes NaN and infinities as `null`; they come back as NaN. A robot's telemetry is
//! checked against its tag (under the robot's key, derived from the recording's `run.key`):
//! a message that does not verify was altered after the run and is refused (its step is
//! named); one that held a NaN or an infinity cannot be checked from JSON (the number's bits
//! are lost) unless the NaN was the plain one, and is flagged instead.

use std::collections::BTreeMap;

use common::security::auth::ControlKey;
use common::security::sample::NeighbourSample;
use common::{RobotId, State};

use crate::view::{SampleView, TelemetryView};
use crate::RecordError;

/// One robot's row of one step, as its telemetry recorded it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedRow {
    /// What the sensor read (`None`: denied).
    pub sensed: Option<State>,
    /// `[v1, v2, v]`.
    pub input: [f64; 3],
    /// The consensus error.
    pub d: [f64; 2],
    /// Record flags.
    pub flags: u32,
    /// The MPC status, as `u8`.
    pub mpc: u8,
}

/// A sample on one of the robot's in-edges, with the edge it travelled on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedSample {
    /// The edge's sender (the channel, not the payload's claim).
    pub edge_from: RobotId,
    /// The sample as received (its `from` may lie).
    pub sample: NeighbourSample,
    /// The receiver the payload names.
    pub to: u16,
}

/// What one robot took in and decided, step by step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RobotRecording {
    /// Its telemetry rows by step (those whose tag verified, or could not be checked).
    pub rows: BTreeMap<u64, RecordedRow>,
    /// The samples on its in-edges, in the order recorded.
    pub samples: Vec<RecordedSample>,
    /// How its telemetry checked against the tags.
    pub tags: TagCheck,
}

/// How a robot's recorded telemetry checked against its tags.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct TagCheck {
    /// Messages whose tag verifies.
    pub verified: u64,
    /// Steps whose message held a number JSON cannot write (NaN of other bits, an
    /// infinity), so that its tag cannot be checked from the recording.
    pub unverifiable: Vec<u64>,
    /// Steps whose message does not verify: altered since it was recorded.
    pub refused: Vec<u64>,
}

/// Robot `l`'s rows and received samples in an MCAP recording, its telemetry checked under
/// `key` (robot `l`'s control key); messages of other robots and of other kinds are skipped,
/// malformed ones are an error.
pub fn robot_recording(
    bytes: &[u8],
    l: RobotId,
    key: &ControlKey,
) -> Result<RobotRecording, RecordError> {
    let mut out = RobotRecording::default();
    let malformed = |topic: &str| RecordError::Malformed(topic.to_string());
    let telemetry_topic = format!("/robot/{}/telemetry", l.number());
    let to_suffix = format!("/{}", l.number());
    for m in mcap::MessageStream::new(bytes)? {
        let m = m?;
        let topic = m.channel.topic.as_str();
        if topic == telemetry_topic {
            let v: TelemetryView = serde_json::from_slice(&m.data).map_err(|_| malformed(topic))?;
            let t = v.to_wire().ok_or_else(|| malformed(topic))?;
            if t.robot != l.0 {
                return Err(malformed(topic));
            }
            if wire::verify(&t, key) {
                out.tags.verified += 1;
            } else if v.has_null() {
                out.tags.unverifiable.push(t.step);
            } else {
                out.tags.refused.push(t.step);
                continue;
            }
            let row = RecordedRow {
                sensed: t
                    .sensed
                    .iter()
                    .all(|x| !x.is_nan())
                    .then(|| State::new(t.sensed[0], t.sensed[1])),
                input: t.input,
                d: t.d,
                flags: t.flags,
                mpc: t.mpc,
            };
            out.rows.insert(t.step, row);
        } else if let Some(edge) = topic.strip_prefix("/edge/") {
            let Some(from) = edge.strip_suffix(&to_suffix) else {
                continue;
            };
            let from: u16 = from.parse().map_err(|_| malformed(topic))?;
            let v: SampleView = serde_json::from_slice(&m.data).map_err(|_| malformed(topic))?;
            let w = v.to_wire().ok_or_else(|| malformed(topic))?;
            out.samples.push(RecordedSample {
                edge_from: RobotId(from.checked_sub(1).ok_or_else(|| malformed(topic))?),
                sample: w.to_sample(),
                to: w.to,
            });
        }
    }
    Ok(out)
}
