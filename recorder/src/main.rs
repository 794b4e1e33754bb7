//! `recorder`: every message of a run into its `messages.mcap`. See `recorder --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    wire::main_with("recorder", || {
        recorder::capture::run(recorder::capture::Args::parse())
    })
}
