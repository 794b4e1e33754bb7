//! A dense primal-dual interior-point method for small LMI problems: `min c'x` subject to
//! `S_j = F0_j + sum_i x_i F_ij >= 0` for a few blocks `j`; its dual is `max -sum_j <F0_j, Z_j>`
//! subject to `sum_j <F_ij, Z_j> = c_i`, `Z_j >= 0`.
//!
//! Theorem 5.1's problem has 9 variables and blocks of sizes 3, 11, 11 and 7, so the Schur
//! complement of the Newton system is 9 x 9 and every matrix is small and dense. The method is
//! the infeasible-start path-following one with the HKM direction and Mehrotra's
//! predictor-corrector (as in SDPT3: Todd, Toh and Tutuncu 1998). With `R = F(x) - S` and
//! `r_i = c_i - sum_j <F_ij, Z_j>`, each iteration solves
//! - `M dx = sum_j <F_ij, s mu S^-1 - Z - S^-1 R Z - S^-1 C> - r`, with
//!   `M_ik = sum_j tr(F_ij S^-1 F_kj Z)` (symmetric positive definite), summed over the few
//!   nonzeros of `F_ij` and `F_kj` (Fujisawa, Kojima and Nakata's formula for sparse data);
//! - `dS = sum_i dx_i F_i + R`, `dZ = sym(s mu S^-1 - Z - S^-1 dS Z - S^-1 C)`,
//!
//! once with `s = 0`, `C = 0` (the predictor) and once with `s = (mu_a / mu)^3`,
//! `C = dS_a dZ_a` (the corrector), and steps 0.95 of the way to the boundary, primal and dual
//! apart, found by bisection on Cholesky factorisations.
//!
//! It certifies nothing: it stops when the primal point is feasible and the gap small, after
//! `max_iter` iterations, or when the iterates blow up, and the caller checks every LMI at the
//! point it returns.

use nalgebra::{DMatrix, DVector};

/// One nonzero of a coefficient matrix: `(row, column, value)`, both triangles.
pub type Entry = (usize, usize, f64);

/// The problem: objective `c`, and per block the constant `F0_j` and the nonzeros of every
/// variable's coefficient matrix `F_ij` that is not zero.
#[derive(Debug, Clone)]
pub struct LmiData {
    /// Objective coefficients, one per variable.
    pub c: Vec<f64>,
    /// `F0_j` per block.
    pub f0: Vec<DMatrix<f64>>,
    /// `(i, nonzeros of F_ij)` per block.
    pub f: Vec<Vec<(usize, Vec<Entry>)>>,
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IpmStatus {
    /// The primal point is feasible and the gap below the tolerance.
    Solved,
    /// The iteration limit.
    MaxIterations,
    /// A Newton system that cannot be factorised, or iterates that blow up (an infeasible
    /// problem usually ends here).
    Failed,
}

/// The result of a solve.
#[derive(Debug, Clone)]
pub struct IpmResult {
    /// How it ended.
    pub status: IpmStatus,
    /// The primal point.
    pub x: Vec<f64>,
    /// Iterations taken.
    pub iterations: u32,
}

/// Iterates larger than this mean divergence.
const BLOW_UP: f64 = 1e14;

/// Fraction of the distance to the boundary a step takes.
const STEP: f64 = 0.95;

/// `<F, X>` for a symmetric `F` given by its nonzeros.
fn dot_sparse(f: &[Entry], x: &DMatrix<f64>) -> f64 {
    f.iter().map(|&(r, c, v)| v * x[(r, c)]).sum()
}

/// `<A, B>` for symmetric `A`.
fn dot(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    a.iter().zip(b.iter()).map(|(x, y)| x * y).sum()
}

fn sym(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}

/// The largest `alpha` in `[0, 1]` with `X + alpha dX > 0` (`X > 0`): with `X = L L'`, one over
/// the largest eigenvalue of `-L^-1 dX L^-T`.
fn max_step(x: &DMatrix<f64>, dx: &DMatrix<f64>) -> f64 {
    let Some(ch) = x.clone().cholesky() else {
        return 0.0;
    };
    let l = ch.l();
    let Some(a) = l.solve_lower_triangular(dx) else {
        return 0.0;
    };
    let Some(w) = l.solve_lower_triangular(&a.transpose()) else {
        return 0.0;
    };
    let lo = sym(&w).symmetric_eigenvalues().min();
    if lo >= -1.0 {
        1.0
    } else {
        -1.0 / lo
    }
}

/// One block's iterate and what the Newton system needs of it.
struct Block {
    s: DMatrix<f64>,
    z: DMatrix<f64>,
    s_inv: DMatrix<f64>,
    /// `F0 + sum x_i F_i - S`.
    r: DMatrix<f64>,
}

/// The problem's sizes and scales, for the stopping test.
struct Scales {
    dim: usize,
    f0: f64,
    c: f64,
}

/// Solves the problem to relative tolerance `tol`.
pub fn solve(d: &LmiData, tol: f64, max_iter: u32) -> IpmResult {
    let nv = d.c.len();
    let mut x = vec![0.0; nv];
    let start_s = 1.0 + d.f0.iter().map(|f| f.norm()).fold(0.0, f64::max);
    let start_z = 1.0 + d.c.iter().map(|c| c.abs()).fold(0.0, f64::max);
    let mut iterate: Vec<(DMatrix<f64>, DMatrix<f64>)> =
        d.f0.iter()
            .map(|f| {
                let id = DMatrix::identity(f.nrows(), f.nrows());
                (&id * start_s, id * start_z)
            })
            .collect();
    let scales = Scales {
        dim: d.f0.iter().map(|f| f.nrows()).sum(),
        f0: 1.0 + d.f0.iter().map(|f| f.norm_squared()).sum::<f64>().sqrt(),
        c: 1.0 + d.c.iter().map(|c| c * c).sum::<f64>().sqrt(),
    };
    let end = |x: Vec<f64>, iterations: u32, status: IpmStatus| IpmResult {
        status,
        x,
        iterations,
    };
    let mut last_pobj = [f64::NAN; 2];
    for it in 0..max_iter {
        let Some(blocks) = factorise(d, &x, &iterate) else {
            return end(x, it, IpmStatus::Failed);
        };
        let mut rd = DVector::from_column_slice(&d.c);
        for (j, b) in blocks.iter().enumerate() {
            for (i, fi) in &d.f[j] {
                rd[*i] -= dot_sparse(fi, &b.z);
            }
        }
        let gap: f64 = blocks.iter().map(|b| dot(&b.s, &b.z)).sum();
        let mu = gap / scales.dim as f64;
        let pobj: f64 = d.c.iter().zip(&x).map(|(c, x)| c * x).sum();
        let pres = blocks
            .iter()
            .map(|b| b.r.norm_squared())
            .sum::<f64>()
            .sqrt()
            / scales.f0;
        let dres = rd.norm() / scales.c;
        // The primal point is what the caller uses (and checks); the dual only bounds the gap,
        // and its residual stalls near 1e-7 on these problems as M grows ill-conditioned.
        if std::env::var_os("IPM_TRACE").is_some() {
            eprintln!("it {it}: pobj {pobj:.9e} pres {pres:.2e} dres {dres:.2e} gap {gap:.2e} xmax {:.2e}", x.iter().fold(0.0f64, |a, v| a.max(v.abs())));
        }
        // The dual residual can stall (the dual iterate grows large where the primal optimum
        // sits on a nearly degenerate face): then a primal objective that has stopped moving
        // over two iterations, with the gap closed, ends the solve too.
        let settled = last_pobj
            .iter()
            .all(|p: &f64| (p - pobj).abs() <= tol * (1.0 + pobj.abs()));
        let closed = pres <= tol && gap <= tol * (1.0 + pobj.abs());
        if closed && (dres <= 1e3 * tol || (it >= 2 && settled)) {
            return end(x, it, IpmStatus::Solved);
        }
        last_pobj = [last_pobj[1], pobj];
        if !(mu.is_finite() && mu < BLOW_UP && x.iter().all(|v| v.abs() < BLOW_UP)) {
            return end(x, it, IpmStatus::Failed);
        }
        let Some(m) = schur(d, &blocks, nv) else {
            return end(x, it, IpmStatus::Failed);
        };
        // Predictor (affine scaling), then the corrector with Mehrotra's centring.
        let (_, ds_a, dz_a) = direction(d, &blocks, &m, &rd, 0.0, None);
        let (ap, ad) = steps(&blocks, &ds_a, &dz_a);
        let gap_a: f64 = blocks
            .iter()
            .enumerate()
            .map(|(j, b)| dot(&(&b.s + &ds_a[j] * ap), &(&b.z + &dz_a[j] * ad)))
            .sum();
        let sigma = (gap_a / gap).clamp(0.0, 1.0).powi(3) * mu;
        let second: Vec<DMatrix<f64>> = ds_a.iter().zip(&dz_a).map(|(s, z)| s * z).collect();
        let (dx, ds, dz) = direction(d, &blocks, &m, &rd, sigma, Some(&second));
        let (ap, ad) = steps(&blocks, &ds, &dz);
        for (xi, dxi) in x.iter_mut().zip(dx.iter()) {
            *xi += ap * dxi;
        }
        for (j, (s, z)) in iterate.iter_mut().enumerate() {
            *s = sym(&(&*s + &ds[j] * ap));
            *z = sym(&(&*z + &dz[j] * ad));
        }
    }
    end(x, max_iter, IpmStatus::MaxIterations)
}

/// Each block's `S^-1` and residual `R` at the iterate; `None` if some `S` is not positive
/// definite.
fn factorise(
    d: &LmiData,
    x: &[f64],
    iterate: &[(DMatrix<f64>, DMatrix<f64>)],
) -> Option<Vec<Block>> {
    iterate
        .iter()
        .enumerate()
        .map(|(j, (s, z))| {
            let s_inv = s.clone().cholesky()?.inverse();
            let mut r = &d.f0[j] - s;
            for (i, fi) in &d.f[j] {
                for &(a, b, v) in fi {
                    r[(a, b)] += v * x[*i];
                }
            }
            Some(Block {
                s: s.clone(),
                z: z.clone(),
                s_inv,
                r,
            })
        })
        .collect()
}

/// The Schur complement `M_ik = sum_j tr(F_ij S^-1 F_kj Z)`, factorised; `None` if it is not
/// positive definite even with a tiny regularisation.
fn schur(d: &LmiData, blocks: &[Block], nv: usize) -> Option<Schur> {
    let mut m = DMatrix::<f64>::zeros(nv, nv);
    for (j, b) in blocks.iter().enumerate() {
        let vars = &d.f[j];
        for (ii, (i, fi)) in vars.iter().enumerate() {
            for (k, fk) in &vars[ii..] {
                // tr(F_i S^-1 F_k Z) = sum F_i[a,b] S^-1[b,c] F_k[c,e] Z[e,a].
                let mut sum = 0.0;
                for &(a, bb, v) in fi {
                    for &(c, e, w) in fk {
                        sum += v * w * b.s_inv[(bb, c)] * b.z[(e, a)];
                    }
                }
                m[(*i, *k)] += sum;
                if i != k {
                    m[(*k, *i)] += sum;
                }
            }
        }
    }
    let reg = 1e-14 * (1.0 + m.diagonal().amax());
    for i in 0..nv {
        m[(i, i)] += reg;
    }
    let chol = m.clone().cholesky()?;
    Some(Schur { m, chol })
}

/// The Schur complement and its Cholesky factor.
struct Schur {
    m: DMatrix<f64>,
    chol: nalgebra::linalg::Cholesky<f64, nalgebra::Dyn>,
}

impl Schur {
    /// `M^-1 b` with two steps of iterative refinement: as the iterates near the boundary `M`
    /// grows ill-conditioned and one solve leaves the dual residual where it was.
    fn solve(&self, b: &DVector<f64>) -> DVector<f64> {
        let mut x = self.chol.solve(b);
        for _ in 0..2 {
            let r = b - &self.m * &x;
            x += self.chol.solve(&r);
        }
        x
    }
}

/// The Newton direction for the target `sigma_mu` and second-order term `second` (per block).
fn direction(
    d: &LmiData,
    blocks: &[Block],
    m: &Schur,
    rd: &DVector<f64>,
    sigma_mu: f64,
    second: Option<&[DMatrix<f64>]>,
) -> (DVector<f64>, Vec<DMatrix<f64>>, Vec<DMatrix<f64>>) {
    // `target_j = sigma mu S^-1 - Z - S^-1 C`: dZ = sym(target - S^-1 dS Z).
    let targets: Vec<DMatrix<f64>> = blocks
        .iter()
        .enumerate()
        .map(|(j, b)| {
            let mut t = &b.s_inv * sigma_mu - &b.z;
            if let Some(c) = second {
                t -= &b.s_inv * &c[j];
            }
            t
        })
        .collect();
    let mut rhs = -rd.clone();
    for (j, b) in blocks.iter().enumerate() {
        let t = &targets[j] - &b.s_inv * &b.r * &b.z;
        for (i, fi) in &d.f[j] {
            rhs[*i] += dot_sparse(fi, &t);
        }
    }
    let dx = m.solve(&rhs);
    let mut ds = Vec::with_capacity(blocks.len());
    let mut dz = Vec::with_capacity(blocks.len());
    for (j, b) in blocks.iter().enumerate() {
        let mut s = b.r.clone();
        for (i, fi) in &d.f[j] {
            for &(a, c, v) in fi {
                s[(a, c)] += v * dx[*i];
            }
        }
        dz.push(sym(&(&targets[j] - &b.s_inv * &s * &b.z)));
        ds.push(s);
    }
    (dx, ds, dz)
}

/// Primal and dual step lengths: `STEP` of the way to the boundary, at most 1.
fn steps(blocks: &[Block], ds: &[DMatrix<f64>], dz: &[DMatrix<f64>]) -> (f64, f64) {
    let mut ap: f64 = 1.0;
    let mut ad: f64 = 1.0;
    for (j, b) in blocks.iter().enumerate() {
        ap = ap.min(max_step(&b.s, &ds[j]));
        ad = ad.min(max_step(&b.z, &dz[j]));
    }
    let take = |a: f64| if a >= 1.0 { 1.0 } else { STEP * a };
    (take(ap), take(ad))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dense_to_entries(m: &DMatrix<f64>) -> Vec<Entry> {
        let mut out = Vec::new();
        for r in 0..m.nrows() {
            for c in 0..m.ncols() {
                if m[(r, c)] != 0.0 {
                    out.push((r, c, m[(r, c)]));
                }
            }
        }
        out
    }

    /// `min x` subject to `[[x, 1], [1, x]] >= 0`: `x = 1`.
    #[test]
    fn a_two_by_two_lmi_by_hand() {
        let d = LmiData {
            c: vec![1.0],
            f0: vec![DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, 0.0])],
            f: vec![vec![(0, dense_to_entries(&DMatrix::identity(2, 2)))]],
        };
        let r = solve(&d, 1e-9, 50);
        assert_eq!(r.status, IpmStatus::Solved);
        assert!((r.x[0] - 1.0).abs() < 1e-7, "{}", r.x[0]);
    }

    /// `min -x1 - x2` subject to `diag(1 - x1, 1 - x2, x1, x2) >= 0` and
    /// `[[1, x1], [x1, 1]] >= 0`: `x = (1, 1)`.
    #[test]
    fn two_blocks_and_a_box() {
        let d = LmiData {
            c: vec![-1.0, -1.0],
            f0: vec![
                DMatrix::from_diagonal(&DVector::from_column_slice(&[1.0, 1.0, 0.0, 0.0])),
                DMatrix::identity(2, 2),
            ],
            f: vec![
                vec![
                    (0, vec![(0, 0, -1.0), (2, 2, 1.0)]),
                    (1, vec![(1, 1, -1.0), (3, 3, 1.0)]),
                ],
                vec![(0, vec![(0, 1, 1.0), (1, 0, 1.0)])],
            ],
        };
        let r = solve(&d, 1e-9, 60);
        assert_eq!(r.status, IpmStatus::Solved);
        assert!(
            (r.x[0] - 1.0).abs() < 1e-6 && (r.x[1] - 1.0).abs() < 1e-6,
            "{:?}",
            r.x
        );
    }

    /// `min x` subject to `[[x, 1], [1, -1]] >= 0` has no feasible point: not solved.
    #[test]
    fn an_infeasible_problem_is_not_solved() {
        let d = LmiData {
            c: vec![1.0],
            f0: vec![DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, -1.0])],
            f: vec![vec![(0, vec![(0, 0, 1.0)])]],
        };
        let r = solve(&d, 1e-9, 60);
        assert_ne!(r.status, IpmStatus::Solved);
    }
}

#[cfg(test)]
mod explore {
    use crate::io::scenario::Scenario;
    use crate::math::lmi::Backend;
    use crate::math::mpc::{solve_theorem, Invariance};
    use crate::{RobotId, State};

    #[test]
    fn explore_theorem() {
        let s = Scenario::paper();
        for l in 0..4u16 {
            let vs = s.vertices(RobotId(l));
            let mut p = s.theorem_params();
            for k in 0..4 {
                let t = 0.02 * (k as f64 + 1.0).powi(3);
                let hist = vec![State::new(t, -0.5 * t), State::new(0.9 * t, 0.2 * t)];
                p.settings.backend = Backend::Clarabel;
                p.settings.tolerance = 1e-10;
                let t0 = std::time::Instant::now();
                let a = solve_theorem(&vs, &p, Invariance::History(&hist))
                    .unwrap()
                    .unwrap();
                let ta = t0.elapsed();
                p.settings.tolerance = 1e-7;
                let a7 = solve_theorem(&vs, &p, Invariance::History(&hist))
                    .unwrap()
                    .unwrap();
                p.settings.backend = Backend::Dense;
                let t0 = std::time::Instant::now();
                let b = solve_theorem(&vs, &p, Invariance::History(&hist))
                    .unwrap()
                    .unwrap();
                let tb = t0.elapsed();
                let la = a.solution.map(|s| s.lambda);
                let l7 = a7.solution.map(|s| s.lambda);
                let lb = b.solution.map(|s| s.lambda);
                println!(
                    "robot {l} t {t:.3}: clarabel(1e-10) {:?} {la:?} {ta:?} | dense {:?} {} it {tb:?} | rel dense {:?} rel clarabel(1e-7) {:?}",
                    a.status, b.status, b.iterations,
                    la.zip(lb).map(|(x, y)| (x - y) / x.abs()),
                    la.zip(l7).map(|(x, y)| (x - y) / x.abs()),
                );
            }
        }
    }
}

#[cfg(test)]
mod speed {
    use crate::io::scenario::Scenario;
    use crate::math::lmi::Backend;
    use crate::math::mpc::{solve_theorem, Invariance};
    use crate::{RobotId, State};

    #[test]
    fn speed_dense() {
        let s = Scenario::paper();
        let vs = s.vertices(RobotId(3));
        let mut p = s.theorem_params();
        let hist = vec![State::new(0.05, -0.02), State::new(0.048, -0.019)];
        for backend in [Backend::Dense, Backend::Clarabel] {
            p.settings.backend = backend;
            let mut times = Vec::new();
            let mut it = 0;
            for _ in 0..60 {
                let t0 = std::time::Instant::now();
                let o = solve_theorem(&vs, &p, Invariance::History(&hist))
                    .unwrap()
                    .unwrap();
                times.push(t0.elapsed());
                it = o.iterations;
                if o.solution.is_none() {
                    println!("{backend:?}: {:?} after {} it", o.status, o.iterations);
                    break;
                }
            }
            times.sort();
            println!("{backend:?}: median {:?} ({it} it)", times[30]);
        }
    }
}
