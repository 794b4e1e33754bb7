//! The recorder's taps on real iceoryx2 services, beside a run's own subscribers: what the
//! publishers sent is what an MCAP reader finds in the file, channel by channel.

use std::collections::BTreeMap;
use std::io::Cursor;

use common::math::graph::Graph;
use common::security::auth::TAG_LEN;
use common::{RobotId, Step};
use recorder::{MessageLog, Taps};
use wire::{Limits, Telemetry, Tick, TickCommand, WireSample};

/// Removes the run's shared memory when the test ends, passed or not.
struct Cleanup(String);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = wire::remove_leftovers(&self.0);
    }
}

#[test]
fn the_taps_record_every_message_of_every_service_beside_the_runs_own_subscribers() {
    let prefix = format!("{}taps_", wire::unique_prefix());
    let _cleanup = Cleanup(prefix.clone());
    let graph = Graph::paper();
    let limits = Limits {
        robots: graph.robots(),
        delay: 1,
    };
    let run = wire::create_node(&prefix, "run").unwrap();
    let tick_f = wire::tick_channel(&run, &limits).unwrap();
    let tick = wire::publisher(&tick_f, "tick").unwrap();
    let telemetry_f = wire::telemetry_channel(&run, &limits).unwrap();
    let telemetry = wire::publisher(&telemetry_f, "telemetry").unwrap();
    // The run's own ends of the telemetry and of one edge: the coordinator's subscriber, and
    // a receiver with an attacker overhearing it for replays.
    let coordinator = wire::subscriber(&telemetry_f, "telemetry", 0).unwrap();
    let edges: Vec<_> = graph
        .edges()
        .into_iter()
        .map(|(from, to)| {
            let f = wire::edge_channel(&run, &limits, from, to).unwrap();
            (from, to, wire::publisher(&f, "edge").unwrap(), f)
        })
        .collect();
    let (from0, to0, _, f0) = &edges[0];
    let receiver = wire::subscriber(f0, "edge", 0).unwrap();
    let overhear = wire::subscriber(f0, "edge", 0).unwrap();

    let rec = wire::create_node(&prefix, "recorder").unwrap();
    let taps = Taps::open(&rec, &limits, &graph).unwrap();
    taps.connect().unwrap();
    wire::update_connections(&tick).unwrap();
    wire::update_connections(&telemetry).unwrap();
    for (_, _, p, _) in &edges {
        wire::update_connections(p).unwrap();
    }

    let mut buf = Cursor::new(Vec::new());
    let mut log = MessageLog::new(&mut buf, 0.05).unwrap();
    let steps = 3u64;
    let mut sent: BTreeMap<String, u64> = BTreeMap::new();
    for u in 0..steps {
        wire::send(&tick, None, Tick::new(u, TickCommand::Step)).unwrap();
        *sent.entry("/tick".into()).or_default() += 1;
        for (from, to, p, _) in &edges {
            let s = WireSample {
                from: from.0,
                to: to.0,
                seq: u,
                step: u,
                state: [from.0 as f64 + 0.5, u as f64],
                tag: [0; TAG_LEN],
                origin: 0,
            };
            wire::send(p, None, s).unwrap();
            *sent
                .entry(format!("/edge/{}/{}", from.number(), to.number()))
                .or_default() += 1;
        }
        for l in 0..graph.robots() {
            let mut t = Telemetry::ack(u, RobotId::from_index(l));
            t.d = [l as f64, -(u as f64)];
            wire::send(&telemetry, None, t).unwrap();
            *sent
                .entry(format!("/robot/{}/telemetry", l + 1))
                .or_default() += 1;
        }
        // The recorder's own acknowledgement goes on a channel of its own.
        wire::send(&telemetry, None, Telemetry::ack(u, wire::RECORDER)).unwrap();
        *sent.entry("/recorder/ack".into()).or_default() += 1;
        let n = taps.drain_into(&mut log, Step(u)).unwrap();
        assert_eq!(
            n,
            2 + edges.len() as u64 + graph.robots() as u64,
            "step {u}"
        );
    }
    let (counts, _) = log.finish().unwrap();
    assert_eq!(counts, sent);
    // The run's own subscribers got everything too.
    assert_eq!(
        wire::drain(&coordinator).unwrap().len(),
        3 * (graph.robots() + 1)
    );
    assert_eq!(wire::drain(&receiver).unwrap().len(), 3);
    assert_eq!(wire::drain(&overhear).unwrap().len(), 3);

    let bytes = buf.into_inner();
    let mut read: BTreeMap<String, u64> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *read.entry(m.channel.topic.clone()).or_default() += 1;
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        let step = v["step"].as_u64().unwrap();
        assert_eq!(m.log_time, (step as f64 * 0.05 * 1e9).round() as u64);
        if m.channel.topic == format!("/edge/{}/{}", from0.number(), to0.number()) {
            // Robots by number, states by name.
            assert_eq!(v["from"], from0.number());
            assert_eq!(v["state"]["position"], from0.0 as f64 + 0.5);
        }
        if let Some(l) = m
            .channel
            .topic
            .strip_prefix("/robot/")
            .and_then(|t| t.strip_suffix("/telemetry"))
        {
            assert_eq!(v["robot"].to_string(), l);
            assert_eq!(v["d"]["position"], l.parse::<f64>().unwrap() - 1.0);
        }
    }
    assert_eq!(read, sent);
    assert_eq!(read.len(), 2 + edges.len() + graph.robots());
}
