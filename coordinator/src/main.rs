//! `coordinator`: drives a run. See `coordinator --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    wire::main_with("coordinator", || {
        coordinator::run(coordinator::Args::parse())
    })
}
