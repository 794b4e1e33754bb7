//! A bounded-disturbance certificate: an ellipsoid `E(Q) = {z : z' Q^-1 z <= 1}` that is robust
//! positively invariant for `d(u+1) = M d(u) + w(u)`, `M` in the convex hull of a few closed
//! loops, `w(u)` in a box `|w_pos| <= w_pos_max`, `|w_vel| <= w_vel_max`. Once `d` is in `E(Q)`
//! it stays there, so `|d1| <= sqrt(Q11)` and `|d2| <= sqrt(Q22)` for ever after: ultimate
//! boundedness, the guarantee a loop with a persistent residual can have (Theorem 5.1 assumes
//! the residual is a delayed multiple of `d`, which vanishes as `d` does; the paper assumes a
//! bounded uncertainty under eq. 32 and never uses it). ARCHITECTURE.md, "Certificates".
//!
//! Derivation, for one loop `M` and one disturbance `w`: `E(Q)` maps into itself iff
//! `(M z + w)' P (M z + w) <= 1` whenever `z' P z <= 1` (`P = Q^-1`). By the S-procedure (exact
//! for one quadratic constraint) that holds iff some `lambda >= 0` gives
//! `[[lambda P, 0], [0, 1 - lambda]] - [M w]' P [M w] >= 0`; a Schur complement and the
//! congruence `diag(Q, 1, I)` make it linear in `Q` for a fixed `lambda`:
//!
//! `[[lambda Q, 0, Q M'], [0, 1 - lambda, w'], [M Q, w, Q]] >= 0`.
//!
//! The condition is convex in `(M, w)` for a fixed `z`, so it holds over the hulls if it holds
//! at every vertex pair; the box's vertices are `(+-w_pos_max, +-w_vel_max)`, and `w`, `-w` give
//! the same condition (`E(Q)` is symmetric), so two of them suffice. One `lambda` serves every
//! vertex (more conservative than one each, and linear: a loop with a slow coordinate forces a
//! large `lambda` on the fast one too); it is found by a line search: a grid
//! of [`GRID`] values in `(0, 1)`, then golden-section refinement around the best. The
//! ellipsoid minimising `Q11` bounds `|d1|`, the one minimising `Q22` bounds `|d2|`; both are
//! invariant, and so is their intersection.

use nalgebra::{DMatrix, Matrix2, Vector2};

use crate::math::lmi::{Affine, LmiError, LmiProblem, LmiStatus, SolverSettings};

/// The box of the disturbance `w = (w_pos, w_vel)`: half-widths, both positive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disturbance {
    /// `w_pos_max` (m).
    pub pos: f64,
    /// `w_vel_max` (m/s).
    pub vel: f64,
}

impl Disturbance {
    /// Whether `w` lies in the box.
    pub fn contains(&self, w: &Vector2<f64>) -> bool {
        w[0].abs() <= self.pos && w[1].abs() <= self.vel
    }

    /// The two vertices that, with their negatives, span the box.
    fn vertices(&self) -> [Vector2<f64>; 2] {
        [
            Vector2::new(self.pos, self.vel),
            Vector2::new(self.pos, -self.vel),
        ]
    }
}

/// An invariant ellipsoid `z' Q^-1 z <= 1` and the S-procedure multiplier that proved it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipsoid {
    /// `Q` (symmetric positive definite).
    pub q: Matrix2<f64>,
    /// `lambda`.
    pub lambda: f64,
}

impl Ellipsoid {
    /// Whether `z` lies in the ellipsoid (to a relative 1e-9, the solver's reach).
    pub fn contains(&self, z: &Vector2<f64>) -> bool {
        self.q
            .try_inverse()
            .is_some_and(|p| (z.transpose() * p * z)[0] <= 1.0 + 1e-9)
    }

    /// The largest `|z1|` and `|z2|` in the ellipsoid: `sqrt(Q11)`, `sqrt(Q22)`.
    pub fn extent(&self) -> Vector2<f64> {
        Vector2::new(self.q[(0, 0)].sqrt(), self.q[(1, 1)].sqrt())
    }
}

/// The certificate of one loop: the ellipsoid with the least `|d1|` bound and the one with the
/// least `|d2|` bound.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpiCertificate {
    /// Minimises `Q11`.
    pub pos: Ellipsoid,
    /// Minimises `Q22`.
    pub vel: Ellipsoid,
}

impl RpiCertificate {
    /// The certified ultimate bounds `(|d1|, |d2|)`.
    pub fn bound(&self) -> Vector2<f64> {
        Vector2::new(self.pos.extent()[0], self.vel.extent()[1])
    }

    /// Whether `z` lies in both ellipsoids (their intersection is invariant too).
    pub fn contains(&self, z: &Vector2<f64>) -> bool {
        self.pos.contains(z) && self.vel.contains(z)
    }
}

/// Values of `lambda` in the line search's first pass, evenly spaced in `(0, 1)`.
pub const GRID: usize = 32;

/// The LMIs are solved `>= MARGIN I`, so that the point returned satisfies them exactly.
const MARGIN: f64 = 1e-9;

/// Golden-section steps after the grid (the bracket shrinks by 0.618 each).
const REFINE: usize = 24;

/// The certificate for `loops` (every closed-loop vertex) and the box `w`; `None` if no
/// ellipsoid is invariant at any `lambda` tried (a loop that does not contract, say).
pub fn certify(
    loops: &[Matrix2<f64>],
    w: &Disturbance,
    settings: &SolverSettings,
) -> Result<Option<RpiCertificate>, LmiError> {
    let pos = least_ellipsoid(loops, w, 0, settings)?;
    let vel = least_ellipsoid(loops, w, 1, settings)?;
    Ok(pos.zip(vel).map(|(pos, vel)| RpiCertificate { pos, vel }))
}

/// The invariant ellipsoid with the least `Q[axis][axis]`, by the line search on `lambda`.
pub fn least_ellipsoid(
    loops: &[Matrix2<f64>],
    w: &Disturbance,
    axis: usize,
    settings: &SolverSettings,
) -> Result<Option<Ellipsoid>, LmiError> {
    if loops.is_empty() || axis > 1 {
        return Err(LmiError::Size(format!(
            "{} loops, axis {axis}: need at least one loop and axis 0 or 1",
            loops.len()
        )));
    }
    let ok = |v: f64| v.is_finite() && v > 0.0;
    let finite = loops.iter().all(|m| m.iter().all(|v| v.is_finite()));
    if !(ok(w.pos) && ok(w.vel) && finite) {
        return Err(LmiError::NonFinite(format!(
            "disturbance box {w:?} or loops"
        )));
    }
    let value = |e: &Option<Ellipsoid>| e.map_or(f64::INFINITY, |e| e.q[(axis, axis)]);
    let grid: Vec<f64> = (1..=GRID).map(|k| k as f64 / (GRID + 1) as f64).collect();
    let mut best: Option<(usize, Ellipsoid)> = None;
    for (k, &lambda) in grid.iter().enumerate() {
        let e = at_lambda(loops, w, axis, lambda, settings)?;
        if value(&e) < best.map_or(f64::INFINITY, |b| value(&Some(b.1))) {
            best = e.map(|e| (k, e));
        }
    }
    let Some((k, mut found)) = best else {
        return Ok(None);
    };
    // Golden section on the grid points either side of the best.
    let step = 1.0 / (GRID + 1) as f64;
    let (mut lo, mut hi) = (grid[k] - step, grid[k] + step);
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut fa, mut fb) = (
        at_lambda(loops, w, axis, a, settings)?,
        at_lambda(loops, w, axis, b, settings)?,
    );
    for _ in 0..REFINE {
        if value(&fa) <= value(&fb) {
            (hi, b, fb) = (b, a, fa);
            a = hi - g * (hi - lo);
            fa = at_lambda(loops, w, axis, a, settings)?;
        } else {
            (lo, a, fa) = (a, b, fb);
            b = lo + g * (hi - lo);
            fb = at_lambda(loops, w, axis, b, settings)?;
        }
    }
    for e in [fa, fb].into_iter().flatten() {
        if e.q[(axis, axis)] < found.q[(axis, axis)] {
            found = e;
        }
    }
    Ok(Some(found))
}

/// The least `Q[axis][axis]` at a fixed `lambda`, or `None` if infeasible there.
fn at_lambda(
    loops: &[Matrix2<f64>],
    w: &Disturbance,
    axis: usize,
    lambda: f64,
    settings: &SolverSettings,
) -> Result<Option<Ellipsoid>, LmiError> {
    let dm = |m: &Matrix2<f64>| DMatrix::from_iterator(2, 2, m.iter().copied());
    let mut prob = LmiProblem::new();
    let q = prob.symmetric(2);
    prob.minimize_diagonal(q, axis, 1.0);
    let qe = q.expr();
    for m in loops {
        let mq = qe.lmul(&dm(m))?;
        for wv in w.vertices() {
            let c = |v: DMatrix<f64>| Some(Affine::constant(v));
            prob.add_lmi(
                &[
                    vec![
                        Some(qe.scale(lambda)),
                        Some(Affine::zeros(2, 1)),
                        Some(mq.transpose()),
                    ],
                    vec![
                        None,
                        c(DMatrix::from_element(1, 1, 1.0 - lambda)),
                        c(DMatrix::from_row_slice(1, 2, &[wv[0], wv[1]])),
                    ],
                    vec![None, None, Some(qe.clone())],
                ],
                MARGIN,
            )?;
        }
    }
    // Whatever the solver's status, the point is a certificate if every LMI holds at it (an
    // early stop only costs tightness); the margin keeps the answer strictly inside.
    let sol = prob.solve(settings)?;
    let m = sol.symmetric(q);
    let q = Matrix2::new(m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    let holds = sol.status != LmiStatus::Infeasible
        && sol.satisfies(0.0)
        && q.symmetric_eigenvalues().min() > 0.0;
    Ok(holds.then_some(Ellipsoid { q, lambda }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tight() -> SolverSettings {
        SolverSettings {
            tolerance: 1e-10,
            max_iter: 200,
            ..SolverSettings::tuned()
        }
    }

    /// A certified bound is never below the least invariant one, and here within 0.5% of it:
    /// the decoupled coordinate's `Q` grows without bound towards the infimum, and the solver
    /// stops at a finite one.
    fn near_above(got: f64, least: f64) -> bool {
        got >= least * (1.0 - 1e-7) && got <= least * 1.005
    }

    /// A scalar loop `z+ = a z + w`, `|w| <= w_max`, embedded as the first coordinate of a
    /// 2x2 loop whose second coordinate (`z2+ = 0.3 z2 + w2`) is decoupled: the least
    /// invariant interval is `|z| <= w_max / (1 - |a|)` (a fixed point of `|a| r + w_max = r`),
    /// reached at `lambda = |a|` (every `|a|` here is above the `0.3^2` the second coordinate
    /// needs).
    #[test]
    fn a_decoupled_scalar_loop_gets_the_analytic_interval() {
        for (a, w_max) in [(0.5, 0.1), (-0.8, 0.02), (0.2, 1.0), (0.95, 0.3)] {
            let m = Matrix2::new(a, 0.0, 0.0, 0.3);
            let w = Disturbance {
                pos: w_max,
                vel: 0.05,
            };
            let c = certify(&[m], &w, &tight()).unwrap().unwrap();
            let r = w_max / (1.0 - f64::abs(a));
            let got = c.bound()[0];
            assert!(near_above(got, r), "a {a}: {got} against {r}");
            // The second coordinate, `z2+ = 0.3 z2 + w2`, `|w2| <= 0.05`: one `lambda` serves
            // both, and the first needs `lambda >= a^2` (else `lambda Q11 >= a^2 Q11` fails), so
            // the least `Q22 = 0.05^2 / ((1 - lambda)(1 - 0.09 / lambda))` is at
            // `lambda = max(0.3, a^2)`: `0.05 / 0.7` while `a^2 <= 0.3`, more beyond.
            let l = f64::max(0.3, a * a);
            let r2 = (0.05f64.powi(2) / ((1.0 - l) * (1.0 - 0.09 / l))).sqrt();
            let got = c.bound()[1];
            assert!(near_above(got, r2), "a {a}: {got} against {r2}");
        }
    }

    /// Two scalar loops `a = 0.3` and `a = -0.6` (the hull holds every `a` between): the
    /// worst is `|a| = 0.6`, so the interval is `w / 0.4`.
    #[test]
    fn the_hull_of_loops_is_as_bad_as_its_worst_vertex() {
        let loops = [
            Matrix2::new(0.3, 0.0, 0.0, 0.1),
            Matrix2::new(-0.6, 0.0, 0.0, 0.1),
        ];
        let w = Disturbance { pos: 0.1, vel: 0.1 };
        let e = least_ellipsoid(&loops, &w, 0, &tight()).unwrap().unwrap();
        assert!(near_above(e.extent()[0], 0.25), "{}", e.extent()[0]);
    }

    #[test]
    fn a_loop_that_does_not_contract_has_no_certificate() {
        let m = Matrix2::new(1.01, 0.0, 0.0, 0.5);
        let w = Disturbance { pos: 0.1, vel: 0.1 };
        assert_eq!(certify(&[m], &w, &tight()).unwrap(), None);
        assert!(certify(&[], &w, &tight()).is_err());
        let nan = Disturbance {
            pos: f64::NAN,
            vel: 0.1,
        };
        assert!(certify(&[m], &nan, &tight()).is_err());
    }
}
