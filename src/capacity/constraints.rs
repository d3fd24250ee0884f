//! Linear constraints on the policy and their compiled (normalised, sparse) form.

use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;

/// One term `w · μ(a|s)` of a [`Constraint::Linear`] row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearTerm {
    /// The state `s` (non-terminal).
    pub state: usize,
    /// The action `a` (admissible in `s`).
    pub action: usize,
    /// The coefficient `w(s, a)` (finite).
    pub weight: f64,
}

/// A linear inequality on the policy μ (docs/math.md §7).
///
/// ```
/// use parasdm::capacity::{Constraint, LinearTerm};
/// // at most one unit of expected inflow into state 2
/// let cap = Constraint::Capacity { state: 2, capacity: 1.0 };
/// // μ(0|0) + μ(0|1) ≤ 1.5
/// let row = Constraint::Linear {
///     terms: vec![
///         LinearTerm { state: 0, action: 0, weight: 1.0 },
///         LinearTerm { state: 1, action: 0, weight: 1.0 },
///     ],
///     bound: 1.5,
/// };
/// assert_ne!(cap, row);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub enum Constraint {
    /// A capacity on state `r`: the expected one-step inflow
    /// `Σ_{s,a} p(r|s,a) μ(a|s) ≤ c_r`.
    Capacity {
        /// The constrained state `r`.
        state: usize,
        /// Its capacity `c_r` (finite).
        capacity: f64,
    },
    /// A general row `Σ_{(s,a)} w(s,a) μ(a|s) ≤ b` (repeated pairs are added up).
    Linear {
        /// The terms `w(s,a) μ(a|s)`.
        terms: Vec<LinearTerm>,
        /// The bound `b` (finite).
        bound: f64,
    },
}

impl Constraint {
    /// A human-readable name, used in error messages.
    pub fn name(&self, index: usize) -> String {
        match self {
            Constraint::Capacity { state, capacity } => {
                format!("#{index}: capacity of state {state} (c = {capacity})")
            }
            Constraint::Linear { terms, bound } => {
                format!(
                    "#{index}: linear row of {} terms (b = {bound})",
                    terms.len()
                )
            }
        }
    }
}

/// The constraints compiled against a model: rows `g̃_j μ ≤ h̃_j` normalised to unit largest
/// coefficient, restricted to the *coupled* states (at least two admissible actions and a
/// row touching some constraint); single-action states contribute a fixed load.
#[derive(Debug, Clone)]
pub(crate) struct ConstraintMatrix {
    /// Names of the constraints (for errors).
    pub names: Vec<String>,
    /// Whether constraint `j` is a capacity.
    pub is_capacity: Vec<bool>,
    /// The bounds `b_j` as given.
    pub bounds: Vec<f64>,
    /// Row normalisation `σ_j` (the largest `|g_j|`, or 1): `g̃_j = g_j / σ_j`.
    pub scale: Vec<f64>,
    /// `h̃_j = (b_j - fixed load_j) / σ_j`.
    pub rhs: Vec<f64>,
    /// Coupled states.
    pub states: Vec<usize>,
    /// Local rows of coupled state `i` are `state_ptr[i]..state_ptr[i+1]`.
    pub state_ptr: Vec<usize>,
    /// Global row (of the [`CompiledModel`]) of each local row.
    pub rows: Vec<usize>,
    /// Entries `(j, g̃_j(row))` of local row `l` are `row_ptr[l]..row_ptr[l+1]`.
    pub row_ptr: Vec<usize>,
    /// Constraint index of each entry.
    pub entry_constraint: Vec<usize>,
    /// Normalised coefficient of each entry.
    pub entry_value: Vec<f64>,
}

impl ConstraintMatrix {
    /// Validates `constraints` against `model` and compiles them.
    pub fn new(model: &CompiledModel, constraints: &[Constraint]) -> Result<Self> {
        let (n, rows) = (model.num_states(), model.num_rows());
        let nc = constraints.len();
        // coefficients per global row: (j, g)
        let mut per_row: Vec<Vec<(usize, f64)>> = vec![Vec::new(); rows];
        let mut capacity_of: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut bounds = Vec::with_capacity(nc);
        for (j, c) in constraints.iter().enumerate() {
            let invalid = |reason: String| Error::InvalidConstraint { index: j, reason };
            match c {
                Constraint::Capacity { state, capacity } => {
                    if *state >= n {
                        return Err(invalid(format!(
                            "state {state} is out of range (the model has {n})"
                        )));
                    }
                    if !capacity.is_finite() {
                        return Err(invalid(format!("capacity {capacity} is not finite")));
                    }
                    capacity_of[*state].push(j);
                    bounds.push(*capacity);
                }
                Constraint::Linear { terms, bound } => {
                    if !bound.is_finite() {
                        return Err(invalid(format!("bound {bound} is not finite")));
                    }
                    for t in terms {
                        if t.state >= n {
                            return Err(invalid(format!(
                                "state {} is out of range (the model has {n})",
                                t.state
                            )));
                        }
                        if !t.weight.is_finite() {
                            return Err(invalid(format!(
                                "weight {} of (state {}, action {}) is not finite",
                                t.weight, t.state, t.action
                            )));
                        }
                        let r = model.row_of(t.state, t.action).ok_or_else(|| {
                            invalid(format!(
                                "action {} is not admissible in state {}",
                                t.action, t.state
                            ))
                        })?;
                        add_coefficient(&mut per_row[r], j, t.weight);
                    }
                    bounds.push(*bound);
                }
            }
        }
        if capacity_of.iter().any(|c| !c.is_empty()) {
            for (r, coefficients) in per_row.iter_mut().enumerate() {
                for k in model.entries(r) {
                    for &j in &capacity_of[model.successor(k)] {
                        add_coefficient(coefficients, j, model.probability(k));
                    }
                }
            }
        }
        per_row
            .iter_mut()
            .for_each(|c| c.retain(|&(_, g)| g != 0.0));
        let mut scale = vec![0.0f64; nc];
        for &(j, g) in per_row.iter().flatten() {
            scale[j] = scale[j].max(g.abs());
        }
        scale
            .iter_mut()
            .filter(|s| **s == 0.0)
            .for_each(|s| *s = 1.0);
        let mut rhs: Vec<f64> = bounds.iter().zip(&scale).map(|(b, s)| b / s).collect();
        let mut m = Self {
            names: constraints
                .iter()
                .enumerate()
                .map(|(j, c)| c.name(j))
                .collect(),
            is_capacity: constraints
                .iter()
                .map(|c| matches!(c, Constraint::Capacity { .. }))
                .collect(),
            scale,
            bounds,
            rhs: Vec::new(),
            states: Vec::new(),
            state_ptr: vec![0],
            rows: Vec::new(),
            row_ptr: vec![0],
            entry_constraint: Vec::new(),
            entry_value: Vec::new(),
        };
        for s in 0..n {
            let rs = model.rows(s);
            if !rs.clone().any(|r| !per_row[r].is_empty()) {
                continue;
            }
            if rs.len() == 1 {
                // μ = 1: a fixed load
                for &(j, g) in &per_row[rs.start] {
                    rhs[j] -= g / m.scale[j];
                }
                continue;
            }
            m.states.push(s);
            for r in rs {
                m.rows.push(r);
                for &(j, g) in &per_row[r] {
                    m.entry_constraint.push(j);
                    m.entry_value.push(g / m.scale[j]);
                }
                m.row_ptr.push(m.entry_constraint.len());
            }
            m.state_ptr.push(m.rows.len());
        }
        m.rhs = rhs;
        Ok(m)
    }

    /// Number of constraints `J`.
    pub fn num_constraints(&self) -> usize {
        self.rhs.len()
    }

    /// Number of coupled states.
    pub fn num_states(&self) -> usize {
        self.states.len()
    }

    /// Number of local (coupled) rows.
    pub fn num_rows(&self) -> usize {
        self.rows.len()
    }

    /// Entries `(j, g̃)` of local row `l`.
    #[inline]
    pub fn row_entries(&self, l: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let range = self.row_ptr[l]..self.row_ptr[l + 1];
        self.entry_constraint[range.clone()]
            .iter()
            .copied()
            .zip(self.entry_value[range].iter().copied())
    }

    /// Names of the constraints in `which`, joined.
    pub fn describe(&self, which: impl IntoIterator<Item = usize>) -> String {
        which
            .into_iter()
            .map(|j| self.names[j].as_str())
            .collect::<Vec<_>>()
            .join("; ")
    }

    /// Cheap necessary conditions for feasibility, checked before any solve: every row's
    /// least achievable load `Σ_s min_a g̃_j(s,a)` must not exceed `h̃_j`, and the least total
    /// inflow into the capacity states must not exceed the total capacity.
    pub fn check_loads(&self) -> Result<()> {
        let nc = self.num_constraints();
        let mut least = vec![0.0; nc];
        let mut least_total = 0.0;
        let mut touched = Vec::new();
        for i in 0..self.num_states() {
            let rows = self.state_ptr[i]..self.state_ptr[i + 1];
            // per constraint: min over rows (rows not touching j count as 0)
            touched.clear();
            for l in rows.clone() {
                for (j, _) in self.row_entries(l) {
                    if !touched.contains(&j) {
                        touched.push(j);
                    }
                }
            }
            for &j in &touched {
                let min = rows
                    .clone()
                    .map(|l| {
                        self.row_entries(l)
                            .filter(|&(k, _)| k == j)
                            .map(|(_, g)| g)
                            .sum::<f64>()
                    })
                    .fold(f64::INFINITY, f64::min);
                least[j] += min;
            }
            // total inflow into capacity states (unnormalised)
            let mut min_total = f64::INFINITY;
            for l in rows {
                let total: f64 = self
                    .row_entries(l)
                    .filter(|&(j, _)| self.is_capacity[j])
                    .map(|(j, g)| g * self.scale[j])
                    .sum();
                min_total = min_total.min(total);
            }
            least_total += min_total;
        }
        let mut worst: Option<(usize, f64)> = None;
        for (j, (l, h)) in least.iter().zip(&self.rhs).enumerate() {
            let excess = l - h;
            if excess > LOAD_TOLERANCE * (1.0 + h.abs()) && worst.is_none_or(|(_, e)| excess > e) {
                worst = Some((j, excess));
            }
        }
        if let Some((j, excess)) = worst {
            return Err(Error::InfeasibleConstraints {
                constraints: self.describe([j]),
                excess,
            });
        }
        let caps: Vec<usize> = (0..nc).filter(|&j| self.is_capacity[j]).collect();
        if caps.len() > 1 {
            // the fixed loads are already subtracted from h̃
            let total_capacity: f64 = caps.iter().map(|&j| self.rhs[j] * self.scale[j]).sum();
            let excess = least_total - total_capacity;
            if excess > LOAD_TOLERANCE * (1.0 + total_capacity.abs()) {
                return Err(Error::InfeasibleConstraints {
                    constraints: format!(
                        "total capacity below the inflow that must pass: {}",
                        self.describe(caps)
                    ),
                    excess,
                });
            }
        }
        Ok(())
    }
}

/// Relative slack allowed in [`ConstraintMatrix::check_loads`] (rounding of the sums).
const LOAD_TOLERANCE: f64 = 1e-12;

fn add_coefficient(coefficients: &mut Vec<(usize, f64)>, j: usize, g: f64) {
    match coefficients.iter_mut().find(|(k, _)| *k == j) {
        Some((_, x)) => *x += g,
        None => coefficients.push((j, g)),
    }
}
