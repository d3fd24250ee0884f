//! The Lyapunov feedback law `u(F)` (docs/math.md §4, the paper's eq. `Control_choice1`).
//!
//! With `F = ∂𝒱/∂θ₂` (manipulable blocks), `G = ∂𝒱/∂θ₁` (prescribed blocks), the prescribed
//! velocities `κ = θ̇₁` and `α = Gᵀκ`, the law
//!
//! $$u(F) = -\Big[K_0 + \frac{\alpha + \sqrt{\alpha^2 + (F^\top F)^2}}{F^\top F}\Big] F,
//!   \qquad u(0) = 0,$$
//!
//! gives `d𝒱/dt = α + Fᵀu = -K₀ FᵀF - sqrt(α² + (FᵀF)²) ≤ -|α|`. For α < 0 the bracket is
//! evaluated as `K₀ + FᵀF / (sqrt(α² + (FᵀF)²) - α)` (the same number, without cancellation),
//! which also shows `‖u‖ ≤ (1 + K₀)‖F‖` there. For α > 0 and `F → 0`, `‖u‖ ≈ 2α/‖F‖` grows
//! without bound: the simulator watches for it.

/// `u(F)` written into `u`; returns the predicted `d𝒱/dt`.
///
/// ```
/// let (f, mut u) = ([3.0, 4.0], [0.0; 2]);
/// let rate = parasdm::dynamics::law::feedback(&f, -2.0, 1.0, &mut u);
/// // d𝒱/dt = α + Fᵀu = -K₀ FᵀF - sqrt(α² + (FᵀF)²)
/// assert!((rate - (-25.0 - (4.0f64 + 625.0).sqrt())).abs() < 1e-12);
/// assert!((-2.0 + 3.0 * u[0] + 4.0 * u[1] - rate).abs() < 1e-12);
/// ```
pub fn feedback(f: &[f64], alpha: f64, k0: f64, u: &mut [f64]) -> f64 {
    debug_assert_eq!(f.len(), u.len());
    let q: f64 = f.iter().map(|x| x * x).sum();
    if q == 0.0 {
        u.iter_mut().for_each(|x| *x = 0.0);
        return alpha;
    }
    let root = alpha.hypot(q);
    let gain = if alpha < 0.0 {
        k0 + q / (root - alpha)
    } else {
        k0 + (alpha + root) / q
    };
    for (ui, fi) in u.iter_mut().zip(f) {
        *ui = -gain * fi;
    }
    -k0 * q - root
}
