//! One host's bridge: relays, over zenoh, exactly the services that cross between this host
//! and the others ([`route`]), each message as its sender published it (tags included), so
//! a bridge can neither forge nor silently alter what it carries: the receivers check the
//! tags as they would on one host.
//!
//! Two threads, each with its own iceoryx2 node: the outbound one reads this host's services
//! and sends on one ordered zenoh stream per destination host (`sc/<prefix>/<from>/<to>`,
//! reliable, blocking when congested: nothing is dropped); the inbound one publishes here
//! what arrives. Bridges join by zenoh liveliness tokens (`sc/<prefix>/bridge/<k>`): none
//! relays before all are up, and a bridge that goes is noticed by the others.

pub mod job;
pub mod route;
mod waiting;

use anyhow::{anyhow, bail, Context, Result};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::io::exit::BadInput;
use common::io::scenario::Scenario;
use common::sim::link::{Fate, Link, LinkSpec};
use common::RobotId;
use route::{EdgeTraffic, Latencies, Layout, Relayed, Routes, TickGate};
use wire::{Limits, TickCommand};
use zenoh::Wait;

/// One host's bridge of a run over several hosts.
#[derive(Debug, Parser)]
#[command(version, about, after_help = common::io::exit::HELP)]
pub struct Args {
    /// The run's iceoryx2 prefix (host 0's; host k's services are under `<prefix>h<k>_`).
    #[arg(long, required_unless_present = "await_job")]
    pub prefix: Option<String>,
    /// This host's number (0: the coordinator's).
    #[arg(long, required_unless_present = "await_job")]
    pub host: Option<usize>,
    /// Scenario file (its `[hosts]` groups say which robots run where).
    #[arg(long, required_unless_present = "await_job")]
    pub scenario: Option<PathBuf>,
    /// The zenoh endpoint this bridge listens on, e.g. `tcp/10.77.0.1:7447`.
    #[arg(long)]
    pub listen: String,
    /// Endpoints of the other hosts' bridges to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// The run has an attacker (on host 0).
    #[arg(long)]
    pub attacker: bool,
    /// The run has a recorder (on host 0).
    #[arg(long)]
    pub recorder: bool,
    /// Emulated link from this host to each other one, netem's words: `delay 20ms 5ms loss 2%`.
    #[arg(long)]
    pub netem: Option<String>,
    /// Seed of the emulated link's randomness.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// How long to wait for the other bridges.
    #[arg(long, default_value_t = 30.0, value_parser = common::limits::parse_seconds_f64)]
    pub join_timeout_s: f64,
    /// Run directory: the bridge writes `bridge-<host>.json` (its counts) there.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The bridges' key (32 bytes, derived from the run key: `Signer::Bridges`): signs and
    /// verifies the bridges' own messages. With `--await-job`, the job's (written to `--out`).
    #[arg(long, required_unless_present = "await_job")]
    pub key_file: Option<PathBuf>,
    /// Wait for a job from host 0 (`launch host`) under this host name: the bridge writes the
    /// job's scenario and run key into `--out`, prints the job as one JSON line on its
    /// standard output, and bridges that run.
    #[arg(long, value_name = "NAME", conflicts_with_all = ["prefix", "host", "scenario", "offer"], requires_all = ["hosts_secret", "out"])]
    pub await_job: Option<String>,
    /// The secret the hosts share (a 32-byte file): jobs and their answers are sealed with it.
    #[arg(long, value_name = "FILE")]
    pub hosts_secret: Option<PathBuf>,
    /// Host 0: offer their parts of the run to these waiting hosts (names, for hosts 1, 2, ...
    /// in order) before the run starts.
    #[arg(long, value_name = "NAME", requires_all = ["hosts_secret", "nonce"])]
    pub offer: Vec<String>,
    /// The run's nonce (64 hex digits): the run key is derived from it and the secret.
    #[arg(long, value_name = "HEX")]
    pub nonce: Option<String>,
}

/// Test hook: with this variable set in its environment, a bridge behaves as a compromised
/// one, sending ahead of every edge sample it relays an altered copy (state + 1, tag kept),
/// which the receivers must refuse, and (a host other than 0) once a gone notice for one of
/// its robots under no key, which host 0 must refuse (the tests of end-to-end authentication).
pub const FORGE_TEST_ENV: &str = "SC_TEST_FORGING_BRIDGE";

/// What a bridge counted.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct Counts {
    /// Messages sent to other hosts, by kind (`forged`: the altered copies of
    /// [`FORGE_TEST_ENV`]).
    pub sent: Sent,
    /// Messages published here from other hosts, by kind.
    pub delivered: std::collections::BTreeMap<&'static str, u64>,
    /// Arrivals that were not one message (refused).
    pub malformed: u64,
    /// Arrivals on a channel this host does not take from that host (refused).
    pub unrouted: u64,
    /// Bridges' own messages (seen, gone) whose tag did not verify (refused).
    pub forged: u64,
    /// Transmissions the emulated links lost (sent again, or dropped if best-effort).
    pub lost: u64,
    /// Most lockstep ticks held at once by the gate.
    pub held_max: usize,
    /// Each edge that crosses to or from this host.
    pub edges: Vec<EdgeTraffic>,
}

/// What the two threads share.
#[derive(Debug)]
struct Flags {
    /// The inbound side is done: the outbound one stops.
    done: AtomicBool,
    /// The stop tick has gone through (either side saw it).
    stopped: AtomicBool,
    /// The run is in lockstep (the header says; until it has come, assumed): edge samples
    /// are then reliable, and best-effort in real time (a lost one is missing).
    lockstep: AtomicBool,
}

impl Default for Flags {
    /// Running, not stopped, in lockstep until the header says otherwise.
    fn default() -> Self {
        Self {
            done: AtomicBool::new(false),
            stopped: AtomicBool::new(false),
            lockstep: AtomicBool::new(true),
        }
    }
}

/// What the inbound thread hears: a message from a host, or a bridge coming or going.
enum Inbound {
    Message { from: usize, bytes: Vec<u8> },
    Peer { host: usize, alive: bool },
}

/// Runs the bridge until the run stops, a signal arrives, or host 0's bridge goes.
pub fn run(mut args: Args) -> Result<ExitCode> {
    let stop = wire::stop_on_signals()?;
    let session = open_session(&args.listen, &args.connect)?;
    // Kept to the end: it answers host 0's retries of the job accepted.
    let Some(_waiting) = take_job(&mut args, &session, &stop)? else {
        return Ok(ExitCode::from(common::io::exit::INTERRUPTED));
    };
    let (Some(prefix), Some(host), Some(scenario)) =
        (args.prefix.clone(), args.host, args.scenario.clone())
    else {
        bail!(BadInput(
            "--prefix, --host and --scenario are needed".into()
        ));
    };
    let key = bridges_key(&args)?;
    let s = Scenario::load(&scenario, &[])?;
    let hosts = s.hosts.hosts();
    if host >= hosts {
        bail!(BadInput(format!(
            "--host {host} is not a host of this scenario (0..{hosts})"
        )));
    }
    if !waiting::offer_jobs(&session, &args, (&prefix, &scenario, host, hosts), &stop)? {
        return Ok(ExitCode::from(common::io::exit::INTERRUPTED));
    }
    let spec = match &args.netem {
        Some(t) => LinkSpec::parse(t).map_err(|e| BadInput(e.to_string()))?,
        None => LinkSpec::default(),
    };
    let layout = Layout::of(&s, args.attacker, args.recorder)?;
    let routes = Routes::plan(&layout, host);
    let limits = Limits {
        robots: s.robots(),
        delay: s.delay.samples,
    };

    let (tx, rx) = mpsc::channel();
    let mut zenoh = Zenoh::declare(session, &prefix, host, hosts, tx)?;
    let mut early = Vec::new();
    if !zenoh.await_peers(&rx, &mut early, args.join_timeout_s, &stop)? {
        return Ok(ExitCode::from(common::io::exit::INTERRUPTED));
    }
    let uplink = Arc::new(Uplink::new(&mut zenoh, (host, hosts), spec, args.seed, key));
    let prefix = wire::host_prefix(&prefix, host);
    let inbound = InboundPorts::open(&prefix, &limits, &routes, host)?;
    let flags = Arc::new(Flags::default());
    let at = (&layout, host);
    let Some(outbound) = spawn_outbound(&prefix, limits, &routes, at, &inbound, &uplink, &flags)?
    else {
        return Ok(ExitCode::FAILURE);
    };
    let mut relay = Relay {
        host,
        layout: &layout,
        ports: inbound,
        gate: TickGate::new(&layout.gate_hosts(host)),
        uplink: &uplink,
        counts: Counts::default(),
        flags: &flags,
        latencies: vec![Latencies::default(); routes.edges_in.len()],
        seen_by: layout.gate_hosts(host),
    };
    for (from, bytes) in early {
        relay.deliver(from, &bytes)?;
    }
    let code = relay.serve(&rx, &stop);
    flags.done.store(true, Ordering::Relaxed);
    let sent = outbound
        .join()
        .map_err(|_| anyhow!("the outbound thread panicked"))??;
    let counts = relay.finish(sent);
    tracing::debug!("host {host}: {counts:?}");
    if let Some(dir) = &args.out {
        write_counts(&dir.join(format!("bridge-{host}.json")), &counts)?;
    }
    code
}

/// Writes a bridge's counts (`bridge-<k>.json`).
fn write_counts(path: &std::path::Path, counts: &Counts) -> Result<()> {
    let json = serde_json::to_vec_pretty(counts).expect("counts serialise");
    std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))
}

/// The bridges' key, from `--key-file`.
fn bridges_key(args: &Args) -> Result<common::security::auth::ControlKey> {
    let path = args
        .key_file
        .as_deref()
        .ok_or_else(|| BadInput("--key-file is needed".into()))?;
    let bytes = common::io::keys::read(path)?;
    Ok(common::security::auth::ControlKey::from_bytes(bytes))
}

/// With `--await-job`, waits for a job and fills `args` from it: `Some(Some(_))` (the job's
/// queryable, to keep) once taken, `None` if a signal came first; without, `Some(None)`.
fn take_job(
    args: &mut Args,
    session: &zenoh::Session,
    stop: &AtomicBool,
) -> Result<Option<Option<waiting::Accepted>>> {
    let Some(name) = args.await_job.clone() else {
        return Ok(Some(None));
    };
    let Some((job, w)) = waiting::await_job(session, &name, args, stop)? else {
        return Ok(None);
    };
    args.prefix = Some(job.prefix);
    args.host = Some(job.host as usize);
    args.scenario = Some(w.scenario.clone());
    args.key_file = Some(w.bridges_key.clone());
    args.attacker = job.attacker;
    args.recorder = job.recorder;
    args.join_timeout_s = job.join_timeout_s;
    args.seed = job.seed;
    Ok(Some(Some(w)))
}

/// The outbound thread of host `host` of `hosts`, started once its ports are open (a hello sent as soon as the header
/// is here must find its subscribers); `None` if they could not be opened (the error is the
/// thread's, returned).
fn spawn_outbound(
    prefix: &str,
    limits: Limits,
    routes: &Routes,
    (layout, host): (&Layout, usize),
    inbound: &InboundPorts,
    uplink: &Arc<Uplink>,
    flags: &Arc<Flags>,
) -> Result<Option<std::thread::JoinHandle<Result<Sent>>>> {
    let (prefix, routes, uplink) = (prefix.to_string(), routes.clone(), uplink.clone());
    let layout = layout.clone();
    let (skip, flags) = (inbound.ids(), flags.clone());
    let (ready, opened) = mpsc::channel();
    let thread = std::thread::spawn(move || {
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

/// The zenoh side: the session, one publisher per other host, and the liveliness of the
/// bridges.
struct Zenoh {
    _session: zenoh::Session,
    publishers: Vec<(usize, zenoh::pubsub::Publisher<'static>)>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
    _peers: zenoh::pubsub::Subscriber<()>,
    hosts: usize,
}

fn zerr(what: &'static str) -> impl FnOnce(zenoh::Error) -> anyhow::Error {
    move |e| anyhow!("{what}: {e}")
}

/// Opens the zenoh session: peer mode, no multicast scouting (only the endpoints given).
fn open_session(listen: &str, connect: &[String]) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("listen/endpoints", json(&[listen.to_string()])),
        ("connect/endpoints", json(connect)),
        ("scouting/multicast/enabled", "false".into()),
    ] {
        c.insert_json5(key, &value)
            .map_err(|e| BadInput(format!("zenoh configuration {key} = {value}: {e}")))?;
    }
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow!("opening zenoh (listening on {listen}): {e}"))
}

impl Zenoh {
    /// Declares on `session`, in this order, the subscriber to this host's streams, the
    /// publishers and the liveliness token: a peer that sees the token can send at once.
    fn declare(
        session: zenoh::Session,
        prefix: &str,
        me: usize,
        hosts: usize,
        tx: mpsc::Sender<Inbound>,
    ) -> Result<Self> {
        let run = zenoh_run_key(prefix);
        let data = tx.clone();
        let subscriber = session
            .declare_subscriber(format!("{run}/*/{me}"))
            .callback(move |sample| {
                let from = source_host(sample.key_expr().as_str());
                let bytes = sample.payload().to_bytes().into_owned();
                if let Some(from) = from {
                    let _ = data.send(Inbound::Message { from, bytes });
                }
            })
            .wait()
            .map_err(zerr("declaring the subscriber"))?;
        let mut publishers = Vec::new();
        for k in (0..hosts).filter(|&k| k != me) {
            let p = session
                .declare_publisher(format!("{run}/{me}/{k}"))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .express(true)
                .wait()
                .map_err(zerr("declaring a publisher"))?;
            publishers.push((k, p));
        }
        let peers = session
            .liveliness()
            .declare_subscriber(format!("{run}/bridge/*"))
            .history(true)
            .callback(move |sample| {
                let alive = sample.kind() == zenoh::sample::SampleKind::Put;
                if let Some(host) = last_number(sample.key_expr().as_str()) {
                    let _ = tx.send(Inbound::Peer { host, alive });
                }
            })
            .wait()
            .map_err(zerr("watching the other bridges"))?;
        let token = session
            .liveliness()
            .declare_token(format!("{run}/bridge/{me}"))
            .wait()
            .map_err(zerr("declaring this bridge"))?;
        Ok(Self {
            _session: session,
            publishers,
            _subscriber: subscriber,
            _token: token,
            _peers: peers,
            hosts,
        })
    }

    /// Waits until every host's bridge is up; what arrives meanwhile goes to `early`.
    /// `Ok(false)` if a signal came first.
    fn await_peers(
        &self,
        rx: &mpsc::Receiver<Inbound>,
        early: &mut Vec<(usize, Vec<u8>)>,
        timeout_s: f64,
        stop: &AtomicBool,
    ) -> Result<bool> {
        let t0 = Instant::now();
        let mut up = vec![false; self.hosts];
        while !up.iter().all(|u| *u) {
            if stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            if t0.elapsed().as_secs_f64() > timeout_s {
                let missing: Vec<String> = (0..self.hosts)
                    .filter(|&k| !up[k])
                    .map(|k| k.to_string())
                    .collect();
                bail!(
                    "the bridges of hosts {} did not join within {timeout_s} s",
                    missing.join(", ")
                );
            }
            match rx.recv_timeout(Duration::from_millis(50)) {
                Ok(Inbound::Peer { host, alive }) if host < self.hosts => up[host] = alive,
                Ok(Inbound::Message { from, bytes }) => early.push((from, bytes)),
                _ => {}
            }
        }
        Ok(true)
    }
}

/// The zenoh key of a run (its iceoryx2 prefix without the trailing `_`).
fn zenoh_run_key(prefix: &str) -> String {
    format!("sc/{}", prefix.trim_end_matches('_'))
}

/// `<from>` of `.../<from>/<to>`.
fn source_host(key: &str) -> Option<usize> {
    let mut parts = key.rsplit('/');
    parts.next()?;
    parts.next()?.parse().ok()
}

/// The number that ends `.../<k>`.
fn last_number(key: &str) -> Option<usize> {
    key.rsplit('/').next()?.parse().ok()
}

/// The streams to the other hosts, each through its emulated link: one lock, so that what the
/// two threads send keeps the order in which they sent it. A message delayed by its link is
/// handed to a shaper thread that puts it at its release time.
struct Uplink {
    inner: Mutex<UplinkState>,
    /// The bridges' key: their own messages are signed and checked with it.
    key: common::security::auth::ControlKey,
}

struct UplinkState {
    epoch: Instant,
    links: Vec<(usize, Link)>,
    publishers: Publishers,
    /// Edge samples sent and lost, per edge (forged copies of the test hook included).
    edges: Vec<EdgeTraffic>,
    shaper: Option<mpsc::Sender<(usize, Instant, Vec<u8>)>>,
}

impl Uplink {
    fn new(
        z: &mut Zenoh,
        (me, hosts): (usize, usize),
        spec: LinkSpec,
        seed: u64,
        key: common::security::auth::ControlKey,
    ) -> Self {
        let links = (0..hosts)
            .filter(|&k| k != me)
            .map(|k| (k, Link::new(spec, seed ^ ((me as u64) << 32) ^ k as u64)))
            .collect();
        let publishers = Arc::new(std::mem::take(&mut z.publishers));
        let shaper = (!spec.is_ideal()).then(|| {
            let (tx, rx) = mpsc::channel();
            let ps = publishers.clone();
            std::thread::spawn(move || shape(rx, ps));
            tx
        });
        Self {
            inner: Mutex::new(UplinkState {
                epoch: Instant::now(),
                links,
                publishers,
                shaper,
                edges: Vec::new(),
            }),
            key,
        }
    }

    /// The edges' traffic as sent (sent and lost per edge).
    fn edges(&self) -> Vec<EdgeTraffic> {
        self.inner
            .lock()
            .map_or_else(|_| Vec::new(), |st| st.edges.clone())
    }

    /// Sends `m` to host `to`; `reliable` messages are never dropped by the link.
    fn send(&self, to: usize, m: &Relayed, reliable: bool) -> Result<()> {
        let bytes = m.encode();
        let mut st = self.inner.lock().map_err(|_| anyhow!("uplink poisoned"))?;
        let now = st.epoch.elapsed();
        let fate = match st.links.iter_mut().find(|(k, _)| *k == to) {
            Some((_, link)) => link.send(now, reliable),
            None => bail!("no link to host {to}"),
        };
        if let Relayed::Edge { from, to: l, .. } = m {
            let (from, l) = (*from as usize + 1, *l as usize + 1);
            let i = match st
                .edges
                .iter()
                .position(|e| (e.from, e.to, e.host) == (from, l, to))
            {
                Some(i) => i,
                None => {
                    st.edges.push(EdgeTraffic {
                        from,
                        to: l,
                        host: to,
                        ..Default::default()
                    });
                    st.edges.len() - 1
                }
            };
            st.edges[i].sent += 1;
            st.edges[i].lost += u64::from(fate == Fate::Lost);
        }
        match (fate, &st.shaper) {
            (Fate::Lost, _) => Ok(()),
            (Fate::After(d), Some(shaper)) => shaper
                .send((to, Instant::now() + d, bytes))
                .map_err(|_| anyhow!("the shaper thread is gone")),
            (Fate::After(_), None) => put(&st.publishers, to, bytes),
        }
    }

    fn lost(&self) -> u64 {
        self.inner
            .lock()
            .map_or(0, |st| st.links.iter().map(|(_, l)| l.lost).sum())
    }
}

/// The zenoh publisher to each other host.
type Publishers = Arc<Vec<(usize, zenoh::pubsub::Publisher<'static>)>>;

fn put(publishers: &Publishers, to: usize, b: Vec<u8>) -> Result<()> {
    let (_, p) = publishers
        .iter()
        .find(|(k, _)| *k == to)
        .ok_or_else(|| anyhow!("no publisher to host {to}"))?;
    p.put(b).wait().map_err(zerr("sending"))
}

/// The shaper thread: puts each message at its release time, in order per destination (the
/// links release in order).
fn shape(rx: mpsc::Receiver<(usize, Instant, Vec<u8>)>, publishers: Publishers) {
    let mut queue: std::collections::VecDeque<(usize, Instant, Vec<u8>)> = Default::default();
    loop {
        let wait = queue
            .iter()
            .map(|(_, at, _)| at.saturating_duration_since(Instant::now()))
            .min()
            .unwrap_or(Duration::from_millis(100));
        match rx.recv_timeout(wait) {
            Ok(m) => queue.push_back(m),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) if queue.is_empty() => return,
            Err(mpsc::RecvTimeoutError::Disconnected) => {}
        }
        let now = Instant::now();
        // Per destination in order: a message waits for the one before it to the same host.
        let mut blocked: Vec<usize> = Vec::new();
        let mut keep = std::collections::VecDeque::new();
        for (to, at, bytes) in queue.drain(..) {
            if at <= now && !blocked.contains(&to) {
                if put(&publishers, to, bytes).is_err() {
                    tracing::warn!("shaper: sending to host {to} failed");
                }
            } else {
                blocked.push(to);
                keep.push_back((to, at, bytes));
            }
        }
        queue = keep;
    }
}

/// This host's publishers of what other hosts send.
struct InboundPorts {
    _node: wire::IpcNode,
    header: Option<wire::PublisherOf<wire::Header>>,
    tick: Option<(wire::PublisherOf<wire::Tick>, wire::NotifierPort)>,
    hello: Option<(wire::PublisherOf<wire::Hello>, wire::NotifierPort)>,
    telemetry: Option<(wire::PublisherOf<wire::Telemetry>, wire::NotifierPort)>,
    report: Option<wire::ReportPublisher>,
    /// The local tick channel (to see the agents leave).
    tick_channel: Option<wire::PubSub<wire::Tick>>,
    edges: Vec<((RobotId, RobotId), wire::PublisherOf<wire::WireSample>)>,
    attacks: Vec<(RobotId, wire::PublisherOf<wire::AttackCommand>)>,
    /// Host 0: the coordinator's notices of robots of other hosts gone.
    gone: Option<wire::PublisherOf<wire::Gone>>,
}

impl InboundPorts {
    fn open(prefix: &str, l: &Limits, routes: &Routes, host: usize) -> Result<Self> {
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
    fn ids(&self) -> Vec<wire::UniquePublisherId> {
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
struct Relay<'a> {
    host: usize,
    layout: &'a Layout,
    ports: InboundPorts,
    gate: TickGate,
    uplink: &'a Uplink,
    counts: Counts,
    flags: &'a Flags,
    /// Per inbound edge (`ports.edges`' order), the latencies of its arrivals.
    latencies: Vec<Latencies>,
    /// The other robot hosts, told of every tick seen here (those that gate on this one).
    seen_by: Vec<usize>,
}

impl Relay<'_> {
    /// The counts, with each edge's traffic (this side's arrivals, the uplink's sendings) and
    /// what the outbound side sent.
    fn finish(self, sent: Sent) -> Counts {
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
    fn serve(&mut self, rx: &mpsc::Receiver<Inbound>, stop: &AtomicBool) -> Result<ExitCode> {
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
    fn deliver(&mut self, from: usize, bytes: &[u8]) -> Result<()> {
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
    fn tick(&mut self, t: wire::Tick) -> Result<()> {
        if t.command == TickCommand::Step as u8 {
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

    fn release(&mut self) -> Result<()> {
        for t in self.gate.release() {
            self.publish_tick(t)?;
        }
        Ok(())
    }

    fn publish_tick(&self, t: wire::Tick) -> Result<()> {
        if let Some((p, n)) = &self.ports.tick {
            wire::send(p, Some(n), t)?;
        }
        if t.command == TickCommand::Stop as u8 {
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

/// Messages sent, by kind.
type Sent = std::collections::BTreeMap<&'static str, u64>;

trait Count {
    fn count(&mut self, kind: &'static str);
}

impl Count for Sent {
    fn count(&mut self, kind: &'static str) {
        *self.entry(kind).or_default() += 1;
    }
}

/// The robots of a host other than 0, watched by the pids of their hellos (this host's
/// processes, which the coordinator on host 0 cannot see).
#[derive(Debug, Default)]
struct Watch {
    robots: Vec<(u16, u32)>,
    checked: Option<Instant>,
}

impl Watch {
    /// Watches the agent that says `h`, if it is one of `host`'s.
    fn hello(&mut self, h: &wire::Hello, host: usize, host_of: &[usize]) {
        let ours =
            h.role == wire::Role::Agent as u8 && host_of.get(h.robot as usize) == Some(&host);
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
    _node: wire::IpcNode,
    /// Where control messages go: every other host from host 0, host 0 from the others.
    control_to: Vec<usize>,
    routes: Routes,
    /// What wakes the thread: `tick.ev` on host 0, `telemetry.ev` elsewhere (hellos and
    /// reports are rarer: found by the short wait's timeout).
    wake: wire::ListenerPort,
    header: Option<wire::SubscriberOf<wire::Header>>,
    tick: Option<wire::SubscriberOf<wire::Tick>>,
    hello: Option<wire::SubscriberOf<wire::Hello>>,
    telemetry: Option<wire::SubscriberOf<wire::Telemetry>>,
    report: Option<wire::ReportSubscriber>,
    /// One per `routes.edges_out`, in its order.
    edges: Vec<wire::SubscriberOf<wire::WireSample>>,
    attacks: Vec<(RobotId, usize, wire::SubscriberOf<wire::AttackCommand>)>,
    /// This host, and the host of each robot (a host other than 0 watches its robots).
    host: usize,
    host_of: Vec<usize>,
}

impl OutboundPorts {
    fn open(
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
            report = Some(
                wire::report_channel(&node, l)?
                    .subscriber_builder()
                    .create()
                    .map_err(|e| anyhow!("subscriber on report: {e}"))?,
            );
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
    fn serve(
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
                    Relayed::Tick(t) if t.command == TickCommand::Stop as u8 => {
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
    fn control(&self) -> Result<Vec<Relayed>> {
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
