//! Validation of a [`TabularModel`] and the [`TabularSdm`] it compiles to.

use std::collections::HashMap;
use std::fmt;

use super::constraints::check_feasible;
use super::error::{FormatError, Problem};
use super::tabular::{CostTerm, Dynamics, Endpoint, ParameterRole, TabularModel};
use crate::capacity::Constraint;
use crate::model::compiled::PROBABILITY_SUM_TOLERANCE;
use crate::model::geometry::squared_distance;
use crate::{CompiledModel, CostGradient, Error, Owner, ParaSdm, Parameters, Role};

/// A resolved cost term (indices instead of names).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Term {
    Constant(f64),
    Squared {
        x: Endpoint,
        y: Endpoint,
        w: f64,
    },
    Distance {
        x: Endpoint,
        y: Endpoint,
        w: f64,
        eps2: f64,
    },
}

/// One admissible `(from, action)` row.
#[derive(Debug, Clone, PartialEq)]
struct Row {
    /// Index of the row in the file's `transitions` list.
    file_index: usize,
    to: Vec<(usize, f64)>,
    terms: Vec<Term>,
}

/// A validated tabular model, ready for the engine: it implements [`ParaSdm`].
///
/// Built by [`TabularModel::compile`]; state and action indices follow the order of the
/// file's `states` and `actions` lists.
#[derive(Debug, Clone, PartialEq)]
pub struct TabularSdm {
    name: Option<String>,
    state_names: Vec<String>,
    action_names: Vec<String>,
    gamma: f64,
    terminal: Vec<bool>,
    weights: Vec<f64>,
    /// `(action, row)` pairs of each state, in file order.
    state_rows: Vec<Vec<(usize, usize)>>,
    rows: Vec<Row>,
    params: Parameters,
    state_dynamics: Vec<Option<Dynamics>>,
    action_dynamics: Vec<Option<Dynamics>>,
    /// The file's constraints and their JSON paths.
    constraints: Vec<Constraint>,
    constraint_paths: Vec<String>,
}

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

impl TabularSdm {
    /// The model's `name`, if the file gave one.
    pub fn name(&self) -> Option<&str> {
        self.name.as_deref()
    }

    /// State names, by index.
    pub fn state_names(&self) -> &[String] {
        &self.state_names
    }

    /// Action names, by index.
    pub fn action_names(&self) -> &[String] {
        &self.action_names
    }

    /// The file's policy constraints (capacities first, then linear rows); empty without a
    /// `constraints` section.
    pub fn constraints(&self) -> &[Constraint] {
        &self.constraints
    }

    /// The JSON path of each constraint (e.g. `constraints.capacities[0]`).
    pub fn constraint_paths(&self) -> &[String] {
        &self.constraint_paths
    }

    /// Index of the state called `name`.
    pub fn state_index(&self, name: &str) -> Option<usize> {
        self.state_names.iter().position(|n| n == name)
    }

    /// Index of the action called `name`.
    pub fn action_index(&self, name: &str) -> Option<usize> {
        self.action_names.iter().position(|n| n == name)
    }

    /// Name of a parameter block's owner.
    pub fn owner_name(&self, owner: Owner) -> &str {
        match owner {
            Owner::State(s) => &self.state_names[s],
            Owner::Action(a) => &self.action_names[a],
        }
    }

    /// Counts of states, actions, transitions and parameters.
    pub fn summary(&self) -> ModelSummary {
        ModelSummary::of(self)
    }

    fn row(&self, s: usize, a: usize) -> Option<&Row> {
        self.state_rows
            .get(s)?
            .iter()
            .find(|(action, _)| *action == a)
            .map(|&(_, r)| &self.rows[r])
    }

    fn endpoint<'p>(
        &self,
        e: Endpoint,
        s: usize,
        a: usize,
        next: usize,
        p: &'p Parameters,
    ) -> &'p [f64] {
        match e {
            Endpoint::From => p.zeta(s),
            Endpoint::Action => p.eta(a),
            Endpoint::To => p.zeta(next),
        }
    }

    fn owner(e: Endpoint, s: usize, a: usize, next: usize) -> Owner {
        match e {
            Endpoint::From => Owner::State(s),
            Endpoint::Action => Owner::Action(a),
            Endpoint::To => Owner::State(next),
        }
    }
}

impl ParaSdm for TabularSdm {
    fn num_states(&self) -> usize {
        self.state_names.len()
    }

    fn num_actions(&self) -> usize {
        self.action_names.len()
    }

    fn discount(&self) -> f64 {
        self.gamma
    }

    fn is_terminal(&self, s: usize) -> bool {
        self.terminal.get(s).copied().unwrap_or(false)
    }

    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        if let Some(rows) = self.state_rows.get(s) {
            out.extend(rows.iter().map(|&(a, _)| a));
        }
    }

    fn transitions(&self, s: usize, a: usize, _params: &Parameters, out: &mut Vec<(usize, f64)>) {
        if let Some(row) = self.row(s, a) {
            out.extend_from_slice(&row.to);
        }
    }

    fn parameters(&self) -> Parameters {
        self.params.clone()
    }

    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        let Some(row) = self.row(s, a) else {
            return 0.0;
        };
        row.terms
            .iter()
            .map(|term| match *term {
                Term::Constant(c) => c,
                Term::Squared { x, y, w } => {
                    w * squared_distance(
                        self.endpoint(x, s, a, next, p),
                        self.endpoint(y, s, a, next, p),
                    )
                }
                Term::Distance { x, y, w, eps2 } => {
                    let d2 = squared_distance(
                        self.endpoint(x, s, a, next, p),
                        self.endpoint(y, s, a, next, p),
                    );
                    w * (d2 + eps2).sqrt()
                }
            })
            .sum()
    }

    fn cost_gradient(
        &self,
        s: usize,
        a: usize,
        next: usize,
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        let Some(row) = self.row(s, a) else {
            return;
        };
        for term in &row.terms {
            // ∂(w d²)/∂x = 2w (x − y), ∂(w √(d² + ε²))/∂x = w (x − y) / √(d² + ε²)
            let (x, y, weight) = match *term {
                Term::Constant(_) => continue,
                Term::Squared { x, y, w } => (x, y, w),
                Term::Distance { x, y, w, eps2 } => {
                    let d2 = squared_distance(
                        self.endpoint(x, s, a, next, p),
                        self.endpoint(y, s, a, next, p),
                    );
                    (x, y, 0.5 * (w / (d2 + eps2).sqrt()))
                }
            };
            let (xv, yv) = (
                self.endpoint(x, s, a, next, p),
                self.endpoint(y, s, a, next, p),
            );
            let (xo, yo) = (Self::owner(x, s, a, next), Self::owner(y, s, a, next));
            grad.add_squared_distance(xo, xv, yo, yv, weight);
        }
    }

    fn prescribed_velocity(&self, params: &Parameters, t: f64, velocity: &mut [f64]) {
        let blocks: Vec<_> = params.blocks().collect();
        for (owner, role, range) in blocks {
            if role != Role::Prescribed || range.end > velocity.len() {
                continue;
            }
            let dynamics = match owner {
                Owner::State(s) => self.state_dynamics.get(s),
                Owner::Action(a) => self.action_dynamics.get(a),
            };
            if let Some(Some(d)) = dynamics {
                let x = &params.as_slice()[range.clone()];
                d.velocity(x, t, &mut velocity[range]);
            }
        }
    }

    fn state_weight(&self, s: usize) -> f64 {
        self.weights.get(s).copied().unwrap_or(1.0)
    }
}

/// Formats a number for a message, rounded to 12 significant decimals (`0.97`, not
/// `0.9700000000000001`).
pub(crate) fn fmt_num(x: f64) -> String {
    if !x.is_finite() || x == 0.0 {
        return format!("{x}");
    }
    let digits = 12 - (x.abs().log10().floor() as i32);
    if !(0..=300).contains(&digits) {
        return format!("{x}");
    }
    let scale = 10f64.powi(digits);
    format!("{}", (x * scale).round() / scale)
}

fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.chars().enumerate() {
        cur[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

/// `unknown state `x`` plus the closest known name, if one is close.
fn unknown(what: &str, name: &str, known: &[String]) -> String {
    let best = known
        .iter()
        .map(|k| (levenshtein(name, k), k))
        .min_by_key(|(d, _)| *d);
    match best {
        Some((d, k)) if d <= 1.max(name.chars().count() / 3) && d < name.chars().count() => {
            format!("unknown {what} `{name}` (did you mean `{k}`?)")
        }
        _ if known.is_empty() => format!("unknown {what} `{name}` (the model has no {what}s)"),
        _ => format!("unknown {what} `{name}`"),
    }
}

fn role_name(role: ParameterRole) -> &'static str {
    match role {
        ParameterRole::Fixed => "fixed",
        ParameterRole::Prescribed => "prescribed",
        ParameterRole::Manipulable => "manipulable",
    }
}

fn check_finite(problems: &mut Vec<Problem>, path: &str, values: &[f64]) {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        problems.push(Problem::new(
            format!("{path}[{i}]"),
            format!("{} is not a finite number", values[i]),
        ));
    }
}

fn check_len(problems: &mut Vec<Problem>, path: &str, what: &str, len: usize, dim: usize) -> bool {
    if len == dim {
        true
    } else {
        problems.push(Problem::new(
            path,
            format!("{what} has {len} entries but the block has {dim} components"),
        ));
        false
    }
}

/// Checks dynamics `d` of a block of length `dim` at `path`.
pub(super) fn check_dynamics(problems: &mut Vec<Problem>, path: &str, d: &Dynamics, dim: usize) {
    match d {
        Dynamics::ConstantVelocity { velocity } => {
            let p = format!("{path}.constant_velocity.velocity");
            if check_len(problems, &p, "the velocity", velocity.len(), dim) {
                check_finite(problems, &p, velocity);
            }
        }
        Dynamics::Linear { a, b } => {
            let p = format!("{path}.linear.a");
            if check_len(problems, &p, "the matrix A", a.len(), dim) {
                for (i, row) in a.iter().enumerate() {
                    let pr = format!("{p}[{i}]");
                    if check_len(problems, &pr, "this row of A", row.len(), dim) {
                        check_finite(problems, &pr, row);
                    }
                }
            }
            if let Some(b) = b {
                let p = format!("{path}.linear.b");
                if check_len(problems, &p, "the offset b", b.len(), dim) {
                    check_finite(problems, &p, b);
                }
            }
        }
        Dynamics::Circular {
            center,
            angular_speed,
        } => {
            if dim < 2 {
                problems.push(Problem::new(
                    format!("{path}.circular"),
                    format!("a circular orbit needs a block of at least 2 components, this one has {dim}"),
                ));
            }
            check_finite(problems, &format!("{path}.circular.center"), center);
            if !angular_speed.is_finite() {
                problems.push(Problem::new(
                    format!("{path}.circular.angular_speed"),
                    format!("{angular_speed} is not a finite number"),
                ));
            }
        }
        Dynamics::Waypoints { points } => {
            let p = format!("{path}.waypoints.points");
            if points.len() < 2 {
                problems.push(Problem::new(
                    &p,
                    format!(
                        "piecewise-linear motion needs at least 2 waypoints, got {}",
                        points.len()
                    ),
                ));
            }
            for (i, w) in points.iter().enumerate() {
                let pt = format!("{p}[{i}].t");
                if !w.t.is_finite() {
                    problems.push(Problem::new(&pt, format!("{} is not a finite time", w.t)));
                } else if i > 0 && points[i - 1].t.is_finite() && w.t <= points[i - 1].t {
                    problems.push(Problem::new(
                        &pt,
                        format!(
                            "waypoint times must increase strictly: {} follows {}",
                            fmt_num(w.t),
                            fmt_num(points[i - 1].t)
                        ),
                    ));
                }
                let pp = format!("{p}[{i}].position");
                if check_len(problems, &pp, "the position", w.position.len(), dim) {
                    check_finite(problems, &pp, &w.position);
                }
            }
        }
    }
}

/// What validation needs to know about a block owner (a state or an action).
struct BlockSpec<'a> {
    path: String,
    name: &'a str,
    parameters: &'a [f64],
    role: ParameterRole,
    dynamics: Option<&'a Dynamics>,
}

/// Checks names, parameter lengths, roles and dynamics of states or actions; returns the
/// common block length (that of the first).
fn check_blocks(problems: &mut Vec<Problem>, what: &str, list: &[BlockSpec]) -> usize {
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
                    if what == "state" { "states" } else { "actions" }
                ),
            ));
        } else {
            first_at.insert(b.name, i);
        }
        let pp = format!("{}.parameters", b.path);
        if b.parameters.len() != dim {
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
        if b.role != ParameterRole::Fixed && b.parameters.is_empty() {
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
            (ParameterRole::Prescribed, None) => problems.push(Problem::new(
                &dp,
                format!(
                    "{what} `{}` is prescribed but has no `dynamics` (constant_velocity, linear, circular or waypoints)",
                    b.name
                ),
            )),
            (ParameterRole::Prescribed, Some(d)) => {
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

fn endpoint_name(e: Endpoint) -> &'static str {
    match e {
        Endpoint::From => "from",
        Endpoint::Action => "action",
        Endpoint::To => "to",
    }
}

impl TabularModel {
    /// Validates the model, collecting every problem with its JSON path, and compiles it into
    /// a [`TabularSdm`]. The engine's own checks ([`CompiledModel::new`], e.g. that with
    /// γ = 1 every state can reach a terminal state) run last and are reported the same way.
    pub fn compile(&self) -> Result<TabularSdm, FormatError> {
        let mut problems = Vec::new();
        let sdm = self.build(&mut problems);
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

    fn build(&self, problems: &mut Vec<Problem>) -> TabularSdm {
        let gamma = self.discount;
        if !(gamma.is_finite() && gamma > 0.0 && gamma <= 1.0) {
            problems.push(Problem::new(
                "discount",
                format!("the discount γ = {gamma} must lie in (0, 1]"),
            ));
        }
        if self.states.is_empty() {
            problems.push(Problem::new("states", "a model needs at least one state"));
        }
        if self.actions.is_empty() {
            problems.push(Problem::new("actions", "a model needs at least one action"));
        }
        let state_blocks: Vec<BlockSpec> = self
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
        let state_dim = check_blocks(problems, "state", &state_blocks);
        let action_blocks: Vec<BlockSpec> = self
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
        let action_dim = check_blocks(problems, "action", &action_blocks);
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

        let state_names: Vec<String> = self.states.iter().map(|s| s.name.clone()).collect();
        let action_names: Vec<String> = self.actions.iter().map(|a| a.name.clone()).collect();
        let state_of: HashMap<&str, usize> = state_names
            .iter()
            .enumerate()
            .rev()
            .map(|(i, n)| (n.as_str(), i))
            .collect();
        let action_of: HashMap<&str, usize> = action_names
            .iter()
            .enumerate()
            .rev()
            .map(|(i, n)| (n.as_str(), i))
            .collect();
        if state_dim > 0 && action_dim > 0 {
            for (i, a) in self.actions.iter().enumerate() {
                if state_of.contains_key(a.name.as_str()) {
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

        let n = self.states.len();
        let mut state_rows: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
        let mut row_at: HashMap<(usize, usize), usize> = HashMap::new();
        let mut rows = Vec::with_capacity(self.transitions.len());
        for (k, t) in self.transitions.iter().enumerate() {
            let path = format!("transitions[{k}]");
            let from = state_of.get(t.from.as_str()).copied();
            match from {
                None => problems.push(Problem::new(
                    format!("{path}.from"),
                    unknown("state", &t.from, &state_names),
                )),
                Some(s) if self.states[s].terminal => problems.push(Problem::new(
                    format!("{path}.from"),
                    format!(
                        "state `{}` is terminal: nothing leaves a terminal state (remove this row or drop `terminal`)",
                        t.from
                    ),
                )),
                Some(_) => {}
            }
            let action = action_of.get(t.action.as_str()).copied();
            if action.is_none() {
                problems.push(Problem::new(
                    format!("{path}.action"),
                    unknown("action", &t.action, &action_names),
                ));
            }
            if t.to.is_empty() {
                problems.push(Problem::new(
                    format!("{path}.to"),
                    "a transition needs at least one successor",
                ));
            }
            let mut to = Vec::with_capacity(t.to.len());
            let mut probs_ok = true;
            let mut sum = 0.0;
            let mut seen: HashMap<usize, usize> = HashMap::new();
            for (i, succ) in t.to.iter().enumerate() {
                let sp = format!("{path}.to[{i}]");
                match state_of.get(succ.state.as_str()) {
                    None => problems.push(Problem::new(
                        format!("{sp}.state"),
                        unknown("state", &succ.state, &state_names),
                    )),
                    Some(&next) => {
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
                }
                let p = succ.prob;
                let reason = if !p.is_finite() {
                    Some(format!("probability {p} is not a finite number"))
                } else if p < 0.0 {
                    Some(format!("probability {} is negative", fmt_num(p)))
                } else if p > 1.0 {
                    Some(format!("probability {} exceeds 1", fmt_num(p)))
                } else {
                    None
                };
                match reason {
                    Some(r) => {
                        probs_ok = false;
                        problems.push(Problem::new(format!("{sp}.prob"), r));
                    }
                    None => sum += p,
                }
            }
            if probs_ok && !t.to.is_empty() && (sum - 1.0).abs() > PROBABILITY_SUM_TOLERANCE {
                problems.push(Problem::new(
                    format!("{path}.to"),
                    format!(
                        "probabilities sum to {}, not 1 (tolerance {PROBABILITY_SUM_TOLERANCE:e})",
                        fmt_num(sum)
                    ),
                ));
            }
            let mut terms = Vec::with_capacity(t.cost.len());
            for (j, term) in t.cost.iter().enumerate() {
                let cp = format!("{path}.cost[{j}]");
                if let Some(term) = check_term(problems, &cp, term, state_dim, action_dim) {
                    terms.push(term);
                }
            }
            if let (Some(s), Some(a)) = (from, action) {
                if let Some(j) = row_at.insert((s, a), k) {
                    problems.push(Problem::new(
                        &path,
                        format!(
                            "(from `{}`, action `{}`) already has a row at transitions[{j}]: one row per pair, merge them",
                            t.from, t.action
                        ),
                    ));
                    row_at.insert((s, a), j);
                } else {
                    state_rows[s].push((a, rows.len()));
                    rows.push(Row {
                        file_index: k,
                        to,
                        terms,
                    });
                }
            }
        }
        for (i, s) in self.states.iter().enumerate() {
            let referenced = self.transitions.iter().any(|t| t.from == s.name);
            if !s.terminal && state_rows[i].is_empty() && !referenced {
                problems.push(Problem::new(
                    format!("states[{i}]"),
                    format!(
                        "state `{}` is not terminal but has no transitions: add a row with \"from\": \"{}\" or mark it terminal",
                        s.name, s.name
                    ),
                ));
            }
        }
        if let Some(solver) = &self.solver {
            solver.validate("solver", problems);
        }
        let (constraints, constraint_paths): (Vec<Constraint>, Vec<String>) = self
            .constraints
            .as_ref()
            .map(|c| {
                c.resolve(problems, &state_names, &action_names, |s, a| {
                    state_rows[s].iter().any(|&(b, _)| b == a)
                })
            })
            .unwrap_or_default()
            .into_iter()
            .unzip();

        let mut params = Parameters::new(n, state_dim, self.actions.len(), action_dim);
        for (i, s) in self.states.iter().enumerate() {
            if s.parameters.len() == state_dim {
                params.zeta_mut(i).copy_from_slice(&s.parameters);
            }
            params.set_state_role(i, s.role.into());
        }
        for (i, a) in self.actions.iter().enumerate() {
            if a.parameters.len() == action_dim {
                params.eta_mut(i).copy_from_slice(&a.parameters);
            }
            params.set_action_role(i, a.role.into());
        }
        TabularSdm {
            name: self.name.clone(),
            state_names,
            action_names,
            gamma,
            terminal: self.states.iter().map(|s| s.terminal).collect(),
            weights: self
                .states
                .iter()
                .map(|s| s.weight.unwrap_or(1.0))
                .collect(),
            state_rows,
            rows,
            params,
            state_dynamics: self.states.iter().map(|s| s.dynamics.clone()).collect(),
            action_dynamics: self.actions.iter().map(|a| a.dynamics.clone()).collect(),
            constraints,
            constraint_paths,
        }
    }
}

fn check_term(
    problems: &mut Vec<Problem>,
    path: &str,
    term: &CostTerm,
    state_dim: usize,
    action_dim: usize,
) -> Option<Term> {
    let dim_of = |e: Endpoint| match e {
        Endpoint::From | Endpoint::To => state_dim,
        Endpoint::Action => action_dim,
    };
    let check_pair = |problems: &mut Vec<Problem>, p: String, [x, y]: [Endpoint; 2]| -> bool {
        if x == y {
            problems.push(Problem::new(
                p,
                format!(
                    "both ends are `{}`: the distance of a vector to itself is always 0",
                    endpoint_name(x)
                ),
            ));
            return false;
        }
        let (dx, dy) = (dim_of(x), dim_of(y));
        if dx != dy || dx == 0 {
            problems.push(Problem::new(
                p,
                format!(
                    "dimension mismatch: `{}` has {dx} parameters and `{}` has {dy}; a distance needs two non-empty vectors of one length",
                    endpoint_name(x),
                    endpoint_name(y)
                ),
            ));
            return false;
        }
        true
    };
    let check_weight = |problems: &mut Vec<Problem>, p: String, w: f64| -> bool {
        if w.is_finite() {
            true
        } else {
            problems.push(Problem::new(
                p,
                format!("the weight {w} is not a finite number"),
            ));
            false
        }
    };
    match term {
        CostTerm::Constant(c) => {
            if c.is_finite() {
                Some(Term::Constant(*c))
            } else {
                problems.push(Problem::new(
                    format!("{path}.constant"),
                    format!("the constant cost {c} is not a finite number"),
                ));
                None
            }
        }
        CostTerm::SquaredDistance(t) => {
            let p = format!("{path}.squared_distance");
            let pair = check_pair(problems, format!("{p}.between"), t.between);
            let weight = check_weight(problems, format!("{p}.weight"), t.weight);
            (pair && weight).then_some(Term::Squared {
                x: t.between[0],
                y: t.between[1],
                w: t.weight,
            })
        }
        CostTerm::Distance(t) => {
            let p = format!("{path}.distance");
            let pair = check_pair(problems, format!("{p}.between"), t.between);
            let weight = check_weight(problems, format!("{p}.weight"), t.weight);
            let eps_ok = t.epsilon.is_finite() && t.epsilon > 0.0;
            if !eps_ok {
                problems.push(Problem::new(
                    format!("{p}.epsilon"),
                    format!(
                        "the smoothing length ε = {} must be positive and finite",
                        t.epsilon
                    ),
                ));
            }
            (pair && weight && eps_ok).then_some(Term::Distance {
                x: t.between[0],
                y: t.between[1],
                w: t.weight,
                eps2: t.epsilon * t.epsilon,
            })
        }
    }
}

/// Turns an engine error about a compiled tabular model into a problem naming states.
pub(crate) fn engine_problem(sdm: &TabularSdm, e: &Error) -> Problem {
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
                .row(*s, *a)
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
        Error::InvalidDiscount { gamma } => Problem::new(
            "discount",
            format!("the discount γ = {gamma} must lie in (0, 1]"),
        ),
        other => Problem::new("", other.to_string()),
    }
}
