//! The frame-by-frame baseline the paper argues against: at every output time, freeze the
//! prescribed parameters θ₁(t) and re-solve the static problem
//!
//! $$\theta_2^\star(t) = \arg\min_{\theta_2} 𝒱(\theta_1(t), \theta_2)$$
//!
//! from scratch by annealing ([`crate::anneal`]), recording its wall time, the hard cost of the
//! annealed solution and the jump of the manipulable blocks between consecutive frames,
//!
//! $$J_k = \max_j \lVert y_{\sigma(j)}(t_k) - y_j(t_{k-1}) \rVert ,$$
//!
//! where the permutation σ matches the blocks of frame k to those of frame k−1 (annealing
//! does not keep facility labels): the **minimal-cost assignment**, σ minimising
//! `Σ_j ‖y_{σ(j)}(t_k) - y_j(t_{k-1})‖²`, by the Kuhn–Munkres (Hungarian) algorithm of the
//! `pathfinding` crate, exact for any number of blocks in `O(k³)`.
//!
//! ```
//! use parasdm::anneal::AnnealSettings;
//! use parasdm::dynamics::frame_by_frame::{frame_by_frame, hard_cost_at};
//! use parasdm::models::relay::RelayNetwork;
//! use parasdm::ParaSdm;
//! // two users, one UAV, a fixed base; two "frames" with the users at rest
//! let model = RelayNetwork::uav(&[[0.0, 0.0], [2.0, 0.0]], vec![None, None], [1.0, -2.0], None, vec![[0.0, 1.0]])?;
//! let theta = model.parameters().as_slice().to_vec();
//! let settings = AnnealSettings::default().beta_min(0.1).beta_max(100.0);
//! let run = frame_by_frame(&model, &[(0.0, theta.clone()), (1.0, theta.clone())], &settings)?;
//! assert_eq!(run.len(), 2);
//! assert!(run[1].jump < 1e-6); // same snapshot, same answer
//! assert!(run[0].hard_cost <= hard_cost_at(&model, &theta, settings.beta_max, settings.soft)? + 1e-9);
//! # Ok::<(), parasdm::Error>(())
//! ```

use super::branch::assignment;
use crate::anneal::{AnnealSettings, Annealer};
use crate::error::{Error, Result};
use crate::model::geometry::squared_distance;
use crate::model::params::{Parameters, Role};
use crate::model::ParaSdm;
use crate::soft::{SoftSettings, SoftSolver};
use std::time::Instant;

/// One re-annealed frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameSolve {
    /// Time of the frame.
    pub t: f64,
    /// Annealed full parameter vector (prescribed blocks as in the frame).
    pub parameters: Vec<f64>,
    /// Hard cost of the arg-min policy at the annealed parameters.
    pub hard_cost: f64,
    /// Wall time of the annealing run in seconds.
    pub wall_time: f64,
    /// Largest move of a manipulable block since the previous frame (0 for the first).
    pub jump: f64,
}

/// `model`'s parameters with the values `theta` (checked against the layout).
fn with_parameters(model: &dyn ParaSdm, theta: &[f64]) -> Result<Parameters> {
    let mut params = model.parameters();
    if params.len() != theta.len() {
        return Err(Error::ParameterMismatch {
            reason: format!(
                "the model has {} parameters, the frame {}",
                params.len(),
                theta.len()
            ),
        });
    }
    params.as_mut_slice().copy_from_slice(theta);
    Ok(params)
}

/// Hard cost (expected cumulative cost of the arg-min policy of the soft solution at `beta`)
/// of `model` at parameters `theta`.
pub fn hard_cost_at(
    model: &dyn ParaSdm,
    theta: &[f64],
    beta: f64,
    settings: SoftSettings,
) -> Result<f64> {
    let params = with_parameters(model, theta)?;
    let mut solver = SoftSolver::new(model, beta, settings)?;
    solver.set_parameters(&params)?;
    solver.solve()?;
    Ok(solver.hard_evaluation()?.cost)
}

/// The manipulable blocks of `params`' layout, as ranges into θ.
fn manipulable_blocks(params: &Parameters) -> Vec<std::ops::Range<usize>> {
    params
        .blocks()
        .filter(|(_, role, _)| *role == Role::Manipulable)
        .map(|(_, _, r)| r)
        .collect()
}

/// `max_j ‖b_{σ(j)} - a_j‖` under the matching σ described in the module docs, over the first
/// `min(a.len(), b.len())` blocks of each (NaN if a coordinate is not finite).
pub fn matched_jump(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let k = a.len().min(b.len());
    let (a, b) = (&a[..k], &b[..k]);
    if k == 0 {
        return 0.0;
    }
    match assignment(a, b) {
        Some(sigma) => sigma
            .iter()
            .enumerate()
            .map(|(i, &j)| squared_distance(&a[i], &b[j]).sqrt())
            .fold(0.0, f64::max),
        None => f64::NAN,
    }
}

/// Re-anneals `model` at every frame `(t, θ)` (prescribed blocks as given, manipulable ones
/// re-solved from the model's own starting positions), see the module docs.
pub fn frame_by_frame(
    model: &dyn ParaSdm,
    frames: &[(f64, Vec<f64>)],
    settings: &AnnealSettings,
) -> Result<Vec<FrameSolve>> {
    let start = model.parameters();
    let blocks = manipulable_blocks(&start);
    let mut out: Vec<FrameSolve> = Vec::with_capacity(frames.len());
    for (t, theta) in frames {
        // prescribed blocks from the frame, manipulable ones from scratch
        let mut from_scratch = theta.clone();
        for block in &blocks {
            if block.end > from_scratch.len() {
                break;
            }
            from_scratch[block.clone()].copy_from_slice(&start.as_slice()[block.clone()]);
        }
        let snapshot = with_parameters(model, &from_scratch)?;
        let clock = Instant::now();
        let result = Annealer::new(model)
            .settings(*settings)
            .start(&snapshot)
            .run()?;
        let wall_time = clock.elapsed().as_secs_f64();
        let parameters = result.parameters.as_slice().to_vec();
        let positions =
            |p: &[f64]| -> Vec<Vec<f64>> { blocks.iter().map(|b| p[b.clone()].to_vec()).collect() };
        let jump = out.last().map_or(0.0, |prev| {
            matched_jump(&positions(&prev.parameters), &positions(&parameters))
        });
        out.push(FrameSolve {
            t: *t,
            hard_cost: result.hard.cost,
            parameters,
            wall_time,
            jump,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Positions on a line, as blocks of one coordinate.
    fn line(xs: impl IntoIterator<Item = f64>) -> Vec<Vec<f64>> {
        xs.into_iter().map(|x| vec![x]).collect()
    }

    /// The closest-remaining-pair-first matching: `max_j ‖b_{σ(j)} - a_j‖` of its σ.
    fn greedy_jump(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
        let (mut free_a, mut free_b): (Vec<usize>, Vec<usize>) =
            ((0..a.len()).collect(), (0..b.len()).collect());
        let mut worst = 0.0f64;
        while !free_a.is_empty() {
            let mut pick = (f64::INFINITY, 0, 0);
            for (ia, &i) in free_a.iter().enumerate() {
                for (ib, &j) in free_b.iter().enumerate() {
                    let d = squared_distance(&a[i], &b[j]);
                    if d < pick.0 {
                        pick = (d, ia, ib);
                    }
                }
            }
            worst = worst.max(pick.0.sqrt());
            free_a.swap_remove(pick.1);
            free_b.swap_remove(pick.2);
        }
        worst
    }

    /// The least `Σ_j ‖b_{σ(j)} - a_j‖²` over every permutation σ (Heap's algorithm).
    fn exhaustive_cost(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
        let k = a.len();
        let cost = |p: &[usize]| {
            (0..k)
                .map(|j| squared_distance(&a[j], &b[p[j]]))
                .sum::<f64>()
        };
        let mut perm: Vec<usize> = (0..k).collect();
        let mut best = cost(&perm);
        let mut c = vec![0usize; k];
        let mut i = 0;
        while i < k {
            if c[i] < i {
                perm.swap(if i % 2 == 0 { 0 } else { c[i] }, i);
                best = best.min(cost(&perm));
                c[i] += 1;
                i = 0;
            } else {
                c[i] = 0;
                i += 1;
            }
        }
        best
    }

    #[test]
    fn matching_ignores_labels() {
        let a = vec![vec![0.0, 0.0], vec![10.0, 0.0]];
        let b = vec![vec![10.0, 1.0], vec![0.0, 0.5]];
        assert!((matched_jump(&a, &b) - 1.0).abs() < 1e-12);
        let a: Vec<Vec<f64>> = (0..10).map(|i| vec![10.0 * i as f64, 0.0]).collect();
        let mut b = a.clone();
        b.reverse();
        b[0][1] = 2.0;
        assert!((matched_jump(&a, &b) - 2.0).abs() < 1e-12);
    }

    /// Ten blocks each moved one step along a line: the assignment keeps every block on its
    /// own successor (jump 1), where the closest pair first leaves the last block to cross
    /// the whole line (jump 10).
    #[test]
    fn the_assignment_is_exact_where_closest_pairs_first_fail() {
        let (a, b) = (line((0..10).map(f64::from)), line((1..11).map(f64::from)));
        assert_eq!(greedy_jump(&a, &b), 10.0);
        assert_eq!(matched_jump(&a, &b), 1.0);
    }

    /// Blocks beyond the shorter frame are not matched; a coordinate that is not finite gives
    /// NaN rather than a jump.
    #[test]
    fn unequal_frames_and_non_finite_coordinates() {
        let (a, b) = (line([0.0, 5.0, 9.0]), line([5.5, 0.25]));
        assert_eq!(matched_jump(&a, &b), 0.5);
        assert_eq!(matched_jump(&a, &[]), 0.0);
        assert!(matched_jump(&line([f64::NAN]), &line([0.0])).is_nan());
    }

    proptest! {
        /// The matching found reaches the least total squared distance over all permutations.
        #[test]
        fn the_assignment_reaches_the_least_total_squared_distance(
            points in (1usize..7).prop_flat_map(|k| (
                prop::collection::vec(prop::collection::vec(-10.0f64..10.0, 2), k),
                prop::collection::vec(prop::collection::vec(-10.0f64..10.0, 2), k),
            ))
        ) {
            let (a, b) = points;
            let sigma = assignment(&a, &b).unwrap();
            let total: f64 = sigma.iter().enumerate().map(|(i, &j)| squared_distance(&a[i], &b[j])).sum();
            let best = exhaustive_cost(&a, &b);
            prop_assert!(total <= best * (1.0 + 1e-12) + 1e-12, "{total} vs {best}");
        }
    }
}
