//! The launcher: the user's entry point to runs and checks.
//!
//! | module | holds |
//! |---|---|
//! | `cli` | the command line: the subcommands (each room declares its own arguments) |
//! | `run_args` | the arguments of one run, shared by `launch run` and the experiments' members |
//! | this file | the dispatch from a subcommand to its room, and the progress bars |
//! | `run` | checks what the user gave (before a run directory exists) and makes the plan |
//! | `plan` | one run to carry out, as `inprocess` and `distributed` read it |
//! | `attack_source` | where `--attack` is found: beside the scenario, here, or bundled |
//! | `inprocess` | a run in this process |
//! | `distributed` | a run over processes: spawn the children, supervise, the summary |
//! | `rundir` | run directories and their key files |
//! | `provenance` | the run directory's `provenance.json`: build, command line, host, start |
//! | `supervise` | child processes: spawn with logs, wait, stop on every exit path, say who failed |
//! | `emulated_hosts`, `remote` | emulated hosts (network namespaces) and real machines |
//! | `checks` | `check-graph`, `check-lmi` |
//! | `bench` | `bench` and `bench-rounds` |
//! | `experiment` | `experiment NAME` |
//! | `plots`, `replay`, `top` | figures, replaying recordings, the live view |

mod attack_source;
pub mod bench;
mod checks;
mod cli;
mod distributed;
pub mod emulated_hosts;
pub mod experiment;
mod inprocess;
mod plan;
pub mod plots;
mod provenance;
pub mod remote;
pub mod replay;
mod run;
mod run_args;
mod rundir;
pub mod supervise;
pub mod top;

pub use cli::*;

use anyhow::Result;
use std::process::ExitCode;

use crate::bench::bench_rounds;
use crate::checks::{check_graph, check_lmi};
use crate::run::run_scenario;
use crate::rundir::remove_stale_keys;

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Run(a) => run_scenario(a),
        Command::CheckLmi(a) => check_lmi(a),
        Command::BenchRounds(a) => bench_rounds(a),
        Command::Bench(a) => bench::run(a),
        Command::Replay(a) => replay::run(a),
        Command::Top(a) => top::run(a),
        Command::Host(a) => remote::host(a),
        Command::Scenario(a) => {
            print!("{}", a.load()?.to_toml());
            Ok(ExitCode::SUCCESS)
        }
        Command::Experiment(a) => {
            let stop = wire::stop_on_signals()?;
            experiment::run(a, &stop)
        }
        Command::CheckGraph { scenario, trim } => check_graph(&scenario.load()?, trim),
        Command::Plot { dir } => {
            if !dir.is_dir() {
                anyhow::bail!(common::io::exit::BadInput(format!(
                    "{}: no such run directory (one holds trajectory.csv)",
                    dir.display()
                )));
            }
            remove_stale_keys(&dir)?;
            let files = plots::plot_run(&dir)?;
            println!("wrote {} in {}", files.join(", "), dir.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn progress_bar(steps: u64) -> indicatif::ProgressBar {
    progress(steps, "{pos}/{len} steps ({eta})")
}

/// A progress bar on standard error (hidden when it is not a terminal) with `what` after the bar.
pub(crate) fn progress(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    let template = format!("{{spinner}} [{{elapsed_precise}}] {{bar:40}} {what}");
    if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
        bar.set_style(style);
    }
    bar
}
