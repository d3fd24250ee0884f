//! Helpers shared by the integration tests: a table-driven `ParaSdm` for hand-made test
//! models, small model files, and ([`cli`]) a runner for the built binary.
#![allow(dead_code)]

pub mod cli;
pub mod curvature;
pub mod strategies;

use parasdm::capacity::Constraint;
use parasdm::{
    CompiledModel, CostGradient, FixedPointSolver, ParaSdm, Parameters, SoftSettings, SoftSolver,
};

/// One admissible `(state, action)` with its successors and a cost per successor.
#[derive(Clone, Debug)]
pub struct Row {
    pub state: usize,
    pub action: usize,
    pub next: Vec<(usize, f64)>,
    pub cost: f64,
}

/// States `0..n`, actions `0..m`, explicit rows; costs are constants unless `cost_fn` is set.
#[derive(Clone, Debug)]
pub struct Table {
    pub n: usize,
    pub m: usize,
    pub gamma: f64,
    pub terminal: Vec<usize>,
    pub rows: Vec<Row>,
    /// Overrides every cost (for non-finite cost tests).
    pub cost_override: Option<f64>,
    /// Gradient block reported for every transition (for bad-gradient tests).
    pub gradient_override: Option<Vec<f64>>,
}

impl Table {
    pub fn new(n: usize, m: usize, gamma: f64, terminal: &[usize]) -> Self {
        Self {
            n,
            m,
            gamma,
            terminal: terminal.to_vec(),
            rows: Vec::new(),
            cost_override: None,
            gradient_override: None,
        }
    }

    pub fn row(mut self, state: usize, action: usize, next: &[(usize, f64)], cost: f64) -> Self {
        self.rows.push(Row {
            state,
            action,
            next: next.to_vec(),
            cost,
        });
        self
    }

    fn find(&self, s: usize, a: usize) -> Option<&Row> {
        self.rows.iter().find(|r| r.state == s && r.action == a)
    }
}

impl ParaSdm for Table {
    fn num_states(&self) -> usize {
        self.n
    }
    fn num_actions(&self) -> usize {
        self.m
    }
    fn discount(&self) -> f64 {
        self.gamma
    }
    fn is_terminal(&self, s: usize) -> bool {
        self.terminal.contains(&s)
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        out.extend(self.rows.iter().filter(|r| r.state == s).map(|r| r.action));
    }
    fn transitions(&self, s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        if let Some(r) = self.find(s, a) {
            out.extend_from_slice(&r.next);
        }
    }
    fn parameters(&self) -> Parameters {
        match &self.gradient_override {
            Some(g) => Parameters::new(self.n, g.len().max(1), self.m, 0),
            None => Parameters::none(self.n, self.m),
        }
    }
    fn cost(&self, s: usize, a: usize, _next: usize, _p: &Parameters) -> f64 {
        self.cost_override
            .unwrap_or_else(|| self.find(s, a).map_or(0.0, |r| r.cost))
    }
    fn cost_gradient(
        &self,
        s: usize,
        _a: usize,
        _n: usize,
        _p: &Parameters,
        grad: &mut CostGradient,
    ) {
        if let Some(g) = &self.gradient_override {
            grad.add_zeta(s, g);
        }
    }
}

/// The expected one-step inflow `Σ_{s,a} p(state|s,a) μ(a|s)` into `state` under the row
/// policy `policy` of `compiled` (a capacity's load, recomputed independently of the engine).
pub fn inflow(compiled: &parasdm::CompiledModel, policy: &[f64], state: usize) -> f64 {
    (0..compiled.num_rows())
        .flat_map(|r| compiled.entries(r).map(move |k| (r, k)))
        .filter(|&(_, k)| compiled.successor(k) == state)
        .map(|(r, k)| compiled.probability(k) * policy[r])
        .sum()
}

/// A `parasdm/1` tabular file, without constraints: two users (`u1`, `u2`) reach the base
/// through a relay (cost 1, then 0.5) or directly (cost 3), β = 20.
pub fn two_users_json() -> serde_json::Value {
    serde_json::json!({
        "format": "parasdm/1", "kind": "tabular", "name": "two-users", "discount": 1.0,
        "states": [{"name": "u1"}, {"name": "u2"}, {"name": "relay"}, {"name": "base", "terminal": true}],
        "actions": [{"name": "via-relay"}, {"name": "direct"}],
        "transitions": [
            {"from": "u1", "action": "via-relay", "to": [{"state": "relay", "prob": 1.0}], "cost": [{"constant": 1.0}]},
            {"from": "u1", "action": "direct", "to": [{"state": "base", "prob": 1.0}], "cost": [{"constant": 3.0}]},
            {"from": "u2", "action": "via-relay", "to": [{"state": "relay", "prob": 1.0}], "cost": [{"constant": 1.0}]},
            {"from": "u2", "action": "direct", "to": [{"state": "base", "prob": 1.0}], "cost": [{"constant": 3.0}]},
            {"from": "relay", "action": "direct", "to": [{"state": "base", "prob": 1.0}], "cost": [{"constant": 0.5}]}
        ],
        "solver": {"beta": 20.0}
    })
}

/// Capacities `fraction ×` the unconstrained one-step inflow at β on the `count` busiest
/// non-terminal states of `model` (so each of them binds); `None` if the model does not solve.
pub fn busiest_capacities(
    model: &dyn ParaSdm,
    beta: f64,
    fraction: f64,
    count: usize,
) -> Option<Vec<Constraint>> {
    let compiled = CompiledModel::new(model).ok()?;
    let soft = SoftSolver::new(model, beta, SoftSettings::default().tolerance(1e-10))
        .ok()?
        .solve()
        .ok()?
        .clone();
    let n = compiled.num_states();
    let mut inflow = vec![0.0; n];
    for r in 0..compiled.num_rows() {
        for k in compiled.entries(r) {
            inflow[compiled.successor(k)] += soft.fixed_point.policy[r] * compiled.probability(k);
        }
    }
    let mut order: Vec<usize> = (0..n).filter(|&s| !compiled.is_terminal(s)).collect();
    order.sort_by(|a, b| inflow[*b].total_cmp(&inflow[*a]));
    Some(
        order
            .into_iter()
            .take(count)
            .map(|state| Constraint::Capacity {
                state,
                capacity: fraction * inflow[state],
            })
            .collect(),
    )
}

/// `model` with its initial parameters replaced by `at`: the model "built fresh" at `at`.
pub struct At<'a, M: ParaSdm>(pub &'a M, pub Parameters);

impl<M: ParaSdm> ParaSdm for At<'_, M> {
    parasdm::forward_para_sdm!(0, except parameters);

    fn parameters(&self) -> Parameters {
        self.1.clone()
    }
}

/// `(𝒱(θ + h e_i) - 𝒱(θ - h e_i)) / 2h` by `solver` around `base` (left at `θ - h e_i`).
pub fn central_difference<'m>(
    solver: &mut impl FixedPointSolver<'m>,
    base: &Parameters,
    i: usize,
    h: f64,
) -> f64 {
    let mut at = |x: f64| {
        let mut p = base.clone();
        p.as_mut_slice()[i] += x;
        solver.set_parameters(&p).unwrap();
        solver.solve().unwrap().as_ref().free_energy
    };
    (at(h) - at(-h)) / (2.0 * h)
}
