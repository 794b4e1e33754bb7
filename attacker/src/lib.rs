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

use answers::{Answer, Answers};
use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::io::exit::BadInput;
use common::io::scenario::Scenario;
use common::io::script::parse_time;
use common::math::graph::Graph;
use common::security::attack::Outsider;
use common::security::attack::{
    AttackPlan, AttackScript, Forgery, InForce, Injected, PlantEffect, StepAttacks,
};
use common::security::auth::ControlKey;
use common::security::sample::Origin;
use common::{RobotId, Step};
use wire::{
    self, AttackCommand, Followed, Joined, Limits, Participant, Role, Telemetry, TickCommand,
    TickPorts, WireSample, ATTACKER,
};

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

/// A one-shot command, checked: its robot (1-based), the command, and its window in steps.
#[derive(Debug, Clone, Copy)]
struct Shot {
    robot: usize,
    cmd: AttackCommand,
    from: Option<u64>,
    to: Option<u64>,
}

impl Shot {
    fn of(one_shot: &OneShot, s: &Scenario) -> Result<Self> {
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
fn inject(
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

/// What the scripted attacker told each robot, as the robot keeps it (by robot index).
struct Sent {
    in_force: Vec<InForce>,
    graph: Graph,
}

impl Sent {
    /// Sends, for step `step`, the changes that make what is in force on each robot what `sa`
    /// asks for ([`InForce::changes_to`]), and keeps them as the robot does.
    fn send(
        &mut self,
        sa: &StepAttacks,
        step: u64,
        ports: &[wire::PublisherOf<AttackCommand>],
        signing: &Signing,
    ) -> Result<()> {
        for (l, in_force) in self.in_force.iter_mut().enumerate() {
            let me = RobotId::from_index(l);
            for change in in_force.changes_to(me, sa) {
                let cmd = match change {
                    Injected::Plant(e) => AttackCommand::plant(me, step, &e),
                    Injected::Edge(to, t) => AttackCommand::edge(me, to, step, t),
                };
                wire::send(&ports[l], None, signing.sign(cmd))?;
                in_force.apply(me, &self.graph, change);
            }
        }
        Ok(())
    }
}

/// Runs a script as a registered participant until the coordinator says stop.
fn scripted(
    args: &Args,
    prefix: &str,
    s: &Scenario,
    path: &std::path::Path,
    signing: &Signing,
    stop: &AtomicBool,
) -> Result<ExitCode> {
    let graph = s.graph()?;
    let script = AttackScript::load(path, &graph, s.run.ts_s, s.steps())?;
    let node = wire::create_node(prefix, &wire::agent_node_name(ATTACKER))?;
    let limits = Limits {
        robots: s.robots(),
        delay: s.delay.samples,
    };
    let t0 = Instant::now();
    let joined = wire::await_header(
        &node,
        &limits,
        prefix,
        s.hash(),
        args.join_timeout_s,
        // The attacker holds no coordinator key: it takes the header and ticks as they come
        // (a forged tick can only confuse the attacker itself; the robots verify theirs).
        None,
        &mut wire::ControlRefusals::default(),
        stop,
    )?;
    let header = match joined {
        Joined::Header(h) => h,
        other => return Ok(not_joined(other)),
    };
    let ports = ScriptPorts::open(&node, &limits, s, &script, &graph)?;
    // Wait until every robot listens: what is sent before would be lost.
    if !ports.await_listeners(stop, t0, args.join_timeout_s)? {
        return Ok(ExitCode::from(common::io::exit::INTERRUPTED));
    }
    let ticks = wire::subscriber(&wire::tick_channel(&node, &limits)?, "tick", 0)?;
    let tick_ev = wire::listener(&wire::event_channel(&node, &limits, "tick.ev")?, "tick.ev")?;
    let mut attacker = Scripted::new(&node, &limits, s, &script, header.steps, ports, signing)?;
    let announced = wire::announce(
        &node,
        &limits,
        Role::Attacker,
        ATTACKER,
        s.hash(),
        &signing.key,
    )?;
    tracing::info!(
        "{} events from {} registered",
        script.events.len(),
        path.display()
    );
    let tick_ports = TickPorts {
        prefix,
        coordinator_pid: header.pid,
        ticks: &ticks,
        wake: &tick_ev,
        coordinator: None,
        announced: &announced,
    };
    let mut refused = wire::ControlRefusals::default();
    let followed = wire::follow_ticks(&tick_ports, &mut refused, stop, &mut attacker)?;
    // What the robots did with the commands (not what was sent): their counts in the last
    // snapshot seen.
    attacker.answers.poll(&node)?;
    match attacker.answers.summary() {
        Some(lines) if lines.is_empty() => tracing::info!("no robot got a command"),
        Some(lines) => lines.iter().for_each(|l| tracing::info!("{l}")),
        None => {
            tracing::info!("what the robots did with the commands was not seen (no live snapshot)")
        }
    }
    Ok(match followed {
        Followed::Stopped => ExitCode::SUCCESS,
        Followed::Interrupted => ExitCode::from(common::io::exit::INTERRUPTED),
    })
}

/// The exit code of a join that did not get the header: interrupted, or refused (bad input).
fn not_joined(joined: Joined) -> ExitCode {
    match joined {
        Joined::Refused(why) => {
            tracing::error!("refused: {why}");
            ExitCode::from(EXIT_REFUSED)
        }
        _ => ExitCode::from(common::io::exit::INTERRUPTED),
    }
}

/// The scripted attacker's ports: every robot's injection port, the edges it forges on, the
/// edges it overhears (for replays).
struct ScriptPorts {
    robots: Vec<wire::PublisherOf<AttackCommand>>,
    robot_services: Vec<wire::PubSub<AttackCommand>>,
    forge: Vec<(RobotId, RobotId, wire::PublisherOf<WireSample>)>,
    overhear: Vec<(RobotId, wire::SubscriberOf<WireSample>)>,
    /// Each forged edge's service and the subscribers it needs before the run starts.
    edge_services: Vec<(wire::PubSub<WireSample>, usize)>,
}

impl ScriptPorts {
    fn open(
        node: &wire::IpcNode,
        limits: &Limits,
        s: &Scenario,
        script: &AttackScript,
        graph: &Graph,
    ) -> Result<Self> {
        let mut robots = Vec::new();
        let mut robot_services = Vec::new();
        for l in 0..s.robots() {
            let f = wire::attack_channel(node, limits, RobotId::from_index(l))?;
            robots.push(wire::publisher(&f, "attack")?);
            robot_services.push(f);
        }
        let mut ports = Self {
            robots,
            robot_services,
            forge: Vec::new(),
            overhear: Vec::new(),
            edge_services: Vec::new(),
        };
        for (from, to, replay) in forged_edges(script, graph) {
            let f = wire::edge_channel(node, limits, from, to)?;
            ports.forge.push((from, to, wire::publisher(&f, "edge")?));
            if replay {
                ports.overhear.push((to, wire::subscriber(&f, "edge", 0)?));
            }
            ports.edge_services.push((f, 1 + replay as usize));
        }
        Ok(ports)
    }

    /// Waits until [`ScriptPorts::listened_to`]; false if `stop` came first, an error after
    /// `timeout_s` from `t0`.
    fn await_listeners(&self, stop: &AtomicBool, t0: Instant, timeout_s: f64) -> Result<bool> {
        while !self.listened_to() {
            if stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            if t0.elapsed().as_secs_f64() > timeout_s {
                bail!("the robots did not open their ports within {timeout_s} s");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(true)
    }

    /// True once every robot listens on its injection port and every forged edge has its
    /// receiver (and, for replays, this attacker) subscribed.
    fn listened_to(&self) -> bool {
        self.robot_services
            .iter()
            .all(|f| wire::subscriber_count(f) >= 1)
            && self
                .edge_services
                .iter()
                .all(|(f, n)| wire::subscriber_count(f) >= *n)
    }
}

/// The edges an outsider forges on (`from`, `to`, whether it replays there).
fn forged_edges(script: &AttackScript, graph: &Graph) -> Vec<(RobotId, RobotId, bool)> {
    use common::security::attack::{Attack, MessageAttack};
    let mut edges: Vec<(RobotId, RobotId, bool)> = Vec::new();
    for e in &script.events {
        let replay = match e.attack {
            Attack::Message(MessageAttack::Spoof { .. }) => false,
            Attack::Message(MessageAttack::Replay { .. }) => true,
            _ => continue,
        };
        let receivers = e
            .receiver
            .map_or_else(|| graph.out_neighbours(e.robot), |r| vec![r]);
        for to in receivers {
            match edges.iter_mut().find(|(f, t, _)| *f == e.robot && *t == to) {
                Some(x) => x.2 |= replay,
                None => edges.push((e.robot, to, replay)),
            }
        }
    }
    edges
}

/// The scripted attacker as a participant: each step it forges what is due on the edges,
/// sends the next step's effects one step ahead, and acknowledges.
struct Scripted<'a> {
    plan: AttackPlan,
    sent: Sent,
    forgeries: Vec<(RobotId, RobotId, Forgery)>,
    outsider: Outsider,
    steps: u64,
    ack: wire::PublisherOf<Telemetry>,
    ack_ev: wire::NotifierPort,
    ports: ScriptPorts,
    signing: &'a Signing,
    /// What the robots did with the commands, as the live snapshots tell it.
    answers: Answers,
    node: &'a wire::IpcNode,
}

impl<'a> Scripted<'a> {
    /// The participant for `script` over `steps` steps, with step 0's effects already sent (so
    /// they are in place when the run starts).
    fn new(
        node: &'a wire::IpcNode,
        limits: &Limits,
        s: &Scenario,
        script: &AttackScript,
        steps: u64,
        ports: ScriptPorts,
        signing: &'a Signing,
    ) -> Result<Self> {
        let graph = s.graph()?;
        let mut attacker = Scripted {
            plan: AttackPlan::new(script, &graph, s.run.ts_s),
            sent: Sent {
                in_force: vec![InForce::default(); s.robots()],
                graph: graph.clone(),
            },
            forgeries: Vec::new(),
            outsider: Outsider::default(),
            steps,
            ack: wire::publisher(&wire::telemetry_channel(node, limits)?, "telemetry")?,
            ack_ev: wire::notifier(
                &wire::event_channel(node, limits, "telemetry.ev")?,
                "telemetry.ev",
            )?,
            ports,
            signing,
            answers: Answers::default(),
            node,
        };
        let first = attacker.plan.step(0);
        attacker
            .sent
            .send(&first, 0, &attacker.ports.robots, signing)?;
        attacker.forgeries = first.forgeries;
        Ok(attacker)
    }
}

impl Participant for Scripted<'_> {
    fn step(&mut self, u: Step) -> Result<()> {
        // What it overheard: every sample up to step u - 1 is surely there by now.
        for (to, sub) in &self.ports.overhear {
            for w in wire::drain(sub)? {
                let x = w.to_sample();
                if x.origin != Origin::Outsider {
                    self.outsider.overhear(*to, x);
                }
            }
        }
        for (from, to, f) in self.forgeries.drain(..) {
            if let Some(x) = self.outsider.forge(from, to, u, f) {
                let (_, _, p) = self
                    .ports
                    .forge
                    .iter()
                    .find(|(a, b, _)| *a == from && *b == to)
                    .expect("a publisher per forged edge");
                wire::send(p, None, WireSample::from_sample(to, &x))?;
            }
        }
        if u.0 + 1 < self.steps {
            let sa = self.plan.step(u.0 + 1);
            self.sent
                .send(&sa, u.0 + 1, &self.ports.robots, self.signing)?;
            self.forgeries = sa.forgeries;
        }
        let ack = wire::sign(Telemetry::ack(u.0, ATTACKER), &self.signing.key);
        wire::send(&self.ack, Some(&self.ack_ev), ack)?;
        self.answers.poll(self.node)?;
        Ok(())
    }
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
