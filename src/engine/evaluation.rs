//! Policy evaluation: the linear system `(I - γ P_μ) V = r` and its transpose (docs/math.md §2–3).
//!
//! `P_μ(s, s') = Σ_a μ(a|s) p(s'|s,a)`. The sparsity pattern of `A = I - γ P_μ` is the union
//! of the successors of each state over its admissible actions, fixed for a compiled model,
//! so it is built once; only the values change with the policy. Two routes solve it:
//!
//! * **sparse LU** (faer): the symbolic factorization (fill-reducing ordering, elimination
//!   structure) is computed once and reused by every numeric refactorization;
//! * **Krylov**: Jacobi-preconditioned BiCGSTAB, warm-started from the last solution, for
//!   models whose LU would fill in catastrophically (random sparse graphs). It works on
//!   `PolicyMatrix`, `M = γ P_μ` with only the rows of nonzero weight (a deterministic policy
//!   keeps one row per state: 4 entries instead of the 16 of the union pattern on the random
//!   benchmark models), 32-bit columns, and matrix-vector products parallel over states.
//!   Hard policy iteration evaluates its deterministic policies on the same matrix by
//!   deflated sweeps of the policy operator instead: Jacobi sweeps, parallel over states
//!   with a copy of the iterate per thread (`evaluate_by_sweeps`, the `replicated` module),
//!   or serial Gauss–Seidel sweeps (`evaluate_by_gauss_seidel`), each followed by a
//!   one-dimensional coarse correction.
//!
//! [`LinearSolver::Auto`] runs an approximate-minimum-degree analysis of the pattern and
//! picks LU when the predicted factor stays within [`LU_FILL_LIMIT`] times the matrix; past
//! `AUTO_ANALYSIS_MAX_STATES` (5,000) states it picks Krylov without the (costly) analysis.

use crate::engine::replicated::ReplicatedSweeps;
use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::amd;
use faer::sparse::linalg::lu::{factorize_symbolic_lu, NumericLu, SymbolicLu};
use faer::sparse::{SparseRowMatRef, SymbolicSparseColMatRef, SymbolicSparseRowMat};
use faer::{ColMut, Conj, Par};
use rayon::prelude::*;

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
    /// Jacobi-preconditioned BiCGSTAB on the compact policy matrix (only the rows of nonzero
    /// weight), warm-started.
    Krylov,
}

/// The route actually used, with the reason [`LinearSolver::Auto`] chose it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearSolverChoice {
    /// `SparseLu` or `Krylov`.
    pub solver: LinearSolver,
    /// Predicted `nnz(L + U) / nnz(A)` from the minimum-degree analysis (`None` if not run:
    /// the route was forced, or the model has more than `AUTO_ANALYSIS_MAX_STATES` (5,000) states).
    pub predicted_fill: Option<f64>,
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
            return Err(Error::InvalidModel {
                what: "model size",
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

enum Backend {
    Lu {
        union: Box<UnionSystem>,
        symbolic: Box<SymbolicLu<u32>>,
        numeric: Box<NumericLu<u32, f64>>,
        scratch: MemBuffer,
        reduced: Box<Reduced>,
    },
    Krylov {
        matrix: Box<PolicyMatrix>,
        work: Box<KrylovWork>,
    },
}

/// `A = I - γ P_μ` on the union pattern of every state's successors over its admissible
/// actions (fixed for a compiled model, so the LU's symbolic factorization is reused).
struct UnionSystem {
    /// CSR pattern of `A` (equivalently the CSC pattern of `Aᵀ`).
    pattern: SymbolicSparseRowMat<u32>,
    values: Vec<f64>,
    /// Position in `values` of each transition entry `(s, s'_k)`.
    entry_pos: Vec<u32>,
    /// Position in `values` of each diagonal `(s, s)`.
    diag_pos: Vec<u32>,
}

fn index_overflow() -> Error {
    Error::InvalidModel {
        what: "model size",
        reason: "policy matrix exceeds the 32-bit index range".into(),
    }
}

impl UnionSystem {
    fn new(model: &CompiledModel) -> Result<Self> {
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
}

/// States per parallel task of the [`PolicyMatrix`] kernels.
const CHUNK: usize = 4096;

/// Runs `f(offset, chunk)` over consecutive chunks of `data` of [`CHUNK`] elements, on all
/// rayon threads when `parallel` is set and there are at least two chunks.
fn chunked<T: Send>(parallel: bool, data: &mut [T], f: impl Fn(usize, &mut [T]) + Sync) {
    fold_chunks(parallel, data, f, |(), ()| (), ());
}

/// Runs `kernel(offset, chunk)` like [`chunked`] and folds the per-chunk results in chunk
/// order, so that the outcome does not depend on the number of threads.
fn fold_chunks<T, R>(
    parallel: bool,
    data: &mut [T],
    kernel: impl Fn(usize, &mut [T]) -> R + Sync,
    merge: impl Fn(R, R) -> R,
    init: R,
) -> R
where
    T: Send,
    R: Send,
{
    let parts: Vec<R> = if parallel && data.len() > CHUNK {
        data.par_chunks_mut(CHUNK)
            .enumerate()
            .map(|(i, out)| kernel(i * CHUNK, out))
            .collect()
    } else {
        data.chunks_mut(CHUNK)
            .enumerate()
            .map(|(i, out)| kernel(i * CHUNK, out))
            .collect()
    };
    parts.into_iter().fold(init, merge)
}

/// `max(a, b)` that keeps a NaN of either (a comparison, not `f64::max`).
#[inline(always)]
pub(crate) fn max_nan(a: f64, b: f64) -> f64 {
    if b > a || b.is_nan() {
        b
    } else {
        a
    }
}

/// The discounted transition matrix of a (possibly randomised) policy,
/// `M(s, s') = γ Σ_a w(s,a) p(s'|s,a)`, in CSR form with 32-bit columns and only the rows
/// `(s,a)` of nonzero weight (entries of different actions to the same successor are kept
/// apart rather than merged). Policy evaluation solves `(I - M) V = r`.
#[derive(Default)]
pub(crate) struct PolicyMatrix {
    row_ptr: Vec<u32>,
    col: Vec<u32>,
    val: Vec<f64>,
    /// `q = M u`, `u` the indicator of the states with entries (the non-terminal ones): the
    /// coarse space of [`evaluate_by_sweeps`](Self::evaluate_by_sweeps).
    coarse: Vec<f64>,
    /// `uᵀ (I - M) u = Σ_{s: u(s)=1} (1 - q(s))`.
    coarse_norm: f64,
    /// `w(j) = Σ_{s ≤ j} M(s, j)`, which gives `uᵀ r = Σ_j w(j) d(j)` after a Gauss–Seidel
    /// sweep that changed `x` by `d` (empty until the first such sweep after a full assembly,
    /// which builds it).
    upper_mass: Vec<f64>,
    /// Per chunk of [`chunks_mut`](Self::chunks_mut), the changes `(j, Δw(j))` of the rows
    /// rewritten there, not yet added to `upper_mass` (kept only while that is built).
    upper_delta: Vec<Vec<(u32, f64)>>,
    /// The iterates of [`evaluate_by_sweeps`](Self::evaluate_by_sweeps), one copy per thread.
    sweeps: ReplicatedSweeps,
    /// The deterministic policy last assembled (empty after a weighted assembly).
    rows: Vec<u32>,
    /// Its cost `c_σ`.
    cost: Vec<f64>,
    /// Whether `row_ptr` gives each state with a row as many slots as its widest row (and
    /// the others none), the layout of every deterministic assembly.
    deterministic_layout: bool,
    parallel: bool,
}

impl PolicyMatrix {
    /// An empty matrix; [`assemble`](Self::assemble) fills it.
    pub fn new(parallel: bool) -> Self {
        Self {
            parallel,
            ..Self::default()
        }
    }

    /// Makes the next deterministic assembly a full refill (into the buffers kept), as if
    /// the matrix were new.
    pub fn forget_policy(&mut self) {
        self.rows.clear();
    }

    /// Reads the costs `c_σ` of the deterministic policy held from `model`'s row costs (0 at
    /// terminal states): after an assembly, and after the parameters moved (the entries depend
    /// on the transitions alone, which stay).
    pub fn refresh_costs(&mut self, model: &CompiledModel) {
        if self.rows.len() != self.cost.len() {
            return;
        }
        let (_, _, _, _, row_cost, _) = model.arrays();
        let rows = &self.rows;
        chunked(self.parallel, &mut self.cost, |lo, out| {
            for (c, &r) in out.iter_mut().zip(&rows[lo..]) {
                *c = if r == NO_ROW {
                    0.0
                } else {
                    row_cost[r as usize]
                };
            }
        });
    }

    /// Whether the sweeps and assemblies run in parallel.
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    /// Number of states.
    fn dim(&self) -> usize {
        self.coarse.len()
    }

    /// `1 / (I - M)(s,s)` (1 where that diagonal vanishes), the Jacobi preconditioner of
    /// [`bicgstab`].
    fn inverse_diagonal(&self, out: &mut Vec<f64>) {
        resize_for_overwrite(out, self.dim());
        chunked(self.parallel, out, |lo, out| {
            for (i, d) in out.iter_mut().enumerate() {
                let s = lo + i;
                let k = self.row_ptr[s] as usize..self.row_ptr[s + 1] as usize;
                let self_loop: f64 = (self.col[k.clone()].iter().zip(&self.val[k]))
                    .filter(|&(&j, _)| j as usize == s)
                    .map(|(_, &m)| m)
                    .sum();
                let a = 1.0 - self_loop;
                *d = if a.abs() > 1e-300 { 1.0 / a } else { 1.0 };
            }
        });
    }

    /// Sets `M` from `rows_of(s)`, the rows of state `s` with their weights (rows of zero
    /// weight are skipped), and the coarse vector of
    /// [`evaluate_by_sweeps`](Self::evaluate_by_sweeps). State `s` gets `slots(s)` entries
    /// (at least those of its rows), the spare ones zeros on the diagonal.
    fn fill<R, I>(
        &mut self,
        model: &CompiledModel,
        rows_of: R,
        slots: Option<&(dyn Fn(usize) -> usize + Sync)>,
    ) -> Result<()>
    where
        R: Fn(usize) -> I + Sync,
        I: Iterator<Item = (usize, f64)>,
    {
        let n = model.num_states();
        let gamma = model.gamma();
        let parallel = self.parallel;
        // the flat arrays only (the model itself need not be `Sync`)
        let (_, row_entries, succ, prob, ..) = model.arrays();
        let entries = |r: usize| row_entries[r] as usize..row_entries[r + 1] as usize;
        // entries per state, then their prefix sums (`slots` minimum slots per state: `None`
        // keeps the layout the matrix has)
        if let Some(slots) = slots {
            resize_for_overwrite(&mut self.row_ptr, n + 1);
            self.row_ptr[0] = 0;
            chunked(parallel, &mut self.row_ptr[1..], |lo, out| {
                for (i, count) in out.iter_mut().enumerate() {
                    let used: usize = rows_of(lo + i)
                        .filter(|&(_, w)| w != 0.0)
                        .map(|(r, _)| entries(r).len())
                        .sum();
                    *count = used.max(slots(lo + i)) as u32;
                }
            });
            let mut total = 0u64;
            for x in &mut self.row_ptr[1..] {
                total += u64::from(*x);
                *x = u32::try_from(total).map_err(|_| index_overflow())?;
            }
        }
        let nnz = self.row_ptr[n] as usize;
        resize_for_overwrite(&mut self.col, nnz);
        resize_for_overwrite(&mut self.val, nnz);
        resize_for_overwrite(&mut self.coarse, n);
        // disjoint slices of the entries and coarse vector of each chunk of states
        let tasks = self.split(n, CHUNK);
        let row_ptr = tasks.first().map_or(&[0u32][..], |t| t.row_ptr);
        // a state with entries is non-terminal (the indicator `u` of the coarse space)
        let live = |j: usize| row_ptr[j + 1] > row_ptr[j];
        let work = |task: PolicyRowsMut| -> f64 {
            let (lo, c, v, q) = (task.lo, task.col, task.val, task.coarse);
            let (mut at, mut norm) = (0, 0.0);
            for (i, q) in q.iter_mut().enumerate() {
                let s = lo + i;
                let mut to_live = 0.0;
                for (r, w) in rows_of(s).filter(|&(_, w)| w != 0.0) {
                    let ks = entries(r);
                    let (cs, vs) = (&mut c[at..at + ks.len()], &mut v[at..at + ks.len()]);
                    to_live += write_row(cs, vs, &succ[ks.clone()], &prob[ks], gamma * w, live);
                    at += cs.len();
                }
                let end = (row_ptr[s + 1] - row_ptr[lo]) as usize;
                pad_state(&mut c[at..end], &mut v[at..end], s);
                at = end;
                *q = to_live;
                if live(s) {
                    norm += 1.0 - to_live;
                }
            }
            norm
        };
        let norms: Vec<f64> = if parallel {
            tasks.into_par_iter().map(work).collect()
        } else {
            tasks.into_iter().map(work).collect()
        };
        self.coarse_norm = norms.iter().sum();
        self.upper_mass.clear();
        self.upper_delta.iter_mut().for_each(Vec::clear);
        Ok(())
    }

    /// `M = γ Σ_a w(s,a) p(·|s,a)` from per-row weights (a policy μ).
    pub fn assemble(&mut self, model: &CompiledModel, row_weight: &[f64]) -> Result<()> {
        let (state_rows, ..) = model.arrays();
        self.rows.clear();
        self.deterministic_layout = false;
        self.fill(
            model,
            |s| (state_rows[s] as usize..state_rows[s + 1] as usize).map(|r| (r, row_weight[r])),
            Some(&|_| 0),
        )
    }

    /// `M = γ P_σ` for the deterministic policy taking row `rows[s]` in each state
    /// ([`NO_ROW`] at terminal states, which keep no entries).
    ///
    /// Also sets `c_σ(s) = c̄(s, σ(s))` for [`evaluate_by_sweeps`](Self::evaluate_by_sweeps).
    /// Each state with a row gets as many entries as its widest row (the spare ones zeros on
    /// the diagonal), so that when the last assembly was of a deterministic policy of the
    /// same model only the states whose row changed are rewritten.
    pub fn assemble_deterministic(&mut self, model: &CompiledModel, rows: &[u32]) -> Result<()> {
        let (state_rows, row_entries, succ, prob, row_cost, _) = model.arrays();
        // the policy held (the backups rewrite the rows whose action changed in place)
        if self.rows == rows {
            return Ok(());
        }
        if self.rows.len() == rows.len() {
            let (n, gamma) = (rows.len(), model.gamma());
            // a state without a row (NO_ROW) takes the full refill; any other row fits in place
            let replace = |chunk: &mut PolicyRowsMut, s: usize| {
                let r = rows[s] as usize;
                rows[s] != NO_ROW && {
                    let k = row_entries[r] as usize..row_entries[r + 1] as usize;
                    chunk.replace(s, rows[s], &succ[k.clone()], &prob[k], row_cost[r], gamma)
                }
            };
            let mut view = self.chunks_mut(n.max(1)).pop();
            let fits = view
                .as_mut()
                .is_some_and(|chunk| (0..n).all(|s| rows[s] == chunk.rows[s] || replace(chunk, s)));
            let delta = view.map_or(0.0, |chunk| chunk.coarse_delta);
            self.rows_replaced(delta);
            if fits {
                return Ok(());
            }
        }
        let live_row = |s: usize| rows[s] != NO_ROW && state_rows[s] < state_rows[s + 1];
        let width = |r: usize| (row_entries[r + 1] - row_entries[r]) as usize;
        let widest = |s: usize| {
            (state_rows[s] as usize..state_rows[s + 1] as usize)
                .map(width)
                .max()
                .unwrap_or(0)
        };
        // the slots depend on which states have a row alone: a layout of a deterministic policy
        // with the same such states is kept
        let n = rows.len();
        let row_ptr = &self.row_ptr;
        let same_layout = self.deterministic_layout
            && row_ptr.len() == n + 1
            && (0..n).all(|s| (row_ptr[s + 1] > row_ptr[s]) == live_row(s));
        let slots = |s: usize| if live_row(s) { widest(s) } else { 0 };
        self.fill(
            model,
            |s| live_row(s).then(|| (rows[s] as usize, 1.0)).into_iter(),
            (!same_layout).then_some(&slots),
        )?;
        self.deterministic_layout = true;
        resize_for_overwrite(&mut self.rows, rows.len());
        chunked(self.parallel, &mut self.rows, |lo, out| {
            out.copy_from_slice(&rows[lo..lo + out.len()]);
        });
        resize_for_overwrite(&mut self.cost, rows.len());
        self.refresh_costs(model);
        Ok(())
    }

    /// The matrix of the deterministic policy last assembled, cut into chunks of
    /// `chunk_states` states that can be read and rewritten in parallel (empty after a
    /// weighted assembly). The chunks' [`coarse_delta`](PolicyRowsMut::coarse_delta) must be
    /// reported afterwards ([`rows_replaced`](Self::rows_replaced)).
    pub fn chunks_mut(&mut self, chunk_states: usize) -> Vec<PolicyRowsMut<'_>> {
        self.split(self.rows.len(), chunk_states)
    }

    /// Views of chunks of `chunk_states` of the first `n` states (their costs and rows empty
    /// unless those hold `n` states).
    fn split(&mut self, n: usize, chunk_states: usize) -> Vec<PolicyRowsMut<'_>> {
        let mut chunks = Vec::with_capacity(n.div_ceil(chunk_states));
        let row_ptr = &self.row_ptr[..];
        let (mut col, mut val) = (&mut self.col[..], &mut self.val[..]);
        let mut coarse = &mut self.coarse[..];
        let sized = self.rows.len() == n && self.cost.len() == n;
        let (mut cost, mut rows) = if sized {
            (&mut self.cost[..], &mut self.rows[..])
        } else {
            (&mut [][..], &mut [][..])
        };
        let tracked = sized && self.upper_mass.len() == n;
        let count = n.div_ceil(chunk_states);
        if tracked && self.upper_delta.len() < count {
            self.upper_delta.resize_with(count, Vec::new);
        }
        let mut deltas = self.upper_delta.iter_mut().filter(|_| tracked);
        for lo in (0..n).step_by(chunk_states) {
            let hi = (lo + chunk_states).min(n);
            let len = (row_ptr[hi] - row_ptr[lo]) as usize;
            let states = if sized { hi - lo } else { 0 };
            let (c, rest) = std::mem::take(&mut col).split_at_mut(len);
            col = rest;
            let (v, rest) = std::mem::take(&mut val).split_at_mut(len);
            val = rest;
            let (q, rest) = std::mem::take(&mut coarse).split_at_mut(hi - lo);
            coarse = rest;
            let (k, rest) = std::mem::take(&mut cost).split_at_mut(states);
            cost = rest;
            let (r, rest) = std::mem::take(&mut rows).split_at_mut(states);
            rows = rest;
            chunks.push(PolicyRowsMut {
                lo,
                row_ptr,
                col: c,
                val: v,
                coarse: q,
                cost: k,
                rows: r,
                upper_delta: deltas.next(),
                coarse_delta: 0.0,
            });
        }
        chunks
    }

    /// Records that rows were rewritten through [`chunks_mut`](Self::chunks_mut): adds their
    /// coarse-norm change (the sum of the chunks' [`coarse_delta`](PolicyRowsMut::coarse_delta)).
    pub fn rows_replaced(&mut self, coarse_delta: f64) {
        self.coarse_norm += coarse_delta;
    }

    /// Adds the column-weight changes of the rows rewritten since the last Gauss–Seidel
    /// evaluation, chunk by chunk in order.
    fn apply_upper_delta(&mut self) {
        for deltas in &mut self.upper_delta {
            for &(j, dw) in deltas.iter() {
                self.upper_mass[j as usize] += dw;
            }
            deltas.clear();
        }
    }

    /// `Σ_k M(s, s'_k) x(s'_k)` over the stored entries of state `s`.
    #[inline(always)]
    fn row_dot(&self, s: usize, x: &[f64]) -> f64 {
        let (k0, k1) = (self.row_ptr[s] as usize, self.row_ptr[s + 1] as usize);
        dot_entries(&self.val[k0..k1], &self.col[k0..k1], x)
    }

    /// Solves `(I - M) x = c_σ` for the deterministic policy last assembled by
    /// sweeps `y = c + M x` of the policy operator, each followed by a one-dimensional coarse
    /// correction along `u`, the indicator of the non-terminal states:
    ///
    /// $$x \leftarrow c + M(x + \alpha u) = y + \alpha q,\qquad q = M u,\quad
    /// \alpha = \frac{u^\top r}{u^\top (I - M) u},\quad r = y - x,$$
    ///
    /// the Galerkin step that zeroes `uᵀ` of the residual. On random sparse models `M = γP_σ`
    /// has one eigenvalue near γ with an almost constant eigenvector and the others in a disk
    /// of radius well below γ: plain sweeps contract at γ, corrected ones at about that radius
    /// (a Krylov method cannot beat a disk either, and costs two products and several vector
    /// passes per step). Should the residual grow, the correction is switched off for the
    /// rest of the call, leaving the plain sweep, a γ-contraction in `‖·‖_∞`; `deflate =
    /// false` switches it off from the start (modified policy iteration's plain sweeps).
    ///
    /// Starts from `x`; stops when `‖y - x‖_∞ ≤ target` (then `x ← y`, whose residual is at
    /// most `γ ‖y - x‖_∞`) or after `max_sweeps` (at least one). Returns the sweeps and the
    /// last `‖y - x‖_∞`.
    pub fn evaluate_by_sweeps(
        &mut self,
        x: &mut Vec<f64>,
        target: f64,
        max_sweeps: usize,
        deflate: bool,
    ) -> (usize, f64) {
        let n = self.dim();
        assert!(self.cost.len() == n && x.len() == n);
        let Self {
            row_ptr,
            col,
            val,
            cost: c,
            coarse,
            coarse_norm,
            sweeps,
            parallel,
            ..
        } = self;
        let (mut deflate, mut last) = (deflate && *coarse_norm > 0.0, f64::INFINITY);
        // x of the sweep: the caller's at the first, then y + α q of the last one's y
        let mut alpha = None;
        let mut sweep = 0;
        let residual = loop {
            sweep += 1;
            let x0 = &*x;
            let refresh = |y: &[f64], x: &mut [f64]| match alpha {
                None => x.copy_from_slice(x0),
                Some(alpha) => {
                    for ((xs, &ys), &qs) in x.iter_mut().zip(y).zip(coarse.iter()) {
                        *xs = ys + alpha * qs;
                    }
                }
            };
            // y = c + M x, with max |r| and Σ_u r
            let kernel = |lo: usize, x: &[f64], out: &mut [f64]| -> (f64, f64) {
                let hi = lo + out.len();
                let (mut worst, mut sum) = (0.0f64, 0.0);
                let rows = row_ptr[lo..=hi].windows(2).zip(&c[lo..hi]).zip(&x[lo..hi]);
                for (yi, ((k, &cs), &xs)) in out.iter_mut().zip(rows) {
                    let (k0, k1) = (k[0] as usize, k[1] as usize);
                    *yi = cs + dot_entries(&val[k0..k1], &col[k0..k1], x);
                    let r = *yi - xs;
                    worst = max_nan(worst, r.abs());
                    if k1 > k0 {
                        sum += r;
                    }
                }
                (worst, sum)
            };
            let (worst, sum) = sweeps
                .sweep(n, CHUNK, *parallel, refresh, kernel)
                .into_iter()
                .fold((0.0, 0.0), |(w, t), (pw, ps)| (max_nan(w, pw), t + ps));
            if worst <= target || sweep >= max_sweeps || !worst.is_finite() {
                sweeps.take_last_output(x);
                break worst;
            }
            deflate &= worst <= last;
            last = worst;
            alpha = Some(if deflate { sum / *coarse_norm } else { 0.0 });
        };
        (sweep, residual)
    }

    /// Solves `(I - M) x = c_σ` for the deterministic policy last assembled by Gauss–Seidel
    /// sweeps in state order, `x(s) ← c(s) + Σ_j M(s,j) x(j)` with the values already
    /// updated, each followed by the coarse correction `x ← x + α u`,
    /// `α = uᵀ r / uᵀ (I - M) u`, that zeroes `uᵀ` of the residual (as in
    /// [`evaluate_by_sweeps`](Self::evaluate_by_sweeps), and switched off the same way should
    /// the change grow, except in the sweep right after the first correction, which spreads
    /// it). After a sweep that changed `x` by `d` the residual is
    /// `r(s) = Σ_{j ≥ s} M(s,j) d(j)`, so `uᵀ r = Σ_j w(j) d(j)` with the column weights
    /// `w(j) = Σ_{s ≤ j} M(s,j)`, and `‖r‖_∞ ≤ γ ‖d‖_∞`. Serial: on random sparse models a
    /// sweep contracts by about 0.38 against 0.52 for the deflated Jacobi sweep.
    ///
    /// Starts from `x`; stops when `‖d‖_∞ ≤ target` or after `max_sweeps` (at least one).
    /// Returns the sweeps and the last `‖d‖_∞`.
    pub fn evaluate_by_gauss_seidel(
        &mut self,
        x: &mut [f64],
        target: f64,
        max_sweeps: usize,
    ) -> (usize, f64) {
        let n = self.dim();
        assert!(self.cost.len() == n && x.len() == n);
        let rebuild = self.upper_mass.len() != n;
        if rebuild {
            self.upper_mass.resize(n, 0.0);
        } else {
            self.apply_upper_delta();
        }
        let Self {
            row_ptr,
            col,
            val,
            cost,
            coarse_norm,
            upper_mass,
            ..
        } = self;
        // the weights are complete at `j` once rows `0..=j` are in: built during the first sweep
        let mut rebuild = rebuild;
        let (mut deflate, mut last) = (*coarse_norm > 0.0, f64::INFINITY);
        let mut sweep = 0;
        loop {
            sweep += 1;
            let (mut worst, mut u_r) = (0.0f64, 0.0);
            for s in 0..n {
                let k = row_ptr[s] as usize..row_ptr[s + 1] as usize;
                let (col, val) = (&col[k.clone()], &val[k]);
                if rebuild {
                    for (&j, &m) in col.iter().zip(val).filter(|&(&j, _)| j as usize >= s) {
                        upper_mass[j as usize] += m;
                    }
                }
                let new = cost[s] + dot_entries(val, col, x);
                let d = new - x[s];
                x[s] = new;
                worst = max_nan(worst, d.abs());
                u_r += upper_mass[s] * d;
            }
            rebuild = false;
            if worst <= target || sweep >= max_sweeps || !worst.is_finite() {
                return (sweep, worst);
            }
            // the sweep after the first correction carries it to the neighbours: not compared
            deflate &= sweep == 2 || worst <= last;
            last = worst;
            if deflate {
                let alpha = u_r / *coarse_norm;
                for (s, xs) in x.iter_mut().enumerate() {
                    if row_ptr[s + 1] > row_ptr[s] {
                        *xs += alpha;
                    }
                }
            }
        }
    }

    /// `y = (I - M) x`, or `(I - M)ᵀ x` (serial: a scatter).
    fn apply(&self, transpose: bool, x: &[f64], y: &mut [f64]) {
        assert!(x.len() == self.dim() && y.len() == self.dim());
        if transpose {
            y.copy_from_slice(x);
            for (s, &xs) in x.iter().enumerate() {
                let (k0, k1) = (self.row_ptr[s] as usize, self.row_ptr[s + 1] as usize);
                for (&j, &v) in self.col[k0..k1].iter().zip(&self.val[k0..k1]) {
                    y[j as usize] -= v * xs;
                }
            }
        } else {
            chunked(self.parallel, y, |lo, out| {
                for (i, yi) in out.iter_mut().enumerate() {
                    *yi = x[lo + i] - self.row_dot(lo + i, x);
                }
            });
        }
    }
}

/// Writes one row's entries `M(s, j) = scale · p(j)` into `col`/`val` and returns their mass
/// on live (non-terminal) states.
#[inline]
fn write_row(
    col: &mut [u32],
    val: &mut [f64],
    succ: &[u32],
    prob: &[f64],
    scale: f64,
    live: impl Fn(usize) -> bool,
) -> f64 {
    col.copy_from_slice(succ);
    let mut to_live = 0.0;
    for ((m, &p), &j) in val.iter_mut().zip(prob).zip(succ) {
        *m = scale * p;
        if live(j as usize) {
            to_live += *m;
        }
    }
    to_live
}

/// Fills a state's spare slots with zeros on its diagonal.
#[inline]
fn pad_state(col: &mut [u32], val: &mut [f64], s: usize) {
    col.fill(s as u32);
    val.fill(0.0);
}

/// Makes `v` `n` long for a pass that writes every element. A buffer too small is replaced by
/// a zeroed allocation, whose pages the OS maps when they are first written: by that
/// (parallel) pass rather than by a serial fill here, which on a fresh buffer of a large model
/// costs more than the pass itself.
fn resize_for_overwrite<T: Copy + Default>(v: &mut Vec<T>, n: usize) {
    if v.capacity() < n {
        *v = vec![T::default(); n];
    } else {
        v.resize(n, T::default());
    }
}

/// `Σ_k val_k x(col_k)`, the common width of four unrolled.
#[inline(always)]
fn dot_entries(val: &[f64], col: &[u32], x: &[f64]) -> f64 {
    // SAFETY: every column is a successor index, checked against the number of states when
    // the model was compiled, and every caller passes `x` of that length (asserted by each).
    let at = |j: u32| unsafe { *x.get_unchecked(j as usize) };
    match (val, col) {
        (&[v0, v1, v2, v3], &[c0, c1, c2, c3]) => {
            (v0 * at(c0) + v1 * at(c1)) + (v2 * at(c2) + v3 * at(c3))
        }
        _ => val.iter().zip(col).map(|(&v, &j)| v * at(j)).sum(),
    }
}

/// States `lo..lo + rows.len()` of a deterministic [`PolicyMatrix`]: their entries, diagonal,
/// coarse vector, cost and row, to read and rewrite while other chunks do the same.
pub(crate) struct PolicyRowsMut<'a> {
    lo: usize,
    /// The whole matrix's row pointers (entries of state `s`: `row_ptr[s]..row_ptr[s + 1]`).
    row_ptr: &'a [u32],
    col: &'a mut [u32],
    val: &'a mut [f64],
    coarse: &'a mut [f64],
    cost: &'a mut [f64],
    rows: &'a mut [u32],
    /// Where the column-weight changes of the rows rewritten go, while the matrix keeps them.
    upper_delta: Option<&'a mut Vec<(u32, f64)>>,
    /// The change of `Σ_u (1 - q)` from the rows rewritten.
    pub coarse_delta: f64,
}

impl PolicyRowsMut<'_> {
    /// The entries of state `s` within this chunk's slices.
    fn entry_range(&self, s: usize) -> std::ops::Range<usize> {
        let base = self.row_ptr[self.lo] as usize;
        self.row_ptr[s] as usize - base..self.row_ptr[s + 1] as usize - base
    }

    /// `c_σ(s) + Σ_k M(s, s'_k) x(s'_k)`, the policy operator at `s`, when the policy takes
    /// `row` there (`None` otherwise).
    #[inline]
    pub fn policy_value(&self, s: usize, row: u32, x: &[f64]) -> Option<f64> {
        assert_eq!(x.len() + 1, self.row_ptr.len());
        let i = s - self.lo;
        (self.rows[i] == row).then(|| {
            let k = self.entry_range(s);
            self.cost[i] + dot_entries(&self.val[k.clone()], &self.col[k], x)
        })
    }

    /// Makes state `s` take row `row`, with successors `succ`, probabilities `prob` and
    /// expected cost `cost`, if its entries fit the state's slots and the state had a row
    /// before; returns whether it did.
    #[allow(clippy::too_many_arguments)]
    pub fn replace(
        &mut self,
        s: usize,
        row: u32,
        succ: &[u32],
        prob: &[f64],
        cost: f64,
        gamma: f64,
    ) -> bool {
        let i = s - self.lo;
        let slots = self.entry_range(s);
        if row == NO_ROW || self.rows[i] == NO_ROW || succ.len() > slots.len() {
            return false;
        }
        let row_ptr = self.row_ptr;
        let live = |j: usize| row_ptr[j + 1] > row_ptr[j];
        let (col, val) = (&mut self.col[slots.clone()], &mut self.val[slots]);
        // the column weights `w(j) = Σ_{s ≤ j} M(s,j)` lose the old entries, gain the new
        let mut track = |col: &[u32], val: &[f64], sign: f64| {
            if let Some(deltas) = self.upper_delta.as_mut() {
                let upper = col.iter().zip(val).filter(|&(&j, _)| j as usize >= s);
                deltas.extend(upper.map(|(&j, &m)| (j, sign * m)));
            }
        };
        track(col, val, -1.0);
        let (row_col, pad_col) = col.split_at_mut(succ.len());
        let (row_val, pad_val) = val.split_at_mut(succ.len());
        let to_live = write_row(row_col, row_val, succ, prob, gamma, live);
        pad_state(pad_col, pad_val, s);
        track(row_col, row_val, 1.0);
        self.coarse_delta += self.coarse[i] - to_live;
        self.coarse[i] = to_live;
        self.cost[i] = cost;
        self.rows[i] = row;
        true
    }
}

/// The row index of "no row" (terminal states) in a deterministic policy.
pub(crate) const NO_ROW: u32 = u32::MAX;

/// The norm a Krylov stopping rule is measured in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Norm {
    /// `‖r‖₂`.
    Euclidean,
    /// `‖r‖_∞`: with a sub-stochastic `P`, `‖V - V_exact‖_∞ ≤ ‖r‖_∞ / (1 - γ)`.
    Max,
}

impl Norm {
    fn of(self, v: &[f64]) -> f64 {
        match self {
            Norm::Euclidean => v.iter().map(|x| x * x).sum::<f64>().sqrt(),
            Norm::Max => v.iter().fold(0.0, |m: f64, x| m.max(x.abs())),
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Work vectors of [`bicgstab`].
#[derive(Default)]
struct KrylovWork {
    r: Vec<f64>,
    r_hat: Vec<f64>,
    p: Vec<f64>,
    v: Vec<f64>,
    y: Vec<f64>,
    s: Vec<f64>,
    z: Vec<f64>,
    t: Vec<f64>,
    /// The Jacobi preconditioner `1 / (I - M)(s,s)`, set by [`krylov_solve`].
    d: Vec<f64>,
}

/// When [`bicgstab`] stops: recursive residual at most `tol` in `norm`, or `max_iters`.
#[derive(Debug, Clone, Copy)]
struct Stop {
    norm: Norm,
    tol: f64,
    max_iters: usize,
}

/// Right-Jacobi-preconditioned BiCGSTAB (van der Vorst 1992) for `A x = b`, `A = I - M` or its
/// transpose, from the initial guess in `x`, until `stop` or a breakdown, with the
/// preconditioner in `w.d`. Returns the iterations. Per iteration: two products with `A` and
/// three fused vector passes.
fn bicgstab(
    m: &PolicyMatrix,
    transpose: bool,
    b: &[f64],
    x: &mut [f64],
    stop: Stop,
    w: &mut KrylovWork,
) -> usize {
    let Stop {
        norm,
        tol,
        max_iters,
    } = stop;
    let n = b.len();
    for buf in [
        &mut w.r,
        &mut w.r_hat,
        &mut w.p,
        &mut w.v,
        &mut w.y,
        &mut w.s,
        &mut w.z,
        &mut w.t,
    ] {
        buf.clear();
        buf.resize(n, 0.0);
    }
    let d = &w.d;
    m.apply(transpose, x, &mut w.t);
    for ((r, &bi), &ti) in w.r.iter_mut().zip(b).zip(&w.t) {
        *r = bi - ti;
    }
    if norm.of(&w.r) <= tol {
        return 0;
    }
    w.r_hat.copy_from_slice(&w.r);
    let (mut rho_old, mut alpha, mut omega) = (1.0, 1.0, 1.0);
    let mut rho = dot(&w.r_hat, &w.r);
    for it in 1..=max_iters {
        if !(rho.abs() > 0.0 && rho.is_finite() && omega != 0.0) {
            return it - 1;
        }
        let beta = (rho / rho_old) * (alpha / omega);
        // p = r + β (p - ω v), y = D⁻¹ p
        let rv_pairs = w.r.iter().zip(&w.v).zip(d);
        for ((p, y), ((&r, &v), &di)) in w.p.iter_mut().zip(w.y.iter_mut()).zip(rv_pairs) {
            *p = r + beta * (*p - omega * v);
            *y = di * *p;
        }
        m.apply(transpose, &w.y, &mut w.v);
        let rv = dot(&w.r_hat, &w.v);
        if !(rv.abs() > 0.0 && rv.is_finite()) {
            return it - 1;
        }
        alpha = rho / rv;
        // s = r - α v, z = D⁻¹ s
        let rv_pairs = w.r.iter().zip(&w.v).zip(d);
        for ((s, z), ((&r, &v), &di)) in w.s.iter_mut().zip(w.z.iter_mut()).zip(rv_pairs) {
            *s = r - alpha * v;
            *z = di * *s;
        }
        if norm.of(&w.s) <= tol {
            x.iter_mut()
                .zip(&w.y)
                .for_each(|(xi, yi)| *xi += alpha * yi);
            return it;
        }
        m.apply(transpose, &w.z, &mut w.t);
        let (ts, tt) = (dot(&w.t, &w.s), dot(&w.t, &w.t));
        omega = if tt > 0.0 { ts / tt } else { 0.0 };
        // x += α y + ω z, r = s - ω t, and the next ρ = (r̂, r)
        let mut next_rho = 0.0;
        for (xi, (&y, &z)) in x.iter_mut().zip(w.y.iter().zip(&w.z)) {
            *xi += alpha * y + omega * z;
        }
        let st = w.s.iter().zip(&w.t).zip(&w.r_hat);
        for (r, ((&s, &t), &r_hat)) in w.r.iter_mut().zip(st) {
            *r = s - omega * t;
            next_rho += r_hat * *r;
        }
        if norm.of(&w.r) <= tol {
            return it;
        }
        (rho_old, rho) = (rho, next_rho);
    }
    max_iters
}

/// BiCGSTAB restarts (from the current iterate, with a fresh shadow residual) after a
/// breakdown or when the true residual misses the target.
const KRYLOV_RESTARTS: usize = 4;

/// Solves `A x = b` (or `Aᵀ x = b`), `A = I - M`, to a *true* residual `‖b - A x‖ ≤ tol`
/// (or the rounding floor `1e-12 (‖x‖ + ‖b‖)`), restarting [`bicgstab`] if needed; accepts
/// `100 tol` after the last restart. Returns the iterations.
fn krylov_solve(
    m: &PolicyMatrix,
    work: &mut KrylovWork,
    transpose: bool,
    b: &[f64],
    x: &mut [f64],
    norm: Norm,
    tol: f64,
) -> Result<usize> {
    let max_iters = (20 * x.len().max(50)).min(100_000);
    m.inverse_diagonal(&mut work.d);
    let mut iterations = 0;
    let mut true_residual = f64::INFINITY;
    for _ in 0..KRYLOV_RESTARTS {
        let stop = Stop {
            norm,
            tol,
            max_iters,
        };
        iterations += bicgstab(m, transpose, b, x, stop, work);
        check_finite(x)?;
        // the recursive residual can drift from the true one after a near-breakdown
        m.apply(transpose, x, &mut work.t);
        work.t.iter_mut().zip(b).for_each(|(t, &bi)| *t = bi - *t);
        true_residual = norm.of(&work.t);
        let floor = 1e-12 * (norm.of(x) + norm.of(b));
        if true_residual <= tol.max(floor) {
            return Ok(iterations);
        }
    }
    if true_residual <= 100.0 * tol {
        return Ok(iterations);
    }
    Err(Error::LinearSolve {
        reason: format!("BiCGSTAB stagnated: true residual {true_residual:.3e} > {tol:.1e}"),
    })
}

/// The reusable policy-evaluation system `A = I - γ P_μ` and the backend that solves it.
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
    backend: Backend,
    choice: LinearSolverChoice,
}

fn lu_failure(e: impl std::fmt::Debug) -> Error {
    Error::LinearSolve {
        reason: format!("sparse LU: {e:?}"),
    }
}

impl PolicyEvaluator {
    /// Sets up the chosen backend for `model` (the union pattern and its analysis only for
    /// LU, or for `Auto` on models of at most `AUTO_ANALYSIS_MAX_STATES` (5,000) states).
    pub fn new(model: &CompiledModel, solver: LinearSolver) -> Result<Self> {
        let n = model.num_states();
        let mut union = None;
        let choice = match solver {
            // the minimum-degree analysis itself costs more than a Krylov solve on very large
            // patterns: beyond this size Auto goes iterative without it
            LinearSolver::Auto if n > AUTO_ANALYSIS_MAX_STATES => LinearSolverChoice {
                solver: LinearSolver::Krylov,
                predicted_fill: None,
            },
            LinearSolver::Auto => {
                let system = union.insert(UnionSystem::new(model)?);
                let nnz = system.values.len();
                let fill = predicted_fill(system.pattern.as_ref().transpose(), nnz)?;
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
                let union = match union {
                    Some(u) => u,
                    None => UnionSystem::new(model)?,
                };
                let reduced = Reduced::new(&union.pattern)?;
                let symbolic =
                    factorize_symbolic_lu(reduced.pattern.as_ref().transpose(), Default::default())
                        .map_err(lu_failure)?;
                let req = symbolic
                    .factorize_numeric_lu_scratch::<f64>(Par::Seq, Default::default())
                    .or(symbolic.solve_in_place_scratch::<f64>(1, Par::Seq));
                Backend::Lu {
                    union: Box::new(union),
                    symbolic: Box::new(symbolic),
                    numeric: Box::new(NumericLu::new()),
                    scratch: MemBuffer::try_new(req).map_err(lu_failure)?,
                    reduced: Box::new(reduced),
                }
            }
            _ => Backend::Krylov {
                matrix: Box::new(PolicyMatrix::new(true)),
                work: Box::default(),
            },
        };
        Ok(Self { backend, choice })
    }

    /// The route in use.
    pub fn choice(&self) -> LinearSolverChoice {
        self.choice
    }

    /// Whether the Krylov route's products run on all rayon threads (default: yes).
    pub fn set_parallel(&mut self, parallel: bool) {
        if let Backend::Krylov { matrix, .. } = &mut self.backend {
            matrix.parallel = parallel;
        }
    }

    /// Sets `A = I - γ Σ_a w(s,a) p(·|s,a)` from per-row weights (the policy μ) and refactors.
    pub fn assemble(&mut self, model: &CompiledModel, row_weight: &[f64]) -> Result<()> {
        match &mut self.backend {
            Backend::Lu {
                union,
                symbolic,
                numeric,
                scratch,
                reduced,
            } => {
                union.assemble(model, row_weight);
                reduced.gather(union.pattern.row_ptr(), &union.values);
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
                Ok(())
            }
            Backend::Krylov { matrix, .. } => matrix.assemble(model, row_weight),
        }
    }

    /// Sets `A = I - γ P_σ` for the deterministic policy taking row `rows[s]` in state `s`
    /// ([`NO_ROW`] at terminal states).
    pub fn assemble_deterministic(&mut self, model: &CompiledModel, rows: &[u32]) -> Result<()> {
        match &mut self.backend {
            Backend::Krylov { matrix, .. } => matrix.assemble_deterministic(model, rows),
            Backend::Lu { .. } => {
                let mut weights = vec![0.0; model.num_rows()];
                for &r in rows.iter().filter(|&&r| r != NO_ROW) {
                    weights[r as usize] = 1.0;
                }
                self.assemble(model, &weights)
            }
        }
    }

    /// Solves `A x = rhs` (`transpose = false`) or `Aᵀ x = rhs` to `‖rhs - A x‖₂ ≤ abs_tol`
    /// (Krylov; LU solves directly); `x` holds the warm start on entry (used by the Krylov
    /// route) and the solution on exit. Returns Krylov iterations (0 for LU).
    pub fn solve(
        &mut self,
        rhs: &[f64],
        x: &mut [f64],
        transpose: bool,
        abs_tol: f64,
    ) -> Result<usize> {
        self.solve_in(rhs, x, transpose, Norm::Euclidean, abs_tol)
    }

    /// [`solve`](Self::solve) with the Krylov stopping rule `‖rhs - A x‖_∞ ≤ max_tol`, which
    /// with `A = I - γP`, `P` sub-stochastic, bounds the error `‖x - A⁻¹ rhs‖_∞` by
    /// `max_tol / (1 - γ)` (and does not tighten with the number of states as ℓ2 does).
    pub fn solve_max_norm(&mut self, rhs: &[f64], x: &mut [f64], max_tol: f64) -> Result<usize> {
        self.solve_in(rhs, x, false, Norm::Max, max_tol)
    }

    fn solve_in(
        &mut self,
        rhs: &[f64],
        x: &mut [f64],
        transpose: bool,
        norm: Norm,
        tol: f64,
    ) -> Result<usize> {
        match &mut self.backend {
            Backend::Lu {
                union,
                symbolic,
                numeric,
                scratch,
                reduced,
            } => {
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
                                acc -= values[k] * x[col_idx[k] as usize];
                            }
                        }
                        x[u as usize] = acc / diag(u);
                    }
                }
                check_finite(x)?;
                Ok(0)
            }
            Backend::Krylov { matrix, work } => {
                krylov_solve(matrix, work, transpose, rhs, x, norm, tol)
            }
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::random::{RandomModel, RandomModelSpec};

    /// A full refill keeps the slot layout of the last deterministic assembly only while the
    /// same states have a row: after a weighted assembly, after `forget_policy` and with a
    /// state's row dropped, the matrix is the one a fresh assembly gives.
    #[test]
    fn a_refill_keeps_the_slot_layout_only_where_it_holds() {
        let random = RandomModel::new(RandomModelSpec {
            states: 9,
            actions_per_state: 3,
            actions: 3,
            seed: 4,
            ..Default::default()
        });
        let model = CompiledModel::new(&random).unwrap();
        let n = model.num_states();
        let first = policy_rows(&model, |r| r.start);
        let mut dropped = policy_rows(&model, |r| r.end - 1);
        let s = (0..n).find(|&s| dropped[s] != NO_ROW).unwrap();
        dropped[s] = NO_ROW;
        let weights = vec![0.5; model.num_rows()];
        let mut reused = PolicyMatrix::new(false);
        for rows in [&first, &dropped, &first] {
            for weighted in [false, true] {
                if weighted {
                    reused.assemble(&model, &weights).unwrap();
                }
                reused.forget_policy();
                reused.assemble_deterministic(&model, rows).unwrap();
                let mut fresh = PolicyMatrix::new(false);
                fresh.assemble_deterministic(&model, rows).unwrap();
                assert_eq!(reused.row_ptr, fresh.row_ptr);
                assert_eq!((&reused.col, &reused.val), (&fresh.col, &fresh.val));
                assert_eq!((&reused.coarse, &reused.cost), (&fresh.coarse, &fresh.cost));
                assert_eq!(reused.coarse_norm, fresh.coarse_norm);
            }
        }
    }

    /// On a model whose rows have different widths (few states, so repeated successors are
    /// merged), re-assembling a changed deterministic policy in place gives the same matrix
    /// as assembling it afresh: the same policy values and the same sweeps.
    #[test]
    fn in_place_reassembly_matches_a_fresh_one() {
        let random = RandomModel::new(RandomModelSpec {
            states: 7,
            actions_per_state: 3,
            actions: 3,
            seed: 11,
            ..Default::default()
        });
        let model = CompiledModel::new(&random).unwrap();
        let widths: Vec<usize> = (0..model.num_rows())
            .map(|r| model.entries(r).len())
            .collect();
        assert!(widths.iter().min() < widths.iter().max(), "{widths:?}");
        let (first, last) = (
            policy_rows(&model, |r| r.start),
            policy_rows(&model, |r| r.end - 1),
        );
        let mut reused = PolicyMatrix::new(false);
        reused.assemble_deterministic(&model, &first).unwrap();
        reused.assemble_deterministic(&model, &last).unwrap();
        let mut fresh = PolicyMatrix::new(false);
        fresh.assemble_deterministic(&model, &last).unwrap();
        let x: Vec<f64> = (0..model.num_states()).map(|s| s as f64 - 2.5).collect();
        let n = model.num_states();
        {
            let (a, b) = (reused.chunks_mut(n), fresh.chunks_mut(n));
            for s in 0..n {
                let value = a[0].policy_value(s, last[s], &x);
                assert_eq!(value, b[0].policy_value(s, last[s], &x));
                assert!(value.is_some() && (last[s] != NO_ROW || value == Some(0.0)));
                assert_eq!(a[0].policy_value(s, first[s].wrapping_add(1), &x), None);
            }
        }
        let (mut a, mut b) = (x.clone(), x);
        reused.evaluate_by_sweeps(&mut a, 0.0, 25, true);
        fresh.evaluate_by_sweeps(&mut b, 0.0, 25, true);
        // the coarse norm is updated by differences in place: equal up to rounding
        assert!((reused.coarse_norm - fresh.coarse_norm).abs() <= 1e-14 * fresh.coarse_norm);
        assert!(a
            .iter()
            .zip(&b)
            .all(|(p, q)| (p - q).abs() <= 1e-12 * (1.0 + q.abs())));
    }

    /// A deterministic policy of `model` taking each state's row `pick(rows)`.
    fn policy_rows(model: &CompiledModel, pick: fn(std::ops::Range<usize>) -> usize) -> Vec<u32> {
        (0..model.num_states())
            .map(|s| match model.rows(s) {
                r if r.is_empty() => NO_ROW,
                r => pick(r) as u32,
            })
            .collect()
    }

    /// `‖c_σ + M x - x‖_∞` of the deterministic policy assembled in `m`.
    fn residual(m: &PolicyMatrix, x: &[f64]) -> f64 {
        (0..x.len())
            .map(|s| (m.cost[s] + m.row_dot(s, x) - x[s]).abs())
            .fold(0.0, f64::max)
    }

    /// The parallel deflated Jacobi sweeps (a copy of the iterate per thread) give, on any
    /// number of threads, exactly the serial sweeps, whose residual `(I - M) x - c`, computed
    /// apart, is within the certified `γ ‖y - x‖_∞`.
    #[test]
    fn parallel_jacobi_sweeps_repeat_the_serial_ones_on_any_number_of_threads() {
        let random = RandomModel::new(RandomModelSpec {
            states: 3 * CHUNK + 100,
            terminal_states: 1,
            discount: 0.95,
            seed: 5,
            ..Default::default()
        });
        let model = CompiledModel::new(&random).unwrap();
        let n = model.num_states();
        let rows = policy_rows(&model, |r| r.end - 1);
        let solve = |parallel: bool, threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build();
            pool.unwrap().install(|| {
                let model = CompiledModel::new(&random).unwrap();
                let mut m = PolicyMatrix::new(parallel);
                m.assemble_deterministic(&model, &rows).unwrap();
                let mut x = vec![0.0; n];
                // a coarse first evaluation, then on to 1e-11 from where it got
                let first = m.evaluate_by_sweeps(&mut x, 1e-2, 500, true);
                let second = m.evaluate_by_sweeps(&mut x, 1e-11, 500, true);
                let r = residual(&m, &x);
                (first, second, x, r)
            })
        };
        let serial = solve(false, 1);
        assert!(serial.1 .1 <= 1e-11 && serial.1 .0 < 500);
        assert!(serial.3 <= model.gamma() * 1e-11 * (1.0 + 1e-9) + 1e-13);
        for threads in [2, 3] {
            assert_eq!(solve(true, threads), serial, "{threads} threads");
        }
    }

    /// Deflated Gauss–Seidel sweeps reach the policy's values (by the sparse LU) and their
    /// stopping rule certifies the true residual, `‖r‖_∞ ≤ γ ‖d‖_∞`; they need fewer sweeps
    /// than the deflated Jacobi sweeps (which they would not, were the coarse correction off).
    #[test]
    fn gauss_seidel_reaches_the_policy_values_and_certifies_its_residual() {
        for seed in 0..3 {
            let random = RandomModel::new(RandomModelSpec {
                states: 2000,
                terminal_states: 1,
                discount: 0.95,
                seed,
                ..Default::default()
            });
            let model = CompiledModel::new(&random).unwrap();
            let n = model.num_states();
            let rows = policy_rows(&model, |r| r.start + r.len() / 2);
            let mut m = PolicyMatrix::new(false);
            m.assemble_deterministic(&model, &rows).unwrap();
            let mut lu = PolicyEvaluator::new(&model, LinearSolver::SparseLu).unwrap();
            lu.assemble_deterministic(&model, &rows).unwrap();
            let mut exact = vec![0.0; n];
            lu.solve_max_norm(&m.cost.clone(), &mut exact, 1e-14)
                .unwrap();
            for target in [1e-3, 1e-6, 1e-11] {
                let mut x = vec![0.0; n];
                let (sweeps, change) = m.evaluate_by_gauss_seidel(&mut x, target, 500);
                assert!(change <= target && sweeps < 500);
                assert!(residual(&m, &x) <= model.gamma() * change * (1.0 + 1e-9) + 1e-13);
                let mut y = vec![0.0; n];
                let (jacobi, _) = m.evaluate_by_sweeps(&mut y, target, 500, true);
                assert!(
                    sweeps < jacobi,
                    "seed {seed}: {sweeps} vs {jacobi} sweeps to {target:e}"
                );
            }
            let mut x = vec![0.0; n];
            m.evaluate_by_gauss_seidel(&mut x, 1e-13, 500);
            let d = x
                .iter()
                .zip(&exact)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(d <= 1e-10, "seed {seed}: {d:e}");
        }
    }

    /// The column weights of the Gauss–Seidel correction, kept up to date through rows
    /// rewritten in place (by chunk views, as the backup does, and by an in-place assembly),
    /// match those built afresh for the new policy.
    #[test]
    fn column_weights_follow_rows_rewritten_in_place() {
        let random = RandomModel::new(RandomModelSpec {
            states: 50,
            seed: 9,
            ..Default::default()
        });
        let model = CompiledModel::new(&random).unwrap();
        let n = model.num_states();
        let (first, middle, last) = (
            policy_rows(&model, |r| r.start),
            policy_rows(&model, |r| r.start + r.len() / 2),
            policy_rows(&model, |r| r.end - 1),
        );
        let mut reused = PolicyMatrix::new(false);
        reused.assemble_deterministic(&model, &first).unwrap();
        reused.evaluate_by_gauss_seidel(&mut vec![0.0; n], 0.0, 1);
        // rewrite every other state's row through views of 7 states
        let (_, row_entries, succ, prob, row_cost, _) = model.arrays();
        let mut coarse_delta = 0.0;
        for mut view in reused.chunks_mut(7) {
            for s in (view.lo..view.lo + view.rows.len()).filter(|s| s % 2 == 0) {
                let r = middle[s] as usize;
                if r != NO_ROW as usize {
                    let k = row_entries[r] as usize..row_entries[r + 1] as usize;
                    let (next, p) = (&succ[k.clone()], &prob[k]);
                    assert!(view.replace(s, middle[s], next, p, row_cost[r], model.gamma()));
                }
            }
            coarse_delta += view.coarse_delta;
        }
        reused.rows_replaced(coarse_delta);
        let mixed: Vec<u32> = (0..n)
            .map(|s| if s % 2 == 0 { middle[s] } else { first[s] })
            .collect();
        assert_eq!(reused.rows, mixed);
        for rows in [&mixed, &last] {
            reused.assemble_deterministic(&model, rows).unwrap();
            let mut x = vec![0.0; n];
            reused.evaluate_by_gauss_seidel(&mut x, 0.0, 1);
            let mut fresh = PolicyMatrix::new(false);
            fresh.assemble_deterministic(&model, rows).unwrap();
            let mut y = vec![0.0; n];
            fresh.evaluate_by_gauss_seidel(&mut y, 0.0, 1);
            let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(p, q)| (p - q).abs() <= 1e-13);
            assert!(close(&reused.upper_mass, &fresh.upper_mass));
            assert!(reused.upper_mass.iter().any(|&w| w > 0.0));
            assert!(close(&x, &y));
        }
    }

    /// The Jacobi preconditioner of a randomised policy's matrix, read off its entries, is
    /// `1 / (1 - γ Σ_a w(s,a) p(s|s,a))` summed straight from the model's rows.
    #[test]
    fn inverse_diagonal_sums_the_self_loops_of_every_row() {
        let random = RandomModel::new(RandomModelSpec {
            states: 6,
            seed: 4,
            ..Default::default()
        });
        let model = CompiledModel::new(&random).unwrap();
        let weights: Vec<f64> = (0..model.num_rows())
            .map(|r| 1.0 / model.rows(model.row_state(r)).len() as f64)
            .collect();
        let mut matrix = PolicyMatrix::new(false);
        matrix.assemble(&model, &weights).unwrap();
        let mut d = Vec::new();
        matrix.inverse_diagonal(&mut d);
        let mut with_self_loop = 0;
        for (s, &ds) in d.iter().enumerate() {
            let self_loop: f64 = model
                .rows(s)
                .flat_map(|r| model.entries(r).map(move |k| (r, k)))
                .filter(|&(_, k)| model.successor(k) == s)
                .map(|(r, k)| model.gamma() * weights[r] * model.probability(k))
                .sum();
            with_self_loop += usize::from(self_loop > 0.0);
            assert!(
                (ds - 1.0 / (1.0 - self_loop)).abs() <= 1e-14 * ds,
                "state {s}"
            );
        }
        assert!(with_self_loop > 0);
    }
}
