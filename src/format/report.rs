//! The result of `parasdm solve`, keyed by state, action and owner names.

use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};

use super::NamedModel;
use crate::anneal::{AnnealResult, AnnealSettings, AnnealStep, Annealer, PhaseTransition};
use crate::capacity::{ConstrainedSettings, ConstrainedSolver, Constraint, PolicySettings};
use crate::hard::HardEvaluation;
use crate::model::compiled::CompiledModel;
use crate::soft::FixedPoint;
use crate::{FixedPointSolver, Owner, Role, SoftSettings, SoftSolver};

/// A list of `(name, value)` pairs serialised as a JSON object in list order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NamedMap<T>(pub Vec<(String, T)>);

impl<T> NamedMap<T> {
    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The value stored under `name`.
    pub fn get(&self, name: &str) -> Option<&T> {
        self.0.iter().find(|(n, _)| n == name).map(|(_, v)| v)
    }
}

impl<T: Serialize> Serialize for NamedMap<T> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

/// What `parasdm solve` writes: the soft fixed point at one β, the gradient of
/// 𝒱 = Σ_s ρ_s V*(s) with respect to the manipulable parameters and the hard (arg-min) cost.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SolveReport {
    /// The model's name, if it has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// The inverse temperature β solved at.
    pub beta: f64,
    /// The free energy 𝒱 = Σ_s ρ_s V*(s).
    pub free_energy: f64,
    /// `V*(s)` by state name.
    pub value: NamedMap<f64>,
    /// `μ*(a|s)` by state name, then action name (empty for terminal states).
    pub policy: NamedMap<NamedMap<f64>>,
    /// `∂𝒱/∂θ` of each manipulable block, by owner name.
    pub gradient: NamedMap<Vec<f64>>,
    /// `∂𝒱/∂ξ` of every environment block, whatever its role, by name (docs/math.md §9);
    /// absent for a model without environment blocks.
    #[serde(skip_serializing_if = "NamedMap::is_empty")]
    pub environment_gradient: NamedMap<Vec<f64>>,
    /// The expected cumulative cost Σ_s ρ_s V_π(s) of the arg-min policy π (with constraints:
    /// of the constrained policy's most probable action in every state); `null` when it
    /// could not be evaluated (see `warnings`).
    pub hard_cost: Option<f64>,
    /// The arg-min action of each state (`null` for terminal states).
    pub hard_policy: NamedMap<Option<String>>,
    /// Every parameter block, by owner name.
    pub parameters: NamedMap<Vec<f64>>,
    /// Value-iteration sweeps or policy-iteration steps.
    pub iterations: usize,
    /// The final Bellman residual.
    pub residual: f64,
    /// Anything the numbers above do not say (e.g. why `hard_cost` is missing).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    /// Annealed runs only: the next state of each state's arg-min action (its most likely
    /// successor other than the state itself, since a failed hop that stays is a retry, not a
    /// route; `null` for terminal states and where the action can only stay).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub routes: Option<NamedMap<Option<String>>>,
    /// Annealed runs only: the β annealing started from (raised above the schedule's first β
    /// when the free energy diverges there, γ = 1).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beta_start: Option<f64>,
    /// Annealed runs only: one record per β step.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub anneal_log: Option<Vec<AnnealStep>>,
    /// Annealed runs only: the β values where the number of distinct manipulable positions
    /// changed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phase_transitions: Option<Vec<PhaseTransition>>,
    /// Annealed runs only: decisions the driver took on its own.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
    /// Files with constraints only: every constraint at the constrained fixed point, in file
    /// order (capacities first).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub constraints: Option<Vec<ConstraintRecord>>,
}

/// One policy constraint at a constrained fixed point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConstraintRecord {
    /// Its label: the JSON path (`constraints.capacities[0]`) or the constrained UAV.
    pub name: String,
    /// For a capacity, the constrained state's name (`null` for a linear row).
    pub state: Option<String>,
    /// The bound: the capacity `c_r` or the row's `b`.
    pub bound: f64,
    /// The load `Σ g μ` (for a capacity, the expected inflow into its state).
    pub load: f64,
    /// The price `λ ≥ 0` (positive only where the constraint binds).
    pub price: f64,
    /// `load - bound` (≤ 0 when the constraint holds).
    pub excess: f64,
}

/// The records of `constraints` at `loads` and `prices`.
pub(super) fn constraint_records(
    model: &dyn NamedModel,
    loads: &[f64],
    prices: &[f64],
) -> Vec<ConstraintRecord> {
    model
        .constraints()
        .iter()
        .zip(loads.iter().zip(prices))
        .enumerate()
        .map(|(j, (c, (&load, &price)))| {
            let (state, bound) = match c {
                Constraint::Capacity { state, capacity } => {
                    (Some(model.state_name(*state).to_string()), *capacity)
                }
                Constraint::Linear { bound, .. } => (None, *bound),
            };
            ConstraintRecord {
                name: model.constraint_label(j),
                state,
                bound,
                load,
                price,
                excess: load - bound,
            }
        })
        .collect()
}

/// Solves `model` at `beta` with `settings` and gathers the report. Fails with the engine's error (for
/// example [`crate::Error::Divergence`] for γ = 1 and too small a β); a failure of the hard
/// evaluation alone only leaves `hard_cost` empty with a warning.
///
/// A model with constraints ([`NamedModel::constraints`]) is solved on the constrained fixed
/// point ([`ConstrainedSolver`], fast route) and its report lists them; see
/// [`solve_report_with`] to choose the route.
pub fn solve_report(
    model: &dyn NamedModel,
    beta: f64,
    settings: SoftSettings,
) -> crate::Result<SolveReport> {
    solve_report_with(model, beta, settings, PolicySettings::default())
}

/// [`solve_report`] with the constrained policies computed by `policy` (route, tolerances).
pub fn solve_report_with(
    model: &dyn NamedModel,
    beta: f64,
    settings: SoftSettings,
    policy: PolicySettings,
) -> crate::Result<SolveReport> {
    if model.constraints().is_empty() {
        let mut solver = SoftSolver::new(model.as_sdm(), beta, settings)?;
        return solve_and_gather(model, &mut solver);
    }
    let settings = ConstrainedSettings {
        soft: settings,
        policy,
    };
    let mut solver = ConstrainedSolver::new(model.as_sdm(), model.constraints(), beta, settings)?;
    let mut report = solve_and_gather(model, &mut solver)?;
    let sol = solver.solution()?;
    report.constraints = Some(constraint_records(model, &sol.loads, &sol.prices));
    Ok(report)
}

/// Solves with `solver` and gathers the report of its solution, gradient and hard evaluation.
fn solve_and_gather<'m>(
    model: &dyn NamedModel,
    solver: &mut impl FixedPointSolver<'m>,
) -> crate::Result<SolveReport> {
    let point = solver.solve()?.as_ref().clone();
    let gradient = solver.gradient()?;
    let hard = solver.hard_evaluation();
    gather(model, solver.model(), &point, Some(gradient), hard)
}

/// Anneals `model` ([`Annealer`], on the constrained fixed point when the model has
/// constraints, kept out of its exclusion constraints if it has them, calling `observer`
/// after each β step) and reports the final fixed point at
/// `beta_max` and the final parameters with its gradient, the hard routes of the result
/// (`hard_cost`, `hard_policy` and `routes` all describe [`AnnealResult::hard`]), the per-β
/// log, phase transitions, the starting β and the driver's notes.
pub fn anneal_report(
    model: &dyn NamedModel,
    settings: &AnnealSettings,
    observer: &mut dyn FnMut(&AnnealStep),
) -> crate::Result<SolveReport> {
    let mut annealer = Annealer::new(model.as_sdm())
        .settings(*settings)
        .constraints(model.constraints())
        .observer(observer);
    if let Some(e) = model.exclusion() {
        annealer = annealer.exclusion(e);
    }
    let result = annealer.run()?;
    let mut compiled = CompiledModel::new(model.as_sdm())?;
    compiled.set_parameters(&result.parameters)?;
    let mut report = gather(
        model,
        &compiled,
        &result.solution,
        result.gradient.clone(),
        Ok(result.hard.clone()),
    )?;
    if !model.constraints().is_empty() {
        report.constraints = Some(constraint_records(model, &result.loads, &result.prices));
    }
    Ok(annealed(report, model, &compiled, result))
}

/// Adds an annealing run's routes, log, phase transitions, starting β and notes to `report`.
fn annealed(
    mut report: SolveReport,
    model: &dyn NamedModel,
    compiled: &CompiledModel,
    result: AnnealResult,
) -> SolveReport {
    report.routes = Some(NamedMap(
        (0..compiled.num_states())
            .map(|s| {
                let next = result.hard.policy[s]
                    .and_then(|a| compiled.row_of(s, a))
                    .and_then(|r| {
                        compiled
                            .entries(r)
                            .filter(|&k| compiled.successor(k) != s)
                            .max_by(|&i, &j| {
                                compiled.probability(i).total_cmp(&compiled.probability(j))
                            })
                    })
                    .map(|k| model.state_name(compiled.successor(k)).to_string());
                (model.state_name(s).to_string(), next)
            })
            .collect(),
    ));
    report.beta_start = Some(result.beta_start);
    report.anneal_log = Some(result.log);
    report.phase_transitions = Some(result.phase_transitions);
    report.notes = result.notes;
    report
}

/// The report of `sol` (a solution of `compiled` at its current parameters) with its gradient
/// and hard evaluation.
fn gather(
    model: &dyn NamedModel,
    compiled: &CompiledModel,
    sol: &FixedPoint,
    gradient: Option<Vec<f64>>,
    hard: crate::Result<HardEvaluation>,
) -> crate::Result<SolveReport> {
    let mut warnings = Vec::new();
    if gradient.is_none() {
        warnings.push(
            "gradient not resolved at the final parameters (γ = 1 at a critical point)".into(),
        );
    }
    let hard = match hard {
        Ok(h) => Some(h),
        Err(e) => {
            warnings.push(format!("hard cost not evaluated: {e}"));
            None
        }
    };
    let n = compiled.num_states();
    let value = NamedMap(
        (0..n)
            .map(|s| (model.state_name(s).to_string(), sol.values[s]))
            .collect(),
    );
    let policy = NamedMap(
        (0..n)
            .map(|s| {
                let actions = compiled
                    .rows(s)
                    .map(|r| {
                        (
                            model.action_name(compiled.row_action(r)).to_string(),
                            sol.policy[r],
                        )
                    })
                    .collect();
                (model.state_name(s).to_string(), NamedMap(actions))
            })
            .collect(),
    );
    let params = compiled.parameters();
    let mut grad = Vec::new();
    let mut values = Vec::new();
    let mut environment_grad = Vec::new();
    for (owner, role, range) in params.blocks() {
        let name = model.owner_name(owner).to_string();
        if let (Role::Manipulable, Some(g)) = (role, &gradient) {
            grad.push((name.clone(), g[range.clone()].to_vec()));
        }
        if let (Owner::Environment(_), Some(g)) = (owner, &gradient) {
            environment_grad.push((name.clone(), g[range.clone()].to_vec()));
        }
        values.push((name, params.as_slice()[range].to_vec()));
    }
    let hard_policy = NamedMap(
        (0..n)
            .map(|s| {
                let a = hard
                    .as_ref()
                    .and_then(|h| h.policy.get(s).copied().flatten())
                    .map(|a| model.action_name(a).to_string());
                (model.state_name(s).to_string(), a)
            })
            .collect(),
    );
    Ok(SolveReport {
        model: None,
        beta: sol.beta,
        free_energy: sol.free_energy,
        value,
        policy,
        gradient: NamedMap(grad),
        environment_gradient: NamedMap(environment_grad),
        hard_cost: hard.map(|h| h.cost),
        hard_policy,
        parameters: NamedMap(values),
        iterations: sol.iterations,
        residual: sol.residual,
        warnings,
        routes: None,
        beta_start: None,
        anneal_log: None,
        phase_transitions: None,
        notes: Vec::new(),
        constraints: None,
    })
}
