//! The optional `"constraints"` section of a `tabular` file and the per-UAV `capacity` of a
//! `uav_network` file: linear constraints on the policy (docs/math.md §7, [`crate::capacity`]).
//!
//! * a capacity on a state `r` bounds its expected one-step inflow,
//!   `Σ_{s,a} p(r|s,a) μ(a|s) ≤ c_r`;
//! * a linear row bounds any linear function of the policy, `Σ w(s,a) μ(a|s) ≤ b`.
//!
//! States are named (or given by their index in `states`), actions by name. A file with
//! constraints is solved on the constrained fixed point (`parasdm solve` and `simulate`);
//! constraints no policy can satisfy are reported when the file is built, naming them.
//!
//! ```
//! use parasdm::format;
//! // two users share a relay of capacity 1 or go to the base directly (cost 3)
//! let text = r#"{"format": "parasdm/1", "kind": "tabular", "discount": 1.0,
//!   "states": [{"name": "u1"}, {"name": "u2"}, {"name": "relay"}, {"name": "base", "terminal": true}],
//!   "actions": [{"name": "via-relay"}, {"name": "direct"}],
//!   "transitions": [
//!     {"from": "u1", "action": "via-relay", "to": [{"state": "relay", "prob": 1}], "cost": [{"constant": 1}]},
//!     {"from": "u1", "action": "direct", "to": [{"state": "base", "prob": 1}], "cost": [{"constant": 3}]},
//!     {"from": "u2", "action": "via-relay", "to": [{"state": "relay", "prob": 1}], "cost": [{"constant": 1}]},
//!     {"from": "u2", "action": "direct", "to": [{"state": "base", "prob": 1}], "cost": [{"constant": 3}]},
//!     {"from": "relay", "action": "direct", "to": [{"state": "base", "prob": 1}], "cost": [{"constant": 0.5}]}],
//!   "constraints": {"capacities": [{"state": "relay", "capacity": 1}]},
//!   "solver": {"beta": 20}}"#;
//! let model = format::parse(text)?.build()?;
//! assert_eq!(model.constraints().len(), 1);
//! let report = format::solve_report(model.as_ref(), format::settings_from(None))?;
//! let cap = &report.constraints.as_ref().unwrap()[0];
//! assert!((cap.load - 1.0).abs() < 1e-9 && (cap.price - 1.5).abs() < 1e-9);
//!
//! // a negative capacity is a problem at its path
//! let bad = text.replace(r#""capacity": 1}"#, r#""capacity": -1}"#);
//! let err = format::parse(&bad)?.build().unwrap_err();
//! assert_eq!(err.problems()[0].path, "constraints.capacities[0].capacity");
//!
//! // the base must take the relay's traffic and one user's: a capacity of 1.5 is infeasible
//! let bad = text.replace(r#""capacity": 1}"#, r#""capacity": 1}, {"state": "base", "capacity": 1.5}"#);
//! let err = format::parse(&bad)?.build().unwrap_err();
//! let message = &err.problems()[0].message;
//! assert!(message.contains("infeasible") && message.contains("constraints.capacities[1]"), "{message}");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::error::{FormatError, Problem};
use crate::capacity::{ConstrainedPolicySolver, Constraint, LinearTerm, PolicySettings};
use crate::{CompiledModel, Error, ParaSdm};

/// A state, by name or by its index in the file's `states` list.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum StateRef {
    /// The state's index (0-based).
    Index(usize),
    /// The state's name.
    Name(String),
}

/// A capacity `Σ_{s,a} p(state|s,a) μ(a|s) ≤ capacity` on a state's expected inflow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CapacitySpec {
    /// The constrained state (non-terminal or terminal), by name or index.
    pub state: StateRef,
    /// Its capacity `c_r` (finite, ≥ 0).
    pub capacity: f64,
}

/// One term `weight · μ(action | state)` of a linear row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LinearTermSpec {
    /// The state `s` (non-terminal), by name or index.
    pub state: StateRef,
    /// The action `a` (admissible in `s`), by name.
    pub action: String,
    /// The coefficient `w(s, a)` (finite). Default: 1.
    #[serde(default = "super::one", skip_serializing_if = "super::is_one")]
    pub weight: f64,
}

/// A general row `Σ w(s,a) μ(a|s) ≤ bound`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LinearRowSpec {
    /// The terms (at least one; repeated pairs add up).
    #[schemars(length(min = 1))]
    pub terms: Vec<LinearTermSpec>,
    /// The bound `b` (finite).
    pub bound: f64,
}

/// Linear constraints on the policy (docs/math.md §7); with any, the solvers use the constrained
/// fixed point.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ConstraintsSection {
    /// Capacities on states' expected inflow.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub capacities: Vec<CapacitySpec>,
    /// General linear rows.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub linear: Vec<LinearRowSpec>,
}

/// A per-UAV capacity of a `uav_network` file: one value for every UAV or one per UAV.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum UavCapacity {
    /// The same capacity (finite, ≥ 0) for every UAV.
    Uniform(f64),
    /// One capacity per UAV, `uav-1` first.
    PerUav(Vec<f64>),
}

fn check_capacity(problems: &mut Vec<Problem>, path: String, c: f64) -> bool {
    let ok = c.is_finite() && c >= 0.0;
    if !ok {
        problems.push(Problem::new(
            path,
            format!("a capacity must be a finite number ≥ 0, got {c}"),
        ));
    }
    ok
}

/// Resolves a [`StateRef`] against the state names; records a problem at `path` if unknown.
fn resolve_state(
    problems: &mut Vec<Problem>,
    path: String,
    state: &StateRef,
    names: &[String],
) -> Option<usize> {
    match state {
        StateRef::Index(i) if *i < names.len() => Some(*i),
        StateRef::Index(i) => {
            problems.push(Problem::new(
                path,
                format!(
                    "state index {i} is out of range (the file has {} states)",
                    names.len()
                ),
            ));
            None
        }
        StateRef::Name(n) => {
            let found = names.iter().position(|m| m == n);
            if found.is_none() {
                problems.push(Problem::new(path, format!("unknown state `{n}`")));
            }
            found
        }
    }
}

impl ConstraintsSection {
    /// Validates the section against the named states and actions and resolves it into
    /// engine constraints (capacities first, then the linear rows) with the JSON path of
    /// each; `admissible(s, a)` says whether action `a` is admissible in state `s`.
    pub(super) fn resolve(
        &self,
        problems: &mut Vec<Problem>,
        states: &[String],
        actions: &[String],
        admissible: impl Fn(usize, usize) -> bool,
    ) -> Vec<(Constraint, String)> {
        let mut out = Vec::new();
        for (i, c) in self.capacities.iter().enumerate() {
            let path = format!("constraints.capacities[{i}]");
            let state = resolve_state(problems, format!("{path}.state"), &c.state, states);
            let ok = check_capacity(problems, format!("{path}.capacity"), c.capacity);
            if let (Some(state), true) = (state, ok) {
                out.push((
                    Constraint::Capacity {
                        state,
                        capacity: c.capacity,
                    },
                    path,
                ));
            }
        }
        for (i, row) in self.linear.iter().enumerate() {
            let path = format!("constraints.linear[{i}]");
            let before = problems.len();
            if row.terms.is_empty() {
                problems.push(Problem::new(
                    format!("{path}.terms"),
                    "a linear row needs at least one term",
                ));
            }
            if !row.bound.is_finite() {
                problems.push(Problem::new(
                    format!("{path}.bound"),
                    format!("the bound must be a finite number, got {}", row.bound),
                ));
            }
            let mut terms = Vec::new();
            for (k, t) in row.terms.iter().enumerate() {
                let tp = format!("{path}.terms[{k}]");
                let state = resolve_state(problems, format!("{tp}.state"), &t.state, states);
                let action = actions.iter().position(|a| *a == t.action);
                if action.is_none() {
                    problems.push(Problem::new(
                        format!("{tp}.action"),
                        format!("unknown action `{}`", t.action),
                    ));
                }
                if !t.weight.is_finite() {
                    problems.push(Problem::new(
                        format!("{tp}.weight"),
                        format!("the weight must be a finite number, got {}", t.weight),
                    ));
                }
                if let (Some(s), Some(a)) = (state, action) {
                    if !admissible(s, a) {
                        problems.push(Problem::new(
                            tp.clone(),
                            format!(
                                "action `{}` is not admissible in state `{}` (no transition from it)",
                                actions[a], states[s]
                            ),
                        ));
                    }
                    terms.push(LinearTerm {
                        state: s,
                        action: a,
                        weight: t.weight,
                    });
                }
            }
            if problems.len() == before {
                out.push((
                    Constraint::Linear {
                        terms,
                        bound: row.bound,
                    },
                    path,
                ));
            }
        }
        out
    }
}

impl UavCapacity {
    /// Validates the capacity against `k` UAVs and resolves it into one capacity constraint
    /// per UAV state (`uav_states[j]`), with the JSON path of each.
    pub(super) fn resolve(
        &self,
        problems: &mut Vec<Problem>,
        uav_states: &[usize],
    ) -> Vec<(Constraint, String)> {
        let values: Vec<(f64, String)> = match self {
            UavCapacity::Uniform(c) => uav_states
                .iter()
                .map(|_| (*c, "capacity".to_string()))
                .collect(),
            UavCapacity::PerUav(list) => {
                if list.len() != uav_states.len() {
                    problems.push(Problem::new(
                        "capacity",
                        format!(
                            "{} capacities for {} UAVs (give one number for all, or one per UAV)",
                            list.len(),
                            uav_states.len()
                        ),
                    ));
                    return Vec::new();
                }
                list.iter()
                    .enumerate()
                    .map(|(j, c)| (*c, format!("capacity[{j}]")))
                    .collect()
            }
        };
        let mut out = Vec::new();
        let mut reported = false;
        for ((c, path), &state) in values.into_iter().zip(uav_states) {
            // a uniform value is reported once
            if !(c.is_finite() && c >= 0.0) && reported {
                continue;
            }
            if check_capacity(problems, path.clone(), c) {
                out.push((Constraint::Capacity { state, capacity: c }, path));
            } else {
                reported = matches!(self, UavCapacity::Uniform(_));
            }
        }
        out
    }
}

/// Checks that some policy satisfies `constraints` on `model` (the engine's bounds and
/// feasibility LP); an infeasible or nearly infeasible set becomes a problem naming the
/// constraints involved by their JSON paths and states (`state_name`).
pub(super) fn check_feasible(
    model: &dyn ParaSdm,
    constraints: &[(Constraint, String)],
    state_name: impl Fn(usize) -> String,
) -> Result<(), FormatError> {
    if constraints.is_empty() {
        return Ok(());
    }
    let invalid = |e: Error| FormatError::Invalid(vec![Problem::new("", e.to_string())]);
    let compiled = CompiledModel::new(model).map_err(invalid)?;
    let list: Vec<Constraint> = constraints.iter().map(|(c, _)| c.clone()).collect();
    let e = match ConstrainedPolicySolver::new(&compiled, &list, PolicySettings::default()) {
        Ok(_) => return Ok(()),
        Err(e) => e,
    };
    let (Error::InfeasibleConstraints {
        constraints: names, ..
    }
    | Error::NearlyInfeasibleConstraints {
        constraints: names, ..
    }) = &e
    else {
        return Err(invalid(e));
    };
    let named = named_indices(names);
    let describe = |j: usize| {
        let (c, path) = &constraints[j];
        match c {
            Constraint::Capacity { state, capacity } => format!(
                "#{j} = {path} (capacity {capacity} of `{}`)",
                state_name(*state)
            ),
            Constraint::Linear { bound, .. } => format!("#{j} = {path} (bound {bound})"),
        }
    };
    let path = match named.as_slice() {
        [j] => constraints[*j].1.clone(),
        _ if constraints.iter().all(|(_, p)| p.starts_with("capacity")) => "capacity".into(),
        _ => "constraints".into(),
    };
    let which: Vec<String> = named.iter().map(|&j| describe(j)).collect();
    Err(FormatError::Invalid(vec![Problem::new(
        path,
        format!("{e}; where {}", which.join(", ")),
    )]))
}

/// The indices `j` of the engine's constraint names `#j: …` in an error message.
fn named_indices(names: &str) -> Vec<usize> {
    let mut out = Vec::new();
    for part in names.split('#').skip(1) {
        let digits: String = part.chars().take_while(char::is_ascii_digit).collect();
        if let Ok(j) = digits.parse::<usize>() {
            if part[digits.len()..].starts_with(':') && !out.contains(&j) {
                out.push(j);
            }
        }
    }
    out
}
