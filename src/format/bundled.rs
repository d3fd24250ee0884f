//! The kinds of the bundled models: `small_cells` ([`RelayNetwork::small_cells`]) and
//! `clustering` ([`Clustering`]).
//!
//! Both are written with coordinates only; the engine model (states, actions, costs) follows
//! from the Rust type. A small-cell file compiles to users `user-1…`, cells `cell-1…` and the
//! terminal `base`, with actions `to-cell-1…`, `to-base`; a clustering file to points
//! `point-1…` and the terminal `sink`, with actions (the facilities) `facility-1…`; a
//! clustering file whose points carry `dynamics` is a dynamic clustering / coverage model that
//! `parasdm simulate` runs.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::checks::{check_discount, check_dynamics};
use super::error::{FormatError, Problem};
use super::limits;
use super::settings::SolverSection;
use super::{FormatVersion, NamedModel};
use crate::capacity::Constraint;
use crate::dynamics::motion::Dynamics;
use crate::model::exclusion::Exclusion;
use crate::models::clustering::Clustering;
use crate::models::relay::{spread_out, RelayNetwork};
use crate::ParaSdm;

/// The tag of the small-cell kind: `"kind": "small_cells"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SmallCellsKind {
    /// Static 5G small cells.
    #[default]
    SmallCells,
}

/// The tag of the clustering kind: `"kind": "clustering"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ClusteringKind {
    /// Facility location / clustering.
    #[default]
    Clustering,
}

/// Static 5G small cells (`"kind": "small_cells"`): users at fixed positions `x_i`, cells to
/// place (manipulable `y_j`), a terminal base at `z`; every hop costs its squared length
/// `‖ζ_s - ζ_{s'}‖²`, no cell hops to itself, and `𝒱 = Σ_i V*(user i)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SmallCellsModel {
    /// Optional URI or path of the JSON Schema, for editors; ignored by the parser.
    #[serde(rename = "$schema", default, skip_serializing_if = "Option::is_none")]
    pub schema: Option<String>,
    /// The format version, always `"parasdm/1"`.
    pub format: FormatVersion,
    /// The model kind, `"small_cells"`.
    pub kind: SmallCellsKind,
    /// A short name for listings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// A one-line description.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// User positions `[x, y]` (at least one).
    pub users: Vec<Vec<f64>>,
    /// Base-station position `[x, y]`.
    pub base: Vec<f64>,
    /// Number of cells K ≥ 1; they start spread over the users (farthest-point sampling).
    /// Give this or `cell_positions` (or both, consistent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cells: Option<usize>,
    /// Initial cell positions `[x, y]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cell_positions: Option<Vec<Vec<f64>>>,
    /// Discount γ in (0, 1] (default 1, the paper's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub discount: Option<f64>,
    /// Default solver settings; command-line flags override them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solver: Option<SolverSection>,
}

/// Facility location / clustering (`"kind": "clustering"`): points `x_i`, K facilities with
/// manipulable positions `η_a`, one hop per point at cost `‖x_i - η_a‖²`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ClusteringModel {
    /// Optional URI or path of the JSON Schema, for editors; ignored by the parser.
    #[serde(rename = "$schema", default, skip_serializing_if = "Option::is_none")]
    pub schema: Option<String>,
    /// The format version, always `"parasdm/1"`.
    pub format: FormatVersion,
    /// The model kind, `"clustering"`.
    pub kind: ClusteringKind,
    /// A short name for listings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// A one-line description.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// Point positions `[x, y]` (at least one).
    pub points: Vec<Vec<f64>>,
    /// Number of facilities K ≥ 1, all starting at the centroid of the points. Give this or
    /// `facilities` (or both, consistent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k: Option<usize>,
    /// Initial facility positions `[x, y]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub facilities: Option<Vec<Vec<f64>>>,
    /// Motion laws of the points, one per point (`null`: standing still), for dynamic
    /// clustering / coverage with `parasdm simulate`: the facilities follow the moving points
    /// under the feedback law. Default: every point still.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamics: Option<Vec<Option<Dynamics>>>,
    /// Default solver settings; command-line flags override them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solver: Option<SolverSection>,
}

/// A bundled engine model with generated state and action names.
#[derive(Debug, Clone)]
pub struct Named<M> {
    model: M,
    states: Vec<String>,
    actions: Vec<String>,
    /// Policy constraints (e.g. per-UAV capacities) with a label each.
    constraints: Vec<Constraint>,
    labels: Vec<String>,
    /// No-fly zones and a minimum separation on the manipulable positions.
    exclusion: Option<Exclusion>,
}

impl<M> Named<M> {
    /// The wrapped model.
    pub fn inner(&self) -> &M {
        &self.model
    }

    /// The policy constraints (empty if the file has none).
    pub fn constraints(&self) -> &[Constraint] {
        &self.constraints
    }

    /// The exclusion constraints (`None` if the file has none).
    pub fn exclusion(&self) -> Option<&Exclusion> {
        self.exclusion.as_ref()
    }

    /// The same model with `exclusion` on its manipulable positions.
    pub(super) fn with_exclusion(mut self, exclusion: Option<Exclusion>) -> Self {
        self.exclusion = exclusion;
        self
    }

    /// The same model with `constraints`, labelled for reports.
    pub(super) fn with_constraints(mut self, constraints: Vec<(Constraint, String)>) -> Self {
        (self.constraints, self.labels) = constraints.into_iter().unzip();
        self
    }
}

impl<M: ParaSdm> ParaSdm for Named<M> {
    crate::forward_para_sdm!(model);
}

impl<M: ParaSdm + std::fmt::Debug> NamedModel for Named<M> {
    fn as_sdm(&self) -> &dyn ParaSdm {
        self
    }
    fn state_name(&self, s: usize) -> &str {
        self.states.get(s).map_or("?", |n| n.as_str())
    }
    fn action_name(&self, a: usize) -> &str {
        self.actions.get(a).map_or("?", |n| n.as_str())
    }
    fn constraints(&self) -> &[Constraint] {
        &self.constraints
    }
    fn exclusion(&self) -> Option<&Exclusion> {
        self.exclusion.as_ref()
    }
    fn constraint_label(&self, j: usize) -> String {
        self.labels
            .get(j)
            .cloned()
            .unwrap_or_else(|| format!("#{j}"))
    }
}

/// Reads `[x, y]` at `path`, recording a problem (and returning `None`) for a wrong length or
/// a non-finite coordinate.
pub(super) fn point(problems: &mut Vec<Problem>, path: String, p: &[f64]) -> Option<[f64; 2]> {
    if p.len() != 2 {
        problems.push(Problem::new(
            path,
            format!(
                "a position has 2 coordinates [x, y], this one has {}",
                p.len()
            ),
        ));
        return None;
    }
    if let Some(i) = p.iter().position(|x| !x.is_finite()) {
        problems.push(Problem::new(
            format!("{path}[{i}]"),
            format!("coordinate {} is not a finite number", p[i]),
        ));
        return None;
    }
    let fits = (0..2).all(|i| limits::check_coordinate(problems, format!("{path}[{i}]"), p[i]));
    fits.then_some([p[0], p[1]])
}

fn points(problems: &mut Vec<Problem>, path: &str, list: &[Vec<f64>]) -> Vec<[f64; 2]> {
    list.iter()
        .enumerate()
        .filter_map(|(i, p)| point(problems, format!("{path}[{i}]"), p))
        .collect()
}

/// Resolves "a count, initial positions, or both" into the positions (`None` on a problem).
fn count_or_positions(
    problems: &mut Vec<Problem>,
    (count_path, count): (&str, Option<usize>),
    (list_path, list): (&str, Option<&Vec<Vec<f64>>>),
) -> Option<Option<Vec<[f64; 2]>>> {
    let before = problems.len();
    let given = list.map(|l| points(problems, list_path, l));
    match (count, list) {
        (None, None) => problems.push(Problem::new(
            "",
            format!("give `{count_path}` (a count) or `{list_path}` (initial positions)"),
        )),
        (Some(0), _) => problems.push(Problem::new(count_path, "the count must be at least 1")),
        (_, Some(l)) if l.is_empty() => {
            problems.push(Problem::new(list_path, "at least one position is needed"))
        }
        (Some(k), Some(l)) if k != l.len() => problems.push(Problem::new(
            count_path,
            format!(
                "{count_path} = {k} but `{list_path}` lists {} positions",
                l.len()
            ),
        )),
        _ => {}
    }
    (problems.len() == before).then_some(given)
}

pub(super) fn finish<M: ParaSdm>(
    problems: Vec<Problem>,
    model: crate::Result<M>,
    states: Vec<String>,
    actions: Vec<String>,
) -> Result<Named<M>, FormatError> {
    if !problems.is_empty() {
        return Err(FormatError::Invalid(problems));
    }
    let model = model.map_err(|e| FormatError::Invalid(vec![Problem::new("", e.to_string())]))?;
    if let Err(e) = crate::CompiledModel::new(&model) {
        return Err(FormatError::Invalid(vec![Problem::new("", e.to_string())]));
    }
    Ok(Named {
        model,
        states,
        actions,
        constraints: Vec::new(),
        labels: Vec::new(),
        exclusion: None,
    })
}

impl SmallCellsModel {
    /// Validates the file (every problem with its JSON path) and compiles it.
    pub fn compile(&self) -> Result<Named<RelayNetwork>, FormatError> {
        let mut problems = Vec::new();
        if self.users.is_empty() {
            problems.push(Problem::new("users", "at least one user is needed"));
        }
        let users = points(&mut problems, "users", &self.users);
        let base = point(&mut problems, "base".into(), &self.base);
        let cells = count_or_positions(
            &mut problems,
            ("cells", self.cells),
            ("cell_positions", self.cell_positions.as_ref()),
        );
        let gamma = self.discount.unwrap_or(1.0);
        check_discount(&mut problems, "discount", gamma);
        if let Some(s) = &self.solver {
            s.validate("solver", &mut problems);
        }
        let k = self
            .cells
            .or(self.cell_positions.as_ref().map(Vec::len))
            .unwrap_or(1);
        let sized = (self.cell_positions.is_some()
            || limits::check_at_most(&mut problems, "cells", k, "cells", users.len(), "users"))
            && limits::check_transitions(
                &mut problems,
                "cells",
                users.len().saturating_add(k),
                k.saturating_add(1),
            );
        let (Some(base), Some(cells), true) = (base, cells, sized) else {
            return Err(FormatError::Invalid(problems));
        };
        let cells = match cells {
            Some(c) => c,
            None => spread_out(&users, self.cells.unwrap_or(1)),
        };
        let k = cells.len();
        let model = RelayNetwork::small_cells(&users, base, k)
            .map(|m| m.with_relays(cells).with_discount(gamma));
        let mut states: Vec<String> = (1..=users.len()).map(|i| format!("user-{i}")).collect();
        states.extend((1..=k).map(|j| format!("cell-{j}")));
        states.push("base".into());
        let mut actions: Vec<String> = (1..=k).map(|j| format!("to-cell-{j}")).collect();
        actions.push("to-base".into());
        finish(problems, model, states, actions)
    }
}

impl ClusteringModel {
    /// Validates the file (every problem with its JSON path) and compiles it.
    pub fn compile(&self) -> Result<Named<Clustering>, FormatError> {
        let mut problems = Vec::new();
        if self.points.is_empty() {
            problems.push(Problem::new("points", "at least one point is needed"));
        }
        let pts = points(&mut problems, "points", &self.points);
        let facilities = count_or_positions(
            &mut problems,
            ("k", self.k),
            ("facilities", self.facilities.as_ref()),
        );
        if let Some(s) = &self.solver {
            s.validate("solver", &mut problems);
        }
        if let Some(laws) = &self.dynamics {
            if laws.len() != self.points.len() {
                problems.push(Problem::new(
                    "dynamics",
                    format!(
                        "{} motion laws for {} points: give one per point (`null` for a still one)",
                        laws.len(),
                        self.points.len()
                    ),
                ));
            }
            for (i, law) in laws.iter().enumerate() {
                if let Some(d) = law {
                    check_dynamics(&mut problems, &format!("dynamics[{i}]"), d, 2);
                }
            }
        }
        let k = self
            .k
            .or(self.facilities.as_ref().map(Vec::len))
            .unwrap_or(1);
        let sized = limits::check_at_most(&mut problems, "k", k, "facilities", pts.len(), "points")
            && limits::check_transitions(&mut problems, "k", pts.len(), k);
        let (Some(facilities), true) = (facilities, sized) else {
            return Err(FormatError::Invalid(problems));
        };
        let model = match facilities {
            Some(f) => Clustering::with_facilities(&pts, f),
            None => Clustering::new(&pts, self.k.unwrap_or(1)),
        };
        let model = match &self.dynamics {
            Some(laws) => model.and_then(|m| m.with_motion(laws.clone())),
            None => model,
        };
        let k = model.as_ref().map_or(0, |m| m.num_facilities());
        let mut states: Vec<String> = (1..=pts.len()).map(|i| format!("point-{i}")).collect();
        states.push("sink".into());
        let actions = (1..=k).map(|a| format!("facility-{a}")).collect();
        finish(problems, model, states, actions)
    }
}
