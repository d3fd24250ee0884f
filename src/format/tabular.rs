//! The `tabular` kind: a generic para-SDM written out state by state.
//!
//! States and actions are named; transitions are sparse rows
//! `(from, action) → [(to, prob)]`, each with a cost built from [`CostTerm`]s. The actions
//! admissible in a state are exactly those that appear in a transition from it. Named
//! environment blocks ([`EnvironmentSpec`]) belong to the model as a whole; a successor's
//! probability may be an expression over the parameters ([`ProbabilityExpr`], docs/math.md
//! §9), which makes its row parameter-dependent.
//!
//! This module holds the file's types; [`TabularModel::compile`] validates a file and builds
//! the engine model [`TabularSdm`], in steps: the parameter blocks (`blocks`), the transition
//! rows (`rows`) with their probability expressions (`probability`) and cost terms (`terms`),
//! orchestrated by `compile`.

mod blocks;
mod compile;
mod probability;
mod rows;
mod sdm;
mod simulation;
mod terms;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

pub use sdm::TabularSdm;
pub use simulation::{tabular_frames, tabular_report, EnvironmentDisc, TabularFrameRow};

use super::constraints::ConstraintsSection;
use super::settings::SolverSection;
use super::FormatVersion;
use crate::Role;

/// The tag of the tabular kind: `"kind": "tabular"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TabularKind {
    /// A generic model written out state by state.
    #[default]
    Tabular,
}

/// A generic para-SDM written out state by state (`"kind": "tabular"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TabularModel {
    /// Optional URI or path of the JSON Schema, for editors; ignored by the parser.
    #[serde(rename = "$schema", default, skip_serializing_if = "Option::is_none")]
    pub schema: Option<String>,
    /// The format version, always `"parasdm/1"`.
    pub format: FormatVersion,
    /// The model kind, `"tabular"`.
    pub kind: TabularKind,
    /// A short name for listings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// A one-line description.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// Discount factor γ, with 0 < γ ≤ 1. With γ = 1 every state must be able to reach a
    /// terminal state.
    pub discount: f64,
    /// The states, in order. Every state carries a parameter vector ζ of the same length
    /// (possibly empty).
    #[schemars(length(min = 1))]
    pub states: Vec<StateSpec>,
    /// The actions, in order. Either every action carries a parameter vector η of one common
    /// length, or none does.
    pub actions: Vec<ActionSpec>,
    /// Environment parameter blocks ξ owned by the model as a whole (a rain cell, a
    /// transmit power), each of its own length, after the states' and actions' blocks in θ.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub environment: Vec<EnvironmentSpec>,
    /// Sparse transition rows, one per admissible `(from, action)` pair.
    pub transitions: Vec<TransitionSpec>,
    /// Linear constraints on the policy (capacities, general rows); with any, `parasdm solve`
    /// uses the constrained fixed point (docs/math.md §7).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub constraints: Option<ConstraintsSection>,
    /// Default solver settings; command-line flags override them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solver: Option<SolverSection>,
}

impl TabularModel {
    /// An empty model (no states, actions or transitions) with discount `discount`; fill the
    /// public fields to complete it.
    pub fn new(discount: f64) -> Self {
        Self {
            schema: None,
            format: FormatVersion::V1,
            kind: TabularKind::Tabular,
            name: None,
            description: None,
            discount,
            states: Vec::new(),
            actions: Vec::new(),
            environment: Vec::new(),
            transitions: Vec::new(),
            constraints: None,
            solver: None,
        }
    }
}

fn is_fixed(role: &Role) -> bool {
    *role == Role::Fixed
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// One state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StateSpec {
    /// Unique, non-empty name.
    pub name: String,
    /// The state's parameter vector ζ_s (e.g. a position). Default: empty.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub parameters: Vec<f64>,
    /// Role of ζ_s. Default: `fixed`.
    #[serde(default, skip_serializing_if = "is_fixed")]
    pub role: Role,
    /// Dynamics of ζ_s; required when the role is `prescribed`, forbidden otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamics: Option<Dynamics>,
    /// Whether this is a cost-free terminal state (value 0, no outgoing transitions).
    #[serde(default, skip_serializing_if = "is_false")]
    pub terminal: bool,
    /// Weight ρ_s ≥ 0 of the state in 𝒱 = Σ_s ρ_s V*(s). Default: 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight: Option<f64>,
}

impl StateSpec {
    /// A fixed, non-terminal state without parameters.
    pub fn new(name: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            parameters: Vec::new(),
            role: Role::Fixed,
            dynamics: None,
            terminal: false,
            weight: None,
        }
    }

    /// Sets the parameter vector and its role.
    pub fn with_parameters(mut self, parameters: Vec<f64>, role: Role) -> Self {
        self.parameters = parameters;
        self.role = role;
        self
    }

    /// Marks the state terminal.
    pub fn terminal(mut self) -> Self {
        self.terminal = true;
        self
    }
}

/// One action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ActionSpec {
    /// Unique, non-empty name.
    pub name: String,
    /// The action's parameter vector η_a. Default: empty.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub parameters: Vec<f64>,
    /// Role of η_a. Default: `fixed`.
    #[serde(default, skip_serializing_if = "is_fixed")]
    pub role: Role,
    /// Dynamics of η_a; required when the role is `prescribed`, forbidden otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamics: Option<Dynamics>,
}

impl ActionSpec {
    /// A fixed action without parameters.
    pub fn new(name: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            parameters: Vec::new(),
            role: Role::Fixed,
            dynamics: None,
        }
    }
}

/// An environment parameter block ξ (`"environment"` of a tabular file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentSpec {
    /// Unique, non-empty name (reports list the block and its gradient by it).
    pub name: String,
    /// The block's values (any length; a rain cell read by a [`LinkSuccess`] has the state
    /// blocks' length plus two: centre, radius, attenuation).
    #[schemars(length(min = 1))]
    pub parameters: Vec<f64>,
    /// Role of ξ. Default: `fixed`.
    #[serde(default, skip_serializing_if = "is_fixed")]
    pub role: Role,
    /// Dynamics of ξ; required when the role is `prescribed`, forbidden otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamics: Option<Dynamics>,
}

/// The transition row of one admissible `(from, action)` pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TransitionSpec {
    /// Source state (a non-terminal state's name).
    pub from: String,
    /// Action name; the pair `(from, action)` appears at most once.
    pub action: String,
    /// Successors with probabilities `p(to | from, action)`, non-negative, summing to 1
    /// (within 1e-9) at the initial parameters, each successor listed once.
    #[schemars(length(min = 1))]
    pub to: Vec<Successor>,
    /// The cost `c(from, action, to)` is the sum of these terms (empty: cost 0).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cost: Vec<CostTerm>,
}

impl TransitionSpec {
    /// A row with the given successors `(state, prob)` and cost terms.
    pub fn new(
        from: impl Into<String>,
        action: impl Into<String>,
        to: &[(&str, f64)],
        cost: Vec<CostTerm>,
    ) -> Self {
        Self {
            from: from.into(),
            action: action.into(),
            to: to
                .iter()
                .map(|&(state, prob)| Successor {
                    state: state.to_string(),
                    prob,
                    p: None,
                })
                .collect(),
            cost,
        }
    }
}

/// One successor of a transition row: a constant `prob`, or an expression `p`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Successor {
    /// The successor state's name.
    pub state: String,
    /// Its constant probability, in [0, 1] (0 when `p` is given).
    #[schemars(range(min = 0.0, max = 1.0))]
    #[serde(default, skip_serializing_if = "is_zero")]
    pub prob: f64,
    /// Its probability as an expression over the parameters, instead of `prob`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p: Option<ProbabilityExpr>,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// A successor's probability as a function of the parameters (docs/math.md §9).
///
/// | expression | `p(to \| from, action)` |
/// |---|---|
/// | `{"constant": q}` | `q` |
/// | `{"link": {"between": [X, Y], "range": R, "rain": "cell", "edge": w}}` | `exp(−‖x − y‖²/R²) (1 − α h)`, `h = σ((r² − ‖m − c‖²)/(2 r w))`, `m = (x + y)/2`, `[c, r, α]` the block `cell` |
/// | `{"softmax": {"to": "j", "a": a, "b": b, "temperature": T, "weight": ε}}` | `ε exp(−(a ‖ζ_from − ζ_k‖² + b ‖ζ_j − ζ_k‖²)/T) / Σ_{k'} exp(…)`, over the row's softmax successors and `j` (if listed) |
/// | `"rest"` | `1 −` the row's other probabilities |
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ProbabilityExpr {
    /// A constant probability in [0, 1].
    Constant(f64),
    /// A radio link's success probability.
    Link(LinkSuccess),
    /// A share of a softmax over the row's successors.
    Softmax(SoftmaxShare),
    /// The complement of the row's other probabilities (at most one per row).
    Rest,
}

/// `exp(−‖x − y‖²/R²)`, attenuated inside a rain cell: see [`ProbabilityExpr`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LinkSuccess {
    /// The two ends of the link (parameter vectors of one length).
    pub between: [Endpoint; 2],
    /// The range `R > 0`.
    pub range: f64,
    /// The environment block `[centre…, radius r > 0, attenuation α ∈ [0, 1]]` of a rain cell
    /// that attenuates the link by `1 − α h` around the link's midpoint. Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rain: Option<String>,
    /// The width `w > 0` of the cell's smooth edge. Default: 0.05.
    #[serde(default = "default_edge", skip_serializing_if = "is_default_edge")]
    pub edge: f64,
}

/// Default edge width of a rain cell.
pub const DEFAULT_EDGE: f64 = 0.05;

fn default_edge() -> f64 {
    DEFAULT_EDGE
}

fn is_default_edge(w: &f64) -> bool {
    *w == DEFAULT_EDGE
}

/// One share of a softmax over the row's softmax successors: see [`ProbabilityExpr`]. Every
/// softmax successor of a row carries the same values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SoftmaxShare {
    /// The intended successor `j` (a state's name).
    pub to: String,
    /// Weight `a` of the squared distance from the row's source state.
    pub a: f64,
    /// Weight `b` of the squared distance from the intended successor.
    pub b: f64,
    /// The temperature `T > 0`.
    pub temperature: f64,
    /// The share `ε ∈ [0, 1]` of the row the softmax takes. Default: 1.
    #[serde(default = "super::one", skip_serializing_if = "super::is_one")]
    pub weight: f64,
}

/// Whose parameter vector a cost term reads: the row's source state (ζ_from), its action
/// (η_action) or the successor (ζ_to).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Endpoint {
    /// ζ of the source state.
    From,
    /// η of the action.
    Action,
    /// ζ of the successor state.
    To,
}

/// Default smoothing length ε of [`CostTerm::Distance`].
pub const DEFAULT_EPSILON: f64 = 1e-6;

fn default_epsilon() -> f64 {
    DEFAULT_EPSILON
}

fn is_default_epsilon(e: &f64) -> bool {
    *e == DEFAULT_EPSILON
}

/// A squared-distance term `w ‖x − y‖²` between two parameter vectors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SquaredDistanceTerm {
    /// The two parameter vectors `x`, `y` (they must have the same length).
    pub between: [Endpoint; 2],
    /// The weight `w` (finite). Default: 1.
    #[serde(default = "super::one", skip_serializing_if = "super::is_one")]
    pub weight: f64,
}

/// A smoothed distance term `w √(‖x − y‖² + ε²)` between two parameter vectors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DistanceTerm {
    /// The two parameter vectors `x`, `y` (they must have the same length).
    pub between: [Endpoint; 2],
    /// The weight `w` (finite). Default: 1.
    #[serde(default = "super::one", skip_serializing_if = "super::is_one")]
    pub weight: f64,
    /// The smoothing length ε > 0, in the units of the parameters; it keeps the gradient
    /// defined where `x = y`, at the price of a cost `w ε` there. Default: 1e-6.
    #[serde(
        default = "default_epsilon",
        skip_serializing_if = "is_default_epsilon"
    )]
    pub epsilon: f64,
}

/// One additive term of a transition cost `c(s, a, s'; ζ, η)`.
///
/// With `x`, `y` the parameter vectors of the two [`Endpoint`]s named in `between`:
///
/// | term | cost | gradient |
/// |---|---|---|
/// | `{"constant": c}` | `c` | 0 |
/// | `{"squared_distance": {"between": [X, Y], "weight": w}}` | `w ‖x − y‖²` | `∂/∂x = 2w (x − y)`, `∂/∂y = −2w (x − y)` |
/// | `{"distance": {"between": [X, Y], "weight": w, "epsilon": ε}}` | `w √(‖x − y‖² + ε²)` | `∂/∂x = w (x − y) / √(‖x − y‖² + ε²)`, `∂/∂y = −∂/∂x` |
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum CostTerm {
    /// A constant cost `c` (finite).
    Constant(f64),
    /// `w ‖x − y‖²`.
    SquaredDistance(SquaredDistanceTerm),
    /// `w √(‖x − y‖² + ε²)`.
    Distance(DistanceTerm),
}

impl CostTerm {
    /// `w ‖x − y‖²` between two endpoints.
    pub fn squared_distance(x: Endpoint, y: Endpoint, weight: f64) -> Self {
        CostTerm::SquaredDistance(SquaredDistanceTerm {
            between: [x, y],
            weight,
        })
    }

    /// `w √(‖x − y‖² + ε²)` between two endpoints.
    pub fn distance(x: Endpoint, y: Endpoint, weight: f64, epsilon: f64) -> Self {
        CostTerm::Distance(DistanceTerm {
            between: [x, y],
            weight,
            epsilon,
        })
    }
}

pub use crate::dynamics::motion::{Dynamics, Waypoint};
