//! The hard polish after the last β (the module docs' step 5): Lloyd rounds on the hard
//! cost to a stationary point at rounding level, then facility relocation.

use super::annealer::{critical_or_singular, near_critical};
use super::centroid::{minimise_quadratic, BlockQuadratic};
use super::{split, AnnealSettings};
use crate::engine::layered::{LayeredPass, Objective};
use crate::error::{Error, Result};
use crate::hard::HardEvaluation;
use crate::model::compiled::CompiledModel;
use crate::model::exclusion::PlacedExclusion;
use crate::model::params::{Parameters, Role};
use crate::solver::Drivable;

/// Rounds of [`hard_polish`] allowed at least (raised to `max_parameter_iterations`).
pub(super) const POLISH_MIN_ROUNDS: usize = 1000;
/// Gauss–Seidel sweeps allowed per polish round.
const POLISH_MAX_SWEEPS: usize = 100_000;
/// A polish round's Gauss–Seidel stops when no coordinate moves by more than this many ulps
/// of the spread.
const POLISH_ULPS: f64 = 8.0;

/// Lloyd-style rounds on the **hard** objective after the last β, to a stationary point at
/// rounding level. With the routes `π` held fixed their cost `Σ_s ρ_s V_π(s)` is the
/// quadratic of [`minimise_quadratic`] with the flows of `π`: move to its exact minimiser
/// (Gauss–Seidel until no coordinate changes by more than a few ulps of the spread), then
/// re-route optimally for the new parameters (classical policy iteration,
/// [`crate::solve_hard`]). Neither step can raise the hard cost; the rounds stop (and the
/// last move is undone) when it no longer falls. The routes returned are the optimal
/// deterministic policy at the final parameters, never worse than the arg-min of the soft
/// solution. (With constraints the routes are the constrained policy's most probable actions,
/// [`Drivable::best_routes`].) Then facilities are relocated where that lowers the hard
/// cost ([`split::relocate`], without constraints only: removing a facility can make a
/// capacity set infeasible, nor with exclusion constraints); the fixed point is re-solved at
/// the final parameters. With exclusion constraints every Lloyd move is projected onto
/// their feasible set (and kept, like any other, only where the hard cost falls).
///
/// `solver` holds the annealed solution at `params`, whose hard evaluation is `hard`.
/// Returns the [`Polished`] outcome.
pub(super) fn hard_polish<'m, S: Drivable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    hard: HardEvaluation,
    (settings, exclusion, mut layered): (
        &AnnealSettings,
        Option<&PlacedExclusion>,
        Option<&mut LayeredPass>,
    ),
    scale: f64,
    notes: &mut Vec<String>,
) -> Result<Polished<S::Solution>> {
    let unmoved = |annealed, hard| Polished {
        annealed,
        hard,
        relocated_critical_beta: None,
    };
    if params.count_with(Role::Manipulable) == 0 {
        return Ok(unmoved(None, hard));
    }
    let annealed = solver.solution()?.clone();
    let start = (params.clone(), hard.clone());
    let values = &annealed.as_ref().values;
    let best = match solver.best_routes() {
        Ok(h) if h.cost <= hard.cost => h,
        Ok(_) => hard,
        Err(e) if no_routes(&e) => hard,
        Err(e) => return Err(e),
    };
    let rounds = settings.max_parameter_iterations.max(POLISH_MIN_ROUNDS);
    let best = lloyd(
        solver,
        params,
        best,
        values,
        (rounds, exclusion, layered.as_deref_mut()),
        scale,
    )?;
    let polished = best.cost;
    let (best, relocated_critical_beta) = if S::RELOCATABLE && exclusion.is_none() {
        split::relocate(solver, params, best, values, (settings, layered), scale)?
    } else {
        (best, None)
    };
    match solver.solve() {
        Ok(_) => {}
        Err(e) if near_critical(&e) => {
            // the soft problem diverges at the polished parameters: keep the annealed ones
            let (p, h) = start;
            *params = p;
            solver.set_parameters(params)?;
            return Ok(unmoved(Some(annealed), h));
        }
        Err(e) => return Err(e),
    }
    if polished < start.1.cost {
        notes.push(format!(
            "hard polish after β_max lowered the hard cost from {} to {polished}",
            start.1.cost
        ));
    }
    if best.cost < polished {
        notes.push(format!(
            "relocating facilities after the polish lowered the hard cost from {polished} to {}",
            best.cost
        ));
    }
    Ok(Polished {
        annealed: None,
        hard: best,
        relocated_critical_beta,
    })
}

/// What [`hard_polish`] leaves.
#[derive(Clone)]
pub(super) struct Polished<Solution> {
    /// `None` if the solver holds the solution at the polished parameters; the annealed
    /// solution if those diverge (the solver is then back at the annealed parameters,
    /// without a solution).
    pub annealed: Option<Solution>,
    /// The optimal routes at the final parameters.
    pub hard: HardEvaluation,
    /// If relocation moved a facility, the smallest critical β of a receiver
    /// ([`split::relocate`]).
    pub relocated_critical_beta: Option<f64>,
}

/// The rows of the deterministic policy `best` (1 on the chosen action's rows) and its
/// occupancy (`values` are quoted if it diverges).
pub(super) fn route_flows<'m, S: Drivable<'m>>(
    solver: &mut S,
    best: &HardEvaluation,
    values: &[f64],
) -> Result<(Vec<f64>, Vec<f64>)> {
    let model = solver.model();
    let routes: Vec<f64> = (0..model.num_rows())
        .map(|r| {
            f64::from(u8::from(
                best.policy[model.row_state(r)] == Some(model.row_action(r)),
            ))
        })
        .collect();
    let w = solver.policy_occupancy(&routes, values)?;
    Ok((routes, w))
}

/// At most `rounds` Lloyd rounds of [`hard_polish`] from the routes `best` (optimal at
/// `params`), each move projected onto `exclusion`'s feasible set if given: returns the
/// optimal routes at the final parameters.
pub(super) fn lloyd<'m, S: Drivable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    mut best: HardEvaluation,
    values: &[f64],
    (rounds, exclusion, layered): (usize, Option<&PlacedExclusion>, Option<&mut LayeredPass>),
    scale: f64,
) -> Result<HardEvaluation> {
    if let (Some(pass), None) = (layered, exclusion) {
        if let Some(h) = layered_lloyd(solver, pass, params, rounds, scale)? {
            return Ok(h);
        }
    }
    let tolerance = POLISH_ULPS * f64::EPSILON * scale;
    for _ in 0..rounds {
        let (routes, w) = match route_flows(solver, &best, values) {
            Ok(flows) => flows,
            Err(e) if no_routes(&e) => break,
            Err(e) => return Err(e),
        };
        let before = params.clone();
        minimise_quadratic(
            solver.model(),
            &w,
            &routes,
            params,
            tolerance,
            POLISH_MAX_SWEEPS,
        )?;
        if let Some(e) = exclusion {
            e.project_parameters(params)?;
        }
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

/// [`lloyd`] by the [`LayeredPass`] of an acyclic model (docs/math.md §10): at each point
/// θ one hard pass gives the optimal routes, their cost and the quadratic of their flows, so
/// a Lloyd round is one pass (instead of the route flows, a flow pass, a cost re-evaluation
/// and a classical route solve). The same rounds: move to the minimiser, keep the move while
/// the hard cost falls. Leaves the solver at the final parameters (without a solution) and
/// returns the optimal routes there; `None` (parameters unchanged) if a pass meets a value
/// that is not finite.
pub(super) fn layered_lloyd<'m, S: Drivable<'m>>(
    solver: &mut S,
    pass: &mut LayeredPass,
    params: &mut Parameters,
    rounds: usize,
    scale: f64,
) -> Result<Option<HardEvaluation>> {
    let Some(h) = pass_lloyd(solver.model(), pass, params, rounds, scale) else {
        return Ok(None);
    };
    solver.set_parameters(params)?;
    Ok(Some(h))
}

/// The rounds of [`layered_lloyd`] on `model` without touching a solver: the optimal routes
/// at the final `params`, or `None` (parameters unchanged) if a pass meets a value that is
/// not finite.
pub(super) fn pass_lloyd(
    model: &CompiledModel,
    pass: &mut LayeredPass,
    params: &mut Parameters,
    rounds: usize,
    scale: f64,
) -> Option<HardEvaluation> {
    let tolerance = POLISH_ULPS * f64::EPSILON * scale;
    let (mut quadratic, mut trial) = (
        BlockQuadratic::new(params, pass.dim()),
        BlockQuadratic::new(params, pass.dim()),
    );
    let evaluate = |pass: &mut LayeredPass, q: &mut BlockQuadratic, params: &Parameters| {
        q.clear();
        let x = params.as_slice();
        pass.run(model, x, Objective::Hard, q.terms_at(x))
    };
    let start = params.clone();
    let mut cost = evaluate(pass, &mut quadratic, params)?;
    let mut last_pass_at_params = true;
    for _ in 0..rounds {
        let before = params.clone();
        quadratic.minimise(params, tolerance, POLISH_MAX_SWEEPS);
        match evaluate(pass, &mut trial, params) {
            Some(c) if c < cost => {
                cost = c;
                std::mem::swap(&mut quadratic, &mut trial);
            }
            _ => {
                *params = before;
                last_pass_at_params = false;
                break;
            }
        }
    }
    if !last_pass_at_params {
        // the routes of the kept parameters (the same pass as before, so the same cost)
        match evaluate(pass, &mut trial, params) {
            Some(c) => cost = c,
            None => {
                *params = start;
                return None;
            }
        }
    }
    Some(pass.hard_evaluation(model, cost))
}

/// A classical route solve or its flows failed because the parameters admit no proper
/// deterministic routes there (γ = 1: a cycle, possibly of zero cost between coincident
/// nodes, makes the evaluation singular): the polish stops and keeps what it has.
pub(super) fn no_routes(e: &Error) -> bool {
    matches!(e, Error::HardPolicyCycles { .. }) || critical_or_singular(e)
}
