//! Runs over real machines. On each host other than the coordinator's, `launch host --name N
//! --listen tcp/0.0.0.0:7447 --secret hosts.key` waits for its part of a run; on the
//! coordinator's, `launch run SCENARIO --hosts-file hosts.toml` ([`common::io::hosts`]) starts
//! the coordinator, its own robots and host 0's bridge, which offers each host its part (the
//! bridge's `waiting` module). The run key is derived from the shared secret and a fresh nonce
//! on both sides; nothing secret crosses the network.
//!
//! A host runs one run and exits with its outcome. Every process of a host is its `launch
//! host`'s child: it stops them on its way out, so nothing outlives it, and its bridge exits
//! when host 0's goes (a launcher that died, a run that ended).

use anyhow::{bail, Context, Result};
use clap::Args;
use std::io::BufRead as _;
use std::path::{Path, PathBuf};
use std::process::{ExitCode, Stdio};
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::Duration;

use common::io::exit::BadInput;
use common::io::hosts::HostsFile;
use common::io::scenario::{FailurePolicy, Scenario};
use common::security::auth::{hosts_run_key, ControlKey, RunKey};
use common::RobotId;

use crate::supervise::{self, Proc};

/// A run's hosts, from its hosts file, and the run's nonce.
#[derive(Debug)]
pub struct Remote {
    /// The checked file.
    pub file: HostsFile,
    /// The run's nonce (its key's derivation), fresh.
    pub nonce: [u8; 32],
    secret: ControlKey,
}

impl Remote {
    /// Loads `path` for a scenario of `robots` robots, reads its secret, draws a nonce.
    pub fn load(path: &Path, robots: usize) -> Result<Self> {
        let file = HostsFile::load(path, robots).map_err(|e| BadInput(e.to_string()))?;
        let secret = read_secret(&file.secret)?;
        let nonce = *RunKey::random().context("drawing the run's nonce")?.bytes();
        Ok(Self {
            file,
            nonce,
            secret,
        })
    }

    /// The run key every host derives.
    pub fn run_key(&self) -> RunKey {
        hosts_run_key(&self.secret, &self.nonce)
    }

    /// Host 0's bridge: its `part` of the run (counts into `out`), listening where the hosts
    /// file says, with the hosts it connects to and offers their parts.
    pub fn hub(&self, part: bridge::Part, out: &Path) -> bridge::Args {
        let hosts = &self.file.hosts;
        bridge::Args {
            listen: hosts[0].listen.clone().unwrap_or_default(),
            connect: hosts[1..]
                .iter()
                .map(|h| h.connect.clone().unwrap_or_default())
                .collect(),
            netem: None,
            out: Some(out.to_path_buf()),
            source: bridge::Source::Relay(bridge::Given {
                part,
                offers: bridge::Offers {
                    offer: hosts[1..]
                        .iter()
                        .map(|h| h.name.clone().unwrap_or_default())
                        .collect(),
                    hosts_secret: Some(self.file.secret.clone()),
                    nonce: Some(hex::encode(self.nonce)),
                },
            }),
        }
    }
}

/// The hosts' shared secret (a 32-byte file).
fn read_secret(path: &Path) -> Result<ControlKey> {
    use common::io::keys::KeyFileError;
    let bytes = common::io::keys::read(path).map_err(|e| match e {
        // Missing or of the wrong length: say how to make one (not for a device or a directory,
        // which is a wrong path rather than a missing file).
        KeyFileError::Io { .. } | KeyFileError::Length { .. } => BadInput(format!(
            "{e} (the hosts' secret: make one with `head -c 32 /dev/urandom > {}` and copy it \
             to every host)",
            path.display()
        )),
        other => BadInput(format!("{other} (the hosts' secret)")),
    })?;
    Ok(ControlKey::from_bytes(bytes))
}

/// `launch host` arguments.
#[derive(Debug, Args)]
pub struct HostArgs {
    /// This host's name, as the coordinator's hosts file calls it.
    #[arg(long)]
    pub name: String,
    /// Where this host's bridge listens, e.g. `tcp/0.0.0.0:7447`.
    #[arg(long, default_value = "tcp/0.0.0.0:7447")]
    pub listen: String,
    /// Other hosts' bridges to connect to (with three hosts or more, each host but 0 connects
    /// to those before it).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// The secret every host of the run holds (a 32-byte file).
    #[arg(long, value_name = "FILE")]
    pub secret: PathBuf,
    /// Where this host's records go (default: runs/host-<name>-<unix time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The job as the bridge prints it.
#[derive(Debug)]
struct Taken {
    host: usize,
    prefix: String,
    scenario: PathBuf,
    key_file: PathBuf,
}

impl Taken {
    /// From the bridge's JSON line.
    fn parse(line: &str) -> Result<Self> {
        let v: serde_json::Value = serde_json::from_str(line).context("the bridge's job")?;
        let text = |k: &str| {
            v[k].as_str()
                .map(str::to_string)
                .with_context(|| format!("the bridge's job has no {k}: {line}"))
        };
        Ok(Self {
            host: v["host"]
                .as_u64()
                .with_context(|| format!("the bridge's job has no host: {line}"))?
                as usize,
            prefix: text("prefix")?,
            scenario: text("scenario")?.into(),
            key_file: text("key_file")?.into(),
        })
    }
}

/// `launch host`: waits for a part of a run, runs it, exits with its outcome.
pub fn host(a: HostArgs) -> Result<ExitCode> {
    if !common::io::hosts::valid_name(&a.name) {
        bail!(BadInput(format!(
            "--name `{}`: a host name is letters, digits, - and _",
            a.name
        )));
    }
    read_secret(&a.secret)?;
    let stop = wire::stop_on_signals()?;
    // What runs whose launcher died (this host killed mid-run) left in shared memory.
    let stale = wire::remove_stale_runs();
    if stale > 0 {
        tracing::info!("removed {stale} shared-memory files of runs whose launcher died");
    }
    let dir = crate::rundir::run_dir(a.out.clone(), &format!("host-{}", a.name))?;
    let bin = supervise::bin_dir()?;
    let waiting = bridge::Args {
        listen: a.listen.clone(),
        connect: a.connect.clone(),
        netem: None,
        out: Some(dir.clone()),
        source: bridge::Source::AwaitJob(bridge::Waiting {
            name: a.name.clone(),
            hosts_secret: a.secret.clone(),
        }),
    };
    let (bridge, lines) = spawn_reading(&bin.join("bridge"), &waiting.to_args())?;
    let mut procs = vec![bridge];
    eprintln!(
        "host `{}`: waiting on {} for a run (records in {})",
        a.name,
        a.listen,
        dir.display()
    );
    let taken = match wait_for_job(&mut procs, &lines, &stop)? {
        Ok(taken) => taken,
        Err(code) => return Ok(code),
    };
    let s = Scenario::load(&taken.scenario, &[])?;
    let robots: Vec<usize> = (0..s.robots())
        .filter(|&l| s.hosts.host_of(RobotId::from_index(l)) == taken.host)
        .map(|l| l + 1)
        .collect();
    eprintln!(
        "host `{}`: host {} of the run, robots {robots:?}",
        a.name, taken.host
    );
    let prefix = wire::host_prefix(&taken.prefix, taken.host);
    if let Err(e) = spawn_agents(&mut procs, &bin, &taken, &robots) {
        stop.store(true, Ordering::Relaxed);
        supervise::supervise(&mut procs, &stop, Duration::from_secs(2), None);
        return Err(e);
    }
    supervise::write_pids(&dir.join("processes.txt"), &procs)?;
    // The bridge stands for the coordinator here: the run is over when it exits.
    let failure_grace = match s.runtime.on_failure {
        FailurePolicy::Stop => Some(s.step_deadline() + Duration::from_secs(5)),
        FailurePolicy::Continue => None,
    };
    let outcome = supervise::supervise(&mut procs, &stop, Duration::from_secs(5), failure_grace);
    let _ = wire::cleanup_dead_nodes(&prefix);
    let _ = wire::remove_leftovers(&prefix);
    // The bridge removed its keys as it ended; a SIGKILLed one could not.
    crate::rundir::remove_stale_keys(&dir)?;
    if !outcome.interrupted {
        supervise::report_failures(&procs, &outcome);
    }
    let ok = outcome.coordinator.is_some_and(|s| s.success()) && outcome.failed.is_empty();
    eprintln!(
        "host `{}`: the run is over ({}); records in {}",
        a.name,
        if ok { "ok" } else { "failed" },
        dir.display()
    );
    Ok(if outcome.interrupted {
        ExitCode::from(common::io::exit::INTERRUPTED)
    } else if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Waits for the bridge to print the job it took; the exit code instead if a signal came
/// first (130) or the bridge ended without one (its own code; its error is on standard error).
fn wait_for_job(
    procs: &mut [Proc],
    lines: &mpsc::Receiver<String>,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Result<Taken, ExitCode>> {
    loop {
        if stop.load(Ordering::Relaxed) {
            supervise::supervise(procs, stop, Duration::from_secs(2), None);
            return Ok(Err(ExitCode::from(common::io::exit::INTERRUPTED)));
        }
        match lines.recv_timeout(Duration::from_millis(100)) {
            Ok(line) => return Taken::parse(&line).map(Ok),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let outcome = supervise::supervise(procs, stop, Duration::ZERO, None);
                let code = outcome.coordinator.and_then(|s| s.code()).unwrap_or(1);
                return Ok(Err(ExitCode::from(code.clamp(0, 255) as u8)));
            }
        }
    }
}

/// Starts the host's robots, each watching the bridge (`procs[0]`) for the coordinator's
/// liveness.
fn spawn_agents(procs: &mut Vec<Proc>, bin: &Path, taken: &Taken, robots: &[usize]) -> Result<()> {
    let prefix = wire::host_prefix(&taken.prefix, taken.host);
    let stand_in = Some(procs[0].pid());
    for &l in robots {
        let a = supervise::agent_of(
            l,
            prefix.clone(),
            &taken.scenario,
            &taken.key_file,
            stand_in,
        );
        procs.push(supervise::spawn(
            &format!("agent-{l}"),
            &bin.join("agent"),
            &a.to_args(),
        )?);
    }
    Ok(())
}

/// Spawns `program args` as the bridge, its standard output read line by line into the
/// returned channel.
fn spawn_reading(program: &Path, args: &[String]) -> Result<(Proc, mpsc::Receiver<String>)> {
    let mut cmd = std::process::Command::new(program);
    cmd.args(args).stdout(Stdio::piped());
    let mut p = supervise::spawn_command("bridge", &mut cmd)?;
    let out = p.take_stdout().context("the bridge's standard output")?;
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Ok((p, rx))
}
