//! The compact matrix of a policy, `M = γ P_μ`, that the Krylov solver multiplies and the
//! hard solver's evaluation sweeps (the `sweeps` module) iterate on.
//!
//! `PolicyMatrix` keeps only the rows `(s,a)` of nonzero weight (a deterministic policy keeps
//! one row per state: 4 entries instead of the 16 of the union pattern on the random benchmark
//! models), with 32-bit columns, and its kernels run in parallel over chunks of states. A
//! deterministic policy gives every state with a row as many slots as its widest row, so
//! that the backups can rewrite the rows whose action changed in place
//! ([`PolicyRowsMut`]).
//!
//! A deterministic row that only stays, `p(s|s,a) = 1` (an absorbing state written as
//! self-loops instead of a terminal one, as the array forms of other MDP libraries write
//! it), has the closed-form value `V_σ(s) = c̄(s,a)/(1 − γ)` when `γ < 1`: such a state keeps
//! no entries and that value as its cost, so that sweeps reach it in one step and the coarse
//! correction leaves it alone (the products of the Krylov solver add its diagonal `γ` back,
//! so that they multiply by `I - γ P_σ` exactly). Swept as a row, its error would only shrink by `γ` per sweep
//! and stay `1/(1 − γ)` times its residual, which on the 10⁵-state benchmark model in array
//! form made hard policy iteration take 16 steps instead of 10.

use crate::engine::index_overflow;
use crate::engine::replicated::ReplicatedSweeps;
use crate::error::Result;
use crate::model::compiled::CompiledModel;
use rayon::prelude::*;

/// States per parallel task of the [`PolicyMatrix`] kernels.
pub(super) const CHUNK: usize = 4096;

/// Runs `f(offset, chunk)` over consecutive chunks of `data` of [`CHUNK`] elements, on all
/// rayon threads when `parallel` is set and there are at least two chunks.
fn chunked<T: Send>(parallel: bool, data: &mut [T], f: impl Fn(usize, &mut [T]) + Sync) {
    if parallel && data.len() > CHUNK {
        data.par_chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(i, out)| f(i * CHUNK, out));
    } else {
        data.chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(i, out)| f(i * CHUNK, out));
    }
}

/// The discounted transition matrix of a (possibly randomised) policy,
/// `M(s, s') = γ Σ_a w(s,a) p(s'|s,a)`, in CSR form with 32-bit columns and only the rows
/// `(s,a)` of nonzero weight (entries of different actions to the same successor are kept
/// apart rather than merged). Policy evaluation solves `(I - M) V = r`.
#[derive(Default)]
pub(crate) struct PolicyMatrix {
    pub(super) row_ptr: Vec<u32>,
    pub(super) col: Vec<u32>,
    pub(super) val: Vec<f64>,
    /// `q = M u`, `u` the indicator of the states with entries (the non-terminal ones): the
    /// coarse space of [`evaluate_by_sweeps`](Self::evaluate_by_sweeps).
    pub(super) coarse: Vec<f64>,
    /// `uᵀ (I - M) u = Σ_{s: u(s)=1} (1 - q(s))`.
    pub(super) coarse_norm: f64,
    /// `w(j) = Σ_{s ≤ j} M(s, j)`, which gives `uᵀ r = Σ_j w(j) d(j)` after a Gauss–Seidel
    /// sweep that changed `x` by `d` (empty until the first such sweep after a full assembly,
    /// which builds it).
    pub(super) upper_mass: Vec<f64>,
    /// Per chunk of [`chunks_mut`](Self::chunks_mut), the changes `(j, Δw(j))` of the rows
    /// rewritten there, not yet added to `upper_mass` (kept only while that is built).
    pub(super) upper_delta: Vec<Vec<(u32, f64)>>,
    /// The iterates of [`evaluate_by_sweeps`](Self::evaluate_by_sweeps), one copy per thread.
    pub(super) sweeps: ReplicatedSweeps,
    /// The deterministic policy last assembled (empty after a weighted assembly).
    rows: Vec<u32>,
    /// Its cost `c_σ` (`c̄/(1 − γ)` at the closed-form states).
    pub(super) cost: Vec<f64>,
    /// The states of the deterministic policy held whose row only stays ([`closed_form`]):
    /// no entries, their diagonal `γ` left out of `M`.
    closed: Vec<u32>,
    /// `γ` of the deterministic policy held.
    gamma: f64,
    /// Whether `row_ptr` gives each state with a row as many slots as its widest row (and
    /// the others none), the layout of every deterministic assembly.
    deterministic_layout: bool,
    pub(super) parallel: bool,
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
    /// terminal states, `c̄/(1 − γ)` at [closed-form](closed_form) ones): after an assembly,
    /// and after the parameters moved (the entries depend on the transitions alone, which
    /// stay).
    pub fn refresh_costs(&mut self, model: &CompiledModel) {
        if self.rows.len() != self.cost.len() {
            return;
        }
        let row_cost = model.rows_ref().row_cost;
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
        for &s in &self.closed {
            self.cost[s as usize] /= 1.0 - self.gamma;
        }
    }

    /// Whether the sweeps and assemblies run in parallel.
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    /// Number of states.
    pub(super) fn dim(&self) -> usize {
        self.coarse.len()
    }

    /// `1 / (I - M)(s,s)` (1 where that diagonal vanishes), the Jacobi preconditioner of
    /// [`bicgstab`](super::krylov).
    pub(super) fn inverse_diagonal(&self, out: &mut Vec<f64>) {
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
        for &s in &self.closed {
            out[s as usize] = 1.0 / (1.0 - self.gamma);
        }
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
        let arrays = model.rows_ref();
        let (succ, prob) = (arrays.succ, arrays.prob);
        let entries = |r: usize| arrays.entries(r);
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
        let arrays = model.rows_ref();
        self.rows.clear();
        self.closed.clear();
        self.deterministic_layout = false;
        self.fill(
            model,
            |s| arrays.rows(s).map(|r| (r, row_weight[r])),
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
        let arrays = model.rows_ref();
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
                    let (k, cost) = (arrays.entries(r), arrays.row_cost[r]);
                    chunk.replace(
                        s,
                        rows[s],
                        &arrays.succ[k.clone()],
                        &arrays.prob[k],
                        cost,
                        gamma,
                    )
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
        let gamma = model.gamma();
        let live_row = |s: usize| {
            rows[s] != NO_ROW
                && !arrays.rows(s).is_empty()
                && !closed_form(&arrays.succ[arrays.entries(rows[s] as usize)], s, gamma)
        };
        let widest = |s: usize| {
            let width = |r: usize| arrays.entries(r).len();
            arrays.rows(s).map(width).max().unwrap_or(0)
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
        self.gamma = gamma;
        self.closed.clear();
        self.closed.extend((0..n as u32).filter(|&s| {
            let r = rows[s as usize];
            r != NO_ROW && closed_form(&arrays.succ[arrays.entries(r as usize)], s as usize, gamma)
        }));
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

    /// `Σ_k M(s, s'_k) x(s'_k)` over the stored entries of state `s`.
    #[inline(always)]
    pub(super) fn row_dot(&self, s: usize, x: &[f64]) -> f64 {
        let (k0, k1) = (self.row_ptr[s] as usize, self.row_ptr[s + 1] as usize);
        dot_entries(&self.val[k0..k1], &self.col[k0..k1], x)
    }

    /// `y = (I - M) x`, or `(I - M)ᵀ x` (serial: a scatter), with the diagonal `γ` of the
    /// closed-form states that `M` leaves out: the product of `I - γ P_σ` itself.
    pub(super) fn apply(&self, transpose: bool, x: &[f64], y: &mut [f64]) {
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
        for &s in &self.closed {
            y[s as usize] -= self.gamma * x[s as usize];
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
pub(super) fn dot_entries(val: &[f64], col: &[u32], x: &[f64]) -> f64 {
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
    /// `row` there (`None` otherwise, and at a [closed-form](closed_form) state, whose cost
    /// is its value rather than its backup's).
    #[inline]
    pub fn policy_value(&self, s: usize, row: u32, x: &[f64]) -> Option<f64> {
        assert_eq!(x.len() + 1, self.row_ptr.len());
        let i = s - self.lo;
        let k = self.entry_range(s);
        (self.rows[i] == row && (row == NO_ROW || !k.is_empty()))
            .then(|| self.cost[i] + dot_entries(&self.val[k.clone()], &self.col[k], x))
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
        if row == NO_ROW
            || self.rows[i] == NO_ROW
            || succ.len() > slots.len()
            || closed_form(succ, s, gamma)
        {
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

/// Whether a deterministic row of state `s` with successors `succ` is evaluated in closed
/// form: it only stays (`p(s|s,a) = 1`, successors being merged) and `γ < 1`, so that
/// `V_σ(s) = c̄(s,a)/(1 − γ)` (see the module docs).
#[inline]
fn closed_form(succ: &[u32], s: usize, gamma: f64) -> bool {
    gamma < 1.0 && matches!(succ, [only] if *only as usize == s)
}

/// The row index of "no row" (terminal states) in a deterministic policy.
pub(crate) const NO_ROW: u32 = u32::MAX;

#[cfg(test)]
pub(crate) mod tests {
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
    pub(crate) fn policy_rows(
        model: &CompiledModel,
        pick: fn(std::ops::Range<usize>) -> usize,
    ) -> Vec<u32> {
        (0..model.num_states())
            .map(|s| match model.rows(s) {
                r if r.is_empty() => NO_ROW,
                r => pick(r) as u32,
            })
            .collect()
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
        let arrays = model.rows_ref();
        let mut coarse_delta = 0.0;
        for mut view in reused.chunks_mut(7) {
            for s in (view.lo..view.lo + view.rows.len()).filter(|s| s % 2 == 0) {
                let r = middle[s] as usize;
                if r != NO_ROW as usize {
                    let k = arrays.entries(r);
                    let (next, p) = (&arrays.succ[k.clone()], &arrays.prob[k]);
                    let cost = arrays.row_cost[r];
                    assert!(view.replace(s, middle[s], next, p, cost, model.gamma()));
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
