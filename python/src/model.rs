//! `parasdm._native.Model`: a model file of the `parasdm/1` format, and what `parasdm solve`
//! and `parasdm simulate` report for it (the same JSON, made by the same library functions).

use numpy::PyArray1;
use parasdm::dynamics::{Simulation, SimulationSettings};
use parasdm::format::{self, ModelFile, NamedModel, SimulationReport, SolveOptions};
use parasdm::{ConstrainedSettings, ConstrainedSolver, SoftSolver};
use pyo3::prelude::*;

use crate::errors::{detached, parse_name, Failure};

/// A parsed model file. Immutable: every call compiles it afresh, with the GIL released.
#[pyclass(module = "parasdm._native", frozen)]
pub struct Model {
    file: ModelFile,
}

/// Serialises a report as the command line writes it.
fn to_json(report: &impl serde::Serialize) -> Result<String, Failure> {
    serde_json::to_string(report).map_err(|e| Failure::Usage(format!("cannot serialise: {e}")))
}

/// `∂𝒱/∂θ` of `model` at `beta` with the file's settings (on the constrained fixed point
/// when the file has constraints).
fn gradient(file: &ModelFile, model: &dyn NamedModel, beta: f64) -> Result<Vec<f64>, Failure> {
    let settings = format::settings_from(file.solver());
    if model.constraints().is_empty() {
        let mut solver = SoftSolver::new(model.as_sdm(), beta, settings)?;
        solver.solve()?;
        return Ok(solver.gradient()?);
    }
    let settings = ConstrainedSettings::default()
        .soft(settings)
        .policy(format::policy_settings_from(file.solver()));
    let mut solver = ConstrainedSolver::new(model.as_sdm(), model.constraints(), beta, settings)?;
    solver.solve()?;
    Ok(solver.gradient()?)
}

/// The JSON report `report` makes of the closed loop of `model` under `settings`, named
/// `name`.
fn simulated<M: NamedModel, F: serde::Serialize>(
    model: &M,
    settings: &SimulationSettings,
    name: Option<&str>,
    report: impl FnOnce(&M, &Simulation) -> SimulationReport<F>,
) -> Result<String, Failure> {
    let sim = format::simulator(model, settings).run()?;
    let mut report = report(model, &sim);
    report.model = name.map(str::to_string);
    to_json(&report)
}

#[pymethods]
impl Model {
    /// Reads and parses the model file at `path` (not yet validated: see `validate`).
    #[staticmethod]
    fn load(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        let file = detached(py, || Ok(format::load(&path)?))?;
        Ok(Model { file })
    }

    /// Parses a model from the text of a file.
    #[staticmethod]
    fn from_json(py: Python<'_>, text: &str) -> PyResult<Self> {
        let file = detached(py, || Ok(format::parse(text)?))?;
        Ok(Model { file })
    }

    /// The model as the text of a file (pretty-printed JSON).
    fn to_json(&self) -> String {
        self.file.to_json()
    }

    /// The file's `kind`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.file.kind()
    }

    /// The file's `name`, if any.
    #[getter]
    fn name(&self) -> Option<String> {
        self.file.name().map(str::to_string)
    }

    /// Validates and compiles the model; returns the one-line summary `parasdm validate`
    /// prints (counts of states, actions, transitions, parameters).
    fn validate(&self, py: Python<'_>) -> PyResult<String> {
        detached(py, || Ok(self.file.check()?.0.summary().to_string()))
    }

    /// The report of `parasdm solve` with these overrides, as JSON text.
    #[pyo3(signature = (beta=None, method=None, tolerance=None, max_iterations=None, route=None, anneal=None))]
    #[allow(clippy::too_many_arguments)]
    fn solve_json(
        &self,
        py: Python<'_>,
        beta: Option<f64>,
        method: Option<String>,
        tolerance: Option<f64>,
        max_iterations: Option<usize>,
        route: Option<String>,
        anneal: Option<bool>,
    ) -> PyResult<String> {
        detached(py, || {
            let mut options = SolveOptions::default();
            options.beta = beta;
            options.tolerance = tolerance;
            options.max_iterations = max_iterations;
            options.method = method.map(|m| parse_name("method", &m)).transpose()?;
            options.route = route.map(|r| parse_name("route", &r)).transpose()?;
            let built = self.file.build()?;
            if let Some(wanted) = anneal {
                if wanted != format::anneals(built.as_ref(), &options) {
                    return Err(Failure::Usage(if wanted {
                        "this model has no manipulable parameters to anneal (or a β was given)"
                            .into()
                    } else {
                        "give a β to solve a model with manipulable parameters without annealing"
                            .into()
                    }));
                }
            }
            to_json(&format::solve_file(
                &self.file,
                built.as_ref(),
                &options,
                &mut |_| {},
            )?)
        })
    }

    /// The JSON report of `parasdm simulate` (file settings; `horizon` and `beta` override
    /// them), as JSON text.
    #[pyo3(signature = (horizon=None, beta=None))]
    fn simulate_json(
        &self,
        py: Python<'_>,
        horizon: Option<f64>,
        beta: Option<f64>,
    ) -> PyResult<String> {
        detached(py, || {
            let section = self.file.solver();
            let mut settings = format::simulation_settings_from(section);
            settings.law = format::law_from(&section.cloned().unwrap_or_default());
            if let Some(h) = horizon {
                format::set_horizon(&mut settings, section, h);
            }
            if let Some(b) = beta {
                settings.beta = b;
            }
            let name = self.file.name();
            match &self.file {
                ModelFile::UavNetwork(spec) => {
                    simulated(&spec.compile()?, &settings, name, format::simulation_report)
                }
                ModelFile::Clustering(spec) => {
                    simulated(&spec.compile()?, &settings, name, format::coverage_report)
                }
                ModelFile::Tabular(spec) => simulated(
                    &spec.compile_for_simulation()?,
                    &settings,
                    name,
                    format::tabular_report,
                ),
                other => Err(Failure::Usage(format!(
                    "simulate needs a model of kind `uav_network`, `clustering` or `tabular`, not `{}`",
                    other.kind()
                ))),
            }
        })
    }

    /// The parameters θ of the compiled model (flat, in the engine's layout: every state's
    /// block, then every action's).
    fn parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let theta = detached(py, || {
            Ok(self.file.build()?.parameters().as_slice().to_vec())
        })?;
        Ok(PyArray1::from_vec(py, theta))
    }

    /// `∂𝒱/∂θ` at `beta` (default: the file's β, else 1) for every component of θ, by one
    /// adjoint solve, in the layout of `parameters()`.
    #[pyo3(signature = (beta=None))]
    fn gradient<'py>(
        &self,
        py: Python<'py>,
        beta: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let g = detached(py, || {
            let built = self.file.build()?;
            let beta = beta.unwrap_or_else(|| format::beta_from(self.file.solver()));
            gradient(&self.file, built.as_ref(), beta)
        })?;
        Ok(PyArray1::from_vec(py, g))
    }
}
