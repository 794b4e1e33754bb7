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
//!
//! | module | holds |
//! |---|---|
//! | this file | the command line and the run: join, start both threads, stop, write the counts |
//! | `session` | the zenoh session: keys, a publisher per other host, the bridges' liveliness |
//! | `uplink` | the streams to the other hosts through their emulated links, and the shaper |
//! | `inbound` | what arrives from other hosts, published on this host's services |
//! | `outbound` | this host's services read and sent where they are needed |
//! | `shared` | what both threads share, and what a bridge counts |
//! | `route`, `job`, `waiting` | which services cross, the sealed job of a real host, awaiting it |

mod inbound;
pub mod job;
mod outbound;
pub mod route;
mod session;
mod shared;
mod uplink;
mod waiting;

use anyhow::{anyhow, bail, Context, Result};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::sync::Arc;

use crate::inbound::{InboundPorts, Relay};
use crate::outbound::{spawn_outbound, Place};
use crate::session::{open_session, Zenoh};
use crate::uplink::Uplink;
use common::io::exit::BadInput;
use common::io::scenario::Scenario;
use common::sim::link::LinkSpec;
pub use outbound::FORGE_TEST_ENV;
use route::{Latencies, Layout, Routes, TickGate};
pub use shared::Counts;
use shared::Flags;
use wire::Limits;

/// One host's bridge of a run over several hosts.
#[derive(Debug, Clone, PartialEq, Parser)]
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

impl Args {
    /// A bridge listening on `listen`, with the defaults for everything else.
    pub fn listening(listen: String) -> Self {
        Self {
            prefix: None,
            host: None,
            scenario: None,
            listen,
            connect: Vec::new(),
            attacker: false,
            recorder: false,
            netem: None,
            seed: 1,
            join_timeout_s: 30.0,
            out: None,
            key_file: None,
            await_job: None,
            hosts_secret: None,
            offer: Vec::new(),
            nonce: None,
        }
    }

    /// Its command line: what [`Args::parse_from`] reads back into the same value.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = wire::ArgList::new()
            .option("--prefix", self.prefix.as_ref())
            .option("--host", self.host)
            .path_option("--scenario", self.scenario.as_deref())
            .value("--listen", &self.listen);
        for e in &self.connect {
            a = a.value("--connect", e);
        }
        a = a
            .switch("--attacker", self.attacker)
            .switch("--recorder", self.recorder)
            .option("--netem", self.netem.as_ref())
            .value("--seed", self.seed)
            .value("--join-timeout-s", self.join_timeout_s)
            .path_option("--out", self.out.as_deref())
            .path_option("--key-file", self.key_file.as_deref())
            .option("--await-job", self.await_job.as_ref())
            .path_option("--hosts-secret", self.hosts_secret.as_deref());
        for name in &self.offer {
            a = a.value("--offer", name);
        }
        a.option("--nonce", self.nonce.as_ref()).into_vec()
    }
}

/// The part of a run one bridge carries: from its flags, or from the job host 0 offered a
/// waiting host (`--await-job`).
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// The run's iceoryx2 prefix (host 0's).
    pub prefix: String,
    /// This host's number.
    pub host: usize,
    /// The scenario file.
    pub scenario: PathBuf,
    /// The bridges' key file.
    pub key_file: PathBuf,
    /// The run has an attacker (on host 0).
    pub attacker: bool,
    /// The run has a recorder (on host 0).
    pub recorder: bool,
    /// How long to wait for the other bridges (s).
    pub join_timeout_s: f64,
    /// Seed of the emulated link's randomness.
    pub seed: u64,
}

impl Part {
    /// From the flags of a bridge that does not wait for a job.
    fn of_flags(args: &Args) -> Result<Self> {
        let (Some(prefix), Some(host), Some(scenario), Some(key_file)) = (
            args.prefix.clone(),
            args.host,
            args.scenario.clone(),
            args.key_file.clone(),
        ) else {
            bail!(BadInput(
                "--prefix, --host, --scenario and --key-file are needed".into()
            ));
        };
        Ok(Self {
            prefix,
            host,
            scenario,
            key_file,
            attacker: args.attacker,
            recorder: args.recorder,
            join_timeout_s: args.join_timeout_s,
            seed: args.seed,
        })
    }
}

/// Runs the bridge until the run stops, a signal arrives, or host 0's bridge goes.
pub fn run(args: Args) -> Result<ExitCode> {
    let stop = wire::stop_on_signals()?;
    let session = open_session(&args.listen, &args.connect)?;
    // The waiting host's job is kept to the end: it answers host 0's retries of the job taken.
    let (part, _job) = match &args.await_job {
        None => (Part::of_flags(&args)?, None),
        Some(name) => match waiting::await_job(&session, name, &args, &stop)? {
            Some((part, job)) => (part, Some(job)),
            None => return Ok(ExitCode::from(common::io::exit::INTERRUPTED)),
        },
    };
    let Part {
        prefix,
        host,
        scenario,
        ..
    } = part.clone();
    let key = bridges_key(&part.key_file)?;
    let s = Scenario::load(&scenario, &[])?;
    let hosts = s.hosts.hosts();
    if host >= hosts {
        bail!(BadInput(format!(
            "--host {host} is not a host of this scenario (0..{hosts})"
        )));
    }
    if !waiting::offer_jobs(&session, &args, &part, hosts, &stop)? {
        return Ok(ExitCode::from(common::io::exit::INTERRUPTED));
    }
    let spec = match &args.netem {
        Some(t) => LinkSpec::parse(t).map_err(|e| BadInput(e.to_string()))?,
        None => LinkSpec::default(),
    };
    let layout = Layout::of(&s, part.attacker, part.recorder)?;
    let routes = Routes::plan(&layout, host);
    let limits = Limits {
        robots: s.robots(),
        delay: s.delay.samples,
    };

    let (tx, rx) = mpsc::channel();
    let mut zenoh = Zenoh::declare(session, &prefix, host, hosts, tx)?;
    let mut early = Vec::new();
    if !zenoh.await_peers(&rx, &mut early, part.join_timeout_s, &stop)? {
        return Ok(ExitCode::from(common::io::exit::INTERRUPTED));
    }
    let uplink = Arc::new(Uplink::new(&mut zenoh, (host, hosts), spec, part.seed, key));
    let prefix = wire::host_prefix(&prefix, host);
    let inbound = InboundPorts::open(&prefix, &limits, &routes, host)?;
    let flags = Arc::new(Flags::default());
    let place = Place {
        prefix: prefix.clone(),
        limits,
        routes: routes.clone(),
        layout: layout.clone(),
        host,
    };
    let Some(outbound) = spawn_outbound(place, inbound.ids(), &uplink, &flags)? else {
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

/// The bridges' key, from its file.
fn bridges_key(path: &std::path::Path) -> Result<common::security::auth::ControlKey> {
    let bytes = common::io::keys::read(path)?;
    Ok(common::security::auth::ControlKey::from_bytes(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn args_round_trip_through_the_command_line() {
        let back = |a: &Args| Args::parse_from(std::iter::once("bridge".into()).chain(a.to_args()));
        let hub = Args {
            prefix: Some("sc_run_7".into()),
            host: Some(0),
            scenario: Some("runs/a b/scenario.toml".into()),
            connect: vec!["tcp/10.0.0.2:7447".into(), "tcp/10.0.0.3:7447".into()],
            attacker: true,
            recorder: true,
            netem: Some("delay 20ms 5ms loss 2%".into()),
            seed: 9,
            join_timeout_s: 12.5,
            out: Some("runs/a b".into()),
            key_file: Some("runs/a b/keys/bridges.key".into()),
            hosts_secret: Some("hosts.key".into()),
            offer: vec!["b".into(), "c".into()],
            nonce: Some("ab".repeat(32)),
            ..Args::listening("tcp/0.0.0.0:7447".into())
        };
        assert_eq!(back(&hub), hub);
        let waiting = Args {
            await_job: Some("b".into()),
            hosts_secret: Some("hosts.key".into()),
            out: Some("runs/host-b".into()),
            connect: vec!["tcp/10.0.0.1:7447".into()],
            ..Args::listening("tcp/0.0.0.0:7447".into())
        };
        assert_eq!(back(&waiting), waiting);
    }
}
