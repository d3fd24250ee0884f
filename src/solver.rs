//! The fixed-point solvers the drivers run on.
//!
//! [`SoftSolver`] (the soft Bellman fixed point) and [`ConstrainedSolver`] (the same with
//! linear constraints on the policy, docs/math.md §7) answer the same questions at one β and
//! one parameter vector θ: the fixed point, its free energy `𝒱 = Σ_s ρ_s V(s)` and policy
//! μ, `∂𝒱/∂θ`, the discounted occupancy `w = (I - γP_μ)⁻ᵀ ρ` and the hard cost of the
//! deterministic policy they imply. [`FixedPointSolver`] is that common interface; the
//! annealer ([`crate::anneal::Annealer`]) and the simulator ([`crate::dynamics::Simulator`])
//! are written against it, and so can be code that should work with or without
//! constraints.

use crate::capacity::{ConstrainedSolution, ConstrainedSolver};
use crate::error::{Error, Result};
use crate::hard::{solve_hard_with, HardEvaluation, HardSettings};
use crate::model::compiled::CompiledModel;
use crate::model::params::{Parameters, Role};
use crate::soft::{FixedPoint, SoftSolution, SoftSolver};
use faer::Mat;

mod sealed {
    /// Only the crate's solvers implement [`FixedPointSolver`](super::FixedPointSolver).
    pub trait Sealed {}
    impl Sealed for crate::SoftSolver<'_> {}
    impl Sealed for crate::ConstrainedSolver<'_> {}
}

/// A solver of a para-SDM's soft fixed point at one β and one parameter vector, keeping its
/// last solution: everything computed *at* a solution is computed at that one, and a change
/// of β or θ drops it until the next [`solve`](Self::solve). Implemented by [`SoftSolver`] and
/// [`ConstrainedSolver`] (sealed: the drivers rely on what the two compute).
///
/// Code written against it runs with or without constraints:
///
/// ```
/// use parasdm::capacity::Constraint;
/// use parasdm::models::relay::RelayNetwork;
/// use parasdm::{ConstrainedSettings, ConstrainedSolver, FixedPointSolver, SoftSettings, SoftSolver};
///
/// /// 𝒱 and the largest |∂𝒱/∂θ| at β = 5, with or without constraints.
/// fn report<'m>(solver: &mut impl FixedPointSolver<'m>) -> parasdm::Result<(f64, f64)> {
///     solver.set_beta(5.0)?;
///     let free_energy = solver.solve()?.as_ref().free_energy;
///     let steepest = solver.gradient()?.iter().fold(0.0f64, |m, g| m.max(g.abs()));
///     Ok((free_energy, steepest))
/// }
///
/// // two users, one relay (state 2), the base at (2, -1)
/// let net = RelayNetwork::new(&[[0.0, 0.0], [1.0, 0.0]], vec![[0.5, -0.5]], [2.0, -1.0], 1.0,
///                             parasdm::Role::Fixed)?;
/// let (free, _) = report(&mut SoftSolver::new(&net, 1.0, SoftSettings::default())?)?;
/// // at most one user's worth of traffic through the relay
/// let caps = [Constraint::Capacity { state: 2, capacity: 1.0 }];
/// let mut capped = ConstrainedSolver::new(&net, &caps, 1.0, ConstrainedSettings::default())?;
/// let (limited, _) = report(&mut capped)?;
/// assert!(limited >= free - 1e-9); // a constraint cannot lower the free energy
/// # Ok::<(), parasdm::Error>(())
/// ```
pub trait FixedPointSolver<'m>: sealed::Sealed {
    /// What a solve returns; its [`FixedPoint`] is common to every solver.
    type Solution: AsRef<FixedPoint> + Clone + std::fmt::Debug;
    /// The compiled model (present parameters, rows, weights).
    fn model(&self) -> &CompiledModel<'m>;
    /// The present inverse temperature β.
    fn beta(&self) -> f64;
    /// Changes β; drops the solution (its values warm-start the next solve).
    fn set_beta(&mut self, beta: f64) -> Result<()>;
    /// Moves θ; drops the solution (its values warm-start the next solve).
    fn set_parameters(&mut self, params: &Parameters) -> Result<()>;
    /// Forgets the warm start.
    fn clear_warm_start(&mut self);
    /// Solves at the present β and θ and keeps the solution.
    fn solve(&mut self) -> Result<&Self::Solution>;
    /// The kept solution, or [`Error::NoSolution`](crate::Error::NoSolution) after a change
    /// of β, θ or settings.
    fn solution(&self) -> Result<&Self::Solution>;
    /// `∂𝒱/∂θ` for every component of θ at the solution.
    fn gradient(&mut self) -> Result<Vec<f64>>;
    /// The discounted state occupancy `w = (I - γP_μ)⁻ᵀ ρ` of the solution's policy.
    fn occupancy(&mut self) -> Result<Vec<f64>>;
    /// The deterministic policy the solution implies (the arg-min of `Λ`; with constraints
    /// the most probable action) and its exact (hard) cost.
    fn hard_evaluation(&mut self) -> Result<HardEvaluation>;
}

/// What the drivers need of a solver beyond [`FixedPointSolver`] (crate-internal).
pub(crate) trait Drivable<'m>: FixedPointSolver<'m> {
    /// Whether the hard polish may relocate facilities (park one, split another): not where
    /// removing one can make the constraints infeasible.
    const RELOCATABLE: bool;
    /// The occupancy `(I - γP_π)⁻ᵀ ρ` of any row policy `policy` at the present θ; a
    /// negative entry is reported as the divergence of `values`.
    fn policy_occupancy(&mut self, policy: &[f64], values: &[f64]) -> Result<Vec<f64>>;
    /// The best deterministic routes this solver can name at the present θ, with their hard
    /// cost (the re-routing step of annealing's hard polish).
    fn best_routes(&mut self) -> Result<HardEvaluation>;
    /// Whether the solves' divergences name their cause (a pass over the model); off for a
    /// series of trial solves whose divergences are dropped. (Only [`SoftSolver`] skips it.)
    fn set_divergence_diagnosis(&mut self, _on: bool) {}
    /// The work of the solve that gave `solution`: Bellman backups, or outer iterations
    /// (each one backup and one policy evaluation) with constraints.
    fn sweeps(solution: &Self::Solution) -> usize;
    /// The loads and prices of the constraints at `solution` (`None` without constraints).
    fn constraint_state(solution: &Self::Solution) -> Option<(&[f64], &[f64])>;
    /// `‖T(V + δV) - V*‖_∞` at θ `new` of the Taylor predictor (docs/math.md §5), `δV` the
    /// forward derivative at θ `old` (where `old_point` was solved) along `new - old`;
    /// leaves the solver at θ `new` without a solution. `params` is scratch of θ's layout.
    fn taylor_error(
        &mut self,
        params: &mut Parameters,
        old: (&[f64], &FixedPoint),
        new: (&[f64], &FixedPoint),
    ) -> Result<f64>;
    /// `H = ∂²𝒱/∂θ₂²` over the manipulable components (symmetric) and `Mκ =
    /// (∂²𝒱/∂θ₂∂θ₁) κ`, at the present solution, whose parameters are `params` (`kappa` laid
    /// out like θ). May move the solver's parameters (and drop its solution) on the way.
    fn tracking_curvature(
        &mut self,
        params: &mut Parameters,
        kappa: &[f64],
    ) -> Result<(Mat<f64>, Vec<f64>)>;
}

/// Relative step of [`central_curvature`]: the constrained gradient is exact to about the
/// solver's tolerance, so a step of `10⁻⁵ max(1, ‖θ‖_∞)` leaves errors of order 1e-7 relative.
const CONSTRAINED_CURVATURE_STEP: f64 = 1e-5;

/// `H` and `Mκ` by central differences of the solver's gradient: one pair of solves per
/// manipulable component and one pair along κ (docs/math.md §8, for fixed points without a
/// second-order adjoint).
fn central_curvature<'m, S: FixedPointSolver<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    kappa: &[f64],
) -> Result<(Mat<f64>, Vec<f64>)> {
    let theta = params.as_slice().to_vec();
    let manipulable = params.components_with(Role::Manipulable);
    let prescribed = params.components_with(Role::Prescribed);
    let step = CONSTRAINED_CURVATURE_STEP * theta.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    let mut difference = |direction: &[(usize, f64)]| -> Result<Vec<f64>> {
        let mut ends = Vec::with_capacity(2);
        for sign in [1.0, -1.0] {
            params.as_mut_slice().copy_from_slice(&theta);
            for &(i, d) in direction {
                params.as_mut_slice()[i] += sign * step * d;
            }
            solver.set_parameters(params)?;
            solver.solve()?;
            ends.push(solver.gradient()?);
        }
        Ok(manipulable
            .iter()
            .map(|&i| (ends[0][i] - ends[1][i]) / (2.0 * step))
            .collect())
    };
    let m = manipulable.len();
    let mut h = Mat::<f64>::zeros(m, m);
    for (j, &c) in manipulable.iter().enumerate() {
        let column = difference(&[(c, 1.0)])?;
        for (i, v) in column.into_iter().enumerate() {
            h[(i, j)] = v;
        }
    }
    let scale = prescribed
        .iter()
        .fold(0.0f64, |s, &i| s.max(kappa[i].abs()));
    let m_kappa = if scale > 0.0 {
        let along: Vec<(usize, f64)> = prescribed.iter().map(|&i| (i, kappa[i] / scale)).collect();
        difference(&along)?.into_iter().map(|v| v * scale).collect()
    } else {
        vec![0.0; m]
    };
    params.as_mut_slice().copy_from_slice(&theta);
    solver.set_parameters(params)?;
    let symmetric = Mat::from_fn(m, m, |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
    Ok((symmetric, m_kappa))
}

impl<'m> FixedPointSolver<'m> for SoftSolver<'m> {
    type Solution = SoftSolution;
    fn model(&self) -> &CompiledModel<'m> {
        SoftSolver::model(self)
    }
    fn beta(&self) -> f64 {
        SoftSolver::beta(self)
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
    fn solve(&mut self) -> Result<&SoftSolution> {
        SoftSolver::solve(self)
    }
    fn solution(&self) -> Result<&SoftSolution> {
        SoftSolver::solution(self)
    }
    fn gradient(&mut self) -> Result<Vec<f64>> {
        SoftSolver::gradient(self)
    }
    fn occupancy(&mut self) -> Result<Vec<f64>> {
        SoftSolver::occupancy(self)
    }
    fn hard_evaluation(&mut self) -> Result<HardEvaluation> {
        SoftSolver::hard_evaluation(self)
    }
}

impl<'m> Drivable<'m> for SoftSolver<'m> {
    const RELOCATABLE: bool = true;
    fn set_divergence_diagnosis(&mut self, on: bool) {
        SoftSolver::set_divergence_diagnosis(self, on)
    }
    /// By the second-order adjoint (with the ∂p terms where transitions depend on θ,
    /// docs/math.md §9).
    fn tracking_curvature(
        &mut self,
        _: &mut Parameters,
        kappa: &[f64],
    ) -> Result<(Mat<f64>, Vec<f64>)> {
        let mut hessian = self.hessian()?;
        let (block, m_kappa) = hessian.manipulable_block_and_mixed(kappa)?;
        Ok((block.matrix, m_kappa))
    }
    fn policy_occupancy(&mut self, policy: &[f64], values: &[f64]) -> Result<Vec<f64>> {
        self.flow_occupancy(policy, values, false)
    }
    /// The optimal deterministic routes (classical policy iteration, reusing the solver's
    /// policy evaluator).
    fn best_routes(&mut self) -> Result<HardEvaluation> {
        let (model, evaluator) = self.model_and_evaluator()?;
        Ok(solve_hard_with(model, Some(evaluator), &HardSettings::default())?.evaluation)
    }
    fn sweeps(solution: &SoftSolution) -> usize {
        solution.sweeps
    }
    fn constraint_state(_: &SoftSolution) -> Option<(&[f64], &[f64])> {
        None
    }
    fn taylor_error(
        &mut self,
        params: &mut Parameters,
        (old, old_point): (&[f64], &FixedPoint),
        (new, new_point): (&[f64], &FixedPoint),
    ) -> Result<f64> {
        params.as_mut_slice().copy_from_slice(old);
        self.set_parameters(params)?;
        let direction: Vec<f64> = new.iter().zip(old).map(|(a, b)| a - b).collect();
        let dv = self.directional_derivative_at(old_point, &direction)?;
        let predicted: Vec<f64> = old_point
            .values
            .iter()
            .zip(&dv)
            .map(|(v, d)| v + d)
            .collect();
        params.as_mut_slice().copy_from_slice(new);
        self.set_parameters(params)?;
        let backed_up = self.bellman_backup(&predicted)?;
        Ok(backed_up
            .iter()
            .zip(&new_point.values)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max))
    }
}

impl<'m> FixedPointSolver<'m> for ConstrainedSolver<'m> {
    type Solution = ConstrainedSolution;
    fn model(&self) -> &CompiledModel<'m> {
        ConstrainedSolver::model(self)
    }
    fn beta(&self) -> f64 {
        ConstrainedSolver::beta(self)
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
    fn solve(&mut self) -> Result<&ConstrainedSolution> {
        ConstrainedSolver::solve(self)
    }
    fn solution(&self) -> Result<&ConstrainedSolution> {
        ConstrainedSolver::solution(self)
    }
    fn gradient(&mut self) -> Result<Vec<f64>> {
        ConstrainedSolver::gradient(self)
    }
    fn occupancy(&mut self) -> Result<Vec<f64>> {
        ConstrainedSolver::occupancy(self)
    }
    fn hard_evaluation(&mut self) -> Result<HardEvaluation> {
        ConstrainedSolver::hard_evaluation(self)
    }
}

impl<'m> Drivable<'m> for ConstrainedSolver<'m> {
    const RELOCATABLE: bool = false;
    /// By central differences of the exact constrained gradient (docs/math.md §7): the
    /// second-order adjoint covers the unconstrained fixed point only.
    fn tracking_curvature(
        &mut self,
        params: &mut Parameters,
        kappa: &[f64],
    ) -> Result<(Mat<f64>, Vec<f64>)> {
        central_curvature(self, params, kappa)
    }
    fn policy_occupancy(&mut self, policy: &[f64], values: &[f64]) -> Result<Vec<f64>> {
        self.soft_solver_mut().occupancy_at(policy, values)
    }
    /// The most probable actions of the constrained policy at the present θ and β (the
    /// unconstrained optimal routes could overfill a capacity).
    fn best_routes(&mut self) -> Result<HardEvaluation> {
        ConstrainedSolver::solve(self)?;
        ConstrainedSolver::hard_evaluation(self)
    }
    fn sweeps(solution: &ConstrainedSolution) -> usize {
        solution.fixed_point.iterations
    }
    fn constraint_state(solution: &ConstrainedSolution) -> Option<(&[f64], &[f64])> {
        Some((&solution.loads, &solution.prices))
    }
    fn taylor_error(
        &mut self,
        _: &mut Parameters,
        _: (&[f64], &FixedPoint),
        _: (&[f64], &FixedPoint),
    ) -> Result<f64> {
        Err(Error::InvalidSetting {
            name: "taylor",
            reason: "the Taylor predictor needs the unconstrained fixed point".into(),
        })
    }
}
