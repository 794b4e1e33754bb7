//! `attacker`: attacks a live run. See `attacker --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    wire::main_with("attacker", || attacker::run(attacker::Args::parse()))
}
