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
        let mut stream = SdpStream::default();
        for r in records {
            stream.push(r);
        }
        stream.finish()
    }
}

/// [`SdpSummary`] accumulated row by row in bounded memory: the solve times are kept as a
/// histogram of whole microseconds (the values the records hold), so the median is exact.
#[derive(Debug, Clone, Default)]
pub struct SdpStream {
    solves: u64,
    infeasible: u64,
    fallback: u64,
    kept_last: u64,
    reused: u64,
    saturated: u64,
    iterations: f64,
    us: std::collections::BTreeMap<u32, u64>,
}

impl SdpStream {
    /// Takes one row.
    pub fn push(&mut self, r: &StepRecord) {
        if let Some(solve) = &r.solve {
            self.solves += 1;
            self.infeasible += !solve.ok as u64;
            self.iterations += solve.iterations as f64;
            *self.us.entry(solve.us).or_default() += 1;
        }
        self.fallback += (r.mpc == MpcStatus::Fallback) as u64;
        self.kept_last += (r.mpc == MpcStatus::KeptLast) as u64;
        self.reused += (r.mpc == MpcStatus::Reused) as u64;
        self.saturated += (r.flags & crate::robot::flags::SATURATED != 0) as u64;
    }

    /// The `k`-th smallest solve time (0-based).
    fn us_at(&self, k: u64) -> f64 {
        let mut seen = 0;
        for (&us, &n) in &self.us {
            seen += n;
            if seen > k {
                return us as f64;
            }
        }
        f64::NAN
    }

    /// The summary so far.
    pub fn finish(&self) -> SdpSummary {
        let n = self.solves;
        SdpSummary {
            solves: n,
            infeasible: self.infeasible,
            fallback: self.fallback,
            kept_last: self.kept_last,
            reused: self.reused,
            saturated: self.saturated,
            // As `metrics::median`: the middle value, or the mean of the two middle ones.
            median_us: (n > 0).then(|| {
                if n % 2 == 1 {
                    self.us_at(n / 2)
                } else {
                    0.5 * (self.us_at(n / 2 - 1) + self.us_at(n / 2))
                }
            }),
            mean_iterations: (n > 0).then(|| self.iterations / n as f64),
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
        let mut stream = MetricsStream::new(robots, ts_s, tail_s);
        for rows in records.chunk_by(|a, b| a.step == b.step) {
            stream.push_step(rows);
        }
        stream.finish()
    }
}

/// One step of the tail window: its step, its disagreement, each robot's `|d|`.
type TailStep = (u64, State, Vec<(usize, [f64; 2])>);

/// [`Metrics`] accumulated step by step in bounded memory (what the coordinator keeps instead
/// of the records): running sums, and the rows of the last `tail_s` seconds for the tail
/// figures. [`Metrics::compute`] is this over a slice, so both give the same bits.
#[derive(Debug, Clone)]
pub struct MetricsStream {
    robots: usize,
    tail_s: f64,
    tail_steps: usize,
    sq_state: Vec<[f64; 2]>,
    sq_d: Vec<[f64; 2]>,
    sq_v: Vec<f64>,
    count: Vec<usize>,
    non_finite_rows: u64,
    /// The steps of the tail window.
    tail: std::collections::VecDeque<TailStep>,
    sdp: SdpStream,
}

impl MetricsStream {
    /// For a run of `robots` robots with sample period `ts_s`; tail window `tail_s`.
    pub fn new(robots: usize, ts_s: f64, tail_s: f64) -> Self {
        Self {
            robots,
            tail_s,
            tail_steps: (tail_s / ts_s).round() as usize,
            sq_state: vec![[0.0; 2]; robots],
            sq_d: vec![[0.0; 2]; robots],
            sq_v: vec![0.0; robots],
            count: vec![0; robots],
            non_finite_rows: 0,
            tail: std::collections::VecDeque::new(),
            sdp: SdpStream::default(),
        }
    }

    /// Takes the rows of one step (a failed robot's may be missing).
    pub fn push_step(&mut self, rows: &[StepRecord]) {
        let Some(first) = rows.first() else { return };
        let states: Vec<State> = rows
            .iter()
            .map(|r| State::new(r.state[0], r.state[1]))
            .collect();
        let mut tail_d = Vec::with_capacity(rows.len());
        for r in rows {
            self.sdp.push(r);
            let finite = r
                .state
                .iter()
                .chain(&r.measured)
                .chain(&r.d)
                .chain([&r.v1, &r.v2, &r.v])
                .all(|v| v.is_finite());
            self.non_finite_rows += !finite as u64;
            let l = r.robot.index();
            if l >= self.robots {
                continue;
            }
            self.count[l] += 1;
            self.sq_v[l] += r.v * r.v;
            for i in 0..2 {
                self.sq_state[l][i] += r.state[i] * r.state[i];
                self.sq_d[l][i] += r.d[i] * r.d[i];
            }
            tail_d.push((l, [r.d[0].abs(), r.d[1].abs()]));
        }
        self.tail
            .push_back((first.step, disagreement(&states), tail_d));
        while self.tail.len() > self.tail_steps {
            self.tail.pop_front();
        }
    }

    /// The metrics of what was pushed so far.
    pub fn finish(&self) -> Metrics {
        let robots = self.robots;
        let steps = self.tail.back().map_or(0, |t| t.0 + 1);
        let tail_from = steps.saturating_sub(self.tail_steps as u64);
        let mut tail_d = vec![[0.0f64; 2]; robots];
        let mut tail_dis = [0.0f64; 2];
        let mut final_dis = [0.0f64; 2];
        for (step, dis, ds) in self.tail.iter().filter(|t| t.0 >= tail_from) {
            tail_dis = [tail_dis[0].max(dis[0]), tail_dis[1].max(dis[1])];
            if step + 1 == steps {
                final_dis = [dis[0], dis[1]];
            }
            for (l, d) in ds {
                for i in 0..2 {
                    tail_d[*l][i] = tail_d[*l][i].max(d[i]);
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
        let (sq_state, sq_d, count) = (&self.sq_state, &self.sq_d, &self.count);
        Metrics {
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
            tail_s: self.tail_s,
            final_disagreement: final_dis,
            tail_disagreement: tail_dis,
            rms_input: (0..robots).map(|l| root(self.sq_v[l], count[l])).collect(),
            sdp: self.sdp.finish(),
            non_finite_rows: self.non_finite_rows,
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
