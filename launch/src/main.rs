//! `launch`: see `launch --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    wire::main_with("launch", || launch::run(launch::Cli::parse()))
}
