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

use std::ops::ControlFlow;
use thiserror::Error;

use crate::eval::metrics::{tail_s, Metrics};
use crate::math::control::Feedback;
use crate::math::graph::{Graph, GraphError};
use crate::math::mpc::MpcStats;
use crate::math::theorem::MpcError;
use crate::security::attack::Outsider;
use crate::security::attack::{AttackPlan, AttackScript, StepAttacks};
use crate::security::auth::RunKey;
use crate::sim::robot::{PlantParams, Robot, RobotNode, RobotParams};
use crate::trace::{AgentReport, Divergence, Injections, StepRecord};
use crate::{RobotId, Step};

/// Errors setting a run up.
#[derive(Debug, Error)]
pub enum RunError {
    /// The scenario's graph is invalid.
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// A controller could not be built.
    #[error("building the controller of {robot}")]
    Controller {
        /// Which robot.
        robot: RobotId,
        /// Cause.
        source: MpcError,
    },
}

/// A finished in-process run.
#[derive(Debug, Clone)]
pub struct RunOutput {
    /// Trajectory rows, step-major (`steps x robots`).
    pub records: Vec<StepRecord>,
    /// True if the step callback stopped the run early.
    pub interrupted: bool,
    /// Set if a robot's state went non-finite: the run stopped after that step.
    pub diverged: Option<Divergence>,
    /// Metrics.
    pub metrics: Metrics,
    /// Per-robot MPC statistics (empty entries for non-MPC controllers).
    pub mpc_stats: Vec<MpcStats>,
    /// Per-robot end-of-run reports.
    pub reports: Vec<AgentReport>,
}

/// The end-of-run report of a node (the agent sends the same over IPC).
pub fn node_report(node: &RobotNode, injections: Injections) -> AgentReport {
    AgentReport {
        robot: node.id().0,
        counters: node.counters(),
        failed_by_status: node_mpc_stats(node).failed_by_status,
        dense_fallbacks: node_mpc_stats(node).dense_fallbacks,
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

/// Everything a whole run is built from (`Scenario::run_params`).
#[derive(Debug, Clone)]
pub struct RunParams {
    /// The communication graph.
    pub graph: Graph,
    /// Sample period `Ts` (s).
    pub ts_s: f64,
    /// Steps to run.
    pub steps: u64,
    /// Seed of the run key (in-process there is no one to keep a secret from).
    pub key_seed: u64,
    /// Each robot's controller and plant sides, by robot index.
    pub robots: Vec<(RobotParams, PlantParams)>,
}

/// Runs a whole scenario (`Scenario::run_params`) in this thread, with an attack script's
/// plant-side attacks if given. `on_step` is called after each step; returning
/// `ControlFlow::Break(())` stops the run there (the output is then marked interrupted).
pub fn run_in_process(
    p: &RunParams,
    attacks: Option<&AttackScript>,
    mut on_step: impl FnMut(StepProgress<'_>) -> ControlFlow<()>,
) -> Result<RunOutput, RunError> {
    let graph = &p.graph;
    let w = p.robots.len();
    let key = RunKey::from_seed(p.key_seed);
    let mut robots = p
        .robots
        .iter()
        .map(|(r, plant)| {
            Robot::new(r, plant, graph, &key).map_err(|source| RunError::Controller {
                robot: r.id,
                source,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut plan = attacks.map(|a| AttackPlan::new(a, graph, p.ts_s));
    let mut outsider = Outsider::default();
    let steps = p.steps;
    // Reserved up to a bound: the rows are kept, but a long run's are not asked for at once.
    let mut records = Vec::with_capacity((steps as usize).saturating_mul(w).min(1 << 20));
    let mut interrupted = false;
    let mut diverged = None;
    for u in 0..steps {
        let u = Step(u);
        let step_attacks = plan
            .as_mut()
            .map_or_else(StepAttacks::default, |p| p.step(u.0));
        if plan.is_some() {
            // What the attacker process would send and the agent's injection port accept.
            for robot in robots.iter_mut() {
                let me = robot.id();
                for change in robot.attacks.changes_to(me, &step_attacks) {
                    robot.attacks.apply(me, graph, change);
                }
            }
        }
        let mut measured = Vec::with_capacity(w);
        for l in 0..w {
            let (y, samples) = robots[l].sense(u);
            measured.push(y);
            for (to, sample) in samples {
                if plan.is_some() {
                    outsider.overhear(to, sample);
                }
                robots[to.index()].node.offer(sample);
            }
        }
        for &(from, to, f) in &step_attacks.forgeries {
            if let Some(x) = outsider.forge(from, to, u, f) {
                robots[to.index()].node.offer(x);
            }
        }
        for (robot, y) in robots.iter_mut().zip(measured) {
            records.push(robot.act(u, y));
        }
        let rows = &records[records.len() - w..];
        let stopped = on_step(StepProgress {
            done: u.0 + 1,
            steps,
            rows,
        })
        .is_break();
        diverged = Divergence::find(rows);
        if stopped || diverged.is_some() {
            interrupted = stopped && u.0 + 1 < steps;
            break;
        }
    }
    let mpc_stats: Vec<MpcStats> = robots.iter().map(|r| node_mpc_stats(&r.node)).collect();
    let reports = robots
        .iter()
        .map(|r| node_report(&r.node, Injections::default()))
        .collect();
    let metrics = Metrics::compute(&records, w, p.ts_s, tail_s(steps as f64 * p.ts_s));
    Ok(RunOutput {
        records,
        interrupted,
        diverged,
        metrics,
        mpc_stats,
        reports,
    })
}
