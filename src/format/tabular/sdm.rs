//! [`TabularSdm`]: a validated tabular file compiled to indices, the engine model of the
//! `tabular` kind.

use super::super::summary::ModelSummary;
use super::probability::{
    add_probability_curvature, add_probability_gradient, row_probabilities, Prob,
};
use super::Endpoint;
use crate::capacity::Constraint;
use crate::dynamics::motion::Dynamics;
use crate::model::factor_of;
use crate::model::geometry::squared_distance;
use crate::{CostGradient, Owner, ParaSdm, Parameters, Role};

/// A cost term with its endpoints checked against the block lengths.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Term {
    /// A constant `c`.
    Constant(f64),
    /// `w ‖x − y‖²`.
    Squared { x: Endpoint, y: Endpoint, w: f64 },
    /// `w √(‖x − y‖² + ε²)`, with `eps2 = ε²`.
    Distance {
        x: Endpoint,
        y: Endpoint,
        w: f64,
        eps2: f64,
    },
}

/// One admissible `(from, action)` row: successors by index and the cost terms.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Row {
    /// Index of the row in the file's `transitions` list.
    pub(super) file_index: usize,
    /// `(successor, probability)` pairs (the probability of an expression is that at the
    /// initial parameters, filled in by validation).
    pub(super) to: Vec<(usize, f64)>,
    /// Each successor's probability, as resolved (constants for a plain row).
    pub(super) probs: Vec<Prob>,
    /// Whether some probability of the row moves with θ.
    pub(super) dependent: bool,
    /// The cost `c(from, action, to)` is their sum.
    pub(super) terms: Vec<Term>,
}

/// The admissible rows of a tabular model, by state.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RowTable {
    /// `(action, row)` pairs of each state, in file order.
    pub(super) by_state: Vec<Vec<(usize, usize)>>,
    /// The rows, in file order.
    pub(super) rows: Vec<Row>,
}

impl RowTable {
    /// A table of `num_states` states without rows.
    pub(super) fn new(num_states: usize) -> Self {
        Self {
            by_state: vec![Vec::new(); num_states],
            rows: Vec::new(),
        }
    }

    /// Appends the row of `(s, a)`, which must not have one yet.
    pub(super) fn push(&mut self, s: usize, a: usize, row: Row) {
        self.by_state[s].push((a, self.rows.len()));
        self.rows.push(row);
    }

    /// The row of `(s, a)`, if `a` is admissible in `s`.
    pub(super) fn get(&self, s: usize, a: usize) -> Option<&Row> {
        self.by_state
            .get(s)?
            .iter()
            .find(|(action, _)| *action == a)
            .map(|&(_, r)| &self.rows[r])
    }

    /// The actions admissible in `s`, in file order.
    pub(super) fn actions(&self, s: usize) -> impl Iterator<Item = usize> + '_ {
        self.by_state.get(s).into_iter().flatten().map(|&(a, _)| a)
    }
}

/// A validated tabular model, ready for the engine: it implements [`ParaSdm`].
///
/// Built by [`TabularModel::compile`](super::TabularModel::compile); state and action indices
/// follow the order of the file's `states` and `actions` lists.
#[derive(Debug, Clone, PartialEq)]
pub struct TabularSdm {
    pub(super) name: Option<String>,
    pub(super) state_names: Vec<String>,
    pub(super) action_names: Vec<String>,
    pub(super) gamma: f64,
    pub(super) terminal: Vec<bool>,
    /// `ρ_s` of every state.
    pub(super) weights: Vec<f64>,
    pub(super) table: RowTable,
    pub(super) params: Parameters,
    pub(super) state_dynamics: Vec<Option<Dynamics>>,
    pub(super) action_dynamics: Vec<Option<Dynamics>>,
    pub(super) environment_names: Vec<String>,
    pub(super) environment_dynamics: Vec<Option<Dynamics>>,
    /// The file's constraints and their JSON paths.
    pub(super) constraints: Vec<Constraint>,
    pub(super) constraint_paths: Vec<String>,
}

impl TabularSdm {
    /// The model's `name`, if the file gave one.
    pub fn name(&self) -> Option<&str> {
        self.name.as_deref()
    }

    /// State names, by index.
    pub fn state_names(&self) -> &[String] {
        &self.state_names
    }

    /// Action names, by index.
    pub fn action_names(&self) -> &[String] {
        &self.action_names
    }

    /// The file's policy constraints (capacities first, then linear rows); empty without a
    /// `constraints` section.
    pub fn constraints(&self) -> &[Constraint] {
        &self.constraints
    }

    /// The JSON path of each constraint (e.g. `constraints.capacities[0]`).
    pub fn constraint_paths(&self) -> &[String] {
        &self.constraint_paths
    }

    /// Environment block names, by index.
    pub fn environment_names(&self) -> &[String] {
        &self.environment_names
    }

    /// The environment blocks some `link` expression reads as its rain cell
    /// `[centre…, radius, attenuation]`, each once, in block order.
    pub fn rain_cells(&self) -> Vec<usize> {
        let mut cells: Vec<usize> = self
            .table
            .rows
            .iter()
            .flat_map(|row| &row.probs)
            .filter_map(|p| match p {
                Prob::Link(link) => link.rain(),
                _ => None,
            })
            .collect();
        cells.sort_unstable();
        cells.dedup();
        cells
    }

    /// Index of the state called `name`.
    pub fn state_index(&self, name: &str) -> Option<usize> {
        self.state_names.iter().position(|n| n == name)
    }

    /// Index of the action called `name`.
    pub fn action_index(&self, name: &str) -> Option<usize> {
        self.action_names.iter().position(|n| n == name)
    }

    /// Name of a parameter block's owner.
    pub fn owner_name(&self, owner: Owner) -> &str {
        match owner {
            Owner::State(s) => &self.state_names[s],
            Owner::Action(a) => &self.action_names[a],
            Owner::Environment(e) => &self.environment_names[e],
        }
    }

    /// Counts of states, actions, transitions and parameters.
    pub fn summary(&self) -> ModelSummary {
        ModelSummary::of(self)
    }

    pub(super) fn endpoint<'p>(
        &self,
        e: Endpoint,
        s: usize,
        a: usize,
        next: usize,
        p: &'p Parameters,
    ) -> &'p [f64] {
        match e {
            Endpoint::From => p.zeta(s),
            Endpoint::Action => p.eta(a),
            Endpoint::To => p.zeta(next),
        }
    }

    pub(super) fn owner(e: Endpoint, s: usize, a: usize, next: usize) -> Owner {
        match e {
            Endpoint::From => Owner::State(s),
            Endpoint::Action => Owner::Action(a),
            Endpoint::To => Owner::State(next),
        }
    }
}

impl ParaSdm for TabularSdm {
    fn num_states(&self) -> usize {
        self.state_names.len()
    }

    fn num_actions(&self) -> usize {
        self.action_names.len()
    }

    fn discount(&self) -> f64 {
        self.gamma
    }

    fn is_terminal(&self, s: usize) -> bool {
        self.terminal.get(s).copied().unwrap_or(false)
    }

    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        out.extend(self.table.actions(s));
    }

    fn transitions(&self, s: usize, a: usize, params: &Parameters, out: &mut Vec<(usize, f64)>) {
        match self.table.get(s, a) {
            Some(row) if row.dependent => row_probabilities(self, (s, a), row, params, out),
            Some(row) => out.extend_from_slice(&row.to),
            None => {}
        }
    }

    fn transitions_depend_on_parameters(&self, s: usize, a: usize) -> bool {
        self.table.get(s, a).is_some_and(|row| row.dependent)
    }

    fn transition_gradient(
        &self,
        s: usize,
        a: usize,
        next: usize,
        params: &Parameters,
        grad: &mut CostGradient,
    ) {
        if let Some(row) = self.table.get(s, a).filter(|row| row.dependent) {
            add_probability_gradient(self, (s, a), row, next, params, grad);
        }
    }

    /// Exact for every expression (docs/math.md §9): constants have none, a link's is that
    /// of `e^{−‖x−y‖²/R²} (1 − α σ(z))`, a softmax group's is taken as a whole, and the
    /// rest's is minus the others'.
    fn transition_hessian_row(
        &self,
        s: usize,
        a: usize,
        successors: &[usize],
        factors: &[f64],
        params: &Parameters,
        direction: &[f64],
        grad: &mut CostGradient,
    ) -> bool {
        if let Some(row) = self.table.get(s, a).filter(|row| row.dependent) {
            let factor_of = |next: usize| factor_of(successors, factors, next);
            add_probability_curvature(self, (s, a), row, factor_of, params, direction, grad);
        }
        true
    }

    fn parameters(&self) -> Parameters {
        self.params.clone()
    }

    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        let Some(row) = self.table.get(s, a) else {
            return 0.0;
        };
        row.terms
            .iter()
            .map(|term| match *term {
                Term::Constant(c) => c,
                Term::Squared { x, y, w } => {
                    w * squared_distance(
                        self.endpoint(x, s, a, next, p),
                        self.endpoint(y, s, a, next, p),
                    )
                }
                Term::Distance { x, y, w, eps2 } => {
                    let d2 = squared_distance(
                        self.endpoint(x, s, a, next, p),
                        self.endpoint(y, s, a, next, p),
                    );
                    w * (d2 + eps2).sqrt()
                }
            })
            .sum()
    }

    fn cost_gradient(
        &self,
        s: usize,
        a: usize,
        next: usize,
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        let Some(row) = self.table.get(s, a) else {
            return;
        };
        for term in &row.terms {
            // ∂(w d²)/∂x = 2w (x − y), ∂(w √(d² + ε²))/∂x = w (x − y) / √(d² + ε²)
            let (x, y, weight) = match *term {
                Term::Constant(_) => continue,
                Term::Squared { x, y, w } => (x, y, w),
                Term::Distance { x, y, w, eps2 } => {
                    let d2 = squared_distance(
                        self.endpoint(x, s, a, next, p),
                        self.endpoint(y, s, a, next, p),
                    );
                    (x, y, 0.5 * (w / (d2 + eps2).sqrt()))
                }
            };
            let (xv, yv) = (
                self.endpoint(x, s, a, next, p),
                self.endpoint(y, s, a, next, p),
            );
            let (xo, yo) = (Self::owner(x, s, a, next), Self::owner(y, s, a, next));
            grad.add_squared_distance(xo, xv, yo, yv, weight);
        }
    }

    /// Exact for every term: a squared distance `w ‖x − y‖²` has curvature `2w (d_x − d_y)`
    /// on x (its negative on y); a smoothed distance `w r`, `r = √(‖u‖² + ε²)`, `u = x − y`,
    /// has `w (δ/r − u (u·δ)/r³)` on x, `δ = d_x − d_y`, and its negative on y.
    fn cost_hessian_vector(
        &self,
        s: usize,
        a: usize,
        next: usize,
        p: &Parameters,
        direction: &[f64],
        out: &mut CostGradient,
    ) -> bool {
        let Some(row) = self.table.get(s, a) else {
            return true;
        };
        let owner = |e| Self::owner(e, s, a, next);
        let block = |e| p.block_range(owner(e)).map_or(&[][..], |r| &direction[r]);
        let mut g = Vec::new();
        for term in &row.terms {
            match *term {
                Term::Constant(_) => {}
                Term::Squared { x, y, w } => {
                    out.add_squared_distance_curvature(owner(x), owner(y), w, direction)
                }
                Term::Distance { x, y, w, eps2 } => {
                    let (xv, yv) = (
                        self.endpoint(x, s, a, next, p),
                        self.endpoint(y, s, a, next, p),
                    );
                    let r = (squared_distance(xv, yv) + eps2).sqrt();
                    let u = xv.iter().zip(yv).map(|(xi, yi)| xi - yi);
                    let delta = block(x).iter().zip(block(y)).map(|(a, b)| a - b);
                    let u_delta: f64 = u.clone().zip(delta.clone()).map(|(a, b)| a * b).sum();
                    g.clear();
                    g.extend(
                        u.zip(delta)
                            .map(|(ui, di)| w * (di / r - ui * u_delta / (r * r * r))),
                    );
                    out.add_block(owner(x), &g);
                    g.iter_mut().for_each(|v| *v = -*v);
                    out.add_block(owner(y), &g);
                }
            }
        }
        true
    }

    fn prescribed_velocity(&self, params: &Parameters, t: f64, velocity: &mut [f64]) {
        let blocks: Vec<_> = params.blocks().collect();
        for (owner, role, range) in blocks {
            if role != Role::Prescribed || range.end > velocity.len() {
                continue;
            }
            let dynamics = match owner {
                Owner::State(s) => self.state_dynamics.get(s),
                Owner::Action(a) => self.action_dynamics.get(a),
                Owner::Environment(e) => self.environment_dynamics.get(e),
            };
            if let Some(Some(d)) = dynamics {
                let x = &params.as_slice()[range.clone()];
                d.velocity(x, t, &mut velocity[range]);
            }
        }
    }

    fn state_weight(&self, s: usize) -> f64 {
        self.weights.get(s).copied().unwrap_or(1.0)
    }
}
