//! The result of `parasdm solve`, keyed by state, action and owner names.

use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};

use super::NamedModel;
use crate::anneal::{
    anneal_constrained, anneal_with_observer, AnnealResult, AnnealSettings, AnnealStep,
    PhaseTransition,
};
use crate::capacity::{
    ConstrainedSettings, ConstrainedSolution, ConstrainedSolver, Constraint, PolicySettings,
};
use crate::hard::HardEvaluation;
use crate::model::compiled::CompiledModel;
use crate::soft::FixedPoint;
use crate::{Role, SoftSettings, SoftSolver};

/// A list of `(name, value)` pairs serialised as a JSON object in list order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NamedMap<T>(pub Vec<(String, T)>);

impl<T> NamedMap<T> {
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
    /// successor; `null` for terminal states).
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

/// Solves `model` at `settings` and gathers the report. Fails with the engine's error (for
/// example [`crate::Error::Divergence`] for γ = 1 and too small a β); a failure of the hard
/// evaluation alone only leaves `hard_cost` empty with a warning.
///
/// A model with constraints ([`NamedModel::constraints`]) is solved on the constrained fixed
/// point ([`ConstrainedSolver`], fast route) and its report lists them; see
/// [`solve_report_with`] to choose the route.
pub fn solve_report(model: &dyn NamedModel, settings: SoftSettings) -> crate::Result<SolveReport> {
    solve_report_with(model, settings, PolicySettings::default())
}

/// [`solve_report`] with the constrained policies computed by `policy` (route, tolerances).
pub fn solve_report_with(
    model: &dyn NamedModel,
    settings: SoftSettings,
    policy: PolicySettings,
) -> crate::Result<SolveReport> {
    if model.constraints().is_empty() {
        let mut solver = SoftSolver::new(model.as_sdm(), settings)?;
        let point = solver.solve()?.fixed_point.clone();
        let gradient = solver.gradient()?;
        let hard = solver.hard_evaluation();
        return gather(model, solver.model(), &point, gradient, hard);
    }
    let mut solver = constrained_solver(model, settings, policy)?;
    let sol = solver.solve()?.clone();
    gather_constrained(model, &mut solver, &sol)
}

fn constrained_solver<'m>(
    model: &'m dyn NamedModel,
    soft: SoftSettings,
    policy: PolicySettings,
) -> crate::Result<ConstrainedSolver<'m>> {
    let settings = ConstrainedSettings { soft, policy };
    ConstrainedSolver::new(model.as_sdm(), settings, model.constraints())
}

/// The report of a constrained solution, with its constraint records; the gradient and the
/// hard evaluation from `solver`, which holds `sol` at its present parameters.
fn gather_constrained(
    model: &dyn NamedModel,
    solver: &mut ConstrainedSolver,
    sol: &ConstrainedSolution,
) -> crate::Result<SolveReport> {
    let gradient = solver.gradient_at(sol)?;
    let hard = solver.hard_evaluation_at(sol);
    let mut report = gather(model, solver.model(), &sol.fixed_point, gradient, hard)?;
    report.constraints = Some(constraint_records(model, &sol.loads, &sol.prices));
    Ok(report)
}

/// Anneals `model` ([`crate::anneal`], calling `observer` after each β step) and reports
/// the final soft solution at `beta_max` and the final parameters, with the per-β log,
/// phase transitions, the starting β, the driver's notes and the hard routes.
///
/// A model with constraints is annealed on the constrained fixed point
/// ([`anneal_constrained`], fast route; see [`anneal_report_with`]).
pub fn anneal_report(
    model: &dyn NamedModel,
    settings: &AnnealSettings,
    observer: &mut dyn FnMut(&AnnealStep),
) -> crate::Result<SolveReport> {
    anneal_report_with(model, settings, PolicySettings::default(), observer)
}

/// [`anneal_report`] with the constrained policies computed by `policy`.
pub fn anneal_report_with(
    model: &dyn NamedModel,
    settings: &AnnealSettings,
    policy: PolicySettings,
    observer: &mut dyn FnMut(&AnnealStep),
) -> crate::Result<SolveReport> {
    let soft = SoftSettings {
        beta: settings.beta_max,
        ..settings.soft
    };
    if model.constraints().is_empty() {
        let result = anneal_with_observer(model.as_sdm(), settings, observer)?;
        let mut solver = SoftSolver::new(model.as_sdm(), soft)?;
        solver.set_parameters(&result.parameters)?;
        let point = &result.solution.fixed_point;
        let gradient = solver.gradient_at(point)?;
        let hard = solver.hard_evaluation_at(point);
        let report = gather(model, solver.model(), point, gradient, hard)?;
        return Ok(annealed(report, model, solver.model(), result));
    }
    let constraints = model.constraints();
    let result = anneal_constrained(
        model.as_sdm(),
        None,
        constraints,
        policy,
        settings,
        observer,
    )?;
    let mut solver = constrained_solver(model, soft, policy)?;
    solver.set_parameters(&result.parameters)?;
    let report = gather_constrained(model, &mut solver, &result.solution)?;
    Ok(annealed(report, model, solver.model(), result))
}

/// Adds an annealing run's routes, log, phase transitions, starting β and notes to `report`.
fn annealed<S>(
    mut report: SolveReport,
    model: &dyn NamedModel,
    compiled: &CompiledModel,
    result: AnnealResult<S>,
) -> SolveReport {
    report.routes = Some(NamedMap(
        (0..compiled.num_states())
            .map(|s| {
                let next = result.hard.policy[s]
                    .and_then(|a| compiled.row_of(s, a))
                    .and_then(|r| {
                        compiled.entries(r).max_by(|&i, &j| {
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
    gradient: Vec<f64>,
    hard: crate::Result<HardEvaluation>,
) -> crate::Result<SolveReport> {
    let mut warnings = Vec::new();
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
    for (owner, role, range) in params.blocks() {
        let name = model.owner_name(owner).to_string();
        if role == Role::Manipulable {
            grad.push((name.clone(), gradient[range.clone()].to_vec()));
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
