//! `attacker`: attacks a live run. See `attacker --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    match attacker::run(attacker::Args::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("attacker: error: {e:#}");
            ExitCode::from(common::io::exit::code_of(e.chain()))
        }
    }
}
