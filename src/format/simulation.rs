//! What `parasdm simulate` writes, whatever the kind: the [`SimulationReport`] around the
//! kind's frame rows, and the step records as CSV.

use serde::Serialize;

use super::exclusion::{ExclusionRecord, ZoneSpec};
use super::report::NamedMap;
use super::uav::FrameRow;
use crate::dynamics::{Frame, Simulation, StepRecord, Stop};
use crate::{ParaSdm, Parameters, Role};

/// What `parasdm simulate` writes; `F` is the kind's frame row ([`FrameRow`] for the UAV
/// network, [`super::CoverageFrameRow`] for dynamic clustering, [`super::TabularFrameRow`]
/// for tabular files).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimulationReport<F = FrameRow> {
    /// The file's `name`.
    pub model: Option<String>,
    /// Why the run ended.
    pub stop: Stop,
    /// True if the speed limit ever cut `u`: `d𝒱/dt ≤ 0` is then not guaranteed.
    pub guarantee_voided: bool,
    /// Right-hand-side evaluations (Bellman solve + adjoint each).
    pub evaluations: usize,
    /// Rejected adaptive steps.
    pub rejected: usize,
    /// With capacities: the worst `load - capacity` over all UAVs and steps (≤ 0: every
    /// capacity held throughout).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_constraint_excess: Option<f64>,
    /// With exclusion constraints: the no-fly zones (as in the file; the viewer draws them).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub zones: Vec<ZoneSpec>,
    /// With exclusion constraints: violations (0: none), filtered steps and the worst margin.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exclusion: Option<ExclusionRecord>,
    /// Tabular files: the role of every parameter block, by its owner's name (the viewer
    /// draws manipulable states as relays).
    #[serde(skip_serializing_if = "NamedMap::is_empty")]
    pub roles: NamedMap<Role>,
    /// Accepted steps.
    pub steps: Vec<StepRecord>,
    /// The trajectory: frames at t = 0 and every output interval.
    pub frames: Vec<F>,
}

/// The kind-independent part of a simulation report (stop, steps, counters) around `frames`.
pub fn report_with_frames<F>(sim: &Simulation, frames: Vec<F>) -> SimulationReport<F> {
    SimulationReport {
        model: None,
        stop: sim.stop.clone(),
        guarantee_voided: sim.guarantee_voided,
        evaluations: sim.evaluations,
        rejected: sim.rejected,
        max_constraint_excess: sim
            .steps
            .iter()
            .filter_map(|s| s.constraint_excess)
            .reduce(f64::max),
        zones: Vec::new(),
        exclusion: None,
        roles: NamedMap::default(),
        steps: sim.steps.clone(),
        frames,
    }
}

/// The step records as CSV (header line, then one row per accepted step; `exclusion_margin`
/// is empty without exclusion constraints).
pub fn steps_csv<F>(report: &SimulationReport<F>) -> String {
    let mut out = String::from(
        "t,step,free_energy,grad_norm,alpha,control_norm,vdot_predicted,vdot_realised,sweeps,wall_time,saturated,hessian_regularised,tracking_error,exclusion_margin\n",
    );
    for s in &report.steps {
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            s.t,
            s.step,
            s.free_energy,
            s.grad_norm,
            s.alpha,
            s.control_norm,
            s.vdot_predicted,
            s.vdot_realised,
            s.sweeps,
            s.wall_time,
            s.saturated,
            s.hessian_regularised,
            s.tracking_error.map_or(String::new(), |e| e.to_string()),
            s.exclusion_margin.map_or(String::new(), |m| m.to_string())
        ));
    }
    out
}

/// `row(frame, θ)` of every recorded frame of `sim`, with `θ` the frame's parameters in
/// `model`'s layout (frames of another length are skipped).
pub(super) fn frames_with_parameters<T>(
    model: &dyn ParaSdm,
    sim: &Simulation,
    mut row: impl FnMut(&Frame, &Parameters) -> T,
) -> Vec<T> {
    let mut params = model.parameters();
    let len = params.len();
    sim.frames
        .iter()
        .filter(|f| f.parameters.len() == len)
        .map(|f| {
            params.as_mut_slice().copy_from_slice(&f.parameters);
            row(f, &params)
        })
        .collect()
}
