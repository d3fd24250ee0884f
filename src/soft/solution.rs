//! What the soft solvers report: the fixed point itself, and the soft solver's own counters.

use super::Method;
use crate::engine::evaluation::LinearSolverChoice;

/// A soft fixed point at one β and one parameter vector, as every fixed-point solver reports
/// it ([`SoftSolution::fixed_point`], [`ConstrainedSolution::fixed_point`](crate::ConstrainedSolution::fixed_point)).
#[derive(Debug, Clone, PartialEq)]
pub struct FixedPoint {
    /// The β it was solved at.
    pub beta: f64,
    /// `V(s)` (0 at terminal states).
    pub values: Vec<f64>,
    /// `Λ(s,a)` per row (see [`CompiledModel::rows`](crate::CompiledModel::rows)): the
    /// costs-to-go the policy was computed from.
    pub lambda: Vec<f64>,
    /// `μ(a|s)` per row; each state's rows sum to 1.
    pub policy: Vec<f64>,
    /// `𝒱 = Σ_s ρ_s V(s)`, the free energy (the Lyapunov function of the dynamic problems).
    pub free_energy: f64,
    /// Iterations of the fixed-point method.
    pub iterations: usize,
    /// The final fixed-point residual `‖V_{k+1} - V_k‖_∞`.
    pub residual: f64,
}

/// The soft fixed point of a [`SoftSolver`](super::SoftSolver): `V*`, `Λ(V*)` and the Gibbs
/// policy, with how the solve went.
#[derive(Debug, Clone, PartialEq)]
pub struct SoftSolution {
    /// The fixed point; `iterations` counts value-iteration sweeps or policy-iteration
    /// steps, `residual` is the final Bellman residual `‖T(V) - V‖_∞`.
    pub fixed_point: FixedPoint,
    /// Bellman backups performed (equals `iterations` for value iteration); by components,
    /// the single-state backups divided by the number of states, rounded up.
    pub sweeps: usize,
    /// Krylov iterations spent in policy evaluation (0 with LU).
    pub linear_iterations: usize,
    /// The method that produced it.
    pub method: Method,
    /// The whole-model linear solver policy iteration used, if any (`None` for value
    /// iteration, and for a solve by components: see
    /// [`SoftSolver::decomposition`](super::SoftSolver::decomposition)).
    pub linear_solver: Option<LinearSolverChoice>,
}

impl AsRef<FixedPoint> for SoftSolution {
    fn as_ref(&self) -> &FixedPoint {
        &self.fixed_point
    }
}
