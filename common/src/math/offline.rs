//! Off-line robust MPC for Theorem 5.1: nested invariant sets with their gains, computed once
//! per robot before the run; online a step only finds the innermost set that holds the history
//! and applies its gain.
//!
//! Wan and Kothare's off-line robust MPC (Automatica 39, 2003) builds a sequence of nested
//! invariant ellipsoids, each the solution of the online problem at a state of decreasing size
//! with the previous ellipsoid as an extra constraint. Here the set is the Lyapunov-Krasovskii
//! sublevel set of eq. (88), `Omega_i = {d(u), .., d(u-e) : d(u)' A_i^-1 d(u) + sum_k d(u-k)'
//! B_i^-1 d(u-k) <= 1}`, and set `i` is Theorem 5.1 ((58), (59) at every vertex) with
//! - (60) at four constant histories of size `t_i` (the directions of [`DIRECTIONS`]), so the set
//!   holds histories of that size in every direction, not only one;
//! - `A_i <= A_{i-1}` and `B_i <= B_{i-1}` ([`solve_theorem_within`]), so
//!   `Omega_i` lies inside `Omega_{i-1}`.
//!
//! The certificate is kept: inside `Omega_i`, `F_i` satisfies (58) and (59) at every vertex, so
//! the functional decreases and the history stays in `Omega_i` (as long as the polytope holds
//! the true loop, which `eval::certificate` measures). The sizes shrink by `ratio` until the
//! input bound (58) is no longer active: below that size the optimum is the same set scaled
//! down (the LMIs are homogeneous but for (58), which only loosens), so the innermost set holds
//! every smaller history with the same gain. Outside the outermost set no gain is certified:
//! the MPC applies its fallback gain, saturated, and counts the step. Where Theorem 5.1 is
//! infeasible at every size tried there are no sets, and every step is outside.

use serde::{Deserialize, Serialize};

use nalgebra::{Matrix2, Matrix2x4, Matrix4, RowVector2};

use crate::math::theorem::{
    fallback_gain, solve_theorem_within, ErrorModel, Invariance, MpcError, TheoremParams,
    TheoremSolution, INPUT_ACTIVE,
};
use crate::State;

/// How the nested sets are built.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OfflineDesign {
    /// Most sets built.
    pub levels: u32,
    /// Each set is built at this fraction of the previous one's size (`0 < ratio < 1`).
    pub ratio: f64,
    /// Size `|d|` at which the outermost set is first tried (shrunk by `ratio` until feasible).
    pub outer: f64,
    /// The history length `e`: the sets hold `d(u), .., d(u-e)`.
    pub history: usize,
}

/// Directions of the representative histories each set must hold.
pub const DIRECTIONS: [[f64; 2]; 4] = [
    [1.0, 0.0],
    [0.0, 1.0],
    [
        std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    ],
    [
        std::f64::consts::FRAC_1_SQRT_2,
        -std::f64::consts::FRAC_1_SQRT_2,
    ],
];

/// Failed tries (infeasible outer sizes) allowed before the design gives up.
const MAX_SHRINKS: u32 = 60;

/// One set: the size of the histories it was built for and Theorem 5.1's solution there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OfflineSet {
    /// `t_i`: the size `|d|` of its representative histories.
    pub size: f64,
    /// `A_i`, `B_i`, `F_i`, `lambda_i`.
    pub solution: TheoremSolution,
}

/// Numbers in an [`OfflineSet`]'s flat form.
pub const SET_LEN: usize = 25;

impl OfflineSet {
    /// Every number, in a fixed order (for a cache that must give back the same bits).
    pub fn to_array(&self) -> [f64; SET_LEN] {
        let s = &self.solution;
        let values = std::iter::once(self.size)
            .chain(s.a.iter().copied())
            .chain(s.b.iter().copied())
            .chain(s.c.iter().copied())
            .chain([s.lambda])
            .chain(s.gain.iter().copied())
            .chain([s.min_eigenvalue, s.input_use, s.scale])
            .chain(s.a_inv_scaled.iter().copied())
            .chain(s.b_inv_scaled.iter().copied());
        let mut out = [0.0; SET_LEN];
        for (o, v) in out.iter_mut().zip(values) {
            *o = v;
        }
        out
    }

    /// The set from [`OfflineSet::to_array`]'s numbers.
    pub fn from_array(v: &[f64; SET_LEN]) -> Self {
        use nalgebra::{Matrix2, RowVector2};
        let m2 = |i: usize| Matrix2::from_column_slice(&v[i..i + 4]);
        let r2 = |i: usize| RowVector2::new(v[i], v[i + 1]);
        Self {
            size: v[0],
            solution: TheoremSolution {
                a: m2(1),
                b: m2(5),
                c: r2(9),
                lambda: v[11],
                gain: r2(12),
                min_eigenvalue: v[14],
                input_use: v[15],
                scale: v[16],
                a_inv_scaled: m2(17),
                b_inv_scaled: m2(21),
            },
        }
    }
}

/// The nested sets of one robot, outermost first, and the gain for outside them.
#[derive(Debug, Clone, PartialEq)]
pub struct OfflineSets {
    /// `Omega_1 > Omega_2 > ...`.
    pub sets: Vec<OfflineSet>,
    /// The MPC's fallback gain ([`fallback_gain`]), computed with the sets so that a cached
    /// design needs no solve at all.
    pub fallback: RowVector2<f64>,
}

/// The decrease condition behind (59) for a solution, on its numbers rather than through the
/// LMI code: `diag(P - Q - Yd - F'YvF, Q) - [Acl Ae]' P [Acl Ae] >= 0`, with `P = lambda A^-1`,
/// `Q = lambda B^-1` (from the inverses the membership test uses; scale-free) and
/// `Acl = alpha + gamma F`. Returns its smallest eigenvalue relative to `|P|` (NaN if broken).
pub fn decrease_margin(x: &TheoremSolution, v: &ErrorModel, p: &TheoremParams) -> f64 {
    let lambda = x.lambda / (x.scale * x.scale);
    let pm = x.a_inv_scaled * lambda;
    let qm = x.b_inv_scaled * lambda;
    let f = x.gain;
    let acl = v.alpha + v.gamma * f;
    let top = pm - qm - p.y_d - f.transpose() * f * p.y_v;
    let mut m = Matrix4::zeros();
    m.fixed_view_mut::<2, 2>(0, 0).copy_from(&top);
    m.fixed_view_mut::<2, 2>(2, 2).copy_from(&qm);
    let mut g = Matrix2x4::zeros();
    g.fixed_view_mut::<2, 2>(0, 0).copy_from(&acl);
    g.fixed_view_mut::<2, 2>(0, 2).copy_from(&v.alpha_e);
    let m = m - g.transpose() * pm * g;
    let m = (m + m.transpose()) * 0.5;
    m.symmetric_eigenvalues().min() / pm.norm()
}

/// `sqrt(F A F') / vmax` in the units of `d` (`A = sigma^2 (A^-1 scaled)^-1`): the largest
/// `|v2| / vmax` over the set; `None` if the inverse is singular.
fn input_use(x: &TheoremSolution, v_max: f64) -> Option<f64> {
    let a = x.a_inv_scaled.try_inverse()? * (x.scale * x.scale);
    Some((x.gain * a * x.gain.transpose())[(0, 0)].max(0.0).sqrt() / v_max)
}

/// The constant histories of size `t` in every direction of [`DIRECTIONS`], `e + 1` long.
fn representative_histories(t: f64, e: usize) -> Vec<Vec<State>> {
    DIRECTIONS
        .iter()
        .map(|d| vec![State::new(t * d[0], t * d[1]); e + 1])
        .collect()
}

impl OfflineSets {
    /// Builds the sets for one robot's polytope (see the module doc).
    pub fn compute(
        vertices: &[ErrorModel],
        p: &TheoremParams,
        design: &OfflineDesign,
    ) -> Result<Self, MpcError> {
        let ok = design.levels >= 1
            && design.ratio > 0.0
            && design.ratio < 1.0
            && design.outer.is_finite()
            && design.outer > 0.0;
        if !ok {
            return Err(MpcError::Param(format!(
                "invalid offline design {design:?}"
            )));
        }
        let mut sets: Vec<OfflineSet> = Vec::new();
        let mut t = design.outer;
        let mut shrinks = 0;
        while sets.len() < design.levels as usize && shrinks <= MAX_SHRINKS {
            let hs = representative_histories(t, design.history);
            let outer = sets.last().map(|s| &s.solution);
            let solved = solve_theorem_within(vertices, p, Invariance::Histories(&hs), outer)?
                .and_then(|o| o.solution);
            match solved {
                Some(solution) => {
                    sets.push(OfflineSet { size: t, solution });
                    // Below this size the optimum is this set scaled down: nothing to add.
                    if solution.input_use < INPUT_ACTIVE {
                        break;
                    }
                }
                // A scaled copy of the last set is feasible, so only numerics fail here.
                None if !sets.is_empty() => break,
                None => shrinks += 1,
            }
            t *= design.ratio;
        }
        // No set at all (Theorem 5.1 infeasible at every size tried) is a design too: every
        // step is outside, as every online solve would fail.
        Ok(Self {
            sets,
            fallback: fallback_gain(vertices, p)?,
        })
    }

    /// Checks the sets on their numbers, as the controller uses them (the gain, and the
    /// inverses that define membership): every number finite, the decrease condition of (59)
    /// at every vertex ([`decrease_margin`] >= -1e-7), the input bound (58) on the set, each
    /// set inside the one before, and the fallback gain the very one [`fallback_gain`] gives.
    /// A cache's sets are used only if this holds.
    pub fn verify(&self, vertices: &[ErrorModel], p: &TheoremParams) -> bool {
        let finite = |set: &OfflineSet| set.to_array().iter().all(|v| v.is_finite());
        let nested = |i: usize| {
            let (outer, inner) = (&self.sets[i - 1].solution, &self.sets[i].solution);
            let unscaled = |m: &Matrix2<f64>, s: f64| m / (s * s);
            let gap = |a: Matrix2<f64>| a.symmetric_eigenvalues().min() >= -1e-7 * a.norm();
            gap(unscaled(&inner.a_inv_scaled, inner.scale)
                - unscaled(&outer.a_inv_scaled, outer.scale))
                && gap(unscaled(&inner.b_inv_scaled, inner.scale)
                    - unscaled(&outer.b_inv_scaled, outer.scale))
        };
        // The fallback gain is the MPC's own, computed again (one solve): a cache cannot hand
        // the controller another.
        let own_fallback = fallback_gain(vertices, p).is_ok_and(|f| {
            f.iter()
                .zip(self.fallback.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits())
        });
        own_fallback
            && self.sets.iter().all(|set| {
                let x = &set.solution;
                finite(set)
                    && x.scale > 0.0
                    && input_use(x, p.v_max).is_some_and(|u| u <= 1.0 + 1e-6)
                    && vertices.iter().all(|v| decrease_margin(x, v, p) >= -1e-7)
            })
            && (1..self.sets.len()).all(nested)
    }

    /// The innermost set that holds `history` (`[d(u), d(u-1), ...]`), or `None` outside the
    /// outermost. The sets are nested, so the Lyapunov-Krasovskii value grows from the outer
    /// sets to the inner ones and a bisection finds the last one at most 1.
    pub fn locate(&self, history: &[State]) -> Option<usize> {
        let inside = |i: usize| self.sets[i].solution.lk_value(history) <= 1.0;
        if self.sets.is_empty() || !inside(0) {
            return None;
        }
        // Invariant: inside(lo); every index >= hi is outside (or past the end).
        let (mut lo, mut hi) = (0, self.sets.len());
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if inside(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(lo)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::scenario::Scenario;
    use crate::RobotId;

    fn paper_sets(l: u16) -> (Scenario, OfflineSets) {
        let s = Scenario::paper();
        let design = OfflineDesign {
            levels: 30,
            ratio: 0.7,
            outer: 2.0,
            history: s.mpc_history(),
        };
        let sets =
            OfflineSets::compute(&s.vertices(RobotId(l)), &s.theorem_params(), &design).unwrap();
        (s, sets)
    }

    #[test]
    fn every_set_satisfies_its_lmis_holds_its_histories_and_lies_inside_the_last() {
        for l in 0..4 {
            let (s, sets) = paper_sets(l);
            let p = s.theorem_params();
            assert!(!sets.sets.is_empty());
            for (i, set) in sets.sets.iter().enumerate() {
                let x = &set.solution;
                assert!(
                    x.min_eigenvalue >= -1e-7,
                    "robot {l} set {i}: {}",
                    x.min_eigenvalue
                );
                for v in &s.vertices(RobotId(l)) {
                    let m = decrease_margin(x, v, &p);
                    assert!(m >= -1e-7, "robot {l} set {i}: (59) margin {m}");
                }
                // (58): |F d| <= vmax on the ellipsoid d'A^-1 d <= 1.
                assert!(
                    x.input_use <= 1.0 + 1e-6,
                    "robot {l} set {i}: {}",
                    x.input_use
                );
                for h in representative_histories(set.size, s.mpc_history()) {
                    assert!(x.lk_value(&h) <= 1.0 + 1e-6, "robot {l} set {i}");
                }
                if i > 0 {
                    let outer = &sets.sets[i - 1].solution;
                    let gap = |m: nalgebra::Matrix2<f64>| m.symmetric_eigenvalues().min();
                    assert!(
                        gap(outer.a - x.a) >= -1e-7 * outer.a.norm(),
                        "robot {l} set {i}"
                    );
                    assert!(
                        gap(outer.b - x.b) >= -1e-7 * outer.b.norm(),
                        "robot {l} set {i}"
                    );
                    assert!(set.size < sets.sets[i - 1].size);
                }
            }
            assert!(sets.verify(&s.vertices(RobotId(l)), &p), "robot {l}");
            let fallback =
                crate::math::theorem::fallback_gain(&s.vertices(RobotId(l)), &p).unwrap();
            assert_eq!(
                sets.fallback, fallback,
                "robot {l}: the MPC's own fallback gain"
            );
            // The innermost set is where the input bound stops binding (or the level cap).
            let last = sets.sets.last().unwrap().solution;
            assert!(last.input_use < INPUT_ACTIVE || sets.sets.len() == 30);
        }
    }

    #[test]
    fn along_a_run_on_the_polytope_the_history_stays_in_its_set_and_moves_inwards() {
        for l in 0..4 {
            let (s, sets) = paper_sets(l);
            let e = s.mpc_history();
            let v_max = s.theorem_params().v_max;
            let outer = sets.sets[0].size;
            for (k, model) in s.vertices(RobotId(l)).iter().enumerate() {
                for dir in DIRECTIONS {
                    // A representative history of the outermost set: inside by construction.
                    let mut hist = vec![State::new(outer * dir[0], outer * dir[1]); e + 1];
                    let mut at = 0;
                    for u in 0..400 {
                        let i = sets.locate(&hist).unwrap_or_else(|| {
                            panic!("robot {l} vertex {k} {dir:?}: left every set at step {u}")
                        });
                        assert!(i >= at, "robot {l}: moved out from set {at} to {i}");
                        at = i;
                        let x = &sets.sets[i].solution;
                        let v2 = (x.gain * hist[0])[(0, 0)];
                        assert!(v2.abs() <= v_max * (1.0 + 1e-6), "robot {l}: |v2| = {v2}");
                        let next =
                            model.alpha * hist[0] + model.alpha_e * hist[e] + model.gamma * v2;
                        hist.rotate_right(1);
                        hist[0] = next;
                        assert!(x.lk_value(&hist) <= 1.0 + 1e-9, "robot {l}: left set {i}");
                    }
                    assert!(
                        hist[0].norm() < 1e-6 * outer,
                        "robot {l}: |d| = {}",
                        hist[0].norm()
                    );
                }
            }
        }
    }

    #[test]
    fn verification_refuses_a_tampered_gain_set_or_order() {
        let (s, sets) = paper_sets(1);
        let (vs, p) = (s.vertices(RobotId(1)), s.theorem_params());
        assert!(sets.verify(&vs, &p));
        let mut bad = sets.clone();
        bad.sets[0].solution.gain *= 1.5;
        assert!(!bad.verify(&vs, &p), "a gain the set does not certify");
        let mut bad = sets.clone();
        bad.sets[0].solution.a_inv_scaled *= 0.1;
        assert!(!bad.verify(&vs, &p), "a set larger than its certificate");
        let mut bad = sets.clone();
        bad.sets[0].solution.lambda = f64::NAN;
        assert!(!bad.verify(&vs, &p));
        if sets.sets.len() > 1 {
            let mut bad = sets.clone();
            bad.sets.reverse();
            assert!(!bad.verify(&vs, &p), "sets out of order");
        }
    }

    #[test]
    fn the_flat_form_gives_back_the_same_bits() {
        let (_, sets) = paper_sets(2);
        for set in &sets.sets {
            let back = OfflineSet::from_array(&set.to_array());
            assert_eq!(back, *set);
        }
    }

    #[test]
    fn a_history_outside_every_set_is_located_nowhere() {
        let (s, sets) = paper_sets(0);
        let far = vec![State::new(100.0, 0.0); s.mpc_history() + 1];
        assert_eq!(sets.locate(&far), None);
        let tiny = vec![State::new(1e-9, -1e-9); s.mpc_history() + 1];
        assert_eq!(sets.locate(&tiny), Some(sets.sets.len() - 1));
    }

    #[test]
    fn a_robot_that_theorem_5_1_cannot_hold_gets_no_set_and_every_step_is_outside() {
        // No feed-forward: robot 4's open loop with x_e = 0.6 is beyond (59) at every size.
        let s = Scenario::paper_with(&["control.feedforward=none".into()]).unwrap();
        let design = OfflineDesign {
            levels: 30,
            ratio: 0.7,
            outer: 2.0,
            history: s.mpc_history(),
        };
        let vs = s.vertices(RobotId(3));
        let sets = OfflineSets::compute(&vs, &s.theorem_params(), &design).unwrap();
        assert!(sets.sets.is_empty());
        assert_eq!(sets.locate(&[State::new(1e-6, 0.0); 2]), None);
        // The online problem agrees: infeasible at a small history too.
        let h = vec![State::new(0.01, 0.0); s.mpc_history() + 1];
        let online =
            crate::math::theorem::solve_theorem(&vs, &s.theorem_params(), Invariance::History(&h))
                .unwrap()
                .unwrap();
        assert!(online.solution.is_none());
    }

    #[test]
    fn bad_designs_are_refused() {
        let s = Scenario::paper();
        let good = OfflineDesign {
            levels: 5,
            ratio: 0.7,
            outer: 1.0,
            history: 1,
        };
        for bad in [
            OfflineDesign { levels: 0, ..good },
            OfflineDesign { ratio: 1.0, ..good },
            OfflineDesign {
                outer: f64::NAN,
                ..good
            },
            OfflineDesign {
                outer: -1.0,
                ..good
            },
        ] {
            let r = OfflineSets::compute(&s.vertices(RobotId(0)), &s.theorem_params(), &bad);
            assert!(matches!(r, Err(MpcError::Param(_))), "{bad:?}");
        }
    }
}
