//! What every process of the runtime does the same way: install its log subscriber, turn
//! SIGINT and SIGTERM into a flag it polls, and map its outcome to an exit code.

use std::process::ExitCode;
use std::str::FromStr;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use tracing::level_filters::LevelFilter;
use tracing::Level;
use tracing_subscriber::fmt::format::{FormatEvent, FormatFields, Writer};
use tracing_subscriber::fmt::FmtContext;
use tracing_subscriber::registry::LookupSpan;

use crate::ProtocolError;

/// A flag that SIGINT, SIGTERM and SIGHUP (a closed terminal) raise: every process polls it and
/// winds down cleanly (records flushed, keys and services released, exit code 130).
pub fn stop_on_signals() -> Result<Arc<AtomicBool>, ProtocolError> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM, SIGHUP] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .map_err(|source| ProtocolError::Signals { source })?;
    }
    Ok(stop)
}

/// Installs this process's log subscriber: events at or above `RUST_LOG`'s level (`off`,
/// `error`, `warn`, `info` (default), `debug`: joins and failures in detail, `trace`: every
/// step) to standard error, as `name: level: message` (`name: message` at info). Children
/// inherit `RUST_LOG`.
pub fn init_logging(name: &'static str) -> Result<(), common::io::exit::BadInput> {
    let level = match std::env::var("RUST_LOG") {
        Ok(v) if !v.trim().is_empty() => LevelFilter::from_str(v.trim()).map_err(|_| {
            common::io::exit::BadInput(format!(
                "RUST_LOG={v}: not a level (off, error, warn, info, debug, trace)"
            ))
        })?,
        _ => LevelFilter::INFO,
    };
    // Only fails if a subscriber is already set (a second call in one process): keep that one.
    // Libraries' own info (zenoh says where it listens and its id) only from debug on.
    let quiet = if level >= LevelFilter::DEBUG {
        level
    } else {
        level.min(LevelFilter::WARN)
    };
    let targets = tracing_subscriber::filter::Targets::new()
        .with_default(level)
        .with_target("zenoh", quiet);
    use tracing_subscriber::layer::SubscriberExt;
    let subscriber = tracing_subscriber::fmt()
        .with_max_level(level)
        .with_writer(std::io::stderr)
        .event_format(Prefixed(name))
        .finish()
        .with(targets);
    let _ = tracing::subscriber::set_global_default(subscriber);
    Ok(())
}

/// A binary's `main`: logging installed, `run` run, an error logged with its causes and mapped
/// to its exit code (2 for bad input anywhere in the chain, else 1).
pub fn main_with(name: &'static str, run: impl FnOnce() -> anyhow::Result<ExitCode>) -> ExitCode {
    let outcome = init_logging(name)
        .map_err(anyhow::Error::from)
        .and_then(|()| run());
    match outcome {
        Ok(code) => code,
        Err(e) => {
            tracing::error!("{e:#}");
            if !tracing::dispatcher::has_been_set() {
                eprintln!("{name}: error: {e:#}");
            }
            ExitCode::from(common::io::exit::code_of(e.chain()))
        }
    }
}

/// `name: level: message`, the way command-line tools report.
struct Prefixed(&'static str);

impl<S, N> FormatEvent<S, N> for Prefixed
where
    S: tracing::Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut w: Writer<'_>,
        event: &tracing::Event<'_>,
    ) -> std::fmt::Result {
        let level = match *event.metadata().level() {
            Level::ERROR => "error: ",
            Level::WARN => "warning: ",
            Level::INFO => "",
            Level::DEBUG => "debug: ",
            Level::TRACE => "trace: ",
        };
        write!(w, "{}: {level}", self.0)?;
        ctx.field_format().format_fields(w.by_ref(), event)?;
        writeln!(w)
    }
}

/// A child process's command line, built from its typed arguments: what each binary's
/// `Args::to_args` returns, so that the launcher never types another binary's flags.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct ArgList(Vec<String>);

impl ArgList {
    /// An empty command line.
    pub fn new() -> Self {
        Self::default()
    }

    /// `flag value`.
    pub fn value(mut self, flag: &str, value: impl ToString) -> Self {
        self.0.extend([flag.to_string(), value.to_string()]);
        self
    }

    /// `flag value` if there is a value.
    pub fn option(self, flag: &str, value: Option<impl ToString>) -> Self {
        match value {
            Some(v) => self.value(flag, v),
            None => self,
        }
    }

    /// `flag path` (a path that is not UTF-8 passes lossily: the child then fails on a file
    /// that does not exist, and names it).
    pub fn path(self, flag: &str, path: &std::path::Path) -> Self {
        self.value(flag, path.to_string_lossy())
    }

    /// `flag path` if there is a path.
    pub fn path_option(self, flag: &str, path: Option<&std::path::Path>) -> Self {
        match path {
            Some(p) => self.path(flag, p),
            None => self,
        }
    }

    /// A word of its own (a subcommand).
    pub fn word(mut self, word: &str) -> Self {
        self.0.push(word.to_string());
        self
    }

    /// `flag` if it is on.
    pub fn switch(mut self, flag: &str, on: bool) -> Self {
        if on {
            self.0.push(flag.to_string());
        }
        self
    }

    /// The arguments.
    pub fn into_vec(self) -> Vec<String> {
        self.0
    }
}
