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

use common::auth::RunKey;
use common::protocol::{
    self, Hello, Limits, Role, Telemetry, TickCommand, WireSample, PROTOCOL_VERSION,
};
use common::robot::{NeighbourSample, PlantSide, RobotNode, Sender};
use common::runner::StepRecord;
use common::scenario::Scenario;
use common::{RobotId, State, Step};

/// Exit code when the coordinator's header does not match (protocol or scenario).
pub const EXIT_REFUSED: u8 = 3;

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
        bail!(
            "--id {} is not a robot of this scenario (1..={})",
            args.id,
            s.robots()
        );
    }
    let me = RobotId::from_index(args.id - 1);
    let graph = s.graph()?;
    let node = protocol::create_node(&args.prefix, &protocol::agent_node_name(me))?;
    let limits = Limits {
        robots: s.robots(),
        delay: s.delay.samples,
    };

    // Header first: refuse to run with a coordinator of another protocol or scenario.
    let header_sub = protocol::subscriber(&protocol::header_channel(&node, &limits)?, "header", 1)?;
    let t0 = Instant::now();
    let header = loop {
        if let Some(h) = protocol::drain(&header_sub)?.pop() {
            break h;
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(ExitCode::from(130));
        }
        if t0.elapsed().as_secs_f64() > args.join_timeout_s {
            bail!(
                "no coordinator header after {} s on prefix {}",
                args.join_timeout_s,
                args.prefix
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    if header.protocol != PROTOCOL_VERSION {
        eprintln!(
            "agent {}: refused: coordinator speaks protocol {}, this agent {PROTOCOL_VERSION}",
            me.number(),
            header.protocol
        );
        return Ok(ExitCode::from(EXIT_REFUSED));
    }
    if header.scenario_hash != s.hash() {
        eprintln!(
            "agent {}: refused: scenario hash mismatch (coordinator {:016x}, agent {:016x}): the processes were started with different scenarios",
            me.number(),
            header.scenario_hash,
            s.hash()
        );
        return Ok(ExitCode::from(EXIT_REFUSED));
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
    let hello_pub = protocol::publisher(&protocol::hello_channel(&node, &limits)?, "hello")?;
    let hello_ev = protocol::notifier(
        &protocol::event_channel(&node, &limits, "hello.ev")?,
        "hello.ev",
    )?;
    let hello = Hello {
        protocol: PROTOCOL_VERSION,
        role: Role::Agent as u8,
        robot: me.0,
        scenario_hash: s.hash(),
        pid: std::process::id(),
    };
    protocol::send(&hello_pub, Some(&hello_ev), hello)?;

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
    let mut next = 0u64;
    let mut last_tick = Instant::now();
    loop {
        protocol::wait(&tick_listener, Duration::from_millis(100))?;
        if stop.load(Ordering::Relaxed) {
            return Ok(ExitCode::from(130));
        }
        // Drain even after a timeout: a wake-up can be lost.
        let ticks = protocol::drain(&tick_sub)?;
        if ticks.is_empty() {
            if last_tick.elapsed() > Duration::from_secs(1) {
                last_tick = Instant::now();
                let alive = protocol::list_nodes(&args.prefix)?
                    .iter()
                    .any(|(n, a)| n == "coordinator" && *a);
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
                    echo_telemetry(u, me)
                } else {
                    // The plant side's injection port: applied before the sensor reads.
                    for cmd in protocol::drain(&attack_sub)? {
                        let ok = cmd.robot == me.0 && plant.inject(cmd.injection());
                        injections[!ok as usize] += 1;
                    }
                    for (from, sub) in &incoming {
                        for w in protocol::drain(sub)? {
                            // The channel is the sender's identity; a payload claiming otherwise is refused.
                            if w.from != from.0 || w.to != me.0 {
                                robot.refuse(common::robot::Rejection::Misrouted);
                                continue;
                            }
                            let _ = robot.receive(NeighbourSample {
                                from: *from,
                                step: Step(w.step),
                                state: State::new(w.state[0], w.state[1]),
                                seq: w.seq,
                                tag: w.tag,
                            });
                        }
                    }
                    let measured = plant.measure();
                    // A denied measurement is neither used nor sent.
                    if let Some(state) = measured {
                        for ((to, sample), (_, p)) in
                            sender.samples(u, state).into_iter().zip(&outgoing)
                        {
                            let wire = WireSample {
                                from: me.0,
                                to: to.0,
                                seq: sample.seq,
                                step: u.0,
                                state: [state[0], state[1]],
                                tag: sample.tag,
                            };
                            protocol::send(p, None, wire)?;
                        }
                    }
                    let truth = plant.true_state();
                    let out = robot.step(u, measured);
                    plant.actuate(out.control.v);
                    Telemetry::from_record(&StepRecord::new(u, me, s.run.ts_s, truth, &out))
                };
                protocol::send(&telemetry_pub, Some(&telemetry_ev), telemetry)?;
                next += 1;
            }
        }
    }
}

fn echo_telemetry(u: Step, me: RobotId) -> Telemetry {
    Telemetry {
        step: u.0,
        robot: me.0,
        mpc: common::mpc::MpcStatus::NotMpc as u8,
        solve_attempted: 0,
        solve_ok: 0,
        flags: 0,
        solve_us: 0,
        solve_iterations: 0,
        state: [0.0; 2],
        measured: [0.0; 2],
        input: [0.0; 3],
        d: [0.0; 2],
        model: [0.0; 3],
    }
}
