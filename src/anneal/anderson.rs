//! Anderson acceleration of the centroid rounds' fixed point `θ = T(θ)` (docs/math.md §6):
//! from the last `m` iterates `x_i` and residuals `f_i = T(x_i) - x_i`, the next trial is
//!
//! $$x_{k+1} = x_k + f_k - (\Delta X + \Delta F)\,\gamma, \qquad
//!   \gamma = \arg\min_\gamma \lVert f_k - \Delta F\,\gamma\rVert_2,$$
//!
//! `ΔX`, `ΔF` the differences of consecutive iterates and residuals (Walker & Ni, SIAM J.
//! Numer. Anal. 2011). The least-squares problem is solved by its normal equations, with a
//! relative ridge of [`RIDGE`] on the diagonal (the columns are nearly parallel when the
//! rounds crawl along one direction).

use faer::linalg::solvers::SolveCore;
use faer::{Conj, Mat, MatMut};
use std::collections::VecDeque;

/// Ridge `λ = RIDGE · trace(ΔFᵀΔF) / m` added to the normal equations' diagonal.
const RIDGE: f64 = 1e-10;

/// The history of one run of rounds (see the module docs).
#[derive(Debug, Default)]
pub(super) struct Anderson {
    depth: usize,
    dx: VecDeque<Vec<f64>>,
    df: VecDeque<Vec<f64>>,
    last: Option<(Vec<f64>, Vec<f64>)>,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl Anderson {
    /// An empty history keeping at most `depth` differences (0: every trial is `x + f`).
    pub(super) fn new(depth: usize) -> Self {
        Self {
            depth,
            ..Self::default()
        }
    }

    /// Forgets the differences (after a trial that was not kept); the next
    /// [`trial`](Self::trial) differences against `(x, f)`.
    pub(super) fn restart(&mut self, x: &[f64], f: &[f64]) {
        self.dx.clear();
        self.df.clear();
        self.last = Some((x.to_vec(), f.to_vec()));
    }

    /// The next trial from the iterate `x` and its residual `f = T(x) - x`, or `None` where
    /// it is the plain step `x + f` (no history yet, or a singular least-squares problem).
    pub(super) fn trial(&mut self, x: &[f64], f: &[f64]) -> Option<Vec<f64>> {
        self.record(x, f);
        self.extrapolate(x, f)
    }

    /// Adds the iterate `x` and its residual `f` to the history without a trial (a round
    /// that takes the plain step anyway).
    pub(super) fn record(&mut self, x: &[f64], f: &[f64]) {
        if let Some((xp, fp)) = self.last.take() {
            if self.depth > 0 {
                self.dx
                    .push_back(x.iter().zip(&xp).map(|(a, b)| a - b).collect());
                self.df
                    .push_back(f.iter().zip(&fp).map(|(a, b)| a - b).collect());
                if self.dx.len() > self.depth {
                    self.dx.pop_front();
                    self.df.pop_front();
                }
            }
        }
        self.last = Some((x.to_vec(), f.to_vec()));
    }

    /// The Anderson step from `(x, f)`, the last pair recorded, and the history.
    fn extrapolate(&self, x: &[f64], f: &[f64]) -> Option<Vec<f64>> {
        let m = self.df.len();
        if m == 0 {
            return None;
        }
        let mut gram = Mat::<f64>::from_fn(m, m, |i, j| dot(&self.df[i], &self.df[j]));
        let trace: f64 = (0..m).map(|i| gram[(i, i)]).sum();
        if !(trace > 0.0 && trace.is_finite()) {
            return None;
        }
        for i in 0..m {
            gram[(i, i)] += RIDGE * trace / m as f64;
        }
        let mut gamma: Vec<f64> = self.df.iter().map(|d| dot(d, f)).collect();
        gram.partial_piv_lu().solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(&mut gamma, m, 1),
        );
        if !gamma.iter().all(|g| g.is_finite()) {
            return None;
        }
        let mut next: Vec<f64> = x.iter().zip(f).map(|(a, b)| a + b).collect();
        for ((g, dx), df) in gamma.iter().zip(&self.dx).zip(&self.df) {
            for ((n, a), b) in next.iter_mut().zip(dx).zip(df) {
                *n -= g * (a + b);
            }
        }
        Some(next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a linear map `T(x) = A x + b` Anderson with depth ≥ n is GMRES: the fixed point,
    /// checked against the closed form `(I - A)⁻¹ b`, after n + 1 trials, where the plain
    /// iteration (rate 0.9) is still far off.
    #[test]
    fn anderson_solves_a_linear_fixed_point_in_n_plus_one_steps() {
        let a = [[0.9, 0.05, 0.0], [0.0, 0.5, 0.1], [0.02, 0.0, -0.3]];
        let b = [1.0, -2.0, 0.5];
        let map = |x: &[f64]| -> Vec<f64> {
            (0..3)
                .map(|i| (0..3).map(|j| a[i][j] * x[j]).sum::<f64>() + b[i])
                .collect()
        };
        // (I - A) x = b by Cramer's rule
        let m: Vec<Vec<f64>> = (0..3)
            .map(|i| {
                (0..3)
                    .map(|j| f64::from(u8::from(i == j)) - a[i][j])
                    .collect()
            })
            .collect();
        let det = |m: &[Vec<f64>]| {
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        };
        let exact: Vec<f64> = (0..3)
            .map(|k| {
                let mut mk = m.clone();
                for (row, bi) in mk.iter_mut().zip(&b) {
                    row[k] = *bi;
                }
                det(&mk) / det(&m)
            })
            .collect();
        let mut anderson = Anderson::new(5);
        let (mut x, mut plain) = (vec![0.0; 3], vec![0.0; 3]);
        for _ in 0..5 {
            let f: Vec<f64> = map(&x).iter().zip(&x).map(|(t, v)| t - v).collect();
            x = anderson
                .trial(&x, &f)
                .unwrap_or_else(|| x.iter().zip(&f).map(|(v, d)| v + d).collect());
            plain = map(&plain);
        }
        let error = |y: &[f64]| {
            y.iter()
                .zip(&exact)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f64::max)
        };
        assert!(error(&x) < 1e-8, "Anderson error {:e}", error(&x));
        assert!(error(&plain) > 1e-2, "plain error {:e}", error(&plain));
        // depth 0: the plain step
        let mut none = Anderson::new(0);
        assert!(none.trial(&[1.0], &[1.0]).is_none());
        assert!(none.trial(&[2.0], &[0.5]).is_none());
    }
}
