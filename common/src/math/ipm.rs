//! A dense primal-dual interior-point method for small LMI problems: `min c'x` subject to
//! `S_j = F0_j + sum_i x_i F_ij >= 0` for a few blocks `j`; its dual is `max -sum_j <F0_j, Z_j>`
//! subject to `sum_j <F_ij, Z_j> = c_i`, `Z_j >= 0`.
//!
//! Theorem 5.1's problem has 9 variables and blocks of sizes 3, 11, 11 and 7, so the Schur
//! complement of the Newton system is 9 x 9 and every matrix is small and dense: a general
//! sparse conic solver spends most of its time on structure this problem does not have. The
//! method is the infeasible-start path-following one with the HKM direction and Mehrotra's
//! predictor-corrector (as in SDPT3: Todd, Toh and Tutuncu 1998). With `R = F(x) - S` and
//! `r_i = c_i - sum_j <F_ij, Z_j>`, each iteration
//! - forms `G_ij = S_j^-1 F_ij Z_j` and the Schur complement `M_ik = sum_j <F_ij, G_kj>`
//!   (symmetric positive definite), and factorises it;
//! - solves `M dx = sum_j <F_ij, T_j - S_j^-1 R_j Z_j> - r` for the target
//!   `T = s mu S^-1 - Z - S^-1 C`, and sets `dS = R + sum_i dx_i F_i`,
//!   `dZ = sym(T - S^-1 R Z - sum_i dx_i G_i)`;
//!
//! once with `s = 0`, `C = 0` (the predictor) and once with `s = (mu_a / mu)^3`,
//! `C = dS_a dZ_a` (the corrector), and steps 0.95 of the way to the boundary, primal and dual
//! apart. The distance to the boundary is exact: with `X = L L'`, one over the largest
//! eigenvalue of `-L^-1 dX L^-T`, found by Householder tridiagonalisation and Sturm bisection.
//!
//! It stops as solved only when the primal point is feasible and the whole gap
//! `c'x + <F0, Z> = <S, Z> + r'x` is small relative to the objective (as clarabel's gap), on a
//! dual certificate of primal infeasibility, as stalled when `<S, Z>` has closed and the
//! objective stopped moving with that gap still open, after `max_iter` iterations, or when the
//! iterates blow up; the caller checks every LMI at the point it returns and hands anything but
//! solved or infeasible to clarabel. Its matrices live in a
//! [`Workspace`] that a caller can keep between solves of problems of one shape (the MPC keeps
//! one per robot): the data are overwritten in place, and every solve starts from the same
//! point, so a kept work space gives the same bits as a fresh one. Nothing depends on BLAS or
//! LAPACK, so the answer is the same bits on every CPU for the same binary.

use nalgebra::DMatrix;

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
    /// The dual iterate is a certificate that no feasible point of 1-norm below
    /// `1 / INFEASIBLE` exists.
    Infeasible,
    /// The iteration limit.
    MaxIterations,
    /// The primal point is feasible, `<S, Z>` closed and the objective no longer moves, but
    /// the dual residual is not small enough for the whole gap `<S, Z> + r'x` to close: the
    /// point may be short of the optimum. On Theorem 5.1's problems the Schur complement grows
    /// singular to working precision near the optimum (its solve's residual equals `|r|`,
    /// 1.5e-8 to 3e-8 relative, with 2 or 50 refinement steps alike) while `|x|` is 1e4
    /// (`B ~ A / x_e^2`), so the whole gap stays at 1e-4 to 1e-2 relative.
    Stalled,
    /// A Newton system that cannot be factorised, or iterates that blow up.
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

/// The dual certificate of infeasibility: no feasible point of 1-norm below `1 / INFEASIBLE`.
/// Theorem 5.1's solutions have entries up to about 1e5 in the scaled problem; on its
/// infeasible problems the certificate reaches about 1.5e-7 and stalls there (the dual
/// residual grows with the dual iterate), so a tighter threshold would never stop them.
const INFEASIBLE: f64 = 1e-6;

/// A step of at least this far to the boundary is a full step (`STEP FULL = 1`).
const FULL: f64 = 1.0 / STEP;

/// The starting point `S = START_S (1 + max ||F0||) I`, `Z = (1 + max |c|) I`: the solutions
/// of Theorem 5.1's problems lie far from the origin in `x` (entries of `A` and `B` in the
/// thousands), and a large `S` takes 15-22 iterations where `S = (1 + max ||F0||) I` takes 31.
const START_S: f64 = 1000.0;

/// A square matrix, row-major.
#[derive(Debug, Clone, Default)]
struct Sq {
    n: usize,
    a: Vec<f64>,
}

impl Sq {
    fn zeros(n: usize) -> Self {
        Self {
            n,
            a: vec![0.0; n * n],
        }
    }

    /// `self = v I`.
    fn set_identity(&mut self, v: f64) {
        self.a.fill(0.0);
        for i in 0..self.n {
            self.a[i * self.n + i] = v;
        }
    }

    fn copy_from(&mut self, o: &Sq) {
        self.a.copy_from_slice(&o.a);
    }

    /// `<self, o>`.
    fn dot(&self, o: &Sq) -> f64 {
        self.a.iter().zip(&o.a).map(|(x, y)| x * y).sum()
    }

    fn norm_squared(&self) -> f64 {
        self.a.iter().map(|x| x * x).sum()
    }

    /// `self = (self + self') / 2`.
    fn symmetrise(&mut self) {
        let n = self.n;
        for i in 0..n {
            for j in i + 1..n {
                let v = 0.5 * (self.a[i * n + j] + self.a[j * n + i]);
                self.a[i * n + j] = v;
                self.a[j * n + i] = v;
            }
        }
    }

    /// `self += s o`.
    fn axpy(&mut self, s: f64, o: &Sq) {
        for (x, y) in self.a.iter_mut().zip(&o.a) {
            *x += s * y;
        }
    }

    /// `self += s F` for `F` given by its nonzeros.
    fn add_entries(&mut self, s: f64, f: &[Entry]) {
        for &(r, c, v) in f {
            self.a[r * self.n + c] += s * v;
        }
    }
}

/// `<F, X>` for a symmetric `F` given by its nonzeros.
fn dot_entries(f: &[Entry], x: &Sq) -> f64 {
    f.iter().map(|&(r, c, v)| v * x.a[r * x.n + c]).sum()
}

/// `out = a b`.
fn mul(a: &Sq, b: &Sq, out: &mut Sq) {
    let n = a.n;
    out.a.fill(0.0);
    for i in 0..n {
        let row = &mut out.a[i * n..(i + 1) * n];
        for k in 0..n {
            let aik = a.a[i * n + k];
            if aik != 0.0 {
                for (o, bkj) in row.iter_mut().zip(&b.a[k * n..(k + 1) * n]) {
                    *o += aik * bkj;
                }
            }
        }
    }
}

/// The lower Cholesky factor `L` of `a` into `l` (upper part zero); `false` unless `a` is
/// positive definite.
fn cholesky(a: &Sq, l: &mut Sq) -> bool {
    l.copy_from(a);
    if !factor_in_place(l) {
        return false;
    }
    let n = l.n;
    for i in 0..n {
        l.a[i * n + i + 1..(i + 1) * n].fill(0.0);
    }
    true
}

/// Overwrites the lower triangle of `a` with its Cholesky factor (the upper triangle is left
/// as it was); `false` unless `a` is positive definite.
fn factor_in_place(a: &mut Sq) -> bool {
    let n = a.n;
    for j in 0..n {
        let (row_j, below) = a.a[j * n..].split_at_mut(n);
        let d = row_j[j] - row_j[..j].iter().map(|v| v * v).sum::<f64>();
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        row_j[j] = d;
        for row_i in below.chunks_exact_mut(n) {
            let s: f64 = row_i[..j].iter().zip(&row_j[..j]).map(|(x, y)| x * y).sum();
            row_i[j] = (row_i[j] - s) / d;
        }
    }
    true
}

/// `w = M dX M'` for lower triangular `M` and symmetric `dX` (`p` scratch): the congruence
/// that turns `X + a dX > 0` (with `X^-1 = M'M`) into `I + a W > 0`.
fn congruence(m: &Sq, dx: &Sq, p: &mut Sq, w: &mut Sq) {
    let n = m.n;
    // p = M dX, row i = sum_(k <= i) M[i][k] dX[k][:].
    p.a.fill(0.0);
    for i in 0..n {
        let (row, rest) = (i * n, &dx.a);
        for k in 0..=i {
            let mik = m.a[i * n + k];
            for j in 0..n {
                p.a[row + j] += mik * rest[k * n + j];
            }
        }
    }
    // w[i][j] = sum_(k <= j) p[i][k] M[j][k], upper triangle mirrored.
    for i in 0..n {
        for j in i..n {
            let s: f64 = p.a[i * n..i * n + j + 1]
                .iter()
                .zip(&m.a[j * n..j * n + j + 1])
                .map(|(x, y)| x * y)
                .sum();
            w.a[i * n + j] = s;
            w.a[j * n + i] = s;
        }
    }
}

/// `m = L^-1` (lower triangular) for lower triangular `L`.
fn lower_inverse(l: &Sq, m: &mut Sq) {
    let n = l.n;
    m.a.fill(0.0);
    for c in 0..n {
        for i in c..n {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                s -= l.a[i * n + k] * m.a[k * n + c];
            }
            m.a[i * n + c] = s / l.a[i * n + i];
        }
    }
}

/// `inv = (L L')^-1`, and `L^-1` into `tmp`.
fn cholesky_inverse(l: &Sq, inv: &mut Sq, tmp: &mut Sq) {
    lower_inverse(l, tmp);
    let n = l.n;
    // inv = L^-T L^-1: inv[i][j] = sum_k tmp[k][i] tmp[k][j], k >= max(i, j).
    for i in 0..n {
        for j in i..n {
            let s: f64 = (j..n).map(|k| tmp.a[k * n + i] * tmp.a[k * n + j]).sum();
            inv.a[i * n + j] = s;
            inv.a[j * n + i] = s;
        }
    }
}

/// Reduces the symmetric `w` (destroyed) to tridiagonal form by Householder reflections:
/// diagonal `d`, off-diagonal `e` (`v`, `p` scratch, all of length `n`).
fn tridiagonalise(w: &mut Sq, d: &mut [f64], e: &mut [f64], v: &mut [f64], p: &mut [f64]) {
    let n = w.n;
    for k in 0..n.saturating_sub(2) {
        // v = the unit Householder vector that zeroes w[k + 2.., k].
        let len = n - k - 1;
        let b = k + 1;
        d[k] = w.a[k * n + k];
        for (i, vi) in v[..len].iter_mut().enumerate() {
            *vi = w.a[(b + i) * n + k];
        }
        let norm = v[..len].iter().map(|t| t * t).sum::<f64>().sqrt();
        let alpha = if v[0] > 0.0 { -norm } else { norm };
        v[0] -= alpha;
        let vn = v[..len].iter().map(|t| t * t).sum::<f64>().sqrt();
        if vn == 0.0 {
            // Already in the form wanted.
            e[k] = w.a[b * n + k];
            continue;
        }
        for t in v[..len].iter_mut() {
            *t /= vn;
        }
        e[k] = alpha;
        // Trailing block W' = W - v q' - q v', q = 2 p - 2 (v'p) v, p = W v.
        for (i, pi) in p[..len].iter_mut().enumerate() {
            let row = &w.a[(b + i) * n + b..(b + i) * n + b + len];
            *pi = row.iter().zip(&v[..len]).map(|(x, y)| x * y).sum();
        }
        let vp: f64 = (0..len).map(|i| v[i] * p[i]).sum();
        for i in 0..len {
            p[i] = 2.0 * p[i] - 2.0 * vp * v[i];
        }
        for i in 0..len {
            for j in 0..len {
                w.a[(b + i) * n + b + j] -= v[i] * p[j] + p[i] * v[j];
            }
        }
    }
    if n >= 2 {
        d[n - 2] = w.a[(n - 2) * n + n - 2];
        e[n - 2] = w.a[(n - 1) * n + n - 2];
    }
    d[n - 1] = w.a[(n - 1) * n + n - 1];
}

/// The number of eigenvalues below `t` of the tridiagonal matrix `(d, e)` (Sturm sequence).
fn eigenvalues_below(d: &[f64], e: &[f64], t: f64) -> usize {
    let mut count = 0;
    let mut q = 1.0;
    for i in 0..d.len() {
        let sub = if i > 0 { e[i - 1] * e[i - 1] / q } else { 0.0 };
        q = d[i] - t - sub;
        if q == 0.0 {
            q = -f64::EPSILON * (1.0 + t.abs());
        }
        if q < 0.0 {
            count += 1;
        }
    }
    count
}

/// A lower bound on the smallest eigenvalue of the tridiagonal `(d, e)` within relative
/// accuracy `rel` of it, or `None` if it is at least `floor`.
fn smallest_eigenvalue_below(d: &[f64], e: &[f64], floor: f64, rel: f64) -> Option<f64> {
    if eigenvalues_below(d, e, floor) == 0 {
        return None;
    }
    let n = d.len();
    let off = |i: usize| {
        (if i > 0 { e[i - 1].abs() } else { 0.0 }) + (if i + 1 < n { e[i].abs() } else { 0.0 })
    };
    // Gershgorin: no eigenvalue lies below lo.
    let mut lo = (0..n).map(|i| d[i] - off(i)).fold(f64::INFINITY, f64::min);
    let mut hi = floor;
    if !lo.is_finite() {
        return Some(f64::NEG_INFINITY);
    }
    while hi - lo > rel * hi.abs() {
        let mid = 0.5 * (lo + hi);
        if eigenvalues_below(d, e, mid) >= 1 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(lo)
}

/// One block's data, iterate and work space.
struct Block {
    n: usize,
    f0: Sq,
    /// `(i, nonzeros of F_i)`.
    vars: Vec<(usize, Vec<Entry>)>,
    /// The rows in which each `F_i` has a nonzero.
    rows: Vec<Vec<usize>>,
    s: Sq,
    z: Sq,
    /// Cholesky factors of `S` and `Z`, their inverses, and `S^-1`.
    ls: Sq,
    lz: Sq,
    ls_inv: Sq,
    lz_inv: Sq,
    s_inv: Sq,
    /// `F(x) - S`.
    r: Sq,
    /// `S^-1 R Z`.
    h: Sq,
    /// `G_i = S^-1 F_i Z`, one per entry of `vars`.
    g: Vec<Sq>,
    /// Directions of the predictor and of the step.
    ds_a: Sq,
    dz_a: Sq,
    ds: Sq,
    dz: Sq,
    /// Scratch.
    t1: Sq,
    t2: Sq,
    t3: Sq,
    vec: [Vec<f64>; 4],
}

impl Block {
    /// A block of `f0`'s size for coefficient matrices of `vars`' pattern, all zero.
    fn new(f0: &DMatrix<f64>, vars: &[(usize, Vec<Entry>)]) -> Self {
        let n = f0.nrows();
        let z = || Sq::zeros(n);
        Self {
            n,
            f0: z(),
            vars: vars.to_vec(),
            rows: vars
                .iter()
                .map(|(_, f)| {
                    let mut r: Vec<usize> = f.iter().map(|e| e.0).collect();
                    r.sort_unstable();
                    r.dedup();
                    r
                })
                .collect(),
            s: z(),
            z: z(),
            ls: z(),
            lz: z(),
            ls_inv: z(),
            lz_inv: z(),
            s_inv: z(),
            r: z(),
            h: z(),
            g: vars.iter().map(|_| z()).collect(),
            ds_a: z(),
            dz_a: z(),
            ds: z(),
            dz: z(),
            t1: z(),
            t2: z(),
            t3: z(),
            vec: std::array::from_fn(|_| vec![0.0; n]),
        }
    }

    /// Whether `f0` and `vars` have this block's size and pattern (variables and positions).
    fn fits(&self, f0: &DMatrix<f64>, vars: &[(usize, Vec<Entry>)]) -> bool {
        let same = |a: &[Entry], b: &[Entry]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x.0, x.1) == (y.0, y.1))
        };
        self.n == f0.nrows()
            && f0.ncols() == self.n
            && self.vars.len() == vars.len()
            && self
                .vars
                .iter()
                .zip(vars)
                .all(|((i, a), (k, b))| i == k && same(a, b))
    }

    /// Takes the data `f0`, `vars` (of this block's pattern) and the starting point
    /// `S = s0 I`, `Z = z0 I`, overwriting what a previous solve left.
    fn load(&mut self, f0: &DMatrix<f64>, vars: &[(usize, Vec<Entry>)], s0: f64, z0: f64) {
        let n = self.n;
        for i in 0..n {
            for j in 0..n {
                self.f0.a[i * n + j] = f0[(i, j)];
            }
        }
        for ((_, mine), (_, theirs)) in self.vars.iter_mut().zip(vars) {
            for (m, t) in mine.iter_mut().zip(theirs) {
                m.2 = t.2;
            }
        }
        self.s.set_identity(s0);
        self.z.set_identity(z0);
    }

    /// Factorises `S` and `Z` and forms `S^-1`, `R`, `S^-1 R Z` and every `G_i`; `false` if
    /// `S` or `Z` is not positive definite.
    fn prepare(&mut self, x: &[f64]) -> bool {
        if !cholesky(&self.s, &mut self.ls) || !cholesky(&self.z, &mut self.lz) {
            return false;
        }
        cholesky_inverse(&self.ls, &mut self.s_inv, &mut self.ls_inv);
        lower_inverse(&self.lz, &mut self.lz_inv);
        self.r.copy_from(&self.f0);
        self.r.axpy(-1.0, &self.s);
        for (i, fi) in &self.vars {
            self.r.add_entries(x[*i], fi);
        }
        mul(&self.s_inv, &self.r, &mut self.t1);
        mul(&self.t1, &self.z, &mut self.h);
        let n = self.n;
        for (((_, fi), rows), g) in self.vars.iter().zip(&self.rows).zip(self.g.iter_mut()) {
            // t1 = F_i Z (row r of F_i Z gathers the rows of Z its nonzeros pick; only the
            // rows of F_i's nonzeros are not zero), g = S^-1 t1.
            for &r in rows {
                self.t1.a[r * n..(r + 1) * n].fill(0.0);
            }
            for &(r, c, v) in fi {
                let (dst, src) = (r * n, c * n);
                for k in 0..n {
                    self.t1.a[dst + k] += v * self.z.a[src + k];
                }
            }
            g.a.fill(0.0);
            for i in 0..n {
                let out = &mut g.a[i * n..(i + 1) * n];
                for &r in rows {
                    let sir = self.s_inv.a[i * n + r];
                    for (o, t) in out.iter_mut().zip(&self.t1.a[r * n..(r + 1) * n]) {
                        *o += sir * t;
                    }
                }
            }
        }
        true
    }

    /// Adds this block's part of the Schur complement.
    fn add_schur(&self, m: &mut [f64], nv: usize) {
        for (a, (i, fi)) in self.vars.iter().enumerate() {
            for (k, g) in self.vars.iter().map(|v| v.0).zip(&self.g).skip(a) {
                let v = dot_entries(fi, g);
                m[i * nv + k] += v;
                if *i != k {
                    m[k * nv + i] += v;
                }
            }
        }
    }

    /// The target `T = s mu S^-1 - Z - S^-1 C` into `t2`, with `C = ds_a dz_a` if `second`,
    /// and `T - S^-1 R Z` into `t3`.
    fn target(&mut self, sigma_mu: f64, second: bool) {
        self.t2.copy_from(&self.z);
        for x in self.t2.a.iter_mut() {
            *x = -*x;
        }
        self.t2.axpy(sigma_mu, &self.s_inv);
        if second {
            mul(&self.ds_a, &self.dz_a, &mut self.t1);
            mul(&self.s_inv, &self.t1, &mut self.t3);
            self.t2.axpy(-1.0, &self.t3);
        }
        self.t3.copy_from(&self.t2);
        self.t3.axpy(-1.0, &self.h);
    }

    /// `dS = R + sum dx_i F_i`, `dZ = sym(T - S^-1 R Z - sum dx_i G_i)` (target in `t3`).
    fn directions(&mut self, dx: &[f64], predictor: bool) {
        let (ds, dz) = if predictor {
            (&mut self.ds_a, &mut self.dz_a)
        } else {
            (&mut self.ds, &mut self.dz)
        };
        ds.copy_from(&self.r);
        dz.copy_from(&self.t3);
        for ((i, fi), g) in self.vars.iter().zip(&self.g) {
            ds.add_entries(dx[*i], fi);
            dz.axpy(-dx[*i], g);
        }
        dz.symmetrise();
    }

    /// The largest step `a` that keeps `X + a dX` positive definite, or [`FULL`] if it is at
    /// least that, with `M = L^-1` for `X = L L'`: `FULL` if `X + FULL dX` has a Cholesky
    /// factor, else one over the largest eigenvalue of `-M dX M'`.
    fn max_step(x: &Sq, m: &Sq, dx: &Sq, t1: &mut Sq, t2: &mut Sq, vec: &mut [Vec<f64>; 4]) -> f64 {
        t1.copy_from(x);
        t1.axpy(FULL, dx);
        if factor_in_place(t1) {
            return FULL;
        }
        congruence(m, dx, t1, t2);
        let [d, e, v, p] = vec;
        tridiagonalise(t2, d, e, v, p);
        // The step is a fraction of 1 / -lambda_min; a relative 1e-4 of it is plenty, and the
        // bound from below keeps the step inside.
        match smallest_eigenvalue_below(d, e, -1.0 / FULL, 1e-4) {
            None => FULL,
            Some(lo) => -1.0 / lo,
        }
    }

    /// A step `a` with `X + a dX > 0` within 9% of the largest (or [`FULL`]; 0 below
    /// `FULL / 1024`), by halving and then bisecting `log a` on Cholesky factorisations: enough
    /// for the predictor, whose steps only set the centring.
    fn coarse_step(x: &Sq, dx: &Sq, t1: &mut Sq) -> f64 {
        let inside = |a: f64, t1: &mut Sq| {
            t1.copy_from(x);
            t1.axpy(a, dx);
            factor_in_place(t1)
        };
        if inside(FULL, t1) {
            return FULL;
        }
        // Halve until inside (a bracket [a, 2a]), then bisect log a three times.
        let mut lo = FULL;
        while !inside(lo / 2.0, t1) {
            lo /= 2.0;
            if lo < FULL / 1024.0 {
                return 0.0;
            }
        }
        let mut hi = lo;
        lo /= 2.0;
        for _ in 0..3 {
            let mid = (lo * hi).sqrt();
            if inside(mid, t1) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// Primal and dual step bounds for the predictor (coarse) or the step (exact).
    fn steps(&mut self, predictor: bool) -> (f64, f64) {
        let (t1, t2, vec) = (&mut self.t1, &mut self.t2, &mut self.vec);
        if predictor {
            let p = Self::coarse_step(&self.s, &self.ds_a, t1);
            let d = Self::coarse_step(&self.z, &self.dz_a, t1);
            return (p, d);
        }
        let p = Self::max_step(&self.s, &self.ls_inv, &self.ds, t1, t2, vec);
        let d = Self::max_step(&self.z, &self.lz_inv, &self.dz, t1, t2, vec);
        (p, d)
    }

    /// `<S + ap dS_a, Z + ad dZ_a>`.
    fn predicted_gap(&self, ap: f64, ad: f64) -> f64 {
        let n2 = self.n * self.n;
        (0..n2)
            .map(|k| (self.s.a[k] + ap * self.ds_a.a[k]) * (self.z.a[k] + ad * self.dz_a.a[k]))
            .sum()
    }

    fn advance(&mut self, ap: f64, ad: f64) {
        self.s.axpy(ap, &self.ds);
        self.z.axpy(ad, &self.dz);
        self.s.symmetrise();
        self.z.symmetrise();
    }
}

/// The Schur complement, its Cholesky factor and a solve with iterative refinement.
#[derive(Default)]
struct Schur {
    m: Sq,
    l: Sq,
    r: Vec<f64>,
    y: Vec<f64>,
}

/// `x = (L L')^-1 b` for lower triangular `L`.
fn cholesky_solve(l: &Sq, b: &[f64], x: &mut [f64]) {
    let (n, l) = (l.n, &l.a);
    for i in 0..n {
        let s: f64 = b[i] - (0..i).map(|k| l[i * n + k] * x[k]).sum::<f64>();
        x[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let s: f64 = x[i] - (i + 1..n).map(|k| l[k * n + i] * x[k]).sum::<f64>();
        x[i] = s / l[i * n + i];
    }
}

impl Schur {
    fn new(nv: usize) -> Self {
        Self {
            m: Sq::zeros(nv),
            l: Sq::zeros(nv),
            r: vec![0.0; nv],
            y: vec![0.0; nv],
        }
    }

    /// Factorises `m` (with a tiny regularisation); `false` if it is not positive definite.
    fn factorise(&mut self) -> bool {
        let nv = self.m.n;
        let big = (0..nv)
            .map(|i| self.m.a[i * nv + i].abs())
            .fold(0.0, f64::max);
        for i in 0..nv {
            self.m.a[i * nv + i] += 1e-14 * (1.0 + big);
        }
        cholesky(&self.m, &mut self.l)
    }

    /// `x = M^-1 b`, refined twice: near the boundary `M` grows ill-conditioned.
    fn solve(&mut self, b: &[f64], x: &mut [f64]) {
        let nv = self.m.n;
        cholesky_solve(&self.l, b, x);
        for _ in 0..2 {
            for (i, (ri, bi)) in self.r.iter_mut().zip(b).enumerate() {
                *ri = bi - (0..nv).map(|k| self.m.a[i * nv + k] * x[k]).sum::<f64>();
            }
            cholesky_solve(&self.l, &self.r, &mut self.y);
            for (xi, yi) in x.iter_mut().zip(&self.y) {
                *xi += yi;
            }
        }
    }
}

/// The problem's sizes and scales, for the stopping tests.
struct Scales {
    dim: usize,
    f0: f64,
    c: f64,
}

/// Solves the problem to relative tolerance `tol` in a work space of its own.
pub fn solve(d: &LmiData, tol: f64, max_iter: u32) -> IpmResult {
    Workspace::default().solve(d, tol, max_iter)
}

/// The matrices of a solve, kept from one solve to the next: a problem of the shape of the
/// last one (block sizes, the pattern of every `F_ij`) overwrites their data in place, any
/// other rebuilds them. Nothing else carries over: every solve starts from the same point.
#[derive(Default)]
pub struct Workspace {
    blocks: Vec<Block>,
    schur: Schur,
    rd: Vec<f64>,
    rhs: Vec<f64>,
    dx: Vec<f64>,
    reused: u64,
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let sizes: Vec<usize> = self.blocks.iter().map(|b| b.n).collect();
        f.debug_struct("Workspace")
            .field("blocks", &sizes)
            .field("reused", &self.reused)
            .finish()
    }
}

impl Clone for Workspace {
    /// A clone is an empty work space: the matrices are scratch, not state.
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl Workspace {
    /// Takes `d` and the starting point, reusing the matrices if they fit; returns the
    /// problem's scales.
    fn start(&mut self, d: &LmiData) -> Scales {
        let nv = d.c.len();
        let fits = self.blocks.len() == d.f0.len()
            && self.schur.m.n == nv
            && self
                .blocks
                .iter()
                .zip(d.f0.iter().zip(&d.f))
                .all(|(b, (f0, vars))| b.fits(f0, vars));
        if fits {
            self.reused += 1;
        } else {
            self.blocks =
                d.f0.iter()
                    .zip(&d.f)
                    .map(|(f0, v)| Block::new(f0, v))
                    .collect();
            self.schur = Schur::new(nv);
            self.rd = vec![0.0; nv];
            self.rhs = vec![0.0; nv];
            self.dx = vec![0.0; nv];
        }
        let s0 = START_S * (1.0 + d.f0.iter().map(|f| f.norm()).fold(0.0, f64::max));
        let z0 = 1.0 + d.c.iter().map(|c| c.abs()).fold(0.0, f64::max);
        for (b, (f0, vars)) in self.blocks.iter_mut().zip(d.f0.iter().zip(&d.f)) {
            b.load(f0, vars, s0, z0);
        }
        Scales {
            dim: self.blocks.iter().map(|b| b.n).sum(),
            f0: 1.0 + d.f0.iter().map(|f| f.norm_squared()).sum::<f64>().sqrt(),
            c: 1.0 + d.c.iter().map(|c| c * c).sum::<f64>().sqrt(),
        }
    }

    /// How many solves reused the matrices of the one before.
    pub fn reused(&self) -> u64 {
        self.reused
    }

    /// Solves the problem to relative tolerance `tol`.
    pub fn solve(&mut self, d: &LmiData, tol: f64, max_iter: u32) -> IpmResult {
        let scales = self.start(d);
        let Self {
            blocks,
            schur,
            rd,
            rhs,
            dx,
            ..
        } = self;
        let nv = d.c.len();
        let mut x = vec![0.0; nv];
        let end = |x: Vec<f64>, iterations: u32, status: IpmStatus| IpmResult {
            status,
            x,
            iterations,
        };
        let mut last_pobj = [f64::NAN; 2];
        for it in 0..max_iter {
            if !blocks.iter_mut().all(|b| b.prepare(&x)) {
                return end(x, it, IpmStatus::Failed);
            }
            let at = Progress::of(d, blocks, &x, &scales, rd);
            let (gap, mu, pobj) = (at.gap, at.gap / scales.dim as f64, at.pobj);
            // The dual residual can stall (the dual iterate grows large where the primal optimum
            // sits on a nearly degenerate face): then a primal objective that has stopped moving
            // over two iterations, with the gap closed, ends the solve too.
            let settled = last_pobj
                .iter()
                .all(|p: &f64| (p - pobj).abs() <= tol * (1.0 + pobj.abs()));
            // The gap that bounds the objective's error is <S, Z> plus what the dual residual
            // lets through, r'x: with the primal residual closed, c'x + <F0, Z> = <S, Z> + r'x.
            let dgap = gap + rd.iter().zip(&x).map(|(r, xi)| r * xi).sum::<f64>().abs();
            let small = |v: f64| v <= tol * (1.0 + pobj.abs());
            if at.pres <= tol && at.dres <= 1e3 * tol && small(dgap) {
                return end(x, it, IpmStatus::Solved);
            }
            if at.pres <= tol && small(gap) && it >= 2 && settled {
                return end(x, it, IpmStatus::Stalled);
            }
            if infeasibility_certified(d, blocks, rd) {
                return end(x, it, IpmStatus::Infeasible);
            }
            last_pobj = [last_pobj[1], pobj];
            if !(mu.is_finite() && mu < BLOW_UP && x.iter().all(|v| v.abs() < BLOW_UP)) {
                return end(x, it, IpmStatus::Failed);
            }
            schur.m.a.fill(0.0);
            for b in blocks.iter() {
                b.add_schur(&mut schur.m.a, nv);
            }
            if !schur.factorise() {
                return end(x, it, IpmStatus::Failed);
            }
            // Predictor (affine scaling), then the corrector with Mehrotra's centring.
            let mut direction = |blocks: &mut [Block], sigma_mu: f64, predictor: bool| {
                direction(blocks, schur, rd, rhs, dx, sigma_mu, predictor)
            };
            let (ap, ad) = direction(blocks, 0.0, true);
            let gap_a: f64 = blocks.iter().map(|b| b.predicted_gap(ap, ad)).sum();
            let sigma = (gap_a / gap).clamp(0.0, 1.0).powi(3) * mu;
            let (ap, ad) = direction(blocks, sigma, false);
            for (xi, dxi) in x.iter_mut().zip(dx.iter()) {
                *xi += ap * dxi;
            }
            for b in blocks.iter_mut() {
                b.advance(ap, ad);
            }
        }
        end(x, max_iter, IpmStatus::MaxIterations)
    }
}

/// Where an iterate stands: the gap `sum <S, Z>`, the primal objective, the primal and dual
/// residuals (relative); the dual residual `c_i - sum_j <F_ij, Z_j>` is left in `rd`.
struct Progress {
    gap: f64,
    pobj: f64,
    pres: f64,
    dres: f64,
}

impl Progress {
    fn of(d: &LmiData, blocks: &[Block], x: &[f64], scales: &Scales, rd: &mut [f64]) -> Self {
        rd.copy_from_slice(&d.c);
        for b in blocks {
            for (i, fi) in &b.vars {
                rd[*i] -= dot_entries(fi, &b.z);
            }
        }
        let pres = blocks
            .iter()
            .map(|b| b.r.norm_squared())
            .sum::<f64>()
            .sqrt();
        Self {
            gap: blocks.iter().map(|b| b.s.dot(&b.z)).sum(),
            pobj: d.c.iter().zip(x).map(|(c, x)| c * x).sum(),
            pres: pres / scales.f0,
            dres: rd.iter().map(|r| r * r).sum::<f64>().sqrt() / scales.c,
        }
    }
}

/// One Newton direction for the target `sigma_mu` (the predictor's, or the step's with the
/// predictor's second-order term) into every block and `dx`, and its primal and dual step
/// lengths, `STEP` of the way to the boundary and at most 1.
fn direction(
    blocks: &mut [Block],
    schur: &mut Schur,
    rd: &[f64],
    rhs: &mut [f64],
    dx: &mut [f64],
    sigma_mu: f64,
    predictor: bool,
) -> (f64, f64) {
    for (r, d) in rhs.iter_mut().zip(rd) {
        *r = -d;
    }
    for b in blocks.iter_mut() {
        b.target(sigma_mu, !predictor);
        for (i, fi) in &b.vars {
            rhs[*i] += dot_entries(fi, &b.t3);
        }
    }
    schur.solve(rhs, dx);
    let (mut ap, mut ad) = (FULL, FULL);
    for b in blocks.iter_mut() {
        b.directions(dx, predictor);
        let (p, q) = b.steps(predictor);
        ap = ap.min(p);
        ad = ad.min(q);
    }
    let take = |a: f64| (STEP * a).min(1.0);
    (take(ap), take(ad))
}

/// Whether the dual iterate, scaled to `<F0, Z> = -1`, has `|<F_i, Z>| <= INFEASIBLE` for
/// every `i` (with `<F_i, Z> = c_i - rd_i` from the dual residual `rd`): then any feasible `x`
/// has `1 <= sum_i x_i <F_i, Z>`, so `||x||_1 >= 1 / INFEASIBLE`.
fn infeasibility_certified(d: &LmiData, blocks: &[Block], rd: &[f64]) -> bool {
    let dual_obj: f64 = blocks.iter().map(|b| b.f0.dot(&b.z)).sum();
    if dual_obj.is_nan() || dual_obj >= 0.0 {
        return false;
    }
    d.c.iter()
        .zip(rd)
        .all(|(c, r)| (c - r).abs() <= INFEASIBLE * -dual_obj)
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

    fn sq(n: usize, v: &[f64]) -> Sq {
        Sq { n, a: v.to_vec() }
    }

    #[test]
    fn small_kernels_by_hand() {
        // [[4, 2], [2, 3]] = L L' with L = [[2, 0], [1, sqrt 2]]; its inverse is
        // [[3, -2], [-2, 4]] / 8.
        let a = sq(2, &[4.0, 2.0, 2.0, 3.0]);
        let mut l = Sq::zeros(2);
        assert!(cholesky(&a, &mut l));
        let want = [2.0, 0.0, 1.0, 2f64.sqrt()];
        assert!(l.a.iter().zip(want).all(|(x, y)| (x - y).abs() < 1e-15));
        let (mut inv, mut tmp) = (Sq::zeros(2), Sq::zeros(2));
        cholesky_inverse(&l, &mut inv, &mut tmp);
        let want = [0.375, -0.25, -0.25, 0.5];
        assert!(inv.a.iter().zip(want).all(|(x, y)| (x - y).abs() < 1e-15));
        let mut prod = Sq::zeros(2);
        mul(&a, &inv, &mut prod);
        assert!(prod
            .a
            .iter()
            .zip([1.0, 0.0, 0.0, 1.0])
            .all(|(x, y)| (x - y).abs() < 1e-15));
        // Not positive definite.
        assert!(!cholesky(&sq(2, &[1.0, 2.0, 2.0, 1.0]), &mut l));
    }

    #[test]
    fn the_smallest_eigenvalue_matches_a_full_decomposition() {
        // Seeded symmetric matrices of sizes 1 to 12 against nalgebra's eigenvalues.
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for n in 1..=12 {
            for _ in 0..20 {
                let mut m = DMatrix::<f64>::zeros(n, n);
                for i in 0..n {
                    for j in i..n {
                        let v = 10.0 * next();
                        m[(i, j)] = v;
                        m[(j, i)] = v;
                    }
                }
                let want = m.symmetric_eigenvalues().min();
                let mut w = Sq::zeros(n);
                for i in 0..n {
                    for j in 0..n {
                        w.a[i * n + j] = m[(i, j)];
                    }
                }
                let mut buf: [Vec<f64>; 4] = std::array::from_fn(|_| vec![0.0; n]);
                let [d, e, v, p] = &mut buf;
                tridiagonalise(&mut w, d, e, v, p);
                let floor = want + 0.5;
                let got = smallest_eigenvalue_below(d, e, floor, 1e-9).unwrap();
                assert!(got <= want + 1e-12, "n = {n}: {got} above {want}");
                assert!(got >= want - 1e-8 * want.abs(), "n = {n}: {got} vs {want}");
                assert_eq!(smallest_eigenvalue_below(d, e, want - 0.1, 1e-9), None);
            }
        }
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
                DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&[
                    1.0, 1.0, 0.0, 0.0,
                ])),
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

    /// Non-finite data ends the solve as failed, without a panic and without a solved point.
    #[test]
    fn non_finite_data_fails_cleanly() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let d = LmiData {
                c: vec![1.0],
                f0: vec![DMatrix::from_row_slice(2, 2, &[0.0, bad, bad, 0.0])],
                f: vec![vec![(0, dense_to_entries(&DMatrix::identity(2, 2)))]],
            };
            let r = solve(&d, 1e-9, 50);
            assert_eq!(r.status, IpmStatus::Failed, "{bad}: {r:?}");
            let d = LmiData {
                c: vec![bad],
                f0: vec![DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, 0.0])],
                f: vec![vec![(0, dense_to_entries(&DMatrix::identity(2, 2)))]],
            };
            assert_ne!(solve(&d, 1e-9, 50).status, IpmStatus::Solved, "c = {bad}");
        }
    }

    /// `min x` subject to `[[x, 1], [1, -1]] >= 0` has no feasible point: certified.
    #[test]
    fn an_infeasible_problem_is_certified() {
        let d = LmiData {
            c: vec![1.0],
            f0: vec![DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, -1.0])],
            f: vec![vec![(0, vec![(0, 0, 1.0)])]],
        };
        let r = solve(&d, 1e-9, 60);
        assert_eq!(r.status, IpmStatus::Infeasible, "{r:?}");
    }
}
