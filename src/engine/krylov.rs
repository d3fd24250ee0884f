//! Jacobi-preconditioned BiCGSTAB on the [`PolicyMatrix`] `A = I - M` (or its transpose),
//! warm-started, for the models whose sparse LU would fill in catastrophically (random
//! sparse graphs).
//!
//! Why this BiCGSTAB rather than faer's `matrix_free::bicgstab` (faer 0.24): faer's takes the
//! same right Jacobi preconditioner (a `DiagRef`) and the same operator (through its `LinOp`
//! trait), but it stops only on the ℓ2 norm of its recursive residual, while the soft solver
//! stops on `‖r‖_∞ ≤ tol`, whose error bound `tol / (1 - γ)` does not tighten with the number
//! of states; it has no breakdown test (at `ρ = 0` it takes zero steps until `max_iters`); and
//! it is written for blocks of right-hand sides (a `k × k` LU per step, separate vector passes
//! where this one fuses them). Run in its place with `‖r‖₂ ≤ tol` (which implies the ∞-norm
//! rule), the soft policy iteration of `cargo bench --bench engine -- solve --sizes=1e4,1e5`
//! needed more iterations at 10⁵ states (39, 67, 27, 34 against 34, 46, 27, 27 on the four
//! rows) and was not faster: 0.87, 1.40, 1.10, 1.50 s against 0.38, 0.48, 0.37, 0.55 s
//! in the quietest run (the two-core benchmark machine, 2026-12-17, load average 1–2 at the
//! start of the faer run and rising to 7 during it), within noise of each other in three
//! interleaved runs at a load of 12–14. Not taken: another stopping rule, more iterations.

use crate::engine::check_finite;
use crate::engine::policy_matrix::PolicyMatrix;
use crate::error::{Error, Result};

/// The norm a Krylov stopping rule is measured in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Norm {
    /// `‖r‖₂`.
    Euclidean,
    /// `‖r‖_∞`: with a sub-stochastic `P`, `‖V - V_exact‖_∞ ≤ ‖r‖_∞ / (1 - γ)`.
    Max,
}

impl Norm {
    fn of(self, v: &[f64]) -> f64 {
        match self {
            Norm::Euclidean => v.iter().map(|x| x * x).sum::<f64>().sqrt(),
            Norm::Max => v.iter().fold(0.0, |m: f64, x| m.max(x.abs())),
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Work vectors of [`bicgstab`].
#[derive(Default)]
pub(super) struct KrylovWork {
    r: Vec<f64>,
    r_hat: Vec<f64>,
    p: Vec<f64>,
    v: Vec<f64>,
    y: Vec<f64>,
    s: Vec<f64>,
    z: Vec<f64>,
    t: Vec<f64>,
    /// The iterate a [`bicgstab`] run started from, kept by [`krylov_solve`] in case the run
    /// ends worse.
    start: Vec<f64>,
    /// The Jacobi preconditioner `1 / (I - M)(s,s)`, set by [`krylov_solve`].
    d: Vec<f64>,
}

/// When [`bicgstab`] stops: recursive residual at most `tol` in `norm`, or `max_iters`; and
/// which restart this is (see [`shadow_residual`]).
#[derive(Debug, Clone, Copy)]
struct Stop {
    norm: Norm,
    tol: f64,
    max_iters: usize,
    restart: usize,
}

/// The shadow residual `r̂` of a BiCGSTAB run: the initial residual `r` on the first run; on a
/// restart `r̂_i = r_i + ‖r‖_∞ u_i`, `u_i ∈ [-1, 1)` a fixed pseudo-random sequence. With
/// `r̂ = r` alone, a restart can break down again at once: on the shift-like matrices of
/// deterministic hops (`A = I - N`, `N` nilpotent) the residuals move along the chains and
/// become orthogonal to `r̂` within a few steps (`ρ = (r̂, r) = 0`).
fn shadow_residual(r: &[f64], restart: usize, r_hat: &mut [f64]) {
    r_hat.copy_from_slice(r);
    if restart == 0 {
        return;
    }
    let scale = Norm::Max.of(r);
    for (i, h) in r_hat.iter_mut().enumerate() {
        // splitmix64 of (restart, i): a reproducible sequence, no state kept between solves
        let mut z = (((restart as u64) << 40) ^ i as u64).wrapping_add(0x9e37_79b9_7f4a_7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        let u = (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
        *h += scale * u;
    }
}

/// Right-Jacobi-preconditioned BiCGSTAB (van der Vorst 1992) for `A x = b`, `A = I - M` or its
/// transpose, from the initial guess in `x`, until `stop` or a breakdown, with the
/// preconditioner in `w.d`. Returns the iterations. Per iteration: two products with `A` and
/// three fused vector passes.
fn bicgstab(
    m: &PolicyMatrix,
    transpose: bool,
    b: &[f64],
    x: &mut [f64],
    stop: Stop,
    w: &mut KrylovWork,
) -> usize {
    let Stop {
        norm,
        tol,
        max_iters,
        restart,
    } = stop;
    let n = b.len();
    for buf in [
        &mut w.r,
        &mut w.r_hat,
        &mut w.p,
        &mut w.v,
        &mut w.y,
        &mut w.s,
        &mut w.z,
        &mut w.t,
    ] {
        buf.clear();
        buf.resize(n, 0.0);
    }
    let d = &w.d;
    m.apply(transpose, x, &mut w.t);
    for ((r, &bi), &ti) in w.r.iter_mut().zip(b).zip(&w.t) {
        *r = bi - ti;
    }
    if norm.of(&w.r) <= tol {
        return 0;
    }
    shadow_residual(&w.r, restart, &mut w.r_hat);
    let (mut rho_old, mut alpha, mut omega) = (1.0, 1.0, 1.0);
    let mut rho = dot(&w.r_hat, &w.r);
    let r_hat_norm = dot(&w.r_hat, &w.r_hat).sqrt();
    let start_norm = dot(&w.r, &w.r).sqrt();
    let mut r_norm = start_norm;
    for it in 1..=max_iters {
        // a (near-)breakdown, ρ = (r̂, r) ≈ 0 relative to the vectors, or a run-away
        // residual: stop, and let the caller restart from the best iterate
        let healthy = rho.abs() > BREAKDOWN * r_hat_norm * r_norm && r_norm <= RUNAWAY * start_norm;
        if !(healthy && rho.is_finite() && omega != 0.0) {
            return it - 1;
        }
        let beta = (rho / rho_old) * (alpha / omega);
        // p = r + β (p - ω v), y = D⁻¹ p
        let rv_pairs = w.r.iter().zip(&w.v).zip(d);
        for ((p, y), ((&r, &v), &di)) in w.p.iter_mut().zip(w.y.iter_mut()).zip(rv_pairs) {
            *p = r + beta * (*p - omega * v);
            *y = di * *p;
        }
        m.apply(transpose, &w.y, &mut w.v);
        let rv = dot(&w.r_hat, &w.v);
        if !(rv.abs() > 0.0 && rv.is_finite()) {
            return it - 1;
        }
        alpha = rho / rv;
        // s = r - α v, z = D⁻¹ s
        let rv_pairs = w.r.iter().zip(&w.v).zip(d);
        for ((s, z), ((&r, &v), &di)) in w.s.iter_mut().zip(w.z.iter_mut()).zip(rv_pairs) {
            *s = r - alpha * v;
            *z = di * *s;
        }
        if norm.of(&w.s) <= tol {
            x.iter_mut()
                .zip(&w.y)
                .for_each(|(xi, yi)| *xi += alpha * yi);
            return it;
        }
        m.apply(transpose, &w.z, &mut w.t);
        let (ts, tt) = (dot(&w.t, &w.s), dot(&w.t, &w.t));
        omega = if tt > 0.0 { ts / tt } else { 0.0 };
        // x += α y + ω z, r = s - ω t, and the next ρ = (r̂, r)
        let (mut next_rho, mut r_squared) = (0.0, 0.0);
        for (xi, (&y, &z)) in x.iter_mut().zip(w.y.iter().zip(&w.z)) {
            *xi += alpha * y + omega * z;
        }
        let st = w.s.iter().zip(&w.t).zip(&w.r_hat);
        for (r, ((&s, &t), &r_hat)) in w.r.iter_mut().zip(st) {
            *r = s - omega * t;
            next_rho += r_hat * *r;
            r_squared += *r * *r;
        }
        r_norm = r_squared.sqrt();
        if norm.of(&w.r) <= tol {
            return it;
        }
        (rho_old, rho) = (rho, next_rho);
    }
    max_iters
}

/// [`bicgstab`] stops at `|ρ| ≤ BREAKDOWN ‖r̂‖₂ ‖r‖₂` (the shadow residual has become
/// orthogonal to the residual: the Lanczos recurrence has broken down).
const BREAKDOWN: f64 = 1e-12;

/// [`bicgstab`] stops when its residual grows past `RUNAWAY` times its start.
const RUNAWAY: f64 = 1e6;

/// BiCGSTAB restarts (from the current iterate, with a fresh shadow residual,
/// [`shadow_residual`]) after a breakdown or when the true residual misses the target.
const KRYLOV_RESTARTS: usize = 4;

/// `‖b - A x‖` (or with `Aᵀ`) in `norm`, `t` as scratch; infinite if not finite.
fn residual_norm(
    m: &PolicyMatrix,
    transpose: bool,
    b: &[f64],
    x: &[f64],
    norm: Norm,
    t: &mut Vec<f64>,
) -> f64 {
    t.resize(b.len(), 0.0);
    m.apply(transpose, x, t);
    t.iter_mut().zip(b).for_each(|(t, &bi)| *t = bi - *t);
    let r = norm.of(t);
    if r.is_finite() {
        r
    } else {
        f64::INFINITY
    }
}

/// Solves `A x = b` (or `Aᵀ x = b`), `A = I - M`, to a *true* residual `‖b - A x‖ ≤ tol`
/// (or the rounding floor `1e-12 (‖x‖ + ‖b‖)`), restarting [`bicgstab`] if needed (from
/// the best iterate so far: a run that ends worse is undone); accepts `100 tol` after the
/// last restart. Returns the iterations.
pub(super) fn krylov_solve(
    m: &PolicyMatrix,
    work: &mut KrylovWork,
    transpose: bool,
    b: &[f64],
    x: &mut [f64],
    norm: Norm,
    tol: f64,
) -> Result<usize> {
    let max_iters = (20 * x.len().max(50)).min(100_000);
    m.inverse_diagonal(&mut work.d);
    let mut iterations = 0;
    let mut true_residual = residual_norm(m, transpose, b, x, norm, &mut work.t);
    for restart in 0..KRYLOV_RESTARTS {
        let stop = Stop {
            norm,
            tol,
            max_iters,
            restart,
        };
        work.start.clear();
        work.start.extend_from_slice(x);
        iterations += bicgstab(m, transpose, b, x, stop, work);
        // the recursive residual can drift from the true one after a near-breakdown
        let residual = residual_norm(m, transpose, b, x, norm, &mut work.t);
        if residual <= true_residual {
            true_residual = residual;
        } else {
            // a run that ended worse than it began (or not finite) is undone
            x.copy_from_slice(&work.start);
        }
        let floor = 1e-12 * (norm.of(x) + norm.of(b));
        if true_residual <= tol.max(floor) {
            return Ok(iterations);
        }
    }
    check_finite(x)?;
    if true_residual <= 100.0 * tol {
        return Ok(iterations);
    }
    Err(Error::LinearSolve {
        reason: format!("BiCGSTAB stagnated: true residual {true_residual:.3e} > {tol:.1e}"),
    })
}
