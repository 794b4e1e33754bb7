//! `coordinator`: drives a run. See `coordinator --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    match coordinator::run(coordinator::Args::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("coordinator: error: {e:#}");
            ExitCode::from(common::io::exit::code_of(e.chain()))
        }
    }
}
