//! One streaming pass over an acyclic model whose costs are compiled squared-distance terms
//! (docs/math.md §10, "Layers"; docs/annealing.md, "One pass per round").
//!
//! When every strongly connected component is trivial, the layered schedule solves the soft
//! (or hard) fixed point exactly in one backup per run of states, and the states that no
//! entry enters (the **sources**: points, users) have the occupancy `w(s) = ρ(s)` before
//! anything is solved. So one pass in schedule order can, state by state, evaluate the costs
//! `c_k = c₀_k + Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` at a parameter vector θ, back the state up,
//!
//! $$\Lambda(s,a) = \textstyle\sum_k p_k\,c_k + \tfrac{\gamma}{\beta}\sum_k p_k\log p_k \,+\,
//! \gamma\sum_k p_k V(s'_k),\qquad
//! V(s) = m - \tfrac{\gamma}{\beta}\log\sum_a e^{-\frac{\beta}{\gamma}(\Lambda(s,a) - m)}$$
//!
//! (hard: `V(s) = min_a Σ_k p_k (c_k + γ V(s'_k))`, the first minimising action), take its
//! Gibbs policy `μ` (hard: the arg-min) and, for a source, hand every flow
//! `ν_k = w(s) μ(a|s) p_k` of its entries to the caller's sink term by term (coefficient
//! `ν_k w_i` of `‖θ_{A_i} - θ_{B_i}‖²`, the centroid update's quadratic) and push `γ ν_k` into
//! the occupancy of the successor — without arrays of costs, `Λ`, policy or occupancy
//! over the model's entries (the costs and `Λ` of a block of 64 states stay in L1). The few entered states (a terminal, relays) keep their policy, and a second pass
//! over them in the opposite order (sources first) finishes their occupancy and flows.
//!
//! The pass reads the compiled model's rows and terms and the rest `c₀` of its last full cost
//! evaluation: it is exact for any θ that differs from the compiled parameters in
//! manipulable blocks only (or in any block when the model declares `c₀` constant), and it
//! agrees with the solver's route (costs, layered backup, occupancy, flow terms) to rounding.
//!
//! Where every row is one entry with one term (one-hop clustering) the pass reads entry and
//! term `r` of row `r` directly. Only the exponents at or above the exponential's flush
//! threshold are computed and visited (the others are exactly 0, and a sum of at least 1
//! does not change without them). The hard pass keeps Hamerly's bounds between passes
//! ([`Bounds`]): a source whose rows are one weighted distance each keeps its row, computed
//! alone, while its distance stays below the lower bound of the others'. All three give the
//! general arithmetic's results bit for bit.

use std::sync::Arc;

use crate::engine::bellman::{exp_in_place, expected_value, ln_in_place, Temperature, EXP_FLUSH};
use crate::engine::components::Step;
use crate::engine::policy_matrix::NO_ROW;
use crate::error::Result;
use crate::hard::HardEvaluation;
use crate::model::compiled::{CompiledModel, RowsRef};
use crate::model::distances::{SquaredDistances, Term};
use crate::model::geometry::squared_distance;

/// States per block of the soft pass: their `Λ` and exponentials stay in L1.
const BLOCK_STATES: usize = 64;

/// Which fixed point a [`LayeredPass`] evaluates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Objective {
    /// The soft fixed point at this β (the free energy `𝒱 = Σ ρ V`).
    Soft(f64),
    /// The hard (β → ∞) fixed point: optimal deterministic routes, the hard cost.
    Hard,
}

/// The schedule and buffers of the pass (see the module docs), for one compiled model.
#[derive(Debug, Clone)]
pub(crate) struct LayeredPass {
    terms: Arc<SquaredDistances>,
    /// The runs of trivial states, in schedule order.
    runs: Vec<(u32, u32)>,
    /// Whether every row has one entry (entry `k` of row `r` is `r`) with one term (term
    /// `r`): the pass then reads the rows' arrays directly, without their entry ranges.
    one_each: bool,
    /// Whether some entry enters each state and it has rows (the states whose occupancy a
    /// pass accumulates; the others are sources, or terminal).
    entered: Vec<bool>,
    /// `V` of every state at the last pass.
    values: Vec<f64>,
    /// The occupancy `w`, accumulated during a pass.
    occupancy: Vec<f64>,
    /// `μ` of the rows of entered states (soft), indexed by row.
    policy: Vec<f64>,
    /// The chosen row of every state at the last hard pass ([`NO_ROW`] at terminal states).
    routes: Vec<u32>,
    /// The bounds that let a hard pass keep a state's row without comparing its others
    /// (`None` unless [`one_each`](Self::one_each)).
    bounds: Option<Bounds>,
    /// Block buffers: the entries' costs, `Λ`, the shifted exponents and the per-state sums.
    costs: Vec<f64>,
    lambda: Vec<f64>,
    shifted: Vec<f64>,
    sums: Vec<f64>,
    /// The rows of the block's exponents in `shifted`, and where each state's end.
    kept: Vec<u32>,
    kept_ends: Vec<u32>,
}

impl LayeredPass {
    /// The pass of `model`, or `None` where it does not apply: a cyclic component, or costs
    /// that are not all compiled squared-distance terms.
    pub(crate) fn new(model: &CompiledModel) -> Result<Option<Self>> {
        let Some(terms) = model.squared_distances()? else {
            return Ok(None);
        };
        let comps = model.components();
        if comps.largest_cyclic() > 0 {
            return Ok(None);
        }
        let runs = comps
            .schedule()
            .iter()
            .filter_map(|step| match *step {
                Step::Trivial { first, end } => Some((first, end)),
                Step::Cyclic(_) => None,
            })
            .collect();
        let (n, rows) = (model.num_states(), model.num_rows());
        // (a terminal state has no rows: no flows leave it, and none need reach it)
        let rows_ref = model.rows_ref();
        let one_each = terms.one_term_each().is_some()
            && rows_ref
                .row_entries
                .iter()
                .enumerate()
                .all(|(r, &k)| k as usize == r);
        let mut entered = vec![false; n];
        for &t in rows_ref.succ {
            entered[t as usize] = !rows_ref.rows(t as usize).is_empty();
        }
        let bounds = one_each.then(|| Bounds::new(model, &terms, &entered));
        Ok(Some(Self {
            terms,
            runs,
            one_each,
            entered,
            values: vec![0.0; n],
            occupancy: vec![0.0; n],
            policy: vec![0.0; rows],
            routes: vec![NO_ROW; n],
            bounds,
            costs: Vec::new(),
            lambda: Vec::new(),
            shifted: Vec::new(),
            sums: Vec::new(),
            kept: Vec::new(),
            kept_ends: Vec::new(),
        }))
    }

    /// The dimension of the blocks in the squared-distance terms.
    pub(crate) fn dim(&self) -> usize {
        self.terms.dim()
    }

    /// One pass at the parameter vector `x` (laid out like `model`'s parameters): the values
    /// of `objective` in every state, whose weighted sum `Σ_s ρ_s V(s)` it returns, and
    /// `flow(a, b, c)` for every squared-distance term with a non-zero coefficient
    /// `c = w(s) μ(a|s) p_k w_i` under the pass's policy and occupancy. `None` (and no
    /// complete set of flows) if a value is not finite, or if the rest `c₀` of the costs is
    /// not available (no full cost evaluation since the terms were compiled).
    pub(crate) fn run(
        &mut self,
        model: &CompiledModel,
        x: &[f64],
        objective: Objective,
        mut flow: impl FlowTerms,
    ) -> Option<f64> {
        let rest = model.squared_distance_rest()?;
        self.occupancy.copy_from_slice(model.weights());
        let runs = std::mem::take(&mut self.runs);
        // the bounds, out of `self` while a hard pass without `c₀` uses them
        let mut bounds = match (self.bounds.take(), objective) {
            (Some(mut bounds), Objective::Hard) if rest.is_empty() => {
                bounds.advance(x, self.terms.dim());
                Some(bounds)
            }
            (unused, _) => {
                self.bounds = unused;
                None
            }
        };
        for &(first, end) in &runs {
            let (first, end) = (first as usize, end as usize);
            let range = first..end;
            match (objective, self.terms.dim(), self.one_each, bounds.as_mut()) {
                (Objective::Hard, 2, true, Some(bounds)) => {
                    self.hard_run_bounded::<2>(model, x, range, bounds, &mut flow)
                }
                (Objective::Hard, _, true, Some(bounds)) => {
                    self.hard_run_bounded::<0>(model, x, range, bounds, &mut flow)
                }
                (Objective::Soft(beta), 2, true, _) => {
                    self.soft_run::<2, true>(model, rest, x, beta, range, &mut flow)
                }
                (Objective::Soft(beta), 2, false, _) => {
                    self.soft_run::<2, false>(model, rest, x, beta, range, &mut flow)
                }
                (Objective::Soft(beta), _, true, _) => {
                    self.soft_run::<0, true>(model, rest, x, beta, range, &mut flow)
                }
                (Objective::Soft(beta), _, false, _) => {
                    self.soft_run::<0, false>(model, rest, x, beta, range, &mut flow)
                }
                (Objective::Hard, 2, true, _) => {
                    self.hard_run::<2, true>(model, rest, x, range, &mut flow)
                }
                (Objective::Hard, 2, false, _) => {
                    self.hard_run::<2, false>(model, rest, x, range, &mut flow)
                }
                (Objective::Hard, _, true, _) => {
                    self.hard_run::<0, true>(model, rest, x, range, &mut flow)
                }
                (Objective::Hard, _, false, _) => {
                    self.hard_run::<0, false>(model, rest, x, range, &mut flow)
                }
            }
        }
        if bounds.is_some() {
            self.bounds = bounds;
        }
        // the entered states, sources first: their occupancy is final when their run comes
        let rows = model.rows_ref();
        let sink = Sink {
            terms: &self.terms,
            gamma: model.gamma(),
            entered: &self.entered,
        };
        for &(first, end) in runs.iter().rev() {
            for s in first as usize..end as usize {
                if !self.entered[s] {
                    continue;
                }
                for r in rows.rows(s) {
                    let mu = match objective {
                        Objective::Soft(_) => self.policy[r],
                        Objective::Hard => f64::from(u8::from(self.routes[s] as usize == r)),
                    };
                    let ws = self.occupancy[s] * mu;
                    if ws != 0.0 {
                        sink.row::<false>(&rows, r, ws, &mut self.occupancy, &mut flow);
                    }
                }
            }
        }
        self.runs = runs;
        let total: f64 = self
            .values
            .iter()
            .zip(model.weights())
            .map(|(v, w)| v * w)
            .sum();
        total.is_finite().then_some(total)
    }

    /// The soft backup of the states `range` (one run: every successor already has its
    /// value), their policy and, for the sources, their flows (blocks dimension `D`, 0: read
    /// at run time; `ONE`: [`one_each`](Self::one_each)).
    fn soft_run<const D: usize, const ONE: bool>(
        &mut self,
        model: &CompiledModel,
        rest: &[f64],
        x: &[f64],
        beta: f64,
        range: std::ops::Range<usize>,
        flow: &mut impl FlowTerms,
    ) {
        let rows = model.rows_ref();
        let t = Temperature::new(model.gamma(), beta);
        let (gamma, gob, bog) = (t.gamma, t.gamma_over_beta, t.beta_over_gamma);
        for b in range.clone().step_by(BLOCK_STATES) {
            let be = (b + BLOCK_STATES).min(range.end);
            let (rb0, rb1) = (rows.state_rows[b] as usize, rows.state_rows[be] as usize);
            self.block_lambda::<D, ONE>(model, rest, x, rb0..rb1, gob);
            // per state the minimum m (in `values` until the end of the block) and the
            // shifted exponents of its rows, only those at or above the flush threshold of
            // the exponential (below it `e = 0` exactly: no weight in the sums, no flow),
            // each with its row
            self.shifted.clear();
            self.kept.clear();
            self.kept_ends.clear();
            for s in b..be {
                let own = rows.state_rows[s] as usize..rows.state_rows[s + 1] as usize;
                let q = &self.lambda[own.start - rb0..own.end - rb0];
                let m = least(q);
                self.values[s] = m;
                for (r, &x) in own.zip(q) {
                    let a = -bog * (x - m);
                    if !(a < EXP_FLUSH) {
                        self.shifted.push(a);
                        self.kept.push(r as u32);
                    }
                }
                self.kept_ends.push(self.kept.len() as u32);
            }
            exp_in_place(&mut self.shifted);
            self.sums.clear();
            let sink = Sink {
                terms: &self.terms,
                gamma,
                entered: &self.entered,
            };
            let mut start = 0;
            for (s, &end) in (b..be).zip(&self.kept_ends) {
                let kept = start..end as usize;
                start = end as usize;
                let (e, kept) = (&self.shifted[kept.clone()], &self.kept[kept]);
                let z = if e.is_empty() {
                    1.0
                } else {
                    e.iter().sum::<f64>()
                };
                self.sums.push(z);
                // μ = e / Σ e: kept for an entered state, its flows at once for a source
                let inv = 1.0 / z;
                if self.entered[s] {
                    self.policy[rows.rows(s)].fill(0.0);
                    for (&r, &e) in kept.iter().zip(e) {
                        self.policy[r as usize] = e * inv;
                    }
                    continue;
                }
                let w = self.occupancy[s];
                if w == 0.0 {
                    continue;
                }
                for (&r, &e) in kept.iter().zip(e) {
                    let ws = w * (e * inv);
                    if ws != 0.0 {
                        sink.row::<ONE>(&rows, r as usize, ws, &mut self.occupancy, flow);
                    }
                }
            }
            ln_in_place(&mut self.sums);
            for (s, log_z) in (b..be).zip(&self.sums) {
                if rows.state_rows[s] == rows.state_rows[s + 1] {
                    self.values[s] = 0.0;
                } else {
                    self.values[s] -= gob * log_z;
                }
            }
        }
    }

    /// The hard backup of the states `range` (the first action of least `Σ p (c + γV)`) and,
    /// for the sources, the flows of the chosen rows.
    fn hard_run<const D: usize, const ONE: bool>(
        &mut self,
        model: &CompiledModel,
        rest: &[f64],
        x: &[f64],
        range: std::ops::Range<usize>,
        flow: &mut impl FlowTerms,
    ) {
        let rows = model.rows_ref();
        let gamma = model.gamma();
        for b in range.clone().step_by(BLOCK_STATES) {
            let be = (b + BLOCK_STATES).min(range.end);
            let rb0 = rows.state_rows[b] as usize;
            self.block_lambda::<D, ONE>(model, rest, x, rb0..rows.state_rows[be] as usize, 0.0);
            let sink = Sink {
                terms: &self.terms,
                gamma,
                entered: &self.entered,
            };
            for s in b..be {
                let own = rows.rows(s);
                let Some((&first, others)) =
                    self.lambda[own.start - rb0..own.end - rb0].split_first()
                else {
                    (self.routes[s], self.values[s]) = (NO_ROW, 0.0);
                    continue;
                };
                let (mut best, mut chosen) = (first, own.start);
                for (r, &q) in (own.start + 1..).zip(others) {
                    if q < best {
                        (best, chosen) = (q, r);
                    }
                }
                self.routes[s] = chosen as u32;
                self.values[s] = best;
                let w = self.occupancy[s];
                if !self.entered[s] && w != 0.0 {
                    sink.row::<ONE>(&rows, chosen, w, &mut self.occupancy, flow);
                }
            }
        }
    }

    /// [`hard_run`](Self::hard_run) of rows of one entry with one term and no rest `c₀`,
    /// where a [bounded](Bounds) state keeps its last row without the others being compared
    /// when that row's distance is below the lower bound of theirs (the same `Λ`, values,
    /// routes and flows, bit for bit).
    fn hard_run_bounded<const D: usize>(
        &mut self,
        model: &CompiledModel,
        x: &[f64],
        range: std::ops::Range<usize>,
        bounds: &mut Bounds,
        flow: &mut impl FlowTerms,
    ) {
        let rows = model.rows_ref();
        let gamma = model.gamma();
        let (terms, dim) = (&self.terms, self.terms.dim());
        let one = terms.one_term_each().unwrap_or(&[]);
        let sink = Sink {
            terms,
            gamma,
            entered: &self.entered,
        };
        let values = &mut self.values;
        for s in range {
            let own = rows.rows(s);
            let lambda = |r: usize, d2: f64, values: &[f64]| {
                let own = 0.0 + terms.term_weight(r) * d2;
                let next = values[rows.succ[r] as usize];
                one_lambda(rows.prob[r], own, 0.0 * rows.row_plogp[r], gamma, next)
            };
            let last = bounds.chosen[s] as usize;
            if bounds.bounded[s] && own.contains(&last) {
                let d2 = block_distance::<D>(x, one[last], dim);
                if d2.sqrt() < bounds.lower(s) {
                    (self.routes[s], values[s]) = (last as u32, lambda(last, d2, values));
                    let w = self.occupancy[s];
                    if w != 0.0 {
                        sink.row::<true>(&rows, last, w, &mut self.occupancy, flow);
                    }
                    continue;
                }
            }
            if own.is_empty() {
                (self.routes[s], values[s]) = (NO_ROW, 0.0);
                continue;
            }
            self.costs.clear();
            let (mut best, mut chosen) = (f64::INFINITY, own.start);
            for r in own.clone() {
                let d2 = block_distance::<D>(x, one[r], dim);
                self.costs.push(d2);
                let q = lambda(r, d2, values);
                if r == own.start || q < best {
                    (best, chosen) = (q, r);
                }
            }
            self.routes[s] = chosen as u32;
            values[s] = best;
            if bounds.bounded[s] {
                let others = (own.start..).zip(&self.costs).filter(|&(r, _)| r != chosen);
                let second = others.fold(f64::INFINITY, |m, (_, &d2)| m.min(d2));
                bounds.set(s, chosen, second.sqrt());
            }
            let w = self.occupancy[s];
            if !self.entered[s] && w != 0.0 {
                sink.row::<true>(&rows, chosen, w, &mut self.occupancy, flow);
            }
        }
    }

    /// `Λ` of the rows `rows` (of one block of a run) into `lambda`:
    /// `Σ_k p_k c_k + gob Σ_k p_k log p_k + γ Σ_k p_k V(s'_k)` (`gob = γ/β`, 0 for the hard
    /// backup), the costs `c_k = c₀_k + Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` first for all the
    /// rows' (contiguous) entries, then summed per row as the compiled row costs are. With
    /// `ONE` ([`one_each`](Self::one_each)) the same arithmetic row by row, entry and term
    /// `r` of row `r`.
    #[inline(always)]
    fn block_lambda<const D: usize, const ONE: bool>(
        &mut self,
        model: &CompiledModel,
        rest: &[f64],
        x: &[f64],
        rows: std::ops::Range<usize>,
        gob: f64,
    ) {
        let all = model.rows_ref();
        let gamma = model.gamma();
        self.lambda.resize(rows.len(), 0.0);
        let values = &self.values;
        let terms = &self.terms;
        if ONE {
            let one = &terms.one_term_each().unwrap_or(&[])[rows.clone()];
            let (prob, succ, plogp) = (
                &all.prob[rows.clone()],
                &all.succ[rows.clone()],
                &all.row_plogp[rows.clone()],
            );
            let weight = |i: usize| terms.term_weight(rows.start + i);
            let row_terms = one.iter().zip(prob).zip(succ).zip(plogp);
            if rest.is_empty() {
                for (i, (q, (((t, &p), &next), &plogp))) in
                    self.lambda.iter_mut().zip(row_terms).enumerate()
                {
                    let own = 0.0 + weight(i) * block_distance::<D>(x, *t, terms.dim());
                    *q = one_lambda(p, own, gob * plogp, gamma, values[next as usize]);
                }
            } else {
                let rest = &rest[rows.clone()];
                for (i, ((q, (((t, &p), &next), &plogp)), &c0)) in
                    self.lambda.iter_mut().zip(row_terms).zip(rest).enumerate()
                {
                    let c = c0 + (0.0 + weight(i) * block_distance::<D>(x, *t, terms.dim()));
                    *q = one_lambda(p, c, gob * plogp, gamma, values[next as usize]);
                }
            }
            return;
        }
        let (k0, k1) = (
            all.row_entries[rows.start] as usize,
            all.row_entries[rows.end] as usize,
        );
        self.costs.resize(k1 - k0, 0.0);
        if rest.is_empty() {
            for (c, k) in self.costs.iter_mut().zip(k0..) {
                *c = terms.entry_cost_of_dim::<D>(k, x);
            }
        } else {
            for ((c, &c0), k) in self.costs.iter_mut().zip(&rest[k0..k1]).zip(k0..) {
                *c = c0 + terms.entry_cost_of_dim::<D>(k, x);
            }
        }
        let row_ends = all.row_entries[rows.start..=rows.end].windows(2);
        let plogp = &all.row_plogp[rows];
        for ((q, ends), &plogp) in self.lambda.iter_mut().zip(row_ends).zip(plogp) {
            let (e0, e1) = (ends[0] as usize, ends[1] as usize);
            let (prob, succ) = (&all.prob[e0..e1], &all.succ[e0..e1]);
            let mut cost = 0.0;
            for (p, c) in prob.iter().zip(&self.costs[e0 - k0..e1 - k0]) {
                cost += p * c;
            }
            let ev = expected_value(prob, succ, |next| values[next as usize]);
            *q = cost + gob * plogp + gamma * ev;
        }
    }
    /// The routes of the last [`Objective::Hard`] pass as a hard evaluation of `model`, whose
    /// cost is `cost` (the value that pass returned).
    pub(crate) fn hard_evaluation(&self, model: &CompiledModel, cost: f64) -> HardEvaluation {
        HardEvaluation {
            policy: self
                .routes
                .iter()
                .map(|&r| (r != NO_ROW).then(|| model.row_action(r as usize)))
                .collect(),
            values: self.values.clone(),
            cost,
        }
    }
}

/// Where a pass hands the terms `c ‖θ_a - θ_b‖²` of its flows (blocks by offset): any
/// `FnMut(a, b, c)`, or a sink whose [`add`](Self::add) the pass inlines.
pub(crate) trait FlowTerms {
    /// Adds the term `c ‖θ_a - θ_b‖²`.
    fn add(&mut self, a: usize, b: usize, c: f64);
}

impl<F: FnMut(usize, usize, f64)> FlowTerms for F {
    #[inline(always)]
    fn add(&mut self, a: usize, b: usize, c: f64) {
        self(a, b, c)
    }
}

/// `Λ` of a row of one entry of probability `p` and cost `c` to a state of value `next`:
/// `p c + gob Σ p log p + γ p V(s')` (`entropy = gob Σ p log p`), in the order of the
/// general rows' arithmetic.
#[inline(always)]
fn one_lambda(p: f64, c: f64, entropy: f64, gamma: f64, next: f64) -> f64 {
    (0.0 + p * c) + entropy + gamma * (p * next)
}

/// Relative margin of the lower bounds of [`Bounds`] against rounding.
const BOUND_MARGIN: f64 = 1e-9;

/// Hamerly's bounds for the hard pass (Hamerly, "Making k-means even faster", SDM 2010),
/// for the **bounded** states: sources whose every row is one entry of probability `p` to a
/// state without rows and one term `w ‖θ_A - θ_B‖²` with the same `α = p w > 0` for all the
/// state's rows, so that (without a rest `c₀`) `Λ_r = α d_r²` plus constants and the first
/// arg-min of `Λ` is that of the distances `d_r`. At each full evaluation of such a state
/// the least distance `D` of its rows other than the chosen one is kept; between hard passes
/// no distance changes by more than `δ = 2 max_j ‖Δθ_j‖` over the blocks `j` of the terms,
/// so `D - Σ δ` stays a lower bound of theirs, and while the chosen row's distance is below
/// it (by a relative margin) that row stays the first arg-min.
#[derive(Debug, Clone)]
struct Bounds {
    bounded: Vec<bool>,
    /// The block offsets that appear in the terms.
    blocks: Vec<u32>,
    /// The parameters of the last hard pass (empty before the first).
    at: Vec<f64>,
    /// `Σ δ` over the hard passes.
    drift: f64,
    /// Per state `D (1 - margin) + drift` at its last full evaluation (-∞: none), and the
    /// row chosen there.
    second: Vec<f64>,
    chosen: Vec<u32>,
}

impl Bounds {
    fn new(model: &CompiledModel, terms: &SquaredDistances, entered: &[bool]) -> Self {
        let rows = model.rows_ref();
        let one = terms.one_term_each().unwrap_or(&[]);
        let n = model.num_states();
        let bounded = (0..n)
            .map(|s| {
                let own = rows.rows(s);
                let alpha = |r: usize| rows.prob[r] * terms.term_weight(r);
                let first = own.start;
                !entered[s]
                    && own.len() >= 2
                    && alpha(first) > 0.0
                    && own.clone().all(|r| {
                        alpha(r) == alpha(first) && rows.rows(rows.succ[r] as usize).is_empty()
                    })
            })
            .collect();
        let mut blocks: Vec<u32> = one.iter().flat_map(|t| [t.a, t.b]).collect();
        blocks.sort_unstable();
        blocks.dedup();
        Self {
            bounded,
            blocks,
            at: Vec::new(),
            drift: 0.0,
            second: vec![f64::NEG_INFINITY; n],
            chosen: vec![NO_ROW; n],
        }
    }

    /// A hard pass at `x` (blocks of dimension `dim`) begins: adds its `δ` to the drift (all
    /// bounds dropped if `x` is the first or moved by a value that is not finite).
    fn advance(&mut self, x: &[f64], dim: usize) {
        let moved = if self.at.len() == x.len() {
            self.blocks
                .iter()
                .map(|&o| {
                    let o = o as usize;
                    squared_distance(&x[o..o + dim], &self.at[o..o + dim])
                })
                .fold(0.0f64, f64::max)
                .sqrt()
        } else {
            f64::INFINITY
        };
        let delta = 2.0 * moved * (1.0 + BOUND_MARGIN);
        if delta.is_finite() && (self.drift + delta).is_finite() {
            self.drift += delta;
        } else {
            self.second.fill(f64::NEG_INFINITY);
            self.drift = 0.0;
        }
        self.at.clear();
        self.at.extend_from_slice(x);
    }

    /// The lower bound of the distances of state `s`'s rows other than its last chosen one.
    fn lower(&self, s: usize) -> f64 {
        self.second[s] - self.drift
    }

    /// State `s` was evaluated in full and row `chosen` taken: `d` is the least distance of
    /// its other rows.
    fn set(&mut self, s: usize, chosen: usize, d: f64) {
        self.chosen[s] = chosen as u32;
        // (a bound too small to keep a margin above rounding is no bound)
        self.second[s] = if d > 1e-100 {
            d * (1.0 - BOUND_MARGIN) + self.drift
        } else {
            f64::NEG_INFINITY
        };
    }
}

/// The least of `q` (∞ if empty; NaN entries skipped), over four lanes: no chain of
/// dependent comparisons through the whole slice.
#[inline(always)]
fn least(q: &[f64]) -> f64 {
    let lesser = |m: f64, x: f64| if x < m { x } else { m };
    let mut lanes = [f64::INFINITY; 4];
    let mut chunks = q.chunks_exact(4);
    for c in &mut chunks {
        for (m, &x) in lanes.iter_mut().zip(c) {
            *m = lesser(*m, x);
        }
    }
    let m = chunks
        .remainder()
        .iter()
        .fold(lanes[0], |m, &x| lesser(m, x));
    lesser(lesser(m, lanes[1]), lesser(lanes[2], lanes[3]))
}

/// `‖θ_a - θ_b‖²` of the term `t`'s blocks (dimension `D`, 0: `dim`).
#[inline(always)]
fn block_distance<const D: usize>(x: &[f64], t: Term, dim: usize) -> f64 {
    let dim = if D == 0 { dim } else { D };
    squared_distance(&x[t.a as usize..][..dim], &x[t.b as usize..][..dim])
}

/// Where a pass hands the flows of a row: the terms, `γ` and which states are entered.
struct Sink<'a> {
    terms: &'a SquaredDistances,
    gamma: f64,
    entered: &'a [bool],
}

impl Sink<'_> {
    /// The flows of row `r` with flow `ws = w(s) μ(a|s)`: `γ ws p_k` into the occupancy of
    /// each successor that is entered, and `flow(a, b, ws p_k w_i)` for each of the row's
    /// terms with a non-zero coefficient (`ONE`: entry and term `r` only, read directly).
    #[inline(always)]
    fn row<const ONE: bool>(
        &self,
        rows: &RowsRef,
        r: usize,
        ws: f64,
        occupancy: &mut [f64],
        flow: &mut impl FlowTerms,
    ) {
        let entries = if ONE { r..r + 1 } else { rows.entries(r) };
        for k in entries {
            let f = ws * rows.prob[k];
            let t = rows.succ[k] as usize;
            if self.entered[t] {
                occupancy[t] += self.gamma * f;
            }
            match self.terms.one_term_each() {
                Some(one) if ONE => {
                    let coef = f * self.terms.term_weight(k);
                    if coef != 0.0 {
                        flow.add(one[k].a as usize, one[k].b as usize, coef);
                    }
                }
                _ => self
                    .terms
                    .for_each_entry_flow_term(k, f, &mut |a, b, c| flow.add(a, b, c)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hard::{solve_hard, HardSettings};
    use crate::model::params::{CostGradient, Owner, Parameters, Role};
    use crate::models::clustering::Clustering;
    use crate::models::relay::RelayNetwork;
    use crate::{Decomposition, ParaSdm, SoftSettings, SoftSolver};
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::collections::BTreeMap;

    type Row = (usize, Vec<(usize, f64)>);

    /// A random acyclic layered model: state 0 terminal, every other state has 1 to 3 of the
    /// actions, each going to 1 to 3 states of lower index with random probabilities; the
    /// cost of `(s, a, s')` is a constant `c₀ ∈ [0, 1)` plus `w₁ ‖ζ_s - η_a‖² + w₂ ‖η_a - ζ_{s'}‖²`
    /// (facilities `η_a` manipulable). With `one`, every row goes to one state (which may
    /// have rows itself) and its cost is `c₀ + w_s ‖ζ_s - η_a‖²` alone, `w_s` varying with
    /// `s`: the rows the pass reads directly.
    struct Layers {
        /// Per state, its rows: the action and its successors with their probabilities.
        rows: Vec<Vec<Row>>,
        points: Vec<[f64; 2]>,
        facilities: Vec<[f64; 2]>,
        weights: (f64, f64),
        one: bool,
        /// The scale of the constants `c₀` (0: none).
        rest_scale: f64,
    }

    impl Layers {
        fn new(n: usize, m: usize, one: bool, rng: &mut ChaCha8Rng) -> Self {
            let mut rows = vec![Vec::new()];
            for s in 1..n {
                let mut actions: Vec<usize> = (0..m).collect();
                let keep = 1 + rng.random_range(0..m.min(3));
                let mut own = Vec::new();
                for _ in 0..keep {
                    let a = actions.swap_remove(rng.random_range(0..actions.len()));
                    let mut next: Vec<usize> = Vec::new();
                    let successors = if one { 1 } else { 1 + rng.random_range(0..3) };
                    for _ in 0..successors {
                        let t = rng.random_range(0..s);
                        if !next.contains(&t) {
                            next.push(t);
                        }
                    }
                    let raw: Vec<f64> = next.iter().map(|_| 0.1 + rng.random::<f64>()).collect();
                    let sum: f64 = raw.iter().sum();
                    own.push((
                        a,
                        next.into_iter().zip(raw.iter().map(|p| p / sum)).collect(),
                    ));
                }
                own.sort_by_key(|(a, _)| *a);
                rows.push(own);
            }
            let mut coordinate = || [20.0 * rng.random::<f64>(), 20.0 * rng.random::<f64>()];
            let points = (0..n).map(|_| coordinate()).collect();
            let facilities = (0..m).map(|_| coordinate()).collect();
            Self {
                rows,
                points,
                facilities,
                weights: (1.0, 0.3),
                one,
                rest_scale: 1.0,
            }
        }

        fn rest(&self, s: usize, a: usize, next: usize) -> f64 {
            self.rest_scale * ((s * 31 + a * 17 + next * 7) % 13) as f64 / 13.0
        }

        /// The weights of the terms `‖ζ_s - η_a‖²` and `‖η_a - ζ_{s'}‖²` of state `s`.
        fn weights_of(&self, s: usize) -> (f64, f64) {
            if self.one {
                (0.5 + 0.25 * (s % 3) as f64, 0.0)
            } else {
                self.weights
            }
        }
    }

    impl ParaSdm for Layers {
        fn num_states(&self) -> usize {
            self.points.len()
        }
        fn num_actions(&self) -> usize {
            self.facilities.len()
        }
        fn discount(&self) -> f64 {
            0.9
        }
        fn is_terminal(&self, s: usize) -> bool {
            s == 0
        }
        fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
            out.extend(self.rows[s].iter().map(|(a, _)| *a));
        }
        fn transitions(&self, s: usize, a: usize, _: &Parameters, out: &mut Vec<(usize, f64)>) {
            if let Some((_, row)) = self.rows[s].iter().find(|(b, _)| *b == a) {
                out.extend(row);
            }
        }
        fn parameters(&self) -> Parameters {
            let mut p = Parameters::new(self.num_states(), 2, self.num_actions(), 2);
            for (i, x) in self.points.iter().enumerate() {
                p.zeta_mut(i).copy_from_slice(x);
            }
            for (a, y) in self.facilities.iter().enumerate() {
                p.eta_mut(a).copy_from_slice(y);
                p.set_action_role(a, Role::Manipulable);
            }
            p
        }
        fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
            let d2 = |x: &[f64], y: &[f64]| (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2);
            let w = self.weights_of(s);
            self.rest(s, a, next) + w.0 * d2(p.zeta(s), p.eta(a)) + w.1 * d2(p.eta(a), p.zeta(next))
        }
        fn cost_gradient(
            &self,
            s: usize,
            a: usize,
            n: usize,
            p: &Parameters,
            g: &mut CostGradient,
        ) {
            let (y, x, z) = (Owner::Action(a), Owner::State(s), Owner::State(n));
            let w = self.weights_of(s);
            g.add_squared_distance(y, p.eta(a), x, p.zeta(s), w.0);
            if !self.one {
                g.add_squared_distance(y, p.eta(a), z, p.zeta(n), w.1);
            }
        }
        fn squared_distance_terms(
            &self,
            s: usize,
            a: usize,
            next: usize,
            out: &mut Vec<(Owner, Owner, f64)>,
        ) -> bool {
            let w = self.weights_of(s);
            out.push((Owner::State(s), Owner::Action(a), w.0));
            if !self.one {
                out.push((Owner::Action(a), Owner::State(next), w.1));
            }
            true
        }
        fn squared_distance_rest_is_constant(&self) -> bool {
            true
        }
    }

    /// The model compiled at its own parameters with the rest `c₀` read, and its pass.
    fn compiled_pass(model: &dyn ParaSdm) -> (CompiledModel<'_>, LayeredPass) {
        let mut compiled = CompiledModel::new(model).unwrap();
        compiled.squared_distances().unwrap().unwrap();
        let own = compiled.parameters().clone();
        compiled.set_parameters(&own).unwrap();
        let pass = LayeredPass::new(&compiled).unwrap().expect("acyclic");
        (compiled, pass)
    }

    fn moved(model: &dyn ParaSdm, rng: &mut ChaCha8Rng) -> Parameters {
        let mut p = model.parameters();
        for i in p.components_with(Role::Manipulable) {
            p.as_mut_slice()[i] += 10.0 * (2.0 * rng.random::<f64>() - 1.0);
        }
        p
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-10 * (1.0 + a.abs().max(b.abs()))
    }

    /// The pass at moved parameters against the solver's route there: the soft free energy
    /// and the flow terms of the occupancy and Gibbs policy of a solve by components (and the
    /// whole model's free energy), the hard cost and routes of a classical solve.
    fn check(model: &dyn ParaSdm, beta: f64, seed: u64) -> std::result::Result<(), TestCaseError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (compiled, mut pass) = compiled_pass(model);
        // a pass elsewhere first: nothing of it may leak into the next
        let elsewhere = moved(model, &mut rng);
        pass.run(
            &compiled,
            elsewhere.as_slice(),
            Objective::Soft(0.01 * beta),
            |_, _, _| {},
        )
        .expect("finite");
        let params = moved(model, &mut rng);
        let mut flows = BTreeMap::<(usize, usize), f64>::new();
        let free = pass
            .run(
                &compiled,
                params.as_slice(),
                Objective::Soft(beta),
                |a, b, c| *flows.entry((a, b)).or_default() += c,
            )
            .expect("finite");
        for route in [Decomposition::Components, Decomposition::WholeModel] {
            let settings = SoftSettings::default().decomposition(route);
            let mut solver = SoftSolver::new(model, beta, settings).unwrap();
            solver.set_parameters(&params).unwrap();
            let reference = solver.solve().unwrap().fixed_point.free_energy;
            prop_assert!(
                close(free, reference),
                "{:?}: {} vs {}",
                route,
                free,
                reference
            );
            let w = solver.occupancy().unwrap();
            let policy = solver.solution().unwrap().fixed_point.policy.clone();
            let terms = solver.model().squared_distances().unwrap().unwrap();
            let mut expected = BTreeMap::<(usize, usize), f64>::new();
            terms.for_each_flow_term(solver.model(), &w, &policy, |a, b, c| {
                *expected.entry((a, b)).or_default() += c
            });
            prop_assert_eq!(flows.len(), expected.len());
            for (pair, c) in &expected {
                prop_assert!(
                    close(flows[pair], *c),
                    "{:?}: {} vs {}",
                    pair,
                    flows[pair],
                    c
                );
            }
        }
        let hard = pass
            .run(&compiled, params.as_slice(), Objective::Hard, |_, _, _| {})
            .expect("finite");
        let mut at = CompiledModel::new(model).unwrap();
        at.set_parameters(&params).unwrap();
        let reference = solve_hard(&at, &HardSettings::default())
            .unwrap()
            .evaluation;
        prop_assert!(
            close(hard, reference.cost),
            "{} vs {}",
            hard,
            reference.cost
        );
        let evaluation = pass.hard_evaluation(&compiled, hard);
        prop_assert_eq!(&evaluation.policy, &reference.policy);
        for (v, r) in evaluation.values.iter().zip(&reference.values) {
            prop_assert!(close(*v, *r), "{} vs {}", v, r);
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        #[test]
        fn the_pass_agrees_with_the_solvers_on_random_layered_models(
            n in 2usize..40,
            m in 1usize..5,
            log_beta in -3.0f64..1.0,
            seed in any::<u64>(),
        ) {
            let model = Layers::new(n, m, false, &mut ChaCha8Rng::seed_from_u64(seed));
            check(&model, 10f64.powf(log_beta), seed)?;
        }

        /// Rows of one entry with one term (read directly by the pass), whose successors
        /// may have rows of their own.
        #[test]
        fn the_pass_agrees_with_the_solvers_on_random_one_hop_rows(
            n in 2usize..40,
            m in 1usize..5,
            log_beta in -3.0f64..1.0,
            seed in any::<u64>(),
        ) {
            let model = Layers::new(n, m, true, &mut ChaCha8Rng::seed_from_u64(seed));
            let compiled = CompiledModel::new(&model).unwrap();
            prop_assert!(LayeredPass::new(&compiled).unwrap().unwrap().one_each);
            check(&model, 10f64.powf(log_beta), seed)?;
        }

        #[test]
        fn the_pass_agrees_with_the_solvers_on_clustering(
            n in 1usize..60,
            k in 1usize..7,
            log_beta in -3.0f64..1.0,
            seed in any::<u64>(),
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let points: Vec<[f64; 2]> =
                (0..n).map(|_| [30.0 * rng.random::<f64>(), 30.0 * rng.random::<f64>()]).collect();
            let model = Clustering::new(&points, k).unwrap();
            check(&model, 10f64.powf(log_beta), seed)?;
        }
    }

    /// One hard pass of `pass` at `x`: its cost, routes, values and flow terms.
    type HardOutcome = (
        f64,
        Vec<Option<usize>>,
        Vec<f64>,
        BTreeMap<(usize, usize), f64>,
    );
    fn hard_outcome(pass: &mut LayeredPass, compiled: &CompiledModel, x: &[f64]) -> HardOutcome {
        let mut flows = BTreeMap::<(usize, usize), f64>::new();
        let cost = pass
            .run(compiled, x, Objective::Hard, |a, b, c| {
                *flows.entry((a, b)).or_default() += c
            })
            .expect("finite");
        let evaluation = pass.hard_evaluation(compiled, cost);
        (cost, evaluation.policy, evaluation.values, flows)
    }

    /// One soft pass of `pass` at `x` and `beta`: its free energy and flow terms.
    fn soft_outcome(
        pass: &mut LayeredPass,
        compiled: &CompiledModel,
        x: &[f64],
        beta: f64,
    ) -> (f64, BTreeMap<(usize, usize), f64>) {
        let mut flows = BTreeMap::<(usize, usize), f64>::new();
        let free = pass
            .run(compiled, x, Objective::Soft(beta), |a, b, c| {
                *flows.entry((a, b)).or_default() += c
            })
            .expect("finite");
        (free, flows)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        /// A series of soft (β from 1e-3 to 1e3) and hard passes by one pass (whose hard
        /// bounds keep rows between passes) gives bit for bit what a fresh pass gives at
        /// each point: facilities moved by steps of every size, some made to coincide
        /// (ties), some moved back.
        #[test]
        fn passes_in_series_agree_with_fresh_passes(
            n in 1usize..80,
            k in 1usize..7,
            seed in any::<u64>(),
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut coordinate = || [30.0 * rng.random::<f64>(), 30.0 * rng.random::<f64>()];
            let points: Vec<[f64; 2]> = (0..n).map(|_| coordinate()).collect();
            let facilities: Vec<[f64; 2]> = (0..k).map(|_| coordinate()).collect();
            let model = Clustering::with_facilities(&points, facilities).unwrap();
            series(&model, k, seed)?;
            // one-hop rows without c₀ whose successors may have rows: bounded sources
            // (those whose rows all end at the terminal) beside others
            let mut layers = Layers::new(n + 1, k, true, &mut ChaCha8Rng::seed_from_u64(seed));
            layers.rest_scale = 0.0;
            series(&layers, k, seed)?;
        }
    }

    /// Soft and hard passes at a series of moves of the `k` facilities (the last `k` blocks)
    /// by one pass against fresh passes, bit for bit.
    fn series(model: &dyn ParaSdm, k: usize, seed: u64) -> std::result::Result<(), TestCaseError> {
        {
            let (compiled, mut pass) = compiled_pass(model);
            let mut x = compiled.parameters().as_slice().to_vec();
            let eta = x.len() - 2 * k;
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 1);
            for _ in 0..16 {
                for a in 0..k {
                    let o = eta + 2 * a;
                    match rng.random_range(0..6) {
                        0 => {}
                        1 => {
                            let b = eta + 2 * rng.random_range(0..k);
                            (x[o], x[o + 1]) = (x[b], x[b + 1]);
                        }
                        step => {
                            let size = [0.0, 0.0, 1e-6, 0.05, 0.5, 8.0][step];
                            x[o] += size * (2.0 * rng.random::<f64>() - 1.0);
                            x[o + 1] += size * (2.0 * rng.random::<f64>() - 1.0);
                        }
                    }
                }
                let (_, mut fresh) = compiled_pass(model);
                let beta = 10f64.powf(6.0 * rng.random::<f64>() - 3.0);
                let (free, flows) = soft_outcome(&mut pass, &compiled, &x, beta);
                let expected = soft_outcome(&mut fresh, &compiled, &x, beta);
                prop_assert_eq!(free.to_bits(), expected.0.to_bits());
                prop_assert_eq!(&flows, &expected.1);
                let (_, mut fresh) = compiled_pass(model);
                let (cost, routes, values, flows) = hard_outcome(&mut pass, &compiled, &x);
                let expected = hard_outcome(&mut fresh, &compiled, &x);
                prop_assert_eq!(cost.to_bits(), expected.0.to_bits());
                prop_assert_eq!(&routes, &expected.1);
                prop_assert_eq!(&values, &expected.2);
                prop_assert_eq!(&flows, &expected.3);
            }
        }
        Ok(())
    }

    /// A model with a cyclic component (relays that hop to each other) has no pass.
    #[test]
    fn cyclic_models_have_no_pass() {
        let cells = RelayNetwork::small_cells(&[[0.0, 0.0], [5.0, 1.0], [9.0, 4.0]], [0.0, 0.0], 2)
            .unwrap();
        let compiled = CompiledModel::new(&cells).unwrap();
        assert!(LayeredPass::new(&compiled).unwrap().is_none());
    }
}
