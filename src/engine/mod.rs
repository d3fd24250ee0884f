//! The numerical core every solver shares: soft and hard Bellman backups over the compiled
//! sparse rows, policy-evaluation systems (sparse LU, Krylov, sweeps on the compact policy
//! matrix, block-triangular solves by strongly connected components), the exact γ = 1 partition function, action elimination and the per-thread
//! replicated sweeps.

use crate::error::{Error, Result};

pub(crate) mod bellman;
pub(crate) mod block_triangular;
pub(crate) mod components;
pub(crate) mod divergence;
pub(crate) mod elimination;
pub mod evaluation;
pub(crate) mod krylov;
pub(crate) mod layered;
pub(crate) mod lu;
pub(crate) mod partition;
pub(crate) mod policy_matrix;
pub(crate) mod replicated;
pub(crate) mod sweeps;

/// `max(a, b)` that keeps a NaN of either (a comparison, not `f64::max`).
#[inline(always)]
pub(crate) fn max_nan(a: f64, b: f64) -> f64 {
    if b > a || b.is_nan() {
        b
    } else {
        a
    }
}

/// The error of a policy matrix whose entries do not fit 32-bit indices.
fn index_overflow() -> Error {
    Error::InvalidModel {
        what: "model size",
        reason: "policy matrix exceeds the 32-bit index range".into(),
    }
}

/// `Err(LinearSolve)` naming the first non-finite entry of a policy evaluation's solution.
fn check_finite(x: &[f64]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(s) => Err(Error::LinearSolve {
            reason: format!(
                "the policy-evaluation system is singular: V({s}) = {}",
                x[s]
            ),
        }),
    }
}
