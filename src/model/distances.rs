//! The squared-distance terms of a model's costs (docs/math.md §6), read once per compiled
//! model into flat arrays: for every transition entry `k` the terms `(A_i, B_i, w_i)` of
//!
//! $$c_k(\theta) = c_{0,k} + \sum_i w_i\,\lVert\theta_{A_i} - \theta_{B_i}\rVert^2,$$
//!
//! with the blocks named by their offsets in θ. The centroid update's quadratic
//! `Σ_k ν_k Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` (flows `ν_k = w(s) μ(a|s) p_k`) is then one pass
//! over these arrays instead of one [`ParaSdm::squared_distance_terms`](crate::ParaSdm::squared_distance_terms)
//! call per entry, and so are the costs when only manipulable blocks move
//! ([`CompiledModel::set_parameters`]). When the model declares `c₀` constant
//! ([`ParaSdm::squared_distance_rest_is_constant`](crate::ParaSdm::squared_distance_rest_is_constant)),
//! the costs after any move and the gradient's cost part come from them too.

use super::compiled::{CompiledModel, RowsRef};
use super::geometry::squared_distance;
use super::params::{Owner, Parameters};
use crate::error::{Error, Result};

/// [`SquaredDistances::costs_into`] splits its rows in two parallel tasks while they hold
/// more entries than this.
const COST_CHUNK_ENTRIES: usize = 1 << 16;

/// The blocks of one term `w ‖θ_a - θ_b‖²` of an entry's cost, by their offsets in θ
/// (`a ≠ b`); its weight is kept apart ([`SquaredDistances`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Term {
    /// Offset of the first block.
    pub a: u32,
    /// Offset of the second block.
    pub b: u32,
}

/// The squared-distance terms of every transition entry of a compiled model (see the module
/// docs); all blocks that appear in them have one dimension.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SquaredDistances {
    dim: usize,
    /// The terms of entry `k` are `terms[starts[k]..starts[k + 1]]`; empty when every entry
    /// has exactly one term, `terms[k]` (relay networks, clustering).
    starts: Vec<u32>,
    terms: Vec<Term>,
    /// The weight of each term; empty when all terms weigh `weight` (relay networks and
    /// clustering: 1), which then saves a read per term in every pass.
    weights: Vec<f64>,
    weight: f64,
}

fn block_offset(params: &Parameters, owner: Owner) -> Result<(u32, usize)> {
    let range = params
        .block_range(owner)
        .ok_or_else(|| Error::ParameterMismatch {
            reason: format!("squared-distance term names {owner:?}, which is out of range"),
        })?;
    let offset = u32::try_from(range.start).map_err(|_| Error::InvalidModel {
        what: "squared-distance terms",
        reason: format!("{owner:?} starts past 2³² parameters"),
    })?;
    Ok((offset, range.len()))
}

impl SquaredDistances {
    /// The terms of every entry of `model`, or `None` where some transition declares none
    /// (or the transitions move with θ: the flows are then no fixed weights of the squared
    /// distances, docs/math.md §9). A term between blocks of different dimensions, or naming
    /// a block out of range, is an [`Error::ParameterMismatch`].
    pub(crate) fn compile(model: &CompiledModel) -> Result<Option<Self>> {
        if model.transitions_depend_on_parameters() {
            return Ok(None);
        }
        let params = model.parameters();
        let mut found = Vec::new();
        let mut starts = Vec::with_capacity(model.num_entries() + 1);
        let mut terms = Vec::with_capacity(model.num_entries());
        let mut weights = Vec::with_capacity(model.num_entries());
        let mut dim = None;
        starts.push(0);
        for r in 0..model.num_rows() {
            let (s, a) = (model.row_state(r), model.row_action(r));
            for k in model.entries(r) {
                found.clear();
                let next = model.successor(k);
                if !model.model().squared_distance_terms(s, a, next, &mut found) {
                    return Ok(None);
                }
                for &(x, y, weight) in &found {
                    if x == y {
                        continue;
                    }
                    let ((ox, dx), (oy, dy)) = (block_offset(params, x)?, block_offset(params, y)?);
                    if dx != dy || dim.is_some_and(|d| d != dx) {
                        return Err(Error::ParameterMismatch {
                            reason: format!(
                                "squared distance between {x:?} (dim {dx}) and {y:?} (dim {dy}), other terms of dim {}",
                                dim.unwrap_or(dx)
                            ),
                        });
                    }
                    dim = Some(dx);
                    terms.push(Term { a: ox, b: oy });
                    weights.push(weight);
                }
                starts.push(u32::try_from(terms.len()).map_err(|_| Error::InvalidModel {
                    what: "squared-distance terms",
                    reason: "more than 2³² terms".into(),
                })?);
            }
        }
        let one_each = terms.len() + 1 == starts.len()
            && starts
                .iter()
                .enumerate()
                .all(|(k, &start)| start as usize == k);
        if one_each {
            starts = Vec::new();
        }
        Ok(Some(Self::new(dim.unwrap_or(0), starts, terms, weights)))
    }

    /// The terms `terms[starts[k]..starts[k + 1]]` of each entry `k` (`starts` empty: one
    /// each) with their `weights`, kept as one weight when all are equal.
    fn new(dim: usize, starts: Vec<u32>, terms: Vec<Term>, mut weights: Vec<f64>) -> Self {
        let weight = weights.first().copied().unwrap_or(0.0);
        if weights.iter().all(|&w| w == weight) {
            weights = Vec::new();
        }
        Self {
            dim,
            starts,
            terms,
            weights,
            weight,
        }
    }

    /// The dimension of the blocks in the terms (0 if there are none).
    pub(crate) fn dim(&self) -> usize {
        self.dim
    }

    /// The terms when every entry has exactly one (entry `k`'s is `[k]`), for passes that
    /// index the entries directly; `None` otherwise.
    #[inline]
    pub(crate) fn one_term_each(&self) -> Option<&[Term]> {
        self.starts.is_empty().then_some(&self.terms[..])
    }

    /// The weight `w_i` of term `i`.
    #[inline(always)]
    pub(crate) fn term_weight(&self, i: usize) -> f64 {
        if self.weights.is_empty() {
            self.weight
        } else {
            self.weights[i]
        }
    }

    /// The indices of entry `k`'s terms.
    #[inline(always)]
    fn term_range(&self, k: usize) -> std::ops::Range<usize> {
        if self.starts.is_empty() {
            k..k + 1
        } else {
            self.starts[k] as usize..self.starts[k + 1] as usize
        }
    }

    /// Calls `f(term, weight)` for each term of entry `k`.
    #[inline(always)]
    fn for_each_term(&self, k: usize, mut f: impl FnMut(Term, f64)) {
        for i in self.term_range(k) {
            let weight = if self.weights.is_empty() {
                self.weight
            } else {
                self.weights[i]
            };
            f(self.terms[i], weight);
        }
    }

    /// `Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` of entry `k` at the parameter vector `x`.
    #[inline]
    pub(crate) fn entry_cost(&self, k: usize, x: &[f64]) -> f64 {
        self.entry_cost_in(k, x, self.dim)
    }

    /// [`entry_cost`](Self::entry_cost) for blocks of dimension `D` fixed at compile time (0:
    /// read at run time), for passes that keep it inline.
    #[inline(always)]
    pub(crate) fn entry_cost_of_dim<const D: usize>(&self, k: usize, x: &[f64]) -> f64 {
        self.entry_cost_in(k, x, if D == 0 { self.dim } else { D })
    }

    /// [`entry_cost`](Self::entry_cost) for blocks of dimension `dim` (a constant where the
    /// caller's is one).
    #[inline(always)]
    fn entry_cost_in(&self, k: usize, x: &[f64], dim: usize) -> f64 {
        let mut sum = 0.0;
        self.for_each_term(k, |t, weight| {
            let (a, b) = (&x[t.a as usize..][..dim], &x[t.b as usize..][..dim]);
            sum += weight * squared_distance(a, b);
        });
        sum
    }

    /// The costs `cost[k] = rest[k] + Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` of every entry at the
    /// parameter vector `x` (an empty `rest`: zero for every entry) and the row costs
    /// `row_cost[r] = Σ_k p_k cost[k]` of the rows `row_entries` delimits (`prob` the
    /// entries' probabilities), in one pass; returns whether every row cost is finite. The
    /// blocks' dimension is fixed at compile time for the common dimensions 1 to 3. Large
    /// models are split by rows among the rayon threads ([`COST_CHUNK_ENTRIES`]).
    pub(crate) fn costs_into(
        &self,
        x: &[f64],
        (rest, prob, row_entries): (&[f64], &[f64], &[u32]),
        cost: &mut [f64],
        row_cost: &mut [f64],
    ) -> bool {
        let rows = row_cost.len();
        let first = row_entries[0] as usize;
        let entries = row_entries[rows] as usize - first;
        if entries > COST_CHUNK_ENTRIES && rows > 1 {
            // rows `..mid` and their entries `..split` in one task, the rest in the other
            let mid = rows / 2;
            let split = row_entries[mid] as usize - first;
            let (cost_a, cost_b) = cost.split_at_mut(split);
            let (row_cost_a, row_cost_b) = row_cost.split_at_mut(mid);
            let (a, b) = rayon::join(
                || self.costs_into(x, (rest, prob, &row_entries[..=mid]), cost_a, row_cost_a),
                || self.costs_into(x, (rest, prob, &row_entries[mid..]), cost_b, row_cost_b),
            );
            return a && b;
        }
        let rows = (rest, prob, row_entries);
        match (self.dim, rest.is_empty()) {
            (1, false) => self.costs_of_dim::<1, true>(x, rows, cost, row_cost),
            (2, false) => self.costs_of_dim::<2, true>(x, rows, cost, row_cost),
            (3, false) => self.costs_of_dim::<3, true>(x, rows, cost, row_cost),
            (_, false) => self.costs_of_dim::<0, true>(x, rows, cost, row_cost),
            (1, true) => self.costs_of_dim::<1, false>(x, rows, cost, row_cost),
            (2, true) => self.costs_of_dim::<2, false>(x, rows, cost, row_cost),
            (3, true) => self.costs_of_dim::<3, false>(x, rows, cost, row_cost),
            (_, true) => self.costs_of_dim::<0, false>(x, rows, cost, row_cost),
        }
    }

    /// [`costs_into`](Self::costs_into) for blocks of dimension `D` (0: `self.dim`, known only
    /// at run time), with the rest read from `rest` (`REST`) or zero.
    fn costs_of_dim<const D: usize, const REST: bool>(
        &self,
        x: &[f64],
        (rest, prob, row_entries): (&[f64], &[f64], &[u32]),
        cost: &mut [f64],
        row_cost: &mut [f64],
    ) -> bool {
        let dim = if D == 0 { self.dim } else { D };
        // `cost` starts at the first entry of the rows, `rest` and `prob` at entry 0
        let base = row_entries[0] as usize;
        let mut finite = true;
        for (rc, ends) in row_cost.iter_mut().zip(row_entries.windows(2)) {
            let mut acc = 0.0;
            for k in ends[0] as usize..ends[1] as usize {
                let own = self.entry_cost_in(k, x, dim);
                let c = if REST { rest[k] + own } else { own };
                cost[k - base] = c;
                acc += prob[k] * c;
            }
            *rc = acc;
            finite &= acc.is_finite();
        }
        finite
    }

    /// Calls `f(a, b, c)` for every term with a non-zero coefficient `c = ν_k w_i` of the
    /// quadratic `Σ_k ν_k Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²`, the flows
    /// `ν_k = w(s) μ(a|s) p(s'|s,a)` of occupancy `w` and policy `policy` (per row).
    pub(crate) fn for_each_flow_term(
        &self,
        model: &CompiledModel,
        w: &[f64],
        policy: &[f64],
        mut f: impl FnMut(usize, usize, f64),
    ) {
        let rows = model.rows_ref();
        let states = model.num_states().min(w.len());
        for (s, &ws) in w.iter().enumerate().take(states) {
            // (the rows of a state are contiguous, and the policy has one entry per row)
            for r in rows.rows(s).take_while(|&r| r < policy.len()) {
                let flow_row = ws * policy[r];
                if flow_row != 0.0 {
                    self.for_each_row_term(&rows, r, flow_row, &mut f);
                }
            }
        }
    }

    /// `grad += Σ_r row_weight(r) Σ_k p_k ∂c_k/∂θ` at the parameter vector `x` for costs
    /// `c_k = c₀ + Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` with a constant `c₀`: each term adds
    /// `2 ν w_i (θ_{A_i} - θ_{B_i})` to block `A_i` and its negative to block `B_i`, with
    /// `ν = row_weight(r) p_k`.
    pub(crate) fn add_gradient(
        &self,
        model: &CompiledModel,
        row_weight: impl FnMut(usize) -> f64,
        x: &[f64],
        grad: &mut [f64],
    ) {
        match self.dim {
            1 => self.add_gradient_in::<1>(model, row_weight, x, grad),
            2 => self.add_gradient_in::<2>(model, row_weight, x, grad),
            3 => self.add_gradient_in::<3>(model, row_weight, x, grad),
            _ => self.add_gradient_in::<0>(model, row_weight, x, grad),
        }
    }

    /// [`add_gradient`](Self::add_gradient) with the blocks' dimension `D` known to the
    /// compiler (`D = 0`: the dimension read at run time).
    fn add_gradient_in<const D: usize>(
        &self,
        model: &CompiledModel,
        mut row_weight: impl FnMut(usize) -> f64,
        x: &[f64],
        grad: &mut [f64],
    ) {
        let rows = model.rows_ref();
        let entry = EntryGradient::<D> { terms: self, x };
        for r in 0..model.num_rows() {
            let flow_row = row_weight(r);
            if flow_row != 0.0 {
                for k in rows.entries(r) {
                    entry.add(k, flow_row * rows.prob[k], grad);
                }
            }
        }
    }

    /// The gradient's cost part entry by entry at the parameter vector `x`, for blocks of
    /// dimension `D` (0: read at run time); see [`EntryGradient`].
    pub(crate) fn entry_gradient<'a, const D: usize>(
        &'a self,
        x: &'a [f64],
    ) -> EntryGradient<'a, D> {
        EntryGradient { terms: self, x }
    }

    /// Calls `f(a, b, c)` for every term of row `r`'s entries with a non-zero coefficient
    /// `c = flow_row · p_k w_i`.
    #[inline]
    fn for_each_row_term(
        &self,
        rows: &RowsRef,
        r: usize,
        flow_row: f64,
        f: &mut impl FnMut(usize, usize, f64),
    ) {
        for k in rows.entries(r) {
            self.for_each_entry_flow_term(k, flow_row * rows.prob[k], f);
        }
    }

    /// Calls `f(a, b, c)` for every term of entry `k` with a non-zero coefficient
    /// `c = flow · w_i`, `flow` the entry's flow `ν_k`.
    #[inline(always)]
    pub(crate) fn for_each_entry_flow_term(
        &self,
        k: usize,
        flow: f64,
        f: &mut impl FnMut(usize, usize, f64),
    ) {
        self.for_each_term(k, |t, weight| {
            let coef = flow * weight;
            if coef != 0.0 {
                f(t.a as usize, t.b as usize, coef);
            }
        });
    }
}

/// The cost part of the gradient, one transition entry at a time: an entry `k` with flow
/// `ν` (its weight `w(s) μ(a|s) p_k`) adds, for each of its terms,
///
/// $$\nabla_{\theta_{A_i}} \mathrel{+}= 2\nu w_i(\theta_{A_i} - \theta_{B_i}),\qquad
///   \nabla_{\theta_{B_i}} \mathrel{-}= 2\nu w_i(\theta_{A_i} - \theta_{B_i}),$$
///
/// so that a pass that already visits every entry with its flow (the occupancy by
/// components, docs/math.md §10) adds the gradient on the way. `D` is the blocks' dimension
/// fixed at compile time (0: read at run time).
#[derive(Debug, Clone, Copy)]
pub(crate) struct EntryGradient<'a, const D: usize> {
    terms: &'a SquaredDistances,
    x: &'a [f64],
}

impl<const D: usize> EntryGradient<'_, D> {
    /// Adds entry `k`'s terms with flow `flow` to `grad` (terms of zero coefficient skipped).
    #[inline(always)]
    pub(crate) fn add(&self, k: usize, flow: f64, grad: &mut [f64]) {
        let dim = if D == 0 { self.terms.dim } else { D };
        let x = self.x;
        self.terms.for_each_term(k, |t, weight| {
            let coef = flow * weight;
            if coef != 0.0 {
                let (a, b) = (t.a as usize, t.b as usize);
                for i in 0..dim {
                    let g = 2.0 * coef * (x[a + i] - x[b + i]);
                    grad[a + i] += g;
                    grad[b + i] -= g;
                }
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::params::{CostGradient, Role};
    use crate::models::clustering::Clustering;
    use crate::models::relay::RelayNetwork;
    use crate::ParaSdm;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Clustering with a rest `c₀ = 3 + x_i[0]/2` that depends on the (fixed) points; with
    /// `true`, a second, three-dimensional environment block and a term between it and a
    /// facility (two dimensions).
    struct Offset(Clustering, bool);

    impl ParaSdm for Offset {
        fn num_states(&self) -> usize {
            self.0.num_states()
        }
        fn num_actions(&self) -> usize {
            self.0.num_actions()
        }
        fn discount(&self) -> f64 {
            1.0
        }
        fn is_terminal(&self, s: usize) -> bool {
            self.0.is_terminal(s)
        }
        fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
            self.0.admissible_actions(s, out)
        }
        fn transitions(&self, s: usize, a: usize, p: &Parameters, out: &mut Vec<(usize, f64)>) {
            self.0.transitions(s, a, p, out)
        }
        fn parameters(&self) -> Parameters {
            let mut p = self.0.parameters();
            if self.1 {
                p.add_environment("wind", &[1.0, 2.0, 3.0], Role::Fixed)
                    .unwrap();
            }
            p
        }
        fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
            3.0 + 0.5 * p.zeta(s)[0] + self.0.cost(s, a, next, p)
        }
        fn cost_gradient(
            &self,
            _: usize,
            _: usize,
            _: usize,
            _: &Parameters,
            _: &mut CostGradient,
        ) {
        }
        fn squared_distance_terms(
            &self,
            s: usize,
            a: usize,
            next: usize,
            out: &mut Vec<(Owner, Owner, f64)>,
        ) -> bool {
            if self.1 {
                out.push((Owner::Environment(0), Owner::Action(a), 1.0));
            }
            self.0.squared_distance_terms(s, a, next, out)
        }
    }

    fn points(n: usize, rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
        (0..n)
            .map(|_| [100.0 * rng.random::<f64>(), 100.0 * rng.random::<f64>()])
            .collect()
    }

    /// Moves every component of the blocks with role `role` by up to ±`size`.
    fn shake(params: &mut Parameters, role: Role, size: f64, rng: &mut ChaCha8Rng) {
        for i in params.components_with(role) {
            params.as_mut_slice()[i] += size * (2.0 * rng.random::<f64>() - 1.0);
        }
    }

    /// Every compiled cost against the model's own `cost` at the compiled parameters.
    fn max_cost_error(model: &dyn ParaSdm, compiled: &CompiledModel) -> f64 {
        let p = compiled.parameters();
        let mut worst = 0.0f64;
        for r in 0..compiled.num_rows() {
            let (s, a) = (compiled.row_state(r), compiled.row_action(r));
            let mut row = 0.0;
            for k in compiled.entries(r) {
                let c = model.cost(s, a, compiled.successor(k), p);
                worst = worst.max((compiled.cost(k) - c).abs() / (1.0 + c.abs()));
                row += compiled.probability(k) * c;
            }
            worst = worst.max((compiled.row_cost(r) - row).abs() / (1.0 + row.abs()));
        }
        worst
    }

    /// Five rounds of moves (manipulable blocks, or every block with `all`), each checked.
    fn check_moves(model: &dyn ParaSdm, seed: u64, all: bool) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut compiled = CompiledModel::new(model).unwrap();
        assert!(compiled.squared_distances().unwrap().is_some());
        let mut params = compiled.parameters().clone();
        for _ in 0..5 {
            shake(&mut params, Role::Manipulable, 30.0, &mut rng);
            if all {
                shake(&mut params, Role::Fixed, 30.0, &mut rng);
                shake(&mut params, Role::Prescribed, 30.0, &mut rng);
            }
            compiled.set_parameters(&params).unwrap();
            let error = max_cost_error(model, &compiled);
            assert!(error <= 1e-13, "relative cost error {error:e}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        #[test]
        fn costs_from_the_terms_equal_the_models_costs(seed in 0u64..1_000_000, all in any::<bool>()) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let pts = points(1 + rng.random_range(0..30), &mut rng);
            let k = 1 + rng.random_range(0..6);
            let clustering = Clustering::new(&pts, k).unwrap();
            check_moves(&clustering, seed, all);
            check_moves(&Offset(clustering, false), seed, all);
            let cells = RelayNetwork::small_cells(&pts, [0.0, 0.0], k).unwrap();
            check_moves(&cells, seed, all);
        }

        #[test]
        fn flow_terms_equal_the_per_entry_declarations(seed in 0u64..1_000_000) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let pts = points(1 + rng.random_range(0..20), &mut rng);
            let model = RelayNetwork::small_cells(&pts, [0.0, 0.0], 1 + rng.random_range(0..5)).unwrap();
            let compiled = CompiledModel::new(&model).unwrap();
            let terms = compiled.squared_distances().unwrap().unwrap();
            let w: Vec<f64> = (0..compiled.num_states()).map(|_| rng.random::<f64>()).collect();
            let policy: Vec<f64> = (0..compiled.num_rows()).map(|_| rng.random::<f64>()).collect();
            // reference: one model call per entry, summed by pair of blocks
            let p = compiled.parameters();
            let mut expected = std::collections::BTreeMap::<(usize, usize), f64>::new();
            let mut found = Vec::new();
            for r in 0..compiled.num_rows() {
                for k in compiled.entries(r) {
                    found.clear();
                    model.squared_distance_terms(compiled.row_state(r), compiled.row_action(r), compiled.successor(k), &mut found);
                    for &(a, b, weight) in &found {
                        let pair = (p.block_range(a).unwrap().start, p.block_range(b).unwrap().start);
                        *expected.entry(pair).or_default() += w[compiled.row_state(r)] * policy[r] * compiled.probability(k) * weight;
                    }
                }
            }
            let mut got = std::collections::BTreeMap::<(usize, usize), f64>::new();
            terms.for_each_flow_term(&compiled, &w, &policy, |a, b, c| *got.entry((a, b)).or_default() += c);
            prop_assert_eq!(got.len(), expected.len());
            for (pair, c) in &expected {
                prop_assert!((got[pair] - c).abs() <= 1e-12 * c.abs(), "{:?}: {} vs {}", pair, got[pair], c);
            }
        }
    }

    /// A model of more than twice [`COST_CHUNK_ENTRIES`] entries, whose one-pass costs are
    /// split by rows among rayon tasks: still the model's own costs after every move.
    #[test]
    fn costs_split_among_tasks_equal_the_models_costs() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let pts = points(1_400, &mut rng);
        let cells = RelayNetwork::small_cells(&pts, [0.0, 0.0], 100).unwrap();
        assert!(CompiledModel::new(&cells).unwrap().num_entries() > 2 * COST_CHUNK_ENTRIES);
        check_moves(&cells, 9, true);
    }

    /// The one-pass costs and row costs of every block dimension (1 to 3 fixed at compile
    /// time, others at run time) against the per-entry sum of `entry_cost` and the rows'
    /// probability-weighted sums.
    #[test]
    fn costs_and_row_costs_in_one_pass_equal_the_per_entry_sums() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for dim in 1..=5usize {
            let blocks = 7;
            let x: Vec<f64> = (0..blocks * dim)
                .map(|_| rng.random::<f64>() * 10.0 - 5.0)
                .collect();
            let (mut starts, mut terms, mut weights) = (vec![0u32], Vec::new(), Vec::new());
            let entries = 40;
            for _ in 0..entries {
                for _ in 0..rng.random_range(0..3) {
                    let a = rng.random_range(0..blocks);
                    let b = (a + 1 + rng.random_range(0..blocks - 1)) % blocks;
                    terms.push(Term {
                        a: (a * dim) as u32,
                        b: (b * dim) as u32,
                    });
                    weights.push(rng.random::<f64>());
                }
                starts.push(terms.len() as u32);
            }
            let sq = SquaredDistances::new(dim, starts, terms, weights);
            let rest: Vec<f64> = (0..entries).map(|_| rng.random::<f64>()).collect();
            let prob: Vec<f64> = (0..entries).map(|_| rng.random::<f64>()).collect();
            // rows of 1 to 4 entries
            let mut row_entries = vec![0u32];
            while (*row_entries.last().unwrap() as usize) < entries {
                let next =
                    (*row_entries.last().unwrap() as usize + rng.random_range(1..5)).min(entries);
                row_entries.push(next as u32);
            }
            let rows = row_entries.len() - 1;
            let (mut cost, mut row_cost) = (vec![0.0; entries], vec![0.0; rows]);
            assert!(sq.costs_into(&x, (&rest, &prob, &row_entries), &mut cost, &mut row_cost));
            for k in 0..entries {
                let expected = rest[k] + sq.entry_cost(k, &x);
                assert!(
                    (cost[k] - expected).abs() <= 1e-12 * (1.0 + expected.abs()),
                    "dim {dim}, entry {k}"
                );
            }
            for r in 0..rows {
                let (lo, hi) = (row_entries[r] as usize, row_entries[r + 1] as usize);
                let expected: f64 = (lo..hi)
                    .map(|k| prob[k] * (rest[k] + sq.entry_cost(k, &x)))
                    .sum();
                assert!(
                    (row_cost[r] - expected).abs() <= 1e-12 * (1.0 + expected.abs()),
                    "dim {dim}, row {r}"
                );
            }
        }
    }

    /// The gradient from the terms against one `cost_gradient` call per entry, for random
    /// row weights and parameters; `None` when the model has no such gradient.
    fn gradient_error(model: &dyn ParaSdm, seed: u64) -> Option<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut compiled = CompiledModel::new(model).unwrap();
        let mut params = compiled.parameters().clone();
        for role in [Role::Manipulable, Role::Prescribed, Role::Fixed] {
            shake(&mut params, role, 30.0, &mut rng);
        }
        compiled.set_parameters(&params).unwrap();
        let weight: Vec<f64> = (0..compiled.num_rows())
            .map(|_| rng.random::<f64>())
            .collect();
        let mut fast = vec![f64::NAN; params.len()];
        if !compiled
            .squared_distance_gradient(|r| weight[r], &mut fast)
            .unwrap()
        {
            assert!(fast.iter().all(|&g| g == 0.0));
            return None;
        }
        let mut reference = vec![0.0; params.len()];
        let mut sink = CostGradient::accumulate(compiled.parameters(), &mut reference);
        compiled
            .for_each_cost_gradient(&mut sink, |r| weight[r], |_, _| {})
            .unwrap();
        let scale = reference.iter().fold(1.0f64, |m, g| m.max(g.abs()));
        let worst = fast
            .iter()
            .zip(&reference)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        Some(worst / scale)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        #[test]
        fn gradient_from_the_terms_equals_the_per_entry_gradients(seed in 0u64..1_000_000) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let pts = points(1 + rng.random_range(0..30), &mut rng);
            let k = 1 + rng.random_range(0..6);
            let clustering = Clustering::new(&pts, k).unwrap();
            let cells = RelayNetwork::small_cells(&pts, [0.0, 0.0], k).unwrap();
            for model in [&clustering as &dyn ParaSdm, &cells] {
                let error = gradient_error(model, seed);
                prop_assert!(error.is_some_and(|e| e <= 1e-13), "relative error {:?}", error);
            }
            // a rest that depends on the points: not declared constant, no shortcut
            prop_assert_eq!(gradient_error(&Offset(clustering, false), seed), None);
        }
    }

    #[test]
    fn terms_of_different_dimensions_are_refused() {
        let model = Offset(Clustering::new(&[[0.0, 0.0], [1.0, 1.0]], 2).unwrap(), true);
        let compiled = CompiledModel::new(&model).unwrap();
        assert!(matches!(
            compiled.squared_distances(),
            Err(Error::ParameterMismatch { .. })
        ));
    }
}
