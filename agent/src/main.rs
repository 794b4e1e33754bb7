//! `agent`: one robot. See `agent --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    wire::main_with("agent", || agent::run(agent::Args::parse()))
}
