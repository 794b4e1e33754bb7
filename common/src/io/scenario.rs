//! Scenarios: one TOML file holds every parameter of a run.
//!
//! [`Scenario::default`] is the paper's example (Table 1, eqs. 93, 94, 96, `Y_d`, `Y_v`) plus the
//! values the paper does not give, each chosen and documented on its field. The bundled
//! `scenarios/paper.toml` spells out the same values and a test keeps the two equal.
//!
//! Unknown fields are errors (serde `deny_unknown_fields`); invalid values are errors that name
//! the field and, when it came from a file, the line. `--set key=value` overrides any field.

use nalgebra::Matrix2;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use thiserror::Error;

use crate::io::source::{self, SourceError};
use crate::limits;

use crate::math::control::{
    ControllerParams, FeedbackKind, Feedforward, FeedforwardKind, SmcGains,
};
use crate::math::estimator::{FuzzyModel, LearningParams, NominalModel};
use crate::math::fuzzy::{FuzzyKind, FuzzyShape, Level};
use crate::math::graph::{Graph, GraphError};
use crate::math::lmi::{Backend, SolverSettings};
use crate::math::mpc::ResolvePolicy;
use crate::math::offline::{OfflineDesign, OfflineSets};
use crate::math::plant::DuffingParams;
use crate::math::theorem::{ErrorModel, TheoremParams};
use crate::sim::robot::{PlantParams, RobotParams};
use crate::sim::runner::RunParams;
use crate::{RobotId, State};

/// The paper's scenario file, bundled.
pub const PAPER_TOML: &str = include_str!("../../../scenarios/paper.toml");

/// The sections a scenario file must state (the rest default to the paper's values).
pub const REQUIRED_SECTIONS: [&str; 2] = ["run", "graph"];

/// Errors loading a scenario.
#[derive(Debug, Error)]
pub enum ScenarioError {
    /// The file could not be read, or is not TOML of the right shape.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// A value that parses but is not valid.
    #[error("{}: {field}: {reason}", location(.origin, *.line))]
    Invalid {
        /// File name or `--set`.
        origin: String,
        /// 1-based line of the field in the file, when known.
        line: Option<usize>,
        /// Dotted field path, e.g. `fuzzy.levels[1]`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A malformed `--set` argument.
    #[error("--set {arg}: {reason}")]
    Override {
        /// The argument.
        arg: String,
        /// What is wrong.
        reason: String,
    },
}

fn location(origin: &str, line: Option<usize>) -> String {
    match line {
        Some(l) => format!("{origin}:{l}"),
        None => origin.to_string(),
    }
}

/// Sampling, horizon and initial conditions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Sample period `Ts` in seconds. Not given by the paper; 0.05 s leaves Theorem 5.1 more room
    /// than 0.01 s.
    pub ts_s: f64,
    /// Run length in seconds (the paper's figures span 20 s).
    pub duration_s: f64,
    /// Initial state `[position, velocity]` of each robot; their number is the number of robots.
    /// Not given by the paper; chosen spread over [-1, 1] so that every robot must move.
    #[serde(deserialize_with = "crate::pairs::pairs")]
    pub initial_states: Vec<[f64; 2]>,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            ts_s: 0.05,
            duration_s: 20.0,
            initial_states: vec![[1.0, 0.0], [-0.8, 0.5], [0.6, -0.4], [-1.0, 0.3]],
        }
    }
}

/// Graph topologies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Topology {
    /// The adjacency matrix given in `graph.adjacency`.
    Custom,
    /// Bidirectional ring.
    Ring,
    /// Complete graph.
    Complete,
    /// Each robot hears its `graph.k` nearest on each side of the ring.
    Circulant,
    /// Erdos-Renyi: each pair linked (both ways) with probability `graph.p`, seeded by
    /// `graph.seed`.
    Random,
    /// `graph.r`-robust by construction (preferential attachment onto a complete core), seeded
    /// by `graph.seed`.
    Robust,
}

/// The communication graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraphSection {
    /// Which topology.
    pub topology: Topology,
    /// `phi[l][m] = 1` if robot `l` hears robot `m` (eq. 93 by default). Used when `custom`.
    pub adjacency: Vec<Vec<i64>>,
    /// `circulant`: neighbours on each side.
    pub k: usize,
    /// `random`: probability of each link.
    pub p: f64,
    /// `robust`: the robustness `r` the construction guarantees.
    pub r: usize,
    /// `random` and `robust`: the generator's seed.
    pub seed: u64,
}

impl Default for GraphSection {
    fn default() -> Self {
        Self {
            topology: Topology::Custom,
            adjacency: vec![
                vec![0, 1, 1, 1],
                vec![0, 0, 1, 1],
                vec![0, 0, 0, 1],
                vec![0, 0, 0, 0],
            ],
            k: 2,
            p: 0.3,
            r: 2,
            seed: 1,
        }
    }
}

/// The delay `T` (samples): neighbour samples are used `T` steps late and the plant's delayed
/// terms lag by `tau = T Ts` (eqs. 1, 94).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DelaySection {
    /// `T >= 1` (the paper's Table 2 uses 1, 5, 10).
    pub samples: usize,
}

impl Default for DelaySection {
    fn default() -> Self {
        Self { samples: 1 }
    }
}

/// The fuzzy systems `h_hat`, `k_hat` and their learning law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FuzzySection {
    /// `t3` (the paper's), `t2` (first level only) or `t1` (crisp).
    pub kind: FuzzyKind,
    /// Set centres, Table 1: -1, 0, 1.
    pub centres: Vec<f64>,
    /// Left width. Table 1 gives 0.5, which fires no rule at inputs exactly between centres and
    /// predicted 10-30% worse in the feasibility study; 1.0 is used (every clamped input fires).
    pub width_left: f64,
    /// Right width (see `width_left`).
    pub width_right: f64,
    /// Levels `[r_lower, r_upper]`, Table 1: (0.2, 0.7), (0.3, 0.8), (0.4, 0.9).
    #[serde(deserialize_with = "crate::pairs::pairs")]
    pub levels: Vec<[f64; 2]>,
    /// Inputs are `a / input_scale` before clamping to the universe (states reach about +-8).
    #[serde(deserialize_with = "crate::pairs::pair")]
    pub input_scale: [f64; 2],
    /// Normalised learning rate `mu` (0 < mu < 2). 1.0 removes the whole prior error at the
    /// learned point; it tracks the forcing with about one step of lag (0.5 lagged two steps
    /// and doubled the velocity prediction error).
    pub rate: f64,
    /// Step weight `rho` of `k` (1/v^2 units): `k` takes `rho v^2 / (1 + rho v^2)` of each
    /// correction, about 4% at the typical `|v| ~ 60`. With 0 (no `k` learning) or 1e-4 the
    /// velocity error spiked more in the paper scenario.
    pub k_weight: f64,
    /// Initial `k_hat` as a multiple of `Ts` (the true discrete gain is about `Ts`): an overestimate.
    pub k_init_ts: f64,
    /// Lower projection bound of `k_hat`, multiple of `Ts`.
    pub k_min_ts: f64,
    /// Upper projection bound of `k_hat`, multiple of `Ts`.
    pub k_max_ts: f64,
    /// Bound on the `h` consequents.
    pub h_bound: f64,
    /// Initial width of the `h` interval consequents.
    pub spread: f64,
}

impl Default for FuzzySection {
    fn default() -> Self {
        Self {
            kind: FuzzyKind::T3,
            centres: vec![-1.0, 0.0, 1.0],
            width_left: 1.0,
            width_right: 1.0,
            levels: vec![[0.2, 0.7], [0.3, 0.8], [0.4, 0.9]],
            input_scale: [8.0, 8.0],
            rate: 1.0,
            k_weight: 1e-5,
            k_init_ts: 2.0,
            k_min_ts: 0.1,
            k_max_ts: 10.0,
            h_bound: 100.0,
            spread: 0.0,
        }
    }
}

/// A named controller: a feed-forward and a feedback ([`ControllerKind::parts`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    /// The paper's: learned fuzzy `v1` + Theorem 5.1 `v2`.
    Proposed,
    /// A standard robust MPC: nominal `v1` + the LMI MPC without the delayed term
    /// (Theorem 5.1 with `alpha_e = 0`, which is Kothare et al.'s 1996 robust MPC).
    StandardMpc,
    /// Nominal `v1` + LQR (discrete Riccati) on the nominal error model.
    Lqr,
    /// Nominal `v1` + sliding mode on the nominal error model.
    SlidingMode,
}

impl ControllerKind {
    /// The preset's feed-forward and feedback.
    pub fn parts(self) -> (FeedforwardKind, FeedbackKind) {
        match self {
            ControllerKind::Proposed => (FeedforwardKind::Learned, FeedbackKind::Theorem51),
            ControllerKind::StandardMpc => (FeedforwardKind::Nominal, FeedbackKind::StandardMpc),
            ControllerKind::Lqr => (FeedforwardKind::Nominal, FeedbackKind::Lqr),
            ControllerKind::SlidingMode => (FeedforwardKind::Nominal, FeedbackKind::SlidingMode),
        }
    }
}

/// The control law: a preset, whose feed-forward and feedback can each be replaced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlSection {
    /// The preset: `proposed`, `standard_mpc`, `lqr`, `sliding_mode`.
    pub kind: ControllerKind,
    /// Replaces the preset's feed-forward: `none`, `nominal`, `learned`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feedforward: Option<FeedforwardKind>,
    /// Replaces the preset's feedback: `theorem51`, `standard_mpc`, `lqr`, `sliding_mode`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feedback: Option<FeedbackKind>,
    /// `(eta_1, eta_2)`, the second row of `alpha_l` (eq. 96: 0.1, 0.1).
    #[serde(deserialize_with = "crate::pairs::pair")]
    pub eta: [f64; 2],
    /// Divide `v2` by `k_hat` kept in [`Scenario::certified_gain_range`] instead of by `k_hat`
    /// itself: then every input gain the prior allows (`nominal.input_gain` within
    /// `nominal.input_gain_tolerance`) leaves the ratio true/assumed gain inside
    /// `mpc.gamma_scales`, and Theorem 5.1's polytope holds the running loop's input gain by
    /// design. Off, the learned `k_hat` (0.08-0.09 against a true 0.05 in the paper scenario)
    /// puts that ratio at 0.5-0.65, outside the polytope.
    pub certify_gain: bool,
}

impl Default for ControlSection {
    fn default() -> Self {
        Self {
            kind: ControllerKind::Proposed,
            feedforward: None,
            feedback: None,
            eta: [0.1, 0.1],
            certify_gain: false,
        }
    }
}

impl ControlSection {
    /// The feed-forward and feedback that run: the preset's, with the replacements.
    pub fn parts(&self) -> (FeedforwardKind, FeedbackKind) {
        let (ff, fb) = self.kind.parts();
        (self.feedforward.unwrap_or(ff), self.feedback.unwrap_or(fb))
    }
}

/// When the MPC re-solves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResolveMode {
    /// Every step (the paper's receding horizon).
    EveryStep,
    /// Only when the Lyapunov-Krasovskii value leaves `[shrink, 1]` or the gain ages out.
    Triggered,
    /// Never online: nested invariant sets and their gains computed before the run.
    Offline,
}

/// Theorem 5.1's data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MpcSection {
    /// Diagonal of `Y_d` (paper: 0.01, 0.01).
    #[serde(deserialize_with = "crate::pairs::pair")]
    pub y_d: [f64; 2],
    /// `Y_v` (paper: 0.01).
    pub y_v: f64,
    /// Input bound `vmax` on `|v2|` (velocity change per step, m/s). Not given by the paper.
    /// Theorem 5.1's gains are near dead-beat (`F1` about -10 to -19), so with `vmax = 1` the
    /// invariant set holds only `|d| < 0.05`; 20 holds `|d|` up to about 0.3-1.
    pub v_max: f64,
    /// `x_e` per robot: `alpha_e = x_e I` (eq. 96: 0.2, 0.25, 0.40, 0.60).
    pub x_e: Vec<f64>,
    /// Polytope: scales of `gamma` (input-gain mismatch). Not given by the paper: +-20%.
    pub gamma_scales: Vec<f64>,
    /// Polytope: scales of `alpha_e`.
    pub alpha_e_scales: Vec<f64>,
    /// Margin for the strict LMIs, in the scaled problem.
    pub margin: f64,
    /// History length `e` in LMI (60); defaults to `delay.samples`.
    pub history: Option<usize>,
    /// Re-solve policy.
    pub resolve: ResolveMode,
    /// The solver of Theorem 5.1's problems: `clarabel` (default) or `dense`, the small
    /// dense interior-point method of `math::ipm` (no BLAS; what it cannot certify it hands
    /// to clarabel, README "Solvers").
    pub solver: Backend,
    /// Triggered policy: re-solve when the LK value falls below this.
    pub shrink: f64,
    /// Triggered policy: re-solve at least every this many steps.
    pub max_age: u32,
    /// Triggered policy: steps between attempts while infeasible.
    pub retry_every: u32,
    /// Offline policy: most nested sets.
    pub offline_levels: u32,
    /// Offline policy: each set is built at this fraction of the previous one's size.
    pub offline_ratio: f64,
    /// Offline policy: the size `|d|` the outermost set is first tried at.
    pub offline_outer: f64,
    /// The bounded-disturbance certificate's box `(w_pos_max, w_vel_max)` (m, m/s): what the
    /// loop's residual `w(u) = d(u+1) - (alpha + g gamma F*) d(u)` may be at every step for
    /// the certified ellipsoid to stay invariant (`math::rpi`, docs/CERTIFICATE.md says how the
    /// default was calibrated).
    #[serde(deserialize_with = "crate::pairs::pair")]
    pub disturbance: [f64; 2],
}

impl Default for MpcSection {
    fn default() -> Self {
        Self {
            y_d: [0.01, 0.01],
            y_v: 0.01,
            v_max: 20.0,
            x_e: vec![0.2, 0.25, 0.40, 0.60],
            gamma_scales: vec![0.8, 1.2],
            alpha_e_scales: vec![1.0],
            margin: 1e-6,
            history: None,
            resolve: ResolveMode::EveryStep,
            solver: Backend::Clarabel,
            shrink: 0.5,
            max_age: 20,
            retry_every: 5,
            offline_levels: 30,
            offline_ratio: 0.7,
            offline_outer: 2.0,
            disturbance: [0.02, 0.8],
        }
    }
}

/// What the coordinator does when a participant dies or misses its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailurePolicy {
    /// Stop the run cleanly (records kept up to the last complete step).
    Stop,
    /// Carry on without it (its neighbours hold its last sample).
    Continue,
}

/// The distributed runtime's deadlines and failure policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeSection {
    /// Lockstep: how long the coordinator waits for a step's acknowledgements. A dead process
    /// is noticed sooner, through iceoryx2's node list; this bounds a hung one.
    pub step_deadline_s: f64,
    /// How long the coordinator waits for every participant to join.
    pub join_timeout_s: f64,
    /// What to do when a participant fails.
    pub on_failure: FailurePolicy,
}

impl Default for RuntimeSection {
    fn default() -> Self {
        Self {
            step_deadline_s: 10.0,
            join_timeout_s: 30.0,
            on_failure: FailurePolicy::Stop,
        }
    }
}

/// Which host each robot runs on, for a run over several hosts joined by a network (the
/// bridges relay what crosses between them). Host 0 also runs the coordinator, the attacker
/// and the recorder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct HostsSection {
    /// The robots (numbers, 1-based) of each host, host 0 first; empty: one host. Every robot
    /// in exactly one group; host 0's group may be empty (the coordinator alone).
    pub groups: Vec<Vec<usize>>,
}

impl HostsSection {
    /// One host: no bridges.
    pub fn is_single(&self) -> bool {
        self.groups.len() <= 1
    }

    /// `robots` robots over `hosts` hosts in contiguous groups as even as can be (the first
    /// hosts get the extra robots): `--hosts 2` of the paper's four is `[[1, 2], [3, 4]]`.
    pub fn even(robots: usize, hosts: usize) -> Self {
        let hosts = hosts.clamp(1, robots.max(1));
        let (base, extra) = (robots / hosts, robots % hosts);
        let mut next = 1;
        let groups = (0..hosts)
            .map(|k| {
                let n = base + usize::from(k < extra);
                let g: Vec<usize> = (next..next + n).collect();
                next += n;
                g
            })
            .collect();
        Self { groups }
    }

    /// Number of hosts (1 without groups).
    pub fn hosts(&self) -> usize {
        self.groups.len().max(1)
    }

    /// The host robot `l` runs on (0 without groups).
    pub fn host_of(&self, l: RobotId) -> usize {
        self.groups
            .iter()
            .position(|g| g.contains(&l.number()))
            .unwrap_or(0)
    }

    /// Checks the groups against `robots` robots: each robot once, no empty host but host 0.
    fn validate(&self, robots: usize) -> Check {
        let mut seen = vec![false; robots];
        for (k, g) in self.groups.iter().enumerate() {
            ensure(
                k == 0 || !g.is_empty(),
                item("hosts.groups", k),
                "a host other than the coordinator's (0) needs robots",
            )?;
            for &r in g {
                ensure(
                    (1..=robots).contains(&r),
                    item("hosts.groups", k),
                    format!("robot {r} is not in 1..={robots}"),
                )?;
                ensure(
                    !std::mem::replace(&mut seen[r - 1], true),
                    item("hosts.groups", k),
                    format!("robot {r} is in two groups"),
                )?;
            }
        }
        if let Some(r) = seen.iter().position(|s| !s) {
            ensure(
                self.groups.is_empty(),
                field("hosts.groups"),
                format!("robot {} is in no group", r + 1),
            )?;
        }
        Ok(())
    }
}

/// Defences that can be switched on and off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SecuritySection {
    /// Authenticated samples: HMAC-SHA256 per edge, sequence checks ([`crate::security::auth`]).
    pub authenticate: bool,
    /// Plausibility tests on measurements and samples ([`crate::security::defence`]).
    pub plausibility: bool,
    /// Largest physically possible `|position|`, `|velocity|` (chosen: the clean paper run peaks
    /// at 0.96 and 13; 100 is beyond what `plant.v_limit` lets the robot reach in 20 s).
    #[serde(deserialize_with = "crate::pairs::pair")]
    pub state_bound: [f64; 2],
    /// Largest physically possible change per sample (chosen: the clean run peaks at 0.64 and
    /// 12.3; `Ts (v_limit + forcing)` is about 28 for the velocity).
    #[serde(deserialize_with = "crate::pairs::pair")]
    pub rate_bound: [f64; 2],
    /// Consistency tests against the one-step prediction ([`crate::security::defence`]).
    pub consistency: bool,
    /// Tolerance of the kinematic test `|y1 - x1 - Ts/2 (x2 + y2)|` (chosen: the clean run
    /// peaks at 0.0008).
    pub kinematic_tol: f64,
    /// Tolerance on the velocity against its prediction: the fuzzy model's plus its last error
    /// for the own measurement, the last sample's for a neighbour (chosen: after the warm-up the
    /// clean run peaks at 0.76 and 1.06).
    pub velocity_tol: f64,
    /// The consistency tests start after this long (s): before, the learned model is still
    /// converging (its one-step error reaches 12 m/s in the first second and 5 m/s during
    /// robot 4's transient at 2-4 s of the clean run).
    pub warmup_s: f64,
    /// The measured consensus error may not leave the last MPC solution's invariant set,
    /// eq. (88), by more than this factor on its Lyapunov-Krasovskii value (0: test off).
    pub invariant_factor: f64,
    /// Most consecutive steps a prediction replaces missing or rejected data (0: hold the last
    /// value, as without defences).
    pub predict_max: u32,
    /// Most consecutive steps a position is reconstructed from a consistent velocity.
    pub reconstruct_max: u32,
    /// The MPC's input bound, LMI (58) with `mpc.v_max`, and the clamp of `v2` to it: the MPC's
    /// own security constraint (off: no bound on what a false measurement can make it command).
    pub input_bound: bool,
    /// The W-MSR resilient neighbour filter; refused on graphs where it is not shown to work
    /// ([`crate::math::robustness`]) unless `require_robust` is off.
    pub resilient: bool,
    /// W-MSR's `F`: values trimmed on each side.
    pub trim: usize,
    /// Refuse `resilient` on a graph where W-MSR with `trim` is not shown to work (off: run it
    /// anyway, to study how it fails).
    pub require_robust: bool,
}

impl Default for SecuritySection {
    fn default() -> Self {
        Self {
            authenticate: true,
            plausibility: true,
            state_bound: [50.0, 100.0],
            rate_bound: [5.0, 40.0],
            consistency: true,
            kinematic_tol: 0.01,
            velocity_tol: 2.0,
            warmup_s: 5.0,
            invariant_factor: 0.0,
            predict_max: 10,
            reconstruct_max: 200,
            input_bound: true,
            resilient: false,
            trim: 1,
            require_robust: true,
        }
    }
}

impl SecuritySection {
    /// The guard thresholds for sample period `ts_s`.
    pub fn guard_params(&self, ts_s: f64) -> crate::security::defence::GuardParams {
        crate::security::defence::GuardParams {
            ts_s,
            plausibility: self.plausibility,
            state_bound: self.state_bound,
            rate_bound: self.rate_bound,
            consistency: self.consistency,
            kinematic_tol: self.kinematic_tol,
            velocity_tol: self.velocity_tol,
            predict_max: self.predict_max,
            reconstruct_max: self.reconstruct_max,
        }
    }
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Name, the start of the run directory's name: letters, digits, `-`, `_`, `.` (not first),
    /// at most 64; empty names the directory `run`.
    pub name: String,
    /// Sampling and initial conditions.
    pub run: RunSection,
    /// Plant parameters (eq. 94).
    pub plant: DuffingParams,
    /// Communication graph.
    pub graph: GraphSection,
    /// Delay.
    pub delay: DelaySection,
    /// Fuzzy systems.
    pub fuzzy: FuzzySection,
    /// Controller.
    pub control: ControlSection,
    /// Robust MPC.
    pub mpc: MpcSection,
    /// Sliding-mode baseline.
    pub smc: SmcGains,
    /// The nominal model the baselines use.
    pub nominal: NominalModel,
    /// Distributed runtime.
    pub runtime: RuntimeSection,
    /// Defences.
    pub security: SecuritySection,
    /// Hosts (one unless stated).
    #[serde(skip_serializing_if = "HostsSection::is_single")]
    pub hosts: HostsSection,
}

/// A dotted field path with optional index, e.g. `fuzzy.levels[1]`.
#[derive(Debug, Clone)]
struct Field {
    keys: Vec<&'static str>,
    index: Option<usize>,
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.keys.join("."))?;
        if let Some(i) = self.index {
            write!(f, "[{i}]")?;
        }
        Ok(())
    }
}

fn field(path: &'static str) -> Field {
    Field {
        keys: path.split('.').collect(),
        index: None,
    }
}

fn item(path: &'static str, i: usize) -> Field {
    Field {
        index: Some(i),
        ..field(path)
    }
}

type Check = Result<(), (Field, String)>;

fn ensure(ok: bool, f: Field, reason: impl Into<String>) -> Check {
    if ok {
        Ok(())
    } else {
        Err((f, reason.into()))
    }
}

fn positive(v: f64, f: Field) -> Check {
    ensure(
        v.is_finite() && v > 0.0,
        f,
        format!("must be a finite number > 0, got {v}"),
    )
}

fn finite(v: f64, f: Field) -> Check {
    ensure(v.is_finite(), f, format!("must be finite, got {v}"))
}

impl Scenario {
    /// The bundled paper scenario (same as [`Scenario::default`]).
    pub fn paper() -> Self {
        Self::from_toml_str(PAPER_TOML, "scenarios/paper.toml")
            .expect("the bundled scenario is valid")
    }

    /// Parses and validates a scenario; `origin` names the source in errors.
    pub fn from_toml_str(src: &str, origin: &str) -> Result<Self, ScenarioError> {
        Self::load_source(src, origin, &[])
    }

    /// Reads, overrides (`key=value`, TOML syntax for the value; bare words are strings) and
    /// validates a scenario file.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ScenarioError> {
        let src = source::read(path)?;
        Self::load_source(&src, &path.display().to_string(), overrides)
    }

    /// The bundled paper scenario with overrides.
    pub fn paper_with(overrides: &[String]) -> Result<Self, ScenarioError> {
        Self::load_source(PAPER_TOML, "scenarios/paper.toml", overrides)
    }

    fn load_source(src: &str, origin: &str, overrides: &[String]) -> Result<Self, ScenarioError> {
        let mut table: toml::Table = source::parse_toml(src, origin)?;
        // Every other section has documented defaults, but a file without these two is almost
        // surely not a scenario (an empty file would silently run the paper's robots).
        for section in REQUIRED_SECTIONS {
            if !table.contains_key(section) {
                return Err(ScenarioError::Invalid {
                    origin: origin.into(),
                    line: None,
                    field: section.into(),
                    reason: format!(
                        "missing section [{section}]: a scenario states at least {} \
                         (scenarios/paper.toml shows every field)",
                        REQUIRED_SECTIONS.map(|s| format!("[{s}]")).join(" and ")
                    ),
                });
            }
        }
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        check_sizes(&table).map_err(|(f, reason)| ScenarioError::Invalid {
            origin: origin.into(),
            line: line_of(src, &f),
            field: f.to_string(),
            reason,
        })?;
        let scenario: Scenario = if overrides.is_empty() {
            source::parse_toml(src, origin)?
        } else {
            source::from_table(table, &format!("{origin} with --set"))?
        };
        scenario.validate().map_err(|(f, reason)| {
            let overridden = overrides.iter().any(|o| {
                let key = o.split('=').next().unwrap_or("").trim();
                f.keys.join(".").starts_with(key) || key.starts_with(&f.keys.join("."))
            });
            if overridden {
                ScenarioError::Invalid {
                    origin: "--set".into(),
                    line: None,
                    field: f.to_string(),
                    reason,
                }
            } else {
                ScenarioError::Invalid {
                    origin: origin.into(),
                    line: line_of(src, &f),
                    field: f.to_string(),
                    reason,
                }
            }
        })?;
        Ok(scenario)
    }

    /// A 64-bit FNV-1a hash of the scenario's canonical TOML: processes started with different
    /// scenarios refuse to run together (a consistency check, not a security measure).
    pub fn hash(&self) -> u64 {
        crate::io::fnv1a(self.to_toml().as_bytes())
    }

    /// The scenario as TOML (for the run directory's copy).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a scenario always serialises")
    }

    /// `Ts` as a duration: a real-time run's tick period.
    pub fn sample_period(&self) -> std::time::Duration {
        limits::validated_seconds(self.run.ts_s)
    }

    /// `runtime.step_deadline_s` as a duration.
    pub fn step_deadline(&self) -> std::time::Duration {
        limits::validated_seconds(self.runtime.step_deadline_s)
    }

    /// `runtime.join_timeout_s` as a duration.
    pub fn join_timeout(&self) -> std::time::Duration {
        limits::validated_seconds(self.runtime.join_timeout_s)
    }

    /// Number of robots `w`.
    pub fn robots(&self) -> usize {
        self.run.initial_states.len()
    }

    /// Number of steps of the run.
    pub fn steps(&self) -> u64 {
        (self.run.duration_s / self.run.ts_s).round() as u64
    }

    /// Initial state of a robot.
    pub fn initial_state(&self, l: RobotId) -> State {
        let s = self.run.initial_states[l.index()];
        State::new(s[0], s[1])
    }

    /// The communication graph (validated by [`Scenario::validate`]).
    pub fn graph(&self) -> Result<Graph, GraphError> {
        let w = self.robots();
        match self.graph.topology {
            Topology::Custom => Graph::from_adjacency(&self.graph.adjacency),
            Topology::Ring => Graph::ring(w),
            Topology::Complete => Graph::complete(w),
            Topology::Circulant => Graph::circulant(w, self.graph.k),
            Topology::Random => Graph::random(w, self.graph.p, self.graph.seed),
            Topology::Robust => Graph::robust(w, self.graph.r, self.graph.seed),
        }
    }

    /// History length `e` of LMI (60).
    pub fn mpc_history(&self) -> usize {
        self.mpc.history.unwrap_or(self.delay.samples)
    }

    /// The fuzzy shape implied by `fuzzy.kind`.
    pub fn fuzzy_shape(&self) -> FuzzyShape {
        let f = &self.fuzzy;
        let levels: Vec<Level> = f
            .levels
            .iter()
            .map(|l| Level {
                r_lower: l[0],
                r_upper: l[1],
            })
            .collect();
        FuzzyShape::for_kind(
            f.kind,
            2,
            f.centres.clone(),
            f.width_left,
            f.width_right,
            &levels,
        )
    }

    /// Robot `l`'s controller side, as the scenario describes it.
    pub fn robot_params(&self, l: RobotId) -> RobotParams {
        let sec = &self.security;
        RobotParams {
            id: l,
            robots: self.robots(),
            delay: self.delay.samples as u64,
            history_len: self.mpc_history(),
            initial_state: self.initial_state(l),
            guard: sec.guard_params(self.run.ts_s),
            trim: sec.resilient.then_some(sec.trim),
            armed_from: (sec.warmup_s / self.run.ts_s).round() as u64,
            invariant_factor: sec.invariant_factor,
            authenticate: sec.authenticate,
            controller: self.controller_params(l),
        }
    }

    /// Robot `l`'s plant side, as the scenario describes it.
    pub fn plant_params(&self, l: RobotId) -> PlantParams {
        PlantParams {
            dynamics: self.plant,
            ts_s: self.run.ts_s,
            delay_samples: self.delay.samples,
            initial_state: self.initial_state(l),
            noise_seed: self.plant.noise_seed.wrapping_add(l.0 as u64),
        }
    }

    /// The whole run, as the scenario describes it: what the in-process runner takes.
    pub fn run_params(&self) -> Result<RunParams, GraphError> {
        let ids = (0..self.robots()).map(RobotId::from_index);
        Ok(RunParams {
            graph: self.graph()?,
            ts_s: self.run.ts_s,
            steps: self.steps(),
            key_seed: self.hash(),
            robots: ids
                .map(|l| (self.robot_params(l), self.plant_params(l)))
                .collect(),
        })
    }

    /// Robot `l`'s controller, as the scenario describes it: the one seam between the file and
    /// the math.
    pub fn controller_params(&self, l: RobotId) -> ControllerParams {
        let (feedforward, feedback) = self.control.parts();
        ControllerParams {
            feedforward: match feedforward {
                FeedforwardKind::Learned => Feedforward::Fuzzy(Box::new(self.fuzzy_model())),
                FeedforwardKind::Nominal => Feedforward::Nominal(self.nominal),
                FeedforwardKind::None => Feedforward::Off(self.nominal),
            },
            feedback,
            ts_s: self.run.ts_s,
            eta: self.control.eta,
            nominal: self.error_model(l),
            vertices: if feedback.is_mpc() {
                self.vertices(l)
            } else {
                Vec::new()
            },
            theorem: self.theorem_params(),
            resolve: self.resolve_policy(),
            offline_sets: self.offline_sets(l),
            smc: self.smc,
            k_feedback_range: self
                .control
                .certify_gain
                .then(|| self.certified_gain_range()),
            v_limit: self.plant.v_limit,
        }
    }

    /// The offline policy's nested sets of a robot's MPC, from the cache or computed; `None`
    /// for the other policies and feedbacks, or when they cannot be computed (the controller
    /// then tries again and reports why).
    pub fn offline_sets(&self, l: RobotId) -> Option<OfflineSets> {
        let ResolvePolicy::Offline(design) = self.resolve_policy() else {
            return None;
        };
        if !self.control.parts().1.is_mpc() {
            return None;
        }
        crate::io::offline_cache::load_or_compute(
            &self.vertices(l),
            &self.theorem_params(),
            &design,
        )
        .ok()
    }

    /// A fresh fuzzy velocity model for a robot.
    pub fn fuzzy_model(&self) -> FuzzyModel {
        let f = &self.fuzzy;
        let ts = self.run.ts_s;
        let params = LearningParams {
            rate: f.rate,
            k_weight: f.k_weight,
            k_min: f.k_min_ts * ts,
            k_max: f.k_max_ts * ts,
            h_bound: f.h_bound,
            eps: 1e-9,
        };
        FuzzyModel::new(
            self.fuzzy_shape(),
            f.input_scale,
            f.k_init_ts * ts,
            f.spread,
            params,
        )
    }

    /// Theorem 5.1's weights and bound.
    pub fn theorem_params(&self) -> TheoremParams {
        let m = &self.mpc;
        TheoremParams {
            y_d: Matrix2::new(m.y_d[0], 0.0, 0.0, m.y_d[1]),
            y_v: m.y_v,
            // Without the input bound, (58) holds trivially (C / infinity = 0) and nothing clamps.
            v_max: if self.security.input_bound {
                m.v_max
            } else {
                f64::INFINITY
            },
            margin: m.margin,
            settings: SolverSettings {
                backend: m.solver,
                ..SolverSettings::tuned()
            },
        }
    }

    /// The nominal error model of a robot (alpha, alpha_e = x_e I, gamma) under the scenario's
    /// feed-forward: with `v1` the velocity row is `-eta` (eq. 4); without it, the nominal
    /// plant's own `a2(u+1) = (1 - Ts c) a2 - Ts k1 a1 + v2`.
    pub fn error_model(&self, l: RobotId) -> ErrorModel {
        let ts = self.run.ts_s;
        let eta = match self.control.parts().0 {
            FeedforwardKind::None => [ts * self.nominal.stiffness, ts * self.nominal.damping - 1.0],
            FeedforwardKind::Nominal | FeedforwardKind::Learned => self.control.eta,
        };
        ErrorModel::nominal(ts, eta, self.mpc.x_e[l.index()])
    }

    /// The range `[lo, hi]` of the divisor of `v2` that keeps Theorem 5.1's polytope true: with
    /// the discrete gain `k` anywhere in `Ts k_nom [1 - tol, 1 + tol]` (the prior), the ratio
    /// `k / divisor` stays in `[min gamma_scales, max gamma_scales]` exactly when
    /// `lo = Ts k_nom (1 + tol) / max` and `hi = Ts k_nom (1 - tol) / min`. Empty (`lo > hi`)
    /// when the polytope is narrower than the prior; validation refuses that.
    pub fn certified_gain_range(&self) -> (f64, f64) {
        let k = self.run.ts_s * self.nominal.input_gain;
        let tol = self.nominal.input_gain_tolerance;
        let (g_lo, g_hi) = self.gamma_range();
        (k * (1.0 + tol) / g_hi, k * (1.0 - tol) / g_lo)
    }

    /// `[min, max]` of `mpc.gamma_scales`.
    pub fn gamma_range(&self) -> (f64, f64) {
        let g = &self.mpc.gamma_scales;
        (
            g.iter().copied().fold(f64::INFINITY, f64::min),
            g.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    }

    /// The polytope's vertices for a robot: `gamma` scaled by `mpc.gamma_scales` and the
    /// delayed term by `mpc.alpha_e_scales`, or no delayed term for the standard MPC.
    pub fn vertices(&self, l: RobotId) -> Vec<ErrorModel> {
        let delayed: &[f64] = match self.control.parts().1 {
            FeedbackKind::StandardMpc => &[0.0],
            _ => &self.mpc.alpha_e_scales,
        };
        self.error_model(l)
            .vertices(&self.mpc.gamma_scales, delayed)
    }

    /// Every robot's [`Scenario::polytope`], each distinct one computed once (a robot's
    /// polytope differs from another's only through its `x_e`; a swarm has few of them, and
    /// the bounded-disturbance certificate costs some 60 ms of LMI solves).
    pub fn polytopes(&self) -> Vec<Option<crate::eval::certificate::Polytope>> {
        let mut done: Vec<(u64, Option<crate::eval::certificate::Polytope>)> = Vec::new();
        (0..self.robots())
            .map(|l| {
                let key = self.mpc.x_e[l].to_bits();
                if let Some((_, p)) = done.iter().find(|(k, _)| *k == key) {
                    return *p;
                }
                let p = self.polytope(RobotId::from_index(l));
                done.push((key, p));
                p
            })
            .collect()
    }

    /// What robot `l`'s certificate assumes ([`crate::eval::certificate`]); `None` without an LMI MPC.
    pub fn polytope(&self, l: RobotId) -> Option<crate::eval::certificate::Polytope> {
        if !self.control.parts().1.is_mpc() {
            return None;
        }
        let m = self.error_model(l);
        let delayed = match self.control.parts().1 {
            FeedbackKind::StandardMpc => 0.0,
            _ => {
                self.mpc.x_e[l.index()]
                    * self
                        .mpc
                        .alpha_e_scales
                        .iter()
                        .fold(0.0f64, |a, s| a.max(s.abs()))
            }
        };
        let scales = &self.mpc.alpha_e_scales;
        let delayed_range = match self.control.parts().1 {
            FeedbackKind::StandardMpc => (0.0, 0.0),
            _ => {
                let x_e = self.mpc.x_e[l.index()];
                (
                    x_e * scales.iter().copied().fold(f64::INFINITY, f64::min),
                    x_e * scales.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                )
            }
        };
        Some(crate::eval::certificate::Polytope {
            alpha: m.alpha,
            gamma: m.gamma,
            gain: self.gamma_range(),
            delayed_gain: delayed,
            delayed_range,
            history: self.mpc_history(),
            rpi: self.rpi_premise(l),
        })
    }

    /// The bounded-disturbance certificate of robot `l` ([`crate::math::rpi`]): the reference
    /// gain `F*` is the offline design's innermost set's (the gain the offline policy uses
    /// near consensus; the other policies' gains are measured against it, their difference
    /// counted in the residual), the loops are `alpha + g gamma F*` at the polytope's gain
    /// scales, the box is `mpc.disturbance`. `None` when the design has no set.
    pub fn rpi_premise(&self, l: RobotId) -> Option<crate::eval::certificate::RpiPremise> {
        let sets = crate::io::offline_cache::load_or_compute(
            &self.vertices(l),
            &self.theorem_params(),
            &self.offline_design(),
        )
        .ok()?;
        let gain = sets.sets.last()?.solution.gain;
        let m = self.error_model(l);
        let loops: Vec<_> = self
            .mpc
            .gamma_scales
            .iter()
            .map(|g| m.alpha + m.gamma * *g * gain)
            .collect();
        let disturbance = crate::math::rpi::Disturbance {
            pos: self.mpc.disturbance[0],
            vel: self.mpc.disturbance[1],
        };
        let settings = SolverSettings {
            tolerance: 1e-9,
            ..SolverSettings::tuned()
        };
        let certificate = crate::math::rpi::certify(&loops, &disturbance, &settings)
            .ok()
            .flatten();
        Some(crate::eval::certificate::RpiPremise {
            gain,
            disturbance,
            certificate,
        })
    }

    /// The MPC's re-solve policy.
    pub fn resolve_policy(&self) -> ResolvePolicy {
        match self.mpc.resolve {
            ResolveMode::EveryStep => ResolvePolicy::EveryStep,
            ResolveMode::Triggered => ResolvePolicy::Triggered {
                shrink: self.mpc.shrink,
                max_age: self.mpc.max_age,
                retry_every: self.mpc.retry_every,
            },
            ResolveMode::Offline => ResolvePolicy::Offline(self.offline_design()),
        }
    }

    /// How the offline policy's nested sets are built (also what the bounded-disturbance
    /// certificate's reference gain comes from, whatever the policy).
    pub fn offline_design(&self) -> OfflineDesign {
        OfflineDesign {
            levels: self.mpc.offline_levels,
            ratio: self.mpc.offline_ratio,
            outer: self.mpc.offline_outer,
            history: self.mpc_history(),
        }
    }

    /// Checks every value, section by section; the error names the field.
    fn validate(&self) -> Check {
        self.validate_name_and_run()?;
        self.validate_plant()?;
        self.validate_graph()?;
        self.validate_fuzzy()?;
        self.validate_mpc()?;
        self.validate_smc()?;
        self.validate_security()?;
        self.validate_nominal()?;
        self.hosts.validate(self.robots())?;
        Ok(())
    }

    /// Checks `name` and `[run]`.
    fn validate_name_and_run(&self) -> Check {
        // The name becomes the run directory's name: it must not leave the run root.
        ensure(
            self.name.len() <= 64
                && !self.name.starts_with('.')
                && self
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
            field("name"),
            format!(
                "{:?}: at most 64 letters, digits, '-', '_' or '.', not starting with '.' \
                 (it names the run directory)",
                self.name
            ),
        )?;
        let r = &self.run;
        // A real-time run ticks every Ts of wall clock: it must be a duration.
        limits::positive_seconds(r.ts_s).map_err(|e| (field("run.ts_s"), e))?;
        positive(r.duration_s, field("run.duration_s"))?;
        limits::steps(r.duration_s, r.ts_s).map_err(|e| (field("run.duration_s"), e))?;
        ensure(
            !r.initial_states.is_empty(),
            field("run.initial_states"),
            "at least one robot is needed",
        )?;
        ensure(
            r.initial_states.len() <= limits::MAX_ROBOTS,
            field("run.initial_states"),
            format!("at most {} robots", limits::MAX_ROBOTS),
        )?;
        for (i, s) in r.initial_states.iter().enumerate() {
            ensure(
                s.iter().all(|v| v.is_finite()),
                item("run.initial_states", i),
                "must be finite",
            )?;
        }
        Ok(())
    }

    /// Checks `[plant]`.
    fn validate_plant(&self) -> Check {
        let p = &self.plant;
        for (v, name) in [
            (p.cubic, "plant.cubic"),
            (p.stiffness, "plant.stiffness"),
            (p.damping, "plant.damping"),
            (p.delayed_position, "plant.delayed_position"),
            (p.delayed_position_sq, "plant.delayed_position_sq"),
            (p.delayed_velocity, "plant.delayed_velocity"),
            (p.forcing_amplitude, "plant.forcing_amplitude"),
            (p.forcing_freq_rad_s, "plant.forcing_freq_rad_s"),
        ] {
            finite(v, field(name))?;
        }
        positive(p.k_true, field("plant.k_true"))?;
        for (k, v) in p.sensor_noise.iter().enumerate() {
            ensure(
                v.is_finite() && *v >= 0.0,
                item("plant.sensor_noise", k),
                "must be finite and >= 0",
            )?;
        }
        positive(p.v_limit, field("plant.v_limit"))?;
        Ok(())
    }

    /// Checks `[graph]` and `[delay]`.
    fn validate_graph(&self) -> Check {
        // Checked whatever the topology: a value given is a value meant.
        limits::probability(self.graph.p).map_err(|e| (field("graph.p"), e))?;
        let w = self.robots();
        if self.graph.topology == Topology::Custom {
            let adj = &self.graph.adjacency;
            ensure(
                adj.len() == w,
                field("graph.adjacency"),
                format!(
                    "has {} rows but there are {w} robots (run.initial_states)",
                    adj.len()
                ),
            )?;
        }
        self.graph().map_err(|e| {
            let f = match e {
                GraphError::NotSquare { row, .. } | GraphError::NotBinary { row, .. } => {
                    item("graph.adjacency", row)
                }
                GraphError::SelfLoop(row) => item("graph.adjacency", row),
                GraphError::TooSmall { .. } | GraphError::Parameter { .. } => {
                    field("graph.topology")
                }
                GraphError::Empty => field("graph.adjacency"),
            };
            (f, e.to_string())
        })?;

        let d = self.delay.samples;
        ensure(
            (1..=10_000).contains(&d),
            field("delay.samples"),
            format!("must be in 1..=10000, got {d}"),
        )?;
        Ok(())
    }

    /// Checks `[fuzzy]`.
    fn validate_fuzzy(&self) -> Check {
        let f = &self.fuzzy;
        ensure(
            f.centres.len() >= 2,
            field("fuzzy.centres"),
            "at least two sets are needed",
        )?;
        ensure(
            f.centres.len() <= 7,
            field("fuzzy.centres"),
            "at most 7 sets per input",
        )?;
        ensure(
            f.centres.iter().all(|c| c.is_finite()),
            field("fuzzy.centres"),
            "must be finite",
        )?;
        ensure(
            f.centres.windows(2).all(|w| w[0] < w[1]),
            field("fuzzy.centres"),
            "must be strictly increasing",
        )?;
        positive(f.width_left, field("fuzzy.width_left"))?;
        positive(f.width_right, field("fuzzy.width_right"))?;
        ensure(
            !f.levels.is_empty(),
            field("fuzzy.levels"),
            "at least one level is needed",
        )?;
        for (i, l) in f.levels.iter().enumerate() {
            ensure(
                l[0] > 0.0 && l[1] <= 1.0,
                item("fuzzy.levels", i),
                format!("exponents must satisfy 0 < r_lower and r_upper <= 1, got {l:?}"),
            )?;
            ensure(
                l[0] < l[1],
                item("fuzzy.levels", i),
                format!("r_lower ({}) must be < r_upper ({})", l[0], l[1]),
            )?;
        }
        for (i, s) in f.input_scale.iter().enumerate() {
            positive(*s, item("fuzzy.input_scale", i))?;
        }
        ensure(
            f.rate > 0.0 && f.rate < 2.0,
            field("fuzzy.rate"),
            format!("must be in (0, 2), got {}", f.rate),
        )?;
        ensure(
            f.k_weight.is_finite() && f.k_weight >= 0.0,
            field("fuzzy.k_weight"),
            "must be finite and >= 0",
        )?;
        positive(f.k_min_ts, field("fuzzy.k_min_ts"))?;
        ensure(
            f.k_min_ts <= f.k_init_ts && f.k_init_ts <= f.k_max_ts && f.k_max_ts.is_finite(),
            field("fuzzy.k_init_ts"),
            format!(
                "need k_min_ts <= k_init_ts <= k_max_ts, got {} {} {}",
                f.k_min_ts, f.k_init_ts, f.k_max_ts
            ),
        )?;
        positive(f.h_bound, field("fuzzy.h_bound"))?;
        ensure(
            f.spread.is_finite() && f.spread >= 0.0,
            field("fuzzy.spread"),
            "must be finite and >= 0",
        )?;
        Ok(())
    }

    /// Checks `control.eta` and `[mpc]`.
    fn validate_mpc(&self) -> Check {
        // Beyond these bounds Theorem 5.1's matrices lose the precision its solvers need (at
        // |eta| = 1e6, or v_max = 5e-324, no controller can be built; 1e3 and 1e-6 still run,
        // on the fallback gain).
        for (i, e) in self.control.eta.iter().enumerate() {
            ensure(
                e.abs() <= 1e3,
                item("control.eta", i),
                format!("must be in [-1000, 1000], got {e}"),
            )?;
        }

        let w = self.robots();
        let m = &self.mpc;
        for (i, v) in m.y_d.iter().enumerate() {
            positive(*v, item("mpc.y_d", i))?;
        }
        positive(m.y_v, field("mpc.y_v"))?;
        for (i, v) in m.disturbance.iter().enumerate() {
            ensure(
                v.is_finite() && (1e-12..=1e8).contains(v),
                item("mpc.disturbance", i),
                format!("must be in [1e-12, 1e8], got {v}"),
            )?;
        }
        ensure(
            (1e-6..=1e8).contains(&m.v_max),
            field("mpc.v_max"),
            format!("must be in [1e-6, 1e8], got {}", m.v_max),
        )?;
        ensure(
            m.x_e.len() == w,
            field("mpc.x_e"),
            format!(
                "has {} entries but there are {w} robots (run.initial_states)",
                m.x_e.len()
            ),
        )?;
        for (i, x) in m.x_e.iter().enumerate() {
            ensure(
                x.is_finite() && *x >= 0.0,
                item("mpc.x_e", i),
                format!("must be finite and >= 0, got {x}"),
            )?;
        }
        ensure(
            !m.gamma_scales.is_empty(),
            field("mpc.gamma_scales"),
            "at least one vertex is needed",
        )?;
        for (i, g) in m.gamma_scales.iter().enumerate() {
            positive(*g, item("mpc.gamma_scales", i))?;
        }
        ensure(
            !m.alpha_e_scales.is_empty(),
            field("mpc.alpha_e_scales"),
            "at least one vertex is needed",
        )?;
        for (i, a) in m.alpha_e_scales.iter().enumerate() {
            ensure(
                a.is_finite() && *a >= 0.0,
                item("mpc.alpha_e_scales", i),
                "must be finite and >= 0",
            )?;
        }
        ensure(
            m.gamma_scales.len() * m.alpha_e_scales.len() <= 64,
            field("mpc.gamma_scales"),
            "at most 64 polytope vertices",
        )?;
        ensure(
            m.margin.is_finite() && m.margin >= 0.0,
            field("mpc.margin"),
            "must be finite and >= 0",
        )?;
        if let Some(h) = m.history {
            ensure(h <= 10_000, field("mpc.history"), "at most 10000")?;
        }
        self.validate_resolve()
    }

    /// Checks the re-solve policies' fields of `[mpc]` (triggered and offline).
    fn validate_resolve(&self) -> Check {
        let m = &self.mpc;
        ensure(
            m.shrink > 0.0 && m.shrink < 1.0,
            field("mpc.shrink"),
            format!("must be in (0, 1), got {}", m.shrink),
        )?;
        ensure(m.max_age >= 1, field("mpc.max_age"), "must be >= 1")?;
        ensure(m.retry_every >= 1, field("mpc.retry_every"), "must be >= 1")?;
        ensure(
            (1..=1000).contains(&m.offline_levels),
            field("mpc.offline_levels"),
            format!("must be in 1..=1000, got {}", m.offline_levels),
        )?;
        ensure(
            m.offline_ratio > 0.0 && m.offline_ratio < 1.0,
            field("mpc.offline_ratio"),
            format!("must be in (0, 1), got {}", m.offline_ratio),
        )?;
        ensure(
            m.offline_outer.is_finite() && m.offline_outer > 0.0,
            field("mpc.offline_outer"),
            format!("must be finite and > 0, got {}", m.offline_outer),
        )?;
        Ok(())
    }

    /// Checks `[smc]` and `[runtime]`.
    fn validate_smc(&self) -> Check {
        let r = &self.run;
        let s = &self.smc;
        positive(s.slope, field("smc.slope"))?;
        ensure(
            s.reaching_rate >= 0.0 && s.reaching_rate * r.ts_s < 1.0,
            field("smc.reaching_rate"),
            format!(
                "need 0 <= reaching_rate * ts_s < 1, got {}",
                s.reaching_rate * r.ts_s
            ),
        )?;
        ensure(
            s.switching_gain.is_finite() && s.switching_gain >= 0.0,
            field("smc.switching_gain"),
            "must be >= 0",
        )?;
        positive(s.boundary, field("smc.boundary"))?;

        let rt = &self.runtime;
        limits::positive_seconds(rt.step_deadline_s)
            .map_err(|e| (field("runtime.step_deadline_s"), e))?;
        limits::positive_seconds(rt.join_timeout_s)
            .map_err(|e| (field("runtime.join_timeout_s"), e))?;
        Ok(())
    }

    /// Checks `[security]` (and the initial states against its state bound).
    fn validate_security(&self) -> Check {
        let r = &self.run;
        let sec = &self.security;
        for i in 0..2 {
            positive(sec.state_bound[i], item("security.state_bound", i))?;
            positive(sec.rate_bound[i], item("security.rate_bound", i))?;
        }
        // The state bound is physical (whether or not the plausibility test uses it): a robot
        // cannot start beyond it, and states near f64's range would overflow the records.
        for (i, a) in r.initial_states.iter().enumerate() {
            ensure(
                a[0].abs() <= sec.state_bound[0] && a[1].abs() <= sec.state_bound[1],
                item("run.initial_states", i),
                format!(
                    "[{}, {}] is beyond security.state_bound [{}, {}]",
                    a[0], a[1], sec.state_bound[0], sec.state_bound[1]
                ),
            )?;
        }
        positive(sec.kinematic_tol, field("security.kinematic_tol"))?;
        positive(sec.velocity_tol, field("security.velocity_tol"))?;
        ensure(
            sec.invariant_factor.is_finite() && sec.invariant_factor >= 0.0,
            field("security.invariant_factor"),
            "must be finite and >= 0 (0 switches the test off)",
        )?;
        ensure(
            sec.warmup_s.is_finite() && sec.warmup_s >= 0.0,
            field("security.warmup_s"),
            "must be finite and >= 0",
        )?;
        ensure(
            sec.predict_max <= 10_000,
            field("security.predict_max"),
            "at most 10000 steps",
        )?;
        ensure(
            sec.reconstruct_max <= 10_000,
            field("security.reconstruct_max"),
            "at most 10000 steps",
        )?;
        if sec.resilient {
            ensure(sec.trim >= 1, field("security.trim"), "must be >= 1")?;
            ensure(
                sec.trim <= 64,
                field("security.trim"),
                "at most 64 (W-MSR trims 2F neighbours)",
            )?;
        }
        if sec.resilient && sec.require_robust {
            if let Ok(g) = self.graph() {
                if let Err(why) = g.resilience_check(sec.trim) {
                    return Err((field("security.resilient"), why));
                }
            }
        }
        Ok(())
    }

    /// Checks `[nominal]` (and, with `control.certify_gain`, the polytope against its tolerance).
    fn validate_nominal(&self) -> Check {
        let n = &self.nominal;
        finite(n.stiffness, field("nominal.stiffness"))?;
        finite(n.damping, field("nominal.damping"))?;
        positive(n.input_gain, field("nominal.input_gain"))?;
        ensure(
            (0.0..1.0).contains(&n.input_gain_tolerance),
            field("nominal.input_gain_tolerance"),
            "must be in [0, 1)",
        )?;
        if self.control.certify_gain {
            let (lo, hi) = self.certified_gain_range();
            let (g_lo, g_hi) = self.gamma_range();
            ensure(
                lo <= hi,
                field("mpc.gamma_scales"),
                format!(
                    "control.certify_gain: the polytope [{g_lo}, {g_hi}] cannot hold an input gain \
                     known to +-{:.0}% (it needs max/min >= (1 + tol)/(1 - tol))",
                    100.0 * n.input_gain_tolerance
                ),
            )?;
        }
        Ok(())
    }
}

/// Checks the lists whose length is the number of robots against [`limits::MAX_ROBOTS`]
/// before the scenario is built from the table (a huge adjacency would be expanded into the
/// graph's matrices first).
fn check_sizes(table: &toml::Table) -> Check {
    let list = |section: &str, key: &str| {
        table
            .get(section)
            .and_then(|s| s.get(key))
            .and_then(toml::Value::as_array)
    };
    let most = limits::MAX_ROBOTS;
    for (path, section, key) in [
        ("run.initial_states", "run", "initial_states"),
        ("graph.adjacency", "graph", "adjacency"),
        ("mpc.x_e", "mpc", "x_e"),
    ] {
        let Some(items) = list(section, key) else {
            continue;
        };
        ensure(
            items.len() <= most,
            field(path),
            format!("{} entries: at most {most} robots", items.len()),
        )?;
        if let Some(i) = items
            .iter()
            .position(|row| row.as_array().is_some_and(|r| r.len() > most))
        {
            return Err((item(path, i), format!("at most {most} robots")));
        }
    }
    Ok(())
}

/// Sets `key.path = value` in a TOML table; the value is parsed as TOML, or taken as a string.
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ScenarioError> {
    let err = |reason: &str| ScenarioError::Override {
        arg: arg.to_string(),
        reason: reason.to_string(),
    };
    if arg.contains(['\n', '\r']) {
        return Err(err("a line break in a value would smuggle in more TOML"));
    }
    let (key, raw) = arg
        .split_once('=')
        .ok_or_else(|| err("expected KEY=VALUE"))?;
    let keys: Vec<&str> = key.trim().split('.').collect();
    if keys.iter().any(|k| k.is_empty()) {
        return Err(err("empty key segment"));
    }
    let raw = raw.trim();
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .or_else(|| special_float(raw).map(toml::Value::Float))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let (last, parents) = keys.split_last().expect("split yields at least one key");
    let mut t = table;
    for k in parents {
        let entry = t
            .entry(k.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry
            .as_table_mut()
            .ok_or_else(|| err(&format!("`{k}` is not a table")))?;
    }
    t.insert(last.to_string(), value);
    Ok(())
}

/// NaN and the infinities as people write them (`NaN`, `Inf`, `-Infinity`; TOML itself spells
/// only `nan` and `inf`), so that the validator can say what is wrong with the number instead
/// of the field getting the string "NaN".
fn special_float(raw: &str) -> Option<f64> {
    let lower = raw.to_ascii_lowercase();
    let (sign, word) = match lower.strip_prefix('-') {
        Some(w) => (-1.0, w),
        None => (1.0, lower.strip_prefix('+').unwrap_or(&lower)),
    };
    match word {
        "nan" => Some(f64::NAN),
        "inf" | "infinity" => Some(sign * f64::INFINITY),
        _ => None,
    }
}

/// The 1-based line of a field in the source, via toml's spans.
fn line_of(src: &str, f: &Field) -> Option<usize> {
    use crate::io::tomlspan::Seg;
    let mut path: Vec<Seg<'_>> = f.keys.iter().map(|k| Seg::Key(k)).collect();
    path.extend(f.index.map(Seg::Index));
    crate::io::tomlspan::line_of(src, &path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_paper_scenario_equals_the_defaults() {
        assert_eq!(
            Scenario::paper(),
            Scenario {
                name: "paper".into(),
                ..Scenario::default()
            }
        );
        let s = Scenario::paper();
        assert_eq!(s.robots(), 4);
        assert_eq!(s.steps(), 400);
        assert_eq!(s.graph().unwrap(), Graph::paper());
    }

    #[test]
    fn hosts_split_evenly_and_their_groups_are_checked() {
        let even = |r, h| HostsSection::even(r, h).groups;
        assert_eq!(even(4, 2), vec![vec![1, 2], vec![3, 4]]);
        assert_eq!(even(5, 3), vec![vec![1, 2], vec![3, 4], vec![5]]);
        // More hosts than robots: one robot each.
        assert_eq!(even(2, 5), vec![vec![1], vec![2]]);
        let h = HostsSection::even(4, 2);
        assert_eq!(h.hosts(), 2);
        assert_eq!(
            (0..4).map(|l| h.host_of(RobotId(l))).collect::<Vec<_>>(),
            [0, 0, 1, 1]
        );
        let mut s = Scenario::paper();
        s.hosts = h;
        // A split scenario keeps its groups through its TOML; one host writes no section.
        let copy = Scenario::from_toml_str(&s.to_toml(), "copy").unwrap();
        assert_eq!(copy.hosts, s.hosts);
        assert!(!Scenario::paper().to_toml().contains("[hosts]"));
        for (groups, says) in [
            (vec![vec![1, 2], vec![2, 3, 4]], "robot 2 is in two groups"),
            (vec![vec![1, 2], vec![3]], "robot 4 is in no group"),
            (vec![vec![1, 2, 3, 4], vec![]], "needs robots"),
            (vec![vec![1, 2], vec![3, 9]], "robot 9 is not in 1..=4"),
        ] {
            let src = format!(
                "{}\n[hosts]\ngroups = {groups:?}\n",
                Scenario::paper().to_toml()
            );
            let e = Scenario::from_toml_str(&src, "s.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains("hosts.groups") && e.contains(says), "{e}");
        }
        // The coordinator alone on host 0.
        let src = format!(
            "{}\n[hosts]\ngroups = [[], [1, 2, 3, 4]]\n",
            Scenario::paper().to_toml()
        );
        let s = Scenario::from_toml_str(&src, "s.toml").unwrap();
        assert_eq!(s.hosts.host_of(RobotId(0)), 1);
    }

    #[test]
    fn round_trips_through_toml() {
        let s = Scenario::paper();
        assert_eq!(Scenario::from_toml_str(&s.to_toml(), "copy").unwrap(), s);
    }

    /// `src` with the required sections it lacks appended (empty: the defaults), so that line
    /// numbers stay those of `src`.
    fn complete(src: &str) -> String {
        let mut s = src.to_string();
        for section in REQUIRED_SECTIONS {
            if !src.contains(&format!("[{section}]")) {
                s.push_str(&format!("\n[{section}]\n"));
            }
        }
        s
    }

    fn invalid(src: &str) -> (Option<usize>, String, String) {
        match Scenario::from_toml_str(&complete(src), "bad.toml") {
            Err(ScenarioError::Invalid {
                line,
                field,
                reason,
                ..
            }) => (line, field, reason),
            other => panic!("expected an Invalid error, got {other:?}"),
        }
    }

    #[test]
    fn invalid_values_name_field_and_line() {
        let (line, f, reason) =
            invalid("[fuzzy]\nkind = \"t3\"\nlevels = [[0.2, 0.7], [0.8, 0.3]]\n");
        assert_eq!(f, "fuzzy.levels[1]");
        assert_eq!(line, Some(3));
        assert!(reason.contains("r_lower"), "{reason}");

        let (line, f, _) = invalid("name = \"x\"\n\n[fuzzy]\nwidth_left = -1.0\n");
        assert_eq!((line, f.as_str()), (Some(4), "fuzzy.width_left"));

        let (line, f, reason) = invalid("[graph]\nadjacency = [[0, 1], [0, 0]]\n");
        assert_eq!((line, f.as_str()), (Some(2), "graph.adjacency"));
        assert!(reason.contains("4 robots"), "{reason}");

        let (_, f, reason) =
            invalid("[graph]\nadjacency = [[0, 1, 1, 1], [0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 0]]\n");
        assert_eq!(f, "graph.adjacency[1]");
        assert!(reason.contains("not square"), "{reason}");

        let (_, f, _) = invalid("[mpc]\nx_e = [0.2, 0.25]\n");
        assert_eq!(f, "mpc.x_e");
        let (_, f, _) = invalid("[run]\nts_s = 0.0\n");
        assert_eq!(f, "run.ts_s");
        let (_, f, _) = invalid("[delay]\nsamples = 0\n");
        assert_eq!(f, "delay.samples");
        let (_, f, _) = invalid("[run]\ninitial_states = [[1.0, nan]]\n[graph]\nadjacency = [[0]]\n[mpc]\nx_e = [0.1]\n");
        assert_eq!(f, "run.initial_states[0]");
    }

    #[test]
    fn unknown_fields_and_wrong_types_name_the_field() {
        let e = Scenario::from_toml_str(&complete("[fuzzy]\nwidht = 1.0\n"), "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("widht") && e.contains("bad.toml") && e.contains("line 2"),
            "{e}"
        );
        let e = Scenario::from_toml_str(&complete("[fuzzy]\nkind = \"t4\"\n"), "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("t4") && e.contains("line 2"), "{e}");
        let e = Scenario::from_toml_str(&complete("[run]\nts_s = \"fast\"\n"), "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("ts_s") || e.contains("line 2"), "{e}");
    }

    #[test]
    fn silent_cases_are_refused() {
        // An empty file, or one without [run] or [graph], is not a scenario.
        for src in ["", "[run]\n", "[graph]\ntopology = \"ring\"\n"] {
            let e = Scenario::from_toml_str(src, "empty.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains("missing section"), "{src:?}: {e}");
        }
        // Pairs take exactly two numbers.
        for src in [
            "[run]\ninitial_states = [[1.0, 0.0, 2.0], [0.0, 0.0]]\n",
            "[run]\ninitial_states = [[1.0], [0.0, 0.0]]\n",
            "[fuzzy]\nlevels = [[0.2, 0.7, 0.9]]\n",
            "[fuzzy]\ninput_scale = [8.0, 8.0, 8.0]\n",
            "[control]\neta = [0.1]\n",
            "[mpc]\ny_d = [0.01, 0.01, 0.01]\n",
            "[security]\nstate_bound = [100.0, 100.0, 1.0]\n",
            "[security]\nrate_bound = [1.0]\n",
            "[plant]\nsensor_noise = [0.1, 0.1, 0.1]\n",
        ] {
            let e = Scenario::from_toml_str(&complete(src), "bad.toml")
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("expected 2 numbers") && e.contains("line 2"),
                "{src}: {e}"
            );
        }
        // A finite state beyond the physical bound (1e300 overflowed the records).
        let (_, f, reason) =
            invalid("[run]\ninitial_states = [[1e300, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]\n");
        assert_eq!(f, "run.initial_states[0]");
        assert!(reason.contains("state_bound"), "{reason}");
        // Names that would leave the run root, or hide the run.
        for name in ["../../x", "a/b", ".hidden", "x\\y", "a b"] {
            let src = format!("name = {name:?}\n");
            let (line, f, _) = invalid(&src);
            assert_eq!((line, f.as_str()), (Some(1), "name"), "{name}");
        }
        assert!(Scenario::paper_with(&["name=my-run_2.b".into()]).is_ok());
        // A --set value cannot carry a second TOML line.
        let e = Scenario::paper_with(&["name=x\n[run]\nts_s=1".into()]).unwrap_err();
        assert!(matches!(e, ScenarioError::Override { .. }), "{e}");
    }

    #[test]
    fn overrides_set_any_field() {
        let s = Scenario::paper_with(&[
            "fuzzy.kind=t1".into(),
            "delay.samples=5".into(),
            "mpc.x_e=[0,0,0,0]".into(),
        ])
        .unwrap();
        assert_eq!(s.fuzzy.kind, FuzzyKind::T1);
        assert_eq!(s.delay.samples, 5);
        assert_eq!(s.mpc.x_e, vec![0.0; 4]);
        assert_eq!(s.mpc_history(), 5);
        let e = Scenario::paper_with(&["delay.samples=0".into()])
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("--set: delay.samples"), "{e}");
        let e = Scenario::paper_with(&["fuzzy.nope=1".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope"), "{e}");
        assert!(matches!(
            Scenario::paper_with(&["novalue".into()]),
            Err(ScenarioError::Override { .. })
        ));
    }
}
