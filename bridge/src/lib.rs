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

/// One host's bridge of a run over several hosts: where it listens and whom it reaches, then
/// where its part of the run comes from (`relay`: the flags; `await-job`: host 0).
#[derive(Debug, Clone, PartialEq, Parser)]
#[command(version, about, after_help = common::io::exit::HELP)]
pub struct Args {
    /// The zenoh endpoint this bridge listens on, e.g. `tcp/10.77.0.1:7447`.
    #[arg(long)]
    pub listen: String,
    /// Endpoints of the other hosts' bridges to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Emulated link from this host to each other one, netem's words: `delay 20ms 5ms loss 2%`.
    #[arg(long)]
    pub netem: Option<String>,
    /// Run directory: the bridge writes `bridge-<host>.json` (its counts) there; a waiting
    /// host also the job's scenario and keys.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Where this bridge's part of the run comes from.
    #[command(subcommand)]
    pub source: Source,
}

/// Where a bridge's part of the run comes from.
#[derive(Debug, Clone, PartialEq, clap::Subcommand)]
pub enum Source {
    /// Bridge the part of the run the flags give; host 0 may first offer the other hosts theirs.
    Relay(Given),
    /// Wait for a part from host 0 (`launch host`): write the job's scenario and run key into
    /// `--out`, print the job as one JSON line on standard output, and bridge that run.
    AwaitJob(Waiting),
}

/// `bridge relay`: the part of the run given on the command line, and the offers host 0 makes.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct Given {
    /// The part of the run this host carries.
    #[command(flatten)]
    pub part: Part,
    /// Host 0's offers of their parts to waiting hosts.
    #[command(flatten)]
    pub offers: Offers,
}

/// Host 0's offers to the hosts that wait for a job (none: every host was started with its
/// part).
#[derive(Debug, Clone, PartialEq, Default, clap::Args)]
pub struct Offers {
    /// Offer their parts of the run to these waiting hosts (names, for hosts 1, 2, ... in
    /// order) before the run starts.
    #[arg(long, value_name = "NAME", requires_all = ["hosts_secret", "nonce"])]
    pub offer: Vec<String>,
    /// The secret the hosts share (a 32-byte file): jobs and their answers are sealed with it.
    #[arg(long, value_name = "FILE")]
    pub hosts_secret: Option<PathBuf>,
    /// The run's nonce (64 hex digits): the run key is derived from it and the secret.
    #[arg(long, value_name = "HEX")]
    pub nonce: Option<String>,
}

/// `bridge await-job`: the host's name and the secret its jobs are sealed with.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct Waiting {
    /// This host's name: it answers jobs offered to this name.
    #[arg(value_name = "NAME")]
    pub name: String,
    /// The secret the hosts share (a 32-byte file): jobs and their answers are sealed with it.
    #[arg(long, value_name = "FILE")]
    pub hosts_secret: PathBuf,
}

/// The part of a run one bridge carries: from `bridge relay`'s flags, or from the job host 0
/// offered a waiting host (`bridge await-job`).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct Part {
    /// The run's iceoryx2 prefix (host 0's; host k's services are under `<prefix>h<k>_`).
    #[arg(long)]
    pub prefix: String,
    /// This host's number (0: the coordinator's).
    #[arg(long)]
    pub host: usize,
    /// Scenario file (its `[hosts]` groups say which robots run where).
    #[arg(long)]
    pub scenario: PathBuf,
    /// The bridges' key (32 bytes, derived from the run key: `Signer::Bridges`): signs and
    /// verifies the bridges' own messages.
    #[arg(long)]
    pub key_file: PathBuf,
    /// The run has an attacker (on host 0).
    #[arg(long)]
    pub attacker: bool,
    /// The run has a recorder (on host 0).
    #[arg(long)]
    pub recorder: bool,
    /// How long to wait for the other bridges (s).
    #[arg(long, default_value_t = 30.0, value_parser = common::limits::parse_seconds_f64)]
    pub join_timeout_s: f64,
    /// Seed of the emulated link's randomness.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

impl Args {
    /// Its command line: what [`Args::parse_from`] reads back into the same value.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = wire::ArgList::new().value("--listen", &self.listen);
        for e in &self.connect {
            a = a.value("--connect", e);
        }
        a = a
            .option("--netem", self.netem.as_ref())
            .path_option("--out", self.out.as_deref());
        match &self.source {
            Source::Relay(Given { part, offers }) => {
                a = a
                    .word("relay")
                    .value("--prefix", &part.prefix)
                    .value("--host", part.host)
                    .path("--scenario", &part.scenario)
                    .path("--key-file", &part.key_file)
                    .switch("--attacker", part.attacker)
                    .switch("--recorder", part.recorder)
                    .value("--join-timeout-s", part.join_timeout_s)
                    .value("--seed", part.seed);
                for name in &offers.offer {
                    a = a.value("--offer", name);
                }
                a.path_option("--hosts-secret", offers.hosts_secret.as_deref())
                    .option("--nonce", offers.nonce.as_ref())
                    .into_vec()
            }
            Source::AwaitJob(w) => a
                .word("await-job")
                .word(&w.name)
                .path("--hosts-secret", &w.hosts_secret)
                .into_vec(),
        }
    }
}

/// Runs the bridge until the run stops, a signal arrives, or host 0's bridge goes.
pub fn run(args: Args) -> Result<ExitCode> {
    let stop = wire::stop_on_signals()?;
    let session = open_session(&args.listen, &args.connect)?;
    // The waiting host's job is kept to the end: it answers host 0's retries of the job taken.
    let (part, offers, _job) = match &args.source {
        Source::Relay(r) => (r.part.clone(), r.offers.clone(), None),
        Source::AwaitJob(w) => match waiting::await_job(&session, w, args.out.as_deref(), &stop)? {
            Some((part, job)) => (part, Offers::default(), Some(job)),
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
    if !waiting::offer_jobs(&session, &offers, &args.connect, &part, hosts, &stop)? {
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
    let uplink = Arc::new(Uplink::new(&mut zenoh, host, hosts, spec, part.seed, key));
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
            listen: "tcp/0.0.0.0:7447".into(),
            connect: vec!["tcp/10.0.0.2:7447".into(), "tcp/10.0.0.3:7447".into()],
            netem: Some("delay 20ms 5ms loss 2%".into()),
            out: Some("runs/a b".into()),
            source: Source::Relay(Given {
                part: Part {
                    prefix: "sc_run_7".into(),
                    host: 0,
                    scenario: "runs/a b/scenario.toml".into(),
                    key_file: "runs/a b/keys/bridges.key".into(),
                    attacker: true,
                    recorder: true,
                    join_timeout_s: 12.5,
                    seed: 9,
                },
                offers: Offers {
                    offer: vec!["b".into(), "c".into()],
                    hosts_secret: Some("hosts.key".into()),
                    nonce: Some("ab".repeat(32)),
                },
            }),
        };
        assert_eq!(back(&hub), hub);
        let waiting = Args {
            listen: "tcp/0.0.0.0:7447".into(),
            connect: vec!["tcp/10.0.0.1:7447".into()],
            netem: None,
            out: Some("runs/host-b".into()),
            source: Source::AwaitJob(Waiting {
                name: "b".into(),
                hosts_secret: "hosts.key".into(),
            }),
        };
        assert_eq!(back(&waiting), waiting);
    }

    #[test]
    fn an_offer_needs_the_secret_and_the_nonce() {
        let cmd = [
            "bridge",
            "--listen",
            "tcp/0.0.0.0:7447",
            "relay",
            "--prefix",
            "p",
            "--host",
            "0",
        ];
        let rest = ["--scenario", "s.toml", "--key-file", "k", "--offer", "b"];
        let refused = Args::try_parse_from(cmd.iter().chain(&rest)).unwrap_err();
        assert_eq!(
            refused.kind(),
            clap::error::ErrorKind::MissingRequiredArgument
        );
    }
}
