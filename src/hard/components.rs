//! The classical (hard) optimum component by component (docs/math.md §10).
//!
//! In the order of the support graph's strongly connected components (sinks first), a
//! trivial component is one exact backup `V(s) = min_a Σ p (c + γV)`; a cyclic one `C` is
//! solved with the values outside it fixed, by Howard's policy iteration with exact
//! evaluations by the LU of its block (or, with [`HardMethod::ValueIteration`] and
//! [`HardMethod::ModifiedPolicyIteration`], by value iteration on `C`). Policy iteration
//! starts from the greedy policy of the warm start or of `V = 0` (γ < 1), or with γ = 1 from
//! a policy that heads out of the component (Howard's iteration keeps it proper).

use super::{packed, HardMethod, HardSettings, HardSolution};
use crate::engine::block_triangular::BlockFactor;
use crate::engine::components::Components;
use crate::engine::policy_matrix::NO_ROW;
use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;

/// `Q_V(s,a) = Σ_{s'} p (c + γ V(s'))` of row `r`.
fn q_value(model: &CompiledModel, v: &[f64], r: usize) -> f64 {
    model.row_cost(r)
        + model.gamma()
            * model
                .entries(r)
                .map(|k| model.probability(k) * v[model.successor(k)])
                .sum::<f64>()
}

/// The greedy row of state `s` under `v` and its Q-value; the present row `current` stays
/// unless another is better by more than a relative `1e-12` (ties go to the first row).
fn greedy(model: &CompiledModel, v: &[f64], s: usize, current: u32) -> (u32, f64) {
    let mut best = (NO_ROW, f64::INFINITY);
    let mut kept = f64::INFINITY;
    for r in model.rows(s) {
        let q = q_value(model, v, r);
        if q < best.1 {
            best = (r as u32, q);
        }
        if r as u32 == current {
            kept = q;
        }
    }
    if current != NO_ROW && !(best.1 < kept - 1e-12 * (1.0 + kept.abs())) {
        (current, kept)
    } else {
        best
    }
}

/// Solves `model` by components (see the module docs); `v` holds the warm start on entry
/// (its length is the number of states) and the values on exit.
pub(super) fn solve_by_components(
    model: &CompiledModel,
    settings: &HardSettings,
    v: &mut [f64],
) -> Result<HardSolution> {
    let comps = model.components();
    let n = model.num_states();
    let mut policy = vec![NO_ROW; n];
    let (mut iterations, mut residual) = (0, 0.0f64);
    for c in 0..comps.len() {
        let states = comps.states(c);
        if !comps.is_cyclic(c) {
            let s = states[0] as usize;
            let (row, q) = greedy(model, v, s, NO_ROW);
            (policy[s], v[s]) = (row, if row == NO_ROW { 0.0 } else { q });
            continue;
        }
        let (it, r) = match settings.method {
            HardMethod::PolicyIteration => {
                policy_iteration(model, &comps, c, settings, v, &mut policy)?
            }
            _ => value_iteration(model, states, settings, v, &mut policy)?,
        };
        iterations = iterations.max(it);
        residual = residual.max(r);
    }
    if let Some(s) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::HardPolicyCycles { state: s });
    }
    Ok(HardSolution {
        evaluation: packed(model, &policy, v.to_vec()),
        iterations,
        residual,
        eliminated_actions: 0,
    })
}

/// Value iteration on component `c`'s `states`; returns sweeps and the final residual.
fn value_iteration(
    model: &CompiledModel,
    states: &[u32],
    settings: &HardSettings,
    v: &mut [f64],
    policy: &mut [u32],
) -> Result<(usize, f64)> {
    let mut next = vec![0.0; states.len()];
    for it in 1..=settings.max_iterations {
        let mut residual = 0.0f64;
        for (x, &s) in next.iter_mut().zip(states) {
            let s = s as usize;
            let (row, q) = greedy(model, v, s, policy[s]);
            policy[s] = row;
            *x = q;
            residual = crate::engine::max_nan(residual, (q - v[s]).abs());
        }
        for (&x, &s) in next.iter().zip(states) {
            v[s as usize] = x;
        }
        if let Some(i) = next.iter().position(|x| !x.is_finite()) {
            return Err(Error::LinearSolve {
                reason: format!("hard value iteration overflowed at state {}", states[i]),
            });
        }
        if residual <= settings.tolerance {
            return Ok((it, residual));
        }
    }
    Err(Error::NotConverged {
        method: "hard value iteration",
        iterations: settings.max_iterations,
        residual: f64::NAN,
        tolerance: settings.tolerance,
    })
}

/// With γ = 1, a row for each state of component `c` that leads, step by step, out of it.
fn rows_out_of(model: &CompiledModel, comps: &Components, c: usize, policy: &mut [u32]) {
    let states = comps.states(c);
    let mut done = vec![false; states.len()];
    loop {
        let mut progress = false;
        for (i, &s) in states.iter().enumerate() {
            if done[i] {
                continue;
            }
            let heads_out = |r: &usize| {
                model.entries(*r).any(|k| {
                    let t = model.successor(k);
                    comps.component_of(t) != c || done[comps.local(t)]
                })
            };
            if let Some(r) = model.rows(s as usize).find(heads_out) {
                (policy[s as usize], done[i], progress) = (r as u32, true, true);
            }
        }
        if !progress {
            return;
        }
    }
}

/// Howard's policy iteration on component `c` with the values outside it fixed (`v` holds
/// them, and receives `c`'s; `policy` is indexed by state); returns improvement steps and
/// the final residual.
pub(crate) fn policy_iteration(
    model: &CompiledModel,
    comps: &Components,
    c: usize,
    settings: &HardSettings,
    v: &mut [f64],
    policy: &mut [u32],
) -> Result<(usize, f64)> {
    let states = comps.states(c);
    let gamma = model.gamma();
    if gamma < 1.0 {
        for &s in states {
            policy[s as usize] = greedy(model, v, s as usize, NO_ROW).0;
        }
    } else {
        rows_out_of(model, comps, c, policy);
    }
    // (every state reaches a terminal state: the compiled model checks it)
    if let Some(&s) = states.iter().find(|&&s| policy[s as usize] == NO_ROW) {
        return Err(Error::HardPolicyCycles { state: s as usize });
    }
    let mut weights = vec![0.0; model.num_rows()];
    let mut rhs = Vec::with_capacity(states.len());
    for it in 1..=settings.max_iterations {
        // evaluation: (I - γP_σ)_{CC} v_C = c_σ + γ P_σ(C, ·) v outside C
        rhs.clear();
        for &s in states {
            let r = policy[s as usize] as usize;
            weights[r] = 1.0;
            let outside: f64 = model
                .entries(r)
                .filter(|&k| comps.component_of(model.successor(k)) != c)
                .map(|k| model.probability(k) * v[model.successor(k)])
                .sum();
            rhs.push(model.row_cost(r) + gamma * outside);
        }
        BlockFactor::new(model, comps, c, &weights)?.solve_in_place(&mut rhs, false);
        for &s in states {
            weights[policy[s as usize] as usize] = 0.0;
        }
        if let Some(i) = rhs.iter().position(|x| !x.is_finite()) {
            return Err(Error::HardPolicyCycles {
                state: states[i] as usize,
            });
        }
        for (&s, &x) in states.iter().zip(&rhs) {
            v[s as usize] = x;
        }
        // improvement
        let (mut changed, mut residual) = (false, 0.0f64);
        for &s in states {
            let s = s as usize;
            let (row, q) = greedy(model, v, s, policy[s]);
            changed |= row != policy[s];
            policy[s] = row;
            residual = crate::engine::max_nan(residual, (q - v[s]).abs());
        }
        if !changed {
            return Ok((it, residual));
        }
    }
    Err(Error::NotConverged {
        method: "hard policy iteration",
        iterations: settings.max_iterations,
        residual: f64::NAN,
        tolerance: settings.tolerance,
    })
}
