//! What `parasdm simulate` writes about a tabular file: its prescribed blocks (states,
//! actions, environment) move by their `dynamics`, the feedback law `u(F)` steers its
//! manipulable blocks (docs/math.md §4, §9), and every output frame records every block by its
//! owner's name, `V*(s)`, the most likely action and the first hop of every state, and the
//! rain cells read by `link` expressions as discs.
//!
//! ```
//! use parasdm::format::{self, ModelFile};
//! let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/uav-rain.json");
//! let ModelFile::Tabular(file) = format::load(path)? else { unreachable!() };
//! let model = file.compile_for_simulation()?;
//! let settings = format::simulation_settings_from(file.solver.as_ref()).horizon(1.0).output_interval(0.5);
//! let sim = format::simulator(&model, &settings).run()?;
//! let report = format::tabular_report(&model, &sim);
//! assert_eq!(report.frames.len(), 3);
//! // the rain cell drifts by its prescribed velocity 0.4 along x
//! let centre = |k: usize| report.frames[k].environment[0].centre;
//! assert!((centre(2)[0] - centre(0)[0] - 0.4).abs() < 1e-9);
//! assert!(report.frames[0].routes.get("user-1").is_some());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use serde::Serialize;

use super::super::error::{FormatError, Problem};
use super::super::report::{constraint_records, ConstraintRecord, NamedMap};
use super::super::simulation::{frames_with_parameters, report_with_frames, SimulationReport};
use super::super::NamedModel;
use super::{TabularModel, TabularSdm};
use crate::dynamics::{Frame, Simulation};
use crate::render::svg::NetworkFrame;
use crate::{Owner, ParaSdm, Parameters, Role};

impl TabularModel {
    /// [`compile`](Self::compile), and [`TabularSdm::check_something_moves`].
    pub fn compile_for_simulation(&self) -> Result<TabularSdm, FormatError> {
        let model = self.compile()?;
        model.check_something_moves()?;
        Ok(model)
    }
}

impl TabularSdm {
    /// Whether something moves in a closed loop: at least one block is prescribed (with
    /// `dynamics`) or manipulable. Otherwise the error says what to add.
    pub fn check_something_moves(&self) -> Result<(), FormatError> {
        let moving = self
            .params
            .blocks()
            .any(|(_, role, range)| role != Role::Fixed && !range.is_empty());
        if moving {
            return Ok(());
        }
        Err(FormatError::Invalid(vec![Problem::new(
            "",
            "nothing moves in this model: give a state, action or environment block \
             `\"role\": \"prescribed\"` with `dynamics`, or `\"role\": \"manipulable\"` for \
             the feedback law to steer",
        )]))
    }
}

/// A disc of the environment at a frame: a rain cell `[cx, cy, r, α]` read by a `link`
/// expression.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvironmentDisc {
    /// The block's name.
    pub name: String,
    /// Its centre `[x, y]`.
    pub centre: [f64; 2],
    /// Its radius `r`.
    pub radius: f64,
    /// Its attenuation `α ∈ [0, 1]` (the viewer's opacity).
    pub attenuation: f64,
}

/// A tabular model at an output time, by name.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TabularFrameRow {
    /// Time.
    pub t: f64,
    /// `𝒱`.
    pub free_energy: f64,
    /// Every parameter block (states, actions, environment blocks) by its owner's name, in
    /// the layout's order.
    pub parameters: NamedMap<Vec<f64>>,
    /// `V*(s)` by state name.
    pub value: NamedMap<f64>,
    /// The most likely action of every non-terminal state (with capacities: of the
    /// constrained policy).
    pub policy: NamedMap<String>,
    /// The first hop of every non-terminal state: the most likely successor of its most
    /// likely action other than the state itself (a failed hop that stays is a retry, not a
    /// route); absent when the action can only stay.
    pub routes: NamedMap<String>,
    /// The rain cells of this frame, as discs (2-D states only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub environment: Vec<EnvironmentDisc>,
    /// With constraints: every constraint's bound, load and price here.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub constraints: Option<Vec<ConstraintRecord>>,
}

/// The successor of `(s, a)` at `params` with the largest probability, `s` itself left out.
fn first_hop(
    model: &TabularSdm,
    s: usize,
    a: usize,
    params: &Parameters,
    row: &mut Vec<(usize, f64)>,
) -> Option<usize> {
    row.clear();
    model.transitions(s, a, params, row);
    row.iter()
        .filter(|(next, _)| *next != s)
        .max_by(|x, y| x.1.total_cmp(&y.1))
        .map(|&(next, _)| next)
}

/// The first hop of every state at `frame` (`None` at terminals and where the action stays).
fn hops(model: &TabularSdm, frame: &Frame, params: &Parameters) -> Vec<Option<usize>> {
    let mut row = Vec::new();
    frame
        .routes
        .iter()
        .enumerate()
        .map(|(s, a)| a.and_then(|a| first_hop(model, s, a, params, &mut row)))
        .collect()
}

/// The rain cells of `model` at `params` as discs (none unless the states are 2-D).
fn discs(model: &TabularSdm, params: &Parameters) -> Vec<EnvironmentDisc> {
    model
        .rain_cells()
        .into_iter()
        .filter_map(|e| match *params.environment(e) {
            [cx, cy, radius, attenuation] => Some(EnvironmentDisc {
                name: model.environment_name(e).to_string(),
                centre: [cx, cy],
                radius,
                attenuation,
            }),
            _ => None,
        })
        .collect()
}

/// The JSON result of `parasdm simulate` on a tabular file (model name left empty: the
/// caller sets it); `roles` names the role of every parameter block.
pub fn tabular_report(model: &TabularSdm, sim: &Simulation) -> SimulationReport<TabularFrameRow> {
    let name = |s: usize| model.state_name(s).to_string();
    let frames = frames_with_parameters(model, sim, |f, params| {
        let next = hops(model, f, params);
        TabularFrameRow {
            t: f.t,
            free_energy: f.free_energy,
            parameters: NamedMap(
                params
                    .blocks()
                    .map(|(owner, _, range)| {
                        (
                            model.owner_name(owner).to_string(),
                            params.as_slice()[range].to_vec(),
                        )
                    })
                    .collect(),
            ),
            value: NamedMap(
                f.values
                    .iter()
                    .enumerate()
                    .map(|(s, &v)| (name(s), v))
                    .collect(),
            ),
            policy: NamedMap(
                f.routes
                    .iter()
                    .enumerate()
                    .filter_map(|(s, a)| a.map(|a| (name(s), model.action_name(a).to_string())))
                    .collect(),
            ),
            routes: NamedMap(
                next.iter()
                    .enumerate()
                    .filter_map(|(s, n)| n.map(|n| (name(s), name(n))))
                    .collect(),
            ),
            environment: discs(model, params),
            constraints: (!f.loads.is_empty())
                .then(|| constraint_records(model, &f.loads, &f.prices)),
        }
    });
    let mut report = report_with_frames(sim, frames);
    report.roles = NamedMap(
        model
            .params
            .blocks()
            .map(|(owner, role, _)| (model.owner_name(owner).to_string(), role))
            .collect(),
    );
    report
}

/// The 2-D states of `model` in the order of [`NetworkFrame`]'s nodes: the sources
/// (non-terminal, not manipulable), the relays (manipulable), then the first terminal state
/// as the base. Empty unless the states' parameters are positions `[x, y]`.
fn node_order(model: &TabularSdm) -> (Vec<usize>, Vec<usize>, Option<usize>) {
    let params = &model.params;
    if (0..model.num_states()).any(|s| params.zeta(s).len() != 2) {
        return (Vec::new(), Vec::new(), None);
    }
    let role = |s| params.role(Owner::State(s));
    let (mut sources, mut relays, mut base) = (Vec::new(), Vec::new(), None);
    for s in 0..model.num_states() {
        if model.is_terminal(s) {
            base = base.or(Some(s));
        } else if role(s) == Some(Role::Manipulable) {
            relays.push(s);
        } else {
            sources.push(s);
        }
    }
    (sources, relays, base)
}

/// The frames of `sim` as positions and first hops for [`crate::render::svg`] (empty unless
/// the states' parameters are positions `[x, y]`): sources, relays and the base as in
/// `node_order` (terminal states other than the first are not drawn).
pub fn tabular_frames(model: &TabularSdm, sim: &Simulation) -> Vec<NetworkFrame> {
    let (sources, relays, base) = node_order(model);
    if sources.is_empty() && relays.is_empty() {
        return Vec::new();
    }
    let order: Vec<usize> = sources
        .iter()
        .chain(&relays)
        .chain(&base)
        .copied()
        .collect();
    let mut node_of = vec![None; model.num_states()];
    for (i, &s) in order.iter().enumerate() {
        node_of[s] = Some(i);
    }
    frames_with_parameters(model, sim, |f, params| {
        let at = |s: &usize| [params.zeta(*s)[0], params.zeta(*s)[1]];
        let next = hops(model, f, params);
        NetworkFrame {
            t: f.t,
            users: sources.iter().map(at).collect(),
            uavs: relays.iter().map(at).collect(),
            base: base.as_ref().map(at),
            next: order
                .iter()
                .map(|&s| next[s].and_then(|n| node_of[n]))
                .collect(),
            free_energy: f.free_energy,
            capacities: Vec::new(),
        }
    })
}
