//! The JSON model format `parasdm/1`, its JSON Schema, and solve reports.
//!
//! A model file is a JSON object with a `"format": "parasdm/1"` field and a `"kind"` that
//! selects its shape; the [`ModelFile`] enum has one variant per kind. Today there is the
//! generic [`tabular`](TabularModel) kind and the bundled [`small_cells`](SmallCellsModel),
//! [`clustering`](ClusteringModel) and [`uav_network`](UavNetworkModel) kinds. Tabular files
//! may carry policy constraints ([`ConstraintsSection`]) and UAV files a per-UAV capacity
//! ([`UavCapacity`]); models with constraints are solved on the constrained fixed point. The JSON Schema ([`schema`]) is generated from these
//! same serde types, so it cannot drift from the parser.
//!
//! Reading a file happens in two steps, each reporting problems with their JSON path:
//!
//! 1. [`parse`] turns text into a [`ModelFile`]; a syntax error, wrong type, unknown field or
//!    missing field stops it with one [`Problem`] carrying the path and line/column;
//! 2. [`ModelFile::build`] validates the model, collecting **every** problem (unknown names,
//!    probabilities that do not sum to 1, dimension mismatches, ...), and compiles it into an
//!    engine model ([`crate::ParaSdm`]).
//!
//! ```
//! use parasdm::format::{self, FormatError};
//!
//! // a → b (terminal), unit cost: V(a) = 1 at any β (one action, deterministic)
//! let text = r#"{
//!   "format": "parasdm/1", "kind": "tabular", "discount": 1.0,
//!   "states": [{"name": "a"}, {"name": "b", "terminal": true}],
//!   "actions": [{"name": "go"}],
//!   "transitions": [{"from": "a", "action": "go", "to": [{"state": "b", "prob": 1.0}],
//!                    "cost": [{"constant": 1.0}]}]
//! }"#;
//! let model = format::parse(text)?.build()?;
//! let report = format::solve_report(model.as_ref(), 1.0, Default::default())?;
//! assert!((report.free_energy - 1.0).abs() < 1e-12);
//!
//! // every problem is reported with its path
//! let bad = text.replace(r#""prob": 1.0"#, r#""prob": 0.97"#).replace(r#""from": "a""#, r#""from": "c""#);
//! let err = format::parse(&bad)?.build().unwrap_err();
//! let paths: Vec<_> = err.problems().iter().map(|p| p.path.as_str()).collect();
//! assert_eq!(paths, ["transitions[0].from", "transitions[0].to", "states[0]"]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod bundled;
mod checks;
mod constraints;
mod coverage;
mod error;
mod exclusion;
mod limits;
mod names;
mod report;
mod run;
mod settings;
mod simulation;
mod summary;
mod tabular;
mod uav;

pub use limits::{MAX_COORDINATE, MAX_TRANSITIONS};

use std::path::Path;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

pub use bundled::{ClusteringKind, ClusteringModel, Named, SmallCellsKind, SmallCellsModel};
pub use constraints::{
    CapacitySpec, ConstraintsSection, LinearRowSpec, LinearTermSpec, StateRef, UavCapacity,
};
pub use coverage::{coverage_frames, coverage_report, CoverageFrameRow};
pub use error::{FormatError, Problem};
pub use exclusion::{DiscSpec, ExclusionRecord, ExclusionSection, ZoneSpec};
pub use report::{
    anneal_report, solve_report, solve_report_with, ConstraintRecord, NamedMap, SolveReport,
};
pub use run::{anneals, set_horizon, simulator, solve_file, SolveOptions};
pub use settings::{AnnealingSpec, BranchSearchSpec, IntegratorSpec, LawSpec, SolverSection};
pub use simulation::{report_with_frames, steps_csv, SimulationReport};
pub use summary::ModelSummary;
pub use tabular::{
    tabular_frames, tabular_report, ActionSpec, CostTerm, DistanceTerm, Dynamics, Endpoint,
    EnvironmentDisc, EnvironmentSpec, LinkSuccess, ProbabilityExpr, SoftmaxShare,
    SquaredDistanceTerm, StateSpec, Successor, TabularFrameRow, TabularKind, TabularModel,
    TabularSdm, TransitionSpec, Waypoint, DEFAULT_EDGE, DEFAULT_EPSILON,
};
pub use uav::{
    branch_search_from, law_from, network_frames, simulation_report, simulation_settings_from,
    FrameRow, GenerateSpec, MovingPoint, Placement, UavNetworkKind, UavNetworkModel,
};

use crate::capacity::Constraint;
use crate::{Owner, ParaSdm};

/// The format identifier this build reads and writes.
pub const FORMAT: &str = "parasdm/1";

/// The model kinds this build knows, as written in the `"kind"` field.
pub const KINDS: &[&str] = &["tabular", "small_cells", "clustering", "uav_network"];

/// The format version tag: `"format": "parasdm/1"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub enum FormatVersion {
    /// Version 1.
    #[default]
    #[serde(rename = "parasdm/1")]
    V1,
}

/// A parsed model file of any kind (selected by its `"kind"` field).
///
/// New kinds (the bundled UAV network, small-cell and clustering models) are added as
/// variants; each variant's struct holds its own `format` and `kind` fields.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(untagged)]
#[non_exhaustive]
pub enum ModelFile {
    /// `"kind": "tabular"`: a generic model written out state by state.
    Tabular(TabularModel),
    /// `"kind": "small_cells"`: the bundled static 5G small-cell model.
    SmallCells(SmallCellsModel),
    /// `"kind": "clustering"`: the bundled facility-location / clustering model.
    Clustering(ClusteringModel),
    /// `"kind": "uav_network"`: the bundled moving multi-UAV network.
    UavNetwork(UavNetworkModel),
}

impl<'de> Deserialize<'de> for ModelFile {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error as _;
        let value = serde_json::Value::deserialize(d)?;
        match value.get("kind").and_then(|k| k.as_str()) {
            Some("tabular") => TabularModel::deserialize(value)
                .map(ModelFile::Tabular)
                .map_err(D::Error::custom),
            Some("small_cells") => SmallCellsModel::deserialize(value)
                .map(ModelFile::SmallCells)
                .map_err(D::Error::custom),
            Some("clustering") => ClusteringModel::deserialize(value)
                .map(ModelFile::Clustering)
                .map_err(D::Error::custom),
            Some("uav_network") => UavNetworkModel::deserialize(value)
                .map(ModelFile::UavNetwork)
                .map_err(D::Error::custom),
            Some(other) => Err(D::Error::custom(format!(
                "unknown model kind `{other}`; known kinds: {}",
                KINDS.join(", ")
            ))),
            None => Err(D::Error::custom(format!(
                "missing string field `kind` (one of {})",
                KINDS.join(", ")
            ))),
        }
    }
}

impl From<TabularModel> for ModelFile {
    fn from(m: TabularModel) -> Self {
        ModelFile::Tabular(m)
    }
}

impl ModelFile {
    /// The `"kind"` string of this file.
    pub fn kind(&self) -> &'static str {
        match self {
            ModelFile::Tabular(_) => "tabular",
            ModelFile::SmallCells(_) => "small_cells",
            ModelFile::Clustering(_) => "clustering",
            ModelFile::UavNetwork(_) => "uav_network",
        }
    }

    /// The file's `name`, if any.
    pub fn name(&self) -> Option<&str> {
        match self {
            ModelFile::Tabular(m) => m.name.as_deref(),
            ModelFile::SmallCells(m) => m.name.as_deref(),
            ModelFile::Clustering(m) => m.name.as_deref(),
            ModelFile::UavNetwork(m) => m.name.as_deref(),
        }
    }

    /// The file's `description`, if any.
    pub fn description(&self) -> Option<&str> {
        match self {
            ModelFile::Tabular(m) => m.description.as_deref(),
            ModelFile::SmallCells(m) => m.description.as_deref(),
            ModelFile::Clustering(m) => m.description.as_deref(),
            ModelFile::UavNetwork(m) => m.description.as_deref(),
        }
    }

    /// The file's `"solver"` section, if any.
    pub fn solver(&self) -> Option<&SolverSection> {
        match self {
            ModelFile::Tabular(m) => m.solver.as_ref(),
            ModelFile::SmallCells(m) => m.solver.as_ref(),
            ModelFile::Clustering(m) => m.solver.as_ref(),
            ModelFile::UavNetwork(m) => m.solver.as_ref(),
        }
    }

    /// Validates the model (collecting every problem) and compiles it for the engine.
    pub fn build(&self) -> Result<Box<dyn NamedModel>, FormatError> {
        match self {
            ModelFile::Tabular(m) => Ok(Box::new(m.compile()?)),
            ModelFile::SmallCells(m) => Ok(Box::new(m.compile()?)),
            ModelFile::Clustering(m) => Ok(Box::new(m.compile()?)),
            ModelFile::UavNetwork(m) => Ok(Box::new(m.compile()?)),
        }
    }

    /// [`build`](Self::build) without the expensive part: a `uav_network` file with
    /// `placement: anneal` is checked with its UAVs spread over the users instead of annealed
    /// (the second value says whether that happened; `parasdm solve FILE` anneals).
    pub fn check(&self) -> Result<(Box<dyn NamedModel>, bool), FormatError> {
        match self {
            ModelFile::UavNetwork(m) => Ok((Box::new(m.compile_unannealed()?), m.anneals())),
            other => Ok((other.build()?, false)),
        }
    }

    /// Serialises the file as pretty-printed JSON.
    pub fn to_json(&self) -> String {
        // serialising these plain data types cannot fail (no maps with non-string keys)
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

/// A compiled model that also knows the names of its states and actions.
pub trait NamedModel: ParaSdm + std::fmt::Debug {
    /// The model as a plain engine model.
    fn as_sdm(&self) -> &dyn ParaSdm;
    /// Name of state `s`.
    fn state_name(&self, s: usize) -> &str;
    /// Name of action `a`.
    fn action_name(&self, a: usize) -> &str;
    /// Name of environment block `e` (default: `"environment"`; a model with environment
    /// blocks names them).
    fn environment_name(&self, e: usize) -> &str {
        let _ = e;
        "environment"
    }
    /// Name of a parameter block's owner.
    fn owner_name(&self, owner: Owner) -> &str {
        match owner {
            Owner::State(s) => self.state_name(s),
            Owner::Action(a) => self.action_name(a),
            Owner::Environment(e) => self.environment_name(e),
        }
    }
    /// Counts of states, actions, transitions and parameters.
    fn summary(&self) -> ModelSummary {
        ModelSummary::of(self.as_sdm())
    }
    /// The file's policy constraints (capacities, linear rows); empty if it has none.
    fn constraints(&self) -> &[Constraint] {
        &[]
    }
    /// The file's exclusion constraints (no-fly zones, a minimum separation); `None` if it
    /// has none.
    fn exclusion(&self) -> Option<&crate::model::Exclusion> {
        None
    }
    /// A label of constraint `j` for reports: its JSON path, or the constrained UAV's name.
    fn constraint_label(&self, j: usize) -> String {
        format!("#{j}")
    }
    /// The names of the states and actions `error` names by index ([`Error::subjects`](crate::Error::subjects)), as
    /// `state 3 is "u4", state 7 is "uav2", action 1 is "via uav2"` (at most
    /// [`NAMED_SUBJECTS`] of each); `None` if it names none.
    fn name_subjects(&self, error: &crate::Error) -> Option<String> {
        let subjects = error.subjects();
        let named = |what: &str, list: &[usize], len: usize, name: &dyn Fn(usize) -> String| {
            let in_range: Vec<usize> = list.iter().copied().filter(|&i| i < len).collect();
            let mut parts: Vec<String> = in_range
                .iter()
                .take(NAMED_SUBJECTS)
                .map(|&i| format!("{what} {i} is {:?}", name(i)))
                .collect();
            if in_range.len() > NAMED_SUBJECTS {
                parts.push(format!("{} more {what}s", in_range.len() - NAMED_SUBJECTS));
            }
            parts
        };
        let mut parts = named("state", &subjects.states, self.num_states(), &|s| {
            self.state_name(s).to_string()
        });
        parts.extend(named(
            "action",
            &subjects.actions,
            self.num_actions(),
            &|a| self.action_name(a).to_string(),
        ));
        (!parts.is_empty()).then(|| parts.join(", "))
    }
}

/// At most this many states (and as many actions) are named by [`NamedModel::name_subjects`].
pub const NAMED_SUBJECTS: usize = 8;

impl NamedModel for TabularSdm {
    fn as_sdm(&self) -> &dyn ParaSdm {
        self
    }
    fn state_name(&self, s: usize) -> &str {
        self.state_names().get(s).map_or("?", |n| n.as_str())
    }
    fn action_name(&self, a: usize) -> &str {
        self.action_names().get(a).map_or("?", |n| n.as_str())
    }
    fn environment_name(&self, e: usize) -> &str {
        self.environment_names().get(e).map_or("?", |n| n.as_str())
    }
    fn constraints(&self) -> &[Constraint] {
        TabularSdm::constraints(self)
    }
    fn constraint_label(&self, j: usize) -> String {
        self.constraint_paths()
            .get(j)
            .cloned()
            .unwrap_or_else(|| format!("#{j}"))
    }
}

/// The JSON Schema (draft 2020-12) of model files, generated from [`ModelFile`].
pub fn schema() -> serde_json::Value {
    let schema = schemars::schema_for!(ModelFile);
    serde_json::to_value(&schema).unwrap_or_default()
}

/// The schema as pretty-printed JSON with a trailing newline (what `parasdm schema` prints).
pub fn schema_json() -> String {
    let mut s = serde_json::to_string_pretty(&schema()).unwrap_or_default();
    s.push('\n');
    s
}

/// The default weight of cost terms and linear-row terms.
fn one() -> f64 {
    1.0
}

fn is_one(w: &f64) -> bool {
    *w == 1.0
}

/// Strips serde_json's " at line L column C" suffix from a message.
fn bare_message(e: &serde_json::Error) -> String {
    let msg = e.to_string();
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    msg.strip_suffix(&suffix).unwrap_or(&msg).to_string()
}

/// The two fields that say how to read the rest of a model file.
#[derive(Deserialize)]
struct FileHeader {
    format: Option<serde_json::Value>,
    kind: Option<serde_json::Value>,
}

/// Reads `format` and `kind` in one pass that checks the whole text's syntax without building
/// a tree of it (the typed parse then reads the file once more, so loading stays linear in the
/// file's size with a small constant). A syntax error is reported with the JSON path of the
/// value being read.
fn file_header(text: &str) -> Result<FileHeader, FormatError> {
    let not_an_object = || {
        FormatError::Parse(Problem::new(
            "",
            "a model file is a JSON object with `format` and `kind` fields",
        ))
    };
    // serde would also read the two fields from an array
    if !text.trim_start().starts_with('{') {
        return Err(not_an_object());
    }
    match serde_json::from_str::<FileHeader>(text) {
        Ok(header) => Ok(header),
        Err(e) if e.is_data() => Err(not_an_object()),
        // only on failure: read it again tracking the path, for the message
        Err(e) => Err(
            match serde_path_to_error::deserialize::<_, serde_json::Value>(
                &mut serde_json::Deserializer::from_str(text),
            ) {
                Err(tracked) => syntax_problem(text, tracked),
                Ok(_) => FormatError::Parse(json_problem(String::new(), &e)),
            },
        ),
    }
}

/// A syntax error of the file's JSON with the path of the value being read and, for the
/// non-numbers JSON does not have (`NaN`, `Infinity`) and numbers beyond the largest double,
/// what to write instead.
fn syntax_problem(text: &str, e: serde_path_to_error::Error<serde_json::Error>) -> FormatError {
    // `?` stands for a key the parser could not read
    let path = e.path().to_string();
    let path = path.trim_end_matches('?').trim_end_matches('.');
    let path = if path == "." {
        String::new()
    } else {
        path.to_string()
    };
    let inner = e.into_inner();
    let mut problem = json_problem(path, &inner);
    problem.message = with_number_hint(text, &inner, std::mem::take(&mut problem.message));
    FormatError::Parse(problem)
}

/// `message` with what to write instead when the parser stopped at a `NaN` or an infinity
/// (which JSON does not have) or a number beyond the largest double.
fn with_number_hint(text: &str, inner: &serde_json::Error, message: String) -> String {
    let at = text
        .lines()
        .nth(inner.line().saturating_sub(1))
        .and_then(|line| line.get(inner.column().saturating_sub(1)..))
        .unwrap_or("");
    let word = at.trim_start_matches('-');
    if ["NaN", "Infinity", "inf", "nan"]
        .iter()
        .any(|w| word.starts_with(w))
    {
        format!(
            "{message}: JSON has no NaN or infinity; every number in a model file must be finite"
        )
    } else if message.starts_with("number out of range") {
        format!("{message}: the magnitude exceeds the largest double (about 1.8e308)")
    } else {
        message
    }
}

fn json_problem(path: String, e: &serde_json::Error) -> Problem {
    Problem {
        path,
        location: (e.line() > 0).then(|| (e.line(), e.column())),
        message: bare_message(e),
    }
}

/// Parses model-file text. Stops at the first syntax or shape problem (with its JSON path and
/// line/column); semantic checks happen in [`ModelFile::build`].
///
/// A leading UTF-8 byte-order mark (which some editors write) is skipped, as RFC 8259 allows.
pub fn parse(text: &str) -> Result<ModelFile, FormatError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let header = file_header(text)?;
    match &header.format {
        None => {
            return Err(FormatError::Parse(Problem::new(
                "format",
                format!("missing field `format` (write \"format\": \"{FORMAT}\")"),
            )))
        }
        Some(f) if f.as_str() != Some(FORMAT) => {
            return Err(FormatError::Parse(Problem::new(
                "format",
                format!("unsupported format {f}: this build reads \"{FORMAT}\""),
            )))
        }
        Some(_) => {}
    }
    let kind = match &header.kind {
        None => {
            return Err(FormatError::Parse(Problem::new(
                "kind",
                format!("missing field `kind` (one of: {})", KINDS.join(", ")),
            )))
        }
        Some(k) => k,
    };
    let mut de = serde_json::Deserializer::from_str(text);
    let typed = |e: serde_path_to_error::Error<serde_json::Error>| syntax_problem(text, e);
    match kind.as_str() {
        Some("tabular") => serde_path_to_error::deserialize::<_, TabularModel>(&mut de)
            .map(ModelFile::Tabular)
            .map_err(typed),
        Some("small_cells") => serde_path_to_error::deserialize::<_, SmallCellsModel>(&mut de)
            .map(ModelFile::SmallCells)
            .map_err(typed),
        Some("clustering") => serde_path_to_error::deserialize::<_, ClusteringModel>(&mut de)
            .map(ModelFile::Clustering)
            .map_err(typed),
        Some("uav_network") => serde_path_to_error::deserialize::<_, UavNetworkModel>(&mut de)
            .map(ModelFile::UavNetwork)
            .map_err(typed),
        _ => Err(FormatError::Parse(Problem::new(
            "kind",
            format!(
                "unknown model kind {kind}; known kinds: {}",
                KINDS.join(", ")
            ),
        ))),
    }
}

/// Largest model file [`load`] reads: 256 MiB. The environment variable
/// `PARASDM_MAX_FILE_BYTES` (a byte count) raises or lowers it.
pub const MAX_FILE_BYTES: u64 = 256 << 20;

/// The file-size cap in force: `PARASDM_MAX_FILE_BYTES` if set to a byte count, else
/// [`MAX_FILE_BYTES`].
fn max_file_bytes() -> Result<u64, FormatError> {
    match std::env::var("PARASDM_MAX_FILE_BYTES") {
        Err(_) => Ok(MAX_FILE_BYTES),
        Ok(v) => v.trim().parse().map_err(|_| {
            FormatError::Parse(Problem::new(
                "",
                format!("PARASDM_MAX_FILE_BYTES = {v:?} is not a byte count (a whole number)"),
            ))
        }),
    }
}

/// Reads and [`parse`]s a model file. Reads at most the file-size cap (see
/// [`MAX_FILE_BYTES`]), so a huge or endless input (`/dev/zero`) is refused instead of
/// filling memory; text that is not UTF-8 is refused with the offset of its first bad byte.
pub fn load(path: impl AsRef<Path>) -> Result<ModelFile, FormatError> {
    use std::io::Read;
    let path = path.as_ref();
    let io = |source| FormatError::Io {
        path: path.to_path_buf(),
        source,
    };
    let limit = max_file_bytes()?;
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .map_err(io)?
        .take(limit.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > limit {
        return Err(FormatError::Parse(Problem::new(
            "",
            format!(
                "the file is larger than the limit of {limit} bytes for model files; set PARASDM_MAX_FILE_BYTES to a larger byte count to read it"
            ),
        )));
    }
    let text = std::str::from_utf8(&bytes).map_err(|e| {
        FormatError::Parse(Problem::new(
            "",
            format!(
                "the file is not UTF-8 text: invalid byte 0x{:02x} at byte offset {} (model files are JSON, which is UTF-8)",
                bytes[e.valid_up_to()],
                e.valid_up_to()
            ),
        ))
    })?;
    parse(text)
}

/// The β of `parasdm solve` without annealing when the file gives none.
pub const DEFAULT_BETA: f64 = 1.0;

/// The inverse temperature of a file's `"solver"` section ([`DEFAULT_BETA`] where absent).
pub fn beta_from(section: Option<&SolverSection>) -> f64 {
    section.and_then(|s| s.beta).unwrap_or(DEFAULT_BETA)
}

/// Soft solver settings from a file's `"solver"` section (defaults where absent; the β is
/// [`beta_from`]'s).
pub fn settings_from(section: Option<&SolverSection>) -> crate::SoftSettings {
    let mut s = crate::SoftSettings::default();
    if let Some(sec) = section {
        if let Some(t) = sec.tolerance {
            s.tolerance = t;
        }
        if let Some(m) = sec.max_iterations {
            s.max_iterations = m;
        }
        if let Some(m) = sec.method {
            s.method = m;
        }
    }
    s
}

/// Annealing settings from a file's `"solver"` section: `annealing.beta_start`, `beta_end`,
/// `factor` and `perturbation` map to [`AnnealSettings`](crate::anneal::AnnealSettings)'s
/// `beta_min`, `beta_max`, `growth` and `perturbation`; the Bellman settings come from
/// [`settings_from`] (the driver's defaults where absent), the constrained policies' from
/// [`policy_settings_from`].
pub fn anneal_settings_from(section: Option<&SolverSection>) -> crate::anneal::AnnealSettings {
    let mut a = crate::anneal::AnnealSettings::default();
    let mut soft = settings_from(section);
    if section.and_then(|s| s.max_iterations).is_none() {
        soft.max_iterations = a.soft.max_iterations;
    }
    a.soft = soft;
    a.policy = policy_settings_from(section);
    if let Some(spec) = section.and_then(|s| s.annealing.as_ref()) {
        a.beta_min = spec.beta_start;
        a.beta_max = spec.beta_end;
        a.growth = spec.factor;
        if let Some(p) = spec.perturbation {
            a.perturbation = p;
        }
    }
    a
}

/// Constrained-policy settings from a file's `"solver"` section: the `route` (default fast),
/// the engine's defaults otherwise.
pub fn policy_settings_from(section: Option<&SolverSection>) -> crate::capacity::PolicySettings {
    let mut p = crate::capacity::PolicySettings::default();
    if let Some(route) = section.and_then(|s| s.route) {
        p.route = route;
    }
    p
}
