//! A small helper for linear matrix inequalities over clarabel's PSD triangle cone.
//!
//! Variables are scalars, symmetric matrices and full matrices. Expressions are affine matrices
//! `M0 + sum_k x_k M_k` built from variables, constants, products with constant matrices and
//! transposes; an LMI is a symmetric block matrix of such expressions, constrained `>= margin I`.
//! The objective is linear. [`LmiProblem::solve`] turns it into clarabel's standard form
//! `min c^T x  s.t.  b - A x = s in K` with one PSD triangle cone per LMI:
//!
//! - clarabel's `svec` lists the upper triangle column by column, `(0,0), (0,1), (1,1), (0,2), ...`,
//!   with off-diagonal entries multiplied by `sqrt(2)` (so `<svec X, svec Y> = tr(XY)`);
//! - `b = svec(M0 - margin I)` and column `k` of `A` is `-svec(M_k)`.
//!
//! Every solution carries the minimum eigenvalue of each LMI evaluated at it, so callers (and
//! tests) can check feasibility independently of the solver's own status.

use crate::math::ipm::Workspace;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::DMatrix;
use thiserror::Error;

/// Errors in building an LMI problem (solver outcomes are [`LmiStatus`], not errors).
#[derive(Debug, Error, PartialEq)]
pub enum LmiError {
    /// Two expressions that must have matching sizes do not.
    #[error("size mismatch: {0}")]
    Size(String),
    /// A block matrix whose diagonal blocks are not symmetric expressions.
    #[error("LMI {0} is not symmetric")]
    NotSymmetric(usize),
    /// A constant that is NaN or infinite.
    #[error("non-finite data in {0}")]
    NonFinite(String),
    /// clarabel refused the problem data or settings.
    #[error("solver setup failed: {0}")]
    Setup(String),
}

/// A scalar decision variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScalarVar(usize);

/// A symmetric `n x n` matrix variable: `n (n + 1) / 2` scalars, upper triangle column by column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SymVar {
    first: usize,
    n: usize,
}

/// A full `rows x cols` matrix variable: `rows * cols` scalars, column-major.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MatVar {
    first: usize,
    rows: usize,
    cols: usize,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Term {
    var: usize,
    row: usize,
    col: usize,
    coef: f64,
}

/// An affine matrix expression `M0 + sum_k x_k M_k`, stored as a dense constant and sparse terms.
#[derive(Debug, Clone, PartialEq)]
pub struct Affine {
    rows: usize,
    cols: usize,
    constant: DMatrix<f64>,
    terms: Vec<Term>,
}

impl Affine {
    /// A constant expression.
    pub fn constant(m: DMatrix<f64>) -> Self {
        Self {
            rows: m.nrows(),
            cols: m.ncols(),
            constant: m,
            terms: Vec::new(),
        }
    }

    /// The zero expression of a size.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self::constant(DMatrix::zeros(rows, cols))
    }

    /// `(rows, cols)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// `M * self` for a constant `M`.
    pub fn lmul(&self, m: &DMatrix<f64>) -> Result<Self, LmiError> {
        if m.ncols() != self.rows {
            return Err(LmiError::Size(format!(
                "{}x{} * {}x{}",
                m.nrows(),
                m.ncols(),
                self.rows,
                self.cols
            )));
        }
        let mut terms = Vec::with_capacity(self.terms.len() * m.nrows());
        for t in &self.terms {
            for i in 0..m.nrows() {
                let c = m[(i, t.row)] * t.coef;
                if c != 0.0 {
                    terms.push(Term {
                        var: t.var,
                        row: i,
                        col: t.col,
                        coef: c,
                    });
                }
            }
        }
        Ok(Self {
            rows: m.nrows(),
            cols: self.cols,
            constant: m * &self.constant,
            terms,
        })
    }

    /// `self * M` for a constant `M`.
    pub fn rmul(&self, m: &DMatrix<f64>) -> Result<Self, LmiError> {
        Ok(self.transpose().lmul(&m.transpose())?.transpose())
    }

    /// The transpose.
    pub fn transpose(&self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            constant: self.constant.transpose(),
            terms: self
                .terms
                .iter()
                .map(|t| Term {
                    row: t.col,
                    col: t.row,
                    ..*t
                })
                .collect(),
        }
    }

    /// `self + other`.
    pub fn add(&self, other: &Self) -> Result<Self, LmiError> {
        if self.shape() != other.shape() {
            return Err(LmiError::Size(format!(
                "{:?} + {:?}",
                self.shape(),
                other.shape()
            )));
        }
        let mut terms = self.terms.clone();
        terms.extend_from_slice(&other.terms);
        Ok(Self {
            rows: self.rows,
            cols: self.cols,
            constant: &self.constant + &other.constant,
            terms,
        })
    }

    /// `s * self` for a constant scalar.
    pub fn scale(&self, s: f64) -> Self {
        Self {
            rows: self.rows,
            cols: self.cols,
            constant: &self.constant * s,
            terms: self
                .terms
                .iter()
                .map(|t| Term {
                    coef: t.coef * s,
                    ..*t
                })
                .collect(),
        }
    }

    /// The value at `x`.
    pub fn eval(&self, x: &[f64]) -> DMatrix<f64> {
        let mut m = self.constant.clone();
        for t in &self.terms {
            m[(t.row, t.col)] += t.coef * x[t.var];
        }
        m
    }
}

impl ScalarVar {
    /// `x I_n`.
    pub fn times_identity(self, n: usize) -> Affine {
        let terms = (0..n)
            .map(|i| Term {
                var: self.0,
                row: i,
                col: i,
                coef: 1.0,
            })
            .collect();
        Affine {
            rows: n,
            cols: n,
            constant: DMatrix::zeros(n, n),
            terms,
        }
    }
}

impl SymVar {
    /// The variable as an expression.
    pub fn expr(self) -> Affine {
        let n = self.n;
        let mut terms = Vec::with_capacity(n * n);
        let mut k = self.first;
        for j in 0..n {
            for i in 0..=j {
                terms.push(Term {
                    var: k,
                    row: i,
                    col: j,
                    coef: 1.0,
                });
                if i != j {
                    terms.push(Term {
                        var: k,
                        row: j,
                        col: i,
                        coef: 1.0,
                    });
                }
                k += 1;
            }
        }
        Affine {
            rows: n,
            cols: n,
            constant: DMatrix::zeros(n, n),
            terms,
        }
    }

    /// Side length `n`.
    pub fn size(self) -> usize {
        self.n
    }
}

impl MatVar {
    /// The variable as an expression.
    pub fn expr(self) -> Affine {
        let mut terms = Vec::with_capacity(self.rows * self.cols);
        for j in 0..self.cols {
            for i in 0..self.rows {
                terms.push(Term {
                    var: self.first + j * self.rows + i,
                    row: i,
                    col: j,
                    coef: 1.0,
                });
            }
        }
        Affine {
            rows: self.rows,
            cols: self.cols,
            constant: DMatrix::zeros(self.rows, self.cols),
            terms,
        }
    }
}

/// Length of `svec` of an `n x n` symmetric matrix.
pub fn svec_len(n: usize) -> usize {
    n * (n + 1) / 2
}

/// clarabel's `svec`: upper triangle column by column, off-diagonals times `sqrt(2)`.
pub fn svec(m: &DMatrix<f64>) -> Vec<f64> {
    let n = m.nrows();
    let mut v = Vec::with_capacity(svec_len(n));
    for j in 0..n {
        for i in 0..=j {
            v.push(if i == j {
                m[(i, j)]
            } else {
                m[(i, j)] * std::f64::consts::SQRT_2
            });
        }
    }
    v
}

/// Index of entry `(i, j)`, `i <= j`, in `svec`.
fn svec_index(i: usize, j: usize) -> usize {
    j * (j + 1) / 2 + i
}

/// One constraint `M(x) >= margin I`, with `M` symmetric.
#[derive(Debug, Clone)]
struct Lmi {
    m: Affine,
    margin: f64,
}

/// Outcome of a solve, mapped from clarabel's status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LmiStatus {
    /// Solved to the requested accuracy.
    Solved,
    /// Solved to reduced accuracy: accept only after checking the eigenvalues.
    AlmostSolved,
    /// A (possibly reduced-accuracy) certificate of primal or dual infeasibility.
    Infeasible,
    /// Iteration or time limit.
    MaxIterations,
    /// Numerical error in the solver (infeasible problems often end here).
    NumericalError,
    /// Lack of progress (infeasible problems often end here too).
    InsufficientProgress,
}

impl From<SolverStatus> for LmiStatus {
    fn from(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Solved => Self::Solved,
            SolverStatus::AlmostSolved => Self::AlmostSolved,
            SolverStatus::PrimalInfeasible
            | SolverStatus::DualInfeasible
            | SolverStatus::AlmostPrimalInfeasible
            | SolverStatus::AlmostDualInfeasible => Self::Infeasible,
            SolverStatus::MaxIterations | SolverStatus::MaxTime => Self::MaxIterations,
            SolverStatus::InsufficientProgress => Self::InsufficientProgress,
            SolverStatus::Unsolved
            | SolverStatus::NumericalError
            | SolverStatus::CallbackTerminated => Self::NumericalError,
        }
    }
}

/// A solve's result: status, primal point, and the minimum eigenvalue of every LMI at that point.
#[derive(Debug, Clone)]
pub struct LmiSolution {
    /// Mapped solver status.
    pub status: LmiStatus,
    /// Primal point (all scalars).
    pub x: Vec<f64>,
    /// Objective value `c^T x`.
    pub objective: f64,
    /// Interior-point iterations.
    pub iterations: u32,
    /// `lambda_min(M_i(x))` for each LMI `i`, in the order added (without the margin).
    pub min_eigenvalues: Vec<f64>,
    /// The dense method was asked but could not certify its point (it stalled short of a
    /// closed gap, or stopped): clarabel solved the problem instead.
    pub dense_fallback: bool,
}

impl LmiSolution {
    /// Value of a scalar variable.
    pub fn scalar(&self, v: ScalarVar) -> f64 {
        self.x[v.0]
    }

    /// Value of a symmetric matrix variable.
    pub fn symmetric(&self, v: SymVar) -> DMatrix<f64> {
        v.expr().eval(&self.x)
    }

    /// Value of a full matrix variable.
    pub fn matrix(&self, v: MatVar) -> DMatrix<f64> {
        v.expr().eval(&self.x)
    }

    /// True if every LMI holds at the point to within `tol` (`lambda_min >= -tol`).
    pub fn satisfies(&self, tol: f64) -> bool {
        self.x.iter().all(|v| v.is_finite()) && self.min_eigenvalues.iter().all(|&e| e >= -tol)
    }

    /// Accepted as a usable solution: `Solved`, or `AlmostSolved` with every LMI checked to `tol`.
    pub fn usable(&self, tol: f64) -> bool {
        match self.status {
            LmiStatus::Solved => self.x.iter().all(|v| v.is_finite()),
            LmiStatus::AlmostSolved => self.satisfies(tol),
            _ => false,
        }
    }
}

/// Solver settings used for every LMI solve (docs/performance.md gives the measurements).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverSettings {
    /// Gap and feasibility tolerances.
    pub tolerance: f64,
    /// Iteration cap.
    pub max_iter: u32,
    /// clarabel's equilibration (off in the tuned preset).
    pub equilibrate: bool,
    /// Chordal decomposition clique merging: `false` = "none" (tuned), `true` = clarabel's default.
    pub merge_cliques: bool,
    /// Chordal decomposition of the PSD cones (clarabel's default: on).
    pub chordal: bool,
    /// Which solver.
    pub backend: Backend,
}

/// The solver behind [`LmiProblem::solve`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// clarabel's interior-point method (sparse, chordal decomposition).
    #[default]
    Clarabel,
    /// The dense primal-dual method of [`crate::math::ipm`], for small problems.
    Dense,
}

impl SolverSettings {
    /// The tuned preset: chordal decomposition on without merging, no equilibration, tolerances
    /// 1e-7, qdldl with iterative refinement.
    pub fn tuned() -> Self {
        Self {
            tolerance: 1e-7,
            max_iter: 100,
            equilibrate: false,
            merge_cliques: false,
            chordal: true,
            backend: Backend::Clarabel,
        }
    }

    /// clarabel's own defaults (for comparison in the benchmark).
    pub fn clarabel_default() -> Self {
        Self {
            tolerance: 1e-8,
            max_iter: 200,
            equilibrate: true,
            merge_cliques: true,
            chordal: true,
            backend: Backend::Clarabel,
        }
    }

    fn to_clarabel(self) -> DefaultSettings<f64> {
        DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(self.max_iter)
            .tol_gap_abs(self.tolerance)
            .tol_gap_rel(self.tolerance)
            .tol_feas(self.tolerance)
            .equilibrate_enable(self.equilibrate)
            .chordal_decomposition_enable(self.chordal)
            .chordal_decomposition_merge_method(
                if self.merge_cliques {
                    "clique_graph"
                } else {
                    "none"
                }
                .into(),
            )
            .direct_solve_method("qdldl".into())
            .iterative_refinement_enable(true)
            .max_threads(1)
            .build()
            .expect("static clarabel settings are valid")
    }
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self::tuned()
    }
}

/// An LMI problem: variables, a linear objective, LMIs.
#[derive(Debug, Clone, Default)]
pub struct LmiProblem {
    n_vars: usize,
    objective: Vec<f64>,
    lmis: Vec<Lmi>,
}

impl LmiProblem {
    /// An empty problem.
    pub fn new() -> Self {
        Self::default()
    }

    fn alloc(&mut self, k: usize) -> usize {
        let first = self.n_vars;
        self.n_vars += k;
        self.objective.resize(self.n_vars, 0.0);
        first
    }

    /// Adds a scalar variable.
    pub fn scalar(&mut self) -> ScalarVar {
        ScalarVar(self.alloc(1))
    }

    /// Adds a symmetric `n x n` matrix variable.
    pub fn symmetric(&mut self, n: usize) -> SymVar {
        SymVar {
            first: self.alloc(svec_len(n)),
            n,
        }
    }

    /// Adds a full `rows x cols` matrix variable.
    pub fn matrix(&mut self, rows: usize, cols: usize) -> MatVar {
        MatVar {
            first: self.alloc(rows * cols),
            rows,
            cols,
        }
    }

    /// Number of scalar unknowns.
    pub fn n_vars(&self) -> usize {
        self.n_vars
    }

    /// Number of LMIs added.
    pub fn n_lmis(&self) -> usize {
        self.lmis.len()
    }

    /// Adds `coef * v` to the objective (minimised).
    pub fn minimize_scalar(&mut self, v: ScalarVar, coef: f64) {
        self.objective[v.0] += coef;
    }

    /// Adds `coef * v[j][j]` to the objective.
    pub fn minimize_diagonal(&mut self, v: SymVar, j: usize, coef: f64) {
        self.objective[v.first + svec_index(j, j)] += coef;
    }

    /// Adds `coef * trace(v)` to the objective.
    pub fn minimize_trace(&mut self, v: SymVar, coef: f64) {
        for j in 0..v.n {
            self.objective[v.first + svec_index(j, j)] += coef;
        }
    }

    /// Adds the constraint `M >= margin I` for a symmetric block matrix given by its upper
    /// triangle: `blocks[i][j]` for `j >= i` (entries below the diagonal are ignored; `None` is a
    /// zero block). Diagonal blocks must be present and square; the assembled matrix must be
    /// symmetric.
    pub fn add_lmi(
        &mut self,
        blocks: &[Vec<Option<Affine>>],
        margin: f64,
    ) -> Result<usize, LmiError> {
        let k = blocks.len();
        let mut sizes = Vec::with_capacity(k);
        for (i, row) in blocks.iter().enumerate() {
            if row.len() != k {
                return Err(LmiError::Size(format!(
                    "block row {i} has {} blocks, expected {k}",
                    row.len()
                )));
            }
            let d = row[i]
                .as_ref()
                .ok_or_else(|| LmiError::Size(format!("diagonal block {i} missing")))?;
            if d.rows != d.cols {
                return Err(LmiError::Size(format!(
                    "diagonal block {i} is {}x{}",
                    d.rows, d.cols
                )));
            }
            sizes.push(d.rows);
        }
        let offsets: Vec<usize> = sizes
            .iter()
            .scan(0, |acc, s| Some(std::mem::replace(acc, *acc + s)))
            .collect();
        let n: usize = sizes.iter().sum();
        let mut m = Affine::zeros(n, n);
        for i in 0..k {
            for j in i..k {
                let Some(b) = &blocks[i][j] else { continue };
                if b.shape() != (sizes[i], sizes[j]) {
                    return Err(LmiError::Size(format!(
                        "block ({i},{j}) is {:?}, expected {:?}",
                        b.shape(),
                        (sizes[i], sizes[j])
                    )));
                }
                let place = |m: &mut Affine, e: &Affine, r0: usize, c0: usize| {
                    m.constant
                        .view_mut((r0, c0), e.shape())
                        .copy_from(&e.constant);
                    m.terms.extend(e.terms.iter().map(|t| Term {
                        row: t.row + r0,
                        col: t.col + c0,
                        ..*t
                    }));
                };
                place(&mut m, b, offsets[i], offsets[j]);
                if i != j {
                    place(&mut m, &b.transpose(), offsets[j], offsets[i]);
                }
            }
        }
        self.add_matrix_lmi(m, margin)
    }

    /// Adds `m >= margin I` for one symmetric affine expression; returns the LMI's index.
    pub fn add_matrix_lmi(&mut self, m: Affine, margin: f64) -> Result<usize, LmiError> {
        let idx = self.lmis.len();
        if m.rows != m.cols {
            return Err(LmiError::Size(format!(
                "LMI {idx} is {}x{}",
                m.rows, m.cols
            )));
        }
        if !m.constant.iter().all(|v| v.is_finite()) || !m.terms.iter().all(|t| t.coef.is_finite())
        {
            return Err(LmiError::NonFinite(format!("LMI {idx}")));
        }
        if let Some(t) = m.terms.iter().find(|t| t.var >= self.n_vars) {
            return Err(LmiError::Size(format!(
                "LMI {idx} uses variable {} of {}",
                t.var, self.n_vars
            )));
        }
        // Symmetry: the constant and, per variable, the coefficient matrix.
        let sym_tol = 1e-12;
        if (&m.constant - m.constant.transpose()).amax() > sym_tol * (1.0 + m.constant.amax()) {
            return Err(LmiError::NotSymmetric(idx));
        }
        let mut coeff = vec![0.0; self.n_vars * m.rows * m.rows];
        let at = |v: usize, r: usize, c: usize| (v * m.rows + c) * m.rows + r;
        for t in &m.terms {
            coeff[at(t.var, t.row, t.col)] += t.coef;
        }
        for t in &m.terms {
            if (coeff[at(t.var, t.row, t.col)] - coeff[at(t.var, t.col, t.row)]).abs() > sym_tol {
                return Err(LmiError::NotSymmetric(idx));
            }
        }
        self.lmis.push(Lmi { m, margin });
        Ok(idx)
    }

    /// Minimum eigenvalue of every LMI at `x` (without the margin).
    pub fn min_eigenvalues(&self, x: &[f64]) -> Vec<f64> {
        self.lmis
            .iter()
            .map(|l| {
                let v = l.m.eval(x);
                if v.iter().all(|e| e.is_finite()) {
                    v.symmetric_eigenvalues().min()
                } else {
                    f64::NEG_INFINITY
                }
            })
            .collect()
    }

    /// The problem as blocks for [`crate::math::ipm`]: `F0 = M0 - margin I` and the nonzeros
    /// of every variable's coefficient matrix, per LMI.
    pub fn dense_data(&self) -> crate::math::ipm::LmiData {
        let mut f0 = Vec::with_capacity(self.lmis.len());
        let mut f = Vec::with_capacity(self.lmis.len());
        for l in &self.lmis {
            let n = l.m.rows;
            f0.push(&l.m.constant - DMatrix::identity(n, n) * l.margin);
            let mut by_var: Vec<Vec<(usize, usize, f64)>> = vec![Vec::new(); self.n_vars];
            for t in &l.m.terms {
                let entries = &mut by_var[t.var];
                match entries.iter_mut().find(|e| (e.0, e.1) == (t.row, t.col)) {
                    Some(e) => e.2 += t.coef,
                    None => entries.push((t.row, t.col, t.coef)),
                }
            }
            f.push(
                by_var
                    .into_iter()
                    .enumerate()
                    .filter(|(_, e)| e.iter().any(|x| x.2 != 0.0))
                    .collect(),
            );
        }
        crate::math::ipm::LmiData {
            c: self.objective.clone(),
            f0,
            f,
        }
    }

    /// Solves with the dense method in `ws`; a converged point counts as solved only if every
    /// LMI holds at it.
    /// The dense method, trusted only where it certifies its answer: a point with the primal
    /// residual and the whole gap closed (`<S, Z>` and what the dual residual lets through)
    /// and every LMI holding, or a certificate of infeasibility. Anything else (a stall short
    /// of the gap, the iteration limit, a failure) is handed to clarabel, and said so
    /// ([`LmiSolution::dense_fallback`]): the answer is then clarabel's.
    fn solve_dense(
        &self,
        settings: &SolverSettings,
        ws: &mut Workspace,
    ) -> Result<LmiSolution, LmiError> {
        use crate::math::ipm::IpmStatus;
        let r = ws.solve(
            &self.dense_data(),
            settings.tolerance * 0.1,
            settings.max_iter,
        );
        let min_eigenvalues = self.min_eigenvalues(&r.x);
        let holds = self
            .lmis
            .iter()
            .zip(&min_eigenvalues)
            .all(|(l, &e)| e >= l.margin * (1.0 - 1e-3));
        let status = match r.status {
            IpmStatus::Solved if holds => LmiStatus::Solved,
            IpmStatus::Infeasible => LmiStatus::Infeasible,
            _ => {
                // At the dense method's own tolerance (a tenth of the settings').
                let tight = SolverSettings {
                    tolerance: settings.tolerance * 0.1,
                    ..*settings
                };
                let mut sol = self.solve_clarabel(&tight)?;
                sol.iterations += r.iterations;
                sol.dense_fallback = true;
                return Ok(sol);
            }
        };
        Ok(LmiSolution {
            status,
            objective: self.objective.iter().zip(&r.x).map(|(c, v)| c * v).sum(),
            iterations: r.iterations,
            min_eigenvalues,
            x: r.x,
            dense_fallback: false,
        })
    }

    /// Builds the solver's data and solves.
    pub fn solve(&self, settings: &SolverSettings) -> Result<LmiSolution, LmiError> {
        self.solve_in(settings, &mut Workspace::default())
    }

    /// [`LmiProblem::solve`], the dense method in the work space `ws` (kept between solves of
    /// problems of one shape; clarabel builds its own every time).
    pub fn solve_in(
        &self,
        settings: &SolverSettings,
        ws: &mut Workspace,
    ) -> Result<LmiSolution, LmiError> {
        match settings.backend {
            Backend::Dense => self.solve_dense(settings, ws),
            Backend::Clarabel => self.solve_clarabel(settings),
        }
    }

    /// The problem through clarabel's PSD cones.
    fn solve_clarabel(&self, settings: &SolverSettings) -> Result<LmiSolution, LmiError> {
        // The reference LAPACK and this process's own math functions, on every CPU.
        crate::math::numerics::ensure_linked();
        let rows: usize = self.lmis.iter().map(|l| svec_len(l.m.rows)).sum();
        let mut b = Vec::with_capacity(rows);
        let mut cones = Vec::with_capacity(self.lmis.len());
        // Triplets of A, accumulated per (row, var): duplicates from several terms add up.
        let mut triplets: Vec<(usize, usize, f64)> = Vec::new();
        let mut row0 = 0;
        for l in &self.lmis {
            let n = l.m.rows;
            let mut m0 = l.m.constant.clone();
            for i in 0..n {
                m0[(i, i)] -= l.margin;
            }
            b.extend(svec(&m0));
            for t in &l.m.terms {
                // Only the upper triangle enters svec; the lower mirror is implied by symmetry.
                if t.row <= t.col {
                    let s = if t.row == t.col {
                        1.0
                    } else {
                        std::f64::consts::SQRT_2
                    };
                    triplets.push((row0 + svec_index(t.row, t.col), t.var, -t.coef * s));
                }
            }
            cones.push(SupportedConeT::PSDTriangleConeT(n));
            row0 += svec_len(n);
        }
        let a = csc_from_triplets(rows, self.n_vars, triplets);
        let p = CscMatrix::<f64>::zeros((self.n_vars, self.n_vars));
        let mut solver =
            DefaultSolver::new(&p, &self.objective, &a, &b, &cones, settings.to_clarabel())
                .map_err(|e| LmiError::Setup(format!("{e:?}")))?;
        solver.solve();
        let sol = &solver.solution;
        let x = sol.x.clone();
        Ok(LmiSolution {
            status: sol.status.into(),
            objective: self.objective.iter().zip(&x).map(|(c, v)| c * v).sum(),
            iterations: sol.iterations,
            min_eigenvalues: self.min_eigenvalues(&x),
            x,
            dense_fallback: false,
        })
    }
}

/// Compressed sparse column matrix from `(row, col, value)` triplets; duplicates are summed and
/// exact zeros dropped.
fn csc_from_triplets(m: usize, n: usize, mut t: Vec<(usize, usize, f64)>) -> CscMatrix<f64> {
    t.sort_by_key(|&(r, c, _)| (c, r));
    let mut colptr = vec![0usize; n + 1];
    let mut rowval = Vec::with_capacity(t.len());
    let mut nzval: Vec<f64> = Vec::with_capacity(t.len());
    let mut last: Option<(usize, usize)> = None;
    for (r, c, v) in t {
        if last == Some((r, c)) {
            *nzval.last_mut().expect("a previous entry exists") += v;
        } else {
            rowval.push(r);
            nzval.push(v);
            colptr[c + 1] += 1;
            last = Some((r, c));
        }
    }
    for c in 0..n {
        colptr[c + 1] += colptr[c];
    }
    let mut a = CscMatrix::new(m, n, colptr, rowval, nzval);
    a.dropzeros();
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dm(r: usize, c: usize, v: &[f64]) -> DMatrix<f64> {
        DMatrix::from_row_slice(r, c, v)
    }

    #[test]
    fn svec_matches_clarabel_convention() {
        // [[1, 2, 4], [2, 3, 5], [4, 5, 6]]: upper triangle by columns: (0,0)=1, (0,1)=2, (1,1)=3,
        // (0,2)=4, (1,2)=5, (2,2)=6, off-diagonals times sqrt 2.
        let m = dm(3, 3, &[1.0, 2.0, 4.0, 2.0, 3.0, 5.0, 4.0, 5.0, 6.0]);
        let r2 = std::f64::consts::SQRT_2;
        assert_eq!(svec(&m), vec![1.0, 2.0 * r2, 3.0, 4.0 * r2, 5.0 * r2, 6.0]);
        // <svec X, svec Y> = tr(X Y).
        let y = dm(3, 3, &[2.0, -1.0, 0.5, -1.0, 1.0, 0.0, 0.5, 0.0, 3.0]);
        let dot: f64 = svec(&m).iter().zip(svec(&y)).map(|(a, b)| a * b).sum();
        assert!((dot - (&m * &y).trace()).abs() < 1e-12);
        assert_eq!(svec_index(1, 2), 4);
    }

    #[test]
    fn affine_products_and_transpose() {
        let mut p = LmiProblem::new();
        let a = p.symmetric(2);
        let c = p.matrix(1, 2);
        // x = [a00, a01, a11, c00, c01]
        let x = [1.0, 2.0, 3.0, 5.0, 7.0];
        let am = dm(2, 2, &[1.0, 2.0, 2.0, 3.0]);
        let m = dm(2, 2, &[0.0, 1.0, -1.0, 4.0]);
        assert_eq!(a.expr().eval(&x), am);
        assert_eq!(a.expr().lmul(&m).unwrap().eval(&x), &m * &am);
        assert_eq!(a.expr().rmul(&m).unwrap().eval(&x), &am * &m);
        assert_eq!(c.expr().eval(&x), dm(1, 2, &[5.0, 7.0]));
        assert_eq!(c.expr().transpose().eval(&x), dm(2, 1, &[5.0, 7.0]));
        assert!(a.expr().lmul(&dm(3, 3, &[0.0; 9])).is_err());
    }

    /// min t s.t. [[t, 1], [1, t]] >= 0 has optimum t = 1 (eigenvalues t +- 1).
    #[test]
    fn known_analytic_optimum_scalar() {
        let mut p = LmiProblem::new();
        let t = p.scalar();
        p.minimize_scalar(t, 1.0);
        let one = Affine::constant(dm(1, 1, &[1.0]));
        p.add_lmi(
            &[
                vec![Some(t.times_identity(1)), Some(one)],
                vec![None, Some(t.times_identity(1))],
            ],
            0.0,
        )
        .unwrap();
        let s = p.solve(&SolverSettings::tuned()).unwrap();
        assert_eq!(s.status, LmiStatus::Solved);
        assert!((s.scalar(t) - 1.0).abs() < 1e-6, "{}", s.scalar(t));
        // The optimum is on the boundary; an interior-point point may sit ~1e-7 outside.
        assert!(s.satisfies(1e-6), "{:?} {:?}", s.x, s.min_eigenvalues);
    }

    /// min tr(X) s.t. X >= M has optimum X = M when M is PSD... and for an indefinite M the
    /// optimum is the positive part: tr = sum of positive eigenvalues of M. Here M has
    /// eigenvalues 3 and -1 ([[1, 2], [2, 1]]), so the optimal trace is 3.
    #[test]
    fn known_analytic_optimum_matrix() {
        let mut p = LmiProblem::new();
        let x = p.symmetric(2);
        p.minimize_trace(x, 1.0);
        let m = dm(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        p.add_matrix_lmi(x.expr().add(&Affine::constant(-m.clone())).unwrap(), 0.0)
            .unwrap();
        p.add_matrix_lmi(x.expr(), 0.0).unwrap();
        let s = p.solve(&SolverSettings::tuned()).unwrap();
        assert_eq!(s.status, LmiStatus::Solved);
        assert!((s.objective - 3.0).abs() < 1e-5, "{}", s.objective);
        let xv = s.symmetric(x);
        assert!((&xv - &m).symmetric_eigenvalues().min() >= -1e-6);
        assert!(s.satisfies(1e-7));
    }

    /// Discrete Lyapunov: find P >= I with P - A^T P A >= I.
    fn lyapunov(a: DMatrix<f64>) -> (LmiSolution, DMatrix<f64>) {
        let mut p = LmiProblem::new();
        let pv = p.symmetric(2);
        p.minimize_trace(pv, 1.0);
        let at_p_a = pv.expr().lmul(&a.transpose()).unwrap().rmul(&a).unwrap();
        let lhs = pv.expr().add(&at_p_a.scale(-1.0)).unwrap();
        p.add_matrix_lmi(lhs, 1.0).unwrap();
        p.add_matrix_lmi(pv.expr(), 1.0).unwrap();
        let s = p.solve(&SolverSettings::tuned()).unwrap();
        let pm = s.symmetric(pv);
        (s, pm)
    }

    #[test]
    fn lyapunov_feasible_for_stable_matrix() {
        let a = dm(2, 2, &[0.5, 0.4, -0.3, 0.6]); // eigenvalues 0.55 +- 0.345i, |.| = 0.65
        let (s, pm) = lyapunov(a.clone());
        assert_eq!(s.status, LmiStatus::Solved);
        // Checked by eigenvalues, independently of the solver.
        assert!(pm.clone().symmetric_eigenvalues().min() >= 1.0 - 1e-6);
        let decrease = &pm - a.transpose() * &pm * &a;
        assert!(decrease.symmetric_eigenvalues().min() >= 1.0 - 1e-6);
        assert!(s.min_eigenvalues.iter().all(|&e| e >= 1.0 - 1e-6));
    }

    #[test]
    fn lyapunov_infeasible_for_unstable_matrix() {
        let a = dm(2, 2, &[1.1, 0.0, 0.3, 0.5]); // eigenvalue 1.1 outside the unit circle
        let (s, _) = lyapunov(a);
        assert_ne!(s.status, LmiStatus::Solved);
        assert!(!s.usable(1e-7));
        // Whatever point came back cannot satisfy both LMIs with their margin of 1.
        assert!(s.min_eigenvalues.iter().any(|&e| e < 1.0 - 1e-6));
    }

    /// `min trace P` subject to `P - A'PA >= I`, `P >= I` (feasible exactly when the spectral
    /// radius of `A` is below 1), with the given backend.
    fn lyapunov_by(a: &DMatrix<f64>, backend: Backend, tolerance: f64) -> LmiSolution {
        let n = a.nrows();
        let mut p = LmiProblem::new();
        let pv = p.symmetric(n);
        p.minimize_trace(pv, 1.0);
        let at_p_a = pv.expr().lmul(&a.transpose()).unwrap().rmul(a).unwrap();
        p.add_matrix_lmi(pv.expr().add(&at_p_a.scale(-1.0)).unwrap(), 1.0)
            .unwrap();
        p.add_matrix_lmi(pv.expr(), 1.0).unwrap();
        let settings = SolverSettings {
            backend,
            tolerance,
            ..SolverSettings::tuned()
        };
        p.solve(&settings).unwrap()
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]

        /// The dense solver against clarabel on random Lyapunov problems of size 2 to 4:
        /// the same optimum where the spectral radius is clearly below 1, never solved where
        /// it is clearly above.
        #[test]
        fn the_dense_solver_agrees_with_clarabel_on_lyapunov_problems(
            n in 2usize..=4,
            entries in proptest::collection::vec(-1.0f64..1.0, 16),
            radius in 0.2f64..1.4,
        ) {
            let m = DMatrix::from_fn(n, n, |i, j| entries[i * 4 + j]);
            let rho = m.complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, f64::max);
            proptest::prop_assume!(rho > 1e-3);
            let a = m * (radius / rho);
            let dense = lyapunov_by(&a, Backend::Dense, 1e-7);
            if radius < 0.95 {
                let reference = lyapunov_by(&a, Backend::Clarabel, 1e-10);
                // At 1e-10 clarabel sometimes ends AlmostSolved; its point is still checked.
                proptest::prop_assert!(reference.usable(1e-7), "{:?}", reference.status);
                proptest::prop_assert_eq!(dense.status, LmiStatus::Solved);
                let rel = (dense.objective - reference.objective).abs() / reference.objective;
                proptest::prop_assert!(rel <= 1e-6, "trace {} vs {}", dense.objective, reference.objective);
                proptest::prop_assert!(dense.min_eigenvalues.iter().all(|&e| e >= 0.999));
            } else if radius > 1.05 {
                proptest::prop_assert!(!dense.usable(1e-7), "{:?}", dense.status);
            }
        }
    }

    #[test]
    fn asymmetric_block_is_rejected() {
        let mut p = LmiProblem::new();
        let c = p.matrix(2, 2);
        assert_eq!(
            p.add_matrix_lmi(c.expr(), 0.0),
            Err(LmiError::NotSymmetric(0))
        );
        let bad = Affine::constant(dm(2, 2, &[1.0, f64::NAN, f64::NAN, 1.0]));
        assert!(matches!(
            p.add_matrix_lmi(bad, 0.0),
            Err(LmiError::NonFinite(_))
        ));
    }
}
