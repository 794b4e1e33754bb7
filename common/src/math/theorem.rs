//! Theorem 5.1 (eqs. 57-60) as a problem and its solve, per robot: the polytope of error models,
//! the LMIs with the corrections below, the fallback gain, and the offline feasibility check of
//! Remark 5.3. The running MPC that solves it step by step is `math::mpc`.
//!
//! Model (eq. 40, one robot): `d(u+1) = alpha d(u) + alpha_e d(u-e) + gamma v2(u)`, with
//! `(alpha, alpha_e, gamma)` ranging over the vertices of a polytope. Every step the MPC solves
//! `min lambda` over `A = A^T > 0`, `B = B^T > 0`, `C`, subject to (58), (59) at every vertex and
//! (60) built from `d(u), ..., d(u-e)`, then applies `v2 = F d(u)`, `F = C A^-1`.
//!
//! Corrections to the printed theorem, each derived here:
//! - (59): from the Lyapunov-Krasovskii functional (61), `Delta rho <= -(d' Yd d + v' Yv v)` is
//!   `diag(P - Q - Yd - F'YvF, Q) - [Acl Ae]' P [Acl Ae] >= 0` with `Acl = alpha + gamma F`. With
//!   `P = lambda A^-1`, `Q = lambda B^-1`, a Schur complement and the congruence `diag(A, B, I)`:
//!   `[[A - A B^-1 A - A Yd A / lambda - C'YvC / lambda, 0, (alpha A + gamma C)'],
//!     [0, B, B alpha_e'], [., ., A]] >= 0`, and three more Schur complements give the 6x6 block
//!   form of (59) with block (5,6) = `B alpha_e'`, not the printed `alpha_e'` (the paper's
//!   congruence `diag(A, I, I)` leaves `B^-1` in block (2,2) yet writes `B`).
//! - (58) is written `[[I, C / vmax], [C' / vmax, A]] >= 0` (equivalent; the printed form with
//!   `vmax^2 I` failed often).
//! - (60): `sum_k d_k' B^-1 d_k = tr(B^-1 S)` with `S = sum_k d_k d_k' = R R'`, so the `e`
//!   history blocks become the at most `n` columns of `R`: the LMI's size no longer grows with `e`.
//! - Scaling: with `sigma = max_j |d(u-j)|` the problem is solved for `d / sigma` and
//!   `vmax / sigma` (the LMIs are homogeneous: `(A, B, C, lambda)` scale by `sigma^2`), and
//!   `F = C A^-1` is unchanged. Unscaled, most solves failed once `d` was small.
//! - Strict inequalities become `>= margin I`.
//! - While `|d|` is large the problem is infeasible (roughly when `|F d| > vmax`), so a fallback
//!   gain is computed once, offline: Theorem 5.1 without (60) and with the scale fixed by `A >= I`
//!   (the invariant ellipsoid holds the unit ball of `d`, on which (58) bounds the input; beyond it
//!   the input is saturated). Without the fixed scale the problem is homogeneous and `F` is
//!   undetermined. If even that is infeasible, the LQR gain of the nominal vertex is the fallback.

use nalgebra::{DMatrix, Matrix2, RowVector2, Vector2};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::math::ipm::Workspace;
use crate::math::lmi::{
    Affine, LmiError, LmiProblem, LmiSolution, LmiStatus, MatVar, ScalarVar, SolverSettings, SymVar,
};
use crate::State;

/// Errors of Theorem 5.1 and the MPC (solver outcomes are statuses, not errors).
#[derive(Debug, Error, PartialEq)]
pub enum MpcError {
    /// The LMI problem could not be built.
    #[error(transparent)]
    Lmi(#[from] LmiError),
    /// A weighting matrix that is not positive definite, or a bad bound.
    #[error("invalid MPC parameter: {0}")]
    Param(String),
}

/// One vertex of the uncertainty polytope: `d(u+1) = alpha d(u) + alpha_e d(u-e) + gamma v2(u)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorModel {
    /// `alpha_hat^j`: the closed loop after `v1`.
    pub alpha: Matrix2<f64>,
    /// `alpha_e`: the delayed (approximation-error) term, eqs. (8), (96).
    pub alpha_e: Matrix2<f64>,
    /// `gamma`: how `v2` enters.
    pub gamma: Vector2<f64>,
}

impl ErrorModel {
    /// The nominal model the plant really has after `v1` (derived below).
    ///
    /// `v1` imposes the second row of eq. (4), `a2(u+1) = -eta1 a1 - eta2 a2 + v2` (with
    /// `v = v1 + v2 / k_hat`, so `v2` enters with unit gain). The first row is the plant's
    /// kinematics, not `alpha_l`'s `[0, 1]`: over one sample the velocity moves from `a2(u)` to
    /// `a2(u+1)` and the trapezoidal rule gives `a1(u+1) = a1 + Ts (a2(u) + a2(u+1)) / 2`. Hence
    /// `alpha = [[1 - Ts eta1 / 2, Ts (1 - eta2) / 2], [-eta1, -eta2]]`, `gamma = [Ts / 2, 1]`,
    /// and `alpha_e = x_e I` (eq. 96).
    pub fn nominal(ts_s: f64, eta: [f64; 2], x_e: f64) -> Self {
        let h = 0.5 * ts_s;
        Self {
            alpha: Matrix2::new(1.0 - h * eta[0], h * (1.0 - eta[1]), -eta[0], -eta[1]),
            alpha_e: Matrix2::identity() * x_e,
            gamma: Vector2::new(h, 1.0),
        }
    }

    /// The polytope's vertices: every combination of a `gamma` scale (input-gain mismatch, e.g.
    /// `k_hat` off by 20%) and an `alpha_e` scale.
    pub fn vertices(&self, gamma_scales: &[f64], alpha_e_scales: &[f64]) -> Vec<ErrorModel> {
        let mut out = Vec::with_capacity(gamma_scales.len() * alpha_e_scales.len());
        for &g in gamma_scales {
            for &e in alpha_e_scales {
                out.push(ErrorModel {
                    alpha: self.alpha,
                    alpha_e: self.alpha_e * e,
                    gamma: self.gamma * g,
                });
            }
        }
        out
    }
}

/// Weights, bound and numerics of Theorem 5.1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TheoremParams {
    /// State weight `Y_d` (positive definite).
    pub y_d: Matrix2<f64>,
    /// Input weight `Y_v > 0`.
    pub y_v: f64,
    /// Input bound `vmax` on `|v2|`, eq. (58).
    pub v_max: f64,
    /// Margin for the strict inequalities.
    pub margin: f64,
    /// Solver settings.
    pub settings: SolverSettings,
}

/// How the invariant set enters the problem.
#[derive(Debug, Clone, Copy)]
pub enum Invariance<'a> {
    /// LMI (60) with `d(u), d(u-1), ..., d(u-e)` (index 0 = now).
    History(&'a [State]),
    /// LMI (60) once per history: the set holds every one of them (the offline design).
    Histories(&'a [Vec<State>]),
    /// No (60); scale fixed by `A >= I` (the fallback design).
    UnitBall,
}

/// A solution of Theorem 5.1, in the units of `d` (scaling undone).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TheoremSolution {
    /// `A`.
    pub a: Matrix2<f64>,
    /// `B`.
    pub b: Matrix2<f64>,
    /// `C`.
    pub c: RowVector2<f64>,
    /// `lambda`: bound on the worst-case cost.
    pub lambda: f64,
    /// `F = C A^-1`.
    pub gain: RowVector2<f64>,
    /// Smallest eigenvalue over every LMI at the solution (solver's scaled units, margin excluded).
    pub min_eigenvalue: f64,
    /// `sqrt(F A F') / vmax`: the largest `|v2| / vmax` over the invariant ellipsoid
    /// `d' A^-1 d <= 1`. About 1 when the input bound (58) is active at the optimum.
    pub input_use: f64,
    /// The solve's scale `sigma` (1 for the fallback design).
    pub scale: f64,
    /// `A^-1` in the solver's units (`sigma^2 A^-1` in the units of `d`).
    pub a_inv_scaled: Matrix2<f64>,
    /// `B^-1` in the solver's units.
    pub b_inv_scaled: Matrix2<f64>,
}

impl TheoremSolution {
    /// The Lyapunov-Krasovskii value `d(u)' A^-1 d(u) + sum_k d(u-k)' B^-1 d(u-k)` of `history`
    /// (`[d(u), d(u-1), ...]`) under this solution: at most 1 inside its invariant set,
    /// eq. (88). Computed in the solver's units, so it stays exact when `|d|` is so small that
    /// `A = sigma^2 A_scaled` underflows.
    pub fn lk_value(&self, history: &[State]) -> f64 {
        let quad = |m: &Matrix2<f64>, d: &State| {
            let x = d / self.scale;
            (x.transpose() * m * x)[(0, 0)]
        };
        history.first().map_or(0.0, |d| quad(&self.a_inv_scaled, d))
            + history
                .iter()
                .skip(1)
                .map(|d| quad(&self.b_inv_scaled, d))
                .sum::<f64>()
    }
}

/// Outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOutcome {
    /// Mapped solver status.
    pub status: LmiStatus,
    /// The solution, when the status is usable and every LMI checks out.
    pub solution: Option<TheoremSolution>,
    /// Interior-point iterations.
    pub iterations: u32,
    /// The dense method could not certify its point and clarabel solved instead.
    pub dense_fallback: bool,
}

fn dm2(m: &Matrix2<f64>) -> DMatrix<f64> {
    DMatrix::from_iterator(2, 2, m.iter().copied())
}

fn sqrt_psd(m: &Matrix2<f64>) -> Matrix2<f64> {
    let e = m.symmetric_eigen();
    let s = Matrix2::from_diagonal(&e.eigenvalues.map(|v| v.max(0.0).sqrt()));
    e.eigenvectors * s * e.eigenvectors.transpose()
}

/// Largest input bound of the scaled problem (`vmax / sigma`).
const MAX_SCALED_BOUND: f64 = 1e100;

/// Tolerance on `lambda_min` for accepting a reduced-accuracy solution.
const ACCEPT_TOL: f64 = 1e-7;

/// Solves Theorem 5.1 once. With [`Invariance::History`] the problem is scaled by
/// `sigma = max_j |d(u-j)|`; a zero history returns `Ok(None)` (nothing to do: `v2 = 0`).
pub fn solve_theorem(
    vertices: &[ErrorModel],
    p: &TheoremParams,
    invariance: Invariance<'_>,
) -> Result<Option<SolveOutcome>, MpcError> {
    solve_theorem_within(vertices, p, invariance, None)
}

/// [`solve_theorem`] with the set inside an `outer` solution's: `A <= A_outer` and
/// `B <= B_outer` (in the units of `d`), so that `d'A^-1 d + sum d_k'B^-1 d_k <= 1` implies the
/// same under `outer` (Wan and Kothare's nesting, 2003, with the delayed part).
pub fn solve_theorem_within(
    vertices: &[ErrorModel],
    p: &TheoremParams,
    invariance: Invariance<'_>,
    outer: Option<&TheoremSolution>,
) -> Result<Option<SolveOutcome>, MpcError> {
    solve_theorem_in(&mut Workspace::default(), vertices, p, invariance, outer)
}

/// [`solve_theorem_within`] with the dense solver's work space `ws`, kept between the solves of
/// one robot (the problem's shape is the same from step to step; its data are overwritten).
pub fn solve_theorem_in(
    ws: &mut Workspace,
    vertices: &[ErrorModel],
    p: &TheoremParams,
    invariance: Invariance<'_>,
    outer: Option<&TheoremSolution>,
) -> Result<Option<SolveOutcome>, MpcError> {
    if vertices.is_empty() {
        return Err(MpcError::Param("the polytope has no vertices".into()));
    }
    let Some((scale, v_max)) = problem_scale(invariance, p.v_max)? else {
        return Ok(None);
    };
    // Without a delayed term (alpha_e = 0 at every vertex) the functional needs no delayed part
    // (Q = lambda B^-1 -> 0 is optimal): the problem is Kothare et al.'s robust MPC, with no B.
    let delayed = vertices.iter().any(|v| v.alpha_e != Matrix2::zeros());
    let mut prob = LmiProblem::new();
    let vars = TheoremVars {
        a: prob.symmetric(2),
        b: delayed.then(|| prob.symmetric(2)),
        c: prob.matrix(1, 2),
        lambda: prob.scalar(),
    };
    prob.minimize_scalar(vars.lambda, 1.0);
    add_input_bound_lmi(&mut prob, &vars, v_max, p.margin)?;
    add_decrease_lmis(&mut prob, &vars, vertices, p)?;
    let mut add_history = |h: &[State]| {
        let d0 = h[0] / scale;
        let s = h[1..].iter().fold(Matrix2::zeros(), |acc, d| {
            acc + (d / scale) * (d / scale).transpose()
        });
        add_invariance_lmi(&mut prob, vars.a, vars.b, &d0, &s, p.margin)
    };
    match invariance {
        Invariance::History(h) => add_history(h)?,
        Invariance::Histories(hs) => {
            for h in hs {
                add_history(h)?;
            }
        }
        Invariance::UnitBall => {
            let id = Affine::constant(DMatrix::identity(2, 2));
            prob.add_matrix_lmi(vars.a.expr().add(&id.scale(-1.0))?, 0.0)?;
            // B is otherwise free to grow; it only has to exist.
        }
    }
    if let Some(o) = outer {
        add_nesting_lmis(&mut prob, &vars, o, scale)?;
    }
    let sol = prob.solve_in(&p.settings, ws)?;
    let solution = if sol.usable(ACCEPT_TOL) {
        theorem_solution(&sol, &vars, scale, v_max)
    } else {
        None
    };
    Ok(Some(SolveOutcome {
        status: sol.status,
        solution,
        iterations: sol.iterations,
        dense_fallback: sol.dense_fallback,
    }))
}

/// The decision variables of Theorem 5.1: `A`, `B` (only with a delayed term), `C`, `lambda`.
#[derive(Debug, Clone, Copy)]
struct TheoremVars {
    a: SymVar,
    b: Option<SymVar>,
    c: MatVar,
    lambda: ScalarVar,
}

/// `A_outer / sigma^2 - A >= 0` and the same for `B`, in the scaled problem's units.
fn add_nesting_lmis(
    prob: &mut LmiProblem,
    vars: &TheoremVars,
    outer: &TheoremSolution,
    scale: f64,
) -> Result<(), MpcError> {
    let s2 = scale * scale;
    let inside = |prob: &mut LmiProblem, bound: &Matrix2<f64>, v: SymVar| {
        let m = Affine::constant(dm2(&(bound / s2))).add(&v.expr().scale(-1.0))?;
        prob.add_matrix_lmi(m, 0.0).map(|_| ())
    };
    inside(prob, &outer.a, vars.a)?;
    if let Some(b) = vars.b {
        inside(prob, &outer.b, b)?;
    }
    Ok(())
}

/// The problem's scale `sigma` and the input bound in its units: with [`Invariance::History`]
/// `sigma = max_j |d(u-j)|` (`None` for a zero history: nothing to do), else 1.
fn problem_scale(invariance: Invariance<'_>, v_max: f64) -> Result<Option<(f64, f64)>, MpcError> {
    // hypot: `norm` squares first and loses every |d| below ~1e-162 to underflow.
    let largest = |h: &[State]| h.iter().map(|d| d[0].hypot(d[1])).fold(0.0, f64::max);
    let (sigma, empty) = match invariance {
        Invariance::History(h) => (largest(h), h.is_empty()),
        Invariance::Histories(hs) => (
            hs.iter().map(|h| largest(h)).fold(0.0, f64::max),
            hs.is_empty() || hs.iter().any(|h| h.is_empty()),
        ),
        Invariance::UnitBall => return Ok(Some((1.0, v_max))),
    };
    if !sigma.is_finite() {
        return Err(MpcError::Param("non-finite consensus error history".into()));
    }
    if sigma == 0.0 || empty {
        return Ok(None);
    }
    // Capped: a coefficient of 1/1e171 in (58) defeats the solver once |d| is ~1e-170, and a
    // tighter bound than needed keeps every solution sound.
    Ok(Some((sigma, (v_max / sigma).min(MAX_SCALED_BOUND))))
}

/// The input bound, eq. (58): `[[I, C / vmax], [C' / vmax, A]] >= margin`.
fn add_input_bound_lmi(
    prob: &mut LmiProblem,
    vars: &TheoremVars,
    v_max: f64,
    margin: f64,
) -> Result<(), MpcError> {
    let id = Affine::constant(DMatrix::identity(1, 1));
    prob.add_lmi(
        &[
            vec![Some(id), Some(vars.c.expr().scale(1.0 / v_max))],
            vec![None, Some(vars.a.expr())],
        ],
        margin,
    )?;
    Ok(())
}

/// The decrease of the Lyapunov-Krasovskii functional, eq. (59), at every vertex, with the
/// corrected block (5,6) = `B alpha_e'` ([`decrease_blocks`]); without a delayed term the 4x4
/// form of Kothare et al.
fn add_decrease_lmis(
    prob: &mut LmiProblem,
    vars: &TheoremVars,
    vertices: &[ErrorModel],
    p: &TheoremParams,
) -> Result<(), MpcError> {
    let (ae, ce, lambda) = (vars.a.expr(), vars.c.expr(), vars.lambda);
    let yd_half = dm2(&sqrt_psd(&p.y_d));
    let yv_half = DMatrix::from_element(1, 1, p.y_v.sqrt());
    let ct_yv = ce.transpose().rmul(&yv_half)?;
    let a_yd = ae.rmul(&yd_half)?;
    for v in vertices {
        let closed = ae
            .lmul(&dm2(&v.alpha))?
            .add(&ce.lmul(&DMatrix::from_column_slice(2, 1, v.gamma.as_slice()))?)?;
        let head = [Some(ae.clone()), Some(ct_yv.clone()), Some(a_yd.clone())];
        let blocks = match vars.b {
            Some(b) => decrease_blocks(head, &ae, &b.expr(), &closed, v, lambda)?,
            None => {
                let z = |r, c| Some(Affine::zeros(r, c));
                let [h0, h1, h2] = head;
                vec![
                    vec![h0, h1, h2, Some(closed.transpose())],
                    vec![None, Some(lambda.times_identity(1)), z(1, 2), z(1, 2)],
                    vec![None, None, Some(lambda.times_identity(2)), z(2, 2)],
                    vec![None, None, None, Some(ae.clone())],
                ]
            }
        };
        prob.add_lmi(&blocks, p.margin)?;
    }
    Ok(())
}

/// The solution in the problem's original units (`A`, `B`, `C`, `lambda` scale by `sigma^2`;
/// the gain `F = C A^-1` does not); `None` if `A` or `B` cannot be inverted.
fn theorem_solution(
    sol: &LmiSolution,
    vars: &TheoremVars,
    scale: f64,
    v_max: f64,
) -> Option<TheoremSolution> {
    let m2 = |m: DMatrix<f64>| Matrix2::new(m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    let am = m2(sol.symmetric(vars.a));
    let bm = vars.b.map_or(Matrix2::zeros(), |b| m2(sol.symmetric(b)));
    let cm = sol.matrix(vars.c);
    let cm = RowVector2::new(cm[(0, 0)], cm[(0, 1)]);
    let min_eigenvalue = sol
        .min_eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let finite = |m: &Matrix2<f64>| m.iter().all(|v| v.is_finite());
    // Without B the delayed part of the functional is zero.
    let b_inv = if vars.b.is_some() {
        bm.try_inverse()
    } else {
        Some(Matrix2::zeros())
    };
    match (am.try_inverse(), b_inv) {
        (Some(inv), Some(b_inv)) if finite(&inv) && finite(&b_inv) => {
            let s2 = scale * scale;
            Some(TheoremSolution {
                a: am * s2,
                b: bm * s2,
                c: cm * s2,
                lambda: sol.scalar(vars.lambda) * s2,
                gain: cm * inv,
                min_eigenvalue,
                input_use: ((cm * inv * am * (cm * inv).transpose())[(0, 0)])
                    .max(0.0)
                    .sqrt()
                    / v_max,
                scale,
                a_inv_scaled: inv,
                b_inv_scaled: b_inv,
            })
        }
        _ => None,
    }
}

/// The block rows of (59) with the delayed term: the 6x6 form derived in the module doc.
fn decrease_blocks(
    head: [Option<Affine>; 3],
    ae: &Affine,
    be: &Affine,
    closed: &Affine,
    v: &ErrorModel,
    lambda: crate::math::lmi::ScalarVar,
) -> Result<Vec<Vec<Option<Affine>>>, LmiError> {
    let b_aet = be.rmul(&dm2(&v.alpha_e.transpose()))?;
    let z = |r, c| Some(Affine::zeros(r, c));
    let [h0, h1, h2] = head;
    Ok(vec![
        vec![
            h0,
            h1,
            h2,
            Some(ae.clone()),
            z(2, 2),
            Some(closed.transpose()),
        ],
        vec![
            None,
            Some(lambda.times_identity(1)),
            z(1, 2),
            z(1, 2),
            z(1, 2),
            z(1, 2),
        ],
        vec![
            None,
            None,
            Some(lambda.times_identity(2)),
            z(2, 2),
            z(2, 2),
            z(2, 2),
        ],
        vec![None, None, None, Some(be.clone()), z(2, 2), z(2, 2)],
        vec![None, None, None, None, Some(be.clone()), Some(b_aet)],
        vec![None, None, None, None, None, Some(ae.clone())],
    ])
}

/// (60) in the delay-free form: `[[1, d0', r_1', ..], [d0, A, 0..], [r_i, 0, B]] >= margin`,
/// with `S = R R'` from the eigen-decomposition (zero eigenvalues dropped). Without `B` (no
/// delayed term) only `[[1, d0'], [d0, A]]`.
fn add_invariance_lmi(
    prob: &mut LmiProblem,
    a: SymVar,
    b: Option<SymVar>,
    d0: &State,
    s: &Matrix2<f64>,
    margin: f64,
) -> Result<(), LmiError> {
    let eig = s.symmetric_eigen();
    let tol = 1e-14 * (1.0 + s.trace().abs());
    let cols: Vec<Vector2<f64>> = match b {
        Some(_) => (0..2)
            .filter(|&i| eig.eigenvalues[i] > tol)
            .map(|i| eig.eigenvectors.column(i) * eig.eigenvalues[i].sqrt())
            .collect(),
        None => Vec::new(),
    };
    let k = 2 + cols.len();
    let mut blocks: Vec<Vec<Option<Affine>>> = vec![vec![None; k]; k];
    let row = |v: &Vector2<f64>| Affine::constant(DMatrix::from_row_slice(1, 2, v.as_slice()));
    blocks[0][0] = Some(Affine::constant(DMatrix::from_element(1, 1, 1.0)));
    blocks[0][1] = Some(row(d0));
    blocks[1][1] = Some(a.expr());
    if let Some(b) = b {
        for (i, r) in cols.iter().enumerate() {
            blocks[0][2 + i] = Some(row(r));
            blocks[2 + i][2 + i] = Some(b.expr());
        }
    }
    prob.add_lmi(&blocks, margin).map(|_| ())
}

/// Discrete LQR gain `K` (`v = K d`) for `d(u+1) = A d + g v`, cost `sum d'Qd + r v^2`, by
/// iterating the Riccati equation. `None` if it does not converge.
pub fn dlqr(
    a: &Matrix2<f64>,
    g: &Vector2<f64>,
    q: &Matrix2<f64>,
    r: f64,
) -> Option<RowVector2<f64>> {
    let mut p = *q;
    for _ in 0..100_000 {
        let s = r + (g.transpose() * p * g)[(0, 0)];
        let k = (g.transpose() * p * a) / s;
        let next = q + a.transpose() * p * a - a.transpose() * p * g * k;
        let done = (next - p).amax() <= 1e-12 * (1.0 + p.amax());
        p = next;
        if !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        if done {
            let s = r + (g.transpose() * p * g)[(0, 0)];
            return Some(-(g.transpose() * p * a) / s);
        }
    }
    None
}

/// `input_use` at or above which the input bound (58) counts as active.
pub const INPUT_ACTIVE: f64 = 0.99;

/// The fallback gain: Theorem 5.1 without (60), `A >= I`; else LQR on the first vertex.
pub fn fallback_gain(
    vertices: &[ErrorModel],
    params: &TheoremParams,
) -> Result<RowVector2<f64>, MpcError> {
    let unit = solve_theorem(vertices, params, Invariance::UnitBall)?;
    if let Some(s) = unit.and_then(|o| o.solution) {
        return Ok(s.gain);
    }
    let v = &vertices[0];
    dlqr(&v.alpha, &v.gamma, &params.y_d, params.y_v)
        .ok_or_else(|| MpcError::Param("neither the unit-ball LMI nor the LQR gain exists".into()))
}

/// Offline check of Theorem 5.1 for one robot (Remark 5.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feasibility {
    /// Feasible at the robot's initial consensus error with the scenario's delay.
    pub feasible: bool,
    /// Clarabel's status of that solve.
    pub status: Option<LmiStatus>,
    /// `lambda` (in the units of `d`), when feasible: the infimum of the strict problem (solved
    /// without the margin, which otherwise biases it upwards).
    pub lambda: Option<f64>,
    /// `F = C A^-1`, when feasible.
    pub gain: Option<[f64; 2]>,
    /// The fallback gain (Theorem 5.1 without (60), `A >= I`).
    pub fallback_gain: [f64; 2],
    /// Spectral radius of the nominal closed loop `alpha + gamma F` (delay term excluded).
    pub closed_loop_radius: Option<f64>,
    /// Largest `e <= e_max` for which the problem is feasible with a constant history (LMI (59)
    /// is delay-independent, so `e` enters through (60) only), or `None` if infeasible at `e = 0`.
    pub max_delay: Option<usize>,
    /// The search bound `e_max`.
    pub e_max: usize,
}

/// Runs the check for initial consensus error `d0` (history held constant before the start).
pub fn check_feasibility(
    vertices: &[ErrorModel],
    params: &TheoremParams,
    d0: State,
    e: usize,
    e_max: usize,
) -> Result<Feasibility, MpcError> {
    let solve_at = |e: usize| -> Result<Option<SolveOutcome>, MpcError> {
        let hist = vec![d0; e + 1];
        solve_theorem(vertices, params, Invariance::History(&hist))
    };
    let feasible_at = |e: usize| -> Result<bool, MpcError> {
        Ok(match solve_at(e)? {
            None => true, // d0 = 0: trivially inside any invariant set
            Some(o) => o.solution.is_some(),
        })
    };
    let fallback = fallback_gain(vertices, params)?;
    let outcome = solve_at(e)?;
    let solution = outcome.and_then(|o| o.solution);
    let feasible = outcome.is_none() || solution.is_some();
    // The margin makes the LMIs strict and biases lambda upwards (about 7e-6 relative at 1e-6);
    // the value reported is the strict problem's infimum, the same problem without the margin.
    let unbiased = |lambda: f64| -> Result<f64, MpcError> {
        let p0 = TheoremParams {
            margin: 0.0,
            ..*params
        };
        let hist = vec![d0; e + 1];
        let s0 = solve_theorem(vertices, &p0, Invariance::History(&hist))?;
        Ok(s0
            .and_then(|o| o.solution)
            .map_or(lambda, |s| s.lambda.min(lambda)))
    };
    let lambda = solution.map(|s| unbiased(s.lambda)).transpose()?;
    let max_delay = if !feasible_at(0)? {
        None
    } else if feasible_at(e_max)? {
        Some(e_max)
    } else {
        // Feasibility is monotone in e: a solution for e also solves e - 1 (fewer PSD terms).
        let (mut lo, mut hi) = (0, e_max);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if feasible_at(mid)? {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(lo)
    };
    let radius = |g: RowVector2<f64>| {
        let v = &vertices[0];
        let m = v.alpha + v.gamma * g;
        m.complex_eigenvalues()
            .iter()
            .map(|z| z.re.hypot(z.im))
            .fold(0.0, f64::max)
    };
    Ok(Feasibility {
        feasible,
        status: outcome.map(|o| o.status),
        lambda,
        gain: solution.map(|s| [s.gain[0], s.gain[1]]),
        fallback_gain: [fallback[0], fallback[1]],
        closed_loop_radius: solution.map(|s| radius(s.gain)),
        max_delay,
        e_max,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::math::lmi::Backend;

    pub(crate) fn params(v_max: f64) -> TheoremParams {
        TheoremParams {
            y_d: Matrix2::identity() * 0.01,
            y_v: 0.01,
            v_max,
            margin: 1e-6,
            settings: SolverSettings::tuned(),
        }
    }

    pub(crate) fn paper_vertices(x_e: f64) -> Vec<ErrorModel> {
        ErrorModel::nominal(0.05, [0.1, 0.1], x_e).vertices(&[0.8, 1.2], &[1.0])
    }

    /// Rebuilds every LMI of Theorem 5.1 from a solution with plain nalgebra and returns the
    /// smallest eigenvalue, independently of the LMI helper.
    /// Matrices are compared in the solver's scaled units (`/ sigma^2`, the LMIs being
    /// homogeneous), where the margin is 1e-6.
    fn check_lmis(
        vs: &[ErrorModel],
        p: &TheoremParams,
        s: &TheoremSolution,
        hist: &[State],
    ) -> f64 {
        let (a, b, c, lam) = (s.a, s.b, s.c, s.lambda);
        let sigma2 = hist.iter().map(|d| d.norm_squared()).fold(0.0, f64::max);
        let mut worst = f64::INFINITY;
        let mut eig = |m: DMatrix<f64>| worst = worst.min(m.symmetric_eigenvalues().min() / sigma2);
        // (58) in units of d: A - C'C / vmax^2 >= 0 (Schur form).
        eig(dm2(&(a - c.transpose() * c / (p.v_max * p.v_max))));
        let yd = sqrt_psd(&p.y_d);
        let yv = p.y_v.sqrt();
        for v in vs {
            let mut m = DMatrix::zeros(11, 11);
            let put = |m: &mut DMatrix<f64>, r: usize, c: usize, blk: DMatrix<f64>| {
                m.view_mut((r, c), blk.shape()).copy_from(&blk);
                if r != c {
                    m.view_mut((c, r), (blk.ncols(), blk.nrows()))
                        .copy_from(&blk.transpose());
                }
            };
            let cl = v.alpha * a + v.gamma * c;
            put(&mut m, 0, 0, dm2(&a));
            put(
                &mut m,
                0,
                2,
                DMatrix::from_column_slice(2, 1, (c.transpose() * yv).as_slice()),
            );
            put(&mut m, 0, 3, dm2(&(a * yd)));
            put(&mut m, 0, 5, dm2(&a));
            put(&mut m, 0, 9, dm2(&cl.transpose()));
            put(&mut m, 2, 2, DMatrix::from_element(1, 1, lam));
            put(&mut m, 3, 3, DMatrix::identity(2, 2) * lam);
            put(&mut m, 5, 5, dm2(&b));
            put(&mut m, 7, 7, dm2(&b));
            put(&mut m, 7, 9, dm2(&(b * v.alpha_e.transpose())));
            put(&mut m, 9, 9, dm2(&a));
            eig(m);
        }
        // (60) as the scalar inequality it encodes: 1 - d'A^-1 d - sum d_k'B^-1 d_k >= 0.
        let ai = a.try_inverse().unwrap();
        let bi = b.try_inverse().unwrap();
        let rho = (hist[0].transpose() * ai * hist[0])[(0, 0)]
            + hist[1..]
                .iter()
                .map(|d| (d.transpose() * bi * d)[(0, 0)])
                .sum::<f64>();
        worst.min(1.0 - rho)
    }

    #[test]
    fn solutions_satisfy_every_lmi() {
        for (x_e, hist) in [
            (0.2, vec![State::new(0.05, -0.02), State::new(0.06, -0.01)]),
            (
                0.6,
                vec![
                    State::new(0.01, 0.03),
                    State::new(0.012, 0.02),
                    State::new(0.013, 0.01),
                ],
            ),
            (0.4, vec![State::new(-0.002, 0.001); 6]),
        ] {
            let vs = paper_vertices(x_e);
            let p = params(1.0);
            let o = solve_theorem(&vs, &p, Invariance::History(&hist))
                .unwrap()
                .unwrap();
            let s = o
                .solution
                .unwrap_or_else(|| panic!("x_e {x_e}: {:?}", o.status));
            assert!(
                s.min_eigenvalue >= -1e-7,
                "helper eigenvalue {}",
                s.min_eigenvalue
            );
            // Independent reconstruction with plain nalgebra.
            let worst = check_lmis(&vs, &p, &s, &hist);
            assert!(worst >= -1e-7, "x_e {x_e}: min eigenvalue {worst}");
            // F = C A^-1.
            assert!(
                (s.gain - s.c * s.a.try_inverse().unwrap()).amax() < 1e-9 * (1.0 + s.gain.amax())
            );
        }
    }

    #[test]
    fn a_kept_workspace_solves_as_a_fresh_one() {
        // One work space through a run-like sequence of histories, across robots and problem
        // shapes (a rank-one delayed term drops a column of (60); an infeasible problem in
        // between), against a fresh solve of each: the same bits, and the matrices reused.
        let mut p = params(20.0);
        p.settings.backend = Backend::Dense;
        let mut ws = Workspace::default();
        let (mut solves, mut solved, mut infeasible) = (0, 0, 0);
        for (x_e, k) in [0.2, 0.6, 0.4]
            .iter()
            .flat_map(|&x| (0..8).map(move |k| (x, k)))
        {
            let vs = paper_vertices(x_e);
            let d = |j: usize| {
                let t = f64::from(k + j as u32);
                State::new(0.05 * (0.3 * t).cos(), -0.02 * (0.5 * t).sin()) * 0.9f64.powi(k as i32)
            };
            let hist = match k {
                3 => vec![d(0), d(1), d(1) * 2.0],
                5 => vec![
                    State::new(1.0, -0.6),
                    State::new(1.1, 0.3),
                    State::new(0.9, 0.4),
                ],
                _ => vec![d(0), d(1), d(2)],
            };
            let kept = solve_theorem_in(&mut ws, &vs, &p, Invariance::History(&hist), None)
                .unwrap()
                .unwrap();
            let fresh = solve_theorem(&vs, &p, Invariance::History(&hist))
                .unwrap()
                .unwrap();
            let at = format!("x_e {x_e}, step {k}");
            solves += 1;
            assert_eq!(kept.status, fresh.status, "{at}");
            assert_eq!(kept.iterations, fresh.iterations, "{at}");
            match (kept.solution, fresh.solution) {
                (Some(a), Some(b)) => {
                    solved += 1;
                    assert_eq!(a.lambda.to_bits(), b.lambda.to_bits(), "{at}");
                    assert_eq!(a.gain, b.gain, "{at}");
                    assert_eq!((a.a, a.b, a.c), (b.a, b.b, b.c), "{at}");
                }
                (None, None) => infeasible += 1,
                (a, b) => panic!("{at}: kept {a:?}, fresh {b:?}"),
            }
        }
        assert!(
            solved >= 18 && infeasible >= 1,
            "{solved} solved, {infeasible} infeasible"
        );
        // Shape changes (the rank-one history, and back) rebuild; the rest reuse.
        let reused = ws.reused();
        assert!(
            reused >= 14 && reused < solves - 1,
            "{reused} of {solves} reused"
        );
    }

    #[test]
    fn the_dense_solver_agrees_with_clarabel_on_the_papers_problems() {
        // Each robot's x_e, histories from |d| = 0.02 to 1.28 (the largest infeasible for the
        // robots with the largest delayed term) and a tiny one; clarabel at 1e-10 is the
        // reference (at the tuned 1e-7 it differs from its own 1e-10 answer by up to 2.5e-6).
        let mut compared = 0;
        for x_e in [0.2, 0.25, 0.4, 0.6] {
            let vs = paper_vertices(x_e);
            let mut histories: Vec<Vec<State>> = (1..=4)
                .map(|k| {
                    let t = 0.02 * f64::from(k * k * k);
                    vec![State::new(t, -0.5 * t), State::new(0.9 * t, 0.2 * t)]
                })
                .collect();
            histories.push(vec![State::new(3e-9, 1e-9); 3]);
            for hist in &histories {
                let mut p = params(20.0);
                p.settings.tolerance = 1e-10;
                let reference = solve_theorem(&vs, &p, Invariance::History(hist))
                    .unwrap()
                    .unwrap();
                let mut p = params(20.0);
                p.settings.backend = Backend::Dense;
                let dense = solve_theorem(&vs, &p, Invariance::History(hist))
                    .unwrap()
                    .unwrap();
                let at = format!("x_e {x_e}, d {:?}", hist[0]);
                match (reference.solution, dense.solution) {
                    (Some(r), Some(d)) => {
                        compared += 1;
                        let rel = (d.lambda - r.lambda).abs() / r.lambda.abs();
                        assert!(rel <= 1e-6, "{at}: lambda {} vs {}", d.lambda, r.lambda);
                        let gain = (d.gain - r.gain).amax() / r.gain.amax();
                        assert!(gain <= 1e-3, "{at}: gain {} vs {}", d.gain, r.gain);
                        let worst = check_lmis(&vs, &p, &d, hist);
                        assert!(worst >= -1e-7, "{at}: min eigenvalue {worst}");
                    }
                    (None, None) => {
                        assert_eq!(reference.status, LmiStatus::Infeasible, "{at}");
                        assert_ne!(dense.status, LmiStatus::Solved, "{at}");
                    }
                    (r, d) => panic!("{at}: clarabel {r:?}, dense {d:?}"),
                }
            }
        }
        assert!(compared >= 16, "only {compared} solved");
    }

    #[test]
    fn scaling_leaves_the_gain_unchanged() {
        // Theorem 5.1 is homogeneous: (d, vmax) and (k d, k vmax) give the same F.
        let vs = paper_vertices(0.4);
        let hist = vec![State::new(0.3, -0.1), State::new(0.25, 0.0)];
        let big: Vec<State> = hist.iter().map(|d| d * 1000.0).collect();
        let g1 = solve_theorem(&vs, &params(20.0), Invariance::History(&hist))
            .unwrap()
            .unwrap()
            .solution
            .unwrap();
        let g2 = solve_theorem(&vs, &params(20000.0), Invariance::History(&big))
            .unwrap()
            .unwrap()
            .solution
            .unwrap();
        assert!(
            (g1.gain - g2.gain).amax() < 1e-4 * (1.0 + g1.gain.amax()),
            "{} vs {}",
            g1.gain,
            g2.gain
        );
    }

    #[test]
    fn dlqr_stabilises_and_matches_scalar_riccati() {
        // Scalar check embedded in 2-D (decoupled): x+ = 2x + v, q = 1, r = 1:
        // p = 1 + 4p - 4p^2/(1+p) -> p^2 - 4p - 1 = 0 -> p = 2 + sqrt 5; k = -2p/(1+p).
        let a = Matrix2::new(2.0, 0.0, 0.0, 0.5);
        let g = Vector2::new(1.0, 0.0);
        let k = dlqr(&a, &g, &Matrix2::new(1.0, 0.0, 0.0, 0.0), 1.0).unwrap();
        let p = 2.0 + 5f64.sqrt();
        assert!((k[0] + 2.0 * p / (1.0 + p)).abs() < 1e-9, "{k}");
        let m = ErrorModel::nominal(0.05, [0.1, 0.1], 0.0);
        let k = dlqr(&m.alpha, &m.gamma, &(Matrix2::identity() * 0.01), 0.01).unwrap();
        let cl = m.alpha + m.gamma * k;
        assert!(cl
            .complex_eigenvalues()
            .iter()
            .all(|z| z.re.hypot(z.im) < 1.0));
    }

    #[test]
    fn reported_lambda_is_free_of_the_margin_bias() {
        let vs = paper_vertices(0.2);
        let d0 = State::new(1.0, 0.0);
        let f = check_feasibility(&vs, &params(20.0), d0, 1, 1).unwrap();
        let lambda_at = |margin: f64| {
            let p = TheoremParams {
                margin,
                ..params(20.0)
            };
            solve_theorem(&vs, &p, Invariance::History(&[d0, d0]))
                .unwrap()
                .unwrap()
                .solution
                .unwrap()
                .lambda
        };
        let (biased, tight) = (lambda_at(1e-6), lambda_at(1e-9));
        let reported = f.lambda.unwrap();
        // The margin of 1e-6 moves lambda by ~7e-6 relative; the reported value is within
        // 1e-7 of a solve whose margin is a thousand times smaller.
        assert!(
            (biased - reported) / reported > 1e-6,
            "{biased} vs {reported}"
        );
        assert!(
            ((tight - reported) / reported).abs() < 1e-7,
            "{tight} vs {reported}"
        );
    }

    #[test]
    fn a_kept_solution_is_feasible_but_not_the_optimum() {
        // Robot 1 (x_e = 0.2), e = 1, constant histories of two directions.
        let vs = paper_vertices(0.2);
        let p = params(20.0);
        let solve = |d: State| {
            solve_theorem(&vs, &p, Invariance::History(&[d, d]))
                .unwrap()
                .unwrap()
                .solution
                .unwrap()
        };
        let (along, across) = (solve(State::new(1.0, 0.0)), solve(State::new(0.0, 1.0)));
        // The optimum depends on the direction, not only on the size: (58) is not what moves it.
        assert!(
            (along.gain[0] - across.gain[0]).abs() > 0.5,
            "{} vs {}",
            along.gain,
            across.gain
        );
        // Yet a history inside the first solution's invariant set keeps it feasible: every LMI
        // of the new problem holds at the old solution (rebuilt independently).
        let inside = [State::new(0.0, 0.3), State::new(0.0, 0.3)];
        assert!(
            along.lk_value(&inside) <= 1.0,
            "{}",
            along.lk_value(&inside)
        );
        assert!(check_lmis(&vs, &p, &along, &inside) >= -1e-7);
    }

    #[test]
    fn feasibility_check_reports_delay_margin() {
        let vs = paper_vertices(0.25);
        let f = check_feasibility(&vs, &params(20.0), State::new(0.2, 0.0), 1, 64).unwrap();
        assert!(f.feasible);
        assert!(f.lambda.unwrap() > 0.0);
        assert!(f.closed_loop_radius.unwrap() < 1.0);
        let md = f.max_delay.unwrap();
        assert!(md >= 1);
        // Monotone: infeasible one past the reported margin (unless it hit the bound).
        if md < f.e_max {
            let hist = vec![State::new(0.2, 0.0); md + 2];
            let o = solve_theorem(&vs, &params(20.0), Invariance::History(&hist))
                .unwrap()
                .unwrap();
            assert!(o.solution.is_none());
        }
    }
}
