//! The result of `parasdm solve`, keyed by state, action and owner names.

use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};

use super::NamedModel;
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
    /// The expected cumulative cost Σ_s ρ_s V_π(s) of the arg-min policy π; `null` when it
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
}

/// Solves `model` at `settings` and gathers the report. Fails with the engine's error (for
/// example [`crate::Error::Divergence`] for γ = 1 and too small a β); a failure of the hard
/// evaluation alone only leaves `hard_cost` empty with a warning.
pub fn solve_report(model: &dyn NamedModel, settings: SoftSettings) -> crate::Result<SolveReport> {
    let mut solver = SoftSolver::new(model.as_sdm(), settings)?;
    let sol = solver.solve()?;
    let gradient = solver.gradient(&sol)?;
    let mut warnings = Vec::new();
    let hard = match solver.hard_evaluation(&sol) {
        Ok(h) => Some(h),
        Err(e) => {
            warnings.push(format!("hard cost not evaluated: {e}"));
            None
        }
    };
    let compiled = solver.model();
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
    })
}
