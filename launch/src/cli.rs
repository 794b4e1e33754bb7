//! The launcher's command line: every subcommand and its arguments.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

pub(crate) use crate::run_args::RunArgs;
pub(crate) use crate::run_args::ScenarioArgs;
pub use crate::run_args::SwarmArgs;
use crate::{bench, experiment, remote, replay, top};

/// What `launch --help` shows after the subcommands: a start, then the exit codes.
const START: &str = "Start here:
  launch run                             the paper's four robots, each its own process
  launch run --attack combined           the same under every kind of attack (recorded)
  launch run --robots 16 --in-process    a generated swarm, in this process
  launch top RUN_DIR                     watch a run live; then launch replay RUN_DIR, launch plot RUN_DIR
  launch experiment --help               the paper's tables and the testbed's studies

";

/// The testbed for secure consensus of delayed multi-robot networks: the paper's controller
/// (a Type-3 fuzzy model learnt online and a robust LMI-based MPC) on every robot, robots as
/// processes over shared memory (or across hosts), attacks on sensors, actuators and messages,
/// defences, recordings, replays, experiments and checks.
#[derive(Debug, Parser)]
#[command(
    version,
    about = "The testbed for secure consensus of delayed multi-robot networks: runs, attacks, records, replays, experiments and checks",
    long_about = None,
    after_help = format!("{START}{}", common::io::exit::HELP)
)]
pub struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

#[derive(Debug, Subcommand)]
pub(crate) enum Command {
    /// Run a scenario and write its records (default: the bundled paper scenario).
    Run(RunArgs),
    /// A live view of a running run (read-only): per robot its step, consensus error, MPC,
    /// alarms and refused samples; for the run, progress, rounds/s and attacks active.
    Top(top::TopArgs),
    /// Replay a recorded run's robots open loop: their recorded inputs through their
    /// controller sides, with `--set` overrides (a defence on or off); writes what they would
    /// have decided and says where it departs from the recording.
    Replay(replay::ReplayArgs),
    /// Draw (again) the plots of a run directory.
    Plot {
        /// Run directory holding trajectory.csv.
        dir: PathBuf,
    },
    /// Run one of the paper's experiments and write its table (see `experiment`).
    Experiment(experiment::ExperimentArgs),
    /// Print a scenario as TOML (the bundled one, a file, or a generated one with `--robots`),
    /// with the overrides applied: `launch scenario --robots 64 --topology robust:2 > s.toml`.
    Scenario(ScenarioArgs),
    /// Can the W-MSR resilient filter work on the scenario's graph? (r-robustness check)
    CheckGraph {
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Byzantine robots to tolerate (W-MSR's F).
        #[arg(long, default_value_t = 1)]
        trim: usize,
    },
    /// Offline feasibility check of Theorem 5.1 for every robot (Remark 5.3).
    CheckLmi(CheckArgs),
    /// On a host other than the coordinator's: wait for this host's part of a run over
    /// several machines (`launch run --hosts-file` on the coordinator's), run it, exit with
    /// its outcome.
    Host(remote::HostArgs),
    /// Measure the control path: one solve, one controller step and whole runs per re-solve
    /// policy, and a swarm against four robots.
    Bench(bench::BenchArgs),
    /// Measure lockstep rounds per second: coordinator and agents with no control work.
    BenchRounds(bench::BenchRoundsArgs),
}

#[derive(Debug, Args)]
pub(crate) struct CheckArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Largest delay searched for the delay margin.
    #[arg(long, default_value_t = 200)]
    pub e_max: usize,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}
