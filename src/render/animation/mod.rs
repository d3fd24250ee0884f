//! What the HTML viewer plays ([`super::html`]): the nodes of a network, their positions and
//! routes at every frame, capacities, exclusion zones, environment discs and the curves drawn
//! beside the network, read from the JSON reports `parasdm simulate` and `parasdm solve`
//! write.
//!
//! A frame sits at a point `x` of the animation's axis: the time `t` of a simulation, or
//! `log₁₀ β` of an annealing run (one frame per β step, [`Axis::LogBeta`]). Reading goes by
//! the report's JSON, not by the engine's types, so a report saved by an earlier run plays
//! as well as a fresh one; fields a report does not have are simply not drawn:
//!
//! * simulations (`frames` and `steps`): frames of the UAV network (`uavs`, `users`, `base`,
//!   `routes`, `constraints`) or of coverage (`facilities`, `points`, `assignment`); step
//!   curves `𝒱` (`lyapunov` or `free_energy`), `‖F‖` (`grad_norm`), `‖u‖` (`control_norm`)
//!   and, where present, `tracking_error` (a number, or an object of numbers: one curve
//!   each); flagged steps (`saturated`, `hessian_regularised`: `true`, a cause string or an
//!   object) as marks; a blow-up stop as an event;
//! * optional everywhere: `zones` (or `exclusion_zones`) at the top level, and per frame an
//!   `environment` list (or object by name) of discs, each a [`Zone`] shape
//!   (`{"centre": [x, y], "radius": r}`, a polygon `{"vertices": [[x, y], …]}`, either
//!   optionally wrapped as `{"disc": {…}}` / `{"polygon": {…}}` and carrying a `name`);
//! * annealing reports (`anneal_log`): one frame per β step with the manipulable positions of
//!   that step (`anneal_log[k].manipulable`), the final parameters and routes on the last
//!   frame, the curves `𝒱(β)`, hard cost and `‖∂𝒱/∂θ₂‖`, and the phase transitions as
//!   events; a report without a log (one β) is one frame.
//!
//! ```
//! use parasdm::render::animation::{Animation, Axis};
//! let report = r#"{"model": "two", "stop": {"kind": "horizon"}, "steps": [
//!     {"t": 0.5, "lyapunov": 2.0, "grad_norm": 0.1, "control_norm": 1.0, "saturated": false}],
//!   "frames": [
//!     {"t": 0.0, "lyapunov": 2.5, "uavs": [[0, 1]], "users": [[0, 0]], "base": [0, 3],
//!      "routes": {"user-1": "uav-1", "uav-1": "base"}},
//!     {"t": 0.5, "lyapunov": 2.0, "uavs": [[0.5, 1]], "users": [[0.2, 0]], "base": [0, 3],
//!      "routes": {"user-1": "base", "uav-1": "base"}}]}"#;
//! let animation = Animation::from_report_json(report)?;
//! assert_eq!(animation.axis, Axis::Time);
//! assert_eq!(animation.nodes.len(), 3); // user-1, uav-1, base
//! assert_eq!(animation.frames[1].positions[1], [0.5, 1.0]);
//! assert_eq!(animation.frames[0].next.as_ref().unwrap()[0], Some(1)); // user-1 → uav-1
//! assert_eq!(animation.series.len(), 3); // 𝒱, ‖F‖, ‖u‖
//! # Ok::<(), parasdm::render::animation::ReportError>(())
//! ```

use serde::de::IgnoredAny;
use serde::{Deserialize, Serialize};

mod annealing;
mod read;
mod simulation;

use read::typed;

/// What a report could not give the viewer: where (a JSON path) and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: {message}", if path.is_empty() { "(report)" } else { path.as_str() })]
pub struct ReportError {
    /// JSON path of the offending value (`frames[3].uavs`), empty for the report as a whole.
    pub path: String,
    /// What is wrong.
    pub message: String,
}

impl ReportError {
    fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// What the animation's frames are spaced by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// Simulated time `t`.
    Time,
    /// `log₁₀ β` of an annealing run.
    LogBeta,
}

/// The role of a node, which decides how it is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeKind {
    /// A user or point (a small triangle coloured by its first hop).
    Source,
    /// A UAV, facility or cell (a numbered disc with its trail).
    Relay,
    /// A base station (a black square).
    Sink,
}

/// A drawn node.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Node {
    /// Its name in the report (`user-3`, `uav-1`, `base`, `facility-2`).
    pub name: String,
    /// How it is drawn.
    pub kind: NodeKind,
}

/// What the legend calls each kind of node.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeLabels {
    /// E.g. "user".
    pub source: String,
    /// E.g. "UAV".
    pub relay: String,
    /// E.g. "base".
    pub sink: String,
}

impl NodeLabels {
    fn new(source: &str, relay: &str, sink: &str) -> Self {
        Self {
            source: source.into(),
            relay: relay.into(),
            sink: sink.into(),
        }
    }
}

/// A region drawn under the network: an exclusion zone, or an environment block such as a
/// rain cell.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub enum Zone {
    /// The disc `‖x - centre‖ ≤ radius`.
    Disc {
        /// Its label (may be empty).
        name: String,
        /// Centre `[x, y]`.
        centre: [f64; 2],
        /// Radius (≥ 0).
        radius: f64,
    },
    /// A polygon given by its vertices in order.
    Polygon {
        /// Its label (may be empty).
        name: String,
        /// Vertices `[x, y]`.
        vertices: Vec<[f64; 2]>,
    },
}

/// One constrained node's capacity at a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Capacity {
    /// The load (expected inflow).
    pub load: f64,
    /// The bound `c`.
    pub bound: f64,
    /// The price `λ ≥ 0`.
    pub price: f64,
}

/// The network at one point of the axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Where the frame sits on the axis (`t`, or `log₁₀ β`).
    pub at: f64,
    /// `𝒱` here.
    pub value: f64,
    /// Position of every node, in [`Animation::nodes`] order.
    pub positions: Vec<[f64; 2]>,
    /// The next node of every node (`None`: terminal or not routed); `None` as a whole when
    /// the report has no routes for this frame (an annealing step before the last).
    pub next: Option<Vec<Option<usize>>>,
    /// Capacities of [`Animation::constrained`], in that order (empty without).
    pub capacities: Vec<Capacity>,
    /// Environment discs and regions at this frame (e.g. a rain cell).
    pub environment: Vec<Zone>,
    /// How strongly each of [`Frame::environment`] acts, in [0, 1] (a rain cell's attenuation
    /// `α`, read from a disc's `attenuation` or `opacity`): its fill's opacity. `None`: the
    /// default shade. Empty: every one `None`.
    pub environment_opacity: Vec<Option<f64>>,
    /// Per-node values shown on hover (e.g. `V*(s)`), in node order; empty without.
    pub node_values: Vec<f64>,
}

/// A curve drawn beside the network, over the animation's axis.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Series {
    /// Its label, e.g. `𝒱` or `‖F‖`.
    pub name: String,
    /// Axis points.
    pub x: Vec<f64>,
    /// Values (NaN where a record has none).
    pub y: Vec<f64>,
    /// Drawn on a logarithmic axis.
    pub log: bool,
}

/// Points of the axis where a record carries a flag (e.g. saturated steps).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Marks {
    /// The flag, e.g. `saturated`.
    pub name: String,
    /// Where it is set.
    pub x: Vec<f64>,
    /// Out of how many records.
    pub of: usize,
}

/// Something that happened at one point of the axis (a phase transition, a blow-up).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    /// Where.
    pub at: f64,
    /// What.
    pub label: String,
}

/// Everything the viewer plays; see the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct Animation {
    /// Heading of the page (the model's name).
    pub title: String,
    /// What the frames are spaced by.
    pub axis: Axis,
    /// Legend words.
    pub labels: NodeLabels,
    /// The nodes.
    pub nodes: Vec<Node>,
    /// The frames, in axis order.
    pub frames: Vec<Frame>,
    /// Nodes with a capacity ([`Frame::capacities`] follow this order).
    pub constrained: Vec<usize>,
    /// Exclusion zones (the same at every frame).
    pub zones: Vec<Zone>,
    /// Curves over the axis.
    pub series: Vec<Series>,
    /// Flagged records.
    pub marks: Vec<Marks>,
    /// Events.
    pub events: Vec<Event>,
    /// Lines of text shown under the title (stop reason, the driver's notes).
    pub notes: Vec<String>,
}

/// Which kind of report a text is.
#[derive(Deserialize)]
struct Probe {
    #[serde(default)]
    frames: Option<IgnoredAny>,
}

impl Animation {
    /// Reads a report of `parasdm simulate` or `parasdm solve` (its JSON text); see the module
    /// docs for what is read. Fails with the JSON path of the first value that does not fit.
    pub fn from_report_json(text: &str) -> Result<Animation, ReportError> {
        let probe: Probe = typed(text)?;
        if probe.frames.is_some() {
            simulation::read(typed(text)?)
        } else {
            annealing::read(typed(text)?)
        }
    }

    /// [`Animation::from_report_json`] of any serialisable report, e.g.
    /// [`crate::format::SimulationReport`] or [`crate::format::SolveReport`].
    pub fn from_report<R: Serialize>(report: &R) -> Result<Animation, ReportError> {
        let text = serde_json::to_string(report)
            .map_err(|e| ReportError::new("", format!("cannot serialise the report: {e}")))?;
        Self::from_report_json(&text)
    }
}
