//! The fixed-point solvers annealing ([`crate::anneal`]) can drive: the plain soft one
//! ([`SoftSolver`]) and the capacity-constrained one ([`ConstrainedSolver`]).
//!
//! Annealing needs, at one β and one θ: the fixed point (warm-started), its free energy `𝒱`
//! and policy μ, `∂𝒱/∂θ`, the occupancy `w = (I - γP_π)⁻ᵀ ρ` of a given policy π (the flows
//! of the centroid update), the hard cost of the solution's deterministic policy, and the
//! best deterministic routes at θ for the hard polish after the last β.

use crate::capacity::{ConstrainedSolution, ConstrainedSolver};
use crate::error::Result;
use crate::hard::{solve_hard_with, HardEvaluation, HardSettings};
use crate::model::compiled::CompiledModel;
use crate::model::params::Parameters;
use crate::soft::{SoftSolution, SoftSolver};

/// A fixed-point solver for annealing (crate-internal).
pub(crate) trait Annealable<'m> {
    /// The solution at one β and one θ.
    type Solution: Clone;
    /// The compiled model (parameters, rows, weights).
    fn compiled(&self) -> &CompiledModel<'m>;
    /// Changes β (the next solve warm-starts).
    fn set_beta(&mut self, beta: f64) -> Result<()>;
    /// Moves θ (the next solve warm-starts).
    fn set_parameters(&mut self, params: &Parameters) -> Result<()>;
    /// Forgets the warm start.
    fn clear_warm_start(&mut self);
    /// Solves at the current β and θ.
    fn solve(&mut self) -> Result<Self::Solution>;
    /// `𝒱 = Σ_s ρ_s V(s)` of a solution.
    fn free_energy(sol: &Self::Solution) -> f64;
    /// The policy μ(a|s) per row of a solution.
    fn policy(sol: &Self::Solution) -> &[f64];
    /// `∂𝒱/∂θ` at a solution of this solver at its current θ.
    fn gradient(&mut self, sol: &Self::Solution) -> Result<Vec<f64>>;
    /// The occupancy `(I - γP_π)⁻ᵀ ρ` of the row policy `policy` (`sol` names the β and
    /// supplies the values quoted if it diverges).
    fn occupancy(&mut self, sol: &Self::Solution, policy: &[f64]) -> Result<Vec<f64>>;
    /// The solution's deterministic policy and its exact (hard) cost.
    fn hard_evaluation(&mut self, sol: &Self::Solution) -> Result<HardEvaluation>;
    /// The best deterministic routes this solver can name at its current θ, with their hard
    /// cost (the re-routing step of annealing's hard polish).
    fn best_routes(&mut self) -> Result<HardEvaluation>;
    /// Whether the polish may relocate facilities (park one, split another): not where
    /// removing one can make the constraints infeasible.
    const RELOCATABLE: bool;
}

impl<'m> Annealable<'m> for SoftSolver<'m> {
    type Solution = SoftSolution;
    fn compiled(&self) -> &CompiledModel<'m> {
        self.model()
    }
    fn set_beta(&mut self, beta: f64) -> Result<()> {
        SoftSolver::set_beta(self, beta)
    }
    fn set_parameters(&mut self, params: &Parameters) -> Result<()> {
        SoftSolver::set_parameters(self, params)
    }
    fn clear_warm_start(&mut self) {
        SoftSolver::clear_warm_start(self)
    }
    fn solve(&mut self) -> Result<SoftSolution> {
        SoftSolver::solve(self).cloned()
    }
    fn free_energy(sol: &SoftSolution) -> f64 {
        sol.fixed_point.free_energy
    }
    fn policy(sol: &SoftSolution) -> &[f64] {
        &sol.fixed_point.policy
    }
    fn gradient(&mut self, sol: &SoftSolution) -> Result<Vec<f64>> {
        self.gradient_at(&sol.fixed_point)
    }
    fn occupancy(&mut self, sol: &SoftSolution, policy: &[f64]) -> Result<Vec<f64>> {
        self.occupancy_at(policy, &sol.fixed_point.values)
    }
    /// The arg-min policy `argmin_a Λ(s,a)`.
    fn hard_evaluation(&mut self, sol: &SoftSolution) -> Result<HardEvaluation> {
        self.hard_evaluation_at(&sol.fixed_point)
    }
    /// The optimal deterministic routes (classical policy iteration, reusing the solver's
    /// policy evaluator).
    fn best_routes(&mut self) -> Result<HardEvaluation> {
        let (model, evaluator) = self.model_and_evaluator()?;
        Ok(solve_hard_with(model, Some(evaluator), &HardSettings::default())?.evaluation)
    }
    const RELOCATABLE: bool = true;
}

impl<'m> Annealable<'m> for ConstrainedSolver<'m> {
    type Solution = ConstrainedSolution;
    fn compiled(&self) -> &CompiledModel<'m> {
        self.model()
    }
    fn set_beta(&mut self, beta: f64) -> Result<()> {
        ConstrainedSolver::set_beta(self, beta)
    }
    fn set_parameters(&mut self, params: &Parameters) -> Result<()> {
        ConstrainedSolver::set_parameters(self, params)
    }
    fn clear_warm_start(&mut self) {
        ConstrainedSolver::clear_warm_start(self)
    }
    fn solve(&mut self) -> Result<ConstrainedSolution> {
        ConstrainedSolver::solve(self).cloned()
    }
    fn free_energy(sol: &ConstrainedSolution) -> f64 {
        sol.fixed_point.free_energy
    }
    fn policy(sol: &ConstrainedSolution) -> &[f64] {
        &sol.fixed_point.policy
    }
    fn gradient(&mut self, sol: &ConstrainedSolution) -> Result<Vec<f64>> {
        self.gradient_at(sol)
    }
    fn occupancy(&mut self, sol: &ConstrainedSolution, policy: &[f64]) -> Result<Vec<f64>> {
        self.soft_solver_mut()
            .occupancy_at(policy, &sol.fixed_point.values)
    }
    /// The most probable actions ([`ConstrainedSolver::hard_evaluation`]).
    fn hard_evaluation(&mut self, sol: &ConstrainedSolution) -> Result<HardEvaluation> {
        self.hard_evaluation_at(sol)
    }
    /// The most probable actions of the constrained policy at the current θ and β (the
    /// unconstrained optimal routes could overfill a capacity).
    fn best_routes(&mut self) -> Result<HardEvaluation> {
        ConstrainedSolver::solve(self)?;
        ConstrainedSolver::hard_evaluation(self)
    }
    const RELOCATABLE: bool = false;
}
