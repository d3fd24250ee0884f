//! A model file run as `parasdm solve FILE` runs it: the file's solver section with the
//! command line's overrides, annealing when the model has manipulable parameters and no β is
//! given, the report named after the file. The command line and the language bindings share
//! this, so both produce the same report for the same file and options.

use super::{ModelFile, NamedModel, SolveReport, SolverSection};
use crate::anneal::AnnealStep;
use crate::capacity::PolicyRoute;
use crate::dynamics::{SimulationSettings, Simulator};
use crate::soft::Method;
use crate::Role;

/// Overrides of a file's `solver` section (the flags of `parasdm solve`); `None` keeps the
/// file's value, or the default.
///
/// ```
/// use parasdm::format::SolveOptions;
/// let options = SolveOptions::default().beta(20.0).tolerance(1e-10);
/// assert_eq!(options.beta, Some(20.0));
/// assert_eq!(options.method, None);
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[non_exhaustive]
pub struct SolveOptions {
    /// Solve at this one β with the parameters as given, without annealing.
    pub beta: Option<f64>,
    /// Tolerance on the Bellman residual.
    pub tolerance: Option<f64>,
    /// Iteration cap.
    pub max_iterations: Option<usize>,
    /// Fixed-point method.
    pub method: Option<Method>,
    /// Route of the constrained policy solves (files with constraints).
    pub route: Option<PolicyRoute>,
}

impl SolveOptions {
    /// Solves at `beta` without annealing.
    pub fn beta(mut self, beta: f64) -> Self {
        self.beta = Some(beta);
        self
    }
    /// Sets the tolerance on the Bellman residual.
    pub fn tolerance(mut self, tolerance: f64) -> Self {
        self.tolerance = Some(tolerance);
        self
    }
    /// Sets the iteration cap.
    pub fn max_iterations(mut self, max_iterations: usize) -> Self {
        self.max_iterations = Some(max_iterations);
        self
    }
    /// Sets the fixed-point method.
    pub fn method(mut self, method: Method) -> Self {
        self.method = Some(method);
        self
    }
    /// Sets the route of the constrained policy solves.
    pub fn route(mut self, route: PolicyRoute) -> Self {
        self.route = Some(route);
        self
    }
}

/// Whether `parasdm solve` anneals `built` (compiled from a file) under `options`: it has
/// manipulable parameters and no β is given.
pub fn anneals(built: &dyn NamedModel, options: &SolveOptions) -> bool {
    options.beta.is_none()
        && !built
            .parameters()
            .components_with(Role::Manipulable)
            .is_empty()
}

/// The report of `parasdm solve` for the file `parsed`, compiled as `built`, under
/// `options`: annealed if [`anneals`] (calling `observer` after every β step), else solved at
/// the one β of the options or of the file (default 1). Fails with the engine's error.
///
/// ```
/// use parasdm::format::{self, SolveOptions};
/// let parsed = format::load(concat!(env!("CARGO_MANIFEST_DIR"), "/models/relay-chain.json"))?;
/// let built = parsed.build()?;
/// let report = format::solve_file(&parsed, built.as_ref(), &SolveOptions::default().beta(5.0), &mut |_| {})?;
/// assert_eq!(report.beta, 5.0);
/// assert_eq!(report.model.as_deref(), parsed.name());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn solve_file(
    parsed: &ModelFile,
    built: &dyn NamedModel,
    options: &SolveOptions,
    observer: &mut dyn FnMut(&AnnealStep),
) -> crate::Result<SolveReport> {
    let section = parsed.solver();
    let mut settings = super::settings_from(section);
    let mut annealing = super::anneal_settings_from(section);
    let mut policy = super::policy_settings_from(section);
    if let Some(r) = options.route {
        policy.route = r;
    }
    let beta = options.beta.unwrap_or_else(|| super::beta_from(section));
    if let Some(t) = options.tolerance {
        settings.tolerance = t;
        annealing.soft.tolerance = t;
    }
    if let Some(m) = options.max_iterations {
        settings.max_iterations = m;
        annealing.soft.max_iterations = m;
    }
    if let Some(m) = options.method {
        settings.method = m;
        annealing.soft.method = m;
    }
    let mut report = if anneals(built, options) {
        annealing.policy = policy;
        super::anneal_report(built, &annealing, observer)?
    } else {
        super::solve_report_with(built, beta, settings, policy)?
    };
    report.model = parsed.name().map(str::to_string);
    Ok(report)
}

/// Sets the final time of `settings` (made from the file's `section`) to `horizon`, as
/// `parasdm simulate --horizon` does: without an `output_interval` in the file, frames are
/// recorded every `horizon / 20`; the interval never exceeds the horizon.
///
/// ```
/// use parasdm::format;
/// let mut settings = format::simulation_settings_from(None);
/// format::set_horizon(&mut settings, None, 4.0);
/// assert_eq!((settings.horizon, settings.output_interval), (4.0, 0.2));
/// ```
pub fn set_horizon(
    settings: &mut SimulationSettings,
    section: Option<&SolverSection>,
    horizon: f64,
) {
    settings.horizon = horizon;
    if section.and_then(|s| s.output_interval).is_none() {
        settings.output_interval = horizon / 20.0;
    }
    settings.output_interval = settings.output_interval.min(horizon);
}

/// The closed loop of `parasdm simulate` on `model` (compiled from a file): `settings` with
/// the file's policy constraints and exclusion constraints, if any.
pub fn simulator<'m>(model: &'m dyn NamedModel, settings: &SimulationSettings) -> Simulator<'m> {
    let simulator = Simulator::new(model.as_sdm())
        .settings(*settings)
        .constraints(model.constraints());
    match model.exclusion() {
        Some(exclusion) => simulator.exclusion(exclusion),
        None => simulator,
    }
}
