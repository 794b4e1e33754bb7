//! What a recording holds: each wire message in the form a user reads, with the JSON Schema its
//! type derives (descriptions from these doc comments, units in them).
//!
//! Robots are numbered 1 to N, as in the topics, the CSV files and the command line (the wire
//! carries 0-based indices); enum codes are written by name; tags and hashes as hex strings (a
//! 64-bit hash does not fit a JSON reader's double); states, inputs and counters by named field.
//! Numbers that may be NaN or infinite are written as `null` (JSON has neither) and the schemas
//! say so. A robot's telemetry row and an edge's sample convert back to the wire's message
//! exactly ([`TelemetryView::to_wire`], [`SampleView::to_wire`]), so that a replay can check
//! their tags against the recording.

use std::borrow::Cow;

use schemars::{json_schema, JsonSchema, Schema, SchemaGenerator};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use common::math::mpc::MpcStatus;
use common::security::auth::TAG_LEN;
use common::security::sample::Origin;
use common::RobotId;
use wire::{AttackCommand, AttackTarget, Header, Hello, Role, Telemetry, Tick, TickCommand};
use wire::{CommandCounts, WireSample, REFUSAL_REASONS};

/// A robot's number as users read it: 1 to N (the wire's 0-based index plus one).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct RobotNumber(pub u32);

impl JsonSchema for RobotNumber {
    fn schema_name() -> Cow<'static, str> {
        "RobotNumber".into()
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "type": "integer",
            "minimum": 1,
            "description": "a robot's number, 1 to N (as in topics, CSV files and the command line)",
        })
    }
}

impl RobotNumber {
    /// The number of the robot of wire index `index`.
    pub fn of(index: u16) -> Self {
        Self(u32::from(index) + 1)
    }

    /// The wire's index; `None` for 0 or a number past `u16`.
    pub fn index(self) -> Option<u16> {
        self.0.checked_sub(1).and_then(|i| u16::try_from(i).ok())
    }
}

/// A real number, written as `null` where it was NaN or infinite (read back as NaN).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Real(pub f64);

impl Serialize for Real {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_f64(self.0)
    }
}

impl<'de> Deserialize<'de> for Real {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Real(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN)))
    }
}

impl JsonSchema for Real {
    fn schema_name() -> Cow<'static, str> {
        "Real".into()
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "type": ["number", "null"],
            "description": "null where the value was NaN or infinite",
        })
    }
}

/// Bytes as lowercase hex digits, two per byte.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Hex(pub Vec<u8>);

impl Serialize for Hex {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&hex::encode(&self.0))
    }
}

impl<'de> Deserialize<'de> for Hex {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        hex::decode(&s).map(Hex).map_err(serde::de::Error::custom)
    }
}

impl JsonSchema for Hex {
    fn schema_name() -> Cow<'static, str> {
        "Hex".into()
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "type": "string",
            "pattern": "^([0-9a-f]{2})*$",
            "description": "bytes as hex digits, two per byte",
        })
    }
}

/// A 32-byte tag as hex; `None` if the bytes are not 32.
fn tag_of(h: &Hex) -> Option<[u8; TAG_LEN]> {
    h.0.as_slice().try_into().ok()
}

/// A trajectory row's flag bits ([`common::trace::flags`]); the schema lists them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Flags(pub u32);

impl JsonSchema for Flags {
    fn schema_name() -> Cow<'static, str> {
        "Flags".into()
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        let bits: Vec<String> = common::trace::flags::NAMES
            .iter()
            .map(|(name, bit)| format!("{bit} {name}"))
            .collect();
        json_schema!({
            "type": "integer",
            "minimum": 0,
            "description": format!("the row's flag bits, summed: {}", bits.join(", ")),
        })
    }
}

/// A robot's state, or a difference of states.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StateView {
    /// Position (m).
    pub position: Real,
    /// Velocity (m/s).
    pub velocity: Real,
}

impl StateView {
    fn of(x: [f64; 2]) -> Self {
        Self {
            position: Real(x[0]),
            velocity: Real(x[1]),
        }
    }

    fn pair(&self) -> [f64; 2] {
        [self.position.0, self.velocity.0]
    }
}

/// The control input of a step, eq. (34): `v = v1 + v2`, saturated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct InputView {
    /// The learned feed-forward `v1`, eq. (35) (plant input units).
    pub v1: Real,
    /// The MPC's feedback `v2`, eq. (36) (plant input units).
    pub v2: Real,
    /// The command applied to the plant (plant input units).
    pub v: Real,
}

/// The fuzzy model's values at the step's state, eqs. (17)-(33).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ModelView {
    /// The estimated drift `h_hat(a(u))` (m/s).
    pub h_hat: Real,
    /// The estimated input gain `k_hat(a(u))` (m/s per input unit).
    pub k_hat: Real,
    /// The velocity prediction error `xi`, eq. (29) (m/s; NaN at step 0).
    pub xi: Real,
    /// The true input gain over the estimated one: the polytope's scale the loop ran at
    /// (ground truth, not seen by the controller).
    pub gain_ratio: Real,
}

/// The MPC's state in a step, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MpcName {
    /// Solved this step; the new gain is applied.
    Solved,
    /// Not re-solved (triggered policy); the last solved gain is applied.
    Reused,
    /// The solve failed; the last good gain is kept.
    KeptLast,
    /// No good gain yet; the fallback gain, saturated.
    Fallback,
    /// `d = 0`: nothing to do.
    Idle,
    /// Not an MPC controller (LQR, sliding mode), and acknowledgements.
    NotMpc,
    /// The offline policy's precomputed gain.
    Offline,
}

impl MpcName {
    /// From the wire's byte (an unknown byte reads as `not_mpc`, as the coordinator reads it).
    fn of(byte: u8) -> Self {
        match wire::status_from_u8(byte) {
            MpcStatus::Solved => Self::Solved,
            MpcStatus::Reused => Self::Reused,
            MpcStatus::KeptLast => Self::KeptLast,
            MpcStatus::Fallback => Self::Fallback,
            MpcStatus::Idle => Self::Idle,
            MpcStatus::NotMpc => Self::NotMpc,
            MpcStatus::Offline => Self::Offline,
        }
    }

    fn byte(self) -> u8 {
        (match self {
            Self::Solved => MpcStatus::Solved,
            Self::Reused => MpcStatus::Reused,
            Self::KeptLast => MpcStatus::KeptLast,
            Self::Fallback => MpcStatus::Fallback,
            Self::Idle => MpcStatus::Idle,
            Self::NotMpc => MpcStatus::NotMpc,
            Self::Offline => MpcStatus::Offline,
        }) as u8
    }
}

/// Neighbour samples a robot refused so far, by reason (the reasons of `summary.json`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RefusedView {
    /// Its sender is not an in-neighbour of the robot.
    pub not_a_neighbour: u32,
    /// Its state is not finite.
    pub non_finite: u32,
    /// A second sample of a step already held.
    pub duplicate: u32,
    /// Older than every sample still needed.
    pub stale: u32,
    /// Its payload names another sender or receiver than its channel.
    pub misrouted: u32,
    /// Its tag does not verify.
    pub bad_tag: u32,
    /// Its sequence number is not newer than one accepted (a replay).
    pub replayed: u32,
    /// Refused on arrival as too far ahead of the robot's step.
    pub early: u32,
}

impl RefusedView {
    fn of(c: [u32; REFUSAL_REASONS]) -> Self {
        let [not_a_neighbour, non_finite, duplicate, stale, misrouted, bad_tag, replayed, early] =
            c;
        Self {
            not_a_neighbour,
            non_finite,
            duplicate,
            stale,
            misrouted,
            bad_tag,
            replayed,
            early,
        }
    }

    fn counts(&self) -> [u32; REFUSAL_REASONS] {
        [
            self.not_a_neighbour,
            self.non_finite,
            self.duplicate,
            self.stale,
            self.misrouted,
            self.bad_tag,
            self.replayed,
            self.early,
        ]
    }
}

/// What a robot's attack-injection port did with the commands it got so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct CommandsView {
    /// Applied to the plant side or an outgoing edge.
    pub applied: u32,
    /// Authentic, but not for this robot or not applicable (refused when due).
    pub not_applied: u32,
    /// Tagged under another key than the run's attacker key.
    pub forged: u32,
    /// Authentic, but its sequence number did not grow.
    pub replayed: u32,
    /// Authentic, but over the port's queue.
    pub malformed: u32,
}

/// One robot's record of one step (`/robot/L/telemetry`): its acknowledgement of the step's
/// tick, with the trajectory's row and its counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "Telemetry")]
pub struct TelemetryView {
    /// Step `u`.
    pub step: u64,
    /// Simulated time `u Ts` (s).
    pub time_s: f64,
    /// The robot, 1 to N.
    pub robot: RobotNumber,
    /// The MPC's state this step.
    pub mpc: MpcName,
    /// Whether the MPC attempted a solve this step.
    pub solve_attempted: bool,
    /// Whether that solve was usable.
    pub solve_ok: bool,
    // No doc comment: it would replace the schema's description, which is `Flags`' own (the
    // list of the bits).
    pub flags: Flags,
    /// The solve's wall time (µs).
    pub solve_us: u32,
    /// The solve's iterations.
    pub solve_iterations: u32,
    /// The true state `a_l(u)`.
    pub state: StateView,
    /// The measurement the controller used (after the guard).
    pub measured: StateView,
    /// What the sensor read, before any screening (`null`s when the measurement was denied).
    pub sensed: StateView,
    /// The control input.
    pub input: InputView,
    /// The consensus error `d_l(u)`, eq. (4).
    pub d: StateView,
    /// The fuzzy model at the step's state.
    pub model: ModelView,
    /// Neighbour samples refused so far, by reason.
    pub refused: RefusedView,
    /// The attack-injection port's counts so far.
    pub commands: CommandsView,
    /// The robot's tag over the wire message.
    pub tag: Hex,
}

impl TelemetryView {
    /// The recorded form of a robot's telemetry, for a run of sampling time `ts_s`.
    pub fn of(t: &Telemetry, ts_s: f64) -> Self {
        let c = t.commands;
        Self {
            step: t.step,
            time_s: t.step as f64 * ts_s,
            robot: RobotNumber::of(t.robot),
            mpc: MpcName::of(t.mpc),
            solve_attempted: t.solve_attempted != 0,
            solve_ok: t.solve_ok != 0,
            flags: Flags(t.flags),
            solve_us: t.solve_us,
            solve_iterations: t.solve_iterations,
            state: StateView::of(t.state),
            measured: StateView::of(t.measured),
            sensed: StateView::of(t.sensed),
            input: InputView {
                v1: Real(t.input[0]),
                v2: Real(t.input[1]),
                v: Real(t.input[2]),
            },
            d: StateView::of(t.d),
            model: ModelView {
                h_hat: Real(t.model[0]),
                k_hat: Real(t.model[1]),
                xi: Real(t.model[2]),
                gain_ratio: Real(t.model[3]),
            },
            refused: RefusedView::of(t.refused),
            commands: CommandsView {
                applied: c.applied,
                not_applied: c.not_applied,
                forged: c.forged,
                replayed: c.replayed,
                malformed: c.malformed,
            },
            tag: Hex(t.tag.to_vec()),
        }
    }

    /// The wire message it records (a NaN comes back as the plain NaN); `None` if the robot
    /// number or the tag does not fit the wire.
    pub fn to_wire(&self) -> Option<Telemetry> {
        let c = self.commands;
        let mut t = Telemetry::ack(self.step, RobotId(self.robot.index()?));
        t.mpc = self.mpc.byte();
        t.solve_attempted = u8::from(self.solve_attempted);
        t.solve_ok = u8::from(self.solve_ok);
        t.flags = self.flags.0;
        t.solve_us = self.solve_us;
        t.solve_iterations = self.solve_iterations;
        t.state = self.state.pair();
        t.measured = self.measured.pair();
        t.sensed = self.sensed.pair();
        t.input = [self.input.v1.0, self.input.v2.0, self.input.v.0];
        t.d = self.d.pair();
        let m = &self.model;
        t.model = [m.h_hat.0, m.k_hat.0, m.xi.0, m.gain_ratio.0];
        t.refused = self.refused.counts();
        t.commands = CommandCounts {
            applied: c.applied,
            not_applied: c.not_applied,
            forged: c.forged,
            replayed: c.replayed,
            malformed: c.malformed,
        };
        t.tag = tag_of(&self.tag)?;
        Some(t)
    }

    /// Whether any of its numbers was written as `null` (so that the wire's bits of it are
    /// lost unless it was the plain NaN): a NaN among them, as a JSON number is never NaN.
    pub fn has_null(&self) -> bool {
        let (i, m) = (&self.input, &self.model);
        [self.state, self.measured, self.sensed, self.d]
            .iter()
            .flat_map(|s| [s.position, s.velocity])
            .chain([i.v1, i.v2, i.v, m.h_hat, m.k_hat, m.xi, m.gain_ratio])
            .any(|r| r.0.is_nan())
    }
}

/// A participant's acknowledgement of a tick (`/attacker/ack`, `/recorder/ack`): a telemetry
/// message with nothing but its step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "Ack")]
pub struct AckView {
    /// The step acknowledged.
    pub step: u64,
    /// Simulated time of the step (s).
    pub time_s: f64,
    /// The participant's tag.
    pub tag: Hex,
}

impl AckView {
    /// The recorded form of an acknowledgement.
    pub fn of(t: &Telemetry, ts_s: f64) -> Self {
        Self {
            step: t.step,
            time_s: t.step as f64 * ts_s,
            tag: Hex(t.tag.to_vec()),
        }
    }
}

/// Who the sender of a sample is in truth (the testbed's ground truth for its counters; the
/// robots never see it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OriginName {
    /// The sender, honest.
    Genuine,
    /// The sender, compromised: correctly tagged, wrong content (a Byzantine insider).
    Insider,
    /// Someone else under the sender's identity (forged or replayed).
    Outsider,
}

/// A state sample on a graph edge (`/edge/M/L`: from robot M to robot L).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "Sample")]
pub struct SampleView {
    /// The sender the payload names, 1 to N (a forgery may name another than the channel's).
    pub from: RobotNumber,
    /// The receiver the payload names, 1 to N.
    pub to: RobotNumber,
    /// Sequence number on its edge (from 1).
    pub seq: u64,
    /// The step at which the state was measured.
    pub step: u64,
    /// Simulated time of that step (s).
    pub time_s: f64,
    /// The measured state sent.
    pub state: StateView,
    /// The sender's tag (zeros when authentication is off).
    pub tag: Hex,
    /// Who sent it in truth.
    pub origin: OriginName,
}

impl SampleView {
    /// The recorded form of a sample.
    pub fn of(s: &WireSample, ts_s: f64) -> Self {
        Self {
            from: RobotNumber::of(s.from),
            to: RobotNumber::of(s.to),
            seq: s.seq,
            step: s.step,
            time_s: s.step as f64 * ts_s,
            state: StateView::of(s.state),
            tag: Hex(s.tag.to_vec()),
            origin: match Origin::from_u8(s.origin) {
                Origin::Genuine => OriginName::Genuine,
                Origin::Insider => OriginName::Insider,
                Origin::Outsider => OriginName::Outsider,
            },
        }
    }

    /// The wire message it records; `None` if a robot number or the tag does not fit.
    pub fn to_wire(&self) -> Option<WireSample> {
        Some(WireSample {
            from: self.from.index()?,
            to: self.to.index()?,
            seq: self.seq,
            step: self.step,
            state: self.state.pair(),
            tag: tag_of(&self.tag)?,
            origin: match self.origin {
                OriginName::Genuine => Origin::Genuine,
                OriginName::Insider => Origin::Insider,
                OriginName::Outsider => Origin::Outsider,
            } as u8,
        })
    }
}

/// The run's header (`/header`), published once by the coordinator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "Header")]
pub struct HeaderView {
    /// The coordinator's protocol version.
    pub protocol: u32,
    /// Robots in the run.
    pub robots: u32,
    /// Steps in the run.
    pub steps: u64,
    /// The hash of the coordinator's scenario (hex).
    pub scenario_hash: String,
    /// Real time (true) or lockstep.
    pub realtime: bool,
    /// The coordinator's process id.
    pub pid: u32,
    /// The coordinator's tag.
    pub tag: Hex,
}

impl HeaderView {
    /// The recorded form of the header.
    pub fn of(h: &Header) -> Self {
        Self {
            protocol: h.protocol,
            robots: h.robots,
            steps: h.steps,
            scenario_hash: format!("{:016x}", h.scenario_hash),
            realtime: h.realtime != 0,
            pid: h.pid,
            tag: Hex(h.tag.to_vec()),
        }
    }
}

/// A participant's role, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RoleName {
    /// A robot.
    Agent,
    /// The attacker.
    Attacker,
    /// The message recorder.
    Recorder,
    /// A byte this version does not know.
    Unknown,
}

/// A participant announcing itself (`/hello`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "Hello")]
pub struct HelloView {
    /// Its protocol version.
    pub protocol: u32,
    /// Its role.
    pub role: RoleName,
    /// The robot, 1 to N (agents only; null for the others).
    pub robot: Option<RobotNumber>,
    /// The hash of its scenario (hex).
    pub scenario_hash: String,
    /// Its process id.
    pub pid: u32,
    /// Its tag.
    pub tag: Hex,
}

impl HelloView {
    /// The recorded form of a hello.
    pub fn of(h: &Hello) -> Self {
        let role = match Role::try_from(h.role) {
            Ok(Role::Agent) => RoleName::Agent,
            Ok(Role::Attacker) => RoleName::Attacker,
            Ok(Role::Recorder) => RoleName::Recorder,
            Err(_) => RoleName::Unknown,
        };
        Self {
            protocol: h.protocol,
            role,
            robot: (role == RoleName::Agent).then(|| RobotNumber::of(h.robot)),
            scenario_hash: format!("{:016x}", h.scenario_hash),
            pid: h.pid,
            tag: Hex(h.tag.to_vec()),
        }
    }
}

/// What a tick asks for, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TickName {
    /// Run the step.
    Step,
    /// The run is over: exit.
    Stop,
    /// Send the end-of-run report.
    Report,
    /// A byte this version does not know (participants ignore it).
    Unknown,
}

/// The coordinator's clock (`/tick`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "Tick")]
pub struct TickView {
    /// The step to run.
    pub step: u64,
    /// Simulated time of the step (s).
    pub time_s: f64,
    /// What the tick asks for.
    pub command: TickName,
    /// The coordinator's tag.
    pub tag: Hex,
}

impl TickView {
    /// The recorded form of a tick.
    pub fn of(t: &Tick, ts_s: f64) -> Self {
        Self {
            step: t.step,
            time_s: t.step as f64 * ts_s,
            command: match TickCommand::try_from(t.command) {
                Ok(TickCommand::Step) => TickName::Step,
                Ok(TickCommand::Stop) => TickName::Stop,
                Ok(TickCommand::Report) => TickName::Report,
                Err(_) => TickName::Unknown,
            },
            tag: Hex(t.tag.to_vec()),
        }
    }
}

/// What an attack command sets, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AttackMode {
    /// Plant: the sensor reads (with the bias and scale below).
    Sense,
    /// Plant: the measurement is denied (denial of service).
    Deny,
    /// Edge: samples go out as they are.
    Keep,
    /// Edge: samples are dropped.
    Jam,
    /// Edge: `value` is added to each sample's state.
    Add,
    /// Edge: each sample's state is set to `value`.
    Set,
    /// Edge: each sample is replaced by the one `lag` steps older.
    Replay,
    /// A target or mode this version does not know (the robot refuses it).
    Unknown,
}

/// A command to a robot's attack-injection port (`/attack/L`), as the attacker sent it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "AttackCommand")]
pub struct AttackView {
    /// The robot whose port it is for, 1 to N.
    pub robot: RobotNumber,
    /// For edge commands, the receiver of the tampered edge, 1 to N (null for the plant).
    pub receiver: Option<RobotNumber>,
    /// What it sets: the plant side (sensor and actuator) or an outgoing edge.
    pub target: String,
    /// How.
    pub mode: AttackMode,
    /// Replay lag (steps; edge replay only).
    pub lag: u32,
    /// The first step it applies to (null: at once).
    pub from_step: Option<u64>,
    /// Plant: the sensor bias, eq. (14) (m, m/s). Edge: the value added or set.
    pub value: StateView,
    /// Plant: the sensor scale (1: none).
    pub sensor_scale: Real,
    /// Plant: the actuator bias, eq. (15) (plant input units).
    pub actuator_bias: Real,
    /// Sequence number (the attacker's clock in µs, strictly increasing).
    pub seq: u64,
    /// The attacker's tag.
    pub tag: Hex,
}

impl AttackView {
    /// The recorded form of an attack command.
    pub fn of(a: &AttackCommand) -> Self {
        let target = AttackTarget::try_from(a.target).ok();
        let mode = match (target, a.mode) {
            (Some(AttackTarget::Plant), 0) => AttackMode::Sense,
            (Some(AttackTarget::Plant), 1) => AttackMode::Deny,
            (Some(AttackTarget::Edge), 0) => AttackMode::Keep,
            (Some(AttackTarget::Edge), 1) => AttackMode::Jam,
            (Some(AttackTarget::Edge), 2) => AttackMode::Add,
            (Some(AttackTarget::Edge), 3) => AttackMode::Set,
            (Some(AttackTarget::Edge), 4) => AttackMode::Replay,
            _ => AttackMode::Unknown,
        };
        Self {
            robot: RobotNumber::of(a.robot),
            receiver: (target == Some(AttackTarget::Edge)).then(|| RobotNumber::of(a.receiver)),
            target: match target {
                Some(AttackTarget::Plant) => "plant".into(),
                Some(AttackTarget::Edge) => "edge".into(),
                None => format!("unknown {}", a.target),
            },
            mode,
            lag: a.lag,
            from_step: (a.step != 0).then_some(a.step),
            value: StateView::of(a.value),
            sensor_scale: Real(a.sensor_scale),
            actuator_bias: Real(a.actuator_bias),
            seq: a.seq,
            tag: Hex(a.tag.to_vec()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::RECORDER;

    fn telemetry() -> Telemetry {
        let mut t = Telemetry::ack(12, RobotId(2));
        t.mpc = MpcStatus::Offline as u8;
        t.solve_attempted = 1;
        t.flags = common::trace::flags::SATURATED | common::trace::flags::SAMPLE_TRIMMED;
        t.state = [0.1 + 0.2, -1.0 / 3.0];
        t.measured = [1e-300, 5e300];
        t.sensed = [f64::NAN, f64::NAN];
        t.input = [0.25, -0.125, 0.125];
        t.d = [std::f64::consts::PI, -0.0];
        t.model = [1.0, 2.0, f64::NAN, 0.9];
        t.refused = [1, 2, 3, 4, 5, 6, 7, 8];
        t.commands.applied = 3;
        t.commands.malformed = 1;
        t.tag = std::array::from_fn(|i| i as u8 * 7);
        t
    }

    #[test]
    fn a_telemetry_row_comes_back_as_the_wire_bytes() {
        let t = telemetry();
        let json = serde_json::to_string(&TelemetryView::of(&t, 0.05)).unwrap();
        let back: TelemetryView = serde_json::from_str(&json).unwrap();
        assert!(back.has_null());
        let w = back.to_wire().unwrap();
        // Field by field, NaN as NaN (the plain one: what the robot wrote here).
        assert_eq!(w.robot, 2);
        assert_eq!(back.robot, RobotNumber(3));
        assert_eq!(format!("{w:?}"), format!("{t:?}"));
        assert_eq!(w.state[0].to_bits(), t.state[0].to_bits());
        assert_eq!(w.d[1].to_bits(), (-0.0f64).to_bits());
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["mpc"], "offline");
        assert_eq!(v["robot"], 3);
        assert_eq!(v["sensed"]["position"], serde_json::Value::Null);
        assert_eq!(v["refused"]["bad_tag"], 6);
        assert_eq!(v["refused"]["early"], 8);
        assert_eq!(v["tag"].as_str().unwrap().len(), 2 * TAG_LEN);
        assert!(v["tag"].as_str().unwrap().starts_with("00070e15"));
        assert_eq!(v["time_s"], 12.0 * 0.05);
    }

    #[test]
    fn a_sample_comes_back_as_the_wire_bytes() {
        let s = WireSample {
            from: 0,
            to: 3,
            seq: 9,
            step: 8,
            state: [0.5, f64::NAN],
            tag: [0xab; TAG_LEN],
            origin: Origin::Insider as u8,
        };
        let json = serde_json::to_string(&SampleView::of(&s, 0.05)).unwrap();
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!((v["from"].clone(), v["to"].clone()), (1.into(), 4.into()));
        assert_eq!(v["origin"], "insider");
        let back: SampleView = serde_json::from_str(&json).unwrap();
        assert_eq!(format!("{:?}", back.to_wire().unwrap()), format!("{s:?}"));
    }

    #[test]
    fn a_view_that_does_not_fit_the_wire_is_refused() {
        let mut v = TelemetryView::of(&telemetry(), 0.05);
        v.robot = RobotNumber(0);
        assert!(v.to_wire().is_none());
        let mut v = TelemetryView::of(&telemetry(), 0.05);
        v.tag = Hex(vec![1, 2, 3]);
        assert!(v.to_wire().is_none());
        assert!(serde_json::from_str::<Hex>("\"abc\"").is_err());
        assert_eq!(RobotNumber(65536).index(), Some(65535));
        assert_eq!(RobotNumber(65537).index(), None);
    }

    #[test]
    fn the_refusal_fields_are_the_reasons_in_order() {
        let v = serde_json::to_value(RefusedView::of(std::array::from_fn(|i| i as u32))).unwrap();
        assert_eq!(v.as_object().unwrap().len(), REFUSAL_REASONS);
        for (i, name) in wire::refusal_names().iter().enumerate() {
            assert_eq!(v[name], i as u64, "{name}");
        }
    }

    #[test]
    fn enum_codes_are_written_by_name() {
        let hello = Hello {
            protocol: 4,
            role: Role::Recorder as u8,
            robot: RECORDER.0,
            scenario_hash: u64::MAX,
            pid: 7,
            tag: [0; TAG_LEN],
        };
        let v = serde_json::to_value(HelloView::of(&hello)).unwrap();
        assert_eq!(v["role"], "recorder");
        assert_eq!(v["robot"], serde_json::Value::Null);
        assert_eq!(v["scenario_hash"], "ffffffffffffffff");
        let tick = Tick::new(3, TickCommand::Report);
        assert_eq!(
            serde_json::to_value(TickView::of(&tick, 0.1)).unwrap()["command"],
            "report"
        );
        let mut bad = Tick::new(3, TickCommand::Step);
        bad.command = 9;
        assert_eq!(TickView::of(&bad, 0.1).command, TickName::Unknown);
        let e = AttackCommand::edge(
            RobotId(1),
            RobotId(2),
            0,
            common::security::attack::Tamper::Replay(4),
        );
        let v = serde_json::to_value(AttackView::of(&e)).unwrap();
        assert_eq!(
            (&v["target"], &v["mode"], &v["receiver"], &v["from_step"]),
            (
                &"edge".into(),
                &"replay".into(),
                &3.into(),
                &serde_json::Value::Null
            )
        );
        for (byte, name) in [
            (0u8, MpcName::Solved),
            (6, MpcName::Offline),
            (200, MpcName::NotMpc),
        ] {
            assert_eq!(MpcName::of(byte), name);
        }
    }
}
