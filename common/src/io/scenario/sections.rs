//! The sections of a scenario file: one struct each, with the defaults (the paper's values,
//! or chosen and documented on the field).

use serde::{Deserialize, Serialize};

use crate::math::control::{FeedbackKind, FeedforwardKind};
use crate::math::fuzzy::FuzzyKind;
use crate::math::lmi::Backend;
use crate::RobotId;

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
    /// to clarabel, docs/usage.md, "Solvers").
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
