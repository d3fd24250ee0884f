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
//! does not keep facility labels): the **minimal-cost assignment** (sum of squared distances,
//! exhaustive over permutations) for up to [`EXACT_MATCHING_LIMIT`] blocks, greedy nearest pairs
//! (closest remaining pair first) beyond.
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

use crate::anneal::{AnnealSettings, Annealer};
use crate::error::{Error, Result};
use crate::model::params::{Parameters, Role};
use crate::model::ParaSdm;
use crate::soft::{SoftSettings, SoftSolver};
use std::time::Instant;

/// Up to this many manipulable blocks the frames are matched by an exhaustive minimal-cost
/// assignment; beyond, greedily.
pub const EXACT_MATCHING_LIMIT: usize = 8;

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

/// `max_j ‖b_{σ(j)} - a_j‖` under the matching σ described in the module docs.
pub fn matched_jump(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let d2 = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(p, q)| (p - q).powi(2)).sum::<f64>();
    let k = a.len().min(b.len());
    if k == 0 {
        return 0.0;
    }
    if k <= EXACT_MATCHING_LIMIT {
        // Heap's algorithm over the permutations of b's indices
        let mut perm: Vec<usize> = (0..k).collect();
        let cost = |p: &[usize]| (0..k).map(|j| d2(&a[j], &b[p[j]])).sum::<f64>();
        let mut best = (cost(&perm), perm.clone());
        let mut c = vec![0usize; k];
        let mut i = 0;
        while i < k {
            if c[i] < i {
                let swap = if i % 2 == 0 { 0 } else { c[i] };
                perm.swap(swap, i);
                let total = cost(&perm);
                if total < best.0 {
                    best = (total, perm.clone());
                }
                c[i] += 1;
                i = 0;
            } else {
                c[i] = 0;
                i += 1;
            }
        }
        (0..k)
            .map(|j| d2(&a[j], &b[best.1[j]]).sqrt())
            .fold(0.0, f64::max)
    } else {
        let mut free_a: Vec<usize> = (0..k).collect();
        let mut free_b: Vec<usize> = (0..k).collect();
        let mut worst = 0.0f64;
        while !free_a.is_empty() {
            let mut pick = (f64::INFINITY, 0, 0);
            for (ia, &i) in free_a.iter().enumerate() {
                for (ib, &j) in free_b.iter().enumerate() {
                    let d = d2(&a[i], &b[j]);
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
    use super::matched_jump;

    #[test]
    fn matching_ignores_labels() {
        let a = vec![vec![0.0, 0.0], vec![10.0, 0.0]];
        let b = vec![vec![10.0, 1.0], vec![0.0, 0.5]];
        assert!((matched_jump(&a, &b) - 1.0).abs() < 1e-12);
        // greedy branch (more blocks than the exhaustive limit)
        let a: Vec<Vec<f64>> = (0..10).map(|i| vec![10.0 * i as f64, 0.0]).collect();
        let mut b = a.clone();
        b.reverse();
        b[0][1] = 2.0;
        assert!((matched_jump(&a, &b) - 2.0).abs() < 1e-12);
    }
}
