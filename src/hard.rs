//! Classical (hard) MDP solves: the β → ∞ limit and the "hard cost" every figure reports.
//!
//! * [`SoftSolver::hard_evaluation`]: the expected cumulative cost of the deterministic
//!   arg-min policy `π(s) = argmin_a Λ(s,a)` of a soft solution,
//!   `(I - γ P_π) V_π = c_π` (no entropy terms);
//! * [`solve_hard`]: classical value iteration `V ← min_a Σ p (c + γ V)` or policy iteration.
//!
//! With γ = 1 a deterministic policy that never reaches a terminal state has an infinite
//! cost: it is reported as [`Error::HardPolicyCycles`], never as a number.

use crate::bellman;
use crate::compiled::CompiledModel;
use crate::error::{Error, Result};
use crate::evaluation::{LinearSolver, PolicyEvaluator};
use crate::solver::{linear_tolerance, SoftSolution, SoftSolver};

/// A deterministic policy and its exact expected cumulative cost.
#[derive(Debug, Clone, PartialEq)]
pub struct HardEvaluation {
    /// The action taken in each state (`None` at terminal states).
    pub policy: Vec<Option<usize>>,
    /// `V_π(s)`.
    pub values: Vec<f64>,
    /// `Σ_s ρ_s V_π(s)`: the hard cost.
    pub cost: f64,
}

/// Which classical method [`solve_hard`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HardMethod {
    /// `V ← min_a Σ p (c + γ V)`.
    ValueIteration,
    /// Howard's policy iteration with exact evaluation.
    #[default]
    PolicyIteration,
}

/// Settings of [`solve_hard`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HardSettings {
    /// Stop value iteration when `‖T(V) - V‖_∞ ≤ tolerance`.
    pub tolerance: f64,
    /// Cap on sweeps or policy-iteration steps.
    pub max_iterations: usize,
    /// Method.
    pub method: HardMethod,
    /// Linear solver for policy evaluation.
    pub linear_solver: LinearSolver,
    /// Parallel sweeps.
    pub parallel: bool,
}

impl Default for HardSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-10,
            max_iterations: 100_000,
            method: HardMethod::PolicyIteration,
            linear_solver: LinearSolver::Auto,
            parallel: true,
        }
    }
}

/// Result of [`solve_hard`].
#[derive(Debug, Clone, PartialEq)]
pub struct HardSolution {
    /// Optimal policy and its values.
    pub evaluation: HardEvaluation,
    /// Sweeps or policy-iteration steps.
    pub iterations: usize,
    /// Final Bellman residual `‖T(V) - V‖_∞`.
    pub residual: f64,
}

/// With γ = 1, checks that following `rows` (one per non-terminal state) reaches a terminal
/// state from everywhere.
fn check_proper(model: &CompiledModel, rows: &[Option<usize>]) -> Result<()> {
    if model.gamma() < 1.0 {
        return Ok(());
    }
    let n = model.num_states();
    let mut preds: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (s, row) in rows.iter().enumerate() {
        if let Some(r) = *row {
            for k in model.entries(r) {
                preds[model.successor(k)].push(s);
            }
        }
    }
    let mut reached: Vec<bool> = (0..n).map(|s| model.is_terminal(s)).collect();
    let mut stack: Vec<usize> = (0..n).filter(|&s| reached[s]).collect();
    while let Some(t) = stack.pop() {
        for &p in &preds[t] {
            if !reached[p] {
                reached[p] = true;
                stack.push(p);
            }
        }
    }
    match reached.iter().position(|&r| !r) {
        Some(state) => Err(Error::HardPolicyCycles { state }),
        None => Ok(()),
    }
}

/// A proper deterministic policy: each state takes an action with a successor one level
/// closer to a terminal state (levels by breadth-first search backwards from the terminals).
fn rows_towards_terminal(model: &CompiledModel) -> Vec<Option<usize>> {
    let n = model.num_states();
    let mut preds: Vec<Vec<usize>> = vec![Vec::new(); n];
    for r in 0..model.num_rows() {
        for k in model.entries(r) {
            preds[model.successor(k)].push(r);
        }
    }
    let mut rows = vec![None; n];
    let mut done: Vec<bool> = (0..n).map(|s| model.is_terminal(s)).collect();
    let mut frontier: Vec<usize> = (0..n).filter(|&s| done[s]).collect();
    while !frontier.is_empty() {
        let mut next = Vec::new();
        for &t in &frontier {
            for &r in &preds[t] {
                let s = model.row_state(r);
                if !done[s] {
                    done[s] = true;
                    rows[s] = Some(r);
                    next.push(s);
                }
            }
        }
        frontier = next;
    }
    rows
}

/// Exact cost of the deterministic policy given by one row per state.
fn evaluate_rows(
    model: &CompiledModel,
    evaluator: &mut PolicyEvaluator,
    rows: &[Option<usize>],
    tolerance: f64,
    warm: &mut [f64],
) -> Result<HardEvaluation> {
    check_proper(model, rows)?;
    let mut weights = vec![0.0; model.num_rows()];
    let mut rhs = vec![0.0; model.num_states()];
    for (s, row) in rows.iter().enumerate() {
        if let Some(r) = *row {
            weights[r] = 1.0;
            rhs[s] = model.row_cost(r);
        }
    }
    evaluator.assemble(model, &weights)?;
    let tol = linear_tolerance(tolerance, model.gamma(), &rhs);
    evaluator.solve(&rhs, warm, false, tol)?;
    let values = warm.to_vec();
    let cost = values.iter().zip(model.weights()).map(|(v, w)| v * w).sum();
    Ok(HardEvaluation {
        policy: rows
            .iter()
            .map(|r| r.map(|r| model.row_action(r)))
            .collect(),
        values,
        cost,
    })
}

impl SoftSolver<'_> {
    /// The arg-min policy `π(s) = argmin_a Λ(s,a)` of `sol` and its exact (hard) cost.
    pub fn hard_evaluation(&mut self, sol: &SoftSolution) -> Result<HardEvaluation> {
        let tolerance = self.settings().tolerance;
        let (model, evaluator) = self.model_and_evaluator()?;
        if sol.lambda.len() != model.num_rows() {
            return Err(Error::InvalidSetting {
                name: "solution",
                reason: "it does not belong to this solver's model".into(),
            });
        }
        let rows = bellman::argmin_rows(model, &sol.lambda);
        let mut warm = sol.values.clone();
        evaluate_rows(model, evaluator, &rows, tolerance, &mut warm)
    }
}

/// Solves the classical (hard) MDP of `model`: `V*(s) = min_a Σ p (c + γ V*)`.
pub fn solve_hard(model: &CompiledModel, settings: &HardSettings) -> Result<HardSolution> {
    let mut evaluator = match settings.method {
        HardMethod::PolicyIteration => Some(PolicyEvaluator::new(model, settings.linear_solver)?),
        HardMethod::ValueIteration => None,
    };
    solve_hard_with(model, evaluator.as_mut(), settings)
}

/// [`solve_hard`] reusing a policy evaluator of the same model (required for policy iteration).
pub(crate) fn solve_hard_with(
    model: &CompiledModel,
    evaluator: Option<&mut PolicyEvaluator>,
    settings: &HardSettings,
) -> Result<HardSolution> {
    let n = model.num_states();
    let mut v = vec![0.0; n];
    let mut tv = vec![0.0; n];
    let mut q = vec![0.0; model.num_rows()];
    match settings.method {
        HardMethod::ValueIteration => {
            for it in 1..=settings.max_iterations {
                let residual = bellman::hard_backup(model, &v, &mut tv, &mut q, settings.parallel);
                std::mem::swap(&mut v, &mut tv);
                if let Some(s) = v.iter().position(|x| !x.is_finite()) {
                    return Err(Error::LinearSolve {
                        reason: format!("hard value iteration overflowed at state {s}"),
                    });
                }
                if residual <= settings.tolerance {
                    let rows = bellman::argmin_rows(model, &q);
                    let cost = v.iter().zip(model.weights()).map(|(x, w)| x * w).sum();
                    return Ok(HardSolution {
                        evaluation: HardEvaluation {
                            policy: rows
                                .iter()
                                .map(|r| r.map(|r| model.row_action(r)))
                                .collect(),
                            values: v,
                            cost,
                        },
                        iterations: it,
                        residual,
                    });
                }
                if it == settings.max_iterations {
                    return Err(Error::NotConverged {
                        method: "hard value iteration",
                        iterations: it,
                        residual,
                        tolerance: settings.tolerance,
                    });
                }
            }
            unreachable!("the loop returns at its last iteration")
        }
        HardMethod::PolicyIteration => {
            let Some(evaluator) = evaluator else {
                return Err(Error::InvalidSetting {
                    name: "method",
                    reason: "hard policy iteration needs a policy evaluator".into(),
                });
            };
            // discounted: start from the greedy policy of V = 0; γ = 1: from a policy that
            // heads for a terminal state (Howard's iteration keeps a proper policy proper)
            let mut rows = if model.gamma() < 1.0 {
                bellman::hard_backup(model, &v, &mut tv, &mut q, settings.parallel);
                bellman::argmin_rows(model, &q)
            } else {
                rows_towards_terminal(model)
            };
            for it in 1..=settings.max_iterations {
                let evaluation =
                    evaluate_rows(model, evaluator, &rows, settings.tolerance, &mut v)?;
                let residual = bellman::hard_backup(model, &v, &mut tv, &mut q, settings.parallel);
                // keep the current action unless another is strictly better (no cycling on ties)
                let mut changed = false;
                for (s, row) in rows.iter_mut().enumerate() {
                    if let Some(cur) = *row {
                        let best = model.rows(s).fold(cur, |b, r| {
                            if q[r] < q[b] - 1e-12 * (1.0 + q[b].abs()) {
                                r
                            } else {
                                b
                            }
                        });
                        if best != cur {
                            *row = Some(best);
                            changed = true;
                        }
                    }
                }
                if !changed {
                    return Ok(HardSolution {
                        evaluation,
                        iterations: it,
                        residual,
                    });
                }
            }
            Err(Error::NotConverged {
                method: "hard policy iteration",
                iterations: settings.max_iterations,
                residual: f64::NAN.max(0.0),
                tolerance: settings.tolerance,
            })
        }
    }
}
