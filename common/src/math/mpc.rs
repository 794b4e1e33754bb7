//! The running MPC of Theorem 5.1: each step it re-solves the problem of `math::theorem` (or
//! keeps a certified gain, or applies an offline set's), saturates the input and counts what it did.

use nalgebra::RowVector2;
use serde::{Deserialize, Serialize};
use std::time::Instant;

use crate::math::ipm::Workspace;
use crate::math::lmi::LmiStatus;
use crate::math::offline::{OfflineDesign, OfflineSets};
use crate::math::theorem::{
    fallback_gain, solve_theorem_in, ErrorModel, Invariance, MpcError, TheoremParams,
    TheoremSolution, INPUT_ACTIVE,
};
use crate::State;

/// When to re-solve the MPC problem.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case", deny_unknown_fields)]
pub enum ResolvePolicy {
    /// Solve every step (the paper's receding horizon).
    EveryStep,
    /// Keep the last gain while it is certified; re-solve when
    /// - the Lyapunov-Krasovskii value `rho = d'A^-1 d + sum d_k'B^-1 d_k` of the last solution
    ///   exceeds 1: the state left the last invariant set, where the gain's guarantees hold;
    /// - or `rho < shrink` and the input bound (58) was active at the last solve
    ///   ([`TheoremSolution::input_use`] >= [`INPUT_ACTIVE`]): the state has moved deep inside,
    ///   so a less constrained gain may exist;
    /// - or the gain is `max_age` steps old.
    ///
    /// What holds: while `rho <= 1` the last solution satisfies (58), (59) and the current
    /// (60), so it is *feasible* for the current problem and its certificate (decrease of the
    /// functional, input bound on the invariant set) applies. What does not: it is in general
    /// not the current problem's *optimum*. (60) depends on the direction of the history, not
    /// only its size, so even with (58) inactive the optimal gain changes from step to step
    /// (for robot 1 of the paper, `(-9.760, -0.147)` at `d0 = (1, 0)` and `(-8.597, -0.118)` at
    /// `d0 = (0, 1)`). The rule trades that optimality for fewer solves; `launch experiment
    /// resolve` measures what it costs against solving every step.
    ///
    /// After a failed solve, retry every `retry_every` steps.
    Triggered {
        /// Re-solve when `rho` falls below this (0 < shrink < 1).
        shrink: f64,
        /// Re-solve at least this often (steps).
        max_age: u32,
        /// Steps between attempts while no solution is usable.
        retry_every: u32,
    },
    /// Never solve online: the nested invariant sets of [`crate::math::offline`], computed
    /// before the run, and the gain of the innermost one that holds the history; outside them
    /// the fallback gain.
    Offline(OfflineDesign),
}

/// What the MPC did at one step, recorded per step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum MpcStatus {
    /// Solved this step; the new gain is applied.
    Solved = 0,
    /// Not re-solved (triggered policy); the last solved gain is applied.
    Reused = 1,
    /// Solve failed; the last good gain is kept.
    KeptLast = 2,
    /// No good gain yet (or ever); the fallback gain, saturated.
    Fallback = 3,
    /// `d = 0`: nothing to do.
    Idle = 4,
    /// Not an MPC controller (LQR, sliding mode).
    NotMpc = 5,
    /// Offline policy: the gain of the innermost precomputed set that holds the history.
    Offline = 6,
}

/// Solver statistics of one robot's MPC.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MpcStats {
    /// Solves attempted.
    pub solves: u64,
    /// Solves that gave a usable solution.
    pub solved: u64,
    /// Solves that did not (infeasible, numerical error, no progress, iteration limit).
    pub infeasible: u64,
    /// Failed solves by clarabel status.
    pub failed_by_status: Vec<(LmiStatus, u64)>,
    /// Steps that applied the fallback gain.
    pub fallback_steps: u64,
    /// Steps that kept the last good gain after a failed solve.
    pub kept_last_steps: u64,
    /// Steps that reused the last gain without solving (triggered policy).
    pub reused_steps: u64,
    /// Steps where `|v2|` hit `vmax` and was saturated.
    pub saturated_steps: u64,
    /// Sum of interior-point iterations.
    pub iterations: u64,
    /// Wall time of every solve in microseconds (statistics only: never feeds the control).
    pub solve_us: Vec<u32>,
    /// Solves whose problem could not be built ([`MpcError`]: a defect, not a numerical
    /// outcome; kept out of `infeasible` and `failed_by_status`).
    #[serde(default)]
    pub problem_errors: u64,
    /// Offline policy: the number of nested sets.
    #[serde(default)]
    pub offline_sets: u64,
    /// Offline policy: steps inside a set (its gain applied, certified); the steps outside
    /// every set are its `fallback_steps`.
    #[serde(default)]
    pub offline_steps: u64,
    /// Solves the dense method could not certify, handed to clarabel (`mpc.solver = "dense"`).
    #[serde(default)]
    pub dense_fallbacks: u64,
}

impl MpcStats {
    fn count_failure(&mut self, s: LmiStatus) {
        match self.failed_by_status.iter_mut().find(|(k, _)| *k == s) {
            Some((_, n)) => *n += 1,
            None => self.failed_by_status.push((s, 1)),
        }
    }
}

/// A solve attempted at one step (recorded per step; the time is statistics only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SolveRecord {
    /// The solve gave a usable solution.
    pub ok: bool,
    /// Wall time (us).
    pub us: u32,
    /// Interior-point iterations.
    pub iterations: u32,
}

/// One step's output of the MPC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcStep {
    /// The solve attempted this step, if any.
    pub solve: Option<SolveRecord>,
    /// `v2`, saturated to `vmax`.
    pub v2: f64,
    /// What the MPC did.
    pub status: MpcStatus,
    /// True if `v2` was saturated.
    pub saturated: bool,
}

#[derive(Debug, Clone, Copy)]
struct ActiveGain {
    solution: TheoremSolution,
    input_active: bool,
    age: u32,
}

/// The per-robot robust MPC, solved online.
#[derive(Debug, Clone)]
pub struct RobustMpc {
    vertices: Vec<ErrorModel>,
    params: TheoremParams,
    policy: ResolvePolicy,
    fallback: RowVector2<f64>,
    active: Option<ActiveGain>,
    since_attempt: u32,
    stats: MpcStats,
    offline: Option<OfflineSets>,
    /// The dense solver's matrices, reused from step to step.
    workspace: Workspace,
}

impl RobustMpc {
    /// Builds the MPC and its fallback gain (solved here, once), and with the offline policy
    /// its nested sets.
    pub fn new(
        vertices: Vec<ErrorModel>,
        params: TheoremParams,
        policy: ResolvePolicy,
    ) -> Result<Self, MpcError> {
        Self::with_offline_sets(vertices, params, policy, None)
    }

    /// [`RobustMpc::new`] with the offline policy's sets already computed (a cache's), or
    /// `None` to compute them here; ignored by the other policies.
    pub fn with_offline_sets(
        vertices: Vec<ErrorModel>,
        params: TheoremParams,
        policy: ResolvePolicy,
        sets: Option<OfflineSets>,
    ) -> Result<Self, MpcError> {
        let offline = match (policy, sets) {
            (ResolvePolicy::Offline(_), Some(sets)) => Some(sets),
            (ResolvePolicy::Offline(design), _) => {
                Some(OfflineSets::compute(&vertices, &params, &design)?)
            }
            _ => None,
        };
        // The offline design carries its fallback gain: a cached one needs no solve.
        let fallback = match &offline {
            Some(o) => o.fallback,
            None => fallback_gain(&vertices, &params)?,
        };
        let stats = MpcStats {
            offline_sets: offline.as_ref().map_or(0, |o| o.sets.len() as u64),
            ..MpcStats::default()
        };
        Ok(Self {
            vertices,
            params,
            policy,
            fallback,
            active: None,
            since_attempt: u32::MAX,
            stats,
            offline,
            workspace: Workspace::default(),
        })
    }

    /// The offline policy's nested sets, outermost first.
    pub fn offline_sets(&self) -> Option<&OfflineSets> {
        self.offline.as_ref()
    }

    /// The fallback gain.
    pub fn fallback_gain(&self) -> RowVector2<f64> {
        self.fallback
    }

    /// Statistics so far.
    pub fn stats(&self) -> &MpcStats {
        &self.stats
    }

    /// The gain applied at the last step (fallback if none solved yet).
    pub fn gain(&self) -> RowVector2<f64> {
        self.active.map_or(self.fallback, |a| a.solution.gain)
    }

    /// The Lyapunov-Krasovskii value of `history` (`[d(u), d(u-1), ...]`) under the last
    /// solution: at most 1 inside its invariant set, eq. (88). `None` before any solution.
    pub fn certified_value(&self, history: &[State]) -> Option<f64> {
        self.active.as_ref().map(|g| g.solution.lk_value(history))
    }

    /// The last solution, if any.
    pub fn solution(&self) -> Option<&TheoremSolution> {
        self.active.as_ref().map(|g| &g.solution)
    }

    fn wants_solve(&self, history: &[State]) -> bool {
        match self.policy {
            ResolvePolicy::EveryStep => true,
            ResolvePolicy::Offline(_) => false,
            ResolvePolicy::Triggered {
                shrink,
                max_age,
                retry_every,
            } => match &self.active {
                None => self.since_attempt >= retry_every,
                Some(g) => {
                    let rho = g.solution.lk_value(history);
                    rho > 1.0 + 1e-9 || (g.input_active && rho < shrink) || g.age >= max_age
                }
            },
        }
    }

    /// One step: `history[0] = d(u)`, `history[k] = d(u-k)`, `k <= e`.
    pub fn step(&mut self, history: &[State]) -> MpcStep {
        let idle = MpcStep {
            solve: None,
            v2: 0.0,
            status: MpcStatus::Idle,
            saturated: false,
        };
        let d = history[0];
        // Unusable input (NaN, infinity) or nothing to do: act on neither.
        if !history.iter().all(|h| h.iter().all(|v| v.is_finite())) || d == State::zeros() {
            return idle;
        }
        let (solve, status) = if self.offline.is_some() {
            (None, self.offline_step(history))
        } else {
            match self.online_step(history) {
                Some(done) => done,
                None => return idle,
            }
        };
        match status {
            MpcStatus::Fallback => self.stats.fallback_steps += 1,
            MpcStatus::KeptLast => self.stats.kept_last_steps += 1,
            MpcStatus::Reused => self.stats.reused_steps += 1,
            _ => {}
        }
        let raw = (self.gain() * d)[(0, 0)];
        let v2 = raw.clamp(-self.params.v_max, self.params.v_max);
        let saturated = v2 != raw;
        if saturated {
            self.stats.saturated_steps += 1;
        }
        MpcStep {
            solve,
            v2,
            status,
            saturated,
        }
    }

    /// The offline policy's step: the innermost set that holds the history becomes the active
    /// solution; outside every set there is none (the fallback gain).
    fn offline_step(&mut self, history: &[State]) -> MpcStatus {
        let Some(sets) = &self.offline else {
            return MpcStatus::Fallback;
        };
        self.active = sets.locate(history).map(|i| ActiveGain {
            solution: sets.sets[i].solution,
            input_active: false,
            age: 0,
        });
        if self.active.is_some() {
            self.stats.offline_steps += 1;
            MpcStatus::Offline
        } else {
            MpcStatus::Fallback
        }
    }

    /// The online policies' step: solve if the policy wants to, keep or drop the active
    /// solution. `None` when there is nothing to solve (a zero history).
    fn online_step(&mut self, history: &[State]) -> Option<(Option<SolveRecord>, MpcStatus)> {
        let mut solve = None;
        if self.wants_solve(history) {
            self.since_attempt = 0;
            let t0 = Instant::now();
            let outcome = solve_theorem_in(
                &mut self.workspace,
                &self.vertices,
                &self.params,
                Invariance::History(history),
                None,
            );
            let us = t0.elapsed().as_micros().min(u32::MAX as u128) as u32;
            let (solution, status, iterations) = match outcome {
                Ok(Some(o)) => {
                    self.stats.dense_fallbacks += o.dense_fallback as u64;
                    (o.solution, Some(o.status), o.iterations)
                }
                // A zero history (every |d| is 0): nothing to solve, nothing failed.
                Ok(None) => return None,
                Err(_) => (None, None, 0),
            };
            self.stats.solves += 1;
            self.stats.iterations += iterations as u64;
            self.stats.solve_us.push(us);
            match (solution, status) {
                (Some(s), _) => {
                    self.stats.solved += 1;
                    let input_active = s.input_use >= INPUT_ACTIVE;
                    self.active = Some(ActiveGain {
                        solution: s,
                        input_active,
                        age: 0,
                    });
                }
                (None, Some(status)) => {
                    self.stats.infeasible += 1;
                    self.stats.count_failure(status);
                }
                (None, None) => self.stats.problem_errors += 1,
            }
            solve = Some(SolveRecord {
                ok: solution.is_some(),
                us,
                iterations,
            });
        } else {
            self.since_attempt = self.since_attempt.saturating_add(1);
        }
        let status = match (solve, self.active.is_some()) {
            (Some(SolveRecord { ok: true, .. }), _) => MpcStatus::Solved,
            (Some(_), true) => MpcStatus::KeptLast,
            (None, true) => MpcStatus::Reused,
            (_, false) => MpcStatus::Fallback,
        };
        if let Some(g) = self.active.as_mut() {
            g.age = g.age.saturating_add(1);
        }
        Some((solve, status))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::theorem::solve_theorem;
    use crate::math::theorem::tests::{paper_vertices, params};

    #[test]
    fn closed_loop_error_model_decays_within_the_input_bound() {
        // Simulate the nominal delayed model at a vertex, with the MPC solving every step.
        for x_e in [0.2, 0.6] {
            let vs = paper_vertices(x_e);
            let v_max = 1.0;
            let mut mpc =
                RobustMpc::new(vs.clone(), params(v_max), ResolvePolicy::EveryStep).unwrap();
            let e = 2;
            let mut hist: Vec<State> = vec![State::new(0.04, -0.02); e + 1];
            let model = vs[0];
            let start = hist[0].norm();
            for _ in 0..400 {
                let out = mpc.step(&hist);
                assert!(out.v2.abs() <= v_max + 1e-12);
                let next = model.alpha * hist[0] + model.alpha_e * hist[e] + model.gamma * out.v2;
                hist.rotate_right(1);
                hist[0] = next;
            }
            assert!(
                hist[0].norm() < 1e-3 * start,
                "x_e {x_e}: |d| = {} from {start}",
                hist[0].norm()
            );
            let st = mpc.stats();
            assert!(st.solved > 0);
        }
    }

    #[test]
    fn triggered_policy_solves_only_when_the_state_leaves_the_certified_set() {
        let vs = paper_vertices(0.4);
        let policy = ResolvePolicy::Triggered {
            shrink: 0.5,
            max_age: 10_000,
            retry_every: 5,
        };
        let mut mpc = RobustMpc::new(vs.clone(), params(20.0), policy).unwrap();
        let model = vs[1];
        let mut hist: Vec<State> = vec![State::new(0.2, -0.1); 2];
        for _ in 0..200 {
            let out = mpc.step(&hist);
            let next = model.alpha * hist[0] + model.alpha_e * hist[1] + model.gamma * out.v2;
            hist.rotate_right(1);
            hist[0] = next;
        }
        // On the model itself the LK value only decreases, the bound (58) is inactive at these
        // radii, so the first solution is never left and never improvable: one solve.
        assert_eq!(mpc.stats().solves, 1);
        assert!(hist[0].norm() < 1e-6, "|d| = {}", hist[0].norm());
        // A jump out of the invariant set (rho > 1) forces a re-solve.
        let out = mpc.step(&[State::new(0.5, 0.3), State::new(0.5, 0.3)]);
        assert_eq!(out.status, MpcStatus::Solved);
        assert_eq!(mpc.stats().solves, 2);
    }

    #[test]
    fn infeasible_problem_maps_to_status_and_uses_fallback() {
        // A tiny input bound with a large error: (58) and (60) cannot hold together.
        let vs = paper_vertices(0.6);
        let p = params(1e-3);
        let hist = vec![State::new(5.0, 5.0); 3];
        let o = solve_theorem(&vs, &p, Invariance::History(&hist))
            .unwrap()
            .unwrap();
        assert!(o.solution.is_none());
        assert_ne!(o.status, LmiStatus::Solved);
        let mut mpc = RobustMpc::new(vs, p, ResolvePolicy::EveryStep).unwrap();
        let out = mpc.step(&hist);
        assert_eq!(out.status, MpcStatus::Fallback);
        assert!(out.saturated && out.v2.abs() <= 1e-3);
        assert_eq!(mpc.stats().infeasible, 1);
        assert_eq!(mpc.stats().fallback_steps, 1);
        // The fallback gain is the unit-ball design: it is what was applied.
        let raw = (mpc.fallback_gain() * hist[0])[(0, 0)];
        assert_eq!(out.v2, raw.clamp(-1e-3, 1e-3));
    }

    #[test]
    fn the_offline_policy_applies_the_innermost_set_and_falls_back_outside() {
        let vs = paper_vertices(0.4);
        let design = OfflineDesign {
            levels: 10,
            ratio: 0.7,
            outer: 1.0,
            history: 1,
        };
        let mut mpc =
            RobustMpc::new(vs.clone(), params(20.0), ResolvePolicy::Offline(design)).unwrap();
        let sets = mpc.offline_sets().unwrap().clone();
        assert_eq!(mpc.stats().offline_sets, sets.sets.len() as u64);
        let inner = sets.sets.last().unwrap().solution;
        let small = vec![State::new(0.01, -0.02); 2];
        let out = mpc.step(&small);
        assert_eq!((out.status, out.solve), (MpcStatus::Offline, None));
        assert_eq!(out.v2, (inner.gain * small[0])[(0, 0)]);
        assert_eq!(mpc.certified_value(&small), Some(inner.lk_value(&small)));
        let far = vec![State::new(50.0, 0.0); 2];
        let out = mpc.step(&far);
        assert_eq!(out.status, MpcStatus::Fallback);
        assert!(out.saturated);
        assert_eq!(
            out.v2,
            (mpc.fallback_gain() * far[0])[(0, 0)].clamp(-20.0, 20.0)
        );
        let st = mpc.stats();
        assert_eq!((st.solves, st.offline_steps, st.fallback_steps), (0, 1, 1));
        // Sets handed over (a cache's) are used as they are.
        let again = RobustMpc::with_offline_sets(
            vs,
            params(20.0),
            ResolvePolicy::Offline(design),
            Some(sets.clone()),
        )
        .unwrap();
        assert_eq!(again.offline_sets(), Some(&sets));
    }

    #[test]
    fn kept_last_after_a_failure() {
        let vs = paper_vertices(0.2);
        let mut mpc = RobustMpc::new(vs, params(1.0), ResolvePolicy::EveryStep).unwrap();
        let ok = vec![State::new(0.01, 0.0); 2];
        assert_eq!(mpc.step(&ok).status, MpcStatus::Solved);
        let g = mpc.gain();
        let bad = vec![State::new(1e4, 1e4); 2];
        let out = mpc.step(&bad);
        assert_eq!(out.status, MpcStatus::KeptLast);
        assert_eq!(mpc.gain(), g);
    }

    #[test]
    fn non_finite_history_is_ignored() {
        let mut mpc =
            RobustMpc::new(paper_vertices(0.2), params(1.0), ResolvePolicy::EveryStep).unwrap();
        let out = mpc.step(&[State::new(f64::NAN, 0.0)]);
        assert_eq!((out.v2, out.status), (0.0, MpcStatus::Idle));
        assert_eq!(mpc.stats().solves, 0);
    }

    #[test]
    fn tiny_errors_are_solved_not_lost_to_underflow() {
        // sigma = 1e-170: sigma^2 underflows, so A in the units of d is zero; the certificate is
        // kept in the solver's units and the solve counts as what it is, a success.
        let vs = paper_vertices(0.4);
        let mut mpc = RobustMpc::new(vs, params(20.0), ResolvePolicy::EveryStep).unwrap();
        for scale in [1e-3, 1e-100, 1e-170] {
            let hist = [State::new(0.3, -0.1) * scale, State::new(0.25, 0.0) * scale];
            let out = mpc.step(&hist);
            assert_eq!(out.status, MpcStatus::Solved, "scale {scale}");
            let rho = mpc.certified_value(&hist).unwrap();
            assert!(rho.is_finite() && rho <= 1.0 + 1e-6, "scale {scale}: {rho}");
        }
        assert_eq!((mpc.stats().solved, mpc.stats().infeasible), (3, 0));
    }
}
