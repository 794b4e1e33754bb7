//! The outbound side: this host's services read and sent to the hosts that need them, in order.

use anyhow::{anyhow, Result};
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::route;
use crate::route::{Layout, Relayed, Routes};
use crate::shared::{Count, Flags, Sent};
use crate::uplink::Uplink;
use common::RobotId;
use wire::{Limits, TickCommand};

/// Test hook: with this variable set in its environment, a bridge behaves as a compromised
/// one, sending ahead of every edge sample it relays an altered copy (state + 1, tag kept),
/// which the receivers must refuse, and (a host other than 0) once a gone notice for one of
/// its robots under no key, which host 0 must refuse (the tests of end-to-end authentication).
pub const FORGE_TEST_ENV: &str = "SC_TEST_FORGING_BRIDGE";

/// What the outbound thread serves: this host's place in the run.
pub(crate) struct Place {
    pub(crate) prefix: String,
    pub(crate) limits: Limits,
    pub(crate) routes: Routes,
    pub(crate) layout: Layout,
    pub(crate) host: usize,
}

/// The outbound thread of `place`, started once its ports are open (a hello sent as soon as the header
/// is here must find its subscribers); `None` if they could not be opened (the error is the
/// thread's, returned).
pub(crate) fn spawn_outbound(
    place: Place,
    skip: Vec<wire::UniquePublisherId>,
    uplink: &Arc<Uplink>,
    flags: &Arc<Flags>,
) -> Result<Option<std::thread::JoinHandle<Result<Sent>>>> {
    let (uplink, flags) = (uplink.clone(), flags.clone());
    let (ready, opened) = mpsc::channel();
    let thread = std::thread::spawn(move || {
        let Place {
            prefix,
            limits,
            routes,
            layout,
            host,
        } = place;
        let ports = OutboundPorts::open(&prefix, &limits, &routes, &layout, host);
        let _ = ready.send(ports.is_ok());
        ports?.serve(&skip, &uplink, &flags)
    });
    if opened.recv() == Ok(true) {
        return Ok(Some(thread));
    }
    thread
        .join()
        .map_err(|_| anyhow!("the outbound thread panicked"))?
        .map(|_| None)
}

/// The robots of a host other than 0, watched by the pids of their hellos (this host's
/// processes, which the coordinator on host 0 cannot see).
#[derive(Debug, Default)]
struct Watch {
    pub(crate) robots: Vec<(u16, u32)>,
    checked: Option<Instant>,
}

impl Watch {
    /// Watches the agent that says `h`, if it is one of `host`'s.
    pub(crate) fn hello(&mut self, h: &wire::Hello, host: usize, host_of: &[usize]) {
        let ours = matches!(wire::Role::try_from(h.role), Ok(wire::Role::Agent))
            && host_of.get(h.robot as usize) == Some(&host);
        if ours && !self.robots.iter().any(|(r, _)| *r == h.robot) {
            self.robots.push((h.robot, h.pid));
        }
    }

    /// The watched robots whose process has died since the last call (at most every 100 ms);
    /// each is said once.
    fn dead(&mut self) -> Vec<u16> {
        if self
            .checked
            .is_some_and(|t| t.elapsed() < Duration::from_millis(100))
        {
            return Vec::new();
        }
        self.checked = Some(Instant::now());
        let (dead, alive) = self
            .robots
            .iter()
            .partition(|(_, pid)| !wire::process_alive(*pid));
        self.robots = alive;
        dead.into_iter().map(|(r, _)| r).collect()
    }
}

/// This host's subscribers of what goes to other hosts.
struct OutboundPorts {
    pub(crate) _node: wire::IpcNode,
    /// Where control messages go: every other host from host 0, host 0 from the others.
    control_to: Vec<usize>,
    pub(crate) routes: Routes,
    /// What wakes the thread: `tick.ev` on host 0, `telemetry.ev` elsewhere (hellos and
    /// reports are rarer: found by the short wait's timeout).
    wake: wire::ListenerPort,
    pub(crate) header: Option<wire::SubscriberOf<wire::Header>>,
    pub(crate) tick: Option<wire::SubscriberOf<wire::Tick>>,
    pub(crate) hello: Option<wire::SubscriberOf<wire::Hello>>,
    pub(crate) telemetry: Option<wire::SubscriberOf<wire::Telemetry>>,
    pub(crate) report: Option<wire::ReportSubscriber>,
    /// One per `routes.edges_out`, in its order.
    pub(crate) edges: Vec<wire::SubscriberOf<wire::WireSample>>,
    pub(crate) attacks: Vec<(RobotId, usize, wire::SubscriberOf<wire::AttackCommand>)>,
    /// This host, and the host of each robot (a host other than 0 watches its robots).
    pub(crate) host: usize,
    pub(crate) host_of: Vec<usize>,
}

impl OutboundPorts {
    pub(crate) fn open(
        prefix: &str,
        l: &Limits,
        routes: &Routes,
        layout: &Layout,
        host: usize,
    ) -> Result<Self> {
        let hosts = layout.hosts;
        let node = wire::create_node(prefix, "bridge-out")?;
        let wake_on = if host == 0 { "tick.ev" } else { "telemetry.ev" };
        let wake = wire::listener(&wire::event_channel(&node, l, wake_on)?, wake_on)?;
        let mut edges = Vec::new();
        for ((from, to), _) in &routes.edges_out {
            let f = wire::edge_channel(&node, l, *from, *to)?;
            edges.push(wire::subscriber(&f, "edge", 0)?);
        }
        let mut attacks = Vec::new();
        for &(r, k) in &routes.attacks_out {
            let f = wire::attack_channel(&node, l, r)?;
            attacks.push((r, k, wire::subscriber(&f, "attack", 0)?));
        }
        let (mut header, mut tick, mut hello, mut telemetry, mut report) =
            (None, None, None, None, None);
        if host == 0 {
            header = Some(wire::subscriber(
                &wire::header_channel(&node, l)?,
                "header",
                1,
            )?);
            tick = Some(wire::subscriber(&wire::tick_channel(&node, l)?, "tick", 0)?);
        } else {
            hello = Some(wire::subscriber(
                &wire::hello_channel(&node, l)?,
                "hello",
                0,
            )?);
            telemetry = Some(wire::subscriber(
                &wire::telemetry_channel(&node, l)?,
                "telemetry",
                0,
            )?);
            report = Some(wire::report_subscriber(&wire::report_channel(&node, l)?)?);
        }
        Ok(Self {
            _node: node,
            routes: routes.clone(),
            wake,
            header,
            tick,
            hello,
            telemetry,
            report,
            edges,
            attacks,
            control_to: if host == 0 {
                (1..hosts).collect()
            } else {
                vec![0]
            },
            host,
            host_of: layout.host_of.clone(),
        })
    }

    /// Reads this host's services and sends what crosses, control messages after the samples
    /// and commands drained with them (the order of [`route`]'s doc), until told it is done.
    /// Returns how many messages of each kind it sent.
    pub(crate) fn serve(
        &self,
        skip: &[wire::UniquePublisherId],
        uplink: &Uplink,
        flags: &Flags,
    ) -> Result<Sent> {
        let forge = std::env::var_os(FORGE_TEST_ENV).is_some();
        let mut sent = Sent::new();
        let mut watch = Watch::default();
        if forge && self.host != 0 {
            // A gone notice under no key for one of this host's robots: host 0 must refuse it
            // and keep the robot.
            if let Some(r) = self.host_of.iter().position(|&h| h == self.host) {
                let tag = [0; common::security::auth::TAG_LEN];
                uplink.send(
                    0,
                    &Relayed::Gone {
                        robot: r as u16,
                        tag,
                    },
                    true,
                )?;
                sent.count("forged_gone");
            }
        }
        while !flags.done.load(Ordering::Relaxed) {
            wire::wait(&self.wake, Duration::from_millis(5))?;
            let control = self.control()?;
            if self.host != 0 && !flags.stopped.load(Ordering::Relaxed) {
                for m in &control {
                    if let Relayed::Hello(h) = m {
                        watch.hello(h, self.host, &self.host_of);
                    }
                }
                for r in watch.dead() {
                    tracing::error!("robot {} of host {} is gone", r + 1, self.host);
                    uplink.send(0, &Relayed::gone(&uplink.key, self.host, 0, r), true)?;
                    sent.count("gone");
                }
            }
            let reliable = flags.lockstep.load(Ordering::Relaxed);
            self.relay_edges(skip, uplink, reliable, forge, &mut sent)?;
            for (r, k, sub) in &self.attacks {
                for command in wire::drain_except(sub, skip)? {
                    let m = Relayed::Attack {
                        robot: r.0,
                        command,
                    };
                    uplink.send(*k, &m, true)?;
                    sent.count(m.kind());
                }
            }
            for m in control {
                match &m {
                    Relayed::Tick(t)
                        if matches!(TickCommand::try_from(t.command), Ok(TickCommand::Stop)) =>
                    {
                        flags.stopped.store(true, Ordering::Relaxed)
                    }
                    Relayed::Header(h) => flags.lockstep.store(h.realtime == 0, Ordering::Relaxed),
                    _ => {}
                }
                for &k in &self.control_to {
                    uplink.send(k, &m, true)?;
                    sent.count(m.kind());
                }
            }
        }
        Ok(sent)
    }

    /// Sends the samples waiting on the edges that cross (with `forge`, an altered copy of
    /// each ahead of it: [`FORGE_TEST_ENV`]).
    fn relay_edges(
        &self,
        skip: &[wire::UniquePublisherId],
        uplink: &Uplink,
        reliable: bool,
        forge: bool,
        sent: &mut Sent,
    ) -> Result<()> {
        for ((e, to), sub) in self.routes.edges_out.iter().zip(&self.edges) {
            for sample in wire::drain_except(sub, skip)? {
                let sent_us = route::now_us();
                let edge = |sample| Relayed::Edge {
                    from: e.0 .0,
                    to: e.1 .0,
                    sent_us,
                    sample,
                };
                for &h in to {
                    if forge {
                        let mut altered = sample;
                        altered.state[0] += 1.0;
                        uplink.send(h, &edge(altered), reliable)?;
                        sent.count("forged");
                    }
                    uplink.send(h, &edge(sample), reliable)?;
                    sent.count("edge");
                }
            }
        }
        Ok(())
    }

    /// The control messages waiting: header and ticks (host 0), or hellos, telemetry and
    /// reports (the others).
    pub(crate) fn control(&self) -> Result<Vec<Relayed>> {
        let mut out = Vec::new();
        if let Some(s) = &self.header {
            out.extend(wire::drain(s)?.into_iter().map(Relayed::Header));
        }
        if let Some(s) = &self.tick {
            out.extend(wire::drain(s)?.into_iter().map(Relayed::Tick));
        }
        if let Some(s) = &self.hello {
            out.extend(wire::drain(s)?.into_iter().map(Relayed::Hello));
        }
        if let Some(s) = &self.telemetry {
            out.extend(wire::drain(s)?.into_iter().map(Relayed::Telemetry));
        }
        if let Some(s) = &self.report {
            out.extend(wire::drain_bytes(s)?.into_iter().map(Relayed::Report));
        }
        Ok(out)
    }
}
