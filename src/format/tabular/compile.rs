//! [`TabularModel::compile`]: the validation pass over a tabular file and the [`TabularSdm`]
//! it builds.
//!
//! Every step records its problems with their JSON paths and goes on, so one pass reports
//! them all, in file order: the discount and sizes, the parameter blocks
//! ([`blocks`](super::blocks)), the state weights, the names, the transition rows
//! ([`rows`](super::rows), with their cost terms), the `solver` and `constraints` sections;
//! then the engine's own checks on the compiled model.

use super::super::checks::fmt_num;
use super::super::checks::{check_discount, discount_problem};
use super::super::constraints::check_feasible;
use super::super::error::{FormatError, Problem};
use super::super::names::Names;
use super::blocks::Dims;
use super::probability::Scope;
use super::sdm::{RowTable, TabularSdm};
use super::TabularModel;
use crate::capacity::Constraint;
use crate::model::compiled::PROBABILITY_SUM_TOLERANCE;
use crate::{CompiledModel, Error, Parameters};

impl TabularModel {
    /// Validates the model, collecting every problem with its JSON path, and compiles it into
    /// a [`TabularSdm`]. The engine's own checks ([`CompiledModel::new`], e.g. that with
    /// γ = 1 every state can reach a terminal state) run last and are reported the same way.
    pub fn compile(&self) -> Result<TabularSdm, FormatError> {
        let mut problems = Vec::new();
        let mut sdm = self.build(&mut problems);
        if problems.is_empty() {
            self.check_initial_probabilities(&mut problems, &mut sdm);
        }
        if !problems.is_empty() {
            return Err(FormatError::Invalid(problems));
        }
        if let Err(e) = CompiledModel::new(&sdm) {
            return Err(FormatError::Invalid(vec![engine_problem(&sdm, &e)]));
        }
        let pairs: Vec<(Constraint, String)> = sdm
            .constraints
            .iter()
            .cloned()
            .zip(sdm.constraint_paths.iter().cloned())
            .collect();
        check_feasible(&sdm, &pairs, |s| sdm.state_names[s].clone())?;
        Ok(sdm)
    }

    /// Runs every check of the file and builds the model from what passed; the model is
    /// meaningful only if no problem was recorded.
    fn build(&self, problems: &mut Vec<Problem>) -> TabularSdm {
        self.check_sizes(problems);
        let dims = self.check_blocks(problems);
        let environment_dims = self.check_environment(problems);
        self.check_weights(problems);
        let states = Names::new(
            "state",
            self.states.iter().map(|s| s.name.clone()).collect(),
        );
        let actions = Names::new(
            "action",
            self.actions.iter().map(|a| a.name.clone()).collect(),
        );
        self.check_owner_names(problems, &states, dims);
        let environment = Names::new(
            "environment block",
            self.environment.iter().map(|e| e.name.clone()).collect(),
        );
        let scope = Scope {
            states: &states,
            environment: &environment,
            dims,
            environment_dims: &environment_dims,
        };
        let table = self.resolve_rows(problems, &scope, &actions);
        self.check_states_have_rows(problems, &table);
        if let Some(solver) = &self.solver {
            solver.validate("solver", problems);
        }
        let (constraints, constraint_paths) =
            self.resolve_constraints(problems, &states, &actions, &table);
        TabularSdm {
            name: self.name.clone(),
            state_names: states.into_vec(),
            action_names: actions.into_vec(),
            gamma: self.discount,
            terminal: self.states.iter().map(|s| s.terminal).collect(),
            weights: self
                .states
                .iter()
                .map(|s| s.weight.unwrap_or(1.0))
                .collect(),
            table,
            params: self.parameters(dims),
            state_dynamics: self.states.iter().map(|s| s.dynamics.clone()).collect(),
            action_dynamics: self.actions.iter().map(|a| a.dynamics.clone()).collect(),
            environment_names: environment.into_vec(),
            environment_dynamics: self
                .environment
                .iter()
                .map(|e| e.dynamics.clone())
                .collect(),
            constraints,
            constraint_paths,
        }
    }

    /// The discount lies in `(0, 1]`; there are states and actions.
    fn check_sizes(&self, problems: &mut Vec<Problem>) {
        check_discount(problems, "discount", self.discount);
        if self.states.is_empty() {
            problems.push(Problem::new("states", "a model needs at least one state"));
        }
        if self.actions.is_empty() {
            problems.push(Problem::new("actions", "a model needs at least one action"));
        }
    }

    /// Every state weight ρ_s is finite and non-negative.
    fn check_weights(&self, problems: &mut Vec<Problem>) {
        for (i, s) in self.states.iter().enumerate() {
            if let Some(w) = s.weight {
                if !(w.is_finite() && w >= 0.0) {
                    problems.push(Problem::new(
                        format!("states[{i}].weight"),
                        format!("the weight ρ = {w} must be finite and non-negative"),
                    ));
                }
            }
        }
    }

    /// When states and actions both carry parameters, no name is both a state's and an
    /// action's (results list parameter blocks by owner name).
    fn check_owner_names(&self, problems: &mut Vec<Problem>, states: &Names, dims: Dims) {
        if dims.state == 0 || dims.action == 0 {
            return;
        }
        for (i, a) in self.actions.iter().enumerate() {
            if states.contains(&a.name) {
                problems.push(Problem::new(
                    format!("actions[{i}].name"),
                    format!(
                        "`{}` names both a state and an action, and both carry parameters: rename one (results list parameters by owner name)",
                        a.name
                    ),
                ));
            }
        }
    }

    /// The `constraints` section resolved against the names and the admissible rows, with
    /// the JSON path of each constraint.
    fn resolve_constraints(
        &self,
        problems: &mut Vec<Problem>,
        states: &Names,
        actions: &Names,
        table: &RowTable,
    ) -> (Vec<Constraint>, Vec<String>) {
        let Some(section) = &self.constraints else {
            return Default::default();
        };
        section
            .resolve(problems, states.as_slice(), actions.as_slice(), |s, a| {
                table.get(s, a).is_some()
            })
            .into_iter()
            .unzip()
    }

    /// The parameter vectors and roles of the file (a block of the wrong length, already
    /// reported, is left at zero).
    fn parameters(&self, dims: Dims) -> Parameters {
        let mut params = Parameters::new(
            self.states.len(),
            dims.state,
            self.actions.len(),
            dims.action,
        );
        for (i, s) in self.states.iter().enumerate() {
            if s.parameters.len() == dims.state {
                params.zeta_mut(i).copy_from_slice(&s.parameters);
            }
            params.set_state_role(i, s.role);
        }
        for (i, a) in self.actions.iter().enumerate() {
            if a.parameters.len() == dims.action {
                params.eta_mut(i).copy_from_slice(&a.parameters);
            }
            params.set_action_role(i, a.role);
        }
        for e in &self.environment {
            // a repeated name is reported by `check_environment`; its block is left out
            let _ = params.add_environment(&e.name, &e.parameters, e.role);
        }
        params
    }

    /// Evaluates every parameter-dependent row at the initial parameters: each probability in
    /// `[0, 1]`, the row summing to 1 (within [`PROBABILITY_SUM_TOLERANCE`]); stores the values.
    fn check_initial_probabilities(&self, problems: &mut Vec<Problem>, sdm: &mut TabularSdm) {
        use crate::ParaSdm;
        let params = sdm.parameters();
        let mut values = Vec::new();
        let mut filled = Vec::new();
        for (s, list) in sdm.table.by_state.iter().enumerate() {
            for &(a, r) in list {
                let row = &sdm.table.rows[r];
                if !row.dependent {
                    continue;
                }
                values.clear();
                sdm.transitions(s, a, &params, &mut values);
                let path = format!("transitions[{}].to", row.file_index);
                let mut sum = 0.0;
                for (i, &(_, q)) in values.iter().enumerate() {
                    if !(q.is_finite() && (0.0..=1.0 + PROBABILITY_SUM_TOLERANCE).contains(&q)) {
                        problems.push(Problem::new(
                            format!("{path}[{i}].p"),
                            format!(
                                "at the initial parameters this probability is {}, not in [0, 1]",
                                fmt_num(q)
                            ),
                        ));
                    }
                    sum += q;
                }
                if (sum - 1.0).abs() > PROBABILITY_SUM_TOLERANCE {
                    problems.push(Problem::new(
                        path,
                        format!(
                            "at the initial parameters the probabilities sum to {}, not 1 (give one successor `\"p\": \"rest\"`?)",
                            fmt_num(sum)
                        ),
                    ));
                }
                filled.push((r, values.clone()));
            }
        }
        for (r, v) in filled {
            sdm.table.rows[r].to = v;
        }
    }
}

/// Turns an engine error about a compiled tabular model into a problem naming states.
fn engine_problem(sdm: &TabularSdm, e: &Error) -> Problem {
    let state = |s: usize| {
        sdm.state_names
            .get(s)
            .map_or_else(|| format!("#{s}"), |n| format!("`{n}`"))
    };
    match e {
        Error::TerminalUnreachable { state: s } => Problem::new(
            format!("states[{s}]"),
            format!(
                "with discount 1 no policy reaches a terminal state from state {}: add a path to a terminal state or use a discount below 1",
                state(*s)
            ),
        ),
        Error::NonFiniteCost {
            state: s,
            action: a,
            next,
            value,
        } => {
            let k = sdm
                .table
                .get(*s, *a)
                .map_or_else(|| "?".to_string(), |r| r.file_index.to_string());
            let action = sdm.action_names.get(*a).map_or("?", |n| n.as_str());
            Problem::new(
                format!("transitions[{k}].cost"),
                format!(
                    "the cost from {} with `{action}` to {} is {value}, not a finite number (parameters too large?)",
                    state(*s),
                    state(*next)
                ),
            )
        }
        Error::Empty => Problem::new("states", "a model needs at least one state"),
        Error::InvalidDiscount { gamma } => discount_problem("discount", *gamma),
        other => Problem::new("", other.to_string()),
    }
}
