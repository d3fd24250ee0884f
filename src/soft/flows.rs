//! The occupancy of a policy by components, and the flows through every transition on the
//! way (docs/math.md §3, §10).
//!
//! With the components in topological order (sources first) every flow into a component
//! comes from components already done: a trivial state's occupancy `w(s)` is final when its
//! step comes, a cyclic component's solves `(I - γP_π)_{CC}ᵀ w_C = ρ_C + inflow` by the LU of
//! its block. Each state then pushes
//!
//! $$w(s') \mathrel{+}= \gamma\, w(s)\,\pi(a|s)\,p(s'|s,a)$$
//!
//! to its successors outside its component, and hands the flow `ν = w(s) π(a|s) p(s'|s,a)`
//! of every entry (inside its component too) to an [`EntryFlow`]: the adjoint gradient's
//! cost terms `Σ ν ∂c/∂θ` come out of the same pass over the rows as the occupancy.
//!
//! A run of trivial states (one level of the layered schedule) reads the occupancy of its
//! own states only and writes that of other states only, so a long run is split among the
//! rayon threads, each adding its pushes and gradient terms into its own buffers (kept
//! between calls), which are summed after the run.

use crate::engine::block_triangular::BlockFactor;
use crate::engine::components::Step;
use crate::error::{Error, Result};
use crate::model::compiled::{CompiledModel, RowsRef};
use crate::model::distances::EntryGradient;
use rayon::prelude::*;
use std::collections::HashMap;

/// What a pass does with the flow `ν` of each transition entry besides pushing occupancy.
pub(crate) trait EntryFlow: Sync {
    /// Adds entry `k`'s share with flow `flow` into `grad`.
    fn add(&self, k: usize, flow: f64, grad: &mut [f64]);
}

/// The occupancy alone.
pub(crate) struct NoTerms;

impl EntryFlow for NoTerms {
    #[inline(always)]
    fn add(&self, _: usize, _: f64, _: &mut [f64]) {}
}

impl<const D: usize> EntryFlow for EntryGradient<'_, D> {
    #[inline(always)]
    fn add(&self, k: usize, flow: f64, grad: &mut [f64]) {
        EntryGradient::add(self, k, flow, grad)
    }
}

/// The LU factors of the cyclic components' blocks `(I - γP_π)_{CC}` at one policy, by
/// component.
pub(crate) type BlockFactors = HashMap<u32, BlockFactor>;

/// Per-thread buffers of the parallel runs: occupancy pushes (one per state) and gradient
/// terms (one per parameter component).
#[derive(Default)]
pub(crate) struct FlowScratch {
    chunks: Vec<(Vec<f64>, Vec<f64>)>,
}

/// A run of trivial states is split among threads when it has at least this many entries
/// and at least [`PARALLEL_RATIO`] times as many as the buffers its threads sum.
const PARALLEL_MIN_ENTRIES: usize = 1 << 16;
/// See [`PARALLEL_MIN_ENTRIES`].
const PARALLEL_RATIO: usize = 4;

/// One pass of [`Flows::run`]: the model and the row policy `π`.
pub(crate) struct Flows<'a, 'm> {
    pub model: &'a CompiledModel<'m>,
    pub policy: &'a [f64],
    /// Whether long runs of trivial states may use all rayon threads.
    pub parallel: bool,
}

impl Flows<'_, '_> {
    /// The occupancy `w = (I - γP_π)⁻ᵀ ρ` (see the module docs), adding every entry's flow
    /// through `terms` into `grad`. `factors` holds the block factors at `π` of the cyclic
    /// components it has (and gets those it lacks). Fails on a singular block (a
    /// non-finite occupancy).
    pub fn run<F: EntryFlow>(
        &self,
        factors: &mut BlockFactors,
        scratch: &mut FlowScratch,
        terms: &F,
        grad: &mut [f64],
    ) -> Result<Vec<f64>> {
        let model = self.model;
        let comps = model.components();
        let rows = model.rows_ref();
        let pass = (&rows, self.policy, model.gamma());
        let mut w = model.weights().to_vec();
        let mut block = Vec::new();
        for &step in comps.schedule().iter().rev() {
            match step {
                Step::Trivial { first, end } => {
                    let states = first as usize..end as usize;
                    if !self.run_in_parallel(states.clone(), &mut w, scratch, terms, grad) {
                        for s in states {
                            let ws = w[s];
                            push(pass, s, ws, &mut w, |_| true, terms, grad);
                        }
                    }
                }
                Step::Cyclic(c) => {
                    let factor = match factors.entry(c) {
                        std::collections::hash_map::Entry::Occupied(f) => f.into_mut(),
                        std::collections::hash_map::Entry::Vacant(slot) => {
                            slot.insert(BlockFactor::new(model, &comps, c as usize, self.policy)?)
                        }
                    };
                    let states = comps.states(c as usize);
                    block.clear();
                    block.extend(states.iter().map(|&s| w[s as usize]));
                    factor.solve_in_place(&mut block, true);
                    for (&s, &x) in states.iter().zip(&block) {
                        w[s as usize] = x;
                    }
                    let outside = |t: usize| comps.component_of(t) != c as usize;
                    for &s in states {
                        let s = s as usize;
                        let ws = w[s];
                        push(pass, s, ws, &mut w, outside, terms, grad);
                    }
                }
            }
        }
        if let Some(s) = w.iter().position(|x| !x.is_finite()) {
            return Err(Error::LinearSolve {
                reason: format!(
                    "the occupancy system of a component is singular: w({s}) = {}",
                    w[s]
                ),
            });
        }
        Ok(w)
    }

    /// The pushes of the trivial states `states` split among the rayon threads, when the
    /// run is long enough (see [`PARALLEL_MIN_ENTRIES`]); returns whether it ran.
    fn run_in_parallel<F: EntryFlow>(
        &self,
        states: std::ops::Range<usize>,
        w: &mut [f64],
        scratch: &mut FlowScratch,
        terms: &F,
        grad: &mut [f64],
    ) -> bool {
        let threads = rayon::current_num_threads();
        let rows = self.model.rows_ref();
        let first_entry = rows.row_entries[rows.state_rows[states.start] as usize] as usize;
        let end_entry = rows.row_entries[rows.state_rows[states.end] as usize] as usize;
        let entries = end_entry - first_entry;
        let buffers = threads * (w.len() + grad.len());
        if !self.parallel
            || threads < 2
            || entries < PARALLEL_MIN_ENTRIES
            || entries < PARALLEL_RATIO * buffers
        {
            return false;
        }
        scratch.chunks.resize_with(threads, Default::default);
        let len = states.len().div_ceil(threads);
        let (occupancy, parameters): (&[f64], usize) = (w, grad.len());
        let (policy, gamma) = (self.policy, self.model.gamma());
        scratch
            .chunks
            .par_iter_mut()
            .enumerate()
            .for_each(|(i, (pushed, partial))| {
                pushed.clear();
                pushed.resize(occupancy.len(), 0.0);
                partial.clear();
                partial.resize(parameters, 0.0);
                let lo = (states.start + i * len).min(states.end);
                let hi = (lo + len).min(states.end);
                let pass = (&rows, policy, gamma);
                for (s, &ws) in occupancy.iter().enumerate().take(hi).skip(lo) {
                    push(pass, s, ws, pushed, |_| true, terms, partial);
                }
            });
        for (pushed, partial) in &scratch.chunks {
            w.iter_mut().zip(pushed).for_each(|(x, d)| *x += d);
            grad.iter_mut().zip(partial).for_each(|(g, d)| *g += d);
        }
        true
    }
}

/// Pushes `γ w(s) π p` from state `s` (occupancy `ws`) into `out` along the entries whose
/// successor `outside` keeps, and every entry's flow `w(s) π p` through `terms` into `grad`
/// (`rows` and the row policy `policy` taken apart from the model, so that parallel tasks
/// can share them).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn push<F: EntryFlow>(
    (rows, policy, gamma): (&RowsRef, &[f64], f64),
    s: usize,
    ws: f64,
    out: &mut [f64],
    outside: impl Fn(usize) -> bool,
    terms: &F,
    grad: &mut [f64],
) {
    if ws == 0.0 {
        return;
    }
    for r in rows.rows(s) {
        let flow_row = ws * policy[r];
        if flow_row == 0.0 {
            continue;
        }
        let pushed = gamma * flow_row;
        for k in rows.entries(r) {
            let t = rows.succ[k] as usize;
            if outside(t) {
                out[t] += pushed * rows.prob[k];
            }
            terms.add(k, flow_row * rows.prob[k], grad);
        }
    }
}
