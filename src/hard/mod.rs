//! Classical (hard) MDP solves: the β → ∞ limit and the "hard cost" every figure reports.
//!
//! * [`SoftSolver::hard_evaluation`](crate::SoftSolver::hard_evaluation): the expected
//!   cumulative cost of the deterministic arg-min policy `π(s) = argmin_a Λ(s,a)` of a soft
//!   solution, `(I - γ P_π) V_π = c_π` (no entropy terms);
//! * [`solve_hard`]: classical value iteration `V ← min_a Σ p (c + γ V)` or policy iteration.
//!
//! With γ = 1 a deterministic policy that never reaches a terminal state has an infinite
//! cost: it is reported as [`Error::HardPolicyCycles`], never as a number.

pub(crate) mod components;

use crate::engine::bellman;
use crate::engine::components::Decomposition;
use crate::engine::elimination::ActiveRows;
use crate::engine::evaluation::{LinearSolver, PolicyEvaluator};
use crate::engine::policy_matrix::{PolicyMatrix, NO_ROW};
use crate::error::{at_least_one, positive_finite, Error, Result};
use crate::macros::setters;
use crate::model::compiled::CompiledModel;
use crate::model::params::Parameters;
use crate::model::ParaSdm;

/// A deterministic policy and its exact expected cumulative cost.
#[derive(Debug, Clone, PartialEq)]
pub struct HardEvaluation {
    /// The action taken in each state (`None` at terminal states).
    pub policy: Vec<Option<usize>>,
    /// `V_π(s)`.
    pub values: Vec<f64>,
    /// `Σ_s ρ_s V_π(s)`: the hard cost.
    pub cost: f64,
}

/// Which classical method [`solve_hard`] runs. All three stop when the Bellman residual
/// `‖T(V) - V‖_∞ ≤ tolerance`, `T(V)(s) = min_a Σ_{s'} p(s'|s,a) (c + γ V(s'))`, which
/// certifies `‖V - V*‖_∞ ≤ tolerance / (1 - γ)` for γ < 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HardMethod {
    /// `V ← T(V)`.
    ValueIteration,
    /// Howard's policy iteration: `σ ← argmin_a Q(V)`, then `(I - γ P_σ) V = c_σ`. With the
    /// iterative route (`LinearSolver::Krylov`, or `Auto` on large models) and γ < 1 the
    /// evaluations are inexact-Newton solves warm-started from `T(V)`: each stops at
    /// `‖c_σ + γP_σ V - V‖_∞ ≤ max(0.9 tolerance, η ‖T(V) - V‖_∞)` (the Bellman residual
    /// before it; `η = min(0.3, 6(1 - γ))`, cut tenfold whenever an improvement step fails to
    /// reduce that residual), or at `0.9 tolerance` once an improvement left the policy
    /// unchanged; the iteration ends when the greedy policy of an evaluation is unchanged and
    /// the residual is within the tolerance. The evaluations are deflated sweeps of the
    /// policy operator, in the order of [`HardSettings::sweep_order`] (see the crate's
    /// `evaluation` module), handed to BiCGSTAB if 40 sweeps do not suffice. With LU every
    /// evaluation is exact.
    #[default]
    PolicyIteration,
    /// Modified policy iteration (Puterman & Shin 1978): after each backup `T(V)` with its
    /// greedy policy `σ`, [`HardSettings::partial_sweeps`] sweeps `V ← c_σ + γ P_σ V` of the
    /// policy operator instead of an exact evaluation; reports `T(V)` of the last backup.
    ModifiedPolicyIteration,
}

/// Settings of [`solve_hard`] and [`HardSolver`].
///
/// ```
/// use parasdm::HardSettings;
/// use parasdm::hard::HardMethod;
/// let settings = HardSettings::default().method(HardMethod::ModifiedPolicyIteration);
/// assert!(settings.validate().is_ok());
/// assert!(settings.tolerance(-1.0).validate().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct HardSettings {
    /// Stop when `‖T(V) - V‖_∞ ≤ tolerance`.
    pub tolerance: f64,
    /// Cap on sweeps or policy-iteration steps.
    pub max_iterations: usize,
    /// Method.
    pub method: HardMethod,
    /// Sweeps of the policy operator per improvement in
    /// [`HardMethod::ModifiedPolicyIteration`] (0 is value iteration).
    pub partial_sweeps: usize,
    /// Linear solver for policy evaluation.
    pub linear_solver: LinearSolver,
    /// Parallel sweeps.
    pub parallel: bool,
    /// Drop actions as soon as a backup proves them non-optimal (γ < 1 only): with
    /// `r = T(V) - V`, an action with `Q_V(s,a) - T(V)(s) > γ (max(max r, 0) - min(min r, 0))
    /// / (1 - γ)` cannot be optimal (MacQueen's bounds on `V*`). A state whose every other
    /// action goes is settled, and its later backups read one row. The result is the same
    /// `V*` to the tolerance; the residual is then over the actions in play, which certifies
    /// the same bound.
    pub action_elimination: bool,
    /// How policy iteration's evaluations sweep the policy operator (with
    /// [`LinearSolver::Krylov`], or `Auto` on large models; γ < 1).
    pub sweep_order: SweepOrder,
    /// Solve component by component of the support graph (docs/math.md §10: exact backups
    /// of trivial components, policy iteration with a dense LU, or value iteration, on each
    /// cyclic one), or the whole model at once. By components, no action elimination runs
    /// (`eliminated_actions` is 0) and modified policy iteration is value iteration.
    pub decomposition: Decomposition,
}

/// The order of the deflated sweeps `V ← c_σ + γ P_σ V` that evaluate a policy in hard policy
/// iteration (each followed by a one-dimensional coarse correction along the non-terminal
/// states; see the crate's `evaluation` module).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SweepOrder {
    /// In a parallel solve ([`HardSettings::parallel`], on more than one rayon thread)
    /// [`Jacobi`](Self::Jacobi), else [`GaussSeidel`](Self::GaussSeidel). On the 10⁵-state
    /// benchmark model the final evaluation (from a residual of about 5e-6 to 5e-10) took
    /// 5.2–5.6 ms by 15 two-thread Jacobi sweeps against 7.0–7.3 ms by 11 serial Gauss–Seidel
    /// ones (docs/benchmarks.md §5).
    #[default]
    Auto,
    /// Every state from the previous sweep's values, in parallel over states when
    /// [`HardSettings::parallel`] is set (each thread reading its own copy of the values); on
    /// random sparse models a sweep contracts the error by about 0.52.
    Jacobi,
    /// States in order, each from the values already updated: serial, but a sweep contracts
    /// by about 0.38, so about a third fewer sweeps reach the same accuracy. On the 10⁵-state
    /// benchmark model it makes serial policy iteration about 10 % faster; two threads of
    /// Jacobi sweeps are faster still (docs/benchmarks.md §5).
    GaussSeidel,
}

impl SweepOrder {
    /// The order `Auto` stands for in a solve with `parallel` set or not.
    fn resolve(self, parallel: bool) -> Self {
        match self {
            Self::Auto if parallel && rayon::current_num_threads() > 1 => Self::Jacobi,
            Self::Auto => Self::GaussSeidel,
            other => other,
        }
    }
}

impl Default for HardSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-10,
            max_iterations: 100_000,
            method: HardMethod::PolicyIteration,
            partial_sweeps: 20,
            linear_solver: LinearSolver::Auto,
            parallel: true,
            action_elimination: true,
            sweep_order: SweepOrder::Auto,
            decomposition: Decomposition::Auto,
        }
    }
}

setters!(HardSettings {
    tolerance: f64,
    max_iterations: usize,
    method: HardMethod,
    partial_sweeps: usize,
    linear_solver: LinearSolver,
    parallel: bool,
    action_elimination: bool,
    sweep_order: SweepOrder,
    decomposition: Decomposition,
});

impl HardSettings {
    /// Checks every setting: a positive finite tolerance and at least one iteration.
    pub fn validate(&self) -> Result<()> {
        positive_finite("tolerance", self.tolerance)?;
        at_least_one("max_iterations", self.max_iterations)
    }
}

/// Result of [`solve_hard`].
#[derive(Debug, Clone, PartialEq)]
pub struct HardSolution {
    /// Optimal policy and its values.
    pub evaluation: HardEvaluation,
    /// Sweeps (value iteration) or improvement steps (the policy iterations).
    pub iterations: usize,
    /// Final Bellman residual `‖T(V) - V‖_∞` (over the actions in play).
    pub residual: f64,
    /// State–action pairs dropped by action elimination.
    pub eliminated_actions: usize,
}

/// With γ = 1, checks that following `rows` (one per non-terminal state) reaches a terminal
/// state from everywhere.
fn check_proper(model: &CompiledModel, rows: &[u32]) -> Result<()> {
    if model.gamma() < 1.0 {
        return Ok(());
    }
    let n = model.num_states();
    let mut preds: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (s, &row) in rows.iter().enumerate() {
        if row != NO_ROW {
            for k in model.entries(row as usize) {
                preds[model.successor(k)].push(s);
            }
        }
    }
    let mut reached: Vec<bool> = (0..n).map(|s| model.is_terminal(s)).collect();
    let mut stack: Vec<usize> = (0..n).filter(|&s| reached[s]).collect();
    while let Some(t) = stack.pop() {
        for &p in &preds[t] {
            if !reached[p] {
                reached[p] = true;
                stack.push(p);
            }
        }
    }
    match reached.iter().position(|&r| !r) {
        Some(state) => Err(Error::HardPolicyCycles { state }),
        None => Ok(()),
    }
}

/// A proper deterministic policy: each state takes an action with a successor one level
/// closer to a terminal state (levels by breadth-first search backwards from the terminals).
fn rows_towards_terminal(model: &CompiledModel) -> Vec<u32> {
    let n = model.num_states();
    let mut preds: Vec<Vec<usize>> = vec![Vec::new(); n];
    for r in 0..model.num_rows() {
        for k in model.entries(r) {
            preds[model.successor(k)].push(r);
        }
    }
    let mut rows = vec![NO_ROW; n];
    let mut done: Vec<bool> = (0..n).map(|s| model.is_terminal(s)).collect();
    let mut frontier: Vec<usize> = (0..n).filter(|&s| done[s]).collect();
    while !frontier.is_empty() {
        let mut next = Vec::new();
        for &t in &frontier {
            for &r in &preds[t] {
                let s = model.row_state(r);
                if !done[s] {
                    done[s] = true;
                    rows[s] = r as u32;
                    next.push(s);
                }
            }
        }
        frontier = next;
    }
    rows
}

/// `c_σ(s)`: the expected cost of the row each state takes (0 at terminal states).
fn policy_cost(model: &CompiledModel, rows: &[u32], out: &mut [f64]) {
    for (c, &r) in out.iter_mut().zip(rows) {
        *c = if r == NO_ROW {
            0.0
        } else {
            model.row_cost(r as usize)
        };
    }
}

/// `warm ← V_σ`, the cost of the deterministic policy `rows`: `(I - γ P_σ) V = c_σ` solved
/// from the warm start to `‖c_σ - (I - γ P_σ) V‖_∞ ≤ max_residual` (exactly by LU).
fn evaluate_rows(
    model: &CompiledModel,
    evaluator: &mut PolicyEvaluator,
    rows: &[u32],
    max_residual: f64,
    warm: &mut [f64],
) -> Result<()> {
    check_proper(model, rows)?;
    let mut rhs = vec![0.0; model.num_states()];
    policy_cost(model, rows, &mut rhs);
    evaluator.assemble_deterministic(model, rows)?;
    evaluator.solve_max_norm(&rhs, warm, max_residual)?;
    Ok(())
}

/// The policy (actions) and `Σ ρ_s V(s)` of a deterministic policy with values `values`.
fn packed(model: &CompiledModel, rows: &[u32], values: Vec<f64>) -> HardEvaluation {
    let cost = values.iter().zip(model.weights()).map(|(v, w)| v * w).sum();
    HardEvaluation {
        policy: rows
            .iter()
            .map(|&r| (r != NO_ROW).then(|| model.row_action(r as usize)))
            .collect(),
        values,
        cost,
    }
}

/// The ℓ∞ residual an "exact" hard evaluation stops at: `1e-2 · tolerance · (1 - γ)`, an
/// error of at most `1e-2 · tolerance` (γ = 1 is floored at `1 - γ = 1e-3`, as elsewhere).
fn exact_residual(tolerance: f64, gamma: f64) -> f64 {
    1e-2 * tolerance * (1.0 - gamma).max(1e-3)
}

/// The arg-min policy `π(s) = argmin_a score(s,a)` of the row scores `scores` (e.g. a soft
/// solution's `Λ`) and its exact cost, evaluated from `start` to an ℓ∞ residual of
/// `1e-2 · tolerance · (1 - γ)`.
pub(crate) fn evaluate_argmin(
    model: &CompiledModel,
    evaluator: &mut PolicyEvaluator,
    scores: &[f64],
    start: &[f64],
    tolerance: f64,
) -> Result<HardEvaluation> {
    let rows = bellman::argmin_rows(model, scores);
    let mut values = start.to_vec();
    let tol = exact_residual(tolerance, model.gamma());
    evaluate_rows(model, evaluator, &rows, tol, &mut values)?;
    Ok(packed(model, &rows, values))
}

/// Solves the classical (hard) MDP of `model`: `V*(s) = min_a Σ p (c + γ V*)`, from `V = 0`.
///
/// A one-off solve; [`HardSolver`] keeps its buffers and warm-starts from its last solution
/// when the same model is solved again (after its parameters moved, say).
pub fn solve_hard(model: &CompiledModel, settings: &HardSettings) -> Result<HardSolution> {
    settings.validate()?;
    let whole_model_pi = settings.method == HardMethod::PolicyIteration
        && !settings
            .decomposition
            .by_components(model, settings.linear_solver);
    let mut evaluator = match whole_model_pi {
        true => Some(PolicyEvaluator::new(model, settings.linear_solver)?),
        false => None,
    };
    solve_hard_with(model, evaluator.as_mut(), settings)
}

/// A hard solver that owns its compiled model and keeps, between solves, everything a solve
/// allocates except its result: the iterates, the policy matrix of the sweeps, the action-
/// elimination state and the policy evaluator (with its LU analysis). Each
/// [`solve`](Self::solve) starts from the values of the last one (or of
/// [`set_warm_start`](Self::set_warm_start)) unless [`clear_warm_start`](Self::clear_warm_start)
/// was called, and then also keeps the policy matrix of the last solve, rewriting only the
/// rows whose action changed ([`set_parameters`](Self::set_parameters) re-reads its costs);
/// a cold solve gives exactly what [`solve_hard`] gives.
///
/// ```
/// use parasdm::models::{instances::uniform, relay::RelayNetwork};
/// use parasdm::{solve_hard, CompiledModel, HardSettings, HardSolver};
///
/// // 200 users routed through 8 small cells, discounted
/// let model = RelayNetwork::small_cells(&uniform(200, 10.0, 7), [5.0, -3.0], 8)?.with_discount(0.95);
/// let mut solver = HardSolver::new(&model, HardSettings::default())?;
/// let first = solver.solve()?;
/// // the same model again: warm-started from `first`, it is already converged
/// let again = solver.solve()?;
/// assert!(again.iterations <= first.iterations);
/// assert!(again.residual <= solver.settings().tolerance);
/// // cold, it repeats the one-off solve exactly
/// solver.clear_warm_start();
/// let cold = solver.solve()?;
/// let one_off = solve_hard(&CompiledModel::new(&model)?, &HardSettings::default())?;
/// assert_eq!(cold, one_off);
/// # Ok::<(), parasdm::Error>(())
/// ```
pub struct HardSolver<'m> {
    model: CompiledModel<'m>,
    settings: HardSettings,
    /// Created by the first policy-iteration solve (dropped when the linear solver changes).
    evaluator: Option<PolicyEvaluator>,
    work: HardWork,
    /// `work.v` holds the values the next solve starts from.
    warm: bool,
}

impl std::fmt::Debug for HardSolver<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HardSolver")
            .field("model", &self.model)
            .field("settings", &self.settings)
            .field("warm", &self.warm)
            .finish()
    }
}

impl<'m> HardSolver<'m> {
    /// Compiles `model` and checks `settings`.
    pub fn new(model: &'m dyn ParaSdm, settings: HardSettings) -> Result<Self> {
        Self::from_compiled(CompiledModel::new(model)?, settings)
    }

    /// Wraps an already compiled model and checks `settings`.
    pub fn from_compiled(model: CompiledModel<'m>, settings: HardSettings) -> Result<Self> {
        settings.validate()?;
        Ok(Self {
            model,
            settings,
            evaluator: None,
            work: HardWork::default(),
            warm: false,
        })
    }

    /// The compiled model.
    pub fn model(&self) -> &CompiledModel<'m> {
        &self.model
    }

    /// Current settings.
    pub fn settings(&self) -> &HardSettings {
        &self.settings
    }

    /// Checks and replaces the settings, keeping the warm start (and the policy evaluator
    /// unless the linear solver changes).
    pub fn set_settings(&mut self, settings: HardSettings) -> Result<()> {
        settings.validate()?;
        if settings.linear_solver != self.settings.linear_solver {
            self.evaluator = None;
        }
        self.settings = settings;
        Ok(())
    }

    /// Moves the parameters (re-evaluating costs, also those of the kept policy matrix, and
    /// the probabilities of parameter-dependent rows, which make the next solve re-assemble
    /// that matrix) and keeps the warm start.
    pub fn set_parameters(&mut self, params: &Parameters) -> Result<()> {
        self.model.set_parameters(params)?;
        if self.model.transitions_depend_on_parameters() {
            self.work.sweeper.forget_policy();
        } else {
            self.work.sweeper.refresh_costs(&self.model);
        }
        Ok(())
    }

    /// Sets the values the next solve starts from.
    pub fn set_warm_start(&mut self, values: &[f64]) -> Result<()> {
        self.model.check_values(values, "warm start")?;
        self.work.v.clear();
        self.work.v.extend_from_slice(values);
        self.warm = true;
        Ok(())
    }

    /// Forgets the warm start: the next solve starts from `V = 0`, as [`solve_hard`] does.
    pub fn clear_warm_start(&mut self) {
        self.warm = false;
    }

    /// Solves the model at its current parameters; on success the next solve warm-starts from
    /// this one's values. A warm start is used with γ < 1 only (with γ = 1 policy iteration
    /// must start from a proper policy, which a warm start need not give).
    pub fn solve(&mut self) -> Result<HardSolution> {
        let model = &self.model;
        if self.settings.method == HardMethod::PolicyIteration
            && self.evaluator.is_none()
            && !self
                .settings
                .decomposition
                .by_components(model, self.settings.linear_solver)
        {
            self.evaluator = Some(PolicyEvaluator::new(model, self.settings.linear_solver)?);
        }
        let warm = self.warm && model.gamma() < 1.0;
        let solved = solve_in(
            model,
            self.evaluator.as_mut(),
            &self.settings,
            &mut self.work,
            warm,
        );
        self.warm = solved.is_ok();
        solved
    }
}

/// The buffers of a hard solve, kept by a [`HardSolver`] between solves.
#[derive(Default)]
pub(crate) struct HardWork {
    /// The iterate `V`: on entry the warm start (when one is used), on success the values.
    v: Vec<f64>,
    /// `T(V)`.
    tv: Vec<f64>,
    /// The greedy row of each state.
    policy: Vec<u32>,
    active: ActiveRows,
    /// The policy matrix of the sweeps (policy iteration with sweeps, modified policy
    /// iteration).
    sweeper: PolicyMatrix,
}

/// Inexact-Newton forcing of hard policy iteration: an evaluation may stop at a residual
/// `‖T_σ V - V‖_∞ ≤ FORCING · ‖T(V) - V‖_∞` of the Bellman residual before it. With action
/// elimination the late improvement steps are cheap, so looser evaluations pay: on the
/// 10⁵-state benchmark model 0.3 took about 5 % less time than 0.05 (9 steps each), while
/// 0.5 took 4 more steps and 50 % more time (docs/benchmarks.md §5).
const FORCING: f64 = 0.3;
/// The forcing's cap in units of `1 - γ` (0.3 at γ = 0.95, 0.06 at γ = 0.99).
const FORCING_PER_HORIZON: f64 = 6.0;
/// The share of the tolerance a final evaluation of hard policy iteration goes to (γ < 1).
/// Its residual bounds that of the backup after it when the policy holds (by γ, for the
/// sweeps); 0.9 rather than 0.5 spares one Jacobi sweep of about 15 on the 10⁵-state
/// benchmark model.
const FINAL_SHARE: f64 = 0.9;
/// Deflated sweeps per hard policy evaluation before it hands over to BiCGSTAB (on the
/// random benchmark models 4–10 sweeps reach the forcing target).
const MAX_SWEEPS: usize = 40;

/// [`solve_hard`] reusing a policy evaluator of the same model (required for policy iteration).
pub(crate) fn solve_hard_with(
    model: &CompiledModel,
    evaluator: Option<&mut PolicyEvaluator>,
    settings: &HardSettings,
) -> Result<HardSolution> {
    solve_in(model, evaluator, settings, &mut HardWork::default(), false)
}

/// The hard solve in the buffers `work`, from `V = work.v` when `warm` (γ < 1), else from
/// `V = 0`; on success `work.v` holds the values.
fn solve_in(
    model: &CompiledModel,
    evaluator: Option<&mut PolicyEvaluator>,
    settings: &HardSettings,
    work: &mut HardWork,
    warm: bool,
) -> Result<HardSolution> {
    let n = model.num_states();
    let parallel = settings.parallel;
    let HardWork {
        v,
        tv,
        policy,
        active,
        sweeper,
    } = work;
    if settings
        .decomposition
        .by_components(model, settings.linear_solver)
    {
        if !warm {
            v.clear();
        }
        v.resize(n, 0.0);
        return components::solve_by_components(model, settings, v);
    }
    v.resize(n, 0.0);
    tv.resize(n, 0.0);
    policy.clear();
    policy.resize(n, NO_ROW);
    active.reset(model, settings.action_elimination);
    // a cold solve refills the matrix (into the kept buffers) at its first assembly, as a new
    // one would; a warm one rewrites in place only the rows whose action changed since the
    // policy the matrix holds (whose costs `HardSolver::set_parameters` keeps current)
    if !warm {
        sweeper.forget_policy();
    }
    sweeper.set_parallel(parallel);
    // the first backup: of the warm start, or of V = 0 (which reads no transition entries)
    let first_backup = |active: &mut ActiveRows, v: &[f64], tv: &mut [f64], policy: &mut [u32]| {
        if warm {
            active.backup(model, None, v, tv, policy, parallel)
        } else {
            active.backup_of_zero(model, tv, policy, parallel)
        }
    };
    let overflow = |v: &[f64]| match v.iter().position(|x| !x.is_finite()) {
        Some(s) => Err(Error::LinearSolve {
            reason: format!("hard value iteration overflowed at state {s}"),
        }),
        None => Ok(()),
    };
    let not_converged = |method, residual| Error::NotConverged {
        method,
        iterations: settings.max_iterations,
        residual,
        tolerance: settings.tolerance,
    };
    let solved = |policy: &[u32], values: &[f64], iterations, residual, active: &ActiveRows| {
        Ok(HardSolution {
            evaluation: packed(model, policy, values.to_vec()),
            iterations,
            residual,
            eliminated_actions: active.eliminated(),
        })
    };
    match settings.method {
        HardMethod::ValueIteration | HardMethod::ModifiedPolicyIteration => {
            let sweeps = match settings.method {
                HardMethod::ValueIteration => 0,
                _ => settings.partial_sweeps,
            };
            let mut sweeper = (sweeps > 0).then_some(sweeper);
            let mut residual = f64::INFINITY;
            for it in 1..=settings.max_iterations {
                residual = if it == 1 {
                    first_backup(active, v, tv, policy)
                } else {
                    active.backup(model, sweeper.as_deref_mut(), v, tv, policy, parallel)
                }
                .residual;
                overflow(tv)?;
                std::mem::swap(v, tv);
                if residual <= settings.tolerance {
                    return solved(policy, v, it, residual, active);
                }
                if let Some(matrix) = sweeper.as_deref_mut() {
                    // V ← T_σ^k V
                    matrix.assemble_deterministic(model, policy)?;
                    matrix.evaluate_by_sweeps(v, 0.0, sweeps, false);
                    overflow(v)?;
                }
            }
            let method = match settings.method {
                HardMethod::ValueIteration => "hard value iteration",
                _ => "hard modified policy iteration",
            };
            Err(not_converged(method, residual))
        }
        HardMethod::PolicyIteration => {
            let Some(evaluator) = evaluator else {
                return Err(Error::InvalidSetting {
                    name: "method",
                    reason: "hard policy iteration needs a policy evaluator".into(),
                });
            };
            evaluator.set_parallel(parallel);
            let gamma = model.gamma();
            // the final evaluation's residual, 10 % inside the tolerance for the rounding of
            // the backup that checks it
            let final_residual = if gamma < 1.0 {
                FINAL_SHARE * settings.tolerance
            } else {
                exact_residual(settings.tolerance, gamma)
            };
            // discounted: start from the greedy policy of V (warm) or V = 0 and V = T(V);
            // γ = 1: from a policy that heads for a terminal state (Howard's iteration keeps a
            // proper policy proper)
            let mut residual = if gamma < 1.0 {
                let r = first_backup(active, v, tv, policy);
                std::mem::swap(v, tv);
                r.residual
            } else {
                policy.copy_from_slice(&rows_towards_terminal(model));
                f64::INFINITY
            };
            let mut sweeper = (gamma < 1.0
                && evaluator
                    .choice()
                    .is_some_and(|c| c.solver == LinearSolver::Krylov))
            .then_some(sweeper);
            let mut stable = false;
            // inexact evaluations are amplified by up to 1/(1 - γ): the forcing shrinks with
            // it, and tenfold whenever an improvement step fails to reduce the residual
            let mut forcing = FORCING.min(FORCING_PER_HORIZON * (1.0 - gamma));
            // the residual of the last improvement step (that of T(0) is not comparable)
            let mut last_step = f64::INFINITY;
            for it in 1..=settings.max_iterations {
                // once the policy stops changing, the next evaluation is the last one
                let target = if gamma < 1.0 && !stable {
                    final_residual.max(forcing * residual)
                } else {
                    final_residual
                };
                match sweeper.as_deref_mut() {
                    Some(matrix) => {
                        // deflated sweeps; BiCGSTAB from where they got if they are slow
                        matrix.assemble_deterministic(model, policy)?;
                        let (_, r) = match settings.sweep_order.resolve(parallel) {
                            SweepOrder::GaussSeidel => {
                                matrix.evaluate_by_gauss_seidel(v, target, MAX_SWEEPS)
                            }
                            _ => matrix.evaluate_by_sweeps(v, target, MAX_SWEEPS, true),
                        };
                        if !(r <= target) {
                            evaluate_rows(model, evaluator, policy, target, v)?;
                        }
                    }
                    None => evaluate_rows(model, evaluator, policy, target, v)?,
                }
                let step = active.backup(model, sweeper.as_deref_mut(), v, tv, policy, parallel);
                if !(step.residual < last_step) {
                    forcing *= 0.1;
                }
                (residual, last_step) = (step.residual, step.residual);
                if step.changed == 0 && (residual <= settings.tolerance || target <= final_residual)
                {
                    return solved(policy, v, it, residual, active);
                }
                stable = step.changed == 0;
                // the next evaluation starts from T(V) = T_σ' V, one sweep closer
                std::mem::swap(v, tv);
            }
            Err(not_converged("hard policy iteration", residual))
        }
    }
}
