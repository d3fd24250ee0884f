//! [`ModelSummary`]: the counts of a model's parts, for one-line summaries.

use std::fmt;

use crate::{ParaSdm, Role};

/// Counts of a model's parts, for one-line summaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ModelSummary {
    /// Number of states.
    pub states: usize,
    /// Number of terminal states.
    pub terminal_states: usize,
    /// Number of actions.
    pub actions: usize,
    /// Number of admissible `(state, action)` rows.
    pub transitions: usize,
    /// Number of `(state, action, successor)` entries.
    pub successors: usize,
    /// `(blocks, components)` of fixed, prescribed and manipulable parameters.
    pub by_role: [(usize, usize); 3],
}

impl fmt::Display for ModelSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} states ({} terminal), {} actions, {} transitions ({} successors); parameter components by role:",
            self.states,
            self.terminal_states,
            self.actions,
            self.transitions,
            self.successors
        )?;
        for (name, &(blocks, comps)) in ["fixed", "prescribed", "manipulable"]
            .iter()
            .zip(&self.by_role)
        {
            let plural = if blocks == 1 { "" } else { "s" };
            write!(f, " {name} {comps} ({blocks} block{plural})")?;
            if *name != "manipulable" {
                write!(f, ",")?;
            }
        }
        Ok(())
    }
}

impl ModelSummary {
    /// The counts of any model.
    pub fn of(model: &dyn ParaSdm) -> Self {
        let n = model.num_states();
        let params = model.parameters();
        let mut actions = Vec::new();
        let mut out = Vec::new();
        let mut summary = ModelSummary {
            states: n,
            actions: model.num_actions(),
            ..Default::default()
        };
        for s in 0..n {
            if model.is_terminal(s) {
                summary.terminal_states += 1;
                continue;
            }
            actions.clear();
            model.admissible_actions(s, &mut actions);
            summary.transitions += actions.len();
            for &a in &actions {
                out.clear();
                model.transitions(s, a, &params, &mut out);
                summary.successors += out.len();
            }
        }
        for (_, role, range) in params.blocks() {
            let i = match role {
                Role::Fixed => 0,
                Role::Prescribed => 1,
                Role::Manipulable => 2,
            };
            summary.by_role[i].0 += 1;
            summary.by_role[i].1 += range.len();
        }
        summary
    }
}
