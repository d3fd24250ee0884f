//! The partition-function route for deterministic models with γ = 1.
//!
//! When every row has a single successor `s' = σ(s,a)` and γ = 1, the soft Bellman equation is
//! linear in `Z(s) = e^{-β V(s)}`:
//!
//! $$Z(s) = \sum_{a} e^{-\beta c(s,a)} Z(\sigma(s,a)), \qquad Z(\delta) = 1 .$$
//!
//! With any reference values `h` (the hard optimum here) the scaled matrix
//! `K'(s,s') = Σ_{a: σ=s'} e^{-β (c(s,a) + h(s') - h(s))}` is similar to `K`, has entries in
//! `(0, 1]` and never overflows. A finite soft fixed point exists **iff** the spectral radius of
//! `K'` is below 1, i.e. iff `I - K'` is a nonsingular M-matrix, i.e. iff the solution of
//! `(I - K') x = 1` is positive. That is an exact divergence test (where value iteration can
//! only watch for drift), and `(I - K') Z' = e_δ` then gives the values directly:
//! `V = h - (1/β) log Z'`.

use crate::engine::divergence::divergence_cause;
use crate::engine::evaluation::PolicyEvaluator;
use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;

/// Whether every admissible row has exactly one successor.
pub(crate) fn is_deterministic(model: &CompiledModel) -> bool {
    (0..model.num_rows()).all(|r| model.entries(r).len() == 1)
}

/// The exact soft values of a deterministic γ = 1 model at `beta`, or
/// [`Error::Divergence`] when none exist. `h` are reference values (e.g. the hard optimum).
pub(crate) fn partition_values(
    model: &CompiledModel,
    evaluator: &mut PolicyEvaluator,
    beta: f64,
    h: &[f64],
) -> Result<Vec<f64>> {
    let n = model.num_states();
    let weights: Vec<f64> = (0..model.num_rows())
        .map(|r| {
            let s = model.row_state(r);
            let next = model.successor(model.entries(r).start);
            (-beta * (model.row_cost(r) + h[next] - h[s])).exp()
        })
        .collect();
    // a reference far from the fixed point gives weights ≫ 1 whose cancellation is unreliable
    if weights.iter().any(|w| !(*w <= 1e6)) {
        return Err(Error::LinearSolve {
            reason: "the reference values scale the partition function out of range".into(),
        });
    }
    evaluator.assemble(model, &weights)?;
    let diverges =
        |x: &[f64]| -> Option<usize> { (0..n).find(|&s| !(x[s] > 0.0 && x[s].is_finite())) };
    // M-matrix test: (I - K') x = 1 must have a positive solution
    let ones = vec![1.0; n];
    let mut x = ones.clone();
    let terminal: Vec<f64> = (0..n)
        .map(|s| if model.is_terminal(s) { 1.0 } else { 0.0 })
        .collect();
    let mut z = terminal.clone();
    let terminals = terminal.iter().sum::<f64>().sqrt();
    let solved = evaluator
        .solve(&ones, &mut x, false, 1e-13 * (n as f64).sqrt())
        .and_then(|_| evaluator.solve(&terminal, &mut z, false, 1e-13 * terminals));
    let bad = match solved {
        Ok(_) => diverges(&x).or_else(|| diverges(&z)),
        // an exactly singular I - K' has eigenvalue 1: ρ(K') ≥ 1. Only a direct solve says
        // "singular" reliably; a Krylov stall proves nothing.
        Err(_) if evaluator.is_direct() => Some(0),
        Err(e) => return Err(e),
    };
    if let Some(state) = bad {
        return Err(Error::Divergence {
            beta,
            state,
            value: f64::NEG_INFINITY,
            cause: divergence_cause(model),
        });
    }
    Ok((0..n).map(|s| h[s] - z[s].ln() / beta).collect())
}
