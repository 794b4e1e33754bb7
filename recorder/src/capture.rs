//! `recorder`: joins a run as a registered participant and writes every message that crosses
//! the wire into `messages.mcap` in the run directory.
//!
//! It follows the ticks like any participant. At tick `u` it drains every service into the
//! log and acknowledges `u` at once. In lockstep the coordinator ticks `u` only after every
//! participant acknowledged `u - 1`, and each publishes a step's messages (samples, rows,
//! attack commands, forgeries) before it acknowledges the step, so all of step `u - 1` is in
//! the log by then: nothing is missed, and the recorder stays off the run's critical path
//! (its acknowledgement does not wait for the agents'). Each message is logged at its own
//! step, so a message drained a step late (real time) still lands where it belongs. Since it
//! only reads, the run's bytes are the same with it or without it. On the stop tick, a signal
//! or an error it drains what is left and closes the file (summary section, footer, fsync).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;

use common::io::provenance::Provenance;
use common::io::scenario::Scenario;
use common::security::auth::{ControlKey, RunKey, Signer};
use common::Step;
use wire::{Followed, Joined, Limits, Participant, Role, Telemetry, TickPorts, RECORDER};

use crate::view::HeaderView;
use crate::{MessageLog, Taps};

/// The file a recording is written to, in the run directory.
pub const FILE: &str = "messages.mcap";

/// Record a run's messages.
#[derive(Debug, Clone, PartialEq, Parser)]
#[command(version, about, after_help = common::io::exit::HELP)]
pub struct Args {
    /// The run's iceoryx2 prefix.
    #[arg(long)]
    pub prefix: String,
    /// Scenario file (the run directory's copy).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Run directory: the recording goes to `messages.mcap` in it.
    #[arg(long)]
    pub out: PathBuf,
    /// The run's secret key (32 bytes): signs the recorder's hello and acknowledgements,
    /// verifies the coordinator's header and ticks.
    #[arg(long)]
    pub key_file: PathBuf,
    /// How long to wait for the coordinator's header.
    #[arg(long, default_value_t = 30.0)]
    pub join_timeout_s: f64,
}

/// The recorder's side of the clock.
struct Recording<'a> {
    taps: &'a Taps,
    log: MessageLog<BufWriter<File>>,
    ack: wire::PublisherOf<Telemetry>,
    ack_ev: wire::NotifierPort,
    key: ControlKey,
}

impl Participant for Recording<'_> {
    fn step(&mut self, u: Step) -> Result<()> {
        // In lockstep tick u comes after every acknowledgement of u - 1, and each participant
        // publishes a step's messages before it acknowledges the step: all of step u - 1 is
        // in. Acknowledging at once keeps the recorder off the run's critical path.
        self.taps.drain_into(&mut self.log, u)?;
        let ack = wire::sign(Telemetry::ack(u.0, RECORDER), &self.key);
        wire::send(&self.ack, Some(&self.ack_ev), ack)?;
        Ok(())
    }
}

/// Records the run until the coordinator says stop, a signal arrives, or the coordinator dies.
impl Args {
    /// Its command line: what [`Args::parse_from`] reads back into the same value.
    pub fn to_args(&self) -> Vec<String> {
        wire::ArgList::new()
            .value("--prefix", &self.prefix)
            .path("--scenario", &self.scenario)
            .path("--out", &self.out)
            .path("--key-file", &self.key_file)
            .value("--join-timeout-s", self.join_timeout_s)
            .into_vec()
    }
}

pub fn run(args: Args) -> Result<ExitCode> {
    let stop = wire::stop_on_signals()?;
    let s = Scenario::load(&args.scenario, &[])?;
    let graph = s.graph()?;
    let node = wire::create_node(&args.prefix, "recorder")?;
    let limits = Limits {
        robots: s.robots(),
        delay: s.delay.samples,
    };
    let run_key = RunKey::from_bytes(common::io::keys::read(&args.key_file)?);
    let coordinator = run_key.control_key(Signer::Coordinator);
    let mut refused = wire::ControlRefusals::default();
    let header = match wire::await_header(
        &node,
        &limits,
        &args.prefix,
        s.hash(),
        args.join_timeout_s,
        Some(&coordinator),
        &mut refused,
        &stop,
    )? {
        Joined::Header(h) => h,
        Joined::Interrupted => return Ok(ExitCode::from(common::io::exit::INTERRUPTED)),
        Joined::Refused(why) => {
            tracing::error!("recorder: refused: {why}");
            return Ok(ExitCode::from(common::io::exit::BAD_INPUT));
        }
    };
    let taps = Taps::open(&node, &limits, &graph)?;
    taps.connect()?;
    let ticks = wire::subscriber(&wire::tick_channel(&node, &limits)?, "tick", 0)?;
    let tick_ev = wire::listener(&wire::event_channel(&node, &limits, "tick.ev")?, "tick.ev")?;
    let path = args.out.join(FILE);
    let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    let mut log = MessageLog::new(BufWriter::new(file), s.run.ts_s)?;
    log.metadata("run", run_metadata(&args, s.hash())?)?;
    // The header it verified: the coordinator sent it once, before the recorder's tap existed.
    log.record("/header", &HeaderView::of(&header), Step(0))?;
    let mut recording = Recording {
        taps: &taps,
        log,
        ack: wire::publisher(&wire::telemetry_channel(&node, &limits)?, "telemetry")?,
        ack_ev: wire::notifier(
            &wire::event_channel(&node, &limits, "telemetry.ev")?,
            "telemetry.ev",
        )?,
        key: run_key.control_key(Signer::Recorder),
    };
    wire::update_connections(&ticks)?;
    wire::update_connections(&recording.ack)?;
    let announced = wire::announce(
        &node,
        &limits,
        Role::Recorder,
        RECORDER,
        s.hash(),
        &recording.key,
    )?;
    let ports = TickPorts {
        prefix: &args.prefix,
        coordinator_pid: header.pid,
        ticks: &ticks,
        wake: &tick_ev,
        coordinator: Some(&coordinator),
        announced: &announced,
    };
    let followed = wire::follow_ticks(&ports, &mut refused, &stop, &mut recording);
    // Whatever ended it, what is waiting goes in and the file is closed.
    let Recording { mut log, .. } = recording;
    let closed = taps
        .drain_into(&mut log, Step(header.steps))
        .map_err(anyhow::Error::from)
        .and_then(|_| close(log, &path));
    let followed = followed?;
    closed?;
    Ok(match followed {
        Followed::Stopped => ExitCode::SUCCESS,
        Followed::Interrupted => ExitCode::from(common::io::exit::INTERRUPTED),
    })
}

/// The recording's `run` metadata: the scenario (the run directory's copy, as TOML) and its
/// hash, the recorder's version, and the run's provenance (commit, dirty flag, command line,
/// host, start) from the run directory, or this process's command line if it has none.
fn run_metadata(args: &Args, scenario_hash: u64) -> Result<BTreeMap<String, String>> {
    let scenario = std::fs::read_to_string(&args.scenario)
        .with_context(|| format!("reading {}", args.scenario.display()))?;
    let mut m = BTreeMap::from([
        ("scenario".to_string(), scenario),
        ("scenario_hash".into(), format!("{scenario_hash:016x}")),
        ("recorder_version".into(), env!("CARGO_PKG_VERSION").into()),
    ]);
    match Provenance::read(&args.out) {
        Some(p) => m.extend(p.entries()),
        None => {
            let words: Vec<String> = std::env::args().collect();
            m.insert("commit".into(), "unknown".into());
            m.insert("command_line".into(), serde_json::to_string(&words)?);
        }
    }
    Ok(m)
}

/// Finishes the log (summary section, footer) and syncs the file.
fn close(log: MessageLog<BufWriter<File>>, path: &std::path::Path) -> Result<()> {
    let (counts, out) = log.finish()?;
    let file = out
        .into_inner()
        .map_err(|e| e.into_error())
        .with_context(|| format!("flushing {}", path.display()))?;
    file.sync_all()
        .with_context(|| format!("syncing {}", path.display()))?;
    tracing::info!(
        "recorded {} messages on {} channels into {}",
        counts.values().sum::<u64>(),
        counts.len(),
        path.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn args_round_trip_through_the_command_line() {
        let a = Args {
            prefix: "sc_run_7".into(),
            scenario: "runs/a b/scenario.toml".into(),
            out: "runs/a b".into(),
            key_file: "runs/a b/keys/recorder.key".into(),
            join_timeout_s: 7.25,
        };
        let back = Args::parse_from(std::iter::once("recorder".into()).chain(a.to_args()));
        assert_eq!(back, a);
    }
}
