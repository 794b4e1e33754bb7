//! Reading a recording back: one robot's inputs and decisions, from `messages.mcap`.
//!
//! JSON writes NaN and infinities as `null`; they come back as NaN. A robot's telemetry is
//! checked against its tag (under the robot's key, derived from the recording's `run.key`):
//! a message that does not verify was altered after the run and is refused (its step is
//! named); one that held a NaN or an infinity cannot be checked from JSON (the number's bits
//! are lost) unless the NaN was the plain one, and is flagged instead.

use std::collections::BTreeMap;

use serde_json::Value;

use common::security::auth::ControlKey;
use common::security::sample::{NeighbourSample, Origin};
use common::{RobotId, State, Step};
use wire::Telemetry;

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

/// A recorded telemetry message back as the wire's struct, and whether any of its numbers
/// was written as `null` (taken as NaN); `None` if a field is missing.
fn telemetry(v: &Value) -> Option<(Telemetry, bool)> {
    let nulls = std::cell::Cell::new(false);
    let num = |x: &Value| {
        nulls.set(nulls.get() || x.is_null());
        f(x)
    };
    let floats = |k: &str, out: &mut [f64]| -> Option<()> {
        let a = v[k].as_array().filter(|a| a.len() == out.len())?;
        for (o, x) in out.iter_mut().zip(a) {
            *o = num(x);
        }
        Some(())
    };
    let small = |k: &str| -> Option<u32> { int(&v[k]).and_then(|n| u32::try_from(n).ok()) };
    let byte = |k: &str| -> Option<u8> { int(&v[k]).and_then(|n| u8::try_from(n).ok()) };
    let mut t = Telemetry::ack(
        int(&v["step"])?,
        RobotId(u16::try_from(int(&v["robot"])?).ok()?),
    );
    t.mpc = byte("mpc")?;
    t.solve_attempted = byte("solve_attempted")?;
    t.solve_ok = byte("solve_ok")?;
    t.flags = small("flags")?;
    t.solve_us = small("solve_us")?;
    t.solve_iterations = small("solve_iterations")?;
    floats("state", &mut t.state)?;
    floats("measured", &mut t.measured)?;
    floats("sensed", &mut t.sensed)?;
    floats("input", &mut t.input)?;
    floats("d", &mut t.d)?;
    floats("model", &mut t.model)?;
    let refused = v["refused"]
        .as_array()
        .filter(|a| a.len() == t.refused.len())?;
    for (o, x) in t.refused.iter_mut().zip(refused) {
        *o = u32::try_from(int(x)?).ok()?;
    }
    let c = &v["commands"];
    let count = |k: &str| int(&c[k]).and_then(|n| u32::try_from(n).ok());
    t.commands = wire::CommandCounts {
        applied: count("applied")?,
        not_applied: count("not_applied")?,
        forged: count("forged")?,
        replayed: count("replayed")?,
        malformed: count("malformed")?,
    };
    let tag = v["tag"].as_array().filter(|a| a.len() == t.tag.len())?;
    for (o, x) in t.tag.iter_mut().zip(tag) {
        *o = u8::try_from(int(x)?).ok()?;
    }
    Some((t, nulls.get()))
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
    let to_suffix = format!("/{}", l.number());
    for m in mcap::MessageStream::new(bytes)? {
        let m = m?;
        let topic = m.channel.topic.as_str();
        let v: Value = serde_json::from_slice(&m.data).map_err(|_| malformed(topic))?;
        if topic == "/telemetry" {
            if int(&v["robot"]) != Some(u64::from(l.0)) {
                continue;
            }
            let (t, nulls) = telemetry(&v).ok_or_else(|| malformed(topic))?;
            if !wire::verify(&t, key) {
                match nulls {
                    true => out.tags.unverifiable.push(t.step),
                    false => {
                        out.tags.refused.push(t.step);
                        continue;
                    }
                }
            } else {
                out.tags.verified += 1;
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
