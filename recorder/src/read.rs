//! Reading a recording back: one robot's inputs and decisions, from `messages.mcap`.
//!
//! JSON writes NaN and infinities as `null`; they come back as NaN.

use std::collections::BTreeMap;

use serde_json::Value;

use common::sim::robot::{NeighbourSample, Origin};
use common::{RobotId, State, Step};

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
    /// Its telemetry rows by step.
    pub rows: BTreeMap<u64, RecordedRow>,
    /// The samples on its in-edges, in the order recorded.
    pub samples: Vec<RecordedSample>,
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn pair(v: &Value) -> [f64; 2] {
    [f(&v[0]), f(&v[1])]
}

fn int(v: &Value) -> Option<u64> {
    v.as_u64()
}

/// Robot `l`'s rows and received samples in an MCAP recording; messages of other robots and
/// of other kinds are skipped, malformed ones are an error.
pub fn robot_recording(bytes: &[u8], l: RobotId) -> Result<RobotRecording, RecordError> {
    let mut out = RobotRecording::default();
    let malformed = |topic: &str| RecordError::Malformed(topic.to_string());
    let to_suffix = format!("/{}", l.number());
    for m in mcap::MessageStream::new(bytes)? {
        let m = m?;
        let topic = m.channel.topic.as_str();
        let v: Value = serde_json::from_slice(&m.data).map_err(|_| malformed(topic))?;
        if topic == "/telemetry" {
            if int(&v["robot"]) != Some(u64::from(l.0)) {
                continue;
            }
            let sensed = pair(&v["sensed"]);
            let row = RecordedRow {
                sensed: sensed
                    .iter()
                    .all(|x| !x.is_nan())
                    .then(|| State::new(sensed[0], sensed[1])),
                input: [f(&v["input"][0]), f(&v["input"][1]), f(&v["input"][2])],
                d: pair(&v["d"]),
                flags: int(&v["flags"]).ok_or_else(|| malformed(topic))? as u32,
                mpc: int(&v["mpc"]).ok_or_else(|| malformed(topic))? as u8,
            };
            let step = int(&v["step"]).ok_or_else(|| malformed(topic))?;
            out.rows.insert(step, row);
        } else if let Some(edge) = topic.strip_prefix("/edge/") {
            let Some(from) = edge.strip_suffix(&to_suffix) else {
                continue;
            };
            let from: u16 = from.parse().map_err(|_| malformed(topic))?;
            let tag: Vec<u8> = v["tag"]
                .as_array()
                .ok_or_else(|| malformed(topic))?
                .iter()
                .map(|b| b.as_u64().unwrap_or(0) as u8)
                .collect();
            let sample = NeighbourSample {
                from: RobotId(int(&v["from"]).ok_or_else(|| malformed(topic))? as u16),
                step: Step(int(&v["step"]).ok_or_else(|| malformed(topic))?),
                state: {
                    let s = pair(&v["state"]);
                    State::new(s[0], s[1])
                },
                seq: int(&v["seq"]).ok_or_else(|| malformed(topic))?,
                tag: tag.try_into().map_err(|_| malformed(topic))?,
                origin: Origin::from_u8(int(&v["origin"]).unwrap_or(0) as u8),
            };
            out.samples.push(RecordedSample {
                edge_from: RobotId(from.checked_sub(1).ok_or_else(|| malformed(topic))?),
                sample,
                to: int(&v["to"]).ok_or_else(|| malformed(topic))? as u16,
            });
        }
    }
    Ok(out)
}
