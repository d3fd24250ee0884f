//! The soft and hard Bellman backups over a [`CompiledModel`] (MATH.md §2).
//!
//! One soft backup of a non-terminal state computes, for its rows,
//!
//! $$\Lambda(s,a) = \textstyle\sum_{s'} p\,[c + \tfrac{\gamma}{\beta}\log p + \gamma V(s')],\qquad
//! (TV)(s) = m - \frac{\gamma}{\beta}\log\sum_{a\in A(s)} e^{-\frac{\beta}{\gamma}(\Lambda(s,a) - m)},
//! \quad m = \min_a \Lambda(s,a),$$
//!
//! with the per-state minimum subtracted so that no exponent is positive. The Gibbs policy is
//! then `μ(a|s) = exp(-(β/γ)(Λ(s,a) - (TV)(s)))`, with `log μ` available exactly.

use crate::compiled::CompiledModel;
use rayon::prelude::*;

/// States per parallel task; below two chunks the sweep runs on the calling thread.
const CHUNK_STATES: usize = 2048;

/// `γ` and `β` of a soft backup, with the two ratios it uses.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Temperature {
    pub gamma: f64,
    /// `γ/β`.
    pub gamma_over_beta: f64,
    /// `β/γ`.
    pub beta_over_gamma: f64,
}

impl Temperature {
    pub fn new(gamma: f64, beta: f64) -> Self {
        Self {
            gamma,
            gamma_over_beta: gamma / beta,
            beta_over_gamma: beta / gamma,
        }
    }
}

/// A raw pointer that may cross threads: each task writes a disjoint range.
#[derive(Clone, Copy)]
struct SharedMut(*mut f64);
// SAFETY: only used by `for_each_state_chunk`, whose tasks write disjoint index ranges.
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

impl SharedMut {
    /// Element `i` (a method, so closures capture the whole `Sync` wrapper).
    #[inline(always)]
    fn at(self, i: usize) -> *mut f64 {
        // SAFETY: callers stay within the buffer the pointer came from.
        unsafe { self.0.add(i) }
    }
}

/// Runs `kernel(s, rows_out)` for every state, where `rows_out` is the slice of a row-indexed
/// output belonging to `s`, and stores its return value in `state_out[s]`; returns the
/// maximum of `score(s, value)` over states. Runs in parallel over chunks of states.
fn for_each_state_chunk<K, S>(
    model: &CompiledModel,
    state_out: &mut [f64],
    row_out: &mut [f64],
    parallel: bool,
    kernel: K,
    score: S,
) -> f64
where
    K: Fn(usize, &mut [f64]) -> f64 + Sync,
    S: Fn(usize, f64) -> f64 + Sync,
{
    let n = model.num_states();
    debug_assert_eq!(state_out.len(), n);
    debug_assert_eq!(row_out.len(), model.num_rows());
    let (state_rows, ..) = model.arrays();
    let states = SharedMut(state_out.as_mut_ptr());
    let rows = SharedMut(row_out.as_mut_ptr());
    let run = |chunk: usize| -> f64 {
        let (lo, hi) = (chunk * CHUNK_STATES, ((chunk + 1) * CHUNK_STATES).min(n));
        let mut worst = 0.0f64;
        for s in lo..hi {
            let (r0, r1) = (state_rows[s] as usize, state_rows[s + 1] as usize);
            // SAFETY: states `lo..hi` and their rows `r0..r1` belong to this chunk only, and
            // both buffers outlive the call.
            let (out_rows, out_state) = unsafe {
                (
                    std::slice::from_raw_parts_mut(rows.at(r0), r1 - r0),
                    &mut *states.at(s),
                )
            };
            let value = kernel(s, out_rows);
            worst = worst.max(score(s, value));
            *out_state = value;
        }
        worst
    };
    let chunks = n.div_ceil(CHUNK_STATES);
    if parallel && chunks > 1 {
        (0..chunks)
            .into_par_iter()
            .map(run)
            .reduce(|| 0.0, f64::max)
    } else {
        (0..chunks).map(run).fold(0.0, f64::max)
    }
}

/// `Σ_k p_k V(s'_k)` over the entries of row `r`.
#[inline(always)]
fn expected_next_value(
    row_entries: &[u32],
    succ: &[u32],
    prob: &[f64],
    r: usize,
    v: &[f64],
) -> f64 {
    let (k0, k1) = (row_entries[r] as usize, row_entries[r + 1] as usize);
    let mut acc = 0.0;
    for k in k0..k1 {
        acc += prob[k] * v[succ[k] as usize];
    }
    acc
}

/// One soft (Jacobi) backup: `tv = T(v)`, `lambda = Λ(v)`. Returns `‖T(v) - v‖_∞`.
pub(crate) fn soft_backup(
    model: &CompiledModel,
    t: Temperature,
    v: &[f64],
    tv: &mut [f64],
    lambda: &mut [f64],
    parallel: bool,
) -> f64 {
    let (state_rows, row_entries, succ, prob, row_cost, row_plogp) = model.arrays();
    let kernel = |s: usize, lam: &mut [f64]| -> f64 {
        let r0 = state_rows[s] as usize;
        if lam.is_empty() {
            return 0.0; // terminal
        }
        let mut m = f64::INFINITY;
        for (i, q) in lam.iter_mut().enumerate() {
            let r = r0 + i;
            *q = row_cost[r]
                + t.gamma_over_beta * row_plogp[r]
                + t.gamma * expected_next_value(row_entries, succ, prob, r, v);
            m = m.min(*q);
        }
        let mut z = 0.0;
        for q in lam.iter() {
            z += (-(t.beta_over_gamma) * (q - m)).exp();
        }
        m - t.gamma_over_beta * z.ln()
    };
    for_each_state_chunk(model, tv, lambda, parallel, kernel, |s, x| (x - v[s]).abs())
}

/// One hard backup `tv(s) = min_a Σ p (c + γ v(s'))`, `q = Q(v)`. Returns `‖T(v) - v‖_∞`.
pub(crate) fn hard_backup(
    model: &CompiledModel,
    v: &[f64],
    tv: &mut [f64],
    q: &mut [f64],
    parallel: bool,
) -> f64 {
    let (state_rows, row_entries, succ, prob, row_cost, _) = model.arrays();
    let gamma = model.gamma();
    let kernel = |s: usize, qs: &mut [f64]| -> f64 {
        let r0 = state_rows[s] as usize;
        let mut m = if qs.is_empty() { 0.0 } else { f64::INFINITY };
        for (i, x) in qs.iter_mut().enumerate() {
            let r = r0 + i;
            *x = row_cost[r] + gamma * expected_next_value(row_entries, succ, prob, r, v);
            m = m.min(*x);
        }
        m
    };
    for_each_state_chunk(model, tv, q, parallel, kernel, |s, x| (x - v[s]).abs())
}

/// `log μ(a|s) = -(β/γ)(Λ(s,a) - V(s))` for every row, with `V = T(v)` from the same backup.
pub(crate) fn gibbs_log_policy(
    model: &CompiledModel,
    t: Temperature,
    lambda: &[f64],
    tv: &[f64],
    log_policy: &mut [f64],
) {
    for s in 0..model.num_states() {
        for r in model.rows(s) {
            log_policy[r] = -t.beta_over_gamma * (lambda[r] - tv[s]);
        }
    }
}

/// The arg-min row of each non-terminal state (`None` for terminal states); ties go to the
/// first admissible action.
pub(crate) fn argmin_rows(model: &CompiledModel, q: &[f64]) -> Vec<Option<usize>> {
    (0..model.num_states())
        .map(|s| {
            model
                .rows(s)
                .fold(None, |best: Option<usize>, r| match best {
                    Some(b) if q[b] <= q[r] => Some(b),
                    _ => Some(r),
                })
        })
        .collect()
}
