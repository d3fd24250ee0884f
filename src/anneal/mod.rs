//! Deterministic annealing for static para-SDMs (docs/math.md §6).
//!
//! Minimise `𝒱(θ₂) = Σ_s ρ_s V*_β(s; θ)` over the manipulable parameters θ₂ while β grows
//! geometrically, `β ← τβ` from `beta_min` to `beta_max`. At every β:
//!
//! 1. solve the soft fixed point (warm-started from the previous β);
//! 2. move θ₂ to a stationary point of `𝒱` at that β, by one of
//!    * the **centroid** update, for costs that are sums of weighted squared distances
//!      ([`ParaSdm::squared_distance_terms`]): with the flows
//!      `ν(s,a,s') = w(s) μ(a|s) p(s'|s,a)` (`w` the occupancy, [`SoftSolver::occupancy`])
//!      held fixed, `𝒱` is the quadratic `Σ ν c(θ) + const`, minimised block by block by
//!      `θ_j ← Σ_i ν_i w_i θ_{other(i)} / Σ_i ν_i w_i` (Gauss–Seidel), then the policy is
//!      re-solved; each round cannot increase `𝒱` since `𝒱(θ') = min_μ F(μ, θ') ≤ F(μ, θ')
//!      ≤ F(μ, θ) = 𝒱(θ)`;
//!    * the **gradient** route, for any model: steepest descent on the adjoint gradient
//!      with an Armijo backtracking line search (so `𝒱` decreases at every accepted step);
//! 3. record β, 𝒱, the hard cost, `‖∂𝒱/∂θ₂‖`, the parameter move and the number of distinct
//!    manipulable positions (a change marks a phase transition);
//! 4. let coincident facilities split before the next β (not before the last β, so that the
//!    result is a converged stationary point at `beta_max`): with [`Splitting::MassConstrained`]
//!    (centroid models) coincident copies are parked out of play and a facility takes one
//!    back, split along its principal direction, when it passes its critical β
//!    `1/(2λ_max)`; the β step is shortened to land just past the next critical β (module
//!    `split`); only the facilities that stand alone get the small seeded kick. With
//!    [`Splitting::Random`] every manipulable component gets the kick;
//! 5. finally, after `beta_max` (centroid models, [`AnnealSettings::hard_polish`]): Lloyd rounds on the
//!    hard cost to a stationary point at rounding level, then facility relocation
//!    (`split::relocate`), each move kept only where the hard cost falls.
//!
//! With γ = 1 a too small β makes the free energy diverge; the driver then raises β by τ
//! until the fixed point is finite, and says so in [`AnnealResult::notes`].

use crate::anneal::annealable::Annealable;
use crate::capacity::{
    ConstrainedSettings, ConstrainedSolution, ConstrainedSolver, Constraint, PolicySettings,
};
use crate::error::{Error, Result};
use crate::hard::HardEvaluation;
use crate::model::compiled::CompiledModel;
use crate::model::params::{Owner, Parameters, Role};
use crate::model::ParaSdm;
use crate::soft::{SoftSettings, SoftSolution, SoftSolver};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

pub(crate) mod annealable;
mod split;

/// How the manipulable parameters move at each β.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ParameterUpdate {
    /// Centroid if the model declares squared-distance costs, else gradient.
    #[default]
    Auto,
    /// Steepest descent with backtracking on the adjoint gradient.
    Gradient,
    /// Exact weighted-centroid minimisation (needs [`ParaSdm::squared_distance_terms`]).
    Centroid,
}

/// How coincident manipulable blocks split between β steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Splitting {
    /// Park all but one of each group of coincident blocks out of play; a facility past its
    /// critical β `1/(2λ_max)` of its flow-weighted covariance takes a parked copy and
    /// splits along the principal direction, earliest critical β first, with the β step
    /// shortened to land just past it; kick only the facilities that stand alone (module
    /// `split`, after Rose's mass-constrained annealing). Centroid models only (others fall
    /// back to `Random`).
    #[default]
    MassConstrained,
    /// Kick every manipulable component by a seeded uniform amount.
    Random,
}

/// Settings of [`anneal`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnnealSettings {
    /// First β (raised automatically if the free energy diverges there).
    pub beta_min: f64,
    /// Last β.
    pub beta_max: f64,
    /// Growth factor τ > 1 of β per step.
    pub growth: f64,
    /// Size of the seeded perturbation after each β step, relative to the spread of the
    /// parameters (0 disables it).
    pub perturbation: f64,
    /// Seed of the perturbation.
    pub seed: u64,
    /// How coincident blocks split (the size of a split is `perturbation`).
    pub splitting: Splitting,
    /// Parameter update rule.
    pub update: ParameterUpdate,
    /// Cap on parameter rounds (centroid) or line-search steps (gradient) per β.
    pub max_parameter_iterations: usize,
    /// Stop the rounds at a β when the parameters move less than this, relative to their spread.
    pub parameter_tolerance: f64,
    /// Two manipulable blocks closer than this (relative to the spread) count as one position.
    pub distinct_tolerance: f64,
    /// After `beta_max`, polish the parameters on the hard objective (alternate optimal
    /// routes and the exact minimiser for fixed routes, to rounding level), then relocate
    /// facilities where that lowers the hard cost (centroid models only; every move kept
    /// only where the hard cost falls).
    pub hard_polish: bool,
    /// Bellman solver settings (its β is overwritten).
    pub soft: SoftSettings,
}

impl Default for AnnealSettings {
    fn default() -> Self {
        Self {
            beta_min: 1e-4,
            beta_max: 1e4,
            growth: 1.5,
            perturbation: 1e-3,
            seed: 0,
            splitting: Splitting::MassConstrained,
            update: ParameterUpdate::Auto,
            max_parameter_iterations: 100,
            parameter_tolerance: 1e-7,
            distinct_tolerance: 1e-3,
            hard_polish: true,
            // near a critical β (γ = 1) value iteration crawls: give up early, back off instead
            soft: SoftSettings {
                max_iterations: 20_000,
                ..SoftSettings::default()
            },
        }
    }
}

impl AnnealSettings {
    fn check(&self) -> Result<()> {
        let bad = |name: &'static str, reason: &str| {
            Err(Error::InvalidSetting {
                name,
                reason: reason.to_string(),
            })
        };
        if !(self.beta_min > 0.0 && self.beta_min.is_finite()) {
            return bad("beta_min", "must be positive and finite");
        }
        if !(self.beta_max >= self.beta_min && self.beta_max.is_finite()) {
            return bad("beta_max", "must be finite and at least beta_min");
        }
        if !(self.growth > 1.0 && self.growth.is_finite()) {
            return bad("growth", "τ must be greater than 1");
        }
        if !(self.perturbation >= 0.0 && self.perturbation.is_finite()) {
            return bad("perturbation", "must be non-negative");
        }
        if self.max_parameter_iterations == 0 {
            return bad("max_parameter_iterations", "must be at least 1");
        }
        if !(self.parameter_tolerance > 0.0 && self.distinct_tolerance > 0.0) {
            return bad("parameter_tolerance", "tolerances must be positive");
        }
        Ok(())
    }
}

/// One line of the per-β log (serialised as a row of `parasdm solve`'s `anneal_log`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnnealStep {
    /// β of this step.
    pub beta: f64,
    /// `𝒱` at this β before the parameter update.
    pub free_energy_start: f64,
    /// `𝒱` after the parameter update.
    pub free_energy: f64,
    /// Hard cost of the arg-min policy (`None` where it cycles forever, γ = 1).
    pub hard_cost: Option<f64>,
    /// `‖∂𝒱/∂θ₂‖₂` after the update (`None` where the occupancy cannot be resolved because
    /// the parameters sit at a critical point of γ = 1 relay cycles).
    pub gradient_norm: Option<f64>,
    /// `‖Δθ₂‖₂` over this β's rounds.
    pub parameter_move: f64,
    /// Parameter rounds or line-search steps taken.
    pub parameter_iterations: usize,
    /// Distinct manipulable positions (not counting parked copies).
    pub distinct_positions: usize,
    /// Coincident copies taken out of play before this β ([`Splitting::MassConstrained`]).
    pub copies_parked: usize,
    /// Facilities split with a parked copy before this β ([`Splitting::MassConstrained`]).
    pub facilities_split: usize,
}

/// A change in the number of distinct manipulable positions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PhaseTransition {
    /// β at which the new count was first seen.
    pub beta: f64,
    /// Count before.
    pub from: usize,
    /// Count after.
    pub to: usize,
}

/// Result of [`anneal`] (`S` = [`SoftSolution`]) or [`anneal_constrained`]
/// (`S` = [`ConstrainedSolution`]).
#[derive(Debug, Clone)]
pub struct AnnealResult<S = SoftSolution> {
    /// Final parameters.
    pub parameters: Parameters,
    /// The fixed point at `beta_max` and the final parameters.
    pub solution: S,
    /// The deterministic policy (routes) and its hard cost at the final parameters: the
    /// solution's arg-min routes, or with the hard polish the best routes found there
    /// (without constraints: the optimal ones).
    pub hard: HardEvaluation,
    /// Per-β log.
    pub log: Vec<AnnealStep>,
    /// Where the number of distinct positions changed.
    pub phase_transitions: Vec<PhaseTransition>,
    /// The β annealing actually started from.
    pub beta_start: f64,
    /// The update rule used.
    pub update: ParameterUpdate,
    /// Things the driver decided on its own (e.g. a raised starting β).
    pub notes: Vec<String>,
}

/// Runs deterministic annealing on `model` (see the module docs).
///
/// ```
/// use parasdm::anneal::{anneal, AnnealSettings};
/// use parasdm::models::clustering::Clustering;
/// // two well separated pairs of points, two facilities
/// let model = Clustering::new(&[[0.0, 0.0], [0.0, 1.0], [10.0, 0.0], [10.0, 1.0]], 2)?;
/// let result = anneal(&model, &AnnealSettings::default())?;
/// let mut centres: Vec<f64> = (0..2).map(|a| result.parameters.eta(a)[0]).collect();
/// centres.sort_by(f64::total_cmp);
/// assert!((centres[0] - 0.0).abs() < 1e-3 && (centres[1] - 10.0).abs() < 1e-3);
/// assert!((result.hard.cost - 4.0 * 0.25).abs() < 1e-6);
/// # Ok::<(), parasdm::Error>(())
/// ```
pub fn anneal(model: &dyn ParaSdm, settings: &AnnealSettings) -> Result<AnnealResult> {
    anneal_with_observer(model, settings, &mut |_| {})
}

/// [`anneal`], calling `observer` after every β step (for progress bars and logs).
pub fn anneal_with_observer(
    model: &dyn ParaSdm,
    settings: &AnnealSettings,
    observer: &mut dyn FnMut(&AnnealStep),
) -> Result<AnnealResult> {
    anneal_from(model, None, settings, observer)
}

/// [`anneal_with_observer`] starting from `start` (same layout as the model's parameters)
/// instead of the model's own parameters, e.g. a frame of a simulation.
pub fn anneal_from(
    model: &dyn ParaSdm,
    start: Option<&Parameters>,
    settings: &AnnealSettings,
    observer: &mut dyn FnMut(&AnnealStep),
) -> Result<AnnealResult> {
    settings.check()?;
    let soft = SoftSettings {
        beta: settings.beta_min,
        ..settings.soft
    };
    anneal_solver(SoftSolver::new(model, soft)?, start, settings, observer)
}

/// Deterministic annealing on the **capacity-constrained** fixed point of
/// [`ConstrainedSolver`] (docs/math.md §7): at every β the constrained soft fixed point replaces
/// the soft one, the gradient route uses its exact implicit gradient, and the centroid
/// update uses the flows of the constrained policy (with the constraint set fixed, a round
/// still cannot increase the constrained `𝒱`: `𝒱(θ') = min_{μ∈C} F(μ, θ') ≤ F(μ, θ') ≤
/// F(μ, θ)`). The hard cost is that of the most probable action of the constrained policy
/// in every state. `start` as in [`anneal_from`]; `policy` chooses the route (fast or
/// Clarabel) of the constrained policies. Infeasible constraints fail before annealing,
/// naming them. With constraints that never bind the run equals [`anneal_from`].
///
/// ```
/// use parasdm::anneal::{anneal_constrained, AnnealSettings};
/// use parasdm::capacity::{Constraint, LinearTerm, PolicySettings};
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
/// let settings = AnnealSettings::default();
/// let result =
///     anneal_constrained(&model, None, &caps, PolicySettings::default(), &settings, &mut |_| {})?;
/// assert!(result.solution.loads.iter().all(|&l| l <= 3.0 + 1e-6));
/// // best split: {(0,0), (10,0)} and {(0,1), (0,2), (0,3.5)}: 100/2 + 19/6
/// assert!((result.hard.cost - (50.0 + 19.0 / 6.0)).abs() < 1e-6, "{}", result.hard.cost);
/// # Ok::<(), parasdm::Error>(())
/// ```
pub fn anneal_constrained(
    model: &dyn ParaSdm,
    start: Option<&Parameters>,
    constraints: &[Constraint],
    policy: PolicySettings,
    settings: &AnnealSettings,
    observer: &mut dyn FnMut(&AnnealStep),
) -> Result<AnnealResult<ConstrainedSolution>> {
    settings.check()?;
    let constrained = ConstrainedSettings {
        soft: SoftSettings {
            beta: settings.beta_min,
            ..settings.soft
        },
        policy,
    };
    let solver = ConstrainedSolver::new(model, constrained, constraints)?;
    anneal_solver(solver, start, settings, observer)
}

/// The annealing loop on any [`Annealable`] fixed point.
fn anneal_solver<'m, S: Annealable<'m>>(
    mut solver: S,
    start: Option<&Parameters>,
    settings: &AnnealSettings,
    observer: &mut dyn FnMut(&AnnealStep),
) -> Result<AnnealResult<S::Solution>> {
    if let Some(start) = start {
        solver.set_parameters(start)?;
    }
    let mut params = solver.compiled().parameters().clone();
    let manipulable = params.components_with(Role::Manipulable);
    let scale = spread(&params);
    let update = match settings.update {
        ParameterUpdate::Auto if declares_squared_distances(solver.compiled()) => ParameterUpdate::Centroid,
        ParameterUpdate::Auto => ParameterUpdate::Gradient,
        ParameterUpdate::Centroid if !declares_squared_distances(solver.compiled()) => {
            return Err(Error::InvalidSetting {
                name: "update",
                reason: "the centroid update needs a model that implements squared_distance_terms for every transition".into(),
            })
        }
        other => other,
    };
    let mut notes = Vec::new();
    let mut beta = settings.beta_min;
    let mut solution = loop {
        solver.set_beta(beta)?;
        match solver.solve() {
            Ok(sol) => break sol,
            Err(Error::Divergence { .. }) if beta * settings.growth <= settings.beta_max => {
                solver.clear_warm_start();
                beta *= settings.growth;
            }
            Err(e) => return Err(e),
        }
    };
    if beta > settings.beta_min {
        notes.push(format!(
            "the free energy diverges at β_min = {:.3e} (γ = 1 with cycles); annealing started at the smallest usable β = {beta:.3e}",
            settings.beta_min
        ));
    }
    let beta_start = beta;
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    let mut log: Vec<AnnealStep> = Vec::new();
    let mut phase_transitions = Vec::new();
    let mut split_report = split::SplitReport::default();
    let mut splitter = split::Splitter::default();
    loop {
        let before = params.clone();
        let free_energy_start = S::free_energy(&solution);
        let (sol, iterations) = match update {
            ParameterUpdate::Centroid => centroid_rounds(
                &mut solver,
                &mut params,
                &manipulable,
                solution,
                settings,
                scale,
            )?,
            _ => gradient_descent(
                &mut solver,
                &mut params,
                &manipulable,
                solution,
                settings,
                scale,
            )?,
        };
        solution = sol;
        let gradient_norm = match solver.gradient(&solution) {
            Ok(g) => Some(norm(manipulable.iter().map(|&i| g[i]))),
            Err(e) if near_critical(&e) => None,
            Err(e) => return Err(e),
        };
        let step = AnnealStep {
            beta,
            free_energy_start,
            free_energy: S::free_energy(&solution),
            hard_cost: match solver.hard_evaluation(&solution) {
                Ok(h) => Some(h.cost),
                Err(Error::HardPolicyCycles { .. }) => None,
                Err(e) => return Err(e),
            },
            gradient_norm,
            parameter_move: norm(
                manipulable
                    .iter()
                    .map(|&i| params.as_slice()[i] - before.as_slice()[i]),
            ),
            parameter_iterations: iterations,
            distinct_positions: distinct_positions(
                &params,
                settings.distinct_tolerance * scale,
                &|o| splitter.is_parked(o),
            ),
            copies_parked: split_report.parked,
            facilities_split: split_report.split,
        };
        if let Some(prev) = log.last() {
            if prev.distinct_positions != step.distinct_positions {
                phase_transitions.push(PhaseTransition {
                    beta,
                    from: prev.distinct_positions,
                    to: step.distinct_positions,
                });
            }
        }
        observer(&step);
        log.push(step);
        if beta >= settings.beta_max {
            break;
        }
        // mass-constrained splitting: park coincident copies, and shorten the β step to
        // land just past the next critical β of a facility in use
        let mut next = (beta * settings.growth).min(settings.beta_max);
        split_report = split::SplitReport::default();
        let groups = match (update, settings.splitting) {
            (ParameterUpdate::Centroid, Splitting::MassConstrained)
                if settings.perturbation > 0.0 && !manipulable.is_empty() =>
            {
                match solver.occupancy(&solution, S::policy(&solution)) {
                    Ok(w) => {
                        let (neighbours, _) =
                            flow_neighbours(solver.compiled(), &w, S::policy(&solution), &params)?;
                        // e^{-745} is below the smallest positive double
                        let far = scale + (scale * scale + 745.0 / beta).sqrt();
                        let groups = splitter.park(
                            &mut params,
                            &neighbours,
                            settings.distinct_tolerance * scale,
                            far,
                            &mut split_report,
                        );
                        if let Some(critical) = splitter.next_critical_beta(&groups, beta) {
                            next = next.min((critical * CRITICAL_STEP).max(beta * CRITICAL_STEP));
                        }
                        if split_report.parked > 0 {
                            solver.set_parameters(&params)?;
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
        beta = next;
        solver.set_beta(beta)?;
        let unperturbed = (params.clone(), splitter.clone());
        let size = settings.perturbation * scale;
        if let (Some(groups), true) = (&groups, beta >= settings.beta_max && splitter.has_parked())
        {
            // before the last β: no copy may stay parked
            splitter.split(&mut params, groups, beta, size, true, &mut split_report);
            solver.set_parameters(&params)?;
        }
        // no kick before the last β: the result is then a converged stationary point
        if settings.perturbation > 0.0 && beta < settings.beta_max {
            let kicked: std::collections::BTreeSet<usize> = match &groups {
                Some(groups) => {
                    splitter.split(&mut params, groups, beta, size, false, &mut split_report);
                    params
                        .blocks()
                        .filter(|(_, _, range)| split_report.singles.contains(&range.start))
                        .flat_map(|(_, _, range)| range)
                        .collect()
                }
                None => manipulable.iter().copied().collect(),
            };
            // one draw per component whether kicked or not: the seed's stream stays the same
            for &i in &manipulable {
                let kick = size * (2.0 * rng.random::<f64>() - 1.0);
                if kicked.contains(&i) {
                    params.as_mut_slice()[i] += kick;
                }
            }
            solver.set_parameters(&params)?;
        }
        solution = match solver.solve() {
            Ok(sol) => sol,
            // the kick pushed relays past the critical point: anneal on without it
            Err(e) if critical_or_singular(&e) && settings.perturbation > 0.0 => {
                (params, splitter) = unperturbed;
                solver.set_parameters(&params)?;
                solver.clear_warm_start();
                solver.solve()?
            }
            Err(e) => return Err(e),
        };
    }
    let mut hard = solver.hard_evaluation(&solution)?;
    if update == ParameterUpdate::Centroid && settings.hard_polish {
        (solution, hard) = hard_polish(
            &mut solver,
            &mut params,
            solution,
            hard,
            settings,
            scale,
            &mut notes,
        )?;
    }
    Ok(AnnealResult {
        parameters: params,
        solution,
        hard,
        log,
        phase_transitions,
        beta_start,
        update,
        notes,
    })
}

/// With [`Splitting::MassConstrained`], a β step is shortened to land this factor past the
/// next critical β of a group (and is never shorter than this factor).
const CRITICAL_STEP: f64 = 1.1;

/// A solve that failed because the parameters sit at or past the critical point of γ = 1
/// relay cycles (the free energy diverges, or the fixed point is too flat to resolve; with
/// constraints, the prices of such a point cannot be resolved either).
fn near_critical(e: &Error) -> bool {
    matches!(
        e,
        Error::Divergence { .. } | Error::NotConverged { .. } | Error::DualNotConverged { .. }
    )
}

fn norm(x: impl Iterator<Item = f64>) -> f64 {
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

fn declares_squared_distances(model: &CompiledModel) -> bool {
    let mut terms = Vec::new();
    (0..model.num_rows()).all(|r| {
        model.entries(r).all(|k| {
            terms.clear();
            model.model().squared_distance_terms(
                model.row_state(r),
                model.row_action(r),
                model.successor(k),
                &mut terms,
            )
        })
    })
}

fn block_offset(params: &Parameters, owner: Owner) -> Result<(usize, usize)> {
    match owner {
        Owner::State(s) if s < params.num_states() => {
            Ok((params.zeta_offset(s), params.state_dim()))
        }
        Owner::Action(a) if a < params.num_actions() => {
            Ok((params.eta_offset(a), params.action_dim()))
        }
        other => Err(Error::ParameterMismatch {
            reason: format!("squared-distance term names {other:?}, which is out of range"),
        }),
    }
}

fn is_manipulable(params: &Parameters, owner: Owner) -> bool {
    match owner {
        Owner::State(s) => params.state_role(s) == Role::Manipulable,
        Owner::Action(a) => params.action_role(a) == Role::Manipulable,
    }
}

/// Centroid rounds at one β: flows → exact block minimisation → re-solve, until θ₂ settles.
fn centroid_rounds<'m, S: Annealable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    manipulable: &[usize],
    mut solution: S::Solution,
    settings: &AnnealSettings,
    scale: f64,
) -> Result<(S::Solution, usize)> {
    for round in 1..=settings.max_parameter_iterations {
        let w = match solver.occupancy(&solution, S::policy(&solution)) {
            Ok(w) => w,
            Err(e) if critical_or_singular(&e) => return Ok((solution, round)),
            Err(e) => return Err(e),
        };
        let before: Vec<f64> = manipulable.iter().map(|&i| params.as_slice()[i]).collect();
        minimise_quadratic(
            solver.compiled(),
            &w,
            S::policy(&solution),
            params,
            1e-3 * settings.parameter_tolerance * scale,
            200,
        )?;
        // With γ = 1, relays pulled together can close a cycle whose path entropy beats its
        // cost (𝒱 = -∞, see [`near_critical`]). Every point between the old and new θ₂ still satisfies
        // F(μ, θ) ≤ F(μ, θ_old) (Q is convex), so halving the step keeps 𝒱 non-increasing.
        let target: Vec<f64> = manipulable.iter().map(|&i| params.as_slice()[i]).collect();
        let mut fraction = 1.0;
        let next = loop {
            for ((&i, b), t) in manipulable.iter().zip(&before).zip(&target) {
                params.as_mut_slice()[i] = b + fraction * (t - b);
            }
            solver.set_parameters(params)?;
            match solver.solve() {
                Ok(sol) => break Some(sol),
                Err(e) if critical_or_singular(&e) && fraction > 1e-6 => fraction *= 0.5,
                Err(e) if critical_or_singular(&e) => break None,
                Err(e) => return Err(e),
            }
        };
        let Some(next) = next else {
            // no finite move: stay put at this β
            for (&i, b) in manipulable.iter().zip(&before) {
                params.as_mut_slice()[i] = *b;
            }
            solver.set_parameters(params)?;
            return Ok((solver.solve()?, round));
        };
        solution = next;
        let moved = norm(
            manipulable
                .iter()
                .zip(&before)
                .map(|(&i, b)| params.as_slice()[i] - b),
        );
        if moved <= settings.parameter_tolerance * scale {
            return Ok((solution, round));
        }
    }
    Ok((solution, settings.max_parameter_iterations))
}

/// Moves the manipulable blocks to the exact minimiser of the quadratic
/// `Σ ν(s,a,s') Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` with the flows `ν = w(s) μ(a|s) p(s'|s,a)` held
/// fixed (Gauss–Seidel over blocks, each update `θ_j ← Σ c θ_other / Σ c` exact), to `tolerance`.
fn minimise_quadratic(
    model: &crate::model::compiled::CompiledModel,
    w: &[f64],
    policy: &[f64],
    params: &mut Parameters,
    tolerance: f64,
    max_sweeps: usize,
) -> Result<()> {
    let (neighbours, dim) = flow_neighbours(model, w, policy, params)?;
    // the neighbours that do not move in the sweeps (fixed blocks, or manipulable ones
    // without terms) enter each update as one constant: Σ c θ_o and Σ c
    let x = params.as_slice();
    // (block, Σ c, Σ_fixed c θ_o, the moving neighbours)
    type Update = (usize, f64, Vec<f64>, Vec<(usize, f64)>);
    let reduced: Vec<Update> = neighbours
        .iter()
        .filter_map(|(&j, list)| {
            let total: f64 = list.iter().map(|(_, c)| c).sum();
            if total <= 0.0 {
                return None;
            }
            let mut fixed = vec![0.0; dim];
            let mut moving = Vec::new();
            for &(o, c) in list {
                if neighbours.contains_key(&o) {
                    moving.push((o, c));
                } else {
                    for (d, f) in fixed.iter_mut().enumerate() {
                        *f += c * x[o + d];
                    }
                }
            }
            Some((j, total, fixed, moving))
        })
        .collect();
    // Gauss–Seidel on the quadratic: each block update is its exact minimiser
    for _ in 0..max_sweeps {
        let mut change = 0.0f64;
        for (j, total, fixed, moving) in &reduced {
            for (d, f) in fixed.iter().enumerate() {
                let x = (f + moving
                    .iter()
                    .map(|&(o, c)| c * params.as_slice()[o + d])
                    .sum::<f64>())
                    / total;
                change = change.max((x - params.as_slice()[j + d]).abs());
                params.as_mut_slice()[j + d] = x;
            }
        }
        if change <= tolerance {
            break;
        }
    }
    Ok(())
}

/// The coefficients of the quadratic `Σ ν(s,a,s') Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` of
/// [`minimise_quadratic`]: for each manipulable block (by offset) its neighbours
/// `(offset of the other block, ν w_i)`, and the blocks' dimension.
fn flow_neighbours(
    model: &crate::model::compiled::CompiledModel,
    w: &[f64],
    policy: &[f64],
    params: &Parameters,
) -> Result<(split::Neighbours, usize)> {
    let mut terms = Vec::new();
    let mut neighbours = split::Neighbours::new();
    let mut dim = 0;
    for r in 0..model.num_rows() {
        let flow_row = w[model.row_state(r)] * policy[r];
        if flow_row == 0.0 {
            continue;
        }
        for k in model.entries(r) {
            terms.clear();
            model.model().squared_distance_terms(
                model.row_state(r),
                model.row_action(r),
                model.successor(k),
                &mut terms,
            );
            for &(a, b, weight) in terms.iter() {
                let coef = flow_row * model.probability(k) * weight;
                if a == b || coef == 0.0 {
                    continue;
                }
                let ((oa, da), (ob, db)) = (block_offset(params, a)?, block_offset(params, b)?);
                if da != db {
                    return Err(Error::ParameterMismatch {
                        reason: format!(
                            "squared distance between {a:?} (dim {da}) and {b:?} (dim {db})"
                        ),
                    });
                }
                dim = da;
                if is_manipulable(params, a) {
                    neighbours.entry(oa).or_default().push((ob, coef));
                }
                if is_manipulable(params, b) {
                    neighbours.entry(ob).or_default().push((oa, coef));
                }
            }
        }
    }
    Ok((neighbours, dim))
}

/// Lloyd-style rounds on the **hard** objective after the last β, to a stationary point at
/// rounding level. With the routes `π` held fixed their cost `Σ_s ρ_s V_π(s)` is the
/// quadratic of [`minimise_quadratic`] with the flows of `π`: move to its exact minimiser
/// (Gauss–Seidel until no coordinate changes by more than a few ulps of the spread), then
/// re-route optimally for the new parameters (classical policy iteration,
/// [`crate::hard::solve_hard`]). Neither step can raise the hard cost; the rounds stop (and
/// the last move is undone) when it no longer falls. The routes returned are the optimal
/// deterministic policy at the final parameters, never worse than the arg-min of the soft
/// solution. (With constraints the routes are the constrained policy's most probable actions,
/// [`Annealable::best_routes`].) Then facilities are relocated where that lowers the hard
/// cost ([`split::relocate`], without constraints only: removing a facility can make a
/// capacity set infeasible); the fixed point is re-solved at the final parameters.
fn hard_polish<'m, S: Annealable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    solution: S::Solution,
    hard: HardEvaluation,
    settings: &AnnealSettings,
    scale: f64,
    notes: &mut Vec<String>,
) -> Result<(S::Solution, HardEvaluation)> {
    let start = (params.clone(), solution.clone(), hard.clone());
    if params.count_with(Role::Manipulable) == 0 {
        return Ok((solution, hard));
    }
    let best = match solver.best_routes() {
        Ok(h) if h.cost <= hard.cost => h,
        Ok(_) => hard,
        Err(e) if no_routes(&e) => hard,
        Err(e) => return Err(e),
    };
    let rounds = settings.max_parameter_iterations.max(POLISH_MIN_ROUNDS);
    let best = lloyd(solver, params, best, &solution, rounds, scale)?;
    let polished = best.cost;
    let best = if S::RELOCATABLE {
        split::relocate(solver, params, best, &solution, settings, scale)?
    } else {
        best
    };
    let solution = match solver.solve() {
        Ok(sol) => sol,
        Err(e) if near_critical(&e) => {
            // the soft problem diverges at the polished parameters: keep the annealed ones
            let (p, sol, h) = start;
            *params = p;
            solver.set_parameters(params)?;
            return Ok((sol, h));
        }
        Err(e) => return Err(e),
    };
    if polished < start.2.cost {
        notes.push(format!(
            "hard polish after β_max lowered the hard cost from {} to {polished}",
            start.2.cost
        ));
    }
    if best.cost < polished {
        notes.push(format!(
            "relocating facilities after the polish lowered the hard cost from {polished} to {}",
            best.cost
        ));
    }
    Ok((solution, best))
}

/// The rows of the deterministic policy `best` (1 on the chosen action's rows) and its
/// occupancy.
fn route_flows<'m, S: Annealable<'m>>(
    solver: &mut S,
    best: &HardEvaluation,
    solution: &S::Solution,
) -> Result<(Vec<f64>, Vec<f64>)> {
    let model = solver.compiled();
    let routes: Vec<f64> = (0..model.num_rows())
        .map(|r| {
            f64::from(u8::from(
                best.policy[model.row_state(r)] == Some(model.row_action(r)),
            ))
        })
        .collect();
    let w = solver.occupancy(solution, &routes)?;
    Ok((routes, w))
}

/// At most `rounds` Lloyd rounds of [`hard_polish`] from the routes `best` (optimal at
/// `params`): returns the optimal routes at the final parameters.
fn lloyd<'m, S: Annealable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    mut best: HardEvaluation,
    solution: &S::Solution,
    rounds: usize,
    scale: f64,
) -> Result<HardEvaluation> {
    let tolerance = POLISH_ULPS * f64::EPSILON * scale;
    for _ in 0..rounds {
        let (routes, w) = match route_flows(solver, &best, solution) {
            Ok(flows) => flows,
            Err(e) if no_routes(&e) => break,
            Err(e) => return Err(e),
        };
        let before = params.clone();
        minimise_quadratic(
            solver.compiled(),
            &w,
            &routes,
            params,
            tolerance,
            POLISH_MAX_SWEEPS,
        )?;
        solver.set_parameters(params)?;
        match solver.best_routes() {
            Ok(h) if h.cost < best.cost => best = h,
            Ok(_) => {
                *params = before;
                solver.set_parameters(params)?;
                break;
            }
            Err(e) if no_routes(&e) => {
                *params = before;
                solver.set_parameters(params)?;
                break;
            }
            Err(e) => return Err(e),
        }
    }
    Ok(best)
}

/// A classical route solve or its flows failed because the parameters admit no proper
/// deterministic routes there (γ = 1: a cycle, possibly of zero cost between coincident
/// nodes, makes the evaluation singular): the polish stops and keeps what it has.
fn no_routes(e: &Error) -> bool {
    matches!(e, Error::HardPolicyCycles { .. }) || critical_or_singular(e)
}

/// [`near_critical`], or a policy evaluation singular to rounding there (γ = 1, a policy
/// that barely reaches a terminal state).
fn critical_or_singular(e: &Error) -> bool {
    matches!(e, Error::LinearSolve { .. }) || near_critical(e)
}

/// Rounds of [`hard_polish`] allowed at least (raised to `max_parameter_iterations`).
const POLISH_MIN_ROUNDS: usize = 1000;
/// Gauss–Seidel sweeps allowed per polish round.
const POLISH_MAX_SWEEPS: usize = 100_000;
/// A polish round's Gauss–Seidel stops when no coordinate moves by more than this many ulps
/// of the spread.
const POLISH_ULPS: f64 = 8.0;

/// Steepest descent with Armijo backtracking at one β.
fn gradient_descent<'m, S: Annealable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    manipulable: &[usize],
    mut solution: S::Solution,
    settings: &AnnealSettings,
    scale: f64,
) -> Result<(S::Solution, usize)> {
    let mut step = scale;
    for it in 1..=settings.max_parameter_iterations {
        let gradient = match solver.gradient(&solution) {
            Ok(g) => g,
            Err(e) if near_critical(&e) => return Ok((solution, it)),
            Err(e) => return Err(e),
        };
        let g: Vec<f64> = manipulable.iter().map(|&i| gradient[i]).collect();
        let g2: f64 = g.iter().map(|x| x * x).sum();
        if g2 == 0.0 {
            return Ok((solution, it));
        }
        // start from a step that moves θ₂ by at most the spread, then halve until Armijo holds
        step = (2.0 * step).min(scale / g2.sqrt());
        let current = params.clone();
        let mut accepted = None;
        for _ in 0..60 {
            let mut trial = current.clone();
            for (&i, gi) in manipulable.iter().zip(&g) {
                trial.as_mut_slice()[i] -= step * gi;
            }
            solver.set_parameters(&trial)?;
            match solver.solve() {
                Ok(sol) if S::free_energy(&sol) <= S::free_energy(&solution) - 1e-4 * step * g2 => {
                    accepted = Some((trial, sol));
                    break;
                }
                Ok(_) => step *= 0.5,
                Err(e) if near_critical(&e) => step *= 0.5,
                Err(e) => return Err(e),
            }
        }
        match accepted {
            Some((trial, sol)) => {
                *params = trial;
                solution = sol;
                if step * g2.sqrt() <= settings.parameter_tolerance * scale {
                    return Ok((solution, it));
                }
            }
            None => {
                // no decrease representable: θ₂ is stationary to rounding
                solver.set_parameters(&current)?;
                *params = current;
                return Ok((solver.solve()?, it));
            }
        }
    }
    Ok((solution, settings.max_parameter_iterations))
}
