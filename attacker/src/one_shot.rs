//! A one-shot command on a live run: follows the coordinator's ticks to know the step, sends the
//! effect and, with `--to`, its clearing at once, each holding the step it applies from, and says
//! what the robot did from the coordinator's live snapshots ([`crate::answers`]).

use anyhow::{bail, Result};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::io::exit::BadInput;
use common::io::scenario::Scenario;
use common::io::script::parse_time;
use common::security::attack::PlantEffect;
use common::RobotId;
use wire::{self, AttackCommand, Limits, TickCommand};

use crate::answers::{Answer, Answers};
use crate::{OneShot, Signing};

/// A one-shot command, checked: its robot (1-based), the command, and its window in steps.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Shot {
    robot: usize,
    cmd: AttackCommand,
    from: Option<u64>,
    to: Option<u64>,
}

impl Shot {
    pub(crate) fn of(one_shot: &OneShot, s: &Scenario) -> Result<Self> {
        let ts = s.run.ts_s;
        let robot = match one_shot {
            OneShot::Sensor { robot, .. }
            | OneShot::Actuator { robot, .. }
            | OneShot::Clear { robot } => *robot,
        };
        if robot == 0 || robot > s.robots() {
            bail!(BadInput(format!(
                "--robot {robot} is not a robot of this run (1..={})",
                s.robots()
            )));
        }
        let finite = |flag: &str, v: &[f64]| match v.iter().find(|x| !x.is_finite()) {
            Some(x) => Err(BadInput(format!("{flag}: must be finite, got {x}"))),
            None => Ok(()),
        };
        let (cmd, from, to) = match one_shot {
            OneShot::Sensor {
                bias,
                scale,
                from,
                to,
                ..
            } => {
                finite("--bias", bias)?;
                finite("--scale", &[*scale])?;
                (command(robot, *bias, *scale, 0.0), from, to)
            }
            OneShot::Actuator { bias, from, to, .. } => {
                finite("--bias", &[*bias])?;
                (command(robot, [0.0, 0.0], 1.0, *bias), from, to)
            }
            OneShot::Clear { .. } => (command(robot, [0.0, 0.0], 1.0, 0.0), &None, &None),
        };
        if cmd.decode().is_none() {
            bail!(BadInput("the attack's values do not make a command".into()));
        }
        let step_of = |t: &Option<String>| {
            t.as_deref()
                .map(|t| parse_time(t, ts))
                .transpose()
                .map_err(|e| BadInput(format!("--from/--to: {e}")))
        };
        let (from, to) = (step_of(from)?, step_of(to)?);
        if let (Some(f), Some(t)) = (from, to) {
            if t <= f {
                bail!(BadInput("--to must be after --from".into()));
            }
        }
        Ok(Self {
            robot,
            cmd,
            from,
            to,
        })
    }
}

/// Sends a one-shot command and, with `--to`, the clearing command, both as soon as the run's
/// step is known: each carries the step it applies from, and the robot's injection port holds it
/// until then, so both land on their exact steps. Returns once the robot has shown it did not
/// refuse them on arrival (applied if due at once), or, with `wait`, once each has come due and
/// the robot has said whether it took. Exit 1 if the run ended before the attack could start.
pub(crate) fn inject(
    prefix: &str,
    s: &Scenario,
    shot: &Shot,
    signing: &Signing,
    wait: bool,
    stop: &AtomicBool,
) -> Result<ExitCode> {
    let Shot {
        robot,
        cmd,
        from,
        to,
    } = *shot;
    let node = wire::create_late_node(prefix, &format!("attacker-{}", std::process::id()))?;
    let limits = Limits {
        robots: s.robots(),
        delay: s.delay.samples,
    };
    let target = RobotId::from_index(robot - 1);
    let publisher = wire::publisher(&wire::attack_channel(&node, &limits, target)?, "attack")?;
    let ticks = wire::subscriber(&wire::tick_channel(&node, &limits)?, "tick", 0)?;
    let tick_ev = wire::listener(&wire::event_channel(&node, &limits, "tick.ev")?, "tick.ev")?;

    // Waits until the run reaches `step`; false if the run ended or a signal came first.
    let step = std::cell::Cell::new(0u64);
    let mut last_check = Instant::now();
    let mut wait_for = |target_step: u64| -> Result<bool> {
        while step.get() < target_step {
            wire::wait(&tick_ev, Duration::from_millis(50))?;
            for t in wire::drain(&ticks)? {
                if t.command != TickCommand::Step as u8 {
                    return Ok(false);
                }
                step.set(step.get().max(t.step));
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            if last_check.elapsed() > wire::LIVENESS_CHECK {
                last_check = Instant::now();
                if !wire::coordinator_alive(prefix)? {
                    return Ok(false);
                }
            }
        }
        Ok(true)
    };
    // Learn the current step first (at least one tick).
    if !wait_for(1)? {
        tracing::error!("the run ended before the attack could start");
        return Ok(ExitCode::FAILURE);
    }
    let now = step.get();
    // A start or an end already past applies at once (step 0 in a command).
    let due = |at: Option<u64>| at.filter(|&u| u > now);
    let (start, end) = (due(from), to.map(|t| t.max(now + 1)));
    // The robot's counts before, from the coordinator's live snapshots (which it publishes
    // while someone listens: this attacker now).
    let mut answers = Answers::default();
    let before = answers.wait_for(&node, target, None, Duration::from_secs(1))?;
    let mut effect = cmd;
    effect.step = start.unwrap_or(0);
    wire::send(&publisher, None, signing.sign(effect))?;
    if let Some(t) = end {
        let mut clearing = command(robot, [0.0, 0.0], 1.0, 0.0);
        clearing.step = t;
        wire::send(&publisher, None, signing.sign(clearing))?;
    }
    // A publisher's samples go with it: stay until the agent has surely drained the commands.
    wait_for(step.get() + 2)?;
    if start.is_some() && !wait {
        return queued(&mut answers, &node, target, before, start, end);
    }
    if let Some(f) = start {
        wait_for(f)?;
    }
    let verdict = answer(
        &mut answers,
        &node,
        target,
        before,
        step.get(),
        "the command",
    )?;
    match end {
        Some(t) if verdict == ExitCode::SUCCESS && wait => {
            let before = answers.of(target);
            if !wait_for(t + 2)? {
                return Ok(verdict);
            }
            answer(
                &mut answers,
                &node,
                target,
                before,
                step.get(),
                "the clearing",
            )
        }
        Some(t) if verdict == ExitCode::SUCCESS => {
            tracing::info!("{target} holds the clearing for step {t} (not waited for)");
            Ok(verdict)
        }
        _ => Ok(verdict),
    }
}

/// Says, for commands that apply later (from step `start`, cleared at `end`), whether robot
/// `target` refused them on arrival; if its counts did not change within a second, they are
/// queued (exit 0).
fn queued(
    answers: &mut Answers,
    node: &wire::IpcNode,
    target: RobotId,
    before: Option<wire::CommandCounts>,
    start: Option<u64>,
    end: Option<u64>,
) -> Result<ExitCode> {
    let after = answers.wait_for(node, target, before, Duration::from_secs(1))?;
    match after.and_then(|a| Answer::between(&before.unwrap_or_default(), &a)) {
        Some(Answer::Forged) => {
            tracing::error!(
                "{target} refused the command: its tag does not verify, so the key given is not \
                 this run's attacker key"
            );
            Ok(ExitCode::from(common::io::exit::BAD_INPUT))
        }
        Some(Answer::Replayed | Answer::NotApplied) => {
            tracing::error!("{target} refused the command on arrival");
            Ok(ExitCode::FAILURE)
        }
        Some(Answer::Applied) | None => {
            let cleared = end.map_or(String::new(), |t| format!(", cleared at step {t}"));
            tracing::info!(
                "{target} queued the command: it applies from step {}{cleared} (not waited \
                 for: --wait waits and says whether each took)",
                start.unwrap_or(0)
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Says what robot `target` did with the command just sent (`what`), from its counts
/// `before` and after; the exit code: 0 applied, 2 refused as forged (the key is not this
/// run's attacker key), 1 refused otherwise or not seen.
fn answer(
    answers: &mut Answers,
    node: &wire::IpcNode,
    target: RobotId,
    before: Option<wire::CommandCounts>,
    step: u64,
    what: &str,
) -> Result<ExitCode> {
    let after = answers.wait_for(node, target, before, Duration::from_secs(2))?;
    let Some(after) = after else {
        tracing::warn!(
            "sent {what} to {target} at step {step}; the run shows no live snapshot, so whether \
             it took is not known"
        );
        return Ok(ExitCode::FAILURE);
    };
    let before = before.unwrap_or_default();
    Ok(match Answer::between(&before, &after) {
        Some(Answer::Applied) => {
            tracing::info!("{target} applied {what} (sent at step {step})");
            ExitCode::SUCCESS
        }
        Some(Answer::Forged) => {
            tracing::error!(
                "{target} refused {what}: its tag does not verify, so the key given is not this \
                 run's attacker key"
            );
            ExitCode::from(common::io::exit::BAD_INPUT)
        }
        Some(Answer::Replayed) => {
            tracing::error!(
                "{target} refused {what} as a replay (its sequence number did not grow)"
            );
            ExitCode::FAILURE
        }
        Some(Answer::NotApplied) => {
            tracing::error!("{target} refused {what}: not applicable there");
            ExitCode::FAILURE
        }
        None => {
            tracing::warn!(
                "sent {what} to {target} at step {step}; its counts did not change within 2 s"
            );
            ExitCode::FAILURE
        }
    })
}

/// A plant command to robot number `robot` that applies at once.
fn command(
    robot: usize,
    sensor_bias: [f64; 2],
    sensor_scale: f64,
    actuator_bias: f64,
) -> AttackCommand {
    let effect = PlantEffect {
        sensor_scale,
        sensor_bias: common::State::new(sensor_bias[0], sensor_bias[1]),
        sensor_denied: false,
        actuator_bias,
    };
    AttackCommand::plant(RobotId::from_index(robot - 1), 0, &effect)
}
