//! The message recorder's file: every message of a run, as it crossed the wire, in MCAP
//! (<https://mcap.dev>), the format Foxglove, PlotJuggler and rosbag2 open.
//!
//! One MCAP channel per iceoryx2 service ([`topic`]: `/tick`, `/telemetry`, `/edge/M/L`,
//! `/attack/L`, ...). Messages are JSON (message encoding `json`), each channel with a JSON
//! Schema (schema encoding `jsonschema`), the simplest pair a generic reader decodes and
//! Foxglove plots directly. A message's JSON is its wire struct's fields by name, tags
//! included, as serde writes them; its schema is derived from the first message of its type
//! ([`json_schema`]), so schema and messages cannot drift apart. Log time is the simulated time
//! of the step the message belongs to (`step * Ts`), publish time the wall clock when the
//! recorder read it. Chunks are not compressed (no C compression library to build); a
//! reader that wants them smaller can recompress (`mcap compress`).

use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::Serialize;
use serde_json::{json, Value};
use thiserror::Error;

use common::Step;

pub mod capture;
pub mod counterfactual;
pub mod read;
mod taps;
pub use taps::Taps;

/// Errors of the message log.
#[derive(Debug, Error)]
pub enum RecordError {
    /// The MCAP writer failed (the file, or a record).
    #[error("writing the MCAP file")]
    Mcap(#[from] mcap::McapError),
    /// A recorded message that does not decode as its type.
    #[error("a malformed message on {0}")]
    Malformed(String),
    /// A service could not be read.
    #[error("reading the run's services")]
    Wire(#[from] wire::ProtocolError),
    /// A message did not encode as JSON.
    #[error("encoding a message of {schema} as JSON")]
    Json {
        /// The message's type.
        schema: &'static str,
        /// Cause.
        source: serde_json::Error,
    },
}

/// The MCAP topic of an iceoryx2 service: `edge.1.2` is `/edge/1/2`.
pub fn topic(service: &str) -> String {
    format!("/{}", service.replace('.', "/"))
}

/// A JSON Schema (draft 2020-12) of the values shaped like `example`: objects by their keys,
/// arrays by their first item, numbers as `integer` where serde wrote an integer.
pub fn json_schema(example: &Value) -> Value {
    match example {
        Value::Null => json!({ "type": "null" }),
        Value::Bool(_) => json!({ "type": "boolean" }),
        Value::Number(n) if n.is_f64() => json!({ "type": "number" }),
        Value::Number(_) => json!({ "type": "integer" }),
        Value::String(_) => json!({ "type": "string" }),
        Value::Array(items) => match items.first() {
            Some(first) => json!({
                "type": "array",
                "items": json_schema(first),
                "minItems": items.len(),
                "maxItems": items.len(),
            }),
            None => json!({ "type": "array" }),
        },
        Value::Object(fields) => {
            let properties: serde_json::Map<String, Value> = fields
                .iter()
                .map(|(k, v)| (k.clone(), json_schema(v)))
                .collect();
            let required: Vec<&String> = fields.keys().collect();
            json!({
                "type": "object",
                "properties": properties,
                "required": required,
            })
        }
    }
}

/// An MCAP file being written: channels opened as their first message comes, messages counted
/// per topic.
pub struct MessageLog<W: Write + Seek> {
    writer: mcap::Writer<W>,
    ts_s: f64,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    counts: BTreeMap<String, u64>,
}

impl<W: Write + Seek> std::fmt::Debug for MessageLog<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MessageLog")
            .field("ts_s", &self.ts_s)
            .field("counts", &self.counts)
            .finish()
    }
}

impl<W: Write + Seek> MessageLog<W> {
    /// A log on `out` for a run of sampling time `ts_s`.
    pub fn new(out: W, ts_s: f64) -> Result<Self, RecordError> {
        Ok(Self {
            writer: mcap::Writer::new(out)?,
            ts_s,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            counts: BTreeMap::new(),
        })
    }

    /// Writes `message` (of type `schema`, say `Tick`) on `topic` as part of step `step`.
    pub fn record<T: Serialize>(
        &mut self,
        topic: &str,
        schema: &'static str,
        message: &T,
        step: Step,
    ) -> Result<(), RecordError> {
        let value =
            serde_json::to_value(message).map_err(|source| RecordError::Json { schema, source })?;
        let channel_id = self.channel(topic, schema, &value)?;
        let data =
            serde_json::to_vec(&value).map_err(|source| RecordError::Json { schema, source })?;
        let count = self.counts.entry(topic.to_string()).or_insert(0);
        *count += 1;
        let wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *count as u32,
            log_time: (step.0 as f64 * self.ts_s * 1e9).round() as u64,
            publish_time: wall,
        };
        self.writer.write_to_known_channel(&header, &data)?;
        Ok(())
    }

    /// The channel of `topic`, opened (with its type's schema, from `example`) if new.
    fn channel(
        &mut self,
        topic: &str,
        schema: &'static str,
        example: &Value,
    ) -> Result<u16, RecordError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = match self.schemas.get(schema) {
            Some(&id) => id,
            None => {
                let mut s = json_schema(example);
                s["title"] = json!(schema);
                let bytes = serde_json::to_vec(&s).expect("a JSON value always encodes");
                let id = self.writer.add_schema(schema, "jsonschema", &bytes)?;
                self.schemas.insert(schema, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Messages written so far, per topic.
    pub fn counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// Writes the summary section and the footer; returns the counts per topic and the
    /// output (to flush or sync).
    pub fn finish(mut self) -> Result<(BTreeMap<String, u64>, W), RecordError> {
        self.writer.finish()?;
        Ok((self.counts, self.writer.into_inner()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::security::auth::TAG_LEN;
    use std::io::Cursor;
    use wire::{Telemetry, Tick, TickCommand, WireSample};

    fn sample(seq: u64) -> WireSample {
        WireSample {
            from: 0,
            to: 1,
            seq,
            step: seq,
            state: [0.25 * seq as f64, -1.5],
            tag: [7; TAG_LEN],
            origin: 0,
        }
    }

    #[test]
    fn topics_follow_the_service_names() {
        assert_eq!(topic("edge.1.2"), "/edge/1/2");
        assert_eq!(topic("tick"), "/tick");
        assert_eq!(topic("attack.3"), "/attack/3");
    }

    #[test]
    fn a_schema_describes_its_example() {
        let s = json_schema(&json!({"step": 3, "state": [0.5, 1.0], "ok": true}));
        assert_eq!(s["type"], "object");
        assert_eq!(s["properties"]["step"]["type"], "integer");
        assert_eq!(s["properties"]["state"]["type"], "array");
        assert_eq!(s["properties"]["state"]["items"]["type"], "number");
        assert_eq!(s["properties"]["state"]["minItems"], 2);
        assert_eq!(s["properties"]["ok"]["type"], "boolean");
        assert_eq!(s["required"], json!(["ok", "state", "step"]));
    }

    #[test]
    fn an_mcap_reader_decodes_what_the_log_wrote() {
        let mut buf = Cursor::new(Vec::new());
        let mut log = MessageLog::new(&mut buf, 0.05).unwrap();
        for u in 0..3u64 {
            log.record("/tick", "Tick", &Tick::new(u, TickCommand::Step), Step(u))
                .unwrap();
            log.record("/edge/1/2", "WireSample", &sample(u), Step(u))
                .unwrap();
            let mut t = Telemetry::ack(u, common::RobotId(1));
            t.d = [0.125, -0.5];
            log.record("/telemetry", "Telemetry", &t, Step(u)).unwrap();
        }
        let counts = log.counts().clone();
        assert_eq!(counts.values().sum::<u64>(), 9);
        assert_eq!(log.finish().unwrap().0, counts);
        let bytes = buf.into_inner();

        let mut seen: BTreeMap<String, u64> = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            *seen.entry(m.channel.topic.clone()).or_insert(0) += 1;
            assert_eq!(m.channel.message_encoding, "json");
            let schema = m
                .channel
                .schema
                .as_ref()
                .expect("every channel has a schema");
            assert_eq!(schema.encoding, "jsonschema");
            let schema: Value = serde_json::from_slice(&schema.data).unwrap();
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            // Every field the schema requires is there, and nothing else.
            let keys: Vec<&String> = v.as_object().unwrap().keys().collect();
            let required: Vec<&str> = schema["required"]
                .as_array()
                .unwrap()
                .iter()
                .map(|k| k.as_str().unwrap())
                .collect();
            assert_eq!(keys, required, "{}", m.channel.topic);
            let step = v["step"].as_u64().unwrap();
            assert_eq!(m.log_time, (step as f64 * 0.05 * 1e9).round() as u64);
            match m.channel.topic.as_str() {
                "/edge/1/2" => {
                    assert_eq!(schema["title"], "WireSample");
                    assert_eq!(v["state"], json!([0.25 * step as f64, -1.5]));
                    assert_eq!(v["tag"].as_array().unwrap().len(), TAG_LEN);
                }
                "/telemetry" => assert_eq!(v["d"], json!([0.125, -0.5])),
                "/tick" => assert_eq!(v["command"], TickCommand::Step as u8),
                other => panic!("unexpected topic {other}"),
            }
        }
        assert_eq!(seen, counts);
    }
}
