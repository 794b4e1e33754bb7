//! A run over processes: spawning the coordinator, agents, attacker, recorder and bridges, supervising them, and the summary (recovered from the records if the coordinator died).

use anyhow::{Context, Result};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::plan::Plan;
use crate::plots::draw_plots;
use crate::rundir::{bridges_key_of, RunKeys};
use crate::{emulated_hosts, remote, supervise};
use common::io::atomic::write_replacing;
use common::io::record::{RunInfo, RunLog, RunMode, Summary};
use common::io::scenario::{FailurePolicy, Scenario};
use common::security::attack::AttackScript;
use common::RobotId;

/// Spawns the coordinator, one agent per robot and, with a script, the attacker; supervises
/// them, cleans up, reports.
pub(crate) fn run_distributed(
    p: &Plan<'_>,
    prefix: &str,
    attack: Option<&Path>,
    stop: &AtomicBool,
) -> Result<ExitCode> {
    let (s, dir, realtime, verbose) = (p.s, p.dir, p.realtime, p.verbose);
    let t0 = Instant::now();
    // What killed launchers left behind in shared memory goes first.
    let stale = wire::remove_stale_runs();
    if stale > 0 && verbose {
        tracing::info!("removed {stale} shared-memory files of runs whose launcher died");
    }
    let bin = supervise::bin_dir()?;
    // So that `attacker --run DIR` can join this run.
    write_replacing(&dir.join("prefix"), prefix.as_bytes())?;
    let key = match p.remote {
        Some(r) => r.run_key(),
        None => common::security::auth::RunKey::random().context("generating the run key")?,
    };
    let keys = RunKeys::write(dir, &key, p.record)?;
    let key_file = keys.run_key();
    let run = ChildRun {
        prefix,
        dir,
        scenario: dir.join("scenario.toml"),
        key_file: key_file.to_path_buf(),
        attack,
        record: p.record,
        echo: false,
        remote: p.remote,
    };
    let progress = verbose && std::io::stderr().is_terminal();
    // Several hosts: their network first (namespaces, or the loopback), removed on return.
    let placement = match p.remote {
        // Real machines: this one is host 0, the others start their own processes.
        Some(_) => emulated_hosts::Placement { network: None },
        None => emulated_hosts::Placement::of(s),
    };
    let coordinator = coordinator::Args {
        realtime,
        progress,
        ..run.coordinator()
    };
    let mut procs = run.spawn(&placement, s, &bin, &coordinator, p.netem.as_deref(), stop)?;
    supervise::write_pids(&dir.join("processes.txt"), &procs)?;
    let failure_grace = match s.runtime.on_failure {
        FailurePolicy::Stop => Some(s.step_deadline() + Duration::from_secs(5)),
        FailurePolicy::Continue => None,
    };
    let outcome = supervise::supervise(&mut procs, stop, Duration::from_secs(5), failure_grace);
    // Every child has exited: release the run's iceoryx2 resources of every host (on real
    // machines only host 0's are here; the others' hosts release theirs, and their next
    // `launch host` removes what a killed one left).
    release_hosts(s.hosts.hosts(), prefix);
    drop(placement);
    let coordinator_ok = outcome.coordinator.is_some_and(|s| s.success());
    if !outcome.interrupted {
        supervise::report_failures(&procs, &outcome);
    }
    let summary = final_summary(s, dir, &outcome, realtime, attack, t0);
    if !s.hosts.is_single() && summary.is_some() {
        if let Err(e) =
            emulated_hosts::add_network_summary(dir, s.hosts.hosts(), p.netem.as_deref())
        {
            tracing::warn!("no network section in summary.json: {e:#}");
        }
    }
    if let (Some(summary), true) = (&summary, verbose) {
        print!("{}", summary.table());
    }
    draw_plots(dir);
    if verbose {
        println!("records: {}", dir.display());
    }
    Ok(if outcome.interrupted {
        ExitCode::from(common::io::exit::INTERRUPTED)
    } else if coordinator_ok && outcome.failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Removes what the run under `prefix` left in shared memory, on each of its hosts.
pub(crate) fn release_hosts(hosts: usize, prefix: &str) {
    for k in 0..hosts {
        let prefix = wire::host_prefix(prefix, k);
        let _ = wire::cleanup_dead_nodes(&prefix);
        let _ = wire::remove_leftovers(&prefix);
    }
}

/// What the processes of one distributed run are told: where the run is, its scenario, its
/// key, its script.
pub(crate) struct ChildRun<'a> {
    pub(crate) prefix: &'a str,
    pub(crate) dir: &'a Path,
    pub(crate) scenario: PathBuf,
    pub(crate) key_file: PathBuf,
    pub(crate) attack: Option<&'a Path>,
    pub(crate) record: bool,
    /// Agents that acknowledge without any work (`bench-rounds`).
    pub(crate) echo: bool,
    /// Real machines: only host 0's processes start here.
    pub(crate) remote: Option<&'a remote::Remote>,
}

impl ChildRun<'_> {
    /// The coordinator of the run, in lockstep, recording, without progress (the callers
    /// change what differs).
    pub(crate) fn coordinator(&self) -> coordinator::Args {
        coordinator::Args {
            prefix: self.prefix.to_string(),
            scenario: self.scenario.clone(),
            out: self.dir.to_path_buf(),
            realtime: false,
            steps: None,
            no_record: false,
            progress: false,
            attack: self.attack.map(Path::to_path_buf),
            key_file: self.key_file.clone(),
            recorder: self.record,
        }
    }

    /// Every agent (on its host, under its host's prefix), then the attacker (with a script)
    /// and the recorder (when recording), both on host 0.
    /// On a host other than 0, an agent watches `stand_in[host]` (its bridge's pid) for the
    /// coordinator's liveness.
    fn participants(&self, s: &Scenario, bin: &Path, stand_in: &[Option<u32>]) -> Vec<Child> {
        let mut out: Vec<_> = (1..=s.robots())
            .map(|l| {
                let host = s.hosts.host_of(RobotId::from_index(l - 1));
                let prefix = wire::host_prefix(self.prefix, host);
                let stand_in = stand_in.get(host).copied().flatten().filter(|_| host > 0);
                let a = agent::Args {
                    echo: self.echo,
                    ..supervise::agent_of(l, prefix, &self.scenario, &self.key_file, stand_in)
                };
                Child {
                    name: format!("agent-{l}"),
                    host,
                    program: bin.join("agent"),
                    args: a.to_args(),
                }
            })
            .collect();
        if let Some(script) = self.attack {
            let a = attacker::Args::scripted(self.dir.to_path_buf(), script.to_path_buf());
            out.push(Child {
                name: "attacker".into(),
                host: 0,
                program: bin.join("attacker"),
                args: a.to_args(),
            });
        }
        if self.record {
            let a = recorder::capture::Args {
                prefix: self.prefix.to_string(),
                scenario: self.scenario.clone(),
                out: self.dir.to_path_buf(),
                key_file: self.key_file.clone(),
                join_timeout_s: 30.0,
            };
            out.push(Child {
                name: "recorder".into(),
                host: 0,
                program: bin.join("recorder"),
                args: a.to_args(),
            });
        }
        out
    }

    /// Spawns the run's processes, each on its host: the `coordinator` first, then the bridges, the agents, the attacker and the recorder. If one
    /// cannot be started, those already running are stopped.
    pub(crate) fn spawn(
        &self,
        placement: &emulated_hosts::Placement,
        s: &Scenario,
        bin: &Path,
        coordinator: &coordinator::Args,
        netem: Option<&str>,
        stop: &AtomicBool,
    ) -> Result<Vec<supervise::Proc>> {
        let mut procs = vec![placement.spawn(
            "coordinator",
            0,
            &bin.join("coordinator"),
            coordinator.to_args(),
        )?];
        let bridges = match (&placement.network, self.remote) {
            (Some(n), _) => self.bridges(s, bin, n, netem),
            (None, Some(r)) => vec![self.hub_bridge(s, bin, r)],
            (None, None) => Vec::new(),
        };
        let mut stand_in = vec![None; s.hosts.hosts()];
        let started = spawn_all(placement, &mut procs, bridges, |host, pid| {
            stand_in[host] = Some(pid);
        })
        .and_then(|()| {
            let mut local = self.participants(s, bin, &stand_in);
            if self.remote.is_some() {
                local.retain(|c| c.host == 0);
            }
            spawn_all(placement, &mut procs, local, |_, _| {})
        });
        if let Err(e) = started {
            stop.store(true, Ordering::Relaxed);
            supervise::supervise(&mut procs, stop, Duration::from_secs(2), None);
            return Err(e);
        }
        Ok(procs)
    }

    /// One bridge per host: each listens on its endpoint and connects to those of the hosts
    /// before it.
    pub(crate) fn bridges(
        &self,
        s: &Scenario,
        bin: &Path,
        n: &emulated_hosts::Network,
        netem: Option<&str>,
    ) -> Vec<Child> {
        (0..s.hosts.hosts())
            .map(|k| {
                let a = bridge::Args {
                    listen: n.endpoints[k].clone(),
                    connect: n.endpoints[..k].to_vec(),
                    netem: netem.map(str::to_string),
                    out: Some(self.dir.to_path_buf()),
                    source: bridge::Source::Relay(bridge::Given {
                        part: self.bridge_part(s, k),
                        offers: bridge::Offers::default(),
                    }),
                };
                Child {
                    name: format!("bridge-{k}"),
                    host: k,
                    program: bin.join("bridge"),
                    args: a.to_args(),
                }
            })
            .collect()
    }

    /// Host 0's bridge of a run over real machines: it offers the other hosts their parts.
    fn hub_bridge(&self, s: &Scenario, bin: &Path, r: &remote::Remote) -> Child {
        Child {
            name: "bridge-0".into(),
            host: 0,
            program: bin.join("bridge"),
            args: r.hub(self.bridge_part(s, 0), self.dir).to_args(),
        }
    }

    /// Host `k`'s part of the run: the run, its host, its timeouts and seed (the callers add
    /// where its bridge listens and whom it reaches).
    pub(crate) fn bridge_part(&self, s: &Scenario, k: usize) -> bridge::Part {
        bridge::Part {
            prefix: self.prefix.to_string(),
            host: k,
            scenario: self.scenario.clone(),
            key_file: bridges_key_of(&self.key_file),
            attacker: self.attack.is_some(),
            recorder: self.record,
            join_timeout_s: s.runtime.join_timeout_s,
            seed: s.plant.noise_seed ^ k as u64,
        }
    }
}

/// A process to start.
pub(crate) struct Child {
    /// Its name in logs and `processes.txt` (`agent-3`).
    name: String,
    /// The host it runs on.
    host: usize,
    /// The binary.
    program: PathBuf,
    /// Its command line.
    args: Vec<String>,
}

/// Spawns `children` into `procs`, each on its host, telling `started` each one's host and pid;
/// stops at the first that cannot be started.
fn spawn_all(
    placement: &emulated_hosts::Placement,
    procs: &mut Vec<supervise::Proc>,
    children: Vec<Child>,
    mut started: impl FnMut(usize, u32),
) -> Result<()> {
    for c in children {
        let p = placement.spawn(&c.name, c.host, &c.program, c.args)?;
        started(c.host, p.pid());
        procs.push(p);
    }
    Ok(())
}

/// The run's final summary: the coordinator's, or, if it died before writing it, one rebuilt
/// from the records (said on standard error).
fn final_summary(
    s: &Scenario,
    dir: &Path,
    outcome: &supervise::Outcome,
    realtime: bool,
    attack: Option<&Path>,
    t0: Instant,
) -> Option<Summary> {
    let stale = match read_summary(dir) {
        Some(summary) if summary.run.finished => return Some(summary),
        stale => stale,
    };
    let why = match outcome.coordinator {
        Some(st) if !st.success() => {
            format!("the coordinator failed ({})", supervise::describe(st))
        }
        _ => "the coordinator wrote no final summary".to_string(),
    };
    if stale.is_none() && !dir.join("trajectory.csv").exists() {
        tracing::info!("no records: the run did not start");
        return None;
    }
    match recover_summary(s, dir, realtime, attack, &why, t0) {
        Ok(summary) => {
            tracing::warn!(
                "{why}; summary.json rebuilt from the {} complete steps of trajectory.csv",
                summary.steps
            );
            Some(summary)
        }
        Err(e) => {
            tracing::error!("{why}, and no summary could be rebuilt: {e:#}");
            stale
        }
    }
}

fn read_summary(dir: &Path) -> Option<Summary> {
    let bytes = std::fs::read(dir.join("summary.json")).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// The summary of a run whose coordinator died, from the complete steps of `trajectory.csv`
/// (no solver timing, no agents' reports), written in place of a missing or stale checkpoint.
fn recover_summary(
    s: &Scenario,
    dir: &Path,
    realtime: bool,
    attack: Option<&Path>,
    why: &str,
    t0: Instant,
) -> Result<Summary> {
    let records = common::io::record::read_complete_steps(&dir.join("trajectory.csv"))
        .context("reading trajectory.csv")?;
    let script = attack
        .map(|p| {
            AttackScript::load(p, &s.graph()?, s.run.ts_s, s.steps()).map_err(anyhow::Error::from)
        })
        .transpose()?;
    let steps_completed = records.last().map_or(0, |r| r.step + 1);
    let mode = RunMode::over_processes(realtime);
    let mut run_log = RunLog::summary_only(dir, s, script.as_ref(), mode, t0);
    for step in records.chunk_by(|a, b| a.step == b.step) {
        run_log.step(step)?;
    }
    let info = RunInfo {
        finished: true,
        recovered: Some(format!(
            "{why}: rebuilt by the launcher from trajectory.csv (no solver timing, no agents' reports)"
        )),
        ..run_log.info(steps_completed)
    };
    Ok(run_log.finish(s, &[], info, None)?)
}
