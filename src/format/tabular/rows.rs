//! The transition rows of a tabular file: names resolved to indices, probabilities checked,
//! one row per `(from, action)` pair.

use std::collections::hash_map::Entry;
use std::collections::HashMap;

use super::super::checks::fmt_num;
use super::super::error::Problem;
use super::super::names::Names;
use super::probability::{resolve_probability, Prob, Scope};
use super::sdm::{Row, RowTable};
use super::terms::resolve_term;
use super::{Successor, TabularModel, TransitionSpec};
use crate::model::compiled::PROBABILITY_SUM_TOLERANCE;

impl TabularModel {
    /// Resolves every transition row; a row with an unknown source or action, or a second
    /// row of a pair, is left out of the table (and reported).
    pub(super) fn resolve_rows(
        &self,
        problems: &mut Vec<Problem>,
        scope: &Scope,
        actions: &Names,
    ) -> RowTable {
        let (states, dims) = (scope.states, scope.dims);
        let mut table = RowTable::new(self.states.len());
        let mut row_at: HashMap<(usize, usize), usize> = HashMap::new();
        for (k, t) in self.transitions.iter().enumerate() {
            let path = format!("transitions[{k}]");
            let from = self.resolve_source(problems, &path, t, states);
            let action = actions.resolve(problems, format!("{path}.action"), &t.action);
            let (to, probs) = resolve_successors(problems, &path, &t.to, scope);
            let terms = t
                .cost
                .iter()
                .enumerate()
                .filter_map(|(j, term)| {
                    resolve_term(problems, &format!("{path}.cost[{j}]"), term, dims)
                })
                .collect();
            let (Some(s), Some(a)) = (from, action) else {
                continue;
            };
            match row_at.entry((s, a)) {
                Entry::Occupied(first) => problems.push(Problem::new(
                    &path,
                    format!(
                        "(from `{}`, action `{}`) already has a row at transitions[{}]: one row per pair, merge them",
                        t.from,
                        t.action,
                        first.get()
                    ),
                )),
                Entry::Vacant(slot) => {
                    slot.insert(k);
                    let row = Row {
                        file_index: k,
                        to,
                        dependent: probs.iter().any(Prob::depends_on_parameters),
                        probs,
                        terms,
                    };
                    table.push(s, a, row);
                }
            }
        }
        table
    }

    /// The row's source state: a known, non-terminal state.
    fn resolve_source(
        &self,
        problems: &mut Vec<Problem>,
        path: &str,
        t: &TransitionSpec,
        states: &Names,
    ) -> Option<usize> {
        let from = states.resolve(problems, format!("{path}.from"), &t.from)?;
        if self.states[from].terminal {
            problems.push(Problem::new(
                format!("{path}.from"),
                format!(
                    "state `{}` is terminal: nothing leaves a terminal state (remove this row or drop `terminal`)",
                    t.from
                ),
            ));
        }
        Some(from)
    }

    /// Checks that every non-terminal state has a row (or is named as the source of one
    /// that had another problem).
    pub(super) fn check_states_have_rows(&self, problems: &mut Vec<Problem>, table: &RowTable) {
        // a state named by some row's `from` (even one that did not resolve) is reported there
        let referenced: std::collections::HashSet<&str> =
            self.transitions.iter().map(|t| t.from.as_str()).collect();
        for (i, s) in self.states.iter().enumerate() {
            if !s.terminal
                && table.actions(i).next().is_none()
                && !referenced.contains(s.name.as_str())
            {
                problems.push(Problem::new(
                    format!("states[{i}]"),
                    format!(
                        "state `{}` is not terminal but has no transitions: add a row with \"from\": \"{}\" or mark it terminal",
                        s.name, s.name
                    ),
                ));
            }
        }
    }
}

/// The successors of the row at `path`: known states, each listed once, with probabilities
/// in `[0, 1]` that sum to 1 (within [`PROBABILITY_SUM_TOLERANCE`]), or expressions (at
/// most one `rest`, one softmax per row; their values are checked at the initial parameters
/// once the model is built).
fn resolve_successors(
    problems: &mut Vec<Problem>,
    path: &str,
    successors: &[Successor],
    scope: &Scope,
) -> (Vec<(usize, f64)>, Vec<Prob>) {
    let states = scope.states;
    if successors.is_empty() {
        problems.push(Problem::new(
            format!("{path}.to"),
            "a transition needs at least one successor",
        ));
    }
    let mut to = Vec::with_capacity(successors.len());
    let mut probs = Vec::with_capacity(successors.len());
    let mut expressions = false;
    let mut first_rest: Option<usize> = None;
    let mut first_softmax: Option<(usize, Prob)> = None;
    let mut probs_ok = true;
    let mut sum = 0.0;
    let mut seen: HashMap<usize, usize> = HashMap::new();
    for (i, succ) in successors.iter().enumerate() {
        let sp = format!("{path}.to[{i}]");
        if let Some(next) = states.resolve(problems, format!("{sp}.state"), &succ.state) {
            if let Some(j) = seen.insert(next, i) {
                problems.push(Problem::new(
                    format!("{sp}.state"),
                    format!(
                        "successor `{}` is listed twice in this row (also at {path}.to[{j}]): merge the entries",
                        succ.state
                    ),
                ));
            }
            to.push((next, succ.prob));
        }
        // an unknown successor (reported) keeps no entry; its probability is still checked
        let listed = to.len() > probs.len();
        if let Some(expr) = &succ.p {
            expressions = true;
            if succ.prob != 0.0 {
                problems.push(Problem::new(
                    format!("{sp}.prob"),
                    "give either `prob` or `p`, not both",
                ));
            }
            let q = resolve_probability(problems, &format!("{sp}.p"), expr, scope);
            match q {
                Some(Prob::Rest) => {
                    if let Some(j) = first_rest.replace(i) {
                        problems.push(Problem::new(
                            format!("{sp}.p"),
                            format!("a row has at most one `rest` (also at {path}.to[{j}])"),
                        ));
                    }
                }
                Some(q @ Prob::Softmax { .. }) => match first_softmax {
                    Some((j, first)) if first != q => problems.push(Problem::new(
                        format!("{sp}.p.softmax"),
                        format!("every softmax successor of a row carries the same values (see {path}.to[{j}])"),
                    )),
                    Some(_) => {}
                    None => first_softmax = Some((i, q)),
                },
                _ => {}
            }
            if listed {
                probs.push(q.unwrap_or(Prob::Constant(0.0)));
            }
            continue;
        }
        if listed {
            probs.push(Prob::Constant(succ.prob));
        }
        match probability_problem(succ.prob) {
            Some(reason) => {
                probs_ok = false;
                problems.push(Problem::new(format!("{sp}.prob"), reason));
            }
            None => sum += succ.prob,
        }
    }
    if probs_ok
        && !expressions
        && !successors.is_empty()
        && (sum - 1.0).abs() > PROBABILITY_SUM_TOLERANCE
    {
        problems.push(Problem::new(
            format!("{path}.to"),
            format!(
                "probabilities sum to {}, not 1 (tolerance {PROBABILITY_SUM_TOLERANCE:e})",
                fmt_num(sum)
            ),
        ));
    }
    (to, probs)
}

/// Why `p` is not a probability, if it is not one.
fn probability_problem(p: f64) -> Option<String> {
    if !p.is_finite() {
        Some(format!("probability {p} is not a finite number"))
    } else if p < 0.0 {
        Some(format!("probability {} is negative", fmt_num(p)))
    } else if p > 1.0 {
        Some(format!("probability {} exceeds 1", fmt_num(p)))
    } else {
        None
    }
}
