//! The inbound side: what other hosts send, published on this host's services (each message as its sender published it).

use anyhow::{bail, Result};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::route;
use crate::route::{EdgeTraffic, Latencies, Layout, Relayed, Routes, TickGate};
use crate::session::Inbound;
use crate::shared::{Count, Counts, Flags, Sent};
use crate::uplink::Uplink;
use common::RobotId;
use wire::{Limits, TickCommand};

/// This host's publishers of what other hosts send.
pub(crate) struct InboundPorts {
    pub(crate) _node: wire::IpcNode,
    pub(crate) header: Option<wire::PublisherOf<wire::Header>>,
    pub(crate) tick: Option<(wire::PublisherOf<wire::Tick>, wire::NotifierPort)>,
    pub(crate) hello: Option<(wire::PublisherOf<wire::Hello>, wire::NotifierPort)>,
    pub(crate) telemetry: Option<(wire::PublisherOf<wire::Telemetry>, wire::NotifierPort)>,
    pub(crate) report: Option<wire::ReportPublisher>,
    /// The local tick channel (to see the agents leave).
    tick_channel: Option<wire::PubSub<wire::Tick>>,
    pub(crate) edges: Vec<((RobotId, RobotId), wire::PublisherOf<wire::WireSample>)>,
    pub(crate) attacks: Vec<(RobotId, wire::PublisherOf<wire::AttackCommand>)>,
    /// Host 0: the coordinator's notices of robots of other hosts gone.
    gone: Option<wire::PublisherOf<wire::Gone>>,
}

impl InboundPorts {
    pub(crate) fn open(prefix: &str, l: &Limits, routes: &Routes, host: usize) -> Result<Self> {
        let node = wire::create_node(prefix, "bridge-in")?;
        let ev = |name: &str| -> Result<wire::NotifierPort> {
            Ok(wire::notifier(&wire::event_channel(&node, l, name)?, name)?)
        };
        let (mut header, mut tick, mut tick_channel) = (None, None, None);
        let (mut hello, mut telemetry, mut report, mut gone) = (None, None, None, None);
        if host == 0 {
            gone = Some(wire::publisher(&wire::gone_channel(&node, l)?, "gone")?);
            hello = Some((
                wire::publisher(&wire::hello_channel(&node, l)?, "hello")?,
                ev("hello.ev")?,
            ));
            telemetry = Some((
                wire::publisher(&wire::telemetry_channel(&node, l)?, "telemetry")?,
                ev("telemetry.ev")?,
            ));
            report = Some(wire::report_publisher(&wire::report_channel(&node, l)?)?);
        } else {
            header = Some(wire::publisher(&wire::header_channel(&node, l)?, "header")?);
            let ticks = wire::tick_channel(&node, l)?;
            tick = Some((wire::publisher(&ticks, "tick")?, ev("tick.ev")?));
            tick_channel = Some(ticks);
        }
        let mut edges = Vec::new();
        for &(from, to) in &routes.edges_in {
            let f = wire::edge_channel(&node, l, from, to)?;
            edges.push(((from, to), wire::publisher(&f, "edge")?));
        }
        let mut attacks = Vec::new();
        for &r in &routes.attacks_in {
            let f = wire::attack_channel(&node, l, r)?;
            attacks.push((r, wire::publisher(&f, "attack")?));
        }
        Ok(Self {
            _node: node,
            header,
            tick,
            hello,
            telemetry,
            report,
            tick_channel,
            edges,
            attacks,
            gone,
        })
    }

    /// The ids of its edge and attack publishers (the outbound side skips what they sent).
    pub(crate) fn ids(&self) -> Vec<wire::UniquePublisherId> {
        let mut ids: Vec<_> = self
            .edges
            .iter()
            .map(|(_, p)| wire::publisher_id(p))
            .collect();
        ids.extend(self.attacks.iter().map(|(_, p)| wire::publisher_id(p)));
        ids
    }
}

/// The inbound side at work.
pub(crate) struct Relay<'a> {
    pub(crate) host: usize,
    pub(crate) layout: &'a Layout,
    pub(crate) ports: InboundPorts,
    pub(crate) gate: TickGate,
    pub(crate) uplink: &'a Uplink,
    pub(crate) counts: Counts,
    pub(crate) flags: &'a Flags,
    /// Per inbound edge (`ports.edges`' order), the latencies of its arrivals.
    pub(crate) latencies: Vec<Latencies>,
    /// The other robot hosts, told of every tick seen here (those that gate on this one).
    pub(crate) seen_by: Vec<usize>,
}

impl Relay<'_> {
    /// The counts, with each edge's traffic (this side's arrivals, the uplink's sendings) and
    /// what the outbound side sent.
    pub(crate) fn finish(self, sent: Sent) -> Counts {
        let mut counts = self.counts;
        counts.edges = self
            .ports
            .edges
            .iter()
            .zip(&self.latencies)
            .map(|(((from, to), _), q)| EdgeTraffic {
                from: from.number(),
                to: to.number(),
                host: self.host,
                delivered: q.count(),
                latency_median_ms: q.quantile_ms(0.5),
                latency_p99_ms: q.quantile_ms(0.99),
                ..Default::default()
            })
            .collect();
        counts.edges.extend(self.uplink.edges());
        for (kind, n) in sent {
            *counts.sent.entry(kind).or_default() += n;
        }
        counts.lost = self.uplink.lost();
        counts
    }

    /// Serves until the run is over (or a signal, or host 0's bridge goes): the exit code.
    pub(crate) fn serve(
        &mut self,
        rx: &mpsc::Receiver<Inbound>,
        stop: &AtomicBool,
    ) -> Result<ExitCode> {
        let mut stopped_at: Option<Instant> = None;
        let mut peers_up = self.layout.hosts - 1;
        let mut updated = Instant::now();
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(ExitCode::from(common::io::exit::INTERRUPTED));
            }
            // A publisher hands its history to late subscribers only when it updates its
            // connections: an agent that starts after the header was relayed must get it.
            if let Some(h) = self
                .ports
                .header
                .as_ref()
                .filter(|_| updated.elapsed() > Duration::from_millis(20))
            {
                wire::update_connections(h)?;
                updated = Instant::now();
            }
            if self.flags.stopped.load(Ordering::Relaxed) {
                let t = *stopped_at.get_or_insert_with(Instant::now);
                // Linger until the local participants have read the stop (host k) or the
                // other bridges have gone (host 0), at most a few seconds.
                let left = match &self.ports.tick_channel {
                    Some(f) => wire::subscriber_count(f) == 0,
                    None => peers_up == 0,
                };
                if left || t.elapsed() > Duration::from_secs(5) {
                    return Ok(ExitCode::SUCCESS);
                }
            }
            match rx.recv_timeout(Duration::from_millis(20)) {
                Ok(Inbound::Message { from, bytes }) => self.deliver(from, &bytes)?,
                Ok(Inbound::Peer { host, alive: false }) => {
                    peers_up = peers_up.saturating_sub(1);
                    if self.flags.stopped.load(Ordering::Relaxed) {
                        continue;
                    }
                    if host == 0 {
                        bail!("the bridge of host 0 (the coordinator's) is gone");
                    }
                    tracing::error!("the bridge of host {host} is gone: its robots are cut off");
                    let cut: Vec<RobotId> = (0..self.layout.host_of.len())
                        .filter(|&l| self.layout.host_of[l] == host)
                        .map(RobotId::from_index)
                        .collect();
                    self.robots_gone(&cut)?;
                }
                Ok(Inbound::Peer { .. }) | Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => bail!("zenoh is gone"),
            }
        }
    }

    /// Publishes here what host `from` sent, if this host takes it from there.
    pub(crate) fn deliver(&mut self, from: usize, bytes: &[u8]) -> Result<()> {
        let Some(m) = Relayed::decode(bytes) else {
            self.counts.malformed += 1;
            return Ok(());
        };
        if !m.authentic(&self.uplink.key, from, self.host) {
            self.counts.forged += 1;
            return Ok(());
        }
        let p = &self.ports;
        let kind = m.kind();
        let delivered = match m {
            Relayed::Header(h) if from == 0 && p.header.is_some() => {
                self.flags
                    .lockstep
                    .store(h.realtime == 0, Ordering::Relaxed);
                let publisher = p.header.as_ref().expect("checked");
                wire::send(publisher, None, h)?;
                true
            }
            Relayed::Tick(t) if from == 0 && p.tick.is_some() => {
                self.tick(t)?;
                true
            }
            Relayed::Hello(h) if from != 0 => send_on(&p.hello, h)?,
            Relayed::Telemetry(t) if from != 0 => send_on(&p.telemetry, t)?,
            Relayed::Report(b) if from != 0 => match &p.report {
                Some(r) if b.len() <= wire::MAX_REPORT_BYTES + 32 => {
                    wire::send_bytes(r, &b)?;
                    true
                }
                _ => false,
            },
            Relayed::Edge {
                from: m,
                to,
                sent_us,
                sample,
            } => match p
                .edges
                .iter()
                .position(|(e, _)| *e == (RobotId(m), RobotId(to)))
            {
                Some(i) => {
                    wire::send(&p.edges[i].1, None, sample)?;
                    self.latencies[i].push(route::now_us().saturating_sub(sent_us));
                    true
                }
                None => false,
            },
            Relayed::Attack { robot, command } if from == 0 => {
                match p.attacks.iter().find(|(r, _)| *r == RobotId(robot)) {
                    Some((_, publisher)) => {
                        wire::send(publisher, None, command)?;
                        true
                    }
                    None => false,
                }
            }
            Relayed::Seen { step: u, .. } if from != 0 => {
                self.gate.seen(from, u);
                self.release()?;
                true
            }
            Relayed::Gone { robot: r, .. }
                if self.layout.host_of.get(r as usize) == Some(&from) =>
            {
                self.robots_gone(&[RobotId(r)])?
            }
            _ => false,
        };
        if delivered {
            *self.counts.delivered.entry(kind).or_default() += 1;
        } else {
            self.counts.unrouted += 1;
        }
        Ok(())
    }

    /// A tick from host 0: through the gate in lockstep, at once in real time; the other robot
    /// hosts are told it was seen.
    pub(crate) fn tick(&mut self, t: wire::Tick) -> Result<()> {
        if matches!(TickCommand::try_from(t.command), Ok(TickCommand::Step)) {
            for &k in &self.seen_by {
                let seen = Relayed::seen(&self.uplink.key, self.host, k, t.step);
                self.uplink.send(k, &seen, true)?;
                self.counts.sent.count("seen");
            }
        }
        // Ticks are gated in lockstep only: in real time a late sample is late.
        if self.flags.lockstep.load(Ordering::Relaxed) {
            self.gate.push(t);
            self.counts.held_max = self.counts.held_max.max(self.gate.held());
            self.release()
        } else {
            self.publish_tick(t)
        }
    }

    /// Tells the coordinator (host 0) that `robots` are gone; false on other hosts.
    fn robots_gone(&self, robots: &[RobotId]) -> Result<bool> {
        let Some(p) = &self.ports.gone else {
            return Ok(false);
        };
        for r in robots {
            wire::send(p, None, wire::Gone { robot: r.0 })?;
        }
        Ok(true)
    }

    pub(crate) fn release(&mut self) -> Result<()> {
        for t in self.gate.release() {
            self.publish_tick(t)?;
        }
        Ok(())
    }

    fn publish_tick(&self, t: wire::Tick) -> Result<()> {
        if let Some((p, n)) = &self.ports.tick {
            wire::send(p, Some(n), t)?;
        }
        if matches!(TickCommand::try_from(t.command), Ok(TickCommand::Stop)) {
            self.flags.stopped.store(true, Ordering::Relaxed);
        }
        Ok(())
    }
}

/// Sends `v` on an optional publisher with its event; false if this host has none.
fn send_on<T: std::fmt::Debug + wire::ZeroCopySend + Copy + 'static>(
    p: &Option<(wire::PublisherOf<T>, wire::NotifierPort)>,
    v: T,
) -> Result<bool> {
    match p {
        Some((publisher, notifier)) => {
            wire::send(publisher, Some(notifier), v)?;
            Ok(true)
        }
        None => Ok(false),
    }
}
