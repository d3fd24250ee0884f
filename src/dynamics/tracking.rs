//! The prediction–correction tracking law (docs/math.md §8).
//!
//! With `F = ∂𝒱/∂θ₂`, `H = ∂²𝒱/∂θ₂²`, `M = ∂²𝒱/∂θ₂∂θ₁` and the prescribed velocities κ,
//! `dF/dt = H u + M κ` along the closed loop, and
//!
//! $$u = -(H + \lambda I)^{-1}(M\kappa + K F)$$
//!
//! gives `dF/dt = -K F` wherever the shift `λ` is 0: `F` decays like `e^{-Kt}` and, on the
//! optimum, `u = -H⁻¹Mκ` is the optimum's own velocity (implicit function theorem).
//!
//! **The regularisation rule** (Levenberg–Marquardt). With the eigenvalues
//! `λ₁ ≤ … ≤ λ_m` of `H` and `s = max_i |λ_i|`, the shift is
//!
//! $$\lambda = \max\big(0,\ \varepsilon s - \lambda_1\big), \qquad \varepsilon = 10^{-3}
//!   \ (\text{[`RIDGE`]}),$$
//!
//! so `H + λI` is positive definite with condition number at most about `1/ε`: a step is
//! *regularised* when `H` is indefinite or nearly singular (a route switch, a facility split,
//! a block that serves nobody). The shift is taken rather than a fall-back to the Lyapunov
//! law because it keeps the prediction `Mκ` (the regularised step still moves with the
//! optimum along the well-curved directions) and tends to the exact law as `H` recovers; an
//! `H` with no curvature at all (`s = 0`, or not finite) has no Newton direction, and there
//! the field uses the Lyapunov law of [`feedback`](super::feedback) instead. The solve goes
//! through the eigendecomposition, so it cannot fail or return NaN for a finite `H`.

use faer::Side;

/// `ε` of the regularisation rule: `H + λI` keeps every eigenvalue at least `ε max_i |λ_i|`.
pub const RIDGE: f64 = 1e-3;

/// One solve of the tracking law, from [`tracking`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingStep {
    /// The Levenberg–Marquardt shift `λ ≥ 0` (0 unless the step was regularised).
    pub shift: f64,
    /// The smallest eigenvalue `λ₁` of `H`.
    pub min_eigenvalue: f64,
    /// The largest `|λ_i|` of `H`.
    pub max_abs_eigenvalue: f64,
    /// `‖(H + λI)⁻¹F‖`: the Newton step, the first-order distance to the local optimum.
    pub newton_distance: f64,
}

impl TrackingStep {
    /// Whether `H` needed the shift (indefinite or nearly singular).
    pub fn regularised(&self) -> bool {
        self.shift > 0.0
    }
}

/// `u = -(H + λI)⁻¹(Mκ + K F)` written into `u`, with `λ` by the rule of the module docs;
/// `None` (and `u` untouched) when `H` has no curvature (all eigenvalues 0, or not finite),
/// or the sizes do not agree.
///
/// ```
/// use faer::Mat;
/// // 𝒱 = ½ θᵀHθ - θᵀMφ: F = Hθ - Mφ, the optimum θ* = H⁻¹Mφ moves at H⁻¹M φ̇
/// let h = Mat::from_fn(2, 2, |i, j| [[2.0, 0.5], [0.5, 1.0]][i][j]);
/// let f = [0.3, -0.2];
/// let m_kappa = [-1.0, 0.4]; // M κ = (∂F/∂θ₁) κ
/// let mut u = [0.0; 2];
/// let step = parasdm::dynamics::tracking(h.as_ref(), &m_kappa, &f, 2.0, &mut u).unwrap();
/// assert!(!step.regularised());
/// // dF/dt = H u + M κ = -K F
/// for i in 0..2 {
///     let f_dot = h[(i, 0)] * u[0] + h[(i, 1)] * u[1] + m_kappa[i];
///     assert!((f_dot + 2.0 * f[i]).abs() < 1e-12);
/// }
/// ```
pub fn tracking(
    h: faer::MatRef<'_, f64>,
    m_kappa: &[f64],
    f: &[f64],
    gain: f64,
    u: &mut [f64],
) -> Option<TrackingStep> {
    let (step, _) = tracking_within(h, m_kappa, f, gain, &[], f64::INFINITY, u)?;
    Some(step)
}

/// [`tracking`] under a speed limit on each block of `u` (`blocks` are ranges of `u`):
/// where some block of the law's `u` is faster than `limit`, the shift is raised from the
/// rule's `λ` to the smallest `λ' > λ` (by bisection, to 1e-6 relative) that brings every
/// block within it, a trust region of radius `limit` per block:
///
/// $$u = -(H + \lambda' I)^{-1}(M\kappa + K F), \qquad \max_b \lVert u_b\rVert \le
///   \text{limit}.$$
///
/// The blocks then keep moving as one solve (a larger shift turns the step from Newton's
/// towards `-(Mκ + KF)`) instead of each being cut to the limit on its own: a block the
/// solve barely moves is not sped up to the limit along a direction that only mattered to
/// another. Returns the step (its `shift` the rule's `λ`) and `λ' - λ` (0 when no block was
/// too fast).
///
/// ```
/// use faer::Mat;
/// // a nearly singular H: the plain law asks for a huge u along its second axis
/// let h = Mat::from_fn(2, 2, |i, j| [[2.0, 0.0], [0.0, 1e-6]][i][j]);
/// let (f, m_kappa) = ([0.5, 0.1], [0.0, 0.0]);
/// let mut u = [0.0; 2];
/// let blocks = [0..1, 1..2];
/// let (step, raised) =
///     parasdm::dynamics::tracking_within(h.as_ref(), &m_kappa, &f, 1.0, &blocks, 1.0, &mut u)
///         .unwrap();
/// assert!(raised > 0.0);
/// assert!(u[0].abs() <= 1.0 + 1e-9 && u[1].abs() <= 1.0 + 1e-9);
/// assert!((u[1].abs() - 1.0).abs() < 1e-5); // the limit binds on the fast block
/// // u solves the raised system: (H + λ'I) u = -(Mκ + K F) on the well-curved axis too
/// assert!(((2.0 + step.shift + raised) * u[0] + 0.5).abs() < 1e-9);
/// ```
pub fn tracking_within(
    h: faer::MatRef<'_, f64>,
    m_kappa: &[f64],
    f: &[f64],
    gain: f64,
    blocks: &[std::ops::Range<usize>],
    limit: f64,
    u: &mut [f64],
) -> Option<(TrackingStep, f64)> {
    let m = f.len();
    if h.nrows() != m
        || h.ncols() != m
        || m_kappa.len() != m
        || u.len() != m
        || blocks.iter().any(|b| b.end > m)
        || !(limit > 0.0)
    {
        return None;
    }
    if m == 0 {
        let step = TrackingStep {
            shift: 0.0,
            min_eigenvalue: 0.0,
            max_abs_eigenvalue: 0.0,
            newton_distance: 0.0,
        };
        return Some((step, 0.0));
    }
    if !h.is_all_finite() {
        return None;
    }
    let eigen = h.self_adjoint_eigen(Side::Lower).ok()?;
    let (values, vectors) = (eigen.S().column_vector(), eigen.U());
    let min = values[0];
    let scale = (0..m).fold(0.0f64, |s, i| s.max(values[i].abs()));
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    let shift = (RIDGE * scale - min).max(0.0);
    // x = V diag(1/(λ_i + λ)) Vᵀ b, from the coefficients Vᵀ b
    let along = |b: &dyn Fn(usize) -> f64| -> Vec<f64> {
        (0..m)
            .map(|k| (0..m).map(|i| vectors[(i, k)] * b(i)).sum())
            .collect()
    };
    let solve = |coefficients: &[f64], lambda: f64| -> Vec<f64> {
        let mut x = vec![0.0; m];
        for (k, c) in coefficients.iter().enumerate() {
            let coefficient = c / (values[k] + lambda);
            for (i, xi) in x.iter_mut().enumerate() {
                *xi += coefficient * vectors[(i, k)];
            }
        }
        x
    };
    let rhs = along(&|i| m_kappa[i] + gain * f[i]);
    let fastest = |x: &[f64]| {
        blocks
            .iter()
            .map(|b| x[b.clone()].iter().map(|v| v * v).sum::<f64>().sqrt())
            .fold(0.0, f64::max)
    };
    let mut control = solve(&rhs, shift);
    let mut raised = 0.0;
    if fastest(&control) > limit {
        // every eigenvalue of H + λ'I at least ‖b‖/limit: ‖u‖ ≤ limit
        let norm = rhs.iter().map(|c| c * c).sum::<f64>().sqrt();
        let (mut low, mut high) = (0.0, norm / limit + RIDGE * scale);
        while high - low > 1e-6 * high {
            let mid = 0.5 * (low + high);
            if fastest(&solve(&rhs, shift + mid)) > limit {
                low = mid;
            } else {
                high = mid;
            }
        }
        raised = high;
        control = solve(&rhs, shift + raised);
    }
    let newton = solve(&along(&|i| f[i]), shift);
    if control.iter().chain(&newton).any(|v| !v.is_finite()) {
        return None;
    }
    for (ui, ci) in u.iter_mut().zip(&control) {
        *ui = -ci;
    }
    let step = TrackingStep {
        shift,
        min_eigenvalue: min,
        max_abs_eigenvalue: scale,
        newton_distance: newton.iter().map(|v| v * v).sum::<f64>().sqrt(),
    };
    Some((step, raised))
}
