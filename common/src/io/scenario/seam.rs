//! The seam between the file and the code: every parameter struct of the math and the runners,
//! derived from the sections in one place.

use nalgebra::Matrix2;

use super::{ResolveMode, Scenario, SecuritySection, Topology};
use crate::math::control::{ControllerParams, FeedbackKind, Feedforward, FeedforwardKind};
use crate::math::estimator::{FuzzyModel, LearningParams};
use crate::math::fuzzy::{FuzzyShape, Level};
use crate::math::graph::{Graph, GraphError};
use crate::math::lmi::SolverSettings;
use crate::math::mpc::ResolvePolicy;
use crate::math::offline::{OfflineDesign, OfflineSets};
use crate::math::theorem::{ErrorModel, TheoremParams};
use crate::sim::robot::{PlantParams, RobotParams};
use crate::sim::runner::RunParams;
use crate::RobotId;

impl Scenario {
    /// The communication graph (validated by `Scenario::validate`).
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
