//! Policy evaluation: the linear system `(I - γ P_μ) V = r` and its transpose (MATH.md §2–3).
//!
//! `P_μ(s, s') = Σ_a μ(a|s) p(s'|s,a)`. The sparsity pattern of `A = I - γ P_μ` is the union
//! of the successors of each state over its admissible actions, fixed for a compiled model,
//! so it is built once; only the values change with the policy. Two routes solve it:
//!
//! * **sparse LU** (faer): the symbolic factorization (fill-reducing ordering, elimination
//!   structure) is computed once and reused by every numeric refactorization;
//! * **Krylov** (faer's BiCGSTAB, Jacobi-preconditioned, warm-started from the last solution)
//!   for models whose LU would fill in catastrophically (random sparse graphs).
//!
//! [`LinearSolver::Auto`] runs an approximate-minimum-degree analysis of the pattern and
//! picks LU when the predicted factor stays within [`LU_FILL_LIMIT`] times the matrix; past
//! [`AUTO_ANALYSIS_MAX_STATES`] states it picks Krylov without the (costly) analysis.

use crate::compiled::CompiledModel;
use crate::error::{Error, Result};
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::matrix_free::bicgstab::{bicgstab, bicgstab_scratch, BicgParams};
use faer::matrix_free::{IdentityPrecond, InitialGuessStatus, LinOp, Precond};
use faer::sparse::linalg::amd;
use faer::sparse::linalg::lu::{factorize_symbolic_lu, NumericLu, SymbolicLu};
use faer::sparse::{
    SparseColMatRef, SparseRowMatRef, SymbolicSparseColMatRef, SymbolicSparseRowMat,
};
use faer::{ColMut, Conj, MatMut, MatRef, Par};

/// Auto picks LU when the predicted LU factors hold at most this many times `nnz(A)` entries
/// (or fewer than [`LU_SMALL_NNZ`] in all).
pub const LU_FILL_LIMIT: f64 = 12.0;
/// Auto analyses patterns of at most this many states; larger ones go to Krylov directly.
pub const AUTO_ANALYSIS_MAX_STATES: usize = 5_000;
/// Factors this small are always cheap enough for LU.
pub const LU_SMALL_NNZ: f64 = 2.0e5;

/// How policy-evaluation systems are solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LinearSolver {
    /// Decide from the symbolic analysis of the pattern (see the module docs).
    #[default]
    Auto,
    /// faer sparse LU with the symbolic factorization reused.
    SparseLu,
    /// Jacobi-preconditioned BiCGSTAB, warm-started.
    Krylov,
}

/// The route actually used, with the reason [`LinearSolver::Auto`] chose it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearSolverChoice {
    /// `SparseLu` or `Krylov`.
    pub solver: LinearSolver,
    /// Predicted `nnz(L + U) / nnz(A)` from the minimum-degree analysis (`None` if not run:
    /// the route was forced, or the model has more than [`AUTO_ANALYSIS_MAX_STATES`] states).
    pub predicted_fill: Option<f64>,
}

/// Jacobi (diagonal) preconditioner `x ↦ D⁻¹ x`.
#[derive(Debug)]
struct Jacobi<'a> {
    inv_diag: &'a [f64],
}

impl LinOp<f64> for Jacobi<'_> {
    fn apply_scratch(&self, _rhs_ncols: usize, _par: Par) -> StackReq {
        StackReq::EMPTY
    }
    fn nrows(&self) -> usize {
        self.inv_diag.len()
    }
    fn ncols(&self) -> usize {
        self.inv_diag.len()
    }
    fn apply(
        &self,
        mut out: MatMut<'_, f64>,
        rhs: MatRef<'_, f64>,
        _par: Par,
        _stack: &mut MemStack,
    ) {
        for j in 0..rhs.ncols() {
            for (i, d) in self.inv_diag.iter().enumerate() {
                out[(i, j)] = d * rhs[(i, j)];
            }
        }
    }
    fn conj_apply(
        &self,
        out: MatMut<'_, f64>,
        rhs: MatRef<'_, f64>,
        par: Par,
        stack: &mut MemStack,
    ) {
        self.apply(out, rhs, par, stack)
    }
}

impl Precond<f64> for Jacobi<'_> {
    fn apply_in_place_scratch(&self, _rhs_ncols: usize, _par: Par) -> StackReq {
        StackReq::EMPTY
    }
    fn apply_in_place(&self, mut rhs: MatMut<'_, f64>, _par: Par, _stack: &mut MemStack) {
        for j in 0..rhs.ncols() {
            for (i, d) in self.inv_diag.iter().enumerate() {
                rhs[(i, j)] *= d;
            }
        }
    }
    fn conj_apply_in_place(&self, rhs: MatMut<'_, f64>, par: Par, stack: &mut MemStack) {
        self.apply_in_place(rhs, par, stack)
    }
}

enum Backend {
    Lu {
        symbolic: Box<SymbolicLu<u32>>,
        numeric: Box<NumericLu<u32, f64>>,
        scratch: MemBuffer,
        reduced: Box<Reduced>,
    },
    Krylov {
        inv_diag: Vec<f64>,
        scratch: MemBuffer,
    },
}

/// The system restricted to the states that are some row's successor (see
/// [`PolicyEvaluator`]): the LU factorizes only `A_RR`.
struct Reduced {
    /// Kept states in order (`R`).
    keep: Vec<u32>,
    /// Source states (`U`: never a successor, so their column of `A` is the diagonal only).
    sources: Vec<u32>,
    /// CSR pattern of `A_RR` (rows of the kept states, columns renumbered).
    pattern: SymbolicSparseRowMat<u32>,
    values: Vec<f64>,
    /// Position in `keep` of each state (`u32::MAX` for sources).
    index: Vec<u32>,
    /// Work vector of length `|R|`.
    x: Vec<f64>,
}

impl Reduced {
    /// Splits the states of `pattern` (the CSR pattern of `A`) into sources and kept ones.
    fn new(pattern: &SymbolicSparseRowMat<u32>) -> Result<Self> {
        let n = pattern.nrows();
        let (row_ptr, col_idx) = (pattern.row_ptr(), pattern.col_idx());
        let mut is_successor = vec![false; n];
        for i in 0..n {
            for &j in &col_idx[row_ptr[i] as usize..row_ptr[i + 1] as usize] {
                if j as usize != i {
                    is_successor[j as usize] = true;
                }
            }
        }
        // every row of a kept state only has kept columns; keep one state if none would be
        if n > 0 && !is_successor.iter().any(|&x| x) {
            is_successor[0] = true;
        }
        let keep: Vec<u32> = (0..n as u32)
            .filter(|&i| is_successor[i as usize])
            .collect();
        let sources = (0..n as u32)
            .filter(|&i| !is_successor[i as usize])
            .collect();
        let mut index = vec![u32::MAX; n];
        for (k, &i) in keep.iter().enumerate() {
            index[i as usize] = k as u32;
        }
        let mut red_ptr = vec![0u32];
        let mut red_idx = Vec::new();
        for &i in &keep {
            let i = i as usize;
            red_idx.extend(
                col_idx[row_ptr[i] as usize..row_ptr[i + 1] as usize]
                    .iter()
                    .map(|&j| index[j as usize]),
            );
            red_ptr.push(red_idx.len() as u32);
        }
        let m = keep.len();
        let nnz = red_idx.len();
        let pattern = SymbolicSparseRowMat::new_checked(m, m, red_ptr, None, red_idx);
        if nnz > u32::MAX as usize {
            return Err(Error::InvalidSetting {
                name: "model size",
                reason: "policy matrix exceeds the 32-bit index range".into(),
            });
        }
        Ok(Self {
            keep,
            sources,
            pattern,
            values: vec![0.0; nnz],
            index,
            x: vec![0.0; m],
        })
    }

    /// Copies the kept rows of `A` (CSR `row_ptr`, `values`) into `A_RR`.
    fn gather(&mut self, row_ptr: &[u32], values: &[f64]) {
        let mut at = 0;
        for &i in &self.keep {
            let row = &values[row_ptr[i as usize] as usize..row_ptr[i as usize + 1] as usize];
            self.values[at..at + row.len()].copy_from_slice(row);
            at += row.len();
        }
    }
}

/// The reusable system `A = I - γ P_μ`: pattern, values and factorization state.
///
/// The LU route eliminates the **source** states `U` (no row leads to them, e.g. the users of
/// a relay network or the points of a clustering model) exactly: their columns of `A` are
/// unit vectors, so with `R` the other states `A = [[I, A_UR], [0, A_RR]]` and
///
/// * `A x = b`:  `A_RR x_R = b_R`, then `x_U = b_U - A_UR x_R`;
/// * `Aᵀ x = b`: `x_U = b_U`, then `A_RRᵀ x_R = b_R - A_URᵀ b_U`.
///
/// Only `A_RR` is factorized.
pub(crate) struct PolicyEvaluator {
    gamma: f64,
    /// CSR pattern of `A` (equivalently the CSC pattern of `Aᵀ`).
    pattern: SymbolicSparseRowMat<u32>,
    values: Vec<f64>,
    /// Position in `values` of each transition entry `(s, s'_k)`.
    entry_pos: Vec<u32>,
    /// Position in `values` of each diagonal `(s, s)`.
    diag_pos: Vec<u32>,
    backend: Backend,
    choice: LinearSolverChoice,
}

fn lu_failure(e: impl std::fmt::Debug) -> Error {
    Error::LinearSolve {
        reason: format!("sparse LU: {e:?}"),
    }
}

impl PolicyEvaluator {
    /// Builds the pattern of `I - γ P_μ` for `model` and sets up the chosen backend.
    pub fn new(model: &CompiledModel, solver: LinearSolver) -> Result<Self> {
        let n = model.num_states();
        let mut row_ptr = Vec::with_capacity(n + 1);
        let mut col_idx: Vec<u32> = Vec::with_capacity(model.num_entries() + n);
        let mut entry_pos = vec![0u32; model.num_entries()];
        let mut diag_pos = Vec::with_capacity(n);
        let mut slot = vec![u32::MAX; n];
        row_ptr.push(0u32);
        let mut cols: Vec<u32> = Vec::new();
        for s in 0..n {
            cols.clear();
            cols.push(s as u32);
            for r in model.rows(s) {
                cols.extend(model.entries(r).map(|k| model.successor(k) as u32));
            }
            cols.sort_unstable();
            cols.dedup();
            let base = col_idx.len();
            for (i, &c) in cols.iter().enumerate() {
                slot[c as usize] = (base + i) as u32;
            }
            col_idx.extend_from_slice(&cols);
            diag_pos.push(slot[s]);
            for r in model.rows(s) {
                for k in model.entries(r) {
                    entry_pos[k] = slot[model.successor(k)];
                }
            }
            let end = u32::try_from(col_idx.len()).map_err(|_| Error::InvalidSetting {
                name: "model size",
                reason: "policy matrix exceeds the 32-bit index range".into(),
            })?;
            row_ptr.push(end);
        }
        let nnz = col_idx.len();
        let pattern = SymbolicSparseRowMat::new_checked(n, n, row_ptr, None, col_idx);
        let choice = match solver {
            // the minimum-degree analysis itself costs more than a Krylov solve on very large
            // patterns: beyond this size Auto goes iterative without it
            LinearSolver::Auto if n > AUTO_ANALYSIS_MAX_STATES => LinearSolverChoice {
                solver: LinearSolver::Krylov,
                predicted_fill: None,
            },
            LinearSolver::Auto => {
                let fill = predicted_fill(pattern.as_ref().transpose(), nnz)?;
                let lu = fill * nnz as f64 <= LU_SMALL_NNZ || fill <= LU_FILL_LIMIT;
                LinearSolverChoice {
                    solver: if lu {
                        LinearSolver::SparseLu
                    } else {
                        LinearSolver::Krylov
                    },
                    predicted_fill: Some(fill),
                }
            }
            other => LinearSolverChoice {
                solver: other,
                predicted_fill: None,
            },
        };
        let backend = match choice.solver {
            LinearSolver::SparseLu => {
                let reduced = Reduced::new(&pattern)?;
                let symbolic =
                    factorize_symbolic_lu(reduced.pattern.as_ref().transpose(), Default::default())
                        .map_err(lu_failure)?;
                let req = symbolic
                    .factorize_numeric_lu_scratch::<f64>(Par::Seq, Default::default())
                    .or(symbolic.solve_in_place_scratch::<f64>(1, Par::Seq));
                Backend::Lu {
                    symbolic: Box::new(symbolic),
                    numeric: Box::new(NumericLu::new()),
                    scratch: MemBuffer::try_new(req).map_err(lu_failure)?,
                    reduced: Box::new(reduced),
                }
            }
            _ => {
                let req = bicgstab_scratch::<f64>(
                    IdentityPrecond { dim: n },
                    IdentityPrecond { dim: n },
                    IdentityPrecond { dim: n },
                    1,
                    Par::Seq,
                );
                Backend::Krylov {
                    inv_diag: vec![1.0; n],
                    scratch: MemBuffer::try_new(req).map_err(|e| Error::LinearSolve {
                        reason: format!("Krylov workspace: {e:?}"),
                    })?,
                }
            }
        };
        Ok(Self {
            gamma: model.gamma(),
            values: vec![0.0; nnz],
            pattern,
            entry_pos,
            diag_pos,
            backend,
            choice,
        })
    }

    /// The route in use.
    pub fn choice(&self) -> LinearSolverChoice {
        self.choice
    }

    /// Sets `A = I - γ Σ_a w(s,a) p(·|s,a)` from per-row weights (the policy μ) and refactors.
    pub fn assemble(&mut self, model: &CompiledModel, row_weight: &[f64]) -> Result<()> {
        self.values.fill(0.0);
        for &d in &self.diag_pos {
            self.values[d as usize] = 1.0;
        }
        for (r, &weight) in row_weight.iter().enumerate().take(model.num_rows()) {
            let w = self.gamma * weight;
            for k in model.entries(r) {
                self.values[self.entry_pos[k] as usize] -= w * model.probability(k);
            }
        }
        match &mut self.backend {
            Backend::Lu {
                symbolic,
                numeric,
                scratch,
                reduced,
            } => {
                reduced.gather(self.pattern.row_ptr(), &self.values);
                let a_t =
                    SparseRowMatRef::new(reduced.pattern.as_ref(), &reduced.values).transpose();
                symbolic
                    .factorize_numeric_lu(
                        numeric,
                        a_t,
                        Par::Seq,
                        MemStack::new(scratch),
                        Default::default(),
                    )
                    .map_err(lu_failure)?;
            }
            Backend::Krylov { inv_diag, .. } => {
                for (inv, &d) in inv_diag.iter_mut().zip(&self.diag_pos) {
                    let a = self.values[d as usize];
                    *inv = if a.abs() > 1e-300 { 1.0 / a } else { 1.0 };
                }
            }
        }
        Ok(())
    }

    /// Solves `A x = rhs` (`transpose = false`) or `Aᵀ x = rhs`; `x` holds the warm start on
    /// entry (used by the Krylov route) and the solution on exit. Returns Krylov iterations
    /// (0 for LU).
    pub fn solve(
        &mut self,
        rhs: &[f64],
        x: &mut [f64],
        transpose: bool,
        abs_tol: f64,
    ) -> Result<usize> {
        let a = SparseRowMatRef::new(self.pattern.as_ref(), &self.values);
        match &mut self.backend {
            Backend::Lu {
                symbolic,
                numeric,
                scratch,
                reduced,
            } => {
                let (row_ptr, col_idx) = (self.pattern.row_ptr(), self.pattern.col_idx());
                let row = |i: u32| row_ptr[i as usize] as usize..row_ptr[i as usize + 1] as usize;
                let diag = |i: u32| {
                    row(i)
                        .find(|&k| col_idx[k] == i)
                        .map_or(1.0, |k| self.values[k])
                };
                for (xr, &i) in reduced.x.iter_mut().zip(&reduced.keep) {
                    *xr = rhs[i as usize];
                }
                if transpose {
                    // x_U = b_U / A_UU, then b_R -= A_URᵀ x_U
                    for &u in &reduced.sources {
                        let xu = rhs[u as usize] / diag(u);
                        x[u as usize] = xu;
                        for k in row(u) {
                            let j = col_idx[k];
                            if j != u {
                                reduced.x[reduced.index[j as usize] as usize] -=
                                    self.values[k] * xu;
                            }
                        }
                    }
                }
                // the LU is of A_RRᵀ: A_RR x = b is its transposed solve
                let lu = faer::sparse::linalg::lu::LuRef::new_unchecked(symbolic, numeric);
                let col = ColMut::from_slice_mut(&mut reduced.x).as_mat_mut();
                if transpose {
                    lu.solve_in_place_with_conj(Conj::No, col, Par::Seq, MemStack::new(scratch));
                } else {
                    lu.solve_transpose_in_place_with_conj(
                        Conj::No,
                        col,
                        Par::Seq,
                        MemStack::new(scratch),
                    );
                }
                for (xr, &i) in reduced.x.iter().zip(&reduced.keep) {
                    x[i as usize] = *xr;
                }
                if !transpose {
                    // x_U = (b_U - A_UR x_R) / A_UU
                    for &u in &reduced.sources {
                        let mut acc = rhs[u as usize];
                        for k in row(u) {
                            if col_idx[k] != u {
                                acc -= self.values[k] * x[col_idx[k] as usize];
                            }
                        }
                        x[u as usize] = acc / diag(u);
                    }
                }
                check_finite(x)?;
                Ok(0)
            }
            Backend::Krylov { inv_diag, scratch } => {
                let params = BicgParams {
                    initial_guess: InitialGuessStatus::MaybeNonZero,
                    abs_tolerance: abs_tol,
                    rel_tolerance: 0.0,
                    max_iters: 20 * x.len().max(50),
                    ..Default::default()
                };
                let rhs = faer::ColRef::from_slice(rhs).as_mat();
                let out = ColMut::from_slice_mut(x).as_mat_mut();
                let precond = Jacobi { inv_diag };
                let stack = MemStack::new(scratch);
                let result = if transpose {
                    bicgstab(
                        out,
                        IdentityPrecond { dim: rhs.nrows() },
                        precond,
                        a.transpose(),
                        rhs,
                        params,
                        |_| {},
                        Par::Seq,
                        stack,
                    )
                } else {
                    bicgstab(
                        out,
                        IdentityPrecond { dim: rhs.nrows() },
                        precond,
                        a,
                        rhs,
                        params,
                        |_| {},
                        Par::Seq,
                        stack,
                    )
                };
                let info = result.map_err(|e| Error::LinearSolve {
                    reason: format!("BiCGSTAB did not converge: {e:?}"),
                })?;
                check_finite(x)?;
                // BiCGSTAB's recursive residual can drift from the true one after a
                // near-breakdown: confirm ‖rhs - A x‖₂ before trusting the solution
                let true_residual = residual_norm(
                    a,
                    rhs.col(0).try_as_col_major().map(|c| c.as_slice()),
                    x,
                    transpose,
                );
                let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
                let floor = 1e-12 * (norm(x) + rhs.col(0).norm_l2());
                if !(true_residual <= (100.0 * abs_tol).max(floor)) {
                    return Err(Error::LinearSolve {
                        reason: format!(
                            "BiCGSTAB stagnated: true residual {true_residual:.3e} > {abs_tol:.1e}"
                        ),
                    });
                }
                Ok(info.iter_count)
            }
        }
    }
}

/// `‖b - A x‖₂` (or with `Aᵀ`), computed row by row from the CSR arrays.
fn residual_norm(
    a: SparseRowMatRef<'_, u32, f64>,
    b: Option<&[f64]>,
    x: &[f64],
    transpose: bool,
) -> f64 {
    let Some(b) = b else { return f64::INFINITY };
    let mut ax = vec![0.0; x.len()];
    let (row_ptr, col_idx, values) = (a.symbolic().row_ptr(), a.symbolic().col_idx(), a.val());
    for i in 0..x.len() {
        for k in row_ptr[i] as usize..row_ptr[i + 1] as usize {
            let j = col_idx[k] as usize;
            if transpose {
                ax[j] += values[k] * x[i];
            } else {
                ax[i] += values[k] * x[j];
            }
        }
    }
    b.iter()
        .zip(&ax)
        .map(|(bi, ai)| (bi - ai).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn check_finite(x: &[f64]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(s) => Err(Error::LinearSolve {
            reason: format!(
                "the policy-evaluation system is singular: V({s}) = {}",
                x[s]
            ),
        }),
    }
}

/// Predicted `nnz(L+U)/nnz(A)` from an approximate-minimum-degree ordering of `A + Aᵀ`.
fn predicted_fill(a: SymbolicSparseColMatRef<'_, u32>, nnz: usize) -> Result<f64> {
    let n = a.nrows();
    let mut perm = vec![0u32; n];
    let mut perm_inv = vec![0u32; n];
    let mut mem = MemBuffer::try_new(amd::order_scratch::<u32>(n, nnz)).map_err(lu_failure)?;
    let flops = amd::order(
        &mut perm,
        &mut perm_inv,
        a,
        Default::default(),
        MemStack::new(&mut mem),
    )
    .map_err(lu_failure)?;
    // n_div counts the strictly lower entries of L; U has the same pattern, plus the diagonal
    Ok((2.0 * flops.n_div + n as f64) / nnz as f64)
}

#[allow(dead_code)]
fn _assert_col_type(_: SparseColMatRef<'_, u32, f64>) {}
