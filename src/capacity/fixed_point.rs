//! The constrained soft Bellman fixed point and the gradient of its free energy.

use super::constraints::Constraint;
use super::policy::{ConstrainedPolicySolver, PolicyRoute, PolicySettings};
use crate::engine::bellman::{self, Temperature};
use crate::engine::divergence::divergence_cause;
use crate::error::{DivergenceCause, Error, Result};
use crate::hard::{self, HardEvaluation};
use crate::macros::setters;
use crate::model::compiled::{CompiledModel, TransitionTerms};
use crate::model::params::{CostGradient, Parameters};
use crate::model::ParaSdm;
use crate::soft::{linear_tolerance, FixedPoint, SoftSettings, SoftSolver};
use faer::linalg::solvers::Solve;
use faer::{ColMut, MatRef};

/// Settings of a [`ConstrainedSolver`]: the soft solver's (tolerance on
/// `‖V_{k+1} - V_k‖_∞`, iteration cap, linear solver) and the policy solver's.
///
/// ```
/// use parasdm::capacity::{ConstrainedSettings, PolicyRoute, PolicySettings};
/// let s = ConstrainedSettings::default();
/// assert_eq!(s.policy.route, PolicyRoute::Fast);
/// assert_eq!(s.soft.max_iterations, 500);
/// let clarabel = s.policy(PolicySettings::default().route(PolicyRoute::Clarabel));
/// assert!(clarabel.validate().is_ok());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct ConstrainedSettings {
    /// Tolerance, iteration cap (of the outer iteration), linear solver, parallelism.
    pub soft: SoftSettings,
    /// How each constrained policy is computed.
    pub policy: PolicySettings,
}

impl Default for ConstrainedSettings {
    fn default() -> Self {
        Self {
            soft: SoftSettings::default().max_iterations(500),
            policy: PolicySettings::default(),
        }
    }
}

setters!(ConstrainedSettings {
    soft: SoftSettings,
    policy: PolicySettings,
});

impl ConstrainedSettings {
    /// Checks the soft solver's and the policy solver's settings.
    pub fn validate(&self) -> Result<()> {
        self.soft.validate()?;
        self.policy.validate()
    }
}

/// The constrained soft fixed point at one β and one parameter vector: the fixed point
/// (`values` is the exact value of the constrained `policy`, from `(I - γP_μ)V = r_μ`;
/// `lambda` is Λ at the previous iterate, the one `policy` was computed from; `iterations`
/// counts outer iterations, `residual` is the last `‖V_{k+1} - V_k‖_∞`) with the
/// constraints' prices and loads.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstrainedSolution {
    /// The fixed point.
    pub fixed_point: FixedPoint,
    /// Prices `λ_j ≥ 0` per constraint (see [`ConstrainedPolicy::prices`](super::ConstrainedPolicy::prices)).
    pub prices: Vec<f64>,
    /// Loads `Σ g_j μ` per constraint.
    pub loads: Vec<f64>,
    /// Dual Newton or Clarabel iterations over all outer iterations.
    pub policy_iterations: usize,
    /// The policy route used.
    pub route: PolicyRoute,
}

impl AsRef<FixedPoint> for ConstrainedSolution {
    fn as_ref(&self) -> &FixedPoint {
        &self.fixed_point
    }
}

/// Outer iterations without a smaller residual before the solver gives up.
const STALL_STEPS: usize = 30;
/// Relative slack below which a priced row counts as active in [`ConstrainedSolver::gradient`].
const ACTIVE_SLACK: f64 = 1e-7;
/// Relative variance `Σ_s Var_{μ_s} g_j / ‖g_j‖²` below which an active row counts as
/// frozen by a deterministic policy in [`ConstrainedSolver::gradient`].
const DETERMINISTIC_VARIANCE: f64 = 1e-13;
/// Fraction of its own `K`-norm² an active row must keep after projecting out the rows
/// before it to count as independent in [`ConstrainedSolver::gradient`].
const INDEPENDENT: f64 = 1e-9;
/// A residual this many times the best so far drops the Anderson secant.
const BLOWUP: f64 = 10.0;
/// Largest extrapolation `-θ` of the Anderson(1) step.
const MAX_EXTRAPOLATION: f64 = 10.0;
/// Smallest step of the damped outer iteration.
const MIN_DAMPING: f64 = 1.0 / 64.0;
/// Step of the plain iteration that replaces a stalled Anderson secant.
const RESTART_DAMPING: f64 = 0.5;

/// Solves the capacity-constrained soft Bellman fixed point
///
/// $$\mu_k = \arg\min_{\mu\in\mathcal C}\ \sum_{s,a}\mu(a|s)\big[\Lambda_{V_k}(s,a)
///   + \tfrac\gamma\beta\log\mu(a|s)\big],\qquad (I-\gamma P_{\mu_k})V_{k+1} = r_{\mu_k},$$
///
/// with `r_μ(s) = Σ_a μ(a|s)[Σ_{s'} p (c + (γ/β) log p) + (γ/β) log μ(a|s)]`, until
/// `‖V_{k+1} - V_k‖_∞ ≤ tolerance · max(1, ‖V_{k+1}‖_∞)` (relative, as [`SoftSolver`]'s), starting from the unconstrained soft fixed point (or the
/// last solution) and warm-starting the prices. It reuses a [`SoftSolver`] for the compiled
/// model, the unconstrained start and the policy-evaluation factorization.
///
/// ```
/// use parasdm::capacity::{Constraint, ConstrainedSettings, ConstrainedSolver};
/// use parasdm::{CostGradient, ParaSdm, Parameters};
/// // two users (0, 1): a relay 2 (cost 1, then 0.5 to the base) or the base 3 (cost 3)
/// struct Tiny;
/// impl ParaSdm for Tiny {
///     fn num_states(&self) -> usize { 4 }
///     fn num_actions(&self) -> usize { 2 }
///     fn discount(&self) -> f64 { 1.0 }
///     fn is_terminal(&self, s: usize) -> bool { s == 3 }
///     fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
///         if s < 2 { out.extend([0, 1]) } else { out.push(1) }
///     }
///     fn transitions(&self, _s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
///         out.push((if a == 0 { 2 } else { 3 }, 1.0))
///     }
///     fn cost(&self, s: usize, a: usize, _n: usize, _p: &Parameters) -> f64 {
///         if s == 2 { 0.5 } else if a == 0 { 1.0 } else { 3.0 }
///     }
///     fn cost_gradient(&self, _: usize, _: usize, _: usize, _: &Parameters, _: &mut CostGradient) {}
/// }
/// let caps = [Constraint::Capacity { state: 2, capacity: 1.0 }];
/// let mut solver = ConstrainedSolver::new(&Tiny, &caps, 20.0, ConstrainedSettings::default())?;
/// let sol = solver.solve()?;
/// assert!((sol.loads[0] - 1.0).abs() < 1e-9);     // the relay is full
/// assert!((sol.prices[0] - 1.5).abs() < 1e-9);    // Λ(base) - Λ(relay) = 3 - 1.5
/// assert!((sol.fixed_point.policy[0] - 0.5).abs() < 1e-9);
/// # Ok::<(), parasdm::Error>(())
/// ```
pub struct ConstrainedSolver<'m> {
    soft: SoftSolver<'m>,
    policy: ConstrainedPolicySolver,
    /// The constraints as given: re-compiled when parameter-dependent transitions move
    /// (a capacity's coefficients are inflow probabilities).
    constraints: Vec<Constraint>,
    warm: Option<Vec<f64>>,
    /// The last solution while it is at the present β and parameters.
    solution: Option<ConstrainedSolution>,
}

impl std::fmt::Debug for ConstrainedSolver<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ConstrainedSolver")
            .field("soft", &self.soft)
            .field("policy", &self.policy)
            .finish()
    }
}

impl<'m> ConstrainedSolver<'m> {
    /// Compiles `model`, checks β and the settings, and compiles and checks the constraints
    /// (see [`ConstrainedPolicySolver::new`]).
    pub fn new(
        model: &'m dyn ParaSdm,
        constraints: &[Constraint],
        beta: f64,
        settings: ConstrainedSettings,
    ) -> Result<Self> {
        let soft = SoftSolver::new(model, beta, settings.soft)?;
        let policy = ConstrainedPolicySolver::new(soft.model(), constraints, settings.policy)?;
        Ok(Self {
            soft,
            policy,
            constraints: constraints.to_vec(),
            warm: None,
            solution: None,
        })
    }

    /// The compiled model.
    pub fn model(&self) -> &CompiledModel<'m> {
        self.soft.model()
    }

    /// The present inverse temperature β.
    pub fn beta(&self) -> f64 {
        self.soft.beta()
    }

    /// The settings: the soft solver's and the policy solver's.
    pub fn settings(&self) -> ConstrainedSettings {
        ConstrainedSettings {
            soft: *self.soft.settings(),
            policy: *self.policy.settings(),
        }
    }

    /// The underlying soft solver, mutably (policy evaluations of the constrained policy and
    /// of deterministic routes).
    pub(crate) fn soft_solver_mut(&mut self) -> &mut SoftSolver<'m> {
        &mut self.soft
    }

    /// The constrained-policy solver (feasibility margin, settings).
    pub fn policy_solver(&self) -> &ConstrainedPolicySolver {
        &self.policy
    }

    /// Changes β; drops the solution, whose values and prices warm-start the next solve.
    pub fn set_beta(&mut self, beta: f64) -> Result<()> {
        self.solution = None;
        self.soft.set_beta(beta)
    }

    /// Moves the parameters (re-evaluating costs); drops the solution, the next solve
    /// warm-starts.
    ///
    /// Where transitions depend on the parameters, the constraints are compiled (and their
    /// feasibility checked) again at the new probabilities.
    pub fn set_parameters(&mut self, params: &Parameters) -> Result<()> {
        self.solution = None;
        if !self.soft.model().transitions_depend_on_parameters() {
            return self.soft.set_parameters(params);
        }
        let previous = self.soft.model().parameters().clone();
        self.soft.set_parameters(params)?;
        let settings = *self.policy.settings();
        match ConstrainedPolicySolver::new(self.soft.model(), &self.constraints, settings) {
            Ok(policy) => {
                self.policy = policy;
                Ok(())
            }
            Err(e) => {
                self.soft.set_parameters(&previous)?;
                Err(e)
            }
        }
    }

    /// Replaces the policy settings (route, tolerances); drops the solution.
    pub fn set_policy_settings(&mut self, settings: PolicySettings) -> Result<()> {
        self.solution = None;
        self.policy.set_settings(settings)
    }

    /// The last solution, if it is at the present β, parameters and settings (else
    /// [`Error::NoSolution`]).
    pub fn solution(&self) -> Result<&ConstrainedSolution> {
        self.solution.as_ref().ok_or(Error::NoSolution)
    }

    /// Forgets the warm start (values and prices).
    pub fn clear_warm_start(&mut self) {
        self.warm = None;
        self.policy.clear_warm_start();
    }

    /// Solves for the constrained fixed point at the current β and parameters. The solver
    /// keeps the solution: [`gradient`](Self::gradient), [`occupancy`](Self::occupancy) and
    /// [`hard_evaluation`](Self::hard_evaluation) are taken at it, until a change of β,
    /// parameters or policy settings drops it (a failed solve leaves none).
    pub fn solve(&mut self) -> Result<&ConstrainedSolution> {
        self.solution = None;
        let solution = self.fixed_point()?;
        Ok(self.solution.insert(solution))
    }

    /// The constrained fixed point by Anderson-accelerated outer iterations (module docs).
    fn fixed_point(&mut self) -> Result<ConstrainedSolution> {
        // a failed solve (e.g. a trial point past a critical β) keeps the last warm start
        let mut v = match &self.warm {
            Some(w) => w.clone(),
            None => {
                self.soft.clear_warm_start();
                self.soft.solve()?.fixed_point.values.clone()
            }
        };
        let settings = *self.soft.settings();
        let beta = self.soft.beta();
        let model = self.soft.model();
        let (n, rows) = (model.num_states(), model.num_rows());
        let t = Temperature::new(model.gamma(), beta);
        let mut lambda = vec![0.0; rows];
        let mut tv = vec![0.0; n];
        let mut rhs = vec![0.0; n];
        let mut next = vec![0.0; n];
        let mut policy = vec![0.0; rows];
        let (mut best, mut stalled, mut policy_iterations) = (f64::INFINITY, 0, 0);
        let mut damping = 1.0f64;
        let mut memory: Option<(Vec<f64>, Vec<f64>)> = None;
        // where a stalled secant restarts
        let start = v.clone();
        let mut secant = true;
        for it in 1..=settings.max_iterations {
            let (model, evaluator) = self.soft.model_and_evaluator()?;
            bellman::soft_backup(model, t, &v, &mut tv, &mut lambda, settings.parallel);
            let stats = self.policy.solve_log(model, &lambda, beta)?;
            policy_iterations += stats.iterations + stats.polish_iterations;
            let log_mu = self.policy.log_policy();
            for (s, rhs_s) in rhs.iter_mut().enumerate() {
                let mut r_mu = 0.0;
                for r in model.rows(s) {
                    let mu = log_mu[r].exp();
                    policy[r] = mu;
                    if mu > 0.0 {
                        r_mu += mu
                            * (model.row_cost(r)
                                + t.gamma_over_beta * (model.row_plogp(r) + log_mu[r]));
                    }
                }
                *rhs_s = r_mu;
            }
            let tol = linear_tolerance(settings.tolerance, model.gamma(), &rhs);
            next.copy_from_slice(&v);
            evaluator.assemble(model, &policy)?;
            evaluator
                .solve(&rhs, &mut next, false, tol)
                .map_err(|e| critical(e, model, beta, &next))?;
            let residual = next
                .iter()
                .zip(&v)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            // relative, as the soft solver's: ‖F(V) - V‖_∞ ≤ tolerance · max(1, ‖F(V)‖_∞)
            let threshold = settings.tolerance * next.iter().fold(1.0f64, |m, x| m.max(x.abs()));
            if residual <= threshold {
                let free_energy = next.iter().zip(model.weights()).map(|(v, w)| v * w).sum();
                let solution = ConstrainedSolution {
                    prices: self.policy.prices(t.gamma_over_beta),
                    loads: self.policy.loads(&policy),
                    fixed_point: FixedPoint {
                        beta,
                        values: next.clone(),
                        lambda,
                        policy,
                        free_energy,
                        iterations: it,
                        residual,
                    },
                    policy_iterations,
                    route: self.policy.settings().route,
                };
                self.warm = Some(next);
                return Ok(solution);
            }
            // Anderson(1) on g(V) = F(V) - V: V ← (1-θ)F(V_k) + θF(V_{k-1}) with θ minimising
            // ‖(1-θ)g_k + θg_{k-1}‖₂, a secant step that is exact for one dominant linear mode
            // (the coupled improvement makes the plain iteration oscillate along one); after a
            // blow-up the secant is dropped for a damped plain step. A secant that stalls can
            // have been drawn towards a region without a fixed point (at γ = 1, where the
            // constraints push flow into a cycle, F(V) - V keeps a positive floor along it):
            // the iteration then restarts from its start with plain steps of fixed damping.
            if residual < best {
                if secant {
                    damping = (2.0 * damping).min(1.0);
                }
                (best, stalled) = (residual, 0);
            } else {
                stalled += 1;
            }
            if stalled >= STALL_STEPS && secant && it < settings.max_iterations {
                (secant, stalled, best, memory) = (false, 0, f64::INFINITY, None);
                damping = RESTART_DAMPING;
                v.copy_from_slice(&start);
                continue;
            }
            if stalled >= STALL_STEPS || it == settings.max_iterations {
                return Err(Error::NotConverged {
                    method: "constrained policy iteration",
                    iterations: it,
                    residual,
                    tolerance: settings.tolerance,
                });
            }
            if secant && residual > BLOWUP * best {
                memory = None;
                damping = (0.5 * damping).max(MIN_DAMPING);
            }
            let g: Vec<f64> = next.iter().zip(&v).map(|(f, x)| f - x).collect();
            let theta = memory.as_ref().filter(|_| secant).and_then(
                |(_, g_prev): &(Vec<f64>, Vec<f64>)| {
                    let (mut num, mut den) = (0.0, 0.0);
                    for (a, b) in g.iter().zip(g_prev) {
                        num += a * (a - b);
                        den += (a - b) * (a - b);
                    }
                    (den > 0.0).then(|| (num / den).clamp(-MAX_EXTRAPOLATION, 1.0))
                },
            );
            match (theta, &memory) {
                (Some(theta), Some((f_prev, _))) => v
                    .iter_mut()
                    .zip(next.iter().zip(f_prev))
                    .for_each(|(x, (f, fp))| *x = (1.0 - theta) * f + theta * fp),
                _ => v.iter_mut().zip(&g).for_each(|(x, d)| *x += damping * d),
            }
            memory = Some((next.clone(), g));
        }
        Err(Error::InvalidSetting {
            name: "max_iterations",
            reason: "must be at least 1".into(),
        })
    }

    /// The discounted state occupancy `w = (I - γP_μ)⁻ᵀ ρ` of the solution's constrained
    /// policy μ (the flows `w(s) μ(a|s) p(s'|s,a)` of the centroid update).
    pub fn occupancy(&mut self) -> Result<Vec<f64>> {
        let sol = self.solution.as_ref().ok_or(Error::NoSolution)?;
        self.soft
            .occupancy_at(&sol.fixed_point.policy, &sol.fixed_point.values)
    }

    /// The most probable action of the solution's constrained policy, `argmax_a μ(a|s)` (the
    /// arg-min of the price-shifted costs `Λ + Σ_j λ_j g_j` at coupled states, of `Λ`
    /// elsewhere), and its exact (hard) cost: the β → ∞ limit of the constrained policy
    /// where that limit is deterministic.
    pub fn hard_evaluation(&mut self) -> Result<HardEvaluation> {
        let sol = self.solution.take().ok_or(Error::NoSolution)?;
        let hard = self.hard_evaluation_at(&sol);
        self.solution = Some(sol);
        hard
    }

    /// [`hard_evaluation`](Self::hard_evaluation) of `sol`, a solution of this solver at its
    /// present parameters.
    pub(crate) fn hard_evaluation_at(
        &mut self,
        sol: &ConstrainedSolution,
    ) -> Result<HardEvaluation> {
        let tolerance = self.soft.settings().tolerance;
        let point = &sol.fixed_point;
        let scores: Vec<f64> = point.policy.iter().map(|mu| -mu).collect();
        let (model, evaluator) = self.soft.model_and_evaluator()?;
        hard::evaluate_argmin(model, evaluator, &scores, &point.values, tolerance)
    }

    /// `∂𝒱/∂θ` at the constrained fixed point of the solution, by implicit differentiation of
    /// the fixed point (see the module docs): `|A| + 1` transposed solves with the
    /// factorization of `I - γ Σ_r ω_r p(·|r)`, where `A` is the set of constraints with a
    /// positive price and a tight row (strict complementarity is assumed: at a kink, where a
    /// price is 0 on a tight row, 𝒱 is not differentiable and this is one of its one-sided
    /// derivatives).
    pub fn gradient(&mut self) -> Result<Vec<f64>> {
        let sol = self.solution.take().ok_or(Error::NoSolution)?;
        let gradient = self.gradient_at(&sol);
        self.solution = Some(sol);
        gradient
    }

    /// [`gradient`](Self::gradient) at `sol`, a solution of this solver at its present β and
    /// parameters.
    pub(crate) fn gradient_at(&mut self, sol: &ConstrainedSolution) -> Result<Vec<f64>> {
        let beta = self.soft.beta();
        let tolerance = self.soft.settings().tolerance;
        let model = self.soft.model();
        let (n, rows) = (model.num_states(), model.num_rows());
        let tau = model.gamma() / beta;
        let gamma = model.gamma();
        let cm = self.policy.matrix();
        // active: a positive price on a tight row (an unpolished interior-point solution
        // leaves tiny positive prices on slack rows, which must not be differentiated as tight)
        let active: Vec<usize> = (0..cm.num_constraints())
            .filter(|&j| {
                let b = cm.bounds[j];
                sol.prices[j] > 0.0 && (sol.loads[j] - b).abs() <= ACTIVE_SLACK * (1.0 + b.abs())
            })
            .collect();
        let mu = &sol.fixed_point.policy;
        // K v = (1/τ) μ (v - Σ_s μ v) per coupled state, for v = q and v = g_j (j active)
        let mut q = vec![0.0; rows];
        let mut g = vec![vec![0.0; rows]; active.len()];
        for (l, &r) in cm.rows.iter().enumerate() {
            for (j, gj) in cm.row_entries(l) {
                let value = gj * cm.scale[j];
                q[r] += sol.prices[j] * value;
                if let Some(i) = active.iter().position(|&a| a == j) {
                    g[i][r] = value;
                }
            }
        }
        let apply_k = |v: &[f64]| -> Vec<f64> {
            let mut out = vec![0.0; rows];
            for i in 0..cm.num_states() {
                let local = cm.state_ptr[i]..cm.state_ptr[i + 1];
                let mean: f64 = local.clone().map(|l| mu[cm.rows[l]] * v[cm.rows[l]]).sum();
                for l in local {
                    let r = cm.rows[l];
                    out[r] = mu[r] * (v[r] - mean) / tau;
                }
            }
            out
        };
        let kq = apply_k(&q);
        let kg: Vec<Vec<f64>> = g.iter().map(|gj| apply_k(gj)).collect();
        // Rows that cannot move a load of their own leave the active set: a row whose coupled
        // states are all deterministic to rounding (`τ g_jᵀK g_j = Σ_s Var_{μ_s} g_j ≈ 0`, the
        // limit of large β), and a row whose `K g_j` lies in the span of rows kept before it
        // (e.g. two full UAVs sharing one undecided user): `G_A dμ = 0` then already implies
        // its own condition and `K G_Aᵀ dλ` spans the same directions, so dμ and dV are
        // unchanged while the price block stays regular. Greedy Cholesky on `G_A K G_Aᵀ`.
        let (active, g, kg) = independent_rows(&active, g, kg, tau);
        let na = g.len();
        // A11 = I - γ Σ_r ω_r E_r, ω = μ + Kq
        let omega: Vec<f64> = mu.iter().zip(&kq).map(|(m, k)| m + k).collect();
        // A12[:, j] = -S diag(q) K g_j ; A21[j, :] = -γ (K g_j)ᵀ E ; A22 = -G_A K G_Aᵀ
        let mut a12 = vec![vec![0.0; n]; na];
        let mut a21 = vec![vec![0.0; n]; na];
        let mut a22 = vec![0.0; na * na];
        for i in 0..na {
            for r in 0..rows {
                let k = kg[i][r];
                if k == 0.0 {
                    continue;
                }
                a12[i][model.row_state(r)] -= q[r] * k;
                for e in model.entries(r) {
                    a21[i][model.successor(e)] -= gamma * k * model.probability(e);
                }
                for (row, gj) in g.iter().enumerate() {
                    a22[row * na + i] -= gj[r] * k;
                }
            }
        }
        let rho = model.weights().to_vec();
        let tol = linear_tolerance(tolerance, gamma, &rho);
        let (model, evaluator) = self.soft.model_and_evaluator()?;
        evaluator.assemble(model, &omega)?;
        let mut w0 = rho.clone();
        evaluator
            .solve(&rho, &mut w0, true, tol)
            .map_err(|e| critical(e, model, beta, &sol.fixed_point.values))?;
        let mut y_cols = Vec::with_capacity(na);
        for row in &a21 {
            let mut y = row.clone();
            evaluator
                .solve(row, &mut y, true, tol)
                .map_err(|e| critical(e, model, beta, &sol.fixed_point.values))?;
            y_cols.push(y);
        }
        // Schur complement: (A22ᵀ - A12ᵀ A11⁻ᵀ A21ᵀ) y = -A12ᵀ A11⁻ᵀ ρ
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let mut schur = vec![0.0; na * na];
        let mut y = vec![0.0; na];
        for i in 0..na {
            for j in 0..na {
                schur[i * na + j] = a22[j * na + i] - dot(&a12[i], &y_cols[j]);
            }
            y[i] = -dot(&a12[i], &w0);
        }
        if !solve_dense(&schur, na, &mut y) {
            return Err(Error::LinearSolve {
                reason: "the price block of the constrained fixed point is singular \
                         (degenerate active set)"
                    .into(),
            });
        }
        // w = A11⁻ᵀ (ρ - A21ᵀ y)
        let mut w = w0;
        for (yc, yi) in y_cols.iter().zip(&y) {
            w.iter_mut().zip(yc).for_each(|(a, b)| *a -= yi * b);
        }
        let weight: Vec<f64> = (0..rows)
            .map(|r| {
                let mut x = w[model.row_state(r)] * omega[r];
                for (kgj, yj) in kg.iter().zip(&y) {
                    x += yj * kgj[r];
                }
                x
            })
            .collect();
        // where p moves with θ, so do the capacities' coefficients g_j(r) = p(t_j|r): their
        // factor in entry (r, t) is Σ_{j caps t} [(weight_r - w_s μ_r) λ_j - μ_r y_j]
        let mut capacities_of: Vec<Vec<(f64, f64)>> = vec![Vec::new(); n];
        for (j, c) in self.constraints.iter().enumerate() {
            if let Constraint::Capacity { state, .. } = *c {
                let y_j = active.iter().position(|&a| a == j).map_or(0.0, |i| y[i]);
                capacities_of[state].push((sol.prices[j], y_j));
            }
        }
        let capacity_terms = |r: usize, k: usize| -> f64 {
            let coefficients = &capacities_of[model.successor(k)];
            if coefficients.is_empty() {
                return 0.0;
            }
            let price_weight = weight[r] - w[model.row_state(r)] * mu[r];
            coefficients
                .iter()
                .map(|&(price, y_j)| price_weight * price - mu[r] * y_j)
                .sum()
        };
        let layout = model.parameters();
        let mut grad = vec![0.0; layout.len()];
        // the capacity terms act through ∂p only: none where the terms apply
        if model.squared_distance_gradient(|r| weight[r], &mut grad)? {
            return Ok(grad);
        }
        let mut sink = CostGradient::accumulate(layout, &mut grad);
        let terms = TransitionTerms {
            values: &sol.fixed_point.values,
            gamma_over_beta: tau,
            extra: Some(&capacity_terms),
        };
        model.for_each_bellman_gradient(&mut sink, |r| weight[r], |_, _| {}, terms)?;
        Ok(grad)
    }
}

/// The rows `g_j` (with `K g_j`) kept by [`ConstrainedSolver::gradient`]: in order, each
/// whose `K`-norm left after projecting out the rows kept before it is a fair fraction of
/// its own and not rounding (`τ · residual > DETERMINISTIC_VARIANCE ‖g_j‖²`).
fn independent_rows(
    active: &[usize],
    g: Vec<Vec<f64>>,
    kg: Vec<Vec<f64>>,
    tau: f64,
) -> (Vec<usize>, Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    // the Cholesky factor rows of the kept rows' Gram matrix, against every candidate
    let mut factor: Vec<Vec<f64>> = Vec::new();
    let mut keep = Vec::new();
    for (i, (gi, kgi)) in g.iter().zip(&kg).enumerate() {
        let diag = dot(gi, kgi);
        let column: Vec<f64> = keep.iter().map(|&j: &usize| dot(&g[j], kgi)).collect();
        // forward substitution L l = column
        let mut l = Vec::with_capacity(keep.len());
        for (k, row) in factor.iter().enumerate() {
            let s: f64 = row.iter().zip(&l).map(|(a, b)| a * b).sum();
            l.push((column[k] - s) / row[k]);
        }
        let residual = diag - l.iter().map(|x| x * x).sum::<f64>();
        let size = dot(gi, gi);
        if residual * tau > DETERMINISTIC_VARIANCE * size && residual > INDEPENDENT * diag {
            l.push(residual.sqrt());
            factor.push(l);
            keep.push(i);
        }
    }
    let mut flags = vec![false; g.len()];
    keep.iter().for_each(|&i| flags[i] = true);
    let (g, kg) = g
        .into_iter()
        .zip(kg)
        .zip(&flags)
        .filter_map(|(pair, &kept)| kept.then_some(pair))
        .unzip();
    (keep.iter().map(|&i| active[i]).collect(), g, kg)
}

/// With γ = 1 a singular policy-evaluation system means the constrained policy never
/// terminates from some state (a relay cycle whose path entropy is unbounded): the free
/// energy has no finite value there, [`Error::Divergence`] (which annealing and the simulator
/// back off from), naming the first non-finite entry of `values`.
///
/// The cause is the model's own when it has one at every β (overflow, a loop of non-positive
/// cost), else the capacity limits.
fn critical(e: Error, model: &CompiledModel, beta: f64, values: &[f64]) -> Error {
    match e {
        Error::LinearSolve { .. } if model.gamma() == 1.0 => {
            let state = values.iter().position(|x| !x.is_finite()).unwrap_or(0);
            let cause = match divergence_cause(model) {
                DivergenceCause::Entropy => DivergenceCause::Constraints,
                cause => cause,
            };
            Error::Divergence {
                beta,
                state,
                value: values.get(state).copied().unwrap_or(f64::NEG_INFINITY),
                cause,
            }
        }
        e => e,
    }
}

/// Solves the dense `n × n` system `a x = b` (row-major `a`), `x` into `b`, by faer's LU
/// factorization with partial pivoting `P a = L U`; `false` if `a` is numerically singular (a
/// pivot `|U_ii|` at most `1e-14` times the largest entry of its row of `U`, or a solution
/// that is not finite).
fn solve_dense(a: &[f64], n: usize, b: &mut [f64]) -> bool {
    let lu = MatRef::from_row_major_slice(a, n, n).partial_piv_lu();
    let u = lu.U();
    let singular = (0..n).any(|i| {
        let scale = (i..n).map(|j| u[(i, j)].abs()).fold(0.0, f64::max);
        let pivot = u[(i, i)].abs();
        pivot.is_nan() || pivot <= 1e-14 * scale
    });
    if singular {
        return false;
    }
    lu.solve_in_place(ColMut::from_slice_mut(b));
    b.iter().all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::random::{RandomModel, RandomModelSpec};

    /// The envelope gradient: `Σ_s w(s) Σ_a μ Σ_s' p ∂c/∂θ` with `(I - γP_μ)ᵀ w = ρ`, μ held
    /// fixed (what the unconstrained engine uses).
    fn envelope(solver: &mut ConstrainedSolver, sol: &ConstrainedSolution) -> Vec<f64> {
        let (model, evaluator) = solver.soft.model_and_evaluator().unwrap();
        evaluator.assemble(model, &sol.fixed_point.policy).unwrap();
        let rho = model.weights().to_vec();
        let mut w = rho.clone();
        evaluator.solve(&rho, &mut w, true, 1e-14).unwrap();
        let layout = model.parameters();
        let mut grad = vec![0.0; layout.len()];
        let mut sink = CostGradient::accumulate(layout, &mut grad);
        model
            .for_each_cost_gradient(
                &mut sink,
                |r| w[model.row_state(r)] * sol.fixed_point.policy[r],
                |_, _| {},
            )
            .unwrap();
        grad
    }

    #[test]
    fn envelope_fails_where_the_exact_gradient_holds() {
        let model = RandomModel::new(RandomModelSpec {
            states: 12,
            actions_per_state: 3,
            actions: 4,
            successors_per_row: 2,
            terminal_states: 2,
            discount: 0.9,
            seed: 11,
            ..Default::default()
        });
        let beta = 6.0;
        let settings = ConstrainedSettings {
            soft: SoftSettings {
                tolerance: 1e-11,
                ..Default::default()
            },
            ..Default::default()
        };
        // cap the two busiest states at 60% of their unconstrained inflow
        let mut soft = SoftSolver::new(&model, beta, settings.soft).unwrap();
        let free = soft.solve().unwrap().clone();
        let compiled = soft.model();
        let mut inflow = vec![0.0; compiled.num_states()];
        for r in 0..compiled.num_rows() {
            for k in compiled.entries(r) {
                inflow[compiled.successor(k)] +=
                    free.fixed_point.policy[r] * compiled.probability(k);
            }
        }
        let mut busy: Vec<usize> = (0..compiled.num_states())
            .filter(|&s| !compiled.is_terminal(s))
            .collect();
        busy.sort_by(|a, b| inflow[*b].total_cmp(&inflow[*a]));
        let caps: Vec<Constraint> = busy[..2]
            .iter()
            .map(|&s| Constraint::Capacity {
                state: s,
                capacity: 0.6 * inflow[s],
            })
            .collect();
        let mut solver = ConstrainedSolver::new(&model, &caps, beta, settings).unwrap();
        let sol = solver.solve().unwrap().clone();
        assert!(sol.prices.iter().all(|&p| p > 0.0), "{:?}", sol.prices);
        let exact = solver.gradient().unwrap();
        let env = envelope(&mut solver, &sol);
        let base = model.parameters();
        let h = 1e-5;
        let (mut exact_err, mut env_err, mut scale) = (0.0f64, 0.0f64, 1.0f64);
        for theta in 0..base.len() {
            let mut f = [0.0; 2];
            for (i, sign) in [1.0, -1.0].into_iter().enumerate() {
                let mut p = base.clone();
                p.as_mut_slice()[theta] += sign * h;
                solver.set_parameters(&p).unwrap();
                f[i] = solver.solve().unwrap().fixed_point.free_energy;
            }
            let fd = (f[0] - f[1]) / (2.0 * h);
            scale = scale.max(fd.abs());
            exact_err = exact_err.max((exact[theta] - fd).abs());
            env_err = env_err.max((env[theta] - fd).abs());
        }
        assert!(
            exact_err <= 1e-6 * scale,
            "exact gradient off by {exact_err:e}"
        );
        assert!(
            env_err >= 1e-3 * scale,
            "envelope unexpectedly exact ({env_err:e})"
        );
    }
}
