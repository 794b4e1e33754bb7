//! Attack models of section 3 (eqs. 12-16) and the per-step plan of a script (scripts are
//! read by [`crate::io::script`], against its catalogue of kinds).
//!
//! The models are pure: given the step, the time and the true value, they return what the
//! sensor reports (eq. 14; `None` when the sample is denied) or what the actuator applies
//! (eq. 15). Random attacks draw from their own seeded generator (xoshiro256++), once per step
//! inside their window, so a run is reproducible bit for bit in any runtime.
//!

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::math::graph::Graph;
use crate::security::auth;
use crate::security::sample::{NeighbourSample, Origin};
use crate::{RobotId, State, Step};
use std::collections::VecDeque;

/// When an attack is active: steps `from <= u < to`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Window {
    /// First step.
    pub from: u64,
    /// First step after the window (`None`: to the end).
    pub to: Option<u64>,
}

impl Window {
    /// True if step `u` is inside.
    pub fn contains(&self, u: u64) -> bool {
        u >= self.from && self.to.is_none_or(|t| u < t)
    }
}

/// What an attack does to the plant side of one robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PlantAttack {
    /// `y = a + bias` (false data injection, eq. 14).
    SensorBias {
        /// Added to `[position, velocity]`.
        bias: [f64; 2],
    },
    /// `y = a + slope (t - t_from)`: a drift that starts at zero.
    SensorRamp {
        /// Per second.
        slope: [f64; 2],
    },
    /// `y = factor a`.
    SensorScale {
        /// Factor.
        factor: f64,
    },
    /// `y = a + N(0, std^2)` per component.
    SensorNoise {
        /// Standard deviations.
        std: [f64; 2],
        /// Seed.
        seed: u64,
    },
    /// The measurement is denied with probability `probability` each step (1 = always).
    SensorDos {
        /// Drop probability in [0, 1].
        probability: f64,
        /// Seed.
        seed: u64,
    },
    /// `v~ = v + bias` (eq. 15).
    ActuatorBias {
        /// Added to the command.
        bias: f64,
    },
    /// `v~ = v + amplitude sin(freq (t - t_from))`.
    ActuatorSine {
        /// Amplitude.
        amplitude: f64,
        /// Angular frequency (rad/s).
        freq_rad_s: f64,
    },
    /// `v~ = v + N(0, std^2)`.
    ActuatorNoise {
        /// Standard deviation.
        std: f64,
        /// Seed.
        seed: u64,
    },
}

/// What an attack does to the messages of one robot (the Byzantine and network attacks of
/// section 3). `robot` of the event is the sender; `receiver` narrows it to one edge.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MessageAttack {
    /// Link denial of service: each sample on the edge is lost with `probability`.
    LinkDos {
        /// Drop probability in [0, 1].
        probability: f64,
        /// Seed.
        seed: u64,
    },
    /// Outsider: a sample forged under the sender's identity, claiming the next step, with the
    /// outsider's own guess of sequence number and tag (it has no key).
    Spoof {
        /// The forged `[position, velocity]`.
        state: [f64; 2],
    },
    /// Outsider: a genuine sample eavesdropped `lag` steps earlier, re-sent as the next step's
    /// (stale data dressed as fresh; its tag was made for the old step).
    Replay {
        /// Age of the replayed sample in steps (>= 2: the outsider only has what was sent before).
        lag: u32,
    },
    /// Insider: the compromised sender adds `offset` to what it sends (correctly tagged).
    InsiderOffset {
        /// Added to `[position, velocity]`.
        offset: [f64; 2],
    },
    /// Insider: sends random states `N(0, std^2)` instead of its own.
    InsiderRandom {
        /// Standard deviations.
        std: [f64; 2],
        /// Seed.
        seed: u64,
    },
    /// Insider: re-sends its own sample of `lag` steps ago as the current one.
    InsiderReplay {
        /// Age in steps (>= 1).
        lag: u32,
    },
    /// Insider: sends NaN.
    InsiderNan,
    /// Insider: sends +infinity.
    InsiderInf,
    /// Insider: tells different receivers different things, `+offset` to the first, third, ...
    /// out-neighbour and `-offset` to the second, fourth, ... (per-edge channels allow it).
    InsiderEquivocate {
        /// The lie's size.
        offset: [f64; 2],
    },
}

impl PlantAttack {
    /// Adds this attack's effect `since` seconds into its window to `fx` (eqs. 14-15); random
    /// attacks draw from `rng`.
    fn apply(&self, fx: &mut PlantEffect, since: f64, rng: &mut Xoshiro256PlusPlus) {
        match *self {
            PlantAttack::SensorBias { bias } => fx.sensor_bias += State::new(bias[0], bias[1]),
            PlantAttack::SensorRamp { slope } => {
                fx.sensor_bias += State::new(slope[0], slope[1]) * since
            }
            PlantAttack::SensorScale { factor } => {
                fx.sensor_scale *= factor;
                fx.sensor_bias *= factor;
            }
            PlantAttack::SensorNoise { std, .. } => {
                fx.sensor_bias += State::new(std[0] * gaussian(rng), std[1] * gaussian(rng));
            }
            PlantAttack::SensorDos { probability, .. } => {
                // Always draw, so the stream does not depend on other attacks.
                let r: f64 = rng.random();
                fx.sensor_denied |= r < probability;
            }
            PlantAttack::ActuatorBias { bias } => fx.actuator_bias += bias,
            PlantAttack::ActuatorSine {
                amplitude,
                freq_rad_s,
            } => fx.actuator_bias += amplitude * (freq_rad_s * since).sin(),
            PlantAttack::ActuatorNoise { std, .. } => fx.actuator_bias += std * gaussian(rng),
        }
    }
}

impl MessageAttack {
    /// What this attack does to the samples `from` sends to `receivers` this step: tampers
    /// (the sender's, an insider) or forgeries (an outsider's), added to `out`; random attacks
    /// draw from `rng` (a random insider once per step, a link DoS once per edge).
    fn apply(
        &self,
        from: RobotId,
        receivers: &[RobotId],
        rng: &mut Xoshiro256PlusPlus,
        out: &mut StepAttacks,
    ) {
        let m = *self;
        let random = match m {
            MessageAttack::InsiderRandom { std, .. } => {
                Some(State::new(std[0] * gaussian(rng), std[1] * gaussian(rng)))
            }
            _ => None,
        };
        for (k, &to) in receivers.iter().enumerate() {
            let tamper = match m {
                MessageAttack::LinkDos { probability, .. } => {
                    let r: f64 = rng.random();
                    (r < probability).then_some(Tamper::Jam)
                }
                MessageAttack::Spoof { state } => {
                    out.forgeries
                        .push((from, to, Forgery::Spoof(State::new(state[0], state[1]))));
                    None
                }
                MessageAttack::Replay { lag } => {
                    out.forgeries.push((from, to, Forgery::Replay(lag)));
                    None
                }
                MessageAttack::InsiderOffset { offset } => {
                    Some(Tamper::Add(State::new(offset[0], offset[1])))
                }
                MessageAttack::InsiderRandom { .. } => random.map(Tamper::Set),
                MessageAttack::InsiderReplay { lag } => Some(Tamper::Replay(lag)),
                MessageAttack::InsiderNan => Some(Tamper::Set(State::new(f64::NAN, f64::NAN))),
                MessageAttack::InsiderInf => {
                    Some(Tamper::Set(State::new(f64::INFINITY, f64::INFINITY)))
                }
                MessageAttack::InsiderEquivocate { offset } => {
                    let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
                    Some(Tamper::Add(State::new(offset[0], offset[1]) * sign))
                }
            };
            if let Some(t) = tamper {
                out.tamper.push((from, to, t));
            }
        }
    }
}

/// Any attack a script can name.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Attack {
    /// On the plant side: sensor or actuator.
    Plant(PlantAttack),
    /// On the messages.
    Message(MessageAttack),
}

/// What a robot's plant side suffers at one step: the sensor reports `scale a + bias`, or nothing
/// when denied (eq. 14), and the actuator applies `v + actuator_bias` (eq. 15). Every attack on
/// a robot composes into one such affine effect, so it can be computed without the true state
/// (by the attacker process) and applied where the true state lives (the plant side).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantEffect {
    /// Multiplies the true state.
    pub sensor_scale: f64,
    /// Added after the scale: false data `delta_s`.
    pub sensor_bias: State,
    /// No measurement at all this step.
    pub sensor_denied: bool,
    /// Added to the applied command: `delta_a`.
    pub actuator_bias: f64,
}

impl Default for PlantEffect {
    fn default() -> Self {
        Self {
            sensor_scale: 1.0,
            sensor_bias: State::zeros(),
            sensor_denied: false,
            actuator_bias: 0.0,
        }
    }
}

impl PlantEffect {
    /// What the sensor reports for the true state `a`.
    pub fn sensor(&self, a: State) -> Option<State> {
        (!self.sensor_denied).then(|| a * self.sensor_scale + self.sensor_bias)
    }

    /// What the actuator applies for the command `v`.
    pub fn actuator(&self, v: f64) -> f64 {
        v + self.actuator_bias
    }

    /// True if every number is finite (an effect with NaN would corrupt the true plant).
    pub fn is_finite(&self) -> bool {
        self.sensor_bias
            .iter()
            .chain([&self.sensor_scale, &self.actuator_bias])
            .all(|v| v.is_finite())
    }
}

/// What happens to one outgoing sample of a robot on one edge (the sender's side: a jammed link
/// or a compromised sender).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Tamper {
    /// Sent as measured.
    #[default]
    Keep,
    /// Lost on the way.
    Jam,
    /// `state + offset` sent instead.
    Add(State),
    /// This value sent instead (random, NaN, infinity).
    Set(State),
    /// The sender's own sample of `lag` steps ago sent as the current one.
    Replay(u32),
}

/// A sample an outsider puts on an edge at step `u`, claiming step `u + 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Forgery {
    /// A made-up state with a guessed tag.
    Spoof(State),
    /// The genuine sample of step `u + 1 - lag`, re-sent.
    Replay(u32),
}

/// Everything the attacks do at one step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepAttacks {
    /// Per robot (index = robot).
    pub plant: Vec<PlantEffect>,
    /// `(sender, receiver, tamper)` for every edge with something other than [`Tamper::Keep`].
    pub tamper: Vec<(RobotId, RobotId, Tamper)>,
    /// `(impersonated sender, receiver, forgery)`.
    pub forgeries: Vec<(RobotId, RobotId, Forgery)>,
}

impl StepAttacks {
    /// The tamper on edge `from -> to`.
    pub fn tamper(&self, from: RobotId, to: RobotId) -> Tamper {
        self.tamper
            .iter()
            .rev()
            .find(|(f, t, _)| *f == from && *t == to)
            .map_or(Tamper::Keep, |x| x.2)
    }
}

/// One change to what is in force on a robot: what an attack command asks for, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Injected {
    /// Set the plant side's effect.
    Plant(PlantEffect),
    /// Set the tamper on the edge to this receiver.
    Edge(RobotId, Tamper),
}

/// What is in force on one robot: its plant side's effect and the tamper on each edge it sends
/// on. Every runtime changes it through [`InForce::apply`] (the agent's injection port, the
/// in-process runner) and finds the changes a step asks for with [`InForce::changes_to`] (the
/// in-process runner, the attacker process), so what a robot suffers is decided by one code.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InForce {
    plant: PlantEffect,
    /// `(receiver, tamper)`, at most one per receiver; [`Tamper::Keep`] where absent.
    tamper: Vec<(RobotId, Tamper)>,
}

impl InForce {
    /// The plant side's effect.
    pub fn plant(&self) -> PlantEffect {
        self.plant
    }

    /// The tamper on the edge to `to`.
    pub fn tamper(&self, to: RobotId) -> Tamper {
        self.tamper
            .iter()
            .find(|(r, _)| *r == to)
            .map_or(Tamper::Keep, |x| x.1)
    }

    /// Applies one change to robot `me` on `graph`; `false` (nothing changes) for a plant
    /// effect that is not finite (NaN would corrupt the true plant) or a tamper on an edge
    /// `me` does not send on.
    pub fn apply(&mut self, me: RobotId, graph: &Graph, change: Injected) -> bool {
        match change {
            Injected::Plant(e) if e.is_finite() => self.plant = e,
            Injected::Edge(to, t) if graph.hears(to, me) => {
                self.tamper.retain(|(r, _)| *r != to);
                if t != Tamper::Keep {
                    self.tamper.push((to, t));
                }
            }
            _ => return false,
        }
        true
    }

    /// The changes that make what is in force on robot `me` what `step` asks for: the plant
    /// effect if it differs, then each edge whose tamper differs (every edge tampered before
    /// or now, by receiver). A NaN tamper never equals itself: it is asked for again each
    /// step, which is harmless.
    pub fn changes_to(&self, me: RobotId, step: &StepAttacks) -> Vec<Injected> {
        let mut changes = Vec::new();
        let plant = step.plant[me.index()];
        if plant != self.plant {
            changes.push(Injected::Plant(plant));
        }
        let mut receivers: Vec<RobotId> = self
            .tamper
            .iter()
            .map(|(to, _)| *to)
            .chain(step.tamper.iter().filter(|(f, ..)| *f == me).map(|x| x.1))
            .collect();
        receivers.sort();
        receivers.dedup();
        for to in receivers {
            let now = step.tamper(me, to);
            if now != self.tamper(to) {
                changes.push(Injected::Edge(to, now));
            }
        }
        changes
    }
}

/// A standard normal draw (Box-Muller on two uniforms in (0, 1]).
pub fn gaussian(rng: &mut Xoshiro256PlusPlus) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// One scheduled event with its generator and the edges it acts on.
#[derive(Debug, Clone)]
struct Active {
    event: AttackEvent,
    /// Receivers in the sender's out-neighbour order (message attacks).
    receivers: Vec<RobotId>,
    rng: Xoshiro256PlusPlus,
}

/// A script turned into per-step effects, the same in every runtime: the in-process runner
/// applies them directly, the attacker process sends them to the agents one step ahead.
/// Random attacks draw from their own seeded generator once per step inside their window
/// (per edge for link DoS), so a run reproduces bit for bit.
#[derive(Debug, Clone)]
pub struct AttackPlan {
    robots: usize,
    ts_s: f64,
    events: Vec<Active>,
}

impl AttackPlan {
    /// The plan of a script on a graph with sample period `ts_s`.
    pub fn new(script: &AttackScript, graph: &Graph, ts_s: f64) -> Self {
        let events = script
            .events
            .iter()
            .map(|e| {
                let seed = match e.attack {
                    Attack::Plant(PlantAttack::SensorNoise { seed, .. })
                    | Attack::Plant(PlantAttack::SensorDos { seed, .. })
                    | Attack::Plant(PlantAttack::ActuatorNoise { seed, .. })
                    | Attack::Message(MessageAttack::LinkDos { seed, .. })
                    | Attack::Message(MessageAttack::InsiderRandom { seed, .. }) => seed,
                    _ => 0,
                };
                let receivers = match e.receiver {
                    Some(r) => vec![r],
                    None => graph.out_neighbours(e.robot),
                };
                Active {
                    event: *e,
                    receivers,
                    rng: Xoshiro256PlusPlus::seed_from_u64(seed),
                }
            })
            .collect();
        Self {
            robots: graph.robots(),
            ts_s,
            events,
        }
    }

    /// Number of scheduled events.
    pub fn len(&self) -> usize {
        self.events.len()
    }

    /// True if nothing is scheduled.
    pub fn is_empty(&self) -> bool {
        self.events.is_empty()
    }

    /// The effects at step `u`. Call once per step, in order: random attacks advance their
    /// generators. Plant attacks on one robot compose in script order; for message attacks on
    /// the same edge the later event wins.
    pub fn step(&mut self, u: u64) -> StepAttacks {
        let mut out = StepAttacks {
            plant: vec![PlantEffect::default(); self.robots],
            ..StepAttacks::default()
        };
        for a in self.events.iter_mut() {
            let e = &a.event;
            if !e.window.contains(u) {
                continue;
            }
            let since = (u - e.window.from) as f64 * self.ts_s;
            let l = e.robot.index();
            match e.attack {
                Attack::Plant(p) => p.apply(&mut out.plant[l], since, &mut a.rng),
                Attack::Message(m) => m.apply(e.robot, &a.receivers, &mut a.rng, &mut out),
            }
        }
        out
    }
}

/// A scheduled event of a script: which robot, when, what.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AttackEvent {
    /// Target robot (the sender, for message attacks).
    pub robot: RobotId,
    /// For message attacks: only the edge to this robot (default: every out-edge).
    pub receiver: Option<RobotId>,
    /// When.
    pub window: Window,
    /// What.
    pub attack: Attack,
}

impl AttackEvent {
    /// The kind's name as scripts write it (the models' serde tag: `crate::io::script::KINDS`).
    pub fn kind(&self) -> String {
        serde_json::to_value(self.attack)
            .ok()
            .and_then(|v| v.get("kind")?.as_str().map(str::to_string))
            .unwrap_or_default()
    }
}

/// A parsed, validated attack script.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttackScript {
    /// Events in file order.
    pub events: Vec<AttackEvent>,
}

/// Longest replay lag a script may ask for (steps).
pub const MAX_LAG: u32 = 100;

/// The outsider of the attack models: it overhears the edges and forges samples on them
/// ([`Forgery`]), with no key. The in-process runner and the attacker process both use it.
#[derive(Debug, Clone, Default)]
pub struct Outsider {
    heard: Vec<(RobotId, RobotId, VecDeque<NeighbourSample>)>,
}

impl Outsider {
    /// Remembers a sample seen on edge `from -> to` (the last [`MAX_LAG`] + 1 per edge).
    pub fn overhear(&mut self, to: RobotId, x: NeighbourSample) {
        let q = match self
            .heard
            .iter_mut()
            .position(|(f, t, _)| *f == x.from && *t == to)
        {
            Some(i) => &mut self.heard[i].2,
            None => {
                self.heard.push((x.from, to, VecDeque::new()));
                &mut self.heard.last_mut().expect("just pushed").2
            }
        };
        q.push_front(x);
        q.truncate(MAX_LAG as usize + 1);
    }

    /// The sample it puts on edge `from -> to` at step `u`, claiming step `u + 1`; `None` for a
    /// replay of something it never heard.
    pub fn forge(
        &self,
        from: RobotId,
        to: RobotId,
        u: Step,
        f: Forgery,
    ) -> Option<NeighbourSample> {
        let claim = Step(u.0 + 1);
        match f {
            Forgery::Spoof(state) => Some(NeighbourSample {
                from,
                step: claim,
                state,
                seq: 0,
                tag: [0; auth::TAG_LEN],
                origin: Origin::Outsider,
            }),
            Forgery::Replay(lag) => {
                let want = claim.0.checked_sub(lag as u64)?;
                let (_, _, q) = self.heard.iter().find(|(f, t, _)| *f == from && *t == to)?;
                // The newest sample it heard of a step no later than the one it wants.
                let old = q
                    .iter()
                    .filter(|x| x.step.0 <= want)
                    .max_by_key(|x| x.step)?;
                Some(NeighbourSample {
                    step: claim,
                    origin: Origin::Outsider,
                    ..*old
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 0.05;

    /// A plan with one plant attack on robot 1, read step by step.
    struct One(AttackPlan);

    impl One {
        fn sensor(&mut self, u: u64, a: State) -> Option<State> {
            self.0.step(u).plant[0].sensor(a)
        }
        fn actuator(&mut self, u: u64, v: f64) -> f64 {
            self.0.step(u).plant[0].actuator(v)
        }
    }

    fn script(
        robot: u16,
        receiver: Option<u16>,
        from: u64,
        to: Option<u64>,
        attack: Attack,
    ) -> AttackScript {
        AttackScript {
            events: vec![AttackEvent {
                robot: RobotId(robot),
                receiver: receiver.map(RobotId),
                window: Window { from, to },
                attack,
            }],
        }
    }

    fn one(attack: PlantAttack, from: u64, to: Option<u64>) -> One {
        let s = script(0, None, from, to, Attack::Plant(attack));
        One(AttackPlan::new(&s, &Graph::paper(), TS))
    }

    #[test]
    fn sensor_models_by_hand() {
        let a = State::new(1.0, -2.0);
        let mut bias = one(PlantAttack::SensorBias { bias: [2.0, 0.5] }, 10, Some(20));
        assert_eq!(bias.sensor(9, a), Some(a));
        assert_eq!(bias.sensor(10, a), Some(State::new(3.0, -1.5)));
        assert_eq!(bias.sensor(20, a), Some(a));
        // Ramp: slope 1 per second, 4 steps (0.2 s) into the window -> +0.2.
        let mut ramp = one(PlantAttack::SensorRamp { slope: [1.0, 0.0] }, 10, None);
        let y = ramp.sensor(14, a).unwrap();
        assert!((y[0] - 1.2).abs() < 1e-12 && y[1] == -2.0);
        let mut scale = one(PlantAttack::SensorScale { factor: -1.0 }, 0, None);
        assert_eq!(scale.sensor(0, a), Some(-a));
        let mut dos = one(
            PlantAttack::SensorDos {
                probability: 1.0,
                seed: 1,
            },
            5,
            Some(6),
        );
        assert_eq!(dos.sensor(5, a), None);
        assert_eq!(dos.sensor(6, a), Some(a));
    }

    #[test]
    fn actuator_models_by_hand() {
        let mut bias = one(PlantAttack::ActuatorBias { bias: 30.0 }, 0, None);
        assert_eq!(bias.actuator(3, 5.0), 35.0);
        // Sine: amplitude 10, 2 rad/s, 5 steps = 0.25 s in: 10 sin(0.5) = 4.794255.
        let mut sine = one(
            PlantAttack::ActuatorSine {
                amplitude: 10.0,
                freq_rad_s: 2.0,
            },
            100,
            None,
        );
        assert!((sine.actuator(105, 0.0) - 10.0 * 0.5f64.sin()).abs() < 1e-12);
        assert_eq!(sine.actuator(99, 1.0), 1.0);
    }

    #[test]
    fn random_attacks_are_seeded_and_have_the_right_statistics() {
        let run = |seed| {
            let mut n = one(
                PlantAttack::SensorNoise {
                    std: [0.5, 0.0],
                    seed,
                },
                0,
                None,
            );
            (0..20_000)
                .map(|u| n.sensor(u, State::zeros()).unwrap()[0])
                .collect::<Vec<f64>>()
        };
        let a = run(7);
        assert_eq!(a, run(7), "same seed, same stream");
        assert_ne!(a, run(8));
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        let sd = (a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
        // 20000 draws: the mean's standard error is 0.5 / sqrt(20000) = 0.0035.
        assert!(mean.abs() < 0.02, "mean {mean}");
        assert!((sd - 0.5).abs() < 0.02, "sd {sd}");
        let mut dos = one(
            PlantAttack::SensorDos {
                probability: 0.3,
                seed: 3,
            },
            0,
            None,
        );
        let dropped = (0..20_000)
            .filter(|&u| dos.sensor(u, State::zeros()).is_none())
            .count();
        assert!(
            (dropped as f64 / 20_000.0 - 0.3).abs() < 0.02,
            "dropped {dropped}"
        );
    }

    #[test]
    fn message_attacks_by_hand() {
        let g = Graph::paper(); // robot 4 (index 3) sends to robots 1, 2, 3
        let plan = |attack, receiver| {
            AttackPlan::new(
                &script(3, receiver, 10, Some(20), Attack::Message(attack)),
                &g,
                TS,
            )
        };
        // Equivocation: +offset to the first and third out-neighbour, -offset to the second.
        let mut p = plan(
            MessageAttack::InsiderEquivocate { offset: [1.0, 0.5] },
            None,
        );
        assert!(p.step(9).tamper.is_empty());
        let sa = p.step(10);
        let plus = Tamper::Add(State::new(1.0, 0.5));
        let minus = Tamper::Add(State::new(-1.0, -0.5));
        assert_eq!(
            [0, 1, 2].map(|to| sa.tamper(RobotId(3), RobotId(to))),
            [plus, minus, plus]
        );
        assert_eq!(sa.tamper(RobotId(2), RobotId(0)), Tamper::Keep);
        // A spoof on one edge is a forgery there and nothing else.
        let mut p = plan(MessageAttack::Spoof { state: [3.0, 0.0] }, Some(2));
        let sa = p.step(12);
        assert_eq!(
            sa.forgeries,
            vec![(RobotId(3), RobotId(2), Forgery::Spoof(State::new(3.0, 0.0)))]
        );
        assert!(sa.tamper.is_empty() && sa.plant.iter().all(|e| *e == PlantEffect::default()));
        // NaN and infinity are what the insider sends.
        let mut p = plan(MessageAttack::InsiderNan, Some(0));
        assert!(
            matches!(p.step(10).tamper(RobotId(3), RobotId(0)), Tamper::Set(x) if x[0].is_nan())
        );
        // Link DoS drops each sample with its probability, independently per edge.
        let mut p = AttackPlan::new(
            &script(
                3,
                None,
                0,
                None,
                Attack::Message(MessageAttack::LinkDos {
                    probability: 0.3,
                    seed: 5,
                }),
            ),
            &g,
            TS,
        );
        let mut jammed = [0usize; 3];
        for u in 0..10_000 {
            let sa = p.step(u);
            for (to, n) in jammed.iter_mut().enumerate() {
                *n += (sa.tamper(RobotId(3), RobotId(to as u16)) == Tamper::Jam) as usize;
            }
        }
        for n in jammed {
            assert!((n as f64 / 10_000.0 - 0.3).abs() < 0.02, "{jammed:?}");
        }
        // Plant effects compose: scale then bias is y = 2 (a) + 1.
        let two = AttackScript {
            events: vec![
                AttackEvent {
                    robot: RobotId(0),
                    receiver: None,
                    window: Window { from: 0, to: None },
                    attack: Attack::Plant(PlantAttack::SensorScale { factor: 2.0 }),
                },
                AttackEvent {
                    robot: RobotId(0),
                    receiver: None,
                    window: Window { from: 0, to: None },
                    attack: Attack::Plant(PlantAttack::SensorBias { bias: [1.0, 0.0] }),
                },
            ],
        };
        let e = AttackPlan::new(&two, &g, TS).step(0).plant[0];
        assert_eq!(e.sensor(State::new(3.0, 1.0)), Some(State::new(7.0, 2.0)));
    }
}
