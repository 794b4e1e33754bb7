//! The recorder's ears: a subscriber on every service of a run, drained into a
//! [`MessageLog`], each message in its recorded form ([`crate::view`]) on its sender's channel.
//! They only read: a run's processes cannot tell whether they are there, beyond one more
//! subscriber on each service (the services leave room for it).

use std::io::{Seek, Write};

use common::math::graph::Graph;
use common::Step;
use wire::{
    AttackCommand, Hello, IpcNode, Limits, ProtocolError, SubscriberOf, Telemetry, Tick,
    WireSample, ATTACKER, RECORDER,
};

use crate::view::{AckView, AttackView, HelloView, SampleView, TelemetryView, TickView};
use crate::{topic, MessageLog, RecordError};

/// A subscriber on every service of a run but the header (the recorder records the one it
/// verified) and the reports: hello, tick, telemetry, every edge of the graph and every
/// robot's attack port.
pub struct Taps {
    hello: SubscriberOf<Hello>,
    tick: SubscriberOf<Tick>,
    telemetry: SubscriberOf<Telemetry>,
    /// `(topic, subscriber)` per edge, in the graph's order.
    edges: Vec<(String, SubscriberOf<WireSample>)>,
    /// `(topic, subscriber)` per robot.
    attacks: Vec<(String, SubscriberOf<AttackCommand>)>,
    /// Each robot's telemetry topic, `/robot/L/telemetry`.
    telemetry_topics: Vec<String>,
}

impl std::fmt::Debug for Taps {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Taps")
            .field("edges", &self.edges.len())
            .field("attacks", &self.attacks.len())
            .finish()
    }
}

impl Taps {
    /// Opens the services of a run of `graph` (with the run's `limits`) and subscribes to
    /// each; the hellos' history (1 per participant) is asked for, so that the hellos sent
    /// before the recorder joined reach it when their senders offer them again at the first
    /// tick ([`wire::Announced::offer_again`]).
    pub fn open(node: &IpcNode, limits: &Limits, graph: &Graph) -> Result<Self, ProtocolError> {
        let mut edges = Vec::new();
        for (from, to) in graph.edges() {
            let f = wire::edge_channel(node, limits, from, to)?;
            let name = format!("edge.{}.{}", from.number(), to.number());
            edges.push((topic(&name), wire::subscriber(&f, &name, 0)?));
        }
        let mut attacks = Vec::new();
        for l in 0..graph.robots() {
            let robot = common::RobotId::from_index(l);
            let f = wire::attack_channel(node, limits, robot)?;
            let name = format!("attack.{}", robot.number());
            attacks.push((topic(&name), wire::subscriber(&f, &name, 0)?));
        }
        Ok(Self {
            hello: wire::subscriber(&wire::hello_channel(node, limits)?, "hello", 1)?,
            tick: wire::subscriber(&wire::tick_channel(node, limits)?, "tick", 0)?,
            telemetry: wire::subscriber(&wire::telemetry_channel(node, limits)?, "telemetry", 0)?,
            edges,
            attacks,
            telemetry_topics: (1..=graph.robots())
                .map(|l| format!("/robot/{l}/telemetry"))
                .collect(),
        })
    }

    /// Connects every subscriber to the publishers that appeared since it last looked.
    pub fn connect(&self) -> Result<(), ProtocolError> {
        wire::update_connections(&self.hello)?;
        wire::update_connections(&self.tick)?;
        wire::update_connections(&self.telemetry)?;
        for (_, s) in &self.edges {
            wire::update_connections(s)?;
        }
        for (_, s) in &self.attacks {
            wire::update_connections(s)?;
        }
        Ok(())
    }

    /// Writes every message waiting on every service at tick `u` into `log`, each at its own
    /// step (a tick's, a sample's measurement step, a telemetry row's) unless that is past `u`
    /// (a forged claim of a later step: logged at `u`, when it came); hellos at step 0, attack
    /// commands at `u` (the step they apply from is in the payload). They go in in the order of
    /// those steps (stable), so that a file's log times grow from one drain to the next as well
    /// as on each channel. Returns how many.
    pub fn drain_into<W: Write + Seek>(
        &self,
        log: &mut MessageLog<W>,
        u: Step,
    ) -> Result<u64, RecordError> {
        let mut drained: Vec<(Step, Drained<'_>)> = Vec::new();
        for m in wire::drain(&self.hello)? {
            drained.push((Step(0), Drained::Hello(m)));
        }
        for m in wire::drain(&self.tick)? {
            drained.push((Step(m.step.min(u.0)), Drained::Tick(m)));
        }
        for (topic, s) in &self.edges {
            for m in wire::drain(s)? {
                drained.push((Step(m.step.min(u.0)), Drained::Sample(topic, m)));
            }
        }
        for (topic, s) in &self.attacks {
            for m in wire::drain(s)? {
                drained.push((u, Drained::Attack(topic, m)));
            }
        }
        for m in wire::drain(&self.telemetry)? {
            drained.push((Step(m.step.min(u.0)), Drained::Telemetry(m)));
        }
        drained.sort_by_key(|(at, _)| *at);
        let ts = log.ts_s();
        for (at, m) in &drained {
            match m {
                Drained::Hello(m) => log.record("/hello", &HelloView::of(m), *at)?,
                Drained::Tick(m) => log.record("/tick", &TickView::of(m, ts), *at)?,
                Drained::Sample(topic, m) => log.record(topic, &SampleView::of(m, ts), *at)?,
                Drained::Attack(topic, m) => log.record(topic, &AttackView::of(m), *at)?,
                Drained::Telemetry(m) => self.record_telemetry(log, m, *at)?,
            }
        }
        Ok(drained.len() as u64)
    }

    /// A telemetry message on its sender's channel: a robot's row on `/robot/L/telemetry`, an
    /// acknowledgement on `/attacker/ack` or `/recorder/ack`, anything else (an id that is
    /// none of these) on `/telemetry/other`.
    fn record_telemetry<W: Write + Seek>(
        &self,
        log: &mut MessageLog<W>,
        m: &Telemetry,
        at: Step,
    ) -> Result<(), RecordError> {
        let ts = log.ts_s();
        match m.robot {
            r if r == ATTACKER.0 => log.record("/attacker/ack", &AckView::of(m, ts), at),
            r if r == RECORDER.0 => log.record("/recorder/ack", &AckView::of(m, ts), at),
            r => {
                let topic = self
                    .telemetry_topics
                    .get(usize::from(r))
                    .map_or("/telemetry/other", String::as_str);
                log.record(topic, &TelemetryView::of(m, ts), at)
            }
        }
    }
}

/// A message drained from one of the taps, with its channel's topic where the service has one
/// per edge or robot.
enum Drained<'a> {
    Hello(Hello),
    Tick(Tick),
    Sample(&'a str, WireSample),
    Attack(&'a str, AttackCommand),
    Telemetry(Telemetry),
}
