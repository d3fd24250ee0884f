//! The soft Bellman solver: value iteration and soft policy iteration (MATH.md §2).
//!
//! Both find the fixed point of the soft Bellman operator `T` (see [`crate::bellman`]-level
//! docs in [`CompiledModel`]):
//!
//! * **value iteration** repeats `V ← T(V)` (a γ-contraction; rate γ);
//! * **soft policy iteration** (Newton's method on `V = T(V)`) alternates the Gibbs policy
//!   `μ ← Gibbs(Λ(V))` with the exact evaluation `(I - γ P_μ) V = r_μ`,
//!   `r_μ(s) = Σ_a μ(a|s) [Σ_{s'} p (c + (γ/β) log p) + (γ/β) log μ(a|s)]`,
//!   converging in a handful of steps.
//!
//! Both stop when the Bellman residual `‖T(V) - V‖_∞` is at most the tolerance and report
//! `T(V)`, `Λ(V)` and the Gibbs policy of `Λ(V)`. A solver keeps its last solution and warm-
//! starts the next [`solve`](SoftSolver::solve) from it (after a change of β or parameters).

use crate::bellman::{self, Temperature};
use crate::compiled::CompiledModel;
use crate::error::{Error, Result};
use crate::evaluation::{LinearSolver, LinearSolverChoice, PolicyEvaluator};
use crate::model::ParaSdm;
use crate::params::Parameters;

/// Which fixed-point method [`SoftSolver`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Method {
    /// Soft policy iteration, falling back to value iteration if a linear solve fails.
    #[default]
    Auto,
    /// `V ← T(V)` until the residual is small.
    ValueIteration,
    /// Newton's method: Gibbs improvement plus exact evaluation.
    PolicyIteration,
}

impl Method {
    fn name(self) -> &'static str {
        match self {
            Method::Auto => "auto",
            Method::ValueIteration => "value iteration",
            Method::PolicyIteration => "policy iteration",
        }
    }
}

/// Settings of a [`SoftSolver`], with sane defaults.
///
/// ```
/// let settings = parasdm::SoftSettings { beta: 50.0, ..Default::default() };
/// assert_eq!(settings.tolerance, 1e-10);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftSettings {
    /// Inverse temperature β > 0 (β → ∞ recovers the hard MDP).
    pub beta: f64,
    /// Stop when `‖T(V) - V‖_∞ ≤ tolerance`.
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
    fn check(&self) -> Result<()> {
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

/// The soft fixed point at one β and one parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub struct SoftSolution {
    /// The β it was solved at.
    pub beta: f64,
    /// `V*(s)` (0 at terminal states).
    pub values: Vec<f64>,
    /// `Λ(s,a)` per row (see [`CompiledModel::rows`]).
    pub lambda: Vec<f64>,
    /// `μ*(a|s)` per row; each state's rows sum to 1.
    pub policy: Vec<f64>,
    /// `𝒱 = Σ_s ρ_s V*(s)`.
    pub free_energy: f64,
    /// Value-iteration sweeps or policy-iteration steps.
    pub iterations: usize,
    /// Bellman backups performed (equals `iterations` for value iteration).
    pub sweeps: usize,
    /// Krylov iterations spent in policy evaluation (0 with LU).
    pub linear_iterations: usize,
    /// Final `‖T(V) - V‖_∞`.
    pub residual: f64,
    /// The method that produced it.
    pub method: Method,
    /// The linear solver policy iteration used, if any.
    pub linear_solver: Option<LinearSolverChoice>,
}

/// Solves the soft Bellman equation of a model and keeps what the next solve can reuse:
/// the compiled model, the policy-evaluation pattern and factorization, work buffers and
/// the last solution (warm start).
///
/// ```
/// # use parasdm::{CostGradient, ParaSdm, Parameters, SoftSettings, SoftSolver};
/// # struct TwoRoutes;
/// # impl ParaSdm for TwoRoutes {
/// #     fn num_states(&self) -> usize { 2 }
/// #     fn num_actions(&self) -> usize { 2 }
/// #     fn discount(&self) -> f64 { 1.0 }
/// #     fn is_terminal(&self, s: usize) -> bool { s == 1 }
/// #     fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) { out.extend([0, 1]) }
/// #     fn transitions(&self, _s: usize, _a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) { out.push((1, 1.0)) }
/// #     fn cost(&self, _s: usize, a: usize, _n: usize, _p: &Parameters) -> f64 { [1.0, 2.0][a] }
/// #     fn cost_gradient(&self, _: usize, _: usize, _: usize, _: &Parameters, _: &mut CostGradient) {}
/// # }
/// // two one-hop routes of cost 1 and 2: V = -(1/β) log(e^{-β} + e^{-2β})
/// let mut solver = SoftSolver::new(&TwoRoutes, SoftSettings { beta: 2.0, ..Default::default() })?;
/// let sol = solver.solve()?;
/// let exact = -((-2.0f64).exp() + (-4.0f64).exp()).ln() / 2.0;
/// assert!((sol.values[0] - exact).abs() < 1e-12);
/// assert!((sol.policy[0] + sol.policy[1] - 1.0).abs() < 1e-15);
/// # Ok::<(), parasdm::Error>(())
/// ```
pub struct SoftSolver<'m> {
    model: CompiledModel<'m>,
    settings: SoftSettings,
    evaluator: Option<PolicyEvaluator>,
    warm: Option<Vec<f64>>,
    v: Vec<f64>,
    tv: Vec<f64>,
    lambda: Vec<f64>,
    policy: Vec<f64>,
    rhs: Vec<f64>,
    checkpoint: Vec<f64>,
}

impl std::fmt::Debug for SoftSolver<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SoftSolver")
            .field("model", &self.model)
            .field("settings", &self.settings)
            .finish()
    }
}

/// Sweeps between two divergence checks of value iteration at γ = 1.
const DRIFT_WINDOW: usize = 200;
/// Policy-iteration steps without a smaller residual before the solver gives up.
const STALL_STEPS: usize = 8;

impl<'m> SoftSolver<'m> {
    /// Compiles `model` and checks `settings`.
    pub fn new(model: &'m dyn ParaSdm, settings: SoftSettings) -> Result<Self> {
        Self::from_compiled(CompiledModel::new(model)?, settings)
    }

    /// Wraps an already compiled model.
    pub fn from_compiled(model: CompiledModel<'m>, settings: SoftSettings) -> Result<Self> {
        settings.check()?;
        let (n, rows) = (model.num_states(), model.num_rows());
        Ok(Self {
            model,
            settings,
            evaluator: None,
            warm: None,
            v: vec![0.0; n],
            tv: vec![0.0; n],
            lambda: vec![0.0; rows],
            policy: vec![0.0; rows],
            rhs: vec![0.0; n],
            checkpoint: Vec::new(),
        })
    }

    /// The compiled model.
    pub fn model(&self) -> &CompiledModel<'m> {
        &self.model
    }

    /// Current settings.
    pub fn settings(&self) -> &SoftSettings {
        &self.settings
    }

    /// Changes β (the next solve warm-starts from the last solution).
    pub fn set_beta(&mut self, beta: f64) -> Result<()> {
        let settings = SoftSettings {
            beta,
            ..self.settings
        };
        settings.check()?;
        self.settings = settings;
        Ok(())
    }

    /// Replaces the settings, keeping the warm start and factorization when possible.
    pub fn set_settings(&mut self, settings: SoftSettings) -> Result<()> {
        settings.check()?;
        if settings.linear_solver != self.settings.linear_solver {
            self.evaluator = None;
        }
        self.settings = settings;
        Ok(())
    }

    /// Moves the parameters (re-evaluating costs only) and keeps the warm start.
    pub fn set_parameters(&mut self, params: &Parameters) -> Result<()> {
        self.model.set_parameters(params)
    }

    /// Sets the values the next solve starts from (e.g. a Taylor prediction).
    pub fn set_warm_start(&mut self, values: &[f64]) -> Result<()> {
        if values.len() != self.model.num_states() || values.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidSetting {
                name: "warm start",
                reason: format!("needs {} finite values", self.model.num_states()),
            });
        }
        self.warm = Some(values.to_vec());
        Ok(())
    }

    /// Forgets the warm start: the next solve starts from `V = 0`.
    pub fn clear_warm_start(&mut self) {
        self.warm = None;
    }

    /// The compiled model and the policy evaluator (created on first use).
    pub(crate) fn model_and_evaluator(
        &mut self,
    ) -> Result<(&CompiledModel<'m>, &mut PolicyEvaluator)> {
        let evaluator = match &mut self.evaluator {
            Some(e) => e,
            slot => slot.insert(PolicyEvaluator::new(
                &self.model,
                self.settings.linear_solver,
            )?),
        };
        Ok((&self.model, evaluator))
    }

    fn temperature(&self) -> Temperature {
        Temperature::new(self.model.gamma(), self.settings.beta)
    }

    /// |V| beyond this means the free energy ran away (γ = 1 only; bounded otherwise).
    fn runaway_bound(&self) -> f64 {
        let t = self.temperature();
        let n = self.model.num_states() as f64;
        let max_cost = (0..self.model.num_rows())
            .map(|r| self.model.row_cost(r).abs() - t.gamma_over_beta * self.model.row_plogp(r))
            .fold(0.0, f64::max);
        let max_actions = (0..self.model.num_states())
            .map(|s| self.model.rows(s).len())
            .max()
            .unwrap_or(1) as f64;
        1e6 * (1.0 + n * (max_cost + t.gamma_over_beta * max_actions.ln()))
    }

    fn divergence(&self, v: &[f64]) -> Error {
        let (state, value) = v
            .iter()
            .enumerate()
            .fold((0, f64::INFINITY), |(bs, bv), (s, &x)| {
                if !(x >= bv) {
                    (s, x)
                } else {
                    (bs, bv)
                }
            });
        Error::Divergence {
            beta: self.settings.beta,
            state,
            value,
        }
    }

    /// Whether `v` ran away: a non-finite value, or |V| past the bound (γ = 1).
    fn ran_away(&self, v: &[f64], bound: f64) -> bool {
        v.iter().any(|x| !x.is_finite() || x.abs() > bound)
    }

    /// Solves for the soft fixed point at the current β and parameters.
    pub fn solve(&mut self) -> Result<SoftSolution> {
        let n = self.model.num_states();
        match self.warm.take() {
            Some(w) => self.v.copy_from_slice(&w),
            None => self.v.iter_mut().for_each(|x| *x = 0.0),
        }
        let result = match self.settings.method {
            Method::ValueIteration => self.value_iteration(0),
            Method::PolicyIteration => self.policy_iteration(),
            Method::Auto => match self.policy_iteration() {
                Err(Error::LinearSolve { .. }) => {
                    // restart from the last finite iterate with value iteration
                    if self.ran_away(&self.v, f64::INFINITY) {
                        self.v.iter_mut().for_each(|x| *x = 0.0);
                    }
                    self.value_iteration(0)
                }
                other => other,
            },
        };
        let mut solution = result?;
        debug_assert_eq!(solution.values.len(), n);
        solution.free_energy = solution
            .values
            .iter()
            .zip(self.model.weights())
            .map(|(v, w)| v * w)
            .sum();
        self.warm = Some(solution.values.clone());
        Ok(solution)
    }

    /// `tv = T(v)`, `lambda = Λ(v)`; returns the residual.
    fn backup(&mut self) -> f64 {
        let t = self.temperature();
        bellman::soft_backup(
            &self.model,
            t,
            &self.v,
            &mut self.tv,
            &mut self.lambda,
            self.settings.parallel,
        )
    }

    /// Packs `T(v)`, `Λ(v)` and the Gibbs policy into a solution.
    fn finish(
        &mut self,
        method: Method,
        iterations: usize,
        sweeps: usize,
        residual: f64,
        linear_iterations: usize,
    ) -> SoftSolution {
        let t = self.temperature();
        bellman::gibbs_log_policy(&self.model, t, &self.lambda, &self.tv, &mut self.policy);
        self.policy.iter_mut().for_each(|x| *x = x.exp());
        SoftSolution {
            beta: self.settings.beta,
            values: self.tv.clone(),
            lambda: self.lambda.clone(),
            policy: self.policy.clone(),
            free_energy: 0.0,
            iterations,
            sweeps,
            linear_iterations,
            residual,
            method,
            linear_solver: match method {
                Method::ValueIteration => None,
                _ => self.evaluator.as_ref().map(|e| e.choice()),
            },
        }
    }

    fn value_iteration(&mut self, prior_sweeps: usize) -> Result<SoftSolution> {
        let s = self.settings;
        let bound = self.runaway_bound();
        let undiscounted = self.model.gamma() == 1.0;
        let mut window_residual = f64::INFINITY;
        if undiscounted {
            self.checkpoint.clone_from(&self.v);
        }
        for it in 1..=s.max_iterations {
            let residual = self.backup();
            if self.ran_away(&self.tv, bound) {
                return Err(self.divergence(&self.tv));
            }
            if residual <= s.tolerance {
                return Ok(self.finish(Method::ValueIteration, it, prior_sweeps + it, residual, 0));
            }
            std::mem::swap(&mut self.v, &mut self.tv);
            if undiscounted && it % DRIFT_WINDOW == 0 {
                // a divergent γ = 1 iteration drifts down at a constant rate: the residual
                // stops shrinking while V keeps falling by about one residual per sweep
                let drift = self
                    .checkpoint
                    .iter()
                    .zip(&self.v)
                    .map(|(c, v)| c - v)
                    .fold(0.0, f64::max);
                if residual >= 0.9 * window_residual
                    && drift >= 0.5 * DRIFT_WINDOW as f64 * residual
                {
                    return Err(self.divergence(&self.v));
                }
                window_residual = residual;
                self.checkpoint.clone_from(&self.v);
            }
            if it == s.max_iterations {
                return Err(Error::NotConverged {
                    method: Method::ValueIteration.name(),
                    iterations: it,
                    residual,
                    tolerance: s.tolerance,
                });
            }
        }
        unreachable!("the loop returns at its last iteration")
    }

    fn policy_iteration(&mut self) -> Result<SoftSolution> {
        let s = self.settings;
        let t = self.temperature();
        let bound = self.runaway_bound();
        let undiscounted = self.model.gamma() == 1.0;
        let mut residual = self.backup();
        let mut sweeps = 1;
        let mut linear_iterations = 0;
        let (mut best, mut stalled) = (f64::INFINITY, 0);
        for it in 0..=s.max_iterations {
            if self.ran_away(&self.tv, bound) {
                return Err(self.divergence(&self.tv));
            }
            if residual <= s.tolerance {
                return Ok(self.finish(
                    Method::PolicyIteration,
                    it,
                    sweeps,
                    residual,
                    linear_iterations,
                ));
            }
            // Newton converges quadratically: steps that stop improving mean the tolerance is
            // below what rounding allows at this β (or, with γ = 1, that V is running away)
            if residual < best {
                (best, stalled) = (residual, 0);
            } else {
                stalled += 1;
            }
            if it == s.max_iterations || stalled >= STALL_STEPS {
                return Err(if undiscounted && residual > 1e3 * s.tolerance {
                    self.divergence(&self.tv)
                } else {
                    Error::NotConverged {
                        method: Method::PolicyIteration.name(),
                        iterations: it,
                        residual,
                        tolerance: s.tolerance,
                    }
                });
            }
            // improvement: μ = Gibbs(Λ(v)), with log μ exact
            bellman::gibbs_log_policy(&self.model, t, &self.lambda, &self.tv, &mut self.policy);
            for st in 0..self.model.num_states() {
                let mut r_mu = 0.0;
                for r in self.model.rows(st) {
                    let log_mu = self.policy[r];
                    let mu = log_mu.exp();
                    self.policy[r] = mu;
                    r_mu += mu
                        * (self.model.row_cost(r)
                            + t.gamma_over_beta * (self.model.row_plogp(r) + log_mu));
                }
                self.rhs[st] = r_mu;
            }
            // evaluation: (I - γ P_μ) v = r_μ, warm-started from T(v)
            let abs_tol = linear_tolerance(s.tolerance, self.model.gamma(), &self.rhs);
            self.v.copy_from_slice(&self.tv);
            let evaluated = {
                let evaluator = match &mut self.evaluator {
                    Some(e) => e,
                    slot => slot.insert(PolicyEvaluator::new(&self.model, s.linear_solver)?),
                };
                evaluator
                    .assemble(&self.model, &self.policy)
                    .and_then(|_| evaluator.solve(&self.rhs, &mut self.v, false, abs_tol))
            };
            match evaluated {
                Ok(k) => linear_iterations += k,
                Err(Error::LinearSolve { .. }) if undiscounted => {
                    return Err(self.divergence(&self.tv))
                }
                Err(e) => return Err(e),
            }
            if self.ran_away(&self.v, bound) {
                return Err(self.divergence(&self.v));
            }
            residual = self.backup();
            sweeps += 1;
        }
        unreachable!("the loop returns at its last iteration")
    }
}

/// Absolute ℓ2 target for a Krylov policy evaluation: well below the Bellman tolerance once
/// amplified by `‖(I - γP)⁻¹‖ ≤ 1/(1-γ)`, but not below what double precision can reach.
pub(crate) fn linear_tolerance(tolerance: f64, gamma: f64, rhs: &[f64]) -> f64 {
    let rhs_norm = rhs.iter().map(|x| x * x).sum::<f64>().sqrt();
    let amplification = (1.0 - gamma).max(1e-3);
    (1e-2 * tolerance * amplification).max(1e-15 * rhs_norm)
}
