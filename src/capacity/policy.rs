//! The constrained policy at a given `Λ` (docs/math.md §7), by either route.

use super::conic;
use super::constraints::{Constraint, ConstraintMatrix};
use super::dual::{self, DualWork};
use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;

/// Which algorithm computes the constrained policy (docs/math.md §7); `"route"` in a model
/// file's `solver` section, `--route` of `parasdm solve` and `parasdm simulate`.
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
pub enum PolicyRoute {
    /// Projected Newton on the dual prices.
    ///
    /// The dual is concave, over one price per constraint: milliseconds.
    #[default]
    #[schemars(description = "Projected Newton on the dual prices (milliseconds).")]
    Fast,
    /// Clarabel's exponential-cone program (prices polished by the dual Newton method).
    ///
    /// See [`PolicySettings::polish`].
    #[schemars(
        description = "Clarabel's exponential-cone program (prices polished by the dual Newton method)."
    )]
    Clarabel,
}

/// Settings of a [`ConstrainedPolicySolver`].
///
/// ```
/// let s = parasdm::capacity::PolicySettings::default();
/// assert!(s.polish && s.tolerance <= 1e-9);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicySettings {
    /// Route.
    pub route: PolicyRoute,
    /// KKT tolerance of the dual Newton method: every normalised row (largest coefficient 1)
    /// satisfies `g̃_j μ - h̃_j ≤ tolerance · (1 + |h̃_j|)`, and `|g̃_j μ - h̃_j|` is as small where
    /// the price is positive (complementary slackness).
    pub tolerance: f64,
    /// Cap on dual Newton iterations.
    pub max_newton_iterations: usize,
    /// Clarabel's gap and feasibility tolerances on the entropy program (default 1e-6: with
    /// the polish on, the dual Newton method refines Clarabel's prices to `tolerance`, and
    /// each decade tighter costs about two interior-point iterations; for the raw Clarabel μ,
    /// `polish: false`, set 1e-8 or tighter). The feasibility LP uses at most 1e-9.
    pub conic_tolerance: f64,
    /// Cap on Clarabel's interior-point iterations.
    pub conic_max_iterations: u32,
    /// On the Clarabel route, refine Clarabel's prices with the dual Newton method and
    /// return the exact Gibbs form of the refined prices (an interior-point solution is only
    /// accurate to about the square root of its gap at large β). Off: Clarabel's raw μ.
    pub polish: bool,
    /// The constraints must admit a policy with every normalised slack at least this large
    /// (`max_μ min_j (h̃_j - g̃_j μ)`, from the feasibility LP); otherwise the prices are
    /// (nearly) unbounded and construction fails with
    /// [`Error::NearlyInfeasibleConstraints`].
    pub min_margin: f64,
}

impl Default for PolicySettings {
    fn default() -> Self {
        Self {
            route: PolicyRoute::Fast,
            tolerance: 1e-11,
            max_newton_iterations: 200,
            conic_tolerance: 1e-6,
            conic_max_iterations: 200,
            polish: true,
            min_margin: 1e-9,
        }
    }
}

impl PolicySettings {
    fn check(&self) -> Result<()> {
        let positive = |name: &'static str, x: f64| {
            if x > 0.0 && x.is_finite() {
                Ok(())
            } else {
                Err(Error::InvalidSetting {
                    name,
                    reason: format!("{x} must be positive and finite"),
                })
            }
        };
        positive("policy tolerance", self.tolerance)?;
        positive("conic tolerance", self.conic_tolerance)?;
        if !(self.min_margin >= 0.0 && self.min_margin.is_finite()) {
            return Err(Error::InvalidSetting {
                name: "min_margin",
                reason: format!("{} must be non-negative and finite", self.min_margin),
            });
        }
        if self.max_newton_iterations == 0 || self.conic_max_iterations == 0 {
            return Err(Error::InvalidSetting {
                name: "max iterations",
                reason: "Newton and Clarabel iteration caps must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// Status of a constrained policy solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyStatus {
    /// Solved to the requested tolerance.
    Solved,
    /// Clarabel reported `AlmostSolved` (reduced accuracy) and no polish was requested.
    AlmostSolved,
}

/// The constrained policy at one `Λ`.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstrainedPolicy {
    /// `μ(a|s)` per row of the [`CompiledModel`].
    pub policy: Vec<f64>,
    /// Prices `λ_j ≥ 0` per constraint, in the constraint's own units: the optimum is
    /// `μ(a|s) ∝ exp(-(β/γ)(Λ(s,a) + Σ_j λ_j g_j(s,a)))` with `g_j(s,a)` the coefficient of
    /// `μ(a|s)` in constraint `j` (`p(r|s,a)` for a capacity on `r`).
    pub prices: Vec<f64>,
    /// Loads `Σ_{s,a} g_j(s,a) μ(a|s)` per constraint.
    pub loads: Vec<f64>,
    /// The route used.
    pub route: PolicyRoute,
    /// Solve status.
    pub status: PolicyStatus,
    /// Dual Newton iterations (fast route) or Clarabel iterations.
    pub iterations: usize,
    /// Newton iterations of the polish (Clarabel route).
    pub polish_iterations: usize,
}

/// Computes the capacity-constrained policy
///
/// $$\min_\mu\ \sum_{s,a}\mu(a|s)\Lambda(s,a) + \frac\gamma\beta\sum_{s,a}\mu(a|s)\log\mu(a|s)
/// \quad\text{s.t.}\quad \sum_a \mu(a|s) = 1,\ \mu\ge 0,\ \sum_{s,a} g_j(s,a)\mu(a|s) \le b_j,$$
///
/// keeping the compiled constraints and the last prices (warm start) between solves. The
/// feasibility of the constraints does not depend on `Λ`, so it is checked once, by
/// [`new`](Self::new).
///
/// ```
/// use parasdm::capacity::{Constraint, ConstrainedPolicySolver, PolicySettings};
/// use parasdm::{CompiledModel, CostGradient, ParaSdm, Parameters};
/// // two users (0, 1) choose a relay (2, capacity 1) or the base (3)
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
///     fn cost(&self, _s: usize, _a: usize, _n: usize, _p: &Parameters) -> f64 { 1.0 }
///     fn cost_gradient(&self, _: usize, _: usize, _: usize, _: &Parameters, _: &mut CostGradient) {}
/// }
/// let model = CompiledModel::new(&Tiny)?;
/// let caps = [Constraint::Capacity { state: 2, capacity: 1.0 }];
/// let mut solver = ConstrainedPolicySolver::new(&model, &caps, PolicySettings::default())?;
/// // Λ: the relay costs 1, the base 2 (rows: user 0 relay, user 0 base, user 1 ..., relay)
/// let sol = solver.solve(&model, &[1.0, 2.0, 1.0, 2.0, 1.0], 10.0)?;
/// assert!((sol.policy[0] - 0.5).abs() < 1e-9); // the capacity splits the users evenly
/// assert!((sol.prices[0] - 1.0).abs() < 1e-9); // price = the cost gap it closes
/// # Ok::<(), parasdm::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct ConstrainedPolicySolver {
    matrix: ConstraintMatrix,
    settings: PolicySettings,
    margin: f64,
    states: usize,
    rows: usize,
    /// Scaled prices `u = λ σ / τ` of the last solve.
    duals: Vec<f64>,
    /// The `τ = γ/β` the scaled prices refer to.
    duals_tau: f64,
    shifted: Vec<f64>,
    scaled: Vec<f64>,
    local_log_mu: Vec<f64>,
    log_policy: Vec<f64>,
    coupled: Vec<bool>,
    work: DualWork,
}

/// What a solve into the internal buffers reports.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SolveStats {
    pub status: PolicyStatus,
    pub iterations: usize,
    pub polish_iterations: usize,
}

impl ConstrainedPolicySolver {
    /// Validates and compiles `constraints` against `model`, then checks that some policy
    /// satisfies them with a margin: first the cheap load bounds (each row's least achievable
    /// load, and the least total inflow against the total capacity), then the feasibility LP
    /// (Clarabel). Errors name the constraints involved.
    pub fn new(
        model: &CompiledModel,
        constraints: &[Constraint],
        settings: PolicySettings,
    ) -> Result<Self> {
        settings.check()?;
        let matrix = ConstraintMatrix::new(model, constraints)?;
        matrix.check_loads()?;
        let (margin, involved) = conic::feasibility_margin(
            &matrix,
            settings.conic_tolerance.min(1e-9),
            settings.conic_max_iterations,
        )?;
        if margin < -settings.min_margin.max(1e-9) {
            return Err(Error::InfeasibleConstraints {
                constraints: involved,
                excess: -margin,
            });
        }
        if margin < settings.min_margin || (matrix.num_constraints() > 0 && margin <= 0.0) {
            return Err(Error::NearlyInfeasibleConstraints {
                constraints: involved,
                margin,
                min_margin: settings.min_margin,
            });
        }
        let mut coupled = vec![false; model.num_rows()];
        for &r in &matrix.rows {
            coupled[r] = true;
        }
        Ok(Self {
            duals: vec![0.0; matrix.num_constraints()],
            duals_tau: 1.0,
            shifted: vec![0.0; matrix.num_rows()],
            scaled: Vec::new(),
            local_log_mu: vec![0.0; matrix.num_rows()],
            log_policy: vec![0.0; model.num_rows()],
            coupled,
            states: model.num_states(),
            rows: model.num_rows(),
            margin,
            settings,
            matrix,
            work: DualWork::default(),
        })
    }

    /// The settings.
    pub fn settings(&self) -> &PolicySettings {
        &self.settings
    }

    /// Replaces the settings (the constraints' feasibility margin is not re-checked).
    pub fn set_settings(&mut self, settings: PolicySettings) -> Result<()> {
        settings.check()?;
        self.settings = settings;
        Ok(())
    }

    /// The largest achievable least normalised slack `max_μ min_j (h̃_j - g̃_j μ)`.
    pub fn margin(&self) -> f64 {
        self.margin
    }

    /// Number of constraints.
    pub fn num_constraints(&self) -> usize {
        self.matrix.num_constraints()
    }

    /// Number of coupled states (touching a constraint, with at least two actions).
    pub fn num_coupled_states(&self) -> usize {
        self.matrix.num_states()
    }

    /// Forgets the warm-start prices.
    pub fn clear_warm_start(&mut self) {
        self.duals.iter_mut().for_each(|u| *u = 0.0);
    }

    /// Solves at `Λ` (`lambda`, per row) and inverse temperature `beta`, warm-started from
    /// the prices of the last solve.
    pub fn solve(
        &mut self,
        model: &CompiledModel,
        lambda: &[f64],
        beta: f64,
    ) -> Result<ConstrainedPolicy> {
        let tau = model.gamma() / beta;
        let stats = self.solve_log(model, lambda, beta)?;
        let policy: Vec<f64> = self.log_policy.iter().map(|x| x.exp()).collect();
        let loads = self.loads(&policy);
        Ok(ConstrainedPolicy {
            prices: self.prices(tau),
            loads,
            policy,
            route: self.settings.route,
            status: stats.status,
            iterations: stats.iterations,
            polish_iterations: stats.polish_iterations,
        })
    }

    /// `log μ` per row of the last solve (`-∞` where μ = 0).
    pub(crate) fn log_policy(&self) -> &[f64] {
        &self.log_policy
    }

    /// Prices `λ_j = τ u_j / σ_j` in the constraints' units.
    pub(crate) fn prices(&self, tau: f64) -> Vec<f64> {
        self.duals
            .iter()
            .zip(&self.matrix.scale)
            .map(|(u, s)| tau * u / s)
            .collect()
    }

    pub(crate) fn matrix(&self) -> &ConstraintMatrix {
        &self.matrix
    }

    /// `g_j μ` per constraint (unnormalised, fixed loads included): the fixed load is
    /// `b_j - σ_j h̃_j`.
    pub(crate) fn loads(&self, policy: &[f64]) -> Vec<f64> {
        let m = &self.matrix;
        let mut loads: Vec<f64> = (0..m.num_constraints())
            .map(|j| m.bounds[j] - m.rhs[j] * m.scale[j])
            .collect();
        for (l, &r) in m.rows.iter().enumerate() {
            for (j, g) in m.row_entries(l) {
                loads[j] += g * m.scale[j] * policy[r];
            }
        }
        loads
    }

    /// Solves into [`log_policy`](Self::log_policy) and the internal prices.
    pub(crate) fn solve_log(
        &mut self,
        model: &CompiledModel,
        lambda: &[f64],
        beta: f64,
    ) -> Result<SolveStats> {
        if model.num_states() != self.states || model.num_rows() != self.rows {
            return Err(Error::InvalidSetting {
                name: "model",
                reason: "it is not the model the constraints were compiled for".into(),
            });
        }
        if !(beta > 0.0 && beta.is_finite()) {
            return Err(Error::InvalidBeta { beta });
        }
        if lambda.len() != self.rows {
            return Err(Error::InvalidSetting {
                name: "Λ",
                reason: format!(
                    "needs one value per row ({}), got {}",
                    self.rows,
                    lambda.len()
                ),
            });
        }
        if let Some(r) = lambda.iter().position(|x| !x.is_finite()) {
            return Err(Error::InvalidSetting {
                name: "Λ",
                reason: format!("Λ of row {r} is {}", lambda[r]),
            });
        }
        let tau = model.gamma() / beta;
        // the warm-start prices are kept as u = λσ/τ: carry λ over a change of β
        if self.duals_tau != tau {
            let ratio = self.duals_tau / tau;
            self.duals.iter_mut().for_each(|u| *u *= ratio);
            self.duals_tau = tau;
        }
        // decoupled states: the plain Gibbs policy
        for s in 0..model.num_states() {
            let rows = model.rows(s);
            if rows.is_empty() || self.coupled[rows.start] {
                continue;
            }
            let m = rows
                .clone()
                .map(|r| lambda[r])
                .fold(f64::INFINITY, f64::min);
            let z: f64 = rows.clone().map(|r| (-(lambda[r] - m) / tau).exp()).sum();
            let lz = z.ln();
            for r in rows {
                self.log_policy[r] = -(lambda[r] - m) / tau - lz;
            }
        }
        let cm = &self.matrix;
        if cm.num_states() == 0 {
            return Ok(SolveStats {
                status: PolicyStatus::Solved,
                iterations: 0,
                polish_iterations: 0,
            });
        }
        for i in 0..cm.num_states() {
            let rows = cm.state_ptr[i]..cm.state_ptr[i + 1];
            let m = rows
                .clone()
                .map(|l| lambda[cm.rows[l]])
                .fold(f64::INFINITY, f64::min);
            for l in rows {
                self.shifted[l] = (lambda[cm.rows[l]] - m) / tau;
            }
        }
        if let Some(l) = self.shifted.iter().position(|a| !a.is_finite()) {
            return Err(Error::InvalidSetting {
                name: "Λ",
                reason: format!(
                    "the spread of Λ at row {} overflows when divided by γ/β = {tau:e}",
                    cm.rows[l]
                ),
            });
        }
        let s = self.settings;
        let stats = match s.route {
            PolicyRoute::Fast => {
                // a warm start goes straight to Newton; a cold one (or a failed warm one)
                // anneals from a high temperature
                let warm = self.duals.iter().any(|&u| u > 0.0);
                let direct = if warm {
                    dual::solve(
                        cm,
                        &self.shifted,
                        &mut self.duals,
                        &mut self.local_log_mu,
                        s.tolerance,
                        s.max_newton_iterations,
                        &mut self.work,
                    )
                    .ok()
                } else {
                    None
                };
                let d = match direct {
                    Some(d) => d,
                    None => {
                        self.duals.iter_mut().for_each(|u| *u = 0.0);
                        dual::solve_annealed(
                            cm,
                            &self.shifted,
                            &mut self.duals,
                            &mut self.local_log_mu,
                            s.tolerance,
                            s.max_newton_iterations,
                            &mut self.work,
                            &mut self.scaled,
                        )?
                    }
                };
                SolveStats {
                    status: PolicyStatus::Solved,
                    iterations: d.iterations,
                    polish_iterations: 0,
                }
            }
            PolicyRoute::Clarabel => {
                let c = conic::solve_entropy(
                    cm,
                    &self.shifted,
                    s.conic_tolerance,
                    s.conic_max_iterations,
                )?;
                self.duals.copy_from_slice(&c.u);
                if s.polish {
                    let d = dual::solve(
                        cm,
                        &self.shifted,
                        &mut self.duals,
                        &mut self.local_log_mu,
                        s.tolerance,
                        s.max_newton_iterations,
                        &mut self.work,
                    )?;
                    SolveStats {
                        status: PolicyStatus::Solved,
                        iterations: c.iterations as usize,
                        polish_iterations: d.iterations,
                    }
                } else {
                    for (lm, mu) in self.local_log_mu.iter_mut().zip(&c.mu) {
                        *lm = mu.ln();
                    }
                    SolveStats {
                        status: if c.status == clarabel::solver::SolverStatus::Solved {
                            PolicyStatus::Solved
                        } else {
                            PolicyStatus::AlmostSolved
                        },
                        iterations: c.iterations as usize,
                        polish_iterations: 0,
                    }
                }
            }
        };
        for (l, &r) in cm.rows.iter().enumerate() {
            self.log_policy[r] = self.local_log_mu[l];
        }
        Ok(stats)
    }
}
