//! The attacker: joins a live run by its run directory and acts on a robot's plant side through
//! its attack-injection port (`attack.L`), so a person can attack a running system from another
//! terminal:
//!
//! ```sh
//! attacker --run runs/paper-1765600000 sensor --robot 2 --bias 2.0,0 --from 8s --to 12s
//! attacker --run runs/paper-1765600000 actuator --robot 1 --bias 40
//! attacker --run runs/paper-1765600000 clear --robot 2
//! ```
//!
//! A one-shot command follows the coordinator's ticks to know the step, then sends the command
//! and, with `--to`, the clearing command at once, each carrying the step it applies from: the
//! robot's injection port holds them until then, so a `--from` and a `--to` still ahead land on
//! their exact steps (one already past applies at once). It says what the robot did, from the
//! robot's injection-port counts in the coordinator's live snapshots ([`answers`]): applied or
//! queued (exit 0), refused as forged (the key given is not the run's attacker key: exit 2),
//! refused otherwise or not seen (exit 1); it returns as soon as that is known, or with
//! `--wait` after each command came due. A script's run ends with each robot's counts.
//!
//! With a script (`attacker --run DIR --script attacks/combined.toml`, or `launch run --attack`)
//! it joins before the run starts as a registered participant: it sends every robot's attack
//! effects one step ahead, forges an outsider's samples on the edges, and acknowledges each
//! tick. In lockstep the coordinator waits for that acknowledgement, so every event lands on
//! its exact step and the run is the same bit for bit as in-process with the same script. In
//! real time it acts on the ticks as they come.

mod answers;
mod one_shot;
mod scripted;

use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

use common::io::exit::BadInput;
use common::io::scenario::Scenario;
use common::security::auth::ControlKey;
use wire::{self, AttackCommand};

use one_shot::{inject, Shot};
use scripted::scripted;

/// Exit code when the coordinator's header does not match (protocol or scenario): the wrong
/// scenario or binary for this run, bad input.
pub const EXIT_REFUSED: u8 = common::io::exit::BAD_INPUT;

/// Attack a live run.
#[derive(Debug, Clone, PartialEq, Parser)]
#[command(version, about, after_help = common::io::exit::HELP)]
pub struct Args {
    /// The run directory (holds `prefix` and `scenario.toml`).
    #[arg(long, required_unless_present_all = ["prefix", "scenario"])]
    pub run: Option<PathBuf>,
    /// Or the run's iceoryx2 prefix ...
    #[arg(long, conflicts_with = "run", requires = "scenario")]
    pub prefix: Option<String>,
    /// ... and its scenario file.
    #[arg(long, conflicts_with = "run", requires = "prefix")]
    pub scenario: Option<PathBuf>,
    /// Run an attack script as a registered participant, from the start of the run.
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// How long to wait for the coordinator's header (scripted mode).
    #[arg(long, default_value_t = 30.0, value_parser = common::limits::parse_seconds_f64)]
    pub join_timeout_s: f64,
    /// The run's attacker key (32 bytes), which the injection ports require: default
    /// `keys/attacker.key` in the `--run` directory (the launcher writes it, mode 0600, and
    /// removes it when the run ends).
    #[arg(long)]
    pub key_file: Option<PathBuf>,
    /// For a one-shot command: wait for its `--from` and `--to` and say whether each took
    /// (default: send both at once, each holding its step, and return once the robot has not
    /// refused them).
    #[arg(long)]
    pub wait: bool,
    /// A one-shot command against the live run.
    #[command(subcommand)]
    pub command: Option<OneShot>,
}

/// One-shot commands.
#[derive(Debug, Clone, PartialEq, Subcommand)]
pub enum OneShot {
    /// Sensor false data (eq. 14): `y = scale * a + bias`.
    Sensor {
        /// Robot number (1-based).
        #[arg(long)]
        robot: usize,
        /// Bias `position,velocity`.
        #[arg(long, value_parser = parse_pair, default_value = "0,0", allow_hyphen_values = true)]
        bias: [f64; 2],
        /// Scale.
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Start: a step number or a time with unit (`8s`); default now.
        #[arg(long)]
        from: Option<String>,
        /// End (the injection is cleared then); default never.
        #[arg(long)]
        to: Option<String>,
    },
    /// Actuator perturbation (eq. 15): `v~ = v + bias`.
    Actuator {
        /// Robot number (1-based).
        #[arg(long)]
        robot: usize,
        /// Bias added to the command.
        #[arg(long, allow_negative_numbers = true)]
        bias: f64,
        /// Start; default now.
        #[arg(long)]
        from: Option<String>,
        /// End; default never.
        #[arg(long)]
        to: Option<String>,
    },
    /// Clears whatever is injected into a robot.
    Clear {
        /// Robot number (1-based).
        #[arg(long)]
        robot: usize,
    },
}

/// Runs a one-shot command to its end (or until the run ends), or a script.
impl Args {
    /// The registered participant of a run in `run_dir` that plays `script` (what the
    /// launcher starts), with the defaults for the rest.
    pub fn scripted(run_dir: PathBuf, script: PathBuf) -> Self {
        Self {
            run: Some(run_dir),
            prefix: None,
            scenario: None,
            script: Some(script),
            join_timeout_s: 30.0,
            key_file: None,
            wait: false,
            command: None,
        }
    }

    /// Its command line: what [`Args::parse_from`] reads back into the same value.
    pub fn to_args(&self) -> Vec<String> {
        let mut args = wire::ArgList::new()
            .path_option("--run", self.run.as_deref())
            .option("--prefix", self.prefix.as_ref())
            .path_option("--scenario", self.scenario.as_deref())
            .path_option("--script", self.script.as_deref())
            .value("--join-timeout-s", self.join_timeout_s)
            .path_option("--key-file", self.key_file.as_deref())
            .switch("--wait", self.wait)
            .into_vec();
        args.extend(self.command.iter().flat_map(OneShot::to_args));
        args
    }
}

impl OneShot {
    /// Its subcommand and arguments.
    fn to_args(&self) -> Vec<String> {
        let a = wire::ArgList::new();
        match self {
            OneShot::Sensor {
                robot,
                bias,
                scale,
                from,
                to,
            } => a
                .word("sensor")
                .value("--robot", robot)
                .value("--bias", format!("{},{}", bias[0], bias[1]))
                .value("--scale", scale)
                .option("--from", from.as_ref())
                .option("--to", to.as_ref()),
            OneShot::Actuator {
                robot,
                bias,
                from,
                to,
            } => a
                .word("actuator")
                .value("--robot", robot)
                .value("--bias", bias)
                .option("--from", from.as_ref())
                .option("--to", to.as_ref()),
            OneShot::Clear { robot } => a.word("clear").value("--robot", robot),
        }
        .into_vec()
    }
}

pub fn run(args: Args) -> Result<ExitCode> {
    let stop = wire::stop_on_signals()?;
    let (prefix, s) = target_run(&args)?;
    let key_file = attacker_key_file(&args)?;
    // Read when about to send (after the arguments are checked): the file goes with its run.
    let signing = || -> Result<Signing> {
        Ok(Signing::new(ControlKey::from_bytes(
            common::io::keys::read(&key_file)?,
        )))
    };
    if let Some(path) = &args.script {
        if args.command.is_some() {
            bail!(BadInput(
                "--script and a one-shot command exclude each other".into()
            ));
        }
        return scripted(&args, &prefix, &s, path, &signing()?, &stop);
    }
    let Some(one_shot) = &args.command else {
        bail!(BadInput(
            "give a one-shot command (sensor, actuator, clear) or --script FILE".into()
        ));
    };
    let shot = Shot::of(one_shot, &s)?;
    if !wire::coordinator_alive(&prefix)? {
        bail!(BadInput(format!(
            "{}: not a live run (no coordinator runs under its prefix `{prefix}`)",
            args.run
                .as_ref()
                .map_or_else(|| format!("--prefix {prefix}"), |d| d.display().to_string())
        )));
    }
    inject(&prefix, &s, &shot, &signing()?, args.wait, &stop)
}

/// The run to attack: its prefix and scenario, from `--run DIR` or `--prefix` and `--scenario`.
fn target_run(args: &Args) -> Result<(String, Scenario)> {
    Ok(match (&args.run, &args.prefix, &args.scenario) {
        (Some(run), _, _) => {
            if let Some(pid) = common::io::keys::remove_stale(run)? {
                tracing::warn!(
                    "removed the keys left in {} by its launcher (pid {pid}), which died",
                    run.display()
                );
            }
            let prefix = std::fs::read_to_string(run.join("prefix")).map_err(|e| {
                BadInput(format!(
                    "{}: not a run directory over processes ({}: {e})",
                    run.display(),
                    run.join("prefix").display()
                ))
            })?;
            if let Err(e) = wire::valid_prefix(&prefix) {
                bail!(BadInput(format!("{}: {e}", run.join("prefix").display())));
            }
            (prefix, Scenario::load(&run.join("scenario.toml"), &[])?)
        }
        (None, Some(prefix), Some(scenario)) => (prefix.clone(), Scenario::load(scenario, &[])?),
        _ => bail!(BadInput(
            "give --run DIR, or --prefix and --scenario".into()
        )),
    })
}

/// The attacker key's file: `--key-file`, or the run directory's `keys/attacker.key`.
fn attacker_key_file(args: &Args) -> Result<PathBuf> {
    Ok(match (&args.key_file, &args.run) {
        (Some(k), _) => k.clone(),
        (None, Some(run)) => run.join(common::io::keys::KEY_DIR).join("attacker.key"),
        (None, None) => bail!(BadInput(
            "give --key-file (the run's attacker key), or --run DIR".into()
        )),
    })
}

/// Parses `x,y` into a pair of finite numbers.
fn parse_pair(s: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [a, b] = parts.as_slice() else {
        return Err(format!("`{s}`: expected position,velocity"));
    };
    let num = |x: &str| {
        x.parse::<f64>()
            .map_err(|_| format!("`{x}` is not a number"))
    };
    Ok([num(a)?, num(b)?])
}

/// Signs attack commands with the run's attacker key, with sequence numbers that grow across
/// processes (the clock in microseconds, kept strictly increasing), so that a robot refuses a
/// replay of any command it has seen.
#[derive(Debug)]
pub struct Signing {
    key: ControlKey,
    last: std::cell::Cell<u64>,
}

impl Signing {
    /// From the attacker key.
    pub fn new(key: ControlKey) -> Self {
        Self {
            key,
            last: std::cell::Cell::new(0),
        }
    }

    /// `cmd` with the next sequence number, signed.
    pub fn sign(&self, mut cmd: AttackCommand) -> AttackCommand {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        let seq = now.max(self.last.get() + 1);
        self.last.set(seq);
        cmd.seq = seq;
        wire::sign(cmd, &self.key)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn args_round_trip_through_the_command_line() {
        let back =
            |a: &Args| Args::parse_from(std::iter::once("attacker".into()).chain(a.to_args()));
        let scripted = Args::scripted("runs/a b".into(), "attacks/spoof.toml".into());
        assert_eq!(back(&scripted), scripted);
        let commands = [
            OneShot::Sensor {
                robot: 2,
                bias: [-0.5, 1.25],
                scale: 0.9,
                from: Some("8s".into()),
                to: Some("160".into()),
            },
            OneShot::Actuator {
                robot: 4,
                bias: -3.0,
                from: None,
                to: Some("12s".into()),
            },
            OneShot::Clear { robot: 1 },
        ];
        for (c, wait) in commands.into_iter().zip([true, false, false]) {
            let a = Args {
                run: None,
                prefix: Some("sc_run_7".into()),
                scenario: Some("runs/a b/scenario.toml".into()),
                script: None,
                join_timeout_s: 5.0,
                key_file: Some("k.key".into()),
                wait,
                command: Some(c),
            };
            assert_eq!(back(&a), a);
        }
    }

    #[test]
    fn the_command_line_is_well_formed() {
        use clap::CommandFactory;
        Args::command().debug_assert();
        let a = Args::try_parse_from(["attacker", "--run", "d", "--script", "s.toml"]).unwrap();
        assert!(a.script.is_some() && a.command.is_none());
        let a = Args::try_parse_from(["attacker", "--run", "d", "clear", "--robot", "2"]).unwrap();
        assert!(matches!(a.command, Some(OneShot::Clear { robot: 2 })));
        let a = Args::try_parse_from([
            "attacker",
            "--prefix",
            "p_",
            "--scenario",
            "s.toml",
            "clear",
            "--robot",
            "1",
        ]);
        assert!(a.is_ok_and(|a| a.run.is_none()));
        assert!(
            Args::try_parse_from(["attacker", "--prefix", "p_", "clear", "--robot", "1"]).is_err()
        );
        assert!(Args::try_parse_from(["attacker", "clear", "--robot", "1"]).is_err());
    }
}
