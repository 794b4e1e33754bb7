//! The arguments of one run, shared by `launch run` and the experiments' members (each member is
//! a `RunArgs` value, written to its `command.txt` and parsed back): where the scenario comes
//! from, a generated swarm, and the run's options, each with its command line (`to_args`).

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

use common::io::scenario::Scenario;

/// Where the scenario comes from.
#[derive(Debug, Clone, PartialEq, Args)]
pub(crate) struct ScenarioArgs {
    /// Scenario TOML file; without it, the bundled paper scenario.
    pub scenario: Option<PathBuf>,
    #[command(flatten)]
    pub swarm: SwarmArgs,
    /// Override a scenario field, e.g. `--set fuzzy.kind=t1 --set delay.samples=5`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

/// A generated scenario: the paper's parameters with N robots (`common::io::swarm`).
#[derive(Debug, Clone, PartialEq, Args)]
pub struct SwarmArgs {
    /// Generate a scenario of this many robots (the paper's parameters; initial states and
    /// x_e drawn from --seed).
    #[arg(long, value_parser = clap::value_parser!(u64).range(2..=1000))]
    pub robots: Option<u64>,
    /// Topology of the generated scenario: ring, complete, circulant:K, random:P, robust:R, or custom (the
    /// scenario file's graph.adjacency, which must then be N x N).
    #[arg(long, requires = "robots", default_value = "ring")]
    pub topology: common::io::swarm::TopologySpec,
    /// Seed of the generated scenario's initial states, x_e and random topology.
    #[arg(long, requires = "robots", default_value_t = 1)]
    pub seed: u64,
}

impl SwarmArgs {
    /// No generated scenario (clap's defaults for the rest).
    pub fn none() -> Self {
        Self {
            robots: None,
            topology: common::io::swarm::TopologySpec::Ring,
            seed: 1,
        }
    }

    /// Its command-line arguments (none without `--robots`: the others require it).
    pub fn to_args(&self) -> Vec<String> {
        match self.robots {
            Some(robots) => vec![
                "--robots".into(),
                robots.to_string(),
                "--topology".into(),
                self.topology.to_string(),
                "--seed".into(),
                self.seed.to_string(),
            ],
            None => Vec::new(),
        }
    }

    /// The generated scenario's overrides (none without `--robots`).
    pub fn overrides(&self) -> Vec<String> {
        self.robots.map_or_else(Vec::new, |robots| {
            common::io::swarm::SwarmSpec {
                robots: robots as usize,
                topology: self.topology,
                seed: self.seed,
            }
            .overrides()
        })
    }
}

impl ScenarioArgs {
    /// Its command-line arguments.
    pub(crate) fn to_args(&self) -> Vec<String> {
        let mut args: Vec<String> = self.scenario.iter().map(|p| path_arg(p)).collect();
        args.extend(self.swarm.to_args());
        for set in &self.overrides {
            args.extend(["--set".into(), set.clone()]);
        }
        args
    }

    pub(crate) fn load(&self) -> Result<Scenario> {
        let mut overrides = self.swarm.overrides();
        overrides.extend_from_slice(&self.overrides);
        Ok(match &self.scenario {
            Some(p) => Scenario::load(p, &overrides)?,
            None => Scenario::paper_with(&overrides)?,
        })
    }
}

/// `launch run`: one run, in-process or over processes (the experiments' members are these).
#[derive(Debug, Clone, PartialEq, Args)]
pub(crate) struct RunArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Run directory (default: runs/<scenario>-<unix time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run the whole scenario in this process (the deterministic oracle).
    #[arg(long, conflicts_with = "realtime")]
    pub in_process: bool,
    /// Tick every Ts of wall clock instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Attack script (TOML `[[event]]`s): over processes the attacker process runs it as a
    /// registered participant; in-process the runner applies it.
    #[arg(long, value_name = "SCRIPT")]
    pub attack: Option<PathBuf>,
    /// iceoryx2 prefix for the run's services (default: unique per run).
    #[arg(long, hide = true)]
    pub prefix: Option<String>,
    /// Record every message that crosses the wire into `messages.mcap` in the run directory
    /// (a recorder process joins the run; over processes only). On by default for attacked
    /// runs over processes.
    #[arg(long, conflicts_with = "in_process")]
    pub record: bool,
    /// Do not record, not even an attacked run.
    #[arg(long, conflicts_with = "record")]
    pub no_record: bool,
    /// Split the robots over this many hosts (contiguous groups, host 0 also runs the
    /// coordinator), emulated on this machine in network namespaces joined by zenoh bridges;
    /// the scenario's `[hosts]` groups otherwise.
    #[arg(long, conflicts_with = "in_process", value_parser = clap::value_parser!(u64).range(1..=64))]
    pub hosts: Option<u64>,
    /// The emulated link between hosts, in netem's words: `delay 20ms 5ms loss 2%` (applied
    /// by the bridges: see `common::sim::link`).
    #[arg(long, value_name = "SPEC")]
    pub netem: Option<String>,
    /// Run over real machines: which robots run where, and the hosts' secret
    /// (`common::io::hosts`); each host other than this one runs `launch host`.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["in_process", "hosts", "netem"])]
    pub hosts_file: Option<PathBuf>,
}

impl RunArgs {
    /// A run of the bundled paper scenario with `overrides`, into `out`, over processes in
    /// lockstep, with the defaults for everything else.
    pub(crate) fn paper(out: PathBuf, overrides: Vec<String>) -> Self {
        Self {
            scenario: ScenarioArgs {
                scenario: None,
                swarm: SwarmArgs::none(),
                overrides,
            },
            out: Some(out),
            in_process: false,
            realtime: false,
            attack: None,
            prefix: None,
            record: false,
            no_record: false,
            hosts: None,
            netem: None,
            hosts_file: None,
        }
    }

    /// Its command-line arguments after `run`: what [`Cli`] parses back into the same value.
    pub(crate) fn to_args(&self) -> Vec<String> {
        let mut args = self.scenario.to_args();
        let mut value = |flag: &str, v: Option<String>| {
            if let Some(v) = v {
                args.extend([flag.to_string(), v]);
            }
        };
        value("--out", self.out.as_deref().map(path_arg));
        value("--attack", self.attack.as_deref().map(path_arg));
        value("--prefix", self.prefix.clone());
        value("--hosts", self.hosts.map(|h| h.to_string()));
        value("--netem", self.netem.clone());
        value("--hosts-file", self.hosts_file.as_deref().map(path_arg));
        for (flag, on) in [
            ("--in-process", self.in_process),
            ("--realtime", self.realtime),
            ("--record", self.record),
            ("--no-record", self.no_record),
        ] {
            if on {
                args.push(flag.into());
            }
        }
        args
    }
}

/// A path as an argument (a path that is not UTF-8 is passed lossily: the run then fails on
/// a path that does not exist, with its name).
fn path_arg(p: &std::path::Path) -> String {
    p.to_string_lossy().into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    fn parsed(args: &[String]) -> RunArgs {
        let cli = Cli::try_parse_from(["launch".to_string(), "run".into()].iter().chain(args))
            .unwrap_or_else(|e| panic!("{args:?}: {e}"));
        match cli.command {
            Command::Run(a) => a,
            _ => panic!("not a run"),
        }
    }

    #[test]
    fn run_args_round_trip_through_the_command_line() {
        let plain = RunArgs::paper("runs/a b".into(), vec!["delay.samples=5".into()]);
        assert_eq!(parsed(&plain.to_args()), plain);
        assert_eq!(
            parsed(&[
                "--out".into(),
                "runs/a b".into(),
                "--set".into(),
                "delay.samples=5".into()
            ]),
            plain
        );
        let every = RunArgs {
            scenario: ScenarioArgs {
                scenario: Some("scenarios/paper.toml".into()),
                swarm: SwarmArgs {
                    robots: Some(16),
                    topology: common::io::swarm::TopologySpec::Random(0.25),
                    seed: 9,
                },
                overrides: vec!["run.duration_s=2".into(), "plant.noise_seed=3".into()],
            },
            out: Some("/tmp/x".into()),
            in_process: false,
            realtime: true,
            attack: Some("attacks/spoof.toml".into()),
            prefix: Some("sc_test".into()),
            record: false,
            no_record: true,
            hosts: Some(2),
            netem: Some("delay 20ms 5ms loss 2%".into()),
            hosts_file: None,
        };
        assert_eq!(parsed(&every.to_args()), every);
        let local = RunArgs {
            in_process: true,
            hosts_file: None,
            ..RunArgs::paper("o".into(), Vec::new())
        };
        assert_eq!(parsed(&local.to_args()), local);
        let hosts_file = RunArgs {
            hosts_file: Some("hosts.toml".into()),
            record: true,
            ..RunArgs::paper("o".into(), Vec::new())
        };
        assert_eq!(parsed(&hosts_file.to_args()), hosts_file);
    }
}
