//! The settings of the soft solver: its fixed-point method and tolerances.

use crate::engine::components::Decomposition;
use crate::engine::evaluation::LinearSolver;
use crate::error::{at_least_one, positive_finite, Error, Result};
use crate::macros::setters;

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

/// How a [`SoftSolver`](super::SoftSolver) solves the soft Bellman equation, with sane
/// defaults. The inverse temperature β is not a setting but part of the problem: it is given
/// to the solver ([`SoftSolver::new`](super::SoftSolver::new),
/// [`set_beta`](super::SoftSolver::set_beta)) or by the driver's schedule.
///
/// ```
/// use parasdm::SoftSettings;
/// use parasdm::soft::Method;
/// let settings = SoftSettings::default().tolerance(1e-12).method(Method::ValueIteration);
/// assert_eq!(settings.max_iterations, 100_000);
/// assert!(settings.validate().is_ok());
/// assert!(settings.max_iterations(0).validate().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct SoftSettings {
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
    /// Solve component by component of the support graph, or the whole model at once.
    pub decomposition: Decomposition,
}

impl Default for SoftSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-10,
            max_iterations: 100_000,
            method: Method::Auto,
            linear_solver: LinearSolver::Auto,
            parallel: true,
            decomposition: Decomposition::Auto,
        }
    }
}

setters!(SoftSettings {
    tolerance: f64,
    max_iterations: usize,
    method: Method,
    linear_solver: LinearSolver,
    parallel: bool,
    decomposition: Decomposition,
});

/// Checks an inverse temperature: positive and finite.
pub(crate) fn check_beta(beta: f64) -> Result<()> {
    if beta > 0.0 && beta.is_finite() {
        Ok(())
    } else {
        Err(Error::InvalidBeta { beta })
    }
}

impl SoftSettings {
    /// Checks every setting: a positive finite tolerance and at least one iteration.
    pub fn validate(&self) -> Result<()> {
        positive_finite("tolerance", self.tolerance)?;
        at_least_one("max_iterations", self.max_iterations)
    }
}
