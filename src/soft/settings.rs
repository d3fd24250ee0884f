//! The settings of the soft solver: its fixed-point method and tolerances.

use crate::engine::evaluation::LinearSolver;
use crate::error::{Error, Result};

/// Which fixed-point method [`SoftSolver`](super::SoftSolver) runs; `"method"` in a model
/// file's `solver` section, `--method` of `parasdm solve`.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
    clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
#[schemars(description = "The soft Bellman solver to use.")]
pub enum Method {
    /// Let the engine choose (policy iteration with a fallback).
    #[default]
    Auto,
    /// Soft value iteration.
    ///
    /// `V ← T(V)` until the residual is small.
    #[schemars(description = "Soft value iteration.")]
    ValueIteration,
    /// Soft policy iteration (Newton).
    ///
    /// Gibbs improvement plus exact evaluation. With γ < 1, should two steps
    /// in a row fail to lower the residual (very large β, where Newton's fast region shrinks
    /// like γ/β), it finishes by value iteration from the best iterate (counted in
    /// [`SoftSolution::sweeps`](super::SoftSolution::sweeps)). If an evaluation is ill posed
    /// (a failed linear solve, or with γ = 1 a policy that numerically never terminates) the
    /// solve continues by value iteration from the same start and reports
    /// [`Method::ValueIteration`] in [`SoftSolution::method`](super::SoftSolution::method).
    #[schemars(description = "Soft policy iteration (Newton).")]
    PolicyIteration,
}

impl Method {
    pub(super) fn name(self) -> &'static str {
        match self {
            Method::Auto => "auto",
            Method::ValueIteration => "value iteration",
            Method::PolicyIteration => "policy iteration",
        }
    }
}

/// Settings of a [`SoftSolver`](super::SoftSolver), with sane defaults.
///
/// ```
/// let settings = parasdm::SoftSettings { beta: 50.0, ..Default::default() };
/// assert_eq!(settings.tolerance, 1e-10);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftSettings {
    /// Inverse temperature β > 0 (β → ∞ recovers the hard MDP).
    pub beta: f64,
    /// Stop when `‖T(V) - V‖_∞ ≤ tolerance · max(1, ‖T(V)‖_∞)` (absolute for values of
    /// order one, relative for large ones, whose rounding floor scales with them).
    pub tolerance: f64,
    /// Cap on value-iteration sweeps or policy-iteration steps.
    pub max_iterations: usize,
    /// Fixed-point method.
    pub method: Method,
    /// How policy-evaluation systems are solved.
    pub linear_solver: LinearSolver,
    /// Sweep states on all rayon threads (large models only).
    pub parallel: bool,
}

impl Default for SoftSettings {
    fn default() -> Self {
        Self {
            beta: 1.0,
            tolerance: 1e-10,
            max_iterations: 100_000,
            method: Method::Auto,
            linear_solver: LinearSolver::Auto,
            parallel: true,
        }
    }
}

impl SoftSettings {
    pub(crate) fn check(&self) -> Result<()> {
        if !(self.beta > 0.0 && self.beta.is_finite()) {
            return Err(Error::InvalidBeta { beta: self.beta });
        }
        if !(self.tolerance > 0.0 && self.tolerance.is_finite()) {
            return Err(Error::InvalidSetting {
                name: "tolerance",
                reason: format!("{} must be positive and finite", self.tolerance),
            });
        }
        if self.max_iterations == 0 {
            return Err(Error::InvalidSetting {
                name: "max_iterations",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}
