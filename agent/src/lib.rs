//! One robot as its own process: the plant side (true dynamics, sensor, actuator) and the
//! controller side, the same per-robot step as the in-process runner ([`Robot::sense`],
//! [`Robot::act`]). Each tick it measures, publishes its sample on every outgoing edge, reads its
//! in-neighbours' edges, computes and applies its command, and reports the step's telemetry, which
//! is also its acknowledgement to the coordinator.

use anyhow::{bail, Context, Result};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

use common::io::exit::BadInput;
use common::io::scenario::Scenario;
use common::math::graph::Graph;
use common::security::attack::InForce;
use common::security::auth::{ControlKey, RunKey, Signer};
use common::security::sample::Rejection;
use common::sim::robot::Robot;
use common::trace::{Injections, StepSpan};
use common::{RobotId, Step};
use wire::{
    self, AttackCommand, ControlRefusals, Followed, Joined, Limits, Participant, Refusals, Role,
    Telemetry, TickPorts, WireSample,
};

/// Exit code when the coordinator's header does not match (protocol or scenario): the agent was
/// given the wrong scenario or binary for this run, bad input.
pub const EXIT_REFUSED: u8 = common::io::exit::BAD_INPUT;

/// One robot of a run.
#[derive(Debug, Clone, PartialEq, Parser)]
#[command(version, about, after_help = common::io::exit::HELP)]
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
    /// The run's secret key (32 bytes): signs this robot's control messages and, with
    /// `security.authenticate`, its samples; verifies the coordinator's and the attacker's.
    #[arg(long)]
    pub key_file: PathBuf,
    /// Acknowledge ticks without any plant or control work (for the lockstep benchmark).
    #[arg(long, hide = true)]
    pub echo: bool,
    /// The process that stands for the coordinator on this host, watched for its liveness
    /// instead of the header's pid: the bridge, on a host other than the coordinator's (whose
    /// pids mean nothing here).
    #[arg(long, value_name = "PID")]
    pub coordinator_pid: Option<u32>,
}

/// Runs the agent until the coordinator says stop, a signal arrives, or the coordinator dies.
impl Args {
    /// Its command line: what [`Args::parse_from`] reads back into the same value.
    pub fn to_args(&self) -> Vec<String> {
        wire::ArgList::new()
            .value("--id", self.id)
            .value("--prefix", &self.prefix)
            .path("--scenario", &self.scenario)
            .value("--join-timeout-s", self.join_timeout_s)
            .path("--key-file", &self.key_file)
            .switch("--echo", self.echo)
            .option("--coordinator-pid", self.coordinator_pid)
            .into_vec()
    }
}

pub fn run(args: Args) -> Result<ExitCode> {
    let stop = wire::stop_on_signals()?;
    let s = Scenario::load(&args.scenario, &[])?;
    if args.id == 0 || args.id > s.robots() {
        bail!(BadInput(format!(
            "--id {} is not a robot of this scenario (1..={})",
            args.id,
            s.robots()
        )));
    }
    let me = RobotId::from_index(args.id - 1);
    let node = wire::create_node(&args.prefix, &wire::agent_node_name(me))?;
    let limits = Limits {
        robots: s.robots(),
        delay: s.delay.samples,
    };

    let key = RunKey::from_bytes(common::io::keys::read(&args.key_file)?);
    let coordinator_key = key.control_key(Signer::Coordinator);
    let mut refused = ControlRefusals::default();

    // Header first: refuse to run with a coordinator of another protocol or scenario.
    let joined = wire::await_header(
        &node,
        &limits,
        &args.prefix,
        s.hash(),
        args.join_timeout_s,
        Some(&coordinator_key),
        &mut refused,
        &stop,
    )?;
    let header = match joined {
        Joined::Header(h) => h,
        Joined::Interrupted => return Ok(ExitCode::from(common::io::exit::INTERRUPTED)),
        Joined::Refused(why) => {
            tracing::error!("robot {}: refused: {why}", me.number());
            return Ok(ExitCode::from(EXIT_REFUSED));
        }
    };

    let tick_sub = wire::subscriber(&wire::tick_channel(&node, &limits)?, "tick", 0)?;
    let tick_listener =
        wire::listener(&wire::event_channel(&node, &limits, "tick.ev")?, "tick.ev")?;
    let mut agent = Agent::open(&node, &limits, &s, me, &key, args.echo)?;
    // Connected before the hello, so that the run's first round does not pay for them.
    agent.connect(&stop)?;
    wire::update_connections(&tick_sub)?;
    let announced = wire::announce(&node, &limits, Role::Agent, me, s.hash(), &agent.key)?;
    let ticks = TickPorts {
        prefix: &args.prefix,
        coordinator_pid: args.coordinator_pid.unwrap_or(header.pid),
        ticks: &tick_sub,
        wake: &tick_listener,
        coordinator: Some(&coordinator_key),
        announced: &announced,
    };
    Ok(
        match wire::follow_ticks(&ticks, &mut refused, &stop, &mut agent)? {
            Followed::Stopped => ExitCode::SUCCESS,
            Followed::Interrupted => ExitCode::from(common::io::exit::INTERRUPTED),
        },
    )
}

/// One robot on the wire: its plant and controller sides, its edges, its injection port and
/// its channels to the coordinator.
struct Agent {
    me: RobotId,
    graph: Graph,
    /// The robot; none for an echo agent, which acknowledges without any plant or control
    /// work (the lockstep benchmark, which should not pay for building controllers either).
    robot: Option<Robot>,
    port: InjectionPort,
    incoming: Vec<(RobotId, wire::SubscriberOf<WireSample>)>,
    outgoing: Vec<(RobotId, wire::PublisherOf<WireSample>)>,
    /// Each edge's service and whether it is outgoing (to see whether the other end is open).
    edges: Vec<(wire::PubSub<WireSample>, bool)>,
    attacks: wire::SubscriberOf<AttackCommand>,
    telemetry: wire::PublisherOf<Telemetry>,
    telemetry_ev: wire::NotifierPort,
    report: wire::ReportPublisher,
    /// This robot's control key (signs its acknowledgements and report).
    key: ControlKey,
}

impl Agent {
    /// Robot `me` of `s`, with its ports opened on `node`.
    fn open(
        node: &wire::IpcNode,
        limits: &Limits,
        s: &Scenario,
        me: RobotId,
        key: &RunKey,
        echo: bool,
    ) -> Result<Self> {
        let graph = s.graph()?;
        let mut outgoing = Vec::new();
        let mut edges = Vec::new();
        for to in graph.out_neighbours(me) {
            let f = wire::edge_channel(node, limits, me, to)?;
            outgoing.push((to, wire::publisher(&f, "edge")?));
            edges.push((f, true));
        }
        let mut incoming = Vec::new();
        for from in graph.in_neighbours(me) {
            let f = wire::edge_channel(node, limits, from, me)?;
            incoming.push((from, wire::subscriber(&f, "edge", 0)?));
            edges.push((f, false));
        }
        let report = wire::report_publisher(&wire::report_channel(node, limits)?)?;
        let robot = if echo {
            None
        } else {
            Some(
                Robot::new(&s.robot_params(me), &s.plant_params(me), &graph, key)
                    .with_context(|| format!("building {me}"))?,
            )
        };
        Ok(Self {
            me,
            robot,
            port: InjectionPort::new(key.control_key(Signer::Attacker)),
            incoming,
            outgoing,
            edges,
            attacks: wire::subscriber(&wire::attack_channel(node, limits, me)?, "attack", 0)?,
            telemetry: wire::publisher(&wire::telemetry_channel(node, limits)?, "telemetry")?,
            telemetry_ev: wire::notifier(
                &wire::event_channel(node, limits, "telemetry.ev")?,
                "telemetry.ev",
            )?,
            report,
            key: key.control_key(Signer::Robot(me)),
            graph,
        })
    }

    /// Connects this robot's ports to their other ends: waits (at most [`PEER_WAIT`], or until a
    /// signal) until each out-edge has its subscriber and each in-edge its publisher, that is
    /// until its neighbours have opened their ports, then connects every port (iceoryx2 would
    /// otherwise connect them at the first send or receive). After the wait, whatever is
    /// missing connects lazily, as before.
    fn connect(&self, stop: &std::sync::atomic::AtomicBool) -> Result<()> {
        let t0 = std::time::Instant::now();
        let missing = || {
            self.edges.iter().any(|(f, outgoing)| {
                if *outgoing {
                    wire::subscriber_count(f) == 0
                } else {
                    wire::publisher_count(f) == 0
                }
            })
        };
        while missing() {
            if t0.elapsed() > PEER_WAIT || stop.load(std::sync::atomic::Ordering::Relaxed) {
                tracing::debug!(
                    "robot {}: some neighbours have not opened their edges",
                    self.me.number()
                );
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        for (_, p) in &self.outgoing {
            wire::update_connections(p)?;
        }
        for (_, sub) in &self.incoming {
            wire::update_connections(sub)?;
        }
        wire::update_connections(&self.telemetry)?;
        wire::update_connections(&self.telemetry_ev)?;
        Ok(())
    }

    /// The robot's step `u` on the wire (the same step as in-process: [`Robot::sense`], the
    /// exchange, [`Robot::act`]); its row is the telemetry. An echo agent only acknowledges.
    fn robot_step(&mut self, u: Step) -> Result<Telemetry> {
        let Some(robot) = self.robot.as_mut() else {
            return Ok(Telemetry::ack(u.0, self.me));
        };
        // The attack-injection port: commands due by this step, in the order sent, applied
        // before the sensor reads.
        self.port.receive(wire::drain(&self.attacks)?);
        let me = self.me;
        self.port.apply_due(u, me, &self.graph, &mut robot.attacks);
        for (from, sub) in &self.incoming {
            for w in wire::drain(sub)? {
                // The channel is the sender's identity; a payload claiming otherwise is refused.
                if w.from != from.0 || w.to != me.0 {
                    robot.node.refuse(Rejection::Misrouted);
                    continue;
                }
                robot.node.offer(w.to_sample());
            }
        }
        let (measured, samples) = robot.sense(u);
        for (to, sample) in samples {
            let p = &self
                .outgoing
                .iter()
                .find(|(r, _)| *r == to)
                .expect("one publisher per out-edge")
                .1;
            wire::send(p, None, WireSample::from_sample(to, &sample))?;
        }
        let record = robot.act(u, measured);
        tracing::trace!(step = u.0, v = record.v, mpc = ?record.mpc, flags = record.flags);
        Ok(Telemetry::from_record(&record)
            .with_sensed(measured)
            .with_counters(&robot.node.counters()))
    }
}

impl Participant for Agent {
    fn step(&mut self, u: Step) -> Result<()> {
        let telemetry = self.robot_step(u)?.with_commands(self.port.counts());
        let signed = wire::sign(telemetry, &self.key);
        wire::send(&self.telemetry, Some(&self.telemetry_ev), signed)?;
        Ok(())
    }

    fn report(&mut self, refused: &ControlRefusals) -> Result<()> {
        let mut report = match &self.robot {
            Some(robot) => common::sim::runner::node_report(&robot.node, self.port.injections),
            None => common::trace::AgentReport {
                robot: self.me.0,
                counters: Default::default(),
                failed_by_status: Vec::new(),
                dense_fallbacks: 0,
                injections: self.port.injections,
                injection_steps: None,
                control: Default::default(),
            },
        };
        report.injection_steps = self.port.steps;
        report.control = ControlRefusals {
            attack: self.port.refused,
            ..*refused
        };
        wire::send_report(&self.report, &report, &self.key)?;
        Ok(())
    }
}

/// How long an agent waits for its neighbours' edge ports before it announces itself anyway.
pub const PEER_WAIT: std::time::Duration = std::time::Duration::from_secs(5);

/// Most attack commands an agent holds before they are due; more are refused (a flood of
/// far-future commands cannot grow the agent's memory).
pub const MAX_PENDING_COMMANDS: usize = 4096;

/// A robot's attack-injection port: only commands signed with the run's attacker key, each
/// with a sequence number above the last accepted one, are queued until their step.
#[derive(Debug)]
pub struct InjectionPort {
    key: ControlKey,
    pending: Vec<AttackCommand>,
    last_seq: u64,
    /// Commands applied and refused at application (malformed, or not for this robot).
    pub injections: Injections,
    /// First and last step a command was applied at.
    pub steps: Option<StepSpan>,
    /// Commands refused on arrival: forged, replayed, over the queue's limit (malformed).
    pub refused: Refusals,
}

impl InjectionPort {
    /// A port that accepts commands signed with `attacker` (the run's attacker key).
    pub fn new(attacker: ControlKey) -> Self {
        Self {
            key: attacker,
            pending: Vec::new(),
            last_seq: 0,
            injections: Injections::default(),
            steps: None,
            refused: Refusals::default(),
        }
    }

    /// Takes what arrived: authentic, fresh commands are queued; the rest counted.
    pub fn receive(&mut self, commands: impl IntoIterator<Item = AttackCommand>) {
        for c in commands {
            if !wire::verify(&c, &self.key) {
                self.refused.forged += 1;
            } else if c.seq <= self.last_seq {
                self.refused.replayed += 1;
            } else if self.pending.len() >= MAX_PENDING_COMMANDS {
                self.refused.malformed += 1;
            } else {
                self.last_seq = c.seq;
                self.pending.push(c);
            }
        }
    }

    /// What the port did with the commands so far, as the telemetry carries it.
    pub fn counts(&self) -> wire::CommandCounts {
        wire::CommandCounts::of(self.injections, &self.refused)
    }

    /// The queued commands due by step `u`, in the order sent.
    pub fn due(&mut self, u: Step) -> Vec<AttackCommand> {
        let (due, later): (Vec<_>, Vec<_>) = self.pending.drain(..).partition(|c| c.step <= u.0);
        self.pending = later;
        due
    }

    /// Applies robot `me`'s commands due by step `u`, in the order sent, to what is in force
    /// on it ([`InForce::apply`]: a finite plant effect, a tamper on an edge of `graph` it
    /// sends on); anything else (another robot's, malformed, non-finite) is refused and counted.
    pub fn apply_due(
        &mut self,
        u: Step,
        me: RobotId,
        graph: &common::math::graph::Graph,
        attacks: &mut InForce,
    ) {
        for cmd in self.due(u) {
            let ok = cmd.robot == me.0
                && cmd
                    .decode()
                    .is_some_and(|change| attacks.apply(me, graph, change));
            self.applied(u, ok);
        }
    }

    /// Counts a due command as applied (`ok`) or refused at step `u`.
    fn applied(&mut self, u: Step, ok: bool) {
        self.injections.count(ok);
        if ok {
            self.steps = Some(self.steps.map_or(StepSpan::at(u.0), |s| s.through(u.0)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::security::attack::Tamper;

    #[test]
    fn args_round_trip_through_the_command_line() {
        let mut a = Args {
            id: 3,
            prefix: "sc_run_7".into(),
            scenario: "runs/a b/scenario.toml".into(),
            join_timeout_s: 12.5,
            key_file: "runs/a b/keys/run.key".into(),
            echo: false,
            coordinator_pid: None,
        };
        let back = |a: &Args| Args::parse_from(std::iter::once("agent".into()).chain(a.to_args()));
        assert_eq!(back(&a), a);
        a.echo = true;
        a.coordinator_pid = Some(4242);
        assert_eq!(back(&a), a);
    }
    use common::security::attack::PlantEffect;

    /// splitmix64.
    fn rng(state: &mut u64) -> u64 {
        *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn random_command(r: &mut u64) -> AttackCommand {
        let mut c = AttackCommand::plant(RobotId(rng(r) as u16 % 6), 0, &PlantEffect::default());
        c.receiver = rng(r) as u16;
        c.target = (rng(r) % 4) as u8;
        c.mode = (rng(r) % 8) as u8;
        c.lag = (rng(r) % 300) as u32;
        c.step = rng(r) % 50;
        c.value = [f64::from_bits(rng(r)), (rng(r) as i64 as f64) / 1e18];
        c.sensor_scale = f64::from_bits(rng(r));
        c.actuator_bias = (rng(r) as i64 as f64) / 1e16;
        c.seq = rng(r);
        c.tag = [rng(r) as u8; 32];
        c
    }

    /// 1e6 commands at the injection port, through to the plant side and the edge tampers, as
    /// the agent's loop applies them: unsigned ones never pass, signed ones with any field
    /// values never panic and never leave a non-finite effect.
    #[test]
    fn the_injection_port_survives_a_million_random_commands() {
        let s = Scenario::paper();
        let graph = s.graph().unwrap();
        let run = RunKey::from_seed(8);
        let attacker = run.control_key(Signer::Attacker);
        let me = RobotId(3);
        let mut port = InjectionPort::new(attacker.clone());
        let mut attacks = InForce::default();
        let mut r = 11u64;
        let mut seq = 0u64;
        for k in 0..1_000_000u64 {
            let mut c = random_command(&mut r);
            if k % 2 == 1 {
                // Authentic: the attacker's key, a growing sequence (sometimes a replay).
                seq += 1;
                c.seq = if k % 10 == 1 { seq / 2 } else { seq };
                c = wire::sign(c, &attacker);
            }
            port.receive([c]);
            port.apply_due(Step(k / 20), me, &graph, &mut attacks);
            assert!(attacks.plant().is_finite());
        }
        // Every unsigned one refused as forged; the replays as replayed.
        assert_eq!(port.refused.forged, 500_000, "{:?}", port.refused);
        assert!(port.refused.replayed > 0);
        assert!(
            port.injections.applied > 0 && port.injections.refused > 0,
            "{:?}",
            port.injections
        );
        // Robot 4 sends to robots 1, 2, 3 only (graph 93): it hears nobody, so no change can
        // have set a tamper towards itself.
        assert_eq!(attacks.tamper(me), Tamper::Keep);
    }
}
