//! `bridge`: one host's bridge. See `bridge --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    wire::main_with("bridge", || bridge::run(bridge::Args::parse()))
}
