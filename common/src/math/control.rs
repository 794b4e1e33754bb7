//! Controllers behind one interface, [`Controller::step`], used by the same per-robot loop.
//!
//! Every controller is `v = v1 + v2 / k` (eqs. 3-5 and 92):
//! - the feed-forward `v1 = k_hat^-1 (-h_hat + (alpha_l a)_2)` cancels the modelled dynamics and
//!   imposes the second row of `alpha_l` (eq. 4; `eta = 0.1, 0.1` in eq. 96);
//! - the feedback `v2` acts on the local consensus error `d` and is designed to enter the velocity
//!   with unit gain, eq. (5). The plant's discrete input gain is `k ~ Ts`, so `v2` is divided by
//!   `k = k_hat` (otherwise the designed gain reaches the velocity scaled by `k`, of order `Ts`,
//!   and is 20-100 times too weak), or,
//!   with `control.certify_gain`, by `k_hat` kept in the range where Theorem 5.1's polytope holds
//!   the true gain (`Scenario::certified_gain_range`).
//!
//! Feed-forward and feedback are separate choices (`control.feedforward`, `control.feedback`);
//! the presets (`control.kind`) name four pairs:
//!
//! | preset | feed-forward `v1` | feedback `v2` |
//! |---|---|---|
//! | proposed | learned: fuzzy `h_hat`, `k_hat`, online | Theorem 5.1 (delayed term `x_e I`) |
//! | standard MPC | nominal (linear part of eq. 94) | LMI MPC without the delayed term |
//! | LQR | nominal | discrete LQR on the nominal error model |
//! | sliding mode | nominal | discrete reaching law on `s = slope d1 + d2` |
//!
//! With `none`, `v1 = 0` and the feedback is designed on the nominal plant itself. The fuzzy
//! type (T1/T2/T3) is the scenario's `fuzzy.kind`.

use nalgebra::RowVector2;
use serde::{Deserialize, Serialize};

use crate::math::estimator::{FuzzyModel, NominalModel};
use crate::math::mpc::ResolvePolicy;
use crate::math::mpc::{MpcStatus, RobustMpc, SolveRecord};
use crate::math::offline::OfflineSets;
use crate::math::theorem::TheoremParams;
use crate::math::theorem::{dlqr, ErrorModel, MpcError};
use crate::State;

/// The model behind `v1`.
#[derive(Debug, Clone)]
pub enum Feedforward {
    /// The paper's fuzzy systems, learned online.
    Fuzzy(Box<FuzzyModel>),
    /// The linear part of eq. (94), fixed.
    Nominal(NominalModel),
    /// No `v1`; the nominal model still gives the input gain `v2` is divided by and the
    /// velocity prediction the defences use.
    Off(NominalModel),
}

impl Feedforward {
    /// Which feed-forward this is.
    pub fn kind(&self) -> FeedforwardKind {
        match self {
            Feedforward::Fuzzy(_) => FeedforwardKind::Learned,
            Feedforward::Nominal(_) => FeedforwardKind::Nominal,
            Feedforward::Off(_) => FeedforwardKind::None,
        }
    }
}

/// The law behind `v2`.
#[derive(Debug, Clone)]
pub enum Feedback {
    /// Robust MPC of Theorem 5.1.
    Mpc(Box<RobustMpc>),
    /// Fixed LQR gain, saturated at `v_max`.
    Lqr {
        /// `v2 = gain d`.
        gain: RowVector2<f64>,
        /// Saturation.
        v_max: f64,
    },
    /// Discrete sliding mode, saturated at `v_max`.
    SlidingMode(SlidingMode),
}

/// Discrete sliding-mode law on the nominal error model `d(u+1) = alpha d + gamma v2`:
/// `s = c d` with `c = [slope, 1]`; `v2` makes `s(u+1) = (1 - q Ts) s - eps Ts sat(s / phi)`.
#[derive(Debug, Clone, Copy)]
pub struct SlidingMode {
    /// Surface `c`.
    pub surface: RowVector2<f64>,
    /// Nominal error model.
    pub model: ErrorModel,
    /// Reaching rate `q`.
    pub reaching_rate: f64,
    /// Switching gain `eps`.
    pub switching_gain: f64,
    /// Boundary layer `phi`.
    pub boundary: f64,
    /// Sample period.
    pub ts_s: f64,
    /// Saturation of `v2`.
    pub v_max: f64,
}

impl SlidingMode {
    /// `v2` for the current consensus error.
    pub fn law(&self, d: &State) -> f64 {
        let s = (self.surface * d)[(0, 0)];
        let target = (1.0 - self.reaching_rate * self.ts_s) * s
            - self.switching_gain * self.ts_s * (s / self.boundary).clamp(-1.0, 1.0);
        let drift = (self.surface * self.model.alpha * d)[(0, 0)];
        let authority = (self.surface * self.model.gamma)[(0, 0)];
        ((target - drift) / authority).clamp(-self.v_max, self.v_max)
    }
}

/// What the controller computed at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Control {
    /// Feed-forward part `v1`.
    pub v1: f64,
    /// Feedback part `v2` (before division by `k_feedback`).
    pub v2: f64,
    /// Applied command `v = v1 + v2 / k_feedback`.
    pub v: f64,
    /// `h_hat(a(u))`.
    pub h_hat: f64,
    /// `k_hat(a(u))`.
    pub k_hat: f64,
    /// What `v2` was divided by: `k_hat`, or `k_hat` kept in the certified range.
    pub k_feedback: f64,
    /// Prior one-step prediction error of the velocity, `xi` (eq. 29); NaN on the first step.
    pub xi: f64,
    /// What the MPC did.
    pub mpc: MpcStatus,
    /// `v2` was saturated.
    pub saturated: bool,
    /// The fuzzy systems fired no rule (nearest-rule fallback).
    pub fuzzy_fallback: bool,
    /// The learning update was skipped (non-finite data).
    pub learning_skipped: bool,
    /// The MPC solve attempted this step, if any.
    pub solve: Option<SolveRecord>,
}

/// What `v1` cancels (eq. 3): the part of the dynamics the controller models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedforwardKind {
    /// Nothing: `v1 = 0`, the feedback acts on the plant as it is (its design model is the
    /// nominal plant, without `eta`).
    None,
    /// The linear part of eq. (94) (`[nominal]`), fixed.
    Nominal,
    /// The paper's fuzzy systems, learned online (`[fuzzy]`).
    Learned,
}

/// The law behind `v2`, designed on the error model that the feed-forward leaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedbackKind {
    /// Theorem 5.1: robust LMI MPC over the polytope, with the delayed term `alpha_e = x_e I`.
    Theorem51,
    /// The same LMI MPC without the delayed term (`alpha_e = 0`; Kothare et al. 1996).
    StandardMpc,
    /// Discrete LQR on the nominal error model, saturated at `v_max`.
    Lqr,
    /// Discrete sliding mode on the nominal error model (`[smc]`).
    SlidingMode,
}

impl FeedbackKind {
    /// True for the LMI MPCs (a polytope, a certificate).
    pub fn is_mpc(self) -> bool {
        matches!(self, FeedbackKind::Theorem51 | FeedbackKind::StandardMpc)
    }
}

/// Sliding-mode baseline: surface `s = slope d1 + d2`, reaching law
/// `s(u+1) = (1 - q Ts) s - eps Ts sat(s / boundary)` on the nominal error model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmcGains {
    /// Surface slope (1/s).
    pub slope: f64,
    /// Reaching rate `q` (1/s), `q Ts < 1`.
    pub reaching_rate: f64,
    /// Switching gain `eps`.
    pub switching_gain: f64,
    /// Boundary layer width.
    pub boundary: f64,
}

impl Default for SmcGains {
    fn default() -> Self {
        Self {
            slope: 2.0,
            reaching_rate: 5.0,
            switching_gain: 0.5,
            boundary: 0.05,
        }
    }
}

/// Everything a robot's controller is built from (the scenario's `[control]`, `[nominal]`,
/// `[fuzzy]`, `[mpc]`, `[smc]` and the plant's actuator limit, converted for one robot by
/// `Scenario::controller_params`).
#[derive(Debug, Clone)]
pub struct ControllerParams {
    /// The feed-forward, with its model (the fuzzy systems of eqs. 17-33 when learned).
    pub feedforward: Feedforward,
    /// The feedback law.
    pub feedback: FeedbackKind,
    /// Sample period `Ts` (s).
    pub ts_s: f64,
    /// The second row of `alpha_l` the feed-forward imposes (eq. 4).
    pub eta: [f64; 2],
    /// The nominal error model `d(u+1) = alpha d + gamma v2` (LQR and sliding mode).
    pub nominal: ErrorModel,
    /// The polytope's vertices (the MPCs).
    pub vertices: Vec<ErrorModel>,
    /// Theorem 5.1's weights and bounds.
    pub theorem: TheoremParams,
    /// When the MPC re-solves.
    pub resolve: ResolvePolicy,
    /// The offline policy's nested sets, when already computed (a cache's); `None` computes
    /// them in [`Controller::new`].
    pub offline_sets: Option<OfflineSets>,
    /// The sliding-mode gains.
    pub smc: SmcGains,
    /// Where `v2`'s divisor is kept (`control.certify_gain`), if anywhere.
    pub k_feedback_range: Option<(f64, f64)>,
    /// The actuator's limit `|v| <= v_limit`.
    pub v_limit: f64,
}

/// One robot's controller: feed-forward + feedback, with the memory learning needs.
#[derive(Debug, Clone)]
pub struct Controller {
    parts: (FeedforwardKind, FeedbackKind),
    ts_s: f64,
    eta: [f64; 2],
    feedforward: Feedforward,
    feedback: Feedback,
    /// Where `v2`'s divisor is kept (`control.certify_gain`), if anywhere.
    k_feedback_range: Option<(f64, f64)>,
    /// The actuator's limit `|v| <= v_limit`: the robot knows its own actuator.
    v_limit: f64,
    /// The last state and the input the actuator applied then (the command, saturated).
    previous: Option<(State, f64)>,
}

impl Controller {
    /// The controller `p` describes; fails only if the MPC's problem cannot be built or the
    /// LQR's Riccati iteration does not converge.
    pub fn new(p: ControllerParams) -> Result<Self, MpcError> {
        let ControllerParams {
            feedforward,
            feedback,
            ts_s,
            nominal,
            theorem,
            ..
        } = p;
        let parts = (feedforward.kind(), feedback);
        let feedback = match feedback {
            FeedbackKind::Theorem51 | FeedbackKind::StandardMpc => Feedback::Mpc(Box::new(
                RobustMpc::with_offline_sets(p.vertices, theorem, p.resolve, p.offline_sets)?,
            )),
            FeedbackKind::Lqr => Feedback::Lqr {
                gain: dlqr(&nominal.alpha, &nominal.gamma, &theorem.y_d, theorem.y_v).ok_or_else(
                    || MpcError::Param("the LQR Riccati iteration did not converge".into()),
                )?,
                v_max: theorem.v_max,
            },
            FeedbackKind::SlidingMode => Feedback::SlidingMode(SlidingMode {
                surface: RowVector2::new(p.smc.slope, 1.0),
                model: nominal,
                reaching_rate: p.smc.reaching_rate,
                switching_gain: p.smc.switching_gain,
                boundary: p.smc.boundary,
                ts_s,
                v_max: theorem.v_max,
            }),
        };
        Ok(Self {
            parts,
            ts_s,
            eta: p.eta,
            feedforward,
            feedback,
            k_feedback_range: p.k_feedback_range,
            v_limit: p.v_limit,
            previous: None,
        })
    }

    /// The feed-forward and feedback this controller runs.
    pub fn parts(&self) -> (FeedforwardKind, FeedbackKind) {
        self.parts
    }

    /// The feedback law (for statistics).
    pub fn feedback(&self) -> &Feedback {
        &self.feedback
    }

    /// The feed-forward model.
    pub fn feedforward(&self) -> &Feedforward {
        &self.feedforward
    }

    /// The velocity the next measurement should show, `h_hat(a) + k_hat(a) v` at the last
    /// step's state and command (eq. 2); `None` before the first step. A measurement replaced by
    /// this prediction teaches the learning nothing: its prediction error is exactly zero.
    pub fn predict_velocity(&self) -> Option<f64> {
        let (prev, v) = self.previous?;
        Some(match &self.feedforward {
            Feedforward::Fuzzy(m) => m.predict(&prev, v),
            Feedforward::Nominal(n) | Feedforward::Off(n) => {
                let (h, k) = n.estimate(&prev, self.ts_s);
                h + k * v
            }
        })
    }

    /// One step. `state` is the measured `a_l(u)` (finite: the caller screens it);
    /// `d_history[0] = d_l(u)`, `d_history[k] = d_l(u-k)`.
    pub fn step(&mut self, state: &State, d_history: &[State]) -> Control {
        self.step_with(state, d_history, true)
    }

    /// [`Controller::step`], learning from `state` only if `learn` (not from a prediction that
    /// stands in for a measurement: the model would learn its own guess). Without learning
    /// `xi` is NaN.
    pub fn step_with(&mut self, state: &State, d_history: &[State], learn: bool) -> Control {
        // 1. Learn from the last step: the velocity measured now against the prediction made then.
        let (mut xi, mut learning_skipped) = (f64::NAN, false);
        if let Some((prev, v_prev)) = self.previous.filter(|_| learn) {
            match &mut self.feedforward {
                Feedforward::Fuzzy(m) => {
                    let out = m.learn(&prev, v_prev, state[1]);
                    (xi, learning_skipped) = (out.xi, out.skipped);
                }
                Feedforward::Nominal(n) | Feedforward::Off(n) => {
                    let (h, k) = n.estimate(&prev, self.ts_s);
                    xi = state[1] - (h + k * v_prev);
                }
            }
        }
        // 2. Feed-forward v1, eq. (3).
        let (h_hat, k_hat, fuzzy_fallback) = match &mut self.feedforward {
            Feedforward::Fuzzy(m) => m.estimate_remembering(state),
            Feedforward::Nominal(n) | Feedforward::Off(n) => {
                let (h, k) = n.estimate(state, self.ts_s);
                (h, k, false)
            }
        };
        let v1 = match self.feedforward {
            Feedforward::Off(_) => 0.0,
            _ => (-self.eta[0] * state[0] - self.eta[1] * state[1] - h_hat) / k_hat,
        };
        let k_feedback = self
            .k_feedback_range
            .map_or(k_hat, |(lo, hi)| k_hat.clamp(lo, hi));
        // 3. Feedback v2 on the consensus error.
        let d = d_history[0];
        let (v2, mpc, saturated, solve) = match &mut self.feedback {
            Feedback::Mpc(m) => {
                let o = m.step(d_history);
                (o.v2, o.status, o.saturated, o.solve)
            }
            Feedback::Lqr { gain, v_max } => {
                let raw = (*gain * d)[(0, 0)];
                let v2 = raw.clamp(-*v_max, *v_max);
                (v2, MpcStatus::NotMpc, v2 != raw, None)
            }
            Feedback::SlidingMode(smc) => {
                let v2 = smc.law(&d);
                (v2, MpcStatus::NotMpc, v2.abs() >= smc.v_max, None)
            }
        };
        let v = v1 + v2 / k_feedback;
        // Learn from what the actuator applies, not from what was asked: a saturated command
        // taught as if applied winds the model up.
        self.previous = Some((*state, v.clamp(-self.v_limit, self.v_limit)));
        Control {
            v1,
            v2,
            v,
            h_hat,
            k_hat,
            k_feedback,
            xi,
            mpc,
            saturated,
            fuzzy_fallback,
            learning_skipped,
            solve,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::scenario::Scenario;
    use crate::RobotId;

    #[test]
    fn nominal_feedforward_imposes_eta_on_the_nominal_plant() {
        // With the nominal model exact and d = 0, v1 must make a2(u+1) = -eta1 a1 - eta2 a2.
        let s = Scenario {
            control: crate::io::scenario::ControlSection {
                kind: crate::io::scenario::ControllerKind::Lqr,
                ..Default::default()
            },
            ..Scenario::paper()
        };
        let mut c = Controller::new(s.controller_params(RobotId(0))).unwrap();
        let a = State::new(0.5, -0.2);
        let out = c.step(&a, &[State::zeros()]);
        let (h, k) = s.nominal.estimate(&a, s.run.ts_s);
        let next = h + k * out.v;
        assert!((next - (-0.1 * 0.5 + 0.1 * 0.2)).abs() < 1e-12);
        assert_eq!(out.v2, 0.0);
    }

    #[test]
    fn sliding_mode_reaches_the_surface_on_the_nominal_model() {
        let s = Scenario::paper();
        let smc = SlidingMode {
            surface: RowVector2::new(2.0, 1.0),
            model: s.error_model(RobotId(0)),
            reaching_rate: 5.0,
            switching_gain: 0.5,
            boundary: 0.05,
            ts_s: 0.05,
            v_max: 1e9,
        };
        let d = State::new(0.3, -0.1);
        let v2 = smc.law(&d);
        let next = smc.model.alpha * d + smc.model.gamma * v2;
        let s0 = (smc.surface * d)[(0, 0)];
        let s1 = (smc.surface * next)[(0, 0)];
        // s0 = 0.5 > boundary: s1 = (1 - 0.25) 0.5 - 0.5 * 0.05 = 0.35.
        assert!((s1 - (0.75 * s0 - 0.025)).abs() < 1e-12, "{s1}");
    }

    #[test]
    fn learning_uses_the_applied_input_not_the_command() {
        // An actuator limit of 1: the command of the first step (about -96 for robot 1) is
        // applied as -1, and the model's next prediction must use -1.
        let mut s = Scenario::paper();
        s.plant.v_limit = 1.0;
        let mut c = Controller::new(s.controller_params(RobotId(0))).unwrap();
        let a = State::new(1.0, 0.0);
        let out = c.step(&a, &[a, a]);
        assert!(out.v < -1.0, "{}", out.v);
        let Feedforward::Fuzzy(m) = c.feedforward() else {
            panic!("the proposed controller learns")
        };
        assert_eq!(c.predict_velocity(), Some(m.predict(&a, -1.0)));
    }

    #[test]
    fn every_kind_builds_and_gives_finite_commands() {
        use crate::io::scenario::ControllerKind;
        for kind in [
            ControllerKind::Proposed,
            ControllerKind::StandardMpc,
            ControllerKind::Lqr,
            ControllerKind::SlidingMode,
        ] {
            let mut s = Scenario::paper();
            s.control.kind = kind;
            let mut c = Controller::new(s.controller_params(RobotId(3))).unwrap();
            let out = c.step(&State::new(-1.0, 0.3), &[State::new(-1.0, 0.3); 2]);
            assert!(
                out.v.is_finite() && out.v1.is_finite() && out.v2.is_finite(),
                "{kind:?}: {out:?}"
            );
            assert!(out.k_hat > 0.0);
        }
    }
}
