//! Helpers of the Hessian tests (docs/math.md §8): tolerances, random directions, and
//! finite differences of the adjoint gradient from fresh solves.

use parasdm::hessian::CurvatureRoute;
use parasdm::soft::LinearSolver;
use parasdm::{ParaSdm, SoftSettings, SoftSolver};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn settings(linear: LinearSolver) -> SoftSettings {
    SoftSettings::default()
        .tolerance(1e-12)
        .linear_solver(linear)
}

pub fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `‖a - b‖_∞ ≤ rel · max(‖a‖_∞, ‖b‖_∞)`.
pub fn assert_close(a: &[f64], b: &[f64], rel: f64, what: &str) {
    assert_close_at_scale(a, b, rel, 0.0, what);
}

/// [`assert_close`] relative to at least `scale` (for vectors that may vanish while the
/// products they are cut from do not).
pub fn assert_close_at_scale(a: &[f64], b: &[f64], rel: f64, scale: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = max_abs(a).max(max_abs(b)).max(scale);
    let diff = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(
        diff <= rel * scale,
        "{what}: max difference {diff:.3e} > {rel:.0e} × {scale:.3e}\n  {a:?}\n  {b:?}"
    );
}

pub fn random_vector(len: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..len).map(|_| 2.0 * rng.random::<f64>() - 1.0).collect()
}

/// `∂𝒱/∂θ` at θ, from a fresh solve (sparse LU).
pub fn gradient_at(model: &dyn ParaSdm, beta: f64, theta: &[f64]) -> Vec<f64> {
    let mut solver = SoftSolver::new(model, beta, settings(LinearSolver::SparseLu)).unwrap();
    let mut p = solver.model().parameters().clone();
    p.as_mut_slice().copy_from_slice(theta);
    solver.set_parameters(&p).unwrap();
    solver.solve().unwrap();
    solver.gradient().unwrap()
}

/// Fourth-order central differences of the adjoint gradient along `d` at the model's own
/// parameters: `(8[g(θ+hd) - g(θ-hd)] - [g(θ+2hd) - g(θ-2hd)]) / 12h` (error `O(h⁴)`).
pub fn fd_product(model: &dyn ParaSdm, beta: f64, d: &[f64], h: f64) -> Vec<f64> {
    let theta = model.parameters().as_slice().to_vec();
    let at = |t: f64| {
        let x: Vec<f64> = theta.iter().zip(d).map(|(a, b)| a + t * b).collect();
        gradient_at(model, beta, &x)
    };
    let (p1, m1, p2, m2) = (at(h), at(-h), at(2.0 * h), at(-2.0 * h));
    (0..d.len())
        .map(|i| (8.0 * (p1[i] - m1[i]) - (p2[i] - m2[i])) / (12.0 * h))
        .collect()
}

/// `model` without its [`ParaSdm::transition_hessian_row`]: the engine takes central
/// differences of the row gradient instead (every other method forwarded).
pub struct WithoutRowCurvature<'a>(pub &'a dyn ParaSdm);

impl ParaSdm for WithoutRowCurvature<'_> {
    parasdm::forward_para_sdm!(0, except transition_hessian_row);
}

/// `(∇²𝒱) d` for each direction at the model's own parameters and β, and the curvature route
/// of the last product.
pub fn products(
    model: &dyn ParaSdm,
    beta: f64,
    directions: &[&[f64]],
) -> (Vec<Vec<f64>>, CurvatureRoute) {
    let mut solver = SoftSolver::new(model, beta, settings(LinearSolver::SparseLu)).unwrap();
    solver.solve().unwrap();
    let mut hessian = solver.hessian().unwrap();
    let out = directions
        .iter()
        .map(|d| hessian.product(d).unwrap())
        .collect();
    (out, hessian.curvature_route())
}
