//! The annealing driver: the β schedule around the parameter updates, the log, the
//! splitting between β steps and the hard polish at the end (see the module docs).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::centroid::{centroid_rounds, declares_squared_distances, flow_neighbours};
use super::descent::gradient_descent;
use super::polish::{hard_polish, no_routes, Polished};
use super::split::{SplitReport, Splitter};
use super::{
    AnnealResult, AnnealSettings, AnnealStep, ParameterUpdate, PhaseTransition, Splitting,
};
use crate::capacity::{ConstrainedSettings, ConstrainedSolver, Constraint};
use crate::engine::layered::LayeredPass;
use crate::error::{Error, Result};
use crate::model::exclusion::{Exclusion, PlacedExclusion};
use crate::model::params::{Parameters, Role};
use crate::model::ParaSdm;
use crate::soft::SoftSolver;
use crate::solver::Drivable;

/// With [`Splitting::MassConstrained`], a β step is shortened to land this factor past the
/// next critical β of a group (and is never shorter than this factor).
const CRITICAL_STEP: f64 = 1.1;

/// With parameter-dependent transitions, the first β is raised while the parameter update
/// there raises the start's hard cost by more than this, relative.
const START_RISE: f64 = 1e-9;

/// Deterministic annealing of a model's manipulable parameters (see the module docs), set up
/// step by step and started by [`run`](Self::run):
///
/// ```
/// use parasdm::anneal::{AnnealSettings, Annealer};
/// use parasdm::models::clustering::Clustering;
/// // two well separated pairs of points, two facilities
/// let model = Clustering::new(&[[0.0, 0.0], [0.0, 1.0], [10.0, 0.0], [10.0, 1.0]], 2)?;
/// let mut betas = Vec::new();
/// let result = Annealer::new(&model)
///     .settings(AnnealSettings::default())
///     .observer(|step| betas.push(step.beta))
///     .run()?;
/// let mut centres: Vec<f64> = (0..2).map(|a| result.parameters.eta(a)[0]).collect();
/// centres.sort_by(f64::total_cmp);
/// assert!((centres[0] - 0.0).abs() < 1e-3 && (centres[1] - 10.0).abs() < 1e-3);
/// assert!((result.hard.cost - 4.0 * 0.25).abs() < 1e-6);
/// assert_eq!(betas.len(), result.log.len());
/// # Ok::<(), parasdm::Error>(())
/// ```
///
/// With [`constraints`](Self::constraints) every β solves the **capacity-constrained** fixed
/// point of [`ConstrainedSolver`] (docs/math.md §7): the gradient route uses its exact
/// implicit gradient, and the centroid update the flows of the constrained policy (with the
/// constraint set fixed, a round still cannot increase the constrained `𝒱`: `𝒱(θ') =
/// min_{μ∈C} F(μ, θ') ≤ F(μ, θ') ≤ F(μ, θ)`). The hard cost is then that of the most
/// probable action of the constrained policy in every state. Infeasible constraints fail
/// before annealing, naming them; constraints that never bind give the unconstrained run.
///
/// With [`exclusion`](Self::exclusion) (no-fly zones, a minimum separation; docs/math.md §11)
/// the start is projected onto their feasible set, and so is every parameter update (the
/// centroid minimiser, each gradient trial, the kicks between β steps, each Lloyd move of the
/// hard polish): the annealed positions are feasible. The mass-constrained splitting parks
/// copies coincident or far out of play, where the projection would move them (apart, out
/// of a zone), so the splitting is then [`Splitting::Random`], and the polish does not
/// relocate facilities.
///
/// ```
/// use parasdm::anneal::Annealer;
/// use parasdm::model::{Exclusion, Zone};
/// use parasdm::models::clustering::Clustering;
/// // points around the origin, one facility, and a no-fly disc of radius 1 there
/// let model = Clustering::new(&[[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], 1)?;
/// let zone = Exclusion::new(vec![Zone::Disc { centre: [0.0, 0.0], radius: 1.0 }], 0.0)?;
/// let result = Annealer::new(&model).exclusion(&zone).run()?;
/// let y = result.parameters.eta(0);
/// assert!((y[0].hypot(y[1]) - 1.0).abs() < 1e-9); // on the boundary, not at the centroid
/// # Ok::<(), parasdm::Error>(())
/// ```
///
/// ```
/// use parasdm::anneal::Annealer;
/// use parasdm::capacity::{Constraint, LinearTerm};
/// use parasdm::models::clustering::Clustering;
/// // four points on the y axis, one at (10, 0), two facilities (the actions), each
/// // serving at most three points: Σ_i μ(a|i) ≤ 3
/// let points = [[0.0, 0.0], [0.0, 1.0], [0.0, 2.0], [0.0, 3.5], [10.0, 0.0]];
/// let model = Clustering::new(&points, 2)?;
/// let caps: Vec<Constraint> = (0..2)
///     .map(|a| Constraint::Linear {
///         terms: (0..5).map(|i| LinearTerm { state: i, action: a, weight: 1.0 }).collect(),
///         bound: 3.0,
///     })
///     .collect();
/// let result = Annealer::new(&model).constraints(&caps).run()?;
/// assert!(result.loads.iter().all(|&l| l <= 3.0 + 1e-6));
/// // best split: {(0,0), (10,0)} and {(0,1), (0,2), (0,3.5)}: 100/2 + 19/6
/// assert!((result.hard.cost - (50.0 + 19.0 / 6.0)).abs() < 1e-6, "{}", result.hard.cost);
/// # Ok::<(), parasdm::Error>(())
/// ```
pub struct Annealer<'a> {
    model: &'a dyn ParaSdm,
    settings: AnnealSettings,
    constraints: &'a [Constraint],
    exclusion: Option<&'a Exclusion>,
    start: Option<&'a Parameters>,
    observer: Box<dyn FnMut(&AnnealStep) + 'a>,
}

impl std::fmt::Debug for Annealer<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Annealer")
            .field("settings", &self.settings)
            .field("constraints", &self.constraints)
            .field("exclusion", &self.exclusion)
            .field("start", &self.start)
            .finish()
    }
}

impl<'a> Annealer<'a> {
    /// Anneals `model` from its own parameters, with [`AnnealSettings::default`] and no
    /// constraints.
    pub fn new(model: &'a dyn ParaSdm) -> Self {
        Self {
            model,
            settings: AnnealSettings::default(),
            constraints: &[],
            exclusion: None,
            start: None,
            observer: Box::new(|_| {}),
        }
    }

    /// The schedule, update and solver settings.
    #[must_use]
    pub fn settings(mut self, settings: AnnealSettings) -> Self {
        self.settings = settings;
        self
    }

    /// Linear constraints on the policy (capacities): every β then solves the constrained
    /// fixed point, computed as [`AnnealSettings::policy`] says. Empty: none.
    #[must_use]
    pub fn constraints(mut self, constraints: &'a [Constraint]) -> Self {
        self.constraints = constraints;
        self
    }

    /// No-fly zones and a minimum separation on the manipulable positions (each manipulable
    /// block must be planar), see the type's docs.
    #[must_use]
    pub fn exclusion(mut self, exclusion: &'a Exclusion) -> Self {
        self.exclusion = Some(exclusion);
        self
    }

    /// Starts from `start` (the model's layout) instead of the model's own parameters, e.g.
    /// a frame of a simulation.
    #[must_use]
    pub fn start(mut self, start: &'a Parameters) -> Self {
        self.start = Some(start);
        self
    }

    /// Calls `observer` after every β step (progress bars, logs). When annealing resumes after
    /// a relocation ([`AnnealSettings::resume_after_relocation`]) the steps of the resumed
    /// run follow, from a β below `beta_max` again.
    #[must_use]
    pub fn observer(mut self, observer: impl FnMut(&AnnealStep) + 'a) -> Self {
        self.observer = Box::new(observer);
        self
    }

    /// Runs the schedule from `beta_min` to `beta_max`.
    pub fn run(self) -> Result<AnnealResult> {
        let Self {
            model,
            settings,
            constraints,
            exclusion,
            start,
            mut observer,
        } = self;
        settings.validate()?;
        let beta = settings.beta_min;
        let layout = model.parameters();
        let exclusion = exclusion
            .map(|e| PlacedExclusion::new(e, start.unwrap_or(&layout)))
            .transpose()?;
        let setup = (start, &settings, exclusion);
        if constraints.is_empty() {
            let solver = SoftSolver::new(model, beta, settings.soft)?;
            return anneal(solver, setup, &mut *observer);
        }
        let constrained = ConstrainedSettings {
            soft: settings.soft,
            policy: settings.policy,
        };
        let solver = ConstrainedSolver::new(model, constraints, beta, constrained)?;
        anneal(solver, setup, &mut *observer)
    }
}

/// The annealing loop on any fixed-point solver, from `start` (default: the model's
/// parameters) projected onto the exclusion constraints' feasible set.
fn anneal<'m, S: Drivable<'m>>(
    mut solver: S,
    (start, settings, exclusion): (
        Option<&Parameters>,
        &AnnealSettings,
        Option<PlacedExclusion>,
    ),
    observer: &mut dyn FnMut(&AnnealStep),
) -> Result<AnnealResult> {
    if let Some(start) = start {
        solver.set_parameters(start)?;
    }
    let mut run = Run::new(&solver, settings, exclusion)?;
    if let Some(e) = &run.exclusion {
        e.project_parameters(&mut run.params)?;
        solver.set_parameters(&run.params)?;
    }
    run.first_solve(&mut solver)?;
    run.entropy_safe_start(&mut solver)?;
    run.anneal_to_max(&mut solver, observer)?;
    let mut polished = run.polish(&mut solver)?;
    if let Some(critical) = polished.relocated_critical_beta.filter(|_| run.resumable()) {
        polished = run.resume(&mut solver, critical, polished, observer)?;
    }
    run.finish(solver, polished)
}

/// The state of one annealing run between β steps.
struct Run<'s> {
    settings: &'s AnnealSettings,
    /// The exclusion constraints on the manipulable blocks, if any.
    exclusion: Option<PlacedExclusion<'s>>,
    params: Parameters,
    manipulable: Vec<usize>,
    /// The spread of the parameters, the unit of every tolerance and perturbation.
    scale: f64,
    update: ParameterUpdate,
    beta: f64,
    beta_start: f64,
    rng: ChaCha8Rng,
    log: Vec<AnnealStep>,
    phase_transitions: Vec<PhaseTransition>,
    splitter: Splitter,
    split_report: SplitReport,
    /// `∂𝒱/∂θ` at the last step's solution (`None` where it could not be resolved).
    gradient: Option<Vec<f64>>,
    /// The one-pass evaluation of an acyclic model solved by components (docs/math.md §10),
    /// which the centroid rounds and the hard polish use instead of the solver when the
    /// fixed point is the plain soft one (no capacity constraints) and no exclusion
    /// constraints apply.
    layered: Option<LayeredPass>,
    notes: Vec<String>,
}

impl<'s> Run<'s> {
    /// The run at the solver's parameters; resolves [`ParameterUpdate::Auto`].
    fn new<'m, S: Drivable<'m>>(
        solver: &S,
        settings: &'s AnnealSettings,
        exclusion: Option<PlacedExclusion<'s>>,
    ) -> Result<Self> {
        let params = solver.model().parameters().clone();
        let squared = declares_squared_distances(solver.model())?;
        let update = match settings.update {
            ParameterUpdate::Auto if squared => ParameterUpdate::Centroid,
            ParameterUpdate::Auto => ParameterUpdate::Gradient,
            ParameterUpdate::Centroid if !squared => {
                return Err(Error::InvalidSetting {
                    name: "update",
                    reason: "the centroid update needs a model that implements squared_distance_terms for every transition".into(),
                })
            }
            other => other,
        };
        let by_components = settings
            .soft
            .decomposition
            .by_components(solver.model(), settings.soft.linear_solver);
        let layered = if update == ParameterUpdate::Centroid && exclusion.is_none() && by_components
        {
            LayeredPass::new(solver.model())?
        } else {
            None
        };
        Ok(Self {
            layered,
            settings,
            exclusion,
            manipulable: params.components_with(Role::Manipulable),
            scale: spread(&params),
            params,
            update,
            beta: settings.beta_min,
            beta_start: settings.beta_min,
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
            log: Vec::new(),
            phase_transitions: Vec::new(),
            splitter: Splitter::default(),
            split_report: SplitReport::default(),
            gradient: None,
            notes: Vec::new(),
        })
    }

    /// Solves at `beta_min`, raising β by τ while the free energy diverges (γ = 1).
    fn first_solve<'m, S: Drivable<'m>>(&mut self, solver: &mut S) -> Result<()> {
        let s = self.settings;
        loop {
            solver.set_beta(self.beta)?;
            match solver.solve() {
                Ok(_) => break,
                Err(Error::Divergence { .. }) if self.beta * s.growth <= s.beta_max => {
                    solver.clear_warm_start();
                    self.beta *= s.growth;
                }
                Err(e) => return Err(e),
            }
        }
        if self.beta > s.beta_min {
            self.notes.push(format!(
                "the free energy diverges at β_min = {:.3e} (γ = 1 with cycles); annealing started at the smallest usable β = {:.3e}",
                s.beta_min, self.beta
            ));
        }
        self.beta_start = self.beta;
        Ok(())
    }

    /// Moves θ₂ to a stationary point of `𝒱` at the present β (the module docs' step 2), from
    /// and to a solved `solver`; returns the rounds or line-search steps taken.
    fn update_parameters<'m, S: Drivable<'m>>(&mut self, solver: &mut S) -> Result<usize> {
        let setup = (self.settings, self.exclusion.as_ref());
        let layered = self
            .layered
            .as_mut()
            .filter(|_| plain_fixed_point(&*solver));
        match self.update {
            ParameterUpdate::Centroid => centroid_rounds(
                solver,
                &mut self.params,
                &self.manipulable,
                (setup.0, setup.1, layered),
                self.scale,
            ),
            _ => gradient_descent(
                solver,
                &mut self.params,
                &self.manipulable,
                setup,
                self.scale,
            ),
        }
    }

    /// With transitions that depend on the parameters, raises the first β by τ while the
    /// parameter update there from the start raises the start's hard cost (by more than
    /// [`START_RISE`] relative; docs/math.md §6,
    /// "the start with moving transitions"): below that β the path entropy, which `p(·;θ)`
    /// lets θ₂ raise directly, outweighs the cost, and its minimiser is no start for the hard
    /// problem. From and to a solved `solver` at the start; each trial starts afresh.
    fn entropy_safe_start<'m, S: Drivable<'m>>(&mut self, solver: &mut S) -> Result<()> {
        let s = self.settings;
        if !solver.model().transitions_depend_on_parameters() || self.manipulable.is_empty() {
            return Ok(());
        }
        let start_cost = match solver.best_routes() {
            Ok(h) => h.cost,
            // no proper routes at the start: nothing to keep
            Err(e) if no_routes(&e) => return Ok(()),
            Err(e) => return Err(e),
        };
        let start = self.params.clone();
        let first = self.beta;
        let mut raised_from = None;
        loop {
            self.update_parameters(solver)?;
            let cost = match solver.best_routes() {
                Ok(h) => h.cost,
                Err(e) if no_routes(&e) => f64::INFINITY,
                Err(e) => return Err(e),
            };
            self.params.clone_from(&start);
            solver.set_parameters(&self.params)?;
            // a rise at rounding level is no rise
            if cost <= start_cost + START_RISE * start_cost.abs()
                || self.beta * s.growth > s.beta_max
            {
                break;
            }
            raised_from.get_or_insert(cost);
            self.beta *= s.growth;
            self.solve_afresh(solver)?;
        }
        if let Some(cost) = raised_from {
            self.notes.push(format!(
                "the transitions depend on the parameters: at β = {first:.3e} the parameter update from the start raised its hard cost from {start_cost} to {cost} (the path entropy outweighs the cost there); annealing started at β = {:.3e}",
                self.beta
            ));
            self.beta_start = self.beta;
        }
        self.solve_afresh(solver)
    }

    /// Solves at `self.beta` without a warm start, raising β by τ while the free energy
    /// diverges there (as [`first_solve`](Self::first_solve)).
    fn solve_afresh<'m, S: Drivable<'m>>(&mut self, solver: &mut S) -> Result<()> {
        loop {
            solver.set_beta(self.beta)?;
            solver.clear_warm_start();
            match solver.solve() {
                Ok(_) => return Ok(()),
                Err(e)
                    if critical_or_singular(&e)
                        && self.beta * self.settings.growth <= self.settings.beta_max =>
                {
                    self.beta *= self.settings.growth;
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// The parameter update at the present β, from and to a solved `solver`, and its record.
    fn step<'m, S: Drivable<'m>>(&mut self, solver: &mut S) -> Result<AnnealStep> {
        let before = self.params.clone();
        let free_energy_start = solver.solution()?.as_ref().free_energy;
        let (s, scale) = (self.settings, self.scale);
        let iterations = self.update_parameters(solver)?;
        self.gradient = match solver.gradient() {
            Ok(g) => Some(g),
            Err(e) if near_critical(&e) => None,
            Err(e) => return Err(e),
        };
        let manipulable = &self.manipulable;
        Ok(AnnealStep {
            beta: self.beta,
            free_energy_start,
            free_energy: solver.solution()?.as_ref().free_energy,
            hard_cost: match solver.hard_evaluation() {
                Ok(h) => Some(h.cost),
                Err(Error::HardPolicyCycles { .. }) => None,
                Err(e) => return Err(e),
            },
            gradient_norm: self
                .gradient
                .as_ref()
                .map(|g| norm(manipulable.iter().map(|&i| g[i]))),
            parameter_move: norm(
                manipulable
                    .iter()
                    .map(|&i| self.params.as_slice()[i] - before.as_slice()[i]),
            ),
            parameter_iterations: iterations,
            distinct_positions: distinct_positions(
                &self.params,
                s.distinct_tolerance * scale,
                &|o| self.splitter.is_parked(o),
            ),
            copies_parked: self.split_report.parked,
            facilities_split: self.split_report.split,
            manipulable: manipulable
                .iter()
                .map(|&i| self.params.as_slice()[i])
                .collect(),
        })
    }

    /// Logs `step`, noting a phase transition where the count of distinct positions changed.
    fn record(&mut self, step: AnnealStep) {
        if let Some(prev) = self.log.last() {
            if prev.distinct_positions != step.distinct_positions {
                self.phase_transitions.push(PhaseTransition {
                    beta: step.beta,
                    from: prev.distinct_positions,
                    to: step.distinct_positions,
                });
            }
        }
        self.log.push(step);
    }

    /// The next β (shortened to land just past the next critical β of a facility in use
    /// while copies are parked), the splitting and the seeded kick, and the solve there.
    fn next_beta<'m, S: Drivable<'m>>(&mut self, solver: &mut S) -> Result<()> {
        let s = self.settings;
        let mut next = (self.beta * s.growth).min(s.beta_max);
        self.split_report = SplitReport::default();
        let groups = match (self.update, s.splitting) {
            (ParameterUpdate::Centroid, Splitting::MassConstrained)
                if s.perturbation > 0.0
                    && !self.manipulable.is_empty()
                    && self.exclusion.is_none() =>
            {
                match solver.occupancy() {
                    Ok(w) => {
                        let policy = &solver.solution()?.as_ref().policy;
                        let (neighbours, _) =
                            flow_neighbours(solver.model(), &w, policy, &self.params)?;
                        // e^{-745} is below the smallest positive double
                        let far = self.scale + (self.scale * self.scale + 745.0 / self.beta).sqrt();
                        let groups = self.splitter.park(
                            &mut self.params,
                            &neighbours,
                            s.distinct_tolerance * self.scale,
                            far,
                            &mut self.split_report,
                        );
                        if let Some(critical) = self.splitter.next_critical_beta(&groups, self.beta)
                        {
                            next =
                                next.min((critical * CRITICAL_STEP).max(self.beta * CRITICAL_STEP));
                        }
                        if self.split_report.parked > 0 {
                            solver.set_parameters(&self.params)?;
                        }
                        Some(groups)
                    }
                    // no flows at a critical point: kick everything
                    Err(e) if no_routes(&e) => None,
                    Err(e) => return Err(e),
                }
            }
            _ => None,
        };
        self.beta = next;
        solver.set_beta(self.beta)?;
        let unperturbed = (self.params.clone(), self.splitter.clone());
        let size = s.perturbation * self.scale;
        if let (Some(groups), true) = (
            &groups,
            self.beta >= s.beta_max && self.splitter.has_parked(),
        ) {
            // before the last β: no copy may stay parked
            self.splitter.split(
                &mut self.params,
                groups,
                self.beta,
                size,
                true,
                &mut self.split_report,
            );
            solver.set_parameters(&self.params)?;
        }
        // no kick before the last β: the result is then a converged stationary point
        if s.perturbation > 0.0 && self.beta < s.beta_max {
            let kicked: std::collections::BTreeSet<usize> = match &groups {
                Some(groups) => {
                    self.splitter.split(
                        &mut self.params,
                        groups,
                        self.beta,
                        size,
                        false,
                        &mut self.split_report,
                    );
                    self.params
                        .blocks()
                        .filter(|(_, _, range)| self.split_report.singles.contains(&range.start))
                        .flat_map(|(_, _, range)| range)
                        .collect()
                }
                None => self.manipulable.iter().copied().collect(),
            };
            // one draw per component whether kicked or not: the seed's stream stays the same
            for &i in &self.manipulable {
                let kick = size * (2.0 * self.rng.random::<f64>() - 1.0);
                if kicked.contains(&i) {
                    self.params.as_mut_slice()[i] += kick;
                }
            }
            if let Some(e) = &self.exclusion {
                e.project_parameters(&mut self.params)?;
            }
            solver.set_parameters(&self.params)?;
        }
        match solver.solve() {
            Ok(_) => Ok(()),
            // the kick pushed relays past the critical point: anneal on without it
            Err(e) if critical_or_singular(&e) && s.perturbation > 0.0 => {
                (self.params, self.splitter) = unperturbed;
                solver.set_parameters(&self.params)?;
                solver.clear_warm_start();
                solver.solve().map(|_| ())
            }
            Err(e) => Err(e),
        }
    }

    /// The β steps from the present (solved) β to `beta_max`, each logged and observed.
    fn anneal_to_max<'m, S: Drivable<'m>>(
        &mut self,
        solver: &mut S,
        observer: &mut dyn FnMut(&AnnealStep),
    ) -> Result<()> {
        loop {
            let step = self.step(solver)?;
            observer(&step);
            self.record(step);
            if self.beta >= self.settings.beta_max {
                return Ok(());
            }
            self.next_beta(solver)?;
        }
    }

    /// The hard evaluation at `beta_max` and the hard polish (centroid models).
    fn polish<'m, S: Drivable<'m>>(&mut self, solver: &mut S) -> Result<Polished<S::Solution>> {
        let hard = solver.hard_evaluation()?;
        if self.update != ParameterUpdate::Centroid || !self.settings.hard_polish {
            return Ok(Polished {
                annealed: None,
                hard,
                relocated_critical_beta: None,
            });
        }
        let layered = self
            .layered
            .as_mut()
            .filter(|_| plain_fixed_point(&*solver));
        let polished = hard_polish(
            solver,
            &mut self.params,
            hard,
            (self.settings, self.exclusion.as_ref(), layered),
            self.scale,
            &mut self.notes,
        )?;
        if polished.annealed.is_none() {
            // re-solved at the polished parameters
            self.gradient = match solver.gradient() {
                Ok(g) => Some(g),
                Err(e) if critical_or_singular(&e) => None,
                Err(e) => return Err(e),
            };
        }
        Ok(polished)
    }

    /// Whether annealing may resume after a relocation: asked for, mass-constrained
    /// splitting of a centroid model, no exclusion constraints.
    fn resumable(&self) -> bool {
        self.settings.resume_after_relocation
            && self.update == ParameterUpdate::Centroid
            && self.settings.splitting == Splitting::MassConstrained
            && self.exclusion.is_none()
            && self.settings.perturbation > 0.0
    }

    /// Relocation moved a facility whose cluster annealing should have split at
    /// `critical` (docs/math.md §6, step 6): anneal again from the polished parameters at
    /// `CRITICAL_STEP · critical` to `beta_max`, polish once more (without resuming again),
    /// and keep whichever of the two ends has the lower hard cost. The log then holds the
    /// first run's steps below the resumed β and the kept run's steps from there.
    fn resume<'m, S: Drivable<'m>>(
        &mut self,
        solver: &mut S,
        critical: f64,
        first: Polished<S::Solution>,
        observer: &mut dyn FnMut(&AnnealStep),
    ) -> Result<Polished<S::Solution>> {
        let beta = (critical * CRITICAL_STEP).min(self.settings.beta_max);
        let kept = (
            self.params.clone(),
            self.gradient.clone(),
            self.splitter.clone(),
            self.log.clone(),
            self.phase_transitions.clone(),
            self.notes.len(),
        );
        self.log.retain(|step| step.beta < beta);
        self.phase_transitions.retain(|t| t.beta < beta);
        self.split_report = SplitReport::default();
        self.beta = beta;
        let again = match self.run_from_beta(solver, observer) {
            Ok(again) => Some(again),
            // the resumed run met a critical point (γ = 1 relay cycles): keep the first end
            Err(e) if critical_or_singular(&e) || no_routes(&e) => None,
            Err(e) => return Err(e),
        };
        if let Some(again) = again.filter(|a| a.hard.cost < first.hard.cost) {
            self.notes.push(format!(
                "annealing resumed at β = {beta:.3e} from the relocated facilities lowered the hard cost from {} to {}",
                first.hard.cost, again.hard.cost
            ));
            return Ok(again);
        }
        let notes;
        (
            self.params,
            self.gradient,
            self.splitter,
            self.log,
            self.phase_transitions,
            notes,
        ) = kept;
        self.notes.truncate(notes);
        self.beta = self.settings.beta_max;
        solver.set_beta(self.beta)?;
        solver.set_parameters(&self.params)?;
        if first.annealed.is_none() {
            solver.solve()?;
        }
        Ok(first)
    }

    /// Solves afresh at the present β, anneals to `beta_max` and polishes.
    fn run_from_beta<'m, S: Drivable<'m>>(
        &mut self,
        solver: &mut S,
        observer: &mut dyn FnMut(&AnnealStep),
    ) -> Result<Polished<S::Solution>> {
        self.solve_afresh(solver)?;
        self.anneal_to_max(solver, observer)?;
        self.polish(solver)
    }

    /// The result, from the polished outcome.
    fn finish<'m, S: Drivable<'m>>(
        self,
        solver: S,
        polished: Polished<S::Solution>,
    ) -> Result<AnnealResult> {
        let Polished { annealed, hard, .. } = polished;
        let solution = match annealed {
            Some(solution) => solution,
            None => solver.solution()?.clone(),
        };
        let (loads, prices) = S::constraint_state(&solution)
            .map_or((Vec::new(), Vec::new()), |(l, p)| (l.to_vec(), p.to_vec()));
        Ok(AnnealResult {
            parameters: self.params,
            solution: solution.as_ref().clone(),
            loads,
            prices,
            gradient: self.gradient,
            hard,
            log: self.log,
            phase_transitions: self.phase_transitions,
            beta_start: self.beta_start,
            update: self.update,
            notes: self.notes,
        })
    }
}

/// Whether `solver` holds a solution of the plain soft fixed point (no capacity
/// constraints), which the [`LayeredPass`] evaluates.
fn plain_fixed_point<'m, S: Drivable<'m>>(solver: &S) -> bool {
    solver
        .solution()
        .is_ok_and(|solution| S::constraint_state(solution).is_none())
}

/// A solve that failed because the parameters sit at or past the critical point of γ = 1
/// relay cycles (the free energy diverges, or the fixed point is too flat to resolve; with
/// constraints, the prices of such a point cannot be resolved either).
pub(super) fn near_critical(e: &Error) -> bool {
    matches!(
        e,
        Error::Divergence { .. } | Error::NotConverged { .. } | Error::DualNotConverged { .. }
    )
}

/// [`near_critical`], or a policy evaluation singular to rounding there (γ = 1, a policy
/// that barely reaches a terminal state).
pub(super) fn critical_or_singular(e: &Error) -> bool {
    matches!(e, Error::LinearSolve { .. }) || near_critical(e)
}

/// `‖x‖₂`.
pub(super) fn norm(x: impl Iterator<Item = f64>) -> f64 {
    x.map(|v| v * v).sum::<f64>().sqrt()
}

/// Largest range of any coordinate over all blocks (1 if everything coincides).
fn spread(params: &Parameters) -> f64 {
    let mut ranges: Vec<(f64, f64)> = Vec::new();
    for (_, _, range) in params.blocks() {
        for (d, &x) in params.as_slice()[range].iter().enumerate() {
            if ranges.len() <= d {
                ranges.push((x, x));
            }
            ranges[d] = (ranges[d].0.min(x), ranges[d].1.max(x));
        }
    }
    let s = ranges.iter().map(|(lo, hi)| hi - lo).fold(0.0, f64::max);
    if s > 0.0 {
        s
    } else {
        1.0
    }
}

/// Number of manipulable blocks, other than the `parked` ones, that are not within `tol`
/// (max norm) of an earlier one.
fn distinct_positions(params: &Parameters, tol: f64, parked: &dyn Fn(usize) -> bool) -> usize {
    let blocks: Vec<&[f64]> = params
        .blocks()
        .filter(|(_, role, range)| *role == Role::Manipulable && !parked(range.start))
        .map(|(_, _, range)| &params.as_slice()[range])
        .collect();
    let mut representatives: Vec<&[f64]> = Vec::new();
    for b in blocks {
        let close = representatives
            .iter()
            .any(|r| r.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol));
        if !close {
            representatives.push(b);
        }
    }
    representatives.len()
}
