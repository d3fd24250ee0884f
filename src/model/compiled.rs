//! The compact sparse form every solver sweeps over.
//!
//! A model is read once into flat arrays: for each state a range of *rows* (one per admissible
//! action), for each row a range of *entries* `(s', p(s'|s,a), c(s,a,s'))`. Per row the engine
//! caches `Σ p c` and `Σ p log p`, so the soft Bellman operator at any β is
//!
//! $$\Lambda(s,a) = \underbrace{\textstyle\sum_{s'} p\,c}_{\text{row cost}}
//!   + \frac{\gamma}{\beta}\underbrace{\textstyle\sum_{s'} p\log p}_{\text{row entropy}}
//!   + \gamma \textstyle\sum_{s'} p\,V(s'),$$
//!
//! one multiply-add per entry. Costs are re-evaluated only by
//! [`set_parameters`](CompiledModel::set_parameters), which also refreshes, in place, the
//! probabilities of the rows that [depend on the parameters](ParaSdm::transitions_depend_on_parameters)
//! (their successor sets, and so the support graph, stay those compiled; docs/math.md §9).

use crate::engine::components::Components;
use crate::error::{Error, Result};
use crate::model::distances::SquaredDistances;
use crate::model::params::{CostGradient, Owner, Parameters, Role};
use crate::model::ParaSdm;
use std::sync::{Arc, OnceLock};

/// Tolerance on `|Σ_s' p(s'|s,a) - 1|`.
pub const PROBABILITY_SUM_TOLERANCE: f64 = 1e-9;

/// A borrowed view of a [`CompiledModel`]'s flat row arrays (in the style of faer's `MatRef`:
/// `Copy`, taken once before a hot loop and captured by value by its parallel tasks, which
/// need not share the model itself).
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowsRef<'a> {
    /// Rows of state `s` are `state_rows[s]..state_rows[s + 1]`.
    pub state_rows: &'a [u32],
    /// Entries of row `r` are `row_entries[r]..row_entries[r + 1]`.
    pub row_entries: &'a [u32],
    /// Successor `s'` of each entry.
    pub succ: &'a [u32],
    /// `p(s'|s,a)` of each entry.
    pub prob: &'a [f64],
    /// `Σ_s' p c` of each row, at the current parameters.
    pub row_cost: &'a [f64],
    /// `Σ_s' p log p ≤ 0` of each row.
    pub row_plogp: &'a [f64],
}

impl RowsRef<'_> {
    /// The rows of state `s`.
    #[inline(always)]
    pub fn rows(&self, s: usize) -> std::ops::Range<usize> {
        self.state_rows[s] as usize..self.state_rows[s + 1] as usize
    }

    /// The entries of row `r`.
    #[inline(always)]
    pub fn entries(&self, r: usize) -> std::ops::Range<usize> {
        self.row_entries[r] as usize..self.row_entries[r + 1] as usize
    }
}

/// A model compiled into flat sparse arrays (see the module docs).
pub struct CompiledModel<'m> {
    model: &'m dyn ParaSdm,
    gamma: f64,
    terminal: Vec<bool>,
    weights: Vec<f64>,
    /// Rows of state `s` are `state_rows[s]..state_rows[s+1]`.
    state_rows: Vec<u32>,
    row_state: Vec<u32>,
    row_action: Vec<u32>,
    /// Entries of row `r` are `row_entries[r]..row_entries[r+1]`.
    row_entries: Vec<u32>,
    succ: Vec<u32>,
    prob: Vec<f64>,
    cost: Vec<f64>,
    row_cost: Vec<f64>,
    row_plogp: Vec<f64>,
    /// Whether each row's probabilities depend on θ.
    row_dependent: Vec<bool>,
    /// The rows whose probabilities depend on θ, refreshed by `set_parameters`.
    dependent_rows: Vec<u32>,
    /// Reused buffers of the refresh: a row as the model lists it, and the entry of each
    /// successor in the row being refreshed.
    refresh_row: Vec<(usize, f64)>,
    refresh_slot: Vec<u32>,
    params: Parameters,
    /// The strongly connected components of the support graph, computed on first use (the
    /// support is fixed at compile time: moving the parameters changes costs and the
    /// probabilities of parameter-dependent rows, never the successor sets).
    components: OnceLock<Arc<Components>>,
    /// Whether one cyclic component holds more than half of the states (see
    /// [`has_giant_component`](Self::has_giant_component)), found once.
    giant_component: OnceLock<bool>,
    /// The squared-distance terms of every entry (`None`: some entry declares none), read
    /// on first use (they are structural, like the successor sets).
    squared_distances: OnceLock<Result<Option<Arc<SquaredDistances>>>>,
    /// `c₀ = c - Σ w ‖θ_A - θ_B‖²` of every entry at the parameters of the last full cost
    /// evaluation (empty until squared-distance terms are compiled): free of manipulable
    /// parameters, so the costs after a move of manipulable blocks alone are `c₀` plus the
    /// terms, without a call to the model's `cost`. Emptied when every entry's `c₀` is 0
    /// (`cost_rest_is_zero`).
    cost_rest: Vec<f64>,
    /// Whether the last full cost evaluation found `c₀ = 0` for every entry (the costs are
    /// their squared-distance terms alone; `cost_rest` is then empty).
    cost_rest_is_zero: bool,
}

/// `p log p`, with its limit 0 at `p = 0`.
#[inline]
pub(crate) fn plogp(p: f64) -> f64 {
    if p > 0.0 {
        p * p.ln()
    } else {
        0.0
    }
}

/// The factors a parameter-dependent row's `∂p(s'|s,a)/∂θ` multiplies in `∂Λ(s,a)/∂θ`
/// (docs/math.md §9): `c(s,a,s') + (γ/β) log p(s'|s,a) + γ V(s')`.
#[derive(Clone, Copy)]
pub(crate) struct TransitionTerms<'a> {
    /// The values `V` at the fixed point.
    pub values: &'a [f64],
    /// `γ/β` (0 for the hard problem).
    pub gamma_over_beta: f64,
    /// `extra(r, k)`: a further factor of entry `k`'s `∂p` in row `r`, not scaled by the row's
    /// weight and taken also where that weight is 0 (the constrained gradient's terms of
    /// capacity coefficients that move with θ, docs/math.md §7).
    pub extra: Option<&'a dyn Fn(usize, usize) -> f64>,
}

impl std::fmt::Debug for CompiledModel<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CompiledModel")
            .field("states", &self.num_states())
            .field("rows", &self.num_rows())
            .field("entries", &self.num_entries())
            .field("gamma", &self.gamma)
            .finish()
    }
}

fn check_index(what: &'static str, index: usize, len: usize) -> Result<()> {
    if index < len {
        Ok(())
    } else {
        Err(Error::IndexOutOfRange { what, index, len })
    }
}

/// A cost must be finite: [`Error::NonFiniteCost`] otherwise.
fn check_cost(value: f64, (state, action, next): (usize, usize, usize)) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Error::NonFiniteCost {
            state,
            action,
            next,
            value,
        })
    }
}

fn to_u32(n: usize) -> Result<u32> {
    u32::try_from(n).map_err(|_| Error::InvalidModel {
        what: "model size",
        reason: format!("{n} rows or entries exceed the 32-bit index range"),
    })
}

impl<'m> CompiledModel<'m> {
    /// Checks that `values` holds one finite value per state (a warm start, or the values a
    /// backup starts from); `what` names them in the error.
    pub(crate) fn check_values(&self, values: &[f64], what: &'static str) -> Result<()> {
        if values.len() != self.num_states() || values.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument {
                name: what,
                reason: format!("needs {} finite values", self.num_states()),
            });
        }
        Ok(())
    }

    /// Reads and validates `model` at its own [`parameters`](ParaSdm::parameters).
    pub fn new(model: &'m dyn ParaSdm) -> Result<Self> {
        let n = model.num_states();
        let m = model.num_actions();
        if n == 0 {
            return Err(Error::Empty);
        }
        let gamma = model.discount();
        if !(gamma > 0.0 && gamma <= 1.0) {
            return Err(Error::InvalidDiscount { gamma });
        }
        let params = model.parameters();
        if params.num_states() != n || params.num_actions() != m {
            return Err(Error::ParameterMismatch {
                reason: format!(
                    "model has {n} states and {m} actions, its parameters are laid out for {} and {}",
                    params.num_states(),
                    params.num_actions()
                ),
            });
        }
        params.check_same_layout(&params)?;

        let mut terminal = Vec::with_capacity(n);
        let mut weights = Vec::with_capacity(n);
        let mut state_rows = Vec::with_capacity(n + 1);
        let mut row_state = Vec::new();
        let mut row_action = Vec::new();
        let mut row_entries = vec![0u32];
        let mut row_dependent = Vec::new();
        let mut dependent_rows = Vec::new();
        let mut succ = Vec::new();
        let mut prob = Vec::new();
        let mut actions = Vec::new();
        let mut row = Vec::new();
        let mut seen_action = vec![usize::MAX; m];
        let mut slot_of_succ = vec![usize::MAX; n];
        state_rows.push(0);
        for s in 0..n {
            let w = model.state_weight(s);
            if !(w.is_finite() && w >= 0.0) {
                return Err(Error::InvalidModel {
                    what: "state weight",
                    reason: format!("ρ({s}) = {w} must be finite and non-negative"),
                });
            }
            weights.push(w);
            let is_terminal = model.is_terminal(s);
            terminal.push(is_terminal);
            if !is_terminal {
                actions.clear();
                model.admissible_actions(s, &mut actions);
                if actions.is_empty() {
                    return Err(Error::NoAdmissibleAction { state: s });
                }
                for &a in &actions {
                    check_index("action", a, m)?;
                    if seen_action[a] == s {
                        return Err(Error::DuplicateAction {
                            state: s,
                            action: a,
                        });
                    }
                    seen_action[a] = s;
                    row.clear();
                    model.transitions(s, a, &params, &mut row);
                    // a parameter-dependent row keeps its zero entries: they may grow later
                    let dependent = model.transitions_depend_on_parameters(s, a);
                    if dependent {
                        dependent_rows.push(to_u32(row_action.len())?);
                    }
                    row_dependent.push(dependent);
                    let first = succ.len();
                    let mut sum = 0.0;
                    for &(next, p) in &row {
                        check_index("state", next, n)?;
                        if !(p.is_finite() && p >= 0.0) {
                            return Err(Error::InvalidProbability {
                                state: s,
                                action: a,
                                next,
                                prob: p,
                            });
                        }
                        sum += p;
                        if p == 0.0 && !dependent {
                            continue;
                        }
                        // merge repeated successors
                        let slot = slot_of_succ[next];
                        if slot != usize::MAX && slot >= first && succ[slot] as usize == next {
                            prob[slot] += p;
                        } else {
                            slot_of_succ[next] = succ.len();
                            succ.push(next as u32);
                            prob.push(p);
                        }
                    }
                    if (sum - 1.0).abs() > PROBABILITY_SUM_TOLERANCE {
                        return Err(Error::ProbabilitiesDoNotSumToOne {
                            state: s,
                            action: a,
                            sum,
                        });
                    }
                    row_state.push(s as u32);
                    row_action.push(a as u32);
                    row_entries.push(to_u32(succ.len())?);
                }
            }
            state_rows.push(to_u32(row_action.len())?);
        }
        let rows = row_action.len();
        let mut compiled = Self {
            model,
            gamma,
            terminal,
            weights,
            state_rows,
            row_state,
            row_action,
            row_entries,
            cost: vec![0.0; succ.len()],
            succ,
            prob,
            row_cost: vec![0.0; rows],
            row_plogp: vec![0.0; rows],
            row_dependent,
            dependent_rows,
            refresh_row: Vec::new(),
            refresh_slot: vec![u32::MAX; n],
            params,
            components: OnceLock::new(),
            giant_component: OnceLock::new(),
            squared_distances: OnceLock::new(),
            cost_rest: Vec::new(),
            cost_rest_is_zero: false,
        };
        compiled.fill_row_entropy();
        compiled.evaluate_costs()?;
        if gamma == 1.0 {
            compiled.check_terminal_reachable()?;
        }
        Ok(compiled)
    }

    fn fill_row_entropy(&mut self) {
        for r in 0..self.num_rows() {
            self.row_plogp[r] = self.entries(r).map(|k| plogp(self.prob[k])).sum();
        }
    }

    /// Re-reads every parameter-dependent row at the current parameters into its compiled
    /// entries, checking it: successors of the compiled row only, each `p` finite and
    /// non-negative, `|Σ p - 1| ≤` [`PROBABILITY_SUM_TOLERANCE`]. No allocation.
    fn refresh_transitions(&mut self) -> Result<()> {
        let mut row = std::mem::take(&mut self.refresh_row);
        let result = (0..self.dependent_rows.len())
            .try_for_each(|i| self.refresh_row(self.dependent_rows[i] as usize, &mut row));
        self.refresh_row = row;
        result
    }

    fn refresh_row(&mut self, r: usize, row: &mut Vec<(usize, f64)>) -> Result<()> {
        let (s, a) = (self.row_state(r), self.row_action(r));
        let entries = self.entries(r);
        row.clear();
        self.model.transitions(s, a, &self.params, row);
        for k in entries.clone() {
            self.prob[k] = 0.0;
            self.refresh_slot[self.succ[k] as usize] = k as u32;
        }
        let off_simplex = |reason: String| Error::TransitionOffSimplex {
            state: s,
            action: a,
            reason,
            parameters: self.params.describe_for_row(s, a),
        };
        let mut sum = 0.0;
        for &(next, p) in row.iter() {
            let slot = self
                .refresh_slot
                .get(next)
                .map_or(usize::MAX, |&k| k as usize);
            if !(entries.contains(&slot) && self.succ[slot] as usize == next) {
                return Err(off_simplex(format!(
                    "successor {next} is not among the row's compiled successors"
                )));
            }
            if !(p.is_finite() && p >= 0.0) {
                return Err(off_simplex(format!("p({next}) = {p} is not a probability")));
            }
            self.prob[slot] += p;
            sum += p;
        }
        if !((sum - 1.0).abs() <= PROBABILITY_SUM_TOLERANCE) {
            return Err(off_simplex(format!(
                "the probabilities sum to {sum}, not 1"
            )));
        }
        self.row_plogp[r] = entries.map(|k| plogp(self.prob[k])).sum();
        Ok(())
    }

    /// `cost[k] = c(s,a,s')` and `row_cost[r] = Σ p c` at the current parameters, from the
    /// model's [`cost`](ParaSdm::cost) (and, once squared-distance terms are compiled, the
    /// rest `c₀` of every cost without them).
    fn evaluate_costs(&mut self) -> Result<()> {
        let terms = match self.squared_distances.get() {
            Some(Ok(Some(terms))) => Some(Arc::clone(terms)),
            _ => None,
        };
        self.cost_rest_is_zero = false;
        if terms.is_some() {
            self.cost_rest.resize(self.succ.len(), 0.0);
        }
        for r in 0..self.num_rows() {
            let (s, a) = (self.row_state[r] as usize, self.row_action[r] as usize);
            let mut acc = 0.0;
            for k in self.entries(r) {
                let next = self.succ[k] as usize;
                let c = self.model.cost(s, a, next, &self.params);
                check_cost(c, (s, a, next))?;
                self.cost[k] = c;
                if let Some(terms) = &terms {
                    self.cost_rest[k] = c - terms.entry_cost(k, self.params.as_slice());
                }
                acc += self.prob[k] * c;
            }
            self.row_cost[r] = acc;
        }
        self.cost_rest_is_zero = terms.is_some() && self.cost_rest.iter().all(|&c| c == 0.0);
        if self.cost_rest_is_zero {
            self.cost_rest = Vec::new();
        }
        Ok(())
    }

    /// Checks the model's declaration that the rest `c₀ = c - Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²`
    /// of every cost is a constant
    /// ([`squared_distance_rest_is_constant`](ParaSdm::squared_distance_rest_is_constant)),
    /// on which the gradient and the costs after a move of any block rely, as the terms are
    /// compiled: `c₀` of every entry at θ' (each parameter `x` moved by
    /// `(1 + |x|) (0.05 + 0.01 (j mod 7))`, `j` its index) must be that at the present
    /// parameters to rounding. An entry whose cost is not finite at θ' is skipped.
    fn check_constant_rest(&self, terms: &SquaredDistances) -> Result<()> {
        let mut moved = self.params.clone();
        for (j, x) in moved.as_mut_slice().iter_mut().enumerate() {
            *x += (1.0 + x.abs()) * (0.05 + 0.01 * (j % 7) as f64);
        }
        for r in 0..self.num_rows() {
            let (s, a) = (self.row_state[r] as usize, self.row_action[r] as usize);
            for k in self.entries(r) {
                let next = self.succ[k] as usize;
                let c = self.model.cost(s, a, next, &moved);
                if !c.is_finite() {
                    continue;
                }
                let rest = c - terms.entry_cost(k, moved.as_slice());
                let now = self.cost[k];
                let before = now - terms.entry_cost(k, self.params.as_slice());
                if !((rest - before).abs() <= 1e-9 * (1.0 + c.abs() + now.abs())) {
                    return Err(Error::InvalidModel {
                        what: "squared_distance_rest_is_constant",
                        reason: format!(
                            "the model declares the rest of its costs beyond their squared-distance terms constant, but at transition ({s}, {a}, {next}) it moves from {before} to {rest} when the parameters move: return false from squared_distance_rest_is_constant, or leave the parameters out of that rest"
                        ),
                    });
                }
            }
        }
        Ok(())
    }

    /// The costs `c_k = c₀_k + Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` from the compiled
    /// squared-distance terms and the rest `c₀` of the last full evaluation, and the row
    /// costs; valid while only manipulable blocks moved since then, or any block when the
    /// model declares `c₀` constant.
    fn evaluate_squared_distance_costs(&mut self, terms: &SquaredDistances) -> Result<()> {
        let finite = terms.costs_into(
            self.params.as_slice(),
            (&self.cost_rest, &self.prob, &self.row_entries),
            &mut self.cost,
            &mut self.row_cost,
        );
        if finite {
            return Ok(());
        }
        // a non-finite cost leaves its row cost non-finite (p > 0 on every entry)
        for r in (0..self.row_cost.len()).filter(|&r| !self.row_cost[r].is_finite()) {
            let (s, a) = (self.row_state[r] as usize, self.row_action[r] as usize);
            for k in self.entries(r) {
                check_cost(self.cost[k], (s, a, self.succ[k] as usize))?;
            }
        }
        Ok(())
    }

    /// The squared-distance terms of every entry, compiled on first use, or `None` where
    /// some entry declares none or the transitions move with θ
    /// ([`SquaredDistances::compile`]).
    pub(crate) fn squared_distances(&self) -> Result<Option<Arc<SquaredDistances>>> {
        self.squared_distances
            .get_or_init(|| {
                let terms = SquaredDistances::compile(self)?;
                if let Some(terms) = &terms {
                    if self.model.squared_distance_rest_is_constant() {
                        self.check_constant_rest(terms)?;
                    }
                }
                Ok(terms.map(Arc::new))
            })
            .clone()
    }

    /// The rest `c₀_k = c_k - Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` of every entry's cost at the
    /// last full cost evaluation, once the squared-distance terms are compiled and such an
    /// evaluation has run since (`None` before): the costs at any θ that differs from the
    /// present parameters in manipulable blocks only (any block when the model declares `c₀`
    /// constant) are `c₀` plus the terms. An empty slice: `c₀` is zero for every entry.
    pub(crate) fn squared_distance_rest(&self) -> Option<&[f64]> {
        let compiled = matches!(self.squared_distances.get(), Some(Ok(Some(_))));
        (compiled && self.cost_rest_read()).then_some(&self.cost_rest[..])
    }

    /// Whether a full cost evaluation read the rest `c₀` since the terms were compiled.
    fn cost_rest_read(&self) -> bool {
        self.cost_rest_is_zero || self.cost_rest.len() == self.succ.len()
    }

    /// The compiled squared-distance terms, if compiled and declared, when `params` differs
    /// from the present parameters in manipulable blocks only, or anywhere when the model
    /// declares the rest `c₀` constant
    /// ([`squared_distance_rest_is_constant`](ParaSdm::squared_distance_rest_is_constant)),
    /// the roles unchanged: the costs at `params` are then those terms plus the stored `c₀`.
    fn squared_distance_shortcut(&self, params: &Parameters) -> Option<Arc<SquaredDistances>> {
        let terms = match self.squared_distances.get() {
            Some(Ok(Some(terms))) if self.cost_rest_read() => terms,
            _ => return None,
        };
        let constant_rest = self.model.squared_distance_rest_is_constant();
        let (old, new) = (self.params.as_slice(), params.as_slice());
        let rest_unchanged = self.params.blocks().zip(params.blocks()).all(
            |((_, role, range), (_, new_role, _))| {
                role == new_role
                    && (constant_rest
                        || role == Role::Manipulable
                        || old[range.clone()] == new[range])
            },
        );
        rest_unchanged.then(|| Arc::clone(terms))
    }

    /// `grad = Σ_r row_weight(r) Σ_k p_k ∂c_k/∂θ` from the compiled squared-distance terms
    /// (compiled on first use) when the model declares them for every transition and the
    /// rest of its costs constant
    /// ([`squared_distance_rest_is_constant`](ParaSdm::squared_distance_rest_is_constant));
    /// returns whether it did. Otherwise, or should a component come out non-finite, `grad` is
    /// zero (the per-transition route then reports the transition at fault).
    pub(crate) fn squared_distance_gradient(
        &self,
        row_weight: impl FnMut(usize) -> f64,
        grad: &mut [f64],
    ) -> Result<bool> {
        grad.fill(0.0);
        if !self.model.squared_distance_rest_is_constant() {
            return Ok(false);
        }
        let Some(terms) = self.squared_distances()? else {
            return Ok(false);
        };
        terms.add_gradient(self, row_weight, self.params.as_slice(), grad);
        if !grad.iter().all(|g| g.is_finite()) {
            grad.fill(0.0);
            return Ok(false);
        }
        Ok(true)
    }

    /// With γ = 1 every non-terminal state must reach a terminal state under some policy.
    fn check_terminal_reachable(&self) -> Result<()> {
        let n = self.num_states();
        // reverse adjacency over all admissible rows
        let mut indeg_start = vec![0u32; n + 1];
        for &t in &self.succ {
            indeg_start[t as usize + 1] += 1;
        }
        for i in 0..n {
            indeg_start[i + 1] += indeg_start[i];
        }
        let mut fill = indeg_start.clone();
        let mut preds = vec![0u32; self.succ.len()];
        for r in 0..self.num_rows() {
            for k in self.entries(r) {
                let t = self.succ[k] as usize;
                preds[fill[t] as usize] = self.row_state[r];
                fill[t] += 1;
            }
        }
        let mut reached = self.terminal.clone();
        let mut stack: Vec<usize> = (0..n).filter(|&s| self.terminal[s]).collect();
        while let Some(t) = stack.pop() {
            for &p in &preds[indeg_start[t] as usize..indeg_start[t + 1] as usize] {
                if !reached[p as usize] {
                    reached[p as usize] = true;
                    stack.push(p as usize);
                }
            }
        }
        match reached.iter().position(|&r| !r) {
            Some(state) => Err(Error::TerminalUnreachable { state }),
            None => Ok(()),
        }
    }

    /// Replaces the parameters (same layout), refreshes the probabilities of the
    /// parameter-dependent rows and re-evaluates every cost. On an error (a row off the
    /// simplex, [`Error::TransitionOffSimplex`]; a non-finite cost) the previous parameters
    /// stay in force.
    ///
    /// Once the engine has compiled the model's
    /// [`squared_distance_terms`](ParaSdm::squared_distance_terms) (annealing by the
    /// centroid update does), a move of manipulable blocks alone re-evaluates the costs as
    /// `c₀ + Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` from those terms, `c₀` being the rest of each
    /// cost at the last call of [`cost`](ParaSdm::cost) (free of manipulable parameters, as
    /// the declaration says).
    pub fn set_parameters(&mut self, params: &Parameters) -> Result<()> {
        self.params.check_same_layout(params)?;
        let shortcut = self.squared_distance_shortcut(params);
        let previous = std::mem::replace(&mut self.params, params.clone());
        let refreshed = match shortcut {
            Some(terms) => self.evaluate_squared_distance_costs(&terms),
            None => self.refresh_at_current(),
        };
        if let Err(e) = refreshed {
            self.params = previous;
            self.refresh_at_current()?;
            return Err(e);
        }
        Ok(())
    }

    fn refresh_at_current(&mut self) -> Result<()> {
        self.refresh_transitions()?;
        self.evaluate_costs()
    }

    /// Whether some row's probabilities depend on the parameters.
    pub fn transitions_depend_on_parameters(&self) -> bool {
        !self.dependent_rows.is_empty()
    }

    /// Whether row `r`'s probabilities depend on the parameters.
    #[inline]
    pub fn row_depends_on_parameters(&self, r: usize) -> bool {
        self.row_dependent[r]
    }

    /// The model this was compiled from.
    pub fn model(&self) -> &'m dyn ParaSdm {
        self.model
    }

    /// Current parameters.
    pub fn parameters(&self) -> &Parameters {
        &self.params
    }

    /// Discount γ.
    pub fn gamma(&self) -> f64 {
        self.gamma
    }

    /// Number of states.
    pub fn num_states(&self) -> usize {
        self.terminal.len()
    }

    /// Number of actions.
    pub fn num_actions(&self) -> usize {
        self.params.num_actions()
    }

    /// Number of admissible `(s, a)` rows.
    pub fn num_rows(&self) -> usize {
        self.row_action.len()
    }

    /// Number of transition entries `(s, a, s')` with `p > 0`.
    pub fn num_entries(&self) -> usize {
        self.succ.len()
    }

    /// Whether `s` is terminal.
    pub fn is_terminal(&self, s: usize) -> bool {
        self.terminal[s]
    }

    /// Weights ρ.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Rows of state `s`.
    #[inline]
    pub fn rows(&self, s: usize) -> std::ops::Range<usize> {
        self.rows_ref().rows(s)
    }

    /// Entries of row `r`.
    #[inline]
    pub fn entries(&self, r: usize) -> std::ops::Range<usize> {
        self.rows_ref().entries(r)
    }

    /// State of row `r`.
    #[inline]
    pub fn row_state(&self, r: usize) -> usize {
        self.row_state[r] as usize
    }

    /// Action of row `r`.
    #[inline]
    pub fn row_action(&self, r: usize) -> usize {
        self.row_action[r] as usize
    }

    /// The row of `(s, a)`, if `a` is admissible in `s`.
    pub fn row_of(&self, s: usize, a: usize) -> Option<usize> {
        self.rows(s).find(|&r| self.row_action[r] as usize == a)
    }

    /// Successor of entry `k`.
    #[inline]
    pub fn successor(&self, k: usize) -> usize {
        self.succ[k] as usize
    }

    /// Probability of entry `k`.
    #[inline]
    pub fn probability(&self, k: usize) -> f64 {
        self.prob[k]
    }

    /// Cost of entry `k` at the current parameters.
    #[inline]
    pub fn cost(&self, k: usize) -> f64 {
        self.cost[k]
    }

    /// `Σ_s' p c` of row `r`.
    #[inline]
    pub fn row_cost(&self, r: usize) -> f64 {
        self.row_cost[r]
    }

    /// `Σ_s' p log p ≤ 0` of row `r`.
    #[inline]
    pub fn row_plogp(&self, r: usize) -> f64 {
        self.row_plogp[r]
    }

    /// Whether one cyclic component of the support graph holds more than half of the states:
    /// from the decomposition if it is already computed, else by the cheaper
    /// [`giant_component_of_first_state`](crate::engine::components::giant_component_of_first_state)
    /// (a `false` from it falls back to the decomposition). Found once per compiled model.
    pub(crate) fn has_giant_component(&self) -> bool {
        *self
            .giant_component
            .get_or_init(|| match self.components.get() {
                Some(components) => 2 * components.largest_cyclic() > self.num_states(),
                None => {
                    crate::engine::components::giant_component_of_first_state(self)
                        || 2 * self.components().largest_cyclic() > self.num_states()
                }
            })
    }

    /// The strongly connected components of the support graph in reverse topological order
    /// (docs/math.md §10), computed once per compiled model.
    pub(crate) fn components(&self) -> Arc<Components> {
        Arc::clone(
            self.components
                .get_or_init(|| Arc::new(Components::new(self))),
        )
    }

    /// The flat row arrays, borrowed, for the hot loops.
    #[inline]
    pub(crate) fn rows_ref(&self) -> RowsRef<'_> {
        RowsRef {
            state_rows: &self.state_rows,
            row_entries: &self.row_entries,
            succ: &self.succ,
            prob: &self.prob,
            row_cost: &self.row_cost,
            row_plogp: &self.row_plogp,
        }
    }

    /// Calls the model's cost gradient for every entry, with weight `row_weight(r) · p`:
    /// the sink accumulates `Σ_r row_weight(r) Σ_k p_k ∂c_k/∂θ` (the envelope gradient with
    /// the transitions held constant, a test's reference).
    #[cfg(test)]
    pub(crate) fn for_each_cost_gradient(
        &self,
        sink: &mut CostGradient,
        row_weight: impl FnMut(usize) -> f64,
        after_row: impl FnMut(usize, &mut CostGradient),
    ) -> Result<()> {
        self.for_each_cost_gradient_at(&self.params, sink, row_weight, after_row)
    }

    /// Calls the model's cost gradient for every entry, evaluated at `params` (same layout),
    /// with weight `row_weight(r) · p` (the present `p`): the sink accumulates
    /// `Σ_r row_weight(r) Σ_k p_k ∂c_k/∂θ(params)`.
    pub(crate) fn for_each_cost_gradient_at(
        &self,
        params: &Parameters,
        sink: &mut CostGradient,
        row_weight: impl FnMut(usize) -> f64,
        after_row: impl FnMut(usize, &mut CostGradient),
    ) -> Result<()> {
        self.visit_entries(sink, row_weight, after_row, None, |s, a, next, sink| {
            self.model.cost_gradient(s, a, next, params, sink);
            true
        })
    }

    /// The derivative of the Bellman row terms, `Σ_r row_weight(r) ∂Λ_r/∂θ` with
    /// (docs/math.md §9)
    ///
    /// $$\frac{\partial\Lambda(s,a)}{\partial\theta} = \sum_{s'} \Big[p\,\frac{\partial c}{\partial\theta}
    ///   + \frac{\partial p}{\partial\theta}\Big(c + \frac{\gamma}{\beta}\log p + \gamma V(s')\Big)\Big]$$
    ///
    /// (the second part only for parameter-dependent rows; at `p = 0` the `log p` factor is
    /// dropped: there `∂p = 0`, since `p ≥ 0` around θ). Equals
    /// [`for_each_cost_gradient_at`](Self::for_each_cost_gradient_at) the present parameters
    /// when no row depends on θ.
    pub(crate) fn for_each_bellman_gradient(
        &self,
        sink: &mut CostGradient,
        row_weight: impl FnMut(usize) -> f64,
        after_row: impl FnMut(usize, &mut CostGradient),
        terms: TransitionTerms,
    ) -> Result<()> {
        self.visit_entries(
            sink,
            row_weight,
            after_row,
            Some(terms),
            |s, a, next, sink| {
                self.model.cost_gradient(s, a, next, &self.params, sink);
                true
            },
        )
    }

    /// Adds `Σ_r row_weight(r) Σ_k p_k (∂²c_k/∂θ²) d` to the sink, each transition's product
    /// from the model's [`cost_hessian_vector`](ParaSdm::cost_hessian_vector) or, where it
    /// supplies none, from its [`squared_distance_terms`](ParaSdm::squared_distance_terms)
    /// (`terms` is a reused buffer). Stops at the first transition that has neither and
    /// reports [`Curvature::Missing`]; the sink then holds a partial sum. Visits the rows
    /// `rows` only (`0..num_rows()` for all).
    pub(crate) fn for_each_cost_curvature(
        &self,
        rows: impl IntoIterator<Item = usize>,
        sink: &mut CostGradient,
        row_weight: impl FnMut(usize) -> f64,
        direction: &[f64],
        terms: &mut Vec<(Owner, Owner, f64)>,
    ) -> Result<Curvature> {
        let mut found = Curvature::Supplied;
        self.visit_rows(
            rows,
            sink,
            row_weight,
            |_, _| {},
            None,
            |s, a, next, sink| {
                let model = self.model;
                if model.cost_hessian_vector(s, a, next, &self.params, direction, sink) {
                    return true;
                }
                terms.clear();
                if !model.squared_distance_terms(s, a, next, terms) {
                    found = Curvature::Missing;
                    return false;
                }
                for &(first, second, weight) in terms.iter() {
                    sink.add_squared_distance_curvature(first, second, weight, direction);
                }
                found = Curvature::SquaredDistances;
                true
            },
        )
        .map_err(|e| match e {
            Error::BadGradient {
                state,
                action,
                next,
                reason,
            } => Error::BadGradient {
                state,
                action,
                next,
                reason: format!("in its curvature along a direction: {reason}"),
            },
            other => other,
        })?;
        Ok(found)
    }

    /// Calls `visit(s, a, s', sink)` for every entry of every row with `row_weight(r) ≠ 0`,
    /// the sink's weight set to `row_weight(r) · p`, until `visit` returns `false`; with
    /// `transitions`, then the model's [row transition gradient](ParaSdm::transition_gradient_row)
    /// of every parameter-dependent row, each entry's factor `row_weight(r)` times its
    /// [`TransitionTerms`] factor plus their `extra`. Turns a fault the sink noted into [`Error::BadGradient`].
    /// `after_row` follows every row.
    fn visit_entries(
        &self,
        sink: &mut CostGradient,
        row_weight: impl FnMut(usize) -> f64,
        after_row: impl FnMut(usize, &mut CostGradient),
        transitions: Option<TransitionTerms>,
        visit: impl FnMut(usize, usize, usize, &mut CostGradient) -> bool,
    ) -> Result<()> {
        self.visit_rows(
            0..self.num_rows(),
            sink,
            row_weight,
            after_row,
            transitions,
            visit,
        )
    }

    /// [`visit_entries`](Self::visit_entries) over the rows `rows` only.
    fn visit_rows(
        &self,
        rows: impl IntoIterator<Item = usize>,
        sink: &mut CostGradient,
        mut row_weight: impl FnMut(usize) -> f64,
        mut after_row: impl FnMut(usize, &mut CostGradient),
        transitions: Option<TransitionTerms>,
        mut visit: impl FnMut(usize, usize, usize, &mut CostGradient) -> bool,
    ) -> Result<()> {
        let fault = |sink: &mut CostGradient, s, a, next, what: &str| {
            sink.take_fault().map(|reason| Error::BadGradient {
                state: s,
                action: a,
                next,
                reason: format!("{what}{reason}"),
            })
        };
        // one dependent row's successors and the factors of their ∂p (reused)
        let (mut successors, mut factors) = (Vec::new(), Vec::new());
        for r in rows {
            let w = row_weight(r);
            let (s, a) = (self.row_state(r), self.row_action(r));
            if w != 0.0 {
                for k in self.entries(r) {
                    let next = self.successor(k);
                    sink.set_weight(w * self.prob[k]);
                    let go_on = visit(s, a, next, sink);
                    if let Some(e) = fault(sink, s, a, next, "") {
                        return Err(e);
                    }
                    if !go_on {
                        return Ok(());
                    }
                }
            }
            if let Some(terms) = transitions.filter(|_| self.row_dependent[r]) {
                if (w != 0.0 || terms.extra.is_some())
                    && self.row_factors(r, w, &terms, &mut successors, &mut factors)
                {
                    sink.set_weight(1.0);
                    self.model.transition_gradient_row(
                        s,
                        a,
                        &successors,
                        &factors,
                        &self.params,
                        sink,
                    );
                    let first = successors.first().copied().unwrap_or(s);
                    if let Some(e) = fault(sink, s, a, first, "in the row's ∂p/∂θ: ") {
                        return Err(e);
                    }
                }
            }
            after_row(r, sink);
        }
        Ok(())
    }

    /// Fills the successors of row `r` and the factors of their `∂p`: `weight` times
    /// `c + (γ/β) log p + γ V(s')` (the `log p` left out at `p = 0`) plus the terms' `extra`.
    /// Returns whether some factor is non-zero.
    fn row_factors(
        &self,
        r: usize,
        weight: f64,
        terms: &TransitionTerms,
        successors: &mut Vec<usize>,
        factors: &mut Vec<f64>,
    ) -> bool {
        successors.clear();
        factors.clear();
        for k in self.entries(r) {
            let next = self.successor(k);
            let p = self.prob[k];
            let entropy = if p > 0.0 { p.ln() } else { 0.0 };
            let own =
                self.cost[k] + terms.gamma_over_beta * entropy + self.gamma * terms.values[next];
            let extra = terms.extra.map_or(0.0, |f| f(r, k));
            successors.push(next);
            factors.push(weight * own + extra);
        }
        factors.iter().any(|&f| f != 0.0)
    }

    /// Adds `Σ_r row_weight(r) Σ_k f_k (∂²p_k/∂θ²) d` over the parameter-dependent rows
    /// among `rows`, `f_k = c + (γ/β) log p + γ V(s')` at the present parameters (docs/math.md
    /// §9), each row's product from the model's
    /// [`transition_hessian_row`](ParaSdm::transition_hessian_row). Stops at the first row
    /// that supplies none and reports [`Curvature::Missing`] (the sink then holds a partial
    /// sum).
    pub(crate) fn for_each_transition_curvature(
        &self,
        rows: impl IntoIterator<Item = usize>,
        sink: &mut CostGradient,
        row_weight: impl FnMut(usize) -> f64,
        terms: TransitionTerms,
        direction: &[f64],
    ) -> Result<Curvature> {
        let supplied = self.visit_dependent_rows(
            rows,
            sink,
            row_weight,
            terms,
            |s, a, successors, factors, sink| {
                self.model.transition_hessian_row(
                    s,
                    a,
                    successors,
                    factors,
                    &self.params,
                    direction,
                    sink,
                )
            },
        )?;
        Ok(if supplied {
            Curvature::Supplied
        } else {
            Curvature::Missing
        })
    }

    /// Adds `Σ_r row_weight(r) Σ_k f_k ∂p_k/∂θ` over the parameter-dependent rows among
    /// `rows`, the derivatives evaluated at `params` (same layout) and the factors `f_k` at
    /// the present parameters: the central differences of
    /// [`for_each_transition_curvature`](Self::for_each_transition_curvature).
    pub(crate) fn for_each_transition_gradient_at(
        &self,
        rows: impl IntoIterator<Item = usize>,
        params: &Parameters,
        sink: &mut CostGradient,
        row_weight: impl FnMut(usize) -> f64,
        terms: TransitionTerms,
    ) -> Result<()> {
        self.visit_dependent_rows(
            rows,
            sink,
            row_weight,
            terms,
            |s, a, successors, factors, sink| {
                self.model
                    .transition_gradient_row(s, a, successors, factors, params, sink);
                true
            },
        )?;
        Ok(())
    }

    /// Calls `visit(s, a, successors, factors, sink)` (sink weight 1) for every
    /// parameter-dependent row among `rows` with a non-zero factor, the factors those of
    /// [`row_factors`](Self::row_factors) with `row_weight(r)`, until `visit` returns `false`
    /// (then `false`). Turns a fault the sink noted into [`Error::BadGradient`].
    fn visit_dependent_rows(
        &self,
        rows: impl IntoIterator<Item = usize>,
        sink: &mut CostGradient,
        mut row_weight: impl FnMut(usize) -> f64,
        terms: TransitionTerms,
        mut visit: impl FnMut(usize, usize, &[usize], &[f64], &mut CostGradient) -> bool,
    ) -> Result<bool> {
        let (mut successors, mut factors) = (Vec::new(), Vec::new());
        for r in rows.into_iter().filter(|&r| self.row_dependent[r]) {
            let w = row_weight(r);
            if w == 0.0 || !self.row_factors(r, w, &terms, &mut successors, &mut factors) {
                continue;
            }
            let (s, a) = (self.row_state(r), self.row_action(r));
            sink.set_weight(1.0);
            let go_on = visit(s, a, &successors, &factors, sink);
            if let Some(reason) = sink.take_fault() {
                return Err(Error::BadGradient {
                    state: s,
                    action: a,
                    next: successors.first().copied().unwrap_or(s),
                    reason: format!(
                        "in the row's ∂p/∂θ or its derivative along a direction: {reason}"
                    ),
                });
            }
            if !go_on {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

/// Where the cost curvature of [`CompiledModel::for_each_cost_curvature`] came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Curvature {
    /// Every transition's product came from the model: exact.
    Supplied,
    /// Some came from squared-distance terms: exact on the components of manipulable blocks
    /// for every direction, everywhere for directions that move manipulable blocks only.
    SquaredDistances,
    /// A transition has neither: the sum is incomplete.
    Missing,
}
