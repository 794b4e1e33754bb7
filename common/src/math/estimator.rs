//! One-step models of the velocity channel, eq. (2): `a2(u+1) ~ h_hat(a(u)) + k_hat(a(u)) v(u)`.
//! The position channel is known kinematics and is not learned.
//!
//! [`FuzzyModel`] is the paper's pair of fuzzy systems with online learning (eqs. 29-33);
//! [`NominalModel`] is what the baselines know: the linear part of eq. (94) without the cubic,
//! the delayed terms and the forcing.
//!
//! Learning law, departing from eqs. (30)-(33) where they fail (each point says how):
//! - the gradient of `I = xi^2 / 2` (eq. 29) is the exact one of eq. (26): for each consequent it
//!   is `-xi` times that consequent's normalised weight summed over all levels ([`Firing`]); the
//!   printed update drops the sum over levels (they agree for one level). For `k_hat` it carries
//!   the factor `v(u)`.
//! - the plain gradient step with one rate for `h` and `k` diverged (the `k` gradient carries `v`,
//!   of order 100). The step is normalised (NLMS) in the same direction:
//!   `dtheta_h = mu xi w / N`, `dtheta_k = mu rho xi v w / N`, `N = eps + |w|^2 (1 + rho v^2)`,
//!   so one step removes the share `mu` of the prediction error, the share `rho v^2 / (1 + rho v^2)`
//!   of it through `k`. `mu` is the learning rate (named apart from the LMI's `lambda`).
//! - `h_hat(a) = a2 + FLS_h(a)`: a residual model (the velocity map's unit slope in `a2` is hard
//!   for three sets per input). `k_hat` starts as an overestimate and is kept in
//!   `[k_min, k_max]` by projection of its consequents, so it never reaches zero (eq. 3 inverts it).

use serde::{Deserialize, Serialize};

use crate::math::fuzzy::{firing_norm_sq, Firing, FuzzyShape, FuzzySystem};
use crate::State;

/// Learning-law parameters of [`FuzzyModel`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LearningParams {
    /// Normalised learning rate `mu` in (0, 2).
    pub rate: f64,
    /// Relative step weight `rho` of the `k` consequents (units 1/v^2).
    pub k_weight: f64,
    /// Lower projection bound of `k_hat` (keeps eq. 3 invertible).
    pub k_min: f64,
    /// Upper projection bound of `k_hat`.
    pub k_max: f64,
    /// Bound on `|FLS_h|` consequents.
    pub h_bound: f64,
    /// Regulariser `eps` of the normalisation.
    pub eps: f64,
}

/// The paper's pair of fuzzy systems for the velocity channel, with online learning.
#[derive(Debug, Clone)]
pub struct FuzzyModel {
    h: FuzzySystem,
    k: FuzzySystem,
    input_scale: [f64; 2],
    params: LearningParams,
    /// The last firing [`FuzzyModel::estimate_remembering`] computed, and its input: the next
    /// step's learning is from that same state, so it need not evaluate the memberships again.
    remembered: Option<(State, Firing)>,
}

/// Result of one learning update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearnOutcome {
    /// Prior prediction error `xi = a2(u) - a2_hat(u)` (eq. 29).
    pub xi: f64,
    /// True if the update was skipped (non-finite data).
    pub skipped: bool,
}

impl FuzzyModel {
    /// A model whose `FLS_h` starts at zero (`h_hat = a2`) and `k_hat` at `k_init`.
    pub fn new(
        shape: FuzzyShape,
        input_scale: [f64; 2],
        k_init: f64,
        spread: f64,
        params: LearningParams,
    ) -> Self {
        assert_eq!(
            shape.inputs, 2,
            "the velocity model takes the 2-state as input"
        );
        let h = FuzzySystem::constant(shape.clone(), 0.0, spread);
        let k = FuzzySystem::constant(shape, k_init.clamp(params.k_min, params.k_max), 0.0);
        Self {
            h,
            k,
            input_scale,
            params,
            remembered: None,
        }
    }

    /// Normalised fuzzy input `z = a / scale` (clamping happens in the fuzzy system).
    pub fn normalise(&self, a: &State) -> [f64; 2] {
        [a[0] / self.input_scale[0], a[1] / self.input_scale[1]]
    }

    fn firing(&self, a: &State) -> Firing {
        // h and k share shape and input, so one firing serves both.
        self.h.firing(&self.normalise(a))
    }

    /// `h_hat(a) = a2 + FLS_h(a)` and `k_hat(a)`, with the firing used (for diagnostics).
    pub fn estimate(&self, a: &State) -> (f64, f64, bool) {
        let f = self.firing(a);
        (
            a[1] + self.h.output_from(&f),
            self.k.output_from(&f),
            f.fallback,
        )
    }

    /// [`FuzzyModel::estimate`], keeping the firing for the [`FuzzyModel::learn`] that follows
    /// from the same state (the same numbers: the memberships do not learn).
    pub fn estimate_remembering(&mut self, a: &State) -> (f64, f64, bool) {
        let f = self.firing(a);
        let out = (
            a[1] + self.h.output_from(&f),
            self.k.output_from(&f),
            f.fallback,
        );
        self.remembered = Some((*a, f));
        out
    }

    /// One-step prediction `a2_hat(u+1) = h_hat(a) + k_hat(a) v`, eq. (2).
    pub fn predict(&self, a: &State, v: f64) -> f64 {
        let (h, k, _) = self.estimate(a);
        h + k * v
    }

    /// The `h` fuzzy system (residual part).
    pub fn h_system(&self) -> &FuzzySystem {
        &self.h
    }

    /// The `k` fuzzy system.
    pub fn k_system(&self) -> &FuzzySystem {
        &self.k
    }

    /// One learning step from the previous state `a_prev`, the input `v_prev` applied then, and
    /// the velocity measured now.
    pub fn learn(&mut self, a_prev: &State, v_prev: f64, a2_now: f64) -> LearnOutcome {
        let p = self.params;
        let same = |s: &State| {
            s.iter()
                .zip(a_prev.iter())
                .all(|(x, y)| x.to_bits() == y.to_bits())
        };
        let f = match self.remembered.take() {
            Some((s, f)) if same(&s) => f,
            _ => self.firing(a_prev),
        };
        let pred = a_prev[1] + self.h.output_from(&f) + self.k.output_from(&f) * v_prev;
        let xi = a2_now - pred;
        if !(xi.is_finite() && v_prev.is_finite()) {
            return LearnOutcome { xi, skipped: true };
        }
        let norm = p.eps + firing_norm_sq(&f) * (1.0 + p.k_weight * v_prev * v_prev);
        let step_h = p.rate * xi / norm;
        let step_k = p.rate * p.k_weight * xi * v_prev / norm;
        self.h.apply_step(&f, step_h, -p.h_bound, p.h_bound);
        self.k.apply_step(&f, step_k, p.k_min, p.k_max);
        LearnOutcome { xi, skipped: false }
    }
}

/// What the baselines know: `a2(u+1) ~ a2 + Ts (-stiffness a1 - damping a2) + Ts input_gain v`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NominalModel {
    /// Linear stiffness (eq. 94: 1).
    pub stiffness: f64,
    /// Damping (eq. 94: 0.1).
    pub damping: f64,
    /// Input gain (continuous time; 1).
    pub input_gain: f64,
    /// What the designer knows of the true input gain: within this relative tolerance of
    /// `input_gain` (0.2, the polytope's +-20%). Used by `control.certify_gain`.
    pub input_gain_tolerance: f64,
}

impl Default for NominalModel {
    fn default() -> Self {
        Self {
            stiffness: 1.0,
            damping: 0.1,
            input_gain: 1.0,
            input_gain_tolerance: 0.2,
        }
    }
}

impl NominalModel {
    /// `(h_nom(a), k_nom)` for sample period `ts_s`.
    pub fn estimate(&self, a: &State, ts_s: f64) -> (f64, f64) {
        (
            a[1] + ts_s * (-self.stiffness * a[0] - self.damping * a[1]),
            ts_s * self.input_gain,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::fuzzy::{FuzzyKind, Level};

    fn model(kind: FuzzyKind) -> FuzzyModel {
        let levels = [
            Level {
                r_lower: 0.2,
                r_upper: 0.7,
            },
            Level {
                r_lower: 0.3,
                r_upper: 0.8,
            },
            Level {
                r_lower: 0.4,
                r_upper: 0.9,
            },
        ];
        let shape = FuzzyShape::for_kind(kind, 2, vec![-1.0, 0.0, 1.0], 1.0, 1.0, &levels);
        // k_weight ~ 1 / v_rms^2 gives k about half of each correction (here |v| ~ 3).
        let params = LearningParams {
            rate: 0.5,
            k_weight: 0.1,
            k_min: 0.005,
            k_max: 0.5,
            h_bound: 50.0,
            eps: 1e-9,
        };
        FuzzyModel::new(shape, [2.0, 2.0], 0.1, 0.0, params)
    }

    /// A smooth known map: a2+ = a2 + 0.05 (-a1 - 0.2 a1^3 - 0.1 a2) + 0.05 (1 + 0.1 a1^2) v.
    fn true_next(a: &State, v: f64) -> f64 {
        a[1] + 0.05 * (-a[0] - 0.2 * a[0].powi(3) - 0.1 * a[1])
            + 0.05 * (1.0 + 0.1 * a[0] * a[0]) * v
    }

    /// Deterministic pseudo-random stream in [-1, 1) (a fixed LCG: the test needs no rand crate).
    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    #[test]
    fn learning_lowers_one_step_prediction_error() {
        for kind in [FuzzyKind::T1, FuzzyKind::T2, FuzzyKind::T3] {
            let untrained = model(kind);
            let mut m = untrained.clone();
            let mut seed = 7u64;
            for _ in 0..4000 {
                let a = State::new(2.0 * lcg(&mut seed), 2.0 * lcg(&mut seed));
                let v = 5.0 * lcg(&mut seed);
                m.learn(&a, v, true_next(&a, v));
            }
            // Held-out points, no learning: RMS one-step prediction error before and after.
            let test: Vec<(State, f64)> = (0..500)
                .map(|_| {
                    (
                        State::new(2.0 * lcg(&mut seed), 2.0 * lcg(&mut seed)),
                        5.0 * lcg(&mut seed),
                    )
                })
                .collect();
            let rms = |m: &FuzzyModel| {
                let se: f64 = test
                    .iter()
                    .map(|(a, v)| (m.predict(a, *v) - true_next(a, *v)).powi(2))
                    .sum();
                (se / test.len() as f64).sqrt()
            };
            let (before, after) = (rms(&untrained), rms(&m));
            assert!(
                after < 0.25 * before,
                "{kind:?}: before {before}, after {after}"
            );
        }
    }

    #[test]
    fn k_hat_stays_within_projection_bounds() {
        let mut m = model(FuzzyKind::T3);
        let mut seed = 3u64;
        for _ in 0..2000 {
            let a = State::new(3.0 * lcg(&mut seed), 3.0 * lcg(&mut seed));
            // Adversarial targets: huge errors of both signs with large inputs.
            let v = 200.0 * lcg(&mut seed);
            m.learn(&a, v, 1e6 * lcg(&mut seed));
            let (_, k, _) = m.estimate(&a);
            assert!((0.005 - 1e-12..=0.5 + 1e-12).contains(&k), "k_hat = {k}");
        }
        for c in m.k_system().consequents() {
            assert!(c.lower >= 0.005 && c.upper <= 0.5 && c.lower <= c.upper);
        }
    }

    #[test]
    fn non_finite_data_skips_learning() {
        let mut m = model(FuzzyKind::T3);
        let before = m.clone();
        let out = m.learn(&State::new(0.1, 0.2), f64::NAN, 1.0);
        assert!(out.skipped);
        assert_eq!(m.h_system(), before.h_system());
        assert!(m.learn(&State::new(0.1, 0.2), 1.0, f64::INFINITY).skipped);
    }

    #[test]
    fn nominal_model_by_hand() {
        // a = (1, 2), Ts = 0.1: h = 2 + 0.1 (-1 - 0.2) = 1.88; k = 0.1.
        let (h, k) = NominalModel::default().estimate(&State::new(1.0, 2.0), 0.1);
        assert!((h - 1.88).abs() < 1e-12 && (k - 0.1).abs() < 1e-12);
    }
}
