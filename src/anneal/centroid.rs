//! The centroid update of annealing (the module docs' step 2): for costs that are sums of
//! weighted squared distances ([`ParaSdm::squared_distance_terms`](crate::ParaSdm::squared_distance_terms)),
//! with the flows `ν(s,a,s') = w(s) μ(a|s) p(s'|s,a)` held fixed, `𝒱` is the quadratic
//! `Σ ν c(θ) + const`, minimised block by block exactly; the hard polish reuses the same
//! quadratic with the flows of deterministic routes.
//!
//! With exclusion constraints (docs/math.md §11) the minimiser is projected onto their
//! feasible set, and so is every point of the halving below. For one block and no-fly zones
//! alone this is the exact constrained block minimiser: the block's quadratic is isotropic,
//! `c‖θ_j - m‖² + const`, so its minimiser over any closed set is the set's point nearest to
//! `m`.

use super::annealer::{critical_or_singular, norm};
use super::{split, AnnealSettings};
use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;
use crate::model::exclusion::PlacedExclusion;
use crate::model::params::{Owner, Parameters, Role};
use crate::solver::Drivable;

/// Whether every transition of `model` declares its cost as weighted squared distances.
pub(super) fn declares_squared_distances(model: &CompiledModel) -> bool {
    // with transitions that move with θ the flows are no longer fixed weights of the
    // squared distances, and the weighted centroid is not the block minimiser (docs/math.md §9)
    if model.transitions_depend_on_parameters() {
        return false;
    }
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
    match params.block_range(owner) {
        Some(range) => Ok((range.start, range.len())),
        None => Err(Error::ParameterMismatch {
            reason: format!("squared-distance term names {owner:?}, which is out of range"),
        }),
    }
}

fn is_manipulable(params: &Parameters, owner: Owner) -> bool {
    params.role(owner) == Some(Role::Manipulable)
}

/// Centroid rounds at one β: flows → exact block minimisation (projected onto `exclusion`'s
/// feasible set, if given) → re-solve, until θ₂ settles. Starts from, and leaves, a solved
/// `solver`; returns the rounds taken.
pub(super) fn centroid_rounds<'m, S: Drivable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    manipulable: &[usize],
    (settings, exclusion): (&AnnealSettings, Option<&PlacedExclusion>),
    scale: f64,
) -> Result<usize> {
    for round in 1..=settings.max_parameter_iterations {
        let w = match solver.occupancy() {
            Ok(w) => w,
            Err(e) if critical_or_singular(&e) => return Ok(round),
            Err(e) => return Err(e),
        };
        let before: Vec<f64> = manipulable.iter().map(|&i| params.as_slice()[i]).collect();
        minimise_quadratic(
            solver.model(),
            &w,
            &solver.solution()?.as_ref().policy,
            params,
            1e-3 * settings.parameter_tolerance * scale,
            200,
        )?;
        // With γ = 1, relays pulled together can close a cycle whose path entropy beats its
        // cost (𝒱 = -∞, see [`near_critical`](super::annealer::near_critical)). Every point
        // between the old and new θ₂ still satisfies F(μ, θ) ≤ F(μ, θ_old) (Q is convex), so
        // halving the step keeps 𝒱 non-increasing.
        let target: Vec<f64> = manipulable.iter().map(|&i| params.as_slice()[i]).collect();
        let mut fraction = 1.0;
        let moved_to_finite = loop {
            for ((&i, b), t) in manipulable.iter().zip(&before).zip(&target) {
                params.as_mut_slice()[i] = b + fraction * (t - b);
            }
            if let Some(e) = exclusion {
                e.project_parameters(params)?;
            }
            solver.set_parameters(params)?;
            match solver.solve() {
                Ok(_) => break true,
                Err(e) if critical_or_singular(&e) && fraction > 1e-6 => fraction *= 0.5,
                Err(e) if critical_or_singular(&e) => break false,
                Err(e) => return Err(e),
            }
        };
        if !moved_to_finite {
            // no finite move: stay put at this β
            for (&i, b) in manipulable.iter().zip(&before) {
                params.as_mut_slice()[i] = *b;
            }
            solver.set_parameters(params)?;
            solver.solve()?;
            return Ok(round);
        }
        let moved = norm(
            manipulable
                .iter()
                .zip(&before)
                .map(|(&i, b)| params.as_slice()[i] - b),
        );
        if moved <= settings.parameter_tolerance * scale {
            return Ok(round);
        }
    }
    Ok(settings.max_parameter_iterations)
}

/// Moves the manipulable blocks to the exact minimiser of the quadratic
/// `Σ ν(s,a,s') Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` with the flows `ν = w(s) μ(a|s) p(s'|s,a)` held
/// fixed (Gauss–Seidel over blocks, each update `θ_j ← Σ c θ_other / Σ c` exact), to `tolerance`.
pub(super) fn minimise_quadratic(
    model: &CompiledModel,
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
pub(super) fn flow_neighbours(
    model: &CompiledModel,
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
