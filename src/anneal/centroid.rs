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

use super::anderson::Anderson;
use super::annealer::{critical_or_singular, norm};
use super::{split, AnnealSettings};
use crate::engine::layered::{FlowTerms, LayeredPass, Objective};
use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;
use crate::model::distances::SquaredDistances;
use crate::model::exclusion::PlacedExclusion;
use crate::model::params::{Parameters, Role};
use crate::solver::Drivable;
use std::sync::Arc;

/// Most plain rounds between an Anderson trial that raised `𝒱` and the next trial: after
/// each dropped trial the pause doubles (1, 2, 4, …) up to this, and a kept trial resets it.
const MAX_PAUSE: usize = 8;

/// Whether every transition of `model` declares its cost as weighted squared distances
/// (compiled once per model, [`CompiledModel::squared_distances`]).
pub(super) fn declares_squared_distances(model: &CompiledModel) -> Result<bool> {
    Ok(model.squared_distances()?.is_some())
}

/// The compiled squared-distance terms, which the centroid update needs.
fn terms_of(model: &CompiledModel) -> Result<Arc<SquaredDistances>> {
    model.squared_distances()?.ok_or_else(|| Error::InvalidSetting {
        name: "update",
        reason: "the centroid update needs a model that implements squared_distance_terms for every transition".into(),
    })
}

/// Centroid rounds at one β: flows → exact block minimisation (projected onto `exclusion`'s
/// feasible set, if given) → re-solve, until θ₂ settles. Starts from, and leaves, a solved
/// `solver`; returns the rounds taken.
///
/// Near a critical β the rounds (a bound optimisation, like EM) converge slowly: each round
/// therefore first tries the [`Anderson`] step from the last
/// [`AnnealSettings::acceleration_depth`] rounds and keeps it if `𝒱` did not rise; otherwise
/// it takes the plain step `T(θ)` (the block minimiser, which cannot raise `𝒱`), the
/// history starts again and the next trials wait: 1 plain round after the first dropped
/// trial, twice as many after each further one in a row (at most [`MAX_PAUSE`]). While the
/// rounds escape a saddle (a fresh split widening, where the extrapolation points back to the
/// coincident pair and every trial raises `𝒱`) this spares a solve per round. Every round
/// keeps `𝒱` non-increasing, and the rounds stop where `‖T(θ) - θ‖` falls below the
/// tolerance, at a fixed point of `T` as before. No acceleration with exclusion constraints
/// (the projected step is the test there). With `layered` (an acyclic model, no exclusion
/// constraints) the same rounds run by one pass each ([`layered_rounds`]).
pub(super) fn centroid_rounds<'m, S: Drivable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    manipulable: &[usize],
    (settings, exclusion, layered): (
        &AnnealSettings,
        Option<&PlacedExclusion>,
        Option<&mut LayeredPass>,
    ),
    scale: f64,
) -> Result<usize> {
    if let (Some(pass), None) = (layered, exclusion) {
        if let Some(rounds) = layered_rounds(solver, pass, params, manipulable, settings, scale)? {
            return Ok(rounds);
        }
    }
    let depth = if exclusion.is_none() {
        settings.acceleration_depth
    } else {
        0
    };
    let mut trials = Trials::new(depth);
    for round in 1..=settings.max_parameter_iterations {
        let w = match solver.occupancy() {
            Ok(w) => w,
            Err(e) if critical_or_singular(&e) => return Ok(round),
            Err(e) => return Err(e),
        };
        let free_energy = solver.solution()?.as_ref().free_energy;
        let before: Vec<f64> = manipulable.iter().map(|&i| params.as_slice()[i]).collect();
        minimise_quadratic(
            solver.model(),
            &w,
            &solver.solution()?.as_ref().policy,
            params,
            1e-3 * settings.parameter_tolerance * scale,
            200,
        )?;
        let (target, residual, trial) = trials.after_minimiser(manipulable, params, &before);
        if trial {
            solver.set_parameters(params)?;
            // (a divergence drops the trial: no diagnosis for it)
            solver.set_divergence_diagnosis(false);
            let solved = solver.solve().map(|s| s.as_ref().free_energy);
            solver.set_divergence_diagnosis(true);
            let kept = match solved {
                Ok(f) => f <= free_energy,
                Err(e) if critical_or_singular(&e) => false,
                Err(e) => return Err(e),
            };
            if kept {
                trials.kept();
                if norm(residual.iter().copied()) <= settings.parameter_tolerance * scale {
                    return Ok(round);
                }
                continue;
            }
            trials.dropped(&before, &residual);
        }
        // With γ = 1, relays pulled together can close a cycle whose path entropy beats its
        // cost (𝒱 = -∞, see [`near_critical`](super::annealer::near_critical)). Every point
        // between the old and new θ₂ still satisfies F(μ, θ) ≤ F(μ, θ_old) (Q is convex), so
        // halving the step keeps 𝒱 non-increasing.
        // (the divergences met on the way are dropped: no diagnosis for them)
        solver.set_divergence_diagnosis(false);
        let mut fraction = 1.0;
        let mut halve = || loop {
            for ((&i, b), t) in manipulable.iter().zip(&before).zip(&target) {
                params.as_mut_slice()[i] = b + fraction * (t - b);
            }
            if let Some(e) = exclusion {
                e.project_parameters(params)?;
            }
            solver.set_parameters(params)?;
            match solver.solve() {
                Ok(_) => break Ok(true),
                Err(e) if critical_or_singular(&e) && fraction > 1e-6 => fraction *= 0.5,
                Err(e) if critical_or_singular(&e) => break Ok(false),
                Err(e) => break Err(e),
            }
        };
        let moved_to_finite = halve();
        solver.set_divergence_diagnosis(true);
        let moved_to_finite = moved_to_finite?;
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

/// The Anderson trials of the centroid rounds and their pause after dropped trials (see
/// [`centroid_rounds`]).
struct Trials {
    anderson: Anderson,
    /// Plain rounds left before the next trial.
    pause: usize,
    /// How many plain rounds follow the next dropped trial.
    backoff: usize,
}

impl Trials {
    fn new(depth: usize) -> Self {
        Self {
            anderson: Anderson::new(depth),
            pause: 0,
            backoff: 1,
        }
    }

    /// After the block minimiser moved the `manipulable` components of `params` from
    /// `before` to `T(θ)`: returns `T(θ)`, the residual `T(θ) - θ` and whether an Anderson
    /// trial is due, in which case `params` now holds the trial point (else `T(θ)`).
    fn after_minimiser(
        &mut self,
        manipulable: &[usize],
        params: &mut Parameters,
        before: &[f64],
    ) -> (Vec<f64>, Vec<f64>, bool) {
        let target: Vec<f64> = manipulable.iter().map(|&i| params.as_slice()[i]).collect();
        let residual: Vec<f64> = target.iter().zip(before).map(|(t, b)| t - b).collect();
        let trial = if self.pause == 0 {
            self.anderson.trial(before, &residual)
        } else {
            self.pause -= 1;
            self.anderson.record(before, &residual);
            None
        };
        let due = trial.is_some();
        for (&i, x) in manipulable.iter().zip(trial.iter().flatten()) {
            params.as_mut_slice()[i] = *x;
        }
        (target, residual, due)
    }

    /// The trial was kept: the next trial's pause starts again from one round.
    fn kept(&mut self) {
        self.backoff = 1;
    }

    /// The trial raised `𝒱` (or diverged): the history starts again from `before` and its
    /// `residual`, and the next trials wait.
    fn dropped(&mut self, before: &[f64], residual: &[f64]) {
        self.anderson.restart(before, residual);
        (self.pause, self.backoff) = (self.backoff, (2 * self.backoff).min(MAX_PAUSE));
    }
}

/// [`centroid_rounds`] by the [`LayeredPass`] of an acyclic model (docs/math.md §10): at
/// each point θ one pass gives both `𝒱(θ)` and the quadratic of the flows at θ, so a round
/// is one pass instead of an occupancy, a flow pass, a cost re-evaluation and a solve (the
/// same rounds, the same Anderson trials and stopping rule; no step halving, since the soft
/// values of an acyclic model with finite costs are finite). The solver is not touched
/// during the rounds; it is moved to the final θ and solved there at the end. No exclusion
/// constraints and no capacity constraints (the pass is the plain soft fixed point).
/// `None` (nothing moved) if the pass does not evaluate at the start.
fn layered_rounds<'m, S: Drivable<'m>>(
    solver: &mut S,
    pass: &mut LayeredPass,
    params: &mut Parameters,
    manipulable: &[usize],
    settings: &AnnealSettings,
    scale: f64,
) -> Result<Option<usize>> {
    if solver.model().squared_distance_rest().is_none() {
        // the rest c₀ of the costs comes with their next full evaluation
        solver.set_parameters(params)?;
        solver.solve()?;
    }
    let beta = solver.beta();
    let dim = terms_of(solver.model())?.dim();
    let (mut quadratic, mut trial_quadratic) = (
        BlockQuadratic::new(params, dim),
        BlockQuadratic::new(params, dim),
    );
    let evaluate = |pass: &mut LayeredPass, q: &mut BlockQuadratic, params: &Parameters| {
        q.clear();
        let x = params.as_slice();
        pass.run(solver.model(), x, Objective::Soft(beta), q.terms_at(x))
    };
    let mut trials = Trials::new(settings.acceleration_depth);
    let mut rounds = settings.max_parameter_iterations;
    let mut free_energy = evaluate(pass, &mut quadratic, params);
    if free_energy.is_none() {
        return Ok(None);
    }
    for round in 1..=settings.max_parameter_iterations {
        let Some(at_start) = free_energy else {
            // a value that is not finite: the solver's route names the cause
            rounds = round;
            break;
        };
        let before: Vec<f64> = manipulable.iter().map(|&i| params.as_slice()[i]).collect();
        quadratic.minimise(params, 1e-3 * settings.parameter_tolerance * scale, 200);
        let (target, residual, trial) = trials.after_minimiser(manipulable, params, &before);
        if trial {
            let at_trial = evaluate(pass, &mut trial_quadratic, params);
            if at_trial.is_some_and(|f| f <= at_start) {
                std::mem::swap(&mut quadratic, &mut trial_quadratic);
                free_energy = at_trial;
                trials.kept();
                if norm(residual.iter().copied()) <= settings.parameter_tolerance * scale {
                    rounds = round;
                    break;
                }
                continue;
            }
            trials.dropped(&before, &residual);
        }
        for (&i, t) in manipulable.iter().zip(&target) {
            params.as_mut_slice()[i] = *t;
        }
        if norm(residual.iter().copied()) <= settings.parameter_tolerance * scale {
            rounds = round;
            break;
        }
        free_energy = evaluate(pass, &mut quadratic, params);
    }
    solver.set_parameters(params)?;
    solver.solve()?;
    Ok(Some(rounds))
}

/// The offsets of the manipulable blocks in θ order, and for each offset in θ the index of
/// the manipulable block starting there (`usize::MAX` elsewhere).
fn manipulable_slots(params: &Parameters) -> (Vec<usize>, Vec<usize>) {
    let blocks: Vec<usize> = params
        .blocks()
        .filter(|(_, role, range)| *role == Role::Manipulable && !range.is_empty())
        .map(|(_, _, range)| range.start)
        .collect();
    let mut slot = vec![usize::MAX; params.len()];
    for (j, &o) in blocks.iter().enumerate() {
        slot[o] = j;
    }
    (blocks, slot)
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
    let terms = terms_of(model)?;
    let mut quadratic = BlockQuadratic::new(params, terms.dim());
    let x = params.as_slice();
    terms.for_each_flow_term(model, w, policy, |a, b, coef| quadratic.add(a, b, coef, x));
    quadratic.minimise(params, tolerance, max_sweeps);
    Ok(())
}

/// The quadratic `Σ c ‖θ_a - θ_b‖²` of the centroid update per manipulable block `j`: `Σ c`
/// (`total[j]`), `Σ c θ_other` over the neighbours that do not move
/// (`fixed[j dim..(j + 1) dim]`) and the moving neighbours `(offset, c)`.
#[derive(Debug, Clone)]
pub(super) struct BlockQuadratic {
    dim: usize,
    /// The offsets of the manipulable blocks in θ order, and for each offset in θ the index
    /// of the manipulable block starting there (`usize::MAX` elsewhere).
    blocks: Vec<usize>,
    slot: Vec<usize>,
    total: Vec<f64>,
    fixed: Vec<f64>,
    moving: Vec<Vec<(usize, f64)>>,
}

impl BlockQuadratic {
    /// The empty quadratic of the manipulable blocks of `params` (blocks of dimension `dim`).
    pub(super) fn new(params: &Parameters, dim: usize) -> Self {
        let (blocks, slot) = manipulable_slots(params);
        let m = blocks.len();
        Self {
            dim,
            blocks,
            slot,
            total: vec![0.0; m],
            fixed: vec![0.0; m * dim],
            moving: vec![Vec::new(); m],
        }
    }

    /// Empties the quadratic (keeping its buffers).
    pub(super) fn clear(&mut self) {
        self.total.fill(0.0);
        self.fixed.fill(0.0);
        self.moving.iter_mut().for_each(Vec::clear);
    }

    /// The quadratic as the sink of a pass's flow terms, `x` the parameters (the positions
    /// of the blocks that do not move).
    pub(super) fn terms_at<'a>(&'a mut self, x: &'a [f64]) -> QuadraticTerms<'a> {
        QuadraticTerms { quadratic: self, x }
    }

    /// Adds the term `c ‖θ_a - θ_b‖²` (blocks by offset) to whichever of its blocks move;
    /// `x` the parameters (the positions of the blocks that do not move).
    #[inline(always)]
    pub(super) fn add(&mut self, a: usize, b: usize, coef: f64, x: &[f64]) {
        let (sa, sb) = (self.slot[a], self.slot[b]);
        if sa != usize::MAX {
            self.add_to(sa, b, sb, coef, x);
        }
        if sb != usize::MAX {
            self.add_to(sb, a, sa, coef, x);
        }
    }

    /// Adds the term `c ‖θ_j - θ_other‖²` to block `j`; `other_slot` is the other block's
    /// index if it moves (`usize::MAX` if not), `x` the parameters.
    #[inline(always)]
    fn add_to(&mut self, j: usize, other: usize, other_slot: usize, coef: f64, x: &[f64]) {
        self.total[j] += coef;
        if other_slot != usize::MAX {
            self.moving[j].push((other, coef));
            return;
        }
        let dim = self.dim;
        let fixed = &mut self.fixed[j * dim..(j + 1) * dim];
        if dim == 2 {
            fixed[0] += coef * x[other];
            fixed[1] += coef * x[other + 1];
        } else {
            for (f, v) in fixed.iter_mut().zip(&x[other..]) {
                *f += coef * v;
            }
        }
    }

    /// Moves the manipulable blocks of `params` to the minimiser: Gauss–Seidel on the
    /// quadratic, each block update its exact minimiser, until no coordinate moves by more
    /// than `tolerance` or after `max_sweeps` sweeps.
    pub(super) fn minimise(&self, params: &mut Parameters, tolerance: f64, max_sweeps: usize) {
        let dim = self.dim;
        for _ in 0..max_sweeps {
            let mut change = 0.0f64;
            for (j, &o) in self.blocks.iter().enumerate() {
                if self.total[j] <= 0.0 {
                    continue;
                }
                for d in 0..dim {
                    let x = (self.fixed[j * dim + d]
                        + self.moving[j]
                            .iter()
                            .map(|&(n, c)| c * params.as_slice()[n + d])
                            .sum::<f64>())
                        / self.total[j];
                    change = change.max((x - params.as_slice()[o + d]).abs());
                    params.as_mut_slice()[o + d] = x;
                }
            }
            if change <= tolerance {
                break;
            }
        }
    }
}

/// A [`BlockQuadratic`] taking a pass's flow terms ([`BlockQuadratic::add`] at `x`), inlined
/// into the pass.
pub(super) struct QuadraticTerms<'a> {
    quadratic: &'a mut BlockQuadratic,
    x: &'a [f64],
}

impl FlowTerms for QuadraticTerms<'_> {
    #[inline(always)]
    fn add(&mut self, a: usize, b: usize, c: f64) {
        self.quadratic.add(a, b, c, self.x);
    }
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
    let terms = terms_of(model)?;
    let (blocks, slot) = manipulable_slots(params);
    // (per block by its index, then keyed by offset: no map lookup per term)
    let mut lists: Vec<Vec<(usize, f64)>> = vec![Vec::new(); blocks.len()];
    terms.for_each_flow_term(model, w, policy, |a, b, coef| {
        if slot[a] != usize::MAX {
            lists[slot[a]].push((b, coef));
        }
        if slot[b] != usize::MAX {
            lists[slot[b]].push((a, coef));
        }
    });
    let neighbours = blocks
        .into_iter()
        .zip(lists)
        .filter(|(_, list)| !list.is_empty())
        .collect();
    Ok((neighbours, terms.dim()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::clustering::Clustering;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        /// The block minimiser of clustering's quadratic is the closed-form weighted
        /// centroid `y_a = Σ_i w_i μ(a|i) x_i / Σ_i w_i μ(a|i)` of every facility.
        #[test]
        fn the_block_minimiser_of_clustering_is_the_weighted_centroid(seed in 0u64..1_000_000) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let n = 1 + rng.random_range(0..40);
            let k = 1 + rng.random_range(0..6);
            let points: Vec<[f64; 2]> = (0..n)
                .map(|_| [10.0 * rng.random::<f64>(), 10.0 * rng.random::<f64>()])
                .collect();
            let model = Clustering::new(&points, k).unwrap();
            let compiled = CompiledModel::new(&model).unwrap();
            let w: Vec<f64> = (0..compiled.num_states()).map(|_| rng.random::<f64>()).collect();
            let policy: Vec<f64> = (0..compiled.num_rows()).map(|_| rng.random::<f64>()).collect();
            let mut params = compiled.parameters().clone();
            minimise_quadratic(&compiled, &w, &policy, &mut params, 0.0, 1).unwrap();
            for a in 0..k {
                let (mut mass, mut sum) = (0.0, [0.0; 2]);
                for r in 0..compiled.num_rows() {
                    if compiled.row_action(r) == a {
                        let (i, nu) = (compiled.row_state(r), w[compiled.row_state(r)] * policy[r]);
                        mass += nu;
                        sum[0] += nu * points[i][0];
                        sum[1] += nu * points[i][1];
                    }
                }
                for (y, s) in params.eta(a).iter().zip(sum) {
                    let expected = s / mass;
                    prop_assert!((y - expected).abs() <= 1e-12 * (1.0 + expected.abs()));
                }
            }
        }
    }
}
