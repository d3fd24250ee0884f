//! Policy evaluation of a deterministic policy by sweeps of its operator
//! `x ← c_σ + M x` on the [`PolicyMatrix`] `M = γ P_σ`, each followed by a one-dimensional
//! coarse correction: Jacobi sweeps, parallel over states with a copy of the iterate per
//! thread (the `replicated` module), or serial Gauss–Seidel sweeps. Hard policy iteration
//! evaluates its policies this way instead of by a Krylov solve.

use crate::engine::max_nan;
use crate::engine::policy_matrix::{dot_entries, PolicyMatrix, CHUNK};

impl PolicyMatrix {
    /// Adds the column-weight changes of the rows rewritten since the last Gauss–Seidel
    /// evaluation, chunk by chunk in order.
    fn apply_upper_delta(&mut self) {
        for deltas in &mut self.upper_delta {
            for &(j, dw) in deltas.iter() {
                self.upper_mass[j as usize] += dw;
            }
            deltas.clear();
        }
    }

    /// Solves `(I - M) x = c_σ` for the deterministic policy last assembled by
    /// sweeps `y = c + M x` of the policy operator, each followed by a one-dimensional coarse
    /// correction along `u`, the indicator of the non-terminal states:
    ///
    /// $$x \leftarrow c + M(x + \alpha u) = y + \alpha q,\qquad q = M u,\quad
    /// \alpha = \frac{u^\top r}{u^\top (I - M) u},\quad r = y - x,$$
    ///
    /// the Galerkin step that zeroes `uᵀ` of the residual. On random sparse models `M = γP_σ`
    /// has one eigenvalue near γ with an almost constant eigenvector and the others in a disk
    /// of radius well below γ: plain sweeps contract at γ, corrected ones at about that radius
    /// (a Krylov method cannot beat a disk either, and costs two products and several vector
    /// passes per step). Should the residual grow, the correction is switched off for the
    /// rest of the call, leaving the plain sweep, a γ-contraction in `‖·‖_∞`; `deflate =
    /// false` switches it off from the start (modified policy iteration's plain sweeps).
    ///
    /// Starts from `x`; stops when `‖y - x‖_∞ ≤ target` (then `x ← y`, whose residual is at
    /// most `γ ‖y - x‖_∞`) or after `max_sweeps` (at least one). Returns the sweeps and the
    /// last `‖y - x‖_∞`.
    pub fn evaluate_by_sweeps(
        &mut self,
        x: &mut Vec<f64>,
        target: f64,
        max_sweeps: usize,
        deflate: bool,
    ) -> (usize, f64) {
        let n = self.dim();
        assert!(self.cost.len() == n && x.len() == n);
        let Self {
            row_ptr,
            col,
            val,
            cost: c,
            coarse,
            coarse_norm,
            sweeps,
            parallel,
            ..
        } = self;
        let (mut deflate, mut last) = (deflate && *coarse_norm > 0.0, f64::INFINITY);
        // x of the sweep: the caller's at the first, then y + α q of the last one's y
        let mut alpha = None;
        let mut sweep = 0;
        let residual = loop {
            sweep += 1;
            let x0 = &*x;
            let refresh = |y: &[f64], x: &mut [f64]| match alpha {
                None => x.copy_from_slice(x0),
                Some(alpha) => {
                    for ((xs, &ys), &qs) in x.iter_mut().zip(y).zip(coarse.iter()) {
                        *xs = ys + alpha * qs;
                    }
                }
            };
            // y = c + M x, with max |r| and Σ_u r
            let kernel = |lo: usize, x: &[f64], out: &mut [f64]| -> (f64, f64) {
                let hi = lo + out.len();
                let (mut worst, mut sum) = (0.0f64, 0.0);
                let rows = row_ptr[lo..=hi].windows(2).zip(&c[lo..hi]).zip(&x[lo..hi]);
                for (yi, ((k, &cs), &xs)) in out.iter_mut().zip(rows) {
                    let (k0, k1) = (k[0] as usize, k[1] as usize);
                    *yi = cs + dot_entries(&val[k0..k1], &col[k0..k1], x);
                    let r = *yi - xs;
                    worst = max_nan(worst, r.abs());
                    if k1 > k0 {
                        sum += r;
                    }
                }
                (worst, sum)
            };
            let (worst, sum) = sweeps
                .sweep(n, CHUNK, *parallel, refresh, kernel)
                .into_iter()
                .fold((0.0, 0.0), |(w, t), (pw, ps)| (max_nan(w, pw), t + ps));
            if worst <= target || sweep >= max_sweeps || !worst.is_finite() {
                sweeps.take_last_output(x);
                break worst;
            }
            deflate &= worst <= last;
            last = worst;
            alpha = Some(if deflate { sum / *coarse_norm } else { 0.0 });
        };
        (sweep, residual)
    }

    /// Solves `(I - M) x = c_σ` for the deterministic policy last assembled by Gauss–Seidel
    /// sweeps in state order, `x(s) ← c(s) + Σ_j M(s,j) x(j)` with the values already
    /// updated, each followed by the coarse correction `x ← x + α u`,
    /// `α = uᵀ r / uᵀ (I - M) u`, that zeroes `uᵀ` of the residual (as in
    /// [`evaluate_by_sweeps`](Self::evaluate_by_sweeps), and switched off the same way should
    /// the change grow, except in the sweep right after the first correction, which spreads
    /// it). After a sweep that changed `x` by `d` the residual is
    /// `r(s) = Σ_{j ≥ s} M(s,j) d(j)`, so `uᵀ r = Σ_j w(j) d(j)` with the column weights
    /// `w(j) = Σ_{s ≤ j} M(s,j)`, and `‖r‖_∞ ≤ γ ‖d‖_∞`. Serial: on random sparse models a
    /// sweep contracts by about 0.38 against 0.52 for the deflated Jacobi sweep.
    ///
    /// Starts from `x`; stops when `‖d‖_∞ ≤ target` or after `max_sweeps` (at least one).
    /// Returns the sweeps and the last `‖d‖_∞`.
    pub fn evaluate_by_gauss_seidel(
        &mut self,
        x: &mut [f64],
        target: f64,
        max_sweeps: usize,
    ) -> (usize, f64) {
        let n = self.dim();
        assert!(self.cost.len() == n && x.len() == n);
        let rebuild = self.upper_mass.len() != n;
        if rebuild {
            self.upper_mass.resize(n, 0.0);
        } else {
            self.apply_upper_delta();
        }
        let Self {
            row_ptr,
            col,
            val,
            cost,
            coarse_norm,
            upper_mass,
            ..
        } = self;
        // the weights are complete at `j` once rows `0..=j` are in: built during the first sweep
        let mut rebuild = rebuild;
        let (mut deflate, mut last) = (*coarse_norm > 0.0, f64::INFINITY);
        let mut sweep = 0;
        loop {
            sweep += 1;
            let (mut worst, mut u_r) = (0.0f64, 0.0);
            for s in 0..n {
                let k = row_ptr[s] as usize..row_ptr[s + 1] as usize;
                let (col, val) = (&col[k.clone()], &val[k]);
                if rebuild {
                    for (&j, &m) in col.iter().zip(val).filter(|&(&j, _)| j as usize >= s) {
                        upper_mass[j as usize] += m;
                    }
                }
                let new = cost[s] + dot_entries(val, col, x);
                let d = new - x[s];
                x[s] = new;
                worst = max_nan(worst, d.abs());
                u_r += upper_mass[s] * d;
            }
            rebuild = false;
            if worst <= target || sweep >= max_sweeps || !worst.is_finite() {
                return (sweep, worst);
            }
            // the sweep after the first correction carries it to the neighbours: not compared
            deflate &= sweep == 2 || worst <= last;
            last = worst;
            if deflate {
                let alpha = u_r / *coarse_norm;
                for (s, xs) in x.iter_mut().enumerate() {
                    if row_ptr[s + 1] > row_ptr[s] {
                        *xs += alpha;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::evaluation::{LinearSolver, PolicyEvaluator};
    use crate::engine::policy_matrix::tests::policy_rows;
    use crate::model::compiled::CompiledModel;
    use crate::models::random::{RandomModel, RandomModelSpec};

    /// `‖c_σ + M x - x‖_∞` of the deterministic policy assembled in `m`.
    fn residual(m: &PolicyMatrix, x: &[f64]) -> f64 {
        (0..x.len())
            .map(|s| (m.cost[s] + m.row_dot(s, x) - x[s]).abs())
            .fold(0.0, f64::max)
    }

    /// The parallel deflated Jacobi sweeps (a copy of the iterate per thread) give, on any
    /// number of threads, exactly the serial sweeps, whose residual `(I - M) x - c`, computed
    /// apart, is within the certified `γ ‖y - x‖_∞`.
    #[test]
    fn parallel_jacobi_sweeps_repeat_the_serial_ones_on_any_number_of_threads() {
        let random = RandomModel::new(RandomModelSpec {
            states: 3 * CHUNK + 100,
            terminal_states: 1,
            discount: 0.95,
            seed: 5,
            ..Default::default()
        });
        let model = CompiledModel::new(&random).unwrap();
        let n = model.num_states();
        let rows = policy_rows(&model, |r| r.end - 1);
        let solve = |parallel: bool, threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build();
            pool.unwrap().install(|| {
                let model = CompiledModel::new(&random).unwrap();
                let mut m = PolicyMatrix::new(parallel);
                m.assemble_deterministic(&model, &rows).unwrap();
                let mut x = vec![0.0; n];
                // a coarse first evaluation, then on to 1e-11 from where it got
                let first = m.evaluate_by_sweeps(&mut x, 1e-2, 500, true);
                let second = m.evaluate_by_sweeps(&mut x, 1e-11, 500, true);
                let r = residual(&m, &x);
                (first, second, x, r)
            })
        };
        let serial = solve(false, 1);
        assert!(serial.1 .1 <= 1e-11 && serial.1 .0 < 500);
        assert!(serial.3 <= model.gamma() * 1e-11 * (1.0 + 1e-9) + 1e-13);
        for threads in [2, 3] {
            assert_eq!(solve(true, threads), serial, "{threads} threads");
        }
    }

    /// Deflated Gauss–Seidel sweeps reach the policy's values (by the sparse LU) and their
    /// stopping rule certifies the true residual, `‖r‖_∞ ≤ γ ‖d‖_∞`; they need fewer sweeps
    /// than the deflated Jacobi sweeps (which they would not, were the coarse correction off).
    #[test]
    fn gauss_seidel_reaches_the_policy_values_and_certifies_its_residual() {
        for seed in 0..3 {
            let random = RandomModel::new(RandomModelSpec {
                states: 2000,
                terminal_states: 1,
                discount: 0.95,
                seed,
                ..Default::default()
            });
            let model = CompiledModel::new(&random).unwrap();
            let n = model.num_states();
            let rows = policy_rows(&model, |r| r.start + r.len() / 2);
            let mut m = PolicyMatrix::new(false);
            m.assemble_deterministic(&model, &rows).unwrap();
            let mut lu = PolicyEvaluator::new(&model, LinearSolver::SparseLu).unwrap();
            lu.assemble_deterministic(&model, &rows).unwrap();
            let mut exact = vec![0.0; n];
            lu.solve_max_norm(&m.cost.clone(), &mut exact, 1e-14)
                .unwrap();
            for target in [1e-3, 1e-6, 1e-11] {
                let mut x = vec![0.0; n];
                let (sweeps, change) = m.evaluate_by_gauss_seidel(&mut x, target, 500);
                assert!(change <= target && sweeps < 500);
                assert!(residual(&m, &x) <= model.gamma() * change * (1.0 + 1e-9) + 1e-13);
                let mut y = vec![0.0; n];
                let (jacobi, _) = m.evaluate_by_sweeps(&mut y, target, 500, true);
                assert!(
                    sweeps < jacobi,
                    "seed {seed}: {sweeps} vs {jacobi} sweeps to {target:e}"
                );
            }
            let mut x = vec![0.0; n];
            m.evaluate_by_gauss_seidel(&mut x, 1e-13, 500);
            let d = x
                .iter()
                .zip(&exact)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(d <= 1e-10, "seed {seed}: {d:e}");
        }
    }
}
