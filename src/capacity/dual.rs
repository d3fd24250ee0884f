//! The fast route: projected Newton on the concave dual of the constrained-policy program.
//!
//! In units of `τ = γ/β`, with shifted costs `a(s,a) = (Λ(s,a) - min_a Λ(s,·))/τ` and scaled
//! prices `u = λ/τ` (per normalised row), the dual function is
//!
//! $$\varphi(u) = -\sum_s \log \sum_a e^{-a(s,a) - (\tilde G^\top u)(s,a)} - u^\top \tilde h,
//! \qquad \nabla\varphi = \tilde G\mu(u) - \tilde h,\qquad
//! \nabla^2\varphi = -\tilde G\,\mathrm{diag}_s(\mathrm{diag}\,\mu_s - \mu_s\mu_s^\top)\,\tilde G^\top,$$
//!
//! maximised over `u ≥ 0`. Each step solves the Newton system on the free set
//! `{j : u_j > 0 or ∇_jφ > 0}`, projects onto `u ≥ 0` and backtracks (Armijo); the log-sum-exp
//! is taken with the per-state minimum subtracted.

use super::constraints::ConstraintMatrix;
use crate::error::{Error, Result};
use faer::linalg::solvers::Solve;
use faer::{ColMut, MatRef, Side};

/// Relative Gibbs weights below `e^-50` are taken as 0 in [`evaluate`].
const NEGLIGIBLE_EXPONENT: f64 = 50.0;
/// Rows with `μ` below this are left out of the Hessian.
const NEGLIGIBLE_PROBABILITY: f64 = 1e-14;
/// Armijo constant.
const ARMIJO: f64 = 1e-4;
/// Backtracking factor.
const BACKTRACK: f64 = 0.25;
/// Relative rounding allowance on `φ` when accepting a contracting full Newton step.
const ROUNDING: f64 = 1e-11;
/// Backtracking trials per direction.
const MAX_TRIALS: usize = 60;

/// Work buffers of the dual Newton method.
#[derive(Debug, Clone, Default)]
pub(crate) struct DualWork {
    grad: Vec<f64>,
    trial_grad: Vec<f64>,
    trial_u: Vec<f64>,
    trial_log_mu: Vec<f64>,
    mu: Vec<f64>,
    trial_mu: Vec<f64>,
    hess: Vec<f64>,
    chol: Vec<f64>,
    free: Vec<usize>,
    dir: Vec<f64>,
    acc: Vec<f64>,
    touched: Vec<usize>,
    seen: Vec<bool>,
}

/// What a dual solve reports.
#[derive(Debug, Clone, Copy)]
pub(crate) struct DualStats {
    pub iterations: usize,
}

/// `φ(u)`; fills `log_mu` and `mu` (local rows) and `grad = G̃μ - h̃`.
pub(crate) fn evaluate(
    cm: &ConstraintMatrix,
    a: &[f64],
    u: &[f64],
    log_mu: &mut [f64],
    mu: &mut [f64],
    grad: &mut [f64],
) -> f64 {
    let mut phi = 0.0;
    for (j, g) in grad.iter_mut().enumerate() {
        *g = -cm.rhs[j];
        phi -= u[j] * cm.rhs[j];
    }
    for i in 0..cm.num_states() {
        let rows = cm.state_ptr[i]..cm.state_ptr[i + 1];
        let mut m = f64::INFINITY;
        for l in rows.clone() {
            let e = a[l] + cm.row_entries(l).map(|(j, g)| g * u[j]).sum::<f64>();
            log_mu[l] = e;
            m = m.min(e);
        }
        let mut z = 0.0;
        for l in rows.clone() {
            // below e^-50 relative to the largest weight a term cannot change z (≥ 1) in
            // double precision; skip its exp (log μ stays exact)
            let x = m - log_mu[l];
            let w = if x < -NEGLIGIBLE_EXPONENT {
                0.0
            } else {
                x.exp()
            };
            mu[l] = w;
            z += w;
        }
        let lz = z.ln();
        phi += m - lz;
        for l in rows {
            log_mu[l] = m - log_mu[l] - lz;
            let p = mu[l] / z;
            mu[l] = p;
            for (j, g) in cm.row_entries(l) {
                grad[j] += p * g;
            }
        }
    }
    phi
}

/// KKT residual: violation where `u_j = 0`, `|∇_j φ|` where `u_j > 0`, relative to `1 + |h̃_j|`.
pub(crate) fn kkt_residual(cm: &ConstraintMatrix, u: &[f64], grad: &[f64]) -> f64 {
    u.iter()
        .zip(grad)
        .zip(&cm.rhs)
        .map(|((&uj, &g), h)| {
            let r = if uj > 0.0 { g.abs() } else { g.max(0.0) };
            r / (1.0 + h.abs())
        })
        .fold(0.0, f64::max)
}

/// `-∇²φ` (dense `J × J`, row-major) at the policy `mu`.
fn hessian(cm: &ConstraintMatrix, mu: &[f64], work: &mut DualWork) {
    let nc = cm.num_constraints();
    work.hess.clear();
    work.hess.resize(nc * nc, 0.0);
    work.acc.clear();
    work.acc.resize(nc, 0.0);
    work.seen.clear();
    work.seen.resize(nc, false);
    for i in 0..cm.num_states() {
        work.touched.clear();
        let rows = cm.state_ptr[i]..cm.state_ptr[i + 1];
        for (l, &p) in rows.clone().zip(&mu[rows]) {
            // rows this unlikely cannot move the Newton direction
            if p < NEGLIGIBLE_PROBABILITY {
                continue;
            }
            for (j, g) in cm.row_entries(l) {
                if !work.seen[j] {
                    work.seen[j] = true;
                    work.touched.push(j);
                }
                let pg = p * g;
                work.acc[j] += pg;
                for (k, h) in cm.row_entries(l) {
                    work.hess[j * nc + k] += pg * h;
                }
            }
        }
        for &j in &work.touched {
            let aj = work.acc[j];
            for &k in &work.touched {
                work.hess[j * nc + k] -= aj * work.acc[k];
            }
        }
        for &j in &work.touched {
            work.acc[j] = 0.0;
            work.seen[j] = false;
        }
    }
}

/// Solves `a x = b` for the symmetric `n × n` matrix `a` (row-major, its lower triangle
/// read) by faer's Cholesky factorization `a = L Lᵀ`, `x` into `b`; `false` if `a` is not
/// numerically positive definite (a pivot that is not positive and finite).
fn cholesky_solve(a: &[f64], n: usize, b: &mut [f64]) -> bool {
    match MatRef::from_row_major_slice(a, n, n).llt(Side::Lower) {
        Ok(llt) => {
            llt.solve_in_place(ColMut::from_slice_mut(b));
            true
        }
        Err(_) => false,
    }
}

/// Maximises `φ` over `u ≥ 0` from the warm start in `u`; on success `log_mu` holds the
/// optimal log-policy of the local rows.
pub(crate) fn solve(
    cm: &ConstraintMatrix,
    a: &[f64],
    u: &mut [f64],
    log_mu: &mut [f64],
    tolerance: f64,
    max_iterations: usize,
    work: &mut DualWork,
) -> Result<DualStats> {
    let nc = cm.num_constraints();
    work.grad.resize(nc, 0.0);
    work.trial_grad.resize(nc, 0.0);
    work.trial_u.resize(nc, 0.0);
    work.trial_log_mu.resize(log_mu.len(), 0.0);
    work.mu.resize(log_mu.len(), 0.0);
    work.trial_mu.resize(log_mu.len(), 0.0);
    u.iter_mut().for_each(|x| {
        if !(*x > 0.0 && x.is_finite()) {
            *x = 0.0
        }
    });
    let mut phi = evaluate(cm, a, u, log_mu, &mut work.mu, &mut work.grad);
    let mut residual = kkt_residual(cm, u, &work.grad);
    let mut iterations = 0;
    for it in 0..=max_iterations {
        iterations = it;
        if residual <= tolerance {
            return Ok(DualStats { iterations: it });
        }
        if it == max_iterations {
            break;
        }
        let mu = std::mem::take(&mut work.mu);
        hessian(cm, &mu, work);
        work.mu = mu;
        work.free.clear();
        work.free
            .extend((0..nc).filter(|&j| u[j] > 0.0 || work.grad[j] > 0.0));
        let nf = work.free.len();
        let max_diag = work
            .free
            .iter()
            .map(|&j| work.hess[j * nc + j])
            .fold(0.0, f64::max);
        // Newton direction (regularised until the factorisation succeeds), then a
        // diagonally scaled gradient direction if the Newton line search fails
        let mut accepted = false;
        for attempt in 0..2 {
            let mut delta = 1e-12 * (1.0 + max_diag);
            loop {
                work.chol.clear();
                for &j in &work.free {
                    for &k in &work.free {
                        let h = if attempt == 0 || j == k {
                            work.hess[j * nc + k]
                        } else {
                            0.0
                        };
                        work.chol.push(h + if j == k { delta } else { 0.0 });
                    }
                }
                work.dir.clear();
                work.dir.extend(work.free.iter().map(|&j| work.grad[j]));
                if cholesky_solve(&work.chol, nf, &mut work.dir) {
                    break;
                }
                delta *= 100.0;
                if delta > 1e6 * (1.0 + max_diag) {
                    work.dir.clear();
                    work.dir.extend(work.free.iter().map(|&j| work.grad[j]));
                    break;
                }
            }
            let mut alpha = 1.0;
            for _ in 0..MAX_TRIALS {
                work.trial_u.copy_from_slice(u);
                let mut gain = 0.0;
                for (i, &j) in work.free.iter().enumerate() {
                    let x = (u[j] + alpha * work.dir[i]).max(0.0);
                    gain += work.grad[j] * (x - u[j]);
                    work.trial_u[j] = x;
                }
                let trial_phi = evaluate(
                    cm,
                    a,
                    &work.trial_u,
                    &mut work.trial_log_mu,
                    &mut work.trial_mu,
                    &mut work.trial_grad,
                );
                let trial_residual = kkt_residual(cm, &work.trial_u, &work.trial_grad);
                let sufficient = trial_phi >= phi + ARMIJO * gain && gain > 0.0;
                // near the optimum the increase of φ drowns in rounding: accept a full step
                // that halves the KKT residual without lowering φ beyond rounding
                let contracting = alpha == 1.0
                    && trial_residual <= 0.5 * residual
                    && trial_phi >= phi - ROUNDING * (1.0 + phi.abs());
                if trial_phi.is_finite() && (sufficient || contracting) {
                    u.copy_from_slice(&work.trial_u);
                    log_mu.copy_from_slice(&work.trial_log_mu);
                    std::mem::swap(&mut work.mu, &mut work.trial_mu);
                    work.grad.copy_from_slice(&work.trial_grad);
                    phi = trial_phi;
                    residual = trial_residual;
                    accepted = true;
                    break;
                }
                alpha *= BACKTRACK;
            }
            if accepted {
                break;
            }
        }
        if !accepted {
            break;
        }
    }
    Err(Error::DualNotConverged {
        iterations,
        residual,
        tolerance,
    })
}

/// Largest shifted cost of the first stage of [`solve_annealed`].
const START_RANGE: f64 = 30.0;
/// Temperature ratio between stages of [`solve_annealed`].
const STAGE_FACTOR: f64 = 10.0;
/// KKT tolerance of the intermediate stages.
const STAGE_TOLERANCE: f64 = 1e-3;

/// [`solve`] by continuation in the temperature (ε-scaling): at large β a cold start sits
/// on the almost piecewise-linear part of `φ`, where Newton steps are poor. The stages solve
/// at `τ f` with `f` falling geometrically to 1 (shifted costs `a/f`, prices `u` rescaled
/// by the ratio of consecutive `f` so that `λ` is carried over), the last to `tolerance`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn solve_annealed(
    cm: &ConstraintMatrix,
    a: &[f64],
    u: &mut [f64],
    log_mu: &mut [f64],
    tolerance: f64,
    max_iterations: usize,
    work: &mut DualWork,
    scaled: &mut Vec<f64>,
) -> Result<DualStats> {
    let a_max = a.iter().copied().fold(0.0, f64::max);
    let mut f = (a_max / START_RANGE).max(1.0);
    let mut iterations = 0;
    while f > 1.0 {
        scaled.clear();
        scaled.extend(a.iter().map(|x| x / f));
        let stage = solve(
            cm,
            scaled,
            u,
            log_mu,
            STAGE_TOLERANCE.max(tolerance),
            max_iterations,
            work,
        )?;
        iterations += stage.iterations;
        let next = (f / STAGE_FACTOR).max(1.0);
        u.iter_mut().for_each(|x| *x *= f / next);
        f = next;
    }
    let last = solve(cm, a, u, log_mu, tolerance, max_iterations, work)?;
    Ok(DualStats {
        iterations: iterations + last.iterations,
    })
}
