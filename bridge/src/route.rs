//! What a host's bridge relays, and the order it keeps: pure, no zenoh and no iceoryx2.
//!
//! Host 0 runs the coordinator and, when the run has them, the attacker and the recorder; each
//! robot runs on the host its group names ([`common::io::scenario::HostsSection`]). A service
//! crosses from host `g` to host `h` when a process on `g` may send on it and one on `h` reads
//! it: edge `M -> L` from `M`'s host to `L`'s (and to host 0 when an attacker or a recorder
//! listens there; from host 0 when an attacker may forge on it), `attack.L` from host 0 to
//! `L`'s host, `header` and `tick` from host 0 to every host, `hello`, `telemetry` and
//! `report` from every host to host 0.
//!
//! Order: a bridge sends, on one ordered stream per destination, what it drained of the edges
//! and attack commands *after* the control messages it read (a robot publishes its samples
//! before its acknowledgement, the attacker its commands before its own, the coordinator its
//! tick after every acknowledgement), so that whatever a receiver may need for step `u` is
//! ahead of the tick of step `u` on every stream that carries both. With three or more hosts a
//! robot's samples and the tick reach a third host on different streams: host `h` then holds
//! lockstep tick `u` until every other robot host has said it has seen tick `u` ([`Relayed::Seen`],
//! sent on the same streams as its samples, after them): [`TickGate`].

use common::io::scenario::Scenario;
use common::security::auth::{ControlKey, TAG_LEN};
use common::RobotId;
use wire::{AttackCommand, Header, Hello, Telemetry, Tick, WireSample};

/// Where the run's processes are.
#[derive(Debug, Clone)]
pub struct Layout {
    /// Host of each robot, by index.
    pub host_of: Vec<usize>,
    /// Hosts.
    pub hosts: usize,
    /// Edges `(from, to)` of the graph (`to` hears `from`).
    pub edges: Vec<(RobotId, RobotId)>,
    /// An attacker runs on host 0 (it may forge on, and overhears, any edge).
    pub attacker: bool,
    /// A recorder runs on host 0 (it reads every edge).
    pub recorder: bool,
}

impl Layout {
    /// The layout of `s` (its `[hosts]`), with or without an attacker and a recorder.
    pub fn of(s: &Scenario, attacker: bool, recorder: bool) -> anyhow::Result<Self> {
        let g = s.graph()?;
        let robots = s.robots();
        let mut edges = Vec::new();
        for l in 0..robots {
            let to = RobotId::from_index(l);
            for from in g.in_neighbours(to) {
                edges.push((from, to));
            }
        }
        Ok(Self {
            host_of: (0..robots)
                .map(|l| s.hosts.host_of(RobotId::from_index(l)))
                .collect(),
            hosts: s.hosts.hosts(),
            edges,
            attacker,
            recorder,
        })
    }

    fn host(&self, r: RobotId) -> usize {
        self.host_of[r.index()]
    }

    /// A process on host `h` may publish on edge `e`.
    fn sends_on(&self, h: usize, e: (RobotId, RobotId)) -> bool {
        self.host(e.0) == h || (h == 0 && self.attacker)
    }

    /// A process on host `h` reads edge `e`.
    fn reads(&self, h: usize, e: (RobotId, RobotId)) -> bool {
        self.host(e.1) == h || (h == 0 && (self.attacker || self.recorder))
    }

    /// Hosts that run robots, other than `h` and host 0: those whose [`Relayed::Seen`] host
    /// `h` waits for before a lockstep tick.
    pub fn gate_hosts(&self, h: usize) -> Vec<usize> {
        (1..self.hosts)
            .filter(|&k| k != h && self.host_of.contains(&k))
            .collect()
    }
}

/// What one host's bridge relays.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Routes {
    /// Edges it reads here and sends, each with the hosts it goes to.
    pub edges_out: Vec<((RobotId, RobotId), Vec<usize>)>,
    /// Edges it publishes here (what arrives on them from another host).
    pub edges_in: Vec<(RobotId, RobotId)>,
    /// Robots whose `attack.L` it reads here and sends to their host (host 0).
    pub attacks_out: Vec<(RobotId, usize)>,
    /// Robots whose `attack.L` it publishes here.
    pub attacks_in: Vec<RobotId>,
}

impl Routes {
    /// The routes of host `h`.
    pub fn plan(layout: &Layout, h: usize) -> Self {
        let mut r = Routes::default();
        for &e in &layout.edges {
            if layout.sends_on(h, e) {
                let to: Vec<usize> = (0..layout.hosts)
                    .filter(|&k| k != h && layout.reads(k, e))
                    .collect();
                if !to.is_empty() {
                    r.edges_out.push((e, to));
                }
            }
            let from_elsewhere = (0..layout.hosts).any(|k| k != h && layout.sends_on(k, e));
            if from_elsewhere && layout.reads(h, e) {
                r.edges_in.push(e);
            }
        }
        for (l, &k) in layout.host_of.iter().enumerate() {
            let robot = RobotId::from_index(l);
            if h == 0 && k != 0 && layout.attacker {
                r.attacks_out.push((robot, k));
            }
            if h != 0 && k == h && layout.attacker {
                r.attacks_in.push(robot);
            }
        }
        r
    }
}

/// One message between bridges, postcard-encoded: the message as its sender published it
/// (every field, the tag included, so authentication holds end to end), with the channel it
/// was on.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Relayed {
    /// The coordinator's header.
    Header(Header),
    /// A participant's hello.
    Hello(Hello),
    /// A tick.
    Tick(Tick),
    /// An acknowledgement with its row.
    Telemetry(Telemetry),
    /// A sample on edge `from -> to` (the channel; the payload may claim otherwise).
    Edge {
        /// Sender's index.
        from: u16,
        /// Receiver's index.
        to: u16,
        /// When the sending bridge read it (microseconds of the Unix epoch, its clock): the
        /// link's latency, measured where it arrives (one clock on one machine; across real
        /// machines it includes their clocks' offset).
        sent_us: u64,
        /// The sample.
        sample: WireSample,
    },
    /// A command on `attack.robot`.
    Attack {
        /// Target's index.
        robot: u16,
        /// The command.
        command: AttackCommand,
    },
    /// An end-of-run report (its bytes).
    Report(Vec<u8>),
    /// The sending host has seen tick `step` (everything its robots sent at earlier steps is
    /// ahead of this on the stream). Signed with the bridges' key ([`Relayed::seen`]).
    Seen {
        /// The tick's step.
        step: u64,
        /// Over sender, receiver and step.
        tag: [u8; TAG_LEN],
    },
    /// Robot `robot` of the sending host is gone (its process died): for the coordinator
    /// ([`wire::Gone`]). Signed with the bridges' key ([`Relayed::gone`]).
    Gone {
        /// The robot's index.
        robot: u16,
        /// Over sender, receiver and robot.
        tag: [u8; TAG_LEN],
    },
}

/// What a bridge's own message's tag covers: its kind's value, from which host to which.
fn envelope(from: usize, to: usize, value: u64) -> [u8; 24] {
    let mut b = [0u8; 24];
    b[..8].copy_from_slice(&(from as u64).to_le_bytes());
    b[8..16].copy_from_slice(&(to as u64).to_le_bytes());
    b[16..].copy_from_slice(&value.to_le_bytes());
    b
}

impl Relayed {
    /// Its bytes on the wire.
    pub fn encode(&self) -> Vec<u8> {
        postcard::to_allocvec(self).expect("relayed messages always serialise")
    }

    /// Its kind, in words (the bridges' counts).
    pub fn kind(&self) -> &'static str {
        match self {
            Relayed::Header(_) => "header",
            Relayed::Hello(_) => "hello",
            Relayed::Tick(_) => "tick",
            Relayed::Telemetry(_) => "telemetry",
            Relayed::Edge { .. } => "edge",
            Relayed::Attack { .. } => "attack",
            Relayed::Report(_) => "report",
            Relayed::Seen { .. } => "seen",
            Relayed::Gone { .. } => "gone",
        }
    }

    /// Host `from` tells host `to` it has seen tick `step`, signed with the bridges' `key`.
    pub fn seen(key: &ControlKey, from: usize, to: usize, step: u64) -> Self {
        let tag = key.tag(b"seen", &envelope(from, to, step));
        Relayed::Seen { step, tag }
    }

    /// Host `from` tells host `to` (0) that its robot `robot` is gone, signed.
    pub fn gone(key: &ControlKey, from: usize, to: usize, robot: u16) -> Self {
        let tag = key.tag(b"gone", &envelope(from, to, robot as u64));
        Relayed::Gone { robot, tag }
    }

    /// False for a bridge's own message from host `from` to host `to` whose tag does not
    /// verify under the bridges' `key` (forged on the network, or replayed from another run or
    /// between other hosts); true for every other message (those carry their senders' tags,
    /// which their receivers check).
    pub fn authentic(&self, key: &ControlKey, from: usize, to: usize) -> bool {
        match self {
            Relayed::Seen { step, tag } => key.verify(b"seen", &envelope(from, to, *step), tag),
            Relayed::Gone { robot, tag } => {
                key.verify(b"gone", &envelope(from, to, *robot as u64), tag)
            }
            _ => true,
        }
    }

    /// From bytes: `None` unless they are exactly one message.
    pub fn decode(bytes: &[u8]) -> Option<Self> {
        match postcard::take_from_bytes::<Relayed>(bytes) {
            Ok((m, [])) => Some(m),
            _ => None,
        }
    }
}

/// Microseconds of the Unix epoch now.
pub fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// One edge's traffic as a bridge saw it: sent and lost (the sender's), delivered and the
/// latencies of what arrived (the receiver's).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EdgeTraffic {
    /// Sender's number (1-based).
    pub from: usize,
    /// Receiver's number.
    pub to: usize,
    /// The host it went to (the sender's entry) or arrived on (the receiver's).
    pub host: usize,
    /// Samples sent across.
    pub sent: u64,
    /// Of those, dropped by the emulated link (best effort, real time only).
    pub lost: u64,
    /// Samples that arrived here.
    pub delivered: u64,
    /// Median latency of those, ms.
    pub latency_median_ms: Option<f64>,
    /// Their 99th percentile, ms.
    pub latency_p99_ms: Option<f64>,
}

/// The latencies of one edge's arrivals, kept up to [`Latencies::CAP`] (a long run's first
/// ones; the counts go on).
#[derive(Debug, Default, Clone)]
pub struct Latencies {
    us: Vec<u32>,
    n: u64,
}

impl Latencies {
    /// Most latencies kept per edge.
    pub const CAP: usize = 1 << 20;

    /// One arrival, `us` after it was sent.
    pub fn push(&mut self, us: u64) {
        self.n += 1;
        if self.us.len() < Self::CAP {
            self.us.push(us.min(u32::MAX as u64) as u32);
        }
    }

    /// Arrivals counted (all of them, kept or not).
    pub fn count(&self) -> u64 {
        self.n
    }

    /// The `q`-quantile in ms (nearest rank), if any arrived.
    pub fn quantile_ms(&self, q: f64) -> Option<f64> {
        let mut v = self.us.clone();
        v.sort_unstable();
        let n = v.len();
        (n > 0).then(|| {
            let rank = ((q * n as f64).ceil() as usize).clamp(1, n);
            v[rank - 1] as f64 / 1e3
        })
    }
}

/// Holds a host's lockstep ticks until every other robot host has seen them too (see the
/// module's doc). Ticks leave in the order they came.
#[derive(Debug)]
pub struct TickGate {
    /// For each gating host, the last tick it has seen.
    seen: Vec<(usize, Option<u64>)>,
    held: std::collections::VecDeque<Tick>,
}

impl TickGate {
    /// A gate that waits for the hosts `gate_hosts` (none: every tick passes at once).
    pub fn new(gate_hosts: &[usize]) -> Self {
        Self {
            seen: gate_hosts.iter().map(|&k| (k, None)).collect(),
            held: Default::default(),
        }
    }

    /// Host `k` has seen tick `step`.
    pub fn seen(&mut self, k: usize, step: u64) {
        if let Some((_, s)) = self.seen.iter_mut().find(|(h, _)| *h == k) {
            *s = Some(s.map_or(step, |s| s.max(step)));
        }
    }

    /// A tick arrived.
    pub fn push(&mut self, t: Tick) {
        self.held.push_back(t);
    }

    /// The ticks that may go now, in order: a step tick `u >= 1` once every gating host has
    /// seen it too (so that what its robots sent at steps before `u` is here: it saw tick `u`
    /// only after their acknowledgements of `u - 1`, which came after their samples); other
    /// ticks (report, stop) and step 0 when they reach the front.
    pub fn release(&mut self) -> Vec<Tick> {
        let mut out = Vec::new();
        while let Some(t) = self.held.front() {
            let is_step = matches!(
                wire::TickCommand::try_from(t.command),
                Ok(wire::TickCommand::Step)
            );
            let ready = !is_step
                || t.step == 0
                || self
                    .seen
                    .iter()
                    .all(|(_, s)| s.is_some_and(|s| s >= t.step));
            if !ready {
                break;
            }
            out.extend(self.held.pop_front());
        }
        out
    }

    /// Ticks held now.
    pub fn held(&self) -> usize {
        self.held.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::TickCommand;

    fn r(n: u16) -> RobotId {
        RobotId(n)
    }

    fn paper(groups: Vec<Vec<usize>>, attacker: bool, recorder: bool) -> Layout {
        let mut s = Scenario::paper();
        s.hosts.groups = groups;
        Layout::of(&s, attacker, recorder).unwrap()
    }

    /// The paper's graph (eq. 93: 1 hears 2, 3, 4; 2 hears 3, 4; 3 hears 4) over two hosts,
    /// robots 1, 2 on host 0 and 3, 4 on host 1, routed by hand: four edges cross from host 1
    /// to host 0, none the other way.
    #[test]
    fn two_hosts_relay_exactly_the_edges_that_cross() {
        let l = paper(vec![vec![1, 2], vec![3, 4]], false, false);
        let h0 = Routes::plan(&l, 0);
        let h1 = Routes::plan(&l, 1);
        assert!(h0.edges_out.is_empty() && h1.edges_in.is_empty());
        let mut out1: Vec<_> = h1.edges_out.iter().map(|(e, _)| *e).collect();
        out1.sort();
        let crossing = vec![(r(2), r(0)), (r(2), r(1)), (r(3), r(0)), (r(3), r(1))];
        assert_eq!(out1, crossing);
        assert!(h1.edges_out.iter().all(|(_, to)| to == &[0]));
        let mut in0 = h0.edges_in.clone();
        in0.sort();
        assert_eq!(in0, crossing);
        assert!(h0.attacks_out.is_empty() && h1.attacks_in.is_empty());
        // Two hosts: host 1 gates on nobody (host 0 sends both its samples and the ticks).
        assert!(l.gate_hosts(1).is_empty());
        assert_eq!(l.gate_hosts(0), vec![1]);
    }

    /// With an attacker and a recorder on host 0, host 0 reads every edge and may forge on
    /// every edge: host 1's internal edge 4 -> 3 goes both ways, and the attack commands of
    /// robots 3 and 4 go to host 1.
    #[test]
    fn an_attacker_on_host_0_reads_and_forges_every_edge() {
        let l = paper(vec![vec![1, 2], vec![3, 4]], true, true);
        let h0 = Routes::plan(&l, 0);
        let h1 = Routes::plan(&l, 1);
        let internal = (r(3), r(2));
        assert!(h1
            .edges_out
            .iter()
            .any(|(e, to)| *e == internal && to == &[0]));
        assert!(h1.edges_in.contains(&internal));
        assert!(h0.edges_in.contains(&internal));
        assert!(h0.edges_out.iter().any(|(e, _)| *e == internal));
        // Host 0's own edges never come back to it.
        assert!(!h0.edges_in.contains(&(r(0), r(1))));
        assert_eq!(h0.attacks_out, vec![(r(2), 1), (r(3), 1)]);
        assert_eq!(h1.attacks_in, vec![r(2), r(3)]);
    }

    #[test]
    fn relayed_messages_round_trip_and_garbage_is_refused() {
        let t = wire::sign(
            Tick::new(7, TickCommand::Step),
            &common::security::auth::RunKey::from_seed(1)
                .control_key(common::security::auth::Signer::Coordinator),
        );
        let mut q = Latencies::default();
        for us in [5000, 1000, 3000, 2000, 4000] {
            q.push(us);
        }
        // Nearest rank: the median of 1..5 ms is 3 ms, the 99th percentile 5 ms.
        assert_eq!(
            (q.quantile_ms(0.5), q.quantile_ms(0.99)),
            (Some(3.0), Some(5.0))
        );
        assert_eq!(Latencies::default().quantile_ms(0.5), None);
        for m in [
            Relayed::Tick(t),
            Relayed::Report(vec![1, 2, 3]),
            Relayed::seen(&ControlKey::from_bytes([1; 32]), 1, 2, u64::MAX),
        ] {
            assert_eq!(Relayed::decode(&m.encode()), Some(m));
        }
        let bytes = Relayed::Tick(t).encode();
        assert_eq!(Relayed::decode(&bytes[..bytes.len() - 1]), None);
        let mut longer = bytes.clone();
        longer.push(0);
        assert_eq!(Relayed::decode(&longer), None);
        assert_eq!(Relayed::decode(&[200, 1, 2]), None);
        assert_eq!(Relayed::decode(&[]), None);
    }

    /// Three hosts: host 2 holds tick u until host 1 has seen tick u too; reports and stops
    /// wait behind held steps; ticks leave in order.
    #[test]
    fn the_gate_holds_a_tick_until_the_other_robot_hosts_have_seen_the_last() {
        let l = paper(vec![vec![1], vec![2, 3], vec![4]], false, false);
        assert_eq!(l.gate_hosts(2), vec![1]);
        assert_eq!(l.gate_hosts(1), vec![2]);
        let mut g = TickGate::new(&l.gate_hosts(2));
        let step = |u| Tick::new(u, TickCommand::Step);
        g.push(step(0));
        assert_eq!(g.release(), vec![step(0)]);
        g.push(step(1));
        g.push(Tick::new(1, TickCommand::Report));
        assert!(g.release().is_empty());
        assert_eq!(g.held(), 2);
        g.seen(3, 1); // not a gating host: ignored
        assert!(g.release().is_empty());
        g.seen(1, 0);
        assert!(g.release().is_empty());
        g.seen(1, 1);
        assert_eq!(
            g.release(),
            vec![step(1), Tick::new(1, TickCommand::Report)]
        );
        // No gating host: everything passes.
        let mut g = TickGate::new(&[]);
        g.push(step(5));
        assert_eq!(g.release(), vec![step(5)]);
    }

    #[test]
    fn a_bridge_s_own_messages_verify_only_as_sent() {
        let key = ControlKey::from_bytes([5; 32]);
        let seen = Relayed::seen(&key, 1, 2, 40);
        assert!(seen.authentic(&key, 1, 2));
        // Another key, another pair of hosts, the other direction, another step: refused.
        assert!(!seen.authentic(&ControlKey::from_bytes([6; 32]), 1, 2));
        assert!(!seen.authentic(&key, 2, 1));
        assert!(!seen.authentic(&key, 1, 3));
        let Relayed::Seen { tag, .. } = seen else {
            unreachable!()
        };
        assert!(!Relayed::Seen { step: 41, tag }.authentic(&key, 1, 2));
        let gone = Relayed::gone(&key, 1, 0, 2);
        assert!(gone.authentic(&key, 1, 0));
        assert!(!gone.authentic(&key, 2, 0));
        let Relayed::Gone { tag, .. } = gone else {
            unreachable!()
        };
        assert!(!Relayed::Gone { robot: 3, tag }.authentic(&key, 1, 0));
        // The kinds do not stand for each other.
        assert!(!Relayed::Gone {
            robot: 40,
            tag: match Relayed::seen(&key, 1, 0, 40) {
                Relayed::Seen { tag, .. } => tag,
                _ => unreachable!(),
            }
        }
        .authentic(&key, 1, 0));
        // Messages that carry their senders' own tags are not a bridge's to judge.
        assert!(Relayed::Report(vec![1]).authentic(&key, 1, 0));
    }
}
