//! Gradients of the soft fixed point with respect to the parameters (docs/math.md §3).
//!
//! With `P_μ(s,s'') = Σ_a μ(a|s) p(s''|s,a)` and
//! `b_θ(s) = Σ_{a,s''} μ(a|s) p(s''|s,a) ∂c(s,a,s'')/∂θ`, the envelope theorem gives
//!
//! $$(I - \gamma P_\mu)\, G_\theta = b_\theta, \qquad G_\theta(s) = \partial V^*(s)/\partial\theta .$$
//!
//! Where a row's probabilities depend on θ, `b_θ` gains that row's
//! `Σ_{s''} ∂p(s''|s,a)/∂θ (c + (γ/β) log p + γ V*(s''))` (docs/math.md §9); all three routes
//! below include it.
//!
//! Three routes share the factorization of `I - γP_μ`, each at the solver's present solution
//! (see [`crate::soft`]):
//! * [`gradient`](SoftSolver::gradient), the **adjoint**: one transposed solve
//!   `(I - γP_μ)ᵀ w = ρ`, then `∂𝒱/∂θ = Σ_s w(s) b_θ(s)` for every θ at once;
//! * [`gradient_per_parameter`](SoftSolver::gradient_per_parameter), the paper's recursion:
//!   one solve per component (the reference route);
//! * [`directional_derivative`](SoftSolver::directional_derivative): `δV` for a direction
//!   `δθ`, one solve of `(I - γP_μ) δV = Σ_θ b_θ δθ`.
//!
//! Second derivatives (Hessian-vector products by a second-order adjoint) are in [`hessian`].

pub mod hessian;

use crate::engine::divergence::divergence_cause;
use crate::error::{Error, Result};
use crate::model::compiled::{CompiledModel, TransitionTerms};
use crate::model::params::CostGradient;
use crate::soft::{linear_tolerance, Decomposition, FixedPoint, SoftSolver};
use faer::Mat;

/// Per-component derivatives from [`SoftSolver::gradient_per_parameter`].
#[derive(Debug, Clone)]
pub struct ParameterSensitivity {
    /// `∂𝒱/∂θ` for every component θ.
    pub gradient: Vec<f64>,
    /// `G[(s, θ)] = ∂V*(s)/∂θ`.
    pub value_jacobian: Mat<f64>,
}

impl SoftSolver<'_> {
    /// Assembles `I - γ P_μ` for the row policy `policy`.
    fn assemble_policy(&mut self, policy: &[f64]) -> Result<()> {
        let (model, evaluator) = self.model_and_evaluator()?;
        evaluator.assemble(model, policy)
    }

    /// `∂𝒱/∂θ` for every component of θ at the solution, by the adjoint: one transposed solve.
    pub fn gradient(&mut self) -> Result<Vec<f64>> {
        self.with_solution(|solver, sol| solver.gradient_at(&sol.fixed_point))
    }

    /// [`gradient`](Self::gradient) at `sol`, a fixed point of this solver at its present
    /// parameters.
    ///
    /// By components (docs/math.md §10) the occupancy is one pass over the rows in the
    /// components' order, which also adds the cost terms of the gradient when they are
    /// compiled squared distances ([`SoftSolver::gradient_by_components`]).
    pub(crate) fn gradient_at(&mut self, sol: &FixedPoint) -> Result<Vec<f64>> {
        let w = if self.decomposition() == Decomposition::Components {
            if let Some(grad) = self.gradient_by_components(sol)? {
                return Ok(grad);
            }
            self.occupancy_by_components(&sol.policy, &sol.values, true)?
        } else {
            self.occupancy_at(&sol.policy, &sol.values)?
        };
        occupancy_gradient(self.model(), sol, &w)
    }

    /// The discounted state occupancy `w = (I - γP_μ)⁻ᵀ ρ` of the solution's policy: `𝒱 = Σ_s
    /// w(s) r_μ(s)`, so `w(s) μ(a|s) p(s'|s,a)` is the flow through each transition.
    ///
    /// By components (docs/math.md §10) it is one pass over the rows in the components'
    /// order, without the policy matrix.
    pub fn occupancy(&mut self) -> Result<Vec<f64>> {
        self.with_solution(|solver, sol| {
            solver.flow_occupancy(&sol.fixed_point.policy, &sol.fixed_point.values, true)
        })
    }

    /// The occupancy `(I - γP_π)⁻ᵀ ρ` of any row policy `policy` at the present parameters; a
    /// negative entry (a policy that, numerically, never terminates) is reported as the
    /// divergence of `values` at the present β.
    pub(crate) fn occupancy_at(&mut self, policy: &[f64], values: &[f64]) -> Result<Vec<f64>> {
        self.assemble_policy(policy)?;
        let rho = self.model().weights().to_vec();
        let mut w = rho.clone();
        let tol = linear_tolerance(self.settings().tolerance, self.model().gamma(), &rho);
        let (_, evaluator) = self.model_and_evaluator()?;
        evaluator.solve(&rho, &mut w, true, tol)?;
        self.check_occupancy(&w, values)?;
        Ok(w)
    }

    /// An occupancy is non-negative; rounding in a nearly singular system (γ = 1 close to a
    /// critical β) can break that, and every gradient built on it would be garbage: a
    /// negative entry is reported as the divergence of `values`.
    pub(crate) fn check_occupancy(&self, w: &[f64], values: &[f64]) -> Result<()> {
        let scale = w.iter().fold(1.0f64, |m, x| m.max(x.abs()));
        match w.iter().position(|x| !(*x >= -1e-9 * scale)) {
            None => Ok(()),
            Some(state) => Err(Error::Divergence {
                beta: self.beta(),
                state,
                value: values[state],
                cause: divergence_cause(self.model()),
            }),
        }
    }

    /// The paper's per-parameter recursion at the solution: one solve of
    /// `(I - γP_μ) G_θ = b_θ` per component. Costs a dense `N × P` right-hand side; kept as the
    /// reference for [`gradient`](Self::gradient).
    pub fn gradient_per_parameter(&mut self) -> Result<ParameterSensitivity> {
        self.with_solution(|solver, sol| solver.gradient_per_parameter_at(&sol.fixed_point))
    }

    fn gradient_per_parameter_at(&mut self, sol: &FixedPoint) -> Result<ParameterSensitivity> {
        self.assemble_policy(&sol.policy)?;
        let model = self.model();
        let (n, p) = (model.num_states(), model.parameters().len());
        let mut b = Mat::<f64>::zeros(n, p);
        let mut state_grad = vec![0.0; p];
        {
            let layout = model.parameters();
            let mut sink = CostGradient::accumulate(layout, &mut state_grad);
            model.for_each_bellman_gradient(
                &mut sink,
                |r| sol.policy[r],
                |r, sink| {
                    // after the last row of a state, move its b(s, ·) into the matrix
                    let s = model.row_state(r);
                    if r + 1 == model.rows(s).end {
                        sink.drain_into(|theta, value| b[(s, theta)] = value);
                    }
                },
                transition_terms(model, sol),
            )?;
        }
        let tol = linear_tolerance(self.settings().tolerance, self.model().gamma(), &[]);
        let weights = self.model().weights().to_vec();
        let (_, evaluator) = self.model_and_evaluator()?;
        let mut jac = Mat::<f64>::zeros(n, p);
        let mut rhs = vec![0.0; n];
        let mut x = vec![0.0; n];
        let mut gradient = vec![0.0; p];
        for theta in 0..p {
            for s in 0..n {
                rhs[s] = b[(s, theta)];
            }
            x.copy_from_slice(&rhs);
            evaluator.solve(&rhs, &mut x, false, tol)?;
            for s in 0..n {
                jac[(s, theta)] = x[s];
            }
            gradient[theta] = x.iter().zip(&weights).map(|(g, w)| g * w).sum();
        }
        Ok(ParameterSensitivity {
            gradient,
            value_jacobian: jac,
        })
    }

    /// `δV(s) = Σ_θ ∂V*(s)/∂θ · direction[θ]` for every state at the solution: one forward
    /// solve.
    pub fn directional_derivative(&mut self, direction: &[f64]) -> Result<Vec<f64>> {
        self.with_solution(|solver, sol| {
            solver.directional_derivative_at(&sol.fixed_point, direction)
        })
    }

    /// [`directional_derivative`](Self::directional_derivative) at `sol`, a solution of this
    /// solver at its present parameters (the Taylor predictor's, taken before θ moved on).
    pub(crate) fn directional_derivative_at(
        &mut self,
        sol: &FixedPoint,
        direction: &[f64],
    ) -> Result<Vec<f64>> {
        check_direction(direction, self.model().parameters().len())?;
        self.assemble_policy(&sol.policy)?;
        let model = self.model();
        let n = model.num_states();
        let mut rhs = vec![0.0; n];
        {
            let mut sink = CostGradient::directional(model.parameters(), direction);
            model.for_each_bellman_gradient(
                &mut sink,
                |r| sol.policy[r],
                |r, sink| rhs[model.row_state(r)] += sink.take_directional(),
                transition_terms(model, sol),
            )?;
        }
        let tol = linear_tolerance(self.settings().tolerance, self.model().gamma(), &rhs);
        let mut dv = rhs.clone();
        let (_, evaluator) = self.model_and_evaluator()?;
        evaluator.solve(&rhs, &mut dv, false, tol)?;
        Ok(dv)
    }
}

/// The factors of `∂p/∂θ` at the fixed point `sol` (docs/math.md §9).
fn transition_terms<'a>(model: &CompiledModel, sol: &'a FixedPoint) -> TransitionTerms<'a> {
    TransitionTerms {
        values: &sol.values,
        gamma_over_beta: model.gamma() / sol.beta,
        extra: None,
    }
}

/// `∂𝒱/∂θ = Σ_{s,a} w(s) μ(a|s) ∂Λ(s,a)/∂θ` from the occupancy `w` of the fixed point `sol`'s
/// policy μ (with the ∂p terms of parameter-dependent rows, docs/math.md §9).
fn occupancy_gradient(model: &CompiledModel, sol: &FixedPoint, w: &[f64]) -> Result<Vec<f64>> {
    let layout = model.parameters();
    let mut grad = vec![0.0; layout.len()];
    let row_weight = |r| w[model.row_state(r)] * sol.policy[r];
    if model.squared_distance_gradient(row_weight, &mut grad)? {
        return Ok(grad);
    }
    let mut sink = CostGradient::accumulate(layout, &mut grad);
    model.for_each_bellman_gradient(
        &mut sink,
        row_weight,
        |_, _| {},
        transition_terms(model, sol),
    )?;
    Ok(grad)
}

/// Checks a direction in θ-space: `len` components, all finite.
fn check_direction(direction: &[f64], len: usize) -> Result<()> {
    let reason = if direction.len() != len {
        format!("direction has {} components, θ has {len}", direction.len())
    } else if let Some(i) = direction.iter().position(|x| !x.is_finite()) {
        format!("direction component {i} is not finite ({})", direction[i])
    } else {
        return Ok(());
    };
    Err(Error::InvalidArgument {
        name: "direction",
        reason,
    })
}
