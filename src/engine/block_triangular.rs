//! Policy evaluation by components: `A = I - γP_μ` is block lower-triangular in the order of
//! the support graph's strongly connected components (the `components` module, docs/math.md
//! §10), so `A x = b` is one small solve per cyclic component, sinks first, and `Aᵀ x = b`
//! the same blocks in the opposite order.
//!
//! A trivial component's block is `1`; a cyclic one's is factorized by a dense LU with
//! partial pivoting (faer) up to [`DENSE_BLOCK_MAX`] states, by faer's sparse LU beyond.

use crate::engine::check_finite;
use crate::engine::components::{Components, Step};
use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;
use faer::linalg::solvers::{PartialPivLu, SolveCore};
use faer::sparse::linalg::solvers::Lu;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, Mat, MatMut};
use std::sync::Arc;

/// Cyclic components of at most this many states are factorized densely.
pub const DENSE_BLOCK_MAX: usize = 400;

/// The LU factorization of one diagonal block `A_CC`.
pub(crate) enum BlockFactor {
    Dense(PartialPivLu<f64>),
    Sparse(Lu<u32, f64>),
}

impl BlockFactor {
    /// Factorizes `A_CC = I - γ Σ_a w(s,a) p(·|s,a)` restricted to the states of component `c`.
    pub fn new(
        model: &CompiledModel,
        components: &Components,
        c: usize,
        row_weight: &[f64],
    ) -> Result<Self> {
        let states = components.states(c);
        let m = states.len();
        let gamma = model.gamma();
        // the entries of state s's rows inside the component: (local column, -γ w p)
        let inner = |s: u32, put: &mut dyn FnMut(usize, f64)| {
            for r in model.rows(s as usize) {
                let w = gamma * row_weight[r];
                if w == 0.0 {
                    continue;
                }
                for k in model.entries(r) {
                    let t = model.successor(k);
                    if components.component_of(t) == c {
                        put(components.local(t), -w * model.probability(k));
                    }
                }
            }
        };
        if m <= DENSE_BLOCK_MAX {
            let mut a = Mat::<f64>::identity(m, m);
            for (i, &s) in states.iter().enumerate() {
                inner(s, &mut |j, x| a[(i, j)] += x);
            }
            Ok(Self::Dense(a.partial_piv_lu()))
        } else {
            let mut triplets: Vec<Triplet<u32, u32, f64>> =
                (0..m as u32).map(|i| Triplet::new(i, i, 1.0)).collect();
            for (i, &s) in states.iter().enumerate() {
                inner(s, &mut |j, x| {
                    triplets.push(Triplet::new(i as u32, j as u32, x))
                });
            }
            let failure = |e: &dyn std::fmt::Debug| Error::LinearSolve {
                reason: format!("sparse LU of a component: {e:?}"),
            };
            let a = SparseColMat::<u32, f64>::try_new_from_triplets(m, m, &triplets)
                .map_err(|e| failure(&e))?;
            Ok(Self::Sparse(a.sp_lu().map_err(|e| failure(&e))?))
        }
    }

    /// Solves `A_CC x = b` (or `A_CCᵀ x = b`) in place.
    pub fn solve_in_place(&self, x: &mut [f64], transpose: bool) {
        self.solve_columns_in_place(x, 1, transpose);
    }

    /// [`solve_in_place`](Self::solve_in_place) for `columns` right-hand sides, stored
    /// column by column in `x`.
    pub fn solve_columns_in_place(&self, x: &mut [f64], columns: usize, transpose: bool) {
        let m = x.len() / columns.max(1);
        let x = MatMut::from_column_major_slice_mut(x, m, columns);
        let solver: &dyn SolveCore<f64> = match self {
            Self::Dense(lu) => lu,
            Self::Sparse(lu) => lu,
        };
        if transpose {
            solver.solve_transpose_in_place_with_conj(Conj::No, x);
        } else {
            solver.solve_in_place_with_conj(Conj::No, x);
        }
    }
}

/// `A = I - γP_μ` factorized block by block (see the module docs).
pub(crate) struct BlockTriangular {
    components: Arc<Components>,
    factors: Vec<Option<BlockFactor>>,
    /// The entries leaving their state's component, per state (CSR `coupling_ptr`; their
    /// row in `coupling_row`, entry in `coupling_entry`, successor in `coupling_col`): fixed
    /// with the support, so computed once.
    coupling_ptr: Vec<u32>,
    coupling_row: Vec<u32>,
    coupling_entry: Vec<u32>,
    coupling_col: Vec<u32>,
    /// `γ w(s,a) p(s'|s,a)` of each coupling entry, set by [`assemble`](Self::assemble).
    coupling_val: Vec<f64>,
    work: Vec<f64>,
}

impl BlockTriangular {
    pub fn new(model: &CompiledModel) -> Self {
        let components = model.components();
        let n = model.num_states();
        let mut coupling_ptr = Vec::with_capacity(n + 1);
        let (mut coupling_row, mut coupling_entry, mut coupling_col) =
            (Vec::new(), Vec::new(), Vec::new());
        coupling_ptr.push(0);
        for s in 0..n {
            let c = components.component_of(s);
            for r in model.rows(s) {
                for k in model.entries(r) {
                    let t = model.successor(k);
                    if components.component_of(t) != c {
                        coupling_row.push(r as u32);
                        coupling_entry.push(k as u32);
                        coupling_col.push(t as u32);
                    }
                }
            }
            coupling_ptr.push(coupling_col.len() as u32);
        }
        Self {
            factors: (0..components.len()).map(|_| None).collect(),
            components,
            coupling_val: vec![0.0; coupling_col.len()],
            coupling_ptr,
            coupling_row,
            coupling_entry,
            coupling_col,
            work: Vec::new(),
        }
    }

    /// Sets `A = I - γ Σ_a w(s,a) p(·|s,a)` and factorizes its cyclic diagonal blocks.
    pub fn assemble(&mut self, model: &CompiledModel, row_weight: &[f64]) -> Result<()> {
        let comps = &*self.components;
        let gamma = model.gamma();
        let prob = model.rows_ref().prob;
        for ((value, &r), &k) in self
            .coupling_val
            .iter_mut()
            .zip(&self.coupling_row)
            .zip(&self.coupling_entry)
        {
            *value = gamma * row_weight[r as usize] * prob[k as usize];
        }
        // (the trivial components' factors stay `None`: writing them would move every
        // enum's full size)
        for &step in comps.schedule() {
            if let Step::Cyclic(c) = step {
                let c = c as usize;
                self.factors[c] = Some(BlockFactor::new(model, comps, c, row_weight)?);
            }
        }
        Ok(())
    }

    /// The coupling entries `(s', γ w p)` of state `s` to other components.
    fn coupling(&self, s: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let range = self.coupling_ptr[s] as usize..self.coupling_ptr[s + 1] as usize;
        self.coupling_col[range.clone()]
            .iter()
            .zip(&self.coupling_val[range])
            .map(|(&t, &v)| (t as usize, v))
    }

    /// Solves `A x = rhs` (`transpose = false`) or `Aᵀ x = rhs` into `x` (see the module
    /// docs), in the steps of the components' layered schedule (a run of trivial states is
    /// one loop over their coupling entries).
    pub fn solve(&mut self, rhs: &[f64], x: &mut [f64], transpose: bool) -> Result<()> {
        let comps = Arc::clone(&self.components);
        let mut work = std::mem::take(&mut self.work);
        if transpose {
            // sources first: x accumulates rhs plus the flow from the steps solved so far
            x.copy_from_slice(rhs);
            for &step in comps.schedule().iter().rev() {
                let states = match step {
                    Step::Trivial { first, end } => {
                        self.push_flow(first as usize..end as usize, x);
                        continue;
                    }
                    Step::Cyclic(c) => comps.states(c as usize),
                };
                if let Some(factor) = &self.factors[comps.component_of(states[0] as usize)] {
                    work.clear();
                    work.extend(states.iter().map(|&s| x[s as usize]));
                    factor.solve_in_place(&mut work, true);
                    for (&s, &value) in states.iter().zip(&work) {
                        x[s as usize] = value;
                    }
                }
                for &s in states {
                    self.push_flow(s as usize..s as usize + 1, x);
                }
            }
        } else {
            // sinks first: A_CC x_C = b_C + γ P_μ(C, ·) x outside C
            for &step in comps.schedule() {
                let inflow = |s: usize, x: &[f64]| {
                    rhs[s] + self.coupling(s).map(|(t, value)| value * x[t]).sum::<f64>()
                };
                match step {
                    Step::Trivial { first, end } => {
                        for s in first as usize..end as usize {
                            x[s] = inflow(s, x);
                        }
                    }
                    Step::Cyclic(c) => {
                        let (c, states) = (c as usize, comps.states(c as usize));
                        work.clear();
                        work.extend(states.iter().map(|&s| inflow(s as usize, x)));
                        if let Some(factor) = &self.factors[c] {
                            factor.solve_in_place(&mut work, false);
                        }
                        for (&s, &value) in states.iter().zip(&work) {
                            x[s as usize] = value;
                        }
                    }
                }
            }
        }
        self.work = work;
        check_finite(x)
    }

    /// `x(s') += γ w p x(s)` over the coupling entries of the states `states`.
    fn push_flow(&self, states: std::ops::Range<usize>, x: &mut [f64]) {
        for s in states {
            let xs = x[s];
            let range = self.coupling_ptr[s] as usize..self.coupling_ptr[s + 1] as usize;
            for (&t, &value) in self.coupling_col[range.clone()]
                .iter()
                .zip(&self.coupling_val[range])
            {
                x[t as usize] += value * xs;
            }
        }
    }

    /// [`solve`](Self::solve) for `k` right-hand sides at once, stored state by state:
    /// `rhs[s k + j]` is entry `s` of right-hand side `j`, and so is `x[s k + j]` of its
    /// solution. Each coupling entry is read once for all `k`; those of at most `negligible`
    /// are left out.
    pub fn solve_many(
        &mut self,
        rhs: &[f64],
        x: &mut [f64],
        k: usize,
        transpose: bool,
        negligible: f64,
    ) -> Result<()> {
        let comps = Arc::clone(&self.components);
        let mut work = std::mem::take(&mut self.work);
        let mut own = vec![0.0; k];
        // the factor's solve on the states of a cyclic component, gathered column by column
        let solve_block =
            |factor: &BlockFactor, states: &[u32], x: &mut [f64], work: &mut Vec<f64>| {
                let size = states.len();
                work.clear();
                work.resize(size * k, 0.0);
                for (i, &s) in states.iter().enumerate() {
                    for j in 0..k {
                        work[j * size + i] = x[s as usize * k + j];
                    }
                }
                factor.solve_columns_in_place(work, k, transpose);
                for (i, &s) in states.iter().enumerate() {
                    for j in 0..k {
                        x[s as usize * k + j] = work[j * size + i];
                    }
                }
            };
        if transpose {
            x.copy_from_slice(rhs);
            for c in (0..comps.len()).rev() {
                let states = comps.states(c);
                if let Some(factor) = &self.factors[c] {
                    solve_block(factor, states, x, &mut work);
                }
                for &s in states {
                    own.copy_from_slice(&x[s as usize * k..][..k]);
                    for (t, value) in self.coupling(s as usize).filter(|c| c.1 > negligible) {
                        for (xt, xs) in x[t * k..][..k].iter_mut().zip(&own) {
                            *xt += value * xs;
                        }
                    }
                }
            }
        } else {
            for c in 0..comps.len() {
                let states = comps.states(c);
                for &s in states {
                    own.copy_from_slice(&rhs[s as usize * k..][..k]);
                    for (t, value) in self.coupling(s as usize).filter(|c| c.1 > negligible) {
                        for (o, xt) in own.iter_mut().zip(&x[t * k..][..k]) {
                            *o += value * xt;
                        }
                    }
                    x[s as usize * k..][..k].copy_from_slice(&own);
                }
                if let Some(factor) = &self.factors[c] {
                    solve_block(factor, states, x, &mut work);
                }
            }
        }
        self.work = work;
        check_finite(x)
    }
}
