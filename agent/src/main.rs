//! `agent`: one robot. See `agent --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    match agent::run(agent::Args::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("agent: error: {e:#}");
            ExitCode::from(common::io::exit::code_of(e.chain()))
        }
    }
}
