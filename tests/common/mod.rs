//! A table-driven `ParaSdm` for hand-made test models.
#![allow(dead_code)]

use parasdm::{CostGradient, ParaSdm, Parameters};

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
