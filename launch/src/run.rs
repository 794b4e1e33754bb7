//! One run: the plan, its checks, and the hand-over to the run in process (`inprocess`) or
//! over processes (`distributed`).

use anyhow::Result;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

use crate::attack_source;
use crate::cli::RunArgs;
use crate::distributed::run_distributed;
use crate::inprocess::run_here;
use crate::plan::Plan;
use crate::remote;
use crate::rundir::{hosts_of, run_dir};
use common::io::atomic::write_replacing;
use common::io::exit::BadInput;
use common::security::attack::AttackScript;

pub(crate) fn run_scenario(a: RunArgs) -> Result<ExitCode> {
    let mut s = a.scenario.load()?;
    if let Some(h) = a.hosts {
        s.hosts = hosts_of(s.robots(), h)?;
    }
    let remote = match &a.hosts_file {
        Some(path) => {
            let r = remote::Remote::load(path, s.robots())?;
            s.hosts.groups = r.file.groups();
            Some(r)
        }
        None => None,
    };
    if let Some(spec) = &a.netem {
        common::sim::link::LinkSpec::parse(spec)
            .map_err(|e| common::io::exit::BadInput(e.to_string()))?;
        if s.hosts.is_single() {
            anyhow::bail!(common::io::exit::BadInput(
                "--netem shapes the links between hosts: give --hosts (or [hosts] groups)".into()
            ));
        }
    }
    if s.security.resilient && !s.security.require_robust {
        let (g, f) = (s.graph()?, s.security.trim);
        let answer = g.resilience(f);
        if !answer.is_robust() {
            tracing::warn!("security.require_robust = false: {}", answer.explain(&g, f));
        }
    }
    // Everything the user gave is checked before the run directory exists.
    let attack = match &a.attack {
        Some(given) => {
            let text = attack_source::find(given, a.scenario.scenario.as_deref())?;
            AttackScript::parse(&text.text, &text.origin, &s.graph()?, s.run.ts_s, s.steps())?;
            Some(text)
        }
        None => None,
    };
    let prefix = match a.in_process {
        true => None,
        false => Some(checked_prefix(a.prefix, s.hosts.hosts())?),
    };
    let fresh = a.out.as_ref().is_none_or(|d| !d.exists());
    let dir = run_dir(a.out, &s.name)?;
    let stop = wire::stop_on_signals()?;
    let outcome = execute(
        &Plan {
            s: &s,
            dir: &dir,
            attack: attack.as_ref(),
            realtime: a.realtime,
            prefix,
            // Attacked runs are the ones whose messages matter (forgeries, replays, commands).
            record: a.record || (a.attack.is_some() && !a.in_process && !a.no_record),
            verbose: true,
            netem: a.netem,
            remote: remote.as_ref(),
        },
        &stop,
    );
    // A run refused as bad input leaves nothing behind (a directory it did not make stays).
    if let Err(e) = &outcome {
        if fresh && common::io::exit::code_of(e.chain()) == common::io::exit::BAD_INPUT {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
    outcome
}

/// The run's iceoryx2 prefix (`given`, or a unique one), checked for `hosts` hosts.
fn checked_prefix(given: Option<String>, hosts: usize) -> Result<String> {
    let prefix = given.unwrap_or_else(wire::unique_prefix);
    wire::valid_prefix(&prefix).map_err(|e| BadInput(format!("--prefix: {e}")))?;
    let longest = wire::host_prefix(&prefix, hosts - 1);
    if longest.len() > wire::MAX_PREFIX {
        anyhow::bail!(BadInput(format!(
            "--prefix {prefix}: too long ({} characters with the host's part; at most {})",
            longest.len(),
            wire::MAX_PREFIX
        )));
    }
    Ok(prefix)
}

/// Carries out a run: records, summary and plots in `p.dir`.
pub(crate) fn execute(p: &Plan<'_>, stop: &AtomicBool) -> Result<ExitCode> {
    let (s, dir) = (p.s, p.dir);
    write_replacing(&dir.join("scenario.toml"), s.to_toml().as_bytes())?;
    crate::provenance::write(dir)?;
    let script = match p.attack {
        Some(a) => {
            let script =
                AttackScript::parse(&a.text, &a.origin, &s.graph()?, s.run.ts_s, s.steps())?;
            write_replacing(&dir.join("attack.toml"), a.text.as_bytes())?;
            Some(script)
        }
        None => None,
    };
    if let Some(prefix) = &p.prefix {
        let attack = script.is_some().then(|| dir.join("attack.toml"));
        return run_distributed(p, prefix, attack.as_deref(), stop);
    }
    run_here(p, script.as_ref(), stop)
}
