//! The soft Bellman solver: value iteration and soft policy iteration (docs/math.md §2).
//!
//! Both find the fixed point of the soft Bellman operator `T` over a [`CompiledModel`]
//! (docs/math.md §2: `Λ = Σ p (c + (γ/β) log p + γV)`, `T(V) = -(γ/β) log Σ_a e^{-(β/γ)Λ}`):
//!
//! * **value iteration** repeats `V ← T(V)` (a γ-contraction; rate γ);
//! * **soft policy iteration** (Newton's method on `V = T(V)`) alternates the Gibbs policy
//!   `μ ← Gibbs(Λ(V))` with the exact evaluation `(I - γ P_μ) V = r_μ`,
//!   `r_μ(s) = Σ_a μ(a|s) [Σ_{s'} p (c + (γ/β) log p) + (γ/β) log μ(a|s)]`,
//!   converging in a handful of steps.
//!
//! Both stop when the Bellman residual `‖T(V) - V‖_∞` is at most the tolerance and report
//! `T(V)`, `Λ(V)` and the Gibbs policy of `Λ(V)`.
//!
//! With [`Decomposition::Auto`] (the default) a model whose support graph splits into
//! strongly connected components of moderate size is solved component by component in
//! reverse topological order (docs/math.md §10; the `components` module): level by level,
//! one exact vectorised backup per run of trivial components, soft policy iteration with a
//! dense LU per cyclic one; every linear solve at the solution (gradient, occupancy, hard
//! evaluation) then runs block by block.
//!
//! A solver keeps its last solution. Everything computed *at* a solution — the gradient
//! ([`SoftSolver::gradient`]), the occupancy, the directional derivative, the per-parameter
//! sensitivities and the hard evaluation — is computed at that kept solution, which is
//! therefore always one of this solver at its present β, parameters and settings:
//! [`set_beta`](SoftSolver::set_beta), [`set_parameters`](SoftSolver::set_parameters) and
//! [`set_settings`](SoftSolver::set_settings) drop it (those calls then fail with
//! [`Error::NoSolution`] until the next [`solve`](SoftSolver::solve)), while its values stay
//! the warm start of that next solve.

mod components;
mod flows;
mod settings;
mod solution;

pub use crate::engine::components::Decomposition;
pub use crate::engine::evaluation::{LinearSolver, LinearSolverChoice};
pub use crate::gradient::ParameterSensitivity;
pub(crate) use settings::check_beta;
pub use settings::{Method, SoftSettings};
pub use solution::{FixedPoint, SoftSolution};

use crate::engine::bellman::{self, Temperature};
use crate::engine::divergence::divergence_cause;
use crate::engine::evaluation::PolicyEvaluator;
use crate::engine::partition;
use crate::error::{DivergenceCause, Error, Result};
use crate::hard::{self, solve_hard_with, HardEvaluation, HardSettings};
use crate::model::compiled::CompiledModel;
use crate::model::params::Parameters;
use crate::model::ParaSdm;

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
/// let mut solver = SoftSolver::new(&TwoRoutes, 2.0, SoftSettings::default())?;
/// let sol = solver.solve()?;
/// let exact = -((-2.0f64).exp() + (-4.0f64).exp()).ln() / 2.0;
/// assert!((sol.fixed_point.values[0] - exact).abs() < 1e-12);
/// assert!((sol.fixed_point.policy[0] + sol.fixed_point.policy[1] - 1.0).abs() < 1e-15);
/// // the solver keeps the solution: the hard evaluation is of its arg-min policy (route 0)
/// assert!((solver.hard_evaluation()?.cost - 1.0).abs() < 1e-12);
/// // a new β drops it until the next solve
/// solver.set_beta(3.0)?;
/// assert!(matches!(solver.gradient(), Err(parasdm::Error::NoSolution)));
/// assert!(solver.solve()?.fixed_point.values[0] < 1.0);
/// # Ok::<(), parasdm::Error>(())
/// ```
pub struct SoftSolver<'m> {
    model: CompiledModel<'m>,
    beta: f64,
    settings: SoftSettings,
    evaluator: Option<PolicyEvaluator>,
    warm: Option<Vec<f64>>,
    /// The last solution while it is at the present β, parameters and settings.
    solution: Option<SoftSolution>,
    v: Vec<f64>,
    tv: Vec<f64>,
    lambda: Vec<f64>,
    policy: Vec<f64>,
    rhs: Vec<f64>,
    checkpoint: Vec<f64>,
    /// γ = 1 and one successor per row: existence is decided exactly ([`crate::engine::partition`]).
    exact_existence: bool,
    /// The current solve has proved that a finite fixed point exists.
    known_to_exist: bool,
    /// Scratch rows of the hard reference of the partition function by components.
    hard_rows: Vec<u32>,
    /// Whether a divergence names its cause ([`set_divergence_diagnosis`](Self::set_divergence_diagnosis)).
    diagnose: bool,
    /// The `Λ` and policy buffers of the last dropped solution, which the solver takes back
    /// as its working buffers instead of allocating (see
    /// [`take_work_buffers`](Self::take_work_buffers)).
    spare: (Vec<f64>, Vec<f64>),
    /// By components: the block factors of cyclic components at the solution's policy
    /// (those the solve computed, and those the occupancy added), dropped with it.
    block_factors: flows::BlockFactors,
    /// Per-thread buffers of the occupancy by components.
    flow_scratch: flows::FlowScratch,
}

impl std::fmt::Debug for SoftSolver<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SoftSolver")
            .field("model", &self.model)
            .field("beta", &self.beta)
            .field("settings", &self.settings)
            .finish()
    }
}

/// Sweeps between two divergence checks of value iteration at γ = 1.
const DRIFT_WINDOW: usize = 200;
/// Inexact-Newton forcing: an evaluation may stop at `FORCING · (1-γ) · ‖T(V) - V‖_∞`.
const FORCING: f64 = 0.1;
/// Expected steps to termination per state beyond which a γ = 1 solution counts as divergent.
const MAX_EXPECTED_STEPS: f64 = 1e4;
/// Policy-iteration steps without a smaller residual before the solver gives up.
const STALL_STEPS: usize = 8;
/// With γ < 1, policy-iteration steps without a smaller residual before the solve finishes by
/// value iteration from the best iterate.
const DISCOUNTED_STALL_STEPS: usize = 2;

impl<'m> SoftSolver<'m> {
    /// Compiles `model` and checks β and `settings`.
    pub fn new(model: &'m dyn ParaSdm, beta: f64, settings: SoftSettings) -> Result<Self> {
        Self::from_compiled(CompiledModel::new(model)?, beta, settings)
    }

    /// Wraps an already compiled model.
    pub fn from_compiled(
        model: CompiledModel<'m>,
        beta: f64,
        settings: SoftSettings,
    ) -> Result<Self> {
        check_beta(beta)?;
        settings.validate()?;
        let n = model.num_states();
        Ok(Self {
            beta,
            settings,
            evaluator: None,
            warm: None,
            solution: None,
            v: vec![0.0; n],
            tv: vec![0.0; n],
            lambda: Vec::new(),
            policy: Vec::new(),
            rhs: vec![0.0; n],
            checkpoint: Vec::new(),
            exact_existence: model.gamma() == 1.0 && partition::is_deterministic(&model),
            known_to_exist: false,
            hard_rows: Vec::new(),
            diagnose: true,
            spare: (Vec::new(), Vec::new()),
            block_factors: flows::BlockFactors::default(),
            flow_scratch: flows::FlowScratch::default(),
            model,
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

    /// The present inverse temperature β.
    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// Changes β; drops the solution, whose values warm-start the next solve.
    pub fn set_beta(&mut self, beta: f64) -> Result<()> {
        check_beta(beta)?;
        self.beta = beta;
        self.drop_solution();
        Ok(())
    }

    /// Replaces the settings, keeping the warm start and factorization when possible; drops
    /// the solution.
    pub fn set_settings(&mut self, settings: SoftSettings) -> Result<()> {
        settings.validate()?;
        if settings.linear_solver != self.settings.linear_solver
            || settings.decomposition != self.settings.decomposition
        {
            self.evaluator = None;
        }
        self.settings = settings;
        self.drop_solution();
        Ok(())
    }

    /// Moves the parameters (re-evaluating costs only) and keeps the warm start; drops the
    /// solution.
    pub fn set_parameters(&mut self, params: &Parameters) -> Result<()> {
        self.drop_solution();
        self.model.set_parameters(params)
    }

    /// Drops the solution, keeping its `Λ` and policy buffers for the next one.
    fn drop_solution(&mut self) {
        self.block_factors.clear();
        if let Some(solution) = self.solution.take() {
            let point = solution.fixed_point;
            self.spare = (point.lambda, point.policy);
        }
    }

    /// The last solution, if it is at the present β, parameters and settings (else
    /// [`Error::NoSolution`]).
    pub fn solution(&self) -> Result<&SoftSolution> {
        self.solution.as_ref().ok_or(Error::NoSolution)
    }

    /// The solution, consuming the solver (a one-off solve), or [`Error::NoSolution`].
    pub fn into_solution(self) -> Result<SoftSolution> {
        self.solution.ok_or(Error::NoSolution)
    }

    /// Runs `f` with the solver and its present solution (moved out for the call, so that `f`
    /// may use the solver mutably), or fails with [`Error::NoSolution`].
    pub(crate) fn with_solution<R>(
        &mut self,
        f: impl FnOnce(&mut Self, &SoftSolution) -> Result<R>,
    ) -> Result<R> {
        let solution = self.solution.take().ok_or(Error::NoSolution)?;
        let result = f(self, &solution);
        self.solution = Some(solution);
        result
    }

    /// Sets the values the next solve starts from (e.g. a Taylor prediction).
    pub fn set_warm_start(&mut self, values: &[f64]) -> Result<()> {
        self.model.check_values(values, "warm start")?;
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
        let evaluator = evaluator_in(&mut self.evaluator, &self.model, &self.settings)?;
        Ok((&self.model, evaluator))
    }

    fn temperature(&self) -> Temperature {
        Temperature::new(self.model.gamma(), self.beta)
    }

    /// |V| beyond this means the free energy ran away (γ = 1 only; bounded otherwise); at
    /// least `1e6`.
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

    /// The runaway error, naming the first non-finite state or else the largest |V|.
    fn divergence(&self, v: &[f64]) -> Error {
        let state = runaway_index(v);
        Error::Divergence {
            beta: self.beta,
            state,
            value: v[state],
            cause: self.divergence_cause(),
        }
    }

    /// Whether the solves' [`Error::Divergence`] name their cause (on by default). The
    /// diagnosis is a pass over the model; a caller that drops the divergences of a series
    /// of trial solves (the annealer's step halving near a critical β) turns it off for them,
    /// and their errors then say [`DivergenceCause::Entropy`] without looking.
    pub(crate) fn set_divergence_diagnosis(&mut self, on: bool) {
        self.diagnose = on;
    }

    /// The cause a divergence of the present model names ([`set_divergence_diagnosis`](Self::set_divergence_diagnosis)).
    fn divergence_cause(&self) -> DivergenceCause {
        if self.diagnose {
            divergence_cause(&self.model)
        } else {
            DivergenceCause::Entropy
        }
    }

    /// Whether `v` ran away: a non-finite value, or |V| past the bound (γ = 1).
    fn ran_away(&self, v: &[f64], bound: f64) -> bool {
        v.iter().any(|x| !x.is_finite() || x.abs() > bound)
    }

    /// Solves for the soft fixed point at the current β and parameters.
    ///
    /// Policy iteration starts from the warm start if there is one; otherwise (and whenever
    /// the warm start's Gibbs policy gives an ill-posed evaluation, as happens with γ = 1
    /// when it barely ever reaches a terminal state) from the value of the uniform policy,
    /// which is proper whenever the model is. If the free energy runs away from that proper
    /// start, it diverges. Value iteration is the last resort if a linear solve fails.
    ///
    /// The solver keeps the solution (see the module docs); a failed solve leaves none.
    pub fn solve(&mut self) -> Result<&SoftSolution> {
        self.drop_solution();
        self.take_work_buffers();
        let warm = self.warm.take();
        self.known_to_exist = false;
        let mut by_components = None;
        if self
            .settings
            .decomposition
            .by_components(&self.model, self.settings.linear_solver)
        {
            match self.solve_by_components(warm.as_deref()) {
                // Auto falls back to the whole model when a component's iteration fails
                Err(Error::NotConverged { .. } | Error::LinearSolve { .. })
                    if self.settings.decomposition == Decomposition::Auto => {}
                other => by_components = Some(other),
            }
        }
        let result = match by_components {
            Some(result) => result,
            None => {
                // (a failed attempt by components may have left factors of its policies)
                self.block_factors.clear();
                self.solve_whole_model(warm)
            }
        };
        let mut solution = result?;
        let point = &mut solution.fixed_point;
        point.free_energy = point
            .values
            .iter()
            .zip(self.model.weights())
            .map(|(v, w)| v * w)
            .sum();
        // finite values whose weighted sum leaves the range of doubles (costs near ±1e308)
        if !point.free_energy.is_finite() {
            return Err(self.divergence(&point.values));
        }
        self.warm = Some(point.values.clone());
        Ok(self.solution.insert(solution))
    }

    /// The occupancy `(I - γP_π)⁻ᵀ ρ` of the row policy `policy` at the present parameters
    /// (`values` are quoted if it is negative, [`occupancy_at`](Self::occupancy_at)): by
    /// components when the solver works by components (one pass over the rows, without the
    /// policy matrix; `at_solution` says that `policy` is the solution's, whose block
    /// factors it then reuses), else by the policy evaluator. Leaves the evaluator's matrix
    /// as it was or, on the whole-model route, at `policy`'s.
    pub(crate) fn flow_occupancy(
        &mut self,
        policy: &[f64],
        values: &[f64],
        at_solution: bool,
    ) -> Result<Vec<f64>> {
        if self.decomposition() == Decomposition::Components {
            self.occupancy_by_components(policy, values, at_solution)
        } else {
            self.occupancy_at(policy, values)
        }
    }

    /// The route [`solve`](Self::solve) takes with the present settings:
    /// [`Decomposition::Components`] or [`Decomposition::WholeModel`] (`Auto` resolved).
    pub fn decomposition(&self) -> Decomposition {
        if self
            .settings
            .decomposition
            .by_components(&self.model, self.settings.linear_solver)
        {
            Decomposition::Components
        } else {
            Decomposition::WholeModel
        }
    }

    /// The whole-model solve: the exact γ = 1 partition function when it applies, then the
    /// chosen method.
    fn solve_whole_model(&mut self, mut warm: Option<Vec<f64>>) -> Result<SoftSolution> {
        let mut exact = false;
        if self.exact_existence {
            // decides divergence exactly and hands both methods a start at the fixed point
            match self.partition_values(warm.as_deref()) {
                Ok(values) => (warm, exact, self.known_to_exist) = (Some(values), true, true),
                Err(Error::LinearSolve { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        match self.settings.method {
            Method::ValueIteration => {
                match &warm {
                    Some(w) => self.v.copy_from_slice(w),
                    None => self.v.fill(0.0),
                }
                self.value_iteration()
            }
            // from the exact fixed point Newton only polishes; if even that stalls (a nearly
            // critical, ill-conditioned β), no restart would do better
            Method::PolicyIteration | Method::Auto if exact => {
                if let Some(w) = &warm {
                    self.v.copy_from_slice(w);
                }
                self.policy_iteration()
            }
            Method::PolicyIteration | Method::Auto => {
                self.policy_iteration_with_restarts(warm.as_deref())
            }
        }
    }

    fn policy_iteration_with_restarts(&mut self, warm: Option<&[f64]>) -> Result<SoftSolution> {
        let undiscounted = self.model.gamma() == 1.0;
        // Newton from a start whose Gibbs policy barely terminates, or near a critical β, can
        // stall or meet a singular evaluation: such failures restart, they are not verdicts
        let restart = |e: &Error| match e {
            Error::LinearSolve { .. } => true,
            Error::NotConverged { .. } => undiscounted,
            _ => false,
        };
        if let Some(w) = warm {
            self.v.copy_from_slice(w);
            match self.policy_iteration() {
                Err(e) if restart(&e) || matches!(e, Error::Divergence { .. }) => {}
                other => return other,
            }
        }
        let started = if undiscounted {
            self.evaluate_uniform_policy()
        } else {
            self.v.fill(0.0);
            Ok(())
        };
        match started.and_then(|_| self.policy_iteration()) {
            Err(e) if restart(&e) => {
                self.v.fill(0.0);
                self.value_iteration()
            }
            other => other,
        }
    }

    /// Exact values of a deterministic γ = 1 model from its partition function. The scaling
    /// reference is the warm start when there is one (cheap, and well scaled after small
    /// changes), else, or if that overflows, the hard optimum (or zero if the hard problem has
    /// no proper optimum). In exact arithmetic the scaling changes nothing; in floating point
    /// only the hard reference (weights ≤ 1) is trusted to declare a divergence.
    fn partition_values(&mut self, warm: Option<&[f64]>) -> Result<Vec<f64>> {
        let beta = self.beta;
        let hard_settings = HardSettings {
            linear_solver: self.settings.linear_solver,
            parallel: self.settings.parallel,
            ..HardSettings::default()
        };
        let (model, evaluator) = self.model_and_evaluator()?;
        if let Some(h) = warm {
            // only a verdict under the well-scaled hard reference is trusted for divergence
            if let Ok(values) = partition::partition_values(model, evaluator, beta, h) {
                return Ok(values);
            }
        }
        let h = match solve_hard_with(model, Some(&mut *evaluator), &hard_settings) {
            Ok(hard) => hard.evaluation.values,
            Err(_) => vec![0.0; model.num_states()],
        };
        partition::partition_values(model, evaluator, beta, &h)
    }

    /// One soft Bellman backup `T(v)` at the current β and parameters (no iteration): the
    /// Taylor predictor's last step (docs/math.md §5).
    pub fn bellman_backup(&mut self, v: &[f64]) -> Result<Vec<f64>> {
        self.model.check_values(v, "values")?;
        self.v.copy_from_slice(v);
        self.backup();
        Ok(self.tv.clone())
    }

    /// The arg-min policy `π(s) = argmin_a Λ(s,a)` of the solution and its exact (hard) cost
    /// `(I - γ P_π) V_π = c_π` (no entropy terms).
    pub fn hard_evaluation(&mut self) -> Result<HardEvaluation> {
        self.with_solution(|solver, sol| solver.hard_evaluation_at(&sol.fixed_point))
    }

    /// [`hard_evaluation`](Self::hard_evaluation) of `sol`, a solution of this solver at its
    /// present parameters.
    pub(crate) fn hard_evaluation_at(&mut self, point: &FixedPoint) -> Result<HardEvaluation> {
        let tolerance = self.settings.tolerance;
        let (model, evaluator) = self.model_and_evaluator()?;
        hard::evaluate_argmin(model, evaluator, &point.lambda, &point.values, tolerance)
    }

    /// `v ← V_μ` for the uniform policy `μ(a|s) = 1/|A(s)|`.
    fn evaluate_uniform_policy(&mut self) -> Result<()> {
        self.take_work_buffers();
        for s in 0..self.model.num_states() {
            let rows = self.model.rows(s);
            let share = 1.0 / rows.len().max(1) as f64;
            for r in rows {
                self.policy[r] = share.ln();
            }
        }
        self.v.fill(0.0);
        self.evaluate_log_policy(0.0).map(|_| ())
    }

    /// Evaluates the policy whose logarithm is in `self.policy` (turned into μ in place):
    /// `(I - γ P_μ) v = r_μ`, warm-started from `v`. Returns Krylov iterations.
    ///
    /// The Krylov route stops at `‖r_μ - (I - γP_μ) v‖_∞ ≤ max(forcing, ε)`, `ε = 1e-2 (1-γ) ·
    /// tolerance · max(1, ‖v‖_∞)` (an error of at most 1e-2 of the stopping threshold; `1 - γ`
    /// floored at 1e-3): `forcing` is looser in early steps (inexact Newton: they need not be
    /// solved exactly).
    fn evaluate_log_policy(&mut self, forcing: f64) -> Result<usize> {
        let t = self.temperature();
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
        let scale = self.v.iter().fold(1.0f64, |m, x| m.max(x.abs()));
        let amplification = (1.0 - self.model.gamma()).max(1e-3);
        let max_tol = (1e-2 * amplification * self.settings.tolerance * scale).max(forcing);
        let evaluator = evaluator_in(&mut self.evaluator, &self.model, &self.settings)?;
        evaluator.assemble(&self.model, &self.policy)?;
        let iterations = evaluator.solve_max_norm(&self.rhs, &mut self.v, max_tol)?;
        if self.ran_away(&self.v, self.runaway_bound()) {
            return Err(self.divergence(&self.v));
        }
        Ok(iterations)
    }

    /// `tv = T(v)`, `lambda = Λ(v)`; returns the residual.
    fn backup(&mut self) -> f64 {
        self.take_work_buffers();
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

    #[cfg(any(test, feature = "test-helpers"))]
    /// One value-iteration sweep `V ← T(V)` of the solver's internal iterate, where
    ///
    /// `T(V)(s) = -(γ/β) log Σ_{a∈A(s)} exp(-(β/γ) Λ(s,a))`,
    /// `Λ(s,a) = Σ_{s'} p (c + (γ/β) log p) + γ Σ_{s'} p V(s')`,
    ///
    /// on all rayon threads when [`SoftSettings::parallel`] is set. Returns the residual
    /// `‖T(V) - V‖_∞`. The iterate is `V = 0` for a fresh solver (or what the last
    /// [`solve`](Self::solve) left); the warm start is not touched and nothing is checked for
    /// divergence. Meant for benchmarks of the soft backup (`benches/engine.rs`).
    pub fn sweep_once(&mut self) -> f64 {
        let residual = self.backup();
        std::mem::swap(&mut self.v, &mut self.tv);
        residual
    }

    /// The stopping threshold `tolerance · max(1, ‖T(V)‖_∞)`.
    fn threshold(&self) -> f64 {
        self.settings.tolerance * self.tv.iter().fold(1.0f64, |m, v| m.max(v.abs()))
    }

    /// Packs `T(v)`, `Λ(v)` and the Gibbs policy into a solution; with γ = 1 first checks
    /// that the policy terminates in a sane expected number of steps.
    fn finish(
        &mut self,
        method: Method,
        iterations: usize,
        sweeps: usize,
        residual: f64,
        linear_iterations: usize,
    ) -> Result<SoftSolution> {
        let t = self.temperature();
        bellman::gibbs_policy(&self.model, t, &self.lambda, &self.tv, &mut self.policy);
        if self.model.gamma() == 1.0 {
            self.check_terminates()?;
        }
        Ok(SoftSolution {
            fixed_point: self.fixed_point(iterations, residual),
            sweeps,
            linear_iterations,
            method,
            linear_solver: match method {
                Method::ValueIteration => None,
                _ => self.evaluator.as_ref().and_then(|e| e.choice()),
            },
        })
    }

    /// Gives the solver its working `Λ` and policy buffers, one entry per row, if it holds
    /// none: those of the last dropped solution (every solve writes both in full before
    /// reading them), else new ones.
    fn take_work_buffers(&mut self) {
        let rows = self.model.num_rows();
        if self.lambda.len() != rows || self.policy.len() != rows {
            (self.lambda, self.policy) = std::mem::take(&mut self.spare);
            self.lambda.resize(rows, 0.0);
            self.policy.resize(rows, 0.0);
        }
    }

    /// The fixed point `T(v)`, `Λ(v)` and the policy μ (not its logarithm) of the last
    /// backup; the free energy is filled in by [`solve`](Self::solve).
    ///
    /// The solution takes the solver's `Λ` and policy buffers, which the solver gets back
    /// when the solution is dropped ([`take_work_buffers`](Self::take_work_buffers)): one
    /// copy of each per row lives, not two.
    fn fixed_point(&mut self, iterations: usize, residual: f64) -> FixedPoint {
        FixedPoint {
            beta: self.beta,
            values: self.tv.clone(),
            lambda: std::mem::take(&mut self.lambda),
            policy: std::mem::take(&mut self.policy),
            free_energy: 0.0,
            iterations,
            residual,
        }
    }

    /// With γ = 1 and no finite fixed point, `V → -∞` while `T(V) - V → 0` (the exits' Gibbs
    /// weights vanish): the residual test alone is fooled. A genuine fixed point's policy
    /// reaches a terminal state in a moderate expected number of steps `L = (I - P_μ)⁻¹ 1`;
    /// more than [`MAX_EXPECTED_STEPS`] per state means V is running away.
    fn check_terminates(&mut self) -> Result<()> {
        let n = self.model.num_states();
        let ones: Vec<f64> = (0..n)
            .map(|s| if self.model.is_terminal(s) { 0.0 } else { 1.0 })
            .collect();
        let mut steps = ones.clone();
        let tol = linear_tolerance(self.settings.tolerance, 1.0, &ones);
        let evaluator = evaluator_in(&mut self.evaluator, &self.model, &self.settings)?;
        let solved = evaluator
            .assemble(&self.model, &self.policy)
            .and_then(|_| evaluator.solve(&ones, &mut steps, false, tol));
        let limit = MAX_EXPECTED_STEPS * n as f64;
        let worst = match solved {
            Ok(_) => (0..n).find(|&s| !(steps[s].abs() <= limit)),
            Err(_) => Some(0),
        };
        match worst {
            None => Ok(()),
            Some(_) => Err(self.divergence(&self.tv)),
        }
    }

    fn value_iteration(&mut self) -> Result<SoftSolution> {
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
            if residual <= self.threshold() {
                return self.finish(Method::ValueIteration, it, it, residual, 0);
            }
            std::mem::swap(&mut self.v, &mut self.tv);
            if undiscounted && !self.known_to_exist && it % DRIFT_WINDOW == 0 {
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
        let mut linear_iterations = 0;
        let (mut best, mut stalled) = (f64::INFINITY, 0);
        for it in 0..=s.max_iterations {
            if self.ran_away(&self.tv, bound) {
                return Err(self.divergence(&self.tv));
            }
            if residual <= self.threshold() {
                return self.finish(
                    Method::PolicyIteration,
                    it,
                    it + 1,
                    residual,
                    linear_iterations,
                );
            }
            // Newton converges quadratically: steps that stop improving mean the tolerance is
            // below what rounding allows at this β (or, with γ = 1, that V is running away)
            // (the first Newton step may well raise the residual of the start point: the count
            // starts after it)
            if it > 0 && residual < best {
                (best, stalled) = (residual, 0);
                if !undiscounted {
                    self.checkpoint.clone_from(&self.v);
                }
            } else if it > 0 {
                stalled += 1;
            }
            if !undiscounted && stalled >= DISCOUNTED_STALL_STEPS {
                // Newton's region of fast convergence shrinks like γ/β around states whose
                // best two actions nearly tie: at very large β (1e9) on 10⁶ states its steps
                // can overshoot for good. Value iteration from the best iterate is a
                // γ-contraction and finishes the job.
                // (as many sweeps as a γ-contraction needs from the best residual, twice over)
                let sweeps = it + 1;
                let needed = (self.threshold() / best).ln() / self.model.gamma().ln();
                let cap = (2.0 * needed.max(0.0) + 10.0).min(s.max_iterations as f64) as usize;
                self.v.clone_from(&self.checkpoint);
                self.settings.max_iterations = cap;
                let finished = self.value_iteration();
                self.settings.max_iterations = s.max_iterations;
                let mut sol = finished?;
                sol.method = Method::PolicyIteration;
                sol.sweeps += sweeps;
                sol.fixed_point.iterations = it;
                sol.linear_iterations = linear_iterations;
                sol.linear_solver = self.evaluator.as_ref().and_then(|e| e.choice());
                return Ok(sol);
            }
            if it == s.max_iterations || stalled >= STALL_STEPS {
                // with γ = 1 a stall is usually V running away: the termination check tells
                if undiscounted {
                    self.finish(
                        Method::PolicyIteration,
                        it,
                        it + 1,
                        residual,
                        linear_iterations,
                    )?;
                }
                return Err(Error::NotConverged {
                    method: Method::PolicyIteration.name(),
                    iterations: it,
                    residual,
                    tolerance: s.tolerance,
                });
            }
            // improvement μ = Gibbs(Λ(v)) (log μ exact), then evaluation from T(v)
            bellman::gibbs_log_policy(&self.model, t, &self.lambda, &self.tv, &mut self.policy);
            self.v.copy_from_slice(&self.tv);
            // inexact Newton: solve each evaluation only as well as the current residual
            // warrants (the forcing term ~ residual keeps the convergence quadratic)
            linear_iterations += self
                .evaluate_log_policy(FORCING * residual * (1.0 - self.model.gamma()).max(1e-3))?;
            residual = self.backup();
        }
        unreachable!("the loop returns at its last iteration")
    }
}

/// The index of the first non-finite value of `v`, else of the largest in magnitude: the
/// state a divergence names.
fn runaway_index(v: &[f64]) -> usize {
    v.iter().position(|x| !x.is_finite()).unwrap_or_else(|| {
        (0..v.len())
            .max_by(|&i, &j| v[i].abs().total_cmp(&v[j].abs()))
            .unwrap_or(0)
    })
}

/// The policy evaluator kept in `slot`, built for `model` on first use (a free function so
/// that callers can borrow the solver's other fields alongside).
fn evaluator_in<'a>(
    slot: &'a mut Option<PolicyEvaluator>,
    model: &CompiledModel,
    settings: &SoftSettings,
) -> Result<&'a mut PolicyEvaluator> {
    let evaluator = match slot {
        Some(e) => e,
        slot if settings
            .decomposition
            .by_components(model, settings.linear_solver) =>
        {
            slot.insert(PolicyEvaluator::by_components(model))
        }
        slot => slot.insert(PolicyEvaluator::new(model, settings.linear_solver)?),
    };
    evaluator.set_parallel(settings.parallel);
    Ok(evaluator)
}

/// Absolute ℓ2 target for a Krylov policy evaluation: well below the Bellman tolerance once
/// amplified by `‖(I - γP)⁻¹‖ ≤ 1/(1-γ)`, but not below what double precision can reach.
pub(crate) fn linear_tolerance(tolerance: f64, gamma: f64, rhs: &[f64]) -> f64 {
    let rhs_norm = rhs.iter().map(|x| x * x).sum::<f64>().sqrt();
    let amplification = (1.0 - gamma).max(1e-3);
    (1e-2 * tolerance * amplification).max(1e-15 * rhs_norm)
}
