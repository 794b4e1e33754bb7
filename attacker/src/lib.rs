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
//! It follows the coordinator's ticks to know the step, so `--from`/`--to` land on the first
//! step the robot processes after the attacker sees that tick: exact in real time to within a
//! tick, not step-exact in lockstep (scripted, registered attacks are the next step of this
//! capability).

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::attack::parse_time;
use common::protocol::{self, AttackCommand, Limits, TickCommand};
use common::scenario::Scenario;
use common::RobotId;

/// Attack a live run.
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Args {
    /// The run directory (holds `prefix` and `scenario.toml`).
    #[arg(long)]
    pub run: PathBuf,
    #[command(subcommand)]
    pub command: OneShot,
}

/// One-shot commands.
#[derive(Debug, Subcommand)]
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

/// Runs a one-shot command to its end (or until the run ends).
pub fn run(args: Args) -> Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the signal handler")?;
    }
    let prefix = std::fs::read_to_string(args.run.join("prefix")).with_context(|| {
        format!(
            "{} is not a live multi-process run directory (no prefix file)",
            args.run.display()
        )
    })?;
    let s = Scenario::load(&args.run.join("scenario.toml"), &[])?;
    let ts = s.run.ts_s;
    let robot = match &args.command {
        OneShot::Sensor { robot, .. }
        | OneShot::Actuator { robot, .. }
        | OneShot::Clear { robot } => *robot,
    };
    if robot == 0 || robot > s.robots() {
        bail!(
            "--robot {robot} is not a robot of this run (1..={})",
            s.robots()
        );
    }
    let (cmd, from, to) = match &args.command {
        OneShot::Sensor {
            bias,
            scale,
            from,
            to,
            ..
        } => (command(robot, *bias, *scale, 0.0), from, to),
        OneShot::Actuator { bias, from, to, .. } => {
            (command(robot, [0.0, 0.0], 1.0, *bias), from, to)
        }
        OneShot::Clear { .. } => (command(robot, [0.0, 0.0], 1.0, 0.0), &None, &None),
    };
    let values = cmd
        .sensor_bias
        .iter()
        .chain([&cmd.sensor_scale, &cmd.actuator_bias]);
    if !values.into_iter().all(|v| v.is_finite()) {
        bail!("attack values must be finite");
    }
    let step_of = |t: &Option<String>| {
        t.as_deref()
            .map(|t| parse_time(t, ts))
            .transpose()
            .map_err(anyhow::Error::msg)
    };
    let (from, to) = (step_of(from)?, step_of(to)?);
    if let (Some(f), Some(t)) = (from, to) {
        if t <= f {
            bail!("--to must be after --from");
        }
    }
    let node = protocol::create_node(&prefix, &format!("attacker-{}", std::process::id()))?;
    let limits = Limits {
        robots: s.robots(),
        delay: s.delay.samples,
    };
    let target = RobotId::from_index(robot - 1);
    let publisher =
        protocol::publisher(&protocol::attack_channel(&node, &limits, target)?, "attack")?;
    let ticks = protocol::subscriber(&protocol::tick_channel(&node, &limits)?, "tick", 0)?;
    let tick_ev = protocol::listener(
        &protocol::event_channel(&node, &limits, "tick.ev")?,
        "tick.ev",
    )?;

    // Waits until the run reaches `step`; false if the run ended or a signal came first.
    let step = std::cell::Cell::new(0u64);
    let mut last_check = Instant::now();
    let mut wait_for = |target_step: u64| -> Result<bool> {
        while step.get() < target_step {
            protocol::wait(&tick_ev, Duration::from_millis(50))?;
            for t in protocol::drain(&ticks)? {
                if t.command != TickCommand::Step as u8 {
                    return Ok(false);
                }
                step.set(step.get().max(t.step));
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            if last_check.elapsed() > Duration::from_secs(1) {
                last_check = Instant::now();
                if !protocol::list_nodes(&prefix)?
                    .iter()
                    .any(|(n, a)| n == "coordinator" && *a)
                {
                    return Ok(false);
                }
            }
        }
        Ok(true)
    };
    // Learn the current step first (at least one tick), then wait for `--from`.
    if !wait_for(from.unwrap_or(0).max(1))? {
        eprintln!("attacker: the run ended before the attack could start");
        return Ok(ExitCode::FAILURE);
    }
    protocol::send(&publisher, None, cmd)?;
    eprintln!(
        "attacker: injected into robot {robot} at step {}",
        step.get()
    );
    // A publisher's samples go with it: stay until the agent has surely drained the command.
    wait_for(step.get() + 2)?;
    if let Some(t) = to {
        if wait_for(t)? {
            protocol::send(&publisher, None, command(robot, [0.0, 0.0], 1.0, 0.0))?;
            eprintln!("attacker: cleared robot {robot} at step {}", step.get());
            wait_for(step.get() + 2)?;
        }
    }
    Ok(ExitCode::SUCCESS)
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

fn command(
    robot: usize,
    sensor_bias: [f64; 2],
    sensor_scale: f64,
    actuator_bias: f64,
) -> AttackCommand {
    AttackCommand {
        robot: (robot - 1) as u16,
        sensor_bias,
        sensor_scale,
        actuator_bias,
    }
}
