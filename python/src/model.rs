//! `parasdm._native.Model`: a model file of the `parasdm/1` format, and what `parasdm solve`
//! and `parasdm simulate` report for it (the same JSON, made by the same library functions).

use numpy::PyArray1;
use parasdm::dynamics::{Simulation, SimulationSettings};
use parasdm::format::{
    self, ModelFile, Named, NamedModel, SimulationReport, SolveOptions, TabularSdm,
};
use parasdm::models::clustering::Clustering;
use parasdm::models::relay::RelayNetwork;
use parasdm::{ConstrainedSettings, ConstrainedSolver, SoftSolver};
use pyo3::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use crate::errors::{detached, parse_name, Failure};

/// A model file compiled by [`ModelFile::build`], kept in the type `parasdm simulate` needs.
#[derive(Debug)]
enum Compiled {
    Tabular(TabularSdm),
    /// `small_cells` and `uav_network` files (a `placement: anneal` network already placed).
    Network(Named<RelayNetwork>),
    Clustering(Named<Clustering>),
}

impl Compiled {
    /// Validates and compiles `file` (annealing the placement of a `placement: anneal`
    /// network), as [`ModelFile::build`] does.
    fn of(file: &ModelFile) -> Result<Self, Failure> {
        Ok(match file {
            ModelFile::Tabular(m) => Compiled::Tabular(m.compile()?),
            ModelFile::SmallCells(m) => Compiled::Network(m.compile()?),
            ModelFile::UavNetwork(m) => Compiled::Network(m.compile()?),
            ModelFile::Clustering(m) => Compiled::Clustering(m.compile()?),
            other => {
                return Err(Failure::Usage(format!(
                    "models of kind `{}` are not supported by this version of the package",
                    other.kind()
                )))
            }
        })
    }

    fn named(&self) -> &dyn NamedModel {
        match self {
            Compiled::Tabular(m) => m,
            Compiled::Network(m) => m,
            Compiled::Clustering(m) => m,
        }
    }
}

/// A parsed model file, immutable. It is compiled (and a `placement: anneal` network placed)
/// by the first call that needs the compiled model, with the GIL released, and the compiled
/// model is kept for every later call.
#[pyclass(module = "parasdm._native", frozen)]
pub struct Model {
    file: ModelFile,
    /// The compiled model, once a call compiled it.
    compiled: Mutex<Option<Arc<Compiled>>>,
    /// How many times the file was compiled (at most once unless compiling failed).
    compilations: AtomicUsize,
}

impl Model {
    fn new(file: ModelFile) -> Self {
        Model {
            file,
            compiled: Mutex::new(None),
            compilations: AtomicUsize::new(0),
        }
    }

    /// The compiled model: the kept one, else the file compiled now (and kept). Concurrent
    /// first calls compile once: the others wait for it.
    fn compiled(&self) -> Result<Arc<Compiled>, Failure> {
        let mut kept = self.compiled.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(compiled) = kept.as_ref() {
            return Ok(Arc::clone(compiled));
        }
        self.compilations.fetch_add(1, Ordering::Relaxed);
        let compiled = Arc::new(Compiled::of(&self.file)?);
        *kept = Some(Arc::clone(&compiled));
        Ok(compiled)
    }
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
        Ok(Model::new(file))
    }

    /// Parses a model from the text of a file.
    #[staticmethod]
    fn from_json(py: Python<'_>, text: &str) -> PyResult<Self> {
        let file = detached(py, || Ok(format::parse(text)?))?;
        Ok(Model::new(file))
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
    /// prints (counts of states, actions, transitions, parameters). A `uav_network` is
    /// checked with its UAVs unplaced, as `parasdm validate` does (placing them by annealing
    /// is left to the first call that needs the compiled model); any other model is compiled
    /// here and kept.
    fn validate(&self, py: Python<'_>) -> PyResult<String> {
        detached(py, || {
            if let ModelFile::UavNetwork(_) = &self.file {
                return Ok(self.file.check()?.0.summary().to_string());
            }
            Ok(self.compiled()?.named().summary().to_string())
        })
    }

    /// How many times this object compiled its file: 1 once a call needed the compiled
    /// model (it is kept), 0 before.
    #[getter]
    fn compilations(&self) -> usize {
        self.compilations.load(Ordering::Relaxed)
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
            let compiled = self.compiled()?;
            let built = compiled.named();
            if let Some(wanted) = anneal {
                if wanted != format::anneals(built, &options) {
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
                built,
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
            match (&self.file, self.compiled()?.as_ref()) {
                (ModelFile::UavNetwork(_), Compiled::Network(m)) => {
                    simulated(m, &settings, name, format::simulation_report)
                }
                (ModelFile::Clustering(_), Compiled::Clustering(m)) => {
                    simulated(m, &settings, name, format::coverage_report)
                }
                (ModelFile::Tabular(_), Compiled::Tabular(m)) => {
                    m.check_something_moves()?;
                    simulated(m, &settings, name, format::tabular_report)
                }
                (other, _) => Err(Failure::Usage(format!(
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
            Ok(self.compiled()?.named().parameters().as_slice().to_vec())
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
            let beta = beta.unwrap_or_else(|| format::beta_from(self.file.solver()));
            gradient(&self.file, self.compiled()?.named(), beta)
        })?;
        Ok(PyArray1::from_vec(py, g))
    }
}
