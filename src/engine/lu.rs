//! Policy evaluation by faer's sparse LU of `A = I - γ P_μ`, with the symbolic factorization
//! (fill-reducing ordering, elimination structure) computed once and reused by every numeric
//! refactorization.
//!
//! The pattern of `A` is the union of the successors of each state over its admissible
//! actions ([`UnionSystem`]), fixed for a compiled model; only the values change with the
//! policy. The **source** states `U` (no row leads to them, e.g. the users of a relay network
//! or the points of a clustering model) are eliminated exactly: their columns of `A` are unit
//! vectors, so with `R` the other states `A = [[I, A_UR], [0, A_RR]]` and
//!
//! * `A x = b`:  `A_RR x_R = b_R`, then `x_U = b_U - A_UR x_R`;
//! * `Aᵀ x = b`: `x_U = b_U`, then `A_RRᵀ x_R = b_R - A_URᵀ b_U`.
//!
//! Only `A_RR` is factorized.

use crate::engine::{check_finite, index_overflow};
use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::amd;
use faer::sparse::linalg::lu::{factorize_symbolic_lu, LuRef, NumericLu, SymbolicLu};
use faer::sparse::{SparseRowMatRef, SymbolicSparseColMatRef, SymbolicSparseRowMat};
use faer::{ColMut, Conj, Par};

/// The system restricted to the states that are some row's successor (see the module
/// docs): the LU factorizes only `A_RR`.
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
            return Err(index_overflow());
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

/// `A = I - γ P_μ` on the union pattern of every state's successors over its admissible
/// actions (fixed for a compiled model, so the LU's symbolic factorization is reused).
pub(super) struct UnionSystem {
    /// CSR pattern of `A` (equivalently the CSC pattern of `Aᵀ`).
    pattern: SymbolicSparseRowMat<u32>,
    values: Vec<f64>,
    /// Position in `values` of each transition entry `(s, s'_k)`.
    entry_pos: Vec<u32>,
    /// Position in `values` of each diagonal `(s, s)`.
    diag_pos: Vec<u32>,
}

impl UnionSystem {
    pub(super) fn new(model: &CompiledModel) -> Result<Self> {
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
            row_ptr.push(u32::try_from(col_idx.len()).map_err(|_| index_overflow())?);
        }
        let nnz = col_idx.len();
        Ok(Self {
            pattern: SymbolicSparseRowMat::new_checked(n, n, row_ptr, None, col_idx),
            values: vec![0.0; nnz],
            entry_pos,
            diag_pos,
        })
    }

    /// `A = I - γ Σ_a w(s,a) p(·|s,a)`.
    fn assemble(&mut self, model: &CompiledModel, row_weight: &[f64]) {
        self.values.fill(0.0);
        for &d in &self.diag_pos {
            self.values[d as usize] = 1.0;
        }
        for (r, &weight) in row_weight.iter().enumerate().take(model.num_rows()) {
            let w = model.gamma() * weight;
            for k in model.entries(r) {
                self.values[self.entry_pos[k] as usize] -= w * model.probability(k);
            }
        }
    }

    /// Predicted `nnz(L+U)/nnz(A)` of this pattern's LU (see [`predicted_fill`]).
    pub(super) fn predicted_fill(&self) -> Result<f64> {
        predicted_fill(self.pattern.as_ref().transpose(), self.values.len())
    }

    /// `nnz(A)`.
    pub(super) fn nnz(&self) -> usize {
        self.values.len()
    }
}

/// The sparse LU of `A_RR` (see the module docs) and what its solves need.
pub(super) struct SparseLuSolver {
    union: UnionSystem,
    symbolic: SymbolicLu<u32>,
    numeric: NumericLu<u32, f64>,
    scratch: MemBuffer,
    reduced: Reduced,
}

fn lu_failure(e: impl std::fmt::Debug) -> Error {
    Error::LinearSolve {
        reason: format!("sparse LU: {e:?}"),
    }
}

impl SparseLuSolver {
    /// The symbolic factorization of `A_RR` on `union`'s pattern.
    pub(super) fn new(union: UnionSystem) -> Result<Self> {
        let reduced = Reduced::new(&union.pattern)?;
        let symbolic =
            factorize_symbolic_lu(reduced.pattern.as_ref().transpose(), Default::default())
                .map_err(lu_failure)?;
        let req = symbolic
            .factorize_numeric_lu_scratch::<f64>(Par::Seq, Default::default())
            .or(symbolic.solve_in_place_scratch::<f64>(1, Par::Seq));
        Ok(Self {
            union,
            symbolic,
            numeric: NumericLu::new(),
            scratch: MemBuffer::try_new(req).map_err(lu_failure)?,
            reduced,
        })
    }

    /// Sets `A = I - γ Σ_a w(s,a) p(·|s,a)` from per-row weights and refactors `A_RR`.
    pub(super) fn assemble(&mut self, model: &CompiledModel, row_weight: &[f64]) -> Result<()> {
        let Self {
            union,
            symbolic,
            numeric,
            scratch,
            reduced,
        } = self;
        union.assemble(model, row_weight);
        reduced.gather(union.pattern.row_ptr(), &union.values);
        let a_t = SparseRowMatRef::new(reduced.pattern.as_ref(), &reduced.values).transpose();
        symbolic
            .factorize_numeric_lu(
                numeric,
                a_t,
                Par::Seq,
                MemStack::new(scratch),
                Default::default(),
            )
            .map_err(lu_failure)?;
        Ok(())
    }

    /// Solves `A x = rhs` (`transpose = false`) or `Aᵀ x = rhs` into `x`.
    pub(super) fn solve(&mut self, rhs: &[f64], x: &mut [f64], transpose: bool) -> Result<()> {
        let (union, reduced) = (&self.union, &mut self.reduced);
        let values = &union.values;
        let (row_ptr, col_idx) = (union.pattern.row_ptr(), union.pattern.col_idx());
        let row = |i: u32| row_ptr[i as usize] as usize..row_ptr[i as usize + 1] as usize;
        let diag = |i: u32| row(i).find(|&k| col_idx[k] == i).map_or(1.0, |k| values[k]);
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
                        reduced.x[reduced.index[j as usize] as usize] -= values[k] * xu;
                    }
                }
            }
        }
        // the LU is of A_RRᵀ: A_RR x = b is its transposed solve
        let lu = LuRef::new_unchecked(&self.symbolic, &self.numeric);
        let col = ColMut::from_slice_mut(&mut reduced.x).as_mat_mut();
        let stack = MemStack::new(&mut self.scratch);
        if transpose {
            lu.solve_in_place_with_conj(Conj::No, col, Par::Seq, stack);
        } else {
            lu.solve_transpose_in_place_with_conj(Conj::No, col, Par::Seq, stack);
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
                        acc -= values[k] * x[col_idx[k] as usize];
                    }
                }
                x[u as usize] = acc / diag(u);
            }
        }
        check_finite(x)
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
