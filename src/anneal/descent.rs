//! The gradient update of annealing (the module docs' step 2), for any model: steepest
//! descent on the adjoint gradient with an Armijo backtracking line search, so that `𝒱`
//! decreases at every accepted step. With exclusion constraints the step is projected
//! (docs/math.md §11): the trial is `θ₂' = P(θ₂ - s g)` and Armijo's condition reads
//! `𝒱(θ₂') ≤ 𝒱(θ₂) + 10⁻⁴ gᵀ(θ₂' - θ₂)` (projected gradient descent; without constraints
//! `gᵀ(θ₂' - θ₂) = -s‖g‖²`).

use super::annealer::near_critical;
use super::AnnealSettings;
use crate::error::Result;
use crate::model::exclusion::PlacedExclusion;
use crate::model::params::Parameters;
use crate::solver::Drivable;

/// Steepest descent with Armijo backtracking at one β, projected onto `exclusion`'s feasible
/// set if given. Starts from, and leaves, a solved `solver`; returns the line-search steps
/// taken.
pub(super) fn gradient_descent<'m, S: Drivable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    manipulable: &[usize],
    (settings, exclusion): (&AnnealSettings, Option<&PlacedExclusion>),
    scale: f64,
) -> Result<usize> {
    let mut step = scale;
    for it in 1..=settings.max_parameter_iterations {
        let gradient = match solver.gradient() {
            Ok(g) => g,
            Err(e) if near_critical(&e) => return Ok(it),
            Err(e) => return Err(e),
        };
        let g: Vec<f64> = manipulable.iter().map(|&i| gradient[i]).collect();
        let g2: f64 = g.iter().map(|x| x * x).sum();
        if g2 == 0.0 {
            return Ok(it);
        }
        let free_energy = solver.solution()?.as_ref().free_energy;
        // start from a step that moves θ₂ by at most the spread, then halve until Armijo holds
        step = (2.0 * step).min(scale / g2.sqrt());
        let current = params.clone();
        let mut accepted = None;
        for _ in 0..60 {
            let mut trial = current.clone();
            for (&i, gi) in manipulable.iter().zip(&g) {
                trial.as_mut_slice()[i] -= step * gi;
            }
            if let Some(e) = exclusion {
                e.project_parameters(&mut trial)?;
            }
            // gᵀ(θ₂' - θ₂): the decrease to first order
            let slope: f64 = manipulable
                .iter()
                .zip(&g)
                .map(|(&i, gi)| gi * (trial.as_slice()[i] - current.as_slice()[i]))
                .sum();
            if !(slope < 0.0) {
                step *= 0.5;
                continue;
            }
            solver.set_parameters(&trial)?;
            match solver.solve() {
                Ok(sol) if sol.as_ref().free_energy <= free_energy + 1e-4 * slope => {
                    accepted = Some((trial, slope));
                    break;
                }
                Ok(_) => step *= 0.5,
                Err(e) if near_critical(&e) => step *= 0.5,
                Err(e) => return Err(e),
            }
        }
        match accepted {
            Some((trial, slope)) => {
                // the solver holds the trial's solution
                *params = trial;
                // unconstrained: ‖θ₂' - θ₂‖ = s‖g‖ = -slope/‖g‖; projected, at most that
                if -slope / g2.sqrt() <= settings.parameter_tolerance * scale {
                    return Ok(it);
                }
            }
            None => {
                // no decrease representable: θ₂ is stationary to rounding
                solver.set_parameters(&current)?;
                *params = current;
                solver.solve()?;
                return Ok(it);
            }
        }
    }
    Ok(settings.max_parameter_iterations)
}
