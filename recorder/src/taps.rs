//! The recorder's ears: a subscriber on every service of a run, drained into a
//! [`MessageLog`]. They only read: a run's processes cannot tell whether they are there, beyond
//! one more subscriber on each service (the services leave room for it).

use std::io::{Seek, Write};

use common::math::graph::Graph;
use common::Step;
use wire::{
    AttackCommand, Header, Hello, IpcNode, Limits, ProtocolError, SubscriberOf, Telemetry, Tick,
    WireSample,
};

use crate::{topic, MessageLog, RecordError};

/// A subscriber on every service of a run but the reports: header, hello, tick, telemetry,
/// every edge of the graph and every robot's attack port.
pub struct Taps {
    header: SubscriberOf<Header>,
    hello: SubscriberOf<Hello>,
    tick: SubscriberOf<Tick>,
    telemetry: SubscriberOf<Telemetry>,
    /// `(topic, subscriber)` per edge, in the graph's order.
    edges: Vec<(String, SubscriberOf<WireSample>)>,
    /// `(topic, subscriber)` per robot.
    attacks: Vec<(String, SubscriberOf<AttackCommand>)>,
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
    /// each; the header's history (1) is asked for, so a recorder that starts after the
    /// coordinator still records it.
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
            header: wire::subscriber(&wire::header_channel(node, limits)?, "header", 1)?,
            hello: wire::subscriber(&wire::hello_channel(node, limits)?, "hello", 0)?,
            tick: wire::subscriber(&wire::tick_channel(node, limits)?, "tick", 0)?,
            telemetry: wire::subscriber(&wire::telemetry_channel(node, limits)?, "telemetry", 0)?,
            edges,
            attacks,
        })
    }

    /// Connects every subscriber to the publishers that appeared since it last looked.
    pub fn connect(&self) -> Result<(), ProtocolError> {
        wire::update_connections(&self.header)?;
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

    /// Writes every message waiting on every service into `log`, each at its own step (a
    /// tick's, a sample's measurement step, a telemetry row's, the step an attack command
    /// applies from); the header, hellos and commands that apply at once at `u`. Returns how
    /// many.
    pub fn drain_into<W: Write + Seek>(
        &self,
        log: &mut MessageLog<W>,
        u: Step,
    ) -> Result<u64, RecordError> {
        let mut n = 0;
        for m in wire::drain(&self.header)? {
            log.record("/header", "Header", &m, u)?;
            n += 1;
        }
        for m in wire::drain(&self.hello)? {
            log.record("/hello", "Hello", &m, u)?;
            n += 1;
        }
        for m in wire::drain(&self.tick)? {
            log.record("/tick", "Tick", &m, Step(m.step))?;
            n += 1;
        }
        for (topic, s) in &self.edges {
            for m in wire::drain(s)? {
                log.record(topic, "WireSample", &m, Step(m.step))?;
                n += 1;
            }
        }
        for (topic, s) in &self.attacks {
            for m in wire::drain(s)? {
                let at = if m.step == 0 { u } else { Step(m.step) };
                log.record(topic, "AttackCommand", &m, at)?;
                n += 1;
            }
        }
        for m in wire::drain(&self.telemetry)? {
            log.record("/telemetry", "Telemetry", &m, Step(m.step))?;
            n += 1;
        }
        Ok(n)
    }
}
