//! The message recorder's file: every message of a run, as it crossed the wire, in MCAP
//! (<https://mcap.dev>), the format Foxglove, PlotJuggler and rosbag2 open.
//!
//! One MCAP channel per iceoryx2 service and sender ([`topic`]: `/tick`, `/robot/L/telemetry`,
//! `/edge/M/L`, `/attack/L`, ...; the attacker's and the recorder's acknowledgements on
//! `/attacker/ack` and `/recorder/ack`). Messages are JSON (message encoding `json`), each
//! channel with the JSON Schema of its recorded form (schema encoding `jsonschema`, from
//! [`view`]'s types: descriptions, units, enum names), the pair Foxglove decodes and plots
//! directly. Robots are numbered 1 to N in topics and payloads alike. Log time and publish time
//! are both the simulated time of the step the message belongs to (`step * Ts`, from 0; every
//! payload also carries it as `time_s`), but never later than the tick it was read at (a
//! forged claim of a later step is logged when it came; attack commands when they came, the
//! step they apply from in the payload) and never earlier than the latest on its channel (a
//! replayed sample of an older step is logged at that latest time, its own step in its
//! payload). Chunks are zstd-compressed. A metadata
//! record `run` holds the scenario, the command line, the commit and the crate version.

use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};

use schemars::generate::SchemaSettings;
use schemars::JsonSchema;
use serde::Serialize;
use serde_json::{json, Value};
use thiserror::Error;

use common::Step;

pub mod capture;
pub mod counterfactual;
pub mod read;
mod taps;
pub mod view;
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
        schema: String,
        /// Cause.
        source: serde_json::Error,
    },
}

/// The MCAP topic of an iceoryx2 service: `edge.1.2` is `/edge/1/2`.
pub fn topic(service: &str) -> String {
    format!("/{}", service.replace('.', "/"))
}

/// The JSON Schema (draft 2020-12) of `V`'s recorded form, everything inline (one document per
/// channel), titled with the type's name.
pub fn schema_of<V: JsonSchema>() -> Value {
    let generator = SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    let mut schema = generator.into_root_schema_for::<V>().to_value();
    schema["title"] = json!(V::schema_name());
    schema
}

/// An MCAP file being written: channels opened as their first message comes, messages counted
/// per topic.
pub struct MessageLog<W: Write + Seek> {
    writer: mcap::Writer<W>,
    ts_s: f64,
    schemas: HashMap<String, u16>,
    /// Per topic: its channel and the latest log time on it.
    channels: HashMap<String, (u16, u64)>,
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
    /// A log on `out` for a run of sampling time `ts_s` (zstd chunks, compressed on this
    /// thread).
    pub fn new(out: W, ts_s: f64) -> Result<Self, RecordError> {
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .library(format!(
                "secure-consensus recorder {}",
                env!("CARGO_PKG_VERSION")
            ))
            .create(out)?;
        Ok(Self {
            writer,
            ts_s,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            counts: BTreeMap::new(),
        })
    }

    /// The run's sampling time (s).
    pub fn ts_s(&self) -> f64 {
        self.ts_s
    }

    /// Writes `message` on `topic` as part of step `step`.
    pub fn record<V: Serialize + JsonSchema>(
        &mut self,
        topic: &str,
        message: &V,
        step: Step,
    ) -> Result<(), RecordError> {
        let data = serde_json::to_vec(message).map_err(|source| RecordError::Json {
            schema: V::schema_name().into_owned(),
            source,
        })?;
        let own = (step.0 as f64 * self.ts_s * 1e9).round() as u64;
        let (channel, latest) = self.channel::<V>(topic)?;
        *latest = (*latest).max(own);
        let time = *latest;
        let count = self.counts.entry(topic.to_string()).or_insert(0);
        *count += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *count as u32,
            log_time: time,
            publish_time: time,
        };
        self.writer.write_to_known_channel(&header, &data)?;
        Ok(())
    }

    /// The channel of `topic`, opened (with `V`'s schema) if new, and the latest log time on
    /// it (kept: a message is logged at its own step's time or this, whichever is later).
    fn channel<V: JsonSchema>(&mut self, topic: &str) -> Result<(u16, &mut u64), RecordError> {
        if self.channels.contains_key(topic) {
            let (id, latest) = self.channels.get_mut(topic).expect("just looked");
            return Ok((*id, latest));
        }
        let name = V::schema_name().into_owned();
        let schema_id = match self.schemas.get(&name) {
            Some(&id) => id,
            None => {
                let bytes = serde_json::to_vec(&schema_of::<V>()).expect("a JSON value encodes");
                let id = self.writer.add_schema(&name, "jsonschema", &bytes)?;
                self.schemas.insert(name, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())?;
        let (_, latest) = self.channels.entry(topic.to_string()).or_insert((id, 0));
        Ok((id, latest))
    }

    /// Writes a metadata record `name` (strings by key).
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        self.writer.write_metadata(&mcap::records::Metadata {
            name: name.to_string(),
            metadata: entries,
        })?;
        Ok(())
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
    use crate::view::{SampleView, TelemetryView, TickView};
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
    fn a_schema_describes_the_recorded_form() {
        let s = schema_of::<TelemetryView>();
        assert_eq!(s["title"], "Telemetry");
        assert!(!s.to_string().contains("$ref"), "{s}");
        let p = &s["properties"];
        // Enum codes by name, each with its meaning.
        let offline = p["mpc"]["oneOf"]
            .as_array()
            .unwrap()
            .iter()
            .find(|v| v["const"] == "offline")
            .expect("offline is a status");
        assert!(offline["description"].as_str().unwrap().contains("offline"));
        let position = &p["state"]["properties"]["position"];
        assert_eq!(position["type"], json!(["number", "null"]));
        assert!(position["description"].as_str().unwrap().contains("(m)"));
        let flags = p["flags"]["description"].as_str().unwrap();
        for (name, bit) in common::trace::flags::NAMES {
            assert!(flags.contains(&format!("{bit} {name}")), "{flags}");
        }
        assert!(p["robot"]["description"]
            .as_str()
            .unwrap()
            .contains("1 to N"));
        assert_eq!(p["robot"]["minimum"], 1);
        let required: Vec<&str> = s["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| k.as_str().unwrap())
            .collect();
        assert!(required.contains(&"d") && required.contains(&"tag"));
    }

    #[test]
    fn an_mcap_reader_decodes_what_the_log_wrote() {
        let mut buf = Cursor::new(Vec::new());
        let mut log = MessageLog::new(&mut buf, 0.05).unwrap();
        log.metadata("run", [("commit".to_string(), "abc".to_string())].into())
            .unwrap();
        for u in 0..3u64 {
            let tick = TickView::of(&Tick::new(u, TickCommand::Step), 0.05);
            log.record("/tick", &tick, Step(u)).unwrap();
            log.record("/edge/1/2", &SampleView::of(&sample(u), 0.05), Step(u))
                .unwrap();
            let mut t = Telemetry::ack(u, common::RobotId(1));
            t.d = [0.125, -0.5];
            log.record("/robot/2/telemetry", &TelemetryView::of(&t, 0.05), Step(u))
                .unwrap();
        }
        // A replayed sample of step 0 after step 2's: logged at its channel's latest time.
        log.record("/edge/1/2", &SampleView::of(&sample(0), 0.05), Step(0))
            .unwrap();
        let counts = log.counts().clone();
        assert_eq!(counts.values().sum::<u64>(), 10);
        assert_eq!(log.finish().unwrap().0, counts);
        let bytes = buf.into_inner();

        let mut seen: BTreeMap<String, u64> = BTreeMap::new();
        let mut latest: BTreeMap<String, u64> = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let topic = m.channel.topic.clone();
            *seen.entry(topic.clone()).or_insert(0) += 1;
            assert_eq!(m.channel.message_encoding, "json");
            let schema = m.channel.schema.as_ref().expect("a schema");
            assert_eq!(schema.encoding, "jsonschema");
            let schema: Value = serde_json::from_slice(&schema.data).unwrap();
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            // Every field is one the schema names.
            for k in v.as_object().unwrap().keys() {
                assert!(schema["properties"].get(k).is_some(), "{topic}: {k}");
            }
            assert_eq!(m.publish_time, m.log_time);
            let previous = latest.insert(topic.clone(), m.log_time).unwrap_or(0);
            assert!(m.log_time >= previous, "{topic}");
            let step = v["step"].as_u64().unwrap();
            let own = (step as f64 * 0.05 * 1e9).round() as u64;
            assert_eq!(m.log_time, own.max(previous));
            match topic.as_str() {
                "/edge/1/2" => {
                    assert_eq!(schema["title"], "Sample");
                    assert_eq!(v["state"]["position"], json!(0.25 * step as f64));
                    assert_eq!(v["from"], 1);
                }
                "/robot/2/telemetry" => {
                    assert_eq!(v["d"]["position"], 0.125);
                    assert_eq!(v["robot"], 2);
                }
                "/tick" => assert_eq!(v["command"], "step"),
                other => panic!("unexpected topic {other}"),
            }
        }
        assert_eq!(seen, counts);
        let mut chunks = 0;
        let mut metadata = Vec::new();
        for r in mcap::read::LinearReader::new(&bytes).unwrap() {
            match r.unwrap() {
                mcap::records::Record::Chunk { header, .. } => {
                    assert_eq!(header.compression, "zstd");
                    chunks += 1;
                }
                mcap::records::Record::Metadata(m) => metadata.push(m),
                _ => {}
            }
        }
        assert!(chunks > 0);
        assert_eq!(metadata.len(), 1);
        assert_eq!(metadata[0].name, "run");
        assert_eq!(metadata[0].metadata["commit"], "abc");
    }
}
