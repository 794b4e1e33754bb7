//! The wire: every message type, service name and channel of the distributed runtime, in one
//! place. The only crate of the workspace that depends on iceoryx2: the math and the simulation
//! (`common`) build and test without it.
//!
//! Services live under a per-run prefix (iceoryx2's `global.prefix`), so concurrent runs and tests
//! never collide. Channels, all opened through the functions below so every process asks for the
//! same limits:
//!
//! | service | pattern | from -> to | payload |
//! |---|---|---|---|
//! | `header` | pub/sub, history 1 | coordinator -> all | [`Header`]: protocol version, scenario hash |
//! | `hello` + `hello.ev` | pub/sub + event | participant -> coordinator | [`Hello`] |
//! | `tick` + `tick.ev` | pub/sub + event | coordinator -> all | [`Tick`] |
//! | `edge.M.L` | pub/sub | robot M -> robot L (L hears M) | [`WireSample`] |
//! | `telemetry` + `telemetry.ev` | pub/sub + event | agent -> coordinator | [`Telemetry`] (the step's ack) |
//! | `attack.L` | pub/sub | attacker -> robot L's plant side | [`AttackCommand`] |
//! | `report` | pub/sub of bytes | agent -> coordinator, at the end | [`AgentReport`], postcard |
//! | `monitor` | pub/sub, lossy | coordinator -> live views | [`Monitor`], a few times a second |
//!
//! Every control-plane message carries a tag ([`Signed`]): HMAC-SHA256 under its signer's key
//! ([`common::security::auth::Signer`]) over its other fields, so a process without the run's keys can
//! neither forge nor alter a tick, header, hello, acknowledgement, report or attack command;
//! receivers refuse and count what does not verify. Replays are harmless by construction (a
//! tick or acknowledgement of a step already done is ignored, a hello or report is idempotent)
//! except for attack commands, which carry a sequence number that must grow.
//!
//! Fixed-size payloads are `#[repr(C)]` zero-copy types. Events coalesce, so receivers always
//! drain every subscriber after a wake-up, and poll again after a timeout before concluding
//! anything (a lost wake-up was seen in iceoryx2 0.10 lockstep runs).

use iceoryx2::config::Config;
pub use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::node::{Node, NodeBuilder, NodeState, NodeView};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
pub use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::prelude::*;
use thiserror::Error;

mod participant;
mod process;
pub use participant::{follow_ticks, Followed, Participant, TickPorts};
pub use process::{init_logging, main_with, stop_on_signals};

use common::math::mpc::MpcStatus;
use common::math::mpc::SolveRecord;
use common::security::auth::{ControlKey, RunKey, Signer, TAG_LEN};
pub use common::security::auth::{ControlRefusals, Refusals};
use common::sim::robot::Rejection;
use common::trace::StepRecord;
use common::RobotId;

/// Version of this protocol; processes of different versions refuse to run together.
pub const PROTOCOL_VERSION: u32 = 8;

/// The participant id the attacker acknowledges ticks with (in the telemetry channel's `robot`).
pub const ATTACKER: RobotId = RobotId(u16::MAX);

/// The participant id the message recorder acknowledges ticks with.
pub const RECORDER: RobotId = RobotId(u16::MAX - 1);

/// Whether participant `id` is a robot (not the attacker or the recorder).
pub fn is_robot(id: RobotId) -> bool {
    id != ATTACKER && id != RECORDER
}

/// The iceoryx2 service type used everywhere (inter-process).
pub type Ipc = ipc::Service;
/// A process's iceoryx2 node.
pub type IpcNode = Node<Ipc>;

/// Errors of the IPC layer.
#[derive(Debug, Error)]
pub enum ProtocolError {
    /// The signal handlers could not be installed.
    #[error("installing the signal handlers")]
    Signals {
        /// Cause.
        source: std::io::Error,
    },
    /// No coordinator published a header in time.
    #[error("joining: no coordinator header after {timeout_s} s on prefix {prefix}")]
    NoHeader {
        /// How long the participant waited.
        timeout_s: f64,
        /// The run's prefix.
        prefix: String,
    },
    /// A prefix or name that iceoryx2 does not accept.
    #[error("invalid name `{0}`")]
    Name(String),
    /// An iceoryx2 call failed.
    #[error("{what}")]
    Ipc {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

fn ipc_err<E: std::error::Error + Send + Sync + 'static>(
    what: impl Into<String>,
) -> impl FnOnce(E) -> ProtocolError {
    let what = what.into();
    move |e| ProtocolError::Ipc {
        what,
        source: Box::new(e),
    }
}

/// A control-plane message with a tag over its other fields and its channel's kind.
pub trait Signed: Copy + serde::Serialize {
    /// The channel it travels on (domain separation between message types).
    const KIND: &'static [u8];
    /// Its tag field.
    fn tag_mut(&mut self) -> &mut [u8; TAG_LEN];
}

macro_rules! signed {
    ($t:ty, $kind:literal) => {
        impl Signed for $t {
            const KIND: &'static [u8] = $kind;
            fn tag_mut(&mut self) -> &mut [u8; TAG_LEN] {
                &mut self.tag
            }
        }
    };
}
signed!(Header, b"header");
signed!(Hello, b"hello");
signed!(Tick, b"tick");
signed!(Telemetry, b"telemetry");
signed!(AttackCommand, b"attack");
signed!(Monitor, b"monitor");

/// The bytes a tag covers: the message with a zero tag, postcard-encoded (fixed-size messages,
/// well under 512 bytes; `None` cannot happen for them).
fn covered<T: Signed>(m: &T, buf: &mut [u8; 512]) -> Option<usize> {
    let mut c = *m;
    *c.tag_mut() = [0; TAG_LEN];
    postcard::to_slice(&c, buf).ok().map(|b| b.len())
}

/// `m` with its tag set under `key`.
pub fn sign<T: Signed>(mut m: T, key: &ControlKey) -> T {
    let mut buf = [0u8; 512];
    if let Some(n) = covered(&m, &mut buf) {
        *m.tag_mut() = key.tag(T::KIND, &buf[..n]);
    }
    m
}

/// True if `m`'s tag verifies under `key`.
pub fn verify<T: Signed>(m: &T, key: &ControlKey) -> bool {
    let mut buf = [0u8; 512];
    let mut c = *m;
    let tag = *c.tag_mut();
    covered(m, &mut buf).is_some_and(|n| key.verify(T::KIND, &buf[..n], &tag))
}

/// The key a participant's hello and telemetry are signed with: robot `l`'s, or the
/// attacker's for [`ATTACKER`]; `None` for an id that is neither.
pub fn participant_key(run: &RunKey, robots: usize, id: u16) -> Option<ControlKey> {
    if id == ATTACKER.0 {
        Some(run.control_key(Signer::Attacker))
    } else if id == RECORDER.0 {
        Some(run.control_key(Signer::Recorder))
    } else {
        ((id as usize) < robots).then(|| run.control_key(Signer::Robot(RobotId(id))))
    }
}

/// The run's header, published once by the coordinator with history 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusHeader")]
#[repr(C)]
pub struct Header {
    /// [`PROTOCOL_VERSION`] of the coordinator.
    pub protocol: u32,
    /// Robots in the run.
    pub robots: u32,
    /// Steps in the run.
    pub steps: u64,
    /// [`common::io::scenario::Scenario::hash`] of the coordinator's scenario.
    pub scenario_hash: u64,
    /// 1 in real-time mode, 0 in lockstep.
    pub realtime: u8,
    /// The coordinator's process id (its liveness, for the participants: [`process_alive`]).
    pub pid: u32,
    /// Signed by the coordinator.
    pub tag: [u8; TAG_LEN],
}

/// Who a participant is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Role {
    /// A robot.
    Agent = 0,
    /// The attacker.
    Attacker = 1,
    /// The message recorder.
    Recorder = 2,
}

/// A participant announcing itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusHello")]
#[repr(C)]
pub struct Hello {
    /// Its [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// [`Role`] as `u8`.
    pub role: u8,
    /// Robot index (agents).
    pub robot: u16,
    /// Its scenario's hash.
    pub scenario_hash: u64,
    /// Its process id.
    pub pid: u32,
    /// Signed by the robot (or the attacker).
    pub tag: [u8; TAG_LEN],
}

/// What a tick asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum TickCommand {
    /// Run step `step`.
    Step = 0,
    /// The run is over (or stopped): exit.
    Stop = 1,
    /// Send the end-of-run report and keep waiting for `Stop` (a publisher's samples can vanish
    /// with its process, so the agent stays alive until the coordinator has read them).
    Report = 2,
}

/// The coordinator's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusTick")]
#[repr(C)]
pub struct Tick {
    /// Step to run.
    pub step: u64,
    /// [`TickCommand`] as `u8`.
    pub command: u8,
    /// Signed by the coordinator.
    pub tag: [u8; TAG_LEN],
}

impl Tick {
    /// An unsigned tick (sign it with [`sign`]).
    pub fn new(step: u64, command: TickCommand) -> Self {
        Self {
            step,
            command: command as u8,
            tag: [0; TAG_LEN],
        }
    }
}

/// A state sample on a graph edge.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusSample")]
#[repr(C)]
pub struct WireSample {
    /// Sender robot index.
    pub from: u16,
    /// Receiver robot index.
    pub to: u16,
    /// Sequence number per edge.
    pub seq: u64,
    /// Step at which the state was measured.
    pub step: u64,
    /// The measured state.
    pub state: [f64; 2],
    /// Authentication tag (zero when authentication is off).
    pub tag: [u8; 32],
    /// [`common::sim::robot::Origin`] as `u8`: ground truth for the counters, never for decisions.
    pub origin: u8,
}

impl WireSample {
    /// From a sample on edge `from -> to`.
    pub fn from_sample(to: RobotId, x: &common::sim::robot::NeighbourSample) -> Self {
        Self {
            from: x.from.0,
            to: to.0,
            seq: x.seq,
            step: x.step.0,
            state: [x.state[0], x.state[1]],
            tag: x.tag,
            origin: x.origin as u8,
        }
    }

    /// Back to a sample (the caller checks that the channel matches `from` and `to`).
    pub fn to_sample(&self) -> common::sim::robot::NeighbourSample {
        common::sim::robot::NeighbourSample {
            from: RobotId(self.from),
            step: common::Step(self.step),
            state: common::State::new(self.state[0], self.state[1]),
            seq: self.seq,
            tag: self.tag,
            origin: common::sim::robot::Origin::from_u8(self.origin),
        }
    }
}

/// What an [`AttackCommand`] sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum AttackTarget {
    /// The plant side's sensor and actuator ([`common::security::attack::PlantEffect`]).
    Plant = 0,
    /// The robot's outgoing samples on the edge to `receiver` ([`common::security::attack::Tamper`]).
    Edge = 1,
}

/// A command to a robot's attack-injection port: the plant side's effect, or the tamper on one
/// outgoing edge (a compromised sender). It holds from step `step` until the next command for
/// the same target; a scripted attacker sends each step's changes one step ahead.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusAttack")]
#[repr(C)]
pub struct AttackCommand {
    /// Target robot index.
    pub robot: u16,
    /// For edge commands: the receiver's index.
    pub receiver: u16,
    /// [`AttackTarget`] as `u8`.
    pub target: u8,
    /// Plant: 1 if the measurement is denied. Edge: 0 keep, 1 jam, 2 add, 3 set, 4 replay.
    pub mode: u8,
    /// Replay lag (edge, mode 4).
    pub lag: u32,
    /// First step it applies to (0: at once).
    pub step: u64,
    /// Plant: sensor bias, eq. (14). Edge: the value added or set.
    pub value: [f64; 2],
    /// Plant: sensor scale (1 = none).
    pub sensor_scale: f64,
    /// Plant: actuator bias, eq. (15).
    pub actuator_bias: f64,
    /// Sequence number: each command's must exceed the last one the robot accepted (replays
    /// are refused). The sender's clock in microseconds, kept strictly increasing.
    pub seq: u64,
    /// Signed by the attacker.
    pub tag: [u8; TAG_LEN],
}

/// What an agent does with a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Injected {
    /// Set the plant side's effect.
    Plant(common::security::attack::PlantEffect),
    /// Set the tamper on the edge to this receiver.
    Edge(RobotId, common::security::attack::Tamper),
}

impl AttackCommand {
    /// A plant command.
    pub fn plant(robot: RobotId, step: u64, e: &common::security::attack::PlantEffect) -> Self {
        Self {
            robot: robot.0,
            receiver: 0,
            target: AttackTarget::Plant as u8,
            mode: e.sensor_denied as u8,
            lag: 0,
            step,
            value: [e.sensor_bias[0], e.sensor_bias[1]],
            sensor_scale: e.sensor_scale,
            actuator_bias: e.actuator_bias,
            seq: 0,
            tag: [0; TAG_LEN],
        }
    }

    /// An edge command.
    pub fn edge(
        from: RobotId,
        to: RobotId,
        step: u64,
        t: common::security::attack::Tamper,
    ) -> Self {
        use common::security::attack::Tamper;
        let (mode, value, lag) = match t {
            Tamper::Keep => (0, [0.0; 2], 0),
            Tamper::Jam => (1, [0.0; 2], 0),
            Tamper::Add(x) => (2, [x[0], x[1]], 0),
            Tamper::Set(x) => (3, [x[0], x[1]], 0),
            Tamper::Replay(lag) => (4, [0.0; 2], lag),
        };
        Self {
            robot: from.0,
            receiver: to.0,
            target: AttackTarget::Edge as u8,
            mode,
            lag,
            step,
            value,
            sensor_scale: 1.0,
            actuator_bias: 0.0,
            seq: 0,
            tag: [0; TAG_LEN],
        }
    }

    /// What it asks for; `None` if malformed (unknown target or mode, non-finite plant values).
    /// Edge values may be NaN or infinite: sending those is what a Byzantine insider does.
    pub fn decode(&self) -> Option<Injected> {
        use common::security::attack::{PlantEffect, Tamper};
        let value = common::State::new(self.value[0], self.value[1]);
        match self.target {
            0 if self.mode <= 1 => {
                let e = PlantEffect {
                    sensor_scale: self.sensor_scale,
                    sensor_bias: value,
                    sensor_denied: self.mode == 1,
                    actuator_bias: self.actuator_bias,
                };
                e.is_finite().then_some(Injected::Plant(e))
            }
            1 => {
                let t = match self.mode {
                    0 => Tamper::Keep,
                    1 => Tamper::Jam,
                    2 => Tamper::Add(value),
                    3 => Tamper::Set(value),
                    4 if self.lag <= common::security::attack::MAX_LAG => Tamper::Replay(self.lag),
                    _ => return None,
                };
                Some(Injected::Edge(RobotId(self.receiver), t))
            }
            _ => None,
        }
    }
}

pub use common::trace::AgentReport;

/// Largest encoded [`AgentReport`] accepted.
pub const MAX_REPORT_BYTES: usize = 4096;

/// One robot's record of one step: the step's acknowledgement to the coordinator.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusTelemetry")]
#[repr(C)]
pub struct Telemetry {
    /// Step.
    pub step: u64,
    /// Robot index.
    pub robot: u16,
    /// [`MpcStatus`] as `u8`.
    pub mpc: u8,
    /// 1 if the MPC attempted a solve this step.
    pub solve_attempted: u8,
    /// 1 if that solve was usable.
    pub solve_ok: u8,
    /// Record flags.
    pub flags: u32,
    /// Solve wall time (us).
    pub solve_us: u32,
    /// Solve iterations.
    pub solve_iterations: u32,
    /// True state.
    pub state: [f64; 2],
    /// The measurement the controller used (after the guard).
    pub measured: [f64; 2],
    /// What the sensor read this step, before any screening (NaN when the measurement was
    /// denied; the row's own `measured` for rows made without a sensor, and 0 in
    /// acknowledgements): what a replay feeds the controller side.
    pub sensed: [f64; 2],
    /// `[v1, v2, v]`.
    pub input: [f64; 3],
    /// Consensus error.
    pub d: [f64; 2],
    /// `[h_hat, k_hat, xi, gain_ratio]`.
    pub model: [f64; 4],
    /// Neighbour samples refused so far, by reason ([`Rejection::ALL`]'s order), then those
    /// refused on arrival as too far ahead (`samples_early`); 0 in acknowledgements.
    pub refused: [u32; REFUSAL_REASONS],
    /// What the robot's attack-injection port did with the commands it got so far (0 in
    /// acknowledgements): how an attacker learns whether its commands took.
    pub commands: CommandCounts,
    /// Signed by the robot (or the attacker, for its acknowledgements).
    pub tag: [u8; TAG_LEN],
}

/// A robot's attack-injection port's counts of the commands it got: applied, refused when due
/// (another robot's, not applicable here, non-finite), and refused on arrival by reason.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("SecureConsensusCommandCounts")]
#[repr(C)]
pub struct CommandCounts {
    /// Applied to the plant side or an outgoing edge.
    pub applied: u32,
    /// Authentic, but not for this robot or not applicable (refused when due).
    pub not_applied: u32,
    /// Tag under another key than the run's attacker key.
    pub forged: u32,
    /// Authentic, but its sequence number did not grow.
    pub replayed: u32,
    /// Authentic, but over the port's queue.
    pub malformed: u32,
}

impl CommandCounts {
    /// From a port's applied and refused-when-due counts and its refusals on arrival.
    pub fn of(applied: u64, not_applied: u64, refused: &common::security::auth::Refusals) -> Self {
        let n = |v: u64| u32::try_from(v).unwrap_or(u32::MAX);
        Self {
            applied: n(applied),
            not_applied: n(not_applied),
            forged: n(refused.forged),
            replayed: n(refused.replayed),
            malformed: n(refused.malformed),
        }
    }

    /// All refused (when due or on arrival).
    pub fn refused(&self) -> u64 {
        [self.not_applied, self.forged, self.replayed, self.malformed]
            .iter()
            .map(|&n| u64::from(n))
            .sum()
    }
}

fn status_from_u8(v: u8) -> MpcStatus {
    match v {
        0 => MpcStatus::Solved,
        1 => MpcStatus::Reused,
        2 => MpcStatus::KeptLast,
        3 => MpcStatus::Fallback,
        4 => MpcStatus::Idle,
        6 => MpcStatus::Offline,
        _ => MpcStatus::NotMpc,
    }
}

/// Reasons a robot refuses a neighbour sample, as [`Telemetry::refused`] counts them.
pub const REFUSAL_REASONS: usize = Rejection::ALL.len() + 1;

/// The names of [`Telemetry::refused`]'s counters.
pub fn refusal_names() -> [&'static str; REFUSAL_REASONS] {
    let mut names = ["early"; REFUSAL_REASONS];
    for (n, r) in names.iter_mut().zip(Rejection::ALL) {
        *n = r.name();
    }
    names
}

impl Telemetry {
    /// The same row with the robot's counters of refused samples so far.
    pub fn with_counters(self, c: &common::trace::NodeCounters) -> Self {
        let mut refused = [0u32; REFUSAL_REASONS];
        let all = c.samples_rejected.iter().chain([&c.samples_early]);
        for (r, &n) in refused.iter_mut().zip(all) {
            *r = u32::try_from(n).unwrap_or(u32::MAX);
        }
        Self { refused, ..self }
    }

    /// The same row with the robot's injection port's counts so far.
    pub fn with_commands(self, commands: CommandCounts) -> Self {
        Self { commands, ..self }
    }

    /// The same row with what the sensor read this step (`None`: denied).
    pub fn with_sensed(self, sensed: Option<common::State>) -> Self {
        Self {
            sensed: sensed.map_or([f64::NAN; 2], |y| [y[0], y[1]]),
            ..self
        }
    }

    /// From a step record.
    pub fn from_record(r: &StepRecord) -> Self {
        let solve = r.solve.unwrap_or_default();
        Self {
            step: r.step,
            robot: r.robot.0,
            mpc: r.mpc as u8,
            solve_attempted: r.solve.is_some() as u8,
            solve_ok: solve.ok as u8,
            flags: r.flags,
            solve_us: solve.us,
            solve_iterations: solve.iterations,
            state: r.state,
            measured: r.measured,
            sensed: r.measured,
            input: [r.v1, r.v2, r.v],
            d: r.d,
            model: [r.h_hat, r.k_hat, r.xi, r.gain_ratio],
            refused: [0; REFUSAL_REASONS],
            commands: CommandCounts::default(),
            tag: [0; TAG_LEN],
        }
    }

    /// A bare acknowledgement of `step` by participant `robot` (no record: the attacker's, or
    /// an agent's in the lockstep benchmark).
    pub fn ack(step: u64, robot: RobotId) -> Self {
        Self {
            step,
            robot: robot.0,
            mpc: MpcStatus::NotMpc as u8,
            solve_attempted: 0,
            solve_ok: 0,
            flags: 0,
            solve_us: 0,
            solve_iterations: 0,
            state: [0.0; 2],
            measured: [0.0; 2],
            sensed: [0.0; 2],
            input: [0.0; 3],
            d: [0.0; 2],
            model: [0.0; 4],
            refused: [0; REFUSAL_REASONS],
            commands: CommandCounts::default(),
            tag: [0; TAG_LEN],
        }
    }

    /// Back to a step record (`t_s` from the step and `Ts`).
    pub fn to_record(&self, ts_s: f64) -> StepRecord {
        StepRecord {
            step: self.step,
            robot: RobotId(self.robot),
            t_s: self.step as f64 * ts_s,
            state: self.state,
            measured: self.measured,
            v1: self.input[0],
            v2: self.input[1],
            v: self.input[2],
            d: self.d,
            h_hat: self.model[0],
            k_hat: self.model[1],
            xi: self.model[2],
            gain_ratio: self.model[3],
            mpc: status_from_u8(self.mpc),
            flags: self.flags,
            solve: (self.solve_attempted != 0).then_some(SolveRecord {
                ok: self.solve_ok != 0,
                us: self.solve_us,
                iterations: self.solve_iterations,
            }),
        }
    }
}

/// One robot in the coordinator's live snapshot of the run, for a live view (`launch top`):
/// published a few times a second on `monitor`, one message per robot, every one carrying the
/// run's progress too. Nothing in the run reads it, and the channel drops what a slow view has
/// not read (safe overflow), so a view can never hold the run up.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("SecureConsensusMonitor")]
#[repr(C)]
pub struct Monitor {
    /// Snapshot number (every robot's message of one snapshot has the same).
    pub snapshot: u64,
    /// Steps recorded so far.
    pub steps_done: u64,
    /// Steps of the run.
    pub steps: u64,
    /// Wall time since the coordinator started (us).
    pub elapsed_us: u64,
    /// The robot's last recorded step (`u64::MAX`: none yet).
    pub step: u64,
    /// The coordinator's pid (a view stops when it is gone).
    pub coordinator_pid: u32,
    /// Robots in the run.
    pub robots: u16,
    /// Robot index.
    pub robot: u16,
    /// 1 in real time, 0 in lockstep.
    pub realtime: u8,
    /// 1 in the run's last snapshot.
    pub ended: u8,
    /// 0 once the robot has failed (died or missed its deadline).
    pub live: u8,
    /// The last row's [`MpcStatus`] as `u8`.
    pub mpc: u8,
    /// The last row's consensus error.
    pub d: [f64; 2],
    /// The last solve's wall time (us).
    pub solve_us: u32,
    /// The last solve's iterations.
    pub solve_iterations: u32,
    /// Solves attempted so far.
    pub solves: u32,
    /// Solves that were not usable.
    pub solve_failures: u32,
    /// Acknowledgements that arrived after the next tick (real time).
    pub late_acks: u32,
    /// Attack kinds of the script active on this robot now, one bit per
    /// `common::io::script::KINDS` index.
    pub attacks: u32,
    /// Steps so far that carried each record flag bit (`common::trace::flags`, bit `i`).
    pub flag_steps: [u32; 16],
    /// The robot's samples refused so far, as [`Telemetry::refused`].
    pub refused: [u32; REFUSAL_REASONS],
    /// The robot's injection port's counts so far, as [`Telemetry::commands`].
    pub commands: CommandCounts,
    /// Signed by the coordinator.
    pub tag: [u8; TAG_LEN],
}

/// [`Monitor::step`] of a robot with no row yet.
pub const NO_STEP: u64 = u64::MAX;

impl Monitor {
    /// Robot `robot`'s entry before any row, in a run of `robots` robots and `steps` steps.
    pub fn new(robot: RobotId, robots: usize, steps: u64, realtime: bool) -> Self {
        Self {
            snapshot: 0,
            steps_done: 0,
            steps,
            elapsed_us: 0,
            step: NO_STEP,
            coordinator_pid: std::process::id(),
            robots: u16::try_from(robots).unwrap_or(u16::MAX),
            robot: robot.0,
            realtime: realtime as u8,
            ended: 0,
            live: 1,
            mpc: MpcStatus::NotMpc as u8,
            d: [f64::NAN; 2],
            solve_us: 0,
            solve_iterations: 0,
            solves: 0,
            solve_failures: 0,
            late_acks: 0,
            attacks: 0,
            flag_steps: [0; 16],
            refused: [0; REFUSAL_REASONS],
            commands: CommandCounts::default(),
            tag: [0; TAG_LEN],
        }
    }

    /// Takes the robot's acknowledgement of a step: its row becomes the last one, its flags
    /// and solve are counted.
    pub fn observe(&mut self, t: &Telemetry) {
        self.step = t.step;
        self.mpc = t.mpc;
        self.d = t.d;
        if t.solve_attempted != 0 {
            self.solves = self.solves.saturating_add(1);
            self.solve_failures = self
                .solve_failures
                .saturating_add(u32::from(t.solve_ok == 0));
            self.solve_us = t.solve_us;
            self.solve_iterations = t.solve_iterations;
        }
        for (i, n) in self.flag_steps.iter_mut().enumerate() {
            *n = n.saturating_add((t.flags >> i) & 1);
        }
        self.refused = t.refused;
        self.commands = t.commands;
    }

    /// Steps so far that carried any bit of `flags` counted bit by bit (a step with two of
    /// them counts twice).
    pub fn flagged(&self, flags: u32) -> u64 {
        (0..16)
            .filter(|i| flags >> i & 1 == 1)
            .map(|i| u64::from(self.flag_steps[i]))
            .sum()
    }

    /// The last row's MPC status.
    pub fn status(&self) -> MpcStatus {
        status_from_u8(self.mpc)
    }
}

/// Node names: `coordinator`, `agent-<number>`, `attacker`, `launcher`.
pub fn agent_node_name(l: RobotId) -> String {
    if l == ATTACKER {
        return "attacker".into();
    }
    format!("agent-{}", l.number())
}

/// Silences iceoryx2's own logging (it warns about the missing config file otherwise).
pub fn quiet_logging() {
    set_log_level(LogLevel::Error);
}

/// Where iceoryx2 keeps its node and service files: on tmpfs, next to the shared memory
/// (its default, `/tmp/iceoryx2/`, is often a disk; creating the ~12 services of each agent
/// there made joining about 15% slower, measured end to end).
pub const ROOT_PATH: &str = "/dev/shm/iceoryx2/";

/// The longest prefix a run's services can have (a host's included, [`host_prefix`]): the
/// event channels are Unix sockets under [`ROOT_PATH`], whose paths (108 bytes at most) hold
/// the prefix; measured: 53 characters work, 54 do not.
pub const MAX_PREFIX: usize = 53;

/// iceoryx2 configuration for a run prefix.
///
/// iceoryx2's own scans for dead nodes are off: by default every node creation, every service
/// opened and every node dropped lists the nodes (reading each one's details file), which makes
/// joining and leaving quadratic in the number of robots (64 echo agents on a ring joined in
/// 4.6 s). Each run has its own prefix, into which nodes join once, so there is nothing of
/// another run to clean; the launcher removes a run's dead nodes and files after it, and those
/// of runs whose launcher died before the next ([`remove_stale_runs`]).
pub fn config_for(prefix: &str) -> Result<Config, ProtocolError> {
    valid_prefix(prefix).map_err(ProtocolError::Name)?;
    let mut config = Config::default();
    let root = iceoryx2::prelude::Path::new(ROOT_PATH.as_bytes())
        .map_err(|_| ProtocolError::Name(ROOT_PATH.to_string()))?;
    config.global.set_root_path(&root);
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| ProtocolError::Name(prefix.to_string()))?;
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
    Ok(config)
}

/// A node in the run, with iceoryx2's signal handling off (each process handles SIGINT/SIGTERM
/// itself).
pub fn create_node(prefix: &str, name: &str) -> Result<Node<Ipc>, ProtocolError> {
    create_node_with(config_for(prefix)?, name)
}

/// A node that joins a run already under way (a one-shot attacker): it first removes what
/// dead nodes of the run left (a crashed earlier joiner would otherwise hold a node slot and
/// its ports for the rest of the run).
pub fn create_late_node(prefix: &str, name: &str) -> Result<Node<Ipc>, ProtocolError> {
    let mut config = config_for(prefix)?;
    config.global.node.cleanup_dead_nodes_on_creation = true;
    config.global.service.cleanup_dead_nodes_on_open = true;
    create_node_with(config, name)
}

fn create_node_with(config: Config, name: &str) -> Result<Node<Ipc>, ProtocolError> {
    quiet_logging();
    let node_name = NodeName::new(name).map_err(|_| ProtocolError::Name(name.to_string()))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| ipc_err(format!("creating node {name}"))(e))?;
    tighten_global_segment(config.global.prefix.as_str());
    Ok(node)
}

/// State of the named nodes of a run: `(name, alive)` for every node the listing shows.
pub fn list_nodes(prefix: &str) -> Result<Vec<(String, bool)>, ProtocolError> {
    let config = config_for(prefix)?;
    let mut out = Vec::new();
    Node::<Ipc>::list(&config, |state| {
        match &state {
            NodeState::Alive(v) => {
                if let Some(d) = v.details() {
                    out.push((d.name().to_string(), true));
                }
            }
            NodeState::Dead(v) => {
                if let Some(d) = v.details() {
                    out.push((d.name().to_string(), false));
                }
            }
            _ => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ipc_err("listing nodes")(e))?;
    Ok(out)
}

/// Removes the resources of dead nodes of a run (after a crash); returns how many were cleaned.
pub fn cleanup_dead_nodes(prefix: &str) -> Result<usize, ProtocolError> {
    let config = config_for(prefix)?;
    let mut dead = Vec::new();
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(v) = state {
            dead.push(v);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ipc_err("listing nodes")(e))?;
    let n = dead.len();
    for v in dead {
        // Best effort: another process may be cleaning the same node.
        let _ = v.try_remove_stale_resources();
    }
    Ok(n)
}

/// Checks a run's prefix: 1 to [`MAX_PREFIX`] letters, digits, `-`, `.` and `_`, ending with
/// `_`. It names files under `/dev/shm`; the final `_` is what tells a run's own files from
/// those of a run whose prefix extends it (see [`is_own_file`]).
pub fn valid_prefix(prefix: &str) -> Result<(), String> {
    let chars_ok = prefix
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"-._".contains(&b));
    if prefix.is_empty() || !chars_ok || !prefix.ends_with('_') || prefix.len() > MAX_PREFIX {
        return Err(format!(
            "prefix `{prefix}` ({} characters): a run's prefix is 1 to {MAX_PREFIX} letters, \
             digits, '-', '.' or '_', ending with '_' (it names the run's files under /dev/shm, \
             and iceoryx2's event sockets hold at most {MAX_PREFIX})",
            prefix.len()
        ));
    }
    Ok(())
}

/// True if `name`, a file name under `/dev/shm` or [`ROOT_PATH`] (its `services` and `nodes`
/// directories included), is one iceoryx2 0.10 makes for a node or service of exactly
/// `prefix`: the prefix, then one of the shapes below, with a fixed number of `_` for each
/// suffix (`H` a 40-digit hex service id, `N` a decimal id):
///
/// | shape | where |
/// |---|---|
/// | `H_N.data`, `H_N.dynamic`, `H_N.event_mgmt`, `H_N_N.connection` | `/dev/shm` |
/// | `H_node.<version>.global_mgmt` | `/dev/shm` |
/// | `N.event` | `ROOT_PATH` |
/// | `H.service` | `services/` |
/// | `N.node_monitor`, `N.node_monitor_context`, `N.node_monitor_owner_lock` | `nodes/` |
/// | `H.service_tag`, `N.port_tag`, `node.details` | `nodes/<N>/` |
///
/// A run whose prefix extends `prefix` (prefixes end with `_`, [`valid_prefix`]) adds at
/// least one `_` before any of these shapes, so none of its files is taken for this run's.
pub fn is_own_file(prefix: &str, name: &str) -> bool {
    let Some(rest) = name.strip_prefix(prefix) else {
        return false;
    };
    if rest == "node.details" {
        return true;
    }
    if let Some((service, tail)) = rest.split_once("_node.") {
        return is_hex_id(service)
            && tail.strip_suffix(".global_mgmt").is_some_and(|v| {
                !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit() || b == b'_')
            });
    }
    let Some((head, suffix)) = rest.split_once('.') else {
        return false;
    };
    let parts: Vec<&str> = head.split('_').collect();
    let decimal = |p: &str| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit());
    match (suffix, parts.as_slice()) {
        ("data" | "dynamic" | "event_mgmt", [h, n]) => is_hex_id(h) && decimal(n),
        ("connection", [h, a, b]) => is_hex_id(h) && decimal(a) && decimal(b),
        ("service" | "service_tag", [h]) => is_hex_id(h),
        (
            "event"
            | "node_monitor"
            | "node_monitor_context"
            | "node_monitor_owner_lock"
            | "port_tag",
            [n],
        ) => decimal(n),
        _ => false,
    }
}

/// A 40-digit lower-case hex id (iceoryx2's service hash).
fn is_hex_id(s: &str) -> bool {
    s.len() == 40
        && s.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// The directories a run's files are in, below the node directories: `/dev/shm`,
/// [`ROOT_PATH`] and its `services` directory.
fn run_file_dirs() -> [std::path::PathBuf; 3] {
    let root = std::path::Path::new(ROOT_PATH);
    [
        std::path::PathBuf::from("/dev/shm"),
        root.to_path_buf(),
        root.join("services"),
    ]
}

/// Removes what a finished run of exactly `prefix` leaves in shared memory ([`is_own_file`]),
/// once no node of the run is alive: never a file of another run, not even one whose prefix
/// extends this one. Returns the number of files removed.
pub fn remove_leftovers(prefix: &str) -> Result<usize, ProtocolError> {
    if list_nodes(prefix)?.iter().any(|(_, alive)| *alive) {
        return Ok(0);
    }
    let mut n = 0;
    for dir in run_file_dirs() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            if is_own_file(prefix, &e.file_name().to_string_lossy())
                && std::fs::remove_file(e.path()).is_ok()
            {
                n += 1;
            }
        }
    }
    Ok(n)
}

/// Removes what runs whose creator has died left in shared memory: the files of a prefix made
/// by [`unique_prefix`] (`sc_<pid>_<nanos>_`, or one of its hosts', [`host_prefix`]) whose
/// process no longer exists here and none of whose nodes is alive (a launcher killed with
/// SIGKILL cannot clean up after itself; on another host of a run the launcher's pid means
/// nothing, and the nodes tell). Returns the number removed. A reused pid only makes it keep
/// files it could have removed.
pub fn remove_stale_runs() -> usize {
    let mut runs: std::collections::BTreeMap<String, (u32, Vec<std::path::PathBuf>)> =
        Default::default();
    for dir in run_file_dirs() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            if let Some((pid, prefix)) = creator_of(&e.file_name().to_string_lossy()) {
                runs.entry(prefix)
                    .or_insert((pid, Vec::new()))
                    .1
                    .push(e.path());
            }
        }
    }
    let mut n = 0;
    for (prefix, (pid, files)) in runs {
        let alive = std::path::Path::new(&format!("/proc/{pid}")).exists()
            || list_nodes(&prefix).is_ok_and(|nodes| nodes.iter().any(|(_, alive)| *alive));
        if alive {
            continue;
        }
        let _ = cleanup_dead_nodes(&prefix);
        n += files
            .iter()
            .filter(|f| std::fs::remove_file(f).is_ok())
            .count();
    }
    n
}

/// The creating pid and the exact prefix of a file of a [`unique_prefix`] run (or of one of
/// its hosts' prefixes); `None` for any other file.
fn creator_of(name: &str) -> Option<(u32, String)> {
    let rest = name.strip_prefix("sc_")?;
    let (pid, rest) = rest.split_once('_')?;
    let (nanos, rest) = rest.split_once('_')?;
    let pid: u32 = pid.parse().ok()?;
    nanos.parse::<u128>().ok()?;
    let run = format!("sc_{pid}_{nanos}_");
    let host = rest
        .strip_prefix('h')
        .and_then(|r| r.split_once('_'))
        .filter(|(k, _)| k.parse::<usize>().is_ok())
        .map(|(k, _)| host_prefix(&run, k.parse().unwrap_or(0)));
    [Some(run), host]
        .into_iter()
        .flatten()
        .find(|p| is_own_file(p, name))
        .map(|p| (pid, p))
}

/// Files a run of exactly `prefix` left in shared memory ([`is_own_file`]), in `/dev/shm`,
/// [`ROOT_PATH`] and its `services` directory.
pub fn leftovers(prefix: &str) -> Vec<String> {
    run_file_dirs()
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flat_map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| is_own_file(prefix, n))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// iceoryx2 creates a prefix's global management segment (`<prefix>H_node.<version>.global_mgmt`
/// in `/dev/shm`) readable and writable by everyone (mode 0666): any local user could corrupt
/// the run's node ids. This process's nodes need it only for themselves and their user, so it
/// is made 0600 once the node exists (every process of the run does so; the same user keeps
/// access).
fn tighten_global_segment(prefix: &str) {
    use std::os::unix::fs::PermissionsExt;
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".global_mgmt") && is_own_file(prefix, &name) {
            let _ = std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(0o600));
        }
    }
}

fn service_name(s: &str) -> Result<ServiceName, ProtocolError> {
    ServiceName::new(s).map_err(|_| ProtocolError::Name(s.to_string()))
}

/// Limits shared by every channel, from the run's size.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Robots in the run.
    pub robots: usize,
    /// Delay in samples (sizes the edge buffers).
    pub delay: usize,
}

impl Limits {
    fn nodes(&self) -> usize {
        // Agents, coordinator, attacker, and slack for a one-shot attacker command.
        self.robots + 8
    }
}

/// A publisher of `T`.
pub type PublisherOf<T> = Publisher<Ipc, T, ()>;
/// A subscriber of `T`.
pub type SubscriberOf<T> = Subscriber<Ipc, T, ()>;
/// A listener port.
pub type ListenerPort = Listener<Ipc>;
/// The coordinator's end of the `report` channel (bytes).
pub type ReportSubscriber = Subscriber<Ipc, [u8], ()>;
/// An agent's end of the `report` channel (bytes).
pub type ReportPublisher = Publisher<Ipc, [u8], ()>;
/// A notifier port.
pub type NotifierPort = Notifier<Ipc>;

/// A publish-subscribe service of `T` (opens publishers and subscribers, counts them).
pub type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;
/// An event channel's ports.
type Event = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

/// The header channel.
pub fn header_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Header>, ProtocolError> {
    node.service_builder(&service_name("header")?)
        .publish_subscribe::<Header>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .max_publishers(1)
        .max_subscribers(l.nodes())
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening header")(e))
}

/// The hello channel.
pub fn hello_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Hello>, ProtocolError> {
    node.service_builder(&service_name("hello")?)
        .publish_subscribe::<Hello>()
        .history_size(0)
        .subscriber_max_buffer_size(l.nodes() * 2)
        .enable_safe_overflow(true)
        .max_publishers(l.nodes())
        .max_subscribers(3)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening hello")(e))
}

/// The tick channel.
pub fn tick_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Tick>, ProtocolError> {
    node.service_builder(&service_name("tick")?)
        .publish_subscribe::<Tick>()
        .history_size(0)
        // Real-time mode may run ahead of a slow agent: it catches up in order.
        .subscriber_max_buffer_size(256)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(l.nodes())
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening tick")(e))
}

/// The channel of edge `from -> to`.
pub fn edge_channel(
    node: &Node<Ipc>,
    l: &Limits,
    from: RobotId,
    to: RobotId,
) -> Result<PubSub<WireSample>, ProtocolError> {
    node.service_builder(&service_name(&format!(
        "edge.{}.{}",
        from.number(),
        to.number()
    ))?)
    .publish_subscribe::<WireSample>()
    .history_size(0)
    .subscriber_max_buffer_size(l.delay + 8)
    .enable_safe_overflow(true)
    // The robot itself, an attacker forging samples under its identity, and a host's bridge.
    .max_publishers(4)
    // The receiver, an attacker overhearing for replays, the recorder, and a host's bridge.
    .max_subscribers(4)
    .max_nodes(l.nodes())
    .open_or_create()
    .map_err(|e| ipc_err(format!("opening edge {from} -> {to}"))(e))
}

/// The telemetry channel.
pub fn telemetry_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Telemetry>, ProtocolError> {
    node.service_builder(&service_name("telemetry")?)
        .publish_subscribe::<Telemetry>()
        .history_size(0)
        // Each agent may be a few steps ahead in real-time mode.
        .subscriber_max_buffer_size(l.robots * 64)
        .enable_safe_overflow(false)
        .max_publishers(l.nodes())
        .max_subscribers(3)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening telemetry")(e))
}

/// A robot of another host found gone by its host's bridge (its process died, or that
/// host's bridge went): published on host 0 by host 0's bridge for the coordinator, which
/// cannot see the processes of other machines. Not signed: a bridge that lied could only cut
/// robots off, which it can do anyway by relaying nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("SecureConsensusGone")]
#[repr(C)]
pub struct Gone {
    /// Robot index.
    pub robot: u16,
}

/// The channel of [`Gone`] notices (host 0 only; kept, so a late subscriber reads them).
pub fn gone_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Gone>, ProtocolError> {
    node.service_builder(&service_name("gone")?)
        .publish_subscribe::<Gone>()
        .history_size(l.robots)
        .subscriber_max_buffer_size(l.robots)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(2)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening gone")(e))
}

/// Live views a run admits at once (subscribers of `monitor`).
pub const MAX_VIEWS: usize = 4;

/// The monitor channel, on the coordinator's side (it creates it).
pub fn monitor_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Monitor>, ProtocolError> {
    node.service_builder(&service_name("monitor")?)
        .publish_subscribe::<Monitor>()
        .history_size(0)
        // Two snapshots; a view that falls behind loses the oldest, the coordinator never waits.
        .subscriber_max_buffer_size(l.robots * 2)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(MAX_VIEWS)
        .max_nodes(1 + MAX_VIEWS)
        .open_or_create()
        .map_err(|e| ipc_err("opening monitor")(e))
}

/// True if the run under `prefix` has its monitor channel (its coordinator is up). Asks
/// without a node, so a view that waits for a run leaves nothing in shared memory.
pub fn monitor_exists(prefix: &str) -> Result<bool, ProtocolError> {
    use iceoryx2::service::messaging_pattern::MessagingPattern;
    use iceoryx2::service::Service as _;
    iceoryx2::service::ipc::Service::does_exist(
        &service_name("monitor")?,
        &config_for(prefix)?,
        MessagingPattern::PublishSubscribe,
    )
    .map_err(|e| ipc_err("looking for the monitor channel")(e))
}

/// The monitor channel, on a view's side: opens it as the coordinator made it (a view does not
/// know the run's size), and never creates it. `Ok(None)` while it does not exist.
pub fn open_monitor(node: &Node<Ipc>) -> Result<Option<PubSub<Monitor>>, ProtocolError> {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as E;
    match node
        .service_builder(&service_name("monitor")?)
        .publish_subscribe::<Monitor>()
        .open()
    {
        Ok(f) => Ok(Some(f)),
        Err(E::DoesNotExist) => Ok(None),
        Err(e) => Err(ipc_err("opening monitor")(e)),
    }
}

/// The attack-injection channel of robot `l`.
pub fn attack_channel(
    node: &Node<Ipc>,
    l: &Limits,
    robot: RobotId,
) -> Result<PubSub<AttackCommand>, ProtocolError> {
    node.service_builder(&service_name(&format!("attack.{}", robot.number()))?)
        .publish_subscribe::<AttackCommand>()
        .history_size(0)
        .subscriber_max_buffer_size(l.robots + 16)
        .enable_safe_overflow(true)
        .max_publishers(4)
        .max_subscribers(3)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err(format!("opening attack.{}", robot.number()))(e))
}

/// Connects a port to the other ends that appeared since it last looked. iceoryx2 does so
/// lazily, at a publisher's next send or a subscriber's next receive: a publisher hands its
/// history to late subscribers only then (so late joiners would miss the header), and the
/// first round of a run would open every connection of every robot at once. Participants
/// connect their ports before they announce themselves, the coordinator before its first tick,
/// so that this cost is part of joining.
pub fn update_connections(
    p: &impl iceoryx2::port::update_connections::UpdateConnections,
) -> Result<(), ProtocolError> {
    p.update_connections()
        .map_err(|e| ipc_err("updating connections")(e))
}

/// The end-of-run report channel (bytes).
pub fn report_channel(
    node: &Node<Ipc>,
    l: &Limits,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], ()>,
    ProtocolError,
> {
    node.service_builder(&service_name("report")?)
        .publish_subscribe::<[u8]>()
        .history_size(0)
        .subscriber_max_buffer_size(l.robots * 2)
        .max_publishers(l.nodes())
        .max_subscribers(3)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening report")(e))
}

/// A report's postcard encoding (positional: field order is the protocol).
pub fn encode_report(report: &AgentReport) -> Vec<u8> {
    postcard::to_stdvec(report).expect("a report always encodes")
}

/// Sends a report as postcard bytes followed by their tag under the robot's `key`.
pub fn send_report(
    p: &Publisher<Ipc, [u8], ()>,
    report: &AgentReport,
    key: &ControlKey,
) -> Result<(), ProtocolError> {
    let mut bytes = encode_report(report);
    let tag = key.tag(b"report", &bytes);
    bytes.extend_from_slice(&tag);
    send_bytes(p, &bytes)
}

/// Sends `bytes` on a channel of bytes (a report, as it was: a bridge relays them).
pub fn send_bytes(p: &Publisher<Ipc, [u8], ()>, bytes: &[u8]) -> Result<(), ProtocolError> {
    let sample = p
        .loan_slice_uninit(bytes.len())
        .map_err(|e| ipc_err("loan report")(e))?;
    let sample = sample.write_from_slice(bytes);
    sample
        .send()
        .map(|_| ())
        .map_err(|e| ipc_err("send report")(e))
}

/// Receives every waiting message of a channel of bytes, unchecked (a bridge relays them; the
/// receiver checks).
pub fn drain_bytes(s: &Subscriber<Ipc, [u8], ()>) -> Result<Vec<Vec<u8>>, ProtocolError> {
    let mut out = Vec::new();
    while let Some(sample) = s.receive().map_err(|e| ipc_err("receive report")(e))? {
        out.push(sample.payload().to_vec());
    }
    Ok(out)
}

/// The publisher of a report (its largest size: [`MAX_REPORT_BYTES`] and the tag).
pub fn report_publisher(
    f: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], ()>,
) -> Result<ReportPublisher, ProtocolError> {
    f.publisher_builder()
        .initial_max_slice_len(MAX_REPORT_BYTES + TAG_LEN)
        .create()
        .map_err(|e| ipc_err("creating the report publisher")(e))
}

/// A publisher's unique id (a bridge skips what its own publishers sent).
pub fn publisher_id<T: std::fmt::Debug + ZeroCopySend + 'static>(
    p: &Publisher<Ipc, T, ()>,
) -> UniquePublisherId {
    p.id()
}

/// Receives every waiting report: those whose tag verifies under their robot's key (of `run`
/// with `robots` robots); the others are counted in `refused`.
pub fn drain_reports(
    s: &Subscriber<Ipc, [u8], ()>,
    run: &RunKey,
    robots: usize,
    refused: &mut Refusals,
) -> Result<Vec<AgentReport>, ProtocolError> {
    let mut ok = Vec::new();
    while let Some(sample) = s.receive().map_err(|e| ipc_err("receive report")(e))? {
        match open_report(sample.payload(), run, robots) {
            Ok(r) => ok.push(r),
            Err(Refused::Forged) => refused.forged += 1,
            Err(Refused::Malformed) => refused.malformed += 1,
        }
    }
    Ok(ok)
}

/// Why a report was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// The tag does not verify.
    Forged,
    /// Not a report: too long or short, not decodable, no such robot.
    Malformed,
}

/// A report's bytes (postcard, then the tag) checked and decoded.
pub fn open_report(bytes: &[u8], run: &RunKey, robots: usize) -> Result<AgentReport, Refused> {
    if bytes.len() > MAX_REPORT_BYTES + TAG_LEN || bytes.len() < TAG_LEN {
        return Err(Refused::Malformed);
    }
    let (body, tag) = bytes.split_at(bytes.len() - TAG_LEN);
    let tag: &[u8; TAG_LEN] = tag.try_into().map_err(|_| Refused::Malformed)?;
    let report: AgentReport = postcard::from_bytes(body).map_err(|_| Refused::Malformed)?;
    let key = participant_key(run, robots, report.robot)
        .filter(|_| is_robot(RobotId(report.robot)))
        .ok_or(Refused::Malformed)?;
    if key.verify(b"report", body, tag) {
        Ok(report)
    } else {
        Err(Refused::Forged)
    }
}

/// An event channel (`hello.ev`, `tick.ev`, `telemetry.ev`).
pub fn event_channel(node: &Node<Ipc>, l: &Limits, name: &str) -> Result<Event, ProtocolError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(l.nodes())
        .max_listeners(l.nodes())
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err(format!("opening {name}"))(e))
}

/// A publisher.
pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    f: &PubSub<T>,
    what: &str,
) -> Result<Publisher<Ipc, T, ()>, ProtocolError> {
    f.publisher_builder()
        .create()
        .map_err(|e| ipc_err(format!("publisher on {what}"))(e))
}

/// What waiting for the coordinator's header gave a participant.
#[derive(Debug, Clone, PartialEq)]
pub enum Joined {
    /// The header, of this protocol and scenario.
    Header(Header),
    /// Refused: another protocol or scenario (the reason, for the user).
    Refused(String),
    /// A signal came first.
    Interrupted,
}

/// Waits for the coordinator's header (history 1) and checks it against this participant's
/// protocol and scenario hash; an error after `timeout_s`. With `coordinator` (the coordinator's
/// key), headers that do not verify are refused, counted in `refused.header`, and waited past.
#[allow(clippy::too_many_arguments)]
pub fn await_header(
    node: &Node<Ipc>,
    limits: &Limits,
    prefix: &str,
    scenario_hash: u64,
    timeout_s: f64,
    coordinator: Option<&ControlKey>,
    refused: &mut ControlRefusals,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Joined, ProtocolError> {
    let sub = subscriber(&header_channel(node, limits)?, "header", 1)?;
    let t0 = std::time::Instant::now();
    let header = loop {
        let (good, forged): (Vec<Header>, Vec<Header>) = drain(&sub)?.into_iter().partition(|h| {
            h.protocol != PROTOCOL_VERSION || coordinator.is_none_or(|k| verify(h, k))
        });
        refused.header.forged += forged.len() as u64;
        if let Some(h) = good.into_iter().next_back() {
            break h;
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(Joined::Interrupted);
        }
        if t0.elapsed().as_secs_f64() > timeout_s {
            return Err(ProtocolError::NoHeader {
                timeout_s,
                prefix: prefix.to_string(),
            });
        }
        // The header has no event; a 1 ms poll while the coordinator starts costs nothing.
        std::thread::sleep(std::time::Duration::from_millis(1));
    };
    Ok(if header.protocol != PROTOCOL_VERSION {
        Joined::Refused(format!(
            "coordinator speaks protocol {}, this process {PROTOCOL_VERSION}",
            header.protocol
        ))
    } else if header.scenario_hash != scenario_hash {
        Joined::Refused(format!(
            "scenario hash mismatch (coordinator {:016x}, this process {scenario_hash:016x}): the processes were started with different scenarios",
            header.scenario_hash
        ))
    } else {
        Joined::Header(header)
    })
}

/// The ports a participant announced itself with; keep it alive for the run (a publisher's
/// samples can go with it).
pub struct Announced {
    _publisher: PublisherOf<Hello>,
    _notifier: NotifierPort,
}

impl std::fmt::Debug for Announced {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Announced")
    }
}

/// Announces a participant to the coordinator: its role, robot index, and scenario hash.
pub fn announce(
    node: &Node<Ipc>,
    limits: &Limits,
    role: Role,
    robot: RobotId,
    scenario_hash: u64,
    key: &ControlKey,
) -> Result<Announced, ProtocolError> {
    let publisher = publisher(&hello_channel(node, limits)?, "hello")?;
    let notifier = notifier(&event_channel(node, limits, "hello.ev")?, "hello.ev")?;
    let hello = Hello {
        protocol: PROTOCOL_VERSION,
        role: role as u8,
        robot: robot.0,
        scenario_hash,
        pid: std::process::id(),
        tag: [0; TAG_LEN],
    };
    send(&publisher, Some(&notifier), sign(hello, key))?;
    Ok(Announced {
        _publisher: publisher,
        _notifier: notifier,
    })
}

/// How long a participant waits without ticks before it asks whether the coordinator is still
/// alive (through iceoryx2's node list; cheap): a dead coordinator is noticed within about this
/// plus one wait (100 ms), well inside the 1 s the launcher allows.
pub const LIVENESS_CHECK: std::time::Duration = std::time::Duration::from_millis(250);

/// True while the run's coordinator is alive.
pub fn coordinator_alive(prefix: &str) -> Result<bool, ProtocolError> {
    Ok(list_nodes(prefix)?
        .iter()
        .any(|(n, alive)| n == "coordinator" && *alive))
}

/// True while process `pid` of this host runs (exists and is not a zombie waiting for its
/// parent): a participant's liveness, from the pid its hello announced. Reading
/// `/proc/<pid>/stat` costs microseconds; listing the run's nodes ([`list_nodes`]) reads every
/// node's details file. A pid reused after a death reads as alive.
pub fn process_alive(pid: u32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // `pid (comm) state ...`: the command may hold spaces and parentheses, the state follows
    // the last `)`.
    stat.rsplit_once(')')
        .and_then(|(_, rest)| rest.trim_start().chars().next())
        .is_some_and(|state| state != 'Z' && state != 'X')
}

/// How many publishers a channel has now (to wait until a sender is there).
pub fn publisher_count<T: std::fmt::Debug + ZeroCopySend + 'static>(f: &PubSub<T>) -> usize {
    f.dynamic_config().number_of_publishers()
}

/// How many subscribers a channel has now (to wait until a receiver listens).
pub fn subscriber_count<T: std::fmt::Debug + ZeroCopySend + 'static>(f: &PubSub<T>) -> usize {
    f.dynamic_config().number_of_subscribers()
}

/// A subscriber (with the header's history for `history = 1`).
pub fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    f: &PubSub<T>,
    what: &str,
    history: usize,
) -> Result<Subscriber<Ipc, T, ()>, ProtocolError> {
    let b = f.subscriber_builder();
    let b = if history > 0 {
        b.history_request(history)
    } else {
        b
    };
    b.create()
        .map_err(|e| ipc_err(format!("subscriber on {what}"))(e))
}

/// A notifier.
pub fn notifier(f: &Event, what: &str) -> Result<Notifier<Ipc>, ProtocolError> {
    f.notifier_builder()
        .create()
        .map_err(|e| ipc_err(format!("notifier on {what}"))(e))
}

/// A listener.
pub fn listener(f: &Event, what: &str) -> Result<Listener<Ipc>, ProtocolError> {
    f.listener_builder()
        .create()
        .map_err(|e| ipc_err(format!("listener on {what}"))(e))
}

/// Sends one value and wakes the listeners.
pub fn send<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    p: &Publisher<Ipc, T, ()>,
    n: Option<&Notifier<Ipc>>,
    value: T,
) -> Result<(), ProtocolError> {
    p.send_copy(value).map_err(|e| ipc_err("send")(e))?;
    if let Some(n) = n {
        n.notify().map_err(|e| ipc_err("notify")(e))?;
    }
    Ok(())
}

/// Drains every sample waiting on a subscriber.
pub fn drain<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    s: &Subscriber<Ipc, T, ()>,
) -> Result<Vec<T>, ProtocolError> {
    let mut out = Vec::new();
    while let Some(sample) = s.receive().map_err(|e| ipc_err("receive")(e))? {
        out.push(*sample.payload());
    }
    Ok(out)
}

/// Drains every sample waiting on a subscriber, except those sent by `skip` (a bridge's own
/// publishers, so that it never relays back what it relayed in).
pub fn drain_except<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    s: &Subscriber<Ipc, T, ()>,
    skip: &[UniquePublisherId],
) -> Result<Vec<T>, ProtocolError> {
    let mut out = Vec::new();
    while let Some(sample) = s.receive().map_err(|e| ipc_err("receive")(e))? {
        if !skip.contains(&sample.header().publisher_id()) {
            out.push(*sample.payload());
        }
    }
    Ok(out)
}

/// The prefix of host `host`'s services in a run split over hosts: the coordinator's host (0)
/// keeps the run's prefix, so that `launch top --prefix` and the attacker find it; host `k`
/// adds `h<k>_`. No service, node or shared-memory segment of one host is visible from
/// another.
pub fn host_prefix(prefix: &str, host: usize) -> String {
    if host == 0 {
        prefix.to_string()
    } else {
        format!("{prefix}h{host}_")
    }
}

/// Waits up to `timeout` for a wake-up on `l` (events are consumed; the caller then drains).
/// A signal arriving during the wait is a wake-up too: the caller checks its stop flag next.
pub fn wait(l: &Listener<Ipc>, timeout: std::time::Duration) -> Result<(), ProtocolError> {
    match l.timed_wait(|_| {}, timeout) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(ipc_err("wait")(e)),
    }
}

/// A unique run prefix: `sc_<pid>_<nanoseconds>_`.
pub fn unique_prefix() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    format!("sc_{}_{}_", std::process::id(), nanos)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefixes_too_long_for_the_event_sockets_are_refused_by_name() {
        let longest = format!("sc_{}_", "x".repeat(MAX_PREFIX - 4));
        assert_eq!(longest.len(), MAX_PREFIX);
        assert!(config_for(&longest).is_ok());
        let e = config_for(&format!("{longest}h1_"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("56 characters") && e.contains("at most 53"),
            "{e}"
        );
        assert_eq!(host_prefix("sc_1_", 0), "sc_1_");
        assert_eq!(host_prefix("sc_1_", 2), "sc_1_h2_");
    }

    /// A service id as iceoryx2 writes it.
    const H: &str = "0354a209029e7d094a819e2d4030ea331e6caaf0";

    /// One file of each of iceoryx2's shapes for `prefix` (as seen in a live run).
    fn files_of(prefix: &str) -> Vec<String> {
        [
            format!("{H}_1029966501081917641273265620319.data"),
            format!("{H}_1029966501067410160183184196958.dynamic"),
            format!("{H}_396141200986044805286985729375.event_mgmt"),
            format!("{H}_633825688496082587358649648478_871510176053379547265847264607.connection"),
            "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt".to_string(),
            "237684875939039668657840981343.event".to_string(),
            format!("{H}.service"),
            "79228550951578982520402740574.node_monitor".to_string(),
            "79228550951578982520402740574.node_monitor_owner_lock".to_string(),
            format!("{H}.service_tag"),
            "1029966666368314607896962795914.port_tag".to_string(),
            "node.details".to_string(),
        ]
        .iter()
        .map(|rest| format!("{prefix}{rest}"))
        .collect()
    }

    #[test]
    fn a_run_owns_its_files_and_none_of_a_run_whose_prefix_extends_its_own() {
        for own in files_of("run_") {
            assert!(is_own_file("run_", &own), "{own}");
        }
        // Prefixes that extend `run_`: another run's, a host's of this run, one that adds
        // digits or a whole service id; none of their files is `run_`'s.
        for longer in [
            "run_x_",
            "run_h1_",
            "run_123_",
            &format!("run_{H}_"),
            "run_7_9_",
        ] {
            for theirs in files_of(longer) {
                assert!(is_own_file(longer, &theirs), "{theirs}");
                assert!(!is_own_file("run_", &theirs), "{theirs} taken for run_'s");
            }
        }
        for other in [
            "run_tick",
            "run_.data",
            "run_12.data",
            "run_abc.event",
            "other_node.details",
        ] {
            assert!(!is_own_file("run_", other), "{other}");
        }
    }

    #[test]
    fn stale_run_files_are_recognised_by_their_exact_prefix() {
        let run = "sc_123_456789_";
        for f in files_of(run) {
            assert_eq!(creator_of(&f), Some((123, run.to_string())), "{f}");
        }
        for f in files_of(&host_prefix(run, 2)) {
            assert_eq!(
                creator_of(&f),
                Some((123, "sc_123_456789_h2_".to_string())),
                "{f}"
            );
        }
        let mine = format!("{}{H}.service", unique_prefix());
        assert_eq!(creator_of(&mine).map(|c| c.0), Some(std::process::id()));
        // A prefix that extends a run's (but is no host's) is not that run's.
        for other in files_of("sc_123_456789_x_").into_iter().chain([
            "sc_abc_1_x".to_string(),
            "sc_1_x".into(),
            "iox2_1_2_x".into(),
            "sc_1_2".into(),
        ]) {
            assert_eq!(creator_of(&other), None, "{other}");
        }
    }

    #[test]
    fn prefixes_are_checked_by_name() {
        assert!(valid_prefix("sc_1_2_").is_ok());
        for bad in ["", "a/b_", "no_end", "sp ace_", "x\\y_"] {
            let e = valid_prefix(bad).unwrap_err();
            assert!(e.contains("ending with '_'"), "{bad}: {e}");
        }
    }

    /// A robot's acknowledgement of step `u` with `flags`, a solve (ok or not) or none.
    fn ack_of(
        u: u64,
        flags: u32,
        solve: Option<(bool, u32)>,
        refused: [u32; REFUSAL_REASONS],
    ) -> Telemetry {
        let mut t = Telemetry::ack(u, RobotId(2));
        t.flags = flags;
        t.d = [0.5, -(u as f64)];
        t.mpc = MpcStatus::Solved as u8;
        if let Some((ok, us)) = solve {
            t.solve_attempted = 1;
            t.solve_ok = ok as u8;
            t.solve_us = us;
            t.solve_iterations = 17;
        }
        Telemetry { refused, ..t }
    }

    #[test]
    fn a_monitor_entry_counts_flags_solves_and_keeps_the_last_row() {
        use common::trace::flags as f;
        let mut m = Monitor::new(RobotId(2), 4, 100, false);
        assert_eq!((m.step, m.solves, m.flagged(u32::MAX)), (NO_STEP, 0, 0));
        let mut refused = [0; REFUSAL_REASONS];
        m.observe(&ack_of(
            0,
            f::SAMPLE_FORGED | f::MISSING_SAMPLE,
            Some((true, 900)),
            refused,
        ));
        refused[Rejection::BadTag as usize] = 3;
        m.observe(&ack_of(1, f::SAMPLE_FORGED, None, refused));
        m.observe(&ack_of(
            2,
            f::MEASUREMENT_IMPLAUSIBLE | f::MEASUREMENT_INCONSISTENT,
            Some((false, 1200)),
            refused,
        ));
        // By hand: forged on steps 0 and 1, missing on 0, both measurement alarms on 2.
        assert_eq!(m.flagged(f::SAMPLE_FORGED), 2);
        assert_eq!(m.flagged(f::MISSING_SAMPLE), 1);
        assert_eq!(m.flagged(f::MEASUREMENT_ALARM), 2);
        assert_eq!(m.flagged(f::SAMPLE_ALARM), 0);
        assert_eq!(m.flagged(u32::MAX), 5);
        // The last row; the last solve (step 1 had none); two solves, one failed.
        assert_eq!((m.step, m.d), (2, [0.5, -2.0]));
        assert_eq!(
            (m.solves, m.solve_failures, m.solve_us, m.solve_iterations),
            (2, 1, 1200, 17)
        );
        assert_eq!(m.status(), MpcStatus::Solved);
        assert_eq!(m.refused[Rejection::BadTag as usize], 3);
        // It signs and verifies as every control message does.
        let key = RunKey::from_bytes([7; 32]).control_key(Signer::Coordinator);
        let signed = sign(m, &key);
        assert!(verify(&signed, &key));
        let altered = Monitor {
            steps_done: 3,
            ..signed
        };
        assert!(!verify(&altered, &key));
    }

    #[test]
    fn telemetry_carries_the_refusal_counters_by_reason() {
        let c = common::trace::NodeCounters {
            samples_rejected: [1, 2, 3, 4, 5, 6, 7],
            samples_early: u64::from(u32::MAX) + 9,
            ..Default::default()
        };
        let t = Telemetry::ack(0, RobotId(0)).with_counters(&c);
        assert_eq!(t.refused, [1, 2, 3, 4, 5, 6, 7, u32::MAX]);
        let names = refusal_names();
        assert_eq!(
            (names[5], names[6], names[7]),
            ("bad_tag", "replayed", "early")
        );
    }

    #[test]
    fn a_process_is_alive_until_it_exits_even_unreaped() {
        assert!(process_alive(std::process::id()));
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let pid = child.id();
        assert!(process_alive(pid));
        child.kill().unwrap();
        // Killed but not yet waited for: a zombie, which is not alive.
        let t0 = std::time::Instant::now();
        while process_alive(pid) {
            assert!(t0.elapsed().as_secs() < 30, "pid {pid} still alive");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(
            std::fs::metadata(format!("/proc/{pid}")).is_ok(),
            "reaped too early"
        );
        child.wait().unwrap();
        assert!(!process_alive(pid));
        assert!(!process_alive(u32::MAX));
    }
}
