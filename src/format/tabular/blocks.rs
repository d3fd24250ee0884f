//! The parameter blocks of a tabular file's states, actions and environment: names, lengths,
//! roles and dynamics.

use std::collections::HashMap;

use super::super::checks::{check_dynamics, check_finite};
use super::super::error::Problem;
use super::{Dynamics, TabularModel};
use crate::Role;

/// The common block lengths: every state's ζ has `state` components, every action's η
/// `action` (0: no parameters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Dims {
    /// Length of ζ_s.
    pub(super) state: usize,
    /// Length of η_a.
    pub(super) action: usize,
}

impl TabularModel {
    /// Checks the states' blocks, then the actions'; returns the common lengths (those of
    /// the first state and the first action).
    pub(super) fn check_blocks(&self, problems: &mut Vec<Problem>) -> Dims {
        let states: Vec<BlockSpec> = self
            .states
            .iter()
            .enumerate()
            .map(|(i, s)| BlockSpec {
                path: format!("states[{i}]"),
                name: &s.name,
                parameters: &s.parameters,
                role: s.role,
                dynamics: s.dynamics.as_ref(),
            })
            .collect();
        let actions: Vec<BlockSpec> = self
            .actions
            .iter()
            .enumerate()
            .map(|(i, a)| BlockSpec {
                path: format!("actions[{i}]"),
                name: &a.name,
                parameters: &a.parameters,
                role: a.role,
                dynamics: a.dynamics.as_ref(),
            })
            .collect();
        Dims {
            state: check_blocks(problems, "state", &states, true),
            action: check_blocks(problems, "action", &actions, true),
        }
    }

    /// Checks the environment blocks (each of its own length, at least one component); returns
    /// their lengths.
    pub(super) fn check_environment(&self, problems: &mut Vec<Problem>) -> Vec<usize> {
        let blocks: Vec<BlockSpec> = self
            .environment
            .iter()
            .enumerate()
            .map(|(i, e)| BlockSpec {
                path: format!("environment[{i}]"),
                name: &e.name,
                parameters: &e.parameters,
                role: e.role,
                dynamics: e.dynamics.as_ref(),
            })
            .collect();
        check_blocks(problems, "environment block", &blocks, false);
        for (i, e) in self.environment.iter().enumerate() {
            let clash = self.states.iter().any(|s| s.name == e.name)
                || self.actions.iter().any(|a| a.name == e.name);
            if clash {
                problems.push(Problem::new(
                    format!("environment[{i}].name"),
                    format!(
                        "`{}` also names a state or an action: rename the block (results list parameters by owner name)",
                        e.name
                    ),
                ));
            }
            if e.parameters.is_empty() {
                problems.push(Problem::new(
                    format!("environment[{i}].parameters"),
                    format!("environment block `{}` has no parameters", e.name),
                ));
            }
        }
        self.environment
            .iter()
            .map(|e| e.parameters.len())
            .collect()
    }
}

/// What validation needs to know about a block owner (a state or an action).
struct BlockSpec<'a> {
    path: String,
    name: &'a str,
    parameters: &'a [f64],
    role: Role,
    dynamics: Option<&'a Dynamics>,
}

/// Checks names, parameter lengths (all that of the first if `same_length`), roles and
/// dynamics of states, actions or environment blocks; returns the first block's length.
fn check_blocks(
    problems: &mut Vec<Problem>,
    what: &str,
    list: &[BlockSpec],
    same_length: bool,
) -> usize {
    let dim = list.first().map_or(0, |b| b.parameters.len());
    let mut first_at: HashMap<&str, usize> = HashMap::new();
    for (i, b) in list.iter().enumerate() {
        if b.name.trim().is_empty() {
            problems.push(Problem::new(
                format!("{}.name", b.path),
                format!("a {what} name must not be empty"),
            ));
        } else if let Some(j) = first_at.get(b.name) {
            problems.push(Problem::new(
                format!("{}.name", b.path),
                format!(
                    "duplicate {what} name `{}` (already used by {}[{j}])",
                    b.name,
                    list_name(what)
                ),
            ));
        } else {
            first_at.insert(b.name, i);
        }
        let pp = format!("{}.parameters", b.path);
        if same_length && b.parameters.len() != dim {
            problems.push(Problem::new(
                &pp,
                format!(
                    "{what} `{}` has {} parameters but the first {what} has {dim}: every {what} carries a parameter vector of the same length",
                    b.name,
                    b.parameters.len()
                ),
            ));
        }
        check_finite(problems, &pp, b.parameters);
        if b.role != Role::Fixed && b.parameters.is_empty() {
            problems.push(Problem::new(
                format!("{}.role", b.path),
                format!(
                    "a {} block needs parameters, but {what} `{}` has none",
                    role_name(b.role),
                    b.name
                ),
            ));
        }
        let dp = format!("{}.dynamics", b.path);
        match (b.role, b.dynamics) {
            (Role::Prescribed, None) => problems.push(Problem::new(
                &dp,
                format!(
                    "{what} `{}` is prescribed but has no `dynamics` (constant_velocity, linear, circular or waypoints)",
                    b.name
                ),
            )),
            (Role::Prescribed, Some(d)) => {
                check_dynamics(problems, &dp, d, b.parameters.len())
            }
            (role, Some(_)) => problems.push(Problem::new(
                &dp,
                format!(
                    "only prescribed blocks have dynamics, but {what} `{}` is {}",
                    b.name,
                    role_name(role)
                ),
            )),
            (_, None) => {}
        }
    }
    dim
}

fn list_name(what: &str) -> &'static str {
    match what {
        "state" => "states",
        "action" => "actions",
        _ => "environment",
    }
}

fn role_name(role: Role) -> &'static str {
    match role {
        Role::Fixed => "fixed",
        Role::Prescribed => "prescribed",
        Role::Manipulable => "manipulable",
    }
}
