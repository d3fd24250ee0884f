//! What `parasdm simulate` writes about a dynamic clustering / coverage file (a `clustering`
//! file whose points carry `dynamics`): the points move by their prescribed laws and the
//! feedback law `u(F)` steers the facilities (docs/math.md §4), with `𝒱 = Σ_i V*(i)` the free
//! energy of the clustering at β.
//!
//! ```
//! use parasdm::format::{self, ModelFile};
//! let text = r#"{"format": "parasdm/1", "kind": "clustering",
//!   "points": [[0, 0], [1, 0], [10, 0], [11, 0]],
//!   "dynamics": [{"constant_velocity": {"velocity": [0, 1]}}, null, null, null],
//!   "facilities": [[0, 1], [10, 1]],
//!   "solver": {"beta": 1, "horizon": 0.2, "output_interval": 0.1}}"#;
//! let ModelFile::Clustering(file) = format::parse(text)? else { unreachable!() };
//! let model = file.compile()?;
//! let settings = format::simulation_settings_from(file.solver.as_ref());
//! let sim = parasdm::dynamics::simulate(&model, &settings)?;
//! let report = format::coverage_report(&model, &sim);
//! assert_eq!(report.frames.len(), 3);
//! assert_eq!(report.frames[2].assignment.get("point-4").map(String::as_str), Some("facility-2"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use serde::Serialize;

use super::bundled::Named;
use super::report::NamedMap;
use super::simulation::{frames_with_parameters, report_with_frames, SimulationReport};
use super::NamedModel;
use crate::dynamics::simulate::Simulation;
use crate::models::clustering::Clustering;
use crate::render::svg::NetworkFrame;

/// The points and facilities at an output time, by name.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CoverageFrameRow {
    /// Time.
    pub t: f64,
    /// `𝒱`.
    pub free_energy: f64,
    /// Facility positions, `facility-1` first.
    pub facilities: Vec<[f64; 2]>,
    /// Point positions, `point-1` first.
    pub points: Vec<[f64; 2]>,
    /// The facility (action name) of every point under the arg-min policy.
    pub assignment: NamedMap<String>,
}

/// The frames of `sim` for [`crate::render::svg::network_svg_labelled`]: points as the sources,
/// facilities as the relays (state `n + a` stands for facility `a`), no base.
pub fn coverage_frames(model: &Named<Clustering>, sim: &Simulation) -> Vec<NetworkFrame> {
    let clustering = model.inner();
    let n = clustering.points().len();
    frames_with_parameters(clustering, sim, |f, params| NetworkFrame {
        t: f.t,
        users: (0..n)
            .map(|s| [params.zeta(s)[0], params.zeta(s)[1]])
            .collect(),
        uavs: clustering.facility_positions(params),
        base: None,
        next: f.routes.iter().map(|r| r.map(|a| n + a)).collect(),
        free_energy: f.free_energy,
        capacities: Vec::new(),
    })
}

/// The JSON result of `parasdm simulate` on a clustering file (model name left empty).
pub fn coverage_report(
    model: &Named<Clustering>,
    sim: &Simulation,
) -> SimulationReport<CoverageFrameRow> {
    let n = model.inner().points().len();
    let frames = coverage_frames(model, sim)
        .into_iter()
        .map(|f| CoverageFrameRow {
            t: f.t,
            free_energy: f.free_energy,
            assignment: NamedMap(
                f.next
                    .iter()
                    .take(n)
                    .enumerate()
                    .filter_map(|(s, next)| {
                        next.map(|j| {
                            (
                                model.state_name(s).to_string(),
                                model.action_name(j - n).to_string(),
                            )
                        })
                    })
                    .collect(),
            ),
            facilities: f.uavs,
            points: f.users,
        })
        .collect();
    report_with_frames(sim, frames)
}
