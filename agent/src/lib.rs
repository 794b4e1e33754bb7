//! One robot as its own process: the plant side (true dynamics, sensor, actuator) and the
//! controller side, the same per-robot code as the in-process runner ([`RobotNode`],
//! [`PlantSide`]). Each tick it measures, publishes its sample on every outgoing edge, reads its
//! in-neighbours' edges, computes and applies its command, and reports the step's telemetry, which
//! is also its acknowledgement to the coordinator.

use anyhow::{bail, Context, Result};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::attack::Tamper;
use common::auth::RunKey;
use common::exit::BadInput;
use common::protocol::{
    self, AttackCommand, Injected, Joined, Limits, Role, Telemetry, TickCommand, WireSample,
};
use common::robot::{PlantSide, Rejection, RobotNode, Sender};
use common::scenario::Scenario;
use common::{RobotId, Step};

/// Exit code when the coordinator's header does not match (protocol or scenario): the agent was
/// given the wrong scenario or binary for this run, bad input.
pub const EXIT_REFUSED: u8 = common::exit::BAD_INPUT;

/// One robot of a run.
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Args {
    /// Robot number, 1-based as in the paper.
    #[arg(long)]
    pub id: usize,
    /// The run's iceoryx2 prefix.
    #[arg(long)]
    pub prefix: String,
    /// Scenario file (the run directory's copy).
    #[arg(long)]
    pub scenario: PathBuf,
    /// How long to wait for the coordinator's header.
    #[arg(long, default_value_t = 30.0)]
    pub join_timeout_s: f64,
    /// The run's secret key (32 bytes), for authenticated samples.
    #[arg(long)]
    pub key_file: Option<PathBuf>,
    /// Acknowledge ticks without any plant or control work (for the lockstep benchmark).
    #[arg(long, hide = true)]
    pub echo: bool,
}

/// Runs the agent until the coordinator says stop, a signal arrives, or the coordinator dies.
pub fn run(args: Args) -> Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the signal handler")?;
    }
    let s = Scenario::load(&args.scenario, &[])?;
    if args.id == 0 || args.id > s.robots() {
        bail!(BadInput(format!(
            "--id {} is not a robot of this scenario (1..={})",
            args.id,
            s.robots()
        )));
    }
    let me = RobotId::from_index(args.id - 1);
    let graph = s.graph()?;
    let node = protocol::create_node(&args.prefix, &protocol::agent_node_name(me))?;
    let limits = Limits {
        robots: s.robots(),
        delay: s.delay.samples,
    };

    // Header first: refuse to run with a coordinator of another protocol or scenario.
    let joined = protocol::await_header(
        &node,
        &limits,
        &args.prefix,
        s.hash(),
        args.join_timeout_s,
        &stop,
    )?;
    match joined {
        Joined::Header(_) => {}
        Joined::Interrupted => return Ok(ExitCode::from(common::exit::INTERRUPTED)),
        Joined::Refused(why) => {
            eprintln!("agent {}: refused: {why}", me.number());
            return Ok(ExitCode::from(EXIT_REFUSED));
        }
    }

    let tick_sub = protocol::subscriber(&protocol::tick_channel(&node, &limits)?, "tick", 0)?;
    let tick_listener = protocol::listener(
        &protocol::event_channel(&node, &limits, "tick.ev")?,
        "tick.ev",
    )?;
    let telemetry_pub =
        protocol::publisher(&protocol::telemetry_channel(&node, &limits)?, "telemetry")?;
    let telemetry_ev = protocol::notifier(
        &protocol::event_channel(&node, &limits, "telemetry.ev")?,
        "telemetry.ev",
    )?;
    let mut outgoing = Vec::new();
    for to in graph.out_neighbours(me) {
        outgoing.push((
            to,
            protocol::publisher(&protocol::edge_channel(&node, &limits, me, to)?, "edge")?,
        ));
    }
    let mut incoming = Vec::new();
    for from in graph.in_neighbours(me) {
        incoming.push((
            from,
            protocol::subscriber(
                &protocol::edge_channel(&node, &limits, from, me)?,
                "edge",
                0,
            )?,
        ));
    }
    let attack_sub =
        protocol::subscriber(&protocol::attack_channel(&node, &limits, me)?, "attack", 0)?;
    let report_pub = protocol::report_channel(&node, &limits)?
        .publisher_builder()
        .initial_max_slice_len(protocol::MAX_REPORT_BYTES)
        .create()
        .map_err(|e| anyhow::anyhow!("report publisher: {e:?}"))?;
    let mut injections = [0u64; 2];
    let _announced = protocol::announce(&node, &limits, Role::Agent, me, s.hash())?;

    let key = match &args.key_file {
        Some(path) => {
            let bytes = std::fs::read(path)
                .with_context(|| format!("reading the run key {}", path.display()))?;
            let bytes: [u8; 32] = bytes
                .try_into()
                .map_err(|_| anyhow::anyhow!("{}: a run key is 32 bytes", path.display()))?;
            RunKey::from_bytes(bytes)
        }
        None if s.security.authenticate => {
            bail!("security.authenticate is on: --key-file is needed")
        }
        None => RunKey::from_bytes([0; 32]),
    };
    let mut sender = Sender::new(&s, &graph, me, &key);
    let mut robot = RobotNode::new(&s, &graph, me)
        .with_context(|| format!("building {me}"))?
        .with_key(&s, &key);
    let mut plant = PlantSide::new(&s, me);
    // Attack commands not yet due, and the tamper in force on each outgoing edge.
    let mut commands: Vec<AttackCommand> = Vec::new();
    let mut tamper: Vec<(RobotId, Tamper)> = Vec::new();
    let mut next = 0u64;
    let mut last_tick = Instant::now();
    loop {
        protocol::wait(&tick_listener, Duration::from_millis(100))?;
        if stop.load(Ordering::Relaxed) {
            return Ok(ExitCode::from(common::exit::INTERRUPTED));
        }
        // Drain even after a timeout: a wake-up can be lost.
        let ticks = protocol::drain(&tick_sub)?;
        if ticks.is_empty() {
            if last_tick.elapsed() > protocol::LIVENESS_CHECK {
                last_tick = Instant::now();
                let alive = protocol::coordinator_alive(&args.prefix)?;
                if !alive {
                    bail!("the coordinator is gone (prefix {})", args.prefix);
                }
            }
            continue;
        }
        last_tick = Instant::now();
        for t in ticks {
            if t.command == TickCommand::Stop as u8 {
                return Ok(ExitCode::SUCCESS);
            }
            if t.command == TickCommand::Report as u8 {
                protocol::send_report(
                    &report_pub,
                    &common::runner::node_report(&robot, injections),
                )?;
                continue;
            }
            // Catch up in order (real-time mode can run ahead); the plant advances one sample per step.
            while next <= t.step {
                let u = Step(next);
                let telemetry = if args.echo {
                    Telemetry::ack(u.0, me)
                } else {
                    // The attack-injection port: commands due by this step, in the order sent,
                    // applied before the sensor reads.
                    commands.extend(protocol::drain(&attack_sub)?);
                    let (due, later): (Vec<_>, Vec<_>) =
                        commands.drain(..).partition(|c| c.step <= u.0);
                    commands = later;
                    for cmd in due {
                        let ok = cmd.robot == me.0
                            && match cmd.decode() {
                                Some(Injected::Plant(e)) => plant.inject(e),
                                Some(Injected::Edge(to, t)) if graph.hears(to, me) => {
                                    tamper.retain(|(r, _)| *r != to);
                                    tamper.push((to, t));
                                    true
                                }
                                _ => false,
                            };
                        injections[!ok as usize] += 1;
                    }
                    for (from, sub) in &incoming {
                        for w in protocol::drain(sub)? {
                            // The channel is the sender's identity; a payload claiming otherwise is refused.
                            if w.from != from.0 || w.to != me.0 {
                                robot.refuse(Rejection::Misrouted);
                                continue;
                            }
                            robot.offer(w.to_sample());
                        }
                    }
                    let measured = plant.measure();
                    // A denied measurement is neither used nor sent.
                    if let Some(state) = measured {
                        let tamper_of = |to| {
                            tamper
                                .iter()
                                .find(|(r, _)| *r == to)
                                .map_or(Tamper::Keep, |x| x.1)
                        };
                        for (to, sample) in sender.samples(u, state, tamper_of) {
                            let p = &outgoing
                                .iter()
                                .find(|(r, _)| *r == to)
                                .expect("one publisher per out-edge")
                                .1;
                            protocol::send(p, None, WireSample::from_sample(to, &sample))?;
                        }
                    }
                    let out = robot.step(u, measured);
                    Telemetry::from_record(&plant.close_loop(u, me, s.run.ts_s, &out))
                };
                protocol::send(&telemetry_pub, Some(&telemetry_ev), telemetry)?;
                next += 1;
            }
        }
    }
}
