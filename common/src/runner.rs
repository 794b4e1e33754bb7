//! The in-process runner: a whole scenario in one thread, with the same per-robot code the agent
//! processes run ([`RobotNode`], [`PlantSide`]). It is the oracle for the distributed runtime and
//! the fast path for sweeps, and it is deterministic to the bit: no clocks, threads or random
//! numbers feed the trajectory (solve times go to statistics only).
//!
//! One step `u`, for every robot `l`:
//! 1. the sensor measures `y_l(u)` and `l` sends `(l, u, y_l(u))` to every robot that hears it;
//! 2. the controller side takes `y_l(u)` and the neighbour samples due (`u - T`) and computes `v_l(u)`;
//! 3. the plant side applies `v_l(u)` over one sample.
//!
//! Since `T >= 1`, step 2 uses only samples sent at earlier steps, so the order of robots within
//! a step does not matter: the distributed runtime can run them in parallel and match bit for bit.

use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use thiserror::Error;

use crate::attack::{AttackPlan, AttackScript, StepAttacks};
use crate::auth::RunKey;
use crate::control::Feedback;
use crate::graph::{disagreement, GraphError};
use crate::metrics::median;
pub use crate::mpc::SolveRecord;
use crate::mpc::{MpcError, MpcStats, MpcStatus};
use crate::robot::{NodeOutput, Outsider, PlantSide, RobotNode, Sender};
use crate::scenario::Scenario;
use crate::{RobotId, State, Step};

/// Errors setting a run up.
#[derive(Debug, Error)]
pub enum RunError {
    /// The scenario's graph is invalid.
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// A controller could not be built.
    #[error("{robot}: {source}")]
    Controller {
        /// Which robot.
        robot: RobotId,
        /// Cause.
        source: MpcError,
    },
}

/// One row of the trajectory: one robot at one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Step `u`.
    pub step: u64,
    /// Robot.
    pub robot: RobotId,
    /// Time `u Ts` in seconds.
    pub t_s: f64,
    /// True state `a_l(u)`.
    pub state: [f64; 2],
    /// Measured state used by the controller.
    pub measured: [f64; 2],
    /// `v1`.
    pub v1: f64,
    /// `v2`.
    pub v2: f64,
    /// Applied command `v`.
    pub v: f64,
    /// Consensus error `d_l(u)`.
    pub d: [f64; 2],
    /// `h_hat(a(u))`.
    pub h_hat: f64,
    /// `k_hat(a(u))`.
    pub k_hat: f64,
    /// True input gain over the one `v2` was divided by: the polytope's `gamma` scale the loop
    /// ran at (ground truth; [`crate::certificate`]).
    pub gain_ratio: f64,
    /// Velocity prediction error `xi` (NaN at step 0).
    pub xi: f64,
    /// MPC status.
    pub mpc: MpcStatus,
    /// [`crate::robot::flags`] bits.
    pub flags: u32,
    /// The MPC solve attempted at this step (its time is statistics, not trajectory).
    pub solve: Option<SolveRecord>,
}

impl StepRecord {
    /// Builds a row from the controller side's output, the true state and the true input gain.
    pub fn new(
        step: Step,
        robot: RobotId,
        ts_s: f64,
        truth: State,
        input_gain: f64,
        out: &NodeOutput,
    ) -> Self {
        let c = &out.control;
        Self {
            step: step.0,
            robot,
            t_s: step.0 as f64 * ts_s,
            state: [truth[0], truth[1]],
            measured: [out.measured[0], out.measured[1]],
            v1: c.v1,
            v2: c.v2,
            v: c.v,
            d: [out.d[0], out.d[1]],
            h_hat: c.h_hat,
            k_hat: c.k_hat,
            gain_ratio: input_gain / c.k_feedback,
            xi: c.xi,
            mpc: c.mpc,
            flags: out.flags,
            solve: c.solve,
        }
    }
}

/// Solver statistics over all robots.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SdpSummary {
    /// Solves attempted.
    pub solves: u64,
    /// Solves without a usable solution.
    pub infeasible: u64,
    /// Steps that applied the fallback gain.
    pub fallback: u64,
    /// Steps that kept the last good gain after a failure.
    pub kept_last: u64,
    /// Steps that reused the last gain (triggered policy).
    pub reused: u64,
    /// Steps with `v2` saturated.
    pub saturated: u64,
    /// Median solve time (microseconds).
    pub median_us: Option<f64>,
    /// Mean interior-point iterations per solve.
    pub mean_iterations: Option<f64>,
}

impl SdpSummary {
    /// From the per-step records (the same computation in-process and distributed).
    pub fn from_records(records: &[StepRecord]) -> Self {
        let solves: Vec<&SolveRecord> = records.iter().filter_map(|r| r.solve.as_ref()).collect();
        let count = |s: MpcStatus| records.iter().filter(|r| r.mpc == s).count() as u64;
        let us: Vec<f64> = solves.iter().map(|s| s.us as f64).collect();
        let n = solves.len() as u64;
        Self {
            solves: n,
            infeasible: solves.iter().filter(|s| !s.ok).count() as u64,
            fallback: count(MpcStatus::Fallback),
            kept_last: count(MpcStatus::KeptLast),
            reused: count(MpcStatus::Reused),
            saturated: records
                .iter()
                .filter(|r| r.flags & crate::robot::flags::SATURATED != 0)
                .count() as u64,
            median_us: median(&us),
            mean_iterations: (n > 0)
                .then(|| solves.iter().map(|s| s.iterations as f64).sum::<f64>() / n as f64),
        }
    }
}

/// Metrics of a run (the paper's Table 2 layout: per robot, per state).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Steps recorded.
    pub steps: u64,
    /// Robots.
    pub robots: usize,
    /// RMS of each robot's true state over the run (distance to the consensus point, the origin).
    pub rmse_state: Vec<[f64; 2]>,
    /// RMS of each robot's consensus error `d_l` over the run.
    pub rmse_consensus: Vec<[f64; 2]>,
    /// Largest `|d_l,i|` over the last `tail_s` seconds.
    pub tail_max_consensus: Vec<[f64; 2]>,
    /// Length of that tail window in seconds.
    pub tail_s: f64,
    /// Plain disagreement `max |a_l - a_m|` per state at the last step.
    pub final_disagreement: [f64; 2],
    /// Largest plain disagreement over the tail window.
    pub tail_disagreement: [f64; 2],
    /// RMS of `v` per robot (control effort).
    pub rms_input: Vec<f64>,
    /// Solver statistics.
    pub sdp: SdpSummary,
    /// Rows with any non-finite value.
    pub non_finite_rows: u64,
}

impl Metrics {
    /// Computes the metrics of a trajectory; `records` holds `steps x robots` rows, step-major.
    pub fn compute(records: &[StepRecord], robots: usize, ts_s: f64, tail_s: f64) -> Self {
        // One pass, grouped by step (rows are step-major; a failed robot may be missing).
        let steps = records.iter().map(|r| r.step + 1).max().unwrap_or(0);
        let tail_from = steps.saturating_sub((tail_s / ts_s).round() as u64);
        let mut sq_state = vec![[0.0f64; 2]; robots];
        let mut sq_d = vec![[0.0f64; 2]; robots];
        let mut sq_v = vec![0.0f64; robots];
        let mut count = vec![0usize; robots];
        let mut tail_d = vec![[0.0f64; 2]; robots];
        let mut tail_dis = [0.0f64; 2];
        let mut final_dis = [0.0f64; 2];
        let mut non_finite_rows = 0;
        for rows in records.chunk_by(|a, b| a.step == b.step) {
            let states: Vec<State> = rows
                .iter()
                .map(|r| State::new(r.state[0], r.state[1]))
                .collect();
            let dis = disagreement(&states);
            if rows[0].step >= tail_from {
                tail_dis = [tail_dis[0].max(dis[0]), tail_dis[1].max(dis[1])];
            }
            if rows[0].step + 1 == steps {
                final_dis = [dis[0], dis[1]];
            }
            for r in rows {
                let finite = r
                    .state
                    .iter()
                    .chain(&r.measured)
                    .chain(&r.d)
                    .chain([&r.v1, &r.v2, &r.v])
                    .all(|v| v.is_finite());
                non_finite_rows += !finite as u64;
                let l = r.robot.index();
                if l >= robots {
                    continue;
                }
                count[l] += 1;
                sq_v[l] += r.v * r.v;
                for i in 0..2 {
                    sq_state[l][i] += r.state[i] * r.state[i];
                    sq_d[l][i] += r.d[i] * r.d[i];
                    if r.step >= tail_from {
                        tail_d[l][i] = tail_d[l][i].max(r.d[i].abs());
                    }
                }
            }
        }
        let root = |sum: f64, n: usize| {
            if n == 0 {
                f64::NAN
            } else {
                (sum / n as f64).sqrt()
            }
        };
        Self {
            steps,
            robots,
            rmse_state: (0..robots)
                .map(|l| {
                    [
                        root(sq_state[l][0], count[l]),
                        root(sq_state[l][1], count[l]),
                    ]
                })
                .collect(),
            rmse_consensus: (0..robots)
                .map(|l| [root(sq_d[l][0], count[l]), root(sq_d[l][1], count[l])])
                .collect(),
            tail_max_consensus: tail_d,
            tail_s,
            final_disagreement: final_dis,
            tail_disagreement: tail_dis,
            rms_input: (0..robots).map(|l| root(sq_v[l], count[l])).collect(),
            sdp: SdpSummary::from_records(records),
            non_finite_rows,
        }
    }
}

/// A finished in-process run.
#[derive(Debug, Clone)]
pub struct RunOutput {
    /// Trajectory rows, step-major (`steps x robots`).
    pub records: Vec<StepRecord>,
    /// True if the step callback stopped the run early.
    pub interrupted: bool,
    /// Metrics.
    pub metrics: Metrics,
    /// Per-robot MPC statistics (empty entries for non-MPC controllers).
    pub mpc_stats: Vec<MpcStats>,
    /// Per-robot end-of-run reports.
    pub reports: Vec<crate::record::AgentReport>,
}

/// Length of the tail window for convergence metrics (the "last 5 s").
pub const TAIL_S: f64 = 5.0;

/// The end-of-run report of a node (the agent sends the same over IPC).
pub fn node_report(node: &RobotNode, injections: [u64; 2]) -> crate::record::AgentReport {
    crate::record::AgentReport {
        robot: node.id().0,
        counters: node.counters(),
        failed_by_status: node_mpc_stats(node).failed_by_status,
        injections,
        injection_steps: None,
        control: Default::default(),
    }
}

/// MPC statistics of a node (default for non-MPC controllers).
pub fn node_mpc_stats(node: &RobotNode) -> MpcStats {
    match node.controller().feedback() {
        Feedback::Mpc(m) => m.stats().clone(),
        _ => MpcStats::default(),
    }
}

/// What the step callback sees after each step.
#[derive(Debug, Clone, Copy)]
pub struct StepProgress<'a> {
    /// Steps done so far.
    pub done: u64,
    /// Steps in the run.
    pub steps: u64,
    /// This step's rows, one per robot.
    pub rows: &'a [StepRecord],
}

/// Runs a whole scenario in this thread, with an attack script's plant-side attacks if given.
/// `on_step` is called after each step; returning
/// `ControlFlow::Break(())` stops the run there (the output is then marked interrupted).
pub fn run_in_process(
    s: &Scenario,
    attacks: Option<&AttackScript>,
    mut on_step: impl FnMut(StepProgress<'_>) -> ControlFlow<()>,
) -> Result<RunOutput, RunError> {
    let graph = s.graph()?;
    let w = s.robots();
    let ids: Vec<RobotId> = (0..w).map(RobotId::from_index).collect();
    // In-process there is no one to keep a secret from: a key fixed by the scenario.
    let key = RunKey::from_seed(s.hash());
    let mut nodes = ids
        .iter()
        .map(|&l| {
            RobotNode::new(s, &graph, l)
                .map(|n| n.with_key(s, &key))
                .map_err(|source| RunError::Controller { robot: l, source })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut plants: Vec<PlantSide> = ids.iter().map(|&l| PlantSide::new(s, l)).collect();
    let mut plan = attacks.map(|a| AttackPlan::new(a, &graph, s.run.ts_s));
    let mut outsider = Outsider::default();
    let mut senders: Vec<Sender> = ids
        .iter()
        .map(|&l| Sender::new(s, &graph, l, &key))
        .collect();
    let steps = s.steps();
    let mut records = Vec::with_capacity(steps as usize * w);
    let mut interrupted = false;
    for u in 0..steps {
        let u = Step(u);
        let step_attacks = plan
            .as_mut()
            .map_or_else(StepAttacks::default, |p| p.step(u.0));
        for (plant, effect) in plants.iter_mut().zip(&step_attacks.plant) {
            plant.inject(*effect);
        }
        let measured: Vec<Option<State>> = plants.iter_mut().map(PlantSide::measure).collect();
        for (l, sender) in senders.iter_mut().enumerate() {
            // A denied measurement is neither used nor sent.
            let Some(state) = measured[l] else { continue };
            for (to, sample) in sender.samples(u, state, |to| step_attacks.tamper(ids[l], to)) {
                if plan.is_some() {
                    outsider.overhear(to, sample);
                }
                nodes[to.index()].offer(sample);
            }
        }
        for &(from, to, f) in &step_attacks.forgeries {
            if let Some(x) = outsider.forge(from, to, u, f) {
                nodes[to.index()].offer(x);
            }
        }
        for l in 0..w {
            let out = nodes[l].step(u, measured[l]);
            records.push(plants[l].close_loop(u, ids[l], s.run.ts_s, &out));
        }
        let rows = &records[records.len() - w..];
        if on_step(StepProgress {
            done: u.0 + 1,
            steps,
            rows,
        })
        .is_break()
        {
            interrupted = u.0 + 1 < steps;
            break;
        }
    }
    let mpc_stats: Vec<MpcStats> = nodes.iter().map(node_mpc_stats).collect();
    let reports = nodes.iter().map(|n| node_report(n, [0, 0])).collect();
    let metrics = Metrics::compute(&records, w, s.run.ts_s, TAIL_S);
    Ok(RunOutput {
        records,
        interrupted,
        metrics,
        mpc_stats,
        reports,
    })
}
