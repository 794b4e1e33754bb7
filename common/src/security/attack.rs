//! Attack models of section 3 (eqs. 12-16) and attack scripts.
//!
//! The models are pure: given the step, the time and the true value, they return what the
//! sensor reports (eq. 14; `None` when the sample is denied) or what the actuator applies
//! (eq. 15). Random attacks draw from their own seeded generator (xoshiro256++), once per step
//! inside their window, so a run is reproducible bit for bit in any runtime.
//!
//! A script is a TOML file of `[[event]]` tables:
//!
//! ```toml
//! [[event]]
//! kind = "sensor_bias"   # see AttackKind
//! robot = 2              # 1-based, as in the paper
//! from = "8s"            # a time with unit ("8s", "250ms") or a step number (160)
//! to = "12s"             # optional: open-ended without it
//! bias = [2.0, 0.0]
//! ```
//!
//! Every kind names the fields it needs; a missing, extra or invalid field is an error that
//! names the event, the field and the line.

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::io::tomlspan::{line_of, Seg};
use crate::math::graph::Graph;
use crate::{RobotId, State};

/// Errors loading a script.
#[derive(Debug, Error)]
pub enum AttackError {
    /// The file could not be read.
    #[error("{path}: {cause}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        cause: std::io::Error,
    },
    /// TOML syntax or types.
    #[error("{origin}: {message}")]
    Parse {
        /// File name.
        origin: String,
        /// toml's message.
        message: String,
    },
    /// A value that parses but is not valid.
    #[error("{origin}{}: event[{event}].{field}: {reason}", .line.map(|l| format!(":{l}")).unwrap_or_default())]
    Invalid {
        /// File name.
        origin: String,
        /// Line, when known.
        line: Option<usize>,
        /// 0-based event index.
        event: usize,
        /// Field name.
        field: String,
        /// What is wrong.
        reason: String,
    },
}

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
                Attack::Plant(p) => {
                    let fx = &mut out.plant[l];
                    match p {
                        PlantAttack::SensorBias { bias } => {
                            fx.sensor_bias += State::new(bias[0], bias[1])
                        }
                        PlantAttack::SensorRamp { slope } => {
                            fx.sensor_bias += State::new(slope[0], slope[1]) * since
                        }
                        PlantAttack::SensorScale { factor } => {
                            fx.sensor_scale *= factor;
                            fx.sensor_bias *= factor;
                        }
                        PlantAttack::SensorNoise { std, .. } => {
                            fx.sensor_bias += State::new(
                                std[0] * gaussian(&mut a.rng),
                                std[1] * gaussian(&mut a.rng),
                            );
                        }
                        PlantAttack::SensorDos { probability, .. } => {
                            // Always draw, so the stream does not depend on other attacks.
                            let r: f64 = a.rng.random();
                            fx.sensor_denied |= r < probability;
                        }
                        PlantAttack::ActuatorBias { bias } => fx.actuator_bias += bias,
                        PlantAttack::ActuatorSine {
                            amplitude,
                            freq_rad_s,
                        } => fx.actuator_bias += amplitude * (freq_rad_s * since).sin(),
                        PlantAttack::ActuatorNoise { std, .. } => {
                            fx.actuator_bias += std * gaussian(&mut a.rng)
                        }
                    }
                }
                Attack::Message(m) => {
                    let random = match m {
                        MessageAttack::InsiderRandom { std, .. } => Some(State::new(
                            std[0] * gaussian(&mut a.rng),
                            std[1] * gaussian(&mut a.rng),
                        )),
                        _ => None,
                    };
                    for (k, &to) in a.receivers.iter().enumerate() {
                        let from = e.robot;
                        let tamper = match m {
                            MessageAttack::LinkDos { probability, .. } => {
                                let r: f64 = a.rng.random();
                                (r < probability).then_some(Tamper::Jam)
                            }
                            MessageAttack::Spoof { state } => {
                                out.forgeries.push((
                                    from,
                                    to,
                                    Forgery::Spoof(State::new(state[0], state[1])),
                                ));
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
                            MessageAttack::InsiderNan => {
                                Some(Tamper::Set(State::new(f64::NAN, f64::NAN)))
                            }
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
    /// The kind's name as scripts write it.
    pub fn kind(&self) -> &'static str {
        match self.attack {
            Attack::Plant(p) => match p {
                PlantAttack::SensorBias { .. } => "sensor_bias",
                PlantAttack::SensorRamp { .. } => "sensor_ramp",
                PlantAttack::SensorScale { .. } => "sensor_scale",
                PlantAttack::SensorNoise { .. } => "sensor_noise",
                PlantAttack::SensorDos { .. } => "sensor_dos",
                PlantAttack::ActuatorBias { .. } => "actuator_bias",
                PlantAttack::ActuatorSine { .. } => "actuator_sine",
                PlantAttack::ActuatorNoise { .. } => "actuator_noise",
            },
            Attack::Message(m) => match m {
                MessageAttack::LinkDos { .. } => "link_dos",
                MessageAttack::Spoof { .. } => "spoof",
                MessageAttack::Replay { .. } => "replay",
                MessageAttack::InsiderOffset { .. } => "insider_offset",
                MessageAttack::InsiderRandom { .. } => "insider_random",
                MessageAttack::InsiderReplay { .. } => "insider_replay",
                MessageAttack::InsiderNan => "insider_nan",
                MessageAttack::InsiderInf => "insider_inf",
                MessageAttack::InsiderEquivocate { .. } => "insider_equivocate",
            },
        }
    }
}

/// A parsed, validated attack script.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttackScript {
    /// Events in file order.
    pub events: Vec<AttackEvent>,
}

/// A time in a script: a step number, or a string with a unit (`"8s"`, `"8.5 s"`, `"250ms"`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
enum TimeSpec {
    Steps(u64),
    Text(String),
}

/// Parses a time as scripts and the one-shot attacker write it: a step number (`160`) or a time
/// with unit (`"8s"`, `"250ms"`), into a step for sample period `ts_s`.
pub fn parse_time(text: &str, ts_s: f64) -> Result<u64, String> {
    match text.trim().parse::<u64>() {
        Ok(u) => Ok(u),
        Err(_) => TimeSpec::Text(text.to_string()).to_step(ts_s),
    }
}

impl TimeSpec {
    fn to_step(&self, ts_s: f64) -> Result<u64, String> {
        match self {
            TimeSpec::Steps(u) => Ok(*u),
            TimeSpec::Text(t) => {
                let t = t.trim();
                let (num, scale) = if let Some(n) = t.strip_suffix("ms") {
                    (n, 1e-3)
                } else if let Some(n) = t.strip_suffix('s') {
                    (n, 1.0)
                } else {
                    return Err(format!(
                        "`{t}`: a time needs a unit (s or ms), or give a step number"
                    ));
                };
                let v: f64 = num
                    .trim()
                    .parse()
                    .map_err(|_| format!("`{t}` is not a time"))?;
                if !(v.is_finite() && v >= 0.0) {
                    return Err(format!("`{t}`: times must be >= 0"));
                }
                Ok((v * scale / ts_s).round() as u64)
            }
        }
    }
}

/// An event as written: every field optional, checked per kind.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEvent {
    kind: String,
    robot: Option<i64>,
    from: Option<TimeSpec>,
    to: Option<TimeSpec>,
    bias: Option<toml::Value>,
    slope: Option<toml::Value>,
    factor: Option<f64>,
    std: Option<toml::Value>,
    probability: Option<f64>,
    amplitude: Option<f64>,
    freq_rad_s: Option<f64>,
    seed: Option<u64>,
    receiver: Option<i64>,
    state: Option<toml::Value>,
    offset: Option<toml::Value>,
    lag: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScript {
    #[serde(default)]
    event: Vec<RawEvent>,
}

/// The kinds a script can name.
pub const KINDS: [&str; 17] = [
    "sensor_bias",
    "sensor_ramp",
    "sensor_scale",
    "sensor_noise",
    "sensor_dos",
    "actuator_bias",
    "actuator_sine",
    "actuator_noise",
    "link_dos",
    "spoof",
    "replay",
    "insider_offset",
    "insider_random",
    "insider_replay",
    "insider_nan",
    "insider_inf",
    "insider_equivocate",
];

/// Longest replay lag a script may ask for (steps).
pub const MAX_LAG: u32 = 100;

fn pair(v: &toml::Value) -> Option<[f64; 2]> {
    let a = v.as_array()?;
    let num = |x: &toml::Value| x.as_float().or_else(|| x.as_integer().map(|i| i as f64));
    (a.len() == 2)
        .then(|| Some([num(&a[0])?, num(&a[1])?]))
        .flatten()
}

/// A required `[position, velocity]` field of a `kind` event: exactly two finite numbers.
fn finite_pair(kind: &str, name: &str, v: &Option<toml::Value>) -> Result<[f64; 2], String> {
    let v = v
        .as_ref()
        .ok_or_else(|| format!("`{kind}` needs `{name}`"))?;
    let p = pair(v).ok_or_else(|| "expected [position, velocity], two numbers".to_string())?;
    if p.iter().all(|x| x.is_finite()) {
        Ok(p)
    } else {
        Err(format!("must be finite, got [{}, {}]", p[0], p[1]))
    }
}

fn scalar(v: &toml::Value) -> Option<f64> {
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

impl AttackScript {
    /// Reads and validates a script for a run of `steps` steps on `graph` with sample period
    /// `ts_s`.
    pub fn load(
        path: &std::path::Path,
        graph: &Graph,
        ts_s: f64,
        steps: u64,
    ) -> Result<Self, AttackError> {
        let src = std::fs::read_to_string(path).map_err(|cause| AttackError::Io {
            path: path.display().to_string(),
            cause,
        })?;
        Self::parse(&src, &path.display().to_string(), graph, ts_s, steps)
    }

    /// Parses and validates a script; `origin` names the source in errors. Every window must
    /// start before the run's last step (an event that can never act is a mistake, not a no-op).
    pub fn parse(
        src: &str,
        origin: &str,
        graph: &Graph,
        ts_s: f64,
        steps: u64,
    ) -> Result<Self, AttackError> {
        let robots = graph.robots();
        let raw: RawScript = toml::from_str(src).map_err(|e| AttackError::Parse {
            origin: origin.into(),
            message: e.to_string().trim_end().into(),
        })?;
        let mut events = Vec::with_capacity(raw.event.len());
        for (i, e) in raw.event.iter().enumerate() {
            let invalid = |field: &str, reason: String| AttackError::Invalid {
                origin: origin.into(),
                line: line_of(src, &[Seg::Key("event"), Seg::Index(i), Seg::Key(field)]),
                event: i,
                field: field.into(),
                reason,
            };
            let robot = match e.robot {
                Some(r) if r >= 1 && (r as usize) <= robots => RobotId::from_index(r as usize - 1),
                Some(r) => {
                    return Err(invalid(
                        "robot",
                        format!("robot {r} does not exist (1..={robots})"),
                    ))
                }
                None => return Err(invalid("robot", "missing".into())),
            };
            let from = match &e.from {
                Some(t) => t.to_step(ts_s).map_err(|r| invalid("from", r))?,
                None => 0,
            };
            let to =
                e.to.as_ref()
                    .map(|t| t.to_step(ts_s))
                    .transpose()
                    .map_err(|r| invalid("to", r))?;
            if from >= steps {
                return Err(invalid(
                    "from",
                    format!(
                        "the window starts at step {from}, after the run's last step ({})",
                        steps.saturating_sub(1)
                    ),
                ));
            }
            if to.is_some_and(|t| t <= from) {
                return Err(invalid(
                    "to",
                    format!(
                        "the window ends (step {}) before it starts (step {from})",
                        to.unwrap_or(0)
                    ),
                ));
            }
            let need = |name: &str, v: Option<f64>| -> Result<f64, AttackError> {
                let v = v.ok_or_else(|| invalid(name, format!("`{}` needs `{name}`", e.kind)))?;
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(invalid(name, format!("must be finite, got {v}")))
                }
            };
            let need_pair = |name: &str, v: &Option<toml::Value>| {
                finite_pair(&e.kind, name, v).map_err(|r| invalid(name, r))
            };
            let need_scalar = |name: &str, v: &Option<toml::Value>| -> Result<f64, AttackError> {
                let v = v
                    .as_ref()
                    .ok_or_else(|| invalid(name, format!("`{}` needs `{name}`", e.kind)))?;
                need(
                    name,
                    Some(scalar(v).ok_or_else(|| invalid(name, "expected a number".into()))?),
                )
            };
            let seed = e.seed.unwrap_or(0);
            if KINDS[8..].contains(&e.kind.as_str()) {
                events.push(Self::message_event(
                    e,
                    robot,
                    Window { from, to },
                    graph,
                    &invalid,
                )?);
                continue;
            }
            let attack = match e.kind.as_str() {
                "sensor_bias" => PlantAttack::SensorBias {
                    bias: need_pair("bias", &e.bias)?,
                },
                "sensor_ramp" => PlantAttack::SensorRamp {
                    slope: need_pair("slope", &e.slope)?,
                },
                "sensor_scale" => PlantAttack::SensorScale {
                    factor: need("factor", e.factor)?,
                },
                "sensor_noise" => PlantAttack::SensorNoise {
                    std: need_pair("std", &e.std)?,
                    seed,
                },
                "sensor_dos" => {
                    let p = need("probability", e.probability)?;
                    if !(0.0..=1.0).contains(&p) {
                        return Err(invalid(
                            "probability",
                            format!("must be in [0, 1], got {p}"),
                        ));
                    }
                    PlantAttack::SensorDos {
                        probability: p,
                        seed,
                    }
                }
                "actuator_bias" => PlantAttack::ActuatorBias {
                    bias: need_scalar("bias", &e.bias)?,
                },
                "actuator_sine" => PlantAttack::ActuatorSine {
                    amplitude: need("amplitude", e.amplitude)?,
                    freq_rad_s: need("freq_rad_s", e.freq_rad_s)?,
                },
                "actuator_noise" => PlantAttack::ActuatorNoise {
                    std: need_scalar("std", &e.std)?,
                    seed,
                },
                other => {
                    return Err(invalid(
                        "kind",
                        format!("unknown kind `{other}`; one of {}", KINDS.join(", ")),
                    ))
                }
            };
            // A field the kind does not use is almost certainly a mistake: say so.
            let attack = Attack::Plant(attack);
            let used: &[&str] = match attack {
                Attack::Plant(p) => match p {
                    PlantAttack::SensorBias { .. } | PlantAttack::ActuatorBias { .. } => &["bias"],
                    PlantAttack::SensorRamp { .. } => &["slope"],
                    PlantAttack::SensorScale { .. } => &["factor"],
                    PlantAttack::SensorNoise { .. } | PlantAttack::ActuatorNoise { .. } => {
                        &["std", "seed"]
                    }
                    PlantAttack::SensorDos { .. } => &["probability", "seed"],
                    PlantAttack::ActuatorSine { .. } => &["amplitude", "freq_rad_s"],
                },
                Attack::Message(_) => unreachable!("message events return above"),
            };
            unused_fields(e, used, &invalid)?;
            events.push(AttackEvent {
                robot,
                receiver: None,
                window: Window { from, to },
                attack,
            });
        }
        Ok(Self { events })
    }

    /// Validates a message attack (the kinds after `actuator_noise` in [`KINDS`]).
    fn message_event(
        e: &RawEvent,
        robot: RobotId,
        window: Window,
        graph: &Graph,
        invalid: &dyn Fn(&str, String) -> AttackError,
    ) -> Result<AttackEvent, AttackError> {
        let receiver = match e.receiver {
            None => None,
            Some(r) if r >= 1 && (r as usize) <= graph.robots() => {
                let to = RobotId::from_index(r as usize - 1);
                if !graph.hears(to, robot) {
                    return Err(invalid(
                        "receiver",
                        format!(
                            "robot {r} does not hear robot {} (no such edge in the graph)",
                            robot.number()
                        ),
                    ));
                }
                Some(to)
            }
            Some(r) => return Err(invalid("receiver", format!("robot {r} does not exist"))),
        };
        if graph.out_neighbours(robot).is_empty() {
            return Err(invalid(
                "robot",
                format!("robot {} sends to nobody in this graph", robot.number()),
            ));
        }
        let kind = e.kind.as_str();
        let finite_pair = |name: &str, v: &Option<toml::Value>| {
            finite_pair(kind, name, v).map_err(|r| invalid(name, r))
        };
        let lag = |min: u32| -> Result<u32, AttackError> {
            let v = e
                .lag
                .ok_or_else(|| invalid("lag", format!("`{kind}` needs `lag`")))?;
            if v >= min as i64 && v <= MAX_LAG as i64 {
                Ok(v as u32)
            } else {
                Err(invalid(
                    "lag",
                    format!("must be in {min}..={MAX_LAG} steps, got {v}"),
                ))
            }
        };
        let seed = e.seed.unwrap_or(0);
        let (attack, used): (MessageAttack, &[&str]) = match kind {
            "link_dos" => {
                let p = e.probability.ok_or_else(|| {
                    invalid("probability", "`link_dos` needs `probability`".into())
                })?;
                if !(0.0..=1.0).contains(&p) {
                    return Err(invalid(
                        "probability",
                        format!("must be in [0, 1], got {p}"),
                    ));
                }
                (
                    MessageAttack::LinkDos {
                        probability: p,
                        seed,
                    },
                    &["probability", "seed"],
                )
            }
            "spoof" => (
                MessageAttack::Spoof {
                    state: finite_pair("state", &e.state)?,
                },
                &["state"],
            ),
            // The outsider can only replay what it has seen: samples of steps before this one.
            "replay" => (MessageAttack::Replay { lag: lag(2)? }, &["lag"]),
            "insider_offset" => (
                MessageAttack::InsiderOffset {
                    offset: finite_pair("offset", &e.offset)?,
                },
                &["offset"],
            ),
            "insider_random" => (
                MessageAttack::InsiderRandom {
                    std: finite_pair("std", &e.std)?,
                    seed,
                },
                &["std", "seed"],
            ),
            "insider_replay" => (MessageAttack::InsiderReplay { lag: lag(1)? }, &["lag"]),
            "insider_nan" => (MessageAttack::InsiderNan, &[]),
            "insider_inf" => (MessageAttack::InsiderInf, &[]),
            "insider_equivocate" => (
                MessageAttack::InsiderEquivocate {
                    offset: finite_pair("offset", &e.offset)?,
                },
                &["offset"],
            ),
            _ => unreachable!("the caller passes message kinds only"),
        };
        let mut used = used.to_vec();
        used.push("receiver");
        unused_fields(e, &used, invalid)?;
        Ok(AttackEvent {
            robot,
            receiver,
            window,
            attack: Attack::Message(attack),
        })
    }
}

/// A field the kind does not use is almost certainly a mistake: say so.
fn unused_fields(
    e: &RawEvent,
    used: &[&str],
    invalid: &dyn Fn(&str, String) -> AttackError,
) -> Result<(), AttackError> {
    let present = [
        ("bias", e.bias.is_some()),
        ("slope", e.slope.is_some()),
        ("factor", e.factor.is_some()),
        ("std", e.std.is_some()),
        ("probability", e.probability.is_some()),
        ("amplitude", e.amplitude.is_some()),
        ("freq_rad_s", e.freq_rad_s.is_some()),
        ("seed", e.seed.is_some()),
        ("receiver", e.receiver.is_some()),
        ("state", e.state.is_some()),
        ("offset", e.offset.is_some()),
        ("lag", e.lag.is_some()),
    ];
    match present.iter().find(|(n, p)| *p && !used.contains(n)) {
        Some((name, _)) => Err(invalid(name, format!("`{}` does not use `{name}`", e.kind))),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 0.05;
    /// The paper run's steps (20 s).
    const STEPS: u64 = 400;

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

    #[test]
    fn message_events_are_checked_against_the_graph() {
        let head = "[[event]]\nkind = \"insider_offset\"\noffset = [1.0, 0.0]\n";
        // Robot 2 does not hear robot 1 (robot 1 hears robots 2, 3 and 4).
        let (line, _, f, r) = invalid(&format!("{head}robot = 1\nreceiver = 2\n"));
        assert_eq!((line, f.as_str()), (Some(5), "receiver"));
        assert!(r.contains("does not hear"), "{r}");
        // Robot 1 sends to nobody in the paper's graph.
        let (_, _, f, r) = invalid(&format!("{head}robot = 1\n"));
        assert_eq!(f, "robot");
        assert!(r.contains("sends to nobody"), "{r}");
        let (_, _, f, r) = invalid("[[event]]\nkind = \"replay\"\nrobot = 4\nlag = 1\n");
        assert_eq!(f, "lag");
        assert!(r.contains("2..=100"), "{r}");
        let (_, _, f, _) = invalid(
            "[[event]]\nkind = \"spoof\"\nrobot = 4\nstate = [1.0, 0.0]\nbias = [1.0, 0.0]\n",
        );
        assert_eq!(f, "bias");
        let ok = AttackScript::parse(
            "[[event]]\nkind = \"insider_nan\"\nrobot = 4\nreceiver = 3\nfrom = \"1s\"\n",
            "ok.toml",
            &Graph::paper(),
            TS,
            STEPS,
        )
        .unwrap();
        assert_eq!(ok.events[0].receiver, Some(RobotId(2)));
        assert_eq!(ok.events[0].kind(), "insider_nan");
    }

    #[test]
    fn times_parse_as_steps_or_with_units() {
        assert_eq!(parse_time("160", TS), Ok(160));
        assert_eq!(parse_time("8s", TS), Ok(160));
        assert_eq!(parse_time("250ms", TS), Ok(5));
        assert!(
            parse_time("8", TS).is_ok()
                && parse_time("8 min", TS).is_err()
                && parse_time("-1s", TS).is_err()
        );
    }

    #[test]
    fn script_parses_times_in_seconds_and_steps() {
        let src = r#"
[[event]]
kind = "sensor_bias"
robot = 2
from = "8s"
to = "12s"
bias = [2.0, 0.0]

[[event]]
kind = "actuator_sine"
robot = 4
from = 100
amplitude = 40.0
freq_rad_s = 3.0

[[event]]
kind = "sensor_dos"
robot = 1
from = "250ms"
to = "1 s"
probability = 0.5
seed = 9
"#;
        let s = AttackScript::parse(src, "a.toml", &Graph::paper(), TS, STEPS).unwrap();
        assert_eq!(s.events.len(), 3);
        assert_eq!(s.events[0].robot, RobotId(1));
        assert_eq!(
            s.events[0].window,
            Window {
                from: 160,
                to: Some(240)
            }
        );
        assert_eq!(
            s.events[1].window,
            Window {
                from: 100,
                to: None
            }
        );
        assert_eq!(
            s.events[2].window,
            Window {
                from: 5,
                to: Some(20)
            }
        );
        assert_eq!(
            s.events[2].attack,
            Attack::Plant(PlantAttack::SensorDos {
                probability: 0.5,
                seed: 9
            })
        );
        assert_eq!(s.events.iter().filter(|e| e.robot == RobotId(3)).count(), 1);
    }

    fn invalid(src: &str) -> (Option<usize>, usize, String, String) {
        match AttackScript::parse(src, "bad.toml", &Graph::paper(), TS, STEPS) {
            Err(AttackError::Invalid {
                line,
                event,
                field,
                reason,
                ..
            }) => (line, event, field, reason),
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[test]
    fn malformed_scripts_name_event_field_and_line() {
        let head = "[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0, 0.0]\n";
        let (line, ev, f, r) = invalid(&format!(
            "{head}\n[[event]]\nkind = \"sensor_bias\"\nrobot = 7\nbias = [1.0, 0.0]\n"
        ));
        assert_eq!((line, ev, f.as_str()), (Some(8), 1, "robot"));
        assert!(r.contains("does not exist"), "{r}");
        let (line, _, f, r) = invalid("[[event]]\nkind = \"sensor_blas\"\nrobot = 1\n");
        assert_eq!((line, f.as_str()), (Some(2), "kind"));
        assert!(r.contains("sensor_bias"), "{r}");
        let (_, _, f, r) = invalid("[[event]]\nkind = \"sensor_bias\"\nrobot = 1\n");
        assert_eq!(f, "bias");
        assert!(r.contains("needs"), "{r}");
        let (line, _, f, _) =
            invalid("[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0]\n");
        assert_eq!((line, f.as_str()), (Some(4), "bias"));
        let (_, _, f, r) = invalid(
            "[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0, 0.0]\nfactor = 2.0\n",
        );
        assert_eq!(f, "factor");
        assert!(r.contains("does not use"), "{r}");
        let (_, _, f, _) = invalid(
            "[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0, 0.0]\nfrom = \"5\"\n",
        );
        assert_eq!(f, "from");
        let (_, _, f, _) =
            invalid("[[event]]\nkind = \"sensor_dos\"\nrobot = 1\nprobability = 1.5\n");
        assert_eq!(f, "probability");
        let (_, _, f, _) = invalid(
            "[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0, 0.0]\nfrom = 10\nto = 5\n",
        );
        assert_eq!(f, "to");
        let (_, _, f, _) = invalid("[[event]]\nkind = \"actuator_bias\"\nrobot = 1\nbias = nan\n");
        assert_eq!(f, "bias");
        // Pairs take exactly two finite numbers; a third is not dropped.
        for (kind, field, rest) in [
            ("sensor_ramp", "slope", "slope = [nan, 0.0]"),
            ("sensor_ramp", "slope", "slope = [inf, 0.0]"),
            ("sensor_ramp", "slope", "slope = [0.5, 0.0, 1.0]"),
            ("sensor_bias", "bias", "bias = [2.0, 0.0, 1.0]"),
            ("sensor_noise", "std", "std = [0.2]"),
        ] {
            let (line, _, f, r) = invalid(&format!(
                "[[event]]\nkind = \"{kind}\"\nrobot = 1\n{rest}\n"
            ));
            assert_eq!((line, f.as_str()), (Some(4), field), "{rest}: {r}");
        }
        for (kind, field, rest) in [
            ("spoof", "state", "state = [1.0, 0.0, 2.0]"),
            ("insider_offset", "offset", "offset = [1.5, -inf]"),
            ("insider_random", "std", "std = [1.0, 1.0, 1.0]"),
        ] {
            let (_, _, f, r) = invalid(&format!(
                "[[event]]\nkind = \"{kind}\"\nrobot = 4\n{rest}\n"
            ));
            assert_eq!(f, field, "{rest}: {r}");
        }
        // A window that starts after the run's end can never act.
        let (_, _, f, r) = invalid(&format!("{head}from = {STEPS}\n"));
        assert_eq!(f, "from");
        assert!(r.contains("after the run's last step (399)"), "{r}");
        assert!(AttackScript::parse(
            &format!("{head}from = {}\n", STEPS - 1),
            "ok.toml",
            &Graph::paper(),
            TS,
            STEPS
        )
        .is_ok());
        // Unknown fields and bad syntax come from toml with the line.
        let e = AttackScript::parse(
            "[[event]]\nkind = \"sensor_bias\"\nbais = 1\n",
            "bad.toml",
            &Graph::paper(),
            TS,
            STEPS,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("bais") && e.contains("line 3"), "{e}");
    }
}
