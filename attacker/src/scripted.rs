//! A script as a registered participant: joins before the run starts, sends every robot's attack
//! effects one step ahead, forges an outsider's samples on the edges, and acknowledges each tick.

use anyhow::{bail, Result};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::io::scenario::Scenario;
use common::math::graph::Graph;
use common::security::attack::Outsider;
use common::security::attack::{AttackPlan, AttackScript, Forgery, InForce, Injected, StepAttacks};
use common::security::sample::Origin;
use common::{RobotId, Step};
use wire::{
    self, AttackCommand, Followed, Joined, Limits, Participant, Role, Telemetry, TickPorts,
    WireSample, ATTACKER,
};

use crate::answers::Answers;
use crate::{Args, Signing, EXIT_REFUSED};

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
pub(crate) fn scripted(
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
