//! `launch`: see `launch --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = launch::Cli::parse();
    match launch::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(common::io::exit::code_of(e.chain()))
        }
    }
}
